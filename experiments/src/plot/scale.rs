//! Axis scales: range resolution (padding, widening of degenerate ranges), data-to-pixel
//! mapping and tick placement with labels that never overlap.

use super::svg::text_width_px;

/// Linear or base-10 logarithmic axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ScaleKind {
    Linear,
    Log10,
}

impl ScaleKind {
    /// Data value to axis space (log10 for log axes). `None` for values the axis cannot show.
    pub fn to_axis(self, v: f64) -> Option<f64> {
        if !v.is_finite() {
            return None;
        }
        match self {
            ScaleKind::Linear => Some(v),
            ScaleKind::Log10 if v > 0.0 => Some(v.log10()),
            ScaleKind::Log10 => None,
        }
    }
}

/// Pixel positions more than this many axis lengths outside the plot are clamped. Geometry is
/// clipped to the plot area afterwards, so the clamp only bends segments whose far end lies
/// a million plot-widths away -- an angle error far below one pixel -- and it keeps every
/// coordinate finite even for values near `f64::MAX`.
const MAX_AXIS_LENGTHS: f64 = 1e6;

/// A resolved axis: range in axis space and where it lands in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Axis {
    pub kind: ScaleKind,
    /// Lower end in axis space.
    pub lo: f64,
    /// Upper end in axis space (always > `lo`).
    pub hi: f64,
    /// Pixel coordinate of `lo`.
    pub px_lo: f64,
    /// Pixel coordinate of `hi`.
    pub px_hi: f64,
}

impl Axis {
    /// Axis-space value to pixels. Differences are formed on halves so that a span of
    /// `[-f64::MAX, f64::MAX]` does not overflow to infinity.
    pub fn px_of_axis(&self, a: f64) -> f64 {
        let span_half = self.hi * 0.5 - self.lo * 0.5;
        let t = ((a * 0.5 - self.lo * 0.5) / span_half).clamp(-MAX_AXIS_LENGTHS, MAX_AXIS_LENGTHS);
        let t = if t.is_finite() { t } else { 0.0 };
        self.px_lo + t * (self.px_hi - self.px_lo)
    }

    /// Data value to pixels; `None` when the value cannot be shown on this axis.
    pub fn px(&self, v: f64) -> Option<f64> {
        self.kind.to_axis(v).map(|a| self.px_of_axis(a))
    }

    /// Data value to pixels where values below the axis domain (non-positive on a log axis)
    /// map far below the low end. Used for filled areas, whose lower edge "extends down".
    pub fn px_or_below(&self, v: f64) -> Option<f64> {
        if !v.is_finite() {
            return None;
        }
        Some(match self.kind.to_axis(v) {
            Some(a) => self.px_of_axis(a),
            None => self.px_lo + MAX_AXIS_LENGTHS * (self.px_lo - self.px_hi),
        })
    }

    /// Pixels per axis-space unit (positive).
    #[cfg(test)]
    pub fn px_per_unit(&self) -> f64 {
        (self.px_hi - self.px_lo).abs() / (self.hi - self.lo)
    }
}

/// Running min/max of finite values.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Extent {
    pub min_max: Option<(f64, f64)>,
}

impl Extent {
    /// Include one axis-space value (non-finite values are ignored).
    pub fn add(&mut self, v: f64) {
        if !v.is_finite() {
            return;
        }
        self.min_max = Some(match self.min_max {
            None => (v, v),
            Some((lo, hi)) => (lo.min(v), hi.max(v)),
        });
    }
}

/// Decide the axis-space range from the data extent (already in axis space), an explicit
/// range (data space, validated by the caller) and a padding fraction.
pub(crate) fn resolve_range(
    kind: ScaleKind,
    extent: Extent,
    explicit: Option<(f64, f64)>,
    pad_frac: f64,
) -> (f64, f64) {
    if let Some((lo, hi)) = explicit
        && let (Some(a), Some(b)) = (kind.to_axis(lo), kind.to_axis(hi))
        && b > a
    {
        return (a, b);
    }
    let (lo, hi) = match extent.min_max {
        // No data: a unit range (0..1, or 1..10 on a log axis) so the axes still draw.
        None => return (0.0, 1.0),
        Some(r) => r,
    };
    let (lo, hi) = widen_degenerate(kind, lo, hi);
    let pad = (hi * 0.5 - lo * 0.5) * 2.0 * pad_frac;
    let plo = lo - pad;
    let phi = hi + pad;
    (if plo.is_finite() { plo } else { lo }, if phi.is_finite() { phi } else { hi })
}

/// All-equal (or numerically indistinguishable) data gets a range around the value instead of
/// a zero-width axis: +-10 % of the value on a linear axis (+-1 around zero), +-half a decade
/// on a log axis.
pub(crate) fn widen_degenerate(kind: ScaleKind, lo: f64, hi: f64) -> (f64, f64) {
    let mag = lo.abs().max(hi.abs());
    let span = hi * 0.5 - lo * 0.5;
    // 1e-9 relative: ticks below that resolution could not be labelled distinctly anyway.
    if span > 0.5e-9 * mag && span > f64::MIN_POSITIVE {
        return (lo, hi);
    }
    let mid = lo * 0.5 + hi * 0.5;
    match kind {
        ScaleKind::Log10 => (mid - 0.5, mid + 0.5),
        ScaleKind::Linear => {
            let half = if mid.abs() > 1e-300 { 0.1 * mid.abs() } else { 1.0 };
            (mid - half, mid + half)
        }
    }
}

/// One tick: position in axis space and its label.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Tick {
    pub pos: f64,
    pub label: String,
}

/// Smallest "nice" number (1, 2, 2.5, 5 times a power of ten) that is >= `raw`.
fn nice_step(raw: f64) -> f64 {
    let exp = raw.log10().floor();
    let base = 10f64.powf(exp);
    let f = raw / base;
    let m = [1.0, 2.0, 2.5, 5.0, 10.0].into_iter().find(|m| *m >= f * (1.0 - 1e-12)).unwrap_or(10.0);
    m * base
}

/// Next nice step strictly larger than `step`.
fn next_nice(step: f64) -> f64 {
    nice_step(step * 1.000_001)
}

/// Label for a linear tick at `v` with spacing `step`; `mag` is the largest magnitude on the
/// axis and decides between plain and scientific notation.
fn linear_label(v: f64, step: f64, mag: f64) -> String {
    if v.abs() < step * 1e-6 {
        return "0".to_string();
    }
    let e_step = (step.log10() + 1e-9).floor();
    let step_mant = step / 10f64.powf(e_step);
    let extra = if (step_mant - 2.5).abs() < 1e-6 { 1.0 } else { 0.0 };
    if !(1e-3..1e5).contains(&mag) {
        let e = (v.abs().log10() + 1e-9).floor();
        let digits = (e - e_step + extra).clamp(0.0, 12.0) as usize;
        let mant = v / 10f64.powf(e);
        let mut m = format!("{mant:.digits$}");
        if m.contains('.') {
            while m.ends_with('0') {
                m.pop();
            }
            if m.ends_with('.') {
                m.pop();
            }
        }
        format!("{m}e{}", e as i64)
    } else {
        let digits = (-e_step + extra).clamp(0.0, 12.0) as usize;
        format!("{v:.digits$}")
    }
}

/// Label for a value on a log axis (decades and 2/5 subdivisions).
fn log_label(v: f64) -> String {
    if (1e-3..1e5).contains(&v) {
        let digits = (-(v.log10() + 1e-9).floor()).clamp(0.0, 12.0) as usize;
        let s = format!("{v:.digits$}");
        s
    } else {
        let e = (v.log10() + 1e-9).floor();
        let m = (v / 10f64.powf(e)).round();
        if m == 1.0 { format!("1e{}", e as i64) } else { format!("{m}e{}", e as i64) }
    }
}

/// Does a set of ticks fit along an axis of `len_px` pixels? Horizontal axes need the label
/// widths plus a gap between neighbours; vertical axes need the font height plus a gap.
fn ticks_fit(ticks: &[Tick], axis: &Axis, horizontal: bool, font_px: f64) -> bool {
    ticks.windows(2).all(|w| {
        let d = (axis.px_of_axis(w[1].pos) - axis.px_of_axis(w[0].pos)).abs();
        let need = if horizontal {
            0.5 * (text_width_px(&w[0].label, font_px, false) + text_width_px(&w[1].label, font_px, false))
                + 0.8 * font_px
        } else {
            1.6 * font_px
        };
        d >= need
    })
}

/// Ticks at multiples of `step` inside `[lo, hi]`, labelled with `label`.
fn multiples(lo: f64, hi: f64, step: f64, label: impl Fn(f64) -> String) -> Vec<Tick> {
    let k0 = (lo / step - 1e-9).ceil();
    let k1 = (hi / step + 1e-9).floor();
    if !(k0.is_finite() && k1.is_finite()) || k1 - k0 > 200.0 {
        return Vec::new();
    }
    let mut out = Vec::new();
    let mut k = k0;
    while k <= k1 {
        let v = k * step;
        out.push(Tick { pos: v, label: label(v) });
        k += 1.0;
    }
    out
}

/// Ticks for a linear axis: as many as fit without overlapping labels, at nice steps.
fn linear_ticks(axis: &Axis, horizontal: bool, font_px: f64) -> Vec<Tick> {
    let len = (axis.px_hi - axis.px_lo).abs();
    let span = axis.hi - axis.lo;
    // Aim for a tick every ~70 px horizontally and ~45 px vertically (at least two ticks on
    // short axes), then coarsen until the labels fit.
    let target = (len / if horizontal { 70.0 } else { 45.0 }).max(2.0);
    let raw = if span.is_finite() { span / target } else { axis.hi / target - axis.lo / target };
    if !(raw.is_finite() && raw > 0.0) {
        return Vec::new();
    }
    let mag = axis.lo.abs().max(axis.hi.abs());
    let mut step = nice_step(raw);
    for _ in 0..40 {
        let ticks = multiples(axis.lo, axis.hi, step, |v| linear_label(v, step, mag));
        if !ticks.is_empty() && ticks_fit(&ticks, axis, horizontal, font_px) {
            return ticks;
        }
        if ticks.len() <= 1 && !ticks.is_empty() {
            return ticks;
        }
        step = next_nice(step);
        if !step.is_finite() {
            break;
        }
    }
    Vec::new()
}

/// Ticks for a log axis (axis space is log10): decades, thinned if crowded; 1-2-5
/// subdivisions when the range spans less than two decades; linear ticks as a last resort.
fn log_ticks(axis: &Axis, horizontal: bool, font_px: f64) -> Vec<Tick> {
    let d0 = (axis.lo - 1e-9).ceil();
    let d1 = (axis.hi + 1e-9).floor();
    if d1 - d0 >= 1.0 {
        for stride in [1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0, 100.0] {
            let mut ticks = Vec::new();
            let mut d = d0;
            while d <= d1 {
                if d.rem_euclid(stride) == 0.0 {
                    ticks.push(Tick { pos: d, label: log_label(10f64.powf(d)) });
                }
                d += 1.0;
            }
            if ticks.len() >= 2 && ticks_fit(&ticks, axis, horizontal, font_px) {
                // With few decades, add 2x and 5x subdivisions when they fit too.
                if ticks.len() <= 3 && stride == 1.0 {
                    let fine = one_two_five(axis);
                    if ticks_fit(&fine, axis, horizontal, font_px) {
                        return fine;
                    }
                }
                return ticks;
            }
        }
    }
    let fine = one_two_five(axis);
    if fine.len() >= 2 && ticks_fit(&fine, axis, horizontal, font_px) {
        return fine;
    }
    // Less than a factor ~2.5 of range: linear ticks in value space.
    let vlo = 10f64.powf(axis.lo);
    let vhi = 10f64.powf(axis.hi);
    let lin = Axis { kind: ScaleKind::Linear, lo: vlo, hi: vhi, px_lo: axis.px_lo, px_hi: axis.px_hi };
    linear_ticks(&lin, horizontal, font_px)
        .into_iter()
        .filter(|t| t.pos > 0.0)
        .map(|t| Tick { pos: t.pos.log10(), label: t.label })
        .collect()
}

/// 1, 2, 5 times powers of ten inside the axis range.
fn one_two_five(axis: &Axis) -> Vec<Tick> {
    let mut out = Vec::new();
    let d0 = axis.lo.floor();
    let d1 = axis.hi.ceil();
    if d1 - d0 > 60.0 {
        return out;
    }
    let mut d = d0;
    while d <= d1 {
        for m in [1.0f64, 2.0, 5.0] {
            let p = d + m.log10();
            if p >= axis.lo - 1e-9 && p <= axis.hi + 1e-9 {
                out.push(Tick { pos: p, label: log_label(m * 10f64.powf(d)) });
            }
        }
        d += 1.0;
    }
    out
}

/// Automatic ticks for an axis.
pub(crate) fn auto_ticks(axis: &Axis, horizontal: bool, font_px: f64) -> Vec<Tick> {
    match axis.kind {
        ScaleKind::Linear => linear_ticks(axis, horizontal, font_px),
        ScaleKind::Log10 => log_ticks(axis, horizontal, font_px),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axis(lo: f64, hi: f64, len: f64) -> Axis {
        Axis { kind: ScaleKind::Linear, lo, hi, px_lo: 0.0, px_hi: len }
    }

    #[test]
    fn nice_steps() {
        assert_eq!(nice_step(0.7), 1.0);
        assert_eq!(nice_step(1.0), 1.0);
        assert_eq!(nice_step(1.3), 2.0);
        assert_eq!(nice_step(2.2), 2.5);
        assert_eq!(nice_step(30.0), 50.0);
    }

    #[test]
    fn labels_use_plain_or_scientific_notation() {
        assert_eq!(linear_label(0.5, 0.5, 2.0), "0.5");
        assert_eq!(linear_label(1.25, 0.25, 2.0), "1.25");
        assert_eq!(linear_label(3.0, 1.0, 10.0), "3");
        assert_eq!(linear_label(1.5e6, 5e5, 2e6), "1.5e6");
        assert_eq!(linear_label(-0.0, 1.0, 2.0), "0");
        assert_eq!(log_label(0.001), "0.001");
        assert_eq!(log_label(100.0), "100");
        assert_eq!(log_label(1e-6), "1e-6");
        assert_eq!(log_label(5e7), "5e7");
    }

    #[test]
    fn degenerate_ranges_are_widened() {
        assert_eq!(widen_degenerate(ScaleKind::Linear, 5.0, 5.0), (4.5, 5.5));
        assert_eq!(widen_degenerate(ScaleKind::Linear, 0.0, 0.0), (-1.0, 1.0));
        assert_eq!(widen_degenerate(ScaleKind::Log10, 2.0, 2.0), (1.5, 2.5));
        assert_eq!(widen_degenerate(ScaleKind::Linear, 1.0, 2.0), (1.0, 2.0));
    }

    #[test]
    fn ranges_survive_extreme_values() {
        let mut e = Extent::default();
        e.add(-f64::MAX);
        e.add(f64::MAX);
        let (lo, hi) = resolve_range(ScaleKind::Linear, e, None, 0.05);
        assert!(lo.is_finite() && hi.is_finite() && hi > lo);
        let a = axis(lo, hi, 500.0);
        assert!(a.px(0.0).is_some_and(|p| (p - 250.0).abs() < 1e-6));
        let ticks = auto_ticks(&a, true, 12.0);
        assert!(ticks.iter().all(|t| t.pos.is_finite()));
    }

    #[test]
    fn horizontal_tick_labels_never_overlap() {
        // Long labels (large numbers) on a short axis force a coarser step.
        for (lo, hi, len) in [(0.0, 1.0, 500.0), (123_456.0, 987_654.0, 200.0), (-3.0, 7.0, 90.0)] {
            let a = axis(lo, hi, len);
            let ticks = auto_ticks(&a, true, 12.0);
            assert!(!ticks.is_empty(), "no ticks for {lo}..{hi}");
            assert!(ticks_fit(&ticks, &a, true, 12.0));
            assert!(ticks.iter().all(|t| t.pos >= lo - 1e-9 && t.pos <= hi + 1e-9));
        }
    }

    #[test]
    fn log_ticks_are_decades_or_subdivisions() {
        let a = Axis { kind: ScaleKind::Log10, lo: -3.0, hi: 2.0, px_lo: 400.0, px_hi: 0.0 };
        let labels: Vec<String> = auto_ticks(&a, false, 12.0).into_iter().map(|t| t.label).collect();
        assert_eq!(labels, ["0.001", "0.01", "0.1", "1", "10", "100"]);
        // Less than one decade: 1-2-5 or linear ticks, at least two of them.
        let b = Axis { kind: ScaleKind::Log10, lo: 0.1, hi: 0.6, px_lo: 400.0, px_hi: 0.0 };
        assert!(auto_ticks(&b, false, 12.0).len() >= 2);
    }
}
