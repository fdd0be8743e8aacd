//! The `[audio]` section: where the daemon's samples come from. Whether `capture.channel`
//! exists among the device's channels is a cross-section check in `super`.

use serde::{Deserialize, Serialize};

use super::check::{cpal_device, positive, Invalid};

/// Which [`crate::robot::audio::AudioSource`] the daemon captures from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AudioBackend {
    /// The live microphone through cpal/ALSA (needs the `alsa` cargo feature).
    Alsa,
    /// Recordings replayed from WAV files (`audio.replay`).
    Wav,
    /// The simulated tank.
    Sim,
}

/// Sample format requested from the ALSA device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SampleFormatChoice {
    /// S32_LE, as the ICS43434 delivers it.
    S32,
    /// S16_LE.
    S16,
    /// 32-bit float.
    F32,
    /// Whatever the device offers by default (s32, s16 or f32).
    Device,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AudioConfig {
    pub backend: AudioBackend,
    pub device: String,
    pub channels: u16,
    pub sample_format: SampleFormatChoice,
    pub buffer_frames: u32,
    pub replay: Vec<String>,
    pub replay_loop: bool,
    pub reopen_backoff_max_s: f64,
}

pub(super) fn validate(audio: &AudioConfig) -> Result<(), Invalid> {
    if audio.backend == AudioBackend::Alsa {
        cpal_device("audio.device", &audio.device)?;
    }
    if !(1..=32).contains(&audio.channels) {
        return Err(Invalid::new(
            "audio.channels",
            format!("{} must be between 1 and 32", audio.channels),
        ));
    }
    if audio.buffer_frames != 0 && audio.buffer_frames < 64 {
        return Err(Invalid::new(
            "audio.buffer_frames",
            format!("{} must be 0 (device default) or at least 64", audio.buffer_frames),
        ));
    }
    if audio.backend == AudioBackend::Wav && audio.replay.is_empty() {
        return Err(Invalid::new(
            "audio.replay",
            "is empty but audio.backend = \"wav\" needs recordings to replay",
        ));
    }
    if let Some(i) = audio.replay.iter().position(|p| p.trim().is_empty()) {
        return Err(Invalid::new(format!("audio.replay[{i}]"), "is an empty path"));
    }
    positive("audio.reopen_backoff_max_s", audio.reopen_backoff_max_s)
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::Config;
    use super::*;

    #[test]
    fn audio_section_parses_and_is_validated() {
        let c = Config::default();
        assert_eq!(c.audio.channels, 2);
        assert_eq!(c.audio.sample_format, SampleFormatChoice::S32);
        assert!(c.audio.replay.is_empty());

        let wav = edited(|t| {
            t.replace("backend = \"alsa\"", "backend = \"wav\"")
                .replace("replay = []", "replay = [\"recordings\"]")
        })
        .unwrap();
        assert_eq!(wav.audio.backend, AudioBackend::Wav);
        assert_eq!(wav.audio.replay, ["recordings"]);

        let e = refused(edited(|t| t.replace("backend = \"alsa\"", "backend = \"wav\"")));
        assert!(e.contains("audio.replay"), "{e}");
        let e = refused(edited(|t| t.replace("backend = \"alsa\"", "backend = \"pulse\"")));
        assert!(e.contains("pulse"), "{e}");
        let e = refused(edited(|t| t.replace("channels = 2", "channels = 0")));
        assert!(e.contains("audio.channels"), "{e}");
        let e = refused(edited(|t| {
            t.replace("sample_format = \"s32\"", "sample_format = \"s24\"")
        }));
        assert!(e.contains("s24"), "{e}");
        let e = refused(edited(|t| {
            t.replace("reopen_backoff_max_s = 30.0", "reopen_backoff_max_s = 0.0")
        }));
        assert!(e.contains("audio.reopen_backoff_max_s"), "{e}");
        let e = refused(edited(|t| t.replace("buffer_frames = 9600", "buffer_frames = 10")));
        assert!(e.contains("audio.buffer_frames"), "{e}");
        let e = refused(edited(|t| t.replace("device = \"default\"", "")));
        assert!(e.contains("device"), "{e}");
    }
}
