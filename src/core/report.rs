//! Report: an [`Outcome`] → one JSON record (`"class": "FIX"`), one line per recording. The
//! schema, every field and every code, is docs/RECORDS.md (version [`SCHEMA_VERSION`]); the
//! tests below keep the two in step.
//!
//! Unknown values are omitted, never `null`. A position is reported only for a fix; a
//! rejection carries its reason instead (the attempt's numbers are in the reason text).
//! Numbers are rounded to what they can mean (0.1 mm, 0.001 sample, 0.01 dB) so records are
//! stable and readable.

use serde::{Deserialize, Serialize};

use crate::core::burst::demodulator::HeardBurst;
use crate::core::burst::frame::{Address, BurstCommand};
use crate::core::command::DetectedCommand;
use crate::core::pipeline::{Outcome, Status};
use crate::core::solution::Solution;
use crate::core::sound_speed::SoundSpeedSource;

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
    /// How its arrival was timed ([`crate::core::arrivals::Timing::code`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<String>,
    /// Why its last refit was not kept ([`crate::core::refine::Refusal::code`]; schema 10).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refit_refusal: Option<String>,
    /// The pseudorange's 1-sigma the solver weighed it with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_m: Option<f64>,
    /// Samples at full scale in and around its chirp, when any (schema 9).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clipped_samples: Option<usize>,
}

/// A command burst heard from a fix's transmission start (docs/COMMANDS.md), for whomever it
/// was: in the FIX record (`locate`) and the daemon's results line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BurstReport {
    /// Whom the word names (a robot id or `"all"`), whether or not its CRC holds.
    pub address: Address,
    pub crc_ok: bool,
    /// The median symbol margin (dB, 0.01).
    pub snr_db: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command: Option<BurstCommand>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parameter: Option<u8>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub period: Option<u8>,
    /// The symbol (0-15) whose runner-up candidate made the CRC hold.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corrected_symbol: Option<usize>,
}

impl BurstReport {
    pub fn of(heard: &HeardBurst) -> BurstReport {
        let frame = heard.frame.ok();
        BurstReport {
            address: heard.address,
            crc_ok: frame.is_some(),
            snr_db: round(heard.snr_db, 2),
            command: frame.map(|f| f.command),
            parameter: frame.map(|f| f.parameter),
            period: frame.map(|f| f.period),
            corrected_symbol: heard.corrected_symbol,
        }
    }
}

/// The sound speed the pseudoranges were computed with, and what the fix says of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoundSpeedRecord {
    /// m/s, 0.01.
    pub m_s: f64,
    pub source: SoundSpeedSource,
    /// The depth sensor's temperature (°C, 0.01), when one was read and is a number.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temperature_c: Option<f64>,
    /// With five or more observations: the speed the fit implies with the range scale free
    /// (m/s, 0.1), its 1-sigma, and whether `m_s` lies within the solver's bound of it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit_m_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit_sigma_m_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit_agrees: Option<bool>,
}

/// The version of docs/RECORDS.md the records follow; each addition bumps it and is noted in
/// its changelog.
pub const SCHEMA_VERSION: u32 = 11;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FixRecord {
    pub class: String,
    /// [`SCHEMA_VERSION`]: a results log outlives upgrades, so each line says what it follows.
    pub schema: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    pub status: Status,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason_code: Option<String>,
    /// A fix: what it rests on, `pseudorange` or `depth_aided` ([`crate::core::solution::Mode::code`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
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
    /// A fix: whether a residual test checked it (five or more observations: speakers, plus a
    /// depth) and it passed; four leave no redundancy, so nothing could verify it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verified: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub excluded: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clipped_samples: Option<usize>,
    /// The fitted receiver sample-clock error (ppm) and its 1-sigma, when it was an unknown.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample_clock_ppm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample_clock_sigma_ppm: Option<f64>,
    /// The pulse calibration the chirps were refined with: its file's name and checksum.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<String>,
    /// The command chirp heard from the fix's transmission start ([`FixRecord::with_command`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command: Option<DetectedCommand>,
    /// The command burst heard from the fix's transmission start ([`FixRecord::with_burst`]).
    #[serde(default, skip_deserializing, skip_serializing_if = "Option::is_none")]
    pub burst: Option<BurstReport>,
    /// Always written since schema 7; absent from older records.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sound_speed: Option<SoundSpeedRecord>,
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
    /// The record of `outcome`; its sound speed turns the bias from metres into seconds.
    pub fn new(outcome: &Outcome, file: Option<String>, clipped_samples: usize) -> FixRecord {
        let verdict = &outcome.verdict;
        let sound_speed_m_s = outcome.sound_speed.m_s;
        let check = outcome.sound_speed_check;
        let solution = verdict.fix();
        let mm = |v: f64| round(v, 4);
        FixRecord {
            class: "FIX".into(),
            schema: SCHEMA_VERSION,
            file,
            status: verdict.status(),
            reason: verdict.reason().map(|r| r.to_string()),
            reason_code: verdict.reason_code().map(str::to_string),
            mode: solution.map(|s| s.mode.code().to_string()),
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
            verified: solution.map(Solution::verified),
            excluded: solution
                .and_then(|s| s.excluded)
                // Measurement k is the k-th speaker weighed (a chirp clipped too hard is heard, not weighed).
                .and_then(|k| outcome.speakers.iter().filter(|o| o.sigma_m.is_some()).nth(k))
                .map(|o| o.name.clone()),
            clipped_samples: (clipped_samples > 0).then_some(clipped_samples),
            sample_clock_ppm: solution.and_then(|s| s.sample_clock).map(|c| round(c.ppm, 2)),
            sample_clock_sigma_ppm: solution.and_then(|s| s.sample_clock).map(|c| round(c.sigma_ppm, 2)),
            calibration: outcome.calibration.as_deref().map(str::to_string),
            command: None,
            burst: None,
            sound_speed: Some(SoundSpeedRecord {
                m_s: round(sound_speed_m_s, 2),
                source: outcome.sound_speed.source,
                temperature_c: outcome.sound_speed.temperature_c.and_then(finite).map(|t| round(t, 2)),
                fit_m_s: check.map(|c| round(c.implied_m_s, 1)),
                fit_sigma_m_s: check.map(|c| round(c.sigma_m_s, 1)),
                fit_agrees: check.map(|c| c.agrees),
            }),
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
                    timing: o.timing.map(|t| t.code().to_string()),
                    refit_refusal: o.refit_refusal.map(|r| r.code().to_string()),
                    sigma_m: o.sigma_m.map(mm),
                    clipped_samples: (o.clipped_samples > 0).then_some(o.clipped_samples),
                })
                .collect(),
        }
    }

    /// The record with the command heard in its recording
    /// ([`CommandBank::hear`](crate::core::command::CommandBank::hear)), its dB to 0.01.
    pub fn with_command(self, command: Option<DetectedCommand>) -> FixRecord {
        let command = command.map(|c| DetectedCommand {
            snr_db: round(c.snr_db, 2),
            margin_db: round(c.margin_db, 2),
            ..c
        });
        FixRecord { command, ..self }
    }

    /// The record with the command burst heard in its recording
    /// ([`BurstReceiver::hear`](crate::core::burst::demodulator::BurstReceiver::hear)).
    pub fn with_burst(self, burst: Option<HeardBurst>) -> FixRecord {
        FixRecord {
            burst: burst.as_ref().map(BurstReport::of),
            ..self
        }
    }

    /// One JSON line (no trailing newline).
    pub fn to_json_line(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"class\":\"ERROR\",\"reason\":\"{e}\"}}"))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::collections::BTreeSet;

    use super::*;
    use crate::core::arrivals::NoSignal;
    use crate::core::pipeline::{InvalidHints, NoSignalReason, RejectReason};
    use crate::core::solution::Rejection;

    const RECORDS_MD: &str = include_str!("../../docs/RECORDS.md");

    /// The cells of column `column` (backticks removed) in the first table after the heading
    /// line `heading` of docs/RECORDS.md.
    pub(crate) fn doc_column(heading: &str, column: usize) -> Vec<String> {
        let mut lines = RECORDS_MD.lines().skip_while(|l| *l != heading);
        assert!(lines.next().is_some(), "docs/RECORDS.md has no `{heading}`");
        let rows = lines
            .skip_while(|l| !l.starts_with('|'))
            .take_while(|l| l.starts_with('|'))
            .skip(2); // the header and the separator
        rows.map(|row| {
            let cell = row.split('|').nth(column + 1).unwrap_or_default();
            cell.trim().trim_matches('`').to_string()
        })
        .collect()
    }

    /// Every field of `value`'s objects as the doc names them: `a`, `a.b`, `a[].b`.
    pub(crate) fn field_names(value: &serde_json::Value) -> BTreeSet<String> {
        fn walk(prefix: &str, value: &serde_json::Value, names: &mut BTreeSet<String>) {
            match value {
                serde_json::Value::Object(fields) => {
                    for (key, field) in fields {
                        let name = format!("{prefix}{key}");
                        walk(&format!("{name}."), field, names);
                        names.insert(name);
                    }
                }
                serde_json::Value::Array(items) => {
                    let prefix = format!("{}[].", prefix.trim_end_matches('.'));
                    items.iter().for_each(|item| walk(&prefix, item, names));
                }
                _ => {}
            }
        }
        let mut names = BTreeSet::new();
        walk("", value, &mut names);
        names
    }

    /// A record with every optional field present.
    pub(crate) fn full_record() -> FixRecord {
        let speaker = SpeakerRecord {
            name: "S1".into(),
            heard: true,
            arrival_sample: Some(1.0),
            pseudorange_m: Some(1.0),
            snr_db: Some(1.0),
            residual_m: Some(0.0),
            used: true,
            paths: Some(1),
            timing: Some("refined".into()),
            refit_refusal: Some("earlier_path".into()),
            sigma_m: Some(0.03),
            clipped_samples: Some(1),
        };
        FixRecord {
            class: "FIX".into(),
            schema: SCHEMA_VERSION,
            file: Some("a.wav".into()),
            status: Status::Rejected,
            reason: Some("why".into()),
            reason_code: Some("gdop".into()),
            mode: Some("pseudorange".into()),
            position_m: Some([0.0; 3]),
            clock_bias_s: Some(0.0),
            gdop: Some(1.0),
            pdop: Some(1.0),
            hdop: Some(1.0),
            vdop: Some(1.0),
            error_m: Some(ErrorRecord {
                sigma: [0.0; 3],
                horizontal_95: 0.0,
                vertical_95: 0.0,
            }),
            residual_test: Some(ResidualTestRecord {
                statistic: 0.0,
                threshold: 1.0,
                dof: 1,
                passed: true,
            }),
            verified: Some(true),
            excluded: Some("S1".into()),
            clipped_samples: Some(1),
            sample_clock_ppm: Some(1.0),
            sample_clock_sigma_ppm: Some(1.0),
            calibration: Some("rig.toml#0123456789abcdef".into()),
            command: Some(DetectedCommand {
                command: crate::core::protocol::FinCommand::Left,
                snr_db: 30.0,
                margin_db: 20.0,
            }),
            burst: Some(BurstReport {
                address: Address::All,
                crc_ok: true,
                snr_db: 20.0,
                command: Some(BurstCommand::Stop),
                parameter: Some(0),
                period: Some(3),
                corrected_symbol: Some(2),
            }),
            sound_speed: Some(SoundSpeedRecord {
                m_s: 1482.3,
                source: SoundSpeedSource::WaterTemperature,
                temperature_c: Some(20.0),
                fit_m_s: Some(1480.0),
                fit_sigma_m_s: Some(10.0),
                fit_agrees: Some(true),
            }),
            speakers: vec![speaker],
        }
    }

    /// One of every reason, with its status. The matches stop compiling when a variant is added,
    /// until it is listed here (and so checked against the doc).
    fn every_reason_code() -> BTreeSet<(String, String)> {
        let no_signal = [
            NoSignalReason::Arrivals(NoSignal::Silent),
            NoSignalReason::Arrivals(NoSignal::TooShort { samples: 0, needed: 1 }),
            NoSignalReason::Arrivals(NoSignal::NoChirp {
                threshold_db: 14.0,
                best_snr_db: 0.0,
            }),
            NoSignalReason::Capture(String::new()),
        ];
        for reason in &no_signal {
            match reason {
                NoSignalReason::Arrivals(NoSignal::Silent | NoSignal::TooShort { .. } | NoSignal::NoChirp { .. })
                | NoSignalReason::Capture(_) => {}
            }
        }
        let solver = [
            Rejection::TooFewSpeakers { heard: 3, needed: 4 },
            Rejection::Degenerate,
            Rejection::NonFinite,
            Rejection::Diverged { iterations: 1 },
            Rejection::GdopExceeded {
                gdop: 30.0,
                limit: 20.0,
            },
            Rejection::OutsideTank { position_m: [0.0; 3] },
            Rejection::ResidualTestFailed {
                statistic: 1.0,
                threshold: 0.0,
                dof: 1,
            },
            Rejection::UnknownSpeaker {
                index: 0,
                speaker: 9,
                speakers: 4,
            },
            Rejection::NonPositiveSigma { index: 0, sigma_m: 0.0 },
            Rejection::NonPositiveDepthSigma { sigma_m: 0.0 },
            Rejection::Ambiguous {
                separation_m: 1.0,
                roots_m: [[0.0; 3], [1.0, 0.0, 0.0]],
            },
        ];
        let mut rejected: Vec<RejectReason> = solver.into_iter().map(RejectReason::from).collect();
        rejected.extend([
            RejectReason::Clipped {
                speakers: vec![],
                clipped_samples: 1,
            },
            RejectReason::InvalidHints(InvalidHints::SampleClockPpm(f64::NAN)),
            RejectReason::InvalidHints(InvalidHints::SampleClockSigmaPpm(f64::NAN)),
            RejectReason::InvalidHints(InvalidHints::ExpectedStartS(f64::NAN)),
            RejectReason::InvalidHints(InvalidHints::Depth {
                z_m: f64::NAN,
                sigma_m: 0.02,
            }),
            RejectReason::InvalidHints(InvalidHints::PreviousFix {
                position_m: [0.0; 3],
                within_m: f64::NAN,
            }),
            RejectReason::AmbiguousSequence { alignments: 2 },
        ]);
        for reason in &rejected {
            match reason {
                RejectReason::Solver(
                    Rejection::TooFewSpeakers { .. }
                    | Rejection::Degenerate
                    | Rejection::NonFinite
                    | Rejection::Diverged { .. }
                    | Rejection::GdopExceeded { .. }
                    | Rejection::UnsettledGdop { .. }
                    | Rejection::OutsideTank { .. }
                    | Rejection::ResidualTestFailed { .. }
                    | Rejection::UnknownSpeaker { .. }
                    | Rejection::NonPositiveSigma { .. }
                    | Rejection::NonPositiveDepthSigma { .. }
                    | Rejection::Ambiguous { .. },
                )
                | RejectReason::Clipped { .. }
                | RejectReason::AmbiguousSequence { .. }
                | RejectReason::InvalidHints(
                    InvalidHints::SampleClockPpm(_)
                    | InvalidHints::SampleClockSigmaPpm(_)
                    | InvalidHints::ExpectedStartS(_)
                    | InvalidHints::Depth { .. }
                    | InvalidHints::PreviousFix { .. },
                ) => {}
            }
        }
        let no_signal = no_signal.iter().map(|r| (r.code(), "no_signal"));
        let rejected = rejected.iter().map(|r| (r.code(), "rejected"));
        no_signal
            .chain(rejected)
            .map(|(code, status)| (code.to_string(), status.to_string()))
            .collect()
    }

    #[test]
    fn the_doc_lists_exactly_the_reason_codes_and_statuses() {
        let codes = doc_column("### Reason codes", 0).into_iter();
        let documented: BTreeSet<_> = codes.zip(doc_column("### Reason codes", 1)).collect();
        assert_eq!(documented, every_reason_code());
        // The match stops compiling when a status is added, until it is listed here.
        let statuses: BTreeSet<String> = [Status::Fix, Status::NoSignal, Status::Rejected]
            .iter()
            .map(|s| match s {
                Status::Fix | Status::NoSignal | Status::Rejected => {
                    serde_json::to_value(s).unwrap().as_str().unwrap().to_string()
                }
            })
            .collect();
        assert_eq!(
            doc_column("### Statuses", 0).into_iter().collect::<BTreeSet<_>>(),
            statuses
        );
    }

    #[test]
    fn the_doc_lists_exactly_the_fix_record_fields_and_its_version() {
        let record = serde_json::to_value(full_record()).unwrap();
        let documented: BTreeSet<String> = doc_column("## The FIX record", 0).into_iter().collect();
        assert_eq!(documented, field_names(&record));
        assert!(RECORDS_MD.contains(&format!("Current version: **{SCHEMA_VERSION}**")));
        assert!(
            RECORDS_MD.contains(&format!("\n### {SCHEMA_VERSION}\n")),
            "no changelog entry"
        );
    }

    #[test]
    fn the_schema_version_follows_the_class() {
        let line = full_record().to_json_line();
        assert!(
            line.starts_with(&format!("{{\"class\":\"FIX\",\"schema\":{SCHEMA_VERSION},")),
            "{line}"
        );
    }
}
