use super::*;
use crate::kinematics::arc_step;
use rand::SeedableRng;

fn spec(policy: Policy, user: UserModel) -> AuthoritySpec {
    AuthoritySpec {
        path: FrenetPath::through(&Pose::new(0.0, 0.0, 0.0), &[[20.0, 0.0]], 1.0).unwrap(),
        follower: PathFollower { kappa_x: 1.0, kappa: 0.5, approach: Approach::default() },
        guard: Guard { p1: 0.9, p2: 0.9, gamma1: -0.03, gamma2: -0.24 },
        policy,
        user: User::new(user, 0.5),
        omega_max_radps: 1.0,
        goal_radius_m: 0.3,
    }
}

/// Drives the controller on unicycle kinematics for `t_end` s at 10 ms ticks with an estimate
/// equal to the truth and covariance `p`; returns the final pose and controller.
fn drive(mut a: Authority, start: Pose, p: Matrix3<f64>, t_end: f64) -> (Pose, Authority, Vec<(bool, f64)>) {
    let mut pose = start;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut trace = Vec::new();
    let dt = 0.01;
    for k in 0..(t_end / dt) as usize {
        let t = k as f64 * dt;
        let cmd = a.tick(t, &pose, Some((pose, p)), Some(&mut rng));
        trace.push((a.sample().robot_in_control, a.path().closest(pose.position()).1));
        pose = arc_step(&pose, cmd.v_mps * dt, cmd.omega_radps * dt);
    }
    (pose, a, trace)
}

#[test]
fn the_guard_rejects_inverted_or_out_of_range_thresholds() {
    let ok = Guard { p1: 0.7, p2: 0.9, gamma1: -0.004, gamma2: -0.137 };
    assert!(ok.validate().is_ok());
    let field = |g: Guard| g.validate().unwrap_err().field;
    assert_eq!(field(Guard { p1: 0.95, ..ok }), "p1");
    assert_eq!(field(Guard { p2: 1.0, ..ok }), "p2");
    assert_eq!(field(Guard { gamma1: 0.1, ..ok }), "gamma1");
    assert_eq!(field(Guard { gamma2: -0.001, ..ok }), "gamma2");
}

#[test]
fn a_robot_that_knows_its_pose_follows_the_path() {
    let a = Authority::new(spec(Policy::AlwaysRobot, UserModel::Neutral)).unwrap();
    let (end, a, trace) = drive(a, Pose::new(0.0, 1.0, 0.4), Matrix3::zeros(), 45.0);
    assert!(trace[0].1 > 0.99, "starts 1 m off the path");
    // e_theta decays as exp(-v kappa t) = exp(-t / 4 s): a few centimetres are left after 20 s.
    let late: f64 = trace[2000..].iter().map(|t| t.1).fold(0.0, f64::max);
    assert!(late < 0.05, "converged to the path: {late} m after 20 s");
    let later: f64 = trace[3000..].iter().map(|t| t.1).fold(0.0, f64::max);
    assert!(later < 0.01, "converged to the path: {later} m after 30 s");
    assert!(a.reached() && (end.x_m - 20.0).abs() < 0.01 && end.y_m.abs() < 0.3, "reached the goal at {end:?}");
    assert_eq!(a.sample().switches, 0);
}

#[test]
fn a_neutral_user_alone_keeps_the_initial_heading_error() {
    let a = Authority::new(spec(Policy::AlwaysUser, UserModel::Neutral)).unwrap();
    let (end, a, _) = drive(a, Pose::new(0.0, 0.0, 0.2), Matrix3::zeros(), 20.0);
    assert!(end.y_m > 1.5 && !a.sample().robot_in_control, "drifts off along its heading: {end:?}");
}

/// With a clear attitude error and a small uncertainty the reliability guard engages (the
/// control is reliable), then disengages once the error falls under the ~15 degrees that
/// Gamma_1 = -0.03 tolerates (5.3): the user then pushes straight on.
#[test]
fn the_reliability_guard_engages_on_large_errors_and_releases_on_small_ones() {
    let small = Matrix3::from_diagonal(&nalgebra::Vector3::new(1e-4, 1e-4, 3e-4));
    let a = Authority::new(spec(Policy::Reliability, UserModel::Neutral)).unwrap();
    let (_, a, trace) = drive(a, Pose::new(0.0, 0.0, 1.0), small, 10.0);
    assert!(trace.iter().take(5).any(|t| t.0), "57 degrees off: the robot takes over at once");
    assert!(!a.sample().robot_in_control, "released after correcting the heading");
    assert!(a.sample().switches >= 2, "engaged and released: {} switches", a.sample().switches);
    // With a huge uncertainty the same error never makes the control reliable.
    let huge = Matrix3::from_diagonal(&nalgebra::Vector3::new(4.0, 4.0, 2.0));
    let b = Authority::new(spec(Policy::Reliability, UserModel::Neutral)).unwrap();
    let (_, b, trace) = drive(b, Pose::new(0.0, 0.0, 1.0), huge, 10.0);
    assert!(trace.iter().all(|t| !t.0) && b.sample().switches == 0);
    // The covariance threshold does engage on the small covariance, error or not.
    let c = Authority::new(spec(Policy::CovarianceThreshold { radius_m: 0.5 }, UserModel::Neutral)).unwrap();
    let (_, c, _) = drive(c, Pose::new(0.0, 0.0, 0.0), small, 1.0);
    assert!(c.sample().robot_in_control);
}

#[test]
fn a_cooperative_user_returns_to_the_path_and_a_wandering_one_leaves_it() {
    let coop = UserModel::Cooperative { reaction_s: 0.3, gain_per_s: 1.0, noise_radps: 0.02 };
    let a = Authority::new(spec(Policy::AlwaysUser, coop)).unwrap();
    let (_, _, trace) = drive(a, Pose::new(0.0, 1.0, 0.0), Matrix3::zeros(), 25.0);
    assert!(trace[2000].1 < 0.2, "the cooperative user brought it back: {} m", trace[2000].1);
    let wander = UserModel::Wandering {
        reaction_s: 0.5,
        drift_radps: 0.05,
        noise_radps: 0.0,
        u_turn_after_s: 100.0,
        u_turn_radps: 0.5,
    };
    let b = Authority::new(spec(Policy::AlwaysUser, wander)).unwrap();
    let (_, _, trace) = drive(b, Pose::new(0.0, 0.0, 0.0), Matrix3::zeros(), 20.0);
    assert!(trace[1999].1 > 1.5, "drifted off: {} m", trace[1999].1);
}

/// A path that winds back starts beyond its own finish line (the normal at its end): the walk
/// ends only when the walker crosses that line near the path's end.
#[test]
fn a_winding_path_ends_at_its_finish_line_not_where_it_starts() {
    let path = FrenetPath::through(&Pose::new(0.0, 0.0, 0.0), &[[5.0, 0.0], [5.0, 5.0], [1.0, 5.0]], 1.0).unwrap();
    let spec = AuthoritySpec { path, ..spec(Policy::AlwaysRobot, UserModel::Neutral) };
    let a = Authority::new(spec).unwrap();
    let (end, a, trace) = drive(a, Pose::new(0.0, 0.0, 0.0), Matrix3::zeros(), 40.0);
    assert!(trace.len() > 100 && a.finished() && a.reached(), "finished at {end:?}");
    assert!((end.x_m - 1.0).abs() < 0.05 && (end.y_m - 5.0).abs() < 0.3, "at the end of the path: {end:?}");
}

/// A non-finite truth or estimate stops the walker instead of steering on NaN.
#[test]
fn a_non_finite_pose_stops_the_walker() {
    let mut a = Authority::new(spec(Policy::AlwaysRobot, UserModel::Neutral)).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let nan = Pose::new(f64::NAN, 0.0, 0.0);
    assert_eq!(a.tick(0.0, &nan, None, Some(&mut rng)), Command::default());
    let bad = Some((nan, Matrix3::identity()));
    assert_eq!(a.tick(0.1, &Pose::new(0.0, 0.0, 0.0), bad, Some(&mut rng)), Command::default());
    assert!(a.sample().s_m.is_finite());
}
