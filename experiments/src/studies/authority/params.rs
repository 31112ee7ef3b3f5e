//! The authority study's parameters as an experiment writes them, and their validation.

use crate::error::InputError;
use crate::schema::{Experiment, InitialSigma, check_names, non_negative, positive};
use crate::studies::placement::params::{check_candidate_spacing, check_xi};
use locus_robots::authority::{Approach, FrenetPath, Guard, PathFollower, Policy, User, UserModel};
use locus_robots::kinematics::Body;
use locus_sensors::reference::{Field, Payload, Section, Shape, Variant};
use locus_worlds::Pose;
use serde::{Deserialize, Serialize};

/// Parameters of the authority-sharing study (thesis ch. 5).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuthorityParams {
    /// The desired path: a polyline smoothed with circular corners.
    pub path: PathSpec,
    /// The landmark deployments compared (each a cell dimension, on the same noise).
    pub landmarks: Vec<LandmarkSet>,
    /// The walker: its odometry model (a FriWalk: `E` and the period `t_s`).
    pub body: Body,
    /// The landmark camera (SDA, mount, miss probability, pose-fix covariance `N`).
    #[serde(default)]
    pub camera: locus_sensors::camera::ArucoCamera,
    /// The initial estimate's 1-sigma error (the walker starts at the path's start).
    #[serde(default)]
    pub initial_sigma: InitialSigma,
    /// The law (5.5): `kappa_x`, `kappa` and the approach angle.
    #[serde(default = "default_follower")]
    pub follower: PathFollower,
    /// The hysteresis of (5.14); for the baselines it is still evaluated and reported.
    pub guard: Guard,
    /// The policies compared (each on the same noise).
    pub policies: Vec<PolicyEntry>,
    /// The users compared.
    pub users: Vec<UserEntry>,
    /// Camera reading periods `Delta t` compared, s (0: every encoder sample).
    #[serde(default = "default_reading_periods_s")]
    pub reading_periods_s: Vec<f64>,
    /// The users' pushing speed, m/s (default 0.5).
    #[serde(default = "default_speed_mps")]
    pub speed_mps: f64,
    /// Largest `|omega|` the actuators give, rad/s (default 1).
    #[serde(default = "default_omega_max_radps")]
    pub omega_max_radps: f64,
    /// Half-width of the goal gate, m (default 0.5): a walk ends when the walker crosses the
    /// finish line (the normal to the path at its end); the goal is reached when it crosses
    /// it within this distance of the path's end.
    #[serde(default = "default_goal_radius_m")]
    pub goal_radius_m: f64,
    /// Controller rate, Hz (default 20).
    #[serde(default = "default_control_rate_hz")]
    pub control_rate_hz: f64,
}

fn default_follower() -> PathFollower {
    PathFollower { kappa_x: 1.0, kappa: 0.5, approach: Approach::default() }
}
fn default_reading_periods_s() -> Vec<f64> {
    vec![0.0]
}
fn default_speed_mps() -> f64 {
    0.5
}
fn default_omega_max_radps() -> f64 {
    1.0
}
fn default_goal_radius_m() -> f64 {
    0.5
}
fn default_control_rate_hz() -> f64 {
    20.0
}

/// The desired path.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathSpec {
    /// The start pose (the walker starts here).
    pub start: Pose,
    /// The points after the start.
    pub points: Vec<[f64; 2]>,
    /// Radius of the corner arcs, m (default 1).
    #[serde(default = "default_corner_radius_m")]
    pub corner_radius_m: f64,
}

fn default_corner_radius_m() -> f64 {
    1.0
}

impl PathSpec {
    /// The smoothed path.
    pub fn build(&self) -> Result<FrenetPath, InputError> {
        FrenetPath::through(&self.start, &self.points, self.corner_radius_m)
            .map_err(|e| InputError::field("study.path", e.to_string()))
    }
}

/// A named landmark deployment.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandmarkSet {
    /// Name in outputs.
    pub name: String,
    /// Where the landmarks are.
    pub at: LandmarkSpec,
}

/// Where the landmarks are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum LandmarkSpec {
    /// Listed positions, m.
    Points(Vec<[f64; 2]>),
    /// On the path every `spacing_m` (thesis 5.3: one always in view of a walker on the path).
    AlongPath {
        /// m.
        spacing_m: f64,
    },
    /// Where the placement study (thesis ch. 4) puts them for this route: the greedy cover of
    /// the route's clauses, so that the NBE of a walker on the route keeps `u_p <= xi_m`.
    Placed {
        /// Target uncertainty `xi`, m (at least `u_p(N)` of the camera).
        xi_m: f64,
        /// Candidate lattice spacing, m (absent: from the camera's SDA, as the placement study).
        #[serde(default)]
        candidate_spacing_m: Option<f64>,
    },
}

/// A named policy.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyEntry {
    /// Name in outputs.
    pub name: String,
    /// The policy.
    pub policy: Policy,
}

/// A named user model.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UserEntry {
    /// Name in outputs.
    pub name: String,
    /// The model.
    pub model: UserModel,
}

impl AuthorityParams {
    /// Checks every value that does not need the world.
    pub(crate) fn validate(&self, _exp: &Experiment) -> Result<(), InputError> {
        let field = |f: &str, e: locus_sensors::ParamError| InputError::field(format!("{f}.{}", e.field), e.message);
        self.body.validate().map_err(|e| field("study.body", e))?;
        if !matches!(self.body, Body::FriWalk(_)) {
            return Err(InputError::field(
                "study.body",
                "the authority study models the FriWalk walker (thesis 5.1): use `FriWalk(...)`",
            ));
        }
        self.camera.validate().map_err(|e| InputError::field(format!("study.camera.{}", e.field), e.message))?;
        self.follower.validate().map_err(|e| field("study.follower", e))?;
        self.guard.validate().map_err(|e| field("study.guard", e))?;
        non_negative("study.initial_sigma.x_m", self.initial_sigma.x_m)?;
        non_negative("study.initial_sigma.y_m", self.initial_sigma.y_m)?;
        non_negative("study.initial_sigma.theta_rad", self.initial_sigma.theta_rad)?;
        let path = self.path.build()?;
        // The walker must be able to travel the path: it is at least a body length long.
        let body_m = 2.0 * self.body.radius_m();
        if path.length_m() < body_m {
            return Err(InputError::field(
                "study.path",
                format!("is {:.2} m long, shorter than the {body_m:.2} m walker", path.length_m()),
            ));
        }
        if self.landmarks.is_empty() {
            return Err(InputError::field("study.landmarks", "must list at least one deployment"));
        }
        check_names("study.landmarks", "deployment", self.landmarks.iter().map(|l| l.name.as_str()))?;
        for (k, set) in self.landmarks.iter().enumerate() {
            let at = format!("study.landmarks[{k}]");
            match &set.at {
                LandmarkSpec::Points(p) => {
                    if let Some(i) = p.iter().position(|q| !q.iter().all(|v| v.is_finite())) {
                        return Err(InputError::field(format!("{at}.at[{i}]"), "must be finite"));
                    }
                }
                LandmarkSpec::AlongPath { spacing_m } => {
                    // As a candidate lattice: finer only multiplies the landmarks.
                    check_candidate_spacing(&format!("{at}.at.spacing_m"), *spacing_m)?
                }
                LandmarkSpec::Placed { xi_m, candidate_spacing_m } => {
                    check_xi(&format!("{at}.at.xi_m"), *xi_m, &self.camera)?;
                    if let Some(s) = candidate_spacing_m {
                        check_candidate_spacing(&format!("{at}.at.candidate_spacing_m"), *s)?;
                    }
                }
            }
        }
        if self.policies.is_empty() {
            return Err(InputError::field("study.policies", "must list at least one policy"));
        }
        check_names("study.policies", "policy", self.policies.iter().map(|p| p.name.as_str()))?;
        for (i, p) in self.policies.iter().enumerate() {
            p.policy.validate().map_err(|e| field(&format!("study.policies[{i}].policy"), e))?;
        }
        if self.users.is_empty() {
            return Err(InputError::field("study.users", "must list at least one user"));
        }
        check_names("study.users", "user", self.users.iter().map(|u| u.name.as_str()))?;
        for (i, u) in self.users.iter().enumerate() {
            User::new(u.model, self.speed_mps).validate().map_err(|e| {
                if e.field == "speed_mps" { field("study", e) } else { field(&format!("study.users[{i}].model"), e) }
            })?;
        }
        if self.reading_periods_s.is_empty() {
            return Err(InputError::field("study.reading_periods_s", "must list at least one period (0: every frame)"));
        }
        for (i, p) in self.reading_periods_s.iter().enumerate() {
            non_negative(&format!("study.reading_periods_s[{i}]"), *p)?;
            if self.reading_periods_s[..i].contains(p) {
                return Err(InputError::field(
                    format!("study.reading_periods_s[{i}]"),
                    format!("{p} s is listed twice"),
                ));
            }
            if *p > 3600.0 {
                return Err(InputError::field(format!("study.reading_periods_s[{i}]"), "must be at most 3600 s"));
            }
        }
        // Cell and file names join the deployment, period, user and policy names with `_`,
        // which the names may contain: two combinations must not give one name.
        let mut seen = std::collections::BTreeSet::new();
        for u in &self.users {
            for p in &self.policies {
                if !seen.insert(format!("{}_{}", u.name, p.name)) {
                    return Err(InputError::field(
                        "study.users",
                        format!("user and policy names give the output name {}_{} twice; rename one", u.name, p.name),
                    ));
                }
            }
        }
        positive("study.omega_max_radps", self.omega_max_radps)?;
        positive("study.goal_radius_m", self.goal_radius_m)?;
        positive("study.control_rate_hz", self.control_rate_hz)?;
        if self.control_rate_hz > 1000.0 {
            return Err(InputError::field("study.control_rate_hz", "must be at most 1000 Hz"));
        }
        Ok(())
    }
}

/// The authority study's sections of the experiment reference. The follower, guard, policy
/// and user types live in `locus-robots`; their sections are here, with the study that
/// writes them.
pub const REFERENCE: &[Section] = &[
    AuthorityParams::REFERENCE,
    PathSpec::REFERENCE,
    LandmarkSet::REFERENCE,
    LandmarkSpec::REFERENCE,
    FOLLOWER,
    APPROACH,
    GUARD,
    PolicyEntry::REFERENCE,
    POLICY,
    UserEntry::REFERENCE,
    USER_MODEL,
];

impl AuthorityParams {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.authority",
        about: "Authority sharing (thesis ch. 5): a FriWalk steers its user along a path only while its control \
                action is reliable. `Authority(...)`; the study brings its own walker (`robots: []`).",
        shape: Shape::Fields(&[
            Field::required("path", "study.authority.path", "", "The desired path; the walker starts at its start."),
            Field::required(
                "landmarks",
                "[study.authority.landmarks, ...]",
                "",
                "The landmark deployments compared (at least one).",
            ),
            Field::required("body", "body", "", "The walker: a `FriWalk(...)` (its E and encoder period t_s)."),
            Field::with_default("camera", "sensor.aruco", "", "()", "The landmark camera (SDA, mount, misses, N)."),
            Field::with_default(
                "initial_sigma",
                "robot.initial_sigma",
                "",
                "(x_m: 0.01, y_m: 0.01, theta_rad: 0.01)",
                "1-sigma error of the initial estimate, drawn per run.",
            ),
            Field::with_default(
                "follower",
                "study.authority.follower",
                "",
                "(kappa_x: 1.0, kappa: 0.5, approach: Tanh(max_rad: 0.7853981633974483, gain_per_m: 1.0))",
                "The path-following law (5.5).",
            ),
            Field::required("guard", "study.authority.guard", "", "The hysteresis (5.14); reported for every policy."),
            Field::required(
                "policies",
                "[study.authority.policy, ...]",
                "",
                "The policies compared on the same noise (at least one).",
            ),
            Field::required("users", "[study.authority.user, ...]", "", "The users compared (at least one)."),
            Field::with_default(
                "reading_periods_s",
                "[number, ...]",
                "s",
                "[0.0]",
                "Camera reading periods Delta t compared (0: every encoder sample; at most 3600).",
            ),
            Field::with_default("speed_mps", "number", "m/s", "0.5", "The users' pushing speed (> 0)."),
            Field::with_default("omega_max_radps", "number", "rad/s", "1.0", "Largest |omega| of the actuators."),
            Field::with_default(
                "goal_radius_m",
                "number",
                "m",
                "0.5",
                "Half-width of the goal gate at the finish line (the normal to the path at its end).",
            ),
            Field::with_default("control_rate_hz", "number", "Hz", "20.0", "Controller rate (at most 1 kHz)."),
        ]),
    };
}

impl PathSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.authority.path",
        about: "The desired path: a polyline from `start` smoothed with circular corners.",
        shape: Shape::Fields(&[
            Field::required("start", "pose", "", "Start pose (the walker starts here, at this heading)."),
            Field::required("points", "[(x, y), ...]", "m", "The points after the start (at least one)."),
            Field::with_default("corner_radius_m", "number", "m", "1.0", "Radius of the corner arcs (> 0)."),
        ]),
    };
}

impl LandmarkSet {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.authority.landmarks",
        about: "A named landmark deployment: an entry of the authority study's `landmarks: [...]`.",
        shape: Shape::Fields(&[
            Field::required("name", "string", "", "Name in outputs (letters, digits, `_`, `-`; unique)."),
            Field::required("at", "study.authority.landmarks.at", "", "Where the landmarks are."),
        ]),
    };
}

impl LandmarkSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.authority.landmarks.at",
        about: "Where a deployment's landmarks are: `at:` of a landmark set.",
        shape: Shape::Variants(&[
            Variant { name: "Points", payload: Payload::Value("[(x, y), ...]"), about: "Listed positions, m." },
            Variant::fields(
                "AlongPath",
                &[Field::required("spacing_m", "number", "m", "Spacing along the path (> 0).")],
                "On the path every spacing_m (thesis 5.3: one always in view of a walker on the path).",
            ),
            Variant::fields(
                "Placed",
                &[
                    Field::required("xi_m", "number", "m", "Target uncertainty xi (at least u_p(N))."),
                    Field::optional(
                        "candidate_spacing_m",
                        "number",
                        "m",
                        "from the SDA",
                        "Candidate lattice spacing, >= 0.05 (absent: from the SDA's inscribed circle).",
                    ),
                ],
                "Where the placement study (ch. 4) puts them for this route: the greedy cover keeping u_p <= xi.",
            ),
        ]),
    };
}

const FOLLOWER: Section = Section {
    name: "study.authority.follower",
    about: "The path-following law (5.5): `omega = v (gamma(chi) - kappa (theta~ - delta(l_y)))`.",
    shape: Shape::Fields(&[
        Field::required(
            "kappa_x",
            "number",
            "",
            "Gain of the Frenet point's speed s_dot = v (cos theta~ + kappa_x l_x) (> 0).",
        ),
        Field::required("kappa", "number", "", "Attitude gain (> 0)."),
        Field::required("approach", "study.authority.approach", "", "The approach angle delta(l_y)."),
    ]),
};

const APPROACH: Section = Section {
    name: "study.authority.approach",
    about: "The approach angle delta(l_y): continuous, strictly monotonic, odd, l_y delta <= 0, |delta| < pi/2.",
    shape: Shape::Variants(&[
        Variant::fields(
            "Tanh",
            &[
                Field::required("max_rad", "number", "rad", "Largest approach angle, in (0, pi/2)."),
                Field::required("gain_per_m", "number", "1/m", "Slope scale (> 0)."),
            ],
            "delta = -max_rad tanh(gain_per_m l_y): bounded however far the path is.",
        ),
        Variant::fields(
            "Atan",
            &[Field::required("gain_per_m", "number", "1/m", "Slope scale (> 0).")],
            "delta = -atan(gain_per_m l_y): right angles from far away.",
        ),
    ]),
};

const GUARD: Section = Section {
    name: "study.authority.guard",
    about: "The hysteresis (5.14): the robot engages when p_Gamma2 >= p2 and releases when p_Gamma1 <= p1.",
    shape: Shape::Fields(&[
        Field::required("p1", "number", "", "p1*: reliability below which the robot releases, in (0, 1)."),
        Field::required("p2", "number", "", "p2*: reliability above which it engages, in [p1, 1)."),
        Field::required("gamma1", "number", "", "Gamma_1 <= 0: convergence it must keep while in control."),
        Field::required("gamma2", "number", "", "Gamma_2 <= Gamma_1: the faster convergence it needs to engage."),
    ]),
};

impl PolicyEntry {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.authority.policy",
        about: "A named policy: an entry of the authority study's `policies: [...]`.",
        shape: Shape::Fields(&[
            Field::required("name", "string", "", "Name in outputs (letters, digits, `_`, `-`; unique)."),
            Field::required("policy", "study.authority.policy.kind", "", "Who steers, and when."),
        ]),
    };
}

const POLICY: Section = Section {
    name: "study.authority.policy.kind",
    about: "Who steers: the reliability guard or a baseline.",
    shape: Shape::Variants(&[
        Variant::unit("Reliability", "The hybrid controller (5.13)-(5.14) on the study's guard."),
        Variant::unit("AlwaysRobot", "The classic controller that trusts the estimate (q = 1)."),
        Variant::unit("AlwaysUser", "No assistance (q = 0)."),
        Variant::fields(
            "CovarianceThreshold",
            &[Field::required("radius_m", "number", "m", "Largest 95 % ellipse semi-major axis (> 0).")],
            "The robot steers while the 95 % position ellipse is smaller than radius_m.",
        ),
    ]),
};

impl UserEntry {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.authority.user",
        about: "A named user: an entry of the authority study's `users: [...]`.",
        shape: Shape::Fields(&[
            Field::required("name", "string", "", "Name in outputs (letters, digits, `_`, `-`; unique)."),
            Field::required("model", "study.authority.user.model", "", "How the user steers."),
        ]),
    };
}

const USER_MODEL: Section = Section {
    name: "study.authority.user.model",
    about: "How a user steers while holding the authority (the forward speed is always theirs).",
    shape: Shape::Variants(&[
        Variant::unit("Neutral", "Pushes straight on, omega_user = 0 (thesis 5.3)."),
        Variant::fields(
            "Cooperative",
            &[
                Field::required("reaction_s", "number", "s", "Time between decisions (> 0)."),
                Field::required("gain_per_s", "number", "1/s", "Heading-error gain towards the path (> 0)."),
                Field::required("noise_radps", "number", "rad/s", "Standard deviation of each decision (>= 0)."),
            ],
            "Steers towards the closest path point with a reaction delay and noise.",
        ),
        Variant::fields(
            "Wandering",
            &[
                Field::required("reaction_s", "number", "s", "Time between decisions (> 0)."),
                Field::required("drift_radps", "number", "rad/s", "Turn rate of the drift away (>= 0)."),
                Field::required("noise_radps", "number", "rad/s", "Standard deviation of each decision (>= 0)."),
                Field::required("u_turn_after_s", "number", "s", "When the U-turn attempt starts."),
                Field::required("u_turn_radps", "number", "rad/s", "Its turn rate (> 0)."),
            ],
            "Drifts away to one side and tries a U-turn after a while (thesis 5.4, sub-path E).",
        ),
    ]),
};
