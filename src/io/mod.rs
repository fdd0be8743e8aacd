//! Files: WAV recordings ([`wav`]), a configuration file with the chirp template it names
//! ([`config_file`]), a directory of recordings with their ground truth ([`dataset`]), a pulse calibration
//! ([`pulse_calibration_file`]) and the
//! daemon's results log read back for the tracking filter ([`results_log`]).
//!
//! May import: [`crate::core`], [`crate::config`]. Never: the robot's runtime, the bench tools.

pub mod config_file;
pub mod dataset;
pub mod pulse_calibration_file;
pub mod results_log;
pub mod wav;
