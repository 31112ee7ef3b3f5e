//! locus-worlds: 2D maps (walls, obstacles, anchors, rooms), geometry queries over them,
//! built-in worlds and recorded path datasets.
//!
//! - [`WorldMap`] is the RON schema of a map file; [`World`] is a validated map with a parry2d
//!   BVH answering clearance, free-space, ray-cast, line-of-sight and crossing queries.
//! - [`World::builtin`] loads the maps shipped in `worlds/maps/` ([`builtin_names`]).
//! - [`paths`] holds timed paths; [`ewap`] loads the ETH pedestrian dataset into them;
//!   [`pathgen`] generates synthetic path sets (planner, straight corridor, social force).
//! - [`candidates`] builds candidate landmark lattices over the free floor.
//! - [`rosmap`] loads ROS map_server occupancy maps (YAML + PGM/PNG) as maps, and draws
//!   worlds back as such maps.
//! - [`sight`] caches line-of-sight answers for a moving origin, exactly.
//!
//! Coordinates are metres in the world frame W (x right, y up); points are `[x, y]`.
#![warn(missing_docs)]

pub mod candidates;
pub mod error;
pub mod ewap;
pub mod geometry;
pub mod map;
pub mod pathgen;
pub mod paths;
mod polygon;
pub mod rosmap;
pub mod sight;
pub mod world;

pub use error::WorldError;
pub use geometry::{Pose, wrap_angle};
pub use map::{Anchor, Bounds, Obstacle, Room, Wall, WorldMap};
pub use paths::{PathSample, RecordedPath, train_test_split};
pub use world::{
    BOUNDARY_TOLERANCE_M, CIRCLE_OUTLINE_VERTICES, LINEAR_SCAN_MAX_PIECES, RayHit, SolidId, StaticShape, World,
    builtin_names,
};
