//! What a write to a pipe whose reader has gone does to the process (SIGPIPE).
//!
//! Rust starts every program with SIGPIPE ignored, so such a write fails with `EPIPE`, and
//! `println!` panics on it. A one-shot command (`fishloc smooth LOG | head`) should instead end
//! quietly as Unix tools do; the daemon and the transmitter keep it ignored, since a vanished
//! socket peer is an error they report, not their end.

/// Restores the default SIGPIPE action: the process ends on a write with no reader.
pub fn end_quietly_on_closed_pipe() {
    // SAFETY: SIG_DFL is a valid disposition; called at start-up, before any thread is spawned.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
}
