//! The unscented Kalman filter (thesis Algorithm 3) with Merwe scaled sigma points, written to
//! reproduce FilterPy 1.4.5's `UnscentedKalmanFilter` + `MerweScaledSigmaPoints` operation by
//! operation (same weights, same Cholesky convention, same summation order), so that the
//! replay of `tests/data/filterpy_ukf.json` agrees to 1e-9.

use super::{
    EstimatorError, EstimatorSpec, UpdateOutcome, check_covariance, check_measurement, check_odometry, check_pose,
    symmetrise,
};
use crate::kinematics::{Body, OdometryInput};
use locus_sensors::MeasurementModel;
use locus_worlds::{Pose, wrap_angle};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

/// State dimension.
const N: usize = 3;
/// Number of sigma points, `2n + 1`.
const NS: usize = 2 * N + 1;

/// Unscented Kalman filter over `[x, y, theta]`.
///
/// - Sigma points (FilterPy `MerweScaledSigmaPoints`): `lambda = alpha^2 (n + kappa) - n`,
///   `chi_0 = x`, `chi_{k+1} = x + U_k`, `chi_{n+k+1} = x - U_k` with `U_k` the k-th column
///   of the lower Cholesky factor of `(n + lambda) P` (= row k of SciPy's upper factor);
///   `Wm_0 = lambda/(n+lambda)`, `Wc_0 = Wm_0 + 1 - alpha^2 + beta`, others `1/(2(n+lambda))`.
///   Headings of the points are wrapped. A singular `P` (e.g. a perfectly known start) falls
///   back to the symmetric square root `V sqrt(D)` where FilterPy would raise.
/// - Predict: points through [`Body::propagate`], weighted mean with the circular mean
///   `atan2(sum Wm sin, sum Wm cos)` for the heading, covariance from wrapped residuals, plus
///   `Q = B E B^T` evaluated at the prior mean. Allocation-free.
/// - Update: points either redrawn from the predicted `(x, P)` or the propagated ones reused
///   (FilterPy 1.4.5 behaviour, the default); `zp` by `model.mean`, `S` and `Pxz` from
///   `model.residual` and wrapped state residuals, `K = Pxz S^-1`, `x += K (z - zp)`,
///   `P -= K S K^T`, then symmetrised. After an update the propagated points are stale, so
///   a second update before the next predict always redraws.
#[derive(Clone, Debug, PartialEq)]
pub struct Ukf {
    x: Vector3<f64>,
    p: Matrix3<f64>,
    alpha: f64,
    beta: f64,
    kappa: f64,
    redraw_sigma_points: bool,
    wm: [f64; NS],
    wc: [f64; NS],
    /// `n + lambda`, the scale of `P` under the square root.
    spread: f64,
    /// Sigma points after the last predict, while still valid for an update.
    propagated: Option<[Vector3<f64>; NS]>,
}

impl Ukf {
    pub(super) fn new(
        alpha: f64,
        beta: f64,
        kappa: f64,
        redraw_sigma_points: bool,
        pose: &Pose,
        cov: &Matrix3<f64>,
    ) -> Result<Self, EstimatorError> {
        EstimatorSpec::Ukf { alpha, beta, kappa, redraw_sigma_points }.validate()?;
        check_pose(pose, "new")?;
        check_covariance(cov, "new", "ukf")?;
        let n = N as f64;
        // Same expressions, in the same order, as FilterPy's `_compute_weights`.
        let lambda = alpha * alpha * (n + kappa) - n;
        let c = 0.5 / (n + lambda);
        let mut wm = [c; NS];
        let mut wc = [c; NS];
        wm[0] = lambda / (n + lambda);
        wc[0] = lambda / (n + lambda) + (1.0 - alpha * alpha + beta);
        Ok(Self {
            x: Pose::new(pose.x_m, pose.y_m, pose.theta_rad).to_vector(),
            p: symmetrise(cov),
            alpha,
            beta,
            kappa,
            redraw_sigma_points,
            wm,
            wc,
            spread: n + lambda,
            propagated: None,
        })
    }

    /// The parameters as a specification.
    pub fn spec(&self) -> EstimatorSpec {
        EstimatorSpec::Ukf {
            alpha: self.alpha,
            beta: self.beta,
            kappa: self.kappa,
            redraw_sigma_points: self.redraw_sigma_points,
        }
    }

    /// The mean weights `Wm` and covariance weights `Wc`.
    pub fn weights(&self) -> (&[f64; NS], &[f64; NS]) {
        (&self.wm, &self.wc)
    }

    /// The sigma points of the current `(x, P)`.
    pub fn sigma_points(&self) -> Result<[Vector3<f64>; NS], EstimatorError> {
        draw(&self.x, &self.p, self.spread)
    }

    pub(super) fn state(&self) -> Vector3<f64> {
        self.x
    }

    pub(super) fn covariance(&self) -> Matrix3<f64> {
        self.p
    }

    pub(super) fn reset(&mut self, pose: &Pose, cov: &Matrix3<f64>) -> Result<(), EstimatorError> {
        check_pose(pose, "reset")?;
        check_covariance(cov, "reset", "ukf")?;
        self.x = Pose::new(pose.x_m, pose.y_m, pose.theta_rad).to_vector();
        self.p = symmetrise(cov);
        self.propagated = None;
        Ok(())
    }

    pub(super) fn predict(&mut self, body: &Body, input: &OdometryInput) -> Result<(), EstimatorError> {
        check_odometry(input)?;
        let prior = Pose::from_vector(&self.x);
        let mut sigmas = draw(&self.x, &self.p, self.spread)?;
        body.propagate_many(&mut sigmas, input);
        let x = circular_mean(&sigmas, &self.wm);
        let mut p = body.process_noise(&prior, input);
        // FilterPy sums the outer products first and adds Q last; same order here.
        let mut acc = Matrix3::zeros();
        for (s, &w) in sigmas.iter().zip(&self.wc) {
            let r = state_residual(s, &x);
            add_weighted_outer(&mut acc, w, &r);
        }
        p += acc;
        let p = symmetrise(&p);
        if !x.iter().all(|v| v.is_finite()) {
            return Err(EstimatorError::NonFinite { stage: "predict", filter: "ukf" });
        }
        check_covariance(&p, "predict", "ukf")?;
        self.x = x;
        self.p = p;
        self.propagated = Some(sigmas);
        Ok(())
    }

    pub(super) fn update(
        &mut self,
        model: &dyn MeasurementModel,
        z: &DVector<f64>,
    ) -> Result<UpdateOutcome, EstimatorError> {
        let (m, r) = check_measurement(model, z)?;
        let sigmas = match self.propagated {
            Some(points) if !self.redraw_sigma_points => points,
            _ => draw(&self.x, &self.p, self.spread)?,
        };
        let mut hs = Vec::with_capacity(NS);
        for s in &sigmas {
            let h = model.predict(s);
            if h.len() != m {
                return Err(EstimatorError::DimensionMismatch { what: "h(x)", expected: m, got: h.len() });
            }
            hs.push(h);
        }
        let zp = model.mean(&hs, &self.wm);
        if zp.len() != m {
            return Err(EstimatorError::DimensionMismatch { what: "mean(h)", expected: m, got: zp.len() });
        }
        let mut s_acc = DMatrix::zeros(m, m);
        let mut pxz = DMatrix::zeros(N, m);
        for ((s, h), &w) in sigmas.iter().zip(&hs).zip(&self.wc) {
            let dz = model.residual(h, &zp);
            let dx = state_residual(s, &self.x);
            for a in 0..m {
                for b in 0..m {
                    s_acc[(a, b)] += w * (dz[a] * dz[b]);
                }
                for i in 0..N {
                    pxz[(i, a)] += w * (dx[i] * dz[a]);
                }
            }
        }
        let s = s_acc + r;
        let s = (&s + s.transpose()) * 0.5;
        let chol = nalgebra::Cholesky::new(s.clone()).ok_or(EstimatorError::SingularInnovation { stage: "update" })?;
        // K = Pxz S^-1 = (S^-1 Pxz^T)^T (S symmetric).
        let k = chol.solve(&pxz.transpose()).transpose();
        let y = model.residual(z, &zp);
        let nis = y.dot(&chol.solve(&y));
        let dx = &k * &y;
        let mut x = self.x + Vector3::new(dx[0], dx[1], dx[2]);
        x[2] = wrap_angle(x[2]);
        let ksk = &k * &s * k.transpose();
        let p = symmetrise(&(self.p - Matrix3::from_iterator(ksk.iter().copied())));
        if !x.iter().all(|v| v.is_finite()) || !nis.is_finite() {
            return Err(EstimatorError::NonFinite { stage: "update", filter: "ukf" });
        }
        check_covariance(&p, "update", "ukf")?;
        self.x = x;
        self.p = p;
        self.propagated = None;
        Ok(UpdateOutcome::Fused { nis })
    }
}

/// `a - b` with the heading difference wrapped (FilterPy `residual_x`).
fn state_residual(a: &Vector3<f64>, b: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(a[0] - b[0], a[1] - b[1], wrap_angle(a[2] - b[2]))
}

/// `acc += w * r r^T`, element by element in FilterPy's order (`Wc[k] * outer(y, y)`).
fn add_weighted_outer(acc: &mut Matrix3<f64>, w: f64, r: &Vector3<f64>) {
    for i in 0..N {
        for j in 0..N {
            acc[(i, j)] += w * (r[i] * r[j]);
        }
    }
}

/// Weighted mean of poses, the heading as a circular mean (FilterPy `x_mean_fn`).
fn circular_mean(points: &[Vector3<f64>; NS], wm: &[f64; NS]) -> Vector3<f64> {
    let (mut x, mut y, mut sin_sum, mut cos_sum) = (0.0, 0.0, 0.0, 0.0);
    for (s, &w) in points.iter().zip(wm) {
        x += s[0] * w;
        y += s[1] * w;
        sin_sum += s[2].sin() * w;
        cos_sum += s[2].cos() * w;
    }
    Vector3::new(x, y, sin_sum.atan2(cos_sum))
}

/// Merwe scaled sigma points of `(x, P)`; headings wrapped.
fn draw(x: &Vector3<f64>, p: &Matrix3<f64>, spread: f64) -> Result<[Vector3<f64>; NS], EstimatorError> {
    let scaled = p * spread;
    let root = match nalgebra::Cholesky::new(scaled) {
        Some(chol) => chol.l(),
        None => {
            // Positive semi-definite but singular (or rounding-level indefinite): the
            // symmetric square root V sqrt(D) also satisfies S S^T = (n + lambda) P.
            let eig = symmetrise(&scaled).symmetric_eigen();
            let scale = eig.eigenvalues.amax();
            let min = eig.eigenvalues.min();
            if !min.is_finite() || min < -1e-9 * scale {
                return Err(EstimatorError::NonPsdCovariance { stage: "sigma points", min_eigenvalue: min / spread });
            }
            let mut v = eig.eigenvectors;
            for (k, &d) in eig.eigenvalues.iter().enumerate() {
                let root_d = d.max(0.0).sqrt();
                for i in 0..N {
                    v[(i, k)] *= root_d;
                }
            }
            v
        }
    };
    let mut out = [*x; NS];
    for k in 0..N {
        let u = root.column(k);
        out[k + 1] = x + u;
        out[N + k + 1] = x - u;
    }
    for s in out.iter_mut() {
        s[2] = wrap_angle(s[2]);
    }
    Ok(out)
}
