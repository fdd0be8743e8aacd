//! Shared by the locate targets: the invariants every [`Outcome`] must keep, whatever went in.

use fishloc::config::Config;
use fishloc::pipeline::{Outcome, Status};
use fishloc::report::FixRecord;

/// A fix is finite, inside the tank and within the GDOP limit; anything else carries a reason;
/// the record serialises.
pub fn check_outcome(outcome: &Outcome, config: &Config) {
    match outcome.status {
        Status::Fix => {
            let solution = outcome.solution.as_ref().expect("a fix has a solution");
            assert!(
                config.tank.admits_fix(solution.position_m),
                "fix outside the tank: {:?}",
                solution.position_m
            );
            assert!(solution.clock_bias_m.is_finite(), "non-finite clock bias");
            assert!(solution.dop.gdop <= config.solver.gdop_limit, "gdop {}", solution.dop.gdop);
            assert!(outcome.reason.is_none());
        }
        Status::NoSignal | Status::Rejected => {
            assert!(outcome.reason.is_some() && outcome.reason_code.is_some(), "{outcome:?}");
        }
    }
    let line = FixRecord::new(outcome, Some("fuzz.wav".into()), config.sound_speed_m_s, 0).to_json_line();
    assert!(line.starts_with("{\"class\":\"FIX\""), "{line}");
}
