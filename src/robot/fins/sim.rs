//! Simulated fins, for the simulator, tests and bench replay: a [`FinOutput`] that records pin
//! changes, and when [`SimFins::logged`] logs each one.
//!
//! Input: fin levels written by the driver or a fail-safe, and the time from a [`Clock`].
//! Output: the current levels and the latest pin changes ([`PinTransition`]s), oldest first;
//! logged fins also write `fin <name> on|off at <clock s> s` to the log (info).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use crate::core::protocol::Fin;
use crate::robot::clock::Clock;

use super::{lock, FinError, FinLevels, FinOutput};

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
    transitions: VecDeque<PinTransition>,
}

/// Simulated fins: records the latest [`SIM_TRANSITIONS_KEPT`] pin changes with the time from a
/// [`Clock`]. Clones share the record, so a test or the simulator keeps one while the daemon
/// owns another.
#[derive(Clone)]
pub struct SimFins {
    clock: Arc<dyn Clock>,
    record: Arc<Mutex<SimRecord>>,
    logged: bool,
}

impl SimFins {
    pub fn new(clock: Arc<dyn Clock>) -> SimFins {
        SimFins {
            clock,
            record: Arc::default(),
            logged: false,
        }
    }

    /// Simulated fins that also log every pin change with the clock's time.
    pub fn logged(clock: Arc<dyn Clock>) -> SimFins {
        SimFins {
            logged: true,
            ..SimFins::new(clock)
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
            if self.logged {
                log::info!("fin {fin} {} at {time_s:.3} s", if on { "on" } else { "off" });
            }
        }
        Ok(())
    }

    fn all_off(&mut self) -> Result<(), FinError> {
        Fin::ALL.into_iter().try_for_each(|fin| self.set(fin, false))
    }
}
