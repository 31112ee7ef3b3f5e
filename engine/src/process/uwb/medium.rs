//! The shared UWB radio medium: configuration, frames on air, reception and statistics.
//!
//! Every frame occupies the channel for its DW1000 airtime ([`locus_sensors::uwb::Phy`]). A
//! receiver decodes a frame only if it was in range of the transmitter, was not transmitting
//! itself while the frame was on air (radios are half duplex), and no other frame it could
//! hear overlapped the frame in time (or, with a capture threshold, the frame's power
//! exceeded the sum of the overlapping ones by that threshold). The exchanges built on top
//! (SS-/DS-TWR, access schemes, ranging rounds) are [`super::exchange`].

use locus_sensors::params::{self, ParamError};
use locus_sensors::uwb::{EnergyModel, Exchange, Phy, RangeErrorModel, TwrScheme};
use std::sync::Arc;

/// How tags get on the channel.
#[derive(Clone, Debug, PartialEq)]
pub enum Access {
    /// Pure ALOHA: a tag sends its poll as soon as its round (or next exchange) starts.
    Aloha,
    /// Listen before talk (IEEE 802.15.4 unslotted CSMA-CA): sense the channel for `cca_ns`;
    /// when busy, wait a random `0..2^BE - 1` backoff units and retry, `BE` growing from
    /// `min_be` to `max_be`; give up the exchange after `max_backoffs` busy channels.
    Csma {
        /// Clear-channel assessment window, ns.
        cca_ns: u64,
        /// Backoff unit, ns.
        backoff_unit_ns: u64,
        /// Initial backoff exponent.
        min_be: u32,
        /// Largest backoff exponent.
        max_be: u32,
        /// Busy channels tolerated before the exchange is dropped.
        max_backoffs: u32,
    },
    /// Time slots: tag `k` (in the order of the robots carrying tags) owns slot `k mod slots`
    /// of every superframe of `slots x slot_ns`; an exchange starts only if it ends within
    /// the tag's slot.
    Tdma {
        /// Slot length, ns (at least one exchange).
        slot_ns: u64,
        /// Slots per superframe.
        slots: u32,
    },
}

/// The radio system of a simulation: PHY, ranging scheme, access, anchors, errors, energy.
#[derive(Clone, Debug, PartialEq)]
pub struct RadioConfig {
    /// DW1000 PHY settings (data rate, PRF, preamble).
    pub phy: Phy,
    /// SS-TWR or DS-TWR.
    pub twr: TwrScheme,
    /// RMARKER-to-RMARKER reply delay of each answer, ns.
    pub reply_delay_ns: u64,
    /// Channel access of the tags.
    pub access: Access,
    /// Largest distance at which a frame is decoded (and at which it interferes), m.
    pub range_max_m: f64,
    /// Signal-to-interference ratio, dB, above which a frame survives an overlap (capture
    /// effect); `None`: any audible overlap destroys it.
    pub capture_threshold_db: Option<f64>,
    /// Path-loss exponent for the capture comparison (received power ~ d^-n).
    pub path_loss_exponent: f64,
    /// Range error model (the filter is told `variance_m2`).
    pub errors: RangeErrorModel,
    /// Tag energy model.
    pub energy: EnergyModel,
    /// Anchor positions `[x, y]`, m.
    pub anchors: Vec<[f64; 2]>,
    /// After a round that delivered no range the tag does not ask again for a random time
    /// in `[0, 2^f x base)`, `f` the failures in a row (capped at 10); `None`: it asks at the
    /// next encoder sample its trigger wants (the thesis's policy).
    pub retry_backoff_ns: Option<u64>,
}

impl RadioConfig {
    /// Checks the settings and computes the exchange timing.
    pub fn exchange(&self) -> Result<Exchange, ParamError> {
        self.phy.validate()?;
        self.errors.validate()?;
        self.energy.validate()?;
        if self.anchors.is_empty() {
            return Err(ParamError::new("anchors", "UWB ranging needs at least one anchor in the world"));
        }
        params::positive("range_max_m", self.range_max_m)?;
        params::positive("path_loss_exponent", self.path_loss_exponent)?;
        if let Some(db) = self.capture_threshold_db {
            params::finite("capture_threshold_db", db)?;
        }
        let ex = Exchange::new(&self.phy, self.twr, self.reply_delay_ns)?;
        match &self.access {
            Access::Aloha => {}
            Access::Csma { cca_ns, backoff_unit_ns, min_be, max_be, .. } => {
                if *cca_ns == 0 || *backoff_unit_ns == 0 {
                    return Err(ParamError::new("access", "CSMA needs a positive cca_us and backoff_unit_us"));
                }
                if min_be > max_be || *max_be > 16 {
                    return Err(ParamError::new(
                        "access",
                        format!("CSMA needs min_be <= max_be <= 16, got min_be {min_be}, max_be {max_be}"),
                    ));
                }
            }
            Access::Tdma { slot_ns, slots } => {
                if *slots == 0 {
                    return Err(ParamError::new("access", "TDMA needs at least one slot"));
                }
                if *slot_ns < ex.duration_ns {
                    return Err(ParamError::new(
                        "access",
                        format!(
                            "TDMA slots of {:.1} us are shorter than one {:?} exchange ({:.1} us with this PHY and reply delay)",
                            *slot_ns as f64 / 1e3,
                            self.twr,
                            ex.duration_ns as f64 / 1e3
                        ),
                    ));
                }
            }
        }
        Ok(ex)
    }
}

/// Who transmits a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Device {
    /// The tag of robot `i`.
    Tag(usize),
    /// Anchor `a`.
    Anchor(usize),
}

/// A frame on the medium.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// Transmitter.
    pub tx: Device,
    /// Transmitter position while sending, m.
    pub tx_pos: [f64; 2],
    /// First instant on air, ns.
    pub start_ns: u64,
    /// First instant after it, ns.
    pub end_ns: u64,
}

impl Frame {
    fn overlaps(&self, start_ns: u64, end_ns: u64) -> bool {
        self.start_ns < end_ns && start_ns < self.end_ns
    }
}

/// Planar distance, m.
pub(crate) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Why a frame was not decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Loss {
    /// The receiver was out of range.
    Range,
    /// The receiver was transmitting while the frame was on air.
    HalfDuplex,
    /// Another audible frame overlapped it.
    Collision,
    /// A fault took it: the anchor was in an outage, or interference destroyed it
    /// ([`crate::faults`]).
    Fault,
}

/// Frames on air (recent ones kept for overlap checks) and channel-time accounting.
#[derive(Clone, Debug, Default)]
pub struct Medium {
    frames: Vec<Frame>,
    /// Every frame interval of the run, for the channel utilisation (union of intervals).
    intervals: Vec<(u64, u64)>,
    /// Longest airtime of any frame registered, ns (frames ending earlier than that before
    /// now cannot overlap a frame that ends now).
    max_airtime_ns: u64,
}

impl Medium {
    /// Puts a frame on the channel (its start may lie in the future: answers are scheduled
    /// by their reply delay).
    pub fn transmit(&mut self, frame: Frame) {
        self.max_airtime_ns = self.max_airtime_ns.max(frame.end_ns - frame.start_ns);
        self.intervals.push((frame.start_ns, frame.end_ns));
        self.frames.push(frame);
    }

    /// Drops frames that can no longer overlap anything evaluated at or after `now_ns`.
    pub fn prune(&mut self, now_ns: u64) {
        let horizon = now_ns.saturating_sub(self.max_airtime_ns);
        self.frames.retain(|f| f.end_ns > horizon);
    }

    /// Whether `frame` is decoded by a receiver `rx` at `rx_pos` (evaluated when the frame
    /// ends, so every frame that started before then is known).
    pub fn receive(&self, frame: &Frame, rx: Device, rx_pos: [f64; 2], cfg: &RadioConfig) -> Result<(), Loss> {
        let d_signal = dist(frame.tx_pos, rx_pos);
        if d_signal > cfg.range_max_m {
            return Err(Loss::Range);
        }
        let mut interference = 0.0;
        let mut overlapped = false;
        for g in &self.frames {
            if *g == *frame || !g.overlaps(frame.start_ns, frame.end_ns) {
                continue;
            }
            if g.tx == rx {
                return Err(Loss::HalfDuplex);
            }
            let d = dist(g.tx_pos, rx_pos);
            if d > cfg.range_max_m {
                continue;
            }
            overlapped = true;
            // Power ~ d^-n, with distances floored at 10 cm (the near field of a DW1000 antenna).
            interference += d.max(0.1).powf(-cfg.path_loss_exponent);
        }
        if !overlapped {
            return Ok(());
        }
        match cfg.capture_threshold_db {
            Some(threshold_db) => {
                let sir_db = 10.0 * (d_signal.max(0.1).powf(-cfg.path_loss_exponent) / interference).log10();
                if sir_db >= threshold_db { Ok(()) } else { Err(Loss::Collision) }
            }
            None => Err(Loss::Collision),
        }
    }

    /// Whether a receiver at `pos` hears any frame (other than its own) on air in
    /// `[start_ns, end_ns)`: the clear-channel assessment.
    pub fn busy(&self, me: Device, pos: [f64; 2], start_ns: u64, end_ns: u64, range_max_m: f64) -> bool {
        self.frames.iter().any(|g| g.tx != me && g.overlaps(start_ns, end_ns) && dist(g.tx_pos, pos) <= range_max_m)
    }

    /// Time with at least one frame on air within `[0, until_ns)`, ns.
    pub fn busy_ns(&self, until_ns: u64) -> u64 {
        let mut iv: Vec<(u64, u64)> =
            self.intervals.iter().map(|&(s, e)| (s.min(until_ns), e.min(until_ns))).filter(|(s, e)| e > s).collect();
        iv.sort_unstable();
        let mut total = 0;
        let mut cur: Option<(u64, u64)> = None;
        for (s, e) in iv {
            match cur {
                Some((cs, ce)) if s <= ce => cur = Some((cs, ce.max(e))),
                Some((cs, ce)) => {
                    total += ce - cs;
                    cur = Some((s, e));
                }
                None => cur = Some((s, e)),
            }
        }
        if let Some((cs, ce)) = cur {
            total += ce - cs;
        }
        total
    }

    /// Frames currently kept for overlap checks.
    pub fn frames_in_window(&self) -> usize {
        self.frames.len()
    }
}

/// What one tag did over a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TagStats {
    /// Ranging rounds its trigger requested (requests while a round ran are not counted).
    pub rounds: u64,
    /// Rounds that delivered at least one range (and so updated the estimators).
    pub rounds_with_ranges: u64,
    /// Exchanges attempted (one per anchor asked).
    pub exchanges: u64,
    /// Exchanges that produced a range.
    pub ranges: u64,
    /// Frames this tag sent.
    pub frames_sent: u64,
    /// Frames of its exchanges (either direction) lost to overlapping frames.
    pub frames_collided: u64,
    /// Frames of its exchanges lost because the receiver was out of range or half duplex.
    pub frames_out_of_range: u64,
    /// Frames of its exchanges lost to a fault (an anchor outage, interference).
    pub frames_lost_fault: u64,
    /// Polls an anchor ignored because it was busy with another tag's exchange.
    pub anchor_busy: u64,
    /// Exchanges dropped by CSMA after too many busy channels.
    pub access_failures: u64,
    /// Time its transmitter was on, ns.
    pub tx_ns: u64,
    /// Time its receiver was on (waiting for answers, sensing the channel), ns.
    pub rx_ns: u64,
}

impl TagStats {
    /// Energy spent by the radio, J.
    pub fn energy_j(&self, model: &EnergyModel) -> f64 {
        model.tx_energy_j(self.tx_ns) + model.rx_energy_j(self.rx_ns)
    }
}

/// The radio side of a finished (or running) simulation.
#[derive(Clone, Debug, PartialEq)]
pub struct RadioReport {
    /// The configuration.
    pub config: Arc<RadioConfig>,
    /// Per robot (`None` for robots without a tag).
    pub tags: Vec<Option<TagStats>>,
    /// Time with at least one frame on air, ns.
    pub busy_ns: u64,
    /// Frames sent by tags and anchors.
    pub frames: u64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use locus_sensors::uwb::{DataRate, Prf};

    fn cfg(capture: Option<f64>) -> RadioConfig {
        RadioConfig {
            phy: Phy { data_rate: DataRate::Mbps6_8, prf: Prf::Mhz64, preamble_symbols: 128 },
            twr: TwrScheme::SsTwr,
            reply_delay_ns: 338_000,
            access: Access::Aloha,
            range_max_m: 20.0,
            capture_threshold_db: capture,
            path_loss_exponent: 2.0,
            errors: RangeErrorModel::default(),
            energy: EnergyModel::default(),
            anchors: vec![[0.0, 0.0]],
            retry_backoff_ns: None,
        }
    }

    fn frame(tx: Device, pos: [f64; 2], s: u64, e: u64) -> Frame {
        Frame { tx, tx_pos: pos, start_ns: s, end_ns: e }
    }

    #[test]
    fn overlap_range_half_duplex_and_capture() {
        let c = cfg(None);
        let mut m = Medium::default();
        let a = frame(Device::Tag(0), [1.0, 0.0], 0, 100);
        m.transmit(a);
        assert_eq!(m.receive(&a, Device::Anchor(0), [0.0, 0.0], &c), Ok(()));
        // Out of range.
        assert_eq!(m.receive(&a, Device::Anchor(0), [30.0, 0.0], &c), Err(Loss::Range));
        // Touching intervals do not overlap; an overlapping audible frame collides.
        let b = frame(Device::Tag(1), [2.0, 0.0], 100, 200);
        m.transmit(b);
        assert_eq!(m.receive(&a, Device::Anchor(0), [0.0, 0.0], &c), Ok(()));
        let x = frame(Device::Tag(2), [3.0, 0.0], 50, 150);
        m.transmit(x);
        assert_eq!(m.receive(&a, Device::Anchor(0), [0.0, 0.0], &c), Err(Loss::Collision));
        // The receiver sending at the same time cannot decode.
        assert_eq!(m.receive(&a, Device::Tag(2), [3.0, 0.0], &c), Err(Loss::HalfDuplex));
        // A distant interferer (beyond range of the receiver) does not matter.
        let mut m2 = Medium::default();
        m2.transmit(a);
        m2.transmit(frame(Device::Tag(3), [25.0, 0.0], 10, 90));
        assert_eq!(m2.receive(&a, Device::Anchor(0), [0.0, 0.0], &c), Ok(()));
        // Capture: the signal at 1 m against an interferer at 3 m is 9.5 dB stronger (n = 2).
        let mut m3 = Medium::default();
        m3.transmit(a);
        m3.transmit(x);
        assert_eq!(m3.receive(&a, Device::Anchor(0), [0.0, 0.0], &cfg(Some(6.0))), Ok(()));
        assert_eq!(m3.receive(&a, Device::Anchor(0), [0.0, 0.0], &cfg(Some(10.0))), Err(Loss::Collision));
    }

    #[test]
    fn busy_time_is_the_union_of_intervals() {
        let mut m = Medium::default();
        m.transmit(frame(Device::Tag(0), [0.0, 0.0], 0, 100));
        m.transmit(frame(Device::Tag(1), [0.0, 0.0], 50, 120));
        m.transmit(frame(Device::Tag(1), [0.0, 0.0], 300, 400));
        assert_eq!(m.busy_ns(1000), 220);
        assert_eq!(m.busy_ns(350), 170);
        assert!(m.busy(Device::Tag(2), [1.0, 0.0], 110, 130, 20.0));
        assert!(!m.busy(Device::Tag(2), [1.0, 0.0], 120, 300, 20.0));
        assert!(!m.busy(Device::Tag(1), [1.0, 0.0], 300, 310, 20.0), "own frames are not interference");
        m.prune(10_000);
        assert_eq!(m.frames_in_window(), 0);
        assert_eq!(m.busy_ns(1000), 220, "pruning keeps the utilisation record");
    }
}
