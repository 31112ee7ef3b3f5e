//! The `consistency` study (odometry only): do the filters' predicted covariances match the
//! real error?
//!
//! For every robot, estimator and log sample it records the position error, the normalised
//! estimation error squared (NEES) of the full pose and of the position, and the predicted
//! probability `Pr[||e_xy|| < lambda]` (thesis (6.13)). Over the runs it reports, per robot
//! and time: RMSE, mean NEES against its two-sided chi-square bounds (Bar-Shalom's
//! consistency test: `runs * mean NEES ~ chi2(3 runs)`), the fraction of samples inside the
//! 95 % ellipse (0.95 when consistent), and the empirical `Pr[||e|| < lambda]` against the
//! predicted one.

pub mod params;

pub use params::ConsistencyParams;

use super::{Numerics, Report, Study};
use crate::error::{Error, Result};
use crate::output::{Csv, fmt_f64};
use crate::plot;
use crate::setup::Prepared;
use locus_engine::{RobotInfo, RobotSample, SimTime, Sink, Tee};
use locus_robots::metrics;
use locus_worlds::World;
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};
use serde_json::json;

/// The study with its parameters.
pub struct Consistency {
    /// Parameters from the experiment.
    pub params: ConsistencyParams,
}

/// One estimator's samples over a run.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Track {
    /// Squared position error, m^2.
    pub sq_err_xy: Vec<f64>,
    /// NEES of `[x, y, theta]`.
    pub nees: Vec<f64>,
    /// NEES of `[x, y]`.
    pub nees_xy: Vec<f64>,
    /// Predicted `Pr[||e_xy|| < lambda]`.
    pub prob_pred: Vec<f64>,
    /// Predicted RMS position error `sqrt(trace P_xy)`, m.
    pub sigma_xy: Vec<f64>,
}

/// The record of one run: `tracks[robot][estimator]`.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunRecord {
    /// Per robot, per estimator.
    pub tracks: Vec<Vec<Track>>,
    /// Contacts per robot.
    pub contacts: Vec<u64>,
    /// Simulated end time, s.
    pub end_time_s: f64,
    /// The estimators' numerics.
    pub numerics: Numerics,
}

struct Collector {
    lambda_m: f64,
    tracks: Vec<Vec<Track>>,
    failure: Option<String>,
}

impl Sink for Collector {
    fn begin_run(&mut self, _run: usize, _world: &World, robots: &[RobotInfo]) {
        self.tracks = robots.iter().map(|r| vec![Track::default(); r.estimators.len()]).collect();
    }

    fn sample(&mut self, t: SimTime, s: &RobotSample<'_>) {
        for (k, est) in s.estimates.iter().enumerate() {
            let e = metrics::pose_error(&est.pose, &s.true_pose);
            let p = est.covariance;
            let pxy: Matrix2<f64> = p.fixed_view::<2, 2>(0, 0).into_owned();
            let exy = Vector2::new(e[0], e[1]);
            let (Some(nees), Some(nees_xy)) =
                (metrics::nees(&e, &p), pxy.try_inverse().map(|inv| (exy.transpose() * inv * exy)[0]))
            else {
                self.failure.get_or_insert_with(|| {
                    format!("covariance of robot {} estimator {k} is singular at t = {t}", s.robot)
                });
                continue;
            };
            let tr = &mut self.tracks[s.robot][k];
            tr.sq_err_xy.push(exy.norm_squared());
            tr.nees.push(nees);
            tr.nees_xy.push(nees_xy);
            tr.prob_pred.push(metrics::prob_within_radius(&pxy, self.lambda_m));
            tr.sigma_xy.push(pxy.trace().max(0.0).sqrt());
        }
    }
}

/// `locus check`: the simulation builds (robots start in free space, apart, with valid
/// estimators) without running.
pub(crate) fn check(prepared: &Prepared) -> Result<Vec<String>> {
    prepared.simulation(0, 1)?;
    Ok(Vec::new())
}

impl Study for Consistency {
    type Params = ConsistencyParams;
    type Plan = ();
    type Run = RunRecord;

    fn build(_prepared: &Prepared, params: &ConsistencyParams, _plan: Option<()>) -> Result<Self> {
        Ok(Self { params: params.clone() })
    }

    fn plan(&self) -> &() {
        &()
    }

    fn run(&self, prepared: &Prepared, run: usize, threads: usize, extra: &mut dyn Sink) -> Result<RunRecord> {
        let mut sim = prepared.simulation(run, threads)?;
        let mut collector = Collector { lambda_m: self.params.lambda_m, tracks: Vec::new(), failure: None };
        let report = {
            let mut tee = Tee::new(vec![&mut collector, extra]);
            sim.run(run, &mut tee).map_err(|e| Error::Run(format!("run {run}: {e}")))?
        };
        if let Some(f) = collector.failure {
            return Err(Error::Run(format!("run {run}: {f}")));
        }
        Ok(RunRecord {
            tracks: collector.tracks,
            numerics: Numerics::of(&report),
            contacts: report.contacts,
            end_time_s: report.end_time.as_secs_f64(),
        })
    }

    fn numerics(run: &RunRecord) -> Numerics {
        run.numerics
    }

    fn report(&self, prepared: &Prepared, runs: &[RunRecord]) -> Result<Report> {
        let exp = &prepared.experiment;
        let n_runs = runs.len();
        let infos: Vec<(String, Vec<String>)> =
            exp.robots.iter().map(|r| (r.name.clone(), r.estimators.iter().map(|e| e.label()).collect())).collect();
        let labels: Vec<String> = {
            let mut l: Vec<String> = Vec::new();
            for (_, ests) in &infos {
                for e in ests {
                    if !l.contains(e) {
                        l.push(e.clone());
                    }
                }
            }
            l
        };
        let times = prepared.sample_times_s();
        let (lo, hi) = metrics::mean_nees_bounds(3, n_runs, self.params.nees_confidence);
        let lambda2 = self.params.lambda_m * self.params.lambda_m;
        // The 95 % ellipse is `e^T P^-1 e < chi2_2(0.95) = 5.991`.
        let chi2_95 = metrics::chi2_2_quantile(0.95);

        // Per (robot, estimator): time series over runs.
        let mut per_robot = Vec::new();
        let mut per_label: Vec<Agg> = labels.iter().map(|_| Agg::default()).collect();
        let mut series_for_plots: Vec<(String, String, TimeSeries)> = Vec::new();
        for (ri, (rname, ests)) in infos.iter().enumerate() {
            let mut est_json = serde_json::Map::new();
            for (ki, label) in ests.iter().enumerate() {
                let tracks: Vec<&Track> = runs.iter().map(|r| &r.tracks[ri][ki]).collect();
                let n_samples = tracks.iter().map(|t| t.nees.len()).min().unwrap_or(0);
                let ts = TimeSeries::from_tracks(&tracks, n_samples, lambda2);
                let inside = ts.mean_nees.iter().filter(|v| **v >= lo && **v <= hi).count();
                let agg = Agg::from_tracks(&tracks, n_samples, lambda2, chi2_95);
                let li = labels.iter().position(|l| l == label).unwrap_or(0);
                per_label[li].add(&agg);
                est_json.insert(
                    label.clone(),
                    json!({
                        "rmse_m": agg.rmse(),
                        "final_rmse_m": ts.rmse.last().copied().unwrap_or(f64::NAN),
                        "mean_nees": agg.mean_nees(),
                        "nees_time_fraction_in_bounds": if n_samples > 0 { inside as f64 / n_samples as f64 } else { f64::NAN },
                        "fraction_in_ellipse95": agg.in95_fraction(),
                        "empirical_prob_within_lambda": agg.emp_prob(),
                        "predicted_prob_within_lambda": agg.pred_prob(),
                        "max_abs_prob_gap": ts.max_prob_gap(),
                    }),
                );
                series_for_plots.push((rname.clone(), label.clone(), ts));
            }
            per_robot.push(json!({ "robot": rname, "estimators": est_json }));
        }
        let mut overall = serde_json::Map::new();
        for (label, agg) in labels.iter().zip(&per_label) {
            let mean_nees = agg.mean_nees();
            overall.insert(
                label.clone(),
                json!({
                    "rmse_m": agg.rmse(),
                    "mean_nees": mean_nees,
                    "mean_nees_within_bounds": mean_nees >= lo && mean_nees <= hi,
                    "fraction_in_ellipse95": agg.in95_fraction(),
                    "empirical_prob_within_lambda": agg.emp_prob(),
                    "predicted_prob_within_lambda": agg.pred_prob(),
                }),
            );
        }
        let metrics_json = json!({
            "lambda_m": self.params.lambda_m,
            "samples_per_run": times.len(),
            "sample_period_s": exp.log_period_s,
            "nees_bounds": { "dof": 3, "confidence": self.params.nees_confidence, "runs": n_runs, "lower": lo, "upper": hi },
            "estimators": overall,
            "robots": per_robot,
            "contacts": runs.iter().map(|r| r.contacts.iter().sum::<u64>()).sum::<u64>(),
        });

        // runs.csv: one row per run, per-estimator figures averaged over the robots.
        let mut header = vec!["run".to_string(), "end_time_s".to_string(), "contacts".to_string()];
        for l in &labels {
            for c in ["rmse_m", "final_error_m", "mean_nees", "fraction_in_ellipse95"] {
                header.push(format!("{l}_{c}"));
            }
        }
        let mut csv = Csv::new(&header);
        for (i, r) in runs.iter().enumerate() {
            let mut row = vec![i.to_string(), fmt_f64(r.end_time_s), r.contacts.iter().sum::<u64>().to_string()];
            for l in &labels {
                let mut agg = Agg::default();
                let mut finals = Vec::new();
                for (ri, (_, ests)) in infos.iter().enumerate() {
                    if let Some(ki) = ests.iter().position(|e| e == l) {
                        let t = &r.tracks[ri][ki];
                        agg.add(&Agg::from_tracks(&[t], t.nees.len(), lambda2, chi2_95));
                        if let Some(v) = t.sq_err_xy.last() {
                            finals.push(v.sqrt());
                        }
                    }
                }
                let final_mean =
                    if finals.is_empty() { f64::NAN } else { finals.iter().sum::<f64>() / finals.len() as f64 };
                row.extend([
                    fmt_f64(agg.rmse()),
                    fmt_f64(final_mean),
                    fmt_f64(agg.mean_nees()),
                    fmt_f64(agg.in95_fraction()),
                ]);
            }
            csv.row(&row);
        }

        let plots = if infos.len() > PER_ROBOT_PLOTS_MAX {
            self.fleet_plots(&times, &series_for_plots, lo, hi)?
        } else {
            self.plots(&times, &series_for_plots, lo, hi)?
        };
        Ok(Report { metrics: metrics_json, runs_csv: csv, plots, files: Vec::new() })
    }
}

/// Pooled sums over runs and samples.
#[derive(Clone, Copy, Debug, Default)]
struct Agg {
    n: usize,
    sq_err: f64,
    nees: f64,
    in95: usize,
    in_lambda: usize,
    prob_pred: f64,
}

impl Agg {
    fn from_tracks(tracks: &[&Track], n_samples: usize, lambda2: f64, chi2_95: f64) -> Self {
        let mut a = Agg::default();
        for t in tracks {
            for k in 0..n_samples {
                a.n += 1;
                a.sq_err += t.sq_err_xy[k];
                a.nees += t.nees[k];
                a.in95 += usize::from(t.nees_xy[k] < chi2_95);
                a.in_lambda += usize::from(t.sq_err_xy[k] < lambda2);
                a.prob_pred += t.prob_pred[k];
            }
        }
        a
    }
    fn add(&mut self, o: &Agg) {
        self.n += o.n;
        self.sq_err += o.sq_err;
        self.nees += o.nees;
        self.in95 += o.in95;
        self.in_lambda += o.in_lambda;
        self.prob_pred += o.prob_pred;
    }
    fn div(&self, v: f64) -> f64 {
        if self.n == 0 { f64::NAN } else { v / self.n as f64 }
    }
    fn rmse(&self) -> f64 {
        self.div(self.sq_err).sqrt()
    }
    fn mean_nees(&self) -> f64 {
        self.div(self.nees)
    }
    fn in95_fraction(&self) -> f64 {
        self.div(self.in95 as f64)
    }
    fn emp_prob(&self) -> f64 {
        self.div(self.in_lambda as f64)
    }
    fn pred_prob(&self) -> f64 {
        self.div(self.prob_pred)
    }
}

/// Statistics across runs at every sample.
struct TimeSeries {
    rmse: Vec<f64>,
    sigma: Vec<f64>,
    mean_nees: Vec<f64>,
    emp_prob: Vec<f64>,
    pred_prob: Vec<f64>,
}

impl TimeSeries {
    fn from_tracks(tracks: &[&Track], n_samples: usize, lambda2: f64) -> Self {
        let m = tracks.len().max(1) as f64;
        let mean = |f: &dyn Fn(&Track, usize) -> f64| -> Vec<f64> {
            (0..n_samples).map(|k| tracks.iter().map(|t| f(t, k)).sum::<f64>() / m).collect()
        };
        TimeSeries {
            rmse: mean(&|t, k| t.sq_err_xy[k]).into_iter().map(f64::sqrt).collect(),
            sigma: mean(&|t, k| t.sigma_xy[k] * t.sigma_xy[k]).into_iter().map(f64::sqrt).collect(),
            mean_nees: mean(&|t, k| t.nees[k]),
            emp_prob: mean(&|t, k| f64::from(u8::from(t.sq_err_xy[k] < lambda2))),
            pred_prob: mean(&|t, k| t.prob_pred[k]),
        }
    }

    fn max_prob_gap(&self) -> f64 {
        self.emp_prob.iter().zip(&self.pred_prob).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
    }
}

/// Above this many robots the figures show the fleet (percentile bands over robots, the
/// worst robots named) instead of three files per robot; every robot's figures stay in
/// `summary.json` either way.
pub const PER_ROBOT_PLOTS_MAX: usize = 8;

/// A band's `(t, lo, hi)`.
type BandPoint = (f64, f64, f64);

/// Robots drawn by name in a fleet figure: those with the largest final RMSE.
const FLEET_WORST_NAMED: usize = 3;

/// The `q`-quantile (nearest rank) of the finite values in `v`, NaN when there are none.
fn quantile(v: &mut Vec<f64>, q: f64) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
}

impl Consistency {
    /// The fleet's figures: for each estimator, the median over robots and the band of the
    /// 10th to 90th percentile of each per-robot curve, and the worst robots (largest final
    /// RMSE) as their own lines.
    fn fleet_plots(
        &self,
        times: &[f64],
        series: &[(String, String, TimeSeries)],
        lo: f64,
        hi: f64,
    ) -> Result<Vec<(String, String)>> {
        use plot::{Band, HLine, LinePlot, Series, render_line};
        let mut labels: Vec<&str> = Vec::new();
        for (_, l, _) in series {
            if !labels.contains(&l.as_str()) {
                labels.push(l);
            }
        }
        let robots = series.iter().map(|(r, _, _)| r).collect::<std::collections::BTreeSet<_>>().len();
        let xy = |v: &[f64]| -> Vec<(f64, f64)> { times.iter().copied().zip(v.iter().copied()).collect() };
        // Per label and metric: (band, median) over the robots' curves.
        let spread = |label: &str, pick: &dyn Fn(&TimeSeries) -> &[f64]| -> (Vec<BandPoint>, Vec<(f64, f64)>) {
            let curves: Vec<&[f64]> = series.iter().filter(|(_, l, _)| l == label).map(|(_, _, t)| pick(t)).collect();
            let (mut band, mut median) = (Vec::new(), Vec::new());
            for (k, t) in times.iter().enumerate() {
                let mut at: Vec<f64> = curves.iter().filter_map(|c| c.get(k).copied()).collect();
                let (p10, p50, p90) = (quantile(&mut at, 0.1), quantile(&mut at, 0.5), quantile(&mut at, 0.9));
                band.push((*t, p10, p90));
                median.push((*t, p50));
            }
            (band, median)
        };
        let mut err = LinePlot {
            title: format!("{robots} robots: position RMSE over runs, median and 10-90 % of robots"),
            x_label: "time [s]".into(),
            y_label: "position error [m]".into(),
            ..Default::default()
        };
        let mut nees = LinePlot {
            title: format!(
                "{robots} robots: mean NEES over runs, median and 10-90 % of robots ({}% chi-square bounds)",
                fmt_pct(self.params.nees_confidence)
            ),
            x_label: "time [s]".into(),
            y_label: "mean NEES (3 dof)".into(),
            hlines: vec![
                HLine { y: 3.0, label: "expected (3)".into() },
                HLine { y: lo, label: "lower bound".into() },
                HLine { y: hi, label: "upper bound".into() },
            ],
            ..Default::default()
        };
        let mut prob = LinePlot {
            title: format!(
                "{robots} robots: Pr[||e|| < {} m], empirical (10-90 % of robots) vs predicted (median)",
                fmt_f64(self.params.lambda_m)
            ),
            x_label: "time [s]".into(),
            y_label: "probability".into(),
            y_range: Some((0.0, 1.02)),
            ..Default::default()
        };
        for label in &labels {
            let (band, median) = spread(label, &|t| &t.rmse);
            err.bands.push(Band { label: format!("{label} RMSE, 10-90 %"), points: band });
            err.series.push(Series::line(format!("{label} RMSE, median"), median));
            let (_, sigma) = spread(label, &|t| &t.sigma);
            err.series.push(Series::line(format!("{label} predicted sigma, median"), sigma));
            let (band, median) = spread(label, &|t| &t.mean_nees);
            nees.bands.push(Band { label: format!("{label}, 10-90 %"), points: band });
            nees.series.push(Series::line(format!("{label}, median"), median));
            let (band, median) = spread(label, &|t| &t.emp_prob);
            prob.bands.push(Band { label: format!("{label} empirical, 10-90 %"), points: band });
            prob.series.push(Series::step(format!("{label} empirical, median"), median));
            let (_, pred) = spread(label, &|t| &t.pred_prob);
            prob.series.push(Series::line(format!("{label} predicted, median"), pred));
            // The worst robots of this estimator by final RMSE (ties: the first listed).
            let mut mine: Vec<&(String, String, TimeSeries)> = series.iter().filter(|(_, l, _)| l == label).collect();
            let last = |t: &TimeSeries| t.rmse.last().copied().filter(|v| v.is_finite()).unwrap_or(f64::NEG_INFINITY);
            mine.sort_by(|a, b| last(&b.2).total_cmp(&last(&a.2)));
            for (robot, _, ts) in mine.into_iter().take(FLEET_WORST_NAMED) {
                err.series.push(Series::line(format!("{label} RMSE, {robot} (worst)"), xy(&ts.rmse)));
            }
        }
        let mut out = Vec::new();
        for (name, p) in [("fleet_error", err), ("fleet_nees", nees), ("fleet_prob_within_lambda", prob)] {
            let svg = render_line(&p).map_err(|e| Error::Run(format!("plot {name}: {e}")))?;
            out.push((format!("{name}.svg"), svg));
        }
        Ok(out)
    }

    /// Error against predicted sigma, mean NEES against its bounds, and empirical against
    /// predicted `Pr[||e|| < lambda]`, one figure per robot (curves for each estimator).
    fn plots(
        &self,
        times: &[f64],
        series: &[(String, String, TimeSeries)],
        lo: f64,
        hi: f64,
    ) -> Result<Vec<(String, String)>> {
        use plot::{Band, HLine, LinePlot, Series, render_line};
        let xy = |v: &[f64]| -> Vec<(f64, f64)> { times.iter().copied().zip(v.iter().copied()).collect() };
        let mut robots: Vec<&str> = Vec::new();
        for (r, _, _) in series {
            if !robots.contains(&r.as_str()) {
                robots.push(r);
            }
        }
        let mut out = Vec::new();
        for robot in robots {
            let mine: Vec<&(String, String, TimeSeries)> = series.iter().filter(|(r, _, _)| r == robot).collect();
            let mut err = LinePlot {
                title: format!("{robot}: position RMSE over runs and predicted sigma"),
                x_label: "time [s]".into(),
                y_label: "position error [m]".into(),
                ..Default::default()
            };
            let mut nees = LinePlot {
                title: format!(
                    "{robot}: mean NEES over runs ({}% chi-square bounds)",
                    fmt_pct(self.params.nees_confidence)
                ),
                x_label: "time [s]".into(),
                y_label: "mean NEES (3 dof)".into(),
                bands: vec![Band { label: "consistent".into(), points: times.iter().map(|t| (*t, lo, hi)).collect() }],
                hlines: vec![HLine { y: 3.0, label: "expected (3)".into() }],
                ..Default::default()
            };
            let mut prob = LinePlot {
                title: format!(
                    "{robot}: Pr[||e|| < {} m], empirical vs predicted (6.13)",
                    fmt_f64(self.params.lambda_m)
                ),
                x_label: "time [s]".into(),
                y_label: "probability".into(),
                y_range: Some((0.0, 1.02)),
                ..Default::default()
            };
            for (_, label, ts) in mine {
                err.series.push(Series::line(format!("{label} RMSE"), xy(&ts.rmse)));
                err.series.push(Series::line(format!("{label} predicted sigma"), xy(&ts.sigma)));
                nees.series.push(Series::line(label.clone(), xy(&ts.mean_nees)));
                prob.series.push(Series::step(format!("{label} empirical"), xy(&ts.emp_prob)));
                prob.series.push(Series::line(format!("{label} predicted"), xy(&ts.pred_prob)));
            }
            for (name, p) in [("error", err), ("nees", nees), ("prob_within_lambda", prob)] {
                let svg = render_line(&p).map_err(|e| Error::Run(format!("plot {robot}_{name}: {e}")))?;
                out.push((format!("{robot}_{name}.svg"), svg));
            }
        }
        Ok(out)
    }
}

fn fmt_pct(p: f64) -> String {
    fmt_f64((p * 1000.0).round() / 10.0)
}
