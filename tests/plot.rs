//! `fishloc plot`: a simulated recording drawn as a PNG of the documented size, its command panel
//! drawn from the fix's transmission start and not at all without a fix.

mod common;

use fishloc::config::Config;
use fishloc::core::arrivals::LocateHints;
use fishloc::core::command::{command_chirp, CommandBank, SEARCH_BEFORE_S};
use fishloc::core::pipeline::Locator;
use fishloc::core::protocol::FinCommand;
use fishloc::io::wav::{self, OutputFormat};
use fishloc::tools::plot::{plot_recording, recording_png_size, CommandPanel};

#[test]
fn plot_command_draws_a_png() {
    let tmp = tempfile::tempdir().unwrap();
    let (rec, png) = (tmp.path().join("rec.wav"), tmp.path().join("rec.png"));
    simulate(&rec, "25");
    plot(&rec, &png);
}

/// `fishloc simulate` of a receiver at (0.77, -0.77, 1.87) m at `snr_db` into `rec`.
fn simulate(rec: &std::path::Path, snr_db: &str) {
    let out = common::fishloc()
        .args([
            "simulate",
            "--position",
            "0.77,-0.77,1.87",
            "--snr-db",
            snr_db,
            "--seed",
            "3",
            "-o",
        ])
        .arg(rec)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// `fishloc plot REC -o PNG`: a PNG of the documented size; what it printed.
fn plot(rec: &std::path::Path, png: &std::path::Path) -> String {
    let out = common::fishloc()
        .arg("plot")
        .arg(rec)
        .arg("-o")
        .arg(png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(common::png_size(png), recording_png_size());
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn plot_of_a_recording_with_a_command_chirp_draws_a_png() {
    let tmp = tempfile::tempdir().unwrap();
    let config = Config::default();
    let recording = recording_with_right_command(&config, tmp.path(), 0.4871);
    let (rec, png) = (tmp.path().join("rec.wav"), tmp.path().join("rec.png"));
    wav::write_mono(&rec, &recording, config.sample_rate_hz, OutputFormat::S32Stereo).unwrap();
    let out = common::fishloc()
        .arg("plot")
        .arg(&rec)
        .arg("-o")
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(common::png_size(&png), fishloc::tools::plot::recording_png_size());
}

#[test]
fn plot_says_and_draws_what_locate_decides_of_a_clipped_recording() {
    let tmp = tempfile::tempdir().unwrap();
    let (rec, clipped, png) = (
        tmp.path().join("rec.wav"),
        tmp.path().join("clipped.wav"),
        tmp.path().join("clipped.png"),
    );
    simulate(&rec, "30");
    // Every chirp hundreds of samples at full scale: too hard to time.
    let audio = wav::read(&rec).unwrap();
    let mono: Vec<f32> = audio
        .interleaved
        .iter()
        .step_by(audio.channels)
        .map(|v| (v * 1000.0).clamp(-1.0, 1.0))
        .collect();
    wav::write_mono(&clipped, &mono, audio.sample_rate, OutputFormat::S32Stereo).unwrap();
    let out = common::fishloc().arg("locate").arg(&clipped).output().unwrap();
    let record: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(record["reason_code"], "clipped", "{record}");
    let said = plot(&clipped, &png);
    let reason = record["reason"].as_str().unwrap();
    assert!(said.contains(reason), "plot said {said:?}, locate {reason:?}");
}

#[test]
fn plot_of_a_missing_file_names_it() {
    let tmp = tempfile::tempdir().unwrap();
    let out = common::fishloc()
        .args(["plot", "/nonexistent/rec.wav", "-o"])
        .arg(tmp.path().join("x.png"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/rec.wav"));
}

/// The transmitter file with a "right" command chirp as heard at (-1.2, 1.5, 0.6) m, the
/// transmission starting `start_s` into the window.
fn recording_with_right_command(config: &Config, dir: &std::path::Path, start_s: f64) -> Vec<f32> {
    let tx_path = dir.join("tx.wav");
    let out = common::fishloc()
        .args(["transmit", "--command", "right", "--write"])
        .arg(&tx_path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    common::hear_transmission(config, &wav::read(&tx_path).unwrap(), [-1.2, 1.5, 0.6], start_s, 9)
}

#[test]
fn the_command_panel_is_drawn_from_the_fixs_transmission_start() {
    let tmp = tempfile::tempdir().unwrap();
    let config = Config::default();
    let setup = config.setup();
    let hints = LocateHints::from_setup(&setup);
    // Well away from the expected start, so that drawing from it would put the segment elsewhere.
    let start_s = 0.4871;
    let samples = recording_with_right_command(&config, tmp.path(), start_s);
    let outcome = Locator::new(&setup).locate(&samples, &hints);
    let fix_start_s = CommandBank::new(&setup).transmission_start_s(&outcome).expect("a fix");
    let png = tmp.path().join("rec.png");
    let panel = plot_recording(&config, &samples, &outcome, &hints, &png).unwrap();
    assert_eq!(common::png_size(&png), recording_png_size());
    let CommandPanel::Heard {
        transmission_start_s,
        decision,
        traces,
    } = &panel
    else {
        panic!("{panel:?}");
    };
    assert_eq!(*transmission_start_s, fix_start_s);
    assert!((fix_start_s - start_s).abs() < 1e-3, "{fix_start_s} vs {start_s}");
    assert_eq!(
        decision.detected.map(|d| d.command),
        Some(FinCommand::Right),
        "{decision:?}"
    );
    assert!(
        panel.caption(&config).contains("detected right"),
        "{}",
        panel.caption(&config)
    );
    let fs = config.fs() * (1.0 + hints.sample_clock_ppm * 1e-6);
    let segment_start = ((fix_start_s + config.commands.at_s - SEARCH_BEFORE_S) * fs).floor() as usize;
    for trace in traces.iter() {
        assert_eq!(trace.first_sample, segment_start, "{:?}", trace.command);
    }
    // The "right" filter peaks where its chirp arrives: at_s after the fix's start plus the flight.
    let right = traces.iter().find(|t| t.command == FinCommand::Right).unwrap();
    let peak = (0..right.envelope.len())
        .max_by(|&a, &b| right.envelope[a].total_cmp(&right.envelope[b]))
        .unwrap();
    let peak_after_due_s =
        (right.first_sample + peak * right.step_samples) as f64 / config.fs() - (fix_start_s + config.commands.at_s);
    let max_flight_s = config.detection.max_range_m / config.sound_speed_m_s;
    assert!(
        (-0.005..max_flight_s + 0.005).contains(&peak_after_due_s),
        "peak {peak_after_due_s} s after the command was due"
    );
}

#[test]
fn without_a_fix_no_command_is_drawn_and_the_plot_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    let config = Config::default();
    let setup = config.setup();
    let hints = LocateHints::from_setup(&setup);
    // Only a "right" command chirp, due at the expected start: no localization chirps, no fix.
    let mut samples = vec![0.0f32; config.window_samples()];
    let chirp = command_chirp(&setup, FinCommand::Right);
    let due = ((hints.expected_start_s + config.commands.at_s + 0.003) * config.fs()) as usize;
    for (v, c) in samples[due..].iter_mut().zip(chirp.samples()) {
        *v = 0.05 * c;
    }
    let mut state = 7u64;
    for v in samples.iter_mut() {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *v += ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 1e-3;
    }
    let outcome = Locator::new(&setup).locate(&samples, &hints);
    assert!(outcome.verdict.fix().is_none(), "{:?}", outcome.verdict);
    // From the expected start the bank would call it "right": what the plot used to draw.
    let guessed = CommandBank::new(&setup).classify(&samples, hints.expected_start_s, hints.sample_clock_ppm);
    assert_eq!(
        guessed.detected.map(|d| d.command),
        Some(FinCommand::Right),
        "{guessed:?}"
    );
    let png = tmp.path().join("rec.png");
    let panel = plot_recording(&config, &samples, &outcome, &hints, &png).unwrap();
    assert_eq!(panel, CommandPanel::NoFix);
    assert!(
        panel.caption(&config).contains("no fix: no command heard"),
        "{}",
        panel.caption(&config)
    );
    assert_eq!(common::png_size(&png), recording_png_size());
}

/// Runs the simulated daemon for `cycles` cycles with `extra` arguments; its results log.
fn sim_results_log(dir: &std::path::Path, cycles: u32, extra: &[&str]) -> std::path::PathBuf {
    let log = dir.join("results.jsonl");
    let out = common::fishloc()
        .args(["run", "--sim", "--cycles", &cycles.to_string(), "--results"])
        .arg(&log)
        .args(extra)
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    log
}

fn smooth(log: &std::path::Path) -> Vec<serde_json::Value> {
    let out = common::fishloc().arg("smooth").arg(log).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The field names docs/TRACKING.md lists for the SMOOTHED record.
fn documented_smoothed_fields() -> Vec<String> {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/TRACKING.md")).unwrap();
    let table = doc
        .split("### The smoothed track's record")
        .nth(1)
        .expect("docs/TRACKING.md documents the SMOOTHED record");
    let table = table.split("\n#").next().unwrap();
    let mut fields: Vec<String> = table
        .lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .filter_map(|l| l.split('`').next())
        .map(String::from)
        .collect();
    fields.sort();
    fields
}

#[test]
fn plot_of_a_results_log_draws_the_track_and_smooth_writes_it() {
    let tmp = tempfile::tempdir().unwrap();
    let log = sim_results_log(tmp.path(), 20, &[]);
    let png = tmp.path().join("track.png");
    let out = common::fishloc()
        .arg("plot")
        .arg(&log)
        .args(["--every", "4", "-o"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Not a terminal: no progress bar on stderr.
    assert!(out.stderr.is_empty(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(common::png_size(&png), fishloc::tools::track_plot::track_png_size());

    let records = smooth(&log);
    assert_eq!(records.len(), 20, "every cycle of the simulated run has a track");
    let documented = documented_smoothed_fields();
    for (k, r) in records.iter().enumerate() {
        let mut fields: Vec<String> = r.as_object().unwrap().keys().cloned().collect();
        fields.sort();
        assert_eq!(fields, documented, "record {k}: {r}");
        assert_eq!(r["class"], "SMOOTHED");
        assert_eq!(r["cycle"], k as u64);
        // The smoother uses every cycle: its sigmas are never above the filter's (0.1 mm rounding).
        for axis in 0..3 {
            let (s, f) = (
                r["error_m"]["sigma"][axis].as_f64().unwrap(),
                r["filtered_error_m"]["sigma"][axis].as_f64().unwrap(),
            );
            assert!(
                s <= f + 1e-4,
                "record {k} axis {axis}: smoothed sigma {s} > filtered {f}"
            );
        }
    }
    // The last cycle's smoothed estimate is its filtered one; the first one's is narrower.
    let last = &records[19];
    assert_eq!(last["position_m"], last["filtered_position_m"]);
    let sigma_z = |r: &serde_json::Value, key: &str| r[key]["sigma"][2].as_f64().unwrap();
    assert!(sigma_z(&records[0], "error_m") < sigma_z(&records[0], "filtered_error_m"));
    assert_eq!(records[0]["verdict"], "initialised");
}

#[test]
fn a_search_window_is_not_tracked_and_the_track_starts_after_it() {
    let tmp = tempfile::tempdir().unwrap();
    // 1.5 s off: the first normal window misses the transmission and the daemon searches.
    let log = sim_results_log(tmp.path(), 6, &["--sim-clock-offset-s", "1.5"]);
    let text = std::fs::read_to_string(&log).unwrap();
    let states: Vec<String> = text
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["state"]
                .as_str()
                .unwrap()
                .to_string()
        })
        .collect();
    assert!(states.iter().any(|s| s == "searching"), "{states:?}");
    let records = smooth(&log);
    let cycles: Vec<u64> = records.iter().map(|r| r["cycle"].as_u64().unwrap()).collect();
    let last_search = states.iter().rposition(|s| s == "searching").unwrap() as u64;
    assert!(
        !cycles.is_empty() && cycles.iter().all(|&c| c > last_search),
        "{cycles:?} vs {states:?}"
    );
    assert_eq!(records[0]["verdict"], "initialised");
    let png = tmp.path().join("track.png");
    let out = common::fishloc()
        .arg("plot")
        .arg(&log)
        .arg("-o")
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(common::png_size(&png), fishloc::tools::track_plot::track_png_size());
}

#[test]
fn plot_says_how_it_tells_a_recording_from_a_results_log() {
    let out = common::fishloc().args(["plot", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(help.contains("RIFF") && help.contains("results log"), "{help}");
}
