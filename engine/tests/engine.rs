//! Engine integration tests: physics really stops robots, ground truth follows the commanded
//! unicycle exactly, runs are reproducible, and thread counts do not change results.

use locus_engine::{EventKind, NullSink, RobotConfig, RobotSample, SimConfig, SimEvent, SimTime, Simulation, Sink};
use locus_robots::{Body, Drive, EstimatorSpec, Pose, Unicycle};
use locus_worlds::World;
use locus_worlds::map::{Bounds, Wall, WorldMap};
use nalgebra::Matrix3;
use std::sync::Arc;

fn unicycle(k: f64) -> Body {
    Body::Unicycle(Unicycle {
        wheel_radius_left_m: 0.1,
        wheel_radius_right_m: 0.1,
        track_width_m: 0.4,
        k_left_sqrt_m: k,
        k_right_sqrt_m: k,
        encoder_ticks_per_rev: None,
        max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
        max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
    })
}

/// A 20 x 20 m box with 0.2 m walls; optionally a wall across x = `barrier_x`.
fn arena(barrier_x: Option<f64>) -> Arc<World> {
    let mut walls = vec![
        Wall { a: [-10.1, -10.0], b: [-10.1, 10.0], thickness_m: 0.2 },
        Wall { a: [10.1, -10.0], b: [10.1, 10.0], thickness_m: 0.2 },
        Wall { a: [-10.2, -10.1], b: [10.2, -10.1], thickness_m: 0.2 },
        Wall { a: [-10.2, 10.1], b: [10.2, 10.1], thickness_m: 0.2 },
    ];
    if let Some(x) = barrier_x {
        walls.push(Wall { a: [x, -5.0], b: [x, 5.0], thickness_m: 0.2 });
    }
    let map = WorldMap {
        name: "test_arena".into(),
        bounds: Bounds { min: [-10.2, -10.2], max: [10.2, 10.2] },
        walls,
        obstacles: vec![],
        anchors: vec![],
        rooms: vec![],
    };
    Arc::new(World::from_map(map).expect("valid test map"))
}

fn robot(name: &str, start: Pose, drive: Drive, k: f64) -> RobotConfig {
    RobotConfig {
        name: name.into(),
        body: unicycle(k),
        start,
        drive,
        estimators: vec![EstimatorSpec::Ekf, EstimatorSpec::ukf_default()],
        initial_covariance: Matrix3::from_diagonal(&nalgebra::Vector3::new(1e-4, 1e-4, 1e-4)),
        odometry_period_ns: 10_000_000,
        control_period_ns: 10_000_000,
        noise_entity: None,
        sensors: Default::default(),
    }
}

fn cfg(duration_s: f64) -> SimConfig {
    SimConfig { duration_ns: (duration_s * 1e9) as u64, ..SimConfig::default() }
}

/// One estimator's pose and covariance (column-major).
type Belief = (Pose, [f64; 9]);

#[derive(Default)]
struct Record {
    samples: Vec<(SimTime, usize, Pose, Vec<Belief>)>,
    contacts: Vec<(SimTime, usize, Option<usize>)>,
}

impl Sink for Record {
    fn sample(&mut self, t: SimTime, s: &RobotSample<'_>) {
        let est = s
            .estimates
            .iter()
            .map(|e| {
                let mut c = [0.0; 9];
                c.copy_from_slice(e.covariance.as_slice());
                (e.pose, c)
            })
            .collect();
        self.samples.push((t, s.robot, s.true_pose, est));
    }
    fn event(&mut self, t: SimTime, e: &SimEvent) {
        if let SimEvent { robot, kind: EventKind::Contact { other_robot } } = e {
            self.contacts.push((t, *robot, *other_robot));
        }
    }
}

#[test]
fn a_wall_stops_a_robot() {
    let world = arena(Some(3.0));
    let start = Pose::new(0.0, 0.0, 0.0);
    let drive = Drive::straight(&start, 1.0, None).unwrap();
    let mut sim = Simulation::new(world, vec![robot("r", start, drive, 0.0)], cfg(6.0)).unwrap();
    let mut rec = Record::default();
    let report = sim.run(0, &mut rec).unwrap();
    let p = sim.true_pose(0);
    // The wall's face is at x = 2.9 and the body radius is 0.2 m: the centre stops at 2.7 m,
    // up to rapier's contact tolerance (allowed penetration is a few mm at this scale).
    assert!(p.x_m < 2.72 && p.x_m > 2.6, "robot went through or stopped short: x = {}", p.x_m);
    assert!(p.y_m.abs() < 1e-6, "no lateral drift expected, y = {}", p.y_m);
    assert!(!rec.contacts.is_empty() && rec.contacts.iter().all(|c| c.1 == 0 && c.2.is_none()));
    assert_eq!(report.contacts, vec![rec.contacts.len() as u64]);
}

#[test]
fn two_robots_collide_head_on() {
    let world = arena(None);
    let a = Pose::new(-2.0, 0.0, 0.0);
    let b = Pose::new(2.0, 0.0, std::f64::consts::PI);
    let robots = vec![
        robot("a", a, Drive::straight(&a, 0.5, None).unwrap(), 0.0),
        robot("b", b, Drive::straight(&b, 0.5, None).unwrap(), 0.0),
    ];
    let mut sim = Simulation::new(world, robots, cfg(8.0)).unwrap();
    let mut rec = Record::default();
    sim.run(0, &mut rec).unwrap();
    let (pa, pb) = (sim.true_pose(0), sim.true_pose(1));
    // Bodies of radius 0.2 m pushing against each other: centres stay about 0.4 m apart.
    let gap = pb.x_m - pa.x_m;
    assert!(gap > 0.35 && gap < 0.45, "bodies should touch, not pass: gap {gap}");
    assert!(rec.contacts.iter().any(|c| c.1 == 0 && c.2 == Some(1)));
    assert!(rec.contacts.iter().any(|c| c.1 == 1 && c.2 == Some(0)));
}

#[test]
fn ground_truth_integrates_the_unicycle_exactly() {
    // A full circle of radius 1 m at 0.5 m/s takes 4 pi s; the engine's mid-step heading
    // makes every tick land on the arc, so the robot returns to its start up to the one tick
    // of quantisation of the end time (0.5 m/s * 10 ms = 5 mm) and rounding.
    let world = arena(None);
    let start = Pose::new(0.0, -1.0, 0.0);
    let drive = Drive::circle(&start, 1.0, 0.5, false).unwrap();
    let period_s = 4.0 * std::f64::consts::PI;
    // A body that reaches the circle's 0.5 rad/s in its first control period: with the default
    // 3.2 rad/s^2 it would ramp up over 0.16 s from rest and drive a circle displaced by ~4 cm
    // (the limiter's effect, tested in the core's unit tests), not the drive's circle.
    let mut r = robot("r", start, drive, 0.0);
    if let Body::Unicycle(u) = &mut r.body {
        u.max_angular_accel_radps2 = 100.0;
    }
    let mut sim = Simulation::new(world, vec![r], cfg(20.0)).unwrap();
    let mut max_radius_error: f64 = 0.0;
    struct Radius<'a>(&'a mut f64);
    impl Sink for Radius<'_> {
        fn sample(&mut self, _t: SimTime, s: &RobotSample<'_>) {
            let r = (s.true_pose.x_m.powi(2) + s.true_pose.y_m.powi(2)).sqrt();
            *self.0 = self.0.max((r - 1.0).abs());
        }
    }
    let until = SimTime::from_secs_f64((period_s / 0.01).round() * 0.01).unwrap();
    sim.run_until(until, 0, &mut Radius(&mut max_radius_error)).unwrap();
    let p = sim.true_pose(0);
    // Measured: about 1e-6 m after a full circle (rapier renormalises its rotation each step,
    // a ~1e-9 m effect per tick); 1e-5 m is three orders of magnitude below the odometry noise
    // of any study (k = 0.004 m^1/2 gives ~1e-3 m per metre driven).
    assert!(max_radius_error < 1e-5, "truth left the circle by {max_radius_error} m");
    let d = ((p.x_m - start.x_m).powi(2) + (p.y_m - start.y_m).powi(2)).sqrt();
    assert!(d < 5e-3, "did not close the circle: {d} m");
}

fn run_fleet(threads: usize, n: usize) -> Record {
    let world = arena(None);
    let mut robots = Vec::new();
    for i in 0..n {
        let (x, y) = (-9.5 + (i % 64) as f64 * 0.3, -9.5 + (i / 64) as f64 * 0.29);
        let start = Pose::new(x, y, 0.3 * i as f64);
        let drive = Drive::circle(&start, 0.25, 0.05, i % 2 == 0).unwrap();
        let mut r = robot(&format!("r{i}"), start, drive, 0.004);
        if let Body::Unicycle(u) = &mut r.body {
            u.track_width_m = 0.2; // radius 0.1 m: 4 200 bodies fit the 20 x 20 m box
        }
        robots.push(r);
    }
    let mut sim = Simulation::new(world, robots, SimConfig { threads, seed: 7, ..cfg(1.0) }).unwrap();
    let mut rec = Record::default();
    sim.run(0, &mut rec).unwrap();
    rec
}

#[test]
fn within_run_threads_do_not_change_results() {
    // 4 200 robots (0.05 m/s circles of 0.25 m on a 0.3 m grid, so they also collide): enough
    // for the engine to split encoder samples and control over 2 threads.
    let a = run_fleet(1, 4200);
    let b = run_fleet(2, 4200);
    assert_eq!(a.samples.len(), b.samples.len());
    for (x, y) in a.samples.iter().zip(&b.samples) {
        assert_eq!(format!("{x:?}"), format!("{y:?}"), "bitwise identical samples");
    }
}

#[test]
fn same_seed_same_run_different_seed_differs() {
    let mk = |seed: u64| {
        let world = arena(None);
        let start = Pose::new(0.0, 0.0, 0.0);
        let drive = Drive::figure_eight(&start, 1.0, 0.5).unwrap();
        let mut sim =
            Simulation::new(world, vec![robot("r", start, drive, 0.004)], SimConfig { seed, ..cfg(5.0) }).unwrap();
        let mut rec = Record::default();
        sim.run(0, &mut rec).unwrap();
        format!("{:?}", rec.samples)
    };
    assert_eq!(mk(1), mk(1));
    assert_ne!(mk(1), mk(2));
}

#[test]
fn estimators_share_the_odometry_noise() {
    // Common random numbers: the EKF alone and the EKF next to a UKF see the same readings,
    // so the EKF's estimates are identical whether or not the UKF runs.
    let world = arena(None);
    let start = Pose::new(0.0, 0.0, 0.0);
    let run = |estimators: Vec<EstimatorSpec>| {
        let drive = Drive::figure_eight(&start, 1.0, 0.5).unwrap();
        let mut r = robot("r", start, drive, 0.004);
        r.estimators = estimators;
        let mut sim = Simulation::new(world.clone(), vec![r], cfg(3.0)).unwrap();
        let mut rec = Record::default();
        sim.run(0, &mut rec).unwrap();
        rec.samples.iter().map(|s| s.3[0]).collect::<Vec<_>>()
    };
    assert_eq!(run(vec![EstimatorSpec::Ekf]), run(vec![EstimatorSpec::Ekf, EstimatorSpec::ukf_default()]));
}

#[test]
fn start_inside_a_wall_is_rejected() {
    let world = arena(Some(3.0));
    let start = Pose::new(3.05, 0.0, 0.0);
    let drive = Drive::straight(&start, 1.0, None).unwrap();
    let err = Simulation::new(world, vec![robot("r", start, drive, 0.0)], cfg(1.0)).err().expect("must fail");
    assert!(err.to_string().contains("not in free space"), "{err}");
}

#[test]
fn run_until_resumes_where_it_stopped() {
    let world = arena(None);
    let start = Pose::new(0.0, 0.0, 0.0);
    let mk = || {
        let drive = Drive::figure_eight(&start, 1.0, 0.5).unwrap();
        Simulation::new(world.clone(), vec![robot("r", start, drive, 0.004)], cfg(4.0)).unwrap()
    };
    let mut whole = mk();
    let mut rec_whole = Record::default();
    whole.run(0, &mut rec_whole).unwrap();
    let mut parts = mk();
    let mut rec_parts = Record::default();
    parts.run_until(SimTime::from_secs_f64(1.234).unwrap(), 0, &mut rec_parts).unwrap();
    assert!(!parts.is_finished());
    parts.run(0, &mut rec_parts).unwrap();
    assert!(parts.is_finished());
    assert_eq!(format!("{:?}", rec_whole.samples), format!("{:?}", rec_parts.samples));
    let _ = NullSink;
}

#[test]
fn builder_gives_robots_independent_noise() {
    let world = arena(None);
    let a = Pose::new(-2.0, 0.0, 0.0);
    let b = Pose::new(2.0, 3.0, 0.0);
    let body = unicycle(0.004);
    let mut sim = Simulation::builder(world)
        .seed(3)
        .duration_s(2.0)
        .robot(RobotConfig::new("a", body.clone(), a, Drive::straight(&a, 0.5, None).unwrap()))
        .robot(RobotConfig::new("b", body, b, Drive::straight(&b, 0.5, None).unwrap()))
        .build()
        .unwrap();
    sim.run(0, &mut NullSink).unwrap();
    // Same motion, same start offset in x: with independent encoder noise the estimate errors differ.
    let ea = sim.estimates(0)[0].pose.x_m - sim.true_pose(0).x_m;
    let eb = sim.estimates(1)[0].pose.x_m - sim.true_pose(1).x_m;
    assert_ne!(ea, eb);
    assert!(Simulation::builder(arena(None)).duration_s(f64::NAN).build().is_err());
}

#[test]
fn overlapping_starts_are_rejected() {
    let world = arena(None);
    let a = Pose::new(0.0, 0.0, 0.0);
    let b = Pose::new(0.3, 0.0, 0.0); // radius 0.2 m each: centres closer than 0.4 m overlap
    let c = Pose::new(5.0, 0.0, 0.0);
    let mk = |n: &str, p: Pose| robot(n, p, Drive::straight(&p, 0.5, None).unwrap(), 0.0);
    let err =
        Simulation::new(world.clone(), vec![mk("a", a), mk("c", c), mk("b", b)], cfg(1.0)).err().expect("overlap");
    assert!(err.to_string().contains("'a' and 'b'"), "{err}");
    assert!(Simulation::new(world, vec![mk("a", a), mk("c", c)], cfg(1.0)).is_ok());
}
