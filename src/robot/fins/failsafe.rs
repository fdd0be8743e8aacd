//! The fail-safes that act when the main loop cannot: a watchdog thread, a panic guard and hook,
//! and a signal handler. Each drives every fin off through the [`SharedFins`] it shares with
//! the driver.
//!
//! Input: the shared fin output; the main loop's feeds (watchdog), a panic, SIGTERM / SIGINT.
//! Output: every fin off (latched off for good on a panic or signal), and for a signal a stop
//! flag the main loop exits on.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::{lock, FinError, SharedFins};

#[derive(Debug)]
struct WatchState {
    last_feed: Instant,
    tripped: bool,
    trips: u64,
    stopped: bool,
}

/// A thread that drives every fin off when the main loop has not called [`Watchdog::feed`] for
/// the timeout. It runs on the monotonic clock: a wall-clock step must neither trip it nor
/// delay it. After a trip, the next feed re-arms it.
pub struct Watchdog {
    shared: Arc<(Mutex<WatchState>, Condvar)>,
    thread: Option<JoinHandle<()>>,
}

impl Watchdog {
    pub fn start(fins: Arc<SharedFins>, timeout: Duration) -> Result<Watchdog, FinError> {
        let shared = Arc::new((
            Mutex::new(WatchState {
                last_feed: Instant::now(),
                tripped: false,
                trips: 0,
                stopped: false,
            }),
            Condvar::new(),
        ));
        let watched = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("fishloc-watchdog".into())
            .spawn(move || watch(&watched, &fins, timeout))
            .map_err(|source| FinError::Thread {
                what: "watchdog",
                cause: source,
            })?;
        Ok(Watchdog {
            shared,
            thread: Some(thread),
        })
    }

    /// The main loop is alive.
    pub fn feed(&self) {
        let mut state = lock(&self.shared.0);
        state.last_feed = Instant::now();
        state.tripped = false;
        self.shared.1.notify_all();
    }

    /// How often the watchdog has fired.
    pub fn trips(&self) -> u64 {
        lock(&self.shared.0).trips
    }
}

fn watch(shared: &(Mutex<WatchState>, Condvar), fins: &SharedFins, timeout: Duration) {
    let (mutex, wake) = shared;
    let mut state = lock(mutex);
    loop {
        if state.stopped {
            return;
        }
        if state.tripped {
            state = wake.wait(state).unwrap_or_else(|poisoned| poisoned.into_inner());
            continue;
        }
        let fed_ago = state.last_feed.elapsed();
        if fed_ago >= timeout {
            state.tripped = true;
            state.trips += 1;
            drop(state);
            log::error!("main loop not heard from for {fed_ago:?}: fins off");
            if let Err(e) = fins.all_off() {
                log::error!("watchdog could not turn the fins off: {e}");
            }
            state = lock(mutex);
            continue;
        }
        state = wake
            .wait_timeout(state, timeout - fed_ago)
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .0;
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        lock(&self.shared.0).stopped = true;
        self.shared.1.notify_all();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Shuts the fins down when dropped, including while a panic unwinds.
pub struct FailsafeGuard {
    fins: Arc<SharedFins>,
}

impl FailsafeGuard {
    pub fn new(fins: Arc<SharedFins>) -> FailsafeGuard {
        FailsafeGuard { fins }
    }
}

impl Drop for FailsafeGuard {
    fn drop(&mut self) {
        if let Err(e) = self.fins.shut_down() {
            log::error!("could not turn the fins off: {e}");
        }
    }
}

/// How long the panic hook waits for a fin output held by another thread.
const PANIC_LOCK_WAIT: Duration = Duration::from_millis(100);

/// Adds to the process's panic hook: any panic, on any thread, shuts the fins down before the
/// previous hook (the panic message) runs. Covers `panic = "abort"` builds too, where no guard
/// is dropped.
pub fn install_panic_failsafe(fins: Arc<SharedFins>) {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if let Err(e) = fins.shut_down_within(PANIC_LOCK_WAIT) {
            eprintln!("fishloc: panic: could not turn the fins off yet: {e}");
        }
        previous(info);
    }));
}

/// Shuts the fins down on SIGTERM or SIGINT (from a thread, not the signal handler) and raises
/// a stop flag for the main loop to exit on.
pub struct SignalFailsafe {
    stop: Arc<AtomicBool>,
    handle: signal_hook::iterator::Handle,
    thread: Option<JoinHandle<()>>,
}

impl SignalFailsafe {
    pub fn install(fins: Arc<SharedFins>) -> Result<SignalFailsafe, FinError> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let mut signals = signal_hook::iterator::Signals::new([SIGTERM, SIGINT])
            .map_err(|source| FinError::Signal { cause: source })?;
        let handle = signals.handle();
        let stop = Arc::new(AtomicBool::new(false));
        let raised = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("fishloc-signals".into())
            .spawn(move || {
                for signal in signals.forever() {
                    let result = fins.shut_down();
                    raised.store(true, Ordering::SeqCst);
                    match result {
                        Ok(()) => log::warn!("signal {signal}: fins off, stopping"),
                        Err(e) => log::error!("signal {signal}: could not turn the fins off: {e}"),
                    }
                }
            })
            .map_err(|source| FinError::Thread {
                what: "signal",
                cause: source,
            })?;
        Ok(SignalFailsafe {
            stop,
            handle,
            thread: Some(thread),
        })
    }

    /// Whether SIGTERM or SIGINT has arrived: the main loop should exit.
    pub fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

impl Drop for SignalFailsafe {
    fn drop(&mut self) {
        self.handle.close();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::protocol::FinCommand;
    use crate::robot::clock::{Clock, SystemClock};
    use crate::robot::fins::test_support::{config, real, safe_since, steady_config};
    use crate::robot::fins::{FinDriver, FinLevels};

    #[test]
    fn watchdog_turns_the_fins_off_when_not_fed() {
        let (pins, shared) = real();
        let mut driver = FinDriver::new(&steady_config(), Arc::clone(&shared));
        let timeout = Duration::from_millis(200);
        let watchdog = Watchdog::start(Arc::clone(&shared), timeout).unwrap();
        let now = || SystemClock.now_s();
        driver.command(FinCommand::Forward, now());
        // Fed regularly: no trip.
        for _ in 0..10 {
            driver.tick(now()).unwrap();
            watchdog.feed();
            std::thread::sleep(Duration::from_millis(40));
        }
        assert_eq!(watchdog.trips(), 0);
        driver.tick(now()).unwrap();
        // Read before feeding: the watchdog's deadline runs from the feed, never earlier.
        let fed_at = now();
        watchdog.feed();
        assert!(pins.levels().tail);
        // The main loop stalls.
        std::thread::sleep(Duration::from_millis(600));
        assert_eq!(watchdog.trips(), 1);
        let safe_after = safe_since(&pins) - fed_at;
        assert!(
            (0.2..0.45).contains(&safe_after),
            "safe {safe_after} s after the last feed"
        );
        // Fed again, it re-arms and trips again on the next stall.
        watchdog.feed();
        driver.tick(now()).unwrap();
        std::thread::sleep(Duration::from_millis(600));
        assert_eq!(watchdog.trips(), 2);
        assert!(!pins.levels().any());
    }

    #[test]
    fn a_panic_with_a_guard_turns_the_fins_off() {
        let (pins, shared) = real();
        let worker = {
            let shared = Arc::clone(&shared);
            std::thread::spawn(move || {
                let _guard = FailsafeGuard::new(Arc::clone(&shared));
                let mut driver = FinDriver::new(&config(), shared);
                driver.command(FinCommand::Left, SystemClock.now_s());
                driver.tick(SystemClock.now_s()).unwrap();
                assert!(
                    driver
                        .fins()
                        .apply(FinLevels {
                            tail: true,
                            left: true,
                            right: false
                        })
                        .unwrap()
                        .left
                );
                panic!("injected fault in the main loop");
            })
        };
        let started = SystemClock.now_s();
        assert!(worker.join().is_err());
        // Nothing else runs these fins, so off at all means the guard did it; the bound is the
        // command's own duration, not tighter: the default panic hook (a backtrace, with
        // RUST_BACKTRACE=1 on a loaded machine) runs before unwinding drops the guard.
        let safe_after = safe_since(&pins) - started;
        assert!((0.0..config().command_duration_s).contains(&safe_after), "{safe_after}");
        assert!(shared.is_shut_down());
        // Latched: nothing turns them on again.
        assert_eq!(
            shared
                .apply(FinLevels {
                    tail: true,
                    left: true,
                    right: true
                })
                .unwrap(),
            FinLevels::OFF
        );
        assert!(!pins.levels().any());
    }

    #[test]
    fn the_panic_hook_turns_the_fins_off_without_a_guard() {
        let (pins, shared) = real();
        install_panic_failsafe(Arc::clone(&shared));
        let worker = {
            let shared = Arc::clone(&shared);
            std::thread::spawn(move || {
                shared
                    .apply(FinLevels {
                        tail: true,
                        left: false,
                        right: true,
                    })
                    .unwrap();
                // No guard on this thread: only the hook can help.
                std::panic::panic_any(SystemClock.now_s());
            })
        };
        let panicked_at = *worker.join().unwrap_err().downcast::<f64>().unwrap();
        let safe_after = safe_since(&pins) - panicked_at;
        assert!((0.0..0.2).contains(&safe_after), "{safe_after}");
        assert!(shared.is_shut_down());
    }

    #[test]
    fn sigterm_turns_the_fins_off() {
        let (pins, shared) = real();
        let failsafe = SignalFailsafe::install(Arc::clone(&shared)).unwrap();
        let mut driver = FinDriver::new(&steady_config(), Arc::clone(&shared));
        driver.command(FinCommand::Right, SystemClock.now_s());
        driver.tick(SystemClock.now_s()).unwrap();
        assert!(pins.levels().right);
        let raised_at = std::thread::spawn(|| {
            let t = SystemClock.now_s();
            signal_hook::low_level::raise(signal_hook::consts::SIGTERM).unwrap();
            t
        })
        .join()
        .unwrap();
        let waited = Instant::now();
        while !failsafe.stop_requested() && waited.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(failsafe.stop_requested());
        let safe_after = safe_since(&pins) - raised_at;
        assert!((0.0..0.5).contains(&safe_after), "{safe_after}");
        // The main loop's next tick cannot turn them on again.
        assert_eq!(driver.tick(SystemClock.now_s()).unwrap(), FinLevels::OFF);
    }
}
