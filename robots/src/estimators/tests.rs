use super::*;
use crate::kinematics::{FriWalk, Unicycle};
use locus_sensors::{PoseFix, RangeToPoints};
use proptest::prelude::*;
use std::f64::consts::PI;

fn unicycle() -> Body {
    Body::Unicycle(Unicycle {
        wheel_radius_left_m: 0.05,
        wheel_radius_right_m: 0.05,
        track_width_m: 0.5,
        k_left_sqrt_m: 0.004,
        k_right_sqrt_m: 0.004,
        encoder_ticks_per_rev: None,
        max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
        max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
    })
}

fn anchors() -> RangeToPoints {
    // Thesis Table 6.1, nu = 1e-2 m^2 (thesis 6.5).
    RangeToPoints {
        points: vec![[1.76, -5.3], [-7.2, -5.3], [-7.2, 1.9], [1.9, 1.9], [-1.9, 5.3]],
        variances_m2: vec![1e-2; 5],
    }
}

fn specs() -> Vec<EstimatorSpec> {
    vec![
        EstimatorSpec::Ekf,
        EstimatorSpec::ukf_default(),
        EstimatorSpec::Ukf { alpha: 1.0, beta: 2.0, kappa: 0.0, redraw_sigma_points: true },
        EstimatorSpec::Nbe,
    ]
}

fn cov0() -> Matrix3<f64> {
    Matrix3::new(0.01, 0.002, 0.0, 0.002, 0.02, 0.001, 0.0, 0.001, 0.005)
}

#[test]
fn labels_and_spec_serde() {
    let labels: Vec<String> = specs().iter().map(|s| s.label()).collect();
    assert_eq!(labels, ["ekf", "ukf", "ukf", "nbe"]);
    let ukf: EstimatorSpec = serde_json::from_str(r#"{"Ukf":{}}"#).expect("all UKF fields default");
    assert_eq!(ukf, EstimatorSpec::ukf_default());
    let ukf: EstimatorSpec =
        serde_json::from_str(r#"{"Ukf":{"alpha":0.5,"redraw_sigma_points":true}}"#).expect("valid");
    assert_eq!(ukf, EstimatorSpec::Ukf { alpha: 0.5, beta: 2.0, kappa: 0.0, redraw_sigma_points: true });
    assert!(serde_json::from_str::<EstimatorSpec>(r#"{"Ukf":{"gamma":1}}"#).is_err());
    assert_eq!(serde_json::from_str::<EstimatorSpec>(r#""Nbe""#).expect("unit variant"), EstimatorSpec::Nbe);
    for s in specs() {
        let e = Estimator::new(&s, &Pose::default(), &cov0()).expect("valid");
        assert_eq!(e.label(), s.label());
    }
}

#[test]
fn invalid_specs_name_the_field() {
    let bad = [
        (EstimatorSpec::Ukf { alpha: 0.0, beta: 2.0, kappa: 0.0, redraw_sigma_points: false }, "alpha"),
        (EstimatorSpec::Ukf { alpha: 0.5, beta: f64::NAN, kappa: 0.0, redraw_sigma_points: false }, "beta"),
        (EstimatorSpec::Ukf { alpha: 0.5, beta: 2.0, kappa: -3.0, redraw_sigma_points: false }, "kappa"),
    ];
    for (spec, field) in bad {
        assert_eq!(spec.validate().unwrap_err().field, field);
        match Estimator::new(&spec, &Pose::default(), &cov0()) {
            Err(EstimatorError::InvalidSpec(e)) => assert_eq!(e.field, field),
            other => panic!("expected InvalidSpec, got {other:?}"),
        }
    }
}

#[test]
fn ekf_and_nbe_predict_is_4_4() {
    let body = unicycle();
    let pose = Pose::new(1.0, 2.0, 0.4);
    let input = OdometryInput::Wheels { left_m: 0.05, right_m: 0.07 };
    let (a, b) = body.jacobians(&pose, &input);
    let expected = a * cov0() * a.transpose() + b * body.input_covariance(&input) * b.transpose();
    for spec in [EstimatorSpec::Ekf, EstimatorSpec::Nbe] {
        let mut e = Estimator::new(&spec, &pose, &cov0()).expect("valid");
        e.predict(&body, &input).expect("finite");
        assert!((e.covariance() - expected).norm() < 1e-15);
        assert_eq!(e.pose(), body.propagate(&pose, &input));
    }
}

#[test]
fn nbe_resets_on_pose_fix_and_ignores_ranges() {
    let n = Matrix3::new(34e-4, -2e-6, -1e-6, -2e-6, 30e-4, -8e-6, -1e-6, -8e-6, 1e-3);
    let mut e = Estimator::new(&EstimatorSpec::Nbe, &Pose::default(), &cov0()).expect("valid");
    let out = e.update(&anchors(), &DVector::from_element(5, 3.0)).expect("ignored is not an error");
    assert_eq!(out, UpdateOutcome::Ignored);
    assert_eq!(e.covariance(), cov0());
    let fix = PoseFix { covariance: n };
    let out = e.update(&fix, &DVector::from_vec(vec![1.0, 2.0, 3.5])).expect("valid fix");
    assert_eq!(out, UpdateOutcome::Reset);
    assert_eq!(e.covariance(), n);
    let p = e.pose();
    assert!((p.x_m - 1.0).abs() < 1e-15 && (p.theta_rad - (3.5 - 2.0 * PI)).abs() < 1e-15);
}

#[test]
fn ekf_pose_fix_update_is_the_information_form() {
    let x0 = Pose::new(0.3, -0.2, 0.1);
    let n = Matrix3::from_diagonal(&Vector3::new(0.02, 0.01, 0.003));
    let z = Vector3::new(0.4, -0.1, 0.15);
    let mut e = Estimator::new(&EstimatorSpec::Ekf, &x0, &cov0()).expect("valid");
    let out = e.update(&PoseFix { covariance: n }, &DVector::from_column_slice(z.as_slice())).expect("update");
    let pi = cov0().try_inverse().expect("PD");
    let ni = n.try_inverse().expect("PD");
    let post = (pi + ni).try_inverse().expect("PD");
    let mean = post * (pi * x0.to_vector() + ni * z);
    assert!((e.covariance() - post).norm() < 1e-14);
    assert!((e.pose().to_vector() - mean).norm() < 1e-14);
    let UpdateOutcome::Fused { nis } = out else { panic!("EKF fuses") };
    let y = z - x0.to_vector();
    assert!((nis - y.dot(&((cov0() + n).try_inverse().expect("PD") * y))).abs() < 1e-12);
}

#[test]
fn ukf_sigma_points_reproduce_mean_and_covariance() {
    for spec in [
        EstimatorSpec::ukf_default(),
        EstimatorSpec::Ukf { alpha: 1e-3, beta: 2.0, kappa: 0.0, redraw_sigma_points: false },
        EstimatorSpec::Ukf { alpha: 1.0, beta: 0.0, kappa: 2.0, redraw_sigma_points: true },
    ] {
        let Estimator::Ukf(f) = Estimator::new(&spec, &Pose::new(1.0, 2.0, 0.3), &cov0()).expect("valid") else {
            panic!("a UKF spec builds a UKF")
        };
        let (wm, wc) = f.weights();
        assert!((wm.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        let pts = f.sigma_points().expect("PD");
        let mean = pts.iter().zip(wm).fold(Vector3::zeros(), |a, (p, w)| a + p * *w);
        let cov = pts.iter().zip(wc).fold(Matrix3::zeros(), |a, (p, w)| {
            let d = p - Vector3::new(1.0, 2.0, 0.3);
            a + d * d.transpose() * *w
        });
        // alpha = 1e-3 weights are ~1e6: cancellation costs ~6 digits.
        assert!((mean - Vector3::new(1.0, 2.0, 0.3)).norm() < 1e-8, "{spec:?}");
        // The centre point has zero deviation, so Wc_0's extra (1 - alpha^2 + beta) is inert.
        assert!((cov - cov0()).norm() < 1e-9 * cov0().norm().max(1.0) * 10.0, "{spec:?}: {cov}");
    }
}

#[test]
fn ukf_and_ekf_agree_for_nearly_linear_steps() {
    // Small uncertainty and short steps: the UT and the linearisation coincide to second order.
    let p0 = cov0() * 1e-4;
    let body = unicycle();
    let input = OdometryInput::Wheels { left_m: 0.02, right_m: 0.021 };
    let mut ekf = Estimator::new(&EstimatorSpec::Ekf, &Pose::new(-1.0, 0.5, 0.2), &p0).expect("valid");
    let mut ukf = Estimator::new(&EstimatorSpec::ukf_default(), &Pose::new(-1.0, 0.5, 0.2), &p0).expect("valid");
    for _ in 0..20 {
        ekf.predict(&body, &input).expect("ok");
        ukf.predict(&body, &input).expect("ok");
    }
    let z = DVector::from_iterator(5, anchors().predict(&ekf.pose().to_vector()).iter().map(|r| r + 0.01));
    ekf.update(&anchors(), &z).expect("ok");
    ukf.update(&anchors(), &z).expect("ok");
    let rel = (ekf.covariance() - ukf.covariance()).norm() / ekf.covariance().norm();
    assert!(rel < 1e-3, "relative covariance difference {rel}");
    assert!((ekf.pose().to_vector() - ukf.pose().to_vector()).norm() < 1e-5);
}

#[test]
fn ukf_handles_heading_across_pi() {
    // Sigma points straddle +-pi: the circular mean and wrapped residuals keep the mean at pi
    // and the heading variance unchanged (no 2 pi jumps).
    let p0 = Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 0.01));
    let mut ukf = Estimator::new(&EstimatorSpec::ukf_default(), &Pose::new(0.0, 0.0, PI), &p0).expect("valid");
    let body = unicycle();
    ukf.predict(&body, &OdometryInput::Wheels { left_m: 0.0, right_m: 0.0 }).expect("ok");
    assert!(wrap_angle(ukf.pose().theta_rad - PI).abs() < 1e-12);
    assert!((ukf.covariance()[(2, 2)] - 0.01).abs() < 1e-6, "{}", ukf.covariance());
}

#[test]
fn singular_start_and_error_paths() {
    let body = unicycle();
    for spec in specs() {
        // A perfectly known start is legal (UKF uses the symmetric square root).
        let mut e = Estimator::new(&spec, &Pose::default(), &Matrix3::zeros()).expect("zero covariance is PSD");
        e.predict(&body, &OdometryInput::Wheels { left_m: 0.1, right_m: 0.1 }).expect("ok");
        assert!(e.covariance()[(0, 0)] > 0.0);
        let before = e.clone();
        // Non-finite odometry is refused and the state is unchanged.
        let err = e.predict(&body, &OdometryInput::Wheels { left_m: f64::NAN, right_m: 0.1 }).unwrap_err();
        assert!(matches!(err, EstimatorError::InvalidInput { stage: "predict", .. }), "{err}");
        assert_eq!(e, before);
        if spec != EstimatorSpec::Nbe {
            let err = e.update(&anchors(), &DVector::from_element(4, 1.0)).unwrap_err();
            assert!(matches!(err, EstimatorError::DimensionMismatch { what: "z", expected: 5, got: 4 }), "{err}");
            // Zero measurement noise and zero prior along the measured directions: S singular.
            let mut exact = Estimator::new(&spec, &Pose::default(), &Matrix3::zeros()).expect("valid");
            let fix = PoseFix { covariance: Matrix3::zeros() };
            let err = exact.update(&fix, &DVector::from_element(3, 0.0)).unwrap_err();
            assert!(matches!(err, EstimatorError::SingularInnovation { .. }), "{}: {err}", spec.label());
            assert_eq!(exact.covariance(), Matrix3::zeros());
        }
        assert_eq!(e, before);
    }
    let indefinite = Matrix3::new(1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    for spec in specs() {
        match Estimator::new(&spec, &Pose::default(), &indefinite) {
            Err(EstimatorError::NonPsdCovariance { min_eigenvalue, .. }) => {
                assert!((min_eigenvalue + 1.0).abs() < 1e-12)
            }
            other => panic!("expected NonPsdCovariance, got {other:?}"),
        }
        let err = Estimator::new(&spec, &Pose { x_m: f64::NAN, y_m: 0.0, theta_rad: 0.0 }, &cov0()).unwrap_err();
        assert!(matches!(err, EstimatorError::InvalidInput { stage: "new", .. }));
        let mut e = Estimator::new(&spec, &Pose::default(), &cov0()).expect("valid");
        assert!(e.reset(&Pose::new(1.0, 1.0, 1.0), &indefinite).is_err());
        e.reset(&Pose::new(1.0, 1.0, 7.0), &(cov0() * 2.0)).expect("valid reset");
        assert!((e.pose().theta_rad - (7.0 - 2.0 * PI)).abs() < 1e-12 && e.covariance() == cov0() * 2.0);
    }
}

#[test]
fn friwalk_predict_all_estimators() {
    let body = Body::FriWalk(FriWalk::default());
    let input = OdometryInput::Velocity { v_mps: 0.8, omega_radps: 0.3, dt_s: 0.2 };
    for spec in specs() {
        let mut e = Estimator::new(&spec, &Pose::default(), &Matrix3::zeros()).expect("valid");
        for _ in 0..50 {
            e.predict(&body, &input).expect("ok");
        }
        // 50 steps of 0.2 s on a 0.8 m/s, 0.3 rad/s circle; Euler ends near the arc end.
        let p = e.pose();
        assert!((p.theta_rad - wrap_angle(3.0)).abs() < 1e-9, "{p:?}");
        assert!(u_p_of(&e) > 0.0);
    }
}

fn u_p_of(e: &Estimator) -> f64 {
    crate::metrics::u_p(&e.covariance())
}

/// Random predict/update sequences.
#[derive(Clone, Debug)]
enum Step {
    Predict(f64, f64),
    Ranges(Vec<f64>),
    Fix(f64, f64, f64),
}

fn step_strategy() -> impl Strategy<Value = Step> {
    prop_oneof![
        4 => (-0.3f64..0.3, -0.3f64..0.3).prop_map(|(l, r)| Step::Predict(l, r)),
        1 => proptest::collection::vec(-0.5f64..0.5, 5).prop_map(Step::Ranges),
        1 => (-1.0f64..1.0, -1.0f64..1.0, -PI..PI).prop_map(|(x, y, t)| Step::Fix(x, y, t)),
    ]
}

fn assert_sym_psd(p: &Matrix3<f64>) -> Result<(), TestCaseError> {
    prop_assert!((p - p.transpose()).norm() == 0.0, "not symmetric: {}", p);
    let min = p.symmetric_eigenvalues().min();
    prop_assert!(min >= -1e-12 * p.norm().max(1e-300), "not PSD (min eig {}): {}", min, p);
    Ok(())
}

proptest! {
    #[test]
    fn covariance_stays_symmetric_psd(
        steps in proptest::collection::vec(step_strategy(), 1..40),
        spec_index in 0usize..4,
        heading in -PI..PI,
    ) {
        let spec = specs()[spec_index];
        let body = unicycle();
        let mut e = Estimator::new(&spec, &Pose::new(-2.0, 0.5, heading), &cov0()).expect("valid");
        let fix = PoseFix { covariance: Matrix3::new(34e-4, -2e-6, -1e-6, -2e-6, 30e-4, -8e-6, -1e-6, -8e-6, 1e-3) };
        for step in &steps {
            match step {
                Step::Predict(l, r) => e.predict(&body, &OdometryInput::Wheels { left_m: *l, right_m: *r }).expect("finite predict"),
                Step::Ranges(noise) => {
                    let truth = anchors().predict(&e.pose().to_vector());
                    let z = DVector::from_iterator(5, truth.iter().zip(noise).map(|(t, n)| t + n));
                    e.update(&anchors(), &z).expect("update with R > 0");
                }
                Step::Fix(x, y, t) => {
                    e.update(&fix, &DVector::from_vec(vec![*x, *y, *t])).expect("update with N > 0");
                }
            }
            assert_sym_psd(&e.covariance())?;
            let p = e.pose();
            prop_assert!(p.is_finite() && p.theta_rad > -PI && p.theta_rad <= PI);
        }
    }
}

/// [`RangeToPoints`] without its in-place form: the UKF fuses it on the allocating path.
struct AllocatingRanges(RangeToPoints);

impl MeasurementModel for AllocatingRanges {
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

/// Every bit of the estimate, for comparisons where `-0.0 == 0.0` is not enough.
fn bits(e: &Estimator) -> Vec<u64> {
    let p = e.pose();
    [p.x_m, p.y_m, p.theta_rad].iter().chain(e.covariance().iter()).map(|v| v.to_bits()).collect()
}

#[test]
fn ukf_stack_update_equals_the_allocating_path_bitwise() {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut fused = 0;
    for trial in 0..3000 {
        let n_anchors = 1 + trial % 10;
        let points: Vec<[f64; 2]> =
            (0..n_anchors).map(|_| [20.0 * rng.random::<f64>() - 10.0, 20.0 * rng.random::<f64>() - 10.0]).collect();
        let variances_m2 = (0..n_anchors).map(|_| 10f64.powf(-4.0 + 3.0 * rng.random::<f64>())).collect();
        let fast = RangeToPoints { points, variances_m2 };
        let slow = AllocatingRanges(fast.clone());
        let spec = EstimatorSpec::Ukf {
            alpha: [0.1, 1.0, 1e-3][trial % 3],
            beta: 2.0,
            kappa: 0.0,
            redraw_sigma_points: trial % 4 == 0,
        };
        let pose =
            Pose::new(10.0 * rng.random::<f64>() - 5.0, 10.0 * rng.random::<f64>() - 5.0, 6.0 * rng.random::<f64>());
        let scale = 10f64.powf(-4.0 + 3.0 * rng.random::<f64>());
        let cov = cov0() * scale;
        let mut a = Estimator::new(&spec, &pose, &cov).expect("valid");
        if trial % 5 != 0 {
            // Most updates follow a predict (the propagated points are reused).
            let input =
                OdometryInput::Wheels { left_m: 0.02 * rng.random::<f64>(), right_m: 0.02 * rng.random::<f64>() };
            a.predict(&unicycle(), &input).expect("predicts");
        }
        let mut b = a.clone();
        let truth = Vector3::new(pose.x_m + 0.1 * rng.random::<f64>(), pose.y_m - 0.1 * rng.random::<f64>(), 0.0);
        let z = fast.predict(&truth).map(|d| d + 0.05 * (rng.random::<f64>() - 0.5));
        let (ra, rb) = (a.update(&fast, &z), b.update(&slow, &z));
        match (&ra, &rb) {
            (Ok(UpdateOutcome::Fused { nis: na }), Ok(UpdateOutcome::Fused { nis: nb })) => {
                assert_eq!(na.to_bits(), nb.to_bits(), "trial {trial}: nis");
                fused += 1;
            }
            _ => assert_eq!(ra, rb, "trial {trial}"),
        }
        assert_eq!(bits(&a), bits(&b), "trial {trial}: {n_anchors} anchors");
        // A second update (the points are now stale and redrawn) agrees as well.
        let (ra, rb) = (a.update(&fast, &z), b.update(&slow, &z));
        assert_eq!(ra.is_ok(), rb.is_ok(), "trial {trial}: second update");
        assert_eq!(bits(&a), bits(&b), "trial {trial}: second update");
    }
    assert!(fused > 2500, "only {fused} fused");
}

/// `is_psd` against the smallest eigenvalue of the correlation matrix, on random symmetric
/// matrices around the boundary (and on badly scaled ones, where a tolerance relative to the
/// largest variance would pass an indefinite block of the small ones).
#[test]
fn psd_check_is_relative_to_each_variance() {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut seen = [0; 2];
    for _ in 0..20_000 {
        let scales = Vector3::from_fn(|_, _| 10f64.powf(-12.0 + 14.0 * rng.random::<f64>()));
        let g = Matrix3::from_fn(|_, _| rng.random::<f64>() - 0.5);
        // Eigenvalues of the correlation part from -1e-7 to 1: both sides of -1e-9.
        let l = Vector3::from_fn(|_, _| 10f64.powf(-10.0 + 10.0 * rng.random::<f64>()));
        let shift = -1e-7 * rng.random::<f64>();
        let q = g.qr().q();
        let c = q * Matrix3::from_diagonal(&l.map(|v| v + shift)) * q.transpose();
        let p = symmetrise(&Matrix3::from_fn(|i, j| c[(i, j)] * (scales[i] * scales[j]).sqrt()));
        let d = p.diagonal().map(|v| 1.0 / v.abs().sqrt());
        let min = Matrix3::from_fn(|i, j| p[(i, j)] * d[i] * d[j]).symmetric_eigenvalues().min();
        // Away from the boundary (by more than rounding), the check must agree.
        if min > -0.9e-9 && p.diagonal().iter().all(|v| *v > 0.0) {
            assert!(is_psd(&p), "{p:?}: min {min:e}");
            seen[0] += 1;
        } else if min < -1.1e-9 {
            assert!(!is_psd(&p), "{p:?}: min {min:e}");
            seen[1] += 1;
        }
    }
    assert!(seen[0] > 1000 && seen[1] > 1000, "{seen:?}");
    // Position known to 1e-20 m^2 but indefinite by 1e-13 there, heading 1e-3 rad^2: the old
    // tolerance (1e-9 of the largest variance) passed it, and S = H P H^T + R then failed.
    let p = Matrix3::new(1e-20, 1e-13, 0.0, 1e-13, 1e-20, 0.0, 0.0, 0.0, 1e-3);
    assert!(!is_psd(&p));
    // Zero variances are fine with zero covariances, not with others.
    assert!(is_psd(&Matrix3::zeros()));
    assert!(is_psd(&Matrix3::from_diagonal(&Vector3::new(0.0, 1.0, 0.0))));
    assert!(!is_psd(&Matrix3::new(0.0, 1e-30, 0.0, 1e-30, 1.0, 0.0, 0.0, 0.0, 1.0)));
    assert!(!is_psd(&Matrix3::from_diagonal(&Vector3::new(1.0, -1e-300, 1.0))));
}

#[test]
fn admitting_a_covariance_repairs_only_what_fails_and_counts_it() {
    let mut repairs = Repairs::default();
    // A PSD covariance comes back bit for bit, uncounted.
    let p = cov0();
    assert_eq!(admit_covariance(p, "predict", "ekf", &mut repairs).expect("PSD"), p);
    assert_eq!(repairs, Repairs::default());
    // An indefinite one is projected in correlation space: variances keep their scale.
    let bad = Matrix3::new(1e-20, 1e-13, 0.0, 1e-13, 1e-20, 0.0, 0.0, 0.0, 1e-3);
    let fixed = admit_covariance(bad, "update", "ukf", &mut repairs).expect("repairable");
    assert_eq!(repairs, Repairs { covariance: 1, innovation: 0 });
    assert!(is_psd(&fixed) && fixed == fixed.transpose(), "{fixed:?}");
    assert!(fixed[(0, 0)] > 0.0 && fixed[(0, 0)] < 1e-12, "{fixed:?}");
    assert!((fixed[(2, 2)] - 1e-3).abs() < 1e-12, "{fixed:?}");
    // A non-finite one is refused and not counted.
    let mut nan = cov0();
    nan[(1, 1)] = f64::NAN;
    let err = admit_covariance(nan, "predict", "ekf", &mut repairs).unwrap_err();
    assert!(matches!(err, EstimatorError::NonFinite { .. }), "{err}");
    assert_eq!(repairs.total(), 1);
}

/// Seven ranges 1.8e-12 m^2 precise, 3 km from the origin, against a prior whose position
/// block is 95 % correlated (a case the property test `robots/tests/numerics.rs` found): the
/// UKF's `P - K S K^T` is indefinite by rounding. Before, the step was refused (and the run
/// ended); now it is repaired, counted, and the same on both update paths.
#[test]
fn an_indefinite_ukf_update_is_repaired_and_counted_on_both_paths() {
    let p0 = Matrix3::new(
        0.24974206113415043,
        0.3408970146424423,
        0.0002558805454622192,
        0.3408970146424423,
        0.5129021272939323,
        -0.0011329412787352035,
        0.0002558805454622192,
        -0.0011329412787352035,
        0.0019641120279463124,
    );
    let pose = Pose::new(-2901.311426491295, -6650.515502291569, 0.9070422203333496);
    let ranges = RangeToPoints {
        points: vec![
            [-2901.023185567742, -6650.435672334057],
            [-2900.4188572886947, -6647.178324688359],
            [-2903.1424737660473, -6653.117871709994],
            [-2902.581609102998, -6648.43225359087],
            [-2903.4738029342006, -6650.070967567865],
            [-2900.305001066889, -6648.250872799235],
            [-2901.949389279324, -6653.702051060472],
        ],
        variances_m2: vec![1.8364133235487594e-12; 7],
    };
    let z = DVector::from_vec(vec![
        0.3381195849620855,
        3.584298029522106,
        3.086610122989297,
        2.579692340711513,
        2.273193098589074,
        2.596428243832607,
        3.1170771880453936,
    ]);
    let mut a = Estimator::new(&EstimatorSpec::ukf_default(), &pose, &p0).expect("valid");
    let mut b = a.clone();
    a.update(&ranges, &z).expect("repaired, not refused");
    b.update(&AllocatingRanges(ranges.clone()), &z).expect("repaired, not refused");
    assert_eq!(a.repairs(), Repairs { covariance: 1, innovation: 0 });
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.repairs(), b.repairs());
    let p = a.covariance();
    assert!(is_psd(&p) && p == p.transpose(), "{p:?}");
    // The fix made the position precise; the repair did not undo that.
    assert!(p[(0, 0)] < 1e-10 && p[(1, 1)] < 1e-10, "{p:?}");
}

/// With a heading variance of 3 rad^2 the UKF's weighted resultant of the sigma points'
/// headings reverses (negative centre weight): FilterPy's circular mean then lands half a turn
/// away, and the covariance goes hugely indefinite. The mean stays with the points.
#[test]
fn the_ukf_mean_heading_does_not_flip_with_a_wide_heading_belief() {
    let p0 = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 3.0));
    for theta in [0.3, PI, -PI + 1e-9, 2.0] {
        let mut ukf = Estimator::new(&EstimatorSpec::ukf_default(), &Pose::new(1.0, 2.0, theta), &p0).expect("valid");
        ukf.predict(&unicycle(), &OdometryInput::Wheels { left_m: 0.0, right_m: 0.0 }).expect("ok");
        assert!(wrap_angle(ukf.pose().theta_rad - theta).abs() < 1e-9, "{theta}: {:?}", ukf.pose());
        assert!((ukf.covariance()[(2, 2)] - 3.0).abs() < 1e-6, "{:?}", ukf.covariance());
        assert_eq!(ukf.repairs(), Repairs::default());
    }
}

#[test]
fn an_indefinite_innovation_covariance_is_repaired_to_at_least_the_noise() {
    let r = DMatrix::from_diagonal(&DVector::from_vec(vec![1e-6, 2e-6]));
    let s = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]) + &r;
    assert!(nalgebra::Cholesky::new(s.clone()).is_none());
    let fixed = repair_innovation(&s, &r).expect("repairable");
    assert!(nalgebra::Cholesky::new(fixed.clone()).is_some());
    assert_eq!(fixed, fixed.transpose());
    // S >= R: the filter never trusts the measurement beyond its noise.
    assert!((&fixed - &r).symmetric_eigenvalues().min() > -1e-12, "{fixed}");
    // The positive part of S - R (eigenvalue 3 along (1, 1)) is kept.
    assert!((fixed[(0, 1)] - 1.5).abs() < 1e-6, "{fixed}");
    // Zero prediction and zero noise along a direction: nothing to repair it to.
    let zero = DMatrix::zeros(2, 2);
    assert!(repair_innovation(&zero, &zero).is_none());
}
