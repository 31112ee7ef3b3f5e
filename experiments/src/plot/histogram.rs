//! Histograms (e.g. the distribution of the trigger pseudo-frequency, thesis ch. 6).

use super::canvas::{AxisConf, Canvas, Geom, Item, PALETTE, check_range, check_size, render as render_canvas};
use super::scale::{ScaleKind, widen_degenerate};
use super::stats::histogram_counts;
use super::svg::{Color, Fill, LineStyle, Stroke};
use super::{DEFAULT_SIZE_PX, PlotError, Rendered};

/// More bins than this cannot be told apart on any screen; more likely a unit mistake.
const MAX_BINS: usize = 10_000;

/// An equal-width histogram of counts.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    /// Title above the plot.
    pub title: String,
    /// x-axis label (the sampled quantity, with unit).
    pub x_label: String,
    /// y-axis label; empty gives "count".
    pub y_label: String,
    /// The samples; non-finite ones are skipped and noted.
    pub samples: Vec<f64>,
    /// Number of bins, 1..=10 000.
    pub bins: usize,
    /// Binned range; `None` uses the finite samples' min..max. Samples outside are noted.
    pub range: Option<(f64, f64)>,
    /// Figure size in pixels.
    pub size_px: (u32, u32),
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            samples: Vec::new(),
            bins: 20,
            range: None,
            size_px: DEFAULT_SIZE_PX,
        }
    }
}

impl Histogram {
    /// Bin edges (`bins + 1` values) and counts as drawn.
    pub fn counts(&self) -> Result<(Vec<f64>, Vec<u64>), PlotError> {
        if self.bins == 0 || self.bins > MAX_BINS {
            return Err(PlotError::InvalidParameter {
                field: "Histogram.bins".into(),
                value: self.bins.to_string(),
                expected: "1..=10000 bins",
            });
        }
        let range = check_range("Histogram.range", self.range, false)?;
        let (lo, hi) = match range {
            Some(r) => r,
            None => {
                let finite = self.samples.iter().copied().filter(|v| v.is_finite());
                let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
                if lo > hi { (0.0, 1.0) } else { widen_degenerate(ScaleKind::Linear, lo, hi) }
            }
        };
        let bins = self.bins;
        // Edges as lo + k * (hi - lo) / bins, formed on halves so extreme ranges stay finite.
        let half_w = (hi * 0.5 - lo * 0.5) / bins as f64;
        let edges: Vec<f64> = (0..=bins).map(|k| if k == bins { hi } else { lo + 2.0 * half_w * k as f64 }).collect();
        let counts = if (hi - lo).is_finite() {
            histogram_counts(&self.samples, lo, hi, bins)
        } else {
            // Span overflows f64: bin on halved values (same bins, finite arithmetic).
            let halved: Vec<f64> = self.samples.iter().map(|v| v * 0.5).collect();
            histogram_counts(&halved, lo * 0.5, hi * 0.5, bins)
        };
        Ok((edges, counts))
    }

    pub(crate) fn to_canvas(&self) -> Result<Canvas, PlotError> {
        check_size(self.size_px)?;
        let (edges, counts) = self.counts()?;
        let fill = Fill { color: PALETTE[0], opacity: 0.8 };
        // A white outline separates adjacent bars.
        let stroke = Stroke { color: Color(0xff, 0xff, 0xff), width: 0.8, style: LineStyle::Solid };
        let mut items = Vec::new();
        for (k, &n) in counts.iter().enumerate() {
            if n == 0 {
                continue;
            }
            let (x0, x1, y) = (edges[k], edges[k + 1], n as f64);
            items.push(Item {
                name: "histogram".into(),
                geom: Geom::Area(vec![(x0, 0.0), (x1, 0.0), (x1, y), (x0, y)]),
                stroke: Some(stroke),
                fill: Some(fill),
                marker: None,
            });
        }
        let skipped = self.samples.iter().filter(|v| !v.is_finite()).count();
        let counted: u64 = counts.iter().sum();
        let outside = (self.samples.len() - skipped) as u64 - counted;
        let mut messages = Vec::new();
        if outside > 0 {
            messages.push(format!("{outside} sample(s) outside the binned range"));
        }
        let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
        let lo = edges[0];
        let hi = edges[edges.len() - 1];
        Ok(Canvas {
            size: self.size_px,
            title: self.title.clone(),
            x: AxisConf::linear(&self.x_label, Some((lo, hi)), 0.0),
            y: AxisConf::linear(
                if self.y_label.is_empty() { "count" } else { &self.y_label },
                Some((0.0, 1.05 * max)),
                0.0,
            ),
            equal_aspect: false,
            fit_height: false,
            items,
            legend: Vec::new(),
            skipped_non_finite: skipped,
            messages,
        })
    }

    /// Render to SVG with notes.
    pub fn render(&self) -> Result<Rendered, PlotError> {
        Ok(render_canvas(&self.to_canvas()?))
    }
}

/// Render a [`Histogram`] to an SVG string.
pub fn render_histogram(plot: &Histogram) -> Result<String, PlotError> {
    plot.render().map(|r| r.svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_edges() {
        let h = Histogram { samples: vec![0.0, 1.0, 2.0, 3.0, 4.0, f64::NAN], bins: 4, ..Histogram::default() };
        let (edges, counts) = h.counts().unwrap();
        assert_eq!(edges, vec![0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(counts, vec![1, 1, 1, 2]);
    }

    #[test]
    fn zero_bins_is_an_error() {
        let h = Histogram { bins: 0, ..Histogram::default() };
        assert!(matches!(h.counts(), Err(PlotError::InvalidParameter { .. })));
    }

    #[test]
    fn extreme_range_stays_finite() {
        let h = Histogram { samples: vec![-f64::MAX, 0.0, f64::MAX], bins: 2, ..Histogram::default() };
        let (edges, counts) = h.counts().unwrap();
        assert!(edges.iter().all(|e| e.is_finite()));
        assert_eq!(counts, vec![1, 2]);
    }
}
