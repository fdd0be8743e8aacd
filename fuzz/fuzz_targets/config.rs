//! Fuzz target: arbitrary text → `Config::from_toml_str`, and → `FinsConfig::from_config_text`
//! (`fishloc fins-off`'s reading of `[fins]` alone). Both must return, an accepted config must be
//! one the pipeline can be built from without an unbounded allocation or loop (the search
//! window of `[acquisition]` included), and every accepted config's `[fins]` is accepted alone
//! too, with the same pins.
#![no_main]

use fishloc::config::{Config, FinsConfig, MAX_SOLVER_ITERATIONS, MAX_WINDOW_SAMPLES};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    let fins = FinsConfig::from_config_text(text, "fuzz.toml");
    if let Err(e) = &fins {
        assert!(e.to_string().starts_with("config fuzz.toml: "), "{e}");
    }
    match Config::from_toml_str(text, "fuzz.toml") {
        Ok(config) => {
            let fins = fins.expect("a valid config's [fins] is valid alone");
            assert_eq!(
                [fins.tail_pin, fins.left_pin, fins.right_pin],
                [config.fins.tail_pin, config.fins.left_pin, config.fins.right_pin]
            );
            assert!(config.window_samples() <= MAX_WINDOW_SAMPLES);
            assert!(config.search_window_samples() <= MAX_WINDOW_SAMPLES);
            assert!(config.acquisition.lost_after_cycles >= 1);
            assert!(config.solver.max_iterations <= MAX_SOLVER_ITERATIONS);
            assert!(config.speakers.len() >= 4);
            assert!(config.speakers.iter().all(|s| s.position_m.iter().all(|v| v.is_finite())));
        }
        Err(e) => assert!(e.to_string().starts_with("config fuzz.toml: "), "{e}"),
    }
});
