//! The sound speed the locator is set to: a tank rendered at one speed is located as well at
//! that speed as the configured tank at the configured one, and measurably worse at another;
//! with six speakers the fix's own range scale checks the speed.

mod common;

use fishloc::config::{distance, Config};
use fishloc::core::arrivals::LocateHints;
use fishloc::core::pipeline::{Locator, Outcome};
use fishloc::core::sound_speed::{SoundSpeed, SoundSpeedCheck};
use fishloc::sim::tank::{Scenario, TankSimulator};

/// Receivers over the tank: middle, near the wall, high and low.
const RECEIVERS: [[f64; 3]; 8] = [
    [0.77, -0.77, 1.87],
    [-1.5, 0.4, 0.6],
    [1.2, 1.9, 2.3],
    [-0.3, -1.58, 1.23],
    [2.4, 0.3, 1.0],
    [-2.0, -1.5, 2.0],
    [0.0, 2.6, 0.5],
    [0.3, 0.1, 1.4],
];

/// Six speakers on the authors' tank wall (eval-dev's geometry B) at the default 3 cm.
fn six_speakers() -> Config {
    common::six_speaker_config(0.03)
}

/// Each receiver rendered in water of `tank_m_s` at 30 dB and located by `locator`.
fn located(config: &Config, tank_m_s: f64, locator: &mut Locator) -> Vec<Outcome> {
    let mut tank = config.setup();
    tank.sound_speed_m_s = tank_m_s;
    let sim = TankSimulator::new(&tank);
    let hints = LocateHints::from_setup(&config.setup());
    let mut samples = Vec::new();
    RECEIVERS
        .iter()
        .enumerate()
        .map(|(k, &receiver)| {
            let scenario = Scenario {
                snr_db: 30.0,
                seed: 700 + k as u64,
                clock_offset_s: 0.017,
                ..Scenario::at(receiver)
            };
            sim.render(&scenario, &mut samples).unwrap();
            locator.locate(&samples, &hints)
        })
        .collect()
}

/// As [`located`], by a locator planned at the configured speed and set to `located_m_s`.
fn outcomes(config: &Config, tank_m_s: f64, located_m_s: f64) -> Vec<Outcome> {
    let mut locator = Locator::new(&config.setup());
    locator.set_sound_speed(SoundSpeed::configured(located_m_s)).unwrap();
    located(config, tank_m_s, &mut locator)
}

/// The 3D error of each receiver's fix (infinite without one).
fn errors(outcomes: &[Outcome]) -> Vec<f64> {
    RECEIVERS
        .iter()
        .zip(outcomes)
        .map(|(truth, o)| {
            o.verdict
                .fix()
                .map_or(f64::INFINITY, |s| distance(*truth, s.position_m))
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn checks(outcomes: &[Outcome]) -> Vec<SoundSpeedCheck> {
    outcomes.iter().filter_map(|o| o.sound_speed_check).collect()
}

#[test]
fn ranges_follow_the_speed_the_locator_is_set_to() {
    let config = Config::default();
    // Set between recordings, the speed reaches everything a locator planned at it has.
    let mut at_1490 = config.setup();
    at_1490.sound_speed_m_s = 1490.0;
    let planned = located(&config, 1490.0, &mut Locator::new(&at_1490));
    let set = outcomes(&config, 1490.0, 1490.0);
    for (p, s) in planned.iter().zip(&set) {
        assert_eq!(p.verdict, s.verdict);
        assert_eq!(s.sound_speed.m_s, 1490.0);
    }
    let configured = median(errors(&outcomes(&config, 1480.0, 1480.0)));
    let matched = median(errors(&set));
    let mismatched = median(errors(&outcomes(&config, 1490.0, 1480.0)));
    println!(
        "median 3D error: 1480/1480 {configured:.4} m, 1490/1490 {matched:.4} m, 1490 located at 1480 \
         {mismatched:.4} m"
    );
    // The renderings differ (reflections move with the speed): millimetres either way.
    assert!(matched < configured + 0.005, "{matched} vs {configured}");
    assert!(mismatched > matched + 0.005, "{mismatched} vs {matched}");
}

#[test]
fn six_speakers_check_the_speed_against_the_fits_own_scale() {
    let config = six_speakers();
    for tank_m_s in [1480.0, 1490.0, 1560.0] {
        let located = outcomes(&config, tank_m_s, 1480.0);
        let checks = checks(&located);
        assert_eq!(checks.len(), located.len(), "every fix of six speakers is checked");
        let implied = median(checks.iter().map(|c| c.implied_m_s).collect());
        let sigma = median(checks.iter().map(|c| c.sigma_m_s).collect());
        let agree = checks.iter().filter(|c| c.agrees).count();
        println!(
            "tank {tank_m_s} m/s located at 1480: implied median {implied:.1} m/s, its sigma median {sigma:.1}, \
             agreeing {agree} of {}",
            checks.len()
        );
        // The estimate follows the tank's water ...
        assert!((implied - tank_m_s).abs() < 10.0, "{tank_m_s}: {implied}");
        // ... but at the configured 3 cm sigmas its uncertainty is far wider than what a
        // temperature corrects: the check cannot tell 1480 from 1560 in this tank.
        assert!(sigma > 100.0, "{sigma}");
    }
    // Four speakers leave no scale to fit.
    assert!(checks(&outcomes(&Config::default(), 1480.0, 1480.0)).is_empty());
}
