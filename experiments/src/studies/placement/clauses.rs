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

use super::cover::is_sorted_subset;
use locus_robots::kinematics::Body;
use locus_robots::metrics::u_p;
use locus_sensors::MeasurementModel;
use locus_sensors::camera::{ArucoCamera, LandmarkIndex};
use locus_sensors::rgbd::{RgbdCamera, WallFaces};
use locus_worlds::pathgen::sample_poses;
use locus_worlds::paths::RecordedPath;
use locus_worlds::sight::SightCache;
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
#[derive(Clone, Copy)]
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

/// A symmetric 2x2 matrix `[xx, xy; xy, yy]`.
#[derive(Clone, Copy, Debug, Default)]
struct Sym {
    xx: f64,
    xy: f64,
    yy: f64,
}

impl Sym {
    /// `a b^T + b a^T`.
    fn sym_outer(a: Vector2<f64>, b: Vector2<f64>) -> Sym {
        Sym { xx: 2.0 * a.x * b.x, xy: a.x * b.y + a.y * b.x, yy: 2.0 * a.y * b.y }
    }
    /// The symmetric part of `m`.
    fn of(m: &Matrix2<f64>) -> Sym {
        Sym { xx: m[(0, 0)], xy: 0.5 * (m[(0, 1)] + m[(1, 0)]), yy: m[(1, 1)] }
    }
    fn outer(a: Vector2<f64>) -> Sym {
        Sym { xx: a.x * a.x, xy: a.x * a.y, yy: a.y * a.y }
    }
    fn scaled(self, f: f64) -> Sym {
        Sym { xx: f * self.xx, xy: f * self.xy, yy: f * self.yy }
    }
}

impl std::ops::Add for Sym {
    type Output = Sym;
    fn add(self, o: Sym) -> Sym {
        Sym { xx: self.xx + o.xx, xy: self.xy + o.xy, yy: self.yy + o.yy }
    }
}

impl std::ops::Sub for Sym {
    type Output = Sym;
    fn sub(self, o: Sym) -> Sym {
        Sym { xx: self.xx - o.xx, xy: self.xy - o.xy, yy: self.yy - o.yy }
    }
}

/// The position block of `P(s -> k) = S(p_k - p_s) N S^T + sum_{j=s}^{k-1} S(p_k - q_j) Q_j S^T`
/// (`q_j = p_{j+1}` the position after step `j`) for any pair `(s, k)` in O(1).
///
/// With `w_k = (-y_k, x_k)` the shear's column and `u_j = w(q_j)`, the block is a quadratic
/// form in `w_k` whose coefficients are prefix sums over `j`. Split into what depends on `k`
/// alone and on `s` alone,
/// `P_xy(s, k) = K_k + T_s + (w_k g_s^T + g_s w_k^T) + alpha_s w_k w_k^T`, with
///
/// - `K_k = Qxy_k + sym(w_k C_k) - sym(UC_k) + q_k w_k w_k^T - sym(w_k QU_k) + QUU_k`,
/// - `T_s = N_xy - sym(w_s c_N) + N_thth w_s w_s^T - Qxy_s + sym(UC_s) - QUU_s`,
/// - `g_s = c_N - N_thth w_s - C_s + QU_s`, `alpha_s = N_thth - q_s`,
///
/// where the capitals are prefix sums up to the step before (`Qxy`: position blocks of `Q_j`,
/// `C`: its position-heading column, `q`: its heading variance, `UC = sum u_j C_j^T`,
/// `QU = sum q_j u_j`, `QUU = sum q_j u_j u_j^T`), `c_N` and `N_thth` the same parts of `N`,
/// and `sym(M) = M + M^T`. A probe of the violation scan is then a dozen flops.
struct Prefix {
    /// Per sample `k`: `w_k`, `w_k w_k^T` and `K_k`.
    w: Vec<Vector2<f64>>,
    ww: Vec<Sym>,
    kk: Vec<Sym>,
    /// Per sample `s`: the prefix sums `C_s`, `q_s`, `QU_s` and `-Qxy_s + sym(UC_s) - QUU_s`.
    c: Vec<Vector2<f64>>,
    q: Vec<f64>,
    qu: Vec<Vector2<f64>>,
    rest: Vec<Sym>,
}

/// The start's terms of [`Prefix`]: `T_s`, `g_s`, `alpha_s`.
struct Start {
    t: Sym,
    g: Vector2<f64>,
    alpha: f64,
}

impl Prefix {
    fn new(poses: &[Pose], noise: &[Matrix3<f64>]) -> Self {
        let n = noise.len();
        let w_of = |p: &Pose| Vector2::new(-p.y_m, p.x_m);
        let mut out = Prefix {
            w: poses.iter().take(n + 1).map(w_of).collect(),
            ww: Vec::with_capacity(n + 1),
            kk: Vec::with_capacity(n + 1),
            c: Vec::with_capacity(n + 1),
            q: Vec::with_capacity(n + 1),
            qu: Vec::with_capacity(n + 1),
            rest: Vec::with_capacity(n + 1),
        };
        let (mut qxy, mut c, mut uc, mut q, mut qu, mut quu) =
            (Sym::default(), Vector2::zeros(), Matrix2::zeros(), 0.0, Vector2::zeros(), Sym::default());
        for k in 0..=n {
            if k > 0 {
                let qj = &noise[k - 1];
                let u = out.w[k];
                let cj = Vector2::new(qj[(0, 2)], qj[(1, 2)]);
                qxy = qxy + Sym::of(&qj.fixed_view::<2, 2>(0, 0).into_owned());
                c += cj;
                uc += u * cj.transpose();
                q += qj[(2, 2)];
                qu += u * qj[(2, 2)];
                quu = quu + Sym::outer(u).scaled(qj[(2, 2)]);
            }
            let w = out.w[k];
            let ww = Sym::outer(w);
            let suc = Sym::of(&(uc + uc.transpose()));
            out.kk.push(qxy + Sym::sym_outer(w, c) - suc + ww.scaled(q) - Sym::sym_outer(w, qu) + quu);
            out.ww.push(ww);
            out.c.push(c);
            out.q.push(q);
            out.qu.push(qu);
            out.rest.push(suc - qxy - quu);
        }
        out
    }

    /// The terms of start `s` with the pose fix `n`.
    fn start(&self, n: &Matrix3<f64>, s: usize) -> Start {
        let cn = Vector2::new(n[(0, 2)], n[(1, 2)]);
        let nth = n[(2, 2)];
        let w = self.w[s];
        let t = Sym::of(&n.fixed_view::<2, 2>(0, 0).into_owned()) - Sym::sym_outer(w, cn)
            + self.ww[s].scaled(nth)
            + self.rest[s];
        Start { t, g: cn - w * nth - self.c[s] + self.qu[s], alpha: nth - self.q[s] }
    }

    /// `u_p^2` of the position block of `P(s -> k)` for the start terms `st` of `s`, as
    /// [`lam_sym`] computes it.
    fn up2(&self, st: &Start, k: usize) -> f64 {
        let (w, ww, kk) = (self.w[k], self.ww[k], self.kk[k]);
        let xx = kk.xx + st.t.xx + 2.0 * w.x * st.g.x + st.alpha * ww.xx;
        let xy = kk.xy + st.t.xy + w.x * st.g.y + w.y * st.g.x + st.alpha * ww.xy;
        let yy = kk.yy + st.t.yy + 2.0 * w.y * st.g.y + st.alpha * ww.yy;
        lam_sym(xx, xy, yy)
    }

    /// Position block of `P(s -> k)` starting from `n` at sample `s` (for tests).
    #[cfg(test)]
    fn pxy(&self, n: &Matrix3<f64>, s: usize, k: usize) -> Matrix2<f64> {
        let st = self.start(n, s);
        let (w, ww, kk) = (self.w[k], self.ww[k], self.kk[k]);
        let xx = kk.xx + st.t.xx + 2.0 * w.x * st.g.x + st.alpha * ww.xx;
        let xy = kk.xy + st.t.xy + w.x * st.g.y + w.y * st.g.x + st.alpha * ww.xy;
        let yy = kk.yy + st.t.yy + 2.0 * w.y * st.g.y + st.alpha * ww.yy;
        Matrix2::new(xx, xy, xy, yy)
    }
}

/// `max(max eig, 0)` of the symmetric `[a, b; b, d]` (`u_p^2`, (4.5), of a position block;
/// 0 for NaN entries).
fn lam_sym(a: f64, b: f64, d: f64) -> f64 {
    let mean = 0.5 * (a + d);
    let r = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    (mean + r).max(0.0)
}

/// The test `sqrt(v) > xi` for `v` in `[0, inf]` (what [`lam_sym`] returns) as one comparison
/// `v >= threshold`, with no square root per probe.
///
/// Exact: the correctly rounded `sqrt` is non-decreasing, so the `v` passing the test are an
/// up-set of the non-negative doubles, whose bit patterns are ordered like their values; the
/// threshold is its least element, found by bisection over the bits (`None`: no `v` passes,
/// as for a NaN or infinite `xi`).
fn sqrt_over_threshold(xi: f64) -> Option<f64> {
    let over = |bits: u64| f64::from_bits(bits).sqrt() > xi;
    let (mut lo, mut hi) = (0u64, f64::INFINITY.to_bits());
    if over(lo) {
        return Some(0.0);
    }
    if !over(hi) {
        return None;
    }
    // Invariant: !over(lo) && over(hi).
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if over(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(f64::from_bits(hi))
}

/// A certified upper bound on the computed `u_p^2` ([`Prefix::up2`]) of `P(s -> k)` over a
/// whole range `s < k <= g`, in O(1): the violation scan skips every probe up to the largest
/// `g` whose bound is below the threshold, landing on exactly the probe it would reach
/// probing one by one (each skipped probe is provably not over).
///
/// The bound, on `P(s -> k) = S(p_k - p_s) N S^T + sum_{j=s}^{k-1} S(p_k - q_j) Q_j S^T`: the
/// position block of `S(d) M S(d)^T` is `M_xy + sym(w c^T) + m_thth w w^T` with `|w| = |d|`
/// and `c` the position-heading column of `M`, so its largest eigenvalue is at most
/// `lam(M_xy) + 2 |d| |c| + max(m_thth, 0) |d|^2` (Weyl), and that of a sum at most the sum
/// of the terms'. `|p_k - q_j|` is at most the arc length from `q_j` to `p_g`, so every term
/// is a polynomial in the arc lengths with prefix-sum coefficients (exact on a straight path).
///
/// Round-off is covered with the textbook bound `gamma_m = m eps` for sums and products of
/// depth `m` (here at most the path's samples plus a few dozen), times the sum of the absolute
/// values of everything added: `slack_m2` for the distance between the computed `u_p^2` and
/// the exact one (a `11 (|N| + sum_j |Q_j|) (1 + |x|)^2` magnitude, taken as 32), `gamma` times
/// the bound's own magnitude for its evaluation, `e_l_m` for the arc lengths; each is doubled
/// again to cover the rounding of the slack itself.
struct Certify {
    /// Arc length up to sample `i`, m (computed; non-decreasing).
    l: Vec<f64>,
    /// Prefix sums over steps `j < i` of `lam(Q_xy)` (Gershgorin), `|c_j|`, `L_{j+1} |c_j|`,
    /// `q_j`, `L_{j+1} q_j`, `L_{j+1}^2 q_j` (`q_j` the heading variance, at least 0).
    a0: Vec<f64>,
    c0: Vec<f64>,
    c1: Vec<f64>,
    q0: Vec<f64>,
    q1: Vec<f64>,
    q2: Vec<f64>,
    /// `N`'s `lam(N_xy)` (Gershgorin), `|c_N|` and `max(N_thth, 0)`, rounded up.
    n_lam: f64,
    n_c: f64,
    n_th: f64,
    /// What the computed arc length differences may fall short by, m.
    e_l_m: f64,
    /// Relative round-off of the bound's evaluation.
    gamma: f64,
    /// How far the computed `u_p^2` may exceed the exact one, m^2.
    slack_m2: f64,
}

impl Certify {
    /// `None` when some input is not finite (then nothing is skipped).
    fn new(poses: &[Pose], noise: &[Matrix3<f64>], n: &Matrix3<f64>) -> Option<Self> {
        let eps = f64::EPSILON / 2.0;
        let up = 1.0 + 4.0 * eps;
        let steps = noise.len();
        let depth = (steps + 32) as f64;
        let mut out = Certify {
            l: Vec::with_capacity(steps + 1),
            a0: Vec::with_capacity(steps + 1),
            c0: Vec::with_capacity(steps + 1),
            c1: Vec::with_capacity(steps + 1),
            q0: Vec::with_capacity(steps + 1),
            q1: Vec::with_capacity(steps + 1),
            q2: Vec::with_capacity(steps + 1),
            n_lam: up * ((n[(0, 0)].max(n[(1, 1)]) + n[(0, 1)].abs()).max(0.0)),
            n_c: up * n[(0, 2)].hypot(n[(1, 2)]),
            n_th: n[(2, 2)].max(0.0),
            e_l_m: 0.0,
            gamma: 0.0,
            slack_m2: 0.0,
        };
        let (mut l, mut a0, mut c0, mut c1, mut q0, mut q1, mut q2) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        // sum_j max |Q_j entry| and max |coordinate|: the magnitude of the prefix-sum terms.
        let (mut q_abs, mut x_abs) = (0.0f64, 0.0f64);
        let n_abs = n.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for i in 0..=steps {
            let p = &poses[i];
            x_abs = x_abs.max(p.x_m.abs()).max(p.y_m.abs());
            if i > 0 {
                let prev = &poses[i - 1];
                l += (p.x_m - prev.x_m).hypot(p.y_m - prev.y_m);
                let qj = &noise[i - 1];
                let a = up * ((qj[(0, 0)].max(qj[(1, 1)]) + qj[(0, 1)].abs()).max(0.0));
                let c = up * qj[(0, 2)].hypot(qj[(1, 2)]);
                let q = qj[(2, 2)].max(0.0);
                // L_{j+1} with j = i - 1: the arc length at sample i.
                a0 += a;
                c0 += c;
                c1 += l * c;
                q0 += q;
                q1 += l * q;
                q2 += l * l * q;
                q_abs += qj.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            }
            out.l.push(l);
            out.a0.push(a0);
            out.c0.push(c0);
            out.c1.push(c1);
            out.q0.push(q0);
            out.q1.push(q1);
            out.q2.push(q2);
        }
        out.e_l_m = 2.0 * (8.0 * depth * eps * l);
        out.gamma = 2.0 * (8.0 * depth * eps);
        let magnitude = 32.0 * (n_abs + q_abs) * (1.0 + x_abs) * (1.0 + x_abs);
        out.slack_m2 = 2.0 * (8.0 * depth * eps * magnitude);
        let finite =
            [l, a0, c0, c1, q0, q1, q2, out.n_lam, out.n_c, out.n_th, out.slack_m2].iter().all(|v| v.is_finite());
        finite.then_some(out)
    }

    /// An upper bound on [`Prefix::up2`] of `P(s -> k)` for every `s < k <= g`.
    fn bound(&self, s: usize, g: usize) -> f64 {
        let lg = self.l[g] + self.e_l_m;
        let ls = lg - self.l[s];
        let d = |v: &[f64]| v[g] - v[s];
        let t = |v: &[f64]| v[g] + v[s];
        let start = self.n_lam + 2.0 * ls * self.n_c + self.n_th * ls * ls;
        let raw = start
            + d(&self.a0)
            + 2.0 * (lg * d(&self.c0) - d(&self.c1))
            + (lg * lg * d(&self.q0) - 2.0 * lg * d(&self.q1) + d(&self.q2));
        let magnitude = start
            + t(&self.a0)
            + 2.0 * (lg * t(&self.c0) + t(&self.c1))
            + (lg * lg * t(&self.q0) + 2.0 * lg * t(&self.q1) + t(&self.q2));
        (raw + self.gamma * magnitude + self.slack_m2) * (1.0 + 8.0 * f64::EPSILON)
    }
}

/// The first `k > s` whose `u_p^2` (by `prefix`, start terms `start`) reaches `threshold`,
/// probing every `stride`-th sample from `s` and refining inside the stride that first goes
/// over. With `cert`, the probes up to the largest `g` it certifies are skipped (`guess`: the
/// previous start's `g`, where the search begins): the same answer, fewer probes.
#[allow(clippy::too_many_arguments)]
fn first_violation(
    prefix: &Prefix,
    start: &Start,
    threshold: f64,
    s: usize,
    stride: usize,
    n_samples: usize,
    cert: Option<&Certify>,
    guess: &mut usize,
) -> Option<usize> {
    let over = |k: usize| prefix.up2(start, k) >= threshold;
    let last = n_samples - 1;
    // Samples s + 1 ..= safe are certified not over.
    let mut safe = s;
    if let Some(c) = cert.filter(|_| s < last) {
        let ok = |g: usize| c.bound(s, g) < threshold;
        let g = (*guess).clamp(s + 1, last);
        if ok(g) {
            // Grow from the guess by doubling steps.
            safe = g;
            let mut step = stride;
            while safe < last {
                let t = (safe + step).min(last);
                if !ok(t) {
                    break;
                }
                safe = t;
                step *= 2;
            }
        } else {
            // Shrink: bisect between s (nothing certified) and the failed guess.
            let (mut lo, mut hi) = (s, g);
            while hi - lo > stride {
                let mid = lo + (hi - lo) / 2;
                if ok(mid) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            safe = lo;
        }
        *guess = safe;
    }
    // Probes are s + i stride (the last one capped at the final sample); all those up to
    // `safe` are not over.
    let mut k = s + 1 + (safe - s) / stride * stride;
    while k < n_samples {
        let probe = (k + stride - 1).min(last);
        if probe > safe && over(probe) {
            // Refine inside the stride (samples up to `safe` are not over).
            return (k.max(safe + 1)..=probe).find(|&j| over(j));
        }
        k = probe + 1;
    }
    None
}

/// A sample's wall measurement for the EKF: `H^T`, `H` (at the true pose) and `R`.
type WallStep = (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>);

/// The clauses of one path.
pub fn path_clauses(world: &World, platform: &Platform<'_>, index: &LandmarkIndex, path: &RecordedPath) -> PathClauses {
    let mut sight = SightCache::new(world, index.points().len());
    path_clauses_cached(world, platform, index, path, &mut sight)
}

/// [`path_clauses`] with a line-of-sight cache over `index`'s points that the caller keeps
/// across paths (its answers stay exact; consecutive paths through the same corridors reuse
/// them).
pub fn path_clauses_cached(
    world: &World,
    platform: &Platform<'_>,
    index: &LandmarkIndex,
    path: &RecordedPath,
    sight: &mut SightCache<'_>,
) -> PathClauses {
    path_clauses_each(world, std::slice::from_ref(platform), index, path, sight).remove(0)
}

/// [`path_clauses_cached`] for several platforms that differ only in their RGB-D camera and
/// `xi` (a study's configurations with and without it): what the landmark camera sees and the
/// odometry along the path are computed once for all of them. The clauses of each are those
/// of [`path_clauses_cached`] with it.
///
/// # Panics
/// If `platforms` is empty, or two of them do not share one body and one landmark camera (the
/// same objects) and the sample period (a caller's bug).
pub fn path_clauses_each(
    world: &World,
    platforms: &[Platform<'_>],
    index: &LandmarkIndex,
    path: &RecordedPath,
    sight: &mut SightCache<'_>,
) -> Vec<PathClauses> {
    let first = &platforms[0];
    // The same objects, not equal values: a NaN field would make a platform unequal to itself.
    assert!(
        platforms[1..].iter().all(|p| std::ptr::eq(p.body, first.body)
            && std::ptr::eq(p.camera, first.camera)
            && p.dt_s.to_bits() == first.dt_s.to_bits()),
        "platforms sharing a path view share the body, landmark camera and sample period"
    );
    let stride = ((SCAN_STRIDE_S / first.dt_s).floor() as usize).max(1);
    let view = PathView::new(first, index, path, sight);
    platforms.iter().map(|p| view.clauses(world, p, index, stride, true)).collect()
}

/// Candidates in view at every sample, flattened: sample `j` sees
/// `items[offsets[j]..offsets[j + 1]]` (ascending).
struct Visible {
    offsets: Vec<usize>,
    items: Vec<u32>,
}

impl Visible {
    fn at(&self, j: usize) -> &[u32] {
        &self.items[self.offsets[j]..self.offsets[j + 1]]
    }
}

/// [`path_clauses`] with an explicit scan stride in samples, and whether the NBE scan skips
/// the probes [`Certify`] proves below the target (the same clauses, fewer probes).
#[cfg(test)]
fn path_clauses_with_stride(
    world: &World,
    platform: &Platform<'_>,
    index: &LandmarkIndex,
    path: &RecordedPath,
    stride: usize,
    certify: bool,
    sight: &mut SightCache<'_>,
) -> PathClauses {
    PathView::new(platform, index, path, sight).clauses(world, platform, index, stride, certify)
}

/// What clause generation needs of a path that does not depend on the RGB-D camera or `xi`:
/// its poses, the landmark candidates in view at each, and the odometry between them.
struct PathView {
    poses: Vec<Pose>,
    visible: Visible,
    /// Candidates seen anywhere along the path, ascending.
    seen: Vec<u32>,
    /// Per step, `(I + dG/dp, B E B^T)` along the (true) path.
    lin: Vec<(Matrix3<f64>, Matrix3<f64>)>,
}

impl PathView {
    fn new(platform: &Platform<'_>, index: &LandmarkIndex, path: &RecordedPath, sight: &mut SightCache<'_>) -> Self {
        let poses = sample_poses(path);
        let n_samples = poses.len();
        let mut visible = Visible { offsets: Vec::with_capacity(n_samples + 1), items: Vec::new() };
        visible.offsets.push(0);
        if n_samples < 2 {
            return Self { poses, visible, seen: Vec::new(), lin: Vec::new() };
        }
        // Candidates in view at every sample; line of sight through the cache (the camera
        // moves a few centimetres between samples, so most answers are reused).
        let mut buf = Vec::new();
        for p in &poses {
            platform.camera.visible_with(index, p, &mut buf, |i, origin, q| sight.line_of_sight(i, origin, q));
            visible.items.extend_from_slice(&buf);
            visible.offsets.push(visible.items.len());
        }
        // Sorted and distinct by marking (a sort of every sighting cost more than the scan).
        let mut marked = vec![false; index.points().len()];
        for &c in &visible.items {
            marked[c as usize] = true;
        }
        let seen = (0..marked.len() as u32).filter(|&c| marked[c as usize]).collect();
        // Step inputs and their process noise along the (true) path.
        let dt: Vec<f64> = path.samples.windows(2).map(|w| (w[1].t_s - w[0].t_s).max(1e-9)).collect();
        let inputs: Vec<_> =
            (0..n_samples - 1).map(|j| platform.body.true_input(&poses[j], &poses[j + 1], dt[j])).collect();
        let lin = (0..n_samples - 1).map(|j| platform.body.linearize(&poses[j], &inputs[j])).collect();
        Self { poses, visible, seen, lin }
    }

    /// The path's clauses for `platform` (whose body, landmark camera and period made this
    /// view).
    fn clauses(
        &self,
        world: &World,
        platform: &Platform<'_>,
        index: &LandmarkIndex,
        stride: usize,
        certify: bool,
    ) -> PathClauses {
        let (poses, visible, lin) = (&self.poses, &self.visible, &self.lin);
        let n_samples = poses.len();
        let mut out = PathClauses::default();
        if n_samples < 2 {
            return out;
        }
        out.seen = self.seen.clone();
        let n = platform.camera.covariance.matrix();
        let xi = platform.xi_m;

        // The first k > s with u_p(P(s -> k)) > xi, if any.
        let mut violation: Box<dyn FnMut(usize) -> Option<usize>> = match platform.rgbd {
            None => {
                let noise: Vec<Matrix3<f64>> = lin.iter().map(|(_, q)| *q).collect();
                let prefix = Prefix::new(poses, &noise);
                let cert = if certify { Certify::new(poses, &noise, &n) } else { None };
                // `u_p > xi` as `u_p^2 >= threshold` (exactly the same verdicts).
                let threshold = sqrt_over_threshold(xi);
                let mut guess = 0usize;
                Box::new(move |s: usize| {
                    let start = prefix.start(&n, s);
                    first_violation(&prefix, &start, threshold?, s, stride, n_samples, cert.as_ref(), &mut guess)
                })
            }
            Some(rgbd) => {
                // Wall measurements available at every sample (model, H at the true pose, R).
                let faces = WallFaces::new(world);
                // With `H^T` once per sample instead of twice per start and step (a transpose is
                // exact: the same products).
                let walls: Vec<Option<WallStep>> = poses
                    .iter()
                    .map(|p| {
                        let w = rgbd.visible_walls_in(world, &faces, p);
                        if w.is_empty() {
                            return None;
                        }
                        let m = rgbd.model(&w);
                        let x = nalgebra::Vector3::new(p.x_m, p.y_m, p.theta_rad);
                        let h = m.jacobian(&x);
                        Some((h.transpose(), h, m.noise_covariance()))
                    })
                    .collect();
                Box::new(move |s: usize| {
                    let mut p = n;
                    for k in s + 1..n_samples {
                        let (a, q) = &lin[k - 1];
                        p = a * p * a.transpose() + q;
                        if let Some((ht, h, r)) = &walls[k] {
                            let ph = DMatrix::from_iterator(3, 3, p.iter().copied());
                            let s_mat = h * &ph * ht + r;
                            if let Some(s_inv) = s_mat.try_inverse() {
                                let k_gain = &ph * ht * s_inv;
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
        let n_candidates = index.points().len();
        let mut count = vec![0u32; n_candidates];
        // The candidates with a non-zero count, ascending: the window's clause.
        let mut members: Vec<u32> = Vec::new();
        let (mut lo, mut hi) = (0usize, 0usize); // samples lo..hi are in the window
        let mut last: Option<Vec<u32>> = None;
        // Whether the previous start's clause came from `members` and `members` has not changed
        // since (then this start's clause is the same and its verdict too): Some(was empty).
        let mut unchanged: Option<bool> = None;
        for s in 0..n_samples {
            let Some(k) = violation(s) else { break };
            // Window = samples s..k (k excluded: the violation happens there).
            while hi < k {
                for &c in visible.at(hi) {
                    let n = &mut count[c as usize];
                    if *n == 0 {
                        if let Err(at) = members.binary_search(&c) {
                            members.insert(at, c);
                        }
                        unchanged = None;
                    }
                    *n += 1;
                }
                hi += 1;
            }
            while lo < s {
                for &c in visible.at(lo) {
                    let n = &mut count[c as usize];
                    *n -= 1;
                    if *n == 0 {
                        if let Ok(at) = members.binary_search(&c) {
                            members.remove(at);
                        }
                        unchanged = None;
                    }
                }
                lo += 1;
            }
            // k may move left of hi (non-monotone windows): rebuild exactly in that rare case.
            let clause: Vec<u32> = if hi > k {
                unchanged = None;
                let mut v: Vec<u32> = (s..k).flat_map(|j| visible.at(j).iter().copied()).collect();
                v.sort_unstable();
                v.dedup();
                v
            } else {
                match unchanged {
                    // The same clause as the previous start's: an empty one is counted again, any
                    // other was kept or dropped then and would be now.
                    Some(true) => {
                        out.empty_windows += 1;
                        continue;
                    }
                    Some(false) => continue,
                    None => {
                        unchanged = Some(members.is_empty());
                        members.clone()
                    }
                }
            };
            if clause.is_empty() {
                out.empty_windows += 1;
                continue;
            }
            match &last {
                Some(prev) if is_sorted_subset(prev, &clause) => continue,
                Some(prev) if is_sorted_subset(&clause, prev) => {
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use locus_robots::kinematics::FriWalk;

    /// The simulated FriWalk of thesis Table 4.2 at 100 Hz (the thesis-size experiments').
    fn table_4_2_walker() -> Body {
        Body::FriWalk(FriWalk {
            sigma_v2_m2ps2: 0.09,
            sigma_omega2_rad2ps2: 0.64,
            sigma_v_omega: 0.0,
            odometry_period_s: 0.01,
            ..FriWalk::default()
        })
    }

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
                let fast = prefix.pxy(&n, s, k);
                let slow = p.fixed_view::<2, 2>(0, 0).into_owned();
                // Relative 1e-9: the two orders of summation differ only by rounding.
                assert!((fast - slow).norm() <= 1e-9 * slow.norm().max(1e-12), "s {s} k {k}: {fast} vs {slow}");
            }
        }
    }

    /// The candidate lattice of `world` for `camera`'s SDA and its index.
    fn floor_lattice(world: &World, camera: &ArucoCamera) -> (Vec<[f64; 2]>, LandmarkIndex) {
        let (r_in, _) = camera.sda.inscribed_circle();
        let cands =
            locus_worlds::candidates::lattice(world, locus_worlds::candidates::spacing_for_sda(r_in), &[], None)
                .expect("lattice");
        let index = LandmarkIndex::new(&cands, 4.0);
        (cands, index)
    }

    /// One path view scanned for several platforms gives each the clauses it gets alone: no
    /// platform's windows or counts leak into another's. (That the view computes what the
    /// per-platform generator did before it existed rests on the golden snapshot and the
    /// thesis-size summaries, byte-identical across the change.)
    #[test]
    fn one_view_for_several_platforms_gives_each_its_own_clauses() {
        let world = World::builtin("floor").expect("floor");
        let body = table_4_2_walker();
        let camera = ArucoCamera::table_4_2();
        let rgbd = RgbdCamera::table_4_5();
        let with = Platform { body: &body, camera: &camera, rgbd: Some(&rgbd), xi_m: 0.8, dt_s: 0.01 };
        let without = Platform { rgbd: None, ..with };
        let tighter = Platform { xi_m: 0.5, ..without };
        let (cands, index) = floor_lattice(&world, &camera);
        let paths = locus_worlds::pathgen::planner_paths(&world, 4, 5, 1.0, 0.01).expect("paths");
        let mut sight = SightCache::new(&world, cands.len());
        let mut counts = [0; 3];
        for p in &paths {
            let each = path_clauses_each(&world, &[with, without, tighter], &index, p, &mut sight);
            for (k, platform) in [with, without, tighter].iter().enumerate() {
                let alone = path_clauses_cached(&world, platform, &index, p, &mut sight);
                assert_eq!(each[k].clauses, alone.clauses, "path {}, platform {k}", p.id);
                assert_eq!((each[k].empty_windows, &each[k].seen), (alone.empty_windows, &alone.seen));
                counts[k] += alone.clauses.len();
            }
        }
        // The platforms differ: RGB-D walls leave fewer clauses, a tighter xi more.
        assert!(counts[0] < counts[1] && counts[1] < counts[2], "clauses per platform {counts:?}");
    }

    /// The strided scan finds the same clauses as the exhaustive one on paths sampled at
    /// 100 Hz with the fast-growing noise of thesis Table 4.2 (the case the stride serves).
    #[test]
    fn strided_scan_gives_the_same_clauses() {
        let world = World::builtin("floor").expect("floor");
        let body = table_4_2_walker();
        let camera = ArucoCamera::table_4_2();
        let platform = Platform { body: &body, camera: &camera, rgbd: None, xi_m: 0.8, dt_s: 0.01 };
        let (cands, index) = floor_lattice(&world, &camera);
        let paths = locus_worlds::pathgen::planner_paths(&world, 6, 3, 1.0, 0.01).expect("paths");
        let stride = ((SCAN_STRIDE_S / 0.01).floor() as usize).max(1);
        assert!(stride > 1);
        let mut total = 0;
        for p in &paths {
            let mut sight = SightCache::new(&world, cands.len());
            let fast = path_clauses_with_stride(&world, &platform, &index, p, stride, false, &mut sight);
            let slow = path_clauses_with_stride(&world, &platform, &index, p, 1, false, &mut sight);
            assert_eq!(fast.clauses, slow.clauses, "path {}", p.id);
            total += slow.clauses.len();
        }
        assert!(total > 10, "the paths must produce clauses to compare ({total})");
    }

    /// For every start, the scan that skips certified probes returns the same violation as
    /// the one that probes them all, and the bound holds at every sample it covers; on the
    /// 100 Hz planner paths of Table 4.2 and on random walks with random (PSD) noise and
    /// lateral slip, at several strides. The skip must also save probes there.
    #[test]
    fn certified_skip_gives_the_same_violations() {
        use rand::{RngExt, SeedableRng};
        let check = |poses: &[Pose], noise: &[Matrix3<f64>], n: &Matrix3<f64>, xi: f64, stride: usize| -> usize {
            let prefix = Prefix::new(poses, noise);
            let cert = Certify::new(poses, noise, n).expect("finite inputs");
            let threshold = sqrt_over_threshold(xi).expect("finite xi");
            let n_samples = poses.len();
            let (mut guess, mut unused) = (0usize, 0usize);
            let mut certified = 0;
            for s in 0..n_samples {
                let start = prefix.start(n, s);
                let plain = first_violation(&prefix, &start, threshold, s, stride, n_samples, None, &mut unused);
                let before = guess;
                let skip = first_violation(&prefix, &start, threshold, s, stride, n_samples, Some(&cert), &mut guess);
                assert_eq!(plain, skip, "s {s} stride {stride} guess {before} -> {guess}");
                if guess > s {
                    certified += guess - s;
                    let b = cert.bound(s, guess);
                    assert!(b < threshold);
                    for k in s + 1..=guess {
                        assert!(prefix.up2(&start, k) <= b, "s {s} k {k}");
                    }
                }
            }
            certified
        };
        // Planner paths at 100 Hz with the noise of Table 4.2, as clause generation builds them.
        let world = World::builtin("floor").expect("floor");
        let body = table_4_2_walker();
        let n = ArucoCamera::table_4_2().covariance.matrix();
        let paths = locus_worlds::pathgen::planner_paths(&world, 3, 5, 1.0, 0.01).expect("paths");
        let mut certified = 0;
        for p in &paths {
            let poses = sample_poses(p);
            let noise: Vec<Matrix3<f64>> = (0..poses.len() - 1)
                .map(|j| {
                    let dt = (p.samples[j + 1].t_s - p.samples[j].t_s).max(1e-9);
                    body.linearize(&poses[j], &body.true_input(&poses[j], &poses[j + 1], dt)).1
                })
                .collect();
            for (xi, stride) in [(0.8, 16), (0.3, 16), (0.8, 1), (2.0, 5)] {
                certified += check(&poses, &noise, &n, xi, stride);
            }
        }
        assert!(certified > 0, "the bound must certify probes on the thesis's paths");
        // Random walks: sharp turns, sideways steps, correlated random noise.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20 {
            let mut poses = vec![Pose::new(rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0), 0.0)];
            let mut noise = Vec::new();
            for _ in 0..400 {
                let p = *poses.last().expect("non-empty");
                let th = p.theta_rad + rng.random_range(-0.5..0.5);
                let (fwd, side) = (rng.random_range(0.0..0.05), rng.random_range(-0.01..0.01));
                poses.push(Pose::new(
                    p.x_m + fwd * th.cos() - side * th.sin(),
                    p.y_m + fwd * th.sin() + side * th.cos(),
                    th,
                ));
                let g = Matrix3::from_fn(|_, _| rng.random_range(-0.01..0.01));
                noise.push(g * g.transpose());
            }
            let g = Matrix3::from_fn(|_, _| rng.random_range(-0.05..0.05));
            let n0 = g * g.transpose();
            for (xi, stride) in [(0.05, 4), (0.1, 1), (0.2, 7)] {
                check(&poses, &noise, &n0, xi, stride);
            }
        }
    }

    /// `v >= sqrt_over_threshold(xi)` decides `sqrt(v) > xi` exactly, also next to the
    /// threshold and for the edge values of `xi`.
    #[test]
    fn threshold_decides_like_the_square_root() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut xis = vec![0.8, 0.0, -1.0, 1e-300, 1e300, f64::MIN_POSITIVE, f64::MAX];
        xis.extend((0..200).map(|_| rng.random_range(0.0..3.0)));
        for xi in xis {
            let t = sqrt_over_threshold(xi).expect("a finite xi has a threshold");
            let below = if t > 0.0 { f64::from_bits(t.to_bits() - 1) } else { 0.0 };
            let mut vs = vec![0.0, t, below, f64::from_bits(t.to_bits() + 1), xi * xi, f64::INFINITY];
            vs.extend((0..200).map(|_| rng.random_range(0.0..9.0)));
            for v in vs {
                assert_eq!(v >= t, v.sqrt() > xi, "xi {xi} v {v} t {t}");
            }
            assert!(t == 0.0 || below.sqrt() <= xi, "xi {xi}: the least such v");
        }
        assert_eq!(sqrt_over_threshold(f64::NAN), None);
        assert_eq!(sqrt_over_threshold(f64::INFINITY), None);
    }

    #[test]
    fn subset_of_sorted_slices() {
        assert!(is_sorted_subset(&[1, 3], &[1, 2, 3]));
        assert!(!is_sorted_subset(&[1, 4], &[1, 2, 3]));
        assert!(is_sorted_subset(&[], &[1]));
    }
}
