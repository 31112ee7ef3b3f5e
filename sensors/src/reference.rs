//! The vocabulary of the experiment file reference (`locus schema`, `docs/experiments.md`).
//!
//! Every type an experiment file can write documents its fields in a [`Section`] constant
//! beside its definition (`ArucoCamera::REFERENCE`, `Body::REFERENCE`, ...), so a field and
//! its line of documentation change in the same place. `locus-experiments` assembles the
//! sections into the reference and its tests hold them to what serde really accepts: the
//! field and variant names, the types, and every default. The types live here, in the lowest
//! crate with sections of its own, so the robots and the experiments can share them.

/// One part of the reference: a struct (its fields) or an enum (its variants).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Section {
    /// Its name for `locus schema NAME`: dot-separated, the enclosing part first
    /// (`study.tracking.policy`), so a prefix selects a part and what it contains.
    pub name: &'static str,
    /// One line: what it is and where an experiment writes it.
    pub about: &'static str,
    /// Its fields or its variants.
    pub shape: Shape,
}

/// What a [`Section`] documents.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    /// A struct, written `(field: value, ...)`.
    Fields(&'static [Field]),
    /// An enum: exactly one of the variants is written.
    Variants(&'static [Variant]),
}

/// One field of a struct or of an enum variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Field {
    /// The name serde accepts.
    pub name: &'static str,
    /// The type as a user writes it: `number`, `integer`, `string`, `bool`, `(x, y)` (two
    /// numbers), `[T, ...]` (a list of T), `A | B` (one of these words), or the name of the
    /// section that documents the value (`pose`, `radio.access`).
    pub ty: &'static str,
    /// The unit (`m`, `m/s`, `Hz`, ...), empty for a pure number, a count or a name.
    pub unit: &'static str,
    /// What omitting the field means.
    pub default: FieldDefault,
    /// One line of meaning.
    pub about: &'static str,
}

/// What omitting a field means.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FieldDefault {
    /// The field must be written.
    Required,
    /// Omitting the field is the same as writing this RON value (`()` for a nested struct
    /// whose fields all take their own defaults).
    Value(&'static str),
    /// An optional value: omitting it (or writing `None`) means what the text says, e.g.
    /// `unbounded` or `min(runs, 3)`.
    Absent(&'static str),
}

/// One variant of an enum.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variant {
    /// The name serde accepts.
    pub name: &'static str,
    /// What follows the name.
    pub payload: Payload,
    /// One line of meaning.
    pub about: &'static str,
}

/// What follows a variant's name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Payload {
    /// Nothing: `Ekf`.
    Unit,
    /// One value of this type (as [`Field::ty`]): `Builtin("uwb_arena")`.
    Value(&'static str),
    /// The fields of the named section, written inside the variant's parentheses (newtype
    /// variants are unwrapped): `Unicycle(wheel_radius_left_m: 0.1, ...)`.
    Section(&'static str),
    /// Its own named fields: `Circle(radius_m: 1.0, speed_mps: 0.5)`.
    Fields(&'static [Field]),
}

impl Field {
    /// A field that must be written.
    pub const fn required(name: &'static str, ty: &'static str, unit: &'static str, about: &'static str) -> Self {
        Self { name, ty, unit, default: FieldDefault::Required, about }
    }

    /// A field whose omission is the same as writing the RON value `default`.
    pub const fn with_default(
        name: &'static str,
        ty: &'static str,
        unit: &'static str,
        default: &'static str,
        about: &'static str,
    ) -> Self {
        Self { name, ty, unit, default: FieldDefault::Value(default), about }
    }

    /// An optional field; `when_absent` says what leaving it out means.
    pub const fn optional(
        name: &'static str,
        ty: &'static str,
        unit: &'static str,
        when_absent: &'static str,
        about: &'static str,
    ) -> Self {
        Self { name, ty, unit, default: FieldDefault::Absent(when_absent), about }
    }
}

impl Variant {
    /// A variant written as its bare name.
    pub const fn unit(name: &'static str, about: &'static str) -> Self {
        Self { name, payload: Payload::Unit, about }
    }

    /// A variant carrying one value of type `ty`.
    pub const fn value(name: &'static str, ty: &'static str, about: &'static str) -> Self {
        Self { name, payload: Payload::Value(ty), about }
    }

    /// A variant carrying the fields of section `section`.
    pub const fn section(name: &'static str, section: &'static str, about: &'static str) -> Self {
        Self { name, payload: Payload::Section(section), about }
    }

    /// A variant with its own named fields.
    pub const fn fields(name: &'static str, fields: &'static [Field], about: &'static str) -> Self {
        Self { name, payload: Payload::Fields(fields), about }
    }
}
