//! Monte Carlo batches: parallel runs, shards, merging, checkpoints, and writing the outputs.
//!
//! Every finished run is saved in the output directory's checkpoint (see [`crate::checkpoint`])
//! as it completes, so a batch stopped at any moment (a requested stop, SIGKILL, power loss)
//! resumes where it stopped and writes exactly the outputs of an uninterrupted batch: records
//! are collected by run index and the report is a pure function of the plan and the ordered
//! records, whichever attempt computed them. The checkpoint is removed once the outputs are
//! written.

use crate::checkpoint::{self, Appender, CHECKPOINT_FILE, Identity};
use crate::error::{Error, InputError, Result};
use crate::output::{self, fmt_f64};
use crate::schema::{LoadedExperiment, Overrides, WorldSource};
use crate::setup::Prepared;
use crate::studies::{Numerics, Report, Study, StudyTask};
use crate::traces::TraceSink;
use locus_engine::{NullSink, Sink};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

/// A share of the Monte Carlo runs: shard `index` of `count` (0-based, like Kubernetes
/// indexed jobs; a Slurm array `--array=0-(N-1)` maps directly).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// Parses `I/N`.
    pub fn parse(s: &str) -> std::result::Result<Self, InputError> {
        let bad = || InputError::field("--shard", format!("expected I/N with 0 <= I < N (e.g. 0/4), got {s:?}"));
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }

    /// The runs of this shard out of `runs`: a contiguous block, so shard outputs concatenate
    /// in run order.
    pub fn runs(&self, runs: usize) -> std::ops::Range<usize> {
        // In 128 bits: a shard file read back may hold any index (checked by `is_valid`).
        let at = |i: usize| (runs as u128 * i as u128 / self.count.max(1) as u128) as usize;
        at(self.index)..at(self.index.saturating_add(1))
    }

    /// `0 <= index < count`, as [`Shard::parse`] makes it.
    fn is_valid(&self) -> bool {
        self.index < self.count
    }
}

/// What a batch does with a checkpoint found in its output directory.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Resume {
    /// Resume a checkpoint of this same batch (same build, experiment file, world file,
    /// `--quick`, seed, runs, shard, `--data`, `--trace`, `--tum`); refuse one of any other
    /// with bad input (exit 2), naming what differs.
    #[default]
    Auto,
    /// As `Auto`, and refuse to start when there is no checkpoint (`--resume`).
    Require,
    /// Discard any checkpoint and start over (`--fresh`).
    Fresh,
}

/// How to run a batch.
pub struct BatchOptions<'a> {
    /// Worker threads for Monte Carlo runs.
    pub threads: usize,
    /// Only this share of the runs.
    pub shard: Option<Shard>,
    /// Write per-step CSV traces.
    pub trace: bool,
    /// Write TUM trajectories.
    pub tum: bool,
    /// Also observes run 0 (a Rerun recording), if this shard has it.
    pub run0_sink: Option<&'a mut dyn Sink>,
    /// Called after every finished run with the number done so far (this shard's, including
    /// runs resumed from a checkpoint; called once before the first run with the resumed
    /// count).
    pub progress: Option<&'a (dyn Fn(usize) + Sync)>,
    /// What to do with a checkpoint in the output directory.
    pub resume: Resume,
    /// Set (from a signal handler, another thread) to stop: no run starts after it is set,
    /// the runs in flight finish and are saved, and the batch fails with
    /// [`Error::Interrupted`].
    pub stop: Option<&'a AtomicBool>,
    /// Identifies the program computing the records (version and a hash of the executable):
    /// a checkpoint written by another build is never resumed.
    pub build_id: &'a str,
    /// Receives one-line notices for the user (resuming, a torn record discarded).
    pub notice: Option<&'a (dyn Fn(&str) + Sync)>,
}

/// What a batch produced.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Files written, relative to the output directory.
    pub files: Vec<PathBuf>,
    /// The runs computed.
    pub runs: std::ops::Range<usize>,
    /// The estimators' numerics over those runs (what `summary.json` reports, for a shard
    /// its share).
    pub numerics: Numerics,
}

/// The shard file: the study's plan and every run record of one shard, enough for `locus
/// merge` to produce exactly the unsharded outputs without preparing the study again.
#[derive(Serialize, Deserialize)]
struct ShardFile<P, R> {
    format: String,
    experiment: String,
    fingerprint: String,
    quick: bool,
    origin: PathBuf,
    base_dir: PathBuf,
    source: String,
    overrides: Overrides,
    shard: Shard,
    runs: usize,
    first_run: usize,
    /// The study's prepare stage, as this shard computed it.
    plan: P,
    records: Vec<R>,
}

// 2: shard files carry the study's plan. 3: run records carry the estimators' numerics, and
// the file ends with a checksum.
const SHARD_FORMAT: &str = "locus-shard-3";
/// Name of the shard file inside a shard's output directory.
pub const SHARD_FILE: &str = "shard.json";

/// A stable fingerprint of the experiment text and mode, so shards of different experiments
/// (or of a quick and a full run) are never merged.
fn fingerprint(source: &str, quick: bool, overrides: &Overrides) -> String {
    // FNV-1a 64: stable across platforms and Rust versions.
    let extra = format!("{quick}{overrides:?}");
    let h = checkpoint::fnv1a64(checkpoint::fnv1a64(checkpoint::FNV_START, source.as_bytes()), extra.as_bytes());
    format!("{h:016x}")
}

/// A shard file ends with its checksum, `,"checksum":"<16 hex digits>"}`: the FNV-1a 64 of
/// the text before it with its closing brace, that is of the file as it was before sealing.
/// It tells a truncated, damaged or edited file from a whole one; the records and plan of a
/// file that passes are the ones the run computed, so `merge` may trust their shapes.
const CHECKSUM_KEY: &[u8] = b",\"checksum\":\"";

/// `json` (a JSON object) with its checksum as the last member.
fn seal(mut json: Vec<u8>) -> Vec<u8> {
    let sum = format!("{:016x}", checkpoint::fnv1a64(checkpoint::FNV_START, &json));
    json.pop(); // the closing brace
    json.extend_from_slice(CHECKSUM_KEY);
    json.extend_from_slice(sum.as_bytes());
    json.extend_from_slice(b"\"}");
    json
}

/// Whether `text` ends with the checksum of the rest (see [`seal`]).
fn is_sealed(text: &[u8]) -> bool {
    let tail = CHECKSUM_KEY.len() + 16 + 2;
    let Some(at) = text.len().checked_sub(tail) else { return false };
    let (body, seal) = text.split_at(at);
    let Some(hex) = seal.strip_prefix(CHECKSUM_KEY).and_then(|r| r.strip_suffix(b"\"}")) else { return false };
    std::str::from_utf8(hex).ok().and_then(|h| u64::from_str_radix(h, 16).ok())
        == Some(checkpoint::fnv1a64(checkpoint::fnv1a64(checkpoint::FNV_START, body), b"}"))
}

/// Runs `prepared` and writes its outputs into `out_dir`.
pub fn run(prepared: &Prepared, out_dir: &Path, opts: BatchOptions<'_>) -> Result<Outcome> {
    if opts.threads == 0 {
        return Err(InputError::field("--threads", "must be at least 1").into());
    }
    prepared.experiment.study.dispatch(prepared, RunTask { out_dir, opts })
}

/// A batch of the study: build it (with its prepare stage), run, write.
struct RunTask<'a, 'o> {
    out_dir: &'a Path,
    opts: BatchOptions<'o>,
}

impl StudyTask for RunTask<'_, '_> {
    type Output = Outcome;
    fn with<S: Study>(self, prepared: &Prepared, params: &S::Params) -> Result<Outcome> {
        let RunTask { out_dir, opts } = self;
        output::remove_stale_temporaries(out_dir)?;
        let total = prepared.experiment.runs;
        let range = opts.shard.map(|s| s.runs(total)).unwrap_or(0..total);
        let path = out_dir.join(CHECKPOINT_FILE);
        let identity = identity(prepared, &opts)?;
        let found = match opts.resume {
            Resume::Fresh => {
                match std::fs::remove_file(&path) {
                    Ok(()) => output::sync_dir(out_dir)?,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => return Err(Error::io(&path, e)),
                }
                None
            }
            Resume::Auto | Resume::Require => checkpoint::read(&path)?,
        };
        let notice = |m: &str| {
            if let Some(n) = opts.notice {
                n(m)
            }
        };
        let (study, done, saver) = match found {
            None if opts.resume == Resume::Require => {
                return Err(InputError::msg(format!(
                    "nothing to resume: no checkpoint {CHECKPOINT_FILE} here (run without --resume to start)"
                ))
                .in_file(out_dir)
                .into());
            }
            Some(c) => {
                let (study, done) = resumed::<S>(prepared, params, &path, &identity, &c, range.clone())?;
                let n = done.iter().filter(|d| d.is_some()).count();
                notice(&format!("resuming {}: {n} of {} runs already done", path.display(), range.len()));
                if c.discarded > 0 {
                    notice(&format!(
                        "discarded the last {} bytes of {} (a record torn by a crash); that run is computed again",
                        c.discarded,
                        path.display()
                    ));
                }
                (study, done, Some(Appender::open(&path, c.intact_len)?))
            }
            None => {
                let study = S::build(prepared, params, None)?;
                let plan = serde_json::to_vec(study.plan())
                    .map_err(|e| Error::Run(format!("serialising the study's plan: {e}")))?;
                // A resumed batch reports with the plan read back: it must be this plan exactly.
                let saver = if reads_back::<S::Plan>(&plan) {
                    checkpoint::create(&path, &identity, &plan)?;
                    Some(Appender::open(&path, std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?.len())?)
                } else {
                    notice("the study's plan does not read back exactly from JSON; this batch is not checkpointed");
                    None
                };
                (study, (0..range.len()).map(|_| None).collect(), saver)
            }
        };
        let saver = saver.map(|appender| Saver { appender, path: path.clone() });
        run_study(&study, prepared, out_dir, opts, range, done, saver)
    }
}

/// What this batch is, as its checkpoint records it.
fn identity(prepared: &Prepared, opts: &BatchOptions<'_>) -> Result<Identity> {
    let l = &prepared.loaded;
    let e = &prepared.experiment;
    let hex = |bytes: &[u8]| format!("{:016x}", checkpoint::fnv1a64(checkpoint::FNV_START, bytes));
    let (world_fnv, data) = match &e.world {
        WorldSource::Builtin(_) => (None, None),
        WorldSource::File(p) => {
            let path = l.resolve(p);
            (Some(hex(&std::fs::read(&path).map_err(|e| Error::io(&path, e))?)), None)
        }
        WorldSource::Ewap(dir) => (None, Some(l.resolve_data(dir))),
        // The map as loaded (walls from the image, the experiment's anchors): an edited YAML
        // or image is another world.
        WorldSource::RosMap(map) => {
            let text = ron::to_string(prepared.world.map())
                .map_err(|e| Error::Run(format!("serialising the occupancy map's world: {e}")))?;
            (Some(hex(text.as_bytes())), Some(l.resolve_data(map)))
        }
    };
    Ok(Identity {
        build: opts.build_id.to_string(),
        experiment: e.name.clone(),
        source_fnv: hex(l.source.as_bytes()),
        world_fnv,
        quick: prepared.quick,
        seed: e.seed,
        runs: e.runs,
        data,
        shard: opts.shard.map(|s| format!("{}/{}", s.index, s.count)),
        trace: opts.trace,
        tum: opts.tum,
    })
}

/// True when `json` reads back as a `T` that serialises to the same bytes (false for a
/// non-finite float, which JSON writes as `null`).
fn reads_back<T: Serialize + serde::de::DeserializeOwned>(json: &[u8]) -> bool {
    serde_json::from_slice::<T>(json).ok().and_then(|v| serde_json::to_vec(&v).ok()).is_some_and(|again| again == json)
}

/// The study and the runs done, from a checkpoint of this batch; refuses one of another.
fn resumed<S: Study>(
    prepared: &Prepared,
    params: &S::Params,
    path: &Path,
    identity: &Identity,
    c: &checkpoint::Contents,
    range: std::ops::Range<usize>,
) -> Result<(S, Vec<Option<S::Run>>)> {
    let refuse = |why: String| -> Error {
        InputError::msg(format!(
            "this output directory holds the checkpoint of another batch: {why}. Pass --fresh to discard it \
             and start over, or choose another --out"
        ))
        .in_file(path)
        .into()
    };
    if let Some(d) = c.identity.difference(identity) {
        return Err(refuse(d));
    }
    let damaged = |what: String| -> Error {
        InputError::msg(format!("damaged checkpoint ({what}); pass --fresh to discard it and start over"))
            .in_file(path)
            .into()
    };
    let plan: S::Plan = serde_json::from_slice(&c.plan).map_err(|e| damaged(format!("unreadable plan: {e}")))?;
    let mut done: Vec<Option<S::Run>> = (0..range.len()).map(|_| None).collect();
    for (run, json) in &c.records {
        let slot = run.checked_sub(range.start).and_then(|k| done.get_mut(k));
        let Some(slot) = slot.filter(|s| s.is_none()) else {
            return Err(damaged(format!("run {run} is outside runs {}..{} or saved twice", range.start, range.end)));
        };
        *slot =
            Some(serde_json::from_slice(json).map_err(|e| damaged(format!("unreadable record of run {run}: {e}")))?);
    }
    // The plan as computed by the interrupted attempt: the prepare stage is not run again.
    let study = S::build(prepared, params, Some(plan))?;
    Ok((study, done))
}

/// Whether a batch's records read back from their JSON: not known yet, yes, no.
const UNCHECKED: u8 = 0;
const READ_BACK: u8 = 1;
const NOT_READ_BACK: u8 = 2;

/// The open checkpoint of a batch.
struct Saver {
    appender: Appender,
    path: PathBuf,
}

fn run_study<S: Study>(
    study: &S,
    prepared: &Prepared,
    out_dir: &Path,
    mut opts: BatchOptions<'_>,
    range: std::ops::Range<usize>,
    done: Vec<Option<S::Run>>,
    saver: Option<Saver>,
) -> Result<Outcome> {
    let total = prepared.experiment.runs;
    let checkpoint_path = saver.as_ref().map(|s| s.path.clone());
    let records = compute(study, prepared, range.clone(), out_dir, &mut opts, done, saver)?;
    let numerics = records.iter().map(S::numerics).sum();
    let mut files = Vec::new();
    if let Some(shard) = opts.shard {
        let file = ShardFile {
            format: SHARD_FORMAT.into(),
            experiment: prepared.experiment.name.clone(),
            fingerprint: fingerprint(&prepared.loaded.source, prepared.quick, &prepared.loaded.overrides),
            quick: prepared.quick,
            origin: prepared.loaded.origin.clone(),
            base_dir: prepared.loaded.base_dir.clone(),
            source: prepared.loaded.source.clone(),
            overrides: prepared.loaded.overrides.clone(),
            shard,
            runs: total,
            first_run: range.start,
            plan: study.plan(),
            records,
        };
        let text = serde_json::to_vec(&file).map_err(|e| Error::Run(format!("serialising shard: {e}")))?;
        output::write_atomic(&out_dir.join(SHARD_FILE), &seal(text))?;
        files.push(PathBuf::from(SHARD_FILE));
    } else {
        let report = study.report(prepared, &records)?;
        files.extend(write_report(prepared, out_dir, report, numerics)?);
    }
    if let Some(path) = checkpoint_path {
        // The outputs' renames reach the disk before the checkpoint's removal does: a power
        // loss in between leaves the checkpoint, and the next run writes the same outputs.
        let mut dirs: Vec<PathBuf> =
            files.iter().map(|f| out_dir.join(f).parent().unwrap_or(out_dir).to_path_buf()).collect();
        dirs.sort();
        dirs.dedup();
        for d in &dirs {
            output::sync_dir(d)?;
        }
        // Gone already is fine: a `--fresh` run into this directory discarded it meanwhile.
        if let Err(e) = std::fs::remove_file(&path)
            && e.kind() != std::io::ErrorKind::NotFound
        {
            return Err(Error::io(&path, e));
        }
        // The removal is not synced: should a power loss undo it, the next run resumes a
        // complete checkpoint and writes the same outputs again.
    }
    if opts.trace || opts.tum {
        files.push(PathBuf::from("traces"));
    }
    Ok(Outcome { files, runs: range, numerics })
}

/// Runs the runs of `range` not in `done` on `opts.threads` workers, saving each record in
/// the checkpoint as it completes; records come back in run order whatever the thread count.
fn compute<S: Study>(
    study: &S,
    prepared: &Prepared,
    range: std::ops::Range<usize>,
    out_dir: &Path,
    opts: &mut BatchOptions<'_>,
    mut done: Vec<Option<S::Run>>,
    saver: Option<Saver>,
) -> Result<Vec<S::Run>> {
    let n = range.len();
    let checkpoint_path = saver.as_ref().map(|s| s.path.clone());
    // A run already saved is not saved again; run 0 is computed again when a recording
    // observes it (the record is the same; the recording needs the run).
    let saved: Vec<bool> = done.iter().map(Option::is_some).collect();
    if opts.run0_sink.is_some() && range.start == 0 && n > 0 {
        done[0] = None;
    }
    let todo: Vec<usize> = (0..n).filter(|&k| done[k].is_none()).collect();
    let already = n - todo.len();
    let slots: Vec<Mutex<Option<Result<S::Run>>>> = done.into_iter().map(|d| Mutex::new(d.map(Ok))).collect();
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(already);
    let failed = AtomicBool::new(false);
    let not_saved_noted = AtomicBool::new(false);
    let records_read_back = std::sync::atomic::AtomicU8::new(UNCHECKED);
    let (trace, tum, progress, notice) = (opts.trace, opts.tum, opts.progress, opts.notice);
    let stop = opts.stop;
    let stopping = || failed.load(Ordering::Relaxed) || stop.is_some_and(|s| s.load(Ordering::Relaxed));
    if let Some(p) = progress {
        p(already);
    }
    let threads_per_run = (opts.threads / todo.len().max(1)).max(1);
    let one = |run: usize, extra: Option<&mut dyn Sink>| -> Result<S::Run> {
        let mut traces = TraceSink::new(trace, tum);
        let mut null = NullSink;
        let extra: &mut dyn Sink = extra.unwrap_or(&mut null);
        let record = {
            let mut tee = locus_engine::Tee::new(vec![&mut traces, extra]);
            // Runs are the unit of parallelism; a batch of fewer runs than workers lends the
            // spare ones to each run (a study's record does not depend on its threads).
            study.run(prepared, run, threads_per_run, &mut tee)?
        };
        traces.write(out_dir, run)?;
        Ok(record)
    };
    // Stores run `k`'s result and sends its checkpoint line to the writer.
    let finish = |k: usize, r: Result<S::Run>, tx: Option<&mpsc::Sender<Vec<u8>>>| {
        match (&r, tx) {
            (Err(_), _) => failed.store(true, Ordering::Relaxed),
            (Ok(record), Some(tx)) if !saved[k] => {
                // Finite floats read back bit for bit; the first record saved is also read
                // back whole, which catches a record type whose JSON does not invert.
                let json = serde_json::to_vec(record).ok().filter(|_| checkpoint::all_finite(record));
                let faithful = json.filter(|j| match records_read_back.load(Ordering::Relaxed) {
                    UNCHECKED => {
                        let ok = reads_back::<S::Run>(j);
                        records_read_back.store(if ok { READ_BACK } else { NOT_READ_BACK }, Ordering::Relaxed);
                        ok
                    }
                    state => state == READ_BACK,
                });
                match faithful {
                    Some(json) => {
                        // The writer only stops early on an error, which it reports itself.
                        let _ = tx.send(checkpoint::record_line(range.start + k, &json));
                    }
                    None => {
                        if !not_saved_noted.swap(true, Ordering::Relaxed)
                            && let Some(n) = notice
                        {
                            n(&format!(
                                "the record of run {} does not read back exactly from JSON (a non-finite number?); \
                                 such runs are not checkpointed and are computed again on resume",
                                range.start + k
                            ));
                        }
                    }
                }
            }
            _ => {}
        }
        *slots[k].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
        let d = finished.fetch_add(1, Ordering::Relaxed) + 1;
        if let Some(p) = progress {
            p(d);
        }
    };
    let worker = |tx: Option<mpsc::Sender<Vec<u8>>>| {
        loop {
            if stopping() {
                break;
            }
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(&k) = todo.get(i) else { break };
            let run = range.start + k;
            if run == 0 {
                // Run 0 belongs to the calling thread (it owns the run-0 sink).
                continue;
            }
            finish(k, one(run, None), tx.as_ref());
        }
    };
    let run0_here = range.start == 0 && todo.first() == Some(&0);
    let run0_sink = opts.run0_sink.take();
    let trace_dir = (trace || tum).then(|| out_dir.join("traces"));
    let written = std::thread::scope(|s| -> Result<()> {
        // The channel lives in the scope: when every worker is done (or unwound), the writer
        // sees it closed and returns.
        let (tx, rx) = mpsc::channel::<Vec<u8>>();
        let writer = saver.map(|mut saver| {
            let failed = &failed;
            let trace_dir = trace_dir.as_deref();
            s.spawn(move || -> Result<()> {
                // Group commit: everything finished while the last fsync ran goes in one write.
                while let Ok(first) = rx.recv() {
                    let mut lines = first;
                    while let Ok(more) = rx.try_recv() {
                        lines.extend(more);
                    }
                    // The runs' trace files are durable before the records that vouch for them.
                    let synced = match trace_dir.filter(|d| d.is_dir()) {
                        Some(d) => output::sync_dir(d),
                        None => Ok(()),
                    };
                    if let Err(e) = synced.and_then(|()| saver.appender.append(&lines)) {
                        failed.store(true, Ordering::Relaxed);
                        return Err(e);
                    }
                }
                Ok(())
            })
        });
        let tx = writer.as_ref().map(|_| tx);
        let worker_ref = &worker;
        let handles: Vec<_> = (1..opts.threads.min(todo.len().max(1)))
            .map(|_| {
                let tx = tx.clone();
                s.spawn(move || worker_ref(tx))
            })
            .collect();
        if run0_here && !stopping() {
            finish(0, one(0, run0_sink), tx.as_ref());
        }
        worker(tx);
        for h in handles {
            // A panicking worker is a bug; surface it rather than hide a missing run.
            h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
        }
        match writer {
            Some(w) => w.join().unwrap_or_else(|p| std::panic::resume_unwind(p)),
            None => Ok(()),
        }
    });
    let mut out = Vec::with_capacity(n);
    let mut missing = 0;
    for slot in slots {
        match slot.into_inner().unwrap_or_else(|e| e.into_inner()) {
            Some(Ok(r)) => out.push(r),
            Some(Err(e)) => return Err(e),
            None => missing += 1,
        }
    }
    written?;
    if missing > 0 {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            return Err(Error::Interrupted { done: n - missing, total: n, checkpoint: checkpoint_path });
        }
        return Err(Error::Run(format!("{missing} runs were not computed (an earlier run failed)")));
    }
    Ok(out)
}

#[derive(Serialize)]
struct Summary<'a> {
    experiment: &'a str,
    seed: u64,
    runs: usize,
    study: &'a str,
    quick: bool,
    /// Covariances the estimators repaired over all runs ([`Numerics`]).
    covariance_repairs: u64,
    /// Estimator steps refused for a numerical reason and skipped, over all runs.
    rejected_estimator_steps: u64,
    metrics: serde_json::Value,
}

fn write_report(prepared: &Prepared, out_dir: &Path, report: Report, numerics: Numerics) -> Result<Vec<PathBuf>> {
    let e = &prepared.experiment;
    let summary = Summary {
        experiment: &e.name,
        seed: e.seed,
        runs: e.runs,
        study: e.study.name(),
        quick: prepared.quick,
        covariance_repairs: numerics.covariance_repairs,
        rejected_estimator_steps: numerics.rejected_estimator_steps,
        metrics: report.metrics,
    };
    let mut text =
        serde_json::to_string_pretty(&summary).map_err(|e| Error::Run(format!("serialising summary: {e}")))?;
    text.push('\n');
    // One set: a single flush for the whole report (a fleet's plots are thousands of files).
    let mut set = output::AtomicSet::new();
    let mut files = Vec::new();
    set.add(&out_dir.join("summary.json"), text.as_bytes())?;
    files.push(PathBuf::from("summary.json"));
    set.add(&out_dir.join("runs.csv"), report.runs_csv.as_str().as_bytes())?;
    files.push(PathBuf::from("runs.csv"));
    for (name, svg) in report.plots {
        let rel = PathBuf::from("plots").join(name);
        set.add(&out_dir.join(&rel), svg.as_bytes())?;
        files.push(rel);
    }
    for (name, contents) in report.files {
        set.add(&out_dir.join(&name), &contents)?;
        files.push(PathBuf::from(name));
    }
    set.commit()?;
    Ok(files)
}

/// Merges shard directories into the outputs of the unsharded run, written to `out_dir`
/// (default: `out/<name>`). Returns the output directory and the files written.
pub fn merge(dirs: &[PathBuf], out_dir: Option<&Path>) -> Result<(PathBuf, Vec<PathBuf>)> {
    if dirs.is_empty() {
        return Err(InputError::msg("merge needs at least one shard directory").into());
    }
    let mut shards: Vec<(PathBuf, serde_json::Value)> = Vec::new();
    for d in dirs {
        let path = d.join(SHARD_FILE);
        let text = std::fs::read(&path).map_err(|e| {
            Error::Input(
                InputError::msg(format!(
                    "cannot read shard file ({e}); was this directory written by `locus run --shard`?"
                ))
                .in_file(&path),
            )
        })?;
        let v: serde_json::Value = serde_json::from_slice(&text)
            .map_err(|e| Error::Input(InputError::msg(format!("not a locus shard file: {e}")).in_file(&path)))?;
        if v.get("format").and_then(|f| f.as_str()) != Some(SHARD_FORMAT) {
            return Err(InputError::msg(format!(
                "unsupported shard format (expected {SHARD_FORMAT}; run the shard again with this locus)"
            ))
            .in_file(&path)
            .into());
        }
        if !is_sealed(&text) {
            return Err(InputError::msg(
                "its checksum does not match its contents: the file was damaged or edited after `locus run --shard` \
                 wrote it; run that shard again",
            )
            .in_file(&path)
            .into());
        }
        shards.push((path, v));
    }
    let head = &shards[0].1;
    let get_str = |v: &serde_json::Value, k: &str| v.get(k).and_then(|x| x.as_str()).map(str::to_string);
    let source = get_str(head, "source").unwrap_or_default();
    let origin = PathBuf::from(get_str(head, "origin").unwrap_or_default());
    let base = PathBuf::from(get_str(head, "base_dir").unwrap_or_default());
    let quick = head.get("quick").and_then(|q| q.as_bool()).unwrap_or(false);
    let overrides: Overrides = head
        .get("overrides")
        .and_then(|o| serde_json::from_value(o.clone()).ok())
        .ok_or_else(|| InputError::msg("shard file has no valid `overrides`").in_file(&shards[0].0))?;
    let loaded = LoadedExperiment::from_str(&source, &origin, &base)?.with_overrides(overrides)?;
    let prepared = Prepared::new(&loaded, quick)?;
    prepared.experiment.study.dispatch(&prepared, MergeTask { shards, out_dir })
}

/// Joins the shards' records and reports them with the first shard's plan.
struct MergeTask<'a> {
    shards: Vec<(PathBuf, serde_json::Value)>,
    out_dir: Option<&'a Path>,
}

impl StudyTask for MergeTask<'_> {
    type Output = (PathBuf, Vec<PathBuf>);
    fn with<S: Study>(self, prepared: &Prepared, params: &S::Params) -> Result<Self::Output> {
        merge_study::<S>(prepared, params, self.shards, self.out_dir)
    }
}

fn merge_study<S: Study>(
    prepared: &Prepared,
    params: &S::Params,
    shards: Vec<(PathBuf, serde_json::Value)>,
    out_dir: Option<&Path>,
) -> Result<(PathBuf, Vec<PathBuf>)> {
    let total = prepared.experiment.runs;
    let fp = fingerprint(&prepared.loaded.source, prepared.quick, &prepared.loaded.overrides);
    let mut parts: Vec<(usize, Vec<S::Run>, PathBuf)> = Vec::new();
    let mut plan: Option<(usize, S::Plan)> = None;
    let last_path = shards.last().map(|(p, _)| p.clone()).unwrap_or_default();
    for (path, v) in shards {
        // Before its plan and records are read as this study's: another study's would
        // otherwise be reported as a malformed file.
        if v.get("fingerprint").and_then(|f| f.as_str()) != Some(fp.as_str())
            || v.get("runs").and_then(|r| r.as_u64()) != Some(total as u64)
        {
            return Err(InputError::msg(
                "this shard belongs to a different experiment, seed or mode than the first one",
            )
            .in_file(&path)
            .into());
        }
        let f: ShardFile<S::Plan, S::Run> = serde_json::from_value(v)
            .map_err(|e| Error::Input(InputError::msg(format!("malformed shard file: {e}")).in_file(&path)))?;
        if !f.shard.is_valid() {
            return Err(InputError::msg(format!("shard {}/{} is not I/N with I < N", f.shard.index, f.shard.count))
                .in_file(&path)
                .into());
        }
        if f.records.len() != f.shard.runs(total).len() || f.first_run != f.shard.runs(total).start {
            return Err(InputError::msg("shard file is incomplete").in_file(&path).into());
        }
        // Every shard computed the plan of the same experiment, seed and mode (the fingerprint
        // checked); it is deterministic up to the wall times it records for timings.json and,
        // for the placement, the exact MILP run under a wall-clock limit (issue 12). Shard 0's
        // (the lowest index given) is used whatever the order, as an unsharded run has it.
        if plan.as_ref().is_none_or(|(index, _)| f.shard.index < *index) {
            plan = Some((f.shard.index, f.plan));
        }
        // A shard of more shards than runs holds none; it covers nothing.
        if !f.records.is_empty() {
            parts.push((f.first_run, f.records, path));
        }
    }
    let plan = plan.map(|(_, p)| p);
    let study = S::build(prepared, params, plan)?;
    parts.sort_by_key(|p| p.0);
    let mut records = Vec::with_capacity(total);
    let mut previous: Option<PathBuf> = None;
    for (first, recs, path) in parts {
        let covered = records.len();
        if first < covered {
            let other = previous.as_deref().unwrap_or(Path::new("?")).display().to_string();
            return Err(InputError::msg(format!(
                "its runs from {first} are also in shard file {other}: the shards do not cover the runs exactly once"
            ))
            .in_file(&path)
            .into());
        }
        if first > covered {
            return Err(InputError::msg(format!(
                "starts at run {first}, but runs {covered}..{first} are in no shard given; pass every shard directory"
            ))
            .in_file(&path)
            .into());
        }
        records.extend(recs);
        previous = Some(path);
    }
    if records.len() != total {
        let covered = records.len();
        return Err(InputError::msg(format!(
            "the shards given end at run {covered}, and runs {covered}..{total} are in none; pass every shard directory"
        ))
        .in_file(previous.unwrap_or(last_path))
        .into());
    }
    let out = out_dir.map(Path::to_path_buf).unwrap_or_else(|| default_out_dir(&prepared.experiment.name));
    output::remove_stale_temporaries(&out)?;
    let report = study.report(prepared, &records)?;
    let numerics = records.iter().map(S::numerics).sum();
    let files = write_report(prepared, &out, report, numerics)?;
    Ok((out, files))
}

/// `out/<name>`.
pub fn default_out_dir(name: &str) -> PathBuf {
    PathBuf::from("out").join(name)
}

/// Checks what the study will build beyond [`Prepared`] (the simulations, a tracking study's
/// cells) without running anything, and returns extra lines for `locus check`.
pub fn check_study(prepared: &Prepared) -> Result<Vec<String>> {
    prepared.experiment.study.check(prepared)
}

/// A line-per-item description of what `prepared` would run (for `locus check`).
pub fn describe(prepared: &Prepared) -> String {
    let e = &prepared.experiment;
    let mut s = String::new();
    use std::fmt::Write as _;
    let _ = writeln!(s, "experiment {} ({}): {}", e.name, e.study.name(), e.description);
    let _ = writeln!(
        s,
        "  world {} ({:.1} x {:.1} m, {} walls, {} obstacles, {} anchors)",
        prepared.world.name(),
        prepared.world.bounds().max[0] - prepared.world.bounds().min[0],
        prepared.world.bounds().max[1] - prepared.world.bounds().min[1],
        prepared.world.walls().len(),
        prepared.world.obstacles().len(),
        prepared.world.anchors().len()
    );
    let _ = writeln!(
        s,
        "  {} runs x {} s simulated, physics tick {} s, samples every {} s, seed {}{}",
        e.runs,
        fmt_f64(e.duration_s),
        fmt_f64(e.physics_tick_s),
        fmt_f64(e.log_period_s),
        e.seed,
        if prepared.quick { " (quick)" } else { "" }
    );
    for (r, c) in e.robots.iter().zip(prepared.robot_configs()) {
        let labels: Vec<String> = r.estimators.iter().map(|x| x.label()).collect();
        let _ = writeln!(
            s,
            "  robot {}: {} driving {}, start ({}, {}) m heading {} rad, estimators [{}], odometry every {} s",
            r.name,
            r.body.kind(),
            c.drive.kind(),
            fmt_f64(c.start.x_m),
            fmt_f64(c.start.y_m),
            fmt_f64((c.start.theta_rad * 1e4).round() / 1e4),
            labels.join(", "),
            fmt_f64(c.odometry_period_ns as f64 / 1e9)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    //! Resuming with a toy study: what is saved, what is computed again, what is refused.
    use super::*;
    use crate::output::Csv;
    use std::sync::Arc;

    /// A study whose runs can stop the batch, fail to round-trip, and whose prepare stage is
    /// counted.
    #[derive(Clone, Default)]
    struct Toy {
        /// Set by run `stop_at` (the batch's stop flag).
        stop: Arc<AtomicBool>,
        stop_at: Option<usize>,
        /// Plans computed (not taken from a checkpoint).
        prepared: Arc<AtomicUsize>,
        /// Runs computed.
        computed: Arc<Mutex<Vec<usize>>>,
        /// Runs whose record holds a NaN (which JSON cannot keep).
        nan_at: Option<usize>,
        plan: u64,
    }

    #[derive(Serialize, Deserialize)]
    struct ToyRun {
        run: usize,
        value: f64,
    }

    impl Study for Toy {
        type Params = Toy;
        type Plan = u64;
        type Run = ToyRun;
        fn build(_: &Prepared, params: &Toy, plan: Option<u64>) -> Result<Self> {
            let plan = plan.unwrap_or_else(|| {
                params.prepared.fetch_add(1, Ordering::SeqCst);
                // Stands for a prepare stage that may not give the same answer twice.
                1000 + params.prepared.load(Ordering::SeqCst) as u64
            });
            Ok(Toy { plan, ..params.clone() })
        }
        fn plan(&self) -> &u64 {
            &self.plan
        }
        fn run(&self, _: &Prepared, run: usize, _: usize, _: &mut dyn Sink) -> Result<ToyRun> {
            self.computed.lock().unwrap().push(run);
            if self.stop_at == Some(run) {
                self.stop.store(true, Ordering::SeqCst);
            }
            let value = if self.nan_at == Some(run) { f64::NAN } else { (run as f64).sqrt() / 3.0 };
            Ok(ToyRun { run, value })
        }
        fn numerics(_: &ToyRun) -> Numerics {
            Numerics::default()
        }
        fn report(&self, _: &Prepared, runs: &[ToyRun]) -> Result<Report> {
            let mut csv = Csv::new(&["run", "value"]);
            for r in runs {
                csv.row(&[r.run.to_string(), fmt_f64(r.value)]);
            }
            Ok(Report {
                metrics: serde_json::json!({ "plan": self.plan }),
                runs_csv: csv,
                plots: Vec::new(),
                files: Vec::new(),
            })
        }
    }

    fn prepared() -> Prepared {
        let (_, source) = crate::shipped::find("quickstart").unwrap();
        let loaded =
            LoadedExperiment::from_str(source, Path::new("experiments/quickstart.ron"), Path::new("experiments"))
                .unwrap()
                .with_overrides(Overrides { runs: Some(12), ..Overrides::default() })
                .unwrap();
        Prepared::new(&loaded, true).unwrap()
    }

    fn batch(toy: &Toy, out: &Path, resume: Resume, build: &str) -> Result<Outcome> {
        let opts = BatchOptions {
            threads: 1,
            shard: None,
            trace: false,
            tum: false,
            run0_sink: None,
            progress: None,
            resume,
            stop: Some(&toy.stop),
            build_id: build,
            notice: None,
        };
        RunTask { out_dir: out, opts }.with::<Toy>(&prepared(), toy)
    }

    fn outputs(out: &Path) -> (Vec<u8>, Vec<u8>) {
        (std::fs::read(out.join("summary.json")).unwrap(), std::fs::read(out.join("runs.csv")).unwrap())
    }

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("locus-batch-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_stopped_batch_resumes_with_its_plan_and_only_the_missing_runs() {
        let (whole, parts) = (temp("whole"), temp("parts"));
        batch(&Toy::default(), &whole, Resume::Auto, "b1").unwrap();
        assert!(!whole.join(CHECKPOINT_FILE).exists(), "removed once the outputs are written");

        let toy = Toy { stop_at: Some(4), ..Toy::default() };
        let e = batch(&toy, &parts, Resume::Auto, "b1").expect_err("stopped");
        assert!(
            matches!(&e, Error::Interrupted { done: 5, total: 12, checkpoint: Some(_) }),
            "one thread: runs 0..=4 finished, got {e}"
        );
        assert_eq!(e.exit_code(), 130);
        // The second attempt neither prepares again nor recomputes a saved run.
        let again = Toy { prepared: toy.prepared.clone(), ..Toy::default() };
        batch(&again, &parts, Resume::Require, "b1").unwrap();
        assert_eq!(toy.prepared.load(Ordering::SeqCst), 1, "the plan came from the checkpoint");
        assert_eq!(*again.computed.lock().unwrap(), (5..12).collect::<Vec<_>>());
        assert_eq!(outputs(&whole), outputs(&parts));
        assert!(!parts.join(CHECKPOINT_FILE).exists());
        for d in [whole, parts] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }

    #[test]
    fn a_record_that_does_not_read_back_is_computed_again() {
        let (whole, parts) = (temp("nan-whole"), temp("nan-parts"));
        let nan = Toy { nan_at: Some(2), ..Toy::default() };
        batch(&nan, &whole, Resume::Auto, "b1").unwrap();
        let toy = Toy { nan_at: Some(2), stop_at: Some(6), ..Toy::default() };
        batch(&toy, &parts, Resume::Auto, "b1").expect_err("stopped");
        let again = Toy { nan_at: Some(2), ..Toy::default() };
        batch(&again, &parts, Resume::Auto, "b1").unwrap();
        let mut recomputed = vec![2];
        recomputed.extend(7..12);
        assert_eq!(*again.computed.lock().unwrap(), recomputed, "run 2's NaN was not saved as null");
        assert_eq!(outputs(&whole), outputs(&parts));
        assert!(String::from_utf8(outputs(&parts).1).unwrap().contains("2,NaN"));
        for d in [whole, parts] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }

    #[test]
    fn another_build_or_a_missing_checkpoint_is_refused_and_fresh_starts_over() {
        let out = temp("refused");
        let e = batch(&Toy::default(), &out, Resume::Require, "b1").expect_err("nothing to resume");
        assert_eq!(e.exit_code(), 2, "{e}");
        assert!(e.to_string().contains("nothing to resume"), "{e}");

        let toy = Toy { stop_at: Some(1), ..Toy::default() };
        batch(&toy, &out, Resume::Auto, "b1").expect_err("stopped");
        let before = std::fs::read(out.join(CHECKPOINT_FILE)).unwrap();
        for resume in [Resume::Auto, Resume::Require] {
            let e = batch(&Toy::default(), &out, resume, "b2").expect_err("another build");
            assert_eq!(e.exit_code(), 2, "{e}");
            assert!(e.to_string().contains("another locus build (b1; this is b2)"), "{e}");
            assert!(e.to_string().contains("--fresh"), "{e}");
        }
        assert_eq!(std::fs::read(out.join(CHECKPOINT_FILE)).unwrap(), before, "a refused checkpoint is kept");
        let fresh = Toy::default();
        batch(&fresh, &out, Resume::Fresh, "b2").unwrap();
        assert_eq!(fresh.computed.lock().unwrap().len(), 12, "--fresh computes every run");
        std::fs::remove_dir_all(out).unwrap();
    }
}
