//! Straight corridor paths (thesis 4.6.3: "100 straight paths in both directions and uniformly
//! spaced" in a 4 x 70 m corridor).

use crate::pathgen::profile::{Motion, Piece, walk};
use crate::pathgen::{PathGenError, check_non_negative, check_positive, invalid};
use crate::paths::RecordedPath;

/// Acceleration and braking of the straight paths, m/s^2: the planner's human-like default.
const ACCEL_MPS2: f64 = 0.5;

/// `count` straight paths along the x axis of the corridor whose free interior is
/// `x in [origin.x, origin.x + length_m]`, `y in [origin.y, origin.y + width_m]`.
///
/// The first `ceil(count / 2)` paths go towards +x, the others towards -x; within each
/// direction the lateral offsets are uniformly spaced from `margin_m` to `width_m - margin_m`
/// (both ends included; a single path runs on the centre line). Each path runs from
/// `margin_m` after one end to `margin_m` before the other, starting and stopping at rest
/// (0.5 m/s^2) and cruising at `speed_mps`, sampled every `dt_s`. Ids are `0..count`.
pub fn corridor_straight_paths(
    length_m: f64,
    width_m: f64,
    origin: [f64; 2],
    count: usize,
    margin_m: f64,
    speed_mps: f64,
    dt_s: f64,
) -> Result<Vec<RecordedPath>, PathGenError> {
    check_positive("length_m", length_m)?;
    check_positive("width_m", width_m)?;
    if !(origin[0].is_finite() && origin[1].is_finite()) {
        return Err(invalid("origin", format!("must be finite, got {origin:?}")));
    }
    check_non_negative("margin_m", margin_m)?;
    check_positive("speed_mps", speed_mps)?;
    check_positive("dt_s", dt_s)?;
    if 2.0 * margin_m >= length_m {
        return Err(invalid("margin_m", format!("{margin_m} m leaves no length of the {length_m} m corridor")));
    }
    if 2.0 * margin_m > width_m {
        return Err(invalid("margin_m", format!("{margin_m} m on both sides exceeds the width {width_m} m")));
    }
    let motion = Motion { cruise_mps: speed_mps, accel_mps2: ACCEL_MPS2, lateral_accel_mps2: ACCEL_MPS2 };
    let (x0, x1) = (origin[0] + margin_m, origin[0] + length_m - margin_m);
    let forward = count.div_ceil(2);
    let lanes = |n: usize, k: usize| {
        let (lo, hi) = (origin[1] + margin_m, origin[1] + width_m - margin_m);
        if n == 1 { (lo + hi) / 2.0 } else { lo + (hi - lo) * k as f64 / (n - 1) as f64 }
    };
    let paths = (0..count)
        .map(|i| {
            let (a, b) = if i < forward {
                let y = lanes(forward, i);
                ([x0, y], [x1, y])
            } else {
                let y = lanes(count - forward, i - forward);
                ([x1, y], [x0, y])
            };
            walk(i as u32, &[Piece::Line { a, b }], &motion, dt_s)
        })
        .collect();
    Ok(paths)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_directions_and_errors() {
        let p = corridor_straight_paths(10.0, 4.0, [0.0, 0.0], 5, 0.5, 1.0, 0.2).unwrap();
        assert_eq!(p.len(), 5);
        let ys: Vec<f64> = p.iter().map(|q| q.samples[0].y_m).collect();
        // 3 forward lanes over [0.5, 3.5], then 2 backward lanes.
        assert_eq!(ys, vec![0.5, 2.0, 3.5, 0.5, 3.5]);
        for (i, q) in p.iter().enumerate() {
            let (first, last) = (q.samples[0], *q.samples.last().unwrap());
            let (from, to) = if i < 3 { (0.5, 9.5) } else { (9.5, 0.5) };
            assert_eq!((first.x_m, last.x_m), (from, to));
            assert!(q.samples.iter().all(|s| s.y_m == first.y_m), "straight");
        }
        let one = corridor_straight_paths(10.0, 4.0, [1.0, 2.0], 1, 0.5, 1.0, 0.2).unwrap();
        assert_eq!(one[0].samples[0].position(), [1.5, 4.0]);
        assert!(corridor_straight_paths(10.0, 4.0, [0.0, 0.0], 0, 0.5, 1.0, 0.2).unwrap().is_empty());
        let e = corridor_straight_paths(10.0, 4.0, [0.0, 0.0], 4, 2.5, 1.0, 0.2).unwrap_err();
        assert_eq!(e.to_string(), "margin_m: 2.5 m on both sides exceeds the width 4 m");
        let e = corridor_straight_paths(10.0, 4.0, [0.0, 0.0], 4, 0.5, 1.0, -0.2).unwrap_err();
        assert_eq!(e.to_string(), "dt_s: must be > 0, got -0.2");
    }
}
