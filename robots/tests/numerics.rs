//! The estimators' numerics under abuse (issue 9, "robust numerics"): seeded random episodes
//! drive the EKF, the UKF (three parametrisations, each on its stack path and, in lockstep,
//! on its allocating path) and the NBE through long outages, measurement noise from 1e-12 to
//! 1e6, headings at and near +-pi, pose fixes and range rounds to 1..8 anchors (some
//! collinear, coincident, or at the robot), and check after every step that
//!
//! - every step succeeds (a numerical failure that the filters neither avoid nor repair would
//!   end a run),
//! - the state is finite with the heading in (-pi, pi],
//! - the covariance is finite, exactly symmetric and positive semi-definite to 1e-9 relative
//!   to each variance: the correlation matrix `D^-1/2 P D^-1/2` (`D = diag P`) has no
//!   eigenvalue below -1e-9, and a zero variance has zero covariances,
//! - the two paths of each UKF agree bit for bit (repairs included).
//!
//! `filters_stay_symmetric_psd_under_abuse` runs 10^7 filter steps (release builds, as CI runs
//! them); `..._small` runs 10^5 in every build. With `--nocapture` they print how many steps
//! needed a repair ([`Repairs`]) and under which inputs.

use locus_robots::estimators::{Estimator, EstimatorError, EstimatorSpec, Repairs};
use locus_robots::kinematics::{Body, FriWalk, OdometryInput, Unicycle};
use locus_sensors::{MeasurementModel, PoseFix, RangeToPoints};
use locus_worlds::Pose;
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Tolerance of the PSD assertion, relative to each variance (see the module docs).
const PSD_TOL: f64 = 1e-9;

/// The ranges of a [`RangeToPoints`] without its in-place form: the UKF takes its allocating
/// path (the stack path's twin).
struct Allocating<'a>(&'a RangeToPoints);

impl MeasurementModel for Allocating<'_> {
    fn dim(&self) -> usize {
        self.0.dim()
    }
    fn predict(&self, state: &Vector3<f64>) -> DVector<f64> {
        self.0.predict(state)
    }
    fn jacobian(&self, state: &Vector3<f64>) -> DMatrix<f64> {
        self.0.jacobian(state)
    }
    fn noise_covariance(&self) -> DMatrix<f64> {
        self.0.noise_covariance()
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// `10^u`, `u` uniform in `[lo, hi]`.
fn log_uniform(rng: &mut ChaCha8Rng, lo_exp: f64, hi_exp: f64) -> f64 {
    10f64.powf(uniform(rng, lo_exp, hi_exp))
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// A heading: half of them at or within 1e-16..1 rad of +-pi.
fn heading(rng: &mut ChaCha8Rng) -> f64 {
    match rng.random_range(0..10) {
        0 => PI,
        1 => -PI,
        2..=4 => {
            let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
            sign * (PI - log_uniform(rng, -16.0, 0.0))
        }
        _ => uniform(rng, -PI, PI),
    }
}

/// A random symmetric PSD matrix `V diag(l) V^T`: `V` the identity with eigenvalues
/// log-uniform in `[10^lo, 10^hi]`, or a random rotation with eigenvalues within 8 decades of
/// each other (a wider spread, rotated, is not PSD after rounding: that would test the
/// generator); with `zeros`, one eigenvalue is zero now and then.
fn random_covariance(rng: &mut ChaCha8Rng, lo_exp: f64, hi_exp: f64, zeros: bool) -> Matrix3<f64> {
    let rotated = rng.random_range(0..4) != 0;
    let (lo, hi) = if rotated {
        let base = uniform(rng, lo_exp, hi_exp);
        (base, (base + 8.0).min(hi_exp))
    } else {
        (lo_exp, hi_exp)
    };
    let mut l = Vector3::from_fn(|_, _| log_uniform(rng, lo, hi));
    if zeros && rng.random_range(0..8) == 0 {
        l[rng.random_range(0..3)] = 0.0;
    }
    let v = if rotated {
        let axis = nalgebra::Unit::new_normalize(Vector3::from_fn(|_, _| normal(rng)));
        Rotation3::from_axis_angle(&axis, uniform(rng, -PI, PI)).into_inner()
    } else {
        Matrix3::identity()
    };
    let p = v * Matrix3::from_diagonal(&l) * v.transpose();
    (p + p.transpose()) * 0.5
}

/// A draw from `N(0, p)` (`p` symmetric PSD).
fn gaussian(rng: &mut ChaCha8Rng, p: &Matrix3<f64>) -> Vector3<f64> {
    let eig = p.symmetric_eigen();
    let n = Vector3::from_fn(|i, _| eig.eigenvalues[i].max(0.0).sqrt() * normal(rng));
    eig.eigenvectors * n
}

fn random_body(rng: &mut ChaCha8Rng) -> Body {
    if rng.random::<bool>() {
        let k = |rng: &mut ChaCha8Rng| if rng.random_range(0..10) == 0 { 0.0 } else { log_uniform(rng, -6.0, 0.0) };
        Body::Unicycle(Unicycle {
            wheel_radius_left_m: uniform(rng, 0.03, 0.3),
            wheel_radius_right_m: uniform(rng, 0.03, 0.3),
            track_width_m: uniform(rng, 0.1, 1.5),
            k_left_sqrt_m: k(rng),
            k_right_sqrt_m: k(rng),
            encoder_ticks_per_rev: None,
            max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
            max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
        })
    } else {
        let sv = log_uniform(rng, -12.0, 2.0);
        let so = log_uniform(rng, -12.0, 2.0);
        // Perfectly correlated (singular E) now and then.
        let rho = match rng.random_range(0..6) {
            0 => 1.0,
            1 => -1.0,
            _ => uniform(rng, -1.0, 1.0),
        };
        Body::FriWalk(FriWalk {
            track_width_m: uniform(rng, 0.3, 1.0),
            wheel_radius_m: 0.1,
            sigma_v2_m2ps2: sv,
            sigma_omega2_rad2ps2: so,
            sigma_v_omega: rho * (sv * so).sqrt() * (1.0 - 1e-15),
            odometry_period_s: log_uniform(rng, -2.0, 0.0),
            max_angular_rate_radps: FriWalk::DEFAULT_MAX_ANGULAR_RATE_RADPS,
            max_angular_accel_radps2: FriWalk::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
        })
    }
}

/// The filters under test, in pairs where the UKF runs twice: `[ekf, nbe, (ukf, ukf twin)...]`.
fn specs() -> Vec<(&'static str, EstimatorSpec)> {
    vec![
        ("ekf", EstimatorSpec::Ekf),
        ("nbe", EstimatorSpec::Nbe),
        ("ukf a=0.1", EstimatorSpec::ukf_default()),
        ("ukf a=1 redraw", EstimatorSpec::Ukf { alpha: 1.0, beta: 2.0, kappa: 0.0, redraw_sigma_points: true }),
        ("ukf a=1e-3", EstimatorSpec::Ukf { alpha: 1e-3, beta: 2.0, kappa: 0.0, redraw_sigma_points: false }),
    ]
}

/// What one filter step was, for the tally of which inputs needed repairs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Op {
    /// `"predict"`, `"pose fix"` or `"ranges"`.
    kind: &'static str,
    /// The prior's heading variance is at least 1 rad^2 (the UKF's sigma points then spread
    /// over a sizeable part of the circle).
    wide_heading: bool,
    /// The smallest measurement noise variance (a pose fix: eigenvalue) is at most 1e-8
    /// (m^2 or rad^2); false for predicts.
    precise: bool,
}

impl Op {
    fn new(kind: &'static str, prior: &Matrix3<f64>, min_noise: f64) -> Self {
        Self { kind, wide_heading: prior[(2, 2)] >= 1.0, precise: min_noise <= 1e-8 }
    }
}

/// What a batch of episodes found.
#[derive(Default)]
struct Tally {
    steps: u64,
    episodes: u64,
    /// Steps per (filter, op).
    steps_by: BTreeMap<(String, Op), u64>,
    /// Repairs per (filter, matrix repaired, op).
    repairs: BTreeMap<(String, &'static str, Op), u64>,
    /// Failed steps: (episode, step, filter, op, error), the first few.
    failures: Vec<(usize, usize, String, Op, String)>,
    failure_count: u64,
    /// Episodes in which a filter had a failed step (a run it would have ended), per filter.
    failed_episodes: BTreeMap<String, u64>,
    /// Failed steps per (filter, error kind).
    failure_kinds: BTreeMap<(String, &'static str), u64>,
    violation_count: u64,
    /// Broken invariants: (episode, step, filter, what), the first few.
    violations: Vec<(usize, usize, String, String)>,
}

impl Tally {
    fn merge(&mut self, other: Tally) {
        self.steps += other.steps;
        self.episodes += other.episodes;
        for (k, v) in other.steps_by {
            *self.steps_by.entry(k).or_default() += v;
        }
        for (k, v) in other.repairs {
            *self.repairs.entry(k).or_default() += v;
        }
        self.failures.extend(other.failures);
        self.failure_count += other.failure_count;
        for (k, v) in other.failed_episodes {
            *self.failed_episodes.entry(k).or_default() += v;
        }
        for (k, v) in other.failure_kinds {
            *self.failure_kinds.entry(k).or_default() += v;
        }
        self.violation_count += other.violation_count;
        self.violations.extend(other.violations);
    }
}

/// Why `e` breaks the invariants of the module docs, if it does.
fn violation(e: &Estimator) -> Option<String> {
    let pose = e.pose();
    if !(pose.is_finite() && pose.theta_rad > -PI && pose.theta_rad <= PI) {
        return Some(format!("state {pose:?}"));
    }
    let p = e.covariance();
    if !p.iter().all(|v| v.is_finite()) {
        return Some(format!("non-finite covariance {p:?}"));
    }
    for i in 0..3 {
        for j in 0..i {
            if p[(i, j)].to_bits() != p[(j, i)].to_bits() {
                return Some(format!("asymmetric covariance {p:?}"));
            }
        }
    }
    let d = p.diagonal();
    let mut scale = Vector3::zeros();
    for i in 0..3 {
        if d[i] < 0.0 {
            return Some(format!("negative variance {p:?}"));
        }
        if d[i] == 0.0 {
            if (0..3).any(|j| p[(i, j)] != 0.0) {
                return Some(format!("zero variance with a covariance {p:?}"));
            }
        } else {
            scale[i] = 1.0 / d[i].sqrt();
        }
    }
    let c =
        Matrix3::from_fn(|i, j| if scale[i] == 0.0 || scale[j] == 0.0 { 0.0 } else { p[(i, j)] * scale[i] * scale[j] });
    let min = c.symmetric_eigenvalues().min();
    if min < -PSD_TOL {
        return Some(format!("not PSD: correlation eigenvalue {min:e}, P = {p:?}"));
    }
    None
}

fn kind(e: &EstimatorError) -> &'static str {
    match e {
        EstimatorError::InvalidSpec(_) => "invalid spec",
        EstimatorError::InvalidInput { .. } => "invalid input",
        EstimatorError::NonFinite { .. } => "non-finite",
        EstimatorError::NonPsdCovariance { .. } => "not PSD",
        EstimatorError::SingularInnovation { .. } => "singular S",
        EstimatorError::DimensionMismatch { .. } => "dimension",
    }
}

fn bits(e: &Estimator) -> Vec<u64> {
    let p = e.pose();
    [p.x_m, p.y_m, p.theta_rad].iter().chain(e.covariance().iter()).map(|v| v.to_bits()).collect()
}

/// Runs episode `ep` (`ops` operations, each stepping every filter) into `tally`.
fn episode(ep: usize, ops: usize, tally: &mut Tally) {
    tally.episodes += 1;
    let mut rng = ChaCha8Rng::seed_from_u64(0x6e75_6d65_7269_6373 ^ ep as u64);
    let body = random_body(&mut rng);
    let spread = if rng.random_range(0..4) == 0 { 1e4 } else { 50.0 };
    let mut truth =
        Pose::new(uniform(&mut rng, -spread, spread), uniform(&mut rng, -spread, spread), heading(&mut rng));
    let cov0 = random_covariance(&mut rng, -12.0, 2.0, true);
    let err = gaussian(&mut rng, &cov0);
    let est0 = Pose::new(truth.x_m + err[0], truth.y_m + err[1], truth.theta_rad + err[2]);
    let names: Vec<String> = specs()
        .iter()
        .flat_map(|(n, s)| {
            let twin = matches!(s, EstimatorSpec::Ukf { .. });
            std::iter::once(n.to_string()).chain(twin.then(|| format!("{n} (allocating)")))
        })
        .collect();
    let mut filters: Vec<Estimator> = specs()
        .iter()
        .flat_map(|(_, s)| {
            let e = Estimator::new(s, &est0, &cov0).expect("a valid start");
            let twin = matches!(s, EstimatorSpec::Ukf { .. }).then(|| e.clone());
            std::iter::once(e).chain(twin)
        })
        .collect();
    let mut failed = vec![false; filters.len()];
    let mut step = 0;
    let mut op = 0;
    while op < ops {
        // Half predicts, half updates: about three episodes in four have a long outage (100 to
        // 1500 predicts), which then takes about a third of their steps.
        let kind = rng.random_range(0..10);
        if kind < 5 {
            // An outage: predicts without updates, now and then a long one.
            let n = match rng.random_range(0..500) {
                0 => rng.random_range(100..1500),
                1..=50 => rng.random_range(5..20),
                _ => rng.random_range(1..=2),
            };
            let n = n.min(ops - op);
            let fast = rng.random_range(0..5) == 0;
            for _ in 0..n {
                let v_mps = if fast { 20.0 * normal(&mut rng) } else { normal(&mut rng) };
                let omega_radps = match rng.random_range(0..5) {
                    0 => 0.0,
                    1 => 30.0 * normal(&mut rng),
                    _ => normal(&mut rng),
                };
                let dt_s = if rng.random_range(0..50) == 0 { 0.0 } else { log_uniform(&mut rng, -4.0, 0.0) };
                let input = match &body {
                    Body::Unicycle(u) => {
                        let half = 0.5 * omega_radps * u.track_width_m;
                        OdometryInput::Wheels { left_m: (v_mps - half) * dt_s, right_m: (v_mps + half) * dt_s }
                    }
                    Body::FriWalk(_) => OdometryInput::Velocity { v_mps, omega_radps, dt_s },
                };
                truth = body.propagate(&truth, &input);
                let reading = body.sample_reading(&input, &mut rng);
                for k in 0..filters.len() {
                    let op_kind = Op::new("predict", &filters[k].covariance(), f64::INFINITY);
                    let before = filters[k].repairs();
                    let prior = (filters[k].pose(), filters[k].covariance());
                    let r = filters[k].predict(&body, &reading).map_err(|e| {
                        let c = format!("{e} [prior {prior:?}, reading {reading:?}]");
                        (e, c)
                    });
                    record(tally, ep, step, &names[k], op_kind, &mut filters[k], before, r.map(|_| ()), &mut failed[k]);
                }
                step += 1;
                op += 1;
            }
        } else if kind < 7 {
            // A pose fix, heading near +-pi now and then.
            let n = random_covariance(&mut rng, -12.0, 6.0, false);
            let noise = gaussian(&mut rng, &n);
            let mut z = DVector::from_vec(vec![truth.x_m + noise[0], truth.y_m + noise[1], truth.theta_rad + noise[2]]);
            if rng.random_range(0..6) == 0 {
                z[2] = heading(&mut rng);
            }
            z[2] = locus_worlds::wrap_angle(z[2]);
            let min_noise = n.symmetric_eigenvalues().min();
            let model = PoseFix { covariance: n };
            for k in 0..filters.len() {
                let op_kind = Op::new("pose fix", &filters[k].covariance(), min_noise);
                let before = filters[k].repairs();
                let prior = (filters[k].pose(), filters[k].covariance());
                let r = filters[k].update(&model, &z).map_err(|e| {
                    let c = format!("{e} [prior {prior:?}, fix {model:?}, z {z:?}]");
                    (e, c)
                });
                record(tally, ep, step, &names[k], op_kind, &mut filters[k], before, r.map(|_| ()), &mut failed[k]);
            }
            step += 1;
            op += 1;
        } else {
            // A range round to 1..8 anchors: scattered, collinear, coincident or at the robot.
            let m = rng.random_range(1..=8);
            let layout = rng.random_range(0..6);
            let centre = [truth.x_m, truth.y_m];
            let reach = log_uniform(&mut rng, -1.0, 2.0);
            let mut points: Vec<[f64; 2]> = Vec::with_capacity(m);
            let dir = uniform(&mut rng, -PI, PI);
            let origin =
                [centre[0] + reach * uniform(&mut rng, -1.0, 1.0), centre[1] + reach * uniform(&mut rng, -1.0, 1.0)];
            for i in 0..m {
                let p = match layout {
                    // On one line (through the robot or not).
                    0 | 1 => {
                        let t = reach * uniform(&mut rng, -1.0, 1.0);
                        let o = if layout == 0 { centre } else { origin };
                        [o[0] + t * dir.cos(), o[1] + t * dir.sin()]
                    }
                    // All at one place.
                    2 => origin,
                    // One at the robot's true position, the rest scattered.
                    3 if i == 0 => centre,
                    // At the estimate of the first filter.
                    4 if i == 0 => {
                        let e = filters[0].pose();
                        [e.x_m, e.y_m]
                    }
                    _ => [
                        centre[0] + reach * uniform(&mut rng, -1.0, 1.0),
                        centre[1] + reach * uniform(&mut rng, -1.0, 1.0),
                    ],
                };
                points.push(p);
            }
            let variances_m2: Vec<f64> = if rng.random::<bool>() {
                vec![log_uniform(&mut rng, -12.0, 6.0); m]
            } else {
                (0..m).map(|_| log_uniform(&mut rng, -12.0, 6.0)).collect()
            };
            let min_var = variances_m2.iter().copied().fold(f64::INFINITY, f64::min);
            let model = RangeToPoints { points, variances_m2 };
            let truth_v = truth.to_vector();
            let z = model
                .predict(&truth_v)
                .zip_map(&DVector::from_column_slice(&model.variances_m2), |d, v| d + v.sqrt() * normal(&mut rng));
            let slow = Allocating(&model);
            for k in 0..filters.len() {
                let op_kind = Op::new("ranges", &filters[k].covariance(), min_var);
                let before = filters[k].repairs();
                let twin = names[k].ends_with("(allocating)");
                let prior = (filters[k].pose(), filters[k].covariance());
                let r = if twin { filters[k].update(&slow, &z) } else { filters[k].update(&model, &z) }.map_err(|e| {
                    let c = format!("{e} [prior {prior:?}, ranges {model:?}, z {z:?}]");
                    (e, c)
                });
                record(tally, ep, step, &names[k], op_kind, &mut filters[k], before, r.map(|_| ()), &mut failed[k]);
            }
            step += 1;
            op += 1;
        }
        // Each UKF and its twin agree bit for bit.
        for k in 0..filters.len() {
            if names[k].ends_with("(allocating)")
                && (bits(&filters[k]) != bits(&filters[k - 1]) || filters[k].repairs() != filters[k - 1].repairs())
                && tally.violations.len() < 20
            {
                tally.violations.push((ep, step, names[k].clone(), "stack and allocating paths differ".into()));
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn record(
    tally: &mut Tally,
    ep: usize,
    step: usize,
    name: &str,
    op: Op,
    filter: &mut Estimator,
    repairs_before: Repairs,
    result: Result<(), (EstimatorError, String)>,
    failed: &mut bool,
) {
    tally.steps += 1;
    *tally.steps_by.entry((name.to_string(), op)).or_default() += 1;
    let now = filter.repairs();
    for (what, n) in
        [("P", now.covariance - repairs_before.covariance), ("S", now.innovation - repairs_before.innovation)]
    {
        if n > 0 {
            *tally.repairs.entry((name.to_string(), what, op)).or_default() += n;
        }
    }
    // Only the first failure or violation of a filter in an episode is kept as an example.
    if let Err((e, context)) = result {
        tally.failure_count += 1;
        *tally.failure_kinds.entry((name.to_string(), kind(&e))).or_default() += 1;
        if !*failed {
            *tally.failed_episodes.entry(name.to_string()).or_default() += 1;
            if tally.failures.len() < 40 {
                tally.failures.push((ep, step, name.to_string(), op, context));
            }
        }
        *failed = true;
    }
    if let Some(v) = violation(filter) {
        tally.violation_count += 1;
        if !*failed && tally.violations.len() < 40 {
            tally.violations.push((ep, step, name.to_string(), v));
        }
        *failed = true;
    }
}

/// Runs episodes `0..` of `ops` operations until `steps` filter steps are done, on the
/// available cores; the episodes (and so the result) do not depend on the thread count.
fn run(steps: u64, ops: usize) -> Tally {
    let per_episode = (ops * filters_per_episode()) as u64;
    let episodes = steps.div_ceil(per_episode) as usize;
    let next = AtomicUsize::new(0);
    let total = Mutex::new(Tally::default());
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(8);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                let mut mine = Tally::default();
                loop {
                    let ep = next.fetch_add(1, Ordering::Relaxed);
                    if ep >= episodes {
                        break;
                    }
                    episode(ep, ops, &mut mine);
                }
                total.lock().unwrap_or_else(|e| e.into_inner()).merge(mine);
            });
        }
    });
    let mut t = total.into_inner().unwrap_or_else(|e| e.into_inner());
    t.failures.sort();
    t.violations.sort();
    t
}

fn filters_per_episode() -> usize {
    specs().iter().map(|(_, s)| if matches!(s, EstimatorSpec::Ukf { .. }) { 2 } else { 1 }).sum()
}

/// Prints what the episodes found (`--nocapture` shows it) and checks the module's claims.
fn report_and_check(t: &Tally, steps: u64) {
    let repairs: u64 = t.repairs.iter().filter(|((f, _, _), _)| !f.ends_with("(allocating)")).map(|(_, n)| n).sum();
    eprintln!(
        "{} filter steps: {repairs} repairs (stack paths; each allocating twin made the same), {} failed steps, {} \
         steps breaking invariants",
        t.steps, t.failure_count, t.violation_count
    );
    for ((f, what, op), n) in &t.repairs {
        if f.ends_with("(allocating)") {
            continue;
        }
        let of = t.steps_by.get(&(f.clone(), *op)).copied().unwrap_or(0);
        eprintln!(
            "  {f:<16} {what} repaired {n:>5} of {of:>8} {} steps ({} heading variance, {} noise)",
            op.kind,
            if op.wide_heading { ">= 1 rad^2" } else { "< 1 rad^2" },
            if op.precise { "<= 1e-8" } else { "> 1e-8" },
        );
    }
    for ((f, k), n) in &t.failure_kinds {
        eprintln!("  {f}: {n} failed ({k})");
    }
    for (f, n) in &t.failed_episodes {
        eprintln!("  {f}: failed in {n} of {} episodes", t.episodes);
    }
    for f in &t.failures {
        eprintln!("  failure: {f:?}");
    }
    for v in &t.violations {
        eprintln!("  violation: {v:?}");
    }
    assert!(t.steps >= steps, "{} steps", t.steps);
    assert!(t.violations.is_empty(), "invariants broken: {:?}", t.violations.first());
    assert_eq!(t.failure_count, 0, "failed steps, first: {:?}", t.failures.first());
}

#[test]
fn filters_stay_symmetric_psd_under_abuse_small() {
    let t = run(100_000, 1_000);
    report_and_check(&t, 100_000);
}

/// The CI variant: 10^7 steps, 5 to 25 s in release on a shared 2-core machine (the 10^5-step
/// variant takes 3 s in a debug build, which runs only that one).
#[test]
#[cfg_attr(debug_assertions, ignore = "10^7 steps: run in release (cargo test --release)")]
fn filters_stay_symmetric_psd_under_abuse() {
    let t = run(10_000_000, 2_000);
    report_and_check(&t, 10_000_000);
}
