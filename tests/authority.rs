//! End-to-end tests of the authority-sharing study (thesis ch. 5): the shipped experiments'
//! trends and the bad input the study rejects.

mod common;

use common::{f, locus, run_ok, variant_of};
use serde_json::Value;

/// The cell named `name` of a summary.
fn cell<'a>(sm: &'a Value, name: &str) -> &'a Value {
    sm["metrics"]["cells"]
        .as_array()
        .expect("cells")
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no cell {name}"))
}

/// Thesis Fig. 5.6: with the reliability guard and a neutral user, the path-following error
/// grows with the landmark reading period. 30 runs per period; the medians of the per-run
/// maximum distance to the path move by ~0.1 m per second of Delta t (0 s: ~1.1 m, 4 s:
/// ~1.6 m), far above their Monte Carlo spread (interquartile range ~0.3 m, so the median's
/// standard error is ~0.07 m at 30 runs); we ask for the ordering between 0 s and 4 s only.
/// The classic controller that trusts the estimate stays closer to a path whose landmarks are
/// always in view, and the user alone (pushing straight on) never makes the turn.
#[test]
fn the_path_error_grows_with_the_reading_period() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok("experiments/authority_reading.ron", tmp.path(), &["--runs", "30"]);
    let med = |name: &str| f(cell(&sm, name), &["max_path_error_m", "median"]);
    let (e0, e4) = (med("dt0_neutral_reliability"), med("dt4_neutral_reliability"));
    assert!(e4 > e0 + 0.2, "max path error at dt 0 s {e0} m, at 4 s {e4} m");
    let th = |name: &str| f(cell(&sm, name), &["mean_abs_e_theta_rad", "median"]);
    assert!(th("dt4_neutral_reliability") > th("dt0_neutral_reliability"));
    assert!(med("dt0_neutral_always_robot") < e0);
    assert_eq!(f(cell(&sm, "dt0_neutral_always_user"), &["share_reached"]), 0.0);
    assert_eq!(f(cell(&sm, "dt0_neutral_always_user"), &["robot_share"]), 0.0);
    assert_eq!(f(cell(&sm, "dt0_neutral_always_robot"), &["robot_share"]), 1.0);
    // The guard hands the steering back and forth: engaged for a share of the walk only.
    let share = f(cell(&sm, "dt0_neutral_reliability"), &["robot_share"]);
    assert!(share > 0.02 && share < 0.9, "robot share {share}");
    for p in ["paths_neutral_reliability.svg", "e_theta_neutral_reliability.svg", "reliability_dt4.svg"] {
        assert!(tmp.path().join("plots").join(p).is_file(), "{p}");
    }
}

/// Bad input the study rejects with exit code 2, naming the file, line and field.
#[test]
fn bad_authority_parameters_are_located_input_errors() {
    let base = "experiments/authority_reading.ron";
    let cases = [
        ("guard: (p1: 0.9, p2: 0.9,", "guard: (p1: 0.95, p2: 0.9,", "study.guard.p1"),
        ("guard: (p1: 0.9, p2: 0.9,", "guard: (p1: 0.9, p2: 1.5,", "study.guard.p2"),
        ("gamma1: -0.03", "gamma1: 0.03", "study.guard.gamma1"),
        ("reading_periods_s: [0.0, 1.0, 3.0, 4.0]", "reading_periods_s: [0.0, -1.0]", "study.reading_periods_s[1]"),
        ("points: [(5.0, -7.0), (5.0, 7.0)]", "points: [(-8.9, -7.0)]", "study.path"),
        ("model: Neutral", "model: Reckless", "Reckless"),
        ("spacing_m: 1.0", "spacing_m: 0.0", "study.landmarks[0].at.spacing_m"),
        ("spacing_m: 1.0", "spacing_m: 1e-9", "study.landmarks[0].at.spacing_m"),
        ("reading_periods_s: [0.0, 1.0, 3.0, 4.0]", "reading_periods_s: [0.0, 1.0, 1.0]", "study.reading_periods_s[2]"),
    ];
    for (from, to, want) in cases {
        let (dir, path) = variant_of(base, from, to);
        let out = dir.path().join("out");
        for cmd in [vec!["check", path.as_str()], vec!["run", path.as_str(), "--out", out.to_str().expect("utf-8")]] {
            let o = locus(&cmd);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{to}: locus {cmd:?}: {err}");
            assert!(err.contains("bad.ron:") && err.contains(want), "{to}: expected {want:?} in {err}");
            assert!(!err.contains("panicked"), "{err}");
        }
        assert!(!out.exists(), "{to}: a rejected run writes nothing");
    }
}

/// Beyond the thesis: the landmarks the placement study puts along the whole route (many)
/// against landmarks only at the decision points (four). With a neutral user and the guard,
/// the walker reaches the goal far more often with the placed landmarks (50 runs here: 92 %
/// against 2 %; 10 runs leave a binomial spread of at most 0.16 on each share) and touches
/// the walls less.
#[test]
fn landmarks_along_the_route_let_the_guard_bring_a_neutral_user_home() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok("experiments/authority_landmarks.ron", tmp.path(), &["--runs", "10"]);
    let sets = sm["metrics"]["landmarks"].as_array().expect("landmark sets");
    let count = |name: &str| sets.iter().find(|s| s["name"] == name).and_then(|s| s["count"].as_u64()).expect(name);
    assert_eq!(count("decision_points"), 4);
    assert!(count("placed") > 10, "the placement covers the 47 m corridor: {}", count("placed"));
    let get = |cell_name: &str, k: &str| f(cell(&sm, cell_name), &[k]);
    let (few, many) = ("decision_points_dt0_neutral_reliability", "placed_dt0_neutral_reliability");
    assert!(
        get(many, "share_reached") > get(few, "share_reached") + 0.4,
        "{} vs {}",
        get(many, "share_reached"),
        get(few, "share_reached")
    );
    assert!(get(many, "wall_contacts_per_run") < get(few, "wall_contacts_per_run"));
}
