//! Box-and-whisker plots (thesis Figs. 4.5, 4.15, 5.6, 7.8).

use super::canvas::{AxisConf, Canvas, Geom, Item, PALETTE, Styler, Swatch, check_size, render as render_canvas};
use super::stats::{BoxStats, Whiskers};
use super::svg::{Color, Fill, LineStyle, Stroke};
use super::{DEFAULT_SIZE_PX, Marker, PlotError, Rendered};

/// Fraction of the distance between neighbouring groups taken by a box.
const BOX_WIDTH_FRAC: f64 = 0.6;

/// Vertical box plots, one box per group: the box spans the 25th to 75th percentile, a line
/// marks the median, whiskers follow [`Whiskers`]. Quartiles use [`quantile_sorted`]
/// (linear interpolation, Hyndman & Fan type 7).
///
/// [`quantile_sorted`]: super::quantile_sorted
#[derive(Debug, Clone, PartialEq)]
pub struct BoxPlot {
    /// Title above the plot.
    pub title: String,
    /// x-axis label (what distinguishes the groups).
    pub x_label: String,
    /// y-axis label (the summarised quantity, with unit).
    pub y_label: String,
    /// (group label, samples); non-finite samples are skipped and noted.
    pub groups: Vec<(String, Vec<f64>)>,
    /// Numeric x position of each group (same length as `groups`), for a quantitative axis
    /// such as "percentage of landmarks placed". `None`: groups at 0, 1, 2, ...
    pub group_x: Option<Vec<f64>>,
    /// Whisker rule.
    pub whiskers: Whiskers,
    /// A thick vertical reference line `(x, label)`, e.g. the greedy solution in thesis
    /// Fig. 4.5. `x` is in `group_x` units, or in group-index units (0 = first group,
    /// fractions allowed) when `group_x` is `None`.
    pub vline: Option<(f64, String)>,
    /// Figure size in pixels.
    pub size_px: (u32, u32),
}

impl Default for BoxPlot {
    fn default() -> Self {
        Self {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            groups: Vec::new(),
            group_x: None,
            whiskers: Whiskers::MinMax,
            vline: None,
            size_px: DEFAULT_SIZE_PX,
        }
    }
}

fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<(f64, f64)> {
    vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
}

impl BoxPlot {
    /// Summary statistics of every group, in order (`None` for a group without finite
    /// samples).
    pub fn stats(&self) -> Vec<Option<BoxStats>> {
        self.groups.iter().map(|(_, s)| BoxStats::compute(s, self.whiskers)).collect()
    }

    fn positions(&self) -> Result<Vec<f64>, PlotError> {
        match &self.group_x {
            None => Ok((0..self.groups.len()).map(|i| i as f64).collect()),
            Some(xs) => {
                if xs.len() != self.groups.len() {
                    return Err(PlotError::InvalidParameter {
                        field: "BoxPlot.group_x".into(),
                        value: format!("{} positions", xs.len()),
                        expected: "one position per group",
                    });
                }
                if let Some(bad) = xs.iter().find(|v| !v.is_finite()) {
                    return Err(PlotError::InvalidParameter {
                        field: "BoxPlot.group_x".into(),
                        value: bad.to_string(),
                        expected: "finite positions",
                    });
                }
                Ok(xs.clone())
            }
        }
    }

    pub(crate) fn to_canvas(&self) -> Result<Canvas, PlotError> {
        check_size(self.size_px)?;
        let pos = self.positions()?;
        if let Some((x, _)) = &self.vline
            && !x.is_finite()
        {
            return Err(PlotError::InvalidParameter {
                field: "BoxPlot.vline".into(),
                value: x.to_string(),
                expected: "a finite position",
            });
        }
        // Box width from the smallest gap between distinct positions.
        let mut sorted = pos.clone();
        sorted.sort_by(f64::total_cmp);
        sorted.dedup();
        let gap = sorted.windows(2).map(|w| w[1] - w[0]).fold(f64::INFINITY, f64::min);
        let gap = if gap.is_finite() && gap > 0.0 {
            gap
        } else if self.group_x.is_some() && sorted.first().is_some_and(|p| *p != 0.0) {
            // A single numeric group: scale the box with its position.
            0.2 * sorted[0].abs()
        } else {
            1.0
        };
        let half = 0.5 * BOX_WIDTH_FRAC * gap;

        let color = PALETTE[0];
        let median_color = PALETTE[3];
        let box_fill = Fill { color, opacity: 0.25 };
        let box_stroke = Stroke { color, width: 1.3, style: LineStyle::Solid };
        let whisker = Stroke { color: Color(0x33, 0x33, 0x33), width: 1.2, style: LineStyle::Solid };
        let median = Stroke { color: median_color, width: 2.2, style: LineStyle::Solid };
        let mut items = Vec::new();
        let mut skipped = 0;
        let mut messages = Vec::new();
        let line = |name: &str, pts: Vec<(f64, f64)>, s: Stroke| Item {
            name: name.to_string(),
            geom: Geom::Line(pts),
            stroke: Some(s),
            fill: None,
            marker: None,
        };
        for ((label, samples), &x) in self.groups.iter().zip(&pos) {
            skipped += samples.iter().filter(|v| !v.is_finite()).count();
            let Some(b) = BoxStats::compute(samples, self.whiskers) else {
                messages.push(format!("group '{label}' has no finite samples"));
                continue;
            };
            let cap = 0.5 * half;
            items.push(line(label, vec![(x, b.q3), (x, b.whisker_hi)], whisker));
            items.push(line(label, vec![(x, b.q1), (x, b.whisker_lo)], whisker));
            items.push(line(label, vec![(x - cap, b.whisker_hi), (x + cap, b.whisker_hi)], whisker));
            items.push(line(label, vec![(x - cap, b.whisker_lo), (x + cap, b.whisker_lo)], whisker));
            items.push(Item {
                name: label.clone(),
                geom: Geom::Area(rect(x - half, b.q1, x + half, b.q3)),
                stroke: Some(box_stroke),
                fill: Some(box_fill),
                marker: None,
            });
            items.push(line(label, vec![(x - half, b.median), (x + half, b.median)], median));
            if !b.outliers.is_empty() {
                items.push(Item {
                    name: label.clone(),
                    geom: Geom::Markers(b.outliers.iter().map(|v| (x, *v)).collect()),
                    stroke: None,
                    fill: None,
                    marker: Some((Marker::Plus, median_color, 3.5)),
                });
            }
        }
        let mut styler = Styler::default();
        let mut lo = sorted.first().copied().unwrap_or(0.0) - gap * 0.6;
        let mut hi = sorted.last().copied().unwrap_or(0.0) + gap * 0.6;
        if let Some((x, label)) = &self.vline {
            let s = Stroke { color: Color(0x22, 0x22, 0x22), width: 3.0, style: LineStyle::Solid };
            styler.legend(label, Swatch::Line(s));
            items.push(Item { name: label.clone(), geom: Geom::VLine(*x), stroke: Some(s), fill: None, marker: None });
            lo = lo.min(x - 0.3 * gap);
            hi = hi.max(x + 0.3 * gap);
        }
        let mut x = AxisConf::linear(&self.x_label, Some((lo, hi)), 0.0);
        x.fixed_ticks = Some(self.groups.iter().zip(&pos).map(|((l, _), p)| (*p, l.clone())).collect());
        Ok(Canvas {
            size: self.size_px,
            title: self.title.clone(),
            x,
            y: AxisConf::linear(&self.y_label, None, 0.05),
            equal_aspect: false,
            fit_height: false,
            items,
            legend: styler.legend,
            skipped_non_finite: skipped,
            messages,
        })
    }

    /// Render to SVG with notes.
    pub fn render(&self) -> Result<Rendered, PlotError> {
        Ok(render_canvas(&self.to_canvas()?))
    }
}

/// Render a [`BoxPlot`] to an SVG string.
pub fn render_box(plot: &BoxPlot) -> Result<String, PlotError> {
    plot.render().map(|r| r.svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn group_positions_must_match_groups() {
        let p = BoxPlot {
            groups: vec![("a".into(), vec![1.0]), ("b".into(), vec![2.0])],
            group_x: Some(vec![1.0]),
            ..BoxPlot::default()
        };
        match p.render() {
            Err(PlotError::InvalidParameter { field, .. }) => assert_eq!(field, "BoxPlot.group_x"),
            other => panic!("expected InvalidParameter, got {other:?}"),
        }
    }

    #[test]
    fn boxes_span_the_quartiles() {
        let p = BoxPlot { groups: vec![("a".into(), (1..=9).map(f64::from).collect())], ..BoxPlot::default() };
        let c = p.to_canvas().unwrap();
        let area = c
            .items
            .iter()
            .find_map(|i| match &i.geom {
                Geom::Area(pts) => Some(pts.clone()),
                _ => None,
            })
            .unwrap();
        let ys: Vec<f64> = area.iter().map(|p| p.1).collect();
        assert_eq!(ys.iter().copied().fold(f64::MAX, f64::min), 3.0);
        assert_eq!(ys.iter().copied().fold(f64::MIN, f64::max), 7.0);
    }
}
