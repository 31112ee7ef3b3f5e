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
    fuzz("experiments/experiment_ron", 600, strategy, |(name, text, base, quick)| {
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
