//! The placement study's parameters as an experiment writes them, and their validation.

use super::solver::ExactSolver;
use crate::error::InputError;
use crate::schema::{Experiment, WorldSource, positive};
use locus_robots::kinematics::Body;
use locus_sensors::reference::{Field, Section, Shape, Variant};
use serde::{Deserialize, Serialize};

/// Parameters of the placement study.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacementParams {
    /// Target uncertainty `xi`, m (thesis: 0.8); must be at least `u_p(N)`.
    pub xi_m: f64,
    /// The platform: its odometry model (a FriWalk: `E` and the period `t_s`).
    pub body: Body,
    /// The landmark camera (SDA, mount, miss probability, `N`).
    #[serde(default)]
    pub camera: locus_sensors::camera::ArucoCamera,
    /// An RGB-D camera measuring walls (thesis 4.6.1): clause generation propagates with an
    /// EKF that uses them.
    #[serde(default)]
    pub rgbd: Option<locus_sensors::rgbd::RgbdCamera>,
    /// With `rgbd`, also place without it (thesis Table 4.6's two rows).
    #[serde(default)]
    pub compare_without_rgbd: bool,
    /// Candidate lattice spacing, m (default: from the SDA's inscribed circle, so every
    /// pose sees a candidate where the floor allows).
    #[serde(default)]
    pub candidate_spacing_m: Option<f64>,
    /// Polygons where no landmark may be placed.
    #[serde(default)]
    pub no_landmark_zones: Vec<Vec<[f64; 2]>>,
    /// The paths the placement must serve.
    pub paths: PathSet,
    /// Held-out paths simulated with the chosen deployment (default: none; `Recorded` paths
    /// hold out their test split automatically).
    #[serde(default)]
    pub validation: Option<PathSet>,
    /// Cover counters n to place for (thesis Table 4.6: 1..7; default [1]).
    #[serde(default = "default_cover_counters")]
    pub cover_counters: Vec<u32>,
    /// With a miss probability: find the smallest n with 1 - zeta(m_i, n) > this for every
    /// path (thesis (4.8), nu_d).
    #[serde(default)]
    pub detection_confidence: Option<f64>,
    /// The solver of the exact minimum (default microlp; HiGHS needs the `highs` feature).
    #[serde(default)]
    pub exact_solver: ExactSolver,
    /// Branch-and-bound nodes the exact solver may explore per cover counter (default 2000):
    /// a deterministic budget, so the result is the same on any machine. When it runs out,
    /// the best cover found and the proven lower bound are reported.
    #[serde(default = "default_exact_node_limit")]
    pub exact_node_limit: u64,
    /// Sideways (add one, drop one) moves the local search may take per cover counter
    /// (default 200; 0 keeps only the improving moves).
    #[serde(default = "default_local_search_moves")]
    pub local_search_moves: usize,
    /// Which reduced problems are written as CPLEX LP files (default: the deployed counter's
    /// of every configuration).
    #[serde(default)]
    pub lp_files: LpFiles,
    /// Random-deployment densities (fractions of the candidates) for the baseline of thesis
    /// Fig. 4.5.
    #[serde(default)]
    pub random_fractions: Vec<f64>,
    /// Random deployments per density (default 50).
    #[serde(default = "default_random_repeats")]
    pub random_repeats: usize,
}

/// Which cover problems a placement writes as CPLEX LP files (`coverage_<config>_n<n>.lp`),
/// for checking the optimum with another solver.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum LpFiles {
    /// Per configuration, the problem of the cover counter it deploys: the smallest meeting
    /// `detection_confidence`, else the first listed.
    #[default]
    Deployed,
    /// Every configuration's problem for every listed cover counter (at the thesis's size
    /// each is tens of megabytes).
    All,
    /// None.
    Off,
}

fn default_cover_counters() -> Vec<u32> {
    vec![1]
}
fn default_exact_node_limit() -> u64 {
    2000
}
fn default_local_search_moves() -> usize {
    200
}
fn default_random_repeats() -> usize {
    50
}

/// The placement study's sections of the experiment reference.
pub const REFERENCE: &[Section] = &[PlacementParams::REFERENCE, PathSet::REFERENCE, PlannerEndpoints::REFERENCE];

impl PlacementParams {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.placement",
        about: "Landmark placement (thesis ch. 4): fewest ArUco landmarks keeping u_p <= xi along every path. \
                `Placement(...)`.",
        shape: Shape::Fields(&[
            Field::required("xi_m", "number", "m", "Target uncertainty `xi` (thesis: 0.8); at least u_p(N)."),
            Field::required("body", "body", "", "The platform's odometry model: a `FriWalk(...)`."),
            Field::with_default(
                "camera",
                "sensor.aruco",
                "",
                "()",
                "The landmark camera: SDA, mount, miss probability, `N`.",
            ),
            Field::optional(
                "rgbd",
                "sensor.rgbd",
                "",
                "no RGB-D",
                "An RGB-D camera measuring walls; clause generation then uses an EKF with it (thesis 4.6.1).",
            ),
            Field::with_default(
                "compare_without_rgbd",
                "bool",
                "",
                "false",
                "With `rgbd`, also place without it (thesis Table 4.6's two rows).",
            ),
            Field::optional(
                "candidate_spacing_m",
                "number",
                "m",
                "from the SDA",
                "Candidate lattice spacing, >= 0.05 (absent: from the SDA's inscribed circle).",
            ),
            Field::with_default(
                "no_landmark_zones",
                "[[(x, y), ...], ...]",
                "m",
                "[]",
                "Polygons (at least 3 points each) where no landmark may be placed.",
            ),
            Field::required("paths", "study.placement.paths", "", "The paths the placement must serve."),
            Field::optional(
                "validation",
                "study.placement.paths",
                "",
                "none",
                "Held-out paths simulated with the chosen deployment (`Recorded` paths hold out their own).",
            ),
            Field::with_default(
                "cover_counters",
                "[integer, ...]",
                "",
                "[1]",
                "Cover counters n to place for, each 1 to 100 (thesis Table 4.6: 1..7).",
            ),
            Field::optional(
                "detection_confidence",
                "number",
                "",
                "not used",
                "With misses: find the smallest n with 1 - zeta(m_i, n) above this on every path (thesis (4.8)).",
            ),
            Field::with_default(
                "exact_solver",
                "Microlp | Highs",
                "",
                "Microlp",
                "Solver of the exact minimum: pure-Rust microlp, or HiGHS (build with `--features highs`).",
            ),
            Field::with_default(
                "exact_node_limit",
                "integer",
                "",
                "2000",
                "Branch-and-bound nodes per cover counter (1 to 10000000): a budget independent of the machine.",
            ),
            Field::with_default(
                "local_search_moves",
                "integer",
                "",
                "200",
                "Sideways swaps of the local search per cover counter (0 to 100000).",
            ),
            Field::with_default(
                "lp_files",
                "Deployed | All | Off",
                "",
                "Deployed",
                "Which reduced problems are written as CPLEX LP files: each configuration's deployed counter, all, none.",
            ),
            Field::with_default(
                "random_fractions",
                "[number, ...]",
                "",
                "[]",
                "Random-deployment densities, fractions of the candidates in (0, 1] (baseline of thesis Fig. 4.5).",
            ),
            Field::with_default("random_repeats", "integer", "", "50", "Random deployments per density (1 to 10000)."),
        ]),
    };
}

/// Where a placement study's paths come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum PathSet {
    /// Planner paths between random points of two different rooms (thesis 4.4.1), or of the
    /// free floor, or between given goals (worlds without rooms, e.g. occupancy maps).
    Planner {
        /// Number of paths.
        count: usize,
        /// Cruise speed, m/s (default 1.0).
        #[serde(default = "default_walk_mps")]
        speed_mps: f64,
        /// Seed offset from the experiment seed (validation sets use another one).
        #[serde(default)]
        seed_offset: u64,
        /// Where the paths start and end (default: two different rooms).
        #[serde(default)]
        endpoints: PlannerEndpoints,
    },
    /// Straight paths along a corridor room, both directions, uniformly spaced (thesis 4.6.3).
    Corridor {
        /// Number of paths.
        count: usize,
        /// The corridor room of the world (default "corridor").
        #[serde(default = "default_corridor_room")]
        room: String,
        /// Distance kept from the walls and the ends, m (default 0.5).
        #[serde(default = "default_margin_m")]
        margin_m: f64,
        /// Cruise speed, m/s (default 1.0).
        #[serde(default = "default_walk_mps")]
        speed_mps: f64,
    },
    /// Social-force pedestrians walking the corridor in both directions (thesis 4.4).
    SocialForce {
        /// Number of paths.
        count: usize,
        /// The corridor room (default "corridor").
        #[serde(default = "default_corridor_room")]
        room: String,
        /// Seed offset from the experiment seed.
        #[serde(default)]
        seed_offset: u64,
    },
    /// The world's recorded paths (an EWAP dataset), split into `train` paths to place for
    /// and the rest held out for validation (thesis 4.4.2: 288 and 72).
    Recorded {
        /// Paths to place for; the others are the validation set.
        train: usize,
    },
}

/// Where planner paths start and end.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum PlannerEndpoints {
    /// Random points of two different rooms of the world, routed through their doors.
    #[default]
    Rooms,
    /// Random points of the free floor the robot can travel, at least `min_distance_m` apart
    /// (for worlds without rooms, e.g. an occupancy map).
    FreeSpace {
        /// Smallest distance between start and goal, m (default 3.0).
        #[serde(default = "default_min_distance_m")]
        min_distance_m: f64,
    },
    /// Two different points of this list (stations, shelves, docks), at least two.
    Goals(Vec<[f64; 2]>),
}

fn default_min_distance_m() -> f64 {
    3.0
}

impl PlannerEndpoints {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.placement.paths.endpoints",
        about: "Where planner paths start and end: `endpoints:` of `Planner(...)`.",
        shape: Shape::Variants(&[
            Variant::unit("Rooms", "Random points of two different rooms, routed through their doors (thesis 4.4.1)."),
            Variant::fields(
                "FreeSpace",
                &[Field::with_default(
                    "min_distance_m",
                    "number",
                    "m",
                    "3.0",
                    "Smallest distance between start and goal (>= 0).",
                )],
                "Random points of the free floor the robot can travel, 0.4 m from any solid (worlds without rooms, \
                 e.g. `RosMap`).",
            ),
            Variant::value(
                "Goals",
                "[(x, y), ...]",
                "Two different points of this list (at least two, each 0.4 m from any solid), e.g. stations and docks.",
            ),
        ]),
    };

    /// The path generator's form.
    pub(crate) fn to_pathgen(&self) -> locus_worlds::pathgen::Endpoints {
        match self {
            PlannerEndpoints::Rooms => locus_worlds::pathgen::Endpoints::Rooms,
            PlannerEndpoints::FreeSpace { min_distance_m } => {
                locus_worlds::pathgen::Endpoints::FreeSpace { min_distance_m: *min_distance_m }
            }
            PlannerEndpoints::Goals(g) => locus_worlds::pathgen::Endpoints::Goals(g.clone()),
        }
    }
}

fn default_walk_mps() -> f64 {
    1.0
}
fn default_corridor_room() -> String {
    "corridor".into()
}
fn default_margin_m() -> f64 {
    0.5
}

impl PathSet {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.placement.paths",
        about: "Where a placement study's paths come from: `paths:` and `validation:` of the study.",
        shape: Shape::Variants(&[
            Variant::fields(
                "Planner",
                &[
                    Field::required("count", "integer", "", "Number of paths (1 to 100000)."),
                    Field::with_default("speed_mps", "number", "m/s", "1.0", "Cruise speed."),
                    Field::with_default(
                        "seed_offset",
                        "integer",
                        "",
                        "0",
                        "Offset from the experiment seed (give validation sets another).",
                    ),
                    Field::with_default(
                        "endpoints",
                        "study.placement.paths.endpoints",
                        "",
                        "Rooms",
                        "Where the paths start and end.",
                    ),
                ],
                "Planner paths between random points of two different rooms (thesis 4.4.1), of the free floor, or \
                 between given goals.",
            ),
            Variant::fields(
                "Corridor",
                &[
                    Field::required("count", "integer", "", "Number of paths (1 to 100000)."),
                    Field::with_default("room", "string", "", "\"corridor\"", "The corridor room of the world."),
                    Field::with_default("margin_m", "number", "m", "0.5", "Distance kept from the walls and the ends."),
                    Field::with_default("speed_mps", "number", "m/s", "1.0", "Cruise speed."),
                ],
                "Straight paths along a corridor room, both directions, uniformly spaced (thesis 4.6.3).",
            ),
            Variant::fields(
                "SocialForce",
                &[
                    Field::required("count", "integer", "", "Number of paths (1 to 100000)."),
                    Field::with_default("room", "string", "", "\"corridor\"", "The corridor room of the world."),
                    Field::with_default("seed_offset", "integer", "", "0", "Offset from the experiment seed."),
                ],
                "Social-force pedestrians walking the corridor in both directions (thesis 4.4).",
            ),
            Variant::fields(
                "Recorded",
                &[Field::required("train", "integer", "", "Paths to place for; the others are the validation set.")],
                "The recorded paths of an `Ewap` world, split into training and validation (thesis 4.4.2: 288 and 72).",
            ),
        ]),
    };
}

impl PlacementParams {
    /// Checks every value that does not need the world; `exp` is the experiment around it.
    pub(crate) fn validate(&self, exp: &Experiment) -> Result<(), InputError> {
        let p = self;
        positive("study.xi_m", p.xi_m)?;
        p.body.validate().map_err(|e| InputError::field(format!("study.body.{}", e.field), e.message))?;
        if !matches!(p.body, Body::FriWalk(_)) {
            return Err(InputError::field(
                "study.body",
                "the placement study models the FriWalk (thesis 4.1.2): use `FriWalk(...)`",
            ));
        }
        p.camera.validate().map_err(|e| InputError::field(format!("study.camera.{}", e.field), e.message))?;
        if let Some(r) = &p.rgbd {
            r.validate().map_err(|e| InputError::field(format!("study.rgbd.{}", e.field), e.message))?;
        }
        if p.compare_without_rgbd && p.rgbd.is_none() {
            return Err(InputError::field("study.compare_without_rgbd", "needs an `rgbd` camera to compare against"));
        }
        check_xi("study.xi_m", p.xi_m, &p.camera)?;
        if let Some(s) = p.candidate_spacing_m {
            check_candidate_spacing("study.candidate_spacing_m", s)?;
        }
        for (i, z) in p.no_landmark_zones.iter().enumerate() {
            if z.len() < 3 || z.iter().flatten().any(|v| !v.is_finite()) {
                return Err(InputError::field(
                    format!("study.no_landmark_zones[{i}]"),
                    "must be a polygon of at least 3 finite points",
                ));
            }
        }
        let check_set = |field: &str, set: &PathSet| -> Result<(), InputError> {
            let count = match set {
                PathSet::Planner { count, speed_mps, endpoints, .. } => {
                    positive(&format!("{field}.speed_mps"), *speed_mps)?;
                    match endpoints {
                        PlannerEndpoints::Rooms => {}
                        PlannerEndpoints::FreeSpace { min_distance_m } => {
                            crate::schema::non_negative(&format!("{field}.endpoints.min_distance_m"), *min_distance_m)?
                        }
                        PlannerEndpoints::Goals(goals) => {
                            if goals.len() < 2 {
                                return Err(InputError::field(
                                    format!("{field}.endpoints"),
                                    format!("needs at least two goals, got {}", goals.len()),
                                ));
                            }
                            if let Some(i) = goals.iter().position(|g| !(g[0].is_finite() && g[1].is_finite())) {
                                return Err(InputError::field(format!("{field}.endpoints[{i}]"), "must be finite"));
                            }
                        }
                    }
                    *count
                }
                PathSet::Corridor { count, speed_mps, .. } => {
                    positive(&format!("{field}.speed_mps"), *speed_mps)?;
                    *count
                }
                PathSet::SocialForce { count, .. } => *count,
                PathSet::Recorded { train } => {
                    if !matches!(exp.world, WorldSource::Ewap(_)) {
                        return Err(InputError::field(field, "Recorded paths need `world: Ewap(\"<dataset dir>\")`"));
                    }
                    *train
                }
            };
            if count == 0 {
                return Err(InputError::field(field, "the path set is empty: count must be at least 1"));
            }
            if count > 100_000 {
                return Err(InputError::field(field, format!("at most 100000 paths, got {count}")));
            }
            Ok(())
        };
        check_set("study.paths", &p.paths)?;
        if let Some(v) = &p.validation {
            check_set("study.validation", v)?;
        }
        if p.cover_counters.is_empty() || p.cover_counters.iter().any(|n| *n == 0 || *n > 100) {
            return Err(InputError::field("study.cover_counters", "must list counters between 1 and 100"));
        }
        if let Some(c) = p.detection_confidence
            && !(c > 0.0 && c < 1.0)
        {
            return Err(InputError::field("study.detection_confidence", format!("must be in (0, 1), got {c}")));
        }
        if !p.exact_solver.available() {
            return Err(InputError::field(
                "study.exact_solver",
                "this locus was built without HiGHS: build it with `--features highs` (needs cmake and libclang), \
                 or use `Microlp`",
            ));
        }
        if !(1..=10_000_000).contains(&p.exact_node_limit) {
            return Err(InputError::field(
                "study.exact_node_limit",
                format!("must be between 1 and 10000000, got {}", p.exact_node_limit),
            ));
        }
        if p.local_search_moves > 100_000 {
            return Err(InputError::field(
                "study.local_search_moves",
                format!("must be at most 100000, got {}", p.local_search_moves),
            ));
        }
        for (i, f) in p.random_fractions.iter().enumerate() {
            if !(*f > 0.0 && *f <= 1.0) {
                return Err(InputError::field(
                    format!("study.random_fractions[{i}]"),
                    format!("must be in (0, 1], got {f}"),
                ));
            }
        }
        if p.random_repeats == 0 || p.random_repeats > 10_000 {
            return Err(InputError::field("study.random_repeats", "must be between 1 and 10000"));
        }
        Ok(())
    }
}

/// A placement target `xi` must be reachable: at least `u_p(N)`, the uncertainty right after
/// a fix of `camera` (shared by every study that places landmarks).
pub(crate) fn check_xi(field: &str, xi_m: f64, camera: &locus_sensors::camera::ArucoCamera) -> Result<(), InputError> {
    positive(field, xi_m)?;
    let up_n = locus_robots::metrics::u_p(&camera.covariance.matrix());
    if xi_m < up_n {
        return Err(InputError::field(
            field,
            format!("must be at least u_p(N) = {up_n:.4} m, the uncertainty right after a landmark fix, got {xi_m}"),
        ));
    }
    Ok(())
}

/// A candidate lattice spacing: positive and at least 5 cm (finer lattices only multiply the
/// clauses).
pub(crate) fn check_candidate_spacing(field: &str, s: f64) -> Result<(), InputError> {
    positive(field, s)?;
    if s < 0.05 {
        return Err(InputError::field(field, format!("must be at least 0.05 m, got {s}")));
    }
    Ok(())
}
