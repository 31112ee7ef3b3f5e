//! Path sets and candidate lattices on the built-in worlds: the properties the placement study
//! relies on (paths in free space, sampled every dt at human speeds, reproducible; lattices
//! that cover every sensor disc).

use std::collections::BTreeMap;
use std::sync::OnceLock;

use locus_worlds::candidates::{lattice, spacing_for_sda};
use locus_worlds::pathgen::{
    CorridorSpec, Endpoints, PathGenError, PathPlanner, PlannerConfig, SocialForceParams, corridor_straight_paths,
    planner_paths, sample_poses, social_force_paths,
};
use locus_worlds::{RecordedPath, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The FriWalk period.
const DT_S: f64 = 0.2;

/// The disc inscribed in the ArUco camera's sector of thesis Table 4.2 (R = 4 m, alpha =
/// pi/2, apex at the camera): rho = R sin(alpha/2) / (1 + sin(alpha/2)) = 1.657 m.
fn sda_inscribed_radius_m() -> f64 {
    let s = (std::f64::consts::FRAC_PI_4).sin();
    4.0 * s / (1.0 + s)
}

fn floor() -> &'static World {
    static W: OnceLock<World> = OnceLock::new();
    W.get_or_init(|| World::builtin("floor").unwrap())
}

fn corridor() -> &'static World {
    static W: OnceLock<World> = OnceLock::new();
    W.get_or_init(|| World::builtin("corridor").unwrap())
}

/// 120 planner paths on the floor: enough to use every door of the floor's 26 rooms.
fn floor_paths() -> &'static [RecordedPath] {
    static P: OnceLock<Vec<RecordedPath>> = OnceLock::new();
    P.get_or_init(|| planner_paths(floor(), 120, 11, 1.0, DT_S).unwrap())
}

/// 80 walkers through the 70 m corridor.
fn walkers() -> &'static [RecordedPath] {
    static P: OnceLock<Vec<RecordedPath>> = OnceLock::new();
    P.get_or_init(|| {
        let spec = CorridorSpec::from_room(corridor(), "corridor").unwrap();
        social_force_paths(corridor(), &spec, 80, 5, DT_S).unwrap()
    })
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn interval_speeds(p: &RecordedPath) -> Vec<f64> {
    p.samples.windows(2).map(|w| dist(w[0].position(), w[1].position()) / (w[1].t_s - w[0].t_s)).collect()
}

/// Samples at t = k * dt exactly (the generators multiply, never accumulate).
fn assert_sampled_every_dt(p: &RecordedPath, dt: f64) {
    assert!(p.samples.len() >= 2, "path {} has {} samples", p.id, p.samples.len());
    let k0 = (p.samples[0].t_s / dt).round();
    for (j, s) in p.samples.iter().enumerate() {
        assert_eq!(s.t_s, (k0 + j as f64) * dt, "path {} sample {j}", p.id);
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
}

// ---------------------------------------------------------------------------------------------
// Candidate lattice

#[test]
fn lattice_points_are_free_on_the_grid_and_outside_forbidden_zones() {
    let w = floor();
    let s = spacing_for_sda(sda_inscribed_radius_m());
    assert!((s - 2.3431).abs() < 1e-4, "{s}");
    // A no-landmark zone over the middle of the south corridor (as in thesis Fig. 4.6-b).
    let zone = vec![[20.0, 9.0], [40.0, 9.0], [40.0, 13.0], [20.0, 13.0]];
    let free = lattice(w, s, &[], None).unwrap();
    let pts = lattice(w, s, std::slice::from_ref(&zone), None).unwrap();
    assert!(pts.len() > 300, "{} points", pts.len());
    let inside = |p: &[f64; 2]| p[0] > 20.0 && p[0] < 40.0 && p[1] > 9.0 && p[1] < 13.0;
    assert!(free.iter().any(inside), "the zone does hold lattice points without the constraint");
    assert!(!pts.iter().any(inside));
    assert_eq!(pts.len(), free.iter().filter(|p| !inside(p)).count(), "nothing else is removed");
    for p in &pts {
        assert!(w.is_free(*p, 0.0), "{p:?} is inside a solid");
        // On the lattice: offsets from the first point are whole multiples of the spacing
        // (1e-9 m: rounding of coordinates of tens of metres).
        for k in 0..2 {
            let m = (p[k] - pts[0][k]) / s;
            assert!((m - m.round()).abs() * s < 1e-9, "{p:?}");
        }
    }
    let min_gap = pts
        .iter()
        .enumerate()
        .flat_map(|(i, a)| pts[i + 1..].iter().map(move |b| dist(*a, *b)))
        .fold(f64::INFINITY, f64::min);
    assert!((min_gap - s).abs() < 1e-9, "nearest neighbours are one spacing apart: {min_gap}");
}

#[test]
fn every_disc_of_the_inscribed_radius_in_free_floor_holds_a_candidate() {
    let w = floor();
    let rho = sda_inscribed_radius_m();
    let pts = lattice(w, spacing_for_sda(rho), &[], None).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let b = *w.bounds();
    let mut checked = 0;
    while checked < 3000 {
        let c = [uniform(&mut rng, b.min[0], b.max[0]), uniform(&mut rng, b.min[1], b.max[1])];
        // Discs lying in the free floor: centre farther than rho = spacing / sqrt(2) from the
        // solids (and from the bounds).
        if !w.is_free(c, rho) {
            continue;
        }
        checked += 1;
        let nearest = pts.iter().map(|p| dist(*p, c)).fold(f64::INFINITY, f64::min);
        assert!(nearest <= rho + 1e-9, "disc at {c:?} of radius {rho} holds no candidate ({nearest})");
    }
}

#[test]
fn the_whole_floor_is_reachable_from_one_room() {
    let w = floor();
    let s = spacing_for_sda(sda_inscribed_radius_m());
    let all = lattice(w, s, &[], None).unwrap();
    let seed = w.room("south_1").unwrap().door_points[0];
    let reach = lattice(w, s, &[], Some(&[seed])).unwrap();
    assert_eq!(reach, all, "every room has a door: nothing on the floor is closed off");
}

// ---------------------------------------------------------------------------------------------
// Planner paths

#[test]
fn planner_paths_go_between_different_rooms() {
    let w = floor();
    let paths = floor_paths();
    assert_eq!(paths.len(), 120);
    let room_of = |p: [f64; 2]| w.rooms().iter().position(|r| r.contains(p));
    let mut used = std::collections::BTreeSet::new();
    for (k, p) in paths.iter().enumerate() {
        assert_eq!(p.id as usize, k);
        let (a, b) = (p.samples[0].position(), p.samples.last().unwrap().position());
        let (ra, rb) = (room_of(a), room_of(b));
        assert!(ra.is_some() && rb.is_some() && ra != rb, "path {k}: rooms {ra:?} -> {rb:?}");
        assert!(w.clearance(a) >= 0.4 && w.clearance(b) >= 0.4, "path {k}: endpoints keep 0.4 m");
        used.insert(ra);
        used.insert(rb);
    }
    assert!(used.len() >= 20, "starts and goals spread over the rooms ({} of 26)", used.len());
}

#[test]
fn planner_paths_keep_the_robot_clear_of_solids() {
    let w = floor();
    // The planner plans with 2 cm over the radius and rejects any sample below radius - 1 cm;
    // 1 cm is the interpolation and check-spacing allowance of its grid.
    for p in floor_paths() {
        for s in &p.samples {
            assert!(w.is_free(s.position(), 0.35 - 0.01), "path {} at {:?}: {}", p.id, s, w.clearance(s.position()));
        }
    }
}

#[test]
fn planner_paths_move_like_a_person_with_a_walker() {
    for p in floor_paths() {
        assert_sampled_every_dt(p, DT_S);
        assert_eq!(p.samples[0].t_s, 0.0);
        let v = interval_speeds(p);
        // Never above the cruise speed (a chord is never longer than the arc walked).
        assert!(v.iter().all(|&s| s <= 1.0 + 1e-9), "path {}: {:?}", p.id, v.iter().cloned().fold(0.0, f64::max));
        // Starts and stops at rest: the first and last 0.2 s cover at most a dt^2 / 2 + v dt
        // with v <= a dt, i.e. an average speed <= a dt = 0.1 m/s.
        assert!(v[0] <= 0.1 + 1e-9 && v[v.len() - 1] <= 0.1 + 1e-9, "path {}", p.id);
        // Speed changes by at most a dt = 0.1 m/s from one interval to the next; 0.01 m/s
        // allows for chords of arcs being shorter than the arcs.
        for w in v.windows(2) {
            assert!((w[1] - w[0]).abs() <= 0.1 + 0.01, "path {}: {} -> {}", p.id, w[0], w[1]);
        }
        // It does cruise somewhere (paths between rooms are longer than 2 x 1 m of ramps).
        assert!(v.iter().any(|&s| s > 0.99), "path {}", p.id);
    }
}

#[test]
fn planner_paths_slow_down_in_tight_turns() {
    // Heading change per metre walked is the curvature; where it exceeds 1 / (1 m) over a whole
    // interval, the speed must be <= 0.6 m/s (the lateral-acceleration bound 0.36 m/s^2 gives
    // sqrt(0.36 * 1) = 0.6 at R = 1 m). Headings over 3 samples see the curvature smeared over
    // 0.4 s, so only clearly tight stretches (R < 0.8 m) are checked, with 0.05 m/s slack.
    let mut checked = 0;
    for p in floor_paths() {
        let poses = sample_poses(p);
        let v = interval_speeds(p);
        for k in 1..poses.len() - 2 {
            let turn = locus_worlds::wrap_angle(poses[k + 1].theta_rad - poses[k].theta_rad).abs();
            let walked = v[k] * DT_S;
            if walked > 0.05 && turn / walked > 1.0 / 0.8 {
                checked += 1;
                assert!(v[k] <= 0.65, "path {} interval {k}: {} m/s with turn radius {}", p.id, v[k], walked / turn);
            }
        }
    }
    assert!(checked > 50, "tight turns exist on the floor ({checked} intervals)");
}

#[test]
fn planner_paths_are_reproducible_per_seed_and_per_index() {
    let w = floor();
    let again = planner_paths(w, 10, 11, 1.0, DT_S).unwrap();
    assert_eq!(again[..], floor_paths()[..10], "path k depends on (seed, k) only");
    let other = planner_paths(w, 10, 12, 1.0, DT_S).unwrap();
    assert!(other.iter().zip(&again).all(|(a, b)| a != b), "another seed gives other paths");
    // One planner for several sets (a study's training and validation paths): the same paths
    // as a fresh planner per set, whichever set builds the door fields.
    let planner = PathPlanner::new(w, &PlannerConfig::default()).unwrap();
    assert_eq!(planner.paths_between(10, 12, 1.0, DT_S, &Endpoints::Rooms).unwrap(), other);
    assert_eq!(planner.paths_between(10, 11, 1.0, DT_S, &Endpoints::Rooms).unwrap(), again);
}

#[test]
fn planner_rejects_worlds_without_two_rooms_and_bad_arguments() {
    let e = planner_paths(corridor(), 5, 1, 1.0, DT_S).unwrap_err();
    assert!(matches!(e, PathGenError::TooFewRooms { rooms: 1, .. }));
    assert_eq!(
        e.to_string(),
        "world 'corridor' has fewer than two rooms (1 found); planner paths start and end in different rooms"
    );
    let e = planner_paths(floor(), 5, 1, 1.0, 0.0).unwrap_err();
    assert_eq!(e.to_string(), "dt_s: must be > 0, got 0");
    assert!(planner_paths(floor(), 0, 1, 1.0, DT_S).unwrap().is_empty());
}

#[test]
fn sample_poses_head_along_the_motion() {
    let p = &floor_paths()[0];
    let poses = sample_poses(p);
    assert_eq!(poses.len(), p.samples.len());
    for (k, q) in poses.iter().enumerate().skip(1).take(poses.len() - 2) {
        let (a, b) = (p.samples[k - 1].position(), p.samples[k + 1].position());
        let expect = (b[1] - a[1]).atan2(b[0] - a[0]);
        assert!(locus_worlds::wrap_angle(q.theta_rad - expect).abs() < 1e-12);
        assert_eq!(q.position(), p.samples[k].position());
    }
}

// ---------------------------------------------------------------------------------------------
// Straight corridor paths (thesis 4.6.3)

#[test]
fn corridor_paths_fill_the_corridor_in_both_directions() {
    let w = corridor();
    let spec = CorridorSpec::from_room(w, "corridor").unwrap();
    assert_eq!(spec, CorridorSpec { origin: [0.0, 0.0], length_m: 70.0, width_m: 4.0 });
    let paths = corridor_straight_paths(spec.length_m, spec.width_m, spec.origin, 100, 0.5, 1.0, DT_S).unwrap();
    assert_eq!(paths.len(), 100);
    let (fwd, back): (Vec<_>, Vec<_>) = paths.iter().partition(|p| p.samples[1].x_m > p.samples[0].x_m);
    assert_eq!((fwd.len(), back.len()), (50, 50));
    for set in [&fwd, &back] {
        let mut ys: Vec<f64> = set.iter().map(|p| p.samples[0].y_m).collect();
        ys.sort_by(f64::total_cmp);
        // 50 lanes from 0.5 to 3.5 m: 3 / 49 apart (1e-12: rounding of metre-sized values).
        assert!((ys[0] - 0.5).abs() < 1e-12 && (ys[49] - 3.5).abs() < 1e-12);
        assert!(ys.windows(2).all(|d| (d[1] - d[0] - 3.0 / 49.0).abs() < 1e-12));
    }
    for p in &paths {
        assert_sampled_every_dt(p, DT_S);
        let y = p.samples[0].y_m;
        let (x0, x1) = (p.samples[0].x_m, p.samples.last().unwrap().x_m);
        assert!(
            (x0 - 0.5).abs() < 1e-12 && (x1 - 69.5).abs() < 1e-12
                || (x0 - 69.5).abs() < 1e-12 && (x1 - 0.5).abs() < 1e-12
        );
        for s in &p.samples {
            assert_eq!(s.y_m, y, "straight");
            assert!(w.is_free(s.position(), 0.5 - 1e-9), "0.5 m margin from every wall");
        }
        assert!(interval_speeds(p).iter().all(|&v| v <= 1.0 + 1e-9));
    }
}

// ---------------------------------------------------------------------------------------------
// Social force walkers (thesis 4.4)

#[test]
fn walkers_stay_in_the_corridor_and_cross_it() {
    let w = corridor();
    let paths = walkers();
    assert_eq!(paths.len(), 80);
    for (k, p) in paths.iter().enumerate() {
        assert_eq!(p.id as usize, k);
        assert_sampled_every_dt(p, DT_S);
        for s in &p.samples {
            assert!(w.is_free(s.position(), 0.0), "walker {k} at {s:?}");
            assert!(s.x_m > 0.0 && s.x_m < 70.0 && s.y_m > 0.0 && s.y_m < 4.0, "walker {k} at {s:?}");
        }
        // Even ids enter at the west end (1 m in) and leave past the east exit line, odd the
        // other way round: nobody is stuck until the timeout.
        let (a, b) = (p.samples[0], *p.samples.last().unwrap());
        if k % 2 == 0 {
            assert!(a.x_m == 1.0 && b.x_m >= 69.0, "walker {k}: {} -> {}", a.x_m, b.x_m);
        } else {
            assert!(a.x_m == 69.0 && b.x_m <= 1.0, "walker {k}: {} -> {}", a.x_m, b.x_m);
        }
        // Speeds within the cap 1.3 x the largest desired speed 1.8 m/s.
        assert!(interval_speeds(p).iter().all(|&v| v <= 1.3 * 1.8 + 1e-9));
    }
}

#[test]
fn walkers_meet_but_never_pass_through_each_other() {
    let paths = walkers();
    let mut at: BTreeMap<i64, Vec<(u32, [f64; 2])>> = BTreeMap::new();
    for p in paths {
        for s in &p.samples {
            at.entry((s.t_s / DT_S).round() as i64).or_default().push((p.id, s.position()));
        }
    }
    let mut min_d = f64::INFINITY;
    let mut most = 0;
    let mut meetings = 0;
    for group in at.values() {
        most = most.max(group.len());
        for (i, (ida, a)) in group.iter().enumerate() {
            for (idb, b) in &group[i + 1..] {
                let d = dist(*a, *b);
                min_d = min_d.min(d);
                // Walkers going opposite ways within 2 m of each other: a meeting.
                if ida % 2 != idb % 2 && d < 2.0 {
                    meetings += 1;
                }
            }
        }
    }
    assert!(min_d > 0.2, "closest approach {min_d} m");
    assert!(most >= 5, "several walkers at once (at most {most})");
    // At most 10 walking plus those leaving at that very instant.
    assert!(most <= 10 + 2, "{most}");
    assert!(meetings > 20, "opposite walkers do meet ({meetings} close samples)");
}

#[test]
fn walkers_are_reproducible() {
    let spec = CorridorSpec::from_room(corridor(), "corridor").unwrap();
    let again = social_force_paths(corridor(), &spec, 80, 5, DT_S).unwrap();
    assert_eq!(again[..], walkers()[..]);
    let other = social_force_paths(corridor(), &spec, 80, 6, DT_S).unwrap();
    assert_ne!(other[0], walkers()[0]);
    // Sampling every 0.4 s is allowed (a multiple of the 0.05 s step).
    let coarse =
        locus_worlds::pathgen::social_force_paths_with(corridor(), &spec, 20, 5, 0.4, &SocialForceParams::default())
            .unwrap();
    assert_eq!(coarse.len(), 20);
    coarse.iter().for_each(|p| assert_sampled_every_dt(p, 0.4));
}
