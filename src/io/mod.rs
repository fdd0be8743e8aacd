//! Files: WAV recordings ([`wav`]) and a configuration file with the chirp template it names
//! ([`config_file`]).
//!
//! May import: [`crate::core`], [`crate::config`]. Never: the robot's runtime, the bench tools.

pub mod config_file;
pub mod wav;
