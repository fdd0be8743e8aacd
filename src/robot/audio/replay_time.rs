//! When a replayed recording began, on the receiver clock that recorded it: from a sidecar
//! `<recording>.json` holding `{"start_utc": "<RFC 3339>"}` (the results log's time format), else
//! from a UTC timestamp in the file name (`rec-20261218T013000Z.wav`,
//! `20261218T013000.250Z.wav`, or RFC 3339 `2026-12-18T01:30:00Z.wav`), else unknown (the
//! replay then takes consecutive periods).
//!
//! A sidecar or a timestamp that is there but unreadable is an error naming the file: a replay
//! on a guessed time would show the daemon behaving on times the robot never had.

use std::path::Path;

use chrono::{DateTime, NaiveDateTime};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StartTimeError {
    #[error("{path}: {reason} (expected {{\"start_utc\": \"2026-12-18T01:30:00.000Z\"}})")]
    Sidecar { path: String, reason: String },
    #[error("{path}: the time in the file name, `{found}`, is not a UTC time: {reason}")]
    Name {
        path: String,
        found: String,
        reason: String,
    },
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Sidecar {
    start_utc: String,
}

/// Seconds since the Unix epoch of an RFC 3339 time.
fn rfc3339_s(text: &str) -> Result<f64, String> {
    let t = DateTime::parse_from_rfc3339(text).map_err(|e| format!("`{text}`: {e}"))?;
    Ok(t.timestamp_micros() as f64 / 1e6)
}

/// The start time a sidecar's text gives; `path` names it in errors.
pub fn parse_sidecar(text: &str, path: &str) -> Result<f64, StartTimeError> {
    let error = |reason: String| StartTimeError::Sidecar {
        path: path.to_string(),
        reason,
    };
    let sidecar: Sidecar = serde_json::from_str(text).map_err(|e| error(e.to_string()))?;
    rfc3339_s(&sidecar.start_utc).map_err(error)
}

/// The UTC timestamp in a file name, if it holds one: `None` when nothing in it looks like a
/// date and time (`YYYYmmddTHHMMSS` or `YYYY-mm-ddTHH:MM:SS`).
pub fn time_in_name(name: &str, path: &str) -> Option<Result<f64, StartTimeError>> {
    let bytes = name.as_bytes();
    let digits = |from: usize, n: usize| {
        bytes
            .get(from..from + n)
            .is_some_and(|d| d.iter().all(u8::is_ascii_digit))
    };
    let shape_at = |at: usize, shape: &[u8]| {
        bytes.get(at..at + shape.len()).is_some_and(|s| {
            s.iter()
                .zip(shape)
                .all(|(c, want)| if *want == b'd' { c.is_ascii_digit() } else { c == want })
        })
    };
    const BASIC: &[u8] = b"ddddddddTdddddd";
    const EXTENDED: &[u8] = b"dddd-dd-ddTdd:dd:dd";
    let (start, shape) = (0..bytes.len()).find_map(|at| {
        [BASIC, EXTENDED]
            .into_iter()
            .find(|shape| shape_at(at, shape) && (at == 0 || !bytes[at - 1].is_ascii_digit()))
            .map(|shape| (at, shape))
    })?;
    // The fraction and the zone that follow.
    let mut end = start + shape.len();
    if bytes.get(end) == Some(&b'.') && digits(end + 1, 1) {
        end += 1;
        while digits(end, 1) {
            end += 1;
        }
    }
    let zone = match bytes.get(end) {
        Some(b'Z' | b'z') => 1,
        Some(b'+' | b'-') if shape == EXTENDED && shape_at(end + 1, b"dd:dd") => 6,
        _ => 0,
    };
    let found = &name[start..end + zone];
    let error = |reason: String| StartTimeError::Name {
        path: path.to_string(),
        found: found.to_string(),
        reason,
    };
    if zone == 0 {
        return Some(Err(error("it has no zone: end it with Z (UTC)".into())));
    }
    Some(if shape == EXTENDED {
        rfc3339_s(found).map_err(error)
    } else {
        NaiveDateTime::parse_from_str(&found[..found.len() - 1], "%Y%m%dT%H%M%S%.f")
            .map(|t| t.and_utc().timestamp_micros() as f64 / 1e6)
            .map_err(|e| error(e.to_string()))
    })
}

/// The start time of the recording at `path`: its sidecar's, else its name's, else none.
pub fn start_time(path: &Path) -> Result<Option<f64>, StartTimeError> {
    let label = path.display().to_string();
    let mut sidecar = path.as_os_str().to_owned();
    sidecar.push(".json");
    let sidecar = Path::new(&sidecar);
    match std::fs::read_to_string(sidecar) {
        Ok(text) => return parse_sidecar(&text, &sidecar.display().to_string()).map(Some),
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(StartTimeError::Sidecar {
                path: sidecar.display().to_string(),
                reason: format!("cannot read: {e}"),
            })
        }
        Err(_) => {}
    }
    let name = path.file_name().map(|n| n.to_string_lossy()).unwrap_or_default();
    time_in_name(&name, &label).transpose()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 2026-12-18T01:30:00Z.
    const T: f64 = 1_797_557_400.0;

    #[test]
    fn names_give_their_utc_time_or_none() {
        for (name, expected) in [
            ("rec-20261218T013000Z.wav", Some(T)),
            ("20261218T013000.250Z.wav", Some(T + 0.25)),
            ("2026-12-18T01:30:00Z.wav", Some(T)),
            ("2026-12-18T03:30:00.5+02:00.wav", Some(T + 0.5)),
            ("rec_000.wav", None),
            ("take 12345678.wav", None),
        ] {
            let got = time_in_name(name, name).map(Result::unwrap);
            assert_eq!(got, expected, "{name}");
        }
    }

    #[test]
    fn a_bad_time_in_a_name_is_an_error_naming_it() {
        for (name, says) in [
            ("rec-20261218T013000.wav", "no zone"),
            ("20261340T013000Z.wav", "out of range"),
            ("2026-02-30T01:30:00Z.wav", "out of range"),
            ("20261218T256000Z.wav", "out of range"),
        ] {
            let e = time_in_name(name, name).unwrap().unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(says), "{name}: {e}");
        }
    }

    #[test]
    fn sidecars_give_their_time_or_a_named_error() {
        assert_eq!(
            parse_sidecar(r#"{"start_utc": "2026-12-18T01:30:00.000Z"}"#, "a.json"),
            Ok(T)
        );
        for (text, says) in [
            ("", "EOF"),
            (r#"{"start_utc": "yesterday"}"#, "`yesterday`"),
            (r#"{"start_utc": 1797557400}"#, "invalid type"),
            (r#"{"start": "2026-12-18T01:30:00Z"}"#, "unknown field"),
            (r#"{"start_utc": "2026-12-18T01:30:00"}"#, "premature end"),
        ] {
            let e = parse_sidecar(text, "a.wav.json").unwrap_err().to_string();
            assert!(e.contains("a.wav.json") && e.contains(says), "{text}: {e}");
        }
    }

    #[test]
    fn the_sidecar_wins_over_the_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("20261218T013000Z.wav");
        assert_eq!(start_time(&path), Ok(Some(T)));
        std::fs::write(
            dir.path().join("20261218T013000Z.wav.json"),
            r#"{"start_utc": "2026-12-18T01:30:10Z"}"#,
        )
        .unwrap();
        assert_eq!(start_time(&path), Ok(Some(T + 10.0)));
        assert_eq!(start_time(&dir.path().join("plain.wav")), Ok(None));
    }
}
