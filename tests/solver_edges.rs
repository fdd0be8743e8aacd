//! The solver at the edges of its geometry, on simulated recordings: beside S4 at true GDOP 16
//! (0.58 m from it, where GDOP changes by a quarter over 5 cm) a fix is a fix, with an error
//! its 95 % radii cover, and a refusal there names a reason of the fit, never `degenerate` (the
//! speakers span the tank).

use fishloc::config::Config;
use fishloc::core::arrivals::LocateHints;
use fishloc::core::pipeline::{Locator, RejectReason, Verdict};
use fishloc::core::solution::{dop_at, Rejection};
use fishloc::sim::tank::{Scenario, TankSimulator};

/// Beside S4 in the authors' tank: GDOP 16.3 (the gdop column of the eval-dev truth's rec_089,
/// recomputed here).
const BESIDE_S4: [f64; 3] = [3.2, 0.3, 2.0];
const SEEDS: u64 = 8;

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn at_true_gdop_16_beside_a_speaker_the_recordings_give_honest_fixes() {
    let config = Config::default();
    let setup = config.setup();
    let gdop = dop_at(&setup.speaker_positions(), BESIDE_S4).unwrap().gdop;
    assert!((gdop - 16.33).abs() < 0.01, "{gdop}");
    let simulator = TankSimulator::new(&setup);
    let mut locator = Locator::new(&setup);
    let hints = LocateHints::from_setup(&setup);
    let mut samples = Vec::new();
    let mut fixes = 0;
    for seed in 1..=SEEDS {
        let scenario = Scenario {
            snr_db: 20.0,
            seed,
            clock_offset_s: 0.0123,
            ..Scenario::at(BESIDE_S4)
        };
        simulator.render(&scenario, &mut samples).unwrap();
        match locator.locate(&samples, &hints).verdict {
            Verdict::Fix(fix) => {
                fixes += 1;
                let error = distance(fix.position_m, BESIDE_S4);
                let bound = fix.error.horizontal_95_m.hypot(fix.error.vertical_95_m);
                assert!(error < bound, "seed {seed}: {error} m off, 95 % radii {bound} m");
                assert!(fix.dop.gdop <= setup.solver.gdop_limit);
            }
            Verdict::Rejected { reason, .. } => assert!(
                !matches!(reason, RejectReason::Solver(Rejection::Degenerate)),
                "seed {seed}: {reason}"
            ),
            Verdict::NoSignal(why) => panic!("seed {seed}: {why}"),
        }
    }
    // Measured: 6 of 8 (one past the fold diverges, one fix is at GDOP 21 and refused).
    assert!(fixes >= 5, "{fixes} fixes of {SEEDS}");
}
