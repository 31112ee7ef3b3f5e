//! Waypoint paths: a polyline smoothed into lines and circular arcs, with a time-optimal speed
//! profile under speed, forward-acceleration and lateral-acceleration bounds (thesis 6.5).

use super::{DriveError, Reference, SpeedLimits};
use crate::kinematics::arc_step;
use locus_worlds::{Pose, wrap_angle};
use std::f64::consts::PI;

/// Turns sharper than `pi - REVERSAL_MARGIN_RAD` have no usable fillet (its radius and speed
/// go to zero): they are rejected with a clear error instead.
const REVERSAL_MARGIN_RAD: f64 = 1e-3;
/// Consecutive points closer than this are merged (a repeated waypoint).
const DUPLICATE_M: f64 = 1e-9;

/// A piece of constant curvature starting at `start`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Segment {
    pub start: Pose,
    /// Signed curvature in 1/m (positive = left turn).
    pub curvature: f64,
    pub length_m: f64,
    /// Arc length at the start of the segment along the whole path.
    pub s0_m: f64,
}

impl Segment {
    /// The pose `u` metres into the segment.
    pub(crate) fn pose_at(&self, u: f64) -> Pose {
        arc_step(&self.start, u, self.curvature * u)
    }
}

/// A knot of the speed profile: `v^2` is linear in `s` between knots (constant acceleration).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Knot {
    pub t_s: f64,
    pub s_m: f64,
    pub v_mps: f64,
    /// Acceleration on the piece that starts at this knot.
    pub accel_mps2: f64,
}

/// A smoothed waypoint path with its speed profile.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct WaypointPath {
    pub segments: Vec<Segment>,
    pub knots: Vec<Knot>,
}

fn unit(from: [f64; 2], to: [f64; 2]) -> ([f64; 2], f64) {
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let len = dx.hypot(dy);
    ([dx / len, dy / len], len)
}

fn push_line(segments: &mut Vec<Segment>, from: [f64; 2], to: [f64; 2]) {
    let (d, len) = unit(from, to);
    if len > DUPLICATE_M {
        segments.push(Segment {
            start: Pose::new(from[0], from[1], d[1].atan2(d[0])),
            curvature: 0.0,
            length_m: len,
            s0_m: 0.0,
        });
    }
}

impl WaypointPath {
    /// Builds the path from `start` through `points` (see [`super::Drive::waypoints`]).
    pub fn new(
        start: &Pose,
        points: &[[f64; 2]],
        limits: &SpeedLimits,
        corner_radius_m: f64,
    ) -> Result<Self, DriveError> {
        let segments = smooth(start, points, corner_radius_m)?;
        let knots = speed_profile(&segments, limits, None);
        Ok(Self { segments, knots })
    }

    /// Recomputes the speed profile under `limits` and, when given, `|v kappa| <=
    /// max_yaw_rate_radps` on every segment.
    pub fn replan(&mut self, limits: &SpeedLimits, max_yaw_rate_radps: Option<f64>) {
        self.knots = speed_profile(&self.segments, limits, max_yaw_rate_radps);
    }
}

/// The polyline from `start` through `points` smoothed into lines and circular arcs: a lead-in
/// arc when the start heading does not point at the first waypoint, and a fillet of
/// `corner_radius_m` (less where a leg is short) at every corner. Arc lengths `s0_m` are set.
pub(crate) fn smooth(start: &Pose, points: &[[f64; 2]], corner_radius_m: f64) -> Result<Vec<Segment>, DriveError> {
    {
        let mut vertices = vec![start.position()];
        // Index into `points` of each vertex after the start (for error messages).
        let mut index = vec![0];
        for (i, p) in points.iter().enumerate() {
            let last = vertices[vertices.len() - 1];
            if (p[0] - last[0]).hypot(p[1] - last[1]) > DUPLICATE_M {
                vertices.push(*p);
                index.push(i);
            }
        }
        if vertices.len() < 2 {
            return Err(DriveError::TooFewPoints {
                what: "waypoints (after the start position and repeated points are merged)",
                need: 2,
                got: vertices.len(),
            });
        }
        let mut segments = Vec::new();
        // Lead-in: if the start heading does not point at the first waypoint, turn towards it
        // on a circle and leave it on the tangent through that waypoint (a Dubins-like CS
        // path), so the reference starts at the robot's pose and heading.
        let (d0, len0) = unit(vertices[0], vertices[1]);
        let (hs, hc) = start.theta_rad.sin_cos();
        let misalign = wrap_angle(d0[1].atan2(d0[0]) - start.theta_rad);
        if misalign.abs() > 1e-9 {
            let sign = if misalign >= 0.0 { 1.0 } else { -1.0 };
            // R <= d/4 keeps the waypoint outside the circle with a tangent of >= d/sqrt(2).
            let r = corner_radius_m.min(0.25 * len0);
            let center = [vertices[0][0] - sign * r * hs, vertices[0][1] + sign * r * hc];
            let (dc, dist) = unit(center, vertices[1]);
            let beta = dc[1].atan2(dc[0]);
            let alpha = beta - sign * (r / dist).acos();
            let alpha0 = (vertices[0][1] - center[1]).atan2(vertices[0][0] - center[0]);
            let turn = (sign * (alpha - alpha0)).rem_euclid(2.0 * PI);
            segments.push(Segment { start: *start, curvature: sign / r, length_m: r * turn, s0_m: 0.0 });
            vertices[0] = [center[0] + r * alpha.cos(), center[1] + r * alpha.sin()];
        }
        // Corners: circular fillets tangent to both legs, radius corner_radius_m unless the
        // tangent length would exceed half of either leg.
        let mut cursor = vertices[0];
        for i in 1..vertices.len() - 1 {
            let (a, len_in) = unit(vertices[i - 1], vertices[i]);
            let (b, len_out) = unit(vertices[i], vertices[i + 1]);
            let delta = (a[0] * b[1] - a[1] * b[0]).atan2(a[0] * b[0] + a[1] * b[1]);
            if delta.abs() < 1e-12 {
                continue;
            }
            if delta.abs() > PI - REVERSAL_MARGIN_RAD {
                return Err(DriveError::Reversal { index: index[i], turn_deg: delta.abs().to_degrees() });
            }
            let tan_half = (0.5 * delta.abs()).tan();
            let tangent = (corner_radius_m * tan_half).min(0.5 * len_in.min(len_out));
            let r = tangent / tan_half;
            let p_in = [vertices[i][0] - a[0] * tangent, vertices[i][1] - a[1] * tangent];
            push_line(&mut segments, cursor, p_in);
            segments.push(Segment {
                start: Pose::new(p_in[0], p_in[1], a[1].atan2(a[0])),
                curvature: delta.signum() / r,
                length_m: r * delta.abs(),
                s0_m: 0.0,
            });
            cursor = [vertices[i][0] + b[0] * tangent, vertices[i][1] + b[1] * tangent];
        }
        push_line(&mut segments, cursor, vertices[vertices.len() - 1]);
        let mut s = 0.0;
        for seg in &mut segments {
            seg.s0_m = s;
            s += seg.length_m;
        }
        Ok(segments)
    }
}

impl WaypointPath {
    pub fn duration_s(&self) -> f64 {
        self.knots.last().map_or(0.0, |k| k.t_s)
    }

    pub fn length_m(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.s0_m + s.length_m)
    }

    /// The pose and curvature at arc length `s` (clamped to the path).
    pub fn at_arc_length(&self, s: f64) -> (Pose, f64) {
        let s = s.clamp(0.0, self.length_m());
        let i = self.segments.partition_point(|seg| seg.s0_m <= s).saturating_sub(1);
        let seg = &self.segments[i];
        (seg.pose_at((s - seg.s0_m).min(seg.length_m)), seg.curvature)
    }

    pub fn reference(&self, t_s: f64) -> Reference {
        let t = t_s.clamp(0.0, self.duration_s());
        let i = self.knots.partition_point(|k| k.t_s <= t).saturating_sub(1);
        let k = &self.knots[i];
        let tau = t - k.t_s;
        let (v, s) = if i + 1 < self.knots.len() {
            let next = &self.knots[i + 1];
            (
                (k.v_mps + k.accel_mps2 * tau).max(0.0),
                (k.s_m + k.v_mps * tau + 0.5 * k.accel_mps2 * tau * tau).min(next.s_m),
            )
        } else {
            (0.0, k.s_m)
        };
        let (pose, curvature) = self.at_arc_length(s);
        let accel = if i + 1 < self.knots.len() { k.accel_mps2 } else { 0.0 };
        Reference { pose, v_mps: v, omega_radps: v * curvature, accel_mps2: accel }
    }

    /// Samples for drawing: segment ends plus points every ~5 degrees on arcs.
    pub fn planned_path(&self) -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        for seg in &self.segments {
            let n = ((seg.length_m * seg.curvature.abs()) / 5f64.to_radians()).ceil().max(1.0) as usize;
            for j in 0..n {
                out.push(seg.pose_at(seg.length_m * j as f64 / n as f64).position());
            }
        }
        if let Some(seg) = self.segments.last() {
            out.push(seg.pose_at(seg.length_m).position());
        }
        out
    }
}

/// The time-optimal profile along `segments`: `v <= min(v_max, sqrt(a_lat / |kappa|),
/// w_max / |kappa|)` on each segment (`w_max` the yaw-rate cap, when given), `|dv/dt| <=
/// a_fwd`, at rest at both ends. Boundary speeds come from a forward and a backward pass;
/// inside a segment `v^2(u) = min(V^2, v_a^2 + 2 a u, v_b^2 + 2 a (l - u))` is piecewise
/// linear in `u`, so constant-acceleration pieces between its kinks are exact.
fn speed_profile(segments: &[Segment], limits: &SpeedLimits, max_yaw_rate_radps: Option<f64>) -> Vec<Knot> {
    let a = limits.max_forward_accel_mps2;
    let cap: Vec<f64> = segments
        .iter()
        .map(|s| {
            let k = s.curvature.abs();
            if k == 0.0 {
                limits.max_speed_mps
            } else {
                let yaw = max_yaw_rate_radps.map_or(f64::INFINITY, |w| w / k);
                limits.max_speed_mps.min((limits.max_lateral_accel_mps2 / k).sqrt()).min(yaw)
            }
        })
        .collect();
    let m = segments.len();
    // Squared speeds at the segment boundaries.
    let mut vb2 = vec![0.0; m + 1];
    for j in 1..m {
        vb2[j] = cap[j - 1].min(cap[j]).powi(2);
    }
    for j in 0..m {
        vb2[j + 1] = vb2[j + 1].min(vb2[j] + 2.0 * a * segments[j].length_m);
    }
    for j in (0..m).rev() {
        vb2[j] = vb2[j].min(vb2[j + 1] + 2.0 * a * segments[j].length_m);
    }
    // Kinks inside each segment: (s, v^2).
    let mut points: Vec<(f64, f64)> = vec![(0.0, 0.0)];
    for (j, seg) in segments.iter().enumerate() {
        let (va2, vbn2, cap2, l) = (vb2[j], vb2[j + 1], cap[j] * cap[j], seg.length_m);
        let u1 = (cap2 - va2) / (2.0 * a);
        let u2 = l - (cap2 - vbn2) / (2.0 * a);
        if u1 < u2 {
            points.push((seg.s0_m + u1, cap2));
            points.push((seg.s0_m + u2, cap2));
        } else {
            let u = ((vbn2 - va2 + 2.0 * a * l) / (4.0 * a)).clamp(0.0, l);
            points.push((seg.s0_m + u, (va2 + 2.0 * a * u).min(vbn2 + 2.0 * a * (l - u))));
        }
        points.push((seg.s0_m + l, vbn2));
    }
    let mut knots: Vec<Knot> = Vec::with_capacity(points.len());
    let mut t = 0.0;
    for w in 0..points.len() {
        let (s, v2) = points[w];
        if let Some(last) = knots.last()
            && s - last.s_m <= 1e-12
        {
            continue;
        }
        knots.push(Knot { t_s: t, s_m: s, v_mps: v2.max(0.0).sqrt(), accel_mps2: 0.0 });
        let Some(&(s_next, v2_next)) = points[w + 1..].iter().find(|p| p.0 - s > 1e-12) else {
            break;
        };
        let (v0, v1) = (v2.max(0.0).sqrt(), v2_next.max(0.0).sqrt());
        let ds = s_next - s;
        let last = knots.len() - 1;
        knots[last].accel_mps2 = (v1 * v1 - v0 * v0) / (2.0 * ds);
        t += 2.0 * ds / (v0 + v1);
    }
    knots
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> SpeedLimits {
        SpeedLimits { max_speed_mps: 1.5, max_forward_accel_mps2: 0.5, max_lateral_accel_mps2: 0.5 }
    }

    #[test]
    fn path_is_continuous_with_consistent_headings() {
        let start = Pose::new(0.0, 0.0, 1.0);
        let path = WaypointPath::new(&start, &[[10.0, 0.0], [10.0, 8.0], [0.0, 8.0], [3.0, 3.0]], &limits(), 0.5)
            .expect("valid");
        for w in path.segments.windows(2) {
            let end = w[0].pose_at(w[0].length_m);
            assert!((end.x_m - w[1].start.x_m).hypot(end.y_m - w[1].start.y_m) < 1e-9, "{end:?} vs {:?}", w[1].start);
            assert!(wrap_angle(end.theta_rad - w[1].start.theta_rad).abs() < 1e-9);
        }
        assert_eq!(path.segments[0].start, start);
        let end = path.at_arc_length(path.length_m()).0;
        assert!((end.x_m - 3.0).abs() < 1e-9 && (end.y_m - 3.0).abs() < 1e-9);
    }

    #[test]
    fn profile_respects_every_bound() {
        let path =
            WaypointPath::new(&Pose::default(), &[[10.0, 0.0], [10.0, 8.0], [2.0, 8.0], [2.0, 9.0]], &limits(), 0.5)
                .expect("valid");
        let k = &path.knots;
        assert_eq!(k[0].v_mps, 0.0);
        assert!(k[k.len() - 1].v_mps.abs() < 1e-9);
        for w in k.windows(2) {
            assert!(w[0].accel_mps2.abs() <= 0.5 + 1e-9);
            // Constant acceleration joins the knots exactly.
            let dt = w[1].t_s - w[0].t_s;
            assert!((w[0].v_mps + w[0].accel_mps2 * dt - w[1].v_mps).abs() < 1e-9);
        }
        // Sample the reference densely: speed and lateral-acceleration limits.
        let n = 20_000;
        let mut peak = 0.0f64;
        for i in 0..=n {
            let r = path.reference(path.duration_s() * i as f64 / n as f64);
            assert!(r.v_mps <= 1.5 + 1e-9);
            assert!((r.v_mps * r.omega_radps).abs() <= 0.5 + 1e-9, "lateral {}", r.v_mps * r.omega_radps);
            peak = peak.max(r.v_mps);
        }
        // The 10 m leg is long enough to reach full speed (4.5 m to accelerate and to brake).
        assert!((peak - 1.5).abs() < 1e-9);
        // Corners of radius 0.5 m are taken at sqrt(0.5 * 0.5) = 0.5 m/s.
        let corner = path.segments.iter().find(|s| s.curvature != 0.0).expect("has corners");
        let r = path.reference(path.knots.iter().find(|k| k.s_m >= corner.s0_m).expect("knot").t_s);
        assert!((r.v_mps - 0.5).abs() < 1e-9);
    }

    #[test]
    fn a_yaw_rate_cap_slows_the_corners_only() {
        let points = [[10.0, 0.0], [10.0, 8.0], [2.0, 8.0], [2.0, 9.0]];
        let mut path = WaypointPath::new(&Pose::default(), &points, &limits(), 0.5).expect("valid");
        let free = path.clone();
        // 0.5 m corners: sqrt(a_lat R) = 0.5 m/s turns at 1 rad/s; a 0.6 rad/s cap allows
        // 0.3 m/s there.
        path.replan(&limits(), Some(0.6));
        let n = 20_000;
        for i in 0..=n {
            let r = path.reference(path.duration_s() * i as f64 / n as f64);
            assert!(r.omega_radps.abs() <= 0.6 + 1e-9, "yaw rate {} at v = {}", r.omega_radps, r.v_mps);
        }
        let corner = path.segments.iter().find(|s| s.curvature != 0.0).expect("has corners");
        let k = path.knots.iter().find(|k| k.s_m >= corner.s0_m).expect("knot");
        assert!((k.v_mps - 0.3).abs() < 1e-9, "{}", k.v_mps);
        // The straight legs still reach full speed; the walk takes longer.
        let peak = path.knots.iter().map(|k| k.v_mps).fold(0.0, f64::max);
        assert!((peak - 1.5).abs() < 1e-9);
        assert!(path.duration_s() > free.duration_s());
        // A cap the corners do not reach changes nothing.
        path.replan(&limits(), Some(10.0));
        assert_eq!(path, free);
    }

    #[test]
    fn short_leg_gives_triangular_profile() {
        let path = WaypointPath::new(&Pose::default(), &[[2.0, 0.0]], &limits(), 0.5).expect("valid");
        // Accelerate over 1 m and brake over 1 m: peak sqrt(2 a 1) = 1 m/s, T = 2 * 2 s.
        assert!((path.duration_s() - 4.0).abs() < 1e-12);
        assert!((path.reference(2.0).v_mps - 1.0).abs() < 1e-12);
        assert!((path.reference(2.0).pose.x_m - 1.0).abs() < 1e-12);
    }

    #[test]
    fn lead_in_turns_towards_the_first_waypoint() {
        for heading in [PI, PI / 2.0, -2.0, 0.3] {
            let start = Pose::new(1.0, 1.0, heading);
            let path = WaypointPath::new(&start, &[[5.0, 1.0]], &limits(), 0.5).expect("valid");
            assert!(path.segments.len() == 2 && path.segments[0].curvature != 0.0);
            let line = path.segments[1];
            // The line leaves the circle pointing exactly at the waypoint.
            let dir = (1.0 - line.start.y_m).atan2(5.0 - line.start.x_m);
            assert!(wrap_angle(dir - line.start.theta_rad).abs() < 1e-9, "heading {heading}");
        }
    }

    #[test]
    fn errors() {
        let err = WaypointPath::new(&Pose::default(), &[[0.0, 0.0]], &limits(), 0.5).unwrap_err();
        assert!(matches!(err, DriveError::TooFewPoints { got: 1, .. }), "{err}");
        let err = WaypointPath::new(&Pose::default(), &[[1.0, 0.0], [0.0, 0.0]], &limits(), 0.5).unwrap_err();
        assert!(matches!(err, DriveError::Reversal { index: 0, .. }), "{err}");
        assert!(err.to_string().contains("reverses"), "{err}");
    }
}
