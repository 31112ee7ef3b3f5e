//! Fuzzing `locus merge` (issue 9): real shard files of several experiments (and of one
//! experiment with another seed or shard count) are merged in sets that are whole, short,
//! doubled, mixed across experiments and reordered, with files truncated, bit-flipped,
//! mutated token by token as JSON, emptied or missing. Properties: `locus merge` never panics,
//! hangs or fails while running (exit 1); it exits 0, or 2 with a message naming a file, and a
//! rejected merge writes nothing. Bounded and reproducible; see `tests/common/fuzzing.rs`.

mod common;
#[path = "common/fuzzing.rs"]
mod fuzzing;

use common::ROOT;
use fuzzing::{ByteEdit, Mutation, apply, apply_bytes, byte_edits, fuzz, mutations};
use proptest::prelude::*;
use proptest::sample::Index;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A merge slower than this is a hang (the slowest honest one here takes under a second).
const LIMIT: Duration = Duration::from_secs(60);

/// `locus ARGS` from the repository root: exit code (`None` when killed by a signal or after
/// [`LIMIT`]) and stderr.
fn locus(args: &[&str], scratch: &Path) -> (Option<i32>, String) {
    let (out, err) = (scratch.join("stdout"), scratch.join("stderr"));
    let file = |p: &Path| std::fs::File::create(p).expect("output file");
    let mut child = Command::new(env!("CARGO_BIN_EXE_locus"))
        .current_dir(ROOT)
        .args(args)
        .stdin(Stdio::null())
        .stdout(file(&out))
        .stderr(file(&err))
        .spawn()
        .expect("locus starts");
    let started = Instant::now();
    let code = loop {
        if let Some(status) = child.try_wait().expect("wait for locus") {
            break status.code();
        }
        if started.elapsed() > LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    (code, std::fs::read_to_string(&err).unwrap_or_default())
}

/// The shard sets: `(experiment, extra arguments, shard count)`. Each set merges into its
/// unsharded result; across sets they must be told apart.
const SETS: &[(&str, &[&str], usize)] = &[
    ("experiments/quickstart.ron", &[], 2),
    ("experiments/quickstart.ron", &["--seed", "9"], 2),
    ("experiments/quickstart.ron", &[], 3),
    ("experiments/uwb_straight.ron", &[], 2),
    ("experiments/rfid_corridor.ron", &[], 2),
    ("experiments/placement_corridor.ron", &[], 2),
    ("tests/data/file_world.ron", &["--runs", "3"], 2),
];

/// Token mutations re-tokenise the whole file: only for shard files up to this size (the
/// placement's plan makes megabytes; bytes are damaged instead).
const MAX_TOKENISED_BYTES: usize = 400_000;

/// What happens to one shard file of a case.
#[derive(Clone, Debug)]
enum Damage {
    Bytes(Vec<ByteEdit>),
    Tokens(Vec<Mutation>),
    Empty,
    Missing,
}

/// One merge: a set, a foreign shard added, one dropped or given twice, the order, and
/// damage to one file.
#[derive(Clone, Debug)]
struct Case {
    set: usize,
    foreign: Option<(Index, Index)>,
    drop: Option<Index>,
    twice: Option<Index>,
    order: Vec<Index>,
    damage: Option<(Index, Damage)>,
}

fn case() -> impl Strategy<Value = Case> {
    let damage = prop_oneof![
        3 => byte_edits(3).prop_map(Damage::Bytes),
        4 => mutations(3).prop_map(Damage::Tokens),
        1 => Just(Damage::Empty),
        1 => Just(Damage::Missing),
    ];
    (
        0..SETS.len(),
        proptest::option::weighted(0.15, (any::<Index>(), any::<Index>())),
        proptest::option::weighted(0.15, any::<Index>()),
        proptest::option::weighted(0.1, any::<Index>()),
        proptest::collection::vec(any::<Index>(), 4),
        proptest::option::weighted(0.75, (any::<Index>(), damage)),
    )
        .prop_map(|(set, foreign, drop, twice, order, damage)| Case { set, foreign, drop, twice, order, damage })
}

/// Runs every set's shards once: `shards[set][i]` is the text of shard `i`.
fn make_shards(dir: &Path) -> Vec<Vec<Vec<u8>>> {
    SETS.iter()
        .enumerate()
        .map(|(k, (file, extra, count))| {
            (0..*count)
                .map(|i| {
                    let out = dir.join(format!("set{k}_{i}"));
                    let shard = format!("{i}/{count}");
                    let mut args = vec!["run", file, "--quick", "--threads", "1", "--shard", &shard];
                    args.extend_from_slice(extra);
                    args.extend_from_slice(&["--out", out.to_str().expect("utf-8")]);
                    let (code, err) = locus(&args, dir);
                    assert_eq!(code, Some(0), "locus {args:?}: {err}");
                    std::fs::read(out.join("shard.json")).expect("shard.json")
                })
                .collect()
        })
        .collect()
}

/// The shard files of `case` in the order given: `(set, index)` and the bytes (`None`: no
/// shard file in the directory).
fn files(case: &Case, shards: &[Vec<Vec<u8>>]) -> Vec<Option<Vec<u8>>> {
    let mut picked: Vec<(usize, usize)> = (0..shards[case.set].len()).map(|i| (case.set, i)).collect();
    if let Some(d) = &case.drop {
        picked.remove(d.index(picked.len()));
    }
    if let Some(t) = &case.twice
        && !picked.is_empty()
    {
        picked.push(picked[t.index(picked.len())]);
    }
    if let Some((s, i)) = &case.foreign {
        let s = s.index(shards.len());
        picked.push((s, i.index(shards[s].len())));
    }
    for (k, o) in case.order.iter().enumerate() {
        if picked.len() > 1 {
            let a = k % picked.len();
            let b = o.index(picked.len());
            picked.swap(a, b);
        }
    }
    let mut out: Vec<Option<Vec<u8>>> = picked.iter().map(|&(s, i)| Some(shards[s][i].clone())).collect();
    if let Some((at, damage)) = &case.damage
        && !out.is_empty()
    {
        let k = at.index(out.len());
        let bytes = out[k].take().unwrap_or_default();
        out[k] = match damage {
            Damage::Bytes(e) => Some(apply_bytes(&bytes, e)),
            Damage::Tokens(m) if bytes.len() <= MAX_TOKENISED_BYTES => {
                Some(apply(&String::from_utf8_lossy(&bytes), m).into_bytes())
            }
            Damage::Tokens(_) => Some(bytes[..bytes.len() / 2].to_vec()),
            Damage::Empty => Some(Vec::new()),
            Damage::Missing => None,
        };
    }
    out
}

#[test]
fn merges_of_mixed_and_damaged_shards_succeed_or_are_rejected_naming_a_file() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let shards = make_shards(tmp.path());
    let work = tmp.path().join("case");
    fuzz("locus/merge", 300, case(), |case| {
        let _ = std::fs::remove_dir_all(&work);
        let dirs: Vec<PathBuf> = files(case, &shards)
            .into_iter()
            .enumerate()
            .map(|(k, bytes)| {
                let d = work.join(format!("shard{k}"));
                std::fs::create_dir_all(&d).expect("shard dir");
                if let Some(b) = bytes {
                    std::fs::write(d.join("shard.json"), b).expect("write shard");
                }
                d
            })
            .collect();
        let out = work.join("merged");
        let mut args = vec!["merge".to_string()];
        args.extend(dirs.iter().map(|d| d.display().to_string()));
        args.extend(["--out".into(), out.display().to_string()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, err) = locus(&args, tmp.path());
        match code {
            Some(0) => Ok("merged"),
            Some(2) => {
                let names_a_file = dirs.iter().any(|d| err.contains(&d.display().to_string())) || err.contains(".ron");
                if !names_a_file {
                    return Err(format!("exit 2 without naming a file: {err}"));
                }
                if out.exists() {
                    return Err(format!("a rejected merge wrote {}: {err}", out.display()));
                }
                // Which check stopped it, for the tally.
                const WHY: [(&str, &str); 9] = [
                    ("cannot read shard file", "rejected: no shard file"),
                    ("not a locus shard file", "rejected: not JSON"),
                    ("unsupported shard format", "rejected: format"),
                    ("checksum does not match", "rejected: checksum"),
                    ("different experiment", "rejected: other experiment"),
                    ("in no shard given", "rejected: runs missing"),
                    ("are in none", "rejected: runs missing"),
                    ("are also in shard file", "rejected: runs twice"),
                    ("malformed shard file", "rejected: malformed"),
                ];
                Ok(WHY.iter().find(|(k, _)| err.contains(k)).map_or("rejected: other", |(_, label)| label))
            }
            other => Err(format!("exit {other:?} (none: a signal or over {LIMIT:?}): {err}")),
        }
    });
}
