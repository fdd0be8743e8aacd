//! fishloc: acoustic self-localization for small robot fish.
//!
//! The crate is layered, and dependencies run one way only (a module may import from the rooms
//! before it in this list, never from one after it; `tests/layering.rs` checks it):
//!
//! 1. [`core`]: pure signal processing and estimation, one module per stage, from one recording's
//!    samples to a fix record. No files, threads, clocks or devices.
//! 2. [`config`]: the configuration file's schema and validation; it builds the core's settings.
//! 3. [`io`]: files: WAV recordings and reading a config file with its chirp template.
//! 4. [`robot`]: the receiver's runtime: the daemon loop and its edges (audio capture, fins, depth,
//!    clock, schedule, drift, results sink, service notification), each edge one trait with its
//!    real backends behind cargo features.
//! 5. [`sim`] and [`tools`]: bench tools around the receiver: the tank simulator (which
//!    implements the robot's edge traits), evaluation, the speaker planner, plots, and the
//!    transmitter. The `fishloc` binary (`src/bin/fishloc/`, the only user of clap) assembles
//!    them.

pub mod config;
pub mod core;
pub mod io;
pub mod robot;
pub mod sim;
pub mod tools;
