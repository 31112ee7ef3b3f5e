//! Clause generation (thesis 4.3.1): for every path and every start `s`, the covariance
//! starts from the pose fix `N` and grows by dead reckoning until `u_p(P) > xi`; the
//! candidates seen before that instant form the clause "at least one of these must hold a
//! landmark".
//!
//! Two propagators:
//!
//! - **NBE** (no RGB-D): `P(s -> k)` in O(1) for any pair `(s, k)` from prefix sums. For a
//!   body whose step `G(theta, u)` rotates with the heading (the FriWalk (4.2) and the
//!   unicycle), the Jacobian of a step is the shear `S(d) = I + [-d_y, d_x, 0]^T e_3^T` of the
//!   step's displacement `d`, and shears compose additively, so
//!   `P(s -> k) = S(p_k - p_s) N S^T + sum_j S(p_k - p_{j+1}) Q_j S^T`, whose position block is
//!   a quadratic form in `p_k` with coefficients that are prefix sums over `j` (the shears
//!   use the path's own displacements: the linearisation of (4.4) about the path, equal to
//!   the model's Jacobians wherever the path is one the body can drive). A start then
//!   costs one scan over `k` of a few dozen flops per step instead of a 3x3 propagation,
//!   which is what brings the thesis's 15 Matlab minutes down to seconds.
//! - **EKF with RGB-D walls** (thesis 4.6.1): the same growth, with a covariance update at
//!   every step whose camera sees wall faces; sequential per start.
//!
//! The scan for the first violation steps `k` by a stride of [`SCAN_STRIDE_S`] worth of
//! samples and then refines: exact unless `u_p` rises above `xi` and falls back within less
//! than the stride (dead-reckoning growth is monotone up to tiny geometric wobbles; a test
//! checks that stride 1 and the default give the same clauses; with the FriWalk's 0.2 s
//! period the stride is 1 sample and the scan is exact by construction).

use locus_robots::kinematics::Body;
use locus_robots::metrics::u_p;
use locus_sensors::MeasurementModel;
use locus_sensors::camera::{ArucoCamera, LandmarkIndex};
use locus_sensors::rgbd::RgbdCamera;
use locus_worlds::pathgen::sample_poses;
use locus_worlds::paths::RecordedPath;
use locus_worlds::{Pose, World};
use nalgebra::{DMatrix, Matrix2, Matrix3, Vector2};

/// Time covered by one step of the violation scan, s (16 samples at the 100 Hz of thesis
/// Table 4.2, 1 sample at the FriWalk's 5 Hz).
pub const SCAN_STRIDE_S: f64 = 0.16;

/// What clause generation produced for one path.
#[derive(Clone, Debug, Default)]
pub struct PathClauses {
    /// Distinct clauses of the path (sorted candidate indices), subsets only.
    pub clauses: Vec<Vec<u32>>,
    /// Windows in which no candidate is in view (cannot be covered by any deployment).
    pub empty_windows: usize,
    /// Candidates seen anywhere along the path.
    pub seen: Vec<u32>,
}

/// Everything the generator needs about the platform.
pub struct Platform<'a> {
    /// Odometry model (its input covariance `E` and period).
    pub body: &'a Body,
    /// The landmark camera (its SDA and `N`).
    pub camera: &'a ArucoCamera,
    /// Optional RGB-D camera (EKF propagation).
    pub rgbd: Option<&'a RgbdCamera>,
    /// Target uncertainty `xi`, m.
    pub xi_m: f64,
    /// Sample period of the paths, s.
    pub dt_s: f64,
}

/// Prefix sums of the position-block terms of `sum_j S(p_k - q_j) Q_j S(p_k - q_j)^T`, with
/// `q_j = p_{j+1}` the position after step `j`, `u_j = (-q_y, q_x)`.
struct Prefix {
    qxy: Vec<Matrix2<f64>>,
    c: Vec<Vector2<f64>>,
    uc: Vec<Matrix2<f64>>,
    q: Vec<f64>,
    qu: Vec<Vector2<f64>>,
    quu: Vec<Matrix2<f64>>,
}

impl Prefix {
    fn new(poses: &[Pose], noise: &[Matrix3<f64>]) -> Self {
        let n = noise.len();
        let mut p = Prefix {
            qxy: Vec::with_capacity(n + 1),
            c: Vec::with_capacity(n + 1),
            uc: Vec::with_capacity(n + 1),
            q: Vec::with_capacity(n + 1),
            qu: Vec::with_capacity(n + 1),
            quu: Vec::with_capacity(n + 1),
        };
        p.qxy.push(Matrix2::zeros());
        p.c.push(Vector2::zeros());
        p.uc.push(Matrix2::zeros());
        p.q.push(0.0);
        p.qu.push(Vector2::zeros());
        p.quu.push(Matrix2::zeros());
        for (j, qj) in noise.iter().enumerate() {
            let next = poses[j + 1];
            let u = Vector2::new(-next.y_m, next.x_m);
            let qxy = qj.fixed_view::<2, 2>(0, 0).into_owned();
            let c = Vector2::new(qj[(0, 2)], qj[(1, 2)]);
            let q = qj[(2, 2)];
            p.qxy.push(p.qxy[j] + qxy);
            p.c.push(p.c[j] + c);
            p.uc.push(p.uc[j] + u * c.transpose());
            p.q.push(p.q[j] + q);
            p.qu.push(p.qu[j] + u * q);
            p.quu.push(p.quu[j] + u * u.transpose() * q);
        }
        p
    }

    /// Position block of `P(s -> k)` starting from `n` at sample `s`.
    fn pxy(&self, poses: &[Pose], n: &Matrix3<f64>, s: usize, k: usize) -> Matrix2<f64> {
        let w = Vector2::new(-poses[k].y_m, poses[k].x_m);
        // The fix's own term, sheared by the displacement from s to k.
        let v = w - Vector2::new(-poses[s].y_m, poses[s].x_m);
        let cn = Vector2::new(n[(0, 2)], n[(1, 2)]);
        let mut m = n.fixed_view::<2, 2>(0, 0).into_owned()
            + v * cn.transpose()
            + cn * v.transpose()
            + v * v.transpose() * n[(2, 2)];
        // Steps s..k-1.
        let qxy = self.qxy[k] - self.qxy[s];
        let c = self.c[k] - self.c[s];
        let uc = self.uc[k] - self.uc[s];
        let q = self.q[k] - self.q[s];
        let qu = self.qu[k] - self.qu[s];
        let quu = self.quu[k] - self.quu[s];
        m += qxy + w * c.transpose() - uc + c * w.transpose() - uc.transpose() + w * w.transpose() * q
            - w * qu.transpose()
            - qu * w.transpose()
            + quu;
        m
    }
}

fn up_xy(m: &Matrix2<f64>) -> f64 {
    let (a, b, d) = (m[(0, 0)], 0.5 * (m[(0, 1)] + m[(1, 0)]), m[(1, 1)]);
    let mean = 0.5 * (a + d);
    let r = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    (mean + r).max(0.0).sqrt()
}

/// The clauses of one path.
pub fn path_clauses(world: &World, platform: &Platform<'_>, index: &LandmarkIndex, path: &RecordedPath) -> PathClauses {
    let stride = ((SCAN_STRIDE_S / platform.dt_s).floor() as usize).max(1);
    path_clauses_with_stride(world, platform, index, path, stride)
}

/// [`path_clauses`] with an explicit scan stride in samples.
fn path_clauses_with_stride(
    world: &World,
    platform: &Platform<'_>,
    index: &LandmarkIndex,
    path: &RecordedPath,
    stride: usize,
) -> PathClauses {
    let poses = sample_poses(path);
    let n_samples = poses.len();
    let mut out = PathClauses::default();
    if n_samples < 2 {
        return out;
    }
    // Candidates in view at every sample.
    let mut visible: Vec<Vec<u32>> = Vec::with_capacity(n_samples);
    let mut buf = Vec::new();
    for p in &poses {
        platform.camera.visible(world, index, p, &mut buf);
        visible.push(buf.clone());
    }
    let mut seen: Vec<u32> = visible.iter().flatten().copied().collect();
    seen.sort_unstable();
    seen.dedup();
    out.seen = seen;
    // Step inputs and their process noise along the (true) path.
    let dt: Vec<f64> = path.samples.windows(2).map(|w| (w[1].t_s - w[0].t_s).max(1e-9)).collect();
    let inputs: Vec<_> =
        (0..n_samples - 1).map(|j| platform.body.true_input(&poses[j], &poses[j + 1], dt[j])).collect();
    let lin: Vec<(Matrix3<f64>, Matrix3<f64>)> =
        (0..n_samples - 1).map(|j| platform.body.linearize(&poses[j], &inputs[j])).collect();
    let n = platform.camera.covariance.matrix();
    let xi = platform.xi_m;

    // The first k > s with u_p(P(s -> k)) > xi, if any.
    let violation: Box<dyn Fn(usize) -> Option<usize>> = match platform.rgbd {
        None => {
            let noise: Vec<Matrix3<f64>> = lin.iter().map(|(_, q)| *q).collect();
            let prefix = Prefix::new(&poses, &noise);
            let poses = &poses;
            Box::new(move |s: usize| {
                let over = |k: usize| up_xy(&prefix.pxy(poses, &n, s, k)) > xi;
                let mut k = s + 1;
                while k < n_samples {
                    let probe = (k + stride - 1).min(n_samples - 1);
                    if over(probe) {
                        // Refine inside the stride.
                        return (k..=probe).find(|&j| over(j));
                    }
                    k = probe + 1;
                }
                None
            })
        }
        Some(rgbd) => {
            // Wall measurements available at every sample (model, H at the true pose, R).
            let walls: Vec<Option<(DMatrix<f64>, DMatrix<f64>)>> = poses
                .iter()
                .map(|p| {
                    let w = rgbd.visible_walls(world, p);
                    if w.is_empty() {
                        return None;
                    }
                    let m = rgbd.model(&w);
                    let x = nalgebra::Vector3::new(p.x_m, p.y_m, p.theta_rad);
                    Some((m.jacobian(&x), m.noise_covariance()))
                })
                .collect();
            let lin = &lin;
            Box::new(move |s: usize| {
                let mut p = n;
                for k in s + 1..n_samples {
                    let (a, q) = &lin[k - 1];
                    p = a * p * a.transpose() + q;
                    if let Some((h, r)) = &walls[k] {
                        let ph = DMatrix::from_iterator(3, 3, p.iter().copied());
                        let s_mat = h * &ph * h.transpose() + r;
                        if let Some(s_inv) = s_mat.try_inverse() {
                            let k_gain = &ph * h.transpose() * s_inv;
                            let upd = &ph - &k_gain * h * &ph;
                            p = Matrix3::from_iterator(upd.iter().copied());
                            p = 0.5 * (p + p.transpose());
                        }
                    }
                    if u_p(&p) > xi {
                        return Some(k);
                    }
                }
                None
            })
        }
    };

    // Sliding windows [s, k): a candidate count per window; only distinct, non-superset
    // clauses are kept (a window that contains the previous one's set adds nothing).
    let mut count: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    let (mut lo, mut hi) = (0usize, 0usize); // samples lo..hi are in the window
    let mut last: Option<Vec<u32>> = None;
    for s in 0..n_samples {
        let Some(k) = violation(s) else { break };
        // Window = samples s..k (k excluded: the violation happens there).
        while hi < k {
            for &c in &visible[hi] {
                *count.entry(c).or_insert(0) += 1;
            }
            hi += 1;
        }
        while lo < s {
            for &c in &visible[lo] {
                if let Some(v) = count.get_mut(&c) {
                    *v -= 1;
                    if *v == 0 {
                        count.remove(&c);
                    }
                }
            }
            lo += 1;
        }
        // k may move left of hi (non-monotone windows): rebuild exactly in that rare case.
        let clause: Vec<u32> = if hi > k {
            let mut v: Vec<u32> = visible[s..k].iter().flatten().copied().collect();
            v.sort_unstable();
            v.dedup();
            v
        } else {
            let mut v: Vec<u32> = count.keys().copied().collect();
            v.sort_unstable();
            v
        };
        if clause.is_empty() {
            out.empty_windows += 1;
            continue;
        }
        match &last {
            Some(prev) if is_subset(prev, &clause) => continue,
            Some(prev) if is_subset(&clause, prev) => {
                // The new clause is stricter: it replaces the previous one.
                out.clauses.pop();
            }
            _ => {}
        }
        out.clauses.push(clause.clone());
        last = Some(clause);
    }
    out
}

/// `a` ⊆ `b` for sorted slices.
fn is_subset(a: &[u32], b: &[u32]) -> bool {
    let mut j = 0;
    for x in a {
        while j < b.len() && b[j] < *x {
            j += 1;
        }
        if j == b.len() || b[j] != *x {
            return false;
        }
        j += 1;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use locus_robots::kinematics::FriWalk;

    /// The prefix-sum position block equals the sequential propagation (4.4).
    #[test]
    fn prefix_sums_match_sequential_propagation() {
        let body = Body::FriWalk(FriWalk { sigma_v2_m2ps2: 0.09, sigma_omega2_rad2ps2: 0.64, ..FriWalk::default() });
        // A curving path the body can follow exactly (the prefix form linearises about the
        // path's own displacements, the sequential one about the model's; they coincide on
        // such a path and differ by the path's lateral slip otherwise).
        let mut poses = vec![Pose::new(1.0, -2.0, 0.3)];
        for k in 0..59 {
            let u = locus_robots::kinematics::OdometryInput::Velocity {
                v_mps: 1.0 + 0.3 * (k as f64 * 0.2).sin(),
                omega_radps: 0.8 * (k as f64 * 0.1).cos(),
                dt_s: 0.1,
            };
            let next = body.propagate(poses.last().expect("non-empty"), &u);
            poses.push(next);
        }
        let lin: Vec<(Matrix3<f64>, Matrix3<f64>)> = (0..poses.len() - 1)
            .map(|j| {
                let u = body.true_input(&poses[j], &poses[j + 1], 0.1);
                body.linearize(&poses[j], &u)
            })
            .collect();
        let n = Matrix3::new(0.003, 0.0001, -0.0002, 0.0001, 0.002, 0.0003, -0.0002, 0.0003, 0.001);
        let prefix = Prefix::new(&poses, &lin.iter().map(|(_, q)| *q).collect::<Vec<_>>());
        for s in [0usize, 7, 30] {
            let mut p = n;
            for k in s + 1..poses.len() {
                let (a, q) = &lin[k - 1];
                p = a * p * a.transpose() + q;
                let fast = prefix.pxy(&poses, &n, s, k);
                let slow = p.fixed_view::<2, 2>(0, 0).into_owned();
                // Relative 1e-9: the two orders of summation differ only by rounding.
                assert!((fast - slow).norm() <= 1e-9 * slow.norm().max(1e-12), "s {s} k {k}: {fast} vs {slow}");
            }
        }
    }

    /// The strided scan finds the same clauses as the exhaustive one on paths sampled at
    /// 100 Hz with the fast-growing noise of thesis Table 4.2 (the case the stride serves).
    #[test]
    fn strided_scan_gives_the_same_clauses() {
        let world = World::builtin("floor").expect("floor");
        let body = Body::FriWalk(FriWalk {
            sigma_v2_m2ps2: 0.09,
            sigma_omega2_rad2ps2: 0.64,
            sigma_v_omega: 0.0,
            odometry_period_s: 0.01,
            ..FriWalk::default()
        });
        let camera = ArucoCamera::table_4_2();
        let platform = Platform { body: &body, camera: &camera, rgbd: None, xi_m: 0.8, dt_s: 0.01 };
        let (r_in, _) = camera.sda.inscribed_circle();
        let cands =
            locus_worlds::candidates::lattice(&world, locus_worlds::candidates::spacing_for_sda(r_in), &[], None)
                .expect("lattice");
        let index = LandmarkIndex::new(&cands, 4.0);
        let paths = locus_worlds::pathgen::planner_paths(&world, 6, 3, 1.0, 0.01).expect("paths");
        let stride = ((SCAN_STRIDE_S / 0.01).floor() as usize).max(1);
        assert!(stride > 1);
        let mut total = 0;
        for p in &paths {
            let fast = path_clauses_with_stride(&world, &platform, &index, p, stride);
            let slow = path_clauses_with_stride(&world, &platform, &index, p, 1);
            assert_eq!(fast.clauses, slow.clauses, "path {}", p.id);
            total += slow.clauses.len();
        }
        assert!(total > 10, "the paths must produce clauses to compare ({total})");
    }

    #[test]
    fn subset_of_sorted_slices() {
        assert!(is_subset(&[1, 3], &[1, 2, 3]));
        assert!(!is_subset(&[1, 4], &[1, 2, 3]));
        assert!(is_subset(&[], &[1]));
    }
}
