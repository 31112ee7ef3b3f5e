//! The core event loop: time, the queue, physics, the odometry clock, control, logging, and
//! routing to the [`crate::process`]es. Everything a sensor or radio does lives in its
//! process; the core only calls their hooks at each encoder sample and hands them their own
//! events.
//!
//! Robots sharing a rate are processed by one event, and their per-robot work runs in chunked
//! parallel passes ([`parallel`]) whose outcome does not depend on the thread count.

pub mod config;
pub(crate) mod parallel;
pub mod robot;
mod start;
#[cfg(test)]
mod tests;

use crate::faults::{FaultKind, FaultReport};
use crate::physics::Physics;
use crate::process::uwb::RadioReport;
use crate::process::{CoreRefs, EncoderPass, ProcessEvent, Processes, RobotSetup};
use crate::queue::{EventQueue, Phase};
use crate::rng::stream_for;
use crate::telemetry::{EventKind, EventMask, Interests, RobotInfo, RobotSample, SimEvent, Sink};
use crate::time::SimTime;
use config::{EngineError, RobotConfig, RunReport, SimConfig, SimulationBuilder};
use locus_robots::Drive;
use locus_robots::drives::ControlInput;
use locus_worlds::{Pose, World};
use parallel::{MIN_ROBOTS_PER_THREAD_CONTROL, MIN_ROBOTS_PER_THREAD_ODOMETRY, alongside, for_each_chunk};
use robot::{EstimatorFailure, RobotCore, RobotParts};
use start::{StartGrid, sample_gaussian3};
use std::collections::BTreeSet;
use std::sync::Arc;

/// Robots below which a run does not defer its predicts beside the physics step (see
/// [`Simulation::may_defer_predicts`]): the dispatch costs ~10-50 us a tick, against ~0.4 us
/// of predicts and ~0.4 us of physics per robot.
const MIN_ROBOTS_DEFERRED_PREDICTS: usize = 256;

/// Runs the pending predicts of a chunk of robots (`offset` the first one's index); the
/// failure of the lowest index, with its sample time.
fn run_pending_predicts(chunk: &mut [RobotCore], offset: usize) -> Option<(usize, SimTime, EstimatorFailure)> {
    for (k, r) in chunk.iter_mut().enumerate() {
        if let Err((t, f)) = r.run_pending_predict() {
            return Some((offset + k, t, f));
        }
    }
    None
}

/// The events of the core queue: the core's own, and each process's wrapped.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Ev {
    Physics,
    Odometry {
        period_ns: u64,
    },
    Control {
        period_ns: u64,
    },
    Log,
    End,
    Process(ProcessEvent),
    /// Fault `index` starts (or ends): scheduled only for sinks that want fault events.
    Fault {
        index: usize,
        started: bool,
    },
}

/// A simulation of robots in one world for one Monte Carlo run.
pub struct Simulation {
    cfg: SimConfig,
    world: Arc<World>,
    physics: Physics,
    robots: Vec<RobotCore>,
    infos: Vec<RobotInfo>,
    /// Ground truth of every robot after the last physics step (one buffer, refreshed per
    /// step, instead of a copy per sensor and control event).
    poses: Vec<Pose>,
    queue: EventQueue<Ev>,
    processes: Processes,
    /// The run's sink's interests, asked when the run begins.
    interests: Interests,
    /// The sink wants numerics events (robots collect them during their passes).
    report_numerics: bool,
    now: SimTime,
    events: u64,
    physics_ticks: u64,
    contacts: Vec<u64>,
    /// Per robot: the collision-stop faults that concern it.
    stops: Vec<Vec<usize>>,
    /// The encoder samples leave their estimator predicts to run beside the next physics
    /// step (decided when the run begins; see [`Simulation::may_defer_predicts`]).
    defer_predicts: bool,
    /// Some robots' predicts are pending (see [`Simulation::flush_predicts`]).
    predicts_pending: bool,
    started: bool,
    ended: bool,
}

/// An estimator failure of robot `r` at `t` as the engine reports it.
pub(crate) fn estimator_error(r: &RobotCore, t: SimTime, (estimator, source): EstimatorFailure) -> EngineError {
    EngineError::Estimator { robot: r.name.clone(), estimator, time: t, source }
}

pub(crate) fn check_period(field: &str, ns: u64) -> Result<(), EngineError> {
    if ns == 0 {
        return Err(EngineError::Config { field: field.into(), message: "must be a positive period".into() });
    }
    Ok(())
}

impl Simulation {
    /// A builder with default settings (10 ms physics, 100 ms telemetry, 60 s).
    pub fn builder(world: Arc<World>) -> SimulationBuilder {
        SimulationBuilder::new(world)
    }

    /// Builds a simulation of `robots` in `world`.
    pub fn new(world: Arc<World>, robots: Vec<RobotConfig>, cfg: SimConfig) -> Result<Self, EngineError> {
        check_period("physics_tick", cfg.physics_tick_ns)?;
        check_period("log_period", cfg.log_period_ns)?;
        if cfg.threads == 0 {
            return Err(EngineError::Config { field: "threads".into(), message: "must be at least 1".into() });
        }
        let anchors = cfg.radio.as_ref().map_or(0, |r| r.anchors.len());
        cfg.faults
            .validate(robots.len(), anchors)
            .map_err(|(field, message)| EngineError::Config { field, message })?;
        let dt_s = cfg.physics_tick_ns as f64 / 1e9;
        let mut physics = Physics::new(world.clone(), dt_s);
        physics.set_threads(cfg.threads);
        let mut cores = Vec::with_capacity(robots.len());
        let mut infos: Vec<RobotInfo> = Vec::with_capacity(robots.len());
        let max_radius_m = robots.iter().map(|r| r.body.radius_m()).fold(0.0, f64::max);
        let mut starts = StartGrid::new(2.0 * max_radius_m);
        for (index, rc) in robots.iter().enumerate() {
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
                return Err(EngineError::StartOverlap { index, a: infos[j].name.clone(), b: rc.name.clone() });
            }
            // Every drive is planned within its body's turn limits here, whoever built it.
            let turn = rc.body.turn_limits();
            turn.validate().map_err(|e| EngineError::Config {
                field: format!("robots[{index}].body.{}", e.field),
                message: e.message.clone(),
            })?;
            let mut drive = rc.drive.clone();
            drive
                .plan_within(&turn)
                .map_err(|e| EngineError::Config { field: format!("robots[{index}].drive"), message: e.to_string() })?;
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
                .map(|s| locus_robots::Estimator::new(s, &est0, &rc.initial_covariance))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| EngineError::Config {
                    field: format!("robots[{index}].estimators"),
                    message: e.to_string(),
                })?;
            let core = RobotCore::new(RobotParts {
                name: rc.name.clone(),
                body: rc.body.clone(),
                drive,
                estimators,
                odometry_rng: stream_for(cfg.seed, cfg.run, entity, "odometry"),
                control_rng: stream_for(cfg.seed, cfg.run, entity, "control"),
                start: rc.start,
                odometry_period_ns: rc.odometry_period_ns,
                control_period_ns: rc.control_period_ns,
                index,
                faults: cfg.faults.clone(),
            });
            infos.push(RobotInfo {
                index,
                name: rc.name.clone(),
                body: rc.body.kind(),
                radius_m,
                // Built when a run begins and only for sinks that want them (see `run_until`):
                // at 10 000 robots keeping them costs ~110 MB and, measured, 20 % of the run
                // time through scattered heap blocks.
                planned_path: Vec::new(),
                estimators: core.labels().to_vec(),
            });
            cores.push(core);
        }
        // The bodies go in only now, one after another: their small heap blocks (rapier's
        // per-body collider lists) then lie together instead of between each robot's other
        // allocations, and the physics passes that walk every body every tick miss the cache
        // less (measured; the bodies, handles and results are the same).
        for rc in &robots {
            physics.add_robot(&rc.start, rc.body.radius_m());
        }
        let setups: Vec<RobotSetup<'_>> = robots
            .iter()
            .enumerate()
            .map(|(index, config)| RobotSetup { index, entity: config.noise_entity.unwrap_or(index as u64), config })
            .collect();
        let processes = Processes::new(&cfg, &setups)?;
        let stops = (0..cores.len())
            .map(|i| {
                (cfg.faults.faults.iter().enumerate())
                    .filter(|(_, f)| matches!(f.kind, FaultKind::CollisionStop) && f.concerns(i))
                    .map(|(k, _)| k)
                    .collect()
            })
            .collect();
        let mut sim = Self {
            stops,
            contacts: vec![0; cores.len()],
            cfg,
            world,
            physics,
            robots: cores,
            infos,
            poses: Vec::new(),
            queue: EventQueue::new(),
            processes,
            interests: Interests::NONE,
            report_numerics: false,
            now: SimTime::ZERO,
            events: 0,
            physics_ticks: 0,
            defer_predicts: false,
            predicts_pending: false,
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
    pub fn estimates(&self, i: usize) -> Vec<crate::EstimateSample> {
        self.robots[i].snapshot()
    }

    /// True once the run has ended.
    pub fn is_finished(&self) -> bool {
        self.ended
    }

    /// The radio statistics so far (`None` without a radio system).
    pub fn radio_report(&self) -> Option<RadioReport> {
        self.processes.uwb.as_ref().map(|u| u.report(self.now))
    }

    /// Every robot's RFID reader statistics so far (`None` when no robot has a reader; a
    /// `None` entry for a robot without one).
    pub fn rfid_report(&self) -> Option<Vec<Option<crate::process::rfid::ReaderStats>>> {
        self.processes.rfid.as_ref().map(|p| p.report())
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
            self.interests = sink.interests();
            // Numerics events are collected in the (parallel) per-robot passes and sent after
            // them, only when a sink wants them.
            let numerics = EventMask::COVARIANCE_REPAIRED.union(EventMask::ESTIMATOR_STEP_REJECTED);
            self.report_numerics = self.interests.events.intersects(numerics);
            for r in &mut self.robots {
                r.report_numerics = self.report_numerics;
            }
            self.defer_predicts = self.may_defer_predicts();
            // Fault boundaries are telemetry only (each fault checks its window where it
            // acts), so they are queued only for a sink that wants them.
            if self.interests.wants(EventMask::FAULT_STARTED.union(EventMask::FAULT_ENDED)) {
                for (index, f) in self.cfg.faults.faults.iter().enumerate() {
                    self.queue.push(SimTime(f.window.from_ns), Phase::Sensor, Ev::Fault { index, started: true });
                    if f.window.to_ns <= self.cfg.duration_ns {
                        self.queue.push(SimTime(f.window.to_ns), Phase::Sensor, Ev::Fault { index, started: false });
                    }
                }
            }
            if self.interests.planned_paths {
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
        // Whoever looks at the simulation next sees every estimator at `now`.
        self.flush_predicts()?;
        Ok(self.report())
    }

    /// Whether the encoder samples may leave their estimator predicts to run on the workers
    /// beside the next physics step: the predicts depend only on the readings, the step only
    /// on the commands, so both give the same bits in either order. That needs a second
    /// thread, enough robots to pay for it, and nothing that reads an estimator between a
    /// sample and the next step other than the points that flush the predicts first (the
    /// log, a drive finishing, the end): no processes (their fusions and triggers read the
    /// estimators at the sample), no faults, no numerics events (sent at the sample), and
    /// no authority drive (its controller reads the first estimator).
    fn may_defer_predicts(&self) -> bool {
        let p = &self.processes;
        self.cfg.threads >= 2
            && self.robots.len() >= MIN_ROBOTS_DEFERRED_PREDICTS
            && p.camera.is_none()
            && p.uwb.is_none()
            && p.rfid.is_none()
            && self.cfg.faults.faults.is_empty()
            && !self.report_numerics
            && self.robots.iter().all(|r| !matches!(r.drive, Drive::Authority(_)))
    }

    /// Runs every pending estimator predict (in parallel chunks); a failure is reported for
    /// the lowest robot index at the time of its sample, as the encoder pass reports it.
    fn flush_predicts(&mut self) -> Result<(), EngineError> {
        if !std::mem::take(&mut self.predicts_pending) {
            return Ok(());
        }
        match for_each_chunk(&mut self.robots, self.cfg.threads, MIN_ROBOTS_PER_THREAD_ODOMETRY, run_pending_predicts) {
            Some((i, t, f)) => Err(estimator_error(&self.robots[i], t, f)),
            None => Ok(()),
        }
    }

    fn report(&self) -> RunReport {
        RunReport {
            end_time: self.now,
            events: self.events,
            physics_ticks: self.physics_ticks,
            contacts: self.contacts.clone(),
            numerics: self.robots.iter().map(RobotCore::numerics).collect(),
            faults: (self.cfg.faults.faults.iter().enumerate())
                .map(|(k, f)| FaultReport {
                    effects: self.robots.iter().map(|r| r.fault_effects[k]).sum(),
                    robots_affected: self.robots.iter().filter(|r| r.fault_effects[k] > 0).count() as u64,
                    active_ns: f.window.active_ns(self.now),
                })
                .collect(),
        }
    }

    /// The core's state lent to a process for one event.
    fn core_refs<'a>(&'a mut self, sink: &'a mut dyn Sink) -> (&'a mut Processes, CoreRefs<'a>) {
        let core = CoreRefs {
            now: self.now,
            world: &self.world,
            poses: &self.poses,
            robots: &mut self.robots,
            queue: &mut self.queue,
            sink,
            interests: self.interests,
        };
        (&mut self.processes, core)
    }

    fn handle(&mut self, ev: Ev, run_index: usize, sink: &mut dyn Sink) -> Result<(), EngineError> {
        let t = self.now;
        match ev {
            Ev::Physics => {
                // This tick integrates [t - tick, t): a stop over [from, to) holds the ticks
                // that start within it. A body stopped as by a collision ignores its command.
                let tick_start = SimTime(t.0.saturating_sub(self.cfg.physics_tick_ns));
                let faults = &self.cfg.faults.faults;
                let stop_of = |stops: &[usize]| stops.iter().copied().find(|&k| faults[k].window.contains(tick_start));
                if faults.is_empty() {
                    let robots = &self.robots;
                    self.physics.command_all(|i| (robots[i].command.v_mps, robots[i].command.omega_radps));
                } else {
                    // Counted first, then the commands computed in parallel, read-only.
                    for (r, stops) in self.robots.iter_mut().zip(&self.stops) {
                        if let Some(k) = stop_of(stops) {
                            r.fault_effects[k] += 1;
                        }
                    }
                    let (robots, stops) = (&self.robots, &self.stops);
                    self.physics.command_all(|i| match stop_of(&stops[i]) {
                        Some(_) => (0.0, 0.0),
                        None => (robots[i].command.v_mps, robots[i].command.omega_radps),
                    });
                }
                let contacts = if std::mem::take(&mut self.predicts_pending) {
                    // The last encoder sample's predicts on the workers, rapier's step here;
                    // the pose read-back after them, split over the threads again.
                    let physics = &mut self.physics;
                    let ((), failure) =
                        alongside(|| physics.step_bodies(), &mut self.robots, self.cfg.threads, run_pending_predicts);
                    if let Some((i, t, f)) = failure {
                        return Err(estimator_error(&self.robots[i], t, f));
                    }
                    self.physics.finish_step()
                } else {
                    self.physics.step()
                };
                self.physics_ticks += 1;
                if !self.physics.poses_into(&mut self.poses) {
                    return Err(EngineError::Physics { time: t });
                }
                for c in contacts {
                    self.contacts[c.robot] += 1;
                    self.emit(sink, c.robot, EventKind::Contact { other_robot: c.other_robot });
                }
                self.queue.push(t.plus_nanos(self.cfg.physics_tick_ns), Phase::Physics, Ev::Physics);
            }
            Ev::Odometry { period_ns } => {
                self.flush_predicts()?;
                self.odometry(period_ns)?;
                let mut pass = EncoderPass {
                    now: t,
                    period_ns,
                    world: &self.world,
                    poses: &self.poses,
                    robots: &mut self.robots,
                    threads: self.cfg.threads,
                    interests: self.interests,
                };
                self.processes.on_encoder_sample(&mut pass)?;
                let (processes, mut core) = self.core_refs(sink);
                processes.after_encoder_sample(&mut core)?;
                if self.report_numerics {
                    for (i, r) in self.robots.iter_mut().enumerate() {
                        r.send_numerics_events(i, t, sink, self.interests);
                    }
                }
                self.queue.push(t.plus_nanos(period_ns), Phase::Sensor, Ev::Odometry { period_ns });
            }
            Ev::Control { period_ns } => {
                let newly_finished = self.control(period_ns);
                if !newly_finished.is_empty() {
                    // What follows reports them (and may end the run, which takes a drive
                    // finishing now): after any predict failure, as the serial run.
                    self.flush_predicts()?;
                }
                for robot in newly_finished {
                    self.emit(sink, robot, EventKind::DriveFinished);
                }
                if self.cfg.stop_when_drives_finish && self.robots.iter().all(|r| r.finished) {
                    self.log(sink);
                    self.end(run_index, sink);
                    return Ok(());
                }
                self.queue.push(t.plus_nanos(period_ns), Phase::Control, Ev::Control { period_ns });
            }
            Ev::Log => {
                self.flush_predicts()?;
                self.log(sink);
                self.queue.push(t.plus_nanos(self.cfg.log_period_ns), Phase::Log, Ev::Log);
            }
            Ev::End => {
                self.flush_predicts()?;
                // Phase::End sorts after Phase::Log: a sample due at the end time was taken.
                self.end(run_index, sink);
            }
            Ev::Process(e) => {
                self.flush_predicts()?;
                let (processes, mut core) = self.core_refs(sink);
                processes.handle(e, &mut core)?;
            }
            Ev::Fault { index, started } => {
                self.flush_predicts()?;
                let f = &self.cfg.faults.faults[index];
                let region = match &f.kind {
                    FaultKind::SlipZone { polygon, .. } => polygon.clone(),
                    _ => Vec::new(),
                };
                let name = f.kind.name();
                for robot in (0..self.robots.len()).filter(|&i| f.concerns(i)) {
                    let kind = if started {
                        EventKind::FaultStarted { fault: index, kind: name, region: region.clone() }
                    } else {
                        EventKind::FaultEnded { fault: index, kind: name }
                    };
                    self.emit(sink, robot, kind);
                }
            }
        }
        Ok(())
    }

    /// Reports a core event, if the sink wants its kind.
    fn emit(&self, sink: &mut dyn Sink, robot: usize, kind: EventKind) {
        if self.interests.wants(kind.mask()) {
            sink.event(self.now, &SimEvent { robot, kind });
        }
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
                control: r.drive.control_sample(),
            };
            sink.sample(t, &sample);
        }
    }

    /// Encoder samples for every robot with this period: the true motion since the last
    /// sample, read through the noisy encoder model, predicts every estimator; or, when the
    /// run defers its predicts ([`Simulation::may_defer_predicts`]), only the readings, the
    /// predicts left pending for the next physics step.
    fn odometry(&mut self, period_ns: u64) -> Result<(), EngineError> {
        let (t, defer) = (self.now, self.defer_predicts);
        let poses = &self.poses;
        let work = |chunk: &mut [RobotCore], offset: usize| -> Option<(usize, EstimatorFailure)> {
            for (k, r) in chunk.iter_mut().enumerate() {
                if r.odometry_period_ns != period_ns {
                    continue;
                }
                if defer {
                    r.encoder_sample_deferred(poses[offset + k], t);
                } else if let Err(f) = r.encoder_sample(poses[offset + k], t) {
                    return Some((offset + k, f));
                }
            }
            None
        };
        // The readings alone are cheap: they split at the control passes' threshold.
        let min_per_thread = if defer { MIN_ROBOTS_PER_THREAD_CONTROL } else { MIN_ROBOTS_PER_THREAD_ODOMETRY };
        self.predicts_pending = defer;
        match for_each_chunk(&mut self.robots, self.cfg.threads, min_per_thread, work) {
            Some((i, f)) => Err(estimator_error(&self.robots[i], t, f)),
            None => Ok(()),
        }
    }

    /// Drive controllers for every robot with this period (split over threads like the
    /// encoder samples). Returns robots whose drive just finished.
    fn control(&mut self, period_ns: u64) -> Vec<usize> {
        let t_s = self.now.as_secs_f64();
        let period_s = period_ns as f64 / 1e9;
        let poses = &self.poses;
        let work = |chunk: &mut [RobotCore], offset: usize| -> Option<()> {
            for (k, r) in chunk.iter_mut().enumerate() {
                if r.control_period_ns != period_ns {
                    continue;
                }
                let mut input = ControlInput {
                    t_s,
                    truth: &poses[offset + k],
                    estimator: r.estimators.first(),
                    rng: &mut r.control_rng,
                };
                let wanted = r.drive.control(&mut input);
                r.apply(wanted, period_s);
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
