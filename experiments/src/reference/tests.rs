//! The reference must be what serde reads: these tests trace the deserialisers of every type
//! reachable from [`Experiment`] and compare their field and variant names and types with the
//! sections, parse every documented default, and compare `docs/experiments.md` with the
//! generated text.

use super::*;
use crate::schema::ron_options;
use crate::studies::authority::{AuthorityParams, LandmarkSet, LandmarkSpec, PathSpec, PolicyEntry, UserEntry};
use crate::studies::placement::{PathSet, PlannerEndpoints};
use crate::studies::rfid::params::{
    BeamSpec, Gen2Spec, LayoutSpec, ReaderModeSpec, ReaderSpec, RfidParams, TrajectorySpec,
};
use crate::studies::tracking::{PolicySpec, PolicyTrigger, Statistic, TrackingParams, VariantSpec};
use crate::studies::{consistency::ConsistencyParams, placement::PlacementParams};
use locus_robots::authority::{Approach, Guard, PathFollower, Policy, UserModel};
use locus_sensors::{DataRate, Prf, TwrScheme};
use locus_worlds::Pose;
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_reflection::{ContainerFormat, Format, Named, Registry, Tracer, TracerConfig, VariantFormat};
use std::collections::{BTreeMap, BTreeSet};

/// serde's view of every type an experiment file can write, by type name.
fn traced() -> Registry {
    let mut tracer = Tracer::new(TracerConfig::default());
    // One pass over `Experiment` reaches every type but explores only the first variant of a
    // nested enum; tracing each enum on its own explores all of them. A new enum anywhere in
    // the schema makes `registry()` fail naming it: add it here.
    let traces: [fn(&mut Tracer) -> serde_reflection::Result<()>; 28] = [
        |t| t.trace_simple_type::<Experiment>().map(drop),
        |t| t.trace_simple_type::<WorldSource>().map(drop),
        |t| t.trace_simple_type::<Body>().map(drop),
        |t| t.trace_simple_type::<DriveSpec>().map(drop),
        |t| t.trace_simple_type::<EstimatorSpec>().map(drop),
        |t| t.trace_simple_type::<AccessSpec>().map(drop),
        |t| t.trace_simple_type::<TwrScheme>().map(drop),
        |t| t.trace_simple_type::<DataRate>().map(drop),
        |t| t.trace_simple_type::<Prf>().map(drop),
        |t| t.trace_simple_type::<StudySpec>().map(drop),
        |t| t.trace_simple_type::<PolicyTrigger>().map(drop),
        |t| t.trace_simple_type::<Statistic>().map(drop),
        |t| t.trace_simple_type::<crate::faults::FaultSpec>().map(drop),
        |t| t.trace_simple_type::<crate::faults::RegionSpec>().map(drop),
        |t| t.trace_simple_type::<crate::studies::tracking::FaultMode>().map(drop),
        |t| t.trace_simple_type::<PathSet>().map(drop),
        |t| t.trace_simple_type::<PlannerEndpoints>().map(drop),
        |t| t.trace_simple_type::<locus_worlds::rosmap::UnknownCells>().map(drop),
        |t| t.trace_simple_type::<LandmarkSpec>().map(drop),
        |t| t.trace_simple_type::<Approach>().map(drop),
        |t| t.trace_simple_type::<Policy>().map(drop),
        |t| t.trace_simple_type::<UserModel>().map(drop),
        |t| t.trace_simple_type::<LayoutSpec>().map(drop),
        |t| t.trace_simple_type::<ReaderModeSpec>().map(drop),
        |t| t.trace_simple_type::<TrajectorySpec>().map(drop),
        |t| t.trace_simple_type::<locus_sensors::rfid::TagEncoding>().map(drop),
        |t| t.trace_simple_type::<crate::studies::placement::solver::ExactSolver>().map(drop),
        |t| t.trace_simple_type::<crate::studies::placement::LpFiles>().map(drop),
    ];
    for trace in traces {
        trace(&mut tracer).expect("serde traces the schema");
    }
    tracer.registry().unwrap_or_else(|e| panic!("{e} (trace the enums it names in `traced()`)"))
}

/// The names of the variants of `t` when all of them are unit variants: such an enum is
/// written inline as `A | B` instead of having a section.
fn unit_variants(registry: &Registry, t: &str) -> Option<Vec<String>> {
    match registry.get(t)? {
        ContainerFormat::Enum(variants) if variants.values().all(|v| v.value == VariantFormat::Unit) => {
            Some(variants.values().map(|v| v.name.clone()).collect())
        }
        _ => None,
    }
}

/// Walks serde's types and the sections side by side from `Experiment` and `experiment`,
/// pairing each traced type with the section that documents it.
struct Walk<'a> {
    registry: &'a Registry,
    sections: BTreeMap<&'static str, Section>,
    /// Type name -> section name, and back.
    by_type: BTreeMap<String, &'static str>,
    by_section: BTreeMap<&'static str, String>,
    inline_enums: BTreeSet<String>,
    errors: Vec<String>,
}

impl Walk<'_> {
    fn container(&mut self, t: &str, section: &str, at: &str) {
        let Some(s) = self.sections.get(section).copied() else {
            self.errors.push(format!("{at}: no section named `{section}`"));
            return;
        };
        match (self.by_type.get(t), self.by_section.get(s.name)) {
            (Some(known), _) if *known != s.name => {
                self.errors.push(format!("{at}: type {t} is documented by both `{known}` and `{}`", s.name));
                return;
            }
            (_, Some(known)) if known != t => {
                self.errors.push(format!("{at}: section `{}` documents both {known} and {t}", s.name));
                return;
            }
            (Some(_), _) => return, // Walked already.
            _ => {}
        }
        self.by_type.insert(t.to_string(), s.name);
        self.by_section.insert(s.name, t.to_string());
        let at = s.name;
        match (self.registry.get(t), s.shape) {
            (Some(ContainerFormat::Struct(named)), Shape::Fields(fields)) => self.fields(named, fields, at),
            (Some(ContainerFormat::Enum(variants)), Shape::Variants(documented)) => {
                let serde: Vec<&str> = variants.values().map(|v| v.name.as_str()).collect();
                let ours: Vec<&str> = documented.iter().map(|v| v.name).collect();
                if serde != ours {
                    self.errors.push(format!("{at}: serde's variants are {serde:?}, the section lists {ours:?}"));
                    return;
                }
                for (v, d) in variants.values().zip(documented) {
                    let at = format!("{at}.{}", d.name);
                    match (&v.value, d.payload) {
                        (VariantFormat::Unit, Payload::Unit) => {}
                        (VariantFormat::NewType(f), Payload::Section(sec)) => match f.as_ref() {
                            Format::TypeName(inner) => self.container(inner, sec, &at),
                            other => self.errors.push(format!("{at}: carries {other:?}, not a struct of `{sec}`")),
                        },
                        (VariantFormat::NewType(f), Payload::Value(ty)) => self.ty(ty, f, &at),
                        (VariantFormat::Struct(named), Payload::Fields(fields)) => self.fields(named, fields, &at),
                        (serde, ours) => self.errors.push(format!("{at}: serde reads {serde:?}, documented {ours:?}")),
                    }
                }
            }
            (serde, _) => self.errors.push(format!("{at}: the section's shape does not match serde's {serde:?}")),
        }
    }

    fn fields(&mut self, named: &[Named<Format>], fields: &[Field], at: &str) {
        let serde: Vec<&str> = named.iter().map(|n| n.name.as_str()).collect();
        let ours: Vec<&str> = fields.iter().map(|f| f.name).collect();
        if serde != ours {
            self.errors.push(format!("{at}: serde's fields are {serde:?}, the section lists {ours:?}"));
            return;
        }
        for (n, f) in named.iter().zip(fields) {
            self.ty(f.ty, &n.value, &format!("{at}.{}", f.name));
        }
    }

    /// Checks the documented type `ty` against serde's format, walking into sections.
    fn ty(&mut self, ty: &str, format: &Format, at: &str) {
        let simple = match format {
            Format::Option(inner) => return self.ty(ty, inner, at),
            Format::Seq(inner) => match ty.strip_prefix('[').and_then(|t| t.strip_suffix(", ...]")) {
                Some(element) => return self.ty(element, inner, at),
                None => "[T, ...]",
            },
            Format::TupleArray { content, size: 2 } if **content == Format::F64 => "(x, y)",
            Format::F64 | Format::F32 => "number",
            Format::U8 | Format::U16 | Format::U32 | Format::U64 | Format::I32 | Format::I64 => "integer",
            Format::Str => "string",
            Format::Bool => "bool",
            Format::TypeName(t) => {
                if let Some(names) = unit_variants(self.registry, t) {
                    let want = names.join(" | ");
                    if ty != want {
                        self.errors.push(format!("{at}: documented `{ty}`, serde reads one of `{want}`"));
                    }
                    self.inline_enums.insert(t.clone());
                } else {
                    self.container(t, ty, at);
                }
                return;
            }
            other => {
                self.errors.push(format!("{at}: no notation for serde's {other:?}"));
                return;
            }
        };
        if ty != simple {
            self.errors.push(format!("{at}: documented `{ty}`, serde reads `{simple}`"));
        }
    }
}

#[test]
fn the_reference_documents_exactly_what_serde_reads() {
    let registry = traced();
    let all = sections();
    let mut walk = Walk {
        registry: &registry,
        sections: all.iter().map(|s| (s.name, *s)).collect(),
        by_type: BTreeMap::new(),
        by_section: BTreeMap::new(),
        inline_enums: BTreeSet::new(),
        errors: Vec::new(),
    };
    walk.container("Experiment", "experiment", "experiment");
    for s in &all {
        if !walk.by_section.contains_key(s.name) {
            walk.errors.push(format!("section `{}` documents nothing an experiment can write", s.name));
        }
    }
    for t in registry.keys() {
        if !walk.by_type.contains_key(t) && !walk.inline_enums.contains(t) {
            walk.errors.push(format!("serde reads {t}, which no section documents"));
        }
    }
    assert!(walk.errors.is_empty(), "the reference differs from the schema:\n{}", walk.errors.join("\n"));
}

#[test]
fn section_names_are_unique() {
    let all = sections();
    let names: BTreeSet<&str> = all.iter().map(|s| s.name).collect();
    assert_eq!(names.len(), all.len(), "section names are unique");
}

/// Parses `src` as a `T` and gives it back as JSON, so any two types compare alike.
fn parse<T: DeserializeOwned + Serialize>(src: &str) -> Result<serde_json::Value, String> {
    let value: T = ron_options().from_str(src).map_err(|e| e.to_string())?;
    serde_json::to_value(&value).map_err(|e| e.to_string())
}

type Parser = fn(&str) -> Result<serde_json::Value, String>;

/// The Rust type of each section, to parse its samples.
fn parser(section: &str) -> Option<Parser> {
    Some(match section {
        "experiment" => parse::<Experiment>,
        "world" => parse::<WorldSource>,
        "anchor" => parse::<locus_worlds::Anchor>,
        "ros_map" => parse::<crate::schema::RosMapSpec>,
        "robot" => parse::<RobotEntry>,
        "pose" => parse::<Pose>,
        "robot.initial_sigma" => parse::<InitialSigma>,
        "body" => parse::<Body>,
        "body.unicycle" => parse::<Unicycle>,
        "body.friwalk" => parse::<FriWalk>,
        "drive" => parse::<DriveSpec>,
        "estimator" => parse::<EstimatorSpec>,
        "radio" => parse::<RadioSpec>,
        "radio.phy" => parse::<Phy>,
        "radio.access" => parse::<AccessSpec>,
        "radio.errors" => parse::<RangeErrorModel>,
        "radio.energy" => parse::<EnergyModel>,
        "quick" => parse::<Quick>,
        "fault" => parse::<crate::faults::FaultSpec>,
        "fault.region" => parse::<crate::faults::RegionSpec>,
        "study" => parse::<StudySpec>,
        "study.consistency" => parse::<ConsistencyParams>,
        "study.tracking" => parse::<TrackingParams>,
        "study.tracking.policy" => parse::<PolicySpec>,
        "study.tracking.trigger" => parse::<PolicyTrigger>,
        "study.tracking.variant" => parse::<VariantSpec>,
        "study.placement" => parse::<PlacementParams>,
        "study.placement.paths" => parse::<PathSet>,
        "study.placement.paths.endpoints" => parse::<PlannerEndpoints>,
        "study.authority" => parse::<AuthorityParams>,
        "study.authority.path" => parse::<PathSpec>,
        "study.authority.landmarks" => parse::<LandmarkSet>,
        "study.authority.landmarks.at" => parse::<LandmarkSpec>,
        "study.authority.follower" => parse::<PathFollower>,
        "study.authority.approach" => parse::<Approach>,
        "study.authority.guard" => parse::<Guard>,
        "study.authority.policy" => parse::<PolicyEntry>,
        "study.authority.policy.kind" => parse::<Policy>,
        "study.authority.user" => parse::<UserEntry>,
        "study.authority.user.model" => parse::<UserModel>,
        "study.rfid" => parse::<RfidParams>,
        "study.rfid.reader" => parse::<ReaderSpec>,
        "sensor.rfid_mount" => parse::<locus_sensors::rfid::AntennaMount>,
        "study.rfid.beam" => parse::<BeamSpec>,
        "study.rfid.reader.mode" => parse::<ReaderModeSpec>,
        "study.rfid.gen2" => parse::<Gen2Spec>,
        "sensor.gen2_link" => parse::<locus_sensors::rfid::Gen2Link>,
        "study.rfid.layout" => parse::<LayoutSpec>,
        "study.rfid.trajectory" => parse::<TrajectorySpec>,
        "study.rfid_maps" => parse::<crate::studies::rfid::maps::RfidMapsParams>,
        "study.rfid_maps.rank_map" => parse::<crate::studies::rfid::maps::RankMapSpec>,
        "study.rfid_maps.posterior" => parse::<crate::studies::rfid::maps::PosteriorSpec>,
        "study.rfid_maps.grid" => parse::<crate::studies::rfid::maps::GridSpec>,
        "sensor.aruco" => parse::<ArucoCamera>,
        "sensor.rgbd" => parse::<RgbdCamera>,
        "sensor.sda" => parse::<Sda>,
        "sensor.mount" => parse::<CameraMount>,
        "sensor.covariance" => parse::<PoseCovariance>,
        _ => return None,
    })
}

/// A value of the documented type `ty` (any value: samples are parsed, never validated).
fn sample(ty: &str) -> String {
    match ty {
        "number" => "1.0".into(),
        "integer" => "1".into(),
        "string" => "\"x\"".into(),
        "bool" => "false".into(),
        // A pair: RON writes arrays of fixed size as tuples. Increasing, so ranges parse too.
        "(x, y)" => "(0.0, 1.0)".into(),
        _ if ty.starts_with('[') => "[]".into(),
        _ if ty.contains(" | ") => ty.split(" | ").next().unwrap_or_default().into(),
        _ => {
            let s = find(ty).unwrap_or_else(|| panic!("no section `{ty}`"));
            match s.shape {
                Shape::Fields(fields) => struct_sample(fields, None, None),
                Shape::Variants(variants) => variant_sample(&variants[0], None, None),
            }
        }
    }
}

/// `(required: sample, ...)`, leaving out `skip` and adding `extra` (`name: value`).
fn struct_sample(fields: &[Field], skip: Option<&str>, extra: Option<String>) -> String {
    let mut parts: Vec<String> = fields
        .iter()
        .filter(|f| f.default == FieldDefault::Required && Some(f.name) != skip)
        .map(|f| format!("{}: {}", f.name, sample(f.ty)))
        .collect();
    parts.extend(extra);
    format!("({})", parts.join(", "))
}

fn variant_sample(v: &Variant, skip: Option<&str>, extra: Option<String>) -> String {
    match v.payload {
        Payload::Unit => v.name.to_string(),
        Payload::Value(ty) => format!("{}({})", v.name, sample(ty)),
        Payload::Section(s) => match find(s).map(|s| s.shape) {
            Some(Shape::Fields(fields)) => format!("{}{}", v.name, struct_sample(fields, skip, extra)),
            _ => panic!("`{s}` is not a struct section"),
        },
        Payload::Fields(fields) => format!("{}{}", v.name, struct_sample(fields, skip, extra)),
    }
}

/// Equal JSON, numbers to a relative 1e-6: a default such as the reply delay
/// (330 * 512 / 499.2 us) is documented to 7 digits.
fn same(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value as V;
    match (a, b) {
        (V::Number(x), V::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap_or(f64::NAN), y.as_f64().unwrap_or(f64::NAN));
            (x - y).abs() <= 1e-6 * x.abs().max(y.abs())
        }
        (V::Array(x), V::Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y)),
        (V::Object(x), V::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

/// Checks one struct's fields (of a section or of a variant): the sample of its required
/// fields parses, leaving out any required field fails, and for every other field writing
/// its documented default (`None` when absent) gives what omitting it gives.
fn check_fields(
    at: &str,
    parse: Parser,
    fields: &[Field],
    write: &dyn Fn(Option<&str>, Option<String>) -> String,
    errors: &mut Vec<String>,
) {
    let omitted = match parse(&write(None, None)) {
        Ok(v) => v,
        Err(e) => {
            return errors.push(format!("{at}: its required fields alone do not parse: {} ({e})", write(None, None)));
        }
    };
    for f in fields {
        match f.default {
            FieldDefault::Required => {
                if parse(&write(Some(f.name), None)).is_ok() {
                    errors.push(format!("{at}.{}: documented as required, but may be omitted", f.name));
                }
            }
            FieldDefault::Value(v) | FieldDefault::Absent(v) => {
                let value = if matches!(f.default, FieldDefault::Absent(_)) { "None" } else { v };
                let src = write(None, Some(format!("{}: {value}", f.name)));
                match parse(&src) {
                    Ok(written) if same(&written, &omitted) => {}
                    Ok(written) => errors.push(format!(
                        "{at}.{}: omitting it gives {omitted}, but writing `{value}` gives {written}",
                        f.name
                    )),
                    Err(e) => errors.push(format!("{at}.{}: `{src}` does not parse: {e}", f.name)),
                }
            }
        }
    }
}

#[test]
fn documented_defaults_are_what_omitting_a_field_gives() {
    let mut errors = Vec::new();
    for s in sections() {
        let Some(parse) = parser(s.name) else {
            errors.push(format!("section `{}` has no type in `parser()`: add it", s.name));
            continue;
        };
        match s.shape {
            Shape::Fields(fields) => {
                check_fields(s.name, parse, fields, &|skip, extra| struct_sample(fields, skip, extra), &mut errors)
            }
            Shape::Variants(variants) => {
                for v in variants {
                    let at = format!("{}.{}", s.name, v.name);
                    match v.payload {
                        Payload::Fields(fields) => {
                            check_fields(&at, parse, fields, &|skip, extra| variant_sample(v, skip, extra), &mut errors)
                        }
                        // The payload's own section checks its fields; the variant must parse.
                        _ => {
                            if let Err(e) = parse(&variant_sample(v, None, None)) {
                                errors.push(format!("{at}: `{}` does not parse: {e}", variant_sample(v, None, None)));
                            }
                        }
                    }
                }
            }
        }
    }
    assert!(errors.is_empty(), "documented defaults differ from the code:\n{}", errors.join("\n"));
}

/// Field names end in their unit (`_m`, `_mps`, ...); the unit column must say the same.
#[test]
fn units_agree_with_the_unit_suffix_of_each_name() {
    // Longest suffixes first, so `_mps2` is not read as `_s`... or `_m2ps2` as `_s2`.
    const SUFFIXES: [(&str, &str); 21] = [
        ("_per_m", "1/m"),
        ("_per_s", "1/s"),
        ("_rad2ps2", "rad^2/s^2"),
        ("_m2ps2", "m^2/s^2"),
        ("_sqrt_m", "m^(1/2)"),
        ("_m_rad", "m*rad"),
        ("_radps", "rad/s"),
        ("_mps2", "m/s^2"),
        ("_rad2", "rad^2"),
        ("_mps", "m/s"),
        ("_rad", "rad"),
        ("_ppm", "ppm"),
        ("_hz", "Hz"),
        ("_us", "us"),
        ("_ms", "ms"),
        ("_db", "dB"),
        ("_m2", "m^2"),
        ("_ma", "mA"),
        ("_m", "m"),
        ("_s", "s"),
        ("_v", "V"),
    ];
    let mut errors = Vec::new();
    let mut check = |at: &str, f: &Field| {
        if let Some((_, unit)) = SUFFIXES.iter().find(|(suffix, _)| f.name.ends_with(suffix))
            && f.unit != *unit
        {
            errors.push(format!("{at}.{}: unit `{}`, but the name says `{unit}`", f.name, f.unit));
        }
    };
    for s in sections() {
        match s.shape {
            Shape::Fields(fields) => fields.iter().for_each(|f| check(s.name, f)),
            Shape::Variants(variants) => {
                for v in variants {
                    if let Payload::Fields(fields) = v.payload {
                        fields.iter().for_each(|f| check(&format!("{}.{}", s.name, v.name), f));
                    }
                }
            }
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
}

#[test]
fn every_built_in_world_is_named() {
    let Shape::Variants(variants) = WorldSource::REFERENCE.shape else { panic!("world is an enum") };
    let builtin = variants.iter().find(|v| v.name == "Builtin").expect("Builtin is documented");
    for name in locus_worlds::world::builtin_names() {
        assert!(builtin.about.contains(name), "the Builtin line does not name `{name}`: {}", builtin.about);
    }
}

#[test]
fn a_prefix_selects_a_section_and_those_below_it() {
    let names = |q| select(Some(q)).expect("known").iter().map(|s| s.name).collect::<Vec<_>>();
    assert_eq!(
        names("study.tracking"),
        ["study.tracking", "study.tracking.policy", "study.tracking.trigger", "study.tracking.variant"]
    );
    assert_eq!(names("pose"), ["pose"]);
    // A prefix is whole dot-separated parts: `rob` is no section.
    let err = select(Some("rob")).expect_err("unknown").to_string();
    assert!(err.contains("unknown section `rob`") && err.contains("robot.initial_sigma"), "{err}");
    assert_eq!(select(None).expect("all").len(), sections().len());
}

#[test]
fn text_columns_are_aligned() {
    // The robot has a default too long for its column (`initial_sigma`): its meaning moves to
    // the next line, still in the meaning column.
    let out = text(&[RobotEntry::REFERENCE]);
    let lines: Vec<&str> = out.lines().collect();
    assert!(lines[0].starts_with("robot: "), "{out}");
    let meaning = lines[1].find("MEANING").expect("a header");
    let Shape::Fields(fields) = RobotEntry::REFERENCE.shape else { panic!("robot is a struct") };
    assert!(fields.iter().any(|f| default_text(f).len() > DEFAULT_COLUMN_MAX), "a long default is tested");
    for f in fields {
        let row = lines.iter().position(|l| l.starts_with(&format!("  {} ", f.name))).expect("a row per field");
        let about = lines[row..].iter().find_map(|l| l.find(f.about)).expect("its meaning follows");
        assert_eq!(about, meaning, "{}: meaning not in its column:\n{out}", f.name);
    }
}

/// `docs/experiments.md` is generated; `LOCUS_BLESS=1` rewrites it.
#[test]
fn docs_experiments_md_is_the_generated_reference() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/experiments.md");
    let generated = markdown_document();
    if std::env::var_os("LOCUS_BLESS").is_some() {
        std::fs::write(&path, &generated).expect("write docs/experiments.md");
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "docs/experiments.md differs from the reference the code generates; regenerate it with\n  \
         LOCUS_BLESS=1 cargo test -p locus-experiments reference\n(or `locus schema --markdown > docs/experiments.md`)"
    );
}
