//! The acoustic clock as a reference clock for chrony: each cycle's measured clock offset sent
//! as one sample of chrony's SOCK refclock protocol (`refclock SOCK PATH` in chrony.conf, as
//! gpsd's time output does). fishloc never sets the clock: chronyd weighs the samples with its
//! other sources and disciplines the clock itself (docs/DEPLOY.md "chrony").
//!
//! Input: a cycle's [`CycleRecord`] and [`Window`]. Output: at most one datagram to chronyd's
//! socket, `struct sock_sample` of chrony's refclock_sock.c: `tv`, the receiver (system) clock
//! when the transmission began, and `offset`, transmitter minus receiver time there (chrony's
//! "true time minus system time", the negative of the record's receiver-minus-transmitter
//! `measured_offset_s`), no pulse, no leap second. The transmission began at
//! `transmission_local_s - correction_s + measured_offset_s` on the receiver clock: the window
//! expected it at the transmitter's `period * k + offset` plus the correction, and it came
//! `measured_offset_s - correction_s` later.
//!
//! Integrity: a wrong time fed to chrony is this output's worst failure, so a sample goes out
//! only from a cycle whose fix is verified (the residual test passed), in a normal (tracking)
//! window, with a measured offset the tracking filter learned (its gate did not withhold the
//! cycle, [`crate::robot::track`]) whose 1-sigma is within `chrony.max_sigma_s`, and NEVER while the offset is
//! `period_ambiguous`: after a search without a clock known right at start the offset is
//! known only modulo the schedule's period, and it would step chrony by whole periods. Any
//! other cycle sends nothing ([`Withheld`] says why, at debug level); chrony then sees the
//! source go unreachable rather than wrong.
//!
//! The layout is the C ABI of the target's chronyd: on 64-bit Linux a 16-byte `timeval`
//! (40 bytes in all); on 32-bit (the Pi Zero's armhf) the 8-byte `timeval` of a 32-bit
//! `time_t` (32 bytes), which Debian bookworm's chrony 4.3 expects and chrony 4.4 and later
//! also accept where their own `time_t` is 64-bit. SOCK samples carry no error: chrony.conf's
//! `precision` must state `max_sigma_s` for all of them.

use std::io::ErrorKind;
use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;

use crate::config::ChronyConfig;
use crate::core::pipeline::Status;
use crate::robot::acquisition::AcquisitionState;
use crate::robot::daemon::CycleRecord;
use crate::robot::outputs::{FixOutput, OutputError};
use crate::robot::schedule::Window;

/// `SOCK_MAGIC` of chrony's refclock_sock.c ("SOCK").
pub const SOCK_MAGIC: u32 = 0x534f_434b;
/// The largest `struct sock_sample` (64-bit `time_t`).
pub const MAX_SAMPLE_BYTES: usize = 40;

/// How wide `time_t` and `suseconds_t` are in chronyd's `struct timeval`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeWord {
    Bits32,
    Bits64,
}

impl TimeWord {
    /// This target's: a `long`, as glibc's `timeval` without `_TIME_BITS=64`.
    pub const NATIVE: TimeWord = if cfg!(target_pointer_width = "64") {
        TimeWord::Bits64
    } else {
        TimeWord::Bits32
    };

    fn bytes(self) -> usize {
        match self {
            TimeWord::Bits32 => 4,
            TimeWord::Bits64 => 8,
        }
    }
}

/// One reference-clock sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeSample {
    /// The receiver (system) clock when the transmission began (s since the epoch).
    pub receiver_s: f64,
    /// Transmitter minus receiver time at `receiver_s` (s): what chrony adds to its clock.
    pub offset_s: f64,
}

/// Why a cycle sent chrony nothing.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Withheld {
    #[error("no fix")]
    NoFix,
    #[error("the fix is not verified (no residual test passed)")]
    Unverified,
    #[error("a search window: its offset only re-acquires the transmission")]
    Searching,
    #[error("the offset is known only modulo the period")]
    PeriodAmbiguous,
    #[error("no measured offset")]
    NoOffset,
    #[error("the tracking filter did not learn the offset")]
    Rejected,
    #[error("the offset's 1-sigma {sigma_s:.6} s is above chrony.max_sigma_s {max_sigma_s:.6} s")]
    TooUncertain { sigma_s: f64, max_sigma_s: f64 },
}

/// The sample a cycle may send chrony, or why it may not (see the module's integrity rules).
pub fn sample_of(record: &CycleRecord, window: &Window, max_sigma_s: f64) -> Result<TimeSample, Withheld> {
    let clock = &record.clock;
    if record.fix.status != Status::Fix {
        return Err(Withheld::NoFix);
    }
    if record.fix.verified != Some(true) {
        return Err(Withheld::Unverified);
    }
    if record.state != AcquisitionState::Tracking {
        return Err(Withheld::Searching);
    }
    if clock.period_ambiguous {
        return Err(Withheld::PeriodAmbiguous);
    }
    let (Some(measured_s), Some(sigma_s)) = (clock.measured_offset_s, clock.measured_sigma_s) else {
        return Err(Withheld::NoOffset);
    };
    if clock.rejected.is_some() {
        return Err(Withheld::Rejected);
    }
    if sigma_s.is_nan() || sigma_s > max_sigma_s {
        return Err(Withheld::TooUncertain { sigma_s, max_sigma_s });
    }
    Ok(TimeSample {
        receiver_s: window.transmission_local_s - clock.correction_s + measured_s,
        offset_s: -measured_s,
    })
}

/// `sample` as chronyd's `struct sock_sample` in native byte order, and its length; `None`
/// when its time does not fit the `time_t` (32 bits: after January 2038) or is not finite.
pub fn encode(sample: &TimeSample, word: TimeWord) -> Option<([u8; MAX_SAMPLE_BYTES], usize)> {
    if !sample.receiver_s.is_finite() || !sample.offset_s.is_finite() {
        return None;
    }
    let mut seconds = sample.receiver_s.floor();
    let mut micros = ((sample.receiver_s - seconds) * 1e6).round();
    if micros >= 1e6 {
        seconds += 1.0;
        micros -= 1e6;
    }
    let (seconds, micros) = (seconds as i64, micros as i64);
    let mut bytes = [0u8; MAX_SAMPLE_BYTES];
    let w = word.bytes();
    match word {
        TimeWord::Bits32 => {
            bytes[..4].copy_from_slice(&i32::try_from(seconds).ok()?.to_ne_bytes());
            bytes[4..8].copy_from_slice(&i32::try_from(micros).ok()?.to_ne_bytes());
        }
        TimeWord::Bits64 => {
            bytes[..8].copy_from_slice(&seconds.to_ne_bytes());
            bytes[8..16].copy_from_slice(&micros.to_ne_bytes());
        }
    }
    // offset (a double, 8-aligned after the timeval), then pulse, leap and _pad (0), magic.
    let offset_at = 2 * w;
    bytes[offset_at..offset_at + 8].copy_from_slice(&sample.offset_s.to_ne_bytes());
    let magic_at = offset_at + 8 + 12;
    bytes[magic_at..magic_at + 4].copy_from_slice(&SOCK_MAGIC.to_ne_bytes());
    Some((bytes, magic_at + 4))
}

/// Sends each cycle's sample to chronyd's SOCK refclock socket.
pub struct ChronySock {
    socket: UnixDatagram,
    path: PathBuf,
    max_sigma_s: f64,
    /// Whether the last send failed: a chronyd that is down is reported once, not every cycle.
    failing: bool,
}

impl ChronySock {
    /// An unbound datagram socket: each sample is sent to the path, so a chronyd restarted
    /// (its socket made anew) is reached again without a reconnect.
    pub fn new(config: &ChronyConfig) -> std::io::Result<ChronySock> {
        Ok(ChronySock {
            socket: UnixDatagram::unbound()?,
            path: PathBuf::from(&config.socket),
            max_sigma_s: config.max_sigma_s,
            failing: false,
        })
    }
}

impl FixOutput for ChronySock {
    fn publish(&mut self, record: &CycleRecord, window: &Window) -> Result<(), OutputError> {
        let sample = match sample_of(record, window, self.max_sigma_s) {
            Ok(sample) => sample,
            Err(why) => {
                log::debug!("cycle {}: nothing to chrony: {why}", record.cycle);
                return Ok(());
            }
        };
        let output = self.describe();
        let error = |reason: String| OutputError {
            output: output.clone(),
            reason,
        };
        let (bytes, len) = encode(&sample, TimeWord::NATIVE).ok_or_else(|| {
            error(format!(
                "the time {} s does not fit chrony's timeval",
                sample.receiver_s
            ))
        })?;
        match self.socket.send_to(&bytes[..len], &self.path) {
            Ok(_) => {
                if std::mem::take(&mut self.failing) {
                    log::info!("{output}: sending samples again");
                }
                Ok(())
            }
            Err(e) if self.failing => {
                log::debug!("cycle {}: {output}: {e}", record.cycle);
                Ok(())
            }
            Err(e) => {
                self.failing = true;
                let hint = match e.kind() {
                    ErrorKind::NotFound | ErrorKind::ConnectionRefused => {
                        " (is chronyd running with `refclock SOCK` at this path?)"
                    }
                    ErrorKind::PermissionDenied => {
                        " (the socket must be writable by the daemon's user: docs/DEPLOY.md)"
                    }
                    _ => "",
                };
                Err(error(format!("{e}{hint}; reported again once it works")))
            }
        }
    }

    fn describe(&self) -> String {
        format!("chrony SOCK {}", self.path.display())
    }
}

#[cfg(test)]
mod tests {
    use std::mem::{offset_of, size_of};
    use std::os::raw::{c_int, c_long};

    use super::*;
    use crate::robot::daemon::tests::full_cycle_record;
    use crate::robot::track::ClockRejection;

    /// chrony's `struct sock_sample` with glibc's `timeval` of `long`s, as this target's C
    /// compiler lays it out.
    #[repr(C)]
    struct CSockSample {
        tv_sec: c_long,
        tv_usec: c_long,
        offset: f64,
        pulse: c_int,
        leap: c_int,
        pad: c_int,
        magic: c_int,
    }

    fn word_at(bytes: &[u8], at: usize, word: TimeWord) -> i64 {
        match word {
            TimeWord::Bits32 => i64::from(i32::from_ne_bytes(bytes[at..at + 4].try_into().unwrap())),
            TimeWord::Bits64 => i64::from_ne_bytes(bytes[at..at + 8].try_into().unwrap()),
        }
    }

    fn int_at(bytes: &[u8], at: usize) -> u32 {
        u32::from_ne_bytes(bytes[at..at + 4].try_into().unwrap())
    }

    fn f64_at(bytes: &[u8], at: usize) -> f64 {
        f64::from_ne_bytes(bytes[at..at + 8].try_into().unwrap())
    }

    /// A tracking cycle's verified fix, its offset learned: one chrony may have.
    fn good_cycle() -> (CycleRecord, Window) {
        let mut record = full_cycle_record(ClockRejection::InvalidSample);
        record.fix.status = Status::Fix;
        record.fix.verified = Some(true);
        record.clock.rejected = None;
        record.clock.correction_s = 0.002;
        record.clock.measured_offset_s = Some(0.0025);
        record.clock.measured_sigma_s = Some(3e-5);
        let window = Window {
            transmission_local_s: 1_781_000_000.002,
            opens_local_s: 1_780_999_999.502,
            period_index: 178_100_000,
        };
        (record, window)
    }

    #[test]
    fn the_layout_is_the_c_compilers_for_this_target() {
        let sample = TimeSample {
            receiver_s: 1_781_000_000.25,
            offset_s: -0.125,
        };
        let (bytes, len) = encode(&sample, TimeWord::NATIVE).unwrap();
        assert_eq!(len, size_of::<CSockSample>());
        let word = TimeWord::NATIVE;
        assert_eq!(word_at(&bytes, offset_of!(CSockSample, tv_sec), word), 1_781_000_000);
        assert_eq!(word_at(&bytes, offset_of!(CSockSample, tv_usec), word), 250_000);
        assert_eq!(f64_at(&bytes, offset_of!(CSockSample, offset)), -0.125);
        for zero in [
            offset_of!(CSockSample, pulse),
            offset_of!(CSockSample, leap),
            offset_of!(CSockSample, pad),
        ] {
            assert_eq!(int_at(&bytes, zero), 0);
        }
        assert_eq!(int_at(&bytes, offset_of!(CSockSample, magic)), SOCK_MAGIC);
        assert!(bytes[len..].iter().all(|&b| b == 0));
    }

    #[test]
    fn both_timeval_widths_lay_out_as_chrony_reads_them() {
        let sample = TimeSample {
            receiver_s: 1_781_000_000.999_999_7,
            offset_s: 0.5,
        };
        // (word, timeval bytes, total): the double 8-aligned right after the timeval either way.
        for (word, tv, total) in [(TimeWord::Bits32, 8, 32), (TimeWord::Bits64, 16, 40)] {
            let (bytes, len) = encode(&sample, word).unwrap();
            assert_eq!(len, total, "{word:?}");
            // The microseconds round up into the next second.
            assert_eq!(word_at(&bytes, 0, word), 1_781_000_001, "{word:?}");
            assert_eq!(word_at(&bytes, tv / 2, word), 0, "{word:?}");
            assert_eq!(f64_at(&bytes, tv), 0.5);
            assert_eq!(int_at(&bytes, total - 4), SOCK_MAGIC);
            assert_eq!(&bytes[tv + 8..total - 4], &[0; 12]);
        }
        let after_2038 = TimeSample {
            receiver_s: 2_147_483_648.0,
            offset_s: 0.0,
        };
        assert!(encode(&after_2038, TimeWord::Bits32).is_none());
        assert!(encode(&after_2038, TimeWord::Bits64).is_some());
        let nan = TimeSample {
            receiver_s: f64::NAN,
            offset_s: 0.0,
        };
        assert!(encode(&nan, TimeWord::NATIVE).is_none());
    }

    #[test]
    fn the_sample_is_the_transmission_on_the_receiver_clock_and_transmitter_minus_receiver() {
        let (record, window) = good_cycle();
        let sample = sample_of(&record, &window, 1e-4).unwrap();
        // Receiver 2.5 ms ahead: chrony must move its clock back by 2.5 ms.
        assert_eq!(sample.offset_s, -0.0025);
        // Expected at ...000.002 with the window moved 2 ms: it began 0.5 ms after that.
        assert!(
            (sample.receiver_s - 1_781_000_000.002_5).abs() < 1e-6,
            "{}",
            sample.receiver_s
        );
        // The transmitter's time of the transmission is its schedule's: period * k + offset.
        assert!((sample.receiver_s + sample.offset_s - 1_781_000_000.0).abs() < 1e-6);
    }

    #[test]
    fn no_sample_unless_a_verified_tracked_learned_unambiguous_offset() {
        let (good, window) = good_cycle();
        type Spoil = fn(&mut CycleRecord);
        let cases: [(&str, Spoil, Withheld); 8] = [
            ("no fix", |r| r.fix.status = Status::NoSignal, Withheld::NoFix),
            ("rejected fix", |r| r.fix.status = Status::Rejected, Withheld::NoFix),
            ("unverified", |r| r.fix.verified = Some(false), Withheld::Unverified),
            (
                "searching",
                |r| r.state = AcquisitionState::Searching,
                Withheld::Searching,
            ),
            (
                "ambiguous",
                |r| r.clock.period_ambiguous = true,
                Withheld::PeriodAmbiguous,
            ),
            ("no offset", |r| r.clock.measured_offset_s = None, Withheld::NoOffset),
            (
                "tracker rejected",
                |r| {
                    r.clock.rejected = Some(ClockRejection::Jump {
                        residual_s: 0.01,
                        limit_s: 0.002,
                    })
                },
                Withheld::Rejected,
            ),
            (
                "too uncertain",
                |r| r.clock.measured_sigma_s = Some(2e-4),
                Withheld::TooUncertain {
                    sigma_s: 2e-4,
                    max_sigma_s: 1e-4,
                },
            ),
        ];
        for (name, spoil, why) in cases {
            let mut record = good.clone();
            spoil(&mut record);
            assert_eq!(sample_of(&record, &window, 1e-4), Err(why), "{name}");
        }
        let mut nan_sigma = good.clone();
        nan_sigma.clock.measured_sigma_s = Some(f64::NAN);
        assert!(matches!(
            sample_of(&nan_sigma, &window, 1e-4),
            Err(Withheld::TooUncertain { .. })
        ));
        assert!(sample_of(&good, &window, 1e-4).is_ok());
    }

    #[test]
    fn a_cycle_sends_one_datagram_and_a_missing_chronyd_is_reported_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fishloc.sock");
        let config = ChronyConfig {
            socket: path.display().to_string(),
            max_sigma_s: 1e-4,
        };
        let mut output = ChronySock::new(&config).unwrap();
        let (record, window) = good_cycle();
        let first = output.publish(&record, &window).unwrap_err();
        assert!(first.reason.contains("is chronyd running"), "{first}");
        output
            .publish(&record, &window)
            .expect("a second failure in a row is not reported");

        let chronyd = UnixDatagram::bind(&path).unwrap();
        chronyd.set_nonblocking(true).unwrap();
        output.publish(&record, &window).unwrap();
        let mut got = [0u8; 64];
        let len = chronyd.recv(&mut got).unwrap();
        let expected = encode(&sample_of(&record, &window, 1e-4).unwrap(), TimeWord::NATIVE).unwrap();
        assert_eq!(&got[..len], &expected.0[..expected.1]);

        let mut searching = record.clone();
        searching.state = AcquisitionState::Searching;
        output.publish(&searching, &window).unwrap();
        assert_eq!(
            chronyd.recv(&mut got).unwrap_err().kind(),
            ErrorKind::WouldBlock,
            "sent nothing"
        );
    }
}
