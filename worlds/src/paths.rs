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
