//! Pixel-space geometry: clipping to the plot area, decimation of huge polylines and point
//! clouds, and the overlap tests used to place the legend.

use std::collections::HashSet;

/// Polylines and point sets longer than this are decimated before drawing. 20 000 points is
/// about 25 per horizontal pixel of a default plot: far more than can be seen, while files
/// of 10^5..10^6-sample traces would otherwise weigh tens of megabytes.
pub(crate) const DECIMATE_ABOVE: usize = 20_000;

/// Index buckets used for non-monotone polylines (paths). Each bucket keeps at most six
/// points (first, last, extremes in x and y), so the result stays under [`DECIMATE_ABOVE`].
const PATH_BUCKETS: usize = 3_000;

/// Axis-aligned rectangle in pixels (`x0 < x1`, `y0 < y1`, y down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Rect {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
}

impl Rect {
    /// Width in pixels.
    pub fn w(&self) -> f64 {
        self.x1 - self.x0
    }
    /// Height in pixels.
    pub fn h(&self) -> f64 {
        self.y1 - self.y0
    }
    /// Grow by `d` pixels on every side.
    pub fn inflate(&self, d: f64) -> Rect {
        Rect { x0: self.x0 - d, y0: self.y0 - d, x1: self.x1 + d, y1: self.y1 + d }
    }
    /// Whether `p` lies inside (boundary included).
    pub fn contains(&self, p: (f64, f64)) -> bool {
        p.0 >= self.x0 && p.0 <= self.x1 && p.1 >= self.y0 && p.1 <= self.y1
    }
}

/// A clipped segment: both endpoints and whether each one was moved by the clip.
pub(crate) type ClippedSegment = ((f64, f64), (f64, f64), bool, bool);

/// Liang-Barsky clipping of segment `a -> b` to `r`. Returns the clipped endpoints and
/// whether each one was moved.
pub(crate) fn clip_segment(a: (f64, f64), b: (f64, f64), r: &Rect) -> Option<ClippedSegment> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let mut t0 = 0.0f64;
    let mut t1 = 1.0f64;
    for (p, q) in [(-dx, a.0 - r.x0), (dx, r.x1 - a.0), (-dy, a.1 - r.y0), (dy, r.y1 - a.1)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return None;
            }
        }
    }
    let pa = if t0 > 0.0 { (a.0 + t0 * dx, a.1 + t0 * dy) } else { a };
    let pb = if t1 < 1.0 { (a.0 + t1 * dx, a.1 + t1 * dy) } else { b };
    Some((pa, pb, t0 > 0.0, t1 < 1.0))
}

/// Clip a polyline to `r`; the result is the visible pieces (each with >= 1 point; single
/// points are isolated vertices of a one-point polyline).
pub(crate) fn clip_polyline(pts: &[(f64, f64)], r: &Rect) -> Vec<Vec<(f64, f64)>> {
    let mut pieces = Vec::new();
    if pts.len() == 1 {
        if r.contains(pts[0]) {
            pieces.push(vec![pts[0]]);
        }
        return pieces;
    }
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for w in pts.windows(2) {
        match clip_segment(w[0], w[1], r) {
            None => {
                if !cur.is_empty() {
                    pieces.push(std::mem::take(&mut cur));
                }
            }
            Some((a, b, a_moved, b_moved)) => {
                if cur.is_empty() || a_moved {
                    if !cur.is_empty() {
                        pieces.push(std::mem::take(&mut cur));
                    }
                    cur.push(a);
                }
                cur.push(b);
                if b_moved {
                    pieces.push(std::mem::take(&mut cur));
                }
            }
        }
    }
    if !cur.is_empty() {
        pieces.push(cur);
    }
    pieces
}

/// Sutherland-Hodgman clipping of a polygon to `r`.
pub(crate) fn clip_polygon(pts: &[(f64, f64)], r: &Rect) -> Vec<(f64, f64)> {
    type Inside = fn(&(f64, f64), &Rect) -> bool;
    type Cut = fn((f64, f64), (f64, f64), &Rect) -> (f64, f64);
    fn lerp_x(a: (f64, f64), b: (f64, f64), x: f64) -> (f64, f64) {
        let t = (x - a.0) / (b.0 - a.0);
        (x, a.1 + t * (b.1 - a.1))
    }
    fn lerp_y(a: (f64, f64), b: (f64, f64), y: f64) -> (f64, f64) {
        let t = (y - a.1) / (b.1 - a.1);
        (a.0 + t * (b.0 - a.0), y)
    }
    let edges: [(Inside, Cut); 4] = [
        (|p, r| p.0 >= r.x0, |a, b, r| lerp_x(a, b, r.x0)),
        (|p, r| p.0 <= r.x1, |a, b, r| lerp_x(a, b, r.x1)),
        (|p, r| p.1 >= r.y0, |a, b, r| lerp_y(a, b, r.y0)),
        (|p, r| p.1 <= r.y1, |a, b, r| lerp_y(a, b, r.y1)),
    ];
    let mut poly: Vec<(f64, f64)> = pts.to_vec();
    for (inside, cut) in edges {
        if poly.is_empty() {
            break;
        }
        let input = std::mem::take(&mut poly);
        let mut prev = input[input.len() - 1];
        for &p in &input {
            let (pin, prin) = (inside(&p, r), inside(&prev, r));
            if pin {
                if !prin {
                    poly.push(cut(prev, p, r));
                }
                poly.push(p);
            } else if prin {
                poly.push(cut(prev, p, r));
            }
            prev = p;
        }
    }
    poly
}

/// Reduce a long pixel-space polyline while keeping its visible shape.
///
/// x-monotone data (time series) use per-pixel-column "M4" decimation: in every column the
/// first, lowest, highest and last points are kept in their original order, which draws the
/// same pixels as the full line. Other polylines (paths) are cut into index buckets that
/// each keep their first, last and x/y-extreme points.
pub(crate) fn decimate_polyline(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    if pts.len() <= DECIMATE_ABOVE {
        return pts.to_vec();
    }
    let monotone = pts.windows(2).all(|w| w[1].0 >= w[0].0);
    let mut keep: Vec<usize> = Vec::new();
    let push_group = |idx: &[usize], keep: &mut Vec<usize>, with_x: bool| {
        let by = |f: &dyn Fn(usize) -> f64, max: bool| {
            idx.iter().copied().fold(idx[0], |best, i| {
                let better = if max { f(i) > f(best) } else { f(i) < f(best) };
                if better { i } else { best }
            })
        };
        let y = |i: usize| pts[i].1;
        let x = |i: usize| pts[i].0;
        let mut g = vec![idx[0], idx[idx.len() - 1], by(&y, false), by(&y, true)];
        if with_x {
            g.push(by(&x, false));
            g.push(by(&x, true));
        }
        g.sort_unstable();
        g.dedup();
        keep.extend(g);
    };
    if monotone {
        let mut start = 0;
        while start < pts.len() {
            let col = pts[start].0.floor();
            let mut end = start + 1;
            while end < pts.len() && pts[end].0.floor() == col {
                end += 1;
            }
            let idx: Vec<usize> = (start..end).collect();
            push_group(&idx, &mut keep, false);
            start = end;
        }
    } else {
        let size = pts.len().div_ceil(PATH_BUCKETS);
        let all: Vec<usize> = (0..pts.len()).collect();
        for chunk in all.chunks(size) {
            push_group(chunk, &mut keep, true);
        }
    }
    keep.iter().map(|&i| pts[i]).collect()
}

/// Drop markers that land in an already occupied 1-pixel cell (first one wins), which does
/// not change what a viewer sees. Only applied above [`DECIMATE_ABOVE`] markers.
pub(crate) fn decimate_markers(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    if pts.len() <= DECIMATE_ABOVE {
        return pts.to_vec();
    }
    let mut seen: HashSet<(i64, i64)> = HashSet::with_capacity(pts.len());
    pts.iter().copied().filter(|p| seen.insert((p.0.floor() as i64, p.1.floor() as i64))).collect()
}

/// Does segment `a -> b` touch `r`?
pub(crate) fn segment_hits(a: (f64, f64), b: (f64, f64), r: &Rect) -> bool {
    clip_segment(a, b, r).is_some()
}

/// Even-odd point-in-polygon test.
pub(crate) fn point_in_polygon(p: (f64, f64), poly: &[(f64, f64)]) -> bool {
    let mut inside = false;
    let n = poly.len();
    let mut j = n.wrapping_sub(1);
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a.1 > p.1) != (b.1 > p.1) && p.0 < (b.0 - a.0) * (p.1 - a.1) / (b.1 - a.1) + a.0 {
            inside = !inside;
        }
        j = i;
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: Rect = Rect { x0: 0.0, y0: 0.0, x1: 10.0, y1: 10.0 };

    #[test]
    fn segments_are_clipped_to_the_rectangle() {
        let (a, b, ma, mb) = clip_segment((-5.0, 5.0), (15.0, 5.0), &R).unwrap();
        assert_eq!((a, b, ma, mb), ((0.0, 5.0), (10.0, 5.0), true, true));
        assert!(clip_segment((-5.0, -5.0), (-1.0, 20.0), &R).is_none());
        let (a, b, ma, mb) = clip_segment((1.0, 1.0), (2.0, 2.0), &R).unwrap();
        assert_eq!((a, b, ma, mb), ((1.0, 1.0), (2.0, 2.0), false, false));
    }

    #[test]
    fn polyline_leaving_and_reentering_splits_into_pieces() {
        let pieces = clip_polyline(&[(1.0, 5.0), (20.0, 5.0), (5.0, 8.0)], &R);
        assert_eq!(pieces.len(), 2);
        assert_eq!(pieces[0], vec![(1.0, 5.0), (10.0, 5.0)]);
        assert_eq!(pieces[1].last(), Some(&(5.0, 8.0)));
    }

    #[test]
    fn polygon_clip_keeps_the_inside_part() {
        let sq = [(-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0)];
        let c = clip_polygon(&sq, &R);
        let xs: Vec<f64> = c.iter().map(|p| p.0).collect();
        assert!(xs.iter().all(|x| (0.0..=5.0).contains(x)));
        assert!(c.contains(&(5.0, 5.0)) && c.contains(&(0.0, 0.0)));
    }

    #[test]
    fn m4_decimation_keeps_every_column_extreme() {
        // 100 000 samples of a noisy sine over 500 px: every pixel column's min and max
        // must survive.
        let n = 100_000;
        let pts: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let x = i as f64 * 500.0 / n as f64;
                let y = 100.0 + 50.0 * (x / 40.0).sin() + if i % 7 == 0 { 30.0 } else { 0.0 };
                (x, y)
            })
            .collect();
        let d = decimate_polyline(&pts);
        assert!(d.len() <= 4 * 500 && d.len() < DECIMATE_ABOVE);
        for col in 0..500 {
            let c = col as f64;
            let full: Vec<f64> = pts.iter().filter(|p| p.0.floor() == c).map(|p| p.1).collect();
            let kept: Vec<f64> = d.iter().filter(|p| p.0.floor() == c).map(|p| p.1).collect();
            let mx = |v: &[f64]| v.iter().copied().fold(f64::MIN, f64::max);
            let mn = |v: &[f64]| v.iter().copied().fold(f64::MAX, f64::min);
            assert_eq!(mx(&full), mx(&kept));
            assert_eq!(mn(&full), mn(&kept));
        }
    }

    #[test]
    fn path_decimation_preserves_bounding_box() {
        let n = 50_000;
        let pts: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let t = i as f64 / n as f64 * 20.0;
                (200.0 + 150.0 * t.cos(), 200.0 + 150.0 * t.sin())
            })
            .collect();
        let d = decimate_polyline(&pts);
        assert!(d.len() < DECIMATE_ABOVE);
        assert_eq!(d.first(), pts.first());
        assert_eq!(d.last(), pts.last());
        let bb = |v: &[(f64, f64)]| v.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p.0), hi.max(p.0)));
        assert_eq!(bb(&d), bb(&pts));
    }

    #[test]
    fn point_in_polygon_works() {
        let sq = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0)];
        assert!(point_in_polygon((2.0, 2.0), &sq));
        assert!(!point_in_polygon((5.0, 2.0), &sq));
    }
}
