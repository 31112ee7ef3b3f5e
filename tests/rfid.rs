//! End-to-end tests of the rfid study (thesis chapter 7) through the `locus` binary: bad tag
//! and reader input is rejected with a located message, and `rfid_observability` shows the
//! thesis's tag-count conclusions (each assertion states its tolerance).

use serde_json::Value;

mod common;

use common::{assert_rejected, f, run_ok, variant_of};

/// The cell of (trajectory, layout).
fn cell<'a>(sm: &'a Value, trajectory: &str, layout: &str) -> &'a Value {
    sm["metrics"]["cells"]
        .as_array()
        .expect("cells")
        .iter()
        .find(|c| c["trajectory"] == trajectory && c["layout"] == layout)
        .unwrap_or_else(|| panic!("no cell {trajectory}/{layout}"))
}

const OBS: &str = "experiments/rfid_observability.ron";

#[test]
fn a_tag_outside_the_world_is_rejected_at_its_line() {
    let (_d, f) =
        variant_of(OBS, "Tags(name: \"1_tag\", tags: [(0.0, 5.0)])", "Tags(name: \"1_tag\", tags: [(0.0, 95.0)])");
    assert_rejected(&f, &["bad.ron:", "study.layouts[0].tags[0]", "outside world 'rfid_open'"]);
}

#[test]
fn a_layout_without_tags_is_rejected() {
    let (_d, f) = variant_of(OBS, "Tags(name: \"1_tag\", tags: [(0.0, 5.0)])", "Tags(name: \"1_tag\", tags: [])");
    assert_rejected(&f, &["bad.ron:", "study.layouts[0].tags", "at least one tag"]);
}

#[test]
fn a_non_positive_read_range_or_noise_is_rejected() {
    let (_d, f) =
        variant_of(OBS, "readers: [(name: \"ideal\", mode:", "readers: [(name: \"ideal\", range_max_m: 0.0, mode:");
    assert_rejected(&f, &["bad.ron:", "study.readers[0].range_max_m", "> 0"]);
    let (_d, f) = variant_of(OBS, "Ideal(sigma_mps: 0.05)", "Ideal(sigma_mps: -0.05)");
    assert_rejected(&f, &["bad.ron:", "study.readers[0].mode.sigma_mps", "> 0"]);
    let (_d, f) = variant_of(
        OBS,
        "readers: [(name: \"ideal\", mode:",
        "readers: [(name: \"ideal\", beam: (half_width_rad: 0.0), mode:",
    );
    assert_rejected(&f, &["bad.ron:", "study.readers[0].beam.half_width_rad"]);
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

const CORRIDOR: &str = "experiments/rfid_corridor.ron";

#[test]
fn a_grid_coarser_than_the_world_is_rejected() {
    let (_d, f) = variant_of(CORRIDOR, "spacing_m: 10.0)", "spacing_m: 20.0)");
    assert_rejected(&f, &["bad.ron:", "study.layouts[5].spacing_m", "larger than world 'rfid_corridor'"]);
    let (_d, f) = variant_of(CORRIDOR, "mode: Gen2()", "mode: Gen2(wavelengths_m: [0.346, 0.0])");
    assert_rejected(&f, &["bad.ron:", "study.readers[1].mode.wavelengths_m[1]", "> 0"]);
}

/// Thesis Fig. 7.8 on 10 of the 100 runs (60 s each): with the idealised reader the median position
/// error grows as the grid gets coarser (quick runs: 3 mm at 1 m, 27 cm at 10 m; asserted: at
/// least 5x). A Gen2 reader shares its ~1300 reads/s among the tags in range: a tag of the
/// 1 m grid (~80 in range) is read a few times a second, too rarely to unwrap at 1 m/s, so
/// most of its pairs are dropped (quick: 61 %; asserted > 30 %), while on the 4 m grid none
/// are (asserted < 5 %); per-tag read rates fall with the number of tags in range.
#[test]
fn corridor_error_grows_with_the_grid_and_gen2_starves_dense_grids() {
    // 60 s of the 120 s paths keep the test short; the trends are there from the start.
    let (_d, file) = variant_of(CORRIDOR, "duration_s: 120.0", "duration_s: 60.0");
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok(&file, tmp.path(), &["--runs", "10"]);
    let get = |reader: &str, layout: &str, path: &[&str]| {
        let c = sm["metrics"]["cells"]
            .as_array()
            .expect("cells")
            .iter()
            .find(|c| c["reader"] == reader && c["layout"] == layout)
            .unwrap_or_else(|| panic!("no cell {reader}/{layout}"));
        f(c, path)
    };
    let p50 = |r: &str, l: &str| get(r, l, &["position_error_m", "p50"]);
    assert!(
        p50("ideal", "grid_10m") > 5.0 * p50("ideal", "grid_1m"),
        "{} vs {}",
        p50("ideal", "grid_10m"),
        p50("ideal", "grid_1m")
    );
    assert!(p50("ideal", "grid_4m") < p50("ideal", "grid_8m"));
    let dropped = |l: &str| get("gen2", l, &["pairs", "dropped_share"]);
    assert!(dropped("grid_1m") > 0.3, "gen2 1 m grid dropped {}", dropped("grid_1m"));
    assert!(dropped("grid_4m") < 0.05, "gen2 4 m grid dropped {}", dropped("grid_4m"));
    let rate = |l: &str| get("gen2", l, &["reads_per_s_per_tag_in_range"]);
    assert!(rate("grid_10m") > 10.0 * rate("grid_1m"), "{} vs {}", rate("grid_10m"), rate("grid_1m"));
    assert!(rate("grid_10m") < 1400.0, "one tag alone is read at most ~1300/s: {}", rate("grid_10m"));
}

/// Thesis Table 7.1 as maps: with omega = 0 every rank-deficient point of the two-tag map
/// lies on a heading line through a tag (y = x tan(theta) +- l), and there are some (the
/// grid step is 0.25 m, the threshold 1e-4: 46 points); a third tag leaves none but the
/// tags' own points. Fig. 7.4:
/// the densest cells of the posterior lie on the ambiguity circles (within the 0.2 m grid).
#[test]
fn maps_show_table_7_1_and_the_fig_7_4_circles() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let sm = run_ok("experiments/rfid_maps.ron", tmp.path(), &[]);
    let map = |name: &str| {
        sm["metrics"]["rank_maps"].as_array().expect("maps").iter().find(|m| m["name"] == name).cloned().expect("map")
    };
    let two = map("two_tags_straight");
    assert!(f(&two, &["rank_deficient_points"]) >= 10.0, "{two}");
    assert_eq!(f(&two, &["deficient_on_tag_heading_lines_share"]), 1.0, "{two}");
    // Only the three grid points exactly at a tag (direction undefined, rank 0) remain.
    assert!(f(&map("three_tags_straight"), &["rank_deficient_points"]) <= 3.0);
    let d = f(&sm["metrics"]["posterior"], &["top20_max_distance_to_circle_m"]);
    assert!(d < 0.2, "densest cells {d} m from the nearest ambiguity circle");
    assert!(tmp.path().join("plots/posterior_fig_7_4.svg").exists());
}
