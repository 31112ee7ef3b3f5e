//! `locus`: run, check, list and merge experiments, and print the experiment file reference.
//! The CLI only parses arguments, calls into `locus-experiments` and maps errors to exit codes
//! (0 ok, 2 bad input, 1 failure while running, 130/143 stopped by SIGINT/SIGTERM with the
//! finished runs checkpointed).

#[cfg(feature = "rerun")]
mod rerun_sink;

#[cfg(feature = "rerun")]
use anyhow::Context as _;
use clap::{Parser, Subcommand};
use locus_experiments::batch::{self, BatchOptions, Resume, Shard};
use locus_experiments::schema::{LoadedExperiment, Overrides};
use locus_experiments::setup::Prepared;
use locus_experiments::{Error, InputError, checkpoint, mapio, reference, shipped};
use locus_worlds::rosmap::{RosMapOptions, UnknownCells};
use std::io::IsTerminal as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

#[derive(Parser)]
#[command(
    name = "locus",
    version,
    about = "Discrete-event simulator for uncertainty-aware localization of many robots in 2D worlds"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run an experiment (a RON file, or the name of a shipped experiment).
    #[command(after_help = RUN_AFTER_HELP)]
    Run(RunArgs),
    /// Validate an experiment and print what would run.
    Check {
        /// The experiment file (or shipped name).
        file: String,
        /// Check the `--quick` variant.
        #[arg(long)]
        quick: bool,
        /// The dataset directory, as for `run --data`.
        #[arg(long, value_name = "DIR")]
        data: Option<PathBuf>,
    },
    /// List the shipped experiments.
    List,
    /// Print the experiment file reference: every field with its type, unit, default and meaning.
    Schema {
        /// A section (`robot`, `study.tracking`) or a prefix of sections (`study`); all when absent.
        section: Option<String>,
        /// Print markdown instead (all of it is the text of docs/experiments.md).
        #[arg(long)]
        markdown: bool,
    },
    /// Occupancy maps: export any world to the ROS map_server format, or inspect such a map.
    #[command(subcommand)]
    Map(MapCommand),
    /// Merge the outputs of `run --shard I/N` into the unsharded result.
    Merge {
        /// Shard output directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output directory (default `out/<name>`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum MapCommand {
    /// Rasterise a world to a map_server map (a YAML file and a PGM image beside it), e.g. for
    /// Nav2, Stage or Flatland.
    Export {
        /// A built-in world (`floor`), a RON map file, an EWAP dataset directory or a
        /// map_server `.yaml` (`$LOCUS_DATA/...` is the datasets root).
        world: String,
        /// The YAML file to write; the image goes beside it as `<stem>.pgm`.
        #[arg(long, value_name = "FILE.yaml")]
        out: PathBuf,
        /// Cell size in metres.
        #[arg(long, default_value_t = 0.05, allow_negative_numbers = true)]
        resolution: f64,
    },
    /// Load a map_server map as `world: RosMap(...)` would and say what it became.
    Info {
        /// The map's YAML file.
        map: PathBuf,
        /// Read unknown cells as free floor instead of obstacles.
        #[arg(long)]
        unknown_free: bool,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// The experiment file (or shipped name, e.g. `quickstart`).
    file: String,
    /// Output directory (default `out/<name>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override the experiment seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the number of Monte Carlo runs.
    #[arg(long)]
    runs: Option<usize>,
    /// The dataset directory of an experiment on a recorded dataset (`world: Ewap(...)`),
    /// instead of the one written in the file (e.g. the EWAP `seq_eth` directory).
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// A run of seconds: the experiment's `quick` overrides (fewer runs, shorter).
    #[arg(long)]
    quick: bool,
    /// Write a Rerun recording of run 0 to this .rrd file.
    #[arg(long, value_name = "PATH")]
    rrd: Option<PathBuf>,
    /// Stream run 0 live to a Rerun viewer (connects to a running one or spawns one).
    #[arg(long)]
    rerun: bool,
    /// Write per-step CSV traces under `traces/`.
    #[arg(long)]
    trace: bool,
    /// Write TUM trajectory files under `traces/` (for evo and similar tools).
    #[arg(long)]
    tum: bool,
    /// Run only shard I of N (0-based) of the Monte Carlo runs; join with `locus merge`.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Require a checkpoint to resume (fail if the output directory holds none). Without
    /// either flag a run resumes the checkpoint of the same batch by itself.
    #[arg(long, conflicts_with = "fresh")]
    resume: bool,
    /// Discard the output directory's checkpoint (of an interrupted run) and start over.
    #[arg(long)]
    fresh: bool,
}

/// How `locus run` treats an output directory holding a checkpoint, for `--help`.
const RUN_AFTER_HELP: &str = "\
Resuming: every finished Monte Carlo run is saved in OUT/checkpoint.locus as it completes. A run
stopped at any moment (Ctrl-C, SIGTERM, SIGKILL, power loss) continues where it stopped when the
same command is run again, and writes the same bytes as an uninterrupted run. A checkpoint of
another batch (other experiment or world file, seed, runs, --quick, shard, --data, --trace/--tum,
or locus build) is refused (exit 2); --fresh discards it. The checkpoint is removed once the outputs are written.

Ctrl-C or SIGTERM stops after the runs in flight (a second one stops at once; the checkpoint
stays valid). Exit codes: 0 done, 1 failure while running, 2 bad input or a refused checkpoint,
130 stopped by SIGINT, 143 stopped by SIGTERM.";

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // clap prints help/version to stdout (exit 0) and usage errors to stderr (exit 2).
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    match dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let mut code = e.downcast_ref::<Error>().map(Error::exit_code).unwrap_or(1);
            if let Some(Error::Interrupted { checkpoint, .. }) = e.downcast_ref::<Error>() {
                // 128 + the signal, as a shell reports a process the signal ended.
                code = 128 + STOP_SIGNAL.load(Ordering::Relaxed).max(2);
                eprintln!("{e:#}");
                if checkpoint.is_some() {
                    eprintln!("to resume, run the same command again (add --fresh to start over instead)");
                }
                return ExitCode::from(code as u8);
            }
            eprintln!("error: {e:#}");
            ExitCode::from(code as u8)
        }
    }
}

/// Set by the first SIGINT or SIGTERM: the batch starts no new run.
static STOP: AtomicBool = AtomicBool::new(false);
/// The signal that set [`STOP`] (2 for SIGINT, 15 for SIGTERM).
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

/// On the first SIGINT or SIGTERM, asks the batch to stop after the runs in flight; on a
/// second, exits at once (the checkpoint is valid at any instant: a record torn by the exit is
/// discarded on resume).
#[cfg(unix)]
fn handle_stop_signals() -> anyhow::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])?;
    std::thread::spawn(move || {
        for signal in signals.forever() {
            STOP_SIGNAL.store(signal, Ordering::SeqCst);
            if STOP.swap(true, Ordering::SeqCst) {
                std::process::exit(128 + signal);
            }
            let name = if signal == SIGINT { "SIGINT" } else { "SIGTERM" };
            eprintln!("\n{name}: stopping after the runs in flight (again to stop at once)");
        }
    });
    Ok(())
}

#[cfg(not(unix))]
fn handle_stop_signals() -> anyhow::Result<()> {
    Ok(())
}

/// Identifies this build of locus for checkpoints: the version and a hash of the executable's
/// bytes, so a rebuilt binary (which may compute other records) never resumes a checkpoint of
/// the old one, while copies of one binary (cluster nodes) share checkpoints.
fn build_id() -> String {
    let version = env!("CARGO_PKG_VERSION");
    let bytes = std::env::current_exe().and_then(std::fs::read);
    match bytes {
        Ok(b) => {
            // FNV-1a over 8-byte words: a 20 MB executable hashes in a few milliseconds.
            let h = checkpoint::fnv1a64_words(checkpoint::FNV_START, &b);
            format!("{version}-{h:016x}-{}", b.len())
        }
        // Unreadable: a build id no other process has, so no checkpoint is ever mixed in.
        Err(_) => format!("{version}-unreadable-{}", std::process::id()),
    }
}

fn dispatch(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run(args) => run(args),
        Command::Check { file, quick, data } => {
            let loaded = load(&file, None, None, data)?;
            if let Some(d) = loaded.experiment.dataset() {
                let dir = loaded.overrides.data.clone().unwrap_or_else(|| loaded.resolve_data(d));
                println!("needs dataset {d}: looking in {}", dir.display());
            }
            let prepared = Prepared::new(&loaded, quick).map_err(Error::from)?;
            print!("{}", batch::describe(&prepared));
            for line in batch::check_study(&prepared)? {
                println!("{line}");
            }
            println!("ok: {} is valid", loaded.origin.display());
            Ok(())
        }
        Command::List => {
            // One column as wide as the longest file name.
            let width = shipped::SHIPPED.iter().map(|(f, _)| "experiments/".len() + f.len()).max().unwrap_or(24);
            for (file, source) in shipped::SHIPPED {
                let origin = Path::new("experiments").join(file);
                let shown = origin.display().to_string();
                match LoadedExperiment::from_str(source, &origin, Path::new("experiments")) {
                    Ok(l) => {
                        let needs = match l.experiment.dataset() {
                            Some(d) => format!(" [needs dataset {d}; --data DIR or LOCUS_DATA]"),
                            None => String::new(),
                        };
                        println!(
                            "{shown:<width$} {:<12} {}{needs}",
                            l.experiment.study.name(),
                            l.experiment.description
                        )
                    }
                    Err(e) => println!("{shown:<width$} (invalid: {e})"),
                }
            }
            Ok(())
        }
        Command::Schema { section, markdown } => {
            let sections = reference::select(section.as_deref()).map_err(Error::from)?;
            let out = match (markdown, section) {
                (true, None) => reference::markdown_document(),
                (true, Some(_)) => reference::markdown(&sections),
                (false, _) => reference::text(&sections),
            };
            print!("{out}");
            Ok(())
        }
        Command::Map(MapCommand::Export { world, out, resolution }) => {
            let world = mapio::resolve_world(&world, &Default::default()).map_err(Error::from)?;
            let files = mapio::export(&world, resolution, &out)?;
            let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
            println!("wrote {}", names.join(", "));
            Ok(())
        }
        Command::Map(MapCommand::Info { map, unknown_free }) => {
            let unknown = if unknown_free { UnknownCells::Free } else { UnknownCells::Obstacle };
            for line in mapio::info(&map, &RosMapOptions { unknown })? {
                println!("{line}");
            }
            Ok(())
        }
        Command::Merge { dirs, out } => {
            let (out, files) = batch::merge(&dirs, out.as_deref())?;
            report_files(&out, &files);
            Ok(())
        }
    }
}

/// Loads an experiment file, or a shipped experiment by name when no such file exists.
fn load(file: &str, seed: Option<u64>, runs: Option<usize>, data: Option<PathBuf>) -> anyhow::Result<LoadedExperiment> {
    let path = Path::new(file);
    // A shipped name wins over a directory of that name (e.g. an output directory).
    let shipped = if path.is_file() || file.contains(std::path::MAIN_SEPARATOR) { None } else { shipped::find(file) };
    let loaded = match shipped {
        Some((name, source)) => {
            let origin = Path::new("experiments").join(name);
            LoadedExperiment::from_str(source, &origin, Path::new("experiments")).map_err(Error::from)?
        }
        None if !path.exists() => {
            return Err(Error::from(
                InputError::msg("no such file, and not the name of a shipped experiment (see `locus list`)")
                    .in_file(path),
            )
            .into());
        }
        None if path.is_dir() => {
            return Err(
                Error::from(InputError::msg("is a directory, not an experiment file (.ron)").in_file(path)).into()
            );
        }
        None => LoadedExperiment::from_file(path).map_err(Error::from)?,
    };
    // A relative --data is relative to the working directory, like every other CLI path.
    let data = data.map(|d| std::fs::canonicalize(&d).unwrap_or(d));
    let loaded = loaded.with_overrides(Overrides { seed, runs, data }).map_err(Error::from)?;
    Ok(loaded)
}

fn run(args: RunArgs) -> anyhow::Result<()> {
    let threads = match args.threads {
        Some(0) => return Err(Error::from(InputError::field("--threads", "must be at least 1")).into()),
        Some(t) => t,
        None => std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
    };
    let shard = args.shard.as_deref().map(Shard::parse).transpose().map_err(Error::from)?;
    handle_stop_signals()?;
    // Reading the executable takes milliseconds: overlap it with loading the experiment.
    let build = std::thread::spawn(build_id);
    if args.rerun && args.rrd.is_some() {
        return Err(Error::from(InputError::msg("use either --rrd PATH or --rerun, not both")).into());
    }
    let loaded = load(&args.file, args.seed, args.runs, args.data.clone())?;
    let prepared = Prepared::new(&loaded, args.quick).map_err(Error::from)?;
    let out = args.out.clone().unwrap_or_else(|| batch::default_out_dir(&prepared.experiment.name));

    #[cfg(feature = "rerun")]
    let rerun = match (&args.rrd, args.rerun) {
        (Some(p), _) => {
            Some(rerun_sink::RerunSink::to_file(p).with_context(|| format!("cannot record to {}", p.display()))?)
        }
        (None, true) => Some(rerun_sink::RerunSink::spawn_or_connect()?),
        _ => None,
    };
    // The recording plots the probability of the guarantee the study scores.
    #[cfg(feature = "rerun")]
    let mut rerun = rerun.map(|sink| sink.with_guarantee_radius(prepared.experiment.study.guarantee_radius_m()));
    #[cfg(not(feature = "rerun"))]
    if args.rrd.is_some() || args.rerun {
        return Err(Error::from(InputError::msg(
            "this locus was built without the `rerun` feature; rebuild with default features for --rrd/--rerun",
        ))
        .into());
    }

    let total = shard.map(|s| s.runs(prepared.experiment.runs).len()).unwrap_or(prepared.experiment.runs);
    let bar = if std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(total as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} runs, {elapsed} elapsed, ETA {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        b.set_message(prepared.experiment.name.clone());
        Some(b)
    } else {
        None
    };
    let progress = |done: usize| {
        if let Some(b) = &bar {
            b.set_position(done as u64);
        }
    };
    let notice = |m: &str| match &bar {
        Some(b) => b.println(format!("note: {m}")),
        None => eprintln!("note: {m}"),
    };
    let build =
        build.join().unwrap_or_else(|_| format!("{}-unknown-{}", env!("CARGO_PKG_VERSION"), std::process::id()));
    let opts = BatchOptions {
        threads,
        shard,
        trace: args.trace,
        tum: args.tum,
        #[cfg(feature = "rerun")]
        run0_sink: rerun.as_mut().map(|r| r as &mut dyn locus_engine::Sink),
        #[cfg(not(feature = "rerun"))]
        run0_sink: None,
        progress: Some(&progress),
        resume: match (args.resume, args.fresh) {
            (true, _) => Resume::Require,
            (_, true) => Resume::Fresh,
            _ => Resume::Auto,
        },
        stop: Some(&STOP),
        build_id: &build,
        notice: Some(&notice),
    };
    let outcome = batch::run(&prepared, &out, opts);
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let outcome = outcome?;
    #[cfg(feature = "rerun")]
    if let Some(r) = rerun {
        r.finish().context("finishing the Rerun recording")?;
        if let Some(p) = &args.rrd {
            println!("recording of run 0: {}", p.display());
        }
    }
    report_files(&out, &outcome.files);
    let n = outcome.numerics;
    if n.covariance_repairs > 0 || n.rejected_estimator_steps > 0 {
        // Not an error (the run finished), but its estimates met their numerical limits.
        eprintln!(
            "note: the estimators repaired {} covariance(s) that were not positive definite and skipped {} step(s) \
             they could not compute (summary.json: covariance_repairs, rejected_estimator_steps)",
            n.covariance_repairs, n.rejected_estimator_steps
        );
    }
    Ok(())
}

fn report_files(out: &Path, files: &[PathBuf]) {
    let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    println!("wrote {}: {}", out.display(), names.join(", "));
}
