//! The sample-clock ratio on simulated recordings: with six speakers the recording measures it
//! and a +-150 ppm clock locates as well as an exact one; with four it rests on the prior, whose
//! uncertainty widens the reported error.

mod common;

use fishloc::config::{distance, Config};
use fishloc::core::arrivals::LocateHints;
use fishloc::core::pipeline::Locator;
use fishloc::core::pseudorange::emission_s;
use fishloc::core::solution::Solution;
use fishloc::sim::tank::{Scenario, TankSimulator};
use nalgebra::{Matrix4, Vector3, Vector4};

/// Six speakers on the authors' tank wall (eval-dev's geometry B). The default 3 cm sigma (a
/// model-error allowance) would leave the ratio at +-60 ppm.
fn six_speakers() -> Config {
    common::six_speaker_config(0.005)
}

const RECEIVERS: [[f64; 3]; 4] = [
    [0.77, -0.77, 1.87],
    [-1.5, 0.4, 0.6],
    [1.2, 1.9, 2.3],
    [-0.3, -1.58, 1.23],
];

/// The fix of each receiver at 30 dB with the receiver's sample clock `ppm` fast.
fn fixes(config: &Config, ppm: f64, hints: &LocateHints) -> Vec<([f64; 3], Solution)> {
    let fixes = fixes_or_none(config, ppm, hints);
    RECEIVERS
        .iter()
        .zip(fixes)
        .map(|(&receiver, fix)| {
            (
                receiver,
                fix.unwrap_or_else(|| panic!("{receiver:?} at {ppm} ppm: no fix")),
            )
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn six_speakers_measure_a_150_ppm_clock_and_locate_as_at_0_ppm() {
    let config = six_speakers();
    let hints = LocateHints::from_setup(&config.setup());
    let error =
        |fixes: &[([f64; 3], Solution)]| median(fixes.iter().map(|(t, s)| distance(*t, s.position_m)).collect());
    let at_zero = fixes(&config, 0.0, &hints);
    for ppm in [-150.0, 150.0] {
        let stretched = fixes(&config, ppm, &hints);
        for (receiver, fix) in &stretched {
            let clock = fix.sample_clock.unwrap();
            // The recording measures the ratio (its sigma far inside the prior's), and the
            // truth lies within the reported sigma's reach.
            assert!(
                clock.sigma_ppm < 0.25 * clock.prior_sigma_ppm,
                "{receiver:?}: {clock:?}"
            );
            assert!(
                (clock.ppm - ppm).abs() < 4.0 * clock.sigma_ppm,
                "{receiver:?}: {clock:?}"
            );
        }
        assert!(
            error(&stretched) < error(&at_zero) + 0.01,
            "{ppm} ppm: median {} m against {} m at 0 ppm",
            error(&stretched),
            error(&at_zero)
        );
    }
    // Without the fifth unknown the same recordings lose centimetres.
    let exact = LocateHints {
        sample_clock_sigma_ppm: 0.0,
        ..hints
    };
    let ignored: Vec<f64> = RECEIVERS
        .iter()
        .zip(fixes_or_none(&config, 150.0, &exact))
        .map(|(t, s)| s.map_or(f64::INFINITY, |s| distance(*t, s.position_m)))
        .collect();
    assert!(median(ignored) > error(&at_zero) + 0.03);
}

/// As [`fixes`], `None` where the recording gives no fix.
fn fixes_or_none(config: &Config, ppm: f64, hints: &LocateHints) -> Vec<Option<Solution>> {
    let sim = TankSimulator::new(&config.setup());
    let mut locator = Locator::new(&config.setup());
    let mut samples = Vec::new();
    RECEIVERS
        .iter()
        .enumerate()
        .map(|(k, &receiver)| {
            let scenario = Scenario {
                snr_db: 30.0,
                seed: 100 + k as u64,
                clock_offset_s: 0.021,
                drift_ppm: ppm,
                ..Scenario::at(receiver)
            };
            sim.render(&scenario, &mut samples).unwrap();
            locator.locate(&samples, hints).verdict.fix().cloned()
        })
        .collect()
}

/// Per axis, how far the exactly determined four-speaker fix at `fix_m` moves per ppm of
/// sample-clock error: -A^-1 j, A's rows [unit vector from speaker i, 1], j_i = (R_i + E_i)·1e-6.
fn position_per_ppm(config: &Config, fix_m: [f64; 3]) -> [f64; 3] {
    let setup = config.setup();
    let mut a = Matrix4::zeros();
    let mut j = Vector4::zeros();
    for (i, speaker) in setup.speakers.iter().enumerate() {
        let d = Vector3::from(fix_m) - Vector3::from(speaker.position_m);
        let range = d.norm();
        a.fixed_view_mut::<1, 3>(i, 0).copy_from(&(d / range).transpose());
        a[(i, 3)] = 1.0;
        j[i] = (range + setup.sound_speed_m_s * emission_s(&setup, i)) * 1e-6;
    }
    let s = -a.try_inverse().unwrap() * j;
    [s[0], s[1], s[2]]
}

#[test]
fn four_speakers_report_a_wider_error_when_the_clock_is_unknown() {
    let config = Config::default();
    let unknown = LocateHints::from_setup(&config.setup());
    assert!(unknown.sample_clock_sigma_ppm >= 50.0);
    let hinted = LocateHints {
        sample_clock_sigma_ppm: 1.0,
        ..unknown
    };
    for ((receiver, u), (_, h)) in fixes(&config, 0.0, &unknown).iter().zip(fixes(&config, 0.0, &hinted)) {
        let (cu, ch) = (u.sample_clock.unwrap(), h.sample_clock.unwrap());
        // Four speakers fit any ratio: it stays at the prior, and so does the position.
        assert!(cu.ppm.abs() < 1e-3, "{receiver:?}: {cu:?}");
        assert!(
            (cu.sigma_ppm - unknown.sample_clock_sigma_ppm).abs() < 1e-3,
            "{receiver:?}: {cu:?}"
        );
        assert!(ch.sigma_ppm < 1.0 + 1e-9, "{ch:?}");
        assert!(distance(u.position_m, h.position_m) < 1e-4);
        // Each axis widens by what the prior's ratio moves it: variance + (sigma_d · dX/dd)^2.
        // (Where the vertical dominates, the combined radius barely changes: the ratio moves
        // this geometry mostly sideways.)
        let per_ppm = position_per_ppm(&config, u.position_m);
        for axis in 0..3 {
            let consider =
                h.error.sigma_m[axis].powi(2) + (cu.sigma_ppm.powi(2) - ch.sigma_ppm.powi(2)) * per_ppm[axis].powi(2);
            assert!(
                (u.error.sigma_m[axis] - consider.sqrt()).abs() < 0.02 * consider.sqrt(),
                "{receiver:?} axis {axis}: {:?} against {:?}, {per_ppm:?} m/ppm",
                u.error,
                h.error
            );
        }
        assert!(u.error.horizontal_95_m > h.error.horizontal_95_m, "{receiver:?}");
        assert!(u.error.vertical_95_m > h.error.vertical_95_m, "{receiver:?}");
    }
}
