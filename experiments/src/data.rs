//! Where datasets are found. Datasets (EWAP, ROS maps) are never shipped with locus; a
//! dataset path in an experiment may start with `$LOCUS_DATA`, which stands for the datasets
//! root: the environment variable `LOCUS_DATA` when set, else `../shared/datasets` relative to
//! the working directory (where a checkout next to the project's `shared/` folder has them).
//! `--data DIR` replaces an experiment's dataset directory outright.

use std::path::{Path, PathBuf};

/// The environment variable naming the datasets root.
pub const DATA_ENV: &str = "LOCUS_DATA";
/// The datasets root when [`DATA_ENV`] is unset, relative to the working directory.
pub const DEFAULT_DATA_ROOT: &str = "../shared/datasets";
/// The placeholder for the datasets root at the start of a dataset path.
pub const DATA_PLACEHOLDER: &str = "$LOCUS_DATA";

/// The datasets root: `$LOCUS_DATA`, else [`DEFAULT_DATA_ROOT`].
pub fn data_root() -> PathBuf {
    match std::env::var_os(DATA_ENV) {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => PathBuf::from(DEFAULT_DATA_ROOT),
    }
}

/// `p` with a leading `$LOCUS_DATA` replaced by the datasets root, or `None` when `p` does not
/// start with it (then it is relative to the experiment file).
pub fn expand(p: &str) -> Option<PathBuf> {
    let rest = p.strip_prefix(DATA_PLACEHOLDER)?;
    if !(rest.is_empty() || rest.starts_with('/') || rest.starts_with('\\')) {
        return None;
    }
    Some(data_root().join(Path::new(rest.trim_start_matches(['/', '\\']))))
}

/// How to point locus at a dataset, for error messages.
pub fn how_to_point_at(what: &str) -> String {
    format!(
        "{what} is not shipped with locus, the README says where to get it; pass `--data DIR` with its \
         directory, or set {DATA_ENV} to the datasets root that {DATA_PLACEHOLDER} in the experiment stands \
         for, now {}",
        data_root().display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_leading_placeholder_expands() {
        assert_eq!(expand("$LOCUS_DATA/ewap/seq_eth"), Some(data_root().join("ewap/seq_eth")));
        assert_eq!(expand("$LOCUS_DATA"), Some(data_root()));
        assert_eq!(expand("$LOCUS_DATAX/ewap"), None);
        assert_eq!(expand("data/$LOCUS_DATA/ewap"), None);
        assert_eq!(expand("../ewap"), None);
    }
}
