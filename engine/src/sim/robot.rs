//! One robot's core state in a run: body, drive, estimators and the odometry clock. Sensor
//! processes keep their own per-robot state; they reach a robot's estimators only through
//! [`RobotCore::fuse`] and [`RobotCore::bring_to`].
//!
//! Numerical trouble is not a run failure. An estimator repairs a covariance that stops being
//! positive semi-definite itself (and counts it, [`locus_robots::Repairs`]); a step it still
//! refuses for a numerical reason (a non-finite result, a covariance or innovation
//! covariance beyond repair: see [`is_numerical`]) is skipped here, the estimate kept as it
//! was, and counted per estimator ([`EstimatorNumerics::rejected_steps`]). Both reach the
//! run's [`crate::RunReport`] and, when a sink asks, the events
//! [`EventKind::CovarianceRepaired`] and [`EventKind::EstimatorStepRejected`]. An invalid
//! input (a non-finite odometry reading or measurement, a model of the wrong size) still
//! ends the run: the simulation itself produced it, which is a bug to see, not a filter's
//! limit to count.

use crate::faults::{FaultKind, FaultPlan, bbox_diagonal_m, point_in_polygon, slipped, told_slip_body};
use crate::rng::ChaCha8Rng;
use crate::telemetry::{EstimateSample, EventKind, Interests, SimEvent, Sink};
use crate::time::SimTime;
use locus_robots::drives::{Command, Drive};
use locus_robots::estimators::{Estimator, EstimatorError, Repairs};
use locus_robots::kinematics::{Body, OdometryInput, TurnLimits};
use locus_sensors::MeasurementModel;
use locus_worlds::Pose;
use nalgebra::DVector;
use std::sync::Arc;

/// An estimator failure inside a per-robot pass: the estimator's label and the error. The
/// core turns it into [`crate::EngineError::Estimator`] with the robot's name and the time.
pub type EstimatorFailure = (String, EstimatorError);

/// How one estimator's numerics fared in a run (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EstimatorNumerics {
    /// Covariances it repaired (predicted or updated `P`, innovation `S`).
    pub repairs: Repairs,
    /// Steps it refused for a numerical reason, skipped with the estimate kept.
    pub rejected_steps: u64,
}

impl EstimatorNumerics {
    /// Repairs of either kind.
    pub fn covariance_repairs(&self) -> u64 {
        self.repairs.total()
    }
}

/// True for the refusals that are a filter's numerical limits (skipped and counted), false
/// for those that mean the simulation fed it garbage (the run ends): see the module docs.
pub fn is_numerical(e: &EstimatorError) -> bool {
    match e {
        EstimatorError::NonFinite { .. }
        | EstimatorError::NonPsdCovariance { .. }
        | EstimatorError::SingularInnovation { .. } => true,
        EstimatorError::InvalidSpec(_)
        | EstimatorError::InvalidInput { .. }
        | EstimatorError::DimensionMismatch { .. } => false,
    }
}

/// A robot in a run.
pub struct RobotCore {
    /// Its name.
    pub name: String,
    /// Kinematics and odometry noise.
    pub body: Body,
    pub(crate) drive: Drive,
    /// Its estimators, fed the same readings.
    pub estimators: Vec<Estimator>,
    pub(crate) labels: Vec<String>,
    odometry_rng: ChaCha8Rng,
    /// The controller's own stream (boxed: most drives never draw from it).
    pub(crate) control_rng: Box<ChaCha8Rng>,
    last_odometry_pose: Pose,
    last_odometry_time: SimTime,
    /// The reading of the last encoder sample taken on the encoder's own schedule (not a
    /// sample taken early to bring the estimators to a fusion instant): what a trigger
    /// forecasts with.
    last_encoder_reading: Option<OdometryInput>,
    /// Encoder period, ns.
    pub odometry_period_ns: u64,
    pub(crate) control_period_ns: u64,
    /// The command being applied: the drive's, with its yaw rate held within `turn`.
    pub command: Command,
    /// The body's turn limits (copied from `body` once).
    pub(crate) turn: TurnLimits,
    pub(crate) finished: bool,
    pub(crate) just_finished: bool,
    /// Reused buffer of the log samples.
    pub(crate) samples: Vec<EstimateSample>,
    /// Per estimator: steps refused for a numerical reason and skipped.
    rejected_steps: Vec<u64>,
    /// Collect [`EventKind::CovarianceRepaired`] / [`EventKind::EstimatorStepRejected`] in
    /// `numerics_events` (only when a sink wants them).
    pub(crate) report_numerics: bool,
    /// Those events since the core last sent them, in the order they happened.
    pub(crate) numerics_events: Vec<EventKind>,
    /// Its index in the simulation.
    pub(crate) index: usize,
    /// An encoder sample whose estimator predicts have not run yet (see
    /// [`RobotCore::encoder_sample_deferred`]).
    pending_predict: Option<PendingPredict>,
    /// The run's faults (shared by every robot and process).
    faults: Arc<FaultPlan>,
    /// The slip zones that concern this robot, as `(fault index, bounding-box diagonal m)`.
    slip_zones: Vec<(usize, f64)>,
    /// Per fault of the run: its effects on this robot so far (see
    /// [`crate::faults::FaultKind::effect`]); empty without faults.
    pub(crate) fault_effects: Vec<u64>,
}

/// An encoder reading taken, its predicts not run yet: the body that predicts (a slip zone's
/// told body, or `None` for the robot's own) and the sample time, for the error.
struct PendingPredict {
    reading: OdometryInput,
    told_body: Option<Body>,
    t: SimTime,
}

/// What a robot is built from (see [`crate::RobotConfig`]).
pub(crate) struct RobotParts {
    pub name: String,
    pub body: Body,
    pub drive: Drive,
    pub estimators: Vec<Estimator>,
    pub odometry_rng: ChaCha8Rng,
    pub control_rng: ChaCha8Rng,
    pub start: Pose,
    pub odometry_period_ns: u64,
    pub control_period_ns: u64,
    /// Its index in the simulation (which faults concern it).
    pub index: usize,
    pub faults: Arc<FaultPlan>,
}

impl RobotCore {
    pub(crate) fn new(p: RobotParts) -> Self {
        let labels = p.estimators.iter().map(|e| e.label()).collect();
        let turn = p.body.turn_limits();
        let rejected_steps = vec![0; p.estimators.len()];
        let slip_zones = p
            .faults
            .faults
            .iter()
            .enumerate()
            .filter(|(_, f)| f.concerns(p.index))
            .filter_map(|(k, f)| match &f.kind {
                FaultKind::SlipZone { polygon, .. } => Some((k, bbox_diagonal_m(polygon))),
                _ => None,
            })
            .collect();
        let fault_effects = vec![0; p.faults.faults.len()];
        let mut r = Self {
            name: p.name,
            body: p.body,
            drive: p.drive,
            estimators: p.estimators,
            labels,
            odometry_rng: p.odometry_rng,
            control_rng: Box::new(p.control_rng),
            last_odometry_pose: p.start,
            last_odometry_time: SimTime::ZERO,
            last_encoder_reading: None,
            pending_predict: None,
            odometry_period_ns: p.odometry_period_ns,
            control_period_ns: p.control_period_ns,
            command: Command { v_mps: 0.0, omega_radps: 0.0 },
            turn,
            finished: false,
            just_finished: false,
            samples: Vec::new(),
            rejected_steps,
            report_numerics: false,
            numerics_events: Vec::new(),
            index: p.index,
            faults: p.faults,
            slip_zones,
            fault_effects,
        };
        r.samples = r.snapshot();
        r
    }

    /// The one place a drive's command reaches the body: its yaw rate is limited
    /// ([`TurnLimits::limit_omega`]) from the command applied during the last control period
    /// of `dt_s`, so no controller can turn the body faster, or change its turn rate faster,
    /// than the body allows. The robot starts at rest (yaw rate 0). The forward speed is
    /// passed as it is: bodies have no forward-acceleration limit.
    pub(crate) fn apply(&mut self, wanted: Command, dt_s: f64) {
        let omega_radps = self.turn.limit_omega(self.command.omega_radps, wanted.omega_radps, dt_s);
        self.command = Command { v_mps: wanted.v_mps, omega_radps };
    }

    /// Labels of its estimators.
    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// Every estimator's current belief.
    pub fn snapshot(&self) -> Vec<EstimateSample> {
        self.estimators.iter().map(|e| EstimateSample { pose: e.pose(), covariance: e.covariance() }).collect()
    }

    /// How each estimator's numerics fared so far, in [`RobotCore::labels`] order.
    pub fn numerics(&self) -> Vec<EstimatorNumerics> {
        self.estimators
            .iter()
            .zip(&self.rejected_steps)
            .map(|(e, &rejected_steps)| EstimatorNumerics { repairs: e.repairs(), rejected_steps })
            .collect()
    }

    /// Sends the numerics events collected since the last call (robot index `robot`, time
    /// `t`) to `sink`, those of the kinds it wants.
    pub(crate) fn send_numerics_events(&mut self, robot: usize, t: SimTime, sink: &mut dyn Sink, interests: Interests) {
        for kind in self.numerics_events.drain(..) {
            if interests.wants(kind.mask()) {
                sink.event(t, &SimEvent { robot, kind });
            }
        }
    }

    /// The reading of the last scheduled encoder sample (`None` before the first).
    pub fn last_encoder_reading(&self) -> Option<OdometryInput> {
        self.last_encoder_reading
    }

    /// One encoder sample at `t` with the body at `pose`: the true motion since the last
    /// sample read through the noisy encoder model predicts every estimator.
    fn odometry_step(&mut self, pose: Pose, t: SimTime) -> Result<OdometryInput, EstimatorFailure> {
        let (reading, told_body) = self.read_encoders(pose, t);
        self.predict(&reading, told_body.as_ref())?;
        self.last_odometry_pose = pose;
        self.last_odometry_time = t;
        Ok(reading)
    }

    /// The encoders' reading at `t` of the true motion since the last sample (ending at
    /// `pose`), and the body a told slip zone has the estimators predict with instead.
    fn read_encoders(&mut self, pose: Pose, t: SimTime) -> (OdometryInput, Option<Body>) {
        let dt_s = (t.0 - self.last_odometry_time.0) as f64 / 1e9;
        let mut truth = self.body.true_input(&self.last_odometry_pose, &pose, dt_s);
        // Inside a slip zone (the body's position at the end of the interval decides; the
        // first zone that holds it applies) the wheels turn more than the body moves.
        let mut told_body = None;
        for &(k, diagonal_m) in &self.slip_zones {
            let f = &self.faults.faults[k];
            if let FaultKind::SlipZone { polygon, slip } = &f.kind
                && f.window.contains(t)
                && point_in_polygon(pose.position(), polygon)
            {
                truth = slipped(&truth, *slip);
                self.fault_effects[k] += 1;
                if self.faults.told {
                    told_body = Some(told_slip_body(&self.body, *slip, diagonal_m));
                }
                break;
            }
        }
        let reading = self.body.sample_reading(&truth, &mut self.odometry_rng);
        (reading, told_body)
    }

    /// Predicts every estimator with `reading` (through `told_body` when given).
    fn predict(&mut self, reading: &OdometryInput, told_body: Option<&Body>) -> Result<(), EstimatorFailure> {
        let body = told_body.unwrap_or(&self.body);
        let events = self.report_numerics.then_some(&mut self.numerics_events);
        step_all(&mut self.estimators, &mut self.rejected_steps, &self.labels, events, |e| e.predict(body, reading))
    }

    /// [`RobotCore::encoder_sample`] with the estimator predicts left for
    /// [`RobotCore::run_pending_predict`]: the reading is taken now (it depends only on the
    /// truth and the odometry stream), the predicts, which depend only on the reading, can
    /// then run while the physics steps. Only for runs where nothing reads an estimator in
    /// between (the simulation decides; see `Simulation::defer_predicts`).
    pub(crate) fn encoder_sample_deferred(&mut self, pose: Pose, t: SimTime) {
        debug_assert!(self.pending_predict.is_none(), "predicts run before the next sample");
        if self.last_odometry_time == t && t != SimTime::ZERO {
            return;
        }
        let (reading, told_body) = self.read_encoders(pose, t);
        self.last_odometry_pose = pose;
        self.last_odometry_time = t;
        self.last_encoder_reading = Some(reading);
        self.pending_predict = Some(PendingPredict { reading, told_body, t });
    }

    /// Runs the predicts of a deferred encoder sample, if one is pending; a failure comes
    /// with the time of its sample.
    pub(crate) fn run_pending_predict(&mut self) -> Result<(), (SimTime, EstimatorFailure)> {
        match self.pending_predict.take() {
            Some(p) => self.predict(&p.reading, p.told_body.as_ref()).map_err(|f| (p.t, f)),
            None => Ok(()),
        }
    }

    /// The scheduled encoder sample at `t`. When a fusion at this very instant already
    /// brought the estimators here (a second sample would span zero time), the last scheduled
    /// reading stands. Returns the reading processes see (`None` only if no reading exists
    /// yet, which a fusion before the first encoder sample would cause).
    pub(crate) fn encoder_sample(&mut self, pose: Pose, t: SimTime) -> Result<Option<OdometryInput>, EstimatorFailure> {
        if self.last_odometry_time == t && t != SimTime::ZERO {
            return Ok(self.last_encoder_reading);
        }
        let reading = self.odometry_step(pose, t)?;
        self.last_encoder_reading = Some(reading);
        Ok(Some(reading))
    }

    /// Brings the estimators to `t` (an encoder sample at the truth `pose`) if they are
    /// behind it, as a sensor timestamps its reading and the filter propagates to it.
    pub fn bring_to(&mut self, pose: Pose, t: SimTime) -> Result<(), EstimatorFailure> {
        if t > self.last_odometry_time {
            self.odometry_step(pose, t)?;
        }
        Ok(())
    }

    /// Fuses measurement `z` of `model` into every estimator, after bringing them to `t`.
    /// Returns their beliefs just before the update when `snapshot` is set (for events that
    /// report the error before a fix).
    pub fn fuse(
        &mut self,
        pose: Pose,
        t: SimTime,
        model: &dyn MeasurementModel,
        z: &DVector<f64>,
        snapshot: bool,
    ) -> Result<Option<Vec<EstimateSample>>, EstimatorFailure> {
        self.bring_to(pose, t)?;
        let before = snapshot.then(|| self.snapshot());
        let events = self.report_numerics.then_some(&mut self.numerics_events);
        step_all(&mut self.estimators, &mut self.rejected_steps, &self.labels, events, |e| {
            e.update(model, z).map(|_| ())
        })?;
        Ok(before)
    }
}

/// Runs `f` on every estimator in turn (see [`step`]); `rejected` and `labels` are aligned
/// with `estimators`.
fn step_all(
    estimators: &mut [Estimator],
    rejected: &mut [u64],
    labels: &[String],
    mut events: Option<&mut Vec<EventKind>>,
    mut f: impl FnMut(&mut Estimator) -> Result<(), EstimatorError>,
) -> Result<(), EstimatorFailure> {
    for (i, (e, rejected)) in estimators.iter_mut().zip(rejected).enumerate() {
        // The label is read only for a failure: each robot's labels live in an allocation of
        // their own, and touching it at every step was a cache miss per robot and sample (the
        // largest single cost of a 10 000-robot fleet's predicts after the filter itself).
        step(i, e, rejected, events.as_deref_mut(), &mut f)
            .map_err(|err| (labels.get(i).cloned().unwrap_or_default(), err))?;
    }
    Ok(())
}

/// One step `f` of estimator `i`: a numerical refusal is skipped and counted in `rejected`, a
/// repair or a refusal noted in `events` (when given), anything else returned.
fn step(
    i: usize,
    e: &mut Estimator,
    rejected: &mut u64,
    events: Option<&mut Vec<EventKind>>,
    f: impl FnOnce(&mut Estimator) -> Result<(), EstimatorError>,
) -> Result<(), EstimatorError> {
    // The counts live in the estimator; compared only when a sink wants the events.
    let before = events.is_some().then(|| e.repairs());
    match f(e) {
        Ok(()) => {
            if let (Some(events), Some(before)) = (events, before) {
                let after = e.repairs();
                if after != before {
                    events.push(EventKind::CovarianceRepaired {
                        estimator: i,
                        covariance: after.covariance - before.covariance,
                        innovation: after.innovation - before.innovation,
                    });
                }
            }
            Ok(())
        }
        Err(err) if is_numerical(&err) => {
            *rejected += 1;
            if let Some(events) = events {
                events.push(EventKind::EstimatorStepRejected { estimator: i, reason: err.to_string() });
            }
            Ok(())
        }
        Err(err) => Err(err),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream_for;
    use crate::telemetry::{EventKind, Interests, SimEvent, Sink};
    use locus_robots::estimators::EstimatorSpec;
    use locus_robots::kinematics::Unicycle;
    use locus_sensors::{PoseFix, RangeToPoints};
    use nalgebra::{Matrix3, Vector3};

    const MS: u64 = 1_000_000;

    /// A noisy unicycle (k = 0.01 m^1/2, so every reading differs from the truth and from the
    /// reading before) with an NBE and an EKF, at the origin.
    fn core() -> RobotCore {
        let start = Pose::new(0.0, 0.0, 0.0);
        let cov = Matrix3::from_diagonal(&Vector3::new(1e-2, 1e-2, 1e-3));
        let estimators = [EstimatorSpec::Nbe, EstimatorSpec::Ekf]
            .iter()
            .map(|s| Estimator::new(s, &start, &cov).expect("valid estimator"))
            .collect();
        core_with(estimators, 0.01)
    }

    /// A unicycle with encoder noise `k_sqrt_m` and `estimators`, at the origin.
    fn core_with(estimators: Vec<Estimator>, k_sqrt_m: f64) -> RobotCore {
        let body = Body::Unicycle(Unicycle {
            wheel_radius_left_m: 0.1,
            wheel_radius_right_m: 0.1,
            track_width_m: 0.4,
            k_left_sqrt_m: k_sqrt_m,
            k_right_sqrt_m: k_sqrt_m,
            encoder_ticks_per_rev: None,
            max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
            max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
        });
        let start = Pose::new(0.0, 0.0, 0.0);
        RobotCore::new(RobotParts {
            name: "r".into(),
            body,
            drive: Drive::straight(&start, 1.0, None).expect("valid drive"),
            estimators,
            odometry_rng: stream_for(1, 0, 0, "odometry"),
            control_rng: stream_for(1, 0, 0, "control"),
            start,
            odometry_period_ns: 10 * MS,
            control_period_ns: 10 * MS,
            index: 0,
            faults: Arc::default(),
        })
    }

    /// The pose a robot driving along +x at 1 m/s has at `ms`.
    fn along_x(ms: u64) -> Pose {
        Pose::new(ms as f64 * 1e-3, 0.0, 0.0)
    }

    fn pose_fix() -> PoseFix {
        PoseFix { covariance: Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 1e-4)) }
    }

    #[test]
    fn a_scheduled_sample_after_a_fusion_at_that_instant_keeps_the_last_scheduled_reading() {
        let mut r = core();
        let first = r.encoder_sample(along_x(10), SimTime(10 * MS)).unwrap().expect("a reading");
        assert_eq!(r.last_encoder_reading(), Some(first));
        // A fusion at 20 ms brings the estimators there with an unscheduled sample.
        r.bring_to(along_x(20), SimTime(20 * MS)).unwrap();
        let brought = r.snapshot();
        // The scheduled sample at 20 ms spans zero time: no second prediction, and the reading
        // processes see is still the one of 10 ms (the unscheduled one is not a schedule's).
        let got = r.encoder_sample(along_x(20), SimTime(20 * MS)).unwrap();
        assert_eq!(got, Some(first));
        assert_eq!(r.last_encoder_reading(), Some(first));
        assert_eq!(r.snapshot(), brought);

        // No noise was drawn for it either: the next sample equals that of a twin that never
        // took the zero-span sample.
        let mut twin = core();
        twin.encoder_sample(along_x(10), SimTime(10 * MS)).unwrap();
        twin.bring_to(along_x(20), SimTime(20 * MS)).unwrap();
        let next = r.encoder_sample(along_x(30), SimTime(30 * MS)).unwrap();
        assert_eq!(next, twin.encoder_sample(along_x(30), SimTime(30 * MS)).unwrap());
        assert_ne!(next, Some(first), "a fresh reading after the zero-span sample");
        assert_eq!(r.snapshot(), twin.snapshot());
    }

    #[test]
    fn apply_limits_the_yaw_rate_and_passes_the_speed() {
        let mut r = core();
        // The default unicycle: 3 rad/s, 3.2 rad/s^2; at 10 ms, 0.032 rad/s per period.
        r.apply(Command { v_mps: 1.7, omega_radps: 10.0 }, 0.01);
        assert_eq!(r.command, Command { v_mps: 1.7, omega_radps: 0.032 });
        for _ in 0..200 {
            r.apply(Command { v_mps: -0.4, omega_radps: 10.0 }, 0.01);
        }
        assert_eq!(r.command, Command { v_mps: -0.4, omega_radps: 3.0 });
        r.apply(Command { v_mps: 0.0, omega_radps: -3.0 }, 0.05);
        assert!((r.command.omega_radps - 2.84).abs() < 1e-12, "{:?}", r.command);
    }

    #[test]
    fn a_fusion_before_the_first_scheduled_sample_leaves_no_reading() {
        let mut r = core();
        r.fuse(along_x(5), SimTime(5 * MS), &pose_fix(), &DVector::from_vec(vec![0.0, 0.0, 0.0]), false).unwrap();
        assert_eq!(r.encoder_sample(along_x(5), SimTime(5 * MS)).unwrap(), None);
        assert_eq!(r.last_encoder_reading(), None);
    }

    #[test]
    fn bring_to_is_a_no_op_unless_the_estimators_are_behind() {
        let mut r = core();
        r.encoder_sample(along_x(10), SimTime(10 * MS)).unwrap();
        let at_10 = r.snapshot();
        // At or before the last sample, even with another pose: nothing changes.
        r.bring_to(Pose::new(5.0, 5.0, 1.0), SimTime(10 * MS)).unwrap();
        r.bring_to(Pose::new(5.0, 5.0, 1.0), SimTime(3 * MS)).unwrap();
        assert_eq!(r.snapshot(), at_10);
        // The motion of the next sample is measured from the last real one (10 ms at x = 0.01).
        let mut twin = core();
        twin.encoder_sample(along_x(10), SimTime(10 * MS)).unwrap();
        assert_eq!(
            r.encoder_sample(along_x(20), SimTime(20 * MS)).unwrap(),
            twin.encoder_sample(along_x(20), SimTime(20 * MS)).unwrap()
        );
        // Behind: it predicts.
        r.bring_to(along_x(25), SimTime(25 * MS)).unwrap();
        assert_ne!(r.snapshot(), twin.snapshot());
    }

    #[test]
    fn fuse_snapshots_the_beliefs_before_the_update_only_when_asked() {
        let z = DVector::from_vec(vec![0.05, -0.02, 0.01]);
        let mut r = core();
        r.encoder_sample(along_x(10), SimTime(10 * MS)).unwrap();
        assert_eq!(r.fuse(along_x(10), SimTime(10 * MS), &pose_fix(), &z, false).unwrap(), None);

        let mut r = core();
        r.encoder_sample(along_x(10), SimTime(10 * MS)).unwrap();
        // The snapshot is taken after bringing the estimators to 20 ms, before the update.
        let mut brought = core();
        brought.encoder_sample(along_x(10), SimTime(10 * MS)).unwrap();
        brought.bring_to(along_x(20), SimTime(20 * MS)).unwrap();
        let before = r.fuse(along_x(20), SimTime(20 * MS), &pose_fix(), &z, true).unwrap().expect("asked for");
        assert_eq!(before, brought.snapshot());
        assert_eq!(before.len(), 2);
        let after = r.snapshot();
        assert_ne!(after[1], before[1], "the EKF fused the fix");
        // The NBE resets to a pose fix.
        assert_eq!(after[0].pose, Pose::new(0.05, -0.02, 0.01));
    }

    #[test]
    fn an_estimator_failure_names_the_estimator_that_failed() {
        let mut r = core();
        r.encoder_sample(along_x(10), SimTime(10 * MS)).unwrap();
        // The NBE ignores ranges; the EKF refuses a non-finite one: the failure is the EKF's,
        // the second estimator, not the first.
        let ranges = RangeToPoints { points: vec![[1.0, 1.0]], variances_m2: vec![0.01] };
        let (label, err) =
            r.fuse(along_x(10), SimTime(10 * MS), &ranges, &DVector::from_vec(vec![f64::NAN]), false).unwrap_err();
        assert_eq!(label, "ekf");
        assert!(matches!(err, EstimatorError::InvalidInput { stage: "update", .. }), "{err:?}");
        // A non-finite truth makes the encoder reading non-finite: the first estimator to
        // predict with it (the NBE) fails.
        let (label, _) = r.encoder_sample(Pose::new(f64::NAN, 0.0, 0.0), SimTime(20 * MS)).unwrap_err();
        assert_eq!(label, "nbe");
    }

    #[test]
    fn a_deferred_encoder_sample_predicts_as_the_immediate_one_and_fails_alike() {
        let (mut now, mut later) = (core(), core());
        for k in 1..=3 {
            let t = SimTime(k * 10 * MS);
            let reading = now.encoder_sample(along_x(10 * k), t).unwrap();
            later.encoder_sample_deferred(along_x(10 * k), t);
            assert_eq!(later.last_encoder_reading(), reading);
            later.run_pending_predict().unwrap();
            assert_eq!(format!("{:?}", now.snapshot()), format!("{:?}", later.snapshot()), "bitwise the same beliefs");
        }
        // Nothing pending: nothing to run.
        later.run_pending_predict().unwrap();
        // A non-finite truth: the same estimator fails, reported at its sample's time.
        let t = SimTime(40 * MS);
        let (label, _) = now.encoder_sample(Pose::new(f64::NAN, 0.0, 0.0), t).unwrap_err();
        later.encoder_sample_deferred(Pose::new(f64::NAN, 0.0, 0.0), t);
        let (at, (deferred_label, _)) = later.run_pending_predict().unwrap_err();
        assert_eq!((at, deferred_label), (t, label));
    }

    /// Records what it is sent.
    struct Events(Vec<(SimTime, SimEvent)>);

    impl Sink for Events {
        fn event(&mut self, t: SimTime, e: &SimEvent) {
            self.0.push((t, e.clone()));
        }
    }

    #[test]
    fn a_numerical_refusal_is_skipped_and_counted_not_a_failure() {
        // A perfectly known start, noiseless encoders and a noiseless pose fix: the EKF's S is
        // zero (nothing to fuse, nothing to repair it to) and it refuses the update; the NBE
        // resets to the fix.
        let start = Pose::new(0.0, 0.0, 0.0);
        let estimators = [EstimatorSpec::Nbe, EstimatorSpec::Ekf]
            .iter()
            .map(|s| Estimator::new(s, &start, &Matrix3::zeros()).expect("valid estimator"))
            .collect();
        let mut r = core_with(estimators, 0.0);
        r.report_numerics = true;
        let exact = PoseFix { covariance: Matrix3::zeros() };
        let z = DVector::from_vec(vec![0.01, 0.0, 0.0]);
        let ekf_before = r.estimators[1].clone();
        r.fuse(along_x(0), SimTime::ZERO, &exact, &z, false).expect("not a run failure");
        assert_eq!(r.estimators[1], ekf_before, "the refused step left the estimate as it was");
        assert_eq!(r.estimators[0].pose(), Pose::new(0.01, 0.0, 0.0));
        let n = r.numerics();
        assert_eq!((n[0].rejected_steps, n[1].rejected_steps), (0, 1));
        assert_eq!(n[1].covariance_repairs(), 0);
        let mut sink = Events(Vec::new());
        r.send_numerics_events(3, SimTime(7), &mut sink, Interests::EVENTS);
        assert_eq!(sink.0.len(), 1);
        let (t, e) = &sink.0[0];
        assert_eq!((*t, e.robot), (SimTime(7), 3));
        assert!(
            matches!(&e.kind, EventKind::EstimatorStepRejected { estimator: 1, reason } if reason.contains("singular")),
            "{e:?}"
        );
        // Sent once; and not collected at all when no sink wants them.
        r.send_numerics_events(3, SimTime(8), &mut sink, Interests::EVENTS);
        assert_eq!(sink.0.len(), 1);
        r.report_numerics = false;
        r.fuse(along_x(0), SimTime::ZERO, &exact, &z, false).expect("not a run failure");
        assert!(r.numerics_events.is_empty());
        assert_eq!(r.numerics()[1].rejected_steps, 2);
    }

    #[test]
    fn a_repaired_covariance_is_counted_and_reported() {
        // Seven ranges 1.8e-12 m^2 precise against a 95 % correlated position prior, 3 km out
        // (see the estimators' tests): the UKF's updated P needs a repair.
        let p0 = Matrix3::new(
            0.24974206113415043,
            0.3408970146424423,
            0.0002558805454622192,
            0.3408970146424423,
            0.5129021272939323,
            -0.0011329412787352035,
            0.0002558805454622192,
            -0.0011329412787352035,
            0.0019641120279463124,
        );
        let pose = Pose::new(-2901.311426491295, -6650.515502291569, 0.9070422203333496);
        let ukf = Estimator::new(&EstimatorSpec::ukf_default(), &pose, &p0).expect("valid");
        let mut r = core_with(vec![ukf], 0.0);
        r.report_numerics = true;
        let ranges = RangeToPoints {
            points: vec![
                [-2901.023185567742, -6650.435672334057],
                [-2900.4188572886947, -6647.178324688359],
                [-2903.1424737660473, -6653.117871709994],
                [-2902.581609102998, -6648.43225359087],
                [-2903.4738029342006, -6650.070967567865],
                [-2900.305001066889, -6648.250872799235],
                [-2901.949389279324, -6653.702051060472],
            ],
            variances_m2: vec![1.8364133235487594e-12; 7],
        };
        let z = DVector::from_vec(vec![
            0.3381195849620855,
            3.584298029522106,
            3.086610122989297,
            2.579692340711513,
            2.273193098589074,
            2.596428243832607,
            3.1170771880453936,
        ]);
        // At t = 0 nothing is predicted first: the update sees exactly that prior.
        r.fuse(along_x(0), SimTime::ZERO, &ranges, &z, false).expect("fused");
        assert_eq!(r.numerics()[0].covariance_repairs(), 1);
        assert_eq!(r.numerics()[0].rejected_steps, 0);
        assert_eq!(
            r.numerics_events,
            vec![EventKind::CovarianceRepaired { estimator: 0, covariance: 1, innovation: 0 }]
        );
    }
}
