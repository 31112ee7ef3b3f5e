//! Maps with equal axis scaling: walls and obstacles, robot paths, anchors and landmarks,
//! error scatters with covariance ellipses and uncertainty circles (thesis Figs. 4.4, 4.11).

use super::canvas::{AxisConf, Canvas, Geom, Item, Styler, Swatch, check_range, check_size, render as render_canvas};
use super::svg::{Color, Fill, LineStyle, Stroke};
use super::{Marker, PlotError, Rendered};

/// Vertices used to draw an ellipse or circle: below 1 px deviation from the true curve for
/// radii up to ~300 px (sagitta r (1 - cos(pi/96)) = 0.00054 r).
const CURVE_VERTICES: usize = 96;
const PATH_WIDTH_PX: f64 = 1.6;
const OUTLINE_WIDTH_PX: f64 = 1.0;
const MARKER_RADIUS_PX: f64 = 3.5;
const WALL_FILL: Color = Color(0xc8, 0xc8, 0xc8);
const WALL_EDGE: Color = Color(0x80, 0x80, 0x80);

/// How far an ellipse reaches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EllipseExtent {
    /// Mahalanobis radius k: the k-sigma contour (k > 0).
    Sigma(f64),
    /// The contour containing this probability mass of a 2-D Gaussian, 0 < p < 1; its
    /// Mahalanobis radius is sqrt(-2 ln(1 - p)) (chi-square with 2 degrees of freedom).
    Prob(f64),
}

impl EllipseExtent {
    /// Mahalanobis radius, or an error naming `field`.
    fn radius(self, field: String) -> Result<f64, PlotError> {
        match self {
            EllipseExtent::Sigma(k) if k.is_finite() && k > 0.0 => Ok(k),
            EllipseExtent::Sigma(k) => Err(PlotError::InvalidParameter {
                field,
                value: format!("Sigma({k})"),
                expected: "a finite number of sigmas > 0",
            }),
            EllipseExtent::Prob(p) if p > 0.0 && p < 1.0 => Ok((-2.0 * (-p).ln_1p()).sqrt()),
            EllipseExtent::Prob(p) => Err(PlotError::InvalidParameter {
                field,
                value: format!("Prob({p})"),
                expected: "a probability strictly between 0 and 1",
            }),
        }
    }
}

/// A covariance ellipse of a 2-D position.
#[derive(Debug, Clone, PartialEq)]
pub struct Ellipse {
    /// Centre (mean) in metres.
    pub center: [f64; 2],
    /// 2x2 position covariance in m^2 (row-major); must be symmetric positive semi-definite.
    pub cov_xy: [[f64; 2]; 2],
    /// Sigma multiple or probability mass.
    pub extent: EllipseExtent,
    /// Legend label; give it the label of the point set it summarises to share its colour
    /// and legend row.
    pub label: String,
    /// Outline dash style (thesis Fig. 4.11 draws the NBE dashed, the EKF solid).
    pub style: LineStyle,
}

impl Ellipse {
    /// A k-sigma ellipse with a solid outline.
    pub fn sigma(center: [f64; 2], cov_xy: [[f64; 2]; 2], k: f64, label: impl Into<String>) -> Self {
        Self { center, cov_xy, extent: EllipseExtent::Sigma(k), label: label.into(), style: LineStyle::Solid }
    }

    /// The ellipse containing probability `p` of the Gaussian, solid outline.
    pub fn prob(center: [f64; 2], cov_xy: [[f64; 2]; 2], p: f64, label: impl Into<String>) -> Self {
        Self { center, cov_xy, extent: EllipseExtent::Prob(p), label: label.into(), style: LineStyle::Solid }
    }

    /// Semi-axes (major, minor) in metres and the major axis angle in radians for
    /// Mahalanobis radius `k`, or `None` if the covariance is not finite, symmetric and
    /// positive semi-definite (relative tolerance 1e-9, covering rounding in a filter's
    /// covariance update).
    pub fn axes(&self, k: f64) -> Option<(f64, f64, f64)> {
        let [[a, b1], [b2, d]] = self.cov_xy;
        let (major, minor, angle) = locus_robots::metrics::ellipse_axes(&nalgebra::Matrix2::new(a, b1, b2, d))?;
        Some((k * major, k * minor, angle))
    }
}

/// A map: everything in world coordinates (metres), 1 m in x drawn as long as 1 m in y.
#[derive(Debug, Clone, PartialEq)]
pub struct MapPlot {
    /// Title above the map.
    pub title: String,
    /// x-axis label; default "x (m)".
    pub x_label: String,
    /// y-axis label; default "y (m)".
    pub y_label: String,
    /// Wall and obstacle polygons, filled grey (a two-point outline is drawn as a thick
    /// wall segment).
    pub outlines: Vec<Vec<[f64; 2]>>,
    /// (label, polyline) robot or walker paths; paths with one label share a colour.
    pub paths: Vec<(String, Vec<[f64; 2]>)>,
    /// (label, points, marker): anchors, landmarks, error samples.
    pub point_sets: Vec<(String, Vec<[f64; 2]>, Marker)>,
    /// Covariance ellipses.
    pub ellipses: Vec<Ellipse>,
    /// (centre, radius in m, label): e.g. the target uncertainty region, drawn dash-dotted.
    pub circles: Vec<([f64; 2], f64, String)>,
    /// Explicit x range in m (the other axis still widens to keep the aspect equal).
    pub x_range: Option<(f64, f64)>,
    /// Explicit y range in m.
    pub y_range: Option<(f64, f64)>,
    /// Figure size in pixels (width, maximum height).
    pub size_px: (u32, u32),
    /// Reduce the height (down to 150 px) when the world is wider than the figure's
    /// aspect, so a 70 x 4 m corridor is not a thin strip in a sea of white. Default true.
    pub fit_height: bool,
}

impl Default for MapPlot {
    fn default() -> Self {
        Self {
            title: String::new(),
            x_label: "x (m)".into(),
            y_label: "y (m)".into(),
            outlines: Vec::new(),
            paths: Vec::new(),
            point_sets: Vec::new(),
            ellipses: Vec::new(),
            circles: Vec::new(),
            x_range: None,
            y_range: None,
            // Worlds are often closer to square than time series: a little taller.
            size_px: (800, 600),
            fit_height: true,
        }
    }
}

/// Split a polyline at non-finite vertices (joined with NaN breaks) and count them.
fn finite_polyline(pts: &[[f64; 2]], skipped: &mut usize) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(pts.len());
    for p in pts {
        if p[0].is_finite() && p[1].is_finite() {
            out.push((p[0], p[1]));
        } else {
            *skipped += 1;
            if out.last().is_some_and(|q: &(f64, f64)| q.0.is_finite()) {
                out.push((f64::NAN, f64::NAN));
            }
        }
    }
    out
}

fn closed_curve(c: [f64; 2], a: f64, b: f64, angle: f64) -> Vec<(f64, f64)> {
    let (s, co) = angle.sin_cos();
    (0..=CURVE_VERTICES)
        .map(|i| {
            let t = std::f64::consts::TAU * i as f64 / CURVE_VERTICES as f64;
            let (u, v) = (a * t.cos(), b * t.sin());
            (c[0] + u * co - v * s, c[1] + u * s + v * co)
        })
        .collect()
}

impl MapPlot {
    pub(crate) fn to_canvas(&self) -> Result<Canvas, PlotError> {
        check_size(self.size_px)?;
        let x_range = check_range("MapPlot.x_range", self.x_range, false)?;
        let y_range = check_range("MapPlot.y_range", self.y_range, false)?;
        let radii = self
            .ellipses
            .iter()
            .enumerate()
            .map(|(i, e)| e.extent.radius(format!("MapPlot.ellipses[{i}].extent")))
            .collect::<Result<Vec<f64>, PlotError>>()?;

        let mut styler = Styler::default();
        let mut skipped = 0usize;
        let mut messages = Vec::new();
        let mut items = Vec::new();

        // Colours in legend order: paths, point sets, ellipses, circles.
        let path_colors: Vec<_> = self.paths.iter().map(|p| styler.color(&p.0)).collect();
        let set_colors: Vec<_> = self.point_sets.iter().map(|p| styler.color(&p.0)).collect();
        let ell_colors: Vec<_> = self.ellipses.iter().map(|e| styler.color(&e.label)).collect();
        let circ_colors: Vec<_> = self.circles.iter().map(|c| styler.color(&c.2)).collect();

        for o in &self.outlines {
            let pts = finite_polyline(o, &mut skipped);
            let pts: Vec<(f64, f64)> = pts.into_iter().filter(|p| p.0.is_finite()).collect();
            match pts.len() {
                0 | 1 => {}
                2 => items.push(Item {
                    name: "wall".into(),
                    geom: Geom::Line(pts),
                    stroke: Some(Stroke { color: WALL_EDGE, width: 3.0, style: LineStyle::Solid }),
                    fill: None,
                    marker: None,
                }),
                _ => items.push(Item {
                    name: "wall".into(),
                    geom: Geom::Area(pts),
                    stroke: Some(Stroke { color: WALL_EDGE, width: OUTLINE_WIDTH_PX, style: LineStyle::Solid }),
                    fill: Some(Fill { color: WALL_FILL, opacity: 1.0 }),
                    marker: None,
                }),
            }
        }
        let mut sets = Vec::new();
        for ((label, pts), &color) in self.paths.iter().map(|p| (&p.0, &p.1)).zip(&path_colors) {
            let s = Stroke { color, width: PATH_WIDTH_PX, style: LineStyle::Solid };
            styler.legend(label, Swatch::Line(s));
            items.push(Item {
                name: label.clone(),
                geom: Geom::Line(finite_polyline(pts, &mut skipped)),
                stroke: Some(s),
                fill: None,
                marker: None,
            });
        }
        for ((label, pts, marker), &color) in self.point_sets.iter().map(|p| (&p.0, &p.1, p.2)).zip(&set_colors) {
            styler.legend(label, Swatch::Marker(marker, color, MARKER_RADIUS_PX));
            let finite: Vec<(f64, f64)> =
                pts.iter().filter(|p| p[0].is_finite() && p[1].is_finite()).map(|p| (p[0], p[1])).collect();
            skipped += pts.len() - finite.len();
            sets.push(Item {
                name: label.clone(),
                geom: Geom::Markers(finite),
                stroke: None,
                fill: None,
                marker: Some((marker, color, MARKER_RADIUS_PX)),
            });
        }
        // Markers over paths and outlines; ellipses and circles (summaries) on top of them.
        items.extend(sets);
        for ((c, r, label), &color) in self.circles.iter().map(|c| (c.0, c.1, &c.2)).zip(&circ_colors) {
            if !(c[0].is_finite() && c[1].is_finite() && r.is_finite()) {
                skipped += 1;
                continue;
            }
            if r < 0.0 {
                messages.push(format!("circle '{label}' has negative radius {r}, not drawn"));
                continue;
            }
            let s = Stroke { color, width: PATH_WIDTH_PX, style: LineStyle::DashDot };
            styler.legend(label, Swatch::Line(s));
            items.push(Item {
                name: label.clone(),
                geom: Geom::Line(closed_curve(c, r, r, 0.0)),
                stroke: Some(s),
                fill: None,
                marker: None,
            });
        }
        for ((e, &k), &color) in self.ellipses.iter().zip(&radii).zip(&ell_colors) {
            if !(e.center[0].is_finite() && e.center[1].is_finite()) {
                skipped += 1;
                continue;
            }
            let Some((a, b, angle)) = e.axes(k) else {
                messages.push(format!(
                    "ellipse '{}': covariance is not finite symmetric positive semi-definite, not drawn",
                    e.label
                ));
                continue;
            };
            let s = Stroke { color, width: PATH_WIDTH_PX, style: e.style };
            styler.legend(&e.label, Swatch::Line(s));
            items.push(Item {
                name: e.label.clone(),
                geom: Geom::Line(closed_curve(e.center, a, b, angle)),
                stroke: Some(s),
                fill: None,
                marker: None,
            });
        }
        Ok(Canvas {
            size: self.size_px,
            title: self.title.clone(),
            x: AxisConf::linear(&self.x_label, x_range, 0.03),
            y: AxisConf::linear(&self.y_label, y_range, 0.03),
            equal_aspect: true,
            fit_height: self.fit_height,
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

/// Render a [`MapPlot`] to an SVG string.
pub fn render_map(plot: &MapPlot) -> Result<String, PlotError> {
    plot.render().map(|r| r.svg)
}

#[cfg(test)]
mod tests {
    use super::super::canvas::arrange;
    use super::*;

    #[test]
    fn ellipse_axes_from_covariance() {
        let e = Ellipse::sigma([0.0, 0.0], [[4.0, 0.0], [0.0, 1.0]], 1.0, "");
        let (a, b, angle) = e.axes(1.0).unwrap();
        assert!((a - 2.0).abs() < 1e-12 && (b - 1.0).abs() < 1e-12 && angle.abs() < 1e-12);
        // Rotated by 45 degrees: eigenvalues 3 and 1 of [[2, 1], [1, 2]].
        let e = Ellipse::sigma([0.0, 0.0], [[2.0, 1.0], [1.0, 2.0]], 2.0, "");
        let (a, b, angle) = e.axes(2.0).unwrap();
        assert!((a - 2.0 * 3f64.sqrt()).abs() < 1e-12);
        assert!((b - 2.0).abs() < 1e-12);
        assert!((angle - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        // Not PSD, not symmetric, not finite.
        for cov in [[[1.0, 2.0], [2.0, 1.0]], [[1.0, 0.5], [0.0, 1.0]], [[f64::NAN, 0.0], [0.0, 1.0]]] {
            assert!(Ellipse::sigma([0.0, 0.0], cov, 1.0, "").axes(1.0).is_none());
        }
    }

    #[test]
    fn probability_extent_matches_chi_square_two_dof() {
        // Pr[chi2_2 <= k^2] = 1 - exp(-k^2 / 2); p = 0.95 gives k^2 = 5.991.
        let k = EllipseExtent::Prob(0.95).radius(String::new()).unwrap();
        assert!((k * k - 5.991_464_547).abs() < 1e-8);
        assert!(EllipseExtent::Prob(1.0).radius("f".into()).is_err());
        assert!(EllipseExtent::Sigma(0.0).radius("f".into()).is_err());
    }

    #[test]
    fn equal_aspect_gives_equal_pixels_per_metre() {
        // A long thin corridor (70 x 4 m) and a tall one: both must keep 1 m = 1 m.
        for outline in [
            vec![[0.0, 0.0], [70.0, 0.0], [70.0, 4.0], [0.0, 4.0]],
            vec![[0.0, 0.0], [4.0, 0.0], [4.0, 70.0], [0.0, 70.0]],
        ] {
            let m = MapPlot {
                outlines: vec![outline],
                point_sets: vec![("anchors".into(), vec![[1.0, 1.0]], Marker::Triangle)],
                ..MapPlot::default()
            };
            let (l, _) = arrange(&m.to_canvas().unwrap());
            let (sx, sy) = (l.xa.px_per_unit(), l.ya.px_per_unit());
            // Pixel coordinates are exact floating point; 1e-9 relative is rounding only.
            assert!((sx - sy).abs() <= 1e-9 * sx, "sx {sx} sy {sy}");
            // The world is fully visible.
            assert!(l.xa.lo <= 0.0 && l.ya.lo <= 0.0);
            assert!(l.xa.hi >= 4.0 && l.ya.hi >= 4.0);
        }
    }
}
