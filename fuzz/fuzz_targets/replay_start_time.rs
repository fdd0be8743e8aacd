//! Fuzz target: arbitrary text as a replayed recording's sidecar and as its file name →
//! `robot::audio::replay_time` (when `fishloc run` replays it). Nothing may panic; a time read is
//! finite.
#![no_main]

use fishloc::robot::audio::replay_time::{parse_sidecar, time_in_name};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(t) = parse_sidecar(text, "rec.wav.json") {
        assert!(t.is_finite(), "{t}");
    }
    if let Some(Ok(t)) = time_in_name(text, "rec.wav") {
        assert!(t.is_finite(), "{t}");
    }
});
