//! The arrivals stage's integrity: the sequence is found wherever it starts, an onset before it
//! is not taken for a chirp, clicks are never chirps, and a silent end speaker never shifts the
//! labels (issue 15).

mod common;

use std::path::PathBuf;

use fishloc::config::{Config, Speaker};
use fishloc::core::arrivals::LocateHints;
use fishloc::core::capture::{to_mono, ChannelChoice};
use fishloc::core::pipeline::{Locator, Outcome, Status};
use fishloc::io::wav::RecordingReader;
use fishloc::sim::clip_eval::with_fifth_speaker;
use fishloc::sim::disturbance::{apply, Disturbance, STAGGER_RATES_HZ};
use fishloc::sim::tank::{Scenario, TankSimulator};

/// `$FISHLOC_EVAL_DEV_DIR`, else `../shared/eval-dev`; absent: `None` with a note, except under
/// CI, where absence fails.
fn eval_dev_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("FISHLOC_EVAL_DEV_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/eval-dev"));
    if dir.join("truth.jsonl").is_file() {
        return Some(dir);
    }
    assert!(
        !std::env::var("CI").is_ok_and(|v| v == "true"),
        "eval-dev not found in {} (set FISHLOC_EVAL_DEV_DIR); required under CI",
        dir.display()
    );
    eprintln!(
        "SKIPPED: eval-dev not found in {} (set FISHLOC_EVAL_DEV_DIR)",
        dir.display()
    );
    None
}

/// Each speaker's arrival must be within `tolerance` samples of the truth (`None`: unheard).
fn assert_labels(outcome: &Outcome, truth: &[Option<f64>], tolerance: f64, what: &str) {
    assert_eq!(outcome.speakers.len(), truth.len(), "{what}");
    for (k, (heard, expected)) in outcome.speakers.iter().zip(truth).enumerate() {
        match (heard.arrival_sample, expected) {
            (Some(a), Some(e)) => assert!((a - e).abs() < tolerance, "{what}: speaker {k} at {a}, truly {e}"),
            (None, None) => {}
            (a, e) => panic!("{what}: speaker {k} found {a:?}, truly {e:?}"),
        }
    }
}

#[test]
fn eval_dev_late_starts_keep_their_labels() {
    let Some(dir) = eval_dev_dir() else { return };
    let dataset = fishloc::io::dataset::load(&dir, &Config::default()).unwrap();
    // The start offset and the true arrivals are columns the scorer does not read.
    let truth = std::fs::read_to_string(dir.join("truth.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = truth.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let mut reader = RecordingReader::default();
    let mut samples = Vec::new();
    let mut checked = 0;
    for (recording, t) in dataset.recordings.iter().zip(&lines) {
        assert_eq!(t["file"], recording.truth.file.as_str());
        let late = t["offset_s"].as_f64().is_some_and(|s| s >= 0.7);
        if !late || t["expected"] != "fix" || t["kind"] != "core" || t["snr_db"].as_f64().is_none_or(|s| s < 10.0) {
            continue;
        }
        let config = &dataset.configs[recording.config].1;
        let setup = config.setup();
        let capture = reader.read(&recording.path, config, &mut samples).unwrap();
        let mut locator = Locator::new(&setup);
        let outcome = locator.locate_capture(&samples, &capture, &LocateHints::from_setup(&setup));
        let expected: Vec<Option<f64>> = t["arrival_samples"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64())
            .collect();
        // The arrivals carry the microphone's group delay (about a sample); a slot shift is 9600.
        assert_labels(&outcome, &expected, 8.0, &recording.truth.file);
        assert_eq!(outcome.verdict.status(), Status::Fix, "{}", recording.truth.file);
        checked += 1;
    }
    assert!(checked >= 6, "only {checked} late-start recordings");
}

/// The rig with four speakers, or geometry B's six on the wall.
fn config(speakers: usize) -> Config {
    let mut config = Config::default();
    if speakers == 6 {
        let template = config.speakers[0].clone();
        config.speakers = (0..6)
            .map(|i| {
                let a = std::f64::consts::PI / 3.0 * i as f64;
                Speaker {
                    name: format!("S{}", i + 1),
                    position_m: [3.4 * a.cos(), 3.4 * a.sin(), 0.35 + 0.42 * i as f64],
                    ..template.clone()
                }
            })
            .collect();
        config.commands.at_s = 1.6;
    }
    config
}

/// A transmission starting `start_s` into the window, preceded by the transmitter file's onset
/// one first-chirp time earlier: its dither switching on with a pop, as a sound card does.
fn late_start_with_onset(config: &Config, position: [f64; 3], start_s: f64, seed: u64) -> (Vec<f32>, Vec<Option<f64>>) {
    let setup = config.setup();
    let sim = TankSimulator::new(&setup);
    let mut scenario = Scenario::at(position);
    scenario.snr_db = 30.0;
    scenario.seed = seed;
    scenario.clock_offset_s = start_s - setup.capture.pre_roll_s;
    let mut x = Vec::new();
    let truth = sim.render(&scenario, &mut x).unwrap();
    let loud = 300.0 * truth.noise_rms;
    let onset = truth.transmission_start_s;
    let disturbances = [
        Disturbance::Pop {
            at_s: onset,
            amplitude: loud,
            decay_s: 2e-4,
        },
        Disturbance::ClickTrain {
            rate_hz: 1.0,
            first_s: onset,
            amplitude: loud,
            ring_s: 0.0,
        },
        Disturbance::Onset {
            at_s: onset,
            duration_s: 0.83,
            rms: 3.0 * truth.noise_rms,
            seed,
        },
    ];
    apply(&disturbances, &mut x, setup.fs());
    (x, truth.direct_arrival_samples.iter().map(|&s| Some(s)).collect())
}

#[test]
fn an_onset_before_a_late_start_is_no_chirp() {
    for speakers in [4, 6] {
        let config = config(speakers);
        let mut locator = Locator::new(&config.setup());
        let hints = LocateHints::from_setup(&config.setup());
        for (i, start_s) in [0.7, 0.8, 0.95, 0.05, 1.3].into_iter().enumerate() {
            // Not x = -0.7: there speaker 3 comes out 5 samples early (a wrong fix, 0.4 m off)
            // with no disturbance at any start, on main too: a path-resolution fault of its own.
            let position = [0.5 - 0.25 * i as f64, 0.8, 1.2];
            let (x, truth) = late_start_with_onset(&config, position, start_s, 40 + i as u64);
            let outcome = locator.locate(&x, &hints);
            let what = format!("{speakers} speakers, start {start_s} s");
            if truth.iter().flatten().any(|&a| a + 480.0 > x.len() as f64) {
                // The last chirp runs past the window: the ones heard fit one slot later just as
                // well, so no speaker is named.
                assert_eq!(outcome.verdict.reason_code(), Some("ambiguous_sequence"), "{what}");
                assert!(outcome.speakers.iter().all(|s| s.arrival_sample.is_none()), "{what}");
                continue;
            }
            assert_labels(&outcome, &truth, 2.0, &what);
            let fix = outcome
                .verdict
                .fix()
                .unwrap_or_else(|| panic!("{what}: {:?}", outcome.verdict));
            let error = fishloc::core::geometry::distance(fix.position_m, position);
            assert!(error < 0.1, "{what}: {error} m off");
        }
    }
}

/// Click trains at the stagger's rates, with and without a ring, up to just below full scale:
/// no chirp. Louder, the ADC clips the ringing clicks into square waves whose harmonics fall in
/// the chirp's band; those are never a fix (`locate_capture` names the clipping, or nothing
/// fits the sequence), but they need not be `no_signal`.
#[test]
fn click_trains_at_the_stagger_are_no_signal() {
    let config = config(4);
    let setup = config.setup();
    let sim = TankSimulator::new(&setup);
    let mut locator = Locator::new(&setup);
    let hints = LocateHints::from_setup(&setup);
    let (mut x, mut mono) = (Vec::new(), Vec::new());
    for (i, rate_hz) in STAGGER_RATES_HZ.into_iter().enumerate() {
        for ring_s in [0.0, 1e-3] {
            for clipping in [false, true] {
                let mut scenario = Scenario::at([0.0, 0.0, 1.0]);
                scenario.silent_speakers = vec![0, 1, 2, 3];
                scenario.seed = 90 + i as u64;
                let truth = sim.render(&scenario, &mut x).unwrap();
                // A quiet room: the noise 60 dB below full scale, the clicks 0.9 of it.
                let gain = 1e-3 / truth.noise_rms;
                x.iter_mut().for_each(|v| *v *= gain as f32);
                let amplitude = if clipping { 1000.0 } else { 0.9 };
                let clicks = Disturbance::ClickTrain {
                    rate_hz,
                    first_s: 0.13,
                    amplitude,
                    ring_s,
                };
                apply(&[clicks], &mut x, setup.fs());
                let capture = to_mono(&x, 1, ChannelChoice::Index(0), &mut mono).unwrap();
                assert_eq!(capture.clipped_samples > 0, clipping);
                let outcome = locator.locate_capture(&mono, &capture, &hints);
                let what = format!(
                    "{rate_hz} Hz, ring {ring_s} s, clipping {clipping}: {:?}",
                    outcome.verdict
                );
                if clipping {
                    assert_ne!(outcome.verdict.status(), Status::Fix, "{what}");
                } else {
                    assert_eq!(outcome.verdict.status(), Status::NoSignal, "{what}");
                }
            }
        }
    }
}

#[test]
fn a_silent_speaker_is_named_or_no_speaker_is() {
    let config = with_fifth_speaker(&config(4)).unwrap();
    let setup = config.setup();
    let sim = TankSimulator::new(&setup);
    let mut locator = Locator::new(&setup);
    let hints = LocateHints::from_setup(&setup);
    let mut x = Vec::new();
    for silent in 0..5 {
        for (i, start_s) in [0.35, 0.5, 0.85, 1.2].into_iter().enumerate() {
            let mut scenario = Scenario::at([0.6, -0.9, 1.4]);
            scenario.silent_speakers = vec![silent];
            scenario.seed = 200 + 10 * silent as u64 + i as u64;
            scenario.clock_offset_s = start_s - setup.capture.pre_roll_s;
            let truth = sim.render(&scenario, &mut x).unwrap();
            let outcome = locator.locate(&x, &hints);
            let what = format!("speaker {silent} silent, start {start_s} s");
            if silent == 0 || silent == 4 {
                // The four chirps fit one slot earlier or later just as well: no labels, no fix.
                assert_eq!(outcome.verdict.reason_code(), Some("ambiguous_sequence"), "{what}");
                assert!(outcome.speakers.iter().all(|s| s.arrival_sample.is_none()), "{what}");
            } else {
                let expected: Vec<Option<f64>> = (0..5)
                    .map(|k| (k != silent).then_some(truth.direct_arrival_samples[k]))
                    .collect();
                assert_labels(&outcome, &expected, 2.0, &what);
                assert_eq!(outcome.verdict.status(), Status::Fix, "{what}");
            }
        }
    }
}
