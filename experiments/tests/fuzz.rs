//! Fuzzing the experiment loader (issue 9): every shipped experiment (and a fixture with a map
//! file world), mutated token by token, goes through what `locus check` does: parse and
//! validate (`LoadedExperiment::from_str`), load the world and build the robots
//! (`Prepared::new`, quick or not) and the study's own check (`batch::check_study`).
//! Properties: nothing panics, every rejection is bad input (exit 2, never a running failure)
//! naming the file, and an error about a field has a line and column inside the file.
//! Bounded and reproducible; see `tests/common/fuzzing.rs` for running longer.

#[path = "../../tests/common/fuzzing.rs"]
mod fuzzing;

use fuzzing::{apply, fuzz, mutations};
use locus_experiments::schema::LoadedExperiment;
use locus_experiments::setup::Prepared;
use locus_experiments::{Error, InputError, batch, shipped};
use proptest::prelude::*;
use std::path::{Path, PathBuf};

/// The datasets root (`LOCUS_DATA`, else `shared/datasets` next to the repository, where CI
/// has it), when it is there.
fn data_root() -> Option<PathBuf> {
    let root = match std::env::var_os("LOCUS_DATA") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/datasets"),
    };
    root.is_dir().then(|| std::fs::canonicalize(&root).unwrap_or(root))
}

/// `(name, source, base directory)` of each seed experiment. `$LOCUS_DATA` is spelled out as
/// the datasets root, so that the dataset experiments load their data in-process.
fn seeds() -> Vec<(String, String, PathBuf)> {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let root = data_root();
    let mut v: Vec<(String, String, PathBuf)> = shipped::SHIPPED
        .iter()
        .map(|(file, src)| {
            let src = match &root {
                Some(r) => src.replace("$LOCUS_DATA", &r.display().to_string()),
                None => src.to_string(),
            };
            (file.to_string(), src, manifest.to_path_buf())
        })
        .collect();
    let fixtures = manifest.join("../tests/data");
    let file_world = std::fs::read_to_string(fixtures.join("file_world.ron")).expect("tests/data/file_world.ron");
    v.push(("file_world.ron".into(), file_world, fixtures));
    v
}

/// `e` names `origin` and, when it is about a field, its line and column within `source`.
fn located(e: &InputError, origin: &Path, source: &str) -> Result<(), String> {
    if e.file.as_deref() != Some(origin) {
        return Err(format!("error does not name the file: {e}"));
    }
    if e.message.trim().is_empty() {
        return Err(format!("error without a message: {e:?}"));
    }
    if e.field.is_some() && e.position.is_none() {
        return Err(format!("error about a field has no position: {e}"));
    }
    if let Some((line, col)) = e.position {
        let lines = source.lines().count().max(1);
        if line == 0 || col == 0 || line > lines + 1 {
            return Err(format!("position {line}:{col} is outside the file ({lines} lines): {e}"));
        }
    }
    Ok(())
}

/// What `locus check [--quick]` does with `source`, and how it ended.
fn check(origin: &Path, source: &str, base: &Path, quick: bool) -> Result<&'static str, String> {
    let loaded = match LoadedExperiment::from_str(source, origin, base) {
        Ok(l) => l,
        Err(e) => {
            located(&e, origin, source)?;
            return Ok(if e.field.is_none() { "parse error" } else { "invalid" });
        }
    };
    let prepared = match Prepared::new(&loaded, quick) {
        Ok(p) => p,
        Err(e) => {
            located(&e, origin, source)?;
            return Ok("setup error");
        }
    };
    match batch::check_study(&prepared) {
        Ok(_) => Ok("accepted"),
        Err(Error::Input(e)) => {
            located(&e, origin, source)?;
            Ok("study error")
        }
        Err(e) => Err(format!("bad input ends as a failure while running (exit 1): {e}")),
    }
}

#[test]
fn mutated_experiments_are_accepted_or_rejected_with_their_position() {
    let seeds = seeds();
    let n = seeds.len();
    let strategy = (0..n, mutations(3), any::<bool>()).prop_map(move |(k, m, quick)| {
        let (name, src, base) = &seeds[k];
        (name.clone(), apply(src, &m), base.clone(), quick)
    });
    fuzz("experiments/experiment_ron", 3000, strategy, |(name, text, base, quick)| {
        check(&Path::new("fuzz").join(name), text, base, *quick)
    });
}

#[test]
fn the_seed_experiments_pass_the_check() {
    // Mutations of a valid experiment reach every stage; were a seed rejected, its mutations
    // would only test that first error. Dataset experiments need the datasets.
    for (name, src, base) in seeds() {
        if data_root().is_none() && src.contains("$LOCUS_DATA") {
            eprintln!("{name}: skipped, the datasets are not here (set LOCUS_DATA)");
            continue;
        }
        for quick in [false, true] {
            assert_eq!(check(Path::new(&name), &src, &base, quick), Ok("accepted"), "{name}, quick {quick}");
        }
    }
}

/// The message of `check` on the shipped experiment `name` with `from` replaced by `to`.
fn rejection(name: &str, from: &str, to: &str) -> String {
    let (_, src, base) = seeds().into_iter().find(|s| s.0 == name).expect("a seed experiment");
    assert!(src.contains(from), "{name} must contain {from:?}");
    let src = src.replacen(from, to, 1);
    let origin = Path::new("fuzz").join(name);
    let stages = || -> Result<(), InputError> {
        let loaded = LoadedExperiment::from_str(&src, &origin, &base)?;
        match batch::check_study(&Prepared::new(&loaded, false)?) {
            Ok(_) => Ok(()),
            Err(Error::Input(e)) => Err(e),
            Err(e) => panic!("{name}: bad input ends as a failure while running: {e}"),
        }
    };
    let e = stages().expect_err("the edit is rejected");
    located(&e, &origin, &src).unwrap_or_else(|why| panic!("{why}"));
    e.to_string()
}

#[test]
fn a_grid_of_too_many_tags_is_rejected() {
    // Found by fuzzing: a Grid layout 1e-320 m apart placed tags until memory ran out.
    let e = rejection("rfid_corridor.ron", "spacing_m: 6.0", "spacing_m: 1e-320");
    assert!(e.contains("study.layouts[3].spacing_m: puts inf tags on world 'rfid_corridor'"), "{e}");
    let e = rejection("rfid_corridor.ron", "spacing_m: 6.0", "spacing_m: 0.003");
    assert!(e.contains("study.layouts[3].spacing_m: puts 115993156 tags") && e.contains("more than 100000"), "{e}");
}

#[test]
fn a_random_trajectory_of_four_billion_waypoints_is_rejected() {
    // Found by fuzzing: `waypoints: 4294967296` allocated them all (out of memory).
    let e = rejection("rfid_corridor.ron", "waypoints: 4,", "waypoints: 4294967296,");
    assert!(e.contains("study.trajectories[0].waypoints: must be at most 10000, got 4294967296"), "{e}");
}

#[test]
fn an_authority_path_outside_the_world_is_rejected_before_it_is_sampled() {
    // Found by fuzzing: a path starting at x = -4294967296 m put a landmark every metre along
    // its 4e9 m (out of memory).
    let e = rejection("authority_reading.ron", "start: (x_m: -9.0,", "start: (x_m: -4294967296,");
    assert!(e.contains("study.path.start: (-4294967296, -7) m lies outside the world 'walker_lab'"), "{e}");
    let e = rejection("authority_reading.ron", "(5.0, 7.0)]", "(5.0, 7e9)]");
    assert!(e.contains("study.path.points[1]: (5, 7000000000) m lies outside"), "{e}");
}

#[test]
fn a_placed_deployment_for_a_walker_that_hardly_moves_is_rejected() {
    // Found by fuzzing: at speed_mps 1e-320 the route to cover had usize::MAX samples
    // (a capacity overflow panic).
    let e = rejection("authority_landmarks.ron", "speed_mps: 0.5,", "speed_mps: 1e-320,");
    assert!(
        e.contains(
            "study.landmarks[1].at: the route (60.3 m walked at study.speed_mps, a sample every 0.2 s) takes inf"
        ),
        "{e}"
    );
    assert!(e.contains("more than 1000000; raise study.speed_mps"), "{e}");
}

#[test]
fn an_authority_walker_period_beyond_the_engine_clock_is_located() {
    // Found by fuzzing: this error of the walker's build named neither file nor line.
    let e = rejection("authority_floor.ron", "odometry_period_s: 0.2", "odometry_period_s: 1e308");
    assert!(e.starts_with("fuzz/authority_floor.ron:"), "{e}");
    assert!(e.contains("study.body.odometry_period_s: must be a time the engine can count"), "{e}");
}
