//! Pseudoranges: arrivals → one range measurement per heard speaker.
//!
//! Input: [`Arrivals`] (fractional sample of each direct-path arrival), the protocol timing
//! and the receiver's sample-clock error (hinted, with its 1-sigma). Output: [`Measurement`]s for
//! the solver, P_i = c·(s_i/Fs' − first_chirp − i·stagger), Fs' = Fs·(1 + ppm): the range from
//! speaker i plus the common clock bias c·(transmission start on the recording's time axis). Each
//! one's sigma combines the speaker's configured sigma with the Cramér–Rao bound of its timing
//! (the refit's, with every path it fitted, when it was refit). A hinted error that is not exact makes the remaining ratio error a fifth unknown of the
//! solver ([`SampleClockModel`]): it stretches P_i by c·(emission time)·ppm, 9 cm per 100 ppm
//! over the 0.6 s from the first to the fourth chirp.

use crate::core::arrivals::{Arrival, Arrivals, LocateHints, SpeakerArrival, Timing};
use crate::core::setup::Setup;
use crate::core::solution::{Measurement, SampleClockModel};

/// When speaker `index` (play order) emits, seconds after the transmission start.
pub fn emission_s(setup: &Setup, index: usize) -> f64 {
    setup.sequence.first_chirp_s + index as f64 * setup.sequence.stagger_s
}

/// Pseudorange (m) of an arrival at `sample` from speaker `index` in play order.
pub fn pseudorange_m(setup: &Setup, hints: &LocateHints, index: usize, sample: f64) -> f64 {
    let fs = setup.fs() * (1.0 + hints.sample_clock_ppm * 1e-6);
    setup.sound_speed_m_s * (sample / fs - emission_s(setup, index))
}

/// The solver's sample-clock model for `setup`'s speakers, exact at 0 ppm until
/// [`apply_hints`] sets it.
pub fn sample_clock_model(setup: &Setup) -> SampleClockModel {
    let mut model = SampleClockModel {
        emission_m: vec![0.0; setup.speakers.len()],
        assumed_ppm: 0.0,
        prior_sigma_ppm: 0.0,
    };
    set_emission_m(&mut model, setup);
    model
}

/// Sets `model`'s emission terms at `setup`'s sound speed, in place (its speakers' count).
pub fn set_emission_m(model: &mut SampleClockModel, setup: &Setup) {
    for (i, e) in model.emission_m.iter_mut().enumerate() {
        *e = setup.sound_speed_m_s * emission_s(setup, i);
    }
}

/// Centres `model`'s prior on the hinted error the pseudoranges are computed with.
pub fn apply_hints(model: &mut SampleClockModel, hints: &LocateHints) {
    model.assumed_ppm = hints.sample_clock_ppm;
    model.prior_sigma_ppm = hints.sample_clock_sigma_ppm;
}

/// 1-sigma range error (m) of an envelope delay estimate at post-correlation SNR `snr_db`:
/// c / (2π·β·√SNR), β the rms bandwidth of a flat band (B/√12).
pub fn crlb_sigma_m(setup: &Setup, snr_db: f64) -> f64 {
    let beta = (setup.chirp.end_hz - setup.chirp.start_hz) / 12f64.sqrt();
    let snr = 10f64.powf(snr_db / 10.0);
    setup.sound_speed_m_s / (2.0 * std::f64::consts::PI * beta * snr.sqrt())
}

/// 1-sigma (m) added to an arrival whose refit failed ([`Timing::RefitFailed`]): the rms error
/// of such arrivals on the simulator with every rig effect, tuning seed set, 0.53-0.56 m at 40,
/// 20 and 10 dB (236 of 8,640 arrivals; `fishloc eval --effects all --seed-set tuning --seeds 40
/// --list`, its "arrival errors" lines). Mostly late (mean +0.45 m): a reflection taken for the
/// direct path, 8 to 25 samples behind it. Refitted arrivals there are off by 0.10 m rms, most of
/// it a common +0.10 m (the rig's group delays) that the clock bias absorbs.
pub const REFIT_FAILED_SIGMA_M: f64 = 0.5;

/// The 1-sigma (m) of an arrival's pseudorange: the speaker's configured sigma (the floor for
/// what the model leaves out) and the Cramér–Rao bound of its timing: a kept refit's, with every
/// path it fitted (a reflection overlapping the direct path widens it), else a lone path's at
/// its SNR; when its refit failed, also [`REFIT_FAILED_SIGMA_M`].
pub fn sigma_m(setup: &Setup, index: usize, arrival: &Arrival) -> f64 {
    let timing = match arrival.refit_sigma_samples {
        Some(samples) => samples * setup.sound_speed_m_s / setup.fs(),
        None => crlb_sigma_m(setup, arrival.snr_db),
    };
    let measured = setup.speakers[index].sigma_m.hypot(timing);
    match arrival.timing {
        Timing::RefitFailed => measured.hypot(REFIT_FAILED_SIGMA_M),
        Timing::FirstEstimate | Timing::Refined => measured,
    }
}

/// Measurements for every heard speaker, in play order, into `out` (cleared first).
pub fn measurements(setup: &Setup, hints: &LocateHints, arrivals: &Arrivals, out: &mut Vec<Measurement>) {
    out.clear();
    for (i, a) in arrivals.speakers.iter().enumerate() {
        if let SpeakerArrival::Heard(a) = a {
            out.push(Measurement {
                speaker: i,
                pseudorange_m: pseudorange_m(setup, hints, i, a.sample),
                sigma_m: sigma_m(setup, i, a),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stagger_and_first_chirp_are_removed() {
        let c = crate::config::Config::default().setup();
        let hints = LocateHints::from_setup(&c);
        // Speaker 2's chirp at 0.5 + 0.2 + 0.4 s plus 1 m of flight.
        let sample = (1.1 + 1.0 / 1480.0) * 48000.0;
        let p = pseudorange_m(&c, &hints, 2, sample);
        assert!((p - (0.5 * 1480.0 + 1.0)).abs() < 1e-9, "{p}");
    }

    #[test]
    fn crlb_shrinks_with_snr() {
        let c = crate::config::Config::default().setup();
        let (lo, hi) = (crlb_sigma_m(&c, 20.0), crlb_sigma_m(&c, 40.0));
        assert!((lo / hi - 10.0).abs() < 1e-9);
        assert!(hi < 0.005 && lo > 0.005, "{lo} {hi}");
    }
}
