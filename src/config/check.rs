//! What every section's validation shares: the refusal it returns and the two number rules most
//! keys follow.

/// One refused value: the key as the file spells it and what is wrong with it. The caller turns
/// it into a [`super::ConfigError::Invalid`] naming the file.
#[derive(Debug)]
pub(super) struct Invalid {
    pub(super) key: String,
    pub(super) problem: String,
}

impl Invalid {
    pub(super) fn new(key: impl Into<String>, problem: impl Into<String>) -> Invalid {
        Invalid {
            key: key.into(),
            problem: problem.into(),
        }
    }
}

pub(super) fn positive(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("{v} must be a positive finite number")))
    }
}

pub(super) fn non_negative(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("{v} must be a finite number >= 0")))
    }
}
