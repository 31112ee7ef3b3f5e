//! End-to-end tests of checkpoints: a real `locus run` killed (SIGKILL at seeded random
//! points, SIGINT, SIGTERM, during the final write, a torn last record) and run again writes
//! exactly the bytes of an uninterrupted run; a checkpoint of another batch is refused.
#![cfg(unix)]

mod common;

use common::ROOT;
use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

const CHECKPOINT: &str = "checkpoint.locus";

fn command(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_locus"));
    c.current_dir(ROOT).args(args).stdin(Stdio::null());
    c
}

fn spawn(args: &[&str]) -> Child {
    command(args).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().expect("locus starts")
}

fn exec(args: &[&str]) -> Output {
    command(args).output().expect("run locus")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn exec_ok(args: &[&str]) -> Output {
    let o = exec(args);
    assert!(o.status.success(), "locus {args:?} failed ({}):\n{}", o.status, stderr(&o));
    o
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Every file under `dir` with its bytes, but the wall times (`timings.json`).
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).expect("read dir") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                walk(root, &p, out);
            } else if p.file_name().is_some_and(|n| n != "timings.json") {
                out.insert(p.strip_prefix(root).expect("under root").to_path_buf(), std::fs::read(&p).expect("read"));
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// The outputs of `dir` equal `reference`'s, file by file, and no checkpoint is left.
fn assert_same_outputs(reference: &Path, dir: &Path) {
    let (a, b) = (tree(reference), tree(dir));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "same files in {dir:?}");
    for (k, v) in &a {
        assert!(b[k] == *v, "{} differs from the uninterrupted run's", k.display());
    }
    for must in ["summary.json", "runs.csv"] {
        assert!(a.contains_key(Path::new(must)) || a.contains_key(Path::new("shard.json")), "{must} written");
    }
}

/// The runs saved in `dir`'s checkpoint (0 when there is none).
fn saved_runs(dir: &Path) -> usize {
    std::fs::read(dir.join(CHECKPOINT))
        .map(|b| b.split(|&c| c == b'\n').filter(|l| l.starts_with(b"run ")).count())
        .unwrap_or(0)
}

/// xorshift64*: the kill delays are random but the same on every run of the test.
struct Rng(u64);
impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let u = (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on the pid of our own child, which has not been waited for yet.
    let r = unsafe { libc::kill(child.id() as libc::pid_t, sig) };
    assert_eq!(r, 0, "kill {sig}");
}

/// Waits for `child`, giving up (and failing) after a minute.
fn wait(mut child: Child) -> (ExitStatus, String) {
    let started = Instant::now();
    while child.try_wait().expect("poll").is_none() {
        assert!(started.elapsed() < Duration::from_secs(60), "locus did not stop");
        std::thread::sleep(Duration::from_millis(2));
    }
    let o = child.wait_with_output().expect("wait");
    (o.status, stderr(&o))
}

/// Polls `cond` as fast as it can until it holds (or `child` exits, or a minute passes).
fn when(child: &mut Child, cond: impl Fn() -> bool) -> bool {
    let started = Instant::now();
    loop {
        if cond() {
            return true;
        }
        if child.try_wait().expect("poll").is_some() || started.elapsed() > Duration::from_secs(60) {
            return false;
        }
        std::hint::spin_loop();
    }
}

/// Runs `args` (ending in `--out DIR`) uninterrupted into `reference` and returns its wall time.
fn reference_run(args: &[&str], reference: &Path) -> Duration {
    let started = Instant::now();
    let mut a = args.to_vec();
    a.extend(["--out", s(reference)]);
    exec_ok(&a);
    assert!(!reference.join(CHECKPOINT).exists(), "a finished run leaves no checkpoint");
    started.elapsed()
}

/// SIGKILLs `args` at `kills` seeded random instants (a fraction of the uninterrupted wall
/// time each), runs it to the end, and compares with the uninterrupted run.
fn killed_at_random_points(args: &[&str], seed: u64, kills: usize) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let (reference, out) = (tmp.path().join("reference"), tmp.path().join("out"));
    let whole = reference_run(args, &reference);
    let mut a = args.to_vec();
    a.extend(["--out", s(&out)]);
    let mut rng = Rng(seed);
    let mut landed = 0;
    let mut progress = Vec::new();
    for _ in 0..kills {
        let mut child = spawn(&a);
        let delay = whole.mul_f64(rng.uniform(0.05, 0.3));
        let deadline = Instant::now() + delay;
        while Instant::now() < deadline && child.try_wait().expect("poll").is_none() {
            std::thread::sleep(Duration::from_millis(1));
        }
        let _ = child.kill();
        let (status, err) = wait(child);
        assert!(!err.contains("panicked"), "{err}");
        if status.signal() == Some(libc::SIGKILL) {
            landed += 1;
            progress.push(saved_runs(&out));
        } else {
            assert!(status.success(), "locus {a:?} failed ({status}):\n{err}");
            break;
        }
    }
    // A kill can land before the batch wrote its checkpoint (a fast batch: the delays are
    // fractions of its wall time); the last attempt resumes whenever one was left.
    let left = out.join(CHECKPOINT).exists();
    let o = exec_ok(&a);
    let err = stderr(&o);
    assert!(!left || err.contains("note: resuming"), "the last attempt resumed:\n{err}");
    assert_same_outputs(&reference, &out);
    // Otherwise the test tested nothing: most kills came while runs remained, and resumed.
    assert!(landed >= kills / 2, "only {landed} of {kills} kills came before the batch finished");
    assert!(progress.iter().any(|&n| n > 0), "no kill came after a run was saved: {progress:?}");
    // Saved runs are never lost (a torn last line counted before its kill is the one exception).
    assert!(progress.windows(2).all(|w| w[1] + 1 >= w[0]), "saved runs lost: {progress:?}");
    eprintln!("{args:?}: {landed} kills, runs saved after each: {progress:?}");
}

#[test]
fn sigkill_at_random_points_then_resume_writes_the_same_bytes() {
    // Consistency: 400 short runs of large records (every log sample of four robots), about 1 s.
    killed_at_random_points(&["run", "quickstart", "--quick", "--runs", "400", "--threads", "2"], 0x5eed_0001, 5);
}

#[test]
fn sigkill_of_a_tracking_shard_then_resume_writes_the_same_shard_file() {
    // Tracking: many short runs, one shard of them (its output is shard.json). 600 runs take
    // about 0.5 s, so most kills come after some runs are saved.
    killed_at_random_points(
        &["run", "uwb_straight", "--quick", "--runs", "600", "--shard", "1/2", "--threads", "2"],
        0x5eed_0002,
        4,
    );
}

/// Sends `sig` once three runs are saved (twice when `twice`), checks the exit, resumes.
fn stopped_by(sig: i32, twice: bool, code: i32) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let (reference, out) = (tmp.path().join("reference"), tmp.path().join("out"));
    // 300 runs take about 0.7 s: time for the signal to come while runs remain.
    let args = ["run", "uwb_straight", "--quick", "--runs", "300", "--threads", "2"];
    reference_run(&args, &reference);
    let mut a = args.to_vec();
    a.extend(["--out", s(&out)]);
    let mut child = spawn(&a);
    assert!(when(&mut child, || saved_runs(&out) >= 3), "locus saved no runs before it ended");
    signal(&child, sig);
    if twice {
        std::thread::sleep(Duration::from_millis(5));
        signal(&child, sig);
    }
    let (status, err) = wait(child);
    assert_eq!(status.code(), Some(code), "{status}:\n{err}");
    if !twice {
        assert!(err.contains("stopping after the runs in flight"), "{err}");
        let saved_in = format!("of 300 runs; the finished runs are saved in {}", s(&out.join(CHECKPOINT)));
        assert!(err.contains(&saved_in), "{err}");
        assert!(err.contains("to resume, run the same command again"), "{err}");
    }
    let saved = saved_runs(&out);
    assert!((3..300).contains(&saved), "{saved} runs saved");
    let o = exec_ok(&a);
    assert!(stderr(&o).contains("note: resuming"), "{}", stderr(&o));
    assert_same_outputs(&reference, &out);
}

#[test]
fn sigint_stops_after_the_runs_in_flight_with_exit_130_and_resumes() {
    stopped_by(libc::SIGINT, false, 130);
}

#[test]
fn sigterm_stops_after_the_runs_in_flight_with_exit_143_and_resumes() {
    stopped_by(libc::SIGTERM, false, 143);
}

#[test]
fn a_second_sigint_stops_at_once_and_the_checkpoint_still_resumes() {
    stopped_by(libc::SIGINT, true, 130);
}

#[test]
fn sigkill_during_the_final_write_then_rerun_writes_the_same_bytes() {
    // Quickstart writes summary.json, runs.csv, then 12 plots, each atomically: kill as soon
    // as each stage shows, then run again.
    let tmp = tempfile::tempdir().expect("temp dir");
    let reference = tmp.path().join("reference");
    let args = ["run", "quickstart", "--quick", "--runs", "8", "--threads", "2"];
    reference_run(&args, &reference);
    let plots = |d: &Path| std::fs::read_dir(d.join("plots")).map(|r| r.count()).unwrap_or(0);
    type Stage<'a> = (&'a str, &'a dyn Fn(&Path) -> bool);
    let stages: [Stage<'_>; 4] = [
        ("writing summary.json", &|d: &Path| {
            std::fs::read_dir(d).is_ok_and(|r| r.flatten().any(|e| e.file_name().to_string_lossy().contains("summary")))
        }),
        ("runs.csv written", &|d: &Path| d.join("runs.csv").exists()),
        ("a plot written", &|d: &Path| plots(d) >= 1),
        ("half the plots written", &|d: &Path| plots(d) >= 6),
    ];
    let mut landed = Vec::new();
    for (i, (stage, cond)) in stages.iter().enumerate() {
        // A few tries each: the whole write takes milliseconds.
        for attempt in 0..5 {
            let out = tmp.path().join(format!("out{i}-{attempt}"));
            let mut a = args.to_vec();
            a.extend(["--out", s(&out)]);
            let mut child = spawn(&a);
            let seen = when(&mut child, || cond(&out));
            let _ = child.kill();
            let (status, err) = wait(child);
            assert!(!err.contains("panicked"), "{err}");
            let killed = seen && status.signal() == Some(libc::SIGKILL);
            let checkpoint_left = out.join(CHECKPOINT).exists();
            let o = exec_ok(&a);
            if killed && checkpoint_left {
                assert!(stderr(&o).contains("of 8 runs already done"), "{}", stderr(&o));
            }
            assert_same_outputs(&reference, &out);
            if killed {
                landed.push((*stage, checkpoint_left));
                break;
            }
        }
    }
    eprintln!("kills during the final write (stage, checkpoint left): {landed:?}");
    assert!(landed.len() >= 2, "kills during the final write landed only at {landed:?}");
    assert!(landed.iter().any(|l| l.1), "no kill left a full checkpoint beside partial outputs: {landed:?}");
}

/// A run of `args` into `out` SIGKILLed after some runs are saved.
fn partial_run(args: &[&str], out: &Path) {
    let mut a = args.to_vec();
    a.extend(["--out", s(out)]);
    let mut child = spawn(&a);
    assert!(when(&mut child, || saved_runs(out) >= 2), "locus saved no runs before it ended");
    let _ = child.kill();
    let (status, _) = wait(child);
    assert_eq!(status.signal(), Some(libc::SIGKILL));
}

fn assert_refused(args: &[&str], out: &Path, expect: &[&str]) {
    let before = std::fs::read(out.join(CHECKPOINT)).expect("checkpoint");
    let mut a = args.to_vec();
    a.extend(["--out", s(out)]);
    let o = exec(&a);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "locus {a:?}:\n{err}");
    for e in expect.iter().chain(&[CHECKPOINT, "--fresh"]) {
        assert!(err.contains(e), "locus {a:?}: stderr should contain {e:?}:\n{err}");
    }
    assert_eq!(std::fs::read(out.join(CHECKPOINT)).expect("kept"), before, "a refused checkpoint is left as it was");
    assert!(!out.join("summary.json").exists(), "a refused run wrote outputs");
}

#[test]
fn a_checkpoint_of_another_batch_is_refused_with_exit_2() {
    let tmp = tempfile::tempdir().expect("temp dir");
    // The experiment is a copy, so that it can be edited.
    let file = tmp.path().join("straight.ron");
    let source = std::fs::read_to_string(Path::new(ROOT).join("experiments/uwb_straight.ron")).expect("read");
    std::fs::write(&file, &source).expect("copy");
    let args = ["run", s(&file), "--quick", "--runs", "60", "--threads", "2"];
    let (reference, out) = (tmp.path().join("reference"), tmp.path().join("out"));
    reference_run(&args, &reference);
    partial_run(&args, &out);

    let with = |extra: &[&'static str]| -> Vec<&str> {
        let mut a = args.to_vec();
        a.extend_from_slice(extra);
        a
    };
    assert_refused(&with(&["--seed", "9"]), &out, &["it is of seed 64, this run has seed 9"]);
    let more = ["run", s(&file), "--quick", "--runs", "61", "--threads", "2"];
    assert_refused(&more, &out, &["it is of 60 runs, this run has 61"]);
    assert_refused(&with(&["--shard", "0/2"]), &out, &["it is of shard none, this run is shard 0/2"]);
    assert_refused(&with(&["--trace"]), &out, &["--trace off"]);
    assert_refused(&["run", s(&file), "--runs", "60"], &out, &["full (not --quick)"]);
    std::fs::write(&file, source.replace("psi: 0.75,\n        policies", "psi: 0.76,\n        policies"))
        .expect("edit");
    assert_refused(&with(&[]), &out, &["the experiment file changed since it was written"]);
    assert_refused(&with(&["--resume"]), &out, &["the experiment file changed"]);
    std::fs::write(&file, &source).expect("restore");

    // `--resume` with nothing to resume is refused too; a matching checkpoint resumes.
    let o = exec(&["run", s(&file), "--quick", "--resume", "--out", s(&tmp.path().join("none"))]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("nothing to resume"), "{}", stderr(&o));
    let mut a = with(&["--resume"]);
    a.extend(["--out", s(&out)]);
    exec_ok(&a);
    assert_same_outputs(&reference, &out);

    // --fresh discards a checkpoint of another batch.
    partial_run(&args, &out);
    let mut a = with(&["--seed", "9", "--fresh"]);
    a.extend(["--out", s(&out)]);
    exec_ok(&a);
    assert!(!out.join(CHECKPOINT).exists());
    assert!(std::fs::read_to_string(out.join("summary.json")).expect("summary").contains("\"seed\": 9"));
}

#[test]
fn a_torn_last_record_is_discarded_and_computed_again() {
    // Power loss while a record was being appended: cut the checkpoint inside its last line,
    // or leave garbage after it.
    let tmp = tempfile::tempdir().expect("temp dir");
    let args = ["run", "uwb_straight", "--quick", "--runs", "40", "--threads", "2"];
    let reference = tmp.path().join("reference");
    reference_run(&args, &reference);
    for (i, damage) in ["cut", "garbage", "flipped"].into_iter().enumerate() {
        let out = tmp.path().join(format!("out{i}"));
        partial_run(&args, &out);
        let path = out.join(CHECKPOINT);
        let mut bytes = std::fs::read(&path).expect("checkpoint");
        let last_start = bytes[..bytes.len() - 1].iter().rposition(|&b| b == b'\n').expect("lines") + 1;
        match damage {
            "cut" => bytes.truncate(last_start + (bytes.len() - last_start) / 2),
            "garbage" => bytes.extend_from_slice(b"run 39 12 0123456789abcdef {\"cells\""),
            _ => {
                let at = bytes.len() - 5;
                bytes[at] ^= 0x01;
            }
        }
        std::fs::write(&path, &bytes).expect("damage");
        let mut a = args.to_vec();
        a.extend(["--out", s(&out)]);
        let o = exec_ok(&a);
        assert!(stderr(&o).contains("a record torn by a crash"), "{damage}: {}", stderr(&o));
        assert_same_outputs(&reference, &out);
    }
}

#[test]
fn a_second_locus_into_the_same_directory_is_refused_while_the_first_runs() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("out");
    let args = ["run", "uwb_straight", "--quick", "--runs", "80", "--threads", "1", "--out", s(&out)];
    let mut first = spawn(&args);
    assert!(when(&mut first, || saved_runs(&out) >= 1), "locus saved no runs before it ended");
    let o = exec(&args);
    let running = first.try_wait().expect("poll").is_none();
    let _ = first.kill();
    let (status, err) = wait(first);
    // The first must still have been running (holding the checkpoint) for this to test anything.
    assert!(running && status.signal() == Some(libc::SIGKILL), "the first run ended by itself ({status}):\n{err}");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("another locus is running into this output directory"), "{}", stderr(&o));
}
