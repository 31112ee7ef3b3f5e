//! A UHF RFID reader on the robot measuring the radial speed of the tags it reads (thesis
//! ch. 7), fused by the estimators as [`RadialSpeed`] readings (7.8).
//!
//! Two readers:
//!
//! - [`ReaderMode::Ideal`], the thesis's idealisation: at every encoder sample (the thesis
//!   samples both at `T_s`) every tag in range and in the antenna's beam yields its radial
//!   speed with Gaussian noise. The world evaluates the model on the true pose with the true
//!   motion of the last encoder interval.
//! - [`ReaderMode::Gen2`], an EPC Gen2 reader: back-to-back inventory rounds of `2^Q` slots
//!   (slotted ALOHA, the Q-algorithm adapting `Q` between rounds); every tag in range answers
//!   in a random slot, a slot with two or more answers is lost, a lone answer is a read
//!   `(tag, time, phase, channel)` of the phase (7.5) with the tag's and the channel's offsets,
//!   noise and quantisation. Two reads of one tag on one channel at least `pair_interval_s`
//!   apart give a radial speed by unwrapping (7.8); a pair the encoders say may have moved
//!   more than a quarter wavelength is dropped, one that moved more without the encoders
//!   knowing is wrongly unwrapped (counted, and fused as a real reader would). Pairs across a
//!   channel hop are not comparable. The radial speeds of a sample period are fused at the
//!   next encoder sample.
//!
//! The filters evaluate the same model with the encoders' `(v, omega)`, as (7.8) takes the
//! input from (7.4). Readers draw from their own random streams (purposes `"rfid"` and
//! `"rfid_offsets"`); the idealised reader schedules no event, and a Gen2 reader schedules
//! its first round at the first encoder sample, after every other process, so robots
//! without a reader see exactly the runs they saw before.

use super::{Context, EncoderPass, Process, RobotSetup};
use crate::rng::{ChaCha8Rng, stream_for};
use crate::sim::config::{EngineError, SimConfig};
use crate::telemetry::EventKind;
use crate::time::SimTime;
use locus_robots::kinematics::{Body, OdometryInput};
use locus_sensors::MeasurementModel;
use locus_sensors::rfid::{
    AntennaMount, Gen2Link, Phase, RadialSpeed, SlotTimes, observability_matrix, observability_rank, unwrap_pair,
};
use locus_worlds::{Pose, wrap_angle};
use nalgebra::{DVector, Matrix2};
use rand::RngExt;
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
#[derive(Clone, Debug, PartialEq)]
pub enum ReaderMode {
    /// The thesis's idealisation (7.3): every tag in range read at every encoder sample, its
    /// radial speed with Gaussian noise of this standard deviation, m/s.
    Ideal {
        /// Standard deviation of each radial speed, m/s (thesis: 0.05).
        sigma_mps: f64,
    },
    /// An EPC Gen2 reader measuring phases in inventory rounds.
    Gen2(Gen2Config),
}

/// An EPC Gen2 reader.
#[derive(Clone, Debug, PartialEq)]
pub struct Gen2Config {
    /// The air link (sets the slot lengths).
    pub link: Gen2Link,
    /// Wavelength of each hop channel, m, visited in turn (ETSI: 4 channels near 0.346 m).
    pub wavelengths_m: Vec<f64>,
    /// Time on each channel before hopping, s.
    pub hop_dwell_s: f64,
    /// Phase noise, rad (0.1 at good SNR).
    pub phase_sigma_rad: f64,
    /// Phase resolution, rad (Impinj: 2 pi / 4096).
    pub phase_resolution_rad: f64,
    /// Two reads of a tag at least this far apart form a radial-speed pair, s: the phase
    /// noise of a pair is `sqrt(2) sigma lambda / (4 pi dt)`, so close reads are useless, and
    /// reads more than `lambda / 4` of motion apart cannot be unwrapped.
    pub pair_interval_s: f64,
    /// Initial `Q_fp` of the Q-algorithm (0..15).
    pub q_initial: f64,
    /// Its step `C` (0.1..0.5): `Q_fp` grows by it at a collision, shrinks at an empty slot.
    pub q_step: f64,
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
        match &self.mode {
            ReaderMode::Ideal { sigma_mps } if !(sigma_mps.is_finite() && *sigma_mps > 0.0) => {
                bad("mode.sigma_mps", format!("must be finite and > 0, got {sigma_mps}"))
            }
            ReaderMode::Ideal { .. } => Ok(()),
            ReaderMode::Gen2(g) => {
                if let Err(e) = g.link.validate() {
                    return bad(&format!("mode.link.{}", e.field), e.message);
                }
                if g.wavelengths_m.is_empty() {
                    return bad("mode.wavelengths_m", "must list at least one channel".into());
                }
                for (k, l) in g.wavelengths_m.iter().enumerate() {
                    if !(l.is_finite() && *l > 0.0) {
                        return bad(&format!("mode.wavelengths_m[{k}]"), format!("must be finite and > 0, got {l}"));
                    }
                }
                let pos = |f: &str, v: f64| {
                    if v.is_finite() && v > 0.0 { Ok(()) } else { bad(f, format!("must be finite and > 0, got {v}")) }
                };
                pos("mode.hop_dwell_s", g.hop_dwell_s)?;
                pos("mode.pair_interval_s", g.pair_interval_s)?;
                if !(g.phase_sigma_rad.is_finite() && g.phase_sigma_rad >= 0.0) {
                    return bad("mode.phase_sigma_rad", format!("must be finite and >= 0, got {}", g.phase_sigma_rad));
                }
                if !(g.phase_resolution_rad.is_finite() && g.phase_resolution_rad >= 0.0) {
                    return bad(
                        "mode.phase_resolution_rad",
                        format!("must be finite and >= 0, got {}", g.phase_resolution_rad),
                    );
                }
                if !(0.0..=15.0).contains(&g.q_initial) {
                    return bad("mode.q_initial", format!("must be in [0, 15], got {}", g.q_initial));
                }
                if !(g.q_step > 0.0 && g.q_step <= 1.0) {
                    return bad("mode.q_step", format!("must be in (0, 1], got {}", g.q_step));
                }
                Ok(())
            }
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
    /// Gen2: inventory rounds, and their slots by outcome.
    pub rounds: u64,
    /// See `rounds`.
    pub slots_success: u64,
    /// See `rounds`.
    pub slots_empty: u64,
    /// See `rounds`.
    pub slots_collision: u64,
    /// Gen2: radial-speed pairs formed and fused.
    pub pairs: u64,
    /// Gen2: pairs dropped because the encoders said the tag may have moved more than a
    /// quarter wavelength between the reads.
    pub pairs_dropped: u64,
    /// Gen2: pairs fused although the range really changed by more than a quarter wavelength
    /// (unwrapped onto the wrong branch; the simulator knows, the reader does not).
    pub pairs_wrong: u64,
    /// Gen2: reads that found the previous read of their tag on another channel.
    pub hop_breaks: u64,
}

/// A read waiting for its pair.
#[derive(Clone, Copy, Debug)]
struct Anchor {
    time: SimTime,
    phase_rad: f64,
    channel: usize,
    /// True antenna–tag distance (only to tell wrong unwrapping apart in the statistics).
    true_d_m: f64,
}

/// What a Gen2 reader keeps between reads.
struct Gen2State {
    cfg: Gen2Config,
    slots: SlotTimes,
    q_fp: f64,
    started: bool,
    /// Per tag: the tag's phase offset `delta_i`, rad.
    tag_offsets: Vec<f64>,
    /// Per channel: the reader's hardware offset, rad.
    channel_offsets: Vec<f64>,
    anchors: Vec<Option<Anchor>>,
    /// Radial speeds since the last encoder sample: (tag, m/s, variance).
    pending: Vec<(usize, f64, f64)>,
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
    gen2: Option<Gen2State>,
}

/// Every robot's reader.
pub(crate) struct RfidProcess {
    /// Aligned with the robots (`None`: no reader).
    readers: Vec<Option<Box<ReaderState>>>,
    physics_tick_ns: u64,
}

/// The private events of Gen2 readers.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Event {
    robot: usize,
    step: Step,
}

/// The steps of an inventory.
#[derive(Clone, Copy, Debug)]
enum Step {
    /// A round begins with a Query.
    RoundStart,
    /// The EPC of this tag has just been received.
    Read(u32),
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
            let gen2 = match &rc.mode {
                ReaderMode::Ideal { .. } => None,
                ReaderMode::Gen2(g) => {
                    // The offsets are what makes a single phase useless; they are drawn per run
                    // (unknown to the robot) from a stream of their own.
                    let mut off = stream_for(cfg.seed, cfg.run, r.entity, "rfid_offsets");
                    let tau = 2.0 * std::f64::consts::PI;
                    let tag_offsets = (0..n).map(|_| off.random::<f64>() * tau).collect();
                    let channel_offsets = g.wavelengths_m.iter().map(|_| off.random::<f64>() * tau).collect();
                    Some(Gen2State {
                        cfg: g.clone(),
                        slots: g.link.slot_times(),
                        q_fp: g.q_initial,
                        started: false,
                        tag_offsets,
                        channel_offsets,
                        anchors: vec![None; n],
                        pending: Vec::new(),
                    })
                }
            };
            readers.push(Some(Box::new(ReaderState {
                cfg: rc.clone(),
                rng: stream_for(cfg.seed, cfg.run, r.entity, "rfid"),
                last_truth: r.config.start,
                last_time: SimTime::ZERO,
                stats: ReaderStats { reads: vec![0; n], in_range_s: vec![0.0; n], ..Default::default() },
                read: Vec::new(),
                gen2,
            })));
        }
        Ok(Some(Self { readers, physics_tick_ns: cfg.physics_tick_ns.max(1) }))
    }

    /// Every robot's reader statistics so far (`None` for robots without a reader).
    pub fn report(&self) -> Vec<Option<ReaderStats>> {
        self.readers.iter().map(|r| r.as_ref().map(|r| r.stats.clone())).collect()
    }
}

/// The true pose of robot `i` now: the last physics pose advanced along the commanded arc
/// for the time since that physics step (reads fall between physics ticks, and two reads of
/// one tick must not see one position).
fn truth_now(ctx: &Context<'_, Event>, i: usize, tick_ns: u64) -> Pose {
    let since_ns = ctx.now.0 % tick_ns;
    let pose = ctx.poses[i];
    if since_ns == 0 {
        return pose;
    }
    let r = &ctx.robots[i];
    let input = OdometryInput::Velocity {
        v_mps: r.command.v_mps,
        omega_radps: r.command.omega_radps,
        dt_s: since_ns as f64 / 1e9,
    };
    r.body.propagate(&pose, &input)
}

impl RfidProcess {
    /// A Gen2 round of robot `i` begins: every tag in range picks a slot of `2^Q`; the lone
    /// answers are scheduled as reads at the end of their slots, the next round after the last.
    fn round_start(&mut self, i: usize, ctx: &mut Context<'_, Event>) {
        let tick = self.physics_tick_ns;
        let Some(st) = self.readers[i].as_deref_mut() else { return };
        let truth = truth_now(ctx, i, tick);
        let antenna = st.cfg.mount.position(&truth);
        let Some(g) = st.gen2.as_mut() else { return };
        // The Q-algorithm of Gen2 adjusts Q with QueryAdjust inside a round; here the Q_fp it
        // tracks slot by slot takes effect at the next round (a simplification of the timing
        // only: the number of slots per read converges the same way).
        let q = g.q_fp.round().clamp(0.0, 15.0) as u32;
        let n_slots = 1u64 << q;
        let mut answers: Vec<(u64, u32)> = Vec::new();
        for (k, t) in st.cfg.tags.iter().enumerate() {
            if st.cfg.reads(antenna, truth.theta_rad, *t) {
                answers.push((st.rng.random_range(0..n_slots), k as u32));
            }
        }
        answers.sort_unstable();
        let slots = g.slots;
        let step = g.cfg.q_step;
        let mut t_s = slots.query_extra_s;
        let mut next_slot = 0u64;
        let mut k = 0;
        st.stats.rounds += 1;
        while k < answers.len() {
            let slot = answers[k].0;
            let mut end = k + 1;
            while end < answers.len() && answers[end].0 == slot {
                end += 1;
            }
            let gap = slot - next_slot;
            t_s += gap as f64 * slots.empty_s;
            g.q_fp = (g.q_fp - step * gap as f64).max(0.0);
            st.stats.slots_empty += gap;
            if end - k == 1 {
                t_s += slots.success_s;
                st.stats.slots_success += 1;
                ctx.schedule(
                    ctx.now.plus_nanos((t_s * 1e9).round() as u64),
                    Event { robot: i, step: Step::Read(answers[k].1) },
                );
            } else {
                t_s += slots.collision_s;
                g.q_fp = (g.q_fp + step).min(15.0);
                st.stats.slots_collision += 1;
            }
            next_slot = slot + 1;
            k = end;
        }
        let gap = n_slots - next_slot;
        t_s += gap as f64 * slots.empty_s;
        g.q_fp = (g.q_fp - step * gap as f64).max(0.0);
        st.stats.slots_empty += gap;
        ctx.schedule(
            ctx.now.plus_nanos(((t_s * 1e9).round() as u64).max(1)),
            Event { robot: i, step: Step::RoundStart },
        );
    }

    /// Tag `tag` answered robot `i`'s reader: its phase now, paired with its last read.
    fn read(&mut self, i: usize, tag: usize, ctx: &mut Context<'_, Event>) {
        let tick = self.physics_tick_ns;
        let truth = truth_now(ctx, i, tick);
        let encoder = ctx.robots[i].last_encoder_reading();
        // A reading covers one encoder period (wheel displacements carry no interval).
        let period_s = ctx.robots[i].odometry_period_ns as f64 / 1e9;
        let body = ctx.robots[i].body.clone();
        let Some(st) = self.readers[i].as_deref_mut() else { return };
        let antenna = st.cfg.mount.position(&truth);
        let t = st.cfg.tags[tag];
        let d = (t[0] - antenna[0]).hypot(t[1] - antenna[1]);
        let mount_r = st.cfg.mount.x_m.hypot(st.cfg.mount.y_m);
        let Some(g) = st.gen2.as_mut() else { return };
        let now_s = ctx.now.as_secs_f64();
        let channel = ((now_s / g.cfg.hop_dwell_s).floor() as usize) % g.cfg.wavelengths_m.len();
        let lambda = g.cfg.wavelengths_m[channel];
        let phase = Phase {
            wavelength_m: lambda,
            sigma_rad: g.cfg.phase_sigma_rad,
            resolution_rad: g.cfg.phase_resolution_rad,
        };
        let noise: f64 = StandardNormal.sample(&mut st.rng);
        let reported =
            phase.reported_rad(d, g.tag_offsets[tag] + g.channel_offsets[channel], g.cfg.phase_sigma_rad * noise);
        st.stats.reads[tag] += 1;
        let range_m = st.cfg.range_max_m;
        ctx.emit(i, EventKind::TagRead { tag, tag_position: t, antenna_position: antenna, range_m });
        let here = Anchor { time: ctx.now, phase_rad: reported, channel, true_d_m: d };
        let Some(a) = g.anchors[tag] else {
            g.anchors[tag] = Some(here);
            return;
        };
        if a.channel != channel {
            // Another channel has another hardware offset and wavelength: start again.
            st.stats.hop_breaks += 1;
            g.anchors[tag] = Some(here);
            return;
        }
        let dt_s = (ctx.now.0 - a.time.0) as f64 / 1e9;
        if dt_s < g.cfg.pair_interval_s {
            return;
        }
        g.anchors[tag] = Some(here);
        // What the encoders say the antenna may have moved along any direction.
        let bound_m = match encoder {
            Some(e) => {
                let (v, w) = velocities(&body, &e, period_s);
                (v.abs() + w.abs() * mount_r) * dt_s
            }
            None => f64::INFINITY,
        };
        if bound_m >= lambda / 4.0 {
            st.stats.pairs_dropped += 1;
            return;
        }
        let Some(speed) = unwrap_pair(a.phase_rad, reported, dt_s, lambda) else { return };
        if (d - a.true_d_m).abs() >= lambda / 4.0 {
            st.stats.pairs_wrong += 1;
        }
        st.stats.pairs += 1;
        g.pending.push((tag, speed, phase.radial_speed_sigma_mps(dt_s).powi(2)));
    }
}

impl Process for RfidProcess {
    type Event = Event;

    fn on_encoder_sample(&mut self, pass: &mut EncoderPass<'_>) -> Result<(), EngineError> {
        pass.for_each(&mut self.readers, |r, st, s| {
            let dt_s = (s.now.0.saturating_sub(st.last_time.0)) as f64 / 1e9;
            let from = std::mem::replace(&mut st.last_truth, s.truth);
            st.last_time = s.now;
            // Cleared first: the after-pass reports this sample's reads from it.
            st.read.clear();
            if dt_s <= 0.0 {
                return Ok(());
            }
            let truth_input = r.body.true_input(&from, &s.truth, dt_s);
            let (v_true, w_true) = velocities(&r.body, &truth_input, dt_s);
            let (v_enc, w_enc) = velocities(&r.body, &s.reading, dt_s);
            let antenna = st.cfg.mount.position(&s.truth);
            for (i, t) in st.cfg.tags.iter().enumerate() {
                if st.cfg.reads(antenna, s.truth.theta_rad, *t) {
                    st.read.push(i);
                    st.stats.in_range_s[i] += dt_s;
                }
            }
            // The radial speeds to fuse now and their variances: the ideal reader's of every
            // tag in range, or the Gen2 pairs completed since the last sample.
            let (tags, variances, z): (Vec<usize>, Vec<f64>, Option<Vec<f64>>) = match &mut st.gen2 {
                None => {
                    let ReaderMode::Ideal { sigma_mps } = st.cfg.mode else { return Ok(()) };
                    (st.read.clone(), vec![sigma_mps * sigma_mps; st.read.len()], None)
                }
                Some(g) => {
                    let p = std::mem::take(&mut g.pending);
                    (
                        p.iter().map(|x| x.0).collect(),
                        p.iter().map(|x| x.2).collect(),
                        Some(p.iter().map(|x| x.1).collect()),
                    )
                }
            };
            if tags.is_empty() {
                st.stats.empty += 1;
                return Ok(());
            }
            let truth_model = RadialSpeed {
                tags: tags.iter().map(|&i| st.cfg.tags[i]).collect(),
                mount: st.cfg.mount,
                v_mps: v_true,
                omega_radps: w_true,
                variances_m2ps2: variances,
                input_noise: None,
            };
            let state = s.truth.to_vector();
            if let Some(threshold) = st.cfg.rank_threshold {
                let rank = observability_rank(&observability_matrix(&truth_model, &state), threshold);
                st.stats.rank_counts[rank.min(3)] += 1;
            }
            let z = match z {
                Some(z) => DVector::from_vec(z),
                None => {
                    let clean = truth_model.predict(&state);
                    let mut z = DVector::zeros(clean.len());
                    for (k, h) in clean.iter().enumerate() {
                        let n: f64 = StandardNormal.sample(&mut st.rng);
                        z[k] = h + truth_model.variances_m2ps2[k].sqrt() * n;
                    }
                    for &i in &tags {
                        st.stats.reads[i] += 1;
                    }
                    z
                }
            };
            st.stats.fusions += 1;
            let input_noise = st
                .cfg
                .input_noise_in_r
                .then(|| (r.estimators[0].pose().to_vector(), velocity_covariance(&r.body, &s.reading, dt_s)));
            // The filters predict with the encoders' motion, as (7.8) takes v from (7.4).
            let model = RadialSpeed { v_mps: v_enc, omega_radps: w_enc, input_noise, ..truth_model };
            r.fuse(s.truth, s.now, &model, &z, false)?;
            Ok(())
        })
    }

    /// Reports the ideal readers' reads of this sample (made in the parallel pass, reported in
    /// robot order), and starts the inventory of every Gen2 reader at its robot's first
    /// encoder sample.
    fn after_encoder_sample(&mut self, ctx: &mut Context<'_, Event>) -> Result<(), EngineError> {
        for (i, st) in self.readers.iter_mut().enumerate() {
            let Some(st) = st.as_deref_mut() else { continue };
            // Only robots sampled now read; the Gen2 reader reports its reads as they happen.
            if st.gen2.is_some() || st.last_time != ctx.now {
                continue;
            }
            let antenna = st.cfg.mount.position(&st.last_truth);
            for &tag in &st.read {
                let kind = EventKind::TagRead {
                    tag,
                    tag_position: st.cfg.tags[tag],
                    antenna_position: antenna,
                    range_m: st.cfg.range_max_m,
                };
                ctx.emit(i, kind);
            }
        }
        for i in 0..self.readers.len() {
            let Some(g) = self.readers[i].as_deref_mut().and_then(|st| st.gen2.as_mut()) else { continue };
            if !std::mem::replace(&mut g.started, true) {
                self.round_start(i, ctx);
            }
        }
        Ok(())
    }

    fn handle(&mut self, event: Event, ctx: &mut Context<'_, Event>) -> Result<(), EngineError> {
        match event.step {
            Step::RoundStart => self.round_start(event.robot, ctx),
            Step::Read(tag) => self.read(event.robot, tag as usize, ctx),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reader(range_max_m: Option<f64>, beam: Option<Beam>) -> ReaderConfig {
        ReaderConfig {
            tags: Arc::new(vec![]),
            mount: AntennaMount::default(),
            range_max_m,
            beam,
            mode: ReaderMode::Ideal { sigma_mps: 0.05 },
            rank_threshold: None,
            input_noise_in_r: false,
        }
    }

    #[test]
    fn range_and_beam_decide_what_is_read() {
        let r = reader(Some(5.0), None);
        assert!(r.reads([0.0, 0.0], 0.0, [4.9, 0.0]));
        assert!(!r.reads([0.0, 0.0], 0.0, [5.1, 0.0]));
        // A 60 degree beam looking forward: a tag 20 degrees off is read, one behind is not.
        let b = reader(None, Some(Beam { boresight_rad: 0.0, half_width_rad: std::f64::consts::FRAC_PI_6 }));
        let at = |deg: f64| [10.0 * deg.to_radians().cos(), 10.0 * deg.to_radians().sin()];
        assert!(b.reads([0.0, 0.0], 0.0, at(20.0)));
        assert!(!b.reads([0.0, 0.0], 0.0, at(40.0)));
        assert!(!b.reads([0.0, 0.0], 0.0, at(180.0)));
        // The beam turns with the robot.
        assert!(b.reads([0.0, 0.0], std::f64::consts::PI, at(180.0)));
        assert!(reader(Some(0.0), None).validate().is_err());
    }

    #[test]
    fn unicycle_velocity_covariance_follows_the_wheels() {
        let body = Body::Unicycle(locus_robots::kinematics::Unicycle {
            wheel_radius_left_m: 0.1,
            wheel_radius_right_m: 0.1,
            track_width_m: 0.5,
            k_left_sqrt_m: 0.01,
            k_right_sqrt_m: 0.01,
            encoder_ticks_per_rev: None,
            max_angular_rate_radps: locus_robots::kinematics::Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
            max_angular_accel_radps2: locus_robots::kinematics::Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
        });
        let input = OdometryInput::Wheels { left_m: 0.01, right_m: 0.01 };
        let c = velocity_covariance(&body, &input, 0.01);
        // Var(L) = Var(R) = k^2 |d| = 1e-6 m^2; v = (L + R) / (2 dt): 0.5 * 1e-6 / 1e-4.
        assert!((c[(0, 0)] - 0.5e-6 / 1e-4).abs() < 1e-12, "{c}");
        assert!(c[(0, 1)].abs() < 1e-15);
        let (v, w) = velocities(&body, &input, 0.01);
        assert!((v - 1.0).abs() < 1e-12 && w.abs() < 1e-12);
    }
}
