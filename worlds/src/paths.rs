//! Timed paths (recorded pedestrians today; planner and social-force walkers later) and the
//! deterministic train/test split the placement study uses (thesis 4.4.2: 288 paths to
//! place landmarks, the other 72 to test them).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One timed position of a path.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathSample {
    /// Time in seconds from the start of the recording the path belongs to.
    pub t_s: f64,
    /// x in the world frame, metres.
    pub x_m: f64,
    /// y in the world frame, metres.
    pub y_m: f64,
}

impl PathSample {
    /// The position `[x, y]`.
    pub fn position(&self) -> [f64; 2] {
        [self.x_m, self.y_m]
    }
}

/// A path: samples sorted by strictly increasing time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedPath {
    /// Identifier within its source (e.g. the pedestrian id of a dataset).
    pub id: u32,
    /// The samples, sorted by time.
    pub samples: Vec<PathSample>,
}

impl RecordedPath {
    /// Time from the first to the last sample, in seconds (0 with fewer than 2 samples).
    pub fn duration_s(&self) -> f64 {
        match (self.samples.first(), self.samples.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s,
            _ => 0.0,
        }
    }

    /// Length of the polyline through the samples, in metres.
    pub fn length_m(&self) -> f64 {
        self.samples.windows(2).map(|w| (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m)).sum()
    }

    /// Position at `t_s` by linear interpolation between samples, clamped to the first and
    /// last sample outside the recorded interval. An empty path or a NaN `t_s` has no
    /// position: `[NaN, NaN]` (the loaders of this crate never return paths with fewer than 2
    /// samples).
    pub fn position_at(&self, t_s: f64) -> [f64; 2] {
        let s = &self.samples;
        let (Some(first), Some(last)) = (s.first(), s.last()) else {
            return [f64::NAN, f64::NAN];
        };
        if t_s.is_nan() {
            return [f64::NAN, f64::NAN];
        }
        if t_s <= first.t_s {
            return first.position();
        }
        if t_s >= last.t_s {
            return last.position();
        }
        // First sample strictly after t; it exists and is not the first one by the checks above.
        let k = s.partition_point(|x| x.t_s <= t_s);
        let (a, b) = (s[k - 1], s[k]);
        let u = (t_s - a.t_s) / (b.t_s - a.t_s);
        [a.x_m + u * (b.x_m - a.x_m), a.y_m + u * (b.y_m - a.y_m)]
    }

    /// The path's shape without its timing: the fewest samples (Ramer-Douglas-Peucker) such
    /// that every dropped sample lies within `tolerance_m` of the polyline kept; the first and
    /// last samples are always kept. For drawing: a 100 Hz planner path of a few thousand
    /// samples becomes a few dozen corners at 1 cm.
    pub fn outline(&self, tolerance_m: f64) -> Vec<[f64; 2]> {
        let pts: Vec<[f64; 2]> = self.samples.iter().map(|s| s.position()).collect();
        if pts.len() <= 2 {
            return pts;
        }
        let mut keep = vec![false; pts.len()];
        keep[0] = true;
        keep[pts.len() - 1] = true;
        // An explicit stack: a long path must not recurse thousands deep.
        let mut spans = vec![(0usize, pts.len() - 1)];
        while let Some((a, b)) = spans.pop() {
            let (pa, pb) = (pts[a], pts[b]);
            let (dx, dy) = (pb[0] - pa[0], pb[1] - pa[1]);
            let len = dx.hypot(dy);
            let mut worst = (0.0, a);
            for (k, p) in pts.iter().enumerate().take(b).skip(a + 1) {
                let (ex, ey) = (p[0] - pa[0], p[1] - pa[1]);
                // Distance to the chord, or to its start when the chord is a point (a path
                // that comes back where it was).
                let d = if len > 0.0 { (dx * ey - dy * ex).abs() / len } else { ex.hypot(ey) };
                if d > worst.0 {
                    worst = (d, k);
                }
            }
            if worst.0 > tolerance_m {
                keep[worst.1] = true;
                spans.push((a, worst.1));
                spans.push((worst.1, b));
            }
        }
        pts.into_iter().zip(keep).filter_map(|(p, k)| k.then_some(p)).collect()
    }
}

/// Splits `paths` into `n_train` training paths and the rest, at random but reproducibly:
/// the same `seed` gives the same split on every platform. Each part keeps the input order.
/// `n_train` larger than the number of paths puts every path in the training part.
///
/// The permutation is a Fisher-Yates shuffle driven directly by ChaCha8's 64-bit outputs
/// (whose stream `rand_chacha` keeps value-stable), not by `rand`'s `shuffle`, whose
/// algorithm may change between `rand` releases.
pub fn train_test_split(paths: Vec<RecordedPath>, n_train: usize, seed: u64) -> (Vec<RecordedPath>, Vec<RecordedPath>) {
    let n = paths.len();
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in (1..n).rev() {
        // Multiply-shift maps a 64-bit draw onto 0..=i; the bias is below (i+1)/2^64.
        let j = ((u128::from(rng.next_u64()) * (i as u128 + 1)) >> 64) as usize;
        order.swap(i, j);
    }
    let mut is_train = vec![false; n];
    for &k in order.iter().take(n_train.min(n)) {
        is_train[k] = true;
    }
    let mut train = Vec::with_capacity(n_train.min(n));
    let mut test = Vec::with_capacity(n - n_train.min(n));
    for (path, train_it) in paths.into_iter().zip(is_train) {
        if train_it { train.push(path) } else { test.push(path) }
    }
    (train, test)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path(id: u32, pts: &[(f64, f64, f64)]) -> RecordedPath {
        RecordedPath { id, samples: pts.iter().map(|&(t_s, x_m, y_m)| PathSample { t_s, x_m, y_m }).collect() }
    }

    /// Distance from `p` to the segment `a`-`b`.
    fn to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l2 = dx * dx + dy * dy;
        let u = if l2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0) } else { 0.0 };
        (p[0] - a[0] - u * dx).hypot(p[1] - a[1] - u * dy)
    }

    #[test]
    fn outline_keeps_corners_and_every_sample_within_tolerance() {
        // A straight leg, a quarter circle of radius 2 m, another straight leg, at 100 Hz.
        let mut pts = Vec::new();
        let mut t = 0.0;
        for k in 0..500 {
            pts.push((t, k as f64 * 0.01, 0.0));
            t += 0.01;
        }
        for k in 0..=314 {
            let a = k as f64 * 0.005;
            pts.push((t, 5.0 + 2.0 * a.sin(), 2.0 - 2.0 * a.cos()));
            t += 0.01;
        }
        let arc_end = pts.last().map(|p| (p.1, p.2)).unwrap();
        for k in 1..300 {
            pts.push((t, arc_end.0, arc_end.1 + k as f64 * 0.01));
            t += 0.01;
        }
        let p = path(0, &pts);
        let tol = 0.01;
        let o = p.outline(tol);
        assert!(o.len() < 40, "{} corners kept of {}", o.len(), pts.len());
        assert_eq!(o.first().copied(), Some([0.0, 0.0]));
        assert_eq!(o.last().copied(), p.samples.last().map(|s| s.position()));
        for s in &p.samples {
            let d = o.windows(2).map(|w| to_segment(s.position(), w[0], w[1])).fold(f64::INFINITY, f64::min);
            assert!(d <= tol + 1e-12, "sample {:?} is {d} m from the outline", s.position());
        }
        // A straight path is its two ends; a path standing still is kept whole at 2 samples.
        let line = path(1, &[(0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (2.0, 2.0, 2.0)]);
        assert_eq!(line.outline(1e-9), vec![[0.0, 0.0], [2.0, 2.0]]);
        let back = path(2, &[(0.0, 0.0, 0.0), (1.0, 3.0, 0.0), (2.0, 0.0, 0.0)]);
        assert_eq!(back.outline(0.01), vec![[0.0, 0.0], [3.0, 0.0], [0.0, 0.0]]);
    }

    #[test]
    fn helpers_on_a_right_angle_path() {
        let p = path(1, &[(0.0, 0.0, 0.0), (1.0, 3.0, 0.0), (3.0, 3.0, 4.0)]);
        assert_eq!(p.duration_s(), 3.0);
        assert_eq!(p.length_m(), 7.0);
        assert_eq!(p.position_at(-1.0), [0.0, 0.0]);
        assert_eq!(p.position_at(0.5), [1.5, 0.0]);
        assert_eq!(p.position_at(1.0), [3.0, 0.0]);
        assert_eq!(p.position_at(2.0), [3.0, 2.0]);
        assert_eq!(p.position_at(10.0), [3.0, 4.0]);
        let empty = path(2, &[]);
        assert_eq!(empty.duration_s(), 0.0);
        assert!(empty.position_at(0.0)[0].is_nan());
    }

    #[test]
    fn split_is_deterministic_disjoint_and_complete() {
        let paths: Vec<_> = (0..50).map(|i| path(i, &[(0.0, 0.0, 0.0), (1.0, 1.0, 1.0)])).collect();
        let (tr1, te1) = train_test_split(paths.clone(), 40, 7);
        let (tr2, te2) = train_test_split(paths.clone(), 40, 7);
        assert_eq!(tr1, tr2);
        assert_eq!(te1, te2);
        assert_eq!((tr1.len(), te1.len()), (40, 10));
        let mut ids: Vec<u32> = tr1.iter().chain(&te1).map(|p| p.id).collect();
        ids.sort_unstable();
        assert_eq!(ids, (0..50).collect::<Vec<_>>());
        assert!(tr1.windows(2).all(|w| w[0].id < w[1].id), "input order kept");
        let (tr3, _) = train_test_split(paths.clone(), 40, 8);
        assert_ne!(tr1, tr3, "another seed gives another split (1 in C(50,10) chance to collide)");
        let (all, none) = train_test_split(paths, 99, 7);
        assert_eq!((all.len(), none.len()), (50, 0));
    }
}
