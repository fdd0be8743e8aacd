//! Shared by the locate targets: their config and the invariants every [`Outcome`] must keep,
//! whatever went in.

use fishloc::config::{Config, DEFAULT_TOML};
use fishloc::core::pipeline::Outcome;
use fishloc::core::report::FixRecord;

/// The default config with fuzz/seed.sh's short window (0.84 s from the transmission's start,
/// the command chirp moved up to the sequence's end): a third of the default window, so a third
/// of the matched filter's work per input, and the reference files (0.83 s) fit it.
pub fn short_config() -> Config {
    let text = DEFAULT_TOML
        .replacen("\nwindow_s = 2.5\n", "\nwindow_s = 0.84\n", 1)
        .replacen("\npre_roll_s = 0.5\n", "\npre_roll_s = 0.0\n", 1)
        .replacen("\nat_s = 1.2\n", "\nat_s = 0.81\n", 1);
    let config = Config::from_toml_str(&text, "short.toml").expect("the short window is valid");
    assert_eq!(config.window_samples(), 40_320, "the short window's edits took");
    config
}

/// A fix is finite, inside the tank and within the GDOP limit; the record of a fix has a
/// position and no reason, anything else's a reason and no position; the record serialises.
pub fn check_outcome(outcome: &Outcome, config: &Config) {
    let fix = outcome.verdict.fix();
    if let Some(solution) = fix {
        assert!(
            config.tank.admits_fix(solution.position_m),
            "fix outside the tank: {:?}",
            solution.position_m
        );
        assert!(solution.clock_bias_m.is_finite(), "non-finite clock bias");
        assert!(solution.dop.gdop <= config.solver.gdop_limit, "gdop {}", solution.dop.gdop);
    }
    let record = FixRecord::new(outcome, Some("fuzz.wav".into()), 0);
    assert_eq!(record.position_m.is_some(), fix.is_some(), "{outcome:?}");
    assert_eq!(record.reason.is_some(), fix.is_none(), "{outcome:?}");
    assert_eq!(record.reason_code.is_some(), fix.is_none(), "{outcome:?}");
    let line = record.to_json_line();
    assert!(line.starts_with("{\"class\":\"FIX\""), "{line}");
}
