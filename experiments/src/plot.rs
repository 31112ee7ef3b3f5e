//! Thesis-style figures as SVG strings: line plots (time series, bounds, bands, log axes),
//! empirical CDFs, box plots, histograms and equal-aspect maps with covariance ellipses.
//!
//! Design:
//! - **Deterministic.** The same input gives byte-identical SVG: no timestamps, no random
//!   ids, fixed number formatting. The caller writes the string (atomically) where it wants.
//! - **No fonts at build or render time.** Text is written as SVG `<text>` and laid out with
//!   a built-in table of DejaVu Sans advance widths, so there is no dependency on font files,
//!   fontconfig or a rasteriser. (plotters' SVG backend also writes `<text>` without its
//!   `ttf`/`ab_glyph` features, but sizes every glyph as 0.455 x font size, about 25 % too
//!   narrow for real sans fonts, and it does not clip lines to the plot area; this module
//!   uses measured glyph widths and clips all geometry.)
//! - **Robust to data.** NaN/inf values are skipped and a visible note says how many;
//!   empty or constant data get a sensible range; polylines and point clouds above 20 000
//!   points are decimated without changing what is drawn; nothing a caller passes panics.
//!   Invalid *configuration* (zero bins, a reversed range, a probability of 1.5) is a
//!   [`PlotError`] naming the field.
//! - **Readable.** 800 x 500 px by default; a fixed colour cycle; items that share a label
//!   share a colour and a legend row; the legend goes into a corner of the plot that covers
//!   no data, or beside the plot when no corner is free; tick labels never overlap.
//!
//! ```
//! use locus_experiments::plot::{LinePlot, Series, HLine};
//! let fig = LinePlot {
//!     title: "Position error".into(),
//!     x_label: "time (s)".into(),
//!     y_label: "error (m)".into(),
//!     series: vec![Series::line("EKF", vec![(0.0, 0.1), (1.0, 0.3), (2.0, 0.2)])],
//!     hlines: vec![HLine { y: 0.25, label: "bound".into() }],
//!     ..LinePlot::default()
//! };
//! let svg = fig.render()?.svg;
//! assert!(svg.starts_with("<svg") && svg.contains("EKF"));
//! # Ok::<(), locus_experiments::plot::PlotError>(())
//! ```

mod boxplot;
mod canvas;
mod geom;
mod histogram;
mod line;
mod map;
mod scale;
mod stats;
mod svg;

pub use boxplot::{BoxPlot, render_box};
pub use canvas::Marker;
pub use histogram::{Histogram, render_histogram};
pub use line::{Band, CdfPlot, HLine, LinePlot, Series, SeriesKind, VLine, render_cdf, render_line};
pub use map::{Ellipse, EllipseExtent, MapPlot, render_map};
pub use stats::{BoxStats, Whiskers, cdf_points, quantile_sorted};
pub use svg::LineStyle;

/// Default figure size in pixels (width, height): readable on screen and in a PDF at
/// text width.
pub const DEFAULT_SIZE_PX: (u32, u32) = (800, 500);

/// A rendered figure.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rendered {
    /// The complete SVG document.
    pub svg: String,
    /// What was not drawn as given: skipped non-finite values, values a log axis cannot
    /// show, decimation. The first kinds are also printed in the figure; decimation, which
    /// does not change the picture, only here and as an SVG comment.
    pub notes: Vec<String>,
}

/// Invalid figure configuration. Data problems (NaN, empty series) are not errors: they are
/// skipped and reported in [`Rendered::notes`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlotError {
    /// The figure size is outside the accepted bounds.
    #[error(
        "size_px = ({width}, {height}) is invalid: expected at least ({min_width}, {min_height}) and at most {max} px per side"
    )]
    InvalidSize {
        /// Requested width in pixels.
        width: u32,
        /// Requested height in pixels.
        height: u32,
        /// Smallest accepted width.
        min_width: u32,
        /// Smallest accepted height.
        min_height: u32,
        /// Largest accepted width or height.
        max: u32,
    },
    /// An explicit axis range is unusable.
    #[error("{field} = ({lo}, {hi}) is invalid: {reason}")]
    InvalidRange {
        /// The offending field, e.g. `LinePlot.y_range`.
        field: &'static str,
        /// Given lower end.
        lo: f64,
        /// Given upper end.
        hi: f64,
        /// What was expected.
        reason: &'static str,
    },
    /// Some other parameter is out of its domain.
    #[error("{field} = {value} is invalid: expected {expected}")]
    InvalidParameter {
        /// The offending field, e.g. `Histogram.bins` or `MapPlot.ellipses[2].extent`.
        field: String,
        /// The given value, formatted.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
}
