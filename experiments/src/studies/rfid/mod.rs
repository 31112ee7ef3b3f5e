//! The `rfid` study (thesis chapter 7): a robot tracked from the radial speeds of passive UHF
//! RFID tags (7.8) fused with its encoders (7.4) in a UKF, for several tag layouts along
//! several paths.
//!
//! Every *cell* is one (trajectory, layout) pair. All cells of a Monte Carlo run use the same
//! seed and robot index, so every layout sees the same odometry noise and the same initial
//! estimate error (common random numbers). Per cell it reports the RMSE of `x`, `y` and
//! `theta` over time across runs (thesis Figs. 7.5-7.7), the distribution of the position
//! error (Fig. 7.8's box plots), how many runs diverged, the read rate per tag in range, and
//! the rank of the observability matrix (7.11) of the true state along the driven path.

pub mod maps;
pub mod params;

pub use params::{BeamSpec, Gen2Spec, LayoutSpec, ReaderModeSpec, ReaderSpec, RfidParams, TrajectorySpec};

use super::{Numerics, Report, Study};
use crate::error::{Error, Result};
use crate::output::{Csv, fmt_f64};
use crate::plot;
use crate::setup::Prepared;
use locus_engine::{
    Beam, EventMask, Gen2Config, Interests, ReaderConfig, ReaderMode, RobotConfig, RobotSample, Sensors, SimConfig,
    SimTime, Simulation, Sink, Tee,
};
use locus_worlds::wrap_angle;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::sync::Arc;

/// Spacing of the RMSE curves in `summary.json`, s.
const CURVE_STEP_S: f64 = 5.0;

/// One (trajectory, layout) pair, ready to simulate.
/// Kept between a random path and the solids beyond the robot's radius, m: room for the
/// corner arcs' cut (at most a few centimetres at the default corner radius) and the tracker.
const RANDOM_PATH_MARGIN_M: f64 = 0.1;

/// Draws of a random path's points before the run gives up (a world with little free floor).
const RANDOM_PATH_DRAWS: usize = 100_000;

struct Cell {
    trajectory: usize,
    reader: usize,
    layout: usize,
    robot: RobotConfig,
    /// A random trajectory's `(waypoints, speed_mps, margin_m)`: the robot's start and drive
    /// are drawn for every run.
    random: Option<(usize, f64, f64)>,
}

/// The study with its cells.
pub struct Rfid {
    params: RfidParams,
    trajectory_names: Vec<String>,
    cells: Vec<Cell>,
    plan: (),
}

/// One cell of one run.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct CellRun {
    /// Estimate minus truth of `x` at every log sample, m (estimator 0).
    pub ex_m: Vec<f64>,
    /// Same for `y`, m.
    pub ey_m: Vec<f64>,
    /// Same for `theta` (wrapped), rad.
    pub etheta_rad: Vec<f64>,
    /// Reads of each tag of the layout.
    pub reads: Vec<u64>,
    /// Time each tag was in range, s.
    pub in_range_s: Vec<f64>,
    /// Encoder samples with a fusion.
    pub fusions: u64,
    /// Fusions by the rank (0..=3) of the true observability matrix.
    pub rank_counts: [u64; 4],
    /// Gen2: slots by outcome (success, empty, collision).
    pub slots: [u64; 3],
    /// Gen2: radial-speed pairs fused, dropped as ambiguous, fused on the wrong branch.
    pub pairs: [u64; 3],
    /// Gen2: reads whose previous read was on another channel.
    pub hop_breaks: u64,
    /// The estimators' numerics.
    pub numerics: Numerics,
}

/// The record of one run: one entry per cell.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunRecord {
    /// In cell order (trajectories outer, layouts inner).
    pub cells: Vec<CellRun>,
}

/// Collects a cell's errors at the log samples.
#[derive(Default)]
struct Collector {
    run: CellRun,
}

impl Sink for Collector {
    fn sample(&mut self, _t: SimTime, s: &RobotSample<'_>) {
        let (e, t) = (&s.estimates[0].pose, &s.true_pose);
        self.run.ex_m.push(e.x_m - t.x_m);
        self.run.ey_m.push(e.y_m - t.y_m);
        self.run.etheta_rad.push(wrap_angle(e.theta_rad - t.theta_rad));
    }
    fn interests(&self) -> Interests {
        Interests { planned_paths: false, events: EventMask::NONE }
    }
}

impl Rfid {
    /// Checks every cell (tags inside the world, the reader, that each simulation builds)
    /// without running anything; one line per trajectory for `locus check`.
    pub fn check(prepared: &Prepared, params: &RfidParams) -> Result<Vec<String>> {
        let study = Self::build(prepared, params, None)?;
        for c in 0..study.cells.len() {
            study.simulation(prepared, c, 0, 1)?;
        }
        Ok(study
            .trajectory_names
            .iter()
            .map(|t| {
                format!("  trajectory {t}: {} reader(s), {} tag layouts", params.readers.len(), params.layouts.len())
            })
            .collect())
    }

    /// `[trajectory_][reader_]layout`, each prefix only when there are several.
    fn cell_name(&self, c: &Cell) -> String {
        let mut name = String::new();
        if self.trajectory_names.len() > 1 {
            name += &format!("{}_", self.trajectory_names[c.trajectory]);
        }
        name += &self.group_label(c);
        name
    }

    /// `[reader_]layout`: a cell's label within its trajectory.
    fn group_label(&self, c: &Cell) -> String {
        let l = self.params.layouts[c.layout].name();
        if self.params.readers.len() > 1 {
            format!("{}_{l}", self.params.readers[c.reader].name)
        } else {
            l.to_string()
        }
    }

    fn simulation(&self, prepared: &Prepared, c: usize, run: usize, threads: usize) -> Result<Simulation> {
        // A run ends when the path is done (or at `duration_s`): a robot at rest reads no
        // radial speed and its samples would flatten the RMSE curves.
        let cfg = SimConfig { stop_when_drives_finish: true, ..prepared.sim_config(run, threads) };
        let cell = &self.cells[c];
        let mut robot = cell.robot.clone();
        if let Some((n, speed_mps, margin_m)) = cell.random {
            // One stream per run, shared by every layout: each layout drives the same path.
            let mut rng = locus_engine::rng::stream_for(cfg.seed, cfg.run, 0, "rfid_path");
            let world = &prepared.world;
            let b = world.map().bounds;
            // Points and legs keep the body (and a margin for the corner arcs) off every solid,
            // so a world that is not convex (an occupancy map's shelves) gets free paths; on a
            // convex world every draw passes, as before.
            let clearance_m = robot.body.radius_m() + RANDOM_PATH_MARGIN_M;
            let leg_free = |a: [f64; 2], p: [f64; 2]| {
                let steps = ((p[0] - a[0]).hypot(p[1] - a[1]) / 0.1).ceil().max(1.0) as usize;
                (0..=steps).all(|k| {
                    let u = k as f64 / steps as f64;
                    world.is_free([a[0] + u * (p[0] - a[0]), a[1] + u * (p[1] - a[1])], clearance_m)
                })
            };
            let mut draws = 0usize;
            let mut point = || {
                draws += 1;
                let x = b.min[0] + margin_m + rng.random::<f64>() * (b.max[0] - b.min[0] - 2.0 * margin_m);
                let y = b.min[1] + margin_m + rng.random::<f64>() * (b.max[1] - b.min[1] - 2.0 * margin_m);
                (draws <= RANDOM_PATH_DRAWS).then_some([x, y])
            };
            let exhausted = || {
                let field = format!("study.trajectories[{}]", cell.trajectory);
                let e = crate::error::InputError::field(
                    field,
                    format!(
                        "run {run}: no random path of {n} free legs found in {RANDOM_PATH_DRAWS} draws \
                         (each point and leg {clearance_m:.2} m from every solid); lower `waypoints` or `margin_m`"
                    ),
                );
                Error::from(prepared.loaded.locate(e))
            };
            let start = loop {
                let p = point().ok_or_else(exhausted)?;
                if world.is_free(p, clearance_m) {
                    break p;
                }
            };
            let mut points: Vec<[f64; 2]> = Vec::with_capacity(n);
            let mut last = (start, None::<f64>);
            while points.len() < n {
                let p = point().ok_or_else(exhausted)?;
                let heading = (p[1] - last.0[1]).atan2(p[0] - last.0[0]);
                // A waypoint path cannot reverse in place (no corner arc fits), and legs
                // shorter than a metre leave no room for a corner: draw again.
                let sharp = last.1.is_some_and(|h| wrap_angle(heading - h).abs() > 2.8);
                if sharp || (p[0] - last.0[0]).hypot(p[1] - last.0[1]) < 1.0 || !leg_free(last.0, p) {
                    continue;
                }
                last = (p, Some(heading));
                points.push(p);
            }
            let heading = (points[0][1] - start[1]).atan2(points[0][0] - start[0]);
            let start = locus_worlds::Pose::new(start[0], start[1], heading);
            let spec = locus_robots::drives::DriveSpec::Waypoints {
                points,
                max_speed_mps: speed_mps,
                max_forward_accel_mps2: 0.5,
                max_lateral_accel_mps2: 0.5,
                corner_radius_m: locus_robots::drives::DriveSpec::DEFAULT_CORNER_RADIUS_M,
            };
            let drive = spec
                .build(&start, &prepared.recorded)
                .map_err(|e| Error::Run(format!("run {run}: random trajectory: {e}")))?;
            robot = RobotConfig { start, drive, ..robot };
        }
        Simulation::new(prepared.world.clone(), vec![robot], cfg).map_err(|e| prepared.engine_error(e))
    }

    fn run_cell(
        &self,
        prepared: &Prepared,
        c: usize,
        run: usize,
        threads: usize,
        extra: Option<&mut dyn Sink>,
    ) -> Result<CellRun> {
        let mut sim = self.simulation(prepared, c, run, threads)?;
        let mut col = Collector::default();
        let name = self.cell_name(&self.cells[c]);
        let report = match extra {
            Some(sink) => {
                let mut tee = Tee::new(vec![&mut col, sink]);
                sim.run(run, &mut tee)
            }
            None => sim.run(run, &mut col),
        }
        .map_err(|e| Error::Run(format!("run {run}, {name}: {e}")))?;
        let stats = sim
            .rfid_report()
            .and_then(|r| r.into_iter().next().flatten())
            .ok_or_else(|| Error::Run("rfid report missing".into()))?;
        Ok(CellRun {
            reads: stats.reads,
            in_range_s: stats.in_range_s,
            fusions: stats.fusions,
            rank_counts: stats.rank_counts,
            slots: [stats.slots_success, stats.slots_empty, stats.slots_collision],
            pairs: [stats.pairs, stats.pairs_dropped, stats.pairs_wrong],
            hop_breaks: stats.hop_breaks,
            numerics: Numerics::of(&report),
            ..col.run
        })
    }
}

/// JSON number or null (NaN and infinity are not JSON).
fn num(v: f64) -> serde_json::Value {
    if v.is_finite() { json!(v) } else { serde_json::Value::Null }
}

/// Per sample index, the root mean square over the runs that reached it.
fn rmse_over_time(series: &[&Vec<f64>]) -> Vec<f64> {
    let n = series.iter().map(|s| s.len()).max().unwrap_or(0);
    (0..n)
        .map(|k| {
            let (mut sum, mut count) = (0.0, 0usize);
            for s in series {
                if let Some(e) = s.get(k) {
                    sum += e * e;
                    count += 1;
                }
            }
            (sum / count.max(1) as f64).sqrt()
        })
        .collect()
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() { f64::NAN } else { plot::quantile_sorted(sorted, q).unwrap_or(f64::NAN) }
}

impl Study for Rfid {
    type Params = RfidParams;
    type Plan = ();
    type Run = RunRecord;

    fn build(prepared: &Prepared, params: &RfidParams, _plan: Option<()>) -> Result<Self> {
        let located = |e| -> Error { prepared.loaded.locate(e).into() };
        params.validate_in(&prepared.world).map_err(located)?;
        let base = &prepared.robot_configs()[0];
        type Random = Option<(usize, f64, f64)>;
        let trajectories: Vec<(String, RobotConfig, Random)> = if params.trajectories.is_empty() {
            vec![("path".to_string(), base.clone(), None)]
        } else {
            params
                .trajectories
                .iter()
                .enumerate()
                .map(|(i, t)| {
                    let (name, start, drive) = match t {
                        TrajectorySpec::Path { name, start, drive } => (name, start, drive),
                        TrajectorySpec::Random { name, waypoints, speed_mps, margin_m } => {
                            return Ok((name.clone(), base.clone(), Some((*waypoints, *speed_mps, *margin_m))));
                        }
                    };
                    let (t_start, t_drive) = (start, drive);
                    let drive = t_drive.build(t_start, &prepared.recorded).map_err(|e| {
                        located(crate::error::InputError::field(
                            format!("study.trajectories[{i}].drive"),
                            e.to_string(),
                        ))
                    })?;
                    if !prepared.world.is_free(t_start.position(), base.body.radius_m()) {
                        return Err(located(crate::error::InputError::field(
                            format!("study.trajectories[{i}].start"),
                            format!("({}, {}) m is not in free space of the world", t_start.x_m, t_start.y_m),
                        )));
                    }
                    Ok((name.clone(), RobotConfig { start: *t_start, drive, ..base.clone() }, None))
                })
                .collect::<Result<_>>()?
        };
        let layouts: Vec<Arc<Vec<[f64; 2]>>> =
            params.layouts.iter().map(|l| Arc::new(l.tags(&prepared.world))).collect();
        let mut cells = Vec::new();
        for (ti, (_, robot, random)) in trajectories.iter().enumerate() {
            for (ri, r) in params.readers.iter().enumerate() {
                let mode = match &r.mode {
                    ReaderModeSpec::Ideal { sigma_mps } => ReaderMode::Ideal { sigma_mps: *sigma_mps },
                    ReaderModeSpec::Gen2(g) => ReaderMode::Gen2(Gen2Config {
                        link: g.link,
                        wavelengths_m: g.wavelengths_m.clone(),
                        hop_dwell_s: g.hop_dwell_s,
                        phase_sigma_rad: g.phase_sigma_rad,
                        phase_resolution_rad: g.phase_resolution_rad,
                        pair_interval_s: g.pair_interval_s,
                        q_initial: g.q_initial,
                        q_step: g.q_step,
                    }),
                };
                for (li, tags) in layouts.iter().enumerate() {
                    let reader = ReaderConfig {
                        tags: tags.clone(),
                        mount: r.mount,
                        range_max_m: r.range_max_m,
                        beam: r.beam.map(|b| Beam { boresight_rad: b.boresight_rad, half_width_rad: b.half_width_rad }),
                        mode: mode.clone(),
                        rank_threshold: Some(params.rank_threshold),
                        input_noise_in_r: r.input_noise_in_r,
                    };
                    let robot = RobotConfig {
                        sensors: Sensors { rfid: Some(reader), ..robot.sensors.clone() },
                        ..robot.clone()
                    };
                    cells.push(Cell { trajectory: ti, reader: ri, layout: li, robot, random: *random });
                }
            }
        }
        let trajectory_names = trajectories.into_iter().map(|(n, _, _)| n).collect();
        Ok(Self { params: params.clone(), trajectory_names, cells, plan: () })
    }

    fn plan(&self) -> &() {
        &self.plan
    }

    /// Runs every cell; the run's extra sink (recording, traces) observes the first cell.
    fn run(&self, prepared: &Prepared, run: usize, threads: usize, extra: &mut dyn Sink) -> Result<RunRecord> {
        // The recording (the first cell) shows its tags.
        if let Some(c) = self.cells.first() {
            extra.overlay(run, "rfid_tags", &self.params.layouts[c.layout].tags(&prepared.world), &[]);
        }
        let mut cells = Vec::with_capacity(self.cells.len());
        let mut extra = Some(extra);
        for c in 0..self.cells.len() {
            cells.push(self.run_cell(prepared, c, run, threads, extra.take())?);
        }
        Ok(RunRecord { cells })
    }

    fn numerics(run: &RunRecord) -> Numerics {
        run.cells.iter().map(|c| c.numerics).sum()
    }

    fn report(&self, prepared: &Prepared, runs: &[RunRecord]) -> Result<Report> {
        let log_s = prepared.sim_config(0, 1).log_period_ns as f64 / 1e9;
        let mut cells_json = Vec::new();
        let mut curves = Vec::new();
        let mut errors = Vec::new();
        for (c, cell) in self.cells.iter().enumerate() {
            let of = |f: fn(&CellRun) -> &Vec<f64>| runs.iter().map(|r| f(&r.cells[c])).collect::<Vec<_>>();
            let (rx, ry, rt) = (
                rmse_over_time(&of(|r| &r.ex_m)),
                rmse_over_time(&of(|r| &r.ey_m)),
                rmse_over_time(&of(|r| &r.etheta_rad)),
            );
            let final_err: Vec<f64> = runs
                .iter()
                .map(|r| {
                    let cr = &r.cells[c];
                    match (cr.ex_m.last(), cr.ey_m.last()) {
                        (Some(x), Some(y)) => x.hypot(*y),
                        _ => f64::NAN,
                    }
                })
                .collect();
            // Non-finite final errors (a filter that blew up) count as diverged.
            let diverged = final_err.iter().filter(|e| !e.is_finite() || **e > self.params.divergence_m).count();
            let mut all: Vec<f64> = runs
                .iter()
                .flat_map(|r| r.cells[c].ex_m.iter().zip(&r.cells[c].ey_m).map(|(x, y)| x.hypot(*y)))
                .collect();
            all.sort_by(f64::total_cmp);
            let (mut reads, mut in_range, mut fusions, mut ranks) = (0u64, 0.0, 0u64, [0u64; 4]);
            let (mut slots, mut pairs, mut hops) = ([0u64; 3], [0u64; 3], 0u64);
            let n_tags = cell.robot.sensors.rfid.as_ref().map_or(0, |r| r.tags.len());
            for r in runs {
                let cr = &r.cells[c];
                reads += cr.reads.iter().sum::<u64>();
                in_range += cr.in_range_s.iter().sum::<f64>();
                fusions += cr.fusions;
                for (acc, n) in ranks.iter_mut().zip(&cr.rank_counts) {
                    *acc += n;
                }
                for (acc, n) in slots.iter_mut().zip(&cr.slots) {
                    *acc += n;
                }
                for (acc, n) in pairs.iter_mut().zip(&cr.pairs) {
                    *acc += n;
                }
                hops += cr.hop_breaks;
            }
            let last = |v: &[f64]| v.last().copied().unwrap_or(f64::NAN);
            // The RMSE curves every `CURVE_STEP_S` for readers of summary.json (the plots
            // have every log sample).
            let step = ((CURVE_STEP_S / log_s).round() as usize).max(1);
            let pick = |v: &[f64]| v.iter().step_by(step).map(|e| num(*e)).collect::<Vec<_>>();
            let position: Vec<f64> = rx.iter().zip(&ry).map(|(x, y)| x.hypot(*y)).collect();
            cells_json.push(json!({
                "trajectory": self.trajectory_names[cell.trajectory],
                "reader": self.params.readers[cell.reader].name,
                "layout": self.params.layouts[cell.layout].name(),
                "tags": n_tags,
                "final_rmse": {"x_m": num(last(&rx)), "y_m": num(last(&ry)), "theta_rad": num(last(&rt))},
                "final_position_error_m": {
                    "p50": num(quantile(&{ let mut s = final_err.clone(); s.sort_by(f64::total_cmp); s }, 0.5)),
                },
                // Far from every tag (the ends of the x line) the radial speeds tell little and
                // the error grows again however many tags there are: how close the filter got
                // is what says whether it converged at all.
                "min_rmse_position_m": num(position.iter().copied().fold(f64::INFINITY, f64::min)),
                "rmse_curve": {
                    "step_s": step as f64 * log_s,
                    "position_m": pick(&position),
                    "theta_rad": pick(&rt),
                },
                "diverged_runs": diverged,
                "runs": runs.len(),
                "position_error_m": {
                    "count": all.len(),
                    "p05": num(quantile(&all, 0.05)),
                    "p25": num(quantile(&all, 0.25)),
                    "p50": num(quantile(&all, 0.5)),
                    "p75": num(quantile(&all, 0.75)),
                    "p95": num(quantile(&all, 0.95)),
                },
                "reads_per_s_per_tag_in_range": num(reads as f64 / in_range),
                "fusions": fusions,
                // Gen2 only (zero for the idealised reader): slots of the inventory rounds,
                // and the radial-speed pairs the unwrapping kept, dropped or got wrong.
                "slots": {
                    "success": slots[0],
                    "empty": slots[1],
                    "collision": slots[2],
                },
                "pairs": {
                    "fused": pairs[0],
                    "dropped_ambiguous": pairs[1],
                    "wrongly_unwrapped": pairs[2],
                    "dropped_share": num(pairs[1] as f64 / (pairs[0] + pairs[1]) as f64),
                    "hop_breaks": hops,
                },
                "rank_share": {
                    "0": num(ranks[0] as f64 / fusions as f64),
                    "1": num(ranks[1] as f64 / fusions as f64),
                    "2": num(ranks[2] as f64 / fusions as f64),
                    "3": num(ranks[3] as f64 / fusions as f64),
                },
            }));
            curves.push([rx, ry, rt]);
            errors.push(all);
        }
        let metrics = json!({
            "divergence_m": self.params.divergence_m,
            "rank_threshold": self.params.rank_threshold,
            "cells": cells_json,
        });
        let mut header = vec!["run".to_string()];
        for cell in &self.cells {
            header.push(format!("{}_final_error_m", self.cell_name(cell)));
        }
        let mut csv = Csv::new(&header);
        for (k, run) in runs.iter().enumerate() {
            let mut row = vec![k.to_string()];
            for cr in &run.cells {
                let e = match (cr.ex_m.last(), cr.ey_m.last()) {
                    (Some(x), Some(y)) => x.hypot(*y),
                    _ => f64::NAN,
                };
                row.push(fmt_f64(e));
            }
            csv.row(&row);
        }
        let plots = self.plots(prepared, log_s, &curves, &errors)?;
        Ok(Report { metrics, runs_csv: csv, plots, files: Vec::new() })
    }
}

impl Rfid {
    fn plots(
        &self,
        prepared: &Prepared,
        log_s: f64,
        curves: &[[Vec<f64>; 3]],
        errors: &[Vec<f64>],
    ) -> Result<Vec<(String, String)>> {
        use plot::{BoxPlot, LinePlot, Series};
        let perr = |name: &str, e: plot::PlotError| Error::Run(format!("plot {name}: {e}"));
        let exp = &prepared.experiment.name;
        let mut plots = Vec::new();
        for (ti, tname) in self.trajectory_names.iter().enumerate() {
            let mut cells: Vec<usize> = (0..self.cells.len()).filter(|&c| self.cells[c].trajectory == ti).collect();
            // Layout-major, so each layout's readers stand side by side in the box plot.
            cells.sort_by_key(|&c| (self.cells[c].layout, self.cells[c].reader));
            let label = |c: usize| self.group_label(&self.cells[c]);
            for (k, (var, unit)) in [("x", "m"), ("y", "m"), ("theta", "rad")].iter().enumerate() {
                let lp = LinePlot {
                    title: format!("{exp}, {tname}: RMSE of {var} across runs"),
                    x_label: "time [s]".into(),
                    y_label: format!("r_{var} [{unit}]"),
                    series: cells
                        .iter()
                        .map(|&c| {
                            let pts = curves[c][k].iter().enumerate().map(|(i, v)| (i as f64 * log_s, *v)).collect();
                            Series::line(label(c), pts)
                        })
                        .collect(),
                    log_y: true,
                    ..Default::default()
                };
                let name = format!("rmse_{var}_{tname}.svg");
                plots.push((name.clone(), plot::render_line(&lp).map_err(|e| perr(&name, e))?));
            }
            let bp = BoxPlot {
                title: format!("{exp}, {tname}: position error over all samples"),
                x_label: "tag layout".into(),
                y_label: "position error ||e_xy|| [m]".into(),
                groups: cells.iter().map(|&c| (label(c), errors[c].clone())).collect(),
                ..Default::default()
            };
            let name = format!("error_box_{tname}.svg");
            plots.push((name.clone(), plot::render_box(&bp).map_err(|e| perr(&name, e))?));
        }
        Ok(plots)
    }
}
