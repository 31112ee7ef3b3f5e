//! The rfid study's parameters as an experiment writes them, and their validation.

use crate::error::InputError;
use crate::schema::{Experiment, check_names, positive};
use locus_robots::drives::DriveSpec;
use locus_sensors::reference::{Field, Section, Shape, Variant};
use locus_sensors::rfid::AntennaMount;
use locus_worlds::{Pose, World};
use serde::{Deserialize, Serialize};

/// Parameters of the rfid study.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RfidParams {
    /// The readers compared (each run with every layout and trajectory).
    pub readers: Vec<ReaderSpec>,
    /// The tag layouts compared (each run with every trajectory).
    pub layouts: Vec<LayoutSpec>,
    /// The paths driven, each replacing the first robot's start and drive (default: the
    /// robot as the experiment writes it).
    #[serde(default)]
    pub trajectories: Vec<TrajectorySpec>,
    /// A run *diverged* when its final position error exceeds this, m.
    pub divergence_m: f64,
    /// Singular values of the observability matrix (7.11) below this fraction of the largest
    /// count as zero when its rank is counted along the driven path (default 1e-6).
    #[serde(default = "default_rank_threshold")]
    pub rank_threshold: f64,
}

fn default_rank_threshold() -> f64 {
    1e-6
}

/// The reader as an experiment writes it.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReaderSpec {
    /// Name in outputs.
    pub name: String,
    /// Where the antenna sits on the robot (default: the rear-axle mid-point, Fig. 7.1).
    #[serde(default)]
    pub mount: AntennaMount,
    /// Read range, m (default: unlimited, as thesis 7.3.1).
    #[serde(default)]
    pub range_max_m: Option<f64>,
    /// The antenna's beam (default: every direction).
    #[serde(default)]
    pub beam: Option<BeamSpec>,
    /// How tags are read.
    pub mode: ReaderModeSpec,
    /// Whether the filter's measurement covariance also carries the encoders' `(v, omega)`
    /// noise, with which it predicts every radial speed (default false: the reader's noise
    /// only, as the thesis).
    #[serde(default)]
    pub input_noise_in_r: bool,
}

/// The antenna's beam in the body frame.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeamSpec {
    /// Boresight from the robot's heading, rad (default 0: forward).
    #[serde(default)]
    pub boresight_rad: f64,
    /// Half the full beam width, rad, in (0, pi].
    pub half_width_rad: f64,
}

/// How the reader reads.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum ReaderModeSpec {
    /// Thesis 7.3: every tag in range at every encoder sample, radial speed with Gaussian noise.
    Ideal {
        /// Standard deviation of a radial speed, m/s (thesis: 0.05).
        sigma_mps: f64,
    },
    /// An EPC Gen2 reader: inventory rounds, phases, pairs unwrapped into radial speeds.
    Gen2(Gen2Spec),
}

/// An EPC Gen2 reader as an experiment writes it.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gen2Spec {
    /// Air link (default Tari 6.25 us, BLF 640 kHz, FM0).
    #[serde(default)]
    pub link: locus_sensors::rfid::Gen2Link,
    /// Wavelength of each hop channel, m (default the four ETSI channels 865.7-867.5 MHz).
    #[serde(default = "etsi_wavelengths_m")]
    pub wavelengths_m: Vec<f64>,
    /// Time on a channel before hopping, s (default 4 s, ETSI listen-before-talk dwell).
    #[serde(default = "default_dwell_s")]
    pub hop_dwell_s: f64,
    /// Phase noise, rad (default 0.1).
    #[serde(default = "default_phase_sigma_rad")]
    pub phase_sigma_rad: f64,
    /// Phase resolution, rad (default 2 pi / 4096, Impinj's 12 bits).
    #[serde(default = "default_resolution_rad")]
    pub phase_resolution_rad: f64,
    /// Shortest time between the two reads of a radial-speed pair, s (default 0.04: at
    /// 1 m/s the antenna moves 4 cm, under lambda / 4 = 8.7 cm).
    #[serde(default = "default_pair_interval_s")]
    pub pair_interval_s: f64,
    /// Initial Q_fp (default 4).
    #[serde(default = "default_q_initial")]
    pub q_initial: f64,
    /// Q-algorithm step C (default 0.3).
    #[serde(default = "default_q_step")]
    pub q_step: f64,
}

fn etsi_wavelengths_m() -> Vec<f64> {
    [865.7e6, 866.3e6, 866.9e6, 867.5e6].iter().map(|f| 299_792_458.0 / f).collect()
}
fn default_dwell_s() -> f64 {
    4.0
}
fn default_phase_sigma_rad() -> f64 {
    0.1
}
fn default_resolution_rad() -> f64 {
    2.0 * std::f64::consts::PI / 4096.0
}
fn default_pair_interval_s() -> f64 {
    0.04
}
fn default_q_initial() -> f64 {
    4.0
}
fn default_q_step() -> f64 {
    0.3
}

/// A named set of tags.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum LayoutSpec {
    /// Tags at listed positions.
    Tags {
        /// Name in outputs.
        name: String,
        /// Tag positions `(x, y)`, m.
        tags: Vec<[f64; 2]>,
    },
    /// A square grid over the world's bounds (thesis 7.3.2): tags `spacing_m` apart, the
    /// first half a spacing in from the lower-left corner.
    Grid {
        /// Name in outputs.
        name: String,
        /// Distance between adjacent tags, m.
        spacing_m: f64,
    },
}

/// Most tags a `Grid` layout may place: a 1 km square hall at 3.2 m, a hundred times the
/// densest grid of thesis 7.3.2 (1 m over the 100 x 10 m corridor).
pub const MAX_GRID_TAGS: f64 = 1e5;

/// Most waypoints of a `Random` trajectory: every run draws and drives them all, and the
/// thesis's paths have 4.
pub const MAX_RANDOM_WAYPOINTS: usize = 10_000;

impl LayoutSpec {
    /// Its name.
    pub fn name(&self) -> &str {
        match self {
            Self::Tags { name, .. } | Self::Grid { name, .. } => name,
        }
    }

    /// Its tags in `world` (a grid fills the world's bounds).
    pub fn tags(&self, world: &World) -> Vec<[f64; 2]> {
        match self {
            Self::Tags { tags, .. } => tags.clone(),
            Self::Grid { spacing_m, .. } => {
                let b = world.map().bounds;
                let count = |lo: f64, hi: f64| ((hi - lo) / spacing_m).floor().max(1.0) as usize;
                let (nx, ny) = (count(b.min[0], b.max[0]), count(b.min[1], b.max[1]));
                // Centred in the bounds, so a corridor's tags sit symmetrically between its walls.
                let x0 = 0.5 * (b.min[0] + b.max[0]) - 0.5 * (nx as f64 - 1.0) * spacing_m;
                let y0 = 0.5 * (b.min[1] + b.max[1]) - 0.5 * (ny as f64 - 1.0) * spacing_m;
                let mut tags = Vec::with_capacity(nx * ny);
                for j in 0..ny {
                    for i in 0..nx {
                        tags.push([x0 + i as f64 * spacing_m, y0 + j as f64 * spacing_m]);
                    }
                }
                tags
            }
        }
    }
}

/// A named path.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum TrajectorySpec {
    /// A given start and drive.
    Path {
        /// Name in outputs.
        name: String,
        /// True initial pose.
        start: Pose,
        /// How it moves.
        drive: DriveSpec,
    },
    /// A new random path in every Monte Carlo run (thesis 7.3.2's random trajectories): a
    /// random start and `waypoints` random points at least `margin_m` inside the world's
    /// bounds, driven by a `Waypoints` drive at `speed_mps` (a convex world such as
    /// `rfid_corridor` keeps every leg free).
    Random {
        /// Name in outputs.
        name: String,
        /// Points after the start.
        waypoints: usize,
        /// Peak speed, m/s.
        speed_mps: f64,
        /// Distance kept from the world's bounds, m.
        margin_m: f64,
    },
}

impl TrajectorySpec {
    /// Its name.
    pub fn name(&self) -> &str {
        match self {
            Self::Path { name, .. } | Self::Random { name, .. } => name,
        }
    }
}

impl RfidParams {
    /// Checks every value that does not need the world.
    pub(crate) fn validate(&self, exp: &Experiment) -> Result<(), InputError> {
        if exp.robots.len() != 1 {
            return Err(InputError::field("robots", "the rfid study drives exactly one robot"));
        }
        positive("study.divergence_m", self.divergence_m)?;
        if !(self.rank_threshold > 0.0 && self.rank_threshold < 1.0) {
            return Err(InputError::field(
                "study.rank_threshold",
                format!("must be in (0, 1), got {}", self.rank_threshold),
            ));
        }
        if self.readers.is_empty() {
            return Err(InputError::field("study.readers", "must list at least one reader"));
        }
        check_names("study.readers", "reader", self.readers.iter().map(|r| r.name.as_str()))?;
        for (k, r) in self.readers.iter().enumerate() {
            let p = format!("study.readers[{k}]");
            r.mount.validate().map_err(|e| InputError::field(format!("{p}.mount.{}", e.field), e.message))?;
            if let Some(range) = r.range_max_m {
                positive(&format!("{p}.range_max_m"), range)?;
            }
            if let Some(b) = r.beam {
                if !b.boresight_rad.is_finite() {
                    return Err(InputError::field(format!("{p}.beam.boresight_rad"), "must be finite"));
                }
                if !(b.half_width_rad > 0.0 && b.half_width_rad <= std::f64::consts::PI) {
                    return Err(InputError::field(
                        format!("{p}.beam.half_width_rad"),
                        format!("must be in (0, pi], got {}", b.half_width_rad),
                    ));
                }
            }
            match &r.mode {
                ReaderModeSpec::Ideal { sigma_mps } => positive(&format!("{p}.mode.sigma_mps"), *sigma_mps)?,
                ReaderModeSpec::Gen2(g) => {
                    let f = |s: &str| format!("{p}.mode.{s}");
                    g.link.validate().map_err(|e| InputError::field(f(&format!("link.{}", e.field)), e.message))?;
                    if g.wavelengths_m.is_empty() {
                        return Err(InputError::field(f("wavelengths_m"), "must list at least one channel"));
                    }
                    for (k, l) in g.wavelengths_m.iter().enumerate() {
                        positive(&f(&format!("wavelengths_m[{k}]")), *l)?;
                    }
                    positive(&f("hop_dwell_s"), g.hop_dwell_s)?;
                    positive(&f("pair_interval_s"), g.pair_interval_s)?;
                    crate::schema::non_negative(&f("phase_sigma_rad"), g.phase_sigma_rad)?;
                    crate::schema::non_negative(&f("phase_resolution_rad"), g.phase_resolution_rad)?;
                    if !(0.0..=15.0).contains(&g.q_initial) {
                        return Err(InputError::field(
                            f("q_initial"),
                            format!("must be in [0, 15], got {}", g.q_initial),
                        ));
                    }
                    if !(g.q_step > 0.0 && g.q_step <= 1.0) {
                        return Err(InputError::field(f("q_step"), format!("must be in (0, 1], got {}", g.q_step)));
                    }
                }
            }
        }
        if self.layouts.is_empty() {
            return Err(InputError::field("study.layouts", "must list at least one tag layout"));
        }
        check_names("study.layouts", "layout", self.layouts.iter().map(LayoutSpec::name))?;
        for (i, l) in self.layouts.iter().enumerate() {
            let f = |s: &str| format!("study.layouts[{i}].{s}");
            match l {
                LayoutSpec::Tags { tags, .. } => {
                    if tags.is_empty() {
                        return Err(InputError::field(f("tags"), "must list at least one tag"));
                    }
                    for (k, t) in tags.iter().enumerate() {
                        if !(t[0].is_finite() && t[1].is_finite()) {
                            return Err(InputError::field(f(&format!("tags[{k}]")), "must be finite"));
                        }
                    }
                }
                LayoutSpec::Grid { spacing_m, .. } => positive(&f("spacing_m"), *spacing_m)?,
            }
        }
        check_names("study.trajectories", "trajectory", self.trajectories.iter().map(TrajectorySpec::name))?;
        for (i, t) in self.trajectories.iter().enumerate() {
            let f = |s: &str| format!("study.trajectories[{i}].{s}");
            match t {
                TrajectorySpec::Path { start, drive, .. } => {
                    if !start.is_finite() {
                        return Err(InputError::field(f("start"), "must be finite"));
                    }
                    if drive.starts_on_path() {
                        return Err(InputError::field(f("drive"), "a Replay drive has no start of its own to replace"));
                    }
                    drive.validate().map_err(|e| InputError::field(f("drive"), e.to_string()))?;
                }
                TrajectorySpec::Random { waypoints, speed_mps, margin_m, .. } => {
                    if *waypoints == 0 {
                        return Err(InputError::field(f("waypoints"), "must be at least 1"));
                    }
                    if *waypoints > MAX_RANDOM_WAYPOINTS {
                        return Err(InputError::field(
                            f("waypoints"),
                            format!("must be at most {MAX_RANDOM_WAYPOINTS}, got {waypoints}"),
                        ));
                    }
                    positive(&f("speed_mps"), *speed_mps)?;
                    crate::schema::non_negative(&f("margin_m"), *margin_m)?;
                }
            }
        }
        Ok(())
    }

    /// Checks what needs the world: every tag inside its bounds, a grid no coarser than the
    /// world, random paths with room inside their margin.
    pub(crate) fn validate_in(&self, world: &World) -> Result<(), InputError> {
        let b = world.map().bounds;
        let (w, h) = (b.max[0] - b.min[0], b.max[1] - b.min[1]);
        for (i, t) in self.trajectories.iter().enumerate() {
            if let TrajectorySpec::Random { margin_m, .. } = t
                && (2.0 * margin_m >= w || 2.0 * margin_m >= h)
            {
                return Err(InputError::field(
                    format!("study.trajectories[{i}].margin_m"),
                    format!("{margin_m} m leaves no room in world '{}' ({w} x {h} m)", world.name()),
                ));
            }
        }
        for (i, l) in self.layouts.iter().enumerate() {
            if let LayoutSpec::Grid { spacing_m, .. } = l {
                if *spacing_m > w || *spacing_m > h {
                    return Err(InputError::field(
                        format!("study.layouts[{i}].spacing_m"),
                        format!("{spacing_m} m is larger than world '{}' ({w} x {h} m)", world.name()),
                    ));
                }
                // Counted before the grid is made: a slip of the exponent must not fill memory.
                let tags = (w / spacing_m).floor() * (h / spacing_m).floor();
                if tags > MAX_GRID_TAGS {
                    return Err(InputError::field(
                        format!("study.layouts[{i}].spacing_m"),
                        format!(
                            "puts {tags:.0} tags on world '{}' ({w} x {h} m), more than {MAX_GRID_TAGS:.0}; \
                             use a larger spacing",
                            world.name()
                        ),
                    ));
                }
            }
            for (k, t) in l.tags(world).iter().enumerate() {
                if t[0] < b.min[0] || t[0] > b.max[0] || t[1] < b.min[1] || t[1] > b.max[1] {
                    return Err(InputError::field(
                        format!("study.layouts[{i}].tags[{k}]"),
                        format!(
                            "tag at ({}, {}) m is outside world '{}' (x in [{}, {}], y in [{}, {}])",
                            t[0],
                            t[1],
                            world.name(),
                            b.min[0],
                            b.max[0],
                            b.min[1],
                            b.max[1]
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// The rfid study's sections of the experiment reference.
pub const REFERENCE: &[Section] = &[
    RfidParams::REFERENCE,
    ReaderSpec::REFERENCE,
    MOUNT,
    BeamSpec::REFERENCE,
    ReaderModeSpec::REFERENCE,
    Gen2Spec::REFERENCE,
    LINK,
    LayoutSpec::REFERENCE,
    TrajectorySpec::REFERENCE,
];

impl RfidParams {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid",
        about: "RFID phase tracking (thesis ch. 7): encoders fused with the radial speeds of passive UHF tags. \
                `Rfid(...)`, with exactly one robot.",
        shape: Shape::Fields(&[
            Field::required("readers", "[study.rfid.reader, ...]", "", "The readers compared (at least one)."),
            Field::required("layouts", "[study.rfid.layout, ...]", "", "The tag layouts compared (at least one)."),
            Field::with_default(
                "trajectories",
                "[study.rfid.trajectory, ...]",
                "",
                "[]",
                "The paths driven, each replacing the robot's start and drive (none: the robot as written).",
            ),
            Field::required(
                "divergence_m",
                "number",
                "m",
                "A run diverged when its final position error exceeds this.",
            ),
            Field::with_default(
                "rank_threshold",
                "number",
                "",
                "1e-6",
                "Singular values of O (7.11) below this fraction of the largest count as zero, in (0, 1).",
            ),
        ]),
    };
}

impl ReaderSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid.reader",
        about: "A named reader: an entry of the rfid study's `readers: [...]`.",
        shape: Shape::Fields(&[
            Field::required("name", "string", "", "Name in outputs (letters, digits, `_`, `-`; unique)."),
            Field::with_default("mount", "sensor.rfid_mount", "", "()", "Where the antenna sits on the robot."),
            Field::optional(
                "range_max_m",
                "number",
                "m",
                "unlimited",
                "Read range (> 0; absent: unlimited, thesis 7.3.1).",
            ),
            Field::optional("beam", "study.rfid.beam", "", "every direction", "The antenna's beam."),
            Field::required("mode", "study.rfid.reader.mode", "", "How tags are read."),
            Field::with_default(
                "input_noise_in_r",
                "bool",
                "",
                "false",
                "The filter's R also carries the encoders' noise on every predicted radial speed.",
            ),
        ]),
    };
}

const MOUNT: Section = Section {
    name: "sensor.rfid_mount",
    about: "Where the reader antenna sits on the robot, body frame (default: the rear-axle mid-point, Fig. 7.1).",
    shape: Shape::Fields(&[
        Field::with_default("x_m", "number", "m", "0.0", "Forward offset from the rear-axle mid-point."),
        Field::with_default("y_m", "number", "m", "0.0", "Leftward offset from the rear-axle mid-point."),
    ]),
};

impl BeamSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid.beam",
        about: "The antenna's beam in the body frame: tags outside it are not read.",
        shape: Shape::Fields(&[
            Field::with_default("boresight_rad", "number", "rad", "0.0", "Boresight from the robot's heading."),
            Field::required("half_width_rad", "number", "rad", "Half the full beam width, in (0, pi]."),
        ]),
    };
}

impl ReaderModeSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid.reader.mode",
        about: "How a reader reads: the thesis's idealisation or an EPC Gen2 reader.",
        shape: Shape::Variants(&[
            Variant::fields(
                "Ideal",
                &[Field::required(
                    "sigma_mps",
                    "number",
                    "m/s",
                    "Standard deviation of a radial speed (thesis: 0.05).",
                )],
                "Thesis 7.3: every tag in range at every encoder sample, radial speed with Gaussian noise.",
            ),
            Variant::section(
                "Gen2",
                "study.rfid.gen2",
                "EPC Gen2 inventory rounds (Q-algorithm), phases, pairs unwrapped into radial speeds.",
            ),
        ]),
    };
}

impl Gen2Spec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid.gen2",
        about: "An EPC Gen2 reader: `Gen2(...)` of a reader's mode.",
        shape: Shape::Fields(&[
            Field::with_default(
                "link",
                "sensor.gen2_link",
                "",
                "(tari_us: 6.25, blf_khz: 640.0, encoding: Fm0)",
                "Air link (Tari, BLF, encoding).",
            ),
            Field::with_default(
                "wavelengths_m",
                "[number, ...]",
                "m",
                "[0.3463006330137461, 0.3460607849474778, 0.3458212688891452, 0.3455820841498559]",
                "Wavelength of each hop channel (default the four ETSI channels 865.7-867.5 MHz).",
            ),
            Field::with_default("hop_dwell_s", "number", "s", "4.0", "Time on a channel before hopping (ETSI dwell)."),
            Field::with_default("phase_sigma_rad", "number", "rad", "0.1", "Phase noise."),
            Field::with_default(
                "phase_resolution_rad",
                "number",
                "rad",
                "0.0015339807878856412",
                "Phase resolution (2 pi / 4096, Impinj's 12 bits).",
            ),
            Field::with_default(
                "pair_interval_s",
                "number",
                "s",
                "0.04",
                "Shortest time between the two reads of a radial-speed pair.",
            ),
            Field::with_default("q_initial", "number", "", "4.0", "Initial Q_fp of the Q-algorithm, in [0, 15]."),
            Field::with_default("q_step", "number", "", "0.3", "Q-algorithm step C, in (0, 1]."),
        ]),
    };
}

const LINK: Section = Section {
    name: "sensor.gen2_link",
    about: "The EPC Gen2 air link of a reader: what sets the length of every inventory slot (default when \
            omitted: Tari 6.25 us, BLF 640 kHz, FM0).",
    shape: Shape::Fields(&[
        Field::required("tari_us", "number", "us", "Reader data-0 symbol (6.25, 12.5 or 25)."),
        Field::required("blf_khz", "number", "kHz", "Backscatter link frequency (40-640)."),
        Field::required("encoding", "Fm0 | Miller2 | Miller4 | Miller8", "", "The tags' encoding."),
    ]),
};

impl LayoutSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid.layout",
        about: "A named set of tags: an entry of the rfid study's `layouts: [...]`.",
        shape: Shape::Variants(&[
            Variant::fields(
                "Tags",
                &[
                    Field::required("name", "string", "", "Name in outputs."),
                    Field::required("tags", "[(x, y), ...]", "m", "Tag positions (inside the world)."),
                ],
                "Tags at listed positions.",
            ),
            Variant::fields(
                "Grid",
                &[
                    Field::required("name", "string", "", "Name in outputs."),
                    Field::required(
                        "spacing_m",
                        "number",
                        "m",
                        "Distance between adjacent tags (no larger than the world, at most 100000 tags).",
                    ),
                ],
                "A square grid centred in the world's bounds (thesis 7.3.2).",
            ),
        ]),
    };
}

impl TrajectorySpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid.trajectory",
        about: "A named path: an entry of the rfid study's `trajectories: [...]`.",
        shape: Shape::Variants(&[
            Variant::fields(
                "Path",
                &[
                    Field::required("name", "string", "", "Name in outputs."),
                    Field::required("start", "pose", "", "True initial pose."),
                    Field::required("drive", "drive", "", "How it moves (not `Replay`)."),
                ],
                "A given start and drive.",
            ),
            Variant::fields(
                "Random",
                &[
                    Field::required("name", "string", "", "Name in outputs."),
                    Field::required("waypoints", "integer", "", "Random points after the start (1 to 10000)."),
                    Field::required("speed_mps", "number", "m/s", "Peak speed of the Waypoints drive."),
                    Field::required("margin_m", "number", "m", "Distance kept from the world's bounds."),
                ],
                "A new random path in every run (thesis 7.3.2): random waypoints inside the world's bounds.",
            ),
        ]),
    };
}
