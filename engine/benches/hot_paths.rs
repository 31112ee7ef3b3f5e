//! The per-event hot paths of the fleet loop, one at a time: one estimator predict (UKF and
//! EKF, the work of one encoder sample) and one event-queue pop + push (the work of one event).
//!
//! The queue is measured at two sizes: 8 pending events, what the engine holds when robots
//! share periods (one event per period serves them all), and 10 000, what it would hold with
//! one event per robot; the difference is what the grouping saves.
//!
//! Run with `cargo bench -p locus-engine --bench hot_paths`.

use std::hint::black_box;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use locus_engine::SimTime;
use locus_engine::queue::{EventQueue, Phase};
use locus_robots::estimators::{Estimator, EstimatorSpec};
use locus_robots::{Body, OdometryInput, Pose, Unicycle};
use nalgebra::{Matrix3, Vector3};

/// The bench unicycle of `fleet.rs` (thesis 6.5 encoder noise).
fn unicycle() -> Body {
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

fn bench_predict(c: &mut Criterion) {
    let body = unicycle();
    let pose0 = Pose::new(1.0, 2.0, 0.3);
    let p0 = Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 1e-4));
    // One 10 ms sample of the figure eight: 0.5 m/s on a 1.1 m lobe.
    let omega = 0.5 / 1.1;
    let (s, gamma) = (0.5 * 0.01, omega * 0.01);
    let input = OdometryInput::Wheels { left_m: s - 0.5 * gamma * 0.4, right_m: s + 0.5 * gamma * 0.4 };
    let mut g = c.benchmark_group("predict");
    for spec in [EstimatorSpec::ukf_default(), EstimatorSpec::Ekf] {
        let fresh = Estimator::new(&spec, &pose0, &p0).expect("valid bench estimator");
        // Every iteration predicts from the same prior (a clone), so the covariance does not
        // grow without bound over millions of iterations.
        g.bench_function(spec.label(), |b| {
            b.iter_batched_ref(
                || fresh.clone(),
                |e| e.predict(black_box(&body), black_box(&input)).expect("finite predict"),
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

fn bench_queue(c: &mut Criterion) {
    let mut g = c.benchmark_group("queue pop+push");
    for pending in [8u64, 10_000] {
        let mut q = EventQueue::new();
        // Pending events spread over one 10 ms period, as periodic events are.
        for k in 0..pending {
            q.push(SimTime(k * 10_000_000 / pending), Phase::Sensor, k);
        }
        g.bench_function(format!("{pending} pending"), |b| {
            b.iter(|| {
                // Steady state: the earliest event is handled and re-scheduled one period on.
                let (t, phase, ev) = q.pop().expect("the queue is never empty here");
                q.push(t.plus_nanos(10_000_000), phase, black_box(ev));
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_predict, bench_queue);
criterion_main!(benches);
