//! A capture device that may be missing when the daemon starts (the I2S card not probed yet, a
//! USB microphone plugged in later): an [`AudioSource`] that opens it, retrying with back-off on
//! the daemon's clock, while the daemon keeps running.
//!
//! Input: a function that opens the real source, the daemon's [`Clock`] and the longest wait
//! between attempts (`audio.reopen_backoff_max_s`). Output: while the device cannot be opened,
//! every capture fails at once with [`AudioError::NotOpen`] carrying the latest open error
//! ([`AudioError::JustOpened`] for the window at which it opened; the
//! daemon records a `no_signal` cycle with reason code `capture`, keeps feeding the watchdogs,
//! and the fins stay under their fail-safes). An attempt is made when the source is built and
//! then, when the back-off allows, at a capture: right at the window's opening, so a device that
//! opens has a whole period to start before the next window, which is the first it captures.
//! Once open, captures go to the source, which repairs later losses itself (the ALSA backend's
//! supervisor reopens a lost stream with the same back-off). Without this, a device missing at
//! start made `fishloc run` exit, and systemd's start limit gave up on it after five restarts.

use std::sync::Arc;
use std::time::Duration;

use super::{reopen_delay, AudioError, AudioSource, CaptureReport, CaptureWindow};
use crate::robot::clock::Clock;

/// Opens the real source.
pub type Opener = Box<dyn FnMut() -> Result<Box<dyn AudioSource>, AudioError>>;

pub struct DeferredSource {
    open: Opener,
    name: String,
    clock: Arc<dyn Clock>,
    backoff_max: Duration,
    state: State,
}

enum State {
    Open(Box<dyn AudioSource>),
    Closed {
        /// Failed attempts in a row.
        attempts: u32,
        /// When the latest attempt was made (daemon clock, s).
        attempted_s: f64,
        /// Why it failed.
        error: String,
    },
}

impl DeferredSource {
    /// Tries to open `name` at once; if that fails, logs why and keeps trying at later captures,
    /// waiting 0.1 s doubling up to `backoff_max` (daemon clock) between attempts.
    pub fn open(name: String, clock: Arc<dyn Clock>, backoff_max: Duration, open: Opener) -> DeferredSource {
        let mut source = DeferredSource {
            open,
            name,
            clock,
            backoff_max,
            state: State::Closed {
                attempts: 0,
                attempted_s: f64::NEG_INFINITY,
                error: String::new(),
            },
        };
        source.attempt();
        if let State::Closed { error, .. } = &source.state {
            log::error!(
                "{}: cannot open: {error}; running without it, retrying with back-off",
                source.name
            );
        }
        source
    }

    /// Whether the device is open.
    pub fn is_open(&self) -> bool {
        matches!(self.state, State::Open(_))
    }

    /// One open attempt; on failure the back-off grows.
    fn attempt(&mut self) {
        let attempts = match &self.state {
            State::Open(_) => return,
            State::Closed { attempts, .. } => *attempts,
        };
        let attempted_s = self.clock.now_s();
        self.state = match (self.open)() {
            Ok(source) => {
                if attempts > 0 {
                    log::info!(
                        "{}: opened after {} failed attempt(s): {}",
                        self.name,
                        attempts,
                        source.describe()
                    );
                }
                State::Open(source)
            }
            Err(e) => State::Closed {
                attempts: attempts.saturating_add(1),
                attempted_s,
                error: e.to_string(),
            },
        };
    }

    /// Whether the back-off allows an attempt now. A clock stepped back (the latest attempt lies
    /// ahead) allows one at once rather than waiting out the step.
    fn attempt_due(&self) -> bool {
        let State::Closed {
            attempts, attempted_s, ..
        } = &self.state
        else {
            return false;
        };
        let now = self.clock.now_s();
        let wait_s = reopen_delay(*attempts, self.backoff_max).as_secs_f64();
        now - attempted_s >= wait_s || now < *attempted_s
    }
}

impl AudioSource for DeferredSource {
    /// Captures from the open device; while it is not open, makes an attempt if one is due and
    /// fails this window at once.
    fn capture(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError> {
        if let State::Open(source) = &mut self.state {
            return source.capture(window, out);
        }
        out.clear();
        if self.attempt_due() {
            self.attempt();
        }
        match &self.state {
            State::Open(_) => Err(AudioError::JustOpened {
                device: self.name.clone(),
            }),
            State::Closed { attempts, error, .. } => Err(AudioError::NotOpen {
                device: self.name.clone(),
                attempts: *attempts,
                reason: error.clone(),
            }),
        }
    }

    fn describe(&self) -> String {
        match &self.state {
            State::Open(source) => source.describe(),
            State::Closed { .. } => format!("{} (not open yet)", self.name),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::clock::SimClock;
    use std::cell::RefCell;
    use std::rc::Rc;

    /// A source that hands out one frame of silence.
    struct Silence;

    impl AudioSource for Silence {
        fn capture(&mut self, _: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError> {
            out.clear();
            out.push(0.0);
            Ok(CaptureReport {
                channels: 1,
                frames: 1,
                ..CaptureReport::default()
            })
        }
        fn describe(&self) -> String {
            "silence".into()
        }
    }

    fn window() -> CaptureWindow {
        CaptureWindow {
            start_local_s: 0.0,
            frames: 1,
            sample_rate: 48_000,
        }
    }

    #[test]
    fn attempts_back_off_on_the_clock_until_the_device_opens() {
        let clock = Arc::new(SimClock::new(1_797_000_000.0, 0.0).unwrap());
        let attempts_at = Rc::new(RefCell::new(Vec::new()));
        let opener: Opener = {
            let (clock, attempts_at) = (Arc::clone(&clock), Rc::clone(&attempts_at));
            Box::new(move || {
                attempts_at.borrow_mut().push(clock.now_s());
                if attempts_at.borrow().len() < 12 {
                    Err(AudioError::Device {
                        device: "mic".into(),
                        reason: "no such card".into(),
                    })
                } else {
                    Ok(Box::new(Silence))
                }
            })
        };
        let mut source = DeferredSource::open("mic".into(), clock.clone(), Duration::from_secs(2), opener);
        assert!(!source.is_open());
        assert!(source.describe().contains("not open yet"));
        // Captures every 0.05 s: the attempts follow the back-off, not the captures.
        let mut out = vec![1.0; 8];
        let mut errors = 0;
        for _ in 0..400 {
            clock.sleep_until_s(clock.now_s() + 0.05);
            match source.capture(&window(), &mut out) {
                Err(AudioError::NotOpen { device, reason, .. }) => {
                    assert!(out.is_empty());
                    assert_eq!(device, "mic");
                    assert!(reason.contains("no such card"), "{reason}");
                    errors += 1;
                }
                Err(AudioError::JustOpened { .. }) => assert_eq!(attempts_at.borrow().len(), 12),
                Ok(report) => {
                    assert_eq!(report.frames, 1);
                    break;
                }
                Err(e) => panic!("{e}"),
            }
        }
        assert!(source.is_open());
        assert_eq!(source.describe(), "silence");
        let at = attempts_at.borrow();
        assert_eq!(at.len(), 12);
        let gaps: Vec<f64> = at.windows(2).map(|w| w[1] - w[0]).collect();
        // Each gap is the back-off rounded up to the next capture (0.05 s apart).
        for (k, gap) in gaps.iter().enumerate() {
            let wait = reopen_delay(k as u32 + 1, Duration::from_secs(2)).as_secs_f64();
            assert!(
                *gap >= wait - 1e-6 && *gap <= wait + 0.05 + 1e-6,
                "gap {k}: {gap} for {wait}"
            );
        }
        assert!(errors > gaps.len(), "captures in between fail without an attempt");
    }

    #[test]
    fn a_clock_stepped_back_does_not_wait_out_the_step() {
        let clock = Arc::new(SimClock::new(1_797_000_000.0, 0.0).unwrap());
        let attempts = Rc::new(RefCell::new(0));
        let opener: Opener = {
            let attempts = Rc::clone(&attempts);
            Box::new(move || {
                *attempts.borrow_mut() += 1;
                Err(AudioError::Capture("absent".into()))
            })
        };
        let mut source = DeferredSource::open("mic".into(), clock.clone(), Duration::from_secs(30), opener);
        let mut out = Vec::new();
        for _ in 0..10 {
            clock.sleep_until_s(clock.now_s() + 40.0);
            let _ = source.capture(&window(), &mut out);
        }
        assert_eq!(*attempts.borrow(), 11);
        clock.step_s(-1e5);
        let _ = source.capture(&window(), &mut out);
        assert_eq!(*attempts.borrow(), 12);
    }
}
