//! Per-step traces (`--trace`) and TUM trajectories (`--tum`) of every run.
//!
//! `traces/<run>_<robot>.csv`: one row per log sample with the true pose, every estimator's
//! pose and covariance, and the events since the previous sample. `traces/<run>_<robot>_gt.tum`
//! and `_est.tum` (the robot's first estimator; `_est_<label>.tum` for every estimator) are in
//! the TUM RGB-D format (`t x y z qx qy qz qw`) that trajectory tools such as evo read.

use crate::error::Result;
use crate::output::{self, Csv, fmt_f64, tum_line};
use locus_engine::{EventKind, EventMask, Interests, RobotInfo, RobotSample, SimEvent, SimTime, Sink};
use locus_worlds::World;
use std::path::Path;

/// Collects traces of one run in memory; [`TraceSink::write`] writes them atomically.
pub struct TraceSink {
    csv: bool,
    tum: bool,
    robots: Vec<RobotInfo>,
    tables: Vec<Csv>,
    gt: Vec<String>,
    est: Vec<Vec<String>>,
    pending_events: Vec<Vec<String>>,
}

impl TraceSink {
    /// A sink writing CSV traces if `csv`, TUM files if `tum` (nothing if neither).
    pub fn new(csv: bool, tum: bool) -> Self {
        Self {
            csv,
            tum,
            robots: Vec::new(),
            tables: Vec::new(),
            gt: Vec::new(),
            est: Vec::new(),
            pending_events: Vec::new(),
        }
    }

    fn active(&self) -> bool {
        self.csv || self.tum
    }

    /// Robot `robot`'s estimator `k`, by label.
    fn label(&self, robot: usize, k: usize) -> String {
        self.robots.get(robot).and_then(|r| r.estimators.get(k)).cloned().unwrap_or_else(|| format!("estimator{k}"))
    }

    /// Writes this run's files under `out_dir/traces/`.
    pub fn write(&self, out_dir: &Path, run: usize) -> Result<()> {
        if !self.active() {
            return Ok(());
        }
        let dir = out_dir.join("traces");
        for (i, r) in self.robots.iter().enumerate() {
            let stem = format!("{run}_{}", r.name);
            if self.csv {
                output::write_atomic(&dir.join(format!("{stem}.csv")), self.tables[i].as_str().as_bytes())?;
            }
            if self.tum {
                output::write_atomic(&dir.join(format!("{stem}_gt.tum")), self.gt[i].as_bytes())?;
                for (k, label) in r.estimators.iter().enumerate() {
                    output::write_atomic(&dir.join(format!("{stem}_est_{label}.tum")), self.est[i][k].as_bytes())?;
                    if k == 0 {
                        output::write_atomic(&dir.join(format!("{stem}_est.tum")), self.est[i][k].as_bytes())?;
                    }
                }
            }
        }
        Ok(())
    }
}

impl Sink for TraceSink {
    fn interests(&self) -> Interests {
        // Events go into the CSV traces only; single exchanges are summarised per round.
        let events = if self.csv {
            [
                EventMask::CONTACT,
                EventMask::DRIVE_FINISHED,
                EventMask::RANGING_REQUESTED,
                EventMask::RANGING_DONE,
                EventMask::COVARIANCE_REPAIRED,
                EventMask::ESTIMATOR_STEP_REJECTED,
            ]
            .into_iter()
            .fold(EventMask::LANDMARK_DETECTED, EventMask::union)
        } else {
            EventMask::NONE
        };
        Interests { planned_paths: false, events }
    }
    fn begin_run(&mut self, _run: usize, _world: &World, robots: &[RobotInfo]) {
        if !self.active() {
            return;
        }
        self.robots = robots.to_vec();
        self.tables = robots
            .iter()
            .map(|r| {
                let mut h: Vec<String> =
                    ["t_s", "true_x_m", "true_y_m", "true_theta_rad", "cmd_v_mps", "cmd_omega_radps"]
                        .iter()
                        .map(|s| s.to_string())
                        .collect();
                for l in &r.estimators {
                    for c in ["x_m", "y_m", "theta_rad", "p_xx", "p_xy", "p_xt", "p_yy", "p_yt", "p_tt"] {
                        h.push(format!("{l}_{c}"));
                    }
                }
                h.push("events".into());
                Csv::new(&h)
            })
            .collect();
        self.gt = vec![String::new(); robots.len()];
        self.est = robots.iter().map(|r| vec![String::new(); r.estimators.len()]).collect();
        self.pending_events = vec![Vec::new(); robots.len()];
    }

    fn sample(&mut self, t: SimTime, s: &RobotSample<'_>) {
        if !self.active() {
            return;
        }
        let ts = t.as_secs_f64();
        let p = s.true_pose;
        if self.csv {
            let mut row = vec![
                fmt_f64(ts),
                fmt_f64(p.x_m),
                fmt_f64(p.y_m),
                fmt_f64(p.theta_rad),
                fmt_f64(s.command_v_mps),
                fmt_f64(s.command_omega_radps),
            ];
            for e in s.estimates {
                let c = &e.covariance;
                row.extend(
                    [
                        e.pose.x_m,
                        e.pose.y_m,
                        e.pose.theta_rad,
                        c[(0, 0)],
                        c[(0, 1)],
                        c[(0, 2)],
                        c[(1, 1)],
                        c[(1, 2)],
                        c[(2, 2)],
                    ]
                    .map(fmt_f64),
                );
            }
            row.push(self.pending_events[s.robot].join(";"));
            self.pending_events[s.robot].clear();
            self.tables[s.robot].row(&row);
        }
        if self.tum {
            self.gt[s.robot].push_str(&tum_line(ts, p.x_m, p.y_m, p.theta_rad));
            for (k, e) in s.estimates.iter().enumerate() {
                self.est[s.robot][k].push_str(&tum_line(ts, e.pose.x_m, e.pose.y_m, e.pose.theta_rad));
            }
        }
    }

    fn event(&mut self, t: SimTime, event: &SimEvent) {
        if !self.csv {
            return;
        }
        let ts = fmt_f64(t.as_secs_f64());
        let entry = match &event.kind {
            EventKind::Contact { other_robot } => {
                let with = match other_robot {
                    Some(o) => self.robots.get(*o).map(|r| r.name.clone()).unwrap_or_default(),
                    None => "static".into(),
                };
                format!("contact:{with}@{ts}")
            }
            EventKind::DriveFinished => format!("drive_finished@{ts}"),
            EventKind::RangingRequested => format!("uwb_request@{ts}"),
            EventKind::RangingDone { asked, ranges, .. } => format!("uwb_fused:{ranges}/{asked}@{ts}"),
            EventKind::LandmarkDetected { landmark, .. } => format!("landmark:{landmark}@{ts}"),
            EventKind::CovarianceRepaired { estimator, .. } => {
                format!("covariance_repaired:{}@{ts}", self.label(event.robot, *estimator))
            }
            EventKind::EstimatorStepRejected { estimator, .. } => {
                format!("estimator_step_rejected:{}@{ts}", self.label(event.robot, *estimator))
            }
            // Single exchanges are summarised by the round's `uwb_fused` entry; kinds added
            // later are not traced until they have a column format.
            _ => return,
        };
        if let Some(v) = self.pending_events.get_mut(event.robot) {
            v.push(entry);
        }
    }
}
