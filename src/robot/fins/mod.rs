//! Fin actuation: commands → a state machine → pin levels, with fail-safes.
//!
//! Input: fin commands (forward, left, right) with the time they arrived, and clock ticks.
//! Output: the level of each fin's MOSFET pin, written through a [`FinOutput`]: GPIO on the
//! robot ([`GpioFins`], rppal, BCM pins from config; cargo feature `gpio`) or a recorder of
//! timed transitions ([`SimFins`]). Forward drives the tail; left / right drive the tail and
//! that pectoral fin; each active fin oscillates at its configured frequency and duty.
//!
//! This file holds what every part shares: [`FinLevels`], [`FinError`], the [`FinOutput`]
//! trait, [`SharedFins`] (the one output the driver and every fail-safe write to) and
//! [`FinDriver`] (state machine + output). One idea per file besides:
//! - `machine`: [`FinStateMachine`], which fins are on when (pure: no threads, no devices);
//! - `gpio`: [`GpioFins`] and [`fins_off`] through rppal (only with the `gpio` feature);
//! - `sim`: [`SimFins`], which records [`PinTransition`]s;
//! - `failsafe`: [`Watchdog`], [`FailsafeGuard`], [`install_panic_failsafe`], [`SignalFailsafe`].
//!
//! Fail-safe (every path ends with every fin off): a command expires after
//! `command_duration_s` and at the latest `timeout_s` after the last fresh command; the clock
//! going backwards cancels the command; a [`Watchdog`] thread drives the fins off when the main
//! loop stops feeding it; a [`FailsafeGuard`] and [`install_panic_failsafe`] turn them off on a
//! panic; [`SignalFailsafe`] on SIGTERM / SIGINT; and [`fins_off`] (`fishloc fins-off`, systemd
//! `ExecStopPost`) after a kill, when no destructor runs. Shutdown paths latch [`SharedFins`] off.

mod failsafe;
#[cfg(feature = "gpio")]
mod gpio;
mod machine;
mod sim;
#[cfg(test)]
mod test_support;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};
use std::time::{Duration, Instant};

use crate::config::FinsConfig;
use crate::core::protocol::{Fin, FinCommand};

pub use failsafe::{install_panic_failsafe, FailsafeGuard, SignalFailsafe, Watchdog};
#[cfg(feature = "gpio")]
pub use gpio::{fins_off, GpioFins};
pub use machine::FinStateMachine;
pub use sim::{PinTransition, SimFins, SIM_TRANSITIONS_KEPT};

/// Whether each fin is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct FinLevels {
    pub tail: bool,
    pub left: bool,
    pub right: bool,
}

impl FinLevels {
    pub const OFF: FinLevels = FinLevels {
        tail: false,
        left: false,
        right: false,
    };

    pub fn get(&self, fin: Fin) -> bool {
        match fin {
            Fin::Tail => self.tail,
            Fin::Left => self.left,
            Fin::Right => self.right,
        }
    }

    fn set(&mut self, fin: Fin, on: bool) {
        match fin {
            Fin::Tail => self.tail = on,
            Fin::Left => self.left = on,
            Fin::Right => self.right = on,
        }
    }

    pub fn any(&self) -> bool {
        self.tail || self.left || self.right
    }
}

#[derive(Debug, thiserror::Error)]
pub enum FinError {
    #[error(
        "permission denied opening {path} for GPIO: add the user running fishloc to the `gpio` group \
         (`sudo usermod -aG gpio <user>`, then log in again)"
    )]
    GpioPermission { path: String },
    #[error("cannot open GPIO: {reason}")]
    Gpio { reason: String },
    #[error("GPIO pin {pin} (BCM) for the {fin} fin: {reason}")]
    Pin { fin: Fin, pin: u8, reason: String },
    #[error("the fin output stayed locked by another thread for {waited_ms} ms")]
    Busy { waited_ms: u64 },
    #[error("cannot start the {what} thread: {cause}")]
    Thread { what: &'static str, cause: std::io::Error },
    #[error("cannot install the SIGTERM / SIGINT handler: {cause}")]
    Signal { cause: std::io::Error },
}

/// Where fin levels go.
pub trait FinOutput: Send {
    fn set(&mut self, fin: Fin, on: bool) -> Result<(), FinError>;
    fn all_off(&mut self) -> Result<(), FinError>;
}

/// A lock that survives a panicking holder: fail-safe paths must still reach the pins.
fn lock<T: ?Sized>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The fin output shared by the driver and the fail-safes (watchdog, signal and panic paths).
/// Once shut down it stays off: later writes drive every fin off instead.
pub struct SharedFins {
    output: Mutex<Box<dyn FinOutput>>,
    shut_down: AtomicBool,
}

impl SharedFins {
    pub fn new(output: impl FinOutput + 'static) -> Arc<SharedFins> {
        Arc::new(SharedFins {
            output: Mutex::new(Box::new(output)),
            shut_down: AtomicBool::new(false),
        })
    }

    /// Writes `levels` (all off once shut down) and returns what was written.
    pub fn apply(&self, levels: FinLevels) -> Result<FinLevels, FinError> {
        let mut output = lock(&self.output);
        // Checked under the lock: a shutdown that takes the lock after us turns off what we wrote.
        let levels = if self.is_shut_down() { FinLevels::OFF } else { levels };
        for fin in Fin::ALL {
            output.set(fin, levels.get(fin))?;
        }
        Ok(levels)
    }

    /// Drives every fin off; later writes may turn them on again (a watchdog trip).
    pub fn all_off(&self) -> Result<(), FinError> {
        lock(&self.output).all_off()
    }

    /// Latches the output off for good and drives every fin off.
    pub fn shut_down(&self) -> Result<(), FinError> {
        self.shut_down.store(true, Ordering::SeqCst);
        self.all_off()
    }

    /// [`SharedFins::shut_down`] for a panic hook: the panicking thread may hold the lock, so
    /// wait at most `max_wait` for it (the unwinding guard then finishes the job).
    pub fn shut_down_within(&self, max_wait: Duration) -> Result<(), FinError> {
        self.shut_down.store(true, Ordering::SeqCst);
        let started = Instant::now();
        loop {
            match self.output.try_lock() {
                Ok(mut output) => return output.all_off(),
                Err(TryLockError::Poisoned(poisoned)) => return poisoned.into_inner().all_off(),
                Err(TryLockError::WouldBlock) if started.elapsed() < max_wait => {
                    std::thread::sleep(Duration::from_millis(1))
                }
                Err(TryLockError::WouldBlock) => {
                    return Err(FinError::Busy {
                        waited_ms: started.elapsed().as_millis() as u64,
                    })
                }
            }
        }
    }

    pub fn is_shut_down(&self) -> bool {
        self.shut_down.load(Ordering::SeqCst)
    }
}

/// Owns the state machine and the shared output: fed commands, ticked with the time.
pub struct FinDriver {
    machine: FinStateMachine,
    fins: Arc<SharedFins>,
}

impl FinDriver {
    pub fn new(config: &FinsConfig, fins: Arc<SharedFins>) -> FinDriver {
        FinDriver {
            machine: FinStateMachine::new(config),
            fins,
        }
    }

    pub fn command(&mut self, command: FinCommand, now_s: f64) {
        self.machine.command(command, now_s);
    }

    /// A command running `run_s` instead of the configured duration (capped by the timeout).
    pub fn command_lasting(&mut self, command: FinCommand, now_s: f64, run_s: Option<f64>) {
        self.machine.command_lasting(command, now_s, run_s);
    }

    /// Ends any command at once (a `stop` burst); the next tick drives the fins off.
    pub fn cancel(&mut self) {
        self.machine.cancel();
    }

    /// Computes the levels at `now_s` and writes them; returns what reached the pins.
    pub fn tick(&mut self, now_s: f64) -> Result<FinLevels, FinError> {
        let levels = self.machine.levels(now_s);
        self.fins.apply(levels)
    }

    /// Cancels any command and drives every fin off.
    pub fn neutral(&mut self) -> Result<(), FinError> {
        self.machine.cancel();
        self.fins.all_off()
    }

    pub fn machine(&self) -> &FinStateMachine {
        &self.machine
    }

    pub fn fins(&self) -> &Arc<SharedFins> {
        &self.fins
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::clock::{Clock, SimClock};
    use test_support::{config, safe_since, steady_config, START};

    fn sim(clock: &Arc<SimClock>) -> (SimFins, Arc<SharedFins>) {
        let dyn_clock: Arc<dyn Clock> = clock.clone();
        let pins = SimFins::new(dyn_clock);
        let shared = SharedFins::new(pins.clone());
        (pins, shared)
    }

    /// Ticks `driver` every `step_s` from `from` to `to` (inclusive) on `clock`.
    fn tick_through(driver: &mut FinDriver, clock: &SimClock, from: f64, to: f64, step_s: f64) {
        let ticks = ((to - from) / step_s).round() as usize;
        for i in 0..=ticks {
            clock.sleep_until_s(from + i as f64 * step_s);
            driver.tick(clock.now_s()).unwrap();
        }
    }

    #[test]
    fn simulated_pins_follow_the_oscillation_and_expire() {
        let clock = Arc::new(SimClock::new(START, 0.0).unwrap());
        let (pins, shared) = sim(&clock);
        let mut driver = FinDriver::new(&config(), shared);
        driver.command(FinCommand::Left, START);
        tick_through(&mut driver, &clock, START, START + 8.0, 0.005);
        let transitions = pins.transitions();
        let edges = |fin: Fin| -> Vec<(f64, bool)> {
            transitions
                .iter()
                .filter(|t| t.fin == fin)
                .map(|t| (t.time_s - START, t.on))
                .collect()
        };
        // Tail at 2 Hz, duty 0.5: on at 0, off at 0.25, on at 0.5 ... off at the 5 s expiry.
        let tail = edges(Fin::Tail);
        assert_eq!(tail.len(), 20, "{tail:?}");
        for (i, &(t, on)) in tail.iter().enumerate() {
            assert!((t - i as f64 * 0.25).abs() < 0.0051, "tail edge {i} at {t}");
            assert_eq!(on, i % 2 == 0);
        }
        let left = edges(Fin::Left);
        assert_eq!(left.len(), 10, "{left:?}");
        assert!((left[9].0 - 4.5).abs() < 0.0051);
        assert!(edges(Fin::Right).is_empty());
        // The last edges: tail on at 4.5, off at 4.75; left on at 4.0, off at 4.5; then quiet.
        assert!((safe_since(&pins) - START - 4.75).abs() <= 0.0051);
    }

    #[test]
    fn timeout_without_a_fresh_command_goes_neutral() {
        let mut c = steady_config();
        c.command_duration_s = 30.0;
        c.timeout_s = 2.0;
        let clock = Arc::new(SimClock::new(START, 0.0).unwrap());
        let (pins, shared) = sim(&clock);
        let mut driver = FinDriver::new(&c, shared);
        driver.command(FinCommand::Forward, START);
        tick_through(&mut driver, &clock, START, START + 10.0, 0.05);
        let safe_after = safe_since(&pins) - START;
        assert!(
            (2.0 - 1e-6..=2.05 + 1e-6).contains(&safe_after),
            "neutral after {safe_after} s"
        );
        assert_eq!(driver.machine().active_command(), None);
    }

    #[test]
    fn a_repeated_command_extends_without_restarting_the_phase() {
        let clock = Arc::new(SimClock::new(START, 0.0).unwrap());
        let (pins, shared) = sim(&clock);
        let mut driver = FinDriver::new(&config(), shared);
        driver.command(FinCommand::Forward, START);
        tick_through(&mut driver, &clock, START, START + 4.1, 0.01);
        driver.command(FinCommand::Forward, clock.now_s());
        tick_through(&mut driver, &clock, START + 4.11, START + 12.0, 0.01);
        let tail_edges: Vec<f64> = pins.transitions().iter().map(|t| t.time_s - START).collect();
        // Edges stay on the 0.25 s grid through the refresh; the run ends 5 s after it, at 9.1 s,
        // in an on phase (9.0 to 9.25).
        let (last, grid) = tail_edges.split_last().unwrap();
        for t in grid {
            let off_grid = (t / 0.25 - (t / 0.25).round()).abs() * 0.25;
            assert!(off_grid < 0.0101, "edge at {t}");
        }
        assert_eq!(grid.len(), 37, "{tail_edges:?}");
        assert!((last - 9.1).abs() < 0.0101, "{last}");
        assert!(!pins.levels().any());
    }

    #[test]
    fn the_clock_going_backwards_goes_neutral() {
        let clock = Arc::new(SimClock::new(START, 0.0).unwrap());
        let (pins, shared) = sim(&clock);
        let mut driver = FinDriver::new(&config(), shared);
        driver.command(FinCommand::Right, START);
        assert!(driver.tick(START + 0.1).unwrap().any());
        clock.step_s(-100.0);
        let levels = driver.tick(clock.now_s()).unwrap();
        assert_eq!(levels, FinLevels::OFF);
        assert!(!pins.levels().any());
        assert_eq!(driver.tick(clock.now_s() + 0.1).unwrap(), FinLevels::OFF);
    }
}
