//! Turning a validated experiment into engine configurations: world, datasets, robots.

use crate::error::{Error, InputError};
use crate::schema::{AccessSpec, Experiment, LoadedExperiment, RadioSpec, WorldSource};
use locus_engine::{Access, EngineError, RadioConfig, RobotConfig, SimConfig, Simulation};
use locus_robots::kinematics::Body;
use locus_worlds::paths::RecordedPath;
use locus_worlds::{Pose, World};
use nalgebra::Matrix3;
use std::sync::Arc;

/// An experiment ready to run: the world is loaded and every robot's drive is built.
#[derive(Clone)]
pub struct Prepared {
    /// The experiment as it will run (after `--quick` overrides).
    pub experiment: Experiment,
    /// The file it came from.
    pub loaded: LoadedExperiment,
    /// True in `--quick` mode.
    pub quick: bool,
    /// The world, shared by every run.
    pub world: Arc<World>,
    /// Recorded paths of the world's dataset (EWAP worlds only).
    pub recorded: Vec<RecordedPath>,
    robots: Vec<RobotConfig>,
    /// The run-wide engine settings (seed, run index and threads are set per run).
    base_config: SimConfig,
}

/// An error and its causes, `a: b: c` (the OS reason of an I/O error is a cause).
pub(crate) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let m = c.to_string();
        if !s.contains(&m) {
            s.push_str(": ");
            s.push_str(&m);
        }
        cur = c.source();
    }
    s
}

/// The map_server map at `path`: its YAML file, or a directory holding exactly one (as a map
/// saver leaves it), so that `--data` can name either.
fn load_ros_map(path: &std::path::Path, options: &locus_worlds::rosmap::RosMapOptions) -> Result<World, InputError> {
    let hint = || crate::data::how_to_point_at("the map");
    let yaml = if path.is_dir() {
        let mut found: Vec<_> = std::fs::read_dir(path)
            .map_err(|e| InputError::field("world", format!("cannot read `{}`: {e} ({})", path.display(), hint())))?
            .filter_map(|entry| entry.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "yaml" || x == "yml"))
            .collect();
        found.sort();
        match found.len() {
            1 => found.remove(0),
            n => {
                return Err(InputError::field(
                    "world",
                    format!("`{}` holds {n} YAML files; name the map's YAML file itself", path.display()),
                ));
            }
        }
    } else {
        path.to_path_buf()
    };
    let map = locus_worlds::rosmap::load(&yaml, options).map_err(|e| {
        let missing = matches!(&e, locus_worlds::WorldError::Io { path, .. } if path == &yaml) && !yaml.exists();
        let msg = error_chain(&e);
        InputError::field("world", if missing { format!("{msg} ({})", hint()) } else { msg })
    })?;
    World::from_map(map.map).map_err(|e| InputError::field("world", error_chain(&e)))
}

/// `world` with the experiment's `anchors` added, validated by the world's own checks (inside
/// the bounds, not inside a solid, names used once); errors about an added anchor point at its
/// entry of `anchors`.
fn with_anchors(world: World, anchors: &[locus_worlds::Anchor]) -> Result<World, InputError> {
    if anchors.is_empty() {
        return Ok(world);
    }
    let own = world.anchors().len();
    let mut map = world.map().clone();
    map.anchors.extend(anchors.iter().cloned());
    World::from_map(map).map_err(|e| match e {
        locus_worlds::WorldError::Invalid { field, message, .. } => {
            let added = field
                .strip_prefix("anchors[")
                .and_then(|rest| rest.split_once(']'))
                .and_then(|(k, tail)| Some((k.parse::<usize>().ok()?.checked_sub(own)?, tail)));
            match added {
                Some((k, tail)) => InputError::field(format!("anchors[{k}]{tail}"), message),
                None => InputError::field("world", format!("{field}: {message}")),
            }
        }
        other => InputError::field("anchors", other.to_string()),
    })
}

fn secs_to_ns(field: &str, s: f64) -> Result<u64, InputError> {
    locus_engine::SimTime::from_secs_f64(s)
        .map(|t| t.as_nanos())
        .filter(|ns| *ns > 0)
        .ok_or_else(|| InputError::field(field, format!("must be a positive duration of at least 1 ns, got {s} s")))
}

impl Prepared {
    /// Loads the world and builds the robots. Errors are located in the experiment source.
    pub fn new(loaded: &LoadedExperiment, quick: bool) -> Result<Self, InputError> {
        Self::build(loaded, quick).map_err(|e| loaded.locate(e))
    }

    fn build(loaded: &LoadedExperiment, quick: bool) -> Result<Self, InputError> {
        let experiment = loaded.effective(quick);
        let (world, recorded) = match &experiment.world {
            WorldSource::Builtin(name) => {
                (World::builtin(name).map_err(|e| InputError::field("world", e.to_string()))?, Vec::new())
            }
            WorldSource::File(p) => {
                let path = loaded.resolve(p);
                (World::from_file(&path).map_err(|e| InputError::field("world", error_chain(&e)))?, Vec::new())
            }
            WorldSource::Ewap(dir) => {
                let path = loaded.resolve_data(dir);
                let ds = locus_worlds::ewap::load(&path).map_err(|e| {
                    InputError::field("world", format!("{e} ({})", crate::data::how_to_point_at("the EWAP dataset")))
                })?;
                (ds.world, ds.paths)
            }
            WorldSource::RosMap(p) => {
                let options = experiment.ros_map.clone().unwrap_or_default().options();
                (load_ros_map(&loaded.resolve_data(p), &options)?, Vec::new())
            }
        };
        let world = Arc::new(with_anchors(world, &experiment.anchors)?);
        let mut robots = Vec::with_capacity(experiment.robots.len());
        for (i, r) in experiment.robots.iter().enumerate() {
            let f = |s: &str| format!("robots[{i}].{s}");
            // Planned within the body's turn limits now (the engine plans it again, to the
            // same result), so that a drive the body cannot take is a located input error.
            let drive_for = |start: &Pose| {
                r.drive
                    .build(start, &recorded)
                    .and_then(|mut d| d.plan_within(&r.body.turn_limits()).map(|()| d))
                    .map_err(|e| InputError::field(f("drive"), e.to_string()))
            };
            let (start, drive) = if r.drive.starts_on_path() {
                let drive = drive_for(&Pose::default())?;
                (r.start.unwrap_or_else(|| drive.start_pose()), drive)
            } else {
                // Validation guarantees a start for every other drive.
                let start = r.start.ok_or_else(|| InputError::field(f("start"), "is required"))?;
                (start, drive_for(&start)?)
            };
            let radius = r.body.radius_m();
            if !world.is_free(start.position(), radius) {
                return Err(InputError::field(
                    f("start"),
                    format!(
                        "robot '{}' starts at ({}, {}) m where its {radius:.2} m body overlaps a wall, an obstacle or the world bounds of '{}'",
                        r.name,
                        start.x_m,
                        start.y_m,
                        world.name()
                    ),
                ));
            }
            let odometry_hz = match (&r.odometry_rate_hz, &r.body) {
                (Some(hz), _) => *hz,
                (None, Body::FriWalk(fw)) => 1.0 / fw.odometry_period_s,
                (None, Body::Unicycle(_)) => 100.0,
            };
            let s = r.initial_sigma;
            robots.push(RobotConfig {
                name: r.name.clone(),
                body: r.body.clone(),
                start,
                drive,
                estimators: r.estimators.clone(),
                initial_covariance: Matrix3::from_diagonal(&nalgebra::Vector3::new(
                    s.x_m * s.x_m,
                    s.y_m * s.y_m,
                    s.theta_rad * s.theta_rad,
                )),
                odometry_period_ns: secs_to_ns(&f("odometry_rate_hz"), 1.0 / odometry_hz)?,
                control_period_ns: secs_to_ns(&f("control_rate_hz"), 1.0 / r.control_rate_hz)?,
                noise_entity: None,
                sensors: Default::default(),
            });
        }
        for (i, a) in robots.iter().enumerate() {
            for b in &robots[..i] {
                let d = ((a.start.x_m - b.start.x_m).powi(2) + (a.start.y_m - b.start.y_m).powi(2)).sqrt();
                if d < a.body.radius_m() + b.body.radius_m() {
                    return Err(InputError::field(
                        format!("robots[{i}].start"),
                        format!("robot '{}' starts overlapping robot '{}'", a.name, b.name),
                    ));
                }
            }
        }
        if let Some(spec) = &experiment.radio {
            radio_config(spec, &world, robots.len())?;
        }
        let log_ns = secs_to_ns("log_period_s", experiment.log_period_s)?;
        if experiment.study.compares_estimates_at_log_samples() {
            for (i, r) in robots.iter().enumerate() {
                // Between encoder samples an estimate is as old as the last sample while the
                // truth moves on: comparing the two would count that motion as estimation error.
                if log_ns % r.odometry_period_ns != 0 {
                    return Err(InputError::field(
                        format!("robots[{i}].odometry_rate_hz"),
                        format!(
                            "the {} study compares estimate and truth at every log sample, so log_period_s ({} s) \
                             must be a multiple of this robot's encoder period ({} s)",
                            experiment.study.name(),
                            experiment.log_period_s,
                            r.odometry_period_ns as f64 / 1e9
                        ),
                    ));
                }
            }
        }
        let base_config = SimConfig {
            seed: experiment.seed,
            run: 0,
            physics_tick_ns: secs_to_ns("physics_tick_s", experiment.physics_tick_s)?,
            log_period_ns: log_ns,
            duration_ns: secs_to_ns("duration_s", experiment.duration_s)?,
            stop_when_drives_finish: false,
            threads: 1,
            radio: None,
            faults: Arc::new(crate::faults::plan(
                &experiment.faults,
                &world,
                &experiment.robots.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(),
            )?),
        };
        Ok(Self { experiment, loaded: loaded.clone(), quick, world, recorded, robots, base_config })
    }

    /// The engine configuration of Monte Carlo run `run`.
    pub fn sim_config(&self, run: usize, threads: usize) -> SimConfig {
        SimConfig { run: run as u64, threads, ..self.base_config.clone() }
    }

    /// The robots as the engine takes them.
    pub fn robot_configs(&self) -> &[RobotConfig] {
        &self.robots
    }

    /// A fresh simulation of run `run`; a configuration the engine rejects is a located
    /// input error (see [`Prepared::engine_error`]).
    pub fn simulation(&self, run: usize, threads: usize) -> Result<Simulation, Error> {
        Simulation::new(self.world.clone(), self.robots.clone(), self.sim_config(run, threads))
            .map_err(|e| self.engine_error(e))
    }

    /// An error of the engine as the experiment layer reports it: a setting the engine
    /// rejects while building a simulation (a period, a start in a wall or on another robot,
    /// the radio) is bad input, located at its field (exit 2); a failure while running (an
    /// estimator, the physics) is a run failure (exit 1).
    pub fn engine_error(&self, e: EngineError) -> Error {
        let input = match &e {
            EngineError::Config { field, message } => InputError::field(field.clone(), message.clone()),
            EngineError::Radio { field, message } => InputError::field(format!("radio.{field}"), message.clone()),
            EngineError::StartBlocked { index, .. } | EngineError::StartOverlap { index, .. } => {
                InputError::field(format!("robots[{index}].start"), e.to_string())
            }
            EngineError::Estimator { .. } | EngineError::Physics { .. } => return Error::Run(e.to_string()),
        };
        self.loaded.locate(input).into()
    }

    /// Log sample times of a run, s (the metric time axis).
    pub fn sample_times_s(&self) -> Vec<f64> {
        let cfg = self.sim_config(0, 1);
        let n = cfg.duration_ns / cfg.log_period_ns;
        (0..=n).map(|k| (k * cfg.log_period_ns) as f64 / 1e9).collect()
    }

    /// The true start pose of robot `i`.
    pub fn start(&self, i: usize) -> Pose {
        self.robots[i].start
    }
}

/// Microseconds (as an experiment writes them) to whole nanoseconds.
fn us_to_ns(us: f64) -> u64 {
    (us * 1e3).round() as u64
}

/// The engine's radio system for `spec` in `world` with `tags` robots carrying tags: the
/// world's anchors, the exchange timing checked (reply delay, TDMA slot length).
pub fn radio_config(spec: &RadioSpec, world: &World, tags: usize) -> Result<RadioConfig, InputError> {
    radio_config_with(spec, &spec.access, spec.twr, spec.errors.variance_m2, spec.retry_backoff_ms, world, tags)
}

/// [`radio_config`] with the access scheme, ranging scheme, range variance and retry backoff replaced
/// (a tracking variant's overrides).
pub fn radio_config_with(
    spec: &RadioSpec,
    access: &AccessSpec,
    twr: locus_sensors::uwb::TwrScheme,
    variance_m2: f64,
    retry_backoff_ms: Option<f64>,
    world: &World,
    tags: usize,
) -> Result<RadioConfig, InputError> {
    if world.anchors().is_empty() {
        return Err(InputError::field(
            "radio",
            format!("the world '{}' has no anchors to range against (add `anchors: [...]` to its map)", world.name()),
        ));
    }
    let poll_ns = spec.phy.airtime_ns(locus_sensors::uwb::POLL_BYTES);
    let access = match access {
        AccessSpec::Aloha => Access::Aloha,
        AccessSpec::Csma { cca_us, backoff_unit_us, min_be, max_be, max_backoffs } => Access::Csma {
            cca_ns: us_to_ns(*cca_us).max(1),
            backoff_unit_ns: backoff_unit_us.map(us_to_ns).unwrap_or(poll_ns).max(1),
            min_be: *min_be,
            max_be: *max_be,
            max_backoffs: *max_backoffs,
        },
        AccessSpec::Tdma { slot_us, slots } => Access::Tdma {
            slot_ns: us_to_ns(*slot_us),
            slots: slots.unwrap_or(u32::try_from(tags.max(1)).unwrap_or(u32::MAX)),
        },
    };
    let mut errors = spec.errors.clone();
    errors.variance_m2 = variance_m2;
    let cfg = RadioConfig {
        phy: spec.phy.clone(),
        twr,
        reply_delay_ns: us_to_ns(spec.reply_delay_us),
        access,
        range_max_m: spec.range_max_m,
        capture_threshold_db: spec.capture_threshold_db,
        path_loss_exponent: spec.path_loss_exponent,
        errors,
        energy: spec.energy.clone(),
        anchors: world.anchors().iter().map(|a| a.position).collect(),
        retry_backoff_ns: retry_backoff_ms.map(|ms| (ms * 1e6).round() as u64),
    };
    cfg.exchange().map_err(|e| {
        let field = match e.field.as_str() {
            "access" => match spec.access {
                AccessSpec::Tdma { .. } => "radio.access.slot_us".to_string(),
                _ => "radio.access".to_string(),
            },
            f => format!("radio.{f}"),
        };
        InputError::field(field, e.message)
    })?;
    Ok(cfg)
}
