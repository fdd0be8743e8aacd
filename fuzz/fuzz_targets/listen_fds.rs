//! Fuzz target: arbitrary text as the service manager's `LISTEN_PID`, `LISTEN_FDS` and
//! `LISTEN_FDNAMES` → `robot::activation::announced_descriptors` (what `fishloc run` reads at
//! start). Nothing may panic; an accepted announcement names as many descriptors as it counts,
//! at most `MAX_PASSED`, and only for the process it names.
#![no_main]

use fishloc::robot::activation::{announced_descriptors, MAX_PASSED};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut parts = text.splitn(3, '\n');
    let (pid, count, names) = (parts.next(), parts.next(), parts.next());
    if let Ok(Some(announced)) = announced_descriptors(pid, count, names, 4242) {
        assert_eq!(pid.and_then(|p| p.parse::<u32>().ok()), Some(4242));
        assert!(announced.len() <= MAX_PASSED);
        assert_eq!(count.and_then(|c| c.parse::<usize>().ok()), Some(announced.len()));
    }
});
