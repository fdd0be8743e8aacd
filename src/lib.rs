//! fishloc: acoustic self-localization for small robot fish.
//!
//! The pure core turns one recording into a position fix, one module per stage:
//! [`capture`] (frames → mono samples) → [`signal::matched_filter`] (samples → correlation
//! envelope) → [`arrivals`] (envelope → each speaker's first arrival) → [`pseudorange`]
//! (arrivals → pseudoranges) → [`solution`] (pseudoranges → position, clock bias, integrity),
//! then [`refine`] (a first fix → each chirp refitted with the reflections [`propagation`]
//! predicts there) and the solution again → [`report`] (→ one JSON record). [`pipeline`] chains them with buffers made once;
//! [`sim`] synthesises recordings of a tank. The edges (files, devices, the clock) live in
//! [`wav`] and the daemon modules. Around the receiver: [`transmit`] (the transmitter file and
//! its command schedule), [`planner`] (GDOP and solvability over the tank volume) and [`plot`]
//! (a recording's matched-filter output as a PNG).

pub mod arrivals;
pub mod audio;
pub mod capture;
pub mod clock;
pub mod command;
pub mod config;
pub mod daemon;
pub mod drift;
pub mod eval;
pub mod fins;
pub mod pipeline;
pub mod planner;
pub mod plot;
pub mod propagation;
pub mod pseudorange;
pub mod refine;
pub mod report;
pub mod schedule;
pub mod signal;
pub mod sim;
pub mod sink;
pub mod solution;
pub mod transmit;
pub mod wav;
