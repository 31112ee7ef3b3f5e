//! Clause generation (thesis 4.3.1) on the shipped floor world: planner paths, the candidate
//! lattice and the two platforms of the thesis (Table 4.2: 100 Hz, fast-growing noise, NBE
//! windows by prefix sums; Table 4.5: 5 Hz with the RGB-D camera, EKF windows). Reports time
//! per path; the end-to-end figures of the shipped experiments are in the issue notes.

use criterion::{Criterion, criterion_group, criterion_main};
use locus_experiments::studies::placement::clauses::{Platform, path_clauses};
use locus_robots::kinematics::{Body, FriWalk};
use locus_sensors::camera::{ArucoCamera, LandmarkIndex, Sda};
use locus_sensors::rgbd::RgbdCamera;
use locus_worlds::{World, candidates, pathgen};
use std::hint::black_box;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    let world = World::builtin("floor").expect("floor");
    let mut g = c.benchmark_group("clauses");
    g.sample_size(10).measurement_time(Duration::from_secs(5));

    // Table 4.2 at 100 Hz, 20 paths.
    let body = Body::FriWalk(FriWalk {
        sigma_v2_m2ps2: 0.09,
        sigma_omega2_rad2ps2: 0.64,
        sigma_v_omega: 0.0,
        odometry_period_s: 0.01,
        ..FriWalk::default()
    });
    let camera = ArucoCamera::table_4_2();
    let (r_in, _) = camera.sda.inscribed_circle();
    let cands = candidates::lattice(&world, candidates::spacing_for_sda(r_in), &[], None).expect("lattice");
    let index = LandmarkIndex::new(&cands, 4.0);
    let paths = pathgen::planner_paths(&world, 20, 1, 1.0, 0.01).expect("paths");
    let platform = Platform { body: &body, camera: &camera, rgbd: None, xi_m: 0.8, dt_s: 0.01 };
    g.bench_function("table_4_2_nbe_20_paths_100hz", |b| {
        b.iter(|| {
            paths.iter().map(|p| path_clauses(&world, &platform, &index, black_box(p)).clauses.len()).sum::<usize>()
        })
    });

    // Table 4.5 with RGB-D at 5 Hz, 50 paths.
    let body = Body::FriWalk(FriWalk::default());
    let sda = Sda { r_min_m: 0.8, r_max_m: 2.5, aperture_rad: std::f64::consts::FRAC_PI_3 };
    let camera = ArucoCamera { sda, miss_probability: 0.4, ..ArucoCamera::friwalk() };
    let rgbd = RgbdCamera { sda, ..RgbdCamera::table_4_5() };
    let (r_in, _) = camera.sda.inscribed_circle();
    let cands = candidates::lattice(&world, candidates::spacing_for_sda(r_in), &[], None).expect("lattice");
    let index = LandmarkIndex::new(&cands, 2.5);
    let paths = pathgen::planner_paths(&world, 50, 2, 1.0, 0.2).expect("paths");
    let platform = Platform { body: &body, camera: &camera, rgbd: Some(&rgbd), xi_m: 0.8, dt_s: 0.2 };
    g.bench_function("table_4_5_rgbd_ekf_50_paths_5hz", |b| {
        b.iter(|| {
            paths.iter().map(|p| path_clauses(&world, &platform, &index, black_box(p)).clauses.len()).sum::<usize>()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
