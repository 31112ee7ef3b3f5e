//! The consistency study's parameters as an experiment writes them, and their validation.

use crate::error::InputError;
use crate::schema::positive;
use locus_sensors::reference::{Field, Section, Shape};
use serde::{Deserialize, Serialize};

/// Parameters of the consistency study.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConsistencyParams {
    /// Radius of the guarantee `Pr[||e_xy|| < lambda]`, m.
    pub lambda_m: f64,
    /// Confidence of the NEES bounds (default 0.95).
    #[serde(default = "default_confidence")]
    pub nees_confidence: f64,
}

fn default_confidence() -> f64 {
    0.95
}

/// The consistency study's sections of the experiment reference.
pub const REFERENCE: &[Section] = &[ConsistencyParams::REFERENCE];

impl ConsistencyParams {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.consistency",
        about: "Odometry-only consistency: do the predicted covariances match the real error? `Consistency(...)`.",
        shape: Shape::Fields(&[
            Field::required(
                "lambda_m",
                "number",
                "m",
                "Radius of the guarantee Pr[||e_xy|| < lambda] compared with its prediction.",
            ),
            Field::with_default("nees_confidence", "number", "", "0.95", "Confidence of the NEES bounds, in (0, 1)."),
        ]),
    };
}

impl ConsistencyParams {
    /// Checks the values.
    pub(crate) fn validate(&self) -> Result<(), InputError> {
        positive("study.lambda_m", self.lambda_m)?;
        if !(self.nees_confidence > 0.0 && self.nees_confidence < 1.0) {
            return Err(InputError::field(
                "study.nees_confidence",
                format!("must be in (0, 1), got {}", self.nees_confidence),
            ));
        }
        Ok(())
    }
}
