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
