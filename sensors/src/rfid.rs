//! Passive UHF RFID phase measurements (thesis ch. 7) and their local observability.
//!
//! A reader antenna on the robot interrogates tags at known positions. The backscattered
//! phase (7.5) is `phi_i = -4 pi d_i / lambda + delta_i` with a constant per-tag offset
//! `delta_i` unknown to the robot, so a single phase says nothing about where the robot is
//! (it wraps every `lambda / 2` of range and carries the unknown offset). Differentiating it
//! removes the offset: the radial speed (7.8)
//!
//! `d_dot_i = h_i(p) = v (cos(theta) (x - x_i) + sin(theta) (y - y_i)) / d_i`
//!
//! is what the filters fuse ([`RadialSpeed`], the same model the simulated reader generates
//! readings with). [`Phase`] is the phase itself (wrapped, quantised, noisy) and
//! [`unwrap_pair`] turns two reads of one tag into a radial speed as a real reader would, with
//! the quarter-wavelength ambiguity that comes with it.
//!
//! [`observability_matrix`] builds the thesis's matrix `O` (7.11): the gradients of
//! `L^0 h_i` and `L^1 h_i` along the dynamics `g_u v + g_omega omega` (7.9), computed exactly
//! by forward-mode automatic differentiation to second order ([`Jet`]), and
//! [`observability_rank`] counts its singular values above a relative threshold.

// Index loops over the 3x3 jets read as the formulas they implement.
#![allow(clippy::needless_range_loop)]

use crate::params::{self, ParamError};
use locus_worlds::{Pose, wrap_angle};
use nalgebra::{DMatrix, DVector, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Where the reader antenna sits on the robot, in the body frame (x forward, y left), m.
///
/// The default is the mid-point of the rear axle, the thesis's Fig. 7.1, where the antenna's
/// velocity is exactly the robot's forward velocity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AntennaMount {
    /// Forward offset from the rear-axle mid-point, m.
    #[serde(default)]
    pub x_m: f64,
    /// Leftward offset from the rear-axle mid-point, m.
    #[serde(default)]
    pub y_m: f64,
}

impl AntennaMount {
    /// Checks that both offsets are finite.
    pub fn validate(&self) -> Result<(), ParamError> {
        params::finite("x_m", self.x_m)?;
        params::finite("y_m", self.y_m)
    }

    /// The antenna's world position with the robot at `pose`.
    pub fn position(&self, pose: &Pose) -> [f64; 2] {
        let (s, c) = pose.theta_rad.sin_cos();
        [pose.x_m + c * self.x_m - s * self.y_m, pose.y_m + s * self.x_m + c * self.y_m]
    }
}

/// The radial speed of every tag read: `d_dot_i`, the rate of change of the antenna–tag
/// distance (7.8), generalised to an antenna off the rear axle (its velocity then has the
/// `omega x r` term). `v` and `omega` are the robot's inputs: the true ones when the world
/// generates a reading, the encoders' when a filter predicts one.
#[derive(Clone, Debug, PartialEq)]
pub struct RadialSpeed {
    /// The tags read, `[x, y]` in metres.
    pub tags: Vec<[f64; 2]>,
    /// The antenna on the robot.
    pub mount: AntennaMount,
    /// Forward speed, m/s.
    pub v_mps: f64,
    /// Yaw rate, rad/s.
    pub omega_radps: f64,
    /// Variance of each radial speed, m^2/s^2 (thesis 7.3: (5 cm/s)^2), one per tag read.
    pub variances_m2ps2: Vec<f64>,
    /// The covariance of `(v, omega)` (m^2/s^2, m rad/s^2, rad^2/s^2) when they are measured
    /// (the encoders' input a filter predicts with), and the state at which its effect is
    /// linearised. The radial speeds are linear in `(v, omega)`, so an error of the input
    /// moves every tag's prediction at once: `R` gains `J_u Cov(u) J_u^T`, correlated across
    /// tags. `None` when the input is the truth.
    pub input_noise: Option<(Vector3<f64>, nalgebra::Matrix2<f64>)>,
}

impl RadialSpeed {
    /// `d_dot` of one tag at `state`, generic over the scalar so [`Jet`] differentiates it.
    fn h<T: Scalar>(&self, tag: [f64; 2], x: T, y: T, theta: T) -> T {
        let (s, c) = (theta.sin(), theta.cos());
        let (mx, my) = (self.mount.x_m, self.mount.y_m);
        // Antenna position and velocity in the world frame.
        let ax = x + c.scale(mx) - s.scale(my);
        let ay = y + s.scale(mx) + c.scale(my);
        let w = self.omega_radps;
        let vx = c.scale(self.v_mps) - (s.scale(mx) + c.scale(my)).scale(w);
        let vy = s.scale(self.v_mps) + (c.scale(mx) - s.scale(my)).scale(w);
        let (dx, dy) = (ax.offset(-tag[0]), ay.offset(-tag[1]));
        let d = (dx * dx + dy * dy).sqrt();
        (dx * vx + dy * vy) / d
    }

    /// The robot's velocity field `g_u v + g_omega omega` at `theta` (7.2).
    fn field<T: Scalar>(&self, theta: T) -> [T; 3] {
        [theta.cos().scale(self.v_mps), theta.sin().scale(self.v_mps), T::constant(self.omega_radps)]
    }
}

impl crate::MeasurementModel for RadialSpeed {
    fn dim(&self) -> usize {
        self.tags.len()
    }
    fn predict(&self, state: &Vector3<f64>) -> DVector<f64> {
        // At a tag the direction (and the speed along it) is undefined; a sigma point landing
        // exactly there predicts no radial speed rather than poisoning the update with NaN.
        let h = |t: &[f64; 2]| self.h(*t, state[0], state[1], state[2]);
        DVector::from_iterator(
            self.tags.len(),
            self.tags.iter().map(|t| Some(h(t)).filter(|v| v.is_finite()).unwrap_or(0.0)),
        )
    }
    fn jacobian(&self, state: &Vector3<f64>) -> DMatrix<f64> {
        let mut j = DMatrix::zeros(self.tags.len(), 3);
        let [x, y, th] = Jet::variables(state);
        for (i, t) in self.tags.iter().enumerate() {
            let g = self.h(*t, x, y, th).gradient;
            for k in 0..3 {
                j[(i, k)] = g[k];
            }
        }
        j
    }
    fn noise_covariance(&self) -> DMatrix<f64> {
        let n = self.tags.len();
        let mut r = DMatrix::from_diagonal(&DVector::from_column_slice(&self.variances_m2ps2));
        if let Some((at, cov)) = &self.input_noise {
            // d h / d v is h at unit speed and no turn, d h / d omega h turning at 1 rad/s.
            let unit = |v_mps, omega_radps| RadialSpeed { v_mps, omega_radps, input_noise: None, ..self.clone() };
            let (hv, hw) = (unit(1.0, 0.0).predict(at), unit(0.0, 1.0).predict(at));
            for a in 0..n {
                for b in 0..n {
                    let ja = [hv[a], hw[a]];
                    let jb = [hv[b], hw[b]];
                    let mut acc = 0.0;
                    for i in 0..2 {
                        for j in 0..2 {
                            acc += ja[i] * cov[(i, j)] * jb[j];
                        }
                    }
                    r[(a, b)] += acc;
                }
            }
        }
        r
    }
}

/// The thesis's observability matrix `O` (7.11) at `state`: for every tag of `model` the
/// gradient of `L^0 h_i = h_i` and, below them all, of `L^1 h_i = grad(h_i) . f` with
/// `f = g_u v + g_omega omega` (7.9). Rows `0..n` are the `L^0` gradients, rows `n..2n`
/// the `L^1` ones (the order of (7.11)). Exact: [`Jet`] carries the Hessian that `grad(L^1)`
/// needs.
pub fn observability_matrix(model: &RadialSpeed, state: &Vector3<f64>) -> DMatrix<f64> {
    let n = model.tags.len();
    let mut o = DMatrix::zeros(2 * n, 3);
    let vars = Jet::variables(state);
    let f = model.field(vars[2]);
    for (i, t) in model.tags.iter().enumerate() {
        let h = model.h(*t, vars[0], vars[1], vars[2]);
        // grad(grad(h) . f) = H f + (df/dp)^T grad(h), both exact from the jets.
        for k in 0..3 {
            o[(i, k)] = h.gradient[k];
            let mut l1 = 0.0;
            for j in 0..3 {
                l1 += h.hessian[j][k] * f[j].value + h.gradient[j] * f[j].gradient[k];
            }
            o[(n + i, k)] = l1;
        }
    }
    o
}

/// `L^1 h_i` itself (the first Lie derivative of each tag's radial speed along the dynamics),
/// in the order of `model.tags`.
pub fn first_lie_derivatives(model: &RadialSpeed, state: &Vector3<f64>) -> Vec<f64> {
    let vars = Jet::variables(state);
    let f = model.field(vars[2]);
    model
        .tags
        .iter()
        .map(|t| {
            let h = model.h(*t, vars[0], vars[1], vars[2]);
            (0..3).map(|j| h.gradient[j] * f[j].value).sum()
        })
        .collect()
}

/// The singular values of `O`, largest first; none when `O` is empty or not finite (the
/// antenna exactly at a tag, where the direction is undefined; an SVD of NaN never ends).
pub fn singular_values(o: &DMatrix<f64>) -> Vec<f64> {
    if o.nrows() == 0 || o.iter().any(|v| !v.is_finite()) {
        return Vec::new();
    }
    let mut s: Vec<f64> = o.clone().svd(false, false).singular_values.iter().copied().collect();
    s.sort_by(|a, b| b.total_cmp(a));
    s
}

/// Singular values at or below this are zero whatever the largest one: on the line through
/// two tags every entry of `O` is rounding (~1e-17), and a purely relative test would count
/// that noise as rank.
pub const ABSOLUTE_SINGULAR_FLOOR: f64 = 1e-12;

/// The rank of `O`: the number of singular values above `relative_threshold` times the
/// largest and above [`ABSOLUTE_SINGULAR_FLOOR`] (0 for an empty or non-finite matrix). The state is
/// locally (weakly) observable when it is 3; the test is sufficient, not necessary (a
/// direction seen only at higher order, as the heading towards a tag, does not count).
pub fn observability_rank(o: &DMatrix<f64>, relative_threshold: f64) -> usize {
    let s = singular_values(o);
    let Some(&max) = s.first() else { return 0 };
    let floor = (relative_threshold * max).max(ABSOLUTE_SINGULAR_FLOOR);
    s.iter().filter(|v| **v > floor).count()
}

/// The backscatter phase model (7.5) of a reader: wavelength, resolution and noise.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Phase {
    /// Carrier wavelength, m (ETSI 866 MHz: 0.346 m).
    pub wavelength_m: f64,
    /// Standard deviation of the phase noise, rad (0.1 rad at good SNR).
    pub sigma_rad: f64,
    /// Quantisation step of the reported phase, rad (Impinj: 2 pi / 4096).
    pub resolution_rad: f64,
}

impl Default for Phase {
    /// ETSI channel 866.3 MHz, 0.1 rad noise, Impinj's 12-bit phase.
    fn default() -> Self {
        Self { wavelength_m: 299_792_458.0 / 866.3e6, sigma_rad: 0.1, resolution_rad: 2.0 * PI / 4096.0 }
    }
}

impl Phase {
    /// Checks a positive wavelength, a non-negative noise and resolution.
    pub fn validate(&self) -> Result<(), ParamError> {
        params::positive("wavelength_m", self.wavelength_m)?;
        params::non_negative("sigma_rad", self.sigma_rad)?;
        params::non_negative("resolution_rad", self.resolution_rad)
    }

    /// The noise-free, unwrapped phase (7.5) at antenna–tag distance `d_m` with offset
    /// `offset_rad` (the tag's `delta_i` plus the channel's hardware offset), rad.
    pub fn ideal_rad(&self, d_m: f64, offset_rad: f64) -> f64 {
        -4.0 * PI * d_m / self.wavelength_m + offset_rad
    }

    /// What the reader reports: the phase plus `noise_rad`, wrapped to `[0, 2 pi)` and
    /// quantised to the resolution.
    pub fn reported_rad(&self, d_m: f64, offset_rad: f64, noise_rad: f64) -> f64 {
        let tau = 2.0 * PI;
        let wrapped = (self.ideal_rad(d_m, offset_rad) + noise_rad).rem_euclid(tau);
        if self.resolution_rad > 0.0 {
            ((wrapped / self.resolution_rad).floor() * self.resolution_rad).rem_euclid(tau)
        } else {
            wrapped
        }
    }

    /// Standard deviation of a radial speed from two reads `dt_s` apart, m/s: the phase
    /// noise of both reads (and the uniform quantisation error) through `lambda / (4 pi dt)`.
    pub fn radial_speed_sigma_mps(&self, dt_s: f64) -> f64 {
        let var_phase = 2.0 * (self.sigma_rad.powi(2) + self.resolution_rad.powi(2) / 12.0);
        self.wavelength_m / (4.0 * PI * dt_s) * var_phase.sqrt()
    }
}

/// Two reads of one tag on one channel turned into a radial speed, m/s: the phase
/// difference wrapped to `(-pi, pi]` (the reader cannot know how many half wavelengths the
/// antenna moved), `d_dot = -lambda / (4 pi) dphi / dt`. Correct while the range changed by
/// less than a quarter wavelength between the reads; beyond it the unwrapping picks the wrong
/// branch and the speed is wrong by a multiple of `lambda / (2 dt)`. `None` for `dt_s <= 0`.
pub fn unwrap_pair(first_rad: f64, second_rad: f64, dt_s: f64, wavelength_m: f64) -> Option<f64> {
    if dt_s <= 0.0 {
        return None;
    }
    let dphi = wrap_angle(second_rad - first_rad);
    Some(-wavelength_m / (4.0 * PI) * dphi / dt_s)
}

/// A scalar that [`RadialSpeed`]'s formula can be evaluated on: `f64` or a [`Jet`].
pub trait Scalar:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
{
    /// A constant.
    fn constant(c: f64) -> Self;
    /// `self * c` for a constant `c`.
    fn scale(self, c: f64) -> Self;
    /// `self + c` for a constant `c`.
    fn offset(self, c: f64) -> Self;
    /// Sine.
    fn sin(self) -> Self;
    /// Cosine.
    fn cos(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
}

impl Scalar for f64 {
    fn constant(c: f64) -> Self {
        c
    }
    fn scale(self, c: f64) -> Self {
        self * c
    }
    fn offset(self, c: f64) -> Self {
        self + c
    }
    fn sin(self) -> Self {
        f64::sin(self)
    }
    fn cos(self) -> Self {
        f64::cos(self)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// A second-order jet over the three state variables: a value with its exact gradient and
/// Hessian (forward-mode automatic differentiation). The observability matrix needs the
/// gradient of a gradient, so first-order dual numbers would not do, and finite differences
/// of `h` lose half the digits exactly where the rank test needs them (near singular sets).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Jet {
    /// `f`.
    pub value: f64,
    /// `df / dp_k`.
    pub gradient: [f64; 3],
    /// `d^2 f / dp_j dp_k` (symmetric).
    pub hessian: [[f64; 3]; 3],
}

impl Jet {
    /// The three state variables at `state` as jets (unit gradients, zero Hessians).
    pub fn variables(state: &Vector3<f64>) -> [Jet; 3] {
        std::array::from_fn(|k| {
            let mut gradient = [0.0; 3];
            gradient[k] = 1.0;
            Jet { value: state[k], gradient, hessian: [[0.0; 3]; 3] }
        })
    }

    /// `g(self)` by the chain rule, from `g`, `g'` and `g''` at the value.
    fn chain(self, g: f64, g1: f64, g2: f64) -> Jet {
        let mut out = Jet { value: g, gradient: [0.0; 3], hessian: [[0.0; 3]; 3] };
        for j in 0..3 {
            out.gradient[j] = g1 * self.gradient[j];
            for k in 0..3 {
                out.hessian[j][k] = g1 * self.hessian[j][k] + g2 * self.gradient[j] * self.gradient[k];
            }
        }
        out
    }
}

impl std::ops::Add for Jet {
    type Output = Jet;
    fn add(mut self, o: Jet) -> Jet {
        self.value += o.value;
        for j in 0..3 {
            self.gradient[j] += o.gradient[j];
            for k in 0..3 {
                self.hessian[j][k] += o.hessian[j][k];
            }
        }
        self
    }
}

impl std::ops::Sub for Jet {
    type Output = Jet;
    fn sub(self, o: Jet) -> Jet {
        self + o.scale(-1.0)
    }
}

impl std::ops::Mul for Jet {
    type Output = Jet;
    fn mul(self, o: Jet) -> Jet {
        let mut out = Jet { value: self.value * o.value, gradient: [0.0; 3], hessian: [[0.0; 3]; 3] };
        for j in 0..3 {
            out.gradient[j] = self.gradient[j] * o.value + self.value * o.gradient[j];
            for k in 0..3 {
                out.hessian[j][k] = self.hessian[j][k] * o.value
                    + self.gradient[j] * o.gradient[k]
                    + self.gradient[k] * o.gradient[j]
                    + self.value * o.hessian[j][k];
            }
        }
        out
    }
}

impl std::ops::Div for Jet {
    type Output = Jet;
    fn div(self, o: Jet) -> Jet {
        let v = o.value;
        self * o.chain(1.0 / v, -1.0 / (v * v), 2.0 / (v * v * v))
    }
}

impl Scalar for Jet {
    fn constant(c: f64) -> Self {
        Jet { value: c, gradient: [0.0; 3], hessian: [[0.0; 3]; 3] }
    }
    fn scale(self, c: f64) -> Self {
        let mut out = self;
        out.value *= c;
        for j in 0..3 {
            out.gradient[j] *= c;
            for k in 0..3 {
                out.hessian[j][k] *= c;
            }
        }
        out
    }
    fn offset(mut self, c: f64) -> Self {
        self.value += c;
        self
    }
    fn sin(self) -> Self {
        let (s, c) = self.value.sin_cos();
        self.chain(s, c, -s)
    }
    fn cos(self) -> Self {
        let (s, c) = self.value.sin_cos();
        self.chain(c, -s, -c)
    }
    fn sqrt(self) -> Self {
        let r = self.value.sqrt();
        self.chain(r, 0.5 / r, -0.25 / (r * r * r))
    }
}

/// How a Gen2 tag encodes its backscatter (ISO 18000-63): FM0 or Miller with `M` subcarrier
/// cycles per bit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TagEncoding {
    /// FM0 baseband, one BLF cycle per bit.
    Fm0,
    /// Miller, M = 2.
    Miller2,
    /// Miller, M = 4 (dense-reader mode).
    Miller4,
    /// Miller, M = 8.
    Miller8,
}

impl TagEncoding {
    /// BLF cycles per bit.
    pub fn cycles_per_bit(self) -> f64 {
        match self {
            Self::Fm0 => 1.0,
            Self::Miller2 => 2.0,
            Self::Miller4 => 4.0,
            Self::Miller8 => 8.0,
        }
    }

    /// Preamble length in bits (TRext = 0: FM0 6 symbols, Miller 10).
    fn preamble_bits(self) -> f64 {
        if self == Self::Fm0 { 6.0 } else { 10.0 }
    }
}

/// The EPC Gen2 air link of a reader: what sets the length of every inventory slot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gen2Link {
    /// Reader data-0 symbol, us (6.25, 12.5 or 25).
    pub tari_us: f64,
    /// Backscatter link frequency, kHz (40-640).
    pub blf_khz: f64,
    /// The tags' encoding.
    pub encoding: TagEncoding,
}

impl Default for Gen2Link {
    /// The fastest common profile: Tari 6.25 us, BLF 640 kHz, FM0.
    fn default() -> Self {
        Self { tari_us: 6.25, blf_khz: 640.0, encoding: TagEncoding::Fm0 }
    }
}

/// Durations of the slots of an inventory round, s.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlotTimes {
    /// A slot in which exactly one tag answered and its EPC was read (QueryRep, RN16, ACK,
    /// EPC).
    pub success_s: f64,
    /// A slot nobody answered (QueryRep, then the reader waits out T1 + T3).
    pub empty_s: f64,
    /// A slot in which several RN16s collided (QueryRep, garbled RN16, T2).
    pub collision_s: f64,
    /// What the Query that opens a round costs beyond a QueryRep.
    pub query_extra_s: f64,
}

impl Gen2Link {
    /// Checks Tari in [6.25, 25] us and BLF in [40, 640] kHz.
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(6.25..=25.0).contains(&self.tari_us) {
            return Err(ParamError::new("tari_us", format!("must be in [6.25, 25] us, got {}", self.tari_us)));
        }
        if !(40.0..=640.0).contains(&self.blf_khz) {
            return Err(ParamError::new("blf_khz", format!("must be in [40, 640] kHz, got {}", self.blf_khz)));
        }
        Ok(())
    }

    /// Slot durations from the link timing of ISO 18000-63: reader symbols of Tari (data-0)
    /// and 1.75 Tari (data-1, so RTcal = 2.75 Tari; commands average 1.375 Tari per bit),
    /// a 12.5 us delimiter, TRcal = DR / BLF with DR = 64/3; tag bits of M / BLF with their
    /// preamble and a dummy bit; T1 = max(RTcal, 10 / BLF), T2 = 5 / BLF, T3 = T1.
    /// Commands: Query 22 bits, QueryRep 4, ACK 18; replies: RN16 16 bits, PC + EPC-96 +
    /// CRC 128 bits. (sensor-facts: FM0 / 640 kHz / Tari 6.25 us gives ~0.55 / 0.1 / 0.15 ms.)
    pub fn slot_times(&self) -> SlotTimes {
        let tari = self.tari_us * 1e-6;
        let blf = self.blf_khz * 1e3;
        let rtcal = 2.75 * tari;
        let trcal = 64.0 / 3.0 / blf;
        let reader_bit = 1.375 * tari;
        let frame_sync = 12.5e-6 + tari + rtcal;
        let tag_bit = self.encoding.cycles_per_bit() / blf;
        let reply = |bits: f64| (self.encoding.preamble_bits() + bits + 1.0) * tag_bit;
        let t1 = rtcal.max(10.0 / blf);
        let t2 = 5.0 / blf;
        let query_rep = frame_sync + 4.0 * reader_bit;
        let query = frame_sync + trcal + 22.0 * reader_bit;
        let ack = frame_sync + 18.0 * reader_bit;
        let collision = query_rep + t1 + reply(16.0) + t2;
        SlotTimes {
            success_s: collision + ack + t1 + reply(128.0) + t2,
            empty_s: query_rep + 2.0 * t1,
            collision_s: collision,
            query_extra_s: query - query_rep,
        }
    }
}
