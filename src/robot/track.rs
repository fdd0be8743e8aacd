//! The daemon's one model of the receiver clock (and of the fish): the tracking filter
//! ([`Tracker`], docs/TRACKING.md) fed once per cycle with each heard speaker's pseudorange and
//! its sigma, so that a cycle with 1-3 speakers still informs it.
//!
//! Input, per cycle ([`CycleClock`]): the window's kind and times, the correction it was moved
//! by, the clock steps measured so far, the located [`Outcome`] and a depth if there is one.
//! Output: [`ClockUpdate`] (the clock as the results line reports it) and the filter's
//! [`CycleReport`]; [`DaemonTracker::predict_offset_s`], the correction that keeps the next window
//! on the transmission; [`DaemonTracker::drift_ppm`], the next cycle's sample-clock hint;
//! [`DaemonTracker::previous_fix`], the next cycle's previous fix (`previous_fix.rs`).
//!
//! Offsets: the window opens `pre_roll` before the transmission expected at
//! `period * k + offset + correction` on the receiver clock, and the capture's first sample is
//! taken as the window's scheduled opening (what [`crate::robot::audio::AudioSource::capture`]
//! is asked for; no source reports a hardware timestamp). A receiver ahead of the transmitter by
//! `d` sees the transmission `d - correction` late, so a pseudorange holds the clock bias
//! `c * (expected_start + d - correction)`: the filter is told the scheduled part
//! `c * (expected_start - correction)` and its clock offset is `c * d`, continuous across cycles.
//! The filter's time axis is the receiver clock with its steps taken out (measured against the
//! monotonic clock), so a step is never extrapolated as drift: a step of whole periods leaves the
//! offset as it was; any other moves every pseudorange alike, fails the gate, and the filter
//! restarts from the single fix after `reinit_after` such cycles (keeping the crystal's drift).
//!
//! Acquisition: a search window's fix gives the offset modulo the period, taken nearest the
//! offset expected (the window's correction plus the clock steps since the filter last learned
//! one); the filter forgets its track and restarts from that fix. A search window without a fix
//! leaves the filter alone: its arrivals may belong to any period.
//!
//! Outputs (NMEA, chrony) publish only the verified single fix and its measured offset, never
//! the filter's estimate: the filter can absorb a wrong arrival its gate did not see.

use serde::Serialize;

use crate::core::pipeline::Outcome;
use crate::core::solution::{chi_square_quantile_upper, DepthMeasurement, Measurement, PreviousFix};
use crate::core::tracking::{
    self, CycleInput, CycleReport, Source, Tracker, TrackingError, TrackingSettings, Verdict, Withheld,
};
use crate::robot::acquisition::{offset_nearest, AcquisitionState};
use crate::robot::previous_fix::{self, Anchor};

/// Why the filter did not learn this cycle's measured offset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, thiserror::Error)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum ClockRejection {
    #[error("the filter refused the cycle's measurements (a non-finite value or a sigma that is not positive)")]
    InvalidSample,
    /// The cycle failed the filter's gate with the fix's offset beyond the gate's bound for an
    /// offset alone: a clock step, or the clock otherwise far from its prediction.
    #[error("the offset is {residual_s:.6} s from the prediction, beyond {limit_s:.6} s")]
    Jump { residual_s: f64, limit_s: f64 },
    /// The cycle failed the filter's gate though the fix's offset agrees with the prediction:
    /// its pseudoranges disagree among themselves (a wrong arrival no single exclusion placed).
    #[error("the cycle's pseudoranges failed the filter's gate, its offset did not")]
    Gate,
}

/// The filter's track after a cycle, as the results line reports it beside the single fix.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackRecord {
    pub verdict: Verdict,
    /// Why the cycle was withheld, when it was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub withheld: Option<Withheld>,
    /// Whether the track (re)started from this cycle's single fix.
    pub reinitialised: bool,
    pub position_m: [f64; 3],
    pub sigma_m: [f64; 3],
    pub horizontal_95_m: f64,
    pub vertical_95_m: f64,
    /// Receiver minus transmitter clock at the window's opening (s), and its 1-sigma.
    pub clock_offset_s: f64,
    pub clock_offset_sigma_s: f64,
    pub drift_ppm: f64,
    pub drift_sigma_ppm: f64,
    /// The observations the gate refused this cycle.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub rejected: Vec<RejectedObservation>,
}

/// What an observation came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationKind {
    Speaker,
    Depth,
}

/// An observation the gate refused: its innovation (m) and the innovation over its predicted
/// 1-sigma.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RejectedObservation {
    pub source: ObservationKind,
    /// The speaker's index in play order, for a pseudorange.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speaker: Option<usize>,
    pub innovation_m: f64,
    pub normalised: f64,
}

/// 0.1 mm, as the FIX record's lengths.
fn round_m(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}

impl TrackRecord {
    /// The record of `report`; `None` without a track.
    pub fn of(report: &CycleReport, sound_speed_m_s: f64) -> Option<TrackRecord> {
        let e = report.estimate?;
        Some(TrackRecord {
            verdict: report.verdict,
            withheld: report.withheld,
            reinitialised: matches!(report.verdict, Verdict::Initialised | Verdict::Reinitialised),
            position_m: e.position_m.map(round_m),
            sigma_m: e.error.sigma_m.map(round_m),
            horizontal_95_m: round_m(e.error.horizontal_95_m),
            vertical_95_m: round_m(e.error.vertical_95_m),
            clock_offset_s: e.clock_offset_m / sound_speed_m_s,
            clock_offset_sigma_s: e.clock_offset_sigma_m / sound_speed_m_s,
            drift_ppm: e.drift_ppm,
            drift_sigma_ppm: e.drift_sigma_ppm,
            rejected: report
                .rejected
                .as_slice()
                .iter()
                .map(|r| {
                    let (source, speaker) = match r.source {
                        Source::Speaker(i) => (ObservationKind::Speaker, Some(i)),
                        Source::Depth => (ObservationKind::Depth, None),
                    };
                    RejectedObservation {
                        source,
                        speaker,
                        innovation_m: round_m(r.innovation_m),
                        normalised: (r.normalised * 1e3).round() / 1e3,
                    }
                })
                .collect(),
        })
    }
}

/// One cycle, as the clock sees it.
#[derive(Debug, Clone, Copy)]
pub struct CycleClock<'a> {
    pub state: AcquisitionState,
    pub outcome: &'a Outcome,
    /// Where the transmission was expected, seconds after the window's opening.
    pub expected_start_s: f64,
    /// The sample-clock error the recording was located with (ppm).
    pub sample_clock_ppm: f64,
    pub correction_s: f64,
    /// The clock steps measured since the first cycle (s).
    pub stepped_s: f64,
    pub opens_local_s: f64,
    pub depth: Option<DepthMeasurement>,
}

/// The clock after a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockUpdate {
    /// Receiver minus transmitter clock (s), as the filter has it after this cycle.
    pub offset_s: f64,
    pub drift_ppm: f64,
    /// This cycle's single fix's offset and its 1-sigma (s).
    pub measured_offset_s: Option<f64>,
    pub measured_sigma_s: Option<f64>,
    pub rejected: Option<ClockRejection>,
}

pub struct DaemonTracker {
    tracker: Tracker,
    sound_speed_m_s: f64,
    period_s: f64,
    /// The gate's bound on one normalised innovation (1 degree of freedom).
    lone_gate: f64,
    /// When the track's state holds: the latest recording's first sample (receiver clock, steps
    /// taken out; s).
    epoch_s: Option<f64>,
    /// The latest estimate's offset (s) and drift (ppm): reported while there is no track.
    offset_s: f64,
    drift_ppm: f64,
    /// `stepped_s` when the filter last learned an offset: the steps since are not in its track.
    stepped_at_last_learned_s: f64,
    /// The cycle's pseudoranges, reused.
    measurements: Vec<Measurement>,
    /// Where the track last stood on firm ground, for the next cycles' previous fix.
    anchor: Option<Anchor>,
}

impl DaemonTracker {
    pub fn new(settings: TrackingSettings, period_s: f64) -> Result<DaemonTracker, TrackingError> {
        let lone_gate = chi_square_quantile_upper(1.0 - settings.gate_probability, 1).sqrt();
        let sound_speed_m_s = settings.sound_speed_m_s;
        let speakers = settings.speakers.len();
        Ok(DaemonTracker {
            tracker: Tracker::new(settings)?,
            sound_speed_m_s,
            period_s,
            lone_gate,
            epoch_s: None,
            offset_s: 0.0,
            drift_ppm: 0.0,
            stepped_at_last_learned_s: 0.0,
            measurements: Vec::with_capacity(speakers),
            anchor: None,
        })
    }

    /// The previous fix for a recording that starts at `at_local_s` (receiver clock, steps taken
    /// out; s): the track's last position that passed its gate, within its 95 % error plus the
    /// distance the fish can have moved since; `None` while the track is missing, withheld or
    /// just restarted (`previous_fix.rs`).
    pub fn previous_fix(&self, at_local_s: f64) -> Option<PreviousFix> {
        self.anchor.and_then(|a| a.previous_fix(at_local_s))
    }

    /// The receiver's offset from the transmitter expected at `at_local_s` (receiver clock, steps
    /// taken out; s): the track's prediction, else the latest estimate (0 before any: the clock
    /// is taken as NTP-set).
    pub fn predict_offset_s(&self, at_local_s: f64) -> f64 {
        self.epoch_s
            .and_then(|epoch_s| self.tracker.predicted_offset_m((at_local_s - epoch_s).max(0.0)))
            .map_or(self.offset_s, |m| m / self.sound_speed_m_s)
    }

    /// Takes the pseudoranges at `sound_speed_m_s` from now on: the filter's clock, held in
    /// metres, is rescaled so that it stays the same in seconds.
    pub fn set_sound_speed_m_s(&mut self, sound_speed_m_s: f64) -> Result<(), TrackingError> {
        self.tracker.set_sound_speed_m_s(sound_speed_m_s)?;
        self.sound_speed_m_s = sound_speed_m_s;
        Ok(())
    }

    /// The speed the filter's metres are reckoned at (m/s).
    pub fn sound_speed_m_s(&self) -> f64 {
        self.sound_speed_m_s
    }

    /// The receiver clock's rate error (ppm): the next recording's sample-clock hint, as the
    /// microphone's I2S clock comes from the same crystal.
    pub fn drift_ppm(&self) -> f64 {
        self.tracker.estimate().map_or(self.drift_ppm, |e| e.drift_ppm)
    }

    /// Feeds one cycle to the filter; `None` for the report when it was left alone (a search
    /// window without a fix).
    pub fn cycle(&mut self, cycle: &CycleClock) -> (ClockUpdate, Option<CycleReport>) {
        let c = self.sound_speed_m_s;
        let fix = cycle.outcome.verdict.fix();
        let measured_offset_s = fix.map(|solution| {
            let offset_s = solution.clock_bias_m / c - cycle.expected_start_s + cycle.correction_s;
            match cycle.state {
                AcquisitionState::Tracking => offset_s,
                AcquisitionState::Searching => {
                    let expected_s = cycle.correction_s + cycle.stepped_s - self.stepped_at_last_learned_s;
                    offset_nearest(offset_s, expected_s, self.period_s)
                }
            }
        });
        let measured_sigma_s = fix.map(|solution| solution.covariance_m2[3][3].max(0.0).sqrt() / c);
        // The offset (the track's and the fix's) holds at the recording's first sample: the rate
        // term of every pseudorange counts from there.
        let at_local_s = cycle.opens_local_s - cycle.stepped_s;
        let outcome = match (cycle.state, fix, measured_offset_s) {
            (AcquisitionState::Searching, Some(solution), Some(offset_s)) => {
                log::info!("the search found the transmission: clock offset {offset_s:.6} s modulo the period");
                self.tracker.reset();
                self.measurements.clear();
                self.measurements.extend(tracking::measurements(cycle.outcome));
                let input = CycleInput {
                    elapsed_s: 0.0,
                    scheduled_bias_m: solution.clock_bias_m - c * offset_s,
                    sample_clock_ppm: cycle.sample_clock_ppm,
                    measurements: &self.measurements,
                    depth: cycle.depth,
                };
                Some(self.tracker.cycle(&input, Some(solution)))
            }
            (AcquisitionState::Searching, ..) => None,
            (AcquisitionState::Tracking, ..) => {
                self.measurements.clear();
                self.measurements.extend(tracking::measurements(cycle.outcome));
                let input = CycleInput {
                    elapsed_s: self.epoch_s.map_or(0.0, |epoch_s| (at_local_s - epoch_s).max(0.0)),
                    scheduled_bias_m: c * (cycle.expected_start_s - cycle.correction_s),
                    sample_clock_ppm: cycle.sample_clock_ppm,
                    measurements: &self.measurements,
                    depth: cycle.depth,
                };
                Some(self.tracker.cycle(&input, fix))
            }
        };
        let mut rejected = None;
        // A search window means the track was lost: what it knew of the position is stale.
        if cycle.state == AcquisitionState::Searching {
            self.anchor = None;
        }
        let report = match outcome {
            Some(Ok(report)) => Some(report),
            Some(Err(e)) => {
                log::warn!("the tracking filter refused the cycle: {e}");
                rejected = fix.map(|_| ClockRejection::InvalidSample);
                self.anchor = None;
                None
            }
            None => None,
        };
        if let Some(report) = &report {
            let top_speed_m_s = self.tracker.settings().initial_speed_sigma_m_s;
            let current = report.estimate.map(|e| Anchor::of(&e, at_local_s, top_speed_m_s));
            self.anchor = previous_fix::after_cycle(self.anchor, report.verdict, current);
        }
        if let Some(report) = &report {
            if let Some(estimate) = report.estimate {
                self.epoch_s = Some(at_local_s);
                self.offset_s = estimate.clock_offset_m / c;
                self.drift_ppm = estimate.drift_ppm;
                if let (Verdict::Withheld, Some(offset_s), Some(sigma_s)) =
                    (report.verdict, measured_offset_s, measured_sigma_s)
                {
                    let residual_s = offset_s - self.offset_s;
                    let limit_s = self.lone_gate * (estimate.clock_offset_sigma_m / c).hypot(sigma_s);
                    rejected = Some(if residual_s.abs() > limit_s {
                        ClockRejection::Jump { residual_s, limit_s }
                    } else {
                        ClockRejection::Gate
                    });
                }
            }
            if matches!(
                report.verdict,
                Verdict::Initialised | Verdict::Reinitialised | Verdict::Updated | Verdict::Excluded
            ) {
                self.stepped_at_last_learned_s = cycle.stepped_s;
            }
        }
        if let Some(r) = rejected {
            log::warn!("clock offset not learned: {r}");
        }
        let update = ClockUpdate {
            offset_s: self.offset_s,
            drift_ppm: self.drift_ppm,
            measured_offset_s,
            measured_sigma_s,
            rejected,
        };
        (update, report)
    }
}
