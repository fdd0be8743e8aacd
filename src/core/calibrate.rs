//! Calibrate: recordings of one rig → a [`PulseCalibration`].
//!
//! Input: the rig's [`Setup`], its recordings (mono samples, each with the position it was made
//! at when that was measured) and the hints they are located with. Output: each speaker's
//! received pulse ([`crate::core::pulse_calibration`]), and for each recording whether it
//! contributed and why not.
//!
//! Each pass locates every recording (the first with the template, later ones with the pulses
//! the pass before learnt) and takes the chirps whose refit was kept in a fix (clipped chirps
//! and chirps the fix left out are not used). A chirp's direct path is put where the known
//! position predicts it (each recording's clock bias the mean over its chirps), or with
//! positions from the fixes where its refit put it; its reflections where that position
//! predicts them. A *shape* pass learns each pulse from those chirps
//! ([`crate::core::pulse_calibration`]), starting from the last pulses; a *delay* pass (known
//! positions only) delays each pulse by how late, on average, its refits put the direct path
//! against the known positions, less the mean over the speakers (a common delay is the clock
//! bias's): the least squares of a shape pass hardly move a delay. Known positions: two shape
//! passes, then three delay passes ([`KNOWN_PASSES`]). From fixes: two shape passes, and no
//! delays can be learnt (four speakers fit any per-speaker delay).
//!
use crate::core::arrivals::{LocateHints, Timing};
use crate::core::capture::CaptureInfo;
use crate::core::geometry::distance;
use crate::core::pipeline::Locator;
use crate::core::pseudorange::emission_s;
use crate::core::pulse_calibration::{
    delayed, PositionSource, PulseCalibration, PulseEstimator, SpeakerPulse, FORMAT, PULSE_LEAD, PULSE_SAMPLES,
    SEGMENT_LEAD, SEGMENT_SAMPLES,
};
use crate::core::setup::Setup;
use crate::core::signal::chirp::Chirp;

/// What one pass over the recordings does (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pass {
    /// Learns each pulse's shape from the fits (from the last pulses, or the template).
    Shape,
    /// Delays each pulse by how late its refits are against the known positions.
    Delay,
}
const FIX_PASSES: [Pass; 2] = [Pass::Shape, Pass::Shape];
/// A shape pass after a delay pass undoes much of it (its least squares prefer their own delay:
/// the simulator's speakers moved back by 0.1-0.8 samples), so the delays are settled last, and
/// then hold: three passes took every speaker's mean lateness at the calibration positions under
/// 0.01 samples (`RUST_LOG=fishloc::core::calibrate=debug` prints each pass's). On the tuning
/// set (`--effects speaker --seeds 4`, `mic --seeds 3`) that and shape-delay alternated three
/// times gave the same medians within 0.5 cm either way.
const KNOWN_PASSES: [Pass; 5] = [Pass::Shape, Pass::Shape, Pass::Delay, Pass::Delay, Pass::Delay];

/// Paths modelled in a chirp's segment: those whose pulse ends inside it.
const MODELLED_DELAY_SAMPLES: f64 = (SEGMENT_SAMPLES - SEGMENT_LEAD - PULSE_SAMPLES) as f64;

/// One recording to learn from.
pub struct CalibrationRecording<'a> {
    /// Mono samples, DC removed.
    pub samples: &'a [f32],
    /// Where it was made, when that was measured (m); `None`: at its own fix.
    pub known_position_m: Option<[f64; 3]>,
    /// What the capture said of it (clipping), when it came from a file or a microphone: its
    /// clipped chirps are then left out.
    pub capture: Option<&'a CaptureInfo>,
}

/// What one recording gave the last pass.
#[derive(Debug, Clone, PartialEq)]
pub enum Contribution {
    /// Its chirps from these speakers (play order) were used.
    Chirps(Vec<usize>),
    /// Nothing: why.
    Unused(String),
}

/// Why no calibration could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrateError {
    #[error("no recordings given")]
    NoRecordings,
    #[error("recordings with and without known positions mixed: give every one a position, or none")]
    MixedPositions,
    #[error("speaker {name:?} has no chirp usable for its pulse in any recording (every recording's contribution is listed above)")]
    SpeakerUnheard { name: String },
}

/// Learns each speaker's pulse from `recordings` of the rig `setup` describes (module doc),
/// located with `hints`. Returns the calibration and each recording's contribution to its
/// last pass.
pub fn calibrate(
    setup: &Setup,
    recordings: &[CalibrationRecording],
    hints: &LocateHints,
) -> Result<(PulseCalibration, Vec<Contribution>), (CalibrateError, Vec<Contribution>)> {
    if recordings.is_empty() {
        return Err((CalibrateError::NoRecordings, Vec::new()));
    }
    let known = recordings.iter().filter(|r| r.known_position_m.is_some()).count();
    if known != 0 && known != recordings.len() {
        return Err((CalibrateError::MixedPositions, Vec::new()));
    }
    let positions = if known == 0 {
        PositionSource::Fixes
    } else {
        PositionSource::Known
    };
    let template = Chirp::localization(setup);
    let mut located = setup.clone();
    located.chirp.pulses = None;
    // Learn the shapes from the template's fits, then (from fixes) again from the fits with
    // those shapes; with known positions, settle each pulse's delay instead (module doc).
    let mut calibration = None;
    let mut contributions = Vec::new();
    let passes = match positions {
        PositionSource::Fixes => &FIX_PASSES[..],
        PositionSource::Known => &KNOWN_PASSES[..],
    };
    for &pass in passes {
        let mut locator = Locator::new(&located);
        let chirps: Vec<Result<RecordingChirps, String>> = recordings
            .iter()
            .map(|r| chirps_of(&mut locator, setup, r, hints))
            .collect();
        let mut next = match (&calibration, pass) {
            (Some(previous), Pass::Delay) => settle_delays(previous, &chirps),
            _ => {
                let mut estimator = PulseEstimator::new(template.samples(), setup.speakers.len());
                contributions = recordings
                    .iter()
                    .zip(&chirps)
                    .map(|(r, c)| add_chirps(&mut locator, &mut estimator, r, c, hints))
                    .collect();
                let start: Option<Vec<Vec<f32>>> = calibration
                    .as_ref()
                    .map(|c: &PulseCalibration| c.speaker.iter().map(|s| s.pulse.clone()).collect());
                let Some(pulses) = estimator.estimate(start.as_deref()) else {
                    let counts = estimator.chirps();
                    let silent = counts.iter().position(|&n| n == 0).unwrap_or(0);
                    let name = setup.speakers[silent].name.clone();
                    return Err((CalibrateError::SpeakerUnheard { name }, contributions));
                };
                PulseCalibration {
                    format: FORMAT.into(),
                    sample_rate_hz: setup.sample_rate_hz,
                    positions,
                    recordings: contributions
                        .iter()
                        .filter(|c| matches!(c, Contribution::Chirps(_)))
                        .count(),
                    lead_samples: PULSE_LEAD,
                    speaker: setup
                        .speakers
                        .iter()
                        .zip(pulses)
                        .zip(estimator.chirps())
                        .map(|((s, pulse), chirps)| SpeakerPulse {
                            name: s.name.clone(),
                            chirps,
                            pulse,
                        })
                        .collect(),
                }
            }
        };
        next.positions = positions;
        located.chirp.pulses = Some(std::sync::Arc::new(next.clone()));
        calibration = Some(next);
    }
    Ok((calibration.expect("at least one pass"), contributions))
}

/// One recording's chirps usable for a calibration, and the position their paths are predicted at.
struct RecordingChirps {
    position_m: [f64; 3],
    /// Per usable chirp: its speaker (play order), where its refit put the direct path and
    /// where the position puts it (fractional samples).
    chirps: Vec<(usize, f64, f64)>,
}

/// Locates `recording`: its usable chirps (kept refits in a fix, neither clipped nor left out)
/// with where each direct path is (module doc), or why there are none.
fn chirps_of(
    locator: &mut Locator,
    setup: &Setup,
    recording: &CalibrationRecording,
    hints: &LocateHints,
) -> Result<RecordingChirps, String> {
    let outcome = match recording.capture {
        Some(capture) => locator.locate_capture(recording.samples, capture, hints),
        None => locator.locate(recording.samples, hints),
    };
    let Some(fix) = outcome.verdict.fix() else {
        let why = outcome.verdict.reason_code().unwrap_or("no fix");
        return Err(format!("no fix ({why})"));
    };
    let usable: Vec<usize> = outcome
        .speakers
        .iter()
        .enumerate()
        .filter(|(k, o)| {
            o.used
                && o.timing == Some(Timing::Refined)
                && o.clipped_samples == 0
                && !locator.fitted_delays(*k).is_empty()
        })
        .map(|(k, _)| k)
        .collect();
    if usable.is_empty() {
        return Err("no chirp's refit was kept".into());
    }
    let fitted: Vec<f64> = usable.iter().map(|&k| locator.fitted_delays(k)[0]).collect();
    let Some(position) = recording.known_position_m else {
        let chirps = usable.iter().zip(&fitted).map(|(&k, &f)| (k, f, f)).collect();
        return Ok(RecordingChirps {
            position_m: fix.position_m,
            chirps,
        });
    };
    let fs = setup.fs() * (1.0 + hints.sample_clock_ppm * 1e-6);
    let predicted: Vec<f64> = usable
        .iter()
        .map(|&k| {
            let flight_s = distance(setup.speakers[k].position_m, position) / setup.sound_speed_m_s;
            fs * (emission_s(setup, k) + flight_s)
        })
        .collect();
    // The recording's clock bias: the mean over its chirps.
    let bias = fitted.iter().zip(&predicted).map(|(f, p)| f - p).sum::<f64>() / usable.len() as f64;
    let chirps = usable
        .iter()
        .zip(fitted.iter().zip(&predicted))
        .map(|(&k, (&f, &p))| (k, f, p + bias))
        .collect();
    Ok(RecordingChirps {
        position_m: position,
        chirps,
    })
}

/// Adds one recording's chirps to `estimator`, each path where the position predicts it after
/// the direct path's place.
fn add_chirps(
    locator: &mut Locator,
    estimator: &mut PulseEstimator,
    recording: &CalibrationRecording,
    chirps: &Result<RecordingChirps, String>,
    hints: &LocateHints,
) -> Contribution {
    let chirps = match chirps {
        Ok(c) => c,
        Err(why) => return Contribution::Unused(why.clone()),
    };
    let mut used = Vec::with_capacity(chirps.chirps.len());
    let mut pattern = Vec::new();
    for &(k, _, direct) in &chirps.chirps {
        locator.predicted_pattern(k, chirps.position_m, hints, &mut pattern);
        let delays: Vec<f64> = pattern
            .iter()
            .take_while(|&&r| r < MODELLED_DELAY_SAMPLES)
            .map(|r| direct + r)
            .collect();
        if estimator.add(k, recording.samples, &delays) {
            used.push(k);
        }
    }
    if used.is_empty() {
        return Contribution::Unused("every chirp too near the recording's ends".into());
    }
    Contribution::Chirps(used)
}

/// `previous` with each speaker's pulse delayed by how late, on average over `chirps`, the
/// refits with it put that speaker's direct path beyond where the known positions put it (less
/// the mean of those over the speakers: a common delay is the clock bias's).
fn settle_delays(previous: &PulseCalibration, chirps: &[Result<RecordingChirps, String>]) -> PulseCalibration {
    let speakers = previous.speaker.len();
    let (mut sum, mut count) = (vec![0.0f64; speakers], vec![0usize; speakers]);
    for c in chirps.iter().flatten() {
        for &(k, fitted, target) in &c.chirps {
            sum[k] += fitted - target;
            count[k] += 1;
        }
    }
    let late: Vec<f64> = sum
        .iter()
        .zip(&count)
        .map(|(s, &n)| if n > 0 { s / n as f64 } else { 0.0 })
        .collect();
    let heard = count.iter().filter(|&&n| n > 0).count().max(1);
    let mean = late.iter().sum::<f64>() / heard as f64;
    log::debug!(
        "pulse delays settled by {:?} samples",
        late.iter().map(|l| l - mean).collect::<Vec<_>>()
    );
    let mut next = previous.clone();
    for ((s, late), &n) in next.speaker.iter_mut().zip(&late).zip(&count) {
        if n > 0 {
            s.pulse = delayed(&s.pulse, late - mean);
        }
    }
    next
}
