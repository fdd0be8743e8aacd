//! The capture schedule: when the next capture window opens.
//!
//! Input: the receiver's clock reading (seconds since the Unix epoch) and the tracked clock
//! correction (receiver minus transmitter, s, from [`crate::robot::drift`]).
//! Output: the next [`Window`]: when the transmission is due on the receiver's clock, when the
//! capture must open (`pre_roll_s` earlier) and which period it is. The transmitter plays every
//! `period_s`, `offset_s` into each period, periods aligned to the Unix epoch on the NTP-set
//! wall clock (UTC). The schedule never hands out a window already past opening nor the same
//! period twice, and a clock step either way re-aligns within one cycle.

use chrono::{DateTime, Utc};

use crate::config::Config;
use crate::robot::clock::Clock;

/// Longest sleep (s on the receiver clock) before the clock is read again while waiting, so a
/// step back is noticed within this long instead of oversleeping by the step.
const MAX_SLEEP_CHUNK_S: f64 = 1.0;
/// A wake-up this late after a window's opening still counts as on time (s): scheduling
/// latency. Later than that (a step forward) the schedule moves to the next window.
pub const MAX_LATE_S: f64 = 0.1;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    #[error("schedule period {0} s must be a positive finite number")]
    Period(f64),
    #[error("schedule offset {offset_s} s must be in [0, period {period_s} s)")]
    Offset { offset_s: f64, period_s: f64 },
    #[error("pre-roll {pre_roll_s} s must be in [0, period {period_s} s)")]
    PreRoll { pre_roll_s: f64, period_s: f64 },
}

/// One planned capture, all times on the receiver's clock (seconds since the Unix epoch).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// When the transmission is expected, correction included.
    pub transmission_local_s: f64,
    /// When the capture opens: `pre_roll_s` before the transmission.
    pub opens_local_s: f64,
    /// The transmitter's period number: floor(transmitter time / period).
    pub period_index: i64,
}

impl Window {
    /// The expected transmission as a UTC date-time, for display.
    pub fn transmission_utc(&self) -> Option<DateTime<Utc>> {
        let whole = self.transmission_local_s.floor();
        let nanos = ((self.transmission_local_s - whole) * 1e9) as u32;
        DateTime::from_timestamp(whole as i64, nanos.min(999_999_999))
    }
}

#[derive(Debug, Clone)]
pub struct Schedule {
    period_s: f64,
    offset_s: f64,
    pre_roll_s: f64,
    last_served: Option<Served>,
}

/// The last window handed out and the clock reading when it was.
#[derive(Debug, Clone, Copy)]
struct Served {
    window: Window,
    at_local_s: f64,
}

impl Schedule {
    pub fn new(period_s: f64, offset_s: f64, pre_roll_s: f64) -> Result<Schedule, ScheduleError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(ScheduleError::Period(period_s));
        }
        if !(offset_s >= 0.0 && offset_s < period_s) {
            return Err(ScheduleError::Offset { offset_s, period_s });
        }
        if !(pre_roll_s >= 0.0 && pre_roll_s < period_s) {
            return Err(ScheduleError::PreRoll { pre_roll_s, period_s });
        }
        Ok(Schedule {
            period_s,
            offset_s,
            pre_roll_s,
            last_served: None,
        })
    }

    /// The schedule of `[schedule]` with `capture.pre_roll_s`.
    pub fn from_config(config: &Config) -> Result<Schedule, ScheduleError> {
        Schedule::new(
            config.schedule.period_s,
            config.schedule.offset_s,
            config.capture.pre_roll_s,
        )
    }

    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// The last window handed out, if any.
    pub fn last_served(&self) -> Option<Window> {
        self.last_served.map(|served| served.window)
    }

    /// The next window opening at or after `now_local_s`, marked as served. A period already
    /// served is skipped unless the clock now reads less than when that window was served (a
    /// step back): then the schedule re-aligns to the new clock, since the served window's
    /// capture is over and the next window ahead on the new clock is a later transmission.
    pub fn next_window(&mut self, now_local_s: f64, correction_s: f64) -> Window {
        let window = self.plan(now_local_s, correction_s);
        self.serve(window, now_local_s);
        window
    }

    /// Sleeps on `clock` until the next window opens and returns it, marked as served. Re-reads
    /// the clock at least every [`MAX_SLEEP_CHUNK_S`]: a step back re-plans instead of
    /// oversleeping by the step, and a wake-up more than [`MAX_LATE_S`] late (a step forward)
    /// moves on to the window that is still ahead.
    pub fn wait_for_window(&mut self, clock: &dyn Clock, correction_s: f64) -> Window {
        let mut previous = clock.now_s();
        let mut window = self.plan(previous, correction_s);
        loop {
            let now = clock.now_s();
            let stepped_back = now < previous;
            previous = now;
            let until_open = window.opens_local_s - now;
            let overslept = until_open < -MAX_LATE_S;
            if overslept || stepped_back {
                // A fresh plan opens at or after `now`, so an oversleep cannot repeat and a
                // step back re-plans once per step.
                window = self.plan(now, correction_s);
                continue;
            }
            if until_open <= 0.0 {
                self.serve(window, now);
                return window;
            }
            clock.sleep_until_s(window.opens_local_s.min(now + MAX_SLEEP_CHUNK_S));
        }
    }

    fn serve(&mut self, window: Window, at_local_s: f64) {
        self.last_served = Some(Served { window, at_local_s });
    }

    fn plan(&self, now_local_s: f64, correction_s: f64) -> Window {
        // Transmitter time at which a window opening now would expect its transmission.
        let transmitter_s = now_local_s - correction_s + self.pre_roll_s;
        let mut index = ((transmitter_s - self.offset_s) / self.period_s).ceil() as i64;
        if self.window(index, correction_s).opens_local_s < now_local_s {
            index = index.saturating_add(1);
        }
        if let Some(last) = self.last_served {
            let clock_went_back = now_local_s < last.at_local_s;
            if !clock_went_back && index <= last.window.period_index {
                index = last.window.period_index.saturating_add(1);
            }
        }
        self.window(index, correction_s)
    }

    fn window(&self, period_index: i64, correction_s: f64) -> Window {
        let transmission_local_s = period_index as f64 * self.period_s + self.offset_s + correction_s;
        Window {
            transmission_local_s,
            opens_local_s: transmission_local_s - self.pre_roll_s,
            period_index,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::clock::{SimClock, SystemClock};

    const PERIOD: f64 = 10.0;
    const OFFSET: f64 = 1.5;
    const PRE_ROLL: f64 = 0.5;
    const WINDOW: f64 = 2.5;
    /// Capture plus processing per cycle, in true seconds (the Pi Zero: ~6 s).
    const WORK: f64 = 6.0;
    const START: f64 = 1_797_000_003.3;

    fn schedule() -> Schedule {
        Schedule::new(PERIOD, OFFSET, PRE_ROLL).unwrap()
    }

    /// One served window: its period index and the true time at which it opened.
    struct Served {
        index: i64,
        true_open: f64,
    }

    /// Runs the daemon's cycle on `clock`: wait for the window, capture and process for WORK
    /// true seconds, repeat.
    fn run(clock: &SimClock, cycles: usize) -> Vec<Served> {
        let mut schedule = schedule();
        (0..cycles)
            .map(|_| {
                let w = schedule.wait_for_window(clock, 0.0);
                let now = clock.now_s();
                assert!(now >= w.opens_local_s && now - w.opens_local_s <= MAX_LATE_S);
                let true_open = clock.true_s();
                clock.sleep_until_true_s(true_open + WORK);
                Served {
                    index: w.period_index,
                    true_open,
                }
            })
            .collect()
    }

    /// Asserts that every window holds exactly one transmission (true times from
    /// `transmission_true`), starting `expected_lead` after the opening when given, and that
    /// consecutive windows caught consecutive transmissions: none missed, none twice.
    fn assert_every_transmission_caught_once(
        served: &[Served],
        transmission_true: impl Fn(i64) -> f64,
        exact_lead: impl Fn(f64) -> bool,
        label: &str,
    ) {
        let mut caught = Vec::new();
        for s in served {
            let first = ((s.true_open - OFFSET) / PERIOD).floor() as i64 - 2;
            let inside: Vec<i64> = (first..first + 5)
                .filter(|&m| {
                    let t = transmission_true(m);
                    t >= s.true_open - 1e-6 && t <= s.true_open + WINDOW - 1.0
                })
                .collect();
            assert_eq!(
                inside.len(),
                1,
                "{label}: window opening at true {} holds {inside:?}",
                s.true_open
            );
            let lead = transmission_true(inside[0]) - s.true_open;
            if exact_lead(s.true_open) {
                assert!((lead - PRE_ROLL).abs() < 1e-5, "{label}: lead {lead}");
            }
            caught.push(inside[0]);
        }
        for pair in caught.windows(2) {
            assert_eq!(pair[1], pair[0] + 1, "{label}: caught {caught:?}");
        }
    }

    #[test]
    fn windows_follow_the_epoch_aligned_period() {
        let mut s = schedule();
        let w = s.next_window(START, 0.0);
        // START is 3.3 s into its period; the transmission at 1.5 s into the next one.
        assert_eq!(w.period_index, 179_700_001);
        assert!((w.transmission_local_s - 1_797_000_011.5).abs() < 1e-6);
        assert!((w.opens_local_s - 1_797_000_011.0).abs() < 1e-6);
        assert_eq!(
            w.transmission_utc().unwrap().to_rfc3339(),
            "2026-12-11T14:40:11.500+00:00"
        );
        // A correction moves the window by itself.
        let mut s = schedule();
        let shifted = s.next_window(START, 0.25);
        assert!((shifted.transmission_local_s - 1_797_000_011.75).abs() < 1e-6);
    }

    #[test]
    fn never_past_opening_and_never_the_same_period_twice() {
        let mut s = schedule();
        let mut last = None;
        for i in 0..2000 {
            let now = START + i as f64 * 0.37;
            let w = s.next_window(now, 0.0);
            assert!(
                w.opens_local_s >= now,
                "window opens {} before now",
                now - w.opens_local_s
            );
            if let Some(prev) = last {
                assert!(w.period_index > prev, "period {} served again", w.period_index);
            }
            last = Some(w.period_index);
        }
    }

    #[test]
    fn waiting_after_asking_early_takes_the_following_period() {
        let clock = SimClock::new(START, 0.0).unwrap();
        let mut s = schedule();
        let asked = s.next_window(clock.now_s(), 0.0);
        let waited = s.wait_for_window(&clock, 0.0);
        assert_eq!(waited.period_index, asked.period_index + 1);
        assert!(clock.now_s() >= waited.opens_local_s);
    }

    #[test]
    fn asking_again_at_the_opening_moves_on() {
        let mut s = schedule();
        let w = s.next_window(START, 0.0);
        let again = s.next_window(w.opens_local_s, 0.0);
        assert_eq!(again.period_index, w.period_index + 1);
    }

    #[test]
    fn a_steady_clock_catches_every_transmission() {
        let clock = SimClock::new(START, 0.0).unwrap();
        let served = run(&clock, 200);
        assert_every_transmission_caught_once(&served, |m| m as f64 * PERIOD + OFFSET, |_| true, "steady");
    }

    #[test]
    fn clock_steps_realign_within_one_cycle() {
        for delta in [100.0, -100.0, 1e5, -1e5] {
            // Steps landing while waiting, at the opening, and during capture or processing.
            for phase in [0.3, 4.0, 7.7, 8.2, 9.9, 12.0, 15.0] {
                let clock = SimClock::new(START, 0.0).unwrap();
                clock.step_at_true_s(START + phase, delta);
                let served = run(&clock, 8);
                let label = format!("step {delta} s at +{phase} s");
                assert_every_transmission_caught_once(&served, |m| m as f64 * PERIOD + OFFSET, |_| true, &label);
                // The period index follows the receiver's (stepped) clock.
                let jump = served[served.len() - 1].index - served[0].index;
                let stepped_after_first = START + phase > served[0].true_open;
                let expected = 7 + if stepped_after_first {
                    (delta / PERIOD) as i64
                } else {
                    0
                };
                assert_eq!(jump, expected, "{label}");
            }
        }
    }

    #[test]
    fn a_leap_second_neither_misses_nor_repeats() {
        // At the leap both the transmitter and the receiver repeat a second: after it, the
        // transmitter's clock (and UTC) reads one second less than the true (TAI-like) time.
        for phase in [0.3, 5.0, 7.2, 7.7, 7.9, 8.5, 9.9, 13.0] {
            let leap_true = START + phase;
            let clock = SimClock::new(START, 0.0).unwrap();
            clock.step_at_true_s(leap_true, -1.0);
            let served = run(&clock, 6);
            let transmission_true = |m: i64| {
                let label = m as f64 * PERIOD + OFFSET;
                if label < leap_true {
                    label
                } else {
                    label + 1.0
                }
            };
            // A window opened just before the leap sees its transmission a second late.
            let exact = |true_open: f64| !(true_open < leap_true && leap_true < true_open + PRE_ROLL + 1e-9);
            assert_every_transmission_caught_once(&served, transmission_true, exact, &format!("leap at +{phase}"));
            for pair in served.windows(2) {
                assert_eq!(pair[1].index, pair[0].index + 1);
            }
        }
    }

    #[test]
    fn waits_on_the_real_clock() {
        let mut s = Schedule::new(0.3, 0.1, 0.05).unwrap();
        let clock = SystemClock;
        let mut last = None;
        for _ in 0..4 {
            let w = s.wait_for_window(&clock, 0.0);
            let late = clock.now_s() - w.opens_local_s;
            assert!((0.0..0.1).contains(&late), "late by {late}");
            if let Some(prev) = last {
                assert_eq!(w.period_index, prev + 1);
            }
            last = Some(w.period_index);
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    #[test]
    fn bad_parameters_are_refused() {
        assert_eq!(Schedule::new(0.0, 0.0, 0.0).unwrap_err(), ScheduleError::Period(0.0));
        assert!(matches!(
            Schedule::new(10.0, 10.0, 0.5),
            Err(ScheduleError::Offset { .. })
        ));
        assert!(matches!(
            Schedule::new(10.0, 0.0, f64::NAN),
            Err(ScheduleError::PreRoll { .. })
        ));
        assert!(Schedule::from_config(&Config::default()).is_ok());
    }
}
