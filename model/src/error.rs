//! Typed errors of the optical model.
//!
//! Every variant names the offending parameter, the value it got and what was expected, so a
//! caller (the CLI, the calibration) can report it without further context.

/// Error of the optical model: a non-physical parameter, an unknown Zernike order or a sampling
/// that would alias.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// A parameter is outside its physical range (negative radius, zero wavelength, NaN, ...).
    #[error("parameter `{name}` = {got} is out of range: expected {expected}")]
    OutOfRange {
        name: String,
        got: f64,
        expected: String,
    },
    /// A Zernike Noll index that is not defined (Noll indices start at 1).
    #[error("unknown Zernike term: Noll index {got}, expected an index >= 1 (and <= {max})")]
    UnknownZernike { got: usize, max: usize },
    /// The sampling grid cannot represent the requested field without aliasing.
    #[error("sampling would alias: {what} is {got:.4}, expected {expected}; {hint}")]
    Aliasing {
        what: String,
        got: f64,
        expected: String,
        hint: String,
    },
    /// Array sizes that do not match.
    #[error("size mismatch for `{name}`: expected {expected}, got {got}")]
    Size {
        name: String,
        expected: usize,
        got: usize,
    },
}

/// Check that `value` is finite and strictly positive.
pub(crate) fn check_positive(name: &str, value: f64) -> Result<(), ModelError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ModelError::OutOfRange {
            name: name.to_string(),
            got: value,
            expected: "a finite value > 0".to_string(),
        })
    }
}
