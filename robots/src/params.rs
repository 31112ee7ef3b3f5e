//! Parameter validation shared by every parameter type of the crate.

/// A parameter that failed validation: which field, and what was expected.
///
/// `field` is the serde name of the offending field, so the experiment layer can point at the
/// right line of a RON file (it prefixes the path of the value, e.g. `robots[0].body.`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("invalid `{field}`: {message}")]
pub struct ParamError {
    /// The field name, e.g. `k_left_sqrt_m`.
    pub field: String,
    /// What was expected and what was found, e.g. `must be finite and >= 0, got -0.1`.
    pub message: String,
}

impl ParamError {
    /// A new error for `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self { field: field.into(), message: message.into() }
    }
}

/// `value` must be finite.
pub(crate) fn finite(field: &str, value: f64) -> Result<(), ParamError> {
    if value.is_finite() { Ok(()) } else { Err(ParamError::new(field, format!("must be finite, got {value}"))) }
}

/// `value` must be finite and strictly positive.
pub(crate) fn positive(field: &str, value: f64) -> Result<(), ParamError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ParamError::new(field, format!("must be finite and > 0, got {value}")))
    }
}

/// `value` must be finite and non-negative.
pub(crate) fn non_negative(field: &str, value: f64) -> Result<(), ParamError> {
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
        assert!(positive("x", 0.0).is_err());
        assert!(positive("x", f64::NAN).is_err());
        assert!(finite("x", f64::INFINITY).is_err());
        assert!(finite("x", -3.0).is_ok());
    }
}
