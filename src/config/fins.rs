//! The `[fins]` section: BCM pins, timing and fail-safe limits. The watchdog's relation to the
//! schedule's period is a cross-section check in `super`. [`FinsConfig::from_config_text`] reads
//! this section alone, for `fishloc fins-off`.

use serde::{Deserialize, Serialize};

use super::check::{positive, Invalid};
use super::ConfigError;

/// Highest BCM GPIO number on the Raspberry Pi header.
const MAX_BCM_PIN: u8 = 27;
/// Highest fin oscillation frequency: the pattern is produced by software ticks.
const MAX_FIN_FREQUENCY_HZ: f64 = 50.0;

/// Where `fishloc run` sends fin levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FinOutputKind {
    /// The MOSFET pins on the GPIO (the robot).
    #[default]
    Gpio,
    /// Recorded in memory only (the levels show in each results line).
    Simulated,
    /// Every pin change written to the log, with the daemon clock's time.
    Logged,
}

impl FinOutputKind {
    /// Each kind with its name in the config and on the command line.
    pub const NAMES: [(&'static str, FinOutputKind); 3] = [
        ("gpio", FinOutputKind::Gpio),
        ("simulated", FinOutputKind::Simulated),
        ("logged", FinOutputKind::Logged),
    ];
}

impl std::str::FromStr for FinOutputKind {
    type Err = String;

    fn from_str(s: &str) -> Result<FinOutputKind, String> {
        FinOutputKind::NAMES
            .iter()
            .find(|(name, _)| *name == s)
            .map(|&(_, kind)| kind)
            .ok_or_else(|| format!("unknown fin output `{s}`: expected gpio, simulated or logged"))
    }
}

/// Fin actuation: BCM pins, timing and fail-safe limits.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FinsConfig {
    /// Optional (GPIO when absent), unlike every other key: `fishloc fins-off` must go on
    /// reading the `[fins]` of a config written before this key existed.
    #[serde(default)]
    pub output: FinOutputKind,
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

impl FinsConfig {
    /// The `[fins]` table of a whole config file's text, checked alone: `fishloc fins-off` must
    /// drive the pins off after an edit broke another section, so nothing else is parsed or
    /// validated. Text that is not TOML at all (a syntax error anywhere) falls back to the lines
    /// of its `[fins]` and `[fins.*]` tables, with a warning; when those do not give a valid
    /// section either, the error names the file and the problem.
    pub fn from_config_text(text: &str, label: &str) -> Result<FinsConfig, ConfigError> {
        let parse_error = |message: String| ConfigError::Parse {
            path: label.to_string(),
            message: message.trim_end().to_string(),
        };
        let table = match text.parse::<toml::Table>() {
            Ok(table) => table,
            Err(whole) => {
                let table = fins_tables_text(text).parse::<toml::Table>().map_err(|alone| {
                    parse_error(format!(
                        "{whole}\n(its [fins] tables alone do not parse either: {alone})"
                    ))
                })?;
                log::warn!("config {label} is not valid TOML; read its [fins] tables alone: {whole}");
                table
            }
        };
        let fins = table.get("fins").ok_or_else(|| parse_error("no [fins] table".into()))?;
        let fins: FinsConfig = fins
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| parse_error(format!("[fins]: {}", e.message())))?;
        validate(&fins).map_err(|Invalid { key, problem }| ConfigError::Invalid {
            path: label.to_string(),
            key,
            problem,
        })?;
        Ok(fins)
    }
}

/// The lines of `text`'s `[fins]` and `[fins.<fin>]` tables: from each such header up to the
/// next header of another table.
fn fins_tables_text(text: &str) -> String {
    let mut in_fins = false;
    let mut kept = String::new();
    for line in text.lines() {
        let trimmed = line.trim_start();
        if let Some(header) = trimmed.strip_prefix('[') {
            let name = header.split(']').next().unwrap_or("").trim();
            in_fins = name == "fins" || name.starts_with("fins.");
        }
        if in_fins {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    kept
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
    use super::super::{Config, DEFAULT_TOML};
    use super::FinsConfig;

    #[test]
    fn fins_section_parses() {
        let c = Config::default();
        assert_eq!([c.fins.tail_pin, c.fins.left_pin, c.fins.right_pin], [17, 27, 22]);
        assert_eq!(c.fins.tail.frequency_hz, 2.0);
    }

    #[test]
    fn the_fin_output_is_gpio_unless_set() {
        use super::FinOutputKind;
        assert_eq!(Config::default().fins.output, FinOutputKind::Gpio);
        let without = DEFAULT_TOML.replace("output = \"gpio\"\n", "");
        assert_ne!(without, DEFAULT_TOML);
        let fins = FinsConfig::from_config_text(&without, "old.toml").unwrap();
        assert_eq!(fins.output, FinOutputKind::Gpio);
        for (name, kind) in FinOutputKind::NAMES {
            let text = DEFAULT_TOML.replace("output = \"gpio\"", &format!("output = \"{name}\""));
            assert_eq!(Config::from_toml_str(&text, "t").unwrap().fins.output, kind);
            assert_eq!(name.parse::<FinOutputKind>(), Ok(kind));
        }
        let e = refused(edited(|t| t.replace("output = \"gpio\"", "output = \"pwm\"")));
        assert!(e.contains("pwm"), "{e}");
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

    /// The pins `fins-off` would drive, from `text` with only `[fins]` read.
    fn fins_alone(text: &str) -> Result<[u8; 3], String> {
        FinsConfig::from_config_text(text, "edited.toml")
            .map(|f| [f.tail_pin, f.left_pin, f.right_pin])
            .map_err(|e| e.to_string())
    }

    #[test]
    fn the_fins_section_is_read_alone_when_another_section_is_invalid() {
        let moved = DEFAULT_TOML.replace("tail_pin = 17", "tail_pin = 5");
        assert_eq!(fins_alone(&moved), Ok([5, 27, 22]));
        // An invalid value, a missing key and an unknown section elsewhere: not read.
        let invalid = moved
            .replace("sound_speed_m_s = 1480.0", "sound_speed_m_s = nan")
            .replace("gdop_limit = 20.0", "")
            .replace("[fins]", "[nonsense]\nx = 1\n\n[fins]");
        assert!(Config::from_toml_str(&invalid, "edited.toml").is_err());
        assert_eq!(fins_alone(&invalid), Ok([5, 27, 22]));
        // A TOML syntax error in another section: the [fins] tables' lines alone still parse.
        let broken = moved.replace("sound_speed_m_s = 1480.0", "sound_speed_m_s = = 1480");
        assert!(broken.parse::<toml::Table>().is_err());
        assert_eq!(fins_alone(&broken), Ok([5, 27, 22]));
    }

    #[test]
    fn an_unusable_fins_section_is_refused_by_name() {
        let e = fins_alone(&DEFAULT_TOML.replace("right_pin = 22", "right_pin = 17")).unwrap_err();
        assert!(e.starts_with("config edited.toml: key `fins.right_pin`"), "{e}");
        let e = fins_alone(&DEFAULT_TOML.replace("active_high = true\n", "")).unwrap_err();
        assert!(e.contains("[fins]") && e.contains("active_high"), "{e}");
        let e = fins_alone(&DEFAULT_TOML.replace("[fins]", "[finz]")).unwrap_err();
        assert!(e.contains("[fins]: missing field `tail_pin`"), "{e}");
        let e = fins_alone("sound_speed_m_s = 1480.0\n").unwrap_err();
        assert!(e.contains("no [fins] table"), "{e}");
        // A syntax error inside [fins] itself: the whole file's error, and that of [fins] alone.
        let e = fins_alone(&DEFAULT_TOML.replace("tail_pin = 17", "tail_pin = 1 7")).unwrap_err();
        assert!(e.contains("do not parse either"), "{e}");
    }
}
