//! Line plots (several series, horizontal/vertical reference lines, shaded bands, optional
//! log y axis) and empirical-CDF plots built on them.

use super::canvas::{AxisConf, Canvas, Geom, Item, Styler, Swatch, check_range, check_size, render as render_canvas};
use super::scale::ScaleKind;
use super::stats::cdf_points;
use super::svg::{Fill, LineStyle, Stroke};
use super::{DEFAULT_SIZE_PX, PlotError, Rendered};
use crate::plot::Marker;

/// Width of data lines in pixels.
const SERIES_WIDTH_PX: f64 = 1.8;
/// Width of reference lines (bounds, thresholds) in pixels.
const REF_WIDTH_PX: f64 = 1.5;
/// Radius of point markers in pixels.
const POINT_RADIUS_PX: f64 = 3.0;
/// Opacity of band fills: light enough to see grid and series through.
const BAND_OPACITY: f64 = 0.22;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SeriesKind {
    /// Straight segments between consecutive points.
    #[default]
    Line,
    /// A marker at each point, no connecting line.
    Points,
    /// A staircase holding each y until the next x ("post" steps, as an empirical CDF or a
    /// sample-and-hold signal). Points should be sorted by x.
    Step,
}

/// One data series.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Legend label; series with the same label share colour and legend row; an empty label
    /// gives no legend row.
    pub label: String,
    /// (x, y) points in drawing order. A point with a NaN or infinite coordinate is skipped
    /// and breaks the line there.
    pub points: Vec<(f64, f64)>,
    /// Line, markers or steps.
    pub kind: SeriesKind,
}

impl Series {
    /// A line series.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self { label: label.into(), points, kind: SeriesKind::Line }
    }

    /// A marker-only series.
    pub fn points(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self { label: label.into(), points, kind: SeriesKind::Points }
    }

    /// A step series.
    pub fn step(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self { label: label.into(), points, kind: SeriesKind::Step }
    }
}

/// A dashed horizontal reference line across the plot (a bound, a probability level).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HLine {
    /// Height in data units.
    pub y: f64,
    /// Legend label (lines with equal labels share one row, e.g. lower and upper bound).
    pub label: String,
}

/// A dashed vertical reference line across the plot (a threshold such as lambda).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VLine {
    /// Position in data units.
    pub x: f64,
    /// Legend label.
    pub label: String,
}

/// A shaded region between two curves, e.g. the chi-square acceptance interval of the
/// NEES, or mean +- one predicted sigma.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Band {
    /// Legend label.
    pub label: String,
    /// (x, lo, hi) triples; sorted by x before drawing; a triple with a non-finite value is
    /// skipped and splits the band.
    pub points: Vec<(f64, f64, f64)>,
}

/// A line plot.
#[derive(Debug, Clone, PartialEq)]
pub struct LinePlot {
    /// Title above the plot (empty: none).
    pub title: String,
    /// x-axis label, with unit.
    pub x_label: String,
    /// y-axis label, with unit.
    pub y_label: String,
    /// Data series, drawn in order on top of bands and reference lines.
    pub series: Vec<Series>,
    /// Horizontal reference lines.
    pub hlines: Vec<HLine>,
    /// Vertical reference lines.
    pub vlines: Vec<VLine>,
    /// Shaded bands, drawn first.
    pub bands: Vec<Band>,
    /// Logarithmic y axis; values <= 0 cannot be shown and are noted.
    pub log_y: bool,
    /// Explicit x range (otherwise the data extent); the y range then adapts to the data
    /// inside it.
    pub x_range: Option<(f64, f64)>,
    /// Explicit y range (otherwise the data extent plus 5 %).
    pub y_range: Option<(f64, f64)>,
    /// Figure size in pixels.
    pub size_px: (u32, u32),
}

impl Default for LinePlot {
    fn default() -> Self {
        Self {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            series: Vec::new(),
            hlines: Vec::new(),
            vlines: Vec::new(),
            bands: Vec::new(),
            log_y: false,
            x_range: None,
            y_range: None,
            size_px: DEFAULT_SIZE_PX,
        }
    }
}

/// Split `pts` at points with a non-finite coordinate; returns the finite runs and how many
/// points were dropped.
fn finite_runs(pts: &[(f64, f64)]) -> (Vec<Vec<(f64, f64)>>, usize) {
    let mut runs = Vec::new();
    let mut cur = Vec::new();
    let mut skipped = 0;
    for p in pts {
        if p.0.is_finite() && p.1.is_finite() {
            cur.push(*p);
        } else {
            skipped += 1;
            if !cur.is_empty() {
                runs.push(std::mem::take(&mut cur));
            }
        }
    }
    if !cur.is_empty() {
        runs.push(cur);
    }
    (runs, skipped)
}

/// Join runs into one polyline with NaN breaks (the canvas splits on them).
fn join_runs(runs: Vec<Vec<(f64, f64)>>) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(runs.iter().map(|r| r.len() + 1).sum());
    for (i, r) in runs.into_iter().enumerate() {
        if i > 0 {
            out.push((f64::NAN, f64::NAN));
        }
        out.extend(r);
    }
    out
}

/// Staircase corners of a post-step run.
fn steps(run: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(2 * run.len());
    for (i, p) in run.iter().enumerate() {
        if i > 0 {
            out.push((p.0, run[i - 1].1));
        }
        out.push(*p);
    }
    out
}

impl LinePlot {
    pub(crate) fn to_canvas(&self) -> Result<Canvas, PlotError> {
        check_size(self.size_px)?;
        let x_range = check_range("LinePlot.x_range", self.x_range, false)?;
        let y_range = check_range("LinePlot.y_range", self.y_range, self.log_y)?;
        let mut styler = Styler::default();
        let mut skipped = 0usize;

        // Colours and legend rows: series first (they are what the figure is about), then
        // bands and reference lines.
        let series_colors: Vec<_> = self.series.iter().map(|s| styler.color(&s.label)).collect();
        let band_colors: Vec<_> = self.bands.iter().map(|b| styler.color(&b.label)).collect();
        let h_colors: Vec<_> = self.hlines.iter().map(|l| styler.color(&l.label)).collect();
        let v_colors: Vec<_> = self.vlines.iter().map(|l| styler.color(&l.label)).collect();

        let mut items = Vec::new();
        let mut series_items = Vec::new();
        for (s, &color) in self.series.iter().zip(&series_colors) {
            let (runs, dropped) = finite_runs(&s.points);
            skipped += dropped;
            let stroke = Stroke { color, width: SERIES_WIDTH_PX, style: LineStyle::Solid };
            let item = match s.kind {
                SeriesKind::Line | SeriesKind::Step => {
                    styler.legend(&s.label, Swatch::Line(stroke));
                    let runs = if s.kind == SeriesKind::Step { runs.iter().map(|r| steps(r)).collect() } else { runs };
                    Item {
                        name: s.label.clone(),
                        geom: Geom::Line(join_runs(runs)),
                        stroke: Some(stroke),
                        fill: None,
                        marker: None,
                    }
                }
                SeriesKind::Points => {
                    let marker = (Marker::FilledCircle, color, POINT_RADIUS_PX);
                    styler.legend(&s.label, Swatch::Marker(marker.0, marker.1, marker.2));
                    Item {
                        name: s.label.clone(),
                        geom: Geom::Markers(runs.into_iter().flatten().collect()),
                        stroke: None,
                        fill: None,
                        marker: Some(marker),
                    }
                }
            };
            series_items.push(item);
        }
        for (b, &color) in self.bands.iter().zip(&band_colors) {
            let fill = Fill { color, opacity: BAND_OPACITY };
            styler.legend(&b.label, Swatch::Patch(fill, None));
            let mut pts: Vec<(f64, f64, f64)> = Vec::with_capacity(b.points.len());
            let mut split_after = Vec::new();
            for p in &b.points {
                if p.0.is_finite() && p.1.is_finite() && p.2.is_finite() {
                    pts.push((p.0, p.1.min(p.2), p.1.max(p.2)));
                } else {
                    skipped += 1;
                    split_after.push(pts.len());
                }
            }
            // Sort within each finite stretch (a band is a function of x).
            let mut start = 0;
            split_after.push(pts.len());
            for end in split_after {
                if end <= start {
                    continue;
                }
                let mut seg = pts[start..end].to_vec();
                seg.sort_by(|a, b| a.0.total_cmp(&b.0));
                start = end;
                if seg.len() < 2 {
                    continue;
                }
                let mut poly: Vec<(f64, f64)> = seg.iter().map(|p| (p.0, p.2)).collect();
                poly.extend(seg.iter().rev().map(|p| (p.0, p.1)));
                items.push(Item {
                    name: b.label.clone(),
                    geom: Geom::Area(poly),
                    stroke: None,
                    fill: Some(fill),
                    marker: None,
                });
            }
        }
        let ref_stroke = |color| Stroke { color, width: REF_WIDTH_PX, style: LineStyle::Dashed };
        for (l, &color) in self.hlines.iter().zip(&h_colors) {
            if !l.y.is_finite() {
                skipped += 1;
                continue;
            }
            styler.legend(&l.label, Swatch::Line(ref_stroke(color)));
            items.push(Item {
                name: l.label.clone(),
                geom: Geom::HLine(l.y),
                stroke: Some(ref_stroke(color)),
                fill: None,
                marker: None,
            });
        }
        for (l, &color) in self.vlines.iter().zip(&v_colors) {
            if !l.x.is_finite() {
                skipped += 1;
                continue;
            }
            styler.legend(&l.label, Swatch::Line(ref_stroke(color)));
            items.push(Item {
                name: l.label.clone(),
                geom: Geom::VLine(l.x),
                stroke: Some(ref_stroke(color)),
                fill: None,
                marker: None,
            });
        }
        items.extend(series_items);

        // Tight x for lines (time axes start and end with the data, as in the thesis);
        // a little room when markers would otherwise be cut in half at the frame.
        let has_points = self.series.iter().any(|s| s.kind == SeriesKind::Points);
        let x = AxisConf::linear(&self.x_label, x_range, if has_points { 0.03 } else { 0.0 });
        let mut y = AxisConf::linear(&self.y_label, y_range, 0.05);
        if self.log_y {
            y.kind = ScaleKind::Log10;
        }
        Ok(Canvas {
            size: self.size_px,
            title: self.title.clone(),
            x,
            y,
            equal_aspect: false,
            fit_height: false,
            items,
            legend: styler.legend,
            skipped_non_finite: skipped,
            messages: Vec::new(),
        })
    }

    /// Render to SVG with notes.
    pub fn render(&self) -> Result<Rendered, PlotError> {
        Ok(render_canvas(&self.to_canvas()?))
    }
}

/// Render a [`LinePlot`] to an SVG string.
pub fn render_line(plot: &LinePlot) -> Result<String, PlotError> {
    plot.render().map(|r| r.svg)
}

/// Empirical CDFs of one or more sample sets, with optional reference lines: e.g. the
/// distribution of the position error with a vertical line at the accuracy bound lambda and
/// a horizontal one at the required probability psi (thesis ch. 6).
#[derive(Debug, Clone, PartialEq)]
pub struct CdfPlot {
    /// Title above the plot.
    pub title: String,
    /// x-axis label (the sampled quantity, with unit).
    pub x_label: String,
    /// y-axis label; empty gives "empirical CDF".
    pub y_label: String,
    /// (label, samples) per curve; see [`cdf_points`] for NaN and infinity handling.
    pub samples: Vec<(String, Vec<f64>)>,
    /// Vertical reference lines (thresholds).
    pub vlines: Vec<VLine>,
    /// Horizontal reference lines (probability levels).
    pub hlines: Vec<HLine>,
    /// Explicit x range.
    pub x_range: Option<(f64, f64)>,
    /// Figure size in pixels.
    pub size_px: (u32, u32),
}

impl Default for CdfPlot {
    fn default() -> Self {
        Self {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            samples: Vec::new(),
            vlines: Vec::new(),
            hlines: Vec::new(),
            x_range: None,
            size_px: DEFAULT_SIZE_PX,
        }
    }
}

impl CdfPlot {
    /// The equivalent line plot (step series from [`cdf_points`], y from 0 to 1).
    pub fn to_line_plot(&self) -> LinePlot {
        LinePlot {
            title: self.title.clone(),
            x_label: self.x_label.clone(),
            y_label: if self.y_label.is_empty() { "empirical CDF".to_string() } else { self.y_label.clone() },
            series: self.samples.iter().map(|(label, s)| Series::step(label.clone(), cdf_points(s))).collect(),
            hlines: self.hlines.clone(),
            vlines: self.vlines.clone(),
            bands: Vec::new(),
            log_y: false,
            x_range: self.x_range,
            // A little headroom so a curve reaching 1 is not hidden by the frame.
            y_range: Some((-0.02, 1.02)),
            size_px: self.size_px,
        }
    }

    /// Render to SVG with notes. Sample sets containing NaN or infinite values get a visible
    /// note (infinite samples keep the curve below 1 by design).
    pub fn render(&self) -> Result<Rendered, PlotError> {
        let mut canvas = self.to_line_plot().to_canvas()?;
        for (label, s) in &self.samples {
            let nan = s.iter().filter(|v| v.is_nan()).count();
            let inf = s.iter().filter(|v| v.is_infinite()).count();
            if nan > 0 {
                canvas.messages.push(format!("'{label}': {nan} NaN sample(s) ignored"));
            }
            if inf > 0 {
                canvas
                    .messages
                    .push(format!("'{label}': {inf} of {} samples infinite (counted, not drawn)", s.len() - nan));
            }
        }
        Ok(render_canvas(&canvas))
    }
}

/// Render a [`CdfPlot`] to an SVG string.
pub fn render_cdf(plot: &CdfPlot) -> Result<String, PlotError> {
    plot.render().map(|r| r.svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_hold_until_next_x() {
        assert_eq!(
            steps(&[(0.0, 1.0), (1.0, 2.0), (3.0, 0.5)]),
            vec![(0.0, 1.0), (1.0, 1.0), (1.0, 2.0), (3.0, 2.0), (3.0, 0.5)]
        );
    }

    #[test]
    fn non_finite_points_split_runs_and_are_counted() {
        let (runs, skipped) = finite_runs(&[(0.0, 1.0), (1.0, f64::NAN), (2.0, 2.0), (f64::INFINITY, 0.0)]);
        assert_eq!(runs, vec![vec![(0.0, 1.0)], vec![(2.0, 2.0)]]);
        assert_eq!(skipped, 2);
    }

    #[test]
    fn invalid_ranges_are_errors_naming_the_field() {
        let p = LinePlot { y_range: Some((0.0, 1.0)), log_y: true, ..LinePlot::default() };
        match p.render() {
            Err(PlotError::InvalidRange { field, .. }) => assert_eq!(field, "LinePlot.y_range"),
            other => panic!("expected InvalidRange, got {other:?}"),
        }
        let p = LinePlot { x_range: Some((2.0, 1.0)), ..LinePlot::default() };
        assert!(matches!(p.render(), Err(PlotError::InvalidRange { .. })));
    }

    #[test]
    fn same_label_shares_colour_and_legend_row() {
        let p = LinePlot {
            hlines: vec![HLine { y: 1.0, label: "95% bounds".into() }, HLine { y: 5.0, label: "95% bounds".into() }],
            series: vec![Series::line("NEES", vec![(0.0, 3.0), (1.0, 2.5)])],
            ..LinePlot::default()
        };
        let c = p.to_canvas().unwrap();
        assert_eq!(c.legend.len(), 2);
        assert_eq!(c.legend[0].label, "NEES");
        let strokes: Vec<_> =
            c.items.iter().filter(|i| i.name == "95% bounds").map(|i| i.stroke.unwrap().color).collect();
        assert_eq!(strokes.len(), 2);
        assert_eq!(strokes[0], strokes[1]);
    }
}
