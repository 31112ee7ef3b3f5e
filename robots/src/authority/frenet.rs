//! Paths with a Frenet frame (thesis 5.1) and the path-following law (5.5) with its
//! probabilistic analysis (5.9)-(5.12).
//!
//! A path is lines and circular arcs parameterised by arc length `s`: the Frenet point
//! `O_f(s)`, the desired heading `theta_d(s)` and the curvature `c(s) = d theta_d / ds`. A pose
//! seen from the Frenet frame at `s` is `chi = [l_x, l_y, theta~]` (5.2), with
//! `theta~ = theta - theta_d`. The Frenet point is *advanced* by the controller with
//! `s_dot = v (cos theta~ + kappa_x l_x)` (as the thesis does, not by projecting on the closest
//! point), so `s` is part of the controller's state and `chi = Phi(pose; s)` is, for that `s`,
//! a rotation and a translation: its Jacobian `J_Phi` is the rotation by `-theta_d`.

use crate::drives::DriveError;
use crate::drives::path::{Segment, smooth};
use locus_sensors::params::{self, ParamError};
use locus_worlds::{Pose, wrap_angle};
use nalgebra::{Matrix3, RowVector3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

/// A path of lines and arcs with its Frenet frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrenetPath {
    segments: Vec<Segment>,
    length_m: f64,
}

/// The Frenet frame at arc length `s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrenetPoint {
    /// Arc length, m.
    pub s_m: f64,
    /// The point `O_f` and the desired heading `theta_d`.
    pub pose: Pose,
    /// Curvature `c(s)`, 1/m (positive: turning left).
    pub curvature_per_m: f64,
}

impl FrenetPath {
    /// The polyline from `start` through `points`, smoothed with circular fillets of
    /// `corner_radius_m` at the corners (and a lead-in arc when `start`'s heading does not
    /// point at the first point), as [`crate::Drive::waypoints`] smooths its paths.
    pub fn through(start: &Pose, points: &[[f64; 2]], corner_radius_m: f64) -> Result<Self, DriveError> {
        if !start.is_finite() {
            return Err(ParamError::new("start", format!("pose must be finite, got {start:?}")).into());
        }
        if points.iter().flatten().any(|v| !v.is_finite()) {
            return Err(ParamError::new("points", "must be finite").into());
        }
        params::positive("corner_radius_m", corner_radius_m)?;
        let segments = smooth(start, points, corner_radius_m)?;
        let length_m = segments.last().map_or(0.0, |s| s.s0_m + s.length_m);
        Ok(Self { segments, length_m })
    }

    /// Total length, m.
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// The Frenet frame at `s` (clamped to the path).
    pub fn at(&self, s_m: f64) -> FrenetPoint {
        let s = s_m.clamp(0.0, self.length_m);
        let i = self.segments.partition_point(|seg| seg.s0_m <= s).saturating_sub(1);
        let seg = &self.segments[i];
        FrenetPoint { s_m: s, pose: seg.pose_at((s - seg.s0_m).min(seg.length_m)), curvature_per_m: seg.curvature }
    }

    /// The start of the path (its pose: position and heading).
    pub fn start(&self) -> Pose {
        self.at(0.0).pose
    }

    /// The end point of the path.
    pub fn end(&self) -> [f64; 2] {
        self.at(self.length_m).pose.position()
    }

    /// `chi = [l_x, l_y, theta~]` of `pose` in the frame at `f` (5.2).
    pub fn chi(f: &FrenetPoint, pose: &Pose) -> Vector3<f64> {
        let (sd, cd) = f.pose.theta_rad.sin_cos();
        let (dx, dy) = (pose.x_m - f.pose.x_m, pose.y_m - f.pose.y_m);
        Vector3::new(cd * dx + sd * dy, -sd * dx + cd * dy, wrap_angle(pose.theta_rad - f.pose.theta_rad))
    }

    /// `J_Phi`: the Jacobian of `chi` with respect to `[x, y, theta]` at fixed `s`, so that
    /// `P_eps = J_Phi P J_Phi^T`.
    pub fn jacobian(f: &FrenetPoint) -> Matrix3<f64> {
        let (sd, cd) = f.pose.theta_rad.sin_cos();
        Matrix3::new(cd, sd, 0.0, -sd, cd, 0.0, 0.0, 0.0, 1.0)
    }

    /// The closest point of the path to `p`: its arc length and distance, m.
    pub fn closest(&self, p: [f64; 2]) -> (f64, f64) {
        let mut best = (0.0, f64::INFINITY);
        for seg in &self.segments {
            let u = closest_on_segment(seg, p);
            let q = seg.pose_at(u);
            let d = (q.x_m - p[0]).hypot(q.y_m - p[1]);
            if d < best.1 {
                best = (seg.s0_m + u, d);
            }
        }
        best
    }

    /// Points for drawing: segment ends and every ~5 degrees on arcs.
    pub fn polyline(&self) -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        for seg in &self.segments {
            let n = ((seg.length_m * seg.curvature.abs()) / 5f64.to_radians()).ceil().max(1.0) as usize;
            for j in 0..n {
                out.push(seg.pose_at(seg.length_m * j as f64 / n as f64).position());
            }
        }
        out.push(self.end());
        out
    }

    /// Points every `spacing_m` along the path, from `spacing_m` to the end.
    pub fn every(&self, spacing_m: f64) -> Vec<[f64; 2]> {
        let n = (self.length_m / spacing_m).floor() as usize;
        (1..=n).map(|k| self.at(k as f64 * spacing_m).pose.position()).collect()
    }
}

/// The distance along `seg` of its point closest to `p`.
fn closest_on_segment(seg: &Segment, p: [f64; 2]) -> f64 {
    let (s, c) = seg.start.theta_rad.sin_cos();
    if seg.curvature.abs() < 1e-12 {
        let u = (p[0] - seg.start.x_m) * c + (p[1] - seg.start.y_m) * s;
        return u.clamp(0.0, seg.length_m);
    }
    // Arc: centre left (k > 0) or right of the start; the closest point has the angle of p
    // seen from the centre, unless that lies outside the arc (then an end point).
    let r = 1.0 / seg.curvature;
    let center = [seg.start.x_m - r * s, seg.start.y_m + r * c];
    let a0 = (seg.start.y_m - center[1]).atan2(seg.start.x_m - center[0]);
    let ap = (p[1] - center[1]).atan2(p[0] - center[0]);
    let sweep = (ap - a0) * seg.curvature.signum();
    let turn = seg.length_m * seg.curvature.abs();
    let along = sweep.rem_euclid(std::f64::consts::TAU);
    if along <= turn {
        return along / seg.curvature.abs();
    }
    // Past the arc: the nearer end.
    let (e0, e1) = (seg.pose_at(0.0), seg.pose_at(seg.length_m));
    let d0 = (e0.x_m - p[0]).hypot(e0.y_m - p[1]);
    let d1 = (e1.x_m - p[0]).hypot(e1.y_m - p[1]);
    if d0 <= d1 { 0.0 } else { seg.length_m }
}

/// The approach angle `delta(l_y)` (thesis Fig. 5.2): continuous, strictly monotonic, odd,
/// `l_y delta(l_y) <= 0` and `|delta| < pi/2`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Approach {
    /// `delta = -max_rad tanh(gain_per_m l_y)`: at most `max_rad` (< pi/2) however far the
    /// path is.
    Tanh {
        /// Largest approach angle, rad, in (0, pi/2).
        max_rad: f64,
        /// Slope scale, 1/m: near the path `delta ~ -max_rad gain_per_m l_y`.
        gain_per_m: f64,
    },
    /// `delta = -atan(gain_per_m l_y)`: approaches at right angles from far away.
    Atan {
        /// 1/m.
        gain_per_m: f64,
    },
}

impl Default for Approach {
    /// `Tanh` with at most 45 degrees at 1/m: a walking user is turned towards the path at a
    /// bounded, comfortable angle (never across the corridor at right angles), and near the
    /// path the approach is `~0.79 l_y` rad per metre, so a 0.5 m offset asks for 21 degrees.
    fn default() -> Self {
        Approach::Tanh { max_rad: std::f64::consts::FRAC_PI_4, gain_per_m: 1.0 }
    }
}

impl Approach {
    /// Checks the shape's parameters.
    pub fn validate(&self) -> Result<(), ParamError> {
        match *self {
            Approach::Tanh { max_rad, gain_per_m } => {
                params::positive("max_rad", max_rad)?;
                if max_rad >= FRAC_PI_2 {
                    return Err(ParamError::new("max_rad", format!("must be below pi/2, got {max_rad}")));
                }
                params::positive("gain_per_m", gain_per_m)
            }
            Approach::Atan { gain_per_m } => params::positive("gain_per_m", gain_per_m),
        }
    }

    /// `delta(l_y)`, `delta'(l_y)`, `delta''(l_y)`.
    pub fn eval(&self, ly: f64) -> (f64, f64, f64) {
        match *self {
            Approach::Tanh { max_rad, gain_per_m: k } => {
                let t = (k * ly).tanh();
                let sech2 = 1.0 - t * t;
                (-max_rad * t, -max_rad * k * sech2, 2.0 * max_rad * k * k * t * sech2)
            }
            Approach::Atan { gain_per_m: k } => {
                let u = k * ly;
                let den = 1.0 + u * u;
                (-u.atan(), -k / den, 2.0 * k * k * u / (den * den))
            }
        }
    }
}

/// The path-following law (5.5) and its analysis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathFollower {
    /// `kappa_x > 0` of the Frenet point's speed.
    pub kappa_x: f64,
    /// `kappa > 0`, the attitude gain.
    pub kappa: f64,
    /// The approach angle.
    pub approach: Approach,
}

impl PathFollower {
    /// Checks the gains and the approach angle.
    pub fn validate(&self) -> Result<(), ParamError> {
        params::positive("kappa_x", self.kappa_x)?;
        params::positive("kappa", self.kappa)?;
        self.approach.validate().map_err(|e| e.nested("approach"))
    }

    /// `s_dot = v (cos theta~ + kappa_x l_x)`.
    pub fn s_dot(&self, v_mps: f64, chi: &Vector3<f64>) -> f64 {
        v_mps * (chi[2].cos() + self.kappa_x * chi[0])
    }

    /// The attitude error `e_theta = theta~ - delta(l_y)`.
    pub fn e_theta(&self, chi: &Vector3<f64>) -> f64 {
        chi[2] - self.approach.eval(chi[1]).0
    }

    /// `gamma(chi)` of (5.5) at curvature `c`.
    pub fn gamma(&self, c: f64, chi: &Vector3<f64>) -> f64 {
        let (lx, ly, th) = (chi[0], chi[1], chi[2]);
        let (_, d1, _) = self.approach.eval(ly);
        let theta_term = th.cos() + self.kappa_x * lx;
        c * theta_term + (-c * theta_term * lx + th.sin()) * d1
    }

    /// The commanded turn rate (5.5) for forward speed `v`.
    pub fn omega(&self, v_mps: f64, c: f64, chi: &Vector3<f64>) -> f64 {
        v_mps * (self.gamma(c, chi) - self.kappa * self.e_theta(chi))
    }

    /// The exact `V_dot = e_theta (omega - v gamma)` of the true state `chi` when the
    /// command is computed from the estimate `chi_hat` (5.10 before linearisation).
    pub fn v_dot(&self, v_mps: f64, c: f64, chi: &Vector3<f64>, chi_hat: &Vector3<f64>) -> f64 {
        self.e_theta(chi) * (self.omega(v_mps, c, chi_hat) - v_mps * self.gamma(c, chi))
    }

    /// `H = d gamma / d chi` at `chi_hat` (5.9, derived again: the printed second entry reads
    /// `cos theta + kappa_x + l_x` for `cos theta~ + kappa_x l_x`).
    pub fn h(&self, c: f64, chi_hat: &Vector3<f64>) -> RowVector3<f64> {
        let (lx, ly, th) = (chi_hat[0], chi_hat[1], chi_hat[2]);
        let (_, d1, d2) = self.approach.eval(ly);
        let (s, co) = th.sin_cos();
        RowVector3::new(
            c * self.kappa_x - c * d1 * (co + 2.0 * self.kappa_x * lx),
            (-c * (co + self.kappa_x * lx) * lx + s) * d2,
            c * s * (lx * d1 - 1.0) + co * d1,
        )
    }

    /// `Xi` of (5.10) with `eps = chi - chi_hat`: `V_dot = -v kappa e^2 - v e Xi eps + O(eps^2)`.
    /// Expanding `e_theta(chi_hat + eps) (omega(chi_hat) - v gamma(chi_hat + eps))` gives
    /// `Xi = kappa G + H`, `G = [0, -delta'(l_y), 1]`; the thesis prints `kappa G - H`, which
    /// the finite-difference test of this module rejects.
    pub fn xi(&self, c: f64, chi_hat: &Vector3<f64>) -> RowVector3<f64> {
        let (_, d1, _) = self.approach.eval(chi_hat[1]);
        let g = RowVector3::new(0.0, -d1, 1.0);
        self.kappa * g + self.h(c, chi_hat)
    }

    /// The controller reliability `p_Gamma = Pr[V_dot < v Gamma]` (5.11) from the first-order
    /// mean `-v kappa e^2` and variance `v^2 e^2 Xi P_eps Xi^T` (5.12), Gaussian. Both scale
    /// with `v`, which cancels for `v > 0`; the value is that limit for every `v`.
    pub fn reliability(&self, gamma: f64, c: f64, chi_hat: &Vector3<f64>, p_eps: &Matrix3<f64>) -> f64 {
        let e = self.e_theta(chi_hat);
        let xi = self.xi(c, chi_hat);
        let var = (xi * p_eps * xi.transpose())[(0, 0)].max(0.0);
        let margin = gamma + self.kappa * e * e;
        let sd = e.abs() * var.sqrt();
        // sd is >= 0 or NaN (a non-finite estimate): both mean no usable spread.
        if sd.is_nan() || sd == 0.0 {
            // Deterministic V_dot (no uncertainty, or e = 0 where V_dot = 0 to first order).
            return if margin > 0.0 && e != 0.0 { 1.0 } else { 0.0 };
        }
        normal_cdf(margin / sd)
    }
}

/// The standard normal CDF.
pub(crate) fn normal_cdf(z: f64) -> f64 {
    0.5 * statrs::function::erf::erfc(-z / std::f64::consts::SQRT_2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn follower() -> PathFollower {
        PathFollower { kappa_x: 1.0, kappa: 0.5, approach: Approach::default() }
    }

    fn l_path() -> FrenetPath {
        FrenetPath::through(&Pose::new(0.0, 0.0, 0.0), &[[6.0, 0.0], [6.0, 6.0]], 1.5).unwrap()
    }

    #[test]
    fn the_frenet_frame_follows_lines_and_arcs() {
        let p = l_path();
        // 6 m, a quarter circle of 1.5 m and 6 m, less the two tangents of 1.5 m.
        let want = 4.5 + std::f64::consts::FRAC_PI_2 * 1.5 + 4.5;
        assert!((p.length_m() - want).abs() < 1e-9, "{} vs {want}", p.length_m());
        let mid = p.at(4.5 + std::f64::consts::FRAC_PI_4 * 1.5);
        assert!((mid.curvature_per_m - 1.0 / 1.5).abs() < 1e-12);
        assert!((mid.pose.theta_rad - std::f64::consts::FRAC_PI_4).abs() < 1e-9);
        // A point 0.3 m left of the first leg: l_y = 0.3, and the closest point is beside it.
        let f = p.at(2.0);
        let chi = FrenetPath::chi(&f, &Pose::new(2.0, 0.3, 0.1));
        assert!((chi - Vector3::new(0.0, 0.3, 0.1)).norm() < 1e-12);
        let (s, d) = p.closest([2.0, 0.3]);
        assert!((s - 2.0).abs() < 1e-12 && (d - 0.3).abs() < 1e-12);
        // Inside the corner arc: the distance to the arc is the radius less the distance to
        // its centre (4.5, 1.5).
        let (_, d) = p.closest([5.0, 1.0]);
        let want = 1.5 - (0.5f64).hypot(0.5);
        assert!((d - want).abs() < 1e-12, "{d} vs {want}");
        assert!((p.end()[0] - 6.0).abs() < 1e-9 && (p.end()[1] - 6.0).abs() < 1e-9);
    }

    #[test]
    fn the_jacobian_is_the_derivative_of_chi() {
        let p = l_path();
        let f = p.at(5.2);
        let pose = Pose::new(4.9, 0.9, 0.7);
        let j = FrenetPath::jacobian(&f);
        let h = 1e-6;
        for k in 0..3 {
            let mut v = pose.to_vector();
            v[k] += h;
            let d = (FrenetPath::chi(&f, &Pose::from_vector(&v)) - FrenetPath::chi(&f, &pose)) / h;
            assert!((d - j.column(k)).norm() < 1e-6, "column {k}: {d} vs {}", j.column(k));
        }
    }

    #[test]
    fn approach_angles_have_the_required_shape() {
        for a in [Approach::default(), Approach::Atan { gain_per_m: 2.0 }] {
            let mut last = f64::INFINITY;
            for i in -100..=100 {
                let ly = i as f64 * 0.1;
                let (d, d1, d2) = a.eval(ly);
                assert!(ly * d <= 0.0 && d.abs() < FRAC_PI_2 && d < last, "{a:?} at {ly}");
                assert!((a.eval(-ly).0 + d).abs() < 1e-15, "odd");
                let h = 1e-6;
                assert!(((a.eval(ly + h).0 - a.eval(ly - h).0) / (2.0 * h) - d1).abs() < 1e-6);
                assert!(((a.eval(ly + h).1 - a.eval(ly - h).1) / (2.0 * h) - d2).abs() < 1e-5);
                last = d;
            }
        }
    }

    /// (5.7): with the true state the Lyapunov function's derivative is `-v kappa e^2`: check
    /// it from the kinematics (5.2), differentiating `V = e^2 / 2` numerically along them.
    #[test]
    fn with_the_true_state_v_decreases_as_5_7_says() {
        let f = follower();
        let v = 0.7;
        for (c, chi) in [
            (0.0, Vector3::new(0.2, 0.8, -0.4)),
            (0.5, Vector3::new(-0.3, -1.2, 0.9)),
            (-0.8, Vector3::new(0.05, 0.3, 1.4)),
        ] {
            let w = f.omega(v, c, &chi);
            let s_dot = f.s_dot(v, &chi);
            let chi_dot = Vector3::new(
                -s_dot * (1.0 - c * chi[1]) + v * chi[2].cos(),
                -c * s_dot * chi[0] + v * chi[2].sin(),
                w - c * s_dot,
            );
            let vf = |x: &Vector3<f64>| 0.5 * f.e_theta(x).powi(2);
            let h = 1e-6;
            let numeric = (vf(&(chi + chi_dot * h)) - vf(&(chi - chi_dot * h))) / (2.0 * h);
            let e = f.e_theta(&chi);
            assert!((numeric - (-v * f.kappa * e * e)).abs() < 1e-7, "{numeric} vs {}", -v * f.kappa * e * e);
            assert!(numeric < 0.0);
            assert!((f.v_dot(v, c, &chi, &chi) - numeric).abs() < 1e-7);
        }
    }

    /// `Xi` is the first-order sensitivity of the exact `V_dot(chi_hat + eps)`: compare with
    /// central differences in each component of `eps`, and show the printed `kappa G - H`
    /// is not.
    #[test]
    fn xi_matches_finite_differences_of_the_exact_v_dot() {
        let f = follower();
        let v = 0.5;
        for (c, chi_hat) in [(0.4, Vector3::new(0.3, -0.7, 0.5)), (-0.6, Vector3::new(-0.2, 1.1, -0.9))] {
            let e = f.e_theta(&chi_hat);
            let xi = f.xi(c, &chi_hat);
            let h = 1e-6;
            let mut printed = xi;
            let (_, d1, _) = f.approach.eval(chi_hat[1]);
            let g = RowVector3::new(0.0, -d1, 1.0);
            printed -= 2.0 * f.h(c, &chi_hat);
            assert!((printed - (f.kappa * g - f.h(c, &chi_hat))).norm() < 1e-12);
            for k in 0..3 {
                let mut dp = Vector3::zeros();
                dp[k] = h;
                let grad =
                    (f.v_dot(v, c, &(chi_hat + dp), &chi_hat) - f.v_dot(v, c, &(chi_hat - dp), &chi_hat)) / (2.0 * h);
                let first_order = -v * e * xi[k];
                assert!((grad - first_order).abs() < 1e-6, "component {k}: {grad} vs {first_order}");
            }
            // The printed sign gives a different sensitivity where H does not vanish.
            let wrong: f64 = (0..3).map(|k| (-v * e * printed[k] + v * e * xi[k]).abs()).sum();
            assert!(wrong > 1e-3, "the sign matters here: {wrong}");
        }
    }

    /// The first-order `p_Gamma` against a Monte Carlo of the exact `V_dot` over
    /// `eps ~ N(0, P_eps)`: close for small uncertainty and a clear attitude error; it departs
    /// as the uncertainty grows or `e_theta -> 0` (Remark 1), where `V_dot` is quadratic in
    /// `eps` and far from Gaussian.
    #[test]
    fn first_order_reliability_against_monte_carlo() {
        let f = follower();
        let (v, c) = (0.5, 0.3);
        let mc = |chi_hat: &Vector3<f64>, p: &Matrix3<f64>, gamma: f64| {
            let l = p.cholesky().expect("PD").l();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let n = 40_000;
            let below = (0..n)
                .filter(|_| {
                    let z = Vector3::from_fn(|_, _| StandardNormal.sample(&mut rng));
                    f.v_dot(v, c, &(chi_hat + l * z), chi_hat) < v * gamma
                })
                .count();
            below as f64 / n as f64
        };
        // e_theta = 0.6 rad, sigma 1 cm / 1 degree: within 0.01 (the Monte Carlo sigma is
        // below 0.002 for 40 000 draws).
        let chi_hat = Vector3::new(0.1, -0.2, 0.75);
        let small = Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 3e-4));
        for gamma in [-0.03, -0.1] {
            let (p, m) = (f.reliability(gamma, c, &chi_hat, &small), mc(&chi_hat, &small, gamma));
            assert!((p - m).abs() < 0.01, "gamma {gamma}: first order {p}, Monte Carlo {m}");
        }
        // Large uncertainty (50 cm, 30 degrees): the linearisation is off by more.
        let large = Matrix3::from_diagonal(&Vector3::new(0.25, 0.25, 0.27));
        let (p, m) = (f.reliability(-0.03, c, &chi_hat, &large), mc(&chi_hat, &large, -0.03));
        assert!((p - m).abs() > 0.03, "expected a visible departure, got {p} vs {m}");
        // e_theta -> 0: the first order says 0 (no convergence to guarantee), the exact V_dot
        // is a quadratic form in eps that is sometimes below v Gamma.
        let on_path = Vector3::new(0.0, 0.0, 0.0);
        assert_eq!(f.reliability(-0.03, c, &on_path, &small), 0.0);
    }
}
