//! Landmark placement (thesis chapter 4): the fewest landmarks so that the positioning
//! uncertainty stays under the target along every expected path.
//!
//! The placement is a set-cover problem over a coverage matrix (thesis 4.3.1): every clause
//! lists the candidate locations of which at least one (or `n`, the cover counter of thesis
//! 4.6.2) must hold a landmark. [`cover`] holds the pure algorithms on that matrix: the
//! subset reduction, the greedy placement, the LP relaxation bounds `m_b` and `M_b`, an exact
//! MILP minimum with a time limit, the missed-detection probability `zeta(m, n)` and the
//! iterative choice of the cover counter (condition (4.8)). [`clauses`] generates the clauses
//! from paths, the camera and the odometry model; [`study`] is the `placement` study.

pub mod clauses;
pub mod cover;
pub mod study;

pub use cover::{CoverError, CoverProblem, LpSolution, random_deployment, smallest_cover_counter, zeta};
