//! Integration tests of the set-cover placement algorithms (thesis 4.3, 4.6.2): bound relations
//! against a brute-force minimum, the subset reduction, n-covers, and the CPLEX LP export.

use locus_experiments::studies::placement::solver::Microlp;
use locus_experiments::studies::placement::{CoverProblem, LpSolution};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The LP optimum is computed in floating point; microlp holds rows to 1e-7 absolute, so
/// `m_b` may undershoot or overshoot the exact rational optimum by a few 1e-7.
const LP_TOL: f64 = 1e-6;

/// Minimum n-cover by enumerating subsets in order of size (n_candidates <= 14).
fn brute_force_minimum(p: &CoverProblem, n: u32) -> usize {
    let nc = p.n_candidates;
    let masks: Vec<u32> = p.clauses.iter().map(|c| c.iter().fold(0u32, |m, &x| m | 1 << x)).collect();
    let needs: Vec<u32> = p.clauses.iter().map(|c| (c.len() as u32).min(n)).collect();
    (0u32..1 << nc)
        .filter(|&s| masks.iter().zip(&needs).all(|(&m, &need)| (m & s).count_ones() >= need))
        .map(|s| s.count_ones() as usize)
        .min()
        .unwrap() // choosing every candidate covers every clause fully
}

fn random_problem(seed: u64, nc: usize, n_clauses: usize, max_len: usize) -> CoverProblem {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let clauses = (0..n_clauses)
        .map(|_| {
            let len = rng.random_range(1..=max_len.min(nc));
            (0..len).map(|_| rng.random_range(0..nc as u32)).collect()
        })
        .collect();
    CoverProblem::new(nc, clauses).unwrap()
}

/// Harmonic number H(d): greedy set cover is within H(max column size) of the LP optimum
/// (Lovász 1975, Chvátal 1979).
fn harmonic(d: usize) -> f64 {
    (1..=d).map(|k| 1.0 / k as f64).sum()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn bounds_bracket_the_exact_minimum(seed in any::<u64>(), nc in 2usize..=12, n_clauses in 1usize..=14, n in 1u32..=3) {
        let p = random_problem(seed, nc, n_clauses, 6);
        let lp = p.lp_relaxation(n).unwrap();
        let greedy = p.greedy(n);
        let outcome = p.exact(n, &greedy, 100_000, &Microlp).unwrap();
        prop_assert!(outcome.optimal, "a 12-variable MILP is proven in far under 100000 nodes: {:?}", outcome);
        let exact = outcome.best.clone().unwrap();
        prop_assert_eq!(outcome.lower_bound, exact.len());
        let rounded = p.round(&lp, n);
        let brute = brute_force_minimum(&p, n);
        let local = p.local_search(&greedy, n, 50);
        prop_assert_eq!(p.uncovered(&local, n), 0);
        prop_assert!(brute <= local.len() && local.len() <= p.prune(&greedy, n).len());
        prop_assert_eq!(exact.len(), brute);
        for chosen in [&exact, &greedy, &rounded] {
            prop_assert_eq!(p.uncovered(chosen, n), 0);
        }
        prop_assert!(lp.objective <= brute as f64 + LP_TOL, "m_b {} > exact {}", lp.objective, brute);
        prop_assert!(brute <= greedy.len());
        prop_assert!(brute <= rounded.len());
        let pruned = p.prune(&rounded, n);
        prop_assert_eq!(p.uncovered(&pruned, n), 0);
        prop_assert!(brute <= pruned.len() && pruned.len() <= rounded.len());
        // Each clause needs need <= len, so sum a_i over the clause is feasible with a_i in [0, 1].
        prop_assert!(lp.values.iter().all(|&a| (-LP_TOL..=1.0 + LP_TOL).contains(&a)));
        if n == 1 {
            let mut degree = vec![0usize; nc];
            for &c in p.clauses.iter().flatten() {
                degree[c as usize] += 1;
            }
            let d = degree.into_iter().max().unwrap_or(0);
            prop_assert!(greedy.len() as f64 <= harmonic(d) * lp.objective + LP_TOL);
        }
    }

    #[test]
    fn reduce_for_preserves_the_feasible_set(seed in any::<u64>(), nc in 2usize..=10, n_clauses in 1usize..=30, n in 1u32..=3) {
        let p = random_problem(seed, nc, n_clauses, 7);
        let mut r = p.clone();
        let removed = r.reduce_for(n);
        prop_assert_eq!(removed + r.clauses.len(), p.clauses.len());
        // Every subset of candidates is feasible for the reduced problem iff for the original.
        for s in 0u32..1 << nc {
            let chosen: Vec<u32> = (0..nc as u32).filter(|&c| s >> c & 1 == 1).collect();
            prop_assert_eq!(p.uncovered(&chosen, n) == 0, r.uncovered(&chosen, n) == 0, "set {:?}", chosen);
        }
        if n == 1 {
            // After the thesis reduction no clause contains another.
            for (i, a) in r.clauses.iter().enumerate() {
                for (j, b) in r.clauses.iter().enumerate() {
                    prop_assert!(i == j || !a.iter().all(|x| b.binary_search(x).is_ok()), "{:?} in {:?}", a, b);
                }
            }
        }
    }

    #[test]
    fn the_presolved_core_keeps_the_minimum_and_the_lp_optimum(seed in any::<u64>(), nc in 2usize..=11, n_clauses in 1usize..=24, n in 1u32..=3) {
        let mut p = random_problem(seed, nc, n_clauses, 7);
        p.reduce_for(n);
        let core = p.core_for(n);
        let covers = |q: &CoverProblem, chosen: &[u32]| q.uncovered(chosen, n) == 0;
        for s in 0u32..1 << nc {
            let chosen: Vec<u32> = (0..nc as u32).filter(|&c| s >> c & 1 == 1).collect();
            // Every cover of the core covers the problem ...
            if covers(&core.problem, &chosen) {
                prop_assert!(covers(&p, &chosen), "core cover {:?} misses the problem", chosen);
            }
            // ... and every cover of the problem maps to a cover of the core, no larger.
            if covers(&p, &chosen) {
                let mapped = core.map_cover(&chosen);
                prop_assert!(covers(&core.problem, &mapped), "{:?} -> {:?}", chosen, mapped);
                prop_assert!(mapped.len() <= chosen.len());
            }
        }
        prop_assert_eq!(brute_force_minimum(&core.problem, n), brute_force_minimum(&p, n));
        let (lp, lp_core) = (p.lp_relaxation(n).unwrap(), core.problem.lp_relaxation(n).unwrap());
        prop_assert!((lp.objective - lp_core.objective).abs() <= LP_TOL, "{} vs {}", lp.objective, lp_core.objective);
        prop_assert!(core.problem.used_candidates() + core.removed() <= p.used_candidates());
    }

    #[test]
    fn greedy_and_round_are_n_covers_on_larger_instances(seed in any::<u64>(), n in 1u32..=6) {
        let p = random_problem(seed, 300, 400, 40);
        let g = p.greedy(n);
        prop_assert_eq!(p.uncovered(&g, n), 0);
        let mut unique = g.clone();
        unique.sort_unstable();
        unique.dedup();
        prop_assert_eq!(unique.len(), g.len(), "greedy picks a candidate once");
        // Every clause covered min(n, len) times, counted directly.
        for clause in &p.clauses {
            let hits = clause.iter().filter(|c| g.contains(c)).count();
            prop_assert!(hits >= clause.len().min(n as usize));
        }
        let lp = p.lp_relaxation(n).unwrap();
        prop_assert!(lp.objective <= g.len() as f64 + LP_TOL);
        prop_assert_eq!(p.uncovered(&p.round(&lp, n), n), 0);
    }
}

/// What a minimal CPLEX LP reader recovers from the export.
struct ParsedLp {
    objective_vars: Vec<String>,
    constraints: Vec<(String, Vec<String>, u32)>,
    bounded: Vec<String>,
    binaries: Vec<String>,
}

/// Reads the subset of the CPLEX LP format that `to_cplex_lp` writes: sections by keyword
/// lines, statements continued on lines that start with a space, `\` comments.
fn parse_cplex_lp(text: &str) -> ParsedLp {
    #[derive(PartialEq, Clone, Copy)]
    enum Section {
        None,
        Objective,
        Constraints,
        Bounds,
        Binaries,
        End,
    }
    let mut section = Section::None;
    let mut statements: Vec<(Section, String)> = Vec::new();
    for line in text.lines() {
        assert!(line.len() < 255, "line of {} chars", line.len());
        if line.starts_with('\\') {
            continue;
        }
        let keyword = match line.trim() {
            "Minimize" => Some(Section::Objective),
            "Subject To" => Some(Section::Constraints),
            "Bounds" => Some(Section::Bounds),
            "Binaries" => Some(Section::Binaries),
            "End" => Some(Section::End),
            _ => None,
        };
        if let Some(s) = keyword {
            section = s;
            continue;
        }
        assert!(section != Section::None && section != Section::End, "text outside a section: {line}");
        // A new statement starts with a label (`name:`) or, in Bounds, with a number.
        let starts_new = match section {
            Section::Bounds => true,
            Section::Binaries => statements.last().is_none_or(|(s, _)| *s != Section::Binaries),
            _ => line.split_whitespace().next().is_some_and(|t| t.ends_with(':')),
        };
        if starts_new {
            statements.push((section, line.trim().to_string()));
        } else {
            let last = statements.last_mut().expect("continuation after a statement");
            last.1.push(' ');
            last.1.push_str(line.trim());
        }
    }
    assert!(section == Section::End, "missing End");
    let vars_of =
        |expr: &str| -> Vec<String> { expr.split_whitespace().filter(|t| *t != "+").map(str::to_string).collect() };
    let mut parsed = ParsedLp { objective_vars: vec![], constraints: vec![], bounded: vec![], binaries: vec![] };
    for (s, text) in statements {
        match s {
            Section::Objective => {
                let (_, expr) = text.split_once(':').unwrap();
                parsed.objective_vars = vars_of(expr);
            }
            Section::Constraints => {
                let (name, rest) = text.split_once(':').unwrap();
                let (lhs, rhs) = rest.split_once(">=").unwrap();
                parsed.constraints.push((name.trim().to_string(), vars_of(lhs), rhs.trim().parse().unwrap()));
            }
            Section::Bounds => {
                let t: Vec<&str> = text.split_whitespace().collect();
                assert_eq!((t.len(), t[0], t[1], t[3], t[4]), (5, "0", "<=", "<=", "1"), "{text}");
                parsed.bounded.push(t[2].to_string());
            }
            Section::Binaries => parsed.binaries = vars_of(&text),
            Section::None | Section::End => unreachable!(),
        }
    }
    parsed
}

#[test]
fn cplex_lp_round_trips_through_a_simple_reader() {
    let p = random_problem(11, 400, 120, 140);
    let n = 3;
    let parsed = parse_cplex_lp(&p.to_cplex_lp(n));
    let all: Vec<String> = (0..400).map(|c| format!("l{c}")).collect();
    assert_eq!(parsed.objective_vars, all);
    assert_eq!(parsed.bounded, all);
    assert_eq!(parsed.binaries, all);
    assert_eq!(parsed.constraints.len(), p.clauses.len());
    for (k, ((name, vars, rhs), clause)) in parsed.constraints.iter().zip(&p.clauses).enumerate() {
        assert_eq!(name, &format!("c{k}"));
        let expected: Vec<String> = clause.iter().map(|c| format!("l{c}")).collect();
        assert_eq!(vars, &expected);
        assert_eq!(*rhs as usize, clause.len().min(n as usize));
    }
}

#[test]
fn exact_reports_the_start_and_a_bound_when_the_budget_runs_out() {
    // 200 candidates, 600 random clauses: far from provable in one node.
    let p = random_problem(5, 200, 600, 12);
    let greedy = p.greedy(1);
    let out = p.exact(1, &greedy, 1, &Microlp).unwrap();
    assert!(!out.optimal, "{out:?}");
    let best = out.best.clone().expect("the greedy start is kept as the incumbent");
    assert_eq!(p.uncovered(&best, 1), 0);
    assert!(best.len() <= greedy.len());
    let lp = p.lp_relaxation(1).unwrap();
    assert!(
        out.lower_bound as f64 >= lp.objective - 1.0 && out.lower_bound < best.len(),
        "{out:?} m_b {}",
        lp.objective
    );
    // The same budget gives the same answer: nothing depends on the clock.
    assert_eq!(p.exact(1, &greedy, 1, &Microlp).unwrap(), out);
}

#[test]
fn local_search_improves_on_the_greedy_where_it_can() {
    // Random instances where greedy is not optimal: the local search never does worse than
    // the pruned greedy and over 20 instances is strictly better on some.
    let mut better = 0;
    for seed in 0..20 {
        let p = random_problem(seed, 60, 150, 8);
        let greedy = p.prune(&p.greedy(1), 1);
        let local = p.local_search(&greedy, 1, 100);
        assert_eq!(p.uncovered(&local, 1), 0);
        assert!(local.len() <= greedy.len());
        better += usize::from(local.len() < greedy.len());
        assert_eq!(p.local_search(&greedy, 1, 100), local, "deterministic");
    }
    assert!(better > 0, "the swaps never improved a random greedy cover");
}

#[test]
fn exact_proves_medium_instances_and_beats_or_ties_greedy() {
    let p = random_problem(3, 40, 80, 6);
    let out = p.exact(2, &p.greedy(2), 100_000, &Microlp).unwrap();
    assert!(out.optimal, "40 binaries prove quickly: {out:?}");
    let exact = out.best.unwrap();
    let lp: LpSolution = p.lp_relaxation(2).unwrap();
    assert_eq!(p.uncovered(&exact, 2), 0);
    assert!(lp.objective <= exact.len() as f64 + LP_TOL);
    assert!(exact.len() <= p.greedy(2).len());
    // An integral optimum is at least the LP bound rounded up.
    assert!(exact.len() as f64 >= (lp.objective - LP_TOL).ceil());
}

/// HiGHS and microlp prove the same minimum wherever both prove one, and neither's proven lower
/// bound exceeds the other's cover: on random instances and on a placement instance of the
/// floor (40 planner paths at 100 Hz, thesis Table 4.2, the shipped lattice). HiGHS's early
/// solve (begun before the start is known) gives the same outcome as its solve from the start.
#[cfg(feature = "highs")]
#[test]
fn highs_and_microlp_agree_where_both_prove_an_optimum() {
    use locus_experiments::studies::placement::clauses::{Platform, path_clauses};
    use locus_experiments::studies::placement::solver::Highs;
    use locus_robots::kinematics::{Body, FriWalk};
    use locus_sensors::camera::{ArucoCamera, LandmarkIndex};
    use locus_worlds::{World, candidates, pathgen};
    use std::sync::atomic::AtomicBool;

    let mut problems: Vec<CoverProblem> = (0..24).map(|seed| random_problem(seed, 80, 220, 10)).collect();
    let world = World::builtin("floor").expect("floor");
    let body = Body::FriWalk(FriWalk {
        sigma_v2_m2ps2: 0.09,
        sigma_omega2_rad2ps2: 0.64,
        sigma_v_omega: 0.0,
        odometry_period_s: 0.01,
        ..FriWalk::default()
    });
    let camera = ArucoCamera::table_4_2();
    let (r_in, _) = camera.sda.inscribed_circle();
    let cands = candidates::lattice(&world, candidates::spacing_for_sda(r_in), &[], None).expect("lattice");
    let index = LandmarkIndex::new(&cands, 4.0);
    let platform = Platform { body: &body, camera: &camera, rgbd: None, xi_m: 0.8, dt_s: 0.01 };
    let paths = pathgen::planner_paths(&world, 40, 44, 1.0, 0.01).expect("paths");
    let clauses: Vec<Vec<u32>> =
        paths.iter().flat_map(|p| path_clauses(&world, &platform, &index, p).clauses).collect();
    let mut floor = CoverProblem::new(cands.len(), clauses).expect("clauses");
    floor.reduce();
    problems.push(floor);
    let mut both = 0;
    for (i, p) in problems.iter().enumerate() {
        for n in [1, 2] {
            let start = p.local_search(&p.greedy(n), n, 50);
            let a = p.exact(n, &start, 20_000, &Microlp).unwrap();
            let b = p.exact(n, &start, 20_000, &Highs).unwrap();
            let (ab, bb) = (a.best.as_ref().expect("seeded").len(), b.best.as_ref().expect("seeded").len());
            assert!(a.lower_bound <= bb && b.lower_bound <= ab, "problem {i}, n {n}: {a:?} vs {b:?}");
            if a.optimal && b.optimal {
                assert_eq!(ab, bb, "problem {i}, n {n}");
                both += 1;
            }
            // One thread, a fixed seed and a node budget: the same answer every time.
            assert_eq!(p.exact(n, &start, 20_000, &Highs).unwrap(), b);
            // HiGHS ignores the start, so its solve begun before the start is known (the
            // study's, beside the heuristics) gives the same outcome once the start is added.
            let never = AtomicBool::new(false);
            let early = p.exact_early(n, 20_000, &Highs, &never).unwrap().expect("not cancelled");
            assert_eq!(p.exact_after(n, &start, early).unwrap(), b, "problem {i}, n {n}");
        }
    }
    assert!(both >= 40, "both proved only {both} of {} optima", 2 * problems.len());
    // A cancelled solve (the study's, once the LP bound makes it unneeded) reports nothing.
    let cancelled = AtomicBool::new(true);
    for p in &problems {
        assert!(p.exact_early(1, 20_000, &Highs, &cancelled).unwrap().is_none());
    }
}
