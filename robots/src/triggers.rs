//! Measurement triggers: when should a robot ask its infrastructure (UWB ranging) for a fix?
//!
//! Thesis chapter 6 samples the expensive exteroceptive sensor only when the stochastic
//! guarantee `Pr[ ||e_xy|| < lambda ] >= psi` (6.2)/(6.13) is about to be lost, instead of at a
//! fixed rate dimensioned for the worst motion. Three policies are offered:
//!
//! - [`TriggerSpec::Periodic`]: a fixed rate, the baseline;
//! - [`TriggerSpec::Guarantee`]: the thesis's adaptive policy, requesting a measurement when the
//!   probability forecast for the next estimator step falls below `psi`;
//! - [`TriggerSpec::Eigen`]: the state-of-the-art comparison of thesis 6.5 (ref. [49]): the
//!   major semi-axis of the ellipse holding probability `psi` must stay below `lambda`.
//!
//! A trigger is evaluated once per estimator step (encoder sample). The forecast uses the
//! linearised covariance propagation (4.4) with the latest odometry reading standing in for
//! the next one: the robot does not know its next input, and over one encoder period (tens of
//! milliseconds) it changes little.

use crate::kinematics::{Body, OdometryInput};
use crate::metrics::{eigen_radius, position_block, prob_within_radius, prob_within_radius_at_least};
use locus_sensors::params::{self, ParamError};
use locus_worlds::Pose;
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// A measurement-trigger policy (the experiment schema's `trigger`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum TriggerSpec {
    /// A measurement every `1 / f_hz` seconds.
    Periodic {
        /// Rate, Hz (> 0, at most 1 kHz).
        f_hz: f64,
    },
    /// Measure when `Pr[ ||e_xy|| < lambda_m ]` (6.13) would fall below `psi` at the next step.
    Guarantee {
        /// Radius of the guarantee, m (> 0).
        lambda_m: f64,
        /// Required probability, in (0, 1).
        psi: f64,
    },
    /// Measure when the major semi-axis of the `psi` ellipse would exceed `lambda_m` at the
    /// next step (thesis ref. [49]).
    Eigen {
        /// Bound on the semi-axis, m (> 0).
        lambda_m: f64,
        /// Probability held by the ellipse, in (0, 1).
        psi: f64,
    },
}

/// The fastest periodic trigger accepted: faster than any UWB round of five exchanges can run.
const MAX_PERIODIC_HZ: f64 = 1000.0;

impl TriggerSpec {
    /// Checks the parameters (field names as in the schema).
    pub fn validate(&self) -> Result<(), ParamError> {
        match *self {
            Self::Periodic { f_hz } => {
                params::positive("f_hz", f_hz)?;
                if f_hz > MAX_PERIODIC_HZ {
                    return Err(ParamError::new("f_hz", format!("must be at most {MAX_PERIODIC_HZ} Hz, got {f_hz}")));
                }
            }
            Self::Guarantee { lambda_m, psi } | Self::Eigen { lambda_m, psi } => {
                params::positive("lambda_m", lambda_m)?;
                if !(psi > 0.0 && psi < 1.0) {
                    return Err(ParamError::new("psi", format!("must be in (0, 1), got {psi}")));
                }
            }
        }
        Ok(())
    }

    /// `"periodic"`, `"guarantee"` or `"eigen"`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Periodic { .. } => "periodic",
            Self::Guarantee { .. } => "guarantee",
            Self::Eigen { .. } => "eigen",
        }
    }

    /// The period of a periodic trigger in ns (at least 1).
    fn period_ns(f_hz: f64) -> u64 {
        ((1e9 / f_hz).round() as u64).max(1)
    }
}

/// What a trigger decided at one estimator step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// Ask for a measurement now.
    pub request: bool,
    /// The criterion at the next step, from the forecast covariance: for a guarantee trigger
    /// `Pr[ ||e_xy|| < lambda ]`, or the certified bound that settled the decision without the
    /// quadrature (a lower bound of at least `psi` when no measurement is asked, an upper bound
    /// below `psi` when one is; see [`prob_within_radius_at_least`]); the major semi-axis of
    /// the `psi` ellipse (m) for an eigen trigger; NaN for a periodic one. (Only what the
    /// decision needs is computed: the trigger runs for every robot at every encoder sample.)
    pub forecast: f64,
}

/// A trigger's state during a run.
#[derive(Clone, Debug, PartialEq)]
pub struct Trigger {
    spec: TriggerSpec,
    /// Next due time of a periodic trigger, ns.
    next_due_ns: u64,
}

impl Trigger {
    /// A trigger following `spec`; a periodic one first fires one period after `t = 0`.
    pub fn new(spec: TriggerSpec) -> Self {
        Self::with_phase(spec, 0.0)
    }

    /// Like [`Trigger::new`], but a periodic trigger's schedule is shifted by `phase` periods
    /// (in `[0, 1)`): robots whose clocks are not synchronised do not all sample at the same
    /// instants. Covariance-based triggers ignore it.
    pub fn with_phase(spec: TriggerSpec, phase: f64) -> Self {
        let next_due_ns = match spec {
            TriggerSpec::Periodic { f_hz } => {
                let period = TriggerSpec::period_ns(f_hz);
                period + (phase.clamp(0.0, 1.0) * period as f64) as u64
            }
            _ => 0,
        };
        Self { spec, next_due_ns }
    }

    /// The policy.
    pub fn spec(&self) -> &TriggerSpec {
        &self.spec
    }

    /// Decides at an estimator step at `t_ns`, given the estimate after this step's prediction
    /// (`pose`, `cov`) and the odometry reading just used (`last_input`), which stands in for
    /// the next one in the forecast. A periodic trigger fires at the first step at or after
    /// each due time (so its mean rate is exact even when the period is not a multiple of the
    /// encoder period) and skips due times it slept through.
    pub fn decide(
        &mut self,
        t_ns: u64,
        body: &Body,
        pose: &Pose,
        cov: &Matrix3<f64>,
        last_input: &OdometryInput,
    ) -> Decision {
        match self.spec {
            TriggerSpec::Periodic { f_hz } => {
                let request = t_ns >= self.next_due_ns;
                if request {
                    let period = TriggerSpec::period_ns(f_hz);
                    // Skip to the first due time after now.
                    let missed = (t_ns - self.next_due_ns) / period + 1;
                    self.next_due_ns += missed * period;
                }
                Decision { request, forecast: f64::NAN }
            }
            TriggerSpec::Guarantee { lambda_m, psi } => {
                let cov_xy = position_block(&forecast(body, pose, cov, last_input));
                // Most samples are far from psi: a certified bound settles them, and only the
                // others pay for the quadrature (which takes the same decision on the former).
                let bounded = prob_within_radius_at_least(&cov_xy, lambda_m, psi);
                let auditing = audit::enabled();
                if let (Some((holds, bound)), false) = (bounded, auditing) {
                    return Decision { request: !holds, forecast: bound };
                }
                let next = prob_within_radius(&cov_xy, lambda_m);
                // A NaN (broken covariance) asks for a measurement: that is the safe side.
                let request = next.is_nan() || next < psi;
                if auditing {
                    audit::record(bounded.map(|(holds, _)| !holds), request);
                }
                Decision { request, forecast: next }
            }
            TriggerSpec::Eigen { lambda_m, psi } => {
                let axis = eigen_radius(&position_block(&forecast(body, pose, cov, last_input)), psi);
                Decision { request: axis.is_nan() || axis > lambda_m, forecast: axis }
            }
        }
    }
}

/// A process-wide audit of the guarantee trigger's certified bounds, for tests: while it is
/// on, every guarantee decision also evaluates the quadrature, takes the quadrature's
/// decision, and counts how many decisions the bound alone would have settled and whether any
/// of those disagreed. It changes no decision (a disagreement is counted, not acted on), and
/// costs nothing but one relaxed load per decision while off.
///
/// The switch and the counts are global: one audit at a time per process (a test binary that
/// audits should run nothing else that decides guarantee triggers concurrently).
pub mod audit {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

    static ENABLED: AtomicBool = AtomicBool::new(false);
    static DECISIONS: AtomicU64 = AtomicU64::new(0);
    static SETTLED: AtomicU64 = AtomicU64::new(0);
    static MISMATCHES: AtomicU64 = AtomicU64::new(0);

    /// Guarantee decisions counted by an audit.
    #[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
    pub struct Counts {
        /// Guarantee decisions taken.
        pub decisions: u64,
        /// Of those, settled by the certified bound alone (no quadrature needed).
        pub settled_by_bound: u64,
        /// Settled decisions that disagree with the quadrature's (must be 0).
        pub mismatches: u64,
    }

    /// Zeroes the counts and turns the audit on.
    pub fn start() {
        DECISIONS.store(0, Ordering::SeqCst);
        SETTLED.store(0, Ordering::SeqCst);
        MISMATCHES.store(0, Ordering::SeqCst);
        ENABLED.store(true, Ordering::SeqCst);
    }

    /// Turns the audit off and returns its counts.
    pub fn stop() -> Counts {
        ENABLED.store(false, Ordering::SeqCst);
        Counts {
            decisions: DECISIONS.load(Ordering::SeqCst),
            settled_by_bound: SETTLED.load(Ordering::SeqCst),
            mismatches: MISMATCHES.load(Ordering::SeqCst),
        }
    }

    pub(super) fn enabled() -> bool {
        ENABLED.load(Ordering::Relaxed)
    }

    /// One decision: the bound's request (if it settled one) and the quadrature's.
    pub(super) fn record(bounded_request: Option<bool>, exact_request: bool) {
        DECISIONS.fetch_add(1, Ordering::Relaxed);
        if let Some(request) = bounded_request {
            SETTLED.fetch_add(1, Ordering::Relaxed);
            if request != exact_request {
                MISMATCHES.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// `A P A^T + B E B^T` (4.4): the covariance one step ahead with `input` as the next reading.
pub fn forecast(body: &Body, pose: &Pose, cov: &Matrix3<f64>, input: &OdometryInput) -> Matrix3<f64> {
    // Linearised at the current estimate, as the EKF prediction of the next step would be.
    let (a, q) = body.linearize(pose, input);
    a * cov * a.transpose() + q
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Unicycle;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn body(k: f64) -> Body {
        Body::Unicycle(Unicycle {
            wheel_radius_left_m: 0.05,
            wheel_radius_right_m: 0.05,
            track_width_m: 0.5,
            k_left_sqrt_m: k,
            k_right_sqrt_m: k,
            encoder_ticks_per_rev: None,
            max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
            max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
        })
    }

    /// Steps of a straight run at 1 m/s with 50 Hz encoders until the trigger fires,
    /// propagating the covariance exactly like the forecast (so the count is deterministic).
    fn steps_to_trigger(spec: TriggerSpec, k: f64) -> usize {
        let b = body(k);
        let mut t = Trigger::new(spec);
        let input = OdometryInput::Wheels { left_m: 0.02, right_m: 0.02 };
        let mut pose = Pose::new(0.0, 0.0, 0.0);
        let mut cov = Matrix3::from_diagonal(&nalgebra::Vector3::new(1e-4, 1e-4, 1e-4));
        for step in 1..100_000 {
            let (a, q) = b.linearize(&pose, &input);
            cov = a * cov * a.transpose() + q;
            pose = b.propagate(&pose, &input);
            if t.decide(step as u64 * 20_000_000, &b, &pose, &cov, &input).request {
                return step;
            }
        }
        panic!("never triggered");
    }

    #[test]
    fn guarantee_fires_before_the_bound_is_lost() {
        let b = body(0.004);
        let input = OdometryInput::Wheels { left_m: 0.02, right_m: 0.02 };
        let mut t = Trigger::new(TriggerSpec::Guarantee { lambda_m: 0.2, psi: 0.75 });
        let mut pose = Pose::new(0.0, 0.0, 0.0);
        let mut cov = Matrix3::from_diagonal(&nalgebra::Vector3::new(1e-4, 1e-4, 1e-4));
        loop {
            let (a, q) = b.linearize(&pose, &input);
            cov = a * cov * a.transpose() + q;
            pose = b.propagate(&pose, &input);
            let d = t.decide(0, &b, &pose, &cov, &input);
            let now = prob_within_radius(&position_block(&cov), 0.2);
            // The current step still holds the guarantee whenever the trigger has not fired before.
            assert!(now >= 0.75, "guarantee lost before the trigger: {now}");
            if d.request {
                assert!(d.forecast < 0.75);
                break;
            }
        }
    }

    #[test]
    fn noisier_odometry_triggers_sooner_and_eigen_is_more_conservative() {
        let g = TriggerSpec::Guarantee { lambda_m: 0.3, psi: 0.8 };
        let e = TriggerSpec::Eigen { lambda_m: 0.3, psi: 0.8 };
        assert!(steps_to_trigger(g, 0.04) < steps_to_trigger(g, 0.004));
        // The psi-ellipse's major axis exceeds lambda before the disc of radius lambda loses
        // probability psi (the disc contains more than the ellipse's probability when the
        // ellipse fits inside it), so the eigen criterion fires first (thesis Fig. 6.9).
        assert!(steps_to_trigger(e, 0.004) < steps_to_trigger(g, 0.004));
    }

    /// A random symmetric positive definite covariance: position variances over three decades,
    /// any elongation up to 1e4 and orientation, a correlated heading.
    fn random_covariance(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
        let u: [f64; 5] = std::array::from_fn(|_| rng.random::<f64>());
        let major = 10f64.powf(-5.0 + 3.0 * u[0]);
        let minor = major * 10f64.powf(-4.0 * u[1]);
        let (s, c) = (u[2] * std::f64::consts::PI).sin_cos();
        let r = nalgebra::Matrix2::new(c, -s, s, c);
        let xy = r * nalgebra::Matrix2::new(major, 0.0, 0.0, minor) * r.transpose();
        let var_theta = 10f64.powf(-5.0 + 3.0 * u[3]);
        // A cross term of at most half the correlation that keeps the matrix definite.
        let cross = (u[4] - 0.5) * (minor * var_theta).sqrt();
        Matrix3::new(xy[(0, 0)], xy[(0, 1)], cross, xy[(1, 0)], xy[(1, 1)], 0.0, cross, 0.0, var_theta)
    }

    #[test]
    fn bounded_guarantee_decisions_equal_the_quadrature_over_long_random_sequences() {
        // Dead reckoning with random wheel readings, and random "fixes" that replace the
        // covariance (at the trigger's requests, and at random): the trigger's decision (bound
        // first, quadrature when the bound cannot tell) against the quadrature at every step.
        let bodies = [body(0.004), body(0.04), Body::FriWalk(crate::kinematics::FriWalk::default())];
        let specs = [(0.2, 0.75), (0.05, 0.9), (0.5, 0.5), (0.1, 0.999)];
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        let (mut steps, mut settled, mut requests) = (0usize, 0usize, 0usize);
        for b in &bodies {
            for &(lambda_m, psi) in &specs {
                let mut trigger = Trigger::new(TriggerSpec::Guarantee { lambda_m, psi });
                let mut pose = Pose::new(0.0, 0.0, 0.0);
                let mut cov = random_covariance(&mut rng);
                for _ in 0..20_000 {
                    let input = match b {
                        Body::Unicycle(_) => OdometryInput::Wheels {
                            left_m: 0.03 * rng.random::<f64>(),
                            right_m: 0.03 * rng.random::<f64>(),
                        },
                        Body::FriWalk(_) => OdometryInput::Velocity {
                            v_mps: rng.random::<f64>(),
                            omega_radps: rng.random::<f64>() - 0.5,
                            dt_s: 0.2,
                        },
                    };
                    let (a, q) = b.linearize(&pose, &input);
                    cov = a * cov * a.transpose() + q;
                    pose = b.propagate(&pose, &input);
                    let d = trigger.decide(0, b, &pose, &cov, &input);
                    let cov_xy = position_block(&forecast(b, &pose, &cov, &input));
                    let exact = prob_within_radius(&cov_xy, lambda_m);
                    assert_eq!(d.request, exact.is_nan() || exact < psi, "cov {cov_xy:?}: {exact} vs psi {psi}");
                    steps += 1;
                    settled +=
                        usize::from(crate::metrics::prob_within_radius_at_least(&cov_xy, lambda_m, psi).is_some());
                    requests += usize::from(d.request);
                    if (d.request && rng.random::<f64>() < 0.9) || rng.random::<f64>() < 0.01 {
                        cov = random_covariance(&mut rng);
                    }
                }
            }
        }
        // Not vacuous: the guarantee is lost thousands of times (each a crossing of psi, where
        // the bound is tightest), and the bound settles most steps (the rest went through the
        // quadrature and were compared too).
        assert!(requests > 5000 && requests < steps / 2, "{requests} requests in {steps}");
        assert!(settled > steps * 9 / 10, "the bound settled only {settled} of {steps}");
    }

    #[test]
    fn periodic_keeps_its_mean_rate_on_a_coarser_step_grid() {
        let b = body(0.004);
        let input = OdometryInput::Wheels { left_m: 0.0, right_m: 0.0 };
        let cov = Matrix3::identity();
        let mut t = Trigger::new(TriggerSpec::Periodic { f_hz: 0.8 });
        let fired =
            (1..=5000u64).filter(|k| t.decide(k * 20_000_000, &b, &Pose::default(), &cov, &input).request).count();
        // 100 s at 0.8 Hz: due every 1.25 s, which is not a multiple of the 20 ms step; 80 requests
        // exactly (the first at 1.25 s, the last at 100 s).
        assert_eq!(fired, 80);
    }

    #[test]
    fn validation_names_the_field() {
        assert_eq!(TriggerSpec::Guarantee { lambda_m: 0.2, psi: 1.0 }.validate().unwrap_err().field, "psi");
        assert_eq!(TriggerSpec::Eigen { lambda_m: -0.2, psi: 0.5 }.validate().unwrap_err().field, "lambda_m");
        assert_eq!(TriggerSpec::Periodic { f_hz: 0.0 }.validate().unwrap_err().field, "f_hz");
        assert!(TriggerSpec::Periodic { f_hz: 2.0 }.validate().is_ok());
    }
}
