//! Free flight: physics ticks in which no robot can touch anything are integrated here instead
//! of by rapier, with rapier's own arithmetic, so the poses are the same to the last bit.
//!
//! A robot body is a disc about its pose origin that only rapier's contacts can push. When no
//! contact can start during a tick, rapier's step reduces to integrating each body's commanded
//! velocity, yet it still costs its broad phase, island building, four solver substeps and
//! writeback for every body (40 % of a 200-tag radio fleet's run, a quarter of a 10 000-robot
//! one). [`FreeFlight`] keeps for every robot a *budget*: how far it may still travel with no
//! contact possible, from its clearance to static geometry and its gap to the nearest robot,
//! less a margin beyond rapier's contact prediction distance. A tick in which every robot's
//! travel fits its budget is integrated by [`integrate`], which replays rapier's integration of
//! a contact-free body; rapier is told the poses again before it next steps.
//!
//! The decision is all or nothing: one robot near a wall or another robot, and the tick goes to
//! rapier for everyone. Leaving bodies out of a step (disabling them in rapier) would change
//! rapier's active sets and islands, and whether the others' contacts then come out the same
//! is not established; so a fleet gains only while all of it is clear (the 200-tag radio
//! bench: two ticks in three, one robot's circle passing 7 mm from a wall the third).

use super::Vector;
use locus_worlds::World;
use rapier2d_f64::math::{Pose, Rotation};

/// Longest travel granted at one check (m): beyond it a robot is checked again, and robots
/// farther apart than twice it plus their radii and the margin never constrain each other.
const BUDGET_CAP_M: f64 = 0.25;
/// Ticks between checks once a check found a robot near something: doubled from 1 at each
/// failed check up to this, so a robot resting against a wall costs one check per 32 ticks
/// (0.32 s at the default 10 ms tick).
const MAX_BACKOFF_TICKS: u64 = 32;

/// Rapier's integration of a contact-free dynamic body, as its staged island solver does it.
#[derive(Clone, Copy, Debug)]
pub(super) struct Integrator {
    /// Solver substeps per tick (`num_solver_iterations`, no body asks for more).
    substeps: usize,
    /// Substep length: the tick over the substeps, divided as rapier divides it.
    substep_dt_s: f64,
    /// rapier's speed caps: linear (`max_linear_velocity`) and angular (45 degrees per tick).
    max_linear_mps: f64,
    max_angular_radps: f64,
}

impl Integrator {
    /// The integrator of rapier's `params` (which hold the tick).
    pub(super) fn new(params: &rapier2d_f64::prelude::IntegrationParameters) -> Self {
        Self {
            substeps: params.num_solver_iterations,
            substep_dt_s: params.dt / params.num_solver_iterations as f64,
            max_linear_mps: params.max_linear_velocity(),
            max_angular_radps: std::f64::consts::FRAC_PI_4 * params.inv_dt(),
        }
    }
}

/// The pose rapier gives a dynamic body at `position` with centre of mass `local_com` (body
/// frame), no forces and no contacts after one tick at velocity `(linvel, angvel)`.
///
/// The steps and their order are rapier 0.36's (`staged_island_solver::worker`): the solver
/// pose is the centre of mass; each substep adds the (zero) force increment, caps the speeds,
/// turns the rotation by the linearised angle and renormalises it, and moves the centre; the
/// writeback moves back from the centre of mass. The unit tests `free_flight_matches_rapier*`
/// (robots in `uwb_arena` and on a crowded `floor`, contacts and corners included) hold it and
/// the budgets to rapier's bits. The assumptions on the body (no damping, forces, extra solver
/// iterations, CCD or fast rotation) are asserted where bodies are built.
pub(super) fn integrate(
    step: &Integrator,
    position: Pose,
    local_com: Vector,
    mut linvel: Vector,
    mut angvel: f64,
) -> Pose {
    let pose = position.prepend_translation(local_com);
    let (mut translation, mut rotation) = (pose.translation, pose.rotation);
    for _ in 0..step.substeps {
        // The external-force increment, zero without gravity or forces (kept: `-0 + 0` is `+0`).
        linvel += Vector::ZERO;
        angvel += 0.0;
        if step.max_linear_mps != f64::MAX {
            let n = linvel.length();
            if n > step.max_linear_mps {
                linvel *= step.max_linear_mps / n;
            }
        }
        if angvel.abs() > step.max_angular_radps {
            angvel = angvel.signum() * step.max_angular_radps;
        }
        let dang = angvel * step.substep_dt_s;
        let new_cos = rotation.re - dang * rotation.im;
        let new_sin = rotation.im + dang * rotation.re;
        rotation = Rotation::from_cos_sin_unchecked(new_cos, new_sin);
        rotation.normalize_mut();
        translation += linvel * step.substep_dt_s;
    }
    Pose::from_parts(translation, rotation).prepend_translation(-local_com)
}

/// The free-flight bookkeeping of one physics world (see the module docs).
pub(super) struct FreeFlight {
    /// Off: every tick goes to rapier (tests compare the two).
    pub(super) enabled: bool,
    /// Each robot's disc radius.
    radius_m: Vec<f64>,
    /// How far each robot may still travel before it could touch something (m); negative or
    /// NaN when unknown (after a rapier tick in which it could have been pushed).
    budget_m: Vec<f64>,
    /// Clearance kept beyond the discs (m): twice rapier's contact prediction distance, within
    /// which it builds speculative contacts that may act on a body before it touches.
    margin_m: f64,
    /// Physics ticks so far, and the first at which a failed check may run again.
    tick: u64,
    next_check_tick: u64,
    backoff_ticks: u64,
    /// Ticks integrated here, for the tests and the benchmarks' notes.
    pub(super) free_ticks: u64,
}

impl FreeFlight {
    pub(super) fn new(prediction_distance_m: f64) -> Self {
        Self {
            enabled: true,
            radius_m: Vec::new(),
            budget_m: Vec::new(),
            margin_m: 2.0 * prediction_distance_m,
            tick: 0,
            // The first tick goes to rapier: it computes the bodies' mass properties (the
            // centres of mass integrated about here) when it first steps them.
            next_check_tick: 2,
            backoff_ticks: 1,
            free_ticks: 0,
        }
    }

    /// A new body, unknown to rapier's mass properties until rapier steps it: the next tick
    /// goes to rapier.
    pub(super) fn add_robot(&mut self, radius_m: f64) {
        self.radius_m.push(radius_m);
        self.budget_m.push(f64::NAN);
        self.next_check_tick = self.next_check_tick.max(self.tick + 2);
    }

    /// Whether the coming tick, in which robot `i` travels `travel_m[i]`, may be integrated
    /// here: every travel fits its budget, if need be after checking every robot's budget
    /// again at `positions(i)` against `map`.
    pub(super) fn admits(&mut self, map: &World, positions: impl Fn(usize) -> [f64; 2], travel_m: &[f64]) -> bool {
        self.tick += 1;
        if !self.enabled {
            return false;
        }
        let fits = |budget: &[f64]| budget.iter().zip(travel_m).all(|(b, t)| *b >= *t);
        if fits(&self.budget_m) {
            return true;
        }
        if self.tick < self.next_check_tick {
            return false;
        }
        self.check(map, &positions);
        if fits(&self.budget_m) {
            self.backoff_ticks = 1;
            true
        } else {
            self.next_check_tick = self.tick + self.backoff_ticks;
            self.backoff_ticks = (2 * self.backoff_ticks).min(MAX_BACKOFF_TICKS);
            false
        }
    }

    /// After a tick integrated here: each robot's budget shrinks by its travel.
    pub(super) fn spend(&mut self, travel_m: &[f64]) {
        self.free_ticks += 1;
        for (b, t) in self.budget_m.iter_mut().zip(travel_m) {
            *b -= t;
        }
    }

    /// After a tick rapier stepped: a robot may have been pushed, so no budget is known until
    /// the next check (which every budget then gets at once).
    pub(super) fn forget(&mut self) {
        self.budget_m.fill(f64::NAN);
    }

    /// Every robot's budget from where the robots are: the smaller of its clearance to static
    /// geometry and half its gap to the nearest robot, less the margin, at most the cap.
    ///
    /// Half the gap each keeps any two robots apart by the margin however both move within
    /// their budgets. Robots are hashed on a grid of cells as wide as the farthest pair that
    /// can matter, so a check of N robots spread out is O(N log N) (robots piled into a few
    /// cells make it quadratic in a cell's robots).
    fn check(&mut self, map: &World, positions: &impl Fn(usize) -> [f64; 2]) {
        let n = self.radius_m.len();
        let max_radius_m = self.radius_m.iter().copied().fold(0.0, f64::max);
        let reach_m = 2.0 * BUDGET_CAP_M + self.margin_m + 2.0 * max_radius_m;
        let cell = |p: [f64; 2]| ((p[0] / reach_m).floor() as i64, (p[1] / reach_m).floor() as i64);
        let mut grid: Vec<((i64, i64), usize)> = (0..n).map(|i| (cell(positions(i)), i)).collect();
        grid.sort_unstable();
        for i in 0..n {
            let p = positions(i);
            if !(p[0].is_finite() && p[1].is_finite()) {
                // No travel fits NaN (`f64::min` would drop it).
                self.budget_m[i] = f64::NAN;
                continue;
            }
            let r = self.radius_m[i];
            let static_m = map.clearance(p) - r - self.margin_m;
            if static_m.is_nan() {
                // A radius that is not a number: never free.
                self.budget_m[i] = f64::NAN;
                continue;
            }
            let mut budget = BUDGET_CAP_M.min(static_m);
            let (cx, cy) = cell(p);
            let (xs, ys) = (cx.saturating_sub(1)..=cx.saturating_add(1), cy.saturating_sub(1)..=cy.saturating_add(1));
            for key in xs.flat_map(|x| ys.clone().map(move |y| (x, y))) {
                let from = grid.partition_point(|(k, _)| *k < key);
                for &(_, j) in grid[from..].iter().take_while(|(k, _)| *k == key) {
                    if j == i || budget < 0.0 {
                        // Itself, or already too close to something for any travel.
                        continue;
                    }
                    let q = positions(j);
                    let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                    // Only a robot nearer than this lowers the budget: most are not, and the
                    // squared test spares them the exact distance.
                    let lowers_m = 2.0 * budget + self.margin_m + r + self.radius_m[j];
                    if dx * dx + dy * dy < lowers_m * lowers_m {
                        let gap_m = dx.hypot(dy) - r - self.radius_m[j];
                        budget = budget.min(0.5 * (gap_m - self.margin_m));
                    }
                }
            }
            self.budget_m[i] = budget;
        }
    }
}
