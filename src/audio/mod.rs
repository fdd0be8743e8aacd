//! Audio sources: the capture edge. One trait, several real backends, so the same daemon loop
//! runs on a live microphone, a directory of recordings or a simulated tank.
//!
//! A source fills a caller-owned buffer with one capture window of interleaved frames scaled
//! to [-1, 1]; the pure [`crate::capture`] stage then picks the microphone channel.
//! Backends: [`wav_source`] and [`sim_source`] (always built) and [`alsa`] (cargo feature `alsa`);
//! [`playback`] (feature `alsa`) is the transmitter's output edge.

#[cfg(feature = "alsa")]
pub mod alsa;
#[cfg(feature = "alsa")]
pub mod playback;
pub mod sim_source;
pub mod wav_source;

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
    #[error(transparent)]
    Wav(#[from] crate::wav::WavError),
    #[error("capture failed: {0}")]
    Capture(String),
}

/// A source of capture windows.
pub trait AudioSource {
    /// Blocks until `window` has been captured into `out` (cleared first; its capacity is reused)
    /// as interleaved frames.
    fn capture(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError>;

    /// A short description for logs, e.g. the device name or directory.
    fn describe(&self) -> String;
}
