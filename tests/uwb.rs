//! End-to-end tests of the UWB tracking study (thesis chapter 6) through the `locus` binary:
//! bad radio and trigger input is rejected with a located message, and the shipped
//! experiments show the thesis's trends (each assertion states its tolerance).

use serde_json::Value;

mod common;

use common::{assert_rejected, f, run_ok, variant_of};

/// The cell of (variant, policy).
fn cell<'a>(sm: &'a Value, variant: &str, policy: &str) -> &'a Value {
    sm["metrics"]["cells"]
        .as_array()
        .expect("cells")
        .iter()
        .find(|c| c["variant"] == variant && c["policy"] == policy)
        .unwrap_or_else(|| panic!("no cell {variant}/{policy}"))
}

#[test]
fn psi_outside_the_unit_interval_is_rejected() {
    let (_d, f) = variant_of(
        "experiments/uwb_straight.ron",
        "trigger: Guarantee(lambda_m: 0.2, psi: 0.75)",
        "trigger: Guarantee(lambda_m: 0.2, psi: 1.5)",
    );
    assert_rejected(&f, &["study.policies[0].trigger.psi", "must be in (0, 1)"]);
    let (_d, f) = variant_of("experiments/uwb_straight.ron", "psi: 0.75,", "psi: 0.0,");
    assert_rejected(&f, &["study.psi", "must be in (0, 1)"]);
}

#[test]
fn non_positive_lambda_is_rejected() {
    let (_d, f) = variant_of("experiments/uwb_straight.ron", "Guarantee(lambda_m: 0.2", "Guarantee(lambda_m: -0.2");
    assert_rejected(&f, &["study.policies[0].trigger.lambda_m", "> 0"]);
    let (_d, f) = variant_of("experiments/uwb_straight.ron", "lambda_m: 0.2,\n", "lambda_m: 0.0,\n");
    assert_rejected(&f, &["study.lambda_m"]);
}

#[test]
fn a_data_rate_the_radio_does_not_have_is_rejected() {
    let (_d, f) = variant_of("experiments/uwb_straight.ron", "data_rate: Mbps6_8", "data_rate: Mbps27");
    assert_rejected(&f, &["bad.ron:", "Mbps27"]);
    let (_d, f) = variant_of("experiments/uwb_straight.ron", "preamble_symbols: 128", "preamble_symbols: 100");
    assert_rejected(&f, &["radio.phy.preamble_symbols", "128"]);
}

#[test]
fn tdma_slots_shorter_than_an_exchange_are_rejected() {
    let (_d, f) =
        variant_of("experiments/uwb_straight.ron", "twr: SsTwr,", "twr: SsTwr,\n        access: Tdma(slot_us: 300.0),");
    assert_rejected(&f, &["radio.access.slot_us", "shorter than one"]);
}

#[test]
fn a_reply_delay_shorter_than_the_poll_is_rejected() {
    let (_d, f) =
        variant_of("experiments/uwb_straight.ron", "twr: SsTwr,", "twr: SsTwr,\n        reply_delay_us: 100.0,");
    assert_rejected(&f, &["reply_delay_us"]);
}

#[test]
fn a_world_without_anchors_is_rejected() {
    let (d, f) =
        variant_of("experiments/uwb_straight.ron", "world: Builtin(\"uwb_arena\"),", "world: File(\"empty.ron\"),");
    std::fs::write(
        d.path().join("empty.ron"),
        "(name: \"empty\", bounds: (min: (-8.0, -6.0), max: (3.0, 6.0)), walls: [], obstacles: [], anchors: [], rooms: [])",
    )
    .expect("write world");
    assert_rejected(&f, &["radio", "has no anchors"]);
}

#[test]
fn an_anchor_inside_a_wall_is_rejected() {
    let (d, f) =
        variant_of("experiments/uwb_straight.ron", "world: Builtin(\"uwb_arena\"),", "world: File(\"walled.ron\"),");
    std::fs::write(
        d.path().join("walled.ron"),
        "(name: \"walled\", bounds: (min: (-8.0, -6.0), max: (3.0, 6.0)), \
         walls: [(a: (0.0, -3.0), b: (0.0, 3.0), thickness_m: 0.4)], obstacles: [], \
         anchors: [(name: \"a1\", position: (0.05, 0.0))], rooms: [])",
    )
    .expect("write world");
    assert_rejected(&f, &["anchors[0].position", "inside"]);
}

/// Thesis Fig. 6.4: on the straight line the guarantee policy meets psi at its worst-case
/// instants. 300 runs x 2 fusions give 600 worst-case errors: the binomial Monte Carlo sigma
/// at psi = 0.75 is 0.018, and the study's `meets_psi` allows 3 of them.
#[test]
fn straight_line_guarantee_meets_psi_at_the_worst_case() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok("experiments/uwb_straight.ron", tmp.path(), &[]);
    let g = cell(&sm, "base", "guarantee");
    assert_eq!(g["worst_case"]["meets_psi"], true, "{g}");
    assert!(f(g, &["worst_case", "count"]) >= 300.0, "{g}");
    // It is also tight: the adaptive trigger does not over-provision (within 5 sigma above psi).
    assert!(f(g, &["worst_case", "within_lambda"]) < 0.75 + 5.0 * f(g, &["worst_case", "mc_sigma"]), "{g}");
}

/// Thesis Table 6.2: the trigger frequency grows with k and barely with nu.
#[test]
fn sensitivity_trigger_rate_grows_with_k_and_barely_with_nu() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok("experiments/uwb_sensitivity.ron", tmp.path(), &[]);
    let rate = |v: &str| f(cell(&sm, v, "l0_2_p0_75"), &["trigger_rate_hz"]);
    for nu in ["0_0004", "0_01"] {
        let (lo, mid, hi) =
            (rate(&format!("k0_0004_nu{nu}")), rate(&format!("k0_004_nu{nu}")), rate(&format!("k0_04_nu{nu}")));
        // Table 6.2: 0.02 -> 0.07 -> 0.52 Hz; a factor of 3 between columns is far from noise
        // (40 runs x 120 s give thousands of triggers at k = 0.04).
        assert!(lo <= mid && 3.0 * mid < hi, "nu {nu}: rates {lo} {mid} {hi}");
    }
    // nu from 0.0004 to 0.01 (25x) changes the k = 0.04 rate by far less than k does (Table
    // 6.2: +15 %); allow up to +60 %.
    let (a, b) = (rate("k0_04_nu0_0004"), rate("k0_04_nu0_01"));
    assert!(b >= a && b < 1.6 * a, "nu effect: {a} -> {b}");
    // Every adaptive policy that fused meets its own psi at the worst case (Fig. 6.5).
    for c in sm["metrics"]["cells"].as_array().expect("cells") {
        if c["worst_case"]["count"].as_u64().unwrap_or(0) >= 100 {
            assert_eq!(c["worst_case"]["meets_psi"], true, "{c}");
        }
    }
}

/// Thesis Fig. 6.8: at 1.5 m/s periodic sampling below the adaptive maximum misses the bound
/// while the adaptive trigger meets it with fewer exchanges than periodic at that maximum.
#[test]
fn warehouse_adaptive_beats_periodic_at_high_speed() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok("experiments/uwb_warehouse.ron", tmp.path(), &[]);
    let a = cell(&sm, "v1_5", "adaptive");
    let pmin = cell(&sm, "v1_5", "periodic_min");
    let pmax = cell(&sm, "v1_5", "periodic_max");
    assert_eq!(a["worst_case"]["meets_psi"], true, "{a}");
    assert_eq!(pmin["worst_case"]["meets_psi"], false, "{pmin}");
    assert_eq!(pmax["worst_case"]["meets_psi"], true, "{pmax}");
    assert!(f(a, &["per_robot", "exchanges"]) < f(pmax, &["per_robot", "exchanges"]), "{a}\n{pmax}");
    // The periodic rates are the adaptive policy's own pseudo-frequency statistics.
    assert!(f(pmin, &["trigger", "f_hz"]) < f(pmax, &["trigger", "f_hz"]));
}

/// Thesis Fig. 6.9: the guarantee trigger asks less often than the eigenvalue one at equal
/// (lambda, psi) (thesis: 24-36 % fewer), and both meet the bound.
#[test]
fn guarantee_triggers_less_often_than_eigen() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok("experiments/uwb_vs_eigen.ron", tmp.path(), &[]);
    for pair in ["l0_3_p0_8", "l0_2_p0_9"] {
        let g = cell(&sm, "base", &format!("guarantee_{pair}"));
        let e = cell(&sm, "base", &format!("eigen_{pair}"));
        let (rg, re) = (f(g, &["trigger_rate_hz"]), f(e, &["trigger_rate_hz"]));
        // At least 15 % fewer (thesis 24-36 %); thousands of triggers make this far from noise.
        assert!(rg < 0.85 * re, "{pair}: guarantee {rg} Hz vs eigen {re} Hz");
        assert_eq!(g["worst_case"]["meets_psi"], true, "{g}");
        assert_eq!(e["worst_case"]["meets_psi"], true, "{e}");
    }
}

/// The fleet experiment's sweep in quick mode: TDMA never collides, ALOHA does once many
/// tags share the channel, and outputs are identical for 1 and 2 threads.
#[test]
fn fleet_quick_collisions_and_determinism() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let one = tmp.path().join("one");
    let sm = run_ok("experiments/uwb_fleet.ron", &one, &["--quick", "--threads", "1"]);
    let coll = |v: &str, p: &str| f(cell(&sm, v, p), &["per_robot", "frames_collided"]);
    assert_eq!(coll("tdma_ss_n200", "periodic_2hz"), 0.0);
    assert!(coll("aloha_ss_n200", "periodic_2hz") > 0.0);
    assert_eq!(coll("aloha_ss_n1", "periodic_2hz"), 0.0, "a lone tag cannot collide");
    let two = tmp.path().join("two");
    run_ok("experiments/uwb_fleet.ron", &two, &["--quick", "--threads", "2"]);
    for file in ["summary.json", "runs.csv"] {
        assert_eq!(
            std::fs::read(one.join(file)).expect("read"),
            std::fs::read(two.join(file)).expect("read"),
            "{file}"
        );
    }
}

/// A fleet laid out tighter than its bodies cannot start: that is the experiment's fault, so
/// `check` (which builds every cell's simulation) and `run` both say so with exit code 2 and
/// the field to change, before anything is simulated or written.
#[test]
fn a_fleet_packed_tighter_than_its_bodies_is_bad_input_for_check_and_run() {
    let (_dir, path) = variant_of("experiments/uwb_fleet.ron", "fleet_spacing_m: 0.6", "fleet_spacing_m: 0.3");
    assert_rejected(&path, &["bad.ron:", "study.fleet_spacing_m: 0.3 m is not more than"]);
}

/// Runs every shipped experiment with a guarantee trigger in-process with the trigger audit on
/// (`locus_robots::triggers::audit`: each guarantee decision also evaluates the quadrature and
/// takes its decision) and checks that every decision the certified bound settled alone is
/// the quadrature's. Returns `(decisions, settled by the bound)` over all of them. (This
/// binary's other tests run `locus` as a child process, so nothing else decides guarantee
/// triggers in this process meanwhile.)
fn audit_shipped_guarantee_experiments(quick: bool) -> (u64, u64) {
    use locus_experiments::batch::{self, BatchOptions};
    use locus_experiments::schema::LoadedExperiment;
    use locus_experiments::setup::Prepared;
    use locus_robots::triggers::audit;

    let (mut decisions, mut settled) = (0, 0);
    for file in common::shipped_files() {
        let path = std::path::Path::new(common::ROOT).join("experiments").join(&file);
        let source = std::fs::read_to_string(&path).expect("read experiment");
        if !source.contains("Guarantee(") {
            continue;
        }
        if let Some(reason) = common::missing_dataset(&source) {
            eprintln!("{file}: skipped, {reason}");
            continue;
        }
        let loaded = LoadedExperiment::from_file(&path).expect("shipped experiments load");
        let prepared = Prepared::new(&loaded, quick).expect("shipped experiments prepare");
        let out = tempfile::tempdir().expect("temp dir");
        let opts = BatchOptions {
            threads: 2,
            shard: None,
            trace: false,
            tum: false,
            run0_sink: None,
            progress: None,
            resume: Default::default(),
            stop: None,
            build_id: "audit",
            notice: None,
        };
        audit::start();
        let outcome = batch::run(&prepared, out.path(), opts);
        let counts = audit::stop();
        outcome.expect("shipped experiments run");
        assert_eq!(counts.mismatches, 0, "{file}: the bound decided otherwise than the quadrature: {counts:?}");
        assert!(counts.decisions > 0, "{file} has a guarantee trigger but decided nothing");
        eprintln!(
            "{file}: {} guarantee decisions, {} needed the quadrature ({:.3} % settled by the bound)",
            counts.decisions,
            counts.decisions - counts.settled_by_bound,
            100.0 * counts.settled_by_bound as f64 / counts.decisions as f64
        );
        decisions += counts.decisions;
        settled += counts.settled_by_bound;
    }
    (decisions, settled)
}

#[test]
fn the_guarantee_bound_decides_as_the_quadrature_on_the_shipped_experiments() {
    let (decisions, settled) = audit_shipped_guarantee_experiments(true);
    // Not vacuous: the bound must settle most decisions (it settled 100 % when written) or the
    // comparison above compared little.
    assert!(settled * 10 > decisions * 9, "the bound settled only {settled} of {decisions} decisions");
}

/// The same on the full experiments (minutes): `cargo test --release --test uwb -- --ignored`.
#[test]
#[ignore = "full-length runs of every UWB experiment"]
fn the_guarantee_bound_decides_as_the_quadrature_on_the_full_shipped_experiments() {
    let (decisions, settled) = audit_shipped_guarantee_experiments(false);
    assert!(settled * 10 > decisions * 9, "the bound settled only {settled} of {decisions} decisions");
}

/// uwb_faults --quick: faults act only where they are switched on, each is counted, and a told
/// filter changes what it models: an anchor in an outage is not asked (so no frame is
/// dropped), and the widened slip-zone noise makes the guarantee trigger ask more often.
#[test]
fn faults_act_where_switched_on_and_a_told_filter_knows() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok("experiments/uwb_faults.ron", tmp.path(), &["--quick"]);
    let effects = |variant: &str, policy: &str| -> Vec<(String, f64)> {
        let c = cell(&sm, variant, policy);
        c["faults"]["per_fault"]
            .as_array()
            .expect("per_fault")
            .iter()
            .map(|p| (p["kind"].as_str().expect("kind").to_string(), f(p, &["effects_per_run"])))
            .collect()
    };
    for policy in ["guarantee", "periodic_mean", "periodic_max", "periodic_same_rate"] {
        let off = cell(&sm, "nofault", policy);
        assert_eq!(off["faults"]["mode"], "off");
        assert!(
            effects("nofault", policy).iter().all(|(_, e)| *e == 0.0),
            "{policy}: {:?}",
            effects("nofault", policy)
        );
        assert_eq!(f(off, &["faults", "extra_exchanges_per_robot_vs_off"]), 0.0);
        let untold = effects("untold", policy);
        assert!(untold.iter().all(|(_, e)| *e > 0.0), "untold {policy}: every fault acts: {untold:?}");
        let told = effects("told", policy);
        let outage = told.iter().find(|(k, _)| k == "anchor_outage").expect("an outage");
        assert_eq!(outage.1, 0.0, "told {policy}: anchors in an outage are not asked");
    }
    let rate = |variant: &str| f(cell(&sm, variant, "guarantee"), &["trigger_rate_hz"]);
    assert!(rate("told") > rate("untold"), "told {} Hz, untold {} Hz", rate("told"), rate("untold"));
}
