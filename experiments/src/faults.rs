//! Faults as an experiment writes them (`faults: [...]`), their validation, and the engine's
//! [`FaultPlan`] they become (see [`locus_engine::faults`] for what each does and what a
//! told filter knows).

use crate::error::InputError;
use locus_engine::{Fault, FaultKind, FaultPlan, Window};
use locus_sensors::reference::{Field, Section, Shape, Variant};
use locus_worlds::World;
use serde::{Deserialize, Serialize};

/// Largest number of faults an experiment may list.
pub const MAX_FAULTS: usize = locus_engine::faults::MAX_FAULTS;
/// Largest number of anchors, robots or landmarks a fault may list.
const MAX_LISTED: usize = 1024;
/// Largest time a window may name, s (a year: far beyond any run, and exact in nanoseconds).
const MAX_TIME_S: f64 = 3.2e7;

/// One fault of the experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum FaultSpec {
    /// Anchors that answer nothing.
    AnchorOutage {
        /// Anchor names.
        anchors: Vec<String>,
        /// Start, s (default 0).
        #[serde(default)]
        from_s: f64,
        /// End, s (default: the end of the run).
        #[serde(default)]
        to_s: Option<f64>,
        /// Robots concerned (default: every robot).
        #[serde(default)]
        robots: Option<Vec<String>>,
    },
    /// Ranges to these anchors biased and noisier.
    NlosBurst {
        /// Anchor names.
        anchors: Vec<String>,
        /// Bias added to each range, m.
        bias_m: f64,
        /// Standard deviation of extra noise, m (default 0).
        #[serde(default)]
        sigma_m: f64,
        /// Start, s (default 0).
        #[serde(default)]
        from_s: f64,
        /// End, s.
        #[serde(default)]
        to_s: Option<f64>,
        /// Robots concerned.
        #[serde(default)]
        robots: Option<Vec<String>>,
    },
    /// Every UWB frame lost with a probability.
    RadioInterference {
        /// In [0, 1].
        loss_probability: f64,
        /// Start, s (default 0).
        #[serde(default)]
        from_s: f64,
        /// End, s.
        #[serde(default)]
        to_s: Option<f64>,
        /// Robots concerned.
        #[serde(default)]
        robots: Option<Vec<String>>,
    },
    /// A region where the wheels slip.
    SlipZone {
        /// The region.
        region: RegionSpec,
        /// Share of the wheels' travel the body does not make, in [0, 0.9].
        slip: f64,
        /// Start, s (default 0).
        #[serde(default)]
        from_s: f64,
        /// End, s.
        #[serde(default)]
        to_s: Option<f64>,
        /// Robots concerned.
        #[serde(default)]
        robots: Option<Vec<String>>,
    },
    /// The cameras see nothing.
    CameraBlackout {
        /// Start, s (default 0).
        #[serde(default)]
        from_s: f64,
        /// End, s.
        #[serde(default)]
        to_s: Option<f64>,
        /// Robots concerned.
        #[serde(default)]
        robots: Option<Vec<String>>,
    },
    /// Landmarks that cannot be seen.
    LandmarkOcclusion {
        /// Landmark indices.
        landmarks: Vec<u32>,
        /// Start, s (default 0).
        #[serde(default)]
        from_s: f64,
        /// End, s.
        #[serde(default)]
        to_s: Option<f64>,
        /// Robots concerned.
        #[serde(default)]
        robots: Option<Vec<String>>,
    },
    /// A robot held still, as by a collision.
    CollisionStop {
        /// The robot's name.
        robot: String,
        /// When it is stopped, s.
        at_s: f64,
        /// For how long, s.
        duration_s: f64,
    },
}

/// A region of the world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum RegionSpec {
    /// An axis-aligned rectangle.
    Rect {
        /// Lower-left corner `[x, y]`, m.
        min: [f64; 2],
        /// Upper-right corner `[x, y]`, m.
        max: [f64; 2],
    },
    /// A simple polygon, vertices `[x, y]` in order, m.
    Polygon(Vec<[f64; 2]>),
}

/// The fields every windowed fault has, after its own.
macro_rules! windowed {
    ($($own:expr),* $(,)?) => {
        &[
            $($own,)*
            Field::with_default("from_s", "number", "s", "0", "Start of the window."),
            Field::optional("to_s", "number", "s", "the end of the run", "End of the window (after from_s)."),
            Field::optional("robots", "[string, ...]", "", "every robot", "Names of the robots it concerns."),
        ]
    };
}

impl FaultSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "fault",
        about: "A fault injected into every run: an entry of `faults: [...]` (the tracking study; a variant's \
                `faults:` says whether its filters are told). Active over [from_s, to_s).",
        shape: Shape::Variants(&[
            Variant::fields(
                "AnchorOutage",
                windowed![Field::required("anchors", "[string, ...]", "", "Names of the silent anchors.")],
                "The anchors answer nothing: polls (and DS-TWR finals) to them are lost.",
            ),
            Variant::fields(
                "NlosBurst",
                windowed![
                    Field::required("anchors", "[string, ...]", "", "Names of the anchors concerned."),
                    Field::required("bias_m", "number", "m", "Added to each of their ranges, in [0, 100]."),
                    Field::with_default("sigma_m", "number", "m", "0.0", "Extra range noise (1 sigma), in [0, 100]."),
                ],
                "Ranges to the anchors get + bias_m + N(0, sigma_m^2).",
            ),
            Variant::fields(
                "RadioInterference",
                windowed![Field::required("loss_probability", "number", "", "In [0, 1].")],
                "Every frame of the robots' exchanges is lost with this probability.",
            ),
            Variant::fields(
                "SlipZone",
                windowed![
                    Field::required("region", "fault.region", "", "Where the wheels slip (inside the world)."),
                    Field::required(
                        "slip",
                        "number",
                        "",
                        "Share of the wheels' travel the body does not make, in [0, 0.9]: encoders read 1/(1-slip) of the true motion.",
                    ),
                ],
                "A wet floor: inside the region the encoders over-read the body's motion.",
            ),
            Variant::fields(
                "CameraBlackout",
                windowed![],
                "The robots' cameras see nothing (needs robots with cameras).",
            ),
            Variant::fields(
                "LandmarkOcclusion",
                windowed![Field::required("landmarks", "[integer, ...]", "", "Indices of the hidden landmarks.")],
                "The landmarks cannot be seen (needs robots with cameras).",
            ),
            Variant::fields(
                "CollisionStop",
                &[
                    Field::required("robot", "string", "", "The robot's name."),
                    Field::required("at_s", "number", "s", "When it is stopped."),
                    Field::required("duration_s", "number", "s", "For how long (> 0)."),
                ],
                "The robot's body is held still (its commands ignored); the encoders read the true, zero, motion.",
            ),
        ]),
    };
}

impl RegionSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "fault.region",
        about: "A region of the world: `region:` of a slip zone.",
        shape: Shape::Variants(&[
            Variant::fields(
                "Rect",
                &[
                    Field::required("min", "(x, y)", "m", "Lower-left corner."),
                    Field::required("max", "(x, y)", "m", "Upper-right corner."),
                ],
                "An axis-aligned rectangle.",
            ),
            Variant::value("Polygon", "[(x, y), ...]", "A simple polygon: 3 to 256 vertices, in order."),
        ]),
    };

    /// Its polygon.
    pub fn polygon(&self) -> Vec<[f64; 2]> {
        match self {
            RegionSpec::Rect { min, max } => vec![*min, [max[0], min[1]], *max, [min[0], max[1]]],
            RegionSpec::Polygon(p) => p.clone(),
        }
    }
}

/// The window fields and robot selection of a fault, whatever its kind.
struct Common<'a> {
    from_s: Option<f64>,
    to_s: Option<f64>,
    robots: Option<&'a [String]>,
}

impl FaultSpec {
    fn common(&self) -> Common<'_> {
        match self {
            FaultSpec::AnchorOutage { from_s, to_s, robots, .. }
            | FaultSpec::NlosBurst { from_s, to_s, robots, .. }
            | FaultSpec::RadioInterference { from_s, to_s, robots, .. }
            | FaultSpec::SlipZone { from_s, to_s, robots, .. }
            | FaultSpec::CameraBlackout { from_s, to_s, robots }
            | FaultSpec::LandmarkOcclusion { from_s, to_s, robots, .. } => {
                Common { from_s: Some(*from_s), to_s: *to_s, robots: robots.as_deref() }
            }
            FaultSpec::CollisionStop { at_s, duration_s, .. } => {
                Common { from_s: Some(*at_s), to_s: Some(at_s + duration_s), robots: None }
            }
        }
    }

    /// Whether it names robots (a selection, or a collision stop's robot).
    pub fn names_robots(&self) -> bool {
        matches!(self, FaultSpec::CollisionStop { .. }) || self.common().robots.is_some()
    }

    /// Whether it acts on a camera.
    pub fn is_camera_fault(&self) -> bool {
        matches!(self, FaultSpec::CameraBlackout { .. } | FaultSpec::LandmarkOcclusion { .. })
    }
}

fn time_s(field: &str, v: f64) -> Result<(), InputError> {
    if !(v.is_finite() && (0.0..=MAX_TIME_S).contains(&v)) {
        return Err(InputError::field(field, format!("must be a time in [0, {MAX_TIME_S}] s, got {v}")));
    }
    Ok(())
}

fn listed(field: &str, n: usize) -> Result<(), InputError> {
    if n == 0 || n > MAX_LISTED {
        return Err(InputError::field(field, format!("must list 1 to {MAX_LISTED} entries, got {n}")));
    }
    Ok(())
}

/// Checks every fault against what needs no world: windows, probabilities, slips, sizes, and
/// the robot names against `robot_names`.
pub fn validate(faults: &[FaultSpec], robot_names: &[&str]) -> Result<(), InputError> {
    if faults.len() > MAX_FAULTS {
        return Err(InputError::field("faults", format!("at most {MAX_FAULTS} faults, got {}", faults.len())));
    }
    for (k, f) in faults.iter().enumerate() {
        let at = |s: &str| format!("faults[{k}].{s}");
        let c = f.common();
        if let FaultSpec::CollisionStop { robot, at_s, duration_s } = f {
            time_s(&at("at_s"), *at_s)?;
            if !(duration_s.is_finite() && *duration_s > 0.0 && *duration_s <= MAX_TIME_S) {
                return Err(InputError::field(
                    at("duration_s"),
                    format!("must be in (0, {MAX_TIME_S}] s, got {duration_s}"),
                ));
            }
            if !robot_names.contains(&robot.as_str()) {
                return Err(InputError::field(at("robot"), format!("no robot is named {robot:?}")));
            }
        } else {
            if let Some(v) = c.from_s {
                time_s(&at("from_s"), v)?;
            }
            if let Some(v) = c.to_s {
                time_s(&at("to_s"), v)?;
                let from = c.from_s.unwrap_or(0.0);
                if v <= from {
                    return Err(InputError::field(at("to_s"), format!("must be after from_s ({from} s), got {v}")));
                }
            }
        }
        if let Some(r) = c.robots {
            listed(&at("robots"), r.len())?;
            if let Some(bad) = r.iter().find(|n| !robot_names.contains(&n.as_str())) {
                return Err(InputError::field(at("robots"), format!("no robot is named {bad:?}")));
            }
        }
        match f {
            FaultSpec::AnchorOutage { anchors, .. } => listed(&at("anchors"), anchors.len())?,
            FaultSpec::NlosBurst { anchors, bias_m, sigma_m, .. } => {
                listed(&at("anchors"), anchors.len())?;
                for (name, v) in [("bias_m", *bias_m), ("sigma_m", *sigma_m)] {
                    if !(v.is_finite() && (0.0..=100.0).contains(&v)) {
                        return Err(InputError::field(at(name), format!("must be in [0, 100] m, got {v}")));
                    }
                }
            }
            FaultSpec::RadioInterference { loss_probability: p, .. } => {
                if !(0.0..=1.0).contains(p) {
                    return Err(InputError::field(at("loss_probability"), format!("must be in [0, 1], got {p}")));
                }
            }
            FaultSpec::SlipZone { region, slip, .. } => {
                if !(0.0..=0.9).contains(slip) {
                    return Err(InputError::field(at("slip"), format!("must be in [0, 0.9], got {slip}")));
                }
                let poly = region.polygon();
                let max = locus_engine::faults::MAX_POLYGON_VERTICES;
                if poly.len() < 3 || poly.len() > max {
                    return Err(InputError::field(
                        at("region"),
                        format!("a polygon needs 3 to {max} vertices, got {}", poly.len()),
                    ));
                }
                if poly.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(InputError::field(at("region"), "vertices must be finite"));
                }
                if let RegionSpec::Rect { min, max } = region
                    && !(min[0] < max[0] && min[1] < max[1])
                {
                    return Err(InputError::field(at("region"), "a Rect needs min < max in x and in y"));
                }
            }
            FaultSpec::LandmarkOcclusion { landmarks, .. } => listed(&at("landmarks"), landmarks.len())?,
            FaultSpec::CameraBlackout { .. } | FaultSpec::CollisionStop { .. } => {}
        }
    }
    Ok(())
}

/// The engine's plan of `faults` in `world` (anchor names resolved, regions checked inside
/// the world's bounds), robots named as in `robot_names` (their simulation indices), filters
/// not told.
pub fn plan(faults: &[FaultSpec], world: &World, robot_names: &[&str]) -> Result<FaultPlan, InputError> {
    let mut out = Vec::with_capacity(faults.len());
    for (k, f) in faults.iter().enumerate() {
        let at = |s: &str| format!("faults[{k}].{s}");
        let anchors = |names: &[String]| -> Result<Vec<usize>, InputError> {
            names
                .iter()
                .map(|n| {
                    world.anchors().iter().position(|a| &a.name == n).ok_or_else(|| {
                        let known: Vec<&str> = world.anchors().iter().map(|a| a.name.as_str()).collect();
                        InputError::field(
                            at("anchors"),
                            format!("world '{}' has no anchor {n:?} (its anchors: {})", world.name(), known.join(", ")),
                        )
                    })
                })
                .collect()
        };
        let index = |n: &String| robot_names.iter().position(|r| r == n).unwrap_or(usize::MAX);
        let c = f.common();
        let window = Window {
            from_ns: (c.from_s.unwrap_or(0.0) * 1e9).round() as u64,
            to_ns: c.to_s.map_or(u64::MAX, |s| (s * 1e9).round() as u64),
        };
        let mut robots = c.robots.map(|r| r.iter().map(index).collect::<Vec<_>>());
        let kind = match f {
            FaultSpec::AnchorOutage { anchors: a, .. } => FaultKind::AnchorOutage { anchors: anchors(a)? },
            FaultSpec::NlosBurst { anchors: a, bias_m, sigma_m, .. } => {
                FaultKind::NlosBurst { anchors: anchors(a)?, bias_m: *bias_m, sigma_m: *sigma_m }
            }
            FaultSpec::RadioInterference { loss_probability, .. } => {
                FaultKind::RadioInterference { loss_probability: *loss_probability }
            }
            FaultSpec::SlipZone { region, slip, .. } => {
                let polygon = region.polygon();
                let b = world.bounds();
                if let Some(v) =
                    polygon.iter().find(|v| v[0] < b.min[0] || v[1] < b.min[1] || v[0] > b.max[0] || v[1] > b.max[1])
                {
                    return Err(InputError::field(
                        at("region"),
                        format!(
                            "vertex ({}, {}) lies outside the world's bounds [{}, {}] x [{}, {}] m",
                            v[0], v[1], b.min[0], b.max[0], b.min[1], b.max[1]
                        ),
                    ));
                }
                FaultKind::SlipZone { polygon, slip: *slip }
            }
            FaultSpec::CameraBlackout { .. } => FaultKind::CameraBlackout,
            FaultSpec::LandmarkOcclusion { landmarks, .. } => {
                FaultKind::LandmarkOcclusion { landmarks: landmarks.clone() }
            }
            FaultSpec::CollisionStop { robot, .. } => {
                robots = Some(vec![index(robot)]);
                FaultKind::CollisionStop
            }
        };
        out.push(Fault { kind, window, robots });
    }
    Ok(FaultPlan { faults: out, told: false })
}
