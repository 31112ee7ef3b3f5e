//! Structured mutation of text inputs and a bounded, reproducible proptest runner, shared by
//! the fuzz tests of `locus-worlds`, `locus-experiments` and the binary (each includes this
//! file with `#[path]`, as they are different crates).
//!
//! A mutation works on tokens (numbers, words, string literals, white space, single
//! punctuation characters), so one mutator serves RON, YAML, obsmat text, XML and JSON: it
//! deletes, duplicates or swaps tokens, replaces numbers with extremes, words with other words
//! of the same text (another variant, another field), strings with awkward ones, inserts
//! fragments (an unknown field, a bracket, a YAML anchor) and truncates.
//!
//! Every target runs a fixed number of cases from a fixed seed (derived from its name), so CI
//! is reproducible; `LOCUS_FUZZ_CASES=N` runs N cases per target instead and
//! `LOCUS_FUZZ_SEED=S` starts from another seed, for longer local campaigns
//! (`LOCUS_FUZZ_LAST=FILE` keeps the case being run in FILE, for one that aborts the process).
#![allow(dead_code)] // each test binary uses its own subset

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, RngSeed, TestCaseError, TestRunner};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::Instant;

/// What a token is; mutations pick tokens of one kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Digits, with a fraction and an exponent (a sign is punctuation).
    Number,
    /// Letters, digits and `_`, starting with a letter or `_`.
    Word,
    /// A double-quoted string with its quotes.
    Str,
    /// A run of white space.
    Space,
    /// Any other single character.
    Punct,
}

/// Splits `text` into tokens; joining them gives `text` back.
pub fn tokenize(text: &str) -> Vec<(Kind, String)> {
    let chars: Vec<char> = text.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let start = i;
        let kind = if c.is_ascii_digit() {
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '.' || chars[i] == '_') {
                // An exponent's sign belongs to the number: 1e-3.
                if matches!(chars[i], 'e' | 'E') && matches!(chars.get(i + 1), Some('-' | '+')) {
                    i += 1;
                }
                i += 1;
            }
            Kind::Number
        } else if c.is_alphabetic() || c == '_' {
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            Kind::Word
        } else if c == '"' {
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                i += if chars[i] == '\\' { 2 } else { 1 };
            }
            i = (i + 1).min(chars.len());
            Kind::Str
        } else if c.is_whitespace() {
            while i < chars.len() && chars[i].is_whitespace() {
                i += 1;
            }
            Kind::Space
        } else {
            i += 1;
            Kind::Punct
        };
        out.push((kind, chars[start..i].iter().collect()));
    }
    out
}

/// Numbers that break assumptions: zero, negative, huge, tiny, not finite, beyond `u64`.
pub const NUMBERS: &[&str] = &[
    "0",
    "0.0",
    "-1",
    "1",
    "2",
    "1e308",
    "1e-320",
    "1e400",
    "NaN",
    "inf",
    "-inf",
    "4294967296",
    "18446744073709551615",
    "18446744073709551616",
    "99999999999999999999999",
    "1.5",
    "65535",
    "255",
    "256",
];

/// String literals that break assumptions: empty, paths, the datasets root, control
/// characters, long, a built-in world's name.
pub const STRINGS: &[&str] = &[
    "\"\"",
    "\" \"",
    "\"a/b\"",
    "\"../..\"",
    "\"/\"",
    "\"$LOCUS_DATA\"",
    "\"$LOCUS_DATA/nowhere\"",
    "\"\\u{0}\"",
    "\"\\\"",
    "\"floor\"",
    "\"uwb_arena\"",
    "\"xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx\"",
];

/// Fragments to insert: an unknown field, brackets, separators, YAML and XML syntax.
pub const FRAGMENTS: &[&str] =
    &["zz_unknown: 1, ", "(", ")", "[", "]", ",", ":", "\"", "\n", "#", "&a ", "*a ", "<", "/>", "{", "}", "-", "//"];

/// One edit of a token list.
#[derive(Clone, Debug)]
pub enum Mutation {
    /// Delete a token.
    Delete(Index),
    /// Write a token twice.
    Duplicate(Index),
    /// Exchange two tokens.
    Swap(Index, Index),
    /// Replace a number with one of [`NUMBERS`].
    Number(Index, Index),
    /// Replace a word with another word of the text.
    Word(Index, Index),
    /// Replace a string literal with one of [`STRINGS`].
    Str(Index, Index),
    /// Insert one of [`FRAGMENTS`] before a token.
    Insert(Index, Index),
    /// Cut the text inside a token.
    Truncate(Index),
}

/// A mutation; numbers and words, where the structure is, come up most often.
pub fn mutation() -> impl Strategy<Value = Mutation> {
    let i = any::<Index>;
    prop_oneof![
        2 => i().prop_map(Mutation::Delete),
        1 => i().prop_map(Mutation::Duplicate),
        1 => (i(), i()).prop_map(|(a, b)| Mutation::Swap(a, b)),
        4 => (i(), i()).prop_map(|(a, b)| Mutation::Number(a, b)),
        2 => (i(), i()).prop_map(|(a, b)| Mutation::Word(a, b)),
        1 => (i(), i()).prop_map(|(a, b)| Mutation::Str(a, b)),
        2 => (i(), i()).prop_map(|(a, b)| Mutation::Insert(a, b)),
        1 => i().prop_map(Mutation::Truncate),
    ]
}

/// One to `max` mutations.
pub fn mutations(max: usize) -> impl Strategy<Value = Vec<Mutation>> {
    proptest::collection::vec(mutation(), 1..=max)
}

/// The token of `kind` chosen by `at` (`None` if there is none).
fn pick(tokens: &[(Kind, String)], kind: Option<Kind>, at: &Index) -> Option<usize> {
    let of_kind: Vec<usize> = (0..tokens.len()).filter(|&k| kind.is_none_or(|want| tokens[k].0 == want)).collect();
    (!of_kind.is_empty()).then(|| of_kind[at.index(of_kind.len())])
}

/// `text` with `edits` applied in order.
pub fn apply(text: &str, edits: &[Mutation]) -> String {
    let mut t = tokenize(text);
    for m in edits {
        if t.is_empty() {
            break;
        }
        match m {
            Mutation::Delete(a) => {
                if let Some(k) = pick(&t, None, a) {
                    t.remove(k);
                }
            }
            Mutation::Duplicate(a) => {
                if let Some(k) = pick(&t, None, a) {
                    t.insert(k, t[k].clone());
                }
            }
            Mutation::Swap(a, b) => {
                if let (Some(x), Some(y)) = (pick(&t, None, a), pick(&t, None, b)) {
                    t.swap(x, y);
                }
            }
            Mutation::Number(a, b) => {
                if let Some(k) = pick(&t, Some(Kind::Number), a) {
                    t[k].1 = NUMBERS[b.index(NUMBERS.len())].to_string();
                }
            }
            Mutation::Word(a, b) => {
                if let (Some(x), Some(y)) = (pick(&t, Some(Kind::Word), a), pick(&t, Some(Kind::Word), b)) {
                    t[x].1 = t[y].1.clone();
                }
            }
            Mutation::Str(a, b) => {
                if let Some(k) = pick(&t, Some(Kind::Str), a) {
                    t[k].1 = STRINGS[b.index(STRINGS.len())].to_string();
                }
            }
            Mutation::Insert(a, b) => {
                if let Some(k) = pick(&t, None, a) {
                    t.insert(k, (Kind::Punct, FRAGMENTS[b.index(FRAGMENTS.len())].to_string()));
                }
            }
            Mutation::Truncate(a) => {
                if let Some(k) = pick(&t, None, a) {
                    let half: String = t[k].1.chars().take(t[k].1.chars().count() / 2).collect();
                    t.truncate(k);
                    t.push((Kind::Punct, half));
                }
            }
        }
    }
    t.into_iter().map(|(_, s)| s).collect()
}

/// Byte-level damage of binary files (images, shard files): flip a bit, set a byte to an
/// extreme, delete or repeat a range, cut.
#[derive(Clone, Debug)]
pub enum ByteEdit {
    /// Flip bit `bit` of a byte.
    Flip(Index, u8),
    /// Set a byte.
    Set(Index, u8),
    /// Delete up to 16 bytes.
    Delete(Index, u8),
    /// Repeat up to 16 bytes.
    Repeat(Index, u8),
    /// Cut the file.
    Truncate(Index),
}

/// One to `max` byte edits.
pub fn byte_edits(max: usize) -> impl Strategy<Value = Vec<ByteEdit>> {
    let i = any::<Index>;
    let edit = prop_oneof![
        3 => (i(), 0..8u8).prop_map(|(a, b)| ByteEdit::Flip(a, b)),
        2 => (i(), prop_oneof![Just(0u8), Just(255u8), any::<u8>()]).prop_map(|(a, b)| ByteEdit::Set(a, b)),
        1 => (i(), 1..16u8).prop_map(|(a, n)| ByteEdit::Delete(a, n)),
        1 => (i(), 1..16u8).prop_map(|(a, n)| ByteEdit::Repeat(a, n)),
        1 => i().prop_map(ByteEdit::Truncate),
    ];
    proptest::collection::vec(edit, 1..=max)
}

/// `bytes` with `edits` applied in order.
pub fn apply_bytes(bytes: &[u8], edits: &[ByteEdit]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for e in edits {
        if b.is_empty() {
            break;
        }
        match e {
            ByteEdit::Flip(a, bit) => {
                let k = a.index(b.len());
                b[k] ^= 1 << bit;
            }
            ByteEdit::Set(a, v) => {
                let k = a.index(b.len());
                b[k] = *v;
            }
            ByteEdit::Delete(a, n) => {
                let k = a.index(b.len());
                b.drain(k..(k + *n as usize).min(b.len()));
            }
            ByteEdit::Repeat(a, n) => {
                let k = a.index(b.len());
                let piece: Vec<u8> = b[k..(k + *n as usize).min(b.len())].to_vec();
                b.splice(k..k, piece);
            }
            ByteEdit::Truncate(a) => b.truncate(a.index(b.len())),
        }
    }
    b
}

fn env_u64(name: &str) -> Option<u64> {
    let v = std::env::var(name).ok()?;
    Some(v.trim().parse().unwrap_or_else(|_| panic!("{name} must be a whole number, got {v:?}")))
}

/// Runs `test` on `cases` values of `strategy` (or `LOCUS_FUZZ_CASES`) from a seed derived
/// from `name` (plus `LOCUS_FUZZ_SEED`), and prints how many cases it ran, how long that took
/// and how the cases ended. A panic inside `test` fails the target with the value that caused
/// it (after shrinking); `test` returns `Err(description)` for a property that does not hold,
/// else a label of the outcome (`"accepted"`, `"parse"`): a target whose cases all end in the
/// same early rejection tests little, and the tally shows it.
pub fn fuzz<S: Strategy>(name: &str, cases: u32, strategy: S, test: impl Fn(&S::Value) -> Result<&'static str, String>)
where
    S::Value: std::fmt::Debug,
{
    let cases = env_u64("LOCUS_FUZZ_CASES").map_or(cases, |n| n as u32);
    // FNV-1a of the name: each target has its own stream, the same on every machine.
    let mut seed =
        name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3));
    seed ^= env_u64("LOCUS_FUZZ_SEED").unwrap_or(0);
    let config = Config {
        cases,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        max_shrink_iters: 512,
        // Rejections are not used; keep proptest from reading its own env overrides of cases.
        ..Config::with_cases(cases)
    };
    let mut runner = TestRunner::new(config);
    let tally = std::cell::RefCell::new(std::collections::BTreeMap::<&str, usize>::new());
    let t0 = Instant::now();
    // A case that aborts the process (out of memory, a stack overflow) cannot be reported by
    // the runner: `LOCUS_FUZZ_LAST=FILE` keeps the case being run in FILE to find it.
    let last = std::env::var_os("LOCUS_FUZZ_LAST");
    let result = runner.run(&strategy, |v| {
        if let Some(f) = &last {
            std::fs::write(f, format!("{v:#?}")).expect("write LOCUS_FUZZ_LAST");
        }
        match catch_unwind(AssertUnwindSafe(|| test(&v))) {
            Ok(Ok(label)) => {
                *tally.borrow_mut().entry(label).or_default() += 1;
                Ok(())
            }
            Ok(Err(why)) => Err(TestCaseError::fail(why)),
            Err(p) => {
                let msg = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                Err(TestCaseError::fail(format!("panicked: {msg}")))
            }
        }
    });
    let outcomes: Vec<String> = tally.borrow().iter().map(|(k, n)| format!("{k} {n}")).collect();
    eprintln!(
        "fuzz {name}: {cases} cases in {:.2} s (seed {seed:#x}): {}",
        t0.elapsed().as_secs_f64(),
        outcomes.join(", ")
    );
    if let Err(e) = result {
        panic!("fuzz {name} found a failure: {e}");
    }
}
