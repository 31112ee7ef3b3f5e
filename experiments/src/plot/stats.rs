//! Statistics behind the figures: quantiles and box-plot summaries, the empirical CDF and
//! histogram binning.

/// Quantile `p` in [0, 1] of **sorted**, finite `sorted` data by linear interpolation between
/// closest ranks: with `h = (n - 1) p`, `Q(p) = x[floor h] + (h - floor h) (x[floor h + 1] -
/// x[floor h])` (0-based). This is Hyndman & Fan's definition 7, the default of R
/// (`type = 7`) and NumPy (`method = "linear"`); it gives Q(0) = min and Q(1) = max, so a
/// box plot's whiskers and quartiles come from one definition. Returns `None` for empty data
/// or `p` outside [0, 1].
pub fn quantile_sorted(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() || !(0.0..=1.0).contains(&p) {
        return None;
    }
    let h = (sorted.len() - 1) as f64 * p;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let frac = h - lo as f64;
    Some(sorted[lo] + frac * (sorted[hi] - sorted[lo]))
}

/// How box-plot whiskers are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Whiskers {
    /// Whiskers reach the minimum and maximum (thesis Fig. 4.5); no outliers are drawn.
    #[default]
    MinMax,
    /// Tukey's rule: whiskers reach the most extreme data within 1.5 IQR of the box; data
    /// beyond are drawn as outlier markers.
    Tukey,
}

/// The five-number summary of one box, plus the whisker ends and outliers.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxStats {
    /// Number of finite samples summarised.
    pub n: usize,
    /// Smallest sample.
    pub min: f64,
    /// 25th percentile ([`quantile_sorted`] with p = 0.25).
    pub q1: f64,
    /// Median (p = 0.5).
    pub median: f64,
    /// 75th percentile (p = 0.75).
    pub q3: f64,
    /// Largest sample.
    pub max: f64,
    /// Lower whisker end.
    pub whisker_lo: f64,
    /// Upper whisker end.
    pub whisker_hi: f64,
    /// Samples beyond the whiskers (empty for [`Whiskers::MinMax`]), in ascending order.
    pub outliers: Vec<f64>,
}

impl BoxStats {
    /// Summarise `samples` (any order; non-finite values are ignored). `None` when no sample
    /// is finite.
    pub fn compute(samples: &[f64], whiskers: Whiskers) -> Option<BoxStats> {
        let mut s: Vec<f64> = samples.iter().copied().filter(|v| v.is_finite()).collect();
        if s.is_empty() {
            return None;
        }
        s.sort_by(f64::total_cmp);
        // `?` never fires: `s` is non-empty and the probabilities are in [0, 1].
        let q1 = quantile_sorted(&s, 0.25)?;
        let median = quantile_sorted(&s, 0.5)?;
        let q3 = quantile_sorted(&s, 0.75)?;
        let (min, max) = (s[0], s[s.len() - 1]);
        let (whisker_lo, whisker_hi, outliers) = match whiskers {
            Whiskers::MinMax => (min, max, Vec::new()),
            Whiskers::Tukey => {
                let iqr = q3 - q1;
                let lo_fence = q1 - 1.5 * iqr;
                let hi_fence = q3 + 1.5 * iqr;
                let inside = |v: &&f64| **v >= lo_fence && **v <= hi_fence;
                // The box itself always lies inside the fences, so these exist; fall back to
                // the quartiles for safety.
                let wlo = s.iter().find(inside).copied().unwrap_or(q1);
                let whi = s.iter().rev().find(inside).copied().unwrap_or(q3);
                let out = s.iter().copied().filter(|v| *v < lo_fence || *v > hi_fence).collect();
                (wlo, whi, out)
            }
        };
        Some(BoxStats { n: s.len(), min, q1, median, q3, max, whisker_lo, whisker_hi, outliers })
    }
}

/// Empirical CDF of `samples` as the corners of a right-continuous staircase, meant for
/// [`SeriesKind::Step`](super::SeriesKind::Step): one point `(x, F(x))` per distinct finite
/// value, where `F(x)` is the fraction of samples `<= x`, preceded by `(x_min, F(-inf))` so the
/// first jump is drawn.
///
/// NaN samples are ignored. Infinite samples count in the denominator but are not plotted:
/// a run that diverged (error = +inf) keeps the curve below 1, which is what a reader of a
/// `Pr[error < x]` plot must see. Returns an empty vector when no sample is finite.
pub fn cdf_points(samples: &[f64]) -> Vec<(f64, f64)> {
    let n = samples.iter().filter(|v| !v.is_nan()).count();
    let mut finite: Vec<f64> = samples.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return Vec::new();
    }
    finite.sort_by(f64::total_cmp);
    let below = samples.iter().filter(|v| **v == f64::NEG_INFINITY).count();
    let n_f = n as f64;
    let mut out = Vec::with_capacity(finite.len() + 1);
    out.push((finite[0], below as f64 / n_f));
    let mut count = below;
    let mut i = 0;
    while i < finite.len() {
        let v = finite[i];
        while i < finite.len() && finite[i] == v {
            i += 1;
            count += 1;
        }
        out.push((v, count as f64 / n_f));
    }
    out
}

/// Equal-width histogram: `bins` counts over `[lo, hi]`, the last bin closed on the right so
/// the maximum is counted. Values outside the range or non-finite are not counted.
pub(crate) fn histogram_counts(samples: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<u64> {
    let mut counts = vec![0u64; bins];
    let width = (hi - lo) / bins as f64;
    if !(width.is_finite() && width > 0.0) {
        return counts;
    }
    for &v in samples {
        if !v.is_finite() || v < lo || v > hi {
            continue;
        }
        let k = (((v - lo) / width).floor() as usize).min(bins - 1);
        counts[k] += 1;
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_numpy_linear() {
        // numpy.percentile([1, 2, 3, 4], [25, 50, 75]) = [1.75, 2.5, 3.25]
        let d = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile_sorted(&d, 0.25), Some(1.75));
        assert_eq!(quantile_sorted(&d, 0.5), Some(2.5));
        assert_eq!(quantile_sorted(&d, 0.75), Some(3.25));
        assert_eq!(quantile_sorted(&d, 0.0), Some(1.0));
        assert_eq!(quantile_sorted(&d, 1.0), Some(4.0));
        assert_eq!(quantile_sorted(&d, 1.5), None);
        assert_eq!(quantile_sorted(&[], 0.5), None);
        assert_eq!(quantile_sorted(&[7.0], 0.3), Some(7.0));
    }

    #[test]
    fn box_stats_min_max_and_tukey() {
        let d: Vec<f64> = (1..=9).map(f64::from).rev().collect();
        let b = BoxStats::compute(&d, Whiskers::MinMax).unwrap();
        assert_eq!((b.min, b.q1, b.median, b.q3, b.max), (1.0, 3.0, 5.0, 7.0, 9.0));
        assert_eq!((b.whisker_lo, b.whisker_hi), (1.0, 9.0));
        assert!(b.outliers.is_empty());

        // 1..9 and 100: q1 = 3.25, q3 = 7.75, IQR = 4.5, upper fence 14.5.
        let mut d: Vec<f64> = (1..=9).map(f64::from).collect();
        d.push(100.0);
        d.push(f64::NAN);
        let t = BoxStats::compute(&d, Whiskers::Tukey).unwrap();
        assert_eq!(t.n, 10);
        assert!((t.q1 - 3.25).abs() < 1e-12 && (t.q3 - 7.75).abs() < 1e-12);
        assert_eq!((t.whisker_lo, t.whisker_hi), (1.0, 9.0));
        assert_eq!(t.outliers, vec![100.0]);
        assert_eq!(t.max, 100.0);
        assert!(BoxStats::compute(&[f64::NAN], Whiskers::Tukey).is_none());
    }

    #[test]
    fn cdf_is_a_staircase_with_ties_and_infinities() {
        assert_eq!(cdf_points(&[3.0, 1.0, 2.0, 2.0]), vec![(1.0, 0.0), (1.0, 0.25), (2.0, 0.75), (3.0, 1.0)]);
        // One diverged run of four: the curve tops out at 0.75; NaN is ignored.
        assert_eq!(
            cdf_points(&[1.0, f64::INFINITY, 2.0, 3.0, f64::NAN]),
            vec![(1.0, 0.0), (1.0, 0.25), (2.0, 0.5), (3.0, 0.75)]
        );
        assert_eq!(cdf_points(&[f64::NEG_INFINITY, 1.0]), vec![(1.0, 0.5), (1.0, 1.0)]);
        assert!(cdf_points(&[f64::NAN]).is_empty());
    }

    #[test]
    fn histogram_counts_include_the_maximum() {
        let c = histogram_counts(&[0.0, 0.5, 1.0, 1.5, 2.0, f64::NAN], 0.0, 2.0, 2);
        assert_eq!(c, vec![2, 3]);
    }
}
