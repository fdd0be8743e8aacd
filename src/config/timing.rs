//! When the daemon works: the transmitter's schedule (`[schedule]`) and the search for the
//! transmission when the clock is wrong (`[acquisition]`). The receiver clock is the tracking
//! filter's (`crate::robot::track`); `[tracking]` configures it; a `[drift]` section, its predecessor's, is refused by name. The period's room for the capture window, and the
//! search window's size, are cross-section checks in `super`.

use serde::{Deserialize, Serialize};

use super::check::{non_negative, positive, Invalid};

/// Most cycles without a fix before the daemon searches (a day of 10 s periods).
const MAX_LOST_AFTER_CYCLES: u32 = 8640;

/// When the transmitter plays: every `period_s`, `offset_s` into each period, periods aligned
/// to the Unix epoch (NTP wall clock, UTC).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleConfig {
    pub period_s: f64,
    pub offset_s: f64,
}

/// When the daemon gives up on its windows and searches a whole period for the transmission.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcquisitionConfig {
    /// Consecutive normal windows without an accepted fix after which the daemon searches.
    pub lost_after_cycles: u32,
}

pub(super) fn validate_schedule(schedule: &ScheduleConfig) -> Result<(), Invalid> {
    positive("schedule.period_s", schedule.period_s)?;
    non_negative("schedule.offset_s", schedule.offset_s)?;
    if schedule.offset_s >= schedule.period_s {
        return Err(Invalid::new(
            "schedule.offset_s",
            format!(
                "{} must be below schedule.period_s {}",
                schedule.offset_s, schedule.period_s
            ),
        ));
    }
    Ok(())
}

/// A `[drift]` section (schema before the tracking filter): refused, so that its tuned limits are
/// not silently ignored.
pub(super) fn refuse_drift(drift: Option<&toml::Value>) -> Result<(), Invalid> {
    match drift {
        None => Ok(()),
        Some(_) => Err(Invalid::new(
            "drift",
            "the [drift] section is gone: the receiver clock is now kept by the tracking filter, \
             configured in [tracking] (docs/TRACKING.md); delete the section",
        )),
    }
}

pub(super) fn validate_acquisition(acquisition: &AcquisitionConfig) -> Result<(), Invalid> {
    if !(1..=MAX_LOST_AFTER_CYCLES).contains(&acquisition.lost_after_cycles) {
        return Err(Invalid::new(
            "acquisition.lost_after_cycles",
            format!(
                "{} must be between 1 and {MAX_LOST_AFTER_CYCLES} cycles",
                acquisition.lost_after_cycles
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::{Config, DEFAULT_TOML};

    #[test]
    fn the_schedule_parses_and_is_validated_by_name() {
        assert_eq!(Config::default().schedule.period_s, 10.0);
        let e = refused(edited(|t| t.replace("offset_s = 0.0", "offset_s = 10.0")));
        assert!(e.contains("schedule.offset_s"), "{e}");
    }

    #[test]
    fn an_old_drift_section_is_refused_naming_its_replacement() {
        let old = "[drift]\nwindow = 30\nmax_jump_s = 0.002\nmax_drift_ppm = 1000.0\nreinit_after = 3\n";
        let e = refused(edited(|t| {
            t.replace("[acquisition]\n", &format!("{old}\n[acquisition]\n"))
        }));
        assert!(e.contains("key `drift`") && e.contains("tracking filter"), "{e}");
    }

    #[test]
    fn a_config_from_before_tracking_and_acquisition_takes_their_shipped_defaults() {
        // config/fishloc.toml without its [tracking] and [acquisition] sections (each ends where
        // the next section's comments begin).
        let without = |t: &str| {
            let cut = |t: &str, from: &str, to: &str| {
                let (a, b) = (t.find(from).unwrap(), t.find(to).unwrap());
                format!("{}{}", &t[..a], &t[b..])
            };
            let t = cut(t, "[tracking]\n", "[acquisition]\n");
            cut(&t, "[acquisition]\n", "[fins]\n")
        };
        assert!(!without(DEFAULT_TOML).contains("[tracking]"));
        assert!(!without(DEFAULT_TOML).contains("[acquisition]"));
        let older = edited(without).unwrap();
        let shipped = Config::default();
        assert_eq!(
            older.acquisition.lost_after_cycles,
            shipped.acquisition.lost_after_cycles
        );
        assert_eq!(older.tracking.reinit_after, shipped.tracking.reinit_after);
        assert_eq!(older.tracking.gate_probability, shipped.tracking.gate_probability);
        // An older config's [drift] is then what it is told about, not a missing [tracking].
        let e = refused(edited(|t| {
            without(t).replace("[fins]\n", "[drift]\nwindow = 30\n\n[fins]\n")
        }));
        assert!(e.contains("key `drift`") && e.contains("delete the section"), "{e}");
    }

    #[test]
    fn acquisition_parses_and_is_validated() {
        assert_eq!(Config::default().acquisition.lost_after_cycles, 3);
        let e = refused(edited(|t| t.replace("lost_after_cycles = 3", "lost_after_cycles = 0")));
        assert!(e.contains("acquisition.lost_after_cycles"), "{e}");
        // The search window (a period plus a normal window) must fit the buffers.
        let e = refused(edited(|t| {
            t.replace("period_s = 10.0", "period_s = 90.0")
                .replace("watchdog_s = 30.0", "watchdog_s = 95.0")
        }));
        assert!(e.contains("schedule.period_s") && e.contains("search window"), "{e}");
    }
}
