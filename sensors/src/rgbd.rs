//! The front RGB-D camera (thesis 4.6.1, an Orbbec Astra): it sees the wall faces inside its SDA
//! (the same trapezoid shape as the ArUco SDA, Table 4.5: r = 0.8 m, R = 2.5 m, alpha = pi/3)
//! and measures each visible face as a line feature `(rho, phi)`:
//!
//! - `rho`: the perpendicular distance from the camera to the face's line;
//! - `phi`: the direction of the face in the camera frame, wrapped to (-pi/2, pi/2] because a
//!   line has no orientation.
//!
//! Relation to thesis (4.7): take for `(x_p, y_p)` the foot of the perpendicular from the camera
//! to the wall; then (4.7)'s `rho` is exactly this perpendicular distance (for any other wall
//! point it would be a distance that depends on which point the extractor reported, which the
//! map cannot predict). (4.7)'s `theta_ab = theta + theta_r` is the camera heading; the sensor
//! does not see its heading directly but the wall's direction relative to itself, `phi =
//! psi - (theta + theta_r)` with `psi` the wall direction in the map, so `theta + theta_r =
//! psi - phi` is the heading the wall angle reveals. The camera position uses the rigid
//! transform `c = p + Rot(theta) [x_r, y_r]`; (4.7) as printed has the signs of the `y_r` terms
//! swapped, which only matters for a laterally offset camera.
//!
//! Which faces: the four faces of every wall rectangle and the edges of polygon obstacles,
//! from the map (`World::walls()`, `World::obstacles()`). Circles (pillars, round tables) are
//! not line features and are never measured, but they still occlude. A face is seen only from
//! its outer side, only if part of it lies inside the SDA, and only if that part is not hidden:
//! a few points of the clipped part are tested with `World::line_of_sight` from the camera and
//! one clear ray suffices. Collinear visible faces (a corridor wall built from several
//! segments) are one line to a line extractor and are reported once.

use std::f64::consts::PI;

use locus_worlds::{Obstacle, Pose, World, wrap_angle};
use nalgebra::{DMatrix, DVector, Vector3};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::MeasurementModel;
use crate::camera::{CameraFrame, CameraMount, FRIWALK_CAMERA_MOUNT, SDA_TOLERANCE_M, Sda};
use crate::params::{ParamError, positive};
use crate::reference::{Field, Section, Shape};

/// Fractions of the face's part inside the SDA tested for line of sight, middle first (the
/// most likely to be clear); the ends are avoided because they touch neighbouring solids.
const LOS_SAMPLES: [f64; 5] = [0.5, 0.1, 0.9, 0.3, 0.7];

/// Two faces whose lines differ by less than this (direction, radians; offset, metres) are the
/// same line. Map coordinates are exact to ~1e-13 m, so 1e-9 only merges truly collinear faces.
const COLLINEAR_TOL: f64 = 1e-9;

/// Wraps a line direction to (-pi/2, pi/2].
pub fn wrap_line_angle(a_rad: f64) -> f64 {
    // wrap_angle(2a) is in (-pi, pi], so half of it is in (-pi/2, pi/2] and equals a mod pi.
    wrap_angle(2.0 * a_rad) / 2.0
}

/// A front RGB-D camera measuring wall faces as lines (thesis 4.6.1).
///
/// `Default` is [`RgbdCamera::table_4_5`]; in a RON file every field may be omitted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RgbdCamera {
    /// Sensor detection area in the camera frame.
    pub sda: Sda,
    /// Pose of the camera on the body.
    pub mount: CameraMount,
    /// Standard deviation of `rho`, metres.
    pub sigma_rho_m: f64,
    /// Standard deviation of `phi`, radians.
    pub sigma_phi_rad: f64,
}

impl Default for RgbdCamera {
    fn default() -> Self {
        Self::table_4_5()
    }
}

/// A wall face in the world frame: the segment `a -> b` with the solid on its left, so the
/// face is seen from its right (the outward side).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallLine {
    /// First end, metres.
    pub a: [f64; 2],
    /// Second end, metres.
    pub b: [f64; 2],
}

impl WallLine {
    /// Unit direction `a -> b`; the zero vector for a degenerate face (`a == b`), whose `rho`
    /// is then 0 and `phi` minus the camera heading, finite but meaningless.
    fn unit(&self) -> [f64; 2] {
        let (dx, dy) = (self.b[0] - self.a[0], self.b[1] - self.a[1]);
        let len = dx.hypot(dy);
        if len > 0.0 { [dx / len, dy / len] } else { [0.0, 0.0] }
    }

    /// Signed distance of `p` from the line, positive on the outward (right) side.
    fn signed_distance(&self, p: [f64; 2]) -> f64 {
        let u = self.unit();
        u[1] * (p[0] - self.a[0]) - u[0] * (p[1] - self.a[1])
    }

    /// `(rho, phi)` measured by a camera at `camera` (world pose of the camera, not the body).
    pub fn rho_phi(&self, camera: &Pose) -> (f64, f64) {
        let u = self.unit();
        let psi = u[1].atan2(u[0]);
        (self.signed_distance(camera.position()).abs(), wrap_line_angle(psi - camera.theta_rad))
    }
}

/// The wall faces [`RgbdCamera::visible_walls`] considers, in its order (walls first, each as
/// its four faces, then polygon obstacles), with their bounding boxes.
#[derive(Clone, Debug)]
pub struct WallFaces {
    faces: Vec<Face>,
}

#[derive(Clone, Copy, Debug)]
struct Face {
    line: WallLine,
    lo: [f64; 2],
    hi: [f64; 2],
}

impl WallFaces {
    /// The faces of `world`'s walls and polygon obstacles.
    pub fn new(world: &World) -> Self {
        let mut faces = Vec::new();
        let mut add = |line: WallLine| {
            let lo = [line.a[0].min(line.b[0]), line.a[1].min(line.b[1])];
            let hi = [line.a[0].max(line.b[0]), line.a[1].max(line.b[1])];
            faces.push(Face { line, lo, hi });
        };
        for w in world.walls() {
            let c = w.corners();
            for k in 0..4 {
                add(WallLine { a: c[k], b: c[(k + 1) % 4] });
            }
        }
        for o in world.obstacles() {
            let Obstacle::Polygon { points } = o else { continue };
            // Faces must run with the solid on their left: counter-clockwise outlines as given,
            // clockwise ones reversed (the map accepts either orientation).
            let n = points.len();
            let twice_area: f64 = (0..n)
                .map(|k| {
                    let (p, q) = (points[k], points[(k + 1) % n]);
                    p[0] * q[1] - q[0] * p[1]
                })
                .sum();
            for k in 0..n {
                let (p, q) = (points[k], points[(k + 1) % n]);
                add(if twice_area >= 0.0 { WallLine { a: p, b: q } } else { WallLine { a: q, b: p } });
            }
        }
        Self { faces }
    }
}

impl RgbdCamera {
    /// Its section of the experiment reference; the defaults are [`RgbdCamera::table_4_5`].
    pub const REFERENCE: Section = Section {
        name: "sensor.rgbd",
        about: "A front RGB-D camera measuring wall faces as lines `(rho, phi)` (thesis 4.6.1); defaults: Table 4.5.",
        shape: Shape::Fields(&[
            Field::with_default(
                "sda",
                "sensor.sda",
                "",
                "(r_min_m: 0.8, r_max_m: 2.5, aperture_rad: 1.0471975511965976)",
                "Where walls are seen, in the camera frame (default r = 0.8 m, R = 2.5 m, alpha = pi/3).",
            ),
            Field::with_default(
                "mount",
                "sensor.mount",
                "",
                "(x_m: 0.8, y_m: 0.0, theta_rad: 0.0)",
                "Pose of the camera on the body (default 0.8 m ahead of the rear axle, looking forward).",
            ),
            Field::with_default(
                "sigma_rho_m",
                "number",
                "m",
                "0.05",
                "Standard deviation of `rho`, the distance to the wall's line (> 0).",
            ),
            Field::with_default(
                "sigma_phi_rad",
                "number",
                "rad",
                "0.17",
                "Standard deviation of `phi`, the wall's direction (> 0).",
            ),
        ]),
    };

    /// Thesis Table 4.5: r = 0.8 m, R = 2.5 m, alpha = pi/3, sigma_rho = 50 mm,
    /// sigma_phi = 0.17 rad, mounted at [`FRIWALK_CAMERA_MOUNT`] (the thesis gives no offset).
    pub fn table_4_5() -> Self {
        Self {
            sda: Sda { r_min_m: 0.8, r_max_m: 2.5, aperture_rad: PI / 3.0 },
            mount: FRIWALK_CAMERA_MOUNT,
            sigma_rho_m: 0.05,
            sigma_phi_rad: 0.17,
        }
    }

    /// Checks the SDA, the mount and that both standard deviations are finite and > 0 (a zero
    /// noise would make an EKF innovation covariance singular).
    pub fn validate(&self) -> Result<(), ParamError> {
        self.sda.validate().map_err(|e| e.nested("sda"))?;
        self.mount.validate().map_err(|e| e.nested("mount"))?;
        positive("sigma_rho_m", self.sigma_rho_m)?;
        positive("sigma_phi_rad", self.sigma_phi_rad)
    }

    /// The wall faces a body at `body` sees (see the module docs for which faces and when),
    /// in map order: walls first (each as its four faces), then polygon obstacles. Each face is
    /// returned whole; only its line enters the measurement.
    pub fn visible_walls(&self, world: &World, body: &Pose) -> Vec<WallLine> {
        self.visible_walls_in(world, &WallFaces::new(world), body)
    }

    /// [`RgbdCamera::visible_walls`] with the faces of `world` computed once ([`WallFaces::new`]
    /// of the same world) for callers that ask at many poses.
    pub fn visible_walls_in(&self, world: &World, faces: &WallFaces, body: &Pose) -> Vec<WallLine> {
        let mut out: Vec<WallLine> = Vec::new();
        let cam = self.mount.camera_pose(body);
        if !cam.is_finite() {
            return out;
        }
        let frame = CameraFrame::new(&cam);
        let bounds = self.sda.world_bounds(&cam);
        let origin = cam.position();
        for &Face { line: face, lo, hi } in &faces.faces {
            if hi[0] < bounds.min[0] || lo[0] > bounds.max[0] || hi[1] < bounds.min[1] || lo[1] > bounds.max[1] {
                continue;
            }
            // Back faces (and faces seen exactly edge-on) show no surface to the camera.
            if face.signed_distance(origin) <= SDA_TOLERANCE_M {
                continue;
            }
            let Some((t0, t1)) = self.clip(frame.to_local(face.a), frame.to_local(face.b)) else { continue };
            let at = |t: f64| [face.a[0] + t * (face.b[0] - face.a[0]), face.a[1] + t * (face.b[1] - face.a[1])];
            if !LOS_SAMPLES.iter().any(|f| world.line_of_sight(origin, at(t0 + f * (t1 - t0)))) {
                continue;
            }
            let same_line = |o: &WallLine| {
                let (u, v) = (face.unit(), o.unit());
                let cross = u[0] * v[1] - u[1] * v[0];
                let dot = u[0] * v[0] + u[1] * v[1];
                dot > 0.0 && cross.abs() < COLLINEAR_TOL && o.signed_distance(face.a).abs() < COLLINEAR_TOL
            };
            if !out.iter().any(same_line) {
                out.push(face);
            }
        }
        out
    }

    /// The part `[t0, t1]` of the camera-frame segment `a + t (b - a)`, `t` in [0, 1], inside
    /// the SDA (Liang-Barsky against its four half-planes); `None` if it is shorter than
    /// [`SDA_TOLERANCE_M`].
    fn clip(&self, a: [f64; 2], b: [f64; 2]) -> Option<(f64, f64)> {
        let s = (self.sda.aperture_rad / 2.0).tan();
        // Each half-plane as f(p) <= 0.
        let planes: [&dyn Fn([f64; 2]) -> f64; 4] =
            [&|p| self.sda.r_min_m - p[0], &|p| p[0] - self.sda.r_max_m, &|p| p[1] - p[0] * s, &|p| -p[1] - p[0] * s];
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for f in planes {
            let (fa, fb) = (f(a), f(b));
            match (fa > 0.0, fb > 0.0) {
                (true, true) => return None,
                (false, false) => {}
                (true, false) => t0 = t0.max(fa / (fa - fb)),
                (false, true) => t1 = t1.min(fa / (fa - fb)),
            }
        }
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        ((t1 - t0) * len > SDA_TOLERANCE_M).then_some((t0, t1))
    }

    /// The measurement model of a set of visible walls:
    /// `z = [rho_1, phi_1, rho_2, phi_2, ...]`.
    pub fn model(&self, walls: &[WallLine]) -> WallLines {
        WallLines {
            lines: walls.to_vec(),
            mount: self.mount,
            sigma_rho_m: self.sigma_rho_m,
            sigma_phi_rad: self.sigma_phi_rad,
        }
    }

    /// A simulated reading of `walls` from a body at `truth`: `h(p) + eta`,
    /// `eta ~ N(0, diag(sigma_rho^2, sigma_phi^2, ...))`, `phi` re-wrapped to (-pi/2, pi/2].
    /// `rho` is not clamped at 0, so the reading stays exactly the Gaussian the filter assumes.
    /// Draws two standard normals per wall.
    pub fn measure<R: rand::Rng + ?Sized>(&self, walls: &[WallLine], truth: &Pose, rng: &mut R) -> DVector<f64> {
        let cam = self.mount.camera_pose(truth);
        let mut z = DVector::zeros(2 * walls.len());
        for (i, w) in walls.iter().enumerate() {
            let (rho, phi) = w.rho_phi(&cam);
            let (e_rho, e_phi): (f64, f64) = (StandardNormal.sample(rng), StandardNormal.sample(rng));
            z[2 * i] = rho + self.sigma_rho_m * e_rho;
            z[2 * i + 1] = wrap_line_angle(phi + self.sigma_phi_rad * e_phi);
        }
        z
    }
}

/// The line measurements of a set of walls as a [`MeasurementModel`] of the body pose:
/// `z = [rho_1, phi_1, ...]`, noise `diag(sigma_rho^2, sigma_phi^2, ...)`, `phi` residuals and
/// means taken modulo pi.
#[derive(Clone, Debug, PartialEq)]
pub struct WallLines {
    lines: Vec<WallLine>,
    mount: CameraMount,
    sigma_rho_m: f64,
    sigma_phi_rad: f64,
}

impl WallLines {
    /// The measured faces, in the order of `z`.
    pub fn lines(&self) -> &[WallLine] {
        &self.lines
    }

    /// Number of lines (`dim() / 2`).
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// True when no line is measured.
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    /// The camera pose for the body state `[x, y, theta]` (heading not wrapped: only its sine,
    /// cosine and wrapped differences are used).
    fn camera(&self, state: &Vector3<f64>) -> Pose {
        let (s, c) = state[2].sin_cos();
        let m = &self.mount;
        Pose {
            x_m: state[0] + c * m.x_m - s * m.y_m,
            y_m: state[1] + s * m.x_m + c * m.y_m,
            theta_rad: state[2] + m.theta_rad,
        }
    }
}

impl MeasurementModel for WallLines {
    fn dim(&self) -> usize {
        2 * self.lines.len()
    }

    fn predict(&self, state: &Vector3<f64>) -> DVector<f64> {
        let cam = self.camera(state);
        let mut z = DVector::zeros(self.dim());
        for (i, w) in self.lines.iter().enumerate() {
            let (rho, phi) = w.rho_phi(&cam);
            z[2 * i] = rho;
            z[2 * i + 1] = phi;
        }
        z
    }

    /// `rho = |u_y (c_x - a_x) - u_x (c_y - a_y)|` with the camera position
    /// `c = p + Rot(theta) m`, so `d rho / d(x, y) = sign * (u_y, -u_x)` and
    /// `d rho / d theta = sign * (u_y dc_x/dtheta - u_x dc_y/dtheta)`; `phi = psi - theta -
    /// theta_r` gives `d phi / d theta = -1`. On the line itself (`rho = 0`) the sign is taken
    /// as +1, the one-sided derivative from the outward side the face is seen from.
    fn jacobian(&self, state: &Vector3<f64>) -> DMatrix<f64> {
        let cam = self.camera(state);
        let (s, c) = state[2].sin_cos();
        let m = &self.mount;
        let dcx = -s * m.x_m - c * m.y_m;
        let dcy = c * m.x_m - s * m.y_m;
        let mut j = DMatrix::zeros(self.dim(), 3);
        for (i, w) in self.lines.iter().enumerate() {
            let u = w.unit();
            let sign = if w.signed_distance(cam.position()) < 0.0 { -1.0 } else { 1.0 };
            j[(2 * i, 0)] = sign * u[1];
            j[(2 * i, 1)] = -sign * u[0];
            j[(2 * i, 2)] = sign * (u[1] * dcx - u[0] * dcy);
            j[(2 * i + 1, 2)] = -1.0;
        }
        j
    }

    fn noise_covariance(&self) -> DMatrix<f64> {
        let (vr, vp) = (self.sigma_rho_m.powi(2), self.sigma_phi_rad.powi(2));
        DMatrix::from_diagonal(&DVector::from_fn(self.dim(), |k, _| if k % 2 == 0 { vr } else { vp }))
    }

    fn residual(&self, a: &DVector<f64>, b: &DVector<f64>) -> DVector<f64> {
        let mut r = a - b;
        for k in (1..r.len()).step_by(2) {
            r[k] = wrap_line_angle(r[k]);
        }
        r
    }

    /// `rho` components averaged linearly; `phi` components by the circular mean of the doubled
    /// angles (a line direction is defined modulo pi), halved back.
    fn mean(&self, points: &[DVector<f64>], weights: &[f64]) -> DVector<f64> {
        let mut m = DVector::zeros(self.dim());
        for i in 0..self.lines.len() {
            let (mut rho, mut s, mut c) = (0.0, 0.0, 0.0);
            for (p, w) in points.iter().zip(weights) {
                rho += w * p[2 * i];
                s += w * (2.0 * p[2 * i + 1]).sin();
                c += w * (2.0 * p[2 * i + 1]).cos();
            }
            m[2 * i] = rho;
            m[2 * i + 1] = wrap_line_angle(s.atan2(c) / 2.0);
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_angle_wrapping() {
        assert_eq!(wrap_line_angle(PI / 2.0), PI / 2.0);
        assert!((wrap_line_angle(-PI / 2.0) - PI / 2.0).abs() < 1e-15);
        assert!((wrap_line_angle(PI - 0.1) + 0.1).abs() < 1e-15);
        assert!((wrap_line_angle(3.0) - (3.0 - PI)).abs() < 1e-15);
        assert!((wrap_line_angle(0.3) - 0.3).abs() < 1e-15);
    }

    #[test]
    fn rho_phi_of_a_horizontal_face() {
        // The lower face of a wall above y = 1 runs along +x (solid on its left).
        let face = WallLine { a: [-5.0, 1.0], b: [5.0, 1.0] };
        let (rho, phi) = face.rho_phi(&Pose::new(0.0, 0.25, 0.2));
        assert!((rho - 0.75).abs() < 1e-12);
        // Direction 0, camera heading 0.2.
        assert!((phi + 0.2).abs() < 1e-12);
        // The reversed face is the same line: same rho, direction pi - 0.2 wraps to -0.2.
        let (rho_r, phi_r) = WallLine { a: face.b, b: face.a }.rho_phi(&Pose::new(0.0, 0.25, 0.2));
        assert!((rho_r - 0.75).abs() < 1e-12 && (phi_r + 0.2).abs() < 1e-12);
        assert!(face.signed_distance([0.0, 0.25]) > 0.0, "camera below the face is on its outward side");
    }

    #[test]
    fn clip_keeps_the_part_in_the_sda() {
        let cam = RgbdCamera { sda: Sda { r_min_m: 1.0, r_max_m: 2.0, aperture_rad: PI / 2.0 }, ..Default::default() };
        // Segment along the optical axis from x = 0 to 4: inside for x in [1, 2].
        let (t0, t1) = cam.clip([0.0, 0.0], [4.0, 0.0]).expect("crosses the SDA");
        assert!((t0 - 0.25).abs() < 1e-12 && (t1 - 0.5).abs() < 1e-12);
        // Crossing at x = 1.5 from y = -3 to 3: inside for |y| <= 1.5.
        let (t0, t1) = cam.clip([1.5, -3.0], [1.5, 3.0]).expect("crosses the SDA");
        assert!((t0 - 0.25).abs() < 1e-12 && (t1 - 0.75).abs() < 1e-12);
        assert!(cam.clip([3.0, -1.0], [3.0, 1.0]).is_none(), "beyond R");
        assert!(cam.clip([1.5, 2.0], [1.9, 2.0]).is_none(), "outside the aperture");
    }

    #[test]
    fn validation_names_the_field() {
        assert_eq!(RgbdCamera::table_4_5().validate(), Ok(()));
        let bad = RgbdCamera { sigma_rho_m: 0.0, ..RgbdCamera::table_4_5() };
        assert_eq!(bad.validate().unwrap_err().field, "sigma_rho_m");
        let bad = RgbdCamera { sigma_phi_rad: f64::NAN, ..RgbdCamera::table_4_5() };
        assert_eq!(bad.validate().unwrap_err().field, "sigma_phi_rad");
        let mut bad = RgbdCamera::table_4_5();
        bad.sda.r_max_m = 0.5;
        let e = bad.validate().unwrap_err();
        assert_eq!(e.field, "sda.r_min_m");
        assert!(e.message.starts_with("r_min_m must be < r_max_m"));
    }

    #[test]
    fn residual_and_mean_work_modulo_pi() {
        let m = RgbdCamera::table_4_5().model(&[WallLine { a: [0.0, 0.0], b: [1.0, 0.0] }]);
        let a = DVector::from_vec(vec![1.0, 1.5]);
        let b = DVector::from_vec(vec![0.5, -1.5]);
        let r = m.residual(&a, &b);
        assert!((r[0] - 0.5).abs() < 1e-15 && (r[1] - (3.0 - PI)).abs() < 1e-12);
        // Two readings of nearly the same vertical line, on both sides of the wrap.
        let mean = m.mean(&[a.clone(), DVector::from_vec(vec![2.0, -1.5])], &[0.5, 0.5]);
        assert!((mean[0] - 1.5).abs() < 1e-15);
        assert!((wrap_line_angle(mean[1] - PI / 2.0)).abs() < 1e-12, "{}", mean[1]);
    }
}
