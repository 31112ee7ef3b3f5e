//! End-to-end tests of the `locus` binary: bad input is rejected with exit code 2 and a located
//! message, outputs are deterministic across threads and shards, traces and TUM files have
//! the documented shape, every shipped experiment runs, the quickstart meets its consistency
//! goal, a killed run leaves no partial file, and `locus schema` prints the reference.
//!
//! Fixtures live in `tests/data/`; every command writes into a fresh temporary directory.

mod common;

use common::shipped_files;
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The workspace root: `experiments/` and `tests/data/` are found from here.
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Generous upper bound for one command: the slowest here (the full quickstart) takes a few
/// seconds in release; this only turns a hang into a failure instead of a stuck test run.
const LIMIT: Duration = Duration::from_secs(180);

fn root() -> &'static Path {
    Path::new(ROOT)
}

/// A `locus` command run from `cwd`.
fn locus(cwd: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_locus"));
    cmd.current_dir(cwd).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    cmd
}

/// Waits for `child` (killing it after `limit`), reading its pipes on threads so a chatty
/// child cannot block on a full pipe.
fn finish(mut child: Child, limit: Duration) -> Output {
    let reader = |p: Option<Box<dyn std::io::Read + Send>>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            if let Some(mut p) = p {
                let _ = p.read_to_end(&mut v);
            }
            v
        })
    };
    let so = reader(child.stdout.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>));
    let se = reader(child.stderr.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>));
    let started = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait for locus") {
            break s;
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("locus still running after {limit:?} (killed)");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    Output { status, stdout: so.join().expect("stdout reader"), stderr: se.join().expect("stderr reader") }
}

/// Runs `locus ARGS` from `cwd`.
fn exec(cwd: &Path, args: &[&str]) -> Output {
    finish(locus(cwd).args(args).spawn().expect("locus starts"), LIMIT)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Runs `locus ARGS` from `cwd` and asserts success.
fn exec_ok(cwd: &Path, args: &[&str]) -> Output {
    let out = exec(cwd, args);
    assert!(
        out.status.success(),
        "locus {args:?} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        out.status,
        text(&out.stdout),
        text(&out.stderr)
    );
    out
}

fn s(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

/// Every file under `dir`, relative path -> bytes.
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(base: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).expect("read output dir") {
            let p = e.expect("dir entry").path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p.strip_prefix(base).expect("under base").to_path_buf();
                out.insert(rel, std::fs::read(&p).expect("read output file"));
            }
        }
    }
    let mut out = BTreeMap::new();
    if dir.exists() {
        walk(dir, dir, &mut out);
    }
    out
}

fn summary(dir: &Path) -> Value {
    let p = dir.join("summary.json");
    let t = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("read {}: {e}", p.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("{} is not JSON: {e}", p.display()))
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for k in path {
        cur = cur.get(*k).unwrap_or_else(|| panic!("summary has no {path:?}"));
    }
    cur.as_f64().unwrap_or_else(|| panic!("{path:?} is not a number: {cur}"))
}

/// Splits one CSV line (RFC 4180 quoting: fields with commas or quotes are double-quoted).
fn csv_fields(line: &str) -> Vec<String> {
    let mut fields = vec![String::new()];
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                chars.next();
                fields.last_mut().expect("non-empty").push('"');
            }
            ('"', _) => quoted = !quoted,
            (',', false) => fields.push(String::new()),
            (c, _) => fields.last_mut().expect("non-empty").push(c),
        }
    }
    assert!(!quoted, "unterminated quote in CSV line {line:?}");
    fields
}

/// Reads a CSV file and asserts it is complete: it ends with a newline and every row has
/// the header's column count. Returns (header, rows).
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    assert!(t.ends_with('\n'), "{} does not end with a newline (truncated?)", path.display());
    let mut lines = t.lines();
    let header = csv_fields(lines.next().unwrap_or_else(|| panic!("{} is empty", path.display())));
    let rows: Vec<Vec<String>> = lines.map(csv_fields).collect();
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(
            r.len(),
            header.len(),
            "{} row {} has {} columns, header {}",
            path.display(),
            i + 1,
            r.len(),
            header.len()
        );
    }
    (header, rows)
}

// ---------------------------------------------------------------------------------------
// 1. Bad input: exit 2, a located message, no panic, nothing written.
// ---------------------------------------------------------------------------------------

/// Runs `locus ARGS --out <fresh dir>` from `cwd` and asserts a clean bad-input failure:
/// exit code 2, every `expect` on stderr, no panic text, and no output directory created.
/// Returns stderr.
fn assert_bad_input(cwd: &Path, args: &[&str], expect: &[&str]) -> String {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out_dir = tmp.path().join("out");
    let mut all: Vec<&str> = args.to_vec();
    all.extend(["--out", s(&out_dir)]);
    let out = exec(cwd, &all);
    let stderr = text(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(2),
        "locus {all:?}: expected exit code 2, got {}; stderr:\n{stderr}",
        out.status
    );
    assert!(!stderr.contains("panicked"), "locus {all:?} panicked:\n{stderr}");
    for e in expect {
        assert!(stderr.contains(e), "locus {all:?}: stderr should contain {e:?}, got:\n{stderr}");
    }
    assert!(!out_dir.exists(), "locus {all:?} failed but wrote {:?}", tree(&out_dir).keys().collect::<Vec<_>>());
    stderr
}

/// 1-based (line, column in characters) of `target` where it follows `prefix` in `src`; the
/// combination must occur exactly once so a fixture cannot silently point elsewhere.
fn locate(src: &str, prefix: &str, target: &str) -> (usize, usize) {
    locate_nth(src, prefix, target, 0, 1)
}

/// Like [`locate`], for occurrence `nth` (0-based) of a combination that occurs `count` times.
fn locate_nth(src: &str, prefix: &str, target: &str, nth: usize, count: usize) -> (usize, usize) {
    let needle = format!("{prefix}{target}");
    let hits: Vec<usize> = src.match_indices(&needle).map(|(i, _)| i).collect();
    assert_eq!(hits.len(), count, "fixture must contain {needle:?} {count} time(s)");
    let at = hits[nth] + prefix.len();
    let before = &src[..at];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map(|l| l.chars().count()).unwrap_or(0) + 1;
    (line, col)
}

fn fixture(name: &str) -> (String, String) {
    let rel = format!("tests/data/{name}");
    let src = std::fs::read_to_string(root().join(&rel)).unwrap_or_else(|e| panic!("read {rel}: {e}"));
    (rel, src)
}

/// A fixture with an invalid value: both `check` and `run` exit 2 with
/// `FILE:LINE:COL: FIELD: ...` pointing at the value (`target` after `prefix`).
fn assert_fixture_rejected(name: &str, prefix: &str, target: &str, field: &str, also: &[&str]) {
    let (_, src) = fixture(name);
    assert_rejected_at(name, locate(&src, prefix, target), field, also);
}

/// As [`assert_fixture_rejected`], with the value's position given.
fn assert_rejected_at(name: &str, (line, col): (usize, usize), field: &str, also: &[&str]) {
    let rel = format!("tests/data/{name}");
    let located = format!("{rel}:{line}:{col}: {field}: ");
    let mut expect = vec![located.as_str()];
    expect.extend_from_slice(also);
    assert_bad_input(root(), &["run", &rel], &expect);
    // `check` writes nothing either way; it must give the same located message.
    let out = exec(root(), &["check", &rel]);
    assert_eq!(out.status.code(), Some(2), "locus check {rel}: {}", text(&out.stderr));
    assert!(text(&out.stderr).contains(&located), "locus check {rel}: {}", text(&out.stderr));
}

#[test]
fn malformed_ron_is_reported_with_its_position() {
    // The closing parenthesis of robot alpha's start pose is missing. A parser can only notice
    // where the pose goes on (`drive:` on the next line, read as a field of the pose), so
    // either that line or the broken one is a correct position; ron names the type, `Pose`.
    let (rel, src) = fixture("bad_syntax.ron");
    let (broken, _) = locate(&src, "            ", "start: (x_m: -4.0, y_m: -2.0, theta_rad: 0.0,\n");
    let stderr = assert_bad_input(root(), &["run", &rel], &[&format!("{rel}:"), "Pose"]);
    let pos = stderr.split(&format!("{rel}:")).nth(1).expect("file named");
    let mut parts = pos.splitn(3, ':');
    let line: usize = parts.next().and_then(|l| l.parse().ok()).expect("a line number after the file");
    let col: Option<usize> = parts.next().and_then(|c| c.parse().ok());
    assert!(
        line == broken || line == broken + 1,
        "reported line {line}, the pose is unclosed on line {broken}:\n{stderr}"
    );
    assert!(col.is_some(), "a column is known for syntax errors:\n{stderr}");
}

#[test]
fn unknown_field_is_rejected() {
    let (rel, src) = fixture("unknown_field.ron");
    let (line, col) = locate(&src, "            ", "bogus: 1,");
    assert_bad_input(root(), &["run", &rel], &[&format!("{rel}:{line}:{col}: "), "`bogus`", "RobotEntry"]);
}

#[test]
fn negative_noise_is_rejected_on_its_own_line() {
    // Robot alpha writes `k_left_sqrt_m: 0.004` on an earlier line: the position must be
    // the second robot's value, not the first match of the field name.
    assert_fixture_rejected("negative_noise.ron", "k_left_sqrt_m: ", "-0.1", "robots[1].body.k_left_sqrt_m", &["-0.1"]);
}

#[test]
fn nan_noise_is_rejected() {
    assert_fixture_rejected("nan_noise.ron", "k_right_sqrt_m: ", "NaN", "robots[1].body.k_right_sqrt_m", &["NaN"]);
}

#[test]
fn robot_starting_inside_a_wall_is_rejected() {
    assert_fixture_rejected(
        "start_in_wall.ron",
        "start: ",
        "(x_m: 2.0, y_m: 2.0",
        "robots[1].start",
        &["'beta'", "wall"],
    );
}

#[test]
fn empty_waypoint_path_is_rejected() {
    assert_fixture_rejected("empty_waypoints.ron", "Waypoints(points: ", "[]", "robots[1].drive.points", &[]);
}

#[test]
fn missing_dataset_directory_is_rejected() {
    assert_fixture_rejected("missing_dataset.ron", "world: ", "Ewap(", "world", &["no/such/dir"]);
}

#[test]
fn missing_world_file_is_rejected() {
    assert_fixture_rejected("missing_world_file.ron", "world: ", "File(", "world", &["nope.ron"]);
}

#[test]
fn duplicate_robot_names_are_rejected() {
    // Both robots are called "alpha"; the second (robots[1]) is the one to rename.
    let (_, src) = fixture("duplicate_names.ron");
    let at = locate_nth(&src, "            name: ", "\"alpha\"", 1, 2);
    assert_rejected_at("duplicate_names.ron", at, "robots[1].name", &["used twice"]);
}

#[test]
fn shard_index_out_of_range_is_rejected() {
    assert_bad_input(root(), &["run", "tests/data/two_robots.ron", "--shard", "3/2"], &["--shard", "\"3/2\"", "I/N"]);
}

#[test]
fn shard_that_is_not_i_of_n_is_rejected() {
    assert_bad_input(root(), &["run", "tests/data/two_robots.ron", "--shard", "x"], &["--shard", "\"x\"", "I/N"]);
}

#[test]
fn zero_threads_are_rejected() {
    assert_bad_input(root(), &["run", "tests/data/two_robots.ron", "--threads", "0"], &["--threads", "at least 1"]);
}

#[test]
fn zero_runs_are_rejected() {
    assert_bad_input(root(), &["run", "tests/data/two_robots.ron", "--runs", "0"], &["--runs", "at least 1"]);
}

#[test]
fn nonexistent_experiment_file_is_rejected() {
    assert_bad_input(
        root(),
        &["run", "tests/data/does_not_exist.ron"],
        &["tests/data/does_not_exist.ron", "no such file", "locus list"],
    );
}

#[test]
fn a_directory_is_not_an_experiment_but_does_not_hide_a_shipped_name() {
    let tmp = tempfile::tempdir().expect("temp dir");
    std::fs::create_dir(tmp.path().join("quickstart")).expect("mkdir");
    std::fs::create_dir(tmp.path().join("somewhere")).expect("mkdir");
    assert_bad_input(tmp.path(), &["run", "somewhere"], &["somewhere", "is a directory"]);
    // A directory named like a shipped experiment (an old output directory, say) does not
    // shadow the shipped experiment.
    let out = exec_ok(tmp.path(), &["check", "quickstart"]);
    assert!(text(&out.stdout).contains("ok: experiments/quickstart.ron is valid"));
}

#[test]
fn merge_of_a_directory_without_a_shard_file_is_rejected() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let empty = tmp.path().join("not_a_shard");
    std::fs::create_dir(&empty).expect("mkdir");
    let shard_file = empty.join("shard.json");
    assert_bad_input(root(), &["merge", s(&empty)], &[s(&shard_file), "locus run --shard"]);
}

#[test]
fn merge_of_shards_of_different_experiments_is_rejected() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    exec_ok(root(), &["run", "tests/data/two_robots.ron", "--quick", "--shard", "0/2", "--out", s(&a)]);
    exec_ok(root(), &["run", "experiments/quickstart.ron", "--quick", "--shard", "1/2", "--out", s(&b)]);
    assert_bad_input(root(), &["merge", s(&a), s(&b)], &[s(&b.join("shard.json")), "different experiment"]);
}

/// Shards `i/count` of the quick quickstart in `dir/s<i>`.
fn quick_shards(dir: &Path, count: usize) -> Vec<PathBuf> {
    (0..count)
        .map(|i| {
            let d = dir.join(format!("s{i}"));
            let shard = format!("{i}/{count}");
            exec_ok(root(), &["run", "experiments/quickstart.ron", "--quick", "--shard", &shard, "--out", s(&d)]);
            d
        })
        .collect()
}

#[test]
fn merge_of_a_damaged_or_edited_shard_file_is_rejected_naming_it() {
    // Found by fuzzing: a shard whose records were changed (a length, a digit) passed the
    // fingerprint and the consistency report indexed past a track's end (a panic). Shard
    // files now end with a checksum of their text.
    let tmp = tempfile::tempdir().expect("temp dir");
    let d = quick_shards(tmp.path(), 2);
    let file = d[1].join("shard.json");
    let whole = std::fs::read_to_string(&file).expect("shard.json");
    assert!(whole.contains(r#","checksum":""#) && whole.ends_with("\"}"), "sealed: {}", &whole[whole.len() - 40..]);
    let at = whole.find(r#""sq_err_xy":["#).expect("a track") + r#""sq_err_xy":["#.len();
    for edited in [
        format!("{}{}", &whole[..at], &whole[at..].replacen(',', "],\"x\":[", 1)),
        format!("{}9{}", &whole[..at], &whole[at + 1..]),
        whole[..whole.len() / 2].to_string(),
        whole.replace(r#""quick":true"#, r#""quick":false"#),
    ] {
        std::fs::write(&file, &edited).expect("write");
        let e = assert_bad_input(root(), &["merge", s(&d[0]), s(&d[1])], &[s(&file)]);
        assert!(e.contains("checksum does not match") || e.contains("not a locus shard file"), "{e}");
    }
    // An older format is named as such, not as damage.
    std::fs::write(&file, whole.replace("locus-shard-3", "locus-shard-2")).expect("write");
    assert_bad_input(root(), &["merge", s(&d[0]), s(&d[1])], &[s(&file), "unsupported shard format"]);
}

#[test]
fn merge_of_overlapping_or_incomplete_shards_names_a_shard_file() {
    // Found by fuzzing: these messages named no file.
    let tmp = tempfile::tempdir().expect("temp dir");
    let d = quick_shards(tmp.path(), 2);
    let (f0, f1) = (d[0].join("shard.json"), d[1].join("shard.json"));
    assert_bad_input(root(), &["merge", s(&d[0]), s(&d[0])], &[s(&f0), "are also in shard file", s(&f0)]);
    assert_bad_input(root(), &["merge", s(&d[1])], &[s(&f1), "starts at run 2, but runs 0..2 are in no shard given"]);
    assert_bad_input(root(), &["merge", s(&d[0])], &[s(&f0), "end at run 2, and runs 2..4 are in none"]);
}

#[test]
fn robot_names_that_are_paths_are_rejected() {
    // The experiment name is restricted to letters, digits, '_' and '-' because it names the
    // output directory; robot names name files (`plots/<robot>_nees.svg`,
    // `traces/<run>_<robot>.csv`) and need the same rule.
    let tmp = tempfile::tempdir().expect("temp dir");
    let out_dir = tmp.path().join("nested").join("out");
    let (rel, src) = fixture("robot_name_path.ron");
    let (line, col) = locate(&src, "name: ", "\"../../escaped\"");
    let out = exec(root(), &["run", &rel, "--quick", "--trace", "--out", s(&out_dir)]);
    let escaped: Vec<PathBuf> = tree(tmp.path()).into_keys().filter(|p| !p.starts_with("nested/out")).collect();
    assert!(escaped.is_empty(), "files written outside --out: {escaped:?}");
    assert_eq!(out.status.code(), Some(2), "stderr:\n{}", text(&out.stderr));
    assert!(text(&out.stderr).contains(&format!("{rel}:{line}:{col}: robots[1].name: ")), "{}", text(&out.stderr));
}

// ---------------------------------------------------------------------------------------
// 2. Determinism across threads, shards and seeds.
// ---------------------------------------------------------------------------------------

#[test]
fn outputs_are_identical_for_any_thread_count_and_for_merged_shards() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let d = |n: &str| tmp.path().join(n);
    let f = "tests/data/two_robots.ron";
    exec_ok(root(), &["run", f, "--threads", "1", "--out", s(&d("t1"))]);
    exec_ok(root(), &["run", f, "--threads", "2", "--out", s(&d("t2"))]);
    for i in 0..3 {
        exec_ok(root(), &["run", f, "--shard", &format!("{i}/3"), "--out", s(&d(&format!("s{i}")))]);
    }
    // Shards given out of order: merge sorts them by their first run.
    exec_ok(root(), &["merge", s(&d("s2")), s(&d("s0")), s(&d("s1")), "--out", s(&d("merged"))]);

    let t1 = tree(&d("t1"));
    for must in ["summary.json", "runs.csv"] {
        assert!(t1.contains_key(Path::new(must)), "{must} written; got {:?}", t1.keys().collect::<Vec<_>>());
    }
    assert!(t1.keys().any(|k| k.starts_with("plots") && k.extension().is_some_and(|e| e == "svg")), "plots written");
    for other in ["t2", "merged"] {
        let t = tree(&d(other));
        assert_eq!(t1.keys().collect::<Vec<_>>(), t.keys().collect::<Vec<_>>(), "same files in t1 and {other}");
        for (k, v) in &t1 {
            assert!(t[k] == *v, "{} differs between --threads 1 and {other}", k.display());
        }
    }
    // Six runs, one row each, in run order.
    let (_, rows) = read_csv(&d("t1").join("runs.csv"));
    let runs: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(runs, ["0", "1", "2", "3", "4", "5"]);
}

/// Ranges of variance 1e-20 m^2 push the UKF past what double precision holds: the run
/// finishes (it used to end with exit 1), summary.json counts the covariance repairs, stderr
/// says so, and shards carry the counts into the merged summary.
#[test]
fn covariance_repairs_are_counted_not_fatal() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let d = |n: &str| tmp.path().join(n);
    let f = "tests/data/precise_ranges.ron";
    let out = exec_ok(root(), &["run", f, "--out", s(&d("whole"))]);
    let whole = summary(&d("whole"));
    let repairs = whole["covariance_repairs"].as_u64().expect("a count");
    assert!(repairs > 0, "no repair: the fixture no longer tests one");
    assert_eq!(whole["rejected_estimator_steps"], 0);
    assert!(text(&out.stderr).contains(&format!("repaired {repairs} covariance")), "{}", text(&out.stderr));
    for i in 0..2 {
        exec_ok(root(), &["run", f, "--shard", &format!("{i}/2"), "--out", s(&d(&format!("s{i}")))]);
    }
    exec_ok(root(), &["merge", s(&d("s0")), s(&d("s1")), "--out", s(&d("merged"))]);
    assert_eq!(summary(&d("merged")), whole);
    // A well-posed experiment needs none.
    exec_ok(root(), &["run", "tests/data/two_robots.ron", "--quick", "--out", s(&d("clean"))]);
    let clean = summary(&d("clean"));
    assert_eq!((&clean["covariance_repairs"], &clean["rejected_estimator_steps"]), (&0.into(), &0.into()));
}

#[test]
fn a_different_seed_gives_a_different_summary() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    exec_ok(root(), &["run", "tests/data/two_robots.ron", "--quick", "--out", s(&a)]);
    exec_ok(root(), &["run", "tests/data/two_robots.ron", "--quick", "--seed", "8", "--out", s(&b)]);
    let (sa, sb) = (summary(&a), summary(&b));
    assert_eq!(sa["seed"], 7);
    assert_eq!(sb["seed"], 8);
    // Not only the reported seed: the noise, hence the metrics, must change.
    assert_ne!(sa["metrics"], sb["metrics"], "--seed 8 changed no metric");
}

#[test]
fn shards_with_a_runs_override_merge_into_the_unsharded_result() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let d = |n: &str| tmp.path().join(n);
    let f = "tests/data/two_robots.ron";
    exec_ok(root(), &["run", f, "--runs", "3", "--out", s(&d("whole"))]);
    for i in 0..2 {
        exec_ok(root(), &["run", f, "--runs", "3", "--shard", &format!("{i}/2"), "--out", s(&d(&format!("s{i}")))]);
    }
    exec_ok(root(), &["merge", s(&d("s0")), s(&d("s1")), "--out", s(&d("merged"))]);
    assert_eq!(tree(&d("whole")), tree(&d("merged")));
}

#[test]
fn shards_with_a_seed_override_merge_into_the_unsharded_result() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let d = |n: &str| tmp.path().join(n);
    let f = "tests/data/two_robots.ron";
    exec_ok(root(), &["run", f, "--quick", "--seed", "8", "--out", s(&d("whole"))]);
    for i in 0..2 {
        exec_ok(
            root(),
            &["run", f, "--quick", "--seed", "8", "--shard", &format!("{i}/2"), "--out", s(&d(&format!("s{i}")))],
        );
    }
    exec_ok(root(), &["merge", s(&d("s0")), s(&d("s1")), "--out", s(&d("merged"))]);
    assert_eq!(summary(&d("merged"))["seed"], 8);
    assert_eq!(tree(&d("whole")), tree(&d("merged")));
}

#[test]
fn merge_finds_a_world_file_from_another_working_directory() {
    // Shards run from the workspace root with a relative experiment path; the merge runs
    // elsewhere (as on the head node of a cluster). The experiment's map file is relative to
    // the experiment, which the shard file must let merge find.
    let tmp = tempfile::tempdir().expect("temp dir");
    let d = |n: &str| tmp.path().join(n);
    let f = "tests/data/file_world.ron";
    exec_ok(root(), &["run", f, "--quick", "--out", s(&d("whole"))]);
    for i in 0..2 {
        exec_ok(root(), &["run", f, "--quick", "--shard", &format!("{i}/2"), "--out", s(&d(&format!("s{i}")))]);
    }
    exec_ok(tmp.path(), &["merge", "s0", "s1", "--out", "merged"]);
    assert_eq!(tree(&d("whole")), tree(&d("merged")));
}

// ---------------------------------------------------------------------------------------
// 3. Traces and TUM trajectories.
// ---------------------------------------------------------------------------------------

/// The documented columns of `traces/<run>_<robot>.csv` for estimators `labels`.
fn trace_columns(labels: &[&str]) -> Vec<String> {
    let mut h: Vec<String> =
        ["t_s", "true_x_m", "true_y_m", "true_theta_rad", "cmd_v_mps", "cmd_omega_radps"].map(String::from).to_vec();
    for l in labels {
        for c in ["x_m", "y_m", "theta_rad", "p_xx", "p_xy", "p_xt", "p_yy", "p_yt", "p_tt"] {
            h.push(format!("{l}_{c}"));
        }
    }
    h.push("events".into());
    h
}

/// TUM lines as 8 numbers each.
fn read_tum(path: &Path) -> Vec<[f64; 8]> {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    assert!(t.ends_with('\n'), "{} is truncated", path.display());
    t.lines()
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse().unwrap_or_else(|_| panic!("{}: {x:?} is not a number", path.display())))
                .collect();
            v.try_into()
                .unwrap_or_else(|v: Vec<f64>| panic!("{}: {} columns, expected 8: {l}", path.display(), v.len()))
        })
        .collect()
}

/// Robots of `tests/data/two_robots.ron` with their estimator labels, in order.
const ROBOTS: [(&str, &[&str]); 2] = [("alpha", &["ekf", "ukf"]), ("beta", &["ukf"])];

#[test]
fn trace_and_tum_files_have_the_documented_shape() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("out");
    exec_ok(root(), &["run", "tests/data/two_robots.ron", "--quick", "--trace", "--tum", "--out", s(&out)]);
    let sm = summary(&out);
    let period = num(&sm, &["metrics", "sample_period_s"]);
    assert_eq!(period, 0.1);
    let duration_s = 1.0; // the fixture's quick.duration_s
    let runs = sm["runs"].as_u64().expect("runs") as usize;
    assert_eq!(runs, 2, "quick runs of the fixture");
    for run in 0..runs {
        for (robot, labels) in ROBOTS {
            let stem = out.join("traces").join(format!("{run}_{robot}"));
            let (header, rows) = read_csv(&stem.with_extension("csv"));
            assert_eq!(header, trace_columns(labels), "{run}_{robot}.csv header");
            // One row per log sample, every period from t = 0. (The sample at t = duration is
            // checked by `trace_has_the_sample_at_the_end_of_the_run`.)
            assert!(rows.len() as f64 >= duration_s / period - 1e-9, "{run}_{robot}.csv: {} rows", rows.len());
            for (k, r) in rows.iter().enumerate() {
                let t: f64 = r[0].parse().expect("t_s is a number");
                // Times are integer nanoseconds printed as seconds: exact to far below 1 ns.
                assert!((t - k as f64 * period).abs() < 1e-9, "{run}_{robot}.csv row {k}: t_s = {t}");
                for (c, v) in header.iter().zip(r).take(header.len() - 1) {
                    let x: f64 = v.parse().unwrap_or_else(|_| panic!("{run}_{robot}.csv row {k} {c}: {v:?}"));
                    assert!(x.is_finite(), "{run}_{robot}.csv row {k} {c} = {x}");
                }
            }
            // Start pose in the first row (robot alpha starts at (-4, -2, 0)).
            if robot == "alpha" {
                assert_eq!(&rows[0][1..4], ["-4", "-2", "0"]);
            }

            let gt = read_tum(&PathBuf::from(format!("{}_gt.tum", stem.display())));
            let est = read_tum(&PathBuf::from(format!("{}_est.tum", stem.display())));
            let first = read_tum(&PathBuf::from(format!("{}_est_{}.tum", stem.display(), labels[0])));
            assert_eq!(est, first, "_est.tum is the first estimator's ({})", labels[0]);
            for l in labels {
                assert!(PathBuf::from(format!("{}_est_{l}.tum", stem.display())).is_file(), "_est_{l}.tum written");
            }
            assert_eq!(gt.len(), rows.len(), "{run}_{robot}: one TUM line per trace row");
            assert_eq!(est.len(), rows.len());
            for (k, (g, r)) in gt.iter().zip(&rows).enumerate() {
                // TUM values are printed with 9 decimals: 5e-10 rounding, so compare to 1e-8.
                let col = |i: usize| r[i].parse::<f64>().expect("number");
                assert!((g[0] - col(0)).abs() < 1e-8 && (g[1] - col(1)).abs() < 1e-8 && (g[2] - col(2)).abs() < 1e-8);
                let e = &est[k];
                assert!(
                    (e[1] - col(6)).abs() < 1e-8 && (e[2] - col(7)).abs() < 1e-8,
                    "est x, y match {}_x_m",
                    labels[0]
                );
                for q in [g, e] {
                    assert_eq!([q[3], q[4], q[5]], [0.0, 0.0, 0.0], "planar: z = qx = qy = 0");
                    // Unit quaternion: each component rounded to 5e-10, so |q|^2 is off by < 3e-9.
                    let n2 = q[6] * q[6] + q[7] * q[7];
                    assert!((n2 - 1.0).abs() < 1e-8, "{run}_{robot} line {k}: |q|^2 = {n2}");
                }
                // The quaternion encodes the true heading (rotation about z by theta).
                let theta = col(3);
                let yaw = 2.0 * g[6].atan2(g[7]);
                let d =
                    (yaw - theta + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
                assert!(d.abs() < 1e-8, "{run}_{robot} line {k}: yaw {yaw} vs theta {theta}");
            }
        }
    }
}

#[test]
fn trace_has_the_sample_at_the_end_of_the_run() {
    // summary.json promises `samples_per_run` = duration / period + 1 (t = 0 .. duration).
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("out");
    exec_ok(root(), &["run", "tests/data/two_robots.ron", "--quick", "--runs", "1", "--trace", "--out", s(&out)]);
    let promised = num(&summary(&out), &["metrics", "samples_per_run"]) as usize;
    assert_eq!(promised, 11, "1 s at 0.1 s: t = 0, 0.1, ..., 1.0");
    let (_, rows) = read_csv(&out.join("traces").join("0_alpha.csv"));
    assert_eq!(rows.len(), promised, "one trace row per promised sample");
    let last: f64 = rows[rows.len() - 1][0].parse().expect("t_s");
    assert!((last - 1.0).abs() < 1e-9, "last sample at t = {last}, expected 1.0");
}

// ---------------------------------------------------------------------------------------
// 4. list, check, schema, shipped names.
// ---------------------------------------------------------------------------------------

#[test]
fn list_shows_every_shipped_experiment() {
    let tmp = tempfile::tempdir().expect("temp dir");
    // From an unrelated directory: shipped experiments are embedded in the binary.
    let out = exec_ok(tmp.path(), &["list"]);
    let stdout = text(&out.stdout);
    let lines: Vec<&str> = stdout.lines().filter(|l| !l.trim().is_empty()).collect();
    for f in shipped_files() {
        let origin = format!("experiments/{f}");
        let line = lines.iter().find(|l| l.split_whitespace().next() == Some(origin.as_str())).unwrap_or_else(|| {
            panic!("`locus list` does not show {origin} (is it in experiments/src/shipped.rs?):\n{stdout}")
        });
        assert!(!line.contains("(invalid"), "{line}");
    }
    assert_eq!(lines.len(), shipped_files().len(), "one line per shipped file:\n{stdout}");
}

#[test]
fn a_dataset_experiment_says_what_it_needs_and_how_to_point_at_it() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = exec_ok(tmp.path(), &["list"]);
    let stdout = text(&out.stdout);
    let line = stdout.lines().find(|l| l.starts_with("experiments/placement_ewap.ron")).expect("listed");
    assert!(line.contains("needs dataset $LOCUS_DATA/ewap/seq_eth") && line.contains("--data"), "{line}");
    let quick = stdout.lines().find(|l| l.starts_with("experiments/quickstart.ron")).expect("listed");
    assert!(!quick.contains("needs dataset"), "{quick}");
    // With the datasets root pointing nowhere, `check` and `run` name both ways to fix it.
    let missing = tmp.path().join("no_datasets");
    for cmd in ["check", "run"] {
        let child = locus(tmp.path())
            .args([cmd, "placement_ewap", "--quick"])
            .env("LOCUS_DATA", &missing)
            .spawn()
            .expect("locus starts");
        let out = finish(child, LIMIT);
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "locus {cmd}: {err}");
        for want in ["world:", "--data", "LOCUS_DATA", s(&missing)] {
            assert!(err.contains(want), "locus {cmd}: no {want:?} in {err}");
        }
        if cmd == "check" {
            assert!(text(&out.stdout).contains("needs dataset $LOCUS_DATA/ewap/seq_eth"), "{}", text(&out.stdout));
        }
    }
    assert!(!tmp.path().join("out").exists(), "a rejected run writes nothing");
}

#[test]
fn check_prints_the_robots_of_the_quickstart() {
    let out = exec_ok(root(), &["check", "experiments/quickstart.ron"]);
    let stdout = text(&out.stdout);
    let src = std::fs::read_to_string(root().join("experiments/quickstart.ron")).expect("read quickstart");
    let n_robots = src.matches("body:").count();
    let robot_lines: Vec<&str> = stdout.lines().filter(|l| l.trim_start().starts_with("robot ")).collect();
    assert_eq!(robot_lines.len(), n_robots, "one line per robot:\n{stdout}");
    assert!(robot_lines[0].contains("robot r1:") && robot_lines[0].contains("ekf, ukf"), "{stdout}");
    assert!(stdout.contains("ok: experiments/quickstart.ron is valid"), "{stdout}");
}

#[test]
fn shipped_name_runs_from_another_directory() {
    let tmp = tempfile::tempdir().expect("temp dir");
    // No --out: the default `out/<name>` is relative to the working directory.
    exec_ok(tmp.path(), &["run", "quickstart", "--quick"]);
    let sm = summary(&tmp.path().join("out").join("quickstart"));
    assert_eq!(sm["experiment"], "quickstart");
    assert_eq!(sm["quick"], true);
}

#[test]
fn schema_prints_every_section_and_its_markdown_is_docs_experiments_md() {
    let tmp = tempfile::tempdir().expect("temp dir");
    // From an unrelated directory: the reference is compiled in.
    let out = exec_ok(tmp.path(), &["schema"]);
    let stdout = text(&out.stdout);
    for s in locus_experiments::reference::sections() {
        assert!(stdout.lines().any(|l| l.starts_with(&format!("{}: ", s.name))), "no section {}:\n{stdout}", s.name);
    }
    let tick = stdout.lines().find(|l| l.trim_start().starts_with("physics_tick_s ")).expect("a row per field");
    assert_eq!(tick.split_whitespace().take(4).collect::<Vec<_>>(), ["physics_tick_s", "number", "s", "0.01"]);
    // The command docs/experiments.md names as a way to regenerate it.
    let markdown = exec_ok(tmp.path(), &["schema", "--markdown"]);
    let committed = std::fs::read_to_string(root().join("docs/experiments.md")).expect("docs/experiments.md");
    assert!(text(&markdown.stdout) == committed, "`locus schema --markdown` differs from docs/experiments.md");
}

#[test]
fn schema_of_a_section_prints_it_and_the_sections_below_it() {
    let out = exec_ok(root(), &["schema", "study.tracking"]);
    let stdout = text(&out.stdout);
    let headers: Vec<&str> = stdout
        .lines()
        .filter(|l| !l.starts_with(' ') && !l.is_empty())
        .map(|l| l.split(':').next().unwrap_or(l))
        .collect();
    assert_eq!(
        headers,
        ["study.tracking", "study.tracking.policy", "study.tracking.trigger", "study.tracking.variant"]
    );
    let runs = stdout.lines().find(|l| l.trim_start().starts_with("calibration_runs ")).expect("its fields");
    assert_eq!(runs.split_whitespace().take(4).collect::<Vec<_>>(), ["calibration_runs", "integer", "-", "10"]);
    // A whole part of a name is a prefix too: `study` is every study.
    let all = text(&exec_ok(root(), &["schema", "study"]).stdout);
    assert!(all.contains("\nstudy.consistency: ") && all.contains("\nstudy.placement.paths: "), "{all}");
}

#[test]
fn schema_of_an_unknown_section_is_rejected_with_the_valid_ones() {
    let out = exec(root(), &["schema", "studies"]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(out.stdout.is_empty(), "nothing on stdout: {}", text(&out.stdout));
    for want in ["unknown section `studies`", "experiment", "study.tracking", "sensor.aruco"] {
        assert!(stderr.contains(want), "no {want:?} in {stderr}");
    }
}

// ---------------------------------------------------------------------------------------
// 5. (Every shipped experiment runs in quick mode: tests/golden.rs, which also pins its outputs.)
// ---------------------------------------------------------------------------------------

// ---------------------------------------------------------------------------------------
// 6. The quickstart's "done when": the UKF is consistent.
// ---------------------------------------------------------------------------------------

#[test]
fn quickstart_ukf_is_consistent() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("out");
    exec_ok(root(), &["run", "experiments/quickstart.ron", "--out", s(&out)]);
    let sm = summary(&out);
    assert_eq!(sm["runs"], 50);
    assert_eq!(sm["quick"], false);
    let lo = num(&sm, &["metrics", "nees_bounds", "lower"]);
    let hi = num(&sm, &["metrics", "nees_bounds", "upper"]);
    assert!(lo < 3.0 && 3.0 < hi, "the bounds of a 3-dof NEES bracket 3: [{lo}, {hi}]");
    let nees = num(&sm, &["metrics", "estimators", "ukf", "mean_nees"]);
    assert!(lo <= nees && nees <= hi, "UKF pooled mean NEES {nees} outside [{lo}, {hi}]");
    assert_eq!(sm["metrics"]["estimators"]["ukf"]["mean_nees_within_bounds"], true);
    // The fraction of errors inside the predicted 95 % ellipse pools 50 runs x 4 robots x 600
    // samples, but those samples are far from independent: within one trajectory the error is
    // a random walk, so whether it lies inside the ellipse changes slowly over the 60 s. Counting
    // each of the 200 trajectories as a single independent Bernoulli(0.95) trial (the most
    // conservative reading), the binomial standard deviation is sqrt(0.95 * 0.05 / 200) = 0.0154;
    // 0.05 is 3.2 of those, so a consistent filter fails this check with probability < 0.2 %,
    // while an overconfident one (say, covariance too small by half) falls well below 0.9.
    let in95 = num(&sm, &["metrics", "estimators", "ukf", "fraction_in_ellipse95"]);
    assert!((in95 - 0.95).abs() <= 0.05, "UKF fraction in the 95 % ellipse = {in95}");
}

// ---------------------------------------------------------------------------------------
// 7. A killed run leaves no partial file.
// ---------------------------------------------------------------------------------------

/// Every file under `dir` (relative paths).
fn files(dir: &Path) -> Vec<PathBuf> {
    tree(dir).into_keys().collect()
}

#[test]
fn killed_run_leaves_no_partial_file() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("out");
    // 400 full quickstart runs take tens of seconds; the kill comes long before.
    let mut cmd = locus(root());
    cmd.args(["run", "experiments/quickstart.ron", "--runs", "400", "--trace", "--out", s(&out)]);
    cmd.stdout(Stdio::null()).stderr(Stdio::null());
    let mut child = cmd.spawn().expect("locus starts");
    let pid = child.id();
    // Kill after ~200 ms, but on a slow machine not before the first trace is written (so the
    // kill lands while files are being written); give up waiting after a minute.
    let started = Instant::now();
    loop {
        let traces = out.join("traces");
        let some_trace = std::fs::read_dir(&traces).map(|mut d| d.next().is_some()).unwrap_or(false);
        if (some_trace && started.elapsed() > Duration::from_millis(200))
            || started.elapsed() > Duration::from_secs(60)
            || child.try_wait().expect("poll locus").is_some()
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = child.kill();
    let _ = child.wait();

    let all = files(&out);
    assert!(!all.is_empty(), "the run wrote something before it was killed");
    let mut leftovers = Vec::new();
    for rel in &all {
        let name = rel.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if name.contains(".tmp-") {
            // A file being written when the SIGKILL came: write_atomic's temporary. It must not
            // pass for a result: hidden, not named *.csv/*.json, and tagged with the killed pid.
            assert!(
                name.starts_with('.') && name.ends_with(&format!(".tmp-{pid}")),
                "temporary {} could be mistaken for a result",
                rel.display()
            );
            leftovers.push(rel.clone());
            continue;
        }
        match rel.extension().and_then(|e| e.to_str()) {
            Some("csv") => {
                read_csv(&out.join(rel));
            }
            Some("json") => {
                let t = std::fs::read_to_string(out.join(rel)).expect("read json");
                serde_json::from_str::<Value>(&t).unwrap_or_else(|e| panic!("{} is partial: {e}", rel.display()));
            }
            _ => {}
        }
    }
    if !leftovers.is_empty() {
        eprintln!("killed run left {} hidden temporaries: {leftovers:?}", leftovers.len());
    }
}

#[test]
fn a_new_run_clears_temporaries_of_a_killed_one() {
    // SIGKILL cannot be caught, so a run killed inside write_atomic leaves its temporary
    // (`.<file>.tmp-<pid>`, seen in about one kill in three); the next run into the same
    // directory should remove them. The planted pid is above Linux's largest pid_max (2^22),
    // so it belongs to no live process.
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("out");
    let stale = out.join("traces").join(".0_alpha.csv.tmp-4194305");
    std::fs::create_dir_all(stale.parent().expect("parent")).expect("mkdir");
    std::fs::write(&stale, "t_s,true_x_m\n0,").expect("plant a stale temporary");
    exec_ok(root(), &["run", "tests/data/two_robots.ron", "--quick", "--trace", "--out", s(&out)]);
    let left: Vec<PathBuf> = files(&out).into_iter().filter(|p| p.to_string_lossy().contains(".tmp-")).collect();
    assert!(left.is_empty(), "temporaries left: {left:?}");
}

#[test]
fn a_fleet_is_plotted_as_a_fleet_and_every_robot_stays_in_the_summary() {
    // Twelve robots (more than the per-robot limit of 8): three fleet figures, not 36 files.
    let robots: Vec<String> = (0..12)
        .map(|k| {
            format!(
                "(name: \"r{k}\", body: Unicycle(wheel_radius_left_m: 0.1, wheel_radius_right_m: 0.1, \
                 track_width_m: 0.4, k_left_sqrt_m: 0.004, k_right_sqrt_m: 0.004), start: (x_m: {x}, y_m: 0.0, \
                 theta_rad: 0.0), drive: Straight(speed_mps: 0.1, length_m: 0.3), estimators: [Ekf, Ukf()])",
                x = -6.0 + k as f64
            )
        })
        .collect();
    let src = format!(
        "(name: \"fleet12\", seed: 1, runs: 3, world: Builtin(\"uwb_hall\"), duration_s: 2.0, robots: [{}], \
         study: Consistency(lambda_m: 0.2))",
        robots.join(", ")
    );
    let tmp = tempfile::tempdir().expect("temp dir");
    let file = tmp.path().join("fleet12.ron");
    std::fs::write(&file, src).expect("write");
    let out = tmp.path().join("out");
    exec_ok(root(), &["run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let mut plots: Vec<String> = std::fs::read_dir(out.join("plots"))
        .expect("plots")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    plots.sort();
    assert_eq!(plots, ["fleet_error.svg", "fleet_nees.svg", "fleet_prob_within_lambda.svg"]);
    let error = std::fs::read_to_string(out.join("plots/fleet_error.svg")).expect("svg");
    assert!(error.contains("12 robots") && error.contains("(worst)") && error.contains("10-90 %"), "{error}");
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary");
    for k in 0..12 {
        assert!(summary.contains(&format!("\"robot\": \"r{k}\"")), "robot r{k} is in the summary");
    }
    assert!(std::fs::read_dir(&out).expect("out").all(|e| !e.unwrap().file_name().to_string_lossy().contains(".tmp-")));
}

/// `experiments/uwb_faults.ron` with `from` replaced by `to` (which must occur once), written
/// to a temporary directory; `run` and `check` of it must exit 2 with
/// `bad.ron:LINE:COL: FIELD: ` at `target` (after `prefix`) and `also` on stderr.
fn assert_fault_rejected(from: &str, to: &str, prefix: &str, target: &str, field: &str, also: &str) {
    let src = std::fs::read_to_string(root().join("experiments/uwb_faults.ron")).expect("read uwb_faults.ron");
    assert_eq!(src.matches(from).count(), 1, "uwb_faults.ron must contain {from:?} once");
    let bad = src.replace(from, to);
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("bad.ron"), &bad).expect("write bad.ron");
    let (line, col) = locate(&bad, prefix, target);
    let located = format!("bad.ron:{line}:{col}: {field}: ");
    assert_bad_input(dir.path(), &["run", "bad.ron"], &[&located, also]);
    let out = exec(dir.path(), &["check", "bad.ron"]);
    assert_eq!(out.status.code(), Some(2), "locus check: {}", text(&out.stderr));
    assert!(text(&out.stderr).contains(&located), "locus check: {}", text(&out.stderr));
}

#[test]
fn a_fault_naming_an_unknown_anchor_is_rejected_at_its_anchors() {
    assert_fault_rejected(
        r#"anchors: ["a1", "a2", "a4"]"#,
        r#"anchors: ["a1", "a9", "a4"]"#,
        "AnchorOutage(anchors: ",
        "[",
        "faults[3].anchors",
        r#"has no anchor "a9""#,
    );
}

#[test]
fn a_fault_window_ending_before_it_starts_is_rejected() {
    assert_fault_rejected("to_s: 33.0", "to_s: 20.0", "from_s: 27.0, to_s: ", "20.0", "faults[2].to_s", "after from_s");
}

#[test]
fn a_loss_probability_outside_0_1_is_rejected() {
    assert_fault_rejected(
        "loss_probability: 0.6",
        "loss_probability: 1.5",
        "loss_probability: ",
        "1.5",
        "faults[1].loss_probability",
        "[0, 1]",
    );
}

#[test]
fn a_slip_zone_outside_the_world_is_rejected() {
    assert_fault_rejected(
        "max: (1.5, 3.0)",
        "max: (9.5, 3.0)",
        "SlipZone(region: ",
        "Rect",
        "faults[0].region",
        "outside the world's bounds",
    );
}

#[test]
fn a_collision_stop_of_an_unknown_robot_is_rejected() {
    assert_fault_rejected(
        "        AnchorOutage(",
        "        CollisionStop(robot: \"zz\", at_s: 1.0, duration_s: 1.0),\n        AnchorOutage(",
        "CollisionStop(robot: ",
        "\"zz\"",
        "faults[3].robot",
        "no robot is named",
    );
}

#[test]
fn faults_in_a_study_that_does_not_apply_them_are_rejected() {
    let src = std::fs::read_to_string(root().join("experiments/quickstart.ron")).expect("read quickstart.ron");
    assert!(src.contains("    study: "), "quickstart.ron has a study");
    let bad = src.replacen("    study: ", "    faults: [RadioInterference(loss_probability: 0.5)],\n    study: ", 1);
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("bad.ron"), &bad).expect("write bad.ron");
    let (line, col) = locate(&bad, "    faults: ", "[");
    let located = format!("bad.ron:{line}:{col}: faults: ");
    assert_bad_input(dir.path(), &["run", "bad.ron"], &[&located, "does not apply faults"]);
}
