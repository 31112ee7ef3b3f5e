//! The map schema: what a world file (RON) contains, and its validation.
//!
//! A map is plain data in the world frame W (metres, x right, y up). Solids are walls
//! (thick segments) and obstacles (circles, simple polygons); anchors are fixed infrastructure
//! (e.g. UWB anchors) and rooms are named free regions for path planners.

use serde::{Deserialize, Serialize};

use crate::error::WorldError;
use crate::polygon::{self, fmt_pt};

/// A complete world description as stored in a `.ron` map file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldMap {
    /// Human-readable name of the world.
    pub name: String,
    /// The axis-aligned region robots and infrastructure live in.
    pub bounds: Bounds,
    /// Thick wall segments.
    pub walls: Vec<Wall>,
    /// Solid obstacles (pillars, furniture).
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// Fixed infrastructure points (UWB anchors, readers).
    #[serde(default)]
    pub anchors: Vec<Anchor>,
    /// Named free regions with their door waypoints.
    #[serde(default)]
    pub rooms: Vec<Room>,
}

/// An axis-aligned rectangle `[min, max]` in metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    /// Lower-left corner `[x, y]`.
    pub min: [f64; 2],
    /// Upper-right corner `[x, y]`.
    pub max: [f64; 2],
}

impl Bounds {
    /// Whether `p` lies in the closed rectangle.
    pub fn contains(&self, p: [f64; 2]) -> bool {
        p[0] >= self.min[0] && p[0] <= self.max[0] && p[1] >= self.min[1] && p[1] <= self.max[1]
    }

    /// Extent along x in metres.
    pub fn width_m(&self) -> f64 {
        self.max[0] - self.min[0]
    }

    /// Extent along y in metres.
    pub fn height_m(&self) -> f64 {
        self.max[1] - self.min[1]
    }

    /// The centre point.
    pub fn center(&self) -> [f64; 2] {
        [(self.min[0] + self.max[0]) / 2.0, (self.min[1] + self.max[1]) / 2.0]
    }
}

/// A wall: the segment a-b thickened by `thickness_m` (half on each side). Its solid is the
/// rectangle around the segment; the ends are not extended, so two walls meeting at a corner
/// must overlap by half a thickness to close it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wall {
    /// First end of the centre line.
    pub a: [f64; 2],
    /// Second end of the centre line.
    pub b: [f64; 2],
    /// Full thickness in metres (> 0).
    pub thickness_m: f64,
}

impl Wall {
    /// Length of the centre line in metres.
    pub fn length_m(&self) -> f64 {
        (self.b[0] - self.a[0]).hypot(self.b[1] - self.a[1])
    }

    /// The four corners of the wall's rectangle, counter-clockwise.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let len = self.length_m();
        let (ux, uy) = ((self.b[0] - self.a[0]) / len, (self.b[1] - self.a[1]) / len);
        let h = self.thickness_m / 2.0;
        let (nx, ny) = (-uy * h, ux * h);
        [
            [self.a[0] - nx, self.a[1] - ny],
            [self.b[0] - nx, self.b[1] - ny],
            [self.b[0] + nx, self.b[1] + ny],
            [self.a[0] + nx, self.a[1] + ny],
        ]
    }
}

/// A solid obstacle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum Obstacle {
    /// A disk (pillar, round table).
    Circle {
        /// Centre `[x, y]`.
        center: [f64; 2],
        /// Radius in metres (> 0).
        radius_m: f64,
    },
    /// A simple polygon, convex or not, in either orientation; the outline closes by itself
    /// (do not repeat the first point).
    Polygon {
        /// The outline's vertices.
        points: Vec<[f64; 2]>,
    },
}

/// A fixed infrastructure point, e.g. a UWB anchor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Anchor {
    /// Unique name (e.g. `a1`).
    pub name: String,
    /// Position `[x, y]` in the world frame. May lie on a solid's face, not inside it.
    pub position: [f64; 2],
    /// Mounting height above the floor in metres.
    #[serde(default)]
    pub height_m: f64,
}

/// A named free region (an office, a corridor) with door waypoints, used by path planners to
/// draw start and goal points and to route through doors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    /// Unique name.
    pub name: String,
    /// Simple polygon outline of the free region.
    pub polygon: Vec<[f64; 2]>,
    /// Waypoints in the room's doorways (in the gap of the wall).
    #[serde(default)]
    pub door_points: Vec<[f64; 2]>,
}

impl Room {
    /// Whether `p` lies inside the room's polygon (boundary points may go either way).
    pub fn contains(&self, p: [f64; 2]) -> bool {
        self.polygon.len() >= 3 && polygon::contains(&self.polygon, p)
    }
}

/// A validation problem before it is given an origin.
#[derive(Debug)]
pub(crate) struct Issue {
    pub(crate) field: String,
    pub(crate) message: String,
}

impl Issue {
    pub(crate) fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Issue { field: field.into(), message: message.into() }
    }

    pub(crate) fn into_error(self, origin: &str) -> WorldError {
        WorldError::invalid(origin, self.field, self.message)
    }
}

fn check_point(field: String, p: [f64; 2]) -> Result<(), Issue> {
    if p[0].is_finite() && p[1].is_finite() {
        Ok(())
    } else {
        Err(Issue::new(field, format!("must be finite, got {}", fmt_pt(p))))
    }
}

fn check_positive(field: String, v: f64) -> Result<(), Issue> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(Issue::new(field, format!("must be > 0, got {v}"))) }
}

fn check_polygon(field: &str, points: &[[f64; 2]]) -> Result<(), Issue> {
    polygon::check_simple(points).map_err(|(sub, msg)| Issue::new(format!("{field}{sub}"), msg))
}

fn check_name(field: String, name: &str, seen: &mut Vec<(String, usize)>, index: usize) -> Result<(), Issue> {
    if name.trim().is_empty() {
        return Err(Issue::new(field, "must not be empty"));
    }
    if let Some((_, first)) = seen.iter().find(|(n, _)| n == name) {
        return Err(Issue::new(field, format!("`{name}` is already used by entry [{first}]; names must be unique")));
    }
    seen.push((name.to_string(), index));
    Ok(())
}

impl WorldMap {
    /// Checks everything a [`crate::World`] relies on: finite numbers, `bounds.min < max`,
    /// thickness and radius > 0, polygons with >= 3 points that are simple and not
    /// degenerate, unique non-empty anchor and room names, anchors and door points inside the
    /// bounds and not inside a wall or obstacle (on a face is fine), room outlines inside the
    /// bounds. The error names the field, e.g. `walls[3].thickness_m: must be > 0, got -0.1`;
    /// its origin is `map '<name>'` (file loaders put the file name there instead).
    pub fn validate(&self) -> Result<(), WorldError> {
        crate::world::Index::build_checked(self).map(|_| ()).map_err(|issue| issue.into_error(&self.default_origin()))
    }

    /// The origin used in errors when the map did not come from a file.
    pub(crate) fn default_origin(&self) -> String {
        format!("map '{}'", self.name)
    }

    /// The scalar and shape checks that do not need the geometric index.
    pub(crate) fn check_fields(&self) -> Result<(), Issue> {
        if self.name.trim().is_empty() {
            return Err(Issue::new("name", "must not be empty"));
        }
        check_point("bounds.min".into(), self.bounds.min)?;
        check_point("bounds.max".into(), self.bounds.max)?;
        for (axis, k) in [("x", 0), ("y", 1)] {
            if self.bounds.min[k] >= self.bounds.max[k] {
                return Err(Issue::new(
                    "bounds",
                    format!("min {} must be < max {} along {axis}", self.bounds.min[k], self.bounds.max[k]),
                ));
            }
        }
        for (i, w) in self.walls.iter().enumerate() {
            check_point(format!("walls[{i}].a"), w.a)?;
            check_point(format!("walls[{i}].b"), w.b)?;
            check_positive(format!("walls[{i}].thickness_m"), w.thickness_m)?;
            if w.length_m() < polygon::MIN_EDGE_M {
                return Err(Issue::new(
                    format!("walls[{i}].b"),
                    format!("equals a {} (a wall needs two distinct ends)", fmt_pt(w.a)),
                ));
            }
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            match o {
                Obstacle::Circle { center, radius_m } => {
                    check_point(format!("obstacles[{i}].center"), *center)?;
                    check_positive(format!("obstacles[{i}].radius_m"), *radius_m)?;
                }
                Obstacle::Polygon { points } => {
                    check_polygon(&format!("obstacles[{i}].points"), points)?;
                }
            }
        }
        let mut names = Vec::new();
        for (i, a) in self.anchors.iter().enumerate() {
            check_name(format!("anchors[{i}].name"), &a.name, &mut names, i)?;
            check_point(format!("anchors[{i}].position"), a.position)?;
            if !a.height_m.is_finite() {
                return Err(Issue::new(
                    format!("anchors[{i}].height_m"),
                    format!("must be finite, got {}", a.height_m),
                ));
            }
            if !self.bounds.contains(a.position) {
                return Err(Issue::new(
                    format!("anchors[{i}].position"),
                    format!(
                        "{} is outside the bounds {}..{}",
                        fmt_pt(a.position),
                        fmt_pt(self.bounds.min),
                        fmt_pt(self.bounds.max)
                    ),
                ));
            }
        }
        let mut names = Vec::new();
        for (i, r) in self.rooms.iter().enumerate() {
            check_name(format!("rooms[{i}].name"), &r.name, &mut names, i)?;
            check_polygon(&format!("rooms[{i}].polygon"), &r.polygon)?;
            for (j, p) in r.polygon.iter().enumerate() {
                if !self.bounds.contains(*p) {
                    return Err(Issue::new(
                        format!("rooms[{i}].polygon[{j}]"),
                        format!("{} is outside the bounds", fmt_pt(*p)),
                    ));
                }
            }
            for (j, p) in r.door_points.iter().enumerate() {
                check_point(format!("rooms[{i}].door_points[{j}]"), *p)?;
                if !self.bounds.contains(*p) {
                    return Err(Issue::new(
                        format!("rooms[{i}].door_points[{j}]"),
                        format!("{} is outside the bounds", fmt_pt(*p)),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::World;

    fn base() -> WorldMap {
        WorldMap {
            name: "test".into(),
            bounds: Bounds { min: [0.0, 0.0], max: [10.0, 10.0] },
            walls: vec![
                Wall { a: [5.0, 1.0], b: [5.0, 9.0], thickness_m: 0.2 },
                Wall { a: [1.0, 5.0], b: [4.0, 5.0], thickness_m: 0.2 },
            ],
            obstacles: vec![
                Obstacle::Circle { center: [2.0, 2.0], radius_m: 0.5 },
                Obstacle::Polygon {
                    points: vec![[6.0, 6.0], [8.0, 6.0], [8.0, 7.0], [7.0, 7.0], [7.0, 8.0], [6.0, 8.0]],
                },
            ],
            anchors: vec![
                Anchor { name: "a1".into(), position: [4.9, 3.0], height_m: 2.0 },
                Anchor { name: "a2".into(), position: [0.0, 0.0], height_m: 0.0 },
            ],
            rooms: vec![Room {
                name: "west".into(),
                polygon: vec![[0.0, 0.0], [4.9, 0.0], [4.9, 10.0], [0.0, 10.0]],
                door_points: vec![[5.0, 9.5]],
            }],
        }
    }

    /// The error of `base()` after `edit`, as `field: message`.
    fn error_of(edit: impl FnOnce(&mut WorldMap)) -> (String, String) {
        let mut m = base();
        edit(&mut m);
        match m.validate() {
            Err(WorldError::Invalid { origin, field, message }) => {
                assert_eq!(origin, format!("map '{}'", m.name));
                (field, message)
            }
            other => panic!("expected an Invalid error, got {other:?}"),
        }
    }

    fn assert_error(edit: impl FnOnce(&mut WorldMap), field: &str, message_part: &str) {
        let (f, m) = error_of(edit);
        assert_eq!(f, field, "message: {m}");
        assert!(m.contains(message_part), "`{m}` should contain `{message_part}`");
    }

    fn set_polygon(m: &mut WorldMap, points: Vec<[f64; 2]>) {
        m.obstacles[1] = Obstacle::Polygon { points };
    }

    #[test]
    fn base_map_is_valid() {
        base().validate().unwrap();
    }

    #[test]
    fn each_invalid_field_is_named() {
        assert_error(|m| m.name = " ".into(), "name", "must not be empty");
        assert_error(|m| m.bounds.min[1] = f64::NAN, "bounds.min", "must be finite");
        assert_error(|m| m.bounds.max[0] = f64::INFINITY, "bounds.max", "must be finite");
        assert_error(|m| m.bounds.max[0] = 0.0, "bounds", "min 0 must be < max 0 along x");
        assert_error(|m| m.bounds.min[1] = 11.0, "bounds", "along y");
        assert_error(|m| m.walls[1].a[0] = f64::NAN, "walls[1].a", "must be finite");
        assert_error(|m| m.walls[0].b[1] = f64::NEG_INFINITY, "walls[0].b", "must be finite");
        assert_error(|m| m.walls[1].thickness_m = 0.0, "walls[1].thickness_m", "must be > 0, got 0");
        assert_error(|m| m.walls[0].b = m.walls[0].a, "walls[0].b", "two distinct ends");
        assert_error(
            |m| m.obstacles[0] = Obstacle::Circle { center: [2.0, 2.0], radius_m: -1.0 },
            "obstacles[0].radius_m",
            "must be > 0, got -1",
        );
        assert_error(
            |m| m.obstacles[0] = Obstacle::Circle { center: [f64::NAN, 2.0], radius_m: 1.0 },
            "obstacles[0].center",
            "must be finite",
        );
        assert_error(|m| set_polygon(m, vec![[6.0, 6.0], [7.0, 6.0]]), "obstacles[1].points", "at least 3 points");
        assert_error(
            // All points on one line: the outline doubles back at an end point.
            |m| set_polygon(m, vec![[6.0, 6.0], [7.0, 6.0], [8.0, 6.0]]),
            "obstacles[1].points[0]",
            "folds the outline back",
        );
        assert_error(
            |m| set_polygon(m, vec![[6.0, 6.0], [7.0, 7.0], [7.0, 6.0], [6.0, 7.0]]),
            "obstacles[1].points",
            "must be simple",
        );
        assert_error(
            |m| set_polygon(m, vec![[6.0, 6.0], [7.0, 6.0], [7.0, 6.0], [6.0, 7.0]]),
            "obstacles[1].points[2]",
            "repeats point [1]",
        );
        assert_error(
            |m| set_polygon(m, vec![[6.0, 6.0], [7.0, f64::NAN], [6.0, 7.0]]),
            "obstacles[1].points[1]",
            "must be finite",
        );
        assert_error(
            |m| set_polygon(m, vec![[6.0, 6.0], [8.0, 6.0], [7.0, 6.0], [7.0, 7.0]]),
            "obstacles[1].points[1]",
            "folds the outline back",
        );
        assert_error(|m| m.anchors[1].name = "a1".into(), "anchors[1].name", "already used by entry [0]");
        assert_error(|m| m.anchors[0].name = String::new(), "anchors[0].name", "must not be empty");
        assert_error(|m| m.anchors[0].height_m = f64::NAN, "anchors[0].height_m", "must be finite");
        assert_error(|m| m.anchors[0].position = [f64::NAN, 1.0], "anchors[0].position", "must be finite");
        assert_error(|m| m.anchors[1].position = [10.5, 1.0], "anchors[1].position", "outside the bounds");
        assert_error(|m| m.anchors[0].position = [5.05, 3.0], "anchors[0].position", "inside walls[0]");
        assert_error(|m| m.anchors[0].position = [2.1, 2.1], "anchors[0].position", "inside obstacles[0]");
        // Inside the non-convex obstacle, on the seam of its convex pieces.
        assert_error(|m| m.anchors[0].position = [6.5, 6.5], "anchors[0].position", "inside obstacles[1]");
        assert_error(|m| m.rooms.push(m.rooms[0].clone()), "rooms[1].name", "already used");
        assert_error(|m| m.rooms[0].polygon.truncate(2), "rooms[0].polygon", "at least 3 points");
        assert_error(|m| m.rooms[0].polygon[2] = [4.9, 10.5], "rooms[0].polygon[2]", "outside the bounds");
        assert_error(|m| m.rooms[0].door_points[0] = [5.0, 5.0], "rooms[0].door_points[0]", "inside walls[0]");
        assert_error(|m| m.rooms[0].door_points[0] = [5.0, -1.0], "rooms[0].door_points[0]", "outside the bounds");
        assert_error(|m| m.rooms[0].door_points[0] = [f64::NAN, 1.0], "rooms[0].door_points[0]", "must be finite");
    }

    #[test]
    fn full_message_reads_well() {
        let mut m = base();
        m.walls[1].thickness_m = -0.1;
        let e = m.validate().unwrap_err();
        assert_eq!(e.to_string(), "map 'test': walls[1].thickness_m: must be > 0, got -0.1");
    }

    #[test]
    fn anchors_on_faces_and_corners_are_valid() {
        let mut m = base();
        m.anchors[0].position = [4.9, 5.0]; // on wall 0's west face, at the end of wall 1
        m.anchors[1].position = [6.0, 8.0]; // a vertex of the polygon
        m.validate().unwrap();
        m.anchors[1].position = [2.5, 2.0]; // on the circle
        m.validate().unwrap();
    }

    const RON_OK: &str = r#"// a tiny map
(
    name: "tiny",
    bounds: (min: (0.0, 0.0), max: (4.0, 3.0)),
    walls: [ (a: (0.0, 1.0), b: (4.0, 1.0), thickness_m: 0.1) ],
    obstacles: [ Circle(center: (2.0, 2.0), radius_m: 0.25), Polygon(points: [(0, 2), (1, 2), (1, 3)]) ],
    anchors: [ (name: "a", position: (0.0, 0.0)) ],
)"#;

    #[test]
    fn ron_round_trip_and_defaults() {
        let w = World::from_ron_str(RON_OK, "tiny.ron").unwrap();
        assert_eq!(w.obstacles().len(), 2);
        assert_eq!(w.anchors()[0].height_m, 0.0, "height defaults to 0");
        assert!(w.rooms().is_empty(), "rooms default to empty");
        let text = ron::ser::to_string_pretty(w.map(), ron::ser::PrettyConfig::default()).unwrap();
        let back = World::from_ron_str(&text, "again.ron").unwrap();
        assert_eq!(back.map(), w.map());
    }

    #[test]
    fn ron_errors_carry_origin_line_and_column() {
        // Unknown field on line 4, column 5.
        let src = "(\n    name: \"x\",\n    bounds: (min: (0.0, 0.0), max: (1.0, 1.0)),\n    wals: [],\n)";
        match World::from_ron_str(src, "worlds/maps/x.ron").unwrap_err() {
            WorldError::Parse { origin, line, column, message } => {
                assert_eq!(origin, "worlds/maps/x.ron");
                assert_eq!(line, 4);
                assert_eq!(column, 5);
                assert!(message.contains("wals"), "{message}");
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
        // A syntax error: missing comma on line 3.
        let src = "(\n    name: \"x\"\n    bounds: (min: (0.0, 0.0), max: (1.0, 1.0)),\n    walls: [],\n)";
        let e = World::from_ron_str(src, "x.ron").unwrap_err();
        assert!(e.to_string().starts_with("x.ron:3:"), "{e}");
        // Missing required field.
        let e = World::from_ron_str("(name: \"x\", walls: [])", "x.ron").unwrap_err();
        assert!(e.to_string().contains("bounds"), "{e}");
        // Unknown field inside an obstacle variant.
        let src = "(name: \"x\", bounds: (min: (0.0, 0.0), max: (1.0, 1.0)), walls: [],\n obstacles: [Circle(center: (0.5, 0.5), radius: 0.1)])";
        let e = World::from_ron_str(src, "x.ron").unwrap_err();
        assert!(matches!(e, WorldError::Parse { line: 2, .. }), "{e:?}");
        assert!(e.to_string().contains("radius"), "{e}");
        // Validation errors from a file carry the file name and the field path.
        let src = RON_OK.replace("thickness_m: 0.1", "thickness_m: -0.1");
        let e = World::from_ron_str(&src, "tiny.ron").unwrap_err();
        assert_eq!(e.to_string(), "tiny.ron: walls[0].thickness_m: must be > 0, got -0.1");
    }
}
