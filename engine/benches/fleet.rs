//! Fleet throughput: simulated robot-seconds per wall-second of the whole event loop.
//!
//! N unicycles (thesis 6.5 encoder noise, k = 0.004 m^1/2) drive figure eights on a grid of
//! cells wide enough that no two ever touch, in an open world closed by four perimeter walls.
//! Each robot has 100 Hz encoders feeding one UKF and a 100 Hz open-loop controller; physics
//! ticks every 10 ms and telemetry (10 Hz) goes to a [`NullSink`]. One iteration advances the
//! *same* simulation by [`SPAN_NS`] of simulated time (after a warm-up, so the robots are in
//! their steady figure-eight motion), and the throughput is declared as `N * span_s` elements,
//! so criterion's `elem/s` is robot-seconds per wall-second; divide by N for the real-time
//! factor.
//!
//! Run with `cargo bench -p locus-engine --bench fleet` (filter e.g. `-- 'n=10000'`).
//! Peak memory of one configuration: a fleet is built only when its benchmark runs, so
//! `/usr/bin/time -v <target>/release/deps/fleet-<hash> --bench 'threads=1/n=10000'` reports
//! the maximum resident set of that fleet alone (plus ~13 MB of process and criterion).

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, SamplingMode, Throughput, criterion_group};
use locus_engine::{NullSink, RobotConfig, SimTime, Simulation};
use locus_robots::estimators::EstimatorSpec;
use locus_robots::{Body, Drive, Pose, Unicycle};
use locus_worlds::{Bounds, Wall, World, WorldMap};
use nalgebra::{Matrix3, Vector3};

/// Simulated time advanced per iteration (1 s).
const SPAN_NS: u64 = 1_000_000_000;
/// Simulated warm-up before measuring (2 s), run once per simulation.
const WARM_UP_NS: u64 = 2_000_000_000;
/// Encoder, control and physics periods (100 Hz, 100 Hz, 10 ms).
const ODOMETRY_PERIOD_NS: u64 = 10_000_000;
const CONTROL_PERIOD_NS: u64 = 10_000_000;
const PHYSICS_TICK_NS: u64 = 10_000_000;
/// Telemetry sample period (10 Hz, as the shipped experiments), into a [`NullSink`].
const LOG_PERIOD_NS: u64 = 100_000_000;

/// Figure-eight lobe radius and speed (as in `experiments/quickstart.ron`).
const LOBE_RADIUS_M: f64 = 1.1;
const SPEED_MPS: f64 = 0.5;
/// Track width 0.4 m, so the collision disk has radius 0.2 m.
const TRACK_WIDTH_M: f64 = 0.4;
/// Grid cell. A figure eight starting at the cell centre heading +x has its lobe centres at
/// `(0, +-r)`: with the 0.2 m body it sweeps `+-(r + 0.2)` in x and `+-(2 r + 0.2)` in y, i.e.
/// 2.6 x 4.8 m; 3 x 5.4 m cells leave at least 0.4 m between neighbours' swept areas.
const CELL_X_M: f64 = 3.0;
const CELL_Y_M: f64 = 5.4;
/// Free margin between the outermost cells and the perimeter walls.
const MARGIN_M: f64 = 2.0;
const WALL_THICKNESS_M: f64 = 0.2;

fn unicycle() -> Body {
    Body::Unicycle(Unicycle {
        wheel_radius_left_m: 0.1,
        wheel_radius_right_m: 0.1,
        track_width_m: TRACK_WIDTH_M,
        k_left_sqrt_m: 0.004,
        k_right_sqrt_m: 0.004,
        encoder_ticks_per_rev: None,
        max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
        max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
    })
}

/// Columns and rows of a near-square grid holding `n` robots.
fn grid(n: usize) -> (usize, usize) {
    let cols = (n as f64).sqrt().ceil() as usize;
    (cols, n.div_ceil(cols))
}

/// An open world holding the `n`-robot grid, closed by four perimeter walls lying just inside
/// the bounds (the side walls run the full length so the corners are closed).
fn open_world(n: usize) -> World {
    let (cols, rows) = grid(n);
    let w = cols as f64 * CELL_X_M + 2.0 * MARGIN_M;
    let h = rows as f64 * CELL_Y_M + 2.0 * MARGIN_M;
    let t = WALL_THICKNESS_M;
    let (x0, y0, x1, y1) = (-t, -t, w + t, h + t);
    let half = 0.5 * t;
    let map = WorldMap {
        name: format!("open_{n}"),
        bounds: Bounds { min: [x0, y0], max: [x1, y1] },
        walls: vec![
            Wall { a: [x0, y0 + half], b: [x1, y0 + half], thickness_m: t },
            Wall { a: [x0, y1 - half], b: [x1, y1 - half], thickness_m: t },
            Wall { a: [x0 + half, 0.0], b: [x0 + half, h], thickness_m: t },
            Wall { a: [x1 - half, 0.0], b: [x1 - half, h], thickness_m: t },
        ],
        obstacles: Vec::new(),
        anchors: Vec::new(),
        rooms: Vec::new(),
    };
    // The map is built from constants above; a validation failure is a bug in this bench.
    World::from_map(map).expect("the bench world is valid")
}

/// `n` robots, one per grid cell, each driving a figure eight about its cell centre.
fn robots(n: usize) -> impl Iterator<Item = RobotConfig> {
    let (cols, _) = grid(n);
    (0..n).map(move |i| {
        let (c, r) = (i % cols, i / cols);
        let start = Pose::new(MARGIN_M + (c as f64 + 0.5) * CELL_X_M, MARGIN_M + (r as f64 + 0.5) * CELL_Y_M, 0.0);
        let drive = Drive::figure_eight(&start, LOBE_RADIUS_M, SPEED_MPS).expect("valid drive constants");
        let mut robot = RobotConfig::new(format!("r{i}"), unicycle(), start, drive);
        // Spelled out rather than left to the defaults: these are what the figures are for.
        robot.estimators = vec![EstimatorSpec::ukf_default()];
        robot.odometry_period_ns = ODOMETRY_PERIOD_NS;
        robot.control_period_ns = CONTROL_PERIOD_NS;
        robot.initial_covariance = Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 1e-4));
        robot
    })
}

/// A warmed-up simulation of `n` robots on `threads` worker threads.
fn fleet(n: usize, threads: usize) -> Simulation {
    let builder = Simulation::builder(Arc::new(open_world(n)))
        .seed(7)
        .physics_tick_ns(PHYSICS_TICK_NS)
        .log_period_ns(LOG_PERIOD_NS)
        // Far beyond anything the bench reaches, so the run never ends under it.
        .duration_s(1e6)
        .threads(threads);
    let mut sim = robots(n).fold(builder, |b, r| b.robot(r)).build().expect("the bench fleet is valid");
    sim.run_until(SimTime(WARM_UP_NS), 0, &mut NullSink).expect("warm-up runs");
    sim
}

fn bench_fleet(c: &mut Criterion) {
    let mut g = c.benchmark_group("fleet");
    for &n in &[1usize, 100, 1_000, 10_000] {
        // Long iterations (about a second of wall time at N = 10 000) need flat sampling and a
        // short budget; criterion warns that it overruns and runs the 10 samples anyway.
        g.sample_size(10).sampling_mode(SamplingMode::Flat);
        if n >= 1_000 {
            g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(5));
        } else {
            g.warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));
        }
        g.throughput(Throughput::Elements(n as u64 * SPAN_NS / 1_000_000_000));
        for threads in [1usize, 2] {
            // Built on first use, so a filtered run (`-- 'n=100$'`) does not build the others.
            let mut fleet_sim: Option<Simulation> = None;
            g.bench_with_input(BenchmarkId::new(format!("threads={threads}"), format!("n={n}")), &n, |b, &n| {
                let sim = fleet_sim.get_or_insert_with(|| fleet(n, threads));
                b.iter(|| {
                    let until = SimTime(sim.now().as_nanos() + SPAN_NS);
                    let report = sim.run_until(until, 0, &mut NullSink).expect("fleet runs");
                    black_box(report.events)
                })
            });
            // The robots never touch: a contact would mean the layout above is wrong and
            // the bench measures collision handling it does not mean to.
            if let Some(sim) = fleet_sim.as_mut() {
                let contacts: u64 = sim.run_until(sim.now(), 0, &mut NullSink).expect("runs").contacts.iter().sum();
                assert_eq!(contacts, 0, "fleet layout produced contacts");
            }
        }
    }
    g.finish();
}

criterion_group!(benches, bench_fleet);

/// `LOCUS_FLEET_SPAN=<n>,<threads>,<seconds>` runs that fleet (warm-up included) for the
/// simulated seconds once and exits instead of benchmarking: a fixed workload for
/// instruction and cache-miss counts (`valgrind --tool=cachegrind`), which a shared machine's
/// load does not move, where criterion's timings do.
fn main() {
    if let Ok(spec) = std::env::var("LOCUS_FLEET_SPAN") {
        let parts: Vec<&str> = spec.split(',').collect();
        let [n, threads, seconds] = parts[..] else {
            panic!("LOCUS_FLEET_SPAN is <n>,<threads>,<seconds>, not {spec:?}");
        };
        let parse = |s: &str| s.trim().parse::<u64>().unwrap_or_else(|_| panic!("not a count: {s:?}"));
        let mut sim = fleet(parse(n) as usize, parse(threads) as usize);
        let until = SimTime(sim.now().as_nanos() + parse(seconds) * 1_000_000_000);
        let started = std::time::Instant::now();
        let report = sim.run_until(until, 0, &mut NullSink).expect("fleet runs");
        let wall_s = started.elapsed().as_secs_f64();
        // The event count and an FNV-1a hash of every robot's true pose and beliefs, so two
        // builds' (or thread counts') runs can be compared, and the wall time of the span
        // alone (the build and warm-up excluded).
        let mut hash = 0xcbf2_9ce4_8422_2325_u64;
        let mut mix = |x: f64| {
            for byte in x.to_bits().to_le_bytes() {
                hash = (hash ^ u64::from(byte)).wrapping_mul(0x0100_0000_01b3);
            }
        };
        for i in 0..sim.robot_infos().len() {
            let p = sim.true_pose(i);
            [p.x_m, p.y_m, p.theta_rad].into_iter().for_each(&mut mix);
            for e in sim.estimates(i) {
                [e.pose.x_m, e.pose.y_m, e.pose.theta_rad].into_iter().for_each(&mut mix);
                e.covariance.iter().copied().for_each(&mut mix);
            }
        }
        println!("events {} state_fnv {hash:016x} span_wall_s {wall_s:.3}", report.events);
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
