//! A minimal SVG writer and text metrics.
//!
//! Output must be byte-identical for identical input, so every number goes through one
//! formatter ([`num`]) with a fixed precision and nothing depends on time, addresses or hashing
//! order.

use std::fmt::Write as _;

/// Font stack written on the root element. DejaVu Sans comes first because the width table
/// below was measured on it; it is also the widest of the common sans fonts, so a layout sized
/// for it never clips when a viewer substitutes Helvetica or Arial.
pub(crate) const FONT_FAMILY: &str = "DejaVu Sans, Verdana, Helvetica, Arial, sans-serif";

/// Advance widths of DejaVu Sans for ASCII 32..=126, in thousandths of an em (read from the
/// font's `hmtx` table, unitsPerEm = 2048; metrics are facts about the font, no font data is
/// embedded). Plotters' own fallback ("naive" font) assumes
/// 0.45 em for every glyph, which under-sizes legends and long labels by 20-30 %.
const DEJAVU_SANS_ADVANCE_PERMILLE: [u16; 95] = [
    318, 401, 460, 838, 636, 950, 780, 275, 390, 390, 500, 838, 318, 361, 318, 337, 636, 636, 636, 636, 636, 636, 636,
    636, 636, 636, 337, 337, 838, 838, 838, 531, 1000, 684, 686, 698, 770, 632, 575, 775, 752, 295, 295, 656, 557, 863,
    748, 787, 603, 787, 695, 635, 611, 732, 684, 989, 685, 611, 685, 390, 337, 390, 838, 500, 500, 613, 635, 550, 635,
    615, 352, 635, 634, 278, 278, 579, 278, 974, 634, 612, 635, 635, 411, 521, 392, 634, 592, 818, 592, 592, 525, 636,
    337, 636, 838,
];

/// The same for DejaVu Sans Bold (titles). Bold is 9-23 % wider depending on the glyph
/// (narrow letters gain most), so one scale factor would misjudge long titles.
const DEJAVU_SANS_BOLD_ADVANCE_PERMILLE: [u16; 95] = [
    348, 456, 521, 838, 696, 1002, 872, 306, 457, 457, 523, 838, 380, 415, 380, 365, 696, 696, 696, 696, 696, 696, 696,
    696, 696, 696, 400, 400, 838, 838, 838, 580, 1000, 774, 762, 734, 830, 683, 683, 821, 837, 372, 372, 775, 637, 995,
    837, 850, 733, 850, 770, 720, 682, 812, 774, 1103, 771, 724, 725, 457, 365, 457, 838, 500, 500, 675, 716, 593, 716,
    678, 435, 716, 712, 343, 343, 665, 343, 1042, 712, 687, 716, 716, 493, 595, 478, 712, 652, 924, 645, 652, 582, 712,
    365, 712, 838,
];

/// Width used for characters outside ASCII (Greek letters, superscripts, ...): DejaVu Sans
/// gives 0.58-0.66 em for the Greek and math symbols a localization figure uses; bold adds
/// about 10 %.
const NON_ASCII_ADVANCE_PERMILLE: [u16; 2] = [660, 730];

/// Estimated rendered width of `text` in pixels at `font_px` (regular or bold weight).
pub(crate) fn text_width_px(text: &str, font_px: f64, bold: bool) -> f64 {
    let table = if bold { &DEJAVU_SANS_BOLD_ADVANCE_PERMILLE } else { &DEJAVU_SANS_ADVANCE_PERMILLE };
    let permille: u32 = text
        .chars()
        .map(|c| {
            let code = c as u32;
            if (32..=126).contains(&code) {
                u32::from(table[(code - 32) as usize])
            } else {
                u32::from(NON_ASCII_ADVANCE_PERMILLE[usize::from(bold)])
            }
        })
        .sum();
    f64::from(permille) / 1000.0 * font_px
}

/// Shorten `text` with a trailing ellipsis so that it fits into `max_px`. Returns the text
/// unchanged when it already fits.
pub(crate) fn fit_text(text: &str, font_px: f64, bold: bool, max_px: f64) -> String {
    if text_width_px(text, font_px, bold) <= max_px {
        return text.to_string();
    }
    let mut out = String::new();
    for c in text.chars() {
        let mut candidate = out.clone();
        candidate.push(c);
        candidate.push('…');
        if text_width_px(&candidate, font_px, bold) > max_px {
            break;
        }
        out.push(c);
    }
    out.push('…');
    out
}

/// Format a pixel coordinate: two decimals (1/100 px is far below what any viewer resolves),
/// trailing zeros removed to keep files small. Non-finite values never reach here (the callers
/// clip geometry to the plot area), but are written as 0 rather than producing invalid SVG.
pub(crate) fn num(v: f64) -> String {
    if !v.is_finite() {
        return "0".to_string();
    }
    let mut s = format!("{v:.2}");
    if s.contains('.') {
        while s.ends_with('0') {
            s.pop();
        }
        if s.ends_with('.') {
            s.pop();
        }
    }
    if s == "-0" {
        s = "0".to_string();
    }
    s
}

/// Escape text for use in SVG character data and attribute values.
pub(crate) fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            // Control characters are not allowed in XML 1.0; drop them.
            c if (c as u32) < 0x20 && c != '\t' && c != '\n' && c != '\r' => {}
            c => out.push(c),
        }
    }
    out
}

/// An RGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Color(pub u8, pub u8, pub u8);

impl Color {
    /// `#rrggbb` notation.
    pub(crate) fn hex(self) -> String {
        format!("#{:02x}{:02x}{:02x}", self.0, self.1, self.2)
    }
}

/// How a stroke is dashed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LineStyle {
    /// A continuous line.
    #[default]
    Solid,
    /// Long dashes (reference lines, bounds).
    Dashed,
    /// Dots.
    Dotted,
    /// Alternating dash and dot (e.g. a target uncertainty circle, thesis Fig. 4.11).
    DashDot,
}

impl LineStyle {
    /// The `stroke-dasharray` value, scaled with the line width so thick lines keep their
    /// pattern readable.
    fn dasharray(self, width: f64) -> Option<String> {
        let w = width.max(1.0);
        match self {
            LineStyle::Solid => None,
            LineStyle::Dashed => Some(format!("{} {}", num(5.0 * w), num(3.0 * w))),
            LineStyle::Dotted => Some(format!("{} {}", num(1.0 * w), num(2.0 * w))),
            LineStyle::DashDot => Some(format!("{} {} {} {}", num(6.0 * w), num(2.5 * w), num(1.2 * w), num(2.5 * w))),
        }
    }
}

/// Stroke attributes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Stroke {
    pub color: Color,
    pub width: f64,
    pub style: LineStyle,
}

/// Fill attributes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Fill {
    pub color: Color,
    pub opacity: f64,
}

/// Horizontal text anchoring.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Anchor {
    Start,
    Middle,
    End,
}

impl Anchor {
    fn as_str(self) -> &'static str {
        match self {
            Anchor::Start => "start",
            Anchor::Middle => "middle",
            Anchor::End => "end",
        }
    }
}

/// A text element request.
#[derive(Debug, Clone)]
pub(crate) struct TextSpec<'a> {
    pub x: f64,
    pub y: f64,
    pub text: &'a str,
    pub font_px: f64,
    pub anchor: Anchor,
    pub bold: bool,
    /// Rotation in degrees about (x, y); negative is counter-clockwise on screen.
    pub rotate_deg: f64,
    pub color: Color,
    /// Tooltip with the full text when `text` was shortened.
    pub tooltip: Option<&'a str>,
}

/// Accumulates SVG markup.
pub(crate) struct SvgWriter {
    buf: String,
}

fn stroke_attrs(stroke: Option<Stroke>) -> String {
    match stroke {
        None => " stroke=\"none\"".to_string(),
        Some(s) => {
            let mut a = format!(" stroke=\"{}\" stroke-width=\"{}\"", s.color.hex(), num(s.width));
            if let Some(d) = s.style.dasharray(s.width) {
                let _ = write!(a, " stroke-dasharray=\"{d}\"");
            }
            a
        }
    }
}

fn fill_attrs(fill: Option<Fill>) -> String {
    match fill {
        None => " fill=\"none\"".to_string(),
        Some(f) if f.opacity >= 1.0 => format!(" fill=\"{}\"", f.color.hex()),
        Some(f) => format!(" fill=\"{}\" fill-opacity=\"{}\"", f.color.hex(), num(f.opacity)),
    }
}

impl SvgWriter {
    /// Start a document of `width` x `height` pixels with a white background.
    pub fn new(width: u32, height: u32, title: &str) -> Self {
        let mut buf = String::with_capacity(16 * 1024);
        let _ = writeln!(
            buf,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" \
             viewBox=\"0 0 {width} {height}\" font-family=\"{FONT_FAMILY}\">"
        );
        if !title.is_empty() {
            let _ = writeln!(buf, "<title>{}</title>", escape(title));
        }
        let _ = writeln!(buf, "<rect x=\"0\" y=\"0\" width=\"{width}\" height=\"{height}\" fill=\"#ffffff\"/>");
        Self { buf }
    }

    /// A writer for a fragment of markup (no document header).
    pub fn fragment() -> Self {
        Self { buf: String::new() }
    }

    /// The markup written so far (for fragments).
    pub fn into_inner(self) -> String {
        self.buf
    }

    /// Raw markup (used for groups and clip paths).
    pub fn raw(&mut self, markup: &str) {
        self.buf.push_str(markup);
    }

    /// An XML comment; `--` is not allowed inside comments and is replaced.
    pub fn comment(&mut self, text: &str) {
        let safe = escape(text).replace("--", "- -");
        let _ = writeln!(self.buf, "<!-- {safe} -->");
    }

    /// A straight line segment.
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), stroke: Stroke) {
        let _ = writeln!(
            self.buf,
            "<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\"{} stroke-linecap=\"butt\"/>",
            num(a.0),
            num(a.1),
            num(b.0),
            num(b.1),
            stroke_attrs(Some(stroke))
        );
    }

    /// An open polyline (at least two points; shorter input is ignored).
    pub fn polyline(&mut self, pts: &[(f64, f64)], stroke: Stroke) {
        if pts.len() < 2 {
            return;
        }
        let d = path_data(pts, false);
        let _ = writeln!(
            self.buf,
            "<path d=\"{d}\" fill=\"none\"{} stroke-linejoin=\"round\" stroke-linecap=\"round\"/>",
            stroke_attrs(Some(stroke))
        );
    }

    /// A closed polygon (at least three points).
    pub fn polygon(&mut self, pts: &[(f64, f64)], fill: Option<Fill>, stroke: Option<Stroke>) {
        if pts.len() < 3 {
            return;
        }
        let d = path_data(pts, true);
        let _ = writeln!(
            self.buf,
            "<path d=\"{d}\"{}{} stroke-linejoin=\"round\"/>",
            fill_attrs(fill),
            stroke_attrs(stroke)
        );
    }

    /// An axis-aligned rectangle.
    pub fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, fill: Option<Fill>, stroke: Option<Stroke>) {
        let _ = writeln!(
            self.buf,
            "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\"{}{}/>",
            num(x),
            num(y),
            num(w.max(0.0)),
            num(h.max(0.0)),
            fill_attrs(fill),
            stroke_attrs(stroke)
        );
    }

    /// A circle.
    pub fn circle(&mut self, c: (f64, f64), r: f64, fill: Option<Fill>, stroke: Option<Stroke>) {
        let _ = writeln!(
            self.buf,
            "<circle cx=\"{}\" cy=\"{}\" r=\"{}\"{}{}/>",
            num(c.0),
            num(c.1),
            num(r.max(0.0)),
            fill_attrs(fill),
            stroke_attrs(stroke)
        );
    }

    /// A single-line text element. Vertical position `y` is the baseline.
    pub fn text(&mut self, t: &TextSpec<'_>) {
        let mut attrs = format!(
            "x=\"{}\" y=\"{}\" font-size=\"{}\" text-anchor=\"{}\" fill=\"{}\"",
            num(t.x),
            num(t.y),
            num(t.font_px),
            t.anchor.as_str(),
            t.color.hex()
        );
        if t.bold {
            attrs.push_str(" font-weight=\"bold\"");
        }
        if t.rotate_deg != 0.0 {
            let _ = write!(attrs, " transform=\"rotate({} {} {})\"", num(t.rotate_deg), num(t.x), num(t.y));
        }
        match t.tooltip {
            Some(tip) => {
                let _ = writeln!(self.buf, "<text {attrs}><title>{}</title>{}</text>", escape(tip), escape(t.text));
            }
            None => {
                let _ = writeln!(self.buf, "<text {attrs}>{}</text>", escape(t.text));
            }
        }
    }

    /// Close the document and return the markup.
    pub fn finish(mut self) -> String {
        self.buf.push_str("</svg>\n");
        self.buf
    }
}

/// SVG path data for a polyline, absolute coordinates.
fn path_data(pts: &[(f64, f64)], close: bool) -> String {
    let mut d = String::with_capacity(pts.len() * 14);
    for (i, p) in pts.iter().enumerate() {
        let _ = write!(d, "{}{} {}", if i == 0 { "M" } else { "L" }, num(p.0), num(p.1));
    }
    if close {
        d.push('Z');
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_compact_and_never_negative_zero() {
        assert_eq!(num(1.0), "1");
        assert_eq!(num(1.5), "1.5");
        assert_eq!(num(1.234_567), "1.23");
        assert_eq!(num(-0.001), "0");
        assert_eq!(num(f64::NAN), "0");
        assert_eq!(num(-12.3), "-12.3");
    }

    #[test]
    fn escaping_covers_markup_characters() {
        assert_eq!(escape("a<b & \"c\">"), "a&lt;b &amp; &quot;c&quot;&gt;");
        assert_eq!(escape("x\u{1}y"), "xy");
    }

    #[test]
    fn text_width_uses_glyph_metrics() {
        // "iii" is much narrower than "MMM" in any proportional font.
        assert!(text_width_px("iii", 12.0, false) < 0.5 * text_width_px("MMM", 12.0, false));
        // Digits are 0.636 em in DejaVu Sans: "10" at 10 px is 12.72 px.
        assert!((text_width_px("10", 10.0, false) - 12.72).abs() < 1e-9);
    }

    #[test]
    fn fit_text_shortens_with_ellipsis() {
        let long = "a very long legend label that cannot fit";
        let short = fit_text(long, 12.0, false, 80.0);
        assert!(short.ends_with('…'));
        assert!(text_width_px(&short, 12.0, false) <= 80.0);
        assert_eq!(fit_text("ok", 12.0, false, 80.0), "ok");
    }
}
