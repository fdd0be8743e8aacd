//! A fix the recording cannot support is not presented as good (issue 15 item 7): where a
//! reflection is taken for a direct path, the arrival says so and its sigma widens the reported
//! error; over the simulator's rig effects no fix is wrong and presented as good.
//!
//! The recordings are the simulator's with every rig effect (per-speaker resonances, microphone,
//! reverberation, scatterers, clock error, pink noise, a misjudged tank), on the tuning seed set
//! and the cases `fishloc eval --effects all --list` printed before the change.

use fishloc::config::Config;
use fishloc::core::arrivals::{LocateHints, Timing};
use fishloc::core::pipeline::{Locator, Outcome};
use fishloc::sim::eval::{self, is_wrong_and_good, FixErrors, RigCase, SeedSet, TankError};
use fishloc::sim::rig::{Effect, RigEffects};
use fishloc::sim::tank::{Scenario, TankSimulator};

/// Locates the simulator's recording at `position` in the rig `rig_seed` draws with every
/// effect, as `fishloc simulate --effects all --rig-seed` makes it.
fn locate_with_every_effect(position: [f64; 3], snr_db: f64, seed: u64, clock_offset_s: f64, rig_seed: u64) -> Outcome {
    let config = Config::default();
    let setup = config.setup();
    let rig = RigEffects::draw(&Effect::ALL, rig_seed, config.speakers.len(), &config.tank);
    let scenario = Scenario {
        snr_db,
        seed,
        clock_offset_s,
        ..Scenario::at(position)
    };
    let mut samples = Vec::new();
    TankSimulator::with_rig(&setup, rig)
        .render(&scenario, &mut samples)
        .unwrap();
    Locator::new(&setup).locate(&samples, &LocateHints::from_setup(&setup))
}

fn assert_not_wrong_and_good(outcome: &Outcome, truth: [f64; 3], what: &str) {
    if let Some(fix) = outcome.verdict.fix() {
        let errors = FixErrors::between(fix.position_m, truth);
        assert!(
            !is_wrong_and_good(&errors, fix.error.horizontal_95_m, fix.error.vertical_95_m),
            "{what}: {:.3} m off, reported 95 % {:.3} / {:.3} m",
            errors.error_3d,
            fix.error.horizontal_95_m,
            fix.error.vertical_95_m
        );
    }
}

#[test]
fn a_reflection_taken_for_the_direct_path_is_not_presented_as_good() {
    // Speaker 2's direct path unresolved behind a resonance: its first estimate is a reflection
    // 25 samples late, which the refit cannot place. The fix was 1.39 m off with a 0.14 / 0.37 m
    // radius.
    let truth = [0.133_416_870_658_993_4, 1.573_666_725_121_881, 1.226_728_612_424_721];
    let outcome = locate_with_every_effect(truth, 40.0, 2_000_013, -0.003, 2000);
    let speaker = &outcome.speakers[1];
    assert_eq!(speaker.timing, Some(Timing::RefitFailed), "{speaker:?}");
    assert!(speaker.sigma_m.unwrap() >= 0.5, "{speaker:?}");
    assert_not_wrong_and_good(&outcome, truth, "speaker 2 unrefined");
}

#[test]
fn a_lone_reflection_heard_as_one_path_is_refit() {
    // Speaker 4 heard as a single path 20 samples late: not refit, it gave a fix 1.43 m off with
    // a 0.15 / 0.31 m radius.
    let truth = [
        0.041_665_548_771_882_64,
        0.074_766_903_031_001_97,
        1.971_077_656_837_503_2,
    ];
    let outcome = locate_with_every_effect(truth, 20.0, 2_009_002, -0.003, 2009);
    assert_ne!(
        outcome.speakers[3].timing,
        Some(Timing::FirstEstimate),
        "{:?}",
        outcome.speakers[3]
    );
    assert_not_wrong_and_good(&outcome, truth, "speaker 4 heard as one path");
}

#[test]
fn every_rig_effect_together_gives_no_fix_wrong_and_presented_as_good() {
    // 12 rigs x 18 positions at 20 dB on the tuning set; measured: 202 of 216 fixed, none
    // wrong and presented as good, 91.1 % of the horizontal and 95.0 % of the vertical errors
    // inside the reported 95 % radius and half-height (the rigs differ: 4 of them alone give
    // 84.8 % horizontally). A guard with margins; the figures are `fishloc eval --effects all`'s.
    let config = Config::default();
    let case = RigCase::Effects(Effect::ALL.to_vec());
    let results = eval::evaluate_case(&config, &[20.0], 12, TankError::default(), 0.0, &case, SeedSet::Tuning).unwrap();
    let r = &results[0];
    assert!(
        r.fixes * 10 >= r.recordings * 9,
        "{} of {} fixed",
        r.fixes,
        r.recordings
    );
    assert!(r.wrong_and_good.is_empty(), "{:?}", r.wrong_and_good);
    for (inside, axis) in [
        (r.inside_horizontal_95, "horizontal"),
        (r.inside_vertical_95, "vertical"),
    ] {
        assert!(
            inside * 100 >= r.fixes * 85,
            "{axis}: {inside} of {} inside the 95 % error",
            r.fixes
        );
    }
}

#[test]
fn a_refit_that_slides_onto_a_reflection_is_not_presented_as_good() {
    // Tuning set, 20 dB, rig 1014: a refit put one speaker's pattern on a reflection, and the
    // fix was 1.34 m off with a 0.19 / 0.37 m radius (issue 15 item 4). The residual before
    // the fitted direct path holds the true one; the refit from there is kept.
    let truth = [
        -0.403_160_686_240_068_96,
        -1.555_855_836_917_105_6,
        1.905_390_382_142_855,
    ];
    let outcome = locate_with_every_effect(truth, 20.0, 1_014_005, 0.03, 1014);
    assert!(outcome.verdict.fix().is_some(), "{:?}", outcome.verdict);
    assert_not_wrong_and_good(&outcome, truth, "a refit on a reflection");
}

#[test]
fn a_refit_on_a_reflection_at_low_snr_is_not_presented_as_good() {
    // Report set, 10 dB, rig 2017: 1.13 m off with a 0.14 / 0.19 m radius before refits were
    // put on probation.
    let truth = [
        2.529_365_017_670_100_4,
        0.330_259_473_923_122_8,
        1.743_882_273_664_355_3,
    ];
    let outcome = locate_with_every_effect(truth, 10.0, 2_017_007, -0.048, 2017);
    assert_not_wrong_and_good(&outcome, truth, "a refit on a reflection at 10 dB");
}
