//! The `placement` study (thesis chapter 4): the fewest landmarks so that the positioning
//! uncertainty stays under the target along every expected path. Candidates, paths, clauses,
//! greedy / LP / exact placement with bounds, the random baseline, and validation of the
//! chosen deployment by simulating held-out paths in the engine with the NBE and the EKF.
//!
//! The placement is a set-cover problem over a coverage matrix (thesis 4.3.1): every clause
//! lists the candidate locations of which at least one (or `n`, the cover counter of thesis
//! 4.6.2) must hold a landmark. [`cover`] holds the pure algorithms on that matrix: the
//! subset reduction, the greedy placement, the LP relaxation bounds `m_b` and `M_b`, an exact
//! MILP minimum with a time limit, the missed-detection probability `zeta(m, n)` and the
//! iterative choice of the cover counter (condition (4.8)). [`clauses`] generates the clauses
//! from paths, the camera and the odometry model; [`params`] is what an experiment writes.
//!
//! The placement itself is deterministic and computed once, as the study's prepare stage
//! ([`PlacementPlan`], carried by shard files); the Monte Carlo runs are the validation: run
//! `r` drives every held-out path with its own noise.

pub mod clauses;
pub mod cover;
pub mod params;
pub mod solver;

pub use cover::{
    CoverCore, CoverError, CoverProblem, EarlyExact, ExactOutcome, LpSolution, random_deployment,
    smallest_cover_counter, zeta,
};
pub use params::{LpFiles, PathSet, PlacementParams, PlannerEndpoints};
pub use solver::{ExactSolver, MilpSolver};

use crate::error::{Error, InputError, Result};
use crate::output::{Csv, fmt_f64};
use crate::plot;
use crate::setup::Prepared;
use crate::studies::{Numerics, Report, Study};
use clauses::{PathClauses, Platform, path_clauses_each};
use locus_engine::{
    CameraConfig, EventKind, EventMask, Interests, RobotConfig, Sensors, SimConfig, SimEvent, SimTime, Simulation,
    Sink, Tee,
};
use locus_robots::drives::Drive;
use locus_robots::estimators::EstimatorSpec;
use locus_robots::kinematics::{Body, FriWalk};
use locus_robots::metrics::u_p;
use locus_sensors::camera::LandmarkIndex;
use locus_worlds::candidates;
use locus_worlds::pathgen::{self, CorridorSpec};
use locus_worlds::paths::{RecordedPath, train_test_split};
use locus_worlds::sight::SightCache;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::sync::Arc;
use std::time::Instant;

/// The smallest integer at least the LP bound `m_b` (less the solver's 1e-7 row tolerance):
/// a cover's size is an integer, so it is a lower bound too.
fn integral_bound(m_b: f64) -> usize {
    (m_b - 1e-6).ceil().max(0.0) as usize
}

/// One placement configuration (with or without the RGB-D camera).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Config {
    name: String,
    rgbd: bool,
    /// Clauses left by the thesis's reduction (n = 1) and the candidates they name (the
    /// counts only: the problem itself is rebuilt from `per_path` where needed).
    clauses_after_reduction: usize,
    candidates_seen: usize,
    /// Clause index ranges per path (before the global reduction), for the random baseline.
    per_path: Vec<Vec<Vec<u32>>>,
    empty_windows: usize,
    clauses_generated: usize,
    solutions: Vec<Solution>,
}

/// One counter's heuristics, before the exact solve ([`Placement::heuristics`]).
struct Heuristics {
    /// The greedy's size before pruning.
    raw: usize,
    greedy: Vec<u32>,
    local_search: Vec<u32>,
    /// The LP relaxation's optimum and its integral bound `ceil(m_b)`.
    m_b: f64,
    bound: usize,
    /// The LP rounding's size (`M_b`).
    rounded: usize,
    greedy_time_s: f64,
    local_search_time_s: f64,
    lp_time_s: f64,
    clauses: usize,
}

impl Heuristics {
    /// The exact outcome when the LP bound already proves the local search's cover minimum
    /// (no solve needed), else `None`.
    fn proven(&self) -> Option<ExactOutcome> {
        (self.local_search.len() <= self.bound).then(|| ExactOutcome {
            best: Some(self.local_search.clone()),
            lower_bound: self.bound,
            optimal: true,
            nodes: 0,
        })
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct Solution {
    n: u32,
    /// The thesis's greedy (4.3.3) as picked.
    greedy_raw: usize,
    /// Greedy followed by dropping landmarks made redundant by later picks (the deployment).
    greedy: Vec<u32>,
    /// Local search (swaps) from the greedy deployment.
    local_search: Vec<u32>,
    m_b: f64,
    rounded: usize,
    /// The exact solver's outcome within its node budget, on the presolved core, seeded with
    /// the local search's cover mapped onto it; its lower bound is at least the LP's
    /// `ceil(m_b)`.
    exact: ExactOutcome,
    greedy_time_s: f64,
    local_search_time_s: f64,
    lp_time_s: f64,
    exact_time_s: f64,
    /// zeta(m_i, n) per path with the greedy deployment (missed-detection risk).
    zeta: Vec<f64>,
    /// Clauses left after the reduction for this n.
    clauses: usize,
    /// The presolved core the LP and the exact solver work on ([`CoverProblem::core_for`]):
    /// its clauses and the candidates they name, and the presolve's wall time. Required: a plan
    /// written before they existed is refused (as another build's checkpoint, or as a shard
    /// whose plan does not read) rather than reported with zeros.
    core_clauses: usize,
    core_candidates: usize,
    core_time_s: f64,
}

/// The study.
pub struct Placement {
    params: PlacementParams,
    plan: PlacementPlan,
    /// The validated deployment's landmarks, indexed for the camera.
    landmarks: Arc<LandmarkIndex>,
}

/// Paths drawn on the map plot and in recordings.
const SHOWN_PATHS: usize = 200;
/// Largest distance of a path sample from the outline drawn for it, m (well under a pixel of
/// any map plot).
const SHOWN_PATH_TOLERANCE_M: f64 = 0.01;

/// The placement, computed once (the study's prepare stage): shard files carry it, so
/// `locus merge` reports without optimising again.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PlacementPlan {
    candidates: Vec<[f64; 2]>,
    /// How many paths the deployment was placed for.
    path_count: usize,
    /// The first [`SHOWN_PATHS`] of them as outlines (map plot, recordings). Not the paths
    /// themselves: at 100 Hz those are hundreds of megabytes of JSON in every checkpoint and
    /// shard file, and nothing after the clauses needs their samples.
    shown_paths: Vec<Vec<[f64; 2]>>,
    validation: Vec<RecordedPath>,
    configs: Vec<Config>,
    /// The deployment validated (config index, solution index).
    chosen: (usize, usize),
    path_time_s: f64,
    /// Wall time of the clauses of every configuration (one pass over the paths), s.
    clause_time_s: f64,
    cover_n: Option<u32>,
}

/// The validation of one held-out path with one estimator.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Track {
    /// Largest u_p along the path, m.
    pub max_up_m: f64,
    /// Largest true position error, m.
    pub max_error_m: f64,
    /// Position errors (x, y) just before the first detection of each sighting, m.
    pub before_fix: Vec<[f64; 2]>,
}

/// One validation run: per held-out path, per estimator (NBE, EKF).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunRecord {
    /// `paths[path][estimator]`.
    pub paths: Vec<Vec<Track>>,
    /// The estimators' numerics over the validation paths.
    pub numerics: Numerics,
}

/// The paths of `set` (at most `cap`), sampled every `dt_s`.
///
/// `planner` is the planner of `world` for planner sets, built by the first one that needs it
/// and reused by the next (its door fields are the same for every set in the world).
fn generate_paths<'w>(
    world: &'w locus_worlds::World,
    set: &PathSet,
    seed: u64,
    dt_s: f64,
    cap: Option<usize>,
    planner: &mut Option<pathgen::PathPlanner<'w>>,
) -> std::result::Result<Vec<RecordedPath>, String> {
    let capped = |n: usize| cap.map_or(n, |c| n.min(c));
    match set {
        PathSet::Planner { count, speed_mps, seed_offset, endpoints } => {
            let planner = match planner {
                Some(p) => p,
                None => planner.insert(
                    pathgen::PathPlanner::new(world, &pathgen::PlannerConfig::default()).map_err(|e| e.to_string())?,
                ),
            };
            planner
                .paths_between(
                    capped(*count),
                    seed.wrapping_add(*seed_offset),
                    *speed_mps,
                    dt_s,
                    &endpoints.to_pathgen(),
                )
                .map_err(|e| e.to_string())
        }
        PathSet::Corridor { count, room, margin_m, speed_mps } => {
            let c = CorridorSpec::from_room(world, room).map_err(|e| e.to_string())?;
            pathgen::corridor_straight_paths(
                c.length_m,
                c.width_m,
                c.origin,
                capped(*count),
                *margin_m,
                *speed_mps,
                dt_s,
            )
            .map_err(|e| e.to_string())
        }
        PathSet::SocialForce { count, room, seed_offset } => {
            let c = CorridorSpec::from_room(world, room).map_err(|e| e.to_string())?;
            pathgen::social_force_paths(world, &c, capped(*count), seed.wrapping_add(*seed_offset), dt_s)
                .map_err(|e| e.to_string())
        }
        PathSet::Recorded { .. } => Err("recorded paths come from the dataset".into()),
    }
}

/// Workers of clause generation: the machine's cores, at most 8. Results do not depend on it
/// (work is split by path and joined in path order).
fn prepare_threads() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).clamp(1, 8)
}

/// `f(0..count)` on up to `workers` threads taking the next index in turn, the results in
/// index order (whatever the number of workers).
fn parallel_in_order<T: Send>(count: usize, workers: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    parallel_in_order_with(count, workers, || (), |_, i| f(i))
}

/// [`parallel_in_order`] with a state per worker (`init()`, e.g. a cache) that `f` may use
/// for every index the worker takes; the results must not depend on it.
fn parallel_in_order_with<S, T: Send>(
    count: usize,
    workers: usize,
    init: impl Fn() -> S + Sync,
    f: impl Fn(&mut S, usize) -> T + Sync,
) -> Vec<T> {
    if workers <= 1 || count <= 1 {
        let mut state = init();
        return (0..count).map(|i| f(&mut state, i)).collect();
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut done: Vec<(usize, T)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut state = init();
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if i >= count {
                            break done;
                        }
                        done.push((i, f(&mut state, i)));
                    }
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    done.sort_unstable_by_key(|&(i, _)| i);
    done.into_iter().map(|(_, t)| t).collect()
}

/// The problem reduced for each cover counter ([`CoverProblem::reduce_for`]), each distinct
/// reduction computed once: `reduce_for(n)` drops supersets of clauses of at least `n`
/// candidates, so two counters between which no clause length lies reduce alike.
struct ReducedSets {
    problems: Vec<CoverProblem>,
    /// Per counter (in the experiment's order), its reduction in `problems`.
    of_counter: Vec<usize>,
}

impl ReducedSets {
    fn new(unreduced: &CoverProblem, counters: &[u32]) -> Self {
        let mut lengths: Vec<usize> = unreduced.clauses.iter().map(Vec::len).collect();
        lengths.sort_unstable();
        // Clauses shorter than n (n = 0 reduces as n = 1): equal counts, equal reductions.
        let key = |n: u32| lengths.partition_point(|&l| l < n.max(1) as usize);
        let mut keys: Vec<(usize, u32)> = Vec::new();
        let mut of_counter = Vec::with_capacity(counters.len());
        for &n in counters {
            let k = key(n);
            let at = keys.iter().position(|&(x, _)| x == k).unwrap_or_else(|| {
                keys.push((k, n));
                keys.len() - 1
            });
            of_counter.push(at);
        }
        let reduce = |i: usize| {
            let mut p = unreduced.clone();
            p.reduce_for(keys[i].1);
            p
        };
        let problems = parallel_in_order(keys.len(), prepare_threads(), reduce);
        Self { problems, of_counter }
    }

    fn for_counter(&self, i: usize) -> &CoverProblem {
        &self.problems[self.of_counter[i]]
    }
}

/// The FriWalk's encoder period in nanoseconds, rounded to the nearest one like every other
/// seconds-to-nanoseconds conversion ([`SimTime::from_secs_f64`]). The period was validated
/// finite and > 0, so `None` only means beyond `u64` nanoseconds, which saturates as the cast
/// this replaced did.
fn odometry_period_ns(fw: &FriWalk) -> u64 {
    SimTime::from_secs_f64(fw.odometry_period_s).map_or(u64::MAX, SimTime::as_nanos)
}

/// Resamples a recorded path at the platform's period, so clause generation and the odometry
/// model use the same `t_s`. The samples are taken on the C1 interpolant the replay drive
/// follows ([`Drive::replay_recorded`]), not on the polyline through the observations: at
/// 100 Hz, samples of the polyline of 0.4 s EWAP observations hold the heading for 0.4 s and
/// then turn it within one interval, and the replay of such samples commanded yaw-rate
/// spikes of up to 200 rad/s at every observation.
fn resample(path: &RecordedPath, dt_s: f64) -> std::result::Result<RecordedPath, String> {
    let s = &path.samples;
    if s.len() < 2 {
        return Ok(path.clone());
    }
    let drive = Drive::replay_recorded(path).map_err(|e| format!("recorded path {}: {e}", path.id))?;
    let t0 = s[0].t_s;
    let n = ((s[s.len() - 1].t_s - t0) / dt_s).floor() as usize;
    let out = (0..=n)
        .map(|k| {
            let t = k as f64 * dt_s;
            let p = drive.reference(t).pose;
            locus_worlds::paths::PathSample { t_s: t0 + t, x_m: p.x_m, y_m: p.y_m }
        })
        .collect();
    Ok(RecordedPath { id: path.id, samples: out })
}

/// The checks of the path sets that need the world but generate nothing (for `locus check`
/// and before the prepare stage): rooms for `Rooms` endpoints, free goals, corridor rooms.
fn check_path_sets(world: &locus_worlds::World, params: &PlacementParams) -> std::result::Result<(), InputError> {
    let clearance_m = pathgen::PlannerConfig::default().endpoint_clearance_m;
    let sets = std::iter::once(("study.paths", &params.paths))
        .chain(params.validation.iter().map(|v| ("study.validation", v)));
    for (field, set) in sets {
        match set {
            PathSet::Planner { endpoints: PlannerEndpoints::Rooms, .. } if world.rooms().len() < 2 => {
                return Err(InputError::field(
                    field,
                    format!(
                        "world '{}' has {} room(s) and planner paths between rooms need two: set \
                         `endpoints: FreeSpace()` or `endpoints: Goals([(x, y), ...])`",
                        world.name(),
                        world.rooms().len()
                    ),
                ));
            }
            PathSet::Planner { endpoints: PlannerEndpoints::Goals(goals), .. } => {
                if let Some((i, g)) = goals.iter().enumerate().find(|(_, g)| !world.is_free(**g, clearance_m)) {
                    return Err(InputError::field(
                        format!("{field}.endpoints"),
                        format!(
                            "goal {i} ({}, {}) is not free floor {clearance_m} m from every solid of world '{}'",
                            g[0],
                            g[1],
                            world.name()
                        ),
                    ));
                }
            }
            PathSet::Corridor { room, .. } | PathSet::SocialForce { room, .. } => {
                CorridorSpec::from_room(world, room)
                    .map_err(|e| InputError::field(format!("{field}.room"), e.to_string()))?;
            }
            PathSet::Planner { .. } | PathSet::Recorded { .. } => {}
        }
    }
    Ok(())
}

impl Placement {
    /// What `locus check` can say without generating paths: the path sets fit the world.
    pub fn check(prepared: &Prepared, params: &PlacementParams) -> Result<Vec<String>> {
        check_path_sets(&prepared.world, params).map_err(|e| prepared.loaded.locate(e))?;
        Ok(Vec::new())
    }

    /// Generates candidates and paths, the clauses, and solves every cover counter.
    pub fn new(prepared: &Prepared, params: &PlacementParams) -> Result<Self> {
        Self::with_plan(params, Self::compute_plan(prepared, params)?)
    }

    /// The prepare stage: candidates, paths, clauses, and every cover counter solved.
    fn compute_plan(prepared: &Prepared, params: &PlacementParams) -> Result<PlacementPlan> {
        let exp = &prepared.experiment;
        let world = &prepared.world;
        let Body::FriWalk(fw) = &params.body else {
            return Err(InputError::field("study.body", "must be a FriWalk").into());
        };
        let dt_s = fw.odometry_period_s;
        let cap = if prepared.quick { exp.quick.paths } else { None };
        let t0 = Instant::now();
        let located = |field: &str, m: String| -> Error { prepared.loaded.locate(InputError::field(field, m)).into() };
        check_path_sets(world, params).map_err(|e| prepared.loaded.locate(e))?;
        let mut planner = None;
        let (paths, mut validation) = match &params.paths {
            PathSet::Recorded { train } => {
                let all: Vec<RecordedPath> = prepared
                    .recorded
                    .iter()
                    .filter(|p| p.samples.len() >= 2)
                    .map(|p| resample(p, dt_s))
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|m| located("study.paths", m))?;
                if all.is_empty() {
                    return Err(located("study.paths", "the dataset has no path with two samples or more".into()));
                }
                let train = cap.map_or(*train, |c| (*train).min(c)).min(all.len());
                let (a, b) = train_test_split(all, train, exp.seed);
                (a, b)
            }
            set => (
                generate_paths(world, set, exp.seed, dt_s, cap, &mut planner).map_err(|m| located("study.paths", m))?,
                Vec::new(),
            ),
        };
        if let Some(v) = &params.validation {
            validation = generate_paths(world, v, exp.seed.wrapping_add(1_000_003), dt_s, cap, &mut planner)
                .map_err(|m| located("study.validation", m))?;
        }
        if paths.is_empty() {
            return Err(located("study.paths", "the path set is empty".into()));
        }
        let path_time_s = t0.elapsed().as_secs_f64();

        // Candidate lattice: spaced so that the SDA's inscribed disc always holds one.
        let (r_in, _) = params.camera.sda.inscribed_circle();
        let spacing = params.candidate_spacing_m.unwrap_or_else(|| candidates::spacing_for_sda(r_in));
        // Only candidates on floor connected to where the paths start: a marker in a closed-off
        // pocket (the inside of a shelf block on an occupancy map) serves nobody.
        let mut seeds: Vec<[f64; 2]> = Vec::new();
        for s in paths.iter().filter_map(|p| p.samples.first()) {
            let p = [s.x_m, s.y_m];
            if world.is_free(p, 0.0) && !seeds.contains(&p) {
                seeds.push(p);
            }
        }
        let candidates = candidates::lattice(world, spacing, &params.no_landmark_zones, Some(&seeds))
            .map_err(|e| located("study.candidate_spacing_m", e.to_string()))?;
        if candidates.is_empty() {
            return Err(located("study.candidate_spacing_m", "no candidate location lies on the free floor".into()));
        }
        if candidates.len() > 2_000_000 {
            return Err(located(
                "study.candidate_spacing_m",
                format!(
                    "{} candidates: the lattice is too dense for this world; use a larger spacing",
                    candidates.len()
                ),
            ));
        }
        let index = LandmarkIndex::new(&candidates, params.camera.sda.r_max_m.max(0.5));

        let mut variants: Vec<(&'static str, bool)> = Vec::new();
        if params.rgbd.is_some() {
            variants.push(("rgbd", true));
            if params.compare_without_rgbd {
                variants.push(("no_rgbd", false));
            }
        } else {
            variants.push(("camera", false));
        }
        // Clauses of every configuration in one pass over the paths: they differ only in the
        // RGB-D camera, so the landmark camera's view and the odometry along each path are
        // computed once for all. Paths are independent: the workers (the study runs before the
        // Monte Carlo pool starts) take the next path in turn, so a worker with short paths or
        // more of the shared cores does not wait for the other; results go back in path order.
        // One line-of-sight cache per worker, kept across its paths (exact, so which worker
        // takes which path does not change a clause).
        let t_clauses = Instant::now();
        let platforms: Vec<Platform<'_>> = variants
            .iter()
            .map(|&(_, rgbd)| Platform {
                body: &params.body,
                camera: &params.camera,
                rgbd: if rgbd { params.rgbd.as_ref() } else { None },
                xi_m: params.xi_m,
                dt_s,
            })
            .collect();
        let workers = prepare_threads().min(paths.len()).max(1);
        let per_path: Vec<Vec<PathClauses>> = parallel_in_order_with(
            paths.len(),
            workers,
            || SightCache::new(world, index.points().len()),
            |sight, i| path_clauses_each(world, &platforms, &index, &paths[i], sight),
        );
        let clause_time_s = t_clauses.elapsed().as_secs_f64();
        // Per path and variant to per variant and path.
        let mut per_variant: Vec<Vec<PathClauses>> = variants.iter().map(|_| Vec::with_capacity(paths.len())).collect();
        for results in per_path {
            for (v, r) in per_variant.iter_mut().zip(results) {
                v.push(r);
            }
        }
        let mut configs = Vec::new();
        for ((name, rgbd), results) in variants.into_iter().zip(per_variant) {
            configs.push(Self::place(params, results, name, rgbd, candidates.len())?);
        }
        // The NBE of the validation uses pose fixes only, so with both configurations the
        // deployment made without RGB-D is the one validated (the EKF then also runs without).
        let ci = configs.iter().position(|c| !c.rgbd).unwrap_or(0);
        // Missed detections: the smallest n meeting (4.8) on the validated configuration.
        let cover_n = params.detection_confidence.and_then(|conf| Self::smallest_n(&configs[ci], conf));
        let chosen_n = cover_n.unwrap_or(params.cover_counters[0]);
        let sol = configs[ci].solutions.iter().position(|s| s.n == chosen_n).unwrap_or(0);
        let shown_paths = paths.iter().take(SHOWN_PATHS).map(|p| p.outline(SHOWN_PATH_TOLERANCE_M)).collect();
        Ok(PlacementPlan {
            candidates,
            path_count: paths.len(),
            shown_paths,
            validation,
            configs,
            chosen: (ci, sol),
            path_time_s,
            clause_time_s,
            cover_n,
        })
    }

    /// The study around a computed (or deserialised) plan.
    fn with_plan(params: &PlacementParams, plan: PlacementPlan) -> Result<Self> {
        let (ci, sol) = plan.chosen;
        let chosen = plan.configs.get(ci).and_then(|c| c.solutions.get(sol));
        let Some(chosen) = chosen else {
            return Err(Error::Run("the placement plan names a deployment it does not hold".into()));
        };
        let mut pts = Vec::with_capacity(chosen.greedy.len());
        for &i in &chosen.greedy {
            let p = plan.candidates.get(i as usize).ok_or_else(|| {
                Error::Run(format!("the placement plan's deployment names candidate {i}, which it does not hold"))
            })?;
            pts.push(*p);
        }
        let landmarks = Arc::new(LandmarkIndex::new(&pts, params.camera.sda.r_max_m.max(0.5)));
        Ok(Self { params: params.clone(), plan, landmarks })
    }

    /// One configuration from its clauses (`results`, per path): the reductions and every
    /// cover counter's solution.
    fn place(
        params: &PlacementParams,
        results: Vec<PathClauses>,
        name: &'static str,
        rgbd: bool,
        n_candidates: usize,
    ) -> Result<Config> {
        let empty_windows = results.iter().map(|r| r.empty_windows).sum();
        let all: Vec<Vec<u32>> = results.iter().flat_map(|r| r.clauses.iter().cloned()).collect();
        let clauses_generated = all.len();
        let unreduced =
            CoverProblem::new(n_candidates, all).map_err(|e| Error::Run(format!("placement {name}: {e}")))?;
        let solver = params.exact_solver.solver().ok_or_else(|| {
            Error::Run(format!("placement {name}: this build has no {:?} solver", params.exact_solver))
        })?;
        // A superset of a clause shorter than n is not implied by it: each n has its own
        // reduction, but counters between which no clause length lies share one.
        let counters = &params.cover_counters;
        // The problem kept in the plan is reduced for n = 1 (the thesis's reduction).
        let with_one: Vec<u32> = counters.iter().copied().chain([1]).collect();
        let reductions = ReducedSets::new(&unreduced, &with_one);
        let reduced_one = reductions.for_counter(counters.len());
        let (clauses_after_reduction, candidates_seen) = (reduced_one.clauses.len(), reduced_one.used_candidates());
        let seen: Vec<&[u32]> = results.iter().map(|r| r.seen.as_slice()).collect();
        // The counters are independent: solved on the prepare workers, in counter order. With
        // a single counter, its own steps run side by side instead (see `solve_counter`).
        let workers = prepare_threads().min(counters.len()).max(1);
        let solve = |i: usize| -> Result<Solution> {
            let n = counters[i];
            Self::solve_counter(reductions.for_counter(i), n, params, solver, &seen, counters.len() == 1)
                .map_err(|e| Error::Run(format!("placement {name}, n = {n}: {e}")))
        };
        // Every counter is solved; the error reported is the first counter's that failed.
        let solutions = parallel_in_order(counters.len(), workers, solve).into_iter().collect::<Result<Vec<_>>>()?;
        Ok(Config {
            name: name.to_string(),
            rgbd,
            clauses_after_reduction,
            candidates_seen,
            per_path: results.into_iter().map(|r| r.clauses).collect(),
            empty_windows,
            clauses_generated,
            solutions,
        })
    }

    /// Greedy, LP bound and rounding, local search and the exact minimum for cover counter `n`
    /// on `problem` (reduced for `n`); the LP and the exact solve on its presolved core
    /// ([`CoverProblem::core_for`]), the exact solve seeded with the local search's cover mapped
    /// onto it. With `split` (a single counter, so the prepare workers
    /// are not busy with the others), work that does not need what precedes it runs beside
    /// it: a solver that ignores the start ([`MilpSolver::uses_start`]: HiGHS) begins the
    /// exact solve as soon as the core is presolved, beside the heuristics; otherwise the local search from the greedy
    /// cover runs beside the LP (see [`Placement::heuristics`]). Either gives what the serial
    /// order gives.
    fn solve_counter(
        problem: &CoverProblem,
        n: u32,
        params: &PlacementParams,
        solver: &dyn MilpSolver,
        seen: &[&[u32]],
        split: bool,
    ) -> std::result::Result<Solution, CoverError> {
        // The LP and the exact solve work on the core (dominated candidates removed: the same
        // minimum and LP optimum on a far smaller program), the heuristics on the problem.
        let t = Instant::now();
        let core = problem.core_for(n);
        let core_time_s = t.elapsed().as_secs_f64();
        let finish =
            |h: Heuristics, exact: ExactOutcome, exact_time_s: f64| -> std::result::Result<Solution, CoverError> {
                Self::checked_on(problem, n, &exact)?;
                Ok(Self::finish_counter(h, exact, (core_time_s, exact_time_s), &core, n, params, seen))
            };
        if !split || solver.uses_start() {
            let h = Self::heuristics(problem, &core.problem, n, params, solver, split)?;
            let t = Instant::now();
            let exact = match h.proven() {
                Some(outcome) => outcome,
                None => core.problem.exact(n, &core.map_cover(&h.local_search), params.exact_node_limit, solver)?,
            };
            return finish(h, exact, t.elapsed().as_secs_f64());
        }
        // Set once the solve is not needed: the LP bound proves the local search's cover
        // minimum (the serial order then never runs it), the heuristics failed, or they
        // panicked (the guard; the scope would otherwise wait for the whole solve before
        // passing the panic on). HiGHS notices it at its next limit check: its presolve and
        // root LP run uninterrupted (~0.35 s on placement_floor_thesis).
        let cancel = std::sync::atomic::AtomicBool::new(false);
        struct CancelOnUnwind<'a>(&'a std::sync::atomic::AtomicBool);
        impl Drop for CancelOnUnwind<'_> {
            fn drop(&mut self) {
                if std::thread::panicking() {
                    self.0.store(true, std::sync::atomic::Ordering::Relaxed);
                }
            }
        }
        std::thread::scope(|scope| {
            let early = scope.spawn(|| {
                let t = Instant::now();
                let run = core.problem.exact_early(n, params.exact_node_limit, solver, &cancel);
                (run, t.elapsed().as_secs_f64())
            });
            let guard = CancelOnUnwind(&cancel);
            let heuristics = Self::heuristics(problem, &core.problem, n, params, solver, false);
            drop(guard);
            let proven = heuristics.as_ref().ok().map(Heuristics::proven);
            if !matches!(proven, Some(None)) {
                cancel.store(true, std::sync::atomic::Ordering::Relaxed);
            }
            let joined = early.join();
            // As in the serial order: the heuristics' error first, and the solve (its error,
            // or a panic) only where it is used.
            let h = heuristics?;
            let t = Instant::now();
            let (exact, exact_time_s) = match proven.flatten() {
                Some(outcome) => (outcome, t.elapsed().as_secs_f64()),
                None => {
                    let (run, solve_s) = joined.unwrap_or_else(|p| std::panic::resume_unwind(p));
                    let run = run?.ok_or_else(|| CoverError::Solver("the exact solve stopped while needed".into()))?;
                    // The solve's own duration (most of it ran beside the heuristics).
                    (core.problem.exact_after(n, &core.map_cover(&h.local_search), run)?, solve_s)
                }
            };
            finish(h, exact, exact_time_s)
        })
    }

    /// Greedy, LP bound (on `core`, the presolved `problem`) and rounding and the local
    /// searches for cover counter `n`. With
    /// `split`, the local search from the greedy cover runs beside the LP (it needs nothing of
    /// it; whether it is used still depends on the LP rounding's search, exactly as when run
    /// after it).
    fn heuristics(
        problem: &CoverProblem,
        core: &CoverProblem,
        n: u32,
        params: &PlacementParams,
        solver: &dyn MilpSolver,
        split: bool,
    ) -> std::result::Result<Heuristics, CoverError> {
        // One index of the clauses for every algorithm below.
        let ix = problem.indexed();
        let t = Instant::now();
        let raw = ix.greedy(n);
        // Later picks can make earlier ones redundant (a greedy artefact on the regular
        // clause structure of corridors): drop those, keeping a cover.
        let greedy = ix.prune(&raw, n);
        let greedy_time_s = t.elapsed().as_secs_f64();
        let moves = params.local_search_moves;
        let t = Instant::now();
        let (lp, from_greedy) = if split {
            std::thread::scope(|scope| {
                let lp = scope.spawn(|| core.lp_relaxation_with(n, solver));
                // Started with the LP's bound unknown: the search then stops only at a local
                // optimum or out of moves, which is where it stops anyway unless it reaches the
                // bound (then both give a cover of the bound's size; see below).
                let timed = Instant::now();
                let cover = ix.local_search_to(&greedy, n, moves, 0);
                let lp = lp.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
                (lp, Some((cover, timed.elapsed().as_secs_f64())))
            })
        } else {
            (core.lp_relaxation_with(n, solver), None)
        };
        let lp = lp?;
        let rounding = ix.round(&lp, n);
        let lp_time_s = t.elapsed().as_secs_f64();
        // The better heuristic: swaps from the LP rounding's cover (pruned) and, unless that
        // reaches the LP bound, from the greedy's; the smaller kept (the LP's on a tie).
        let t = Instant::now();
        let bound = integral_bound(lp.objective);
        let mut local_search = ix.local_search_to(&rounding, n, moves, bound);
        if local_search.len() > bound {
            let from_greedy = match &from_greedy {
                Some((cover, _)) => cover.clone(),
                None => ix.local_search_to(&greedy, n, moves, bound),
            };
            if from_greedy.len() < local_search.len() {
                local_search = from_greedy;
            }
        }
        let local_search_time_s = t.elapsed().as_secs_f64() + from_greedy.as_ref().map_or(0.0, |(_, s)| *s);
        Ok(Heuristics {
            raw: raw.len(),
            greedy,
            local_search,
            m_b: lp.objective,
            bound,
            rounded: rounding.len(),
            greedy_time_s,
            local_search_time_s,
            lp_time_s,
            clauses: problem.clauses.len(),
        })
    }

    /// `exact`'s cover, found on the core, checked against the problem itself (the core's
    /// covers cover it; a failure would be a presolve bug, reported rather than deployed).
    fn checked_on(problem: &CoverProblem, n: u32, exact: &ExactOutcome) -> std::result::Result<(), CoverError> {
        match exact.best.as_ref().map(|b| problem.uncovered(b, n)) {
            Some(missed) if missed != 0 => Err(CoverError::Solver(format!(
                "the exact cover, found on the presolved core, leaves {missed} clauses under-covered"
            ))),
            _ => Ok(()),
        }
    }

    /// The counter's solution from its heuristics and exact outcome (`times`: the presolve's
    /// and the exact solve's).
    fn finish_counter(
        h: Heuristics,
        mut exact: ExactOutcome,
        (core_time_s, exact_time_s): (f64, f64),
        core: &CoverCore,
        n: u32,
        params: &PlacementParams,
        seen: &[&[u32]],
    ) -> Solution {
        // The LP relaxation bounds the minimum too (the solver's root bound is the same up to
        // round-off, but an interrupted solve may report none).
        exact.lower_bound = exact.lower_bound.max(h.bound);
        if let Some(best) = &exact.best {
            exact.lower_bound = exact.lower_bound.min(best.len());
            exact.optimal = best.len() == exact.lower_bound;
        }
        // Landmarks each path passes (seen at least once) with this deployment.
        let chosen: std::collections::HashSet<u32> = h.greedy.iter().copied().collect();
        let zeta = seen
            .iter()
            .map(|seen| {
                let m = seen.iter().filter(|c| chosen.contains(c)).count() as u32;
                zeta(m, n, params.camera.miss_probability)
            })
            .collect();
        Solution {
            n,
            greedy_raw: h.raw,
            greedy: h.greedy,
            local_search: h.local_search,
            m_b: h.m_b,
            rounded: h.rounded,
            exact,
            greedy_time_s: h.greedy_time_s,
            local_search_time_s: h.local_search_time_s,
            lp_time_s: h.lp_time_s,
            exact_time_s,
            core_time_s,
            zeta,
            clauses: h.clauses,
            core_clauses: core.problem.clauses.len(),
            core_candidates: core.problem.used_candidates(),
        }
    }

    /// The cover counter configuration `c` deploys: the smallest meeting the detection
    /// confidence, else the first listed.
    fn deployed_n(&self, c: &Config) -> u32 {
        self.params
            .detection_confidence
            .and_then(|conf| Self::smallest_n(c, conf))
            .unwrap_or(self.params.cover_counters[0])
    }

    /// The smallest listed cover counter whose greedy deployment gives every path
    /// `1 - zeta(m_i, n) > confidence` (thesis (4.8)).
    fn smallest_n(config: &Config, confidence: f64) -> Option<u32> {
        config.solutions.iter().find(|s| s.zeta.iter().all(|z| 1.0 - z > confidence)).map(|s| s.n)
    }

    /// The share of paths all of whose clauses `chosen` covers (the NBE criterion of the
    /// placement: u_p <= xi along the path).
    fn paths_satisfied(config: &Config, chosen: &[u32], n_candidates: usize) -> f64 {
        let mut mark = vec![false; n_candidates];
        for &c in chosen {
            mark[c as usize] = true;
        }
        let ok = config.per_path.iter().filter(|cl| cl.iter().all(|c| c.iter().any(|i| mark[*i as usize]))).count();
        ok as f64 / config.per_path.len().max(1) as f64
    }

    fn validation_sim(&self, prepared: &Prepared, k: usize, run: usize) -> Result<Option<Simulation>> {
        let path = &self.plan.validation[k];
        let poses = pathgen::sample_poses(path);
        let Some(start) = poses.first().copied() else { return Ok(None) };
        let Body::FriWalk(fw) = &self.params.body else { return Ok(None) };
        // Planned here (the engine would plan it too) for its duration: where the walker
        // slows down for turns sharper than it can take, the walk lasts longer.
        let drive = Drive::replay_recorded(path)
            .and_then(|mut d| d.plan_within(&self.params.body.turn_limits()).map(|()| d))
            .map_err(|e| Error::Run(format!("validation path {}: {e}", path.id)))?;
        let walk_s = drive.duration_s().unwrap_or_else(|| path.duration_s());
        let n = self.params.camera.covariance.matrix();
        let period_ns = odometry_period_ns(fw);
        let use_rgbd = self.plan.configs[self.plan.chosen.0].rgbd;
        let robot = RobotConfig {
            name: format!("path{}", path.id),
            body: self.params.body.clone(),
            start,
            drive,
            estimators: vec![EstimatorSpec::Nbe, EstimatorSpec::Ekf],
            initial_covariance: n,
            odometry_period_ns: period_ns.max(1),
            control_period_ns: 10_000_000,
            noise_entity: Some(k as u64),
            sensors: Sensors {
                camera: Some(CameraConfig {
                    aruco: self.params.camera.clone(),
                    landmarks: self.landmarks.clone(),
                    rgbd: if use_rgbd { self.params.rgbd.clone() } else { None },
                    reading_period_ns: 0,
                }),
                ..Sensors::default()
            },
        };
        let duration_ns = ((walk_s + 1.0) * 1e9) as u64;
        let cfg = SimConfig {
            seed: prepared.experiment.seed,
            run: run as u64,
            log_period_ns: period_ns.max(1_000_000),
            duration_ns,
            stop_when_drives_finish: true,
            ..prepared.sim_config(run, 1)
        };
        // A held-out path may start where the FriWalk's disc does not fit (a pedestrian
        // hugging a wall): it is skipped and counted.
        match Simulation::new(prepared.world.clone(), vec![robot], cfg) {
            Ok(sim) => Ok(Some(sim)),
            Err(locus_engine::EngineError::StartBlocked { .. }) => Ok(None),
            Err(e) => Err(Error::Run(format!("validation path {}: {e}", path.id))),
        }
    }
}

/// Collects a validation run.
struct Collector {
    tracks: Vec<Track>,
    /// Camera frame period, and the time of the last detection: only the first detection of
    /// a sighting (after at least one frame without) counts as "just before a detection"
    /// (thesis Fig. 4.11); the following frames re-detect the same landmark 10-200 ms later.
    frame_ns: u64,
    last_fix: Option<SimTime>,
}

impl Sink for Collector {
    fn sample(&mut self, _t: SimTime, s: &locus_engine::RobotSample<'_>) {
        for (k, e) in s.estimates.iter().enumerate() {
            let err = locus_robots::metrics::position_error_m(&e.pose, &s.true_pose);
            let tr = &mut self.tracks[k];
            tr.max_up_m = tr.max_up_m.max(u_p(&e.covariance));
            tr.max_error_m = tr.max_error_m.max(err);
        }
    }
    fn interests(&self) -> Interests {
        Interests { planned_paths: false, events: EventMask::LANDMARK_DETECTED }
    }
    fn event(&mut self, t: SimTime, event: &SimEvent) {
        if let EventKind::LandmarkDetected { truth, before, .. } = &event.kind {
            let new_sighting =
                self.last_fix.is_none_or(|l| t.as_nanos() - l.as_nanos() > self.frame_ns + self.frame_ns / 2);
            self.last_fix = Some(t);
            if new_sighting {
                for (k, b) in before.iter().enumerate() {
                    self.tracks[k].before_fix.push([b.pose.x_m - truth.x_m, b.pose.y_m - truth.y_m]);
                }
            }
        }
    }
}

impl Study for Placement {
    type Params = PlacementParams;
    type Plan = PlacementPlan;
    type Run = RunRecord;

    fn build(prepared: &Prepared, params: &PlacementParams, plan: Option<PlacementPlan>) -> Result<Self> {
        match plan {
            Some(plan) => Self::with_plan(params, plan),
            None => Self::new(prepared, params),
        }
    }

    fn plan(&self) -> &PlacementPlan {
        &self.plan
    }

    fn run(&self, prepared: &Prepared, run: usize, threads: usize, extra: &mut dyn Sink) -> Result<RunRecord> {
        // What the recording shows besides the simulated walk: the candidates, the
        // deployment and (a sample of) the paths it was placed for.
        extra.overlay(run, "candidates", &self.plan.candidates, &[]);
        extra.overlay(run, "landmarks", self.landmarks.points(), &[]);
        extra.overlay(run, "placement_paths", &[], &self.plan.shown_paths);
        let frame_ns = match &self.params.body {
            Body::FriWalk(fw) => odometry_period_ns(fw),
            Body::Unicycle(_) => 0,
        };
        // One held-out path: its tracks (empty when it was skipped) and numerics.
        let path = |k: usize, extra: Option<&mut dyn Sink>| -> Result<(Vec<Track>, Numerics)> {
            let Some(mut sim) = self.validation_sim(prepared, k, run)? else {
                return Ok((Vec::new(), Numerics::default()));
            };
            let mut col = Collector { tracks: vec![Track::default(); 2], frame_ns, last_fix: None };
            let report = match extra {
                Some(extra) => {
                    let mut tee = Tee::new(vec![&mut col, extra]);
                    sim.run(run, &mut tee)
                }
                None => sim.run(run, &mut col),
            }
            .map_err(|e| Error::Run(format!("run {run}, validation path {}: {e}", self.plan.validation[k].id)))?;
            Ok((col.tracks, Numerics::of(&report)))
        };
        let count = self.plan.validation.len();
        // The recording shows the first held-out path of run 0: it runs here, with the sink;
        // the others on the run's threads (each path is its own simulation).
        let mut results = Vec::with_capacity(count);
        if count > 0 {
            results.push(path(0, Some(extra)));
        }
        results.extend(parallel_in_order(count.saturating_sub(1), threads, |i| path(i + 1, None)));
        let mut paths = Vec::with_capacity(count);
        let mut numerics = Numerics::default();
        for r in results {
            let (tracks, n) = r?;
            numerics = numerics + n;
            paths.push(tracks);
        }
        Ok(RunRecord { paths, numerics })
    }

    fn numerics(run: &RunRecord) -> Numerics {
        run.numerics
    }

    fn report(&self, prepared: &Prepared, runs: &[RunRecord]) -> Result<Report> {
        let xi = self.params.xi_m;
        let nc = self.plan.candidates.len();
        let solver_name = self.params.exact_solver.solver().map_or("unavailable", |s| s.name());
        let mut configs_json = Vec::new();
        for c in &self.plan.configs {
            let used = c.candidates_seen;
            let sols: Vec<serde_json::Value> = c
                .solutions
                .iter()
                .map(|s| {
                    let optimum = s.exact.optimal.then_some(s.exact.lower_bound);
                    let gap = |size: usize, to: usize| size as i64 - to as i64;
                    json!({
                        "n": s.n,
                        "clauses": s.clauses,
                        "core_clauses": s.core_clauses,
                        "core_candidates": s.core_candidates,
                        "greedy": s.greedy.len(),
                        "greedy_before_pruning": s.greedy_raw,
                        "local_search": s.local_search.len(),
                        "lp_lower_bound_m_b": s.m_b,
                        "lp_rounding_upper_bound_M_b": s.rounded,
                        "exact_solver": solver_name,
                        "exact_status": if s.exact.optimal { "optimal" } else { "node limit reached" },
                        "exact_minimum": optimum,
                        "exact_best_found": s.exact.best.as_ref().map(Vec::len),
                        "exact_lower_bound": s.exact.lower_bound,
                        "exact_nodes": s.exact.nodes,
                        "greedy_between_bounds": (s.greedy.len() as f64) >= s.m_b - 1e-6 && s.greedy.len() <= s.rounded,
                        "greedy_gap_to_optimum": optimum.map(|o| gap(s.greedy.len(), o)),
                        "local_search_gap_to_optimum": optimum.map(|o| gap(s.local_search.len(), o)),
                        "greedy_gap_to_lower_bound": gap(s.greedy.len(), s.exact.lower_bound),
                        "local_search_gap_to_lower_bound": gap(s.local_search.len(), s.exact.lower_bound),
                        "paths_meeting_xi_by_clauses": Self::paths_satisfied(c, &s.greedy, nc),
                        "max_zeta": s.zeta.iter().copied().fold(0.0, f64::max),
                    })
                })
                .collect();
            configs_json.push(json!({
                "name": c.name,
                "rgbd": c.rgbd,
                "clauses_generated": c.clauses_generated,
                "clauses_after_reduction": c.clauses_after_reduction,
                "windows_without_candidates": c.empty_windows,
                "candidates_seen": used,
                "cover_counter_meeting_detection_confidence": self.params.detection_confidence.and_then(|conf| Self::smallest_n(c, conf)),
                "solutions": sols,
            }));
        }
        // Random baseline (thesis Fig. 4.5) on the main configuration.
        let main = &self.plan.configs[0];
        let mut rng = ChaCha8Rng::seed_from_u64(prepared.experiment.seed ^ 0x5eed_fa11);
        let mut random_groups = Vec::new();
        let mut random_json = Vec::new();
        for &f in &self.params.random_fractions {
            let shares: Vec<f64> = (0..self.params.random_repeats)
                .map(|_| Self::paths_satisfied(main, &random_deployment(nc, f, &mut rng), nc))
                .collect();
            let mean = shares.iter().sum::<f64>() / shares.len().max(1) as f64;
            random_json.push(json!({"fraction": f, "landmarks": (f * nc as f64).round(), "mean_paths_meeting_xi": mean,
                "min": shares.iter().copied().fold(f64::INFINITY, f64::min), "max": shares.iter().copied().fold(0.0, f64::max)}));
            random_groups.push((format!("{:.0} %", f * 100.0), shares.iter().map(|s| s * 100.0).collect::<Vec<_>>()));
        }
        // Validation.
        let labels = ["nbe", "ekf"];
        let mut validation_json = serde_json::Map::new();
        let mut scatter: Vec<Vec<[f64; 2]>> = vec![Vec::new(); 2];
        for (k, label) in labels.iter().enumerate() {
            let (mut up_ok, mut err_ok, mut total) = (0usize, 0usize, 0usize);
            for run in runs {
                for tracks in &run.paths {
                    let Some(t) = tracks.get(k) else { continue };
                    total += 1;
                    up_ok += usize::from(t.max_up_m <= xi);
                    err_ok += usize::from(t.max_error_m <= xi);
                    scatter[k].extend(&t.before_fix);
                }
            }
            validation_json.insert(
                (*label).into(),
                json!({
                    "path_runs": total,
                    "share_u_p_within_xi": if total > 0 { json!(up_ok as f64 / total as f64) } else { serde_json::Value::Null },
                    "share_error_within_xi": if total > 0 { json!(err_ok as f64 / total as f64) } else { serde_json::Value::Null },
                    "detections": scatter[k].len(),
                }),
            );
        }
        let skipped = runs.iter().map(|r| r.paths.iter().filter(|t| t.is_empty()).count()).sum::<usize>();
        let chosen = &self.plan.configs[self.plan.chosen.0].solutions[self.plan.chosen.1];
        let metrics = json!({
            "xi_m": xi,
            "u_p_of_N_m": u_p(&self.params.camera.covariance.matrix()),
            "candidates": nc,
            "paths": self.plan.path_count,
            "validation_paths": self.plan.validation.len(),
            "validation_paths_skipped": skipped,
            "configs": configs_json,
            "cover_counter_meeting_detection_confidence": self.plan.cover_n,
            "deployment": {"config": self.plan.configs[self.plan.chosen.0].name, "n": chosen.n, "landmarks": chosen.greedy.len()},
            "random_baseline": random_json,
            "validation": validation_json,
        });

        let mut csv = Csv::new(&[
            "run",
            "nbe_share_u_p_within_xi",
            "nbe_share_error_within_xi",
            "ekf_share_u_p_within_xi",
            "ekf_share_error_within_xi",
        ]);
        for (r, run) in runs.iter().enumerate() {
            let mut row = vec![r.to_string()];
            for k in 0..2 {
                let ts: Vec<&Track> = run.paths.iter().filter_map(|t| t.get(k)).collect();
                let n = ts.len().max(1) as f64;
                row.push(fmt_f64(ts.iter().filter(|t| t.max_up_m <= xi).count() as f64 / n));
                row.push(fmt_f64(ts.iter().filter(|t| t.max_error_m <= xi).count() as f64 / n));
            }
            csv.row(&row);
        }

        // Plots.
        let mut plots = Vec::new();
        let perr = |name: &str, e: plot::PlotError| Error::Run(format!("plot {name}: {e}"));
        let outlines = prepared.world.outline_polylines();
        let shown: Vec<(String, Vec<[f64; 2]>)> =
            self.plan.shown_paths.iter().map(|p| (String::new(), p.clone())).collect();
        for c in &self.plan.configs {
            let s = &c.solutions[0];
            let chosen_pts: Vec<[f64; 2]> = s.greedy.iter().map(|&i| self.plan.candidates[i as usize]).collect();
            let map = plot::MapPlot {
                title: format!(
                    "{}: {} candidates, {} landmarks placed (greedy, n = {}, {})",
                    prepared.experiment.name,
                    nc,
                    s.greedy.len(),
                    s.n,
                    c.name
                ),
                outlines: outlines.clone(),
                paths: shown.clone(),
                point_sets: vec![
                    ("candidates".into(), self.plan.candidates.clone(), plot::Marker::Cross),
                    ("landmarks (greedy)".into(), chosen_pts, plot::Marker::FilledCircle),
                ],
                ..Default::default()
            };
            let name = format!("map_{}.svg", c.name);
            plots.push((name.clone(), plot::render_map(&map).map_err(|e| perr(&name, e))?));
        }
        if self.params.cover_counters.len() > 1 {
            let series = self
                .plan
                .configs
                .iter()
                .flat_map(|c| {
                    let g = c.solutions.iter().map(|s| (s.n as f64, s.greedy.len() as f64)).collect();
                    let ls = c.solutions.iter().map(|s| (s.n as f64, s.local_search.len() as f64)).collect();
                    let bound = c.solutions.iter().map(|s| (s.n as f64, s.exact.lower_bound as f64)).collect();
                    let lb = c.solutions.iter().map(|s| (s.n as f64, s.m_b)).collect();
                    vec![
                        plot::Series::line(format!("greedy ({})", c.name), g),
                        plot::Series::line(format!("local search ({})", c.name), ls),
                        plot::Series::line(format!("proven lower bound ({})", c.name), bound),
                        plot::Series::line(format!("m_b ({})", c.name), lb),
                    ]
                })
                .collect();
            let lp = plot::LinePlot {
                title: format!(
                    "{}: landmarks against the cover counter n (thesis Table 4.6)",
                    prepared.experiment.name
                ),
                x_label: "cover counter n".into(),
                y_label: "landmarks".into(),
                series,
                ..Default::default()
            };
            plots.push((
                "landmarks_vs_n.svg".into(),
                plot::render_line(&lp).map_err(|e| perr("landmarks_vs_n.svg", e))?,
            ));
        }
        if !random_groups.is_empty() {
            let share = 100.0 * main.solutions[0].greedy.len() as f64 / nc as f64;
            let bp = plot::BoxPlot {
                title: format!(
                    "{}: paths meeting xi with random deployments (thesis Fig. 4.5)",
                    prepared.experiment.name
                ),
                x_label: "landmarks placed at random, % of candidates".into(),
                y_label: "paths meeting xi [%]".into(),
                groups: random_groups,
                group_x: Some(self.params.random_fractions.iter().map(|f| f * 100.0).collect()),
                vline: Some((share, format!("greedy ({share:.1} %): 100 % of paths"))),
                ..Default::default()
            };
            plots.push((
                "random_vs_greedy.svg".into(),
                plot::render_box(&bp).map_err(|e| perr("random_vs_greedy.svg", e))?,
            ));
        }
        if scatter.iter().any(|s| s.len() > 2) {
            let cov = |pts: &[[f64; 2]]| -> [[f64; 2]; 2] {
                let n = pts.len().max(1) as f64;
                let (mx, my) = (pts.iter().map(|p| p[0]).sum::<f64>() / n, pts.iter().map(|p| p[1]).sum::<f64>() / n);
                let (mut a, mut b, mut d) = (0.0, 0.0, 0.0);
                for p in pts {
                    a += (p[0] - mx).powi(2);
                    b += (p[0] - mx) * (p[1] - my);
                    d += (p[1] - my).powi(2);
                }
                [[a / n, b / n], [b / n, d / n]]
            };
            let map = plot::MapPlot {
                title: format!(
                    "{}: position errors just before each detection (thesis Fig. 4.11)",
                    prepared.experiment.name
                ),
                x_label: "e_x [m]".into(),
                y_label: "e_y [m]".into(),
                point_sets: vec![
                    ("NBE".into(), scatter[0].clone(), plot::Marker::Circle),
                    ("EKF".into(), scatter[1].clone(), plot::Marker::FilledCircle),
                ],
                ellipses: vec![
                    plot::Ellipse {
                        center: [0.0, 0.0],
                        cov_xy: cov(&scatter[0]),
                        extent: plot::EllipseExtent::Sigma(1.0),
                        label: "NBE covariance".into(),
                        style: plot::LineStyle::Dashed,
                    },
                    plot::Ellipse {
                        center: [0.0, 0.0],
                        cov_xy: cov(&scatter[1]),
                        extent: plot::EllipseExtent::Sigma(1.0),
                        label: "EKF covariance".into(),
                        style: plot::LineStyle::Solid,
                    },
                ],
                circles: vec![([0.0, 0.0], xi, format!("xi = {xi} m"))],
                ..Default::default()
            };
            plots.push((
                "errors_before_detection.svg".into(),
                plot::render_map(&map).map_err(|e| perr("errors_before_detection.svg", e))?,
            ));
        }

        // Wall times go to their own file: summary.json stays byte-identical for any thread
        // count, machine and load (the exact solver's budget counts nodes, not seconds).
        let timings = json!({
            "path_generation_s": self.plan.path_time_s,
            // Every configuration's clauses come from one pass over the paths.
            "clause_generation_s": self.plan.clause_time_s,
            "configs": self.plan.configs.iter().map(|c| json!({
                "name": c.name,
                "solutions": c.solutions.iter().map(|s| json!({
                    "n": s.n, "greedy_s": s.greedy_time_s, "local_search_s": s.local_search_time_s, "core_s": s.core_time_s,
                    "lp_s": s.lp_time_s, "exact_s": s.exact_time_s,
                })).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
        });
        let mut timings_text =
            serde_json::to_string_pretty(&timings).map_err(|e| Error::Run(format!("serialising timings: {e}")))?;
        timings_text.push('\n');
        // Deployment files.
        let mut files = vec![("timings.json".to_string(), timings_text.into_bytes())];
        let mut lcsv = Csv::new(&["config", "n", "index", "x_m", "y_m"]);
        for c in &self.plan.configs {
            for s in &c.solutions {
                for &i in &s.greedy {
                    let p = self.plan.candidates[i as usize];
                    lcsv.row(&[c.name.to_string(), s.n.to_string(), i.to_string(), fmt_f64(p[0]), fmt_f64(p[1])]);
                }
            }
        }
        files.push(("landmarks.csv".to_string(), lcsv.as_str().as_bytes().to_vec()));
        let overlay = {
            let mut s = format!(
                "// Landmarks placed by locus for world '{}' (config {}, n = {}): a RON overlay, one (x, y) per landmark, m.\n(\n    world: \"{}\",\n    landmarks: [\n",
                prepared.world.name(),
                self.plan.configs[self.plan.chosen.0].name,
                chosen.n,
                prepared.world.name()
            );
            for &i in &chosen.greedy {
                let p = self.plan.candidates[i as usize];
                s.push_str(&format!("        ({}, {}),\n", fmt_f64(p[0]), fmt_f64(p[1])));
            }
            s.push_str("    ],\n)\n");
            s
        };
        files.push(("landmarks.ron".to_string(), overlay.into_bytes()));
        // The LP files, from the clauses the plan keeps (not stored in it: at the thesis's
        // size each is tens of megabytes in every checkpoint and shard).
        let mut wanted: Vec<(&Config, u32)> = Vec::new();
        for c in &self.plan.configs {
            match self.params.lp_files {
                LpFiles::Off => {}
                LpFiles::All => wanted.extend(c.solutions.iter().map(|s| (c, s.n))),
                LpFiles::Deployed => wanted.push((c, self.deployed_n(c))),
            }
        }
        let texts = parallel_in_order(wanted.len(), prepare_threads(), |i| {
            let (c, n) = wanted[i];
            let mut problem = CoverProblem::new(nc, c.per_path.iter().flatten().cloned().collect())
                .map_err(|e| Error::Run(format!("placement {}: {e}", c.name)))?;
            problem.reduce_for(n);
            Ok::<_, Error>((format!("coverage_{}_n{n}.lp", c.name), problem.to_cplex_lp(n).into_bytes()))
        });
        for t in texts {
            files.push(t?);
        }
        Ok(Report { metrics, runs_csv: csv, plots, files })
    }
}

#[cfg(all(test, feature = "highs"))]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// The counter's outcome without its wall times.
    fn outcome(s: &Solution) -> serde_json::Value {
        let mut v = serde_json::to_value(s).expect("a solution serialises");
        v.as_object_mut().expect("an object").retain(|k, _| !k.ends_with("_time_s"));
        v
    }

    /// With a spare core HiGHS's exact solve starts beside the heuristics (and is stopped when
    /// the LP bound makes it unneeded): the counter's outcome is the serial order's, on random
    /// instances where the solve is needed and where it is not.
    #[test]
    fn the_early_exact_solve_gives_the_serial_outcome() {
        let params: PlacementParams = ron::from_str(
            "#![enable(unwrap_variant_newtypes)] (xi_m: 0.8, body: FriWalk(sigma_v2_m2ps2: 0.09, sigma_omega2_rad2ps2: 0.64, sigma_v_omega: 0.0, \
             odometry_period_s: 0.01), paths: Planner(count: 10), exact_solver: Highs, local_search_moves: 3)",
        )
        .expect("params");
        let solver = params.exact_solver.solver().expect("built with highs");
        let (mut solved, mut proven) = (0, 0);
        for seed in 0..40u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let clauses: Vec<Vec<u32>> =
                (0..160).map(|_| (0..rng.random_range(2..=9)).map(|_| rng.random_range(0..60u32)).collect()).collect();
            let problem = CoverProblem::new(60, clauses).expect("clauses");
            let seen: Vec<&[u32]> = Vec::new();
            for n in [1, 2] {
                let serial = Placement::solve_counter(&problem, n, &params, solver, &seen, false).expect("serial");
                let early = Placement::solve_counter(&problem, n, &params, solver, &seen, true).expect("early");
                assert_eq!(outcome(&serial), outcome(&early), "seed {seed}, n {n}");
                if serial.exact.nodes > 0 { solved += 1 } else { proven += 1 }
            }
        }
        assert!(solved >= 10 && proven >= 10, "solved {solved}, proven by the LP bound {proven}");
    }
}
