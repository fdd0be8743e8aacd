//! Helpers for the sections' tests: the default file with one edit, and the refusal's text.

use super::{Config, ConfigError, DEFAULT_TOML};

/// Parses the default configuration after `edit` has rewritten its text.
pub(super) fn edited(edit: impl Fn(&str) -> String) -> Result<Config, ConfigError> {
    Config::from_toml_str(&edit(DEFAULT_TOML), "test.toml")
}

/// The message of a configuration that must be refused.
pub(super) fn refused(r: Result<Config, ConfigError>) -> String {
    r.expect_err("config should be refused").to_string()
}
