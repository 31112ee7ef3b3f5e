//! Loader for the ETH Walking Pedestrians (EWAP) dataset (Pellegrini et al., ICCV 2009), the
//! 360 recorded paths at the ETH main building entrance used in thesis section 4.4.2.
//!
//! A sequence directory (e.g. `seq_eth/`) holds, among others:
//! - `obsmat.txt`: one observation per line, 8 numbers
//!   `frame ped_id pos_x pos_z pos_y v_x v_z v_y` (metres, m/s; `pos_z` is always 0). Only
//!   frame, id and the planar position are used: velocities are re-derived from positions
//!   by whoever needs them.
//! - `map.xml`: obstacles in world metres, `<Line x1 y1 x2 y2 thickness/>` and
//!   `<Circle x y radius/>` (for `seq_eth` four lines: the building walls around the
//!   entrance, no circles).
//!
//! The data are read from where the user keeps them; never copy them into the repository.

use std::collections::BTreeMap;
use std::path::Path;

use quick_xml::events::{BytesStart, Event};

use crate::error::WorldError;
use crate::map::{Bounds, Obstacle, Wall, WorldMap};
use crate::paths::{PathSample, RecordedPath};
use crate::world::World;

/// The dataset's annotation period (its `info.txt`: "annotation was done at 2.5 fps, that is
/// with a timestep of 0.4 seconds").
pub const ANNOTATION_PERIOD_S: f64 = 0.4;

/// Thickness given to the walls built from `<Line>` elements. The files' `thickness="1"` is a
/// drawing stroke width, not metres: as metres it would put recorded pedestrians (the closest
/// passes 0.41 m from a line in `seq_eth`) inside the wall. 10 cm keeps every recorded sample
/// outside the walls while still blocking rays.
pub const WALL_THICKNESS_M: f64 = 0.1;

/// Margin added on every side of the extent of the data (paths and map elements) to make the
/// world's bounds, so that paths starting at the edge of the camera view are inside.
pub const BOUNDS_MARGIN_M: f64 = 1.0;

/// A loaded EWAP sequence: its world (walls from `map.xml`) and its recorded paths.
#[derive(Clone, Debug)]
pub struct EwapDataset {
    /// Bounds around the data, walls and circles from `map.xml`.
    pub world: World,
    /// One path per pedestrian with at least 2 observations, sorted by id.
    pub paths: Vec<RecordedPath>,
}

/// Loads the EWAP sequence in `dir` (the directory holding `obsmat.txt` and `map.xml`).
///
/// Errors name the path: a missing directory or file, a malformed line (file, line number
/// and what was expected), or a dataset without any pedestrian observed twice.
pub fn load(dir: &Path) -> Result<EwapDataset, WorldError> {
    if !dir.is_dir() {
        return Err(WorldError::dataset(
            dir,
            None,
            "not a directory; expected an EWAP sequence directory such as `ewap/seq_eth` with obsmat.txt and map.xml",
        ));
    }
    let read = |name: &str| {
        let path = dir.join(name);
        std::fs::read_to_string(&path)
            .map(|text| (path.clone(), text))
            .map_err(|source| WorldError::Io { path, source })
    };
    let (obs_path, obs_text) = read("obsmat.txt")?;
    let (map_path, map_text) = read("map.xml")?;
    let paths = parse_obsmat(&obs_text, &obs_path)?;
    if paths.is_empty() {
        return Err(WorldError::dataset(
            &obs_path,
            None,
            "no pedestrian is observed at least twice; the dataset is empty",
        ));
    }
    let (walls, obstacles) = parse_map_xml(&map_text, &map_path)?;

    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut grow = |p: [f64; 2], r: f64| {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k] - r);
            hi[k] = hi[k].max(p[k] + r);
        }
    };
    for s in paths.iter().flat_map(|p| &p.samples) {
        grow(s.position(), 0.0);
    }
    for w in &walls {
        grow(w.a, w.thickness_m / 2.0);
        grow(w.b, w.thickness_m / 2.0);
    }
    for o in &obstacles {
        if let Obstacle::Circle { center, radius_m } = o {
            grow(*center, *radius_m);
        }
    }
    let bounds = Bounds {
        min: [lo[0] - BOUNDS_MARGIN_M, lo[1] - BOUNDS_MARGIN_M],
        max: [hi[0] + BOUNDS_MARGIN_M, hi[1] + BOUNDS_MARGIN_M],
    };
    let seq = dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned());
    let map =
        WorldMap { name: format!("ewap/{seq}"), bounds, walls, obstacles, anchors: Vec::new(), rooms: Vec::new() };
    let world = World::from_map_with_origin(map, &map_path.display().to_string())?;
    Ok(EwapDataset { world, paths })
}

/// Parses the text of an `obsmat.txt` (`origin` names it in errors) into paths.
///
/// Frame numbers are video frames: in `seq_eth` they run from 780 to 12381 and a pedestrian's
/// consecutive annotations are 6 frames apart, i.e. the 0.4 s annotation step
/// ([`ANNOTATION_PERIOD_S`]) spans 6 frames of a 15 fps video. The step in frames is taken
/// from the data (the most common gap between consecutive observations of a pedestrian,
/// which also covers sequences annotated every 10 frames), and
/// `t_s = (frame - first frame of the file) * 0.4 / step`. All paths therefore share one
/// clock and pedestrians that walked together stay together. Frame numbers need not be
/// multiples of the step (in `seq_eth` the offset changes along the file: frames are 0, 3 or
/// 5 modulo 6); every frame keeps its true time. Gaps in a pedestrian's track (none in
/// `seq_eth`) are kept as they are, so interpolation bridges them.
///
/// Samples are sorted by time, paths by id; paths with fewer than 2 samples are dropped.
/// Empty lines are skipped; any other line must hold 8 numbers.
pub fn parse_obsmat(text: &str, origin: &Path) -> Result<Vec<RecordedPath>, WorldError> {
    const COLUMNS: [&str; 8] = ["frame", "ped_id", "pos_x", "pos_z", "pos_y", "v_x", "v_z", "v_y"];
    // id -> (frame, x, y, line)
    let mut by_id: BTreeMap<u32, Vec<(u64, f64, f64, usize)>> = BTreeMap::new();
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let err = |msg: String| WorldError::dataset(origin, Some(line_no), msg);
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != COLUMNS.len() {
            return Err(err(format!(
                "expected 8 numbers `frame ped_id pos_x pos_z pos_y v_x v_z v_y`, found {} field(s)",
                fields.len()
            )));
        }
        let mut values = [0.0; 8];
        for (k, f) in fields.iter().enumerate() {
            let x: f64 = f
                .parse()
                .map_err(|_| err(format!("column {} ({}): expected a number, found `{f}`", k + 1, COLUMNS[k])))?;
            if !x.is_finite() {
                return Err(err(format!("column {} ({}): expected a finite number, found `{f}`", k + 1, COLUMNS[k])));
            }
            values[k] = x;
        }
        let whole = |k: usize| -> Result<u64, WorldError> {
            let x = values[k];
            if x >= 0.0 && x.fract() == 0.0 && x <= f64::from(u32::MAX) {
                Ok(x as u64)
            } else {
                Err(err(format!(
                    "column {} ({}): expected a non-negative whole number, found `{}`",
                    k + 1,
                    COLUMNS[k],
                    fields[k]
                )))
            }
        };
        let frame = whole(0)?;
        let id = whole(1)? as u32; // <= u32::MAX by `whole`
        by_id.entry(id).or_default().push((frame, values[2], values[4], line_no));
    }

    for (id, obs) in by_id.iter_mut() {
        obs.sort_by_key(|o| (o.0, o.3));
        if let Some(w) = obs.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(WorldError::dataset(
                origin,
                Some(w[1].3),
                format!("pedestrian {id} is observed twice at frame {} (also on line {})", w[0].0, w[0].3),
            ));
        }
    }

    let mut gap_counts: BTreeMap<u64, usize> = BTreeMap::new();
    for obs in by_id.values() {
        for w in obs.windows(2) {
            *gap_counts.entry(w[1].0 - w[0].0).or_default() += 1;
        }
    }
    // Most common gap; ties go to the smaller gap (BTreeMap order + strict comparison).
    let Some(step_frames) = gap_counts.iter().fold(None, |best: Option<(u64, usize)>, (&g, &c)| match best {
        Some((_, bc)) if bc >= c => best,
        _ => Some((g, c)),
    }) else {
        return Ok(Vec::new()); // nobody is observed twice
    };
    let frame_period_s = ANNOTATION_PERIOD_S / step_frames.0 as f64;
    let first_frame = by_id.values().flat_map(|o| o.iter().map(|x| x.0)).min().unwrap_or(0);

    Ok(by_id
        .into_iter()
        .filter(|(_, obs)| obs.len() >= 2)
        .map(|(id, obs)| RecordedPath {
            id,
            samples: obs
                .into_iter()
                .map(|(frame, x_m, y_m, _)| PathSample { t_s: (frame - first_frame) as f64 * frame_period_s, x_m, y_m })
                .collect(),
        })
        .collect())
}

/// 1-based line of byte offset `pos` in `text`.
fn line_at(text: &str, pos: usize) -> usize {
    1 + text.as_bytes()[..pos.min(text.len())].iter().filter(|&&b| b == b'\n').count()
}

/// Parses the text of a `map.xml` (`origin` names it in errors): every `<Line>` becomes a
/// wall of [`WALL_THICKNESS_M`], every `<Circle>` a circle obstacle. Other elements (the
/// `<Trial>`/`<obstacles>` wrappers, empty `<Points/>`) carry no geometry and are skipped.
pub fn parse_map_xml(text: &str, origin: &Path) -> Result<(Vec<Wall>, Vec<Obstacle>), WorldError> {
    let mut reader = quick_xml::Reader::from_str(text);
    let mut walls = Vec::new();
    let mut obstacles = Vec::new();
    loop {
        let before = reader.buffer_position() as usize;
        let event = reader.read_event().map_err(|e| {
            WorldError::dataset(
                origin,
                Some(line_at(text, reader.error_position() as usize)),
                format!("malformed XML: {e}"),
            )
        })?;
        // The element starts at the first '<' after the previous event.
        let tag_pos = text.get(before..).and_then(|rest| rest.find('<')).map_or(before, |o| before + o);
        let line = line_at(text, tag_pos);
        let element = match &event {
            Event::Empty(e) | Event::Start(e) => e,
            Event::Eof => break,
            _ => continue,
        };
        match element.local_name().as_ref() {
            "Line" => {
                let [x1, y1, x2, y2] = numbers(element, ["x1", "y1", "x2", "y2"], origin, line)?;
                if (x2 - x1).hypot(y2 - y1) < 1e-9 {
                    return Err(WorldError::dataset(origin, Some(line), "<Line> has zero length (x1,y1 equals x2,y2)"));
                }
                walls.push(Wall { a: [x1, y1], b: [x2, y2], thickness_m: WALL_THICKNESS_M });
            }
            "Circle" => {
                let [x, y, radius] = numbers(element, ["x", "y", "radius"], origin, line)?;
                if radius <= 0.0 {
                    return Err(WorldError::dataset(
                        origin,
                        Some(line),
                        format!("<Circle> radius must be > 0, found {radius}"),
                    ));
                }
                obstacles.push(Obstacle::Circle { center: [x, y], radius_m: radius });
            }
            _ => {}
        }
    }
    Ok((walls, obstacles))
}

/// The finite numeric attributes `names` of an element.
fn numbers<const N: usize>(
    element: &BytesStart<'_>,
    names: [&str; N],
    origin: &Path,
    line: usize,
) -> Result<[f64; N], WorldError> {
    let tag = element.local_name().as_ref().to_string();
    let err = |msg: String| WorldError::dataset(origin, Some(line), msg);
    let mut out = [0.0; N];
    for (k, name) in names.iter().enumerate() {
        let attr = element
            .try_get_attribute(name)
            .map_err(|e| err(format!("<{tag}>: malformed attributes: {e}")))?
            .ok_or_else(|| err(format!("<{tag}> needs the attribute `{name}` (expected {})", names.join(", "))))?;
        let raw = attr.value.to_string();
        out[k] = raw
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| err(format!("<{tag}> attribute {name}=\"{raw}\" is not a finite number")))?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn origin() -> PathBuf {
        PathBuf::from("inline/obsmat.txt")
    }

    const OBS: &str = "\
   7.8000000e+02   1.0000000e+00   8.4568443e+00   0.0000000e+00   3.5880664e+00   1.6717144e+00   0.0000000e+00   1.7629183e-01
   7.8600000e+02   1.0000000e+00   9.1255301e+00   0.0000000e+00   3.6585832e+00   1.6628772e+00   0.0000000e+00   3.2672255e-01

   8.0400000e+02   2.0000000e+00   1.3017548e+01   0.0000000e+00   5.7825914e+00  -2.3244442e+00   0.0000000e+00  -7.6605938e-02
   7.9200000e+02   1.0000000e+00   9.7871460e+00   0.0000000e+00   3.8494445e+00   1.6833339e+00   0.0000000e+00   3.7108399e-01
   8.1000000e+02   2.0000000e+00   1.2087770e+01   0.0000000e+00   5.7519490e+00  -1.5890517e+00   0.0000000e+00  -6.5971055e-02
   9.0000000e+02   3.0000000e+00   0.0000000e+00   0.0000000e+00   0.0000000e+00   0.0000000e+00   0.0000000e+00   0.0000000e+00
";

    #[test]
    fn parses_paths_sorted_with_times_from_frames() {
        let paths = parse_obsmat(OBS, &origin()).unwrap();
        // Pedestrian 3 has a single sample and is dropped.
        assert_eq!(paths.iter().map(|p| p.id).collect::<Vec<_>>(), vec![1, 2]);
        let p1 = &paths[0];
        // 6 frames per 0.4 s step; the first frame of the file (780) is t = 0.
        let t: Vec<f64> = p1.samples.iter().map(|s| s.t_s).collect();
        assert_eq!(t.len(), 3);
        for (got, want) in t.iter().zip([0.0, 0.4, 0.8]) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        assert_eq!(p1.samples[2].position(), [9.7871460, 3.8494445]);
        // Pedestrian 2 starts at frame 804: (804 - 780) / 6 * 0.4 = 1.6 s.
        assert!((paths[1].samples[0].t_s - 1.6).abs() < 1e-12);
    }

    #[test]
    fn malformed_lines_name_the_line() {
        let bad = "780 1 8.4 0 3.5 1.6 0 0.17\n786 1 9.1 0 3.6 1.6\n";
        let e = parse_obsmat(bad, &origin()).unwrap_err();
        assert!(matches!(e, WorldError::Dataset { line: Some(2), .. }), "{e:?}");
        assert!(e.to_string().starts_with("inline/obsmat.txt:2: expected 8 numbers"), "{e}");

        let bad = "780 1 8.4 0 3.5 1.6 0 0.17\n786 1 abc 0 3.6 1.6 0 0\n";
        let e = parse_obsmat(bad, &origin()).unwrap_err();
        assert!(e.to_string().contains(":2: column 3 (pos_x): expected a number, found `abc`"), "{e}");

        let bad = "780.5 1 8.4 0 3.5 1.6 0 0.17\n";
        let e = parse_obsmat(bad, &origin()).unwrap_err();
        assert!(e.to_string().contains(":1: column 1 (frame): expected a non-negative whole number"), "{e}");

        let dup = "780 1 8.4 0 3.5 1.6 0 0.17\n780 1 8.5 0 3.5 1.6 0 0.17\n";
        let e = parse_obsmat(dup, &origin()).unwrap_err();
        assert!(e.to_string().contains(":2: pedestrian 1 is observed twice at frame 780 (also on line 1)"), "{e}");
    }

    #[test]
    fn nobody_observed_twice_gives_no_paths() {
        assert!(parse_obsmat("780 1 8.4 0 3.5 1.6 0 0.17\n", &origin()).unwrap().is_empty());
        assert!(parse_obsmat("", &origin()).unwrap().is_empty());
    }

    #[test]
    fn map_xml_lines_and_circles() {
        let xml = r#"<?xml version="1.0"?>
<Trial xmlns="https://github.com/amiryanj/OpenTraj"><obstacles>
  <Line x1="-0.793" y1="-0.595" x2="14.167" y2="-0.727" thickness="1" />
  <Circle x="3" y="4" radius="0.5"/>
  <Points />
</obstacles></Trial>"#;
        let (walls, obstacles) = parse_map_xml(xml, Path::new("map.xml")).unwrap();
        assert_eq!(walls, vec![Wall { a: [-0.793, -0.595], b: [14.167, -0.727], thickness_m: WALL_THICKNESS_M }]);
        assert_eq!(obstacles, vec![Obstacle::Circle { center: [3.0, 4.0], radius_m: 0.5 }]);

        let bad = "<Trial>\n  <Line x1=\"0\" y1=\"0\" x2=\"1\" />\n</Trial>";
        let e = parse_map_xml(bad, Path::new("map.xml")).unwrap_err();
        assert_eq!(e.to_string(), "map.xml:2: <Line> needs the attribute `y2` (expected x1, y1, x2, y2)");

        let bad = "<Trial>\n\n  <Circle x=\"0\" y=\"zero\" radius=\"1\" />\n</Trial>";
        let e = parse_map_xml(bad, Path::new("map.xml")).unwrap_err();
        assert_eq!(e.to_string(), "map.xml:3: <Circle> attribute y=\"zero\" is not a finite number");

        let bad = "<Trial>\n<Line x1=\"0\" y1=\"0\" x2=\"1\" y2=\"1\"></Oops>";
        let e = parse_map_xml(bad, Path::new("map.xml")).unwrap_err();
        assert!(e.to_string().starts_with("map.xml:2: malformed XML"), "{e}");
    }
}
