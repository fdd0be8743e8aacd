//! The receiver's wall clock, behind a trait so the daemon runs on the real clock on the robot
//! and on a simulated, accelerated one in tests, simulation and bench replay.
//!
//! Input: nothing but time itself (and, for [`SimClock`], a clock model: drift, offset, steps).
//! Output: the receiver's wall-clock reading in seconds since the Unix epoch (UTC), and sleeps
//! until a given reading. Sleeping never busy-polls: it sleeps in bounded chunks and re-reads the
//! clock, so a clock step (NTP, a manual set) is noticed within one chunk: a step forward past
//! the target ends the sleep, and so does a step back (the sleeper re-plans rather than
//! oversleeping by the step). A clock also has a monotonic reading that is never stepped, so
//! a consumer can tell a step from time passing.

use std::sync::{Arc, Condvar, Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Longest single sleep before the clock is read again (real seconds).
const SLEEP_CHUNK_S: f64 = 1.0;

/// A wall clock the daemon can read and sleep on.
pub trait Clock: Send + Sync {
    /// The receiver's wall clock: seconds since the Unix epoch (UTC).
    fn now_s(&self) -> f64;
    /// Returns once [`Clock::now_s`] has reached `t` (at once if it already has), or early when
    /// the clock is stepped back; callers re-read [`Clock::now_s`].
    fn sleep_until_s(&self, t: f64);
    /// A reading that is never stepped (s, arbitrary origin): `CLOCK_MONOTONIC` on Linux. It
    /// runs at the wall clock's rate (the kernel slews both alike), so `now_s() - monotonic_s()`
    /// changes only when the wall clock is stepped.
    fn monotonic_s(&self) -> f64;
    /// Real seconds that pass while this clock advances one: 1 for the system clock, `1 / speed`
    /// for a simulated clock paced at `speed`, 0 for an instant one (it moves only when waited
    /// on). Real-time timeouts (the fins' watchdog) scale by it, so a slow replay does not trip them.
    fn real_s_per_clock_s(&self) -> f64 {
        1.0
    }
}

impl<C: Clock + ?Sized> Clock for Arc<C> {
    fn now_s(&self) -> f64 {
        (**self).now_s()
    }
    fn sleep_until_s(&self, t: f64) {
        (**self).sleep_until_s(t)
    }
    fn monotonic_s(&self) -> f64 {
        (**self).monotonic_s()
    }
    fn real_s_per_clock_s(&self) -> f64 {
        (**self).real_s_per_clock_s()
    }
}

/// The operating system's wall clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now_s(&self) -> f64 {
        match SystemTime::now().duration_since(UNIX_EPOCH) {
            Ok(d) => d.as_secs_f64(),
            Err(before) => -before.duration().as_secs_f64(),
        }
    }

    fn sleep_until_s(&self, t: f64) {
        let mut previous = self.now_s();
        loop {
            let now = self.now_s();
            // The wall clock only goes back when it is stepped: wake the caller to re-plan.
            if now < previous {
                return;
            }
            previous = now;
            let remaining = t - now;
            if remaining.is_nan() || remaining <= 0.0 {
                return;
            }
            std::thread::sleep(Duration::from_secs_f64(remaining.min(SLEEP_CHUNK_S)));
        }
    }

    fn monotonic_s(&self) -> f64 {
        // Rust's Instant is CLOCK_MONOTONIC on Linux.
        static ORIGIN: OnceLock<Instant> = OnceLock::new();
        ORIGIN.get_or_init(Instant::now).elapsed().as_secs_f64()
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClockError {
    #[error("simulation speed {0} must be a positive number (or 0 / infinity for instant)")]
    InvalidSpeed(f64),
    #[error("simulated start time {0} s must be finite")]
    InvalidStart(f64),
}

/// How simulated time relates to real time.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pace {
    /// Time moves only when someone sleeps, jumping to the wake-up time: a single-threaded
    /// simulation runs as fast as it computes.
    Instant,
    /// Simulated time flows `speed` times faster than real time, for every thread alike.
    Scaled { speed: f64 },
}

#[derive(Debug)]
struct SimState {
    /// True time at `anchor` (Instant pace: the current true time).
    true_at_anchor_s: f64,
    anchor: Instant,
    /// The receiver's clock model: local = true + (true - drift_origin) * drift_ppm * 1e-6 + offset.
    drift_ppm: f64,
    drift_origin_s: f64,
    offset_s: f64,
    /// The sum of the steps applied so far (part of `offset_s`).
    stepped_s: f64,
    /// Clock steps still to come, (true time, delta), sorted by time.
    pending_steps: Vec<(f64, f64)>,
}

impl SimState {
    fn true_now(&self, pace: Pace) -> f64 {
        match pace {
            Pace::Instant => self.true_at_anchor_s,
            Pace::Scaled { speed } => self.true_at_anchor_s + speed * self.anchor.elapsed().as_secs_f64(),
        }
    }

    fn local_at(&self, true_s: f64) -> f64 {
        true_s + (true_s - self.drift_origin_s) * self.drift_ppm * 1e-6 + self.offset_s
    }

    /// The true time at which the local clock (as now modelled) reads `local_s`.
    fn true_at(&self, local_s: f64) -> f64 {
        self.drift_origin_s + (local_s - self.offset_s - self.drift_origin_s) / (1.0 + self.drift_ppm * 1e-6)
    }

    /// Applies every scheduled step due by `true_s`.
    fn apply_steps_due(&mut self, true_s: f64) {
        while let Some(&(at, delta)) = self.pending_steps.first() {
            if at > true_s {
                break;
            }
            self.step(delta);
            self.pending_steps.remove(0);
        }
    }

    fn step(&mut self, delta_s: f64) {
        self.offset_s += delta_s;
        self.stepped_s += delta_s;
    }

    fn set_true(&mut self, true_s: f64) {
        self.true_at_anchor_s = true_s;
        self.anchor = Instant::now();
    }
}

/// A simulated receiver clock over a simulated true time. Share it through an `Arc`; every
/// method takes `&self` and may be called from several threads (e.g. a watchdog thread).
///
/// The receiver reads `local = true + (true - start) * drift_ppm * 1e-6 + offset`: it was set
/// (by NTP) at the start and drifts from there. [`SimClock::step_s`] steps the local clock.
///
/// Without drift or offset it is also the bench replay's clock (`fishloc run` with
/// `audio.backend = "wav"`): time jumps to each wake-up, so recordings replay one per period
/// as fast as they are located.
#[derive(Debug)]
pub struct SimClock {
    pace: Pace,
    state: Mutex<SimState>,
    /// Wakes paced sleepers when a step changes what they wait for.
    stepped: Condvar,
}

impl SimClock {
    /// A clock whose true time starts at `start_true_s` (seconds since the epoch) with the
    /// receiver exactly on time. `speed` is simulated seconds per real second; 0 or infinity
    /// means instant (time jumps to each sleeper's wake-up time).
    pub fn new(start_true_s: f64, speed: f64) -> Result<SimClock, ClockError> {
        if !start_true_s.is_finite() {
            return Err(ClockError::InvalidStart(start_true_s));
        }
        let pace = if speed == 0.0 || speed == f64::INFINITY {
            Pace::Instant
        } else if speed.is_finite() && speed > 0.0 {
            Pace::Scaled { speed }
        } else {
            return Err(ClockError::InvalidSpeed(speed));
        };
        Ok(SimClock {
            pace,
            state: Mutex::new(SimState {
                true_at_anchor_s: start_true_s,
                anchor: Instant::now(),
                drift_ppm: 0.0,
                drift_origin_s: start_true_s,
                offset_s: 0.0,
                stepped_s: 0.0,
                pending_steps: Vec::new(),
            }),
            stepped: Condvar::new(),
        })
    }

    /// Sets the receiver clock's drift rate (ppm, positive = the receiver runs fast).
    pub fn with_drift_ppm(self, drift_ppm: f64) -> SimClock {
        self.lock().drift_ppm = drift_ppm;
        self
    }

    /// Sets the receiver clock's offset from true time at the start (s, positive = ahead).
    pub fn with_offset_s(self, offset_s: f64) -> SimClock {
        self.lock().offset_s = offset_s;
        self
    }

    /// The receiver clock's drift rate (ppm, positive = the receiver runs fast).
    pub fn drift_ppm(&self) -> f64 {
        self.lock().drift_ppm
    }

    /// The simulated true time (the transmitter's clock, for the simulator).
    pub fn true_s(&self) -> f64 {
        let mut state = self.lock();
        let now = state.true_now(self.pace);
        state.apply_steps_due(now);
        now
    }

    /// What the receiver clock reads at true time `true_s` under the current model.
    pub fn local_at_true_s(&self, true_s: f64) -> f64 {
        self.lock().local_at(true_s)
    }

    /// The receiver clock's current error: local minus true (s).
    pub fn error_s(&self) -> f64 {
        let mut state = self.lock();
        let now = state.true_now(self.pace);
        state.apply_steps_due(now);
        state.local_at(now) - now
    }

    /// Steps the receiver clock by `delta_s` now (a manual set or an NTP step).
    pub fn step_s(&self, delta_s: f64) {
        self.lock().step(delta_s);
        self.stepped.notify_all();
    }

    /// Schedules a step of the receiver clock by `delta_s` when true time reaches `at_true_s`,
    /// so a step can land in the middle of someone's sleep.
    pub fn step_at_true_s(&self, at_true_s: f64, delta_s: f64) {
        let mut state = self.lock();
        let index = state.pending_steps.partition_point(|&(at, _)| at <= at_true_s);
        state.pending_steps.insert(index, (at_true_s, delta_s));
        drop(state);
        self.stepped.notify_all();
    }

    /// Returns once true time has reached `true_s` (the simulator's own time base; scheduled
    /// steps on the way are applied).
    pub fn sleep_until_true_s(&self, true_s: f64) {
        self.sleep_until(false, |_| true_s);
    }

    fn lock(&self) -> MutexGuard<'_, SimState> {
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Sleeps until true time reaches `target(state)`, re-evaluated after every step; with
    /// `wake_on_step_back`, a step back of the receiver clock ends the sleep.
    fn sleep_until(&self, wake_on_step_back: bool, target: impl Fn(&SimState) -> f64) {
        let mut state = self.lock();
        let offset_at_start = state.offset_s;
        loop {
            let now = state.true_now(self.pace);
            state.apply_steps_due(now);
            if wake_on_step_back && state.offset_s < offset_at_start {
                return;
            }
            let wake = target(&state);
            if wake.is_nan() || wake <= now {
                return;
            }
            let next_step = state.pending_steps.first().map(|&(at, _)| at);
            match self.pace {
                Pace::Instant => match next_step {
                    Some(at) if at <= wake => {
                        state.set_true(at);
                        state.apply_steps_due(at);
                    }
                    _ => {
                        state.set_true(wake);
                        return;
                    }
                },
                Pace::Scaled { speed } => {
                    let until = next_step.map_or(wake, |at| at.min(wake));
                    let real_s = ((until - now) / speed).min(SLEEP_CHUNK_S);
                    state = self
                        .stepped
                        .wait_timeout(state, Duration::from_secs_f64(real_s.max(0.0)))
                        .unwrap_or_else(|poisoned| poisoned.into_inner())
                        .0;
                }
            }
        }
    }
}

impl Clock for SimClock {
    fn now_s(&self) -> f64 {
        let mut state = self.lock();
        let now = state.true_now(self.pace);
        state.apply_steps_due(now);
        state.local_at(now)
    }

    fn sleep_until_s(&self, t: f64) {
        // Rounding in true_at can leave the local reading a hair short of `t`; nudge true time
        // up so a woken sleeper really sees `t` and never loops on a 1e-7 s shortfall.
        self.sleep_until(true, |state| {
            let mut wake = state.true_at(t);
            while state.local_at(wake) < t {
                wake += wake.abs().max(1.0) * f64::EPSILON;
            }
            wake
        });
    }

    /// The receiver's clock without its steps: what it would read had it never been set.
    fn monotonic_s(&self) -> f64 {
        let mut state = self.lock();
        let now = state.true_now(self.pace);
        state.apply_steps_due(now);
        state.local_at(now) - state.stepped_s
    }

    fn real_s_per_clock_s(&self) -> f64 {
        match self.pace {
            Pace::Instant => 0.0,
            Pace::Scaled { speed } => 1.0 / speed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn real_time_per_clock_second_follows_the_pace() {
        assert_eq!(SystemClock.real_s_per_clock_s(), 1.0);
        assert_eq!(SimClock::new(START, 0.25).unwrap().real_s_per_clock_s(), 4.0);
        assert_eq!(SimClock::new(START, 10.0).unwrap().real_s_per_clock_s(), 0.1);
        assert_eq!(SimClock::new(START, 0.0).unwrap().real_s_per_clock_s(), 0.0);
        let shared: Arc<dyn Clock> = Arc::new(SimClock::new(START, 0.5).unwrap());
        assert_eq!(shared.real_s_per_clock_s(), 2.0);
    }

    const START: f64 = 1_797_000_000.0; // 2026-12-11

    #[test]
    fn system_clock_reads_the_epoch_and_sleeps_to_the_target() {
        let clock = SystemClock;
        let now = clock.now_s();
        assert!(now > 1.7e9 && now < 4.0e9, "{now}");
        let target = now + 0.05;
        clock.sleep_until_s(target);
        let woke = clock.now_s();
        assert!(woke >= target && woke < target + 0.5, "woke at {woke}, target {target}");
        // A target in the past returns at once.
        let t0 = Instant::now();
        clock.sleep_until_s(now - 100.0);
        assert!(t0.elapsed() < Duration::from_millis(50));
    }

    #[test]
    fn instant_sim_sleep_jumps_to_the_target_exactly() {
        let clock = SimClock::new(START, 0.0)
            .unwrap()
            .with_drift_ppm(50.0)
            .with_offset_s(0.25);
        assert!((clock.now_s() - (START + 0.25)).abs() < 1e-6);
        let t0 = Instant::now();
        for k in 1..=1000 {
            let target = START + 0.25 + k as f64 * 10.0 + 0.123;
            clock.sleep_until_s(target);
            assert!(clock.now_s() >= target);
            assert!(clock.now_s() - target < 1e-6);
        }
        assert!(t0.elapsed() < Duration::from_secs(2), "instant clock must not wait");
        // After 10 000 s at 50 ppm the receiver is 0.5 s ahead of true time, plus its offset.
        let true_elapsed = clock.true_s() - START;
        assert!((clock.error_s() - (0.25 + true_elapsed * 50e-6)).abs() < 1e-6);
        assert!(
            (true_elapsed - 10_000.123 / (1.0 + 50e-6)).abs() < 1e-5,
            "{true_elapsed}"
        );
    }

    #[test]
    fn a_step_moves_local_time_but_not_true_time() {
        let clock = SimClock::new(START, 0.0).unwrap();
        clock.step_s(-100.0);
        assert!((clock.now_s() - (START - 100.0)).abs() < 1e-6);
        assert!((clock.true_s() - START).abs() < 1e-9);
    }

    #[test]
    fn a_scheduled_step_forward_wakes_a_sleeper_early() {
        let clock = SimClock::new(START, 0.0).unwrap();
        clock.step_at_true_s(START + 3.0, 100.0);
        clock.sleep_until_s(START + 50.0);
        // The clock jumped from START + 3 to START + 103 > target: woken at true START + 3.
        assert!((clock.true_s() - (START + 3.0)).abs() < 1e-6);
        assert!((clock.now_s() - (START + 103.0)).abs() < 1e-6);
    }

    #[test]
    fn a_scheduled_step_back_wakes_a_sleeper_to_re_plan() {
        let clock = SimClock::new(START, 0.0).unwrap();
        clock.step_at_true_s(START + 3.0, -100.0);
        clock.sleep_until_s(START + 5.0);
        assert!((clock.true_s() - (START + 3.0)).abs() < 1e-6);
        assert!((clock.now_s() - (START - 97.0)).abs() < 1e-6);
        // Sleeping again reaches the target on the stepped clock.
        clock.sleep_until_s(START + 5.0);
        assert!((clock.true_s() - (START + 105.0)).abs() < 1e-6);
    }

    #[test]
    fn steps_move_the_wall_clock_and_not_the_monotonic_one() {
        let clock = SimClock::new(START, 0.0).unwrap().with_drift_ppm(500.0);
        let gap = clock.now_s() - clock.monotonic_s();
        clock.step_at_true_s(START + 5.0, 1e5);
        clock.step_s(-100.0);
        clock.sleep_until_true_s(START + 10.0);
        assert!((clock.now_s() - clock.monotonic_s() - gap - (1e5 - 100.0)).abs() < 1e-6);
        // It runs at the receiver's (drifting) rate.
        let before = clock.monotonic_s();
        clock.sleep_until_true_s(START + 1010.0);
        assert!((clock.monotonic_s() - before - 1000.0 * (1.0 + 500e-6)).abs() < 1e-6);

        let system = SystemClock;
        let (wall, mono) = (system.now_s(), system.monotonic_s());
        std::thread::sleep(Duration::from_millis(20));
        let (wall_later, mono_later) = (system.now_s(), system.monotonic_s());
        assert!(mono_later - mono >= 0.02 && mono_later - mono < 1.0);
        // No step on this machine in 20 ms (NTP slews, it does not step, in normal operation).
        assert!(((wall_later - mono_later) - (wall - mono)).abs() < 0.01);
    }

    #[test]
    fn true_time_sleeps_ignore_receiver_steps() {
        let clock = SimClock::new(START, 0.0).unwrap();
        clock.step_at_true_s(START + 1.0, -50.0);
        clock.sleep_until_true_s(START + 6.0);
        assert!((clock.true_s() - (START + 6.0)).abs() < 1e-9);
        assert!((clock.error_s() + 50.0).abs() < 1e-6);
    }

    #[test]
    fn scaled_sim_runs_faster_than_real_time_and_two_threads_agree() {
        let clock = Arc::new(SimClock::new(START, 20.0).unwrap());
        let t0 = Instant::now();
        let reader = {
            let clock = Arc::clone(&clock);
            std::thread::spawn(move || {
                clock.sleep_until_s(START + 2.0);
                clock.now_s()
            })
        };
        clock.sleep_until_s(START + 4.0);
        let other = reader.join().unwrap();
        let real = t0.elapsed().as_secs_f64();
        assert!((START + 2.0..START + 4.0).contains(&other), "{}", other - START);
        // 4 simulated seconds at 20x take 0.2 real seconds.
        assert!((0.19..1.5).contains(&real), "{real}");
    }

    #[test]
    fn scaled_sleeper_notices_steps_from_another_thread() {
        for delta in [60.0, -60.0] {
            let clock = Arc::new(SimClock::new(START, 1.0).unwrap());
            let sleeper = {
                let clock = Arc::clone(&clock);
                std::thread::spawn(move || {
                    let t0 = Instant::now();
                    clock.sleep_until_s(START + 30.0);
                    t0.elapsed()
                })
            };
            std::thread::sleep(Duration::from_millis(100));
            clock.step_s(delta);
            let slept = sleeper.join().unwrap();
            assert!(slept < Duration::from_secs(2), "step {delta}: slept {slept:?}");
        }
    }

    #[test]
    fn bad_speed_is_refused() {
        assert_eq!(SimClock::new(START, -1.0).unwrap_err(), ClockError::InvalidSpeed(-1.0));
        assert!(SimClock::new(START, f64::NAN).is_err());
        assert!(SimClock::new(f64::INFINITY, 1.0).is_err());
        assert!(SimClock::new(START, f64::INFINITY).is_ok());
    }
}
