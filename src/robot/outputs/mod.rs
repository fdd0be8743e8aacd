//! Outputs other software reads: each cycle published beyond the results log (NMEA sentences
//! for gpsd and chart plotters ([`nmea`]), time samples for chrony).
//!
//! Input: a completed cycle's [`CycleRecord`] and its [`Window`] (the receiver-clock times the
//! record's clock offset refers to), after the record went to the results log. Output: whatever
//! the output sends. A failure is returned, logged by the loop and never stops it: the results
//! log stays the record of truth, and a reader that is down (gpsd restarting, chrony not yet
//! up) only misses cycles.

pub mod chrony;
pub mod nmea;

use crate::robot::daemon::CycleRecord;
use crate::robot::schedule::Window;

/// Why one cycle could not be published.
#[derive(Debug, thiserror::Error)]
#[error("{output}: {reason}")]
pub struct OutputError {
    /// The output, as [`FixOutput::describe`] names it.
    pub output: String,
    pub reason: String,
}

/// Somewhere other software reads the daemon's fixes or time from.
pub trait FixOutput: Send {
    /// Publishes one cycle; every cycle is offered, with or without a fix, and the output
    /// decides what it may send (nothing that is not a verified fix, for a time source).
    fn publish(&mut self, record: &CycleRecord, window: &Window) -> Result<(), OutputError>;
    fn describe(&self) -> String;
}
