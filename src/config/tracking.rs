//! The `[tracking]` section: the tracking filter's process noises, gate and restart rule
//! (docs/TRACKING.md derives the defaults). [`TrackingConfig::settings`] turns it, with the
//! speakers and the sound speed, into the core's [`TrackingSettings`].

use serde::{Deserialize, Serialize};

use super::check::{non_negative, positive, Invalid};
use crate::core::setup::Setup;
use crate::core::tracking::{ClockNoise, MotionNoise, TrackingSettings};

/// Most withheld cycles in a row before a restart: beyond it a clock step is never followed.
const MAX_REINIT_AFTER: usize = 100;
/// The filter's white-acceleration spectral densities may not exceed this (m²/s³): 10 m/s of
/// velocity change in 10 s, far beyond any fish.
const MAX_ACCELERATION_PSD: f64 = 10.0;

/// The tracking filter's settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingConfig {
    /// White-acceleration spectral densities (m²/s³) of the nearly-constant-velocity fish.
    pub horizontal_acceleration_psd: f64,
    pub vertical_acceleration_psd: f64,
    /// The two crystals' summed white frequency noise h0 (s) and random-walk frequency noise
    /// h_-2 (1/s).
    pub clock_white_frequency_h0: f64,
    pub clock_random_walk_frequency_h_minus2: f64,
    /// 1-sigma error of a capture's first sample on the receiver clock (s), white per cycle.
    pub capture_jitter_s: f64,
    /// Probability that a cycle of correct observations passes the gate.
    pub gate_probability: f64,
    /// Withheld cycles in a row after which the next single fix restarts the track.
    pub reinit_after: usize,
    /// 1-sigma of each velocity component when a track starts (m/s): the fish's top speed, which
    /// also grows the daemon's previous fix's reach (`robot::previous_fix`).
    pub initial_speed_sigma_m_s: f64,
    /// 1-sigma of the clock drift when nothing is known of it (ppm).
    pub initial_drift_sigma_ppm: f64,
}

impl TrackingConfig {
    /// The core's settings for `setup`'s speakers and sound speed.
    pub fn settings(&self, setup: &Setup) -> TrackingSettings {
        TrackingSettings {
            motion: MotionNoise {
                horizontal_acceleration_psd: self.horizontal_acceleration_psd,
                vertical_acceleration_psd: self.vertical_acceleration_psd,
            },
            clock: ClockNoise {
                white_frequency_h0: self.clock_white_frequency_h0,
                random_walk_frequency_h_minus2: self.clock_random_walk_frequency_h_minus2,
                capture_jitter_s: self.capture_jitter_s,
            },
            gate_probability: self.gate_probability,
            reinit_after: self.reinit_after,
            initial_speed_sigma_m_s: self.initial_speed_sigma_m_s,
            initial_drift_sigma_ppm: self.initial_drift_sigma_ppm,
            ..TrackingSettings::new(setup)
        }
    }
}

fn at_most(key: &str, v: f64, limit: f64) -> Result<(), Invalid> {
    non_negative(key, v)?;
    if v > limit {
        return Err(Invalid::new(key, format!("{v} is above {limit}")));
    }
    Ok(())
}

pub(super) fn validate(tracking: &TrackingConfig) -> Result<(), Invalid> {
    at_most(
        "tracking.horizontal_acceleration_psd",
        tracking.horizontal_acceleration_psd,
        MAX_ACCELERATION_PSD,
    )?;
    at_most(
        "tracking.vertical_acceleration_psd",
        tracking.vertical_acceleration_psd,
        MAX_ACCELERATION_PSD,
    )?;
    // A crystal far noisier than 1e-12 / 1e-12 is no clock at all.
    at_most(
        "tracking.clock_white_frequency_h0",
        tracking.clock_white_frequency_h0,
        1e-12,
    )?;
    at_most(
        "tracking.clock_random_walk_frequency_h_minus2",
        tracking.clock_random_walk_frequency_h_minus2,
        1e-12,
    )?;
    positive("tracking.capture_jitter_s", tracking.capture_jitter_s)?;
    if tracking.capture_jitter_s > 1.0 {
        return Err(Invalid::new(
            "tracking.capture_jitter_s",
            format!("{} s is above 1 s", tracking.capture_jitter_s),
        ));
    }
    let p = tracking.gate_probability;
    if !(p > 0.5 && p < 1.0) {
        return Err(Invalid::new(
            "tracking.gate_probability",
            format!("{p} must lie strictly between 0.5 and 1"),
        ));
    }
    if !(1..=MAX_REINIT_AFTER).contains(&tracking.reinit_after) {
        return Err(Invalid::new(
            "tracking.reinit_after",
            format!(
                "{} must be between 1 and {MAX_REINIT_AFTER} cycles",
                tracking.reinit_after
            ),
        ));
    }
    positive("tracking.initial_speed_sigma_m_s", tracking.initial_speed_sigma_m_s)?;
    positive("tracking.initial_drift_sigma_ppm", tracking.initial_drift_sigma_ppm)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::Config;
    use crate::core::tracking::TrackingSettings;

    #[test]
    fn the_template_holds_the_derived_settings() {
        let config = Config::default();
        let setup = config.setup();
        let mut derived = TrackingSettings::new(&setup);
        // The template writes the quantisation jitter to six digits.
        let from_file = config.tracking.settings(&setup);
        assert!((from_file.clock.capture_jitter_s - derived.clock.capture_jitter_s).abs() < 1e-9);
        derived.clock.capture_jitter_s = from_file.clock.capture_jitter_s;
        assert_eq!(from_file, derived);
    }

    #[test]
    fn tracking_keys_are_validated_by_name() {
        for (from, to, says) in [
            (
                "horizontal_acceleration_psd = 0.01",
                "horizontal_acceleration_psd = -1.0",
                ">= 0",
            ),
            (
                "vertical_acceleration_psd = 0.001",
                "vertical_acceleration_psd = 50.0",
                "above 10",
            ),
            (
                "clock_random_walk_frequency_h_minus2 = 4e-18",
                "clock_random_walk_frequency_h_minus2 = nan",
                ">= 0",
            ),
            ("capture_jitter_s = 6.014e-6", "capture_jitter_s = 0.0", "positive"),
            (
                "gate_probability = 0.999",
                "gate_probability = 1.0",
                "strictly between 0.5 and 1",
            ),
            ("reinit_after = 2", "reinit_after = 0", "between 1 and 100"),
            (
                "initial_drift_sigma_ppm = 200.0",
                "initial_drift_sigma_ppm = 0.0",
                "positive",
            ),
        ] {
            let key = to.split(' ').next().unwrap();
            let e = refused(edited(|t| t.replace(from, to)));
            assert!(e.contains(&format!("tracking.{key}`")) && e.contains(says), "{to}: {e}");
        }
    }
}
