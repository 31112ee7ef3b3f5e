//! locus-experiments: the RON experiment schema, the studies, Monte Carlo batches, reports and
//! plots.
//!
//! The flow of `locus run FILE.ron`: [`schema::LoadedExperiment::from_file`] parses and
//! validates the file (errors name file, line and field); [`setup::Prepared`] loads the world
//! and builds the robots; [`batch::run`] runs the Monte Carlo batch on a thread pool (or one
//! shard of it) and writes `summary.json`, `runs.csv`, `plots/*.svg` and optional traces.
#![warn(missing_docs)]

pub mod batch;
pub mod checkpoint;
pub mod data;
pub mod error;
pub mod faults;
pub mod mapio;
pub mod output;
pub mod plot;
pub mod reference;
pub mod ronpath;
pub mod schema;
pub mod setup;
pub mod shipped;
pub mod studies;
pub mod traces;

pub use error::{Error, InputError, Result};
