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

use crate::sim::parallel::for_each_chunk_zip;
use locus_worlds::StaticShape;
use locus_worlds::{Pose, World, wrap_angle};
use rapier2d_f64::prelude::*;
use std::sync::Mutex;

/// Robots per thread before the per-robot physics passes (the commanded velocities, the
/// headings after a step) are split: ~30-60 ns per robot, against ~10-50 us per dispatch.
const MIN_ROBOTS_PER_THREAD_PHYSICS: usize = 2048;

/// Collision groups: robots collide with everything; static geometry with robots.
const ROBOT_GROUP: Group = Group::GROUP_1;
const STATIC_GROUP: Group = Group::GROUP_2;

/// The physics state of one simulation.
pub struct Physics {
    world: PhysicsWorld,
    robots: Vec<RigidBodyHandle>,
    robot_colliders: Vec<ColliderHandle>,
    dt_s: f64,
    events: ContactCollector,
    /// Threads for the per-robot passes (1 = none).
    threads: usize,
    /// Every robot's rapier heading, `rotation().angle()`, and its pose since the last step
    /// (or its insertion): bodies move only in [`Physics::step`], which refreshes both in one
    /// (parallel) pass over the bodies, so the command and the poses read them instead of
    /// each taking the arctangent again and visiting the body arena once more, serially.
    truth: Vec<BodyTruth>,
    /// The robots' collision shapes by radius (bits): robots of one radius share one ball, so
    /// the per-tick AABB refresh of every collider reads one shape instead of one heap
    /// allocation per robot (the same ball, so the same numbers).
    shapes: Vec<(u64, SharedShape)>,
    /// Scratch of [`Physics::command_all`]: each robot's velocity (linear, angular) and the
    /// chord factor of that angular velocity (reused while it stays the same, as a figure
    /// eight's does for a whole lobe: it costs a sine).
    velocities: Vec<(Vector, f64, f64)>,
}

/// A robot body's state as the last step left it (see [`Physics::step`]).
#[derive(Clone, Copy, Debug)]
struct BodyTruth {
    /// rapier's heading, unwrapped as `rotation().angle()` gives it.
    angle_rad: f64,
    /// The pose: the body's translation and the wrapped heading.
    pose: Pose,
}

impl BodyTruth {
    fn of(body: &RigidBody) -> Self {
        let t = body.translation();
        let angle_rad = body.rotation().angle();
        Self { angle_rad, pose: Pose { x_m: t.x, y_m: t.y, theta_rad: wrap_angle(angle_rad) } }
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
    /// A physics world holding the static geometry of `world`, stepping `dt_s` per tick.
    pub fn new(world: &World, dt_s: f64) -> Self {
        let mut pw = PhysicsWorld::new();
        pw.gravity = Vector::ZERO;
        pw.integration_parameters.dt = dt_s;
        // Contacts are found afresh every tick. Recycling (rapier's default) keeps a pair's
        // contact points while the pair moved less than 5 cm since they were computed: they may
        // be that stale, and a contact's outcome then depends on which earlier ticks refreshed
        // them. Fresh contacts cost little here (a robot meets a few walls) and make a tick's
        // outcome depend on the poses alone.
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
        Self {
            world: pw,
            robots: Vec::new(),
            robot_colliders: Vec::new(),
            dt_s,
            events: ContactCollector::default(),
            threads: 1,
            truth: Vec::new(),
            shapes: Vec::new(),
            velocities: Vec::new(),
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
        let index = self.robots.len();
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
        let h = self.world.bodies.insert(body);
        // Robots are the only bodies and are never removed, so the body arena holds robot i
        // at slot i and iterating it visits the robots in index order (the passes rely on it).
        assert_eq!(h.into_raw_parts().0 as usize, index, "robot bodies fill the arena in order");
        let c = self.world.colliders.insert_with_parent(collider, h, &mut self.world.bodies);
        self.robots.push(h);
        self.robot_colliders.push(c);
        self.truth.push(BodyTruth::of(&self.world.bodies[h]));
        self.velocities.push((Vector::ZERO, 0.0, Self::chord_factor(0.0, self.dt_s)));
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

    /// The linear velocity that moves a body at rapier heading `theta_rad` along the exact
    /// unicycle arc of `(v, omega)` in one tick of `dt_s`: along the mid-tick heading, scaled
    /// by the chord factor `sinc(omega dt / 2)`.
    fn arc_velocity(theta_rad: f64, v_mps: f64, omega_radps: f64, dt_s: f64) -> Vector {
        Self::arc_velocity_with(theta_rad, v_mps, omega_radps, dt_s, Self::chord_factor(omega_radps, dt_s))
    }

    /// `sinc(omega dt / 2)`: chord length / arc length of the exact unicycle arc.
    fn chord_factor(omega_radps: f64, dt_s: f64) -> f64 {
        let half = 0.5 * omega_radps * dt_s;
        if half.abs() < 1e-6 { 1.0 - half * half / 6.0 } else { half.sin() / half }
    }

    /// [`Physics::arc_velocity`] with its chord factor given.
    fn arc_velocity_with(theta_rad: f64, v_mps: f64, omega_radps: f64, dt_s: f64, chord: f64) -> Vector {
        let half = 0.5 * omega_radps * dt_s;
        let heading = theta_rad + half;
        let speed = v_mps * chord;
        Vector::new(speed * heading.cos(), speed * heading.sin())
    }

    /// Sets robot `i`'s velocity for the next tick from its command.
    pub fn command(&mut self, i: usize, v_mps: f64, omega_radps: f64) {
        let linvel = Self::arc_velocity(self.truth[i].angle_rad, v_mps, omega_radps, self.dt_s);
        let b = &mut self.world.bodies[self.robots[i]];
        b.set_linvel(linvel, true);
        b.set_angvel(omega_radps, true);
    }

    /// [`Physics::command`] for every robot, `command(i)` giving robot `i`'s `(v, omega)`:
    /// the velocities computed and set in parallel.
    ///
    /// The bodies are taken from one walk of the arena (in robot order, see
    /// [`Physics::add_robot`]), which puts every body in rapier's modified set in index order
    /// exactly as indexing them one by one did; each body is then set by whichever thread has
    /// its chunk, and a body's values depend on nothing else.
    pub fn command_all(&mut self, command: impl Fn(usize) -> (f64, f64) + Sync) {
        let (truth, dt_s) = (&self.truth, self.dt_s);
        let mut bodies: Vec<&mut RigidBody> = self.world.bodies.iter_mut().map(|(_, b)| b).collect();
        debug_assert_eq!(bodies.len(), self.velocities.len());
        let pass = |chunk: &mut [&mut RigidBody], velocities: &mut [(Vector, f64, f64)], offset: usize| {
            for (k, (body, out)) in chunk.iter_mut().zip(velocities).enumerate() {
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
                body.set_linvel(linvel, true);
                body.set_angvel(omega_radps, true);
            }
            None::<()>
        };
        for_each_chunk_zip(&mut bodies, &mut self.velocities, self.threads, MIN_ROBOTS_PER_THREAD_PHYSICS, pass);
    }

    /// Advances one tick; returns the contacts that started during it.
    pub fn step(&mut self) -> Vec<Contact> {
        self.step_bodies();
        self.finish_step()
    }

    /// The rapier half of [`Physics::step`]: the bodies move (one thread; what may run beside
    /// it, see [`crate::sim::parallel::alongside`]).
    pub(crate) fn step_bodies(&mut self) {
        self.world.step_with_events(&(), &self.events);
    }

    /// The rest of [`Physics::step`] after [`Physics::step_bodies`]: the headings and poses
    /// read back (split over the threads), and the contacts that started.
    pub(crate) fn finish_step(&mut self) -> Vec<Contact> {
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

    /// Writes every robot's pose into `out` (reusing its allocation); returns false when a
    /// pose is not finite or rapier quarantined a body for being non-finite.
    pub fn poses_into(&self, out: &mut Vec<Pose>) -> bool {
        out.clear();
        out.extend(self.truth.iter().map(|t| t.pose));
        out.iter().all(Pose::is_finite) && self.world.quarantine().is_empty()
    }
}
