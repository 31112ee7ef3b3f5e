//! The `tracking` study (thesis chapter 6): robots fuse encoder predictions with UWB ranging
//! rounds requested by a trigger policy, over a shared radio medium.
//!
//! Every *cell* is one (variant, policy) pair: a variant changes the setup (odometry noise
//! `k`, range variance `nu`, speed, fleet size, channel access, TWR scheme), a policy sets the
//! robots' trigger. All cells of a Monte Carlo run use the same seed and robot indices, so
//! every policy sees the same odometry noise (common random numbers, DESIGN.md).
//!
//! Per cell it reports the position-error CDF over all log samples and at the worst case
//! (just before each fusion, as thesis Fig. 6.5 collects it), the empirical
//! `Pr[||e|| < lambda]` against `psi` with its Monte Carlo error, trigger rates and the
//! distribution of pseudo-frequencies (inverse intervals between requests, Fig. 6.7), frames,
//! collisions, airtime and energy per robot, channel utilisation, and for fleets the share of
//! robots meeting the bound.

pub mod params;

pub use params::{FaultMode, PolicySpec, PolicyTrigger, Statistic, TrackingParams, VariantSpec};

use super::{Numerics, Report, Study};
use crate::error::{Error, InputError, Result};
use crate::output::{Csv, fmt_f64};
use crate::plot;
use crate::setup::{Prepared, radio_config_with};
use locus_engine::{
    EngineError, EventKind, EventMask, FaultPlan, Interests, RadioConfig, RobotConfig, RobotInfo, RobotSample, Sensors,
    SimConfig, SimEvent, SimTime, Simulation, Sink, TagConfig, Window,
};
use locus_robots::TriggerSpec;
use locus_robots::drives::DriveSpec;
use locus_robots::kinematics::Body;
use locus_worlds::{Pose, World};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::sync::Arc;

/// Width of the error histogram bins, m.
const BIN_M: f64 = 0.001;
/// Bins up to 5 m; larger errors fall into the last bin (an overflow bin).
const BINS: usize = 5000;

/// One (variant, policy) pair, ready to simulate.
struct Cell {
    variant: usize,
    policy: usize,
    trigger: TriggerSpec,
    robots: Vec<RobotConfig>,
    radio: Arc<RadioConfig>,
    /// The faults of its variant (none when `Off`), told or not.
    faults: Arc<FaultPlan>,
}

/// The study with its cells.
pub struct Tracking {
    params: TrackingParams,
    variants: Vec<VariantSpec>,
    cells: Vec<Cell>,
    plan: TrackingPlan,
}

/// The tracking study's prepare stage: the rate of every `Matched` policy, from its reference
/// policy's pseudo-frequencies over the calibration runs (computed once; shard files carry it).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct TrackingPlan {
    /// Per cell: the periodic rate of a `Matched` policy, Hz (`None` for other policies).
    pub matched_hz: Vec<Option<f64>>,
}

/// What one tag did in one run.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RobotRun {
    /// Times of its trigger's requests, s.
    pub requests_s: Vec<f64>,
    /// Position error just before each fusion, m (estimator 0).
    pub worst_m: Vec<f64>,
    /// Log samples, and those with a position error below lambda.
    pub samples: u64,
    /// See `samples`.
    pub within: u64,
    /// Frames it sent.
    pub frames_sent: u64,
    /// Frames of its exchanges lost to collisions.
    pub frames_collided: u64,
    /// Frames of its exchanges lost otherwise (range, half duplex, busy anchor, CSMA failure, a
    /// fault).
    pub frames_lost_other: u64,
    /// Exchanges attempted and ranges obtained.
    pub exchanges: u64,
    /// See `exchanges`.
    pub ranges: u64,
    /// Transmitter and receiver on-time, s.
    pub tx_s: f64,
    /// See `tx_s`.
    pub rx_s: f64,
    /// Radio energy, J.
    pub energy_j: f64,
    /// With faults: per time bin (one log sample wide), `(samples, within lambda)`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bins: Vec<(u32, u32)>,
    /// With faults: per fault of the experiment, `(samples in its window, within lambda)`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub fault_within: Vec<(u64, u64)>,
    /// With faults: per fault, the time from the end of its window until the error was first
    /// below lambda again, s (`None`: not within the run, or the window did not end in it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub recovery_s: Vec<Option<f64>>,
}

/// One cell of one run.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct CellRun {
    /// Per robot.
    pub robots: Vec<RobotRun>,
    /// Sparse histogram of all-sample position errors: (bin, count).
    pub hist: Vec<(u32, u64)>,
    /// Time with a frame on air, s.
    pub busy_s: f64,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// The estimators' numerics.
    pub numerics: Numerics,
    /// Per fault of the cell (none without): what it did.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<FaultRun>,
}

/// What one fault did in one cell's run.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct FaultRun {
    /// Its effects (frames dropped, ranges biased, ... see `locus_engine::FaultKind::effect`).
    pub effects: u64,
    /// Robots it had an effect on.
    pub robots_affected: u64,
    /// Time it was active in the run, s.
    pub active_s: f64,
}

/// The record of one run: one entry per cell.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunRecord {
    /// In cell order (variants outer, policies inner).
    pub cells: Vec<CellRun>,
}

/// Collects one cell's metrics from the engine's telemetry.
struct Collector {
    lambda_m: f64,
    robots: Vec<RobotRun>,
    hist: Vec<u64>,
    /// With faults: the time bin of [`RobotRun::bins`], ns (0: no fault metrics).
    bin_ns: u64,
    /// With faults: every fault window of the experiment, ns.
    windows: Vec<Window>,
}

impl Sink for Collector {
    fn begin_run(&mut self, _run: usize, _world: &World, robots: &[RobotInfo]) {
        let n = self.windows.len();
        let run = RobotRun { fault_within: vec![(0, 0); n], recovery_s: vec![None; n], ..Default::default() };
        self.robots = vec![run; robots.len()];
        self.hist = vec![0; BINS];
    }
    fn sample(&mut self, t: SimTime, s: &RobotSample<'_>) {
        let e = locus_robots::metrics::position_error_m(&s.estimates[0].pose, &s.true_pose);
        let r = &mut self.robots[s.robot];
        r.samples += 1;
        r.within += u64::from(e < self.lambda_m);
        let bin = if e.is_finite() { ((e / BIN_M) as usize).min(BINS - 1) } else { BINS - 1 };
        self.hist[bin] += 1;
        if let Some(k) = t.0.checked_div(self.bin_ns) {
            let within = e < self.lambda_m;
            let k = k as usize;
            if r.bins.len() <= k {
                r.bins.resize(k + 1, (0, 0));
            }
            r.bins[k].0 += 1;
            r.bins[k].1 += u32::from(within);
            for (f, w) in self.windows.iter().enumerate() {
                if w.contains(t) {
                    r.fault_within[f].0 += 1;
                    r.fault_within[f].1 += u64::from(within);
                } else if t.0 >= w.to_ns && within && r.recovery_s[f].is_none() {
                    r.recovery_s[f] = Some((t.0 - w.to_ns) as f64 / 1e9);
                }
            }
        }
    }
    fn interests(&self) -> Interests {
        Interests { planned_paths: false, events: EventMask::RANGING_REQUESTED.union(EventMask::RANGING_DONE) }
    }
    fn event(&mut self, t: SimTime, event: &SimEvent) {
        let robot = event.robot;
        match &event.kind {
            EventKind::RangingRequested => self.robots[robot].requests_s.push(t.as_secs_f64()),
            EventKind::RangingDone { truth, before, .. } if !before.is_empty() => {
                self.robots[robot].worst_m.push(locus_robots::metrics::position_error_m(&before[0].pose, truth));
            }
            _ => {}
        }
    }
}

/// Forwards a cell's telemetry to the run-0 sink with robot indices shifted, so the cells of
/// a run appear side by side in one recording.
struct Shifted<'a, 's> {
    inner: &'a mut (dyn Sink + 's),
    offset: usize,
}

impl Sink for Shifted<'_, '_> {
    fn overlay(&mut self, run: usize, layer: &str, points: &[[f64; 2]], paths: &[Vec<[f64; 2]>]) {
        self.inner.overlay(run, layer, points, paths);
    }
    fn sample(&mut self, t: SimTime, s: &RobotSample<'_>) {
        let shifted = RobotSample { robot: s.robot + self.offset, ..s.clone() };
        self.inner.sample(t, &shifted);
    }
    fn interests(&self) -> Interests {
        self.inner.interests()
    }
    fn event(&mut self, t: SimTime, event: &SimEvent) {
        let o = self.offset;
        let kind = match event.kind.clone() {
            EventKind::Contact { other_robot } => EventKind::Contact { other_robot: other_robot.map(|r| r + o) },
            kind => kind,
        };
        self.inner.event(t, &SimEvent { robot: event.robot + o, kind });
    }
}

/// The drive with its speed replaced.
fn with_speed(d: &DriveSpec, v: f64) -> Option<DriveSpec> {
    let mut d = d.clone();
    match &mut d {
        DriveSpec::Straight { speed_mps, .. }
        | DriveSpec::Circle { speed_mps, .. }
        | DriveSpec::FigureEight { speed_mps, .. } => *speed_mps = v,
        DriveSpec::Waypoints { max_speed_mps, .. } => *max_speed_mps = v,
        DriveSpec::Replay { .. } => return None,
    }
    Some(d)
}

impl Tracking {
    /// Builds every cell; `Matched` policies are resolved by simulating their reference
    /// policy over the calibration runs (in every process alike, so shards agree).
    pub fn new(prepared: &Prepared, params: &TrackingParams) -> Result<Self> {
        Self::build(prepared, params, None)
    }

    /// The cells with the rates of `plan` applied.
    fn apply(&mut self, plan: TrackingPlan) -> Result<()> {
        if plan.matched_hz.len() != self.cells.len() {
            return Err(Error::Run(format!(
                "the tracking plan has {} cells, the experiment {}",
                plan.matched_hz.len(),
                self.cells.len()
            )));
        }
        for (cell, hz) in self.cells.iter_mut().zip(&plan.matched_hz) {
            if let Some(f_hz) = *hz {
                cell.trigger = TriggerSpec::Periodic { f_hz };
            }
        }
        self.plan = plan;
        Ok(())
    }

    /// Checks every cell (fleet layouts, variant overrides, radio settings, and that each
    /// cell's simulation builds) without running anything; `Matched` rates are not resolved.
    /// Returns a one-line description per variant.
    pub fn check(prepared: &Prepared, params: &TrackingParams) -> Result<Vec<String>> {
        let study = Self::cells_only(prepared, params)?;
        for c in 0..study.cells.len() {
            study.simulation(prepared, c, 0, 1)?;
        }
        Ok(study
            .variants
            .iter()
            .enumerate()
            .map(|(vi, v)| {
                let c = study.cells.iter().find(|c| c.variant == vi).expect("every variant has cells");
                format!(
                    "  variant {}: {} robot(s), {:?}, {:?}, exchange {:.1} us, {} policies",
                    v.name,
                    c.robots.len(),
                    c.radio.twr,
                    c.radio.access,
                    c.radio.exchange().map(|e| e.duration_ns as f64 / 1e3).unwrap_or(f64::NAN),
                    study.params.policies.len()
                )
            })
            .collect())
    }

    fn cells_only(prepared: &Prepared, params: &TrackingParams) -> Result<Self> {
        let exp = &prepared.experiment;
        let radio_spec = exp
            .radio
            .as_ref()
            .ok_or_else(|| InputError::field("study", "the tracking study needs a `radio` section"))?;
        let variants = if params.variants.is_empty() {
            vec![VariantSpec { name: "base".into(), ..Default::default() }]
        } else {
            params.variants.clone()
        };
        let mut cells: Vec<Cell> = Vec::new();
        let base_faults = prepared.sim_config(0, 1).faults;
        for (vi, v) in variants.iter().enumerate() {
            let located = |e: InputError| prepared.loaded.locate(e);
            let robots = Self::variant_robots(prepared, vi, v, params.fleet_spacing_m).map_err(located)?;
            let access = v.access.clone().unwrap_or_else(|| radio_spec.access.clone());
            let twr = v.twr.unwrap_or(radio_spec.twr);
            let nu = v.range_variance_m2.unwrap_or(radio_spec.errors.variance_m2);
            let backoff = v.retry_backoff_ms.or(radio_spec.retry_backoff_ms);
            let biased;
            let spec = match v.nlos_bias_m {
                Some(b) => {
                    let mut s = radio_spec.clone();
                    s.errors.nlos_bias_m = b;
                    biased = s;
                    &biased
                }
                None => radio_spec,
            };
            let radio = radio_config_with(spec, &access, twr, nu, backoff, &prepared.world, robots.len())
                .map_err(|mut e| {
                    if v.access.is_some()
                        && let Some(f) = &e.field
                        && f.starts_with("radio.access")
                    {
                        e.field = Some(format!("study.variants[{vi}].access"));
                    }
                    e
                })
                .map_err(located)?;
            let radio = Arc::new(radio);
            let faults = match v.faults.unwrap_or(FaultMode::Untold) {
                FaultMode::Off => Arc::new(FaultPlan::default()),
                FaultMode::Untold => base_faults.clone(),
                FaultMode::Told => Arc::new(FaultPlan { told: true, ..(*base_faults).clone() }),
            };
            for (pi, p) in params.policies.iter().enumerate() {
                // Matched policies get their rate below, once their reference has a cell.
                let trigger = p.trigger.fixed().unwrap_or(TriggerSpec::Periodic { f_hz: 1.0 });
                let faults = faults.clone();
                cells.push(Cell {
                    variant: vi,
                    policy: pi,
                    trigger,
                    robots: robots.clone(),
                    radio: radio.clone(),
                    faults,
                });
            }
        }
        Ok(Self { params: params.clone(), variants, cells, plan: TrackingPlan::default() })
    }

    /// The robots of variant `v`: the experiment's, with its overrides, or a fleet of copies
    /// of the first robot on a grid around its start.
    fn variant_robots(
        prepared: &Prepared,
        vi: usize,
        v: &VariantSpec,
        spacing_m: f64,
    ) -> std::result::Result<Vec<RobotConfig>, InputError> {
        let exp = &prepared.experiment;
        let field = |s: &str| format!("study.variants[{vi}].{s}");
        let mut entries: Vec<(usize, Pose)> = (0..exp.robots.len()).map(|i| (i, prepared.start(i))).collect::<Vec<_>>();
        if let Some(n) = v.fleet_size {
            let diameter_m = 2.0 * prepared.robot_configs()[0].body.radius_m();
            // Bodies exactly a diameter apart touch, and the grid's rounding makes some overlap.
            if n > 1 && spacing_m <= diameter_m {
                return Err(InputError::field(
                    "study.fleet_spacing_m",
                    format!(
                        "{spacing_m} m is not more than the {diameter_m:.2} m body diameter: the {n} robots of \
                         variant {:?} would start touching or overlapping",
                        v.name
                    ),
                ));
            }
            let cols = (n as f64).sqrt().ceil() as usize;
            let rows = n.div_ceil(cols);
            let s0 = prepared.start(0);
            entries = (0..n)
                .map(|k| {
                    let (c, r) = ((k % cols) as f64, (k / cols) as f64);
                    let dx = (c - (cols as f64 - 1.0) / 2.0) * spacing_m;
                    let dy = (r - (rows as f64 - 1.0) / 2.0) * spacing_m;
                    (0, Pose::new(s0.x_m + dx, s0.y_m + dy, s0.theta_rad))
                })
                .collect();
        }
        let base = prepared.robot_configs();
        let mut out = Vec::with_capacity(entries.len());
        for (k, (i, start)) in entries.into_iter().enumerate() {
            let entry = &exp.robots[i];
            let mut rc = base[i].clone();
            if let Some(kk) = v.k_sqrt_m {
                match &mut rc.body {
                    Body::Unicycle(u) => {
                        u.k_left_sqrt_m = kk;
                        u.k_right_sqrt_m = kk;
                    }
                    Body::FriWalk(_) => {
                        return Err(InputError::field(
                            field("k_sqrt_m"),
                            "applies to unicycle bodies (a FriWalk's odometry noise is its matrix E)",
                        ));
                    }
                }
            }
            let spec = match v.speed_mps {
                Some(speed) => with_speed(&entry.drive, speed).ok_or_else(|| {
                    InputError::field(field("speed_mps"), "cannot change the speed of a Replay drive")
                })?,
                None => entry.drive.clone(),
            };
            if v.speed_mps.is_some() || v.fleet_size.is_some() {
                rc.drive = spec
                    .build(&start, &prepared.recorded)
                    .map_err(|e| InputError::field(format!("robots[{i}].drive"), e.to_string()))?;
            }
            if v.fleet_size.is_some() {
                if !prepared.world.is_free(start.position(), rc.body.radius_m()) {
                    return Err(InputError::field(
                        field("fleet_size"),
                        format!(
                            "robot {k} of the fleet would start at ({:.2}, {:.2}) m, not in free space: make the fleet smaller or study.fleet_spacing_m smaller",
                            start.x_m, start.y_m
                        ),
                    ));
                }
                rc.start = start;
                rc.name = format!("{}{k:03}", entry.name);
            }
            out.push(rc);
        }
        Ok(out)
    }

    /// The prepare stage: the rate of every `Matched` policy from its reference policy's
    /// pseudo-frequencies.
    fn resolve_matched(&self, prepared: &Prepared) -> Result<TrackingPlan> {
        let runs = self.params.calibration_runs.min(prepared.experiment.runs);
        let mut plan = TrackingPlan { matched_hz: vec![None; self.cells.len()] };
        for c in 0..self.cells.len() {
            let PolicyTrigger::Matched { policy, statistic, variant } =
                &self.params.policies[self.cells[c].policy].trigger
            else {
                continue;
            };
            let (policy, statistic) = (policy.clone(), *statistic);
            let vi = match variant {
                Some(name) => self
                    .variants
                    .iter()
                    .position(|v| &v.name == name)
                    .ok_or_else(|| Error::Run(format!("matched policy refers to unknown variant {name:?}")))?,
                None => self.cells[c].variant,
            };
            let reference = self
                .cells
                .iter()
                .position(|o| o.variant == vi && self.params.policies[o.policy].name == policy)
                .ok_or_else(|| Error::Run(format!("matched policy refers to unknown policy {policy:?}")))?;
            let mut freqs = Vec::new();
            let (mut requests, mut robot_s) = (0usize, 0.0);
            for run in 0..runs {
                let rec = self.run_cell(prepared, reference, run, 1, None)?;
                for r in &rec.robots {
                    freqs.extend(pseudo_frequencies(&r.requests_s));
                    requests += r.requests_s.len();
                    robot_s += rec.duration_s;
                }
            }
            if freqs.is_empty() {
                return Err(Error::Run(format!(
                    "policy {:?} cannot be matched to {policy:?}: it requested fewer than two rounds per robot in the {runs} calibration run(s); lengthen duration_s",
                    self.params.policies[self.cells[c].policy].name
                )));
            }
            let f_hz = match statistic {
                Statistic::Min => freqs.iter().copied().fold(f64::INFINITY, f64::min),
                Statistic::Max => freqs.iter().copied().fold(0.0, f64::max),
                Statistic::Mean => freqs.iter().sum::<f64>() / freqs.len() as f64,
                Statistic::Rate => requests as f64 / robot_s.max(f64::MIN_POSITIVE),
            };
            plan.matched_hz[c] = Some(f_hz);
        }
        Ok(plan)
    }

    /// The bound a cell is scored against: an adaptive policy's own `(lambda, psi)`, the
    /// study's for fixed rates.
    fn bound(&self, c: &Cell) -> (f64, f64) {
        match c.trigger {
            TriggerSpec::Guarantee { lambda_m, psi } | TriggerSpec::Eigen { lambda_m, psi }
                if !matches!(self.params.policies[c.policy].trigger, PolicyTrigger::Matched { .. }) =>
            {
                (lambda_m, psi)
            }
            _ => (self.params.lambda_m, self.params.psi),
        }
    }

    /// The time bin of the fault metrics, ns: one log sample (so a bin pooled over runs is
    /// `Pr[||e|| < lambda]` at that instant), at least a thousandth of the run.
    fn bin_ns(&self, prepared: &Prepared) -> u64 {
        let cfg = prepared.sim_config(0, 1);
        cfg.log_period_ns.max(cfg.duration_ns.div_ceil(1000)).max(1)
    }

    fn cell_name(&self, c: &Cell) -> String {
        let p = &self.params.policies[c.policy].name;
        if self.variants.len() == 1 { p.clone() } else { format!("{}_{p}", self.variants[c.variant].name) }
    }

    fn simulation(&self, prepared: &Prepared, c: usize, run: usize, threads: usize) -> Result<Simulation> {
        let cell = &self.cells[c];
        let prefix = self.cell_name(cell);
        let robots: Vec<RobotConfig> = cell
            .robots
            .iter()
            .map(|r| RobotConfig {
                name: format!("{prefix}_{}", r.name),
                sensors: Sensors { tag: Some(TagConfig { trigger: cell.trigger }), ..r.sensors.clone() },
                ..r.clone()
            })
            .collect();
        // A run ends when every path is done (or at `duration_s`): a robot at rest gathers no
        // odometry error, and its samples would dilute every rate and error statistic.
        let cfg = SimConfig {
            radio: Some(cell.radio.clone()),
            faults: cell.faults.clone(),
            stop_when_drives_finish: true,
            ..prepared.sim_config(run, threads)
        };
        Simulation::new(prepared.world.clone(), robots, cfg).map_err(|e| match e {
            // The robots of a fleet are laid out by the study, not listed in the file.
            EngineError::StartOverlap { .. } | EngineError::StartBlocked { .. }
                if self.variants[cell.variant].fleet_size.is_some() =>
            {
                prepared
                    .loaded
                    .locate(InputError::field(
                        format!("study.variants[{}].fleet_size", cell.variant),
                        format!("{prefix}: {e}: make the fleet smaller or change study.fleet_spacing_m"),
                    ))
                    .into()
            }
            e => prepared.engine_error(e),
        })
    }

    fn run_cell<'s>(
        &self,
        prepared: &Prepared,
        c: usize,
        run: usize,
        threads: usize,
        extra: Option<(&mut (dyn Sink + 's), usize)>,
    ) -> Result<CellRun> {
        let mut sim = self.simulation(prepared, c, run, threads)?;
        let windows: Vec<Window> = prepared.sim_config(0, 1).faults.faults.iter().map(|f| f.window).collect();
        let bin_ns = if windows.is_empty() { 0 } else { self.bin_ns(prepared) };
        let mut col =
            Collector { lambda_m: self.bound(&self.cells[c]).0, robots: Vec::new(), hist: Vec::new(), bin_ns, windows };
        let name = self.cell_name(&self.cells[c]);
        let report = match extra {
            Some((sink, offset)) => {
                let mut shifted = Shifted { inner: sink, offset };
                let mut tee = locus_engine::Tee::new(vec![&mut col, &mut shifted]);
                sim.run(run, &mut tee)
            }
            None => sim.run(run, &mut col),
        }
        .map_err(|e| Error::Run(format!("run {run}, {name}: {e}")))?;
        let radio = sim.radio_report().ok_or_else(|| Error::Run("radio report missing".into()))?;
        for (r, stats) in col.robots.iter_mut().zip(&radio.tags) {
            if let Some(s) = stats {
                r.frames_sent = s.frames_sent;
                r.frames_collided = s.frames_collided;
                r.frames_lost_other = s.frames_out_of_range + s.anchor_busy + s.access_failures + s.frames_lost_fault;
                r.exchanges = s.exchanges;
                r.ranges = s.ranges;
                r.tx_s = s.tx_ns as f64 / 1e9;
                r.rx_s = s.rx_ns as f64 / 1e9;
                r.energy_j = s.energy_j(&radio.config.energy);
            }
        }
        let hist = col.hist.iter().enumerate().filter(|(_, n)| **n > 0).map(|(b, n)| (b as u32, *n)).collect();
        Ok(CellRun {
            robots: col.robots,
            hist,
            busy_s: radio.busy_ns as f64 / 1e9,
            duration_s: report.end_time.as_secs_f64(),
            numerics: Numerics::of(&report),
            faults: (report.faults.iter())
                .map(|f| FaultRun {
                    effects: f.effects,
                    robots_affected: f.robots_affected,
                    active_s: f.active_ns as f64 / 1e9,
                })
                .collect(),
        })
    }
}

/// Inverse intervals between consecutive requests, Hz.
fn pseudo_frequencies(times_s: &[f64]) -> impl Iterator<Item = f64> + '_ {
    times_s.windows(2).filter(|w| w[1] > w[0]).map(|w| 1.0 / (w[1] - w[0]))
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() { f64::NAN } else { plot::quantile_sorted(sorted, q).unwrap_or(f64::NAN) }
}

/// Quantile of the histogram (upper edge of the bin where the CDF reaches `q`).
fn hist_quantile(hist: &[u64], q: f64) -> f64 {
    let total: u64 = hist.iter().sum();
    if total == 0 {
        return f64::NAN;
    }
    let target = (q * total as f64).ceil().max(1.0) as u64;
    let mut acc = 0;
    for (b, n) in hist.iter().enumerate() {
        acc += n;
        if acc >= target {
            return (b + 1) as f64 * BIN_M;
        }
    }
    BINS as f64 * BIN_M
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
}

/// JSON number or null (NaN and infinity are not JSON).
fn num(v: f64) -> serde_json::Value {
    if v.is_finite() { json!(v) } else { serde_json::Value::Null }
}

/// Everything a cell's report needs, pooled over runs.
struct Pooled {
    worst: Vec<f64>,
    freqs: Vec<f64>,
    hist: Vec<u64>,
    rates: Vec<f64>,
    per_robot_within: Vec<(u64, u64)>,
    busy_s: f64,
    duration_s: f64,
    sums: RobotRun,
    robot_runs: usize,
}

fn pool(runs: &[RunRecord], c: usize) -> Pooled {
    let n_robots = runs.first().map(|r| r.cells[c].robots.len()).unwrap_or(0);
    let mut p = Pooled {
        worst: Vec::new(),
        freqs: Vec::new(),
        hist: vec![0; BINS],
        rates: Vec::new(),
        per_robot_within: vec![(0, 0); n_robots],
        busy_s: 0.0,
        duration_s: 0.0,
        sums: RobotRun::default(),
        robot_runs: 0,
    };
    for run in runs {
        let cell = &run.cells[c];
        p.busy_s += cell.busy_s;
        p.duration_s += cell.duration_s;
        for (b, n) in &cell.hist {
            p.hist[*b as usize] += n;
        }
        for (i, r) in cell.robots.iter().enumerate() {
            p.worst.extend(&r.worst_m);
            p.freqs.extend(pseudo_frequencies(&r.requests_s));
            p.rates.push(if cell.duration_s > 0.0 { r.requests_s.len() as f64 / cell.duration_s } else { f64::NAN });
            if let Some(w) = p.per_robot_within.get_mut(i) {
                w.0 += r.within;
                w.1 += r.samples;
            }
            let s = &mut p.sums;
            s.frames_sent += r.frames_sent;
            s.frames_collided += r.frames_collided;
            s.frames_lost_other += r.frames_lost_other;
            s.exchanges += r.exchanges;
            s.ranges += r.ranges;
            s.tx_s += r.tx_s;
            s.rx_s += r.rx_s;
            s.energy_j += r.energy_j;
            p.robot_runs += 1;
        }
    }
    p.worst.sort_by(f64::total_cmp);
    p.freqs.sort_by(f64::total_cmp);
    p
}

impl Study for Tracking {
    type Params = TrackingParams;
    type Plan = TrackingPlan;
    type Run = RunRecord;

    /// Builds every cell; `Matched` policies get their rate from `plan`, or by simulating
    /// their reference policy over the calibration runs (in every process alike, so shards
    /// agree).
    fn build(prepared: &Prepared, params: &TrackingParams, plan: Option<TrackingPlan>) -> Result<Self> {
        let mut study = Self::cells_only(prepared, params)?;
        let plan = match plan {
            Some(p) => p,
            None => study.resolve_matched(prepared)?,
        };
        study.apply(plan)?;
        Ok(study)
    }

    fn plan(&self) -> &TrackingPlan {
        &self.plan
    }

    fn run(&self, prepared: &Prepared, run: usize, threads: usize, extra: &mut dyn Sink) -> Result<RunRecord> {
        // The run-0 sink (recording, traces) sees the cells of the first variant, side by side.
        let observed: Vec<usize> = (0..self.cells.len()).filter(|&c| self.cells[c].variant == 0).collect();
        let mut infos: Vec<RobotInfo> = Vec::new();
        let mut offsets = vec![0; self.cells.len()];
        for &c in &observed {
            let sim = self.simulation(prepared, c, run, threads)?;
            offsets[c] = infos.len();
            for (i, info) in sim.robot_infos().iter().enumerate() {
                let planned_path = if extra.interests().planned_paths { sim.planned_path(i) } else { Vec::new() };
                infos.push(RobotInfo { index: offsets[c] + i, planned_path, ..info.clone() });
            }
        }
        extra.begin_run(run, &prepared.world, &infos);
        let mut cells = Vec::with_capacity(self.cells.len());
        let mut end = SimTime::ZERO;
        for (c, offset) in offsets.iter().enumerate() {
            let sink = if self.cells[c].variant == 0 { Some((&mut *extra, *offset)) } else { None };
            let rec = self.run_cell(prepared, c, run, threads, sink)?;
            end = end.max(SimTime::from_secs_f64(rec.duration_s).unwrap_or(SimTime::ZERO));
            cells.push(rec);
        }
        extra.end_run(run, end);
        Ok(RunRecord { cells })
    }

    fn numerics(run: &RunRecord) -> Numerics {
        run.cells.iter().map(|c| c.numerics).sum()
    }

    fn report(&self, prepared: &Prepared, runs: &[RunRecord]) -> Result<Report> {
        let mut cells_json = Vec::new();
        let mut pooled = Vec::new();
        for (c, cell) in self.cells.iter().enumerate() {
            let (lambda, psi) = self.bound(cell);
            let p = pool(runs, c);
            let n = p.worst.len();
            let within_worst = p.worst.iter().filter(|e| **e < lambda).count() as f64 / n.max(1) as f64;
            let mc_sigma = (psi * (1.0 - psi) / n.max(1) as f64).sqrt();
            let total: u64 = p.hist.iter().sum();
            let within_all: u64 = p.per_robot_within.iter().map(|w| w.0).sum();
            let meeting = p.per_robot_within.iter().filter(|w| w.1 > 0 && w.0 as f64 / w.1 as f64 >= psi).count();
            let rr = p.robot_runs.max(1) as f64;
            let frames_all = p.sums.frames_sent as f64;
            let trigger = match cell.trigger {
                TriggerSpec::Periodic { f_hz } => json!({"kind": "periodic", "f_hz": f_hz}),
                TriggerSpec::Guarantee { lambda_m, psi } => {
                    json!({"kind": "guarantee", "lambda_m": lambda_m, "psi": psi})
                }
                TriggerSpec::Eigen { lambda_m, psi } => json!({"kind": "eigen", "lambda_m": lambda_m, "psi": psi}),
            };
            let v = &self.variants[cell.variant];
            cells_json.push(json!({
                "variant": v.name,
                "policy": self.params.policies[cell.policy].name,
                "trigger": trigger,
                "lambda_m": lambda,
                "psi": psi,
                "robots": cell.robots.len(),
                "fleet_size": v.fleet_size,
                "trigger_rate_hz": num(mean(&p.rates)),
                "pseudo_frequency_hz": {
                    "count": p.freqs.len(),
                    "min": num(p.freqs.first().copied().unwrap_or(f64::NAN)),
                    "mean": num(mean(&p.freqs)),
                    "max": num(p.freqs.last().copied().unwrap_or(f64::NAN)),
                    "p05": num(quantile(&p.freqs, 0.05)),
                    "p95": num(quantile(&p.freqs, 0.95)),
                },
                "worst_case": {
                    "count": n,
                    "within_lambda": num(within_worst),
                    "mc_sigma": num(mc_sigma),
                    // No fusion at all: nothing to judge (null), not a failure.
                    "meets_psi": if n > 0 { json!(within_worst >= psi - 3.0 * mc_sigma) } else { serde_json::Value::Null },
                    "p50_m": num(quantile(&p.worst, 0.5)),
                    "p90_m": num(quantile(&p.worst, 0.9)),
                    "max_m": num(p.worst.last().copied().unwrap_or(f64::NAN)),
                },
                "all_samples": {
                    "count": total,
                    "within_lambda": num(within_all as f64 / total.max(1) as f64),
                    "p50_m": num(hist_quantile(&p.hist, 0.5)),
                    "p90_m": num(hist_quantile(&p.hist, 0.9)),
                    "p99_m": num(hist_quantile(&p.hist, 0.99)),
                },
                "robots_meeting_fraction": num(meeting as f64 / p.per_robot_within.len().max(1) as f64),
                "fleet_meets": meeting == p.per_robot_within.len(),
                "per_robot": {
                    "frames_sent": p.sums.frames_sent as f64 / rr,
                    "frames_collided": p.sums.frames_collided as f64 / rr,
                    "frames_lost_other": p.sums.frames_lost_other as f64 / rr,
                    "exchanges": p.sums.exchanges as f64 / rr,
                    "ranges": p.sums.ranges as f64 / rr,
                    "tx_airtime_s": p.sums.tx_s / rr,
                    "rx_time_s": p.sums.rx_s / rr,
                    "energy_j": p.sums.energy_j / rr,
                },
                "collided_fraction": num(p.sums.frames_collided as f64 / frames_all.max(1.0)),
                "channel_utilisation": num(p.busy_s / p.duration_s.max(f64::MIN_POSITIVE)),
            }));
            pooled.push(p);
        }
        if !prepared.experiment.faults.is_empty() {
            for (c, cell_json) in cells_json.iter_mut().enumerate() {
                cell_json["faults"] = self.fault_metrics(prepared, runs, c);
            }
        }
        let fleet = self.fleet_summary(&cells_json);
        let metrics = json!({
            "lambda_m": self.params.lambda_m,
            "psi": self.params.psi,
            "cells": cells_json,
            "largest_fleet_meeting": fleet,
        });

        let mut header = vec!["run".to_string()];
        for c in &self.cells {
            let name = self.cell_name(c);
            header.push(format!("{name}_trigger_hz"));
            header.push(format!("{name}_worst_within"));
            header.push(format!("{name}_frames_collided"));
        }
        let mut csv = Csv::new(&header);
        for (k, run) in runs.iter().enumerate() {
            let mut row = vec![k.to_string()];
            for (c, cell) in run.cells.iter().enumerate() {
                let lambda = self.bound(&self.cells[c]).0;
                let req: usize = cell.robots.iter().map(|r| r.requests_s.len()).sum();
                let worst: Vec<f64> = cell.robots.iter().flat_map(|r| r.worst_m.iter().copied()).collect();
                let within = worst.iter().filter(|e| **e < lambda).count() as f64 / worst.len().max(1) as f64;
                let rate = req as f64 / (cell.duration_s * cell.robots.len().max(1) as f64).max(f64::MIN_POSITIVE);
                row.push(fmt_f64(rate));
                row.push(fmt_f64(within));
                row.push(cell.robots.iter().map(|r| r.frames_collided).sum::<u64>().to_string());
            }
            csv.row(&row);
        }
        let mut plots = self.plots(prepared, &pooled)?;
        if !prepared.experiment.faults.is_empty() {
            plots.extend(self.fault_plots(prepared, runs)?);
        }
        Ok(Report { metrics, runs_csv: csv, plots, files: Vec::new() })
    }
}

/// `Pr[||e|| < lambda]` per time bin, pooled over runs and robots: `(bin start s, share)`
/// for the bins with samples.
fn guarantee_over_time(runs: &[RunRecord], c: usize, bin_s: f64) -> Vec<(f64, f64)> {
    let mut bins: Vec<(u64, u64)> = Vec::new();
    for run in runs {
        for r in &run.cells[c].robots {
            if bins.len() < r.bins.len() {
                bins.resize(r.bins.len(), (0, 0));
            }
            for (b, (n, w)) in bins.iter_mut().zip(&r.bins) {
                b.0 += u64::from(*n);
                b.1 += u64::from(*w);
            }
        }
    }
    (bins.iter().enumerate())
        .filter(|(_, b)| b.0 > 0)
        .map(|(k, b)| (k as f64 * bin_s, b.1 as f64 / b.0 as f64))
        .collect()
}

impl Tracking {
    /// The fault metrics of cell `c` (experiments with faults only): the share of time the
    /// guarantee held over runs, and per fault its effects, the error inside its window and
    /// the recovery after it, and the exchanges spent beyond the same policy without faults.
    fn fault_metrics(&self, prepared: &Prepared, runs: &[RunRecord], c: usize) -> serde_json::Value {
        let cell = &self.cells[c];
        let (_, psi) = self.bound(cell);
        let bin_s = self.bin_ns(prepared) as f64 / 1e9;
        let over_time = guarantee_over_time(runs, c, bin_s);
        let held = over_time.iter().filter(|(_, p)| *p >= psi).count() as f64 / over_time.len().max(1) as f64;
        let plan = prepared.sim_config(0, 1).faults;
        let nruns = runs.len().max(1) as f64;
        let per_fault: Vec<serde_json::Value> = (plan.faults.iter().enumerate())
            .map(|(k, f)| {
                let (mut effects, mut affected, mut active_s) = (0u64, 0u64, 0.0);
                let (mut n, mut w) = (0u64, 0u64);
                let mut recovered = Vec::new();
                let mut ended = 0usize;
                for run in runs {
                    let cr = &run.cells[c];
                    if let Some(fr) = cr.faults.get(k) {
                        effects += fr.effects;
                        affected += fr.robots_affected;
                        active_s += fr.active_s;
                    }
                    for r in &cr.robots {
                        if let Some((a, b)) = r.fault_within.get(k) {
                            n += a;
                            w += b;
                        }
                        if (f.window.to_ns as f64 / 1e9) < cr.duration_s {
                            ended += 1;
                            if let Some(Some(s)) = r.recovery_s.get(k) {
                                recovered.push(*s);
                            }
                        }
                    }
                }
                recovered.sort_by(f64::total_cmp);
                let to_s = f.window.to_ns as f64 / 1e9;
                // The first instant after the window at which Pr[||e|| < lambda] over runs is
                // back at psi.
                let guarantee_recovery = over_time.iter().find(|(t, p)| *t >= to_s && *p >= psi).map(|(t, _)| t - to_s);
                json!({
                    "fault": k,
                    "kind": f.kind.name(),
                    "from_s": f.window.from_ns as f64 / 1e9,
                    "to_s": if f.window.to_ns == u64::MAX { serde_json::Value::Null } else { json!(to_s) },
                    "effect": f.kind.effect(),
                    "effects_per_run": effects as f64 / nruns,
                    "robots_affected_per_run": affected as f64 / nruns,
                    "active_s_per_run": active_s / nruns,
                    "within_lambda_during": if n > 0 { num(w as f64 / n as f64) } else { serde_json::Value::Null },
                    "recovery_s": {
                        "robot_runs_ended": ended,
                        "robot_runs_recovered": recovered.len(),
                        "mean": num(mean(&recovered)),
                        "p90": num(quantile(&recovered, 0.9)),
                        "max": num(recovered.last().copied().unwrap_or(f64::NAN)),
                    },
                    "guarantee_recovery_s": guarantee_recovery.map_or(serde_json::Value::Null, num),
                })
            })
            .collect();
        let exchanges = |c: usize| {
            let (mut ex, mut rr) = (0u64, 0usize);
            for run in runs {
                for r in &run.cells[c].robots {
                    ex += r.exchanges;
                    rr += 1;
                }
            }
            ex as f64 / rr.max(1) as f64
        };
        let baseline = self
            .cells
            .iter()
            .position(|o| o.policy == cell.policy && self.variants[o.variant].faults == Some(FaultMode::Off));
        let mode = match self.variants[cell.variant].faults.unwrap_or(FaultMode::Untold) {
            FaultMode::Off => "off",
            FaultMode::Untold => "untold",
            FaultMode::Told => "told",
        };
        json!({
            "mode": mode,
            "guarantee_held_time_fraction": num(held),
            "exchanges_per_robot": exchanges(c),
            "extra_exchanges_per_robot_vs_off": baseline.map_or(serde_json::Value::Null, |b| num(exchanges(c) - exchanges(b))),
            "per_fault": per_fault,
        })
    }

    /// Per variant: `Pr[||e|| < lambda]` over runs against time for every policy, with the
    /// fault windows marked.
    fn fault_plots(&self, prepared: &Prepared, runs: &[RunRecord]) -> Result<Vec<(String, String)>> {
        use plot::{HLine, LinePlot, Series, VLine};
        let bin_s = self.bin_ns(prepared) as f64 / 1e9;
        let plan = prepared.sim_config(0, 1).faults;
        let exp = &prepared.experiment.name;
        let mut out = Vec::new();
        for (vi, v) in self.variants.iter().enumerate() {
            let cells: Vec<usize> = (0..self.cells.len()).filter(|&c| self.cells[c].variant == vi).collect();
            let suffix = if self.variants.len() == 1 { String::new() } else { format!("_{}", v.name) };
            let mut vlines = Vec::new();
            for (k, f) in plan.faults.iter().enumerate() {
                vlines.push(VLine { x: f.window.from_ns as f64 / 1e9, label: format!("{k} {} from", f.kind.name()) });
                if f.window.to_ns != u64::MAX {
                    vlines.push(VLine { x: f.window.to_ns as f64 / 1e9, label: format!("{k} to") });
                }
            }
            let lp = LinePlot {
                title: format!("{exp}{suffix}: Pr[||e|| < lambda] over runs against time (faults marked)"),
                x_label: "time [s]".into(),
                y_label: "share of runs within lambda".into(),
                series: cells
                    .iter()
                    .map(|&c| {
                        Series::line(
                            self.params.policies[self.cells[c].policy].name.clone(),
                            guarantee_over_time(runs, c, bin_s),
                        )
                    })
                    .collect(),
                vlines,
                hlines: vec![HLine { y: self.params.psi, label: format!("psi = {}", self.params.psi) }],
                y_range: Some((0.0, 1.0)),
                ..Default::default()
            };
            let name = format!("guarantee_over_time{suffix}.svg");
            out.push((name.clone(), plot::render_line(&lp).map_err(|e| Error::Run(format!("plot {name}: {e}")))?));
        }
        Ok(out)
    }

    /// For every policy and every series of variants that differ only by fleet size (same
    /// access and TWR scheme), the largest fleet whose every robot met the bound.
    fn fleet_summary(&self, cells: &[serde_json::Value]) -> serde_json::Value {
        let mut out = Vec::new();
        for (key, members) in self.fleet_series() {
            for (pi, p) in self.params.policies.iter().enumerate() {
                let mut largest: Option<usize> = None;
                for (vi, n) in &members {
                    let Some(c) = self.cells.iter().position(|c| c.variant == *vi && c.policy == pi) else { continue };
                    if cells[c]["fleet_meets"] == json!(true) {
                        largest = Some(largest.map_or(*n, |l: usize| l.max(*n)));
                    }
                }
                out.push(json!({"series": key, "policy": p.name, "largest_fleet": largest}));
            }
        }
        json!(out)
    }

    /// Variants with a fleet size, grouped by everything else they change.
    fn fleet_series(&self) -> Vec<(String, Vec<(usize, usize)>)> {
        let mut series: Vec<(String, Vec<(usize, usize)>)> = Vec::new();
        for (vi, v) in self.variants.iter().enumerate() {
            let Some(n) = v.fleet_size else { continue };
            let key = format!(
                "{}{}{}{}{}{}{}",
                v.access.as_ref().map(access_name).unwrap_or("default_access"),
                v.twr.map(|t| format!("_{t:?}")).unwrap_or_default(),
                v.retry_backoff_ms.map(|ms| format!("_backoff{ms}ms")).unwrap_or_default(),
                v.k_sqrt_m.map(|k| format!("_k{k}")).unwrap_or_default(),
                v.range_variance_m2.map(|k| format!("_nu{k}")).unwrap_or_default(),
                v.nlos_bias_m.map(|b| format!("_nlos{b}")).unwrap_or_default(),
                v.speed_mps.map(|k| format!("_v{k}")).unwrap_or_default(),
            );
            match series.iter_mut().find(|(k, _)| *k == key) {
                Some((_, m)) => m.push((vi, n)),
                None => series.push((key, vec![(vi, n)])),
            }
        }
        series
    }

    fn plots(&self, prepared: &Prepared, pooled: &[Pooled]) -> Result<Vec<(String, String)>> {
        use plot::{CdfPlot, HLine, Histogram, LinePlot, Series, VLine};
        let psi = self.params.psi;
        let mut plots = Vec::new();
        let perr = |name: &str, e: plot::PlotError| Error::Run(format!("plot {name}: {e}"));
        let exp = &prepared.experiment.name;
        for (vi, v) in self.variants.iter().enumerate() {
            let cells: Vec<usize> = (0..self.cells.len()).filter(|&c| self.cells[c].variant == vi).collect();
            let label = |c: usize| self.params.policies[self.cells[c].policy].name.clone();
            let suffix = if self.variants.len() == 1 { String::new() } else { format!("_{}", v.name) };
            // One reference line per distinct lambda and psi of the policies shown.
            let mut lambdas: Vec<f64> = Vec::new();
            let mut psis: Vec<f64> = Vec::new();
            for &c in &cells {
                let (l, p) = self.bound(&self.cells[c]);
                if !lambdas.contains(&l) {
                    lambdas.push(l);
                }
                if !psis.contains(&p) {
                    psis.push(p);
                }
            }
            let vlines =
                || lambdas.iter().map(|l| VLine { x: *l, label: format!("lambda = {l} m") }).collect::<Vec<_>>();
            let hlines = || psis.iter().map(|p| HLine { y: *p, label: format!("psi = {p}") }).collect::<Vec<_>>();
            let worst = CdfPlot {
                title: format!("{exp}{suffix}: position error just before each fusion (worst case)"),
                x_label: "position error ||e_xy|| [m]".into(),
                samples: cells.iter().map(|&c| (label(c), pooled[c].worst.clone())).collect(),
                vlines: vlines(),
                hlines: hlines(),
                ..Default::default()
            };
            let name = format!("cdf_worst_case{suffix}.svg");
            plots.push((name.clone(), plot::render_cdf(&worst).map_err(|e| perr(&name, e))?));
            let all = LinePlot {
                title: format!("{exp}{suffix}: position error over all samples"),
                x_label: "position error ||e_xy|| [m]".into(),
                y_label: "empirical CDF".into(),
                series: cells
                    .iter()
                    .map(|&c| {
                        let h = &pooled[c].hist;
                        let total: u64 = h.iter().sum::<u64>().max(1);
                        let last = h.iter().rposition(|n| *n > 0).unwrap_or(0) + 1;
                        let mut acc = 0;
                        let pts = (0..last)
                            .map(|b| {
                                acc += h[b];
                                ((b + 1) as f64 * BIN_M, acc as f64 / total as f64)
                            })
                            .collect();
                        Series::line(label(c), pts)
                    })
                    .collect(),
                vlines: vlines(),
                hlines: hlines(),
                y_range: Some((0.0, 1.0)),
                ..Default::default()
            };
            let name = format!("cdf_all_samples{suffix}.svg");
            plots.push((name.clone(), plot::render_line(&all).map_err(|e| perr(&name, e))?));
            for &c in &cells {
                if !matches!(self.cells[c].trigger, TriggerSpec::Periodic { .. }) && pooled[c].freqs.len() > 1 {
                    let h = Histogram {
                        title: format!("{exp}{suffix}, {}: UWB pseudo-frequencies", label(c)),
                        x_label: "pseudo-frequency (1 / interval between requests) [Hz]".into(),
                        samples: pooled[c].freqs.clone(),
                        bins: 30,
                        ..Default::default()
                    };
                    let name = format!("pseudo_frequency{suffix}_{}.svg", label(c));
                    plots.push((name.clone(), plot::render_histogram(&h).map_err(|e| perr(&name, e))?));
                }
            }
        }
        for (key, members) in self.fleet_series() {
            if members.len() < 2 {
                continue;
            }
            let metric = |f: &dyn Fn(&Pooled) -> f64| -> Vec<Series> {
                self.params
                    .policies
                    .iter()
                    .enumerate()
                    .map(|(pi, p)| {
                        let pts = members
                            .iter()
                            .filter_map(|(vi, n)| {
                                let c = self.cells.iter().position(|c| c.variant == *vi && c.policy == pi)?;
                                Some((*n as f64, f(&pooled[c])))
                            })
                            .collect();
                        Series::line(p.name.clone(), pts)
                    })
                    .collect()
            };
            let rr = |p: &Pooled| p.robot_runs.max(1) as f64;
            let charts: [Chart; 4] = [
                (
                    "meeting",
                    "robots meeting the bound",
                    Box::new(move |p: &Pooled| {
                        let m = p.per_robot_within.iter().filter(|w| w.1 > 0 && w.0 as f64 / w.1 as f64 >= psi).count();
                        m as f64 / p.per_robot_within.len().max(1) as f64
                    }),
                ),
                ("utilisation", "channel utilisation", Box::new(|p: &Pooled| p.busy_s / p.duration_s.max(1e-300))),
                (
                    "collisions",
                    "frames collided per robot",
                    Box::new(move |p: &Pooled| p.sums.frames_collided as f64 / rr(p)),
                ),
                ("energy", "radio energy per robot [J]", Box::new(move |p: &Pooled| p.sums.energy_j / rr(p))),
            ];
            for (tag, y_label, f) in charts.iter() {
                let lp = LinePlot {
                    title: format!("{exp}, {key}: {y_label} against fleet size"),
                    x_label: "robots sharing the medium".into(),
                    y_label: (*y_label).into(),
                    series: metric(f.as_ref()),
                    ..Default::default()
                };
                let name = format!("fleet_{key}_{tag}.svg");
                plots.push((name.clone(), plot::render_line(&lp).map_err(|e| perr(&name, e))?));
            }
        }
        Ok(plots)
    }
}

/// A fleet chart: file tag, y label, the metric of a cell.
type Chart = (&'static str, &'static str, Box<dyn Fn(&Pooled) -> f64>);

fn access_name(a: &crate::schema::AccessSpec) -> &'static str {
    match a {
        crate::schema::AccessSpec::Aloha => "aloha",
        crate::schema::AccessSpec::Csma { .. } => "csma",
        crate::schema::AccessSpec::Tdma { .. } => "tdma",
    }
}
