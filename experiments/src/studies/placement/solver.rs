//! The exact placement solvers behind one small trait: microlp (pure Rust, always built) and
//! HiGHS (the `highs` cargo feature; C++ compiled from source).
//!
//! Both run under a deterministic budget, a number of branch-and-bound nodes, never a wall
//! clock: the same problem gives the same answer on any machine however loaded (HiGHS on one
//! thread with a fixed random seed). Both start from a feasible cover (the heuristic's; microlp
//! as its warm start, HiGHS through [`crate::studies::placement::CoverProblem::exact`], which
//! keeps it when the solver ends with nothing better), so the budget running out still leaves
//! that cover as the best found, and both report the best proven lower bound, so the gap that
//! remains is known.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, Ordering};

use microlp::{ComparisonOp, OptimizationDirection, Problem, SolveOptions, SolveOutcome, Variable};
use serde::{Deserialize, Serialize};

use super::cover::CoverError;

/// The binary covering program `min sum x_j` s.t. `sum_{j in row} x_j >= need`, `x_j in {0, 1}`,
/// over the candidates that appear in some row (variable `j` is candidate `candidates[j]`).
#[derive(Debug, Clone, PartialEq)]
pub struct CoverMilp {
    /// The candidate of each variable.
    pub candidates: Vec<u32>,
    /// Each row: its variables (indices into `candidates`) and its need (>= 1).
    pub rows: Vec<(Vec<u32>, u32)>,
    /// A feasible start: `start[j]` is variable `j`'s value (every row met).
    pub start: Vec<bool>,
}

/// What a budgeted solve found.
#[derive(Debug, Clone, PartialEq)]
pub struct MilpResult {
    /// The best assignment found (variables at 1, ascending), if any.
    pub best: Option<Vec<u32>>,
    /// The best proven lower bound on the objective (the root LP's at least); 0 when the
    /// solver proved none.
    pub bound: f64,
    /// The solver proved `best` optimal.
    pub optimal: bool,
    /// Branch-and-bound nodes the solver explored (its own count: HiGHS and microlp count
    /// differently).
    pub nodes: u64,
}

/// A MILP solver that runs under a node budget (shared by the threads solving several cover
/// counters at once).
pub trait MilpSolver: Sync {
    /// Its name as reported (`summary.json`'s `exact_solver`).
    fn name(&self) -> &'static str;
    /// Solves `milp` exploring at most `node_limit` branch-and-bound nodes.
    ///
    /// # Errors
    /// [`CoverError::Solver`] on a numerical failure of the solver.
    fn solve(&self, milp: &CoverMilp, node_limit: u64) -> Result<MilpResult, CoverError>;
    /// Whether [`MilpSolver::solve`] reads `milp.start` (microlp's warm start). A solver that
    /// does not gives the same result whatever the start, so its solve may begin before the
    /// start is known, beside the heuristics that find it.
    fn uses_start(&self) -> bool {
        true
    }
    /// [`MilpSolver::solve`] that another thread may stop by setting `cancel` (the result is
    /// then of no use: `None`). A solver that cannot be stopped ignores it and runs to its
    /// budget.
    ///
    /// # Errors
    /// As [`MilpSolver::solve`].
    fn solve_cancellable(
        &self,
        milp: &CoverMilp,
        node_limit: u64,
        cancel: &AtomicBool,
    ) -> Result<Option<MilpResult>, CoverError> {
        let result = self.solve(milp, node_limit)?;
        Ok((!cancel.load(Ordering::Relaxed)).then_some(result))
    }
    /// The LP relaxation of `milp` (`0 <= x_j <= 1`): its optimum and the values `x_j`.
    ///
    /// # Errors
    /// [`CoverError::Solver`] on a numerical failure of the solver.
    fn relaxation(&self, milp: &CoverMilp) -> Result<(f64, Vec<f64>), CoverError>;
}

/// Which solver computes the exact minimum (the experiment's `exact_solver`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ExactSolver {
    /// microlp: pure Rust, always available; proves instances of a few hundred candidates.
    #[default]
    Microlp,
    /// HiGHS (cargo feature `highs`): proves the thesis-size instances (thousands of
    /// candidates) where microlp runs out of budget.
    Highs,
}

impl ExactSolver {
    /// Whether this build has the solver (HiGHS needs the `highs` feature).
    pub fn available(self) -> bool {
        match self {
            ExactSolver::Microlp => true,
            ExactSolver::Highs => cfg!(feature = "highs"),
        }
    }

    /// The solver, or `None` when this build lacks it.
    pub fn solver(self) -> Option<&'static dyn MilpSolver> {
        match self {
            ExactSolver::Microlp => Some(&Microlp),
            #[cfg(feature = "highs")]
            ExactSolver::Highs => Some(&Highs),
            #[cfg(not(feature = "highs"))]
            ExactSolver::Highs => None,
        }
    }
}

/// microlp's branch and bound with its `node_limit` (deterministic: the crate's only other
/// limit is a wall clock, which is not used).
pub struct Microlp;

/// The covering program in microlp form.
pub(crate) struct MicrolpModel {
    pub(crate) problem: Problem,
    pub(crate) vars: Vec<Variable>,
}

impl MicrolpModel {
    /// `binary`: the MILP; otherwise its LP relaxation (`0 <= x_j <= 1`).
    pub(crate) fn build(n_vars: usize, rows: &[(Vec<u32>, u32)], binary: bool) -> Self {
        let mut problem = Problem::new(OptimizationDirection::Minimize);
        let vars: Vec<Variable> = (0..n_vars)
            .map(|_| if binary { problem.add_binary_var(1.0) } else { problem.add_var(1.0, (0.0, 1.0)) })
            .collect();
        for (row, need) in rows {
            let terms: Vec<(Variable, f64)> = row.iter().map(|&j| (vars[j as usize], 1.0)).collect();
            problem.add_constraint(terms, ComparisonOp::Ge, f64::from(*need));
        }
        Self { problem, vars }
    }
}

impl MilpSolver for Microlp {
    fn name(&self) -> &'static str {
        "microlp"
    }

    fn solve(&self, milp: &CoverMilp, node_limit: u64) -> Result<MilpResult, CoverError> {
        let model = MicrolpModel::build(milp.candidates.len(), &milp.rows, true);
        let mut options = SolveOptions::default();
        options.node_limit = Some(node_limit);
        options.warm_start =
            Some(model.vars.iter().zip(&milp.start).map(|(&var, &on)| (var, if on { 1.0 } else { 0.0 })).collect());
        let outcome = solve_guarded(&model.problem, options)?;
        let stats = outcome.stats();
        let bound = stats.best_bound.filter(|b| b.is_finite()).unwrap_or(0.0);
        let (best, optimal) = match outcome {
            SolveOutcome::Solution(solution) => {
                let best: Vec<u32> = model
                    .vars
                    .iter()
                    .enumerate()
                    .filter(|&(_, &var)| solution.var_value(var) > 0.5)
                    .map(|(j, _)| j as u32)
                    .collect();
                (Some(best), solution.status() == microlp::SolutionStatus::Optimal)
            }
            SolveOutcome::Interrupted(_) => (None, false),
        };
        Ok(MilpResult { best, bound, optimal, nodes: stats.nodes_solved })
    }

    fn relaxation(&self, milp: &CoverMilp) -> Result<(f64, Vec<f64>), CoverError> {
        let model = MicrolpModel::build(milp.candidates.len(), &milp.rows, false);
        let outcome = solve_guarded(&model.problem, SolveOptions::default())?;
        let solution = outcome
            .into_solution()
            .map_err(|i| CoverError::Solver(format!("LP stopped without a solution ({:?})", i.termination_reason())))?;
        Ok((solution.objective(), model.vars.iter().map(|&var| solution.var_value(var)).collect()))
    }
}

/// Runs microlp, turning an error or a panic (the crate panics on some internal failures rather
/// than approximate) into [`CoverError::Solver`].
pub(crate) fn solve_guarded(problem: &Problem, options: SolveOptions) -> Result<SolveOutcome, CoverError> {
    match catch_unwind(AssertUnwindSafe(|| problem.solve_with(options))) {
        Ok(Ok(outcome)) => Ok(outcome),
        Ok(Err(e)) => Err(CoverError::Solver(e.to_string())),
        Err(payload) => {
            let message = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| (*s).to_string()))
                .unwrap_or_else(|| "unknown panic".to_string());
            Err(CoverError::Solver(format!("the solver panicked: {message}")))
        }
    }
}

/// HiGHS's branch and cut on one thread with a fixed random seed and `mip_max_nodes` as the
/// budget (no time limit).
#[cfg(feature = "highs")]
pub struct Highs;

#[cfg(feature = "highs")]
impl MilpSolver for Highs {
    fn name(&self) -> &'static str {
        "highs"
    }

    fn solve(&self, milp: &CoverMilp, node_limit: u64) -> Result<MilpResult, CoverError> {
        let never = AtomicBool::new(false);
        // `None` only once `never` is set, which nothing does.
        highs_impl::solve(milp, node_limit, &never)?.ok_or_else(|| CoverError::Solver("HiGHS stopped unasked".into()))
    }

    fn uses_start(&self) -> bool {
        // Not seeded: see `highs_impl::solve`.
        false
    }

    fn solve_cancellable(
        &self,
        milp: &CoverMilp,
        node_limit: u64,
        cancel: &AtomicBool,
    ) -> Result<Option<MilpResult>, CoverError> {
        highs_impl::solve(milp, node_limit, cancel)
    }

    fn relaxation(&self, milp: &CoverMilp) -> Result<(f64, Vec<f64>), CoverError> {
        highs_impl::relaxation(milp)
    }
}

#[cfg(feature = "highs")]
mod highs_impl {
    use std::ffi::{c_char, c_int, c_void};
    use std::sync::atomic::{AtomicBool, Ordering};

    use super::{CoverError, CoverMilp, MilpResult};
    use highs::{HighsModelStatus, HighsSolutionStatus, RowProblem, Sense};

    fn failed(what: &str, e: highs::HighsStatus) -> CoverError {
        CoverError::Solver(format!("HiGHS {what}: {e:?}"))
    }

    /// The program in HiGHS form, quiet, on one thread with a fixed seed (HiGHS's search is
    /// then a function of the model alone).
    fn model(milp: &CoverMilp, integer: bool) -> Result<highs::Model, CoverError> {
        let mut pb = RowProblem::default();
        let cols: Vec<_> =
            milp.candidates.iter().map(|_| pb.add_column_with_integrality(1.0, 0.0..=1.0, integer)).collect();
        for (row, need) in &milp.rows {
            pb.add_row(f64::from(*need).., row.iter().map(|&j| (cols[j as usize], 1.0)));
        }
        let mut model = pb.try_optimise(Sense::Minimise).map_err(|e| failed("rejected the model", e))?;
        model.make_quiet();
        model.set_option("threads", 1);
        model.set_option("random_seed", 0);
        Ok(model)
    }

    pub(super) fn relaxation(milp: &CoverMilp) -> Result<(f64, Vec<f64>), CoverError> {
        let mut model = model(milp, false)?;
        // HiGHS's presolve finds little to remove in a covering LP (the clauses were reduced
        // before) and costs most of the solve: on placement_floor_rgbd_thesis's LPs without
        // RGB-D (n = 1..7, up to ~3 M nonzeros) 2.4-2.8 s each with it, 0.7-1.3 s without;
        // 0.50 -> 0.32 s on placement_floor_thesis. The optimum is the same up to the
        // solver's tolerance; the vertex it stops at may differ (and so the rounding's M_b).
        model.set_option("presolve", "off");
        let solved = model.try_solve().map_err(|e| failed("failed", e))?;
        if solved.status() != HighsModelStatus::Optimal {
            return Err(CoverError::Solver(format!("HiGHS ended the LP with {:?}", solved.status())));
        }
        Ok((solved.objective_value(), solved.get_solution().columns().to_vec()))
    }

    /// HiGHS's MIP-interrupt callback: asks the solve to stop once `cancel` (the callback's
    /// user data) is set. It only reads the flag, so a solve nobody cancels takes the same path
    /// as one without the callback.
    unsafe extern "C" fn interrupt_when_cancelled(
        _kind: c_int,
        _message: *const c_char,
        _out: *const highs_sys::HighsCallbackDataOut,
        data_in: *mut highs_sys::HighsCallbackDataIn,
        cancel: *mut c_void,
    ) {
        // SAFETY: `cancel` is the `&AtomicBool` given to `Highs_setCallback` in `solve`, which
        // outlives the model; `data_in` is HiGHS's own, valid for this call when not null.
        unsafe {
            if (*(cancel as *const AtomicBool)).load(Ordering::Relaxed) && !data_in.is_null() {
                (*data_in).user_interrupt = 1;
            }
        }
    }

    /// `None` when `cancel` was set (the solve stopped early, or finished and is not wanted).
    pub(super) fn solve(
        milp: &CoverMilp,
        node_limit: u64,
        cancel: &AtomicBool,
    ) -> Result<Option<MilpResult>, CoverError> {
        let mut model = model(milp, true)?;
        // SAFETY: a live model; the callback only reads `cancel`, which lives past the solve.
        let started = unsafe {
            let ptr = model.as_mut_ptr();
            highs_sys::Highs_setCallback(
                ptr,
                Some(interrupt_when_cancelled),
                cancel as *const AtomicBool as *mut c_void,
            ) == highs_sys::STATUS_OK as highs_sys::HighsInt
                && highs_sys::Highs_startCallback(ptr, highs_sys::kHighsCallbackMipInterrupt)
                    == highs_sys::STATUS_OK as highs_sys::HighsInt
        };
        if !started {
            return Err(CoverError::Solver("HiGHS refused the interrupt callback".into()));
        }
        model.set_option("mip_rel_gap", 0.0);
        model.set_option("mip_abs_gap", 0.0);
        // The node budget is an int option in HiGHS.
        model.set_option("mip_max_nodes", i32::try_from(node_limit).unwrap_or(i32::MAX));
        // Not seeded: given the start through `Highs_setSolution`, HiGHS (highs-sys 1.16)
        // returned the start as optimal on a random instance where a smaller cover exists
        // (the solver test found one). `CoverProblem::exact` keeps the start when HiGHS ends
        // with nothing better, so the outcome is the same as a seeded solve's at worst.
        let solved = model.try_solve();
        if cancel.load(Ordering::Relaxed) {
            return Ok(None);
        }
        let solved = solved.map_err(|e| failed("failed", e))?;
        let mut nodes: i64 = 0;
        // SAFETY: a live solved model, a NUL-terminated key of HiGHS's int64 info, a valid out pointer.
        let node_status = unsafe {
            highs_sys::Highs_getInt64InfoValue(solved.as_ptr() as *mut _, c"mip_node_count".as_ptr(), &mut nodes)
        };
        if node_status != highs_sys::STATUS_OK as highs_sys::HighsInt {
            nodes = 0;
        }
        let bound = solved.double_info_value(c"mip_dual_bound").ok().filter(|b| b.is_finite()).unwrap_or(0.0);
        let best = matches!(solved.primal_solution_status(), HighsSolutionStatus::Feasible).then(|| {
            let solution = solved.get_solution();
            solution.columns().iter().enumerate().filter(|&(_, &v)| v > 0.5).map(|(j, _)| j as u32).collect()
        });
        Ok(Some(MilpResult {
            best,
            bound,
            optimal: solved.status() == HighsModelStatus::Optimal,
            nodes: u64::try_from(nodes).unwrap_or(0),
        }))
    }
}
