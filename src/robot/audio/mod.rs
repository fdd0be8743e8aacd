//! Audio sources: the capture edge. One trait, several real backends, so the same daemon loop
//! runs on a live microphone, a directory of recordings or a simulated tank.
//!
//! A source fills a caller-owned buffer with one capture window of interleaved frames scaled
//! to [-1, 1]; the pure [`crate::core::capture`] stage then picks the microphone channel.
//! Backends: [`wav_source`] (always built) and [`alsa`] (cargo feature `alsa`); the simulated
//! tank's source is [`crate::sim::source`] (the simulator implements this trait; the robot does
//! not import it). [`deferred`] opens a device that is missing when the daemon starts, retrying
//! with back-off while the daemon runs.

#[cfg(feature = "alsa")]
pub mod alsa;
pub mod alsa_time64;
pub mod deferred;
pub mod replay_time;
pub mod wav_source;

use std::time::Duration;

/// First wait between attempts to open a device after an immediate retry failed; doubles up to
/// the configured maximum (`audio.reopen_backoff_max_s`).
const FIRST_BACKOFF: Duration = Duration::from_millis(100);

/// Wait before open attempt number `failures_in_row` (0 = retry at once, as after a one-off
/// xrun), then 0.1 s doubling up to `max`.
pub(crate) fn reopen_delay(failures_in_row: u32, max: Duration) -> Duration {
    if failures_in_row == 0 {
        return Duration::ZERO;
    }
    FIRST_BACKOFF
        .saturating_mul(1u32 << (failures_in_row - 1).min(20))
        .min(max)
}

/// One capture window as the daemon plans it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureWindow {
    /// When the window opens on the receiver's own clock, in seconds since the Unix epoch.
    pub start_local_s: f64,
    /// Frames to capture.
    pub frames: usize,
    pub sample_rate: u32,
}

/// What a capture produced besides the samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CaptureReport {
    /// Channels per frame in the buffer.
    pub channels: usize,
    /// Frames written (the window's length unless the source ran short).
    pub frames: usize,
    /// Overruns (xruns) since the source was created.
    pub overruns: u64,
    /// Whether the device had to be reopened for this capture.
    pub reopened: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum AudioError {
    #[error("audio device `{device}` unavailable: {reason}")]
    Device { device: String, reason: String },
    #[error("no more recordings to replay")]
    Exhausted,
    #[error("replay list: {path}: {reason}")]
    Replay { path: std::path::PathBuf, reason: String },
    /// Not the error's `source`: its text is in this one's already, and a report of the chain
    /// would say it twice.
    #[error("replay list: {0}")]
    StartTime(replay_time::StartTimeError),
    #[error(transparent)]
    Wav(#[from] crate::io::wav::WavError),
    #[error("capture failed: {0}")]
    Capture(String),
    #[error("{device} is not open ({attempts} attempt(s) so far, the latest: {reason}); retrying with back-off")]
    NotOpen {
        device: String,
        attempts: u32,
        reason: String,
    },
    #[error("{device} has just opened; the next window is its first")]
    JustOpened { device: String },
}

impl From<replay_time::StartTimeError> for AudioError {
    fn from(error: replay_time::StartTimeError) -> Self {
        AudioError::StartTime(error)
    }
}

/// A source of capture windows.
pub trait AudioSource {
    /// Blocks until `window` has been captured into `out` (cleared first; its capacity is reused)
    /// as interleaved frames.
    fn capture(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError>;

    /// A short description for logs, e.g. the device name or directory.
    fn describe(&self) -> String;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reopen_back_off_retries_at_once_then_doubles_to_the_bound() {
        let max = Duration::from_secs(2);
        let delays: Vec<f64> = (0..8).map(|k| reopen_delay(k, max).as_secs_f64()).collect();
        assert_eq!(delays, [0.0, 0.1, 0.2, 0.4, 0.8, 1.6, 2.0, 2.0]);
        assert_eq!(reopen_delay(u32::MAX, max), max);
    }
}
