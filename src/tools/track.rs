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
//! daemon restarted). Each line is taken at the speed of sound it was located at
//! (`sound_speed.m_s`), as the daemon's filter took it.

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
        // The line's metres are at the speed it was located at (the water's, with a depth sensor).
        smoother
            .set_sound_speed_m_s(cycle.sound_speed_m_s)
            .map_err(|source| TrackError {
                line: cycle.line,
                source,
            })?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::results_log;

    /// A still receiver logged at `speed_m_s` (the water's, not the configured 1480 m/s) while the
    /// daemon moved its windows by a few milliseconds from cycle to cycle: the logged pseudoranges
    /// hold c × (pre-roll − correction) at the line's speed.
    fn log_at(speed_m_s: f64, setup: &Setup) -> String {
        let truth = [0.5, -0.3, 1.2];
        let receiver_ahead_s = 0.02;
        (0..8)
            .map(|k| {
                let correction_s = 0.030 + 0.004 * [0.0, 1.0, -1.0, 0.5][k % 4];
                let bias_m = speed_m_s * (setup.capture.pre_roll_s - correction_s + receiver_ahead_s);
                let speakers: Vec<_> = setup
                    .speakers
                    .iter()
                    .zip(setup.speaker_positions())
                    .map(|(s, at)| {
                        let range: f64 = (0..3).map(|i| (truth[i] - at[i]).powi(2)).sum::<f64>().sqrt();
                        json!({"name": s.name, "heard": true, "pseudorange_m": range + bias_m,
                               "sigma_m": 0.01, "used": true})
                    })
                    .collect();
                json!({"class": "FIX", "schema": 7, "status": "fix", "position_m": truth,
                       "error_m": {"sigma": [0.02, 0.02, 0.05], "horizontal_95": 0.05, "vertical_95": 0.1},
                       "sound_speed": {"m_s": speed_m_s, "source": "water_temperature"},
                       "speakers": speakers, "cycle": k, "state": "tracking",
                       "time_utc": format!("2026-12-18T04:{:02}:00.000Z", 10 + k),
                       "clock": {"offset_s": receiver_ahead_s, "drift_ppm": 0.0, "correction_s": correction_s,
                                 "window_moved": true, "stepped_s": 0.0, "period_ambiguous": false}})
                .to_string()
                    + "\n"
            })
            .collect()
    }

    #[test]
    fn each_line_is_tracked_at_the_speed_it_was_located_at() {
        let setup = crate::config::Config::default().setup();
        assert_eq!(setup.sound_speed_m_s, 1480.0);
        // At the configured speed a 4 ms move of the window would be misread by 0.13 m of clock.
        let log = results_log::parse(&log_at(1447.3, &setup), &setup, &mut |_, _| {}).unwrap();
        let tracked = track(&log, &setup).unwrap();
        for (k, t) in tracked.iter().enumerate() {
            let expected = if k == 0 { Verdict::Initialised } else { Verdict::Updated };
            assert_eq!(t.verdict, Some(expected), "cycle {k}");
            for e in [t.filtered.unwrap(), t.smoothed.unwrap()] {
                let off: f64 = (0..3)
                    .map(|i| (e.position_m[i] - [0.5, -0.3, 1.2][i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(off < 0.01, "cycle {k}: {:?} is {off} m off", e.position_m);
            }
        }
    }
}
