//! The receiver's runtime on the robot: the daemon loop ([`daemon`], `fishloc run`) and its edges,
//! each one trait with real backends: [`audio`] (capture), [`fins`] (actuation and fail-safes),
//! [`depth`] (pressure and water temperature: the microphone's z and the sound speed),
//! [`clock`] (wall and monotonic time), [`schedule`] (when the transmitter plays), [`track`]
//! (the tracking filter: the receiver clock's offset and drift, and the fish's track), [`previous_fix`] (what of
//! the track settles the two roots of four speakers), [`acquisition`] (tracking or searching for the
//! transmission), [`sink`] (the results log), [`outputs`] (what other software reads: gpsd, chrony), [`notify`] (the
//! service manager: readiness, status, watchdog), [`activation`] (the sockets it passes), [`status`] (the results log summarised for
//! `fishloc status`), [`time_sync`] (whether NTP had set the system
//! clock at start).
//!
//! May import: [`crate::core`], [`crate::config`], [`crate::io`]. Never: the simulator or the
//! bench tools ([`crate::sim`] implements this room's traits; the binary assembles them).

pub mod acquisition;
pub mod activation;
pub mod audio;
pub mod clock;
pub mod daemon;
pub mod depth;
pub mod fins;
pub mod notify;
pub mod outputs;
pub mod previous_fix;
pub mod schedule;
pub mod sigpipe;
pub mod sink;
pub mod status;
pub mod time_sync;
pub mod track;
