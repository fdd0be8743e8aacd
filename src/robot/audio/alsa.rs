//! Live capture from the ICS43434 through cpal's ALSA host (cargo feature `alsa`).
//!
//! Input: an ALSA capture device delivering interleaved frames (S32_LE stereo at 48 kHz on the
//! robot). Output: per [`AudioSource::capture`], the frames of the requested window -- chosen
//! by the receiver's wall clock, interleaved and scaled to [-1, 1] -- plus the xrun count.
//!
//! # cpal version: pinned to `=0.16.0`, deliberately
//! cpal issue #1157 ("alsa: xrun on RPi Zero since v0.17", open): on a Pi Zero W Rev 1.1 with a
//! `plughw:` I2S card, cpal 0.17.0 produces a stream of xruns ("Buffer underrun/overrun",
//! "`alsa::poll()` returned POLLERR", htstamp errors) while 0.15.2 and 0.16.0 work; the only
//! maintainer answer is "try master (upcoming 0.18)", with no confirmation on that board since.
//! 0.17 also moved ALSA from four periods to two (double buffering, per the maintainer in
//! #1250), which leaves a single ARMv6 core busy with the matched filter little slack. So this
//! backend uses the newest release reported good on the Pi Zero W: 0.16.0. Over 0.15.3 it adds
//! "ALSA: don't panic when handling invalid stream timestamps" (the htstamp condition seen on
//! Pis) and "fix infinite loop on broken pipes".
//!
//! Two known 0.16 limitations are handled here rather than by upgrading:
//! * After a capture overrun cpal 0.16 does not recover (#730, fixed only in 0.18): it either
//!   repeats POLLERR to the error callback or re-prepares the PCM without restarting it, and the
//!   stream stalls. A supervisor thread therefore treats any stream error, or no frames for
//!   [`STALL_TIMEOUT`], as an xrun: it counts it, drops the stream and opens a new one, with
//!   exponential back-off up to `audio.reopen_backoff_max_s` while the device stays unusable.
//! * cpal 0.16 opens only the devices it enumerates: the built-in names (`default`, `pulse`, ...)
//!   and each sound card by its name (opened as `plughw:<index>`). An arbitrary PCM string such
//!   as `plughw:CARD=x,DEV=0` is reached through `pcm.!default` in `/etc/asound.conf`.
//!
//! # Design: one stream kept running, windows taken from a ring
//! The stream runs continuously; its data callback only copies (and widens to i32 full scale)
//! into a ring allocated at start-up -- no allocation, no lock -- and records when the chunk's
//! first frame was captured on the wall clock. A capture then picks the frames of its window by
//! time from the ring, so the window starts exactly where the daemon asked, with no stream
//! start-up latency, and even a consumer that wakes a little late loses nothing. The cost, a
//! stream running between windows, is one small copy per period. Frames the consumer fails to
//! read before the ring overwrites them are counted as lost and fail that capture.

use std::sync::atomic::{fence, AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};

use super::{reopen_delay, AudioError, AudioSource, CaptureReport, CaptureWindow};
use crate::config::{Config, SampleFormatChoice};

/// A stream that delivers no frames for this long is taken as stalled (a cpal 0.16 xrun).
pub const STALL_TIMEOUT: Duration = Duration::from_secs(1);
/// Ring slack beyond the longest window: how late a capture may start reading.
const RING_SLACK_S: f64 = 1.0;
/// How often the supervisor looks at the stream's health when nothing wakes it.
const WATCH_INTERVAL: Duration = Duration::from_millis(100);
/// A reopened stream that stays healthy this long resets the back-off.
const HEALTHY_RESET: Duration = Duration::from_secs(10);
/// Scale from i32 full scale to [-1, 1].
const I32_SCALE: f32 = 1.0 / 2_147_483_648.0;

/// What [`AlsaSource::open`] needs, usually from [`AlsaSettings::from_config`].
#[derive(Debug, Clone, PartialEq)]
pub struct AlsaSettings {
    pub device: String,
    pub channels: u16,
    pub sample_rate: u32,
    pub sample_format: SampleFormatChoice,
    /// ALSA buffer in frames; 0 for cpal's default.
    pub buffer_frames: u32,
    /// Frames the ring holds: the longest window (a search window) plus slack.
    pub ring_frames: usize,
    pub reopen_backoff_max: Duration,
}

impl AlsaSettings {
    pub fn from_config(config: &Config) -> AlsaSettings {
        let audio = &config.audio;
        AlsaSettings {
            device: audio.device.clone(),
            channels: audio.channels,
            sample_rate: config.sample_rate_hz,
            sample_format: audio.sample_format,
            buffer_frames: audio.buffer_frames,
            ring_frames: config.search_window_samples() + (RING_SLACK_S * config.fs()) as usize,
            reopen_backoff_max: Duration::from_secs_f64(audio.reopen_backoff_max_s),
        }
    }
}

/// Counters since the source was opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AlsaStats {
    /// Stream errors and stalls (each one an xrun or a lost device; each restarts the stream).
    pub xruns: u64,
    /// Times the capture fell behind the ring (counted as overruns too).
    pub ring_overruns: u64,
    /// Frames overwritten in the ring before a capture read them.
    pub lost_frames: u64,
    /// Streams opened after the first.
    pub reopens: u64,
    /// Calls of cpal's error callback (0.16 may repeat one xrun many times).
    pub stream_errors: u64,
}

/// Live capture; see the module docs.
pub struct AlsaSource {
    settings: AlsaSettings,
    shared: Arc<Shared>,
    supervisor: Option<JoinHandle<()>>,
    seen_generation: u64,
}

impl AlsaSource {
    /// Opens the device and starts the stream; fails with [`AudioError::Device`] naming the
    /// device if it does not exist or refuses the format. Later losses are repaired in the
    /// background.
    pub fn open(settings: AlsaSettings) -> Result<AlsaSource, AudioError> {
        if settings.channels == 0 || settings.ring_frames == 0 || settings.sample_rate == 0 {
            return Err(AudioError::Device {
                device: settings.device.clone(),
                reason: "channels, sample rate and ring size must be positive".into(),
            });
        }
        let shared = Arc::new(Shared::new(settings.ring_frames, usize::from(settings.channels)));
        let (ready_tx, ready_rx) = mpsc::sync_channel(1);
        let supervisor = {
            let settings = settings.clone();
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("fishloc-alsa".into())
                .spawn(move || supervise(&settings, &shared, ready_tx))
                .map_err(|e| AudioError::Capture(format!("cannot start the capture supervisor: {e}")))?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(AlsaSource {
                seen_generation: shared.generation.load(Ordering::Acquire),
                settings,
                shared,
                supervisor: Some(supervisor),
            }),
            Ok(Err(e)) => {
                let _ = supervisor.join();
                Err(e)
            }
            Err(_) => {
                let _ = supervisor.join();
                Err(AudioError::Device {
                    device: settings.device,
                    reason: "the capture supervisor stopped while opening".into(),
                })
            }
        }
    }

    pub fn stats(&self) -> AlsaStats {
        let s = &self.shared;
        AlsaStats {
            xruns: s.xruns.load(Ordering::Relaxed),
            ring_overruns: s.ring_overruns.load(Ordering::Relaxed),
            lost_frames: s.lost_frames.load(Ordering::Relaxed),
            reopens: s.generation.load(Ordering::Relaxed).saturating_sub(1),
            stream_errors: s.stream_errors.load(Ordering::Relaxed),
        }
    }

    fn device_error(&self, reason: String) -> AudioError {
        AudioError::Device {
            device: self.settings.device.clone(),
            reason,
        }
    }

    fn stream_down_error(&self) -> AudioError {
        let last = self.shared.last_error.lock().map(|e| e.clone()).unwrap_or_default();
        self.device_error(format!(
            "stream lost ({last}); reopening in the background with back-off"
        ))
    }

    /// Fails if the stream was replaced or went down since `generation`.
    fn check_stream(&self, generation: u64) -> Result<(), AudioError> {
        if !self.shared.running.load(Ordering::Acquire) {
            return Err(self.stream_down_error());
        }
        if self.shared.generation.load(Ordering::Acquire) != generation {
            return Err(self.device_error("the stream restarted during the window".into()));
        }
        Ok(())
    }

    fn fell_behind(&self, lost: u64) -> AudioError {
        self.shared.ring_overruns.fetch_add(1, Ordering::Relaxed);
        self.shared.lost_frames.fetch_add(lost, Ordering::Relaxed);
        AudioError::Capture(format!(
            "{lost} frames of the window were overwritten before they were read (the capture started \
             too late or fell behind)"
        ))
    }
}

impl AudioSource for AlsaSource {
    /// Blocks until the window has been captured. Fails for this cycle, without blocking, while
    /// the stream is down; the supervisor keeps reopening it.
    fn capture(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError> {
        out.clear();
        if window.sample_rate != self.settings.sample_rate {
            return Err(AudioError::Capture(format!(
                "window asks for {} Hz but the device runs at {} Hz",
                window.sample_rate, self.settings.sample_rate
            )));
        }
        if window.frames > self.shared.ring.capacity_frames as usize {
            return Err(AudioError::Capture(format!(
                "a window of {} frames exceeds the ring of {} frames",
                window.frames, self.shared.ring.capacity_frames
            )));
        }
        let generation = self.shared.generation.load(Ordering::Acquire);
        self.check_stream(generation)?;
        let reopened = generation != self.seen_generation;
        self.seen_generation = generation;

        let fs = f64::from(self.settings.sample_rate);
        let frames = window.frames as u64;
        let deadline = Instant::now()
            + Duration::from_secs_f64((window.start_local_s - wall_clock_s()).max(0.0) + frames as f64 / fs)
            + STALL_TIMEOUT * 2;
        // The window's first frame, fixed once the chunk holding it has arrived (its anchor is then
        // the freshest estimate of that moment).
        let mut start: Option<u64> = None;
        let mut copied = 0u64;
        loop {
            self.check_stream(generation)?;
            let written = self.shared.ring.written.load(Ordering::Acquire);
            if start.is_none() {
                if let Some(anchor) = self.shared.anchor.read() {
                    let offset = ((window.start_local_s - anchor.time_s) * fs).round() as i64;
                    let first = anchor.frame as i64 + offset;
                    if first < written as i64 {
                        let oldest = written.saturating_sub(self.shared.ring.capacity_frames) as i64;
                        if first < oldest {
                            return Err(self.fell_behind((oldest - first) as u64));
                        }
                        start = Some(first as u64);
                    }
                }
            }
            if let Some(first) = start {
                let available = written.saturating_sub(first + copied).min(frames - copied);
                if available > 0 {
                    let from = first + copied;
                    if let Err(lost) = self.shared.ring.copy_into(from, from + available, out) {
                        out.clear();
                        return Err(self.fell_behind(lost));
                    }
                    copied += available;
                }
                if copied == frames {
                    break;
                }
            }
            if Instant::now() > deadline {
                return Err(self.device_error(format!("the window did not fill in time ({copied} of {frames} frames)")));
            }
            std::thread::sleep(self.wait_hint(window, start, copied, fs));
        }
        let s = &self.shared;
        Ok(CaptureReport {
            channels: usize::from(self.settings.channels),
            frames: window.frames,
            overruns: s.xruns.load(Ordering::Relaxed) + s.ring_overruns.load(Ordering::Relaxed),
            reopened,
        })
    }

    fn describe(&self) -> String {
        format!(
            "ALSA device `{}` via cpal 0.16 ({:?}, {} ch, {} Hz)",
            self.settings.device, self.settings.sample_format, self.settings.channels, self.settings.sample_rate
        )
    }
}

impl AlsaSource {
    /// How long to sleep before looking at the ring again: until the window opens, or until about
    /// the frames still missing have arrived; short enough to notice a failed stream.
    fn wait_hint(&self, window: &CaptureWindow, start: Option<u64>, copied: u64, fs: f64) -> Duration {
        let seconds = match start {
            None => window.start_local_s - wall_clock_s(),
            Some(_) => (window.frames as u64 - copied) as f64 / fs,
        };
        Duration::from_secs_f64(seconds.clamp(0.002, 0.05))
    }
}

impl Drop for AlsaSource {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.shared.wake.notify_all();
        if let Some(handle) = self.supervisor.take() {
            let _ = handle.join();
        }
    }
}

fn wall_clock_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// State shared by the data callback, the error callback, the supervisor and the consumer.
struct Shared {
    ring: Ring,
    anchor: Anchor,
    /// Streams opened so far; a window must not straddle two.
    generation: AtomicU64,
    running: AtomicBool,
    failed: AtomicBool,
    stop: AtomicBool,
    xruns: AtomicU64,
    ring_overruns: AtomicU64,
    lost_frames: AtomicU64,
    stream_errors: AtomicU64,
    last_error: Mutex<String>,
    wake: Condvar,
    wake_lock: Mutex<()>,
}

impl Shared {
    fn new(ring_frames: usize, channels: usize) -> Shared {
        Shared {
            ring: Ring::new(ring_frames, channels),
            anchor: Anchor::default(),
            generation: AtomicU64::new(0),
            running: AtomicBool::new(false),
            failed: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            xruns: AtomicU64::new(0),
            ring_overruns: AtomicU64::new(0),
            lost_frames: AtomicU64::new(0),
            stream_errors: AtomicU64::new(0),
            last_error: Mutex::new(String::new()),
            wake: Condvar::new(),
            wake_lock: Mutex::new(()),
        }
    }

    /// Called from cpal's error callback: marks the stream failed once per incident.
    fn stream_failed(&self, reason: String) {
        self.stream_errors.fetch_add(1, Ordering::Relaxed);
        if !self.failed.swap(true, Ordering::AcqRel) {
            if let Ok(mut last) = self.last_error.lock() {
                *last = reason;
            }
            self.wake.notify_all();
        }
    }

    /// Sleeps up to `timeout` or until woken; true if the source is being dropped.
    fn wait(&self, timeout: Duration) -> bool {
        if let Ok(guard) = self.wake_lock.lock() {
            let _ = self.wake.wait_timeout(guard, timeout);
        }
        self.stop.load(Ordering::Acquire)
    }
}

/// Single-producer ring of i32 full-scale samples that overwrites its oldest frames. Samples are
/// relaxed atomics, so a reader racing the writer reads stale or new values, never undefined
/// ones; `claimed` tells the reader afterwards whether anything it read may have been replaced.
struct Ring {
    samples: Box<[AtomicI32]>,
    channels: usize,
    capacity_frames: u64,
    /// Frames the producer has started writing.
    claimed: AtomicU64,
    /// Frames completely written.
    written: AtomicU64,
}

impl Ring {
    fn new(capacity_frames: usize, channels: usize) -> Ring {
        Ring {
            samples: (0..capacity_frames * channels).map(|_| AtomicI32::new(0)).collect(),
            channels,
            capacity_frames: capacity_frames as u64,
            claimed: AtomicU64::new(0),
            written: AtomicU64::new(0),
        }
    }

    /// Producer side (the data callback): appends whole frames; returns the first frame's index.
    fn push(&self, interleaved: impl ExactSizeIterator<Item = i32>) -> u64 {
        let first = self.written.load(Ordering::Relaxed);
        let frames = (interleaved.len() / self.channels) as u64;
        self.claimed.store(first + frames, Ordering::Relaxed);
        // Orders the claim before the sample stores, for the reader's check in `copy_into`.
        fence(Ordering::Release);
        let mut slot = ((first % self.capacity_frames) as usize) * self.channels;
        for sample in interleaved.take(frames as usize * self.channels) {
            self.samples[slot].store(sample, Ordering::Relaxed);
            slot += 1;
            if slot == self.samples.len() {
                slot = 0;
            }
        }
        self.written.store(first + frames, Ordering::Release);
        first
    }

    /// Consumer side: appends frames [from, to) (all written) scaled to [-1, 1]; `Err(lost)` if
    /// the producer overwrote any of them before or while they were read.
    fn copy_into(&self, from: u64, to: u64, out: &mut Vec<f32>) -> Result<(), u64> {
        let overwritten_before = |claimed: u64| claimed.saturating_sub(self.capacity_frames);
        let oldest = overwritten_before(self.claimed.load(Ordering::Acquire));
        if from < oldest {
            return Err(oldest - from);
        }
        for frame in from..to {
            let slot = ((frame % self.capacity_frames) as usize) * self.channels;
            out.extend(
                self.samples[slot..slot + self.channels]
                    .iter()
                    .map(|s| s.load(Ordering::Relaxed) as f32 * I32_SCALE),
            );
        }
        // Pairs with the producer's release fence: a sample store we saw implies we see its claim.
        fence(Ordering::Acquire);
        let oldest = overwritten_before(self.claimed.load(Ordering::Relaxed));
        if from < oldest {
            return Err(oldest - from);
        }
        Ok(())
    }
}

/// The wall-clock time of one frame, updated by the producer every chunk (a seqlock: the reader
/// retries if the writer was in the middle).
#[derive(Default)]
struct Anchor {
    seq: AtomicU64,
    frame: AtomicU64,
    time_bits: AtomicU64,
}

#[derive(Debug, Clone, Copy)]
struct AnchorValue {
    frame: u64,
    time_s: f64,
}

impl Anchor {
    fn write(&self, frame: u64, time_s: f64) {
        let seq = self.seq.load(Ordering::Relaxed);
        self.seq.store(seq + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        self.frame.store(frame, Ordering::Relaxed);
        self.time_bits.store(time_s.to_bits(), Ordering::Relaxed);
        self.seq.store(seq + 2, Ordering::Release);
    }

    /// None before the first chunk.
    fn read(&self) -> Option<AnchorValue> {
        loop {
            let before = self.seq.load(Ordering::Acquire);
            if before == 0 {
                return None;
            }
            let frame = self.frame.load(Ordering::Relaxed);
            let time_s = f64::from_bits(self.time_bits.load(Ordering::Relaxed));
            fence(Ordering::Acquire);
            if before % 2 == 0 && self.seq.load(Ordering::Relaxed) == before {
                return Some(AnchorValue { frame, time_s });
            }
            std::hint::spin_loop();
        }
    }
}

/// A sample type cpal delivers, widened to i32 full scale.
trait FullScale: cpal::SizedSample {
    fn full_scale(self) -> i32;
}

impl FullScale for i32 {
    fn full_scale(self) -> i32 {
        self
    }
}

impl FullScale for i16 {
    fn full_scale(self) -> i32 {
        i32::from(self) << 16
    }
}

impl FullScale for f32 {
    fn full_scale(self) -> i32 {
        // `as` saturates (and maps NaN to 0).
        (f64::from(self) * 2_147_483_648.0) as i32
    }
}

/// The supervisor thread: owns the cpal stream (which is not `Send`), reports the first open
/// through `ready`, then restarts the stream whenever it fails or stalls.
fn supervise(settings: &AlsaSettings, shared: &Arc<Shared>, ready: mpsc::SyncSender<Result<(), AudioError>>) {
    let mut stream = match open_stream(settings, shared) {
        Ok(stream) => stream,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _ = ready.send(Ok(()));
    let mut failures_in_row = 0u32;
    let mut opened_at = Instant::now();
    let mut progress = (shared.ring.written.load(Ordering::Acquire), Instant::now());
    loop {
        if shared.wait(WATCH_INTERVAL) {
            return;
        }
        let written = shared.ring.written.load(Ordering::Acquire);
        if written != progress.0 {
            progress = (written, Instant::now());
        }
        let stalled = progress.1.elapsed() > STALL_TIMEOUT;
        if !shared.failed.load(Ordering::Acquire) && !stalled {
            if opened_at.elapsed() > HEALTHY_RESET {
                failures_in_row = 0;
            }
            continue;
        }
        if stalled {
            if let Ok(mut last) = shared.last_error.lock() {
                *last = format!(
                    "no frames for {} s (stalled after an overrun?)",
                    STALL_TIMEOUT.as_secs_f64()
                );
            }
        }
        shared.running.store(false, Ordering::Release);
        shared.xruns.fetch_add(1, Ordering::Relaxed);
        let reason = shared.last_error.lock().map(|e| e.clone()).unwrap_or_default();
        log::warn!("ALSA capture on `{}` failed: {reason}; reopening", settings.device);
        drop(stream);
        stream = loop {
            let delay = reopen_delay(failures_in_row, settings.reopen_backoff_max);
            failures_in_row = failures_in_row.saturating_add(1);
            if shared.wait(delay) {
                return;
            }
            shared.failed.store(false, Ordering::Release);
            match open_stream(settings, shared) {
                Ok(stream) => break stream,
                Err(e) => {
                    log::warn!("reopening `{}` failed: {e}", settings.device);
                    if let Ok(mut last) = shared.last_error.lock() {
                        *last = e.to_string();
                    }
                }
            }
        };
        log::info!("ALSA capture on `{}` reopened", settings.device);
        opened_at = Instant::now();
        progress = (shared.ring.written.load(Ordering::Acquire), Instant::now());
    }
}

fn open_stream(settings: &AlsaSettings, shared: &Arc<Shared>) -> Result<cpal::Stream, AudioError> {
    let device_error = |reason: String| AudioError::Device {
        device: settings.device.clone(),
        reason,
    };
    let host = cpal::host_from_id(cpal::HostId::Alsa).map_err(|e| device_error(e.to_string()))?;
    let device = find_device(&host, &settings.device).map_err(device_error)?;
    let format = match settings.sample_format {
        SampleFormatChoice::S32 => cpal::SampleFormat::I32,
        SampleFormatChoice::S16 => cpal::SampleFormat::I16,
        SampleFormatChoice::F32 => cpal::SampleFormat::F32,
        SampleFormatChoice::Device => device
            .default_input_config()
            .map_err(|e| device_error(format!("cannot read its default format: {e}")))?
            .sample_format(),
    };
    let config = cpal::StreamConfig {
        channels: settings.channels,
        sample_rate: cpal::SampleRate(settings.sample_rate),
        buffer_size: match settings.buffer_frames {
            0 => cpal::BufferSize::Default,
            frames => cpal::BufferSize::Fixed(frames),
        },
    };
    let stream = match format {
        cpal::SampleFormat::I32 => build::<i32>(&device, &config, shared),
        cpal::SampleFormat::I16 => build::<i16>(&device, &config, shared),
        cpal::SampleFormat::F32 => build::<f32>(&device, &config, shared),
        other => return Err(device_error(format!("offers {other}, not s32, s16 or f32"))),
    }
    .map_err(|e| {
        device_error(format!(
            "cannot capture {} ch {format} at {} Hz (buffer {}): {e}",
            settings.channels, settings.sample_rate, settings.buffer_frames
        ))
    })?;
    shared.generation.fetch_add(1, Ordering::AcqRel);
    stream.play().map_err(|e| device_error(format!("cannot start: {e}")))?;
    shared.running.store(true, Ordering::Release);
    Ok(stream)
}

fn find_device(host: &cpal::Host, name: &str) -> Result<cpal::Device, String> {
    if name == "default" {
        return host
            .default_input_device()
            .ok_or_else(|| "ALSA has no default input device".to_string());
    }
    let mut seen = Vec::new();
    for device in host
        .input_devices()
        .map_err(|e| format!("cannot list capture devices: {e}"))?
    {
        let device_name = device.name().unwrap_or_default();
        if device_name == name {
            return Ok(device);
        }
        seen.push(device_name);
    }
    Err(format!(
        "no such capture device; cpal lists: {}",
        if seen.is_empty() {
            "none".to_string()
        } else {
            seen.join(", ")
        }
    ))
}

fn build<T: FullScale>(
    device: &cpal::Device,
    config: &cpal::StreamConfig,
    shared: &Arc<Shared>,
) -> Result<cpal::Stream, cpal::BuildStreamError> {
    let channels = usize::from(config.channels);
    let data_shared = Arc::clone(shared);
    let error_shared = Arc::clone(shared);
    device.build_input_stream(
        config,
        move |data: &[T], info: &cpal::InputCallbackInfo| {
            let now = wall_clock_s();
            let stamp = info.timestamp();
            let delay = stamp
                .callback
                .duration_since(&stamp.capture)
                .map_or(0.0, |d| d.as_secs_f64());
            let whole = data.len() - data.len() % channels;
            let first = data_shared.ring.push(data[..whole].iter().map(|&s| s.full_scale()));
            data_shared.anchor.write(first, now - delay);
        },
        move |err: cpal::StreamError| error_shared.stream_failed(err.to_string()),
        None,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scaled(v: i32) -> f32 {
        v as f32 * I32_SCALE
    }

    #[test]
    fn ring_returns_written_frames_and_detects_overwrites() {
        let ring = Ring::new(4, 2);
        assert_eq!(ring.push([1, -1, 2, -2, 3, -3].into_iter()), 0);
        let mut out = Vec::new();
        ring.copy_into(1, 3, &mut out).unwrap();
        assert_eq!(out, [scaled(2), scaled(-2), scaled(3), scaled(-3)]);

        // Three more frames wrap around and replace frame 0 and 1.
        assert_eq!(ring.push([4, -4, 5, -5, 6, -6].into_iter()), 3);
        out.clear();
        assert_eq!(ring.copy_into(0, 6, &mut out), Err(2));
        out.clear();
        ring.copy_into(2, 6, &mut out).unwrap();
        let left: Vec<f32> = out.iter().step_by(2).copied().collect();
        assert_eq!(left, [scaled(3), scaled(4), scaled(5), scaled(6)]);
    }

    #[test]
    fn samples_widen_to_i32_full_scale() {
        assert_eq!((-32768i16).full_scale(), i32::MIN);
        assert_eq!(16384i16.full_scale(), 1 << 30);
        assert_eq!(0.5f32.full_scale(), 1 << 30);
        assert_eq!(2.0f32.full_scale(), i32::MAX);
        assert_eq!(f32::NAN.full_scale(), 0);
        assert_eq!(scaled(i32::MIN), -1.0);
    }

    #[test]
    fn anchor_is_absent_until_written_then_reads_back() {
        let anchor = Anchor::default();
        assert!(anchor.read().is_none());
        anchor.write(4800, 1_700_000_000.25);
        let value = anchor.read().unwrap();
        assert_eq!((value.frame, value.time_s), (4800, 1_700_000_000.25));
    }
}
