//! Plane geometry shared by every crate: poses and angle wrapping.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A planar pose `p = [x, y, theta]` in the world frame W (x right, y up, theta from +x,
/// counter-clockwise). For robots it is the mid-point of the rear (traction) axle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// x coordinate in metres.
    pub x_m: f64,
    /// y coordinate in metres.
    pub y_m: f64,
    /// Heading in radians, in (-pi, pi].
    pub theta_rad: f64,
}

impl Pose {
    /// A pose with its heading wrapped to (-pi, pi].
    pub fn new(x_m: f64, y_m: f64, theta_rad: f64) -> Self {
        Self { x_m, y_m, theta_rad: wrap_angle(theta_rad) }
    }

    /// The pose as the state vector `[x, y, theta]`.
    pub fn to_vector(&self) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new(self.x_m, self.y_m, self.theta_rad)
    }

    /// A pose from a state vector `[x, y, theta]`, heading wrapped.
    pub fn from_vector(v: &nalgebra::Vector3<f64>) -> Self {
        Self::new(v[0], v[1], v[2])
    }

    /// The position `[x, y]`.
    pub fn position(&self) -> [f64; 2] {
        [self.x_m, self.y_m]
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.theta_rad.is_finite()
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a_rad: f64) -> f64 {
    if a_rad > -PI && a_rad <= PI {
        return a_rad;
    }
    let mut w = a_rad.rem_euclid(2.0 * PI);
    if w > PI {
        w -= 2.0 * PI;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_range() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(2.0 * PI + 0.1) - 0.1).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-15);
    }
}
