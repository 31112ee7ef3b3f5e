//! The simulation: robots in a rapier world, advanced by a deterministic event loop.

use crate::physics::Physics;
use crate::queue::{EventQueue, Phase};
use crate::rng::{ChaCha8Rng, stream_for};
use crate::telemetry::{EstimateSample, RobotInfo, RobotSample, SimEvent, Sink};
use crate::time::SimTime;
use locus_robots::drives::{Command, Drive};
use locus_robots::estimators::{Estimator, EstimatorError, EstimatorSpec};
use locus_robots::kinematics::Body;
use locus_worlds::{Pose, World};
use nalgebra::{Matrix3, Vector3};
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
}

#[derive(Clone, Copy, Debug)]
enum Ev {
    Physics,
    Odometry { period_ns: u64 },
    Control { period_ns: u64 },
    Log,
    End,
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
            });
        }
        let mut sim = Self {
            contacts: vec![0; states.len()],
            cfg,
            world,
            physics,
            robots: states,
            infos,
            poses: Vec::new(),
            queue: EventQueue::new(),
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
        let work = |chunk: &mut [RobotState], offset: usize| -> Option<(usize, String, EstimatorError)> {
            for (k, r) in chunk.iter_mut().enumerate() {
                if r.odometry_period_ns != period_ns {
                    continue;
                }
                let pose = poses[offset + k];
                let dt_s = (t.0 - r.last_odometry_time.0) as f64 / 1e9;
                let truth = r.body.true_input(&r.last_odometry_pose, &pose, dt_s);
                let reading = r.body.sample_reading(&truth, &mut r.odometry_rng);
                for (e, label) in r.estimators.iter_mut().zip(&r.labels) {
                    if let Err(err) = e.predict(&r.body, &reading) {
                        return Some((offset + k, label.clone(), err));
                    }
                }
                r.last_odometry_pose = pose;
                r.last_odometry_time = t;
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
