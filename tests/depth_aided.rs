//! Depth-aided fixes on simulated recordings: with one of four speakers silent there is no fix
//! without a depth and a `depth_aided` one with it, within 10 cm and inside its 95 % radii; with
//! every speaker heard a depth tightens z, and with six a wrong one is caught by the residual
//! test. Then the
//! same through the binary: `fishloc simulate`, `fishloc locate --depth-m`.

mod common;

use fishloc::config::Config;
use fishloc::core::arrivals::LocateHints;
use fishloc::core::pipeline::{Locator, RejectReason, Verdict};
use fishloc::core::solution::{DepthMeasurement, Mode, Rejection};
use fishloc::sim::tank::{Scenario, TankSimulator};
use serde_json::Value;

const DEPTH_SIGMA_M: f64 = 0.02;
/// Some of the paper's positions (Hinduja et al., Table I) at their depths.
const POSITIONS: [[f64; 3]; 5] = [
    [-1.90, 0.0, 1.87],
    [0.77, -0.77, 1.87],
    [1.05, 1.05, 2.36],
    [-1.20, 0.0, 1.23],
    [0.0, 1.45, 2.36],
];

fn render(config: &Config, truth: [f64; 3], silent: Vec<usize>, seed: u64) -> Vec<f32> {
    let scenario = Scenario {
        snr_db: 25.0,
        seed,
        clock_offset_s: 0.013,
        silent_speakers: silent,
        ..Scenario::at(truth)
    };
    let mut samples = Vec::new();
    TankSimulator::new(&config.setup())
        .render(&scenario, &mut samples)
        .unwrap();
    samples
}

fn with_depth(hints: LocateHints, z_m: f64) -> LocateHints {
    LocateHints {
        depth: Some(DepthMeasurement {
            z_m,
            sigma_m: DEPTH_SIGMA_M,
        }),
        ..hints
    }
}

/// A silent middle speaker (an end one leaves the labels ambiguous: `ambiguous_sequence`).
#[test]
fn one_speaker_silent_gives_a_depth_aided_fix_only_with_a_depth() {
    let config = Config::default();
    let mut locator = Locator::new(&config.setup());
    let plain = LocateHints::from_setup(&config.setup());
    // Depth readings off by up to 1.5 sigma, fixed per case.
    let depth_errors = [0.012, -0.025, 0.004, 0.03, -0.008];
    for (k, (&truth, depth_error)) in POSITIONS.iter().zip(depth_errors).enumerate() {
        for silent in [1, 2] {
            let samples = render(&config, truth, vec![silent], 40 + k as u64);
            let without = locator.locate(&samples, &plain);
            assert!(
                matches!(
                    without.verdict,
                    Verdict::Rejected {
                        reason: RejectReason::Solver(Rejection::TooFewSpeakers { heard: 3, needed: 4 }),
                        ..
                    }
                ),
                "{truth:?} S{}: {:?}",
                silent + 1,
                without.verdict
            );
            let outcome = locator.locate(&samples, &with_depth(plain, truth[2] + depth_error));
            let Verdict::Fix(fix) = &outcome.verdict else {
                panic!("{truth:?} S{} silent: {:?}", silent + 1, outcome.verdict)
            };
            assert_eq!(fix.mode, Mode::DepthAided);
            assert_eq!(fix.residual_test, None, "three speakers and a depth: nothing to test");
            let d = [0, 1, 2].map(|i| fix.position_m[i] - truth[i]);
            let (horizontal, vertical) = (d[0].hypot(d[1]), d[2].abs());
            assert!(horizontal.hypot(vertical) < 0.10, "{truth:?}: {:?}", fix.position_m);
            assert!(
                horizontal <= fix.error.horizontal_95_m && vertical <= fix.error.vertical_95_m,
                "{truth:?}: off {horizontal:.3} / {vertical:.3} m, 95 % {:?}",
                fix.error
            );
            assert!(!outcome.speakers[silent].used && outcome.speakers.iter().filter(|s| s.used).count() == 3);
        }
    }
}

/// The default tank's four speakers and two more (out of their planes, heights apart from
/// their play order): the six-speaker rig a wrong depth is tested on.
fn six_speakers() -> Config {
    let mut config = Config::default();
    for (name, position_m) in [("S5", [0.0, -3.3, 0.6]), ("S6", [-0.5, 3.2, 2.65])] {
        let mut s = config.speakers[0].clone();
        s.name = name.into();
        s.position_m = position_m;
        config.speakers.push(s);
    }
    config
}

#[test]
fn with_all_speakers_a_depth_tightens_z() {
    for config in [Config::default(), six_speakers()] {
        let n = config.speakers.len();
        let mut locator = Locator::new(&config.setup());
        let plain = LocateHints::from_setup(&config.setup());
        for (k, &truth) in POSITIONS.iter().enumerate() {
            let samples = render(&config, truth, Vec::new(), 60 + k as u64);
            let without = locator.locate(&samples, &plain);
            let with = locator.locate(&samples, &with_depth(plain, truth[2]));
            let (Some(a), Some(b)) = (without.verdict.fix(), with.verdict.fix()) else {
                panic!("{n} speakers, {truth:?}: {:?} / {:?}", without.verdict, with.verdict)
            };
            assert_eq!((a.mode, b.mode), (Mode::Pseudorange, Mode::DepthAided));
            assert!(
                b.error.sigma_m[2] < 0.7 * a.error.sigma_m[2],
                "{:?} / {:?}",
                a.error,
                b.error
            );
            assert!(b.dop.vdop < a.dop.vdop);
            assert!((b.position_m[2] - truth[2]).abs() <= b.error.vertical_95_m);
            // The depth is one more observation: one more degree of freedom.
            assert!(
                b.residual_test.is_some_and(|t| t.dof == n - 3 && t.passed),
                "{:?}",
                b.residual_test
            );
        }
    }
}

/// With four speakers a depth 0.5 m off is often not detectable: the sample-clock ratio the fit
/// also estimates, or the second of Bancroft's roots, absorbs it (docs/ACCURACY.md). With six it
/// must be refused.
#[test]
fn with_six_speakers_a_depth_half_a_metre_off_is_refused() {
    let config = six_speakers();
    let mut locator = Locator::new(&config.setup());
    let plain = LocateHints::from_setup(&config.setup());
    for (k, &truth) in POSITIONS.iter().enumerate() {
        let samples = render(&config, truth, Vec::new(), 60 + k as u64);
        for wrong_by in [-0.5, 0.5] {
            let wrong = locator.locate(&samples, &with_depth(plain, truth[2] + wrong_by));
            assert!(
                matches!(
                    wrong.verdict,
                    Verdict::Rejected {
                        reason: RejectReason::Solver(Rejection::ResidualTestFailed { dof: 3, .. }),
                        ..
                    }
                ),
                "{truth:?} depth off by {wrong_by}: {:?}",
                wrong.verdict
            );
        }
    }
}

fn locate_json(args: &[&str]) -> Value {
    let out = common::fishloc().arg("locate").args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn locate_takes_a_depth_below_the_surface() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("s2_silent.wav");
    let wav_arg = wav.to_str().unwrap();
    let truth = [0.77, -0.77, 1.87];
    let out = common::fishloc()
        .args([
            "simulate",
            "--position=0.77,-0.77,1.87",
            "--snr-db",
            "25",
            "--seed",
            "9",
            "--silent",
            "1",
            "-o",
            wav_arg,
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let plain = locate_json(&[wav_arg]);
    assert_eq!(plain["status"], "rejected");
    assert_eq!(plain["reason_code"], "too_few_speakers");
    assert!(plain.get("mode").is_none());

    // The default tank is 2.7 m deep: z = 1.87 m is 0.83 m below the surface.
    let record = locate_json(&["--depth-m", "0.83", "--depth-sigma-m", "0.02", wav_arg]);
    assert_eq!(record["status"], "fix", "{record}");
    assert_eq!(record["mode"], "depth_aided");
    assert_eq!(record["verified"], false);
    assert!(record.get("residual_test").is_none());
    let p: Vec<f64> = record["position_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let error = ((p[0] - truth[0]).powi(2) + (p[1] - truth[1]).powi(2) + (p[2] - truth[2]).powi(2)).sqrt();
    assert!(error < 0.10, "{p:?}");

    for (args, says) in [
        (vec!["--depth-m", "-0.5"], "must be a finite number >= 0"),
        (vec!["--depth-m", "3.5"], "deeper than the configured tank"),
        (
            vec!["--depth-m", "1", "--depth-sigma-m", "0"],
            "1-sigma must be a positive",
        ),
    ] {
        let out = common::fishloc()
            .arg("locate")
            .args(&args)
            .arg(wav_arg)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && out.stdout.is_empty(), "{args:?}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
}
