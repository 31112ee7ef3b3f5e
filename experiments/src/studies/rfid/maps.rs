//! The `rfid_maps` study: thesis 7.2's observability analysis drawn as maps, computed (not
//! sampled), so it has exactly one trivial run.
//!
//! - **Rank maps**: the rank of the observability matrix `O` (7.11) over a grid of robot
//!   positions for a given heading, turn rate and tag layout (Table 7.1's singular sets show
//!   as the bands where `O` is near-singular).
//! - **Fig. 7.4**: the joint posterior of `(x, y, theta)` given one pair of radial speeds
//!   from two tags at `(0, -l)`, `(0, l)`, with a flat prior on the grid, marginalised over
//!   `theta`, with the four ambiguity circles of (7.12) drawn over it: the points that see
//!   the two tags under the angle `beta_i = alpha_1^i - alpha_2^i`.

use super::super::{Numerics, Report, Study};
use crate::error::{Error, InputError, Result};
use crate::output::Csv;
use crate::plot::{self, Marker};
use crate::schema::{Experiment, check_file_name, positive};
use crate::setup::Prepared;
use locus_engine::Sink;
use locus_sensors::MeasurementModel;
use locus_sensors::reference::{Field, Section, Shape};
use locus_sensors::rfid::{AntennaMount, RadialSpeed, observability_matrix, observability_rank};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::f64::consts::PI;

/// Parameters of the maps study.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RfidMapsParams {
    /// Rank maps.
    #[serde(default)]
    pub rank_maps: Vec<RankMapSpec>,
    /// The posterior of Fig. 7.4.
    #[serde(default)]
    pub posterior: Option<PosteriorSpec>,
}

/// A grid over the plane, m.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// x range, m.
    pub x_m: (f64, f64),
    /// y range, m.
    pub y_m: (f64, f64),
    /// Cell size, m.
    pub step_m: f64,
}

/// One rank map.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RankMapSpec {
    /// Name in outputs.
    pub name: String,
    /// Tag positions, m.
    pub tags: Vec<[f64; 2]>,
    /// Heading of the robot everywhere on the map, rad.
    pub theta_rad: f64,
    /// Its turn rate, rad/s.
    pub omega_radps: f64,
    /// Its forward speed, m/s (default 1).
    #[serde(default = "one")]
    pub v_mps: f64,
    /// Singular values below this fraction of the largest count as zero; a coarse threshold
    /// shows the bands around the singular lines a grid would otherwise never hit.
    pub rank_threshold: f64,
    /// The grid.
    pub grid: GridSpec,
}

fn one() -> f64 {
    1.0
}

/// The posterior of one pair of radial speeds (thesis Fig. 7.4).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PosteriorSpec {
    /// Half the distance between the tags at `(0, -l)` and `(0, l)`, m.
    pub half_spacing_m: f64,
    /// The measured radial speeds of the tags at `(0, -l)` and `(0, l)`, m/s.
    pub h_mps: [f64; 2],
    /// Forward speed, m/s (default 1).
    #[serde(default = "one")]
    pub v_mps: f64,
    /// Noise of each radial speed, m/s.
    pub sigma_mps: f64,
    /// Headings on the marginalisation grid over `[-pi, pi)`.
    pub theta_steps: usize,
    /// The `(x, y)` grid.
    pub grid: GridSpec,
}

/// Most grid points a map may have (a typo in `step_m` must not hang the run).
const MAX_POINTS: f64 = 4e6;

impl GridSpec {
    fn validate(&self, field: &str) -> Result<(), InputError> {
        positive(&format!("{field}.step_m"), self.step_m)?;
        for (axis, (lo, hi)) in [("x_m", self.x_m), ("y_m", self.y_m)] {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(InputError::field(
                    format!("{field}.{axis}"),
                    format!("must be an increasing pair, got ({lo}, {hi})"),
                ));
            }
        }
        if self.points().0 as f64 * self.points().1 as f64 > MAX_POINTS {
            return Err(InputError::field(
                format!("{field}.step_m"),
                format!("gives more than {MAX_POINTS} grid points"),
            ));
        }
        Ok(())
    }

    fn points(&self) -> (usize, usize) {
        let n = |(lo, hi): (f64, f64)| ((hi - lo) / self.step_m).floor() as usize + 1;
        (n(self.x_m), n(self.y_m))
    }

    fn point(&self, i: usize, j: usize) -> [f64; 2] {
        [self.x_m.0 + i as f64 * self.step_m, self.y_m.0 + j as f64 * self.step_m]
    }
}

impl RfidMapsParams {
    /// Checks every value; the maps are computed once, so `runs` must be 1.
    pub(crate) fn validate(&self, exp: &Experiment) -> Result<(), InputError> {
        if exp.runs != 1 {
            return Err(InputError::field("runs", "the rfid maps are computed, not sampled: runs must be 1"));
        }
        if self.rank_maps.is_empty() && self.posterior.is_none() {
            return Err(InputError::field("study", "asks for no rank map and no posterior"));
        }
        for (i, m) in self.rank_maps.iter().enumerate() {
            let f = |s: &str| format!("study.rank_maps[{i}].{s}");
            check_file_name(&f("name"), &m.name)?;
            if self.rank_maps[..i].iter().any(|o| o.name == m.name) {
                return Err(InputError::field(f("name"), format!("map name {:?} is used twice", m.name)));
            }
            if m.tags.is_empty() {
                return Err(InputError::field(f("tags"), "must list at least one tag"));
            }
            if m.tags.iter().any(|t| !(t[0].is_finite() && t[1].is_finite())) {
                return Err(InputError::field(f("tags"), "must be finite"));
            }
            if !(m.theta_rad.is_finite() && m.omega_radps.is_finite()) {
                return Err(InputError::field(f("theta_rad"), "heading and turn rate must be finite"));
            }
            positive(&f("v_mps"), m.v_mps)?;
            if !(m.rank_threshold > 0.0 && m.rank_threshold < 1.0) {
                return Err(InputError::field(
                    f("rank_threshold"),
                    format!("must be in (0, 1), got {}", m.rank_threshold),
                ));
            }
            m.grid.validate(&f("grid"))?;
        }
        if let Some(p) = &self.posterior {
            positive("study.posterior.half_spacing_m", p.half_spacing_m)?;
            positive("study.posterior.v_mps", p.v_mps)?;
            positive("study.posterior.sigma_mps", p.sigma_mps)?;
            if p.h_mps.iter().any(|h| !(h.is_finite() && h.abs() <= p.v_mps)) {
                return Err(InputError::field("study.posterior.h_mps", "radial speeds must be within +-v_mps"));
            }
            if !(8..=4096).contains(&p.theta_steps) {
                return Err(InputError::field("study.posterior.theta_steps", "must be in 8..=4096"));
            }
            p.grid.validate("study.posterior.grid")?;
        }
        Ok(())
    }
}

/// The ambiguity circles of (7.12): for each configuration `(alpha_1^i, alpha_2^i)` the
/// circle through both tags on which the tags are seen under `beta_i`: radius
/// `l / |sin(beta_i)|`, centre `(-l cot(beta_i), 0)`. (The thesis prints the radius as
/// `l (tan^2(beta/2) + 1) / (2 |tan(beta/2)|)`, the same; its centre formula is twice this
/// distance, which would not pass through the tags.)
pub fn ambiguity_circles(l_m: f64, h_mps: [f64; 2], v_mps: f64) -> Vec<([f64; 2], f64)> {
    let a1 = (h_mps[0] / v_mps).clamp(-1.0, 1.0).acos();
    let a2 = (h_mps[1] / v_mps).clamp(-1.0, 1.0).acos();
    [(a1, a2), (-a1, -a2), (-a1, a2), (a1, -a2)]
        .iter()
        .map(|(x, y)| {
            let beta = x - y;
            ([-l_m * beta.cos() / beta.sin(), 0.0], l_m / beta.sin().abs())
        })
        .collect()
}

/// The posterior over the grid of `p` marginalised over the heading: `(point, density)`
/// normalised to sum 1 over the grid.
pub fn posterior_xy(p: &PosteriorSpec) -> Vec<([f64; 2], f64)> {
    let l = p.half_spacing_m;
    let model = RadialSpeed {
        tags: vec![[0.0, -l], [0.0, l]],
        mount: AntennaMount::default(),
        v_mps: p.v_mps,
        omega_radps: 0.0,
        variances_m2ps2: vec![p.sigma_mps.powi(2); 2],
        input_noise: None,
    };
    let (nx, ny) = p.grid.points();
    let mut out = Vec::with_capacity(nx * ny);
    let mut total = 0.0;
    for j in 0..ny {
        for i in 0..nx {
            let pt = p.grid.point(i, j);
            let mut sum = 0.0;
            for k in 0..p.theta_steps {
                let theta = -PI + 2.0 * PI * k as f64 / p.theta_steps as f64;
                let h = model.predict(&Vector3::new(pt[0], pt[1], theta));
                let r2 = (h[0] - p.h_mps[0]).powi(2) + (h[1] - p.h_mps[1]).powi(2);
                sum += (-0.5 * r2 / p.sigma_mps.powi(2)).exp();
            }
            total += sum;
            out.push((pt, sum));
        }
    }
    if total > 0.0 {
        for (_, d) in &mut out {
            *d /= total;
        }
    }
    out
}

/// The rank of `O` at every grid point of `m`.
pub fn rank_map(m: &RankMapSpec) -> Vec<([f64; 2], usize)> {
    let model = RadialSpeed {
        tags: m.tags.clone(),
        mount: AntennaMount::default(),
        v_mps: m.v_mps,
        omega_radps: m.omega_radps,
        variances_m2ps2: vec![1.0; m.tags.len()],
        input_noise: None,
    };
    let (nx, ny) = m.grid.points();
    let mut out = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let pt = m.grid.point(i, j);
            let o = observability_matrix(&model, &Vector3::new(pt[0], pt[1], m.theta_rad));
            out.push((pt, observability_rank(&o, m.rank_threshold)));
        }
    }
    out
}

/// The maps study.
pub struct RfidMaps {
    params: RfidMapsParams,
    plan: (),
}

impl Study for RfidMaps {
    type Params = RfidMapsParams;
    type Plan = ();
    type Run = ();

    fn build(_prepared: &Prepared, params: &RfidMapsParams, _plan: Option<()>) -> Result<Self> {
        Ok(Self { params: params.clone(), plan: () })
    }

    fn plan(&self) -> &() {
        &self.plan
    }

    /// Nothing to simulate: the maps are computed in the report.
    fn run(&self, _prepared: &Prepared, _run: usize, _threads: usize, _extra: &mut dyn Sink) -> Result<()> {
        Ok(())
    }

    /// Nothing is simulated.
    fn numerics(_run: &()) -> Numerics {
        Numerics::default()
    }

    fn report(&self, prepared: &Prepared, _runs: &[()]) -> Result<Report> {
        let exp = &prepared.experiment.name;
        let perr = |name: &str, e: plot::PlotError| Error::Run(format!("plot {name}: {e}"));
        let mut plots = Vec::new();
        let mut maps_json = Vec::new();
        let mut csv = Csv::new(&["map".to_string(), "x_m".into(), "y_m".into(), "value".into()]);
        for m in &self.params.rank_maps {
            let ranks = rank_map(m);
            let mut counts = [0usize; 4];
            let mut sets: Vec<Vec<[f64; 2]>> = vec![Vec::new(); 4];
            for (pt, r) in &ranks {
                counts[(*r).min(3)] += 1;
                sets[(*r).min(3)].push(*pt);
                csv.row(&[m.name.clone(), crate::output::fmt_f64(pt[0]), crate::output::fmt_f64(pt[1]), r.to_string()]);
            }
            let total = ranks.len().max(1) as f64;
            // Table 7.1 (omega = 0): the rank drops where the heading line passes through a
            // tag. How many rank-deficient points lie within two grid steps of such a line.
            let (s, c) = m.theta_rad.sin_cos();
            let near_line = |p: &[f64; 2]| {
                m.tags.iter().any(|t| (c * (p[1] - t[1]) - s * (p[0] - t[0])).abs() <= 2.0 * m.grid.step_m)
            };
            let deficient: Vec<&[f64; 2]> = ranks.iter().filter(|(_, r)| *r < 3).map(|(p, _)| p).collect();
            let on_lines = deficient.iter().filter(|p| near_line(p)).count();
            maps_json.push(json!({
                "name": m.name,
                "tags": m.tags,
                "theta_rad": m.theta_rad,
                "omega_radps": m.omega_radps,
                "points": ranks.len(),
                "rank_deficient_points": deficient.len(),
                "deficient_on_tag_heading_lines_share": if deficient.is_empty() {
                    serde_json::Value::Null
                } else {
                    json!(on_lines as f64 / deficient.len() as f64)
                },
                "rank_share": {"0": counts[0] as f64 / total, "1": counts[1] as f64 / total,
                               "2": counts[2] as f64 / total, "3": counts[3] as f64 / total},
            }));
            let mut point_sets: Vec<(String, Vec<[f64; 2]>, Marker)> = Vec::new();
            for (r, pts) in sets.into_iter().enumerate().rev() {
                if !pts.is_empty() {
                    let marker = if r == 3 { Marker::FilledCircle } else { Marker::Square };
                    point_sets.push((format!("rank {r}"), pts, marker));
                }
            }
            point_sets.push(("tags".into(), m.tags.clone(), Marker::Cross));
            let map = plot::MapPlot {
                title: format!(
                    "{exp}, {}: rank of O (7.11), theta {:.2} rad, omega {} rad/s",
                    m.name, m.theta_rad, m.omega_radps
                ),
                point_sets,
                x_range: Some(m.grid.x_m),
                y_range: Some(m.grid.y_m),
                ..Default::default()
            };
            let name = format!("rank_map_{}.svg", m.name);
            plots.push((name.clone(), plot::render_map(&map).map_err(|e| perr(&name, e))?));
        }
        let mut posterior_json = serde_json::Value::Null;
        if let Some(p) = &self.params.posterior {
            let mut post = posterior_xy(p);
            let circles = ambiguity_circles(p.half_spacing_m, p.h_mps, p.v_mps);
            for (pt, d) in &post {
                csv.row(&[
                    "posterior".into(),
                    crate::output::fmt_f64(pt[0]),
                    crate::output::fmt_f64(pt[1]),
                    crate::output::fmt_f64(*d),
                ]);
            }
            // Highest-density regions holding 50 %, 90 % and 99 % of the mass.
            post.sort_by(|a, b| b.1.total_cmp(&a.1));
            let mut bands: Vec<Vec<[f64; 2]>> = vec![Vec::new(); 3];
            let mut acc = 0.0;
            for (pt, d) in &post {
                let band = if acc < 0.5 {
                    0
                } else if acc < 0.9 {
                    1
                } else if acc < 0.99 {
                    2
                } else {
                    break;
                };
                bands[band].push(*pt);
                acc += d;
            }
            // How far the densest cells lie from the nearest ambiguity circle: the analysis
            // says every consistent position is on one.
            let dist = |pt: &[f64; 2]| {
                circles
                    .iter()
                    .map(|(c, r)| ((pt[0] - c[0]).hypot(pt[1] - c[1]) - r).abs())
                    .fold(f64::INFINITY, f64::min)
            };
            let top: Vec<f64> = post.iter().take(20).map(|(pt, _)| dist(pt)).collect();
            posterior_json = json!({
                "h_mps": p.h_mps,
                "half_spacing_m": p.half_spacing_m,
                "circles": circles.iter().map(|(c, r)| json!({"center_m": c, "radius_m": r})).collect::<Vec<_>>(),
                "max_density_at_m": post.first().map(|(pt, _)| json!(pt)),
                "top20_max_distance_to_circle_m": top.iter().copied().fold(0.0, f64::max),
                "hdr50_cells": bands[0].len(),
                "hdr90_cells": bands[0].len() + bands[1].len(),
            });
            let labels = ["50 % of the mass", "90 %", "99 %"];
            let map = plot::MapPlot {
                title: format!("{exp}: posterior of (x, y) given h = [{}, {}] m/s (Fig. 7.4)", p.h_mps[0], p.h_mps[1]),
                point_sets: bands
                    .into_iter()
                    .zip(labels)
                    .rev()
                    .map(|(pts, l)| (l.to_string(), pts, Marker::FilledCircle))
                    .chain(std::iter::once((
                        "tags".to_string(),
                        vec![[0.0, -p.half_spacing_m], [0.0, p.half_spacing_m]],
                        Marker::Cross,
                    )))
                    .collect(),
                circles: circles.iter().map(|(c, r)| (*c, *r, "ambiguity circles (7.12)".to_string())).collect(),
                x_range: Some(p.grid.x_m),
                y_range: Some(p.grid.y_m),
                ..Default::default()
            };
            let name = "posterior_fig_7_4.svg".to_string();
            plots.push((name.clone(), plot::render_map(&map).map_err(|e| perr(&name, e))?));
        }
        let metrics = json!({"rank_maps": maps_json, "posterior": posterior_json});
        // The one (empty) run, and every map value in a file of its own.
        let mut runs_csv = Csv::new(&["run"]);
        runs_csv.row(&["0"]);
        Ok(Report { metrics, runs_csv, plots, files: vec![("maps.csv".into(), csv.as_str().as_bytes().to_vec())] })
    }
}

/// The maps study's sections of the experiment reference.
pub const REFERENCE: &[Section] =
    &[RfidMapsParams::REFERENCE, RankMapSpec::REFERENCE, PosteriorSpec::REFERENCE, GridSpec::REFERENCE];

impl RfidMapsParams {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid_maps",
        about: "RFID observability maps (thesis 7.2): rank maps of (7.11) and the Fig. 7.4 posterior, computed in \
                one run. `RfidMaps(...)`.",
        shape: Shape::Fields(&[
            Field::with_default("rank_maps", "[study.rfid_maps.rank_map, ...]", "", "[]", "Rank maps to draw."),
            Field::optional("posterior", "study.rfid_maps.posterior", "", "none", "The posterior of Fig. 7.4."),
        ]),
    };
}

impl RankMapSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid_maps.rank_map",
        about: "One rank map: the rank of O (7.11) over a grid for a heading, turn rate and tag layout.",
        shape: Shape::Fields(&[
            Field::required("name", "string", "", "Name in outputs."),
            Field::required("tags", "[(x, y), ...]", "m", "Tag positions."),
            Field::required("theta_rad", "number", "rad", "Heading of the robot everywhere on the map."),
            Field::required("omega_radps", "number", "rad/s", "Its turn rate."),
            Field::with_default("v_mps", "number", "m/s", "1.0", "Its forward speed."),
            Field::required(
                "rank_threshold",
                "number",
                "",
                "Singular values below this fraction of the largest count as zero, in (0, 1).",
            ),
            Field::required("grid", "study.rfid_maps.grid", "", "The grid."),
        ]),
    };
}

impl PosteriorSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid_maps.posterior",
        about: "The joint posterior of one pair of radial speeds (Fig. 7.4), tags at (0, -l) and (0, l).",
        shape: Shape::Fields(&[
            Field::required("half_spacing_m", "number", "m", "l: half the distance between the tags."),
            Field::required("h_mps", "(x, y)", "m/s", "The measured radial speeds of the two tags."),
            Field::with_default("v_mps", "number", "m/s", "1.0", "Forward speed."),
            Field::required("sigma_mps", "number", "m/s", "Noise of each radial speed."),
            Field::required("theta_steps", "integer", "", "Headings on the marginalisation grid over [-pi, pi)."),
            Field::required("grid", "study.rfid_maps.grid", "", "The (x, y) grid."),
        ]),
    };
}

impl GridSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.rfid_maps.grid",
        about: "A grid over the plane (at most 4 million points).",
        shape: Shape::Fields(&[
            Field::required("x_m", "(x, y)", "m", "x range, increasing."),
            Field::required("y_m", "(x, y)", "m", "y range, increasing."),
            Field::required("step_m", "number", "m", "Cell size (> 0)."),
        ]),
    };
}
