//! Studies: what a batch of Monte Carlo runs measures and reports, and the one registry of
//! them.
//!
//! A study is a folder here (`studies/<name>/`: its parameters and their validation in
//! `params.rs`, the study in `mod.rs`, helpers beside them) implementing [`Study`]: an
//! optional *prepare* stage computed once ([`Study::Plan`]: the placement's deployment, the
//! tracking study's calibrated rates), one Monte Carlo run into a serialisable record, and the
//! report of all records. The report is a pure function of the plan and the ordered records,
//! so a batch gives byte-identical results for any thread count, and `locus merge` of shard
//! files (which carry the plan) gives exactly the unsharded result without preparing again.
//!
//! [`StudySpec`] is the registry: the study section of an experiment file, and the only place
//! that matches over studies. A new study is its folder, a variant with its arms in the
//! matches below, its sections of the experiment reference (`params.rs`'s `REFERENCE`, listed
//! in [`StudySpec::REFERENCE`] and [`StudySpec::reference`]), and its experiments in
//! [`crate::shipped`].

pub mod authority;
pub mod consistency;
pub mod placement;
pub mod rfid;
pub mod tracking;

use crate::error::{Error, InputError, Result};
use crate::output::Csv;
use crate::schema::Experiment;
use crate::setup::Prepared;
use authority::{AuthorityParams, AuthorityStudy};
use consistency::{Consistency, ConsistencyParams};
use locus_engine::Sink;
use locus_sensors::reference::{Section, Shape, Variant};
use placement::{Placement, PlacementParams};
use rfid::maps::{RfidMaps, RfidMapsParams};
use rfid::{Rfid, RfidParams};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use tracking::{Tracking, TrackingParams};

/// What to measure: the `study:` section of an experiment.
// Placement parameters (cameras, path sets) are several hundred bytes; one `StudySpec` exists
// per experiment, so boxing would only add noise to every match.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum StudySpec {
    /// Odometry-only consistency: do predicted covariances match the real error?
    Consistency(ConsistencyParams),
    /// UWB tracking (thesis ch. 6): encoders fused with triggered ranging rounds; policies
    /// compared on the same odometry noise.
    Tracking(TrackingParams),
    /// Landmark placement (thesis ch. 4): fewest ArUco landmarks keeping u_p <= xi along
    /// every expected path; validated by simulating held-out paths.
    Placement(PlacementParams),
    /// Probabilistic authority sharing (thesis ch. 5): a walker steers its user along a path
    /// only while its control action is reliable under its localisation uncertainty.
    Authority(AuthorityParams),
    /// RFID phase tracking (thesis ch. 7): encoders fused with the radial speeds of passive
    /// UHF tags, per tag layout and path; observability along the path.
    Rfid(RfidParams),
    /// Thesis 7.2's observability drawn as maps: ranks of (7.11) over a grid, the posterior
    /// of one pair of radial speeds (Fig. 7.4) with its ambiguity circles. Computed, one run.
    RfidMaps(RfidMapsParams),
}

impl StudySpec {
    /// Its section of the experiment reference: one variant per study, whose fields are the
    /// study's own section (in its folder's `params.rs`).
    pub const REFERENCE: Section = Section {
        name: "study",
        about: "What to measure: `study:` of the experiment, one of the studies.",
        shape: Shape::Variants(&[
            Variant::section("Consistency", "study.consistency", "Odometry-only consistency of the estimators."),
            Variant::section(
                "Tracking",
                "study.tracking",
                "UWB tracking with triggered ranging rounds (thesis ch. 6).",
            ),
            Variant::section("Placement", "study.placement", "Landmark placement for a FriWalk (thesis ch. 4)."),
            Variant::section(
                "Authority",
                "study.authority",
                "Authority sharing between a walker and its user (thesis ch. 5).",
            ),
            Variant::section("Rfid", "study.rfid", "Tracking from passive UHF RFID phase (thesis ch. 7)."),
            Variant::section("RfidMaps", "study.rfid_maps", "RFID observability maps and the Fig. 7.4 posterior."),
        ]),
    };

    /// The studies' sections of the experiment reference: [`StudySpec::REFERENCE`], then each
    /// study's own, from its folder (one entry per study, like the arms of the matches here).
    pub fn reference() -> Vec<Section> {
        let studies = [
            consistency::params::REFERENCE,
            tracking::params::REFERENCE,
            placement::params::REFERENCE,
            authority::params::REFERENCE,
            rfid::params::REFERENCE,
            rfid::maps::REFERENCE,
        ];
        std::iter::once(Self::REFERENCE).chain(studies.into_iter().flatten().copied()).collect()
    }

    /// The study's name in outputs.
    pub fn name(&self) -> &'static str {
        match self {
            StudySpec::Consistency(_) => "consistency",
            StudySpec::Tracking(_) => "tracking",
            StudySpec::Placement(_) => "placement",
            StudySpec::Authority(_) => "authority",
            StudySpec::Rfid(_) => "rfid",
            StudySpec::RfidMaps(_) => "rfid_maps",
        }
    }

    /// True when the study scores estimates against the truth at every log sample (which
    /// then must fall on encoder samples).
    pub fn compares_estimates_at_log_samples(&self) -> bool {
        match self {
            StudySpec::Consistency(_) | StudySpec::Tracking(_) | StudySpec::Rfid(_) => true,
            // These studies lay out their own runs and score them themselves (the maps have none).
            StudySpec::Placement(_) | StudySpec::Authority(_) | StudySpec::RfidMaps(_) => false,
        }
    }

    /// True when the experiment may list no robot (the study brings its own platform).
    pub fn allows_no_robots(&self) -> bool {
        matches!(self, StudySpec::Placement(_) | StudySpec::Authority(_) | StudySpec::RfidMaps(_))
    }

    /// The radius `lambda` of the guarantee `Pr[||e|| < lambda]` the study scores; a
    /// recording plots that probability. The placement bounds u_p by xi: Pr[||e|| < xi] is the
    /// matching probability; the rfid study's divergence radius bounds the final error.
    pub fn guarantee_radius_m(&self) -> f64 {
        match self {
            StudySpec::Consistency(p) => p.lambda_m,
            StudySpec::Tracking(p) => p.lambda_m,
            StudySpec::Placement(p) => p.xi_m,
            // The walker's position bound that matters is the path-following error: plot the
            // probability of staying within the goal radius.
            StudySpec::Authority(p) => p.goal_radius_m,
            StudySpec::Rfid(p) => p.divergence_m,
            // Nothing is simulated; the reader's noise is the natural scale of its posterior.
            StudySpec::RfidMaps(p) => p.posterior.as_ref().map_or(1.0, |p| p.sigma_mps),
        }
    }

    /// Checks the study's values that do not need the world.
    pub(crate) fn validate(&self, experiment: &Experiment) -> Result<(), InputError> {
        match self {
            StudySpec::Consistency(p) => p.validate(),
            StudySpec::Tracking(p) => p.validate(experiment),
            StudySpec::Placement(p) => p.validate(experiment),
            StudySpec::Authority(p) => p.validate(experiment),
            StudySpec::Rfid(p) => p.validate(experiment),
            StudySpec::RfidMaps(p) => p.validate(experiment),
        }
    }

    /// Checks what the study builds beyond [`Prepared`] without running it, and returns
    /// extra lines for `locus check`.
    pub fn check(&self, prepared: &Prepared) -> Result<Vec<String>> {
        let lines = match self {
            StudySpec::Consistency(_) => consistency::check(prepared),
            StudySpec::Tracking(p) => Tracking::check(prepared, p),
            // Building the placement generates every path and clause: `check` stops at what
            // the world can tell (rooms, goals, corridors).
            StudySpec::Placement(p) => Placement::check(prepared, p),
            StudySpec::Authority(p) => AuthorityStudy::check(prepared, p),
            StudySpec::Rfid(p) => Rfid::check(prepared, p),
            StudySpec::RfidMaps(p) => {
                Ok(vec![format!("  {} rank map(s), posterior: {}", p.rank_maps.len(), p.posterior.is_some())])
            }
        };
        lines.map_err(|e| locate(prepared, e))
    }

    /// Runs `task` with this study's type.
    pub(crate) fn dispatch<T: StudyTask>(&self, prepared: &Prepared, task: T) -> Result<T::Output> {
        let out = match self {
            StudySpec::Consistency(p) => task.with::<Consistency>(prepared, p),
            StudySpec::Tracking(p) => task.with::<Tracking>(prepared, p),
            StudySpec::Placement(p) => task.with::<Placement>(prepared, p),
            StudySpec::Authority(p) => task.with::<AuthorityStudy>(prepared, p),
            StudySpec::Rfid(p) => task.with::<Rfid>(prepared, p),
            StudySpec::RfidMaps(p) => task.with::<RfidMaps>(prepared, p),
        };
        out.map_err(|e| locate(prepared, e))
    }
}

/// An error about a field of the experiment, located in its file (line and column) if the
/// study did not do so; other errors, and ones about another file (a shard file) or a
/// command-line option, pass unchanged.
fn locate(prepared: &Prepared, e: Error) -> Error {
    match e {
        Error::Input(i) if i.file.is_none() && i.field.as_deref().is_some_and(|f| !f.starts_with("--")) => {
            prepared.loaded.locate(i).into()
        }
        other => other,
    }
}

/// Something done with a study whatever its type (run a batch, merge shards).
pub(crate) trait StudyTask {
    /// Its result.
    type Output;
    /// Does it with study type `S` and its parameters.
    fn with<S: Study>(self, prepared: &Prepared, params: &S::Params) -> Result<Self::Output>;
}

/// How the estimators' numerics fared over a run's simulations (every study's records carry
/// it): `summary.json` reports the sums over the runs as `covariance_repairs` and
/// `rejected_estimator_steps`, both 0 in a well-posed experiment (see
/// `locus_engine::sim::robot` for what each counts).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Numerics {
    /// Covariances an estimator repaired (a `P` or an `S` that was not positive definite).
    pub covariance_repairs: u64,
    /// Estimator steps refused for a numerical reason and skipped.
    pub rejected_estimator_steps: u64,
}

impl Numerics {
    /// A simulation's, from its report.
    pub fn of(report: &locus_engine::RunReport) -> Self {
        Self {
            covariance_repairs: report.covariance_repairs(),
            rejected_estimator_steps: report.rejected_estimator_steps(),
        }
    }
}

impl std::ops::Add for Numerics {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self {
            covariance_repairs: self.covariance_repairs + o.covariance_repairs,
            rejected_estimator_steps: self.rejected_estimator_steps + o.rejected_estimator_steps,
        }
    }
}

impl std::iter::Sum for Numerics {
    fn sum<I: Iterator<Item = Self>>(iter: I) -> Self {
        iter.fold(Self::default(), |a, b| a + b)
    }
}

/// What a study reports after all runs.
pub struct Report {
    /// Headline figures (`summary.json`'s `metrics`).
    pub metrics: serde_json::Value,
    /// One row per run (`runs.csv`).
    pub runs_csv: Csv,
    /// Figures: `(file name, SVG text)`, written under `plots/`.
    pub plots: Vec<(String, String)>,
    /// Other outputs: `(file name, contents)`, written next to `summary.json` (e.g. the
    /// placement's `landmarks.csv` and LP files).
    pub files: Vec<(String, Vec<u8>)>,
}

/// A study.
pub trait Study: Sync + Sized {
    /// Its parameters (its [`StudySpec`] variant).
    type Params;
    /// What its prepare stage computes once before the runs (`()` when nothing); shard files
    /// carry it, so `locus merge` does not compute it again.
    type Plan: Serialize + DeserializeOwned;
    /// The record of one Monte Carlo run.
    type Run: Serialize + DeserializeOwned + Send;
    /// Builds the study, computing its plan, or taking `plan` as computed by a shard.
    fn build(prepared: &Prepared, params: &Self::Params, plan: Option<Self::Plan>) -> Result<Self>;
    /// Its plan, as shard files carry it.
    fn plan(&self) -> &Self::Plan;
    /// Runs Monte Carlo run `run`; `extra` also observes it (traces, recordings).
    fn run(&self, prepared: &Prepared, run: usize, threads: usize, extra: &mut dyn Sink) -> Result<Self::Run>;
    /// The report of all runs, given in run-index order.
    fn report(&self, prepared: &Prepared, runs: &[Self::Run]) -> Result<Report>;
    /// The estimators' numerics over one run's simulations ([`Numerics::of`] each report).
    fn numerics(run: &Self::Run) -> Numerics;
}
