//! `fishloc transmit`: the transmitter file reproduces the authors' layout, and a recording of it
//! made in a (simulated) tank decodes to the true position with `fishloc locate`.

mod common;

use fishloc::config::{distance, Config};
use fishloc::core::command::CommandBank;
use fishloc::core::pipeline::{Locator, Verdict};
use fishloc::core::protocol::FinCommand;
use fishloc::core::signal::chirp::Chirp;
use fishloc::io::wav::{self, OutputFormat};

fn channel(audio: &wav::WavAudio, ch: usize) -> Vec<f32> {
    audio
        .interleaved
        .iter()
        .skip(ch)
        .step_by(audio.channels)
        .copied()
        .collect()
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| f64::from(*x) * f64::from(*y)).sum()
}

/// Lag at which `template` correlates best with `x` (brute force).
fn best_lag(x: &[f32], template: &[f32]) -> usize {
    (0..=x.len() - template.len())
        .max_by(|&a, &b| dot(&x[a..], template).abs().total_cmp(&dot(&x[b..], template).abs()))
        .unwrap()
}

/// `fishloc transmit --write DIR/tx.wav` with `extra_args`, read back.
fn write_transmitter_file(dir: &std::path::Path, extra_args: &[&str]) -> wav::WavAudio {
    let path = dir.join("tx.wav");
    let out = common::fishloc()
        .args(["transmit", "--write"])
        .arg(&path)
        .args(extra_args)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    wav::read(&path).unwrap()
}

#[test]
fn transmitter_file_reproduces_the_reference_layout() {
    let Some(dir) = common::reference_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let ours = write_transmitter_file(tmp.path(), &[]);
    let reference = wav::read(&dir.join("10ms_chirp_seq.wav")).unwrap();
    assert_eq!(
        (ours.channels, ours.sample_rate),
        (reference.channels, reference.sample_rate)
    );
    assert_eq!(ours.interleaved.len(), reference.interleaved.len(), "frames");
    let template = Chirp::localization(&Config::default().setup());
    for ch in 0..ours.channels {
        let (a, b) = (channel(&ours, ch), channel(&reference, ch));
        let (ours_at, reference_at) = (best_lag(&a, template.samples()), best_lag(&b, template.samples()));
        assert_eq!(ours_at, reference_at, "channel {ch}: chirp positions");
        assert_eq!(ours_at, (ch + 1) * 9600, "channel {ch}");
        let correlation = dot(&a, &b) / (dot(&a, &a) * dot(&b, &b)).sqrt();
        assert!(correlation > 0.99, "channel {ch}: correlation {correlation}");
    }
}

#[test]
fn transmitter_file_heard_in_the_tank_locates_to_the_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let config = Config::default();
    let tx = write_transmitter_file(tmp.path(), &[]);
    let receivers = [[0.77, -0.77, 1.87], [-1.2, 1.5, 0.6]];
    let mut recordings = Vec::new();
    for (k, receiver) in receivers.iter().enumerate() {
        let path = tmp.path().join(format!("rec{k}.wav"));
        let x = common::hear_transmission(&config, &tx, *receiver, 0.4871, 777);
        wav::write_mono(&path, &x, config.sample_rate_hz, OutputFormat::S32Stereo).unwrap();
        recordings.push(path);
    }
    let plots = tmp.path().join("plots");
    let out = common::fishloc()
        .arg("locate")
        .arg("--plot")
        .arg(&plots)
        .args(&recordings)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), receivers.len(), "{stdout}");
    for (line, receiver) in lines.iter().zip(receivers) {
        let record: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(record["status"], "fix", "{line}");
        let p: Vec<f64> = record["position_m"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let err = distance([p[0], p[1], p[2]], receiver);
        assert!(err < 0.01, "fix {p:?} is {err} m from {receiver:?}");
        let bias = record["clock_bias_s"].as_f64().unwrap();
        assert!((bias - 0.4871).abs() < 2e-5, "clock bias {bias}");
    }
    for k in 0..receivers.len() {
        let png = plots.join(format!("rec{k}.png"));
        assert_eq!(
            common::png_size(&png),
            fishloc::tools::plot::recording_png_size(),
            "{}",
            png.display()
        );
    }
}

/// `fishloc locate` on `recordings`: each FIX record, and stderr.
fn locate(recordings: &[std::path::PathBuf]) -> (Vec<serde_json::Value>, String) {
    let out = common::fishloc().arg("locate").args(recordings).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{stderr}");
    let stdout = String::from_utf8(out.stdout).unwrap();
    let records = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    (records, stderr)
}

/// A transmitter file made with `--command`, heard in the tank: `locate` reports that command
/// from the fix's start, and none for a file without one; with the sequence cut short (no fix) it
/// reports none, though the chirp is there.
#[test]
fn locate_reports_the_command_heard_after_a_fix() {
    let tmp = tempfile::tempdir().unwrap();
    let config = Config::default();
    let receiver = [-1.2, 1.5, 0.6];
    let start_s = 0.4871;
    let mut recordings = Vec::new();
    let mut expected = Vec::new();
    for (k, (args, name)) in [
        (&["--command", "left"][..], Some("left")),
        (&["--command", "right"][..], Some("right")),
        (&[][..], None),
    ]
    .into_iter()
    .enumerate()
    {
        let tx = write_transmitter_file(tmp.path(), args);
        let path = tmp.path().join(format!("rec{k}.wav"));
        let x = common::hear_transmission(&config, &tx, receiver, start_s, 40 + k as u64);
        wav::write_mono(&path, &x, config.sample_rate_hz, OutputFormat::S32Stereo).unwrap();
        recordings.push(path);
        expected.push(name);
    }
    let (records, stderr) = locate(&recordings);
    assert_eq!(records.len(), expected.len());
    for (record, name) in records.iter().zip(&expected) {
        assert_eq!(record["status"], "fix", "{record}");
        assert_eq!(record["schema"], fishloc::core::report::SCHEMA_VERSION);
        match name {
            Some(name) => {
                let command = &record["command"];
                assert_eq!(command["name"], *name, "{record}");
                let (snr, margin) = (
                    command["snr_db"].as_f64().unwrap(),
                    command["margin_db"].as_f64().unwrap(),
                );
                assert!(
                    snr >= config.commands.threshold_db && margin >= config.commands.margin_db,
                    "{record}"
                );
            }
            None => assert!(record.get("command").is_none(), "{record}"),
        }
    }
    assert!(!stderr.contains("no command reported"), "{stderr}");

    // The left command again, with speakers 2 to 4 cut out: no fix, so no command, though the
    // classifier finds it from the true start.
    let tx = write_transmitter_file(tmp.path(), &["--command", "left"]);
    let mut x = common::hear_transmission(&config, &tx, receiver, start_s, 50);
    let cut = |t: f64| ((start_s + t) * config.fs()) as usize;
    x[cut(0.35)..cut(0.9)].fill(0.0);
    let heard = CommandBank::new(&config.setup()).classify(&x, start_s, 0.0);
    assert_eq!(heard.detected.map(|d| d.command), Some(FinCommand::Left), "{heard:?}");
    let path = tmp.path().join("cut.wav");
    wav::write_mono(&path, &x, config.sample_rate_hz, OutputFormat::S32Stereo).unwrap();
    let (records, stderr) = locate(&[path]);
    assert_ne!(records[0]["status"], "fix", "{}", records[0]);
    assert!(records[0].get("command").is_none(), "{}", records[0]);
    assert!(
        stderr.contains("cut.wav: no command reported: no fix, and a command is only trusted from a fix"),
        "{stderr}"
    );
}

#[test]
fn command_chirp_in_the_transmitter_file_is_classified_after_the_tank() {
    let tmp = tempfile::tempdir().unwrap();
    let config = Config::default();
    let fs = config.fs();
    let receiver = [0.77, -0.77, 1.87];
    let start_s = 0.4871;
    let mut bank = CommandBank::new(&config.setup());
    let mut locator = Locator::new(&config.setup());
    let hints = fishloc::core::arrivals::LocateHints::from_setup(&config.setup());
    for (args, expected) in [(&["--command", "left"][..], Some(FinCommand::Left)), (&[][..], None)] {
        let tx = write_transmitter_file(tmp.path(), args);
        let frames = tx.interleaved.len() / tx.channels;
        if expected.is_some() {
            // The file runs to the end of the command chirp plus the 20 ms tail.
            let command_end = ((config.commands.at_s + config.commands.left.duration_s) * fs).round() as usize;
            assert_eq!(frames, command_end + 960, "{args:?}");
            let speaker = channel(&tx, config.commands.speaker);
            assert!(
                speaker[command_end - 480..command_end].iter().any(|&v| v != 0.0),
                "{args:?}"
            );
        } else {
            assert_eq!(frames, 39840, "{args:?}");
        }
        let recording = common::hear_transmission(&config, &tx, receiver, start_s, 31);
        let decision = bank.classify(&recording, start_s, 0.0);
        assert_eq!(decision.detected.map(|d| d.command), expected, "{args:?}: {decision:?}");
        let outcome = locator.locate(&recording, &hints);
        let Verdict::Fix(s) = &outcome.verdict else {
            panic!("{args:?}: {:?}", outcome.verdict)
        };
        let fix = s.position_m;
        let err = distance(fix, receiver);
        assert!(err < 0.01, "{args:?}: fix {fix:?} is {err} m from {receiver:?}");
    }
}

#[test]
fn play_without_the_alsa_feature_says_how_to_build() {
    if cfg!(feature = "alsa") {
        return;
    }
    let out = common::fishloc()
        .args(["transmit", "--play", "--cycles", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--features alsa"), "{stderr}");
}
