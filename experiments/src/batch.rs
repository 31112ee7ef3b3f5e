//! Monte Carlo batches: parallel runs, shards, merging, and writing the outputs.

use crate::error::{Error, InputError, Result};
use crate::output::{self, fmt_f64};
use crate::schema::{LoadedExperiment, Overrides};
use crate::setup::Prepared;
use crate::studies::{Report, Study, StudyTask};
use crate::traces::TraceSink;
use locus_engine::{NullSink, Sink};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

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
    /// Called after every finished run with the number done so far.
    pub progress: Option<&'a (dyn Fn(usize) + Sync)>,
}

/// What a batch produced.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Files written, relative to the output directory.
    pub files: Vec<PathBuf>,
    /// The runs computed.
    pub runs: std::ops::Range<usize>,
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

// 2: shard files carry the study's plan. 3: and end with a checksum.
const SHARD_FORMAT: &str = "locus-shard-3";
/// Name of the shard file inside a shard's output directory.
pub const SHARD_FILE: &str = "shard.json";

/// A stable fingerprint of the experiment text and mode, so shards of different experiments
/// (or of a quick and a full run) are never merged.
fn fingerprint(source: &str, quick: bool, overrides: &Overrides) -> String {
    let extra = format!("{quick}{overrides:?}");
    format!("{:016x}", fnv1a(source.bytes().chain(extra.bytes())))
}

/// FNV-1a 64: stable across platforms and Rust versions.
fn fnv1a(bytes: impl IntoIterator<Item = u8>) -> u64 {
    bytes.into_iter().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// A shard file ends with its checksum, `,"checksum":"<16 hex digits>"}`: the FNV-1a 64 of
/// the text before it with its closing brace, that is of the file as it was before sealing.
/// It tells a truncated, damaged or edited file from a whole one; the records and plan of a
/// file that passes are the ones the run computed, so `merge` may trust their shapes.
const CHECKSUM_KEY: &[u8] = b",\"checksum\":\"";

/// `json` (a JSON object) with its checksum as the last member.
fn seal(mut json: Vec<u8>) -> Vec<u8> {
    let sum = format!("{:016x}", fnv1a(json.iter().copied()));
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
        == Some(fnv1a(body.iter().copied().chain([b'}'])))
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
        let study = S::build(prepared, params, None)?;
        run_study(&study, prepared, self.out_dir, self.opts)
    }
}

fn run_study<S: Study>(study: &S, prepared: &Prepared, out_dir: &Path, mut opts: BatchOptions<'_>) -> Result<Outcome> {
    output::remove_stale_temporaries(out_dir)?;
    let total = prepared.experiment.runs;
    let range = opts.shard.map(|s| s.runs(total)).unwrap_or(0..total);
    let records = compute(study, prepared, range.clone(), out_dir, &mut opts)?;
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
        files.extend(write_report(prepared, out_dir, report)?);
    }
    if opts.trace || opts.tum {
        files.push(PathBuf::from("traces"));
    }
    Ok(Outcome { files, runs: range })
}

/// Runs `range` on `opts.threads` workers; records come back in run order whatever the
/// thread count.
fn compute<S: Study>(
    study: &S,
    prepared: &Prepared,
    range: std::ops::Range<usize>,
    out_dir: &Path,
    opts: &mut BatchOptions<'_>,
) -> Result<Vec<S::Run>> {
    let n = range.len();
    let slots: Vec<Mutex<Option<Result<S::Run>>>> = (0..n).map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let failed = std::sync::atomic::AtomicBool::new(false);
    let (trace, tum, progress) = (opts.trace, opts.tum, opts.progress);
    let one = |run: usize, extra: Option<&mut dyn Sink>| -> Result<S::Run> {
        let mut traces = TraceSink::new(trace, tum);
        let mut null = NullSink;
        let extra: &mut dyn Sink = extra.unwrap_or(&mut null);
        let record = {
            let mut tee = locus_engine::Tee::new(vec![&mut traces, extra]);
            // Runs are the unit of parallelism; within a run the engine stays single-threaded.
            study.run(prepared, run, 1, &mut tee)?
        };
        traces.write(out_dir, run)?;
        Ok(record)
    };
    let worker = || {
        loop {
            if failed.load(Ordering::Relaxed) {
                break;
            }
            let k = next.fetch_add(1, Ordering::Relaxed);
            if k >= n {
                break;
            }
            let run = range.start + k;
            if run == 0 {
                // Run 0 belongs to the calling thread (it owns the run-0 sink).
                continue;
            }
            let r = one(run, None);
            if r.is_err() {
                failed.store(true, Ordering::Relaxed);
            }
            *slots[k].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            if let Some(p) = progress {
                p(d);
            }
        }
    };
    let run0_here = range.contains(&0);
    let run0_sink = opts.run0_sink.take();
    std::thread::scope(|s| {
        let worker_ref = &worker;
        let handles: Vec<_> = (1..opts.threads.min(n.max(1))).map(|_| s.spawn(worker_ref)).collect();
        if run0_here {
            let r = one(0, run0_sink);
            if r.is_err() {
                failed.store(true, Ordering::Relaxed);
            }
            *slots[0].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            if let Some(p) = progress {
                p(d);
            }
        }
        worker();
        for h in handles {
            // A panicking worker is a bug; surface it rather than hide a missing run.
            h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
        }
    });
    let mut out = Vec::with_capacity(n);
    for (k, slot) in slots.into_iter().enumerate() {
        match slot.into_inner().unwrap_or_else(|e| e.into_inner()) {
            Some(Ok(r)) => out.push(r),
            Some(Err(e)) => return Err(e),
            None => {
                return Err(Error::Run(format!("run {} was not computed (an earlier run failed)", range.start + k)));
            }
        }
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
    metrics: serde_json::Value,
}

fn write_report(prepared: &Prepared, out_dir: &Path, report: Report) -> Result<Vec<PathBuf>> {
    let e = &prepared.experiment;
    let summary = Summary {
        experiment: &e.name,
        seed: e.seed,
        runs: e.runs,
        study: e.study.name(),
        quick: prepared.quick,
        metrics: report.metrics,
    };
    let mut text =
        serde_json::to_string_pretty(&summary).map_err(|e| Error::Run(format!("serialising summary: {e}")))?;
    text.push('\n');
    let mut files = Vec::new();
    output::write_atomic(&out_dir.join("summary.json"), text.as_bytes())?;
    files.push(PathBuf::from("summary.json"));
    output::write_atomic(&out_dir.join("runs.csv"), report.runs_csv.as_str().as_bytes())?;
    files.push(PathBuf::from("runs.csv"));
    for (name, svg) in report.plots {
        let rel = PathBuf::from("plots").join(name);
        output::write_atomic(&out_dir.join(&rel), svg.as_bytes())?;
        files.push(rel);
    }
    for (name, contents) in report.files {
        output::write_atomic(&out_dir.join(&name), &contents)?;
        files.push(PathBuf::from(name));
    }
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
    let files = write_report(prepared, &out, report)?;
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
