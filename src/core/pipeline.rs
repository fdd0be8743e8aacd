//! Pipeline: one recording → one [`Outcome`], chaining matched filter → arrivals →
//! pseudoranges → solution, then `detection.refine_passes` times refine (each chirp re-fitted
//! with the reflections the tank predicts at the latest position; a later pass leaves a
//! well-heard chirp whose predicted paths barely moved) → pseudoranges → solution, with
//! buffers and FFT plans made once in [`Locator::new`].
//!
//! Input: mono samples (DC removed, see [`crate::core::capture`]) and [`LocateHints`].
//! Output: `Fix`, `NoSignal` (nothing heard: a valid answer) or `Rejected` (heard, but the
//! solution failed an integrity check), each with the per-speaker observations and, when not
//! a fix, the reason. [`Locator::locate_capture`] also rejects a fix whose chirps were clipped.

use crate::core::arrivals::{ArrivalDetector, Arrivals, LocateHints, SpeakerArrival};
use crate::core::capture::{CaptureInfo, CLIP_LEVEL};
use crate::core::geometry::Tank;
use crate::core::propagation::{self, Path};
use crate::core::pseudorange;
use crate::core::refine::{self, PathRefiner, RefineSettings};
use crate::core::setup::Setup;
use crate::core::signal::chirp::Chirp;
use crate::core::signal::matched_filter::MatchedFilter;
use crate::core::solution::{self, Measurement, Solution, SolverSettings};

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Fix,
    NoSignal,
    Rejected,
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
}

/// Samples checked for clipping on each side of a chirp used in a fix: the arrival detector
/// looks this far around the chirp (its fine window), and reflections follow within it.
const CLIP_GUARD_SAMPLES: usize = 64;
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

#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub status: Status,
    /// Why it is not a fix (human-readable, with the numbers).
    pub reason: Option<String>,
    /// Stable machine-readable reason, e.g. "gdop", "no_chirp".
    pub reason_code: Option<&'static str>,
    /// The solution of a fix; for a rejection, the attempt (for diagnostics only).
    pub solution: Option<Solution>,
    pub speakers: Vec<SpeakerObservation>,
    /// Coarse transmission start, seconds after the first sample, when a sequence was found.
    pub sequence_start_s: Option<f64>,
}

impl Outcome {
    /// An outcome in which no speaker was heard (or none could be looked for).
    pub fn unheard(setup: &Setup, status: Status, reason: String, code: &'static str) -> Outcome {
        Outcome {
            status,
            reason: Some(reason),
            reason_code: Some(code),
            solution: None,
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
                })
                .collect(),
            sequence_start_s: None,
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
    /// This recording's arrivals, refined in place.
    arrivals: Arrivals,
    paths: Vec<Path>,
    /// One speaker's predicted path delays after its direct path (samples).
    relative: Vec<f64>,
    /// Per speaker, the modelled delays its chirp was last fitted with in this recording.
    fitted_patterns: Vec<Vec<f64>>,
}

impl Locator {
    /// Plans for recordings of the configured window length.
    pub fn new(setup: &Setup) -> Locator {
        let chirp = Chirp::localization(setup);
        let max_samples = setup.window_samples();
        let filter = MatchedFilter::new(&chirp, max_samples);
        let detector = ArrivalDetector::new(setup, &filter);
        let refiner = PathRefiner::new(&filter);
        Locator {
            setup: setup.clone(),
            chirp,
            filter,
            detector,
            settings: SolverSettings::new(setup),
            measurements: Vec::with_capacity(setup.speakers.len()),
            refiner,
            arrivals: Arrivals {
                speakers: Vec::with_capacity(setup.speakers.len()),
                sequence_start_s: 0.0,
                noise_rms: 0.0,
            },
            paths: Vec::with_capacity(2 * refine::MAX_PATHS),
            relative: Vec::with_capacity(2 * refine::MAX_PATHS),
            fitted_patterns: vec![Vec::with_capacity(refine::MAX_PATHS); setup.speakers.len()],
        }
    }

    pub fn setup(&self) -> &Setup {
        &self.setup
    }

    /// [`Locator::locate`] for a recording from [`crate::core::capture::to_mono`]: a result is rejected
    /// (`clipped`, which outranks any other reason) when a heard chirp, or the samples around it,
    /// reached full scale, because a clipped chirp's correlation peak moves and its timing cannot
    /// be trusted. Clipping elsewhere (a knock between chirps) leaves a fix standing; the record
    /// still counts it.
    pub fn locate_capture(&mut self, samples: &[f32], capture: &CaptureInfo, hints: &LocateHints) -> Outcome {
        let mut outcome = self.locate(samples, hints);
        if outcome.status == Status::NoSignal || capture.clipped_samples == 0 {
            return outcome;
        }
        let chirp_len = self.chirp.len();
        let clipped: Vec<&str> = outcome
            .speakers
            .iter()
            .filter(|o| {
                o.arrival_sample.is_some_and(|arrival| {
                    let start = (arrival.floor().max(0.0) as usize).saturating_sub(CLIP_GUARD_SAMPLES);
                    let end = (start + chirp_len + 2 * CLIP_GUARD_SAMPLES).min(samples.len());
                    // The samples have their mean removed; clipping happened before that.
                    samples[start.min(end)..end]
                        .iter()
                        .any(|v| (v + capture.dc_offset).abs() >= CLIP_LEVEL)
                })
            })
            .map(|o| o.name.as_str())
            .collect();
        if clipped.is_empty() {
            return outcome;
        }
        let reason = format!(
            "the chirp(s) of {} reached full scale ({} clipped sample(s) in the recording): their timing cannot \
             be trusted; lower the input gain",
            clipped.join(", "),
            capture.clipped_samples
        );
        outcome.status = Status::Rejected;
        outcome.reason = Some(reason);
        outcome.reason_code = Some("clipped");
        outcome.speakers.iter_mut().for_each(|o| o.used = false);
        outcome
    }

    /// Locates one recording. A recording longer than any before re-plans the buffers once.
    pub fn locate(&mut self, samples: &[f32], hints: &LocateHints) -> Outcome {
        if samples.len() > self.filter.max_samples() {
            log::info!("re-planning the matched filter for {} samples", samples.len());
            self.filter = MatchedFilter::new(&self.chirp, samples.len());
            self.detector = ArrivalDetector::new(&self.setup, &self.filter);
        }
        let setup = &self.setup;
        let unheard = |status, reason, code| Outcome::unheard(setup, status, reason, code);
        // Out-of-range hints overflow the detector's sample arithmetic; refuse them here.
        if !(hints.sample_clock_ppm.is_finite() && hints.sample_clock_ppm.abs() <= MAX_SAMPLE_CLOCK_PPM) {
            let reason = format!(
                "sample-clock error {} ppm is outside +-{MAX_SAMPLE_CLOCK_PPM} ppm",
                hints.sample_clock_ppm
            );
            return unheard(Status::Rejected, reason, "invalid_hints");
        }
        if !(hints.expected_start_s.is_finite() && hints.expected_start_s.abs() <= MAX_EXPECTED_START_S) {
            let reason = format!(
                "expected transmission start {} s is outside +-{MAX_EXPECTED_START_S} s",
                hints.expected_start_s
            );
            return unheard(Status::Rejected, reason, "invalid_hints");
        }
        let arrivals = match self.detector.detect(&mut self.filter, samples, hints) {
            Ok(a) => a,
            Err(e) => {
                let code = match e {
                    crate::core::arrivals::NoSignal::Silent => "silent",
                    crate::core::arrivals::NoSignal::TooShort { .. } => "too_short",
                    crate::core::arrivals::NoSignal::NoChirp { .. } => "no_chirp",
                };
                return unheard(Status::NoSignal, e.to_string(), code);
            }
        };
        self.arrivals.clone_from(arrivals);
        self.fitted_patterns.iter_mut().for_each(Vec::clear);
        let mut solved = self.solve(hints);
        for _ in 0..self.setup.detection.refine_passes {
            let Some(attempt) = solved.as_ref().map_or_else(|r| r.attempt.as_ref(), Some) else {
                break;
            };
            let position = attempt.position_m;
            if !self.refine(samples, hints, position) {
                break;
            }
            solved = self.solve(hints);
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
                },
                SpeakerArrival::Missing { peak_snr_db } => SpeakerObservation {
                    name,
                    arrival_sample: None,
                    pseudorange_m: None,
                    snr_db: *peak_snr_db,
                    residual_m: None,
                    used: false,
                    paths: None,
                },
            })
            .collect();
        let sequence_start_s = Some(arrivals.sequence_start_s);
        let (status, reason, reason_code, solution) = match solved {
            Ok(s) => (Status::Fix, None, None, Some(s)),
            Err(rejected) => (
                Status::Rejected,
                Some(rejected.reason.to_string()),
                Some(rejected.reason.code()),
                rejected.attempt,
            ),
        };
        if let Some(s) = &solution {
            for (k, m) in self.measurements.iter().enumerate() {
                speakers[m.speaker].residual_m = s.residuals_m.get(k).copied();
                speakers[m.speaker].used = status == Status::Fix && s.used.get(k).copied().unwrap_or(false);
            }
        }
        Outcome {
            status,
            reason,
            reason_code,
            solution,
            speakers,
            sequence_start_s,
        }
    }

    /// Pseudoranges from the current arrivals, and the solution.
    #[allow(clippy::result_large_err)] // as `solution::solve`: once per pass, never stored
    fn solve(&mut self, hints: &LocateHints) -> Result<Solution, solution::Rejected> {
        pseudorange::measurements(&self.setup, hints, &self.arrivals, &mut self.measurements);
        solution::solve(&self.settings, &self.measurements)
    }

    /// Refits every heard chirp with the paths the tank predicts for a receiver at `position`
    /// (brought inside the tank first); false when no arrival moved.
    fn refine(&mut self, samples: &[f32], hints: &LocateHints, position: [f64; 3]) -> bool {
        let Some(receiver) = inside(&self.setup.tank, position) else {
            return false;
        };
        let samples_per_m = self.setup.fs() * (1.0 + hints.sample_clock_ppm * 1e-6) / self.setup.sound_speed_m_s;
        let settings = RefineSettings {
            first_path_fraction: self.setup.detection.first_path_fraction,
            path_threshold: f64::from(self.arrivals.noise_rms) * 10f64.powf(self.setup.detection.threshold_db / 20.0),
        };
        let mut moved = false;
        let chirps = self.setup.speakers.iter().zip(self.arrivals.speakers.iter_mut());
        for ((speaker, arrival), fitted) in chirps.zip(&mut self.fitted_patterns) {
            // A chirp heard as one path has no reflection to separate: its first estimate is the
            // single-path fit already, and a model with reflections that are not there only adds
            // phantom paths to trade energy with it.
            let SpeakerArrival::Heard(arrival) = arrival else {
                continue;
            };
            if arrival.paths < 2 {
                continue;
            }
            propagation::paths(&self.setup.tank, speaker.position_m, receiver, true, &mut self.paths);
            let direct = self.paths[0].length_m;
            self.relative.clear();
            self.relative
                .extend(self.paths.iter().map(|p| (p.length_m - direct) * samples_per_m));
            self.relative.sort_by(f64::total_cmp);
            self.relative
                .dedup_by(|later, earlier| *later - *earlier < refine::MIN_SEPARATION_SAMPLES);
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
            if let Some(refined) = self
                .refiner
                .refine(&self.filter, samples, arrival.sample, &self.relative, &settings)
            {
                moved |= refined.sample != arrival.sample;
                arrival.sample = refined.sample;
                arrival.paths = refined.paths;
            }
        }
        moved
    }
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
