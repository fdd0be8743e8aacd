//! The pure core: one recording's samples → a fix record, one module per stage.
//!
//! [`capture`] (frames → mono samples) → [`signal::matched_filter`] (samples → correlation
//! envelope) → [`arrivals`] (envelope → each speaker's first arrival) → [`pseudorange`]
//! (arrivals → pseudoranges) → [`solution`] (pseudoranges → position, clock bias, integrity),
//! then [`refine`] (a first fix → each chirp refitted with the reflections [`propagation`]
//! predicts there) and the solution again → [`report`] (→ one JSON record). [`pipeline`] chains
//! them with buffers made once; [`command`] classifies the command chirp; [`check`] reports a
//! recording's level and chirps for `fishloc check`. [`setup`] is what the
//! core is told of a deployment, [`geometry`] the tank and distances, [`protocol`] the values a
//! command carries, [`depth`] a pressure reading's z and sound speed, [`sound_speed`] the speed a
//! recording is located at and what its fix says of it; [`calibrate`] learns each speaker's received
//! pulse ([`pulse_calibration`]) from recordings of one rig, which [`refine`] then fits; [`nmea`] turns a record
//! into the NMEA 0183 sentences gpsd and chart plotters read.
//!
//! May import: nothing else of this crate. Never: files (`std::fs`), threads, processes, the
//! network, clocks (`SystemTime`, `Instant`), devices (cpal, rppal) or service notification
//! (sd-notify): `tests/layering.rs` fails on any of them. Unit tests (`#[cfg(test)]`) may use the
//! default configuration and the simulator as fixtures.

pub mod arrivals;
pub mod burst;
pub mod calibrate;
pub mod capture;
pub mod check;
pub mod command;
pub mod depth;
pub mod geometry;
pub mod nmea;
pub mod pipeline;
pub mod propagation;
pub mod protocol;
pub mod pseudorange;
pub mod pulse_calibration;
pub mod refine;
pub mod report;
pub mod setup;
pub mod signal;
pub mod solution;
pub mod sound_speed;
pub mod tracking;
