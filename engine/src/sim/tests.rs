//! The core loop's contracts: the order of the phases at one instant, reproducibility across
//! seeds and thread counts, what reaches a sink given its [`Interests`], the estimator
//! snapshots of fix events, and the control seam.

use super::*;
use crate::process::CameraConfig;
use crate::process::uwb::{Access, RadioConfig, TagConfig};
use crate::telemetry::{EstimateSample, EventMask};
use locus_robots::drives::{Drive, SpeedLimits};
use locus_robots::estimators::EstimatorSpec;
use locus_robots::kinematics::{Body, Unicycle};
use locus_robots::triggers::TriggerSpec;
use locus_sensors::camera::{ArucoCamera, LandmarkIndex};
use locus_sensors::uwb::{DataRate, EnergyModel, Phy, Prf, RangeErrorModel, TwrScheme};
use locus_worlds::map::{Bounds, Wall, WorldMap};
use nalgebra::{Matrix3, Vector3};

const MS: u64 = 1_000_000;

fn unicycle(k: f64, track_width_m: f64) -> Body {
    Body::Unicycle(Unicycle {
        wheel_radius_left_m: 0.1,
        wheel_radius_right_m: 0.1,
        track_width_m,
        k_left_sqrt_m: k,
        k_right_sqrt_m: k,
        encoder_ticks_per_rev: None,
        max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
        max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
    })
}

/// A box of inner half-sizes `hx` x `hy` m with 0.2 m walls.
fn arena(hx: f64, hy: f64) -> Arc<World> {
    let walls = vec![
        Wall { a: [-hx - 0.1, -hy], b: [-hx - 0.1, hy], thickness_m: 0.2 },
        Wall { a: [hx + 0.1, -hy], b: [hx + 0.1, hy], thickness_m: 0.2 },
        Wall { a: [-hx - 0.2, -hy - 0.1], b: [hx + 0.2, -hy - 0.1], thickness_m: 0.2 },
        Wall { a: [-hx - 0.2, hy + 0.1], b: [hx + 0.2, hy + 0.1], thickness_m: 0.2 },
    ];
    let map = WorldMap {
        name: "core_test_arena".into(),
        bounds: Bounds { min: [-hx - 0.2, -hy - 0.2], max: [hx + 0.2, hy + 0.2] },
        walls,
        obstacles: vec![],
        anchors: vec![],
        rooms: vec![],
    };
    Arc::new(World::from_map(map).expect("valid test map"))
}

/// A camera that sees landmarks on a 1 m grid over the box: one is in view wherever the robot
/// is, so it detects (and fuses a fix) at every encoder sample unless it misses.
fn camera(hx: f64, hy: f64, miss_probability: f64) -> CameraConfig {
    let mut points = Vec::new();
    for i in 0..(2.0 * hx) as usize {
        for j in 0..(2.0 * hy) as usize {
            points.push([-hx + 0.5 + i as f64, -hy + 0.5 + j as f64]);
        }
    }
    CameraConfig {
        aruco: ArucoCamera { miss_probability, ..ArucoCamera::table_4_2() },
        landmarks: Arc::new(LandmarkIndex::new(&points, 2.0)),
        rgbd: None,
        reading_period_ns: 0,
    }
}

/// An EKF and a UKF on a 0.4 m unicycle with encoders, controller at 100 Hz.
fn robot(name: &str, start: Pose, drive: Drive, k: f64) -> RobotConfig {
    let mut r = RobotConfig::new(name, unicycle(k, 0.4), start, drive);
    r.estimators = vec![EstimatorSpec::Ekf, EstimatorSpec::ukf_default()];
    r
}

fn sim(world: &Arc<World>, robots: Vec<RobotConfig>, cfg: SimConfig) -> Simulation {
    Simulation::new(world.clone(), robots, cfg).expect("valid simulation")
}

fn cfg(duration_ns: u64) -> SimConfig {
    SimConfig { duration_ns, log_period_ns: 10 * MS, ..SimConfig::default() }
}

fn kind_name(kind: &EventKind) -> &'static str {
    match kind {
        EventKind::Contact { .. } => "contact",
        EventKind::DriveFinished => "finished",
        EventKind::RangingRequested => "requested",
        EventKind::Ranging { .. } => "ranging",
        EventKind::LandmarkDetected { .. } => "landmark",
        EventKind::RangingDone { .. } => "done",
        EventKind::TagRead { .. } => "tag_read",
        EventKind::CovarianceRepaired { .. } => "covariance_repaired",
        EventKind::EstimatorStepRejected { .. } => "estimator_step_rejected",
        EventKind::FaultStarted { .. } => "fault_started",
        EventKind::FaultEnded { .. } => "fault_ended",
    }
}

/// One call a sink got.
#[derive(Clone, Debug, PartialEq)]
enum Call {
    Event(SimEvent),
    Sample { robot: usize, truth: Pose, estimates: Vec<EstimateSample>, command: (f64, f64) },
    End,
}

/// Records every call, in order, with the interests it is built with.
struct Recorder {
    wants: Interests,
    begun: Vec<Vec<RobotInfo>>,
    calls: Vec<(SimTime, Call)>,
}

impl Recorder {
    fn new(wants: Interests) -> Self {
        Self { wants, begun: Vec::new(), calls: Vec::new() }
    }
    fn wanting(events: EventMask) -> Self {
        Self::new(Interests { planned_paths: false, events })
    }
    fn events(&self) -> impl Iterator<Item = (SimTime, &SimEvent)> {
        self.calls.iter().filter_map(|(t, c)| if let Call::Event(e) = c { Some((*t, e)) } else { None })
    }
    fn samples(&self, robot: usize) -> Vec<(SimTime, &Call)> {
        self.calls
            .iter()
            .filter(|(_, c)| matches!(c, Call::Sample { robot: r, .. } if *r == robot))
            .map(|(t, c)| (*t, c))
            .collect()
    }
    /// Bitwise fingerprint (`Debug` prints the shortest round-trip form of every float).
    fn fingerprint(&self) -> String {
        format!("{:?}", self.calls)
    }
}

impl Sink for Recorder {
    fn interests(&self) -> Interests {
        self.wants
    }
    fn begin_run(&mut self, _run: usize, _world: &World, robots: &[RobotInfo]) {
        self.begun.push(robots.to_vec());
    }
    fn sample(&mut self, t: SimTime, s: &RobotSample<'_>) {
        let command = (s.command_v_mps, s.command_omega_radps);
        self.calls
            .push((t, Call::Sample { robot: s.robot, truth: s.true_pose, estimates: s.estimates.to_vec(), command }));
    }
    fn event(&mut self, t: SimTime, e: &SimEvent) {
        assert!(self.wants.wants(e.kind.mask()), "sent an event of a kind it did not ask for: {e:?}");
        self.calls.push((t, Call::Event(e.clone())));
    }
    fn end_run(&mut self, _run: usize, t: SimTime) {
        self.calls.push((t, Call::End));
    }
}

/// Robot 0 drives at 1 m/s into the east wall; robot 1, far from it, carries a camera and
/// drives at 0.5 m/s for `length_m` (unbounded when `None`).
fn wall_and_camera(length_m: Option<f64>, duration_ns: u64) -> Simulation {
    let world = arena(10.0, 10.0);
    let a = Pose::new(5.0, 0.0, 0.0);
    let b = Pose::new(-5.0, -5.0, std::f64::consts::FRAC_PI_2);
    let mut rb = robot("b", b, Drive::straight(&b, 0.5, length_m).unwrap(), 0.004);
    rb.sensors.camera = Some(camera(10.0, 10.0, 0.0));
    sim(&world, vec![robot("a", a, Drive::straight(&a, 1.0, None).unwrap(), 0.004), rb], cfg(duration_ns))
}

#[test]
fn one_instant_runs_physics_then_sensors_then_control_then_log_then_end() {
    // Find the tick at which robot 0's contact with the wall starts.
    let mut probe = wall_and_camera(None, 10_000 * MS);
    let mut contacts = Recorder::wanting(EventMask::CONTACT);
    probe.run(0, &mut contacts).unwrap();
    let (tc, _) = contacts.events().find(|(_, e)| e.robot == 0).expect("robot 0 reaches the wall");
    // The same run with robot 1's drive ending at that tick (0.5 m/s, so the length is exact)
    // and the run ending there: everything before tc is unchanged.
    let length_m = 0.5 * tc.as_secs_f64();
    let mut s = wall_and_camera(Some(length_m), tc.as_nanos());
    let mut rec = Recorder::new(Interests::EVENTS);
    s.run(0, &mut rec).unwrap();

    let at_tc: Vec<&Call> = rec.calls.iter().filter(|(t, _)| *t == tc).map(|(_, c)| c).collect();
    let order: Vec<String> = at_tc
        .iter()
        .map(|c| match c {
            Call::Event(e) => format!("{} {}", kind_name(&e.kind), e.robot),
            Call::Sample { robot, .. } => format!("sample {robot}"),
            Call::End => "end".into(),
        })
        .collect();
    // Physics (contact), sensor (the camera at the encoder sample), control (the drive
    // finishing), log (every robot's sample, taken at the end time) and the end, last.
    assert_eq!(order, ["contact 0", "landmark 1", "finished 1", "sample 0", "sample 1", "end"]);
    assert_eq!(rec.calls.last().map(|c| c.0), Some(tc));

    // The camera read the truth after the physics step of tc (robot 1 is still moving then).
    let Some(Call::Event(SimEvent { kind: EventKind::LandmarkDetected { truth, .. }, .. })) = at_tc.get(1) else {
        unreachable!()
    };
    let Some(Call::Sample { truth: sampled, command, .. }) = at_tc.get(4) else { unreachable!() };
    assert_eq!(truth, sampled);
    let samples = rec.samples(1);
    let Some((_, Call::Sample { truth: before, command: previous_command, .. })) = samples.iter().rev().nth(1) else {
        unreachable!()
    };
    assert_ne!(before, sampled, "robot 1 moved during the last tick");
    // The sample reports the command control computed at that instant: 0 once finished, and
    // the drive's speed at t = 0 (control runs before the first sample).
    assert_eq!((*previous_command, *command), ((0.5, 0.0), (0.0, 0.0)));
    let first = rec.samples(1).into_iter().next().expect("a first sample");
    assert!(matches!(first, (SimTime::ZERO, Call::Sample { command: (0.5, _), .. })), "{first:?}");
    // The sample at tc holds the estimates after the encoder sample (and fix) of tc: nothing
    // changes them later at that instant.
    for robot in [0, 1] {
        let Some(Call::Sample { estimates, .. }) = at_tc.get(3 + robot) else { unreachable!() };
        assert_eq!(*estimates, s.estimates(robot));
    }
}

#[test]
fn an_encoder_sample_reads_the_motion_up_to_the_physics_step_of_its_instant() {
    // Noise-free encoders: the reading is the true motion. Had the sample at 10 ms run before
    // that instant's physics step, it would read no motion at all.
    let world = arena(10.0, 10.0);
    let start = Pose::new(0.0, 0.0, 0.3);
    let r = robot("r", start, Drive::circle(&start, 1.0, 0.5, false).unwrap(), 0.0);
    let body = r.body.clone();
    let mut s = sim(&world, vec![r], cfg(100 * MS));
    s.run_until(SimTime(10 * MS), 0, &mut crate::NullSink).unwrap();
    let moved = s.true_pose(0);
    let reading = s.robots[0].last_encoder_reading().expect("a sample at 10 ms");
    assert_eq!(reading, body.true_input(&start, &moved, 0.01));
    let locus_robots::kinematics::OdometryInput::Wheels { left_m, right_m } = reading else { unreachable!() };
    assert!(left_m > 0.004 && right_m > left_m, "0.5 m/s turning left for 10 ms: {reading:?}");
}

#[test]
fn a_run_that_stops_when_drives_finish_samples_its_end_once() {
    let world = arena(10.0, 10.0);
    let start = Pose::new(0.0, 0.0, 0.0);
    // 0.5 m at 0.5 m/s: finished at the control tick of 1 s.
    let r = robot("r", start, Drive::straight(&start, 0.5, Some(0.5)).unwrap(), 0.004);
    let mut s = sim(&world, vec![r], SimConfig { stop_when_drives_finish: true, ..cfg(60_000 * MS) });
    let mut rec = Recorder::new(Interests::EVENTS);
    let report = s.run(0, &mut rec).unwrap();
    let end = SimTime(1_000 * MS);
    assert_eq!(report.end_time, end);
    let tail: Vec<&Call> = rec.calls.iter().filter(|(t, _)| *t == end).map(|(_, c)| c).collect();
    assert!(
        matches!(tail.as_slice(), [Call::Event(e), Call::Sample { robot: 0, .. }, Call::End] if e.kind == EventKind::DriveFinished),
        "{tail:?}"
    );
}

/// Three noisy robots, two of them colliding, one with a camera that misses half the time.
fn busy(seed: u64) -> (RunReport, Recorder) {
    let world = arena(10.0, 10.0);
    let a = Pose::new(-2.0, 0.0, 0.0);
    let b = Pose::new(2.0, 0.0, std::f64::consts::PI);
    let c = Pose::new(0.0, -5.0, 0.0);
    let mut rc = robot("c", c, Drive::figure_eight(&c, 1.0, 0.5).unwrap(), 0.004);
    rc.sensors.camera = Some(camera(10.0, 10.0, 0.5));
    let robots = vec![
        robot("a", a, Drive::straight(&a, 0.5, None).unwrap(), 0.004),
        robot("b", b, Drive::straight(&b, 0.5, None).unwrap(), 0.004),
        rc,
    ];
    let mut s = sim(&world, robots, SimConfig { seed, ..cfg(5_000 * MS) });
    let mut rec = Recorder::new(Interests::EVENTS);
    (s.run(0, &mut rec).unwrap(), rec)
}

#[test]
fn the_same_seed_gives_the_same_events_and_samples() {
    let (ra, a) = busy(3);
    let (rb, b) = busy(3);
    assert_eq!(ra, rb);
    assert_eq!(a.fingerprint(), b.fingerprint());
    let kinds: BTreeSet<&str> = a.events().map(|(_, e)| kind_name(&e.kind)).collect();
    assert_eq!(kinds, BTreeSet::from(["contact", "landmark"]), "the run has something to reproduce");
    let (_, c) = busy(4);
    assert_ne!(a.fingerprint(), c.fingerprint(), "another seed, other noise");
}

/// `n` robots of radius 0.1 m on a 0.3 m grid in a 40 x 20 m box, circling (so neighbours
/// also touch), each with a camera that misses 30 % of the time; 20 ms of simulated time (two encoder
/// samples: the second starts from the state the chunked first one left).
fn fleet(n: usize, threads: usize) -> Recorder {
    let (hx, hy) = (20.0, 10.0);
    let world = arena(hx, hy);
    let cam = camera(hx, hy, 0.3);
    let robots = (0..n)
        .map(|i| {
            let start = Pose::new(-19.5 + (i % 128) as f64 * 0.3, -9.5 + (i / 128) as f64 * 0.3, 0.3 * i as f64);
            let mut r = robot(&format!("r{i}"), start, Drive::circle(&start, 0.25, 0.05, i % 2 == 0).unwrap(), 0.004);
            r.body = unicycle(0.004, 0.2);
            r.estimators = vec![EstimatorSpec::Ekf];
            r.sensors.camera = Some(cam.clone());
            r
        })
        .collect();
    let mut s = sim(&world, robots, SimConfig { threads, seed: 11, ..cfg(20 * MS) });
    let mut rec = Recorder::new(Interests::EVENTS);
    s.run(0, &mut rec).unwrap();
    rec
}

#[test]
fn thread_counts_do_not_change_a_run_split_into_chunks() {
    // 4 chunks of MIN_ROBOTS_PER_THREAD_ODOMETRY for the encoder samples and the camera pass, 2 for control.
    let n = 4 * parallel::MIN_ROBOTS_PER_THREAD_ODOMETRY;
    assert!(n / parallel::MIN_ROBOTS_PER_THREAD_CONTROL >= 2, "control is split too");
    let one = fleet(n, 1);
    let four = fleet(n, 4);
    let detections = one.events().filter(|(_, e)| matches!(e.kind, EventKind::LandmarkDetected { .. })).count();
    // 2 encoder samples x 8192 robots, 70 % detected: far from none and from all of them.
    assert!(detections > n && detections < 2 * n, "{detections} detections");
    assert_eq!(one.calls.len(), four.calls.len());
    assert!(one.fingerprint() == four.fingerprint(), "bitwise the same calls in the same order");
}

/// `n` robots much as in [`fleet`] (but 2 mm apart) without sensors (so nothing reads an estimator between an
/// encoder sample and the next physics step), logged every 50 ms and some driving straight
/// lines that end mid-run (all of them, and the run with the last, when `stop_when_done`),
/// over 230 ms, into a sink that wants `wants`; returns its calls and whether the predicts
/// were deferred beside the physics step.
fn fleet_without_sensors(n: usize, threads: usize, wants: Interests, stop_when_done: bool) -> (Recorder, bool) {
    let world = arena(20.0, 10.0);
    let robots = (0..n)
        .map(|i| {
            // 2 mm apart: neighbours heading at each other touch within the run.
            let start = Pose::new(-19.5 + (i % 128) as f64 * 0.202, -9.5 + (i / 128) as f64 * 0.202, 0.3 * i as f64);
            let drive = if stop_when_done {
                Drive::straight(&start, 0.1, Some(0.001 * (1 + i % 13) as f64)).unwrap()
            } else if i % 7 == 0 {
                Drive::straight(&start, 0.1, Some(0.012)).unwrap()
            } else {
                Drive::circle(&start, 0.25, 0.1, i % 2 == 0).unwrap()
            };
            let mut r = robot(&format!("r{i}"), start, drive, 0.004);
            r.body = unicycle(0.004, 0.2);
            r
        })
        .collect();
    let config = SimConfig {
        threads,
        seed: 11,
        log_period_ns: 50 * MS,
        stop_when_drives_finish: stop_when_done,
        ..cfg(230 * MS)
    };
    let mut s = sim(&world, robots, config);
    let mut rec = Recorder::new(wants);
    s.run(0, &mut rec).unwrap();
    (rec, s.defer_predicts)
}

#[test]
fn predicts_deferred_beside_the_physics_step_give_the_serial_run() {
    let n = 2 * MIN_ROBOTS_DEFERRED_PREDICTS;
    let wants = Interests { planned_paths: false, events: EventMask::CONTACT.union(EventMask::DRIVE_FINISHED) };
    let (one, deferred_one) = fleet_without_sensors(n, 1, wants, false);
    assert!(!deferred_one, "one thread has nothing to overlap");
    let finished = one.events().filter(|(_, e)| matches!(e.kind, EventKind::DriveFinished)).count();
    assert!(finished > 0, "some drives finish mid-run (a flush point)");
    assert!(one.events().any(|(_, e)| matches!(e.kind, EventKind::Contact { .. })), "neighbours touch");
    for threads in [2, 3] {
        let (many, deferred) = fleet_without_sensors(n, threads, wants, false);
        assert!(deferred, "{threads} threads defer the predicts");
        assert!(one.fingerprint() == many.fingerprint(), "{threads} threads: bitwise the same calls in the same order");
    }
    // A run that ends when the last drive does (130 ms in): it ends at the same instant.
    let (one, _) = fleet_without_sensors(n, 1, wants, true);
    let (two, deferred) = fleet_without_sensors(n, 2, wants, true);
    assert!(deferred);
    assert!(matches!(one.calls.last(), Some((t, Call::End)) if *t < SimTime(230 * MS)), "the drives end the run");
    assert!(one.fingerprint() == two.fingerprint(), "bitwise the same calls in the same order");
    // Numerics events are sent at the sample: a sink that wants them keeps the serial order.
    let (_, deferred) = fleet_without_sensors(n, 2, Interests::EVENTS, false);
    assert!(!deferred, "numerics events are wanted");
}

#[test]
fn the_engine_sends_a_sink_only_the_kinds_it_asked_for_and_the_run_does_not_change() {
    // Contacts (robot 0 at the wall), detections and a finished drive (robot 1).
    let run = |events: EventMask| {
        let mut s = wall_and_camera(Some(2.0), 6_000 * MS);
        let mut rec = Recorder::wanting(events);
        s.run(0, &mut rec).unwrap();
        rec
    };
    let all = run(EventMask::ALL);
    let count = |r: &Recorder, kind: &str| r.events().filter(|(_, e)| kind_name(&e.kind) == kind).count();
    assert!(count(&all, "contact") > 0 && count(&all, "landmark") > 100 && count(&all, "finished") == 1);
    for wants in [EventMask::NONE, EventMask::CONTACT, EventMask::LANDMARK_DETECTED.union(EventMask::DRIVE_FINISHED)] {
        // `Recorder::event` panics on a kind it did not ask for.
        let some = run(wants);
        let expected: Vec<(SimTime, Call)> = all
            .calls
            .iter()
            .filter(|(_, c)| !matches!(c, Call::Event(e) if !wants.contains(e.kind.mask())))
            .cloned()
            .collect();
        assert_eq!(format!("{:?}", some.calls), format!("{expected:?}"), "{wants:?}");
    }
}

#[test]
fn planned_paths_are_filled_only_for_a_sink_that_asks() {
    let world = arena(10.0, 10.0);
    let a = Pose::new(0.0, 0.0, 0.0);
    let b = Pose::new(0.0, 3.0, 0.0);
    let robots = vec![
        robot("a", a, Drive::straight(&a, 0.5, Some(2.0)).unwrap(), 0.004),
        robot("b", b, Drive::circle(&b, 1.0, 0.5, false).unwrap(), 0.004),
    ];
    let begun = |planned_paths: bool| {
        let mut s = sim(&world, robots.clone(), cfg(10 * MS));
        let mut rec = Recorder::new(Interests { planned_paths, events: EventMask::NONE });
        s.run(0, &mut rec).unwrap();
        assert!(s.robot_infos().iter().all(|i| i.planned_path.is_empty()), "kept only for begin_run");
        let want: Vec<Vec<[f64; 2]>> = (0..2).map(|i| s.planned_path(i)).collect();
        assert_eq!(rec.begun.len(), 1, "begin_run once");
        (rec.begun.remove(0), want)
    };
    let (infos, want) = begun(true);
    assert_eq!(infos.iter().map(|i| i.planned_path.clone()).collect::<Vec<_>>(), want);
    assert_eq!((want[0].clone(), want[1].len()), (vec![[0.0, 0.0], [2.0, 0.0]], 361));
    let (infos, _) = begun(false);
    assert!(infos.iter().all(|i| i.planned_path.is_empty()));
    assert_eq!(infos.iter().map(|i| i.estimators.clone()).collect::<Vec<_>>(), vec![vec!["ekf", "ukf"]; 2]);
}

#[test]
fn a_landmark_detection_reports_the_prediction_it_corrected() {
    let world = arena(10.0, 10.0);
    let start = Pose::new(-5.0, -5.0, 0.5);
    let mut r = robot("r", start, Drive::figure_eight(&start, 1.0, 0.5).unwrap(), 0.004);
    r.sensors.camera = Some(camera(10.0, 10.0, 0.0));
    let body = r.body.clone();
    let mut s = sim(&world, vec![r], cfg(1_000 * MS));
    let mut rec = Recorder::wanting(EventMask::LANDMARK_DETECTED);
    // Step to just before the sample of 500 ms, then through it.
    let t = SimTime(500 * MS);
    s.run_until(SimTime(t.0 - 1), 0, &mut rec).unwrap();
    let mut predicted = s.robots[0].estimators.clone();
    rec.calls.clear();
    s.run_until(t, 0, &mut rec).unwrap();
    let reading = s.robots[0].last_encoder_reading().expect("a reading at 500 ms");
    for e in &mut predicted {
        e.predict(&body, &reading).unwrap();
    }
    let predicted: Vec<EstimateSample> =
        predicted.iter().map(|e| EstimateSample { pose: e.pose(), covariance: e.covariance() }).collect();
    let events: Vec<(SimTime, &SimEvent)> = rec.events().collect();
    let [(at, SimEvent { robot: 0, kind: EventKind::LandmarkDetected { before, truth, .. } })] = events.as_slice()
    else {
        panic!("one detection at 500 ms: {events:?}")
    };
    assert_eq!((*at, *truth), (t, s.true_pose(0)));
    assert_eq!(*before, predicted, "the beliefs after the prediction, before the fix");
    assert_ne!(s.estimates(0), *before, "the fix moved them");
}

/// An EKF-only robot in the built-in `uwb_arena` ranging 5 times a second (ideal clocks).
fn ranging(duration_ns: u64) -> Simulation {
    let world = Arc::new(World::builtin("uwb_arena").expect("built-in world"));
    let radio = RadioConfig {
        phy: Phy { data_rate: DataRate::Mbps6_8, prf: Prf::Mhz64, preamble_symbols: 128 },
        twr: TwrScheme::SsTwr,
        reply_delay_ns: 338_462,
        access: Access::Aloha,
        range_max_m: 20.0,
        capture_threshold_db: None,
        path_loss_exponent: 2.0,
        errors: RangeErrorModel {
            variance_m2: 0.01,
            clock_offset_ppm: 0.0,
            nlos_bias_m: 0.3,
            nlos_extra_variance_m2: 0.01,
        },
        energy: EnergyModel::default(),
        anchors: world.anchors().iter().map(|a| a.position).collect(),
        retry_backoff_ns: None,
    };
    let start = Pose::new(-4.5, -1.8, 0.0);
    let mut r = robot("r", start, Drive::straight(&start, 0.5, Some(3.0)).unwrap(), 0.004);
    // The EKF alone: an encoder sample over no motion leaves it exactly as it was (see the
    // test below).
    r.estimators = vec![EstimatorSpec::Ekf];
    r.initial_covariance = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.0025));
    r.sensors.tag = Some(TagConfig { trigger: TriggerSpec::Periodic { f_hz: 5.0 } });
    sim(&world, vec![r], SimConfig { seed: 5, radio: Some(Arc::new(radio)), ..cfg(duration_ns) })
}

#[test]
fn a_ranging_round_reports_the_beliefs_just_before_its_fusion() {
    let mut s = ranging(2_000 * MS);
    let mut rec = Recorder::wanting(EventMask::RANGING_DONE);
    s.run(0, &mut rec).unwrap();
    let done: Vec<(SimTime, usize, Vec<EstimateSample>)> = rec
        .events()
        .filter_map(|(t, e)| match &e.kind {
            EventKind::RangingDone { ranges, before, .. } => Some((t, *ranges, before.clone())),
            _ => None,
        })
        .collect();
    assert!(done.len() >= 8, "5 Hz for 2 s: {} rounds", done.len());
    // One belief per estimator when ranges were fused, none when nothing was.
    assert!(done.iter().all(|(_, ranges, before)| before.len() == usize::from(*ranges > 0)), "{done:?}");
    // A round ends between physics ticks: the truth has not moved since the last encoder
    // sample, so bringing the EKF to the round's end predicts over no motion, which leaves it
    // exactly as it was. The snapshot is then the beliefs of one nanosecond earlier.
    let (t, _, before) = done.iter().find(|(t, r, _)| *r > 0 && t.0 % (10 * MS) != 0).expect("a round off the ticks");
    let mut twin = ranging(2_000 * MS);
    twin.run_until(SimTime(t.0 - 1), 0, &mut crate::NullSink).unwrap();
    assert_eq!(twin.estimates(0), *before);
    twin.run_until(*t, 0, &mut crate::NullSink).unwrap();
    let after = twin.estimates(0);
    assert!(after[0].covariance.trace() < before[0].covariance.trace(), "the ranges were fused after the snapshot");
}

#[test]
fn a_tracked_drive_is_controlled_on_the_truth_of_its_tick() {
    let world = arena(10.0, 10.0);
    let plan = Pose::new(-3.0, 0.0, 0.0);
    let limits = SpeedLimits { max_speed_mps: 1.0, max_forward_accel_mps2: 0.5, max_lateral_accel_mps2: 0.5 };
    let drive = Drive::waypoints(&plan, &[[0.0, 0.0], [0.0, 3.0]], limits, 0.5).unwrap();
    // Started 10 cm off its plan, with an estimate off the truth by the initial error: the
    // tracking law's command depends on where the robot truly is, and not on the estimate.
    let start = Pose::new(-3.0, 0.1, 0.0);
    let mut r = robot("r", start, drive.clone(), 0.004);
    r.initial_covariance = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.01));
    let mut s = sim(&world, vec![r], cfg(3_000 * MS));
    let mut rec = Recorder::new(Interests::NONE);
    s.run(0, &mut rec).unwrap();
    let samples = rec.samples(0);
    assert_eq!(samples.len(), 301, "a sample per control tick, 0 to 3 s");
    let mut on_plan_differs = 0;
    for (t, c) in samples {
        let Call::Sample { truth, estimates, command, .. } = c else { unreachable!() };
        let mut d = drive.clone();
        let expected = d.command(t.as_secs_f64(), truth);
        assert_eq!(*command, (expected.v_mps, expected.omega_radps), "at {t}");
        assert_ne!(estimates[0].pose, *truth);
        let planned = d.command(t.as_secs_f64(), &d.reference(t.as_secs_f64()).pose);
        on_plan_differs += usize::from(planned != expected);
    }
    assert!(on_plan_differs > 250, "the feedback acted on the 10 cm offset ({on_plan_differs} ticks)");
}

/// A camera with a reading period (thesis 5.3's `Delta t`) is read at the first encoder
/// sample at least that long after its last reading, not at every sample.
#[test]
fn a_camera_with_a_reading_period_is_read_that_often() {
    let detections = |period_ns: u64| {
        let world = arena(10.0, 10.0);
        let b = Pose::new(-5.0, -5.0, std::f64::consts::FRAC_PI_2);
        let mut rb = robot("b", b, Drive::straight(&b, 0.5, None).unwrap(), 0.004);
        rb.sensors.camera = Some(CameraConfig { reading_period_ns: period_ns, ..camera(10.0, 10.0, 0.0) });
        let mut s = sim(&world, vec![rb], cfg(2000 * MS));
        let mut rec = Recorder::wanting(EventMask::LANDMARK_DETECTED);
        s.run(0, &mut rec).unwrap();
        rec.events().map(|(t, _)| t.0).collect::<Vec<u64>>()
    };
    let every = detections(0);
    assert_eq!(every.len(), 200, "a landmark is always in view: one fix per 10 ms encoder sample");
    let slow = detections(250 * MS);
    assert_eq!(slow, (0..8).map(|k| 10 * MS + k * 250 * MS).collect::<Vec<_>>(), "{slow:?}");
}

/// The control seam holds every command within the body's turn limits, from rest: a figure
/// eight asks for 0.5 rad/s at once and flips to -0.5 rad/s at each lobe's end; the robot
/// reaches them at the body's 3.2 rad/s^2 (0.032 rad/s per 10 ms control period), and the
/// log samples carry the command applied, not the one asked for.
#[test]
fn commands_reach_the_body_within_its_turn_limits() {
    let world = arena(10.0, 10.0);
    let start = Pose::new(0.0, -1.0, 0.0);
    let drive = Drive::figure_eight(&start, 1.0, 0.5).unwrap();
    // One lobe takes 2 pi r / v = 4 pi s: run past the first flip.
    let mut s = sim(&world, vec![robot("r", start, drive, 0.0)], cfg(14_000 * MS));
    let mut rec = Recorder::new(Interests::NONE);
    s.run(0, &mut rec).unwrap();
    let omega: Vec<(f64, f64)> = rec
        .samples(0)
        .iter()
        .map(|(t, c)| {
            let Call::Sample { command, .. } = c else { unreachable!() };
            (t.as_secs_f64(), command.1)
        })
        .collect();
    let step = 3.2 * 0.01;
    for (k, w) in omega.iter().enumerate() {
        assert!(w.1.abs() <= 3.0, "{w:?}");
        let prev = if k == 0 { 0.0 } else { omega[k - 1].1 };
        assert!((w.1 - prev).abs() <= step + 1e-12, "omega {prev} -> {} at {} s", w.1, w.0);
    }
    // From rest: +0.032 per tick up to 0.5 (16 ticks: 0.512 is cut at 0.5).
    assert!((omega[0].1 - step).abs() < 1e-12 && (omega[9].1 - 10.0 * step).abs() < 1e-12);
    assert_eq!(omega[15].1, 0.5);
    // The flip at 4 pi s is ramped: 1 rad/s takes 32 ticks, not one.
    let flip = omega.iter().position(|w| w.0 > 4.0 * std::f64::consts::PI).expect("past the first lobe");
    assert_eq!(omega[flip - 1].1, 0.5);
    for k in 0..31 {
        let want = 0.5 - (k + 1) as f64 * step;
        assert!((omega[flip + k].1 - want).abs() < 1e-9, "{:?} at tick {k} of the flip", omega[flip + k]);
    }
    assert_eq!(omega[flip + 31].1, -0.5);
}

mod faults {
    //! Each fault's effect where its model lives, and its count.
    use super::*;
    use crate::faults::{Fault, FaultKind, FaultPlan, Window};
    use crate::telemetry::NullSink;
    use locus_robots::kinematics::OdometryInput;

    fn plan(kind: FaultKind, from_ms: u64, to_ms: u64) -> Arc<FaultPlan> {
        let window = Window { from_ns: from_ms * MS, to_ns: to_ms * MS };
        Arc::new(FaultPlan { faults: vec![Fault { kind, window, robots: None }], told: false })
    }

    /// A noise-free unicycle (k = 0: a reading is the true wheel motion, or the slip's
    /// over-reading of it) drives along +x at 1 m/s from x = -5 through a slip zone over
    /// x in [-3, -1] (slip 0.25, active the whole run): inside, the encoders' travel is the
    /// body's divided by 0.75; outside, the same.
    #[test]
    fn a_slip_zone_makes_the_encoders_over_read_inside_it_only() {
        let world = arena(10.0, 10.0);
        let start = Pose::new(-5.0, 0.0, 0.0);
        let r = robot("r", start, Drive::straight(&start, 1.0, None).unwrap(), 0.0);
        let zone = vec![[-3.0, -2.0], [-1.0, -2.0], [-1.0, 2.0], [-3.0, 2.0]];
        let faults = plan(FaultKind::SlipZone { polygon: zone, slip: 0.25 }, 0, 10_000);
        let mut s = sim(&world, vec![r], SimConfig { faults, ..cfg(5_000 * MS) });
        let (mut inside, mut outside) = (0, 0);
        let mut last = s.true_pose(0);
        for k in 1..=400 {
            s.run_until(SimTime(k * 10 * MS), 0, &mut NullSink).unwrap();
            let now = s.true_pose(0);
            let travel = (now.x_m - last.x_m).hypot(now.y_m - last.y_m);
            let Some(OdometryInput::Wheels { left_m, right_m }) = s.robots[0].last_encoder_reading() else {
                panic!("wheel readings")
            };
            let read = 0.5 * (left_m + right_m);
            if travel > 1e-3 {
                if now.x_m > -3.0 && now.x_m < -1.0 {
                    assert!((read * 0.75 - travel).abs() < 1e-9, "inside: read {read}, travelled {travel}");
                    inside += 1;
                } else if now.x_m < -3.0 || now.x_m > -1.0 {
                    assert!((read - travel).abs() < 1e-9, "outside: read {read}, travelled {travel}");
                    outside += 1;
                }
            }
            last = now;
        }
        assert!(inside > 150 && outside > 150, "inside {inside}, outside {outside}");
        let report = s.report();
        // Samples straddling the zone's edges count too (the end of the interval decides).
        let effects = report.faults[0].effects;
        assert!(effects >= inside as u64 && effects <= inside as u64 + 2, "{effects} vs {inside}");
        assert_eq!(report.faults[0].robots_affected, 1);
    }

    /// Robot b's camera sees a landmark at every encoder sample (100 Hz); blacked out over
    /// [200, 600) ms it detects none there, every one outside, and the fault counts the 40
    /// suppressed readings. The run's events include the window's start and end.
    #[test]
    fn a_camera_blackout_suppresses_every_detection_in_its_window() {
        let world = arena(10.0, 10.0);
        let b = Pose::new(-5.0, -5.0, std::f64::consts::FRAC_PI_2);
        let mut rb = robot("b", b, Drive::straight(&b, 0.5, None).unwrap(), 0.004);
        rb.sensors.camera = Some(camera(10.0, 10.0, 0.0));
        let faults = plan(FaultKind::CameraBlackout, 200, 600);
        let mut s = sim(&world, vec![rb], SimConfig { faults, ..cfg(1_000 * MS) });
        let mut rec = Recorder::wanting(
            EventMask::LANDMARK_DETECTED.union(EventMask::FAULT_STARTED).union(EventMask::FAULT_ENDED),
        );
        let report = s.run(0, &mut rec).unwrap();
        let times: Vec<u64> = rec
            .events()
            .filter(|(_, e)| matches!(e.kind, EventKind::LandmarkDetected { .. }))
            .map(|(t, _)| t.0 / MS)
            .collect();
        assert!(times.iter().all(|t| *t < 200 || *t >= 600), "{times:?}");
        assert_eq!(times.len(), 100 - 40);
        assert_eq!(report.faults[0].effects, 40);
        let bounds: Vec<(u64, &str)> = rec
            .events()
            .filter_map(|(t, e)| match e.kind {
                EventKind::FaultStarted { kind, .. } => Some((t.0 / MS, kind)),
                EventKind::FaultEnded { kind, .. } => Some((t.0 / MS, kind)),
                _ => None,
            })
            .collect();
        assert_eq!(bounds, vec![(200, "camera_blackout"), (600, "camera_blackout")]);
        assert_eq!(report.faults[0].active_ns, 400 * MS);
    }

    /// Occluding every landmark of the deployment over [0, 500) ms leaves no detection there.
    #[test]
    fn occluded_landmarks_are_not_detected() {
        let world = arena(10.0, 10.0);
        let b = Pose::new(-5.0, -5.0, std::f64::consts::FRAC_PI_2);
        let mut rb = robot("b", b, Drive::straight(&b, 0.5, None).unwrap(), 0.004);
        rb.sensors.camera = Some(camera(10.0, 10.0, 0.0));
        let faults = plan(FaultKind::LandmarkOcclusion { landmarks: (0..400).collect() }, 0, 500);
        let mut s = sim(&world, vec![rb], SimConfig { faults, ..cfg(1_000 * MS) });
        let mut rec = Recorder::wanting(EventMask::LANDMARK_DETECTED);
        let report = s.run(0, &mut rec).unwrap();
        let times: Vec<u64> = rec.events().map(|(t, _)| t.0 / MS).collect();
        assert!(times.iter().all(|t| *t >= 500) && times.len() == 51, "{times:?}");
        assert!(report.faults[0].effects >= 50, "at least one landmark hidden per sample");
    }

    /// A robot stopped over [500, 1000) ms stays where it was, then drives on; the fault
    /// counts the 50 physics ticks it held.
    #[test]
    fn a_collision_stop_holds_the_body_still() {
        let world = arena(10.0, 10.0);
        let a = Pose::new(-5.0, 0.0, 0.0);
        let r = robot("a", a, Drive::straight(&a, 1.0, None).unwrap(), 0.004);
        let faults = plan(FaultKind::CollisionStop, 500, 1_000);
        let mut s = sim(&world, vec![r], SimConfig { faults, ..cfg(2_000 * MS) });
        s.run_until(SimTime(510 * MS), 0, &mut NullSink).unwrap();
        let held = s.true_pose(0);
        s.run_until(SimTime(1_000 * MS), 0, &mut NullSink).unwrap();
        let p = s.true_pose(0);
        assert!((p.x_m - held.x_m).hypot(p.y_m - held.y_m) < 1e-6, "{held:?} -> {p:?}");
        let report = s.run(0, &mut NullSink).unwrap();
        assert!(s.true_pose(0).x_m > held.x_m + 0.5, "it drives on after the stop");
        assert_eq!(report.faults[0].effects, 50);
    }

    fn ranging_with(faults: Arc<FaultPlan>, duration_ns: u64) -> Simulation {
        let s = ranging(duration_ns);
        let world = s.world.clone();
        let robots = vec![{
            let start = Pose::new(-4.5, -1.8, 0.0);
            let mut r = robot("r", start, Drive::straight(&start, 0.5, Some(3.0)).unwrap(), 0.004);
            r.estimators = vec![EstimatorSpec::Ekf];
            r.initial_covariance = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.0025));
            r.sensors.tag = Some(TagConfig { trigger: TriggerSpec::Periodic { f_hz: 5.0 } });
            r
        }];
        sim(&world, robots, SimConfig { faults, ..s.cfg.clone() })
    }

    /// Every exchange's range, `(time ms, anchor, range)`.
    fn exchanges(s: &mut Simulation) -> Vec<(u64, usize, Option<f64>, [f64; 2])> {
        let mut rec = Recorder::wanting(EventMask::RANGING);
        s.run(0, &mut rec).unwrap();
        rec.events()
            .filter_map(|(t, e)| match e.kind {
                EventKind::Ranging { anchor, range_m, tag_position, .. } => {
                    Some((t.0 / MS, anchor, range_m, tag_position))
                }
                _ => None,
            })
            .collect()
    }

    /// Anchor 0 in an outage over [1, 3) s: every exchange with it that starts there is lost,
    /// every other one (no collisions: one tag) gives a range, and the fault counts exactly the
    /// lost polls.
    #[test]
    fn an_anchor_outage_drops_exactly_its_frames_in_the_window() {
        let mut s = ranging_with(plan(FaultKind::AnchorOutage { anchors: vec![0] }, 1_000, 3_000), 4_000 * MS);
        let ex = exchanges(&mut s);
        // An exchange is reported ~1 ms after its poll ends; its poll decides.
        let lost: Vec<_> = ex.iter().filter(|e| e.2.is_none()).collect();
        assert!(lost.iter().all(|e| e.1 == 0 && e.0 >= 1_000 && e.0 <= 3_001), "{lost:?}");
        let in_window = ex.iter().filter(|e| e.1 == 0 && e.0 > 1_001 && e.0 < 3_000).count();
        assert!(in_window >= 9 && lost.len() >= in_window, "{in_window} exchanges with anchor 0 in the window");
        let report = s.report();
        assert_eq!(report.faults[0].effects, lost.len() as u64);
        let radio = s.radio_report().unwrap();
        assert_eq!(radio.tags[0].as_ref().unwrap().frames_lost_fault, lost.len() as u64);
    }

    /// Interference with p = 0.3 over the whole run: an SS-TWR exchange needs its poll and its
    /// response, so it gives a range with probability 0.49; the share of ranges lies within 4
    /// binomial standard errors of it.
    #[test]
    fn interference_loses_frames_at_its_probability() {
        let mut s = ranging_with(plan(FaultKind::RadioInterference { loss_probability: 0.3 }, 0, 100_000), 60_000 * MS);
        let ex = exchanges(&mut s);
        let n = ex.len() as f64;
        let ranges = ex.iter().filter(|e| e.2.is_some()).count() as f64;
        let sigma = (0.49 * 0.51 / n).sqrt();
        assert!(n > 1000.0 && (ranges / n - 0.49).abs() < 4.0 * sigma, "{ranges} of {n}");
        let lost = n - ranges;
        assert_eq!(s.report().faults[0].effects, lost as u64);
    }

    /// Told of the outage, the tag does not ask anchor 0 in its window (and loses nothing).
    #[test]
    fn a_told_tag_does_not_ask_an_anchor_in_an_outage() {
        let faults = plan(FaultKind::AnchorOutage { anchors: vec![0] }, 1_000, 3_000);
        let told = Arc::new(FaultPlan { told: true, ..(*faults).clone() });
        let mut s = ranging_with(told, 4_000 * MS);
        let ex = exchanges(&mut s);
        assert!(ex.iter().all(|e| !(e.1 == 0 && e.0 > 1_010 && e.0 < 3_000)), "anchor 0 asked in the window");
        assert!(ex.iter().filter(|e| e.1 == 0).count() >= 5, "anchor 0 is asked outside it");
        assert!(ex.iter().all(|e| e.2.is_some()), "nothing lost");
        assert_eq!(s.report().faults[0].effects, 0);
    }

    /// An NLOS burst of +1 m (no extra noise) on anchor 2 over [1, 3) s: its ranges there are
    /// the true distance + 1 m within the radio's noise (sigma 0.1 m; NLOS bias of walls at
    /// most 0.3 m + 4 sigma of the extra noise), the others are not biased.
    #[test]
    fn an_nlos_burst_biases_its_anchors_ranges_in_its_window() {
        let faults = plan(FaultKind::NlosBurst { anchors: vec![2], bias_m: 1.0, sigma_m: 0.0 }, 1_000, 3_000);
        let mut s = ranging_with(faults, 4_000 * MS);
        let anchor2 = s.cfg.radio.as_ref().unwrap().anchors[2];
        let ex = exchanges(&mut s);
        let mut biased = 0;
        for (t, a, r, pos) in &ex {
            let Some(r) = r else { continue };
            let d = (anchor2[0] - pos[0]).hypot(anchor2[1] - pos[1]);
            if *a == 2 && *t > 1_002 && *t < 3_000 {
                assert!((r - d - 1.0).abs() < 0.5, "t {t}: range {r}, distance {d}");
                biased += 1;
            } else if *a == 2 && (*t < 1_000 || *t > 3_002) {
                assert!((r - d).abs() < 0.9, "t {t}: range {r}, distance {d}");
            }
        }
        assert!(biased >= 9);
        assert!(s.report().faults[0].effects >= biased);
    }

    /// A fault naming an anchor that does not exist is refused with its field.
    #[test]
    fn a_fault_out_of_range_is_a_config_error() {
        let s = ranging(1_000 * MS);
        let faults = plan(FaultKind::AnchorOutage { anchors: vec![9] }, 0, 10);
        let err = Simulation::new(s.world.clone(), vec![], SimConfig { faults, ..s.cfg.clone() });
        assert!(matches!(err, Err(EngineError::Config { field, .. }) if field == "faults[0].anchors"));
    }
}
