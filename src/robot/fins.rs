//! Fin actuation: commands → a state machine → pin levels, with fail-safes.
//!
//! Input: fin commands (forward, left, right) with the time they arrived, and clock ticks.
//! Output: the level of each fin's MOSFET pin, written through a [`FinOutput`]: GPIO on the
//! robot ([`GpioFins`], rppal, BCM pins from config) or a recorder of timed transitions
//! ([`SimFins`]). Forward drives the tail; left / right drive the tail and that pectoral fin;
//! each active fin oscillates at its configured frequency and duty.
//!
//! Fail-safe (every path ends with every fin off): a command expires after
//! `command_duration_s` and at the latest `timeout_s` after the last fresh command; the clock
//! going backwards cancels the command; a [`Watchdog`] thread drives the fins off when the main
//! loop stops feeding it; a [`FailsafeGuard`] and [`install_panic_failsafe`] turn them off on a
//! panic; [`SignalFailsafe`] on SIGTERM / SIGINT; and [`fins_off`] (`fishloc fins-off`, systemd
//! `ExecStopPost`) after a kill, when no destructor runs. Shutdown paths latch [`SharedFins`] off.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, TryLockError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::config::{Config, FinPatternConfig, FinsConfig};
use crate::core::protocol::{Fin, FinCommand};
use crate::robot::clock::Clock;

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
    #[error("cannot start the {what} thread: {source}")]
    Thread { what: &'static str, source: std::io::Error },
    #[error("cannot install the SIGTERM / SIGINT handler: {source}")]
    Signal { source: std::io::Error },
}

/// Where fin levels go.
pub trait FinOutput: Send {
    fn set(&mut self, fin: Fin, on: bool) -> Result<(), FinError>;
    fn all_off(&mut self) -> Result<(), FinError>;
}

/// The robot's fins on Raspberry Pi GPIO through rppal.
pub struct GpioFins {
    tail: rppal::gpio::OutputPin,
    left: rppal::gpio::OutputPin,
    right: rppal::gpio::OutputPin,
    active_high: bool,
}

impl GpioFins {
    /// Opens the GPIO and claims the three BCM pins as outputs, driven off from the start. The
    /// pins stay outputs, off, when this is dropped (a released pin would leave the MOSFET gate
    /// floating).
    pub fn open(config: &FinsConfig) -> Result<GpioFins, FinError> {
        let gpio = rppal::gpio::Gpio::new().map_err(gpio_error)?;
        let claim = |fin: Fin, pin: u8| -> Result<rppal::gpio::OutputPin, FinError> {
            let raw = gpio.get(pin).map_err(|e| match gpio_error(e) {
                FinError::Gpio { reason } => FinError::Pin { fin, pin, reason },
                other => other,
            })?;
            let mut output = if config.active_high {
                raw.into_output_low()
            } else {
                raw.into_output_high()
            };
            output.set_reset_on_drop(false);
            Ok(output)
        };
        Ok(GpioFins {
            tail: claim(Fin::Tail, config.tail_pin)?,
            left: claim(Fin::Left, config.left_pin)?,
            right: claim(Fin::Right, config.right_pin)?,
            active_high: config.active_high,
        })
    }
}

fn gpio_error(e: rppal::gpio::Error) -> FinError {
    match e {
        rppal::gpio::Error::PermissionDenied(path) => FinError::GpioPermission { path },
        other => FinError::Gpio {
            reason: other.to_string(),
        },
    }
}

impl FinOutput for GpioFins {
    fn set(&mut self, fin: Fin, on: bool) -> Result<(), FinError> {
        let pin = match fin {
            Fin::Tail => &mut self.tail,
            Fin::Left => &mut self.left,
            Fin::Right => &mut self.right,
        };
        if on == self.active_high {
            pin.set_high();
        } else {
            pin.set_low();
        }
        Ok(())
    }

    fn all_off(&mut self) -> Result<(), FinError> {
        Fin::ALL.into_iter().try_for_each(|fin| self.set(fin, false))
    }
}

/// Drives every fin pin off on the GPIO: `fishloc fins-off`, run by systemd's `ExecStopPost`
/// because no destructor runs when the daemon is killed.
pub fn fins_off(config: &Config) -> Result<(), FinError> {
    let mut fins = GpioFins::open(&config.fins)?;
    fins.all_off()
}

/// A pin change recorded by [`SimFins`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinTransition {
    /// The clock's reading when the pin changed (s).
    pub time_s: f64,
    pub fin: Fin,
    pub on: bool,
}

/// Pin changes [`SimFins`] keeps: a long simulated run must not grow without bound.
pub const SIM_TRANSITIONS_KEPT: usize = 16_384;

#[derive(Debug, Default)]
struct SimRecord {
    levels: FinLevels,
    transitions: std::collections::VecDeque<PinTransition>,
}

/// Simulated fins: records the latest [`SIM_TRANSITIONS_KEPT`] pin changes with the time from a
/// [`Clock`]. Clones share the record, so a test or the simulator keeps one while the daemon
/// owns another.
#[derive(Clone)]
pub struct SimFins {
    clock: Arc<dyn Clock>,
    record: Arc<Mutex<SimRecord>>,
}

impl SimFins {
    pub fn new(clock: Arc<dyn Clock>) -> SimFins {
        SimFins {
            clock,
            record: Arc::default(),
        }
    }

    pub fn levels(&self) -> FinLevels {
        lock(&self.record).levels
    }

    /// The recorded pin changes, oldest first.
    pub fn transitions(&self) -> Vec<PinTransition> {
        lock(&self.record).transitions.iter().copied().collect()
    }
}

impl FinOutput for SimFins {
    fn set(&mut self, fin: Fin, on: bool) -> Result<(), FinError> {
        let mut record = lock(&self.record);
        if record.levels.get(fin) != on {
            record.levels.set(fin, on);
            let time_s = self.clock.now_s();
            if record.transitions.len() == SIM_TRANSITIONS_KEPT {
                record.transitions.pop_front();
            }
            record.transitions.push_back(PinTransition { time_s, fin, on });
        }
        Ok(())
    }

    fn all_off(&mut self) -> Result<(), FinError> {
        Fin::ALL.into_iter().try_for_each(|fin| self.set(fin, false))
    }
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

/// The timing of fin actuation, from `[fins]`.
#[derive(Debug, Clone, Copy)]
struct Timing {
    /// How long a command runs after its latest fresh arrival: command_duration_s capped by timeout_s.
    run_s: f64,
    tail: FinPatternConfig,
    left: FinPatternConfig,
    right: FinPatternConfig,
}

impl Timing {
    fn pattern(&self, fin: Fin) -> FinPatternConfig {
        match fin {
            Fin::Tail => self.tail,
            Fin::Left => self.left,
            Fin::Right => self.right,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Active {
    command: FinCommand,
    /// Start of the oscillation phase: the first of a run of identical commands.
    started_s: f64,
    /// The latest fresh arrival of the command.
    refreshed_s: f64,
}

/// The fin state machine: which fins are on at a given time.
#[derive(Debug, Clone)]
pub struct FinStateMachine {
    timing: Timing,
    active: Option<Active>,
    last_tick_s: Option<f64>,
}

impl FinStateMachine {
    pub fn new(config: &FinsConfig) -> FinStateMachine {
        FinStateMachine {
            timing: Timing {
                run_s: config.command_duration_s.min(config.timeout_s),
                tail: config.tail,
                left: config.left,
                right: config.right,
            },
            active: None,
            last_tick_s: None,
        }
    }

    /// A fresh command at `now_s`. Repeating the running command extends it without restarting
    /// the oscillation; another command replaces it.
    pub fn command(&mut self, command: FinCommand, now_s: f64) {
        self.active = match self.active {
            Some(active) if active.command == command && self.ends_s(&active) > now_s && now_s >= active.started_s => {
                Some(Active {
                    refreshed_s: now_s,
                    ..active
                })
            }
            _ => Some(Active {
                command,
                started_s: now_s,
                refreshed_s: now_s,
            }),
        };
        self.last_tick_s = Some(now_s);
    }

    /// Ends any command: neutral.
    pub fn cancel(&mut self) {
        self.active = None;
    }

    /// The command in force at the last tick.
    pub fn active_command(&self) -> Option<FinCommand> {
        self.active.map(|a| a.command)
    }

    /// The fin levels at `now_s`. An expired command is dropped; so is any command when the
    /// clock has gone backwards (its remaining time is unknowable: fail safe).
    pub fn levels(&mut self, now_s: f64) -> FinLevels {
        if self.last_tick_s.is_some_and(|last| now_s < last) || !now_s.is_finite() {
            if self.active.is_some() {
                log::warn!("clock went backwards while a fin command ran: fins neutral");
            }
            self.active = None;
        }
        self.last_tick_s = Some(now_s);
        let Some(active) = self.active else {
            return FinLevels::OFF;
        };
        if now_s >= self.ends_s(&active) {
            self.active = None;
            return FinLevels::OFF;
        }
        let mut levels = FinLevels::OFF;
        for fin in Fin::ALL {
            if active.command.drives(fin) {
                levels.set(fin, oscillation_on(self.timing.pattern(fin), now_s - active.started_s));
            }
        }
        levels
    }

    /// The next time after `now_s` at which the levels change, for a driver that sleeps
    /// between ticks; `None` while neutral.
    pub fn next_change_s(&self, now_s: f64) -> Option<f64> {
        let active = self.active?;
        let ends = self.ends_s(&active);
        if now_s >= ends {
            return Some(now_s);
        }
        let edges = Fin::ALL
            .into_iter()
            .filter(|&fin| active.command.drives(fin))
            .filter_map(|fin| next_edge_s(self.timing.pattern(fin), active.started_s, now_s));
        Some(edges.fold(ends, f64::min))
    }

    fn ends_s(&self, active: &Active) -> f64 {
        active.refreshed_s + self.timing.run_s
    }
}

/// Whether a fin with `pattern` is on `elapsed_s` after its command started: on for the first
/// `duty` of every period.
fn oscillation_on(pattern: FinPatternConfig, elapsed_s: f64) -> bool {
    pattern.duty >= 1.0 || (elapsed_s * pattern.frequency_hz).fract() < pattern.duty
}

/// The first on/off edge of `pattern` strictly after `now_s`; `None` for a fin always on.
fn next_edge_s(pattern: FinPatternConfig, started_s: f64, now_s: f64) -> Option<f64> {
    if pattern.duty >= 1.0 {
        return None;
    }
    let f = pattern.frequency_hz;
    let cycle = ((now_s - started_s) * f).floor();
    [cycle + pattern.duty, cycle + 1.0, cycle + 1.0 + pattern.duty]
        .into_iter()
        .map(|phase| started_s + phase / f)
        .find(|&t| t > now_s)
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
                source,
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
        let mut signals =
            signal_hook::iterator::Signals::new([SIGTERM, SIGINT]).map_err(|source| FinError::Signal { source })?;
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
            .map_err(|source| FinError::Thread { what: "signal", source })?;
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
    use crate::robot::clock::{SimClock, SystemClock};

    const START: f64 = 1_797_000_000.0;

    fn config() -> FinsConfig {
        Config::default().fins
    }

    /// Fins that stay on while commanded (duty 1), so the moment they go safe is a transition.
    fn steady_config() -> FinsConfig {
        let mut c = config();
        for pattern in [&mut c.tail, &mut c.left, &mut c.right] {
            pattern.duty = 1.0;
        }
        c
    }

    fn sim(clock: &Arc<SimClock>) -> (SimFins, Arc<SharedFins>) {
        let dyn_clock: Arc<dyn Clock> = clock.clone();
        let pins = SimFins::new(dyn_clock);
        let shared = SharedFins::new(pins.clone());
        (pins, shared)
    }

    fn real() -> (SimFins, Arc<SharedFins>) {
        let pins = SimFins::new(Arc::new(SystemClock));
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

    /// The time since which every fin has been off (its last transition), asserting they are.
    fn safe_since(pins: &SimFins) -> f64 {
        assert!(!pins.levels().any(), "fins still on: {:?}", pins.levels());
        pins.transitions().last().expect("the fins were never on").time_s
    }

    #[test]
    fn commands_drive_the_right_fins() {
        let mut m = FinStateMachine::new(&config());
        m.command(FinCommand::Forward, START);
        assert_eq!(
            m.levels(START),
            FinLevels {
                tail: true,
                left: false,
                right: false
            }
        );
        m.command(FinCommand::Left, START + 1.0);
        assert_eq!(
            m.levels(START + 1.0),
            FinLevels {
                tail: true,
                left: true,
                right: false
            }
        );
        m.command(FinCommand::Right, START + 2.0);
        assert_eq!(
            m.levels(START + 2.0),
            FinLevels {
                tail: true,
                left: false,
                right: true
            }
        );
        // Half-way through the tail's 2 Hz cycle it is off; the right fin (1 Hz) is still on.
        assert_eq!(
            m.levels(START + 2.3),
            FinLevels {
                tail: false,
                left: false,
                right: true
            }
        );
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
    fn next_change_matches_dense_sampling() {
        let mut c = config();
        // Frequencies whose edges never coincide within the 5 s command.
        c.tail = FinPatternConfig {
            frequency_hz: 3.0,
            duty: 0.3,
        };
        c.right = FinPatternConfig {
            frequency_hz: 1.3,
            duty: 0.8,
        };
        let mut dense = FinStateMachine::new(&c);
        let mut sparse = dense.clone();
        dense.command(FinCommand::Right, START);
        sparse.command(FinCommand::Right, START);
        let mut sampled = Vec::new();
        let mut previous = dense.levels(START);
        for i in 1..6000 {
            let t = START + i as f64 * 1e-3;
            let now = dense.levels(t);
            if now != previous {
                sampled.push(t);
            }
            previous = now;
        }
        let mut predicted = Vec::new();
        let mut t = START;
        sparse.levels(t);
        while let Some(next) = sparse.next_change_s(t) {
            assert!(next > t, "next change {next} not after {t}");
            predicted.push(next);
            t = next;
            sparse.levels(t);
        }
        assert!(!sampled.is_empty());
        assert_eq!(sampled.len(), predicted.len(), "{sampled:?} vs {predicted:?}");
        for (s, p) in sampled.iter().zip(&predicted) {
            assert!(s - p >= -1e-9 && s - p < 1.001e-3, "sampled {s} predicted {p}");
        }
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
        let safe_after = safe_since(&pins) - started;
        assert!((0.0..0.5).contains(&safe_after), "{safe_after}");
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

    #[test]
    fn gpio_permission_error_says_to_join_the_gpio_group() {
        let e = gpio_error(rppal::gpio::Error::PermissionDenied("/dev/gpiomem".into())).to_string();
        assert!(e.contains("/dev/gpiomem") && e.contains("`gpio` group"), "{e}");
        let e = gpio_error(rppal::gpio::Error::UnknownModel).to_string();
        assert!(e.starts_with("cannot open GPIO"), "{e}");
    }

    #[test]
    fn fins_off_without_gpio_hardware_is_an_error_not_a_panic() {
        if std::path::Path::new("/dev/gpiomem").exists() || std::path::Path::new("/dev/gpiochip0").exists() {
            eprintln!("skipping: this machine has GPIO; fins_off would drive real pins");
            return;
        }
        let e = fins_off(&Config::default()).unwrap_err().to_string();
        assert!(e.contains("GPIO"), "{e}");
    }
}
