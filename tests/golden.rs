//! The golden snapshot: every shipped experiment, run with `--quick`, must write exactly the
//! `summary.json` and `runs.csv` recorded in `tests/golden/quick.txt` (FNV-1a 64 hashes and
//! byte lengths). Refactors of the engine and the studies are proven result-neutral by this
//! test; push order of simultaneous events is part of a result (ties break by insertion
//! sequence), so moving code can change outputs without changing any model.
//!
//! A change that is *meant* to alter results re-records the snapshot in the same commit:
//!
//! ```sh
//! LOCUS_BLESS=1 cargo test --release --test golden
//! ```
//!
//! Experiments on a dataset (EWAP) are checked only where the dataset is (see
//! `common::dataset`); elsewhere they are skipped with a printed reason and their recorded
//! lines are kept as they are.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

const GOLDEN: &str = "tests/golden/quick.txt";
const FILES: [&str; 2] = ["summary.json", "runs.csv"];

/// FNV-1a 64: stable across platforms and Rust versions, and enough to tell outputs apart.
fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// `(experiment, file) -> "bytes hash"` of the recorded snapshot.
fn recorded(path: &Path) -> BTreeMap<(String, String), String> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .filter_map(|l| {
            let mut it = l.split_whitespace();
            let (name, file, len, hash) = (it.next()?, it.next()?, it.next()?, it.next()?);
            Some(((name.to_string(), file.to_string()), format!("{len} {hash}")))
        })
        .collect()
}

#[test]
fn every_shipped_experiment_matches_the_golden_snapshot() {
    let root = Path::new(common::ROOT);
    let golden_path = root.join(GOLDEN);
    let bless = std::env::var_os("LOCUS_BLESS").is_some_and(|v| v == "1");
    let mut golden = recorded(&golden_path);
    let tmp = tempfile::tempdir().expect("temp dir");
    let mut mismatches = Vec::new();
    for file in common::shipped_files() {
        let name = file.trim_end_matches(".ron").to_string();
        let source = std::fs::read_to_string(root.join("experiments").join(&file)).expect("read experiment");
        if let Some(reason) = common::missing_dataset(&source) {
            eprintln!("skipped experiments/{file}: {reason}");
            continue;
        }
        let out = tmp.path().join(&name);
        let sm = common::run_ok(&format!("experiments/{file}"), &out, &["--quick"]);
        for k in ["experiment", "seed", "runs", "study", "metrics"] {
            assert!(sm.get(k).is_some(), "experiments/{file}: summary.json has no {k:?}:\n{sm}");
        }
        assert!(sm["metrics"].is_object(), "experiments/{file}: metrics is an object");
        assert!(sm["runs"].as_u64().is_some_and(|r| r >= 1), "experiments/{file}: runs");
        for f in FILES {
            let bytes = std::fs::read(out.join(f)).unwrap_or_else(|e| panic!("experiments/{file}: {f}: {e}"));
            assert!(bytes.ends_with(b"\n"), "experiments/{file}: {f} does not end with a newline");
            let got = format!("{} {:016x}", bytes.len(), fnv1a64(&bytes));
            let key = (name.clone(), f.to_string());
            if bless {
                golden.insert(key, got);
            } else {
                match golden.get(&key) {
                    Some(want) if *want == got => {}
                    Some(want) => mismatches.push(format!("{name} {f}: recorded {want}, now {got}")),
                    None => mismatches.push(format!("{name} {f}: not recorded (now {got})")),
                }
            }
        }
    }
    if bless {
        let mut text = String::from(
            "# Golden snapshot of the shipped experiments' --quick outputs: experiment, file, bytes, FNV-1a 64.\n\
             # Re-record (only in a commit that means to change results): LOCUS_BLESS=1 cargo test --release --test golden\n",
        );
        for ((name, f), v) in &golden {
            text.push_str(&format!("{name} {f} {v}\n"));
        }
        std::fs::write(&golden_path, text).expect("write the golden snapshot");
        eprintln!("re-recorded {}", golden_path.display());
        return;
    }
    assert!(
        mismatches.is_empty(),
        "outputs differ from the golden snapshot ({GOLDEN}):\n  {}\n\
         If the change is meant to alter results, re-record in the same commit with \
         `LOCUS_BLESS=1 cargo test --release --test golden` and say so in the commit message.",
        mismatches.join("\n  ")
    );
}
