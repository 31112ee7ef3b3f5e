//! The measurement-model interface and the models every study shares.

use locus_worlds::wrap_angle;
use nalgebra::{DMatrix, DVector, Vector3};

/// A measurement `z = h(p) + eta`, `eta ~ N(0, R)`, of the robot state `p = [x, y, theta]`.
pub trait MeasurementModel {
    /// Number of scalar components of `z`.
    fn dim(&self) -> usize;
    /// The noise-free measurement `h(p)`.
    fn predict(&self, state: &Vector3<f64>) -> DVector<f64>;
    /// The Jacobian `dh/dp` at `state` (`dim x 3`), for the EKF.
    fn jacobian(&self, state: &Vector3<f64>) -> DMatrix<f64>;
    /// The measurement noise covariance `R` (`dim x dim`).
    fn noise_covariance(&self) -> DMatrix<f64>;
    /// `a - b`, angle-aware for components that are angles.
    fn residual(&self, a: &DVector<f64>, b: &DVector<f64>) -> DVector<f64> {
        a - b
    }
    /// Weighted mean of measurement vectors (angle-aware for angle components).
    fn mean(&self, points: &[DVector<f64>], weights: &[f64]) -> DVector<f64> {
        let mut m = DVector::zeros(self.dim());
        for (p, w) in points.iter().zip(weights) {
            m += p * *w;
        }
        m
    }
    /// When the measurement is a direct observation of the full pose, its covariance: the
    /// non-Bayesian estimator resets to such a fix (thesis 4.1.3) and ignores everything else.
    fn as_pose_fix(&self) -> Option<nalgebra::Matrix3<f64>> {
        None
    }
    /// The model's allocation-free form, if it has one: the UKF's update then runs on the
    /// stack (ranging rounds are fused at every round of every robot). `None` (the default)
    /// keeps the allocating methods above.
    fn in_place(&self) -> Option<&dyn InPlaceModel> {
        None
    }
}

/// The allocation-free form of a [`MeasurementModel`] (see [`MeasurementModel::in_place`]):
/// the same quantities written into caller-provided slices. Each method must compute exactly
/// what its allocating counterpart computes, operation for operation (filters give
/// bit-identical results on either path), and every slice has the model's `dim()` entries
/// (`dim()^2` for the covariance).
pub trait InPlaceModel {
    /// [`MeasurementModel::predict`] into `out`.
    fn predict_into(&self, state: &Vector3<f64>, out: &mut [f64]);
    /// [`MeasurementModel::noise_covariance`] into `out`, column-major.
    fn noise_covariance_into(&self, out: &mut [f64]);
    /// [`MeasurementModel::residual`] `a - b` into `out`.
    fn residual_into(&self, a: &[f64], b: &[f64], out: &mut [f64]);
    /// [`MeasurementModel::mean`] of `points` into `out`.
    fn mean_into(&self, points: &[&[f64]], weights: &[f64], out: &mut [f64]);
}

/// A direct absolute pose measurement `h(p) = p` with covariance `N` (thesis (4.3)), e.g. a
/// landmark detection turned into a world-frame pose.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseFix {
    /// Covariance `N` of `[x, y, theta]` (m^2, m*rad, rad^2).
    pub covariance: nalgebra::Matrix3<f64>,
}

impl MeasurementModel for PoseFix {
    fn dim(&self) -> usize {
        3
    }
    fn predict(&self, state: &Vector3<f64>) -> DVector<f64> {
        DVector::from_column_slice(state.as_slice())
    }
    fn jacobian(&self, _state: &Vector3<f64>) -> DMatrix<f64> {
        DMatrix::identity(3, 3)
    }
    fn noise_covariance(&self) -> DMatrix<f64> {
        DMatrix::from_iterator(3, 3, self.covariance.iter().copied())
    }
    fn residual(&self, a: &DVector<f64>, b: &DVector<f64>) -> DVector<f64> {
        let mut r = a - b;
        r[2] = wrap_angle(r[2]);
        r
    }
    /// The heading as the direction of the weighted resultant `R = sum w (cos, sin)`, or of
    /// `-R` when `R` points away from the first point (the UKF's centre point): with a
    /// negative centre weight and a heading variance above ~1 rad^2, `R` reverses and its
    /// direction lies half a turn from every point (see the UKF's state mean, which does the
    /// same). Below that, as in any useful filter, `R` is used as it is.
    fn mean(&self, points: &[DVector<f64>], weights: &[f64]) -> DVector<f64> {
        let (mut x, mut y, mut s, mut c) = (0.0, 0.0, 0.0, 0.0);
        for (p, w) in points.iter().zip(weights) {
            x += w * p[0];
            y += w * p[1];
            s += w * p[2].sin();
            c += w * p[2].cos();
        }
        if let Some(first) = points.first()
            && s * first[2].sin() + c * first[2].cos() < 0.0
        {
            (s, c) = (-s, -c);
        }
        DVector::from_vec(vec![x, y, s.atan2(c)])
    }
    fn as_pose_fix(&self) -> Option<nalgebra::Matrix3<f64>> {
        Some(self.covariance)
    }
}

/// Euclidean ranges from the robot position to fixed points (e.g. UWB anchors), with
/// independent variances `nu_i` (thesis (6.8)).
#[derive(Clone, Debug, PartialEq)]
pub struct RangeToPoints {
    /// The fixed points `[x, y]` in metres.
    pub points: Vec<[f64; 2]>,
    /// Range variances `nu_i` in m^2, one per point.
    pub variances_m2: Vec<f64>,
}

/// The range from `state`'s position to `point` (one expression for both forms of the model).
fn range_m(state: &Vector3<f64>, point: &[f64; 2]) -> f64 {
    ((state[0] - point[0]).powi(2) + (state[1] - point[1]).powi(2)).sqrt()
}

impl MeasurementModel for RangeToPoints {
    fn dim(&self) -> usize {
        self.points.len()
    }
    fn predict(&self, state: &Vector3<f64>) -> DVector<f64> {
        DVector::from_iterator(self.points.len(), self.points.iter().map(|a| range_m(state, a)))
    }
    fn jacobian(&self, state: &Vector3<f64>) -> DMatrix<f64> {
        let mut j = DMatrix::zeros(self.points.len(), 3);
        for (i, a) in self.points.iter().enumerate() {
            let (dx, dy) = (state[0] - a[0], state[1] - a[1]);
            // At the anchor itself the range is not differentiable; zero gradient keeps the
            // EKF update finite (it simply learns nothing from that component).
            let d = (dx * dx + dy * dy).sqrt().max(1e-12);
            j[(i, 0)] = dx / d;
            j[(i, 1)] = dy / d;
        }
        j
    }
    fn noise_covariance(&self) -> DMatrix<f64> {
        DMatrix::from_diagonal(&DVector::from_column_slice(&self.variances_m2))
    }
    fn in_place(&self) -> Option<&dyn InPlaceModel> {
        Some(self)
    }
}

/// Ranges use the default (Euclidean) residual and mean; these are those, element by element
/// in the same order (`a - b`; `m = 0`, then `m += p_k w_k` for each point in turn).
impl InPlaceModel for RangeToPoints {
    fn predict_into(&self, state: &Vector3<f64>, out: &mut [f64]) {
        for (o, a) in out.iter_mut().zip(&self.points) {
            *o = range_m(state, a);
        }
    }
    fn noise_covariance_into(&self, out: &mut [f64]) {
        let m = self.points.len();
        out.fill(0.0);
        for (i, &v) in self.variances_m2.iter().enumerate() {
            out[i * m + i] = v;
        }
    }
    fn residual_into(&self, a: &[f64], b: &[f64], out: &mut [f64]) {
        for ((o, x), y) in out.iter_mut().zip(a).zip(b) {
            *o = x - y;
        }
    }
    fn mean_into(&self, points: &[&[f64]], weights: &[f64], out: &mut [f64]) {
        out.fill(0.0);
        for (p, &w) in points.iter().zip(weights) {
            for (o, x) in out.iter_mut().zip(p.iter()) {
                *o += x * w;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The UKF's weights for a 3-D state (alpha 0.1): with sigma points +-0.3 rad about the
    /// centre (heading variance 3 rad^2) the weighted resultant of the headings reverses; the
    /// mean heading stays with the points. A narrow spread gives the plain circular mean.
    #[test]
    fn pose_fix_mean_heading_stays_with_the_points() {
        let (w0, w) = (-99.0, 100.0 / 6.0);
        let weights = [w0, w, w, w, w, w, w];
        let fix = PoseFix { covariance: nalgebra::Matrix3::identity() };
        for (centre, spread) in [(3.0, 0.3), (-3.1, 0.3), (1.0, 0.3), (3.0, 0.01)] {
            let headings = [0.0, 0.0, 0.0, spread, 0.0, 0.0, -spread];
            let points: Vec<DVector<f64>> =
                headings.iter().map(|d| DVector::from_vec(vec![1.0, 2.0, wrap_angle(centre + d)])).collect();
            let m = fix.mean(&points, &weights);
            assert!(wrap_angle(m[2] - centre).abs() < 1e-9, "centre {centre}, spread {spread}: {}", m[2]);
        }
    }

    #[test]
    fn range_jacobian_matches_finite_difference() {
        let m = RangeToPoints { points: vec![[1.0, 2.0], [-3.0, 0.5]], variances_m2: vec![0.01, 0.01] };
        let x = Vector3::new(0.3, -0.7, 0.2);
        let j = m.jacobian(&x);
        for k in 0..2 {
            let mut xp = x;
            xp[k] += 1e-6;
            let fd = (m.predict(&xp) - m.predict(&x)) / 1e-6;
            for i in 0..2 {
                assert!((fd[i] - j[(i, k)]).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn ranges_in_place_equal_the_allocating_forms_bitwise() {
        let m = RangeToPoints {
            points: vec![[1.76, -5.3], [-7.2, -5.3], [-7.2, 1.9], [1.9, 1.9], [-1.9, 5.3]],
            variances_m2: vec![0.01, 0.02, 0.03, 0.04, 0.05],
        };
        let states = [Vector3::new(-4.5, -1.8, 0.3), Vector3::new(0.1, 0.7, -2.0), Vector3::new(1.9, 1.9, 0.0)];
        let weights = [-99.0, 16.7, 16.6, 16.5, 16.8, 16.7, 16.7];
        let hs: Vec<DVector<f64>> = (0..7).map(|k| m.predict(&(states[k % 3] * (1.0 + 0.01 * k as f64)))).collect();
        let fast = m.in_place().expect("ranges have an in-place form");
        let mut out = [0.0; 5];
        for (h, k) in hs.iter().zip(0..) {
            fast.predict_into(&(states[k % 3] * (1.0 + 0.01 * k as f64)), &mut out);
            assert_eq!(&out[..], h.as_slice());
        }
        let mean = m.mean(&hs, &weights);
        let refs: Vec<&[f64]> = hs.iter().map(|h| h.as_slice()).collect();
        fast.mean_into(&refs, &weights, &mut out);
        assert_eq!(&out[..], mean.as_slice());
        fast.residual_into(hs[1].as_slice(), mean.as_slice(), &mut out);
        assert_eq!(&out[..], m.residual(&hs[1], &mean).as_slice());
        let mut r = [1.0; 25];
        fast.noise_covariance_into(&mut r);
        assert_eq!(&r[..], m.noise_covariance().as_slice());
    }

    #[test]
    fn pose_fix_residual_wraps() {
        let m = PoseFix { covariance: nalgebra::Matrix3::identity() };
        let a = DVector::from_vec(vec![0.0, 0.0, 3.1]);
        let b = DVector::from_vec(vec![0.0, 0.0, -3.1]);
        let r = m.residual(&a, &b);
        assert!((r[2] - (6.2 - 2.0 * std::f64::consts::PI)).abs() < 1e-12);
    }
}
