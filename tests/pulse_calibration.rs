//! A pulse calibration learnt from recordings of one simulated rig (each speaker with its own
//! transducer response) at known positions times the same rig's chirps at other positions
//! better than the template does, and the record names it (docs/ACCURACY.md, "Learning each
//! speaker's pulse").

use std::sync::Arc;

use fishloc::config::Config;
use fishloc::core::arrivals::LocateHints;
use fishloc::core::calibrate::{calibrate, CalibrationRecording, Contribution};
use fishloc::core::pipeline::Locator;
use fishloc::core::report::FixRecord;
use fishloc::sim::eval::RigCase;
use fishloc::sim::tank::{Scenario, TankSimulator};

const CALIBRATION_POSITIONS: [[f64; 3]; 10] = [
    [1.0, 0.5, 1.0],
    [-1.5, 1.0, 1.8],
    [0.3, -2.0, 0.6],
    [2.0, 1.5, 2.0],
    [-0.5, -0.5, 1.2],
    [-2.2, 0.2, 0.8],
    [0.8, 2.2, 1.5],
    [1.8, -1.2, 1.9],
    [-1.0, -2.2, 2.2],
    [0.0, 1.2, 0.5],
];
const TEST_POSITIONS: [[f64; 3]; 12] = [
    [0.4, 0.9, 1.3],
    [-1.2, -0.8, 1.6],
    [1.5, -0.3, 0.9],
    [-0.3, 1.8, 2.1],
    [2.3, 0.8, 1.1],
    [-1.9, 1.4, 0.7],
    [0.0, 0.0, 1.35],
    [1.1, 1.1, 0.4],
    [-2.5, -1.0, 1.9],
    [0.6, -2.6, 1.4],
    [-0.8, 2.8, 1.0],
    [2.7, -1.6, 2.3],
];

/// Over the test positions: each arrival's error less its recording's mean error (what the
/// clock bias cannot absorb; samples, magnitudes), and the 3D errors of the fixes (m).
fn errors(locator: &mut Locator, sim: &TankSimulator, hints: &LocateHints) -> (Vec<f64>, Vec<f64>) {
    let (mut deviations, mut fixes) = (Vec::new(), Vec::new());
    let mut samples = Vec::new();
    for (i, &p) in TEST_POSITIONS.iter().enumerate() {
        let mut scenario = Scenario::at(p);
        scenario.snr_db = 30.0;
        scenario.seed = 500 + i as u64;
        let truth = sim.render(&scenario, &mut samples).unwrap();
        let out = locator.locate(&samples, hints);
        let offsets: Vec<f64> = out
            .speakers
            .iter()
            .zip(&truth.direct_arrival_samples)
            .filter_map(|(o, t)| o.arrival_sample.map(|s| s - t))
            .collect();
        let mean = offsets.iter().sum::<f64>() / offsets.len() as f64;
        deviations.extend(offsets.iter().map(|o| (o - mean).abs()));
        let fix = out.verdict.fix().expect("every test position gives a fix");
        let e = fix
            .position_m
            .iter()
            .zip(p)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        fixes.push(e);
    }
    (deviations, fixes)
}

#[test]
fn a_calibration_at_known_positions_times_the_rig_better_than_the_template() {
    let config = Config::default();
    let setup = config.setup();
    let hints = LocateHints::from_setup(&setup);
    let case = RigCase::parse_list("speaker").unwrap().remove(0);
    let sim = TankSimulator::with_rig(&setup, case.rig(7, &config));
    let rendered: Vec<Vec<f32>> = CALIBRATION_POSITIONS
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            let mut scenario = Scenario::at(p);
            scenario.snr_db = 25.0;
            scenario.seed = 100 + i as u64;
            let mut samples = Vec::new();
            sim.render(&scenario, &mut samples).unwrap();
            samples
        })
        .collect();
    let inputs: Vec<CalibrationRecording> = rendered
        .iter()
        .zip(CALIBRATION_POSITIONS)
        .map(|(s, p)| CalibrationRecording {
            samples: s,
            known_position_m: Some(p),
            capture: None,
        })
        .collect();
    let (calibration, contributions) = calibrate(&setup, &inputs, &hints).unwrap();
    assert!(
        contributions
            .iter()
            .all(|c| matches!(c, Contribution::Chirps(k) if k.len() == 4)),
        "{contributions:?}"
    );
    let names: Vec<&str> = setup.speakers.iter().map(|s| s.name.as_str()).collect();
    calibration.check(setup.sample_rate_hz, &names).unwrap();
    assert!(calibration
        .speaker
        .iter()
        .all(|s| s.chirps == CALIBRATION_POSITIONS.len()));

    let mut template = Locator::new(&setup);
    let mut calibrated_setup = setup.clone();
    calibrated_setup.chirp.calibration = "/rigs/tank-a.toml".into();
    calibrated_setup.chirp.pulses = Some(Arc::new(calibration.clone()));
    let mut calibrated = Locator::new(&calibrated_setup);
    let (template_arrivals, template_fixes) = errors(&mut template, &sim, &hints);
    let (calibrated_arrivals, calibrated_fixes) = errors(&mut calibrated, &sim, &hints);
    let median = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let arrivals = [median(&template_arrivals), median(&calibrated_arrivals)];
    let fixes = [median(&template_fixes), median(&calibrated_fixes)];
    println!(
        "median arrival deviation (samples) template {:.3}, calibrated {:.3}; 3D median (m) template {:.4}, calibrated {:.4}",
        arrivals[0], arrivals[1], fixes[0], fixes[1]
    );
    // Measured: 0.52 -> 0.21 samples, 12.4 -> 3.6 cm.
    assert!(arrivals[1] < 0.6 * arrivals[0], "{arrivals:?}");
    assert!(fixes[1] < 0.5 * fixes[0], "{fixes:?}");

    let mut samples = Vec::new();
    sim.render(&Scenario::at(TEST_POSITIONS[0]), &mut samples).unwrap();
    let record = FixRecord::new(&calibrated.locate(&samples, &hints), None, 0).to_json_line();
    let named = format!("\"calibration\":\"tank-a.toml#{}\"", calibration.checksum());
    assert!(record.contains(&named), "{record}");
    let plain = FixRecord::new(&template.locate(&samples, &hints), None, 0).to_json_line();
    assert!(!plain.contains("\"calibration\""), "{plain}");
}
