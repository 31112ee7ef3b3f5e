//! [`World`]: a validated map plus a parry2d BVH over its solids, answering the geometric
//! queries of sensors, planners and the physics engine.

use std::path::Path;

use parry2d_f64::bounding_volume::Aabb;
use parry2d_f64::math::{Pose as PPose, Vector};
use parry2d_f64::partitioning::{Bvh, BvhBuildStrategy};
use parry2d_f64::query::Ray;
use parry2d_f64::shape::{Ball, ConvexPolygon, Cuboid, Shape};
use serde::{Deserialize, Serialize};

use crate::error::WorldError;
use crate::geometry::wrap_angle;
use crate::map::{Anchor, Bounds, Issue, Obstacle, Room, Wall, WorldMap};
use crate::polygon::{self, fmt_pt};

/// Points within this distance (metres) of a solid's boundary count as *on* the boundary:
/// an anchor mounted on a wall face is free, a segment that only touches a solid does not
/// cross it. 1 nm is far below any physical size yet well above the rounding of coordinates
/// of a few hundred metres (~1e-13 m).
pub const BOUNDARY_TOLERANCE_M: f64 = 1e-9;

/// When a ray starts on a solid's boundary, the solid blocks it only if the point this far
/// along the ray is inside (the ray goes in, not out or along the face).
const RAY_PROBE_M: f64 = 1e-6;

/// Maps with at most this many convex pieces (walls, circles, pieces of polygons) are queried
/// by scanning every piece; larger maps walk the BVH. Measured with criterion on N rotated
/// walls (a shared 2-core machine, so +-30 % noise): the scan was 20-40 % faster at N = 4
/// for 64-ray fans and clearance, on par at N = 8, and the BVH 1.5-3x faster from N = 12;
/// on `floor` (63 pieces) the BVH is 4-8x faster (`benches/queries.rs`).
pub const LINEAR_SCAN_MAX_PIECES: usize = 8;

/// Number of vertices of the polygon drawn for a circle by [`World::outline_polylines`].
pub const CIRCLE_OUTLINE_VERTICES: usize = 32;

/// Which solid of the map a query result refers to: the index into `walls` or `obstacles`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum SolidId {
    /// `walls[i]`.
    Wall(usize),
    /// `obstacles[i]`.
    Obstacle(usize),
}

impl std::fmt::Display for SolidId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SolidId::Wall(i) => write!(f, "walls[{i}]"),
            SolidId::Obstacle(i) => write!(f, "obstacles[{i}]"),
        }
    }
}

/// The first solid a ray meets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    /// Distance from the ray origin to the hit point, in metres.
    pub distance_m: f64,
    /// The hit point on the solid's boundary (the origin itself when it starts inside).
    pub point: [f64; 2],
    /// Unit outward normal of the solid at the hit point; when the ray starts inside a solid
    /// there is no face, and the normal is the reversed ray direction.
    pub normal: [f64; 2],
    /// The solid that was hit.
    pub solid: SolidId,
}

/// A convex solid in a form a physics engine or a renderer can take directly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum StaticShape {
    /// A rectangle (walls).
    Box {
        /// Centre `[x, y]`.
        center: [f64; 2],
        /// Half length along the box's own x axis and half width along its y axis.
        half_extents: [f64; 2],
        /// Rotation of the box's x axis from the world x axis, in (-pi, pi].
        angle_rad: f64,
    },
    /// A disk.
    Circle {
        /// Centre `[x, y]`.
        center: [f64; 2],
        /// Radius in metres.
        radius_m: f64,
    },
    /// A convex polygon, counter-clockwise (a piece of a possibly non-convex obstacle).
    ConvexPolygon {
        /// Vertices, counter-clockwise, not closed.
        points: Vec<[f64; 2]>,
    },
}

fn v(p: [f64; 2]) -> Vector {
    Vector::new(p[0], p[1])
}

fn arr(p: Vector) -> [f64; 2] {
    [p.x, p.y]
}

/// The concrete convex primitive of one BVH leaf.
#[derive(Clone, Debug)]
enum PieceShape {
    Cuboid(Cuboid),
    Ball(Ball),
    Convex(ConvexPolygon),
}

/// One BVH leaf: a convex primitive placed in the world, and the solid it belongs to.
#[derive(Clone, Debug)]
struct Piece {
    shape: PieceShape,
    pose: PPose,
    solid: SolidId,
}

impl Piece {
    fn shape(&self) -> &dyn Shape {
        match &self.shape {
            PieceShape::Cuboid(s) => s,
            PieceShape::Ball(s) => s,
            PieceShape::Convex(s) => s,
        }
    }

    /// Entry distance of a unit-direction ray into this convex piece, with the boundary
    /// rule: a ray starting on the boundary is blocked only if it goes inward.
    fn ray_entry(&self, ray: &Ray, max_dist: f64) -> Option<f64> {
        let toi = self.shape().cast_ray(&self.pose, ray, max_dist, true)?;
        if toi > BOUNDARY_TOLERANCE_M {
            return Some(toi);
        }
        let probe = ray.origin + ray.dir * RAY_PROBE_M;
        self.shape().contains_point(&self.pose, probe).then_some(toi)
    }

    /// Length of the part of segment a-b (length `len`, unit direction `dir`) inside this
    /// convex piece: entry from a, entry from b, the rest is inside.
    fn chord_m(&self, a: Vector, b: Vector, dir: Vector, len: f64) -> f64 {
        let fwd = Ray::new(a, dir);
        let Some(t_in) = self.shape().cast_ray(&self.pose, &fwd, len, true) else {
            return 0.0;
        };
        let back = Ray::new(b, -dir);
        let Some(t_back) = self.shape().cast_ray(&self.pose, &back, len, true) else {
            return 0.0; // only a touch lost to rounding: the forward hit was at the far end
        };
        (len - t_in - t_back).max(0.0)
    }
}

/// The geometric index of a map: convex pieces in a BVH, plus the polygon outlines needed to
/// tell "inside a non-convex obstacle" from "on the seam between two of its pieces".
#[derive(Clone, Debug)]
pub(crate) struct Index {
    pieces: Vec<Piece>,
    bvh: Bvh,
    /// Scan every piece instead of walking the BVH (small maps, see
    /// [`LINEAR_SCAN_MAX_PIECES`]).
    linear: bool,
    /// Per obstacle: the counter-clockwise outline of a polygon, `None` for circles.
    outlines: Vec<Option<Vec<[f64; 2]>>>,
    /// Per obstacle: the convex pieces of a polygon (empty for circles).
    parts: Vec<Vec<Vec<[f64; 2]>>>,
}

impl Index {
    /// Validates the map and builds its index; the index is needed to check that anchors and
    /// door points are not inside solids.
    pub(crate) fn build_checked(map: &WorldMap) -> Result<Index, Issue> {
        map.check_fields()?;
        let mut pieces = Vec::new();
        for (i, w) in map.walls.iter().enumerate() {
            let len = w.length_m();
            let center = [(w.a[0] + w.b[0]) / 2.0, (w.a[1] + w.b[1]) / 2.0];
            let angle = (w.b[1] - w.a[1]).atan2(w.b[0] - w.a[0]);
            pieces.push(Piece {
                shape: PieceShape::Cuboid(Cuboid::new(Vector::new(len / 2.0, w.thickness_m / 2.0))),
                pose: PPose::new(v(center), angle),
                solid: SolidId::Wall(i),
            });
        }
        let mut outlines = Vec::with_capacity(map.obstacles.len());
        let mut parts = Vec::with_capacity(map.obstacles.len());
        for (i, o) in map.obstacles.iter().enumerate() {
            match o {
                Obstacle::Circle { center, radius_m } => {
                    pieces.push(Piece {
                        shape: PieceShape::Ball(Ball::new(*radius_m)),
                        pose: PPose::from_translation(v(*center)),
                        solid: SolidId::Obstacle(i),
                    });
                    outlines.push(None);
                    parts.push(Vec::new());
                }
                Obstacle::Polygon { points } => {
                    let fail = || {
                        Issue::new(
                            format!("obstacles[{i}].points"),
                            "could not be split into convex pieces (is the outline simple?)",
                        )
                    };
                    let convex = polygon::convex_decomposition(points).ok_or_else(fail)?;
                    let mut kept = Vec::new();
                    for part in convex {
                        if let Some(shape) = ConvexPolygon::from_convex_polyline(part.iter().map(|p| v(*p)).collect()) {
                            kept.push(shape.points().iter().map(|p| arr(*p)).collect());
                            pieces.push(Piece {
                                shape: PieceShape::Convex(shape),
                                pose: PPose::IDENTITY,
                                solid: SolidId::Obstacle(i),
                            });
                        }
                    }
                    if kept.is_empty() {
                        return Err(fail());
                    }
                    outlines.push(Some(polygon::normalized_ccw(points)));
                    parts.push(kept);
                }
            }
        }
        let bvh = Bvh::from_iter(
            BvhBuildStrategy::Binned,
            pieces.iter().enumerate().map(|(k, p)| (k, p.shape().compute_aabb(&p.pose))),
        );
        let linear = pieces.len() <= LINEAR_SCAN_MAX_PIECES;
        let index = Index { pieces, bvh, linear, outlines, parts };

        for (i, a) in map.anchors.iter().enumerate() {
            if let Some(solid) = index.first_blocking(a.position, 0.0) {
                return Err(Issue::new(
                    format!("anchors[{i}].position"),
                    format!(
                        "{} is inside {solid}; an anchor may sit on a solid's face, not inside it",
                        fmt_pt(a.position)
                    ),
                ));
            }
        }
        for (i, r) in map.rooms.iter().enumerate() {
            for (j, p) in r.door_points.iter().enumerate() {
                if let Some(solid) = index.first_blocking(*p, 0.0) {
                    return Err(Issue::new(
                        format!("rooms[{i}].door_points[{j}]"),
                        format!("{} is inside {solid}; a door point must lie in the doorway", fmt_pt(*p)),
                    ));
                }
            }
        }
        Ok(index)
    }

    /// Signed distance from `p` to the solid that piece `k` belongs to: negative inside.
    fn signed_distance_via(&self, k: usize, p: [f64; 2]) -> f64 {
        let piece = &self.pieces[k];
        match (&piece.shape, piece.solid) {
            (PieceShape::Convex(_), SolidId::Obstacle(i)) => {
                // A non-convex obstacle's depth is the distance to its outline, not to the
                // piece (whose inner edges are not faces of the obstacle).
                let outline = self.outlines[i].as_deref().unwrap_or_default();
                let d = polygon::distance_to_outline(outline, p);
                if polygon::contains(outline, p) { -d } else { d }
            }
            _ => piece.shape().distance_to_point(&piece.pose, v(p), false),
        }
    }

    /// Solids within `radius_m` of `p` (inside counts, on the boundary within tolerance
    /// does not), smallest id first.
    fn first_blocking(&self, p: [f64; 2], radius_m: f64) -> Option<SolidId> {
        let query = Self::square(p, radius_m + BOUNDARY_TOLERANCE_M);
        self.near(&query)
            .filter(|&k| self.signed_distance_via(k as usize, p) < radius_m - BOUNDARY_TOLERANCE_M)
            .map(|k| self.pieces[k as usize].solid)
            .min()
    }

    fn any_blocking(&self, p: [f64; 2], radius_m: f64) -> bool {
        let query = Self::square(p, radius_m + BOUNDARY_TOLERANCE_M);
        self.near(&query).any(|k| self.signed_distance_via(k as usize, p) < radius_m - BOUNDARY_TOLERANCE_M)
    }

    fn square(p: [f64; 2], half: f64) -> Aabb {
        Aabb::new(Vector::new(p[0] - half, p[1] - half), Vector::new(p[0] + half, p[1] + half))
    }

    /// Pieces whose bounding box may overlap `query` (all pieces on small maps).
    fn near<'a>(&'a self, query: &'a Aabb) -> Candidates<impl Iterator<Item = u32> + 'a> {
        if self.linear {
            Candidates::All(0..self.pieces.len() as u32)
        } else {
            Candidates::Bvh(self.bvh.intersect_aabb(query))
        }
    }

    /// Pieces whose bounding box the ray may cross within `len` (all pieces on small maps).
    fn along<'a>(&'a self, ray: &'a Ray, len: f64) -> Candidates<impl Iterator<Item = u32> + 'a> {
        if self.linear {
            Candidates::All(0..self.pieces.len() as u32)
        } else {
            Candidates::Bvh(self.bvh.leaves(move |node| node.cast_ray(ray, len) < f64::MAX))
        }
    }
}

/// Either every piece or the BVH's candidates, without boxing the iterator.
enum Candidates<B> {
    All(std::ops::Range<u32>),
    Bvh(B),
}

impl<B: Iterator<Item = u32>> Iterator for Candidates<B> {
    type Item = u32;
    fn next(&mut self) -> Option<u32> {
        match self {
            Candidates::All(r) => r.next(),
            Candidates::Bvh(b) => b.next(),
        }
    }
}

/// A validated map with its geometric index. Queries take `&self`; a `World` is immutable,
/// `Clone + Send + Sync`, and can be shared between threads behind an `Arc`.
///
/// Solids are split into convex parry2d pieces (cuboids for walls, balls, convex pieces of
/// polygons) held in a BVH; queries walk the BVH, except on maps of at most
/// [`LINEAR_SCAN_MAX_PIECES`] pieces (the arena and the corridors), where scanning every piece
/// measured faster.
#[derive(Clone, Debug)]
pub struct World {
    map: WorldMap,
    index: Index,
}

const BUILTIN_NAMES: [&str; 7] =
    ["uwb_arena", "uwb_hall", "corridor", "floor", "rfid_corridor", "rfid_open", "walker_lab"];

fn builtin_source(name: &str) -> Option<&'static str> {
    match name {
        "uwb_arena" => Some(include_str!("../maps/uwb_arena.ron")),
        "uwb_hall" => Some(include_str!("../maps/uwb_hall.ron")),
        "corridor" => Some(include_str!("../maps/corridor.ron")),
        "floor" => Some(include_str!("../maps/floor.ron")),
        "rfid_corridor" => Some(include_str!("../maps/rfid_corridor.ron")),
        "rfid_open" => Some(include_str!("../maps/rfid_open.ron")),
        "walker_lab" => Some(include_str!("../maps/walker_lab.ron")),
        _ => None,
    }
}

/// Names accepted by [`World::builtin`].
pub fn builtin_names() -> &'static [&'static str] {
    &BUILTIN_NAMES
}

impl World {
    /// Validates `map` (see [`WorldMap::validate`]) and builds the query index.
    pub fn from_map(map: WorldMap) -> Result<World, WorldError> {
        let origin = map.default_origin();
        Self::from_map_with_origin(map, &origin)
    }

    pub(crate) fn from_map_with_origin(map: WorldMap, origin: &str) -> Result<World, WorldError> {
        let index = Index::build_checked(&map).map_err(|issue| issue.into_error(origin))?;
        Ok(World { map, index })
    }

    /// Parses a RON map and validates it. `origin` (usually the file name) prefixes every
    /// error: `origin:line:column: message` for syntax and schema errors,
    /// `origin: field: message` for invalid values.
    pub fn from_ron_str(src: &str, origin: &str) -> Result<World, WorldError> {
        let map: WorldMap = ron::from_str(src).map_err(|e| WorldError::Parse {
            origin: origin.to_string(),
            line: e.span.start.line,
            column: e.span.start.col,
            message: e.code.to_string(),
        })?;
        Self::from_map_with_origin(map, origin)
    }

    /// Reads, parses and validates a RON map file.
    pub fn from_file(path: &Path) -> Result<World, WorldError> {
        let src =
            std::fs::read_to_string(path).map_err(|source| WorldError::Io { path: path.to_path_buf(), source })?;
        Self::from_ron_str(&src, &path.display().to_string())
    }

    /// One of the maps shipped with the crate (see [`builtin_names`]).
    pub fn builtin(name: &str) -> Result<World, WorldError> {
        let src = builtin_source(name).ok_or_else(|| WorldError::UnknownBuiltin {
            name: name.to_string(),
            known: BUILTIN_NAMES.iter().map(|s| s.to_string()).collect(),
        })?;
        Self::from_ron_str(src, &format!("worlds/maps/{name}.ron"))
    }

    /// A built-in name, or else a path (absolute, or relative to `base_dir`, e.g. the
    /// directory of the experiment file that names the world). A bare word that is neither a
    /// built-in nor an existing file is reported as an unknown built-in, so that a typo in
    /// `floor` does not read as a missing file.
    pub fn resolve(name_or_path: &str, base_dir: &Path) -> Result<World, WorldError> {
        if builtin_source(name_or_path).is_some() {
            return Self::builtin(name_or_path);
        }
        let path = base_dir.join(name_or_path);
        let looks_like_path = name_or_path.contains(['/', '\\']) || Path::new(name_or_path).extension().is_some();
        if path.is_file() || looks_like_path { Self::from_file(&path) } else { Self::builtin(name_or_path) }
    }

    /// The map this world was built from.
    pub fn map(&self) -> &WorldMap {
        &self.map
    }

    /// The map's name.
    pub fn name(&self) -> &str {
        &self.map.name
    }

    /// The map's bounds.
    pub fn bounds(&self) -> &Bounds {
        &self.map.bounds
    }

    /// Fixed infrastructure points.
    pub fn anchors(&self) -> &[Anchor] {
        &self.map.anchors
    }

    /// The anchor called `name`.
    pub fn anchor(&self, name: &str) -> Option<&Anchor> {
        self.map.anchors.iter().find(|a| a.name == name)
    }

    /// Walls.
    pub fn walls(&self) -> &[Wall] {
        &self.map.walls
    }

    /// Obstacles.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.map.obstacles
    }

    /// Named free regions.
    pub fn rooms(&self) -> &[Room] {
        &self.map.rooms
    }

    /// The room called `name`.
    pub fn room(&self, name: &str) -> Option<&Room> {
        self.map.rooms.iter().find(|r| r.name == name)
    }

    /// Distance in metres from `p` to the nearest wall or obstacle; 0 inside one, infinite in
    /// a world without solids, NaN for a non-finite `p`. It is 1-Lipschitz in `p`.
    pub fn clearance(&self, p: [f64; 2]) -> f64 {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return f64::NAN;
        }
        let pt = v(p);
        if self.index.linear {
            return self
                .index
                .pieces
                .iter()
                .map(|piece| piece.shape().distance_to_point(&piece.pose, pt, true))
                .fold(f64::INFINITY, f64::min);
        }
        self.index
            .bvh
            .project_point(pt, f64::MAX, |k, _| {
                let piece = &self.index.pieces[k as usize];
                Some(piece.shape().project_point(&piece.pose, pt, true))
            })
            .map_or(f64::INFINITY, |(_, (dist, _))| dist)
    }

    /// Whether a disk of `radius_m` centred at `p` lies inside the bounds and overlaps no
    /// solid. Touching (within [`BOUNDARY_TOLERANCE_M`]) is allowed, so with `radius_m = 0` a
    /// point on a wall face is free and a point inside it is not.
    pub fn is_free(&self, p: [f64; 2], radius_m: f64) -> bool {
        if !(p[0].is_finite() && p[1].is_finite() && radius_m.is_finite() && radius_m >= 0.0) {
            return false;
        }
        let b = &self.map.bounds;
        let inside = p[0] - radius_m >= b.min[0] - BOUNDARY_TOLERANCE_M
            && p[0] + radius_m <= b.max[0] + BOUNDARY_TOLERANCE_M
            && p[1] - radius_m >= b.min[1] - BOUNDARY_TOLERANCE_M
            && p[1] + radius_m <= b.max[1] + BOUNDARY_TOLERANCE_M;
        inside && !self.index.any_blocking(p, radius_m)
    }

    /// The first solid hit by the ray from `origin` along `dir` (any non-zero length) within
    /// `max_dist_m`. A ray starting inside a solid hits it at distance 0; a ray starting on a
    /// face hits that solid only if it points into it. `None` for a zero or non-finite
    /// direction.
    pub fn ray_cast(&self, origin: [f64; 2], dir: [f64; 2], max_dist_m: f64) -> Option<RayHit> {
        let len = dir[0].hypot(dir[1]);
        let finite = origin.iter().chain(dir.iter()).all(|x| x.is_finite());
        if !finite || len == 0.0 || max_dist_m.is_nan() || max_dist_m < 0.0 {
            return None;
        }
        let unit = Vector::new(dir[0] / len, dir[1] / len);
        let ray = Ray::new(v(origin), unit);
        let (k, toi) = if self.index.linear {
            self.index
                .pieces
                .iter()
                .enumerate()
                .filter_map(|(k, piece)| piece.ray_entry(&ray, max_dist_m).map(|t| (k as u32, t)))
                .min_by(|a, b| a.1.total_cmp(&b.1))?
        } else {
            self.index.bvh.cast_ray(&ray, max_dist_m, |k, best| self.index.pieces[k as usize].ray_entry(&ray, best))?
        };
        let piece = &self.index.pieces[k as usize];
        let starts_inside =
            toi <= BOUNDARY_TOLERANCE_M && self.index.signed_distance_via(k as usize, origin) < -BOUNDARY_TOLERANCE_M;
        let normal = if starts_inside {
            -unit
        } else {
            // parry's face normal; a zero normal (ray starting exactly on an edge) falls
            // back to the reversed direction.
            piece
                .shape()
                .cast_ray_and_get_normal(&piece.pose, &ray, max_dist_m, true)
                .map(|hit| hit.normal)
                .filter(|n| n.length() > 0.5)
                .unwrap_or(-unit)
        };
        let point = ray.origin + unit * toi;
        Some(RayHit { distance_m: toi, point: arr(point), normal: arr(normal.normalize()), solid: piece.solid })
    }

    /// Whether the segment a-b passes through no solid. Touching a face or starting on one
    /// (an anchor on a wall) does not block.
    pub fn line_of_sight(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let Some((pa, pb, dir, len)) = segment(a, b) else {
            return true;
        };
        let ray = Ray::new(pa, dir);
        !self
            .index
            .along(&ray, len)
            .any(|k| self.index.pieces[k as usize].chord_m(pa, pb, dir, len) > BOUNDARY_TOLERANCE_M)
    }

    /// Every solid the segment a-b passes through (more than touching), each once, ordered by
    /// where the segment enters it (from `a`). The UWB NLOS model counts these.
    pub fn segment_crossings(&self, a: [f64; 2], b: [f64; 2]) -> Vec<SolidId> {
        let Some((pa, pb, dir, len)) = segment(a, b) else {
            return Vec::new();
        };
        let ray = Ray::new(pa, dir);
        let mut hits: Vec<(f64, SolidId)> = Vec::new();
        for k in self.index.along(&ray, len) {
            let piece = &self.index.pieces[k as usize];
            if piece.chord_m(pa, pb, dir, len) <= BOUNDARY_TOLERANCE_M {
                continue;
            }
            let entry = piece.shape().cast_ray(&piece.pose, &ray, len, true).unwrap_or(0.0);
            match hits.iter_mut().find(|(_, s)| *s == piece.solid) {
                Some(h) => h.0 = h.0.min(entry),
                None => hits.push((entry, piece.solid)),
            }
        }
        hits.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        hits.into_iter().map(|(_, s)| s).collect()
    }

    /// Every solid as convex primitives: walls as boxes, circles, and the convex pieces of
    /// polygon obstacles (walls first, then obstacles in map order).
    pub fn static_shapes(&self) -> Vec<StaticShape> {
        let mut out = Vec::with_capacity(self.index.pieces.len());
        for w in &self.map.walls {
            out.push(StaticShape::Box {
                center: [(w.a[0] + w.b[0]) / 2.0, (w.a[1] + w.b[1]) / 2.0],
                half_extents: [w.length_m() / 2.0, w.thickness_m / 2.0],
                angle_rad: wrap_angle((w.b[1] - w.a[1]).atan2(w.b[0] - w.a[0])),
            });
        }
        for (i, o) in self.map.obstacles.iter().enumerate() {
            match o {
                Obstacle::Circle { center, radius_m } => {
                    out.push(StaticShape::Circle { center: *center, radius_m: *radius_m })
                }
                Obstacle::Polygon { .. } => {
                    for part in &self.index.parts[i] {
                        out.push(StaticShape::ConvexPolygon { points: part.clone() });
                    }
                }
            }
        }
        out
    }

    /// The closed outline of every solid (first point repeated at the end), walls first, then
    /// obstacles in map order; circles as [`CIRCLE_OUTLINE_VERTICES`]-gons. For plots and Rerun.
    pub fn outline_polylines(&self) -> Vec<Vec<[f64; 2]>> {
        let close = |mut pts: Vec<[f64; 2]>| {
            pts.push(pts[0]);
            pts
        };
        let mut out = Vec::with_capacity(self.map.walls.len() + self.map.obstacles.len());
        for w in &self.map.walls {
            out.push(close(w.corners().to_vec()));
        }
        for o in &self.map.obstacles {
            match o {
                Obstacle::Circle { center, radius_m } => {
                    let pts = (0..CIRCLE_OUTLINE_VERTICES)
                        .map(|k| {
                            let a = std::f64::consts::TAU * k as f64 / CIRCLE_OUTLINE_VERTICES as f64;
                            [center[0] + radius_m * a.cos(), center[1] + radius_m * a.sin()]
                        })
                        .collect();
                    out.push(close(pts));
                }
                Obstacle::Polygon { points } => out.push(close(points.clone())),
            }
        }
        out
    }

    /// Signed distance from `p` to solid `id`: negative inside (depth), positive outside.
    /// `None` if there is no such solid.
    pub fn signed_distance_to(&self, id: SolidId, p: [f64; 2]) -> Option<f64> {
        let k = self.index.pieces.iter().position(|piece| piece.solid == id)?;
        Some(self.index.signed_distance_via(k, p))
    }
}

/// Endpoints, unit direction and length of a segment; `None` if degenerate or non-finite.
fn segment(a: [f64; 2], b: [f64; 2]) -> Option<(Vector, Vector, Vector, f64)> {
    let (pa, pb) = (v(a), v(b));
    let d = pb - pa;
    let len = d.length();
    (len.is_finite() && len > BOUNDARY_TOLERANCE_M && pa.is_finite()).then(|| (pa, pb, d / len, len))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::Anchor;

    /// Tolerance for exact-geometry answers on axis-aligned boxes and circles: the only error
    /// is f64 rounding of coordinates of size ~10 m (~1e-15) amplified by the rotation of a
    /// cuboid pose (cos(pi/2) = 6e-17), so 1e-12 leaves three orders of margin.
    const EXACT: f64 = 1e-12;

    fn map(walls: Vec<Wall>, obstacles: Vec<Obstacle>) -> WorldMap {
        WorldMap {
            name: "test".into(),
            bounds: Bounds { min: [-20.0, -20.0], max: [20.0, 20.0] },
            walls,
            obstacles,
            anchors: Vec::new(),
            rooms: Vec::new(),
        }
    }

    /// A vertical wall occupying x in [4.9, 5.1], y in [-1, 1].
    fn one_wall() -> World {
        World::from_map(map(vec![Wall { a: [5.0, -1.0], b: [5.0, 1.0], thickness_m: 0.2 }], vec![])).unwrap()
    }

    /// An L-shaped obstacle: the square [0,2]x[0,2] minus its upper-right quarter [1,2]x[1,2].
    fn l_world() -> World {
        let l = vec![[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, 1.0], [1.0, 2.0], [0.0, 2.0]];
        World::from_map(map(vec![], vec![Obstacle::Polygon { points: l }])).unwrap()
    }

    /// The world twice: as built (small maps scan linearly) and forced onto the BVH path, so
    /// that both query paths are checked by every test that loops over this.
    fn both(w: World) -> [World; 2] {
        let mut bvh = w.clone();
        bvh.index.linear = false;
        assert!(w.index.linear, "test maps are small");
        [w, bvh]
    }

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
    }

    #[test]
    fn ray_cast_hits_wall_at_known_distance() {
        for w in both(one_wall()) {
            for dir in [[1.0, 0.0], [2.5, 0.0]] {
                let hit = w.ray_cast([0.0, 0.0], dir, 10.0).unwrap();
                assert!((hit.distance_m - 4.9).abs() < EXACT, "{hit:?}");
                assert!(close(hit.point, [4.9, 0.0], EXACT));
                assert!(close(hit.normal, [-1.0, 0.0], EXACT));
                assert_eq!(hit.solid, SolidId::Wall(0));
            }
            // Oblique: from (0, 0) towards (4.9, 0.5) hits the face at that point.
            let hit = w.ray_cast([0.0, 0.0], [4.9, 0.5], 10.0).unwrap();
            assert!((hit.distance_m - 4.9f64.hypot(0.5)).abs() < EXACT);
            assert!(w.ray_cast([0.0, 0.0], [1.0, 0.0], 4.8).is_none(), "out of range");
            assert!(w.ray_cast([0.0, 0.0], [-1.0, 0.0], 100.0).is_none(), "pointing away");
            assert!(w.ray_cast([0.0, 2.0], [1.0, 0.0], 100.0).is_none(), "passing above the wall");
            assert!(w.ray_cast([0.0, 0.0], [0.0, 0.0], 100.0).is_none(), "no direction");
        }
    }

    #[test]
    fn ray_cast_from_inside_and_from_a_face() {
        for w in both(one_wall()) {
            let hit = w.ray_cast([5.0, 0.0], [0.0, 1.0], 10.0).unwrap();
            assert_eq!(hit.distance_m, 0.0);
            assert!(close(hit.normal, [0.0, -1.0], EXACT), "reversed direction inside");
            // On the west face: going out is free, going in is blocked at once.
            assert!(w.ray_cast([4.9, 0.0], [-1.0, 0.0], 10.0).is_none());
            let hit = w.ray_cast([4.9, 0.0], [1.0, 0.0], 10.0).unwrap();
            assert!(hit.distance_m < 1e-9);
        }
    }

    #[test]
    fn line_of_sight_and_crossings() {
        let mut m = map(
            vec![
                Wall { a: [5.0, -1.0], b: [5.0, 1.0], thickness_m: 0.2 },
                Wall { a: [8.0, -1.0], b: [8.0, 1.0], thickness_m: 0.2 },
            ],
            vec![Obstacle::Circle { center: [2.0, 0.0], radius_m: 0.5 }],
        );
        m.anchors.push(Anchor { name: "on_face".into(), position: [4.9, 0.0], height_m: 0.0 });
        for w in both(World::from_map(m).unwrap()) {
            assert!(!w.line_of_sight([0.0, 0.0], [10.0, 0.0]));
            assert!(w.line_of_sight([0.0, 1.5], [10.0, 1.5]));
            // Both ends swapped give the same answer.
            assert!(!w.line_of_sight([10.0, 0.0], [0.0, 0.0]));
            assert_eq!(
                w.segment_crossings([0.0, 0.0], [10.0, 0.0]),
                vec![SolidId::Obstacle(0), SolidId::Wall(0), SolidId::Wall(1)]
            );
            assert_eq!(
                w.segment_crossings([10.0, 0.0], [0.0, 0.0]),
                vec![SolidId::Wall(1), SolidId::Wall(0), SolidId::Obstacle(0)]
            );
            // An anchor on the face of wall 0 sees the room on its side but not through the wall.
            assert!(w.line_of_sight([4.9, 0.0], [3.0, 1.8]));
            assert!(w.segment_crossings([4.9, 0.0], [3.0, 1.8]).is_empty());
            assert_eq!(w.segment_crossings([4.9, 0.0], [6.0, 0.0]), vec![SolidId::Wall(0)]);
            // A segment ending exactly on a face does not cross.
            assert!(w.line_of_sight([3.0, 0.9], [4.9, 0.9]));
            // A segment inside a solid crosses it.
            assert_eq!(w.segment_crossings([4.95, 0.0], [5.05, 0.0]), vec![SolidId::Wall(0)]);
            // Degenerate segment.
            assert!(w.line_of_sight([5.0, 0.0], [5.0, 0.0]));
        }
    }

    #[test]
    fn clearance_and_is_free() {
        for w in both(one_wall()) {
            assert!((w.clearance([0.0, 0.0]) - 4.9).abs() < EXACT);
            assert_eq!(w.clearance([5.0, 0.5]), 0.0);
            // Nearest feature is the corner (5.1, 1).
            assert!((w.clearance([6.0, 3.0]) - 0.9f64.hypot(2.0)).abs() < EXACT);
            assert!(w.clearance([f64::NAN, 0.0]).is_nan());

            assert!(!w.is_free([5.0, 0.0], 0.0), "inside a wall");
            assert!(!w.is_free([4.95, 0.99], 0.0), "inside, near a corner");
            assert!(w.is_free([4.9, 0.0], 0.0), "on the face");
            assert!(!w.is_free([4.5, 0.0], 0.5), "clearance 0.4 < 0.5");
            assert!(w.is_free([4.3, 0.0], 0.5), "clearance 0.6 >= 0.5");
            assert!(!w.is_free([25.0, 0.0], 0.0), "outside the bounds");
            assert!(!w.is_free([19.8, 0.0], 0.5), "disk crosses the bounds");
            assert!(w.is_free([19.5, 0.0], 0.5), "disk touches the bounds");
            assert!(!w.is_free([0.0, 0.0], -1.0), "negative radius");
        }
    }

    #[test]
    fn non_convex_polygon_queries() {
        for w in both(l_world()) {
            // The notch [1,2]x[1,2] is free space.
            assert!(w.is_free([1.5, 1.5], 0.0));
            assert!((w.clearance([1.5, 1.5]) - 0.5).abs() < EXACT);
            assert!(w.is_free([1.5, 1.5], 0.5), "touching both inner faces");
            assert!(!w.is_free([1.5, 1.5], 0.51));
            // Inside each arm, and on the decomposition's internal seams (the diagonal from the
            // reflex corner (1, 1) to (0, 0) or similar): all inside the obstacle.
            for p in [[0.5, 1.5], [1.5, 0.5], [0.5, 0.5], [1.0 - 1e-3, 1.0 - 1e-3], [0.5, 0.5 + 1e-12]] {
                assert!(!w.is_free(p, 0.0), "{p:?} is inside the L");
                assert_eq!(w.clearance(p), 0.0);
                assert!(w.signed_distance_to(SolidId::Obstacle(0), p).unwrap() < 0.0);
            }
            // A ray down into the notch hits the inner face y = 1 of the right arm.
            let hit = w.ray_cast([1.5, 5.0], [0.0, -1.0], 10.0).unwrap();
            assert!((hit.distance_m - 4.0).abs() < 1e-9, "{hit:?}");
            assert!(close(hit.normal, [0.0, 1.0], 1e-9));
            // A ray from inside the notch towards the reflex corner's left arm.
            let hit = w.ray_cast([1.5, 1.5], [-1.0, 0.0], 10.0).unwrap();
            assert!((hit.distance_m - 0.5).abs() < 1e-9);
            assert!(close(hit.normal, [1.0, 0.0], 1e-9));
            // Sight lines: across the notch free, across an arm blocked.
            assert!(w.line_of_sight([1.5, 3.0], [3.0, 1.5]));
            assert!(w.line_of_sight([1.2, 1.5], [1.5, 1.2]));
            assert!(!w.line_of_sight([-1.0, 0.5], [3.0, 0.5]));
            assert!(!w.line_of_sight([0.5, 1.5], [1.5, 1.5]), "starts inside");
            assert_eq!(w.segment_crossings([-1.0, 0.5], [3.0, 0.5]), vec![SolidId::Obstacle(0)]);
            // The static shapes are convex pieces tiling the L (area 3 m^2).
            let area: f64 = w
                .static_shapes()
                .iter()
                .map(|s| match s {
                    StaticShape::ConvexPolygon { points } => polygon::signed_area2(points) / 2.0,
                    other => panic!("unexpected {other:?}"),
                })
                .sum();
            assert!((area - 3.0).abs() < EXACT);
        }
    }

    #[test]
    fn circle_queries() {
        let circle = map(vec![], vec![Obstacle::Circle { center: [5.0, 0.0], radius_m: 1.0 }]);
        for w in both(World::from_map(circle).unwrap()) {
            let hit = w.ray_cast([0.0, 0.0], [1.0, 0.0], 10.0).unwrap();
            assert!((hit.distance_m - 4.0).abs() < EXACT);
            assert!(close(hit.normal, [-1.0, 0.0], EXACT));
            assert!((w.clearance([0.0, 0.0]) - 4.0).abs() < EXACT);
            assert!(!w.is_free([5.5, 0.5], 0.0));
            assert!(w.is_free([5.0, 1.0], 0.0), "on the circle");
        }
    }

    #[test]
    fn shapes_and_outlines_for_engine_and_plots() {
        let m = map(
            vec![Wall { a: [0.0, 0.0], b: [0.0, 4.0], thickness_m: 0.2 }],
            vec![Obstacle::Circle { center: [3.0, 3.0], radius_m: 0.5 }],
        );
        let w = World::from_map(m).unwrap();
        let shapes = w.static_shapes();
        match &shapes[0] {
            StaticShape::Box { center, half_extents, angle_rad } => {
                assert_eq!(*center, [0.0, 2.0]);
                assert_eq!(*half_extents, [2.0, 0.1]);
                assert!((angle_rad - std::f64::consts::FRAC_PI_2).abs() < EXACT);
            }
            other => panic!("wall should be a box, got {other:?}"),
        }
        assert_eq!(shapes[1], StaticShape::Circle { center: [3.0, 3.0], radius_m: 0.5 });
        let outlines = w.outline_polylines();
        assert_eq!(outlines.len(), 2);
        assert_eq!(outlines[0].len(), 5);
        assert_eq!(outlines[0].first(), outlines[0].last(), "closed");
        for corner in [[0.1, 0.0], [0.1, 4.0], [-0.1, 4.0], [-0.1, 0.0]] {
            assert!(outlines[0].iter().any(|p| close(*p, corner, EXACT)), "{corner:?}");
        }
        assert_eq!(outlines[1].len(), CIRCLE_OUTLINE_VERTICES + 1);
        assert!(outlines[1].iter().all(|p| ((p[0] - 3.0).hypot(p[1] - 3.0) - 0.5).abs() < EXACT));
    }

    #[test]
    fn empty_world_has_no_solids() {
        let w = World::from_map(map(vec![], vec![])).unwrap();
        assert_eq!(w.clearance([0.0, 0.0]), f64::INFINITY);
        assert!(w.ray_cast([0.0, 0.0], [1.0, 0.0], 100.0).is_none());
        assert!(w.line_of_sight([-10.0, 0.0], [10.0, 0.0]));
        assert!(w.is_free([0.0, 0.0], 1.0));
    }

    #[test]
    fn world_is_clone_send_sync() {
        fn check<T: Clone + Send + Sync + 'static>() {}
        check::<World>();
    }

    #[test]
    fn builtin_and_resolve() {
        for name in builtin_names() {
            let w = World::builtin(name).unwrap();
            assert_eq!(w.name(), *name);
            let r = World::resolve(name, Path::new("/nonexistent")).unwrap();
            assert_eq!(r.map(), w.map());
        }
        let e = World::builtin("flor").unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown built-in world `flor` (built-in worlds: uwb_arena, uwb_hall, corridor, floor, rfid_corridor, \
             rfid_open, walker_lab); \
             to load a map file give its path, e.g. `my_world.ron`"
        );
        assert!(matches!(World::resolve("flor", Path::new(".")), Err(WorldError::UnknownBuiltin { .. })));
        let e = World::resolve("missing.ron", Path::new("/nonexistent")).unwrap_err();
        assert!(matches!(&e, WorldError::Io { path, .. } if path == Path::new("/nonexistent/missing.ron")), "{e:?}");
        let maps = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps");
        let w = World::resolve("corridor.ron", &maps).unwrap();
        assert_eq!(w.name(), "corridor");
    }
}
