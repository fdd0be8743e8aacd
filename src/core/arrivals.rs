//! Arrivals: correlation → each speaker's direct-path arrival, to a fraction of a sample.
//!
//! Input: the recording and its [`MatchedFilter`]; the protocol (speakers in play order,
//! first-chirp time and stagger) and detection settings; hints (where the transmission is
//! expected, the receiver's sample-clock error).
//! Output: [`Arrivals`]: for each speaker either `Heard` (fractional sample where its direct
//! chirp starts, post-correlation SNR, paths resolved) or `Missing` — never a substitute.
//!
//! 1. *Sequence*: only envelope peaks shaped like a received chirp count (a main lobe standing
//!    `MIN_PEAK_CREST` above the envelope around it: a click, step or onset spreads over the
//!    template instead). A comb with one slot per speaker, each as wide as the flight times the
//!    tank allows that speaker, is tried at every start in the window where some peak enters a
//!    slot; the alignment that hears the most chirps (then has the most energy) wins, wherever
//!    it starts: the hints do not decide it. When another alignment, whole slots away, takes the
//!    very same chirps (an end speaker silent), the labels are unknown: every speaker is
//!    `Missing` and `alignments` says how many fit.
//! 2. *Paths*: around each detected chirp, the full-rate analytic correlation (one FFT block,
//!    [`FineBlock`], at baseband) is decomposed into up to `max_paths` delayed copies of the
//!    known path kernel (RELAX: add the strongest
//!    residual peak, then re-estimate every path with the others removed). Modelling whole paths
//!    removes the strong path's side lobes (−13 dB, ~19 samples early) and separates the surface
//!    and wall images (5–30 samples late, often stronger) from the direct path.
//! 3. *First arrival*: the earliest path of at least `first_path_fraction` of the strongest one
//!    and above the detection threshold.

use multiversion::multiversion;
use num_complex::{Complex32, Complex64};

use crate::core::geometry::Tank;
use crate::core::refine::Refusal;
use crate::core::setup::Setup;
use crate::core::signal::fine_block::FineBlock;
use crate::core::signal::matched_filter::MatchedFilter;
use crate::core::signal::split::SplitComplex;
use crate::core::solution::{DepthMeasurement, PreviousFix};

/// Full-rate samples searched before the coarse peak for an earlier (direct) path.
const LOOKBACK_SAMPLES: i64 = 56;
/// Full-rate samples kept after the coarse peak.
const LOOKAHEAD_SAMPLES: i64 = 64;
/// Coarse samples of slack on each side of a slot (sample-clock error over the sequence).
const SLOT_TOLERANCE: usize = 2;
/// Refinement sweeps over all paths after each new path, at most, and the largest delay
/// change (samples) at which the paths count as settled.
const RELAX_MAX_SWEEPS: usize = 40;
const RELAX_CONVERGED_SAMPLES: f64 = 0.005;
/// Paths closer than this (samples) are one path.
const MIN_PATH_SEPARATION: f64 = 1.5;
/// The noise median is taken over every this many coarse envelope samples: neighbours are
/// correlated (a 4 kHz band sampled at 6 kHz), and a quarter of a window's 15000 still puts
/// the median within about 1 % (in a quarter of the time).
const NOISE_MEDIAN_STRIDE: usize = 4;
/// Rayleigh noise: rms / median of the envelope.
const RAYLEIGH_RMS_PER_MEDIAN: f32 = 1.201_122_4;
/// A peak's power over the mean envelope power around it, at least, for it to count as a chirp
/// (see `chirp_shaped_peaks`): around = within a template length on each side, less the main
/// lobe (`MAIN_LOBE_HALF_WIDTH` coarse samples each side; the chirp's band is 4 kHz wide, and
/// speaker and microphone resonances can narrow it to about half). A click, step or onset
/// spreads its correlation over the template, for a ratio of 1-3; a burst of noise louder than
/// the window's median gives Rayleigh peaks, P(ratio > X) = e^-X per peak. Received chirps in
/// the simulator, through two resonances of +-8 dB, stay above 14 at 0 dB SNR (pre-correlation)
/// and above 24 at 3 dB.
const MIN_PEAK_CREST: f64 = 8.0;
const MAIN_LOBE_HALF_WIDTH: usize = 3;
/// How much farther than the tank's farthest point (m) a slot reaches: where the direct path
/// is faint its reflections, up to this much longer, are what the slot holds.
const REFLECTION_SLACK_M: f64 = 1.5;

/// Where the transmission should be, how the receiver's sample clock runs, and what else the
/// caller measured of the receiver this cycle (a depth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocateHints {
    /// Expected transmission start, seconds after the first sample (the daemon's clock
    /// estimate; the arrivals stage searches the whole window whatever it says).
    pub expected_start_s: f64,
    /// Receiver sample-clock error (positive: more samples per second than nominal).
    pub sample_clock_ppm: f64,
    /// 1-sigma of `sample_clock_ppm` (ppm): the solver fits the error within it; 0 takes
    /// `sample_clock_ppm` as exact.
    pub sample_clock_sigma_ppm: f64,
    /// The receiver's z (m above the floor) from a depth gauge, with its 1-sigma: the solver
    /// takes it as one more observation, so three speakers give a fix (`depth_aided`).
    pub depth: Option<DepthMeasurement>,
    /// Where the receiver was last fixed and how far from there it can be now: settles which of
    /// two solutions that both fit (four speakers, both inside the tank) is the fix.
    pub previous_fix: Option<PreviousFix>,
}

impl LocateHints {
    /// The configured expectation: the transmission starts `capture.pre_roll_s` into the window.
    pub fn from_setup(setup: &Setup) -> LocateHints {
        LocateHints {
            expected_start_s: setup.capture.pre_roll_s,
            sample_clock_ppm: 0.0,
            sample_clock_sigma_ppm: setup.solver.sample_clock_sigma_ppm,
            depth: None,
            previous_fix: None,
        }
    }
}

/// One speaker's direct-path arrival.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrival {
    /// Fractional recording sample where the direct-path chirp starts.
    pub sample: f64,
    /// Post-correlation SNR of the direct path (dB, power).
    pub snr_db: f64,
    /// Paths resolved in this chirp (direct + reflections).
    pub paths: usize,
    /// Where the strongest path starts (often a reflection).
    pub strongest_sample: f64,
    /// How `sample` was found, which says how far it can be trusted.
    pub timing: Timing,
    /// Why the last refit was not kept, when it was not ([`Timing::RefitFailed`]).
    pub refusal: Option<Refusal>,
    /// The kept refit's Cramér–Rao bound of `sample` (samples), with every path it fitted
    /// ([`crate::core::refine::Refined::sigma_samples`]); `None` unless [`Timing::Refined`].
    pub refit_sigma_samples: Option<f64>,
    /// The kept refit's [`crate::core::refine::Refined::precursor_sample`].
    pub precursor_sample: Option<f64>,
}

/// How an arrival's time was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    /// Peeled off the matched filter's output path by path (this stage); no refit tried.
    FirstEstimate,
    /// Refit with the reflections the tank predicts at a fix ([`crate::core::refine`]).
    Refined,
    /// A refit with the predicted reflections was not kept ([`Arrival::refusal`] says why), so
    /// the first estimate (or an earlier pass's refit) stands. On the simulator with every rig
    /// effect such arrivals are off by 0.53-0.56 m rms, mostly late: a reflection taken for the
    /// direct path ([`crate::core::pseudorange::REFIT_FAILED_SIGMA_M`]).
    RefitFailed,
}

impl Timing {
    /// The name records use.
    pub fn code(self) -> &'static str {
        match self {
            Timing::FirstEstimate => "first_estimate",
            Timing::Refined => "refined",
            Timing::RefitFailed => "refit_failed",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SpeakerArrival {
    Heard(Arrival),
    /// Nothing above the threshold in this speaker's slot; `peak_snr_db` is the best seen there.
    Missing {
        peak_snr_db: f64,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Arrivals {
    pub speakers: Vec<SpeakerArrival>,
    /// Coarse estimate of the transmission start, seconds after the first sample.
    pub sequence_start_s: f64,
    /// Noise rms of the fine correlation (the unit of every SNR here).
    pub noise_rms: f32,
    /// Alignments of the sequence that explain the chirps heard equally well: more than one
    /// when an end speaker is silent and the same chirps fit one or more slots earlier or later.
    /// Then which speaker played which chirp is unknown, and every speaker is `Missing`.
    pub alignments: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoSignal {
    #[error("recording is silent")]
    Silent,
    #[error("recording too short: {samples} samples, a sequence needs {needed}")]
    TooShort { samples: usize, needed: usize },
    #[error("no chirp stands {threshold_db} dB above the noise (best {best_snr_db:.1} dB)")]
    NoChirp { threshold_db: f64, best_snr_db: f64 },
}

impl NoSignal {
    /// Stable machine-readable name of the reason (the record's `reason_code`).
    pub fn code(&self) -> &'static str {
        match self {
            NoSignal::Silent => "silent",
            NoSignal::TooShort { .. } => "too_short",
            NoSignal::NoChirp { .. } => "no_chirp",
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Path {
    delay: f64,
    amplitude: Complex32,
}

/// Finds arrivals; owns every buffer it needs, sized once.
pub struct ArrivalDetector {
    fs: f64,
    first_chirp_s: f64,
    stagger_s: f64,
    speakers: usize,
    threshold_db: f64,
    first_path_fraction: f32,
    max_paths: usize,
    /// Per speaker, the nearest and farthest its chirp can have travelled when it arrives (m):
    /// the nearest and farthest point of the tank (with its margin), the farthest widened by
    /// `REFLECTION_SLACK_M` for a reflection that must stand in for a faint direct path and
    /// capped by `detection.max_range_m`; over `sound_speed_m_s`, the flight-time slots.
    flight_m: Vec<(f64, f64)>,
    sound_speed_m_s: f64,
    sorted: Vec<f32>,
    /// Running sum of the squared envelope: `energy[i]` = Σ envelope[..i]².
    energy: Vec<f64>,
    /// The envelope's peaks above the threshold that have a chirp's shape: (coarse index,
    /// envelope), by index.
    peaks: Vec<(usize, f32)>,
    /// Per speaker, the first and last coarse sample of its slot after an alignment's start.
    slots: Vec<(i64, i64)>,
    /// The peak each slot takes under the alignment being scored, and under the best one.
    chosen: Vec<Option<(usize, f32)>>,
    best_chosen: Vec<Option<(usize, f32)>>,
    /// Label shifts (in slots) of the other alignments that explain the best one's peaks.
    shifts: Vec<i64>,
    /// The last recording's coarse threshold and winning alignment's start (coarse samples).
    coarse_threshold: f32,
    best_start: i64,
    /// The fine correlation around a chirp, by FFT.
    block: FineBlock,
    resolver: PathResolver,
    result: Arrivals,
}

/// How one alignment of the sequence explains the peaks: chirps heard, then their summed
/// envelope.
#[derive(Debug, Clone, Copy, PartialEq)]
struct AlignmentScore {
    start: i64,
    heard: usize,
    sum: f32,
}

impl AlignmentScore {
    /// More chirps heard, then more energy, then the earlier start (so the choice is
    /// deterministic).
    fn beats(&self, other: &AlignmentScore) -> bool {
        self.heard > other.heard
            || (self.heard == other.heard
                && (self.sum > other.sum || (self.sum == other.sum && self.start < other.start)))
    }
}

impl ArrivalDetector {
    /// A detector for the recordings `mf` was planned for.
    pub fn new(setup: &Setup, mf: &MatchedFilter) -> ArrivalDetector {
        let coarse = mf.max_samples().div_ceil(mf.decimation());
        let fine = (LOOKBACK_SAMPLES + LOOKAHEAD_SAMPLES) as usize + 1;
        let n = setup.speakers.len();
        let flight_m = setup
            .speakers
            .iter()
            .map(|s| {
                let (nearest, farthest) = range_to_tank(&setup.tank, s.position_m);
                let latest = (farthest + REFLECTION_SLACK_M).min(setup.detection.max_range_m);
                (nearest.min(latest), latest)
            })
            .collect();
        ArrivalDetector {
            fs: setup.fs(),
            first_chirp_s: setup.sequence.first_chirp_s,
            stagger_s: setup.sequence.stagger_s,
            speakers: n,
            threshold_db: setup.detection.threshold_db,
            first_path_fraction: setup.detection.first_path_fraction as f32,
            max_paths: setup.detection.max_paths,
            flight_m,
            sound_speed_m_s: setup.sound_speed_m_s,
            sorted: Vec::with_capacity(coarse),
            energy: Vec::with_capacity(coarse + 1),
            peaks: Vec::with_capacity(coarse / 8),
            slots: Vec::with_capacity(n),
            chosen: vec![None; n],
            best_chosen: vec![None; n],
            shifts: Vec::with_capacity(2 * n),
            coarse_threshold: f32::INFINITY,
            best_start: 0,
            block: mf.arrival_block(fine),
            resolver: PathResolver::new(setup.detection.max_paths, fine),
            result: Arrivals {
                speakers: Vec::with_capacity(n),
                sequence_start_s: 0.0,
                noise_rms: 0.0,
                alignments: 0,
            },
        }
    }

    /// The speed the flight-time slots are reckoned at from now on (m/s, positive).
    pub fn set_sound_speed_m_s(&mut self, sound_speed_m_s: f64) {
        self.sound_speed_m_s = sound_speed_m_s;
    }

    /// Finds every speaker's arrival in `x`.
    pub fn detect(&mut self, mf: &mut MatchedFilter, x: &[f32], hints: &LocateHints) -> Result<&Arrivals, NoSignal> {
        // Until this recording's search is done, there is none to show.
        self.best_start = i64::MIN;
        self.peaks.clear();
        self.coarse_threshold = f32::INFINITY;
        let d = mf.decimation();
        let fs = self.fs * (1.0 + hints.sample_clock_ppm * 1e-6);
        let coarse_rate = fs / d as f64;
        let needed = (mf.template_len() + 2 * d).max(64);
        if x.len() < needed {
            return Err(NoSignal::TooShort {
                samples: x.len(),
                needed,
            });
        }
        if x.iter().all(|&v| v == 0.0) {
            return Err(NoSignal::Silent);
        }
        mf.coarse(x);
        let mf: &MatchedFilter = mf;
        let envelope = mf.envelope();
        let coarse_noise = median(envelope, NOISE_MEDIAN_STRIDE, &mut self.sorted) * RAYLEIGH_RMS_PER_MEDIAN;
        if coarse_noise.is_nan() || coarse_noise <= 0.0 {
            return Err(NoSignal::Silent);
        }
        let threshold = coarse_noise * db_to_amplitude(self.threshold_db);
        let reach = mf.template_len().div_ceil(d);
        chirp_shaped_peaks(envelope, threshold, reach, &mut self.energy, &mut self.peaks);
        self.coarse_threshold = threshold;
        if self.peaks.is_empty() {
            let peak = envelope.iter().fold(0.0f32, |m, &v| m.max(v));
            return Err(NoSignal::NoChirp {
                threshold_db: self.threshold_db,
                best_snr_db: amplitude_to_db(peak / coarse_noise),
            });
        }
        self.slots.clear();
        self.slots
            .extend(self.flight_m.iter().enumerate().map(|(k, &(nearest, farthest))| {
                let played = self.first_chirp_s + k as f64 * self.stagger_s;
                let (earliest, latest) = (nearest / self.sound_speed_m_s, farthest / self.sound_speed_m_s);
                (
                    ((played + earliest) * coarse_rate).floor() as i64 - SLOT_TOLERANCE as i64,
                    ((played + latest) * coarse_rate).ceil() as i64 + SLOT_TOLERANCE as i64,
                )
            }));

        // Every alignment that puts some peak on the last sample of some slot: the score only
        // changes where a peak enters or leaves a slot, and the best set of peaks is held over
        // a range of starts whose first one is such an entry.
        let (peaks, slots) = (&self.peaks, &self.slots);
        let candidates = || {
            peaks
                .iter()
                .flat_map(move |&(i, _)| slots.iter().map(move |&(_, last)| i as i64 - last))
        };
        let mut best: Option<AlignmentScore> = None;
        for start in candidates() {
            let (heard, sum) = score(peaks, slots, start, &mut self.chosen);
            let s = AlignmentScore { start, heard, sum };
            if best.is_none_or(|b| s.beats(&b)) {
                best = Some(s);
                self.best_chosen.copy_from_slice(&self.chosen);
            }
        }
        let Some(best) = best else {
            unreachable!("a peak gives at least one alignment")
        };
        // The same chirps under other labels (an end speaker silent, the sequence one stagger
        // earlier or later): nothing tells which alignment is the true one.
        self.shifts.clear();
        for start in candidates() {
            let (heard, sum) = score(peaks, slots, start, &mut self.chosen);
            if heard == best.heard && sum == best.sum {
                if let Some(shift) = relabelling(&self.chosen, &self.best_chosen) {
                    if !self.shifts.contains(&shift) {
                        self.shifts.push(shift);
                    }
                }
            }
        }
        let alignments = 1 + self.shifts.len();
        self.best_start = best.start;

        let noise_rms = mf.fine_noise_from_coarse(coarse_noise);
        let path_threshold = noise_rms * db_to_amplitude(self.threshold_db);
        let kernel_peak = mf.kernel_peak();
        let start = best.start;
        self.result.speakers.clear();
        self.result.sequence_start_s = start as f64 / coarse_rate;
        self.result.noise_rms = noise_rms;
        self.result.alignments = alignments;
        for k in 0..self.speakers {
            let (first, last) = self.slots[k];
            let lo = (start + first).clamp(0, envelope.len() as i64) as usize;
            let hi = ((start + last + 1).max(0) as usize).min(envelope.len());
            let slot_peak = envelope[lo..hi.max(lo)].iter().fold(0.0f32, |m, &v| m.max(v));
            let missing = SpeakerArrival::Missing {
                peak_snr_db: amplitude_to_db(slot_peak / coarse_noise),
            };
            let Some(peak) = self.best_chosen[k].filter(|_| alignments == 1) else {
                self.result.speakers.push(missing);
                continue;
            };
            // The first significant peak: a reflection far behind the direct path can be the
            // strongest in the slot (a focused far-wall echo), so anchor on the earliest peak.
            let significant = threshold.max(self.first_path_fraction * peak.1);
            let anchor = (lo..=peak.0)
                .find(|&i| {
                    envelope[i] >= significant
                        && (i == 0 || envelope[i] >= envelope[i - 1])
                        && envelope.get(i + 1).is_none_or(|&next| envelope[i] >= next)
                })
                .unwrap_or(peak.0);
            let first_lag = (anchor * d) as i64 - LOOKBACK_SAMPLES;
            self.block.compute(x, first_lag);
            let resolver = &mut self.resolver;
            let window = self.block.values();
            let arrival =
                resolve_paths(resolver, mf, window, first_lag, self.max_paths, path_threshold).and_then(|()| {
                    let paths = &mut resolver.paths;
                    let strongest = paths.iter().fold(0.0f32, |m, p| m.max(p.amplitude.norm()));
                    paths.sort_by(|a, b| a.delay.total_cmp(&b.delay));
                    let direct = paths
                        .iter()
                        .find(|p| p.amplitude.norm() >= self.first_path_fraction * strongest)?;
                    let strongest_sample = paths.iter().find(|p| p.amplitude.norm() == strongest)?.delay;
                    Some(Arrival {
                        sample: direct.delay,
                        snr_db: amplitude_to_db(direct.amplitude.norm() * kernel_peak / noise_rms),
                        paths: paths.len(),
                        strongest_sample,
                        timing: Timing::FirstEstimate,
                        refusal: None,
                        refit_sigma_samples: None,
                        precursor_sample: None,
                    })
                });
            self.result.speakers.push(match arrival {
                Some(a) => SpeakerArrival::Heard(a),
                None => missing,
            });
        }
        Ok(&self.result)
    }
}

/// How [`ArrivalDetector::detect`] read the coarse envelope of its last recording: what
/// `fishloc plot` draws of the sequence search. Indices are coarse envelope samples.
#[derive(Debug, Clone)]
pub struct SequenceSearch<'a> {
    /// The detection threshold on the coarse envelope (infinite when the recording was too
    /// short or silent to have one).
    pub threshold: f32,
    /// Peaks above it shaped like a chirp (index, envelope), by index: the only candidates.
    pub chirp_shaped: &'a [(usize, f32)],
    /// Per speaker, its slot under the winning alignment; empty when no peak was chirp-shaped.
    pub slots: Vec<SearchedSlot>,
}

/// One speaker's slot of [`SequenceSearch`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchedSlot {
    /// The slot's first and last coarse sample.
    pub first: i64,
    pub last: i64,
    /// The peak (index, envelope) it took there, if any.
    pub taken: Option<(usize, f32)>,
}

impl ArrivalDetector {
    /// What the last [`ArrivalDetector::detect`] made of the sequence (for plots; allocates).
    pub fn sequence_search(&self) -> SequenceSearch<'_> {
        let slots = if self.best_start == i64::MIN {
            Vec::new()
        } else {
            self.slots
                .iter()
                .zip(&self.best_chosen)
                .map(|(&(first, last), &taken)| SearchedSlot {
                    first: self.best_start + first,
                    last: self.best_start + last,
                    taken,
                })
                .collect()
        };
        SequenceSearch {
            threshold: self.coarse_threshold,
            chirp_shaped: &self.peaks,
            slots,
        }
    }
}

/// The peaks of `envelope` above `threshold` shaped like a chirp's correlation, into `peaks`.
/// A received chirp, whatever the speaker and microphone did to its spectrum, compresses into
/// a main lobe a few coarse samples wide (with its reflections, a few such lobes); a click, a
/// step or a burst of noise does not match the sweep, and its correlation spreads over the
/// template's length. The test is the crest factor of the envelope over the template's reach
/// on each side: the peak's power over the mean power there (`energy` holds the running sums).
fn chirp_shaped_peaks(
    envelope: &[f32],
    threshold: f32,
    reach: usize,
    energy: &mut Vec<f64>,
    peaks: &mut Vec<(usize, f32)>,
) {
    energy.clear();
    energy.push(0.0);
    let mut sum = 0.0f64;
    energy.extend(envelope.iter().map(|&v| {
        sum += f64::from(v) * f64::from(v);
        sum
    }));
    peaks.clear();
    let n = envelope.len();
    for (i, &v) in envelope.iter().enumerate() {
        if v < threshold || (i > 0 && envelope[i - 1] > v) || (i + 1 < n && envelope[i + 1] >= v) {
            continue;
        }
        let (lo, hi) = (i.saturating_sub(reach), (i + reach + 1).min(n));
        let (lobe_lo, lobe_hi) = (
            i.saturating_sub(MAIN_LOBE_HALF_WIDTH),
            (i + MAIN_LOBE_HALF_WIDTH + 1).min(n),
        );
        let around = (energy[hi] - energy[lo]) - (energy[lobe_hi] - energy[lobe_lo]);
        let mean = around / ((hi - lo) - (lobe_hi - lobe_lo)).max(1) as f64;
        if f64::from(v) * f64::from(v) >= MIN_PEAK_CREST * mean {
            peaks.push((i, v));
        }
    }
}

/// Scores the alignment starting at coarse sample `start`: each slot takes its strongest
/// peak (into `chosen`); returns the chirps heard and their summed envelope.
fn score(
    peaks: &[(usize, f32)],
    slots: &[(i64, i64)],
    start: i64,
    chosen: &mut [Option<(usize, f32)>],
) -> (usize, f32) {
    let (mut heard, mut sum) = (0, 0.0f32);
    for (slot, &(first, last)) in chosen.iter_mut().zip(slots) {
        let (lo, hi) = (start + first, start + last);
        let from = peaks.partition_point(|&(i, _)| (i as i64) < lo);
        *slot = peaks[from..].iter().take_while(|&&(i, _)| i as i64 <= hi).fold(
            None,
            |b: Option<(usize, f32)>, &(i, v)| {
                if b.is_none_or(|(_, bv)| v > bv) {
                    Some((i, v))
                } else {
                    b
                }
            },
        );
        if let Some((_, v)) = *slot {
            heard += 1;
            sum += v;
        }
    }
    (heard, sum)
}

/// How many slots later alignment `a` labels the same peaks as alignment `b` does, when it
/// takes exactly the same peaks under other labels.
fn relabelling(a: &[Option<(usize, f32)>], b: &[Option<(usize, f32)>]) -> Option<i64> {
    let mut x = a.iter().enumerate().filter_map(|(k, p)| p.map(|p| (k as i64, p.0)));
    let mut y = b.iter().enumerate().filter_map(|(k, p)| p.map(|p| (k as i64, p.0)));
    let mut shift = None;
    loop {
        match (x.next(), y.next()) {
            (None, None) => return shift.filter(|&s| s != 0),
            (Some((ka, pa)), Some((kb, pb))) if pa == pb && shift.is_none_or(|s| s == ka - kb) => shift = Some(ka - kb),
            _ => return None,
        }
    }
}
/// RELAX decomposition of a fine-correlation window into delayed copies of the path kernel,
/// with every buffer made once. Each path's contribution to the window is kept, and the
/// residual (the window less every contribution), so that re-estimating one path costs one
/// kernel row and two passes over the window.
struct PathResolver {
    paths: Vec<Path>,
    contributions: Vec<SplitComplex>,
    residual: SplitComplex,
    kernel: SplitComplex,
    /// The residual with the path being fitted added back.
    with_own: SplitComplex,
}

impl PathResolver {
    fn new(max_paths: usize, window: usize) -> PathResolver {
        PathResolver {
            paths: Vec::with_capacity(max_paths),
            contributions: vec![SplitComplex::zeros(window); max_paths],
            residual: SplitComplex::zeros(window),
            kernel: SplitComplex::zeros(window),
            with_own: SplitComplex::zeros(window),
        }
    }

    /// Sets path `j` to `delay` with its least-squares amplitude against the residual with
    /// path j's own contribution added back, updating the contribution and the residual.
    #[inline(always)]
    fn fit(&mut self, mf: &MatchedFilter, j: usize, first_lag: i64, delay: f64) {
        mf.kernel_row(first_lag as f64 - delay, &mut self.kernel);
        let own = &mut self.contributions[j];
        let (num, den) = project(&self.residual, own, &self.kernel, &mut self.with_own);
        let a = if den > 0.0 { num / den } else { Complex32::new(0.0, 0.0) };
        let (r, k) = (&mut self.residual, &self.kernel);
        let lanes = r.re.iter_mut().zip(&mut r.im).zip(own.re.iter_mut().zip(&mut own.im));
        for (((r_re, r_im), (c_re, c_im)), (k_re, k_im)) in lanes.zip(k.re.iter().zip(&k.im)) {
            let (new_re, new_im) = (a.re * k_re - a.im * k_im, a.re * k_im + a.im * k_re);
            *r_re -= new_re - *c_re;
            *r_im -= new_im - *c_im;
            (*c_re, *c_im) = (new_re, new_im);
        }
        self.paths[j] = Path { delay, amplitude: a };
    }

    #[inline(always)]
    fn remove_last(&mut self) {
        if self.paths.pop().is_some() {
            let (r, c) = (&mut self.residual, &self.contributions[self.paths.len()]);
            r.re.iter_mut().zip(&c.re).for_each(|(r, c)| *r += c);
            r.im.iter_mut().zip(&c.im).for_each(|(r, c)| *r += c);
        }
    }
}

/// Decomposes `window` (fine correlation at lags `first_lag..`) into at most `max_paths` paths
/// stronger than `threshold`, left in `this.paths`; `None` when not even one is. Compiled also
/// for AVX2 and chosen at run time where the CPU has it (RELAX's loops over the window, inlined
/// here, take twice the vector width; the ARM1176 and other CPUs take the portable build).
#[multiversion(targets("x86_64+avx2"))]
fn resolve_paths(
    this: &mut PathResolver,
    mf: &MatchedFilter,
    window: &[Complex64],
    first_lag: i64,
    max_paths: usize,
    threshold: f32,
) -> Option<()> {
    this.paths.clear();
    let residual = &mut this.residual;
    for ((re, im), v) in residual.re.iter_mut().zip(&mut residual.im).zip(window) {
        (*re, *im) = (v.re as f32, v.im as f32);
    }
    let kernel_peak = mf.kernel_peak();
    while this.paths.len() < max_paths.min(this.contributions.len()) {
        let Some(delay) = residual_peak(&this.residual, None, first_lag, None) else {
            break;
        };
        if this.paths.iter().any(|p| (p.delay - delay).abs() < MIN_PATH_SEPARATION) {
            break;
        }
        let j = this.paths.len();
        this.contributions[j].fill_zero();
        this.paths.push(Path {
            delay,
            amplitude: Complex32::new(0.0, 0.0),
        });
        this.fit(mf, j, first_lag, delay);
        if this.paths[j].amplitude.norm() * kernel_peak < threshold {
            this.remove_last();
            break;
        }
        for _ in 0..RELAX_MAX_SWEEPS {
            let mut largest_move = 0.0f64;
            for j in 0..this.paths.len() {
                let old = this.paths[j].delay;
                let own = Some(&this.contributions[j]);
                if let Some(delay) = residual_peak(&this.residual, own, first_lag, Some(old)) {
                    this.fit(mf, j, first_lag, delay);
                    largest_move = largest_move.max((delay - old).abs());
                }
            }
            if largest_move < RELAX_CONVERGED_SAMPLES {
                break;
            }
        }
        // Two paths that converged onto one another are one path.
        if this.paths.iter().enumerate().any(|(i, p)| {
            this.paths[..i]
                .iter()
                .any(|q| (q.delay - p.delay).abs() < MIN_PATH_SEPARATION)
        }) {
            this.remove_last();
            break;
        }
    }
    (!this.paths.is_empty()).then_some(())
}

/// (Σ v·conj(k), Σ |k|²) for v = r + c (into `v`), each sum a few real dot products: a
/// shape the compiler vectorises, where one loop over all the sums it does not.
#[inline(always)]
fn project(r: &SplitComplex, c: &SplitComplex, k: &SplitComplex, v: &mut SplitComplex) -> (Complex32, f32) {
    for (v, (r, c)) in v.re.iter_mut().zip(r.re.iter().zip(&c.re)) {
        *v = r + c;
    }
    for (v, (r, c)) in v.im.iter_mut().zip(r.im.iter().zip(&c.im)) {
        *v = r + c;
    }
    let num = Complex32::new(
        dot(&v.re, &k.re) + dot(&v.im, &k.im),
        dot(&v.im, &k.re) - dot(&v.re, &k.im),
    );
    (num, dot(&k.re, &k.re) + dot(&k.im, &k.im))
}

/// Σ x·y in four partial sums (one running sum is a chain of dependent additions, and this is
/// RELAX's innermost loop).
#[inline(always)]
fn dot(x: &[f32], y: &[f32]) -> f32 {
    const LANES: usize = 4;
    let (xc, yc) = (x.chunks_exact(LANES), y.chunks_exact(LANES));
    let tail: f32 = xc.remainder().iter().zip(yc.remainder()).map(|(a, b)| a * b).sum();
    let mut sum = [0.0f32; LANES];
    for (xs, ys) in xc.zip(yc) {
        for l in 0..LANES {
            sum[l] += xs[l] * ys[l];
        }
    }
    (sum[0] + sum[1]) + (sum[2] + sum[3]) + tail
}

/// Fractional lag of the envelope peak of `residual` (plus `own`, a path's contribution, when
/// given; parabolic interpolation), over the interior of the window or within a few samples of
/// `near`.
#[inline(always)]
fn residual_peak(
    residual: &SplitComplex,
    own: Option<&SplitComplex>,
    first_lag: i64,
    near: Option<f64>,
) -> Option<f64> {
    let n = residual.len();
    let (lo, hi) = match near {
        Some(d) => {
            let c = (d - first_lag as f64).round() as i64;
            ((c - 4).max(1) as usize, ((c + 5).max(1) as usize).min(n - 1))
        }
        None => (1, n - 1),
    };
    if lo >= hi {
        return None;
    }
    let value = |i: usize| match own {
        Some(c) => Complex32::new(residual.re[i] + c.re[i], residual.im[i] + c.im[i]),
        None => Complex32::new(residual.re[i], residual.im[i]),
    };
    // The last of equal maxima, as `Iterator::max_by`, each power computed once.
    let mut i = lo;
    let mut most = value(lo).norm_sqr();
    for j in lo + 1..hi {
        let power = value(j).norm_sqr();
        if power.total_cmp(&most).is_ge() {
            (i, most) = (j, power);
        }
    }
    // |v| without libm's slow hypot, squared in f64, where no f32 overflows or underflows.
    let norm = |v: Complex32| (f64::from(v.re).powi(2) + f64::from(v.im).powi(2)).sqrt() as f32;
    let (a, b, c) = (norm(value(i - 1)), norm(value(i)), norm(value(i + 1)));
    let curvature = a - 2.0 * b + c;
    let shift = if curvature < 0.0 {
        (0.5 * (a - c) / curvature).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    Some((first_lag + i as i64) as f64 + f64::from(shift))
}

/// Median of every `stride`-th of `values`, using `scratch` (capacity reused).
fn median(values: &[f32], stride: usize, scratch: &mut Vec<f32>) -> f32 {
    scratch.clear();
    scratch.extend(values.iter().step_by(stride).copied());
    let mid = scratch.len() / 2;
    *scratch.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// The nearest and farthest distance (m) from `p` to the water volume widened by its margin.
fn range_to_tank(tank: &Tank, p: [f64; 3]) -> (f64, f64) {
    let margin = tank.margin_m();
    // Along an axis, the distance from coordinate `v` to [lo, hi]: nearest and farthest.
    let span = |v: f64, lo: f64, hi: f64| ((lo - v).max(v - hi).max(0.0), (v - lo).abs().max((hi - v).abs()));
    let (z_near, z_far) = span(p[2], -margin, tank.depth_m() + margin);
    let (h_near, h_far) = match tank {
        Tank::Cylinder { radius_m, .. } => {
            let rho = p[0].hypot(p[1]);
            ((rho - radius_m - margin).max(0.0), rho + radius_m + margin)
        }
        Tank::Box { size_m, .. } => {
            let (x_near, x_far) = span(p[0], -size_m[0] / 2.0 - margin, size_m[0] / 2.0 + margin);
            let (y_near, y_far) = span(p[1], -size_m[1] / 2.0 - margin, size_m[1] / 2.0 + margin);
            (x_near.hypot(y_near), x_far.hypot(y_far))
        }
    };
    (h_near.hypot(z_near), h_far.hypot(z_far))
}

fn db_to_amplitude(db: f64) -> f32 {
    10f64.powf(db / 20.0) as f32
}

fn amplitude_to_db(ratio: f32) -> f64 {
    20.0 * f64::from(ratio.max(1e-12)).log10()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_to_tank_spans_the_water() {
        let cylinder = Tank::Cylinder {
            radius_m: 3.0,
            depth_m: 2.0,
            margin_m: 0.0,
        };
        let (near, far) = range_to_tank(&cylinder, [3.0, 0.0, 1.0]);
        assert_eq!(near, 0.0);
        assert!((far - 6.0f64.hypot(1.0)).abs() < 1e-12, "{far}");
        let (near, far) = range_to_tank(&cylinder, [5.0, 0.0, 3.0]);
        assert!((near - 2.0f64.hypot(1.0)).abs() < 1e-12, "{near}");
        assert!((far - 8.0f64.hypot(3.0)).abs() < 1e-12, "{far}");
        let tank = Tank::Box {
            size_m: [4.0, 2.0, 1.0],
            margin_m: 0.5,
        };
        let (near, far) = range_to_tank(&tank, [0.0, 0.0, 0.5]);
        assert_eq!(near, 0.0);
        assert!((far - (2.5f64.powi(2) + 1.5f64.powi(2) + 1.0f64.powi(2)).sqrt()).abs() < 1e-12);
    }
}

#[cfg(test)]
mod detection_tests {
    use super::*;
    use crate::core::signal::chirp::Chirp;
    use rand::{Rng, SeedableRng};

    /// A window with each speaker's chirp at `starts[k]` (fractional samples), an inverted echo
    /// `echo_delay` later with `echo_gain`, and white noise of rms `noise`.
    fn window(setup: &Setup, starts: &[Option<f64>], echo_delay: f64, echo_gain: f64, noise: f32) -> Vec<f32> {
        let chirp = Chirp::localization(setup);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let normal = rand_distr::Normal::new(0.0f32, noise).unwrap();
        let mut x: Vec<f32> = (0..setup.window_samples()).map(|_| rng.sample(normal)).collect();
        for &s in starts.iter().flatten() {
            for (path_start, gain) in [(s, 0.3), (s + echo_delay, 0.3 * echo_gain)] {
                let first = path_start.floor() as usize - 30;
                for (n, v) in x.iter_mut().enumerate().skip(first).take(chirp.len() + 60) {
                    *v += (gain * chirp.value_at((n as f64 - path_start) / 48000.0)) as f32;
                }
            }
        }
        x
    }

    fn detect(setup: &Setup, x: &[f32]) -> Result<Arrivals, NoSignal> {
        let mut mf = MatchedFilter::new(&Chirp::localization(setup), x.len());
        let mut det = ArrivalDetector::new(setup, &mf);
        det.detect(&mut mf, x, &LocateHints::from_setup(setup)).cloned()
    }

    fn nominal_starts(flight: [f64; 4]) -> Vec<Option<f64>> {
        (0..4)
            .map(|k| Some((0.5 + 0.2 + 0.2 * k as f64) * 48000.0 + flight[k]))
            .collect()
    }

    #[test]
    fn finds_first_arrivals_under_a_stronger_echo() {
        let setup = crate::config::Config::default().setup();
        let starts = nominal_starts([101.3, 57.75, 180.2, 33.5]);
        // The echo arrives 7 samples later (well inside the main lobe) and 1.4 times stronger:
        // the direct path must win, to a quarter of a sample.
        let x = window(&setup, &starts, 7.0, -1.4, 0.01);
        let found = detect(&setup, &x).unwrap();
        for (k, (a, s)) in found.speakers.iter().zip(&starts).enumerate() {
            let SpeakerArrival::Heard(a) = a else {
                panic!("speaker {k} missing")
            };
            assert!(
                (a.sample - s.unwrap()).abs() < 0.25,
                "speaker {k}: {} vs {}",
                a.sample,
                s.unwrap()
            );
            assert!(a.paths >= 2);
        }
    }

    #[test]
    fn the_sequence_search_shows_the_slots_their_peaks_and_a_click_refused() {
        let setup = crate::config::Config::default().setup();
        let starts = nominal_starts([101.3, 57.75, 180.2, 33.5]);
        let mut x = window(&setup, &starts, 7.0, -1.4, 0.01);
        // A click between the first two chirps, loud enough to pass the threshold.
        let click = (0.8 * 48000.0) as usize;
        x[click] += 3.0;
        x[click + 1] -= 3.0;
        let mut mf = MatchedFilter::new(&Chirp::localization(&setup), x.len());
        let mut det = ArrivalDetector::new(&setup, &mf);
        let found = det
            .detect(&mut mf, &x, &LocateHints::from_setup(&setup))
            .unwrap()
            .clone();
        let search = det.sequence_search();
        let d = mf.decimation() as f64;
        assert_eq!(search.slots.len(), 4);
        for (k, (slot, start)) in search.slots.iter().zip(&starts).enumerate() {
            let (i, _) = slot.taken.unwrap_or_else(|| panic!("slot {k} took no peak"));
            assert!(
                (slot.first..=slot.last).contains(&(i as i64)),
                "slot {k}: {i} outside {slot:?}"
            );
            // The slot's peak is its chirp's (the echo 7 samples behind shares the main lobe).
            assert!(
                (i as f64 * d - start.unwrap()).abs() < 3.0 * d,
                "slot {k}: peak at {}",
                i as f64 * d
            );
            let SpeakerArrival::Heard(a) = found.speakers[k] else {
                panic!("speaker {k} missing")
            };
            assert!((a.sample - start.unwrap()).abs() < 0.25);
        }
        assert!(search.chirp_shaped.len() >= 4);
        let click_coarse = (click as f64 / d).round() as usize;
        let near_click = |i: usize| i.abs_diff(click_coarse) <= 2;
        assert!(
            mf.envelope()[click_coarse.saturating_sub(2)..=click_coarse + 2]
                .iter()
                .any(|&v| v >= search.threshold),
            "the click stands above the threshold"
        );
        assert!(
            !search.chirp_shaped.iter().any(|p| near_click(p.0)),
            "{:?}",
            search.chirp_shaped
        );
        // A recording too short to search shows no search, not the last one's.
        assert!(det
            .detect(&mut mf, &x[..100], &LocateHints::from_setup(&setup))
            .is_err());
        let search = det.sequence_search();
        assert!(search.chirp_shaped.is_empty() && search.slots.is_empty());
        assert!(search.threshold.is_infinite());
    }

    #[test]
    fn a_silent_speaker_is_named_or_no_speaker_is() {
        let setup = crate::config::Config::default().setup();
        for silent in [0usize, 2, 3] {
            let mut starts = nominal_starts([101.3, 57.75, 180.2, 33.5]);
            starts[silent] = None;
            let x = window(&setup, &starts, 12.0, -0.8, 0.01);
            let found = detect(&setup, &x).unwrap();
            if silent == 0 || silent == 3 {
                // An end speaker: the three chirps fit a slot earlier or later as well.
                assert_eq!(found.alignments, 2, "silent {silent}");
                assert!(found
                    .speakers
                    .iter()
                    .all(|a| matches!(a, SpeakerArrival::Missing { .. })));
                continue;
            }
            assert_eq!(found.alignments, 1);
            for (k, a) in found.speakers.iter().enumerate() {
                match (a, starts[k]) {
                    (SpeakerArrival::Missing { .. }, None) => {}
                    (SpeakerArrival::Heard(a), Some(s)) => assert!((a.sample - s).abs() < 0.1),
                    other => panic!("silent {silent}, speaker {k}: {other:?}"),
                }
            }
        }
    }

    #[test]
    fn noise_and_silence_are_no_signal() {
        let setup = crate::config::Config::default().setup();
        let x = window(&setup, &[None, None, None, None], 0.0, 0.0, 0.01);
        assert!(
            matches!(detect(&setup, &x), Err(NoSignal::NoChirp { .. })),
            "{:?}",
            detect(&setup, &x)
        );
        let zeros = vec![0.0; setup.window_samples()];
        assert_eq!(detect(&setup, &zeros), Err(NoSignal::Silent));
    }
}
