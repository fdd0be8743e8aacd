//! A shadowed direct path (issue 15): one speaker's direct path at a tenth of its amplitude, its
//! reflections as they were. The first stage takes a reflection for it, and with four speakers
//! the pseudoranges cannot tell; the multipath the fix predicts can (src/core/pipeline.rs,
//! `weigh_earlier_paths`; docs/ACCURACY.md, "A shadowed direct path").

use fishloc::config::Config;
use fishloc::core::arrivals::LocateHints;
use fishloc::core::pipeline::Locator;
use fishloc::sim::eval::{is_wrong_and_good, FixErrors, SeedSet};
use fishloc::sim::shadow_eval::scenario;
use fishloc::sim::tank::TankSimulator;

/// Report-set position 12 of seed 0, S2 shadowed, ideal rig, 20 dB: before the multipath was
/// weighed, a fix 1.03 m off presented as good (`fishloc eval --shadowed 0.1 --list`).
#[test]
fn the_multipath_moves_a_fix_off_the_reflection_of_a_shadowed_direct_path() {
    let config = Config::default();
    let setup = config.setup();
    let sim = TankSimulator::new(&setup);
    let hints = LocateHints::from_setup(&setup);
    let mut locator = Locator::new(&setup);
    let mut samples = Vec::new();
    let truth_position = SeedSet::Report.positions(0)[12];

    let shadowed = scenario(SeedSet::Report, 0, 12, 1, 20.0, 0.1);
    let truth = sim.render(&shadowed, &mut samples).unwrap();
    let outcome = locator.locate(&samples, &hints);
    let fix = outcome.verdict.fix().expect("a fix");
    let errors = FixErrors::between(fix.position_m, truth_position);
    let (h95, v95) = (fix.error.horizontal_95_m, fix.error.vertical_95_m);
    assert!(
        !is_wrong_and_good(&errors, h95, v95),
        "{errors:?} presented as {h95} / {v95} m"
    );
    assert_eq!(locator.refit_counts().moved_to_earlier_path, 1);
    // The shadowed chirp's arrival is its direct path now, not the reflection 13 samples late.
    let arrival = outcome.speakers[1].arrival_sample.unwrap();
    assert!(
        (arrival - truth.direct_arrival_samples[1]).abs() < 2.0,
        "{arrival} vs {truth:?}"
    );

    // Unshadowed, the same recording moves nothing and fixes within centimetres.
    sim.render(&scenario(SeedSet::Report, 0, 12, 1, 20.0, 1.0), &mut samples)
        .unwrap();
    let outcome = locator.locate(&samples, &hints);
    let fix = outcome.verdict.fix().expect("a fix");
    assert!(FixErrors::between(fix.position_m, truth_position).error_3d < 0.05);
    assert_eq!(locator.refit_counts().moved_to_earlier_path, 1);
}
