//! A clearance grid: the world's clearance sampled at cell centres, shared by the planner (an
//! occupancy grid inflated by the robot radius, and cheap segment checks) and by the
//! reachability flood fill of the landmark lattice.
//!
//! Interpolating the samples bilinearly gives the clearance anywhere: exact along flat walls
//! (where clearance is linear) and, near a convex corner at distance `d`, within about
//! `h^2 / (8 d)` (`h` the cell diagonal) of the truth, 7 mm for 0.1 m cells at 0.35 m;
//! on ridges between two walls it underestimates, which is the safe side.

use std::collections::VecDeque;

use crate::pathgen::PathGenError;
use crate::world::World;

/// Limit on grid cells (about 16 MB of clearances): a 60 x 40 m floor at 0.1 m is 240 000.
pub(crate) const MAX_CELLS: usize = 2_000_000;

/// The world's clearance at cell centres, capped at the bounds (a centre near the bounds has
/// the distance to them if smaller; outside the bounds the value is negative).
#[derive(Clone, Debug)]
pub(crate) struct ClearanceGrid {
    /// Centre of cell (0, 0).
    pub(crate) origin: [f64; 2],
    pub(crate) cell_m: f64,
    pub(crate) nx: usize,
    pub(crate) ny: usize,
    /// Row-major (x fastest) clearances in metres.
    pub(crate) clearance: Vec<f64>,
}

impl ClearanceGrid {
    /// Samples `world` on cells of `cell_m` covering its bounds (at least 2 x 2 cells).
    pub(crate) fn build(world: &World, cell_m: f64) -> Result<ClearanceGrid, PathGenError> {
        let b = world.bounds();
        let nx = ((b.width_m() / cell_m).ceil() as usize).max(2);
        let ny = ((b.height_m() / cell_m).ceil() as usize).max(2);
        if nx.saturating_mul(ny) > MAX_CELLS {
            return Err(PathGenError::GridTooLarge {
                world: world.name().to_string(),
                nx,
                ny,
                cell_m,
                max_cells: MAX_CELLS,
            });
        }
        // Centred on the bounds so that the outer cells overhang both sides equally.
        let origin =
            [b.center()[0] - (nx as f64 - 1.0) * cell_m / 2.0, b.center()[1] - (ny as f64 - 1.0) * cell_m / 2.0];
        let mut clearance = Vec::with_capacity(nx * ny);
        for iy in 0..ny {
            let y = origin[1] + iy as f64 * cell_m;
            for ix in 0..nx {
                let x = origin[0] + ix as f64 * cell_m;
                let to_bounds = (x - b.min[0]).min(b.max[0] - x).min(y - b.min[1]).min(b.max[1] - y);
                clearance.push(world.clearance([x, y]).min(to_bounds));
            }
        }
        Ok(ClearanceGrid { origin, cell_m, nx, ny, clearance })
    }

    pub(crate) fn len(&self) -> usize {
        self.nx * self.ny
    }

    pub(crate) fn center(&self, i: usize) -> [f64; 2] {
        [self.origin[0] + (i % self.nx) as f64 * self.cell_m, self.origin[1] + (i / self.nx) as f64 * self.cell_m]
    }

    /// The cell whose centre is nearest to `p`, if `p` is over the grid.
    pub(crate) fn cell_of(&self, p: [f64; 2]) -> Option<usize> {
        let fx = ((p[0] - self.origin[0]) / self.cell_m).round();
        let fy = ((p[1] - self.origin[1]) / self.cell_m).round();
        (fx >= 0.0 && fy >= 0.0 && fx < self.nx as f64 && fy < self.ny as f64)
            .then(|| fy as usize * self.nx + fx as usize)
    }

    /// Bilinear interpolation of the clearance at `p`; off the grid, -1 (blocked).
    pub(crate) fn interp(&self, p: [f64; 2]) -> f64 {
        let u = (p[0] - self.origin[0]) / self.cell_m;
        let v = (p[1] - self.origin[1]) / self.cell_m;
        if !(u >= 0.0 && v >= 0.0 && u <= (self.nx - 1) as f64 && v <= (self.ny - 1) as f64) {
            return -1.0;
        }
        let ix = (u.floor() as usize).min(self.nx - 2);
        let iy = (v.floor() as usize).min(self.ny - 2);
        let (fx, fy) = (u - ix as f64, v - iy as f64);
        let k = iy * self.nx + ix;
        let c = &self.clearance;
        let bottom = c[k] + fx * (c[k + 1] - c[k]);
        let top = c[k + self.nx] + fx * (c[k + self.nx + 1] - c[k + self.nx]);
        bottom + fy * (top - bottom)
    }

    /// The 8 moves to a neighbouring cell, `(dx, dy, length in cells)`, orthogonal ones first:
    /// the order of [`ClearanceGrid::neighbours`].
    pub(crate) const STEPS: [(i64, i64, f64); 8] = [
        (1, 0, 1.0),
        (-1, 0, 1.0),
        (0, 1, 1.0),
        (0, -1, 1.0),
        (1, 1, std::f64::consts::SQRT_2),
        (-1, 1, std::f64::consts::SQRT_2),
        (1, -1, std::f64::consts::SQRT_2),
        (-1, -1, std::f64::consts::SQRT_2),
    ];

    /// The 8 neighbours of cell `i` that exist, with their step length in cells (1 or sqrt 2),
    /// in [`ClearanceGrid::STEPS`]'s order.
    pub(crate) fn neighbours(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.neighbour_steps(i).map(|(_, j, len)| (j, len))
    }

    /// [`ClearanceGrid::neighbours`] with the index in [`ClearanceGrid::STEPS`] of each move.
    pub(crate) fn neighbour_steps(&self, i: usize) -> impl Iterator<Item = (usize, usize, f64)> + '_ {
        let (ix, iy) = ((i % self.nx) as i64, (i / self.nx) as i64);
        Self::STEPS.iter().enumerate().filter_map(move |(k, &(dx, dy, len))| {
            let (jx, jy) = (ix + dx, iy + dy);
            (jx >= 0 && jy >= 0 && jx < self.nx as i64 && jy < self.ny as i64)
                .then(|| (k, jy as usize * self.nx + jx as usize, len))
        })
    }

    /// Cells connected to one of `starts` through free floor. A step between neighbouring
    /// centres `a`, `b` is taken when both are free and `c(a) + c(b) >= |a - b|`: clearance is
    /// 1-Lipschitz, so the two discs of radii `c(a)`, `c(b)` are free and then cover the
    /// segment between them. This never crosses a solid, whatever its thickness.
    pub(crate) fn flood_fill(&self, starts: &[usize]) -> Vec<bool> {
        let mut seen = vec![false; self.len()];
        let mut queue = VecDeque::new();
        for &s in starts {
            if !seen[s] && self.clearance[s] > 0.0 {
                seen[s] = true;
                queue.push_back(s);
            }
        }
        while let Some(i) = queue.pop_front() {
            let ci = self.clearance[i];
            for (j, len) in self.neighbours(i) {
                let cj = self.clearance[j];
                if !seen[j] && cj > 0.0 && ci + cj >= len * self.cell_m {
                    seen[j] = true;
                    queue.push_back(j);
                }
            }
        }
        seen
    }

    /// Cells within one cell of `p` (its 3 x 3 neighbourhood) whose centre is free and seen
    /// from `p` in a straight line: how a point off the cell centres joins the grid.
    pub(crate) fn attach(&self, world: &World, p: [f64; 2]) -> Vec<usize> {
        let Some(i) = self.cell_of(p) else {
            return Vec::new();
        };
        std::iter::once(i)
            .chain(self.neighbours(i).map(|(j, _)| j))
            .filter(|&j| self.clearance[j] > 0.0 && world.line_of_sight(p, self.center(j)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{Bounds, Wall, WorldMap};

    fn world(walls: Vec<Wall>) -> World {
        World::from_map(WorldMap {
            name: "grid".into(),
            bounds: Bounds { min: [0.0, 0.0], max: [10.0, 4.0] },
            walls,
            obstacles: vec![],
            anchors: vec![],
            rooms: vec![],
        })
        .unwrap()
    }

    #[test]
    fn interpolation_matches_clearance_near_flat_walls() {
        let w = world(vec![Wall { a: [0.0, 2.0], b: [6.0, 2.0], thickness_m: 0.1 }]);
        let g = ClearanceGrid::build(&w, 0.1).unwrap();
        assert_eq!((g.nx, g.ny), (100, 40));
        // Below the wall's middle the clearance is linear in y: interpolation is exact up to
        // rounding (1e-12 on values of ~1 m).
        for p in [[3.03, 1.57], [2.0, 1.3], [4.44, 0.81]] {
            let exact = w.clearance(p).min(p[1]);
            assert!((g.interp(p) - exact).abs() < 1e-12, "{p:?}: {} vs {exact}", g.interp(p));
        }
        assert_eq!(g.interp([-1.0, 1.0]), -1.0, "off the grid");
        assert!(g.interp([3.0, 2.0]) < 0.05, "inside the wall");
    }

    #[test]
    fn flood_fill_does_not_cross_thin_walls_but_passes_gaps() {
        // A 2 cm wall across the strip, thinner than a 0.1 m cell, from y = 0 to y = 3.
        let w = world(vec![Wall { a: [5.0, -0.1], b: [5.0, 3.0], thickness_m: 0.02 }]);
        let g = ClearanceGrid::build(&w, 0.1).unwrap();
        let seen = g.flood_fill(&g.attach(&w, [1.0, 1.0]));
        let east = g.cell_of([8.0, 1.0]).unwrap();
        assert!(seen[east], "reached around the top of the wall (gap of 1 m)");
        let closed = world(vec![Wall { a: [5.0, -0.1], b: [5.0, 4.1], thickness_m: 0.02 }]);
        let g = ClearanceGrid::build(&closed, 0.1).unwrap();
        let seen = g.flood_fill(&g.attach(&closed, [1.0, 1.0]));
        assert!(seen[g.cell_of([4.5, 1.0]).unwrap()]);
        assert!(!seen[g.cell_of([5.5, 1.0]).unwrap()], "a 2 cm wall is not crossed");
    }
}
