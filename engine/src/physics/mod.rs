//! The rapier2d world: walls and obstacles as fixed colliders, robots as dynamic bodies.
//!
//! Robots are driven by commanded `(v, omega)`: every tick the body's velocity is *set* to move
//! along its heading (no lateral component: the wheels do not slip sideways), then rapier
//! integrates and resolves contacts. Walls and other robots therefore really stop a robot,
//! and the ground truth of every study is the rapier body pose.
//!
//! Without contacts the commanded motion is integrated exactly (to ~1e-9 m per tick): the linear velocity points
//! along the mid-step heading `theta + omega dt / 2` with the chord factor
//! `sinc(omega dt / 2)`, so after one tick the body lies exactly on the unicycle arc. The
//! odometry model (an exact arc per sample) and the ground truth then agree up to rounding,
//! and any estimation error comes from the modelled noise, not from integration error.
//!
//! Ticks in which no robot can touch anything skip rapier: [`free`] integrates them with
//! rapier's own arithmetic (same poses, bit for bit) and tells rapier the poses before it next
//! steps.

mod free;

use crate::sim::parallel::{for_each_chunk, for_each_chunk_zip};
use free::{FreeFlight, Integrator};
use locus_worlds::StaticShape;
use locus_worlds::{Pose, World, wrap_angle};
use rapier2d_f64::prelude::*;
use std::sync::{Arc, Mutex};

/// Robots per thread before the per-robot physics passes (the commanded velocities, the
/// headings after a step) are split: ~30-60 ns per robot, against ~10-50 us per dispatch.
const MIN_ROBOTS_PER_THREAD_PHYSICS: usize = 2048;

/// Collision groups: robots collide with everything; static geometry with robots.
const ROBOT_GROUP: Group = Group::GROUP_1;
const STATIC_GROUP: Group = Group::GROUP_2;

/// The physics state of one simulation.
pub struct Physics {
    world: PhysicsWorld,
    /// The map the static colliders came from: its clearance queries bound free flight.
    map: Arc<World>,
    dt_s: f64,
    events: ContactCollector,
    /// Threads for the per-robot passes (1 = none).
    threads: usize,
    /// Every robot's rapier pose, heading `rotation().angle()` and pose since the last step
    /// (or its insertion): bodies move only in [`Physics::step`], which refreshes them in one
    /// (parallel) pass over the bodies, so the command and the poses read them instead of
    /// each taking the arctangent again and visiting the body arena once more, serially. After
    /// a free tick rapier's bodies lag behind these (`rapier_stale`).
    truth: Vec<BodyTruth>,
    /// The robots' collision shapes by radius (bits): robots of one radius share one ball, so
    /// the per-tick AABB refresh of every collider reads one shape instead of one heap
    /// allocation per robot (the same ball, so the same numbers).
    shapes: Vec<(u64, SharedShape)>,
    /// Each robot's velocity for the next tick (linear, angular), set by the commands and
    /// handed to rapier when it steps, and the chord factor of that angular velocity (reused
    /// while it stays the same, as a figure eight's does for a whole lobe: it costs a sine).
    velocities: Vec<(Vector, f64, f64)>,
    /// Free flight: its budgets, rapier's integration replayed, whether the last tick was
    /// free, and whether rapier's bodies still hold the poses before the free ticks.
    free: FreeFlight,
    integrator: Integrator,
    /// Scratch: each robot's travel in the coming tick (m).
    travel_m: Vec<f64>,
    last_tick_free: bool,
    rapier_stale: bool,
}

/// A robot body's state as the last step left it (see [`Physics::step`]).
#[derive(Clone, Copy, Debug)]
struct BodyTruth {
    /// rapier's pose of the body.
    position: rapier2d_f64::math::Pose,
    /// The body's centre of mass in its frame, as rapier computed it.
    local_com: Vector,
    /// rapier's heading, unwrapped as `rotation().angle()` gives it.
    angle_rad: f64,
    /// The pose: the body's translation and the wrapped heading.
    pose: Pose,
}

impl BodyTruth {
    fn of(body: &RigidBody) -> Self {
        Self::at(*body.position(), body.local_center_of_mass())
    }

    fn at(position: rapier2d_f64::math::Pose, local_com: Vector) -> Self {
        let t = position.translation;
        let angle_rad = position.rotation.angle();
        Self { position, local_com, angle_rad, pose: Pose { x_m: t.x, y_m: t.y, theta_rad: wrap_angle(angle_rad) } }
    }
}

/// A contact that started during the last step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Contact {
    /// The robot index.
    pub robot: usize,
    /// The other robot, or `None` for static geometry.
    pub other_robot: Option<usize>,
}

#[derive(Default)]
struct ContactCollector {
    started: Mutex<Vec<(ColliderHandle, ColliderHandle)>>,
}

impl EventHandler for ContactCollector {
    fn handle_collision_event(
        &self,
        _bodies: &RigidBodySet,
        _colliders: &ColliderSet,
        event: CollisionEvent,
        _contact_pair: Option<&ContactPair>,
    ) {
        if let CollisionEvent::Started(a, b, _) = event {
            // A poisoned lock only means another push panicked; the data is still a Vec.
            let mut v = self.started.lock().unwrap_or_else(|e| e.into_inner());
            v.push((a, b));
        }
    }
    fn handle_contact_force_event(
        &self,
        _dt: f64,
        _bodies: &RigidBodySet,
        _colliders: &ColliderSet,
        _contact_pair: &ContactPair,
        _total_force_magnitude: f64,
    ) {
    }
    fn handle_soft_body_tear_event(&self, _soft_bodies: &SoftBodySet, _event: &SoftBodyTearEvent) {}
}

/// user_data tag of static colliders; robots carry their index.
const STATIC_TAG: u128 = u128::MAX;

fn v2(p: [f64; 2]) -> Vector {
    Vector::new(p[0], p[1])
}

impl Physics {
    /// A physics world holding the static geometry of `world`, stepping `dt_s` per tick. The
    /// same map answers free flight's clearance queries, so they measure to these colliders.
    pub fn new(world: Arc<World>, dt_s: f64) -> Self {
        let mut pw = PhysicsWorld::new();
        pw.gravity = Vector::ZERO;
        pw.integration_parameters.dt = dt_s;
        // Contacts are found afresh every tick. Recycling (rapier's default) keeps a pair's
        // contact points while the pair moved less than 5 cm since they were computed: they may
        // be that stale, and a contact's outcome then depends on which earlier ticks refreshed
        // them. Fresh contacts cost little here (a robot meets a few walls) and make a tick's
        // outcome depend on the poses alone, which free flight relies on.
        pw.integration_parameters.contact_recycling = false;
        let groups = InteractionGroups::new(STATIC_GROUP, ROBOT_GROUP, InteractionTestMode::And);
        for shape in world.static_shapes() {
            let builder = match shape {
                StaticShape::Box { center, half_extents, angle_rad } => Some(
                    ColliderBuilder::cuboid(half_extents[0], half_extents[1])
                        .position(Pose2::new(v2(center), angle_rad)),
                ),
                StaticShape::Circle { center, radius_m } => {
                    Some(ColliderBuilder::ball(radius_m).translation(v2(center)))
                }
                StaticShape::ConvexPolygon { points } => {
                    let pts: Vec<Vector> = points.iter().map(|p| v2(*p)).collect();
                    ColliderBuilder::convex_hull(&pts)
                }
            };
            // A degenerate polygon was rejected by world validation; skipping here is the
            // defensive fallback, not a silent behaviour change.
            if let Some(b) = builder {
                pw.colliders.insert(b.collision_groups(groups).friction(0.0).user_data(STATIC_TAG).build());
            }
        }
        let free = FreeFlight::new(pw.integration_parameters.prediction_distance());
        let integrator = Integrator::new(&pw.integration_parameters);
        Self {
            world: pw,
            map: world,
            dt_s,
            events: ContactCollector::default(),
            threads: 1,
            truth: Vec::new(),
            shapes: Vec::new(),
            velocities: Vec::new(),
            free,
            integrator,
            travel_m: Vec::new(),
            last_tick_free: false,
            rapier_stale: false,
        }
    }

    /// Splits the per-robot passes over `threads` (the results do not depend on it: every
    /// robot's values are computed alone, and handed to rapier in index order).
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// Adds a robot body (a disk of `radius_m` centred on the axle mid-point, so the centre of
    /// mass, and the point rapier rotates about, is the pose origin). Returns its index.
    pub fn add_robot(&mut self, pose: &Pose, radius_m: f64) -> usize {
        let index = self.truth.len();
        let body = RigidBodyBuilder::dynamic()
            .pose(Pose2::new(Vector::new(pose.x_m, pose.y_m), pose.theta_rad))
            .can_sleep(false)
            .user_data(index as u128)
            .build();
        let groups = InteractionGroups::new(ROBOT_GROUP, ROBOT_GROUP | STATIC_GROUP, InteractionTestMode::And);
        let shape = match self.shapes.iter().find(|(bits, _)| *bits == radius_m.to_bits()) {
            Some((_, shape)) => shape.clone(),
            None => {
                let shape = SharedShape::ball(radius_m);
                self.shapes.push((radius_m.to_bits(), shape.clone()));
                shape
            }
        };
        let collider = ColliderBuilder::new(shape)
            .collision_groups(groups)
            .friction(0.0)
            .restitution(0.0)
            .active_events(ActiveEvents::COLLISION_EVENTS)
            .user_data(index as u128)
            .build();
        // What free flight's replay of rapier's integration assumes of a body (free.rs).
        debug_assert!(
            body.linear_damping() == 0.0
                && body.angular_damping() == 0.0
                && body.additional_solver_iterations() == 0
                && body.soft_ccd_prediction() == 0.0
                && !body.is_ccd_enabled()
                && !body.is_fast_rotation_allowed(),
            "free flight replays an undamped body without extra iterations or CCD"
        );
        let h = self.world.bodies.insert(body);
        // Robots are the only bodies and are never removed, so the body arena holds robot i
        // at slot i and iterating it visits the robots in index order (the passes rely on it).
        assert_eq!(h.into_raw_parts().0 as usize, index, "robot bodies fill the arena in order");
        self.world.colliders.insert_with_parent(collider, h, &mut self.world.bodies);
        self.truth.push(BodyTruth::of(&self.world.bodies[h]));
        self.velocities.push((Vector::ZERO, 0.0, Self::chord_factor(0.0, self.dt_s)));
        self.free.add_robot(radius_m);
        index
    }

    /// The physics tick in seconds.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The current pose of robot `i` (ground truth).
    pub fn pose(&self, i: usize) -> Pose {
        self.truth[i].pose
    }

    /// `sinc(omega dt / 2)`: chord length / arc length of the exact unicycle arc.
    fn chord_factor(omega_radps: f64, dt_s: f64) -> f64 {
        let half = 0.5 * omega_radps * dt_s;
        if half.abs() < 1e-6 { 1.0 - half * half / 6.0 } else { half.sin() / half }
    }

    /// The linear velocity that moves a body at rapier heading `theta_rad` along the exact
    /// unicycle arc of `(v, omega)` in one tick of `dt_s`: along the mid-tick heading, scaled
    /// by the chord factor `chord` ([`Physics::chord_factor`]).
    fn arc_velocity_with(theta_rad: f64, v_mps: f64, omega_radps: f64, dt_s: f64, chord: f64) -> Vector {
        let half = 0.5 * omega_radps * dt_s;
        let heading = theta_rad + half;
        let speed = v_mps * chord;
        Vector::new(speed * heading.cos(), speed * heading.sin())
    }

    /// Sets every robot's velocity from its command, `command(i)` giving robot `i`'s
    /// `(v, omega)`, computed in parallel (a robot's depend on nothing else). A velocity holds
    /// until the next command, and every tick starts from it: what a contact left of a body's
    /// velocity does not carry over.
    pub fn command_all(&mut self, command: impl Fn(usize) -> (f64, f64) + Sync) {
        let (truth, dt_s) = (&self.truth, self.dt_s);
        let pass = |velocities: &mut [(Vector, f64, f64)], offset: usize| {
            for (k, out) in velocities.iter_mut().enumerate() {
                let i = offset + k;
                let (v_mps, omega_radps) = command(i);
                // The same bits in, the same chord factor out.
                let chord = if omega_radps.to_bits() == out.1.to_bits() {
                    out.2
                } else {
                    Self::chord_factor(omega_radps, dt_s)
                };
                let linvel = Self::arc_velocity_with(truth[i].angle_rad, v_mps, omega_radps, dt_s, chord);
                *out = (linvel, omega_radps, chord);
            }
            None::<()>
        };
        for_each_chunk(&mut self.velocities, self.threads, MIN_ROBOTS_PER_THREAD_PHYSICS, pass);
    }

    /// Advances one tick; returns the contacts that started during it.
    pub fn step(&mut self) -> Vec<Contact> {
        self.step_bodies();
        self.finish_step()
    }

    /// The rapier half of [`Physics::step`]: the bodies move (one thread; what may run beside
    /// it, see [`crate::sim::parallel::alongside`]). In a tick where no robot can touch
    /// anything they move by free flight instead, as rapier would move them.
    pub(crate) fn step_bodies(&mut self) {
        let dt_s = self.dt_s;
        self.travel_m.clear();
        // The disc's centre is the pose origin: it moves with the centre of mass plus the
        // centre of mass's turn about it (zero for the centred ball every robot is).
        self.travel_m.extend(
            self.velocities
                .iter()
                .zip(&self.truth)
                .map(|(v, t)| (v.0.length() + t.local_com.length() * v.1.abs()) * dt_s),
        );
        let truth = &self.truth;
        let position = |i: usize| [truth[i].pose.x_m, truth[i].pose.y_m];
        self.last_tick_free = self.free.admits(&self.map, position, &self.travel_m);
        if self.last_tick_free {
            for (t, &(linvel, angvel, _)) in self.truth.iter_mut().zip(&self.velocities) {
                let next = free::integrate(&self.integrator, t.position, t.local_com, linvel, angvel);
                *t = BodyTruth::at(next, t.local_com);
            }
            self.free.spend(&self.travel_m);
            self.rapier_stale = true;
        } else {
            // One walk of the arena (robot order, see `add_robot`) puts every body in
            // rapier's modified set in index order, as indexing them one by one would.
            let stale = std::mem::take(&mut self.rapier_stale);
            for ((_, body), (t, &(linvel, angvel, _))) in
                self.world.bodies.iter_mut().zip(self.truth.iter().zip(&self.velocities))
            {
                if stale {
                    body.set_position(t.position, true);
                }
                body.set_linvel(linvel, true);
                body.set_angvel(angvel, true);
            }
            self.world.step_with_events(&(), &self.events);
            self.free.forget();
        }
    }

    /// The rest of [`Physics::step`] after [`Physics::step_bodies`]: the headings and poses
    /// read back (split over the threads), and the contacts that started.
    pub(crate) fn finish_step(&mut self) -> Vec<Contact> {
        if self.last_tick_free {
            // Free flight moved the truth itself, and nothing touched.
            return Vec::new();
        }
        // One walk of the arena (robot order, see `add_robot`), the heading and pose in parallel.
        let mut bodies: Vec<&RigidBody> = self.world.bodies.iter().map(|(_, b)| b).collect();
        debug_assert_eq!(bodies.len(), self.truth.len());
        let pass = |chunk: &mut [&RigidBody], truth: &mut [BodyTruth], _offset: usize| {
            for (body, out) in chunk.iter().zip(truth) {
                *out = BodyTruth::of(body);
            }
            None::<()>
        };
        for_each_chunk_zip(&mut bodies, &mut self.truth, self.threads, MIN_ROBOTS_PER_THREAD_PHYSICS, pass);
        let mut started = self.events.started.lock().unwrap_or_else(|e| e.into_inner());
        let mut out = Vec::with_capacity(started.len());
        for (a, b) in started.drain(..) {
            let ua = self.world.colliders.get(a).map(|c| c.user_data);
            let ub = self.world.colliders.get(b).map(|c| c.user_data);
            let tag = |u: u128| if u == STATIC_TAG { None } else { Some(u as usize) };
            match (ua.and_then(tag), ub.and_then(tag)) {
                (Some(ra), Some(rb)) => {
                    out.push(Contact { robot: ra, other_robot: Some(rb) });
                    out.push(Contact { robot: rb, other_robot: Some(ra) });
                }
                (Some(r), None) | (None, Some(r)) => out.push(Contact { robot: r, other_robot: None }),
                (None, None) => {}
            }
        }
        out.sort_by_key(|c| (c.robot, c.other_robot));
        out
    }

    /// Ticks so far that free flight integrated instead of rapier.
    pub fn free_ticks(&self) -> u64 {
        self.free.free_ticks
    }

    /// Turns free flight off (or on again): every tick then goes to rapier. For tests and
    /// benchmarks comparing the two; the poses are the same either way.
    pub fn set_free_flight(&mut self, enabled: bool) {
        self.free.enabled = enabled;
    }

    /// Writes every robot's pose into `out` (reusing its allocation); returns false when a
    /// pose is not finite or rapier quarantined a body for being non-finite.
    pub fn poses_into(&self, out: &mut Vec<Pose>) -> bool {
        out.clear();
        out.extend(self.truth.iter().map(|t| t.pose));
        out.iter().all(Pose::is_finite) && self.world.quarantine().is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What a tick leaves of every robot: rapier's pose bits (translation, rotation re and im).
    type Bits = Vec<[u64; 4]>;

    /// `ticks` 10 ms ticks of robots starting at `starts` (radius 0.2 m) in the built-in
    /// `world`, commanded by `command(robot, time)`: every tick's pose bits and contacts, and the
    /// free ticks.
    fn drive(
        world: &str,
        starts: &[Pose],
        ticks: usize,
        free_flight: bool,
        command: impl Fn(usize, f64) -> (f64, f64) + Sync,
    ) -> (Vec<Bits>, Vec<Vec<Contact>>, u64) {
        let world = Arc::new(World::builtin(world).expect("a built-in world"));
        let mut physics = Physics::new(world, 0.01);
        physics.set_free_flight(free_flight);
        for start in starts {
            physics.add_robot(start, 0.2);
        }
        let (mut bits, mut contacts) = (Vec::new(), Vec::new());
        for tick in 0..ticks {
            let t_s = tick as f64 * 0.01;
            physics.command_all(|i| command(i, t_s));
            contacts.push(physics.step());
            let mut out = Vec::new();
            assert!(physics.poses_into(&mut out), "finite poses at tick {tick}");
            bits.push(
                physics
                    .truth
                    .iter()
                    .map(|t| {
                        let (p, r) = (t.position.translation, t.position.rotation);
                        [p.x.to_bits(), p.y.to_bits(), r.re.to_bits(), r.im.to_bits()]
                    })
                    .collect(),
            );
        }
        (bits, contacts, physics.free_ticks())
    }

    /// Runs `drive` with and without free flight and asserts the same bits and contacts every
    /// tick, `free` free ticks within the range, and at least `touches` contacts.
    fn same_with_and_without(
        world: &str,
        starts: &[Pose],
        ticks: usize,
        free: std::ops::Range<u64>,
        touches: usize,
        command: impl Fn(usize, f64) -> (f64, f64) + Sync,
    ) {
        let (with, with_contacts, free_ticks) = drive(world, starts, ticks, true, &command);
        let (without, without_contacts, none) = drive(world, starts, ticks, false, &command);
        assert_eq!(none, 0, "free flight off: every tick is rapier's");
        assert!(free.contains(&free_ticks), "both kinds of tick are exercised: {free_ticks} free of {ticks}");
        let n: usize = without_contacts.iter().map(Vec::len).sum();
        assert!(n >= touches, "robots bump into walls and each other: {n} contacts");
        assert_eq!(with_contacts, without_contacts);
        for (tick, (a, b)) in with.iter().zip(&without).enumerate() {
            for (i, (p, q)) in a.iter().zip(b).enumerate() {
                assert_eq!(p, q, "robot {i} at tick {tick}");
            }
        }
    }

    /// Six robots weaving through `uwb_arena` for 30 s: one at 3 m/s, one spinning in place at
    /// 100 rad/s (beyond rapier's 45-degrees-per-tick cap), four at 0.4 m/s, so they pass each
    /// other and the walls, bump into both, and ticks alternate between free flight and rapier
    /// (about 1 800 free).
    #[test]
    fn free_flight_matches_rapier() {
        let starts: Vec<Pose> = (0..6)
            .map(|i| Pose::new(-6.0 + 3.0 * (i % 3) as f64, -2.0 + 4.0 * (i / 3) as f64, 0.5 * i as f64))
            .collect();
        same_with_and_without("uwb_arena", &starts, 3000, 300..2700, 6, |i, t_s| match i {
            5 => (0.0, 100.0),
            _ => (if i == 0 { 3.0 } else { 0.4 }, 1.5 * (0.7 * t_s + i as f64).sin()),
        });
    }

    /// Twenty robots roaming the office `floor` (rooms, doors, corners) for 60 s at 0.3 to
    /// 1.5 m/s: contact pairs appear and vanish during free stretches, robots hit corners (two
    /// walls in one tick) and each other (about 85 contacts, 2 100 free ticks of 6 000), and
    /// rapier must still come out the same.
    #[test]
    fn free_flight_matches_rapier_on_a_crowded_floor() {
        let world = World::builtin("floor").expect("floor is built in");
        let b = *world.bounds();
        let mut starts: Vec<Pose> = Vec::new();
        let mut y = b.min[1] + 0.5;
        while y < b.max[1] && starts.len() < 20 {
            let mut x = b.min[0] + 0.5;
            while x < b.max[0] && starts.len() < 20 {
                if world.clearance([x, y]) > 0.5 {
                    starts.push(Pose::new(x, y, 0.3 * starts.len() as f64));
                }
                x += 1.7;
            }
            y += 1.3;
        }
        assert_eq!(starts.len(), 20, "free starts on the floor");
        same_with_and_without("floor", &starts, 6000, 500..5500, 40, |i, t_s| {
            (0.3 + 0.06 * i as f64, 1.2 * (0.5 * t_s + 0.7 * i as f64).sin() + 0.3 * (1.9 * t_s).cos())
        });
    }
}
