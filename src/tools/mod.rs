//! Bench tools around the receiver: [`planner`] (GDOP and solvability of a speaker layout over the
//! tank), [`plot`] (a recording's matched-filter output as a PNG), [`track`] (a results log through
//! the tracking filter and the offline smoother), [`track_plot`] (that track as a PNG) and
//! [`transmit`] (the transmitter's file, its command schedule and, with the `alsa` feature, its
//! playback on the Pi 4).
//!
//! May import: [`crate::core`], [`crate::config`], [`crate::io`], [`crate::robot`]. Never: the
//! simulator.

pub mod planner;
pub mod plot;
pub mod track;
pub mod track_plot;
pub mod transmit;
