//! Checks of where robots start, and the draw of their initial estimate error.

use crate::rng::ChaCha8Rng;
use nalgebra::{Matrix3, Vector3};
use rand_distr::{Distribution, StandardNormal};

/// Start positions hashed on a grid of cells as wide as the largest body, so the overlap
/// check of N robots is O(N) (a pairwise check took 0.7 s at 10 000 robots, minutes at 100 000).
pub(crate) struct StartGrid {
    cell_m: f64,
    cells: std::collections::HashMap<(i64, i64), Vec<PlacedBody>>,
}

/// A robot already placed: index, start position, radius.
type PlacedBody = (usize, [f64; 2], f64);

impl StartGrid {
    pub(crate) fn new(cell_m: f64) -> Self {
        Self { cell_m: if cell_m > 0.0 && cell_m.is_finite() { cell_m } else { 1.0 }, cells: Default::default() }
    }

    fn cell(&self, p: [f64; 2]) -> (i64, i64) {
        ((p[0] / self.cell_m).floor() as i64, (p[1] / self.cell_m).floor() as i64)
    }

    /// Adds a body; returns the lowest-indexed earlier body it overlaps, if any.
    pub(crate) fn insert(&mut self, index: usize, p: [f64; 2], radius_m: f64) -> Option<usize> {
        let (cx, cy) = self.cell(p);
        let mut hit: Option<usize> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for (j, q, r) in self.cells.get(&(cx + dx, cy + dy)).into_iter().flatten() {
                    let d = ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)).sqrt();
                    if d < r + radius_m {
                        hit = Some(hit.map_or(*j, |h| h.min(*j)));
                    }
                }
            }
        }
        self.cells.entry((cx, cy)).or_default().push((index, p, radius_m));
        hit
    }
}

/// Draws `x ~ N(0, P)` (via Cholesky; zero for a zero `P`).
pub(crate) fn sample_gaussian3(p: &Matrix3<f64>, rng: &mut ChaCha8Rng) -> Option<Vector3<f64>> {
    let z = Vector3::from_fn(|_, _| StandardNormal.sample(rng));
    if p.iter().all(|v| *v == 0.0) {
        return Some(Vector3::zeros());
    }
    // A PSD but singular P (e.g. zero heading variance) has no Cholesky factor; the symmetric
    // eigendecomposition handles it.
    let eig = p.symmetric_eigen();
    if eig.eigenvalues.iter().any(|l| !l.is_finite() || *l < -1e-12) {
        return None;
    }
    let sqrt_l = eig.eigenvalues.map(|l| l.max(0.0).sqrt());
    Some(eig.eigenvectors * Matrix3::from_diagonal(&sqrt_l) * z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_grid_finds_the_lowest_overlapping_body() {
        let mut g = StartGrid::new(1.0);
        assert_eq!(g.insert(0, [0.0, 0.0], 0.3), None);
        assert_eq!(g.insert(1, [5.0, 5.0], 0.3), None);
        assert_eq!(g.insert(2, [0.7, 0.0], 0.3), None, "0.7 m apart: 0.1 m of clearance");
        assert_eq!(g.insert(3, [0.35, 0.0], 0.3), Some(0), "overlaps both 0 and 2; the lowest index is reported");
        assert_eq!(g.insert(4, [5.0, 5.5], 0.3), Some(1), "across a cell boundary");
    }

    #[test]
    fn gaussian_draws_handle_singular_and_reject_indefinite_covariances() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(sample_gaussian3(&Matrix3::zeros(), &mut rng), Some(Vector3::zeros()));
        let singular = Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 0.0));
        let x = sample_gaussian3(&singular, &mut rng).expect("PSD");
        assert!(x[2].abs() < 1e-12, "no heading error without heading variance: {x}");
        let indefinite = Matrix3::from_diagonal(&Vector3::new(1e-4, -1.0, 1e-4));
        assert_eq!(sample_gaussian3(&indefinite, &mut rng), None);
    }
}
