//! Pedestrians crossing a corridor, moved by the social force model of Helbing and Molnár
//! (Phys. Rev. E 51, 4282, 1995), for the human-like corridor paths of thesis 4.4 (800 paths
//! to place landmarks, 200 more with several people walking at once to validate them).
//!
//! The thesis used the Headed Social Force Model (HSFM, its ref. \[44\]), which adds a heading
//! state with its own torque dynamics. This is the plain model, with the heading taken as the
//! direction of the velocity ([`crate::pathgen::sample_poses`]): for walkers who do not side-step,
//! as in a corridor, the two agree up to the HSFM's heading lag.
//!
//! Each pedestrian `a` with desired speed `v0` and desired direction `e` (towards its exit
//! point at the far end) accelerates as
//!
//! `dv/dt = (v0 e - v) / tau + sum_b w(a, b) f_ab + f_wall + f_contact + xi`
//!
//! - `f_ab = -grad V0 exp(-b / sigma)` with the elliptical `b` of the paper,
//!   `2 b = sqrt((|r| + |r - y|)^2 - |y|^2)`, `r = x_a - x_b`, `y = v_b * anticipation_s` (1 s):
//!   pedestrians keep away from where the other is about to step. `V0 = 2.1 m^2/s^2`,
//!   `sigma = 0.3 m` (the paper's values); `w = 1` within the field of view (+-100 deg from
//!   `e`), 0.5 behind.
//! - `f_wall = (U0 / R) exp(-d / R) n` from the nearest solid of the world at distance `d`
//!   (`World::clearance`, direction `n` its gradient), `U0 = 10 m^2/s^2`, `R = 0.2 m`.
//! - `f_contact = k (2 r_body - |r|) r / |r|` when two bodies of radius `r_body` overlap: the
//!   "hard core" the paper suggests, so that walkers never pass through each other.
//! - `xi`: a small Gaussian fluctuation (the paper's fluctuation term), which also breaks the
//!   exact symmetry of two walkers meeting head-on.
//!
//! The speed is capped at 1.3 `v0`. Integration: semi-implicit Euler with a fixed
//! [`SIMULATION_STEP_S`] step, every walker from the same state (synchronous update).

use std::collections::VecDeque;

use crate::pathgen::{
    CorridorSpec, PathGenError, check_non_negative, check_positive, exponential, invalid, standard_normal, stream,
    uniform_in,
};
use crate::paths::{PathSample, RecordedPath};
use crate::world::World;

/// The fixed integration step of the social force simulation, seconds.
pub const SIMULATION_STEP_S: f64 = 0.05;

/// Pairs farther apart than this do not interact, metres: at 6 m the potential's force is
/// below 1e-6 m/s^2 for any speed of the other walker up to 2.5 m/s.
const INTERACTION_CUTOFF_M: f64 = 6.0;

/// Step of the central differences giving the wall direction, metres.
const GRADIENT_STEP_M: f64 = 1e-4;

/// Parameters of [`social_force_paths_with`]. The defaults follow Helbing and Molnár (1995)
/// where they give a value, and are stated with their reason otherwise.
#[derive(Clone, Debug, PartialEq)]
pub struct SocialForceParams {
    /// Mean desired speed, m/s.
    pub desired_speed_mean_mps: f64,
    /// Standard deviation of the desired speed, m/s.
    pub desired_speed_sd_mps: f64,
    /// Desired speeds are clipped to at least this, m/s (mean - 2.5 sd by default).
    pub desired_speed_min_mps: f64,
    /// Desired speeds are clipped to at most this, m/s (mean + 2.5 sd by default).
    pub desired_speed_max_mps: f64,
    /// Relaxation time towards the desired velocity, seconds.
    pub relaxation_s: f64,
    /// Pedestrian potential strength V0, m^2/s^2.
    pub interaction_strength_m2ps2: f64,
    /// Pedestrian potential range sigma, metres.
    pub interaction_range_m: f64,
    /// How far ahead the other walker's step is anticipated (the paper's `Delta t`), seconds.
    /// The paper only says `v_b Delta t` is "of the order of the step width"; 1 s measured best
    /// on 800 walkers of the built-in corridor: 0.01 % of samples heading backwards (walkers
    /// pushed back in a head-on meeting) against 0.25 % with 0.4 s and 0.03 % with 2 s.
    pub anticipation_s: f64,
    /// Half-angle of the field of view, radians.
    pub view_half_angle_rad: f64,
    /// Weight of interactions from outside the field of view.
    pub out_of_view_weight: f64,
    /// Wall potential strength U0, m^2/s^2.
    pub wall_strength_m2ps2: f64,
    /// Wall potential range R, metres.
    pub wall_range_m: f64,
    /// Body radius for the contact force, metres.
    pub body_radius_m: f64,
    /// Contact stiffness per unit mass, 1/s^2. 200 keeps the explicit step stable
    /// (omega dt = sqrt(2 k) dt = 1 < 2) while an overlap of 5 cm already pushes with 10 m/s^2.
    pub contact_stiffness_per_s2: f64,
    /// Speed cap as a multiple of the desired speed.
    pub max_speed_factor: f64,
    /// Standard deviation of the fluctuation per step, m/s^2.
    pub fluctuation_mps2: f64,
    /// Most walkers in the corridor at once; arrivals wait at the entrance beyond that.
    pub max_agents: usize,
    /// Mean time between arrivals at each end (Poisson arrivals), seconds. With 8 s at both
    /// ends and ~55 s to walk 70 m, about 14 walkers would be inside: the cap of 10 binds.
    pub mean_arrival_interval_s: f64,
    /// Walkers enter this far inside one end and leave this far before the other, metres.
    /// The end walls repel too: 1 m keeps the exit line where their force (0.34 m/s^2) is
    /// well below the weakest drive (0.8 m/s / 0.5 s = 1.6 m/s^2), so nobody stalls before it.
    pub end_margin_m: f64,
    /// Entry and exit points are at least this far from the side walls, metres.
    pub lateral_margin_m: f64,
    /// A new walker enters only if nobody is closer than this to its entry point, metres.
    pub spawn_clearance_m: f64,
    /// A walker still inside after this multiple of its nominal time (length / desired speed)
    /// plus 10 s leaves the simulation where it is (its path ends there).
    pub timeout_factor: f64,
}

impl Default for SocialForceParams {
    fn default() -> Self {
        SocialForceParams {
            desired_speed_mean_mps: 1.3,
            desired_speed_sd_mps: 0.2,
            desired_speed_min_mps: 0.8,
            desired_speed_max_mps: 1.8,
            relaxation_s: 0.5,
            interaction_strength_m2ps2: 2.1,
            interaction_range_m: 0.3,
            anticipation_s: 1.0,
            view_half_angle_rad: 100f64.to_radians(),
            out_of_view_weight: 0.5,
            wall_strength_m2ps2: 10.0,
            wall_range_m: 0.2,
            body_radius_m: 0.25,
            contact_stiffness_per_s2: 200.0,
            max_speed_factor: 1.3,
            fluctuation_mps2: 0.1,
            max_agents: 10,
            mean_arrival_interval_s: 8.0,
            end_margin_m: 1.0,
            lateral_margin_m: 0.5,
            spawn_clearance_m: 1.0,
            timeout_factor: 3.0,
        }
    }
}

impl SocialForceParams {
    fn check(&self) -> Result<(), PathGenError> {
        check_positive("params.desired_speed_mean_mps", self.desired_speed_mean_mps)?;
        check_non_negative("params.desired_speed_sd_mps", self.desired_speed_sd_mps)?;
        check_positive("params.desired_speed_min_mps", self.desired_speed_min_mps)?;
        if !(self.desired_speed_max_mps.is_finite() && self.desired_speed_max_mps >= self.desired_speed_min_mps) {
            return Err(invalid(
                "params.desired_speed_max_mps",
                format!(
                    "must be >= desired_speed_min_mps ({}), got {}",
                    self.desired_speed_min_mps, self.desired_speed_max_mps
                ),
            ));
        }
        check_positive("params.relaxation_s", self.relaxation_s)?;
        check_non_negative("params.interaction_strength_m2ps2", self.interaction_strength_m2ps2)?;
        check_positive("params.interaction_range_m", self.interaction_range_m)?;
        check_non_negative("params.anticipation_s", self.anticipation_s)?;
        check_non_negative("params.view_half_angle_rad", self.view_half_angle_rad)?;
        check_non_negative("params.out_of_view_weight", self.out_of_view_weight)?;
        check_non_negative("params.wall_strength_m2ps2", self.wall_strength_m2ps2)?;
        check_positive("params.wall_range_m", self.wall_range_m)?;
        check_non_negative("params.body_radius_m", self.body_radius_m)?;
        check_non_negative("params.contact_stiffness_per_s2", self.contact_stiffness_per_s2)?;
        if !(self.max_speed_factor.is_finite() && self.max_speed_factor >= 1.0) {
            return Err(invalid("params.max_speed_factor", format!("must be >= 1, got {}", self.max_speed_factor)));
        }
        check_non_negative("params.fluctuation_mps2", self.fluctuation_mps2)?;
        if self.max_agents == 0 {
            return Err(invalid("params.max_agents", "must be >= 1"));
        }
        check_positive("params.mean_arrival_interval_s", self.mean_arrival_interval_s)?;
        check_non_negative("params.end_margin_m", self.end_margin_m)?;
        check_non_negative("params.lateral_margin_m", self.lateral_margin_m)?;
        check_non_negative("params.spawn_clearance_m", self.spawn_clearance_m)?;
        check_positive("params.timeout_factor", self.timeout_factor)
    }
}

/// `count` pedestrian paths through `corridor` with the default [`SocialForceParams`]:
/// walkers enter alternately at the west (`k` even, walking towards +x) and east end (`k` odd)
/// at Poisson times, at uniform lateral positions, and walk to a uniform point of the other
/// end, up to 10 at once. Recorded every `dt_s` (a multiple of [`SIMULATION_STEP_S`]) at times
/// `j * dt_s` of the shared simulation clock, from entry to exit. Path `k` has id `k`; the
/// set depends on `count` (walkers meet each other), and is bit-identical for the same
/// arguments.
pub fn social_force_paths(
    world: &World,
    corridor: &CorridorSpec,
    count: usize,
    seed: u64,
    dt_s: f64,
) -> Result<Vec<RecordedPath>, PathGenError> {
    social_force_paths_with(world, corridor, count, seed, dt_s, &SocialForceParams::default())
}

/// One walker waiting to enter.
#[derive(Clone, Copy, Debug)]
struct Arrival {
    id: u32,
    arrival_s: f64,
    v0_mps: f64,
    entry: [f64; 2],
    target: [f64; 2],
}

/// One walker inside.
#[derive(Clone, Debug)]
struct Walker {
    id: u32,
    pos: [f64; 2],
    vel: [f64; 2],
    v0_mps: f64,
    target: [f64; 2],
    /// +1 walking towards +x, -1 towards -x.
    dir: f64,
    exit_x: f64,
    deadline_s: f64,
    samples: Vec<PathSample>,
}

/// [`social_force_paths`] with explicit parameters.
pub fn social_force_paths_with(
    world: &World,
    corridor: &CorridorSpec,
    count: usize,
    seed: u64,
    dt_s: f64,
    params: &SocialForceParams,
) -> Result<Vec<RecordedPath>, PathGenError> {
    corridor.check()?;
    params.check()?;
    check_positive("dt_s", dt_s)?;
    let stride = (dt_s / SIMULATION_STEP_S).round();
    if stride < 1.0 || (stride * SIMULATION_STEP_S - dt_s).abs() > 1e-9 {
        return Err(invalid(
            "dt_s",
            format!("must be a multiple of the {SIMULATION_STEP_S} s simulation step, got {dt_s}"),
        ));
    }
    let stride = stride as u64;
    let [ox, oy] = corridor.origin;
    let (len, width) = (corridor.length_m, corridor.width_m);
    let p = params;
    if 2.0 * p.end_margin_m >= len || 2.0 * p.lateral_margin_m > width {
        return Err(invalid(
            "params",
            format!(
                "end_margin_m {} and lateral_margin_m {} leave no room in a {len} x {width} m corridor",
                p.end_margin_m, p.lateral_margin_m
            ),
        ));
    }
    let (x_west, x_east) = (ox + p.end_margin_m, ox + len - p.end_margin_m);
    let (y_lo, y_hi) = (oy + p.lateral_margin_m, oy + width - p.lateral_margin_m);
    check_corridor_is_free(world, [x_west, x_east], [y_lo, y_hi])?;

    // Every random draw of the arrivals first, in walker order, then the fluctuations: the
    // walkers' parameters do not depend on how the simulation unfolds.
    let mut rng = stream(seed, 0);
    let mut queues = [VecDeque::new(), VecDeque::new()];
    let mut clock = [0.0f64; 2];
    for k in 0..count {
        let end = k % 2;
        clock[end] += exponential(&mut rng, p.mean_arrival_interval_s);
        let v0 = (p.desired_speed_mean_mps + p.desired_speed_sd_mps * standard_normal(&mut rng))
            .clamp(p.desired_speed_min_mps, p.desired_speed_max_mps);
        let (y_in, y_out) = (uniform_in(&mut rng, y_lo, y_hi), uniform_in(&mut rng, y_lo, y_hi));
        let (entry, target) =
            if end == 0 { ([x_west, y_in], [ox + len, y_out]) } else { ([x_east, y_in], [ox, y_out]) };
        queues[end].push_back(Arrival { id: k as u32, arrival_s: clock[end], v0_mps: v0, entry, target });
    }

    let mut active: Vec<Walker> = Vec::new();
    let mut done: Vec<RecordedPath> = Vec::with_capacity(count);
    let mut forces: Vec<[f64; 2]> = Vec::new();
    let cos_view = p.view_half_angle_rad.cos();
    let walk_len = x_east - x_west;
    let mut step: u64 = 0;
    loop {
        if step.is_multiple_of(stride) {
            let t = (step / stride) as f64 * dt_s;
            for w in &mut active {
                w.samples.push(PathSample { t_s: t, x_m: w.pos[0], y_m: w.pos[1] });
            }
            // Leave past the exit line or at the deadline, keeping the order of entry. Those
            // leaving now still occupy their place for the walkers entering now (the exit line
            // of one end is the entry line of the other).
            let mut leaving = Vec::new();
            let mut k = 0;
            while k < active.len() {
                let w = &active[k];
                if (w.pos[0] - w.exit_x) * w.dir >= 0.0 || t >= w.deadline_s {
                    let w = active.remove(k);
                    leaving.push(w.pos);
                    done.push(RecordedPath { id: w.id, samples: w.samples });
                } else {
                    k += 1;
                }
            }
            for (end, queue) in queues.iter_mut().enumerate() {
                while let Some(a) = queue.front().copied() {
                    let blocked = active
                        .iter()
                        .map(|w| w.pos)
                        .chain(leaving.iter().copied())
                        .any(|q| dist(q, a.entry) < p.spawn_clearance_m);
                    if a.arrival_s > t || active.len() >= p.max_agents || blocked {
                        break;
                    }
                    queue.pop_front();
                    let dir = if end == 0 { 1.0 } else { -1.0 };
                    let e = unit([a.target[0] - a.entry[0], a.target[1] - a.entry[1]]);
                    active.push(Walker {
                        id: a.id,
                        pos: a.entry,
                        vel: [a.v0_mps * e[0], a.v0_mps * e[1]],
                        v0_mps: a.v0_mps,
                        target: a.target,
                        dir,
                        exit_x: if end == 0 { x_east } else { x_west },
                        deadline_s: t + p.timeout_factor * walk_len / a.v0_mps + 10.0,
                        samples: vec![PathSample { t_s: t, x_m: a.entry[0], y_m: a.entry[1] }],
                    });
                }
            }
            if active.is_empty() && queues.iter().all(|q| q.is_empty()) {
                break;
            }
        }
        forces.clear();
        for (i, a) in active.iter().enumerate() {
            let e = unit([a.target[0] - a.pos[0], a.target[1] - a.pos[1]]);
            let mut f = [(a.v0_mps * e[0] - a.vel[0]) / p.relaxation_s, (a.v0_mps * e[1] - a.vel[1]) / p.relaxation_s];
            for (j, b) in active.iter().enumerate() {
                if i == j {
                    continue;
                }
                let r = [a.pos[0] - b.pos[0], a.pos[1] - b.pos[1]];
                let d = r[0].hypot(r[1]);
                if d > INTERACTION_CUTOFF_M {
                    continue;
                }
                let g = pedestrian_force(r, b.vel, p);
                let mag = g[0].hypot(g[1]);
                // In view when the direction to the other (-g) is within the half-angle of e.
                let toward = -(e[0] * g[0] + e[1] * g[1]);
                let w = if toward >= mag * cos_view { 1.0 } else { p.out_of_view_weight };
                f[0] += w * g[0];
                f[1] += w * g[1];
                let overlap = 2.0 * p.body_radius_m - d;
                if overlap > 0.0 {
                    let n = if d > 1e-9 { [r[0] / d, r[1] / d] } else { [a.dir, 0.0] };
                    f[0] += p.contact_stiffness_per_s2 * overlap * n[0];
                    f[1] += p.contact_stiffness_per_s2 * overlap * n[1];
                }
            }
            let wall = wall_force(world, a.pos, p);
            f[0] += wall[0];
            f[1] += wall[1];
            forces.push(f);
        }
        // Fluctuations drawn in a fixed order (walkers in entry order, x then y).
        for (w, f) in active.iter_mut().zip(&forces) {
            let xi = [standard_normal(&mut rng), standard_normal(&mut rng)];
            w.vel[0] += SIMULATION_STEP_S * (f[0] + p.fluctuation_mps2 * xi[0]);
            w.vel[1] += SIMULATION_STEP_S * (f[1] + p.fluctuation_mps2 * xi[1]);
            let speed = w.vel[0].hypot(w.vel[1]);
            let cap = p.max_speed_factor * w.v0_mps;
            if speed > cap {
                w.vel = [w.vel[0] * cap / speed, w.vel[1] * cap / speed];
            }
            w.pos[0] += SIMULATION_STEP_S * w.vel[0];
            w.pos[1] += SIMULATION_STEP_S * w.vel[1];
        }
        step += 1;
    }
    done.sort_by_key(|p| p.id);
    Ok(done)
}

/// Checks that the walkers' lanes are free floor: the entry and exit lines and the centre line.
fn check_corridor_is_free(world: &World, xs: [f64; 2], ys: [f64; 2]) -> Result<(), PathGenError> {
    let mut probes = Vec::new();
    for x in xs {
        for k in 0..=4 {
            probes.push([x, ys[0] + (ys[1] - ys[0]) * k as f64 / 4.0]);
        }
    }
    let n = ((xs[1] - xs[0]) / 0.5).ceil().max(1.0) as usize;
    let yc = (ys[0] + ys[1]) / 2.0;
    probes.extend((0..=n).map(|k| [xs[0] + (xs[1] - xs[0]) * k as f64 / n as f64, yc]));
    match probes.into_iter().find(|&q| !world.is_free(q, 0.0)) {
        Some(q) => Err(PathGenError::BadCorridor {
            world: world.name().to_string(),
            message: format!(
                "lane point ({:.2}, {:.2}) is not free floor; is the corridor inside the world's free space?",
                q[0], q[1]
            ),
        }),
        None => Ok(()),
    }
}

/// Force per unit mass on a walker at `r` from another moving with `vb` (elliptical potential).
fn pedestrian_force(r: [f64; 2], vb: [f64; 2], p: &SocialForceParams) -> [f64; 2] {
    let y = [vb[0] * p.anticipation_s, vb[1] * p.anticipation_s];
    let r2 = [r[0] - y[0], r[1] - y[1]];
    let (n1, n2, ny) = (r[0].hypot(r[1]), r2[0].hypot(r2[1]), y[0].hypot(y[1]));
    let inside = (n1 + n2) * (n1 + n2) - ny * ny;
    let b = 0.5 * inside.max(0.0).sqrt();
    let scale = p.interaction_strength_m2ps2 / p.interaction_range_m * (-b / p.interaction_range_m).exp();
    // On the segment between the other and its next step (b -> 0) the gradient is undefined;
    // push straight away from the other instead.
    if b < 1e-3 || n1 < 1e-9 || n2 < 1e-9 {
        let u = if n1 > 1e-9 { [r[0] / n1, r[1] / n1] } else { [1.0, 0.0] };
        return [scale * u[0], scale * u[1]];
    }
    // db/dr = (|r| + |r - y|) / (4 b) (r / |r| + (r - y) / |r - y|); f = -dV/db db/dr.
    let k = (n1 + n2) / (4.0 * b);
    [scale * k * (r[0] / n1 + r2[0] / n2), scale * k * (r[1] / n1 + r2[1] / n2)]
}

/// Repulsion from the nearest solid, along the gradient of the clearance.
fn wall_force(world: &World, x: [f64; 2], p: &SocialForceParams) -> [f64; 2] {
    let d = world.clearance(x);
    // Beyond 20 ranges the force is below 2e-9 of its value at contact.
    if !(d.is_finite() && d < 20.0 * p.wall_range_m) {
        return [0.0, 0.0];
    }
    let h = GRADIENT_STEP_M;
    let g = [
        world.clearance([x[0] + h, x[1]]) - world.clearance([x[0] - h, x[1]]),
        world.clearance([x[0], x[1] + h]) - world.clearance([x[0], x[1] - h]),
    ];
    let n = unit(g);
    let mag = p.wall_strength_m2ps2 / p.wall_range_m * (-d / p.wall_range_m).exp();
    [mag * n[0], mag * n[1]]
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// `v` normalised; zero stays zero.
fn unit(v: [f64; 2]) -> [f64; 2] {
    let n = v[0].hypot(v[1]);
    if n > 1e-12 { [v[0] / n, v[1] / n] } else { [0.0, 0.0] }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn static_potential_pushes_straight_away() {
        // A still walker (y = 0): b = |r|, the force is V0 / sigma exp(-|r| / sigma) along r.
        let p = SocialForceParams::default();
        let f = pedestrian_force([0.6, 0.0], [0.0, 0.0], &p);
        let expect = 2.1 / 0.3 * (-0.6f64 / 0.3).exp();
        assert!((f[0] - expect).abs() < 1e-12 && f[1].abs() < 1e-15, "{f:?}");
        // The same walker approaching (vb towards us) pushes harder: its next step is closer.
        let g = pedestrian_force([0.6, 0.3], [1.3, 0.0], &p);
        let still = pedestrian_force([0.6, 0.3], [0.0, 0.0], &p);
        assert!(g[0].hypot(g[1]) > still[0].hypot(still[1]));
        // Finite differences of V agree with the analytic gradient (to 1e-6 relative).
        let v = |r: [f64; 2]| {
            let y = 1.3 * p.anticipation_s;
            let (n1, n2) = (r[0].hypot(r[1]), (r[0] - y).hypot(r[1]));
            let b = 0.5 * ((n1 + n2).powi(2) - y * y).sqrt();
            2.1 * (-b / 0.3).exp()
        };
        let h = 1e-6;
        let r = [0.6, 0.3];
        let fd = [
            -(v([r[0] + h, r[1]]) - v([r[0] - h, r[1]])) / (2.0 * h),
            -(v([r[0], r[1] + h]) - v([r[0], r[1] - h])) / (2.0 * h),
        ];
        assert!(
            (fd[0] - g[0]).abs() < 1e-6 * g[0].abs().max(1.0) && (fd[1] - g[1]).abs() < 1e-6 * g[1].abs().max(1.0),
            "{fd:?} vs {g:?}"
        );
    }

    #[test]
    fn bad_step_and_margins_are_named() {
        let w = World::builtin("corridor").unwrap();
        let c = CorridorSpec { origin: [0.0, 0.0], length_m: 70.0, width_m: 4.0 };
        let e = social_force_paths(&w, &c, 2, 1, 0.13).unwrap_err();
        assert_eq!(e.to_string(), "dt_s: must be a multiple of the 0.05 s simulation step, got 0.13");
        let off = CorridorSpec { origin: [0.0, 5.0], ..c };
        let e = social_force_paths(&w, &off, 2, 1, 0.2).unwrap_err();
        assert!(e.to_string().starts_with("world 'corridor': corridor lane point"), "{e}");
        let bad = SocialForceParams { max_agents: 0, ..SocialForceParams::default() };
        let e = social_force_paths_with(&w, &c, 2, 1, 0.2, &bad).unwrap_err();
        assert_eq!(e.to_string(), "params.max_agents: must be >= 1");
    }
}
