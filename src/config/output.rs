//! The `[output]` section: where the daemon's per-cycle records go.

use serde::{Deserialize, Serialize};

use super::check::Invalid;

/// Where the daemon's per-cycle records go.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// The results log: one JSON line appended per cycle.
    pub results_log: String,
}

pub(super) fn validate(output: &OutputConfig) -> Result<(), Invalid> {
    if output.results_log.trim().is_empty() {
        return Err(Invalid::new("output.results_log", "is an empty path"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::Config;

    #[test]
    fn output_section_parses_and_is_validated() {
        assert_eq!(Config::default().output.results_log, "/var/lib/fishloc/results.jsonl");
        let e = refused(edited(|t| {
            t.replace("results_log = \"/var/lib/fishloc/results.jsonl\"", "results_log = \"\"")
        }));
        assert!(e.contains("output.results_log"), "{e}");
    }
}
