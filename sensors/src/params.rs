//! Parameter validation shared by every parameter type of the sensor models and, through the
//! re-export in `locus-robots`, of the robot models: one error type and one set of checks, so a
//! bad value reads the same whichever crate rejects it.

/// A parameter that failed validation: which field, and what was expected.
///
/// `field` is the serde path of the offending field relative to the validated value (e.g.
/// `k_left_sqrt_m` or `sda.r_min_m`), so the experiment layer can point at the right line of
/// a RON file (it prefixes the path of the value, e.g. `robots[0].body.`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("invalid `{field}`: {message}")]
pub struct ParamError {
    /// The field path, e.g. `k_left_sqrt_m` or `covariance.sigma_x2_m2`.
    pub field: String,
    /// What was expected and what was found, e.g. `must be finite and >= 0, got -0.1`.
    pub message: String,
}

impl ParamError {
    /// A new error for `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self { field: field.into(), message: message.into() }
    }

    /// The same error one struct level up: `field` becomes `prefix.field`.
    pub fn nested(self, prefix: &str) -> Self {
        Self { field: format!("{prefix}.{}", self.field), message: self.message }
    }
}

/// `value` must be finite.
pub fn finite(field: &str, value: f64) -> Result<(), ParamError> {
    if value.is_finite() { Ok(()) } else { Err(ParamError::new(field, format!("must be finite, got {value}"))) }
}

/// `value` must be finite and strictly positive.
pub fn positive(field: &str, value: f64) -> Result<(), ParamError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ParamError::new(field, format!("must be finite and > 0, got {value}")))
    }
}

/// `value` must be finite and non-negative.
pub fn non_negative(field: &str, value: f64) -> Result<(), ParamError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ParamError::new(field, format!("must be finite and >= 0, got {value}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_field_and_value() {
        let e = non_negative("k_left_sqrt_m", -0.1).unwrap_err();
        assert_eq!(e.field, "k_left_sqrt_m");
        assert_eq!(e.message, "must be finite and >= 0, got -0.1");
        assert_eq!(e.to_string(), "invalid `k_left_sqrt_m`: must be finite and >= 0, got -0.1");
        assert_eq!(positive("r_max_m", 0.0).unwrap_err().message, "must be finite and > 0, got 0");
        assert!(positive("x", f64::NAN).is_err());
        assert_eq!(finite("x_m", f64::INFINITY).unwrap_err().message, "must be finite, got inf");
        assert!(finite("x", -3.0).is_ok());
        assert_eq!(finite("x_m", f64::NAN).unwrap_err().nested("mount").field, "mount.x_m");
    }
}
