//! UWB medium throughput: simulated seconds per wall-second of a 200-tag fleet sharing the five
//! anchors of uwb_arena (the load of `experiments/uwb_fleet.ron` at its largest size), and the
//! cost of one reception check with ~10 frames in the overlap window.
//!
//! Fleet: 200 small unicycles (0.05 m wheels, 0.3 m track, k = 0.04 m^1/2 as in uwb_fleet: about
//! 0.5 Hz of adaptive ranging each) on a 0.6 m grid filling the arena, each driving a 0.1 m
//! circle at 0.25 m/s about its cell centre (swept disc 0.25 m: no contacts), 50 Hz encoders with
//! one UKF, a tag doing SS-TWR at 6.8 Mbit/s with ALOHA; triggers either the guarantee
//! (lambda 0.2 m, psi 0.75) or periodic 2 Hz. One iteration advances the same simulation by
//! 10 s (after a 2 s warm-up); the throughput is declared as 10 elements, so criterion's
//! `elem/s` is simulated seconds per wall-second.
//!
//! Run with `cargo bench -p locus-engine --bench radio`.

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use locus_engine::process::uwb::{Device, Frame, Medium};
use locus_engine::{Access, NullSink, RadioConfig, RobotConfig, SimTime, Simulation, TagConfig};
use locus_robots::estimators::EstimatorSpec;
use locus_robots::{Body, Drive, Pose, TriggerSpec, Unicycle};
use locus_sensors::uwb::{EnergyModel, Phy, RangeErrorModel, TwrScheme};
use locus_worlds::World;
use nalgebra::{Matrix3, Vector3};

/// Simulated time per iteration (10 s) and warm-up before measuring (2 s).
const SPAN_NS: u64 = 10_000_000_000;
const WARM_UP_NS: u64 = 2_000_000_000;
const TAGS: usize = 200;
/// 15 x 14 grid cells of 0.6 m (the uwb_fleet spacing) inside the 9.1 x 10.6 m arena.
const COLS: usize = 15;
const SPACING_M: f64 = 0.6;
const CIRCLE_RADIUS_M: f64 = 0.1;
const SPEED_MPS: f64 = 0.25;

fn body() -> Body {
    Body::Unicycle(Unicycle {
        wheel_radius_left_m: 0.05,
        wheel_radius_right_m: 0.05,
        track_width_m: 0.3,
        k_left_sqrt_m: 0.04,
        k_right_sqrt_m: 0.04,
        encoder_ticks_per_rev: None,
        max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
        max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
    })
}

fn radio(world: &World) -> RadioConfig {
    RadioConfig {
        phy: Phy::default(),
        twr: TwrScheme::SsTwr,
        // Decawave's SS-TWR example: 330 UWB us.
        reply_delay_ns: 338_462,
        access: Access::Aloha,
        range_max_m: 20.0,
        capture_threshold_db: None,
        path_loss_exponent: 2.0,
        errors: RangeErrorModel::default(),
        energy: EnergyModel::default(),
        anchors: world.anchors().iter().map(|a| a.position).collect(),
        retry_backoff_ns: None,
    }
}

fn fleet(trigger: TriggerSpec) -> Simulation {
    // A built-in world; failing to load it is a bug in this bench.
    let world = Arc::new(World::builtin("uwb_arena").expect("uwb_arena is built in"));
    let rows = TAGS.div_ceil(COLS);
    // Grid centred on the arena interior x in [-7.2, 1.9], y in [-5.3, 5.3].
    let (x0, y0) = (-2.65 - 0.5 * SPACING_M * (COLS - 1) as f64, -0.5 * SPACING_M * (rows - 1) as f64);
    let mut b = Simulation::builder(world.clone()).seed(70).duration_s(1e6).radio(radio(&world));
    for i in 0..TAGS {
        let (cx, cy) = (x0 + SPACING_M * (i % COLS) as f64, y0 + SPACING_M * (i / COLS) as f64);
        let start = Pose::new(cx, cy - CIRCLE_RADIUS_M, 0.0);
        let drive = Drive::circle(&start, CIRCLE_RADIUS_M, SPEED_MPS, false).expect("valid drive constants");
        let mut r = RobotConfig::new(format!("r{i}"), body(), start, drive);
        r.estimators = vec![EstimatorSpec::ukf_default()];
        r.odometry_period_ns = 20_000_000;
        r.initial_covariance = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.0025));
        r.sensors.tag = Some(TagConfig { trigger });
        b = b.robot(r);
    }
    let mut sim = b.build().expect("the bench fleet is valid");
    sim.run_until(SimTime(WARM_UP_NS), 0, &mut NullSink).expect("warm-up runs");
    sim
}

fn bench_fleet(c: &mut Criterion) {
    let mut g = c.benchmark_group("radio_fleet");
    g.sample_size(10).sampling_mode(SamplingMode::Flat);
    g.throughput(Throughput::Elements(SPAN_NS / 1_000_000_000));
    let policies = [
        ("guarantee", TriggerSpec::Guarantee { lambda_m: 0.2, psi: 0.75 }),
        ("periodic_2hz", TriggerSpec::Periodic { f_hz: 2.0 }),
    ];
    for (name, trigger) in policies {
        // Built on first use, so a filtered run does not build the others.
        let mut fleet_sim: Option<Simulation> = None;
        g.bench_function(format!("n={TAGS}/{name}/aloha"), |b| {
            let sim = fleet_sim.get_or_insert_with(|| fleet(trigger));
            b.iter(|| {
                let until = SimTime(sim.now().as_nanos() + SPAN_NS);
                black_box(sim.run_until(until, 0, &mut NullSink).expect("fleet runs").events)
            })
        });
        if let Some(sim) = fleet_sim.as_mut() {
            let report = sim.run_until(sim.now(), 0, &mut NullSink).expect("runs");
            // Circles inside disjoint cells: a contact means the layout above is wrong.
            assert_eq!(report.contacts.iter().sum::<u64>(), 0, "fleet layout produced contacts");
            let radio = sim.radio_report().expect("a radio system");
            let s_sim = sim.now().as_secs_f64();
            let sum = |f: fn(&locus_engine::TagStats) -> u64| radio.tags.iter().flatten().map(f).sum::<u64>();
            // The load behind the number: rounds, exchanges and frames per simulated second.
            eprintln!(
                "{name}: {:.0} rounds/s, {:.0} exchanges/s, {:.0} frames/s, {:.1} % collided, channel busy {:.1} %",
                sum(|s| s.rounds) as f64 / s_sim,
                sum(|s| s.exchanges) as f64 / s_sim,
                radio.frames as f64 / s_sim,
                100.0 * sum(|s| s.frames_collided) as f64 / sum(|s| s.exchanges).max(1) as f64,
                100.0 * radio.busy_ns as f64 * 1e-9 / s_sim
            );
        }
    }
    g.finish();
}

/// One reception check against a window of 10 frames from tags scattered over the arena,
/// overlapping the frame in various ways: without and with the capture comparison.
fn bench_receive(c: &mut Criterion) {
    let world = World::builtin("uwb_arena").expect("uwb_arena is built in");
    let mut cfg = radio(&world);
    let airtime_ns = Phy::default().airtime_ns(12);
    let mut medium = Medium::default();
    let signal = Frame { tx: Device::Tag(0), tx_pos: [-3.0, 0.0], start_ns: 1_000_000, end_ns: 1_000_000 + airtime_ns };
    medium.transmit(signal);
    for k in 1..10u64 {
        let start = 1_000_000 + k * 60_000 - 300_000;
        let pos = [-6.5 + 0.8 * k as f64, -4.5 + 1.0 * k as f64];
        medium.transmit(Frame {
            tx: Device::Tag(k as usize),
            tx_pos: pos,
            start_ns: start,
            end_ns: start + airtime_ns,
        });
    }
    assert_eq!(medium.frames_in_window(), 10);
    let anchor = cfg.anchors[4];
    let mut g = c.benchmark_group("medium_receive");
    g.bench_function("frames=10/no_capture", |b| {
        b.iter(|| black_box(medium.receive(black_box(&signal), Device::Anchor(4), anchor, &cfg)))
    });
    cfg.capture_threshold_db = Some(6.0);
    g.bench_function("frames=10/capture", |b| {
        b.iter(|| black_box(medium.receive(black_box(&signal), Device::Anchor(4), anchor, &cfg)))
    });
    g.finish();
}

criterion_group!(benches, bench_receive, bench_fleet);
criterion_main!(benches);
