//! Report: an [`Outcome`] → one JSON record (`"class": "FIX"`), one line per recording.
//!
//! Unknown values are omitted, never `null`. A position is reported only for a fix; a
//! rejection carries its reason instead (the attempt's numbers are in the reason text).
//! Numbers are rounded to what they can mean (0.1 mm, 0.001 sample, 0.01 dB) so records are
//! stable and readable.

use serde::{Deserialize, Serialize};

use crate::core::pipeline::{Outcome, Status};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorRecord {
    /// 1-sigma error per axis (m).
    pub sigma: [f64; 3],
    /// Radius holding 95 % of horizontal errors (m).
    pub horizontal_95: f64,
    /// Half-height holding 95 % of vertical errors (m).
    pub vertical_95: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResidualTestRecord {
    pub statistic: f64,
    pub threshold: f64,
    pub dof: usize,
    pub passed: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeakerRecord {
    pub name: String,
    pub heard: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arrival_sample: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pseudorange_m: Option<f64>,
    /// Post-correlation SNR of the direct path (or, when not heard, the best peak in its slot).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub snr_db: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_m: Option<f64>,
    pub used: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paths: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FixRecord {
    pub class: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    pub status: Status,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason_code: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_m: Option<[f64; 3]>,
    /// Transmission start on the recording's time axis (s after its first sample).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_bias_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gdop: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pdop: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hdop: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vdop: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_m: Option<ErrorRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_test: Option<ResidualTestRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub excluded: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clipped_samples: Option<usize>,
    pub speakers: Vec<SpeakerRecord>,
}

/// `v` rounded to `decimals` places (dividing by an exact power of ten gives the nearest
/// double, so the JSON shows the short decimal).
fn round(v: f64, decimals: i32) -> f64 {
    let scale = 10f64.powi(decimals);
    (v * scale).round() / scale
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl FixRecord {
    /// The record of `outcome`; `sound_speed` turns the bias from metres into seconds.
    pub fn new(outcome: &Outcome, file: Option<String>, sound_speed_m_s: f64, clipped_samples: usize) -> FixRecord {
        let verdict = &outcome.verdict;
        let solution = verdict.fix();
        let mm = |v: f64| round(v, 4);
        FixRecord {
            class: "FIX".into(),
            file,
            status: verdict.status(),
            reason: verdict.reason().map(|r| r.to_string()),
            reason_code: verdict.reason_code().map(str::to_string),
            position_m: solution.map(|s| s.position_m.map(mm)),
            clock_bias_s: solution.map(|s| round(s.clock_bias_m / sound_speed_m_s, 8)),
            gdop: solution.map(|s| round(s.dop.gdop, 3)),
            pdop: solution.map(|s| round(s.dop.pdop, 3)),
            hdop: solution.map(|s| round(s.dop.hdop, 3)),
            vdop: solution.map(|s| round(s.dop.vdop, 3)),
            error_m: solution.map(|s| ErrorRecord {
                sigma: s.error.sigma_m.map(mm),
                horizontal_95: mm(s.error.horizontal_95_m),
                vertical_95: mm(s.error.vertical_95_m),
            }),
            // A rejection's attempt shows its residual test too: it is often why.
            residual_test: verdict
                .solution()
                .and_then(|s| s.residual_test.as_ref())
                .map(|t| ResidualTestRecord {
                    statistic: round(t.statistic, 3),
                    threshold: round(t.threshold, 3),
                    dof: t.dof,
                    passed: t.passed,
                }),
            excluded: solution
                .and_then(|s| s.excluded)
                .and_then(|k| outcome.speakers.iter().filter(|o| o.arrival_sample.is_some()).nth(k))
                .map(|o| o.name.clone()),
            clipped_samples: (clipped_samples > 0).then_some(clipped_samples),
            speakers: outcome
                .speakers
                .iter()
                .map(|o| SpeakerRecord {
                    name: o.name.clone(),
                    heard: o.arrival_sample.is_some(),
                    arrival_sample: o.arrival_sample.map(|v| round(v, 3)),
                    pseudorange_m: o.pseudorange_m.map(mm),
                    snr_db: finite(o.snr_db).map(|v| round(v, 2)),
                    residual_m: o.residual_m.map(mm),
                    used: o.used,
                    paths: o.paths,
                })
                .collect(),
        }
    }

    /// One JSON line (no trailing newline).
    pub fn to_json_line(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"class\":\"ERROR\",\"reason\":\"{e}\"}}"))
    }
}
