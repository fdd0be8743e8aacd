//! `fishloc check`: does the robot hear the transmitter? One window recorded from the microphone
//! (or a recording), located by the search's whole-window alignment, and reported by
//! [`fishloc::core::check`]: level, clipping, the chirps heard with their SNR, gain advice.
//!
//! The recorded window is a search window by default (a period plus a normal window), so the
//! chirps are found wherever they fall without a synchronised clock.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use fishloc::config::{Config, MAX_WINDOW_SAMPLES};
use fishloc::core::arrivals::LocateHints;
use fishloc::core::capture::to_mono;
use fishloc::core::check::CheckReport;
use fishloc::core::pipeline::Locator;

pub struct CheckOptions {
    /// A recording to check instead of the microphone.
    pub recording: Option<PathBuf>,
    /// `--device`: overrides `audio.device`.
    pub device: Option<String>,
    /// `--seconds`: the window's length (default: the search window's).
    pub seconds: Option<f64>,
    /// `--save`: the recorded frames, as the device delivered them.
    pub save: Option<PathBuf>,
    pub json: bool,
}

/// Interleaved frames, their channel count, and what they came from.
struct Audio {
    interleaved: Vec<f32>,
    channels: usize,
    source: String,
}

pub fn check(config: &Config, options: &CheckOptions) -> anyhow::Result<()> {
    let audio = match &options.recording {
        Some(path) => read(config, path)?,
        None => {
            let seconds = options.seconds.unwrap_or_else(|| config.search_window_s());
            let frames = (seconds * config.fs()).round();
            if !(seconds.is_finite() && frames >= 1.0 && frames <= MAX_WINDOW_SAMPLES as f64) {
                bail!(
                    "--seconds {seconds}: must be positive and at most {MAX_WINDOW_SAMPLES} samples ({:.0} s)",
                    MAX_WINDOW_SAMPLES as f64 / config.fs()
                );
            }
            record(config, options.device.as_deref(), frames as usize)?
        }
    };
    if let Some(path) = &options.save {
        let channels = u16::try_from(audio.channels).context("too many channels to save")?;
        fishloc::io::wav::write_s32_interleaved(path, &audio.interleaved, channels, config.sample_rate_hz)?;
        eprintln!("saved the recording to {}", path.display());
    }
    let mut mono = Vec::new();
    let info = to_mono(&audio.interleaved, audio.channels, config.capture.channel, &mut mono)
        .with_context(|| audio.source.clone())?;
    // Planned for this recording's length, so the whole of it is searched for the sequence.
    let mut setup = config.setup();
    setup.capture.window_s = mono.len() as f64 / config.fs();
    let outcome = Locator::new(&setup).locate_capture(&mono, &info, &LocateHints::from_setup(&setup));
    let report = CheckReport::new(&setup, audio.source, &mono, &info, &outcome);
    if options.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!("{report}");
    }
    Ok(())
}

fn read(config: &Config, path: &Path) -> anyhow::Result<Audio> {
    let wav = fishloc::io::wav::read(path)?;
    if wav.sample_rate != config.sample_rate_hz {
        return Err(fishloc::io::wav::WavError::SampleRate {
            path: path.into(),
            found: wav.sample_rate,
            expected: config.sample_rate_hz,
        }
        .into());
    }
    if wav.interleaved.len() / wav.channels.max(1) > MAX_WINDOW_SAMPLES {
        bail!(
            "{}: longer than {MAX_WINDOW_SAMPLES} frames; check a window of it",
            path.display()
        );
    }
    Ok(Audio {
        interleaved: wav.interleaved,
        channels: wav.channels,
        source: path.display().to_string(),
    })
}

/// How long after the stream opens the window starts: the stream delivers its first frames.
#[cfg(feature = "alsa")]
const RECORD_LEAD_S: f64 = 0.1;

/// `frames` from the configured microphone (or `device`), starting now.
#[cfg(feature = "alsa")]
fn record(config: &Config, device: Option<&str>, frames: usize) -> anyhow::Result<Audio> {
    use fishloc::robot::audio::alsa::{AlsaSettings, AlsaSource};
    use fishloc::robot::audio::{AudioSource, CaptureWindow};
    let mut settings = AlsaSettings::from_config(config);
    if let Some(device) = device {
        settings.device = device.to_string();
    }
    settings.ring_frames = settings.ring_frames.max(frames + config.sample_rate_hz as usize);
    let mut source = AlsaSource::open(settings)?;
    let source_name = source.describe();
    eprintln!("recording {:.2} s from {source_name}", frames as f64 / config.fs());
    let now_s = chrono::Utc::now().timestamp_micros() as f64 / 1e6;
    let window = CaptureWindow {
        start_local_s: now_s + RECORD_LEAD_S,
        frames,
        sample_rate: config.sample_rate_hz,
    };
    let mut interleaved = Vec::new();
    let report = source.capture(&window, &mut interleaved)?;
    if report.overruns > 0 {
        eprintln!("fishloc: {} overrun(s) while recording", report.overruns);
    }
    Ok(Audio {
        interleaved,
        channels: report.channels,
        source: source_name,
    })
}

#[cfg(not(feature = "alsa"))]
fn record(_config: &Config, _device: Option<&str>, _frames: usize) -> anyhow::Result<Audio> {
    bail!(
        "`check --record` records from the microphone, which this build cannot: build with \
         `--features alsa` (needs libasound2-dev), or check a recording: `fishloc check FILE.wav`"
    )
}
