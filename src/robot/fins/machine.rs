//! The fin state machine: which fins are on at a given time.
//!
//! Input: fin commands with the time they arrived, and the time of each tick, from `[fins]`'s
//! timing (command duration, timeout, each fin's oscillation frequency and duty).
//! Output: the [`FinLevels`] at a tick, and when they next change. Pure: no threads, no clock,
//! no devices; [`super::FinDriver`] writes its levels to the pins.

use crate::config::{FinPatternConfig, FinsConfig};
use crate::core::protocol::{Fin, FinCommand};

use super::FinLevels;

/// The timing of fin actuation, from `[fins]`.
#[derive(Debug, Clone, Copy)]
struct Timing {
    /// How long a command runs after its latest fresh arrival: command_duration_s capped by timeout_s.
    run_s: f64,
    /// The fail-safe cap on any command's run (a burst's parameter included).
    timeout_s: f64,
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
    /// How long it runs after that arrival.
    run_s: f64,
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
                timeout_s: config.timeout_s,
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
        self.command_lasting(command, now_s, None);
    }

    /// [`command`](Self::command) running `run_s` (a burst's parameter) instead of the
    /// configured duration, never beyond `fins.timeout_s`.
    pub fn command_lasting(&mut self, command: FinCommand, now_s: f64, run_s: Option<f64>) {
        let run_s = run_s.map_or(self.timing.run_s, |r| r.min(self.timing.timeout_s));
        self.active = match self.active {
            Some(active) if active.command == command && self.ends_s(&active) > now_s && now_s >= active.started_s => {
                Some(Active {
                    refreshed_s: now_s,
                    run_s,
                    ..active
                })
            }
            _ => Some(Active {
                command,
                started_s: now_s,
                refreshed_s: now_s,
                run_s,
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
        active.refreshed_s + active.run_s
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::fins::test_support::{config, START};

    #[test]
    fn a_command_may_last_its_own_time_within_the_timeout() {
        let c = config();
        let mut m = FinStateMachine::new(&c);
        m.command_lasting(FinCommand::Forward, START, Some(1.0));
        assert!(m.levels(START + 0.1).tail);
        assert_eq!(m.levels(START + 1.0), FinLevels::OFF);
        m.command_lasting(FinCommand::Left, START + 2.0, Some(c.timeout_s + 100.0));
        m.levels(START + 2.0 + c.timeout_s - 0.01);
        assert_eq!(m.active_command(), Some(FinCommand::Left));
        assert_eq!(m.levels(START + 2.0 + c.timeout_s), FinLevels::OFF);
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
}
