//! Drives: what a robot is told to do, as `(v, omega)` commands over time.
//!
//! - Open loop ([`Drive::straight`], [`Drive::circle`], [`Drive::figure_eight`]): constant or
//!   piecewise-constant commands; the ground truth integrates them exactly, so the planned path
//!   is followed without feedback (walls and other robots aside).
//! - Tracked ([`Drive::waypoints`], [`Drive::replay`]): a time-parameterised reference (a
//!   smoothed polyline with a speed profile, or an interpolated recording) followed by a
//!   feedback law on the *true* pose, so the robot returns to the plan after a disturbance.
//!
//! Time `t_s` is measured from the start of the drive.

pub(crate) mod path;
mod replay;

use crate::authority::{Authority, ControlSample};
use crate::estimators::Estimator;
use crate::kinematics::{TurnLimits, arc_step, sinc};
use locus_sensors::params::{self, ParamError};
use locus_sensors::reference::{Field, Section, Shape, Variant};
use locus_worlds::paths::RecordedPath;
use locus_worlds::{Pose, wrap_angle};
use nalgebra::Matrix3;
use path::WaypointPath;
use rand_chacha::ChaCha8Rng;
use replay::{ReplayPath, Warp};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// What a controller sees at a control tick: the time, the ground truth, the robot's belief
/// (its first estimator) and a random stream of its own. Drives that track the plan follow
/// the true pose; a controller that acts on the *estimate* (authority sharing, thesis ch. 5)
/// reads [`ControlInput::estimate`].
pub struct ControlInput<'a> {
    /// Time since the start of the drive, s.
    pub t_s: f64,
    /// The true pose.
    pub truth: &'a Pose,
    /// The robot's first estimator, if it has one.
    pub estimator: Option<&'a Estimator>,
    /// The controller's own random stream (users' noise, randomised decisions).
    pub rng: &'a mut ChaCha8Rng,
}

impl ControlInput<'_> {
    /// The first estimator's pose and covariance, if the robot has an estimator.
    pub fn estimate(&self) -> Option<(Pose, Matrix3<f64>)> {
        self.estimator.map(|e| (e.pose(), e.covariance()))
    }
}

/// A velocity command for a unicycle-like body.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Command {
    /// Forward speed in m/s.
    pub v_mps: f64,
    /// Yaw rate in rad/s (counter-clockwise positive).
    pub omega_radps: f64,
}

/// Bounds of a speed profile (thesis 6.5: 1.5 m/s, 0.5 m/s^2 forward and lateral).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedLimits {
    /// Maximum forward speed in m/s.
    pub max_speed_mps: f64,
    /// Maximum |dv/dt| in m/s^2.
    pub max_forward_accel_mps2: f64,
    /// Maximum |v * omega| (centripetal acceleration) in m/s^2.
    pub max_lateral_accel_mps2: f64,
}

impl SpeedLimits {
    /// Checks every field (all finite and > 0).
    pub fn validate(&self) -> Result<(), ParamError> {
        params::positive("max_speed_mps", self.max_speed_mps)?;
        params::positive("max_forward_accel_mps2", self.max_forward_accel_mps2)?;
        params::positive("max_lateral_accel_mps2", self.max_lateral_accel_mps2)
    }
}

/// The reference state of a drive at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    /// Where the robot should be.
    pub pose: Pose,
    /// Reference forward speed in m/s.
    pub v_mps: f64,
    /// Reference yaw rate in rad/s.
    pub omega_radps: f64,
    /// Reference forward acceleration in m/s^2.
    pub accel_mps2: f64,
}

/// Why a drive could not be built.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DriveError {
    /// A scalar parameter is out of range.
    #[error("invalid drive parameter: {0}")]
    InvalidParameter(#[from] ParamError),
    /// Not enough distinct points to make a path.
    #[error("{what}: needs at least {need} distinct points, got {got}")]
    TooFewPoints {
        /// Which list.
        what: &'static str,
        /// How many are needed.
        need: usize,
        /// How many there are.
        got: usize,
    },
    /// A point or time is NaN or infinite.
    #[error("{what}[{index}] is not finite")]
    NonFinite {
        /// Which list.
        what: &'static str,
        /// Index of the offending entry.
        index: usize,
    },
    /// Replay times must strictly increase.
    #[error(
        "replay sample {index}: time {t_s} s is not after the previous sample's {prev_s} s (times must strictly increase)"
    )]
    NonIncreasingTime {
        /// Index of the offending sample.
        index: usize,
        /// Its time.
        t_s: f64,
        /// The previous sample's time.
        prev_s: f64,
    },
    /// An open-loop drive turns faster than the body can.
    #[error(
        "turns at {needs_radps:.3} rad/s (speed_mps / radius), above the body's max_angular_rate_radps \
         {max_radps}: lower the speed or widen the radius"
    )]
    TurnTooFast {
        /// The yaw rate the drive needs, rad/s.
        needs_radps: f64,
        /// The body's largest yaw rate, rad/s.
        max_radps: f64,
    },
    /// A waypoint path turns back on itself.
    #[error(
        "waypoint {index} reverses direction (turn of {turn_deg:.2} deg): no corner arc fits; add an intermediate \
         waypoint so that no turn is sharper than ~179.9 deg"
    )]
    Reversal {
        /// Index (in `points`) of the corner waypoint.
        index: usize,
        /// The turn angle at that waypoint in degrees.
        turn_deg: f64,
    },
}

/// Damping of the tracking law (critically damped would be 1; 0.7 gives a fast response with
/// ~5% overshoot).
const TRACK_ZETA: f64 = 0.7;
/// Weight `b` of the lateral error in the tracking law (1/m^2): natural frequency
/// `sqrt(b) v_r` is ~4.7 rad/s at 1.5 m/s, well below a 100 Hz control rate.
const TRACK_B_PER_M2: f64 = 10.0;
/// Floor on the tracking natural frequency (rad/s), so the robot still settles on the final
/// pose once the reference is at rest.
const TRACK_MIN_FREQ_RADPS: f64 = 1.0;
/// How much faster than `max_speed_mps` the tracker may go to catch up with its reference
/// (5%). With no margin a lag picked up at full speed could only be recovered once the profile
/// slows down, and its sudden release there would jerk the command.
const TRACK_SPEED_MARGIN: f64 = 0.05;
/// Share of a body's largest yaw rate a planned reference may use (waypoint speed profiles,
/// replay time warps). The rest is headroom for the tracking law's feedback terms, so that a
/// robot that is off its reference in a turn at the cap can still turn back onto it.
const PLAN_RATE_SHARE: f64 = 0.8;
/// Length of the drawn segment of an unbounded straight drive, in seconds of travel.
const UNBOUNDED_STRAIGHT_DRAW_S: f64 = 60.0;

/// Nonlinear unicycle tracking law (De Luca, Oriolo, Vendittelli, "Control of wheeled mobile
/// robots", 2001, sec. 4.2): with the error `(e1, e2, e3)` in the robot frame,
/// `v = v_r cos e3 + k1 e1`, `omega = omega_r + k2 v_r sinc(e3) e2 + k3 e3`, `k2 = b`,
/// `k1 = k3 = 2 zeta a`. The paper's `a = sqrt(omega_r^2 + b v_r^2)` would make the gains jump
/// where a line meets an arc (`omega_r` jumps there); `a = max(sqrt(b) |v_r|, a_min)` keeps them
/// continuous (the law is stable for any positive gains). The reference speed and yaw rate
/// are the feed-forward terms; `|v|` is clamped to `(1 + 5%) max_speed_mps` when given.
fn track(reference: &Reference, pose: &Pose, max_speed_mps: Option<f64>) -> Command {
    if !pose.is_finite() {
        return Command::default();
    }
    let (s, c) = pose.theta_rad.sin_cos();
    let (dx, dy) = (reference.pose.x_m - pose.x_m, reference.pose.y_m - pose.y_m);
    let e1 = c * dx + s * dy;
    let e2 = -s * dx + c * dy;
    let e3 = wrap_angle(reference.pose.theta_rad - pose.theta_rad);
    let (vr, wr) = (reference.v_mps, reference.omega_radps);
    let a = (TRACK_B_PER_M2.sqrt() * vr.abs()).max(TRACK_MIN_FREQ_RADPS);
    let k1 = 2.0 * TRACK_ZETA * a;
    let mut v = vr * e3.cos() + k1 * e1;
    if let Some(max) = max_speed_mps {
        let max = max * (1.0 + TRACK_SPEED_MARGIN);
        v = v.clamp(-max, max);
    }
    let omega = wr + TRACK_B_PER_M2 * vr * sinc(e3) * e2 + k1 * e3;
    Command { v_mps: v, omega_radps: omega }
}

/// A straight line at constant speed (open loop).
#[derive(Clone, Debug, PartialEq)]
pub struct Straight {
    start: Pose,
    speed_mps: f64,
    length_m: Option<f64>,
}

/// A circle at constant speed (open loop, never finishes).
#[derive(Clone, Debug, PartialEq)]
pub struct Circle {
    start: Pose,
    speed_mps: f64,
    omega_radps: f64,
    radius_m: f64,
}

/// Two tangent circles through the start point, turning left for a full lobe, then right for
/// a full lobe, and so on (open loop, never finishes).
#[derive(Clone, Debug, PartialEq)]
pub struct FigureEight {
    start: Pose,
    speed_mps: f64,
    lobe_radius_m: f64,
}

impl FigureEight {
    fn lobe_period_s(&self) -> f64 {
        2.0 * PI * self.lobe_radius_m / self.speed_mps
    }

    /// `(+1 left / -1 right, time into the current lobe)`.
    fn lobe(&self, t_s: f64) -> (f64, f64) {
        let period = self.lobe_period_s();
        let k = (t_s.max(0.0) / period).floor();
        (if k % 2.0 == 0.0 { 1.0 } else { -1.0 }, t_s.max(0.0) - k * period)
    }
}

/// A smoothed waypoint path with a speed profile, tracked in closed loop.
#[derive(Clone, Debug, PartialEq)]
pub struct Waypoints {
    path: WaypointPath,
    limits: SpeedLimits,
    /// The turn limits the speed profile was planned within ([`Drive::plan_within`]).
    turn: Option<TurnLimits>,
}

/// A recorded timed path, tracked in closed loop.
#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    path: ReplayPath,
    /// The slowed-down clock where the recording turns faster than the body may
    /// ([`Drive::plan_within`]); `None`: the recording's own pace.
    warp: Option<Warp>,
    /// The turn limits the warp was planned within.
    turn: Option<TurnLimits>,
}

impl Replay {
    fn reference(&self, t_s: f64) -> Reference {
        let Some(warp) = &self.warp else { return self.path.reference(t_s) };
        let (tau_s, rate, rate_dot_per_s) = warp.at(t_s);
        let r = self.path.reference(tau_s);
        // Along the recording at `rate` of its pace: d/dt = rate * d/dtau.
        Reference {
            pose: r.pose,
            v_mps: r.v_mps * rate,
            omega_radps: r.omega_radps * rate,
            accel_mps2: r.accel_mps2 * rate * rate + r.v_mps * rate_dot_per_s,
        }
    }

    fn duration_s(&self) -> f64 {
        self.warp.as_ref().map_or_else(|| self.path.duration_s(), Warp::duration_s)
    }
}

/// A drive: open-loop manoeuvre or tracked reference (see the module documentation).
#[derive(Clone, Debug, PartialEq)]
pub enum Drive {
    /// Straight line.
    Straight(Straight),
    /// Circle.
    Circle(Circle),
    /// Figure eight.
    FigureEight(FigureEight),
    /// Smoothed waypoints with a speed profile.
    Waypoints(Waypoints),
    /// Recorded path replay.
    Replay(Replay),
    /// A walker steered along a path by its user and, while its control is reliable, by
    /// the authority-sharing controller (thesis ch. 5), which acts on the *estimate*.
    Authority(Box<Authority>),
}

fn check_start(start: &Pose) -> Result<(), DriveError> {
    if start.is_finite() {
        Ok(())
    } else {
        Err(ParamError::new("start", format!("pose must be finite, got {start:?}")).into())
    }
}

impl Drive {
    /// Straight ahead from `start` at `speed_mps` (> 0), for `length_m` (> 0) or forever.
    pub fn straight(start: &Pose, speed_mps: f64, length_m: Option<f64>) -> Result<Self, DriveError> {
        check_start(start)?;
        params::positive("speed_mps", speed_mps)?;
        if let Some(l) = length_m {
            params::positive("length_m", l)?;
        }
        Ok(Self::Straight(Straight { start: *start, speed_mps, length_m }))
    }

    /// A circle of `radius_m` through `start`, tangent to its heading, at `speed_mps`;
    /// counter-clockwise unless `clockwise`.
    pub fn circle(start: &Pose, radius_m: f64, speed_mps: f64, clockwise: bool) -> Result<Self, DriveError> {
        check_start(start)?;
        params::positive("radius_m", radius_m)?;
        params::positive("speed_mps", speed_mps)?;
        let omega = speed_mps / radius_m * if clockwise { -1.0 } else { 1.0 };
        Ok(Self::Circle(Circle { start: *start, speed_mps, omega_radps: omega, radius_m }))
    }

    /// A figure eight of two circles of `lobe_radius_m` tangent at `start`: a full left lobe,
    /// then a full right lobe, repeating.
    pub fn figure_eight(start: &Pose, lobe_radius_m: f64, speed_mps: f64) -> Result<Self, DriveError> {
        check_start(start)?;
        params::positive("lobe_radius_m", lobe_radius_m)?;
        params::positive("speed_mps", speed_mps)?;
        Ok(Self::FigureEight(FigureEight { start: *start, speed_mps, lobe_radius_m }))
    }

    /// From `start` through `points` (repeated points merged), corners replaced by circular
    /// arcs of `corner_radius_m` (smaller where a leg is too short: the tangent length is at
    /// most half of each adjacent leg), and a lead-in arc when the start heading does not point
    /// at the first waypoint. The speed profile is time-optimal under `limits`
    /// (`v <= max_speed`, `v <= sqrt(a_lat / |kappa|)`, `|dv/dt| <= a_fwd`), at rest at both
    /// ends; the reference is tracked in closed loop on the true pose.
    pub fn waypoints(
        start: &Pose,
        points: &[[f64; 2]],
        limits: SpeedLimits,
        corner_radius_m: f64,
    ) -> Result<Self, DriveError> {
        check_start(start)?;
        limits.validate()?;
        params::positive("corner_radius_m", corner_radius_m)?;
        if points.is_empty() {
            return Err(DriveError::TooFewPoints { what: "waypoints", need: 1, got: 0 });
        }
        if let Some(i) = points.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
            return Err(DriveError::NonFinite { what: "waypoints", index: i });
        }
        Ok(Self::Waypoints(Waypoints {
            path: WaypointPath::new(start, points, &limits, corner_radius_m)?,
            limits,
            turn: None,
        }))
    }

    /// Follow the recorded `(t_s, [x_m, y_m])` samples (>= 2, finite, strictly increasing
    /// times; time is shifted so the drive starts at the first sample). The reference is the
    /// C1 cubic Hermite interpolant with Catmull-Rom tangents, its heading the direction of
    /// motion; place the robot at [`Drive::start_pose`].
    pub fn replay(samples: &[(f64, [f64; 2])]) -> Result<Self, DriveError> {
        Ok(Self::Replay(Replay { path: ReplayPath::new(samples)?, warp: None, turn: None }))
    }

    /// [`Drive::replay`] of a recorded dataset path (e.g. a pedestrian track).
    pub fn replay_recorded(path: &RecordedPath) -> Result<Self, DriveError> {
        let samples: Vec<(f64, [f64; 2])> = path.samples.iter().map(|s| (s.t_s, [s.x_m, s.y_m])).collect();
        Self::replay(&samples)
    }

    /// Plans the drive within a body's turn limits (the engine does this for every robot it
    /// builds; planning again with the same limits changes nothing):
    /// - waypoints: the speed profile also keeps `v |kappa| <= 0.8 max_angular_rate_radps`,
    ///   slowing down in curves that would need more;
    /// - replay: where the recording turns faster than `0.8 max_angular_rate_radps`, the drive
    ///   follows it at a reduced pace (a time warp of its clock), so the robot still
    ///   follows the recorded path, only later;
    /// - circle and figure eight (open loop): an error if `speed / radius` exceeds
    ///   `max_angular_rate_radps`;
    /// - straight and authority drives: nothing to plan (the authority law is bounded by its
    ///   own `omega_max_radps` and, like every drive, by the engine's limiter).
    ///
    /// The 20 % of the yaw rate left unplanned is headroom for the tracking feedback. Yaw
    /// acceleration is not planned: where curvature steps (a line meeting an arc, a figure
    /// eight's lobes) the commanded yaw rate steps too, and the engine's limiter
    /// ([`TurnLimits::limit_omega`]) ramps it at `max_angular_accel_radps2`.
    pub fn plan_within(&mut self, turn: &TurnLimits) -> Result<(), DriveError> {
        turn.validate()?;
        let max = turn.max_angular_rate_radps;
        let check = |needs_radps: f64| {
            if needs_radps > max { Err(DriveError::TurnTooFast { needs_radps, max_radps: max }) } else { Ok(()) }
        };
        match self {
            Self::Straight(_) | Self::Authority(_) => Ok(()),
            Self::Circle(d) => check(d.omega_radps.abs()),
            Self::FigureEight(d) => check(d.speed_mps / d.lobe_radius_m),
            Self::Waypoints(d) => {
                if d.turn != Some(*turn) {
                    d.path.replan(&d.limits, Some(PLAN_RATE_SHARE * max));
                    d.turn = Some(*turn);
                }
                Ok(())
            }
            Self::Replay(d) => {
                if d.turn != Some(*turn) {
                    d.warp = Warp::new(&d.path, PLAN_RATE_SHARE * max);
                    d.turn = Some(*turn);
                }
                Ok(())
            }
        }
    }

    /// `"straight"`, `"circle"`, `"figure_eight"`, `"waypoints"`, `"replay"` or `"authority"`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Straight(_) => "straight",
            Self::Circle(_) => "circle",
            Self::FigureEight(_) => "figure_eight",
            Self::Waypoints(_) => "waypoints",
            Self::Replay(_) => "replay",
            Self::Authority(_) => "authority",
        }
    }

    /// The reference state at `t_s` (clamped to `[0, duration]`).
    pub fn reference(&self, t_s: f64) -> Reference {
        let t = t_s.max(0.0);
        match self {
            Self::Straight(d) => {
                let end = d.length_m.map_or(f64::INFINITY, |l| l / d.speed_mps);
                let tt = t.min(end);
                let (s, c) = d.start.theta_rad.sin_cos();
                let pose = Pose::new(
                    d.start.x_m + c * d.speed_mps * tt,
                    d.start.y_m + s * d.speed_mps * tt,
                    d.start.theta_rad,
                );
                Reference { pose, v_mps: if t < end { d.speed_mps } else { 0.0 }, omega_radps: 0.0, accel_mps2: 0.0 }
            }
            Self::Circle(d) => Reference {
                pose: arc_step(&d.start, d.speed_mps * t, d.omega_radps * t),
                v_mps: d.speed_mps,
                omega_radps: d.omega_radps,
                accel_mps2: 0.0,
            },
            Self::FigureEight(d) => {
                let (dir, tau) = d.lobe(t);
                let omega = dir * d.speed_mps / d.lobe_radius_m;
                // Every lobe ends back at the start pose, so only the current lobe matters.
                Reference {
                    pose: arc_step(&d.start, d.speed_mps * tau, omega * tau),
                    v_mps: d.speed_mps,
                    omega_radps: omega,
                    accel_mps2: 0.0,
                }
            }
            Self::Waypoints(d) => d.path.reference(t),
            Self::Replay(d) => d.reference(t),
            // No timed reference: the walker goes at its user's pace from the path's start.
            Self::Authority(d) => Reference { pose: d.path().start(), v_mps: 0.0, omega_radps: 0.0, accel_mps2: 0.0 },
        }
    }

    /// The command at `t_s` for a robot whose true pose is `pose` (ignored by open-loop
    /// drives). A non-finite pose gives a zero command. An authority drive here steers with
    /// the law (5.5) on the exactly known `pose`, always in control (no user, no uncertainty);
    /// in a simulation it runs through [`Drive::control`].
    pub fn command(&mut self, t_s: f64, pose: &Pose) -> Command {
        if let Some(c) = self.open_loop_command(t_s) {
            return c;
        }
        let r = self.reference(t_s);
        match self {
            // Answered above, with these values.
            Self::Straight(_) | Self::Circle(_) | Self::FigureEight(_) => {
                Command { v_mps: r.v_mps, omega_radps: r.omega_radps }
            }
            Self::Waypoints(d) => track(&r, pose, Some(d.limits.max_speed_mps)),
            Self::Replay(_) => track(&r, pose, None),
            Self::Authority(d) => d.tick(t_s, pose, None, None),
        }
    }

    /// The reference speeds of an open-loop drive (straight, circle, figure eight) at `t_s`,
    /// as [`Drive::reference`] computes them (same expressions), without its pose: the
    /// command needs only the speeds, and the pose costs a sine and a sine-cosine per robot
    /// per control tick. `None` for the closed-loop drives.
    fn open_loop_command(&self, t_s: f64) -> Option<Command> {
        let t = t_s.max(0.0);
        match self {
            Self::Straight(d) => {
                let end = d.length_m.map_or(f64::INFINITY, |l| l / d.speed_mps);
                Some(Command { v_mps: if t < end { d.speed_mps } else { 0.0 }, omega_radps: 0.0 })
            }
            Self::Circle(d) => Some(Command { v_mps: d.speed_mps, omega_radps: d.omega_radps }),
            Self::FigureEight(d) => {
                let (dir, _) = d.lobe(t);
                Some(Command { v_mps: d.speed_mps, omega_radps: dir * d.speed_mps / d.lobe_radius_m })
            }
            Self::Waypoints(_) | Self::Replay(_) | Self::Authority(_) => None,
        }
    }

    /// The command for a control tick. The authority drive acts on the estimate and its
    /// user draws from the input's stream; every other drive follows the true pose
    /// ([`Drive::command`]).
    pub fn control(&mut self, input: &mut ControlInput<'_>) -> Command {
        match self {
            Self::Authority(d) => d.control(input),
            _ => self.command(input.t_s, input.truth),
        }
    }

    /// What an authority drive's controller reports (`None` for other drives).
    pub fn control_sample(&self) -> Option<ControlSample> {
        match self {
            Self::Authority(d) => Some(d.sample()),
            _ => None,
        }
    }

    /// True once the drive has nothing left to do (never for circles, figure eights and
    /// unbounded straight lines; an authority drive when its walker crossed the finish line).
    pub fn is_finished(&self, t_s: f64) -> bool {
        match self {
            Self::Authority(d) => d.finished(),
            _ => self.duration_s().is_some_and(|d| t_s >= d),
        }
    }

    /// Total duration in seconds, when finite.
    pub fn duration_s(&self) -> Option<f64> {
        match self {
            Self::Straight(d) => d.length_m.map(|l| l / d.speed_mps),
            Self::Circle(_) | Self::FigureEight(_) => None,
            Self::Waypoints(d) => Some(d.path.duration_s()),
            Self::Replay(d) => Some(d.duration_s()),
            Self::Authority(_) => None,
        }
    }

    /// Where the drive expects the robot to start.
    pub fn start_pose(&self) -> Pose {
        self.reference(0.0).pose
    }

    /// Points of the planned path for drawing: the segment of a straight line (60 s of travel
    /// when unbounded), one loop of a circle, both lobes of a figure eight (1 degree steps),
    /// the smoothed waypoint path, the interpolated recording.
    pub fn planned_path(&self) -> Vec<[f64; 2]> {
        let arc = |start: &Pose, radius: f64, total_rad: f64, dir: f64| -> Vec<[f64; 2]> {
            let n = (total_rad.to_degrees().ceil() as usize).max(1);
            (0..=n)
                .map(|i| {
                    let g = total_rad * i as f64 / n as f64;
                    arc_step(start, radius * g, dir * g).position()
                })
                .collect()
        };
        match self {
            Self::Straight(d) => {
                let len = d.length_m.unwrap_or(d.speed_mps * UNBOUNDED_STRAIGHT_DRAW_S);
                let (s, c) = d.start.theta_rad.sin_cos();
                vec![d.start.position(), [d.start.x_m + c * len, d.start.y_m + s * len]]
            }
            Self::Circle(d) => arc(&d.start, d.radius_m, 2.0 * PI, d.omega_radps.signum()),
            Self::FigureEight(d) => {
                let mut pts = arc(&d.start, d.lobe_radius_m, 2.0 * PI, 1.0);
                pts.extend(arc(&d.start, d.lobe_radius_m, 2.0 * PI, -1.0).into_iter().skip(1));
                pts
            }
            Self::Waypoints(d) => d.path.planned_path(),
            Self::Replay(d) => d.path.planned_path(),
            Self::Authority(d) => d.path().polyline(),
        }
    }
}

fn default_half_mps2() -> f64 {
    0.5
}

fn default_corner_radius_m() -> f64 {
    DriveSpec::DEFAULT_CORNER_RADIUS_M
}

/// The experiment schema's `drive`: mirrors the [`Drive`] constructors (replay is built from
/// Rust by the experiment layer, which resolves the recorded dataset).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum DriveSpec {
    /// See [`Drive::straight`].
    Straight {
        /// Speed in m/s.
        speed_mps: f64,
        /// Length in metres; unbounded when absent.
        #[serde(default)]
        length_m: Option<f64>,
    },
    /// See [`Drive::circle`].
    Circle {
        /// Radius in metres.
        radius_m: f64,
        /// Speed in m/s.
        speed_mps: f64,
        /// Turn clockwise (default counter-clockwise).
        #[serde(default)]
        clockwise: bool,
    },
    /// See [`Drive::figure_eight`].
    FigureEight {
        /// Radius of each lobe in metres.
        lobe_radius_m: f64,
        /// Speed in m/s.
        speed_mps: f64,
    },
    /// See [`Drive::waypoints`].
    Waypoints {
        /// Waypoints `[x_m, y_m]` after the start position.
        points: Vec<[f64; 2]>,
        /// Maximum speed in m/s.
        max_speed_mps: f64,
        /// Maximum forward acceleration in m/s^2 (default 0.5, thesis 6.5).
        #[serde(default = "default_half_mps2")]
        max_forward_accel_mps2: f64,
        /// Maximum lateral acceleration in m/s^2 (default 0.5, thesis 6.5).
        #[serde(default = "default_half_mps2")]
        max_lateral_accel_mps2: f64,
        /// Corner arc radius in metres (default [`DriveSpec::DEFAULT_CORNER_RADIUS_M`]).
        #[serde(default = "default_corner_radius_m")]
        corner_radius_m: f64,
    },
    /// Follow recorded path `path_id` of a dataset (see [`Drive::replay_recorded`]); the
    /// robot starts on the path, so no start pose is needed.
    Replay {
        /// Id of the recorded path (e.g. the EWAP pedestrian id).
        path_id: u32,
    },
}

impl DriveSpec {
    /// Default corner radius: 0.5 m keeps a 90 degree corner within
    /// `R (sqrt 2 - 1) = 0.21 m` of the polyline vertex, i.e. inside a typical 1 m corridor
    /// margin, taken at `sqrt(0.5 m/s^2 * 0.5 m) = 0.5 m/s`.
    pub const DEFAULT_CORNER_RADIUS_M: f64 = 0.5;

    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "drive",
        about: "How a robot moves: `drive:` of a robot. Every drive starts at the robot's `start` pose.",
        shape: Shape::Variants(&[
            Variant::fields(
                "Straight",
                &[
                    Field::required("speed_mps", "number", "m/s", "Speed (> 0)."),
                    Field::optional("length_m", "number", "m", "unbounded", "Distance driven, then stop (> 0)."),
                ],
                "Straight ahead along the start heading.",
            ),
            Variant::fields(
                "Circle",
                &[
                    Field::required("radius_m", "number", "m", "Radius (> 0)."),
                    Field::required("speed_mps", "number", "m/s", "Speed (> 0)."),
                    Field::with_default(
                        "clockwise",
                        "bool",
                        "",
                        "false",
                        "Turn clockwise instead of counter-clockwise.",
                    ),
                ],
                "A circle through the start, tangent to its heading.",
            ),
            Variant::fields(
                "FigureEight",
                &[
                    Field::required("lobe_radius_m", "number", "m", "Radius of each lobe (> 0)."),
                    Field::required("speed_mps", "number", "m/s", "Speed (> 0)."),
                ],
                "Two circles tangent at the start: a full left lobe, then a full right lobe, repeating.",
            ),
            Variant::fields(
                "Waypoints",
                &[
                    Field::required(
                        "points",
                        "[(x, y), ...]",
                        "m",
                        "Waypoints after the start position (at least one).",
                    ),
                    Field::required("max_speed_mps", "number", "m/s", "Speed limit (> 0)."),
                    Field::with_default(
                        "max_forward_accel_mps2",
                        "number",
                        "m/s^2",
                        "0.5",
                        "Forward acceleration limit (thesis 6.5).",
                    ),
                    Field::with_default(
                        "max_lateral_accel_mps2",
                        "number",
                        "m/s^2",
                        "0.5",
                        "Lateral acceleration limit in curves (thesis 6.5).",
                    ),
                    Field::with_default(
                        "corner_radius_m",
                        "number",
                        "m",
                        "0.5",
                        "Radius of the arcs replacing the corners.",
                    ),
                ],
                "Through the points with rounded corners at a time-optimal speed, tracked in closed loop.",
            ),
            Variant::fields(
                "Replay",
                &[Field::required("path_id", "integer", "", "Id of the recorded path (the EWAP pedestrian id).")],
                "Follow a recorded path of an `Ewap` world; the robot starts on it (no `start`).",
            ),
        ]),
    };

    /// Checks every field.
    pub fn validate(&self) -> Result<(), ParamError> {
        match self {
            Self::Straight { speed_mps, length_m } => {
                params::positive("speed_mps", *speed_mps)?;
                length_m.map_or(Ok(()), |l| params::positive("length_m", l))
            }
            Self::Circle { radius_m, speed_mps, .. } => {
                params::positive("radius_m", *radius_m)?;
                params::positive("speed_mps", *speed_mps)
            }
            Self::FigureEight { lobe_radius_m, speed_mps } => {
                params::positive("lobe_radius_m", *lobe_radius_m)?;
                params::positive("speed_mps", *speed_mps)
            }
            Self::Waypoints {
                points,
                max_speed_mps,
                max_forward_accel_mps2,
                max_lateral_accel_mps2,
                corner_radius_m,
            } => {
                if points.is_empty() {
                    return Err(ParamError::new("points", "must hold at least one waypoint, got none"));
                }
                if let Some(i) = points.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
                    return Err(ParamError::new(
                        format!("points[{i}]"),
                        format!("must be finite, got {:?}", points[i]),
                    ));
                }
                SpeedLimits {
                    max_speed_mps: *max_speed_mps,
                    max_forward_accel_mps2: *max_forward_accel_mps2,
                    max_lateral_accel_mps2: *max_lateral_accel_mps2,
                }
                .validate()?;
                params::positive("corner_radius_m", *corner_radius_m)
            }
            Self::Replay { .. } => Ok(()),
        }
    }

    /// True for drives that start where their recorded path starts.
    pub fn starts_on_path(&self) -> bool {
        matches!(self, Self::Replay { .. })
    }

    /// The drive starting at `start`; `recorded` are the paths a `Replay` may name (its
    /// `start` is ignored: the drive starts on the path).
    pub fn build(&self, start: &Pose, recorded: &[RecordedPath]) -> Result<Drive, DriveError> {
        self.validate()?;
        match self {
            Self::Replay { path_id } => {
                let path = recorded.iter().find(|p| p.id == *path_id).ok_or_else(|| {
                    ParamError::new(
                        "path_id",
                        format!("no recorded path with id {path_id} ({} paths available)", recorded.len()),
                    )
                })?;
                Drive::replay_recorded(path)
            }
            Self::Straight { speed_mps, length_m } => Drive::straight(start, *speed_mps, *length_m),
            Self::Circle { radius_m, speed_mps, clockwise } => Drive::circle(start, *radius_m, *speed_mps, *clockwise),
            Self::FigureEight { lobe_radius_m, speed_mps } => Drive::figure_eight(start, *lobe_radius_m, *speed_mps),
            Self::Waypoints {
                points,
                max_speed_mps,
                max_forward_accel_mps2,
                max_lateral_accel_mps2,
                corner_radius_m,
            } => Drive::waypoints(
                start,
                points,
                SpeedLimits {
                    max_speed_mps: *max_speed_mps,
                    max_forward_accel_mps2: *max_forward_accel_mps2,
                    max_lateral_accel_mps2: *max_lateral_accel_mps2,
                },
                *corner_radius_m,
            ),
        }
    }
}

#[cfg(test)]
mod tests;
