//! A results log through the tracking filter and the offline smoother (`fishloc smooth`,
//! `fishloc plot LOG`).
//!
//! Input: a [`ResultsLog`] and the [`Setup`] it was written with. Output: per logged cycle a
//! [`TrackedCycle`]: what the filter did, its estimate and the smoothed one; and the smoothed
//! track as JSON lines ([`smoothed_records`], fields in docs/TRACKING.md). The filter is
//! `core::tracking` with its derived settings, re-run offline on the logged pseudoranges and
//! sigmas (the daemon's own filter estimate, where a log carries one, is not read: the offline
//! pass needs the forward pass's covariances anyway). A track starts from a cycle's fix,
//! re-solved from the pseudoranges the daemon used (the log has no fix covariance). The track
//! is reset, and smoothed apart, at a `searching` cycle (its clock offset is known only modulo
//! the period; it is not fed to the filter) and where the cycle numbers do not follow on (the
//! daemon restarted).

use serde_json::json;

use crate::core::setup::Setup;
use crate::core::solution::{solve, ErrorEstimate, Measurement, SolverSettings};
use crate::core::tracking::{CycleInput, Estimate, Smoother, TrackingError, TrackingSettings, Verdict};
use crate::io::results_log::{LoggedCycle, ResultsLog};

#[derive(Debug, thiserror::Error)]
#[error("line {line}: the tracking filter refused the cycle: {source}")]
pub struct TrackError {
    pub line: usize,
    #[source]
    pub source: TrackingError,
}

/// One logged cycle after the filter and the smoother.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackedCycle {
    /// What the filter did; `None` for a search window, which it is not fed.
    pub verdict: Option<Verdict>,
    pub filtered: Option<Estimate>,
    pub smoothed: Option<Estimate>,
}

/// Runs the filter forward over `log` and the smoother back; one entry per logged cycle.
pub fn track(log: &ResultsLog, setup: &Setup) -> Result<Vec<TrackedCycle>, TrackError> {
    let settings = TrackingSettings::new(setup);
    let solver = SolverSettings::new(setup);
    let mut smoother = Smoother::new(settings).map_err(|source| TrackError { line: 0, source })?;
    let mut fed = Vec::with_capacity(log.cycles.len());
    let mut previous: Option<&LoggedCycle> = None;
    // The sample-clock hint each cycle was located with: the daemon's drift after the line before.
    let mut hint_ppm = 0.0;
    for cycle in &log.cycles {
        let sample_clock_ppm = std::mem::replace(&mut hint_ppm, cycle.drift_ppm);
        let follows = previous.is_some_and(|p| p.cycle + 1 == cycle.cycle);
        if cycle.searching || !follows {
            smoother.reset();
        }
        if cycle.searching {
            previous = None;
            fed.push(false);
            continue;
        }
        let used: Vec<Measurement> = cycle
            .measurements
            .iter()
            .zip(&cycle.used)
            .filter(|(_, &used)| used)
            .map(|(m, _)| *m)
            .collect();
        let fix = cycle.fix.as_ref().and_then(|_| solve(&solver, &used).ok());
        let input = CycleInput {
            elapsed_s: previous.map_or(0.0, |p| cycle.time_s - p.time_s),
            scheduled_bias_m: cycle.scheduled_bias_m,
            sample_clock_ppm,
            measurements: &cycle.measurements,
            depth: None,
        };
        smoother.cycle(&input, fix.as_ref()).map_err(|source| TrackError {
            line: cycle.line,
            source,
        })?;
        previous = Some(cycle);
        fed.push(true);
    }
    let mut smoothed = smoother.finish().into_iter();
    Ok(fed
        .into_iter()
        .map(|fed| match fed.then(|| smoothed.next()).flatten() {
            Some(s) => TrackedCycle {
                verdict: Some(s.report.verdict),
                filtered: s.report.estimate,
                smoothed: s.smoothed,
            },
            None => TrackedCycle {
                verdict: None,
                filtered: None,
                smoothed: None,
            },
        })
        .collect())
}

fn round(v: f64, digits: i32) -> f64 {
    let scale = 10f64.powi(digits);
    (v * scale).round() / scale
}

fn round3(v: [f64; 3], digits: i32) -> [f64; 3] {
    v.map(|x| round(x, digits))
}

fn error_json(e: &ErrorEstimate) -> serde_json::Value {
    json!({
        "sigma": round3(e.sigma_m, 4),
        "horizontal_95": round(e.horizontal_95_m, 4),
        "vertical_95": round(e.vertical_95_m, 4),
    })
}

/// The smoothed track as JSON lines: one per cycle with a smoothed estimate.
pub fn smoothed_records<'a>(log: &'a ResultsLog, tracked: &'a [TrackedCycle]) -> impl Iterator<Item = String> + 'a {
    log.cycles.iter().zip(tracked).filter_map(|(logged, t)| {
        let (s, f, verdict) = (t.smoothed?, t.filtered?, t.verdict?);
        let record = json!({
            "class": "SMOOTHED",
            "cycle": logged.cycle,
            "time_utc": logged.time_utc,
            "verdict": verdict,
            "position_m": round3(s.position_m, 4),
            "velocity_m_s": round3(s.velocity_m_s, 4),
            "clock_offset_m": round(s.clock_offset_m, 4),
            "drift_ppm": round(s.drift_ppm, 3),
            "error_m": error_json(&s.error),
            "filtered_position_m": round3(f.position_m, 4),
            "filtered_error_m": error_json(&f.error),
        });
        Some(record.to_string())
    })
}
