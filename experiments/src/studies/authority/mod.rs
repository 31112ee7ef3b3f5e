//! The `authority` study (thesis chapter 5): a FriWalk walker guides its user along a path
//! with the law (5.5), and hands the steering to the user when that control action is not
//! reliable given the localisation uncertainty (5.11)-(5.14).
//!
//! Every *cell* is one (camera reading period `Delta t`, user, policy) triple; all cells of a
//! Monte Carlo run share the seed and the noise entity, so the policies and users are compared
//! on the same odometry and camera noise (common random numbers). The walker's EKF fuses its
//! FriWalk odometry with ArUco pose fixes from the deployed landmarks, read every `Delta t`.
//!
//! Per run and cell it records the true distance to the path (max and RMS), the mean true
//! attitude error `|e_theta|`, the share of time the robot steered, the authority switches,
//! wall contacts, and whether and when the goal was reached. The report pools them per cell
//! with their Monte Carlo spread, and plots the thesis's Figs. 5.5-5.6 and the reliabilities
//! of one run.

pub mod params;

pub use params::{AuthorityParams, LandmarkSet, LandmarkSpec, PathSpec, PolicyEntry, UserEntry};

use super::{Numerics, Report, Study};
use crate::error::{Error, InputError, Result};
use crate::output::{Csv, fmt_f64};
use crate::plot;
use crate::setup::Prepared;
use locus_engine::{
    CameraConfig, EventKind, EventMask, Interests, RobotConfig, RobotSample, Sensors, SimConfig, SimEvent, SimTime,
    Simulation, Sink, Tee,
};
use locus_robots::authority::{Authority, AuthoritySpec, FrenetPath, User};
use locus_robots::drives::Drive;
use locus_robots::estimators::EstimatorSpec;
use locus_robots::kinematics::Body;
use locus_sensors::camera::LandmarkIndex;
use locus_worlds::World;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::sync::Arc;

/// One (landmark set, reading period, user, policy) combination.
struct Cell {
    set: usize,
    period: usize,
    user: usize,
    policy: usize,
}

/// The study with its path, landmark deployments and cells.
pub struct AuthorityStudy {
    params: AuthorityParams,
    path: FrenetPath,
    /// Per landmark set.
    landmarks: Vec<Arc<LandmarkIndex>>,
    cells: Vec<Cell>,
}

/// One cell's run.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct CellRun {
    /// Largest true distance to the path, m.
    pub max_path_error_m: f64,
    /// RMS of the true distance to the path over the log samples, m.
    pub rms_path_error_m: f64,
    /// Mean true `|e_theta|` over the log samples, rad.
    pub mean_abs_e_theta_rad: f64,
    /// Share of the run with the robot in control.
    pub robot_share: f64,
    /// Authority switches.
    pub switches: u64,
    /// Contacts with walls and obstacles.
    pub wall_contacts: u64,
    /// When the walker crossed the finish line, s (`None`: not within the run).
    pub finished_at_s: Option<f64>,
    /// It crossed it within the goal gate.
    pub reached: bool,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// The true path, decimated (runs shown on the map only).
    pub trajectory: Vec<[f64; 2]>,
    /// `(t, q, p_Gamma1, p_Gamma2)` at every log sample (run 0 only).
    pub series: Vec<[f64; 4]>,
    /// The estimators' numerics.
    pub numerics: Numerics,
}

/// The record of one run: one entry per cell.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunRecord {
    /// Per cell.
    pub cells: Vec<CellRun>,
}

/// Runs whose true path is drawn on the map.
const RUNS_DRAWN: usize = 5;
/// Every how many log samples a drawn trajectory keeps a point.
const TRAJECTORY_STRIDE: usize = 5;

/// Collects a cell's run from the telemetry.
struct Collector<'a> {
    study: &'a AuthorityStudy,
    keep_trajectory: bool,
    keep_series: bool,
    sum_d2: f64,
    sum_e: f64,
    samples: usize,
    run: CellRun,
    last: Option<locus_robots::authority::ControlSample>,
}

impl Sink for Collector<'_> {
    fn interests(&self) -> Interests {
        Interests { planned_paths: false, events: EventMask::CONTACT }
    }
    fn sample(&mut self, t: SimTime, s: &RobotSample<'_>) {
        let Some(c) = s.control else { return };
        let p = s.true_pose;
        let (_, d) = self.study.path.closest(p.position());
        // The true attitude error, in the frame of the controller's Frenet point.
        let chi = FrenetPath::chi(&self.study.path.at(c.s_m), &p);
        let e = self.study.params.follower.e_theta(&chi).abs();
        self.sum_d2 += d * d;
        self.sum_e += e;
        self.run.max_path_error_m = self.run.max_path_error_m.max(d);
        if self.keep_trajectory && self.samples.is_multiple_of(TRAJECTORY_STRIDE) {
            self.run.trajectory.push(p.position());
        }
        if self.keep_series {
            let q = if c.robot_in_control { 1.0 } else { 0.0 };
            self.run.series.push([t.as_secs_f64(), q, c.p_gamma1, c.p_gamma2]);
        }
        self.samples += 1;
        self.last = Some(c);
    }
    fn event(&mut self, _t: SimTime, e: &SimEvent) {
        if let EventKind::Contact { other_robot: None } = e.kind {
            self.run.wall_contacts += 1;
        }
    }
    fn end_run(&mut self, _run: usize, t: SimTime) {
        self.run.duration_s = t.as_secs_f64();
    }
}

impl AuthorityStudy {
    fn cell_name(&self, c: &Cell) -> String {
        let set = if self.params.landmarks.len() > 1 {
            format!("{}_", self.params.landmarks[c.set].name)
        } else {
            String::new()
        };
        format!(
            "{set}dt{}_{}_{}",
            fmt_f64(self.params.reading_periods_s[c.period]),
            self.params.users[c.user].name,
            self.params.policies[c.policy].name
        )
    }

    /// The walker of cell `c`.
    fn robot(&self, c: &Cell, prepared: &Prepared) -> Result<RobotConfig> {
        let Body::FriWalk(fw) = &self.params.body else {
            return Err(InputError::field("study.body", "must be a FriWalk").into());
        };
        let authority = Authority::new(AuthoritySpec {
            path: self.path.clone(),
            follower: self.params.follower,
            guard: self.params.guard,
            policy: self.params.policies[c.policy].policy,
            user: User::new(self.params.users[c.user].model, self.params.speed_mps),
            omega_max_radps: self.params.omega_max_radps,
            goal_radius_m: self.params.goal_radius_m,
        })
        .map_err(|e| prepared.loaded.locate(InputError::field(format!("study.{}", e.field), e.message)))?;
        let s = self.params.initial_sigma;
        let secs = |field: &str, v: f64| {
            SimTime::from_secs_f64(v).map(SimTime::as_nanos).ok_or_else(|| {
                Error::from(InputError::field(
                    field,
                    format!("must be a time the engine can count in 64-bit nanoseconds, got {v} s"),
                ))
            })
        };
        Ok(RobotConfig {
            name: self.cell_name(c),
            body: self.params.body.clone(),
            start: self.path.start(),
            drive: Drive::Authority(Box::new(authority)),
            estimators: vec![EstimatorSpec::Ekf],
            initial_covariance: Matrix3::from_diagonal(&Vector3::new(
                s.x_m * s.x_m,
                s.y_m * s.y_m,
                s.theta_rad * s.theta_rad,
            )),
            odometry_period_ns: secs("study.body.odometry_period_s", fw.odometry_period_s)?.max(1),
            control_period_ns: secs("study.control_rate_hz", 1.0 / self.params.control_rate_hz)?.max(1),
            // Every cell sees the same noise: policies and users are compared on it.
            noise_entity: Some(0),
            sensors: Sensors {
                camera: Some(CameraConfig {
                    aruco: self.params.camera.clone(),
                    landmarks: self.landmarks[c.set].clone(),
                    rgbd: None,
                    reading_period_ns: secs(
                        &format!("study.reading_periods_s[{}]", c.period),
                        self.params.reading_periods_s[c.period],
                    )?,
                }),
                ..Sensors::default()
            },
        })
    }

    fn simulation(&self, prepared: &Prepared, c: usize, run: usize) -> Result<Simulation> {
        let robot = self.robot(&self.cells[c], prepared)?;
        let cfg = SimConfig { run: run as u64, stop_when_drives_finish: true, ..prepared.sim_config(run, 1) };
        Simulation::new(prepared.world.clone(), vec![robot], cfg).map_err(|e| match e {
            // The walker starts where the path starts.
            locus_engine::EngineError::StartBlocked { .. } => prepared
                .loaded
                .locate(InputError::field("study.path.start", format!("{e}: move the path's start into free space")))
                .into(),
            e => prepared.engine_error(e),
        })
    }

    /// `locus check`: every cell's simulation builds.
    pub fn check(prepared: &Prepared, params: &AuthorityParams) -> Result<Vec<String>> {
        let study = Self::build(prepared, params, None)?;
        for c in 0..study.cells.len() {
            study.simulation(prepared, c, 0)?;
        }
        Ok(vec![format!(
            "  path {:.1} m, landmarks {}, {} cells ({} deployments x {} reading periods x {} users x {} policies)",
            study.path.length_m(),
            params
                .landmarks
                .iter()
                .zip(&study.landmarks)
                .map(|(s, l)| format!("{} {}", s.name, l.points().len()))
                .collect::<Vec<_>>()
                .join(", "),
            study.cells.len(),
            params.landmarks.len(),
            params.reading_periods_s.len(),
            params.users.len(),
            params.policies.len()
        )])
    }
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn num(v: Option<f64>) -> serde_json::Value {
    match v {
        Some(x) if x.is_finite() => json!(x),
        _ => serde_json::Value::Null,
    }
}

/// `(q25, median, q75)` of `v`.
fn quartiles(v: &[f64]) -> serde_json::Value {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    let q = |p: f64| num(plot::quantile_sorted(&s, p));
    json!({"q25": q(0.25), "median": q(0.5), "q75": q(0.75), "max": num(s.last().copied())})
}

impl Study for AuthorityStudy {
    type Params = AuthorityParams;
    type Plan = ();
    type Run = RunRecord;

    fn build(prepared: &Prepared, params: &AuthorityParams, _plan: Option<()>) -> Result<Self> {
        let located = |e: InputError| -> Error { prepared.loaded.locate(e).into() };
        let world: &World = &prepared.world;
        // Before the path is sampled (landmarks along it, the placement's clauses): a path
        // far outside the world would be billions of samples.
        let b = world.bounds();
        let points = std::iter::once(("study.path.start".to_string(), params.path.start.position()))
            .chain(params.path.points.iter().enumerate().map(|(i, p)| (format!("study.path.points[{i}]"), *p)));
        for (field, p) in points {
            if !b.contains(p) {
                return Err(located(InputError::field(
                    field,
                    format!("({}, {}) m lies outside the world '{}'", p[0], p[1], world.name()),
                )));
            }
        }
        let path = params.path.build().map_err(located)?;
        let mut landmarks = Vec::with_capacity(params.landmarks.len());
        for (k, set) in params.landmarks.iter().enumerate() {
            let points = match &set.at {
                LandmarkSpec::Points(p) => p.clone(),
                LandmarkSpec::AlongPath { spacing_m } => path.every(*spacing_m),
                LandmarkSpec::Placed { xi_m, candidate_spacing_m } => {
                    placed(world, params, &path, *xi_m, *candidate_spacing_m)
                        .map_err(|m| located(InputError::field(format!("study.landmarks[{k}].at"), m)))?
                }
            };
            if let Some(i) = points
                .iter()
                .position(|p| !(b.min[0] <= p[0] && p[0] <= b.max[0] && b.min[1] <= p[1] && p[1] <= b.max[1]))
            {
                return Err(located(InputError::field(
                    format!("study.landmarks[{k}].at"),
                    format!(
                        "landmark {i} at ({}, {}) m lies outside the world '{}'",
                        points[i][0],
                        points[i][1],
                        world.name()
                    ),
                )));
            }
            landmarks.push(Arc::new(LandmarkIndex::new(&points, params.camera.sda.r_max_m.max(0.5))));
        }
        let mut cells = Vec::new();
        for set in 0..params.landmarks.len() {
            for period in 0..params.reading_periods_s.len() {
                for user in 0..params.users.len() {
                    for policy in 0..params.policies.len() {
                        cells.push(Cell { set, period, user, policy });
                    }
                }
            }
        }
        Ok(Self { params: params.clone(), path, landmarks, cells })
    }

    fn plan(&self) -> &() {
        &()
    }

    fn run(&self, prepared: &Prepared, run: usize, _threads: usize, extra: &mut dyn Sink) -> Result<RunRecord> {
        extra.overlay(run, "landmarks", self.landmarks[0].points(), &[]);
        extra.overlay(run, "desired_path", &[], &[self.path.polyline()]);
        let mut cells = Vec::with_capacity(self.cells.len());
        for c in 0..self.cells.len() {
            let mut sim = self.simulation(prepared, c, run)?;
            let mut col = Collector {
                study: self,
                keep_trajectory: run < RUNS_DRAWN,
                keep_series: run == 0,
                sum_d2: 0.0,
                sum_e: 0.0,
                samples: 0,
                run: CellRun::default(),
                last: None,
            };
            // The recording (and traces) show the first cell.
            let report = if c == 0 {
                let mut tee = Tee::new(vec![&mut col, extra]);
                sim.run(run, &mut tee)
            } else {
                sim.run(run, &mut col)
            }
            .map_err(|e| Error::Run(format!("run {run}, cell {}: {e}", self.cell_name(&self.cells[c]))))?;
            let n = col.samples.max(1) as f64;
            let mut r = col.run;
            r.rms_path_error_m = (col.sum_d2 / n).sqrt();
            r.mean_abs_e_theta_rad = col.sum_e / n;
            if let Some(last) = col.last {
                r.switches = last.switches;
                r.finished_at_s = last.finished_at_s;
                r.reached = last.reached;
                r.robot_share = if r.duration_s > 0.0 { last.robot_s / r.duration_s } else { 0.0 };
            }
            r.duration_s = report.end_time.as_secs_f64();
            r.numerics = Numerics::of(&report);
            cells.push(r);
        }
        Ok(RunRecord { cells })
    }

    fn numerics(run: &RunRecord) -> Numerics {
        run.cells.iter().map(|c| c.numerics).sum()
    }

    fn report(&self, prepared: &Prepared, runs: &[RunRecord]) -> Result<Report> {
        let n_runs = runs.len();
        let col = |c: usize, f: &dyn Fn(&CellRun) -> f64| -> Vec<f64> { runs.iter().map(|r| f(&r.cells[c])).collect() };
        let mut cells_json = Vec::new();
        for (ci, cell) in self.cells.iter().enumerate() {
            let reached: Vec<f64> =
                runs.iter().filter(|r| r.cells[ci].reached).filter_map(|r| r.cells[ci].finished_at_s).collect();
            let contacts = col(ci, &|r| r.wall_contacts as f64);
            let switch_rate: Vec<f64> =
                col(ci, &|r| if r.duration_s > 0.0 { r.switches as f64 / r.duration_s } else { 0.0 });
            cells_json.push(json!({
                "name": self.cell_name(cell),
                "landmarks": self.params.landmarks[cell.set].name,
                "reading_period_s": self.params.reading_periods_s[cell.period],
                "user": self.params.users[cell.user].name,
                "policy": self.params.policies[cell.policy].name,
                "runs": n_runs,
                "max_path_error_m": quartiles(&col(ci, &|r| r.max_path_error_m)),
                "mean_max_path_error_m": num(mean(&col(ci, &|r| r.max_path_error_m))),
                "mean_rms_path_error_m": num(mean(&col(ci, &|r| r.rms_path_error_m))),
                "mean_abs_e_theta_rad": quartiles(&col(ci, &|r| r.mean_abs_e_theta_rad)),
                "robot_share": num(mean(&col(ci, &|r| r.robot_share))),
                "switches_per_run": num(mean(&col(ci, &|r| r.switches as f64))),
                "switch_rate_hz": num(mean(&switch_rate)),
                "wall_contacts_per_run": num(mean(&contacts)),
                "share_of_runs_with_contact": num(mean(&contacts.iter().map(|c| f64::from(u8::from(*c > 0.0))).collect::<Vec<_>>())),
                "share_reached": if n_runs > 0 { json!(reached.len() as f64 / n_runs as f64) } else { serde_json::Value::Null },
                "mean_time_to_goal_s": num(mean(&reached)),
            }));
        }
        let metrics = json!({
            "path_length_m": self.path.length_m(),
            "landmarks": self.params.landmarks.iter().zip(&self.landmarks).map(|(s, l)| json!({"name": s.name, "count": l.points().len(), "points": l.points()})).collect::<Vec<_>>(),
            "guard": {"p1": self.params.guard.p1, "p2": self.params.guard.p2, "gamma1": self.params.guard.gamma1, "gamma2": self.params.guard.gamma2},
            "kappa_x": self.params.follower.kappa_x,
            "kappa": self.params.follower.kappa,
            "cells": cells_json,
        });

        let mut header = vec!["run".to_string()];
        for c in &self.cells {
            let n = self.cell_name(c);
            for k in [
                "max_path_error_m",
                "mean_abs_e_theta_rad",
                "robot_share",
                "switches",
                "wall_contacts",
                "reached",
                "finished_at_s",
            ] {
                header.push(format!("{n}.{k}"));
            }
        }
        let mut csv = Csv::new(&header);
        for (i, r) in runs.iter().enumerate() {
            let mut row = vec![i.to_string()];
            for c in &r.cells {
                row.push(fmt_f64(c.max_path_error_m));
                row.push(fmt_f64(c.mean_abs_e_theta_rad));
                row.push(fmt_f64(c.robot_share));
                row.push(c.switches.to_string());
                row.push(c.wall_contacts.to_string());
                row.push(c.reached.to_string());
                row.push(c.finished_at_s.map(fmt_f64).unwrap_or_default());
            }
            csv.row(&row);
        }
        Ok(Report { metrics, runs_csv: csv, plots: self.plots(prepared, runs)?, files: Vec::new() })
    }
}

impl AuthorityStudy {
    fn plots(&self, prepared: &Prepared, runs: &[RunRecord]) -> Result<Vec<(String, String)>> {
        let perr = |name: &str, e: plot::PlotError| Error::Run(format!("plot {name}: {e}"));
        let mut plots = Vec::new();
        let outlines = prepared.world.outline_polylines();
        let name = prepared.experiment.name.as_str();
        // Per (user, policy): the paths of the first runs for every reading period (Fig. 5.5)
        // and box plots over the runs against the reading period (Fig. 5.6).
        for (si, set) in self.params.landmarks.iter().enumerate() {
            let set_tag = if self.params.landmarks.len() > 1 { format!("{}_", set.name) } else { String::new() };
            for (ui, user) in self.params.users.iter().enumerate() {
                for (pi, policy) in self.params.policies.iter().enumerate() {
                    let of = |period: usize| {
                        self.cells
                            .iter()
                            .position(|c| c.set == si && c.period == period && c.user == ui && c.policy == pi)
                    };
                    let mut paths = vec![("desired path".to_string(), self.path.polyline())];
                    for (k, dt) in self.params.reading_periods_s.iter().enumerate() {
                        let Some(ci) = of(k) else { continue };
                        for r in runs.iter().take(RUNS_DRAWN) {
                            paths.push((format!("dt = {} s", fmt_f64(*dt)), r.cells[ci].trajectory.clone()));
                        }
                    }
                    let map = plot::MapPlot {
                        title: format!(
                            "{name}: walked paths, {}{} user, {} (Fig. 5.5)",
                            set_tag, user.name, policy.name
                        ),
                        outlines: outlines.clone(),
                        paths,
                        point_sets: vec![(
                            format!("landmarks ({})", set.name),
                            self.landmarks[si].points().to_vec(),
                            plot::Marker::FilledCircle,
                        )],
                        ..Default::default()
                    };
                    let file = format!("paths_{set_tag}{}_{}.svg", user.name, policy.name);
                    plots.push((file.clone(), plot::render_map(&map).map_err(|e| perr(&file, e))?));
                    if self.params.reading_periods_s.len() > 1 {
                        for (what, label, get) in [
                            (
                                "e_theta",
                                "mean |e_theta| per run [deg]",
                                (&|r: &CellRun| r.mean_abs_e_theta_rad.to_degrees()) as &dyn Fn(&CellRun) -> f64,
                            ),
                            ("max_path_error", "max distance to the path per run [m]", &|r: &CellRun| {
                                r.max_path_error_m
                            }),
                        ] {
                            let groups = self
                                .params
                                .reading_periods_s
                                .iter()
                                .enumerate()
                                .filter_map(|(k, dt)| {
                                    of(k).map(|ci| {
                                        (
                                            format!("{} s", fmt_f64(*dt)),
                                            runs.iter().map(|r| get(&r.cells[ci])).collect(),
                                        )
                                    })
                                })
                                .collect();
                            let bp = plot::BoxPlot {
                                title: format!(
                                    "{what} against Delta t, {}{} user, {} (Fig. 5.6)",
                                    set_tag, user.name, policy.name
                                ),
                                x_label: "landmark reading period Delta t".into(),
                                y_label: label.into(),
                                groups,
                                ..Default::default()
                            };
                            let file = format!("{what}_{set_tag}{}_{}.svg", user.name, policy.name);
                            plots.push((file.clone(), plot::render_box(&bp).map_err(|e| perr(&file, e))?));
                        }
                    }
                }
            }
        }
        // The reliabilities and q of run 0, first deployment, user and policy, every reading
        // period.
        if let Some(r0) = runs.first() {
            for (k, dt) in self.params.reading_periods_s.iter().enumerate() {
                let Some(ci) =
                    self.cells.iter().position(|c| c.set == 0 && c.period == k && c.user == 0 && c.policy == 0)
                else {
                    continue;
                };
                let s = &r0.cells[ci].series;
                let series = vec![
                    plot::Series::step("q (robot in control)", s.iter().map(|x| (x[0], x[1])).collect()),
                    plot::Series::line("p_Gamma1", s.iter().map(|x| (x[0], x[2])).collect()),
                    plot::Series::line("p_Gamma2", s.iter().map(|x| (x[0], x[3])).collect()),
                ];
                let g = &self.params.guard;
                let lp = plot::LinePlot {
                    title: format!(
                        "q and reliabilities, run 0, dt = {} s, {} user, {}",
                        fmt_f64(*dt),
                        self.params.users[0].name,
                        self.params.policies[0].name
                    ),
                    x_label: "time [s]".into(),
                    y_label: "probability / q".into(),
                    series,
                    hlines: vec![
                        plot::HLine { y: g.p1, label: format!("p1* = {}", g.p1) },
                        plot::HLine { y: g.p2, label: format!("p2* = {}", g.p2) },
                    ],
                    y_range: Some((0.0, 1.05)),
                    ..Default::default()
                };
                let file = format!("reliability_dt{}.svg", fmt_f64(*dt));
                plots.push((file.clone(), plot::render_line(&lp).map_err(|e| perr(&file, e))?));
            }
        }
        Ok(plots)
    }
}

/// Most samples of the route a `Placed` deployment covers (100 km at the thesis's 0.5 m/s and
/// 0.2 s odometry).
const MAX_ROUTE_SAMPLES: f64 = 1e6;

/// The placement study's deployment for the route (thesis ch. 4 on one path): candidates on a
/// lattice, the clauses of the route walked at the users' speed and sampled at the encoder
/// period (the NBE grows from `N` until `u_p > xi`), and the greedy cover with one landmark
/// per clause, pruned of redundant picks.
fn placed(
    world: &World,
    params: &AuthorityParams,
    path: &FrenetPath,
    xi_m: f64,
    spacing_m: Option<f64>,
) -> std::result::Result<Vec<[f64; 2]>, String> {
    use super::placement::clauses::{Platform, path_clauses};
    use super::placement::cover::CoverProblem;
    let Body::FriWalk(fw) = &params.body else { return Err("the walker must be a FriWalk".into()) };
    let dt_s = fw.odometry_period_s;
    let step_m = params.speed_mps * dt_s;
    // Counted before sampling: a walker at 1e-320 m/s would make the route endless.
    let n = (path.length_m() / step_m).floor();
    if n.is_nan() || n > MAX_ROUTE_SAMPLES {
        return Err(format!(
            "the route ({:.1} m walked at study.speed_mps, a sample every {dt_s} s) takes {n:.0} samples, \
             more than {MAX_ROUTE_SAMPLES:.0}; raise study.speed_mps",
            path.length_m()
        ));
    }
    let n = n as usize;
    let samples = (0..=n)
        .map(|k| {
            let p = path.at(k as f64 * step_m).pose;
            locus_worlds::paths::PathSample { t_s: k as f64 * dt_s, x_m: p.x_m, y_m: p.y_m }
        })
        .collect();
    let route = locus_worlds::paths::RecordedPath { id: 0, samples };
    let (r_in, _) = params.camera.sda.inscribed_circle();
    let spacing = spacing_m.unwrap_or_else(|| locus_worlds::candidates::spacing_for_sda(r_in));
    let candidates = locus_worlds::candidates::lattice(world, spacing, &[], None).map_err(|e| e.to_string())?;
    if candidates.is_empty() {
        return Err("no candidate location lies on the free floor".into());
    }
    let index = LandmarkIndex::new(&candidates, params.camera.sda.r_max_m.max(0.5));
    let platform = Platform { body: &params.body, camera: &params.camera, rgbd: None, xi_m, dt_s };
    let clauses = path_clauses(world, &platform, &index, &route);
    let mut problem = CoverProblem::new(candidates.len(), clauses.clauses).map_err(|e| e.to_string())?;
    problem.reduce();
    let picked = problem.greedy(1);
    let chosen = problem.prune(&picked, 1);
    Ok(chosen.iter().map(|&i| candidates[i as usize]).collect())
}
