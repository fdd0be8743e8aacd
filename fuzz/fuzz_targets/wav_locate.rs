//! Fuzz target: arbitrary bytes as a WAV file → the whole `fishloc locate` path (decode, sample
//! rate check, channel pick, matched filter, arrivals, solver, clipping check, JSON record) with
//! the short window of `common::short_config`. A decode error must name the input; an outcome
//! must keep the invariants of `common::check_outcome`.
#![no_main]

mod common;

use std::cell::RefCell;
use std::io::Cursor;
use std::path::Path;

use fishloc::core::arrivals::LocateHints;
use fishloc::config::Config;
use fishloc::core::pipeline::Locator;
use fishloc::io::wav;
use libfuzzer_sys::fuzz_target;

struct State {
    config: Config,
    locator: Locator,
    hints: LocateHints,
    samples: Vec<f32>,
    reader: wav::RecordingReader,
}

thread_local! {
    // Made once: planning the matched filter costs far more than one run.
    static STATE: RefCell<State> = RefCell::new({
        let config = common::short_config();
        State {
            locator: Locator::new(&config.setup()),
            hints: LocateHints::from_setup(&config.setup()),
            samples: Vec::new(),
            reader: wav::RecordingReader::default(),
            config,
        }
    });
}

fuzz_target!(|data: &[u8]| {
    STATE.with_borrow_mut(|s| {
        let label = Path::new("fuzz.wav");
        match s.reader.read_from(Cursor::new(data), label, &s.config, &mut s.samples) {
            Ok(info) => {
                // At most one window, as the daemon captures: a longer input would re-plan the
                // matched filter for its length, and every later input would pay for that plan.
                let samples = &s.samples[..s.samples.len().min(s.config.window_samples())];
                let outcome = s.locator.locate_capture(samples, &info, &s.hints);
                common::check_outcome(&outcome, &s.config);
            }
            Err(e) => {
                let message = e.to_string();
                assert!(message.starts_with("fuzz.wav: "), "{message}");
            }
        }
    });
});
