//! Fuzz target: arbitrary text → `Config::from_toml_str`. It must return, and an accepted config
//! must be one the pipeline can be built from without an unbounded allocation or loop.
#![no_main]

use fishloc::config::{Config, MAX_SOLVER_ITERATIONS, MAX_WINDOW_SAMPLES};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    match Config::from_toml_str(text, "fuzz.toml") {
        Ok(config) => {
            assert!(config.window_samples() <= MAX_WINDOW_SAMPLES);
            assert!(config.solver.max_iterations <= MAX_SOLVER_ITERATIONS);
            assert!(config.speakers.len() >= 4);
            assert!(config.speakers.iter().all(|s| s.position_m.iter().all(|v| v.is_finite())));
        }
        Err(e) => assert!(e.to_string().starts_with("config fuzz.toml: "), "{e}"),
    }
});
