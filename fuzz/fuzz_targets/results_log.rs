//! Fuzz target: arbitrary text as a results log → `robot::status::Status::of_log` (what
//! `fishloc status` reads). Nothing may panic; a summary has at least one cycle and no more fixes
//! than cycles.
#![no_main]

use fishloc::robot::status::Status;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(status) = Status::of_log(text, 1.8e9) {
        assert!(status.cycles >= 1 && status.fixes <= status.cycles, "{status:?}");
    }
});
