//! Pose estimators over `p = [x, y, theta]`: the extended Kalman filter, the unscented Kalman
//! filter (Merwe scaled sigma points, matching FilterPy 1.4.5), and the non-Bayesian estimator
//! of thesis 4.1.3 (dead reckoning with covariance propagation (4.4), reset on pose fixes).
//!
//! All three share one interface through the [`Estimator`] enum (static dispatch). Every step
//! is transactional: when a step fails (non-finite result, covariance no longer positive
//! semi-definite, singular innovation covariance) it returns an [`EstimatorError`] and leaves
//! the estimate as it was, so a NaN never leaks into the state.

mod ukf;

pub use ukf::Ukf;

use crate::kinematics::{Body, OdometryInput};
use locus_sensors::MeasurementModel;
use locus_sensors::params::{self, ParamError};
use locus_sensors::reference::{Field, Section, Shape, Variant};
use locus_worlds::{Pose, wrap_angle};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Which estimator to run, with its parameters (the experiment schema's `estimator`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum EstimatorSpec {
    /// Extended Kalman filter (thesis 2.2.2), Joseph-form update.
    Ekf,
    /// Unscented Kalman filter with Merwe scaled sigma points (thesis Algorithm 3, FilterPy's
    /// `UnscentedKalmanFilter` + `MerweScaledSigmaPoints`).
    Ukf {
        /// Spread of the sigma points, `0 < alpha <= 1` (default 0.1, see
        /// [`EstimatorSpec::DEFAULT_ALPHA`]).
        #[serde(default = "default_alpha")]
        alpha: f64,
        /// Prior knowledge of the distribution; 2 is optimal for a Gaussian (default 2).
        #[serde(default = "default_beta")]
        beta: f64,
        /// Secondary scaling; `3 + kappa > 0` (default 0, FilterPy's documented choice).
        #[serde(default)]
        kappa: f64,
        /// Redraw sigma points from the predicted `(x, P)` before an update (`true`), or reuse
        /// the points propagated by the last predict (`false`, default). FilterPy 1.4.5, the
        /// released version, reuses the propagated points (the shortcut noted under thesis
        /// Algorithm 3); later FilterPy sources redraw.
        #[serde(default)]
        redraw_sigma_points: bool,
    },
    /// Non-Bayesian estimator (thesis 4.1.3): dead reckoning, reset to pose fixes.
    Nbe,
}

fn default_alpha() -> f64 {
    EstimatorSpec::DEFAULT_ALPHA
}

fn default_beta() -> f64 {
    2.0
}

impl EstimatorSpec {
    /// Default `alpha`: 0.1, the value of FilterPy's documentation and book examples. The
    /// often quoted 1e-3 (Wan & van der Merwe) gives a centre weight of about -1e6 for a 3-D
    /// state, so every mean and covariance loses about six significant digits to cancellation
    /// while the filter becomes practically an EKF; 0.1 keeps the weights at -99 / 16.7.
    pub const DEFAULT_ALPHA: f64 = 0.1;

    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "estimator",
        about: "A pose estimator fed with the robot's odometry: an entry of `estimators: [...]`.",
        shape: Shape::Variants(&[
            Variant::unit("Ekf", "Extended Kalman filter (thesis 2.2.2), Joseph-form update."),
            Variant::fields(
                "Ukf",
                &[
                    Field::with_default(
                        "alpha",
                        "number",
                        "",
                        "0.1",
                        "Spread of the sigma points, in (0, 1] (0.1: FilterPy's examples; 1e-3 loses six digits).",
                    ),
                    Field::with_default(
                        "beta",
                        "number",
                        "",
                        "2.0",
                        "Prior knowledge of the distribution; 2 is optimal for a Gaussian.",
                    ),
                    Field::with_default("kappa", "number", "", "0.0", "Secondary scaling; 3 + kappa > 0."),
                    Field::with_default(
                        "redraw_sigma_points",
                        "bool",
                        "",
                        "false",
                        "Redraw sigma points from the predicted (x, P) before an update (`false`: reuse the propagated ones, as FilterPy 1.4.5).",
                    ),
                ],
                "Unscented Kalman filter, Merwe scaled sigma points (thesis Algorithm 3; FilterPy 1.4.5); `Ukf()` for the defaults.",
            ),
            Variant::unit("Nbe", "Non-Bayesian estimator (thesis 4.1.3): dead reckoning, reset to pose fixes."),
        ]),
    };

    /// The UKF with every parameter at its default.
    pub fn ukf_default() -> Self {
        Self::Ukf { alpha: Self::DEFAULT_ALPHA, beta: 2.0, kappa: 0.0, redraw_sigma_points: false }
    }

    /// A short stable name: `"ekf"`, `"ukf"` or `"nbe"`.
    pub fn label(&self) -> String {
        match self {
            Self::Ekf => "ekf",
            Self::Ukf { .. } => "ukf",
            Self::Nbe => "nbe",
        }
        .to_string()
    }

    /// Checks the UKF parameters.
    pub fn validate(&self) -> Result<(), ParamError> {
        if let Self::Ukf { alpha, beta, kappa, .. } = *self {
            if !(alpha.is_finite() && alpha > 0.0 && alpha <= 1.0) {
                return Err(ParamError::new("alpha", format!("must be in (0, 1], got {alpha}")));
            }
            params::finite("beta", beta)?;
            params::finite("kappa", kappa)?;
            if 3.0 + kappa <= 0.0 {
                return Err(ParamError::new(
                    "kappa",
                    format!("must satisfy n + kappa > 0 (n = 3) for the sigma points to exist, got {kappa}"),
                ));
            }
        }
        Ok(())
    }
}

/// What an update did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UpdateOutcome {
    /// The measurement was fused; `nis` is the normalised innovation squared `y^T S^-1 y`.
    Fused {
        /// Normalised innovation squared (chi-square with `dim` dof for a consistent filter).
        nis: f64,
    },
    /// The NBE reset its estimate to a pose fix (thesis 4.1.3).
    Reset,
    /// The NBE ignored a measurement that is not a direct pose fix.
    Ignored,
}

/// Why an estimator step was refused. The estimate is unchanged after any error.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EstimatorError {
    /// The estimator specification is invalid.
    #[error("invalid estimator specification: {0}")]
    InvalidSpec(#[from] ParamError),
    /// An input (pose, odometry sample, measurement) is non-finite or otherwise unusable.
    #[error("{stage}: invalid input: {detail}")]
    InvalidInput {
        /// Which step (`new`, `reset`, `predict`, `update`).
        stage: &'static str,
        /// What was wrong.
        detail: String,
    },
    /// The step produced a non-finite state or covariance.
    #[error("{stage}: the {filter} produced a non-finite state or covariance")]
    NonFinite {
        /// Which step.
        stage: &'static str,
        /// Which estimator (`ekf`, `ukf`, `nbe`).
        filter: &'static str,
    },
    /// The covariance is not symmetric positive semi-definite.
    #[error("{stage}: covariance is not symmetric positive semi-definite (smallest eigenvalue {min_eigenvalue:e})")]
    NonPsdCovariance {
        /// Which step.
        stage: &'static str,
        /// The smallest eigenvalue of the (symmetrised) offending matrix.
        min_eigenvalue: f64,
    },
    /// The innovation covariance `S` is singular or not positive definite.
    #[error("{stage}: innovation covariance S is singular or not positive definite")]
    SingularInnovation {
        /// Which step.
        stage: &'static str,
    },
    /// A measurement vector or model output has the wrong size.
    #[error("update: {what} has size {got}, expected {expected} (model.dim())")]
    DimensionMismatch {
        /// Which quantity (`z`, `h(x)`, `jacobian`, `noise_covariance`).
        what: &'static str,
        /// The expected size.
        expected: usize,
        /// The size found.
        got: usize,
    },
}

/// Relative tolerance of the positive semi-definiteness checks: rounding in a 3x3 update is
/// ~1e-16 of the largest variance, so only a real loss of definiteness trips 1e-9.
const PSD_RELATIVE_TOL: f64 = 1e-9;

/// Returns `(p + p^T) / 2`.
pub(crate) fn symmetrise(p: &Matrix3<f64>) -> Matrix3<f64> {
    (p + p.transpose()) * 0.5
}

/// Checks that `p` is finite, symmetric and positive semi-definite (all principal minors >= 0
/// up to [`PSD_RELATIVE_TOL`]; cheap enough for the predict hot path).
pub(crate) fn check_covariance(
    p: &Matrix3<f64>,
    stage: &'static str,
    filter: &'static str,
) -> Result<(), EstimatorError> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err(EstimatorError::NonFinite { stage, filter });
    }
    let scale = p[(0, 0)].abs().max(p[(1, 1)].abs()).max(p[(2, 2)].abs());
    let tol = PSD_RELATIVE_TOL * scale;
    let asym = (p[(0, 1)] - p[(1, 0)]).abs().max((p[(0, 2)] - p[(2, 0)]).abs()).max((p[(1, 2)] - p[(2, 1)]).abs());
    let minors_ok = p[(0, 0)] >= -tol
        && p[(1, 1)] >= -tol
        && p[(2, 2)] >= -tol
        && p[(0, 0)] * p[(1, 1)] - p[(0, 1)] * p[(1, 0)] >= -tol * scale
        && p[(0, 0)] * p[(2, 2)] - p[(0, 2)] * p[(2, 0)] >= -tol * scale
        && p[(1, 1)] * p[(2, 2)] - p[(1, 2)] * p[(2, 1)] >= -tol * scale
        && p.determinant() >= -tol * scale * scale;
    if asym <= tol && minors_ok {
        Ok(())
    } else {
        let min_eigenvalue = symmetrise(p).symmetric_eigenvalues().min();
        Err(EstimatorError::NonPsdCovariance { stage, min_eigenvalue })
    }
}

fn check_pose(pose: &Pose, stage: &'static str) -> Result<(), EstimatorError> {
    if pose.is_finite() {
        Ok(())
    } else {
        Err(EstimatorError::InvalidInput { stage, detail: format!("pose is not finite: {pose:?}") })
    }
}

fn check_odometry(input: &OdometryInput) -> Result<(), EstimatorError> {
    if input.is_valid() {
        Ok(())
    } else {
        Err(EstimatorError::InvalidInput {
            stage: "predict",
            detail: format!("odometry sample must be finite with dt_s >= 0, got {input:?}"),
        })
    }
}

/// Checks `z` and `R` against `model.dim()` so that a mis-sized model or measurement is an
/// error, not a panic inside nalgebra.
/// Returns `(dim, R)`.
pub(crate) fn check_measurement(
    model: &dyn MeasurementModel,
    z: &DVector<f64>,
) -> Result<(usize, DMatrix<f64>), EstimatorError> {
    let m = model.dim();
    if z.len() != m {
        return Err(EstimatorError::DimensionMismatch { what: "z", expected: m, got: z.len() });
    }
    if !z.iter().all(|v| v.is_finite()) {
        return Err(EstimatorError::InvalidInput { stage: "update", detail: "measurement z is not finite".into() });
    }
    let r = model.noise_covariance();
    if r.nrows() != m || r.ncols() != m {
        return Err(EstimatorError::DimensionMismatch {
            what: "noise_covariance",
            expected: m,
            got: r.nrows().max(r.ncols()),
        });
    }
    Ok((m, r))
}

/// Mean and covariance of a Gaussian pose belief; shared by the EKF and the NBE.
#[derive(Clone, Debug, PartialEq)]
struct Belief {
    x: Vector3<f64>,
    p: Matrix3<f64>,
}

impl Belief {
    fn new(pose: &Pose, cov: &Matrix3<f64>, stage: &'static str, filter: &'static str) -> Result<Self, EstimatorError> {
        check_pose(pose, stage)?;
        check_covariance(cov, stage, filter)?;
        Ok(Self { x: Pose::new(pose.x_m, pose.y_m, pose.theta_rad).to_vector(), p: symmetrise(cov) })
    }

    /// Mean through `G`, covariance by (4.4).
    fn predict(&mut self, body: &Body, input: &OdometryInput, filter: &'static str) -> Result<(), EstimatorError> {
        check_odometry(input)?;
        let pose = Pose::from_vector(&self.x);
        let next = body.propagate(&pose, input);
        let (a, q) = body.linearize(&pose, input);
        let p = symmetrise(&(a * self.p * a.transpose() + q));
        if !next.is_finite() {
            return Err(EstimatorError::NonFinite { stage: "predict", filter });
        }
        check_covariance(&p, "predict", filter)?;
        self.x = next.to_vector();
        self.p = p;
        Ok(())
    }
}

/// Extended Kalman filter over `[x, y, theta]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Ekf {
    belief: Belief,
}

impl Ekf {
    fn update(&mut self, model: &dyn MeasurementModel, z: &DVector<f64>) -> Result<UpdateOutcome, EstimatorError> {
        let (m, r) = check_measurement(model, z)?;
        let x = self.belief.x;
        let h = model.predict(&x);
        if h.len() != m {
            return Err(EstimatorError::DimensionMismatch { what: "h(x)", expected: m, got: h.len() });
        }
        let hj = model.jacobian(&x);
        if hj.nrows() != m || hj.ncols() != 3 {
            return Err(EstimatorError::DimensionMismatch { what: "jacobian", expected: m, got: hj.nrows() });
        }
        let p = DMatrix::from_column_slice(3, 3, self.belief.p.as_slice());
        let hp = &hj * &p;
        let s = &hp * hj.transpose() + &r;
        let s = (&s + s.transpose()) * 0.5;
        let chol = nalgebra::Cholesky::new(s).ok_or(EstimatorError::SingularInnovation { stage: "update" })?;
        // K = P H^T S^-1, computed as (S^-1 H P)^T.
        let k = chol.solve(&hp).transpose();
        let y = model.residual(z, &h);
        let nis = y.dot(&chol.solve(&y));
        let dx = &k * &y;
        let mut x_new = x + Vector3::new(dx[0], dx[1], dx[2]);
        x_new[2] = wrap_angle(x_new[2]);
        // Joseph form: stays symmetric PSD under rounding, unlike (I - KH) P.
        let ikh = DMatrix::identity(3, 3) - &k * &hj;
        let p_new = &ikh * &p * ikh.transpose() + &k * &r * k.transpose();
        let p_new = symmetrise(&Matrix3::from_iterator(p_new.iter().copied()));
        if !x_new.iter().all(|v| v.is_finite()) || !nis.is_finite() {
            return Err(EstimatorError::NonFinite { stage: "update", filter: "ekf" });
        }
        check_covariance(&p_new, "update", "ekf")?;
        self.belief = Belief { x: x_new, p: p_new };
        Ok(UpdateOutcome::Fused { nis })
    }
}

/// Non-Bayesian estimator (thesis 4.1.3): dead reckoning with covariance propagation (4.4);
/// a direct pose fix replaces the estimate and its covariance (`P_k = N`), any other
/// measurement is ignored.
#[derive(Clone, Debug, PartialEq)]
pub struct Nbe {
    belief: Belief,
}

impl Nbe {
    fn update(&mut self, model: &dyn MeasurementModel, z: &DVector<f64>) -> Result<UpdateOutcome, EstimatorError> {
        let Some(n) = model.as_pose_fix() else {
            return Ok(UpdateOutcome::Ignored);
        };
        if z.len() != 3 {
            return Err(EstimatorError::DimensionMismatch { what: "z", expected: 3, got: z.len() });
        }
        let pose = Pose::new(z[0], z[1], z[2]);
        self.belief = Belief::new(&pose, &n, "update", "nbe")?;
        Ok(UpdateOutcome::Reset)
    }
}

/// One of the three estimators, dispatched statically.
// The UKF (sigma points kept for the update) is ~4x the EKF; it is stored inline anyway:
// estimators of many robots live in one Vec, and a Box would add a pointer chase to every
// predict on the hot path for ~330 bytes saved per EKF/NBE.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Estimator {
    /// Extended Kalman filter.
    Ekf(Ekf),
    /// Unscented Kalman filter.
    Ukf(Ukf),
    /// Non-Bayesian estimator.
    Nbe(Nbe),
}

impl Estimator {
    /// An estimator at `pose0` with covariance `cov0` (symmetric PSD). The heading is wrapped.
    pub fn new(spec: &EstimatorSpec, pose0: &Pose, cov0: &Matrix3<f64>) -> Result<Self, EstimatorError> {
        spec.validate()?;
        Ok(match *spec {
            EstimatorSpec::Ekf => Self::Ekf(Ekf { belief: Belief::new(pose0, cov0, "new", "ekf")? }),
            EstimatorSpec::Nbe => Self::Nbe(Nbe { belief: Belief::new(pose0, cov0, "new", "nbe")? }),
            EstimatorSpec::Ukf { alpha, beta, kappa, redraw_sigma_points } => {
                Self::Ukf(Ukf::new(alpha, beta, kappa, redraw_sigma_points, pose0, cov0)?)
            }
        })
    }

    /// `"ekf"`, `"ukf"` or `"nbe"`.
    pub fn label(&self) -> String {
        match self {
            Self::Ekf(_) => "ekf",
            Self::Ukf(_) => "ukf",
            Self::Nbe(_) => "nbe",
        }
        .to_string()
    }

    /// Time update with one odometry sample. EKF and NBE: `x = x + G(x, u)`,
    /// `P = A P A^T + B E B^T` (4.4). UKF: sigma points through [`Body::propagate`],
    /// circular mean of the heading, wrapped residuals, plus `Q = B E B^T` at the prior mean.
    pub fn predict(&mut self, body: &Body, input: &OdometryInput) -> Result<(), EstimatorError> {
        match self {
            Self::Ekf(f) => f.belief.predict(body, input, "ekf"),
            Self::Nbe(f) => f.belief.predict(body, input, "nbe"),
            Self::Ukf(f) => f.predict(body, input),
        }
    }

    /// Measurement update with `z` from `model`. The EKF linearises `model` at the estimate
    /// (Joseph-form covariance update); the UKF follows FilterPy (see [`Ukf`]); the NBE resets
    /// to a pose fix and ignores anything else.
    pub fn update(&mut self, model: &dyn MeasurementModel, z: &DVector<f64>) -> Result<UpdateOutcome, EstimatorError> {
        match self {
            Self::Ekf(f) => f.update(model, z),
            Self::Nbe(f) => f.update(model, z),
            Self::Ukf(f) => f.update(model, z),
        }
    }

    /// The current estimate (heading in (-pi, pi]).
    pub fn pose(&self) -> Pose {
        let x = match self {
            Self::Ekf(f) => f.belief.x,
            Self::Nbe(f) => f.belief.x,
            Self::Ukf(f) => f.state(),
        };
        Pose::from_vector(&x)
    }

    /// The current covariance of `[x, y, theta]`.
    pub fn covariance(&self) -> Matrix3<f64> {
        match self {
            Self::Ekf(f) => f.belief.p,
            Self::Nbe(f) => f.belief.p,
            Self::Ukf(f) => f.covariance(),
        }
    }

    /// Replaces the estimate (e.g. a re-initialisation); the estimator keeps its parameters.
    pub fn reset(&mut self, pose: &Pose, cov: &Matrix3<f64>) -> Result<(), EstimatorError> {
        match self {
            Self::Ekf(f) => f.belief = Belief::new(pose, cov, "reset", "ekf")?,
            Self::Nbe(f) => f.belief = Belief::new(pose, cov, "reset", "nbe")?,
            Self::Ukf(f) => f.reset(pose, cov)?,
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
