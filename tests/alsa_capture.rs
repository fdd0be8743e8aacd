//! End-to-end test of the cpal capture path: ALSA's `file` PCM plugin reads its `infile` (a FIFO
//! this test feeds at the real sample rate, since the `null` slave has no clock of its own), and
//! [`AlsaSource`] must deliver a window of exactly those samples, at the right time.
//! ALSA is pointed at a config the test writes through `ALSA_CONFIG_PATH`. `fishloc check
//! --record` is run through the same plugin, on the simulated tank's sound.
#![cfg(feature = "alsa")]

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use fishloc::config::SampleFormatChoice;
use fishloc::core::signal::chirp::Chirp;
use fishloc::robot::audio::alsa::{AlsaSettings, AlsaSource};
use fishloc::robot::audio::{AudioError, AudioSource, CaptureWindow};

const FS: u32 = 48_000;
/// Frames per FIFO write and ALSA buffer: 10 ms, 3840 bytes of S32 stereo -- below PIPE_BUF, so
/// every write reaches the plugin's read whole.
const CHUNK: usize = 480;
/// Where the chirp sits in the fed stream (frames).
const CHIRP_AT: u64 = 48_000;

struct Fixture {
    _dir: tempfile::TempDir,
    fifo: PathBuf,
}

/// ALSA reads its configuration once per process, so every test shares one; the tests take
/// turns because they share its FIFO.
fn fixture() -> MutexGuard<'static, Fixture> {
    static FIXTURE: OnceLock<Mutex<Fixture>> = OnceLock::new();
    let fixture = FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("mic.fifo");
        let status = std::process::Command::new("mkfifo").arg(&fifo).status().unwrap();
        assert!(status.success(), "mkfifo failed");
        let conf = dir.path().join("asound.conf");
        std::fs::write(
            &conf,
            format!(
                "pcm.!default {{\n  type file\n  slave.pcm {{ type null }}\n  file \"/dev/null\"\n  \
                 infile \"{}\"\n  format \"raw\"\n}}\n",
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

/// The fed stream: the left slot carries a 24-bit sample left-justified in 32 bits as the
/// ICS43434 sends it -- a localization chirp at `CHIRP_AT`, a quiet ramp elsewhere -- and the
/// right slot carries the frame's own index, so position and continuity can be read back.
fn fed_frame(index: u64, chirp: &[f32]) -> [i32; 2] {
    let offset = index.wrapping_sub(CHIRP_AT) as usize;
    let level = if offset < chirp.len() {
        f64::from(chirp[offset]) * 0.5
    } else {
        ((index % 1000) as f64 - 500.0) / 50_000.0
    };
    let s24 = (level * 8_388_607.0).round() as i32;
    [s24 << 8, index as i32]
}

/// How far behind real time (s) the feeder wrote each chunk: on a loaded machine it is
/// descheduled now and then, and the frames it writes late reach ALSA late.
type Lateness = Arc<Mutex<Vec<f64>>>;

/// Feeds the FIFO in real time from a thread with the frames `frame` gives by index; returns when
/// the feed started (wall clock), a flag that stops it and each chunk's lateness. The thread ends
/// by itself when the reader closes the FIFO.
fn start_feeder(
    fifo: &Path,
    frame: impl Fn(u64) -> [i32; 2] + Send + 'static,
) -> (mpsc::Receiver<f64>, Arc<AtomicBool>, Lateness) {
    let (started_tx, started_rx) = mpsc::channel();
    let stop = Arc::new(AtomicBool::new(false));
    let lateness: Lateness = Arc::default();
    let fifo = fifo.to_path_buf();
    let stop_feeding = Arc::clone(&stop);
    let chunk_lateness = Arc::clone(&lateness);
    std::thread::spawn(move || {
        // Blocks until the ALSA plugin opens the FIFO for reading.
        let mut pipe = std::fs::OpenOptions::new().write(true).open(&fifo).unwrap();
        let t0 = Instant::now();
        started_tx.send(now_s()).unwrap();
        let mut bytes = Vec::with_capacity(CHUNK * 8);
        for chunk in 0u64.. {
            if stop_feeding.load(Ordering::Relaxed) {
                return;
            }
            bytes.clear();
            for index in chunk * CHUNK as u64..(chunk + 1) * CHUNK as u64 {
                for v in frame(index) {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
            }
            if pipe.write_all(&bytes).is_err() {
                return; // the reader closed the FIFO
            }
            let written = t0.elapsed().as_secs_f64();
            let on_time = chunk as f64 * CHUNK as f64 / f64::from(FS);
            chunk_lateness.lock().unwrap().push((written - on_time).max(0.0));
            let due = t0 + Duration::from_secs_f64((chunk + 1) as f64 * CHUNK as f64 / f64::from(FS));
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
    });
    (started_rx, stop, lateness)
}

fn settings(device: &str) -> AlsaSettings {
    AlsaSettings {
        device: device.into(),
        channels: 2,
        sample_rate: FS,
        sample_format: SampleFormatChoice::S32,
        buffer_frames: CHUNK as u32,
        ring_frames: 2 * FS as usize,
        reopen_backoff_max: Duration::from_secs(1),
    }
}

#[test]
fn file_plugin_samples_arrive_exactly_and_in_place() {
    let fixture = fixture();
    let chirp = Chirp::sweep(
        fishloc::core::signal::chirp::Sweep::Exponential,
        4500.0,
        8500.0,
        0.010,
        f64::from(FS),
    )
    .samples()
    .to_vec();
    let fed = chirp.clone();
    let (started, stop, lateness) = start_feeder(&fixture.fifo, move |index| fed_frame(index, &fed));
    let mut source = AlsaSource::open(settings("default")).unwrap();
    let t0 = started.recv_timeout(Duration::from_secs(5)).unwrap();
    assert!(source.describe().contains("default"));

    // Two windows, the first around the chirp at 1.0 s into the feed.
    let mut out = Vec::new();
    let mut firsts = Vec::new();
    for (start_after_s, frames) in [(0.9, 12_000), (1.5, 24_000)] {
        let window = CaptureWindow {
            start_local_s: t0 + start_after_s,
            frames,
            sample_rate: FS,
        };
        let report = source.capture(&window, &mut out).unwrap();
        assert_eq!((report.channels, report.frames, report.overruns), (2, frames, 0));
        assert!(!report.reopened);
        assert_eq!(out.len(), 2 * frames);

        let index_of = |frame: &[f32]| (f64::from(frame[1]) * 2_147_483_648.0) as u64;
        let first = index_of(&out[..2]);
        for (k, frame) in out.chunks_exact(2).enumerate() {
            let index = first + k as u64;
            assert_eq!(index_of(frame), index, "frame {k}: the window is not contiguous");
            let expected = fed_frame(index, &chirp)[0] as f32 / 2_147_483_648.0;
            assert_eq!(frame[0], expected, "frame {k} (fed frame {index}) changed on the way");
        }
        // Placed by the wall clock (about 0.2 ms off on an idle machine) to within scheduling
        // latency, counted from when the feeder actually wrote the frames: the window's first
        // frame is one written around its start time, between the last chunk written
        // `AROUND_S` before it and the first written `AROUND_S` after, give or take `AROUND_S`.
        // (A feeder 0.3 s late writes the frames due then, not those of the start's own index.)
        const AROUND_S: f64 = 0.02;
        let late = lateness.lock().unwrap();
        let written_s = |j: usize| (j * CHUNK) as f64 / f64::from(FS) + late[j];
        let before = (0..late.len())
            .rev()
            .find(|&j| written_s(j) <= start_after_s - AROUND_S)
            .unwrap_or(0);
        let after = (0..late.len())
            .find(|&j| written_s(j) >= start_after_s + AROUND_S)
            .unwrap_or(late.len());
        let slack = AROUND_S * f64::from(FS);
        let (lo, hi) = ((before * CHUNK) as f64 - slack, ((after + 1) * CHUNK) as f64 + slack);
        assert!(
            (lo..=hi).contains(&(first as f64)),
            "window starts at fed frame {first}, outside {lo}..{hi} (chunks {before}..{after} were written \
             around its start, {:.1} / {:.1} ms late)",
            late.get(before).map_or(0.0, |l| l * 1e3),
            late.get(after).map_or(0.0, |l| l * 1e3)
        );
        drop(late);
        firsts.push(first);
    }
    // The first window holds the whole chirp, at the offset its time says.
    let chirp_offset = (CHIRP_AT - firsts[0]) as usize;
    assert!(chirp_offset + chirp.len() < 12_000);
    assert_eq!(source.stats().lost_frames, 0);

    drop(source);
    stop.store(true, Ordering::Relaxed);
}

#[test]
fn missing_device_is_named() {
    let fixture = fixture();
    // Enumeration opens `default`, whose FIFO must have a writer for the open not to block.
    let _writer = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&fixture.fifo)
        .unwrap();
    let e = match AlsaSource::open(settings("fishloc-no-such-card")) {
        Err(e) => e,
        Ok(_) => panic!("a nonexistent device opened"),
    };
    assert!(
        matches!(&e, AudioError::Device { device, .. } if device == "fishloc-no-such-card"),
        "{e}"
    );
    assert!(e.to_string().contains("fishloc-no-such-card"), "{e}");
}

/// On 32-bit ARM glibc, ALSA's two timespec calls (cpal makes them for every capture chunk) must
/// write the caller's 8-byte timespec and nothing past it, whichever `time_t` the libasound it
/// runs on has: build-arm.sh runs this against bookworm's libasound2 and trixie's
/// libasound2t64 (see src/robot/audio/alsa_time64.rs: these names bind to the binary's own
/// definitions). Called straight, trixie's library writes 16 bytes here. A freshly allocated
/// status holds zero timestamps.
#[cfg(all(target_arch = "arm", target_env = "gnu"))]
#[test]
fn alsa_timespec_calls_write_the_callers_timespec_and_no_more() {
    use std::ffi::{c_int, c_void};
    extern "C" {
        fn snd_pcm_status_malloc(status: *mut *mut c_void) -> c_int;
        fn snd_pcm_status_free(status: *mut c_void);
        fn snd_pcm_status_get_htstamp(status: *const c_void, timestamp: *mut c_void);
        fn snd_pcm_status_get_trigger_htstamp(status: *const c_void, timestamp: *mut c_void);
    }
    #[repr(C, align(8))]
    struct Slot([u8; 16]);
    const UNTOUCHED: u8 = 0xa5;

    let mut status = std::ptr::null_mut();
    assert_eq!(unsafe { snd_pcm_status_malloc(&mut status) }, 0);
    let calls: [(&str, unsafe extern "C" fn(*const c_void, *mut c_void)); 2] = [
        ("snd_pcm_status_get_htstamp", snd_pcm_status_get_htstamp),
        ("snd_pcm_status_get_trigger_htstamp", snd_pcm_status_get_trigger_htstamp),
    ];
    for (name, call) in calls {
        let mut slot = Slot([UNTOUCHED; 16]);
        unsafe { call(status, slot.0.as_mut_ptr().cast()) };
        assert_eq!(
            slot.0[..8],
            [0; 8],
            "{name}: the timespec is not the status's zero time"
        );
        assert_eq!(
            slot.0[8..],
            [UNTOUCHED; 8],
            "{name} wrote past the caller's 8-byte timespec"
        );
    }
    unsafe { snd_pcm_status_free(status) };
}

/// `fishloc check --record` hears what the microphone hears: the simulated tank's recording, fed
/// round and round at the real rate (a transmission every 2.5 s) as 24-bit samples in S32 frames;
/// 3.5 s recorded from wherever the feed is then hold a whole sequence somewhere, which the
/// whole-window search finds. `--save` keeps the frames, and checking the saved file reports the
/// same chirps.
#[test]
fn check_record_reports_the_chirps_fed_through_the_file_plugin() {
    use fishloc::config::Config;
    use fishloc::sim::tank::{Scenario, TankSimulator};
    let fixture = fixture();
    let receiver = [0.5, -0.8, 1.3];
    let config = Config::default();
    let mut heard = Vec::new();
    let scenario = Scenario {
        snr_db: 30.0,
        seed: 5,
        ..Scenario::at(receiver)
    };
    TankSimulator::new(&config.setup())
        .render(&scenario, &mut heard)
        .unwrap();
    let period = heard.len() as u64;
    let (_started, stop, _) = start_feeder(&fixture.fifo, move |index| {
        let s24 = (f64::from(heard[(index % period) as usize]) * 8_388_607.0).round() as i32;
        [s24 << 8, 0]
    });
    let dir = tempfile::tempdir().unwrap();
    let saved = dir.path().join("saved.wav");
    // ALSA reads the FIFO a buffer at a time: one write's worth, so every read is whole.
    let toml = dir.path().join("fishloc.toml");
    let text = fishloc::config::DEFAULT_TOML.replace("buffer_frames = 9600", &format!("buffer_frames = {CHUNK}"));
    std::fs::write(&toml, text).unwrap();
    let out = common::fishloc()
        .args(["check", "--record", "--seconds", "3.5", "--json", "--config"])
        .arg(&toml)
        .arg("--save")
        .arg(&saved)
        .output()
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(report["source"].as_str().unwrap().contains("`default`"), "{report}");
    assert_eq!(report["seconds"], 3.5, "{report}");
    assert_eq!(report["advice"]["verdict"], "fine", "{report}");
    assert_eq!(report["level"]["clipped_samples"], 0, "{report}");
    let peak = report["level"]["peak_dbfs"].as_f64().unwrap();
    let expected_peak = 20.0 * f64::from(heard_peak(&config, &scenario)).log10();
    assert!(
        (peak - expected_peak).abs() < 0.2,
        "peak {peak} dBFS, fed {expected_peak}: {report}"
    );
    assert_eq!(report["fix"]["status"], "fix", "{report}");
    let fix = report["fix"]["position_m"].as_array().unwrap();
    let error = fix
        .iter()
        .zip(receiver)
        .map(|(f, t)| (f.as_f64().unwrap() - t).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(error < 0.1, "{error} m off: {report}");

    let again = common::fishloc()
        .args(["check", "--json", "--config"])
        .arg(&toml)
        .arg(&saved)
        .output()
        .unwrap();
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    let again: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(again["chirps"], report["chirps"]);
    assert_eq!(again["level"], report["level"]);
}

/// The largest magnitude of the simulated recording, as it reaches the FIFO (24 bits).
fn heard_peak(config: &fishloc::config::Config, scenario: &fishloc::sim::tank::Scenario) -> f32 {
    let mut heard = Vec::new();
    fishloc::sim::tank::TankSimulator::new(&config.setup())
        .render(scenario, &mut heard)
        .unwrap();
    heard.iter().fold(0.0f32, |m, v| m.max(v.abs()))
}
