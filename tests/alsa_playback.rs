//! End-to-end test of the transmitter's playback path (`fishloc transmit --play`): the real
//! [`run_transmitter`] plays through cpal's ALSA host into ALSA's `file` PCM plugin, and the
//! frames it writes must hold each speaker's localization chirp on that speaker's device channel,
//! one stagger (9600 frames) apart, and the command chirp on `commands.speaker`'s channel.
//!
//! The plugin's `null` slave has no clock: it takes any number of frames at once, so cpal would
//! produce them as fast as it can and every transmission would count as late. The plugin
//! therefore writes into a FIFO that this test drains at the real frame rate; the plugin's
//! blocking writes are the clock. The pipe and the stream's buffers sit between the stream's
//! frame count and the drain, so the assertions are about content (exact samples in place) and
//! only loosely about wall-clock timing.
//! ALSA is pointed at a config the test writes through `ALSA_CONFIG_PATH`; it reads that once
//! per process, so the tests share one config and FIFO and take turns.
#![cfg(feature = "alsa")]

use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use fishloc::config::{Config, DEFAULT_TOML};
use fishloc::core::command::command_chirp;
use fishloc::core::protocol::FinCommand;
use fishloc::core::signal::chirp::Chirp;
use fishloc::tools::transmit::playback::run_transmitter;
use fishloc::tools::transmit::{Command, CommandSource, ExtraChirp, Scheduled};

const FS: usize = 48_000;
const CHANNELS: usize = 4;
/// cpal opens the device with its default format, which for the `null` slave (every format
/// offered) is f32: 4 bytes a sample.
const BYTES_PER_FRAME: usize = CHANNELS * 4;
/// Device channel of each speaker (play order): deliberately not the identity.
const CHANNEL_MAP: [usize; 4] = [2, 0, 3, 1];
const PERIOD_S: f64 = 3.0;

struct Fixture {
    _dir: tempfile::TempDir,
    fifo: PathBuf,
}

fn fixture() -> MutexGuard<'static, Fixture> {
    static FIXTURE: OnceLock<Mutex<Fixture>> = OnceLock::new();
    let fixture = FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("out.fifo");
        let status = std::process::Command::new("mkfifo").arg(&fifo).status().unwrap();
        assert!(status.success(), "mkfifo failed");
        let conf = dir.path().join("asound.conf");
        std::fs::write(
            &conf,
            format!(
                "pcm.!default {{\n  type file\n  slave.pcm {{ type null }}\n  file \"{}\"\n  format \"raw\"\n}}\n",
                fifo.display()
            ),
        )
        .unwrap();
        std::env::set_var("ALSA_CONFIG_PATH", &conf);
        Mutex::new(Fixture { _dir: dir, fifo })
    });
    fixture.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn now_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_secs_f64()
}

fn config(speaker: usize) -> Config {
    let map = format!("{CHANNEL_MAP:?}");
    let text = DEFAULT_TOML
        .replace("period_s = 10.0", &format!("period_s = {PERIOD_S}"))
        .replace("channel_map = [0, 1, 2, 3]", &format!("channel_map = {map}"))
        .replace("speaker = 0", &format!("speaker = {speaker}"))
        // The single chirps alone: the recording is checked against them (bursts: src/tools/transmit).
        .replace("scheme = \"both\"", "scheme = \"chirps\"");
    let config = Config::from_toml_str(&text, "alsa_playback").unwrap();
    assert_eq!(config.schedule.period_s, PERIOD_S);
    assert_eq!(config.commands.speaker, speaker);
    assert_eq!(
        (config.transmit.device.as_str(), config.transmit.channels),
        ("default", 4)
    );
    config
}

/// What the plugin wrote, and the wall-clock time its first byte was drained.
struct Recording {
    bytes: Vec<u8>,
    first_byte_s: f64,
}

/// Drains the FIFO at the real frame rate until every writer has closed it.
fn start_drain(fifo: &std::path::Path) -> JoinHandle<Recording> {
    let fifo = fifo.to_path_buf();
    std::thread::spawn(move || {
        // Blocks until a writer (the test's keep-alive handle) opens the FIFO.
        let mut pipe = std::fs::File::open(&fifo).unwrap();
        let mut bytes = Vec::new();
        let mut chunk = vec![0u8; 480 * BYTES_PER_FRAME];
        let mut first: Option<(Instant, f64)> = None;
        loop {
            let n = pipe.read(&mut chunk).unwrap();
            if n == 0 {
                break; // every writer closed
            }
            let (t0, _) = *first.get_or_insert_with(|| (Instant::now(), now_s()));
            bytes.extend_from_slice(&chunk[..n]);
            let due = t0 + Duration::from_secs_f64((bytes.len() / BYTES_PER_FRAME) as f64 / FS as f64);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        Recording {
            bytes,
            first_byte_s: first.map_or(0.0, |(_, s)| s),
        }
    })
}

/// Runs one transmitter cycle into the FIFO and returns the frames, de-interleaved per device
/// channel.
fn play_one_cycle(config: &Config, commands: &CommandSource) -> (Vec<Vec<f32>>, f64) {
    let fixture = fixture();
    let drain = start_drain(&fixture.fifo);
    // Held open across the plugin's opens and closes (cpal opens the device to probe it), so the
    // drain sees end-of-file only once this is dropped after the cycle.
    let mut keep_alive = std::fs::OpenOptions::new().write(true).open(&fixture.fifo).unwrap();
    keep_alive.flush().unwrap();
    run_transmitter(config, commands, Some(1)).unwrap();
    drop(keep_alive);
    let recording = drain.join().unwrap();
    assert_eq!(recording.bytes.len() % BYTES_PER_FRAME, 0);
    let samples: Vec<f32> = recording
        .bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let channels = (0..CHANNELS)
        .map(|c| samples.iter().skip(c).step_by(CHANNELS).copied().collect())
        .collect();
    (channels, recording.first_byte_s)
}

/// Index of the largest |cross-correlation| of `signal` with `template`.
fn correlation_peak(signal: &[f32], template: &[f32]) -> usize {
    (0..=signal.len() - template.len())
        .map(|lag| {
            let dot: f64 = template
                .iter()
                .zip(&signal[lag..])
                .map(|(&t, &s)| f64::from(t) * f64::from(s))
                .sum();
            (lag, dot.abs())
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap()
        .0
}

/// Checks the recording holds exactly one transmission: each speaker's chirp on its device
/// channel, `extra` (if any) on its speaker's channel, silence elsewhere, starting near a period
/// boundary by the drain's clock.
fn assert_transmission(config: &Config, channels: &[Vec<f32>], first_byte_s: f64, extra: Option<&ExtraChirp>) {
    let chirp = Chirp::localization(&config.setup());
    let chirp = chirp.samples();
    let stagger = (config.sequence.stagger_s * FS as f64).round() as usize;
    let first_chirp = (config.sequence.first_chirp_s * FS as f64).round() as usize;
    assert_eq!(stagger, 9600);

    // Where speaker 0's chirp landed fixes the transmission's start frame.
    let ch0 = &channels[CHANNEL_MAP[0]];
    let speaker0_at = ch0
        .iter()
        .position(|&v| v != 0.0)
        .expect("speaker 0's channel is silent")
        - 1;
    let start = speaker0_at - first_chirp;

    for (speaker, &device_channel) in CHANNEL_MAP.iter().enumerate() {
        let samples = &channels[device_channel];
        let at = start + first_chirp + speaker * stagger;
        // The matched filter peaks where the chirp was scheduled (searched over +-1 stagger).
        let search = &samples[at - stagger / 2..(at + stagger / 2 + chirp.len()).min(samples.len())];
        assert_eq!(
            correlation_peak(search, chirp) + at - stagger / 2,
            at,
            "speaker {speaker}'s chirp is not on device channel {device_channel} at frame {at}"
        );
        // Sample-exact: f32 in, f32 out.
        assert_eq!(
            &samples[at..at + chirp.len()],
            chirp,
            "speaker {speaker} on channel {device_channel}"
        );
        let expected_nonzero = at..at + chirp.len();
        let extra_here = extra.filter(|e| e.channel == speaker).map(|e| {
            let from = start + (e.at_s * FS as f64).round() as usize;
            assert_eq!(
                &samples[from..from + e.chirp.samples().len()],
                e.chirp.samples(),
                "command chirp on speaker {speaker}'s channel {device_channel}"
            );
            from..from + e.chirp.samples().len()
        });
        for (n, &v) in samples.iter().enumerate() {
            if expected_nonzero.contains(&n) || extra_here.as_ref().is_some_and(|r| r.contains(&n)) {
                continue;
            }
            assert_eq!(v, 0.0, "device channel {device_channel} not silent at frame {n}");
        }
    }

    // The transmission was scheduled at a period boundary; the drain shows it leaving about then,
    // late by at most what the pipe and the stream's buffers hold.
    let drained_s = first_byte_s + start as f64 / FS as f64;
    let boundary_s = (drained_s / PERIOD_S).round() * PERIOD_S;
    let late_s = drained_s - boundary_s;
    eprintln!("transmission start drained {late_s:+.3} s from the period boundary (frame {start})");
    assert!(
        (-0.05..0.5).contains(&late_s),
        "transmission left {late_s:+.3} s off its period"
    );
}

#[test]
fn sequence_plays_each_chirp_on_its_speakers_channel() {
    let config = config(0);
    let (channels, first_byte_s) = play_one_cycle(&config, &CommandSource::Nothing);
    assert_transmission(&config, &channels, first_byte_s, None);
}

#[test]
fn left_command_chirp_plays_on_the_command_speakers_channel() {
    let config = config(1);
    let (channels, first_byte_s) = play_one_cycle(&config, &CommandSource::Every(Scheduled::Chirp(Command::Left)));
    let extra = ExtraChirp {
        chirp: command_chirp(&config.setup(), FinCommand::Left),
        channel: 1,
        at_s: config.commands.at_s,
    };
    assert_transmission(&config, &channels, first_byte_s, Some(&extra));
}
