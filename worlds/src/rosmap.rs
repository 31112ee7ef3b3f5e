//! ROS `map_server` occupancy maps as worlds, and worlds as such maps.
//!
//! A map_server map is a YAML file next to an image (the format of ROS 1 `map_server` and of
//! Nav2's `nav2_map_server`, what SLAM tools such as slam_toolbox or gmapping save):
//!
//! ```yaml
//! image: depot.pgm          # relative to the YAML file, or absolute
//! mode: trinary             # trinary | scale | raw (case-insensitive); default trinary
//! resolution: 0.05          # metres per pixel, > 0
//! origin: [0.0, 0.0, 0]     # [x, y, yaw] of the lower-left pixel's lower-left corner
//! negate: 0                 # 0 / 1, or false / true
//! occupied_thresh: 0.65     # in [0, 1]
//! free_thresh: 0.25         # in [0, 1], not above occupied_thresh
//! ```
//!
//! All keys but `mode` are required, as in Nav2's `loadMapYaml`; other keys are ignored, as
//! map_server ignores them. Numbers may be written as integers (`origin: [0, 0, 0]`) or quoted
//! (yaml-cpp converts any scalar). Pixel row 0 is the top of the map: the image's last row
//! starts at `origin`, x grows along a row and y up the rows. A non-zero `yaw` (beyond
//! 1e-9 rad, rounding of a saved identity rotation) is **rejected**: a rotated image would
//! make every wall oblique and leave the corners of its bounding box outside the map, and no
//! map saver writes one.
//!
//! # How a pixel is classified
//!
//! [`load`] follows Nav2's `map_io.cpp` (`loadMapFromFile`), which turns each pixel into an
//! `OccupancyGrid` value (100 occupied, 0 free, -1 unknown, 1..=99 in between), and then
//! reads that grid the way AMCL does: 100 is [`CellState::Occupied`], 0 is
//! [`CellState::Free`], everything else (-1 and 1..=99) is [`CellState::Unknown`]. With
//! samples scaled to [0, 1] (8-bit by 255, 16-bit by 65535; a PGM `maxval` below those is
//! first scaled up by the decoder):
//!
//! - `shade` is the mean of the red, green and blue samples (a grey pixel is its grey value);
//!   in `trinary` mode only, an image with an alpha channel averages the alpha in as a fourth
//!   channel (`(r + g + b + a) / 4`, opaque = 1).
//! - `occ = 1 - shade`, or `occ = shade` with `negate`.
//! - `trinary`: occupied if `occ > occupied_thresh`, free if `occ < free_thresh`, else unknown.
//! - `scale`: a pixel that is not fully opaque is unknown; else occupied if
//!   `occ > occupied_thresh`, free if `occ < free_thresh`, else the grid value
//!   `rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100)`, which is free when
//!   it rounds to 0, occupied when it rounds to 100 and unknown in between.
//! - `raw`: the grid value is `round(shade * 255)` (no negate, no thresholds, no alpha):
//!   0 is free, 100 occupied, 1..=99 and anything above 100 unknown.
//!
//! Note what that means for the usual Nav2 map: its saver writes unknown space as grey 205,
//! `occ = 50 / 255 = 0.196`, and `free_thresh: 0.25`, so Nav2 (and this loader) reads that
//! grey as *free*; ROS 1's saver wrote `free_thresh: 0.196` to keep it unknown.
//!
//! # The world
//!
//! Occupied cells, and unknown ones unless [`RosMapOptions::unknown`] is
//! [`UnknownCells::Free`], become walls: the solid cells are merged greedily into maximal
//! axis-aligned rectangles (a row's run of solid cells grows downwards while the next row has
//! exactly the same run), each emitted as a [`Wall`] whose centre line runs along the longer
//! side and whose thickness is the shorter one, so that parry holds one cuboid per rectangle.
//! The bounds are the image's extent. The map has no anchors or rooms; callers add anchors
//! and build the [`crate::World`] with [`crate::World::from_map`].
//!
//! # Back to a map
//!
//! [`rasterise`] draws any world on a grid (a cell is occupied when a solid overlaps it with
//! positive area, or it reaches outside the bounds) and [`OccupancyImage::to_pgm`] /
//! [`OccupancyImage::yaml`] write what Nav2's `map_saver` writes in trinary mode: a P5 PGM
//! with 0 for occupied and 254 for free, and a YAML with `image`, `mode`, `resolution`,
//! `origin`, `negate: 0`, `occupied_thresh: 0.65`, `free_thresh: 0.25`.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use image::DynamicImage;
use parry2d_f64::bounding_volume::Aabb;
use parry2d_f64::math::{Pose as PPose, Vector};
use parry2d_f64::shape::{Ball, ConvexPolygon, Cuboid, Shape};
use saphyr_parser::{Event, Parser, ScalarStyle, Span};
use serde::{Deserialize, Serialize};

use crate::error::WorldError;
use crate::map::{Bounds, Wall, WorldMap};
use crate::world::{BOUNDARY_TOLERANCE_M, StaticShape, World};

/// A `yaw` in `origin` up to this size (radians) counts as zero: a saver's rounding of an
/// identity rotation, turning a 1 km map by 1 micrometre.
pub const YAW_TOLERANCE_RAD: f64 = 1e-9;

/// The finest `resolution` [`load`] accepts (a micrometre per pixel): far below any real map,
/// and well above the shortest wall a [`crate::World`] accepts.
pub const MIN_RESOLUTION_M: f64 = 1e-6;

/// The largest rounding of a coordinate of a loaded map, as a share of a cell (see [`load`]).
const CELL_ROUNDING: f64 = 1e-3;

/// The most cells [`rasterise`] draws (a 10 000 x 10 000 grid, 100 MB of cells).
pub const MAX_RASTER_CELLS: usize = 100_000_000;

/// `occupied_thresh` written by [`OccupancyImage::yaml`], Nav2's `map_saver` default.
pub const SAVED_OCCUPIED_THRESH: f64 = 0.65;

/// `free_thresh` written by [`OccupancyImage::yaml`], Nav2's `map_saver` default.
pub const SAVED_FREE_THRESH: f64 = 0.25;

/// Grey value of an occupied cell in a saved trinary map.
pub const PIXEL_OCCUPIED: u8 = 0;
/// Grey value of a free cell in a saved trinary map.
pub const PIXEL_FREE: u8 = 254;
/// Grey value of an unknown cell in a saved trinary map (Nav2's `map_saver` writes 205).
pub const PIXEL_UNKNOWN: u8 = 205;

/// What the cells that are neither occupied nor free become.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum UnknownCells {
    /// Solid, like occupied cells: a robot never plans or drives through unmapped space.
    #[default]
    Obstacle,
    /// Free floor.
    Free,
}

/// How [`load`] turns a map into a world.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosMapOptions {
    /// What unknown cells become (default [`UnknownCells::Obstacle`]).
    pub unknown: UnknownCells,
}

/// The `mode` of a map_server map: how pixel values become occupancy (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum MapMode {
    /// Occupied, free or unknown by the two thresholds (map_server's default).
    #[default]
    Trinary,
    /// Thresholds, with values in between scaled to 1..=99 and transparency unknown.
    Scale,
    /// The pixel value is the grid value.
    Raw,
}

impl MapMode {
    /// The name used in the YAML file.
    pub fn as_str(self) -> &'static str {
        match self {
            MapMode::Trinary => "trinary",
            MapMode::Scale => "scale",
            MapMode::Raw => "raw",
        }
    }
}

impl std::fmt::Display for MapMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The state of one cell of an occupancy grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CellState {
    /// Nothing there.
    Free,
    /// A solid.
    Occupied,
    /// Not mapped, or between the thresholds.
    Unknown,
}

/// What [`load`] read and made, for reports and logs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RosMapInfo {
    /// The YAML file as given.
    pub yaml_path: PathBuf,
    /// The image file, resolved against the YAML file's directory.
    pub image_path: PathBuf,
    /// Metres per pixel.
    pub resolution_m: f64,
    /// `[x, y, yaw]` of the lower-left corner of the image (metres, radians; yaw is 0).
    pub origin: [f64; 3],
    /// Image width in pixels (cells along x).
    pub width_px: usize,
    /// Image height in pixels (cells along y).
    pub height_px: usize,
    /// How pixel values were read.
    pub mode: MapMode,
    /// Whether the image was negated (dark = free).
    pub negate: bool,
    /// The `occupied_thresh` of the YAML.
    pub occupied_thresh: f64,
    /// The `free_thresh` of the YAML.
    pub free_thresh: f64,
    /// What unknown cells became.
    pub unknown: UnknownCells,
    /// Cells classified occupied.
    pub occupied_cells: usize,
    /// Cells classified free.
    pub free_cells: usize,
    /// Cells classified unknown.
    pub unknown_cells: usize,
    /// Rectangles (walls) made from the solid cells.
    pub rectangles: usize,
}

/// A loaded map_server map: the world map (walls and bounds), what was read, and the
/// classified grid.
#[derive(Clone, Debug)]
pub struct RosMap {
    /// Walls from the solid cells, bounds from the image extent, named after the YAML file's
    /// stem; no anchors, obstacles or rooms. It passes [`crate::World::from_map`].
    pub map: WorldMap,
    /// What was read and made.
    pub info: RosMapInfo,
    /// Every cell as classified (before [`RosMapOptions::unknown`] is applied).
    pub grid: OccupancyImage,
}

/// An occupancy grid on the world frame: what [`rasterise`] draws and what [`load`] reads.
#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyImage {
    /// Cells along x.
    pub width_px: usize,
    /// Cells along y.
    pub height_px: usize,
    /// Side of a cell in metres.
    pub resolution_m: f64,
    /// World position `[x, y]` of the lower-left corner of the grid (of the last row's first
    /// cell).
    pub origin_m: [f64; 2],
    /// `width_px * height_px` cells, row-major, row 0 at the top (largest y), like the image.
    pub cells: Vec<CellState>,
}

impl OccupancyImage {
    /// The cell at `col` (from the left) and `row` (from the top).
    pub fn cell(&self, col: usize, row: usize) -> Option<CellState> {
        (col < self.width_px && row < self.height_px).then(|| self.cells[row * self.width_px + col])
    }

    /// The world rectangle `[min, max]` covered by cell (`col`, `row`).
    pub fn cell_bounds(&self, col: usize, row: usize) -> Bounds {
        let r = self.resolution_m;
        let x0 = self.origin_m[0] + col as f64 * r;
        let y0 = self.origin_m[1] + (self.height_px - 1 - row) as f64 * r;
        Bounds { min: [x0, y0], max: [self.origin_m[0] + (col + 1) as f64 * r, y0 + r] }
    }

    /// How many cells are in `state`.
    pub fn count(&self, state: CellState) -> usize {
        self.cells.iter().filter(|c| **c == state).count()
    }

    /// The grid as a binary (P5) 8-bit PGM, row 0 first: occupied 0, free 254, unknown 205,
    /// the values Nav2's `map_saver` writes in trinary mode.
    pub fn to_pgm(&self) -> Vec<u8> {
        let header = format!("P5\n{} {}\n255\n", self.width_px, self.height_px);
        let mut out = Vec::with_capacity(header.len() + self.cells.len());
        out.extend_from_slice(header.as_bytes());
        out.extend(self.cells.iter().map(|c| match c {
            CellState::Occupied => PIXEL_OCCUPIED,
            CellState::Free => PIXEL_FREE,
            CellState::Unknown => PIXEL_UNKNOWN,
        }));
        out
    }

    /// The map_server YAML for this grid saved as `image_file_name` next to it: the keys and
    /// order of Nav2's `map_saver` in trinary mode, numbers written so they read back exactly.
    /// Loading the pair gives back these cells, with 205 read as free (see the module docs).
    pub fn yaml(&self, image_file_name: &str) -> String {
        let mut s = String::new();
        // A name that YAML would read as something else (a number, a flow collection, a
        // comment) or that has surrounding spaces is double-quoted, with escapes.
        let plain = !image_file_name.is_empty()
            && image_file_name.trim() == image_file_name
            && image_file_name.chars().all(|c| c.is_alphanumeric() || "._-/+()".contains(c))
            && !image_file_name.starts_with(['-', '.'])
            && image_file_name.parse::<f64>().is_err();
        if plain {
            let _ = writeln!(s, "image: {image_file_name}");
        } else {
            let _ = writeln!(s, "image: {image_file_name:?}");
        }
        let _ = writeln!(s, "mode: trinary");
        let _ = writeln!(s, "resolution: {:?}", self.resolution_m);
        let _ = writeln!(s, "origin: [{:?}, {:?}, 0.0]", self.origin_m[0], self.origin_m[1]);
        let _ = writeln!(s, "negate: 0");
        let _ = writeln!(s, "occupied_thresh: {SAVED_OCCUPIED_THRESH:?}");
        let _ = writeln!(s, "free_thresh: {SAVED_FREE_THRESH:?}");
        s
    }
}

// ---------------------------------------------------------------------------------------------
// YAML

/// A YAML value of the map file, with the line it starts on (1-based).
#[derive(Clone, Debug)]
struct Node {
    value: Value,
    line: usize,
}

#[derive(Clone, Debug)]
enum Value {
    /// A scalar; `plain` for unquoted (only plain `~`, `null` and empty mean null).
    Scalar {
        text: String,
        plain: bool,
    },
    Seq(Vec<Node>),
    /// A nested mapping: map_server's keys are never mappings, so its content is dropped.
    Map,
}

impl Node {
    fn describe(&self) -> &'static str {
        match &self.value {
            Value::Scalar { .. } if self.is_null() => "nothing (null)",
            Value::Scalar { .. } => "a scalar",
            Value::Seq(_) => "a sequence",
            Value::Map => "a mapping",
        }
    }

    fn is_null(&self) -> bool {
        matches!(&self.value, Value::Scalar { text, plain: true } if matches!(text.as_str(), "" | "~" | "null" | "Null" | "NULL"))
    }
}

/// The top-level mapping of the file: key -> (line of the key, value).
struct Doc {
    entries: HashMap<String, (usize, Node)>,
}

struct YamlReader<'a> {
    parser: Parser<'a, saphyr_parser::StrInput<'a>>,
    anchors: HashMap<usize, Node>,
    path: &'a Path,
    /// Nodes made so far, aliases counted at their full size.
    nodes: usize,
}

/// The deepest nesting and the most nodes a map YAML may have: map_server files have a dozen
/// nodes two deep, and the limits keep a malicious file (nested a million deep, or aliases
/// doubling a sequence at every level) from exhausting the stack or memory.
const YAML_MAX_DEPTH: usize = 64;
const YAML_MAX_NODES: usize = 100_000;

impl Node {
    /// The number of nodes in this tree.
    fn size(&self) -> usize {
        match &self.value {
            Value::Seq(items) => 1 + items.iter().map(Node::size).sum::<usize>(),
            _ => 1,
        }
    }
}

impl<'a> YamlReader<'a> {
    fn next(&mut self) -> Result<(Event<'a>, Span), WorldError> {
        match self.parser.next_event() {
            Some(Ok(ev)) => Ok(ev),
            Some(Err(e)) => Err(WorldError::RosMap {
                yaml: self.path.to_path_buf(),
                line: Some(e.marker().line()),
                field: None,
                message: format!("malformed YAML at column {}: {}", e.marker().col() + 1, e.info()),
            }),
            None => Err(self.syntax(None, "unexpected end of the YAML stream")),
        }
    }

    fn syntax(&self, line: Option<usize>, message: &str) -> WorldError {
        WorldError::RosMap {
            yaml: self.path.to_path_buf(),
            line,
            field: None,
            message: format!("malformed YAML: {message}"),
        }
    }

    /// The node that starts with `ev` (its remaining events consumed), `depth` levels down.
    fn node(&mut self, ev: Event<'a>, span: Span, depth: usize) -> Result<Node, WorldError> {
        let line = span.start.line();
        self.nodes += 1;
        if depth > YAML_MAX_DEPTH || self.nodes > YAML_MAX_NODES {
            return Err(self.syntax(
                Some(line),
                &format!(
                    "nested deeper than {YAML_MAX_DEPTH} or more than {YAML_MAX_NODES} values; not a map_server file"
                ),
            ));
        }
        let (node, anchor) = match ev {
            Event::Scalar(text, style, anchor, _tag) => (
                Node { value: Value::Scalar { text: text.into_owned(), plain: style == ScalarStyle::Plain }, line },
                anchor,
            ),
            Event::SequenceStart(anchor, _tag) => {
                let mut items = Vec::new();
                loop {
                    let (ev, span) = self.next()?;
                    if matches!(ev, Event::SequenceEnd) {
                        break;
                    }
                    items.push(self.node(ev, span, depth + 1)?);
                }
                (Node { value: Value::Seq(items), line }, anchor)
            }
            Event::MappingStart(anchor, _tag) => {
                loop {
                    let (ev, span) = self.next()?;
                    if matches!(ev, Event::MappingEnd) {
                        break;
                    }
                    self.node(ev, span, depth + 1)?; // key
                    let (ev, span) = self.next()?;
                    self.node(ev, span, depth + 1)?; // value
                }
                (Node { value: Value::Map, line }, anchor)
            }
            Event::Alias(id) => {
                let target = self.anchors.get(&id).cloned().ok_or_else(|| self.syntax(Some(line), "unknown alias"))?;
                self.nodes += target.size();
                if self.nodes > YAML_MAX_NODES {
                    return Err(
                        self.syntax(Some(line), &format!("aliases expand to more than {YAML_MAX_NODES} values"))
                    );
                }
                return Ok(Node { line, ..target });
            }
            _ => return Err(self.syntax(Some(line), "unexpected YAML event")),
        };
        if anchor > 0 {
            self.anchors.insert(anchor, node.clone());
        }
        Ok(node)
    }

    /// The first document's top-level mapping (yaml-cpp's `LoadFile` reads the first
    /// document); later documents are still parsed, so a syntax error anywhere is reported.
    fn document(mut self) -> Result<Doc, WorldError> {
        let mut entries = HashMap::new();
        let mut first = true;
        loop {
            let (ev, span) = self.next()?;
            match ev {
                Event::StreamStart | Event::DocumentEnd | Event::Nothing => {}
                Event::StreamEnd => break,
                Event::DocumentStart(_) => {
                    let (ev, span) = self.next()?;
                    let line = span.start.line();
                    if let Event::MappingStart(..) = ev
                        && first
                    {
                        self.top_mapping(&mut entries)?;
                    } else {
                        let node = self.node(ev, span, 0)?;
                        if first && !node.is_null() {
                            return Err(WorldError::RosMap {
                                yaml: self.path.to_path_buf(),
                                line: Some(line),
                                field: None,
                                message: format!(
                                    "expected a mapping of map_server keys (image, resolution, origin, ...), found {}",
                                    node.describe()
                                ),
                            });
                        }
                    }
                    first = false;
                }
                _ => return Err(self.syntax(Some(span.start.line()), "unexpected YAML event")),
            }
        }
        Ok(Doc { entries })
    }

    fn top_mapping(&mut self, entries: &mut HashMap<String, (usize, Node)>) -> Result<(), WorldError> {
        loop {
            let (ev, span) = self.next()?;
            if matches!(ev, Event::MappingEnd) {
                return Ok(());
            }
            let key = self.node(ev, span, 1)?;
            let (ev, span) = self.next()?;
            let value = self.node(ev, span, 1)?;
            // A key that is not a scalar is no map_server key: ignored like any unknown key.
            let Value::Scalar { text, .. } = key.value else { continue };
            if KNOWN_KEYS.contains(&text.as_str())
                && let Some((first_line, _)) = entries.get(&text)
            {
                return Err(WorldError::RosMap {
                    yaml: self.path.to_path_buf(),
                    line: Some(key.line),
                    field: Some(text.clone()),
                    message: format!("given twice (first on line {first_line}); give each key once"),
                });
            }
            entries.entry(text).or_insert((key.line, value));
        }
    }
}

/// The keys map_server reads; any other key is ignored.
const KNOWN_KEYS: [&str; 7] = ["image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"];

/// The map_server parameters of a YAML file, each with its line.
#[derive(Clone, Debug)]
struct Params {
    image: String,
    image_line: usize,
    resolution_m: f64,
    origin: [f64; 3],
    origin_line: usize,
    negate: bool,
    occupied_thresh: f64,
    free_thresh: f64,
    mode: MapMode,
}

/// Parses a YAML float the way yaml-cpp's `as<double>` does for the values a map holds:
/// decimal and exponent forms, integers, and YAML's `.inf` / `.nan` spellings.
fn parse_float(text: &str) -> Option<f64> {
    let t = text.trim();
    match t {
        ".inf" | ".Inf" | ".INF" | "+.inf" | "+.Inf" | "+.INF" => return Some(f64::INFINITY),
        "-.inf" | "-.Inf" | "-.INF" => return Some(f64::NEG_INFINITY),
        ".nan" | ".NaN" | ".NAN" => return Some(f64::NAN),
        _ => {}
    }
    // Rust also reads `inf`, `NaN` and `infinity`, which yaml-cpp does not: only digits, signs,
    // a point and an exponent are numbers here.
    if t.is_empty() || !t.chars().all(|c| c.is_ascii_digit() || matches!(c, '+' | '-' | '.' | 'e' | 'E')) {
        return None;
    }
    t.parse().ok()
}

impl Params {
    fn from_doc(doc: &Doc, path: &Path) -> Result<Params, WorldError> {
        let err = |line: usize, field: &str, message: String| WorldError::RosMap {
            yaml: path.to_path_buf(),
            line: Some(line),
            field: Some(field.to_string()),
            message,
        };
        let get = |key: &str| -> Result<&(usize, Node), WorldError> {
            doc.entries.get(key).ok_or_else(|| WorldError::RosMap {
                yaml: path.to_path_buf(),
                line: None,
                field: Some(key.to_string()),
                message: "missing; a map_server YAML needs image, resolution, origin, negate, occupied_thresh and \
                          free_thresh (mode is optional, trinary by default)"
                    .to_string(),
            })
        };
        let scalar = |key: &str, node: &Node, what: &str| -> Result<String, WorldError> {
            match &node.value {
                Value::Scalar { text, .. } if !node.is_null() => Ok(text.clone()),
                _ => Err(err(node.line, key, format!("expected {what}, found {}", node.describe()))),
            }
        };
        let float = |key: &str, node: &Node, what: &str| -> Result<f64, WorldError> {
            let text = scalar(key, node, what)?;
            parse_float(&text).ok_or_else(|| err(node.line, key, format!("expected {what}, got `{text}`")))
        };

        let (_, node) = get("image")?;
        let image = scalar("image", node, "the image file name")?;
        if image.trim().is_empty() {
            return Err(err(node.line, "image", "is empty; expected the image file name".into()));
        }
        let image_line = node.line;

        let (_, node) = get("resolution")?;
        let resolution_m = float("resolution", node, "metres per pixel (a number > 0)")?;
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(err(
                node.line,
                "resolution",
                format!("must be a finite number > 0 (metres per pixel), got {resolution_m}"),
            ));
        }
        if resolution_m < MIN_RESOLUTION_M {
            return Err(err(
                node.line,
                "resolution",
                format!("{resolution_m} m per pixel is below {MIN_RESOLUTION_M} m; is it in metres?"),
            ));
        }

        let (_, node) = get("origin")?;
        let origin_line = node.line;
        let origin_what = "three numbers [x, y, yaw]";
        let Value::Seq(items) = &node.value else {
            return Err(err(node.line, "origin", format!("expected {origin_what}, found {}", node.describe())));
        };
        if items.len() != 3 {
            return Err(err(node.line, "origin", format!("expected {origin_what}, got {} values", items.len())));
        }
        let mut origin = [0.0; 3];
        for (k, item) in items.iter().enumerate() {
            let field = format!("origin[{k}]");
            let x = float(&field, item, "a number")?;
            if !x.is_finite() {
                return Err(err(item.line, &field, format!("must be finite, got {x}")));
            }
            origin[k] = x;
        }
        if origin[2].abs() > YAW_TOLERANCE_RAD {
            return Err(err(
                items[2].line,
                "origin[2]",
                format!(
                    "yaw {} rad: rotated maps are not supported; locus needs the image axis-aligned with the world \
                     (yaw 0); rotate the image and set the yaw to 0",
                    origin[2]
                ),
            ));
        }

        let (_, node) = get("negate")?;
        let text = scalar("negate", node, "0 or 1")?;
        let negate = match text.trim() {
            "0" | "false" | "False" | "FALSE" => false,
            "1" | "true" | "True" | "TRUE" => true,
            other => return Err(err(node.line, "negate", format!("expected 0 or 1 (or false / true), got `{other}`"))),
        };

        let thresh = |key: &str| -> Result<(f64, usize), WorldError> {
            let (_, node) = get(key)?;
            let t = float(key, node, "a number in [0, 1]")?;
            if !(0.0..=1.0).contains(&t) {
                return Err(err(node.line, key, format!("must be in [0, 1], got {t}")));
            }
            Ok((t, node.line))
        };
        let (occupied_thresh, _) = thresh("occupied_thresh")?;
        let (free_thresh, free_line) = thresh("free_thresh")?;
        if free_thresh > occupied_thresh {
            return Err(err(
                free_line,
                "free_thresh",
                format!("{free_thresh} is above occupied_thresh {occupied_thresh}; free_thresh must not exceed it"),
            ));
        }

        let mode = match doc.entries.get("mode") {
            None => MapMode::Trinary,
            Some((_, node)) => {
                let text = scalar("mode", node, "trinary, scale or raw")?;
                match text.trim().to_ascii_lowercase().as_str() {
                    "trinary" => MapMode::Trinary,
                    "scale" => MapMode::Scale,
                    "raw" => MapMode::Raw,
                    _ => {
                        return Err(err(
                            node.line,
                            "mode",
                            format!("unknown mode `{text}`; expected trinary, scale or raw"),
                        ));
                    }
                }
            }
        };
        Ok(Params { image, image_line, resolution_m, origin, origin_line, negate, occupied_thresh, free_thresh, mode })
    }

    /// The grid value (-1 unknown, 0..=100) of a pixel as Nav2 computes it, read as a cell
    /// state: 0 free, 100 occupied, anything else unknown.
    ///
    /// `rgb_sum` is the sum of the three colour samples, `alpha` the alpha sample (`max` for
    /// an opaque image), `max` the full-scale sample value.
    fn classify(&self, rgb_sum: f64, alpha: Option<f64>, max: f64) -> CellState {
        let (sum, n) = match (self.mode, alpha) {
            (MapMode::Trinary, Some(a)) => (rgb_sum + a, 4.0),
            _ => (rgb_sum, 3.0),
        };
        let shade = sum / n / max;
        let occ = if self.negate { shade } else { 1.0 - shade };
        match self.mode {
            MapMode::Trinary => {
                if self.occupied_thresh < occ {
                    CellState::Occupied
                } else if occ < self.free_thresh {
                    CellState::Free
                } else {
                    CellState::Unknown
                }
            }
            MapMode::Scale => {
                if alpha.is_some_and(|a| a < max) {
                    CellState::Unknown
                } else if self.occupied_thresh < occ {
                    CellState::Occupied
                } else if occ < self.free_thresh {
                    CellState::Free
                } else if self.occupied_thresh > self.free_thresh {
                    let v = ((occ - self.free_thresh) / (self.occupied_thresh - self.free_thresh) * 100.0)
                        .round_ties_even();
                    grid_value_state(v)
                } else {
                    // Equal thresholds and occ exactly on them: Nav2 would divide 0 by 0.
                    CellState::Unknown
                }
            }
            MapMode::Raw => grid_value_state((shade * 255.0).round()),
        }
    }
}

/// An `OccupancyGrid` value read as AMCL reads it.
fn grid_value_state(v: f64) -> CellState {
    if v == 0.0 {
        CellState::Free
    } else if v == 100.0 {
        CellState::Occupied
    } else {
        CellState::Unknown
    }
}

// ---------------------------------------------------------------------------------------------
// Image

/// Classifies every pixel of `img` (row 0 = top).
fn classify_image(img: &DynamicImage, params: &Params) -> Vec<CellState> {
    /// One pass over interleaved samples; grey images (1 or 2 channels) count their value
    /// three times, as the red, green and blue of the equivalent colour pixel.
    fn pass<T: Copy + Into<f64>>(
        samples: &[T],
        channels: usize,
        alpha: bool,
        max: f64,
        params: &Params,
    ) -> Vec<CellState> {
        let colour = if alpha { channels - 1 } else { channels };
        samples
            .chunks_exact(channels)
            .map(|px| {
                let rgb_sum = if colour == 1 { 3.0 * px[0].into() } else { px[..3].iter().map(|&s| s.into()).sum() };
                params.classify(rgb_sum, alpha.then(|| px[channels - 1].into()), max)
            })
            .collect()
    }
    /// 8-bit images have at most 256^channels distinct pixels; grey ones go through a table.
    fn grey8(samples: &[u8], params: &Params) -> Vec<CellState> {
        let table: Vec<CellState> = (0..=255u8).map(|v| params.classify(3.0 * f64::from(v), None, 255.0)).collect();
        samples.iter().map(|&v| table[v as usize]).collect()
    }
    match img {
        DynamicImage::ImageLuma8(b) => grey8(b.as_raw(), params),
        DynamicImage::ImageLumaA8(b) => pass(b.as_raw(), 2, true, 255.0, params),
        DynamicImage::ImageRgb8(b) => pass(b.as_raw(), 3, false, 255.0, params),
        DynamicImage::ImageRgba8(b) => pass(b.as_raw(), 4, true, 255.0, params),
        DynamicImage::ImageLuma16(b) => pass(b.as_raw(), 1, false, 65535.0, params),
        DynamicImage::ImageLumaA16(b) => pass(b.as_raw(), 2, true, 65535.0, params),
        DynamicImage::ImageRgb16(b) => pass(b.as_raw(), 3, false, 65535.0, params),
        DynamicImage::ImageRgba16(b) => pass(b.as_raw(), 4, true, 65535.0, params),
        other => {
            let has_alpha = other.color().has_alpha();
            let rgba = other.to_rgba32f();
            let samples: Vec<f64> = rgba.as_raw().iter().map(|&s| f64::from(s.clamp(0.0, 1.0))).collect();
            if has_alpha {
                pass(&samples, 4, true, 1.0, params)
            } else {
                let rgb: Vec<f64> = samples.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
                pass(&rgb, 3, false, 1.0, params)
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Rectangles

/// A rectangle of cells: columns `col0..col1`, rows `row0..row1` (row 0 = top), ends excluded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct CellRect {
    col0: usize,
    col1: usize,
    row0: usize,
    row1: usize,
}

/// Covers the `true` cells of a `width x height` row-major mask with disjoint rectangles:
/// each maximal run of a row not yet covered grows down over the rows whose maximal run of
/// uncovered solid cells is exactly the same columns. Linear in the number of cells;
/// rectangles come in order of their top-left cell.
fn merge_rectangles(solid: &[bool], width: usize, height: usize) -> Vec<CellRect> {
    let mut covered = vec![false; solid.len()];
    let mut out = Vec::new();
    let open = |covered: &[bool], i: usize| solid[i] && !covered[i];
    for row in 0..height {
        let base = row * width;
        let mut col = 0;
        while col < width {
            if !open(&covered, base + col) {
                col += 1;
                continue;
            }
            let start = col;
            while col < width && open(&covered, base + col) {
                col += 1;
            }
            let end = col;
            let mut row1 = row + 1;
            while row1 < height {
                let b = row1 * width;
                let same = (start..end).all(|c| open(&covered, b + c))
                    && (start == 0 || !open(&covered, b + start - 1))
                    && (end == width || !open(&covered, b + end));
                if !same {
                    break;
                }
                covered[b + start..b + end].fill(true);
                row1 += 1;
            }
            out.push(CellRect { col0: start, col1: end, row0: row, row1 });
        }
    }
    out
}

/// The wall whose solid is exactly `rect`: centre line along the longer side.
fn rect_wall(rect: CellRect, origin: [f64; 2], resolution_m: f64, height_px: usize) -> Wall {
    let x0 = origin[0] + rect.col0 as f64 * resolution_m;
    let x1 = origin[0] + rect.col1 as f64 * resolution_m;
    let y0 = origin[1] + (height_px - rect.row1) as f64 * resolution_m;
    let y1 = origin[1] + (height_px - rect.row0) as f64 * resolution_m;
    if x1 - x0 >= y1 - y0 {
        let y = (y0 + y1) / 2.0;
        Wall { a: [x0, y], b: [x1, y], thickness_m: y1 - y0 }
    } else {
        let x = (x0 + x1) / 2.0;
        Wall { a: [x, y0], b: [x, y1], thickness_m: x1 - x0 }
    }
}

// ---------------------------------------------------------------------------------------------
// Loading

/// Loads a map_server map (its YAML file and the image it names) as a world map.
///
/// Errors name the YAML file, the line and the field (a missing key has no line), or the
/// image file and why: malformed YAML, a missing required key, a resolution that is not a
/// finite number > 0, an origin that is not three finite numbers or has a non-zero yaw, an
/// unknown mode, a threshold outside [0, 1] or `free_thresh` above `occupied_thresh`, a
/// `negate` that is not 0/1 or false/true, an image that cannot be read or decoded, and a map
/// with no free cell (none free, and unknown cells are obstacles or there are none).
pub fn load(yaml_path: &Path, options: &RosMapOptions) -> Result<RosMap, WorldError> {
    let text = std::fs::read_to_string(yaml_path)
        .map_err(|source| WorldError::Io { path: yaml_path.to_path_buf(), source })?;
    let reader = YamlReader { parser: Parser::new_from_str(&text), anchors: HashMap::new(), path: yaml_path, nodes: 0 };
    let doc = reader.document()?;
    let params = Params::from_doc(&doc, yaml_path)?;

    let image_path = {
        let p = Path::new(&params.image);
        if p.is_absolute() { p.to_path_buf() } else { yaml_path.parent().unwrap_or(Path::new("")).join(p) }
    };
    let image_err = |reason: String| WorldError::RosMapImage {
        yaml: yaml_path.to_path_buf(),
        line: params.image_line,
        image: image_path.clone(),
        reason,
    };
    let bytes = std::fs::read(&image_path).map_err(|e| image_err(format!("cannot be read: {e}")))?;
    let img = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .map_err(|e| image_err(format!("cannot be read: {e}")))?
        .decode()
        .map_err(|e| image_err(format!("is not a PGM or PNG image locus can decode: {e}")))?;
    let (width_px, height_px) = (img.width() as usize, img.height() as usize);
    if width_px == 0 || height_px == 0 {
        return Err(image_err(format!("has no pixels ({width_px} x {height_px})")));
    }
    let cells = classify_image(&img, &params);
    drop(img);
    let grid = OccupancyImage {
        width_px,
        height_px,
        resolution_m: params.resolution_m,
        origin_m: [params.origin[0], params.origin[1]],
        cells,
    };
    let (mut occupied_cells, mut free_cells, mut unknown_cells) = (0, 0, 0);
    for c in &grid.cells {
        match c {
            CellState::Occupied => occupied_cells += 1,
            CellState::Free => free_cells += 1,
            CellState::Unknown => unknown_cells += 1,
        }
    }
    let unknown_free = options.unknown == UnknownCells::Free;
    if free_cells == 0 && !(unknown_free && unknown_cells > 0) {
        return Err(image_err(format!(
            "has no free cell: {occupied_cells} occupied and {unknown_cells} unknown ({}) with mode {}, negate {}, \
             occupied_thresh {} and free_thresh {}",
            if unknown_free { "as free" } else { "as obstacles" },
            params.mode,
            u8::from(params.negate),
            params.occupied_thresh,
            params.free_thresh
        )));
    }

    let solid: Vec<bool> = grid
        .cells
        .iter()
        .map(|c| match c {
            CellState::Occupied => true,
            CellState::Unknown => !unknown_free,
            CellState::Free => false,
        })
        .collect();
    let rects = merge_rectangles(&solid, width_px, height_px);
    drop(solid);
    let walls: Vec<Wall> = rects.iter().map(|r| rect_wall(*r, grid.origin_m, grid.resolution_m, height_px)).collect();
    let ox = grid.origin_m;
    let bounds = Bounds {
        min: ox,
        max: [ox[0] + width_px as f64 * grid.resolution_m, ox[1] + height_px as f64 * grid.resolution_m],
    };
    // Every cell corner must be a number of its own: far from 0, rounding swallows a cell
    // (1e19 + 0.05 is 1e19) and the walls would lose their length or thickness. Rounding up to
    // a thousandth of a cell keeps each wall within 0.1 % of its cells, and at least 1 um.
    let far_m = [ox[0], ox[1], bounds.max[0], bounds.max[1]].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if !far_m.is_finite() || far_m * f64::EPSILON > grid.resolution_m * CELL_ROUNDING {
        return Err(WorldError::RosMap {
            yaml: yaml_path.to_path_buf(),
            line: Some(params.origin_line),
            field: Some("origin".into()),
            message: format!(
                "the map reaches ({}, {}) m, too far from 0 for cells of {} m (coordinates there are rounded by \
                 more than a thousandth of a cell); move the origin nearer to 0",
                bounds.max[0], bounds.max[1], grid.resolution_m
            ),
        });
    }
    let name = yaml_path.file_stem().map(|s| s.to_string_lossy().into_owned()).filter(|s| !s.trim().is_empty());
    let map = WorldMap {
        name: name.unwrap_or_else(|| "ros_map".to_string()),
        bounds,
        walls,
        obstacles: Vec::new(),
        anchors: Vec::new(),
        rooms: Vec::new(),
    };
    let info = RosMapInfo {
        yaml_path: yaml_path.to_path_buf(),
        image_path,
        resolution_m: params.resolution_m,
        origin: params.origin,
        width_px,
        height_px,
        mode: params.mode,
        negate: params.negate,
        occupied_thresh: params.occupied_thresh,
        free_thresh: params.free_thresh,
        unknown: options.unknown,
        occupied_cells,
        free_cells,
        unknown_cells,
        rectangles: rects.len(),
    };
    Ok(RosMap { map, info, grid })
}

// ---------------------------------------------------------------------------------------------
// Rasterising

/// A static shape as a parry shape and pose.
fn parry_shape(shape: &StaticShape) -> Option<(Box<dyn Shape>, PPose)> {
    let v = |p: [f64; 2]| Vector::new(p[0], p[1]);
    Some(match shape {
        StaticShape::Box { center, half_extents, angle_rad } => {
            (Box::new(Cuboid::new(v(*half_extents))), PPose::new(v(*center), *angle_rad))
        }
        StaticShape::Circle { center, radius_m } => {
            (Box::new(Ball::new(*radius_m)), PPose::from_translation(v(*center)))
        }
        StaticShape::ConvexPolygon { points } => {
            (Box::new(ConvexPolygon::from_convex_polyline(points.iter().map(|p| v(*p)).collect())?), PPose::IDENTITY)
        }
    })
}

/// Draws `world` on a grid of `resolution_m` cells from its bounds' lower-left corner: a cell
/// is occupied when a solid overlaps it with positive area (touching a face does not count)
/// or when it reaches outside the bounds (the last column and row when the bounds are not a
/// whole number of cells), free otherwise; no cell is unknown.
///
/// Overlap rather than the centre is what makes the round trip hold within one cell: a solid
/// thinner than a cell still blocks, and every point further than a cell's diagonal from the
/// solids of one world is free in the other.
pub fn rasterise(world: &World, resolution_m: f64) -> Result<OccupancyImage, WorldError> {
    let origin = world.map().default_origin();
    if !(resolution_m.is_finite() && resolution_m > 0.0) {
        return Err(WorldError::invalid(
            origin,
            "resolution_m",
            format!("must be a finite number > 0, got {resolution_m}"),
        ));
    }
    let b = world.bounds();
    // Whole cells, without an extra one for rounding: 60 / 0.05 is 1200.0000000000002.
    let cells_along = |extent: f64| ((extent / resolution_m) * (1.0 - 1e-12)).ceil().max(1.0);
    let (w, h) = (cells_along(b.width_m()), cells_along(b.height_m()));
    if w * h > MAX_RASTER_CELLS as f64 {
        return Err(WorldError::invalid(
            origin,
            "resolution_m",
            format!("{resolution_m} m makes {w} x {h} cells, more than {MAX_RASTER_CELLS}; use a coarser resolution"),
        ));
    }
    let (width_px, height_px) = (w as usize, h as usize);
    let mut grid = OccupancyImage {
        width_px,
        height_px,
        resolution_m,
        origin_m: b.min,
        cells: vec![CellState::Free; width_px * height_px],
    };
    // Cells are shrunk by this much on every side, so that a solid only touching one (a face on
    // a cell edge, up to rounding of the coordinates and parry's tolerances) leaves it free.
    let shrink_m = (resolution_m * 1e-4).clamp(BOUNDARY_TOLERANCE_M, 1e-6);
    let half = resolution_m / 2.0 - shrink_m;
    let cell_shape = Cuboid::new(Vector::new(half, half));
    // Cells reaching outside the bounds (by more than the shrink) are not floor.
    let out_x = b.min[0] + width_px as f64 * resolution_m > b.max[0] + shrink_m;
    let out_y = b.min[1] + height_px as f64 * resolution_m > b.max[1] + shrink_m;
    if out_x {
        for row in 0..height_px {
            grid.cells[row * width_px + width_px - 1] = CellState::Occupied;
        }
    }
    if out_y {
        grid.cells[..width_px].fill(CellState::Occupied); // row 0 is the top
    }
    let col_of = |x: f64| ((x - b.min[0]) / resolution_m).floor();
    let row_from_bottom = |y: f64| ((y - b.min[1]) / resolution_m).floor();
    for shape in world.static_shapes() {
        let Some((shape, pose)) = parry_shape(&shape) else { continue };
        let aabb: Aabb = shape.compute_aabb(&pose);
        let c0 = col_of(aabb.mins.x).clamp(0.0, w - 1.0) as usize;
        let c1 = col_of(aabb.maxs.x).clamp(0.0, w - 1.0) as usize;
        let r0 = row_from_bottom(aabb.mins.y).clamp(0.0, h - 1.0) as usize;
        let r1 = row_from_bottom(aabb.maxs.y).clamp(0.0, h - 1.0) as usize;
        for rb in r0..=r1 {
            let row = height_px - 1 - rb;
            let cy = b.min[1] + (rb as f64 + 0.5) * resolution_m;
            for col in c0..=c1 {
                let i = row * width_px + col;
                if grid.cells[i] == CellState::Occupied {
                    continue;
                }
                let cx = b.min[0] + (col as f64 + 0.5) * resolution_m;
                let cell_pose = PPose::from_translation(Vector::new(cx, cy));
                let hit = parry2d_f64::query::intersection_test(&cell_pose, &cell_shape, &pose, shape.as_ref())
                    .map(|r| r.intersecting)
                    // No pair here is unsupported (cuboid against cuboid, ball or convex
                    // polygon); if one were, the cell is taken as solid, never lost.
                    .unwrap_or(true);
                if hit {
                    grid.cells[i] = CellState::Occupied;
                }
            }
        }
    }
    Ok(grid)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A temporary directory holding `map.yaml` (with `yaml`) and the image `files`.
    fn dir_with(yaml: &str, files: &[(&str, &[u8])]) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        for (name, bytes) in files {
            std::fs::write(dir.path().join(name), bytes).unwrap();
        }
        let path = dir.path().join("map.yaml");
        std::fs::write(&path, yaml).unwrap();
        (dir, path)
    }

    /// An ASCII (P2) PGM from rows of grey values.
    fn p2(rows: &[&[u16]], maxval: u16) -> Vec<u8> {
        let mut s = format!("P2\n# hand-made\n{} {}\n{maxval}\n", rows[0].len(), rows.len());
        for r in rows {
            let line: Vec<String> = r.iter().map(|v| v.to_string()).collect();
            s.push_str(&line.join(" "));
            s.push('\n');
        }
        s.into_bytes()
    }

    const YAML: &str = "image: map.pgm\nresolution: 0.5\norigin: [1.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

    /// The 4 x 3 test image, row 0 at the top:
    /// ```text
    /// # # # .      # occupied (0), . free (254), ? unknown (205)
    /// # # . .
    /// . . . ?
    /// ```
    fn tiny_pgm() -> Vec<u8> {
        p2(&[&[0, 0, 0, 254], &[0, 0, 254, 254], &[254, 254, 254, 205]], 255)
    }

    fn load_ok(yaml: &str, files: &[(&str, &[u8])], options: RosMapOptions) -> RosMap {
        let (_dir, path) = dir_with(yaml, files);
        load(&path, &options).unwrap_or_else(|e| panic!("{e}"))
    }

    fn load_err(yaml: &str, files: &[(&str, &[u8])]) -> (WorldError, String) {
        let (_dir, path) = dir_with(yaml, files);
        let e = load(&path, &RosMapOptions::default()).unwrap_err();
        let text = e.to_string();
        let shown = text.replace(&path.display().to_string(), "map.yaml");
        (e, shown)
    }

    fn states(s: &str) -> Vec<CellState> {
        s.chars()
            .filter(|c| !c.is_whitespace())
            .map(|c| match c {
                '#' => CellState::Occupied,
                '.' => CellState::Free,
                _ => CellState::Unknown,
            })
            .collect()
    }

    #[test]
    fn tiny_map_rectangles_orientation_and_origin() {
        let pgm = tiny_pgm();
        let m = load_ok(YAML, &[("map.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states("###. ##.. ...?"));
        assert_eq!((m.info.width_px, m.info.height_px), (4, 3));
        assert_eq!((m.info.occupied_cells, m.info.free_cells, m.info.unknown_cells), (5, 6, 1));
        assert_eq!(m.map.name, "map");
        // Extent 4 x 3 cells of 0.5 m from the origin (1, 2).
        assert_eq!(m.map.bounds, Bounds { min: [1.0, 2.0], max: [3.0, 3.5] });
        // Row 0 (top, y in [3, 3.5]) is the run of 3; it does not grow down because row 1's
        // run is 2 wide. Row 1 (y in [2.5, 3]) makes a 2-wide rectangle. The unknown cell is
        // the bottom-right one (x in [2.5, 3], y in [2, 2.5]); a square is a horizontal wall.
        assert_eq!(
            m.map.walls,
            vec![
                Wall { a: [1.0, 3.25], b: [2.5, 3.25], thickness_m: 0.5 },
                Wall { a: [1.0, 2.75], b: [2.0, 2.75], thickness_m: 0.5 },
                Wall { a: [2.5, 2.25], b: [3.0, 2.25], thickness_m: 0.5 },
            ]
        );
        assert_eq!(m.info.rectangles, 3);
        let w = World::from_map(m.map.clone()).unwrap();
        assert!(!w.is_free([1.1, 3.4], 0.0), "top-left cell is occupied");
        assert!(w.is_free([2.9, 3.4], 0.0), "top-right cell is free");
        assert!(w.is_free([1.1, 2.1], 0.0), "bottom-left cell is free");
        assert!(!w.is_free([2.9, 2.1], 0.0), "bottom-right (unknown) is an obstacle by default");

        // Unknown as free: only the two occupied rectangles.
        let m = load_ok(YAML, &[("map.pgm", &pgm)], RosMapOptions { unknown: UnknownCells::Free });
        assert_eq!(m.map.walls.len(), 2);
        assert!(World::from_map(m.map).unwrap().is_free([2.9, 2.1], 0.0));
    }

    #[test]
    fn identical_runs_merge_downwards_and_tall_rectangles_are_vertical_walls() {
        // A 1-wide column of 3 rows and a 2 x 2 block:
        // # . # #
        // # . # #
        // # . . .
        let pgm = p2(&[&[0, 254, 0, 0], &[0, 254, 0, 0], &[0, 254, 254, 254]], 255);
        let yaml = YAML.replace("origin: [1.0, 2.0, 0.0]", "origin: [0, 0, 0]");
        let m = load_ok(&yaml, &[("map.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(
            m.map.walls,
            vec![
                Wall { a: [0.25, 0.0], b: [0.25, 1.5], thickness_m: 0.5 },
                Wall { a: [1.0, 1.0], b: [2.0, 1.0], thickness_m: 1.0 },
            ]
        );
    }

    #[test]
    fn merge_covers_every_solid_cell_once() {
        // A pseudo-random mask: the rectangles are disjoint and cover exactly the solid cells.
        let (w, h) = (37, 23);
        let mut state = 12345u64;
        let solid: Vec<bool> = (0..w * h)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                !(state >> 33).is_multiple_of(3)
            })
            .collect();
        let mut count = vec![0u8; w * h];
        for r in merge_rectangles(&solid, w, h) {
            assert!(r.col0 < r.col1 && r.row0 < r.row1);
            for row in r.row0..r.row1 {
                for col in r.col0..r.col1 {
                    count[row * w + col] += 1;
                }
            }
        }
        for i in 0..w * h {
            assert_eq!(count[i], u8::from(solid[i]), "cell {i}");
        }
    }

    #[test]
    fn negate_inverts_the_shade() {
        // With negate, dark is free and light is occupied.
        let pgm = p2(&[&[255, 0], &[0, 0]], 255);
        let yaml = YAML.replace("negate: 0", "negate: 1");
        let m = load_ok(&yaml, &[("map.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states("#. .."));
        let yaml = YAML.replace("negate: 0", "negate: true");
        let m = load_ok(&yaml, &[("map.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states("#. .."));
    }

    #[test]
    fn trinary_thresholds_are_strict_and_205_is_free_under_nav2_defaults() {
        // occ = 1 - v/255. Thresholds 0.6 / 0.2: v = 102 has occ 0.6 (not above: unknown),
        // v = 101 is above (occupied), v = 203 has occ 0.204 (not below: unknown), v = 205 has
        // 0.196 (free).
        let pgm = p2(&[&[102, 101, 203, 205]], 255);
        let yaml = YAML.replace("occupied_thresh: 0.65", "occupied_thresh: 0.6").replace("0.196", "0.2");
        let m = load_ok(&yaml, &[("map.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states("?#?."));
        // Nav2's saver pairs grey 205 with free_thresh 0.25: it reads back as free.
        let pgm = p2(&[&[205, 0]], 255);
        let m = load_ok(&YAML.replace("0.196", "0.25"), &[("map.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states(".#"));
        let m = load_ok(YAML, &[("map.pgm", &pgm)], RosMapOptions { unknown: UnknownCells::Free });
        assert_eq!(m.grid.cells, states("?#"), "with ROS 1's 0.196, 205 stays unknown");
    }

    #[test]
    fn scale_mode_rounds_intermediate_values_and_transparency_is_unknown() {
        // Thresholds 0.65 / 0.25 (span 0.4). Grey+alpha PNG pixels (value, alpha):
        // (0, 255) occ 1 occupied; (255, 255) occ 0 free; (153, 255) occ 0.4 -> 37.5 -> 38 unknown;
        // (192, 255) occ 0.2471 < 0.25 free; (0, 254) translucent -> unknown.
        let mut png = Vec::new();
        let img = image::GrayAlphaImage::from_raw(5, 1, vec![0, 255, 255, 255, 153, 255, 192, 255, 0, 254]).unwrap();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        let yaml = YAML.replace("map.pgm", "map.png").replace("0.196", "0.25") + "mode: Scale\n";
        let m = load_ok(&yaml, &[("map.png", &png)], RosMapOptions { unknown: UnknownCells::Free });
        assert_eq!(m.info.mode, MapMode::Scale);
        assert_eq!(m.grid.cells, states("#.?.?"));
        // Just above free_thresh, the scaled value rounds to 0: free. occ = 1 - 190/255 =
        // 0.2549 -> (0.0049 / 0.4) * 100 = 1.2 -> 1: unknown; with free 0.2545 -> 0.1 -> 0: free.
        let pgm = p2(&[&[190, 0]], 255);
        let yaml2 = YAML.replace("0.196", "0.2545") + "mode: scale\n";
        let m = load_ok(&yaml2, &[("map.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states(".#"));
        let yaml2 = YAML.replace("0.196", "0.25") + "mode: scale\n";
        let m = load_ok(&yaml2, &[("map.pgm", &pgm)], RosMapOptions { unknown: UnknownCells::Free });
        assert_eq!(m.grid.cells, states("?#"));
    }

    #[test]
    fn trinary_averages_alpha_in() {
        // Trinary with alpha: shade = (3 v + a) / 4 / 255. A white pixel fully transparent has
        // shade 0.75, occ 0.25: not below 0.25, unknown; opaque white is free; a black opaque
        // one occupied. RGBA: (255, 255, 255, 0), (255, 255, 255, 255), (0, 0, 0, 255).
        let mut png = Vec::new();
        let img = image::RgbaImage::from_raw(3, 1, vec![255, 255, 255, 0, 255, 255, 255, 255, 0, 0, 0, 255]).unwrap();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        let yaml = YAML.replace("map.pgm", "map.png").replace("0.196", "0.25");
        let m = load_ok(&yaml, &[("map.png", &png)], RosMapOptions { unknown: UnknownCells::Free });
        assert_eq!(m.grid.cells, states("?.#"));
        // In raw mode alpha is not averaged: the transparent white is 255 -> above 100, unknown.
        let m = load_ok(
            &(yaml.clone() + "mode: raw\n"),
            &[("map.png", &png)],
            RosMapOptions { unknown: UnknownCells::Free },
        );
        assert_eq!(m.grid.cells, states("??."));
        // RGB colour is averaged: (255, 0, 0) has shade 1/3, occ 2/3 > 0.65: occupied.
        let mut png = Vec::new();
        let img = image::RgbImage::from_raw(2, 1, vec![255, 0, 0, 255, 255, 255]).unwrap();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        let m = load_ok(&yaml, &[("map.png", &png)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states("#."));
    }

    #[test]
    fn raw_mode_reads_grid_values() {
        // raw: value = round(shade * 255); 0 free, 100 occupied, others unknown; negate and the
        // thresholds do not apply.
        let pgm = p2(&[&[0, 100, 50, 255]], 255);
        let yaml = YAML.replace("negate: 0", "negate: 1") + "mode: raw\n";
        let m = load_ok(&yaml, &[("map.pgm", &pgm)], RosMapOptions { unknown: UnknownCells::Free });
        assert_eq!(m.info.mode, MapMode::Raw);
        assert_eq!(m.grid.cells, states(".#??"));
    }

    #[test]
    fn sixteen_bit_and_binary_pgm_and_small_maxval() {
        // P5, 16-bit big-endian: 0 occupied, 65535 free.
        let mut p5 = b"P5\n2 1\n65535\n".to_vec();
        p5.extend_from_slice(&[0, 0, 0xff, 0xff]);
        let m = load_ok(YAML, &[("map.pgm", &p5)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states("#."));
        // 16-bit ASCII with maxval 1000: 100/1000 -> occ 0.9 occupied, 900/1000 -> occ 0.1 free.
        let pgm = p2(&[&[100, 900]], 1000);
        let m = load_ok(YAML, &[("map.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states("#."));
        // 8-bit maxval 15, scaled to 255 by the decoder: 15 -> free, 0 -> occupied.
        let pgm = p2(&[&[15, 0]], 15);
        let m = load_ok(YAML, &[("map.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(m.grid.cells, states(".#"));
    }

    #[test]
    fn yaml_variants_map_server_accepts() {
        let pgm = tiny_pgm();
        // Comments, quoted values, a block sequence, integers for floats, unknown keys,
        // an absolute image path, and an explicit document start.
        let dir = tempfile::tempdir().unwrap();
        let img = dir.path().join("sub dir").join("map.pgm");
        std::fs::create_dir_all(img.parent().unwrap()).unwrap();
        std::fs::write(&img, &pgm).unwrap();
        let yaml = format!(
            "---\n# saved by hand\nimage: \"{}\"  # absolute\nresolution: '0.5'\norigin:\n  - 1\n  - 2\n  - 0\n\
             negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: TRINARY\nextra: {{a: [1, 2]}}\nsampling: 3\n",
            img.display()
        );
        let path = dir.path().join("map.yaml");
        std::fs::write(&path, yaml).unwrap();
        let m = load(&path, &RosMapOptions::default()).unwrap();
        assert_eq!(m.info.image_path, img);
        assert_eq!(m.info.origin, [1.0, 2.0, 0.0]);
        assert_eq!(m.map.bounds.min, [1.0, 2.0]);
        assert_eq!(m.info.rectangles, 3);
    }

    #[test]
    fn each_error_names_file_line_and_field() {
        let pgm = tiny_pgm();
        let files: &[(&str, &[u8])] = &[("map.pgm", &pgm)];
        let cases: Vec<(String, &str)> = vec![
            (
                YAML.replace("resolution: 0.5", "resolution: -0.5"),
                "map.yaml:2: resolution: must be a finite number > 0",
            ),
            (YAML.replace("resolution: 0.5", "resolution: 0"), "map.yaml:2: resolution: must be a finite number > 0"),
            (
                YAML.replace("resolution: 0.5", "resolution: .inf"),
                "map.yaml:2: resolution: must be a finite number > 0",
            ),
            (YAML.replace("resolution: 0.5", "resolution: fine"), "map.yaml:2: resolution: expected metres per pixel"),
            (
                YAML.replace("[1.0, 2.0, 0.0]", "[1.0, 2.0]"),
                "map.yaml:3: origin: expected three numbers [x, y, yaw], got 2 values",
            ),
            (
                YAML.replace("[1.0, 2.0, 0.0]", "1.0"),
                "map.yaml:3: origin: expected three numbers [x, y, yaw], found a scalar",
            ),
            (YAML.replace("[1.0, 2.0, 0.0]", "[1.0, x, 0.0]"), "map.yaml:3: origin[1]: expected a number, got `x`"),
            (YAML.replace("[1.0, 2.0, 0.0]", "[1.0, .nan, 0.0]"), "map.yaml:3: origin[1]: must be finite"),
            (
                YAML.replace("[1.0, 2.0, 0.0]", "[1.0, 2.0, 0.1]"),
                "map.yaml:3: origin[2]: yaw 0.1 rad: rotated maps are not supported",
            ),
            (
                YAML.to_string() + "mode: ternary\n",
                "map.yaml:7: mode: unknown mode `ternary`; expected trinary, scale or raw",
            ),
            (
                YAML.replace("occupied_thresh: 0.65", "occupied_thresh: 1.5"),
                "map.yaml:5: occupied_thresh: must be in [0, 1], got 1.5",
            ),
            (
                YAML.replace("free_thresh: 0.196", "free_thresh: -0.1"),
                "map.yaml:6: free_thresh: must be in [0, 1], got -0.1",
            ),
            (
                YAML.replace("free_thresh: 0.196", "free_thresh: 0.7"),
                "map.yaml:6: free_thresh: 0.7 is above occupied_thresh 0.65",
            ),
            (YAML.replace("negate: 0", "negate: 2"), "map.yaml:4: negate: expected 0 or 1 (or false / true), got `2`"),
            (YAML.replace("negate: 0\n", ""), "map.yaml: negate: missing; a map_server YAML needs"),
            (YAML.replace("image: map.pgm\n", ""), "map.yaml: image: missing"),
            (YAML.replace("image: map.pgm", "image: \"\""), "map.yaml:1: image: is empty"),
            (
                YAML.replace("image: map.pgm", "image:"),
                "map.yaml:1: image: expected the image file name, found nothing",
            ),
            (YAML.replace("origin: [1.0, 2.0, 0.0]", "origin: [1.0, 2.0, 0.0"), "map.yaml:4: malformed YAML at column"),
            (YAML.replace("negate: 0", "negate: 0\n  bad: indent"), "map.yaml:5: malformed YAML"),
            ("- image\n- map.pgm\n".into(), "map.yaml:1: expected a mapping of map_server keys"),
            (
                format!("{YAML}x: {}1{}\n", "[".repeat(100), "]".repeat(100)),
                "map.yaml:7: malformed YAML: nested deeper",
            ),
            (
                format!(
                    "{YAML}a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n{}",
                    (b'b'..=b'z').fold(String::new(), |acc, c| {
                        let prev = if c == b'b' { 'a' } else { (c - 1) as char };
                        let p = format!("*{prev}");
                        acc + &format!(
                            "{}: &{} [{p}, {p}, {p}, {p}, {p}, {p}, {p}, {p}, {p}, {p}]\n",
                            c as char, c as char
                        )
                    })
                ),
                "map.yaml:11: malformed YAML: aliases expand to more than 100000 values",
            ),
            (YAML.to_string() + "resolution: 0.1\n", "map.yaml:7: resolution: given twice (first on line 2)"),
            (String::new(), "map.yaml: image: missing"),
        ];
        for (yaml, expected) in cases {
            let (e, shown) = load_err(&yaml, files);
            assert!(shown.starts_with(expected), "for\n{yaml}\ngot `{shown}`, expected `{expected}...`");
            assert!(matches!(e, WorldError::RosMap { .. }), "{e:?}");
        }
    }

    #[test]
    fn an_origin_too_far_from_zero_for_its_cells_is_rejected_at_the_origin() {
        // Found by fuzzing: at 1.8e19 m a 0.5 m cell rounds away (x + 0.5 == x), which made a
        // map with empty bounds and walls without thickness that the world then rejected
        // without naming the YAML file.
        let pgm = tiny_pgm();
        for origin in ["[-18446744073709551615, 2.0, 0.0]", "[1.0, 1e300, 0.0]", "[1.0, 1.7e308, 0.0]"] {
            let yaml = YAML.replace("[1.0, 2.0, 0.0]", origin);
            let (e, shown) = load_err(&yaml, &[("map.pgm", &pgm)]);
            assert!(matches!(e, WorldError::RosMap { .. }), "{e:?}");
            assert!(shown.starts_with("map.yaml:3: origin: the map reaches ("), "{shown}");
            assert!(shown.contains("too far from 0 for cells of 0.5 m"), "{shown}");
        }
        // Far, but every cell still resolved to a thousandth: a valid world.
        let yaml = YAML.replace("[1.0, 2.0, 0.0]", "[1e9, -1e9, 0.0]");
        World::from_map(load_ok(&yaml, &[("map.pgm", &pgm)], RosMapOptions::default()).map).unwrap();
    }

    #[test]
    fn image_errors_name_the_image_and_why() {
        let (e, shown) = load_err(YAML, &[]);
        match &e {
            WorldError::RosMapImage { image, line, .. } => {
                assert_eq!(image.file_name().unwrap(), "map.pgm");
                assert_eq!(*line, 1);
            }
            other => panic!("{other:?}"),
        }
        assert!(shown.starts_with("map.yaml:1: image `"), "{shown}");
        assert!(shown.contains("map.pgm` cannot be read: "), "{shown}");
        let (_, shown) = load_err(YAML, &[("map.pgm", b"P5\n2 2\n255\n\x00")]);
        assert!(shown.contains("is not a PGM or PNG image locus can decode"), "{shown}");
        let (_, shown) = load_err(YAML, &[("map.pgm", b"GIF89a....")]);
        assert!(shown.contains("is not a PGM or PNG image locus can decode"), "{shown}");
        // No free cell: all occupied, or only unknown ones counted as obstacles.
        let pgm = p2(&[&[0, 0], &[0, 205]], 255);
        let (e, shown) = load_err(YAML, &[("map.pgm", &pgm)]);
        assert!(matches!(e, WorldError::RosMapImage { .. }));
        assert!(shown.contains("has no free cell: 3 occupied and 1 unknown (as obstacles)"), "{shown}");
        let (_dir, path) = dir_with(YAML, &[("map.pgm", &pgm)]);
        load(&path, &RosMapOptions { unknown: UnknownCells::Free }).unwrap();
    }

    #[test]
    fn missing_yaml_is_an_io_error() {
        let e = load(Path::new("/nonexistent/map.yaml"), &RosMapOptions::default()).unwrap_err();
        assert!(matches!(e, WorldError::Io { .. }), "{e:?}");
    }

    #[test]
    fn pgm_and_yaml_output_round_trip() {
        let grid = OccupancyImage {
            width_px: 3,
            height_px: 2,
            resolution_m: 0.05,
            origin_m: [-1.25, 0.1],
            cells: states("#.. .#."),
        };
        let pgm = grid.to_pgm();
        assert_eq!(&pgm[..11], b"P5\n3 2\n255\n");
        assert_eq!(&pgm[11..], &[0, 254, 254, 254, 0, 254]);
        let yaml = grid.yaml("out.pgm");
        assert_eq!(
            yaml,
            "image: out.pgm\nmode: trinary\nresolution: 0.05\norigin: [-1.25, 0.1, 0.0]\nnegate: 0\n\
             occupied_thresh: 0.65\nfree_thresh: 0.25\n"
        );
        let m = load_ok(&yaml, &[("out.pgm", &pgm)], RosMapOptions::default());
        assert_eq!(m.grid, grid);
        assert!(grid.yaml("my map.pgm").starts_with("image: \"my map.pgm\"\n"));
    }

    #[test]
    fn rasterise_marks_overlap_not_touch() {
        // A 2 x 1 m world, one wall x in [0.4, 0.6] (faces on cell edges at 0.1 m cells),
        // a thin wall (2 cm) inside one column, and bounds that are not whole cells.
        let map = WorldMap {
            name: "r".into(),
            bounds: Bounds { min: [0.0, 0.0], max: [1.05, 0.5] },
            walls: vec![
                Wall { a: [0.5, 0.0], b: [0.5, 0.5], thickness_m: 0.2 },
                Wall { a: [0.85, 0.0], b: [0.85, 0.5], thickness_m: 0.02 },
            ],
            obstacles: vec![],
            anchors: vec![],
            rooms: vec![],
        };
        let w = World::from_map(map).unwrap();
        let g = rasterise(&w, 0.1).unwrap();
        assert_eq!((g.width_px, g.height_px), (11, 5));
        for row in 0..5 {
            let line: String =
                (0..11).map(|c| if g.cell(c, row) == Some(CellState::Occupied) { '#' } else { '.' }).collect();
            assert_eq!(line, "....##..#.#", "row {row}");
        }
        assert!(rasterise(&w, 0.0).is_err());
        assert!(rasterise(&w, 1e-6).unwrap_err().to_string().contains("coarser resolution"));
    }
}
