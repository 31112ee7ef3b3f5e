//! Robot bodies: the motion model `p_{k+1} = p_k + G_k(p_k, u_k + eps_k)` (thesis (4.1)), its
//! Jacobians, the odometry noise model and the simulated encoder readings.
//!
//! Two bodies are provided:
//! - [`Unicycle`]: differential drive with wheel-displacement inputs `u_k = [L_k, R_k]` and the
//!   exact-arc input function of thesis 6.4, odometry noise `E_k = diag(k_L^2 |L_k|, k_R^2 |R_k|)`
//!   (6.7), optional encoder quantisation;
//! - [`FriWalk`]: the smart walker of thesis 4.1.2, velocity inputs `q_k = [v_k, omega_k]`,
//!   Euler model (4.2) with correlated velocity noise `E` (Table 4.4).
//!
//! Every method of [`Body`] accepts either [`OdometryInput`] variant and converts it to the
//! body's *native* input first (wheel displacements for the unicycle, velocities for the
//! FriWalk); Jacobians with respect to the input and input covariances are always expressed in
//! native coordinates, so `process_noise = B E B^T` is consistent.

use locus_sensors::params::{self, ParamError};
use locus_sensors::reference::{Field, Section, Shape, Variant};
use locus_worlds::{Pose, wrap_angle};
use nalgebra::{Matrix2, Matrix3, Matrix3x2, Vector3};
use rand_distr::{Distribution, StandardNormal, StandardUniform};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// One odometry sample: what the encoders report for one sampling interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum OdometryInput {
    /// Linear displacements of the left and right wheel over the interval (m), thesis 6.4
    /// `L_k, R_k`.
    Wheels {
        /// Left wheel displacement `L_k` in metres (positive forward).
        left_m: f64,
        /// Right wheel displacement `R_k` in metres (positive forward).
        right_m: f64,
    },
    /// Linear and angular velocity held over `dt_s` (thesis (4.2) `v_k, omega_k, t_s`).
    Velocity {
        /// Forward speed in m/s.
        v_mps: f64,
        /// Yaw rate in rad/s (counter-clockwise positive).
        omega_radps: f64,
        /// Duration of the interval in seconds.
        dt_s: f64,
    },
}

impl OdometryInput {
    /// True when every component is finite and (for velocities) `dt_s >= 0`.
    pub fn is_valid(&self) -> bool {
        match *self {
            Self::Wheels { left_m, right_m } => left_m.is_finite() && right_m.is_finite(),
            Self::Velocity { v_mps, omega_radps, dt_s } => {
                v_mps.is_finite() && omega_radps.is_finite() && dt_s.is_finite() && dt_s >= 0.0
            }
        }
    }
}

/// `sin(u) / u`, accurate to full precision near 0.
pub(crate) fn sinc(u: f64) -> f64 {
    if u.abs() < SINC_SERIES_BELOW { sinc_series(u) } else { u.sin() / u }
}

/// [`sinc`] of `u` from its sine, already at hand: the same number.
fn sinc_with_sin(u: f64, sin_u: f64) -> f64 {
    if u.abs() < SINC_SERIES_BELOW { sinc_series(u) } else { sin_u / u }
}

/// Below this `|u|`, [`sinc`] takes its series (the closed form loses digits to `0/0`).
const SINC_SERIES_BELOW: f64 = 1e-3;

/// Taylor series of `sin(u) / u`; for `|u| < 1e-3` the first omitted term `u^6/5040` is
/// `< 2e-22`.
fn sinc_series(u: f64) -> f64 {
    let u2 = u * u;
    1.0 - u2 / 6.0 * (1.0 - u2 / 20.0)
}

/// `d/du (sin(u) / u)`, accurate near 0 where the closed form cancels catastrophically.
fn sinc_prime(u: f64) -> f64 {
    if u.abs() < 0.1 {
        // -u/3 + u^3/30 - u^5/840 + u^7/45360; first omitted term u^9/3991680 < 3e-16.
        let u2 = u * u;
        -u / 3.0 * (1.0 - u2 / 10.0 * (1.0 - u2 / 28.0 * (1.0 - u2 / 54.0)))
    } else {
        (u * u.cos() - u.sin()) / (u * u)
    }
}

/// Motion along an exact circular arc of signed length `s_m` turning by `gamma_rad`.
///
/// The chord has length `s * sin(gamma/2) / (gamma/2)` and points along `theta + gamma/2`;
/// this is the same displacement as thesis 6.4's `G_k` written with the turning radius
/// `r = s / gamma` (`r (sin(theta + gamma) - sin theta)`, `r (cos theta - cos(theta + gamma))`:
/// the printed signs of the thesis are swapped), but stays finite for straight motion.
pub(crate) fn arc_step(pose: &Pose, s_m: f64, gamma_rad: f64) -> Pose {
    arc_step_with_chord(pose, s_m * sinc(0.5 * gamma_rad), gamma_rad)
}

/// [`arc_step`] with the chord length precomputed (shared by every point moved by one input).
fn arc_step_with_chord(pose: &Pose, chord_m: f64, gamma_rad: f64) -> Pose {
    arc_step_along(pose, chord_m, gamma_rad, (pose.theta_rad + 0.5 * gamma_rad).sin_cos())
}

/// [`arc_step_with_chord`] with the sine and cosine of the mid-arc heading `theta + gamma/2`
/// given.
fn arc_step_along(pose: &Pose, chord_m: f64, gamma_rad: f64, (sin_phi, cos_phi): (f64, f64)) -> Pose {
    Pose::new(pose.x_m + chord_m * cos_phi, pose.y_m + chord_m * sin_phi, pose.theta_rad + gamma_rad)
}

/// Jacobians of [`arc_step`]: `I + dG/dp`, and the columns `dG/ds`, `dG/dgamma`.
fn arc_jacobians(pose: &Pose, s_m: f64, gamma_rad: f64) -> (Matrix3<f64>, [f64; 3], [f64; 3]) {
    let half = 0.5 * gamma_rad;
    arc_jacobians_at(s_m, half, (pose.theta_rad + half).sin_cos(), sinc(half))
}

/// [`arc_jacobians`] from `half = gamma/2`, the sine and cosine of the mid-arc heading
/// `theta + half` and `sc = sinc(half)` (what [`arc_step`] of the same pose computes too).
fn arc_jacobians_at(
    s_m: f64,
    half: f64,
    (sin_phi, cos_phi): (f64, f64),
    sc: f64,
) -> (Matrix3<f64>, [f64; 3], [f64; 3]) {
    let chord = s_m * sc;
    let mut a = Matrix3::identity();
    a[(0, 2)] = -chord * sin_phi;
    a[(1, 2)] = chord * cos_phi;
    // d chord / d gamma = s * sinc'(gamma/2) / 2; d phi / d gamma = 1/2.
    let dchord = 0.5 * s_m * sinc_prime(half);
    let d_ds = [sc * cos_phi, sc * sin_phi, 0.0];
    let d_dgamma = [dchord * cos_phi - 0.5 * chord * sin_phi, dchord * sin_phi + 0.5 * chord * cos_phi, 1.0];
    (a, d_ds, d_dgamma)
}

/// The arc `(s, gamma)` of an exact-arc motion from `from` to `to` (the inverse of
/// [`arc_step`]). The sign of `s` is forward when the chord points ahead of the mid-arc
/// heading.
fn arc_between(from: &Pose, to: &Pose) -> (f64, f64) {
    let gamma = wrap_angle(to.theta_rad - from.theta_rad);
    let (dx, dy) = (to.x_m - from.x_m, to.y_m - from.y_m);
    let chord = dx.hypot(dy);
    let phi = from.theta_rad + 0.5 * gamma;
    let sign = if dx * phi.cos() + dy * phi.sin() < 0.0 { -1.0 } else { 1.0 };
    // |gamma| <= pi so sinc(gamma/2) >= 2/pi: the division is always well conditioned.
    (sign * chord / sinc(0.5 * gamma), gamma)
}

/// How fast a body can turn: the largest yaw rate its drive gives and the largest change of
/// yaw rate per second. Every command a simulation applies passes through
/// [`TurnLimits::limit_omega`] (the engine's control step); drives that plan a reference plan
/// it within these limits (`Drive::plan_within`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TurnLimits {
    /// Largest `|omega|`, rad/s.
    pub max_angular_rate_radps: f64,
    /// Largest `|d omega / dt|`, rad/s^2.
    pub max_angular_accel_radps2: f64,
}

impl TurnLimits {
    /// Checks both limits (finite and > 0).
    pub fn validate(&self) -> Result<(), ParamError> {
        params::positive("max_angular_rate_radps", self.max_angular_rate_radps)?;
        params::positive("max_angular_accel_radps2", self.max_angular_accel_radps2)
    }

    /// The yaw rate a body turning at `previous_radps` reaches one control period `dt_s`
    /// later when `wanted_radps` is commanded: the change is bounded by
    /// `max_angular_accel_radps2 * dt_s`, the result by `max_angular_rate_radps`. With
    /// `|previous_radps| <= max_angular_rate_radps` both bounds hold at once. A NaN command
    /// (or state) stays NaN, so a controller's failure reaches the engine's non-finite-pose
    /// check instead of being hidden.
    pub fn limit_omega(&self, previous_radps: f64, wanted_radps: f64, dt_s: f64) -> f64 {
        if wanted_radps.is_nan() || previous_radps.is_nan() {
            return f64::NAN;
        }
        let step = self.max_angular_accel_radps2 * dt_s.max(0.0);
        let max = self.max_angular_rate_radps;
        wanted_radps.max(previous_radps - step).min(previous_radps + step).max(-max).min(max)
    }
}

fn default_unicycle_rate_radps() -> f64 {
    Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS
}

fn default_unicycle_accel_radps2() -> f64 {
    Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2
}

/// A differential-drive (unicycle) robot with wheel encoders (thesis 6.4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Unicycle {
    /// Radius of the left wheel in metres (converts encoder ticks to metres).
    pub wheel_radius_left_m: f64,
    /// Radius of the right wheel in metres.
    pub wheel_radius_right_m: f64,
    /// Distance `b` between the wheel contact points in metres.
    pub track_width_m: f64,
    /// Encoder noise coefficient `k_L` of (6.7) in m^(1/2) (thesis 6.5: 0.004).
    pub k_left_sqrt_m: f64,
    /// Encoder noise coefficient `k_R` of (6.7) in m^(1/2).
    pub k_right_sqrt_m: f64,
    /// Encoder resolution; `None` reads the wheel displacement without quantisation.
    #[serde(default)]
    pub encoder_ticks_per_rev: Option<u32>,
    /// Largest yaw rate in rad/s (default [`Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS`]).
    #[serde(default = "default_unicycle_rate_radps")]
    pub max_angular_rate_radps: f64,
    /// Largest yaw acceleration in rad/s^2 (default
    /// [`Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2`]).
    #[serde(default = "default_unicycle_accel_radps2")]
    pub max_angular_accel_radps2: f64,
}

impl Unicycle {
    /// Default largest yaw rate of a small differential-drive robot, rad/s: the TurtleBot3
    /// Burger's datasheet gives 2.84 rad/s, the Kobuki base (TurtleBot 2) 180 deg/s = 3.14
    /// rad/s; 3 rad/s lies between. Every shipped unicycle experiment asks for at most 1 rad/s.
    pub const DEFAULT_MAX_ANGULAR_RATE_RADPS: f64 = 3.0;
    /// Default largest yaw acceleration, rad/s^2: 3.2 rad/s^2 is the ROS navigation stack's
    /// default rotational acceleration limit (`acc_lim_theta` of `base_local_planner` and
    /// `dwa_local_planner`), tuned for TurtleBot-class bases; full rate in ~1 s.
    pub const DEFAULT_MAX_ANGULAR_ACCEL_RADPS2: f64 = 3.2;

    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "body.unicycle",
        about: "A differential-drive robot with wheel encoders (thesis 6.4): `Unicycle(...)`.",
        shape: Shape::Fields(&[
            Field::required(
                "wheel_radius_left_m",
                "number",
                "m",
                "Radius of the left wheel (converts encoder ticks to metres).",
            ),
            Field::required("wheel_radius_right_m", "number", "m", "Radius of the right wheel."),
            Field::required("track_width_m", "number", "m", "Distance `b` between the wheel contact points."),
            Field::required(
                "k_left_sqrt_m",
                "number",
                "m^(1/2)",
                "Encoder noise `k_L` of (6.7): the left reading's variance is k_L^2 |L| (thesis 6.5: 0.004).",
            ),
            Field::required("k_right_sqrt_m", "number", "m^(1/2)", "Encoder noise `k_R` of (6.7), of the right wheel."),
            Field::optional(
                "encoder_ticks_per_rev",
                "integer",
                "",
                "not quantised",
                "Encoder ticks per wheel revolution (>= 1): readings are whole ticks.",
            ),
            Field::with_default(
                "max_angular_rate_radps",
                "number",
                "rad/s",
                "3.0",
                "Largest yaw rate (> 0); every command is held within it (TurtleBot3 Burger: 2.84, Kobuki: 3.14).",
            ),
            Field::with_default(
                "max_angular_accel_radps2",
                "number",
                "rad/s^2",
                "3.2",
                "Largest yaw acceleration (> 0); commands change yaw rate no faster (ROS `acc_lim_theta` default).",
            ),
        ]),
    };

    /// Checks every field.
    pub fn validate(&self) -> Result<(), ParamError> {
        params::positive("wheel_radius_left_m", self.wheel_radius_left_m)?;
        params::positive("wheel_radius_right_m", self.wheel_radius_right_m)?;
        params::positive("track_width_m", self.track_width_m)?;
        params::non_negative("k_left_sqrt_m", self.k_left_sqrt_m)?;
        params::non_negative("k_right_sqrt_m", self.k_right_sqrt_m)?;
        if self.encoder_ticks_per_rev == Some(0) {
            return Err(ParamError::new("encoder_ticks_per_rev", "must be >= 1 when given, got 0"));
        }
        self.turn_limits().validate()
    }

    /// Its yaw-rate and yaw-acceleration limits.
    pub fn turn_limits(&self) -> TurnLimits {
        TurnLimits {
            max_angular_rate_radps: self.max_angular_rate_radps,
            max_angular_accel_radps2: self.max_angular_accel_radps2,
        }
    }

    /// The input as wheel displacements `(L, R)` in metres; a velocity sample is converted with
    /// `L = (v - omega b/2) dt`, `R = (v + omega b/2) dt`.
    pub fn wheel_displacements(&self, input: &OdometryInput) -> (f64, f64) {
        match *input {
            OdometryInput::Wheels { left_m, right_m } => (left_m, right_m),
            OdometryInput::Velocity { v_mps, omega_radps, dt_s } => {
                let half = 0.5 * omega_radps * self.track_width_m;
                ((v_mps - half) * dt_s, (v_mps + half) * dt_s)
            }
        }
    }

    /// Wheel travel per encoder tick `(left, right)` in metres, when quantised.
    pub fn tick_lengths_m(&self) -> Option<(f64, f64)> {
        self.encoder_ticks_per_rev.map(|n| {
            let n = f64::from(n);
            (2.0 * PI * self.wheel_radius_left_m / n, 2.0 * PI * self.wheel_radius_right_m / n)
        })
    }

    /// Arc length and heading change of a wheel increment.
    fn arc(&self, left_m: f64, right_m: f64) -> (f64, f64) {
        (0.5 * (left_m + right_m), (right_m - left_m) / self.track_width_m)
    }

    fn propagate(&self, pose: &Pose, input: &OdometryInput) -> Pose {
        let (l, r) = self.wheel_displacements(input);
        let (s, gamma) = self.arc(l, r);
        arc_step(pose, s, gamma)
    }

    fn jacobians(&self, pose: &Pose, input: &OdometryInput) -> (Matrix3<f64>, Matrix3x2<f64>) {
        let (l, r) = self.wheel_displacements(input);
        let (s, gamma) = self.arc(l, r);
        self.wheel_jacobians(arc_jacobians(pose, s, gamma))
    }

    /// `(I + dG/dp, dG/d[L, R])` from the arc's Jacobians `(I + dG/dp, dG/ds, dG/dgamma)`.
    fn wheel_jacobians(
        &self,
        (a, d_ds, d_dgamma): (Matrix3<f64>, [f64; 3], [f64; 3]),
    ) -> (Matrix3<f64>, Matrix3x2<f64>) {
        let inv_b = 1.0 / self.track_width_m;
        let mut b = Matrix3x2::zeros();
        for i in 0..3 {
            b[(i, 0)] = 0.5 * d_ds[i] - inv_b * d_dgamma[i];
            b[(i, 1)] = 0.5 * d_ds[i] + inv_b * d_dgamma[i];
        }
        (a, b)
    }

    /// (6.7) on the *given* displacements, plus the mean variance `q^2 / 6` of the random-phase
    /// encoder quantisation when enabled (see [`Body::sample_reading`]).
    fn input_covariance(&self, input: &OdometryInput) -> Matrix2<f64> {
        let (l, r) = self.wheel_displacements(input);
        let (ql, qr) = self.tick_lengths_m().map_or((0.0, 0.0), |(a, b)| (a * a / 6.0, b * b / 6.0));
        Matrix2::new(self.k_left_sqrt_m.powi(2) * l.abs() + ql, 0.0, 0.0, self.k_right_sqrt_m.powi(2) * r.abs() + qr)
    }

    fn sample_reading<R: rand::Rng + ?Sized>(&self, truth: &OdometryInput, rng: &mut R) -> OdometryInput {
        let (l, r) = self.wheel_displacements(truth);
        let nl: f64 = StandardNormal.sample(rng);
        let nr: f64 = StandardNormal.sample(rng);
        // (6.7): the noise variance grows with the distance the wheel really travelled.
        let mut left_m = l + self.k_left_sqrt_m * l.abs().sqrt() * nl;
        let mut right_m = r + self.k_right_sqrt_m * r.abs().sqrt() * nr;
        if let Some((ql, qr)) = self.tick_lengths_m() {
            // The count of tick edges crossed by a displacement d from an unknown (uniform)
            // encoder phase u is floor(d/q + u): unbiased, variance f(1-f) q^2 with f the
            // fractional tick count (q^2/6 on average). A stateless sampler cannot carry the
            // phase between samples, so this is the exact per-sample marginal.
            let ul: f64 = StandardUniform.sample(rng);
            let ur: f64 = StandardUniform.sample(rng);
            left_m = ql * (left_m / ql + ul).floor();
            right_m = qr * (right_m / qr + ur).floor();
        }
        OdometryInput::Wheels { left_m, right_m }
    }
}

/// The FriWalk smart walker (thesis 4.1.2): unicycle kinematics integrated with the Euler
/// model (4.2), velocity inputs with correlated noise `E`.
///
/// `Default` is thesis Table 4.4 (`E`, `t_s`) plus geometry the thesis does not tabulate,
/// chosen for a rollator-sized walker: 0.6 m track, 0.1 m rear wheels. Its cameras (and where
/// they sit on it) are sensors: see `locus_sensors::camera` and `locus_sensors::rgbd`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FriWalk {
    /// Distance between the rear wheels in metres.
    pub track_width_m: f64,
    /// Rear wheel radius in metres (converts wheel rates to velocities).
    pub wheel_radius_m: f64,
    /// `sigma_v^2` of `E` in m^2/s^2 (Table 4.4: 20 mm^2/s^2).
    pub sigma_v2_m2ps2: f64,
    /// `sigma_omega^2` of `E` in rad^2/s^2 (Table 4.4: 20 mrad^2/s^2).
    pub sigma_omega2_rad2ps2: f64,
    /// `sigma_v_omega` of `E` in m*rad/s^2 (Table 4.4: 2 mrad*mm/s^2).
    pub sigma_v_omega: f64,
    /// Sampling period `t_s` at which `E` was calibrated, in seconds (Table 4.4: 0.2 s).
    pub odometry_period_s: f64,
    /// Largest yaw rate in rad/s (default [`FriWalk::DEFAULT_MAX_ANGULAR_RATE_RADPS`]).
    pub max_angular_rate_radps: f64,
    /// Largest yaw acceleration in rad/s^2 (default
    /// [`FriWalk::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2`]).
    pub max_angular_accel_radps2: f64,
}

impl Default for FriWalk {
    fn default() -> Self {
        Self {
            track_width_m: 0.6,
            wheel_radius_m: 0.1,
            sigma_v2_m2ps2: 20e-6,
            sigma_omega2_rad2ps2: 20e-6,
            sigma_v_omega: 2e-6,
            odometry_period_s: 0.2,
            max_angular_rate_radps: Self::DEFAULT_MAX_ANGULAR_RATE_RADPS,
            max_angular_accel_radps2: Self::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
        }
    }
}

impl FriWalk {
    /// Default largest yaw rate, rad/s: a walker turns with the person pushing it, so its
    /// turn rate is a walking person's. 1.5 rad/s (86 deg/s) takes a 90 degree corner in about
    /// a second, a brisk turn for a rollator user (the thesis drove the FriWalk at 0.3 to
    /// 1.2 m/s over figure-eight paths, 4.5.1). It is above the 1 rad/s the authority study's
    /// actuators give by default (thesis ch. 5) and above what the planner's walks turn at on
    /// their corner arcs of radius R (`sqrt(0.36 m/s^2 / R)`: 0.85 rad/s at R = 0.5 m, more
    /// than 1.5 rad/s only below R = 0.16 m).
    pub const DEFAULT_MAX_ANGULAR_RATE_RADPS: f64 = 1.5;
    /// Default largest yaw acceleration, rad/s^2: a walking person changes their turn rate
    /// within about a step (~0.5 s at a cadence of ~2 steps/s), so 3 rad/s^2 reaches the full
    /// 1.5 rad/s in half a second.
    pub const DEFAULT_MAX_ANGULAR_ACCEL_RADPS2: f64 = 3.0;

    /// Its yaw-rate and yaw-acceleration limits.
    pub fn turn_limits(&self) -> TurnLimits {
        TurnLimits {
            max_angular_rate_radps: self.max_angular_rate_radps,
            max_angular_accel_radps2: self.max_angular_accel_radps2,
        }
    }

    /// Its section of the experiment reference; the defaults are `FriWalk::default()`.
    pub const REFERENCE: Section = Section {
        name: "body.friwalk",
        about: "The FriWalk smart walker (thesis 4.1.2), velocity inputs with noise `E`: `FriWalk(...)`, \
                every field defaulting to Table 4.4.",
        shape: Shape::Fields(&[
            Field::with_default("track_width_m", "number", "m", "0.6", "Distance between the rear wheels."),
            Field::with_default(
                "wheel_radius_m",
                "number",
                "m",
                "0.1",
                "Rear wheel radius (converts wheel rates to velocities).",
            ),
            Field::with_default(
                "sigma_v2_m2ps2",
                "number",
                "m^2/s^2",
                "0.00002",
                "`sigma_v^2` of `E` (Table 4.4: 20 mm^2/s^2).",
            ),
            Field::with_default(
                "sigma_omega2_rad2ps2",
                "number",
                "rad^2/s^2",
                "0.00002",
                "`sigma_omega^2` of `E` (Table 4.4: 20 mrad^2/s^2).",
            ),
            Field::with_default(
                "sigma_v_omega",
                "number",
                "m*rad/s^2",
                "0.000002",
                "`sigma_v_omega` of `E` (Table 4.4); |sigma_v_omega| <= sqrt(sigma_v2 * sigma_omega2).",
            ),
            Field::with_default(
                "odometry_period_s",
                "number",
                "s",
                "0.2",
                "Period `t_s` at which `E` was calibrated; also the default encoder period.",
            ),
            Field::with_default(
                "max_angular_rate_radps",
                "number",
                "rad/s",
                "1.5",
                "Largest yaw rate (> 0): a walker turns as fast as the person pushing it, a 90 deg corner in ~1 s.",
            ),
            Field::with_default(
                "max_angular_accel_radps2",
                "number",
                "rad/s^2",
                "3.0",
                "Largest yaw acceleration (> 0): full turn rate within about a step (0.5 s).",
            ),
        ]),
    };

    /// Checks every field; `E` must be positive semi-definite.
    pub fn validate(&self) -> Result<(), ParamError> {
        params::positive("track_width_m", self.track_width_m)?;
        params::positive("wheel_radius_m", self.wheel_radius_m)?;
        params::non_negative("sigma_v2_m2ps2", self.sigma_v2_m2ps2)?;
        params::non_negative("sigma_omega2_rad2ps2", self.sigma_omega2_rad2ps2)?;
        params::finite("sigma_v_omega", self.sigma_v_omega)?;
        let bound = (self.sigma_v2_m2ps2 * self.sigma_omega2_rad2ps2).sqrt();
        if self.sigma_v_omega.abs() > bound {
            return Err(ParamError::new(
                "sigma_v_omega",
                format!(
                    "|sigma_v_omega| must be <= sqrt(sigma_v2_m2ps2 * sigma_omega2_rad2ps2) = {bound} for E to be a \
                     covariance, got {}",
                    self.sigma_v_omega
                ),
            ));
        }
        params::positive("odometry_period_s", self.odometry_period_s)?;
        self.turn_limits().validate()
    }

    /// The covariance `E` of `[v, omega]` at the calibration period `t_s`.
    pub fn e_matrix(&self) -> Matrix2<f64> {
        Matrix2::new(self.sigma_v2_m2ps2, self.sigma_v_omega, self.sigma_v_omega, self.sigma_omega2_rad2ps2)
    }

    /// A velocity sample from rear-wheel angular rates (rad/s) held over `dt_s`.
    pub fn velocity_from_wheel_rates(&self, left_radps: f64, right_radps: f64, dt_s: f64) -> OdometryInput {
        let (vl, vr) = (left_radps * self.wheel_radius_m, right_radps * self.wheel_radius_m);
        OdometryInput::Velocity { v_mps: 0.5 * (vl + vr), omega_radps: (vr - vl) / self.track_width_m, dt_s }
    }

    /// The input as `(v, omega, dt)`; wheel displacements are read as one sample of the
    /// calibration period `t_s`.
    pub fn velocities(&self, input: &OdometryInput) -> (f64, f64, f64) {
        match *input {
            OdometryInput::Velocity { v_mps, omega_radps, dt_s } => (v_mps, omega_radps, dt_s),
            OdometryInput::Wheels { left_m, right_m } => {
                let ts = self.odometry_period_s;
                (0.5 * (left_m + right_m) / ts, (right_m - left_m) / (self.track_width_m * ts), ts)
            }
        }
    }

    /// Model (4.2) integrated exactly: `(v, omega)` held over `dt` moves the walker along an
    /// arc of length `v dt` turning by `omega dt`. The thesis writes (4.2) with the heading at
    /// the start of the step (forward Euler); at `t_s = 0.2 s` and walking turn rates that
    /// puts each step up to ~1 cm sideways of the arc the walker really drove, a systematic
    /// error far above the noise `E` (it made the filters' NEES ~500 on recorded pedestrian
    /// paths). The exact arc is (4.2) to first order in `omega dt`.
    fn propagate(&self, pose: &Pose, input: &OdometryInput) -> Pose {
        let (v, w, dt) = self.velocities(input);
        arc_step(pose, v * dt, w * dt)
    }

    fn jacobians(&self, pose: &Pose, input: &OdometryInput) -> (Matrix3<f64>, Matrix3x2<f64>) {
        let (v, w, dt) = self.velocities(input);
        let (a, d_ds, d_dgamma) = arc_jacobians(pose, v * dt, w * dt);
        // s = v dt, gamma = omega dt.
        let b = Matrix3x2::new(d_ds[0] * dt, d_dgamma[0] * dt, d_ds[1] * dt, d_dgamma[1] * dt, 0.0, dt);
        (a, b)
    }

    /// `E` scaled to the sample's period: `E t_s / dt`. A velocity averaged over a shorter
    /// interval is noisier; with this scaling the dead-reckoning covariance accumulated over a
    /// given time does not depend on the odometry rate (it matches the thesis at `dt = t_s`).
    /// A zero-length interval gives an infinite variance (nothing was measured).
    fn input_covariance(&self, input: &OdometryInput) -> Matrix2<f64> {
        let (_, _, dt) = self.velocities(input);
        if dt > 0.0 { self.e_matrix() * (self.odometry_period_s / dt) } else { Matrix2::from_element(f64::INFINITY) }
    }

    /// `B E B^T` with the `t_s / dt` scaling of `E` folded into `B` (`B / dt` has finite
    /// entries), so `dt = 0` gives zero rather than `0 * inf`.
    fn process_noise(&self, pose: &Pose, input: &OdometryInput) -> Matrix3<f64> {
        let (_, _, dt) = self.velocities(input);
        if dt <= 0.0 {
            return Matrix3::zeros();
        }
        let (_, b) = self.jacobians(pose, input);
        let b_per_s = b / dt;
        b_per_s * self.e_matrix() * b_per_s.transpose() * (dt * self.odometry_period_s)
    }

    fn sample_reading<R: rand::Rng + ?Sized>(&self, truth: &OdometryInput, rng: &mut R) -> OdometryInput {
        let (v, w, dt) = self.velocities(truth);
        if dt <= 0.0 {
            return OdometryInput::Velocity { v_mps: v, omega_radps: w, dt_s: dt };
        }
        let n1: f64 = StandardNormal.sample(rng);
        let n2: f64 = StandardNormal.sample(rng);
        // Lower Cholesky factor of E (validate() guarantees E is PSD).
        let l11 = self.sigma_v2_m2ps2.sqrt();
        let l21 = if l11 > 0.0 { self.sigma_v_omega / l11 } else { 0.0 };
        let l22 = (self.sigma_omega2_rad2ps2 - l21 * l21).max(0.0).sqrt();
        let scale = (self.odometry_period_s / dt).sqrt();
        OdometryInput::Velocity {
            v_mps: v + scale * l11 * n1,
            omega_radps: w + scale * (l21 * n1 + l22 * n2),
            dt_s: dt,
        }
    }
}

/// A robot body: motion model, Jacobians and odometry noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Body {
    /// Differential drive with wheel encoders (thesis 6.4).
    Unicycle(Unicycle),
    /// The FriWalk smart walker (thesis 4.1.2).
    FriWalk(FriWalk),
}

impl Body {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "body",
        about: "A robot's kinematics and odometry noise model: `body:` of a robot or of a placement study.",
        shape: Shape::Variants(&[
            Variant::section("Unicycle", "body.unicycle", "Differential drive with wheel encoders (thesis 6.4)."),
            Variant::section("FriWalk", "body.friwalk", "The FriWalk smart walker (thesis 4.1.2)."),
        ]),
    };

    /// A short stable name: `"unicycle"` or `"friwalk"`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Unicycle(_) => "unicycle",
            Self::FriWalk(_) => "friwalk",
        }
    }

    /// Checks every parameter.
    pub fn validate(&self) -> Result<(), ParamError> {
        match self {
            Self::Unicycle(u) => u.validate(),
            Self::FriWalk(f) => f.validate(),
        }
    }

    /// Its yaw-rate and yaw-acceleration limits.
    pub fn turn_limits(&self) -> TurnLimits {
        match self {
            Self::Unicycle(u) => u.turn_limits(),
            Self::FriWalk(f) => f.turn_limits(),
        }
    }

    /// Radius of the collision disk: half the track width (the wheels are the outermost
    /// points of both bodies across the direction of travel).
    pub fn radius_m(&self) -> f64 {
        match self {
            Self::Unicycle(u) => 0.5 * u.track_width_m,
            Self::FriWalk(f) => 0.5 * f.track_width_m,
        }
    }

    /// `p + G(p, u)`: the pose after applying `input` at `pose` (heading wrapped).
    pub fn propagate(&self, pose: &Pose, input: &OdometryInput) -> Pose {
        match self {
            Self::Unicycle(u) => u.propagate(pose, input),
            Self::FriWalk(f) => f.propagate(pose, input),
        }
    }

    /// [`Body::propagate`] of many states `[x, y, theta]` through one input (the UKF's sigma
    /// points): the input conversion and the arc's chord are computed once, not per state.
    /// Results equal `propagate` state by state.
    pub fn propagate_many(&self, states: &mut [Vector3<f64>], input: &OdometryInput) {
        match self {
            Self::Unicycle(u) => {
                let (l, r) = u.wheel_displacements(input);
                let (s, gamma) = u.arc(l, r);
                let chord = s * sinc(0.5 * gamma);
                for x in states {
                    *x = arc_step_with_chord(&Pose::from_vector(x), chord, gamma).to_vector();
                }
            }
            Self::FriWalk(_) => {
                for x in states {
                    *x = self.propagate(&Pose::from_vector(x), input).to_vector();
                }
            }
        }
    }

    /// A symmetric sigma set through the motion model, with `B E B^T` at its centre and the
    /// sine and cosine of every propagated heading (what the UKF's circular mean needs):
    /// everything its predict asks of the body, in one pass.
    ///
    /// `states[0]` is the centre; `states[1 + k]` and `states[1 + K + k]` (`K =
    /// heading_offsets_rad.len()`) have the headings `theta_0 + d_k` and `theta_0 - d_k`
    /// (mod 2 pi), `d_k = heading_offsets_rad[k]`; `trig` receives `(sin, cos)` of each
    /// propagated heading. The noise is [`Body::process_noise`] at `states[0]`'s pose, bit for
    /// bit, and the headings are [`Body::propagate_many`]'s.
    ///
    /// For the unicycle the sines and cosines come from `K + 2` `sin_cos` calls (5 for the
    /// UKF's 7 points) instead of one per mid-arc and per final heading and one for the chord
    /// factor (15): the centre's mid-arc heading `theta_0 + gamma/2`, the half turn `gamma/2`
    /// (which also gives the chord factor) and the `d_k`; every other mid-arc and final heading
    /// is one of them rotated by the angle-addition formulas. Positions therefore agree with
    /// [`Body::propagate_many`] to rounding (a few ulp of the heading's sine and cosine), not
    /// bit for bit. The FriWalk propagates each point on its own.
    ///
    /// # Panics
    /// If `states.len() != 2 K + 1` or `trig.len() != states.len()` (a caller's bug).
    pub fn propagate_sigmas_with_noise(
        &self,
        states: &mut [Vector3<f64>],
        heading_offsets_rad: &[f64],
        trig: &mut [(f64, f64)],
        input: &OdometryInput,
    ) -> Matrix3<f64> {
        let k = heading_offsets_rad.len();
        assert!(states.len() == 2 * k + 1 && trig.len() == states.len(), "a sigma set is a centre and K pairs");
        let pose = Pose::from_vector(&states[0]);
        match self {
            Self::Unicycle(u) => {
                let (l, r) = u.wheel_displacements(input);
                let (s, gamma) = u.arc(l, r);
                let half = 0.5 * gamma;
                let (sin_half, cos_half) = half.sin_cos();
                let sc = sinc_with_sin(half, sin_half);
                let chord = s * sc;
                let centre = (pose.theta_rad + half).sin_cos();
                let (_, b) = u.wheel_jacobians(arc_jacobians_at(s, half, centre, sc));
                let noise = b * u.input_covariance(input) * b.transpose();
                // One point along its arc from the sine and cosine of its mid-arc heading; the
                // final heading's are those rotated by the second half turn.
                let step = |x: &mut Vector3<f64>, (sin_phi, cos_phi): (f64, f64)| {
                    *x = arc_step_along(&Pose::from_vector(x), chord, gamma, (sin_phi, cos_phi)).to_vector();
                    (sin_phi * cos_half + cos_phi * sin_half, cos_phi * cos_half - sin_phi * sin_half)
                };
                trig[0] = step(&mut states[0], centre);
                let (sin_0, cos_0) = centre;
                for (j, d) in heading_offsets_rad.iter().enumerate() {
                    let (sin_d, cos_d) = d.sin_cos();
                    let plus = (sin_0 * cos_d + cos_0 * sin_d, cos_0 * cos_d - sin_0 * sin_d);
                    let minus = (sin_0 * cos_d - cos_0 * sin_d, cos_0 * cos_d + sin_0 * sin_d);
                    trig[1 + j] = step(&mut states[1 + j], plus);
                    trig[1 + k + j] = step(&mut states[1 + k + j], minus);
                }
                noise
            }
            Self::FriWalk(_) => {
                let noise = self.process_noise(&pose, input);
                self.propagate_many(states, input);
                for (t, x) in trig.iter_mut().zip(states.iter()) {
                    *t = x[2].sin_cos();
                }
                noise
            }
        }
    }

    /// `(I + dG/dp, dG/du)` at `(pose, input)`, `u` in the body's native input coordinates
    /// (`[L, R]` in metres for the unicycle, `[v, omega]` for the FriWalk).
    pub fn jacobians(&self, pose: &Pose, input: &OdometryInput) -> (Matrix3<f64>, Matrix3x2<f64>) {
        match self {
            Self::Unicycle(u) => u.jacobians(pose, input),
            Self::FriWalk(f) => f.jacobians(pose, input),
        }
    }

    /// Covariance `E` of the native input noise for this (measured) input.
    pub fn input_covariance(&self, input: &OdometryInput) -> Matrix2<f64> {
        match self {
            Self::Unicycle(u) => u.input_covariance(input),
            Self::FriWalk(f) => f.input_covariance(input),
        }
    }

    /// `B E B^T`, the second term of (4.4).
    pub fn process_noise(&self, pose: &Pose, input: &OdometryInput) -> Matrix3<f64> {
        match self {
            Self::Unicycle(u) => {
                let (_, b) = u.jacobians(pose, input);
                b * u.input_covariance(input) * b.transpose()
            }
            Self::FriWalk(f) => f.process_noise(pose, input),
        }
    }

    /// `(I + dG/dp, B E B^T)` in one pass: everything the covariance propagation (4.4) needs.
    pub fn linearize(&self, pose: &Pose, input: &OdometryInput) -> (Matrix3<f64>, Matrix3<f64>) {
        match self {
            Self::Unicycle(u) => {
                let (a, b) = u.jacobians(pose, input);
                (a, b * u.input_covariance(input) * b.transpose())
            }
            Self::FriWalk(f) => (f.jacobians(pose, input).0, f.process_noise(pose, input)),
        }
    }

    /// What perfect encoders read for a motion along an exact circular arc from `from` to `to`
    /// in `dt_s`: the heading change `gamma = wrap(theta_to - theta_from)` and the arc length
    /// from the chord (`s = chord * (gamma/2) / sin(gamma/2)`, negative when the chord points
    /// backwards). The unicycle gets `L = s - gamma b/2`, `R = s + gamma b/2` (then
    /// `propagate(from, true_input(from, to)) == to`); the FriWalk gets `v = s/dt`,
    /// `omega = gamma/dt` (its Euler model reaches `to` exactly only on straight motion).
    /// `dt_s` must be > 0 for the FriWalk.
    pub fn true_input(&self, from: &Pose, to: &Pose, dt_s: f64) -> OdometryInput {
        let (s, gamma) = arc_between(from, to);
        match self {
            Self::Unicycle(u) => {
                let half = 0.5 * gamma * u.track_width_m;
                OdometryInput::Wheels { left_m: s - half, right_m: s + half }
            }
            Self::FriWalk(_) => OdometryInput::Velocity { v_mps: s / dt_s, omega_radps: gamma / dt_s, dt_s },
        }
    }

    /// A simulated encoder reading for the true motion `truth`, in the body's native input:
    /// the unicycle adds independent `N(0, k^2 |d|)` to each wheel displacement `d` (the true
    /// one) and optionally quantises to encoder ticks; the FriWalk adds `N(0, E t_s / dt)` to
    /// `(v, omega)`.
    pub fn sample_reading<R: rand::Rng + ?Sized>(&self, truth: &OdometryInput, rng: &mut R) -> OdometryInput {
        match self {
            Self::Unicycle(u) => u.sample_reading(truth, rng),
            Self::FriWalk(f) => f.sample_reading(truth, rng),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Vector2, Vector3};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn unicycle() -> Unicycle {
        Unicycle {
            wheel_radius_left_m: 0.05,
            wheel_radius_right_m: 0.05,
            track_width_m: 0.5,
            k_left_sqrt_m: 0.004,
            k_right_sqrt_m: 0.004,
            encoder_ticks_per_rev: None,
            max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
            max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
        }
    }

    fn pose_close(a: &Pose, b: &Pose, tol: f64) -> bool {
        (a.x_m - b.x_m).abs() < tol && (a.y_m - b.y_m).abs() < tol && wrap_angle(a.theta_rad - b.theta_rad).abs() < tol
    }

    /// The sigma-set propagation against `process_noise` and `propagate_many`: the noise and
    /// the headings bit for bit, the positions and the headings' sines and cosines (rotated
    /// by the angle-addition formulas for the unicycle) to rounding, the FriWalk's bit for bit.
    #[test]
    fn propagate_sigmas_with_noise_agrees_with_process_noise_and_propagate_many() {
        use rand::RngExt;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let bodies = [Body::Unicycle(unicycle()), Body::FriWalk(FriWalk::default())];
        let (mut worst_position_m, mut worst_trig): (f64, f64) = (0.0, 0.0);
        for body in &bodies {
            for case in 0..2000 {
                let centre = Vector3::new(
                    rng.random::<f64>() * 20.0 - 10.0,
                    rng.random::<f64>() * 20.0 - 10.0,
                    wrap_angle(rng.random::<f64>() * 8.0 - 4.0),
                );
                // Offsets from rounding-small to several radians (a wide heading prior).
                let scale = [1e-9, 1e-3, 0.1, 1.0, 3.0][case % 5];
                let offsets: Vec<f64> = (0..3).map(|_| (rng.random::<f64>() * 2.0 - 1.0) * scale).collect();
                let mut states = vec![centre; 7];
                for (j, d) in offsets.iter().enumerate() {
                    let xy = Vector3::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5, 0.0);
                    states[1 + j] = centre + xy + Vector3::new(0.0, 0.0, *d);
                    states[4 + j] = centre - xy - Vector3::new(0.0, 0.0, *d);
                }
                for s in &mut states {
                    s[2] = wrap_angle(s[2]);
                }
                // Straight, gentle, sharp and pivoting turns (both sinc branches).
                let turn = [0.0, 1e-5, 0.01, 0.5, 3.0][rng.random_range(0..5)];
                let input = match body {
                    Body::Unicycle(_) => {
                        let s = rng.random::<f64>() * 0.02 - 0.005;
                        OdometryInput::Wheels { left_m: s - turn * 0.2, right_m: s + turn * 0.2 }
                    }
                    Body::FriWalk(_) => {
                        OdometryInput::Velocity { v_mps: rng.random::<f64>(), omega_radps: turn, dt_s: 0.01 }
                    }
                };
                let expected_noise = body.process_noise(&Pose::from_vector(&states[0]), &input);
                let mut expected = states.clone();
                body.propagate_many(&mut expected, &input);
                let mut trig = [(0.0, 0.0); 7];
                let noise = body.propagate_sigmas_with_noise(&mut states, &offsets, &mut trig, &input);
                assert_eq!(noise.map(f64::to_bits), expected_noise.map(f64::to_bits), "{input:?}");
                for ((a, b), (sin, cos)) in states.iter().zip(&expected).zip(trig) {
                    assert_eq!(a[2].to_bits(), b[2].to_bits(), "heading, {input:?}");
                    let (sin_b, cos_b) = b[2].sin_cos();
                    worst_trig = worst_trig.max((sin - sin_b).abs()).max((cos - cos_b).abs());
                    let off = (a[0] - b[0]).abs().max((a[1] - b[1]).abs());
                    worst_position_m = worst_position_m.max(off);
                    if matches!(body, Body::FriWalk(_)) {
                        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "{input:?}");
                    }
                }
            }
        }
        // The stored headings (sums, wrapped) are within a few ulp(pi) ~ 4.4e-16 of the angles
        // the formulas rotate to (seen: 1.0e-15). Chords of at most a few centimetres make
        // the sines' rounding ~1e-17 m; a coordinate of up to 10 m rounds at ulp(10) ~ 1.8e-15
        // (seen: 8.9e-16).
        assert!(worst_trig <= 2e-15, "sines and cosines off by {worst_trig}");
        assert!(worst_position_m <= 4e-15, "positions off by {worst_position_m} m");
    }

    #[test]
    fn propagate_many_equals_propagate_bitwise() {
        let inputs = [
            OdometryInput::Wheels { left_m: 0.012, right_m: 0.0135 },
            OdometryInput::Wheels { left_m: 0.0, right_m: 0.0 },
            OdometryInput::Velocity { v_mps: 0.4, omega_radps: -0.3, dt_s: 0.2 },
        ];
        let states = [Vector3::new(1.0, -2.0, 3.1), Vector3::new(0.0, 0.0, -3.0), Vector3::new(5.0, 1.0, 7.0)];
        for body in [Body::Unicycle(unicycle()), Body::FriWalk(FriWalk::default())] {
            for input in &inputs {
                let mut many = states;
                body.propagate_many(&mut many, input);
                for (m, s) in many.iter().zip(&states) {
                    assert_eq!(*m, body.propagate(&Pose::from_vector(s), input).to_vector());
                }
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn true_input_round_trip(
            x in -50.0f64..50.0, y in -50.0f64..50.0, theta in -10.0f64..10.0,
            l in -1.0f64..1.0, r in -1.0f64..1.0,
        ) {
            let body = Body::Unicycle(unicycle());
            let p = Pose::new(x, y, theta);
            // Wrapping invariant of the constructor.
            proptest::prop_assert!(p.theta_rad > -PI && p.theta_rad <= PI);
            let input = OdometryInput::Wheels { left_m: l, right_m: r };
            let q = body.propagate(&p, &input);
            proptest::prop_assert!(q.theta_rad > -PI && q.theta_rad <= PI);
            // |gamma| = |r - l| / 0.5 <= 4 rad can exceed pi: then the motion is not the
            // shortest arc and only the end pose (not the input) is recovered.
            let back = body.propagate(&p, &body.true_input(&p, &q, 0.1));
            proptest::prop_assert!(pose_close(&back, &q, 1e-9), "{:?} vs {:?}", back, q);
        }
    }

    #[test]
    fn sinc_helpers_match_closed_forms() {
        for &u in &[1e-8f64, 1e-4, 9e-4, 1.1e-3, 0.05, 0.099, 0.101, 0.7, 1.5] {
            let exact = u.sin() / u;
            assert!((sinc(u) - exact).abs() < 1e-15, "sinc {u}");
            // Central difference of the closed form: truncation ~h^2, rounding ~eps/h.
            let h = 1e-5;
            let fd = ((u + h).sin() / (u + h) - (u - h).sin() / (u - h)) / (2.0 * h);
            assert!((sinc_prime(u) - fd).abs() < 1e-9, "sinc' {u}: {} vs {fd}", sinc_prime(u));
        }
        assert_eq!(sinc(0.0), 1.0);
        assert_eq!(sinc_prime(0.0), 0.0);
    }

    #[test]
    fn straight_and_pivot_motion() {
        let body = Body::Unicycle(unicycle());
        let p = Pose::new(1.0, 2.0, 0.5);
        let q = body.propagate(&p, &OdometryInput::Wheels { left_m: 0.3, right_m: 0.3 });
        assert!(pose_close(&q, &Pose::new(1.0 + 0.3 * 0.5f64.cos(), 2.0 + 0.3 * 0.5f64.sin(), 0.5), 1e-15));
        // Turning in place: wheels opposite, gamma = 2 * 0.1 / 0.5.
        let q = body.propagate(&p, &OdometryInput::Wheels { left_m: -0.1, right_m: 0.1 });
        assert!(pose_close(&q, &Pose::new(1.0, 2.0, 0.9), 1e-15));
        // A quarter circle of radius 1 m turning left from the origin ends at (1, 1, pi/2).
        let s = PI / 2.0;
        let half = 0.5 * (PI / 2.0) * 0.5;
        let q = body.propagate(&Pose::default(), &OdometryInput::Wheels { left_m: s - half, right_m: s + half });
        assert!(pose_close(&q, &Pose::new(1.0, 1.0, PI / 2.0), 1e-14), "{q:?}");
    }

    #[test]
    fn velocity_and_wheel_inputs_agree() {
        let u = unicycle();
        let body = Body::Unicycle(u.clone());
        let p = Pose::new(0.2, -0.3, 2.0);
        let vel = OdometryInput::Velocity { v_mps: 0.8, omega_radps: -0.4, dt_s: 0.1 };
        let (l, r) = u.wheel_displacements(&vel);
        let wheels = OdometryInput::Wheels { left_m: l, right_m: r };
        assert!(pose_close(&body.propagate(&p, &vel), &body.propagate(&p, &wheels), 1e-15));
        let f = FriWalk::default();
        let (v, w, dt) = f.velocities(&OdometryInput::Wheels { left_m: 0.1, right_m: 0.16 });
        assert!((v - 0.13 / 0.2).abs() < 1e-12 && (w - 0.06 / 0.6 / 0.2).abs() < 1e-12 && dt == 0.2);
        let OdometryInput::Velocity { v_mps, omega_radps, .. } = f.velocity_from_wheel_rates(2.0, 3.0, 0.2) else {
            panic!("velocity_from_wheel_rates returns a velocity sample");
        };
        assert!((v_mps - 0.25).abs() < 1e-15 && (omega_radps - 0.1 / 0.6).abs() < 1e-15);
    }

    #[test]
    fn true_input_inverts_propagate_on_arcs() {
        let body = Body::Unicycle(unicycle());
        let starts = [Pose::new(0.0, 0.0, 0.0), Pose::new(3.0, -1.0, 2.9), Pose::new(-2.0, 4.0, -3.1)];
        let increments =
            [(0.1, 0.1), (0.1, 0.12), (-0.2, -0.15), (0.3, -0.3), (0.0, 0.4), (1.0, 1.0 + 1e-9), (-1.2, 0.35)];
        for p in &starts {
            for &(l, r) in &increments {
                let q = body.propagate(p, &OdometryInput::Wheels { left_m: l, right_m: r });
                let OdometryInput::Wheels { left_m, right_m } = body.true_input(p, &q, 0.1) else {
                    panic!("unicycle true_input returns wheels");
                };
                // 1e-12: a handful of roundings on O(1) quantities.
                assert!((left_m - l).abs() < 1e-12 && (right_m - r).abs() < 1e-12, "{l} {r} -> {left_m} {right_m}");
                let back = body.propagate(p, &OdometryInput::Wheels { left_m, right_m });
                assert!(pose_close(&back, &q, 1e-12));
            }
        }
        // FriWalk: exact for straight motion; rates are arc/dt and gamma/dt.
        let fw = Body::FriWalk(FriWalk::default());
        let p = Pose::new(1.0, 1.0, 0.7);
        let q = Pose::new(1.0 + 0.5 * 0.7f64.cos(), 1.0 + 0.5 * 0.7f64.sin(), 0.7);
        let input = fw.true_input(&p, &q, 0.2);
        assert!(pose_close(&fw.propagate(&p, &input), &q, 1e-14));
        let q = body.propagate(&p, &OdometryInput::Wheels { left_m: 0.1, right_m: 0.2 });
        let OdometryInput::Velocity { v_mps, omega_radps, dt_s } = fw.true_input(&p, &q, 0.2) else {
            panic!("friwalk true_input returns velocities");
        };
        assert!((v_mps - 0.15 / 0.2).abs() < 1e-12 && (omega_radps - 0.2 / 0.2).abs() < 1e-12 && dt_s == 0.2);
    }

    /// Central finite differences of `propagate` against the analytic Jacobians.
    fn check_jacobians(body: &Body, pose: &Pose, input: &OdometryInput) {
        let (a, b) = body.jacobians(pose, input);
        let h = 1e-6;
        let f = |p: &Pose, u: &OdometryInput| body.propagate(p, u).to_vector();
        let diff = |hi: Vector3<f64>, lo: Vector3<f64>| {
            let mut d = hi - lo;
            d[2] = wrap_angle(d[2]);
            d / (2.0 * h)
        };
        for k in 0..3 {
            let mut hi = pose.to_vector();
            let mut lo = pose.to_vector();
            hi[k] += h;
            lo[k] -= h;
            let fd = diff(f(&Pose::from_vector(&hi), input), f(&Pose::from_vector(&lo), input));
            // Truncation h^2 * |f'''| ~ 1e-12, rounding eps / h ~ 1e-10.
            assert!((fd - a.column(k)).norm() < 1e-8, "dG/dp col {k}: {fd} vs {}", a.column(k));
        }
        let native = |u0: f64, u1: f64| match (body, input) {
            (Body::Unicycle(_), _) => OdometryInput::Wheels { left_m: u0, right_m: u1 },
            (Body::FriWalk(fw), _) => {
                OdometryInput::Velocity { v_mps: u0, omega_radps: u1, dt_s: fw.velocities(input).2 }
            }
        };
        let u = match body {
            Body::Unicycle(uc) => {
                let (l, r) = uc.wheel_displacements(input);
                Vector2::new(l, r)
            }
            Body::FriWalk(fw) => {
                let (v, w, _) = fw.velocities(input);
                Vector2::new(v, w)
            }
        };
        for k in 0..2 {
            let (mut hi, mut lo) = (u, u);
            hi[k] += h;
            lo[k] -= h;
            let fd = diff(f(pose, &native(hi[0], hi[1])), f(pose, &native(lo[0], lo[1])));
            assert!((fd - b.column(k)).norm() < 1e-8, "dG/du col {k}: {fd} vs {}", b.column(k));
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let bodies = [Body::Unicycle(unicycle()), Body::FriWalk(FriWalk::default())];
        let poses = [Pose::new(0.0, 0.0, 0.0), Pose::new(1.0, -2.0, 2.5), Pose::new(0.3, 0.1, -1.2)];
        let inputs = [
            OdometryInput::Wheels { left_m: 0.1, right_m: 0.1 },
            OdometryInput::Wheels { left_m: 0.1, right_m: 0.1 + 2e-5 },
            OdometryInput::Wheels { left_m: 0.05, right_m: 0.2 },
            OdometryInput::Wheels { left_m: -0.3, right_m: 0.25 },
            OdometryInput::Velocity { v_mps: 1.2, omega_radps: 0.8, dt_s: 0.05 },
        ];
        for body in &bodies {
            for p in &poses {
                for u in &inputs {
                    check_jacobians(body, p, u);
                }
            }
        }
    }

    #[test]
    fn process_noise_is_b_e_bt() {
        for body in [Body::Unicycle(unicycle()), Body::FriWalk(FriWalk::default())] {
            let p = Pose::new(0.5, 0.5, 1.0);
            let u = OdometryInput::Velocity { v_mps: 0.7, omega_radps: 0.3, dt_s: 0.1 };
            let (_, b) = body.jacobians(&p, &u);
            let q = b * body.input_covariance(&u) * b.transpose();
            let q2 = body.process_noise(&p, &u);
            assert!((q - q2).norm() <= 1e-15 * q.norm().max(1e-300) * 10.0, "{}: {q} vs {q2}", body.kind());
            assert_eq!(body.linearize(&p, &u).1, q2);
        }
        // A zero-length FriWalk sample adds no noise (and no NaN from 0 * inf).
        let fw = Body::FriWalk(FriWalk::default());
        let u = OdometryInput::Velocity { v_mps: 0.0, omega_radps: 0.0, dt_s: 0.0 };
        assert_eq!(fw.process_noise(&Pose::default(), &u), Matrix3::zeros());
    }

    #[test]
    fn validate_names_fields() {
        let mut u = unicycle();
        u.k_left_sqrt_m = -0.1;
        let e = Body::Unicycle(u.clone()).validate().unwrap_err();
        assert_eq!((e.field.as_str(), e.message.as_str()), ("k_left_sqrt_m", "must be finite and >= 0, got -0.1"));
        u.k_left_sqrt_m = 0.0;
        u.encoder_ticks_per_rev = Some(0);
        assert_eq!(u.validate().unwrap_err().field, "encoder_ticks_per_rev");
        let mut f = FriWalk { sigma_v_omega: 1e-3, ..FriWalk::default() };
        assert_eq!(f.validate().unwrap_err().field, "sigma_v_omega");
        f.sigma_v_omega = 0.0;
        f.odometry_period_s = 0.0;
        assert_eq!(f.validate().unwrap_err().field, "odometry_period_s");
        assert!(FriWalk::default().validate().is_ok());
        assert!(unicycle().validate().is_ok());
    }

    #[test]
    fn turn_limits_are_validated_and_default_when_absent() {
        for (field, bad) in
            [("max_angular_rate_radps", 0.0), ("max_angular_rate_radps", f64::NAN), ("max_angular_accel_radps2", -1.0)]
        {
            let mut u = unicycle();
            let mut f = FriWalk::default();
            if field == "max_angular_rate_radps" {
                (u.max_angular_rate_radps, f.max_angular_rate_radps) = (bad, bad);
            } else {
                (u.max_angular_accel_radps2, f.max_angular_accel_radps2) = (bad, bad);
            }
            assert_eq!(u.validate().unwrap_err().field, field);
            assert_eq!(f.validate().unwrap_err().field, field);
        }
        let f = FriWalk { max_angular_accel_radps2: f64::INFINITY, ..FriWalk::default() };
        assert_eq!(f.validate().unwrap_err().field, "max_angular_accel_radps2");
        let u: Unicycle = serde_json::from_str(
            r#"{"wheel_radius_left_m":0.05,"wheel_radius_right_m":0.05,"track_width_m":0.5,"k_left_sqrt_m":0.004,"k_right_sqrt_m":0.004}"#,
        )
        .unwrap();
        assert_eq!(u.turn_limits(), unicycle().turn_limits());
        assert_eq!(u.turn_limits(), TurnLimits { max_angular_rate_radps: 3.0, max_angular_accel_radps2: 3.2 });
        let b = Body::FriWalk(FriWalk::default());
        assert_eq!(b.turn_limits(), TurnLimits { max_angular_rate_radps: 1.5, max_angular_accel_radps2: 3.0 });
    }

    #[test]
    fn the_limiter_bounds_the_rate_and_its_change() {
        let t = TurnLimits { max_angular_rate_radps: 1.5, max_angular_accel_radps2: 3.0 };
        let dt = 0.01;
        // From rest towards 10 rad/s: +0.03 rad/s per 10 ms until the 1.5 rad/s cap (50 steps).
        let mut w = 0.0;
        for k in 1..=60 {
            let next = t.limit_omega(w, 10.0, dt);
            assert!((next - w).abs() <= 3.0 * dt + 1e-12 && next.abs() <= 1.5);
            assert!((next - (0.03 * k as f64).min(1.5)).abs() < 1e-12, "step {k}: {next}");
            w = next;
        }
        // A command within reach is applied exactly; a reversal is ramped, through zero.
        assert_eq!(t.limit_omega(1.0, 1.02, dt), 1.02);
        assert_eq!(t.limit_omega(1.0, -1.0, dt), 0.97);
        assert_eq!(t.limit_omega(-1.5, -9.0, dt), -1.5);
        // Chatter of +-7 rad/s every period is reduced to a wiggle of one step.
        let mut w = 0.0;
        for k in 0..100 {
            let wanted = if k % 2 == 0 { 7.0 } else { -7.0 };
            w = t.limit_omega(w, wanted, dt);
            assert!(w.abs() <= 0.03 + 1e-12, "{w}");
        }
        // A longer control period allows a proportionally larger step; no time, no change.
        assert!((t.limit_omega(0.0, 1.0, 0.05) - 0.15).abs() < 1e-12);
        assert_eq!(t.limit_omega(0.4, 1.0, 0.0), 0.4);
        // Infinite commands saturate; NaN stays NaN (the engine reports it as a non-finite pose).
        assert_eq!(t.limit_omega(1.49, f64::INFINITY, dt), 1.5);
        assert_eq!(t.limit_omega(-1.49, f64::NEG_INFINITY, dt), -1.5);
        assert!(t.limit_omega(0.0, f64::NAN, dt).is_nan());
        assert!(t.limit_omega(f64::NAN, 0.0, dt).is_nan());
    }

    #[test]
    fn serde_round_trip_and_defaults() {
        let body = Body::Unicycle(Unicycle { encoder_ticks_per_rev: Some(2048), ..unicycle() });
        let json = serde_json::to_string(&body).unwrap();
        assert_eq!(serde_json::from_str::<Body>(&json).unwrap(), body);
        // FriWalk fields default to Table 4.4; unknown fields are rejected.
        let fw: Body = serde_json::from_str(r#"{"FriWalk":{"track_width_m":0.7}}"#).unwrap();
        assert_eq!(fw, Body::FriWalk(FriWalk { track_width_m: 0.7, ..FriWalk::default() }));
        assert!(serde_json::from_str::<Body>(r#"{"FriWalk":{"track":0.7}}"#).is_err());
        assert!(
            serde_json::from_str::<Unicycle>(
                r#"{"wheel_radius_left_m":0.05,"wheel_radius_right_m":0.05,"track_width_m":0.5,"k_left_sqrt_m":0.004,"k_right_sqrt_m":0.004,"colour":1}"#
            )
            .is_err()
        );
    }

    /// Whitened sample covariance `L^-1 S L^-T` of `errors` against the model covariance `p`.
    fn whitened(errors: &[Vector3<f64>], p: &Matrix3<f64>) -> Matrix3<f64> {
        let n = errors.len() as f64;
        let mean = errors.iter().fold(Vector3::zeros(), |a, e| a + e) / n;
        let s = errors.iter().fold(Matrix3::zeros(), |a, e| a + (e - mean) * (e - mean).transpose()) / (n - 1.0);
        let l = nalgebra::Cholesky::new(*p).expect("model covariance is PD").l();
        let li = l.try_inverse().expect("PD factor is invertible");
        li * s * li.transpose()
    }

    /// Dead reckoning with sampled readings, Monte Carlo, against the propagated (4.4)
    /// covariance along the true trajectory.
    fn monte_carlo_matches_propagation(body: &Body, truth_input: OdometryInput, steps: usize, seed: u64) {
        let runs = 10_000;
        let start = Pose::new(0.5, -0.2, 0.3);
        let mut truth = vec![start];
        let mut p = Matrix3::zeros();
        for k in 0..steps {
            let (a, q) = body.linearize(&truth[k], &truth_input);
            p = a * p * a.transpose() + q;
            truth.push(body.propagate(&truth[k], &truth_input));
        }
        let end = truth[steps];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let errors: Vec<Vector3<f64>> = (0..runs)
            .map(|_| {
                let mut est = start;
                for _ in 0..steps {
                    let reading = body.sample_reading(&truth_input, &mut rng);
                    est = body.propagate(&est, &reading);
                }
                Vector3::new(est.x_m - end.x_m, est.y_m - end.y_m, wrap_angle(est.theta_rad - end.theta_rad))
            })
            .collect();
        let w = whitened(&errors, &p);
        // For N Gaussian samples the whitened sample covariance has std sqrt(2/N) on the
        // diagonal and sqrt(1/N) off it (0.014 / 0.010 for N = 1e4): 5 sigma of the diagonal
        // bounds every entry (false-failure odds ~1e-6 per entry, and the seed is fixed);
        // +0.01 covers the second-order linearisation bias (sigma_theta^2 < 1e-3 here).
        let tol = 5.0 * (2.0 / runs as f64).sqrt() + 0.01;
        let dev = (w - Matrix3::identity()).abs().max();
        assert!(dev < tol, "{}: whitened covariance {w} deviates by {dev} > {tol}", body.kind());
    }

    #[test]
    fn monte_carlo_unicycle_covariance() {
        let body = Body::Unicycle(unicycle());
        monte_carlo_matches_propagation(&body, OdometryInput::Wheels { left_m: 0.01, right_m: 0.012 }, 100, 7);
    }

    #[test]
    fn monte_carlo_friwalk_covariance() {
        let body = Body::FriWalk(FriWalk::default());
        let input = OdometryInput::Velocity { v_mps: 0.6, omega_radps: 0.15, dt_s: 0.2 };
        monte_carlo_matches_propagation(&body, input, 100, 11);
    }

    #[test]
    fn quantised_reading_is_unbiased_with_expected_variance() {
        let u = Unicycle { k_left_sqrt_m: 0.0, k_right_sqrt_m: 0.0, encoder_ticks_per_rev: Some(1024), ..unicycle() };
        let (q, _) = u.tick_lengths_m().expect("quantised");
        let body = Body::Unicycle(u.clone());
        let truth = OdometryInput::Wheels { left_m: 0.01, right_m: -0.0037 };
        let n = 100_000;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut sum, mut sum2) = (0.0, 0.0);
        for _ in 0..n {
            let OdometryInput::Wheels { left_m, right_m } = body.sample_reading(&truth, &mut rng) else {
                panic!("unicycle readings are wheel displacements");
            };
            // Readings are whole ticks.
            assert!(((left_m / q) - (left_m / q).round()).abs() < 1e-9);
            assert!(((right_m / q) - (right_m / q).round()).abs() < 1e-9);
            sum += left_m - 0.01;
            sum2 += (left_m - 0.01).powi(2);
        }
        let f = (0.01 / q).fract();
        let var = f * (1.0 - f) * q * q;
        let mean = sum / n as f64;
        // Mean of N draws: std sqrt(var / N); 5 sigma.
        assert!(mean.abs() < 5.0 * (var / n as f64).sqrt(), "bias {mean}");
        // Second moment of a two-point distribution: relative std < sqrt(2/N)*few; 5%.
        assert!((sum2 / n as f64 / var - 1.0).abs() < 0.05);
        // The filter is told the average quantisation variance q^2/6.
        let e = body.input_covariance(&OdometryInput::Wheels { left_m: 0.0, right_m: 0.0 });
        assert!((e[(0, 0)] - q * q / 6.0).abs() < 1e-18);
    }
}
