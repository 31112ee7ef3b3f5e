//! The RON experiment schema, its loading and its validation.
//!
//! An experiment file names a world, the robots (body, drive, estimators) and a study. Parse
//! errors carry the line and column ron reports; validation errors (a negative noise, a robot
//! inside a wall) are located in the source with [`crate::ronpath`], so every message names
//! the file, the line and the field.

use crate::error::InputError;
use crate::ronpath;
use crate::studies::StudySpec;
use locus_robots::drives::DriveSpec;
use locus_robots::estimators::EstimatorSpec;
use locus_robots::kinematics::Body;
use locus_sensors::reference::{Field, Section, Shape, Variant};
use locus_worlds::Pose;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One experiment: what to simulate, how often, and what to measure.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    /// Short name; the default output directory is `out/<name>`.
    pub name: String,
    /// One line saying what the experiment shows (for `locus list`).
    #[serde(default)]
    pub description: String,
    /// The experiment seed; every random stream derives from it.
    pub seed: u64,
    /// Number of Monte Carlo runs.
    pub runs: usize,
    /// The world.
    pub world: WorldSource,
    /// Fixed anchors (UWB) added to the world's; an occupancy map (`RosMap`) has none.
    #[serde(default)]
    pub anchors: Vec<locus_worlds::Anchor>,
    /// How a `RosMap` world reads its cells (default: unknown cells are obstacles).
    #[serde(default)]
    pub ros_map: Option<RosMapSpec>,
    /// Simulated duration of one run, s.
    pub duration_s: f64,
    /// Physics tick, s (default 0.01).
    #[serde(default = "default_physics_tick_s")]
    pub physics_tick_s: f64,
    /// Telemetry / metric sample period, s (default 0.1).
    #[serde(default = "default_log_period_s")]
    pub log_period_s: f64,
    /// The robots.
    pub robots: Vec<RobotEntry>,
    /// The UWB radio system (anchors come from the world); needed by the `tracking` study.
    #[serde(default)]
    pub radio: Option<RadioSpec>,
    /// Faults injected into every run (see [`crate::faults`]).
    #[serde(default)]
    pub faults: Vec<crate::faults::FaultSpec>,
    /// What to measure (see [`crate::studies`]).
    pub study: StudySpec,
    /// Overrides applied by `--quick` (a run of seconds for CI and smoke tests).
    #[serde(default)]
    pub quick: Quick,
}

fn default_physics_tick_s() -> f64 {
    0.01
}
fn default_log_period_s() -> f64 {
    0.1
}

impl Experiment {
    /// Its section of the experiment reference (`locus schema experiment`).
    pub const REFERENCE: Section = Section {
        name: "experiment",
        about: "An experiment file: one RON struct `(name: ..., ...)` saying what to simulate, how often, what to measure.",
        shape: Shape::Fields(&[
            Field::required(
                "name",
                "string",
                "",
                "Short name (letters, digits, `_`, `-`); the default output directory is `out/<name>`.",
            ),
            Field::with_default(
                "description",
                "string",
                "",
                "\"\"",
                "One line saying what the experiment shows (for `locus list`).",
            ),
            Field::required("seed", "integer", "", "The experiment seed; every random stream derives from it."),
            Field::required("runs", "integer", "", "Number of Monte Carlo runs (1 to 1000000)."),
            Field::required("world", "world", "", "The world the robots move in."),
            Field::with_default(
                "anchors",
                "[anchor, ...]",
                "",
                "[]",
                "Fixed anchors (UWB) added to the world's; an occupancy map (`RosMap`) has none.",
            ),
            Field::optional(
                "ros_map",
                "ros_map",
                "",
                "unknown cells are obstacles",
                "How a `RosMap` world reads its cells (only with `world: RosMap(...)`).",
            ),
            Field::required("duration_s", "number", "s", "Simulated duration of one run (> 0)."),
            Field::with_default("physics_tick_s", "number", "s", "0.01", "Physics tick, 0.1 ms to 0.1 s."),
            Field::with_default(
                "log_period_s",
                "number",
                "s",
                "0.1",
                "Telemetry and metric sample period (at least 1 ms).",
            ),
            Field::required(
                "robots",
                "[robot, ...]",
                "",
                "The robots (at least one, except for a placement study, which brings its own platform).",
            ),
            Field::optional(
                "radio",
                "radio",
                "",
                "no radio",
                "The UWB radio system (anchors come from the world); needed by the tracking study.",
            ),
            Field::with_default(
                "faults",
                "[fault, ...]",
                "",
                "[]",
                "Faults injected into every run (anchor outages, NLOS bursts, interference, slip zones, ...); the tracking study applies and reports them.",
            ),
            Field::required("study", "study", "", "What to measure and report."),
            Field::with_default(
                "quick",
                "quick",
                "",
                "()",
                "Overrides applied by `--quick` (a run of seconds for CI and smoke tests).",
            ),
        ]),
    };
}

/// The experiment reference's section for an anchor of `anchors:` (the world's own type).
pub const ANCHOR_REFERENCE: Section = Section {
    name: "anchor",
    about: "A fixed anchor (a UWB anchor) added to the world: an entry of `anchors:` of the experiment.",
    shape: Shape::Fields(&[
        Field::required("name", "string", "", "Unique name among the world's and the experiment's anchors."),
        Field::required("position", "(x, y)", "m", "Position in the world frame; on a solid's face, not inside it."),
        Field::with_default("height_m", "number", "m", "0.0", "Mounting height above the floor."),
    ]),
};

/// How an occupancy map (`world: RosMap(...)`) becomes a world.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RosMapSpec {
    /// What cells that are neither occupied nor free become (default obstacles: no robot
    /// plans or drives through space the map never saw).
    #[serde(default)]
    pub unknown_cells: locus_worlds::rosmap::UnknownCells,
}

impl RosMapSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "ros_map",
        about: "How an occupancy map becomes a world: `ros_map:` of the experiment, with `world: RosMap(...)`.",
        shape: Shape::Fields(&[Field::with_default(
            "unknown_cells",
            "Obstacle | Free",
            "",
            "Obstacle",
            "What cells neither occupied nor free become (unknown: not mapped, or between the thresholds).",
        )]),
    };

    /// The loader's options.
    pub fn options(&self) -> locus_worlds::rosmap::RosMapOptions {
        locus_worlds::rosmap::RosMapOptions { unknown: self.unknown_cells }
    }
}

/// Where the world comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum WorldSource {
    /// A built-in world by name (`uwb_arena`, `uwb_hall`, `corridor`, `floor`, `rfid_corridor`, `rfid_open`,
    /// `walker_lab`).
    Builtin(String),
    /// A RON map file, relative to the experiment file.
    File(String),
    /// An EWAP pedestrian dataset directory (`obsmat.txt` + `map.xml`), relative to the
    /// experiment file or, written `$LOCUS_DATA/...`, to the datasets root (see
    /// [`crate::data`]); its recorded paths are available to `Replay` drives.
    Ewap(String),
    /// An occupancy map in the ROS `map_server` format: its YAML file (with the image beside
    /// it), relative to the experiment file or `$LOCUS_DATA/...`. Occupied cells (and unknown
    /// ones, unless `ros_map` says otherwise) become solids; it has no rooms and no anchors.
    RosMap(String),
}

impl WorldSource {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "world",
        about: "Where the world (walls, obstacles, rooms, UWB anchors) comes from: `world:` of the experiment.",
        shape: Shape::Variants(&[
            Variant::value(
                "Builtin",
                "string",
                "A built-in world by name: uwb_arena, uwb_hall, corridor, floor, rfid_corridor, rfid_open, walker_lab \
                 (worlds/maps/).",
            ),
            Variant::value("File", "string", "A RON map file, relative to the experiment file."),
            Variant::value(
                "Ewap",
                "string",
                "An EWAP dataset directory (`obsmat.txt`, `map.xml`), relative to the experiment file or `$LOCUS_DATA/...`; for `Replay`.",
            ),
            Variant::value(
                "RosMap",
                "string",
                "A ROS map_server occupancy map: its YAML file, relative to the experiment file or `$LOCUS_DATA/...`. \
                 Occupied (and by default unknown) cells are solids; add `anchors`, and give planner paths \
                 `endpoints` other than `Rooms`.",
            ),
        ]),
    };
}

/// Overrides for `--quick`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Quick {
    /// Runs in quick mode (default: min(runs, 3)).
    #[serde(default)]
    pub runs: Option<usize>,
    /// Duration in quick mode, s (default: min(duration_s, 10)).
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// At most this many paths in each path set of a placement study in quick mode.
    #[serde(default)]
    pub paths: Option<usize>,
}

impl Quick {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "quick",
        about: "What `--quick` changes: `quick:` of the experiment (a run of seconds for CI and smoke tests).",
        shape: Shape::Fields(&[
            Field::optional("runs", "integer", "", "min(runs, 3)", "Monte Carlo runs in quick mode."),
            Field::optional("duration_s", "number", "s", "min(duration_s, 10)", "Duration of a run in quick mode."),
            Field::optional(
                "paths",
                "integer",
                "",
                "all paths",
                "At most this many paths in each path set of a placement study in quick mode.",
            ),
        ]),
    };
}

/// One robot.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotEntry {
    /// Unique name.
    pub name: String,
    /// Kinematics and odometry model.
    pub body: Body,
    /// True initial pose (required except for `Replay` drives, which start on their path).
    #[serde(default)]
    pub start: Option<Pose>,
    /// How it moves.
    pub drive: DriveSpec,
    /// Estimators fed with the same odometry (default: `[Ukf()]`).
    #[serde(default = "default_estimators")]
    pub estimators: Vec<EstimatorSpec>,
    /// Standard deviations of the initial estimate error (the initial covariance is diagonal).
    #[serde(default)]
    pub initial_sigma: InitialSigma,
    /// Encoder sample rate, Hz (default: 100 Hz for a unicycle, `1/odometry_period_s` for a
    /// FriWalk).
    #[serde(default)]
    pub odometry_rate_hz: Option<f64>,
    /// Controller rate, Hz (default 100).
    #[serde(default = "default_control_rate_hz")]
    pub control_rate_hz: f64,
}

fn default_estimators() -> Vec<EstimatorSpec> {
    vec![EstimatorSpec::ukf_default()]
}
fn default_control_rate_hz() -> f64 {
    100.0
}

impl RobotEntry {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "robot",
        about: "One robot: an entry of the experiment's `robots: [...]`.",
        shape: Shape::Fields(&[
            Field::required(
                "name",
                "string",
                "",
                "Unique name (letters, digits, `_`, `-`): it names the robot's output files.",
            ),
            Field::required("body", "body", "", "Kinematics and odometry model."),
            Field::optional(
                "start",
                "pose",
                "",
                "Replay only",
                "True initial pose; required except for `Replay` drives, which start on their path.",
            ),
            Field::required("drive", "drive", "", "How it moves."),
            Field::with_default(
                "estimators",
                "[estimator, ...]",
                "",
                "[Ukf()]",
                "Estimators fed with the same odometry (at least one, each kind once).",
            ),
            Field::with_default(
                "initial_sigma",
                "robot.initial_sigma",
                "",
                "(x_m: 0.01, y_m: 0.01, theta_rad: 0.01)",
                "Standard deviations of the initial estimate error (the initial covariance is diagonal).",
            ),
            Field::optional(
                "odometry_rate_hz",
                "number",
                "Hz",
                "from the body",
                "Encoder sample rate (absent: 100 Hz for a unicycle, 1/odometry_period_s for a FriWalk).",
            ),
            Field::with_default("control_rate_hz", "number", "Hz", "100.0", "Controller rate (at most 10 kHz)."),
        ]),
    };
}

/// The section of [`Pose`] (`locus_worlds`, which is below the crate that defines the
/// reference's types, so its section is kept here, where the experiment uses it).
pub const POSE_REFERENCE: Section = Section {
    name: "pose",
    about: "A planar pose in the world frame (x right, y up, theta from +x counter-clockwise): a robot's `start`.",
    shape: Shape::Fields(&[
        Field::required("x_m", "number", "m", "x of the mid-point of the rear axle."),
        Field::required("y_m", "number", "m", "y of the mid-point of the rear axle."),
        Field::required("theta_rad", "number", "rad", "Heading, from +x, counter-clockwise."),
    ]),
};

/// Standard deviations of the initial estimate error.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialSigma {
    /// Along x, m.
    pub x_m: f64,
    /// Along y, m.
    pub y_m: f64,
    /// Heading, rad.
    pub theta_rad: f64,
}

impl Default for InitialSigma {
    /// 1 cm and 0.01 rad: small, but not zero, so NEES is defined from the first sample.
    fn default() -> Self {
        Self { x_m: 0.01, y_m: 0.01, theta_rad: 0.01 }
    }
}

impl InitialSigma {
    /// Its section of the experiment reference (the default of the whole is the robot's).
    pub const REFERENCE: Section = Section {
        name: "robot.initial_sigma",
        about: "Standard deviations of a robot's initial estimate error: `initial_sigma:` of a robot.",
        shape: Shape::Fields(&[
            Field::required("x_m", "number", "m", "Along x (>= 0)."),
            Field::required("y_m", "number", "m", "Along y (>= 0)."),
            Field::required("theta_rad", "number", "rad", "Of the heading (>= 0)."),
        ]),
    };
}

/// The UWB radio system as an experiment writes it (anchors are the world's).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RadioSpec {
    /// DW1000 PHY (default 6.8 Mbps, 64 MHz PRF, 128-symbol preamble).
    #[serde(default)]
    pub phy: locus_sensors::uwb::Phy,
    /// `SsTwr` (default, as the thesis's experiments) or `DsTwr`.
    #[serde(default = "default_twr")]
    pub twr: locus_sensors::uwb::TwrScheme,
    /// Reply delay, RMARKER to RMARKER, us (default 338.5: Decawave's SS-TWR example, 330 UWB
    /// microseconds).
    #[serde(default = "default_reply_delay_us")]
    pub reply_delay_us: f64,
    /// Channel access (default `Aloha`).
    #[serde(default)]
    pub access: AccessSpec,
    /// Radio range, m (default 30).
    #[serde(default = "default_range_max_m")]
    pub range_max_m: f64,
    /// Capture threshold, dB (default none: any audible overlap destroys a frame).
    #[serde(default)]
    pub capture_threshold_db: Option<f64>,
    /// Path-loss exponent of the capture comparison (default 2, free space).
    #[serde(default = "default_path_loss_exponent")]
    pub path_loss_exponent: f64,
    /// Range errors (nu, clock offsets, NLOS).
    #[serde(default)]
    pub errors: locus_sensors::uwb::RangeErrorModel,
    /// Tag energy model.
    #[serde(default)]
    pub energy: locus_sensors::uwb::EnergyModel,
    /// After a round that got no range, wait a random binary-exponential backoff of this base
    /// (ms) before asking again (default none: ask at the next sample the trigger wants).
    #[serde(default)]
    pub retry_backoff_ms: Option<f64>,
}

fn default_twr() -> locus_sensors::uwb::TwrScheme {
    locus_sensors::uwb::TwrScheme::SsTwr
}
fn default_reply_delay_us() -> f64 {
    330.0 * 512.0 / 499.2
}
fn default_range_max_m() -> f64 {
    30.0
}
fn default_path_loss_exponent() -> f64 {
    2.0
}

impl RadioSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "radio",
        about: "The UWB radio system (DW1000 tags on the robots, the world's anchors): `radio:` of the experiment.",
        shape: Shape::Fields(&[
            Field::with_default(
                "phy",
                "radio.phy",
                "",
                "()",
                "DW1000 PHY: 6.8 Mbit/s, 64 MHz PRF, 128-symbol preamble.",
            ),
            Field::with_default(
                "twr",
                "SsTwr | DsTwr",
                "",
                "SsTwr",
                "Two-way ranging: single-sided (as the thesis), or double-sided (cancels most clock drift).",
            ),
            Field::with_default(
                "reply_delay_us",
                "number",
                "us",
                "338.4615",
                "Reply delay, RMARKER to RMARKER (330 UWB microseconds, Decawave's SS-TWR example).",
            ),
            Field::with_default("access", "radio.access", "", "Aloha", "Channel access."),
            Field::with_default("range_max_m", "number", "m", "30.0", "Radio range."),
            Field::optional(
                "capture_threshold_db",
                "number",
                "dB",
                "no capture",
                "Signal-to-interference ratio above which a frame survives an overlap (absent: any overlap destroys it).",
            ),
            Field::with_default(
                "path_loss_exponent",
                "number",
                "",
                "2.0",
                "Path-loss exponent of the capture comparison (2: free space).",
            ),
            Field::with_default("errors", "radio.errors", "", "()", "Range errors (noise `nu`, clock offsets, NLOS)."),
            Field::with_default("energy", "radio.energy", "", "()", "Tag energy model."),
            Field::optional(
                "retry_backoff_ms",
                "number",
                "ms",
                "no backoff",
                "After a round without a range, wait a random binary-exponential backoff of this base (<= 1000).",
            ),
        ]),
    };
}

/// Channel access as written in an experiment.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum AccessSpec {
    /// Send when asked.
    #[default]
    Aloha,
    /// Listen before talk (IEEE 802.15.4 unslotted CSMA-CA defaults).
    Csma {
        /// Channel assessment window, us (default 16: enough preamble symbols to detect one).
        #[serde(default = "default_cca_us")]
        cca_us: f64,
        /// Backoff unit, us (default: the airtime of a poll).
        #[serde(default)]
        backoff_unit_us: Option<f64>,
        /// Initial backoff exponent (default 3, macMinBE).
        #[serde(default = "default_min_be")]
        min_be: u32,
        /// Largest backoff exponent (default 5, macMaxBE).
        #[serde(default = "default_max_be")]
        max_be: u32,
        /// Busy channels before an exchange is dropped (default 4, macMaxCSMABackoffs).
        #[serde(default = "default_max_backoffs")]
        max_backoffs: u32,
    },
    /// Time slots, one per tag by default.
    Tdma {
        /// Slot length, us (at least one exchange).
        slot_us: f64,
        /// Slots per superframe (default: the number of robots).
        #[serde(default)]
        slots: Option<u32>,
    },
}

fn default_cca_us() -> f64 {
    16.0
}
fn default_min_be() -> u32 {
    3
}
fn default_max_be() -> u32 {
    5
}
fn default_max_backoffs() -> u32 {
    4
}

impl AccessSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "radio.access",
        about: "How tags share the channel: `access:` of the radio or of a tracking variant.",
        shape: Shape::Variants(&[
            Variant::unit("Aloha", "Send when asked."),
            Variant::fields(
                "Csma",
                &[
                    Field::with_default(
                        "cca_us",
                        "number",
                        "us",
                        "16.0",
                        "Channel assessment window (enough preamble symbols to detect one).",
                    ),
                    Field::optional("backoff_unit_us", "number", "us", "a poll's airtime", "Backoff unit."),
                    Field::with_default("min_be", "integer", "", "3", "Initial backoff exponent (macMinBE)."),
                    Field::with_default(
                        "max_be",
                        "integer",
                        "",
                        "5",
                        "Largest backoff exponent (macMaxBE), min_be <= max_be <= 16.",
                    ),
                    Field::with_default(
                        "max_backoffs",
                        "integer",
                        "",
                        "4",
                        "Busy channels before an exchange is dropped (macMaxCSMABackoffs).",
                    ),
                ],
                "Listen before talk: IEEE 802.15.4 unslotted CSMA-CA, its defaults.",
            ),
            Variant::fields(
                "Tdma",
                &[
                    Field::required("slot_us", "number", "us", "Slot length (at least one exchange)."),
                    Field::optional("slots", "integer", "", "one per robot", "Slots per superframe."),
                ],
                "Time slots in a repeating superframe.",
            ),
        ]),
    };
}

/// A parsed experiment with the file it came from (for relative paths and error positions).
#[derive(Clone, Debug)]
pub struct LoadedExperiment {
    /// The experiment.
    pub experiment: Experiment,
    /// The file (or a pseudo-name for embedded experiments).
    pub origin: PathBuf,
    /// The directory relative paths resolve against.
    pub base_dir: PathBuf,
    /// The source text.
    pub source: String,
    /// Command-line overrides applied on top of the file.
    pub overrides: Overrides,
}

/// Command-line overrides of an experiment (`--seed`, `--runs`). They are kept apart from the
/// file so shard files can record them and `locus merge` reproduces the same experiment.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Overrides {
    /// Replaces `seed`.
    pub seed: Option<u64>,
    /// Replaces the number of runs (also in `--quick` mode).
    pub runs: Option<usize>,
    /// Replaces the dataset directory of an `Ewap(...)` world (`--data DIR`).
    #[serde(default)]
    pub data: Option<PathBuf>,
}

/// The RON options every locus file is read with: `Some` may be omitted and newtype variants
/// unwrapped, so a user writes `body: Unicycle(k_left_sqrt_m: 0.004, ...)`.
pub fn ron_options() -> ron::Options {
    use ron::extensions::Extensions;
    ron::Options::default().with_default_extension(Extensions::IMPLICIT_SOME | Extensions::UNWRAP_VARIANT_NEWTYPES)
}

impl LoadedExperiment {
    /// Reads and validates an experiment file.
    pub fn from_file(path: &Path) -> Result<Self, InputError> {
        let source = std::fs::read_to_string(path)
            .map_err(|e| InputError::msg(format!("cannot read experiment file: {e}")).in_file(path))?;
        // Absolute, so a shard file's experiment resolves its world files from anywhere.
        let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let base = std::fs::canonicalize(parent).unwrap_or_else(|_| parent.to_path_buf());
        Self::from_str(&source, path, &base)
    }

    /// Parses and validates experiment text. `origin` names it in messages.
    pub fn from_str(source: &str, origin: &Path, base_dir: &Path) -> Result<Self, InputError> {
        let experiment: Experiment = ron_options().from_str(source).map_err(|e| InputError {
            file: Some(origin.to_path_buf()),
            position: Some((e.span.start.line, e.span.start.col)),
            field: None,
            message: e.code.to_string(),
        })?;
        let loaded = Self {
            experiment,
            origin: origin.to_path_buf(),
            base_dir: base_dir.to_path_buf(),
            source: source.to_string(),
            overrides: Overrides::default(),
        };
        loaded.experiment.validate().map_err(|e| loaded.locate(e))?;
        Ok(loaded)
    }

    /// Applies command-line overrides.
    pub fn with_overrides(mut self, overrides: Overrides) -> Result<Self, InputError> {
        if overrides.data.is_some() && self.experiment.dataset().is_none() {
            return Err(InputError::field(
                "--data",
                "this experiment reads no dataset (its world is not `Ewap(...)` or `RosMap(...)`)",
            ));
        }
        if overrides.runs == Some(0) {
            return Err(InputError::field("--runs", "must be at least 1"));
        }
        if let Some(r) = overrides.runs
            && r > MAX_RUNS
        {
            return Err(InputError::field("--runs", format!("must be at most {MAX_RUNS}, got {r}")));
        }
        self.overrides = overrides;
        Ok(self)
    }

    /// The experiment as it runs: `--quick` overrides from the file, then the command line's.
    pub fn effective(&self, quick: bool) -> Experiment {
        let mut e = if quick { self.experiment.quick() } else { self.experiment.clone() };
        if let Some(seed) = self.overrides.seed {
            e.seed = seed;
        }
        if let Some(runs) = self.overrides.runs {
            e.runs = runs;
        }
        match (&self.overrides.data, &e.world) {
            (Some(dir), WorldSource::Ewap(_)) => e.world = WorldSource::Ewap(dir.to_string_lossy().into_owned()),
            (Some(map), WorldSource::RosMap(_)) => e.world = WorldSource::RosMap(map.to_string_lossy().into_owned()),
            _ => {}
        }
        e
    }

    /// Adds file and position to an error about a field of this experiment.
    pub fn locate(&self, mut e: InputError) -> InputError {
        e.file = Some(self.origin.clone());
        if e.position.is_none()
            && let Some(field) = &e.field
            && let Some(path) = ronpath::parse_path(field)
            && let Some(p) = ronpath::locate(&self.source, &path)
        {
            e.position = Some((p.line, p.column));
        }
        e
    }

    /// Resolves a path written in the experiment relative to its directory.
    pub fn resolve(&self, p: &str) -> PathBuf {
        let path = Path::new(p);
        if path.is_absolute() { path.to_path_buf() } else { self.base_dir.join(path) }
    }

    /// Resolves a dataset path: `$LOCUS_DATA/...` against the datasets root, anything else
    /// as [`LoadedExperiment::resolve`].
    pub fn resolve_data(&self, p: &str) -> PathBuf {
        crate::data::expand(p).unwrap_or_else(|| self.resolve(p))
    }
}

/// Names that become file names: letters, digits, `_` and `-` only, so they can neither
/// escape the output directory nor collide after a path separator.
/// The `name`s of a list's entries become file and output names: each must be a valid file
/// name (see [`check_file_name`]) and used once. `field` is the list (`study.policies`),
/// `what` names one entry in the message.
pub(crate) fn check_names<'a>(
    field: &str,
    what: &str,
    names: impl IntoIterator<Item = &'a str>,
) -> Result<(), InputError> {
    let names: Vec<&str> = names.into_iter().collect();
    for (i, n) in names.iter().enumerate() {
        let at = format!("{field}[{i}].name");
        check_file_name(&at, n)?;
        if names[..i].contains(n) {
            return Err(InputError::field(at, format!("{what} name {n:?} is used twice")));
        }
    }
    Ok(())
}

pub(crate) fn check_file_name(field: &str, name: &str) -> Result<(), InputError> {
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
        return Err(InputError::field(
            field,
            format!("must be non-empty ASCII letters, digits, '_' or '-', got {name:?}"),
        ));
    }
    Ok(())
}

/// The shortest period of any event (0.1 ms): shorter ones would make a run of minutes take
/// days without changing any result of the thesis's models.
const MIN_PERIOD_S: f64 = 1e-4;
/// Most Monte Carlo runs of one experiment (shard a larger campaign).
const MAX_RUNS: usize = 1_000_000;
/// Largest fleet a tracking variant may make.
pub(crate) const MAX_FLEET: usize = 10_000;

impl RadioSpec {
    fn validate(&self) -> Result<(), InputError> {
        let f = |s: &str| format!("radio.{s}");
        self.phy.validate().map_err(|e| InputError::field(f(&format!("phy.{}", e.field)), e.message))?;
        self.errors.validate().map_err(|e| InputError::field(f(&format!("errors.{}", e.field)), e.message))?;
        self.energy.validate().map_err(|e| InputError::field(f(&format!("energy.{}", e.field)), e.message))?;
        positive(&f("reply_delay_us"), self.reply_delay_us)?;
        if self.reply_delay_us > 1e5 {
            return Err(InputError::field(
                f("reply_delay_us"),
                format!("must be at most 100 ms, got {} us", self.reply_delay_us),
            ));
        }
        positive(&f("range_max_m"), self.range_max_m)?;
        positive(&f("path_loss_exponent"), self.path_loss_exponent)?;
        if let Some(ms) = self.retry_backoff_ms {
            backoff_ms(&f("retry_backoff_ms"), ms)?;
        }
        if let Some(db) = self.capture_threshold_db
            && !db.is_finite()
        {
            return Err(InputError::field(f("capture_threshold_db"), format!("must be finite, got {db}")));
        }
        self.access.validate(&f("access"))
    }
}

/// A retry backoff base: positive, at most one second.
pub(crate) fn backoff_ms(field: &str, ms: f64) -> Result<(), InputError> {
    positive(field, ms)?;
    if ms > 1000.0 {
        return Err(InputError::field(field, format!("must be at most 1000 ms, got {ms}")));
    }
    Ok(())
}

/// A positive time in microseconds of at most one second (longer MAC timings are mistakes,
/// and bounding them keeps every nanosecond product far from overflow).
pub(crate) fn at_most_a_second(field: &str, us: f64) -> Result<(), InputError> {
    positive(field, us)?;
    if us > 1e6 {
        return Err(InputError::field(field, format!("must be at most 1 s (1e6 us), got {us} us")));
    }
    Ok(())
}

impl AccessSpec {
    pub(crate) fn validate(&self, field: &str) -> Result<(), InputError> {
        match self {
            AccessSpec::Aloha => Ok(()),
            AccessSpec::Csma { cca_us, backoff_unit_us, min_be, max_be, .. } => {
                at_most_a_second(&format!("{field}.cca_us"), *cca_us)?;
                if let Some(u) = backoff_unit_us {
                    at_most_a_second(&format!("{field}.backoff_unit_us"), *u)?;
                }
                if min_be > max_be || *max_be > 16 {
                    return Err(InputError::field(
                        format!("{field}.max_be"),
                        format!("must satisfy min_be <= max_be <= 16, got min_be {min_be}, max_be {max_be}"),
                    ));
                }
                Ok(())
            }
            AccessSpec::Tdma { slot_us, slots } => {
                at_most_a_second(&format!("{field}.slot_us"), *slot_us)?;
                match slots {
                    Some(0) => Err(InputError::field(format!("{field}.slots"), "must be at least 1")),
                    Some(n) if *n as usize > MAX_FLEET => Err(InputError::field(
                        format!("{field}.slots"),
                        format!("must be at most {MAX_FLEET}, got {n}"),
                    )),
                    _ => Ok(()),
                }
            }
        }
    }
}

pub(crate) fn rate(field: &str, hz: f64) -> Result<(), InputError> {
    positive(field, hz)?;
    if hz > 1.0 / MIN_PERIOD_S {
        return Err(InputError::field(field, format!("must be at most 10 kHz, got {hz}")));
    }
    Ok(())
}

pub(crate) fn positive(field: &str, v: f64) -> Result<(), InputError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(InputError::field(field, format!("must be a finite number > 0, got {v}")))
    }
}

pub(crate) fn non_negative(field: &str, v: f64) -> Result<(), InputError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(InputError::field(field, format!("must be a finite number >= 0, got {v}")))
    }
}

impl Experiment {
    /// The dataset the world is read from (as written in the file), if any.
    pub fn dataset(&self) -> Option<&str> {
        match &self.world {
            WorldSource::Ewap(dir) | WorldSource::RosMap(dir) => Some(dir),
            WorldSource::Builtin(_) | WorldSource::File(_) => None,
        }
    }

    /// Checks every value that does not need the world (that is done when the world is
    /// loaded: see [`crate::setup`]).
    pub fn validate(&self) -> Result<(), InputError> {
        if self.name.is_empty() || !self.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return Err(InputError::field(
                "name",
                format!("must be non-empty letters, digits, '_' or '-', got {:?}", self.name),
            ));
        }
        if self.runs == 0 {
            return Err(InputError::field("runs", "must be at least 1"));
        }
        positive("duration_s", self.duration_s)?;
        positive("physics_tick_s", self.physics_tick_s)?;
        if !(MIN_PERIOD_S..=0.1).contains(&self.physics_tick_s) {
            return Err(InputError::field(
                "physics_tick_s",
                format!(
                    "must be between 0.1 ms and 0.1 s (stable contacts, bounded run time), got {}",
                    self.physics_tick_s
                ),
            ));
        }
        positive("log_period_s", self.log_period_s)?;
        if self.log_period_s < 1e-3 {
            return Err(InputError::field("log_period_s", format!("must be at least 1 ms, got {}", self.log_period_s)));
        }
        if self.runs > MAX_RUNS {
            return Err(InputError::field("runs", format!("must be at most {MAX_RUNS}, got {}", self.runs)));
        }
        if self.robots.is_empty() && !self.study.allows_no_robots() {
            return Err(InputError::field("robots", "must list at least one robot"));
        }
        // Robot names become file names (plots/<robot>_*.svg, traces/<run>_<robot>.csv).
        check_names("robots", "robot", self.robots.iter().map(|r| r.name.as_str()))?;
        for (i, r) in self.robots.iter().enumerate() {
            let f = |s: &str| format!("robots[{i}].{s}");
            r.body.validate().map_err(|e| InputError::field(f(&format!("body.{}", e.field)), e.message))?;
            r.drive.validate().map_err(|e| InputError::field(f(&format!("drive.{}", e.field)), e.message))?;
            if r.drive.starts_on_path() {
                if !matches!(self.world, WorldSource::Ewap(_)) {
                    return Err(InputError::field(
                        f("drive"),
                        "Replay needs a recorded dataset: set `world: Ewap(\"<dataset dir>\")`",
                    ));
                }
            } else if r.start.is_none() {
                return Err(InputError::field(
                    f("start"),
                    "is required for this drive (only Replay drives start on their recorded path)",
                ));
            }
            if let Some(p) = &r.start
                && !p.is_finite()
            {
                return Err(InputError::field(f("start"), "must be finite"));
            }
            if r.estimators.is_empty() {
                return Err(InputError::field(f("estimators"), "must list at least one estimator"));
            }
            for (k, e) in r.estimators.iter().enumerate() {
                e.validate()
                    .map_err(|err| InputError::field(f(&format!("estimators[{k}].{}", err.field)), err.message))?;
                if r.estimators[..k].iter().any(|o| o.label() == e.label()) {
                    return Err(InputError::field(
                        f(&format!("estimators[{k}]")),
                        format!("estimator '{}' is listed twice", e.label()),
                    ));
                }
            }
            non_negative(&f("initial_sigma.x_m"), r.initial_sigma.x_m)?;
            non_negative(&f("initial_sigma.y_m"), r.initial_sigma.y_m)?;
            non_negative(&f("initial_sigma.theta_rad"), r.initial_sigma.theta_rad)?;
            if let Some(hz) = r.odometry_rate_hz {
                rate(&f("odometry_rate_hz"), hz)?;
            }
            rate(&f("control_rate_hz"), r.control_rate_hz)?;
        }
        if self.ros_map.is_some() && !matches!(self.world, WorldSource::RosMap(_)) {
            return Err(InputError::field("ros_map", "applies only to `world: RosMap(\"<map>.yaml\")`"));
        }
        let names: Vec<&str> = self.robots.iter().map(|r| r.name.as_str()).collect();
        crate::faults::validate(&self.faults, &names)?;
        if !self.faults.is_empty() {
            // Only the tracking study reports what faults did; elsewhere they would act unseen.
            let crate::studies::StudySpec::Tracking(_) = &self.study else {
                return Err(InputError::field(
                    "faults",
                    format!(
                        "the {} study does not apply faults (so far only the tracking study does)",
                        self.study.name()
                    ),
                ));
            };
            if let Some(k) = self.faults.iter().position(|f| f.is_camera_fault()) {
                return Err(InputError::field(
                    format!("faults[{k}]"),
                    "the tracking study's robots carry no camera: a camera fault would do nothing",
                ));
            }
        }
        self.study.validate(self)?;
        if let Some(r) = &self.radio {
            r.validate()?;
        }
        if let Some(r) = self.quick.runs
            && r == 0
        {
            return Err(InputError::field("quick.runs", "must be at least 1"));
        }
        if let Some(r) = self.quick.runs
            && r > MAX_RUNS
        {
            return Err(InputError::field("quick.runs", format!("must be at most {MAX_RUNS}, got {r}")));
        }
        if let Some(d) = self.quick.duration_s {
            positive("quick.duration_s", d)?;
        }
        Ok(())
    }

    /// The experiment as `--quick` runs it.
    pub fn quick(&self) -> Experiment {
        let mut e = self.clone();
        e.runs = self.quick.runs.unwrap_or(self.runs.min(3));
        e.duration_s = self.quick.duration_s.unwrap_or(self.duration_s.min(10.0));
        e
    }
}
