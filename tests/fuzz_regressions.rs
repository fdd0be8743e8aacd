//! Inputs that once made fishloc panic, hang, allocate without bound or accept what it should
//! refuse, found by the cargo-fuzz targets in `fuzz/` or while writing them (see
//! docs/RELIABILITY.md, "Fuzzing"), written out as literals. Each stays here so the fix cannot
//! silently regress.

use std::io::Cursor;
use std::path::Path;
use std::sync::Arc;

use fishloc::config::{Config, DEFAULT_TOML};
use fishloc::core::arrivals::LocateHints;
use fishloc::core::command::{self, CommandBank};
use fishloc::core::pipeline::{Locator, RejectReason, Verdict};
use fishloc::core::solution::{self, DepthMeasurement, Measurement, PreviousFix, Rejection, SolverSettings};
use fishloc::io::wav;
use fishloc::sim::tank::{Emission, Scenario, TankSimulator};

fn config_error(text: &str) -> String {
    Config::from_toml_str(text, "regression.toml")
        .expect_err("config should be refused")
        .to_string()
}

/// Speakers at 1e200 m: the coplanarity check's scatter overflowed to NaN, and `NaN < limit`
/// let the config through.
#[test]
fn huge_speaker_coordinates_are_refused() {
    let text = DEFAULT_TOML
        .replace("[-2.42, -2.42, 2.1376]", "[-1e200, -1e200, 2.1376]")
        .replace("[2.42, 2.42, 0.20144]", "[1e200, 1e200, 0.20144]");
    let e = config_error(&text);
    assert!(e.contains("speakers[0].position_m") && e.contains("within"), "{e}");
}

/// The solver's own coplanarity check had the same NaN hole; such geometry must be degenerate.
#[test]
fn solver_treats_overflowing_geometry_as_degenerate() {
    let mut settings = SolverSettings::new(&Config::default().setup());
    settings.speakers = vec![
        [-1e200, -1e200, 2.0],
        [-1e200, 1e200, 2.0],
        [1e200, 1e200, 0.2],
        [1e200, 0.0, 1.5],
    ];
    let measurements: Vec<Measurement> = (0..4)
        .map(|speaker| Measurement {
            speaker,
            pseudorange_m: 700.0,
            sigma_m: 0.03,
        })
        .collect();
    let rejected = solution::solve(&settings, &measurements).unwrap_err();
    assert_eq!(rejected.reason, Rejection::Degenerate);
}

/// `max_iterations` had no upper bound: a fit that never converges spun for as long as the
/// config said (2^32 steps is forever; the value also fits a 32-bit usize, as on the Pi).
#[test]
fn unbounded_solver_iterations_are_refused() {
    let e = config_error(&DEFAULT_TOML.replace("max_iterations = 20", "max_iterations = 4294967295"));
    assert!(
        e.contains("solver.max_iterations") && e.contains("between 1 and 1000"),
        "{e}"
    );
}

/// A window of 1e6 s (with a longer period and watchdog) was accepted, and `Locator::new`
/// then tried to allocate matched-filter buffers for 4.8e10 samples.
#[test]
fn unbounded_capture_window_is_refused() {
    let e = config_error(
        &DEFAULT_TOML
            .replace("window_s = 2.5", "window_s = 1.0e6")
            .replace("period_s = 10.0", "period_s = 2.0e6")
            .replace("watchdog_s = 30.0", "watchdog_s = 3.0e6"),
    );
    assert!(e.contains("capture.window_s") && e.contains("samples"), "{e}");
}

/// samples_locate crash: hints of 4.3e203 ppm and -7.6e286 s made the arrival detector's slot
/// width and expected position saturate their integer casts and overflow (`attempt to add with
/// overflow`, arrivals.rs). The pipeline now refuses such hints.
#[test]
fn absurd_hints_are_refused_not_overflowed() {
    let config = Config::default();
    let mut recording = Vec::new();
    TankSimulator::new(&config.setup())
        .render(&Scenario::at([0.77, -0.77, 1.87]), &mut recording)
        .unwrap();
    recording.iter_mut().for_each(|v| *v *= -2.931_973_5e19);
    let mut locator = Locator::new(&config.setup());
    let depth = |z_m, sigma_m| Some(DepthMeasurement { z_m, sigma_m });
    let previous = |position_m, within_m| Some(PreviousFix { position_m, within_m });
    for (expected_start_s, sample_clock_ppm, sample_clock_sigma_ppm, depth, previous_fix) in [
        (-7.591_661_382_143_598e286, 4.319_052_852_743_774e203, 0.0, None, None),
        (0.5, f64::NAN, 0.0, None, None),
        (f64::INFINITY, 0.0, 0.0, None, None),
        (0.5, 0.0, -1.0, None, None),
        (0.5, 0.0, f64::NAN, None, None),
        (0.5, 0.0, 0.0, depth(f64::NAN, 0.02), None),
        (0.5, 0.0, 0.0, depth(1.0, 0.0), None),
        (0.5, 0.0, 0.0, depth(1.0, f64::INFINITY), None),
        (0.5, 0.0, 0.0, None, previous([f64::NAN, 0.0, 1.0], 0.5)),
        (0.5, 0.0, 0.0, None, previous([0.0, 0.0, 1.0], -0.5)),
        (0.5, 0.0, 0.0, None, previous([0.0, 0.0, 1.0], f64::INFINITY)),
    ] {
        let hints = LocateHints {
            expected_start_s,
            sample_clock_ppm,
            sample_clock_sigma_ppm,
            depth,
            previous_fix,
        };
        let outcome = locator.locate(&recording, &hints);
        assert!(
            matches!(
                outcome.verdict,
                Verdict::Rejected {
                    reason: RejectReason::InvalidHints(_),
                    attempt: None
                }
            ),
            "{hints:?}: {:?}",
            outcome.verdict
        );
    }
}

/// A WAV header promising 2^32 - 2 bytes of data over a few real bytes: decoding must reserve
/// by what arrives, not by the promise, and report the truncation.
#[test]
fn a_lying_data_length_neither_allocates_nor_panics() {
    let mut bytes = Vec::new();
    bytes.extend_from_slice(b"RIFF\xff\xff\xff\xffWAVEfmt ");
    bytes.extend_from_slice(&16u32.to_le_bytes());
    bytes.extend_from_slice(&[1, 0, 1, 0]); // PCM, mono
    bytes.extend_from_slice(&48_000u32.to_le_bytes());
    bytes.extend_from_slice(&96_000u32.to_le_bytes());
    bytes.extend_from_slice(&[2, 0, 16, 0]);
    bytes.extend_from_slice(b"data\xfe\xff\xff\xff\x01\x00\x02\x00");
    let e = wav::read_from(Cursor::new(&bytes), Path::new("liar.wav")).unwrap_err();
    assert!(matches!(e, wav::WavError::Truncated { found: 2, .. }), "{e}");
}

fn simulated_command_recording(config: &Config, command: usize) -> Vec<f32> {
    let scenario = Scenario {
        extra: vec![Emission {
            chirp: Arc::clone(&command::command_chirps(&config.setup())[command]),
            speaker: config.commands.speaker,
            at_s: config.commands.at_s,
            amplitude: 1.0,
        }],
        ..Scenario::at([0.77, -0.77, 1.87])
    };
    let mut recording = Vec::new();
    TankSimulator::new(&config.setup())
        .render(&scenario, &mut recording)
        .unwrap();
    recording
}

/// command crash: the simulated forward chirp scaled by 1.26e-43 (subnormal f32) silences the
/// left and right filters' envelopes (SNR -inf), and the margin over the silent runner-up came
/// out infinite: `margin_db: inf`, which the daemon's JSON record writes as `null`.
#[test]
fn a_silent_runner_up_leaves_the_command_margin_finite() {
    let config = Config::default();
    let mut recording = simulated_command_recording(&config, 0);
    recording.iter_mut().for_each(|v| *v *= 1.26e-43);
    let decision = CommandBank::new(&config.setup()).classify(&recording, config.capture.pre_roll_s, 0.0);
    assert_eq!(decision.snr_db[1..], [f64::NEG_INFINITY; 2], "{decision:?}");
    let detected = decision.detected.expect("the forward chirp is still there");
    assert_eq!(detected.command, command::COMMANDS[0], "{decision:?}");
    assert!(detected.margin_db.is_finite(), "{decision:?}");
    assert!(detected.margin_db > detected.snr_db, "{decision:?}");
}

/// command crash: the same chirp scaled by -1.74115e38 (finite) overflowed the forward filter's
/// envelope peak to infinity: `snr_db: inf, margin_db: inf`. Scale does not change an SNR, so
/// the classification must match the unscaled recording's.
#[test]
fn a_huge_recording_is_classified_as_the_unscaled_one() {
    let config = Config::default();
    let mut bank = CommandBank::new(&config.setup());
    let mut recording = simulated_command_recording(&config, 0);
    let unscaled = bank.classify(&recording, config.capture.pre_roll_s, 0.0);
    recording.iter_mut().for_each(|v| *v *= -1.741_15e38);
    let decision = bank.classify(&recording, config.capture.pre_roll_s, 0.0);
    assert!(decision.snr_db.iter().all(|s| s.is_finite()), "{decision:?}");
    let (detected, expected) = (decision.detected.unwrap(), unscaled.detected.unwrap());
    assert_eq!(detected.command, expected.command, "{decision:?}");
    for (scaled, unscaled) in decision.snr_db.iter().zip(unscaled.snr_db) {
        assert!((scaled - unscaled).abs() < 0.5, "{decision:?} vs {unscaled:?}");
    }
}
