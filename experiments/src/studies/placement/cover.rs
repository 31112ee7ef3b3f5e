//! Set-cover algorithms on the coverage matrix of thesis 4.3 and the missed-detection model of
//! thesis 4.6.2.
//!
//! A *clause* lists the candidate landmark locations seen along one stretch of one path before
//! the uncertainty would exceed its target (thesis `gamma_{i,s}`); a deployment is feasible when
//! every clause holds at least `need = min(n, clause length)` landmarks, `n` being the cover
//! counter of thesis 4.6.2 (`n = 1` is the plain problem of 4.3). A clause shorter than `n`
//! can only be covered fully, so it needs all its candidates.
//!
//! Everything here is a pure function of the matrix: no simulation, no engine.
//!
//! * [`CoverProblem::reduce`] drops duplicate clauses and supersets (thesis 4.3.1);
//! * [`CoverProblem::greedy`] is the greedy placement of 4.3.3 with the cover counters of 4.6.2;
//! * [`CoverProblem::lp_relaxation`] gives the lower bound `m_b`, [`CoverProblem::round`] the
//!   thesis' rounding whose size is the upper bound `M_b` (4.4.1);
//! * [`CoverProblem::local_search`] improves a cover by swaps (add one candidate, drop the two
//!   or more it makes redundant, with tabu sideways moves), the heuristic a set-cover user
//!   expects beside the greedy;
//! * [`CoverProblem::core_for`] presolves by column domination: the core keeps the minimum
//!   and the LP optimum on a fraction of the candidates, and is what the LP and the exact
//!   solve of a study work on;
//! * [`CoverProblem::exact`] is the exact minimum by branch and bound under a node budget
//!   (microlp, or HiGHS with the `highs` feature; [`super::solver`]), seeded with a cover, with
//!   the proven lower bound when the budget runs out;
//! * [`zeta`] and [`smallest_cover_counter`] implement the recursion and condition (4.8).

use std::borrow::Cow;
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::fmt::Write as _;
use std::sync::atomic::AtomicBool;

use super::solver::{CoverMilp, Microlp, MilpResult, MilpSolver};

/// Errors of the placement algorithms: bad input (named field, what was expected) or a solver
/// failure.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CoverError {
    /// A clause with no candidate: the violation it stands for cannot be prevented by any
    /// landmark, so no deployment is feasible.
    #[error(
        "clauses[{clause}] is empty: every clause must list at least one candidate (a violation no \
         landmark can prevent makes the placement infeasible)"
    )]
    EmptyClause {
        /// Index of the clause as given.
        clause: usize,
    },
    /// A clause names a candidate outside `0..n_candidates`.
    #[error("clauses[{clause}] names candidate {candidate}, but candidates are 0..{n_candidates}")]
    CandidateOutOfRange {
        /// Index of the clause as given.
        clause: usize,
        /// The offending candidate index.
        candidate: u32,
        /// The number of candidates of the problem.
        n_candidates: usize,
    },
    /// More candidates than a `u32` index can name.
    #[error("n_candidates = {n_candidates}: expected at most {max} (candidates are u32 indices)")]
    TooManyCandidates {
        /// The number asked for.
        n_candidates: usize,
        /// The largest supported number.
        max: usize,
    },
    /// A numeric parameter outside its domain.
    #[error("{name} = {value}: expected {expected}")]
    InvalidParameter {
        /// The parameter name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
    /// The LP/MILP solver failed (numerical trouble; the covering LP is always feasible and
    /// bounded, so this is never an infeasibility).
    #[error("LP/MILP solver failed: {0}")]
    Solver(String),
    /// The callback of [`smallest_cover_counter`] returned no path.
    #[error("landmarks_per_path({n}) returned no path: condition (4.8) needs at least one trajectory")]
    NoPaths {
        /// The cover counter the callback was called with.
        n: u32,
    },
    /// No cover counter up to `n_max` meets condition (4.8) on every path.
    #[error(
        "no cover counter n <= {n_max} gives 1 - zeta(m_i, n) > {varsigma_d} on every path: at n = \
         {n_max}, path {worst_path} passes {m} landmarks and is detected only with probability \
         {detection_probability}"
    )]
    CounterNotFound {
        /// The largest counter tried.
        n_max: u32,
        /// The required detection probability `varsigma_d`.
        varsigma_d: f64,
        /// Index of the worst path at `n_max`.
        worst_path: usize,
        /// Landmarks that path passes at `n_max`.
        m: u32,
        /// Its `1 - zeta(m, n_max)`.
        detection_probability: f64,
    },
}

/// A set-cover instance: candidates `0..n_candidates`; each clause lists candidates (sorted,
/// unique) of which at least `need = min(n, clause length)` must be chosen for the cover counter
/// `n` (a clause shorter than `n` can only be covered fully).
///
/// The fields are public for reading. [`CoverProblem::new`] validates them; a value built
/// directly with unsorted, repeated or out-of-range entries is tolerated by every method (they
/// work on a cleaned copy: out-of-range entries ignored, repeats merged) but never panics.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CoverProblem {
    /// Number of candidate locations (columns of the coverage matrix).
    pub n_candidates: usize,
    /// The clauses (rows of the coverage matrix), each a sorted list of distinct candidates.
    pub clauses: Vec<Vec<u32>>,
}

/// The optimum of the LP relaxation `min sum a_i` s.t. `sum_{i in clause} a_i >= need`,
/// `0 <= a_i <= 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct LpSolution {
    /// The optimal value: the lower bound `m_b` on the number of landmarks.
    pub objective: f64,
    /// `a_i` for every candidate `0..n_candidates` (0 for a candidate in no clause).
    pub values: Vec<f64>,
}

/// A program with its dominated candidates removed ([`CoverProblem::core_for`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CoverCore {
    /// The core: the same candidate indices, fewer of them used, fewer and shorter clauses.
    pub problem: CoverProblem,
    /// Each removed candidate with the `n` candidates that dominated it, in removal order (a
    /// dominator may itself be removed in a later pass, with its own dominators).
    removed: Vec<(u32, Vec<u32>)>,
}

impl CoverCore {
    /// How many candidates the presolve removed.
    pub fn removed(&self) -> usize {
        self.removed.len()
    }

    /// `cover`, a cover of the problem the core came from, as a cover of the core of at most
    /// its size (sorted ascending): each removed candidate in it, in removal order, gives its
    /// place to its first unchosen dominator, or just leaves when all of them are chosen.
    /// Out-of-range entries are dropped.
    pub fn map_cover(&self, cover: &[u32]) -> Vec<u32> {
        let nc = self.problem.n_candidates;
        let mut on = vec![false; nc];
        for &c in cover {
            if let Some(o) = on.get_mut(c as usize) {
                *o = true;
            }
        }
        for (j, by) in &self.removed {
            if std::mem::take(&mut on[*j as usize])
                && let Some(&d) = by.iter().find(|&&d| !on[d as usize])
            {
                on[d as usize] = true;
            }
        }
        (0..nc as u32).filter(|&c| on[c as usize]).collect()
    }
}

/// The width of the clause-range signatures of [`CoverProblem::core_for`]'s domination test.
const SIGNATURE_BITS: usize = 1024;

/// Whether sorted `a` is a subset of sorted `b` (the clause generator's subset test too).
pub(super) fn is_sorted_subset(a: &[u32], b: &[u32]) -> bool {
    if a.len() > b.len() {
        return false;
    }
    let mut rest = b;
    for &x in a {
        // Galloping: the lists are mostly of similar length with near neighbours, so the next
        // match is usually a few entries on; a plain binary search jumps about memory.
        let mut bound = 1;
        while bound <= rest.len() && rest[bound - 1] < x {
            bound *= 2;
        }
        let from = bound / 2;
        let at = from + rest[from..bound.min(rest.len())].partition_point(|&y| y < x);
        if rest.get(at) != Some(&x) {
            return false;
        }
        rest = &rest[at + 1..];
    }
    true
}

/// A solve begun before its start was known ([`CoverProblem::exact_early`]).
#[derive(Debug, Clone, PartialEq)]
pub struct EarlyExact {
    /// The candidate of each variable of the solved program.
    candidates: Vec<u32>,
    /// The solver's result; `None` for a program without rows.
    result: Option<MilpResult>,
    /// The solver's name (for its errors).
    solver: &'static str,
}

/// What [`CoverProblem::exact`] found within its node budget.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ExactOutcome {
    /// The best cover the solver found (sorted ascending), if any: the start it was given at
    /// worst.
    pub best: Option<Vec<u32>>,
    /// A proven lower bound on the minimum (the solver's best bound rounded up; at least the
    /// LP relaxation's).
    pub lower_bound: usize,
    /// `best` is proven minimum (its size equals `lower_bound`).
    pub optimal: bool,
    /// Branch-and-bound nodes the solver explored (its own count).
    pub nodes: u64,
}

/// The round-off allowed on a solver's objective bound before rounding it up: the solvers hold
/// rows to 1e-7 absolute, so a bound of 71 may come back as 71.0000001.
const BOUND_TOL: f64 = 1e-6;

/// The need of a clause of `len` candidates under cover counter `n`.
fn need_of(n: u32, len: usize) -> u32 {
    // A clause length beyond u32 cannot need more than n anyway.
    u32::try_from(len).map_or(n, |len| len.min(n))
}

/// Candidate -> clauses containing it, in compressed-row form.
struct InvertedIndex {
    offsets: Vec<usize>,
    clauses: Vec<u32>,
}

impl InvertedIndex {
    fn new(n_candidates: usize, clauses: &[Vec<u32>]) -> Self {
        let mut offsets = vec![0usize; n_candidates + 1];
        for clause in clauses {
            for &c in clause {
                offsets[c as usize + 1] += 1;
            }
        }
        for i in 0..n_candidates {
            offsets[i + 1] += offsets[i];
        }
        let mut fill = offsets.clone();
        let mut index = vec![0u32; offsets[n_candidates]];
        for (k, clause) in clauses.iter().enumerate() {
            for &c in clause {
                // Clause counts fit u32: a problem with more than 4e9 clauses does not fit in memory.
                index[fill[c as usize]] = k as u32;
                fill[c as usize] += 1;
            }
        }
        Self { offsets, clauses: index }
    }

    fn of(&self, candidate: u32) -> &[u32] {
        let c = candidate as usize;
        &self.clauses[self.offsets[c]..self.offsets[c + 1]]
    }
}

/// The cover a local search works on: which candidates are chosen, each clause's spare
/// coverage and chosen members, and per chosen candidate its number of tight clauses (no
/// spare: it cannot leave while they stay tight).
struct SwapState<'a> {
    index: &'a InvertedIndex,
    chosen: Vec<bool>,
    /// Chosen members of clause k minus its need.
    slack: Vec<i64>,
    members: Vec<Vec<u32>>,
    /// For a chosen candidate, its clauses with slack 0.
    tight: Vec<u32>,
}

impl<'a> SwapState<'a> {
    fn new(clauses: &[Vec<u32>], index: &'a InvertedIndex, nc: usize, n: u32, start: &[u32]) -> Self {
        let mut chosen = vec![false; nc];
        for &c in start {
            chosen[c as usize] = true;
        }
        let members: Vec<Vec<u32>> =
            clauses.iter().map(|clause| clause.iter().copied().filter(|&c| chosen[c as usize]).collect()).collect();
        let slack: Vec<i64> = clauses
            .iter()
            .zip(&members)
            .map(|(clause, m)| m.len() as i64 - i64::from(need_of(n, clause.len())))
            .collect();
        let mut tight = vec![0u32; nc];
        for (k, m) in members.iter().enumerate() {
            if slack[k] == 0 {
                for &d in m {
                    tight[d as usize] += 1;
                }
            }
        }
        Self { index, chosen, slack, members, tight }
    }

    fn add(&mut self, c: u32) {
        self.chosen[c as usize] = true;
        for &k in self.index.of(c) {
            let k = k as usize;
            if self.slack[k] == 0 {
                for &d in &self.members[k] {
                    self.tight[d as usize] -= 1;
                }
            }
            self.slack[k] += 1;
            self.members[k].push(c);
        }
    }

    fn remove(&mut self, d: u32) {
        self.chosen[d as usize] = false;
        for &k in self.index.of(d) {
            let k = k as usize;
            self.slack[k] -= 1;
            if let Some(at) = self.members[k].iter().position(|&x| x == d) {
                self.members[k].swap_remove(at);
            }
            if self.slack[k] == 0 {
                for &x in &self.members[k] {
                    self.tight[x as usize] += 1;
                }
            }
        }
        self.tight[d as usize] = 0;
    }

    /// Which of `removable` (ascending, each removable alone once `c` is added) can go in
    /// turn with `c` added; the state is left as it was.
    fn trial(&mut self, c: u32, removable: &[u32]) -> Vec<u32> {
        for &k in self.index.of(c) {
            self.slack[k as usize] += 1;
        }
        let mut dropped = Vec::new();
        for &d in removable {
            if self.index.of(d).iter().all(|&k| self.slack[k as usize] > 0) {
                for &k in self.index.of(d) {
                    self.slack[k as usize] -= 1;
                }
                dropped.push(d);
            }
        }
        for &d in &dropped {
            for &k in self.index.of(d) {
                self.slack[k as usize] += 1;
            }
        }
        for &k in self.index.of(c) {
            self.slack[k as usize] -= 1;
        }
        dropped
    }
}

/// A problem's cleaned clauses with their inverted index, built once for several algorithms
/// on the same problem ([`CoverProblem::indexed`]): greedy, pruning, rounding and local
/// search otherwise each rebuild both, a pass over every entry of the coverage matrix.
pub struct Indexed<'a> {
    problem: &'a CoverProblem,
    clauses: Cow<'a, [Vec<u32>]>,
    index: InvertedIndex,
}

impl Indexed<'_> {
    /// [`CoverProblem::greedy`].
    pub fn greedy(&self, n: u32) -> Vec<u32> {
        self.problem.greedy_in(self, n)
    }
    /// [`CoverProblem::prune`].
    pub fn prune(&self, chosen: &[u32], n: u32) -> Vec<u32> {
        self.problem.prune_in(self, chosen, n)
    }
    /// [`CoverProblem::round`].
    pub fn round(&self, lp: &LpSolution, n: u32) -> Vec<u32> {
        self.problem.round_in(self, lp, n)
    }
    /// [`CoverProblem::local_search_to`].
    pub fn local_search_to(&self, start: &[u32], n: u32, moves: usize, lower_bound: usize) -> Vec<u32> {
        self.problem.local_search_in(self, start, n, moves, lower_bound)
    }
}

impl CoverProblem {
    /// The cleaned clauses and their index, for running several algorithms on this problem.
    pub fn indexed(&self) -> Indexed<'_> {
        let clauses = self.clean();
        let index = InvertedIndex::new(self.n_candidates, &clauses);
        Indexed { problem: self, clauses, index }
    }

    /// A problem of `n_candidates` candidates; each clause is sorted and deduplicated.
    ///
    /// # Errors
    /// [`CoverError::EmptyClause`] for a clause with no candidate,
    /// [`CoverError::CandidateOutOfRange`] for an index `>= n_candidates`,
    /// [`CoverError::TooManyCandidates`] beyond the `u32` index range.
    pub fn new(n_candidates: usize, mut clauses: Vec<Vec<u32>>) -> Result<Self, CoverError> {
        let max = u32::MAX as usize + 1;
        if n_candidates > max {
            return Err(CoverError::TooManyCandidates { n_candidates, max });
        }
        for (k, clause) in clauses.iter_mut().enumerate() {
            if clause.is_empty() {
                return Err(CoverError::EmptyClause { clause: k });
            }
            clause.sort_unstable();
            clause.dedup();
            if let Some(&last) = clause.last()
                && last as usize >= n_candidates
            {
                return Err(CoverError::CandidateOutOfRange { clause: k, candidate: last, n_candidates });
            }
        }
        Ok(Self { n_candidates, clauses })
    }

    /// The clauses as the algorithms need them (sorted, unique, in range). Borrowed when the
    /// fields are already valid, which is always the case after [`CoverProblem::new`].
    fn clean(&self) -> Cow<'_, [Vec<u32>]> {
        let nc = self.n_candidates;
        let valid = self
            .clauses
            .iter()
            .all(|c| c.windows(2).all(|w| w[0] < w[1]) && c.last().is_none_or(|&l| (l as usize) < nc));
        if valid {
            Cow::Borrowed(&self.clauses)
        } else {
            Cow::Owned(
                self.clauses
                    .iter()
                    .map(|c| {
                        let mut c: Vec<u32> = c.iter().copied().filter(|&x| (x as usize) < nc).collect();
                        c.sort_unstable();
                        c.dedup();
                        c
                    })
                    .collect(),
            )
        }
    }

    /// Drops duplicate clauses and every clause that is a superset of another (thesis 4.3.1:
    /// satisfying the subset satisfies the superset, so only the subset matters). Returns the
    /// number of clauses removed; the survivors keep their relative order (the first of
    /// duplicates survives).
    ///
    /// This is exact for the cover counter `n = 1` of the thesis. For `n > 1` a superset of a
    /// clause *shorter than n* is not implied by it (the short clause needs all its, say, 3
    /// candidates; the superset may need 5): use [`CoverProblem::reduce_for`] with the counter.
    pub fn reduce(&mut self) -> usize {
        self.reduce_for(1)
    }

    /// [`CoverProblem::reduce`] that stays exact for cover counter `n`: a clause `B` is dropped
    /// when it duplicates an earlier one or strictly contains a clause `A` with `|A| >= n`
    /// (then `n` landmarks in `A` are `n` landmarks in `B`). `reduce_for(0)` and
    /// `reduce_for(1)` are the same.
    ///
    /// Algorithm: clauses in order of length; each survivor that may dominate is filed under its
    /// rarest candidate (fewest clauses overall), so a later clause `B` tests only the survivors
    /// filed under one of its own candidates, each with an early-exit membership test on a
    /// stamp array. Transitivity makes testing survivors only sufficient.
    pub fn reduce_for(&mut self, n: u32) -> usize {
        let clauses = self.clean().into_owned();
        let nc = self.n_candidates;
        let m = clauses.len();
        let mut order: Vec<usize> = (0..m).collect();
        order.sort_unstable_by(|&a, &b| {
            clauses[a].len().cmp(&clauses[b].len()).then_with(|| clauses[a].cmp(&clauses[b])).then(a.cmp(&b))
        });
        let mut frequency = vec![0u32; nc];
        for &c in clauses.iter().flatten() {
            frequency[c as usize] += 1;
        }
        let min_dominator_len = (n.max(1)) as usize;
        let mut filed: Vec<Vec<u32>> = vec![Vec::new(); nc];
        // stamp[c] == rank + 1 marks the candidates of the clause being tested.
        let mut stamp = vec![0usize; nc];
        let mut keep = vec![false; m];
        let mut previous: Option<usize> = None;
        for (rank, &k) in order.iter().enumerate() {
            let b = &clauses[k];
            let duplicate = previous.is_some_and(|p| clauses[p] == *b);
            previous = Some(k);
            if duplicate {
                continue;
            }
            let mark = rank + 1;
            for &c in b {
                stamp[c as usize] = mark;
            }
            let dominated = b.iter().any(|&c| {
                filed[c as usize].iter().any(|&a| clauses[a as usize].iter().all(|&x| stamp[x as usize] == mark))
            });
            if dominated {
                continue;
            }
            keep[k] = true;
            if b.len() >= min_dominator_len
                && let Some(&key) = b.iter().min_by_key(|&&c| (frequency[c as usize], c))
            {
                filed[key as usize].push(k as u32);
            }
        }
        let kept: Vec<Vec<u32>> =
            clauses.into_iter().zip(keep).filter_map(|(clause, keep)| keep.then_some(clause)).collect();
        let removed = m - kept.len();
        self.clauses = kept;
        removed
    }

    /// The core of the program for cover counter `n`: dominated candidates removed, then the
    /// clauses reduced again ([`CoverProblem::reduce_for`]), pass after pass until one removes
    /// little (the column-domination presolve of set-cover solvers). Candidate `j` is dominated when `n`
    /// other kept candidates each lie in every clause of `j`: in a cover holding `j`, one of
    /// them is unchosen and takes its place, or all are chosen and `j` is redundant (its
    /// clauses then hold `n + 1`). So the core has the same minimum and the same LP optimum
    /// (the same swap moves fractional values), every cover of the core covers `self`, and
    /// [`CoverCore::map_cover`] takes a cover of `self` to one of the core no larger.
    ///
    /// On `placement_floor_thesis` it keeps ~540 of 2 108 candidates and ~1 500 of 5 654
    /// clauses, a seventh of the nonzeros: the exact solver and the LP work on that.
    ///
    /// Deterministic: candidates are taken by decreasing clause count, ties by index (of two
    /// equal candidates the higher goes first), and dominators among the candidates kept so
    /// far.
    pub fn core_for(&self, n: u32) -> CoverCore {
        let mut problem = Self { n_candidates: self.n_candidates, clauses: self.clean().into_owned() };
        let mut removed = Vec::new();
        // n = 0 needs nothing of any clause; there is nothing to presolve.
        if n == 0 {
            return CoverCore { problem, removed };
        }
        loop {
            let (round, considered) = problem.dominated(n);
            if round.is_empty() {
                break;
            }
            // Passes after the first find less and less (on placement_floor_rgbd_thesis, 4 600
            // candidates, then 100, then ten) at the cost of the first: stop after one that
            // removes under 1 in 50 of the candidates it looked at.
            let last = round.len() * 50 < considered;
            let mut gone = vec![false; problem.n_candidates];
            for (j, _) in &round {
                gone[*j as usize] = true;
            }
            // A clause holding a removed candidate holds its n kept dominators, so it keeps at
            // least n candidates: its need stays n, and no clause becomes empty.
            for clause in &mut problem.clauses {
                clause.retain(|&c| !gone[c as usize]);
            }
            removed.extend(round);
            problem.reduce_for(n);
            if last {
                break;
            }
        }
        CoverCore { problem, removed }
    }

    /// One pass of [`CoverProblem::core_for`]: each dominated candidate with its `n`
    /// dominators, in the order found, and the number of candidates looked at (those in a
    /// clause). The clauses are clean.
    fn dominated(&self, n: u32) -> (Vec<(u32, Vec<u32>)>, usize) {
        let nc = self.n_candidates;
        let index = InvertedIndex::new(nc, &self.clauses);
        let mut order: Vec<u32> = (0..nc as u32).filter(|&c| !index.of(c).is_empty()).collect();
        order.sort_unstable_by_key(|&c| (Reverse(index.of(c).len()), c));
        // A filter before the exact subset test: the clause indices fall into `SIGNATURE_BITS`
        // equal ranges, and a candidate's signature marks the ranges holding one of its
        // clauses; j's clauses within k's needs j's ranges within k's. Clauses of one path are
        // consecutive, so the ranges tell apart candidates passed by different paths, which is
        // what most pairs are.
        let m = self.clauses.len().max(1);
        let range_of = |clause: u32| clause as usize * SIGNATURE_BITS / m;
        let mut signatures = vec![[0u64; SIGNATURE_BITS / 64]; nc];
        for (c, sig) in signatures.iter_mut().enumerate() {
            for &k in index.of(c as u32) {
                let r = range_of(k);
                sig[r / 64] |= 1 << (r % 64);
            }
        }
        let within =
            |a: &[u64; SIGNATURE_BITS / 64], b: &[u64; SIGNATURE_BITS / 64]| a.iter().zip(b).all(|(x, y)| x & !y == 0);
        let want = n as usize;
        let mut kept = vec![false; nc];
        let mut out = Vec::new();
        for &j in &order {
            let of_j = index.of(j);
            let sig_j = &signatures[j as usize];
            // A dominator lies in every clause of j: the shortest one lists every possible one.
            let Some(&shortest) = of_j.iter().min_by_key(|&&k| (self.clauses[k as usize].len(), k)) else {
                continue;
            };
            let mut by = Vec::with_capacity(want);
            for &k in &self.clauses[shortest as usize] {
                if k != j
                    && kept[k as usize]
                    && within(sig_j, &signatures[k as usize])
                    && is_sorted_subset(of_j, index.of(k))
                {
                    by.push(k);
                    if by.len() == want {
                        break;
                    }
                }
            }
            if by.len() == want {
                out.push((j, by));
            } else {
                kept[j as usize] = true;
            }
        }
        (out, order.len())
    }

    /// Number of distinct candidates appearing in any clause.
    pub fn used_candidates(&self) -> usize {
        let mut seen = vec![false; self.n_candidates];
        for &c in self.clean().iter().flatten() {
            seen[c as usize] = true;
        }
        seen.into_iter().filter(|&s| s).count()
    }

    /// Greedy n-cover (thesis 4.3.3 with the cover counters of 4.6.2): repeatedly pick the
    /// candidate in the most still-open clauses (ties: lowest index, so the result is
    /// deterministic), decrement the counters of its clauses and drop those that reach zero.
    /// Returns the candidates in the order picked. `n = 0` needs nothing and returns nothing.
    ///
    /// A lazy max-heap keeps it `O((nnz + picks) log n_candidates)`: scores only decrease, so
    /// a popped entry whose stored score is current is the true maximum (a stale entry is
    /// re-pushed with its current score).
    pub fn greedy(&self, n: u32) -> Vec<u32> {
        self.greedy_in(&self.indexed(), n)
    }

    fn greedy_in(&self, ix: &Indexed<'_>, n: u32) -> Vec<u32> {
        let (clauses, index) = (&ix.clauses[..], &ix.index);
        let nc = self.n_candidates;
        let mut need: Vec<u32> = clauses.iter().map(|c| need_of(n, c.len())).collect();
        let mut open = need.iter().filter(|&&x| x > 0).count();
        let mut score = vec![0u32; nc];
        if n > 0 {
            for (c, s) in score.iter_mut().enumerate() {
                *s = index.of(c as u32).len() as u32;
            }
        }
        let mut heap: BinaryHeap<(u32, Reverse<u32>)> =
            (0..nc as u32).filter(|&c| score[c as usize] > 0).map(|c| (score[c as usize], Reverse(c))).collect();
        let mut chosen_mask = vec![false; nc];
        let mut chosen = Vec::new();
        while open > 0 {
            let Some((stored, Reverse(c))) = heap.pop() else { break };
            let current = score[c as usize];
            if chosen_mask[c as usize] || current == 0 {
                continue;
            }
            if stored != current {
                heap.push((current, Reverse(c)));
                continue;
            }
            chosen_mask[c as usize] = true;
            chosen.push(c);
            score[c as usize] = 0;
            for &k in index.of(c) {
                let k = k as usize;
                if need[k] == 0 {
                    continue;
                }
                need[k] -= 1;
                if need[k] == 0 {
                    open -= 1;
                    for &d in &clauses[k] {
                        if !chosen_mask[d as usize] {
                            score[d as usize] -= 1;
                        }
                    }
                }
            }
        }
        chosen
    }

    /// The LP relaxation `min sum a_i` s.t. `sum_{i in clause} a_i >= need`, `0 <= a_i <= 1`
    /// (thesis 4.3.2): its optimum is the lower bound `m_b`.
    ///
    /// # Errors
    /// [`CoverError::Solver`] on a numerical failure of the simplex.
    pub fn lp_relaxation(&self, n: u32) -> Result<LpSolution, CoverError> {
        self.lp_relaxation_with(n, &Microlp)
    }

    /// [`CoverProblem::lp_relaxation`] solved by `solver` (a degenerate LP has many optima:
    /// each solver finds its own, with the same objective up to round-off).
    ///
    /// # Errors
    /// [`CoverError::Solver`] on a numerical failure of the solver.
    pub fn lp_relaxation_with(&self, n: u32, solver: &dyn MilpSolver) -> Result<LpSolution, CoverError> {
        let milp = self.milp(n, &[]);
        let mut values = vec![0.0; self.n_candidates];
        if milp.rows.is_empty() {
            return Ok(LpSolution { objective: 0.0, values });
        }
        let (objective, x) = solver.relaxation(&milp)?;
        for (&c, v) in milp.candidates.iter().zip(x) {
            values[c as usize] = v;
        }
        Ok(LpSolution { objective, values })
    }

    /// The covering program over the used candidates (an unused candidate is 0 in every
    /// optimum, so leaving it out shrinks the program without changing it), rows of need 0
    /// left out, with `start` (candidate indices) as its start assignment.
    fn milp(&self, n: u32, start: &[u32]) -> CoverMilp {
        let clauses = self.clean();
        let mut var_of: Vec<Option<u32>> = vec![None; self.n_candidates];
        let mut candidates = Vec::new();
        let mut rows = Vec::new();
        for clause in clauses.iter() {
            let need = need_of(n, clause.len());
            if need == 0 {
                continue;
            }
            let row = clause
                .iter()
                .map(|&c| {
                    *var_of[c as usize].get_or_insert_with(|| {
                        candidates.push(c);
                        (candidates.len() - 1) as u32
                    })
                })
                .collect();
            rows.push((row, need));
        }
        let mut on = vec![false; candidates.len()];
        for &c in start {
            if let Some(Some(j)) = var_of.get(c as usize) {
                on[*j as usize] = true;
            }
        }
        CoverMilp { candidates, rows, start: on }
    }

    /// The thesis' rounding of the LP solution (4.4.1): candidates by decreasing `a_i` (ties:
    /// lowest index; a missing or NaN value counts as lowest), each added in turn until every
    /// clause is covered `n` times. Returns the candidates in the order added; its size is the
    /// upper bound `M_b`.
    ///
    /// Like the thesis, this does *not* drop landmarks that later ones make redundant, nor skip
    /// a candidate that covers no open clause when its turn comes: that is what `M_b` measures.
    /// [`CoverProblem::prune`] removes the redundant ones afterwards if wanted. Every clause's
    /// support in an LP optimum has at least `need` positive entries, so the walk stops before
    /// the zero-valued candidates except for solver round-off.
    pub fn round(&self, lp: &LpSolution, n: u32) -> Vec<u32> {
        self.round_in(&self.indexed(), lp, n)
    }

    fn round_in(&self, ix: &Indexed<'_>, lp: &LpSolution, n: u32) -> Vec<u32> {
        let clauses = &ix.clauses[..];
        let nc = self.n_candidates;
        let value = |c: u32| lp.values.get(c as usize).copied().filter(|v| !v.is_nan()).unwrap_or(f64::NEG_INFINITY);
        let mut order: Vec<u32> = (0..nc as u32).collect();
        order.sort_by(|&a, &b| value(b).total_cmp(&value(a)).then(a.cmp(&b)));
        let index = &ix.index;
        let mut need: Vec<u32> = clauses.iter().map(|c| need_of(n, c.len())).collect();
        let mut open = need.iter().filter(|&&x| x > 0).count();
        let mut chosen = Vec::new();
        for c in order {
            if open == 0 {
                break;
            }
            chosen.push(c);
            for &k in index.of(c) {
                let k = k as usize;
                if need[k] > 0 {
                    need[k] -= 1;
                    if need[k] == 0 {
                        open -= 1;
                    }
                }
            }
        }
        chosen
    }

    /// Drops redundant landmarks from a cover: tries each chosen candidate in reverse order
    /// (the last added first) and removes it when every clause stays covered `n` times.
    /// Not part of the thesis; the result is a minimal (not minimum) cover if `chosen` was a
    /// cover. Out-of-range and repeated entries of `chosen` are dropped.
    pub fn prune(&self, chosen: &[u32], n: u32) -> Vec<u32> {
        self.prune_in(&self.indexed(), chosen, n)
    }

    fn prune_in(&self, ix: &Indexed<'_>, chosen: &[u32], n: u32) -> Vec<u32> {
        let (clauses, index) = (&ix.clauses[..], &ix.index);
        let nc = self.n_candidates;
        let mut mask = vec![false; nc];
        let mut kept: Vec<u32> = Vec::with_capacity(chosen.len());
        for &c in chosen {
            if (c as usize) < nc && !mask[c as usize] {
                mask[c as usize] = true;
                kept.push(c);
            }
        }
        // slack[k] = chosen members of clause k minus its need (negative: under-covered).
        let mut slack: Vec<i64> = clauses
            .iter()
            .map(|clause| {
                clause.iter().filter(|&&c| mask[c as usize]).count() as i64 - i64::from(need_of(n, clause.len()))
            })
            .collect();
        for i in (0..kept.len()).rev() {
            let c = kept[i];
            if index.of(c).iter().all(|&k| slack[k as usize] > 0) {
                for &k in index.of(c) {
                    slack[k as usize] -= 1;
                }
                mask[c as usize] = false;
            }
        }
        kept.retain(|&c| mask[c as usize]);
        kept
    }

    /// Exact minimum n-cover by MILP with `solver`, exploring at most `node_limit`
    /// branch-and-bound nodes (a deterministic budget: the answer does not depend on the
    /// machine's speed), starting from `start` (a cover, e.g. the heuristic's): the solver may
    /// use it as its incumbent, and it is the best found whenever the solver ends with nothing
    /// smaller (a start that is not a cover is only offered to the solver).
    ///
    /// # Errors
    /// [`CoverError::Solver`] on a numerical failure of the solver, or when the cover it
    /// returns leaves a clause under-covered (a solver bug the rounding of binaries would hide).
    pub fn exact(
        &self,
        n: u32,
        start: &[u32],
        node_limit: u64,
        solver: &dyn MilpSolver,
    ) -> Result<ExactOutcome, CoverError> {
        let milp = self.milp(n, start);
        let result = if milp.rows.is_empty() { None } else { Some(solver.solve(&milp, node_limit)?) };
        self.exact_outcome(n, start, &milp.candidates, result, solver.name())
    }

    /// The solve of [`CoverProblem::exact`] for a solver that does not read the start
    /// ([`MilpSolver::uses_start`] false), begun before the start is known (beside the LP and
    /// the local searches that find it); [`CoverProblem::exact_after`] then gives exactly what
    /// `exact` gives. `None` when `cancel` stopped it.
    ///
    /// # Errors
    /// As [`CoverProblem::exact`].
    pub fn exact_early(
        &self,
        n: u32,
        node_limit: u64,
        solver: &dyn MilpSolver,
        cancel: &AtomicBool,
    ) -> Result<Option<EarlyExact>, CoverError> {
        let milp = self.milp(n, &[]);
        let result = if milp.rows.is_empty() {
            None
        } else {
            match solver.solve_cancellable(&milp, node_limit, cancel)? {
                Some(r) => Some(r),
                None => return Ok(None),
            }
        };
        Ok(Some(EarlyExact { candidates: milp.candidates, result, solver: solver.name() }))
    }

    /// [`CoverProblem::exact`] of `start` from the early solve `early` of the same problem and
    /// `n`.
    ///
    /// # Errors
    /// As [`CoverProblem::exact`].
    pub fn exact_after(&self, n: u32, start: &[u32], early: EarlyExact) -> Result<ExactOutcome, CoverError> {
        self.exact_outcome(n, start, &early.candidates, early.result, early.solver)
    }

    /// The outcome of a solve (variable `j` is candidate `candidates[j]`; `None` for a program
    /// without rows, which the empty cover meets) and the start.
    fn exact_outcome(
        &self,
        n: u32,
        start: &[u32],
        candidates: &[u32],
        result: Option<MilpResult>,
        solver: &str,
    ) -> Result<ExactOutcome, CoverError> {
        let Some(result) = result else {
            return Ok(ExactOutcome { best: Some(Vec::new()), lower_bound: 0, optimal: true, nodes: 0 });
        };
        let found = result.best.map(|vars| {
            let mut chosen: Vec<u32> = vars.iter().map(|&j| candidates[j as usize]).collect();
            chosen.sort_unstable();
            chosen
        });
        if let Some(chosen) = &found {
            let missed = self.uncovered(chosen, n);
            if missed != 0 {
                return Err(CoverError::Solver(format!(
                    "{solver}'s cover leaves {missed} clauses under-covered after rounding its binaries"
                )));
            }
        }
        // The objective is an integer: a bound b proves ceil(b) (less the solver's tolerance),
        // and a solver's proof of optimality proves its cover's size.
        let mut lower_bound = (result.bound - BOUND_TOL).ceil().max(0.0) as usize;
        if result.optimal
            && let Some(chosen) = &found
        {
            lower_bound = lower_bound.max(chosen.len());
        }
        // The start, when it is a cover and the solver found nothing smaller, is the best found.
        let mut start_cover: Vec<u32> = start.iter().copied().filter(|&c| (c as usize) < self.n_candidates).collect();
        start_cover.sort_unstable();
        start_cover.dedup();
        let best = match found {
            Some(f) if self.uncovered(&start_cover, n) != 0 || f.len() <= start_cover.len() => Some(f),
            _ if self.uncovered(&start_cover, n) == 0 => Some(start_cover),
            f => f,
        };
        if let Some(b) = &best {
            // A cover smaller than a claimed bound refutes the claim: the cover stands.
            lower_bound = lower_bound.min(b.len());
        }
        let optimal = best.as_ref().is_some_and(|b| b.len() == lower_bound);
        Ok(ExactOutcome { best, lower_bound, optimal, nodes: result.nodes })
    }

    /// Local search from the cover `start` (thesis-free; what set-cover tools do after a
    /// greedy): redundant landmarks are pruned first, then each move adds one unchosen
    /// candidate and drops every chosen one it makes redundant, taken when it drops two or
    /// more (the cover shrinks). When no such move exists, a sideways move (add one, drop
    /// one) is taken with a tabu list so the search does not undo it at once; `moves` bounds
    /// the number of sideways moves (a deterministic budget). Returns the best cover seen,
    /// sorted ascending; it is never larger than the pruned `start`.
    ///
    /// Moves are scanned in candidate order and ties resolve to the lowest index, so the
    /// result is a function of the problem and `start` alone.
    pub fn local_search(&self, start: &[u32], n: u32, moves: usize) -> Vec<u32> {
        self.local_search_to(start, n, moves, 0)
    }

    /// [`CoverProblem::local_search`] that stops as soon as the cover has `lower_bound`
    /// landmarks (a proven bound, e.g. the LP's `ceil(m_b)`: no move can do better).
    pub fn local_search_to(&self, start: &[u32], n: u32, moves: usize, lower_bound: usize) -> Vec<u32> {
        self.local_search_in(&self.indexed(), start, n, moves, lower_bound)
    }

    fn local_search_in(&self, ix: &Indexed<'_>, start: &[u32], n: u32, moves: usize, lower_bound: usize) -> Vec<u32> {
        let (clauses, index) = (&ix.clauses[..], &ix.index);
        let nc = self.n_candidates;
        let pruned = self.prune_in(ix, start, n);
        let mut state = SwapState::new(clauses, index, nc, n, &pruned);
        if state.slack.iter().any(|&s| s < 0) {
            // Not a cover: nothing to improve on.
            let mut out = pruned;
            out.sort_unstable();
            return out;
        }
        let mut size = pruned.len();
        let mut best: Vec<u32> = pruned;
        best.sort_unstable();
        // tabu_until[c]: the step before which c may not be added back (removed ones) or
        // removed (added ones).
        let mut tabu_until = vec![0usize; nc];
        const TABU_MOVES: usize = 7;
        let mut sideways = 0usize;
        let mut count = vec![0u32; nc];
        let mut touched: Vec<u32> = Vec::new();
        let mut removable: Vec<u32> = Vec::new();
        let mut step = 0usize;
        while size > lower_bound {
            step += 1;
            // The best move over all unchosen candidates: most landmarks dropped.
            let mut best_move: Option<(u32, Vec<u32>)> = None;
            for c in 0..nc as u32 {
                if state.chosen[c as usize] || index.of(c).is_empty() || tabu_until[c as usize] > step {
                    continue;
                }
                // A chosen d can go once c is in iff every tight clause of d holds c: count,
                // per d, the tight clauses of c that hold it.
                touched.clear();
                for &k in index.of(c) {
                    if state.slack[k as usize] == 0 {
                        for &d in &state.members[k as usize] {
                            if count[d as usize] == 0 {
                                touched.push(d);
                            }
                            count[d as usize] += 1;
                        }
                    }
                }
                removable.clear();
                for &d in &touched {
                    if count[d as usize] == state.tight[d as usize] && tabu_until[d as usize] <= step {
                        removable.push(d);
                    }
                    count[d as usize] = 0;
                }
                if removable.is_empty() || best_move.as_ref().is_some_and(|(_, r)| removable.len() <= r.len()) {
                    continue;
                }
                removable.sort_unstable();
                // Each alone can go; together they may not (two sharing a clause that c's
                // arrival leaves with one spare): drop them in order while the cover holds.
                let dropped = if removable.len() == 1 { removable.clone() } else { state.trial(c, &removable) };
                if best_move.as_ref().is_none_or(|(_, r)| dropped.len() > r.len()) {
                    best_move = Some((c, dropped));
                }
            }
            let Some((c, drop)) = best_move else { break };
            if drop.len() < 2 {
                if sideways >= moves {
                    break;
                }
                sideways += 1;
            }
            state.add(c);
            tabu_until[c as usize] = step + TABU_MOVES;
            for &d in &drop {
                state.remove(d);
                tabu_until[d as usize] = step + TABU_MOVES;
            }
            size = size + 1 - drop.len();
            if size < best.len() {
                best = (0..nc as u32).filter(|&x| state.chosen[x as usize]).collect();
            }
        }
        best
    }

    /// The number of clauses that `chosen` does not cover `min(n, len)` times (0: a feasible
    /// deployment). Repeated entries of `chosen` count once; out-of-range entries are ignored.
    pub fn uncovered(&self, chosen: &[u32], n: u32) -> usize {
        let mut mask = vec![false; self.n_candidates];
        for &c in chosen {
            if let Some(m) = mask.get_mut(c as usize) {
                *m = true;
            }
        }
        self.clean()
            .iter()
            .filter(|clause| {
                (clause.iter().filter(|&&c| mask[c as usize]).count() as u64) < u64::from(need_of(n, clause.len()))
            })
            .count()
    }

    /// The binary program as a CPLEX LP file: `Minimize` the sum of all `l<i>`, one constraint
    /// `c<k>: l3 + l7 + ... >= need` per clause (in order), `Bounds` `0 <= l<i> <= 1`, every
    /// variable in `Binaries`, `End`. Lines are wrapped well under the format's 255-character
    /// limit (continuation lines start with a space).
    pub fn to_cplex_lp(&self, n: u32) -> String {
        /// Wrap before a line would exceed this; leaves room for one more token under 255.
        const WRAP: usize = 200;
        fn push_tokens(out: &mut String, first: &str, tokens: impl Iterator<Item = String>) {
            let mut line = String::from(first);
            for token in tokens {
                if line.len() + 1 + token.len() > WRAP {
                    out.push_str(&line);
                    out.push('\n');
                    line.clear();
                }
                line.push(' ');
                line.push_str(&token);
            }
            out.push_str(&line);
            out.push('\n');
        }
        let clauses = self.clean();
        let nc = self.n_candidates;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "\\ locus landmark placement: {nc} candidates, {} clauses, cover counter n = {n}",
            clauses.len()
        );
        out.push_str("Minimize\n");
        if nc == 0 {
            out.push_str(" obj: 0 l0\n");
        } else {
            push_tokens(
                &mut out,
                " obj:",
                (0..nc).enumerate().map(|(i, c)| if i == 0 { format!("l{c}") } else { format!("+ l{c}") }),
            );
        }
        out.push_str("Subject To\n");
        for (k, clause) in clauses.iter().enumerate() {
            let need = need_of(n, clause.len());
            let terms = clause
                .iter()
                .enumerate()
                .map(|(i, c)| if i == 0 { format!("l{c}") } else { format!("+ l{c}") })
                .chain(std::iter::once(format!(">= {need}")));
            push_tokens(&mut out, &format!(" c{k}:"), terms);
        }
        out.push_str("Bounds\n");
        for c in 0..nc {
            let _ = writeln!(out, " 0 <= l{c} <= 1");
        }
        out.push_str("Binaries\n");
        if nc > 0 {
            push_tokens(&mut out, "", (0..nc).map(|c| format!("l{c}")));
        }
        out.push_str("End\n");
        out
    }
}

/// `zeta(m, 0..=m_max)` for one `n`: `table[m]` is the probability of missing `n`
/// consecutive landmarks among `m` (thesis 4.6.2), bottom-up memoisation of the recursion.
fn zeta_table(m_max: u32, n: u32, miss_probability: f64) -> Vec<f64> {
    let f = miss_probability;
    let len = m_max as usize + 1;
    if n == 0 {
        // "Missing 0 consecutive landmarks" always happens: f^0 = 1 and the sum is empty.
        return vec![1.0; len];
    }
    let mut table = vec![0.0; len];
    if n > m_max {
        return table;
    }
    let n_us = n as usize;
    // weights[j - 1] = (1 - f) f^(j - 1): the first hit is the j-th landmark.
    let mut weights = Vec::with_capacity(n_us);
    let mut power = 1.0;
    for _ in 0..n_us {
        weights.push((1.0 - f) * power);
        power *= f;
    }
    let all_missed = power; // f^n
    for m in n_us..len {
        let tail: f64 = weights.iter().enumerate().map(|(j, w)| w * table[m - j - 1]).sum();
        table[m] = all_missed + tail;
    }
    table
}

/// `zeta(m, n)` of thesis 4.6.2: the probability of missing `n` consecutive landmarks among the
/// `m` a path passes, each missed independently with probability `miss_probability`
/// (`varsigma_f`).
///
/// `zeta(m, n) = 0` if `n > m`, else `f^n + sum_{j=1..n} (1 - f) f^(j-1) zeta(m - j, n)`: either
/// the first `n` are all missed, or the first hit is the `j`-th and the rest starts afresh. The
/// printed sum bound `n_i` is read as `n`. Computed bottom-up in `O(m n)` time. Returns NaN when
/// `miss_probability` is not in `[0, 1]` (use [`smallest_cover_counter`] for a checked call);
/// `zeta(m, 0) = 1`.
pub fn zeta(m: u32, n: u32, miss_probability: f64) -> f64 {
    if !(0.0..=1.0).contains(&miss_probability) {
        return f64::NAN;
    }
    zeta_table(m, n, miss_probability)[m as usize]
}

/// The smallest cover counter `n >= 1` such that `1 - zeta(m_i(n), n) > varsigma_d` for every
/// path `i` (thesis (4.8)). `landmarks_per_path(n)` solves the placement for counter `n` and
/// returns the number of landmarks `m_i` each path passes; it is called for `n = 1, 2, ...`
/// because `m_i` grows with `n` (the thesis' iterative scheme).
///
/// Note that by the recursion a path passing fewer than `n` landmarks has `zeta = 0`: whether
/// such a path is covered at all is the placement's business, not (4.8)'s.
///
/// # Errors
/// [`CoverError::InvalidParameter`] for `varsigma_d` outside `[0, 1)`, `miss_probability`
/// outside `[0, 1]` or `n_max = 0`; [`CoverError::NoPaths`] when the callback returns no path;
/// [`CoverError::CounterNotFound`] when `n_max` is reached, naming the worst path.
pub fn smallest_cover_counter(
    varsigma_d: f64,
    miss_probability: f64,
    n_max: u32,
    mut landmarks_per_path: impl FnMut(u32) -> Vec<u32>,
) -> Result<u32, CoverError> {
    if !(0.0..1.0).contains(&varsigma_d) {
        return Err(CoverError::InvalidParameter {
            name: "varsigma_d",
            value: varsigma_d,
            expected: "a probability in [0, 1) (condition (4.8) is strict)",
        });
    }
    if !(0.0..=1.0).contains(&miss_probability) {
        return Err(CoverError::InvalidParameter {
            name: "miss_probability",
            value: miss_probability,
            expected: "a probability in [0, 1]",
        });
    }
    if n_max == 0 {
        return Err(CoverError::InvalidParameter { name: "n_max", value: 0.0, expected: "at least 1" });
    }
    let mut worst = (0usize, 0u32, 0.0f64);
    for n in 1..=n_max {
        let m = landmarks_per_path(n);
        let Some(&m_max) = m.iter().max() else { return Err(CoverError::NoPaths { n }) };
        let table = zeta_table(m_max, n, miss_probability);
        let (path, &m_worst) = m
            .iter()
            .enumerate()
            .max_by(|(i, a), (j, b)| table[**a as usize].total_cmp(&table[**b as usize]).then(j.cmp(i)))
            .unwrap_or((0, &0)); // non-empty: checked above
        let detection = 1.0 - table[m_worst as usize];
        if detection > varsigma_d {
            return Ok(n);
        }
        worst = (path, m_worst, detection);
    }
    Err(CoverError::CounterNotFound {
        n_max,
        varsigma_d,
        worst_path: worst.0,
        m: worst.1,
        detection_probability: worst.2,
    })
}

/// Random deployment baseline (thesis Fig. 4.5): `round(fraction * n_candidates)` distinct
/// candidates drawn uniformly with `rng`, returned sorted ascending. `fraction` is clamped to
/// `[0, 1]` (NaN draws none); the same seed gives the same set.
pub fn random_deployment<R: rand::Rng + ?Sized>(n_candidates: usize, fraction: f64, rng: &mut R) -> Vec<u32> {
    let n = n_candidates.min(u32::MAX as usize + 1);
    let fraction = if fraction.is_nan() { 0.0 } else { fraction.clamp(0.0, 1.0) };
    // fraction * n <= n, so the rounded amount never exceeds the length.
    let amount = ((fraction * n as f64).round() as usize).min(n);
    let mut chosen: Vec<u32> = rand::seq::index::sample(rng, n, amount).into_iter().map(|i| i as u32).collect();
    chosen.sort_unstable();
    chosen
}

#[cfg(test)]
mod tests {
    use super::super::solver::Microlp;
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Thesis Table 4.1 with 0-based candidates (l1 -> 0, ..., l10 -> 9).
    fn table_4_1() -> CoverProblem {
        CoverProblem::new(
            10,
            vec![
                vec![0, 1, 7, 8],    // gamma_{2,3}
                vec![1, 2, 5],       // gamma_{4,1}
                vec![1, 3],          // gamma_{3,2}
                vec![0, 2, 4, 6, 9], // gamma_{3,4}
                vec![2, 4, 6, 9],    // gamma_{3,5}
            ],
        )
        .unwrap()
    }

    #[test]
    fn table_4_1_reduce_drops_gamma_3_4() {
        let mut p = table_4_1();
        assert_eq!(p.reduce(), 1);
        assert_eq!(p.clauses, vec![vec![0, 1, 7, 8], vec![1, 2, 5], vec![1, 3], vec![2, 4, 6, 9]]);
        assert_eq!(p.used_candidates(), 10);
    }

    #[test]
    fn table_4_1_greedy_picks_l2_then_one_more() {
        let p = table_4_1();
        let g = p.greedy(1);
        // l2 (index 1) covers three clauses, tied with l3 (index 2): lowest index wins; then
        // l3, l5, l7, l10 all close the two remaining clauses and l3 is the lowest.
        assert_eq!(g, vec![1, 2]);
        assert_eq!(p.uncovered(&g, 1), 0);
        assert_eq!(p.uncovered(&[1], 1), 2);
    }

    #[test]
    fn table_4_1_bounds_and_exact() {
        let p = table_4_1();
        let lp = p.lp_relaxation(1).unwrap();
        // The two disjoint clauses {1,3} and {2,4,6,9} need 1 each: m_b >= 2, and {1,2} reaches it.
        assert!((lp.objective - 2.0).abs() < 1e-7, "m_b = {}", lp.objective);
        let exact = p.exact(1, &p.greedy(1), 1000, &Microlp).unwrap();
        assert!(exact.optimal && exact.lower_bound == 2, "{exact:?}");
        assert_eq!(exact.best.map(|b| b.len()), Some(2));
        let rounded = p.round(&lp, 1);
        assert_eq!(p.uncovered(&rounded, 1), 0);
        assert!(rounded.len() >= 2);
    }

    #[test]
    fn sorted_subset_by_galloping() {
        let b: Vec<u32> = (0..100).map(|x| 3 * x).collect();
        assert!(is_sorted_subset(&[], &b));
        assert!(is_sorted_subset(&[0, 3, 297], &b));
        assert!(is_sorted_subset(&b, &b));
        assert!(!is_sorted_subset(&[1], &b));
        assert!(!is_sorted_subset(&[0, 298], &b));
        assert!(!is_sorted_subset(&[300], &b));
        assert!(!is_sorted_subset(&[0], &[]));
        // Each element in turn, against a linear membership test.
        for x in 0..310 {
            assert_eq!(is_sorted_subset(&[x], &b), b.contains(&x), "{x}");
            if x > 0 {
                assert_eq!(is_sorted_subset(&[0, x], &b), b.contains(&x), "0, {x}");
            }
        }
    }

    #[test]
    fn core_at_a_size_where_signature_ranges_merge() {
        use rand::RngExt;
        // Corridor-like clauses (a window of 6 of 100 lattice candidates plus two strays),
        // more than the signature's 1 024 ranges after the reduction, so ranges hold several
        // clauses and later passes stop on the 1-in-50 rule. Candidate 100 + c / 10 joins
        // half the windows that hold c..c+3: dominated by those four.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (lattice, nc) = (100u32, 110u32);
        let clauses: Vec<Vec<u32>> = (0..2500)
            .map(|_| {
                let a = rng.random_range(0..lattice - 6);
                let mut c: Vec<u32> = (a..a + 6).collect();
                c.extend([rng.random_range(0..lattice), rng.random_range(0..lattice)]);
                if let Some(d) = (a..=a + 2).find(|d| d % 10 == 0)
                    && rng.random_bool(0.5)
                {
                    c.push(lattice + d / 10);
                }
                c
            })
            .collect();
        let unreduced = CoverProblem::new(nc as usize, clauses).unwrap();
        for n in [1, 2, 4] {
            let mut p = unreduced.clone();
            p.reduce_for(n);
            let core = p.core_for(n);
            if n == 4 {
                assert!(p.clauses.len() > SIGNATURE_BITS, "{} clauses", p.clauses.len());
            }
            assert!(core.removed() > 0, "n = {n}");
            assert_eq!(core.problem.used_candidates() + core.removed(), p.used_candidates(), "n = {n}");
            let (lp, lp_core) = (p.lp_relaxation(n).unwrap(), core.problem.lp_relaxation(n).unwrap());
            assert!(
                (lp.objective - lp_core.objective).abs() < 1e-6,
                "n = {n}: {} vs {}",
                lp.objective,
                lp_core.objective
            );
            for cover in [p.greedy(n), (0..nc).collect()] {
                let mapped = core.map_cover(&cover);
                assert_eq!(core.problem.uncovered(&mapped, n), 0, "n = {n}");
                assert!(mapped.len() <= cover.len());
            }
            assert_eq!(p.uncovered(&core.problem.greedy(n), n), 0, "n = {n}");
        }
    }

    #[test]
    fn core_removes_dominated_candidates_and_maps_covers() {
        // 0 lies only where 1 does, and so does 2: with n = 1 both go, and {1} is the core.
        let p = CoverProblem::new(4, vec![vec![0, 1], vec![1, 2], vec![1, 3, 2]]).unwrap();
        let core = p.core_for(1);
        assert_eq!(core.problem.clauses, vec![vec![1]]);
        assert_eq!(core.removed(), 3);
        assert_eq!(core.map_cover(&[0, 2]), vec![1]);
        assert_eq!(core.map_cover(&[1, 3]), vec![1]);
        // With n = 2, candidate 0 would need two dominators in {0, 1}: nothing goes but 3
        // (dominated by 1 and 2, whose clauses hold it), and the clauses stay.
        let core = p.core_for(2);
        assert_eq!(core.removed(), 1);
        assert_eq!(core.problem.clauses, vec![vec![0, 1], vec![1, 2]]);
        assert_eq!(core.map_cover(&[0, 1, 3]), vec![0, 1, 2]);
        // n = 0 needs nothing: the problem as it is.
        assert_eq!(p.core_for(0).problem, p);
    }

    #[test]
    fn new_rejects_bad_clauses_and_normalises() {
        assert_eq!(CoverProblem::new(3, vec![vec![0], vec![]]), Err(CoverError::EmptyClause { clause: 1 }));
        assert_eq!(
            CoverProblem::new(3, vec![vec![2, 3, 1]]),
            Err(CoverError::CandidateOutOfRange { clause: 0, candidate: 3, n_candidates: 3 })
        );
        let p = CoverProblem::new(4, vec![vec![3, 1, 1, 0]]).unwrap();
        assert_eq!(p.clauses, vec![vec![0, 1, 3]]);
        let msg = CoverProblem::new(3, vec![vec![5]]).unwrap_err().to_string();
        assert!(msg.contains("clauses[0]") && msg.contains("0..3"), "{msg}");
    }

    #[test]
    fn methods_tolerate_a_directly_built_invalid_problem() {
        let p = CoverProblem { n_candidates: 3, clauses: vec![vec![2, 0, 0, 7], vec![1]] };
        let g = p.greedy(1);
        assert_eq!(p.uncovered(&g, 1), 0);
        assert_eq!(p.used_candidates(), 3);
        let lp = p.lp_relaxation(1).unwrap();
        assert!((lp.objective - 2.0).abs() < 1e-7);
    }

    #[test]
    fn reduce_keeps_duplicates_once_and_order() {
        let mut p = CoverProblem::new(6, vec![vec![4, 5], vec![0, 1, 2], vec![4, 5], vec![0, 1], vec![3]]).unwrap();
        assert_eq!(p.reduce(), 2);
        assert_eq!(p.clauses, vec![vec![4, 5], vec![0, 1], vec![3]]);
    }

    #[test]
    fn reduce_for_keeps_supersets_of_clauses_shorter_than_n() {
        // {0,1} needs both under n = 3; {0,1,2,3} needs 3: not implied, so it must stay.
        let base = CoverProblem::new(5, vec![vec![0, 1], vec![0, 1, 2, 3], vec![0, 1, 2, 3, 4]]).unwrap();
        let mut p1 = base.clone();
        assert_eq!(p1.reduce(), 2);
        let mut p3 = base.clone();
        // {0,1,2,3} (length 4 >= 3) still dominates {0,...,4}.
        assert_eq!(p3.reduce_for(3), 1);
        assert_eq!(p3.clauses, vec![vec![0, 1], vec![0, 1, 2, 3]]);
        // Plain reduce would lose feasibility information: {0,1} alone is covered "3 times" by {0,1}.
        assert_eq!(base.uncovered(&[0, 1], 3), 2);
        assert_eq!(p1.uncovered(&[0, 1], 3), 0);
        assert_eq!(p3.uncovered(&[0, 1], 3), 1);
    }

    #[test]
    fn greedy_n_cover_counts_and_short_clauses() {
        let p = CoverProblem::new(6, vec![vec![0, 1, 2, 3], vec![2, 3, 4, 5], vec![5]]).unwrap();
        let g = p.greedy(2);
        assert_eq!(p.uncovered(&g, 2), 0);
        // Clause {5} needs min(2, 1) = 1: it is covered by 5 alone.
        assert!(g.contains(&5));
        // 2 and 3 are in both long clauses, then 5 for the short one: 3 landmarks.
        assert_eq!(g, vec![2, 3, 5]);
        assert!(p.greedy(0).is_empty());
    }

    #[test]
    fn prune_removes_redundant_landmarks() {
        let p = table_4_1();
        let all: Vec<u32> = (0..10).collect();
        let pruned = p.prune(&all, 1);
        assert_eq!(p.uncovered(&pruned, 1), 0);
        // Removing any one more landmark must break coverage: minimality.
        for i in 0..pruned.len() {
            let mut fewer = pruned.clone();
            fewer.remove(i);
            assert!(p.uncovered(&fewer, 1) > 0);
        }
    }

    /// Probability of a run of at least `n` misses among `m`, by enumerating all 2^m patterns.
    fn zeta_brute(m: u32, n: u32, f: f64) -> f64 {
        let mut total = 0.0;
        for pattern in 0u32..(1 << m) {
            // bit set = missed
            let mut run = 0;
            let mut hit = false;
            for i in 0..m {
                if pattern >> i & 1 == 1 {
                    run += 1;
                    if run >= n {
                        hit = true;
                    }
                } else {
                    run = 0;
                }
            }
            if hit {
                let misses = pattern.count_ones() as i32;
                total += f.powi(misses) * (1.0 - f).powi(m as i32 - misses);
            }
        }
        total
    }

    #[test]
    fn zeta_matches_brute_force_enumeration() {
        for &f in &[0.0, 0.1, 0.4, 0.75, 1.0] {
            for m in 0..=12 {
                for n in 1..=13 {
                    let z = zeta(m, n, f);
                    let b = zeta_brute(m, n, f);
                    // Both sum at most 4096 terms of order 1: round-off stays below 1e-12.
                    assert!((z - b).abs() < 1e-12, "m={m} n={n} f={f}: {z} vs {b}");
                }
            }
        }
    }

    #[test]
    fn zeta_is_monotone_and_handles_edges() {
        let f = 0.4;
        for n in 1..=8 {
            for m in 0..200 {
                assert!(zeta(m + 1, n, f) >= zeta(m, n, f) - 1e-15, "increasing in m");
                assert!(zeta(m, n + 1, f) <= zeta(m, n, f) + 1e-15, "decreasing in n");
            }
        }
        assert_eq!(zeta(3, 4, f), 0.0);
        assert_eq!(zeta(5, 0, f), 1.0);
        assert!((zeta(4, 4, f) - f.powi(4)).abs() < 1e-15);
        assert!(zeta(3, 1, 1.5).is_nan());
        // A long path with a certain miss rate eventually misses n in a row.
        assert!(zeta(1000, 3, 0.4) > 0.999);
    }

    #[test]
    fn smallest_cover_counter_iterates_and_fails_cleanly() {
        // m_i(n) = 4 n landmarks on two paths: with f = 0.4 and varsigma_d = 0.95.
        let n = smallest_cover_counter(0.95, 0.4, 20, |n| vec![4 * n, 2 * n]).unwrap();
        let detect = |n: u32| 1.0 - zeta(4 * n, n, 0.4);
        assert!(detect(n) > 0.95);
        assert!(detect(n - 1) <= 0.95 || n == 1);
        let err = smallest_cover_counter(0.999_999, 0.9, 3, |n| vec![10 * n]).unwrap_err();
        assert!(matches!(err, CoverError::CounterNotFound { n_max: 3, .. }), "{err}");
        assert!(matches!(smallest_cover_counter(0.9, 0.4, 3, |_| vec![]), Err(CoverError::NoPaths { n: 1 })));
        assert!(matches!(
            smallest_cover_counter(1.0, 0.4, 3, |_| vec![1]),
            Err(CoverError::InvalidParameter { name: "varsigma_d", .. })
        ));
        assert!(matches!(
            smallest_cover_counter(0.5, -0.1, 3, |_| vec![1]),
            Err(CoverError::InvalidParameter { name: "miss_probability", .. })
        ));
    }

    #[test]
    fn random_deployment_size_and_determinism() {
        let a = random_deployment(2085, 0.25, &mut ChaCha8Rng::seed_from_u64(7));
        let b = random_deployment(2085, 0.25, &mut ChaCha8Rng::seed_from_u64(7));
        let c = random_deployment(2085, 0.25, &mut ChaCha8Rng::seed_from_u64(8));
        assert_eq!(a.len(), 521); // round(521.25)
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.windows(2).all(|w| w[0] < w[1]) && a.iter().all(|&x| x < 2085));
        assert_eq!(random_deployment(10, 2.0, &mut ChaCha8Rng::seed_from_u64(1)).len(), 10);
        assert!(random_deployment(10, f64::NAN, &mut ChaCha8Rng::seed_from_u64(1)).is_empty());
    }

    #[test]
    fn cplex_lp_lines_are_short_and_sections_present() {
        let clauses: Vec<Vec<u32>> = (0..20).map(|k| (k..k + 150).collect()).collect();
        let p = CoverProblem::new(500, clauses).unwrap();
        let text = p.to_cplex_lp(2);
        assert!(text.lines().all(|l| l.len() < 255));
        for section in ["Minimize", "Subject To", "Bounds", "Binaries", "End"] {
            assert!(text.lines().any(|l| l == section), "{section}");
        }
        assert!(text.contains(" c19:"));
    }
}
