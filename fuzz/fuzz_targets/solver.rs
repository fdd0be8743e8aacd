//! Fuzz target: `solution::solve` on arbitrary speaker positions (NaN, infinite, coincident,
//! coplanar), pseudoranges, sigmas, settings and an optional depth. It must return (never panic
//! or loop without bound), and a fix must be finite, inside the tank and within the GDOP limit.
#![no_main]

use std::sync::LazyLock;

use arbitrary::Arbitrary;
use fishloc::config::Config;
use fishloc::core::solution::{self, DepthMeasurement, Measurement, SolverSettings};
use libfuzzer_sys::fuzz_target;

/// Parsed once: parsing costs more than most solves.
static DEFAULTS: LazyLock<Config> = LazyLock::new(Config::default);

/// Gauss-Newton iterations at most, as the config allows.
const MAX_ITERATIONS: usize = fishloc::config::MAX_SOLVER_ITERATIONS;

#[derive(Debug, Arbitrary)]
struct Input {
    /// Each speaker is a fuzzed position or a copy of an earlier one (coincident).
    speakers: Vec<Speaker>,
    measurements: Vec<(u8, f64, f64)>,
    gdop_limit: f64,
    max_iterations: u16,
    convergence_m: f64,
    false_alarm_probability: f64,
    /// A measured depth (z, sigma): three speakers then suffice.
    depth: Option<(f64, f64)>,
}

#[derive(Debug, Arbitrary)]
enum Speaker {
    At([f64; 3]),
    SameAs(u8),
    /// The default tank's speaker `n % 4` moved by a small offset (near-realistic geometry).
    Near(u8, [i8; 3]),
}

fuzz_target!(|input: Input| {
    let defaults = &*DEFAULTS;
    let mut speakers: Vec<[f64; 3]> = Vec::new();
    for s in input.speakers.iter().take(12) {
        let p = match *s {
            Speaker::At(p) => p,
            Speaker::SameAs(i) if !speakers.is_empty() => speakers[usize::from(i) % speakers.len()],
            Speaker::SameAs(_) => [0.0; 3],
            Speaker::Near(i, d) => {
                let base = defaults.speakers[usize::from(i) % 4].position_m;
                [0, 1, 2].map(|k| base[k] + f64::from(d[k]) * 0.01)
            }
        };
        speakers.push(p);
    }
    let measurements: Vec<Measurement> = input
        .measurements
        .iter()
        .take(16)
        .map(|&(speaker, pseudorange_m, sigma_m)| Measurement {
            speaker: usize::from(speaker),
            pseudorange_m,
            sigma_m,
        })
        .collect();
    let settings = SolverSettings {
        speakers,
        tank: defaults.tank.clone(),
        gdop_limit: input.gdop_limit,
        max_iterations: usize::from(input.max_iterations) % (MAX_ITERATIONS + 1),
        convergence_m: input.convergence_m,
        false_alarm_probability: input.false_alarm_probability,
        sample_clock: None,
    };
    let depth = input.depth.map(|(z_m, sigma_m)| DepthMeasurement { z_m, sigma_m });
    if let Ok(fix) = solution::solve_with_depth(&settings, &measurements, depth) {
        assert!(settings.tank.admits_fix(fix.position_m), "{:?}", fix.position_m);
        assert!(fix.clock_bias_m.is_finite());
        assert!(fix.dop.gdop <= settings.gdop_limit, "{}", fix.dop.gdop);
        assert_eq!(fix.residuals_m.len(), measurements.len());
    }
});
