//! End-to-end tests of the landmark placement study (thesis chapter 4) through the `locus`
//! binary: bad camera, target and path input is rejected with a located message, and the
//! shipped experiments show the thesis's results (each assertion states its tolerance).

use serde_json::Value;
use std::path::PathBuf;

mod common;

use common::{f, locus, run_ok, variant_of};

/// The solutions of configuration `name` (`camera`, `rgbd`, `no_rgbd`).
fn solutions<'a>(sm: &'a Value, name: &str) -> &'a Vec<Value> {
    sm["metrics"]["configs"]
        .as_array()
        .expect("configs")
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no config {name}"))["solutions"]
        .as_array()
        .expect("solutions")
}

/// `run` exits 2 with every `expect` on stderr and writes nothing.
fn assert_rejected(args: &[&str], expect: &[&str]) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("out");
    let mut all = args.to_vec();
    all.extend(["--quick", "--out", out.to_str().expect("utf-8")]);
    let o = locus(&all);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "locus {all:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for e in expect {
        assert!(stderr.contains(e), "locus {all:?}: stderr should contain {e:?}:\n{stderr}");
    }
    assert!(!out.exists(), "a rejected run wrote {out:?}");
}

const CORRIDOR: &str = "experiments/placement_corridor.ron";
const SDA: &str = "sda: (r_min_m: 0.8, r_max_m: 2.5, aperture_rad: 1.0471975511965976),\n            miss";

#[test]
fn an_sda_with_r_not_below_r_max_is_rejected() {
    let (_d, f) = variant_of(
        CORRIDOR,
        SDA,
        "sda: (r_min_m: 2.5, r_max_m: 2.5, aperture_rad: 1.0471975511965976),\n            miss",
    );
    assert_rejected(&["run", &f], &["bad.ron:", "study.camera.sda.r_min_m", "must be < r_max_m"]);
}

#[test]
fn an_aperture_outside_zero_pi_is_rejected() {
    let (_d, f) = variant_of(CORRIDOR, SDA, "sda: (r_min_m: 0.8, r_max_m: 2.5, aperture_rad: 3.5),\n            miss");
    assert_rejected(&["run", &f], &["study.camera.sda.aperture_rad"]);
}

#[test]
fn a_target_below_the_fix_uncertainty_is_rejected() {
    let (_d, f) = variant_of(CORRIDOR, "xi_m: 0.8,", "xi_m: 0.05,");
    assert_rejected(&["run", &f], &["study.xi_m", "u_p(N)"]);
}

#[test]
fn an_unbuilt_solver_and_a_zero_node_budget_are_rejected() {
    let at = "detection_confidence: 0.95,";
    if !cfg!(feature = "highs") {
        let (_d, f) = variant_of(CORRIDOR, at, "detection_confidence: 0.95,\n        exact_solver: Highs,");
        assert_rejected(&["run", &f], &["bad.ron:", "study.exact_solver", "--features highs"]);
    }
    let (_d, f) = variant_of(CORRIDOR, at, "detection_confidence: 0.95,\n        exact_node_limit: 0,");
    assert_rejected(&["run", &f], &["study.exact_node_limit", "between 1 and"]);
}

#[test]
fn an_empty_path_set_is_rejected() {
    let (_d, f) = variant_of(CORRIDOR, "paths: Corridor(count: 100),", "paths: Corridor(count: 0),");
    assert_rejected(&["run", &f], &["study.paths", "empty"]);
}

#[test]
fn a_missing_dataset_directory_is_rejected() {
    assert_rejected(
        &["run", "experiments/placement_ewap.ron", "--data", "/nonexistent/seq_eth"],
        &["/nonexistent/seq_eth", "README"],
    );
    // --data on an experiment without a dataset is a mistake too.
    assert_rejected(&["run", CORRIDOR, "--data", "/tmp"], &["--data"]);
}

#[test]
fn a_malformed_dataset_names_the_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("obsmat.txt"), "1 1 0.0 0.0 0.0 0.0 0.0 0.0\n2 1 zero 0 0 0 0 0\n").expect("write");
    std::fs::write(dir.path().join("map.xml"), "<Map></Map>\n").expect("write");
    let d = dir.path().to_str().expect("utf-8");
    assert_rejected(&["run", "experiments/placement_ewap.ron", "--data", d], &["obsmat.txt:2:", "pos_x"]);
}

/// The EWAP dataset under the datasets root (`LOCUS_DATA`, else `../shared/datasets` next to
/// the checkout, as in CI), when it is there.
fn ewap_dir() -> Option<PathBuf> {
    let d = common::data_root().join("ewap/seq_eth");
    d.join("obsmat.txt").exists().then_some(d)
}

/// Thesis Table 4.6: the RGB-D camera reduces the landmarks for every cover counter; greedy
/// never beats the exact minimum, which never beats the LP bound; and the held-out paths keep
/// u_p under xi with the deployment chosen by (4.8).
#[test]
fn corridor_rgbd_reduces_the_landmarks_for_every_n() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok(CORRIDOR, tmp.path(), &[]);
    let (with, without) = (solutions(&sm, "rgbd"), solutions(&sm, "no_rgbd"));
    assert_eq!(with.len(), 7);
    for (a, b) in with.iter().zip(without) {
        assert!(f(a, &["greedy"]) < f(b, &["greedy"]), "n {}: RGB-D {} vs {}", a["n"], a["greedy"], b["greedy"]);
        for s in [a, b] {
            let exact = f(s, &["exact_minimum"]);
            assert!(f(s, &["lp_lower_bound_m_b"]) <= exact + 1e-6 && exact <= f(s, &["greedy"]), "{s}");
            // The local search never does worse than greedy nor better than the optimum, and
            // the gaps are what the counts say.
            let local = f(s, &["local_search"]);
            assert!(exact <= local && local <= f(s, &["greedy"]), "{s}");
            assert_eq!(f(s, &["greedy_gap_to_optimum"]), f(s, &["greedy"]) - exact, "{s}");
            assert_eq!(f(s, &["local_search_gap_to_optimum"]), local - exact, "{s}");
            assert_eq!(s["exact_status"], "optimal");
        }
    }
    // Counts grow with n (Table 4.6's rows).
    assert!(without.windows(2).all(|w| f(&w[0], &["greedy"]) < f(&w[1], &["greedy"])));
    assert!(sm["metrics"]["cover_counter_meeting_detection_confidence"].as_u64().is_some());
    // 20 held-out paths x 10 runs: the NBE's own u_p stays under xi on at least 95 % (the
    // deployment is chosen so that each path misses n landmarks in a row with < 5 %).
    assert!(
        f(&sm, &["metrics", "validation", "nbe", "share_u_p_within_xi"]) >= 0.95,
        "{}",
        sm["metrics"]["validation"]
    );
    // Outputs a user needs: the deployment and, per configuration, the LP file of the
    // counter it deploys (the default `lp_files: Deployed`), no other.
    let deployed = |name: &str| {
        let c =
            sm["metrics"]["configs"].as_array().expect("configs").iter().find(|c| c["name"] == name).expect("config");
        c["cover_counter_meeting_detection_confidence"].as_u64().unwrap_or(1)
    };
    let (lp_rgbd, lp_no) =
        (format!("coverage_rgbd_n{}.lp", deployed("rgbd")), format!("coverage_no_rgbd_n{}.lp", deployed("no_rgbd")));
    for file in ["landmarks.csv", "landmarks.ron", &lp_rgbd, &lp_no, "plots/map_rgbd.svg", "plots/landmarks_vs_n.svg"] {
        assert!(tmp.path().join(file).is_file(), "{file}");
    }
    assert_eq!(lp_files(tmp.path()), vec![lp_no.clone(), lp_rgbd], "only the deployed counters' LP files");
    let lp = std::fs::read_to_string(tmp.path().join(&lp_no)).expect("lp");
    assert!(lp.starts_with("\\") || lp.contains("Minimize"), "CPLEX LP: {}", &lp[..lp.len().min(200)]);
    // Its header names the counter and the clause count the summary gives for it.
    let n = deployed("no_rgbd");
    let sol = without.iter().find(|s| s["n"].as_u64() == Some(n)).expect("deployed solution");
    assert!(
        lp.lines().next().is_some_and(|l| l.contains(&format!("{} clauses, cover counter n = {n}", sol["clauses"]))),
        "{}",
        &lp[..lp.len().min(200)]
    );
}

/// The `.lp` files in `dir`, sorted.
fn lp_files(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .expect("read dir")
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|f| f.ends_with(".lp"))
        .collect();
    v.sort();
    v
}

/// `lp_files: All` writes every configuration's problem for every counter (the same file
/// for the deployed one as the default writes); `Off` writes none, and nothing else changes.
#[test]
fn lp_files_all_and_off() {
    let base = tempfile::tempdir().expect("temp dir");
    let sm = run_ok(CORRIDOR, base.path(), &["--quick"]);
    for (choice, expect) in [("All", 14), ("Off", 0)] {
        let (_dir, path) = variant_of(CORRIDOR, "cover_counters:", &format!("lp_files: {choice}, cover_counters:"));
        let tmp = tempfile::tempdir().expect("temp dir");
        let other = run_ok(&path, tmp.path(), &["--quick"]);
        assert_eq!(other["metrics"], sm["metrics"], "{choice}: the placement does not depend on the files written");
        let files = lp_files(tmp.path());
        assert_eq!(files.len(), expect, "{choice}: {files:?}");
        for f in lp_files(base.path()) {
            if choice == "All" {
                let a = std::fs::read(base.path().join(&f)).expect("default file");
                assert_eq!(a, std::fs::read(tmp.path().join(&f)).expect("all file"), "{f}");
            }
        }
    }
}

/// Thesis 4.4.1 / Fig. 4.5: on 800 planner paths greedy lies between m_b and M_b and at or
/// above the exact minimum; random deployments of more landmarks than greedy's meet xi on
/// far fewer paths; and 200 held-out paths mostly keep u_p under xi (thesis: at most 6 % fail).
#[test]
fn floor_greedy_between_bounds_and_better_than_random() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok("experiments/placement_floor.ron", tmp.path(), &[]);
    let s = &solutions(&sm, "camera")[0];
    let (g, lo, hi) = (f(s, &["greedy"]), f(s, &["lp_lower_bound_m_b"]), f(s, &["lp_rounding_upper_bound_M_b"]));
    assert!(lo <= g && g <= hi, "m_b {lo} <= greedy {g} <= M_b {hi}");
    if let Some(e) = s["exact_minimum"].as_f64() {
        assert!(lo <= e + 1e-6 && e <= g, "exact {e}");
    }
    // The proven bound brackets the optimum from below, whatever the budget left.
    let (bound, local) = (f(s, &["exact_lower_bound"]), f(s, &["local_search"]));
    assert!((lo - 1e-6).ceil() <= bound && bound <= local && local <= g, "{s}");
    assert_eq!(f(s, &["paths_meeting_xi_by_clauses"]), 1.0);
    let nc = f(&sm, &["metrics", "candidates"]);
    for r in sm["metrics"]["random_baseline"].as_array().expect("random") {
        // Whenever random places at least as many landmarks as greedy but fewer than 50 %
        // of the candidates, its mean share of paths meeting xi is far below greedy's 100 %.
        if f(r, &["landmarks"]) >= g && f(r, &["fraction"]) < 0.5 {
            assert!(f(r, &["mean_paths_meeting_xi"]) < 0.8, "{r}");
        }
    }
    assert!(nc > g);
    assert!(f(&sm, &["metrics", "validation", "nbe", "share_u_p_within_xi"]) >= 0.9, "{}", sm["metrics"]["validation"]);
    assert!(tmp.path().join("plots/random_vs_greedy.svg").is_file());
}

/// Thesis 4.4.2: on the EWAP ETH paths the held-out 72 meet xi (thesis 98.5 % with R = 4 m,
/// 100 % with R = 8 m); with R = 8 m fewer landmarks are needed. Runs only where the dataset
/// is (`LOCUS_DATA`; CI has it at ../shared/datasets).
#[test]
fn ewap_held_out_paths_meet_xi() {
    let Some(dir) = ewap_dir() else {
        eprintln!("skipped: no EWAP dataset under {} (set LOCUS_DATA)", common::data_root().display());
        return;
    };
    let d = dir.to_str().expect("utf-8");
    let tmp = tempfile::tempdir().expect("temp dir");
    let r4 = run_ok("experiments/placement_ewap.ron", &tmp.path().join("r4"), &["--data", d]);
    let r8 = run_ok("experiments/placement_ewap_r8.ron", &tmp.path().join("r8"), &["--data", d]);
    assert_eq!(f(&r4, &["metrics", "paths"]), 288.0);
    assert_eq!(f(&r4, &["metrics", "validation_paths"]), 72.0);
    for sm in [&r4, &r8] {
        // 72 paths x 5 runs; 0.95 leaves room for a few paths the replayed walker drifts on.
        assert!(
            f(sm, &["metrics", "validation", "nbe", "share_u_p_within_xi"]) >= 0.95,
            "{}",
            sm["metrics"]["validation"]
        );
        let s = &solutions(sm, "camera")[0];
        assert!(f(s, &["lp_lower_bound_m_b"]) <= f(s, &["greedy"]));
    }
    assert!(f(&solutions(&r8, "camera")[0], &["greedy"]) <= f(&solutions(&r4, "camera")[0], &["greedy"]));
    assert!(f(&r8, &["metrics", "candidates"]) < f(&r4, &["metrics", "candidates"]));
}

/// Social-force pedestrians in the corridor with a zone where no landmark may go (thesis
/// 4.4, Fig. 4.6 (b)): the placement runs end to end, no landmark lands in the zone, and the
/// windows the zone leaves without candidates are reported.
#[test]
fn social_force_paths_with_a_no_landmark_zone() {
    let zone = "no_landmark_zones: [[(20.0, -1.0), (40.0, -1.0), (40.0, 5.0), (20.0, 5.0)]],\n        paths: SocialForce(count: 60),";
    let (_d1, free) = variant_of(CORRIDOR, "paths: Corridor(count: 100),", "paths: SocialForce(count: 60),");
    let (_d2, zoned) = variant_of(CORRIDOR, "paths: Corridor(count: 100),", zone);
    let tmp = tempfile::tempdir().expect("temp dir");
    let a = run_ok(&free, &tmp.path().join("free"), &["--runs", "1"]);
    let b = run_ok(&zoned, &tmp.path().join("zoned"), &["--runs", "1"]);
    assert_eq!(f(&a, &["metrics", "paths"]), 60.0);
    assert!(f(&b, &["metrics", "candidates"]) < f(&a, &["metrics", "candidates"]));
    let csv = std::fs::read_to_string(tmp.path().join("zoned/landmarks.csv")).expect("landmarks.csv");
    for line in csv.lines().skip(1) {
        let cols: Vec<&str> = line.split(',').collect();
        let (x, y): (f64, f64) = (cols[3].parse().expect("x"), cols[4].parse().expect("y"));
        assert!(!((20.0..=40.0).contains(&x) && (-1.0..=5.0).contains(&y)), "landmark in the zone: {line}");
    }
    // Windows inside the zone see no candidate: they are counted, not silently dropped.
    let windows = |sm: &Value| f(&sm["metrics"]["configs"][1], &["windows_without_candidates"]);
    assert!(windows(&b) >= windows(&a));
}

/// Shard files carry the placement (the study's prepare stage), so `locus merge` reports
/// without optimising again: two merges of the same shards, given in either order, write the
/// same `timings.json` (the wall times of the first shard's placement; optimising again would
/// measure new ones), and the merged `summary.json` is the unsharded one.
#[test]
fn merging_placement_shards_reuses_their_placement() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let d = |n: &str| tmp.path().join(n);
    let s = |p: &std::path::Path| p.to_str().expect("utf-8").to_string();
    let exp = "experiments/placement_corridor.ron";
    run_ok(exp, &d("whole"), &["--quick"]);
    for i in 0..2 {
        let o = locus(&["run", exp, "--quick", "--shard", &format!("{i}/2"), "--out", &s(&d(&format!("s{i}")))]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    for (out, order) in [("m01", ["s0", "s1"]), ("m10", ["s1", "s0"])] {
        let o = locus(&["merge", &s(&d(order[0])), &s(&d(order[1])), "--out", &s(&d(out))]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let read = |dir: &str, f: &str| std::fs::read(d(dir).join(f)).unwrap_or_else(|e| panic!("{dir}/{f}: {e}"));
    assert_eq!(read("m01", "timings.json"), read("m10", "timings.json"));
    for f in ["summary.json", "runs.csv", "landmarks.csv"] {
        assert_eq!(read("m01", f), read("whole", f), "{f}");
    }
}
