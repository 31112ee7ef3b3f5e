use super::*;

/// Integrates commands exactly (constant `(v, omega)` over each tick, as the ground truth
/// does), applying `disturb` to the pose after each tick. Returns `(t, pose, command)`.
fn simulate(
    drive: &mut Drive,
    start: Pose,
    dt: f64,
    t_end: f64,
    disturb: impl Fn(f64, Pose) -> Pose,
) -> Vec<(f64, Pose, Command)> {
    let mut pose = start;
    let mut out = Vec::new();
    let steps = (t_end / dt).round() as usize;
    for k in 0..=steps {
        let t = k as f64 * dt;
        let cmd = drive.command(t, &pose);
        out.push((t, pose, cmd));
        pose = disturb(t, arc_step(&pose, cmd.v_mps * dt, cmd.omega_radps * dt));
    }
    out
}

fn position_error(drive: &Drive, t: f64, pose: &Pose) -> f64 {
    let r = drive.reference(t).pose;
    (r.x_m - pose.x_m).hypot(r.y_m - pose.y_m)
}

fn thesis_limits() -> SpeedLimits {
    SpeedLimits { max_speed_mps: 1.5, max_forward_accel_mps2: 0.5, max_lateral_accel_mps2: 0.5 }
}

fn close(a: &Pose, b: &Pose, tol: f64) -> bool {
    (a.x_m - b.x_m).hypot(a.y_m - b.y_m) < tol && wrap_angle(a.theta_rad - b.theta_rad).abs() < tol
}

#[test]
fn straight_line() {
    let start = Pose::new(-4.5, -1.8, 0.0);
    let mut d = Drive::straight(&start, 1.0, Some(5.0)).expect("valid");
    assert_eq!(d.kind(), "straight");
    assert_eq!(d.duration_s(), Some(5.0));
    assert!(!d.is_finished(4.99) && d.is_finished(5.0));
    assert_eq!(d.command(1.0, &start), Command { v_mps: 1.0, omega_radps: 0.0 });
    assert_eq!(d.command(6.0, &start), Command::default());
    let run = simulate(&mut d, start, 0.01, 6.0, |_, p| p);
    let end = run.last().expect("ran").1;
    assert!(close(&end, &Pose::new(0.5, -1.8, 0.0), 1e-9), "{end:?}");
    assert_eq!(d.planned_path(), vec![[-4.5, -1.8], [0.5, -1.8]]);
    let unbounded = Drive::straight(&start, 0.5, None).expect("valid");
    assert!(unbounded.duration_s().is_none() && !unbounded.is_finished(1e9));
    assert_eq!(unbounded.planned_path()[1], [-4.5 + 30.0, -1.8]);
}

#[test]
fn circle_closes() {
    let start = Pose::new(1.0, 2.0, 0.5);
    for clockwise in [false, true] {
        let mut d = Drive::circle(&start, 2.0, 0.8, clockwise).expect("valid");
        let period = 2.0 * PI * 2.0 / 0.8;
        let cmd = d.command(3.0, &start);
        assert!((cmd.omega_radps - if clockwise { -0.4 } else { 0.4 }).abs() < 1e-15);
        assert!(close(&d.reference(period).pose, &start, 1e-12));
        let run = simulate(&mut d, start, period / 1000.0, period, |_, p| p);
        assert!(close(&run.last().expect("ran").1, &start, 1e-9));
        let sign = if clockwise { -1.0 } else { 1.0 };
        let center = [start.x_m - sign * 2.0 * 0.5f64.sin(), start.y_m + sign * 2.0 * 0.5f64.cos()];
        let path = d.planned_path();
        assert_eq!(path.len(), 361);
        for p in &path {
            assert!(((p[0] - center[0]).hypot(p[1] - center[1]) - 2.0).abs() < 1e-12);
        }
    }
}

#[test]
fn open_loop_commands_are_the_reference_speeds_bit_for_bit() {
    let start = Pose::new(1.0, -2.0, 0.7);
    let drives = [
        Drive::straight(&start, 0.4, Some(3.0)).unwrap(),
        Drive::straight(&start, 0.4, None).unwrap(),
        Drive::circle(&start, 0.8, 0.3, true).unwrap(),
        Drive::circle(&start, 0.8, 0.3, false).unwrap(),
        Drive::figure_eight(&start, 1.1, 0.5).unwrap(),
    ];
    for mut d in drives {
        for k in -20..4000 {
            let t = k as f64 * 0.0123;
            let r = d.reference(t);
            let c = d.command(t, &start);
            assert_eq!(
                (c.v_mps.to_bits(), c.omega_radps.to_bits()),
                (r.v_mps.to_bits(), r.omega_radps.to_bits()),
                "{d:?} {t}"
            );
        }
    }
}

#[test]
fn figure_eight_alternates_lobes() {
    let start = Pose::new(0.0, 0.0, 0.0);
    let r = 1.5;
    let v = 0.5;
    let mut d = Drive::figure_eight(&start, r, v).expect("valid");
    let lobe = 2.0 * PI * r / v;
    // Halfway round the first lobe: 2r to the left; the second lobe: 2r to the right.
    assert!(close(&d.reference(0.5 * lobe).pose, &Pose::new(0.0, 2.0 * r, PI), 1e-12));
    assert!(close(&d.reference(1.5 * lobe).pose, &Pose::new(0.0, -2.0 * r, PI), 1e-12));
    assert!(d.command(0.25 * lobe, &start).omega_radps > 0.0);
    assert!(d.command(1.25 * lobe, &start).omega_radps < 0.0);
    assert!(d.command(2.25 * lobe, &start).omega_radps > 0.0);
    let run = simulate(&mut d, start, lobe / 2000.0, 2.0 * lobe, |_, p| p);
    // Integrating the open-loop commands tick by tick: the switch falls between ticks, so the
    // robot is back at the start to within one tick of travel.
    assert!(close(&run.last().expect("ran").1, &start, v * lobe / 2000.0 * 2.0));
    let path = d.planned_path();
    assert_eq!(path.len(), 721);
    assert!(path.iter().any(|p| (p[1] - 2.0 * r).abs() < 1e-9) && path.iter().any(|p| (p[1] + 2.0 * r).abs() < 1e-9));
}

/// The thesis 6.5 warehouse manoeuvre: straight at full speed between two turning sections.
fn warehouse(start: &Pose) -> Drive {
    Drive::waypoints(start, &[[2.0, 0.0], [2.0, 2.0], [14.0, 2.0], [14.0, 0.0], [16.0, 0.0]], thesis_limits(), 0.5)
        .expect("valid")
}

#[test]
fn waypoints_tracking_respects_limits() {
    let start = Pose::new(0.0, 0.0, 0.0);
    let mut d = warehouse(&start);
    let duration = d.duration_s().expect("finite");
    let dt = 0.01;
    let run = simulate(&mut d, start, dt, duration + 2.0, |_, p| p);
    // The feed-forward obeys the limits exactly; the feedback adds `k1 e1`. Holding the
    // command over a tick makes the robot lag an accelerating reference by e1 with
    // k1 e1 = a dt / 2; when the profile switches from +a to -a that term swings by a dt
    // within ~1/k1, i.e. an extra acceleration of up to a dt k1 (k1 <= 2 zeta sqrt(b) v_max
    // = 6.6 /s): the commanded accelerations stay within a_max (1 + k1_max dt) = 1.066 a_max.
    let margin = 1.0 + 2.0 * TRACK_ZETA * TRACK_B_PER_M2.sqrt() * 1.5 * dt;
    let mut worst = 0.0f64;
    for (t, pose, cmd) in &run {
        worst = worst.max(position_error(&d, *t, pose));
        // Feedback on a ~4e-4 m lag: k1 e1 < 3e-3 m/s above the profile (0.2%).
        assert!(cmd.v_mps <= 1.5 * 1.002, "v {} at t {t}", cmd.v_mps);
        assert!((cmd.v_mps * cmd.omega_radps).abs() <= 0.5 * margin, "a_lat {} at t {t}", cmd.v_mps * cmd.omega_radps);
    }
    for w in run.windows(2) {
        let a = (w[1].2.v_mps - w[0].2.v_mps) / dt;
        assert!(a.abs() <= 0.5 * margin, "a_fwd {a} at t {}", w[0].0);
    }
    // Zero-order hold of the command over a 10 ms tick lags the reference by at most
    // a_max dt^2 / 2 + |v omega| dt^2 per tick; the feedback keeps the sum below 5 mm.
    assert!(worst < 5e-3, "tracking error {worst}");
    let end = run.last().expect("ran").1;
    assert!((end.x_m - 16.0).hypot(end.y_m) < 5e-3, "{end:?}");
    assert!(run.last().expect("ran").2.v_mps.abs() < 1e-2);
    // The profile reaches full speed on the 12 m leg and starts and ends at rest.
    let peak = run.iter().map(|r| r.2.v_mps).fold(0.0, f64::max);
    assert!(peak > 1.49, "peak {peak}");
    assert_eq!(d.reference(0.0).v_mps, 0.0);
    assert_eq!(d.reference(duration).v_mps, 0.0);
    assert!(d.is_finished(duration) && !d.is_finished(duration - 0.1));
    let path = d.planned_path();
    assert_eq!(path[0], [0.0, 0.0]);
    assert!((path[path.len() - 1][0] - 16.0).abs() < 1e-9);
}

#[test]
fn waypoints_recover_from_disturbances() {
    let start = Pose::new(0.0, 0.0, 0.0);
    let mut d = warehouse(&start);
    let duration = d.duration_s().expect("finite");
    // Start 0.15 m off to the side with a 0.2 rad heading error; get shoved 0.2 m sideways
    // and 0.3 m back at t = 12 s (on the long straight, at full speed).
    let offset = Pose::new(0.05, -0.15, 0.2);
    let run = simulate(&mut d, offset, 0.01, duration, |t, p| {
        if (t - 12.0).abs() < 0.005 { Pose::new(p.x_m - 0.3, p.y_m + 0.2, p.theta_rad) } else { p }
    });
    // Catching up is bounded by the speed margin.
    assert!(run.iter().all(|r| r.2.v_mps <= 1.5 * (1.0 + TRACK_SPEED_MARGIN) + 1e-12));
    let err = |t0: f64, t1: f64| {
        run.iter().filter(|r| r.0 >= t0 && r.0 <= t1).map(|r| position_error(&d, r.0, &r.1)).fold(0.0, f64::max)
    };
    // The closed-loop time constant is 1/(2 zeta a) <= 0.7 s; 6 s is many time constants.
    assert!(err(6.0, 11.99) < 5e-3, "after the start offset: {}", err(6.0, 11.99));
    assert!(err(12.0, 12.1) > 0.15, "the shove is visible");
    assert!(err(18.0, duration) < 5e-3, "after the shove: {}", err(18.0, duration));
}

#[test]
fn waypoints_errors_and_lead_in() {
    let start = Pose::new(0.0, 0.0, PI);
    let err = Drive::waypoints(&start, &[], thesis_limits(), 0.5).unwrap_err();
    assert!(matches!(err, DriveError::TooFewPoints { got: 0, .. }), "{err}");
    let err = Drive::waypoints(&start, &[[0.0, 0.0]], thesis_limits(), 0.5).unwrap_err();
    assert!(matches!(err, DriveError::TooFewPoints { got: 1, .. }), "{err}");
    let err = Drive::waypoints(&start, &[[1.0, 0.0], [f64::NAN, 0.0]], thesis_limits(), 0.5).unwrap_err();
    assert_eq!(err, DriveError::NonFinite { what: "waypoints", index: 1 });
    let bad = SpeedLimits { max_lateral_accel_mps2: -1.0, ..thesis_limits() };
    match Drive::waypoints(&start, &[[1.0, 0.0]], bad, 0.5) {
        Err(DriveError::InvalidParameter(e)) => assert_eq!(e.field, "max_lateral_accel_mps2"),
        other => panic!("expected InvalidParameter, got {other:?}"),
    }
    // Facing away from the only waypoint: the lead-in turns around and still arrives.
    let mut d = Drive::waypoints(&start, &[[4.0, 0.0]], thesis_limits(), 0.5).expect("valid");
    assert!(close(&d.start_pose(), &start, 1e-12));
    let duration = d.duration_s().expect("finite");
    let run = simulate(&mut d, start, 0.01, duration + 1.0, |_, p| p);
    let end = run.last().expect("ran").1;
    assert!((end.x_m - 4.0).hypot(end.y_m) < 5e-3, "{end:?}");
}

/// Samples of a circle of radius 3 m at 1 m/s, 5 Hz, starting at t = 100 s.
fn circle_samples() -> Vec<(f64, [f64; 2])> {
    (0..=100)
        .map(|i| {
            let t = i as f64 * 0.2;
            let a = t / 3.0;
            (100.0 + t, [3.0 * a.sin(), 3.0 - 3.0 * a.cos()])
        })
        .collect()
}

#[test]
fn replay_interpolates_and_tracks() {
    let samples = circle_samples();
    let mut d = Drive::replay(&samples).expect("valid");
    assert_eq!(d.kind(), "replay");
    assert!((d.duration_s().expect("finite") - 20.0).abs() < 1e-9);
    // The reference passes through every sample (time shifted to start at 0).
    for (t, p) in &samples {
        let r = d.reference(t - 100.0).pose;
        assert!((r.x_m - p[0]).hypot(r.y_m - p[1]) < 1e-9, "at {t}");
    }
    // Catmull-Rom on a 0.2 s grid reproduces the circle's speed and yaw rate closely
    // (interpolation error O(h^2) ~ 1%).
    let r = d.reference(7.3);
    assert!((r.v_mps - 1.0).abs() < 0.01 && (r.omega_radps - 1.0 / 3.0).abs() < 0.01, "{r:?}");
    let start = d.start_pose();
    // The end tangent is the first chord, which turns by half an interval's heading change
    // (0.2 s * (1/3) rad/s / 2 = 0.033 rad).
    assert!((start.theta_rad - 0.2 / 3.0 / 2.0).abs() < 1e-3, "{start:?}");
    let run = simulate(&mut d, start, 0.01, 21.0, |_, p| p);
    let worst = run.iter().map(|r| position_error(&d, r.0, &r.1)).fold(0.0, f64::max);
    assert!(worst < 5e-3, "replay tracking error {worst}");
    assert!(d.is_finished(20.0));
    assert_eq!(d.planned_path().len(), 4 * 100 + 1);
}

#[test]
fn replay_of_a_recorded_path() {
    use locus_worlds::paths::PathSample;
    let samples = circle_samples();
    let recorded = RecordedPath {
        id: 7,
        samples: samples.iter().map(|(t, p)| PathSample { t_s: *t, x_m: p[0], y_m: p[1] }).collect(),
    };
    let a = Drive::replay_recorded(&recorded).expect("valid");
    assert_eq!(a, Drive::replay(&samples).expect("valid"));
    let empty = RecordedPath { id: 1, samples: vec![] };
    assert!(matches!(Drive::replay_recorded(&empty), Err(DriveError::TooFewPoints { got: 0, .. })));
}

#[test]
fn replay_errors_and_pauses() {
    assert!(matches!(Drive::replay(&[]).unwrap_err(), DriveError::TooFewPoints { got: 0, .. }));
    assert!(matches!(Drive::replay(&[(0.0, [0.0, 0.0])]).unwrap_err(), DriveError::TooFewPoints { got: 1, .. }));
    let err = Drive::replay(&[(0.0, [0.0, 0.0]), (0.0, [1.0, 0.0])]).unwrap_err();
    assert!(matches!(err, DriveError::NonIncreasingTime { index: 1, .. }), "{err}");
    assert!(err.to_string().contains("strictly increase"));
    let err = Drive::replay(&[(0.0, [0.0, 0.0]), (1.0, [f64::INFINITY, 0.0])]).unwrap_err();
    assert_eq!(err, DriveError::NonFinite { what: "replay samples", index: 1 });
    // A pause: the reference holds its heading and gives a finite command.
    let mut d =
        Drive::replay(&[(0.0, [0.0, 0.0]), (1.0, [0.0, 1.0]), (2.0, [0.0, 1.0]), (3.0, [0.0, 1.0])]).expect("valid");
    let r = d.reference(2.5);
    assert!(r.v_mps < 1e-9 && (r.pose.theta_rad - PI / 2.0).abs() < 1e-9, "{r:?}");
    let c = d.command(2.5, &Pose::new(0.0, 1.0, PI / 2.0));
    assert!(c.v_mps.is_finite() && c.omega_radps.is_finite());
    assert_eq!(d.command(1.0, &Pose { x_m: f64::NAN, y_m: 0.0, theta_rad: 0.0 }), Command::default());
}

#[test]
fn spec_serde_validate_build() {
    let spec: DriveSpec =
        serde_json::from_str(r#"{"Waypoints":{"points":[[1,0],[1,1]],"max_speed_mps":1.5}}"#).expect("parses");
    assert_eq!(
        spec,
        DriveSpec::Waypoints {
            points: vec![[1.0, 0.0], [1.0, 1.0]],
            max_speed_mps: 1.5,
            max_forward_accel_mps2: 0.5,
            max_lateral_accel_mps2: 0.5,
            corner_radius_m: 0.5
        }
    );
    assert_eq!(spec.build(&Pose::default(), &[]).expect("valid").kind(), "waypoints");
    let spec: DriveSpec = serde_json::from_str(r#"{"Circle":{"radius_m":2,"speed_mps":1}}"#).expect("parses");
    assert_eq!(spec, DriveSpec::Circle { radius_m: 2.0, speed_mps: 1.0, clockwise: false });
    assert!(serde_json::from_str::<DriveSpec>(r#"{"Circle":{"radius_m":2,"speed_mps":1,"ccw":true}}"#).is_err());
    let spec: DriveSpec = serde_json::from_str(r#"{"Straight":{"speed_mps":1}}"#).expect("parses");
    assert_eq!(spec.build(&Pose::default(), &[]).expect("valid").duration_s(), None);
    let bad = [
        (DriveSpec::Straight { speed_mps: 0.0, length_m: None }, "speed_mps"),
        (DriveSpec::Straight { speed_mps: 1.0, length_m: Some(-1.0) }, "length_m"),
        (DriveSpec::Circle { radius_m: f64::NAN, speed_mps: 1.0, clockwise: true }, "radius_m"),
        (DriveSpec::FigureEight { lobe_radius_m: 1.0, speed_mps: -1.0 }, "speed_mps"),
        (
            DriveSpec::Waypoints {
                points: vec![],
                max_speed_mps: 1.0,
                max_forward_accel_mps2: 0.5,
                max_lateral_accel_mps2: 0.5,
                corner_radius_m: 0.5,
            },
            "points",
        ),
        (
            DriveSpec::Waypoints {
                points: vec![[0.0, 1.0], [f64::NAN, 1.0]],
                max_speed_mps: 1.0,
                max_forward_accel_mps2: 0.5,
                max_lateral_accel_mps2: 0.5,
                corner_radius_m: 0.5,
            },
            "points[1]",
        ),
        (
            DriveSpec::Waypoints {
                points: vec![[0.0, 1.0]],
                max_speed_mps: 1.0,
                max_forward_accel_mps2: 0.5,
                max_lateral_accel_mps2: 0.5,
                corner_radius_m: 0.0,
            },
            "corner_radius_m",
        ),
    ];
    for (spec, field) in bad {
        assert_eq!(spec.validate().unwrap_err().field, field, "{spec:?}");
        assert!(matches!(spec.build(&Pose::default(), &[]), Err(DriveError::InvalidParameter(_))));
    }
    let err = Drive::circle(&Pose { x_m: f64::NAN, y_m: 0.0, theta_rad: 0.0 }, 1.0, 1.0, false).unwrap_err();
    assert!(err.to_string().contains("start"), "{err}");
}

#[test]
fn control_input_estimate_is_the_estimators_belief() {
    use crate::estimators::EstimatorSpec;
    use rand::SeedableRng;
    let truth = Pose::new(1.0, 2.0, 0.3);
    let belief = Pose::new(1.2, 1.9, 0.25);
    let cov = Matrix3::new(0.04, 0.01, 0.0, 0.01, 0.09, 0.002, 0.0, 0.002, 0.01);
    let est = Estimator::new(&EstimatorSpec::Ekf, &belief, &cov).expect("valid estimator");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut input = ControlInput { t_s: 2.0, truth: &truth, estimator: Some(&est), rng: &mut rng };
    assert_eq!(input.estimate(), Some((belief, cov)));
    // Every drive here tracks the truth: the estimate does not change the command.
    let mut d = warehouse(&Pose::new(0.0, 0.0, 0.0));
    let expected = d.command(2.0, &truth);
    assert_eq!(d.control(&mut input), expected);
    assert_ne!(expected, d.command(2.0, &belief), "the command depends on the pose it is given");
    let blind = ControlInput { t_s: 2.0, truth: &truth, estimator: None, rng: &mut rng };
    assert_eq!(blind.estimate(), None);
}

/// [`simulate`] with the engine's limiter between the drive and the body, starting at rest.
fn simulate_limited(
    drive: &mut Drive,
    start: Pose,
    dt: f64,
    t_end: f64,
    turn: &TurnLimits,
) -> Vec<(f64, Pose, Command)> {
    let mut pose = start;
    let mut omega = 0.0;
    let mut out = Vec::new();
    for k in 0..=(t_end / dt).round() as usize {
        let t = k as f64 * dt;
        let wanted = drive.command(t, &pose);
        omega = turn.limit_omega(omega, wanted.omega_radps, dt);
        let cmd = Command { v_mps: wanted.v_mps, omega_radps: omega };
        out.push((t, pose, cmd));
        pose = arc_step(&pose, cmd.v_mps * dt, cmd.omega_radps * dt);
    }
    out
}

/// A walk at 1 m/s, sampled at 100 Hz: 3 m along +x, a quarter turn on a 0.2 m radius
/// (5 rad/s), 3 m along +y.
fn sharp_turn_samples() -> Vec<(f64, [f64; 2])> {
    let r = 0.2;
    let arc = r * PI / 2.0;
    let total = 6.0 + arc;
    (0..=(total / 0.01).floor() as usize)
        .map(|k| {
            let s = k as f64 * 0.01;
            let p = if s <= 3.0 {
                [s, 0.0]
            } else if s <= 3.0 + arc {
                let a = (s - 3.0) / r;
                [3.0 + r * a.sin(), r - r * a.cos()]
            } else {
                [3.0 + r, r + (s - 3.0 - arc)]
            };
            (k as f64 * 0.01, p)
        })
        .collect()
}

#[test]
fn replay_yaw_rate_through_dense_samples_follows_the_turn_without_overshoot() {
    // Through these 100 Hz samples the interpolant's curvature rate swings between -1.7 and
    // 7.5 rad/s where the line meets the arc; the feed-forward yaw rate rises from 0 to the
    // arc's 5 rad/s, holds it, and falls back, never beyond.
    let d = Drive::replay(&sharp_turn_samples()).expect("valid");
    let t_end = d.duration_s().expect("finite");
    let mid = 3.0 + 0.1 * PI / 2.0;
    let mut prev = 0.0;
    for i in 0..=20_000 {
        let t = t_end * i as f64 / 20_000.0;
        let w = d.reference(t).omega_radps;
        assert!((-1e-9..=5.0 + 1e-9).contains(&w), "yaw rate {w} at {t} s");
        if t < mid {
            assert!(w >= prev - 1e-9, "falls from {prev} to {w} at {t} s before the turn's middle");
        } else {
            assert!(w <= prev + 1e-9, "rises from {prev} to {w} at {t} s after the turn's middle");
        }
        prev = w;
    }
    assert!((d.reference(mid).omega_radps - 5.0).abs() < 1e-6);
}

/// Distance from `p` to the polyline through `path`.
fn distance_to(path: &[[f64; 2]], p: [f64; 2]) -> f64 {
    path.windows(2)
        .map(|w| {
            let (d, e) = ([w[1][0] - w[0][0], w[1][1] - w[0][1]], [p[0] - w[0][0], p[1] - w[0][1]]);
            let u = ((d[0] * e[0] + d[1] * e[1]) / (d[0] * d[0] + d[1] * d[1]).max(1e-18)).clamp(0.0, 1.0);
            (e[0] - u * d[0]).hypot(e[1] - u * d[1])
        })
        .fold(f64::INFINITY, f64::min)
}

const WALKER: TurnLimits = TurnLimits { max_angular_rate_radps: 1.5, max_angular_accel_radps2: 3.0 };

#[test]
fn replay_slows_down_for_turns_sharper_than_the_body_can_take() {
    let samples = sharp_turn_samples();
    let free = Drive::replay(&samples).expect("valid");
    let mut planned = free.clone();
    planned.plan_within(&WALKER).expect("plannable");
    let (t_free, t_planned) = (free.duration_s().expect("finite"), planned.duration_s().expect("finite"));
    // The quarter turn takes 0.31 s at 5 rad/s and at least 1.31 s at 1.2 rad/s; braking to
    // and from the turn's pace at 0.5 per second adds more.
    assert!(t_planned > t_free + 1.0, "{t_free} s -> {t_planned} s");
    // Within 80 % of the walker's rate everywhere, on the recorded path, at the recording's
    // pace away from the turn.
    let dense = free.planned_path();
    let n = 4000;
    for i in 0..=n {
        let r = planned.reference(t_planned * i as f64 / n as f64);
        // The pace is capped at grid points 5 ms of recording apart: in between, the yaw rate
        // may exceed the cap by a fraction of its change over 5 ms.
        assert!(r.omega_radps.abs() <= 0.8 * 1.5 * 1.01, "{r:?}");
        assert!(distance_to(&dense, r.pose.position()) < 1e-3, "{r:?} is off the recorded path");
    }
    assert_eq!(planned.reference(0.5), free.reference(0.5));
    assert!(
        (planned.reference(t_planned).pose.position()[1] - free.reference(t_free).pose.position()[1]).abs() < 1e-12
    );
    assert!(planned.is_finished(t_planned) && !planned.is_finished(t_free));
    // Closed loop through the limiter: the walker planned within its limits stays on the
    // path up to the turn's entry and exit, where the limiter ramps its yaw rate at 3 rad/s^2
    // (0.4 s to reach 1.2 rad/s; the plan bounds the rate, not its change); the unplanned one
    // turns at 1.5 rad/s where the recording turns at 5, overshoots the turn and is swung
    // back by the tracker.
    let off_path = |d: &mut Drive| {
        let t_end = d.duration_s().expect("finite") + 1.0;
        let run = simulate_limited(d, d.start_pose(), 0.01, t_end, &WALKER);
        for (_, _, c) in &run {
            assert!(c.omega_radps.abs() <= 1.5);
        }
        run.iter().map(|(_, p, _)| distance_to(&dense, p.position())).fold(0.0, f64::max)
    };
    let (e_planned, e_free) = (off_path(&mut planned), off_path(&mut free.clone()));
    assert!(e_planned < 0.05, "planned walk leaves the path by {e_planned} m");
    assert!(e_free > 4.0 * e_planned, "unplanned walk leaves the path by {e_free} m");
    // Planning again with the same limits changes nothing.
    let again = {
        let mut d = planned.clone();
        d.plan_within(&WALKER).expect("plannable");
        d
    };
    assert_eq!(again, planned);
}

#[test]
fn replay_within_the_limits_keeps_its_clock() {
    // The 3 m circle at 1 m/s turns at 1/3 rad/s.
    let free = Drive::replay(&circle_samples()).expect("valid");
    let mut planned = free.clone();
    planned.plan_within(&WALKER).expect("plannable");
    assert_eq!(planned.duration_s(), free.duration_s());
    for i in 0..=200 {
        let t = i as f64 * 0.1;
        assert_eq!(planned.reference(t), free.reference(t));
    }
}

#[test]
fn waypoints_plan_their_corners_within_the_rate() {
    let start = Pose::new(0.0, 0.0, 0.0);
    let free = warehouse(&start);
    let slow = TurnLimits { max_angular_rate_radps: 0.5, max_angular_accel_radps2: 3.0 };
    let mut planned = free.clone();
    planned.plan_within(&slow).expect("plannable");
    let t = planned.duration_s().expect("finite");
    assert!(t > free.duration_s().expect("finite"));
    let worst = (0..=10_000).map(|i| planned.reference(t * i as f64 / 1e4).omega_radps.abs()).fold(0.0, f64::max);
    assert!(worst <= 0.8 * 0.5 + 1e-9, "reference turns at {worst} rad/s");
    let mut again = planned.clone();
    again.plan_within(&slow).expect("plannable");
    assert_eq!(again, planned);
    // Planned for the default unicycle (3 rad/s), the 0.5 m corners at 0.5 m/s (1 rad/s)
    // are within reach: the profile does not change.
    let mut fast = free.clone();
    fast.plan_within(&TurnLimits { max_angular_rate_radps: 3.0, max_angular_accel_radps2: 3.2 }).expect("plannable");
    assert_eq!(fast.duration_s(), free.duration_s());
}

#[test]
fn open_loop_turns_beyond_the_body_are_rejected() {
    let start = Pose::default();
    let mut c = Drive::circle(&start, 0.5, 1.0, true).expect("valid");
    let err = c.plan_within(&WALKER).unwrap_err();
    assert_eq!(err, DriveError::TurnTooFast { needs_radps: 2.0, max_radps: 1.5 });
    assert!(err.to_string().contains("turns at 2.000 rad/s") && err.to_string().contains("1.5"), "{err}");
    let mut e = Drive::figure_eight(&start, 1.0, 2.0).expect("valid");
    assert!(matches!(e.plan_within(&WALKER), Err(DriveError::TurnTooFast { .. })));
    let mut ok = Drive::figure_eight(&start, 1.0, 1.5).expect("valid");
    assert_eq!(ok.plan_within(&WALKER), Ok(()));
    let bad = TurnLimits { max_angular_rate_radps: f64::NAN, max_angular_accel_radps2: 3.0 };
    assert!(matches!(
        Drive::straight(&start, 1.0, None).unwrap().plan_within(&bad),
        Err(DriveError::InvalidParameter(_))
    ));
}
