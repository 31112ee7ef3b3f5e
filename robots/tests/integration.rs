//! Integration tests of locus-robots: the FilterPy replay of the UKF, the allocation-free UKF
//! predict, filter consistency (NEES) on the thesis chapter 6 setup, and closed-loop drives.

use locus_robots::estimators::Estimator;
use locus_robots::kinematics::{Body, OdometryInput, Unicycle};
use locus_robots::metrics::{mean_nees_bounds, nees, pose_error, prob_within_radius};
use locus_robots::{EstimatorSpec, Pose, UpdateOutcome};
use locus_sensors::{MeasurementModel, RangeToPoints};
use nalgebra::{DVector, Matrix3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Deserialize;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Counts allocations made by the current thread (tests run on parallel threads).
struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the counter is a const-initialised thread-local
// `Cell`, which never allocates.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> usize {
    ALLOCATIONS.with(|c| c.get())
}

#[derive(Deserialize)]
struct Reference {
    filterpy_version: String,
    track_width_m: f64,
    k_sqrt_m: f64,
    range_variance_m2: f64,
    anchors: Vec<[f64; 2]>,
    scenarios: Vec<Scenario>,
}

#[derive(Deserialize)]
struct Scenario {
    name: String,
    alpha: f64,
    beta: f64,
    kappa: f64,
    redraw_sigma_points: bool,
    x0: [f64; 3],
    p0: [[f64; 3]; 3],
    steps: Vec<Step>,
}

#[derive(Deserialize)]
struct Step {
    kind: String,
    #[serde(default)]
    left_m: f64,
    #[serde(default)]
    right_m: f64,
    #[serde(default)]
    anchor_indices: Vec<usize>,
    #[serde(default)]
    z: Vec<f64>,
    x: [f64; 3],
    p: [[f64; 3]; 3],
}

fn matrix(rows: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| rows[i][j])
}

/// Replays FilterPy 1.4.5 (`scripts/filterpy_reference.py`) step by step.
///
/// Tolerance: absolute, after every step, on every covariance entry (m^2, m rad, rad^2):
/// 1e-9 (entries are 1e-4..2e-2, so this is also <= 1e-5 relative); on every state component
/// (m, rad): 1e-9, except where the unscented transform itself is ill-conditioned. A 1-ulp
/// difference in a sigma point (~2e-15 for |x| < 16 m; FilterPy and nalgebra round Cholesky
/// and K differently at that level) moves the weighted mean by up to `sum |Wm_i|` ulps, and
/// `sum |Wm_i|` is ~2e6 for alpha = 1e-3 (but 2e2 for alpha = 0.1): the state tolerance is
/// therefore `max(1e-9, 1e-14 * sum |Wm_i|)`, i.e. 2e-8 for alpha = 1e-3 and 1e-9 for every
/// other scenario. Observed (printed): ~1e-12 or better at alpha >= 0.1, 7e-9 at 1e-3.
#[test]
fn ukf_matches_filterpy_reference() {
    let text = include_str!("data/filterpy_ukf.json");
    let reference: Reference = serde_json::from_str(text).expect("reference JSON parses");
    assert_eq!(reference.filterpy_version, "1.4.5");
    let body = Body::Unicycle(Unicycle {
        wheel_radius_left_m: 0.05,
        wheel_radius_right_m: 0.05,
        track_width_m: reference.track_width_m,
        k_left_sqrt_m: reference.k_sqrt_m,
        k_right_sqrt_m: reference.k_sqrt_m,
        encoder_ticks_per_rev: None,
        max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
        max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
    });
    assert_eq!(reference.scenarios.len(), 5);
    for sc in &reference.scenarios {
        let mut worst_x: f64 = 0.0;
        let mut worst_p: f64 = 0.0;
        let spec = EstimatorSpec::Ukf {
            alpha: sc.alpha,
            beta: sc.beta,
            kappa: sc.kappa,
            redraw_sigma_points: sc.redraw_sigma_points,
        };
        let mut ukf =
            Estimator::new(&spec, &Pose::new(sc.x0[0], sc.x0[1], sc.x0[2]), &matrix(&sc.p0)).expect("valid start");
        let Estimator::Ukf(inner) = &ukf else { panic!("a UKF spec builds a UKF") };
        let wm_l1: f64 = inner.weights().0.iter().map(|w| w.abs()).sum();
        let tol = 1e-9f64.max(1e-14 * wm_l1);
        let (mut predicts, mut updates) = (0, 0);
        for (k, step) in sc.steps.iter().enumerate() {
            match step.kind.as_str() {
                "predict" => {
                    ukf.predict(&body, &OdometryInput::Wheels { left_m: step.left_m, right_m: step.right_m })
                        .expect("predict");
                    predicts += 1;
                }
                "update" => {
                    let model = RangeToPoints {
                        points: step.anchor_indices.iter().map(|&i| reference.anchors[i]).collect(),
                        variances_m2: vec![reference.range_variance_m2; step.anchor_indices.len()],
                    };
                    let out = ukf.update(&model, &DVector::from_column_slice(&step.z)).expect("update");
                    assert!(matches!(out, UpdateOutcome::Fused { .. }));
                    updates += 1;
                }
                other => panic!("unknown step kind {other}"),
            }
            let pose = ukf.pose();
            let x = pose.to_vector();
            let dx = (0..3)
                .map(|i| {
                    let d = x[i] - step.x[i];
                    if i == 2 { locus_robots::wrap_angle(d).abs() } else { d.abs() }
                })
                .fold(0.0, f64::max);
            let dp = (ukf.covariance() - matrix(&step.p)).abs().max();
            worst_x = worst_x.max(dx);
            worst_p = worst_p.max(dp);
            assert!(
                dx <= tol && dp <= 1e-9,
                "{}: step {k} ({}) differs from FilterPy by {dx:e} in x (tolerance {tol:e}), {dp:e} in P",
                sc.name,
                step.kind
            );
        }
        assert!(predicts >= 50 && updates >= 10, "{}: the script covers both steps", sc.name);
        eprintln!(
            "FilterPy replay, {}: worst |dx| = {worst_x:e} (tolerance {tol:e}), worst |dP| = {worst_p:e}",
            sc.name
        );
    }
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn thesis_unicycle(k: f64) -> Body {
    Body::Unicycle(Unicycle {
        wheel_radius_left_m: 0.05,
        wheel_radius_right_m: 0.05,
        track_width_m: 0.4,
        k_left_sqrt_m: k,
        k_right_sqrt_m: k,
        encoder_ticks_per_rev: None,
        max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
        max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
    })
}

fn thesis_anchors() -> RangeToPoints {
    RangeToPoints {
        points: vec![[1.76, -5.3], [-7.2, -5.3], [-7.2, 1.9], [1.9, 1.9], [-1.9, 5.3]],
        variances_m2: vec![1e-2; 5],
    }
}

#[test]
fn ukf_predict_does_not_allocate() {
    let body = thesis_unicycle(0.004);
    for spec in [EstimatorSpec::ukf_default(), EstimatorSpec::Ekf, EstimatorSpec::Nbe] {
        let mut e = Estimator::new(&spec, &Pose::new(0.0, 0.0, 0.1), &(Matrix3::identity() * 1e-3)).expect("valid");
        let input = OdometryInput::Wheels { left_m: 0.01, right_m: 0.012 };
        e.predict(&body, &input).expect("warm-up");
        let before = allocations();
        for _ in 0..100 {
            e.predict(&body, &input).expect("predict");
        }
        assert_eq!(allocations() - before, 0, "{} predict allocated", spec.label());
    }
}

#[test]
fn ukf_range_update_does_not_allocate() {
    let body = thesis_unicycle(0.004);
    let anchors = thesis_anchors();
    let z = DVector::from_column_slice(&[5.0, 4.0, 6.0, 7.0, 8.0]);
    let redraw = EstimatorSpec::Ukf { alpha: 0.1, beta: 2.0, kappa: 0.0, redraw_sigma_points: true };
    for spec in [EstimatorSpec::ukf_default(), redraw] {
        let mut e = Estimator::new(&spec, &Pose::new(-4.5, -1.8, 0.1), &(Matrix3::identity() * 1e-2)).expect("valid");
        let input = OdometryInput::Wheels { left_m: 0.01, right_m: 0.012 };
        let mut allocated = 0;
        for _ in 0..100 {
            e.predict(&body, &input).expect("predict");
            let before = allocations();
            e.update(&anchors, &z).expect("update");
            allocated += allocations() - before;
        }
        assert_eq!(allocated, 0, "the range update allocated");
    }
}

/// Thesis 6.5 setup (k = 0.004 m^1/2, nu = 1e-2 m^2, Table 6.1 anchors), straight line from
/// (-4.5, -1.8) along +x at 10 Hz odometry with a UWB update every second. A consistent
/// filter's mean NEES over independent runs lies in the chi-square interval; the UKF and EKF
/// must pass at 99% confidence (the NBE is not fed ranges, so it is checked only for finite
/// output). The guarantee probability (6.13) must also match the empirical coverage.
#[test]
fn filters_are_consistent_on_the_thesis_setup() {
    let runs = 60;
    let steps = 300;
    let body = thesis_unicycle(0.004);
    let anchors = thesis_anchors();
    let start = Pose::new(-4.5, -1.8, 0.0);
    let p0 = Matrix3::from_diagonal(&nalgebra::Vector3::new(1e-4, 1e-4, 1e-4));
    let truth_input = OdometryInput::Wheels { left_m: 0.05, right_m: 0.05 };
    for spec in [EstimatorSpec::ukf_default(), EstimatorSpec::Ekf] {
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let mut nees_sum = vec![0.0; steps];
        let mut covered = 0usize;
        let mut predicted = 0.0;
        for _ in 0..runs {
            let n0: [f64; 3] = std::array::from_fn(|_| normal(&mut rng));
            let mut truth = start;
            let est0 = Pose::new(start.x_m + 1e-2 * n0[0], start.y_m + 1e-2 * n0[1], start.theta_rad + 1e-2 * n0[2]);
            let mut f = Estimator::new(&spec, &est0, &p0).expect("valid");
            for (k, nees_k) in nees_sum.iter_mut().enumerate() {
                let reading = body.sample_reading(&truth_input, &mut rng);
                truth = body.propagate(&truth, &truth_input);
                f.predict(&body, &reading).expect("predict");
                if k % 10 == 9 {
                    let clean = anchors.predict(&truth.to_vector());
                    let z = DVector::from_iterator(5, clean.iter().map(|r| r + 0.1 * normal(&mut rng)));
                    f.update(&anchors, &z).expect("update");
                }
                let e = pose_error(&f.pose(), &truth);
                *nees_k += nees(&e, &f.covariance()).expect("PD covariance");
                if k % 10 == 8 {
                    // Just before an update (the worst case of thesis 6.5): Pr[||e|| < 0.05].
                    let cov_xy = f.covariance().fixed_view::<2, 2>(0, 0).into_owned();
                    predicted += prob_within_radius(&cov_xy, 0.05);
                    covered += usize::from(e.fixed_rows::<2>(0).norm() < 0.05);
                }
            }
        }
        let (lo, hi) = mean_nees_bounds(3, runs, 0.99);
        // Average over the last 200 steps (after the transient): each step's mean NEES has the
        // chi-square interval above; the average of correlated steps lies inside it too.
        let avg = nees_sum[100..].iter().sum::<f64>() / (runs * (steps - 100)) as f64;
        assert!(avg > lo && avg < hi, "{}: mean NEES {avg} outside [{lo}, {hi}]", spec.label());
        let samples = runs * steps / 10;
        let expected = predicted / samples as f64;
        let observed = covered as f64 / samples as f64;
        // Coverage is correlated along a run; 0.1 absolute is ~4 sigma for 60 independent runs.
        assert!((expected - observed).abs() < 0.1, "{}: guarantee {expected} vs observed {observed}", spec.label());
    }
}

/// The whole robot side of a run: a tracked waypoint drive integrated at 100 Hz (exact arcs,
/// as the ground truth), encoders read at 10 Hz (`true_input` between true poses, then
/// `sample_reading`), a UKF fusing UWB ranges at 1 Hz.
#[test]
fn drive_odometry_and_filter_pipeline() {
    use locus_robots::Drive;
    use locus_robots::drives::SpeedLimits;
    let body = thesis_unicycle(0.004);
    let anchors = thesis_anchors();
    let start = Pose::new(-4.5, -1.8, 0.0);
    let limits = SpeedLimits { max_speed_mps: 1.5, max_forward_accel_mps2: 0.5, max_lateral_accel_mps2: 0.5 };
    let mut drive = Drive::waypoints(&start, &[[0.0, -1.8], [0.0, 1.0], [-5.0, 1.0]], limits, 0.5).expect("valid");
    let duration = drive.duration_s().expect("finite");
    let mut f = Estimator::new(&EstimatorSpec::ukf_default(), &start, &(Matrix3::identity() * 1e-4)).expect("valid");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut truth = start;
    let mut last_odometry = start;
    let mut worst: f64 = 0.0;
    let ticks = (duration / 0.01).ceil() as usize;
    for k in 1..=ticks {
        let t = k as f64 * 0.01;
        let cmd = drive.command(t - 0.01, &truth);
        let u = OdometryInput::Velocity { v_mps: cmd.v_mps, omega_radps: cmd.omega_radps, dt_s: 0.01 };
        truth = body.propagate(&truth, &u);
        if k % 10 == 0 {
            let exact = body.true_input(&last_odometry, &truth, 0.1);
            f.predict(&body, &body.sample_reading(&exact, &mut rng)).expect("predict");
            last_odometry = truth;
        }
        if k % 100 == 0 {
            let clean = anchors.predict(&truth.to_vector());
            let z = DVector::from_iterator(5, clean.iter().map(|r| r + 0.1 * normal(&mut rng)));
            f.update(&anchors, &z).expect("update");
        }
        worst = worst.max(pose_error(&f.pose(), &truth).fixed_rows::<2>(0).norm());
    }
    // Dead reckoning over 1 s plus UWB at sigma 0.1 m: the position sigma stays below ~0.07 m;
    // 0.25 m is a > 3.5 sigma bound over the ~25 s run.
    assert!(worst < 0.25, "worst position error {worst}");
    let end = drive.reference(duration).pose;
    assert!((truth.x_m - end.x_m).hypot(truth.y_m - end.y_m) < 0.01, "the drive reached its goal");
}
