//! Pipeline: one recording → one [`Outcome`], chaining matched filter → arrivals →
//! pseudoranges → solution, then `detection.refine_passes` times refine (each chirp re-fitted
//! with the reflections the tank predicts at the latest position; a later pass leaves a
//! well-heard chirp whose predicted paths barely moved) → pseudoranges → solution; then, where a
//! kept refit has a weak path above the noise before its direct one (a shadowed direct path
//! under a reflection?), the fix with that arrival moved there, when the multipath it predicts
//! explains the chirps better by a margin, refined and solved again. Buffers and FFT plans are
//! made once in [`Locator::new`]. With a pulse calibration (`chirp.pulses`) each speaker's
//! chirps are refined with that speaker's learnt pulse, the arrivals stage still with the
//! template.
//!
//! Input: mono samples (DC removed, see [`crate::core::capture`]) and [`LocateHints`].
//! Output: a [`Verdict`], `Fix`, `NoSignal` (nothing heard: a valid answer) or `Rejected`
//! (heard, but the solution failed an integrity check), each but a fix with its typed reason,
//! and the per-speaker observations. [`Locator::locate_capture`] also weighs a clipped chirp
//! by how hard it clipped and leaves out one clipped too hard to time (`clipped` when the
//! chirps left give no fix).

use std::fmt::Display;

use crate::core::arrivals::{self, Arrival, ArrivalDetector, Arrivals, LocateHints, SpeakerArrival, Timing};
use crate::core::capture::{CaptureInfo, CLIP_LEVEL};
use crate::core::geometry::Tank;
use crate::core::propagation::{self, Path};
use crate::core::pseudorange;
use crate::core::pulse_calibration::PulseCalibration;
use crate::core::refine::{self, PathRefiner, RefineSettings, RefitCounts, Refusal};
use crate::core::setup::Setup;
use crate::core::signal::chirp::Chirp;
use crate::core::signal::matched_filter::MatchedFilter;
use crate::core::solution::{self, Measurement, Rejection, Solution, SolverSettings};
use crate::core::sound_speed::{self, InvalidSoundSpeed, SoundSpeed, SoundSpeedCheck};

/// The kind of a [`Verdict`], as the FIX record's `status` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Fix,
    NoSignal,
    Rejected,
}

/// Why nothing was heard.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoSignalReason {
    #[error(transparent)]
    Arrivals(#[from] arrivals::NoSignal),
    /// The capture failed before there was a recording (the robot's audio edge says why).
    #[error("capture failed: {0}")]
    Capture(String),
}

impl NoSignalReason {
    /// Stable machine-readable name of the reason (the record's `reason_code`).
    pub fn code(&self) -> &'static str {
        match self {
            NoSignalReason::Arrivals(why) => why.code(),
            NoSignalReason::Capture(_) => "capture",
        }
    }
}

/// Why chirps were heard but no position may be trusted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RejectReason {
    /// The solver refused the fix (an integrity check, or too little to solve from).
    #[error(transparent)]
    Solver(#[from] Rejection),
    /// A heard chirp, or the samples around it, was clipped too hard to time (more than
    /// [`MAX_TIMED_CLIPPED_SAMPLES`] samples at full scale) and left out, and the chirps left gave no fix
    /// (it outranks any other reason).
    #[error(
        "the chirp(s) of {} clipped too hard to time (more than {MAX_TIMED_CLIPPED_SAMPLES} samples at full \
         scale around a chirp; {clipped_samples} clipped sample(s) in the recording) and the chirps \
         left give no fix: lower the input gain",
        speakers.join(", ")
    )]
    Clipped {
        speakers: Vec<String>,
        /// Clipped samples in the whole recording.
        clipped_samples: usize,
    },
    #[error(transparent)]
    InvalidHints(#[from] InvalidHints),
    /// The chirps heard fit the sequence at several alignments a stagger apart (an end speaker
    /// silent): which speaker played which is unknown.
    #[error(
        "the chirps heard fit the sequence at {alignments} alignments a stagger apart (an end speaker is \
         silent): which speaker played which cannot be told"
    )]
    AmbiguousSequence { alignments: usize },
}

impl RejectReason {
    /// Stable machine-readable name of the reason (the record's `reason_code`).
    pub fn code(&self) -> &'static str {
        match self {
            RejectReason::Solver(rejection) => rejection.code(),
            RejectReason::Clipped { .. } => "clipped",
            RejectReason::InvalidHints(_) => "invalid_hints",
            RejectReason::AmbiguousSequence { .. } => "ambiguous_sequence",
        }
    }
}

/// A [`LocateHints`] value out of range: it would overflow the detector's sample arithmetic,
/// so nothing is looked for.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum InvalidHints {
    #[error("sample-clock error {0} ppm is outside +-{MAX_SAMPLE_CLOCK_PPM} ppm")]
    SampleClockPpm(f64),
    #[error("sample-clock sigma {0} ppm is outside 0..{MAX_SAMPLE_CLOCK_PPM} ppm")]
    SampleClockSigmaPpm(f64),
    #[error("expected transmission start {0} s is outside +-{MAX_EXPECTED_START_S} s")]
    ExpectedStartS(f64),
    #[error("depth measurement z = {z_m} m with sigma {sigma_m} m: z must be finite and sigma positive")]
    Depth { z_m: f64, sigma_m: f64 },
    #[error(
        "previous fix ({}, {}, {}) m within {within_m} m: the position must be finite and the reach \
         finite and not negative",
        position_m[0],
        position_m[1],
        position_m[2]
    )]
    PreviousFix { position_m: [f64; 3], within_m: f64 },
}

/// The pipeline's answer for one recording.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// A position that passed every integrity check.
    Fix(Solution),
    /// Nothing heard: a valid answer (the transmitter may be off), not a fault.
    NoSignal(NoSignalReason),
    /// Heard, but refused; `attempt` is the refused solution when one got that far, for
    /// diagnostics only.
    Rejected {
        reason: RejectReason,
        attempt: Option<Solution>,
    },
}

impl Verdict {
    pub fn status(&self) -> Status {
        match self {
            Verdict::Fix(_) => Status::Fix,
            Verdict::NoSignal(_) => Status::NoSignal,
            Verdict::Rejected { .. } => Status::Rejected,
        }
    }

    /// The accepted position's solution.
    pub fn fix(&self) -> Option<&Solution> {
        match self {
            Verdict::Fix(solution) => Some(solution),
            _ => None,
        }
    }

    /// The solution computed, accepted or not: a fix's, or a rejection's attempt.
    pub fn solution(&self) -> Option<&Solution> {
        match self {
            Verdict::Fix(solution) => Some(solution),
            Verdict::Rejected { attempt, .. } => attempt.as_ref(),
            Verdict::NoSignal(_) => None,
        }
    }

    fn into_solution(self) -> Option<Solution> {
        match self {
            Verdict::Fix(solution) => Some(solution),
            Verdict::Rejected { attempt, .. } => attempt,
            Verdict::NoSignal(_) => None,
        }
    }

    /// Why it is not a fix, for a person (with the numbers).
    pub fn reason(&self) -> Option<&dyn Display> {
        match self {
            Verdict::Fix(_) => None,
            Verdict::NoSignal(why) => Some(why),
            Verdict::Rejected { reason, .. } => Some(reason),
        }
    }

    /// Why it is not a fix, as a stable code, e.g. "gdop", "no_chirp".
    pub fn reason_code(&self) -> Option<&'static str> {
        match self {
            Verdict::Fix(_) => None,
            Verdict::NoSignal(why) => Some(why.code()),
            Verdict::Rejected { reason, .. } => Some(reason.code()),
        }
    }
}

/// What the pipeline learnt about one speaker.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeakerObservation {
    pub name: String,
    /// Fractional sample of the direct-path arrival; `None` when the chirp was not heard.
    pub arrival_sample: Option<f64>,
    pub pseudorange_m: Option<f64>,
    pub snr_db: f64,
    pub residual_m: Option<f64>,
    pub used: bool,
    pub paths: Option<usize>,
    /// How the arrival was timed; `None` when the chirp was not heard.
    pub timing: Option<Timing>,
    /// Why its last refit was not kept, when it was not.
    pub refit_refusal: Option<Refusal>,
    /// The pseudorange's 1-sigma (m) the solver weighed it with; `None` when not heard.
    pub sigma_m: Option<f64>,
    /// Samples at full scale in and around its chirp ([`CLIP_GUARD_SAMPLES`] each side); 0 when
    /// none did, when it was not heard, or when the recording came without its [`CaptureInfo`].
    pub clipped_samples: usize,
}

/// Samples checked for clipping on each side of a chirp used in a fix: the arrival detector
/// looks this far around the chirp (its fine window), and reflections follow within it.
pub const CLIP_GUARD_SAMPLES: usize = 64;
/// A clipped chirp's pseudorange 1-sigma grows by this many samples per sample at full scale
/// in its window (added in quadrature). Clipping leaves the chirp's zero crossings, and so its
/// leading edge, in place, but squares the waveform where the direct path and its reflections
/// overlap, and the refit then misplaces the direct path. Measured on simulated clipping (a
/// recording scaled up and clamped at full scale, gains 2.2-1000, 30 dB, every rig effect,
/// tuning seeds 0-11; the arrival's shift from the same recording unscaled): the shift grows
/// about linearly with the clipped count, its 95th percentile 0.4 samples at 1-10 clipped, 1.1 at
/// 11-25, 2.5 at 26-50, 8.5 at 76-100, 17 at 151-250. 0.05 per clipped sample (beside a
/// 0.5-sample floor, less than the configured sigma it is added to) holds 96.3 % of the shifts
/// within 1.96 sigma up to [`MAX_TIMED_CLIPPED_SAMPLES`] (0.03 held 94.4 %; with an
/// ideal rig 0.05 holds 99.6 %). `fishloc eval --clipping timing --seeds 12 --effects all`
/// prints the shifts; the table: docs/ACCURACY.md, "Clipped chirps used".
const CLIPPED_SIGMA_SAMPLES_PER_CLIPPED_SAMPLE: f64 = 0.05;
/// A chirp with more samples than this at full scale in its window is clipped too hard to time:
/// on the same probe above 250 clipped samples 47 % of the shifts exceed 3 samples, the 95th
/// percentile is 46-58 samples (1.4-1.8 m) and the 99th 78-104: no Gaussian sigma describes
/// that, so such a chirp is never used (the others may still give a fix; when they do not,
/// `clipped` rejects it).
pub const MAX_TIMED_CLIPPED_SAMPLES: usize = 200;
/// A fix with one arrival moved to the weak path before it replaces the current fix only when
/// the multipath it predicts explains this many times the energy (over every chirp) that the
/// current fix's does: model error (the pulse's shape through the rig, walls a little off) grows
/// with the signal, so the margin is relative. Measured on the tuning set's first three rigs at
/// 20 dB (`fishloc eval --shadowed 1 --effects all --seeds 3 --seed-set tuning --snr-db 20`, and
/// `--shadowed 0.1`, which print how many fixes' best alternative exceeded each ratio): with
/// every rig effect and nothing shadowed, of 175 fixes weighed 9 had an alternative above 1.02, 2
/// above 1.05, none above 1.1; with a direct path at 0.1, 28 of 161 above 1.1 (every effect) and
/// 45 of 74 (ideal rig), each of them the shadowed chirp's (an instrumented build compared them
/// with the truth).
const EARLIER_PATH_ENERGY_RATIO: f64 = 1.1;
/// How far inside the tank's boundaries reflections are predicted from, at least.
const PREDICTION_MARGIN_M: f64 = 0.3;
/// A later pass refits a chirp heard at least `REFIT_SNR_DB` above the noise only when one of
/// its predicted delays moved by more than `REFIT_PATTERN_CHANGE_SAMPLES` since its last fit,
/// or paths came or went: the fit moves every delay freely, so from a pattern this close it
/// finds the same optimum again (measured once with an instrumented build over `fishloc eval`'s
/// positions at 20 dB: 184 such refits moved no arrival by more than 0.02 samples). Fainter
/// chirps are always refitted: there the cost has several optima within a few samples and the
/// better-predicted pattern picks the right one (at 10 dB, 6 of 213 such refits moved their
/// arrival by more than 0.02 samples, one by 2.2).
const REFIT_PATTERN_CHANGE_SAMPLES: f64 = 4.0;
const REFIT_SNR_DB: f64 = 40.0;
/// Largest receiver sample-clock error a hint may claim (ppm): 10 %, far beyond any crystal.
pub const MAX_SAMPLE_CLOCK_PPM: f64 = 1.0e5;
/// Largest expected transmission start a hint may claim (s), either side of the first sample.
pub const MAX_EXPECTED_START_S: f64 = 3600.0;

/// One recording's verdict, with what was learnt about each speaker whatever the verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub verdict: Verdict,
    pub speakers: Vec<SpeakerObservation>,
    /// Coarse transmission start, seconds after the first sample, when a sequence was found.
    pub sequence_start_s: Option<f64>,
    /// The sound speed the pseudoranges were computed with.
    pub sound_speed: SoundSpeed,
    /// What a fix of five or more observations says of that speed.
    pub sound_speed_check: Option<SoundSpeedCheck>,
    /// The pulse calibration the chirps were refined with (its file and checksum), if any.
    pub calibration: Option<std::sync::Arc<str>>,
}

impl Outcome {
    /// An outcome in which no speaker was heard, for `why`.
    pub fn no_signal(setup: &Setup, why: NoSignalReason) -> Outcome {
        Outcome::unheard(setup, Verdict::NoSignal(why))
    }

    /// An outcome in which no speaker was heard (or none could be looked for).
    fn unheard(setup: &Setup, verdict: Verdict) -> Outcome {
        Outcome {
            verdict,
            speakers: setup
                .speakers
                .iter()
                .map(|s| SpeakerObservation {
                    name: s.name.clone(),
                    arrival_sample: None,
                    pseudorange_m: None,
                    snr_db: f64::NEG_INFINITY,
                    residual_m: None,
                    used: false,
                    paths: None,
                    timing: None,
                    refit_refusal: None,
                    sigma_m: None,
                    clipped_samples: 0,
                })
                .collect(),
            sequence_start_s: None,
            sound_speed: SoundSpeed::configured(setup.sound_speed_m_s),
            sound_speed_check: None,
            calibration: None,
        }
    }
}

/// Locates recordings; reuse one for many recordings.
pub struct Locator {
    setup: Setup,
    chirp: Chirp,
    filter: MatchedFilter,
    detector: ArrivalDetector,
    settings: SolverSettings,
    measurements: Vec<Measurement>,
    refiner: PathRefiner,
    /// How this locator's refits fared.
    refit_counts: RefitCounts,
    /// This recording's arrivals, refined in place.
    arrivals: Arrivals,
    paths: Vec<Path>,
    /// One speaker's predicted path delays after its direct path (samples).
    relative: Vec<f64>,
    /// Per speaker, the modelled delays its chirp was last fitted with in this recording.
    fitted_patterns: Vec<Vec<f64>>,
    /// Each speaker's learnt pulse, when the setup has a pulse calibration.
    pulses: Option<LearntPulses>,
    /// Per speaker, the delays of the paths its last kept refit fitted in this recording.
    fitted_delays: Vec<Vec<f64>>,
    /// Per speaker, the samples at full scale around its chirp in this recording.
    clipped: Vec<usize>,
    /// Per measurement, whether its chirp clipped (the solver excludes such one first).
    suspects: Vec<bool>,
    /// The speed `setup.sound_speed_m_s` now holds, and where it came from.
    sound_speed: SoundSpeed,
}

impl Locator {
    /// Plans for recordings of the configured window length.
    pub fn new(setup: &Setup) -> Locator {
        let chirp = Chirp::localization(setup);
        let max_samples = setup.window_samples();
        let filter = MatchedFilter::new(&chirp, max_samples);
        let detector = ArrivalDetector::new(setup, &filter);
        let refiner = PathRefiner::new(&filter);
        let pulses = setup
            .chirp
            .pulses
            .as_deref()
            .and_then(|c| LearntPulses::new(setup, &setup.chirp.calibration, c));
        Locator {
            setup: setup.clone(),
            chirp,
            filter,
            detector,
            settings: SolverSettings {
                sample_clock: Some(pseudorange::sample_clock_model(setup)),
                ..SolverSettings::new(setup)
            },
            measurements: Vec::with_capacity(setup.speakers.len()),
            refiner,
            refit_counts: RefitCounts::default(),
            arrivals: Arrivals {
                speakers: Vec::with_capacity(setup.speakers.len()),
                sequence_start_s: 0.0,
                noise_rms: 0.0,
                alignments: 0,
            },
            paths: Vec::with_capacity(2 * refine::MAX_PATHS),
            relative: Vec::with_capacity(2 * refine::MAX_PATHS),
            fitted_patterns: vec![Vec::with_capacity(refine::MAX_PATHS); setup.speakers.len()],
            pulses,
            fitted_delays: vec![Vec::with_capacity(refine::MAX_PATHS); setup.speakers.len()],
            clipped: Vec::with_capacity(setup.speakers.len()),
            suspects: Vec::with_capacity(setup.speakers.len()),
            sound_speed: SoundSpeed::configured(setup.sound_speed_m_s),
        }
    }

    pub fn setup(&self) -> &Setup {
        &self.setup
    }

    /// Into `out`: the delays (samples after the direct path, ascending, the first 0) of every
    /// path the tank predicts from speaker `speaker` to a receiver at `position` (brought inside
    /// the tank first) at `hints`' sample clock; empty when `position` is not finite.
    pub fn predicted_pattern(&mut self, speaker: usize, position: [f64; 3], hints: &LocateHints, out: &mut Vec<f64>) {
        out.clear();
        let (Some(receiver), Some(s)) = (inside(&self.setup.tank, position), self.setup.speakers.get(speaker)) else {
            return;
        };
        let samples_per_m = self.samples_per_m(hints);
        predict_pattern(
            &self.setup.tank,
            s.position_m,
            receiver,
            samples_per_m,
            &mut self.paths,
            out,
        );
    }

    /// The delays (fractional samples, the direct path first) of the paths speaker `speaker`'s
    /// last kept refit fitted in the recording last located; empty when none was kept.
    pub fn fitted_delays(&self, speaker: usize) -> &[f64] {
        self.fitted_delays.get(speaker).map_or(&[], Vec::as_slice)
    }

    /// Locates the recordings from now on at `speed` (the water's, this cycle): the
    /// pseudoranges, their Cramér–Rao sigmas, the flight-time slots, the refit's metres per
    /// sample and the sample-clock model's emission terms all follow it. Nothing is reallocated.
    /// The speakers' configured sigmas stay as they are (metres of model error).
    pub fn set_sound_speed(&mut self, speed: SoundSpeed) -> Result<(), InvalidSoundSpeed> {
        speed.validate()?;
        self.sound_speed = speed;
        self.setup.sound_speed_m_s = speed.m_s;
        self.detector.set_sound_speed_m_s(speed.m_s);
        if let Some(model) = &mut self.settings.sample_clock {
            pseudorange::set_emission_m(model, &self.setup);
        }
        Ok(())
    }

    /// The speed recordings are located at now.
    pub fn sound_speed(&self) -> SoundSpeed {
        self.sound_speed
    }

    /// [`Locator::locate`] for a recording from [`crate::core::capture::to_mono`], which says
    /// whether anything reached full scale. A heard chirp that clipped (it, or the samples
    /// around it) is used with its sigma inflated by how many samples clipped
    /// ([`CLIPPED_SIGMA_SAMPLES_PER_CLIPPED_SAMPLE`]) and, with five or more speakers heard,
    /// excluded first when the residual test fails. A chirp clipped too hard to time
    /// ([`MAX_TIMED_CLIPPED_SAMPLES`]) is left out; when the others give no fix, the result is
    /// rejected as `clipped`, which outranks any other reason. Clipping elsewhere (a knock
    /// between chirps) leaves a fix standing; the record counts it.
    pub fn locate_capture(&mut self, samples: &[f32], capture: &CaptureInfo, hints: &LocateHints) -> Outcome {
        let mut outcome = self.locate_checked(samples, hints, Some(capture));
        if matches!(outcome.verdict, Verdict::NoSignal(_) | Verdict::Fix(_)) {
            return outcome;
        }
        let hard: Vec<String> = outcome
            .speakers
            .iter()
            .filter(|o| o.clipped_samples > MAX_TIMED_CLIPPED_SAMPLES)
            .map(|o| o.name.clone())
            .collect();
        if hard.is_empty() {
            return outcome;
        }
        let reason = RejectReason::Clipped {
            speakers: hard,
            clipped_samples: capture.clipped_samples,
        };
        outcome.verdict = Verdict::Rejected {
            reason,
            attempt: outcome.verdict.into_solution(),
        };
        outcome.speakers.iter_mut().for_each(|o| o.used = false);
        outcome
    }

    /// How the refits of every recording located so far fared (docs/ACCURACY.md counts them
    /// with `fishloc eval --list`).
    pub fn refit_counts(&self) -> &RefitCounts {
        &self.refit_counts
    }

    /// Locates one recording at the speed set last. A recording longer than any before
    /// re-plans the buffers once.
    pub fn locate(&mut self, samples: &[f32], hints: &LocateHints) -> Outcome {
        self.locate_checked(samples, hints, None)
    }

    fn locate_checked(&mut self, samples: &[f32], hints: &LocateHints, capture: Option<&CaptureInfo>) -> Outcome {
        for delays in &mut self.fitted_delays {
            delays.clear();
        }
        let mut outcome = self.located(samples, hints, capture);
        outcome.sound_speed = self.sound_speed;
        outcome.calibration = self.pulses.as_ref().map(|p| p.name.clone());
        outcome
    }

    fn located(&mut self, samples: &[f32], hints: &LocateHints, capture: Option<&CaptureInfo>) -> Outcome {
        if samples.len() > self.filter.max_samples() {
            log::info!("re-planning the matched filter for {} samples", samples.len());
            self.filter = MatchedFilter::new(&self.chirp, samples.len());
            self.detector = ArrivalDetector::new(&self.setup, &self.filter);
        }
        let setup = &self.setup;
        let invalid = |why: InvalidHints| {
            let reason = why.into();
            Outcome::unheard(setup, Verdict::Rejected { reason, attempt: None })
        };
        // Out-of-range hints overflow the detector's sample arithmetic; refuse them here.
        if !(hints.sample_clock_ppm.is_finite() && hints.sample_clock_ppm.abs() <= MAX_SAMPLE_CLOCK_PPM) {
            return invalid(InvalidHints::SampleClockPpm(hints.sample_clock_ppm));
        }
        if !(hints.sample_clock_sigma_ppm.is_finite()
            && (0.0..=MAX_SAMPLE_CLOCK_PPM).contains(&hints.sample_clock_sigma_ppm))
        {
            return invalid(InvalidHints::SampleClockSigmaPpm(hints.sample_clock_sigma_ppm));
        }
        if !(hints.expected_start_s.is_finite() && hints.expected_start_s.abs() <= MAX_EXPECTED_START_S) {
            return invalid(InvalidHints::ExpectedStartS(hints.expected_start_s));
        }
        if let Some(d) = hints.depth {
            if !(d.z_m.is_finite() && d.sigma_m.is_finite() && d.sigma_m > 0.0) {
                return invalid(InvalidHints::Depth {
                    z_m: d.z_m,
                    sigma_m: d.sigma_m,
                });
            }
        }
        if let Some(p) = hints.previous_fix {
            if !(p.position_m.iter().all(|v| v.is_finite()) && p.within_m.is_finite() && p.within_m >= 0.0) {
                return invalid(InvalidHints::PreviousFix {
                    position_m: p.position_m,
                    within_m: p.within_m,
                });
            }
        }
        let arrivals = match self.detector.detect(&mut self.filter, samples, hints) {
            Ok(a) => a,
            Err(why) => return Outcome::no_signal(setup, why.into()),
        };
        self.arrivals.clone_from(arrivals);
        self.count_clipped(samples, capture);
        self.fitted_patterns.iter_mut().for_each(Vec::clear);
        let mut solved = self.solve(hints);
        for _ in 0..self.setup.detection.refine_passes {
            // Also from an attempt rejected (by the residual test, the GDOP or the tank): first-
            // stage arrivals a few samples off cause all three, and every refit is on probation.
            let Some(attempt) = solved.as_ref().map_or_else(|r| r.attempt.as_ref(), Some) else {
                break;
            };
            let position = attempt.position_m;
            if !self.refine(samples, hints, position) {
                break;
            }
            solved = self.solve(hints);
        }
        if let Some(moved) = self.weigh_earlier_paths(samples, hints, &solved) {
            solved = moved;
        }
        let arrivals = &self.arrivals;
        let names = self.setup.speakers.iter().map(|s| s.name.clone());
        let mut speakers: Vec<SpeakerObservation> = names
            .zip(&arrivals.speakers)
            .enumerate()
            .map(|(i, (name, a))| match a {
                SpeakerArrival::Heard(a) => SpeakerObservation {
                    name,
                    arrival_sample: Some(a.sample),
                    pseudorange_m: Some(pseudorange::pseudorange_m(&self.setup, hints, i, a.sample)),
                    snr_db: a.snr_db,
                    residual_m: None,
                    used: false,
                    paths: Some(a.paths),
                    timing: Some(a.timing),
                    refit_refusal: a.refusal,
                    sigma_m: None,
                    clipped_samples: 0,
                },
                SpeakerArrival::Missing { peak_snr_db } => SpeakerObservation {
                    name,
                    arrival_sample: None,
                    pseudorange_m: None,
                    snr_db: *peak_snr_db,
                    residual_m: None,
                    used: false,
                    paths: None,
                    timing: None,
                    refit_refusal: None,
                    sigma_m: None,
                    clipped_samples: 0,
                },
            })
            .collect();
        for m in &self.measurements {
            speakers[m.speaker].sigma_m = Some(m.sigma_m);
        }
        for (observation, &clipped) in speakers.iter_mut().zip(&self.clipped) {
            observation.clipped_samples = clipped;
        }
        let sequence_start_s = Some(arrivals.sequence_start_s);
        let verdict = match solved {
            Ok(s) => Verdict::Fix(s),
            Err(_) if arrivals.alignments > 1 => Verdict::Rejected {
                reason: RejectReason::AmbiguousSequence {
                    alignments: arrivals.alignments,
                },
                attempt: None,
            },
            Err(rejected) => Verdict::Rejected {
                reason: rejected.reason.into(),
                attempt: rejected.attempt,
            },
        };
        if let Some(s) = verdict.solution() {
            let fix = verdict.fix().is_some();
            for (k, m) in self.measurements.iter().enumerate() {
                speakers[m.speaker].residual_m = s.residuals_m.get(k).copied();
                speakers[m.speaker].used = fix && s.used.get(k).copied().unwrap_or(false);
            }
        }
        let sound_speed_check = verdict.fix().and_then(|fix| {
            sound_speed::check(
                &self.settings,
                &self.measurements,
                hints.depth.as_ref(),
                fix,
                self.setup.sound_speed_m_s,
            )
        });
        Outcome {
            verdict,
            speakers,
            sequence_start_s,
            sound_speed: self.sound_speed,
            sound_speed_check,
            calibration: None,
        }
    }

    /// Pseudoranges from the current arrivals, and the solution.
    #[allow(clippy::result_large_err)] // as `solution::solve`: once per pass, never stored
    fn solve(&mut self, hints: &LocateHints) -> Result<Solution, solution::Rejected> {
        pseudorange::measurements(&self.setup, hints, &self.arrivals, &mut self.measurements);
        let clipped = &self.clipped;
        self.measurements
            .retain(|m| clipped[m.speaker] <= MAX_TIMED_CLIPPED_SAMPLES);
        let m_per_sample = self.setup.sound_speed_m_s / self.setup.fs();
        self.suspects.clear();
        for m in &mut self.measurements {
            let clipped = self.clipped[m.speaker];
            if clipped > 0 {
                let inflation = CLIPPED_SIGMA_SAMPLES_PER_CLIPPED_SAMPLE * clipped as f64 * m_per_sample;
                m.sigma_m = m.sigma_m.hypot(inflation);
            }
            self.suspects.push(clipped > 0);
        }
        if let Some(model) = &mut self.settings.sample_clock {
            pseudorange::apply_hints(model, hints);
        }
        solution::solve_with_suspects(
            &self.settings,
            &self.measurements,
            hints.depth,
            hints.previous_fix,
            &self.suspects,
        )
    }

    /// Per speaker, the samples at full scale in and around its heard chirp, into
    /// `self.clipped`; all 0 without a [`CaptureInfo`] or when nothing in the recording clipped.
    fn count_clipped(&mut self, samples: &[f32], capture: Option<&CaptureInfo>) {
        self.clipped.clear();
        let chirp_len = self.chirp.len();
        let counts = self.arrivals.speakers.iter().map(|a| match (a, capture) {
            (SpeakerArrival::Heard(a), Some(capture)) if capture.clipped_samples > 0 => {
                let start = (a.sample.floor().max(0.0) as usize).saturating_sub(CLIP_GUARD_SAMPLES);
                let end = (start + chirp_len + 2 * CLIP_GUARD_SAMPLES).min(samples.len());
                // The samples have their mean removed; clipping happened before that.
                samples[start.min(end)..end]
                    .iter()
                    .filter(|v| (*v + capture.dc_offset).abs() >= CLIP_LEVEL)
                    .count()
            }
            _ => 0,
        });
        self.clipped.extend(counts);
    }

    /// Recording samples per metre of path, at the hinted sample clock.
    fn samples_per_m(&self, hints: &LocateHints) -> f64 {
        self.setup.fs() * (1.0 + hints.sample_clock_ppm * 1e-6) / self.setup.sound_speed_m_s
    }

    /// The energy the multipath predicted at `position` explains over every heard chirp, each
    /// at its arrival; `None` when a pattern is ill-posed or the position not finite.
    fn multipath_energy(&mut self, samples: &[f32], hints: &LocateHints, position: [f64; 3]) -> Option<f64> {
        let receiver = inside(&self.setup.tank, position)?;
        let samples_per_m = self.samples_per_m(hints);
        let mut total = 0.0;
        for (k, (speaker, arrival)) in self.setup.speakers.iter().zip(&self.arrivals.speakers).enumerate() {
            let SpeakerArrival::Heard(arrival) = arrival else {
                continue;
            };
            predict_pattern(
                &self.setup.tank,
                speaker.position_m,
                receiver,
                samples_per_m,
                &mut self.paths,
                &mut self.relative,
            );
            let (filter, refiner, lead) = pulse_for(&self.filter, &mut self.refiner, &mut self.pulses, k);
            total += refiner.pattern_energy(filter, samples, arrival.sample - lead, &self.relative)?;
        }
        Some(total)
    }

    /// Where a kept refit has a path above the noise before its direct one
    /// ([`refine::Refined::precursor_sample`]), that path may be the true direct path, shadowed,
    /// and the arrival a reflection: nothing in the pseudoranges tells (with four speakers any
    /// four fit; `fishloc eval --shadowed`). The multipath does: each such chirp's arrival is
    /// moved to its earlier path in turn and solved, and the fix whose predicted multipath
    /// explains the most energy over every chirp, by more than [`EARLIER_PATH_ENERGY_RATIO`]
    /// times the current fix's, is taken and refined from. Returns the new solution, if so.
    fn weigh_earlier_paths(
        &mut self,
        samples: &[f32],
        hints: &LocateHints,
        solved: &Result<Solution, solution::Rejected>,
    ) -> Option<Result<Solution, solution::Rejected>> {
        let current = solved.as_ref().ok()?;
        let candidate = |a: &SpeakerArrival| matches!(a, SpeakerArrival::Heard(a) if a.precursor_sample.is_some());
        if !self.arrivals.speakers.iter().any(candidate) {
            return None;
        }
        let here = self.multipath_energy(samples, hints, current.position_m)?;
        let mut best: Option<(usize, f64, f64, [f64; 3])> = None;
        let mut best_ratio = 0.0f64;
        for k in 0..self.arrivals.speakers.len() {
            let SpeakerArrival::Heard(arrival) = self.arrivals.speakers[k] else {
                continue;
            };
            let Some(earlier) = arrival.precursor_sample else {
                continue;
            };
            self.arrivals.speakers[k] = SpeakerArrival::Heard(Arrival {
                sample: earlier,
                ..arrival
            });
            if let Ok(there) = self.solve(hints) {
                if let Some(energy) = self.multipath_energy(samples, hints, there.position_m) {
                    best_ratio = best_ratio.max(energy / here);
                    if energy > here * EARLIER_PATH_ENERGY_RATIO && best.is_none_or(|b| energy > b.2) {
                        best = Some((k, earlier, energy, there.position_m));
                    }
                }
            }
            self.arrivals.speakers[k] = SpeakerArrival::Heard(arrival);
        }
        self.refit_counts.count_weighed(best_ratio);
        let Some((k, earlier, _, there)) = best else {
            // The measurements (and their weights) of the current fix again.
            let _ = self.solve(hints);
            return None;
        };
        if let SpeakerArrival::Heard(arrival) = &mut self.arrivals.speakers[k] {
            arrival.sample = earlier;
            arrival.precursor_sample = None;
        }
        self.refit_counts.moved_to_earlier_path += 1;
        let mut position = there;
        let mut solved = self.solve(hints);
        for _ in 0..self.setup.detection.refine_passes {
            if !self.refine(samples, hints, position) {
                break;
            }
            solved = self.solve(hints);
            match solved.as_ref().map_or_else(|r| r.attempt.as_ref(), Some) {
                Some(attempt) => position = attempt.position_m,
                None => break,
            }
        }
        Some(solved)
    }

    /// Refits every heard chirp with the paths the tank predicts for a receiver at `position`
    /// (brought inside the tank first); false when no arrival moved and no refit newly failed.
    fn refine(&mut self, samples: &[f32], hints: &LocateHints, position: [f64; 3]) -> bool {
        let Some(receiver) = inside(&self.setup.tank, position) else {
            return false;
        };
        let samples_per_m = self.samples_per_m(hints);
        let settings = RefineSettings {
            first_path_fraction: self.setup.detection.first_path_fraction,
            path_threshold: f64::from(self.arrivals.noise_rms) * 10f64.powf(self.setup.detection.threshold_db / 20.0),
            noise_rms: f64::from(self.arrivals.noise_rms),
        };
        let mut moved = false;
        let chirps = self.setup.speakers.iter().zip(self.arrivals.speakers.iter_mut());
        for (k, ((speaker, arrival), fitted)) in chirps.zip(&mut self.fitted_patterns).enumerate() {
            // Also a chirp heard as one path: with a distorted pulse the first estimate can be a
            // lone reflection, the direct path unresolved beside it (on the simulator's rig
            // effects, 20 samples late).
            let SpeakerArrival::Heard(arrival) = arrival else {
                continue;
            };
            predict_pattern(
                &self.setup.tank,
                speaker.position_m,
                receiver,
                samples_per_m,
                &mut self.paths,
                &mut self.relative,
            );
            let pattern = refine::modelled(&self.relative);
            let unchanged = arrival.snr_db >= REFIT_SNR_DB
                && fitted.len() == pattern.len()
                && fitted
                    .iter()
                    .zip(pattern)
                    .all(|(a, b)| (a - b).abs() <= REFIT_PATTERN_CHANGE_SAMPLES);
            if unchanged {
                continue;
            }
            fitted.clear();
            fitted.extend_from_slice(pattern);
            // A learnt pulse holds `lead` samples before the arrival it times.
            let (filter, refiner, lead) = pulse_for(&self.filter, &mut self.refiner, &mut self.pulses, k);
            let mut refit = refiner.refine(filter, samples, arrival.sample - lead, &self.relative, &settings);
            self.refit_counts.count(&refit, false);
            // The pattern sits on a reflection: start again from the earlier path.
            if refit == Err(Refusal::EarlierPath) {
                let earlier = refiner.earlier_path_sample();
                refit = refiner.refine(filter, samples, earlier, &self.relative, &settings);
                self.refit_counts.count(&refit, true);
            }
            match refit {
                Ok(refined) => {
                    let sample = refined.sample + lead;
                    moved |= sample != arrival.sample;
                    arrival.sample = sample;
                    arrival.paths = refined.paths;
                    arrival.timing = Timing::Refined;
                    arrival.refusal = None;
                    arrival.refit_sigma_samples = Some(refined.sigma_samples);
                    arrival.precursor_sample = refined.precursor_sample.map(|p| p + lead);
                    let delays = &mut self.fitted_delays[k];
                    delays.clear();
                    delays.extend(refiner.fitted_delays().iter().map(|d| d + lead));
                }
                Err(why) => {
                    self.fitted_delays[k].clear();
                    // Its sigma changes: the fix must be solved again.
                    moved |= arrival.timing != Timing::RefitFailed;
                    arrival.timing = Timing::RefitFailed;
                    arrival.refusal = Some(why);
                    arrival.refit_sigma_samples = None;
                    arrival.precursor_sample = None;
                }
            }
        }
        moved
    }
}

/// Each speaker's learnt pulse (a pulse calibration), planned for the refinement.
struct LearntPulses {
    /// Per speaker, in play order.
    speakers: Vec<(MatchedFilter, PathRefiner)>,
    /// Samples each pulse holds before the arrival it times.
    lead: f64,
    /// The calibration's file and checksum, as records name it.
    name: std::sync::Arc<str>,
}

impl LearntPulses {
    /// `None` (the template then serves, and the log says why) when a pulse is unusable or the
    /// calibration's speakers are not the setup's: the config loader checks both first.
    fn new(setup: &Setup, file: &str, calibration: &PulseCalibration) -> Option<LearntPulses> {
        let names: Vec<&str> = setup.speakers.iter().map(|s| s.name.as_str()).collect();
        if let Err(e) = calibration.check(setup.sample_rate_hz, &names) {
            log::warn!("pulse calibration {file} not used: {e}");
            return None;
        }
        let (start, end) = (setup.chirp.start_hz, setup.chirp.end_hz);
        let speakers = calibration
            .speaker
            .iter()
            .map(|s| {
                let chirp = Chirp::received(&s.pulse, setup.fs(), start, end)?;
                // Only its kernels and fine block are used: the coarse stage's plan stays small.
                let filter = MatchedFilter::new(&chirp, 4 * chirp.len());
                let refiner = PathRefiner::new(&filter);
                Some((filter, refiner))
            })
            .collect::<Option<Vec<_>>>()?;
        let file_name = file.rsplit('/').next().unwrap_or(file);
        let name: std::sync::Arc<str> = format!("{file_name}#{}", calibration.checksum()).into();
        log::debug!("refining each speaker's chirps with its pulse from {name}");
        Some(LearntPulses {
            speakers,
            lead: calibration.lead_samples as f64,
            name,
        })
    }
}

/// Speaker `k`'s filter and refiner, and the samples its pulse leads the arrival by: its learnt
/// pulse's where there is one, the template's (no lead) otherwise.
fn pulse_for<'a>(
    template: &'a MatchedFilter,
    refiner: &'a mut PathRefiner,
    pulses: &'a mut Option<LearntPulses>,
    k: usize,
) -> (&'a MatchedFilter, &'a mut PathRefiner, f64) {
    match pulses {
        Some(p) => {
            let (filter, refiner) = &mut p.speakers[k];
            (filter, refiner, p.lead)
        }
        None => (template, refiner, 0.0),
    }
}

/// Into `relative`: the delays (samples) after the direct path of every path from `speaker_m`
/// to `receiver` in `tank`, sorted, paths closer than [`refine::MIN_SEPARATION_SAMPLES`] merged.
fn predict_pattern(
    tank: &Tank,
    speaker_m: [f64; 3],
    receiver: [f64; 3],
    samples_per_m: f64,
    paths: &mut Vec<propagation::Path>,
    relative: &mut Vec<f64>,
) {
    propagation::paths(tank, speaker_m, receiver, true, paths);
    let direct = paths[0].length_m;
    relative.clear();
    relative.extend(paths.iter().map(|p| (p.length_m - direct) * samples_per_m));
    relative.sort_by(f64::total_cmp);
    relative.dedup_by(|later, earlier| *later - *earlier < refine::MIN_SEPARATION_SAMPLES);
}

/// `p` moved to the nearest point at least [`PREDICTION_MARGIN_M`] inside `tank` (a fix on or
/// beyond a boundary would merge the boundary's image with the direct path), or `None` when it
/// is not finite.
fn inside(tank: &Tank, p: [f64; 3]) -> Option<[f64; 3]> {
    if !p.iter().all(|v| v.is_finite()) {
        return None;
    }
    let within = |v: f64, lo: f64, hi: f64| {
        let margin = PREDICTION_MARGIN_M.min((hi - lo) / 2.0);
        v.clamp(lo + margin, hi - margin)
    };
    let z = within(p[2], 0.0, tank.depth_m());
    let (x, y) = match tank {
        Tank::Cylinder { radius_m, .. } => {
            let r = p[0].hypot(p[1]);
            let limit = within(r, -radius_m, *radius_m);
            let scale = if r > limit { limit / r } else { 1.0 };
            (p[0] * scale, p[1] * scale)
        }
        Tank::Box { size_m, .. } => (
            within(p[0], -size_m[0] / 2.0, size_m[0] / 2.0),
            within(p[1], -size_m[1] / 2.0, size_m[1] / 2.0),
        ),
    };
    Some([x, y, z])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_keep_their_messages_and_their_codes_follow_the_variant() {
        let clipped = RejectReason::Clipped {
            speakers: vec!["S1".into(), "S3".into()],
            clipped_samples: 42,
        };
        assert_eq!(clipped.code(), "clipped");
        assert_eq!(
            clipped.to_string(),
            "the chirp(s) of S1, S3 clipped too hard to time (more than 200 samples at full scale around a \
             chirp; 42 clipped sample(s) in the recording) and the chirps left give no fix: lower the input gain"
        );
        let clock = RejectReason::from(InvalidHints::SampleClockPpm(2e5));
        assert_eq!(clock.code(), "invalid_hints");
        assert_eq!(
            clock.to_string(),
            "sample-clock error 200000 ppm is outside +-100000 ppm"
        );
        let start = RejectReason::from(InvalidHints::ExpectedStartS(f64::INFINITY));
        assert_eq!(
            start.to_string(),
            "expected transmission start inf s is outside +-3600 s"
        );
        let solver = RejectReason::from(Rejection::Degenerate);
        assert_eq!(solver.code(), "degenerate");
        assert_eq!(solver.to_string(), Rejection::Degenerate.to_string());
        let capture = NoSignalReason::Capture("no more frames".into());
        assert_eq!(
            (capture.code(), capture.to_string()),
            ("capture", "capture failed: no more frames".into())
        );
        let silent = NoSignalReason::from(arrivals::NoSignal::Silent);
        assert_eq!(
            (silent.code(), silent.to_string()),
            ("silent", "recording is silent".into())
        );
    }

    #[test]
    fn a_verdict_gives_a_reason_exactly_when_it_is_not_a_fix() {
        let no_signal = Verdict::NoSignal(arrivals::NoSignal::Silent.into());
        assert_eq!(no_signal.status(), Status::NoSignal);
        assert_eq!(no_signal.reason_code(), Some("silent"));
        assert_eq!(
            no_signal.reason().map(|r| r.to_string()).as_deref(),
            Some("recording is silent")
        );
        assert!(no_signal.fix().is_none() && no_signal.solution().is_none());
        let rejected = Verdict::Rejected {
            reason: Rejection::NonFinite.into(),
            attempt: None,
        };
        assert_eq!(
            (rejected.status(), rejected.reason_code()),
            (Status::Rejected, Some("non_finite"))
        );
    }
}
