//! The UWB radio model (DecaWave DW1000): frame airtime, two-way-ranging exchange timing,
//! range error (Gaussian + clock drift + NLOS bias) and TX/RX energy.
//!
//! Pure functions only: the engine decides when frames are sent and whether they collide; this
//! module says how long they last, what range they yield and what they cost.

use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::reference::{Field, Section, Shape};

use crate::params::{ParamError, non_negative};

/// Speed of light in vacuum, m/s.
const SPEED_OF_LIGHT_M_S: f64 = 299_792_458.0;
/// Preamble lengths the DW1000 supports, symbols (DW1000 user manual, TX_FCTRL.TXPSR/PE).
const SUPPORTED_PREAMBLES: [u32; 8] = [64, 128, 256, 512, 1024, 1536, 2048, 4096];
/// Poll frame size of Decawave's TWR examples (MAC payload including the 2-byte FCS), bytes;
/// the other frame sizes below are from the same examples.
pub const POLL_BYTES: usize = 12;
const SS_RESPONSE_BYTES: usize = 20;
const DS_RESPONSE_BYTES: usize = 15;
const FINAL_BYTES: usize = 24;
/// Reed-Solomon: 48 parity bits per block of up to 330 data bits.
const RS_BLOCK_BITS: usize = 330;
const RS_PARITY_BITS: usize = 48;
/// PHY header length, bits.
const PHR_BITS: u64 = 21;

/// DW1000 data rates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DataRate {
    /// 110 kbit/s (long range; SFD of 64 symbols, PHR sent at the same rate).
    Kbps110,
    /// 850 kbit/s.
    Kbps850,
    /// 6.8 Mbit/s (the PHR is still sent at 850 kbit/s).
    Mbps6_8,
}

/// Pulse repetition frequency.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Prf {
    /// 16 MHz nominal PRF.
    Mhz16,
    /// 64 MHz nominal PRF.
    Mhz64,
}

/// DW1000 PHY settings. Defaults: 6.8 Mbit/s, 64 MHz PRF, 128-symbol preamble.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Phy {
    /// Data rate of the payload.
    pub data_rate: DataRate,
    /// Pulse repetition frequency (sets the preamble symbol length).
    pub prf: Prf,
    /// Preamble length, symbols.
    pub preamble_symbols: u32,
}

impl Default for Phy {
    fn default() -> Self {
        Self { data_rate: DataRate::Mbps6_8, prf: Prf::Mhz64, preamble_symbols: 128 }
    }
}

/// Converts a duration in chips of the 499.2 MHz base clock to ns, rounded to the nearest ns.
/// Every DW1000 symbol is a whole number of chips, so summing chips first keeps airtimes exact:
/// ns = chips * 1000 / 499.2 = chips * 625 / 312.
fn chips_to_ns(chips: u64) -> u64 {
    (chips * 625 + 156) / 312
}

impl Phy {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "radio.phy",
        about: "The DW1000 PHY settings: they set every frame's airtime.",
        shape: Shape::Fields(&[
            Field::with_default("data_rate", "Kbps110 | Kbps850 | Mbps6_8", "", "Mbps6_8", "Data rate of the payload."),
            Field::with_default(
                "prf",
                "Mhz16 | Mhz64",
                "",
                "Mhz64",
                "Pulse repetition frequency (sets the preamble symbol length).",
            ),
            Field::with_default(
                "preamble_symbols",
                "integer",
                "",
                "128",
                "Preamble length in symbols: 64, 128, 256, 512, 1024, 1536, 2048 or 4096.",
            ),
        ]),
    };

    /// Err unless `preamble_symbols` is one the DW1000 supports.
    pub fn validate(&self) -> Result<(), ParamError> {
        if SUPPORTED_PREAMBLES.contains(&self.preamble_symbols) {
            Ok(())
        } else {
            Err(ParamError::new(
                "preamble_symbols",
                format!("must be one of {SUPPORTED_PREAMBLES:?}, got {}", self.preamble_symbols),
            ))
        }
    }

    /// Preamble symbol length in chips: 496 (993.59 ns) at 16 MHz, 508 (1017.63 ns) at 64 MHz.
    fn preamble_symbol_chips(&self) -> u64 {
        match self.prf {
            Prf::Mhz16 => 496,
            Prf::Mhz64 => 508,
        }
    }

    /// Chips of one PHR bit (8205.13 ns at 110 kbit/s, 1025.64 ns otherwise) and one data bit
    /// (8205.13 / 1025.64 / 128.21 ns).
    fn phr_and_data_bit_chips(&self) -> (u64, u64) {
        match self.data_rate {
            DataRate::Kbps110 => (4096, 4096),
            DataRate::Kbps850 => (512, 512),
            DataRate::Mbps6_8 => (512, 64),
        }
    }

    /// Chips from frame start to the end of the SFD.
    fn rmarker_chips(&self) -> u64 {
        let sfd_symbols = if self.data_rate == DataRate::Kbps110 { 64 } else { 8 };
        (u64::from(self.preamble_symbols) + sfd_symbols) * self.preamble_symbol_chips()
    }

    /// Time from frame start to the end of the SFD (the RMARKER timestamp point), ns.
    pub fn rmarker_ns(&self) -> u64 {
        chips_to_ns(self.rmarker_chips())
    }

    /// Full airtime of a frame carrying `payload_bytes` (MAC payload incl. 2-byte FCS): preamble +
    /// SFD + PHR + data with Reed-Solomon parity (48 bits per block of up to 330 data bits,
    /// ceiling), rounded to the nearest ns.
    pub fn airtime_ns(&self, payload_bytes: usize) -> u64 {
        let data_bits = 8 * payload_bytes;
        let coded_bits = data_bits + data_bits.div_ceil(RS_BLOCK_BITS) * RS_PARITY_BITS;
        let (phr_chips, bit_chips) = self.phr_and_data_bit_chips();
        chips_to_ns(self.rmarker_chips() + PHR_BITS * phr_chips + coded_bits as u64 * bit_chips)
    }
}

/// Two-way-ranging scheme.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TwrScheme {
    /// Single-sided: poll + response; sensitive to clock drift over the reply delay.
    SsTwr,
    /// Double-sided (asymmetric formula): poll + response + final; cancels most drift.
    DsTwr,
}

/// Kind of frame within a ranging exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameKind {
    /// Tag -> anchor, opens the exchange.
    Poll,
    /// Anchor -> tag.
    Response,
    /// Tag -> anchor, DS-TWR only.
    Final,
}

/// One frame of an exchange, relative to the exchange start.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameSlot {
    /// Which frame this is.
    pub kind: FrameKind,
    /// True if the tag transmits it, false if the anchor does.
    pub from_tag: bool,
    /// Start of the frame after the exchange start, ns.
    pub start_offset_ns: u64,
    /// Airtime of the frame, ns.
    pub airtime_ns: u64,
    /// MAC payload including FCS, bytes.
    pub payload_bytes: usize,
}

impl FrameSlot {
    fn end_ns(&self) -> u64 {
        self.start_offset_ns + self.airtime_ns
    }
}

/// Timing of one ranging exchange tag <-> anchor.
#[derive(Clone, Debug, PartialEq)]
pub struct Exchange {
    /// Ranging scheme.
    pub scheme: TwrScheme,
    /// Frames in transmission order.
    pub frames: Vec<FrameSlot>,
    /// Exchange start to the end of the last frame, ns.
    pub duration_ns: u64,
    /// Reply delay, RMARKER to RMARKER (= frame start to frame start, all frames share the PHY), ns.
    pub reply_delay_ns: u64,
}

impl Exchange {
    /// Lays out an exchange. SS-TWR: poll (tag, 12 B) at 0, response (anchor, 20 B) starting
    /// `reply_delay_ns` after the poll start (RMARKER to RMARKER, as the DW1000 delayed-TX reply
    /// delay is defined). DS-TWR: poll 12 B, response 15 B, final (tag, 24 B) `reply_delay_ns`
    /// after the response start.
    ///
    /// Err (field `reply_delay_us`) if the reply delay does not exceed the airtime of the frame
    /// it answers: the reply would start before that frame ended.
    pub fn new(phy: &Phy, scheme: TwrScheme, reply_delay_ns: u64) -> Result<Self, ParamError> {
        phy.validate()?;
        let layout: &[(FrameKind, bool, usize)] = match scheme {
            TwrScheme::SsTwr => &[(FrameKind::Poll, true, POLL_BYTES), (FrameKind::Response, false, SS_RESPONSE_BYTES)],
            TwrScheme::DsTwr => &[
                (FrameKind::Poll, true, POLL_BYTES),
                (FrameKind::Response, false, DS_RESPONSE_BYTES),
                (FrameKind::Final, true, FINAL_BYTES),
            ],
        };
        let mut frames: Vec<FrameSlot> = Vec::with_capacity(layout.len());
        for &(kind, from_tag, payload_bytes) in layout {
            let start_offset_ns = match frames.last() {
                None => 0,
                Some(prev) if reply_delay_ns > prev.airtime_ns => prev.start_offset_ns + reply_delay_ns,
                Some(prev) => {
                    return Err(ParamError::new(
                        "reply_delay_us",
                        format!(
                            "must exceed the {:?} airtime of {:.3} us (the reply would start before that frame \
                             ended), got {:.3} us",
                            prev.kind,
                            prev.airtime_ns as f64 * 1e-3,
                            reply_delay_ns as f64 * 1e-3
                        ),
                    ));
                }
            };
            frames.push(FrameSlot {
                kind,
                from_tag,
                start_offset_ns,
                airtime_ns: phy.airtime_ns(payload_bytes),
                payload_bytes,
            });
        }
        // Internal invariant: the layout is never empty.
        let duration_ns = frames.last().map_or(0, FrameSlot::end_ns);
        Ok(Self { scheme, frames, duration_ns, reply_delay_ns })
    }

    /// Receiver-on time of one side: from the end of each of its own frames to the end of the next
    /// frame of the other side (it listens through the reply delay and the reply itself).
    fn listen_ns(&self, tag: bool) -> u64 {
        let mut total = 0;
        for (i, own) in self.frames.iter().enumerate().filter(|(_, f)| f.from_tag == tag) {
            if let Some(reply) = self.frames[i + 1..].iter().find(|f| f.from_tag != tag) {
                total += reply.end_ns() - own.end_ns();
            }
        }
        total
    }

    /// Time the tag spends with its receiver on: poll end -> response end (both schemes), ns.
    pub fn tag_listen_ns(&self) -> u64 {
        self.listen_ns(true)
    }

    /// Same for the anchor: response end -> final end for DS-TWR, nothing for SS-TWR. Its reception
    /// of the poll is part of its idle listening before the exchange and is not counted here.
    pub fn anchor_listen_ns(&self) -> u64 {
        self.listen_ns(false)
    }

    /// Airtime of the tag's own frames, ns.
    pub fn tag_tx_ns(&self) -> u64 {
        self.frames.iter().filter(|f| f.from_tag).map(|f| f.airtime_ns).sum()
    }

    /// Airtime of the anchor's own frames, ns.
    pub fn anchor_tx_ns(&self) -> u64 {
        self.frames.iter().filter(|f| !f.from_tag).map(|f| f.airtime_ns).sum()
    }
}

/// Range error model: Gaussian noise of variance nu (thesis (6.8)), clock drift, NLOS bias.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RangeErrorModel {
    /// Variance nu of the Gaussian ranging noise, m^2 (thesis 6.5: 0.01).
    pub variance_m2: f64,
    /// Each device's crystal offset is drawn uniformly in [-x, +x] ppm per run.
    pub clock_offset_ppm: f64,
    /// Mean positive bias added when the anchor-tag ray crosses a wall, m.
    pub nlos_bias_m: f64,
    /// Extra ranging variance in NLOS, m^2.
    pub nlos_extra_variance_m2: f64,
}

impl Default for RangeErrorModel {
    fn default() -> Self {
        Self { variance_m2: 0.01, clock_offset_ppm: 0.0, nlos_bias_m: 0.3, nlos_extra_variance_m2: 0.01 }
    }
}

impl RangeErrorModel {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "radio.errors",
        about: "Range errors: Gaussian noise of variance nu (thesis (6.8)), clock drift, NLOS bias.",
        shape: Shape::Fields(&[
            Field::with_default(
                "variance_m2",
                "number",
                "m^2",
                "0.01",
                "Variance `nu` of the Gaussian ranging noise (thesis 6.5: 0.01).",
            ),
            Field::with_default(
                "clock_offset_ppm",
                "number",
                "ppm",
                "0.0",
                "Each device's crystal offset is drawn uniformly in [-x, +x] per run (at most 100).",
            ),
            Field::with_default(
                "nlos_bias_m",
                "number",
                "m",
                "0.3",
                "Mean positive bias added when the anchor-tag ray crosses a wall.",
            ),
            Field::with_default("nlos_extra_variance_m2", "number", "m^2", "0.01", "Extra ranging variance in NLOS."),
        ]),
    };

    /// All fields finite and `>= 0` (a variance of 0 is allowed), `clock_offset_ppm <= 100`
    /// (beyond that no crystal meets the 802.15.4 +-20 ppm spec by a wide margin).
    pub fn validate(&self) -> Result<(), ParamError> {
        non_negative("variance_m2", self.variance_m2)?;
        non_negative("clock_offset_ppm", self.clock_offset_ppm)?;
        if self.clock_offset_ppm > 100.0 {
            return Err(ParamError::new("clock_offset_ppm", format!("must be <= 100, got {}", self.clock_offset_ppm)));
        }
        non_negative("nlos_bias_m", self.nlos_bias_m)?;
        non_negative("nlos_extra_variance_m2", self.nlos_extra_variance_m2)
    }

    /// Deterministic clock-drift error of one exchange, m. A clock with offset `e` ppm counts
    /// `(1 + e 1e-6)` s per true second; `D = reply_delay_ns`, `tau` = true time of flight.
    ///
    /// SS-TWR: the anchor waits `D` on its clock, i.e. `D / (1 + e_B)` true seconds, and reports
    /// `D`. The tag measures `T_round = (1 + e_A) (2 tau + D / (1 + e_B))` and computes
    /// `(T_round - D) / 2 = (1 + e_A) tau + D (e_A - e_B) / (2 (1 + e_B))`, so the error is
    /// `e_A tau c + c D (e_A - e_B) / (2 (1 + e_B)) ~= 0.5 (e_tag - e_anchor) 1e-6 D c`
    /// (1 ppm relative, 1 ms: ~0.15 m). Computed exactly here.
    ///
    /// DS-TWR (asymmetric formula, both sides reply after `D` on their own clocks):
    /// `tau_hat = (R1 R2 - P1 P2) / (R1 + R2 + P1 + P2)` with `R1 = a (2 tau + D / b)`,
    /// `R2 = b (2 tau + D / a)`, `P1 = P2 = D`, `a = 1 + e_A`, `b = 1 + e_B`. Expanding the
    /// numerator exactly avoids cancelling `D^2`: `tau_hat = 2 tau (2 tau a b + D (a + b)) /
    /// (2 tau (a + b) + D (a + b)^2 / (a b))`, error `~= tau (e_A + e_B) / 2` (sub-mm).
    pub fn drift_error_m(
        &self,
        scheme: TwrScheme,
        reply_delay_ns: u64,
        tag_ppm: f64,
        anchor_ppm: f64,
        true_range_m: f64,
    ) -> f64 {
        let (ea, eb) = (tag_ppm * 1e-6, anchor_ppm * 1e-6);
        let d_s = reply_delay_ns as f64 * 1e-9;
        let tau_s = true_range_m / SPEED_OF_LIGHT_M_S;
        match scheme {
            TwrScheme::SsTwr => ea * true_range_m + SPEED_OF_LIGHT_M_S * d_s * (ea - eb) / (2.0 * (1.0 + eb)),
            TwrScheme::DsTwr => {
                let (a, b) = (1.0 + ea, 1.0 + eb);
                let num = 2.0 * tau_s * (2.0 * tau_s * a * b + d_s * (a + b));
                let den = 2.0 * tau_s * (a + b) + d_s * (a + b) * (a + b) / (a * b);
                (num / den - tau_s) * SPEED_OF_LIGHT_M_S
            }
        }
    }

    /// One measured range, m: true + drift + N(0, nu), plus `nlos_bias_m` and N(0, extra) when
    /// `!line_of_sight`. Draws one standard normal, and a second one only in NLOS.
    #[allow(clippy::too_many_arguments)] // one call per exchange; a struct would only rename them
    pub fn sample<R: rand::Rng + ?Sized>(
        &self,
        scheme: TwrScheme,
        reply_delay_ns: u64,
        tag_ppm: f64,
        anchor_ppm: f64,
        true_range_m: f64,
        line_of_sight: bool,
        rng: &mut R,
    ) -> f64 {
        let z: f64 = StandardNormal.sample(rng);
        let mut range = true_range_m
            + self.drift_error_m(scheme, reply_delay_ns, tag_ppm, anchor_ppm, true_range_m)
            + self.variance_m2.sqrt() * z;
        if !line_of_sight {
            let z_nlos: f64 = StandardNormal.sample(rng);
            range += self.nlos_bias_m + self.nlos_extra_variance_m2.sqrt() * z_nlos;
        }
        // The DW1000 timestamps are unsigned and a time of flight cannot be negative, so ranging
        // firmware reports unsigned distances: a noisy short range reads as 0, never below.
        range.max(0.0)
    }

    /// Draws one device's clock offset, ppm, uniform in `[-clock_offset_ppm, clock_offset_ppm)`.
    /// Always consumes exactly one `f64` draw (one `u64`), also when `clock_offset_ppm` is 0, so
    /// the streams of two configurations stay aligned.
    pub fn draw_clock_offset_ppm<R: rand::Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        let u: f64 = rng.random();
        (2.0 * u - 1.0) * self.clock_offset_ppm
    }
}

/// Energy model of a UWB node. Defaults: a measured STM32 + DW1000 board (Decawave forum thread
/// 10583; includes the MCU): TX 59 mA, RX 196 mA at 3.3 V.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnergyModel {
    /// Current while transmitting, mA.
    pub tx_current_ma: f64,
    /// Current while the receiver is on, mA.
    pub rx_current_ma: f64,
    /// Supply voltage, V.
    pub supply_v: f64,
}

impl Default for EnergyModel {
    fn default() -> Self {
        Self { tx_current_ma: 59.0, rx_current_ma: 196.0, supply_v: 3.3 }
    }
}

impl EnergyModel {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "radio.energy",
        about: "A tag's energy model (default: a measured STM32 + DW1000 board, MCU included).",
        shape: Shape::Fields(&[
            Field::with_default("tx_current_ma", "number", "mA", "59.0", "Current while transmitting."),
            Field::with_default("rx_current_ma", "number", "mA", "196.0", "Current while the receiver is on."),
            Field::with_default("supply_v", "number", "V", "3.3", "Supply voltage."),
        ]),
    };

    /// All fields finite and `>= 0`.
    pub fn validate(&self) -> Result<(), ParamError> {
        non_negative("tx_current_ma", self.tx_current_ma)?;
        non_negative("rx_current_ma", self.rx_current_ma)?;
        non_negative("supply_v", self.supply_v)
    }

    /// Energy of transmitting for `ns`, J (I V t).
    pub fn tx_energy_j(&self, ns: u64) -> f64 {
        self.tx_current_ma * 1e-3 * self.supply_v * ns as f64 * 1e-9
    }

    /// Energy of listening for `ns`, J (I V t).
    pub fn rx_energy_j(&self, ns: u64) -> f64 {
        self.rx_current_ma * 1e-3 * self.supply_v * ns as f64 * 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hand sums (ns) for 6.8 Mbit/s, 64 MHz, 128 symbols: preamble + SFD = 136 x 1017.628 =
    /// 138397.4; PHR = 21 x 1025.641 = 21538.5; data bit 128.205.
    #[test]
    fn airtime_matches_hand_sum() {
        let phy = Phy::default();
        assert_eq!(phy.rmarker_ns(), 138_397);
        // 12 B = 96 bits + 48 parity = 144 bits = 18461.5 ns -> 178397.4 ns; the +-1 ns is the
        // rounding of the hand sum, the function itself rounds exact chip counts.
        assert!(phy.airtime_ns(12).abs_diff(178_397) <= 1);
    }

    #[test]
    fn reed_solomon_ceiling_at_block_boundaries() {
        let phy = Phy::default();
        let bit_ns = 1000.0 / 7.8; // 64 chips at 499.2 MHz
        let step = |n: usize| (phy.airtime_ns(n + 1) - phy.airtime_ns(n)) as f64;
        // 40 -> 41 B (320 -> 328 bits) stays in one block; 41 -> 42 B (336 bits) opens a second
        // block; 82 -> 83 B (656 -> 664 bits) a third. +-1 ns: each airtime is rounded.
        assert!((step(40) - 8.0 * bit_ns).abs() <= 1.0);
        assert!((step(41) - 56.0 * bit_ns).abs() <= 1.0);
        assert!((step(42) - 8.0 * bit_ns).abs() <= 1.0);
        assert!((step(82) - 56.0 * bit_ns).abs() <= 1.0);
    }

    #[test]
    fn validation_errors_name_the_field() {
        let e = Phy { preamble_symbols: 100, ..Phy::default() }.validate().unwrap_err();
        assert_eq!(e.field, "preamble_symbols");
        assert!(e.message.contains("1536") && e.message.contains("100"), "{e}");
        let e = RangeErrorModel { variance_m2: -0.1, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "invalid `variance_m2`: must be finite and >= 0, got -0.1");
        let e = RangeErrorModel { clock_offset_ppm: 150.0, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.field, "clock_offset_ppm");
        let e = EnergyModel { rx_current_ma: f64::NAN, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.field, "rx_current_ma");
        assert!(RangeErrorModel { variance_m2: 0.0, ..Default::default() }.validate().is_ok());
        assert!(EnergyModel::default().validate().is_ok() && Phy::default().validate().is_ok());
    }

    #[test]
    fn clock_offset_draw_is_bounded_and_consumes_one_draw() {
        use rand::{Rng, SeedableRng};
        let model = RangeErrorModel { clock_offset_ppm: 20.0, ..Default::default() };
        let zero = RangeErrorModel { clock_offset_ppm: 0.0, ..Default::default() };
        let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut b = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..1000 {
            let x = model.draw_clock_offset_ppm(&mut a);
            assert!((-20.0..20.0).contains(&x));
            assert_eq!(zero.draw_clock_offset_ppm(&mut b), 0.0);
        }
        // Both streams consumed the same amount, so they are still aligned.
        assert_eq!(a.next_u64(), b.next_u64());
    }
}
