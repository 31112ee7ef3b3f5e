//! Route geometry (lines and arcs) and the human-like speed profile along it: start and stop
//! at rest, accelerate and brake at a bounded rate, slow down in turns so that the lateral
//! acceleration stays bounded, and sample the motion every `dt_s`.

use crate::paths::{PathSample, RecordedPath};

/// Arc-length step of the speed profile, metres. Fine enough that the profile's piecewise
/// constant acceleration between nodes is indistinguishable from the continuous one at the
/// 0.2 s sampling (1 m/s covers 4 nodes per sample).
const DS_M: f64 = 0.05;

/// Heading changes between consecutive pieces larger than this (rad) are corners the walker
/// must stop at (no arc could be fitted); smaller ones are rounding.
const SHARP_CORNER_RAD: f64 = 1e-3;

/// A piece of a route.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Piece {
    /// The segment a-b.
    Line { a: [f64; 2], b: [f64; 2] },
    /// An arc of `radius_m` around `center`, from angle `start_rad` through `sweep_rad`
    /// (positive counter-clockwise).
    Arc { center: [f64; 2], radius_m: f64, start_rad: f64, sweep_rad: f64 },
}

impl Piece {
    pub(crate) fn length_m(&self) -> f64 {
        match *self {
            Piece::Line { a, b } => (b[0] - a[0]).hypot(b[1] - a[1]),
            Piece::Arc { radius_m, sweep_rad, .. } => radius_m * sweep_rad.abs(),
        }
    }

    /// The point at fraction `u` in [0, 1] of the piece.
    pub(crate) fn point(&self, u: f64) -> [f64; 2] {
        match *self {
            Piece::Line { a, b } => [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])],
            Piece::Arc { center, radius_m, start_rad, sweep_rad } => {
                let th = start_rad + u * sweep_rad;
                [center[0] + radius_m * th.cos(), center[1] + radius_m * th.sin()]
            }
        }
    }

    /// Direction of motion at fraction `u`, radians.
    fn heading(&self, u: f64) -> f64 {
        match *self {
            Piece::Line { a, b } => (b[1] - a[1]).atan2(b[0] - a[0]),
            Piece::Arc { start_rad, sweep_rad, .. } => {
                start_rad + u * sweep_rad + std::f64::consts::FRAC_PI_2.copysign(sweep_rad)
            }
        }
    }

    /// Radius of curvature (infinite for lines).
    fn radius_m(&self) -> f64 {
        match *self {
            Piece::Line { .. } => f64::INFINITY,
            Piece::Arc { radius_m, .. } => radius_m,
        }
    }
}

/// Limits of the walker's motion.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Motion {
    /// Cruise speed on straight stretches, m/s.
    pub(crate) cruise_mps: f64,
    /// Forward acceleration and braking bound, m/s^2.
    pub(crate) accel_mps2: f64,
    /// Lateral (centripetal) acceleration bound in turns, m/s^2: the speed on an arc of radius
    /// R is at most sqrt(a R).
    pub(crate) lateral_accel_mps2: f64,
}

/// Dense nodes along a route with their speed limits. Node `i > 0` ends the interval from
/// node `i - 1`, which lies on piece `piece[i]` from fraction `u_from[i]` to `u[i]`.
struct Nodes {
    points: Vec<[f64; 2]>,
    limit_mps: Vec<f64>,
    piece: Vec<usize>,
    u_from: Vec<f64>,
    u: Vec<f64>,
}

fn densify(pieces: &[Piece], motion: &Motion) -> Nodes {
    let turn_limit = |r: f64| (motion.lateral_accel_mps2 * r).sqrt().min(motion.cruise_mps);
    let mut points = Vec::new();
    let mut limit_mps: Vec<f64> = Vec::new();
    let (mut piece_of, mut u_from, mut u_to) = (Vec::new(), Vec::new(), Vec::new());
    for (k, piece) in pieces.iter().enumerate() {
        let n = ((piece.length_m() / DS_M).ceil() as usize).max(1);
        let lim = turn_limit(piece.radius_m());
        if k == 0 {
            points.push(piece.point(0.0));
            limit_mps.push(lim);
            piece_of.push(0);
            u_from.push(0.0);
            u_to.push(0.0);
        } else {
            // The junction with the previous piece: the stricter limit, or a stop at a corner.
            let prev = &pieces[k - 1];
            let turn = crate::geometry::wrap_angle(piece.heading(0.0) - prev.heading(1.0)).abs();
            let last = limit_mps.len() - 1;
            limit_mps[last] = if turn > SHARP_CORNER_RAD { 0.0 } else { limit_mps[last].min(lim) };
        }
        for i in 1..=n {
            points.push(piece.point(i as f64 / n as f64));
            limit_mps.push(lim);
            piece_of.push(k);
            u_from.push((i - 1) as f64 / n as f64);
            u_to.push(i as f64 / n as f64);
        }
    }
    Nodes { points, limit_mps, piece: piece_of, u_from, u: u_to }
}

/// Walks `pieces` from rest to rest within `motion`'s limits and samples the position at
/// `t = k dt_s`, k = 0..=N, the last sample being the first at or after the arrival (at the
/// end point). An empty route gives an empty path.
pub(crate) fn walk(id: u32, pieces: &[Piece], motion: &Motion, dt_s: f64) -> RecordedPath {
    if pieces.is_empty() {
        return RecordedPath { id, samples: Vec::new() };
    }
    let nodes = densify(pieces, motion);
    let (points, limit_mps) = (&nodes.points, nodes.limit_mps);
    let n = points.len();
    // Arc lengths of the intervals (on an arc, slightly longer than the chord between nodes).
    let ds: Vec<f64> = (1..n).map(|i| (nodes.u[i] - nodes.u_from[i]) * pieces[nodes.piece[i]].length_m()).collect();
    // Forward (acceleration) and backward (braking) passes: v^2 grows by at most 2 a ds.
    let mut v = limit_mps;
    v[0] = 0.0;
    v[n - 1] = 0.0;
    let two_a = 2.0 * motion.accel_mps2;
    for i in 1..n {
        v[i] = v[i].min((v[i - 1] * v[i - 1] + two_a * ds[i - 1]).sqrt());
    }
    for i in (0..n - 1).rev() {
        v[i] = v[i].min((v[i + 1] * v[i + 1] + two_a * ds[i]).sqrt());
    }
    // Node times with constant acceleration between nodes: dt = 2 ds / (v_i + v_{i+1}).
    let mut t = vec![0.0; n];
    for i in 0..n - 1 {
        let sum = v[i] + v[i + 1];
        let step = if sum > 1e-12 { 2.0 * ds[i] / sum } else { (2.0 * ds[i] / motion.accel_mps2).sqrt() };
        t[i + 1] = t[i] + step;
    }
    let total = t[n - 1];
    // 1e-9 s: an arrival exactly on a sampling instant is not pushed to the next one by rounding.
    let last_k = ((total / dt_s) - 1e-9).ceil().max(0.0) as usize;
    let mut samples = Vec::with_capacity(last_k + 1);
    let mut i = 0;
    for k in 0..=last_k {
        let tk = k as f64 * dt_s;
        let p = if tk >= total {
            points[n - 1]
        } else {
            while i + 1 < n - 1 && t[i + 1] <= tk {
                i += 1;
            }
            let tau = tk - t[i];
            let span = t[i + 1] - t[i];
            let acc = if span > 0.0 { (v[i + 1] - v[i]) / span } else { 0.0 };
            let s = v[i] * tau + 0.5 * acc * tau * tau;
            let f = if ds[i] > 0.0 { (s / ds[i]).clamp(0.0, 1.0) } else { 0.0 };
            // On the piece itself, not on the chord between nodes: a sample on the chord of an
            // arc would turn the smooth turn into a polygon whose corners (a heading step of
            // DS_M / R at every node) the replay's interpolant reproduces, at 100 Hz sampling,
            // as yaw-rate spikes of tens of rad/s.
            let (u0, u1) = (nodes.u_from[i + 1], nodes.u[i + 1]);
            pieces[nodes.piece[i + 1]].point(u0 + f * (u1 - u0))
        };
        samples.push(PathSample { t_s: tk, x_m: p[0], y_m: p[1] });
    }
    RecordedPath { id, samples }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    const MOTION: Motion = Motion { cruise_mps: 1.0, accel_mps2: 0.5, lateral_accel_mps2: 0.36 };

    fn speeds(p: &RecordedPath, dt: f64) -> Vec<f64> {
        p.samples.windows(2).map(|w| (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m) / dt).collect()
    }

    #[test]
    fn straight_walk_is_a_trapezoid() {
        let line = [Piece::Line { a: [0.0, 0.0], b: [10.0, 0.0] }];
        let p = walk(3, &line, &MOTION, 0.2);
        // 2 s to accelerate (1 m), 8 m cruising (8 s), 2 s braking: 12 s, 61 samples.
        assert_eq!(p.id, 3);
        assert_eq!(p.samples.len(), 61);
        assert!((p.samples[60].t_s - 12.0).abs() < 1e-12);
        assert_eq!(p.samples[60].position(), [10.0, 0.0]);
        // At t = 1 s, s = a t^2 / 2 = 0.25 m; at t = 6 s, 1 + 4 = 5 m. The node discretisation
        // (5 cm, constant acceleration between nodes) is exact for a constant acceleration.
        assert!((p.samples[5].x_m - 0.25).abs() < 1e-9, "{}", p.samples[5].x_m);
        assert!((p.samples[30].x_m - 5.0).abs() < 1e-9);
        let v = speeds(&p, 0.2);
        assert!(v.iter().all(|&s| s <= 1.0 + 1e-9));
        // Speed changes by at most a dt = 0.1 m/s between sample intervals (+ rounding).
        assert!(v.windows(2).all(|w| (w[1] - w[0]).abs() <= 0.1 + 1e-9));
    }

    #[test]
    fn tight_arcs_slow_down_and_sharp_corners_stop() {
        // A quarter circle of radius 0.5 m between two straight 5 m legs.
        let r = 0.5;
        let route = [
            Piece::Line { a: [0.0, 0.0], b: [5.0, 0.0] },
            Piece::Arc { center: [5.0, r], radius_m: r, start_rad: -FRAC_PI_2, sweep_rad: FRAC_PI_2 },
            Piece::Line { a: [5.0 + r, r], b: [5.0 + r, 5.0] },
        ];
        let p = walk(0, &route, &MOTION, 0.2);
        let v = speeds(&p, 0.2);
        // Where the samples are on the arc, the speed is at most sqrt(0.36 * 0.5) = 0.424 m/s
        // (chord over a 0.2 s interval: within 1 mm/s of the arc speed).
        let mut on_arc = 0;
        for (k, w) in p.samples.windows(2).enumerate() {
            let inside = |s: &PathSample| s.x_m > 5.0 + 1e-6 && s.y_m < r - 1e-6;
            if inside(&w[0]) && inside(&w[1]) {
                on_arc += 1;
                assert!(v[k] <= 0.4243 + 1e-3, "{k}: {}", v[k]);
            }
        }
        assert!(on_arc >= 3, "the arc is sampled ({on_arc} intervals)");
        // A sharp right angle: the walker stops at the corner.
        let corner = [Piece::Line { a: [0.0, 0.0], b: [4.0, 0.0] }, Piece::Line { a: [4.0, 0.0], b: [4.0, 4.0] }];
        let p = walk(0, &corner, &MOTION, 0.2);
        // Each 4 m leg: 2 s up to speed (1 m), 2 m cruising (2 s), 2 s braking (1 m) = 6 s; the
        // sample at t = 6 s is the corner itself.
        assert!((p.samples[30].x_m - 4.0).abs() < 1e-9 && p.samples[30].y_m.abs() < 1e-9);
        assert_eq!(p.samples.len(), 61);
    }

    #[test]
    fn samples_lie_on_the_arcs_and_turn_smoothly_at_a_fine_rate() {
        // A half circle of radius 0.5 m sampled every 10 ms: on the chords between the 5 cm
        // nodes the heading would step by 0.1 rad at every node and hold in between.
        let (r, dt) = (0.5, 0.01);
        let route = [
            Piece::Line { a: [0.0, 0.0], b: [2.0, 0.0] },
            Piece::Arc { center: [2.0, r], radius_m: r, start_rad: -FRAC_PI_2, sweep_rad: std::f64::consts::PI },
            Piece::Line { a: [2.0, 2.0 * r], b: [0.0, 2.0 * r] },
        ];
        let p = walk(0, &route, &MOTION, dt);
        let on_arc: Vec<&PathSample> = p.samples.iter().filter(|s| s.x_m > 2.0 + 1e-9).collect();
        assert!(on_arc.len() > 100, "{} samples on the arc", on_arc.len());
        for s in &on_arc {
            assert!(((s.x_m - 2.0).hypot(s.y_m - r) - r).abs() < 1e-12, "({}, {}) is off the arc", s.x_m, s.y_m);
        }
        // The chord heading turns by v dt / R per sample (at most 0.424 * 0.01 / 0.5 = 8.5 mrad
        // at the arc's speed limit sqrt(0.36 * 0.5)), never by a node's 0.1 rad step.
        let heading: Vec<f64> =
            p.samples.windows(2).map(|w| (w[1].y_m - w[0].y_m).atan2(w[1].x_m - w[0].x_m)).collect();
        let step = heading.windows(2).map(|h| crate::geometry::wrap_angle(h[1] - h[0]).abs()).fold(0.0, f64::max);
        assert!(step <= 0.4243 * dt / r + 1e-6, "largest heading step {step} rad");
    }
}
