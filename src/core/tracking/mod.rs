//! Tracking: one filter over the cycles, fed by each speaker's pseudorange rather than by the fix,
//! with one model of the receiver clock (docs/TRACKING.md derives what it can buy).
//!
//! Input, per cycle ([`CycleInput`]): the time since the previous cycle (s), the part of the clock
//! bias the schedule put there (`scheduled_bias_m`: c × (expected start − correction), so that
//! the filter's clock offset is the receiver's, continuous across cycles), the cycle's
//! [`Measurement`]s (any number of heard speakers, one or more), optionally a
//! [`DepthMeasurement`], and the cycle's single fix when there is one (to start or restart from).
//! Output: a [`CycleReport`]: what the filter did ([`Verdict`]), each rejected observation with
//! its innovation and normalised innovation, the NIS, and the [`Estimate`] (position, velocity,
//! clock offset and drift, position covariance and 95 % radii).
//!
//! Model (`model.rs`): position and velocity with white acceleration (a nearly constant velocity
//! fish), the clock as offset and drift with a crystal's white and random-walk frequency noise
//! (h0, h-2), and a capture-timing error white from cycle to cycle. The sample-clock ratio is the
//! drift, as the receiver's sample clock and its system clock share one crystal: the
//! pseudoranges arrive computed with the hinted ratio ([`CycleInput::sample_clock_ppm`]), each
//! long by (drift − hint) × its time into the recording, which the model predicts, so a cycle
//! hinted wrong (the first, before the drift is known) neither biases the track nor fails the
//! gate; the filter's drift ([`Estimate::drift_ppm`]) is what the next cycle should hint. Update and gate (`update.rs`): an iterated EKF
//! over the cycle's observations and a chi-square gate on their normalised innovations, which
//! rejects one inconsistent observation when the rest identify it and otherwise withholds the
//! cycle. [`Tracker::reset`] forgets the track (lost), keeping the crystal's drift; after
//! `reinit_after` withheld cycles in a row (a clock step) the next single fix restarts the track.
//!
//! Offline (`smoother.rs`): [`Smoother`] records the filter's forward pass over a whole sequence
//! and runs the Rauch–Tung–Striebel backward pass over it.
//!
//! All matrices are fixed-size (9 states, at most [`MAX_SPEAKERS`] speakers); nothing is
//! allocated per cycle.

mod model;
mod smoother;
mod steady;
#[cfg(test)]
mod tests;
mod update;

use serde::Serialize;

use crate::core::pipeline::Outcome;
use crate::core::setup::Setup;
use crate::core::solution::{horizontal_radius_m, DepthMeasurement, ErrorEstimate};
use crate::core::solution::{Measurement, Solution};

use model::{Covariance, Observation, State, DRIFT, JITTER, OFFSET, POSITION, VELOCITY};
use update::{Gated, Scalar, Thresholds};

pub use smoother::{SmoothedCycle, Smoother};
pub use steady::{steady_state, SteadyState};
pub use update::{Source, Withheld, IDENTIFY_MARGIN};

/// Speakers the filter takes at most (its observation buffers are fixed arrays).
pub const MAX_SPEAKERS: usize = 16;
const MAX_OBSERVATIONS: usize = MAX_SPEAKERS + 1;
/// Metres per ppm per (m/s of drift): drift_m_s = c · ppm · 1e-6.
const PER_PPM: f64 = 1e-6;
const NORMAL_95: f64 = 1.959_963_984_540_054;
/// 1-sigma of the prior a track starts from (position and clock offset, m): far wider than any
/// fix's, so the cycle's observations alone place the start.
const START_SPREAD_M: f64 = 100.0;

/// White-acceleration spectral densities (m²/s³) of the nearly-constant-velocity motion model.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionNoise {
    pub horizontal_acceleration_psd: f64,
    pub vertical_acceleration_psd: f64,
}

/// The receiver-minus-transmitter clock: both crystals' power-law coefficients summed, and the
/// error of a recording's start time on the receiver's clock.
#[derive(Debug, Clone, PartialEq)]
pub struct ClockNoise {
    /// White frequency noise h0 (s): sigma_y(tau)^2 = h0 / (2 tau).
    pub white_frequency_h0: f64,
    /// Random-walk frequency noise h_-2 (1/s): sigma_y(tau)^2 = (2π²/3) h_-2 tau.
    pub random_walk_frequency_h_minus2: f64,
    /// 1-sigma error of a capture's start (and the transmission's) on the clocks (s), white
    /// from cycle to cycle.
    pub capture_jitter_s: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrackingSettings {
    /// Speaker positions (m), indexed by [`Measurement::speaker`].
    pub speakers: Vec<[f64; 3]>,
    /// When each speaker emits, seconds after the transmission's start (same index).
    pub emission_s: Vec<f64>,
    pub sound_speed_m_s: f64,
    pub motion: MotionNoise,
    pub clock: ClockNoise,
    /// Probability that a cycle of correct observations passes the gate (e.g. 0.999).
    pub gate_probability: f64,
    /// Withheld cycles in a row after which the next single fix restarts the track.
    pub reinit_after: usize,
    /// 1-sigma of each velocity component when a track starts (m/s).
    pub initial_speed_sigma_m_s: f64,
    /// 1-sigma of the clock drift when nothing is known of it (ppm).
    pub initial_drift_sigma_ppm: f64,
}

impl TrackingSettings {
    /// The values docs/TRACKING.md derives: a fish at 0.1-0.3 m/s turning at up to 10°/s, two
    /// uncompensated crystals, a capture start known to the sample.
    pub fn new(setup: &Setup) -> TrackingSettings {
        TrackingSettings {
            speakers: setup.speaker_positions(),
            emission_s: (0..setup.speakers.len())
                .map(|i| crate::core::pseudorange::emission_s(setup, i))
                .collect(),
            sound_speed_m_s: setup.sound_speed_m_s,
            motion: MotionNoise {
                horizontal_acceleration_psd: 0.01,
                vertical_acceleration_psd: 0.001,
            },
            clock: ClockNoise {
                white_frequency_h0: 4e-19,
                random_walk_frequency_h_minus2: 4e-18,
                capture_jitter_s: 1.0 / setup.fs() / 12f64.sqrt(),
            },
            gate_probability: 0.999,
            reinit_after: 2,
            initial_speed_sigma_m_s: 0.3,
            initial_drift_sigma_ppm: 200.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackingError {
    #[error("tracking setting `{name}` is {value}: {problem}")]
    Setting {
        name: &'static str,
        value: f64,
        problem: &'static str,
    },
    #[error("{speakers} speaker(s) configured: the tracking filter takes 1 to {MAX_SPEAKERS}")]
    SpeakerCount { speakers: usize },
    #[error("elapsed time {0} s between cycles: it must be finite and not negative")]
    Elapsed(f64),
    #[error("scheduled clock bias {0} m is not finite")]
    ScheduledBias(f64),
    #[error("sample-clock hint {0} ppm is not finite")]
    SampleClock(f64),
    #[error("{emissions} emission time(s) for {speakers} speaker(s): one per speaker")]
    EmissionCount { emissions: usize, speakers: usize },
    #[error("measurement {index} names speaker {speaker}, but only {speakers} speaker(s) are configured")]
    UnknownSpeaker {
        index: usize,
        speaker: usize,
        speakers: usize,
    },
    #[error("measurement {index} repeats speaker {speaker}")]
    DuplicateSpeaker { index: usize, speaker: usize },
    #[error("measurement {index}: pseudorange {pseudorange_m} m with sigma {sigma_m} m (finite, sigma positive)")]
    BadMeasurement {
        index: usize,
        pseudorange_m: f64,
        sigma_m: f64,
    },
    #[error("depth {z_m} m with sigma {sigma_m} m: both must be finite and the sigma positive")]
    BadDepth { z_m: f64, sigma_m: f64 },
    #[error("the single fix to start the track from has a value that is not finite")]
    BadFix,
}

/// What one cycle did to the track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// No track and no single fix to start one.
    NoTrack,
    /// A track started from the cycle's single fix.
    Initialised,
    /// After `reinit_after` withheld cycles the track restarted from the cycle's single fix.
    Reinitialised,
    /// Every observation was used.
    Updated,
    /// One observation failed the gate and was left out; the rest were used.
    Excluded,
    /// The observations disagree with the track and no single one explains it, or the update did
    /// not converge ([`CycleReport::withheld`] says which): prediction only.
    Withheld,
    /// Nothing was observed: prediction only.
    Coasted,
}

/// An observation the gate refused, with its innovation (m) and the innovation over its
/// predicted 1-sigma.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct GateRejection {
    pub source: Source,
    pub innovation_m: f64,
    pub normalised: f64,
}

/// The cycle's rejected observations, in a fixed buffer.
#[derive(Clone, Copy)]
pub struct Rejections {
    items: [GateRejection; MAX_OBSERVATIONS],
    len: usize,
}

impl Rejections {
    const NONE: Rejections = Rejections {
        items: [GateRejection {
            source: Source::Depth,
            innovation_m: 0.0,
            normalised: 0.0,
        }; MAX_OBSERVATIONS],
        len: 0,
    };

    pub fn as_slice(&self) -> &[GateRejection] {
        &self.items[..self.len]
    }

    fn push(&mut self, r: GateRejection) {
        self.items[self.len] = r;
        self.len += 1;
    }
}

impl std::fmt::Debug for Rejections {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

impl PartialEq for Rejections {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

/// The track after a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
    /// c × (receiver clock − transmitter clock) (m).
    pub clock_offset_m: f64,
    pub clock_offset_sigma_m: f64,
    /// Receiver clock rate error against the transmitter's (ppm, positive: fast).
    pub drift_ppm: f64,
    pub drift_sigma_ppm: f64,
    /// Covariance of the position (m²).
    pub position_covariance_m2: [[f64; 3]; 3],
    pub error: ErrorEstimate,
}

#[derive(Debug, Clone, PartialEq)]
pub struct CycleReport {
    pub verdict: Verdict,
    pub rejected: Rejections,
    /// Normalised innovations squared of the observations used (chi-square with that many
    /// degrees of freedom when the filter is consistent); `None` when none was used.
    pub nis: Option<f64>,
    /// Observations used.
    pub used: usize,
    /// Why the cycle was withheld, when it was.
    pub withheld: Option<Withheld>,
    pub estimate: Option<Estimate>,
}

/// What a cycle's observations can reveal of a bias on one of them (docs/TRACKING.md §7), at the
/// cycle's full update: per observation its 1-sigma and redundancy number r (a bias Δ moves its
/// w-statistic by √r Δ / σ), and the correlations of the w-statistics (a bias on j moves w_i by
/// ρ_ij as much as w_j).
#[derive(Debug, Clone, PartialEq)]
pub struct Redundancy {
    pub sources: Vec<Source>,
    pub sigma_m: Vec<f64>,
    pub redundancy: Vec<f64>,
    pub correlation: Vec<Vec<f64>>,
}

/// One cycle's input.
#[derive(Debug, Clone, Copy)]
pub struct CycleInput<'a> {
    /// Seconds since the previous cycle's recording (ignored for the first).
    pub elapsed_s: f64,
    /// The part of every pseudorange's clock bias the schedule put there (m).
    pub scheduled_bias_m: f64,
    /// The sample-clock error the pseudoranges were computed with (ppm: the locator's hint).
    pub sample_clock_ppm: f64,
    pub measurements: &'a [Measurement],
    pub depth: Option<DepthMeasurement>,
}

#[derive(Debug, Clone, Copy)]
struct Track {
    state: State,
    covariance: Covariance,
}

/// The filter; one per robot, fed once per cycle.
#[derive(Debug, Clone)]
pub struct Tracker {
    settings: TrackingSettings,
    /// The gate's bounds per count of observations.
    thresholds: Thresholds,
    track: Option<Track>,
    /// The drift and its variance (m/s, m²/s²) carried over a restart: a clock step or a lost
    /// track does not change the crystal.
    drift: Option<(f64, f64)>,
    withheld_in_a_row: usize,
    observations: [Scalar; MAX_OBSERVATIONS],
}

/// Valid settings: every number finite, noises not negative, the gate probability in (0, 1).
fn validate(settings: &TrackingSettings) -> Result<(), TrackingError> {
    let n = settings.speakers.len();
    if n == 0 || n > MAX_SPEAKERS {
        return Err(TrackingError::SpeakerCount { speakers: n });
    }
    let non_negative = [
        (
            "motion.horizontal_acceleration_psd",
            settings.motion.horizontal_acceleration_psd,
        ),
        (
            "motion.vertical_acceleration_psd",
            settings.motion.vertical_acceleration_psd,
        ),
        ("clock.white_frequency_h0", settings.clock.white_frequency_h0),
        (
            "clock.random_walk_frequency_h_minus2",
            settings.clock.random_walk_frequency_h_minus2,
        ),
        ("clock.capture_jitter_s", settings.clock.capture_jitter_s),
        ("initial_speed_sigma_m_s", settings.initial_speed_sigma_m_s),
        ("initial_drift_sigma_ppm", settings.initial_drift_sigma_ppm),
    ];
    for (name, value) in non_negative {
        if !(value.is_finite() && value >= 0.0) {
            return Err(TrackingError::Setting {
                name,
                value,
                problem: "must be a finite number, not negative",
            });
        }
    }
    let p = settings.gate_probability;
    if !(p > 0.0 && p < 1.0) {
        return Err(TrackingError::Setting {
            name: "gate_probability",
            value: p,
            problem: "must lie strictly between 0 and 1",
        });
    }
    let c = settings.sound_speed_m_s;
    if !(c.is_finite() && c > 0.0) {
        return Err(TrackingError::Setting {
            name: "sound_speed_m_s",
            value: c,
            problem: "must be a positive number",
        });
    }
    if settings.emission_s.len() != n {
        return Err(TrackingError::EmissionCount {
            emissions: settings.emission_s.len(),
            speakers: n,
        });
    }
    if let Some(bad) = settings.emission_s.iter().find(|v| !v.is_finite()) {
        return Err(TrackingError::Setting {
            name: "emission_s",
            value: *bad,
            problem: "an emission time must be finite",
        });
    }
    if let Some(bad) = settings.speakers.iter().flatten().find(|v| !v.is_finite()) {
        return Err(TrackingError::Setting {
            name: "speakers",
            value: *bad,
            problem: "a speaker coordinate must be finite",
        });
    }
    Ok(())
}

impl Tracker {
    pub fn new(settings: TrackingSettings) -> Result<Tracker, TrackingError> {
        validate(&settings)?;
        let thresholds = Thresholds::new(settings.gate_probability);
        Ok(Tracker {
            settings,
            thresholds,
            track: None,
            drift: None,
            withheld_in_a_row: 0,
            observations: [Scalar {
                observation: Observation::Depth,
                value: 0.0,
                sigma: 1.0,
                source: Source::Depth,
            }; MAX_OBSERVATIONS],
        })
    }

    pub fn settings(&self) -> &TrackingSettings {
        &self.settings
    }

    /// Forgets the track (lost): the next cycle with a single fix starts a new one. The drift is
    /// kept.
    pub fn reset(&mut self) {
        self.remember_drift();
        self.track = None;
        self.withheld_in_a_row = 0;
    }

    fn remember_drift(&mut self) {
        if let Some(t) = &self.track {
            self.drift = Some((t.state[DRIFT], t.covariance[(DRIFT, DRIFT)]));
        }
    }

    /// The track now, if there is one.
    pub fn estimate(&self) -> Option<Estimate> {
        self.track
            .as_ref()
            .map(|t| estimate(&t.state, &t.covariance, self.settings.sound_speed_m_s))
    }

    /// Takes the pseudoranges at `sound_speed_m_s` from now on: the metre-valued clock states
    /// (offset, drift, capture-timing error; their covariance rows and columns, and the drift
    /// kept for a restart) are scaled by new / old, so the clock in seconds is unchanged, and
    /// the process noise follows the new speed. The position and velocity are geometry: they
    /// stay.
    pub fn set_sound_speed_m_s(&mut self, sound_speed_m_s: f64) -> Result<(), TrackingError> {
        if !(sound_speed_m_s.is_finite() && sound_speed_m_s > 0.0) {
            return Err(TrackingError::Setting {
                name: "sound_speed_m_s",
                value: sound_speed_m_s,
                problem: "must be a positive number",
            });
        }
        let k = sound_speed_m_s / self.settings.sound_speed_m_s;
        self.settings.sound_speed_m_s = sound_speed_m_s;
        if let Some(t) = &mut self.track {
            for clock in [OFFSET, DRIFT, JITTER] {
                t.state[clock] *= k;
                t.covariance.row_mut(clock).scale_mut(k);
                t.covariance.column_mut(clock).scale_mut(k);
            }
        }
        if let Some((drift, variance)) = &mut self.drift {
            *drift *= k;
            *variance *= k * k;
        }
        Ok(())
    }

    /// The track's predicted clock offset `elapsed_s` from now (m), for the next window.
    pub fn predicted_offset_m(&self, elapsed_s: f64) -> Option<f64> {
        self.track
            .as_ref()
            .map(|t| t.state[OFFSET] + t.state[DRIFT] * elapsed_s)
    }

    /// One cycle: predict over `input.elapsed_s`, gate and apply the observations; `fix` is the
    /// cycle's single fix (started from when there is no track, or after `reinit_after` withheld
    /// cycles).
    pub fn cycle(&mut self, input: &CycleInput, fix: Option<&Solution>) -> Result<CycleReport, TrackingError> {
        let n = self.load(input)?;
        if let Some(f) = fix {
            let finite = f
                .position_m
                .iter()
                .chain(f.covariance_m2.iter().flatten())
                .all(|v| v.is_finite());
            if !(finite && f.clock_bias_m.is_finite()) {
                return Err(TrackingError::BadFix);
            }
        }
        let Some(track) = self.track else {
            return Ok(match fix {
                Some(f) => self.start(f, input.scheduled_bias_m, n, Verdict::Initialised),
                None => self.report(Verdict::NoTrack, Rejections::NONE, None, 0),
            });
        };
        let (mut state, mut covariance) = (track.state, track.covariance);
        model::predict(&self.settings, input.elapsed_s, &mut state, &mut covariance);
        self.track = Some(Track { state, covariance });
        if n == 0 {
            return Ok(self.report(Verdict::Coasted, Rejections::NONE, None, 0));
        }
        let observations = &self.observations[..n];
        let mut rejected = Rejections::NONE;
        match update::gate(&state, &covariance, observations, &self.thresholds) {
            Gated::Accepted(posterior) => {
                self.withheld_in_a_row = 0;
                self.track = Some(Track {
                    state: posterior.state,
                    covariance: posterior.covariance,
                });
                Ok(self.report(Verdict::Updated, rejected, Some(posterior.nis), n))
            }
            Gated::Excluded {
                posterior,
                index,
                innovation_m,
                sigma_m,
            } => {
                self.withheld_in_a_row = 0;
                rejected.push(GateRejection {
                    source: observations[index].source,
                    innovation_m,
                    normalised: innovation_m / sigma_m,
                });
                self.track = Some(Track {
                    state: posterior.state,
                    covariance: posterior.covariance,
                });
                Ok(self.report(Verdict::Excluded, rejected, Some(posterior.nis), n - 1))
            }
            Gated::Withheld(why) => {
                self.withheld_in_a_row += 1;
                if let (Some(f), true) = (fix, self.withheld_in_a_row >= self.settings.reinit_after) {
                    self.remember_drift();
                    return Ok(self.start(f, input.scheduled_bias_m, n, Verdict::Reinitialised));
                }
                for o in observations {
                    let (innovation_m, sigma_m) = update::innovation(o, &state, &covariance);
                    rejected.push(GateRejection {
                        source: o.source,
                        innovation_m,
                        normalised: innovation_m / sigma_m,
                    });
                }
                Ok(CycleReport {
                    withheld: Some(why),
                    ..self.report(Verdict::Withheld, rejected, None, 0)
                })
            }
        }
    }

    /// The redundancy of `input`'s observations against the track predicted over
    /// `input.elapsed_s` (the track is not changed; an analysis, it allocates); `None` without a
    /// track, or where the update with every observation does not converge.
    pub fn redundancy(&mut self, input: &CycleInput) -> Result<Option<Redundancy>, TrackingError> {
        let n = self.load(input)?;
        let Some(Track {
            mut state,
            mut covariance,
        }) = self.track
        else {
            return Ok(None);
        };
        model::predict(&self.settings, input.elapsed_s, &mut state, &mut covariance);
        let observations = &self.observations[..n];
        let full = update::iterated(&state, &covariance, observations, None);
        if n == 0 || !(full.finite && full.converged) {
            return Ok(None);
        }
        let rows: Vec<State> = observations
            .iter()
            .map(|o| o.observation.predict(&full.state).1)
            .collect();
        // The residuals' covariance, R − H P Hᵀ.
        let residual = |i: usize, j: usize| {
            let own = if i == j { observations[i].sigma.powi(2) } else { 0.0 };
            own - rows[i].dot(&(full.covariance * rows[j]))
        };
        let variance: Vec<f64> = (0..n).map(|i| residual(i, i).max(0.0)).collect();
        Ok(Some(Redundancy {
            sources: observations.iter().map(|o| o.source).collect(),
            sigma_m: observations.iter().map(|o| o.sigma).collect(),
            redundancy: (0..n).map(|i| variance[i] / observations[i].sigma.powi(2)).collect(),
            correlation: (0..n)
                .map(|i| {
                    (0..n)
                        .map(|j| residual(i, j) / (variance[i] * variance[j]).sqrt())
                        .collect()
                })
                .collect(),
        }))
    }

    /// Validates `input` and writes its observations into the scratch buffer; their count.
    fn load(&mut self, input: &CycleInput) -> Result<usize, TrackingError> {
        if !(input.elapsed_s.is_finite() && input.elapsed_s >= 0.0) {
            return Err(TrackingError::Elapsed(input.elapsed_s));
        }
        if !input.scheduled_bias_m.is_finite() {
            return Err(TrackingError::ScheduledBias(input.scheduled_bias_m));
        }
        if !input.sample_clock_ppm.is_finite() {
            return Err(TrackingError::SampleClock(input.sample_clock_ppm));
        }
        let c = self.settings.sound_speed_m_s;
        let hinted_drift_m_s = c * input.sample_clock_ppm * PER_PPM;
        let speakers = self.settings.speakers.len();
        let mut seen = [false; MAX_SPEAKERS];
        let mut n = 0;
        for (index, m) in input.measurements.iter().enumerate() {
            if m.speaker >= speakers {
                return Err(TrackingError::UnknownSpeaker {
                    index,
                    speaker: m.speaker,
                    speakers,
                });
            }
            if std::mem::replace(&mut seen[m.speaker], true) {
                return Err(TrackingError::DuplicateSpeaker {
                    index,
                    speaker: m.speaker,
                });
            }
            if !(m.pseudorange_m.is_finite() && m.sigma_m.is_finite() && m.sigma_m > 0.0) {
                return Err(TrackingError::BadMeasurement {
                    index,
                    pseudorange_m: m.pseudorange_m,
                    sigma_m: m.sigma_m,
                });
            }
            self.observations[n] = Scalar {
                observation: Observation::Pseudorange {
                    speaker_m: self.settings.speakers[m.speaker],
                    scheduled_bias_m: input.scheduled_bias_m,
                    recording_s: m.pseudorange_m / c + self.settings.emission_s[m.speaker],
                    hinted_drift_m_s,
                },
                value: m.pseudorange_m,
                sigma: m.sigma_m,
                source: Source::Speaker(m.speaker),
            };
            n += 1;
        }
        if let Some(d) = input.depth {
            if !(d.z_m.is_finite() && d.sigma_m.is_finite() && d.sigma_m > 0.0) {
                return Err(TrackingError::BadDepth {
                    z_m: d.z_m,
                    sigma_m: d.sigma_m,
                });
            }
            self.observations[n] = Scalar {
                observation: Observation::Depth,
                value: d.z_m,
                sigma: d.sigma_m,
                source: Source::Depth,
            };
            n += 1;
        }
        Ok(n)
    }

    /// Starts the track at `fix`: its position and clock (bias less the scheduled part), velocity
    /// zero, the remembered drift or none, given a prior of [`START_SPREAD_M`] and updated by the
    /// cycle's `n` loaded observations, so that the start knows how the drift (through a wrong
    /// sample-clock hint) and the capture jitter moved the pseudoranges the fix came from. Without
    /// observations (or should the update fail) the fix's own covariance is the start's.
    fn start(&mut self, fix: &Solution, scheduled_bias_m: f64, n: usize, verdict: Verdict) -> CycleReport {
        let s = &self.settings;
        let mut state = State::zeros();
        let mut covariance = Covariance::zeros();
        state.fixed_rows_mut::<3>(POSITION).copy_from_slice(&fix.position_m);
        state[OFFSET] = fix.clock_bias_m - scheduled_bias_m;
        for axis in 0..3 {
            covariance[(VELOCITY + axis, VELOCITY + axis)] = s.initial_speed_sigma_m_s.powi(2);
        }
        let (drift, variance) = self
            .drift
            .unwrap_or((0.0, (s.sound_speed_m_s * s.initial_drift_sigma_ppm * PER_PPM).powi(2)));
        state[DRIFT] = drift;
        covariance[(DRIFT, DRIFT)] = variance;
        let mut vague = covariance;
        for row in [POSITION, POSITION + 1, POSITION + 2, OFFSET] {
            vague[(row, row)] = START_SPREAD_M.powi(2);
        }
        vague[(JITTER, JITTER)] = (s.sound_speed_m_s * s.clock.capture_jitter_s).powi(2);
        let posterior = update::iterated(&state, &vague, &self.observations[..n], None);
        if n > 0 && posterior.finite && posterior.converged {
            (state, covariance) = (posterior.state, posterior.covariance);
        } else {
            let fix_index = [POSITION, POSITION + 1, POSITION + 2, OFFSET];
            for (i, &row) in fix_index.iter().enumerate() {
                for (j, &col) in fix_index.iter().enumerate() {
                    covariance[(row, col)] = fix.covariance_m2[i][j];
                }
            }
            // The fix's bias holds this cycle's capture-timing error too.
            covariance[(OFFSET, OFFSET)] += vague[(JITTER, JITTER)];
        }
        self.track = Some(Track { state, covariance });
        self.withheld_in_a_row = 0;
        self.report(verdict, Rejections::NONE, None, 0)
    }

    fn report(&self, verdict: Verdict, rejected: Rejections, nis: Option<f64>, used: usize) -> CycleReport {
        CycleReport {
            verdict,
            rejected,
            nis,
            used,
            withheld: None,
            estimate: self.estimate(),
        }
    }
}

fn estimate(state: &State, covariance: &Covariance, sound_speed_m_s: f64) -> Estimate {
    let position = covariance.fixed_view::<3, 3>(POSITION, POSITION);
    let sigma = [0, 1, 2].map(|i| position[(i, i)].max(0.0).sqrt());
    let per_ppm = sound_speed_m_s * PER_PPM;
    Estimate {
        position_m: [state[POSITION], state[POSITION + 1], state[POSITION + 2]],
        velocity_m_s: [state[VELOCITY], state[VELOCITY + 1], state[VELOCITY + 2]],
        clock_offset_m: state[OFFSET],
        clock_offset_sigma_m: covariance[(OFFSET, OFFSET)].max(0.0).sqrt(),
        drift_ppm: state[DRIFT] / per_ppm,
        drift_sigma_ppm: covariance[(DRIFT, DRIFT)].max(0.0).sqrt() / per_ppm,
        position_covariance_m2: [0, 1, 2].map(|i| [0, 1, 2].map(|j| position[(i, j)])),
        error: ErrorEstimate {
            sigma_m: sigma,
            horizontal_95_m: horizontal_radius_m(position[(0, 0)], position[(0, 1)], position[(1, 1)], 0.95),
            vertical_95_m: NORMAL_95 * sigma[2],
        },
    }
}

/// The heard speakers' pseudoranges of a located recording, as the solver weighed them.
pub fn measurements(outcome: &Outcome) -> impl Iterator<Item = Measurement> + '_ {
    outcome
        .speakers
        .iter()
        .enumerate()
        .filter_map(|(speaker, o)| match (o.pseudorange_m, o.sigma_m) {
            (Some(pseudorange_m), Some(sigma_m)) => Some(Measurement {
                speaker,
                pseudorange_m,
                sigma_m,
            }),
            _ => None,
        })
}
