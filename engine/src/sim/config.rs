//! What a simulation is built from: robots, run-wide settings, the builder, and the errors of
//! building and running one.

use crate::faults::{FaultPlan, FaultReport};
use crate::process::Sensors;
use crate::process::uwb::RadioConfig;
use crate::sim::Simulation;
use crate::sim::robot::EstimatorNumerics;
use crate::time::SimTime;
use locus_robots::drives::Drive;
use locus_robots::estimators::{EstimatorError, EstimatorSpec};
use locus_robots::kinematics::Body;
use locus_worlds::{Pose, World};
use nalgebra::{Matrix3, Vector3};
use std::sync::Arc;

/// Everything the engine needs to know about one robot.
#[derive(Clone, Debug)]
pub struct RobotConfig {
    /// Name, unique in the simulation.
    pub name: String,
    /// Kinematics and odometry model.
    pub body: Body,
    /// True initial pose.
    pub start: Pose,
    /// How it moves. The simulation plans it within the body's turn limits
    /// ([`Drive::plan_within`]) and holds every command's yaw rate within them.
    pub drive: Drive,
    /// Estimators fed with the same odometry readings (common random numbers).
    pub estimators: Vec<EstimatorSpec>,
    /// Initial estimate covariance `P0`; the initial estimate error is drawn from it.
    pub initial_covariance: Matrix3<f64>,
    /// Period of encoder samples (each one is an estimator prediction), ns.
    pub odometry_period_ns: u64,
    /// Period of the drive controller, ns.
    pub control_period_ns: u64,
    /// Entity id of its random streams; `None` means the robot's index. Robots that should
    /// see the same noise (two policies compared on one path) share an id.
    pub noise_entity: Option<u64>,
    /// The sensors it carries beyond its encoders (each one a [`crate::process`]).
    pub sensors: Sensors,
}

impl RobotConfig {
    /// A robot with the defaults of the shipped experiments: one UKF, encoders and controller
    /// at 100 Hz, an initial estimate error of 1 cm and 0.01 rad (1 sigma), and noise streams of its own.
    pub fn new(name: impl Into<String>, body: Body, start: Pose, drive: Drive) -> Self {
        Self {
            name: name.into(),
            body,
            start,
            drive,
            estimators: vec![EstimatorSpec::ukf_default()],
            initial_covariance: Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 1e-4)),
            odometry_period_ns: 10_000_000,
            control_period_ns: 10_000_000,
            noise_entity: None,
            sensors: Sensors::default(),
        }
    }
}

/// Builds a [`Simulation`] step by step:
///
/// ```no_run
/// # use locus_engine::{RobotConfig, Simulation, NullSink};
/// # fn demo(world: std::sync::Arc<locus_worlds::World>, r: RobotConfig) -> Result<(), locus_engine::EngineError> {
/// let mut sim = Simulation::builder(world).seed(7).duration_s(30.0).robot(r).build()?;
/// let report = sim.run(0, &mut NullSink)?;
/// # Ok(()) }
/// ```
pub struct SimulationBuilder {
    world: Arc<World>,
    robots: Vec<RobotConfig>,
    cfg: SimConfig,
    duration_error: Option<f64>,
}

impl SimulationBuilder {
    /// A builder with default settings (see [`Simulation::builder`]).
    pub fn new(world: Arc<World>) -> Self {
        Self { world, robots: Vec::new(), cfg: SimConfig::default(), duration_error: None }
    }

    /// Adds a robot.
    pub fn robot(mut self, robot: RobotConfig) -> Self {
        self.robots.push(robot);
        self
    }
    /// The experiment seed.
    pub fn seed(mut self, seed: u64) -> Self {
        self.cfg.seed = seed;
        self
    }
    /// The Monte Carlo run index.
    pub fn run_index(mut self, run: u64) -> Self {
        self.cfg.run = run;
        self
    }
    /// The simulated duration in seconds.
    pub fn duration_s(mut self, s: f64) -> Self {
        match SimTime::from_secs_f64(s) {
            Some(t) => self.cfg.duration_ns = t.as_nanos(),
            None => self.duration_error = Some(s),
        }
        self
    }
    /// The physics tick in nanoseconds.
    pub fn physics_tick_ns(mut self, ns: u64) -> Self {
        self.cfg.physics_tick_ns = ns;
        self
    }
    /// The telemetry sample period in nanoseconds.
    pub fn log_period_ns(mut self, ns: u64) -> Self {
        self.cfg.log_period_ns = ns;
        self
    }
    /// Worker threads for per-robot work within the run.
    pub fn threads(mut self, threads: usize) -> Self {
        self.cfg.threads = threads;
        self
    }
    /// The UWB radio system shared by every robot with a tag.
    pub fn radio(mut self, radio: RadioConfig) -> Self {
        self.cfg.radio = Some(Arc::new(radio));
        self
    }
    /// The faults injected into the run.
    pub fn faults(mut self, faults: FaultPlan) -> Self {
        self.cfg.faults = Arc::new(faults);
        self
    }
    /// End the run as soon as every drive has finished.
    pub fn stop_when_drives_finish(mut self, yes: bool) -> Self {
        self.cfg.stop_when_drives_finish = yes;
        self
    }
    /// Checks everything and builds the simulation.
    pub fn build(self) -> Result<Simulation, EngineError> {
        if let Some(s) = self.duration_error {
            return Err(EngineError::Config {
                field: "duration".into(),
                message: format!("must be a finite number of seconds >= 0, got {s}"),
            });
        }
        Simulation::new(self.world, self.robots, self.cfg)
    }
}

/// Run-wide settings.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Experiment seed.
    pub seed: u64,
    /// Monte Carlo run index.
    pub run: u64,
    /// Physics tick, ns (default 10 ms).
    pub physics_tick_ns: u64,
    /// Telemetry sample period, ns.
    pub log_period_ns: u64,
    /// The run ends at this time at the latest, ns.
    pub duration_ns: u64,
    /// End as soon as every drive has finished.
    pub stop_when_drives_finish: bool,
    /// Worker threads used *within* this run for per-robot work (1 = none).
    pub threads: usize,
    /// The UWB radio system (anchors, PHY, medium); `None`: no robot ranges.
    pub radio: Option<Arc<RadioConfig>>,
    /// Faults injected into the run (none by default).
    pub faults: Arc<FaultPlan>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            run: 0,
            physics_tick_ns: 10_000_000,
            log_period_ns: 100_000_000,
            duration_ns: 60_000_000_000,
            stop_when_drives_finish: false,
            threads: 1,
            radio: None,
            faults: Arc::default(),
        }
    }
}

/// Why a simulation could not be built or could not go on.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// A setting is out of range.
    #[error("{field}: {message}")]
    Config {
        /// The offending setting.
        field: String,
        /// What was expected.
        message: String,
    },
    /// A robot starts where its body overlaps a wall, an obstacle or the world's bounds.
    #[error("robot '{robot}' starts at ({x_m:.3}, {y_m:.3}) m, where its {radius_m:.2} m body is not in free space")]
    StartBlocked {
        /// Robot index.
        index: usize,
        /// Robot name.
        robot: String,
        /// Start x.
        x_m: f64,
        /// Start y.
        y_m: f64,
        /// Body radius.
        radius_m: f64,
    },
    /// Two robots start overlapping each other.
    #[error("robots '{a}' and '{b}' start overlapping")]
    StartOverlap {
        /// Index of the second robot (the one to move).
        index: usize,
        /// First robot.
        a: String,
        /// Second robot.
        b: String,
    },
    /// An estimator failed (non-finite state, covariance not PSD, singular innovation).
    #[error("robot '{robot}', estimator '{estimator}' at t = {time}: {source}")]
    Estimator {
        /// Robot name.
        robot: String,
        /// Estimator label.
        estimator: String,
        /// When.
        time: SimTime,
        /// The failure.
        source: EstimatorError,
    },
    /// The UWB radio settings are inconsistent (no anchors, a TDMA slot shorter than an
    /// exchange, a robot with a tag but no radio, ...).
    #[error("radio.{field}: {message}")]
    Radio {
        /// The offending setting.
        field: String,
        /// What was expected.
        message: String,
    },
    /// The physics produced a non-finite pose.
    #[error("physics produced a non-finite pose at t = {time}")]
    Physics {
        /// When.
        time: SimTime,
    },
}

/// What a finished run reports.
#[derive(Clone, Debug, PartialEq)]
pub struct RunReport {
    /// The time the run ended.
    pub end_time: SimTime,
    /// Events processed.
    pub events: u64,
    /// Physics ticks.
    pub physics_ticks: u64,
    /// Contacts that started, per robot.
    pub contacts: Vec<u64>,
    /// Per robot, per estimator (in [`crate::RobotInfo::estimators`] order): covariance
    /// repairs and steps refused for a numerical reason (see [`crate::sim::robot`]). All
    /// zero in a well-posed run.
    pub numerics: Vec<Vec<EstimatorNumerics>>,
    /// Per fault of [`SimConfig::faults`], in its order: what it did (empty without faults).
    pub faults: Vec<FaultReport>,
}

impl RunReport {
    /// Covariance repairs of every estimator of every robot.
    pub fn covariance_repairs(&self) -> u64 {
        self.numerics.iter().flatten().map(EstimatorNumerics::covariance_repairs).sum()
    }

    /// Steps refused for a numerical reason (and skipped), over every estimator of every robot.
    pub fn rejected_estimator_steps(&self) -> u64 {
        self.numerics.iter().flatten().map(|n| n.rejected_steps).sum()
    }
}
