//! Simple-polygon helpers: validation, orientation, point-in-polygon, distance to the outline
//! and convex decomposition (ear clipping + Hertel-Mehlhorn merge).
//!
//! These run on plain `[f64; 2]` so that map validation can report which point is wrong before
//! any parry shape exists.

use parry2d_f64::math::Vector;

/// Relative tolerance for "these three points are collinear": |cross| <= EPS * |e1| * |e2|.
/// 1e-12 is far below any map's drawing precision (a 100 m edge deviates by 0.1 nm) yet far
/// above f64 rounding of the cross product (~1e-16 relative).
const COLLINEAR_REL_EPS: f64 = 1e-12;

/// Two consecutive points closer than this (metres) are the same point: a zero-length edge
/// has no normal, so queries on it would be meaningless.
pub(crate) const MIN_EDGE_M: f64 = 1e-9;

/// `(b - a) x (c - a)`: > 0 when a, b, c turn counter-clockwise.
pub(crate) fn cross(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn norm(a: [f64; 2]) -> f64 {
    a[0].hypot(a[1])
}

/// Twice the signed area (shoelace); > 0 for counter-clockwise outlines.
pub(crate) fn signed_area2(points: &[[f64; 2]]) -> f64 {
    let n = points.len();
    (0..n)
        .map(|i| {
            let a = points[i];
            let b = points[(i + 1) % n];
            a[0] * b[1] - b[0] * a[1]
        })
        .sum()
}

/// Whether the corner a-b-c is straight or folds back (|cross| tiny relative to the edges).
fn is_collinear(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> bool {
    let e1 = sub(b, a);
    let e2 = sub(c, b);
    (e1[0] * e2[1] - e1[1] * e2[0]).abs() <= COLLINEAR_REL_EPS * norm(e1) * norm(e2)
}

/// Closed-segment intersection test (touching and collinear overlap count).
fn segments_intersect(p1: [f64; 2], p2: [f64; 2], q1: [f64; 2], q2: [f64; 2]) -> bool {
    let d1 = cross(q1, q2, p1);
    let d2 = cross(q1, q2, p2);
    let d3 = cross(p1, p2, q1);
    let d4 = cross(p1, p2, q2);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0)) && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0)) {
        return true;
    }
    let on = |a: [f64; 2], b: [f64; 2], p: [f64; 2], d: f64| {
        d == 0.0 && p[0] >= a[0].min(b[0]) && p[0] <= a[0].max(b[0]) && p[1] >= a[1].min(b[1]) && p[1] <= a[1].max(b[1])
    };
    on(q1, q2, p1, d1) || on(q1, q2, p2, d2) || on(p1, p2, q1, d3) || on(p1, p2, q2, d4)
}

/// Checks that `points` is a simple polygon with a non-zero area. On failure returns the
/// sub-field (e.g. `[3]`, empty for the whole polygon) and a message.
pub(crate) fn check_simple(points: &[[f64; 2]]) -> Result<(), (String, String)> {
    let n = points.len();
    if n < 3 {
        return Err((String::new(), format!("must have at least 3 points, got {n}")));
    }
    for (i, p) in points.iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err((format!("[{i}]"), format!("must be finite, got {}", fmt_pt(*p))));
        }
    }
    for i in 0..n {
        let a = points[i];
        let b = points[(i + 1) % n];
        if norm(sub(b, a)) < MIN_EDGE_M {
            return Err((
                format!("[{}]", (i + 1) % n),
                format!(
                    "repeats point [{i}] {} (consecutive points must differ; the outline closes by itself)",
                    fmt_pt(a)
                ),
            ));
        }
    }
    for i in 0..n {
        let a = points[(i + n - 1) % n];
        let b = points[i];
        let c = points[(i + 1) % n];
        if is_collinear(a, b, c) && dot(sub(b, a), sub(c, b)) < 0.0 {
            return Err((
                format!("[{i}]"),
                format!("{} folds the outline back on itself (a zero-width spike)", fmt_pt(b)),
            ));
        }
    }
    // Non-adjacent edges must not touch. O(n^2) is fine: map polygons have tens of points.
    for i in 0..n {
        for j in (i + 1)..n {
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if adjacent {
                continue;
            }
            if segments_intersect(points[i], points[(i + 1) % n], points[j], points[(j + 1) % n]) {
                return Err((
                    String::new(),
                    format!(
                        "edges {i} ({} to {}) and {j} ({} to {}) touch or cross; the polygon must be simple",
                        fmt_pt(points[i]),
                        fmt_pt(points[(i + 1) % n]),
                        fmt_pt(points[j]),
                        fmt_pt(points[(j + 1) % n])
                    ),
                ));
            }
        }
    }
    let area = signed_area2(points).abs() / 2.0;
    if area <= 1e-12 {
        return Err((String::new(), format!("has zero area ({area} m^2)")));
    }
    Ok(())
}

/// The outline counter-clockwise with straight (collinear) vertices removed.
/// Assumes `check_simple` passed.
pub(crate) fn normalized_ccw(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut pts: Vec<[f64; 2]> = points.to_vec();
    if signed_area2(&pts) < 0.0 {
        pts.reverse();
    }
    let mut changed = true;
    while changed && pts.len() > 3 {
        changed = false;
        let n = pts.len();
        for i in 0..n {
            if is_collinear(pts[(i + n - 1) % n], pts[i], pts[(i + 1) % n]) {
                pts.remove(i);
                changed = true;
                break;
            }
        }
    }
    pts
}

/// Point-in-polygon by the crossing rule (boundary points may go either way; callers combine
/// it with the distance to the outline).
pub(crate) fn contains(points: &[[f64; 2]], p: [f64; 2]) -> bool {
    let n = points.len();
    let mut inside = false;
    let mut j = n - 1;
    for i in 0..n {
        let a = points[i];
        let b = points[j];
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
            if p[0] < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

/// Distance from `p` to the segment a-b.
pub(crate) fn distance_to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ab = sub(b, a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 { (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    norm([p[0] - a[0] - t * ab[0], p[1] - a[1] - t * ab[1]])
}

/// Distance from `p` to the closed outline.
pub(crate) fn distance_to_outline(points: &[[f64; 2]], p: [f64; 2]) -> f64 {
    let n = points.len();
    (0..n).map(|i| distance_to_segment(p, points[i], points[(i + 1) % n])).fold(f64::INFINITY, f64::min)
}

/// Triangulates a counter-clockwise simple polygon without straight vertices by ear clipping.
/// Returns `None` only if no ear can be found, which cannot happen for a valid simple polygon
/// but is reported instead of looping.
fn triangulate(points: &[[f64; 2]]) -> Option<Vec<[u32; 3]>> {
    let mut remaining: Vec<usize> = (0..points.len()).collect();
    let mut triangles = Vec::with_capacity(points.len().saturating_sub(2));
    while remaining.len() > 3 {
        let m = remaining.len();
        let mut clipped = false;
        for k in 0..m {
            let ia = remaining[(k + m - 1) % m];
            let ib = remaining[k];
            let ic = remaining[(k + 1) % m];
            let (a, b, c) = (points[ia], points[ib], points[ic]);
            if cross(a, b, c) <= COLLINEAR_REL_EPS * norm(sub(b, a)) * norm(sub(c, b)) {
                continue; // reflex or straight: not an ear tip
            }
            // Inclusive test: a vertex on the diagonal a-c also blocks the ear, so the
            // diagonal never runs through another vertex.
            let blocked = remaining.iter().any(|&iq| {
                if iq == ia || iq == ib || iq == ic {
                    return false;
                }
                let q = points[iq];
                cross(a, b, q) >= 0.0 && cross(b, c, q) >= 0.0 && cross(c, a, q) >= 0.0
            });
            if !blocked {
                triangles.push([ia as u32, ib as u32, ic as u32]);
                remaining.remove(k);
                clipped = true;
                break;
            }
        }
        if !clipped {
            // Clipping can leave a straight vertex behind (zero-area corner); dropping it does
            // not change the remaining region, after which ears exist again.
            let m = remaining.len();
            let straight = (0..m).find(|&k| {
                is_collinear(points[remaining[(k + m - 1) % m]], points[remaining[k]], points[remaining[(k + 1) % m]])
            })?;
            remaining.remove(straight);
        }
    }
    if remaining.len() == 3 {
        let (a, b, c) = (points[remaining[0]], points[remaining[1]], points[remaining[2]]);
        if cross(a, b, c) > 0.0 {
            triangles.push([remaining[0] as u32, remaining[1] as u32, remaining[2] as u32]);
        }
    }
    Some(triangles)
}

/// Splits a simple polygon (any orientation) into convex counter-clockwise pieces whose union
/// is the polygon. Assumes `check_simple` passed; `None` if the decomposition failed.
pub(crate) fn convex_decomposition(points: &[[f64; 2]]) -> Option<Vec<Vec<[f64; 2]>>> {
    let ccw = normalized_ccw(points);
    let triangles = triangulate(&ccw)?;
    if triangles.is_empty() {
        return None;
    }
    let vertices: Vec<Vector> = ccw.iter().map(|p| Vector::new(p[0], p[1])).collect();
    let pieces = parry2d_f64::transformation::hertel_mehlhorn(&vertices, &triangles);
    let pieces: Vec<Vec<[f64; 2]>> = pieces
        .into_iter()
        .map(|piece| piece.into_iter().map(|v| [v.x, v.y]).collect::<Vec<_>>())
        .filter(|piece| piece.len() >= 3)
        .collect();
    (!pieces.is_empty()).then_some(pieces)
}

/// `(x, y)` for messages.
pub(crate) fn fmt_pt(p: [f64; 2]) -> String {
    format!("({}, {})", p[0], p[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    const L_SHAPE: [[f64; 2]; 6] = [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, 1.0], [1.0, 2.0], [0.0, 2.0]];

    fn is_convex_ccw(piece: &[[f64; 2]]) -> bool {
        let n = piece.len();
        (0..n).all(|i| cross(piece[i], piece[(i + 1) % n], piece[(i + 2) % n]) >= -1e-12)
    }

    #[test]
    fn decomposition_of_l_shape_covers_its_area_with_convex_pieces() {
        for outline in [L_SHAPE.to_vec(), L_SHAPE.iter().rev().copied().collect()] {
            let pieces = convex_decomposition(&outline).unwrap();
            assert!(pieces.len() >= 2, "an L is not convex");
            assert!(pieces.iter().all(|p| is_convex_ccw(p)));
            let area: f64 = pieces.iter().map(|p| signed_area2(p) / 2.0).sum();
            // The L has area 3 m^2; pieces tile it exactly, so only rounding separates them.
            assert!((area - 3.0).abs() < 1e-12, "area {area}");
        }
    }

    #[test]
    fn decomposition_handles_straight_vertices() {
        // A square with an extra point in the middle of each edge.
        let sq = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0], [0.0, 2.0], [0.0, 1.0]];
        let pieces = convex_decomposition(&sq).unwrap();
        let area: f64 = pieces.iter().map(|p| signed_area2(p) / 2.0).sum();
        assert!((area - 4.0).abs() < 1e-12);
    }

    #[test]
    fn simple_polygon_checks() {
        assert!(check_simple(&L_SHAPE).is_ok());
        assert!(check_simple(&[[0.0, 0.0], [1.0, 0.0]]).unwrap_err().1.contains("at least 3"));
        let bow_tie = [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]];
        assert!(check_simple(&bow_tie).unwrap_err().1.contains("simple"));
        let line = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
        assert!(check_simple(&line).is_err());
        let repeated = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
        assert_eq!(check_simple(&repeated).unwrap_err().0, "[2]");
        let nan = [[0.0, 0.0], [f64::NAN, 0.0], [0.0, 1.0]];
        assert_eq!(check_simple(&nan).unwrap_err().0, "[1]");
    }

    #[test]
    fn point_in_polygon_and_outline_distance() {
        assert!(contains(&L_SHAPE, [0.5, 1.5]));
        assert!(!contains(&L_SHAPE, [1.5, 1.5]), "the notch of the L is outside");
        assert!((distance_to_outline(&L_SHAPE, [1.5, 1.5]) - 0.5).abs() < 1e-15);
        assert!((distance_to_outline(&L_SHAPE, [0.25, 0.5]) - 0.25).abs() < 1e-15);
    }
}
