//! Whether the system clock was synchronised (NTP) when the daemon started, for its log: the
//! capture window is placed by this clock, so a robot that dived with an unsynchronised one (NTP
//! failed before the dive, a reboot underwater with fake-hwclock's saved time) may hear nothing,
//! and the operator should be able to see why.
//!
//! Input: the kernel's NTP state and systemd-timesyncd's runtime directory. Output: a
//! [`ClockSync`] naming the source that answered. Sources, the first that answers wins:
//! 1. the kernel's own flag (`adjtimex(2)` read-only: `STA_UNSYNC`), which every NTP client
//!    (chrony, ntpd, timesyncd) clears once it disciplines the clock. systemd's `ProtectClock=yes`
//!    (the unit's) filters `adjtimex` for reading too: it then fails with `EPERM`;
//! 2. systemd-timesyncd's marker `/run/systemd/timesync/synchronized` (systemd-timesyncd(8)),
//!    readable inside the sandbox; its directory exists only where timesyncd has run.
//!
//! With neither (the sandbox and another NTP client, e.g. chrony), the answer is [`ClockSync::Unknown`]:
//! never a guess.

use std::fmt;
use std::path::Path;

/// systemd-timesyncd's runtime directory; it touches `synchronized` there on its first sync.
pub const TIMESYNCD_DIR: &str = "/run/systemd/timesync";

/// Where an answer came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SyncSource {
    Kernel,
    Timesyncd,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockSync {
    Synchronised(SyncSource),
    Unsynchronised(SyncSource),
    Unknown,
}

impl fmt::Display for ClockSync {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let source = |s: &SyncSource| match s {
            SyncSource::Kernel => "the kernel's NTP state",
            SyncSource::Timesyncd => "systemd-timesyncd's marker in /run/systemd/timesync",
        };
        match self {
            ClockSync::Synchronised(s) => write!(f, "synchronised (says {})", source(s)),
            ClockSync::Unsynchronised(s) => write!(f, "NOT synchronised (says {})", source(s)),
            ClockSync::Unknown => f.write_str(
                "unknown: the kernel's NTP state is hidden (ProtectClock=yes) and systemd-timesyncd is \
                 not running (with chrony, `chronyc tracking` says)",
            ),
        }
    }
}

/// The system clock's state now, from the first source that answers.
pub fn clock_sync() -> ClockSync {
    decide(kernel_synchronised(), Path::new(TIMESYNCD_DIR))
}

/// `kernel`: the kernel's answer, `None` where the call was refused.
fn decide(kernel: Option<bool>, timesyncd_dir: &Path) -> ClockSync {
    match kernel {
        Some(true) => ClockSync::Synchronised(SyncSource::Kernel),
        Some(false) => ClockSync::Unsynchronised(SyncSource::Kernel),
        None if timesyncd_dir.join("synchronized").exists() => ClockSync::Synchronised(SyncSource::Timesyncd),
        None if timesyncd_dir.is_dir() => ClockSync::Unsynchronised(SyncSource::Timesyncd),
        None => ClockSync::Unknown,
    }
}

/// The kernel's `STA_UNSYNC` flag, read without changing anything (`modes = 0`); `None` where the
/// call fails (a seccomp filter such as systemd's `ProtectClock=yes`).
fn kernel_synchronised() -> Option<bool> {
    // SAFETY: `timex` is plain data, zeroed means `modes = 0` (read only), and the pointer is to a
    // live local for the call's duration.
    let mut timex: libc::timex = unsafe { std::mem::zeroed() };
    let state = unsafe { libc::adjtimex(&mut timex) };
    (state >= 0).then_some(timex.status & libc::STA_UNSYNC == 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kernel_answers_first() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("synchronized"), "").unwrap();
        assert_eq!(
            decide(Some(false), dir.path()),
            ClockSync::Unsynchronised(SyncSource::Kernel)
        );
        assert_eq!(
            decide(Some(true), dir.path()),
            ClockSync::Synchronised(SyncSource::Kernel)
        );
    }

    #[test]
    fn in_the_sandbox_timesyncd_marker_decides_and_its_absence_is_unknown() {
        let dir = tempfile::tempdir().unwrap();
        let timesyncd = dir.path().join("timesync");
        assert_eq!(decide(None, &timesyncd), ClockSync::Unknown);
        std::fs::create_dir(&timesyncd).unwrap();
        assert_eq!(
            decide(None, &timesyncd),
            ClockSync::Unsynchronised(SyncSource::Timesyncd)
        );
        std::fs::write(timesyncd.join("synchronized"), "").unwrap();
        assert_eq!(decide(None, &timesyncd), ClockSync::Synchronised(SyncSource::Timesyncd));
    }

    /// The real call: the kernel's `TIME_ERROR` clock state (5) goes with `STA_UNSYNC`, so the
    /// flag read here agrees with the call's own return value.
    #[test]
    fn the_kernel_flag_agrees_with_the_clock_state() {
        let mut timex: libc::timex = unsafe { std::mem::zeroed() };
        let state = unsafe { libc::adjtimex(&mut timex) };
        match kernel_synchronised() {
            None => {
                assert!(state < 0);
                eprintln!("SKIPPED: adjtimex is refused here (a seccomp filter)");
            }
            Some(synchronised) => assert_eq!(synchronised, state != libc::TIME_ERROR, "state {state}"),
        }
    }
}
