//! Fuzz target: arbitrary text → the dataset parsers of `fishloc eval --dataset` (a truth line
//! file, an index, a geometry JSON on the default configuration). They must return; errors name
//! the file (and line); accepted truth has a position wherever a fix is expected, and an accepted
//! geometry gives a configuration the locator can be built from.
#![no_main]

use std::sync::OnceLock;

use fishloc::config::{Config, MAX_WINDOW_SAMPLES};
use fishloc::io::dataset::{self, Expected};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    static BASE: OnceLock<Config> = OnceLock::new();
    let base = BASE.get_or_init(Config::default);
    match dataset::parse_truth(text, "truth.jsonl") {
        Ok(truths) => {
            for (line, t) in truths {
                assert!(line >= 1);
                assert!(t.expected != Expected::Fix || t.pos.is_some_and(|p| p.iter().all(|v| v.is_finite())));
            }
        }
        Err(e) => assert!(e.to_string().starts_with("truth.jsonl:"), "{e}"),
    }
    if let Err(e) = dataset::parse_index(text, "index.jsonl") {
        assert!(e.to_string().starts_with("index.jsonl:"), "{e}");
    }
    match dataset::geometry_config(text, "geometry.json", base) {
        Ok(config) => {
            assert!(config.window_samples() <= MAX_WINDOW_SAMPLES);
            assert!(config.speakers.len() >= 4);
            assert!(config.sequence.stagger_s > 0.0 && config.sequence.stagger_s.is_finite());
        }
        Err(e) => assert!(e.to_string().starts_with("geometry.json: "), "{e}"),
    }
});
