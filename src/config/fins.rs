//! The `[fins]` section: BCM pins, timing and fail-safe limits. The watchdog's relation to the
//! schedule's period is a cross-section check in `super`.

use serde::{Deserialize, Serialize};

use super::check::{positive, Invalid};

/// Highest BCM GPIO number on the Raspberry Pi header.
const MAX_BCM_PIN: u8 = 27;
/// Highest fin oscillation frequency: the pattern is produced by software ticks.
const MAX_FIN_FREQUENCY_HZ: f64 = 50.0;

/// Fin actuation: BCM pins, timing and fail-safe limits.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FinsConfig {
    pub tail_pin: u8,
    pub left_pin: u8,
    pub right_pin: u8,
    /// Whether a fin is on when its pin is high.
    pub active_high: bool,
    pub command_duration_s: f64,
    pub timeout_s: f64,
    pub watchdog_s: f64,
    pub tail: FinPatternConfig,
    pub left: FinPatternConfig,
    pub right: FinPatternConfig,
}

/// One fin's oscillation while it is active: on for `duty` of each `1 / frequency_hz` period.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FinPatternConfig {
    pub frequency_hz: f64,
    pub duty: f64,
}

pub(super) fn validate(fins: &FinsConfig) -> Result<(), Invalid> {
    for (key, pin) in [
        ("fins.tail_pin", fins.tail_pin),
        ("fins.left_pin", fins.left_pin),
        ("fins.right_pin", fins.right_pin),
    ] {
        if pin > MAX_BCM_PIN {
            return Err(Invalid::new(
                key,
                format!("BCM pin {pin} is not on the header (0..={MAX_BCM_PIN})"),
            ));
        }
    }
    if fins.left_pin == fins.tail_pin {
        return Err(Invalid::new(
            "fins.left_pin",
            format!("{} is also fins.tail_pin", fins.left_pin),
        ));
    }
    if fins.right_pin == fins.tail_pin || fins.right_pin == fins.left_pin {
        return Err(Invalid::new(
            "fins.right_pin",
            format!("{} is also used by another fin", fins.right_pin),
        ));
    }
    positive("fins.command_duration_s", fins.command_duration_s)?;
    positive("fins.timeout_s", fins.timeout_s)?;
    positive("fins.watchdog_s", fins.watchdog_s)?;
    for (name, pattern) in [("tail", fins.tail), ("left", fins.left), ("right", fins.right)] {
        let hz = pattern.frequency_hz;
        if !(hz.is_finite() && hz > 0.0 && hz <= MAX_FIN_FREQUENCY_HZ) {
            return Err(Invalid::new(
                format!("fins.{name}.frequency_hz"),
                format!("{hz} must be in (0, {MAX_FIN_FREQUENCY_HZ}]"),
            ));
        }
        let duty = pattern.duty;
        if !(duty > 0.0 && duty <= 1.0) {
            return Err(Invalid::new(
                format!("fins.{name}.duty"),
                format!("{duty} must be in (0, 1]"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::Config;

    #[test]
    fn fins_section_parses() {
        let c = Config::default();
        assert_eq!([c.fins.tail_pin, c.fins.left_pin, c.fins.right_pin], [17, 27, 22]);
        assert_eq!(c.fins.tail.frequency_hz, 2.0);
    }

    #[test]
    fn fin_keys_are_validated_by_name() {
        let e = refused(edited(|t| t.replace("right_pin = 22", "right_pin = 17")));
        assert!(e.contains("fins.right_pin"), "{e}");
        let e = refused(edited(|t| t.replace("tail_pin = 17", "tail_pin = 40")));
        assert!(e.contains("fins.tail_pin"), "{e}");
        let e = refused(edited(|t| t.replacen("duty = 0.5", "duty = 1.5", 1)));
        assert!(e.contains("fins.tail.duty"), "{e}");
        let e = refused(edited(|t| t.replace("[fins.left]", "[fins.lefft]")));
        assert!(e.contains("lefft"), "{e}");
    }
}
