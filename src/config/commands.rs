//! The `[commands]` section on its own: when and how loud a command chirp must be, and each
//! band's own sizes. Everything a command chirp must agree with elsewhere (the speakers, the
//! sequence, the sample rate, the localization chirp's band, the capture window) is checked in
//! `super::Config::check_commands`.

use super::check::{non_negative, positive, Invalid};
use crate::core::setup::{CommandChirpSpec, CommandSettings};

/// The command bands with the names their keys use, in the order they are checked.
pub(super) fn bands(commands: &CommandSettings) -> [(&'static str, CommandChirpSpec); 3] {
    [
        ("forward", commands.forward),
        ("left", commands.left),
        ("right", commands.right),
    ]
}

pub(super) fn validate(commands: &CommandSettings) -> Result<(), Invalid> {
    non_negative("commands.at_s", commands.at_s)?;
    if !commands.threshold_db.is_finite() || commands.threshold_db < 3.0 {
        return Err(Invalid::new(
            "commands.threshold_db",
            format!("{} must be at least 3 dB", commands.threshold_db),
        ));
    }
    non_negative("commands.margin_db", commands.margin_db)?;
    for (name, chirp) in bands(commands) {
        positive(&format!("commands.{name}.start_hz"), chirp.start_hz)?;
        positive(&format!("commands.{name}.duration_s"), chirp.duration_s)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::Config;

    #[test]
    fn commands_section_parses_and_is_validated() {
        let c = Config::default();
        assert_eq!(c.commands.at_s, 1.2);
        assert_eq!(c.commands.forward.start_hz, 1500.0);
        let e = refused(edited(|t| t.replace("margin_db = 6.0", "margin_db = -1.0")));
        assert!(e.contains("commands.margin_db"), "{e}");
    }
}
