//! Fuzz target: arbitrary text as a pulse calibration file and as a positions file →
//! `io::pulse_calibration_file::parse` (on the default configuration's speakers) and
//! `parse_positions` (what `fishloc calibrate` and a config's `chirp.calibration` read). Nothing
//! may panic; an accepted calibration makes a locator and passes its own check; accepted
//! positions are finite.
#![no_main]

use std::sync::Arc;

use fishloc::config::Config;
use fishloc::core::pipeline::Locator;
use fishloc::io::pulse_calibration_file::{parse, parse_positions};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(positions) = parse_positions(text, "fuzz.txt") {
        assert!(positions.iter().all(|(_, p)| p.iter().all(|v| v.is_finite())));
    }
    let config = Config::default();
    let names: Vec<&str> = config.speakers.iter().map(|s| s.name.as_str()).collect();
    if let Ok(calibration) = parse(text, "fuzz.toml", config.sample_rate_hz, &names) {
        assert!(calibration.check(config.sample_rate_hz, &names).is_ok());
        let mut setup = config.setup();
        setup.chirp.calibration = "fuzz.toml".into();
        setup.chirp.pulses = Some(Arc::new(calibration));
        let _ = Locator::new(&setup);
    }
});
