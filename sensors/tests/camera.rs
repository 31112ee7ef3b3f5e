//! ArUco camera and RGB-D wall camera against hand geometry, brute force and Monte Carlo.

use std::f64::consts::PI;

use locus_sensors::{
    ArucoCamera, CameraMount, LandmarkIndex, MeasurementModel, PoseCovariance, RgbdCamera, Sda, WallLine,
    wrap_line_angle,
};
use locus_worlds::{Bounds, Obstacle, Pose, Wall, World, WorldMap, wrap_angle};
use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn world(walls: Vec<Wall>, obstacles: Vec<Obstacle>) -> World {
    World::from_map(WorldMap {
        name: "test".into(),
        bounds: Bounds { min: [-20.0, -20.0], max: [20.0, 20.0] },
        walls,
        obstacles,
        anchors: Vec::new(),
        rooms: Vec::new(),
    })
    .expect("test map is valid")
}

fn wall(a: [f64; 2], b: [f64; 2], thickness_m: f64) -> Wall {
    Wall { a, b, thickness_m }
}

/// A camera at the body origin, so poses below are camera poses.
fn aruco_at_origin() -> ArucoCamera {
    ArucoCamera { mount: CameraMount::default(), ..ArucoCamera::table_4_2() }
}

#[test]
fn landmark_behind_a_wall_is_hidden() {
    // A wall across the view at x = 2 from y = -0.5 to 0.5; the camera at the origin looks +x.
    let w = world(vec![wall([2.0, -0.5], [2.0, 0.5], 0.2)], vec![]);
    let cam = aruco_at_origin();
    let points = [[1.5, 0.0], [3.0, 0.0], [3.0, 1.5], [-1.0, 0.0], [3.0, 0.2]];
    let index = LandmarkIndex::new(&points, 1.0);
    let mut out = Vec::new();
    cam.visible(&w, &index, &Pose::new(0.0, 0.0, 0.0), &mut out);
    // [1.5, 0] in front of the wall; [3, 1.5] beside it (ray passes above y = 0.5 at x = 2);
    // [3, 0] and [3, 0.2] behind it; [-1, 0] behind the camera.
    assert_eq!(out, vec![0, 2]);
    // Turned around, only the point behind the camera is in view (r = 0, R = 4, alpha = pi/2).
    cam.visible(&w, &index, &Pose::new(0.0, 0.0, PI), &mut out);
    assert_eq!(out, vec![3]);
}

#[test]
fn mount_offset_moves_the_sda() {
    // FriWalk camera 0.8 m ahead: a landmark 1.2 m ahead of the body is 0.4 m from the
    // camera, nearer than r = 1.15 m, so not visible; 2.5 m ahead of the body is 1.7 m away.
    let w = world(vec![], vec![]);
    let cam = ArucoCamera::friwalk();
    // 3.4 m ahead of the body is 2.6 m from the camera, inside R = 2.7 m.
    let index = LandmarkIndex::new(&[[1.2, 0.0], [2.5, 0.0], [3.4, 0.0]], 0.5);
    let mut out = Vec::new();
    cam.visible(&w, &index, &Pose::new(0.0, 0.0, 0.0), &mut out);
    assert_eq!(out, vec![1, 2]);
    // Body facing +y at (1, 0): camera at (1, 0.8), the points lie beside it: none visible.
    cam.visible(&w, &index, &Pose::new(1.0, 0.0, PI / 2.0), &mut out);
    assert!(out.is_empty());
}

/// Points scattered over the floor map and a brute-force reference.
fn floor_points(seed: u64, n: usize) -> Vec<[f64; 2]> {
    use rand::RngExt;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| [rng.random::<f64>() * 60.0, rng.random::<f64>() * 40.0]).collect()
}

fn brute_visible(cam: &ArucoCamera, w: &World, points: &[[f64; 2]], body: &Pose) -> Vec<u32> {
    let c = cam.mount.camera_pose(body);
    (0..points.len() as u32)
        .filter(|&i| {
            let p = points[i as usize];
            cam.sda.contains(&c, p) && w.line_of_sight(c.position(), p)
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// The grid returns exactly the brute-force scan for random poses, cell sizes and both presets.
    #[test]
    fn landmark_index_matches_brute_force(
        seed in 0u64..1000, cell in 0.05f64..8.0,
        x in 0.0f64..60.0, y in 0.0f64..40.0, th in -PI..PI, table in any::<bool>(),
    ) {
        let w = World::builtin("floor").expect("built-in map");
        let points = floor_points(seed, 3000);
        let index = LandmarkIndex::new(&points, cell);
        let cam = if table { ArucoCamera::table_4_2() } else { ArucoCamera::friwalk() };
        let mut out = Vec::new();
        for k in 0..8 {
            // Several poses per map and index: along a short straight line.
            let body = Pose::new(x + 0.3 * k as f64 * th.cos(), y + 0.3 * k as f64 * th.sin(), th);
            cam.visible(&w, &index, &body, &mut out);
            prop_assert_eq!(&out, &brute_visible(&cam, &w, &points, &body));
        }
    }
}

#[test]
fn the_floor_hides_landmarks_in_other_rooms() {
    // Sanity of the brute force itself on the floor map: from a south office looking north at
    // the corridor wall (y = 10) nothing beyond it is seen, but points inside the office are.
    let w = World::builtin("floor").expect("built-in map");
    let cam = aruco_at_origin();
    let points = [[7.0, 8.0], [7.0, 11.0], [7.0, 11.5]];
    let index = LandmarkIndex::new(&points, 1.0);
    let mut out = Vec::new();
    cam.visible(&w, &index, &Pose::new(7.0, 7.5, PI / 2.0), &mut out);
    assert_eq!(out, vec![0]);
}

#[test]
fn detect_miss_rate_and_noise_match_the_model() {
    let cam = ArucoCamera { miss_probability: 0.4, ..ArucoCamera::friwalk() };
    let truth = Pose::new(3.0, -2.0, 3.1);
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let draws = 10_000;
    let mut errors = Vec::new();
    for _ in 0..draws {
        if let Some(z) = cam.detect(&truth, &mut rng) {
            // The heading is wrapped; its error is taken modulo 2 pi (truth is near pi).
            assert!(z[2] > -PI && z[2] <= PI);
            errors.push(Vector3::new(z[0] - truth.x_m, z[1] - truth.y_m, wrap_angle(z[2] - truth.theta_rad)));
        }
    }
    let misses = (draws - errors.len()) as f64;
    // Binomial(10 000, 0.4): mean 4000, sd 49; 4 sd bounds.
    let sd = (draws as f64 * 0.4 * 0.6).sqrt();
    assert!((misses - 4000.0).abs() < 4.0 * sd, "{misses} misses");
    // Whitened sample covariance L^-1 S L^-T must be ~I: with ~6000 samples its entries have
    // sd <= sqrt(2 / 6000) = 0.018, so 0.08 is > 4 sd.
    let n = errors.len() as f64;
    let mean = errors.iter().fold(Vector3::zeros(), |a, e| a + e) / n;
    let s = errors.iter().fold(Matrix3::zeros(), |a, e| a + (e - mean) * (e - mean).transpose()) / (n - 1.0);
    let l = cam.covariance.matrix().cholesky().expect("Table 4.4 N is positive definite").l();
    let li = l.try_inverse().expect("Cholesky factor is invertible");
    let white = li * s * li.transpose();
    assert!((white - Matrix3::identity()).abs().max() < 0.08, "{white}");
    // Whitened mean ~0: sd 1 / sqrt(6000) = 0.013.
    assert!((li * mean).abs().max() < 0.06, "{mean}");
    // The model says the same.
    assert_eq!(cam.model().covariance, PoseCovariance::table_4_4().matrix());
    // Never detecting and always detecting.
    let never = ArucoCamera { miss_probability: 1.0, ..ArucoCamera::friwalk() };
    let always = ArucoCamera::friwalk();
    assert!((0..100).all(|_| never.detect(&truth, &mut rng).is_none()));
    assert!((0..100).all(|_| always.detect(&truth, &mut rng).is_some()));
}

#[test]
fn detect_streams_stay_aligned_across_miss_probabilities() {
    let truth = Pose::new(0.0, 0.0, 0.0);
    let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
    let lossy = ArucoCamera { miss_probability: 0.5, ..ArucoCamera::friwalk() };
    for _ in 0..200 {
        let za = ArucoCamera::friwalk().detect(&truth, &mut a).expect("never misses");
        if let Some(zb) = lossy.detect(&truth, &mut b) {
            assert_eq!(za, zb);
        }
    }
}

/// An RGB-D camera at the body origin, looking forward.
fn rgbd_at_origin() -> RgbdCamera {
    RgbdCamera { mount: CameraMount::default(), ..RgbdCamera::table_4_5() }
}

/// Map coordinates are exact; rho and phi come from a few products and an atan2: 1e-12.
const GEOM: f64 = 1e-12;

#[test]
fn corridor_walls_are_seen_with_face_distance_and_direction() {
    // Walls centred on y = +-1 with 0.2 m thickness: faces at y = +-0.9.
    let w = world(vec![wall([-10.0, 1.0], [10.0, 1.0], 0.2), wall([-10.0, -1.0], [10.0, -1.0], 0.2)], vec![]);
    let cam = RgbdCamera { mount: CameraMount { x_m: 0.8, y_m: 0.05, theta_rad: 0.02 }, ..RgbdCamera::table_4_5() };
    let body = Pose::new(1.0, 0.1, 0.08);
    let seen = cam.visible_walls(&w, &body);
    assert_eq!(seen.len(), 2, "{seen:?}");
    let c = cam.mount.camera_pose(&body);
    let heading = 0.08 + 0.02;
    let mut faces_y: Vec<f64> = seen.iter().map(|l| l.a[1]).collect();
    faces_y.sort_by(f64::total_cmp);
    assert!((faces_y[0] + 0.9).abs() < GEOM && (faces_y[1] - 0.9).abs() < GEOM, "{faces_y:?}");
    let z = cam.model(&seen).predict(&body.to_vector());
    for (k, l) in seen.iter().enumerate() {
        let want_rho = (l.a[1] - c.y_m).abs();
        assert!((z[2 * k] - want_rho).abs() < GEOM, "rho {} vs {want_rho}", z[2 * k]);
        // Both faces run along the x axis, so phi = -heading whatever their orientation.
        assert!((z[2 * k + 1] + heading).abs() < GEOM, "phi {}", z[2 * k + 1]);
    }
    // Explicitly: upper face at 0.9 - c_y, lower at c_y + 0.9.
    let c_y = 0.1 + 0.08f64.sin() * 0.8 + 0.08f64.cos() * 0.05;
    let rhos: Vec<f64> = (0..2).map(|k| z[2 * k]).collect();
    assert!(rhos.iter().any(|r| (r - (0.9 - c_y)).abs() < GEOM) && rhos.iter().any(|r| (r - (0.9 + c_y)).abs() < GEOM));
}

#[test]
fn thesis_corridor_middle_sees_no_wall_near_side_sees_one() {
    // Thesis 4.6.3: "When the agent moves in the middle of the corridor the walls are not
    // detected." The 4 m corridor's faces are 2 m off-axis, beyond the SDA's 2.5 tan(pi/6) =
    // 1.44 m half-width.
    let w = World::builtin("corridor").expect("built-in map");
    let cam = RgbdCamera::table_4_5();
    assert!(cam.visible_walls(&w, &Pose::new(20.0, 2.0, 0.0)).is_empty());
    let near = cam.visible_walls(&w, &Pose::new(20.0, 0.8, 0.0));
    assert_eq!(near.len(), 1, "{near:?}");
    assert!(near[0].a[1].abs() < GEOM && near[0].b[1].abs() < GEOM, "the south face y = 0");
    let z = cam.model(&near).predict(&Pose::new(20.0, 0.8, 0.0).to_vector());
    assert!((z[0] - 0.8).abs() < GEOM && z[1].abs() < GEOM);
    // Facing the east end wall from 1.5 m: its face x = 70 is seen head-on, phi = pi/2.
    let end = cam.visible_walls(&w, &Pose::new(67.7, 2.0, 0.0));
    assert_eq!(end.len(), 1, "{end:?}");
    let z = cam.model(&end).predict(&Pose::new(67.7, 2.0, 0.0).to_vector());
    assert!((z[0] - 1.5).abs() < 1e-9 && (z[1] - PI / 2.0).abs() < GEOM, "{z}");
}

#[test]
fn walls_behind_walls_and_back_faces_are_not_seen() {
    // Camera at the origin looking +x; a full-width wall at x = 2 hides a second one at 2.4.
    let w = world(vec![wall([2.0, -3.0], [2.0, 3.0], 0.2), wall([2.4, -3.0], [2.4, 3.0], 0.2)], vec![]);
    let seen = rgbd_at_origin().visible_walls(&w, &Pose::new(0.0, 0.0, 0.0));
    assert_eq!(seen.len(), 1, "{seen:?}");
    assert!((seen[0].a[0] - 1.9).abs() < GEOM && (seen[0].b[0] - 1.9).abs() < GEOM, "front face only");
    // A short wall in front hides only part of the far wall: it is still seen.
    let w = world(vec![wall([1.5, -0.2], [1.5, 0.2], 0.1), wall([2.4, -3.0], [2.4, 3.0], 0.2)], vec![]);
    let seen = rgbd_at_origin().visible_walls(&w, &Pose::new(0.0, 0.0, 0.0));
    let xs: Vec<f64> = seen.iter().map(|l| l.a[0]).filter(|x| (x - 2.3).abs() < GEOM).collect();
    assert_eq!(xs.len(), 1, "far face partly visible: {seen:?}");
    // A pillar (circle) is no line feature, but it occludes.
    let w =
        world(vec![wall([2.4, -0.3], [2.4, 0.3], 0.2)], vec![Obstacle::Circle { center: [1.6, 0.0], radius_m: 0.5 }]);
    assert!(rgbd_at_origin().visible_walls(&w, &Pose::new(0.0, 0.0, 0.0)).is_empty());
}

#[test]
fn collinear_faces_are_one_line_and_polygons_have_outward_faces() {
    // Two collinear wall segments with a door gap: their faces y = 0.9 are one line; the far
    // door jamb (x = 2.4, facing the camera) is a second one.
    let w = world(vec![wall([-5.0, 1.0], [1.6, 1.0], 0.2), wall([2.4, 1.0], [8.0, 1.0], 0.2)], vec![]);
    let seen = rgbd_at_origin().visible_walls(&w, &Pose::new(0.0, 0.2, 0.0));
    assert_eq!(seen.len(), 2, "{seen:?}");
    let horizontal = seen.iter().filter(|l| (l.a[1] - 0.9).abs() < GEOM && (l.b[1] - 0.9).abs() < GEOM).count();
    assert_eq!(horizontal, 1, "{seen:?}");
    assert!(seen.iter().any(|l| (l.a[0] - 2.4).abs() < GEOM && (l.b[0] - 2.4).abs() < GEOM), "{seen:?}");
    // A square obstacle given clockwise, then counter-clockwise: only its face x = 2 (towards
    // the camera) is seen, oriented with the solid (x > 2) on its left, i.e. running -y.
    let want = vec![WallLine { a: [2.0, 0.5], b: [2.0, -0.5] }];
    let cw = vec![[2.0, -0.5], [2.0, 0.5], [3.0, 0.5], [3.0, -0.5]];
    let ccw: Vec<[f64; 2]> = cw.iter().rev().copied().collect();
    for points in [cw, ccw] {
        let w = world(vec![], vec![Obstacle::Polygon { points }]);
        assert_eq!(rgbd_at_origin().visible_walls(&w, &Pose::new(0.0, 0.0, 0.0)), want);
    }
}

proptest! {
    /// Analytic Jacobian against central finite differences, mount offset included. With
    /// h = 1e-6 the truncation error is ~h^2 = 1e-12 and rounding ~1e-16 / h = 1e-10, so 1e-6
    /// is a safe bound.
    #[test]
    fn wall_jacobian_matches_finite_differences(
        x in -3.0f64..3.0, y in -3.0f64..3.0, th in -PI..PI,
        mx in -1.0f64..1.0, my in -0.5f64..0.5, mt in -0.5f64..0.5,
        ax in -5.0f64..5.0, ay in -5.0f64..5.0, dir in -PI..PI,
    ) {
        let cam = RgbdCamera { mount: CameraMount { x_m: mx, y_m: my, theta_rad: mt }, ..RgbdCamera::table_4_5() };
        let lines = [
            WallLine { a: [ax, ay], b: [ax + 2.0 * dir.cos(), ay + 2.0 * dir.sin()] },
            WallLine { a: [5.0, -1.0], b: [5.0, 1.0] },
        ];
        let m = cam.model(&lines);
        let s = Vector3::new(x, y, th);
        let z = m.predict(&s);
        // Away from the lines (|rho| is not differentiable there) and from phi = +-pi/2, where
        // the wrap jumps.
        for k in 0..lines.len() {
            prop_assume!(z[2 * k] > 1e-3);
            prop_assume!((z[2 * k + 1].abs() - PI / 2.0).abs() > 1e-3);
        }
        let j = m.jacobian(&s);
        prop_assert_eq!((j.nrows(), j.ncols()), (4, 3));
        for c in 0..3 {
            let h = 1e-6;
            let (mut sp, mut sm) = (s, s);
            sp[c] += h;
            sm[c] -= h;
            let fd = m.residual(&m.predict(&sp), &m.predict(&sm)) / (2.0 * h);
            for r in 0..4 {
                prop_assert!((fd[r] - j[(r, c)]).abs() < 1e-6, "d z{} / d s{}: fd {} vs {}", r, c, fd[r], j[(r, c)]);
            }
        }
    }
}

#[test]
fn measure_is_the_prediction_plus_the_declared_noise() {
    let cam = RgbdCamera::table_4_5();
    let lines = [WallLine { a: [-5.0, 1.2], b: [5.0, 1.2] }, WallLine { a: [4.0, -3.0], b: [4.0, 3.0] }];
    let m = cam.model(&lines);
    let body = Pose::new(0.0, 0.0, 0.3);
    let h = m.predict(&body.to_vector());
    let r = m.noise_covariance();
    assert_eq!(r.shape(), (4, 4));
    assert_eq!((r[(0, 0)], r[(1, 1)], r[(0, 1)]), (0.05f64.powi(2), 0.17f64.powi(2), 0.0));
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = 20_000;
    let mut sum = [0.0; 4];
    let mut sum2 = [0.0; 4];
    for _ in 0..n {
        let z = cam.measure(&lines, &body, &mut rng);
        let e = m.residual(&z, &h);
        for k in 0..4 {
            assert!(k % 2 == 0 || (z[k] > -PI / 2.0 && z[k] <= PI / 2.0));
            sum[k] += e[k];
            sum2[k] += e[k] * e[k];
        }
    }
    for k in 0..4 {
        let var = sum2[k] / n as f64;
        // Sample variance of 20 000 normals: relative sd sqrt(2 / n) = 1 %; 5 % is > 4 sd. The
        // phi noise (0.17 rad) stays far from the +-pi/2 wrap, so wrapping does not bias it.
        assert!((var / r[(k, k)] - 1.0).abs() < 0.05, "component {k}: {var} vs {}", r[(k, k)]);
        assert!((sum[k] / n as f64).abs() < 4.0 * (r[(k, k)] / n as f64).sqrt(), "component {k} mean");
    }
    // The phi of the vertical face: direction pi/2 - heading 0.3.
    assert!((h[3] - wrap_line_angle(PI / 2.0 - 0.3)).abs() < GEOM);
}

#[test]
fn sda_presets_follow_the_tables() {
    assert_eq!(ArucoCamera::friwalk().sda, Sda { r_min_m: 1.15, r_max_m: 2.70, aperture_rad: 0.78 });
    assert_eq!(ArucoCamera::table_4_2().sda, Sda { r_min_m: 0.0, r_max_m: 4.0, aperture_rad: PI / 2.0 });
    let t45 = RgbdCamera::table_4_5();
    assert_eq!(t45.sda, Sda { r_min_m: 0.8, r_max_m: 2.5, aperture_rad: PI / 3.0 });
    assert_eq!((t45.sigma_rho_m, t45.sigma_phi_rad), (0.05, 0.17));
}
