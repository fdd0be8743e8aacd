//! Transmitter playback through cpal's ALSA host (cargo feature `alsa`).
//!
//! Input: a [`TransmitFile`] (one channel per speaker) and the wall-clock instant its first frame
//! must leave the DAC; the `[transmit]` section (device, channels, channel map).
//! Output: the file played on the mapped device channels at that instant, silence otherwise.
//!
//! The output stream runs continuously (starting a stream per transmission would add a start-up
//! latency that varies from one cycle to the next). Its data callback counts frames and records,
//! per callback, the wall-clock time at which the callback's first frame will be played (callback
//! time plus cpal's reported playback delay). [`Player::play_at`] turns the requested wall-clock
//! instant into a stream frame through that anchor and hands the callback the mapped, interleaved
//! frames, which it copies when their frame comes up: no allocation or lock on the audio thread.
//! [`run_transmitter`] is the transmitter's loop on the daemon's schedule.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};

use crate::config::Config;
use crate::robot::audio::AudioError;
use crate::robot::clock::SystemClock;
use crate::robot::schedule::Schedule;
use crate::tools::transmit::{extras_for, CommandSource, TransmitFile};

/// How long [`Player::open`] waits for the stream's first callback.
const FIRST_CALLBACK_TIMEOUT: Duration = Duration::from_secs(2);
/// A transmission handed over with less lead than this before its start is refused as late.
const MIN_LEAD_S: f64 = 0.05;

/// What [`Player::open`] needs, usually from [`PlaybackSettings::from_config`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlaybackSettings {
    pub device: String,
    pub channels: u16,
    pub sample_rate: u32,
    /// Device channel of each transmitter-file channel (speaker).
    pub channel_map: Vec<u16>,
}

impl PlaybackSettings {
    pub fn from_config(config: &Config) -> PlaybackSettings {
        PlaybackSettings {
            device: config.transmit.device.clone(),
            channels: config.transmit.channels,
            sample_rate: config.sample_rate_hz,
            channel_map: config.transmit.channel_map.clone(),
        }
    }
}

/// A transmission queued for the callback: device-interleaved frames from `start_frame` on.
struct Pending {
    start_frame: u64,
    frames: Arc<Vec<f32>>,
}

struct Shared {
    /// Frames the callback has produced so far.
    produced: AtomicU64,
    /// (stream frame, wall-clock time in s at which it is played), read and written as a pair;
    /// the callback only try-locks it and skips an update rather than wait.
    anchor: Mutex<(u64, f64)>,
    started: AtomicBool,
    last_error: Mutex<Option<String>>,
}

/// A running output stream that plays transmitter files at wall-clock instants.
pub struct Player {
    settings: PlaybackSettings,
    shared: Arc<Shared>,
    queue: mpsc::SyncSender<Pending>,
    _stream: cpal::Stream,
}

impl Player {
    /// Opens the output device and starts the (silent) stream. Fails naming the device when it
    /// does not exist, offers fewer channels than `settings.channels`, or refuses the format.
    pub fn open(settings: PlaybackSettings) -> Result<Player, AudioError> {
        let device_error = |reason: String| AudioError::Device {
            device: settings.device.clone(),
            reason,
        };
        let host = cpal::host_from_id(cpal::HostId::Alsa).map_err(|e| device_error(e.to_string()))?;
        let device = find_output_device(&host, &settings.device).map_err(device_error)?;
        let needed = settings
            .channel_map
            .iter()
            .map(|&c| c + 1)
            .max()
            .unwrap_or(0)
            .max(settings.channels);
        let offered = device
            .supported_output_configs()
            .map_err(|e| device_error(format!("cannot list its output formats: {e}")))?
            .filter(|c| c.min_sample_rate().0 <= settings.sample_rate && c.max_sample_rate().0 >= settings.sample_rate)
            .map(|c| c.channels())
            .max()
            .unwrap_or(0);
        if offered < needed {
            return Err(device_error(format!(
                "offers at most {offered} output channel(s) at {} Hz, but the transmitter needs {needed} \
                 ({} speaker(s), transmit.channels = {}, transmit.channel_map = {:?})",
                settings.sample_rate,
                settings.channel_map.len(),
                settings.channels,
                settings.channel_map
            )));
        }
        let format = device
            .default_output_config()
            .map_err(|e| device_error(format!("cannot read its default format: {e}")))?
            .sample_format();
        let config = cpal::StreamConfig {
            channels: settings.channels,
            sample_rate: cpal::SampleRate(settings.sample_rate),
            buffer_size: cpal::BufferSize::Default,
        };
        let shared = Arc::new(Shared {
            produced: AtomicU64::new(0),
            anchor: Mutex::new((0, 0.0)),
            started: AtomicBool::new(false),
            last_error: Mutex::new(None),
        });
        // Room for one transmission queued while the previous one plays.
        let (queue, pending) = mpsc::sync_channel(2);
        let stream = match format {
            cpal::SampleFormat::I16 => build::<i16>(&device, &config, &shared, pending),
            cpal::SampleFormat::I32 => build::<i32>(&device, &config, &shared, pending),
            cpal::SampleFormat::F32 => build::<f32>(&device, &config, &shared, pending),
            other => return Err(device_error(format!("offers {other}, not s16, s32 or f32"))),
        }
        .map_err(|e| {
            device_error(format!(
                "cannot play {} ch {format} at {} Hz: {e}",
                settings.channels, settings.sample_rate
            ))
        })?;
        stream.play().map_err(|e| device_error(format!("cannot start: {e}")))?;
        let waited_from = std::time::Instant::now();
        while !shared.started.load(Ordering::Acquire) {
            if waited_from.elapsed() > FIRST_CALLBACK_TIMEOUT {
                return Err(device_error("the output stream never asked for frames".into()));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(Player {
            settings,
            shared,
            queue,
            _stream: stream,
        })
    }

    /// Queues `file` to start leaving the DAC at wall-clock `at_s` (Unix seconds). Returns the
    /// stream frame it was scheduled at. Call it ahead of time (at least [`MIN_LEAD_S`]).
    pub fn play_at(&self, file: &TransmitFile, at_s: f64) -> Result<u64, AudioError> {
        if let Some(e) = self.shared.last_error.lock().ok().and_then(|mut e| e.take()) {
            return Err(AudioError::Device {
                device: self.settings.device.clone(),
                reason: format!("stream error: {e}"),
            });
        }
        if file.channels != self.settings.channel_map.len() {
            return Err(AudioError::Capture(format!(
                "transmitter file has {} channel(s) but transmit.channel_map maps {}",
                file.channels,
                self.settings.channel_map.len()
            )));
        }
        let fs = f64::from(self.settings.sample_rate);
        let (anchor_frame, anchor_time) = *self.shared.anchor.lock().map_err(|_| AudioError::Device {
            device: self.settings.device.clone(),
            reason: "the output callback panicked".into(),
        })?;
        let lead_s = at_s - anchor_time;
        let produced_s = self
            .shared
            .produced
            .load(Ordering::Acquire)
            .saturating_sub(anchor_frame) as f64
            / fs;
        if lead_s - produced_s < MIN_LEAD_S {
            return Err(AudioError::Capture(format!(
                "transmission due in {:.3} s is too close to play on time",
                lead_s - produced_s
            )));
        }
        let start_frame = anchor_frame + (lead_s * fs).round() as u64;
        let frames = map_channels(file, &self.settings.channel_map, usize::from(self.settings.channels));
        self.queue
            .try_send(Pending {
                start_frame,
                frames: Arc::new(frames),
            })
            .map_err(|_| AudioError::Capture("two transmissions are already queued".into()))?;
        Ok(start_frame)
    }

    /// Sleeps until the frames queued up to `frame` have been produced (handed to ALSA).
    pub fn wait_produced(&self, frame: u64) {
        while self.shared.produced.load(Ordering::Acquire) < frame {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// How long before a transmission the transmitter wakes to build and queue it (s).
pub const TRANSMIT_LEAD_S: f64 = 0.5;

/// Runs the transmitter: on every period of `[schedule]` (NTP wall clock, the daemon's own
/// [`Schedule`]) plays the sequence, followed by the period's command chirp and/or burst when
/// `commands` names one ([`extras_for`]: as `commands.scheme` says); logs each cycle. Runs
/// `cycles` periods, or forever.
pub fn run_transmitter(config: &Config, commands: &CommandSource, cycles: Option<u64>) -> Result<(), TransmitterError> {
    let player = Player::open(PlaybackSettings::from_config(config))?;
    let mut schedule = Schedule::new(config.schedule.period_s, config.schedule.offset_s, TRANSMIT_LEAD_S)?;
    let sequence = crate::tools::transmit::build(config, &[])?;
    log::info!(
        "transmitter on `{}`: {} speakers on device channels {:?}, every {} s at +{} s",
        config.transmit.device,
        config.speakers.len(),
        config.transmit.channel_map,
        config.schedule.period_s,
        config.schedule.offset_s
    );
    let mut played = 0u64;
    while cycles.is_none_or(|n| played < n) {
        let window = schedule.wait_for_window(&SystemClock, 0.0);
        let command = commands.command_for(window.period_index);
        let extras = command.map_or_else(Vec::new, |c| extras_for(config, c, window.period_index));
        if let (Some(c), true) = (command, extras.is_empty()) {
            log::warn!(
                "period {}: `{c}` is not sent under commands.scheme {:?}; playing the sequence alone",
                window.period_index,
                config.commands.scheme
            );
        }
        let file = if extras.is_empty() {
            sequence.clone()
        } else {
            crate::tools::transmit::build(config, &extras)?
        };
        let when = window
            .transmission_utc()
            .map_or_else(|| format!("{:.3}", window.transmission_local_s), |t| t.to_rfc3339());
        match player.play_at(&file, window.transmission_local_s) {
            Ok(frame) => {
                log::info!(
                    "period {} at {when}: sequence{} queued at stream frame {frame} ({} frames)",
                    window.period_index,
                    command
                        .filter(|_| !extras.is_empty())
                        .map_or(String::new(), |c| format!(" + {c}")),
                    file.frames()
                );
                player.wait_produced(frame + file.frames() as u64);
            }
            Err(e) => log::error!("period {} at {when}: not played: {e}", window.period_index),
        }
        played += 1;
    }
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum TransmitterError {
    #[error(transparent)]
    Audio(#[from] AudioError),
    #[error(transparent)]
    Schedule(#[from] crate::robot::schedule::ScheduleError),
    #[error(transparent)]
    File(#[from] crate::tools::transmit::TransmitError),
}

/// Spreads the file's channels onto `device_channels` per frame as `map` says; others stay silent.
pub fn map_channels(file: &TransmitFile, map: &[u16], device_channels: usize) -> Vec<f32> {
    let frames = file.frames();
    let mut out = vec![0.0f32; frames * device_channels];
    for f in 0..frames {
        for (c, &d) in map.iter().enumerate() {
            out[f * device_channels + usize::from(d)] = file.interleaved[f * file.channels + c];
        }
    }
    out
}

fn wall_clock_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

fn find_output_device(host: &cpal::Host, name: &str) -> Result<cpal::Device, String> {
    if name == "default" {
        return host
            .default_output_device()
            .ok_or_else(|| "ALSA has no default output device".to_string());
    }
    let mut seen = Vec::new();
    for device in host
        .output_devices()
        .map_err(|e| format!("cannot list output devices: {e}"))?
    {
        let device_name = device.name().unwrap_or_default();
        if device_name == name {
            return Ok(device);
        }
        seen.push(device_name);
    }
    Err(format!(
        "no such output device; cpal lists: {}",
        if seen.is_empty() {
            "none".to_string()
        } else {
            seen.join(", ")
        }
    ))
}

fn build<T: cpal::SizedSample + cpal::FromSample<f32>>(
    device: &cpal::Device,
    config: &cpal::StreamConfig,
    shared: &Arc<Shared>,
    pending: mpsc::Receiver<Pending>,
) -> Result<cpal::Stream, cpal::BuildStreamError> {
    let channels = usize::from(config.channels);
    let data_shared = Arc::clone(shared);
    let error_shared = Arc::clone(shared);
    let mut current: Option<Pending> = None;
    device.build_output_stream(
        config,
        move |data: &mut [T], info: &cpal::OutputCallbackInfo| {
            let stamp = info.timestamp();
            let delay = stamp
                .playback
                .duration_since(&stamp.callback)
                .map_or(0.0, |d| d.as_secs_f64());
            let first = data_shared.produced.load(Ordering::Relaxed);
            if let Ok(mut anchor) = data_shared.anchor.try_lock() {
                *anchor = (first, wall_clock_s() + delay);
            }
            let frames = (data.len() / channels) as u64;
            if current.is_none() {
                current = pending.try_recv().ok();
            }
            let silence = T::from_sample(0.0f32);
            data.iter_mut().for_each(|s| *s = silence);
            if let Some(p) = &current {
                let total = (p.frames.len() / channels) as u64;
                let from = first.max(p.start_frame);
                let to = (first + frames).min(p.start_frame + total);
                for frame in from..to {
                    let src = ((frame - p.start_frame) as usize) * channels;
                    let dst = ((frame - first) as usize) * channels;
                    for c in 0..channels {
                        data[dst + c] = T::from_sample(p.frames[src + c]);
                    }
                }
                if first + frames >= p.start_frame + total {
                    current = None;
                }
            }
            data_shared.produced.store(first + frames, Ordering::Release);
            data_shared.started.store(true, Ordering::Release);
        },
        move |err: cpal::StreamError| {
            if let Ok(mut e) = error_shared.last_error.lock() {
                *e = Some(err.to_string());
            }
        },
        None,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_are_mapped_onto_the_device_frame() {
        let file = TransmitFile {
            channels: 2,
            sample_rate: 48000,
            interleaved: vec![0.1, 0.2, 0.3, 0.4],
        };
        assert_eq!(
            map_channels(&file, &[3, 1], 4),
            [0.0, 0.2, 0.0, 0.1, 0.0, 0.4, 0.0, 0.3]
        );
    }
}
