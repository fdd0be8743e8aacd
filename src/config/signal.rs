//! The signal: the water's sound speed, the sample rate, the localization chirp and the
//! sequence the speakers play it in. The chirp's fit to the sample rate is a cross-section check
//! (`super::Config::check_chirp_against_sample_rate`).

use super::check::{non_negative, positive, Invalid};
use crate::core::setup::{ChirpSpec, SequenceTiming};

pub(super) fn validate_medium(sound_speed_m_s: f64, sample_rate_hz: u32) -> Result<(), Invalid> {
    positive("sound_speed_m_s", sound_speed_m_s)?;
    if sample_rate_hz == 0 {
        return Err(Invalid::new("sample_rate_hz", "must be positive"));
    }
    Ok(())
}

pub(super) fn validate_chirp(chirp: &ChirpSpec) -> Result<(), Invalid> {
    positive("chirp.start_hz", chirp.start_hz)?;
    positive("chirp.end_hz", chirp.end_hz)?;
    positive("chirp.duration_s", chirp.duration_s)?;
    if chirp.end_hz <= chirp.start_hz {
        return Err(Invalid::new(
            "chirp.end_hz",
            format!("{} must be above chirp.start_hz {}", chirp.end_hz, chirp.start_hz),
        ));
    }
    Ok(())
}

pub(super) fn validate_sequence(sequence: &SequenceTiming) -> Result<(), Invalid> {
    non_negative("sequence.first_chirp_s", sequence.first_chirp_s)?;
    positive("sequence.stagger_s", sequence.stagger_s)
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};

    #[test]
    fn non_positive_rate_is_refused() {
        let e = refused(edited(|t| t.replace("sample_rate_hz = 48000", "sample_rate_hz = 0")));
        assert!(e.contains("sample_rate_hz"), "{e}");
        let e = refused(edited(|t| {
            t.replace("sound_speed_m_s = 1480.0", "sound_speed_m_s = -1480.0")
        }));
        assert!(e.contains("sound_speed_m_s"), "{e}");
    }

    #[test]
    fn nan_is_refused() {
        let e = refused(edited(|t| {
            t.replace("sound_speed_m_s = 1480.0", "sound_speed_m_s = nan")
        }));
        assert!(e.contains("sound_speed_m_s") && e.contains("NaN"), "{e}");
    }
}
