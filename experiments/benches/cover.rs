//! Set-cover placement on synthetic instances the size of the thesis floor case (4.4.1:
//! |L_f| = 2085 candidates, clauses from 800 paths) and ten times larger.
//!
//! Clauses come from random walks over a candidate grid, like corridor paths: each clause is
//! the union of the 3x3 neighbourhoods seen along consecutive steps of one walk, grown until it
//! reaches a target size of 5-60 (10-200 for the large case) entries. Walks in a narrow grid
//! overlap heavily, so clauses share many candidates and many are supersets of others, as in
//! the thesis.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use locus_experiments::studies::placement::CoverProblem;
use locus_experiments::studies::placement::solver::Microlp;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Instance {
    width: i32,
    height: i32,
    paths: usize,
    clauses_per_path: usize,
    size: (usize, usize),
}

/// A corridor-like instance: `width x height` candidates, random walks that mostly go straight.
fn corridor_instance(spec: &Instance, seed: u64) -> CoverProblem {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (w, h) = (spec.width, spec.height);
    let cell = |x: i32, y: i32| (y * w + x) as u32;
    let mut clauses = Vec::with_capacity(spec.paths * spec.clauses_per_path);
    let steps_per_path = spec.clauses_per_path * 4 + spec.size.1;
    let mut seen = vec![u32::MAX; (w * h) as usize];
    for path in 0..spec.paths {
        let (mut x, mut y) = (rng.random_range(0..w), rng.random_range(0..h));
        let mut heading = rng.random_range(0..4);
        let mut walk = Vec::with_capacity(steps_per_path);
        for _ in 0..steps_per_path {
            walk.push((x, y));
            if rng.random_bool(0.15) {
                heading = rng.random_range(0..4);
            }
            let (dx, dy) = [(1, 0), (0, 1), (-1, 0), (0, -1)][heading];
            if !(0..w).contains(&(x + dx)) || !(0..h).contains(&(y + dy)) {
                heading = (heading + 2) % 4; // bounce off the walls
            } else {
                x += dx;
                y += dy;
            }
        }
        for k in 0..spec.clauses_per_path {
            let target = rng.random_range(spec.size.0..=spec.size.1);
            let stamp = (path * spec.clauses_per_path + k) as u32;
            let mut clause: Vec<u32> = Vec::new();
            'steps: for &(px, py) in &walk[k * 4..] {
                let mut fresh = Vec::new();
                for (nx, ny) in (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (px + dx, py + dy))) {
                    if (0..w).contains(&nx) && (0..h).contains(&ny) && seen[cell(nx, ny) as usize] != stamp {
                        fresh.push(cell(nx, ny));
                    }
                }
                for c in fresh {
                    if clause.len() >= target {
                        break 'steps;
                    }
                    seen[c as usize] = stamp;
                    clause.push(c);
                }
            }
            clauses.push(clause);
        }
    }
    CoverProblem::new((w * h) as usize, clauses).expect("generated clauses are non-empty and in range")
}

/// The thesis floor size: 139 x 15 = 2085 candidates, 800 paths x 25 = 20 000 clauses of 5-60.
const FLOOR: Instance = Instance { width: 139, height: 15, paths: 800, clauses_per_path: 25, size: (5, 60) };
/// Ten times larger: 400 x 25 = 10 000 candidates, 100 000 clauses of 10-200.
const LARGE: Instance = Instance { width: 400, height: 25, paths: 2000, clauses_per_path: 50, size: (10, 200) };

fn report(name: &str, p: &CoverProblem, with_lp: bool) {
    let mut reduced = p.clone();
    let t = Instant::now();
    let removed = reduced.reduce();
    let t_reduce = t.elapsed();
    let nnz: usize = p.clauses.iter().map(Vec::len).sum();
    eprintln!(
        "{name}: {} candidates ({} used), {} clauses, {nnz} entries; reduce removes {removed} in {t_reduce:.2?}",
        p.n_candidates,
        p.used_candidates(),
        p.clauses.len()
    );
    for n in [1, 5] {
        let mut r = p.clone();
        r.reduce_for(n);
        let t = Instant::now();
        let core = r.core_for(n);
        eprintln!(
            "  n={n}: presolved core: {} clauses, {} candidates ({} removed) in {:.2?}",
            core.problem.clauses.len(),
            core.problem.used_candidates(),
            core.removed(),
            t.elapsed()
        );
        let t = Instant::now();
        let greedy = r.greedy(n);
        let t_greedy = t.elapsed();
        if !with_lp {
            eprintln!(
                "  n={n}: {} clauses after reduce_for; greedy {} in {t_greedy:.2?}",
                r.clauses.len(),
                greedy.len()
            );
            continue;
        }
        let t = Instant::now();
        match r.lp_relaxation(n) {
            Ok(lp) => {
                let t_lp = t.elapsed();
                let rounded = r.round(&lp, n);
                eprintln!(
                    "  n={n}: {} clauses after reduce_for; greedy {} in {t_greedy:.2?}; m_b = {:.2} in {t_lp:.2?}; \
                     M_b = {} (pruned {})",
                    r.clauses.len(),
                    greedy.len(),
                    lp.objective,
                    rounded.len(),
                    r.prune(&rounded, n).len()
                );
            }
            Err(e) => eprintln!("  n={n}: greedy {} in {t_greedy:.2?}; LP failed: {e}", greedy.len()),
        }
        let t = Instant::now();
        if let Ok(lp) = core.problem.lp_relaxation(n) {
            eprintln!("  n={n}: m_b = {:.2} on the core in {:.2?}", lp.objective, t.elapsed());
        }
        if n == 1 {
            let t = Instant::now();
            let exact = core.problem.exact(n, &core.map_cover(&greedy), 2000, &Microlp);
            eprintln!(
                "  n={n}: exact on the core within 2000 nodes: {:?} after {:.2?}",
                exact.map(|e| (e.best.map(|b| b.len()), e.lower_bound, e.optimal, e.nodes)),
                t.elapsed()
            );
        }
    }
}

fn bench_floor(c: &mut Criterion) {
    let p = corridor_instance(&FLOOR, 1);
    report("floor", &p, true);
    let mut reduced = p.clone();
    reduced.reduce();
    let mut reduced5 = p.clone();
    reduced5.reduce_for(5);
    let mut group = c.benchmark_group("cover_floor");
    group.sample_size(10);
    group.bench_function("reduce", |b| b.iter(|| black_box(p.clone()).reduce()));
    group.bench_function("greedy_n1", |b| b.iter(|| black_box(&reduced).greedy(1)));
    group.bench_function("greedy_n5", |b| b.iter(|| black_box(&reduced5).greedy(5)));
    group.bench_function("greedy_n1_unreduced", |b| b.iter(|| black_box(&p).greedy(1)));
    group.bench_function("lp_relaxation_n1", |b| b.iter(|| black_box(&reduced).lp_relaxation(1)));
    group.bench_function("core_n1", |b| b.iter(|| black_box(&reduced).core_for(1)));
    group.bench_function("core_n5", |b| b.iter(|| black_box(&reduced5).core_for(5)));
    let core = reduced.core_for(1);
    group.bench_function("lp_relaxation_n1_core", |b| b.iter(|| black_box(&core.problem).lp_relaxation(1)));
    group.finish();
}

fn bench_large(c: &mut Criterion) {
    let p = corridor_instance(&LARGE, 2);
    report("large", &p, false);
    let mut reduced = p.clone();
    reduced.reduce();
    let mut group = c.benchmark_group("cover_large");
    group.sample_size(10);
    group.bench_function("reduce", |b| b.iter(|| black_box(p.clone()).reduce()));
    group.bench_function("greedy_n1", |b| b.iter(|| black_box(&reduced).greedy(1)));
    group.bench_function("greedy_n1_unreduced", |b| b.iter(|| black_box(&p).greedy(1)));
    group.bench_function("core_n1", |b| b.iter(|| black_box(&reduced).core_for(1)));
    group.finish();
}

criterion_group!(benches, bench_floor, bench_large);
criterion_main!(benches);
