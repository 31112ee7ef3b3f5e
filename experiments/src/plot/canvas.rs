//! The shared figure engine. Every plot kind converts itself into a [`Canvas`] (axes plus
//! data-space items plus legend entries); this module lays it out, maps it to pixels, clips,
//! decimates, places the legend and writes the SVG.

use super::geom::{
    Rect, clip_polygon, clip_polyline, decimate_markers, decimate_polyline, point_in_polygon, segment_hits,
};
use super::scale::{Axis, Extent, ScaleKind, Tick, auto_ticks, resolve_range};
use super::svg::{Anchor, Color, Fill, LineStyle, Stroke, SvgWriter, TextSpec, fit_text, text_width_px};
use super::{PlotError, Rendered};

pub(crate) const TITLE_PX: f64 = 16.0;
pub(crate) const LABEL_PX: f64 = 14.0;
pub(crate) const TICK_PX: f64 = 12.0;
pub(crate) const LEGEND_PX: f64 = 12.0;
pub(crate) const NOTE_PX: f64 = 11.0;
const MARGIN: f64 = 12.0;
const TICK_LEN: f64 = 5.0;
const LEGEND_ROW: f64 = 18.0;
const LEGEND_PAD: f64 = 6.0;
const LEGEND_SWATCH: f64 = 28.0;
const LEGEND_GAP: f64 = 6.0;
/// The legend never takes more than this fraction of the figure width; longer labels are
/// shortened with an ellipsis (the full text stays in a tooltip).
const LEGEND_MAX_WIDTH_FRAC: f64 = 0.3;

const INK: Color = Color(0x22, 0x22, 0x22);
const GRID: Color = Color(0xe3, 0xe3, 0xe3);
const MUTED: Color = Color(0x66, 0x66, 0x66);

/// Colour cycle (Tableau 10, matplotlib's default): distinguishable, print-safe and familiar
/// to readers of scientific figures. Item `k` with a new label gets entry `k mod 10`.
pub(crate) const PALETTE: [Color; 10] = [
    Color(0x1f, 0x77, 0xb4),
    Color(0xff, 0x7f, 0x0e),
    Color(0x2c, 0xa0, 0x2c),
    Color(0xd6, 0x27, 0x28),
    Color(0x94, 0x67, 0xbd),
    Color(0x8c, 0x56, 0x4b),
    Color(0xe3, 0x77, 0xc2),
    Color(0x7f, 0x7f, 0x7f),
    Color(0xbc, 0xbd, 0x22),
    Color(0x17, 0xbe, 0xcf),
];

/// Smallest and largest accepted figure size in pixels. Below the minimum the axes, ticks
/// and title no longer fit; above the maximum a figure is almost certainly a unit mistake.
pub(crate) const MIN_SIZE_PX: (u32, u32) = (200, 150);
pub(crate) const MAX_SIZE_PX: u32 = 20_000;

/// Marker shape for point sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Marker {
    /// Hollow circle ("empty circles", thesis Fig. 4.11).
    Circle,
    /// Filled disc.
    #[default]
    FilledCircle,
    /// Hollow square.
    Square,
    /// Hollow upward triangle.
    Triangle,
    /// Diagonal cross.
    Cross,
    /// Upright plus sign.
    Plus,
}

/// Configuration of one axis.
#[derive(Debug, Clone)]
pub(crate) struct AxisConf {
    pub label: String,
    pub kind: ScaleKind,
    /// Explicit range in data space, already validated.
    pub range: Option<(f64, f64)>,
    /// Padding added on both sides of the data extent, as a fraction of the span.
    pub pad_frac: f64,
    /// Categorical ticks (position in data space, label) instead of automatic ones.
    pub fixed_ticks: Option<Vec<(f64, String)>>,
}

impl AxisConf {
    pub fn linear(label: &str, range: Option<(f64, f64)>, pad_frac: f64) -> Self {
        Self { label: label.to_string(), kind: ScaleKind::Linear, range, pad_frac, fixed_ticks: None }
    }
}

/// Data-space geometry.
#[derive(Debug, Clone)]
pub(crate) enum Geom {
    /// Polyline; a point with a non-finite coordinate breaks it.
    Line(Vec<(f64, f64)>),
    /// Filled polygon.
    Area(Vec<(f64, f64)>),
    /// Markers at points.
    Markers(Vec<(f64, f64)>),
    /// Horizontal line across the plot at y.
    HLine(f64),
    /// Vertical line across the plot at x.
    VLine(f64),
}

/// One drawable item.
#[derive(Debug, Clone)]
pub(crate) struct Item {
    /// Used in notes ("series 'EKF' decimated ...").
    pub name: String,
    pub geom: Geom,
    pub stroke: Option<Stroke>,
    pub fill: Option<Fill>,
    /// Marker shape, colour and radius in pixels (for [`Geom::Markers`]).
    pub marker: Option<(Marker, Color, f64)>,
}

/// What a legend row shows next to its label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Swatch {
    Line(Stroke),
    Marker(Marker, Color, f64),
    Patch(Fill, Option<Stroke>),
}

/// One legend row.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LegendEntry {
    pub label: String,
    pub swatches: Vec<Swatch>,
}

/// Assigns colours by label and collects legend entries. Items sharing a label share a
/// colour and one legend row (whose swatches combine, e.g. marker + ellipse outline), so a
/// figure can pair an error cloud with its covariance ellipse simply by naming both alike.
#[derive(Debug, Default)]
pub(crate) struct Styler {
    colors: Vec<(String, Color)>,
    next: usize,
    pub legend: Vec<LegendEntry>,
}

impl Styler {
    /// Colour for `label`; an empty label always takes a fresh colour.
    pub fn color(&mut self, label: &str) -> Color {
        if !label.is_empty()
            && let Some((_, c)) = self.colors.iter().find(|(l, _)| l == label)
        {
            return *c;
        }
        let c = PALETTE[self.next % PALETTE.len()];
        self.next += 1;
        if !label.is_empty() {
            self.colors.push((label.to_string(), c));
        }
        c
    }

    /// Add `swatch` to the legend row of `label` (no row for an empty label).
    pub fn legend(&mut self, label: &str, swatch: Swatch) {
        if label.is_empty() {
            return;
        }
        match self.legend.iter_mut().find(|e| e.label == label) {
            Some(e) => {
                if !e.swatches.contains(&swatch) {
                    e.swatches.push(swatch);
                }
            }
            None => self.legend.push(LegendEntry { label: label.to_string(), swatches: vec![swatch] }),
        }
    }
}

/// A figure before layout.
#[derive(Debug, Clone)]
pub(crate) struct Canvas {
    pub size: (u32, u32),
    pub title: String,
    pub x: AxisConf,
    pub y: AxisConf,
    /// One data unit spans the same number of pixels on both axes (maps).
    pub equal_aspect: bool,
    /// With `equal_aspect`: reduce the figure height when the data leave vertical space
    /// unused (a wide world), instead of padding it with white space.
    pub fit_height: bool,
    pub items: Vec<Item>,
    pub legend: Vec<LegendEntry>,
    /// Data values the converter dropped because they were NaN or infinite.
    pub skipped_non_finite: usize,
    /// Further visible notes (e.g. an empty box-plot group).
    pub messages: Vec<String>,
}

/// Validate a figure size.
pub(crate) fn check_size(size: (u32, u32)) -> Result<(), PlotError> {
    let ok = |v: u32, min: u32| (min..=MAX_SIZE_PX).contains(&v);
    if ok(size.0, MIN_SIZE_PX.0) && ok(size.1, MIN_SIZE_PX.1) {
        Ok(())
    } else {
        Err(PlotError::InvalidSize {
            width: size.0,
            height: size.1,
            min_width: MIN_SIZE_PX.0,
            min_height: MIN_SIZE_PX.1,
            max: MAX_SIZE_PX,
        })
    }
}

/// Validate an explicit axis range.
pub(crate) fn check_range(
    field: &'static str,
    range: Option<(f64, f64)>,
    log: bool,
) -> Result<Option<(f64, f64)>, PlotError> {
    let Some((lo, hi)) = range else {
        return Ok(None);
    };
    let reason = if !(lo.is_finite() && hi.is_finite()) {
        Some("both ends must be finite")
    } else if lo >= hi {
        Some("the lower end must be smaller than the upper end")
    } else if log && lo <= 0.0 {
        Some("a logarithmic axis needs a positive lower end")
    } else {
        None
    };
    match reason {
        Some(reason) => Err(PlotError::InvalidRange { field, lo, hi, reason }),
        None => Ok(Some((lo, hi))),
    }
}

/// Resolved placement of everything.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    pub plot: Rect,
    pub xa: Axis,
    pub ya: Axis,
    pub xticks: Vec<Tick>,
    pub yticks: Vec<Tick>,
    /// Categorical x labels are drawn rotated by 45 degrees because they would overlap.
    pub x_rotated: bool,
    /// Maximum width of one x tick label (they are shortened to this).
    pub x_label_max_px: f64,
    pub legend: Option<(Rect, LegendDims)>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LegendDims {
    pub w: f64,
    pub h: f64,
    /// Rows shown; when fewer than the entries, the last row says how many were left out.
    pub rows: usize,
    pub text_max_px: f64,
}

fn measure_legend(entries: &[LegendEntry], max_w: f64, max_h: f64) -> LegendDims {
    let text_max_px = (max_w - 2.0 * LEGEND_PAD - LEGEND_SWATCH - LEGEND_GAP).max(30.0);
    let widest = entries.iter().map(|e| text_width_px(&e.label, LEGEND_PX, false).min(text_max_px)).fold(0.0, f64::max);
    let fit_rows = (((max_h - 2.0 * LEGEND_PAD) / LEGEND_ROW).floor() as usize).max(1);
    let rows = entries.len().min(fit_rows);
    LegendDims {
        w: 2.0 * LEGEND_PAD + LEGEND_SWATCH + LEGEND_GAP + widest,
        h: 2.0 * LEGEND_PAD + rows as f64 * LEGEND_ROW,
        rows,
        text_max_px,
    }
}

/// Data extents in axis space. When an explicit x range is given, the y extent only
/// considers points inside it, so zooming in on x rescales y to what is visible.
fn extents(c: &Canvas) -> (Extent, Extent) {
    let mut ex = Extent::default();
    let mut ey = Extent::default();
    let x_ok = |x: f64| c.x.range.is_none_or(|(lo, hi)| x >= lo && x <= hi);
    for item in &c.items {
        match &item.geom {
            Geom::Line(pts) | Geom::Markers(pts) => {
                for p in pts {
                    if let (Some(ax), Some(ay)) = (c.x.kind.to_axis(p.0), c.y.kind.to_axis(p.1)) {
                        ex.add(ax);
                        if x_ok(p.0) {
                            ey.add(ay);
                        }
                    }
                }
            }
            Geom::Area(pts) => {
                for p in pts {
                    if let Some(ax) = c.x.kind.to_axis(p.0) {
                        ex.add(ax);
                    }
                    if let Some(ay) = c.y.kind.to_axis(p.1)
                        && x_ok(p.0)
                    {
                        ey.add(ay);
                    }
                }
            }
            Geom::HLine(y) => {
                if let Some(ay) = c.y.kind.to_axis(*y) {
                    ey.add(ay);
                }
            }
            Geom::VLine(x) => {
                if let Some(ax) = c.x.kind.to_axis(*x) {
                    ex.add(ax);
                }
            }
        }
    }
    (ex, ey)
}

fn ticks_for(conf: &AxisConf, axis: &Axis, horizontal: bool) -> Vec<Tick> {
    match &conf.fixed_ticks {
        None => auto_ticks(axis, horizontal, TICK_PX),
        Some(fixed) => {
            let mut ticks: Vec<Tick> = fixed
                .iter()
                .filter_map(|(v, l)| conf.kind.to_axis(*v).map(|a| Tick { pos: a, label: l.clone() }))
                .filter(|t| t.pos >= axis.lo && t.pos <= axis.hi)
                .collect();
            // Too many categories for their labels even when rotated: label every k-th.
            if ticks.len() > 1 {
                let spacing = (axis.px_of_axis(ticks[1].pos) - axis.px_of_axis(ticks[0].pos)).abs();
                let stride = (1.4 * TICK_PX / spacing.max(1e-9)).ceil().max(1.0) as usize;
                if stride > 1 {
                    ticks = ticks.into_iter().step_by(stride).collect();
                }
            }
            ticks
        }
    }
}

fn has_visible_notes(c: &Canvas) -> bool {
    // Non-positive values on a log axis are only known after projection; reserve the note
    // line whenever a log axis is used so the layout does not depend on it.
    c.skipped_non_finite > 0 || !c.messages.is_empty() || c.x.kind == ScaleKind::Log10 || c.y.kind == ScaleKind::Log10
}

fn compute_layout(c: &Canvas, ex: Extent, ey: Extent, reserve_right: f64) -> Layout {
    let (w, h) = (f64::from(c.size.0), f64::from(c.size.1));
    let top = MARGIN + if c.title.is_empty() { 0.0 } else { TITLE_PX + 10.0 } + 0.5 * TICK_PX;
    let note_h = if has_visible_notes(c) { NOTE_PX + 6.0 } else { 0.0 };
    let xlab_h = if c.x.label.is_empty() { 0.0 } else { LABEL_PX + 8.0 };
    let ylab_w = if c.y.label.is_empty() { 0.0 } else { LABEL_PX + 10.0 };
    let base_bottom = MARGIN + note_h + xlab_h + TICK_LEN + 4.0;
    let base_right = MARGIN + reserve_right;
    let mut left = MARGIN + ylab_w + 20.0;
    let mut bottom = base_bottom + TICK_PX;
    let mut right = base_right;
    let mut last = None;
    // Margins only grow, so this converges; five rounds are plenty because tick labels
    // change width only when the step changes.
    for _ in 0..6 {
        let plot = Rect { x0: left, y0: top, x1: (w - right).max(left + 40.0), y1: (h - bottom).max(top + 40.0) };
        let (mut xlo, mut xhi) = resolve_range(c.x.kind, ex, c.x.range, c.x.pad_frac);
        let (mut ylo, mut yhi) = resolve_range(c.y.kind, ey, c.y.range, c.y.pad_frac);
        if c.equal_aspect {
            let sx = plot.w() / (xhi - xlo);
            let sy = plot.h() / (yhi - ylo);
            if sx.is_finite() && sy.is_finite() && sx > 0.0 && sy > 0.0 {
                if sx > sy {
                    let half = 0.5 * plot.w() / sy;
                    let mid = 0.5 * (xlo + xhi);
                    (xlo, xhi) = (mid - half, mid + half);
                } else {
                    let half = 0.5 * plot.h() / sx;
                    let mid = 0.5 * (ylo + yhi);
                    (ylo, yhi) = (mid - half, mid + half);
                }
            }
        }
        let xa = Axis { kind: c.x.kind, lo: xlo, hi: xhi, px_lo: plot.x0, px_hi: plot.x1 };
        let ya = Axis { kind: c.y.kind, lo: ylo, hi: yhi, px_lo: plot.y1, px_hi: plot.y0 };
        let xticks = ticks_for(&c.x, &xa, true);
        let yticks = ticks_for(&c.y, &ya, false);

        let y_label_w = yticks.iter().map(|t| text_width_px(&t.label, TICK_PX, false)).fold(0.0, f64::max);
        let need_left = MARGIN + ylab_w + y_label_w + TICK_LEN + 5.0;

        // Categorical labels: rotate when neighbours would collide.
        let x_rot_max = (0.4 * h / std::f64::consts::SQRT_2).min(180.0);
        let (x_rotated, x_label_max_px) = if c.x.fixed_ticks.is_some() {
            let widths: Vec<f64> = xticks.iter().map(|t| text_width_px(&t.label, TICK_PX, false)).collect();
            let collide = xticks.windows(2).zip(widths.windows(2)).any(|(t, wd)| {
                let d = (xa.px_of_axis(t[1].pos) - xa.px_of_axis(t[0].pos)).abs();
                d < 0.5 * (wd[0] + wd[1]) + 0.6 * TICK_PX
            });
            if collide { (true, x_rot_max) } else { (false, plot.w()) }
        } else {
            (false, plot.w())
        };
        let x_tick_h = if x_rotated {
            let widest =
                xticks.iter().map(|t| text_width_px(&t.label, TICK_PX, false).min(x_label_max_px)).fold(0.0, f64::max);
            (widest + TICK_PX) / std::f64::consts::SQRT_2 + 2.0
        } else {
            TICK_PX
        };
        let need_bottom = base_bottom + x_tick_h;
        // Rotated labels hang down-left from their tick: keep the first one on the page.
        let need_left = match (x_rotated, xticks.first()) {
            (true, Some(t)) => {
                let w = text_width_px(&t.label, TICK_PX, false).min(x_label_max_px);
                let leftmost = xa.px_of_axis(t.pos) + 0.35 * TICK_PX - (w + TICK_PX) / std::f64::consts::SQRT_2;
                need_left.max(left + 0.5 * MARGIN - leftmost)
            }
            _ => need_left,
        };
        // The last x label is centred on its tick and may stick out to the right.
        let need_right = match (x_rotated, xticks.last()) {
            (false, Some(t)) => {
                let over = xa.px_of_axis(t.pos) + 0.5 * text_width_px(&t.label, TICK_PX, false) - plot.x1;
                base_right.max(MARGIN + over.max(0.0))
            }
            _ => base_right,
        };
        let layout = Layout { plot, xa, ya, xticks, yticks, x_rotated, x_label_max_px, legend: None };
        let done = need_left <= left + 1e-6 && need_bottom <= bottom + 1e-6 && need_right <= right + 1e-6;
        last = Some(layout);
        if done {
            break;
        }
        left = left.max(need_left).min(0.45 * w);
        bottom = bottom.max(need_bottom).min(0.5 * h);
        right = right.max(need_right).min(0.45 * w);
    }
    // Unwrap: the loop body runs at least once.
    last.expect("layout loop runs at least once")
}

/// Pixel-space geometry of one item.
#[derive(Debug, Clone)]
pub(crate) enum PGeom {
    /// Visible polyline pieces; one-point pieces are isolated vertices.
    Lines(Vec<Vec<(f64, f64)>>),
    Area(Vec<(f64, f64)>),
    Markers(Vec<(f64, f64)>),
}

#[derive(Debug, Clone, Default)]
pub(crate) struct Projected {
    pub items: Vec<(usize, PGeom)>,
    /// Finite values that a log axis cannot show (<= 0).
    pub hidden_non_positive: usize,
    pub decimated: Vec<String>,
}

fn project(c: &Canvas, l: &Layout) -> Projected {
    let mut out = Projected::default();
    let map = |p: &(f64, f64)| -> Option<(f64, f64)> { Some((l.xa.px(p.0)?, l.ya.px(p.1)?)) };
    let finite = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
    for (i, item) in c.items.iter().enumerate() {
        match &item.geom {
            Geom::Line(pts) => {
                let mut pieces = Vec::new();
                let mut run: Vec<(f64, f64)> = Vec::new();
                let mut flush = |run: &mut Vec<(f64, f64)>, out: &mut Projected| {
                    if run.is_empty() {
                        return;
                    }
                    let n = run.len();
                    let d = decimate_polyline(run);
                    if d.len() < n {
                        out.decimated.push(format!(
                            "'{}': polyline of {n} points drawn with {} (shape-preserving decimation)",
                            item.name,
                            d.len()
                        ));
                    }
                    pieces.extend(clip_polyline(&d, &l.plot));
                    run.clear();
                };
                for p in pts {
                    match map(p) {
                        Some(q) => run.push(q),
                        None => {
                            if finite(p) {
                                out.hidden_non_positive += 1;
                            }
                            flush(&mut run, &mut out);
                        }
                    }
                }
                flush(&mut run, &mut out);
                out.items.push((i, PGeom::Lines(pieces)));
            }
            Geom::Area(pts) => {
                let poly: Vec<(f64, f64)> =
                    pts.iter().filter_map(|p| Some((l.xa.px_or_below(p.0)?, l.ya.px_or_below(p.1)?))).collect();
                let clipped = clip_polygon(&poly, &l.plot);
                if clipped.len() >= 3 {
                    out.items.push((i, PGeom::Area(clipped)));
                }
            }
            Geom::Markers(pts) => {
                let inside = l.plot.inflate(0.5);
                let mut mapped = Vec::with_capacity(pts.len());
                for p in pts {
                    match map(p) {
                        Some(q) if inside.contains(q) => mapped.push(q),
                        Some(_) => {}
                        None => {
                            if finite(p) {
                                out.hidden_non_positive += 1;
                            }
                        }
                    }
                }
                let n = mapped.len();
                let d = decimate_markers(&mapped);
                if d.len() < n {
                    out.decimated.push(format!("'{}': {n} markers drawn as {} (one per pixel)", item.name, d.len()));
                }
                out.items.push((i, PGeom::Markers(d)));
            }
            Geom::HLine(y) => match l.ya.px(*y) {
                Some(py) if py >= l.plot.y0 - 1e-6 && py <= l.plot.y1 + 1e-6 => {
                    out.items.push((i, PGeom::Lines(vec![vec![(l.plot.x0, py), (l.plot.x1, py)]])))
                }
                Some(_) => {}
                None => {
                    if y.is_finite() {
                        out.hidden_non_positive += 1;
                    }
                }
            },
            Geom::VLine(x) => match l.xa.px(*x) {
                Some(px) if px >= l.plot.x0 - 1e-6 && px <= l.plot.x1 + 1e-6 => {
                    out.items.push((i, PGeom::Lines(vec![vec![(px, l.plot.y0), (px, l.plot.y1)]])))
                }
                Some(_) => {}
                None => {
                    if x.is_finite() {
                        out.hidden_non_positive += 1;
                    }
                }
            },
        }
    }
    out
}

/// Does any drawn geometry touch `r`?
fn overlaps(c: &Canvas, proj: &Projected, r: &Rect) -> bool {
    proj.items.iter().any(|(i, g)| match g {
        PGeom::Lines(pieces) => pieces
            .iter()
            .any(|p| if p.len() == 1 { r.contains(p[0]) } else { p.windows(2).any(|w| segment_hits(w[0], w[1], r)) }),
        PGeom::Area(poly) => {
            poly.iter().any(|p| r.contains(*p))
                || poly.iter().zip(poly.iter().cycle().skip(1)).any(|(a, b)| segment_hits(*a, *b, r))
                || point_in_polygon((0.5 * (r.x0 + r.x1), 0.5 * (r.y0 + r.y1)), poly)
        }
        PGeom::Markers(pts) => {
            let rad = c.items[*i].marker.map_or(3.0, |m| m.2);
            let rr = r.inflate(rad);
            pts.iter().any(|p| rr.contains(*p))
        }
    })
}

/// Try the four corners of the plot (upper right first, as readers expect) for a legend
/// box that covers no data.
fn inside_legend_spot(c: &Canvas, proj: &Projected, l: &Layout, d: &LegendDims) -> Option<Rect> {
    if d.w > 0.5 * l.plot.w() || d.h > 0.6 * l.plot.h() {
        return None;
    }
    let inset = 8.0;
    let (x_left, x_right) = (l.plot.x0 + inset, l.plot.x1 - inset - d.w);
    let (y_top, y_bottom) = (l.plot.y0 + inset, l.plot.y1 - inset - d.h);
    [(x_right, y_top), (x_left, y_top), (x_right, y_bottom), (x_left, y_bottom)]
        .into_iter()
        .map(|(x, y)| Rect { x0: x, y0: y, x1: x + d.w, y1: y + d.h })
        .find(|r| !overlaps(c, proj, &r.inflate(3.0)))
}

/// Lay out and project a canvas: first without a legend column; the legend goes into a
/// free corner of the plot if one exists, else into a column on the right (layout redone).
pub(crate) fn arrange(c: &Canvas) -> (Layout, Projected) {
    let (ex, ey) = extents(c);
    let (w, h) = (f64::from(c.size.0), f64::from(c.size.1));
    let mut layout = compute_layout(c, ex, ey, 0.0);
    let mut proj = project(c, &layout);
    if c.legend.is_empty() {
        return (layout, proj);
    }
    let max_w = LEGEND_MAX_WIDTH_FRAC * w;
    let inside = measure_legend(&c.legend, max_w, layout.plot.h());
    let spot = if inside.rows == c.legend.len() { inside_legend_spot(c, &proj, &layout, &inside) } else { None };
    match spot {
        Some(r) => layout.legend = Some((r, inside)),
        None => {
            // Outside, to the right of the plot: never covers data.
            let gap = 10.0;
            let probe = measure_legend(&c.legend, max_w, h);
            layout = compute_layout(c, ex, ey, probe.w + gap);
            let dims = measure_legend(&c.legend, max_w, layout.plot.h());
            let r = Rect {
                x0: layout.plot.x1 + gap,
                y0: layout.plot.y0,
                x1: layout.plot.x1 + gap + dims.w,
                y1: layout.plot.y0 + dims.h,
            };
            layout.legend = Some((r, dims));
            proj = project(c, &layout);
        }
    }
    (layout, proj)
}

/// The smaller figure height at which an equal-aspect plot still shows its whole data
/// range (and the legend), if that saves at least a pixel.
fn fitted_height(c: &Canvas, l: &Layout) -> Option<u32> {
    if !(c.equal_aspect && c.fit_height) {
        return None;
    }
    let (_, ey) = extents(c);
    let (ylo, yhi) = resolve_range(c.y.kind, ey, c.y.range, c.y.pad_frac);
    let px_per_unit = (l.xa.px_hi - l.xa.px_lo) / (l.xa.hi - l.xa.lo);
    let legend_h = l.legend.as_ref().map_or(0.0, |(_, d)| d.h);
    let needed = ((yhi - ylo) * px_per_unit).max(legend_h).max(40.0);
    let spare = l.plot.h() - needed;
    if !(spare.is_finite() && spare >= 1.0) {
        return None;
    }
    let h = (f64::from(c.size.1) - spare).ceil().max(f64::from(MIN_SIZE_PX.1));
    (h < f64::from(c.size.1)).then_some(h as u32)
}

/// Lay out, project and draw a canvas.
pub(crate) fn render(c: &Canvas) -> Rendered {
    let (layout, proj) = arrange(c);
    if let Some(h) = fitted_height(c, &layout) {
        let mut fitted = c.clone();
        fitted.size.1 = h;
        fitted.fit_height = false;
        let (layout, proj) = arrange(&fitted);
        return draw(&fitted, &layout, &proj);
    }
    draw(c, &layout, &proj)
}

/// 64-bit FNV-1a, used to derive a clip-path id from the figure content: stable across
/// runs and platforms, and distinct between figures inlined into one HTML page.
fn fnv1a(bytes: &[u8]) -> u64 {
    crate::checkpoint::fnv1a64(crate::checkpoint::FNV_START, bytes)
}

fn draw_marker(svg: &mut SvgWriter, p: (f64, f64), m: Marker, color: Color, r: f64) {
    let outline = Some(Stroke { color, width: 1.3, style: LineStyle::Solid });
    match m {
        Marker::Circle => svg.circle(p, r, None, outline),
        Marker::FilledCircle => svg.circle(p, r, Some(Fill { color, opacity: 1.0 }), None),
        Marker::Square => {
            let s = 0.9 * r;
            svg.rect(p.0 - s, p.1 - s, 2.0 * s, 2.0 * s, None, outline);
        }
        Marker::Triangle => {
            svg.polygon(&[(p.0, p.1 - 1.15 * r), (p.0 + r, p.1 + 0.6 * r), (p.0 - r, p.1 + 0.6 * r)], None, outline)
        }
        Marker::Cross | Marker::Plus => {
            let Some(s) = outline else { return };
            let k = if m == Marker::Cross { 0.8 * r } else { r };
            let (a, b) = if m == Marker::Cross {
                ([(-k, -k), (k, k)], [(-k, k), (k, -k)])
            } else {
                ([(-k, 0.0), (k, 0.0)], [(0.0, -k), (0.0, k)])
            };
            for seg in [a, b] {
                svg.line((p.0 + seg[0].0, p.1 + seg[0].1), (p.0 + seg[1].0, p.1 + seg[1].1), s);
            }
        }
    }
}

fn text<'a>(x: f64, y: f64, s: &'a str, font_px: f64, anchor: Anchor) -> TextSpec<'a> {
    TextSpec { x, y, text: s, font_px, anchor, bold: false, rotate_deg: 0.0, color: INK, tooltip: None }
}

fn draw(c: &Canvas, l: &Layout, proj: &Projected) -> Rendered {
    let (w, h) = (f64::from(c.size.0), f64::from(c.size.1));
    let mut svg = SvgWriter::new(c.size.0, c.size.1, &c.title);
    let p = l.plot;

    // Grid first so data draws over it.
    let grid = Stroke { color: GRID, width: 1.0, style: LineStyle::Solid };
    for t in &l.xticks {
        let x = l.xa.px_of_axis(t.pos);
        svg.line((x, p.y0), (x, p.y1), grid);
    }
    for t in &l.yticks {
        let y = l.ya.px_of_axis(t.pos);
        svg.line((p.x0, y), (p.x1, y), grid);
    }

    // Data, clipped to the plot area (geometry is clipped already; the clip path trims
    // stroke widths and markers that straddle the frame).
    let mut data = SvgWriter::fragment();
    for (i, g) in &proj.items {
        let item = &c.items[*i];
        match g {
            PGeom::Lines(pieces) => {
                if let Some(s) = item.stroke {
                    for piece in pieces {
                        let degenerate =
                            piece.iter().all(|q| (q.0 - piece[0].0).abs() < 0.01 && (q.1 - piece[0].1).abs() < 0.01);
                        if degenerate {
                            // A lone vertex or zero-length line would be invisible; show a dot.
                            data.circle(
                                piece[0],
                                (1.2 * s.width).max(2.0),
                                Some(Fill { color: s.color, opacity: 1.0 }),
                                None,
                            );
                        } else {
                            data.polyline(piece, s);
                        }
                    }
                }
            }
            PGeom::Area(poly) => data.polygon(poly, item.fill, item.stroke),
            PGeom::Markers(pts) => {
                if let Some((m, color, r)) = item.marker {
                    for q in pts {
                        draw_marker(&mut data, *q, m, color, r);
                    }
                }
            }
        }
    }
    let data = data.into_inner();
    let clip_id = format!("plot-clip-{:016x}", fnv1a(data.as_bytes()));
    svg.raw(&format!(
        "<defs><clipPath id=\"{clip_id}\"><rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\"/></clipPath></defs>\n<g clip-path=\"url(#{clip_id})\">\n",
        super::svg::num(p.x0),
        super::svg::num(p.y0),
        super::svg::num(p.w()),
        super::svg::num(p.h())
    ));
    svg.raw(&data);
    svg.raw("</g>\n");

    // Frame, ticks and tick labels.
    svg.rect(p.x0, p.y0, p.w(), p.h(), None, Some(Stroke { color: INK, width: 1.0, style: LineStyle::Solid }));
    let tick_stroke = Stroke { color: INK, width: 1.0, style: LineStyle::Solid };
    for t in &l.xticks {
        let x = l.xa.px_of_axis(t.pos);
        svg.line((x, p.y1), (x, p.y1 + TICK_LEN), tick_stroke);
        let label = fit_text(&t.label, TICK_PX, false, l.x_label_max_px);
        let tip = (label != t.label).then_some(t.label.as_str());
        if l.x_rotated {
            svg.text(&TextSpec {
                rotate_deg: -45.0,
                tooltip: tip,
                ..text(x + 0.35 * TICK_PX, p.y1 + TICK_LEN + 0.5 * TICK_PX, &label, TICK_PX, Anchor::End)
            });
        } else {
            svg.text(&TextSpec {
                tooltip: tip,
                ..text(x, p.y1 + TICK_LEN + 3.0 + 0.8 * TICK_PX, &label, TICK_PX, Anchor::Middle)
            });
        }
    }
    for t in &l.yticks {
        let y = l.ya.px_of_axis(t.pos);
        svg.line((p.x0 - TICK_LEN, y), (p.x0, y), tick_stroke);
        svg.text(&text(p.x0 - TICK_LEN - 3.0, y + 0.36 * TICK_PX, &t.label, TICK_PX, Anchor::End));
    }

    // Axis labels and title.
    let x_tick_h = if l.x_rotated {
        let widest =
            l.xticks.iter().map(|t| text_width_px(&t.label, TICK_PX, false).min(l.x_label_max_px)).fold(0.0, f64::max);
        (widest + TICK_PX) / std::f64::consts::SQRT_2 + 2.0
    } else {
        TICK_PX
    };
    if !c.x.label.is_empty() {
        let label = fit_text(&c.x.label, LABEL_PX, false, p.w());
        svg.text(&text(
            0.5 * (p.x0 + p.x1),
            p.y1 + TICK_LEN + 4.0 + x_tick_h + 4.0 + 0.8 * LABEL_PX,
            &label,
            LABEL_PX,
            Anchor::Middle,
        ));
    }
    if !c.y.label.is_empty() {
        let label = fit_text(&c.y.label, LABEL_PX, false, p.h());
        svg.text(&TextSpec {
            rotate_deg: -90.0,
            ..text(MARGIN + 0.8 * LABEL_PX, 0.5 * (p.y0 + p.y1), &label, LABEL_PX, Anchor::Middle)
        });
    }
    if !c.title.is_empty() {
        let label = fit_text(&c.title, TITLE_PX, true, w - 2.0 * MARGIN);
        svg.text(&TextSpec { bold: true, ..text(0.5 * w, MARGIN + 0.85 * TITLE_PX, &label, TITLE_PX, Anchor::Middle) });
    }

    // Legend.
    if let Some((r, d)) = &l.legend {
        draw_legend(&mut svg, &c.legend, r, d);
    }

    // Empty figure: say so instead of leaving a blank frame.
    let (ex, ey) = extents(c);
    if ex.min_max.is_none() && ey.min_max.is_none() {
        svg.text(&TextSpec {
            color: MUTED,
            ..text(0.5 * (p.x0 + p.x1), 0.5 * (p.y0 + p.y1), "no data", LABEL_PX, Anchor::Middle)
        });
    }

    // Notes about data that could not be drawn: visible, because a figure that silently
    // drops a diverged run misleads its reader.
    let mut visible = Vec::new();
    if c.skipped_non_finite > 0 {
        visible.push(format!(
            "{} non-finite value{} (NaN/inf) not drawn",
            c.skipped_non_finite,
            if c.skipped_non_finite == 1 { "" } else { "s" }
        ));
    }
    if proj.hidden_non_positive > 0 {
        visible.push(format!(
            "{} non-positive value{} not shown on the log axis",
            proj.hidden_non_positive,
            if proj.hidden_non_positive == 1 { "" } else { "s" }
        ));
    }
    visible.extend(c.messages.iter().cloned());
    if !visible.is_empty() {
        let line = format!("note: {}", visible.join("; "));
        let shown = fit_text(&line, NOTE_PX, false, w - 2.0 * MARGIN);
        let tip = (shown != line).then_some(line.as_str());
        svg.text(&TextSpec {
            color: MUTED,
            tooltip: tip,
            ..text(MARGIN, h - 0.6 * MARGIN, &shown, NOTE_PX, Anchor::Start)
        });
    }
    for n in &proj.decimated {
        svg.comment(n);
    }
    let mut notes = visible;
    notes.extend(proj.decimated.iter().cloned());
    Rendered { svg: svg.finish(), notes }
}

fn draw_legend(svg: &mut SvgWriter, entries: &[LegendEntry], r: &Rect, d: &LegendDims) {
    svg.rect(
        r.x0,
        r.y0,
        r.w(),
        r.h(),
        Some(Fill { color: Color(0xff, 0xff, 0xff), opacity: 0.9 }),
        Some(Stroke { color: Color(0xbb, 0xbb, 0xbb), width: 0.8, style: LineStyle::Solid }),
    );
    let truncated = d.rows < entries.len();
    let shown = if truncated { d.rows - 1 } else { d.rows };
    let sx0 = r.x0 + LEGEND_PAD;
    let sx1 = sx0 + LEGEND_SWATCH;
    let tx = sx1 + LEGEND_GAP;
    for (k, e) in entries.iter().take(shown).enumerate() {
        let cy = r.y0 + LEGEND_PAD + LEGEND_ROW * (k as f64 + 0.5);
        // Patches under lines under markers, whatever order the items were added in.
        for pass in 0..3 {
            for s in &e.swatches {
                match (pass, s) {
                    (0, Swatch::Patch(fill, stroke)) => {
                        svg.rect(sx0 + 2.0, cy - 5.0, LEGEND_SWATCH - 4.0, 10.0, Some(*fill), *stroke)
                    }
                    (1, Swatch::Line(st)) => svg.line((sx0, cy), (sx1, cy), Stroke { width: st.width.min(3.0), ..*st }),
                    (2, Swatch::Marker(m, color, rad)) => {
                        draw_marker(svg, (0.5 * (sx0 + sx1), cy), *m, *color, rad.min(5.0));
                    }
                    _ => {}
                }
            }
        }
        let label = fit_text(&e.label, LEGEND_PX, false, d.text_max_px);
        let tip = (label != e.label).then_some(e.label.as_str());
        svg.text(&TextSpec { tooltip: tip, ..text(tx, cy + 0.36 * LEGEND_PX, &label, LEGEND_PX, Anchor::Start) });
    }
    if truncated {
        let cy = r.y0 + LEGEND_PAD + LEGEND_ROW * (shown as f64 + 0.5);
        let more = fit_text(&format!("+{} more", entries.len() - shown), LEGEND_PX, false, d.text_max_px);
        svg.text(&TextSpec { color: MUTED, ..text(tx, cy + 0.36 * LEGEND_PX, &more, LEGEND_PX, Anchor::Start) });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn canvas(items: Vec<Item>) -> Canvas {
        let stroke = Stroke { color: PALETTE[0], width: 1.5, style: LineStyle::Solid };
        let mut styler = Styler::default();
        styler.legend("a", Swatch::Line(stroke));
        Canvas {
            size: (800, 500),
            title: "t".into(),
            x: AxisConf::linear("x", None, 0.0),
            y: AxisConf::linear("y", None, 0.0),
            equal_aspect: false,
            fit_height: false,
            items: items
                .into_iter()
                .map(|mut i| {
                    i.stroke = Some(stroke);
                    i
                })
                .collect(),
            legend: styler.legend,
            skipped_non_finite: 0,
            messages: Vec::new(),
        }
    }

    fn line(pts: Vec<(f64, f64)>) -> Item {
        Item { name: "a".into(), geom: Geom::Line(pts), stroke: None, fill: None, marker: None }
    }

    #[test]
    fn legend_goes_into_a_free_corner() {
        // A rising diagonal leaves the upper-left corner free (upper right is taken).
        let (l, proj) = arrange(&canvas(vec![line(vec![(0.0, 0.0), (1.0, 1.0)])]));
        let (r, _) = l.legend.expect("legend placed");
        assert!(l.plot.contains((r.x0, r.y0)) && l.plot.contains((r.x1, r.y1)));
        assert!(r.x0 < 0.5 * (l.plot.x0 + l.plot.x1), "expected the left side: {r:?}");
        let c = canvas(vec![line(vec![(0.0, 0.0), (1.0, 1.0)])]);
        assert!(!overlaps(&c, &proj, &r));
    }

    #[test]
    fn legend_moves_outside_when_every_corner_is_covered() {
        // Lines 5 % inside the top and bottom edges cross every corner box.
        let items = vec![line(vec![(0.0, 0.05), (1.0, 0.05)]), line(vec![(0.0, 0.95), (1.0, 0.95)])];
        let mut c = canvas(items);
        c.y.range = Some((0.0, 1.0));
        let (l, _) = arrange(&c);
        let (r, _) = l.legend.expect("legend placed");
        assert!(r.x0 > l.plot.x1, "legend {r:?} should be right of the plot {:?}", l.plot);
        assert!(r.x1 <= 800.0);
    }

    #[test]
    fn rotated_category_labels_stay_on_the_page() {
        let mut c = canvas(vec![line(vec![(0.0, 0.0), (11.0, 1.0)])]);
        c.legend.clear();
        c.x.range = Some((-0.5, 11.5));
        c.x.fixed_ticks = Some((0..12).map(|k| (f64::from(k), format!("a rather long category label {k}"))).collect());
        let (l, _) = arrange(&c);
        assert!(l.x_rotated);
        let first = &l.xticks[0];
        let w = text_width_px(&first.label, TICK_PX, false).min(l.x_label_max_px);
        let leftmost = l.xa.px_of_axis(first.pos) + 0.35 * TICK_PX - (w + TICK_PX) / std::f64::consts::SQRT_2;
        assert!(leftmost >= 0.0, "first label starts at {leftmost} px");
    }
}
