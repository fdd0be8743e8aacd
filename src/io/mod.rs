//! Files: WAV recordings ([`wav`]), a configuration file with the chirp template it names
//! ([`config_file`]) and a directory of recordings with their ground truth ([`dataset`]).
//!
//! May import: [`crate::core`], [`crate::config`]. Never: the robot's runtime, the bench tools.

pub mod config_file;
pub mod dataset;
pub mod wav;
