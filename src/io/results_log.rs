//! Reading a results log back (docs/RECORDS.md, "The results line"): each line's time, window
//! state, fix and per-speaker pseudoranges, as the tracking filter takes them.
//!
//! Input: the log's text (or its path) and the [`Setup`] the daemon ran with (speaker names and
//! positions, sound speed, pre-roll). Output: a [`ResultsLog`], one [`LoggedCycle`] per
//! non-blank line. Only fields that exist at schema 5 are read, and schema 7's `sound_speed.m_s`
//! where a line has it, so logs of later (additive) versions read the same; a line of a schema newer than this build's
//! ([`SCHEMA_VERSION`]) is refused, since this code cannot know what it changed, and so is one older
//! than [`OLDEST_SCHEMA`] (no per-speaker `sigma_m`). A line that is not JSON, lacks a field
//! or has one of the wrong type or range is a [`ResultsLogError`] naming its line and field.
//!
//! The clock: a pseudorange is the range plus c × (expected start + receiver offset −
//! correction), the expected start being `capture.pre_roll_s` into the window
//! (src/robot/daemon.rs), so the part the schedule put there is
//! `scheduled_bias_m` = c × (pre-roll − `clock.correction_s`), and the filter's clock offset is
//! the receiver's. c is the speed the line was located at (`sound_speed.m_s`, schema 7: the
//! daemon takes it from the water's temperature each cycle), the configured one on older lines. The time of a cycle on the transmitter's schedule is `time_utc` less the
//! correction and the clock steps (`clock.stepped_s`). Each cycle was located with the drift the
//! line before it logged (`clock.drift_ppm`) as its sample-clock hint, which the filter needs to
//! know (0 before the first line).

use std::path::{Path, PathBuf};

use serde_json::{Map, Value};

use crate::core::report::SCHEMA_VERSION;
use crate::core::setup::Setup;
use crate::core::solution::Measurement;

/// The oldest schema whose lines carry what the filter needs (`speakers[].sigma_m`, schema 3).
pub const OLDEST_SCHEMA: u64 = 3;

#[derive(Debug, thiserror::Error)]
pub enum ResultsLogError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("line {line}: not a JSON object: {reason}")]
    Json { line: usize, reason: String },
    #[error("line {line}: field `{field}` {problem}")]
    Field {
        line: usize,
        field: String,
        problem: String,
    },
    #[error(
        "line {line}: schema {schema} is newer than this fishloc reads (up to {SCHEMA_VERSION}); read the log with the \
         fishloc that wrote it, or a later one"
    )]
    NewerSchema { line: usize, schema: u64 },
    #[error(
        "line {line}: schema {schema} is older than {OLDEST_SCHEMA}: its speakers carry no `sigma_m`, which the \
         filter weighs each pseudorange with"
    )]
    OlderSchema { line: usize, schema: u64 },
    #[error(
        "line {line}: {logged} speakers, but the config has {configured}: was the log written with another config?"
    )]
    SpeakerCount {
        line: usize,
        logged: usize,
        configured: usize,
    },
    #[error(
        "line {line}: speaker {index} is `{logged}`, but the config's is `{configured}`: was the log written with \
         another config?"
    )]
    SpeakerName {
        line: usize,
        index: usize,
        logged: String,
        configured: String,
    },
    #[error("line {line}: the cycle's time is {seconds:.3} s before the previous line's (time_utc less correction and clock steps)")]
    TimeBackwards { line: usize, seconds: f64 },
    #[error("the results log holds no results line")]
    Empty,
}

/// A logged fix: what the daemon reported.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedFix {
    pub position_m: [f64; 3],
    /// 1-sigma along x, y, z (m).
    pub sigma_m: [f64; 3],
    pub horizontal_95_m: f64,
    pub vertical_95_m: f64,
}

/// One results line, as the filter takes it.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedCycle {
    /// Line number in the log (from 1).
    pub line: usize,
    pub cycle: u64,
    /// A search window (its clock offset is known only modulo the period).
    pub searching: bool,
    pub time_utc: String,
    /// Seconds on the transmitter's schedule (Unix time): `time_utc` less correction and steps.
    pub time_s: f64,
    /// The speed of sound the line's metres are reckoned at (m/s): its `sound_speed.m_s`, else
    /// the configured one.
    pub sound_speed_m_s: f64,
    /// c × (pre-roll − correction) (m): see the module's note on the clock.
    pub scheduled_bias_m: f64,
    /// The daemon's receiver clock drift after this cycle (`clock.drift_ppm`): the sample-clock hint
    /// the next cycle's pseudoranges were computed with.
    pub drift_ppm: f64,
    /// The heard speakers' pseudoranges and sigmas.
    pub measurements: Vec<Measurement>,
    /// Per measurement: whether the fix used it.
    pub used: Vec<bool>,
    pub fix: Option<LoggedFix>,
}

/// A whole log, in its order.
#[derive(Debug, Clone, PartialEq)]
pub struct ResultsLog {
    pub cycles: Vec<LoggedCycle>,
}

/// Reads the log at `path`; `progress` is told how many bytes are done now and then.
pub fn read(path: &Path, setup: &Setup, progress: &mut dyn FnMut(usize, usize)) -> Result<ResultsLog, ResultsLogError> {
    let text = std::fs::read_to_string(path).map_err(|source| ResultsLogError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, setup, progress)
}

/// Parses a log's text; `progress(done, total)` in bytes, every 256 lines and at the end.
pub fn parse(text: &str, setup: &Setup, progress: &mut dyn FnMut(usize, usize)) -> Result<ResultsLog, ResultsLogError> {
    let mut cycles: Vec<LoggedCycle> = Vec::new();
    let mut done = 0;
    for (index, line) in text.split_inclusive('\n').enumerate() {
        done += line.len();
        if index % 256 == 0 {
            progress(done, text.len());
        }
        if line.trim().is_empty() {
            continue;
        }
        let cycle = parse_line(index + 1, line, setup)?;
        if let Some(previous) = cycles.last() {
            if cycle.time_s < previous.time_s {
                return Err(ResultsLogError::TimeBackwards {
                    line: cycle.line,
                    seconds: previous.time_s - cycle.time_s,
                });
            }
        }
        cycles.push(cycle);
    }
    progress(text.len(), text.len());
    if cycles.is_empty() {
        return Err(ResultsLogError::Empty);
    }
    Ok(ResultsLog { cycles })
}

/// One line's fields, each looked up by name with the line's number for its errors.
struct Fields<'a> {
    line: usize,
    object: &'a Map<String, Value>,
    prefix: String,
}

impl<'a> Fields<'a> {
    fn error(&self, name: &str, problem: impl Into<String>) -> ResultsLogError {
        ResultsLogError::Field {
            line: self.line,
            field: format!("{}{name}", self.prefix),
            problem: problem.into(),
        }
    }

    fn get(&self, name: &str) -> Result<&'a Value, ResultsLogError> {
        self.object.get(name).ok_or_else(|| self.error(name, "is missing"))
    }

    fn number(&self, name: &str) -> Result<f64, ResultsLogError> {
        self.get(name)?
            .as_f64()
            .filter(|v| v.is_finite())
            .ok_or_else(|| self.error(name, "is not a number"))
    }

    fn optional_number(&self, name: &str) -> Result<Option<f64>, ResultsLogError> {
        match self.object.get(name) {
            None => Ok(None),
            Some(_) => self.number(name).map(Some),
        }
    }

    fn integer(&self, name: &str) -> Result<u64, ResultsLogError> {
        self.get(name)?
            .as_u64()
            .ok_or_else(|| self.error(name, "is not a whole number, 0 or more"))
    }

    fn string(&self, name: &str) -> Result<&'a str, ResultsLogError> {
        self.get(name)?
            .as_str()
            .ok_or_else(|| self.error(name, "is not a string"))
    }

    fn boolean(&self, name: &str) -> Result<bool, ResultsLogError> {
        self.get(name)?
            .as_bool()
            .ok_or_else(|| self.error(name, "is not true or false"))
    }

    fn triple(&self, name: &str) -> Result<[f64; 3], ResultsLogError> {
        let bad = || self.error(name, "is not an array of three numbers");
        let values = self.get(name)?.as_array().filter(|a| a.len() == 3).ok_or_else(bad)?;
        let mut out = [0.0; 3];
        for (o, v) in out.iter_mut().zip(values) {
            *o = v.as_f64().filter(|v| v.is_finite()).ok_or_else(bad)?;
        }
        Ok(out)
    }

    fn object(&self, name: &str) -> Result<Fields<'a>, ResultsLogError> {
        let object = self
            .get(name)?
            .as_object()
            .ok_or_else(|| self.error(name, "is not an object"))?;
        Ok(Fields {
            line: self.line,
            object,
            prefix: format!("{}{name}.", self.prefix),
        })
    }
}

/// Parses line `line` (numbered from 1).
pub fn parse_line(line: usize, text: &str, setup: &Setup) -> Result<LoggedCycle, ResultsLogError> {
    let value: Value = serde_json::from_str(text).map_err(|e| ResultsLogError::Json {
        line,
        reason: e.to_string(),
    })?;
    let object = value.as_object().ok_or_else(|| ResultsLogError::Json {
        line,
        reason: "the line is JSON but not an object".into(),
    })?;
    let fields = Fields {
        line,
        object,
        prefix: String::new(),
    };
    let schema = fields.integer("schema")?;
    if schema > u64::from(SCHEMA_VERSION) {
        return Err(ResultsLogError::NewerSchema { line, schema });
    }
    if schema < OLDEST_SCHEMA {
        return Err(ResultsLogError::OlderSchema { line, schema });
    }
    let class = fields.string("class")?;
    if class != "FIX" {
        return Err(fields.error("class", format!("is \"{class}\", not \"FIX\"")));
    }
    let cycle = fields.integer("cycle")?;
    // `state` is new in schema 5: every window before was a normal one.
    let searching = match object.get("state") {
        None if schema < 5 => false,
        _ => match fields.string("state")? {
            "tracking" => false,
            "searching" => true,
            other => return Err(fields.error("state", format!("is \"{other}\", not tracking or searching"))),
        },
    };
    let time_utc = fields.string("time_utc")?.to_string();
    let utc = chrono::DateTime::parse_from_rfc3339(&time_utc).map_err(|e| {
        let problem = if time_utc.is_empty() {
            "is empty (the receiver clock was out of range): the cycle's time is unknown".to_string()
        } else {
            format!("is not an RFC 3339 time: {e}")
        };
        fields.error("time_utc", problem)
    })?;
    let clock = fields.object("clock")?;
    let correction_s = clock.number("correction_s")?;
    let stepped_s = clock.number("stepped_s")?;
    let drift_ppm = clock.number("drift_ppm")?;
    let utc_s = utc.timestamp() as f64 + f64::from(utc.timestamp_subsec_nanos()) * 1e-9;
    let time_s = utc_s - correction_s - stepped_s;
    // `sound_speed` is new in schema 7.
    let sound_speed_m_s = match object.get("sound_speed") {
        None => setup.sound_speed_m_s,
        Some(_) => {
            let speed = fields.object("sound_speed")?;
            match speed.number("m_s")? {
                c if c > 0.0 => c,
                c => return Err(speed.error("m_s", format!("is {c}: a speed of sound must be positive"))),
            }
        }
    };
    let scheduled_bias_m = sound_speed_m_s * (setup.capture.pre_roll_s - correction_s);
    if !(time_s.is_finite() && scheduled_bias_m.is_finite()) {
        return Err(clock.error("correction_s", "puts the cycle's time out of range"));
    }

    let speakers = fields
        .get("speakers")?
        .as_array()
        .ok_or_else(|| fields.error("speakers", "is not an array"))?;
    if speakers.len() != setup.speakers.len() {
        return Err(ResultsLogError::SpeakerCount {
            line,
            logged: speakers.len(),
            configured: setup.speakers.len(),
        });
    }
    let (mut measurements, mut used) = (Vec::new(), Vec::new());
    for (index, (speaker, configured)) in speakers.iter().zip(&setup.speakers).enumerate() {
        let name = format!("speakers[{index}]");
        let s = Fields {
            line,
            object: speaker
                .as_object()
                .ok_or_else(|| fields.error(&name, "is not an object"))?,
            prefix: format!("{name}."),
        };
        let logged = s.string("name")?;
        if logged != configured.name {
            return Err(ResultsLogError::SpeakerName {
                line,
                index,
                logged: logged.to_string(),
                configured: configured.name.clone(),
            });
        }
        let heard = s.boolean("heard")?;
        let pseudorange_m = s.optional_number("pseudorange_m")?;
        let sigma_m = s.optional_number("sigma_m")?;
        match (pseudorange_m, sigma_m) {
            (Some(pseudorange_m), Some(sigma_m)) => {
                if !heard {
                    return Err(s.error("pseudorange_m", "is given for a speaker not heard"));
                }
                if sigma_m <= 0.0 {
                    return Err(s.error("sigma_m", format!("is {sigma_m}: a sigma must be positive")));
                }
                measurements.push(Measurement {
                    speaker: index,
                    pseudorange_m,
                    sigma_m,
                });
                used.push(s.boolean("used")?);
            }
            (Some(_), None) => return Err(s.error("sigma_m", "is missing beside a pseudorange_m")),
            (None, Some(_)) => return Err(s.error("pseudorange_m", "is missing beside a sigma_m")),
            (None, None) => {}
        }
    }
    let fix = match fields.string("status")? {
        "fix" => {
            let error = fields.object("error_m")?;
            Some(LoggedFix {
                position_m: fields.triple("position_m")?,
                sigma_m: error.triple("sigma")?,
                horizontal_95_m: error.number("horizontal_95")?,
                vertical_95_m: error.number("vertical_95")?,
            })
        }
        "no_signal" | "rejected" => None,
        other => return Err(fields.error("status", format!("is \"{other}\", not fix, no_signal or rejected"))),
    };
    Ok(LoggedCycle {
        line,
        cycle,
        searching,
        time_utc,
        time_s,
        sound_speed_m_s,
        scheduled_bias_m,
        drift_ppm,
        measurements,
        used,
        fix,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const LINE: &str = r#"{"class":"FIX","schema":5,"status":"fix","mode":"pseudorange","position_m":[0.8876,0.2021,1.7647],"clock_bias_s":0.53039848,"error_m":{"sigma":[0.0541,0.0478,0.1269],"horizontal_95":0.1328,"vertical_95":0.2487},"speakers":[{"name":"S1","heard":true,"pseudorange_m":789.2271,"used":true,"sigma_m":0.03},{"name":"S2","heard":true,"pseudorange_m":788.9791,"used":true,"sigma_m":0.03},{"name":"S3","heard":true,"pseudorange_m":788.106,"used":false,"sigma_m":0.5},{"name":"S4","heard":false,"used":false}],"cycle":7,"state":"tracking","time_utc":"2026-12-18T04:46:50.030Z","clock":{"offset_s":0.0309,"drift_ppm":49.8,"correction_s":0.030,"window_moved":true,"stepped_s":0.0,"period_ambiguous":false}}"#;

    fn setup() -> Setup {
        crate::config::Config::default().setup()
    }

    #[test]
    fn a_results_line_reads_as_the_filters_input() {
        let setup = setup();
        let c = parse_line(3, LINE, &setup).unwrap();
        assert_eq!((c.line, c.cycle, c.searching), (3, 7, false));
        assert_eq!(c.measurements.len(), 3);
        assert_eq!(c.measurements[2].speaker, 2);
        assert_eq!(c.measurements[2].sigma_m, 0.5);
        assert_eq!(c.used, vec![true, true, false]);
        let bias = setup.sound_speed_m_s * (setup.capture.pre_roll_s - 0.030);
        assert!((c.scheduled_bias_m - bias).abs() < 1e-9);
        // A schema 7 line's metres are at its own speed.
        let at_1447 = LINE.replacen(
            "\"schema\":5",
            "\"schema\":7,\"sound_speed\":{\"m_s\":1447.3,\"source\":\"water_temperature\"}",
            1,
        );
        let c7 = parse_line(3, &at_1447, &setup).unwrap();
        assert_eq!(c7.sound_speed_m_s, 1447.3);
        assert!((c7.scheduled_bias_m - 1447.3 * (setup.capture.pre_roll_s - 0.030)).abs() < 1e-9);
        assert!((c.time_s - (1_797_569_210.030 - 0.030)).abs() < 1e-6, "{}", c.time_s);
        assert_eq!(c.fix.unwrap().position_m, [0.8876, 0.2021, 1.7647]);
    }

    #[test]
    fn bad_lines_name_their_line_and_field() {
        let setup = setup();
        let cases: [(&str, &str); 10] = [
            ("\"sigma_m\":0.5", "`speakers[2].sigma_m` is -0.5"),
            ("\"correction_s\":0.030", "`clock.correction_s` is not a number"),
            ("\"time_utc\":\"2026-12-18T04:46:50.030Z\"", "`time_utc` is empty"),
            ("\"status\":\"fix\"", "`status` is \"maybe\""),
            (
                "\"position_m\":[0.8876,0.2021,1.7647]",
                "`position_m` is not an array of three numbers",
            ),
            ("\"schema\":5", "schema 99 is newer than this fishloc reads"),
            ("\"name\":\"S2\"", "speaker 1 is `X`"),
            ("\"state\":\"tracking\"", "`state` is \"diving\""),
            ("\"cycle\":7", "`cycle` is not a whole number"),
            ("\"schema\":5", "`sound_speed.m_s` is -1480"),
        ];
        let replacements = [
            "\"sigma_m\":-0.5",
            "\"correction_s\":\"soon\"",
            "\"time_utc\":\"\"",
            "\"status\":\"maybe\"",
            "\"position_m\":[0.8876,0.2021]",
            "\"schema\":99",
            "\"name\":\"X\"",
            "\"state\":\"diving\"",
            "\"cycle\":-7",
            "\"schema\":7,\"sound_speed\":{\"m_s\":-1480.0,\"source\":\"configured\"}",
        ];
        for ((from, message), to) in cases.iter().zip(replacements) {
            let e = parse_line(12, &LINE.replacen(from, to, 1), &setup)
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("line 12: "), "{e}");
            assert!(e.contains(message), "{from} → {to}: {e}");
        }
        let e = parse_line(2, "{\"schema\":", &setup).unwrap_err().to_string();
        assert!(e.starts_with("line 2: not a JSON object"), "{e}");
    }

    #[test]
    fn a_log_reads_in_order_and_refuses_time_going_back() {
        let setup = setup();
        let later = LINE
            .replace("04:46:50.030Z", "04:47:00.030Z")
            .replace("\"cycle\":7", "\"cycle\":8");
        let log = parse(&format!("{LINE}\n\n{later}\n"), &setup, &mut |_, _| {}).unwrap();
        assert_eq!(log.cycles.iter().map(|c| c.line).collect::<Vec<_>>(), vec![1, 3]);
        assert!((log.cycles[1].time_s - log.cycles[0].time_s - 10.0).abs() < 1e-6);
        let e = parse(&format!("{later}\n{LINE}\n"), &setup, &mut |_, _| {}).unwrap_err();
        assert!(matches!(e, ResultsLogError::TimeBackwards { line: 2, .. }), "{e}");
        assert!(matches!(
            parse(" \n", &setup, &mut |_, _| {}),
            Err(ResultsLogError::Empty)
        ));
    }
}
