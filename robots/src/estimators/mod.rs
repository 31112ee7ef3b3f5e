//! Pose estimators over `p = [x, y, theta]`: the extended Kalman filter, the unscented Kalman
//! filter (Merwe scaled sigma points, matching FilterPy 1.4.5), and the non-Bayesian estimator
//! of thesis 4.1.3 (dead reckoning with covariance propagation (4.4), reset on pose fixes).
//!
//! All three share one interface through the [`Estimator`] enum (static dispatch). Every step
//! is transactional: when a step fails (an invalid input, a non-finite result, a covariance or
//! innovation covariance beyond repair) it returns an [`EstimatorError`] and leaves the
//! estimate as it was, so a NaN never leaks into the state.
//!
//! Numerics. After every predict and update the new covariance is symmetrised (exactly
//! symmetric by construction) and checked to be positive semi-definite to 1e-9 of each
//! variance (`is_psd`: its correlation matrix, a 3x3 `L D L^T`). A covariance that fails is
//! not an error but projected back (eigenvalues of the correlation matrix clipped to 1e-9),
//! and an innovation covariance `S` that is not positive definite has its predicted part
//! `S - R` projected the same way; both are counted per estimator ([`Estimator::repairs`],
//! [`Repairs`]) for the run's report. Neither happens in a well-posed filter: the property
//! test `robots/tests/numerics.rs` (10^7 steps of abuse) finds them only for measurements
//! more precise than 1e-8 against a far wider prior, and for the UKF with a heading variance
//! above 1 rad^2.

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

/// Tolerance of the positive semi-definiteness checks, relative to each variance: a
/// covariance passes when its correlation matrix `D^-1/2 P D^-1/2` (`D = diag P`) has no
/// eigenvalue below `-PSD_RELATIVE_TOL`. Relative to each variance rather than to the largest
/// one: a filter that knows its position to 1e-6 m^2 and its heading to 1 rad^2 must not pass
/// a position block that is indefinite by 1e-9 m^2, which a tolerance on the largest variance
/// would accept (and the next update's `S = H P H^T + R` with a tiny `R` would then fail).
pub(crate) const PSD_RELATIVE_TOL: f64 = 1e-9;

/// Smallest eigenvalue, in correlation space, that a repair leaves: far enough above the
/// check's `-PSD_RELATIVE_TOL` that rounding in the reconstruction cannot fail it again, small
/// enough to change nothing a metric can see.
const REPAIR_FLOOR: f64 = 1e-9;

/// How often an estimator's numerics needed a repair (see [`Estimator::repairs`]). Counted
/// for each step that kept its result: a refused step (an [`EstimatorError`]) counts nothing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Repairs {
    /// Steps whose new covariance `P` was not positive semi-definite (to
    /// `PSD_RELATIVE_TOL` = 1e-9 of each variance) and was projected back: its correlation
    /// matrix's eigenvalues clipped to 1e-9. Rounding in the UKF's `P - K S K^T` after a
    /// measurement far more precise than the prior, and the UKF's negative centre weight when
    /// the sigma points of a very uncertain heading fan out along an arc.
    pub covariance: u64,
    /// Updates whose innovation covariance `S` was not positive definite: its predicted part
    /// `S - R` was projected onto the positive semi-definite matrices (in correlation space,
    /// eigenvalues clipped to 1e-9) before the gain, so `S >= R` again.
    pub innovation: u64,
}

impl Repairs {
    /// Both kinds together.
    pub fn total(&self) -> u64 {
        self.covariance + self.innovation
    }
}

/// Returns `(p + p^T) / 2`.
pub(crate) fn symmetrise(p: &Matrix3<f64>) -> Matrix3<f64> {
    (p + p.transpose()) * 0.5
}

/// True when the finite, symmetric `p` is positive semi-definite to [`PSD_RELATIVE_TOL`] of
/// each variance: no negative variance, zero covariances on a zero variance, and the
/// correlation matrix `C = D^-1/2 p D^-1/2` plus `PSD_RELATIVE_TOL * I` positive definite.
/// That matrix is congruent to `p + PSD_RELATIVE_TOL * D`, whose `L D L^T` pivots are tested
/// instead (no square roots; a zero variance, its row zero, is decoupled as a unit pivot):
/// three divisions and a dozen flops, cheap enough for every step.
pub(crate) fn is_psd(p: &Matrix3<f64>) -> bool {
    let mut diag = [0.0; 3];
    for (i, d) in diag.iter_mut().enumerate() {
        let v = p[(i, i)];
        if v.is_nan() || v < 0.0 {
            return false;
        }
        if v > 0.0 {
            *d = v * (1.0 + PSD_RELATIVE_TOL);
        } else if (0..3).any(|j| p[(i, j)] != 0.0) {
            return false;
        } else {
            *d = 1.0;
        }
    }
    let (l10, l20) = (p[(1, 0)] / diag[0], p[(2, 0)] / diag[0]);
    let d1 = diag[1] - l10 * p[(1, 0)];
    // NaN fails too.
    if d1.is_nan() || d1 <= 0.0 {
        return false;
    }
    let e21 = p[(2, 1)] - l20 * p[(1, 0)];
    let d2 = diag[2] - l20 * p[(2, 0)] - e21 * e21 / d1;
    d2 > 0.0
}

/// Checks that `p` (a given covariance: a start, a reset, a pose fix) is finite, symmetric to
/// [`PSD_RELATIVE_TOL`] of its largest variance and positive semi-definite ([`is_psd`]).
pub(crate) fn check_covariance(
    p: &Matrix3<f64>,
    stage: &'static str,
    filter: &'static str,
) -> Result<(), EstimatorError> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err(EstimatorError::NonFinite { stage, filter });
    }
    let scale = p[(0, 0)].abs().max(p[(1, 1)].abs()).max(p[(2, 2)].abs());
    let asym = (p[(0, 1)] - p[(1, 0)]).abs().max((p[(0, 2)] - p[(2, 0)]).abs()).max((p[(1, 2)] - p[(2, 1)]).abs());
    let sym = symmetrise(p);
    if asym <= PSD_RELATIVE_TOL * scale && is_psd(&sym) {
        Ok(())
    } else {
        Err(EstimatorError::NonPsdCovariance { stage, min_eigenvalue: sym.symmetric_eigenvalues().min() })
    }
}

/// Admits `p`, the symmetrised covariance a step computed: as it is when it is positive
/// semi-definite ([`is_psd`]), else projected back ([`project_psd`]) and counted in
/// `repairs`. Refused (and nothing counted) when it is not finite or cannot be repaired.
pub(crate) fn admit_covariance(
    p: Matrix3<f64>,
    stage: &'static str,
    filter: &'static str,
    repairs: &mut Repairs,
) -> Result<Matrix3<f64>, EstimatorError> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err(EstimatorError::NonFinite { stage, filter });
    }
    if is_psd(&p) {
        return Ok(p);
    }
    repair_covariance(&p, stage, repairs)
}

/// The repair of [`admit_covariance`], out of line: it almost never runs.
#[cold]
#[inline(never)]
fn repair_covariance(
    p: &Matrix3<f64>,
    stage: &'static str,
    repairs: &mut Repairs,
) -> Result<Matrix3<f64>, EstimatorError> {
    match project_psd(p) {
        Some(q) if is_psd(&q) => {
            repairs.covariance += 1;
            Ok(q)
        }
        _ => Err(EstimatorError::NonPsdCovariance { stage, min_eigenvalue: p.symmetric_eigenvalues().min() }),
    }
}

/// The symmetric `p` made positive semi-definite in correlation space: with `s_i =
/// sqrt(|p_ii|)`, the eigenvalues of `C = p_ij / (s_i s_j)` are clipped to [`REPAIR_FLOOR`]
/// and `s_i s_j C'_ij` returned (symmetrised). Scaling by each variance first keeps a tiny
/// variance tiny (clipping `p` itself would lift it to a floor set by the largest one); a
/// negative variance keeps its magnitude as its scale. An axis whose variance is exactly zero
/// keeps zero covariances. `None` if the result is not finite.
fn project_psd(p: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let sd = Vector3::from_fn(|i, _| p[(i, i)].abs().sqrt());
    let c = Matrix3::from_fn(|i, j| if sd[i] > 0.0 && sd[j] > 0.0 { p[(i, j)] / (sd[i] * sd[j]) } else { 0.0 });
    let eig = symmetrise(&c).symmetric_eigen();
    let clipped = eig.eigenvalues.map(|l| l.max(REPAIR_FLOOR));
    let c = eig.eigenvectors * Matrix3::from_diagonal(&clipped) * eig.eigenvectors.transpose();
    let q = symmetrise(&Matrix3::from_fn(|i, j| c[(i, j)] * sd[i] * sd[j]));
    q.iter().all(|v| v.is_finite()).then_some(q)
}

/// The innovation covariance `s` (symmetric, `m x m`, not positive definite) repaired: its
/// predicted part `Pzz = s - r` projected onto the positive semi-definite matrices in the
/// correlation space of `S` (scales `sqrt(|Pzz_ii| + r_ii)`, eigenvalues clipped to
/// [`REPAIR_FLOOR`]), then `r` added back, so that `S >= R` as in exact arithmetic (the
/// filter never trusts a measurement beyond its noise). Scaling by `S`'s diagonal rather than
/// `Pzz`'s keeps a component whose predicted variance is rounding noise (a perfectly known
/// direction) from blowing up the correlations. The two UKF update paths and the EKF share it
/// (bit-identical results on either path). `None` when nothing positive definite comes out
/// (e.g. zero prior and zero noise along a measured direction).
pub(crate) fn repair_innovation(s: &DMatrix<f64>, r: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let m = s.nrows();
    let pzz = s - r;
    let sd = DVector::from_fn(m, |i, _| (pzz[(i, i)].abs() + r[(i, i)].max(0.0)).sqrt());
    let c = DMatrix::from_fn(m, m, |i, j| if sd[i] > 0.0 && sd[j] > 0.0 { pzz[(i, j)] / (sd[i] * sd[j]) } else { 0.0 });
    let c = (&c + c.transpose()) * 0.5;
    let eig = c.symmetric_eigen();
    let clipped = eig.eigenvalues.map(|l| l.max(REPAIR_FLOOR));
    let c = &eig.eigenvectors * DMatrix::from_diagonal(&clipped) * eig.eigenvectors.transpose();
    let fixed = DMatrix::from_fn(m, m, |i, j| c[(i, j)] * sd[i] * sd[j]) + r;
    let fixed = (&fixed + fixed.transpose()) * 0.5;
    (fixed.iter().all(|v| v.is_finite()) && nalgebra::Cholesky::new(fixed.clone()).is_some()).then_some(fixed)
}

/// The Cholesky factor of the symmetric innovation covariance `s`, repairing `s` first
/// ([`repair_innovation`], counted in `repairs`) when it is not positive definite. Returns
/// the factor and the `S` it factors.
fn factor_innovation(
    s: DMatrix<f64>,
    r: &DMatrix<f64>,
    repairs: &mut Repairs,
) -> Result<(nalgebra::Cholesky<f64, nalgebra::Dyn>, DMatrix<f64>), EstimatorError> {
    if let Some(chol) = nalgebra::Cholesky::new(s.clone()) {
        return Ok((chol, s));
    }
    repair_and_factor_innovation(&s, r, repairs)
}

/// The repair of [`factor_innovation`], out of line: it almost never runs.
#[cold]
#[inline(never)]
fn repair_and_factor_innovation(
    s: &DMatrix<f64>,
    r: &DMatrix<f64>,
    repairs: &mut Repairs,
) -> Result<(nalgebra::Cholesky<f64, nalgebra::Dyn>, DMatrix<f64>), EstimatorError> {
    let fixed = repair_innovation(s, r).ok_or(EstimatorError::SingularInnovation { stage: "update" })?;
    let chol = nalgebra::Cholesky::new(fixed.clone()).ok_or(EstimatorError::SingularInnovation { stage: "update" })?;
    repairs.innovation += 1;
    Ok((chol, fixed))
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
    /// Repairs so far (kept across resets).
    repairs: Repairs,
}

impl Belief {
    fn new(pose: &Pose, cov: &Matrix3<f64>, stage: &'static str, filter: &'static str) -> Result<Self, EstimatorError> {
        check_pose(pose, stage)?;
        check_covariance(cov, stage, filter)?;
        Ok(Self {
            x: Pose::new(pose.x_m, pose.y_m, pose.theta_rad).to_vector(),
            p: symmetrise(cov),
            repairs: Repairs::default(),
        })
    }

    /// Replaces the estimate, keeping the repair counts.
    fn reset(
        &mut self,
        pose: &Pose,
        cov: &Matrix3<f64>,
        stage: &'static str,
        filter: &'static str,
    ) -> Result<(), EstimatorError> {
        let repairs = self.repairs;
        *self = Self { repairs, ..Self::new(pose, cov, stage, filter)? };
        Ok(())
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
        let mut repairs = self.repairs;
        self.p = admit_covariance(p, "predict", filter, &mut repairs)?;
        self.x = next.to_vector();
        self.repairs = repairs;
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
        let mut repairs = self.belief.repairs;
        let (chol, _) = factor_innovation(s, &r, &mut repairs)?;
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
        let p_new = admit_covariance(p_new, "update", "ekf", &mut repairs)?;
        self.belief = Belief { x: x_new, p: p_new, repairs };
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
        self.belief.reset(&pose, &n, "update", "nbe")?;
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

    /// How often its numerics needed a repair so far (see [`Repairs`]); kept across resets.
    pub fn repairs(&self) -> Repairs {
        match self {
            Self::Ekf(f) => f.belief.repairs,
            Self::Nbe(f) => f.belief.repairs,
            Self::Ukf(f) => f.repairs(),
        }
    }

    /// Replaces the estimate (e.g. a re-initialisation); the estimator keeps its parameters.
    pub fn reset(&mut self, pose: &Pose, cov: &Matrix3<f64>) -> Result<(), EstimatorError> {
        match self {
            Self::Ekf(f) => f.belief.reset(pose, cov, "reset", "ekf")?,
            Self::Nbe(f) => f.belief.reset(pose, cov, "reset", "nbe")?,
            Self::Ukf(f) => f.reset(pose, cov)?,
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
