//! Bench replay, as gpsd's gpsfake: `fishloc run` with `audio.backend = "wav"` replays a directory
//! of recordings through the real daemon off the robot, with logged fins, on a replay clock: one
//! recording per period, as fast as they are located.

mod common;

use std::path::Path;

use fishloc::config::{Config, DEFAULT_TOML};
use fishloc::io::wav::{self, OutputFormat};

/// The receiver clock's error in every recording: it hears each transmission this late.
const CLOCK_OFFSET_S: f64 = 0.02;
const RECEIVER: [f64; 3] = [1.0, 0.5, 1.0];

fn fishloc(args: &[&str], dir: &Path) -> std::process::Output {
    let out = common::fishloc()
        .args(args)
        .current_dir(dir)
        .env("RUST_LOG", "info")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    out
}

/// `dir/replay.toml`: the default config replaying the recordings in `dir/rec`.
fn write_replay_config(dir: &Path) {
    let text = DEFAULT_TOML
        .replace("backend = \"alsa\"", "backend = \"wav\"")
        .replace("replay = []", "replay = [\"rec\"]");
    std::fs::write(dir.join("replay.toml"), text).unwrap();
}

/// `fishloc simulate` of the receiver at `RECEIVER`, its clock `CLOCK_OFFSET_S` ahead, into
/// `dir/rec/name`.
fn simulate_recording(dir: &Path, name: &str, seed: impl ToString) {
    let (position, offset) = (RECEIVER.map(|v| v.to_string()).join(","), CLOCK_OFFSET_S.to_string());
    let out = format!("rec/{name}");
    let seed = seed.to_string();
    let args = [
        "simulate",
        "--position",
        &position,
        "--clock-offset-s",
        &offset,
        "--seed",
        &seed,
        "-o",
        &out,
    ];
    fishloc(&args, dir);
}

/// rec0, rec2, rec3 from `fishloc simulate`; rec1 the tank's sound of `transmit --write --command
/// left`; all with the receiver clock `CLOCK_OFFSET_S` ahead.
fn recordings(dir: &Path, config: &Config) {
    let recs = dir.join("rec");
    std::fs::create_dir(&recs).unwrap();
    for k in [0, 2, 3] {
        simulate_recording(dir, &format!("rec{k}.wav"), k);
    }
    fishloc(&["transmit", "--write", "tx.wav", "--command", "left"], dir);
    let tx = wav::read(&dir.join("tx.wav")).unwrap();
    let start_s = config.capture.pre_roll_s + CLOCK_OFFSET_S;
    let heard = common::hear_transmission(config, &tx, RECEIVER, start_s, 9);
    wav::write_mono(
        &recs.join("rec1.wav"),
        &heard,
        config.sample_rate_hz,
        OutputFormat::S32Stereo,
    )
    .unwrap();
}

/// `fin <name> on|off at <s> s` lines of the log: (fin, on, clock s).
fn fin_transitions(stderr: &str) -> Vec<(String, bool, f64)> {
    stderr
        .lines()
        .filter_map(|line| {
            let rest = &line[line.find("] fin ")? + 6..];
            let words: Vec<&str> = rest.split_whitespace().collect();
            match words.as_slice() {
                [fin, state, "at", time, "s"] => Some((fin.to_string(), *state == "on", time.parse().ok()?)),
                _ => None,
            }
        })
        .collect()
}

fn utc_s(record: &serde_json::Value) -> f64 {
    let time = record["time_utc"].as_str().unwrap();
    chrono::DateTime::parse_from_rfc3339(time).unwrap().timestamp_millis() as f64 / 1e3
}

#[test]
fn a_directory_of_recordings_replays_through_the_daemon_with_logged_fins() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = Config::default();
    recordings(dir, &config);
    write_replay_config(dir);
    let out = fishloc(
        &[
            "run",
            "--config",
            "replay.toml",
            "--fins",
            "logged",
            "--results",
            "results.jsonl",
        ],
        dir,
    );
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    let shown = format!("stdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(stderr.contains("WAV replay of 4 recording(s)"), "{shown}");

    // One line per recording, on stdout and in the results log, each a fix.
    assert_eq!(stdout.lines().filter(|l| l.starts_with('#')).count(), 4, "{shown}");
    let results = std::fs::read_to_string(dir.join("results.jsonl")).unwrap();
    let records: Vec<serde_json::Value> = results.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(records.len(), 4, "{results}");
    let period_s = config.schedule.period_s;
    for (k, r) in records.iter().enumerate() {
        assert_eq!(r["status"], "fix", "cycle {k}: {r}");
        // Consecutive periods on the replay clock (the window moves by the tracked offset).
        if k > 0 {
            let step = utc_s(r) - utc_s(&records[k - 1]);
            assert!((step - period_s).abs() < 0.05, "cycle {k}: {step} s after the previous");
        }
        // The tracker moved the window by the offset it learned, and the replay gave the moved
        // window the recording from its opening: every cycle measures the receiver's offset,
        // not the offset plus the correction.
        let measured = r["clock"]["measured_offset_s"].as_f64().unwrap();
        assert!((measured - CLOCK_OFFSET_S).abs() < 2e-4, "cycle {k}: {}", r["clock"]);
    }
    let last_clock = &records[3]["clock"];
    assert!(
        (last_clock["correction_s"].as_f64().unwrap() - CLOCK_OFFSET_S).abs() < 2e-4,
        "{last_clock}"
    );

    // The command is heard in rec1 alone, and the fins run it out on the replay clock.
    let commands: Vec<&serde_json::Value> = records.iter().map(|r| &r["command"]).collect();
    assert_eq!(commands[1]["name"], "left", "{}", records[1]);
    for k in [0, 2, 3] {
        assert!(commands[k].is_null(), "cycle {k}: {}", records[k]);
    }
    assert_eq!(
        records[1]["fins"],
        serde_json::json!({"tail": true, "left": true, "right": false})
    );
    let transitions = fin_transitions(&stderr);
    eprintln!("{stdout}fin transitions (fin, on, replay clock s): {transitions:?}");
    // Obeyed once the window has closed (a capture returns then, on the replay clock too).
    let commanded_at = utc_s(&records[1]) - config.capture.pre_roll_s + config.capture.window_s;
    for fin in ["tail", "left"] {
        let ons: Vec<f64> = transitions.iter().filter(|t| t.0 == fin && t.1).map(|t| t.2).collect();
        // Oscillating at its frequency for command_duration_s: about 2 Hz * 5 s = 10 pulses.
        let pattern = if fin == "tail" {
            config.fins.tail
        } else {
            config.fins.left
        };
        let pulses = pattern.frequency_hz * config.fins.command_duration_s;
        assert!(
            (ons.len() as f64 - pulses).abs() <= 1.0,
            "{fin}: {} pulses: {shown}",
            ons.len()
        );
        for t in &ons {
            let after = t - commanded_at;
            assert!(
                after >= -0.01 && after < config.fins.command_duration_s + 1.0,
                "{fin} on {after} s after"
            );
        }
    }
    assert!(transitions.iter().all(|t| t.0 != "right"), "{transitions:?}");
    let last = |fin: &str| transitions.iter().rev().find(|t| t.0 == fin).unwrap().1;
    assert!(!last("tail") && !last("left"), "the fins end off: {transitions:?}");
    assert_eq!(
        records[2]["fins"],
        serde_json::json!({"tail": false, "left": false, "right": false})
    );
}

/// Without `--fins`, `fins.output` chooses; `simulated` keeps the levels in memory (each results
/// line shows them) and logs no pin change.
#[test]
fn the_config_chooses_the_fins() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = Config::default();
    recordings(dir, &config);
    let text = DEFAULT_TOML
        .replace("backend = \"alsa\"", "backend = \"wav\"")
        .replace("replay = []", "replay = [\"rec\"]")
        .replace("output = \"gpio\"", "output = \"simulated\"");
    std::fs::write(dir.join("replay.toml"), text).unwrap();
    let out = fishloc(&["run", "--config", "replay.toml", "--results", "results.jsonl"], dir);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(fin_transitions(&stderr).is_empty(), "{stderr}");
    let results = std::fs::read_to_string(dir.join("results.jsonl")).unwrap();
    let records: Vec<serde_json::Value> = results.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(records.len(), 4);
    assert_eq!(records[1]["command"]["name"], "left");
    assert_eq!(records[1]["fins"]["left"], true);
}

/// Recordings that carry their start times (two by name, the rest by sidecar) with a gap of three
/// periods: the replay clock starts at the first, each record is stamped with its recording's
/// time, the gap is silence, so the daemon loses the transmission after `lost_after_cycles`
/// windows, searches, finds it in the recordings after the gap and tracks again with the clock
/// offset they were made with, as on the robot.
#[test]
fn recordings_with_start_times_replay_at_those_times_and_a_gap_is_searched_across() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = Config::default();
    let recs = dir.join("rec");
    std::fs::create_dir(&recs).unwrap();
    // 2027-01-15T08:00:00Z; each recording begins at an unmoved window's opening.
    let t0_s = 1.8e9;
    let period_s = config.schedule.period_s;
    let opens_s = (config.schedule.offset_s - config.capture.pre_roll_s).rem_euclid(period_s);
    let periods = [0u32, 1, 5, 6, 7, 8];
    for (n, k) in periods.iter().enumerate() {
        let start_s = t0_s + opens_s + f64::from(*k) * period_s;
        let start = chrono::DateTime::from_timestamp_millis((start_s * 1e3).round() as i64).unwrap();
        let name = if n < 2 {
            format!("rec{n}-{}.wav", start.format("%Y%m%dT%H%M%S%.3fZ"))
        } else {
            let sidecar = format!(r#"{{"start_utc": "{}"}}"#, start.to_rfc3339());
            std::fs::write(recs.join(format!("rec{n}.wav.json")), sidecar).unwrap();
            format!("rec{n}.wav")
        };
        simulate_recording(dir, &name, n);
    }
    write_replay_config(dir);
    let out = fishloc(
        &[
            "run",
            "--config",
            "replay.toml",
            "--fins",
            "simulated",
            "--results",
            "results.jsonl",
        ],
        dir,
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let results = std::fs::read_to_string(dir.join("results.jsonl")).unwrap();
    let records: Vec<serde_json::Value> = results.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let summary: Vec<(u32, String, String)> = records
        .iter()
        .map(|r| {
            let k = ((utc_s(r) - config.capture.pre_roll_s - opens_s - t0_s) / period_s).round() as u32;
            (
                k,
                r["state"].as_str().unwrap().into(),
                r["status"].as_str().unwrap().into(),
            )
        })
        .collect();
    eprintln!("{stdout}(period, state, status): {summary:?}");
    let lost_after = config.acquisition.lost_after_cycles;
    assert_eq!(lost_after, 3, "the expectation below is written for 3");
    let tracking_fix = |k: u32| (k, "tracking".to_string(), "fix".to_string());
    let expected = vec![
        tracking_fix(0),
        tracking_fix(1),
        // The gap: silence, heard as nothing, three windows running.
        (2, "tracking".into(), "no_signal".into()),
        (3, "tracking".into(), "no_signal".into()),
        (4, "tracking".into(), "no_signal".into()),
        // A search window from period 5's opening covers period 6 too.
        (5, "searching".into(), "fix".into()),
        tracking_fix(7),
        tracking_fix(8),
    ];
    assert_eq!(summary, expected, "{results}");
    for r in records.iter().filter(|r| r["status"] == "fix") {
        let measured = r["clock"]["measured_offset_s"].as_f64().unwrap();
        assert!((measured - CLOCK_OFFSET_S).abs() < 2e-4, "{}", r["clock"]);
    }
    // Found by the search, so known modulo the period only, and the window follows it.
    assert_eq!(records[5]["clock"]["period_ambiguous"], true, "{}", records[5]);
    let last_correction = records[7]["clock"]["correction_s"].as_f64().unwrap();
    assert!((last_correction - CLOCK_OFFSET_S).abs() < 2e-4, "{}", records[7]);
}
