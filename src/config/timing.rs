//! When the daemon works and how it keeps time: the transmitter's schedule (`[schedule]`), the
//! tracking of the receiver clock's drift (`[drift]`) and the search for the transmission when
//! the clock is wrong (`[acquisition]`). The period's room for the capture window, and the
//! search window's size, are cross-section checks in `super`.

use serde::{Deserialize, Serialize};

use super::check::{non_negative, positive, Invalid};

/// Largest drift-fit window, so the ring stays small on the Pi Zero.
const MAX_DRIFT_WINDOW: usize = 10_000;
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

/// Tracking of the receiver clock's offset and drift from accepted fixes.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriftConfig {
    /// Accepted fixes in the fit.
    pub window: usize,
    pub max_jump_s: f64,
    pub max_drift_ppm: f64,
    /// Consecutive mutually consistent jumps that count as a real clock step.
    pub reinit_after: usize,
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

pub(super) fn validate_drift(drift: &DriftConfig) -> Result<(), Invalid> {
    if !(2..=MAX_DRIFT_WINDOW).contains(&drift.window) {
        return Err(Invalid::new(
            "drift.window",
            format!("{} must be between 2 and {MAX_DRIFT_WINDOW} fixes", drift.window),
        ));
    }
    positive("drift.max_jump_s", drift.max_jump_s)?;
    positive("drift.max_drift_ppm", drift.max_drift_ppm)?;
    if !(2..=drift.window).contains(&drift.reinit_after) {
        return Err(Invalid::new(
            "drift.reinit_after",
            format!(
                "{} must be between 2 and drift.window ({})",
                drift.reinit_after, drift.window
            ),
        ));
    }
    Ok(())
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
    use super::super::Config;

    #[test]
    fn schedule_and_drift_parse() {
        let c = Config::default();
        assert_eq!(c.schedule.period_s, 10.0);
        assert_eq!(c.drift.max_drift_ppm, 1000.0);
    }

    #[test]
    fn schedule_and_drift_keys_are_validated_by_name() {
        let e = refused(edited(|t| t.replace("offset_s = 0.0", "offset_s = 10.0")));
        assert!(e.contains("schedule.offset_s"), "{e}");
        let e = refused(edited(|t| t.replace("reinit_after = 3", "reinit_after = 1")));
        assert!(e.contains("drift.reinit_after"), "{e}");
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
