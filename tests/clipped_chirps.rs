//! Clipped chirps are used (issue 15 item 5): a chirp that reached full scale is weighed with a
//! sigma inflated by how many of its samples clipped, a clipped chirp that disagrees with the
//! others is excluded with five speakers, and the record says which chirps clipped.

use fishloc::config::Config;
use fishloc::core::arrivals::LocateHints;
use fishloc::core::capture::{to_mono, ChannelChoice};
use fishloc::core::geometry::distance;
use fishloc::core::pipeline::{Locator, Outcome, Status};
use fishloc::core::report::FixRecord;
use fishloc::sim::clip_eval::with_fifth_speaker;
use fishloc::sim::tank::{Scenario, TankSimulator};

/// Metres per sample at the default 48 kHz and 1480 m/s.
const M_PER_SAMPLE: f64 = 1480.0 / 48_000.0;

/// A receiver 0.6 m from `speaker`, towards the tank's axis at the speaker's depth.
fn near(config: &Config, speaker: usize) -> [f64; 3] {
    let s = config.speakers[speaker].position_m;
    let r = s[0].hypot(s[1]);
    [s[0] * (1.0 - 0.6 / r), s[1] * (1.0 - 0.6 / r), s[2]]
}

/// The recording `sim` renders at `receiver` (30 dB), with the first speaker's chirp `louder`
/// times as loud and `late_samples` later than it arrives (a timing error only that chirp has),
/// its peak at half full scale.
fn render(sim: &TankSimulator, receiver: [f64; 3], louder: f64, late_samples: usize) -> Vec<f32> {
    let speakers = sim.speakers().len();
    let mut others = Scenario::at(receiver);
    others.snr_db = 30.0;
    others.seed = 15_005;
    others.silent_speakers = vec![0];
    let mut first = Scenario::at(receiver);
    first.snr_db = f64::INFINITY;
    first.silent_speakers = (1..speakers).collect();
    let (mut x, mut y) = (Vec::new(), Vec::new());
    let x_scale = sim.render(&others, &mut x).unwrap().scale;
    let y_scale = sim.render(&first, &mut y).unwrap().scale;
    // Back to the physical pressure, summed with the first chirp delayed, scaled to 0.5 again.
    let mut sum: Vec<f64> = x.iter().map(|&v| f64::from(v) / x_scale).collect();
    for (s, &v) in sum[late_samples..].iter_mut().zip(&y) {
        *s += louder * f64::from(v) / y_scale;
    }
    let peak = sum.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    sum.iter().map(|v| (v * 0.5 / peak) as f32).collect()
}

/// `x` scaled by `gain` and clamped at full scale as the ADC would, located as `fishloc
/// locate` does.
fn locate_scaled(locator: &mut Locator, x: &[f32], gain: f32) -> Outcome {
    let x: Vec<f32> = x.iter().map(|v| (v * gain).clamp(-1.0, 1.0)).collect();
    let mut mono = Vec::new();
    let capture = to_mono(&x, 1, ChannelChoice::Index(0), &mut mono).unwrap();
    assert_eq!(capture.clipped_samples > 0, gain > 2.0, "gain {gain}");
    let hints = LocateHints::from_setup(locator.setup());
    locator.locate_capture(&mono, &capture, &hints)
}

#[test]
fn one_of_four_chirps_clips_and_the_fix_stands_with_a_wider_sigma() {
    let config = Config::default();
    let setup = config.setup();
    let sim = TankSimulator::new(&setup);
    let mut locator = Locator::new(&setup);
    let receiver = near(&config, 0);
    let x = render(&sim, receiver, 1.0, 0);
    let clean = locate_scaled(&mut locator, &x, 1.0);
    // The nearest speaker's chirp peaks at 1.6 of full scale; the others stay below it.
    let clipped = locate_scaled(&mut locator, &x, 3.2);

    let fix = clipped.verdict.fix().unwrap_or_else(|| panic!("{:?}", clipped.verdict));
    let error = distance(fix.position_m, receiver);
    let radius = fix.error.horizontal_95_m.hypot(fix.error.vertical_95_m);
    assert!(
        error < 0.1 && error < 3.0 * radius,
        "{error} m off, 95 % radius {radius} m"
    );
    let counts: Vec<usize> = clipped.speakers.iter().map(|o| o.clipped_samples).collect();
    assert!(counts[0] > 0 && counts[1..].iter().all(|&c| c == 0), "{counts:?}");
    assert!(clipped.speakers.iter().all(|o| o.used), "every chirp used");
    assert!(clean.speakers.iter().all(|o| o.clipped_samples == 0));

    // Its sigma grew by 0.05 sample per clipped sample (in quadrature); the others' did not.
    let inflation = 0.05 * counts[0] as f64 * M_PER_SAMPLE;
    let (before, after) = (clean.speakers[0].sigma_m.unwrap(), clipped.speakers[0].sigma_m.unwrap());
    assert!(
        after > before && (after - before.hypot(inflation)).abs() < 0.002,
        "{before} -> {after}, {inflation}"
    );
    for (a, b) in clean.speakers[1..].iter().zip(&clipped.speakers[1..]) {
        assert!((a.sigma_m.unwrap() - b.sigma_m.unwrap()).abs() < 0.002, "{}", a.name);
    }

    let record = serde_json::to_value(FixRecord::new(&clipped, None, 1)).unwrap();
    assert_eq!(record["speakers"][0]["clipped_samples"], counts[0]);
    assert!(record["speakers"][1].get("clipped_samples").is_none(), "{record}");
}

#[test]
fn a_clipped_chirp_that_disagrees_is_excluded_with_five_speakers() {
    let mut truth = with_fifth_speaker(&Config::default()).unwrap();
    // The sample clock known: with its ratio a fifth unknown, five speakers leave too little
    // redundancy to see a 0.5 m error on one of them (the fitted ratio takes much of it up).
    truth.solver.sample_clock_sigma_ppm = 0.0;
    let setup = truth.setup();
    let sim = TankSimulator::new(&setup);
    let mut locator = Locator::new(&setup);
    let receiver = [0.3, -0.2, 1.3];
    // S1's chirp 16 samples (0.49 m) late, as a reflection taken for the direct path would be,
    // and the loudest by far (a speaker turned up), so that it alone clips.
    let x = render(&sim, receiver, 4.0, 16);

    // Unclipped, nothing says which of the five is wrong, and with five none may be excluded.
    let clean = locate_scaled(&mut locator, &x, 1.0);
    assert_eq!(
        clean.verdict.reason_code(),
        Some("residual_test"),
        "{:?}",
        clean.verdict
    );

    // Clipped, S1 is the suspect: the fit without it passes as an unverified fix of four.
    let clipped = locate_scaled(&mut locator, &x, 3.2);
    assert_eq!(clipped.verdict.status(), Status::Fix, "{:?}", clipped.verdict);
    let fix = clipped.verdict.fix().unwrap();
    assert_eq!(fix.excluded, Some(0));
    assert!(!fix.verified());
    let error = distance(fix.position_m, receiver);
    assert!(error < 0.1, "{error} m off");
    assert!(clipped.speakers[0].clipped_samples > 0 && !clipped.speakers[0].used);
    assert!(clipped.speakers[1..].iter().all(|o| o.used && o.clipped_samples == 0));
    let record = serde_json::to_value(FixRecord::new(&clipped, None, 1)).unwrap();
    assert_eq!(record["excluded"], "S1", "{record}");
}

/// A chirp clipped too hard to time is left out: with five speakers the other four give the fix
/// (the record shows the chirp heard, clipped, not weighed); with four nothing is left to solve
/// from, and the fix is refused as `clipped`.
#[test]
fn a_chirp_clipped_too_hard_is_left_out() {
    for speakers in [5, 4] {
        let config = match speakers {
            5 => with_fifth_speaker(&Config::default()).unwrap(),
            _ => Config::default(),
        };
        let setup = config.setup();
        let sim = TankSimulator::new(&setup);
        let mut locator = Locator::new(&setup);
        let receiver = [0.3, -0.2, 1.3];
        // S1 40 times as loud as the others, at 20 times full scale: square for most of its length;
        // the others stay below full scale.
        let x = render(&sim, receiver, 40.0, 0);
        let outcome = locate_scaled(&mut locator, &x, 40.0);
        let first = &outcome.speakers[0];
        assert!(first.clipped_samples > 200 && first.arrival_sample.is_some() && first.sigma_m.is_none());
        assert!(!first.used);
        if speakers == 5 {
            let fix = outcome.verdict.fix().unwrap_or_else(|| panic!("{:?}", outcome.verdict));
            assert!(distance(fix.position_m, receiver) < 0.1, "{:?}", fix.position_m);
            assert!(outcome.speakers[1..].iter().all(|o| o.used));
        } else {
            assert_eq!(outcome.verdict.reason_code(), Some("clipped"), "{:?}", outcome.verdict);
            let reason = outcome.verdict.reason().unwrap().to_string();
            assert!(reason.contains("S1 clipped too hard to time"), "{reason}");
        }
    }
}
