//! The `[commands]` section on its own: when and how loud a command chirp must be, and each
//! band's own sizes. Everything a command chirp must agree with elsewhere (the speakers, the
//! sequence, the sample rate, the localization chirp's band, the capture window) is checked in
//! `super::Config::check_commands`.

use super::check::{non_negative, positive, Invalid};
use crate::core::burst::frame::MAX_ROBOT_ID;
use crate::core::setup::{BurstSettings, CommandChirpSpec, CommandSettings};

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
    validate_burst(&commands.burst)
}

/// The narrowest burst band (Hz): eight sub-bands of 200 Hz, a time-bandwidth product of 4 each.
pub(super) const MIN_BURST_BAND_HZ: f64 = 1600.0;

fn validate_burst(burst: &BurstSettings) -> Result<(), Invalid> {
    if burst.robot_id > MAX_ROBOT_ID {
        return Err(Invalid::new(
            "commands.burst.robot_id",
            format!(
                "{} is not a robot id: 0-{MAX_ROBOT_ID} (63 is the address of every robot)",
                burst.robot_id
            ),
        ));
    }
    non_negative("commands.burst.at_s", burst.at_s)?;
    positive("commands.burst.start_hz", burst.start_hz)?;
    let width = burst.end_hz - burst.start_hz;
    if width.is_nan() || width < MIN_BURST_BAND_HZ {
        return Err(Invalid::new(
            "commands.burst.end_hz",
            format!(
                "{} must lie at least {MIN_BURST_BAND_HZ} Hz above commands.burst.start_hz {}",
                burst.end_hz, burst.start_hz
            ),
        ));
    }
    if !burst.threshold_db.is_finite() || burst.threshold_db < 3.0 {
        return Err(Invalid::new(
            "commands.burst.threshold_db",
            format!("{} must be at least 3 dB", burst.threshold_db),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::{Config, DEFAULT_TOML};
    use crate::core::setup::{BurstSettings, CommandScheme};

    #[test]
    fn commands_section_parses_and_is_validated() {
        let c = Config::default();
        assert_eq!(c.commands.at_s, 1.2);
        assert_eq!(c.commands.forward.start_hz, 1500.0);
        let e = refused(edited(|t| t.replace("margin_db = 6.0", "margin_db = -1.0")));
        assert!(e.contains("commands.margin_db"), "{e}");
    }

    #[test]
    fn burst_settings_parse_default_and_are_validated() {
        let c = Config::default();
        assert_eq!(c.commands.scheme, CommandScheme::Both);
        assert_eq!((c.commands.burst.robot_id, c.commands.burst.at_s), (0, 1.3));
        // A file from before bursts: the single chirps alone, the default burst.
        let t = DEFAULT_TOML.replace("scheme = \"both\"\n", "");
        let (at, end) = (
            t.find("\n[commands.burst]\n").unwrap(),
            t.find("\n# The depth").unwrap(),
        );
        let old = Config::from_toml_str(&format!("{}{}", &t[..at], &t[end..]), "old.toml").unwrap();
        assert_eq!(old.commands.scheme, CommandScheme::Chirps);
        assert_eq!(old.commands.burst, BurstSettings::default());
        for (from, to, key) in [
            ("robot_id = 0", "robot_id = 63", "commands.burst.robot_id"),
            ("scheme = \"both\"", "scheme = \"morse\"", "scheme"),
            (
                "start_hz = 8700.0\nend_hz = 11700.0",
                "start_hz = 8700.0\nend_hz = 9200.0",
                "commands.burst.end_hz",
            ),
            (
                "threshold_db = 8.0",
                "threshold_db = 1.0",
                "commands.burst.threshold_db",
            ),
        ] {
            let e = refused(edited(|t| t.replace(from, to)));
            assert!(e.contains(key), "{from}: {e}");
        }
    }
}
