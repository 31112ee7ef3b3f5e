//! One robot's core state in a run: body, drive, estimators and the odometry clock. Sensor
//! processes keep their own per-robot state; they reach a robot's estimators only through
//! [`RobotCore::fuse`] and [`RobotCore::bring_to`].

use crate::rng::ChaCha8Rng;
use crate::telemetry::EstimateSample;
use crate::time::SimTime;
use locus_robots::drives::{Command, Drive};
use locus_robots::estimators::{Estimator, EstimatorError};
use locus_robots::kinematics::{Body, OdometryInput, TurnLimits};
use locus_sensors::MeasurementModel;
use locus_worlds::Pose;
use nalgebra::DVector;

/// An estimator failure inside a per-robot pass: the estimator's label and the error. The
/// core turns it into [`crate::EngineError::Estimator`] with the robot's name and the time.
pub type EstimatorFailure = (String, EstimatorError);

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
}

impl RobotCore {
    pub(crate) fn new(p: RobotParts) -> Self {
        let labels = p.estimators.iter().map(|e| e.label()).collect();
        let turn = p.body.turn_limits();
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
            odometry_period_ns: p.odometry_period_ns,
            control_period_ns: p.control_period_ns,
            command: Command { v_mps: 0.0, omega_radps: 0.0 },
            turn,
            finished: false,
            just_finished: false,
            samples: Vec::new(),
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

    /// The reading of the last scheduled encoder sample (`None` before the first).
    pub fn last_encoder_reading(&self) -> Option<OdometryInput> {
        self.last_encoder_reading
    }

    /// One encoder sample at `t` with the body at `pose`: the true motion since the last
    /// sample read through the noisy encoder model predicts every estimator.
    fn odometry_step(&mut self, pose: Pose, t: SimTime) -> Result<OdometryInput, EstimatorFailure> {
        let dt_s = (t.0 - self.last_odometry_time.0) as f64 / 1e9;
        let truth = self.body.true_input(&self.last_odometry_pose, &pose, dt_s);
        let reading = self.body.sample_reading(&truth, &mut self.odometry_rng);
        for (e, label) in self.estimators.iter_mut().zip(&self.labels) {
            e.predict(&self.body, &reading).map_err(|err| (label.clone(), err))?;
        }
        self.last_odometry_pose = pose;
        self.last_odometry_time = t;
        Ok(reading)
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
        for (e, label) in self.estimators.iter_mut().zip(&self.labels) {
            e.update(model, z).map_err(|err| (label.clone(), err))?;
        }
        Ok(before)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream_for;
    use locus_robots::estimators::EstimatorSpec;
    use locus_robots::kinematics::Unicycle;
    use locus_sensors::{PoseFix, RangeToPoints};
    use nalgebra::{Matrix3, Vector3};

    const MS: u64 = 1_000_000;

    /// A noisy unicycle (k = 0.01 m^1/2, so every reading differs from the truth and from the
    /// reading before) with an NBE and an EKF, at the origin.
    fn core() -> RobotCore {
        let body = Body::Unicycle(Unicycle {
            wheel_radius_left_m: 0.1,
            wheel_radius_right_m: 0.1,
            track_width_m: 0.4,
            k_left_sqrt_m: 0.01,
            k_right_sqrt_m: 0.01,
            encoder_ticks_per_rev: None,
            max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
            max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
        });
        let start = Pose::new(0.0, 0.0, 0.0);
        let cov = Matrix3::from_diagonal(&Vector3::new(1e-2, 1e-2, 1e-3));
        let estimators = [EstimatorSpec::Nbe, EstimatorSpec::Ekf]
            .iter()
            .map(|s| Estimator::new(s, &start, &cov).expect("valid estimator"))
            .collect();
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
}
