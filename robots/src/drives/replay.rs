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
