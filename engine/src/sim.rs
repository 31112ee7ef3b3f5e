//! The simulation: robots in a rapier world, advanced by a deterministic event loop.

use crate::physics::Physics;
use crate::queue::{EventQueue, Phase};
use crate::radio::{Access, Device, Frame, Loss, Medium, RadioConfig, RadioReport, TagStats};
use crate::rng::{ChaCha8Rng, stream_for};
use crate::telemetry::{EstimateSample, RobotInfo, RobotSample, SimEvent, Sink};
use crate::time::SimTime;
use locus_robots::drives::{Command, Drive};
use locus_robots::estimators::{Estimator, EstimatorError, EstimatorSpec};
use locus_robots::kinematics::{Body, OdometryInput};
use locus_robots::triggers::{Trigger, TriggerSpec};
use locus_sensors::RangeToPoints;
use locus_sensors::camera::{ArucoCamera, LandmarkIndex};
use locus_sensors::rgbd::RgbdCamera;
use locus_sensors::uwb::{Exchange, TwrScheme};
use locus_worlds::{Pose, World};
use nalgebra::{DVector, Matrix3, Vector3};
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use std::collections::BTreeSet;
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
    /// How it moves.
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
    /// A UWB tag ranging against the anchors when its trigger asks (needs
    /// [`SimConfig::radio`]).
    pub tag: Option<TagConfig>,
    /// Cameras looking for landmarks (and walls) at every encoder sample.
    pub camera: Option<CameraConfig>,
}

/// A robot's landmark camera (thesis 4.1.2) and optional RGB-D wall sensor (4.6.1), read at
/// every encoder sample after the prediction.
#[derive(Clone, Debug)]
pub struct CameraConfig {
    /// The ArUco detector: SDA, mount, miss probability, pose-fix covariance `N`.
    pub aruco: ArucoCamera,
    /// The deployed landmarks (shared by every robot).
    pub landmarks: Arc<LandmarkIndex>,
    /// The RGB-D camera measuring wall faces in its SDA (fused by the EKF and UKF; the NBE
    /// uses pose fixes only).
    pub rgbd: Option<RgbdCamera>,
}

/// A robot's UWB tag.
#[derive(Clone, Debug, PartialEq)]
pub struct TagConfig {
    /// When to ask for a ranging round (evaluated at every encoder sample, on the first
    /// estimator).
    pub trigger: TriggerSpec,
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
            tag: None,
            camera: None,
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
}

struct RobotState {
    name: String,
    body: Body,
    drive: Drive,
    estimators: Vec<Estimator>,
    labels: Vec<String>,
    odometry_rng: ChaCha8Rng,
    last_odometry_pose: Pose,
    last_odometry_time: SimTime,
    odometry_period_ns: u64,
    control_period_ns: u64,
    command: Command,
    finished: bool,
    just_finished: bool,
    samples: Vec<EstimateSample>,
    /// Boxed: fleets without UWB keep their per-robot state small.
    tag: Option<Box<TagState>>,
    camera: Option<Box<CameraState>>,
}

/// A robot's cameras in a run.
struct CameraState {
    cfg: CameraConfig,
    /// Detection draws (misses, pose noise) and wall-measurement noise.
    rng: ChaCha8Rng,
    /// Landmarks in view (reused buffer).
    visible: Vec<u32>,
    /// A detection made during the (parallel) encoder pass, reported after it:
    /// (landmark, estimates just before the fix).
    detected: Option<(u32, Vec<EstimateSample>)>,
}

/// A tag's state in a run.
struct TagState {
    trigger: Trigger,
    /// Its slot in TDMA (the order of robots carrying tags).
    slot: u32,
    /// A round starts a random `0..round_jitter_ns` after the encoder sample that asked for it,
    /// drawn anew for every round: robots' clocks are not synchronised and drift apart, so two
    /// tags whose rounds collided once do not collide again in lockstep at every retry.
    round_jitter_ns: u64,
    /// Crystal offset, ppm.
    clock_ppm: f64,
    /// Range noise, backoffs.
    rng: ChaCha8Rng,
    /// The reading of the last encoder sample (the trigger's forecast input).
    last_reading: Option<OdometryInput>,
    /// Set by the trigger during the (parallel) encoder pass; a round is opened after it.
    requested: bool,
    round: Option<Round>,
    stats: TagStats,
    /// Rounds in a row that delivered no range, and the time before which the tag does not
    /// ask again (the retry backoff of [`RadioConfig::retry_backoff_ns`]).
    failures: u32,
    quiet_until: SimTime,
}

/// A ranging round: one exchange with each anchor believed in range, in turn.
struct Round {
    requested: SimTime,
    targets: Vec<usize>,
    next: usize,
    ranges: Vec<(usize, f64)>,
    /// CSMA: busy channels met by the current exchange, and its backoff exponent.
    busy_count: u32,
    backoff_exp: u32,
    flight: Option<InFlight>,
}

/// The frames of the exchange in progress.
struct InFlight {
    anchor: usize,
    poll: Frame,
    response: Option<Frame>,
    last: Option<Frame>,
}

struct AnchorState {
    clock_ppm: f64,
    /// The tag whose exchange it is serving (it ignores other polls meanwhile).
    engaged: Option<usize>,
}

struct RadioState {
    cfg: Arc<RadioConfig>,
    exchange: Exchange,
    medium: Medium,
    anchors: Vec<AnchorState>,
    frames: u64,
}

impl RadioState {
    /// Forgets frames no later check can see: the overlap check at a frame's end looks back one
    /// airtime (handled by the medium), a CSMA assessment ending at or after `t_ns` looks back
    /// `cca_ns` further, which may be longer than any frame.
    fn prune(&mut self, t_ns: u64) {
        let lookback_ns = match self.cfg.access {
            Access::Csma { cca_ns, .. } => cca_ns,
            Access::Aloha | Access::Tdma { .. } => 0,
        };
        self.medium.prune(t_ns.saturating_sub(lookback_ns));
    }
}

/// Random-stream entity ids of anchors, far above any robot index.
const ANCHOR_ENTITY_BASE: u64 = 1 << 48;

#[derive(Clone, Copy, Debug)]
enum Ev {
    Physics,
    Odometry {
        period_ns: u64,
    },
    Control {
        period_ns: u64,
    },
    Log,
    End,
    /// A tag's ranging round begins.
    RoundStart {
        robot: usize,
    },
    /// The tag (re)tries to start its next exchange (TDMA slot, CSMA backoff).
    ExchangeStart {
        robot: usize,
    },
    /// A CSMA channel assessment ends.
    CcaEnd {
        robot: usize,
    },
    /// The frames of a tag's exchange end.
    PollEnd {
        robot: usize,
    },
    ResponseEnd {
        robot: usize,
    },
    FinalEnd {
        robot: usize,
    },
    /// An exchange is over (answered, lost or timed out).
    ExchangeDone {
        robot: usize,
    },
}

/// A simulation of robots in one world for one Monte Carlo run.
pub struct Simulation {
    cfg: SimConfig,
    world: Arc<World>,
    physics: Physics,
    robots: Vec<RobotState>,
    infos: Vec<RobotInfo>,
    /// Ground truth of every robot after the last physics step (one buffer, refreshed per
    /// step, instead of a copy per sensor and control event).
    poses: Vec<Pose>,
    queue: EventQueue<Ev>,
    radio: Option<RadioState>,
    /// Whether any robot has a camera (detections are reported after each encoder pass).
    has_cameras: bool,
    now: SimTime,
    events: u64,
    physics_ticks: u64,
    contacts: Vec<u64>,
    started: bool,
    ended: bool,
}

fn check_period(field: &str, ns: u64) -> Result<(), EngineError> {
    if ns == 0 {
        return Err(EngineError::Config { field: field.into(), message: "must be a positive period".into() });
    }
    Ok(())
}

/// Start positions hashed on a grid of cells as wide as the largest body, so the overlap
/// check of N robots is O(N) (a pairwise check took 0.7 s at 10 000 robots, minutes at 100 000).
struct StartGrid {
    cell_m: f64,
    cells: std::collections::HashMap<(i64, i64), Vec<PlacedBody>>,
}

/// A robot already placed: index, start position, radius.
type PlacedBody = (usize, [f64; 2], f64);

impl StartGrid {
    fn new(cell_m: f64) -> Self {
        Self { cell_m: if cell_m > 0.0 && cell_m.is_finite() { cell_m } else { 1.0 }, cells: Default::default() }
    }

    fn cell(&self, p: [f64; 2]) -> (i64, i64) {
        ((p[0] / self.cell_m).floor() as i64, (p[1] / self.cell_m).floor() as i64)
    }

    /// Adds a body; returns the lowest-indexed earlier body it overlaps, if any.
    fn insert(&mut self, index: usize, p: [f64; 2], radius_m: f64) -> Option<usize> {
        let (cx, cy) = self.cell(p);
        let mut hit: Option<usize> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for (j, q, r) in self.cells.get(&(cx + dx, cy + dy)).into_iter().flatten() {
                    let d = ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)).sqrt();
                    if d < r + radius_m {
                        hit = Some(hit.map_or(*j, |h| h.min(*j)));
                    }
                }
            }
        }
        self.cells.entry((cx, cy)).or_default().push((index, p, radius_m));
        hit
    }
}

/// Draws `x ~ N(0, P)` (via Cholesky; zero for a zero `P`).
fn sample_gaussian3(p: &Matrix3<f64>, rng: &mut ChaCha8Rng) -> Option<Vector3<f64>> {
    let z = Vector3::from_fn(|_, _| StandardNormal.sample(rng));
    if p.iter().all(|v| *v == 0.0) {
        return Some(Vector3::zeros());
    }
    // A PSD but singular P (e.g. zero heading variance) has no Cholesky factor; the symmetric
    // eigendecomposition handles it.
    let eig = p.symmetric_eigen();
    if eig.eigenvalues.iter().any(|l| !l.is_finite() || *l < -1e-12) {
        return None;
    }
    let sqrt_l = eig.eigenvalues.map(|l| l.max(0.0).sqrt());
    Some(eig.eigenvectors * Matrix3::from_diagonal(&sqrt_l) * z)
}

impl Simulation {
    /// A builder with default settings (10 ms physics, 100 ms telemetry, 60 s).
    pub fn builder(world: Arc<World>) -> SimulationBuilder {
        SimulationBuilder { world, robots: Vec::new(), cfg: SimConfig::default(), duration_error: None }
    }

    /// Builds a simulation of `robots` in `world`.
    pub fn new(world: Arc<World>, robots: Vec<RobotConfig>, cfg: SimConfig) -> Result<Self, EngineError> {
        check_period("physics_tick", cfg.physics_tick_ns)?;
        check_period("log_period", cfg.log_period_ns)?;
        if cfg.threads == 0 {
            return Err(EngineError::Config { field: "threads".into(), message: "must be at least 1".into() });
        }
        let radio = match &cfg.radio {
            None => None,
            Some(rc) => {
                let exchange = rc.exchange().map_err(|e| EngineError::Radio { field: e.field, message: e.message })?;
                let anchors = (0..rc.anchors.len())
                    .map(|a| {
                        let mut rng = stream_for(cfg.seed, cfg.run, ANCHOR_ENTITY_BASE + a as u64, "uwb_clock");
                        AnchorState { clock_ppm: rc.errors.draw_clock_offset_ppm(&mut rng), engaged: None }
                    })
                    .collect();
                Some(RadioState { cfg: rc.clone(), exchange, medium: Medium::default(), anchors, frames: 0 })
            }
        };
        let mut tags = 0u32;
        let dt_s = cfg.physics_tick_ns as f64 / 1e9;
        let mut physics = Physics::new(&world, dt_s);
        let mut states = Vec::with_capacity(robots.len());
        let mut infos: Vec<RobotInfo> = Vec::with_capacity(robots.len());
        let max_radius_m = robots.iter().map(|r| r.body.radius_m()).fold(0.0, f64::max);
        let mut starts = StartGrid::new(2.0 * max_radius_m);
        for (index, rc) in robots.into_iter().enumerate() {
            check_period(&format!("robots[{index}].odometry_period"), rc.odometry_period_ns)?;
            check_period(&format!("robots[{index}].control_period"), rc.control_period_ns)?;
            let radius_m = rc.body.radius_m();
            if !rc.start.is_finite() || !world.is_free(rc.start.position(), radius_m) {
                return Err(EngineError::StartBlocked {
                    index,
                    robot: rc.name.clone(),
                    x_m: rc.start.x_m,
                    y_m: rc.start.y_m,
                    radius_m,
                });
            }
            if let Some(j) = starts.insert(index, rc.start.position(), radius_m) {
                return Err(EngineError::StartOverlap { a: infos[j].name.clone(), b: rc.name.clone() });
            }
            physics.add_robot(&rc.start, radius_m);
            let entity = rc.noise_entity.unwrap_or(index as u64);
            let mut init_rng = stream_for(cfg.seed, cfg.run, entity, "initial_estimate");
            let err = sample_gaussian3(&rc.initial_covariance, &mut init_rng).ok_or_else(|| EngineError::Config {
                field: format!("robots[{index}].initial_covariance"),
                message: "must be symmetric positive semi-definite".into(),
            })?;
            let est0 = Pose::from_vector(&(rc.start.to_vector() + err));
            let estimators = rc
                .estimators
                .iter()
                .map(|s| Estimator::new(s, &est0, &rc.initial_covariance))
                .collect::<Result<Vec<Estimator>, _>>()
                .map_err(|e| EngineError::Config {
                    field: format!("robots[{index}].estimators"),
                    message: e.to_string(),
                })?;
            let labels: Vec<String> = estimators.iter().map(|e| e.label()).collect();
            let tag = match (&rc.tag, &cfg.radio) {
                (None, _) => None,
                (Some(_), None) => {
                    return Err(EngineError::Radio {
                        field: "anchors".into(),
                        message: format!(
                            "robot '{}' carries a UWB tag but the simulation has no radio system",
                            rc.name
                        ),
                    });
                }
                (Some(tc), Some(radio_cfg)) => {
                    tc.trigger.validate().map_err(|e| EngineError::Config {
                        field: format!("robots[{index}].tag.trigger.{}", e.field),
                        message: e.message,
                    })?;
                    // The trigger and the choice of anchors read the first estimator.
                    if rc.estimators.is_empty() {
                        return Err(EngineError::Config {
                            field: format!("robots[{index}].estimators"),
                            message: "a robot with a UWB tag needs at least one estimator (its trigger and \
                                      ranging rounds use the first)"
                                .into(),
                        });
                    }
                    let mut rng = stream_for(cfg.seed, cfg.run, entity, "uwb");
                    let clock_ppm = radio_cfg.errors.draw_clock_offset_ppm(&mut rng);
                    // Periodic schedules of different robots are not aligned either.
                    let schedule_phase: f64 = rng.random();
                    tags += 1;
                    Some(Box::new(TagState {
                        trigger: Trigger::with_phase(tc.trigger, schedule_phase),
                        slot: tags - 1,
                        round_jitter_ns: rc.odometry_period_ns,
                        clock_ppm,
                        rng,
                        last_reading: None,
                        requested: false,
                        round: None,
                        stats: TagStats::default(),
                        failures: 0,
                        quiet_until: SimTime::ZERO,
                    }))
                }
            };
            let camera = match &rc.camera {
                None => None,
                Some(cc) => {
                    cc.aruco.validate().map_err(|e| EngineError::Config {
                        field: format!("robots[{index}].camera.{}", e.field),
                        message: e.message,
                    })?;
                    if let Some(rgbd) = &cc.rgbd {
                        rgbd.validate().map_err(|e| EngineError::Config {
                            field: format!("robots[{index}].camera.rgbd.{}", e.field),
                            message: e.message,
                        })?;
                    }
                    Some(Box::new(CameraState {
                        cfg: cc.clone(),
                        rng: stream_for(cfg.seed, cfg.run, entity, "camera"),
                        visible: Vec::new(),
                        detected: None,
                    }))
                }
            };
            infos.push(RobotInfo {
                index,
                name: rc.name.clone(),
                body: rc.body.kind(),
                radius_m,
                // Built when a run begins and only for sinks that want them (see `run_until`):
                // at 10 000 robots keeping them costs ~110 MB and, measured, 20 % of the run
                // time through scattered heap blocks.
                planned_path: Vec::new(),
                estimators: labels.clone(),
            });
            states.push(RobotState {
                name: rc.name,
                body: rc.body,
                drive: rc.drive,
                samples: estimators
                    .iter()
                    .map(|e| EstimateSample { pose: e.pose(), covariance: e.covariance() })
                    .collect(),
                estimators,
                labels,
                odometry_rng: stream_for(cfg.seed, cfg.run, entity, "odometry"),
                last_odometry_pose: rc.start,
                last_odometry_time: SimTime::ZERO,
                odometry_period_ns: rc.odometry_period_ns,
                control_period_ns: rc.control_period_ns,
                command: Command { v_mps: 0.0, omega_radps: 0.0 },
                finished: false,
                just_finished: false,
                tag,
                camera,
            });
        }
        let has_cameras = states.iter().any(|r| r.camera.is_some());
        let mut sim = Self {
            contacts: vec![0; states.len()],
            cfg,
            world,
            physics,
            robots: states,
            infos,
            poses: Vec::new(),
            has_cameras,
            queue: EventQueue::new(),
            radio,
            now: SimTime::ZERO,
            events: 0,
            physics_ticks: 0,
            started: false,
            ended: false,
        };
        sim.physics.poses_into(&mut sim.poses);
        sim.schedule_initial();
        Ok(sim)
    }

    fn schedule_initial(&mut self) {
        // Robots sharing a period are processed by one event: with 10 000 robots that is a
        // handful of heap operations per tick instead of tens of thousands.
        let odo: BTreeSet<u64> = self.robots.iter().map(|r| r.odometry_period_ns).collect();
        let ctl: BTreeSet<u64> = self.robots.iter().map(|r| r.control_period_ns).collect();
        let q = &mut self.queue;
        q.push(SimTime(self.cfg.physics_tick_ns), Phase::Physics, Ev::Physics);
        for p in odo {
            q.push(SimTime(p), Phase::Sensor, Ev::Odometry { period_ns: p });
        }
        for p in ctl {
            q.push(SimTime::ZERO, Phase::Control, Ev::Control { period_ns: p });
        }
        q.push(SimTime::ZERO, Phase::Log, Ev::Log);
        q.push(SimTime(self.cfg.duration_ns), Phase::End, Ev::End);
    }

    /// The current simulated time.
    pub fn now(&self) -> SimTime {
        self.now
    }

    /// The world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Static facts about every robot (`planned_path` is empty here: it is computed for a
    /// sink's `begin_run` when the sink asks for it; see [`Simulation::planned_path`]).
    pub fn robot_infos(&self) -> &[RobotInfo] {
        &self.infos
    }

    /// The path robot `i`'s drive intends to follow (computed on each call).
    pub fn planned_path(&self, i: usize) -> Vec<[f64; 2]> {
        self.robots[i].drive.planned_path()
    }

    /// Ground-truth pose of robot `i`.
    pub fn true_pose(&self, i: usize) -> Pose {
        self.poses[i]
    }

    /// Current beliefs of robot `i`'s estimators, in [`RobotInfo::estimators`] order.
    pub fn estimates(&self, i: usize) -> Vec<EstimateSample> {
        self.robots[i]
            .estimators
            .iter()
            .map(|e| EstimateSample { pose: e.pose(), covariance: e.covariance() })
            .collect()
    }

    /// True once the run has ended.
    pub fn is_finished(&self) -> bool {
        self.ended
    }

    /// Runs to the end (duration, or every drive finished when so configured).
    pub fn run(&mut self, run_index: usize, sink: &mut dyn Sink) -> Result<RunReport, EngineError> {
        self.run_until(SimTime(u64::MAX), run_index, sink)
    }

    /// Processes every event up to and including `until` (or to the end of the run).
    pub fn run_until(
        &mut self,
        until: SimTime,
        run_index: usize,
        sink: &mut dyn Sink,
    ) -> Result<RunReport, EngineError> {
        if !self.started {
            self.started = true;
            if sink.wants_planned_paths() {
                let infos: Vec<RobotInfo> = self
                    .infos
                    .iter()
                    .zip(&self.robots)
                    .map(|(info, r)| RobotInfo { planned_path: r.drive.planned_path(), ..info.clone() })
                    .collect();
                sink.begin_run(run_index, &self.world, &infos);
            } else {
                sink.begin_run(run_index, &self.world, &self.infos);
            }
        }
        while !self.ended {
            match self.queue.peek_time() {
                Some(t) if t <= until => {}
                _ => break,
            }
            let Some((t, _phase, ev)) = self.queue.pop() else { break };
            self.now = t;
            self.events += 1;
            self.handle(ev, run_index, sink)?;
        }
        Ok(self.report())
    }

    fn report(&self) -> RunReport {
        RunReport {
            end_time: self.now,
            events: self.events,
            physics_ticks: self.physics_ticks,
            contacts: self.contacts.clone(),
        }
    }

    fn handle(&mut self, ev: Ev, run_index: usize, sink: &mut dyn Sink) -> Result<(), EngineError> {
        let t = self.now;
        match ev {
            Ev::Physics => {
                for (i, r) in self.robots.iter().enumerate() {
                    self.physics.command(i, r.command.v_mps, r.command.omega_radps);
                }
                let contacts = self.physics.step();
                self.physics_ticks += 1;
                if !self.physics.poses_into(&mut self.poses) {
                    return Err(EngineError::Physics { time: t });
                }
                for c in contacts {
                    self.contacts[c.robot] += 1;
                    sink.event(t, &SimEvent::Contact { robot: c.robot, other_robot: c.other_robot });
                }
                self.queue.push(t.plus_nanos(self.cfg.physics_tick_ns), Phase::Physics, Ev::Physics);
            }
            Ev::Odometry { period_ns } => {
                self.odometry(period_ns)?;
                if self.has_cameras {
                    self.report_detections(sink);
                }
                if self.radio.is_some() {
                    self.open_rounds(sink);
                }
                self.queue.push(t.plus_nanos(period_ns), Phase::Sensor, Ev::Odometry { period_ns });
            }
            Ev::Control { period_ns } => {
                let newly_finished = self.control(period_ns);
                for robot in newly_finished {
                    sink.event(t, &SimEvent::DriveFinished { robot });
                }
                if self.cfg.stop_when_drives_finish && self.robots.iter().all(|r| r.finished) {
                    self.log(sink);
                    self.end(run_index, sink);
                    return Ok(());
                }
                self.queue.push(t.plus_nanos(period_ns), Phase::Control, Ev::Control { period_ns });
            }
            Ev::Log => {
                self.log(sink);
                self.queue.push(t.plus_nanos(self.cfg.log_period_ns), Phase::Log, Ev::Log);
            }
            Ev::End => {
                // Phase::End sorts after Phase::Log: a sample due at the end time was taken.
                self.end(run_index, sink);
            }
            Ev::RoundStart { robot } | Ev::ExchangeStart { robot } => self.begin_exchange(robot, sink)?,
            Ev::CcaEnd { robot } => self.cca_end(robot),
            Ev::PollEnd { robot } => self.poll_end(robot),
            Ev::ResponseEnd { robot } => self.response_end(robot),
            Ev::FinalEnd { robot } => self.final_end(robot),
            Ev::ExchangeDone { robot } => self.exchange_done(robot, sink)?,
        }
        Ok(())
    }

    fn end(&mut self, run_index: usize, sink: &mut dyn Sink) {
        self.ended = true;
        sink.end_run(run_index, self.now);
    }

    fn log(&mut self, sink: &mut dyn Sink) {
        let t = self.now;
        for (i, r) in self.robots.iter_mut().enumerate() {
            for (s, e) in r.samples.iter_mut().zip(&r.estimators) {
                s.pose = e.pose();
                s.covariance = e.covariance();
            }
            let sample = RobotSample {
                robot: i,
                true_pose: self.poses[i],
                estimates: &r.samples,
                command_v_mps: r.command.v_mps,
                command_omega_radps: r.command.omega_radps,
            };
            sink.sample(t, &sample);
        }
    }

    /// Encoder samples for every robot with this period: the true motion since the last
    /// sample, read through the noisy encoder model, predicts every estimator.
    fn odometry(&mut self, period_ns: u64) -> Result<(), EngineError> {
        let t = self.now;
        let poses = &self.poses;
        let world: &World = &self.world;
        let work = |chunk: &mut [RobotState], offset: usize| -> Option<(usize, String, EstimatorError)> {
            for (k, r) in chunk.iter_mut().enumerate() {
                if r.odometry_period_ns != period_ns {
                    continue;
                }
                let reading = if r.last_odometry_time == t && t != SimTime::ZERO {
                    // A ranging fusion at this very instant already took this encoder sample
                    // (a second one would span zero time); the trigger reuses the last
                    // full-period reading.
                    match r.tag.as_ref().and_then(|tag| tag.last_reading) {
                        Some(reading) => reading,
                        None => continue,
                    }
                } else {
                    match r.odometry_step(poses[offset + k], t) {
                        Ok(reading) => reading,
                        Err((label, err)) => return Some((offset + k, label, err)),
                    }
                };
                if r.camera.is_some()
                    && let Err((label, err)) = r.look(world, &poses[offset + k])
                {
                    return Some((offset + k, label, err));
                }
                if let Some(tag) = r.tag.as_deref_mut() {
                    let (pose0, cov0) = (r.estimators[0].pose(), r.estimators[0].covariance());
                    let decision = tag.trigger.decide(t.0, &r.body, &pose0, &cov0, &reading);
                    tag.last_reading = Some(reading);
                    // A request while a round is still running is dropped: that round's ranges
                    // are the measurement the trigger asks for.
                    if decision.request && tag.round.is_none() && t >= tag.quiet_until {
                        tag.requested = true;
                    }
                }
            }
            None
        };
        let failure = for_each_chunk(&mut self.robots, self.cfg.threads, MIN_ROBOTS_PER_THREAD_ODOMETRY, work);
        if let Some((i, estimator, source)) = failure {
            return Err(EngineError::Estimator { robot: self.robots[i].name.clone(), estimator, time: t, source });
        }
        Ok(())
    }

    /// Drive controllers for every robot with this period (split over threads like the
    /// encoder samples). Returns robots whose drive just finished.
    fn control(&mut self, period_ns: u64) -> Vec<usize> {
        let t_s = self.now.as_secs_f64();
        let poses = &self.poses;
        let work = |chunk: &mut [RobotState], offset: usize| -> Option<()> {
            for (k, r) in chunk.iter_mut().enumerate() {
                if r.control_period_ns != period_ns {
                    continue;
                }
                r.command = r.drive.command(t_s, &poses[offset + k]);
                r.just_finished = !r.finished && r.drive.is_finished(t_s);
                r.finished |= r.just_finished;
            }
            None
        };
        for_each_chunk(&mut self.robots, self.cfg.threads, MIN_ROBOTS_PER_THREAD_CONTROL, work);
        let mut finished = Vec::new();
        for (i, r) in self.robots.iter_mut().enumerate() {
            if std::mem::take(&mut r.just_finished) {
                finished.push(i);
            }
        }
        finished
    }
}

impl RobotState {
    /// One encoder sample at `t` with the body at `pose`: the true motion since the last
    /// sample read through the noisy encoder model predicts every estimator. Returns the
    /// reading, or the label of the estimator that failed.
    fn odometry_step(&mut self, pose: Pose, t: SimTime) -> Result<OdometryInput, (String, EstimatorError)> {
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
}

impl RobotState {
    /// The cameras at this encoder sample, with the body truly at `truth`: a landmark in view
    /// that is not missed gives a pose fix (every estimator; the NBE resets to it), then the
    /// wall faces in the RGB-D camera's view are fused by the Bayesian estimators.
    fn look(&mut self, world: &World, truth: &Pose) -> Result<(), (String, EstimatorError)> {
        let Some(cam) = self.camera.as_deref_mut() else { return Ok(()) };
        cam.cfg.aruco.visible(world, &cam.cfg.landmarks, truth, &mut cam.visible);
        // Each landmark in view is detected independently; one detection gives the fix.
        let mut fix = None;
        for &l in &cam.visible {
            if let Some(z) = cam.cfg.aruco.detect(truth, &mut cam.rng) {
                fix = Some((l, z));
                break;
            }
        }
        if let Some((landmark, z)) = fix {
            let before: Vec<EstimateSample> =
                self.estimators.iter().map(|e| EstimateSample { pose: e.pose(), covariance: e.covariance() }).collect();
            let model = cam.cfg.aruco.model();
            for (e, label) in self.estimators.iter_mut().zip(&self.labels) {
                e.update(&model, &z).map_err(|err| (label.clone(), err))?;
            }
            cam.detected = Some((landmark, before));
        }
        if let Some(rgbd) = &cam.cfg.rgbd {
            let walls = rgbd.visible_walls(world, truth);
            if !walls.is_empty() {
                let model = rgbd.model(&walls);
                let z = rgbd.measure(&walls, truth, &mut cam.rng);
                for (e, label) in self.estimators.iter_mut().zip(&self.labels) {
                    e.update(&model, &z).map_err(|err| (label.clone(), err))?;
                }
            }
        }
        Ok(())
    }
}

/// The UWB side of the event loop: ranging rounds, exchanges, frames on the medium.
impl Simulation {
    /// Reports the landmark detections of the last encoder pass (made in parallel, reported
    /// in robot order).
    fn report_detections(&mut self, sink: &mut dyn Sink) {
        let t = self.now;
        for (i, r) in self.robots.iter_mut().enumerate() {
            if let Some((landmark, before)) = r.camera.as_deref_mut().and_then(|c| c.detected.take()) {
                sink.event(t, &SimEvent::LandmarkDetected { robot: i, landmark, truth: self.poses[i], before });
            }
        }
    }

    /// Opens a round for every tag whose trigger asked at this encoder sample.
    fn open_rounds(&mut self, sink: &mut dyn Sink) {
        let t = self.now;
        let Some(radio) = &self.radio else { return };
        let cfg = &radio.cfg;
        for (i, r) in self.robots.iter_mut().enumerate() {
            let Some(tag) = r.tag.as_deref_mut() else { continue };
            if !std::mem::take(&mut tag.requested) {
                continue;
            }
            // The tag asks the anchors it believes in range (from its own estimate), one at a time.
            let est = r.estimators[0].pose().position();
            let targets: Vec<usize> =
                (0..cfg.anchors.len()).filter(|&a| dist(cfg.anchors[a], est) <= cfg.range_max_m).collect();
            tag.stats.rounds += 1;
            tag.round = Some(Round {
                requested: t,
                targets,
                next: 0,
                ranges: Vec::new(),
                busy_count: 0,
                backoff_exp: 0,
                flight: None,
            });
            sink.event(t, &SimEvent::RangingRequested { robot: i });
            // TDMA slots are laid out by the infrastructure; the other schemes start when the
            // tag's own (unsynchronised) clock gets to it.
            let delay = match cfg.access {
                Access::Tdma { .. } => 0,
                Access::Aloha | Access::Csma { .. } => tag.rng.random_range(0..tag.round_jitter_ns),
            };
            self.queue.push(t.plus_nanos(delay), Phase::Sensor, Ev::RoundStart { robot: i });
        }
    }

    fn tag_mut(&mut self, robot: usize) -> &mut TagState {
        tag_of(&mut self.robots, robot)
    }

    /// Starts the next exchange of the robot's round (or finishes the round), subject to the
    /// access scheme.
    fn begin_exchange(&mut self, robot: usize, sink: &mut dyn Sink) -> Result<(), EngineError> {
        let t = self.now.0;
        let Some(radio) = &self.radio else { return Ok(()) };
        let access = radio.cfg.access.clone();
        let duration_ns = radio.exchange.duration_ns;
        let tag = self.tag_mut(robot);
        let Some(round) = tag.round.as_mut() else { return Ok(()) };
        if round.next >= round.targets.len() {
            return self.finish_round(robot, sink);
        }
        match access {
            Access::Aloha => self.transmit_poll(robot),
            Access::Csma { cca_ns, min_be, .. } => {
                if round.flight.is_none() && round.busy_count == 0 {
                    round.backoff_exp = min_be;
                }
                tag.stats.rx_ns += cca_ns;
                self.queue.push(SimTime(t + cca_ns), Phase::Sensor, Ev::CcaEnd { robot });
            }
            Access::Tdma { slot_ns, slots } => {
                let frame_ns = slot_ns.saturating_mul(slots as u64);
                let own = (tag.slot % slots) as u64 * slot_ns;
                let cycle = t / frame_ns * frame_ns;
                let slot_start = cycle + own;
                if t >= slot_start && t + duration_ns <= slot_start + slot_ns {
                    self.transmit_poll(robot);
                } else {
                    let next = if t < slot_start { slot_start } else { slot_start + frame_ns };
                    self.queue.push(SimTime(next), Phase::Sensor, Ev::ExchangeStart { robot });
                }
            }
        }
        Ok(())
    }

    /// End of a CSMA channel assessment: send, back off, or give up this exchange.
    fn cca_end(&mut self, robot: usize) {
        let t = self.now.0;
        let Some(radio) = &self.radio else { return };
        let Access::Csma { cca_ns, backoff_unit_ns, max_be, max_backoffs, .. } = radio.cfg.access else {
            return;
        };
        let busy =
            radio.medium.busy(Device::Tag(robot), self.poses[robot].position(), t - cca_ns, t, radio.cfg.range_max_m);
        if !busy {
            if let Some(round) = self.tag_mut(robot).round.as_mut() {
                round.busy_count = 0;
            }
            self.transmit_poll(robot);
            return;
        }
        let tag = self.tag_mut(robot);
        let Some(round) = tag.round.as_mut() else { return };
        round.busy_count += 1;
        if round.busy_count > max_backoffs {
            round.busy_count = 0;
            tag.stats.exchanges += 1;
            tag.stats.access_failures += 1;
            self.queue.push(SimTime(t), Phase::Sensor, Ev::ExchangeDone { robot });
            return;
        }
        let window = 1u64 << round.backoff_exp;
        round.backoff_exp = (round.backoff_exp + 1).min(max_be);
        let units = tag.rng.random_range(0..window);
        self.queue.push(
            SimTime(t.saturating_add(units.saturating_mul(backoff_unit_ns))),
            Phase::Sensor,
            Ev::ExchangeStart { robot },
        );
    }

    /// The tag sends the poll of its next exchange now.
    fn transmit_poll(&mut self, robot: usize) {
        let t = self.now.0;
        let pos = self.poses[robot].position();
        let Some(radio) = self.radio.as_mut() else { return };
        let poll_ns = radio.exchange.frames[0].airtime_ns;
        let poll = Frame { tx: Device::Tag(robot), tx_pos: pos, start_ns: t, end_ns: t + poll_ns };
        let tag = tag_of(&mut self.robots, robot);
        let Some(round) = tag.round.as_mut() else { return };
        radio.tag_sends(&mut tag.stats, poll);
        let anchor = round.targets[round.next];
        round.flight = Some(InFlight { anchor, poll, response: None, last: None });
        tag.stats.exchanges += 1;
        self.queue.push(SimTime(poll.end_ns), Phase::Sensor, Ev::PollEnd { robot });
    }

    fn count_loss(stats: &mut TagStats, loss: Loss) {
        match loss {
            Loss::Collision => stats.frames_collided += 1,
            Loss::Range | Loss::HalfDuplex => stats.frames_out_of_range += 1,
        }
    }

    /// The poll has ended: the anchor answers if it decoded it and is free.
    fn poll_end(&mut self, robot: usize) {
        let t = self.now.0;
        let Some(radio) = self.radio.as_mut() else { return };
        radio.prune(t);
        let resp = radio.exchange.frames[1].clone();
        let tag = tag_of(&mut self.robots, robot);
        let Some(flight) = tag.round.as_mut().and_then(|r| r.flight.as_mut()) else { return };
        let a = flight.anchor;
        let resp_start = flight.poll.start_ns + resp.start_offset_ns;
        let resp_end = resp_start + resp.airtime_ns;
        // The tag listens until the answer has ended (or would have: its timeout).
        tag.stats.rx_ns += resp_end - t;
        match radio.medium.receive(&flight.poll, Device::Anchor(a), radio.cfg.anchors[a], &radio.cfg) {
            Ok(()) if radio.anchors[a].engaged.is_none() => {
                radio.anchors[a].engaged = Some(robot);
                let frame = Frame {
                    tx: Device::Anchor(a),
                    tx_pos: radio.cfg.anchors[a],
                    start_ns: resp_start,
                    end_ns: resp_end,
                };
                radio.medium.transmit(frame);
                radio.frames += 1;
                flight.response = Some(frame);
                self.queue.push(SimTime(resp_end), Phase::Sensor, Ev::ResponseEnd { robot });
            }
            Ok(()) => {
                tag.stats.anchor_busy += 1;
                self.queue.push(SimTime(resp_end), Phase::Sensor, Ev::ExchangeDone { robot });
            }
            Err(loss) => {
                Self::count_loss(&mut tag.stats, loss);
                self.queue.push(SimTime(resp_end), Phase::Sensor, Ev::ExchangeDone { robot });
            }
        }
    }

    /// The response has ended: SS-TWR has its range; DS-TWR sends the final.
    fn response_end(&mut self, robot: usize) {
        let t = self.now.0;
        let pos = self.poses[robot].position();
        let Some(radio) = self.radio.as_mut() else { return };
        radio.prune(t);
        let tag = tag_of(&mut self.robots, robot);
        let Some(round) = tag.round.as_mut() else { return };
        let Some(flight) = round.flight.as_mut() else { return };
        let Some(response) = flight.response else { return };
        let a = flight.anchor;
        match radio.medium.receive(&response, Device::Tag(robot), pos, &radio.cfg) {
            Ok(()) => match radio.cfg.twr {
                TwrScheme::SsTwr => {
                    let range = measure_range(&self.world, radio, a, pos, tag.clock_ppm, &mut tag.rng);
                    round.ranges.push((a, range));
                    tag.stats.ranges += 1;
                    radio.anchors[a].engaged = None;
                    self.queue.push(SimTime(t), Phase::Sensor, Ev::ExchangeDone { robot });
                }
                TwrScheme::DsTwr => {
                    let fin = radio.exchange.frames[2].clone();
                    let start = flight.poll.start_ns + fin.start_offset_ns;
                    let frame =
                        Frame { tx: Device::Tag(robot), tx_pos: pos, start_ns: start, end_ns: start + fin.airtime_ns };
                    radio.tag_sends(&mut tag.stats, frame);
                    flight.last = Some(frame);
                    self.queue.push(SimTime(frame.end_ns), Phase::Sensor, Ev::FinalEnd { robot });
                }
            },
            Err(loss) => {
                Self::count_loss(&mut tag.stats, loss);
                radio.anchors[a].engaged = None;
                self.queue.push(SimTime(t), Phase::Sensor, Ev::ExchangeDone { robot });
            }
        }
    }

    /// The DS-TWR final has ended: the anchor computes the range (delivered to the tag over
    /// the infrastructure's backhaul, not as another UWB frame).
    fn final_end(&mut self, robot: usize) {
        let t = self.now.0;
        let pos = self.poses[robot].position();
        let Some(radio) = self.radio.as_mut() else { return };
        radio.prune(t);
        let tag = tag_of(&mut self.robots, robot);
        let Some(round) = tag.round.as_mut() else { return };
        let Some(flight) = round.flight.as_ref() else { return };
        let Some(last) = flight.last else { return };
        let a = flight.anchor;
        match radio.medium.receive(&last, Device::Anchor(a), radio.cfg.anchors[a], &radio.cfg) {
            Ok(()) => {
                let range = measure_range(&self.world, radio, a, pos, tag.clock_ppm, &mut tag.rng);
                round.ranges.push((a, range));
                tag.stats.ranges += 1;
            }
            Err(loss) => Self::count_loss(&mut tag.stats, loss),
        }
        radio.anchors[a].engaged = None;
        self.queue.push(SimTime(t), Phase::Sensor, Ev::ExchangeDone { robot });
    }

    /// An exchange is over: report it and go on with the round.
    fn exchange_done(&mut self, robot: usize, sink: &mut dyn Sink) -> Result<(), EngineError> {
        let t = self.now;
        let pos = self.poses[robot].position();
        let Some(radio) = &self.radio else { return Ok(()) };
        let anchors = &radio.cfg.anchors;
        let tag = tag_of(&mut self.robots, robot);
        let Some(round) = tag.round.as_mut() else { return Ok(()) };
        if let Some(a) = round.targets.get(round.next).copied() {
            let range_m = round.ranges.last().filter(|(ra, _)| *ra == a).map(|(_, r)| *r);
            sink.event(
                t,
                &SimEvent::Ranging { robot, anchor: a, anchor_position: anchors[a], tag_position: pos, range_m },
            );
        }
        round.flight = None;
        round.next += 1;
        self.begin_exchange(robot, sink)
    }

    /// Every anchor of the round was asked: fuse the ranges that arrived. The estimators are
    /// first brought to this instant with an encoder sample (as a tag timestamps its ranges
    /// and the filter propagates to them), so the ranges are compared with the estimate of
    /// the same time.
    fn finish_round(&mut self, robot: usize, sink: &mut dyn Sink) -> Result<(), EngineError> {
        let t = self.now;
        let pose = self.poses[robot];
        let Some(radio) = &self.radio else { return Ok(()) };
        let cfg = radio.cfg.clone();
        let r = &mut self.robots[robot];
        let Some(round) = r.tag.as_deref_mut().and_then(|tag| tag.round.take()) else { return Ok(()) };
        if let (Some(base_ns), Some(tag)) = (cfg.retry_backoff_ns, r.tag.as_deref_mut()) {
            // Binary exponential backoff after rounds that got nothing: without it, a
            // covariance trigger asks again at every encoder sample while the channel is
            // congested, and the retries congest it further (uwb_fleet).
            if round.ranges.is_empty() {
                tag.failures = (tag.failures + 1).min(10);
                let window = base_ns.saturating_mul(1u64 << tag.failures);
                tag.quiet_until = t.plus_nanos(tag.rng.random_range(0..window.max(1)));
            } else {
                tag.failures = 0;
            }
        }
        if round.ranges.is_empty() {
            sink.event(
                t,
                &SimEvent::RangingDone {
                    robot,
                    requested: round.requested,
                    asked: round.targets.len(),
                    ranges: 0,
                    truth: pose,
                    before: Vec::new(),
                },
            );
            return Ok(());
        }
        if t > r.last_odometry_time {
            r.odometry_step(pose, t).map_err(|(estimator, source)| EngineError::Estimator {
                robot: r.name.clone(),
                estimator,
                time: t,
                source,
            })?;
        }
        let before: Vec<EstimateSample> =
            r.estimators.iter().map(|e| EstimateSample { pose: e.pose(), covariance: e.covariance() }).collect();
        let model = RangeToPoints {
            points: round.ranges.iter().map(|(a, _)| cfg.anchors[*a]).collect(),
            variances_m2: vec![cfg.errors.variance_m2; round.ranges.len()],
        };
        let z = DVector::from_iterator(round.ranges.len(), round.ranges.iter().map(|(_, d)| *d));
        for (e, label) in r.estimators.iter_mut().zip(&r.labels) {
            e.update(&model, &z).map_err(|source| EngineError::Estimator {
                robot: r.name.clone(),
                estimator: label.clone(),
                time: t,
                source,
            })?;
        }
        if let Some(tag) = r.tag.as_deref_mut() {
            tag.stats.rounds_with_ranges += 1;
        }
        sink.event(
            t,
            &SimEvent::RangingDone {
                robot,
                requested: round.requested,
                asked: round.targets.len(),
                ranges: round.ranges.len(),
                truth: pose,
                before,
            },
        );
        Ok(())
    }

    /// The radio statistics so far (`None` without a radio system).
    pub fn radio_report(&self) -> Option<RadioReport> {
        let radio = self.radio.as_ref()?;
        Some(RadioReport {
            config: radio.cfg.clone(),
            tags: self.robots.iter().map(|r| r.tag.as_ref().map(|t| t.stats.clone())).collect(),
            busy_ns: radio.medium.busy_ns(self.now.0),
            frames: radio.frames,
        })
    }
}

/// The tag of robot `robot`: radio events are only scheduled for robots that carry one.
fn tag_of(robots: &mut [RobotState], robot: usize) -> &mut TagState {
    robots[robot].tag.as_deref_mut().expect("radio event for a robot without a tag")
}

impl RadioState {
    /// A tag puts `frame` on the channel: the medium holds it, and its airtime counts on the
    /// tag's transmitter.
    fn tag_sends(&mut self, stats: &mut TagStats, frame: Frame) {
        self.medium.transmit(frame);
        self.frames += 1;
        stats.frames_sent += 1;
        stats.tx_ns += frame.end_ns - frame.start_ns;
    }
}

/// The range a completed exchange with anchor `a` measures for a tag at `pos`: the radio's
/// error model (noise, clock drift of the scheme, NLOS bias when a solid blocks the ray).
fn measure_range(
    world: &World,
    radio: &RadioState,
    a: usize,
    pos: [f64; 2],
    tag_ppm: f64,
    rng: &mut ChaCha8Rng,
) -> f64 {
    let anchor = radio.cfg.anchors[a];
    radio.cfg.errors.sample(
        radio.cfg.twr,
        radio.cfg.reply_delay_ns,
        tag_ppm,
        radio.anchors[a].clock_ppm,
        dist(anchor, pos),
        world.line_of_sight(anchor, pos),
        rng,
    )
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Spawning the scoped threads of one dispatch costs 0.1-0.6 ms here (measured), so a thread
/// must get at least ~2 ms of work: ~0.85 us per robot for an encoder sample with a UKF
/// predict, ~0.15 us per robot for a controller tick.
const MIN_ROBOTS_PER_THREAD_ODOMETRY: usize = 2048;
const MIN_ROBOTS_PER_THREAD_CONTROL: usize = 4096;

/// Runs `work(chunk, offset)` over `threads` contiguous chunks of `items` (scoped threads)
/// and returns the failure of the lowest index, so the outcome does not depend on the
/// thread count.
fn for_each_chunk<T: Send, R: Send>(
    items: &mut [T],
    threads: usize,
    min_per_thread: usize,
    work: impl Fn(&mut [T], usize) -> Option<R> + Sync,
) -> Option<R> {
    let threads = threads.min(items.len() / min_per_thread.max(1)).max(1);
    if threads == 1 {
        return work(items, 0);
    }
    let chunk = items.len().div_ceil(threads);
    let work = &work;
    std::thread::scope(|s| {
        let handles: Vec<_> =
            items.chunks_mut(chunk).enumerate().map(|(c, slice)| s.spawn(move || work(slice, c * chunk))).collect();
        // Chunks are in index order, so the first failure found is the lowest index.
        let mut first = None;
        for h in handles {
            // A panic in a worker is a bug in the engine; re-raise it on this thread.
            let r = h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
            if first.is_none() {
                first = r;
            }
        }
        first
    })
}
