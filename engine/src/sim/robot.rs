//! One robot's core state in a run: body, drive, estimators and the odometry clock. Sensor
//! processes keep their own per-robot state; they reach a robot's estimators only through
//! [`RobotCore::fuse`] and [`RobotCore::bring_to`].

use crate::rng::ChaCha8Rng;
use crate::telemetry::EstimateSample;
use crate::time::SimTime;
use locus_robots::drives::{Command, Drive};
use locus_robots::estimators::{Estimator, EstimatorError};
use locus_robots::kinematics::{Body, OdometryInput};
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
    /// The command being applied.
    pub command: Command,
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
            finished: false,
            just_finished: false,
            samples: Vec::new(),
        };
        r.samples = r.snapshot();
        r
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
