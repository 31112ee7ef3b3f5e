//! Telemetry: what a running simulation reports, and the [`Sink`] trait that receives it.
//!
//! The engine calls a sink synchronously from the event loop, in simulated-time order. Sinks
//! are how files, recordings (Rerun) and study metrics observe a run without the engine knowing
//! about any of them.

use crate::time::SimTime;
pub use locus_robots::authority::ControlSample;
use locus_worlds::{Pose, World};
use nalgebra::Matrix3;

/// Static facts about one robot, reported once at the start of a run.
#[derive(Clone, Debug)]
pub struct RobotInfo {
    /// Robot index in the simulation (stable for the run).
    pub index: usize,
    /// Robot name from the experiment.
    pub name: String,
    /// Body kind, e.g. `"unicycle"` or `"friwalk"`.
    pub body: &'static str,
    /// Collision radius of the body in metres.
    pub radius_m: f64,
    /// The path its drive intends to follow (world frame, metres); empty unless the sink
    /// asked for it in [`Sink::interests`].
    pub planned_path: Vec<[f64; 2]>,
    /// Labels of its estimators, in the order their estimates are reported.
    pub estimators: Vec<String>,
}

/// One estimator's belief at a sample instant.
#[derive(Clone, Debug, PartialEq)]
pub struct EstimateSample {
    /// Estimate of the pose.
    pub pose: Pose,
    /// Covariance of `[x, y, theta]`.
    pub covariance: Matrix3<f64>,
}

/// The state of one robot at a log sample instant.
#[derive(Clone, Debug)]
pub struct RobotSample<'a> {
    /// Robot index.
    pub robot: usize,
    /// Ground truth (the rapier body pose).
    pub true_pose: Pose,
    /// One entry per estimator, in [`RobotInfo::estimators`] order.
    pub estimates: &'a [EstimateSample],
    /// The commanded forward speed (m/s) and turn rate (rad/s).
    pub command_v_mps: f64,
    /// The commanded turn rate (rad/s).
    pub command_omega_radps: f64,
    /// What the robot's controller reports, if it has one that reports (an authority drive:
    /// who steers, the reliabilities, the Frenet point).
    pub control: Option<ControlSample>,
}

/// Something that happened to one robot at an instant, reported as it happens.
///
/// New processes add [`EventKind`]s (it is `#[non_exhaustive]`), so a consumer matches the
/// kinds it knows and ignores the rest; which kinds it is sent at all is its
/// [`Sink::interests`].
#[derive(Clone, Debug, PartialEq)]
pub struct SimEvent {
    /// The robot (index in the simulation).
    pub robot: usize,
    /// What happened.
    pub kind: EventKind,
}

/// What happened, per [`SimEvent`].
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum EventKind {
    /// The robot's body touched a wall, an obstacle or another robot.
    Contact {
        /// The other robot, or `None` for static geometry.
        other_robot: Option<usize>,
    },
    /// The robot's drive reached the end of its path.
    DriveFinished,
    /// The robot's trigger asked for a UWB ranging round.
    RangingRequested,
    /// One two-way ranging exchange of a round ended.
    Ranging {
        /// Anchor index (in the world's anchor order).
        anchor: usize,
        /// Anchor position, m.
        anchor_position: [f64; 2],
        /// True tag position when the exchange ended, m.
        tag_position: [f64; 2],
        /// The measured range, or `None` when a frame was lost (collision, range, busy
        /// anchor, channel access failure).
        range_m: Option<f64>,
    },
    /// A landmark in the robot's camera view was detected and its pose fix fused.
    LandmarkDetected {
        /// Landmark index (in the deployment's order).
        landmark: u32,
        /// Ground truth at the detection.
        truth: Pose,
        /// Every estimator's belief just before the fix (thesis Fig. 4.11's errors).
        before: Vec<EstimateSample>,
    },
    /// An RFID reader read a tag (the ideal reader: every tag in range at an encoder sample;
    /// a Gen2 reader: the tag's reply in an inventory slot).
    TagRead {
        /// Tag index (in the layout's order).
        tag: usize,
        /// Tag position, m.
        tag_position: [f64; 2],
        /// The reader antenna's true position, m.
        antenna_position: [f64; 2],
        /// The reader's read range, m (`None`: unlimited).
        range_m: Option<f64>,
    },
    /// A ranging round ended; when it delivered ranges they were fused right after.
    RangingDone {
        /// When its trigger asked for it.
        requested: SimTime,
        /// Anchors asked.
        asked: usize,
        /// Ranges that arrived (0: nothing was fused).
        ranges: usize,
        /// Ground truth at the fusion instant.
        truth: Pose,
        /// Every estimator's belief just before the fusion (empty when nothing was fused):
        /// the worst case of the error, as the thesis collects it (Fig. 6.5).
        before: Vec<EstimateSample>,
    },
    /// An estimator's step kept its result with a repaired covariance (see
    /// [`locus_robots::Repairs`]): it came out not positive semi-definite and was projected
    /// back. Counted in [`crate::RunReport::numerics`] whether or not a sink listens.
    CovarianceRepaired {
        /// The estimator (index in [`RobotInfo::estimators`]).
        estimator: usize,
        /// Predicted or updated covariances `P` repaired in the step.
        covariance: u64,
        /// Innovation covariances `S` repaired in the step.
        innovation: u64,
    },
    /// An estimator refused a step for a numerical reason (a non-finite result, a covariance
    /// beyond repair): the step was skipped and its estimate kept. Counted in
    /// [`crate::RunReport::numerics`].
    EstimatorStepRejected {
        /// The estimator (index in [`RobotInfo::estimators`]).
        estimator: usize,
        /// Why, as the estimator said.
        reason: String,
    },
    /// A fault of the run ([`crate::faults`]) became active; sent to every robot it concerns.
    FaultStarted {
        /// The fault (index in the experiment's `faults`).
        fault: usize,
        /// Its kind ([`crate::FaultKind::name`]).
        kind: &'static str,
        /// A slip zone's polygon (world frame, m); empty for other kinds.
        region: Vec<[f64; 2]>,
    },
    /// A fault's window ended (not sent when it outlasts the run).
    FaultEnded {
        /// The fault (index in the experiment's `faults`).
        fault: usize,
        /// Its kind.
        kind: &'static str,
    },
}

impl EventKind {
    /// The mask bit of this kind (see [`EventMask`]).
    pub fn mask(&self) -> EventMask {
        match self {
            EventKind::Contact { .. } => EventMask::CONTACT,
            EventKind::DriveFinished => EventMask::DRIVE_FINISHED,
            EventKind::RangingRequested => EventMask::RANGING_REQUESTED,
            EventKind::Ranging { .. } => EventMask::RANGING,
            EventKind::LandmarkDetected { .. } => EventMask::LANDMARK_DETECTED,
            EventKind::RangingDone { .. } => EventMask::RANGING_DONE,
            EventKind::TagRead { .. } => EventMask::TAG_READ,
            EventKind::CovarianceRepaired { .. } => EventMask::COVARIANCE_REPAIRED,
            EventKind::EstimatorStepRejected { .. } => EventMask::ESTIMATOR_STEP_REJECTED,
            EventKind::FaultStarted { .. } => EventMask::FAULT_STARTED,
            EventKind::FaultEnded { .. } => EventMask::FAULT_ENDED,
        }
    }
}

/// A set of [`EventKind`]s, one bit each.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct EventMask(u32);

impl EventMask {
    /// No event.
    pub const NONE: Self = Self(0);
    /// Every kind, including those added later.
    pub const ALL: Self = Self(u32::MAX);
    /// [`EventKind::Contact`].
    pub const CONTACT: Self = Self(1 << 0);
    /// [`EventKind::DriveFinished`].
    pub const DRIVE_FINISHED: Self = Self(1 << 1);
    /// [`EventKind::RangingRequested`].
    pub const RANGING_REQUESTED: Self = Self(1 << 2);
    /// [`EventKind::Ranging`].
    pub const RANGING: Self = Self(1 << 3);
    /// [`EventKind::LandmarkDetected`].
    pub const LANDMARK_DETECTED: Self = Self(1 << 4);
    /// [`EventKind::RangingDone`].
    pub const RANGING_DONE: Self = Self(1 << 5);
    /// [`EventKind::TagRead`].
    pub const TAG_READ: Self = Self(1 << 6);
    /// [`EventKind::CovarianceRepaired`].
    pub const COVARIANCE_REPAIRED: Self = Self(1 << 7);
    /// [`EventKind::EstimatorStepRejected`].
    pub const ESTIMATOR_STEP_REJECTED: Self = Self(1 << 8);
    /// [`EventKind::FaultStarted`].
    pub const FAULT_STARTED: Self = Self(1 << 9);
    /// [`EventKind::FaultEnded`].
    pub const FAULT_ENDED: Self = Self(1 << 10);

    /// Both sets.
    pub const fn union(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }
    /// Whether every kind of `other` is in this set.
    pub const fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }
    /// Whether some kind of `other` is in this set.
    pub const fn intersects(self, other: Self) -> bool {
        self.0 & other.0 != 0
    }
}

/// What a sink wants the engine to compute and send. Whatever no sink wants is not built:
/// planned paths take ~110 MB at 10 000 robots, and the estimator snapshots of
/// [`EventKind::LandmarkDetected`] and [`EventKind::RangingDone`] cost a copy per fusion.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Interests {
    /// Fill [`RobotInfo::planned_path`] for `begin_run`.
    pub planned_paths: bool,
    /// The event kinds to send to [`Sink::event`].
    pub events: EventMask,
}

impl Interests {
    /// Nothing at all.
    pub const NONE: Self = Self { planned_paths: false, events: EventMask::NONE };
    /// Every event, no planned paths (the default of [`Sink::interests`]).
    pub const EVENTS: Self = Self { planned_paths: false, events: EventMask::ALL };

    /// What either wants.
    pub const fn union(self, other: Self) -> Self {
        Self { planned_paths: self.planned_paths || other.planned_paths, events: self.events.union(other.events) }
    }
    /// Whether events of `kind` are wanted.
    pub const fn wants(self, kind: EventMask) -> bool {
        self.events.contains(kind)
    }
}

impl Default for Interests {
    fn default() -> Self {
        Self::EVENTS
    }
}

/// Receives telemetry from a running simulation.
///
/// All methods have empty defaults so a sink implements only what it needs.
pub trait Sink {
    /// What this sink wants computed and sent; asked once when a run begins. Default: every
    /// event, no planned paths.
    fn interests(&self) -> Interests {
        Interests::EVENTS
    }
    /// Called once before the first event of a run.
    fn begin_run(&mut self, _run: usize, _world: &World, _robots: &[RobotInfo]) {}
    /// Called at every log sample instant, once per robot.
    fn sample(&mut self, _t: SimTime, _sample: &RobotSample<'_>) {}
    /// Called when an event of a kind in [`Sink::interests`] happens.
    fn event(&mut self, _t: SimTime, _event: &SimEvent) {}
    /// Called once after the last event of a run.
    fn end_run(&mut self, _run: usize, _t: SimTime) {}
    /// Static study geometry to show with run `run` (e.g. a placement's candidates, chosen
    /// landmarks and paths): points and polylines of one named layer, world frame, metres.
    fn overlay(&mut self, _run: usize, _layer: &str, _points: &[[f64; 2]], _paths: &[Vec<[f64; 2]>]) {}
}

/// A sink that ignores everything.
#[derive(Clone, Copy, Debug, Default)]
pub struct NullSink;

impl Sink for NullSink {
    fn interests(&self) -> Interests {
        Interests::NONE
    }
}

/// Forwards every call to each of several sinks, in order (events only to the sinks that
/// want their kind).
pub struct Tee<'a> {
    sinks: Vec<&'a mut dyn Sink>,
    /// Each sink's interests, asked once (as the engine does).
    interests: Vec<Interests>,
}

impl<'a> Tee<'a> {
    /// A sink fanning out to `sinks`.
    pub fn new(sinks: Vec<&'a mut dyn Sink>) -> Self {
        let interests = sinks.iter().map(|s| s.interests()).collect();
        Self { sinks, interests }
    }
}

impl Sink for Tee<'_> {
    fn interests(&self) -> Interests {
        self.interests.iter().fold(Interests::NONE, |acc, i| acc.union(*i))
    }
    fn begin_run(&mut self, run: usize, world: &World, robots: &[RobotInfo]) {
        for s in &mut self.sinks {
            s.begin_run(run, world, robots);
        }
    }
    fn sample(&mut self, t: SimTime, sample: &RobotSample<'_>) {
        for s in &mut self.sinks {
            s.sample(t, sample);
        }
    }
    fn event(&mut self, t: SimTime, event: &SimEvent) {
        // Each sink gets only the kinds it asked for.
        let kind = event.kind.mask();
        for (s, i) in self.sinks.iter_mut().zip(&self.interests) {
            if i.wants(kind) {
                s.event(t, event);
            }
        }
    }
    fn end_run(&mut self, run: usize, t: SimTime) {
        for s in &mut self.sinks {
            s.end_run(run, t);
        }
    }
    fn overlay(&mut self, run: usize, layer: &str, points: &[[f64; 2]], paths: &[Vec<[f64; 2]>]) {
        for s in &mut self.sinks {
            s.overlay(run, layer, points, paths);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One event of every kind.
    fn every_kind() -> Vec<EventKind> {
        let truth = Pose::new(1.0, 2.0, 0.5);
        vec![
            EventKind::Contact { other_robot: Some(3) },
            EventKind::DriveFinished,
            EventKind::RangingRequested,
            EventKind::Ranging { anchor: 1, anchor_position: [0.0, 0.0], tag_position: [1.0, 2.0], range_m: None },
            EventKind::LandmarkDetected { landmark: 7, truth, before: Vec::new() },
            EventKind::RangingDone { requested: SimTime(5), asked: 4, ranges: 0, truth, before: Vec::new() },
            EventKind::TagRead { tag: 2, tag_position: [1.0, 0.0], antenna_position: [0.0, 0.0], range_m: Some(3.0) },
            EventKind::CovarianceRepaired { estimator: 1, covariance: 1, innovation: 0 },
            EventKind::EstimatorStepRejected { estimator: 0, reason: "update: ...".into() },
        ]
    }

    /// Records what it is sent.
    struct Recorder {
        wants: Interests,
        events: Vec<(SimTime, SimEvent)>,
        samples: Vec<(SimTime, usize)>,
        ended: Vec<(usize, SimTime)>,
    }

    impl Recorder {
        fn new(events: EventMask, planned_paths: bool) -> Self {
            Self {
                wants: Interests { planned_paths, events },
                events: Vec::new(),
                samples: Vec::new(),
                ended: Vec::new(),
            }
        }
        fn kinds(&self) -> Vec<EventMask> {
            self.events.iter().map(|(_, e)| e.kind.mask()).collect()
        }
    }

    impl Sink for Recorder {
        fn interests(&self) -> Interests {
            self.wants
        }
        fn sample(&mut self, t: SimTime, s: &RobotSample<'_>) {
            self.samples.push((t, s.robot));
        }
        fn event(&mut self, t: SimTime, e: &SimEvent) {
            self.events.push((t, e.clone()));
        }
        fn end_run(&mut self, run: usize, t: SimTime) {
            self.ended.push((run, t));
        }
    }

    #[test]
    fn every_kind_has_its_own_bit() {
        let masks: Vec<EventMask> = every_kind().iter().map(EventKind::mask).collect();
        for (i, a) in masks.iter().enumerate() {
            assert!(EventMask::ALL.contains(*a));
            assert!(!EventMask::NONE.contains(*a));
            for (j, b) in masks.iter().enumerate() {
                assert_eq!(a.contains(*b), i == j, "kinds {i} and {j}");
            }
        }
        let two = EventMask::CONTACT.union(EventMask::RANGING_DONE);
        assert!(two.contains(EventMask::CONTACT) && two.contains(EventMask::RANGING_DONE));
        assert!(!two.contains(EventMask::RANGING) && !two.contains(EventMask::ALL));
    }

    #[test]
    fn tee_sends_each_kind_only_to_the_sinks_that_want_it() {
        let mut contacts = Recorder::new(EventMask::CONTACT, false);
        let mut radio = Recorder::new(EventMask::RANGING_DONE.union(EventMask::RANGING), true);
        let mut nothing = Recorder::new(EventMask::NONE, false);
        let mut default = Recorder { wants: Interests::default(), ..Recorder::new(EventMask::NONE, false) };
        {
            // What the engine asks a tee for is the union of its sinks' interests.
            let radio_kinds = EventMask::RANGING_DONE.union(EventMask::RANGING);
            let part = Tee::new(vec![&mut contacts, &mut radio, &mut nothing]);
            let want = Interests { planned_paths: true, events: EventMask::CONTACT.union(radio_kinds) };
            assert_eq!(part.interests(), want);
            drop(part);
            let mut tee = Tee::new(vec![&mut contacts, &mut radio, &mut nothing, &mut default]);
            assert_eq!(tee.interests(), Interests { planned_paths: true, events: EventMask::ALL });
            for (k, kind) in every_kind().into_iter().enumerate() {
                tee.event(SimTime(k as u64), &SimEvent { robot: k, kind });
            }
            let estimates = [];
            let s = RobotSample {
                robot: 2,
                true_pose: Pose::new(0.0, 0.0, 0.0),
                estimates: &estimates,
                command_v_mps: 0.0,
                command_omega_radps: 0.0,
                control: None,
            };
            tee.sample(SimTime(9), &s);
            tee.end_run(4, SimTime(10));
        }
        assert_eq!(contacts.kinds(), vec![EventMask::CONTACT]);
        assert_eq!(
            contacts.events[0],
            (SimTime(0), SimEvent { robot: 0, kind: EventKind::Contact { other_robot: Some(3) } })
        );
        assert_eq!(radio.kinds(), vec![EventMask::RANGING, EventMask::RANGING_DONE]);
        assert_eq!((radio.events[0].0, radio.events[1].0), (SimTime(3), SimTime(5)));
        assert!(nothing.events.is_empty());
        assert_eq!(default.kinds(), every_kind().iter().map(EventKind::mask).collect::<Vec<_>>());
        // Interests filter events only: samples and the end of the run reach every sink.
        for r in [&contacts, &radio, &nothing, &default] {
            assert_eq!(r.samples, vec![(SimTime(9), 2)]);
            assert_eq!(r.ended, vec![(4, SimTime(10))]);
        }
    }

    #[test]
    fn default_interests_are_every_event_without_paths_and_the_null_sink_wants_nothing() {
        struct Plain;
        impl Sink for Plain {}
        assert_eq!(Plain.interests(), Interests::EVENTS);
        assert_eq!(Interests::EVENTS, Interests { planned_paths: false, events: EventMask::ALL });
        assert_eq!(NullSink.interests(), Interests::NONE);
        assert!(!NullSink.interests().wants(EventMask::CONTACT));
        let mut a = NullSink;
        let mut b = NullSink;
        assert_eq!(Tee::new(vec![&mut a, &mut b]).interests(), Interests::NONE);
        assert_eq!(Tee::new(Vec::new()).interests(), Interests::NONE);
    }
}
