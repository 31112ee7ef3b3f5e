//! The unscented Kalman filter (thesis Algorithm 3) with Merwe scaled sigma points, written to
//! reproduce FilterPy 1.4.5's `UnscentedKalmanFilter` + `MerweScaledSigmaPoints` operation by
//! operation (same weights, same Cholesky convention, same summation order), so that the
//! replay of `tests/data/filterpy_ukf.json` agrees to 1e-9. One exception, at rounding level:
//! the predict takes the sigma points' sines and cosines from the angle-addition formulas
//! (see [`Body::propagate_sigmas_with_noise`]) instead of one `sin_cos` per point.

use super::{
    EstimatorError, EstimatorSpec, Repairs, UpdateOutcome, admit_covariance, check_covariance, check_measurement,
    check_odometry, check_pose, factor_innovation, repair_innovation, symmetrise,
};
use crate::kinematics::{Body, OdometryInput};
use locus_sensors::{InPlaceModel, MeasurementModel};
use locus_worlds::{Pose, wrap_angle};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

/// State dimension.
const N: usize = 3;
/// Number of sigma points, `2n + 1`.
const NS: usize = 2 * N + 1;
/// Largest measurement the update fuses on the stack (a model with an in-place form, e.g. the
/// ranges of a UWB round to at most this many anchors); larger ones take the allocating path.
const STACK_DIM: usize = 8;

/// Unscented Kalman filter over `[x, y, theta]`.
///
/// - Sigma points (FilterPy `MerweScaledSigmaPoints`): `lambda = alpha^2 (n + kappa) - n`,
///   `chi_0 = x`, `chi_{k+1} = x + U_k`, `chi_{n+k+1} = x - U_k` with `U_k` the k-th column
///   of the lower Cholesky factor of `(n + lambda) P` (= row k of SciPy's upper factor);
///   `Wm_0 = lambda/(n+lambda)`, `Wc_0 = Wm_0 + 1 - alpha^2 + beta`, others `1/(2(n+lambda))`.
///   Headings of the points are wrapped. A singular `P` (e.g. a perfectly known start) falls
///   back to the symmetric square root `V sqrt(D)` where FilterPy would raise.
/// - Predict: points through the motion model ([`Body::propagate_sigmas_with_noise`], which
///   rotates the centre's sine and cosine instead of taking each point's: positions and the
///   mean's heading within a few ulp of FilterPy's), weighted mean with the circular mean
///   `atan2(sum Wm sin, sum Wm cos)` for the heading, covariance from wrapped residuals, plus
///   `Q = B E B^T` evaluated at the prior mean. Allocation-free.
/// - Update: points either redrawn from the predicted `(x, P)` or the propagated ones reused
///   (FilterPy 1.4.5 behaviour, the default); `zp` by `model.mean`, `S` and `Pxz` from
///   `model.residual` and wrapped state residuals, `K = Pxz S^-1`, `x += K (z - zp)`,
///   `P -= K S K^T`, then symmetrised. After an update the propagated points are stale, so
///   a second update before the next predict always redraws.
/// - Beyond FilterPy, which raises where these would fail: a predicted or updated `P` that is
///   not positive semi-definite, and an `S` that is not positive definite, are repaired and
///   counted (see the module docs); the circular mean keeps to the side of the sigma points
///   when the negative centre weight reverses the resultant (heading variance above ~1 rad^2,
///   see `circular_mean`). In any run where FilterPy succeeds the results are the same, up
///   to the predict's rounding above.
#[derive(Clone, Debug)]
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
    /// Sigma points after the last predict, while still valid for an update: `sigmas[k]`
    /// for `propagated == Some(k)`. Two buffers: a predict writes its points into the other
    /// one, where they stay (no 168-byte copy at every predict, which showed in the fleet's
    /// profile), and a predict that fails leaves the valid ones untouched.
    sigmas: [[Vector3<f64>; NS]; 2],
    propagated: Option<usize>,
    /// Repairs so far (kept across resets).
    repairs: Repairs,
}

/// Equal filters hold the same state, parameters, counts and valid sigma points (the buffer
/// not in use is scratch).
impl PartialEq for Ukf {
    fn eq(&self, other: &Self) -> bool {
        fn valid(u: &Ukf) -> Option<&[Vector3<f64>; NS]> {
            u.propagated.map(|k| &u.sigmas[k])
        }
        self.x == other.x
            && self.p == other.p
            && self.alpha == other.alpha
            && self.beta == other.beta
            && self.kappa == other.kappa
            && self.redraw_sigma_points == other.redraw_sigma_points
            && self.wm == other.wm
            && self.wc == other.wc
            && self.spread == other.spread
            && valid(self) == valid(other)
            && self.repairs == other.repairs
    }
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
            sigmas: [[Vector3::zeros(); NS]; 2],
            propagated: None,
            repairs: Repairs::default(),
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

    pub(super) fn repairs(&self) -> Repairs {
        self.repairs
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
        let next = self.propagated.map_or(0, |k| 1 - k);
        let sigmas = &mut self.sigmas[next];
        let offsets = draw_into(&self.x, &self.p, self.spread, sigmas)?;
        // `Q = B E B^T` at the prior mean, which is the first sigma point (heading wrapped,
        // as the prior's): evaluated with that point's propagation, sharing its trigonometry,
        // as the points share theirs (they are the centre's heading plus or minus `offsets`).
        let mut trig = [(0.0, 1.0); NS];
        let mut p = body.propagate_sigmas_with_noise(sigmas, &offsets, &mut trig, input);
        let x = circular_mean(sigmas, &trig, &self.wm);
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
        let mut repairs = self.repairs;
        self.p = admit_covariance(p, "predict", "ukf", &mut repairs)?;
        self.x = x;
        self.repairs = repairs;
        self.propagated = Some(next);
        Ok(())
    }

    pub(super) fn update(
        &mut self,
        model: &dyn MeasurementModel,
        z: &DVector<f64>,
    ) -> Result<UpdateOutcome, EstimatorError> {
        if let Some(fast) = model.in_place() {
            // One instance per size: the loops unroll and the bounds checks go away.
            match model.dim() {
                1 => return self.update_on_stack::<1>(fast, z),
                2 => return self.update_on_stack::<2>(fast, z),
                3 => return self.update_on_stack::<3>(fast, z),
                4 => return self.update_on_stack::<4>(fast, z),
                5 => return self.update_on_stack::<5>(fast, z),
                6 => return self.update_on_stack::<6>(fast, z),
                7 => return self.update_on_stack::<7>(fast, z),
                STACK_DIM => return self.update_on_stack::<STACK_DIM>(fast, z),
                _ => {}
            }
        }
        let (m, r) = check_measurement(model, z)?;
        let sigmas = self.update_sigma_points()?;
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
        let s = s_acc + &r;
        let s = (&s + s.transpose()) * 0.5;
        let mut repairs = self.repairs;
        let (chol, s) = factor_innovation(s, &r, &mut repairs)?;
        // K = Pxz S^-1 = (S^-1 Pxz^T)^T (S symmetric).
        let k = chol.solve(&pxz.transpose()).transpose();
        let y = model.residual(z, &zp);
        let nis = y.dot(&chol.solve(&y));
        let dx = &k * &y;
        let mut x = self.x + Vector3::new(dx[0], dx[1], dx[2]);
        x[2] = wrap_angle(x[2]);
        let ksk = &k * &s * k.transpose();
        let p = symmetrise(&(self.p - Matrix3::from_iterator(ksk.iter().copied())));
        self.commit_update(x, p, nis, repairs)
    }

    /// The end of both update paths: the posterior checked finite, its covariance admitted
    /// (repaired and counted if it must be), and the state replaced.
    fn commit_update(
        &mut self,
        x: Vector3<f64>,
        p: Matrix3<f64>,
        nis: f64,
        mut repairs: Repairs,
    ) -> Result<UpdateOutcome, EstimatorError> {
        if !x.iter().all(|v| v.is_finite()) || !nis.is_finite() {
            return Err(EstimatorError::NonFinite { stage: "update", filter: "ukf" });
        }
        self.p = admit_covariance(p, "update", "ukf", &mut repairs)?;
        self.x = x;
        self.repairs = repairs;
        self.propagated = None;
        Ok(UpdateOutcome::Fused { nis })
    }

    /// The sigma points an update starts from: the propagated ones (FilterPy 1.4.5) unless
    /// redrawing is asked for or they are stale.
    fn update_sigma_points(&self) -> Result<[Vector3<f64>; NS], EstimatorError> {
        match self.propagated {
            Some(k) if !self.redraw_sigma_points => Ok(self.sigmas[k]),
            _ => draw(&self.x, &self.p, self.spread),
        }
    }

    /// [`Ukf::update`] of an `M`-dimensional measurement (`1 <= M <=` [`STACK_DIM`]) with an
    /// in-place model, in fixed-size arrays: the same operations in the same order as the
    /// allocating path (which runs nalgebra's dynamic-size products, Cholesky and solves; the
    /// helpers below reproduce them step by step), so both give bit-identical results.
    /// Matrices are arrays of columns.
    fn update_on_stack<const M: usize>(
        &mut self,
        model: &dyn InPlaceModel,
        z: &DVector<f64>,
    ) -> Result<UpdateOutcome, EstimatorError> {
        // What `check_measurement` checks; the in-place model's covariance is `M x M` by contract.
        if z.len() != M {
            return Err(EstimatorError::DimensionMismatch { what: "z", expected: M, got: z.len() });
        }
        if !z.iter().all(|v| v.is_finite()) {
            return Err(EstimatorError::InvalidInput { stage: "update", detail: "measurement z is not finite".into() });
        }
        let sigmas = self.update_sigma_points()?;
        let mut hs = [[0.0; M]; NS];
        for (h, s) in hs.iter_mut().zip(&sigmas) {
            model.predict_into(s, h);
        }
        let points: [&[f64]; NS] = std::array::from_fn(|k| &hs[k][..]);
        let mut zp = [0.0; M];
        model.mean_into(&points, &self.wm, &mut zp);
        let mut s_acc = [[0.0; M]; M];
        let mut pxz = [[0.0; M]; N];
        for ((s, h), &w) in sigmas.iter().zip(&hs).zip(&self.wc) {
            let mut dz = [0.0; M];
            model.residual_into(h, &zp, &mut dz);
            let dx = state_residual(s, &self.x);
            for a in 0..M {
                for b in 0..M {
                    s_acc[b][a] += w * (dz[a] * dz[b]);
                }
                for i in 0..N {
                    pxz[i][a] += w * (dx[i] * dz[a]);
                }
            }
        }
        // S = S_acc + R, then (S + S^T) / 2.
        let mut r = [[0.0; M]; M];
        model.noise_covariance_into(r.as_flattened_mut());
        for (acc, r) in s_acc.as_flattened_mut().iter_mut().zip(r.as_flattened()) {
            *acc += r;
        }
        let mut s: [[f64; M]; M] = std::array::from_fn(|b| std::array::from_fn(|a| (s_acc[b][a] + s_acc[a][b]) * 0.5));
        let mut l = s;
        let mut repairs = self.repairs;
        if !cholesky_in_place(&mut l) {
            s = repair_innovation_on_stack(&s, &r).ok_or(EstimatorError::SingularInnovation { stage: "update" })?;
            l = s;
            if !cholesky_in_place(&mut l) {
                return Err(EstimatorError::SingularInnovation { stage: "update" });
            }
            repairs.innovation += 1;
        }
        // K = Pxz S^-1: row i of K solves S k_i = (row i of Pxz).
        let mut k = pxz;
        for row in &mut k {
            cholesky_solve(&l, row);
        }
        let mut y = [0.0; M];
        model.residual_into(z.as_slice(), &zp, &mut y);
        let mut s_inv_y = y;
        cholesky_solve(&l, &mut s_inv_y);
        let nis = dot(&y, &s_inv_y);
        // dx = K y; K S K^T as (K S) K^T: sums over the measurement index in order, each
        // starting from its first product (nalgebra's gemv).
        let dx: [f64; N] = std::array::from_fn(|i| ordered_sum::<M>(|a| k[i][a] * y[a]));
        let ks: [[f64; M]; N] =
            std::array::from_fn(|i| std::array::from_fn(|j| ordered_sum::<M>(|a| k[i][a] * s[j][a])));
        let ksk = Matrix3::from_fn(|i, j| ordered_sum::<M>(|a| ks[i][a] * k[j][a]));
        let mut x = self.x + Vector3::new(dx[0], dx[1], dx[2]);
        x[2] = wrap_angle(x[2]);
        let p = symmetrise(&(self.p - ksk));
        self.commit_update(x, p, nis, repairs)
    }
}

/// [`repair_innovation`] of the stack path's `s` and `r` (arrays of columns): the allocating
/// path's repair on the same matrices, so both paths stay bit-identical. Out of line and cold:
/// it allocates, and it almost never runs.
#[cold]
#[inline(never)]
fn repair_innovation_on_stack<const M: usize>(s: &[[f64; M]; M], r: &[[f64; M]; M]) -> Option<[[f64; M]; M]> {
    let s_dyn = DMatrix::from_fn(M, M, |a, b| s[b][a]);
    let r_dyn = DMatrix::from_fn(M, M, |a, b| r[b][a]);
    let fixed = repair_innovation(&s_dyn, &r_dyn)?;
    Some(std::array::from_fn(|b| std::array::from_fn(|a| fixed[(a, b)])))
}

/// `sum_{a < M} term(a)` accumulated as nalgebra's matrix products do: the first term, then
/// each next one added in turn (nalgebra adds `term + acc`; IEEE addition commutes, so
/// `acc += term` is the same bits).
#[inline(always)]
fn ordered_sum<const M: usize>(term: impl Fn(usize) -> f64) -> f64 {
    let mut acc = term(0);
    for a in 1..M {
        acc += term(a);
    }
    acc
}

/// The lower Cholesky factor of the symmetric `a` (an array of columns), in place (its upper
/// triangle is left as it was and never read), as nalgebra's `Cholesky::new` computes it:
/// column by column, `a[j.., j] += -a[j, k] a[j.., k]` for each earlier column `k`, then the
/// square root of the diagonal and a division of the column below it. `false` when a pivot is
/// zero, negative or NaN (nalgebra returns `None`). (nalgebra's axpy computes
/// `factor * x + y`; IEEE addition commutes, so `y += factor * x` is the same bits.)
#[inline(always)]
// Index loops: two columns of one array at once, in nalgebra's element order.
#[allow(clippy::needless_range_loop)]
fn cholesky_in_place<const M: usize>(a: &mut [[f64; M]; M]) -> bool {
    for j in 0..M {
        for k in 0..j {
            let factor = -a[k][j];
            for r in j..M {
                a[j][r] += factor * a[k][r];
            }
        }
        let diag = a[j][j];
        // nalgebra refuses a zero pivot, and `try_sqrt` negative and NaN ones.
        if diag.is_nan() || diag <= 0.0 {
            return false;
        }
        let denom = diag.sqrt();
        a[j][j] = denom;
        for r in j + 1..M {
            a[j][r] /= denom;
        }
    }
    true
}

/// Solves `L L^T x = b` in place for the factor `l` of [`cholesky_in_place`], as nalgebra's
/// `Cholesky::solve_mut`: forward substitution by columns (`b[r] += -x_i l[r, i]`), then
/// backward substitution with dot products (`x_i = (b_i - l[i+1.., i] . x[i+1..]) / l_ii`).
#[inline(always)]
fn cholesky_solve<const M: usize>(l: &[[f64; M]; M], b: &mut [f64; M]) {
    for i in 0..M {
        let coeff = b[i] / l[i][i];
        b[i] = coeff;
        for (b_r, l_ri) in b[i + 1..].iter_mut().zip(&l[i][i + 1..]) {
            *b_r += -coeff * l_ri;
        }
    }
    for i in (0..M).rev() {
        let d = dot(&l[i][i + 1..], &b[i + 1..]);
        b[i] = (b[i] - d) / l[i][i];
    }
}

/// nalgebra's dot product of dynamic-size vectors: eight interleaved partial sums over blocks
/// of eight (combined as `(0+4) + (1+5) + (2+6) + (3+7)`), then the rest one by one.
#[inline(always)]
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    let mut acc = [0.0; 8];
    let mut i = 0;
    while n - i >= 8 {
        for (j, a) in acc.iter_mut().enumerate() {
            *a += x[i + j] * y[i + j];
        }
        i += 8;
    }
    let mut res = 0.0;
    res += acc[0] + acc[4];
    res += acc[1] + acc[5];
    res += acc[2] + acc[6];
    res += acc[3] + acc[7];
    for k in i..n {
        res += x[k] * y[k];
    }
    res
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

/// Weighted mean of poses, the heading as a circular mean (FilterPy `x_mean_fn`):
/// `atan2(sum Wm sin, sum Wm cos)`, the direction of the weighted resultant `R`.
///
/// With the negative centre weight, `R` points *away* from the points once the heading
/// variance exceeds about 1 rad^2 (`sum Wm cos(theta_k - theta_0)` is `1 - P_theta/2` to
/// second order): the mean then lands half a turn from every sigma point, every heading
/// residual is ~pi, the covariance goes hugely indefinite and the estimate runs away. When
/// `R` points away from the centre point (`R . u(theta_0) < 0`), the mean is the direction
/// of `-R` instead: the same axis, on the side of the points. FilterPy takes `R` as it is
/// (and then fails in the next Cholesky); with a heading variance below ~1 rad^2, as in any
/// useful filter, the two agree bit for bit.
///
/// `trig[k]` is `(sin, cos)` of `points[k]`'s heading (the propagation has them at hand).
fn circular_mean(points: &[Vector3<f64>; NS], trig: &[(f64, f64); NS], wm: &[f64; NS]) -> Vector3<f64> {
    let (mut x, mut y, mut sin_sum, mut cos_sum) = (0.0, 0.0, 0.0, 0.0);
    for ((s, &(sin, cos)), &w) in points.iter().zip(trig).zip(wm) {
        x += s[0] * w;
        y += s[1] * w;
        sin_sum += sin * w;
        cos_sum += cos * w;
    }
    // The side test against the centre point's direction.
    let centre = trig[0];
    if sin_sum * centre.0 + cos_sum * centre.1 < 0.0 {
        (sin_sum, cos_sum) = (-sin_sum, -cos_sum);
    }
    Vector3::new(x, y, sin_sum.atan2(cos_sum))
}

/// Merwe scaled sigma points of `(x, P)`; headings wrapped.
fn draw(x: &Vector3<f64>, p: &Matrix3<f64>, spread: f64) -> Result<[Vector3<f64>; NS], EstimatorError> {
    let mut out = [*x; NS];
    draw_into(x, p, spread, &mut out)?;
    Ok(out)
}

/// [`draw`] into `out`, which is left as it was when the square root fails. Returns the
/// heading offsets `d_k` of the pairs: `out[k + 1]` and `out[N + k + 1]` have the headings
/// `theta + d_k` and `theta - d_k`, wrapped.
fn draw_into(
    x: &Vector3<f64>,
    p: &Matrix3<f64>,
    spread: f64,
    out: &mut [Vector3<f64>; NS],
) -> Result<[f64; N], EstimatorError> {
    let scaled = p * spread;
    // nalgebra's `Cholesky::new(scaled).l()`, operation for operation, without its generic
    // dimension bookkeeping (this runs at every predict).
    let mut factor = scaled.data.0;
    let root = if cholesky_in_place(&mut factor) {
        Matrix3::from_fn(|i, j| if i >= j { factor[j][i] } else { 0.0 })
    } else {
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
    };
    out[0] = *x;
    for k in 0..N {
        let u = root.column(k);
        out[k + 1] = x + u;
        out[N + k + 1] = x - u;
    }
    for s in out.iter_mut() {
        s[2] = wrap_angle(s[2]);
    }
    Ok(std::array::from_fn(|k| root[(2, k)]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// [`cholesky_in_place`], [`cholesky_solve`] and [`dot`] against the nalgebra operations
    /// they reproduce, bit for bit, on random symmetric positive definite `M x M` matrices.
    #[allow(clippy::needless_range_loop)] // (i, j) indexes two matrices of different layouts
    fn helpers_equal_nalgebra<const M: usize>(rng: &mut rand_chacha::ChaCha8Rng) {
        for _ in 0..200 {
            let g = DMatrix::from_fn(M, M, |_, _| rng.random::<f64>() - 0.5);
            let a = &g * g.transpose() + DMatrix::identity(M, M) * 10f64.powf(-6.0 + 6.0 * rng.random::<f64>());
            let b = DVector::from_fn(M, |_, _| rng.random::<f64>() - 0.5);
            let chol = nalgebra::Cholesky::new(a.clone()).expect("positive definite");
            let mut l: [[f64; M]; M] = std::array::from_fn(|j| std::array::from_fn(|i| a[(i, j)]));
            assert!(cholesky_in_place(&mut l));
            for j in 0..M {
                for i in j..M {
                    assert_eq!(l[j][i].to_bits(), chol.l_dirty()[(i, j)].to_bits(), "M {M}: L[{i},{j}]");
                }
            }
            let mut x: [f64; M] = std::array::from_fn(|i| b[i]);
            cholesky_solve(&l, &mut x);
            let expected = chol.solve(&b);
            for i in 0..M {
                assert_eq!(x[i].to_bits(), expected[i].to_bits(), "M {M}: x[{i}]");
            }
            assert_eq!(dot(b.as_slice(), &x).to_bits(), b.dot(&expected).to_bits(), "M {M}: dot");
        }
    }

    /// Every size the update runs on the stack, and longer ones (a dot product of more than
    /// eight terms takes nalgebra's unrolled branch), and the 3 x 3 of the sigma points.
    #[test]
    fn stack_helpers_equal_nalgebra_bitwise() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        helpers_equal_nalgebra::<1>(&mut rng);
        helpers_equal_nalgebra::<2>(&mut rng);
        helpers_equal_nalgebra::<3>(&mut rng);
        helpers_equal_nalgebra::<4>(&mut rng);
        helpers_equal_nalgebra::<5>(&mut rng);
        helpers_equal_nalgebra::<6>(&mut rng);
        helpers_equal_nalgebra::<7>(&mut rng);
        helpers_equal_nalgebra::<8>(&mut rng);
        helpers_equal_nalgebra::<9>(&mut rng);
        helpers_equal_nalgebra::<12>(&mut rng);
        helpers_equal_nalgebra::<17>(&mut rng);
        // Refused pivots, as nalgebra refuses them.
        for bad in [[0.0, 0.0, 0.0, 1.0], [-1.0, 0.0, 0.0, 1.0], [f64::NAN, 0.0, 0.0, 1.0], [1.0, 1.0, 1.0, 1.0]] {
            let mut l = [[bad[0], bad[1]], [bad[2], bad[3]]];
            let nalgebra = nalgebra::Cholesky::new(DMatrix::from_column_slice(2, 2, &bad)).is_some();
            assert_eq!(cholesky_in_place(&mut l), nalgebra, "{bad:?}");
        }
    }
}
