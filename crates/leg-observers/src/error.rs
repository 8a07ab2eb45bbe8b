//! Typed errors of the observers.

use thiserror::Error;

/// A gain or threshold outside its valid range.
#[derive(Debug, Error, PartialEq)]
pub enum ObserverError {
    /// The named gain is not finite or outside its range.
    #[error("observer gain `{name}` = {value}: {reason}")]
    Gain {
        /// Gain name as in [`crate::MomentumGains`] / [`crate::SmoGains`] (and the Python keywords).
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// The valid range.
        reason: String,
    },
    /// The robot's control period is not a positive finite number of seconds.
    #[error("robot control period {0} s must be positive and finite")]
    Period(f64),
    /// An unknown observer kind (expected `smo` or `momentum`).
    #[error("unknown observer kind `{0}` (expected `smo` or `momentum`)")]
    Kind(String),
    /// An unknown gain keyword for this observer kind.
    #[error("unknown gain `{name}` for the {kind} observer (known: {known})")]
    UnknownGain {
        /// Observer kind.
        kind: &'static str,
        /// The keyword given.
        name: String,
        /// Accepted keywords.
        known: &'static str,
    },
}

/// Check that `value` is finite and in `[lo, hi]`.
pub(crate) fn check(name: &'static str, value: f64, lo: f64, hi: f64) -> Result<(), ObserverError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ObserverError::Gain {
            name,
            value,
            reason: if lo == f64::MIN_POSITIVE {
                format!("must be finite, positive and at most {hi}")
            } else {
                format!("must be finite and in [{lo}, {hi}]")
            },
        })
    }
}

/// Check the control period `dt` (s).
pub(crate) fn check_period(dt: f64) -> Result<(), ObserverError> {
    if dt.is_finite() && dt > 0.0 {
        Ok(())
    } else {
        Err(ObserverError::Period(dt))
    }
}
