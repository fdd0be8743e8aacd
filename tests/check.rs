//! `fishloc check FILE.wav` through the binary, on recordings `fishloc simulate` made: the
//! advice follows the level (fine, too quiet, clipping), and the chirps are found wherever they
//! fall in a window a period long. (`check --record` through ALSA: tests/alsa_capture.rs.)

mod common;

use std::path::Path;

use fishloc::config::Config;
use fishloc::io::wav::{self, OutputFormat};

const RECEIVER: &str = "0.5,-0.8,1.3";

fn fishloc(args: &[&str], dir: &Path) -> std::process::Output {
    let out = common::fishloc().args(args).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    out
}

fn simulate(dir: &Path, name: &str, snr_db: &str) {
    fishloc(
        &[
            "simulate",
            "--position",
            RECEIVER,
            "--snr-db",
            snr_db,
            "--seed",
            "4",
            "-o",
            name,
        ],
        dir,
    );
}

fn check_json(dir: &Path, name: &str) -> serde_json::Value {
    let out = fishloc(&["check", "--json", name], dir);
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The microphone channel of `name`, scaled by `gain` (clamped to full scale) and placed `at_s`
/// into `seconds` of the recording's own quiet start, repeated.
fn rewrite(dir: &Path, from: &str, to: &str, gain: f32, at_s: f64, seconds: f64) {
    let config = Config::default();
    let audio = wav::read(&dir.join(from)).unwrap();
    let mono: Vec<f32> = audio
        .interleaved
        .iter()
        .step_by(audio.channels)
        .map(|v| v * gain)
        .collect();
    let fs = config.fs();
    let quiet = &mono[..(0.4 * fs) as usize];
    let mut out: Vec<f32> = quiet.iter().copied().cycle().take((seconds * fs) as usize).collect();
    let at = (at_s * fs) as usize;
    let end = (at + mono.len()).min(out.len());
    out[at..end].copy_from_slice(&mono[..end - at]);
    wav::write_mono(&dir.join(to), &out, config.sample_rate_hz, OutputFormat::S32Stereo).unwrap();
}

#[test]
fn the_advice_follows_the_level() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    simulate(dir, "loud.wav", "30");
    simulate(dir, "quiet.wav", "-10");
    rewrite(dir, "loud.wav", "clipped.wav", 4.0, 0.0, 2.5);

    let fine = check_json(dir, "loud.wav");
    assert_eq!(fine["advice"]["verdict"], "fine", "{fine}");
    assert_eq!(fine["fix"]["status"], "fix", "{fine}");
    let threshold = fine["threshold_db"].as_f64().unwrap();
    for c in fine["chirps"].as_array().unwrap() {
        assert_eq!(c["heard"], true, "{c}");
        let (snr, margin) = (c["snr_db"].as_f64().unwrap(), c["margin_db"].as_f64().unwrap());
        assert!(margin > 0.0 && (snr - threshold - margin).abs() < 0.11, "{c}");
    }
    let peak = fine["level"]["peak_dbfs"].as_f64().unwrap();
    assert!(peak < 0.0 && fine["level"]["clipped_samples"] == 0, "{fine}");

    let quiet = check_json(dir, "quiet.wav");
    assert_eq!(quiet["advice"]["verdict"], "too_quiet", "{quiet}");
    let below: Vec<&serde_json::Value> = quiet["chirps"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["margin_db"].as_f64().is_none_or(|m| m < 0.0))
        .collect();
    assert!(!below.is_empty(), "{quiet}");
    for c in below {
        assert_eq!(c["heard"], false, "{c}");
        let name = c["speaker"].as_str().unwrap();
        assert!(quiet["advice"]["text"].as_str().unwrap().contains(name), "{quiet}");
    }

    let clipped = check_json(dir, "clipped.wav");
    assert_eq!(clipped["advice"]["verdict"], "clipping", "{clipped}");
    assert!(clipped["level"]["clipped_samples"].as_u64().unwrap() > 0, "{clipped}");
    // Every chirp clipped, none too hard to time: the fix stands on their inflated sigmas
    // (issue 15 item 5), the record names them, and its 95 % error covers the truth.
    let fix = &clipped["fix"];
    assert_eq!(fix["status"], "fix", "{clipped}");
    let speakers = fix["speakers"].as_array().unwrap();
    assert!(
        speakers
            .iter()
            .all(|s| s["clipped_samples"].as_u64().is_some_and(|c| c > 0) && s["used"] == true),
        "{clipped}"
    );
    let truth: Vec<f64> = RECEIVER.split(',').map(|v| v.parse().unwrap()).collect();
    let at = |k: usize| fix["position_m"][k].as_f64().unwrap();
    let (horizontal, vertical) = ((at(0) - truth[0]).hypot(at(1) - truth[1]), (at(2) - truth[2]).abs());
    assert!(
        horizontal <= fix["error_m"]["horizontal_95"].as_f64().unwrap()
            && vertical <= fix["error_m"]["vertical_95"].as_f64().unwrap(),
        "{clipped}"
    );

    // The advice says so: every speaker named as used with a wider error, none left out, and
    // the level still to be lowered.
    let advice = clipped["advice"]["text"].as_str().unwrap();
    let (_, used) = advice
        .split_once("used with a wider error: ")
        .unwrap_or_else(|| panic!("{clipped}"));
    for s in speakers {
        let named = format!("{} ({} samples)", s["name"].as_str().unwrap(), s["clipped_samples"]);
        assert!(used.contains(&named), "{named}: {clipped}");
    }
    assert!(
        !advice.contains("left out") && advice.contains("lower the"),
        "{clipped}"
    );

    // The sentences say the same.
    let text = String::from_utf8(fishloc(&["check", "clipped.wav"], dir).stdout).unwrap();
    assert!(
        text.contains("advice: clipping:") && text.contains("used with a wider error") && text.contains("level: peak"),
        "{text}"
    );
}

/// A window a period and more long (what `check --record` records) with the transmission in
/// its middle: found by the whole-window search, located where `simulate` put the receiver.
#[test]
fn the_chirps_are_found_anywhere_in_a_long_window() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = Config::default();
    simulate(dir, "rec.wav", "30");
    let at_s = 6.3;
    rewrite(dir, "rec.wav", "long.wav", 1.0, at_s, config.search_window_s());
    let long = check_json(dir, "long.wav");
    let short = check_json(dir, "rec.wav");
    assert!((long["seconds"].as_f64().unwrap() - config.search_window_s()).abs() < 1e-3);
    assert_eq!(long["advice"]["verdict"], "fine", "{long}");
    assert_eq!(long["fix"]["status"], "fix", "{long}");
    for (l, s) in long["chirps"]
        .as_array()
        .unwrap()
        .iter()
        .zip(short["chirps"].as_array().unwrap())
    {
        let moved = l["arrival_s"].as_f64().unwrap() - s["arrival_s"].as_f64().unwrap();
        assert!((moved - at_s).abs() < 1e-4, "{l} vs {s}");
    }
    let p: Vec<f64> = RECEIVER.split(',').map(|v| v.parse().unwrap()).collect();
    let fix = long["fix"]["position_m"].as_array().unwrap();
    let error: f64 = fix
        .iter()
        .zip(&p)
        .map(|(f, t)| (f.as_f64().unwrap() - t).powi(2))
        .sum::<f64>();
    assert!(error.sqrt() < 0.1, "{long}");
}
