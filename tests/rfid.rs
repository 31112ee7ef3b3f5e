//! End-to-end tests of the rfid study (thesis chapter 7) through the `locus` binary: bad tag
//! and reader input is rejected with a located message, and `rfid_observability` shows the
//! thesis's tag-count conclusions (each assertion states its tolerance).

use serde_json::Value;

mod common;

use common::{f, locus, run_ok, variant_of};

/// The cell of (trajectory, layout).
fn cell<'a>(sm: &'a Value, trajectory: &str, layout: &str) -> &'a Value {
    sm["metrics"]["cells"]
        .as_array()
        .expect("cells")
        .iter()
        .find(|c| c["trajectory"] == trajectory && c["layout"] == layout)
        .unwrap_or_else(|| panic!("no cell {trajectory}/{layout}"))
}

/// `check` and `run` both exit 2 with every `expect` on stderr and write nothing.
fn assert_rejected(file: &str, expect: &[&str]) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("out");
    for args in [vec!["check", file], vec!["run", file, "--quick", "--out", out.to_str().expect("utf-8")]] {
        let o = locus(&args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "locus {args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        for e in expect {
            assert!(stderr.contains(e), "locus {args:?}: stderr should contain {e:?}:\n{stderr}");
        }
    }
    assert!(!out.exists(), "a rejected run wrote {out:?}");
}

const OBS: &str = "experiments/rfid_observability.ron";

#[test]
fn a_tag_outside_the_world_is_rejected_at_its_line() {
    let (_d, f) = variant_of(OBS, "(name: \"1_tag\", tags: [(0.0, 5.0)])", "(name: \"1_tag\", tags: [(0.0, 95.0)])");
    assert_rejected(&f, &["bad.ron:", "study.layouts[0].tags[0]", "outside world 'rfid_open'"]);
}

#[test]
fn a_layout_without_tags_is_rejected() {
    let (_d, f) = variant_of(OBS, "(name: \"1_tag\", tags: [(0.0, 5.0)])", "(name: \"1_tag\", tags: [])");
    assert_rejected(&f, &["bad.ron:", "study.layouts[0].tags", "at least one tag"]);
}

#[test]
fn a_non_positive_read_range_or_noise_is_rejected() {
    let (_d, f) = variant_of(OBS, "reader: (mode:", "reader: (range_max_m: 0.0, mode:");
    assert_rejected(&f, &["bad.ron:", "study.reader.range_max_m", "> 0"]);
    let (_d, f) = variant_of(OBS, "Ideal(sigma_mps: 0.05)", "Ideal(sigma_mps: -0.05)");
    assert_rejected(&f, &["bad.ron:", "study.reader.mode.sigma_mps", "> 0"]);
    let (_d, f) = variant_of(OBS, "reader: (mode:", "reader: (beam: (half_width_rad: 0.0), mode:");
    assert_rejected(&f, &["bad.ron:", "study.reader.beam.half_width_rad"]);
}

/// Thesis 7.3.1 (Figs. 7.5-7.7) on 40 of the 100 runs. Tolerances: a cell that "diverges"
/// must end more than `divergence_m` = 1 m off in at least 70 % of the runs (100 runs gave
/// 89-95 % on the lines, so 70 % leaves room for 40-run sampling, sigma ~ 5 %); one that
/// "converges" may end off in at most 5 % (100 runs gave 0-1 %). The circle with one tag
/// drifts back and forth with its lap (100 runs: 45 % ended off): at least 20 %.
#[test]
fn observability_shows_the_thesis_tag_counts() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok(OBS, tmp.path(), &["--runs", "40"]);
    let div = |t: &str, l: &str| f(cell(&sm, t, l), &["diverged_runs"]) / 40.0;
    // Along the line through both tags: two tags are as blind as one, three suffice.
    assert!(div("y_line", "1_tag") >= 0.7, "y line, 1 tag: {}", div("y_line", "1_tag"));
    assert!(div("y_line", "2_tags") >= 0.7, "y line, 2 tags: {}", div("y_line", "2_tags"));
    assert!(div("y_line", "3_tags") <= 0.05, "y line, 3 tags: {}", div("y_line", "3_tags"));
    assert!(div("y_line", "4_tags") <= 0.05, "y line, 4 tags: {}", div("y_line", "4_tags"));
    // Off the tag line two tags suffice: near the tags the RMSE falls to centimetres (100 runs:
    // 5 cm), while one tag never gets below the initial 0.7 m. Far from every tag at the line's
    // ends the error grows again for any tag count (the thesis's first singular case).
    let min = |l: &str| f(cell(&sm, "x_line", l), &["min_rmse_position_m"]);
    assert!(div("x_line", "1_tag") >= 0.7, "x line, 1 tag: {}", div("x_line", "1_tag"));
    assert!(min("1_tag") > 0.5, "x line, 1 tag, best RMSE {}", min("1_tag"));
    assert!(min("2_tags") < 0.15, "x line, 2 tags, best RMSE {}", min("2_tags"));
    // Turning (omega != 0) two tags always suffice.
    assert!(div("circle", "1_tag") >= 0.2, "circle, 1 tag: {}", div("circle", "1_tag"));
    assert_eq!(div("circle", "2_tags"), 0.0, "circle, 2 tags");
    let end = f(cell(&sm, "circle", "2_tags"), &["final_rmse", "x_m"]);
    assert!(end < 0.1, "circle, 2 tags, final RMSE x {end}");
    // The rank of (7.11) along the path: 3 on the circle with 2 tags, never 3 with 1 tag.
    assert!(f(cell(&sm, "circle", "2_tags"), &["rank_share", "3"]) > 0.95);
    assert_eq!(f(cell(&sm, "circle", "1_tag"), &["rank_share", "3"]), 0.0);
    // The idealised reader reads every tag at every 10 ms encoder sample.
    let rate = f(cell(&sm, "circle", "4_tags"), &["reads_per_s_per_tag_in_range"]);
    assert!((rate - 100.0).abs() < 1e-6, "reads/s {rate}");
}
