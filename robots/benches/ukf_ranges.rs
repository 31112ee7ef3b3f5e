//! The UKF's UWB fusion: one measurement update with the ranges to the five anchors of thesis
//! Table 6.1 (`RangeToPoints`, nu = 0.01 m^2), as the engine runs it at the end of every
//! ranging round.
//!
//! - `update/ranges=5`: the update alone, on a filter that has just predicted (so it reuses the
//!   propagated sigma points, as in a run: a round's fusion always follows an encoder sample);
//! - `update_redraw/ranges=5`: the same with fresh sigma points (Cholesky of P first);
//! - `predict`: one encoder sample, for scale (the engine runs it 50-100 times per second per
//!   robot, the update ~1 time);
//!
//! Run with `cargo bench -p locus-robots --bench ukf_ranges`.

use std::hint::black_box;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use locus_robots::{Body, Estimator, EstimatorSpec, OdometryInput, Pose, Unicycle};
use locus_sensors::RangeToPoints;
use nalgebra::{DVector, Matrix3, Vector3};

/// Thesis Table 6.1.
const ANCHORS: [[f64; 2]; 5] = [[1.76, -5.3], [-7.2, -5.3], [-7.2, 1.9], [1.9, 1.9], [-1.9, 5.3]];

fn body() -> Body {
    Body::Unicycle(Unicycle {
        wheel_radius_left_m: 0.1,
        wheel_radius_right_m: 0.1,
        track_width_m: 0.4,
        k_left_sqrt_m: 0.004,
        k_right_sqrt_m: 0.004,
        encoder_ticks_per_rev: None,
        max_angular_rate_radps: Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS,
        max_angular_accel_radps2: Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2,
    })
}

/// A UKF at the thesis's straight-run start, with the covariance grown to about the
/// guarantee's trigger point (the state a fusion meets), just after one encoder sample.
fn predicted_ukf(spec: &EstimatorSpec) -> Estimator {
    let pose = Pose::new(-4.5, -1.8, 0.0);
    let cov = Matrix3::from_diagonal(&Vector3::new(0.01, 0.02, 0.003));
    // Constants of this bench; a failure is a bug here.
    let mut ukf = Estimator::new(spec, &pose, &cov).expect("valid bench filter");
    ukf.predict(&body(), &OdometryInput::Wheels { left_m: 0.01, right_m: 0.0101 }).expect("predicts");
    ukf
}

fn bench_ukf(c: &mut Criterion) {
    let model = RangeToPoints { points: ANCHORS.to_vec(), variances_m2: vec![0.01; ANCHORS.len()] };
    // Ranges from a true position 3 cm off the estimate, plus a few cm of noise.
    let truth = [-4.47, -1.8];
    let noise = [0.05, -0.08, 0.02, 0.11, -0.03];
    let z = DVector::from_iterator(
        ANCHORS.len(),
        ANCHORS.iter().zip(noise).map(|(a, n)| (a[0] - truth[0]).hypot(a[1] - truth[1]) + n),
    );
    let mut g = c.benchmark_group("ukf");
    let spec = EstimatorSpec::ukf_default();
    let base = predicted_ukf(&spec);
    g.bench_function("update/ranges=5", |b| {
        b.iter_batched_ref(
            || base.clone(),
            |ukf| black_box(ukf.update(&model, black_box(&z)).expect("updates")),
            BatchSize::SmallInput,
        )
    });
    let redraw =
        EstimatorSpec::Ukf { alpha: EstimatorSpec::DEFAULT_ALPHA, beta: 2.0, kappa: 0.0, redraw_sigma_points: true };
    let base_redraw = predicted_ukf(&redraw);
    g.bench_function("update_redraw/ranges=5", |b| {
        b.iter_batched_ref(
            || base_redraw.clone(),
            |ukf| black_box(ukf.update(&model, black_box(&z)).expect("updates")),
            BatchSize::SmallInput,
        )
    });
    let input = OdometryInput::Wheels { left_m: 0.01, right_m: 0.0101 };
    let body = body();
    g.bench_function("predict", |b| {
        b.iter_batched_ref(
            || base.clone(),
            |ukf| {
                ukf.predict(&body, black_box(&input)).expect("predicts");
                black_box(&*ukf);
            },
            BatchSize::SmallInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench_ukf);
criterion_main!(benches);
