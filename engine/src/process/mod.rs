//! Processes: the sensors and radios of a simulation, each in its own module, each owning its
//! state and scheduling its own typed events through a [`Context`] (in the spirit of
//! nexosim's models), with its data passed in as explicit `&mut` arguments (as rapier's
//! pipelines take theirs).
//!
//! A process implements [`Process`]:
//!
//! - [`Process::on_encoder_sample`]: a per-robot hook right after each encoder sample (the
//!   prediction), run in the core's chunked parallel pass over the robots sharing that
//!   encoder rate ([`EncoderPass::for_each`]); it sees only its robot, the truth and the
//!   world, and may fuse a measurement ([`RobotCore::fuse`]);
//! - [`Process::after_encoder_sample`]: sequential, in robot order, after that pass: report
//!   what the pass found, open work that needs the queue;
//! - [`Process::handle`]: its own events, which it schedules with [`Context::schedule`].
//!
//! Adding a sensor is a module here, a field of [`Sensors`] (its per-robot configuration), a
//! field of [`Processes`] with its line in [`Processes::new`], and, if it has events of its
//! own, a variant of [`ProcessEvent`] with its routing arm: the core loop does not change.
//!
//! **Order at one instant.** The queue orders events by `(time, phase, sequence)`. Every
//! process event is in [`Phase::Sensor`]; so is the encoder sample. A fusion happens inside
//! the event that completed the reading, so two fusions at the same nanosecond (a landmark fix
//! at an encoder sample and a UWB round that ends at that instant) apply in the order their
//! events were scheduled, and within one encoder sample in the order of the [`Processes`]
//! fields (camera, then UWB, then RFID). Each fusion first brings the estimators to its instant (an
//! encoder sample, unless one was already taken at that nanosecond).

pub mod camera;
pub mod rfid;
pub mod uwb;

use crate::queue::{EventQueue, Phase};
use crate::sim::config::{EngineError, RobotConfig, SimConfig};
use crate::sim::parallel::{MIN_ROBOTS_PER_THREAD_ODOMETRY, for_each_chunk_zip};
use crate::sim::robot::{EstimatorFailure, RobotCore};
use crate::sim::{Ev, estimator_error};
use crate::telemetry::{EventKind, EventMask, Interests, SimEvent, Sink};
use crate::time::SimTime;
use locus_robots::kinematics::OdometryInput;
use locus_sensors::MeasurementModel;
use locus_worlds::{Pose, World};
use nalgebra::DVector;

pub use camera::CameraConfig;
pub use rfid::ReaderConfig;
pub use uwb::TagConfig;

/// The sensors a robot carries beyond its encoders, one optional configuration per process.
#[derive(Clone, Debug, Default)]
pub struct Sensors {
    /// A UWB tag ranging against the anchors when its trigger asks (needs
    /// [`SimConfig::radio`]).
    pub tag: Option<TagConfig>,
    /// Cameras looking for landmarks (and walls) at every encoder sample.
    pub camera: Option<CameraConfig>,
    /// A UHF RFID reader measuring the radial speed of the tags it reads.
    pub rfid: Option<ReaderConfig>,
}

/// A sensor or radio of the simulation (static dispatch: see [`Processes`]).
pub(crate) trait Process {
    /// Its private events.
    type Event: Copy + std::fmt::Debug;

    /// The per-robot hook after each encoder sample of the robots in `pass`.
    fn on_encoder_sample(&mut self, _pass: &mut EncoderPass<'_>) -> Result<(), EngineError> {
        Ok(())
    }

    /// After the encoder pass, sequentially.
    fn after_encoder_sample(&mut self, _ctx: &mut Context<'_, Self::Event>) -> Result<(), EngineError> {
        Ok(())
    }

    /// One of its own events.
    fn handle(&mut self, _event: Self::Event, _ctx: &mut Context<'_, Self::Event>) -> Result<(), EngineError> {
        Ok(())
    }
}

/// A process without events of its own.
#[derive(Clone, Copy, Debug)]
pub enum NoEvent {}

/// The events of every process, as the core queue holds them.
#[derive(Clone, Copy, Debug)]
pub(crate) enum ProcessEvent {
    Uwb(uwb::Event),
    Rfid(rfid::Event),
}

/// Every process of a simulation; a field each, in the order they run at an encoder sample.
pub(crate) struct Processes {
    pub camera: Option<camera::CameraProcess>,
    pub uwb: Option<uwb::UwbProcess>,
    pub rfid: Option<rfid::RfidProcess>,
}

/// What a process sees of a robot when it is built.
pub(crate) struct RobotSetup<'a> {
    pub index: usize,
    /// Entity id of its random streams.
    pub entity: u64,
    pub config: &'a RobotConfig,
}

impl Processes {
    /// Builds every process the configuration asks for.
    pub fn new(cfg: &SimConfig, robots: &[RobotSetup<'_>]) -> Result<Self, EngineError> {
        Ok(Self {
            camera: camera::CameraProcess::build(cfg, robots)?,
            uwb: uwb::UwbProcess::build(cfg, robots)?,
            rfid: rfid::RfidProcess::build(cfg, robots)?,
        })
    }

    pub fn on_encoder_sample(&mut self, pass: &mut EncoderPass<'_>) -> Result<(), EngineError> {
        if let Some(p) = &mut self.camera {
            p.on_encoder_sample(pass)?;
        }
        if let Some(p) = &mut self.uwb {
            p.on_encoder_sample(pass)?;
        }
        if let Some(p) = &mut self.rfid {
            p.on_encoder_sample(pass)?;
        }
        Ok(())
    }

    pub fn after_encoder_sample(&mut self, core: &mut CoreRefs<'_>) -> Result<(), EngineError> {
        if let Some(p) = &mut self.camera {
            p.after_encoder_sample(&mut core.context(|e: NoEvent| match e {}))?;
        }
        if let Some(p) = &mut self.uwb {
            p.after_encoder_sample(&mut core.context(ProcessEvent::Uwb))?;
        }
        if let Some(p) = &mut self.rfid {
            p.after_encoder_sample(&mut core.context(ProcessEvent::Rfid))?;
        }
        Ok(())
    }

    pub fn handle(&mut self, event: ProcessEvent, core: &mut CoreRefs<'_>) -> Result<(), EngineError> {
        match event {
            ProcessEvent::Uwb(e) => match &mut self.uwb {
                Some(p) => p.handle(e, &mut core.context(ProcessEvent::Uwb)),
                None => Ok(()),
            },
            ProcessEvent::Rfid(e) => match &mut self.rfid {
                Some(p) => p.handle(e, &mut core.context(ProcessEvent::Rfid)),
                None => Ok(()),
            },
        }
    }
}

/// The core's state a process may use, borrowed from the simulation for one event.
pub(crate) struct CoreRefs<'a> {
    pub now: SimTime,
    pub world: &'a World,
    pub poses: &'a [Pose],
    pub robots: &'a mut [RobotCore],
    pub queue: &'a mut EventQueue<Ev>,
    pub sink: &'a mut dyn Sink,
    pub interests: Interests,
}

impl CoreRefs<'_> {
    fn context<E>(&mut self, wrap: fn(E) -> ProcessEvent) -> Context<'_, E> {
        Context {
            now: self.now,
            world: self.world,
            poses: self.poses,
            robots: self.robots,
            queue: self.queue,
            sink: self.sink,
            interests: self.interests,
            wrap,
        }
    }
}

/// What a process works with while it handles an event: the time, the truth, the robots, its
/// own slice of the queue and the telemetry.
pub(crate) struct Context<'a, E> {
    /// Now.
    pub now: SimTime,
    /// The world (line of sight, NLOS).
    pub world: &'a World,
    /// Ground truth of every robot after the last physics step.
    pub poses: &'a [Pose],
    /// The robots (estimators to read and fuse into).
    pub robots: &'a mut [RobotCore],
    queue: &'a mut EventQueue<Ev>,
    sink: &'a mut dyn Sink,
    interests: Interests,
    wrap: fn(E) -> ProcessEvent,
}

impl<E> Context<'_, E> {
    /// Schedules one of the process's events at `t` (in [`Phase::Sensor`]).
    pub fn schedule(&mut self, t: SimTime, event: E) {
        self.queue.push(t, Phase::Sensor, Ev::Process((self.wrap)(event)));
    }

    /// Reports `kind` about `robot` now, if the sink wants it.
    pub fn emit(&mut self, robot: usize, kind: EventKind) {
        if self.interests.wants(kind.mask()) {
            self.sink.event(self.now, &SimEvent { robot, kind });
        }
    }

    /// Fuses `z` of `model` into every estimator of `robot` now (brought to now first).
    /// Returns the beliefs just before the update when the sink wants events of `report`.
    pub fn fuse(
        &mut self,
        robot: usize,
        model: &dyn MeasurementModel,
        z: &DVector<f64>,
        report: EventMask,
    ) -> Result<Option<Vec<crate::EstimateSample>>, EngineError> {
        let (t, pose, snapshot) = (self.now, self.poses[robot], self.interests.wants(report));
        let r = &mut self.robots[robot];
        let before = r.fuse(pose, t, model, z, snapshot).map_err(|f| estimator_error(r, t, f))?;
        r.send_numerics_events(robot, t, self.sink, self.interests);
        Ok(before)
    }
}

/// One encoder sample of the robots sharing an encoder period, as processes see it.
pub(crate) struct EncoderPass<'a> {
    pub now: SimTime,
    pub period_ns: u64,
    pub world: &'a World,
    pub poses: &'a [Pose],
    pub robots: &'a mut [RobotCore],
    pub threads: usize,
    pub interests: Interests,
}

/// What the per-robot hook of a pass gets besides the robot and the process's own state.
pub(crate) struct Sample<'a> {
    pub now: SimTime,
    pub world: &'a World,
    /// The robot's true pose.
    pub truth: Pose,
    /// This sample's encoder reading.
    pub reading: OdometryInput,
    pub interests: Interests,
}

impl EncoderPass<'_> {
    /// Runs `work` for every robot sampled now that has a state in `states` (aligned with
    /// the robots), in chunked parallel passes; an estimator failure of the lowest robot
    /// index ends the run.
    pub fn for_each<S: Send>(
        &mut self,
        states: &mut [Option<Box<S>>],
        work: impl Fn(&mut RobotCore, &mut S, &Sample<'_>) -> Result<(), EstimatorFailure> + Sync,
    ) -> Result<(), EngineError> {
        let (now, period_ns, world, poses, interests) =
            (self.now, self.period_ns, self.world, self.poses, self.interests);
        let failure = for_each_chunk_zip(
            self.robots,
            states,
            self.threads,
            MIN_ROBOTS_PER_THREAD_ODOMETRY,
            |robots, states, offset| {
                for (k, (r, s)) in robots.iter_mut().zip(states.iter_mut()).enumerate() {
                    // Robots on another encoder period are not sampled now; a robot without a
                    // reading yet has nothing for its processes.
                    if r.odometry_period_ns != period_ns {
                        continue;
                    }
                    let (Some(s), Some(reading)) = (s.as_deref_mut(), r.last_encoder_reading()) else { continue };
                    let sample = Sample { now, world, truth: poses[offset + k], reading, interests };
                    if let Err(f) = work(r, s, &sample) {
                        return Some((offset + k, f));
                    }
                }
                None
            },
        );
        match failure {
            Some((i, f)) => Err(estimator_error(&self.robots[i], now, f)),
            None => Ok(()),
        }
    }
}
