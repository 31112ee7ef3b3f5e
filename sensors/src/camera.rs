//! The ArUco landmark camera (thesis 4.1.2): a trapezoidal sensor detection area (SDA, Fig. 4.2)
//! in front of a camera mounted on the body, line-of-sight visibility of floor landmarks, the
//! pose-fix measurement `z = p + eta`, `eta ~ N(0, N)` (4.3), and missed detections (4.6.2).
//!
//! Visibility is the hot path of landmark placement (every pose of thousands of paths against
//! thousands of candidates), so landmarks are looked up in a [`LandmarkIndex`], a uniform grid
//! built once, and only the cells under the SDA's bounding box are tested.

use locus_worlds::{Bounds, Pose, World, wrap_angle};
use nalgebra::{DVector, Matrix3, Vector3};
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::PoseFix;
use crate::params::{ParamError, finite, non_negative, positive};
use crate::reference::{Field, Section, Shape};

/// Points this close (metres) outside the SDA still count as inside, so that the corners and
/// edges computed in floating point belong to it. Same value as the world's boundary tolerance:
/// far below any physical size, far above the rounding of coordinates of a few hundred metres.
pub const SDA_TOLERANCE_M: f64 = 1e-9;

/// Where the FriWalk's front camera sits: 0.8 m ahead of the rear axle on the centre line,
/// looking forward (the thesis does not tabulate it; chosen for a rollator-sized walker), used
/// by every preset here.
pub const FRIWALK_CAMERA_MOUNT: CameraMount = CameraMount { x_m: 0.8, y_m: 0.0, theta_rad: 0.0 };

/// A camera pose split into what the containment test needs, computed once per query.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CameraFrame {
    x_m: f64,
    y_m: f64,
    cos: f64,
    sin: f64,
}

impl CameraFrame {
    pub(crate) fn new(cam: &Pose) -> Self {
        let (sin, cos) = cam.theta_rad.sin_cos();
        Self { x_m: cam.x_m, y_m: cam.y_m, cos, sin }
    }

    /// A world point in the camera frame (x forward, y left).
    pub(crate) fn to_local(self, p: [f64; 2]) -> [f64; 2] {
        let (dx, dy) = (p[0] - self.x_m, p[1] - self.y_m);
        [self.cos * dx + self.sin * dy, -self.sin * dx + self.cos * dy]
    }

    /// A camera-frame point in the world frame.
    pub(crate) fn to_world(self, p: [f64; 2]) -> [f64; 2] {
        [self.x_m + self.cos * p[0] - self.sin * p[1], self.y_m + self.sin * p[0] + self.cos * p[1]]
    }
}

/// Trapezoidal sensor detection area (thesis Fig. 4.2) in the camera frame (x forward): points
/// with `r_min_m <= x <= r_max_m` and `|y| <= x * tan(aperture_rad / 2)`.
///
/// The far edge is straight (`x = r_max_m`), as in the trapezoid the thesis fits to the
/// measured detections (Fig. 4.9b), not a circular arc.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sda {
    /// Minimum detection range `r` along the optical axis, metres.
    pub r_min_m: f64,
    /// Maximum detection range `R` along the optical axis, metres.
    pub r_max_m: f64,
    /// Full aperture angle `alpha`, radians, in (0, pi).
    pub aperture_rad: f64,
}

impl Sda {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "sensor.sda",
        about: "A camera's sensor detection area: a trapezoid in the camera frame, x forward (thesis Fig. 4.2).",
        shape: Shape::Fields(&[
            Field::required("r_min_m", "number", "m", "Nearest detection distance `r` along the optical axis, >= 0."),
            Field::required(
                "r_max_m",
                "number",
                "m",
                "Farthest detection distance `R` (a straight far edge), > r_min_m.",
            ),
            Field::required("aperture_rad", "number", "rad", "Full aperture angle `alpha`, in (0, pi)."),
        ]),
    };

    /// Checks `0 <= r_min_m < r_max_m` (finite) and `0 < aperture_rad < pi`.
    pub fn validate(&self) -> Result<(), ParamError> {
        non_negative("r_min_m", self.r_min_m)?;
        positive("r_max_m", self.r_max_m)?;
        if self.r_min_m >= self.r_max_m {
            return Err(ParamError::new(
                "r_min_m",
                format!("r_min_m must be < r_max_m, got r_min_m = {} and r_max_m = {}", self.r_min_m, self.r_max_m),
            ));
        }
        let a = self.aperture_rad;
        if !(a.is_finite() && a > 0.0 && a < std::f64::consts::PI) {
            return Err(ParamError::new("aperture_rad", format!("must be in (0, pi) rad, got {a}")));
        }
        Ok(())
    }

    /// `tan(aperture / 2)`: the half-width of the SDA per metre of range.
    fn half_slope(&self) -> f64 {
        (self.aperture_rad / 2.0).tan()
    }

    /// The containment test with `tan(aperture / 2)` precomputed.
    fn contains_local_with(&self, p: [f64; 2], half_slope: f64) -> bool {
        p[0] >= self.r_min_m - SDA_TOLERANCE_M
            && p[0] <= self.r_max_m + SDA_TOLERANCE_M
            && p[1].abs() <= p[0] * half_slope + SDA_TOLERANCE_M
    }

    /// Whether `p_cam` (camera frame, x forward, y left) lies in the SDA, boundary included
    /// (within [`SDA_TOLERANCE_M`]).
    pub fn contains_local(&self, p_cam: [f64; 2]) -> bool {
        self.contains_local_with(p_cam, self.half_slope())
    }

    /// The four corners in the camera frame, counter-clockwise from the near right one.
    pub fn local_polygon(&self) -> [[f64; 2]; 4] {
        let t = self.half_slope();
        let (r, big_r) = (self.r_min_m, self.r_max_m);
        [[r, -r * t], [big_r, -big_r * t], [big_r, big_r * t], [r, r * t]]
    }

    /// The four corners in the world frame for a camera at `cam` (x, y, heading),
    /// counter-clockwise from the near right one.
    pub fn world_polygon(&self, cam: &Pose) -> [[f64; 2]; 4] {
        let frame = CameraFrame::new(cam);
        self.local_polygon().map(|p| frame.to_world(p))
    }

    /// Whether the world point `p_world` lies in the SDA of a camera at `cam`.
    pub fn contains(&self, cam: &Pose, p_world: [f64; 2]) -> bool {
        self.contains_local(CameraFrame::new(cam).to_local(p_world))
    }

    /// Radius of the largest circle inside the trapezoid (used to size candidate lattices), and
    /// its centre's x in the camera frame (the centre lies on the optical axis, y = 0).
    ///
    /// For a centre `(c, 0)` the distances to the near edge, far edge and sides are `c - r`,
    /// `R - c` and `c sin(alpha / 2)`. The smallest of them is maximal where the decreasing
    /// `R - c` meets the smaller of the two increasing ones, i.e. at the later of the two
    /// crossings: `c = max(R / (1 + sin(alpha / 2)), (r + R) / 2)`, radius `R - c`. The optimum
    /// is on the axis because the trapezoid is symmetric and the inscribed radius is concave.
    pub fn inscribed_circle(&self) -> (f64, f64) {
        let s = (self.aperture_rad / 2.0).sin();
        let c = (self.r_max_m / (1.0 + s)).max((self.r_min_m + self.r_max_m) / 2.0);
        (self.r_max_m - c, c)
    }

    /// Axis-aligned bounding box of [`Sda::world_polygon`] (for spatial queries).
    pub fn world_bounds(&self, cam: &Pose) -> Bounds {
        let poly = self.world_polygon(cam);
        let mut b = Bounds { min: poly[0], max: poly[0] };
        for p in &poly[1..] {
            b.min = [b.min[0].min(p[0]), b.min[1].min(p[1])];
            b.max = [b.max[0].max(p[0]), b.max[1].max(p[1])];
        }
        b
    }
}

/// A camera's pose on the body: offset `(x_m, y_m)` and yaw `theta_rad` in the body frame B
/// (x forward, y left). `Default` is the body origin, looking forward.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraMount {
    /// Forward offset from the body origin (mid-point of the rear axle), metres.
    pub x_m: f64,
    /// Leftward offset from the body origin, metres.
    pub y_m: f64,
    /// Yaw of the optical axis relative to the body x axis, radians.
    pub theta_rad: f64,
}

impl CameraMount {
    /// Its section of the experiment reference. The defaults are those of a mount written
    /// `mount: (...)`; an omitted `mount` is the camera's own (see `sensor.aruco`).
    pub const REFERENCE: Section = Section {
        name: "sensor.mount",
        about: "Where a camera sits on the body: offset and yaw in the body frame (x forward, y left).",
        shape: Shape::Fields(&[
            Field::with_default(
                "x_m",
                "number",
                "m",
                "0.0",
                "Forward offset from the body origin (mid-point of the rear axle).",
            ),
            Field::with_default("y_m", "number", "m", "0.0", "Leftward offset from the body origin."),
            Field::with_default(
                "theta_rad",
                "number",
                "rad",
                "0.0",
                "Yaw of the optical axis relative to the body's x axis.",
            ),
        ]),
    };

    /// Checks that every field is finite.
    pub fn validate(&self) -> Result<(), ParamError> {
        finite("x_m", self.x_m)?;
        finite("y_m", self.y_m)?;
        finite("theta_rad", self.theta_rad)
    }

    /// The world pose of the camera when the body is at `body` (heading wrapped to (-pi, pi]).
    pub fn camera_pose(&self, body: &Pose) -> Pose {
        let (s, c) = body.theta_rad.sin_cos();
        Pose::new(
            body.x_m + c * self.x_m - s * self.y_m,
            body.y_m + s * self.x_m + c * self.y_m,
            body.theta_rad + self.theta_rad,
        )
    }
}

/// The covariance `N` (thesis (4.3)) of a landmark pose fix `[x, y, theta]`, as its six
/// distinct entries in SI units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseCovariance {
    /// Variance of x, m^2.
    pub sigma_x2_m2: f64,
    /// Variance of y, m^2.
    pub sigma_y2_m2: f64,
    /// Variance of theta, rad^2.
    pub sigma_theta2_rad2: f64,
    /// Covariance of x and y, m^2.
    pub sigma_xy_m2: f64,
    /// Covariance of x and theta, m*rad.
    pub sigma_xtheta_m_rad: f64,
    /// Covariance of y and theta, m*rad.
    pub sigma_ytheta_m_rad: f64,
}

impl PoseCovariance {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "sensor.covariance",
        about: "The covariance `N` of a landmark pose fix `[x, y, theta]` (thesis (4.3)): its six distinct entries.",
        shape: Shape::Fields(&[
            Field::required("sigma_x2_m2", "number", "m^2", "Variance of x."),
            Field::required("sigma_y2_m2", "number", "m^2", "Variance of y."),
            Field::required("sigma_theta2_rad2", "number", "rad^2", "Variance of theta."),
            Field::required("sigma_xy_m2", "number", "m^2", "Covariance of x and y."),
            Field::required("sigma_xtheta_m_rad", "number", "m*rad", "Covariance of x and theta."),
            Field::required("sigma_ytheta_m_rad", "number", "m*rad", "Covariance of y and theta."),
        ]),
    };

    /// Thesis Table 4.4 (measured on the FriWalk) in SI: 34 cm^2, 30 cm^2, 0.001 rad^2,
    /// -2 mm^2, -1 mm*mrad, -8 mm*mrad.
    pub fn table_4_4() -> Self {
        Self {
            sigma_x2_m2: 34e-4,
            sigma_y2_m2: 30e-4,
            sigma_theta2_rad2: 1e-3,
            sigma_xy_m2: -2e-6,
            sigma_xtheta_m_rad: -1e-6,
            sigma_ytheta_m_rad: -8e-6,
        }
    }

    /// Thesis Table 4.2 (simulations) in SI: 25 cm^2, 30 cm^2, 0.001 rad^2, no correlation.
    pub fn table_4_2() -> Self {
        Self {
            sigma_x2_m2: 25e-4,
            sigma_y2_m2: 30e-4,
            sigma_theta2_rad2: 1e-3,
            sigma_xy_m2: 0.0,
            sigma_xtheta_m_rad: 0.0,
            sigma_ytheta_m_rad: 0.0,
        }
    }

    /// The symmetric matrix `N`, rows and columns ordered `[x, y, theta]`.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.sigma_x2_m2,
            self.sigma_xy_m2,
            self.sigma_xtheta_m_rad,
            self.sigma_xy_m2,
            self.sigma_y2_m2,
            self.sigma_ytheta_m_rad,
            self.sigma_xtheta_m_rad,
            self.sigma_ytheta_m_rad,
            self.sigma_theta2_rad2,
        )
    }

    /// Checks that `N` is a covariance: finite, symmetric (by construction) and positive
    /// semi-definite. A negative variance or a covariance larger than the geometric mean of its
    /// two variances names that field; a matrix whose pairs are fine but whose three
    /// correlations are inconsistent is reported as field `matrix`.
    pub fn validate(&self) -> Result<(), ParamError> {
        non_negative("sigma_x2_m2", self.sigma_x2_m2)?;
        non_negative("sigma_y2_m2", self.sigma_y2_m2)?;
        non_negative("sigma_theta2_rad2", self.sigma_theta2_rad2)?;
        let pairs = [
            ("sigma_xy_m2", self.sigma_xy_m2, "sigma_x2_m2", self.sigma_x2_m2, "sigma_y2_m2", self.sigma_y2_m2),
            (
                "sigma_xtheta_m_rad",
                self.sigma_xtheta_m_rad,
                "sigma_x2_m2",
                self.sigma_x2_m2,
                "sigma_theta2_rad2",
                self.sigma_theta2_rad2,
            ),
            (
                "sigma_ytheta_m_rad",
                self.sigma_ytheta_m_rad,
                "sigma_y2_m2",
                self.sigma_y2_m2,
                "sigma_theta2_rad2",
                self.sigma_theta2_rad2,
            ),
        ];
        for (name, cov, na, va, nb, vb) in pairs {
            finite(name, cov)?;
            let bound = (va * vb).sqrt();
            // A relative 1e-12 slack accepts perfectly correlated pairs written in decimal.
            if cov.abs() > bound * (1.0 + 1e-12) {
                return Err(ParamError::new(
                    name,
                    format!(
                        "|{name}| must be <= sqrt({na} * {nb}) = {bound} for N to be positive semi-definite, got {cov}"
                    ),
                ));
            }
        }
        // Scale-free check of the whole matrix: the correlation matrix D^-1 N D^-1 must be PSD.
        // Variances of 0 keep a unit scale; their row is then 0 (the pair checks above).
        let n = self.matrix();
        let d = Vector3::from_fn(|i, _| if n[(i, i)] > 0.0 { n[(i, i)].sqrt() } else { 1.0 });
        let corr = Matrix3::from_fn(|i, j| n[(i, j)] / (d[i] * d[j]));
        let min_eig = corr.symmetric_eigenvalues().min();
        if min_eig < -1e-9 {
            return Err(ParamError::new(
                "matrix",
                format!(
                    "N = {:?} (row-major) is not positive semi-definite: the correlations of x-y, x-theta and \
                     y-theta are inconsistent (smallest eigenvalue of the correlation matrix {min_eig:.3e}); reduce \
                     |sigma_xy_m2|, |sigma_xtheta_m_rad| or |sigma_ytheta_m_rad|",
                    n.transpose().as_slice()
                ),
            ));
        }
        Ok(())
    }

    /// A factor `L` with `L L^T = N`: Cholesky when `N` is positive definite, else the
    /// symmetric square root with negative rounding-level eigenvalues clamped to 0.
    fn factor(&self) -> Matrix3<f64> {
        let n = self.matrix();
        if let Some(ch) = n.cholesky() {
            return ch.l();
        }
        let eig = n.symmetric_eigen();
        let sqrt = eig.eigenvalues.map(|l| l.max(0.0).sqrt());
        eig.eigenvectors * Matrix3::from_diagonal(&sqrt)
    }
}

/// A uniform grid over landmark (or candidate) points, built once and queried by rectangle.
///
/// Cells are stored compactly (CSR: one offset per cell, then the point indices cell by cell),
/// so a query touches only the cells under the rectangle and the points inside them.
#[derive(Clone, Debug)]
pub struct LandmarkIndex {
    points: Vec<[f64; 2]>,
    origin: [f64; 2],
    cell_m: f64,
    nx: usize,
    ny: usize,
    /// `cell_start[c]..cell_start[c + 1]` are the entries of cell `c = iy * nx + ix` in `items`.
    cell_start: Vec<u32>,
    items: Vec<u32>,
    /// The same points in cells [`FINE_SPLIT`] times smaller, for
    /// [`LandmarkIndex::for_each_close`] (`None` when that grid would be too large).
    fine: Option<FineGrid>,
}

/// How many times smaller (per axis) the cells of the fine grid are: a camera's SDA spans
/// several of them, so a query visits about its own area instead of whole cells around it.
const FINE_SPLIT: f64 = 4.0;

/// A second grid over the points, each entry carrying its point and its cell in the main grid.
#[derive(Clone, Debug)]
struct FineGrid {
    cell_m: f64,
    nx: usize,
    ny: usize,
    cell_start: Vec<u32>,
    items: Vec<FineItem>,
}

#[derive(Clone, Copy, Debug, Default)]
struct FineItem {
    index: u32,
    /// Column and row of the point's cell in the main grid.
    cell: [u32; 2],
    point: [f64; 2],
}

/// The cells `lo..=hi` of a grid axis (`n` cells of side `cell` from `origin`) that the interval
/// `[lo_m, hi_m]` overlaps; `None` when none (or for NaN bounds).
#[inline]
fn cell_range(lo_m: f64, hi_m: f64, origin: f64, cell: f64, n: usize) -> Option<(usize, usize)> {
    let (a, b) = ((lo_m - origin) / cell, (hi_m - origin) / cell);
    // Written so that a NaN bound (a NaN rectangle) also fails.
    let overlaps = b >= 0.0 && a < n as f64;
    if !overlaps {
        return None;
    }
    Some((a.max(0.0) as usize, (b as usize).min(n - 1)))
}

/// Counting sort of `(cell, item)` entries into `n_cells` cells: `(cell_start, items)`, the
/// items of cell `c` at `items[cell_start[c]..cell_start[c + 1]]` in entry order.
fn bucket<T: Copy + Default>(n_cells: usize, entries: impl Iterator<Item = (usize, T)> + Clone) -> (Vec<u32>, Vec<T>) {
    let mut cell_start = vec![0u32; n_cells + 1];
    for (c, _) in entries.clone() {
        cell_start[c + 1] += 1;
    }
    for c in 0..n_cells {
        cell_start[c + 1] += cell_start[c];
    }
    let mut fill = cell_start.clone();
    let mut items = vec![T::default(); cell_start[n_cells] as usize];
    for (c, item) in entries {
        items[fill[c] as usize] = item;
        fill[c] += 1;
    }
    (cell_start, items)
}

impl LandmarkIndex {
    /// Indexes `points` in square cells of side `cell_m` (about the SDA's inscribed diameter
    /// is a good choice). A non-finite or non-positive `cell_m` is replaced by the side giving
    /// about one point per cell; a cell so small that the grid would have more than
    /// `max(4 * points, 65536)` cells is enlarged (doubled until it fits), so no input can
    /// exhaust memory. Non-finite points are kept (their indices stay valid) but never found.
    /// Only the first `u32::MAX` points are indexed.
    pub fn new(points: &[[f64; 2]], cell_m: f64) -> Self {
        let points: Vec<[f64; 2]> = points.iter().take(u32::MAX as usize).copied().collect();
        let finite = || points.iter().enumerate().filter(|(_, p)| p[0].is_finite() && p[1].is_finite());
        let (mut min, mut max) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        let mut count = 0usize;
        for (_, p) in finite() {
            count += 1;
            min = [min[0].min(p[0]), min[1].min(p[1])];
            max = [max[0].max(p[0]), max[1].max(p[1])];
        }
        if count == 0 {
            let cell = if cell_m.is_finite() && cell_m > 0.0 { cell_m } else { 1.0 };
            return Self {
                points,
                origin: [0.0; 2],
                cell_m: cell,
                nx: 0,
                ny: 0,
                cell_start: vec![0],
                items: vec![],
                fine: None,
            };
        }
        let extent = [max[0] - min[0], max[1] - min[1]];
        let mut cell = if cell_m.is_finite() && cell_m > 0.0 {
            cell_m
        } else {
            let area = extent[0].max(1e-3) * extent[1].max(1e-3);
            (area / count as f64).sqrt()
        };
        let max_cells = (4 * count).max(1 << 16) as f64;
        let dims = |cell: f64| ((extent[0] / cell).floor() + 1.0, (extent[1] / cell).floor() + 1.0);
        while {
            let (fx, fy) = dims(cell);
            fx * fy > max_cells
        } {
            cell *= 2.0;
        }
        let (fx, fy) = dims(cell);
        let (nx, ny) = (fx as usize, fy as usize);
        // The cell `iy * nx + ix` of side `side` holding `p` in an `nx` x `ny` grid from `min`.
        let cell_in = |p: &[f64; 2], side: f64, nx: usize, ny: usize| {
            let ix = (((p[0] - min[0]) / side) as usize).min(nx - 1);
            let iy = (((p[1] - min[1]) / side) as usize).min(ny - 1);
            iy * nx + ix
        };
        let cell_of = |p: &[f64; 2]| cell_in(p, cell, nx, ny);
        let (cell_start, items) = bucket(nx * ny, finite().map(|(i, p)| (cell_of(p), i as u32)));
        // The fine grid, under the same cap on its cell count.
        let fine_cell = cell / FINE_SPLIT;
        let (ffx, ffy) = dims(fine_cell);
        let fine = (ffx * ffy <= max_cells).then(|| {
            let (fnx, fny) = (ffx as usize, ffy as usize);
            let (start, fine_items) = bucket(
                fnx * fny,
                finite().map(|(i, p)| {
                    let main = cell_of(p);
                    let cell = [(main % nx) as u32, (main / nx) as u32];
                    (cell_in(p, fine_cell, fnx, fny), FineItem { index: i as u32, cell, point: *p })
                }),
            );
            FineGrid { cell_m: fine_cell, nx: fnx, ny: fny, cell_start: start, items: fine_items }
        });
        Self { points, origin: min, cell_m: cell, nx, ny, cell_start, items, fine }
    }

    /// The indexed points, in the order given to [`LandmarkIndex::new`].
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// Number of points (including non-finite ones).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The cell side actually used, metres.
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// Calls `f(index, point)` for every point of every cell overlapping `rect` (a superset of
    /// the points inside it).
    pub fn for_each_near(&self, rect: &Bounds, mut f: impl FnMut(u32, [f64; 2])) {
        if self.nx == 0 {
            return;
        }
        let range = |lo: f64, hi: f64, origin: f64, n: usize| cell_range(lo, hi, origin, self.cell_m, n);
        let Some((x0, x1)) = range(rect.min[0], rect.max[0], self.origin[0], self.nx) else { return };
        let Some((y0, y1)) = range(rect.min[1], rect.max[1], self.origin[1], self.ny) else { return };
        for iy in y0..=y1 {
            let row = iy * self.nx;
            let (s, e) = (self.cell_start[row + x0] as usize, self.cell_start[row + x1 + 1] as usize);
            for &i in &self.items[s..e] {
                f(i, self.points[i as usize]);
            }
        }
    }

    /// Calls `f(index, point)` for some of the points [`LandmarkIndex::for_each_near`] visits
    /// for `rect`, among them every one within `slack_m` of `rect` (per axis): a caller that
    /// only keeps points so close gets the same set, from far fewer candidates (the fine grid's
    /// cells under the widened rectangle, each point kept only if its main cell is one that
    /// `for_each_near` visits). Without a fine grid, or for a `slack_m` that is not finite and
    /// non-negative, this is `for_each_near`.
    pub fn for_each_close(&self, rect: &Bounds, slack_m: f64, mut f: impl FnMut(u32, [f64; 2])) {
        let Some(fine) = self.fine.as_ref().filter(|_| slack_m.is_finite() && slack_m >= 0.0) else {
            return self.for_each_near(rect, f);
        };
        let range = |lo: f64, hi: f64, origin: f64, n: usize| cell_range(lo, hi, origin, self.cell_m, n);
        let Some((x0, x1)) = range(rect.min[0], rect.max[0], self.origin[0], self.nx) else { return };
        let Some((y0, y1)) = range(rect.min[1], rect.max[1], self.origin[1], self.ny) else { return };
        let fine_range = |lo: f64, hi: f64, origin: f64, n: usize| cell_range(lo, hi, origin, fine.cell_m, n);
        let (lo, hi) = ([rect.min[0] - slack_m, rect.min[1] - slack_m], [rect.max[0] + slack_m, rect.max[1] + slack_m]);
        let Some((fx0, fx1)) = fine_range(lo[0], hi[0], self.origin[0], fine.nx) else { return };
        let Some((fy0, fy1)) = fine_range(lo[1], hi[1], self.origin[1], fine.ny) else { return };
        let (x0, x1, y0, y1) = (x0 as u32, x1 as u32, y0 as u32, y1 as u32);
        for iy in fy0..=fy1 {
            let row = iy * fine.nx;
            let (s, e) = (fine.cell_start[row + fx0] as usize, fine.cell_start[row + fx1 + 1] as usize);
            for item in &fine.items[s..e] {
                let [cx, cy] = item.cell;
                if (x0..=x1).contains(&cx) && (y0..=y1).contains(&cy) {
                    f(item.index, item.point);
                }
            }
        }
    }
}

/// ArUco landmark detector (thesis 4.1.2): its SDA, where it sits on the body, the probability
/// `varsigma_f` of missing a landmark in view (4.6.2) and the pose-fix covariance `N` (4.3).
///
/// `Default` is [`ArucoCamera::friwalk`]; in a RON file every field may be omitted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArucoCamera {
    /// Sensor detection area in the camera frame.
    pub sda: Sda,
    /// Pose of the camera on the body.
    pub mount: CameraMount,
    /// Probability `varsigma_f` in [0, 1] that a landmark in view is not detected.
    pub miss_probability: f64,
    /// Covariance `N` of the resulting pose fix.
    pub covariance: PoseCovariance,
}

impl Default for ArucoCamera {
    fn default() -> Self {
        Self::friwalk()
    }
}

impl ArucoCamera {
    /// Its section of the experiment reference; the defaults are [`ArucoCamera::friwalk`].
    pub const REFERENCE: Section = Section {
        name: "sensor.aruco",
        about: "The ArUco landmark camera (thesis 4.1.2); every field defaults to the FriWalk's (Table 4.4).",
        shape: Shape::Fields(&[
            Field::with_default(
                "sda",
                "sensor.sda",
                "",
                "(r_min_m: 1.15, r_max_m: 2.7, aperture_rad: 0.78)",
                "Where landmarks are detected, in the camera frame.",
            ),
            Field::with_default(
                "mount",
                "sensor.mount",
                "",
                "(x_m: 0.8, y_m: 0.0, theta_rad: 0.0)",
                "Pose of the camera on the body (default 0.8 m ahead of the rear axle, looking forward).",
            ),
            Field::with_default(
                "miss_probability",
                "number",
                "",
                "0.0",
                "Probability `varsigma_f` in [0, 1] that a landmark in view is not detected (thesis 4.6.2).",
            ),
            Field::with_default(
                "covariance",
                "sensor.covariance",
                "",
                "(sigma_x2_m2: 0.0034, sigma_y2_m2: 0.003, sigma_theta2_rad2: 0.001, sigma_xy_m2: -0.000002, \
                 sigma_xtheta_m_rad: -0.000001, sigma_ytheta_m_rad: -0.000008)",
                "Covariance `N` of the pose fix a detection gives (Table 4.4).",
            ),
        ]),
    };

    /// The FriWalk's PlayStation Eye as measured in thesis Table 4.4: r = 1.15 m, R = 2.70 m,
    /// alpha = 0.78 rad, `N` of Table 4.4, no missed detections, mounted at
    /// [`FRIWALK_CAMERA_MOUNT`].
    pub fn friwalk() -> Self {
        Self {
            sda: Sda { r_min_m: 1.15, r_max_m: 2.70, aperture_rad: 0.78 },
            mount: FRIWALK_CAMERA_MOUNT,
            miss_probability: 0.0,
            covariance: PoseCovariance::table_4_4(),
        }
    }

    /// The simulated camera of thesis Table 4.2: r = 0, R = 4 m, alpha = pi/2, `N` of
    /// Table 4.2, no missed detections, mounted at [`FRIWALK_CAMERA_MOUNT`].
    pub fn table_4_2() -> Self {
        Self {
            sda: Sda { r_min_m: 0.0, r_max_m: 4.0, aperture_rad: std::f64::consts::FRAC_PI_2 },
            mount: FRIWALK_CAMERA_MOUNT,
            miss_probability: 0.0,
            covariance: PoseCovariance::table_4_2(),
        }
    }

    /// Checks the SDA, the mount, `miss_probability` in [0, 1] and that `N` is a covariance.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.sda.validate().map_err(|e| e.nested("sda"))?;
        self.mount.validate().map_err(|e| e.nested("mount"))?;
        let q = self.miss_probability;
        if !(0.0..=1.0).contains(&q) {
            return Err(ParamError::new("miss_probability", format!("must be in [0, 1], got {q}")));
        }
        self.covariance.validate().map_err(|e| e.nested("covariance"))
    }

    /// Landmarks of `index` inside the SDA of a body at `body` and not hidden by a solid
    /// (`world.line_of_sight(camera position, landmark)`), as ascending indices into
    /// `index.points()`. `out` is cleared first, so one buffer can serve every call.
    pub fn visible(&self, world: &World, index: &LandmarkIndex, body: &Pose, out: &mut Vec<u32>) {
        self.visible_with(index, body, out, |_, origin, p| world.line_of_sight(origin, p));
    }

    /// [`ArucoCamera::visible`] with the line-of-sight test supplied:
    /// `line_of_sight(landmark index, camera position, landmark)` is asked only for landmarks
    /// inside the SDA (e.g. a cache of `World::line_of_sight` for a moving camera).
    pub fn visible_with(
        &self,
        index: &LandmarkIndex,
        body: &Pose,
        out: &mut Vec<u32>,
        mut line_of_sight: impl FnMut(u32, [f64; 2], [f64; 2]) -> bool,
    ) {
        out.clear();
        let cam = self.mount.camera_pose(body);
        if !cam.is_finite() {
            return;
        }
        let frame = CameraFrame::new(&cam);
        let slope = self.sda.half_slope();
        let origin = cam.position();
        // A point the containment test accepts lies within its tolerance of the trapezoid
        // (`SDA_TOLERANCE_M` on x, on y plus `slope` times that on x) up to the round-off of
        // the frame change, so within this of the trapezoid's bounding box: the close points
        // are all the near points the test can accept.
        let scale_m = 1.0 + origin[0].abs() + origin[1].abs() + self.sda.r_max_m.abs();
        let slack_m = 1e3 * SDA_TOLERANCE_M * (2.0 + slope.abs()) + 1e-9 * scale_m;
        index.for_each_close(&self.sda.world_bounds(&cam), slack_m, |i, p| {
            if self.sda.contains_local_with(frame.to_local(p), slope) && line_of_sight(i, origin, p) {
                out.push(i);
            }
        });
        // Cells are visited row by row, so indices come out grouped by cell; sorting gives the
        // same order as a scan of all points.
        out.sort_unstable();
    }

    /// The measurement model of a detection: `h(p) = p` with covariance `N` (thesis (4.3)).
    pub fn model(&self) -> PoseFix {
        PoseFix { covariance: self.covariance.matrix() }
    }

    /// Simulated detection of a landmark in view of a body at `truth`: `None` with probability
    /// `miss_probability`, else the noisy pose `z = p + eta`, `eta ~ N(0, N)`, heading wrapped.
    ///
    /// Always draws one uniform and three standard normals, also on a miss, so that changing
    /// `miss_probability` does not shift the noise of later detections in the same stream.
    pub fn detect<R: rand::Rng + ?Sized>(&self, truth: &Pose, rng: &mut R) -> Option<DVector<f64>> {
        let u: f64 = rng.random();
        let mut w = Vector3::zeros();
        for k in 0..3 {
            w[k] = StandardNormal.sample(rng);
        }
        if u < self.miss_probability {
            return None;
        }
        let eta = self.covariance.factor() * w;
        Some(DVector::from_vec(vec![truth.x_m + eta[0], truth.y_m + eta[1], wrap_angle(truth.theta_rad + eta[2])]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    /// Hand computations below use coordinates of order 1-10 m: rounding is ~1e-15.
    const EXACT: f64 = 1e-12;

    fn close(a: [f64; 2], b: [f64; 2]) -> bool {
        (a[0] - b[0]).abs() < EXACT && (a[1] - b[1]).abs() < EXACT
    }

    #[test]
    fn friwalk_sda_contains_hand_points() {
        let sda = ArucoCamera::friwalk().sda;
        // tan(0.39) = 0.411055..., so at x = 2 the half-width is 0.822110 m.
        let half = 2.0 * 0.39f64.tan();
        assert!((half - 0.822_110).abs() < 1e-6);
        assert!(sda.contains_local([2.0, 0.0]));
        assert!(sda.contains_local([2.0, 0.82]));
        assert!(sda.contains_local([2.0, -0.82]));
        assert!(!sda.contains_local([2.0, 0.83]));
        assert!(!sda.contains_local([1.14, 0.0]), "nearer than r");
        assert!(!sda.contains_local([2.71, 0.0]), "beyond R");
        assert!(!sda.contains_local([-2.0, 0.0]), "behind the camera");
        for c in sda.local_polygon() {
            assert!(sda.contains_local(c), "corner {c:?} belongs to the SDA");
        }
        // 1e-6 outside each corner, along the x and y axes, is out.
        for c in sda.local_polygon() {
            let out_x = [c[0] + if c[0] > 2.0 { 1e-6 } else { -1e-6 }, c[1]];
            let out_y = [c[0], c[1] + 1e-6 * c[1].signum()];
            assert!(!sda.contains_local(out_x) && !sda.contains_local(out_y), "{c:?}");
        }
    }

    #[test]
    fn world_polygon_and_bounds_rotate_with_the_camera() {
        let sda = Sda { r_min_m: 1.0, r_max_m: 3.0, aperture_rad: PI / 2.0 };
        // tan(pi/4) = 1: local corners (1,-1), (3,-3), (3,3), (1,1). Heading pi/2 maps local
        // (x, y) to world (cx - y, cy + x).
        let cam = Pose::new(1.0, 2.0, PI / 2.0);
        let poly = sda.world_polygon(&cam);
        let want = [[2.0, 3.0], [4.0, 5.0], [-2.0, 5.0], [0.0, 3.0]];
        for (p, w) in poly.iter().zip(want) {
            assert!(close(*p, w), "{p:?} vs {w:?}");
        }
        let b = sda.world_bounds(&cam);
        assert!(close(b.min, [-2.0, 3.0]) && close(b.max, [4.0, 5.0]), "{b:?}");
        assert!(sda.contains(&cam, [1.0, 4.0]));
        assert!(!sda.contains(&cam, [3.0, 2.0]));
    }

    #[test]
    fn mount_maps_body_to_camera() {
        let m = CameraMount { x_m: 0.8, y_m: 0.1, theta_rad: 0.2 };
        let c = m.camera_pose(&Pose::new(1.0, 2.0, PI / 2.0));
        assert!(close(c.position(), [0.9, 2.8]) && (c.theta_rad - (PI / 2.0 + 0.2)).abs() < EXACT);
        assert_eq!(CameraMount::default().camera_pose(&Pose::new(1.0, 2.0, 0.3)), Pose::new(1.0, 2.0, 0.3));
    }

    /// Largest min-distance to the four edge lines over a grid of `h` spacing: the inscribed
    /// radius is 1-Lipschitz, so the grid maximum is within `h / sqrt(2)` below the true one.
    fn brute_inscribed(sda: &Sda, h: f64) -> f64 {
        let (t, s, c) = (sda.half_slope(), (sda.aperture_rad / 2.0).sin(), (sda.aperture_rad / 2.0).cos());
        let mut best = 0.0f64;
        let nx = ((sda.r_max_m - sda.r_min_m) / h) as usize;
        let ny = (2.0 * sda.r_max_m * t / h) as usize;
        for i in 0..=nx {
            let x = sda.r_min_m + i as f64 * h;
            for j in 0..=ny {
                let y = -sda.r_max_m * t + j as f64 * h;
                if !sda.contains_local([x, y]) {
                    continue;
                }
                // Side lines through the origin at +-alpha/2: distance x sin - |y| cos.
                let d = (x - sda.r_min_m).min(sda.r_max_m - x).min(x * s - y.abs() * c);
                best = best.max(d);
            }
        }
        best
    }

    #[test]
    fn inscribed_circle_matches_brute_force() {
        let cases = [
            ArucoCamera::friwalk().sda,                            // the side edges and the far edge bind
            Sda { r_min_m: 1.0, r_max_m: 1.5, aperture_rad: 1.2 }, // near and far edges bind
            Sda { r_min_m: 0.0, r_max_m: 1.0, aperture_rad: PI / 2.0 }, // a triangle
        ];
        for sda in cases {
            let (radius, cx) = sda.inscribed_circle();
            let brute = brute_inscribed(&sda, 1e-3);
            assert!(radius >= brute - 1e-12 && radius - brute < 1e-3, "{sda:?}: {radius} vs grid {brute}");
            // The centre is inside and exactly `radius` from the nearest edge.
            let s = (sda.aperture_rad / 2.0).sin();
            let d = (cx - sda.r_min_m).min(sda.r_max_m - cx).min(cx * s);
            assert!((d - radius).abs() < EXACT);
        }
        // Triangle: inradius of an isosceles triangle of height 1 and apex angle pi/2.
        let (r, _) = cases[2].inscribed_circle();
        let s = (PI / 4.0).sin();
        assert!((r - s / (1.0 + s)).abs() < EXACT);
    }

    #[test]
    fn sda_validation_names_the_field() {
        let good = ArucoCamera::friwalk().sda;
        assert_eq!(good.validate(), Ok(()));
        let e = Sda { r_min_m: 3.0, ..good }.validate().unwrap_err();
        assert_eq!(e.field, "r_min_m");
        assert!(e.message.starts_with("r_min_m must be < r_max_m"), "{e}");
        assert_eq!(Sda { r_min_m: 2.7, ..good }.validate().unwrap_err().field, "r_min_m");
        assert_eq!(Sda { r_min_m: -0.1, ..good }.validate().unwrap_err().field, "r_min_m");
        assert_eq!(Sda { r_max_m: f64::NAN, ..good }.validate().unwrap_err().field, "r_max_m");
        for a in [0.0, PI, 4.0, -1.0, f64::INFINITY] {
            assert_eq!(Sda { aperture_rad: a, ..good }.validate().unwrap_err().field, "aperture_rad", "{a}");
        }
    }

    #[test]
    fn covariance_presets_in_si_and_psd_checks() {
        let n = PoseCovariance::table_4_4().matrix();
        // 34 cm^2 = 34e-4 m^2; -2 mm^2 = -2e-6 m^2; -8 mm*mrad = -8e-3 m * 1e-3 rad.
        assert_eq!(n[(0, 0)], 34e-4);
        assert_eq!(n[(1, 1)], 30e-4);
        assert_eq!(n[(2, 2)], 1e-3);
        assert_eq!((n[(0, 1)], n[(1, 0)]), (-2e-6, -2e-6));
        assert_eq!((n[(0, 2)], n[(2, 0)]), (-1e-6, -1e-6));
        assert_eq!((n[(1, 2)], n[(2, 1)]), (-8e-6, -8e-6));
        assert_eq!(PoseCovariance::table_4_4().validate(), Ok(()));
        assert_eq!(PoseCovariance::table_4_2().validate(), Ok(()));
        assert_eq!(ArucoCamera::friwalk().validate(), Ok(()));
        assert_eq!(ArucoCamera::table_4_2().validate(), Ok(()));

        let unit = PoseCovariance {
            sigma_x2_m2: 1.0,
            sigma_y2_m2: 1.0,
            sigma_theta2_rad2: 1.0,
            sigma_xy_m2: 0.0,
            sigma_xtheta_m_rad: 0.0,
            sigma_ytheta_m_rad: 0.0,
        };
        assert_eq!(PoseCovariance { sigma_y2_m2: -1e-9, ..unit }.validate().unwrap_err().field, "sigma_y2_m2");
        assert_eq!(PoseCovariance { sigma_xy_m2: 1.01, ..unit }.validate().unwrap_err().field, "sigma_xy_m2");
        assert_eq!(
            PoseCovariance { sigma_ytheta_m_rad: f64::NAN, ..unit }.validate().unwrap_err().field,
            "sigma_ytheta_m_rad"
        );
        // Perfect correlation is a (singular) covariance.
        assert_eq!(PoseCovariance { sigma_xy_m2: 1.0, ..unit }.validate(), Ok(()));
        // Each pair is a valid 2x2 covariance, but corr(x,y) = corr(x,th) = 0.9 forces
        // corr(y,th) > 0.62: -0.9 is impossible (det = 1 - 3 * 0.81 - 2 * 0.729 < 0).
        let bad = PoseCovariance { sigma_xy_m2: 0.9, sigma_xtheta_m_rad: 0.9, sigma_ytheta_m_rad: -0.9, ..unit };
        let e = bad.validate().unwrap_err();
        assert_eq!(e.field, "matrix");
        assert!(e.message.contains("not positive semi-definite"), "{e}");
        let cam = ArucoCamera { covariance: bad, ..ArucoCamera::friwalk() };
        assert_eq!(cam.validate().unwrap_err().field, "covariance.matrix");
        let cam = ArucoCamera { miss_probability: 1.5, ..ArucoCamera::friwalk() };
        assert_eq!(cam.validate().unwrap_err().field, "miss_probability");
        let mut cam = ArucoCamera::friwalk();
        cam.sda.aperture_rad = PI;
        assert_eq!(cam.validate().unwrap_err().field, "sda.aperture_rad");
        cam = ArucoCamera::friwalk();
        cam.mount.y_m = f64::NAN;
        assert_eq!(cam.validate().unwrap_err().field, "mount.y_m");
    }

    #[test]
    fn factor_reproduces_n_also_when_singular() {
        for cov in [
            PoseCovariance::table_4_4(),
            PoseCovariance {
                sigma_x2_m2: 1.0,
                sigma_y2_m2: 4.0,
                sigma_theta2_rad2: 0.0,
                sigma_xy_m2: 2.0,
                sigma_xtheta_m_rad: 0.0,
                sigma_ytheta_m_rad: 0.0,
            },
        ] {
            let l = cov.factor();
            assert!((l * l.transpose() - cov.matrix()).abs().max() < 1e-12, "{cov:?}");
        }
    }

    #[test]
    fn landmark_index_handles_degenerate_input() {
        let empty = LandmarkIndex::new(&[], 1.0);
        let all = Bounds { min: [-1e9; 2], max: [1e9; 2] };
        let mut n = 0;
        empty.for_each_near(&all, |_, _| n += 1);
        assert_eq!(n, 0);
        // NaN point kept in `points()` but never returned; bad cell sizes fall back.
        let pts = [[0.0, 0.0], [f64::NAN, 1.0], [5.0, 5.0], [5.0, 5.0]];
        for cell in [0.0, -1.0, f64::NAN, 1e-12, 1e12] {
            let idx = LandmarkIndex::new(&pts, cell);
            assert_eq!(idx.len(), 4);
            assert!(idx.cell_m().is_finite() && idx.cell_m() > 0.0);
            let mut got = Vec::new();
            idx.for_each_near(&all, |i, _| got.push(i));
            got.sort_unstable();
            assert_eq!(got, vec![0, 2, 3], "cell {cell}");
            let mut none = Vec::new();
            idx.for_each_near(&Bounds { min: [f64::NAN; 2], max: [f64::NAN; 2] }, |i, _| none.push(i));
            assert!(none.is_empty());
        }
    }

    /// `for_each_close` visits a subset of `for_each_near`'s points that holds every one within
    /// the slack of the rectangle, for rectangles at all scales against the grid (the
    /// visibility test relies on exactly that to give the same set from the fine grid).
    #[test]
    fn close_points_are_the_near_ones_within_the_slack() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for cell in [0.7, 1.0, 2.5, 4.0] {
            let mut pts: Vec<[f64; 2]> =
                (0..3000).map(|_| [rng.random_range(-3.0..60.0), rng.random_range(-3.0..40.0)]).collect();
            // Points on cell borders of both grids and one at the far corner.
            pts.extend((0..40).map(|i| [-3.0 + f64::from(i) * cell / 4.0, 7.0]));
            pts.push([60.0, 40.0]);
            let index = LandmarkIndex::new(&pts, cell);
            // 0.7 m: the fine grid would pass the cell cap, the query falls back.
            assert_eq!(index.fine.is_some(), cell >= 1.0);
            for q in 0..400 {
                let c = [rng.random_range(-8.0..65.0), rng.random_range(-8.0..45.0)];
                let half = [rng.random_range(0.0..6.0), rng.random_range(0.0..6.0)];
                let rect = Bounds { min: [c[0] - half[0], c[1] - half[1]], max: [c[0] + half[0], c[1] + half[1]] };
                let slack = [0.0, 1e-6, 0.3, 2.0][q % 4];
                let mut near = Vec::new();
                index.for_each_near(&rect, |i, _| near.push(i));
                let mut close = Vec::new();
                index.for_each_close(&rect, slack, |i, p| {
                    assert_eq!(p, pts[i as usize]);
                    close.push(i);
                });
                near.sort_unstable();
                close.sort_unstable();
                assert!(close.iter().all(|i| near.binary_search(i).is_ok()), "cell {cell} rect {rect:?}");
                let within = |p: [f64; 2]| (0..2).all(|a| p[a] >= rect.min[a] - slack && p[a] <= rect.max[a] + slack);
                for &i in &near {
                    if within(pts[i as usize]) {
                        assert!(close.binary_search(&i).is_ok(), "cell {cell} rect {rect:?} slack {slack} point {i}");
                    }
                }
            }
        }
    }

    /// Even-odd point-in-polygon, independent of the SDA's own test.
    fn in_polygon(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
        let mut inside = false;
        let mut j = poly.len() - 1;
        for i in 0..poly.len() {
            let (a, b) = (poly[i], poly[j]);
            if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0] {
                inside = !inside;
            }
            j = i;
        }
        inside
    }

    /// Distance from `p` to the segment a-b.
    fn dist_to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
        (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
    }

    proptest! {
        /// `contains` (camera-frame inequalities) agrees with a point-in-polygon test on the world
        /// corners, away from the boundary: within 1e-6 m of an edge the two may legitimately
        /// differ by rounding and by the SDA tolerance.
        #[test]
        fn contains_agrees_with_world_polygon(
            r in 0.0f64..2.0, depth in 0.1f64..4.0, aperture in 0.05f64..3.1,
            cx in -10.0f64..10.0, cy in -10.0f64..10.0, ct in -PI..PI,
            u in 0.0f64..1.0, v in 0.0f64..1.0,
        ) {
            let sda = Sda { r_min_m: r, r_max_m: r + depth, aperture_rad: aperture };
            let cam = Pose::new(cx, cy, ct);
            let poly = sda.world_polygon(&cam);
            // A point of the local bounding box grown by 0.5 m, so that about half fall inside.
            let half = sda.r_max_m * sda.half_slope() + 0.5;
            let local = [sda.r_min_m - 0.5 + u * (depth + 1.0), -half + 2.0 * half * v];
            let p = CameraFrame::new(&cam).to_world(local);
            let edge = (0..4).map(|k| dist_to_segment(p, poly[k], poly[(k + 1) % 4])).fold(f64::INFINITY, f64::min);
            prop_assume!(edge > 1e-6);
            prop_assert_eq!(sda.contains(&cam, p), in_polygon(&poly, p));
        }
    }
}
