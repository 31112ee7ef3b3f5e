//! Candidate landmark positions `L_f` (thesis 4.2, Problem 1): a finite set such that every
//! reachable pose sees at least one candidate in its sensor detection area (SDA).
//!
//! [`lattice`] is a square lattice over the free floor; [`spacing_for_sda`] gives the spacing
//! that guarantees the covering property from the radius of a disc inscribed in the SDA. The
//! SDA itself (a circular sector for the ArUco camera) belongs to the sensors; this module only
//! takes its inscribed radius.
//!
//! The thesis computes `L_f` with the closed-form optimal covering of its ref. \[91\], which
//! needs fewer points than a lattice; the lattice is the simple, provably sufficient
//! alternative (and the clause generation only keeps candidates actually seen from a path).

use crate::pathgen::grid::ClearanceGrid;
use crate::polygon;
use crate::world::World;

/// Cell size of the reachability flood fill, metres: gaps narrower than this are closed.
pub const REACHABILITY_CELL_M: f64 = 0.1;

/// Upper bound on the number of lattice nodes considered (free or not).
pub const MAX_LATTICE_NODES: usize = 5_000_000;

/// Invalid arguments of [`lattice`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CandidateError {
    /// A parameter is out of range.
    #[error("{name}: {message}")]
    InvalidParameter {
        /// The parameter, e.g. `spacing_m` or `forbidden[2]`.
        name: String,
        /// What is wrong and what was expected.
        message: String,
    },
}

fn invalid(name: impl Into<String>, message: impl Into<String>) -> CandidateError {
    CandidateError::InvalidParameter { name: name.into(), message: message.into() }
}

/// The largest square-lattice spacing for which every disc of radius `inscribed_radius_m`
/// contains a lattice point: `inscribed_radius_m * sqrt(2)`.
///
/// **Proof.** In a square lattice of spacing `s`, the points nearest to a lattice point form
/// the `s x s` square centred on it (its Voronoi cell), and the points of that square farthest
/// from its centre are its corners, at half the diagonal `s / sqrt(2)`. So every point `c` of
/// the plane is within `s / sqrt(2)` of some lattice point `l`. With `s = rho sqrt(2)`,
/// `|c - l| <= rho`: the closed disc of radius `rho` centred at `c` contains `l`. Hence, if the
/// SDA `s(p)` of a pose `p` contains a disc of radius `rho` (e.g. the disc inscribed in the
/// camera's sector), then `s(p)` contains a lattice point, which is what Problem 1 asks:
/// `L_f ∩ s(p) != ∅`. [`lattice`] removes points inside solids, in forbidden zones or
/// unreachable, so the guarantee holds for every disc that lies in the free, allowed,
/// reachable floor (its lattice point is inside it, hence there too). The bound is tight: a
/// disc of radius below `s / sqrt(2)` centred at a cell corner contains no lattice point.
///
/// A triangular lattice would cover with spacing `rho sqrt(3)` (about 2/3 of the points); the
/// thesis's ref. \[91\] gives the closed-form optimum for the sector itself.
///
/// A non-positive or non-finite radius gives a spacing that [`lattice`] rejects.
pub fn spacing_for_sda(inscribed_radius_m: f64) -> f64 {
    inscribed_radius_m * std::f64::consts::SQRT_2
}

/// A square lattice of `spacing_m` over the free floor of `world`, row by row (y, then x,
/// increasing).
///
/// - The lattice is centred on the world's bounds, `ceil(extent / spacing)` points per axis
///   (all inside the bounds), so every point of the bounds is within `spacing / sqrt(2)` of a
///   lattice node (see [`spacing_for_sda`]).
/// - Nodes inside a wall or obstacle are dropped (nodes on a face, clearance 0, are kept: a
///   marker can hang on a wall).
/// - Nodes inside any `forbidden` polygon (no-landmark zones; simple polygons, either
///   orientation, >= 3 points) are dropped.
/// - With `reachable = Some(seeds)`, only nodes connected to one of the seed points through
///   free floor are kept (a flood fill on a [`REACHABILITY_CELL_M`] grid; gaps narrower than
///   that are closed), e.g. seeds in the rooms robots use, so that no candidate lies in a
///   closed-off region. Seeds must be free points.
pub fn lattice(
    world: &World,
    spacing_m: f64,
    forbidden: &[Vec<[f64; 2]>],
    reachable: Option<&[[f64; 2]]>,
) -> Result<Vec<[f64; 2]>, CandidateError> {
    if !(spacing_m.is_finite() && spacing_m > 0.0) {
        return Err(invalid("spacing_m", format!("must be > 0, got {spacing_m}")));
    }
    for (i, zone) in forbidden.iter().enumerate() {
        polygon::check_simple(zone).map_err(|(sub, msg)| invalid(format!("forbidden[{i}]{sub}"), msg))?;
    }
    let b = world.bounds();
    let nx = (b.width_m() / spacing_m).ceil().max(1.0);
    let ny = (b.height_m() / spacing_m).ceil().max(1.0);
    if nx * ny > MAX_LATTICE_NODES as f64 {
        return Err(invalid(
            "spacing_m",
            format!(
                "{spacing_m} m gives {nx} x {ny} lattice nodes over world '{}', more than {MAX_LATTICE_NODES}",
                world.name()
            ),
        ));
    }
    let (nx, ny) = (nx as usize, ny as usize);
    // (n - 1) s <= extent: the outermost nodes are inside the bounds.
    let x0 = b.center()[0] - (nx as f64 - 1.0) * spacing_m / 2.0;
    let y0 = b.center()[1] - (ny as f64 - 1.0) * spacing_m / 2.0;

    let region = match reachable {
        None => None,
        Some(seeds) => {
            let grid = ClearanceGrid::build(world, REACHABILITY_CELL_M)
                .map_err(|e| invalid("reachable", format!("cannot build the reachability grid: {e}")))?;
            let mut starts = Vec::new();
            for (i, &s) in seeds.iter().enumerate() {
                if !world.is_free(s, 0.0) {
                    return Err(invalid(
                        format!("reachable[{i}]"),
                        format!("({}, {}) is not free floor (inside a solid or outside the bounds)", s[0], s[1]),
                    ));
                }
                starts.extend(grid.attach(world, s));
            }
            let seen = grid.flood_fill(&starts);
            Some((grid, seen))
        }
    };

    let mut out = Vec::new();
    for iy in 0..ny {
        for ix in 0..nx {
            let p = [x0 + ix as f64 * spacing_m, y0 + iy as f64 * spacing_m];
            if !world.is_free(p, 0.0) || forbidden.iter().any(|z| polygon::contains(z, p)) {
                continue;
            }
            if let Some((grid, seen)) = &region
                && !grid.attach(world, p).iter().any(|&c| seen[c])
            {
                continue;
            }
            out.push(p);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{Bounds, Wall, WorldMap};

    fn boxed(walls: Vec<Wall>) -> World {
        World::from_map(WorldMap {
            name: "box".into(),
            bounds: Bounds { min: [0.0, 0.0], max: [10.0, 6.0] },
            walls,
            obstacles: vec![],
            anchors: vec![],
            rooms: vec![],
        })
        .unwrap()
    }

    #[test]
    fn lattice_is_centred_and_inside_the_bounds() {
        let w = boxed(vec![]);
        let pts = lattice(&w, 3.0, &[], None).unwrap();
        // 4 x 2 nodes centred on (5, 3): x in {0.5, 3.5, 6.5, 9.5}, y in {1.5, 4.5}.
        assert_eq!(pts.len(), 8);
        assert_eq!(pts[0], [0.5, 1.5]);
        assert_eq!(pts[7], [9.5, 4.5]);
        assert_eq!(spacing_for_sda(1.0), std::f64::consts::SQRT_2);
    }

    #[test]
    fn sealed_regions_are_dropped_with_seeds() {
        // A closed 2 x 2 m closet in the corner [8, 10] x [4, 6].
        let w = boxed(vec![
            Wall { a: [8.0, 4.0], b: [8.0, 6.0], thickness_m: 0.1 },
            Wall { a: [7.95, 4.0], b: [10.0, 4.0], thickness_m: 0.1 },
        ]);
        let all = lattice(&w, 0.5, &[], None).unwrap();
        let reach = lattice(&w, 0.5, &[], Some(&[[1.0, 1.0]])).unwrap();
        let in_closet = |p: &&[f64; 2]| p[0] > 8.05 && p[1] > 4.05;
        assert!(all.iter().filter(in_closet).count() >= 9);
        assert_eq!(reach.iter().filter(in_closet).count(), 0);
        assert_eq!(all.iter().filter(|p| !in_closet(p)).count(), reach.len(), "the rest is reachable");
        let e = lattice(&w, 0.5, &[], Some(&[[8.0, 5.0]])).unwrap_err();
        assert_eq!(e.to_string(), "reachable[0]: (8, 5) is not free floor (inside a solid or outside the bounds)");
    }

    #[test]
    fn errors_name_the_argument() {
        let w = boxed(vec![]);
        assert_eq!(lattice(&w, 0.0, &[], None).unwrap_err().to_string(), "spacing_m: must be > 0, got 0");
        let e = lattice(&w, 1e-3, &[], None).unwrap_err();
        assert!(e.to_string().contains("more than 5000000"), "{e}");
        let e = lattice(&w, 1.0, &[vec![[0.0, 0.0], [1.0, 1.0]]], None).unwrap_err();
        assert_eq!(e.to_string(), "forbidden[0]: must have at least 3 points, got 2");
    }
}
