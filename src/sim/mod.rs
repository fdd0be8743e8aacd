//! The simulated tank, a bench tool: [`tank`] renders recordings of the rig (image-source
//! reflections, noise, clock offset and drift), [`rig`] describes what real hardware adds to it
//! (transducer and microphone responses, reverberation, unmodelled echoes, clock error, pink
//! noise, a misjudged tank), [`source`] serves them to the daemon through the
//! robot's [`crate::robot::audio::AudioSource`] trait, [`eval`] scores the locator on them,
//! [`dataset_eval`] scores it on recordings made elsewhere, with their ground truth,
//! [`depth_eval`] scores depth-aided fixes with one speaker silent, [`clip_eval`] scores the
//! locator on clipped recordings, [`shadow_eval`] on recordings with a direct path shadowed, [`calibration_eval`] what a pulse calibration buys, and [`track_eval`] scores the tracking filter on a swimming fish,
//! [`disturbance`] adds clicks, onsets, knocks and hum and scores the locator against them;
//! [`depth`] is the simulated pressure / temperature sensor (the robot's
//! [`crate::robot::depth::DepthSensor`]).
//!
//! May import: [`crate::core`], [`crate::config`], [`crate::io`], [`crate::robot`]. Never: the
//! other bench tools.

pub mod burst_eval;
pub mod calibration_eval;
pub mod clip_eval;
pub mod dataset_eval;
pub mod depth;
pub mod depth_eval;
pub mod disturbance;
pub mod eval;
pub mod rig;
pub mod shadow_eval;
pub mod source;
pub mod tank;
pub mod track_eval;
