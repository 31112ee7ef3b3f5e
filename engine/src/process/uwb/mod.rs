//! UWB two-way ranging as real frames on a shared radio medium (thesis ch. 6).
//!
//! Each robot with a tag evaluates its trigger at every encoder sample
//! ([`locus_robots::triggers`]); a request opens a *ranging round*: one two-way ranging
//! exchange with each anchor the tag believes in range (from its own estimate), in turn. The
//! exchanges are the state machine of [`exchange`], their frames live on the [`medium`]; when
//! every anchor was asked, the ranges that arrived are fused in one update
//! ([`RangeToPoints`], the model the filters predict with) after the estimators were brought
//! to that instant.

pub mod exchange;
pub mod medium;

pub use medium::{Access, Device, Frame, Loss, Medium, RadioConfig, RadioReport, TagStats};

use super::{Context, EncoderPass, Process, RobotSetup};
use crate::faults::{FAULT_ENTITY_BASE, FaultKind, FaultPlan};
use crate::rng::{ChaCha8Rng, stream_for};
use crate::sim::config::{EngineError, SimConfig};
use crate::sim::robot::RobotCore;
use crate::telemetry::{EventKind, EventMask};
use crate::time::SimTime;
use locus_robots::triggers::{Trigger, TriggerSpec};
use locus_sensors::RangeToPoints;
use locus_sensors::uwb::Exchange;
use nalgebra::DVector;
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use std::sync::Arc;

/// A robot's UWB tag.
#[derive(Clone, Debug, PartialEq)]
pub struct TagConfig {
    /// When to ask for a ranging round (evaluated at every encoder sample, on the first
    /// estimator).
    pub trigger: TriggerSpec,
}

/// Random-stream entity ids of anchors, far above any robot index.
const ANCHOR_ENTITY_BASE: u64 = 1 << 48;

/// The radio's private events: a step of robot `robot`'s round.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Event {
    pub robot: usize,
    pub step: Step,
}

/// The steps of a ranging round.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Step {
    /// The round begins.
    RoundStart,
    /// The tag (re)tries to start its next exchange (TDMA slot, CSMA backoff).
    ExchangeStart,
    /// A CSMA channel assessment ends.
    CcaEnd,
    /// The frames of the exchange end.
    PollEnd,
    ResponseEnd,
    FinalEnd,
    /// The exchange is over (answered, lost or timed out).
    ExchangeDone,
}

/// A tag's state in a run.
pub(crate) struct TagState {
    trigger: Trigger,
    /// Its slot in TDMA (the order of robots carrying tags).
    slot: u32,
    /// A round starts a random `0..round_jitter_ns` after the encoder sample that asked for it,
    /// drawn anew for every round: robots' clocks are not synchronised and drift apart, so two
    /// tags whose rounds collided once do not collide again in lockstep at every retry.
    round_jitter_ns: u64,
    /// Crystal offset, ppm.
    clock_ppm: f64,
    /// Range noise, backoffs.
    rng: ChaCha8Rng,
    /// Set by the trigger during the (parallel) encoder pass; a round is opened after it.
    requested: bool,
    round: Option<exchange::Round>,
    stats: TagStats,
    /// Rounds in a row that delivered no range, and the time before which the tag does not
    /// ask again (the retry backoff of [`RadioConfig::retry_backoff_ns`]).
    failures: u32,
    quiet_until: SimTime,
}

struct AnchorState {
    clock_ppm: f64,
    /// The tag whose exchange it is serving (it ignores other polls meanwhile).
    engaged: Option<usize>,
}

/// The anchors, the medium and the exchange timing.
struct RadioState {
    cfg: Arc<RadioConfig>,
    exchange: Exchange,
    medium: Medium,
    anchors: Vec<AnchorState>,
    frames: u64,
}

/// The faults the radio applies: outages, NLOS bursts, interference ([`crate::faults`]).
pub(crate) struct RadioFaults {
    plan: Arc<FaultPlan>,
    /// Per fault: its own stream (interference losses, NLOS noise), for the kinds that draw.
    rngs: Vec<Option<ChaCha8Rng>>,
}

impl RadioFaults {
    fn build(cfg: &SimConfig) -> Self {
        let plan = cfg.faults.clone();
        let rngs = (plan.faults.iter().enumerate())
            .map(|(k, f)| match f.kind {
                FaultKind::RadioInterference { .. } | FaultKind::NlosBurst { .. } => {
                    Some(stream_for(cfg.seed, cfg.run, FAULT_ENTITY_BASE + k as u64, f.kind.name()))
                }
                _ => None,
            })
            .collect();
        Self { plan, rngs }
    }

    /// Whether a fault takes a frame of `robot`'s exchange now: `to_anchor` is the anchor of
    /// a poll or a final (which an anchor in an outage does not hear); every frame may fall to
    /// interference. The fault that took it counts it on the robot.
    pub(crate) fn drops(&mut self, robot: &mut RobotCore, t: SimTime, to_anchor: Option<usize>) -> bool {
        for (k, f) in self.plan.faults.iter().enumerate() {
            if !f.hits(robot.index, t) {
                continue;
            }
            let dropped = match &f.kind {
                FaultKind::AnchorOutage { anchors } => to_anchor.is_some_and(|a| anchors.contains(&a)),
                FaultKind::RadioInterference { loss_probability } => match &mut self.rngs[k] {
                    Some(rng) => rng.random::<f64>() < *loss_probability,
                    None => false,
                },
                _ => false,
            };
            if dropped {
                robot.fault_effects[k] += 1;
                return true;
            }
        }
        false
    }

    /// A range to `anchor` measured now, with the bias and noise of an NLOS burst on it.
    pub(crate) fn bias(&mut self, robot: &mut RobotCore, t: SimTime, anchor: usize, range_m: f64) -> f64 {
        for (k, f) in self.plan.faults.iter().enumerate() {
            if let FaultKind::NlosBurst { anchors, bias_m, sigma_m } = &f.kind
                && f.hits(robot.index, t)
                && anchors.contains(&anchor)
                && let Some(rng) = &mut self.rngs[k]
            {
                robot.fault_effects[k] += 1;
                let n: f64 = StandardNormal.sample(rng);
                return range_m + bias_m + sigma_m * n;
            }
        }
        range_m
    }

    /// Told filters: whether `anchor` is in an outage for `robot` now (it is not asked).
    fn told_out(&self, robot: usize, t: SimTime, anchor: usize) -> bool {
        self.plan.told
            && self.plan.faults.iter().any(|f| {
                matches!(&f.kind, FaultKind::AnchorOutage { anchors } if anchors.contains(&anchor)) && f.hits(robot, t)
            })
    }

    /// Told filters: the variance a range to `anchor` is fused with now.
    fn told_variance_m2(&self, robot: usize, t: SimTime, anchor: usize, nu_m2: f64) -> f64 {
        if !self.plan.told {
            return nu_m2;
        }
        for f in &self.plan.faults {
            if let FaultKind::NlosBurst { anchors, bias_m, sigma_m } = &f.kind
                && anchors.contains(&anchor)
                && f.hits(robot, t)
            {
                return nu_m2 + bias_m * bias_m + sigma_m * sigma_m;
            }
        }
        nu_m2
    }
}

/// The UWB system of a simulation: radio and every tag.
pub(crate) struct UwbProcess {
    radio: RadioState,
    faults: RadioFaults,
    /// Aligned with the robots (`None`: no tag).
    tags: Vec<Option<Box<TagState>>>,
}

impl UwbProcess {
    /// The radio of `cfg` and the tags of `robots`; `None` without a radio system (then no
    /// robot may carry a tag).
    pub fn build(cfg: &SimConfig, robots: &[RobotSetup<'_>]) -> Result<Option<Self>, EngineError> {
        let Some(rc) = &cfg.radio else {
            if let Some(r) = robots.iter().find(|r| r.config.sensors.tag.is_some()) {
                return Err(EngineError::Radio {
                    field: "anchors".into(),
                    message: format!(
                        "robot '{}' carries a UWB tag but the simulation has no radio system",
                        r.config.name
                    ),
                });
            }
            return Ok(None);
        };
        let exchange = rc.exchange().map_err(|e| EngineError::Radio { field: e.field, message: e.message })?;
        let anchors = (0..rc.anchors.len())
            .map(|a| {
                let mut rng = stream_for(cfg.seed, cfg.run, ANCHOR_ENTITY_BASE + a as u64, "uwb_clock");
                AnchorState { clock_ppm: rc.errors.draw_clock_offset_ppm(&mut rng), engaged: None }
            })
            .collect();
        let mut tags = Vec::with_capacity(robots.len());
        let mut slots = 0u32;
        for r in robots {
            let Some(tc) = &r.config.sensors.tag else {
                tags.push(None);
                continue;
            };
            let index = r.index;
            tc.trigger.validate().map_err(|e| EngineError::Config {
                field: format!("robots[{index}].tag.trigger.{}", e.field),
                message: e.message,
            })?;
            // The trigger and the choice of anchors read the first estimator.
            if r.config.estimators.is_empty() {
                return Err(EngineError::Config {
                    field: format!("robots[{index}].estimators"),
                    message: "a robot with a UWB tag needs at least one estimator (its trigger and ranging \
                              rounds use the first)"
                        .into(),
                });
            }
            let mut rng = stream_for(cfg.seed, cfg.run, r.entity, "uwb");
            let clock_ppm = rc.errors.draw_clock_offset_ppm(&mut rng);
            // Periodic schedules of different robots are not aligned either.
            let schedule_phase: f64 = rng.random();
            slots += 1;
            tags.push(Some(Box::new(TagState {
                trigger: Trigger::with_phase(tc.trigger, schedule_phase),
                slot: slots - 1,
                round_jitter_ns: r.config.odometry_period_ns,
                clock_ppm,
                rng,
                requested: false,
                round: None,
                stats: TagStats::default(),
                failures: 0,
                quiet_until: SimTime::ZERO,
            })));
        }
        let radio = RadioState { cfg: rc.clone(), exchange, medium: Medium::default(), anchors, frames: 0 };
        Ok(Some(Self { radio, faults: RadioFaults::build(cfg), tags }))
    }

    /// The radio statistics so far.
    pub fn report(&self, now: SimTime) -> RadioReport {
        RadioReport {
            config: self.radio.cfg.clone(),
            tags: self.tags.iter().map(|t| t.as_ref().map(|t| t.stats.clone())).collect(),
            busy_ns: self.radio.medium.busy_ns(now.0),
            frames: self.radio.frames,
        }
    }

    /// Every anchor of the round was asked: fuse the ranges that arrived. The estimators are
    /// first brought to this instant with an encoder sample (as a tag timestamps its ranges
    /// and the filter propagates to them), so the ranges are compared with the estimate of
    /// the same time.
    fn finish_round(&mut self, robot: usize, ctx: &mut Context<'_, Event>) -> Result<(), EngineError> {
        let t = ctx.now;
        let cfg = self.radio.cfg.clone();
        let Some(tag) = self.tags[robot].as_deref_mut() else { return Ok(()) };
        let Some(round) = tag.round.take() else { return Ok(()) };
        if let Some(base_ns) = cfg.retry_backoff_ns {
            // Binary exponential backoff after rounds that got nothing: without it, a
            // covariance trigger asks again at every encoder sample while the channel is
            // congested, and the retries congest it further (uwb_fleet).
            if round.ranges.is_empty() {
                tag.failures = (tag.failures + 1).min(10);
                let window = base_ns.saturating_mul(1u64 << tag.failures);
                tag.quiet_until = t.plus_nanos(tag.rng.random_range(0..window.max(1)));
            } else {
                tag.failures = 0;
            }
        }
        let truth = ctx.poses[robot];
        let done = |ranges: usize, before: Vec<crate::EstimateSample>| EventKind::RangingDone {
            requested: round.requested,
            asked: round.targets.len(),
            ranges,
            truth,
            before,
        };
        if round.ranges.is_empty() {
            ctx.emit(robot, done(0, Vec::new()));
            return Ok(());
        }
        let faults = &self.faults;
        let model = RangeToPoints {
            points: round.ranges.iter().map(|(a, _)| cfg.anchors[*a]).collect(),
            variances_m2: (round.ranges.iter())
                .map(|(a, _)| faults.told_variance_m2(robot, t, *a, cfg.errors.variance_m2))
                .collect(),
        };
        let z = DVector::from_iterator(round.ranges.len(), round.ranges.iter().map(|(_, d)| *d));
        let before = ctx.fuse(robot, &model, &z, EventMask::RANGING_DONE)?;
        tag.stats.rounds_with_ranges += 1;
        ctx.emit(robot, done(round.ranges.len(), before.unwrap_or_default()));
        Ok(())
    }
}

impl Process for UwbProcess {
    type Event = Event;

    /// Each tag's trigger decides on the first estimator and this sample's reading.
    fn on_encoder_sample(&mut self, pass: &mut EncoderPass<'_>) -> Result<(), EngineError> {
        pass.for_each(&mut self.tags, |r, tag, s| {
            let (pose0, cov0) = (r.estimators[0].pose(), r.estimators[0].covariance());
            let decision = tag.trigger.decide(s.now.0, &r.body, &pose0, &cov0, &s.reading);
            // A request while a round is still running is dropped: that round's ranges are
            // the measurement the trigger asks for.
            if decision.request && tag.round.is_none() && s.now >= tag.quiet_until {
                tag.requested = true;
            }
            Ok(())
        })
    }

    /// Opens a round for every tag whose trigger asked at this encoder sample.
    fn after_encoder_sample(&mut self, ctx: &mut Context<'_, Event>) -> Result<(), EngineError> {
        let t = ctx.now;
        let cfg = &self.radio.cfg;
        for (i, tag) in self.tags.iter_mut().enumerate() {
            let Some(tag) = tag.as_deref_mut() else { continue };
            if !std::mem::take(&mut tag.requested) {
                continue;
            }
            // The tag asks the anchors it believes in range (from its own estimate), one at a time.
            let est = ctx.robots[i].estimators[0].pose().position();
            let faults = &self.faults;
            let targets: Vec<usize> = (0..cfg.anchors.len())
                .filter(|&a| medium::dist(cfg.anchors[a], est) <= cfg.range_max_m && !faults.told_out(i, t, a))
                .collect();
            tag.stats.rounds += 1;
            tag.round = Some(exchange::Round::new(t, targets));
            ctx.emit(i, EventKind::RangingRequested);
            // TDMA slots are laid out by the infrastructure; the other schemes start when the
            // tag's own (unsynchronised) clock gets to it.
            let delay = match cfg.access {
                Access::Tdma { .. } => 0,
                Access::Aloha | Access::Csma { .. } => tag.rng.random_range(0..tag.round_jitter_ns),
            };
            ctx.schedule(t.plus_nanos(delay), Event { robot: i, step: Step::RoundStart });
        }
        Ok(())
    }

    fn handle(&mut self, event: Event, ctx: &mut Context<'_, Event>) -> Result<(), EngineError> {
        let robot = event.robot;
        match event.step {
            Step::RoundStart | Step::ExchangeStart => self.begin_exchange(robot, ctx)?,
            Step::CcaEnd => self.cca_end(robot, ctx),
            Step::PollEnd => self.poll_end(robot, ctx),
            Step::ResponseEnd => self.response_end(robot, ctx),
            Step::FinalEnd => self.final_end(robot, ctx),
            Step::ExchangeDone => self.exchange_done(robot, ctx)?,
        }
        Ok(())
    }
}
