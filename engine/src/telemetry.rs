//! Telemetry: what a running simulation reports, and the [`Sink`] trait that receives it.
//!
//! The engine calls a sink synchronously from the event loop, in simulated-time order. Sinks
//! are how files, recordings (Rerun) and study metrics observe a run without the engine knowing
//! about any of them.

use crate::time::SimTime;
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
    /// asked for it with [`Sink::wants_planned_paths`].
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
}

/// Something that happened at an instant, reported as it happens.
#[derive(Clone, Debug, PartialEq)]
pub enum SimEvent {
    /// A robot's body touched a wall, an obstacle or another robot.
    Contact {
        /// The robot.
        robot: usize,
        /// The other robot, or `None` for static geometry.
        other_robot: Option<usize>,
    },
    /// A robot's drive reached the end of its path.
    DriveFinished {
        /// The robot.
        robot: usize,
    },
    /// A robot's trigger asked for a UWB ranging round.
    RangingRequested {
        /// The robot.
        robot: usize,
    },
    /// One two-way ranging exchange of a round ended.
    Ranging {
        /// The robot.
        robot: usize,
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
    /// A landmark in a robot's camera view was detected and its pose fix fused.
    LandmarkDetected {
        /// The robot.
        robot: usize,
        /// Landmark index (in the deployment's order).
        landmark: u32,
        /// Ground truth at the detection.
        truth: Pose,
        /// Every estimator's belief just before the fix (thesis Fig. 4.11's errors).
        before: Vec<EstimateSample>,
    },
    /// A ranging round ended; when it delivered ranges they were fused right after.
    RangingDone {
        /// The robot.
        robot: usize,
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
}

/// Receives telemetry from a running simulation.
///
/// All methods have empty defaults so a sink implements only what it needs.
pub trait Sink {
    /// Whether [`RobotInfo::planned_path`] should be filled for `begin_run`. Paths are built
    /// only on request: at 10 000 robots they take ~110 MB.
    fn wants_planned_paths(&self) -> bool {
        false
    }
    /// Called once before the first event of a run.
    fn begin_run(&mut self, _run: usize, _world: &World, _robots: &[RobotInfo]) {}
    /// Called at every log sample instant, once per robot.
    fn sample(&mut self, _t: SimTime, _sample: &RobotSample<'_>) {}
    /// Called when an event happens.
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

impl Sink for NullSink {}

/// Forwards every call to each of several sinks, in order.
pub struct Tee<'a> {
    sinks: Vec<&'a mut dyn Sink>,
}

impl<'a> Tee<'a> {
    /// A sink fanning out to `sinks`.
    pub fn new(sinks: Vec<&'a mut dyn Sink>) -> Self {
        Self { sinks }
    }
}

impl Sink for Tee<'_> {
    fn wants_planned_paths(&self) -> bool {
        self.sinks.iter().any(|s| s.wants_planned_paths())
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
        for s in &mut self.sinks {
            s.event(t, event);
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
