//! A pulse calibration file: the TOML `fishloc calibrate` writes, read back and checked.
//!
//! Layout (one table per speaker, in play order; every key required, none other allowed):
//!
//! ```toml
//! format = "fishloc-pulse-calibration-1"
//! sample_rate_hz = 48000
//! positions = "known"        # or "fixes": where the recordings' positions came from
//! recordings = 12            # recordings it was learnt from
//! lead_samples = 16          # samples each pulse holds before the arrival it times
//! [[speaker]]
//! name = "S1"                # the configured speaker's name
//! chirps = 12                # chirps its pulse was learnt from
//! pulse = [0.0, 0.0013, ...] # the received pulse at sample_rate_hz
//! ```
//!
//! A positions file (`fishloc calibrate --positions`) says where each recording was made: one
//! line `FILE X Y Z` per recording (metres), `#` comments ([`parse_positions`]).
//!
//! Input: a path (or text). Output: a [`PulseCalibration`] that [`PulseCalibration::check`]
//! accepts for the configuration's speakers, or a [`CalibrationFileError`] naming the file and
//! the problem.

use std::path::Path;

use crate::core::pulse_calibration::{CalibrationError, PulseCalibration};

/// Why a positions file (`fishloc calibrate --positions`) was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PositionsError {
    #[error("{path} line {line}: expected `FILE X Y Z` (metres), got {found:?}")]
    Shape { path: String, line: usize, found: String },
    #[error("{path} line {line}: {field} {found:?} is not a finite number")]
    Number {
        path: String,
        line: usize,
        field: &'static str,
        found: String,
    },
    #[error("{path} line {line}: {file} is listed twice (first on line {first})")]
    Duplicate {
        path: String,
        line: usize,
        file: String,
        first: usize,
    },
}

/// Parses a positions file: one recording per line, `FILE X Y Z` (metres, whitespace between;
/// FILE without spaces), `#` to the end of a line a comment, blank lines ignored. `label` names
/// the file in errors. Returns (file, position) in the file's order.
pub fn parse_positions(text: &str, label: &str) -> Result<Vec<(String, [f64; 3])>, PositionsError> {
    let mut out: Vec<(String, [f64; 3], usize)> = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let fields: Vec<&str> = content.split_whitespace().collect();
        let [file, x, y, z] = fields[..] else {
            return Err(PositionsError::Shape {
                path: label.to_string(),
                line,
                found: content.to_string(),
            });
        };
        let mut position = [0.0; 3];
        for ((slot, text), field) in position.iter_mut().zip([x, y, z]).zip(["X", "Y", "Z"]) {
            *slot = text
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| PositionsError::Number {
                    path: label.to_string(),
                    line,
                    field,
                    found: text.to_string(),
                })?;
        }
        if let Some(&(_, _, first)) = out.iter().find(|(f, _, _)| f == file) {
            return Err(PositionsError::Duplicate {
                path: label.to_string(),
                line,
                file: file.to_string(),
                first,
            });
        }
        out.push((file.to_string(), position, line));
    }
    Ok(out.into_iter().map(|(f, p, _)| (f, p)).collect())
}

#[derive(Debug, thiserror::Error)]
pub enum CalibrationFileError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: not a pulse calibration: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {source}")]
    Mismatch { path: String, source: CalibrationError },
}

/// Parses calibration text (`label` names it in errors) and checks it against speakers named
/// `names` at `fs_hz`.
pub fn parse(text: &str, label: &str, fs_hz: u32, names: &[&str]) -> Result<PulseCalibration, CalibrationFileError> {
    let calibration: PulseCalibration = toml::from_str(text).map_err(|e| CalibrationFileError::Parse {
        path: label.to_string(),
        message: e.to_string().trim_end().to_string(),
    })?;
    calibration
        .check(fs_hz, names)
        .map_err(|source| CalibrationFileError::Mismatch {
            path: label.to_string(),
            source,
        })?;
    Ok(calibration)
}

/// Reads and checks the calibration at `path` (see [`parse`]).
pub fn read(path: &Path, fs_hz: u32, names: &[&str]) -> Result<PulseCalibration, CalibrationFileError> {
    let label = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| CalibrationFileError::Io {
        path: label.clone(),
        source,
    })?;
    parse(&text, &label, fs_hz, names)
}

/// The file's text: `header` (each line made a comment) and the calibration.
pub fn to_text(calibration: &PulseCalibration, header: &str) -> String {
    let mut text: String = header.lines().map(|l| format!("# {l}\n")).collect();
    text += &toml::to_string(calibration).expect("a calibration is plain numbers and strings");
    text
}

/// Writes `calibration` to `path` (see [`to_text`]).
pub fn write(path: &Path, calibration: &PulseCalibration, header: &str) -> Result<(), CalibrationFileError> {
    std::fs::write(path, to_text(calibration, header)).map_err(|source| CalibrationFileError::Io {
        path: path.display().to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::pulse_calibration::{PositionSource, SpeakerPulse, FORMAT};

    fn calibration() -> PulseCalibration {
        PulseCalibration {
            format: FORMAT.into(),
            sample_rate_hz: 48_000,
            positions: PositionSource::Known,
            recordings: 3,
            lead_samples: 16,
            speaker: ["S1", "S2"]
                .iter()
                .map(|n| SpeakerPulse {
                    name: n.to_string(),
                    chirps: 3,
                    pulse: (0..64).map(|i| (i as f32 * 0.3).sin()).collect(),
                })
                .collect(),
        }
    }

    #[test]
    fn round_trips_exactly() {
        let c = calibration();
        let text = to_text(&c, "made by a test\nsecond line");
        assert!(text.starts_with("# made by a test\n# second line\nformat = "));
        assert_eq!(parse(&text, "t", 48_000, &["S1", "S2"]).unwrap(), c);
        assert_eq!(c.checksum().len(), 16);
    }

    #[test]
    fn positions_parse_and_bad_lines_are_named() {
        let text = "# survey of 2026-12-18\nrec1.wav 0.5 -1.25 1.0\n\n  rec2.wav 0 0 2 # by the pipe\n";
        let got = parse_positions(text, "p.txt").unwrap();
        assert_eq!(
            got,
            vec![
                ("rec1.wav".into(), [0.5, -1.25, 1.0]),
                ("rec2.wav".into(), [0.0, 0.0, 2.0])
            ]
        );
        let e = parse_positions("a.wav 1 2\n", "p.txt").unwrap_err().to_string();
        assert_eq!(e, "p.txt line 1: expected `FILE X Y Z` (metres), got \"a.wav 1 2\"");
        let e = parse_positions("\na.wav 1 nan 3\n", "p.txt").unwrap_err().to_string();
        assert_eq!(e, "p.txt line 2: Y \"nan\" is not a finite number");
        let e = parse_positions("a.wav 1 2 3\na.wav 1 2 3\n", "p.txt")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "p.txt line 2: a.wav is listed twice (first on line 1)");
    }

    #[test]
    fn refuses_another_rig() {
        let text = to_text(&calibration(), "");
        let e = parse(&text, "t", 48_000, &["S1", "S3"]).unwrap_err().to_string();
        assert!(e.contains("speaker 1 is \"S2\", the configuration's is \"S3\""), "{e}");
        let e = parse(&text, "t", 44_100, &["S1", "S2"]).unwrap_err().to_string();
        assert!(e.contains("made at 48000 Hz"), "{e}");
        let e = parse("format = 3", "t", 48_000, &["S1"]).unwrap_err().to_string();
        assert!(e.starts_with("t: not a pulse calibration:"), "{e}");
    }
}
