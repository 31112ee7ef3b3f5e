//! The experiment file reference: every field an experiment can write, with its type, unit,
//! default and meaning, as `locus schema` prints it and `docs/experiments.md` shows it.
//!
//! There is one source: the [`Section`] constants beside the types they document
//! (`Experiment::REFERENCE`, `Body::REFERENCE`, each study's in its folder, listed by
//! [`StudySpec::reference`]). This module puts them in reading order, selects them by name and
//! renders them. Its tests hold every section to what serde really reads: the field and
//! variant names and types are traced from the deserialisers, each default is checked by
//! parsing, and the committed `docs/experiments.md` must equal [`markdown_document`].

use crate::error::InputError;
use crate::schema::{
    ANCHOR_REFERENCE, AccessSpec, Experiment, InitialSigma, POSE_REFERENCE, Quick, RadioSpec, RobotEntry, RosMapSpec,
    WorldSource,
};
use crate::studies::StudySpec;
use locus_robots::{Body, DriveSpec, EstimatorSpec, FriWalk, Unicycle};
pub use locus_sensors::reference::{Field, FieldDefault, Payload, Section, Shape, Variant};
use locus_sensors::{ArucoCamera, CameraMount, EnergyModel, Phy, PoseCovariance, RangeErrorModel, RgbdCamera, Sda};
use std::fmt::Write as _;

/// Every section, in reading order: the experiment, then what it contains, depth first where
/// a reader needs it (a robot, its pose, body, drive, estimators), then the radio, `quick`, the
/// studies and the sensors the placement study configures.
pub fn sections() -> Vec<Section> {
    let mut all = vec![
        Experiment::REFERENCE,
        WorldSource::REFERENCE,
        ANCHOR_REFERENCE,
        RosMapSpec::REFERENCE,
        RobotEntry::REFERENCE,
        POSE_REFERENCE,
        InitialSigma::REFERENCE,
        Body::REFERENCE,
        Unicycle::REFERENCE,
        FriWalk::REFERENCE,
        DriveSpec::REFERENCE,
        EstimatorSpec::REFERENCE,
        RadioSpec::REFERENCE,
        Phy::REFERENCE,
        AccessSpec::REFERENCE,
        RangeErrorModel::REFERENCE,
        EnergyModel::REFERENCE,
        Quick::REFERENCE,
        crate::faults::FaultSpec::REFERENCE,
        crate::faults::RegionSpec::REFERENCE,
    ];
    all.extend(StudySpec::reference());
    all.extend([
        ArucoCamera::REFERENCE,
        RgbdCamera::REFERENCE,
        Sda::REFERENCE,
        CameraMount::REFERENCE,
        PoseCovariance::REFERENCE,
    ]);
    all
}

/// The section named `name` and those below it (`study` selects `study`,
/// `study.consistency`, `study.tracking.policy`, ...), in reading order; every section for
/// `None`. An unknown name is an input error listing the names there are.
pub fn select(name: Option<&str>) -> Result<Vec<Section>, InputError> {
    let all = sections();
    let Some(name) = name else { return Ok(all) };
    let picked: Vec<Section> = all
        .iter()
        .filter(|s| s.name == name || s.name.strip_prefix(name).is_some_and(|rest| rest.starts_with('.')))
        .copied()
        .collect();
    if picked.is_empty() {
        let names: Vec<&str> = all.iter().map(|s| s.name).collect();
        return Err(InputError::msg(format!(
            "unknown section `{name}`; the sections are: {} (a prefix such as `study` selects those below it)",
            names.join(", ")
        )));
    }
    Ok(picked)
}

/// The section of this name, if there is one.
pub fn find(name: &str) -> Option<Section> {
    sections().into_iter().find(|s| s.name == name)
}

/// How a variant's name and payload are written: `Ekf`, `Builtin(string)`, `Circle(...)`.
fn variant_label(v: &Variant) -> String {
    match v.payload {
        Payload::Unit => v.name.to_string(),
        Payload::Value(ty) => format!("{}({ty})", v.name),
        Payload::Section(_) | Payload::Fields(_) => format!("{}(...)", v.name),
    }
}

/// The unit column: `-` for none, so every column of a row is a word.
fn unit_cell(f: &Field) -> &'static str {
    if f.unit.is_empty() { "-" } else { f.unit }
}

/// The default column in text: the RON value, what absence means, or `required`.
fn default_text(f: &Field) -> &'static str {
    match f.default {
        FieldDefault::Required => "required",
        FieldDefault::Value(v) | FieldDefault::Absent(v) => v,
    }
}

/// A default longer than this does not widen the column for every row: its row puts the
/// meaning on the next line instead (the nested defaults of a camera's SDA and covariance).
const DEFAULT_COLUMN_MAX: usize = 24;

/// One row of a section in text: a field (indented under its variant, if any) or a variant.
enum Row<'a> {
    Field(usize, &'a Field),
    Variant(String, String),
}

/// The sections as aligned text: per section a line `name: about`, a header, then one row
/// per field (`FIELD TYPE UNIT DEFAULT MEANING`); an enum lists its variants, each followed
/// by its own fields, indented.
pub fn text(sections: &[Section]) -> String {
    let mut out = String::new();
    for (i, s) in sections.iter().enumerate() {
        if i > 0 {
            out.push('\n');
        }
        let _ = writeln!(out, "{}: {}", s.name, s.about);
        let mut rows = Vec::new();
        match s.shape {
            Shape::Fields(fields) => rows.extend(fields.iter().map(|f| Row::Field(2, f))),
            Shape::Variants(variants) => {
                for v in variants {
                    let mut about = v.about.to_string();
                    if let Payload::Section(sec) = v.payload {
                        let _ = write!(about, " Fields: section {sec}.");
                    }
                    rows.push(Row::Variant(variant_label(v), about));
                    if let Payload::Fields(fields) = v.payload {
                        rows.extend(fields.iter().map(|f| Row::Field(4, f)));
                    }
                }
            }
        }
        let fields: Vec<(usize, &Field)> = rows
            .iter()
            .filter_map(|r| if let Row::Field(indent, f) = r { Some((*indent, *f)) } else { None })
            .collect();
        let w_label = rows.iter().map(|r| if let Row::Variant(label, _) = r { label.len() } else { 0 }).max();
        let w_label = w_label.unwrap_or(0);
        let w_name = fields.iter().map(|(indent, f)| indent + f.name.len()).chain(["  FIELD".len()]).max();
        let w_ty = fields.iter().map(|(_, f)| f.ty.len()).chain(["TYPE".len()]).max();
        let w_unit = fields.iter().map(|(_, f)| unit_cell(f).len()).chain(["UNIT".len()]).max();
        let w_def = fields
            .iter()
            .map(|(_, f)| default_text(f).len())
            .filter(|len| *len <= DEFAULT_COLUMN_MAX)
            .chain(["DEFAULT".len()])
            .max();
        let (w_name, w_ty, w_unit, w_def) =
            (w_name.unwrap_or(0), w_ty.unwrap_or(0), w_unit.unwrap_or(0), w_def.unwrap_or(0));
        // Where the meaning starts; variant lines align to it when their labels fit.
        let about_at = w_name + w_ty + w_unit + w_def + 8;
        let label_width = if fields.is_empty() || w_label + 4 > about_at { w_label } else { about_at - 4 };
        if !fields.is_empty() {
            let _ = writeln!(
                out,
                "{:<w_name$}  {:<w_ty$}  {:<w_unit$}  {:<w_def$}  MEANING",
                "  FIELD", "TYPE", "UNIT", "DEFAULT"
            );
        }
        for row in &rows {
            match row {
                Row::Field(indent, f) => {
                    let name = format!("{:indent$}{}", "", f.name);
                    let (ty, unit, def) = (f.ty, unit_cell(f), default_text(f));
                    if def.len() > w_def {
                        let _ = writeln!(out, "{name:<w_name$}  {ty:<w_ty$}  {unit:<w_unit$}  {def}");
                        let _ = writeln!(out, "{:about_at$}{}", "", f.about);
                    } else {
                        let _ =
                            writeln!(out, "{name:<w_name$}  {ty:<w_ty$}  {unit:<w_unit$}  {def:<w_def$}  {}", f.about);
                    }
                }
                Row::Variant(label, about) => {
                    let _ = writeln!(out, "  {label:<label_width$}  {about}");
                }
            }
        }
    }
    out
}

/// The HTML anchor of a section in the markdown (dots are not kept by every renderer's
/// heading anchors, so each heading gets an explicit one).
fn anchor(name: &str) -> String {
    name.replace('.', "-")
}

/// Escapes text for a markdown table cell: `|` separates cells (the about lines write
/// `Pr[||e|| < lambda]`).
fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

/// A type in markdown, the names of sections linked: `[robot, ...]` -> `[[robot](#robot), ...]`.
fn markdown_type(ty: &str, names: &[&str]) -> String {
    let (open, inner, close) = match ty.strip_prefix('[').and_then(|t| t.strip_suffix(", ...]")) {
        Some(inner) => ("[", inner, ", ...]"),
        None => ("", ty, ""),
    };
    let inner =
        if names.contains(&inner) { format!("[{inner}](#{})", anchor(inner)) } else { format!("`{}`", cell(inner)) };
    format!("{open}{inner}{close}")
}

fn markdown_fields(out: &mut String, fields: &[Field], names: &[&str]) {
    out.push_str("| field | type | unit | default | meaning |\n|---|---|---|---|---|\n");
    for f in fields {
        let default = match f.default {
            FieldDefault::Required => "required".to_string(),
            FieldDefault::Value(v) => format!("`{}`", cell(v)),
            FieldDefault::Absent(text) => format!("*{}*", cell(text)),
        };
        let _ = writeln!(
            out,
            "| `{}` | {} | {} | {default} | {} |",
            f.name,
            markdown_type(f.ty, names),
            cell(f.unit),
            cell(f.about)
        );
    }
}

/// The sections as markdown: a heading per section, a table of its fields, or for an enum a
/// paragraph per variant with its table.
pub fn markdown(sections: &[Section]) -> String {
    let all = self::sections();
    let names: Vec<&str> = all.iter().map(|s| s.name).collect();
    let mut out = String::new();
    for s in sections {
        let _ = writeln!(out, "<a id=\"{}\"></a>\n\n## {}\n\n{}\n", anchor(s.name), s.name, s.about);
        match s.shape {
            Shape::Fields(fields) => markdown_fields(&mut out, fields, &names),
            Shape::Variants(variants) => {
                out.push_str("One of:\n");
                for v in variants {
                    let _ = write!(out, "\n**`{}`**: {}", variant_label(v), v.about);
                    match v.payload {
                        Payload::Section(sec) => {
                            let _ = writeln!(out, " Its fields: [{sec}](#{}).", anchor(sec));
                        }
                        Payload::Fields(fields) => {
                            out.push_str("\n\n");
                            markdown_fields(&mut out, fields, &names);
                        }
                        Payload::Unit | Payload::Value(_) => out.push('\n'),
                    }
                }
            }
        }
        out.push('\n');
    }
    out
}

/// `docs/experiments.md`: an introduction, the notation, an index and every section.
pub fn markdown_document() -> String {
    let all = sections();
    let mut out = String::from(
        "# Experiment files: field reference\n\n\
         <!-- Generated from the field registry (the `REFERENCE` sections beside the schema's types) by \
         `locus schema --markdown`; do not edit by hand. Regenerate with \
         `LOCUS_BLESS=1 cargo test -p locus-experiments reference`. -->\n\n\
         An experiment is one RON file: the struct of section [experiment](#experiment), whose fields hold the \
         others. `locus schema [SECTION]` prints the same reference in the terminal. Files are read with two RON \
         extensions: an optional value is written bare (`radio: (...)`, not `Some((...))`), and a variant \
         carrying a struct is written with the struct's fields inside its parentheses \
         (`body: Unicycle(track_width_m: 0.4, ...)`). The shipped `experiments/*.ron` are commented examples.\n\n\
         - **type**: `number`, `integer`, `string`, `bool`, `(x, y)` (two numbers), `[T, ...]` (a list of T), \
         `A \\| B` (one of these words), or a section (linked).\n\
         - **unit**: SI unless named otherwise; none for pure numbers, counts and names.\n\
         - **default**: `required` fields must be written; a value such as `0.01` is what omitting the field \
         means (`()`: a nested struct with every field at its own default); an *italic* note says what an \
         absent optional value means.\n\n\
         Sections: ",
    );
    let index: Vec<String> = all.iter().map(|s| format!("[{}](#{})", s.name, anchor(s.name))).collect();
    out.push_str(&index.join(", "));
    out.push_str(".\n\n");
    out.push_str(&markdown(&all));
    // One trailing newline, as editors leave it.
    while out.ends_with("\n\n") {
        out.pop();
    }
    out
}

#[cfg(test)]
mod tests;
