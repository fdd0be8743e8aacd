//! `fishloc status`: what the results log says of the robot, for an operator at the surface.
//!
//! Input: the results log's text (one JSON results line per cycle, docs/RECORDS.md; a torn last
//! line, as a crash or a full disk leaves it, is skipped) and the time now. Output: a [`Status`]:
//! whether the last cycle was tracking or searching, the last fix's age and quality, the clock's
//! offset and drift, capture overruns and how many times each command was obeyed, in JSON and as
//! one sentence. Fields are read by name, so a log written by another schema version still reads
//! as far as its fields go; a line that is not a results line is an error naming it.

use std::collections::BTreeMap;
use std::fmt;

use serde::Serialize;
use serde_json::Value;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatusError {
    #[error("the results log has no cycle yet")]
    Empty,
    #[error("line {line} is not a results line: {why}")]
    NotAResultsLine { line: usize, why: String },
}

/// The last fix the log holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LastFix {
    pub cycle: u64,
    /// Seconds from the fix's transmission (`time_utc`) to now.
    pub age_s: f64,
    pub position_m: [f64; 3],
    pub horizontal_95_m: f64,
    pub vertical_95_m: f64,
    pub verified: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// `tracking` or `searching`: the last cycle's.
    pub state: String,
    pub last_cycle: u64,
    /// Seconds from the last cycle's transmission to now.
    pub last_cycle_age_s: f64,
    pub cycles: usize,
    pub fixes: usize,
    pub last_fix: Option<LastFix>,
    /// The last cycle's receiver clock offset (s) and drift (ppm), and whether whole periods of
    /// the offset are unknown.
    pub clock_offset_s: Option<f64>,
    pub clock_drift_ppm: Option<f64>,
    pub period_ambiguous: bool,
    pub xruns: u64,
    /// Commands obeyed, by name.
    pub commands: BTreeMap<String, usize>,
}

impl Status {
    /// The status of `log` (a results log's text) at `now_unix_s`.
    pub fn of_log(log: &str, now_unix_s: f64) -> Result<Status, StatusError> {
        let mut lines: Vec<&str> = log.lines().filter(|l| !l.trim().is_empty()).collect();
        // Only the last line can be torn: the sink writes whole lines.
        if lines.last().is_some_and(|l| serde_json::from_str::<Value>(l).is_err()) {
            lines.pop();
        }
        let (mut fixes, mut commands, mut last_fix, mut last) = (0, BTreeMap::new(), None, None);
        for (index, text) in lines.iter().enumerate() {
            let bad = |why: &str| StatusError::NotAResultsLine {
                line: index + 1,
                why: why.to_string(),
            };
            let record: Value = serde_json::from_str(text).map_err(|e| bad(&e.to_string()))?;
            let cycle = record["cycle"].as_u64().ok_or_else(|| bad("no `cycle`"))?;
            let age_s = record["time_utc"]
                .as_str()
                .and_then(|t| chrono::DateTime::parse_from_rfc3339(t).ok())
                .map(|t| now_unix_s - t.timestamp_millis() as f64 / 1e3)
                .ok_or_else(|| bad("no `time_utc` in RFC 3339"))?;
            if record["status"] == "fix" {
                fixes += 1;
                let position: Vec<f64> = record["position_m"]
                    .as_array()
                    .map(|p| p.iter().filter_map(Value::as_f64).collect())
                    .unwrap_or_default();
                let [x, y, z] = position[..] else {
                    return Err(bad("a fix without `position_m`"));
                };
                last_fix = Some(LastFix {
                    cycle,
                    age_s,
                    position_m: [x, y, z],
                    horizontal_95_m: record["error_m"]["horizontal_95"].as_f64().unwrap_or(f64::NAN),
                    vertical_95_m: record["error_m"]["vertical_95"].as_f64().unwrap_or(f64::NAN),
                    verified: record["verified"].as_bool().unwrap_or(false),
                });
            }
            if let Some(name) = record["command"]["name"].as_str() {
                *commands.entry(name.to_string()).or_insert(0) += 1;
            }
            last = Some((record, cycle, age_s));
        }
        let (record, last_cycle, last_cycle_age_s) = last.ok_or(StatusError::Empty)?;
        Ok(Status {
            state: record["state"].as_str().unwrap_or("tracking").to_string(),
            last_cycle,
            last_cycle_age_s,
            cycles: lines.len(),
            fixes,
            last_fix,
            clock_offset_s: record["clock"]["offset_s"].as_f64(),
            clock_drift_ppm: record["clock"]["drift_ppm"].as_f64(),
            period_ambiguous: record["clock"]["period_ambiguous"].as_bool().unwrap_or(false),
            xruns: record["xruns"].as_u64().unwrap_or(0),
            commands,
        })
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} (cycle {}, {:.0} s ago); ",
            self.state, self.last_cycle, self.last_cycle_age_s
        )?;
        match &self.last_fix {
            Some(fix) => write!(
                f,
                "last fix {:.0} s ago (cycle {}) at ({:.2}, {:.2}, {:.2}) m, 95 % {:.0} cm across / {:.0} cm deep, {}; ",
                fix.age_s,
                fix.cycle,
                fix.position_m[0],
                fix.position_m[1],
                fix.position_m[2],
                fix.horizontal_95_m * 100.0,
                fix.vertical_95_m * 100.0,
                if fix.verified { "verified" } else { "unverified" }
            )?,
            None => f.write_str("no fix yet; ")?,
        }
        write!(f, "{} of {} cycles fixed; ", self.fixes, self.cycles)?;
        match (self.clock_offset_s, self.clock_drift_ppm) {
            (Some(offset), Some(drift)) => write!(
                f,
                "clock {:+.3} ms, {:+.1} ppm{}; ",
                offset * 1e3,
                drift,
                if self.period_ambiguous {
                    " (whole periods unknown)"
                } else {
                    ""
                }
            )?,
            _ => f.write_str("clock not measured yet; ")?,
        }
        write!(f, "{} capture overrun(s); commands: ", self.xruns)?;
        if self.commands.is_empty() {
            f.write_str("none")
        } else {
            let counts: Vec<String> = self.commands.iter().map(|(name, n)| format!("{name} {n}")).collect();
            f.write_str(&counts.join(", "))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(cycle: u64, second: u32, fix: bool, command: Option<&str>) -> String {
        let mut record = serde_json::json!({
            "class": "FIX", "schema": 5, "status": if fix { "fix" } else { "no_signal" },
            "cycle": cycle, "state": if fix { "tracking" } else { "searching" },
            "time_utc": format!("2026-12-18T00:00:{second:02}.000Z"),
            "clock": {"offset_s": 0.25, "drift_ppm": -3.0, "period_ambiguous": false},
            "xruns": cycle,
        });
        if fix {
            record["position_m"] = serde_json::json!([1.0, -0.5, 1.25]);
            record["error_m"] = serde_json::json!({"horizontal_95": 0.12, "vertical_95": 0.3});
            record["verified"] = Value::Bool(true);
        }
        if let Some(name) = command {
            record["command"] = serde_json::json!({"name": name, "snr_db": 30.0, "margin_db": 12.0});
        }
        record.to_string()
    }

    const NOW: f64 = 1_797_552_000.0 + 60.0; // 2026-12-18T00:01:00Z

    #[test]
    fn the_last_cycle_and_the_last_fix_are_told_apart() {
        let log = [
            line(0, 0, true, Some("left")),
            line(1, 10, true, Some("left")),
            line(2, 20, true, Some("right")),
            line(3, 30, false, None),
        ]
        .join("\n");
        let status = Status::of_log(&log, NOW).unwrap();
        assert_eq!((status.state.as_str(), status.last_cycle), ("searching", 3));
        assert_eq!((status.cycles, status.fixes), (4, 3));
        assert!((status.last_cycle_age_s - 30.0).abs() < 1e-9);
        let fix = status.last_fix.as_ref().unwrap();
        assert_eq!((fix.cycle, fix.position_m), (2, [1.0, -0.5, 1.25]));
        assert!((fix.age_s - 40.0).abs() < 1e-9);
        assert_eq!(
            status.commands,
            BTreeMap::from([("left".into(), 2), ("right".into(), 1)])
        );
        assert_eq!(status.xruns, 3);
        let sentence = status.to_string();
        assert!(sentence.starts_with("searching (cycle 3, 30 s ago); last fix 40 s ago (cycle 2)"));
        assert!(sentence.contains("3 of 4 cycles fixed; clock +250.000 ms, -3.0 ppm; 3 capture overrun(s)"));
        assert!(sentence.ends_with("commands: left 2, right 1"), "{sentence}");
    }

    #[test]
    fn a_torn_last_line_is_skipped_but_a_bad_line_inside_is_named() {
        let whole = [line(0, 0, true, None), line(1, 10, false, None)].join("\n");
        let torn = format!("{whole}\n{{\"cyc");
        assert_eq!(Status::of_log(&torn, NOW).unwrap().cycles, 2);
        let inside = format!("{}\nnot json\n{}", line(0, 0, true, None), line(1, 10, true, None));
        assert!(matches!(
            Status::of_log(&inside, NOW),
            Err(StatusError::NotAResultsLine { line: 2, .. })
        ));
        let no_cycle = "{\"class\":\"FIX\"}\n{\"class\":\"FIX\"}";
        let e = Status::of_log(no_cycle, NOW).unwrap_err();
        assert_eq!(e.to_string(), "line 1 is not a results line: no `cycle`");
        assert_eq!(Status::of_log("", NOW), Err(StatusError::Empty));
        assert_eq!(Status::of_log("{\"cyc", NOW), Err(StatusError::Empty));
    }
}
