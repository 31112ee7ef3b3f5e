//! Replay of a recorded timed path: a C1 cubic Hermite (Catmull-Rom) interpolant of the
//! samples is the time-parameterised reference.
//!
//! Its feed-forward yaw rate is not the interpolant's curvature `(x'y'' - y'x'') / v^2`: a
//! Catmull-Rom interpolant is only C1, its curvature jumps at every sample, and through
//! densely sampled recordings (100 Hz) those jumps are a sawtooth as fast as the samples.
//! Where a recorded line meets an arc of 0.2 m at 1 m/s, the curvature rate swings between
//! -1.7 and 7.5 rad/s around the arc's 5 rad/s every 10 ms; through 100 Hz samples of a
//! polygon it is a train of spikes. The yaw rate at each sample is instead the central
//! difference of the tangent headings of its neighbours, `wrap(theta_{i+1} - theta_{i-1}) /
//! (t_{i+1} - t_{i-1})`, linear in between: exact on a circle, monotone through a turn, and its
//! integral over an interval matches the interpolant's heading change to second order.

use super::{DriveError, Reference};
use locus_worlds::{Pose, wrap_angle};

/// Below this speed the heading of the interpolant is ill-defined: the reference holds the
/// heading of the recorded motion instead (a pause in the recording).
const HEADING_SPEED_EPS_MPS: f64 = 1e-3;

#[derive(Clone, Debug, PartialEq)]
pub(crate) struct ReplayPath {
    /// Recording times of the samples, s.
    t: Vec<f64>,
    p: Vec<[f64; 2]>,
    /// Tangent (velocity) at each sample.
    m: Vec<[f64; 2]>,
    /// Heading to hold on each interval when the interpolant is (nearly) at rest.
    hold_heading: Vec<f64>,
    /// Feed-forward yaw rate at each sample, rad/s (see the module documentation).
    omega: Vec<f64>,
}

impl ReplayPath {
    pub fn new(samples: &[(f64, [f64; 2])]) -> Result<Self, DriveError> {
        if samples.len() < 2 {
            return Err(DriveError::TooFewPoints { what: "replay samples", need: 2, got: samples.len() });
        }
        for (i, (t, p)) in samples.iter().enumerate() {
            if !(t.is_finite() && p[0].is_finite() && p[1].is_finite()) {
                return Err(DriveError::NonFinite { what: "replay samples", index: i });
            }
            if i > 0 && *t <= samples[i - 1].0 {
                return Err(DriveError::NonIncreasingTime { index: i, t_s: *t, prev_s: samples[i - 1].0 });
            }
        }
        let t: Vec<f64> = samples.iter().map(|s| s.0).collect();
        let p: Vec<[f64; 2]> = samples.iter().map(|s| s.1).collect();
        let n = t.len();
        let slope = |a: usize, b: usize| {
            let dt = t[b] - t[a];
            [(p[b][0] - p[a][0]) / dt, (p[b][1] - p[a][1]) / dt]
        };
        let m: Vec<[f64; 2]> = (0..n)
            .map(|i| {
                if i == 0 {
                    slope(0, 1)
                } else if i == n - 1 {
                    slope(n - 2, n - 1)
                } else {
                    slope(i - 1, i + 1)
                }
            })
            .collect();
        // Chord headings; degenerate chords (pauses) inherit the previous moving one, leading
        // pauses the first moving one.
        let chords: Vec<Option<f64>> = (0..n - 1)
            .map(|i| {
                let (dx, dy) = (p[i + 1][0] - p[i][0], p[i + 1][1] - p[i][1]);
                (dx.hypot(dy) > 1e-9).then(|| dy.atan2(dx))
            })
            .collect();
        let first = chords.iter().flatten().next().copied().unwrap_or(0.0);
        let mut last = first;
        let hold_heading: Vec<f64> = chords
            .iter()
            .map(|c| {
                if let Some(h) = c {
                    last = *h;
                }
                last
            })
            .collect();
        // Tangent heading at each sample (the held one where the tangent vanishes), and the
        // yaw rate as its central difference.
        let heading: Vec<f64> = (0..n)
            .map(|i| {
                let v = m[i][0].hypot(m[i][1]);
                if v > HEADING_SPEED_EPS_MPS { m[i][1].atan2(m[i][0]) } else { hold_heading[i.min(n - 2)] }
            })
            .collect();
        let omega = (0..n)
            .map(|i| {
                let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                wrap_angle(heading[b] - heading[a]) / (t[b] - t[a])
            })
            .collect();
        Ok(Self { t, p, m, hold_heading, omega })
    }

    pub fn duration_s(&self) -> f64 {
        self.t[self.t.len() - 1] - self.t[0]
    }

    /// Position, velocity and acceleration of the interpolant on interval `i` at `tau` in [0, 1].
    fn eval(&self, i: usize, tau: f64) -> ([f64; 2], [f64; 2], [f64; 2]) {
        let h = self.t[i + 1] - self.t[i];
        let (t2, t3) = (tau * tau, tau * tau * tau);
        let (h00, h10, h01, h11) = (2.0 * t3 - 3.0 * t2 + 1.0, t3 - 2.0 * t2 + tau, -2.0 * t3 + 3.0 * t2, t3 - t2);
        let (d00, d10, d01, d11) =
            (6.0 * t2 - 6.0 * tau, 3.0 * t2 - 4.0 * tau + 1.0, -6.0 * t2 + 6.0 * tau, 3.0 * t2 - 2.0 * tau);
        let (s00, s10, s01, s11) = (12.0 * tau - 6.0, 6.0 * tau - 4.0, -12.0 * tau + 6.0, 6.0 * tau - 2.0);
        let (p0, p1, m0, m1) = (self.p[i], self.p[i + 1], self.m[i], self.m[i + 1]);
        let mut pos = [0.0; 2];
        let mut vel = [0.0; 2];
        let mut acc = [0.0; 2];
        for k in 0..2 {
            pos[k] = h00 * p0[k] + h10 * h * m0[k] + h01 * p1[k] + h11 * h * m1[k];
            vel[k] = (d00 * p0[k] + d10 * h * m0[k] + d01 * p1[k] + d11 * h * m1[k]) / h;
            acc[k] = (s00 * p0[k] + s10 * h * m0[k] + s01 * p1[k] + s11 * h * m1[k]) / (h * h);
        }
        (pos, vel, acc)
    }

    pub fn reference(&self, t_s: f64) -> Reference {
        let n = self.t.len();
        let t = self.t[0] + t_s.clamp(0.0, self.duration_s());
        let i = self.t.partition_point(|&ti| ti <= t).saturating_sub(1).min(n - 2);
        let tau = ((t - self.t[i]) / (self.t[i + 1] - self.t[i])).clamp(0.0, 1.0);
        let (pos, vel, acc) = self.eval(i, tau);
        let speed = vel[0].hypot(vel[1]);
        let theta = if speed > HEADING_SPEED_EPS_MPS { vel[1].atan2(vel[0]) } else { self.hold_heading[i] };
        let pose = Pose::new(pos[0], pos[1], theta);
        if t_s >= self.duration_s() {
            // After the recording: hold the final pose at rest.
            return Reference { pose, v_mps: 0.0, omega_radps: 0.0, accel_mps2: 0.0 };
        }
        let omega = (1.0 - tau) * self.omega[i] + tau * self.omega[i + 1];
        let accel = if speed > HEADING_SPEED_EPS_MPS { (vel[0] * acc[0] + vel[1] * acc[1]) / speed } else { 0.0 };
        Reference { pose, v_mps: speed, omega_radps: omega, accel_mps2: accel }
    }

    /// The interpolant at four points per recorded interval.
    pub fn planned_path(&self) -> Vec<[f64; 2]> {
        let mut out = Vec::with_capacity(4 * self.t.len());
        for i in 0..self.t.len() - 1 {
            for j in 0..4 {
                out.push(self.eval(i, j as f64 / 4.0).0);
            }
        }
        out.push(self.p[self.p.len() - 1]);
        out
    }
}

/// Grid step of a [`Warp`] in recording time: at most this, and at least four steps per
/// recorded interval, so that the yaw rate inside every interval is seen.
const WARP_GRID_S: f64 = 0.005;
/// Largest change of a [`Warp`]'s pace per second (1/s): from the recording's pace to a
/// quarter of it in 1.5 s. A walker at 1.3 m/s slowing down for a sharp turn then brakes at
/// about 0.65 m/s^2, a firm but ordinary deceleration, and no faster than the pace itself
/// requires.
const WARP_PACE_CHANGE_PER_S: f64 = 0.5;

/// A time warp of a replay: the drive's clock `t` runs through the recording's clock `tau`
/// at the pace `g = dtau/dt` in (0, 1], so the robot goes where the recording went, at `g`
/// of its speed and yaw rate. `g <= w_max / |omega_r(tau)|` keeps the yaw rate within
/// `w_max`; `|dg/dt| <= WARP_PACE_CHANGE_PER_S` (by forward and backward passes on `g^2`,
/// which is then linear in `tau` between grid points, i.e. `dg/dt` constant) makes the robot
/// slow down before a sharp turn instead of at it. Pauses stay pauses.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Warp {
    /// Recording time since its start at each grid point, s.
    tau_s: Vec<f64>,
    /// Drive time at each grid point, s.
    t_s: Vec<f64>,
    /// Pace at each grid point.
    pace: Vec<f64>,
}

impl Warp {
    /// The warp keeping `path`'s yaw rate within `max_yaw_rate_radps`, or `None` when the
    /// recording never turns faster (then its own clock is kept, bit for bit).
    pub fn new(path: &ReplayPath, max_yaw_rate_radps: f64) -> Option<Self> {
        let t0 = path.t[0];
        let mut tau_s = Vec::new();
        for w in path.t.windows(2) {
            let steps = ((w[1] - w[0]) / WARP_GRID_S).ceil().max(4.0) as usize;
            for j in 0..steps {
                tau_s.push(w[0] - t0 + (w[1] - w[0]) * j as f64 / steps as f64);
            }
        }
        tau_s.push(path.duration_s());
        let point_cap: Vec<f64> = tau_s
            .iter()
            .map(|&tau| {
                let w = path.reference(tau).omega_radps.abs();
                if w > max_yaw_rate_radps { max_yaw_rate_radps / w } else { 1.0 }
            })
            .collect();
        if point_cap.iter().all(|&c| c == 1.0) {
            return None;
        }
        let n = tau_s.len();
        // The pace at a grid point also respects its neighbours' caps: between grid points the
        // pace is interpolated while the yaw rate may rise towards the next point's.
        let mut g2: Vec<f64> = (0..n)
            .map(|k| point_cap[k.saturating_sub(1)..(k + 2).min(n)].iter().fold(1.0f64, |a, &c| a.min(c)).powi(2))
            .collect();
        let two_a = 2.0 * WARP_PACE_CHANGE_PER_S;
        for k in 1..n {
            g2[k] = g2[k].min(g2[k - 1] + two_a * (tau_s[k] - tau_s[k - 1]));
        }
        for k in (0..n - 1).rev() {
            g2[k] = g2[k].min(g2[k + 1] + two_a * (tau_s[k + 1] - tau_s[k]));
        }
        let pace: Vec<f64> = g2.iter().map(|g| g.sqrt()).collect();
        let mut t_s = vec![0.0; n];
        for k in 1..n {
            // Constant dg/dt between grid points: dt = 2 dtau / (g_a + g_b).
            t_s[k] = t_s[k - 1] + 2.0 * (tau_s[k] - tau_s[k - 1]) / (pace[k - 1] + pace[k]);
        }
        Some(Self { tau_s, t_s, pace })
    }

    pub fn duration_s(&self) -> f64 {
        self.t_s[self.t_s.len() - 1]
    }

    /// `(tau, pace, d pace / dt)` at drive time `t_s` (clamped to the warp: at rest after it).
    pub fn at(&self, t_s: f64) -> (f64, f64, f64) {
        let n = self.t_s.len();
        if t_s >= self.duration_s() {
            return (self.tau_s[n - 1], self.pace[n - 1], 0.0);
        }
        let t = t_s.max(0.0);
        let k = self.t_s.partition_point(|&x| x <= t).saturating_sub(1).min(n - 2);
        let (g0, g1) = (self.pace[k], self.pace[k + 1]);
        let span = self.t_s[k + 1] - self.t_s[k];
        let c = (g1 - g0) / span;
        let dt = t - self.t_s[k];
        let tau = (self.tau_s[k] + g0 * dt + 0.5 * c * dt * dt).min(self.tau_s[k + 1]);
        (tau, g0 + c * dt, c)
    }
}
