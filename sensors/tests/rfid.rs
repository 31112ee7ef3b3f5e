//! The RFID radial-speed model (7.8) and its observability (7.9)-(7.11) against thesis
//! Table 7.1, the phase model (7.5) and its unwrapping.

use locus_sensors::MeasurementModel;
use locus_sensors::rfid::{
    AntennaMount, Phase, RadialSpeed, first_lie_derivatives, observability_matrix, observability_rank, unwrap_pair,
};
use nalgebra::Vector3;
use std::f64::consts::PI;

/// Half the distance between the two tags of the analysis, m (tags at (0, -l) and (0, l)).
const L: f64 = 5.0;
/// Singular values below this fraction of the largest count as zero. On the singular sets the
/// smallest is ~1e-16 of the largest (rounding of an exactly rank-deficient matrix); the
/// regular points tested are at least 1e-4: 1e-9 separates them by five orders either way.
const REL: f64 = 1e-9;

fn two_tags(v: f64, omega: f64) -> RadialSpeed {
    RadialSpeed {
        tags: vec![[0.0, -L], [0.0, L]],
        mount: AntennaMount::default(),
        v_mps: v,
        omega_radps: omega,
        variances_m2ps2: vec![0.05f64.powi(2); 2],
        input_noise: None,
    }
}

fn rank(m: &RadialSpeed, x: f64, y: f64, theta: f64) -> usize {
    observability_rank(&observability_matrix(m, &Vector3::new(x, y, theta)), REL)
}

#[test]
fn radial_speed_is_7_8_and_its_jacobian_is_exact() {
    let m = two_tags(1.0, 0.3);
    let p = Vector3::new(2.0, 1.0, 0.4);
    let z = m.predict(&p);
    for (i, t) in m.tags.iter().enumerate() {
        let (dx, dy) = (p[0] - t[0], p[1] - t[1]);
        let want = (p[2].cos() * dx + p[2].sin() * dy) / (dx * dx + dy * dy).sqrt();
        assert!((z[i] - want).abs() < 1e-14);
    }
    let j = m.jacobian(&p);
    for k in 0..3 {
        let mut a = p;
        let mut b = p;
        a[k] += 1e-6;
        b[k] -= 1e-6;
        let fd = (m.predict(&a) - m.predict(&b)) / 2e-6;
        for i in 0..2 {
            assert!((fd[i] - j[(i, k)]).abs() < 1e-8, "d h_{i} / d p_{k}: {} vs {}", j[(i, k)], fd[i]);
        }
    }
}

/// With the antenna on the rear axle, `L^1 h = v^2 s^2 / d^3 + omega v s / d` where
/// `s = -sin(theta) dx + cos(theta) dy` is the cross-track offset (worked by hand from (7.8)
/// and (7.9)); the AD rows of `O` must be its gradient.
#[test]
fn lie_derivatives_match_the_hand_formula() {
    let (v, w) = (1.0, 0.4);
    let m = two_tags(v, w);
    let l1 = |p: &Vector3<f64>, t: [f64; 2]| {
        let (dx, dy) = (p[0] - t[0], p[1] - t[1]);
        let d = (dx * dx + dy * dy).sqrt();
        let s = -p[2].sin() * dx + p[2].cos() * dy;
        v * v * s * s / d.powi(3) + w * v * s / d
    };
    let p = Vector3::new(3.0, -1.5, 2.2);
    let got = first_lie_derivatives(&m, &p);
    let o = observability_matrix(&m, &p);
    for (i, t) in m.tags.iter().enumerate() {
        assert!((got[i] - l1(&p, *t)).abs() < 1e-13);
        for k in 0..3 {
            let (mut a, mut b) = (p, p);
            a[k] += 1e-5;
            b[k] -= 1e-5;
            let fd = (l1(&a, *t) - l1(&b, *t)) / 2e-5;
            assert!((o[(2 + i, k)] - fd).abs() < 1e-7, "row L1 h_{i}, column {k}: {} vs {fd}", o[(2 + i, k)]);
        }
    }
}

/// Table 7.1, last block: with omega = 0 the rank drops on `y = x tan(theta) +- l` (the
/// heading line passes through a tag); anywhere else, and on those lines when turning, it is 3.
#[test]
fn table_7_1_singular_sets() {
    for theta in [0.3, -0.7, 1.2, 2.5, -2.0] {
        for x in [-4.0, 1.5, 7.0] {
            for sign in [1.0, -1.0] {
                let y = x * f64::tan(theta) + sign * L;
                assert!(rank(&two_tags(1.0, 0.0), x, y, theta) < 3, "singular at ({x}, {y}, {theta}), omega 0");
                assert_eq!(rank(&two_tags(1.0, 0.5), x, y, theta), 3, "regular at ({x}, {y}, {theta}), omega 0.5");
                // Off the line by 0.5 m: regular again.
                assert_eq!(rank(&two_tags(1.0, 0.0), x, y + 0.5, theta), 3, "regular off the line at ({x}, {y})");
            }
        }
    }
    // The line through both tags (x = 0, heading along it): nothing at all is observable.
    assert_eq!(rank(&two_tags(1.0, 0.0), 0.0, 12.0, -PI / 2.0), 0);
    // At a tag the direction is undefined: rank 0, not a hang in the SVD.
    assert_eq!(rank(&two_tags(1.0, 0.3), 0.0, 5.0, 0.5), 0);
    // Standing still, every row vanishes (the thesis assumes v != 0).
    assert_eq!(rank(&two_tags(0.0, 0.3), 2.0, 1.0, 0.5), 0);
}

/// One tag is never enough (two rows cannot span three dimensions); a third tag restores rank
/// 3 on the two-tag singular lines (thesis 7.2, last remark). On the line through two tags
/// the first-order test still says 2 with a third tag: the tags straight ahead contribute
/// only at second order (their radial speed is `v cos(alpha)`, flat in `alpha` at 0), which
/// the rank of (7.11) cannot see; the `rfid` study shows the filter converging there.
#[test]
fn one_tag_never_three_tags_on_the_line() {
    let one = RadialSpeed { tags: vec![[0.0, 5.0]], variances_m2ps2: vec![0.0025], ..two_tags(1.0, 0.4) };
    for (x, y, th) in [(1.0, 2.0, 0.3), (-3.0, 4.0, 2.0), (6.0, -1.0, -1.0)] {
        assert!(rank(&one, x, y, th) <= 2);
    }
    let three = RadialSpeed {
        tags: vec![[0.0, 5.0], [0.0, -5.0], [5.0, 0.0]],
        variances_m2ps2: vec![0.0025; 3],
        ..two_tags(1.0, 0.0)
    };
    for theta in [0.3, -0.7, 2.5] {
        let (x, y) = (1.5, 1.5 * f64::tan(theta) + L);
        assert!(rank(&two_tags(1.0, 0.0), x, y, theta) < 3);
        assert_eq!(rank(&three, x, y, theta), 3, "three tags at ({x}, {y}, {theta})");
    }
    assert_eq!(rank(&three, 0.0, 12.0, -PI / 2.0), 2);
}

#[test]
fn offset_antenna_adds_the_rotation_term() {
    let m = RadialSpeed { mount: AntennaMount { x_m: 0.4, y_m: -0.1 }, ..two_tags(0.0, 1.0) };
    // Turning on the spot, an antenna off the axle still moves: radial speed is not zero.
    let z = m.predict(&Vector3::new(2.0, 1.0, 0.3));
    assert!(z.iter().all(|v| v.abs() > 1e-3));
}

#[test]
fn phase_wraps_quantises_and_unwraps_within_a_quarter_wavelength() {
    let ph = Phase::default();
    let lambda = ph.wavelength_m;
    assert!((lambda - 0.346).abs() < 1e-3);
    let r = ph.reported_rad(3.2, 1.0, 0.0);
    assert!((0.0..2.0 * PI).contains(&r));
    let exact = (ph.ideal_rad(3.2, 1.0)).rem_euclid(2.0 * PI);
    assert!(exact - r >= 0.0 && exact - r < ph.resolution_rad + 1e-12);
    let noiseless = Phase { resolution_rad: 0.0, ..ph };
    // 10 ms apart at 1 m/s radial: 1 cm of motion, well inside lambda/4 ~ 8.7 cm.
    let (d0, dt) = (3.2, 0.01);
    for speed in [-2.0, -1.0, 0.3, 1.0, 8.0] {
        let a = noiseless.reported_rad(d0, 0.7, 0.0);
        let b = noiseless.reported_rad(d0 + speed * dt, 0.7, 0.0);
        let got = unwrap_pair(a, b, dt, lambda).expect("dt > 0");
        assert!((got - speed).abs() < 1e-9, "{speed} m/s unwrapped as {got}");
    }
    // 0.1 m in 10 ms is beyond lambda/4: the unwrapping takes the wrong branch, off by lambda/(2 dt).
    let a = noiseless.reported_rad(d0, 0.7, 0.0);
    let b = noiseless.reported_rad(d0 + 0.1, 0.7, 0.0);
    let got = unwrap_pair(a, b, dt, lambda).expect("dt > 0");
    assert!((got - (10.0 - lambda / (2.0 * dt))).abs() < 1e-9, "got {got}");
    assert_eq!(unwrap_pair(a, b, 0.0, lambda), None);
    assert!(Phase { wavelength_m: 0.0, ..ph }.validate().is_err());
}

/// A measured input moves every prediction at once: `R` gains the correlated term
/// `J_u Cov(u) J_u^T` with `J_u = [h(v = 1, omega = 0), h(v = 0, omega = 1)]`.
#[test]
fn input_noise_adds_a_correlated_term_to_r() {
    let at = Vector3::new(3.0, 1.0, 0.2);
    let cov = nalgebra::Matrix2::new(0.0025, 0.0, 0.0, 0.0289);
    let plain = two_tags(1.0, 0.0);
    let with = RadialSpeed { input_noise: Some((at, cov)), ..plain.clone() };
    let (r0, r1) = (plain.noise_covariance(), with.noise_covariance());
    assert_eq!(r0[(0, 1)], 0.0);
    let hv = two_tags(1.0, 0.0).predict(&at);
    // Antenna on the axle: turning on the spot does not move it, so only v's noise enters.
    for a in 0..2 {
        for b in 0..2 {
            let want = r0[(a, b)] + hv[a] * 0.0025 * hv[b];
            assert!((r1[(a, b)] - want).abs() < 1e-15, "R[{a},{b}] = {} vs {want}", r1[(a, b)]);
        }
    }
}

/// Slot lengths against sensor-facts.md (rough figures, so 15 %): FM0 / 640 kHz / Tari
/// 6.25 us: success 0.55 ms, empty 0.1 ms, collision 0.15 ms; Miller-4 / 250 kHz / Tari 25 us:
/// success 3.7 ms.
#[test]
fn gen2_slot_times_match_sensor_facts() {
    use locus_sensors::rfid::{Gen2Link, TagEncoding};
    let near = |got: f64, want: f64| (got / want - 1.0).abs() < 0.15;
    let fast = Gen2Link::default().slot_times();
    assert!(near(fast.success_s, 0.55e-3), "{fast:?}");
    assert!(near(fast.empty_s, 0.1e-3), "{fast:?}");
    assert!(near(fast.collision_s, 0.15e-3), "{fast:?}");
    let dense = Gen2Link { tari_us: 25.0, blf_khz: 250.0, encoding: TagEncoding::Miller4 }.slot_times();
    assert!(near(dense.success_s, 3.7e-3), "{dense:?}");
    assert!(Gen2Link { blf_khz: 800.0, ..Gen2Link::default() }.validate().is_err());
}
