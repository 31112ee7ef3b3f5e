//! UWB radio integration tests: ranging rounds through the shared medium, the access schemes
//! (ALOHA, CSMA, TDMA), SS-/DS-TWR timing and errors, NLOS bias, energy accounting, the
//! thesis-6 guarantee trigger, determinism, and configuration errors.
//!
//! Every tolerance is stated where it is used. Monte Carlo bounds use 3 binomial / normal
//! standard errors, so a correct engine fails one of them with probability ~0.1 %; the seeds
//! are fixed, so a pass is reproducible and only a change of behaviour can make it fail.

use locus_engine::{
    Access, EngineError, EventKind, RadioConfig, RadioReport, RobotConfig, SimEvent, SimTime, Simulation, Sink,
    TagConfig, TagStats,
};
use locus_robots::metrics::{position_block, prob_within_radius};
use locus_robots::{Body, Drive, EstimatorSpec, Pose, TriggerSpec, Unicycle};
use locus_sensors::uwb::{DataRate, EnergyModel, Exchange, Phy, Prf, RangeErrorModel, TwrScheme};
use locus_worlds::World;
use locus_worlds::map::{Anchor, Bounds, Wall, WorldMap};
use nalgebra::{Matrix3, Vector3};
use std::sync::Arc;

/// Thesis 6.5: k_L = k_R = 0.004 m^1/2.
const K_THESIS: f64 = 0.004;
/// 50 Hz encoders.
const ODOMETRY_PERIOD_NS: u64 = 20_000_000;
/// Decawave's SS-TWR example: 330 UWB us (x 512 / 499.2) between poll and response RMARKERs.
const REPLY_DELAY_NS: u64 = 338_462;
/// The thesis's guarantee (section 6.5): lambda = 0.2 m, psi = 0.75.
const LAMBDA_M: f64 = 0.2;
const PSI: f64 = 0.75;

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

fn uwb_arena() -> Arc<World> {
    Arc::new(World::builtin("uwb_arena").expect("uwb_arena is a built-in world"))
}

fn phy() -> Phy {
    Phy { data_rate: DataRate::Mbps6_8, prf: Prf::Mhz64, preamble_symbols: 128 }
}

/// SS- or DS-TWR at 6.8 Mbit/s against the world's anchors, ideal clocks, 20 m range (the
/// uwb_arena's diagonal is 14 m, so every anchor is always in range).
fn radio(world: &World, twr: TwrScheme, access: Access) -> RadioConfig {
    RadioConfig {
        phy: phy(),
        twr,
        reply_delay_ns: REPLY_DELAY_NS,
        access,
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
    }
}

fn exchange(twr: TwrScheme) -> Exchange {
    Exchange::new(&phy(), twr, REPLY_DELAY_NS).expect("valid exchange")
}

/// One UKF on a unicycle with 50 Hz encoders (controller 100 Hz), initial error 1 cm / 0.01 rad.
fn robot(name: &str, start: Pose, drive: Drive, trigger: Option<TriggerSpec>) -> RobotConfig {
    let mut r = RobotConfig::new(name, unicycle(K_THESIS), start, drive);
    r.estimators = vec![EstimatorSpec::ukf_default()];
    r.initial_covariance = Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 1e-4));
    r.odometry_period_ns = ODOMETRY_PERIOD_NS;
    r.control_period_ns = 10_000_000;
    r.sensors.tag = trigger.map(|trigger| TagConfig { trigger });
    r
}

/// Thesis Fig. 6.4: from (-4.5, -1.8) along +x at 0.5 m/s. The run lasts 15 s, but the east
/// wall of uwb_arena is at x = 1.9 (the body reaches it at x = 1.7), so the drive stops after
/// 6 m, at x = 1.5, t = 12 s, and the robot stands still for the last 3 s.
///
/// The start is known to 10 cm and 0.05 rad (1 sigma), a robot placed by hand: from a start
/// known to 1 cm, k = 0.004 m^1/2 with this 0.4 m track keeps Pr[||e|| < 0.2 m] above 0.75
/// for ~7.7 m of straight driving (lateral variance 2 k^2 L^3 / (3 b^2)), more than the arena
/// allows, and the guarantee trigger would never fire (thesis Table 6.2: 0.08 Hz at this k).
/// With this prior it fires twice per run, at ~3.7 s and ~10 s.
fn thesis_straight(trigger: Option<TriggerSpec>) -> RobotConfig {
    let start = Pose::new(-4.5, -1.8, 0.0);
    let mut r = robot("r0", start, Drive::straight(&start, 0.5, Some(6.0)).expect("valid drive"), trigger);
    r.initial_covariance = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.0025));
    r
}

const GUARANTEE: TriggerSpec = TriggerSpec::Guarantee { lambda_m: LAMBDA_M, psi: PSI };

/// Every event of a run, in order.
#[derive(Default)]
struct Events(Vec<(SimTime, SimEvent)>);

impl Sink for Events {
    fn event(&mut self, t: SimTime, e: &SimEvent) {
        self.0.push((t, e.clone()));
    }
}

impl Events {
    fn count(&self, f: impl Fn(&SimEvent) -> bool) -> usize {
        self.0.iter().filter(|(_, e)| f(e)).count()
    }
}

/// Builds and runs; returns the simulation (for its final state and radio report) and the events.
fn run(
    world: Arc<World>,
    robots: Vec<RobotConfig>,
    radio: Option<RadioConfig>,
    seed: u64,
    duration_s: f64,
    threads: usize,
) -> (Simulation, Events) {
    let mut b = Simulation::builder(world).seed(seed).duration_s(duration_s).threads(threads);
    for r in robots {
        b = b.robot(r);
    }
    if let Some(radio) = radio {
        b = b.radio(radio);
    }
    let mut sim = b.build().expect("valid simulation");
    let mut events = Events::default();
    sim.run(0, &mut events).expect("the run completes");
    (sim, events)
}

fn position_error(sim: &Simulation, robot: usize) -> f64 {
    let (est, truth) = (sim.estimates(robot)[0].pose, sim.true_pose(robot));
    (est.x_m - truth.x_m).hypot(est.y_m - truth.y_m)
}

fn tag(report: &RadioReport, robot: usize) -> &TagStats {
    report.tags[robot].as_ref().expect("the robot carries a tag")
}

/// Every exchange ends in exactly one way: a range, one lost frame (collision, or out of
/// range / half duplex), a busy anchor, or a CSMA access failure; at most one (the tag's
/// current one) may still be on the air when the run ends.
fn assert_exchanges_accounted(s: &TagStats) {
    let outcomes = s.ranges + s.frames_collided + s.frames_out_of_range + s.anchor_busy + s.access_failures;
    assert!(
        outcomes <= s.exchanges && s.exchanges <= outcomes + 1,
        "every exchange has exactly one outcome ({outcomes} for {} exchanges): {s:?}",
        s.exchanges
    );
}

#[test]
fn thesis_straight_run_ranges_every_anchor_and_accounts_time_and_energy() {
    let world = uwb_arena();
    let cfg = radio(&world, TwrScheme::SsTwr, Access::Aloha);
    let (sim, ev) = run(world.clone(), vec![thesis_straight(Some(GUARANTEE))], Some(cfg.clone()), 3, 15.0, 1);
    let report = sim.radio_report().expect("a radio system");
    let s = tag(&report, 0);
    let ex = exchange(TwrScheme::SsTwr);
    let (poll_ns, resp_ns) = (ex.frames[0].airtime_ns, ex.frames[1].airtime_ns);

    // Open-loop unicycle without contacts: the ground truth ends where the drive stops (1 cm
    // covers the stop within one 10 ms control tick at 0.5 m/s).
    let end = sim.true_pose(0);
    assert!((end.x_m - 1.5).abs() < 0.01 && (end.y_m + 1.8).abs() < 0.01, "the drive stopped at {end:?}");
    assert_eq!(ev.count(|e| matches!(e.kind, EventKind::Contact { .. })), 0, "the run never touches a wall");
    let done: Vec<_> =
        ev.0.iter()
            .filter_map(|(_, e)| {
                if let EventKind::RangingDone { asked, ranges, before, .. } = &e.kind {
                    Some((*asked, *ranges, before.len()))
                } else {
                    None
                }
            })
            .collect();
    // With the 10 cm / 0.05 rad prior the guarantee is lost twice during the 12 s of motion (at
    // ~3.7 s and ~10 s, the same in every seed tried: the covariance does not depend on the noise).
    assert_eq!(done.len(), 2, "the guarantee trigger fired {} times", done.len());
    assert_eq!(ev.count(|e| matches!(e.kind, EventKind::RangingRequested)) as u64, s.rounds);
    assert_eq!(done.len() as u64, s.rounds, "every round finished (a round lasts ~25 ms at most)");
    assert!(done.iter().all(|&d| d == (5, 5, 1)), "every round asks and hears all 5 anchors: {done:?}");
    assert_eq!(s.rounds_with_ranges, s.rounds);
    assert_eq!((s.exchanges, s.ranges), (5 * s.rounds, 5 * s.rounds));
    assert_eq!((s.frames_collided, s.frames_out_of_range, s.anchor_busy, s.access_failures), (0, 0, 0, 0));
    assert_eq!(ev.count(|e| matches!(e.kind, EventKind::Ranging { range_m: Some(_), .. })) as u64, s.ranges);
    // SS-TWR: the tag sends polls only, the anchors one response each.
    assert_eq!(s.frames_sent, s.exchanges);
    assert_eq!(report.frames, 2 * s.exchanges);
    assert_eq!(s.tx_ns, s.frames_sent * poll_ns);
    // It listens from each poll's end to its response's end.
    assert_eq!(s.rx_ns, s.exchanges * ex.tag_listen_ns());
    assert_eq!(ex.tag_listen_ns(), REPLY_DELAY_NS + resp_ns - poll_ns);
    // One tag: frames never overlap, so the channel is busy exactly for their airtimes.
    assert_eq!(report.busy_ns, s.exchanges * (poll_ns + resp_ns));
    // E = I V t with the defaults 59 mA TX, 196 mA RX, 3.3 V; 1e-12 relative is f64 rounding.
    let e_hand = 59e-3 * 3.3 * s.tx_ns as f64 * 1e-9 + 196e-3 * 3.3 * s.rx_ns as f64 * 1e-9;
    let e = s.energy_j(&cfg.energy);
    assert!((e - e_hand).abs() <= 1e-12 * e_hand, "energy {e} J vs I V t {e_hand} J");
    assert!(e > 0.0);
}

/// Final position errors (m) of the UKF with guarantee-triggered UWB and of the same robot
/// with odometry only, over `seeds`.
fn final_errors(seeds: std::ops::Range<u64>) -> Vec<(f64, f64)> {
    let world = uwb_arena();
    let cfg = radio(&world, TwrScheme::SsTwr, Access::Aloha);
    seeds
        .map(|seed| {
            let (uwb, _) = run(world.clone(), vec![thesis_straight(Some(GUARANTEE))], Some(cfg.clone()), seed, 15.0, 1);
            let (odo, _) = run(world.clone(), vec![thesis_straight(None)], None, seed, 15.0, 1);
            (position_error(&uwb, 0), position_error(&odo, 0))
        })
        .collect()
}

#[test]
fn uwb_keeps_the_final_error_far_below_odometry_only() {
    let errs = final_errors(0..20);
    let n = errs.len() as f64;
    let mean_uwb = errs.iter().map(|e| e.0).sum::<f64>() / n;
    let mean_odo = errs.iter().map(|e| e.1).sum::<f64>() / n;
    // Odometry only: the 0.05 rad initial heading error alone moves the robot ~0.3 m sideways
    // over 6 m; measured mean 0.33 m. With UWB the last fix (at ~10 s) leaves a few cm and 2 m of
    // dead reckoning; measured mean 0.069 m. Asserted: the UWB mean below lambda / 2 and below a
    // quarter of the odometry-only mean (both hold with a margin of ~1.2x; a filter that ignored
    // the ranges would give equal means, one that diverged a larger one).
    assert!(mean_uwb < 0.5 * LAMBDA_M, "UWB final error {mean_uwb:.3} m");
    assert!(mean_uwb < 0.25 * mean_odo, "UWB {mean_uwb:.3} m vs odometry only {mean_odo:.3} m");
    // Seed by seed the same odometry noise is drawn until the first fix, so the runs really differ
    // by the ranges: in most runs the fused estimate ends closer (measured 20 of 20).
    let better = errs.iter().filter(|e| e.0 < e.1).count();
    assert!(better >= 16, "UWB better in only {better} of 20 runs");
}

/// Per run, the fraction of rounds whose pre-fusion error (thesis Fig. 6.5's worst case) was
/// below lambda, and the filter's own Pr[||e|| < lambda] at those instants.
fn guarantee_run(world: &Arc<World>, cfg: &RadioConfig, seed: u64) -> Vec<(bool, f64)> {
    let (_, ev) = run(world.clone(), vec![thesis_straight(Some(GUARANTEE))], Some(cfg.clone()), seed, 15.0, 1);
    ev.0.iter()
        .filter_map(|(_, e)| match &e.kind {
            EventKind::RangingDone { truth, before, .. } if !before.is_empty() => {
                let b = &before[0];
                let err = (b.pose.x_m - truth.x_m).hypot(b.pose.y_m - truth.y_m);
                Some((err < LAMBDA_M, prob_within_radius(&position_block(&b.covariance), LAMBDA_M)))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn guarantee_trigger_meets_psi_at_the_worst_instant() {
    let world = uwb_arena();
    let cfg = radio(&world, TwrScheme::SsTwr, Access::Aloha);
    const RUNS: u64 = 300;
    let runs: Vec<Vec<(bool, f64)>> = (0..RUNS).map(|seed| guarantee_run(&world, &cfg, seed)).collect();
    assert!(runs.iter().all(|r| !r.is_empty()), "every run fused at least once");
    // Rounds of one run are correlated (the error after a fix carries over), so the test statistic
    // is the mean over independent runs of each run's fraction f_i in [0, 1]: Var(f_i) <=
    // p (1 - p), so sqrt(psi (1 - psi) / RUNS) bounds its standard error, and 3 of them (0.075
    // at 300 runs) are the Monte Carlo margin.
    let frac = runs.iter().map(|r| r.iter().filter(|x| x.0).count() as f64 / r.len() as f64).sum::<f64>() / RUNS as f64;
    let margin = 3.0 * (PSI * (1.0 - PSI) / RUNS as f64).sqrt();
    let pooled: Vec<f64> = runs.iter().flatten().map(|x| x.1).collect();
    assert!(frac >= PSI - margin, "Pr[||e|| < {LAMBDA_M}] before fusion {frac:.3} < psi {PSI} - {margin:.3}");
    // The trigger fires on the forecast of the next encoder step, and the round fuses within the
    // next 20 ms: the filter's own probability at fusion lies within one step's change of psi. At
    // 0.5 m/s that change is ~1e-3 (measured range 0.7487..0.7513); 0.01 also covers a round that
    // spills over one more encoder sample, and fails for a trigger a few steps late or early.
    for p in &pooled {
        assert!((p - PSI).abs() < 0.01, "Pr at fusion {p:.4}, psi {PSI}");
    }
    // The filter is consistent here: its predicted probability and the frequency agree to the
    // Monte Carlo margin (measured 0.750 predicted vs 0.740 observed).
    let predicted = pooled.iter().sum::<f64>() / pooled.len() as f64;
    assert!((frac - predicted).abs() < margin, "observed {frac:.3} vs predicted {predicted:.3}");
}

#[test]
fn periodic_trigger_requests_at_its_rate() {
    let world = uwb_arena();
    let cfg = radio(&world, TwrScheme::SsTwr, Access::Aloha);
    let trigger = TriggerSpec::Periodic { f_hz: 3.0 };
    let (sim, ev) = run(world.clone(), vec![thesis_straight(Some(trigger))], Some(cfg), 1, 15.0, 1);
    let times: Vec<u64> =
        ev.0.iter().filter(|(_, e)| matches!(e.kind, EventKind::RangingRequested)).map(|(t, _)| t.0).collect();
    let requested = times.len();
    // Due every P = 333.333 ms from (1 + phi) P, phi in [0, 1) a per-robot schedule phase; each
    // due time <= 15 s is served by the first 50 Hz encoder sample at or after it. A round takes
    // < 25 ms (random start offset < 20 ms + 5 x 0.53 ms), far shorter than P, so none is dropped:
    // rate x duration - phi requests, i.e. 44 or 45.
    assert!((44..=45).contains(&requested), "{requested} requests at 3 Hz in 15 s");
    // Consecutive requests are one period apart, to within one encoder step either way.
    for w in times.windows(2) {
        let gap = w[1] - w[0];
        assert!(gap.abs_diff(333_333_333) < ODOMETRY_PERIOD_NS, "requests {} ns apart", gap);
    }
    let report = sim.radio_report().expect("a radio system");
    assert_eq!(tag(&report, 0).rounds as usize, requested);
    // A round requested within 25 ms of the end may not finish.
    let done = ev.count(|e| matches!(e.kind, EventKind::RangingDone { ranges: 5, .. }));
    assert!(
        done == requested || (done + 1 == requested && *times.last().unwrap() > 14_975_000_000),
        "{done} of {requested} rounds done"
    );
}

/// 30 robots on a 6 x 5 grid filling uwb_arena (cells 1.52 x 2.12 m), each driving a circle of
/// 0.3 m radius at 0.3 m/s about its cell centre (swept disc 0.5 m with the body: no contacts),
/// each tag asking for a round at 20 Hz.
fn circling_fleet() -> Vec<RobotConfig> {
    let (cols, rows) = (6, 5);
    let (cell_x, cell_y) = (9.1 / cols as f64, 10.6 / rows as f64);
    (0..cols * rows)
        .map(|i| {
            let (c, r) = (i % cols, i / cols);
            let (cx, cy) = (-7.2 + (c as f64 + 0.5) * cell_x, -5.3 + (r as f64 + 0.5) * cell_y);
            // Heading +x at the bottom of the circle: a counter-clockwise circle about (cx, cy).
            let start = Pose::new(cx, cy - 0.3, 0.0);
            let drive = Drive::circle(&start, 0.3, 0.3, false).expect("valid drive");
            robot(&format!("r{i}"), start, drive, Some(TriggerSpec::Periodic { f_hz: 20.0 }))
        })
        .collect()
}

const FLEET_DURATION_S: f64 = 5.0;

fn fleet_run(access: Access, seed: u64, threads: usize) -> (RadioReport, Events) {
    let world = uwb_arena();
    let cfg = radio(&world, TwrScheme::SsTwr, access);
    let (sim, ev) = run(world, circling_fleet(), Some(cfg), seed, FLEET_DURATION_S, threads);
    (sim.radio_report().expect("a radio system"), ev)
}

fn total(report: &RadioReport, f: impl Fn(&TagStats) -> u64) -> u64 {
    report.tags.iter().flatten().map(f).sum()
}

/// 802.15.4-style unslotted CSMA: an 8 us clear-channel assessment (a few preamble symbols),
/// backoff unit of one poll airtime, BE 3..5, at most 4 busy channels per exchange.
const CSMA: Access = Access::Csma { cca_ns: 8_000, backoff_unit_ns: 180_000, min_be: 3, max_be: 5, max_backoffs: 4 };

#[test]
fn many_tags_collide_under_aloha_less_under_csma_never_under_tdma() {
    let ex = exchange(TwrScheme::SsTwr);
    // Exchange duration rounded up to the microsecond, plus a 10 us guard.
    let slot_ns = ex.duration_ns.div_ceil(1000) * 1000 + 10_000;
    let tdma = Access::Tdma { slot_ns, slots: 30 };
    let (aloha, aloha_ev) = fleet_run(Access::Aloha, 5, 1);
    let (csma, _) = fleet_run(CSMA, 5, 1);
    let (tdma, tdma_ev) = fleet_run(tdma, 5, 1);
    let duration_ns = (FLEET_DURATION_S * 1e9) as u64;
    for (name, r) in [("aloha", &aloha), ("csma", &csma), ("tdma", &tdma)] {
        for s in r.tags.iter().flatten() {
            assert_exchanges_accounted(s);
            // SS-TWR: one poll per exchange that got on the air.
            assert_eq!(s.frames_sent, s.exchanges - s.access_failures, "{name}: {s:?}");
            assert_eq!(s.tx_ns, s.frames_sent * ex.frames[0].airtime_ns);
        }
        assert!(r.busy_ns > 0 && r.busy_ns <= duration_ns, "{name}: busy {} ns", r.busy_ns);
        // Every poll, and every response an anchor sent (one per poll it decoded while free).
        let polls = total(r, |s| s.frames_sent);
        assert!(r.frames >= polls && r.frames <= 2 * polls, "{name}: {} frames for {polls} polls", r.frames);
    }
    let collided = |r: &RadioReport| total(r, |s| s.frames_collided);
    assert!(collided(&aloha) > 0, "30 tags at 20 Hz without coordination collide");
    assert_eq!(collided(&tdma), 0, "TDMA slots never overlap");
    assert_eq!(total(&tdma, |s| s.anchor_busy), 0, "one exchange on the air at a time");
    // Every TDMA exchange ranges, but those still on the air at the end (one per tag at most).
    let (ranges, exchanges) = (total(&tdma, |s| s.ranges), total(&tdma, |s| s.exchanges));
    assert!(ranges <= exchanges && exchanges <= ranges + 30, "TDMA: {ranges} ranges of {exchanges} exchanges");
    // A round of 5 exchanges needs 5 superframes of 30 slots (5 x 16.3 ms): each tag completes a
    // round every 100 ms (requests while its round runs are dropped), half the 20 Hz it asks for.
    assert_eq!(total(&tdma, |s| s.rounds), 30 * 50);
    assert!(collided(&csma) < collided(&aloha), "CSMA {} vs ALOHA {}", collided(&csma), collided(&aloha));
    // CSMA accounting: the receiver is on for every assessment (cca_ns each) and from each poll's
    // end to its response's end; more assessments than polls means busy channels were met.
    let Access::Csma { cca_ns, .. } = CSMA else { unreachable!() };
    let mut assessments = 0;
    for s in csma.tags.iter().flatten() {
        let cca_rx = s.rx_ns - s.frames_sent * ex.tag_listen_ns();
        assert_eq!(cca_rx % cca_ns, 0, "rx time is whole assessments plus listening: {s:?}");
        assessments += cca_rx / cca_ns;
    }
    assert!(assessments > total(&csma, |s| s.frames_sent), "some channels were busy: {assessments} assessments");
    assert!(total(&csma, |s| s.access_failures) > 0, "at this load some exchanges give up");
    // Telemetry agrees with the statistics.
    let ranging = |ev: &Events| ev.count(|e| matches!(e.kind, EventKind::Ranging { .. })) as u64;
    // Each exchange reports one Ranging event when it is over; an exchange's outcome can be counted
    // earlier (a lost poll at its end, the exchange at the response timeout), so up to one per tag
    // may be counted but not yet reported at the end.
    let finished = |r: &RadioReport| {
        total(r, |s| s.ranges + s.frames_collided + s.frames_out_of_range + s.anchor_busy + s.access_failures)
    };
    for (ev, r) in [(&aloha_ev, &aloha), (&tdma_ev, &tdma)] {
        let (n, f) = (ranging(ev), finished(r));
        assert!(n <= f && f <= n + 30, "{n} Ranging events for {f} finished exchanges");
    }
}

/// Per anchor: (mean of measured - true range, samples), from the Ranging events.
fn range_errors(ev: &Events, anchors: usize) -> Vec<(f64, usize)> {
    let mut acc = vec![(0.0, 0usize); anchors];
    for (_, e) in &ev.0 {
        if let EventKind::Ranging { anchor, anchor_position, tag_position, range_m: Some(r), .. } = &e.kind {
            let truth = (anchor_position[0] - tag_position[0]).hypot(anchor_position[1] - tag_position[1]);
            acc[*anchor].0 += r - truth;
            acc[*anchor].1 += 1;
        }
    }
    acc.into_iter().map(|(s, n)| (s / n.max(1) as f64, n)).collect()
}

#[test]
fn ds_twr_sends_three_frames_and_cancels_the_clock_drift_that_biases_ss_twr() {
    let world = uwb_arena();
    let trigger = Some(TriggerSpec::Periodic { f_hz: 5.0 });
    let with_clocks = |twr| {
        let mut cfg = radio(&world, twr, Access::Aloha);
        cfg.errors.clock_offset_ppm = 20.0;
        cfg
    };
    let (ds_sim, ds_ev) =
        run(world.clone(), vec![thesis_straight(trigger)], Some(with_clocks(TwrScheme::DsTwr)), 2, 15.0, 1);
    let (_, ss_ev) =
        run(world.clone(), vec![thesis_straight(trigger)], Some(with_clocks(TwrScheme::SsTwr)), 2, 15.0, 1);

    let report = ds_sim.radio_report().expect("a radio system");
    let s = tag(&report, 0);
    let ex = exchange(TwrScheme::DsTwr);
    assert_eq!(ex.frames.len(), 3);
    assert!(s.exchanges >= 5 * 74, "74 rounds in 15 s at 5 Hz: {s:?}");
    assert_eq!(s.ranges, s.exchanges, "a lone tag loses nothing");
    // Poll + final from the tag, the response from the anchor.
    assert_eq!(s.frames_sent, 2 * s.exchanges);
    assert_eq!(report.frames, 3 * s.exchanges);
    assert_eq!(s.tx_ns, s.exchanges * (ex.frames[0].airtime_ns + ex.frames[2].airtime_ns));
    assert_eq!(s.tx_ns, s.exchanges * ex.tag_tx_ns());
    // The tag listens from the poll's end to the response's end only (the anchor computes the
    // range, delivered over the backhaul).
    assert_eq!(s.rx_ns, s.exchanges * ex.tag_listen_ns());
    assert_eq!(report.busy_ns, s.exchanges * ex.frames.iter().map(|f| f.airtime_ns).sum::<u64>());

    // Clock offsets uniform in +-20 ppm: the SS-TWR bias is 0.5 (e_tag - e_anchor) D c, 0.0507 m
    // per ppm of difference at D = 338 us, i.e. up to 2 m, and typically (E|e_t - e_a| = 13 ppm)
    // ~0.7 m; DS-TWR leaves tau (e_tag + e_anchor) / 2, sub-micrometre. With ~75 ranges per anchor
    // of sigma 0.1 m, a mean has a standard error of 0.012 m: DS means must be within 0.04 m
    // (3.4 SE), and at least one SS anchor must be biased by more than 0.3 m (25 SE; measured
    // for this seed: SS means -0.98, 0.01, -0.67, 0.41, -1.40 m, DS within 0.012 m).
    let ds = range_errors(&ds_ev, 5);
    let ss = range_errors(&ss_ev, 5);
    assert!(ds.iter().chain(&ss).all(|(_, n)| *n >= 70), "every anchor ranged: {ds:?} {ss:?}");
    assert!(ds.iter().all(|(m, _)| m.abs() < 0.04), "DS-TWR means {ds:?}");
    let worst_ss = ss.iter().map(|(m, _)| m.abs()).fold(0.0, f64::max);
    assert!(worst_ss > 0.3, "SS-TWR means {ss:?}");
    // Without clock offsets SS-TWR is unbiased too (the drift model is the only bias source).
    let (_, ideal_ev) = run(
        world.clone(),
        vec![thesis_straight(trigger)],
        Some(radio(&world, TwrScheme::SsTwr, Access::Aloha)),
        2,
        15.0,
        1,
    );
    let ideal = range_errors(&ideal_ev, 5);
    assert!(ideal.iter().all(|(m, _)| m.abs() < 0.04), "ideal-clock SS-TWR means {ideal:?}");
}

/// A 16 x 10 m room with 5 anchors and a 0.2 m wall segment at x = -4 (y in [-3, 3]) hiding
/// anchor 0 at (-7, 0) from a robot east of it near the x axis.
fn walled_room() -> Arc<World> {
    let t = 0.2;
    let map = WorldMap {
        name: "nlos_room".into(),
        bounds: Bounds { min: [-8.2, -5.2], max: [8.2, 5.2] },
        walls: vec![
            Wall { a: [-8.2, -5.1], b: [8.2, -5.1], thickness_m: t },
            Wall { a: [-8.2, 5.1], b: [8.2, 5.1], thickness_m: t },
            Wall { a: [-8.1, -5.0], b: [-8.1, 5.0], thickness_m: t },
            Wall { a: [8.1, -5.0], b: [8.1, 5.0], thickness_m: t },
            Wall { a: [-4.0, -3.0], b: [-4.0, 3.0], thickness_m: t },
        ],
        obstacles: vec![],
        anchors: [
            ("hidden", [-7.0, 0.0]),
            ("ne", [7.0, 4.0]),
            ("se", [7.0, -4.0]),
            ("n", [-3.0, 4.8]),
            ("s", [0.0, -4.8]),
        ]
        .into_iter()
        .map(|(name, position)| Anchor { name: name.into(), position, height_m: 0.0 })
        .collect(),
        rooms: vec![],
    };
    Arc::new(World::from_map(map).expect("valid test map"))
}

#[test]
fn a_wall_between_anchor_and_tag_biases_the_range_by_the_nlos_bias() {
    let world = walled_room();
    let mut cfg = radio(&world, TwrScheme::SsTwr, Access::Aloha);
    cfg.errors.nlos_bias_m = 0.5;
    cfg.errors.nlos_extra_variance_m2 = 0.01;
    // Slowly along +y from (0, -1): 0.05 m/s x 20 s = 1 m, always behind the wall from "hidden".
    let start = Pose::new(0.0, -1.0, std::f64::consts::FRAC_PI_2);
    let r = robot(
        "r0",
        start,
        Drive::straight(&start, 0.05, None).expect("valid drive"),
        Some(TriggerSpec::Periodic { f_hz: 10.0 }),
    );
    let (_, ev) = run(world.clone(), vec![r], Some(cfg), 4, 20.0, 1);
    // The geometry is what the test claims: only anchor 0 is hidden, for every exchange.
    for (_, e) in &ev.0 {
        if let EventKind::Ranging { anchor, anchor_position, tag_position, .. } = &e.kind {
            assert_eq!(world.line_of_sight(*anchor_position, *tag_position), *anchor != 0, "anchor {anchor}");
        }
    }
    let errs = range_errors(&ev, 5);
    // ~199 ranges per anchor: sigma 0.141 m in NLOS (0.01 + 0.01 m^2), 0.1 m in LOS, standard errors
    // 0.010 / 0.007 m; bounds of 0.05 m are 5 SE in NLOS and 7 SE in LOS.
    assert!(errs.iter().all(|(_, n)| *n >= 190), "{errs:?}");
    assert!((errs[0].0 - 0.5).abs() < 0.05, "NLOS anchor mean error {:.3} m, bias 0.5 m", errs[0].0);
    for (a, (m, _)) in errs.iter().enumerate().skip(1) {
        assert!(m.abs() < 0.05, "LOS anchor {a} mean error {m:.3} m");
    }
}

/// Every event and the radio report of a run.
fn fingerprint(access: Access, seed: u64, threads: usize) -> (RadioReport, Vec<(SimTime, SimEvent)>) {
    let (report, ev) = fleet_run(access, seed, threads);
    (report, ev.0)
}

/// 4100 robots (the engine splits encoder samples, where triggers decide, over threads only
/// from 2 x 2048 robots) on a 1 m grid in an open 66 m square with 9 anchors 25 m apart (range
/// 20 m, so each tag asks a varying subset), creeping along +x at 0.1 m/s (0.2 m in the 2 s
/// run). Even robots use the guarantee trigger with a 0.13 m prior, so they all ask at once;
/// odd ones a 1 Hz periodic trigger.
fn crowd(seed: u64, threads: usize) -> (RadioReport, Vec<(SimTime, SimEvent)>) {
    const N: usize = 4100;
    const COLS: usize = 64;
    let side = COLS as f64 + 2.0;
    let t = 0.2;
    let anchors = (0..9)
        .map(|k| Anchor {
            name: format!("a{k}"),
            position: [8.0 + 25.0 * (k % 3) as f64, 8.0 + 25.0 * (k / 3) as f64],
            height_m: 0.0,
        })
        .collect();
    let map = WorldMap {
        name: "crowd".into(),
        bounds: Bounds { min: [-t, -t], max: [side + t, side + t] },
        walls: vec![
            Wall { a: [-t, -t / 2.0], b: [side + t, -t / 2.0], thickness_m: t },
            Wall { a: [-t, side + t / 2.0], b: [side + t, side + t / 2.0], thickness_m: t },
            Wall { a: [-t / 2.0, 0.0], b: [-t / 2.0, side], thickness_m: t },
            Wall { a: [side + t / 2.0, 0.0], b: [side + t / 2.0, side], thickness_m: t },
        ],
        obstacles: vec![],
        anchors,
        rooms: vec![],
    };
    let world = Arc::new(World::from_map(map).expect("valid crowd map"));
    let robots = (0..N)
        .map(|i| {
            let start = Pose::new(1.0 + (i % COLS) as f64, 1.0 + (i / COLS) as f64, 0.0);
            let drive = Drive::straight(&start, 0.1, None).expect("valid drive");
            let trigger = if i % 2 == 0 { GUARANTEE } else { TriggerSpec::Periodic { f_hz: 1.0 } };
            let mut r = robot(&format!("r{i}"), start, drive, Some(trigger));
            r.initial_covariance = Matrix3::from_diagonal(&Vector3::new(0.0169, 0.0169, 1e-4));
            r
        })
        .collect();
    let cfg = radio(&world, TwrScheme::SsTwr, CSMA);
    let (sim, ev) = run(world, robots, Some(cfg), seed, 2.0, threads);
    (sim.radio_report().expect("a radio system"), ev.0)
}

#[test]
fn a_crowd_split_over_threads_gives_the_same_run() {
    let a = crowd(21, 1);
    let b = crowd(21, 2);
    // Measured: 117 871 rounds (guarantee tags whose rounds fail ask again at the next encoder
    // sample), 207 942 exchanges, 467 ranges; the channel is saturated, which is the point: CSMA
    // backoffs draw from the tags' streams and collisions depend on every frame's timing.
    assert!(total(&a.0, |s| s.ranges) > 0 && total(&a.0, |s| s.rounds) >= 2050, "the crowd ranged");
    assert!(a == b, "threads 1 and 2 differ");
}

#[test]
fn radio_runs_are_deterministic_and_seeds_matter() {
    for access in [Access::Aloha, CSMA] {
        let a = fingerprint(access.clone(), 11, 1);
        let b = fingerprint(access.clone(), 11, 2);
        assert!(a == b, "{access:?}: threads 1 and 2 differ");
        let c = fingerprint(access.clone(), 11, 1);
        assert!(a == c, "{access:?}: two runs of one seed differ");
        let d = fingerprint(access.clone(), 12, 1);
        assert!(a.0 != d.0 && a.1 != d.1, "{access:?}: seeds 11 and 12 gave the same run");
    }
}

fn build_err(world: Arc<World>, robots: Vec<RobotConfig>, radio: Option<RadioConfig>) -> EngineError {
    let mut b = Simulation::builder(world).seed(1).duration_s(1.0);
    for r in robots {
        b = b.robot(r);
    }
    if let Some(radio) = radio {
        b = b.radio(radio);
    }
    match b.build() {
        Ok(_) => panic!("the configuration should have been rejected"),
        Err(e) => e,
    }
}

#[test]
fn inconsistent_radio_settings_are_rejected_with_the_field_named() {
    let world = uwb_arena();
    let tagged = || vec![thesis_straight(Some(GUARANTEE))];
    // A TDMA slot shorter than one exchange.
    let ex = exchange(TwrScheme::SsTwr);
    let cfg = radio(&world, TwrScheme::SsTwr, Access::Tdma { slot_ns: ex.duration_ns - 1, slots: 4 });
    match build_err(world.clone(), tagged(), Some(cfg)) {
        EngineError::Radio { field, message } => {
            assert_eq!(field, "access");
            assert!(message.contains("slot") && message.contains("shorter"), "{message}");
        }
        e => panic!("wrong error: {e}"),
    }
    // Exactly one exchange per slot is fine.
    let cfg = radio(&world, TwrScheme::SsTwr, Access::Tdma { slot_ns: ex.duration_ns, slots: 4 });
    let mut sim = Simulation::builder(world.clone())
        .duration_s(1.0)
        .robot(thesis_straight(Some(GUARANTEE)))
        .radio(cfg)
        .build()
        .expect("a slot of one exchange is valid");
    sim.run(0, &mut Events::default()).expect("runs");
    // No anchors.
    let mut cfg = radio(&world, TwrScheme::SsTwr, Access::Aloha);
    cfg.anchors.clear();
    match build_err(world.clone(), tagged(), Some(cfg)) {
        EngineError::Radio { field, message } => {
            assert_eq!(field, "anchors");
            assert!(message.contains("anchor"), "{message}");
        }
        e => panic!("wrong error: {e}"),
    }
    // A tag without a radio system.
    match build_err(world.clone(), tagged(), None) {
        e @ EngineError::Radio { .. } => {
            let text = e.to_string();
            assert!(text.contains("'r0'") && text.contains("tag") && text.contains("radio"), "{text}");
        }
        e => panic!("wrong error: {e}"),
    }
    // A tag's trigger and ranging work on the robot's first estimator: it must have one.
    let mut blind = thesis_straight(Some(GUARANTEE));
    blind.estimators.clear();
    match build_err(world.clone(), vec![blind], Some(radio(&world, TwrScheme::SsTwr, Access::Aloha))) {
        EngineError::Config { field, message } => {
            assert_eq!(field, "robots[0].estimators");
            assert!(message.contains("tag"), "{message}");
        }
        e => panic!("wrong error: {e}"),
    }
    // A bad trigger names its field.
    let bad = vec![thesis_straight(Some(TriggerSpec::Guarantee { lambda_m: 0.2, psi: 1.5 }))];
    match build_err(world.clone(), bad, Some(radio(&world, TwrScheme::SsTwr, Access::Aloha))) {
        EngineError::Config { field, .. } => assert_eq!(field, "robots[0].tag.trigger.psi"),
        e => panic!("wrong error: {e}"),
    }
    // A bad PHY names its field.
    let mut cfg = radio(&world, TwrScheme::SsTwr, Access::Aloha);
    cfg.phy.preamble_symbols = 100;
    match build_err(world.clone(), tagged(), Some(cfg)) {
        EngineError::Radio { field, .. } => assert_eq!(field, "preamble_symbols"),
        e => panic!("wrong error: {e}"),
    }
}

/// Two identical robots side by side (1.6 m apart) on the thesis's straight run: their
/// covariances grow alike, so their guarantee triggers fire at the same encoder samples.
fn twins(seed: u64, access: Access) -> (Events, RadioReport) {
    let world = uwb_arena();
    let robots = [-1.0, -2.6]
        .iter()
        .enumerate()
        .map(|(i, y)| {
            let start = Pose::new(-4.5, *y, 0.0);
            let mut r = robot(
                &format!("r{i}"),
                start,
                Drive::straight(&start, 0.5, Some(6.0)).expect("valid drive"),
                Some(GUARANTEE),
            );
            r.initial_covariance = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.0025));
            r
        })
        .collect();
    let cfg = radio(&world, TwrScheme::SsTwr, access);
    let (sim, ev) = run(world, robots, Some(cfg), seed, 15.0, 1);
    (ev, sim.radio_report().expect("a radio system"))
}

#[test]
fn tags_that_collide_once_do_not_collide_in_lockstep_forever() {
    // Regression: every round used to start at the same fixed offset of its tag from the encoder
    // instants, so two tags whose triggers fire at the same samples and whose offsets were closer
    // than one exchange collided in every round, and the guarantee trigger retried at every
    // sample for ever (seed 18 here: 564 rounds each, 2815 collided frames, not one range in 11 s).
    // With a fresh start offset per round, a retry collides again with probability ~0.25 (the
    // 2.6 ms round against the 20 ms spread), so 10 retries (200 ms) without a fix happen with
    // probability ~1e-6 per robot.
    for access in [Access::Aloha, CSMA] {
        for seed in 0..30 {
            let (ev, report) = twins(seed, access.clone());
            for robot in 0..2 {
                let requested =
                    ev.0.iter()
                        .find(|(_, e)| *e == SimEvent { robot, kind: EventKind::RangingRequested })
                        .map(|(t, _)| t.0);
                let fixed = ev.0.iter().find_map(|(t, e)| match e {
                    SimEvent { robot: r, kind: EventKind::RangingDone { ranges, .. } }
                        if *r == robot && *ranges > 0 =>
                    {
                        Some(t.0)
                    }
                    _ => None,
                });
                let (Some(requested), Some(fixed)) = (requested, fixed) else {
                    panic!("{access:?} seed {seed} robot {robot}: requested {requested:?}, first fix {fixed:?}");
                };
                assert!(
                    fixed - requested < 200_000_000,
                    "{access:?} seed {seed} robot {robot}: first fix after {} ms",
                    (fixed - requested) / 1_000_000
                );
                // Two rounds per run, as for one robot alone; a few more when a retry was needed.
                let rounds = tag(&report, robot).rounds;
                assert!((2..=6).contains(&rounds), "{access:?} seed {seed} robot {robot}: {rounds} rounds");
            }
        }
    }
}

/// Retry backoff: with a trigger that asks at every encoder sample (a bound no fix can meet),
/// 30 tags on ALOHA keep the channel saturated and most rounds come back empty; with a
/// binary-exponential backoff after empty rounds the tags ask less, collide less per round,
/// and a larger share of their rounds delivers ranges.
#[test]
fn retry_backoff_after_empty_rounds_relieves_a_saturated_channel() {
    let world = uwb_arena();
    let greedy = TriggerSpec::Guarantee { lambda_m: 0.01, psi: 0.99 };
    let fleet: Vec<RobotConfig> = circling_fleet()
        .into_iter()
        .map(|mut r| {
            r.sensors.tag = Some(TagConfig { trigger: greedy });
            r
        })
        .collect();
    let stats = |backoff: Option<u64>| {
        let mut cfg = radio(&world, TwrScheme::SsTwr, Access::Aloha);
        cfg.retry_backoff_ns = backoff;
        let (sim, _) = run(world.clone(), fleet.clone(), Some(cfg), 5, FLEET_DURATION_S, 1);
        let report = sim.radio_report().expect("a radio system");
        let rounds = total(&report, |s| s.rounds) as f64;
        let useful = total(&report, |s| s.rounds_with_ranges) as f64;
        let collided = total(&report, |s| s.frames_collided) as f64;
        (rounds, useful / rounds, collided / rounds)
    };
    let (rounds_plain, useful_plain, coll_plain) = stats(None);
    let (rounds_backoff, useful_backoff, coll_backoff) = stats(Some(20_000_000));
    // Measured: 6 653 rounds, 5.9 % with ranges, 4.8 collided frames per round without the
    // backoff; 2 441 rounds, 47 %, 3.6 with it.
    // Thousands of rounds in each case: these are not Monte Carlo noise.
    assert!(rounds_plain > 1000.0, "the trigger saturates the channel: {rounds_plain} rounds");
    assert!(rounds_backoff < rounds_plain, "{rounds_backoff} vs {rounds_plain} rounds");
    assert!(coll_backoff < coll_plain, "collisions per round {coll_backoff} vs {coll_plain}");
    assert!(useful_backoff > useful_plain, "useful rounds {useful_backoff} vs {useful_plain}");
}
