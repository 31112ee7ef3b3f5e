//! The checkpoint of a batch: every finished Monte Carlo run saved as it completes, so a batch
//! killed at any moment restarts where it stopped (see [`crate::batch`]).
//!
//! One append-only text file, `checkpoint.locus` in the output directory, one framed line per
//! entry:
//!
//! ```text
//! locus-checkpoint-1 <len> <fnv> <identity JSON>   what was being run (refused if it differs)
//! plan <len> <fnv> <plan JSON>                     the study's prepare stage, never recomputed
//! run <index> <len> <fnv> <record JSON>            one per finished run, in completion order
//! ```
//!
//! `<len>` is the byte length of the JSON and `<fnv>` its checksum (FNV-1a 64 over 8-byte
//! words, seeded with the line's tag and run index), in hex. The two header lines are written atomically (temporary file,
//! fsync, rename, fsync of the directory) before any run starts; run lines are appended and
//! fsynced. A line whose length, checksum or final newline does not check out is a torn
//! write (power loss while appending): it and everything after it are discarded, and those
//! runs are computed again. The JSON is the serialization shard files use (`serde_json`).

use crate::error::{Error, InputError, Result};
use serde::{Deserialize, Serialize};
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Name of the checkpoint file inside the output directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.locus";

/// The first word of the file; bump it when the layout or the identity changes.
const FORMAT: &str = "locus-checkpoint-1";

/// FNV-1a 64 of `bytes`, continuing from `h`: stable across platforms and Rust versions.
pub fn fnv1a64(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The FNV-1a 64 offset basis.
pub const FNV_START: u64 = 0xcbf2_9ce4_8422_2325;

/// FNV-1a 64 over 8-byte little-endian words (the tail bytewise), continuing from `h`: the
/// checksum of a checkpoint line. Eight times fewer multiplications than [`fnv1a64`] on records
/// of tens of kilobytes; any change of one word, a cut or a zeroed block changes it.
pub fn fnv1a64_words(mut h: u64, bytes: &[u8]) -> u64 {
    let mut words = bytes.chunks_exact(8);
    for w in &mut words {
        let mut b = [0u8; 8];
        b.copy_from_slice(w);
        h ^= u64::from_le_bytes(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    fnv1a64(h, words.remainder())
}

/// What a checkpoint was written for. A checkpoint resumes only a batch whose identity is
/// equal; [`Identity::difference`] says what differs otherwise.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct Identity {
    /// The locus build (version and a hash of the executable): another build may compute
    /// other records from the same input.
    pub build: String,
    /// The experiment's name.
    pub experiment: String,
    /// FNV-1a 64 of the experiment file's text.
    pub source_fnv: String,
    /// FNV-1a 64 of the world map file, for a `File(...)` world.
    pub world_fnv: Option<String>,
    /// `--quick`.
    pub quick: bool,
    /// The seed the runs use (after `--seed`).
    pub seed: u64,
    /// The number of runs of the whole experiment (after `--quick` and `--runs`).
    pub runs: usize,
    /// `--data`.
    pub data: Option<PathBuf>,
    /// `--shard` as `I/N`, if any.
    pub shard: Option<String>,
    /// `--trace`: runs already done wrote their traces, or did not.
    pub trace: bool,
    /// `--tum`, likewise.
    pub tum: bool,
}

impl Identity {
    /// What differs between the checkpoint's identity (`self`) and this batch's, in words, or
    /// `None` when they are equal.
    pub fn difference(&self, now: &Identity) -> Option<String> {
        let opt = |v: &Option<String>| v.clone().unwrap_or_else(|| "none".into());
        let on = |b: bool| if b { "on" } else { "off" };
        let d = if self.build != now.build {
            format!("it was written by another locus build ({}; this is {})", self.build, now.build)
        } else if self.experiment != now.experiment {
            format!("it is of experiment {:?}, not {:?}", self.experiment, now.experiment)
        } else if self.quick != now.quick {
            format!("it is of a {} run, this one is {}", mode(self.quick), mode(now.quick))
        } else if self.seed != now.seed {
            format!("it is of seed {}, this run has seed {}", self.seed, now.seed)
        } else if self.runs != now.runs {
            format!("it is of {} runs, this run has {}", self.runs, now.runs)
        } else if self.shard != now.shard {
            format!("it is of shard {}, this run is shard {}", opt(&self.shard), opt(&now.shard))
        } else if self.source_fnv != now.source_fnv {
            "the experiment file changed since it was written".to_string()
        } else if self.world_fnv != now.world_fnv {
            "the world map file changed since it was written".to_string()
        } else if self.data != now.data {
            let show = |d: &Option<PathBuf>| d.as_ref().map_or("none".into(), |p| p.display().to_string());
            format!("it read the dataset at {}, this run {}", show(&self.data), show(&now.data))
        } else if self.trace != now.trace || self.tum != now.tum {
            format!(
                "it was written with --trace {} and --tum {}, this run has them {} and {}",
                on(self.trace),
                on(self.tum),
                on(now.trace),
                on(now.tum)
            )
        } else {
            return None;
        };
        Some(d)
    }
}

fn mode(quick: bool) -> &'static str {
    if quick { "--quick" } else { "full (not --quick)" }
}

/// The checksum of a line: of its JSON, seeded with its tag.
fn checksum(tag: &str, json: &[u8]) -> u64 {
    fnv1a64_words(fnv1a64(FNV_START, tag.as_bytes()), json)
}

/// One framed line: `<tag> <len> <fnv> <json>\n`, the checksum seeded with the tag.
fn frame(tag: &str, json: &[u8]) -> Vec<u8> {
    let sum = checksum(tag, json);
    let mut line = format!("{tag} {} {sum:016x} ", json.len()).into_bytes();
    line.extend_from_slice(json);
    line.push(b'\n');
    line
}

/// The framed line of run `run`'s record.
pub(crate) fn record_line(run: usize, json: &[u8]) -> Vec<u8> {
    frame(&format!("run {run}"), json)
}

/// Parses one framed line at the start of `bytes` whose tag has `tag_words` words: returns
/// the tag, the JSON and the line's length, or `None` when it is torn or corrupt.
fn unframe(bytes: &[u8], tag_words: usize) -> Option<(&str, &[u8], usize)> {
    // The prefix is short ASCII: tag words, length, checksum, each followed by one space.
    let mut at = 0;
    for _ in 0..tag_words + 2 {
        at += bytes.get(at..)?.iter().take(64).position(|&b| b == b' ')? + 1;
    }
    let prefix = std::str::from_utf8(&bytes[..at - 1]).ok()?;
    let mut words = prefix.rsplitn(3, ' ');
    let sum = u64::from_str_radix(words.next()?, 16).ok()?;
    let len: usize = words.next()?.parse().ok()?;
    let tag = words.next()?;
    let json = bytes.get(at..at.checked_add(len)?)?;
    if bytes.get(at + len) != Some(&b'\n') || checksum(tag, json) != sum {
        return None;
    }
    Some((tag, json, at + len + 1))
}

/// A checkpoint as read from disk.
pub(crate) struct Contents {
    /// What it was written for.
    pub identity: Identity,
    /// The study's plan, JSON.
    pub plan: Vec<u8>,
    /// `(run, record JSON)` of every intact run line, in file order.
    pub records: Vec<(usize, Vec<u8>)>,
    /// Length of the intact part of the file; the rest is discarded.
    pub intact_len: u64,
    /// Bytes after the intact part (a torn or corrupt tail), 0 when none.
    pub discarded: u64,
}

fn not_a_checkpoint(path: &Path, why: &str) -> Error {
    InputError::msg(format!(
        "{why}: not a checkpoint this locus can resume; pass --fresh to discard it and start over, \
         or choose another --out"
    ))
    .in_file(path)
    .into()
}

/// Reads the checkpoint at `path`; `Ok(None)` when there is none.
pub(crate) fn read(path: &Path) -> Result<Option<Contents>> {
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(path, e)),
    };
    // The header is written atomically: a bad one is another file or a damaged disk, not a
    // torn write.
    let Some((FORMAT, identity, mut at)) = unframe(&bytes, 1) else {
        let why = if bytes.starts_with(b"locus-checkpoint-") {
            "checkpoint of another format or with a damaged header"
        } else {
            "not a locus checkpoint"
        };
        return Err(not_a_checkpoint(path, why));
    };
    let identity: Identity =
        serde_json::from_slice(identity).map_err(|e| not_a_checkpoint(path, &format!("unreadable header ({e})")))?;
    let Some(("plan", plan, len)) = bytes.get(at..).and_then(|b| unframe(b, 1)) else {
        return Err(not_a_checkpoint(path, "checkpoint with a damaged plan"));
    };
    let plan = plan.to_vec();
    at += len;
    let mut records = Vec::new();
    while at < bytes.len() {
        let Some((tag, json, len)) = unframe(&bytes[at..], 2) else { break };
        let Some(run) = tag.strip_prefix("run ").and_then(|r| r.parse::<usize>().ok()) else { break };
        records.push((run, json.to_vec()));
        at += len;
    }
    Ok(Some(Contents { identity, plan, records, intact_len: at as u64, discarded: (bytes.len() - at) as u64 }))
}

/// Writes a new checkpoint at `path` holding only its header (identity and plan), atomically.
/// Its directory entry reaches the disk with the first append ([`Appender::append`]), off the
/// batch's critical path: a power loss before that loses no saved run.
pub(crate) fn create(path: &Path, identity: &Identity, plan_json: &[u8]) -> Result<()> {
    let id = serde_json::to_vec(identity).map_err(|e| Error::Run(format!("serialising the checkpoint: {e}")))?;
    let mut text = frame(FORMAT, &id);
    text.extend(frame("plan", plan_json));
    crate::output::write_atomic(path, &text)
}

/// Appends run lines to a checkpoint.
pub(crate) struct Appender {
    file: fs::File,
    path: PathBuf,
    /// The directory holding the file was synced (done before the first append).
    dir_synced: bool,
}

impl Appender {
    /// Opens the checkpoint at `path` for appending after its first `intact_len` bytes (what
    /// follows is a torn tail and is cut off first). Holds an exclusive lock on it while
    /// open: a second locus running into the same directory is refused instead of mixing its
    /// lines in.
    pub fn open(path: &Path, intact_len: u64) -> Result<Self> {
        let io = |e| Error::io(path, e);
        let file = fs::OpenOptions::new().append(true).open(path).map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                return Err(InputError::msg(
                    "another locus is running into this output directory (it holds this checkpoint); \
                     wait for it or choose another --out",
                )
                .in_file(path)
                .into());
            }
            Err(fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        if file.metadata().map_err(io)?.len() != intact_len {
            file.set_len(intact_len).map_err(io)?;
            file.sync_all().map_err(io)?;
        }
        Ok(Self { file, path: path.to_path_buf(), dir_synced: false })
    }

    /// Appends `lines` (whole framed lines) and waits until they are on disk.
    pub fn append(&mut self, lines: &[u8]) -> Result<()> {
        if !self.dir_synced {
            // A record is durable only if the file's name is.
            crate::output::sync_dir(
                self.path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")),
            )?;
            self.dir_synced = true;
        }
        let io = |e| Error::io(&self.path, e);
        self.file.write_all(lines).map_err(io)?;
        self.file.sync_data().map_err(io)
    }
}

/// True when `value` serialises no NaN or infinity. JSON writes those as `null`, which reads
/// back as an error or as `None`: a record holding one cannot be checkpointed faithfully,
/// while every finite `f64` reads back bit for bit (`serde_json`'s `float_roundtrip`). This
/// walks the value without writing anything, far cheaper than reading the JSON back.
pub(crate) fn all_finite<T: Serialize + ?Sized>(value: &T) -> bool {
    value.serialize(Finite).is_ok()
}

/// The serializer of [`all_finite`]: fails at the first non-finite float.
#[derive(Clone, Copy)]
struct Finite;

#[derive(Debug)]
struct NotFinite;

impl std::fmt::Display for NotFinite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a non-finite float")
    }
}

impl std::error::Error for NotFinite {}

impl serde::ser::Error for NotFinite {
    fn custom<M: std::fmt::Display>(_: M) -> Self {
        NotFinite
    }
}

macro_rules! finite_scalars {
    ($($method:ident: $t:ty),* $(,)?) => {
        $(fn $method(self, _: $t) -> std::result::Result<(), NotFinite> { Ok(()) })*
    };
}

impl serde::Serializer for Finite {
    type Ok = ();
    type Error = NotFinite;
    type SerializeSeq = Self;
    type SerializeTuple = Self;
    type SerializeTupleStruct = Self;
    type SerializeTupleVariant = Self;
    type SerializeMap = Self;
    type SerializeStruct = Self;
    type SerializeStructVariant = Self;

    finite_scalars!(
        serialize_bool: bool, serialize_i8: i8, serialize_i16: i16, serialize_i32: i32, serialize_i64: i64,
        serialize_u8: u8, serialize_u16: u16, serialize_u32: u32, serialize_u64: u64, serialize_char: char,
        serialize_str: &str, serialize_bytes: &[u8], serialize_unit_struct: &'static str,
    );

    fn serialize_f32(self, v: f32) -> std::result::Result<(), NotFinite> {
        if v.is_finite() { Ok(()) } else { Err(NotFinite) }
    }
    fn serialize_f64(self, v: f64) -> std::result::Result<(), NotFinite> {
        if v.is_finite() { Ok(()) } else { Err(NotFinite) }
    }
    fn serialize_none(self) -> std::result::Result<(), NotFinite> {
        Ok(())
    }
    fn serialize_some<T: Serialize + ?Sized>(self, v: &T) -> std::result::Result<(), NotFinite> {
        v.serialize(self)
    }
    fn serialize_unit(self) -> std::result::Result<(), NotFinite> {
        Ok(())
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, _: &'static str) -> std::result::Result<(), NotFinite> {
        Ok(())
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        v: &T,
    ) -> std::result::Result<(), NotFinite> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        v: &T,
    ) -> std::result::Result<(), NotFinite> {
        v.serialize(self)
    }
    fn serialize_seq(self, _: Option<usize>) -> std::result::Result<Self, NotFinite> {
        Ok(self)
    }
    fn serialize_tuple(self, _: usize) -> std::result::Result<Self, NotFinite> {
        Ok(self)
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> std::result::Result<Self, NotFinite> {
        Ok(self)
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> std::result::Result<Self, NotFinite> {
        Ok(self)
    }
    fn serialize_map(self, _: Option<usize>) -> std::result::Result<Self, NotFinite> {
        Ok(self)
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> std::result::Result<Self, NotFinite> {
        Ok(self)
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> std::result::Result<Self, NotFinite> {
        Ok(self)
    }
}

/// The compound parts of [`Finite`]: every element, key and field is checked in turn.
macro_rules! finite_compound {
    ($($trait:ident :: $method:ident ($($name:ty)?)),* $(,)?) => {
        $(impl serde::ser::$trait for Finite {
            type Ok = ();
            type Error = NotFinite;
            fn $method<T: Serialize + ?Sized>(&mut self, $(_: $name,)? v: &T) -> std::result::Result<(), NotFinite> {
                v.serialize(*self)
            }
            fn end(self) -> std::result::Result<(), NotFinite> {
                Ok(())
            }
        })*
    };
}

finite_compound!(
    SerializeSeq::serialize_element(),
    SerializeTuple::serialize_element(),
    SerializeTupleStruct::serialize_field(),
    SerializeTupleVariant::serialize_field(),
    SerializeStruct::serialize_field(&'static str),
    SerializeStructVariant::serialize_field(&'static str),
);

impl serde::ser::SerializeMap for Finite {
    type Ok = ();
    type Error = NotFinite;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, k: &T) -> std::result::Result<(), NotFinite> {
        k.serialize(*self)
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, v: &T) -> std::result::Result<(), NotFinite> {
        v.serialize(*self)
    }
    fn end(self) -> std::result::Result<(), NotFinite> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn identity() -> Identity {
        Identity {
            build: "0.1.0-abc".into(),
            experiment: "x".into(),
            source_fnv: "1".into(),
            world_fnv: None,
            quick: true,
            seed: 7,
            runs: 4,
            data: None,
            shard: None,
            trace: false,
            tum: false,
        }
    }

    #[test]
    fn records_round_trip_and_a_torn_tail_is_discarded() {
        let dir = tempfile_dir("torn");
        let path = dir.join(CHECKPOINT_FILE);
        create(&path, &identity(), b"[1,2]").unwrap();
        let mut a = Appender::open(&path, fs::metadata(&path).unwrap().len()).unwrap();
        a.append(&record_line(2, b"{\"v\":2.5}")).unwrap();
        a.append(&record_line(0, b"{\"v\":0.5}")).unwrap();
        drop(a);
        let whole = fs::read(&path).unwrap();
        let c = read(&path).unwrap().unwrap();
        assert_eq!(c.identity, identity());
        assert_eq!(c.plan, b"[1,2]");
        assert_eq!(c.records, vec![(2, b"{\"v\":2.5}".to_vec()), (0, b"{\"v\":0.5}".to_vec())]);
        assert_eq!((c.intact_len, c.discarded), (whole.len() as u64, 0));

        // Every cut inside the last line (power loss mid-append) loses exactly that line.
        let last = record_line(0, b"{\"v\":0.5}").len();
        for cut in 1..=last {
            fs::write(&path, &whole[..whole.len() - cut]).unwrap();
            let c = read(&path).unwrap().unwrap();
            assert_eq!(c.records.len(), 1, "cut {cut}");
            assert_eq!(c.intact_len, (whole.len() - last) as u64);
            assert_eq!(c.discarded, (last - cut) as u64);
        }
        // A flipped byte in a record's JSON fails its checksum; it and what follows go.
        let mut bad = whole.clone();
        let at = whole.len() - last - 3;
        bad[at] ^= 1;
        fs::write(&path, &bad).unwrap();
        assert!(read(&path).unwrap().unwrap().records.is_empty());

        // One appender at a time.
        let held = Appender::open(&path, fs::metadata(&path).unwrap().len()).unwrap();
        let e = Appender::open(&path, fs::metadata(&path).unwrap().len()).err().expect("locked").to_string();
        assert!(e.contains("another locus is running"), "{e}");
        drop(held);

        // Appending after a torn tail cuts the tail off first.
        fs::write(&path, &whole[..whole.len() - 4]).unwrap();
        let c = read(&path).unwrap().unwrap();
        let mut a = Appender::open(&path, c.intact_len).unwrap();
        a.append(&record_line(0, b"{\"v\":0.5}")).unwrap();
        assert_eq!(fs::read(&path).unwrap(), whole);
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_damaged_header_is_refused() {
        let dir = tempfile_dir("header");
        let path = dir.join(CHECKPOINT_FILE);
        assert!(read(&path).unwrap().is_none(), "no file, no checkpoint");
        create(&path, &identity(), b"null").unwrap();
        let mut bytes = fs::read(&path).unwrap();
        bytes[25] ^= 1;
        fs::write(&path, &bytes).unwrap();
        let e = read(&path).err().expect("refused").to_string();
        assert!(e.contains("--fresh"), "{e}");
        fs::write(&path, "hello\n").unwrap();
        let e = read(&path).err().expect("refused").to_string();
        assert!(e.contains("not a locus checkpoint"), "{e}");
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn non_finite_floats_are_found_anywhere() {
        #[derive(Serialize)]
        enum E {
            V { x: Vec<(u8, Option<f64>)> },
        }
        assert!(all_finite(&(1u8, "a", vec![0.5, -0.0, f64::MAX], Some([1.0f32]))));
        assert!(!all_finite(&vec![0.5, f64::NAN]));
        assert!(!all_finite(&E::V { x: vec![(1, None), (2, Some(f64::NEG_INFINITY))] }));
        let map: std::collections::BTreeMap<u8, f32> = [(1, f32::INFINITY)].into();
        assert!(!all_finite(&map));
    }

    #[test]
    fn differences_are_named() {
        let a = identity();
        assert_eq!(a.difference(&a), None);
        let b = Identity { seed: 8, ..identity() };
        assert_eq!(a.difference(&b).unwrap(), "it is of seed 7, this run has seed 8");
        let b = Identity { shard: Some("1/2".into()), ..identity() };
        assert!(a.difference(&b).unwrap().contains("shard none, this run is shard 1/2"));
        let b = Identity { source_fnv: "2".into(), ..identity() };
        assert!(a.difference(&b).unwrap().contains("experiment file changed"));
    }

    fn tempfile_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("locus-checkpoint-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }
}
