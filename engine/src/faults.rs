//! Faults injected into a run (issue 9 item 4): anchors that fall silent, NLOS bursts, radio
//! interference, wheel slip zones, camera blackouts, occluded landmarks, a robot stopped as
//! by a collision.
//!
//! A fault is applied where the model it disturbs lives, never in a study: the radio medium
//! of [`crate::process::uwb`] loses frames to an outage or to interference and biases the
//! ranges of an NLOS burst; [`crate::sim::robot::RobotCore`]'s encoder sample reads slipping
//! wheels; the camera process goes blind or misses occluded landmarks; the core's physics
//! tick holds a stopped body. Each fault counts its effects per robot (frames dropped, ranges
//! biased, encoder samples slipped, readings suppressed, physics ticks held: see
//! [`FaultKind::effect`]), and the run reports them in [`crate::RunReport::faults`].
//!
//! Randomness (interference losses, NLOS noise) comes from streams of their own, keyed by
//! the fault's index ([`FAULT_ENTITY_BASE`]), so a fault shifts no other noise and a run is
//! the same on any thread or shard.
//!
//! **Told.** With [`FaultPlan::told`] the estimators' models know of the faults, and only
//! where a model can: a tag leaves an anchor in an outage out of its rounds (no exchange is
//! spent on it); the ranges of an NLOS burst's anchors are fused with variance
//! `nu + bias^2 + sigma^2` (the bias treated as an error of known size but not corrected);
//! inside a slip zone a unicycle's encoder noise `k^2` is predicted as
//! `k^2 + c^2 D` per wheel, `c = slip / (1 - slip)` the relative over-reading and `D` the
//! zone's bounding-box diagonal, so that one standard deviation covers the slip's bias over
//! any straight crossing of the zone (`c^2 D L >= (c L)^2` for a crossing of length
//! `L <= D`). Interference, blackouts, occlusions and a stop change nothing a filter models
//! (a missing reading is simply missing), so telling changes nothing for them.

use crate::time::SimTime;
use locus_robots::kinematics::{Body, OdometryInput};

/// Entity id base of the faults' random streams (fault `k` draws from `base + k`), above the
/// anchors' and any robot's.
pub const FAULT_ENTITY_BASE: u64 = 1 << 50;

/// When a fault is active: `from_ns <= t < to_ns`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// First instant, ns.
    pub from_ns: u64,
    /// First instant after it, ns.
    pub to_ns: u64,
}

impl Window {
    /// Always active.
    pub const ALWAYS: Self = Self { from_ns: 0, to_ns: u64::MAX };

    /// Whether `t` lies in the window.
    pub fn contains(&self, t: SimTime) -> bool {
        self.from_ns <= t.0 && t.0 < self.to_ns
    }

    /// Time active within `[0, end)`, ns.
    pub fn active_ns(&self, end: SimTime) -> u64 {
        self.to_ns.min(end.0).saturating_sub(self.from_ns)
    }
}

/// What a fault does.
#[derive(Clone, Debug, PartialEq)]
pub enum FaultKind {
    /// These anchors answer nothing: a poll to them is lost.
    AnchorOutage {
        /// Anchor indices.
        anchors: Vec<usize>,
    },
    /// Ranges to these anchors get a bias and extra noise, `+ bias_m + N(0, sigma_m^2)`.
    NlosBurst {
        /// Anchor indices.
        anchors: Vec<usize>,
        /// Added to every range, m.
        bias_m: f64,
        /// Standard deviation of the extra noise, m.
        sigma_m: f64,
    },
    /// Every frame of the concerned robots' exchanges is lost with this probability.
    RadioInterference {
        /// In `[0, 1]`.
        loss_probability: f64,
    },
    /// Inside the polygon the wheels slip: the body travels `1 - slip` of what its wheels
    /// turn, so the encoders read `1 / (1 - slip)` times the body's true motion.
    SlipZone {
        /// The zone, a simple polygon (world frame, m).
        polygon: Vec<[f64; 2]>,
        /// In `[0, 0.9]`.
        slip: f64,
    },
    /// The cameras see nothing (no landmark fix, no RGB-D wall).
    CameraBlackout,
    /// These landmarks cannot be seen.
    LandmarkOcclusion {
        /// Landmark indices (in the deployment's order).
        landmarks: Vec<u32>,
    },
    /// The body is held still (its command ignored), as by a collision; the encoders read the
    /// true (zero) motion.
    CollisionStop,
}

impl FaultKind {
    /// Its name in events and outputs.
    pub fn name(&self) -> &'static str {
        match self {
            Self::AnchorOutage { .. } => "anchor_outage",
            Self::NlosBurst { .. } => "nlos_burst",
            Self::RadioInterference { .. } => "radio_interference",
            Self::SlipZone { .. } => "slip_zone",
            Self::CameraBlackout => "camera_blackout",
            Self::LandmarkOcclusion { .. } => "landmark_occlusion",
            Self::CollisionStop => "collision_stop",
        }
    }

    /// What its effect count ([`FaultReport::effects`]) counts.
    pub fn effect(&self) -> &'static str {
        match self {
            Self::AnchorOutage { .. } | Self::RadioInterference { .. } => "frames_dropped",
            Self::NlosBurst { .. } => "ranges_biased",
            Self::SlipZone { .. } => "encoder_samples_slipped",
            Self::CameraBlackout => "camera_readings_suppressed",
            Self::LandmarkOcclusion { .. } => "landmark_sightings_hidden",
            Self::CollisionStop => "physics_ticks_held",
        }
    }
}

/// One fault of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct Fault {
    /// What it does.
    pub kind: FaultKind,
    /// When.
    pub window: Window,
    /// The robots it concerns (indices); `None`: every robot.
    pub robots: Option<Vec<usize>>,
}

impl Fault {
    /// Whether it concerns robot `i` at `t`.
    pub fn hits(&self, i: usize, t: SimTime) -> bool {
        self.window.contains(t) && self.concerns(i)
    }

    /// Whether it concerns robot `i` (at some time).
    pub fn concerns(&self, i: usize) -> bool {
        self.robots.as_ref().is_none_or(|r| r.contains(&i))
    }
}

/// The faults of a run and whether the filters are told of them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaultPlan {
    /// In the experiment's order (events and reports name them by index).
    pub faults: Vec<Fault>,
    /// The estimators' models know of the faults (see the module docs).
    pub told: bool,
}

/// Largest number of faults in a run.
pub const MAX_FAULTS: usize = 64;
/// Largest number of vertices of a slip zone.
pub const MAX_POLYGON_VERTICES: usize = 256;

impl FaultPlan {
    /// Checks the plan against the run's robots, anchors and landmarks; the error names the
    /// field (`faults[k].<field>`) and what was expected.
    pub fn validate(&self, robots: usize, anchors: usize) -> Result<(), (String, String)> {
        if self.faults.len() > MAX_FAULTS {
            return Err(("faults".into(), format!("at most {MAX_FAULTS} faults, got {}", self.faults.len())));
        }
        for (k, f) in self.faults.iter().enumerate() {
            let at = |s: &str| format!("faults[{k}].{s}");
            if f.window.to_ns <= f.window.from_ns {
                return Err((at("to_s"), "the window must end after it starts".into()));
            }
            if let Some(r) = &f.robots
                && let Some(bad) = r.iter().find(|&&i| i >= robots)
            {
                return Err((at("robots"), format!("robot index {bad} out of range ({robots} robots)")));
            }
            match &f.kind {
                FaultKind::AnchorOutage { anchors: a } | FaultKind::NlosBurst { anchors: a, .. } => {
                    if a.is_empty() {
                        return Err((at("anchors"), "must list at least one anchor".into()));
                    }
                    if let Some(bad) = a.iter().find(|&&i| i >= anchors) {
                        return Err((at("anchors"), format!("anchor index {bad} out of range ({anchors} anchors)")));
                    }
                    if let FaultKind::NlosBurst { bias_m, sigma_m, .. } = &f.kind {
                        for (name, v) in [("bias_m", *bias_m), ("sigma_m", *sigma_m)] {
                            if !(v.is_finite() && (0.0..=100.0).contains(&v)) {
                                return Err((at(name), format!("must be in [0, 100] m, got {v}")));
                            }
                        }
                    }
                }
                FaultKind::RadioInterference { loss_probability: p } => {
                    if !(0.0..=1.0).contains(p) {
                        return Err((at("loss_probability"), format!("must be in [0, 1], got {p}")));
                    }
                }
                FaultKind::SlipZone { polygon, slip } => {
                    if !(0.0..=0.9).contains(slip) {
                        return Err((at("slip"), format!("must be in [0, 0.9], got {slip}")));
                    }
                    if polygon.len() < 3 || polygon.len() > MAX_POLYGON_VERTICES {
                        return Err((
                            at("region"),
                            format!("a polygon needs 3 to {MAX_POLYGON_VERTICES} vertices, got {}", polygon.len()),
                        ));
                    }
                    if polygon.iter().flatten().any(|v| !v.is_finite()) {
                        return Err((at("region"), "vertices must be finite".into()));
                    }
                }
                FaultKind::CameraBlackout | FaultKind::LandmarkOcclusion { .. } | FaultKind::CollisionStop => {}
            }
        }
        Ok(())
    }

    /// Whether the plan has no fault.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }
}

/// What one fault did in a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultReport {
    /// Its effects ([`FaultKind::effect`]), summed over robots.
    pub effects: u64,
    /// Robots it had at least one effect on.
    pub robots_affected: u64,
    /// Time it was active within the run, ns.
    pub active_ns: u64,
}

/// Whether `p` lies inside the polygon (even-odd rule; a point on an edge may go either way).
pub fn point_in_polygon(p: [f64; 2], polygon: &[[f64; 2]]) -> bool {
    let mut inside = false;
    let mut j = polygon.len().wrapping_sub(1);
    for (i, a) in polygon.iter().enumerate() {
        let b = polygon[j];
        if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0] {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Diagonal of the polygon's bounding box, m.
pub fn bbox_diagonal_m(polygon: &[[f64; 2]]) -> f64 {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for v in polygon {
        for d in 0..2 {
            lo[d] = lo[d].min(v[d]);
            hi[d] = hi[d].max(v[d]);
        }
    }
    ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2)).sqrt()
}

/// The encoders' reading of slipping wheels: `truth` scaled by `1 / (1 - slip)`.
pub fn slipped(truth: &OdometryInput, slip: f64) -> OdometryInput {
    let s = 1.0 / (1.0 - slip);
    match *truth {
        OdometryInput::Wheels { left_m, right_m } => OdometryInput::Wheels { left_m: left_m * s, right_m: right_m * s },
        OdometryInput::Velocity { v_mps, omega_radps, dt_s } => {
            OdometryInput::Velocity { v_mps: v_mps * s, omega_radps: omega_radps * s, dt_s }
        }
    }
}

/// The body a told filter predicts with inside a slip zone of `slip` and bounding-box
/// diagonal `diagonal_m` (see the module docs); bodies other than unicycles are unchanged.
pub fn told_slip_body(body: &Body, slip: f64, diagonal_m: f64) -> Body {
    let mut b = body.clone();
    if let Body::Unicycle(u) = &mut b {
        let c = slip / (1.0 - slip);
        let extra = c * c * diagonal_m;
        u.k_left_sqrt_m = (u.k_left_sqrt_m.powi(2) + extra).sqrt();
        u.k_right_sqrt_m = (u.k_right_sqrt_m.powi(2) + extra).sqrt();
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygon_membership_and_windows() {
        let sq = [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]];
        assert!(point_in_polygon([1.0, 0.5], &sq));
        assert!(!point_in_polygon([2.5, 0.5], &sq));
        assert!(!point_in_polygon([1.0, -0.1], &sq));
        assert!((bbox_diagonal_m(&sq) - 5f64.sqrt()).abs() < 1e-12);
        let w = Window { from_ns: 10, to_ns: 20 };
        assert!(
            !w.contains(SimTime(9)) && w.contains(SimTime(10)) && w.contains(SimTime(19)) && !w.contains(SimTime(20))
        );
        assert_eq!(w.active_ns(SimTime(15)), 5);
        assert_eq!(w.active_ns(SimTime(5)), 0);
        assert_eq!(w.active_ns(SimTime(100)), 10);
    }

    #[test]
    fn validation_names_the_field() {
        let fault = |kind| Fault { kind, window: Window { from_ns: 0, to_ns: 10 }, robots: None };
        let plan = |f| FaultPlan { faults: vec![f], told: false };
        let err = |p: FaultPlan| p.validate(1, 3).unwrap_err().0;
        assert_eq!(
            err(plan(fault(FaultKind::RadioInterference { loss_probability: 1.5 }))),
            "faults[0].loss_probability"
        );
        assert_eq!(err(plan(fault(FaultKind::AnchorOutage { anchors: vec![3] }))), "faults[0].anchors");
        let mut f = fault(FaultKind::CameraBlackout);
        f.window = Window { from_ns: 10, to_ns: 10 };
        assert_eq!(err(plan(f)), "faults[0].to_s");
        let mut f = fault(FaultKind::CollisionStop);
        f.robots = Some(vec![1]);
        assert_eq!(err(plan(f)), "faults[0].robots");
        assert!(
            plan(fault(FaultKind::SlipZone { polygon: vec![[0.0, 0.0], [1.0, 0.0]], slip: 0.2 }))
                .validate(1, 3)
                .is_err()
        );
        assert!(plan(fault(FaultKind::RadioInterference { loss_probability: 0.3 })).validate(1, 3).is_ok());
    }

    #[test]
    fn slipping_wheels_over_read_and_a_told_filter_widens() {
        let r = slipped(&OdometryInput::Wheels { left_m: 0.1, right_m: 0.2 }, 0.2);
        assert_eq!(r, OdometryInput::Wheels { left_m: 0.1 / 0.8, right_m: 0.2 / 0.8 });
        let body = Body::Unicycle(locus_robots::kinematics::Unicycle {
            wheel_radius_left_m: 0.1,
            wheel_radius_right_m: 0.1,
            track_width_m: 0.4,
            k_left_sqrt_m: 0.004,
            k_right_sqrt_m: 0.004,
            encoder_ticks_per_rev: None,
            max_angular_rate_radps: 3.0,
            max_angular_accel_radps2: 10.0,
        });
        let Body::Unicycle(u) = told_slip_body(&body, 0.2, 4.0) else { unreachable!() };
        assert!((u.k_left_sqrt_m.powi(2) - (0.004f64.powi(2) + 0.0625 * 4.0)).abs() < 1e-12);
    }
}
