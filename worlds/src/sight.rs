//! A cache of [`World::line_of_sight`] for fixed targets seen from a moving origin, exact by
//! construction.
//!
//! Clause generation asks whether each landmark candidate in the camera's view is hidden, at
//! every sample of every path: at 100 Hz the camera moves about a centimetre between samples,
//! and the answer almost never changes. Each answer is stored with a *margin*, a distance the
//! origin may move while the answer provably stays the same:
//!
//! - **visible**: the segment origin-target keeps a distance `d` from every solid. Moving the
//!   origin by `delta` moves every point of the segment by at most `delta` (the point at the
//!   same parameter), so for `delta < d` the new segment still touches no solid;
//! - **hidden**: a point `q = o + t (p - o)` of the segment from the origin `o` to the target
//!   `p` lies `r` deep inside a convex solid piece (the middle of its chord). The new segment's
//!   point at the same parameter is `q + (1 - t) delta`-close to `q` (the target does not
//!   move), at least `r - (1 - t) delta` deep, and from there it must leave the piece before
//!   reaching the target (which is not inside it): its chord is at least that depth, more
//!   than the world's boundary tolerance while `delta < r / (1 - t)`. A wall near the target
//!   thus keeps a hidden answer for several times its half thickness.
//!
//! Margins are computed here from [`World::static_shapes`] and shrunk by [`SAFETY_M`], far
//! above the round-off of either computation; the answer itself always comes from
//! [`World::line_of_sight`], so a cached answer is the one the world would give. A test checks
//! this on random walks through the shipped worlds.

use crate::world::{StaticShape, World};

/// What every margin is shrunk by: the geometry here and parry's disagree by round-off of
/// order 1e-15 m on coordinates of order 100 m; a nanometre of chord is the world's own
/// tolerance. 1e-7 m leaves orders of magnitude on both.
pub const SAFETY_M: f64 = 1e-7;

/// A visible answer is kept for at most this much origin motion, m: looking for solids
/// farther than this from the segment would cost more than it saves.
pub const MAX_CLEAR_MARGIN_M: f64 = 1.0;

/// A convex solid piece with its bounding box.
#[derive(Clone, Debug)]
enum Piece {
    /// Vertices counter-clockwise.
    Polygon {
        points: Vec<[f64; 2]>,
        /// `1 / |edge i|` (edge i from point i to the next; 0 for a degenerate edge).
        inv_len: Vec<f64>,
        min: [f64; 2],
        max: [f64; 2],
    },
    Circle {
        center: [f64; 2],
        radius_m: f64,
        min: [f64; 2],
        max: [f64; 2],
    },
}

impl Piece {
    fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        match self {
            Piece::Polygon { min, max, .. } | Piece::Circle { min, max, .. } => (*min, *max),
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Entry {
    origin: [f64; 2],
    /// Negative: nothing cached.
    margin_m: f64,
    visible: bool,
}

/// Cached [`World::line_of_sight`] from a moving origin to targets `0..n` (one entry per
/// target index; a target's position must not change between calls).
#[derive(Clone, Debug)]
pub struct SightCache<'w> {
    world: &'w World,
    pieces: Vec<Piece>,
    entries: Vec<Entry>,
    /// Calls answered from the cache and calls that asked the world (for benchmarks).
    hits: u64,
    misses: u64,
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}
fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}
fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}
fn norm(a: [f64; 2]) -> f64 {
    // `sqrt` of the sum instead of `hypot`: within an ulp of it (no overflow at map scales),
    // several times cheaper, and every margin carries [`SAFETY_M`] of slack.
    dot(a, a).sqrt()
}

/// Distance from `p` to the segment a-b.
fn point_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    point_segment2(p, a, b).sqrt()
}

/// Squared distance from `p` to the segment a-b.
fn point_segment2(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ab = sub(b, a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 { (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let d = sub(p, [a[0] + t * ab[0], a[1] + t * ab[1]]);
    dot(d, d)
}

/// Whether the segments a-b and c-d meet (touching counts).
fn segments_meet(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let d1 = cross(sub(b, a), sub(c, a));
    let d2 = cross(sub(b, a), sub(d, a));
    let d3 = cross(sub(d, c), sub(a, c));
    let d4 = cross(sub(d, c), sub(b, c));
    (d1 * d2 <= 0.0) && (d3 * d4 <= 0.0)
}

/// Squared distance between the segments a-b and c-d (0 when they meet).
fn segment_segment2(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> f64 {
    if segments_meet(a, b, c, d) {
        return 0.0;
    }
    point_segment2(a, c, d).min(point_segment2(b, c, d)).min(point_segment2(c, a, b)).min(point_segment2(d, a, b))
}

/// Inward distance of `q` from the edges of a counter-clockwise convex polygon: positive
/// inside (the depth), negative outside.
fn polygon_depth(points: &[[f64; 2]], inv_len: &[f64], q: [f64; 2]) -> f64 {
    let mut depth = f64::INFINITY;
    for i in 0..points.len() {
        let (a, b) = (points[i], points[(i + 1) % points.len()]);
        if inv_len[i] > 0.0 {
            depth = depth.min(cross(sub(b, a), sub(q, a)) * inv_len[i]);
        }
    }
    depth
}

impl<'w> SightCache<'w> {
    /// An empty cache over `world` for targets `0..targets`.
    pub fn new(world: &'w World, targets: usize) -> Self {
        let pieces = world
            .static_shapes()
            .into_iter()
            .map(|s| match s {
                StaticShape::Box { center, half_extents, angle_rad } => {
                    let (sin, cos) = angle_rad.sin_cos();
                    let corner = |sx: f64, sy: f64| {
                        let (x, y) = (sx * half_extents[0], sy * half_extents[1]);
                        [center[0] + cos * x - sin * y, center[1] + sin * x + cos * y]
                    };
                    polygon(vec![corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0)])
                }
                StaticShape::Circle { center, radius_m } => Piece::Circle {
                    center,
                    radius_m,
                    min: [center[0] - radius_m, center[1] - radius_m],
                    max: [center[0] + radius_m, center[1] + radius_m],
                },
                StaticShape::ConvexPolygon { points } => polygon(points),
            })
            .collect();
        let empty = Entry { origin: [0.0; 2], margin_m: -1.0, visible: false };
        Self { world, pieces, entries: vec![empty; targets], hits: 0, misses: 0 }
    }

    /// `world.line_of_sight(origin, target_point)` for target `target` (whose position is
    /// `target_point`, the same at every call). An index beyond the cache's targets is asked
    /// of the world directly.
    pub fn line_of_sight(&mut self, target: u32, origin: [f64; 2], target_point: [f64; 2]) -> bool {
        let Some(entry) = self.entries.get(target as usize).copied() else {
            return self.world.line_of_sight(origin, target_point);
        };
        // Squared distance against the squared margin: no square root per call; the margin
        // (shrunk by [`SAFETY_M`]) absorbs the ulps either side.
        let moved = sub(origin, entry.origin);
        if entry.margin_m > 0.0 && dot(moved, moved) < entry.margin_m * entry.margin_m {
            self.hits += 1;
            return entry.visible;
        }
        self.misses += 1;
        let visible = self.world.line_of_sight(origin, target_point);
        let margin = if !(origin[0].is_finite() && origin[1].is_finite()) {
            -1.0
        } else if visible {
            self.clear_margin(origin, target_point)
        } else {
            self.hidden_margin(origin, target_point)
        };
        self.entries[target as usize] = Entry { origin, margin_m: margin - SAFETY_M, visible };
        visible
    }

    /// Calls answered from the cache and calls that asked the world.
    pub fn stats(&self) -> (u64, u64) {
        (self.hits, self.misses)
    }

    /// A lower bound on the distance from the segment a-b to every solid, capped at
    /// [`MAX_CLEAR_MARGIN_M`].
    fn clear_margin(&self, a: [f64; 2], b: [f64; 2]) -> f64 {
        let mut margin = MAX_CLEAR_MARGIN_M;
        for piece in &self.pieces {
            let (min, max) = piece.bounds();
            // Pieces whose box is `margin` away from the segment's box cannot lower it.
            if min[0] > a[0].max(b[0]) + margin
                || max[0] < a[0].min(b[0]) - margin
                || min[1] > a[1].max(b[1]) + margin
                || max[1] < a[1].min(b[1]) - margin
            {
                continue;
            }
            let d = match piece {
                Piece::Circle { center, radius_m, .. } => point_segment(*center, a, b) - radius_m,
                Piece::Polygon { points, inv_len, .. } => {
                    if polygon_depth(points, inv_len, a) >= 0.0 {
                        0.0
                    } else {
                        // One square root per piece: the root of the least squared distance.
                        (0..points.len())
                            .map(|i| segment_segment2(a, b, points[i], points[(i + 1) % points.len()]))
                            .fold(f64::INFINITY, f64::min)
                            .sqrt()
                    }
                }
            };
            margin = margin.min(d);
            if margin <= 0.0 {
                return 0.0;
            }
        }
        margin
    }

    /// The largest origin motion that a chord middle of the segment a-b inside a convex piece
    /// not holding `b` certifies (its depth over its parameter's distance from `b`, see the
    /// module doc; 0 when none is found: then nothing is cached).
    fn hidden_margin(&self, a: [f64; 2], b: [f64; 2]) -> f64 {
        let mut best = 0.0f64;
        let d = sub(b, a);
        for piece in &self.pieces {
            let (min, max) = piece.bounds();
            if min[0] > a[0].max(b[0]) || max[0] < a[0].min(b[0]) || min[1] > a[1].max(b[1]) || max[1] < a[1].min(b[1])
            {
                continue;
            }
            // The parameter interval [t0, t1] of the segment inside the piece.
            let (t0, t1) = match piece {
                Piece::Circle { center, radius_m, .. } => {
                    let f = sub(a, *center);
                    let (qa, qb, qc) = (dot(d, d), 2.0 * dot(f, d), dot(f, f) - radius_m * radius_m);
                    let disc = qb * qb - 4.0 * qa * qc;
                    if qa <= 0.0 || disc <= 0.0 {
                        continue;
                    }
                    let s = disc.sqrt();
                    (((-qb - s) / (2.0 * qa)).max(0.0), ((-qb + s) / (2.0 * qa)).min(1.0))
                }
                Piece::Polygon { points, .. } => {
                    // Cyrus-Beck clipping against each edge's inner half-plane.
                    let (mut t0, mut t1) = (0.0f64, 1.0f64);
                    let mut empty = false;
                    for i in 0..points.len() {
                        let (p, q) = (points[i], points[(i + 1) % points.len()]);
                        let e = sub(q, p);
                        // Inside: cross(e, x - p) >= 0; along the segment: num + t den.
                        let num = cross(e, sub(a, p));
                        let den = cross(e, d);
                        if den == 0.0 {
                            if num < 0.0 {
                                empty = true;
                                break;
                            }
                        } else {
                            let t = -num / den;
                            if den > 0.0 {
                                t0 = t0.max(t);
                            } else {
                                t1 = t1.min(t);
                            }
                        }
                    }
                    if empty {
                        continue;
                    }
                    (t0, t1)
                }
            };
            if t1 <= t0 {
                continue;
            }
            let depth = |q: [f64; 2]| match piece {
                Piece::Circle { center, radius_m, .. } => radius_m - norm(sub(q, *center)),
                Piece::Polygon { points, inv_len, .. } => polygon_depth(points, inv_len, q),
            };
            if depth(b) > -SAFETY_M {
                // The target is inside or on this piece: the chord argument does not hold.
                continue;
            }
            let tm = 0.5 * (t0 + t1);
            // The point at parameter `tm` from the origin moves by `(1 - tm) delta` when the
            // origin moves by `delta` (the target stays): its depth lasts `1 / (1 - tm)` times
            // longer. [`SAFETY_M`] comes off the depth before the division, so that the
            // rounding of the quotient stays inside the slack.
            let from_target = 1.0 - tm;
            let q = [a[0] + tm * d[0], a[1] + tm * d[1]];
            let r = depth(q) - SAFETY_M;
            if r > 0.0 && from_target > 0.0 {
                best = best.max(r / from_target);
            }
            if let Piece::Polygon { points, inv_len, .. } = piece {
                best = best.max(shadow_margin(points, inv_len, q, r, a, b));
            }
        }
        best
    }
}

/// How far the origin `a` may move while the segment to the target `b` still crosses the
/// half-size copy `Q = q + (P - q) / 2` of the convex polygon `P` about its chord middle `q`
/// (depth `r` in `P`, `b` outside `P`); 0 when this does not certify more.
///
/// Every point of `Q` is at least `r / 2` deep in `P` (depth is concave and `q` is `r` deep),
/// so a segment to `b` through `Q` has a chord of at least `r / 2` in `P` before it leaves
/// towards `b`: hidden. The origins whose segment to `b` meets `Q` are the points of the cone
/// from `b` over `Q` that lie beyond `Q`; `a` is one (its segment passes `q`), and so is every
/// point closer to `a` than both sides of the cone and than `Q` itself (to leave that region
/// a path must cross a side or pass through `Q`). Behind a long wall the sides are far: the
/// answer lasts for metres where the chord depth alone gives half the wall's thickness.
fn shadow_margin(points: &[[f64; 2]], inv_len: &[f64], q: [f64; 2], r: f64, a: [f64; 2], b: [f64; 2]) -> f64 {
    // r (already less SAFETY_M) / 2 must stay far above the world's boundary tolerance (a NaN
    // depth gives no margin either).
    if r.is_nan() || r <= 4.0 * SAFETY_M || points.len() < 3 {
        return 0.0;
    }
    let half = |v: [f64; 2]| [0.5 * (v[0] + q[0]), 0.5 * (v[1] + q[1])];
    let n = points.len();
    // `a` outside Q: its distance to Q is the least distance to Q's edges.
    let mut outside = false;
    let mut to_q = f64::INFINITY;
    for i in 0..n {
        let (u, v) = (half(points[i]), half(points[(i + 1) % n]));
        if inv_len[i] > 0.0 && cross(sub(v, u), sub(a, u)) < 0.0 {
            outside = true;
        }
        to_q = to_q.min(point_segment2(a, u, v));
    }
    if !outside {
        return 0.0;
    }
    // The sides of the cone: the lines from b through Q's vertices of extreme angle seen from
    // b, measured from the direction of q (Q spans less than pi from b, q inside it).
    let axis = sub(q, b);
    let (mut lo, mut hi) = ((f64::INFINITY, [0.0; 2]), (f64::NEG_INFINITY, [0.0; 2]));
    for &v in points {
        let w = sub(half(v), b);
        let angle = cross(axis, w).atan2(dot(axis, w));
        if angle < lo.0 {
            lo = (angle, w);
        }
        if angle > hi.0 {
            hi = (angle, w);
        }
    }
    let to_line = |w: [f64; 2]| {
        let len = norm(w);
        if len > 0.0 { cross(w, sub(a, b)).abs() / len } else { 0.0 }
    };
    let margin = to_q.sqrt().min(to_line(lo.1)).min(to_line(hi.1));
    if margin.is_finite() { margin } else { 0.0 }
}

fn polygon(points: Vec<[f64; 2]>) -> Piece {
    let mut min = [f64::INFINITY; 2];
    let mut max = [f64::NEG_INFINITY; 2];
    for p in &points {
        min = [min[0].min(p[0]), min[1].min(p[1])];
        max = [max[0].max(p[0]), max[1].max(p[1])];
    }
    let inv_len = (0..points.len())
        .map(|i| {
            let len = norm(sub(points[(i + 1) % points.len()], points[i]));
            if len > 0.0 { 1.0 / len } else { 0.0 }
        })
        .collect();
    Piece::Polygon { points, inv_len, min, max }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random walks of 1 cm steps through each shipped world, to fixed random targets: the
    /// cache gives the world's answer at every step, and answers most from the cache.
    #[test]
    fn cached_answers_are_the_worlds() {
        for name in ["floor", "corridor", "uwb_hall", "walker_lab"] {
            let Ok(world) = World::builtin(name) else { continue };
            let b = *world.bounds();
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let draw =
                |rng: &mut ChaCha8Rng| [rng.random_range(b.min[0]..b.max[0]), rng.random_range(b.min[1]..b.max[1])];
            let targets: Vec<[f64; 2]> = (0..40).map(|_| draw(&mut rng)).collect();
            let mut cache = SightCache::new(&world, targets.len());
            let mut p = draw(&mut rng);
            let mut heading: f64 = 0.0;
            let (mut agree, mut total) = (0usize, 0usize);
            for step in 0..20_000 {
                heading += rng.random_range(-0.05..0.05);
                // Mostly 1 cm steps, every fourth one up to 10 cm and every 64th up to 1.5 m
                // (shadow margins last metres): margins are crossed by small and large moves.
                let len = match step % 64 {
                    63 => rng.random_range(0.0..1.5),
                    s if s % 4 == 3 => rng.random_range(0.0..0.1),
                    _ => 0.01,
                };
                p = [
                    (p[0] + len * heading.cos()).clamp(b.min[0], b.max[0]),
                    (p[1] + len * heading.sin()).clamp(b.min[1], b.max[1]),
                ];
                for (i, &t) in targets.iter().enumerate() {
                    total += 1;
                    agree += usize::from(cache.line_of_sight(i as u32, p, t) == world.line_of_sight(p, t));
                }
            }
            assert_eq!(agree, total, "{name}");
            let (hits, misses) = cache.stats();
            assert!(hits > 5 * misses, "{name}: {hits} hits, {misses} misses");
        }
    }
}
