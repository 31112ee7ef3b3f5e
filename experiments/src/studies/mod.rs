//! Studies: what a batch of Monte Carlo runs measures and reports.
//!
//! A study runs one Monte Carlo run into a serialisable per-run record, and turns the records
//! of all runs (in run-index order) into a report. Because the report is a pure function of
//! the ordered records, a batch gives byte-identical results for any thread count, and shards
//! merged with `locus merge` give exactly the unsharded result.

pub mod consistency;
pub mod tracking;

use crate::error::Result;
use crate::output::Csv;
use crate::setup::Prepared;
use locus_engine::Sink;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// What a study reports after all runs.
pub struct Report {
    /// Headline figures (`summary.json`'s `metrics`).
    pub metrics: serde_json::Value,
    /// One row per run (`runs.csv`).
    pub runs_csv: Csv,
    /// Figures: `(file name, SVG text)`, written under `plots/`.
    pub plots: Vec<(String, String)>,
    /// Other outputs: `(file name, contents)`, written next to `summary.json` (e.g. the
    /// placement's `landmarks.csv` and LP files).
    pub files: Vec<(String, Vec<u8>)>,
}

/// A study.
pub trait Study: Sync {
    /// The record of one Monte Carlo run.
    type Run: Serialize + DeserializeOwned + Send;
    /// Runs Monte Carlo run `run`; `extra` also observes it (traces, recordings).
    fn run(&self, prepared: &Prepared, run: usize, threads: usize, extra: &mut dyn Sink) -> Result<Self::Run>;
    /// The report of all runs, given in run-index order.
    fn report(&self, prepared: &Prepared, runs: &[Self::Run]) -> Result<Report>;
}
