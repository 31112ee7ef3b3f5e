//! The rfid study's parameters as an experiment writes them, and their validation.

use crate::error::InputError;
use crate::schema::{Experiment, check_file_name, positive};
use locus_robots::drives::DriveSpec;
use locus_sensors::rfid::AntennaMount;
use locus_worlds::{Pose, World};
use serde::{Deserialize, Serialize};

/// Parameters of the rfid study.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RfidParams {
    /// The reader every robot carries.
    pub reader: ReaderSpec,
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
#[serde(deny_unknown_fields)]
pub struct LayoutSpec {
    /// Name in outputs.
    pub name: String,
    /// Tag positions `(x, y)`, m.
    pub tags: Vec<[f64; 2]>,
}

/// A named path: where the robot starts and how it drives.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectorySpec {
    /// Name in outputs.
    pub name: String,
    /// True initial pose.
    pub start: Pose,
    /// How it moves.
    pub drive: DriveSpec,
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
        let r = &self.reader;
        r.mount.validate().map_err(|e| InputError::field(format!("study.reader.mount.{}", e.field), e.message))?;
        if let Some(range) = r.range_max_m {
            positive("study.reader.range_max_m", range)?;
        }
        if let Some(b) = r.beam {
            if !b.boresight_rad.is_finite() {
                return Err(InputError::field("study.reader.beam.boresight_rad", "must be finite"));
            }
            if !(b.half_width_rad > 0.0 && b.half_width_rad <= std::f64::consts::PI) {
                return Err(InputError::field(
                    "study.reader.beam.half_width_rad",
                    format!("must be in (0, pi], got {}", b.half_width_rad),
                ));
            }
        }
        match &r.mode {
            ReaderModeSpec::Ideal { sigma_mps } => positive("study.reader.mode.sigma_mps", *sigma_mps)?,
            ReaderModeSpec::Gen2(g) => {
                let f = |s: &str| format!("study.reader.mode.{s}");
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
                    return Err(InputError::field(f("q_initial"), format!("must be in [0, 15], got {}", g.q_initial)));
                }
                if !(g.q_step > 0.0 && g.q_step <= 1.0) {
                    return Err(InputError::field(f("q_step"), format!("must be in (0, 1], got {}", g.q_step)));
                }
            }
        }
        if self.layouts.is_empty() {
            return Err(InputError::field("study.layouts", "must list at least one tag layout"));
        }
        for (i, l) in self.layouts.iter().enumerate() {
            let f = |s: &str| format!("study.layouts[{i}].{s}");
            check_file_name(&f("name"), &l.name)?;
            if self.layouts[..i].iter().any(|o| o.name == l.name) {
                return Err(InputError::field(f("name"), format!("layout name {:?} is used twice", l.name)));
            }
            if l.tags.is_empty() {
                return Err(InputError::field(f("tags"), "must list at least one tag"));
            }
            for (k, t) in l.tags.iter().enumerate() {
                if !(t[0].is_finite() && t[1].is_finite()) {
                    return Err(InputError::field(f(&format!("tags[{k}]")), "must be finite"));
                }
            }
        }
        for (i, t) in self.trajectories.iter().enumerate() {
            let f = |s: &str| format!("study.trajectories[{i}].{s}");
            check_file_name(&f("name"), &t.name)?;
            if self.trajectories[..i].iter().any(|o| o.name == t.name) {
                return Err(InputError::field(f("name"), format!("trajectory name {:?} is used twice", t.name)));
            }
            if !t.start.is_finite() {
                return Err(InputError::field(f("start"), "must be finite"));
            }
            if t.drive.starts_on_path() {
                return Err(InputError::field(f("drive"), "a Replay drive has no start of its own to replace"));
            }
            t.drive.validate().map_err(|e| InputError::field(f("drive"), e.to_string()))?;
        }
        Ok(())
    }

    /// Checks what needs the world: every tag inside its bounds.
    pub(crate) fn validate_in(&self, world: &World) -> Result<(), InputError> {
        let b = world.map().bounds;
        for (i, l) in self.layouts.iter().enumerate() {
            for (k, t) in l.tags.iter().enumerate() {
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
