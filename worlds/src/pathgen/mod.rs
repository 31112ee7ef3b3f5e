//! Synthetic path sets for the placement study (thesis ch. 4): the expected paths `T` along
//! which landmark clauses are generated.
//!
//! - [`planner_paths`]: a robot planner on an office floor, start and goal in two different
//!   rooms (thesis 4.4.1 and 4.6.3, "Realistic Environment": 800 and 1000 paths on the DISI
//!   floor; here the built-in `floor`).
//! - [`corridor_straight_paths`]: straight paths along a corridor, half in each direction,
//!   uniformly spaced across it (thesis 4.6.3: 100 paths in a 4 x 70 m corridor, the built-in
//!   `corridor`).
//! - [`social_force_paths`]: pedestrians crossing a corridor from both ends at once, moved by
//!   the social force model (thesis 4.4: 800 + 200 human-like corridor paths).
//!
//! Every generator returns [`RecordedPath`]s sampled every `dt_s` (the FriWalk period is
//! 0.2 s) at times `k * dt_s`, so they are interchangeable with recorded datasets
//! ([`crate::ewap`]). A [`RecordedPath`] holds positions only; [`sample_poses`] adds the
//! heading along the direction of motion. Every generator is deterministic: the same
//! arguments give bit-identical paths on every platform (ChaCha8 streams, value-stable, turned
//! into floats here rather than through `rand`'s distributions, whose algorithms may change).

mod corridor;
pub(crate) mod grid;
mod planner;
mod profile;
mod social_force;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::geometry::Pose;
use crate::paths::RecordedPath;
use crate::world::World;

pub use corridor::corridor_straight_paths;
pub use planner::{PathPlanner, PlannerConfig, planner_paths, planner_paths_range, planner_paths_with};
pub use social_force::{SIMULATION_STEP_S, SocialForceParams, social_force_paths, social_force_paths_with};

/// Everything that can go wrong while generating a path set. Messages name the parameter or
/// the world and say what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathGenError {
    /// A parameter is out of range.
    #[error("{name}: {message}")]
    InvalidParameter {
        /// The parameter, e.g. `dt_s` or `config.robot_radius_m`.
        name: String,
        /// What is wrong and what was expected.
        message: String,
    },
    /// The planner needs start and goal rooms.
    #[error("world '{world}' has fewer than two rooms ({rooms} found); planner paths start and end in different rooms")]
    TooFewRooms {
        /// The world's name.
        world: String,
        /// How many rooms it has.
        rooms: usize,
    },
    /// The occupancy grid would be too large for the world's bounds.
    #[error(
        "world '{world}' needs a {nx} x {ny} grid at {cell_m} m cells, more than the {max_cells} cells allowed; \
         use a larger cell_m"
    )]
    GridTooLarge {
        /// The world's name.
        world: String,
        /// Cells along x.
        nx: usize,
        /// Cells along y.
        ny: usize,
        /// The requested cell size in metres.
        cell_m: f64,
        /// The limit.
        max_cells: usize,
    },
    /// No path could be planned within the attempt budget.
    #[error("world '{world}': could not plan path {path_index} in {attempts} attempts (last failure: {reason})")]
    PlanningFailed {
        /// The world's name.
        world: String,
        /// Index of the path in the requested set.
        path_index: usize,
        /// How many start/goal pairs were tried.
        attempts: usize,
        /// Why the last attempt failed.
        reason: String,
    },
    /// A corridor does not fit the world's free space.
    #[error("world '{world}': corridor {message}")]
    BadCorridor {
        /// The world's name.
        world: String,
        /// What is wrong.
        message: String,
    },
}

pub(crate) fn invalid(name: &str, message: impl Into<String>) -> PathGenError {
    PathGenError::InvalidParameter { name: name.to_string(), message: message.into() }
}

/// `Ok` when `value` is finite and > 0.
pub(crate) fn check_positive(name: &str, value: f64) -> Result<(), PathGenError> {
    if value.is_finite() && value > 0.0 { Ok(()) } else { Err(invalid(name, format!("must be > 0, got {value}"))) }
}

/// `Ok` when `value` is finite and >= 0.
pub(crate) fn check_non_negative(name: &str, value: f64) -> Result<(), PathGenError> {
    if value.is_finite() && value >= 0.0 { Ok(()) } else { Err(invalid(name, format!("must be >= 0, got {value}"))) }
}

/// An axis-aligned straight corridor: free interior `x in [origin.x, origin.x + length_m]`,
/// `y in [origin.y, origin.y + width_m]`; its axis is x.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CorridorSpec {
    /// Lower-left corner of the free interior, metres.
    pub origin: [f64; 2],
    /// Extent along the axis (x), metres.
    pub length_m: f64,
    /// Extent across (y), metres.
    pub width_m: f64,
}

impl CorridorSpec {
    /// The corridor spanned by the bounding box of the room called `name` (for the built-in
    /// `corridor`, the 70 x 4 m interior). The longer side must be along x.
    pub fn from_room(world: &World, name: &str) -> Result<CorridorSpec, PathGenError> {
        let room = world.room(name).ok_or_else(|| PathGenError::BadCorridor {
            world: world.name().to_string(),
            message: format!("room `{name}` does not exist"),
        })?;
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &room.polygon {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let spec = CorridorSpec { origin: lo, length_m: hi[0] - lo[0], width_m: hi[1] - lo[1] };
        if spec.length_m < spec.width_m {
            return Err(PathGenError::BadCorridor {
                world: world.name().to_string(),
                message: format!(
                    "room `{name}` is {} m along x and {} m along y; corridors run along x",
                    spec.length_m, spec.width_m
                ),
            });
        }
        Ok(spec)
    }

    pub(crate) fn check(&self) -> Result<(), PathGenError> {
        if !(self.origin[0].is_finite() && self.origin[1].is_finite()) {
            return Err(invalid("corridor.origin", format!("must be finite, got {:?}", self.origin)));
        }
        check_positive("corridor.length_m", self.length_m)?;
        check_positive("corridor.width_m", self.width_m)
    }
}

/// The pose of every sample of `path`, heading along the direction of motion: the central
/// difference `p[k+1] - p[k-1]` (one-sided at the ends), which for samples every 0.2 s is the
/// velocity direction averaged over 0.4 s. Where the path does not move (a pause, a repeated
/// sample) the heading of the previous sample is kept; a path that never moves faces +x.
pub fn sample_poses(path: &RecordedPath) -> Vec<Pose> {
    let s = &path.samples;
    let n = s.len();
    let mut headings: Vec<Option<f64>> = (0..n)
        .map(|k| {
            let a = s[k.saturating_sub(1)];
            let b = s[(k + 1).min(n - 1)];
            let (dx, dy) = (b.x_m - a.x_m, b.y_m - a.y_m);
            // Below 1 um the direction is rounding noise.
            (dx.hypot(dy) > 1e-6).then(|| dy.atan2(dx))
        })
        .collect();
    // Fill pauses: forwards from the last known heading, and the leading part from the first.
    let first = headings.iter().flatten().next().copied().unwrap_or(0.0);
    let mut last = first;
    for h in headings.iter_mut() {
        match h {
            Some(v) => last = *v,
            None => *h = Some(last),
        }
    }
    s.iter().zip(headings).map(|(p, h)| Pose::new(p.x_m, p.y_m, h.unwrap_or(first))).collect()
}

/// The random stream of item `index` of a set generated with `seed`: item `k` does not depend
/// on how many items are generated.
pub(crate) fn stream(seed: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    rng
}

/// Uniform in [0, 1) from the top 53 bits of one draw.
pub(crate) fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Uniform in [lo, hi).
pub(crate) fn uniform_in(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * uniform(rng)
}

/// Standard normal by Box-Muller (one of the pair; simple and value-stable).
pub(crate) fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - uniform(rng); // (0, 1]: ln is finite
    let u2 = uniform(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Exponential with the given mean.
pub(crate) fn exponential(rng: &mut ChaCha8Rng, mean: f64) -> f64 {
    -mean * (1.0 - uniform(rng)).ln()
}

/// Index in `0..n` (n > 0) by multiply-shift; bias below n / 2^64.
pub(crate) fn index_below(rng: &mut ChaCha8Rng, n: usize) -> usize {
    ((u128::from(rng.next_u64()) * n as u128) >> 64) as usize
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paths::PathSample;

    fn path(pts: &[(f64, f64)]) -> RecordedPath {
        RecordedPath {
            id: 0,
            samples: pts.iter().enumerate().map(|(k, &(x_m, y_m))| PathSample { t_s: k as f64, x_m, y_m }).collect(),
        }
    }

    #[test]
    fn poses_follow_motion_and_hold_through_pauses() {
        let p = path(&[(0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (1.0, 0.0), (1.0, 1.0)]);
        let h: Vec<f64> = sample_poses(&p).iter().map(|q| q.theta_rad).collect();
        assert_eq!(h[0], 0.0);
        assert_eq!(h[1], 0.0, "central difference (1,0)-(0,0)");
        assert_eq!(h[2], 0.0, "paused: keeps the previous heading");
        assert!((h[3] - std::f64::consts::FRAC_PI_2).abs() < 1e-15, "(1,1)-(1,0)");
        assert!((h[4] - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        let still = path(&[(2.0, 2.0), (2.0, 2.0)]);
        assert!(sample_poses(&still).iter().all(|q| q.theta_rad == 0.0));
        assert!(sample_poses(&path(&[])).is_empty());
    }

    #[test]
    fn random_helpers_are_in_range_and_stream_independent() {
        let mut rng = stream(1, 0);
        for _ in 0..1000 {
            let u = uniform(&mut rng);
            assert!((0.0..1.0).contains(&u));
            assert!(index_below(&mut rng, 3) < 3);
            assert!(exponential(&mut rng, 2.0) >= 0.0);
        }
        // 20_000 normals: the sample mean is within 4 standard errors (4 / sqrt(20000) = 0.028)
        // of 0, the variance within 0.05 of 1 (its standard error is sqrt(2 / 20000) = 0.01).
        let xs: Vec<f64> = (0..20_000).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(mean.abs() < 0.028, "{mean}");
        assert!((var - 1.0).abs() < 0.05, "{var}");
        let a: Vec<u64> = (0..4).map(|_| stream(1, 0).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]), "same stream, same draws");
        assert_ne!(stream(1, 0).next_u64(), stream(1, 1).next_u64());
        assert_ne!(stream(1, 0).next_u64(), stream(2, 0).next_u64());
    }
}
