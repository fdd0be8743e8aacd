//! Fuzz target: arbitrary samples (NaN, infinities, huge values included) and hints straight
//! into `Locator::locate`, bypassing the capture stage's checks, so the matched filter, arrival
//! detector and solver see whatever a buggy or hostile source could hand them (a depth among the
//! hints: three speakers then suffice; a previous fix, which may settle two roots). The samples
//! are either raw f32 or a simulated recording of the default tank (in the short window of
//! `common::short_config`) with fuzzer-chosen samples overwritten, which drives the detector and
//! solver deep.
#![no_main]

mod common;

use std::cell::RefCell;

use arbitrary::Arbitrary;
use fishloc::core::arrivals::LocateHints;
use fishloc::config::Config;
use fishloc::core::pipeline::Locator;
use fishloc::core::solution::{DepthMeasurement, PreviousFix};
use fishloc::sim::tank::{Scenario, TankSimulator};
use libfuzzer_sys::fuzz_target;

#[derive(Debug, Arbitrary)]
enum Samples {
    /// Little-endian f32 samples, as many as the bytes hold.
    Raw(Vec<u8>),
    /// The simulated recording with (index, value) overwrites, the index wrapping.
    Simulated(Vec<(u32, f32)>),
    /// The simulated recording scaled by one factor (clipping, underflow, overflow to inf).
    Scaled(f32),
}

#[derive(Debug, Arbitrary)]
struct Input {
    samples: Samples,
    expected_start_s: f64,
    sample_clock_ppm: f64,
    sample_clock_sigma_ppm: f64,
    /// A depth hint (z, sigma), NaN and non-positive sigmas included.
    depth: Option<(f64, f64)>,
    /// A previous-fix hint (position, reach), non-finite and negative values included.
    previous_fix: Option<([f64; 3], f64)>,
}

struct State {
    config: Config,
    locator: Locator,
    simulated: Vec<f32>,
    samples: Vec<f32>,
}

thread_local! {
    static STATE: RefCell<State> = RefCell::new({
        let config = common::short_config();
        let mut simulated = Vec::new();
        TankSimulator::new(&config.setup())
            .render(&Scenario::at([0.77, -0.77, 1.87]), &mut simulated)
            .expect("the default scenario renders");
        State {
            locator: Locator::new(&config.setup()),
            simulated,
            samples: Vec::new(),
            config,
        }
    });
}

fuzz_target!(|input: Input| {
    STATE.with_borrow_mut(|s| {
        s.samples.clear();
        match &input.samples {
            Samples::Raw(bytes) => s.samples.extend(
                bytes
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            ),
            Samples::Simulated(edits) => {
                s.samples.extend_from_slice(&s.simulated);
                let n = s.samples.len();
                for &(index, value) in edits {
                    s.samples[index as usize % n] = value;
                }
            }
            Samples::Scaled(factor) => s.samples.extend(s.simulated.iter().map(|v| v * factor)),
        }
        let hints = LocateHints {
            expected_start_s: input.expected_start_s,
            sample_clock_ppm: input.sample_clock_ppm,
            sample_clock_sigma_ppm: input.sample_clock_sigma_ppm,
            depth: input.depth.map(|(z_m, sigma_m)| DepthMeasurement { z_m, sigma_m }),
            previous_fix: input
                .previous_fix
                .map(|(position_m, within_m)| PreviousFix { position_m, within_m }),
        };
        let outcome = s.locator.locate(&s.samples, &hints);
        common::check_outcome(&outcome, &s.config);
    });
});
