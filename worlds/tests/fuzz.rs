//! Fuzzing the loaders of user files (issue 9): RON maps (mutated built-ins and random
//! geometry), ROS map_server maps (mutated YAML with tiny PGM/PNG images, whole and damaged)
//! and EWAP datasets (mutated obsmat.txt and map.xml). Properties: no input panics, every
//! rejection names its file (and line or field), and whatever a loader accepts is a valid
//! world. Bounded and reproducible; see `tests/common/fuzzing.rs` for running longer.

#[path = "../../tests/common/fuzzing.rs"]
mod fuzzing;

use fuzzing::{apply, apply_bytes, byte_edits, fuzz, mutations};
use locus_worlds::rosmap::{self, RosMapOptions, UnknownCells};
use locus_worlds::{Anchor, Bounds, Obstacle, Room, Wall, World, WorldError, WorldMap, ewap};
use proptest::prelude::*;

const MAPS: &[(&str, &str)] = &[
    ("uwb_arena", include_str!("../maps/uwb_arena.ron")),
    ("uwb_hall", include_str!("../maps/uwb_hall.ron")),
    ("corridor", include_str!("../maps/corridor.ron")),
    ("floor", include_str!("../maps/floor.ron")),
    ("rfid_corridor", include_str!("../maps/rfid_corridor.ron")),
    ("rfid_open", include_str!("../maps/rfid_open.ron")),
    ("walker_lab", include_str!("../maps/walker_lab.ron")),
];

/// Queries a loaded world answers for anyone (planners, sensors, `locus map export`); none
/// may panic, whatever the geometry.
fn exercise(w: &World) {
    let b = *w.bounds();
    let c = b.center();
    let _ = w.clearance(c);
    let _ = w.is_free(c, 0.2);
    let _ = w.ray_cast(b.min, [1.0, 0.0], b.width_m());
    let _ = w.line_of_sight(b.min, b.max);
    let _ = w.segment_crossings(b.min, b.max);
    let _ = w.outline_polylines();
    // A raster of about 40 x 40 cells, as `locus map export` would draw it.
    let _ = rosmap::rasterise(w, b.width_m().max(b.height_m()) / 40.0);
}

/// A map loaded from RON: accepted (then a valid world), or rejected naming `origin`.
fn check_map_result(r: Result<World, WorldError>, origin: &str) -> Result<&'static str, String> {
    match r {
        Ok(w) => {
            exercise(&w);
            Ok("accepted")
        }
        Err(e @ (WorldError::Parse { .. } | WorldError::Invalid { .. })) => {
            let text = e.to_string();
            if !text.starts_with(origin) {
                return Err(format!("error does not name {origin}: {text}"));
            }
            if let WorldError::Parse { line: 0, .. } | WorldError::Parse { column: 0, .. } = e {
                return Err(format!("parse error without a position: {text}"));
            }
            if let WorldError::Invalid { field, .. } = &e
                && field.is_empty()
            {
                return Err(format!("validation error without a field: {text}"));
            }
            Ok(if matches!(e, WorldError::Parse { .. }) { "parse error" } else { "invalid" })
        }
        Err(e) => Err(format!("unexpected kind of error: {e:?}")),
    }
}

#[test]
fn mutated_map_files_are_loaded_or_rejected_with_their_position() {
    let strategy = (0..MAPS.len(), mutations(4)).prop_map(|(k, m)| (MAPS[k].0, apply(MAPS[k].1, &m)));
    fuzz("worlds/map_ron", 1500, strategy, |(name, text)| {
        let origin = format!("fuzz/{name}.ron");
        check_map_result(World::from_ron_str(text, &origin), &origin)
    });
}

/// Coordinates on a coarse grid (so that points coincide, line up and touch), now and then a
/// tiny offset or a huge value.
fn coord() -> impl Strategy<Value = f64> {
    prop_oneof![
        40 => (-2i32..8).prop_map(|k| f64::from(k) * 0.5),
        4 => (-2i32..8, prop_oneof![Just(1e-12), Just(-1e-10), Just(1e-7)]).prop_map(|(k, e)| f64::from(k) * 0.5 + e),
        1 => prop_oneof![Just(1e15), Just(-1e15), Just(1e300), Just(f64::MIN_POSITIVE), Just(f64::NAN)],
    ]
}

fn point() -> impl Strategy<Value = [f64; 2]> {
    [coord(), coord()]
}

/// A polygon: mostly star-shaped around a point (simple unless points coincide or line up),
/// else any points.
fn polygon() -> impl Strategy<Value = Vec<[f64; 2]>> {
    let star = (point(), proptest::collection::vec((0u32..16, 1u32..5), 3..8)).prop_map(|(c, mut spokes)| {
        spokes.sort_by_key(|s| s.0);
        spokes
            .iter()
            .map(|&(k, r)| {
                let a = f64::from(k) * std::f64::consts::PI / 8.0;
                [c[0] + f64::from(r) * 0.5 * a.cos(), c[1] + f64::from(r) * 0.5 * a.sin()]
            })
            .collect()
    });
    prop_oneof![3 => star, 1 => proptest::collection::vec(point(), 0..7)]
}

fn random_map() -> impl Strategy<Value = WorldMap> {
    let wall = (
        point(),
        point(),
        prop_oneof![4 => Just(0.1), 4 => Just(1.0), 1 => Just(1e-9), 1 => Just(0.0), 1 => Just(1e15)],
    )
        .prop_map(|(a, b, thickness_m)| Wall { a, b, thickness_m });
    let obstacle = prop_oneof![
        1 => (point(), prop_oneof![4 => Just(0.5), 1 => Just(1e-9), 1 => Just(-1.0), 1 => Just(1e300)])
            .prop_map(|(center, radius_m)| Obstacle::Circle { center, radius_m }),
        3 => polygon().prop_map(|points| Obstacle::Polygon { points }),
    ];
    let names = prop_oneof![8 => Just("a".to_string()), 8 => Just("b".to_string()), 1 => Just(String::new())];
    let anchor = (names.clone(), point()).prop_map(|(name, position)| Anchor { name, position, height_m: 1.0 });
    let room = (names, polygon(), proptest::collection::vec(point(), 0..2))
        .prop_map(|(name, polygon, door_points)| Room { name, polygon, door_points });
    let bounds = prop_oneof![
        6 => Just(Bounds { min: [-1.5, -1.5], max: [6.5, 6.5] }),
        1 => (point(), point()).prop_map(|(min, max)| Bounds { min, max }),
    ];
    (
        bounds,
        proptest::collection::vec(wall, 0..4),
        proptest::collection::vec(obstacle, 0..4),
        proptest::collection::vec(anchor, 0..3),
        proptest::collection::vec(room, 0..2),
    )
        .prop_map(|(bounds, walls, obstacles, anchors, rooms)| WorldMap {
            name: "random".into(),
            bounds,
            walls,
            obstacles,
            anchors,
            rooms,
        })
}

#[test]
fn random_maps_are_loaded_or_rejected_with_their_field() {
    fuzz("worlds/map_random", 3000, random_map(), |map| {
        // Through RON text, as a map file would come (non-finite numbers included).
        let text = ron::ser::to_string(map).map_err(|e| format!("cannot write the map as RON: {e}"))?;
        let via_text = check_map_result(World::from_ron_str(&text, "random.ron"), "random.ron")?;
        let direct = check_map_result(World::from_map(map.clone()), "map 'random'")?;
        if via_text != direct {
            return Err(format!("the map as RON is {via_text}, as a value {direct}"));
        }
        Ok(direct)
    });
}

// ---------------------------------------------------------------------------------------------
// ROS map_server maps

/// A map_server YAML naming `image`.
fn yaml_for(image: &str) -> String {
    format!(
        "image: {image}\nmode: trinary\nresolution: 0.05\norigin: [-1.0, -2.5, 0.0]\nnegate: 0\n\
         occupied_thresh: 0.65\nfree_thresh: 0.25\n"
    )
}

/// A tiny image file: a PGM (binary or ASCII, any maxval, a pixel count that may not match
/// the header) or a PNG of one of the colour types map savers use.
fn image_file() -> impl Strategy<Value = (&'static str, Vec<u8>)> {
    let dim = || prop_oneof![6 => 0u32..5, 1 => Just(65_536u32), 1 => Just(u32::MAX)];
    let maxval = prop_oneof![Just(255u32), Just(65_535), Just(1), Just(0), Just(100), Just(65_536)];
    let pgm = (any::<bool>(), dim(), dim(), maxval, proptest::collection::vec(any::<u8>(), 0..40)).prop_map(
        |(binary, w, h, max, data)| {
            let mut bytes = format!("{} {w} {h}\n{max}\n", if binary { "P5" } else { "P2" }).into_bytes();
            if binary {
                bytes.extend(&data);
            } else {
                bytes.extend(data.iter().map(|b| b.to_string()).collect::<Vec<_>>().join(" ").bytes());
            }
            ("map.pgm", bytes)
        },
    );
    let png = (0usize..6, 1u32..5, 1u32..5, proptest::collection::vec(any::<u8>(), 64)).prop_map(|(kind, w, h, px)| {
        use image::{DynamicImage, ImageBuffer};
        let n = (w * h) as usize;
        let grey = |c: usize| -> Vec<u8> { (0..n * c).map(|i| px[i % px.len()]).collect() };
        let img = match kind {
            0 => DynamicImage::ImageLuma8(ImageBuffer::from_raw(w, h, grey(1)).expect("size")),
            1 => DynamicImage::ImageLumaA8(ImageBuffer::from_raw(w, h, grey(2)).expect("size")),
            2 => DynamicImage::ImageRgb8(ImageBuffer::from_raw(w, h, grey(3)).expect("size")),
            3 => DynamicImage::ImageRgba8(ImageBuffer::from_raw(w, h, grey(4)).expect("size")),
            4 => DynamicImage::ImageLuma16(
                ImageBuffer::from_raw(w, h, grey(1).iter().map(|&v| u16::from(v) * 257).collect()).expect("size"),
            ),
            _ => DynamicImage::ImageRgba16(
                ImageBuffer::from_raw(w, h, grey(4).iter().map(|&v| u16::from(v) * 257).collect()).expect("size"),
            ),
        };
        let mut bytes = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png).expect("encode PNG");
        ("map.png", bytes)
    });
    (prop_oneof![pgm, png], proptest::option::weighted(0.3, byte_edits(3)))
        .prop_map(|((name, bytes), edits)| (name, edits.map_or(bytes.clone(), |e| apply_bytes(&bytes, &e))))
}

/// One map_server map: its YAML (mutated or not), its image, and how unknown cells read.
#[derive(Debug)]
struct RosCase {
    yaml: String,
    image_name: &'static str,
    image: Vec<u8>,
    unknown_free: bool,
}

fn ros_case() -> impl Strategy<Value = RosCase> {
    (image_file(), proptest::option::weighted(0.6, mutations(3)), any::<bool>()).prop_map(
        |((image_name, image), edits, unknown_free)| {
            let yaml = yaml_for(image_name);
            RosCase { yaml: edits.map_or(yaml.clone(), |e| apply(&yaml, &e)), image_name, image, unknown_free }
        },
    )
}

#[test]
fn mutated_ros_maps_are_loaded_or_rejected_naming_the_yaml() {
    let dir = tempfile::tempdir().expect("temp dir");
    let yaml_path = dir.path().join("map.yaml");
    fuzz("worlds/rosmap", 1500, ros_case(), |case| {
        std::fs::write(&yaml_path, &case.yaml).map_err(|e| e.to_string())?;
        std::fs::write(dir.path().join(case.image_name), &case.image).map_err(|e| e.to_string())?;
        let unknown = if case.unknown_free { UnknownCells::Free } else { UnknownCells::Obstacle };
        let r = rosmap::load(&yaml_path, &RosMapOptions { unknown });
        // The other image may linger from an earlier case; a YAML naming it loads it.
        let _ = std::fs::remove_file(dir.path().join(case.image_name));
        match r {
            Ok(map) => {
                let w = World::from_map(map.map).map_err(|e| format!("accepted map is not a valid world: {e}"))?;
                exercise(&w);
                Ok("accepted")
            }
            Err(e @ (WorldError::RosMap { .. } | WorldError::RosMapImage { .. })) => {
                let text = e.to_string();
                if !text.starts_with(&yaml_path.display().to_string()) {
                    return Err(format!("error does not name the YAML file: {text}"));
                }
                Ok(if matches!(e, WorldError::RosMap { .. }) { "yaml error" } else { "image error" })
            }
            Err(e) => Err(format!("unexpected kind of error: {e:?}")),
        }
    });
}

// ---------------------------------------------------------------------------------------------
// EWAP datasets

/// An `obsmat.txt` in the dataset's layout: 3 pedestrians, 6 frames apart.
fn obsmat() -> String {
    let mut s = String::new();
    for (id, x0, y0) in [(1, 8.45, 3.58), (2, 13.0, 5.78), (3, 2.0, -1.0)] {
        for k in 0..4 {
            let frame = 780 + 6 * k + 4 * id;
            let (x, y) = (x0 + 0.6 * f64::from(k), y0 + 0.1 * f64::from(k));
            s += &format!(
                "   {:.7e}   {:.7e}   {x:.7e}   0.0000000e+00   {y:.7e}   1.5e+00   0.0000000e+00   2.5e-01\n",
                f64::from(frame),
                f64::from(id)
            );
        }
    }
    s
}

/// A `map.xml` in the dataset's layout: wrappers, lines, a circle, empty points.
const MAP_XML: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<Trial xmlns="https://github.com/amiryanj/OpenTraj">
<obstacles>
  <Line x1="-0.793" y1="-3.595" x2="14.167" y2="-3.727" thickness="1" />
  <Line x1="-0.5" y1="9.5" x2="15.0" y2="9.8" thickness="1" />
  <Circle x="5" y="7" radius="0.5"/>
  <Points />
</obstacles>
</Trial>
"#;

#[test]
fn mutated_ewap_datasets_are_loaded_or_rejected_naming_the_file() {
    let dir = tempfile::tempdir().expect("temp dir");
    let seq = dir.path().join("seq_fuzz");
    std::fs::create_dir(&seq).expect("dataset dir");
    let strategy = (proptest::option::of(mutations(4)), proptest::option::of(mutations(4))).prop_map(|(o, m)| {
        let obs = obsmat();
        (o.map_or(obs.clone(), |e| apply(&obs, &e)), m.map_or(MAP_XML.to_string(), |e| apply(MAP_XML, &e)))
    });
    fuzz("worlds/ewap", 1500, strategy, |(obs, xml)| {
        std::fs::write(seq.join("obsmat.txt"), obs).map_err(|e| e.to_string())?;
        std::fs::write(seq.join("map.xml"), xml).map_err(|e| e.to_string())?;
        match ewap::load(&seq) {
            Ok(ds) => {
                exercise(&ds.world);
                Ok("accepted")
            }
            Err(e @ (WorldError::Dataset { .. } | WorldError::Invalid { .. })) => {
                let text = e.to_string();
                if !text.starts_with(&seq.display().to_string()) {
                    return Err(format!("error does not name the dataset file: {text}"));
                }
                Ok(if matches!(e, WorldError::Dataset { .. }) { "dataset error" } else { "invalid" })
            }
            Err(e) => Err(format!("unexpected kind of error: {e:?}")),
        }
    });
}

#[test]
fn the_seed_inputs_load() {
    // The fuzz targets start from valid inputs: were they rejected, mutations would only
    // test the first error.
    for (name, src) in MAPS {
        World::from_ron_str(src, name).unwrap_or_else(|e| panic!("{e}"));
    }
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("obsmat.txt"), obsmat()).expect("write");
    std::fs::write(dir.path().join("map.xml"), MAP_XML).expect("write");
    let ds = ewap::load(dir.path()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(ds.paths.len(), 3);
    let yaml = dir.path().join("m.yaml");
    std::fs::write(&yaml, yaml_for("m.pgm")).expect("write");
    std::fs::write(dir.path().join("m.pgm"), b"P5 2 2\n255\n\x00\xfe\xfe\xfe").expect("write");
    let map = rosmap::load(&yaml, &RosMapOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(map.info.free_cells, 3);
}
