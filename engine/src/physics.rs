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

use crate::sim::parallel::for_each_chunk;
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
    /// Every robot's rapier heading, `rotation().angle()`, since the last step (or its
    /// insertion): bodies move only in [`Physics::step`], which refreshes it, so the command
    /// and the pose read it instead of each taking the arctangent again.
    angles_rad: Vec<f64>,
    /// Scratch of [`Physics::command_all`]: each robot's velocity (linear, angular) and the
    /// chord factor of that angular velocity (reused while it stays the same, as a figure
    /// eight's does for a whole lobe: it costs a sine).
    velocities: Vec<(Vector, f64, f64)>,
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
            angles_rad: Vec::new(),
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
        let collider = ColliderBuilder::ball(radius_m)
            .collision_groups(groups)
            .friction(0.0)
            .restitution(0.0)
            .active_events(ActiveEvents::COLLISION_EVENTS)
            .user_data(index as u128)
            .build();
        let h = self.world.bodies.insert(body);
        let c = self.world.colliders.insert_with_parent(collider, h, &mut self.world.bodies);
        self.robots.push(h);
        self.robot_colliders.push(c);
        self.angles_rad.push(self.world.bodies[h].rotation().angle());
        self.velocities.push((Vector::ZERO, 0.0, Self::chord_factor(0.0, self.dt_s)));
        index
    }

    /// The physics tick in seconds.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The current pose of robot `i` (ground truth).
    pub fn pose(&self, i: usize) -> Pose {
        let t = self.world.bodies[self.robots[i]].translation();
        Pose { x_m: t.x, y_m: t.y, theta_rad: wrap_angle(self.angles_rad[i]) }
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
        let linvel = Self::arc_velocity(self.angles_rad[i], v_mps, omega_radps, self.dt_s);
        let b = &mut self.world.bodies[self.robots[i]];
        b.set_linvel(linvel, true);
        b.set_angvel(omega_radps, true);
    }

    /// [`Physics::command`] for every robot, `command(i)` giving robot `i`'s `(v, omega)`:
    /// the velocities computed in parallel, then handed to rapier in index order.
    pub fn command_all(&mut self, command: impl Fn(usize) -> (f64, f64) + Sync) {
        let (angles, dt_s) = (&self.angles_rad, self.dt_s);
        for_each_chunk(&mut self.velocities, self.threads, MIN_ROBOTS_PER_THREAD_PHYSICS, |chunk, offset| {
            for (k, out) in chunk.iter_mut().enumerate() {
                let i = offset + k;
                let (v_mps, omega_radps) = command(i);
                // The same bits in, the same chord factor out.
                let chord = if omega_radps.to_bits() == out.1.to_bits() {
                    out.2
                } else {
                    Self::chord_factor(omega_radps, dt_s)
                };
                *out = (Self::arc_velocity_with(angles[i], v_mps, omega_radps, dt_s, chord), omega_radps, chord);
            }
            None::<()>
        });
        for (&h, &(linvel, omega_radps, _)) in self.robots.iter().zip(&self.velocities) {
            let b = &mut self.world.bodies[h];
            b.set_linvel(linvel, true);
            b.set_angvel(omega_radps, true);
        }
    }

    /// Advances one tick; returns the contacts that started during it.
    pub fn step(&mut self) -> Vec<Contact> {
        self.world.step_with_events(&(), &self.events);
        let (bodies, robots) = (&self.world.bodies, &self.robots);
        for_each_chunk(&mut self.angles_rad, self.threads, MIN_ROBOTS_PER_THREAD_PHYSICS, |chunk, offset| {
            for (k, angle) in chunk.iter_mut().enumerate() {
                *angle = bodies[robots[offset + k]].rotation().angle();
            }
            None::<()>
        });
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
        out.extend((0..self.robots.len()).map(|i| self.pose(i)));
        out.iter().all(Pose::is_finite) && self.world.quarantine().is_empty()
    }
}
