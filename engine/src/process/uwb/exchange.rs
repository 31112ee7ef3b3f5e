//! The two-way ranging exchanges of a round, frame by frame: channel access (ALOHA, CSMA
//! assessments and backoffs, TDMA slots), the poll, the anchor's response after its reply
//! delay, the DS-TWR final, and the range the completed exchange measures.

use super::medium::{self, Access, Device, Frame, Loss, TagStats};
use super::{Event, RadioState, Step, UwbProcess};
use crate::process::Context;
use crate::rng::ChaCha8Rng;
use crate::sim::config::EngineError;
use crate::telemetry::EventKind;
use crate::time::SimTime;
use locus_sensors::uwb::TwrScheme;
use locus_worlds::World;
use rand::RngExt;

/// A ranging round: one exchange with each anchor believed in range, in turn.
pub(crate) struct Round {
    pub requested: SimTime,
    pub targets: Vec<usize>,
    next: usize,
    /// `(anchor, range)` of the exchanges that produced one.
    pub ranges: Vec<(usize, f64)>,
    /// CSMA: busy channels met by the current exchange, and its backoff exponent.
    busy_count: u32,
    backoff_exp: u32,
    flight: Option<InFlight>,
}

impl Round {
    /// A round requested at `t` asking `targets` in turn.
    pub fn new(t: SimTime, targets: Vec<usize>) -> Self {
        Self { requested: t, targets, next: 0, ranges: Vec::new(), busy_count: 0, backoff_exp: 0, flight: None }
    }
}

/// The frames of the exchange in progress.
struct InFlight {
    anchor: usize,
    poll: Frame,
    response: Option<Frame>,
    last: Option<Frame>,
}

fn at(robot: usize, step: Step) -> Event {
    Event { robot, step }
}

impl RadioState {
    /// Forgets frames no later check can see: the overlap check at a frame's end looks back one
    /// airtime (handled by the medium), a CSMA assessment ending at or after `t_ns` looks back
    /// `cca_ns` further, which may be longer than any frame.
    fn prune(&mut self, t_ns: u64) {
        let lookback_ns = match self.cfg.access {
            Access::Csma { cca_ns, .. } => cca_ns,
            Access::Aloha | Access::Tdma { .. } => 0,
        };
        self.medium.prune(t_ns.saturating_sub(lookback_ns));
    }

    /// A tag puts `frame` on the channel: the medium holds it, and its airtime counts on the
    /// tag's transmitter.
    fn tag_sends(&mut self, stats: &mut TagStats, frame: Frame) {
        self.medium.transmit(frame);
        self.frames += 1;
        stats.frames_sent += 1;
        stats.tx_ns += frame.end_ns - frame.start_ns;
    }

    /// The range a completed exchange with anchor `a` measures for a tag at `pos`: the
    /// radio's error model (noise, clock drift of the scheme, NLOS bias when a solid blocks
    /// the ray).
    fn measure_range(&self, world: &World, a: usize, pos: [f64; 2], tag_ppm: f64, rng: &mut ChaCha8Rng) -> f64 {
        let anchor = self.cfg.anchors[a];
        self.cfg.errors.sample(
            self.cfg.twr,
            self.cfg.reply_delay_ns,
            tag_ppm,
            self.anchors[a].clock_ppm,
            medium::dist(anchor, pos),
            world.line_of_sight(anchor, pos),
            rng,
        )
    }
}

fn count_loss(stats: &mut TagStats, loss: Loss) {
    match loss {
        Loss::Collision => stats.frames_collided += 1,
        Loss::Range | Loss::HalfDuplex => stats.frames_out_of_range += 1,
        Loss::Fault => stats.frames_lost_fault += 1,
    }
}

impl UwbProcess {
    /// Starts the next exchange of the robot's round (or finishes the round), subject to the
    /// access scheme.
    pub(super) fn begin_exchange(&mut self, robot: usize, ctx: &mut Context<'_, Event>) -> Result<(), EngineError> {
        let t = ctx.now.0;
        let access = self.radio.cfg.access.clone();
        let duration_ns = self.radio.exchange.duration_ns;
        let Some(tag) = self.tags[robot].as_deref_mut() else { return Ok(()) };
        let Some(round) = tag.round.as_mut() else { return Ok(()) };
        if round.next >= round.targets.len() {
            return self.finish_round(robot, ctx);
        }
        match access {
            Access::Aloha => self.transmit_poll(robot, ctx),
            Access::Csma { cca_ns, min_be, .. } => {
                if round.flight.is_none() && round.busy_count == 0 {
                    round.backoff_exp = min_be;
                }
                tag.stats.rx_ns += cca_ns;
                ctx.schedule(SimTime(t + cca_ns), at(robot, Step::CcaEnd));
            }
            Access::Tdma { slot_ns, slots } => {
                let frame_ns = slot_ns.saturating_mul(slots as u64);
                let own = (tag.slot % slots) as u64 * slot_ns;
                let cycle = t / frame_ns * frame_ns;
                let slot_start = cycle + own;
                if t >= slot_start && t + duration_ns <= slot_start + slot_ns {
                    self.transmit_poll(robot, ctx);
                } else {
                    let next = if t < slot_start { slot_start } else { slot_start + frame_ns };
                    ctx.schedule(SimTime(next), at(robot, Step::ExchangeStart));
                }
            }
        }
        Ok(())
    }

    /// End of a CSMA channel assessment: send, back off, or give up this exchange.
    pub(super) fn cca_end(&mut self, robot: usize, ctx: &mut Context<'_, Event>) {
        let t = ctx.now.0;
        let Access::Csma { cca_ns, backoff_unit_ns, max_be, max_backoffs, .. } = self.radio.cfg.access else {
            return;
        };
        let pos = ctx.poses[robot].position();
        let busy = self.radio.medium.busy(Device::Tag(robot), pos, t - cca_ns, t, self.radio.cfg.range_max_m);
        let Some(tag) = self.tags[robot].as_deref_mut() else { return };
        if !busy {
            if let Some(round) = tag.round.as_mut() {
                round.busy_count = 0;
            }
            self.transmit_poll(robot, ctx);
            return;
        }
        let Some(round) = tag.round.as_mut() else { return };
        round.busy_count += 1;
        if round.busy_count > max_backoffs {
            round.busy_count = 0;
            tag.stats.exchanges += 1;
            tag.stats.access_failures += 1;
            ctx.schedule(SimTime(t), at(robot, Step::ExchangeDone));
            return;
        }
        let window = 1u64 << round.backoff_exp;
        round.backoff_exp = (round.backoff_exp + 1).min(max_be);
        let units = tag.rng.random_range(0..window);
        ctx.schedule(SimTime(t.saturating_add(units.saturating_mul(backoff_unit_ns))), at(robot, Step::ExchangeStart));
    }

    /// The tag sends the poll of its next exchange now.
    fn transmit_poll(&mut self, robot: usize, ctx: &mut Context<'_, Event>) {
        let t = ctx.now.0;
        let pos = ctx.poses[robot].position();
        let radio = &mut self.radio;
        let poll_ns = radio.exchange.frames[0].airtime_ns;
        let poll = Frame { tx: Device::Tag(robot), tx_pos: pos, start_ns: t, end_ns: t + poll_ns };
        let Some(tag) = self.tags[robot].as_deref_mut() else { return };
        let Some(round) = tag.round.as_mut() else { return };
        radio.tag_sends(&mut tag.stats, poll);
        let anchor = round.targets[round.next];
        round.flight = Some(InFlight { anchor, poll, response: None, last: None });
        tag.stats.exchanges += 1;
        ctx.schedule(SimTime(poll.end_ns), at(robot, Step::PollEnd));
    }

    /// The poll has ended: the anchor answers if it decoded it and is free.
    pub(super) fn poll_end(&mut self, robot: usize, ctx: &mut Context<'_, Event>) {
        let t = ctx.now.0;
        let radio = &mut self.radio;
        radio.prune(t);
        let resp = radio.exchange.frames[1].clone();
        let Some(tag) = self.tags[robot].as_deref_mut() else { return };
        let Some(flight) = tag.round.as_mut().and_then(|r| r.flight.as_mut()) else { return };
        let a = flight.anchor;
        let resp_start = flight.poll.start_ns + resp.start_offset_ns;
        let resp_end = resp_start + resp.airtime_ns;
        // The tag listens until the answer has ended (or would have: its timeout).
        tag.stats.rx_ns += resp_end - t;
        let mut heard = radio.medium.receive(&flight.poll, Device::Anchor(a), radio.cfg.anchors[a], &radio.cfg);
        if heard.is_ok() && self.faults.drops(&mut ctx.robots[robot], ctx.now, Some(a)) {
            heard = Err(Loss::Fault);
        }
        match heard {
            Ok(()) if radio.anchors[a].engaged.is_none() => {
                radio.anchors[a].engaged = Some(robot);
                let frame = Frame {
                    tx: Device::Anchor(a),
                    tx_pos: radio.cfg.anchors[a],
                    start_ns: resp_start,
                    end_ns: resp_end,
                };
                radio.medium.transmit(frame);
                radio.frames += 1;
                flight.response = Some(frame);
                ctx.schedule(SimTime(resp_end), at(robot, Step::ResponseEnd));
            }
            Ok(()) => {
                tag.stats.anchor_busy += 1;
                ctx.schedule(SimTime(resp_end), at(robot, Step::ExchangeDone));
            }
            Err(loss) => {
                count_loss(&mut tag.stats, loss);
                ctx.schedule(SimTime(resp_end), at(robot, Step::ExchangeDone));
            }
        }
    }

    /// The response has ended: SS-TWR has its range; DS-TWR sends the final.
    pub(super) fn response_end(&mut self, robot: usize, ctx: &mut Context<'_, Event>) {
        let t = ctx.now.0;
        let pos = ctx.poses[robot].position();
        let radio = &mut self.radio;
        radio.prune(t);
        let Some(tag) = self.tags[robot].as_deref_mut() else { return };
        let Some(round) = tag.round.as_mut() else { return };
        let Some(flight) = round.flight.as_mut() else { return };
        let Some(response) = flight.response else { return };
        let a = flight.anchor;
        let mut heard = radio.medium.receive(&response, Device::Tag(robot), pos, &radio.cfg);
        if heard.is_ok() && self.faults.drops(&mut ctx.robots[robot], ctx.now, None) {
            heard = Err(Loss::Fault);
        }
        match heard {
            Ok(()) => match radio.cfg.twr {
                TwrScheme::SsTwr => {
                    let range = radio.measure_range(ctx.world, a, pos, tag.clock_ppm, &mut tag.rng);
                    let range = self.faults.bias(&mut ctx.robots[robot], ctx.now, a, range);
                    round.ranges.push((a, range));
                    tag.stats.ranges += 1;
                    radio.anchors[a].engaged = None;
                    ctx.schedule(SimTime(t), at(robot, Step::ExchangeDone));
                }
                TwrScheme::DsTwr => {
                    let fin = radio.exchange.frames[2].clone();
                    let start = flight.poll.start_ns + fin.start_offset_ns;
                    let frame =
                        Frame { tx: Device::Tag(robot), tx_pos: pos, start_ns: start, end_ns: start + fin.airtime_ns };
                    radio.tag_sends(&mut tag.stats, frame);
                    flight.last = Some(frame);
                    ctx.schedule(SimTime(frame.end_ns), at(robot, Step::FinalEnd));
                }
            },
            Err(loss) => {
                count_loss(&mut tag.stats, loss);
                radio.anchors[a].engaged = None;
                ctx.schedule(SimTime(t), at(robot, Step::ExchangeDone));
            }
        }
    }

    /// The DS-TWR final has ended: the anchor computes the range (delivered to the tag over
    /// the infrastructure's backhaul, not as another UWB frame).
    pub(super) fn final_end(&mut self, robot: usize, ctx: &mut Context<'_, Event>) {
        let t = ctx.now.0;
        let pos = ctx.poses[robot].position();
        let radio = &mut self.radio;
        radio.prune(t);
        let Some(tag) = self.tags[robot].as_deref_mut() else { return };
        let Some(round) = tag.round.as_mut() else { return };
        let Some(flight) = round.flight.as_ref() else { return };
        let Some(last) = flight.last else { return };
        let a = flight.anchor;
        let mut heard = radio.medium.receive(&last, Device::Anchor(a), radio.cfg.anchors[a], &radio.cfg);
        if heard.is_ok() && self.faults.drops(&mut ctx.robots[robot], ctx.now, Some(a)) {
            heard = Err(Loss::Fault);
        }
        match heard {
            Ok(()) => {
                let range = radio.measure_range(ctx.world, a, pos, tag.clock_ppm, &mut tag.rng);
                let range = self.faults.bias(&mut ctx.robots[robot], ctx.now, a, range);
                round.ranges.push((a, range));
                tag.stats.ranges += 1;
            }
            Err(loss) => count_loss(&mut tag.stats, loss),
        }
        radio.anchors[a].engaged = None;
        ctx.schedule(SimTime(t), at(robot, Step::ExchangeDone));
    }

    /// An exchange is over: report it and go on with the round.
    pub(super) fn exchange_done(&mut self, robot: usize, ctx: &mut Context<'_, Event>) -> Result<(), EngineError> {
        let pos = ctx.poses[robot].position();
        let anchors = &self.radio.cfg.anchors;
        let Some(tag) = self.tags[robot].as_deref_mut() else { return Ok(()) };
        let Some(round) = tag.round.as_mut() else { return Ok(()) };
        if let Some(a) = round.targets.get(round.next).copied() {
            let range_m = round.ranges.last().filter(|(ra, _)| *ra == a).map(|(_, r)| *r);
            ctx.emit(robot, EventKind::Ranging { anchor: a, anchor_position: anchors[a], tag_position: pos, range_m });
        }
        round.flight = None;
        round.next += 1;
        self.begin_exchange(robot, ctx)
    }
}
