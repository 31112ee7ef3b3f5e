//! A UHF RFID reader on the robot measuring the radial speed of the tags it reads (thesis
//! ch. 7), fused by the estimators as [`RadialSpeed`] readings (7.8).
//!
//! The reader of this module is the thesis's idealisation ([`ReaderMode::Ideal`]): at every
//! encoder sample (the thesis samples both at `T_s`) every tag in range and in the antenna's
//! beam yields its radial speed with Gaussian noise. The world evaluates the model on the
//! true pose with the true motion of the last encoder interval; the filters evaluate the same
//! model with the encoders' `(v, omega)`, as (7.8) takes the input from (7.4).
//!
//! The reader draws from its own random stream (purpose `"rfid"`) and schedules no event, so
//! a robot without a reader changes nothing in a run.

use super::{EncoderPass, NoEvent, Process, RobotSetup};
use crate::rng::{ChaCha8Rng, stream_for};
use crate::sim::config::{EngineError, SimConfig};
use crate::time::SimTime;
use locus_robots::kinematics::{Body, OdometryInput};
use locus_sensors::MeasurementModel;
use locus_sensors::rfid::{AntennaMount, RadialSpeed, observability_matrix, observability_rank};
use locus_worlds::{Pose, wrap_angle};
use nalgebra::{DVector, Matrix2};
use rand_distr::{Distribution, StandardNormal};
use std::sync::Arc;

/// A robot's RFID reader.
#[derive(Clone, Debug, PartialEq)]
pub struct ReaderConfig {
    /// The tags of the infrastructure, `[x, y]` in metres (shared by every robot).
    pub tags: Arc<Vec<[f64; 2]>>,
    /// The antenna on the robot (default: the rear-axle mid-point).
    pub mount: AntennaMount,
    /// Read range, m (`None`: unlimited, as thesis 7.3.1).
    pub range_max_m: Option<f64>,
    /// The antenna's beam: tags farther than this from its boresight are not read.
    pub beam: Option<Beam>,
    /// How tags are read.
    pub mode: ReaderMode,
    /// When set, the filters' `R` also carries the encoders' `(v, omega)` noise, which moves
    /// every predicted radial speed at once (linearised at the first estimator's prior; see
    /// [`RadialSpeed::input_noise`]). Unset, `R` is the reader's noise alone, as the thesis.
    pub input_noise_in_r: bool,
    /// When set, the rank of the observability matrix (7.11) of the true pose, motion and
    /// tags read is counted at every read, with this relative singular-value threshold.
    pub rank_threshold: Option<f64>,
}

/// The antenna's beam in the body frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Beam {
    /// Boresight direction from the robot's heading, rad (0: forward).
    pub boresight_rad: f64,
    /// Half of the full beam width, rad (a patch antenna: ~0.6).
    pub half_width_rad: f64,
}

/// How the reader reads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReaderMode {
    /// The thesis's idealisation (7.3): every tag in range read at every encoder sample, its
    /// radial speed with Gaussian noise of this standard deviation, m/s.
    Ideal {
        /// Standard deviation of each radial speed, m/s (thesis: 0.05).
        sigma_mps: f64,
    },
}

impl ReaderConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        if let Err(e) = self.mount.validate() {
            return bad(&format!("mount.{}", e.field), e.message);
        }
        if let Some(r) = self.range_max_m
            && !(r.is_finite() && r > 0.0)
        {
            return bad("range_max_m", format!("must be finite and > 0, got {r}"));
        }
        if let Some(b) = self.beam {
            if !b.boresight_rad.is_finite() {
                return bad("beam.boresight_rad", format!("must be finite, got {}", b.boresight_rad));
            }
            if !(b.half_width_rad > 0.0 && b.half_width_rad <= std::f64::consts::PI) {
                return bad("beam.half_width_rad", format!("must be in (0, pi], got {}", b.half_width_rad));
            }
        }
        match self.mode {
            ReaderMode::Ideal { sigma_mps } if !(sigma_mps.is_finite() && sigma_mps > 0.0) => {
                bad("mode.sigma_mps", format!("must be finite and > 0, got {sigma_mps}"))
            }
            _ => Ok(()),
        }
    }

    /// True when the antenna at `antenna` on a robot heading `theta_rad` reads tag `t`.
    fn reads(&self, antenna: [f64; 2], theta_rad: f64, t: [f64; 2]) -> bool {
        let (dx, dy) = (t[0] - antenna[0], t[1] - antenna[1]);
        let d = dx.hypot(dy);
        if self.range_max_m.is_some_and(|r| d > r) {
            return false;
        }
        match self.beam {
            Some(b) => wrap_angle(dy.atan2(dx) - theta_rad - b.boresight_rad).abs() <= b.half_width_rad,
            None => true,
        }
    }
}

/// What a robot's reader did in a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReaderStats {
    /// Reads of each tag (aligned with [`ReaderConfig::tags`]).
    pub reads: Vec<u64>,
    /// Time each tag was in range and beam at the reader's samples, s.
    pub in_range_s: Vec<f64>,
    /// Encoder samples with at least one tag read (each one fusion).
    pub fusions: u64,
    /// Encoder samples at which no tag was in range.
    pub empty: u64,
    /// Fusions by the rank (0..=3) of the true observability matrix, when counted.
    pub rank_counts: [u64; 4],
}

/// A reader's state in a run.
pub(crate) struct ReaderState {
    cfg: ReaderConfig,
    rng: ChaCha8Rng,
    last_truth: Pose,
    last_time: SimTime,
    stats: ReaderStats,
    /// Tags read at this sample (reused buffer).
    read: Vec<usize>,
}

/// Every robot's reader.
pub(crate) struct RfidProcess {
    /// Aligned with the robots (`None`: no reader).
    readers: Vec<Option<Box<ReaderState>>>,
}

/// The covariance of the `(v, omega)` of an encoder reading over `dt_s`, from the body's
/// covariance of its native input (wheel displacements of a unicycle, velocities of a FriWalk).
fn velocity_covariance(body: &Body, input: &OdometryInput, dt_s: f64) -> Matrix2<f64> {
    let native = body.input_covariance(input);
    match body {
        Body::Unicycle(u) => {
            // v = (L + R) / (2 dt), omega = (R - L) / (b dt).
            let (a, b) = (0.5 / dt_s, 1.0 / (u.track_width_m * dt_s));
            let t = Matrix2::new(a, a, -b, b);
            t * native * t.transpose()
        }
        Body::FriWalk(_) => native,
    }
}

/// `(v, omega)` of an encoder reading (or a true input) over `dt_s`.
fn velocities(body: &Body, input: &OdometryInput, dt_s: f64) -> (f64, f64) {
    match body {
        Body::Unicycle(u) => {
            let (l, r) = u.wheel_displacements(input);
            (0.5 * (l + r) / dt_s, (r - l) / (u.track_width_m * dt_s))
        }
        Body::FriWalk(f) => {
            let (v, w, _) = f.velocities(input);
            (v, w)
        }
    }
}

impl RfidProcess {
    /// The readers of `robots`; `None` when no robot has one.
    pub fn build(cfg: &SimConfig, robots: &[RobotSetup<'_>]) -> Result<Option<Self>, EngineError> {
        if robots.iter().all(|r| r.config.sensors.rfid.is_none()) {
            return Ok(None);
        }
        let mut readers = Vec::with_capacity(robots.len());
        for r in robots {
            let Some(rc) = &r.config.sensors.rfid else {
                readers.push(None);
                continue;
            };
            let index = r.index;
            rc.validate()
                .map_err(|(f, message)| EngineError::Config { field: format!("robots[{index}].rfid.{f}"), message })?;
            let n = rc.tags.len();
            readers.push(Some(Box::new(ReaderState {
                cfg: rc.clone(),
                rng: stream_for(cfg.seed, cfg.run, r.entity, "rfid"),
                last_truth: r.config.start,
                last_time: SimTime::ZERO,
                stats: ReaderStats { reads: vec![0; n], in_range_s: vec![0.0; n], ..Default::default() },
                read: Vec::new(),
            })));
        }
        Ok(Some(Self { readers }))
    }

    /// Every robot's reader statistics so far (`None` for robots without a reader).
    pub fn report(&self) -> Vec<Option<ReaderStats>> {
        self.readers.iter().map(|r| r.as_ref().map(|r| r.stats.clone())).collect()
    }
}

impl Process for RfidProcess {
    type Event = NoEvent;

    fn on_encoder_sample(&mut self, pass: &mut EncoderPass<'_>) -> Result<(), EngineError> {
        pass.for_each(&mut self.readers, |r, st, s| {
            let dt_s = (s.now.0.saturating_sub(st.last_time.0)) as f64 / 1e9;
            let from = std::mem::replace(&mut st.last_truth, s.truth);
            st.last_time = s.now;
            if dt_s <= 0.0 {
                return Ok(());
            }
            let truth_input = r.body.true_input(&from, &s.truth, dt_s);
            let (v_true, w_true) = velocities(&r.body, &truth_input, dt_s);
            let (v_enc, w_enc) = velocities(&r.body, &s.reading, dt_s);
            let antenna = st.cfg.mount.position(&s.truth);
            st.read.clear();
            for (i, t) in st.cfg.tags.iter().enumerate() {
                if st.cfg.reads(antenna, s.truth.theta_rad, *t) {
                    st.read.push(i);
                    st.stats.in_range_s[i] += dt_s;
                }
            }
            if st.read.is_empty() {
                st.stats.empty += 1;
                return Ok(());
            }
            let ReaderMode::Ideal { sigma_mps } = st.cfg.mode;
            let tags: Vec<[f64; 2]> = st.read.iter().map(|&i| st.cfg.tags[i]).collect();
            let truth_model = RadialSpeed {
                tags,
                mount: st.cfg.mount,
                v_mps: v_true,
                omega_radps: w_true,
                variance_m2ps2: sigma_mps * sigma_mps,
                input_noise: None,
            };
            let state = s.truth.to_vector();
            if let Some(threshold) = st.cfg.rank_threshold {
                let rank = observability_rank(&observability_matrix(&truth_model, &state), threshold);
                st.stats.rank_counts[rank.min(3)] += 1;
            }
            let clean = truth_model.predict(&state);
            let mut z = DVector::zeros(clean.len());
            for (k, h) in clean.iter().enumerate() {
                let n: f64 = StandardNormal.sample(&mut st.rng);
                z[k] = h + sigma_mps * n;
            }
            for &i in &st.read {
                st.stats.reads[i] += 1;
            }
            st.stats.fusions += 1;
            // The filters predict with the encoders' motion, as (7.8) takes v from (7.4).
            let input_noise = st
                .cfg
                .input_noise_in_r
                .then(|| (r.estimators[0].pose().to_vector(), velocity_covariance(&r.body, &s.reading, dt_s)));
            let model = RadialSpeed { v_mps: v_enc, omega_radps: w_enc, input_noise, ..truth_model };
            r.fuse(s.truth, s.now, &model, &z, false)?;
            Ok(())
        })
    }
}
