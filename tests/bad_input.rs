//! Bad input table: every row feeds the real `fishloc locate` binary a WAV file (or config) the
//! test writes, and asserts the exact class of answer: a clear error (non-zero exit, the file or
//! key named on stderr, no record) or a `no_signal` / `rejected` record with its reason code (and
//! no position). Nothing may panic, hang or yield a fix, but for the rows that expect one (a
//! knock between chirps, chirps clipping lightly), whose truth the test knows. docs/RELIABILITY.md shows the same
//! table with what the user sees; `cargo test --test bad_input -- --nocapture` prints it.

mod common;

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use fishloc::config::DEFAULT_TOML;
use fishloc::io::wav::{self, OutputFormat};

/// A debug build locates one 2.5 s window in about a second; anything near this is a hang.
const DEADLINE: Duration = Duration::from_secs(120);
const RATE: u32 = 48_000;
const WINDOW: usize = 120_000;

/// What the user must see.
#[derive(Debug)]
enum Expect {
    /// Non-zero exit, no record on stdout, stderr naming `names` (the file or key) and `says`.
    Error { names: &'static str, says: &'static str },
    /// Exit 0 and one record with this status and reason code, and no position.
    Record {
        status: &'static str,
        reason_code: &'static str,
    },
    /// The control row: a fix, its clipped samples counted in the record.
    FixFlaggedClipped,
    /// A fix from chirps some of which clipped lightly: the record names them (each used), and
    /// the fix is within 3 times its reported 95 % error of `truth_m`.
    FixWithClippedChirps { truth_m: [f64; 3] },
}

struct Row {
    input: &'static str,
    config: Option<PathBuf>,
    recording: PathBuf,
    expect: Expect,
}

struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

/// Runs the binary with a deadline: a hang fails the row instead of stalling the suite.
fn run(args: &[&std::ffi::OsStr]) -> Run {
    let mut child = common::fishloc()
        .args(args)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (mut out, mut err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    let out_reader = std::thread::spawn(move || {
        let mut s = String::new();
        out.read_to_string(&mut s).unwrap();
        s
    });
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        err.read_to_string(&mut s).unwrap();
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > DEADLINE {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("fishloc {args:?} did not finish within {DEADLINE:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Run {
        code: status.code(),
        stdout: out_reader.join().unwrap(),
        stderr: err_reader.join().unwrap(),
    }
}

fn simulate(dir: &Path, name: &str, config: Option<&Path>, extra: &[&str]) -> PathBuf {
    let output = dir.join(name);
    let mut args: Vec<std::ffi::OsString> = vec!["simulate".into()];
    if let Some(c) = config {
        args.extend(["--config".into(), c.as_os_str().to_owned()]);
    }
    args.extend(extra.iter().map(Into::into));
    args.extend(["--output".into(), output.as_os_str().to_owned()]);
    let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    let r = run(&refs);
    assert_eq!(r.code, Some(0), "simulate {extra:?}: {}", r.stderr);
    output
}

/// A WAV file with a hand-written header: `format_tag` 1 = integer PCM, 3 = IEEE float.
/// `promised_bytes` is what the data chunk header claims; `data` is what follows.
fn raw_wav(format_tag: u16, channels: u16, rate: u32, bits: u16, promised_bytes: u32, data: &[u8]) -> Vec<u8> {
    let block_align = channels * bits / 8;
    let mut v = Vec::new();
    v.extend_from_slice(b"RIFF");
    v.extend_from_slice(&(36 + promised_bytes).to_le_bytes());
    v.extend_from_slice(b"WAVEfmt ");
    v.extend_from_slice(&16u32.to_le_bytes());
    v.extend_from_slice(&format_tag.to_le_bytes());
    v.extend_from_slice(&channels.to_le_bytes());
    v.extend_from_slice(&rate.to_le_bytes());
    v.extend_from_slice(&(rate * u32::from(block_align)).to_le_bytes());
    v.extend_from_slice(&block_align.to_le_bytes());
    v.extend_from_slice(&bits.to_le_bytes());
    v.extend_from_slice(b"data");
    v.extend_from_slice(&promised_bytes.to_le_bytes());
    v.extend_from_slice(data);
    v
}

fn s16_bytes(samples: impl Iterator<Item = f32>) -> Vec<u8> {
    samples
        .flat_map(|v| ((v.clamp(-1.0, 1.0) * 32767.0).round() as i16).to_le_bytes())
        .collect()
}

/// Uniform noise in [-amplitude, amplitude], from a fixed-seed LCG.
fn noise(n: usize, amplitude: f32) -> impl Iterator<Item = f32> {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    (0..n).map(move |_| {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * amplitude
    })
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn config_file(dir: &Path, name: &str, text: String) -> PathBuf {
    assert_ne!(text, DEFAULT_TOML, "{name}: the edit did not apply");
    write(dir, name, text.as_bytes())
}

/// A simulated clean recording (mono, f32) scaled by `gain` and written as 16-bit, clamped at
/// full scale (`write_mono` clamps): a clipped, square-ish chirp sequence.
fn scaled_copy(dir: &Path, clean: &Path, name: &str, gain: f32) -> PathBuf {
    let audio = wav::read(clean).unwrap();
    let out = dir.join(name);
    let scaled: Vec<f32> = audio.interleaved.iter().map(|v| v * gain).collect();
    wav::write_mono(&out, &scaled, RATE, OutputFormat::S16).unwrap();
    out
}

fn rows(dir: &Path) -> Vec<Row> {
    let box_tank = config_file(
        dir,
        "box-tank.toml",
        DEFAULT_TOML
            .replace("shape = \"cylinder\"", "shape = \"box\"")
            .replace("radius_m = 3.65\ndepth_m = 2.7", "size_m = [12.0, 12.0, 3.0]"),
    );
    let clean = simulate(
        dir,
        "clean.wav",
        None,
        &["--position", "0.77,-0.77,1.87", "--format", "f32"],
    );
    let mut knock = wav::read(&clean).unwrap().interleaved;
    // Full-scale clicks at 0.1 s, long before the first chirp can arrive.
    knock[4800..4810].fill(1.0);
    let knock_path = dir.join("knock.wav");
    wav::write_mono(&knock_path, &knock, RATE, OutputFormat::S16).unwrap();

    let good = s16_bytes(noise(WINDOW, 0.01));
    let row = |input, recording, expect| Row {
        input,
        config: None,
        recording,
        expect,
    };
    let error = |names, says| Expect::Error { names, says };
    // One bad `[depth]` value: the template's text `from` made `to`, in the file `name`.
    let depth = |input, name: &'static str, (from, to): (&str, &str), says| Row {
        input,
        config: Some(config_file(dir, name, DEFAULT_TOML.replacen(from, to, 1))),
        recording: clean.clone(),
        expect: Expect::Error { names: name, says },
    };
    // One bad `[nmea]` value, likewise.
    let nmea = |input, name: &'static str, (from, to): (&str, &str), says| Row {
        input,
        config: Some(config_file(dir, name, DEFAULT_TOML.replacen(from, to, 1))),
        recording: clean.clone(),
        expect: Expect::Error { names: name, says },
    };
    let record = |status, reason_code| Expect::Record { status, reason_code };
    vec![
        row(
            "empty file",
            write(dir, "empty.wav", b""),
            error("empty.wav", "file ends inside the header"),
        ),
        row(
            "header only (data chunk of 0 bytes)",
            write(dir, "header-only.wav", &raw_wav(1, 1, RATE, 16, 0, &[])),
            error("header-only.wav", "no audio frames"),
        ),
        row(
            "truncated data (header promises 2.5 s, 1 s present)",
            write(
                dir,
                "truncated.wav",
                &raw_wav(1, 1, RATE, 16, 2 * WINDOW as u32, &good[..2 * RATE as usize]),
            ),
            error("truncated.wav", "truncated: the header promises 120000 samples"),
        ),
        row(
            "wrong sample rate (44.1 kHz)",
            write(dir, "44k.wav", &raw_wav(1, 1, 44_100, 16, good.len() as u32, &good)),
            error(
                "44k.wav",
                "sample rate is 44100 Hz but the configuration expects 48000 Hz",
            ),
        ),
        row(
            "8-bit PCM",
            write(dir, "8bit.wav", &raw_wav(1, 1, RATE, 8, 1000, &[128; 1000])),
            error("8bit.wav", "unsupported sample format: 8-bit Int"),
        ),
        row(
            "64-bit float",
            write(dir, "f64.wav", &raw_wav(3, 1, RATE, 64, 8000, &[0; 8000])),
            error("f64.wav", "unsupported sample format"),
        ),
        row(
            "1000 channels (noise, 1000 frames)",
            write(
                dir,
                "1000ch.wav",
                &raw_wav(1, 1000, RATE, 16, 2_000_000, &s16_bytes(noise(1_000_000, 0.01))),
            ),
            record("no_signal", "no_chirp"),
        ),
        row(
            "all-zero samples",
            write(
                dir,
                "zeros.wav",
                &raw_wav(1, 1, RATE, 16, 2 * WINDOW as u32, &vec![0; 2 * WINDOW]),
            ),
            record("no_signal", "silent"),
        ),
        row(
            "full-scale clipping (sequence x1000, clamped)",
            scaled_copy(dir, &clean, "clipped.wav", 1000.0),
            record("rejected", "clipped"),
        ),
        row(
            "chirps just clipping (sequence x40)",
            scaled_copy(dir, &clean, "clipped-peaks.wav", 40.0),
            record("rejected", "clipped"),
        ),
        row(
            "chirps clipping lightly (sequence x4)",
            scaled_copy(dir, &clean, "clipped-lightly.wav", 4.0),
            Expect::FixWithClippedChirps {
                truth_m: [0.77, -0.77, 1.87],
            },
        ),
        row(
            "control: a full-scale knock between chirps",
            knock_path,
            Expect::FixFlaggedClipped,
        ),
        row(
            "DC only (0.5 full scale)",
            write(
                dir,
                "dc.wav",
                &raw_wav(
                    1,
                    1,
                    RATE,
                    16,
                    2 * WINDOW as u32,
                    &s16_bytes(std::iter::repeat_n(0.5, WINDOW)),
                ),
            ),
            record("no_signal", "silent"),
        ),
        row(
            "white noise",
            write(dir, "noise.wav", &raw_wav(1, 1, RATE, 16, good.len() as u32, &good)),
            record("no_signal", "no_chirp"),
        ),
        row(
            "a single speaker only (simulate --silent 1 --silent 2 --silent 3)",
            simulate(
                dir,
                "single.wav",
                None,
                &[
                    "--position",
                    "0.77,-0.77,1.87",
                    "--silent",
                    "1",
                    "--silent",
                    "2",
                    "--silent",
                    "3",
                ],
            ),
            record("rejected", "ambiguous_sequence"),
        ),
        Row {
            input: "speakers coincident (config: S4 at S2's position)",
            config: Some(config_file(
                dir,
                "coincident.toml",
                DEFAULT_TOML.replace("[3.42, 0.0, 1.5494]", "[-2.42, 2.42, 2.0]"),
            )),
            recording: clean.clone(),
            expect: error(
                "coincident.toml",
                "key `speakers[3].position_m`: coincides with speakers[1]",
            ),
        },
        row(
            "a position outside the tank (simulated at (0, 4.2, 1) in a 12 m box)",
            simulate(dir, "outside.wav", Some(&box_tank), &["--position", "0.0,4.2,1.0"]),
            record("rejected", "outside_tank"),
        ),
        Row {
            input: "config with NaN (sound_speed_m_s = nan)",
            config: Some(config_file(
                dir,
                "nan.toml",
                DEFAULT_TOML.replace("sound_speed_m_s = 1480.0", "sound_speed_m_s = nan"),
            )),
            recording: clean.clone(),
            expect: error(
                "nan.toml",
                "key `sound_speed_m_s`: NaN must be a positive finite number",
            ),
        },
        Row {
            input: "config with a missing key (solver.gdop_limit)",
            config: Some(config_file(
                dir,
                "missing.toml",
                DEFAULT_TOML.replace("gdop_limit = 20.0", ""),
            )),
            recording: clean.clone(),
            expect: error("missing.toml", "missing field `gdop_limit`"),
        },
        Row {
            input: "config with an unknown fin output (fins.output = \"pwm\")",
            config: Some(config_file(
                dir,
                "output.toml",
                DEFAULT_TOML.replace("output = \"gpio\"", "output = \"pwm\""),
            )),
            recording: clean.clone(),
            expect: error(
                "output.toml",
                "unknown variant `pwm`, expected one of `gpio`, `simulated`, `logged`",
            ),
        },
        Row {
            input: "config that never searches (acquisition.lost_after_cycles = 0)",
            config: Some(config_file(
                dir,
                "lost.toml",
                DEFAULT_TOML.replace("lost_after_cycles = 3", "lost_after_cycles = 0"),
            )),
            recording: clean.clone(),
            expect: error(
                "lost.toml",
                "key `acquisition.lost_after_cycles`: 0 must be between 1 and 8640 cycles",
            ),
        },
        Row {
            input: "config whose tracking gate passes everything (tracking.gate_probability = 1)",
            config: Some(config_file(
                dir,
                "gate.toml",
                DEFAULT_TOML.replace("gate_probability = 0.999", "gate_probability = 1.0"),
            )),
            recording: clean.clone(),
            expect: error(
                "gate.toml",
                "key `tracking.gate_probability`: 1 must lie strictly between 0.5 and 1",
            ),
        },
        Row {
            input: "config that never restarts the track (tracking.reinit_after = 0)",
            config: Some(config_file(
                dir,
                "reinit.toml",
                DEFAULT_TOML.replace("reinit_after = 2", "reinit_after = 0"),
            )),
            recording: clean.clone(),
            expect: error(
                "reinit.toml",
                "key `tracking.reinit_after`: 0 must be between 1 and 100 cycles",
            ),
        },
        Row {
            input: "config with the retired [drift] section",
            config: Some(config_file(
                dir,
                "drift.toml",
                DEFAULT_TOML.replace(
                    "[acquisition]\n",
                    "[drift]\nwindow = 30\nreinit_after = 3\n\n[acquisition]\n",
                ),
            )),
            recording: clean.clone(),
            expect: error(
                "drift.toml",
                "key `drift`: the [drift] section is gone: the receiver clock is now kept by the tracking filter",
            ),
        },
        Row {
            input: "config whose search window overflows the buffers (schedule.period_s = 90)",
            config: Some(config_file(
                dir,
                "search.toml",
                DEFAULT_TOML
                    .replace("period_s = 10.0", "period_s = 90.0")
                    .replace("watchdog_s = 30.0", "watchdog_s = 95.0"),
            )),
            recording: clean.clone(),
            expect: error("search.toml", "makes a search window (period + capture.window_s)"),
        },
        Row {
            input: "config whose watchdog would trip during a search (fins.watchdog_s = 20)",
            config: Some(config_file(
                dir,
                "watchdog.toml",
                DEFAULT_TOML.replace("watchdog_s = 30.0", "watchdog_s = 20.0"),
            )),
            recording: clean.clone(),
            expect: error(
                "watchdog.toml",
                "key `fins.watchdog_s`: 20 s must exceed the longest cycle, 22.5 s",
            ),
        },
        Row {
            input: "[chrony] socket a relative path",
            config: Some(config_file(
                dir,
                "chrony-relative.toml",
                format!("{DEFAULT_TOML}\n[chrony]\nsocket = \"chrony.fishloc.sock\"\nmax_sigma_s = 0.0001\n"),
            )),
            recording: clean.clone(),
            expect: error(
                "chrony-relative.toml",
                "key `chrony.socket`: `chrony.fishloc.sock` is not an absolute path",
            ),
        },
        Row {
            input: "[chrony] max_sigma_s beyond 10 ms (1.0)",
            config: Some(config_file(
                dir,
                "chrony-sigma.toml",
                format!("{DEFAULT_TOML}\n[chrony]\nsocket = \"/run/chrony.fishloc.sock\"\nmax_sigma_s = 1.0\n"),
            )),
            recording: clean.clone(),
            expect: error("chrony-sigma.toml", "key `chrony.max_sigma_s`: 1 s is above 0.01 s"),
        },
        Row {
            input: "config with a negative lost count (acquisition.lost_after_cycles = -1)",
            config: Some(config_file(
                dir,
                "lost-negative.toml",
                DEFAULT_TOML.replace("lost_after_cycles = 3", "lost_after_cycles = -1"),
            )),
            recording: clean.clone(),
            expect: error("lost-negative.toml", "lost_after_cycles"),
        },
        Row {
            input: "config naming the microphone by an ALSA PCM string (audio.device = \"plughw:CARD=x,DEV=0\")",
            config: Some(config_file(
                dir,
                "audio-pcm-string.toml",
                DEFAULT_TOML.replacen(
                    "device = \"default\"",
                    "device = \"plughw:CARD=sndrpii2scard,DEV=0\"",
                    1,
                ),
            )),
            recording: clean.clone(),
            expect: error("audio-pcm-string.toml", "audio.device"),
        },
        Row {
            input: "config with a robot id that is the broadcast address (commands.burst.robot_id = 63)",
            config: Some(config_file(
                dir,
                "robot-id.toml",
                DEFAULT_TOML.replace("robot_id = 0", "robot_id = 63"),
            )),
            recording: clean.clone(),
            expect: error(
                "robot-id.toml",
                "key `commands.burst.robot_id`: 63 is not a robot id: 0-62 (63 is the address of every robot)",
            ),
        },
        Row {
            input: "config whose burst starts before the single chirp ends (commands.burst.at_s = 1.21)",
            config: Some(config_file(
                dir,
                "burst-at.toml",
                DEFAULT_TOML.replace("at_s = 1.3", "at_s = 1.21"),
            )),
            recording: clean.clone(),
            expect: error("burst-at.toml", "falls before the single command chirp ends"),
        },
        Row {
            input: "config with an unknown command scheme (commands.scheme = \"morse\")",
            config: Some(config_file(
                dir,
                "scheme.toml",
                DEFAULT_TOML.replace("scheme = \"both\"", "scheme = \"morse\""),
            )),
            recording: clean.clone(),
            expect: error(
                "scheme.toml",
                "unknown variant `morse`, expected one of `chirps`, `bursts`, `both`",
            ),
        },
        Row {
            input: "config naming the transmitter's card by an ALSA PCM string (transmit.device = \"hw:1,0\")",
            config: Some(config_file(
                dir,
                "transmit-pcm-string.toml",
                DEFAULT_TOML.replace(
                    "device = \"default\"\n# Channels the device is opened with",
                    "device = \"hw:1,0\"\n# Channels the device is opened with",
                ),
            )),
            recording: clean.clone(),
            expect: error("transmit-pcm-string.toml", "cpal 0.16 cannot open"),
        },
        depth(
            "[depth] backend unknown (`\"ms5837\"`)",
            "depth-backend.toml",
            ("\nbackend = \"none\"\n", "\nbackend = \"ms5837\"\n"),
            "unknown variant `ms5837`, expected one of `none`, `ms5837_30ba`, `ms5837_02ba`, `sim`",
        ),
        depth(
            "[depth] I2C address beyond 7 bits (0x80)",
            "depth-address.toml",
            ("i2c_address = 0x76", "i2c_address = 0x80"),
            "key `depth.i2c_address`: 0x80 is not a 7-bit I2C device address",
        ),
        depth(
            "[depth] oversampling not an MS5837 ratio (4000)",
            "depth-osr.toml",
            ("oversampling = 4096", "oversampling = 4000"),
            "key `depth.oversampling`: 4000 is not one of the MS5837's ratios",
        ),
        depth(
            "[depth] sample rate 0 Hz",
            "depth-rate0.toml",
            ("sample_rate_hz = 10.0", "sample_rate_hz = 0.0"),
            "key `depth.sample_rate_hz`: 0 must be in (0, 50]",
        ),
        depth(
            "[depth] sample rate faster than a reading (50 Hz at 4096)",
            "depth-rate50.toml",
            ("sample_rate_hz = 10.0", "sample_rate_hz = 50.0"),
            "key `depth.sample_rate_hz`: 50 Hz is faster than one reading at oversampling 4096 takes",
        ),
        depth(
            "[depth] pressure noise 0 Pa",
            "depth-sigma.toml",
            ("pressure_sigma_pa = 30.0", "pressure_sigma_pa = 0.0"),
            "key `depth.pressure_sigma_pa`: 0 must be in (0, 10000]",
        ),
        depth(
            "[depth] water neither a kind nor a density (`\"brackish\"`)",
            "depth-water.toml",
            ("water = \"fresh\"", "water = \"brackish\""),
            "expected \"fresh\", \"sea\" or a density in kg/m³",
        ),
        depth(
            "[depth] water density 10 kg/m³",
            "depth-density.toml",
            ("water = \"fresh\"", "water = 10.0"),
            "key `depth.water`: 10 kg/m³ must be within [950, 1100]",
        ),
        depth(
            "[depth] salinity 45 ppt",
            "depth-salinity.toml",
            ("salinity_ppt = 0.0", "salinity_ppt = 45.0"),
            "key `depth.salinity_ppt`: 45 ppt must be within [0, 40]",
        ),
        depth(
            "[depth] surface pressure in mbar, not Pa (1013.25)",
            "depth-surface.toml",
            ("# surface_pressure_pa = 101325.0", "surface_pressure_pa = 1013.25"),
            "key `depth.surface_pressure_pa`: 1013.25 Pa must be within [50000, 110000]",
        ),
        depth(
            "[depth] no surface readings (0)",
            "depth-readings.toml",
            ("surface_readings = 10", "surface_readings = 0"),
            "key `depth.surface_readings`: 0 must be between 1 and 1000",
        ),
        depth(
            "[depth] water surface below the floor (z = -1)",
            "depth-surface-z.toml",
            ("# water_surface_z_m = 2.7", "water_surface_z_m = -1.0"),
            "key `depth.water_surface_z_m`: -1 must be a positive finite number",
        ),
        depth(
            "[depth] sensor 2 m above the microphone",
            "depth-mounting.toml",
            ("sensor_above_microphone_m = 0.0", "sensor_above_microphone_m = 2.0"),
            "key `depth.sensor_above_microphone_m`: 2 m must be within [-1, 1]",
        ),
        depth(
            "[depth.sim] water at 50 °C",
            "depth-sim-temperature.toml",
            ("water_temperature_c = 20.0", "water_temperature_c = 50.0"),
            "key `depth.sim.water_temperature_c`: 50 °C must be within [0, 40]",
        ),
        depth(
            "[depth.sim] air pressure 0 Pa",
            "depth-sim-air.toml",
            ("air_pressure_pa = 101325.0", "air_pressure_pa = 0.0"),
            "key `depth.sim.air_pressure_pa`: 0 Pa must be within [50000, 110000]",
        ),
        depth(
            "[depth.sim] negative pressure noise",
            "depth-sim-noise.toml",
            ("pressure_noise_pa = 10.0", "pressure_noise_pa = -1.0"),
            "key `depth.sim.pressure_noise_pa`: -1 must be a finite number >= 0",
        ),
        depth(
            "[depth.sim] pressure offset of 10 bar",
            "depth-sim-offset.toml",
            ("pressure_offset_pa = 0.0", "pressure_offset_pa = 1.0e6"),
            "key `depth.sim.pressure_offset_pa`: 1000000 Pa must be within [-10000, 10000]",
        ),
        depth(
            "[depth.sim] temperature noise NaN",
            "depth-sim-temperature-noise.toml",
            ("temperature_noise_c = 0.01", "temperature_noise_c = nan"),
            "key `depth.sim.temperature_noise_c`: NaN must be a finite number >= 0",
        ),
        nmea(
            "[nmea] address a host name, not a number",
            "nmea-address.toml",
            ("address = \"127.0.0.1:10110\"", "address = \"localhost:10110\""),
            "key `nmea.address`: `localhost:10110` is not a numeric address and port (e.g. 127.0.0.1:10110)",
        ),
        nmea(
            "[nmea] talker of three letters (`\"GPS\"`)",
            "nmea-talker.toml",
            ("talker = \"GP\"", "talker = \"GPS\""),
            "key `nmea.talker`: `GPS` is not two capital letters (e.g. GP)",
        ),
        nmea(
            "[nmea] origin at the pole (latitude 90)",
            "nmea-latitude.toml",
            ("origin_latitude_deg = 0.0", "origin_latitude_deg = 90.0"),
            "key `nmea.origin_latitude_deg`: 90 must be within [-80, 80]",
        ),
        nmea(
            "[nmea] longitude 200",
            "nmea-longitude.toml",
            ("origin_longitude_deg = 0.0", "origin_longitude_deg = 200.0"),
            "key `nmea.origin_longitude_deg`: 200 must be within [-180, 180]",
        ),
        nmea(
            "[nmea] origin 10 km above the sea",
            "nmea-altitude.toml",
            ("origin_altitude_m = 0.0", "origin_altitude_m = 10000.0"),
            "key `nmea.origin_altitude_m`: 10000 m must be within [-500, 9000]",
        ),
        nmea(
            "[nmea] heading negative (-10)",
            "nmea-heading.toml",
            ("heading_deg = 0.0", "heading_deg = -10.0"),
            "key `nmea.heading_deg`: -10 must be within [0, 360)",
        ),
        nmea(
            "[nmea] without `enabled`",
            "nmea-enabled.toml",
            ("enabled = false\n", ""),
            "missing field `enabled`",
        ),
        row(
            "a file that does not exist",
            dir.join("absent.wav"),
            error("absent.wav", "cannot open"),
        ),
    ]
}

/// Checks one row; `Err` says how it failed.
fn check(row: &Row, r: &Run) -> Result<(), String> {
    if r.stderr.contains("panicked") || r.code.is_none() {
        return Err(format!("crashed (exit {:?})", r.code));
    }
    match row.expect {
        Expect::Error { names, says } => {
            if r.code == Some(0) || !r.stdout.is_empty() {
                return Err(format!("expected an error, got exit {:?} and `{}`", r.code, r.stdout));
            }
            let first = r.stderr.lines().next().unwrap_or("");
            if !(first.contains(names) && r.stderr.contains(says)) {
                return Err(format!("stderr names `{names}` without `{says}`: {}", r.stderr));
            }
        }
        Expect::Record { status, reason_code } => {
            if r.code != Some(0) {
                return Err(format!("expected a record, got exit {:?}: {}", r.code, r.stderr));
            }
            let lines: Vec<&str> = r.stdout.lines().collect();
            let [line] = lines[..] else {
                return Err(format!("expected one record, got {}", r.stdout));
            };
            let v: serde_json::Value = serde_json::from_str(line).map_err(|e| format!("{e}: {line}"))?;
            if v["status"] != status {
                return Err(format!("status {} instead of {status}: {line}", v["status"]));
            }
            if v["reason_code"] != reason_code || !v["reason"].is_string() {
                return Err(format!(
                    "reason_code {} instead of {reason_code}: {line}",
                    v["reason_code"]
                ));
            }
            if v.get("position_m").is_some() {
                return Err(format!("a {status} record carries a position: {line}"));
            }
        }
        Expect::FixFlaggedClipped => {
            let v: serde_json::Value =
                serde_json::from_str(r.stdout.trim()).map_err(|e| format!("{e}: {}", r.stdout))?;
            if r.code != Some(0) || v["status"] != "fix" || v["clipped_samples"] != 10 {
                return Err(format!("expected a fix with 10 clipped samples: {}", r.stdout));
            }
        }
        Expect::FixWithClippedChirps { truth_m } => {
            let v: serde_json::Value =
                serde_json::from_str(r.stdout.trim()).map_err(|e| format!("{e}: {}", r.stdout))?;
            if r.code != Some(0) || v["status"] != "fix" {
                return Err(format!("expected a fix: {}", r.stdout));
            }
            let speakers = v["speakers"].as_array().cloned().unwrap_or_default();
            let clipped: Vec<&serde_json::Value> =
                speakers.iter().filter(|s| s.get("clipped_samples").is_some()).collect();
            if clipped.is_empty() || clipped.iter().any(|s| s["used"] != true) {
                return Err(format!("expected clipped chirps named and used: {}", r.stdout));
            }
            let at = |k: usize| v["position_m"][k].as_f64().unwrap_or(f64::NAN);
            let error = (0..3).map(|k| (at(k) - truth_m[k]).powi(2)).sum::<f64>().sqrt();
            let radius = v["error_m"]["horizontal_95"]
                .as_f64()
                .unwrap_or(f64::NAN)
                .hypot(v["error_m"]["vertical_95"].as_f64().unwrap_or(f64::NAN));
            // A NaN (a missing field) fails too.
            if error.is_nan() || radius.is_nan() || error > 3.0 * radius {
                return Err(format!(
                    "{error} m off, beyond 3 x its 95 % error {radius} m: {}",
                    r.stdout
                ));
            }
        }
    }
    Ok(())
}

/// What the user sees: the record's reason, else the first stderr line.
fn seen(r: &Run) -> String {
    match serde_json::from_str::<serde_json::Value>(r.stdout.lines().next().unwrap_or("")) {
        Ok(v) if v["status"] == "fix" => {
            let clipped: Vec<String> = v["speakers"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|s| Some(format!("{} {}", s["name"].as_str()?, s.get("clipped_samples")?)))
                .collect();
            if clipped.is_empty() {
                format!("status `fix` (clipped_samples {})", v["clipped_samples"])
            } else {
                format!(
                    "status `fix` (clipped_samples {}; clipped chirps, all used: {})",
                    v["clipped_samples"],
                    clipped.join(", ")
                )
            }
        }
        Ok(v) => format!(
            "status `{}`, reason_code `{}`: {}",
            v["status"].as_str().unwrap_or(""),
            v["reason_code"].as_str().unwrap_or(""),
            v["reason"].as_str().unwrap_or("")
        ),
        Err(_) => {
            // The message without the closing "N of M recording(s) could not be read" summary.
            let lines: Vec<&str> = r
                .stderr
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.contains("could not be read"))
                .collect();
            format!("exit {}: `{}`", r.code.unwrap_or(-1), lines.join(" ⏎ "))
        }
    }
}

#[test]
fn every_bad_input_gets_its_expected_answer() {
    let dir = tempfile::tempdir().unwrap();
    let mut failures = Vec::new();
    println!("| input | what the user sees |\n|---|---|");
    for row in rows(dir.path()) {
        let mut args: Vec<&std::ffi::OsStr> = vec!["locate".as_ref()];
        if let Some(c) = &row.config {
            args.extend(["--config".as_ref(), c.as_os_str()]);
        }
        args.push(row.recording.as_os_str());
        let r = run(&args);
        let shown = seen(&r).replace(&format!("{}/", dir.path().display()), "");
        println!("| {} | {} |", row.input, shown.replace('|', "\\|"));
        if let Err(e) = check(&row, &r) {
            failures.push(format!("{}: {e}", row.input));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Geometry A of ../shared/eval-dev: the authors' speakers, in the dataset format.
const GEOMETRY: &str = r#"{"fs": 48000, "sound_speed": 1480.0, "tank": {"radius": 3.65, "depth": 2.7},
 "recording_s": 2.5, "speakers": [
  {"id": 1, "pos": [-2.42, -2.42, 2.1376], "chirp_offset_samples": 9600},
  {"id": 2, "pos": [-2.42, 2.42, 2.0], "chirp_offset_samples": 19200},
  {"id": 3, "pos": [2.42, 2.42, 0.20144], "chirp_offset_samples": 28800},
  {"id": 4, "pos": [3.42, 0.0, 1.5494], "chirp_offset_samples": 38400}]}"#;

/// A broken dataset: what it is, its truth.jsonl, its g.json, and the error's (file and line or
/// key, text), or `None` for the control.
type DatasetRow = (&'static str, String, String, Option<(&'static str, &'static str)>);

/// `fishloc eval --dataset`: each broken dataset (truth line, recording, geometry) is refused with
/// an error naming the file and line (or key); the control row scores. Printed as a table, as
/// the one above.
#[test]
fn every_bad_dataset_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = simulate(
        tmp.path(),
        "clean.wav",
        None,
        &["--position", "0.77,-0.77,1.87", "--format", "f32"],
    );
    let line =
        r#"{"file": "rec.wav", "config": "g.json", "expected": "fix", "pos": [0.77, -0.77, 1.87], "snr_db": 30}"#;
    let rows: [DatasetRow; 6] = [
        ("control: one good recording", line.into(), GEOMETRY.into(), None),
        (
            "a truth line that is not JSON",
            format!("{line}\nrec.wav fix"),
            GEOMETRY.into(),
            Some(("truth.jsonl:2", "expected value")),
        ),
        (
            "a truth line without `expected`",
            line.replace(r#""expected": "fix", "#, ""),
            GEOMETRY.into(),
            Some(("truth.jsonl:1", "missing field `expected`")),
        ),
        (
            "a truth line naming a recording that does not exist",
            line.replace("rec.wav", "absent.wav"),
            GEOMETRY.into(),
            Some(("truth.jsonl:1", "recording `absent.wav` does not exist")),
        ),
        (
            "a truth line naming a config that does not exist",
            line.replace("g.json", "absent.json"),
            GEOMETRY.into(),
            Some(("truth.jsonl:1", "config `absent.json`: cannot read")),
        ),
        (
            "a geometry whose chirps are not at equal steps",
            line.into(),
            GEOMETRY.replace("28800", "30000"),
            Some(("g.json", "key `speakers[2].chirp_offset_samples`: 30000 is not 28800")),
        ),
    ];
    let mut failures = Vec::new();
    println!("| dataset | what the user sees |\n|---|---|");
    for (i, (input, truth, geometry, expect)) in rows.iter().enumerate() {
        let dir = tmp.path().join(format!("set{i}"));
        std::fs::create_dir(&dir).unwrap();
        std::fs::copy(&clean, dir.join("rec.wav")).unwrap();
        std::fs::write(dir.join("truth.jsonl"), truth).unwrap();
        std::fs::write(dir.join("g.json"), geometry).unwrap();
        let r = run(&["eval".as_ref(), "--dataset".as_ref(), dir.as_os_str()]);
        let first = r.stderr.lines().next().unwrap_or("").to_string();
        println!(
            "| {input} | exit {}: `{}` |",
            r.code.unwrap_or(-1),
            first.replace(&format!("{}/", dir.display()), "")
        );
        let failed = match expect {
            _ if r.stderr.contains("panicked") || r.code.is_none() => Some(format!("crashed (exit {:?})", r.code)),
            None if r.code != Some(0)
                || !r
                    .stdout
                    .lines()
                    .any(|l| l.split_whitespace().take(2).eq(["all", "1/1"])) =>
            {
                Some(format!("the control did not score 1/1: {}{}", r.stdout, r.stderr))
            }
            None => None,
            Some((names, says)) if r.code == Some(0) || !(first.contains(names) && first.contains(says)) => Some(
                format!("expected an error naming `{names}` with `{says}`: {}", r.stderr),
            ),
            Some(_) => None,
        };
        if let Some(f) = failed {
            failures.push(format!("{input}: {f}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// What a replayed recording is, its name, its sidecar, and the error's (file, text), or `None`
/// for the control.
type ReplayRow = (
    &'static str,
    &'static str,
    Option<&'static str>,
    Option<(&'static str, &'static str)>,
);

/// `fishloc run` replaying recordings whose start times cannot be read (a sidecar, a time in
/// the name) refuses before any cycle with an error naming the file and the problem; the
/// control (a good sidecar) replays. Printed as a table, as the ones above.
#[test]
fn every_bad_replay_start_time_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = simulate(tmp.path(), "clean.wav", None, &["--position", "0.77,-0.77,1.87"]);
    let rows: [ReplayRow; 6] = [
        (
            "control: a good sidecar",
            "rec.wav",
            Some(r#"{"start_utc": "2026-12-18T01:29:59.500Z"}"#),
            None,
        ),
        (
            "a sidecar that is not JSON",
            "rec.wav",
            Some("start at half past one"),
            Some(("rec.wav.json", "expected value")),
        ),
        (
            "a sidecar with a time that is not RFC 3339",
            "rec.wav",
            Some(r#"{"start_utc": "18/12/2026 01:30"}"#),
            Some(("rec.wav.json", "`18/12/2026 01:30`")),
        ),
        (
            "a sidecar with another key",
            "rec.wav",
            Some(r#"{"start": "2026-12-18T01:30:00Z"}"#),
            Some(("rec.wav.json", "unknown field `start`")),
        ),
        (
            "a time in the name without a zone",
            "rec-20261218T013000.wav",
            None,
            Some(("rec-20261218T013000.wav", "no zone")),
        ),
        (
            "a time in the name that does not exist (month 13)",
            "rec-20261318T013000Z.wav",
            None,
            Some(("rec-20261318T013000Z.wav", "out of range")),
        ),
    ];
    let mut failures = Vec::new();
    println!("| replayed recording | what the user sees |\n|---|---|");
    for (i, (input, name, sidecar, expect)) in rows.iter().enumerate() {
        let dir = tmp.path().join(format!("replay{i}"));
        std::fs::create_dir(&dir).unwrap();
        std::fs::copy(&clean, dir.join(name)).unwrap();
        if let Some(text) = sidecar {
            std::fs::write(dir.join(format!("{name}.json")), text).unwrap();
        }
        let text = fishloc::config::DEFAULT_TOML
            .replace("backend = \"alsa\"", "backend = \"wav\"")
            .replace("replay = []", &format!("replay = [{:?}]", dir.display().to_string()));
        let config = config_file(&dir, "replay.toml", text);
        let results = dir.join("results.jsonl");
        let args: [&std::ffi::OsStr; 7] = [
            "run".as_ref(),
            "--config".as_ref(),
            config.as_os_str(),
            "--fins".as_ref(),
            "simulated".as_ref(),
            "--results".as_ref(),
            results.as_os_str(),
        ];
        let r = run(&args);
        let last = r.stderr.lines().last().unwrap_or("").to_string();
        println!(
            "| {input} | exit {}: `{}` |",
            r.code.unwrap_or(-1),
            last.replace(&format!("{}/", dir.display()), "")
        );
        let failed = match expect {
            _ if r.stderr.contains("panicked") || r.code.is_none() => Some(format!("crashed (exit {:?})", r.code)),
            None if r.code != Some(0)
                || !std::fs::read_to_string(&results).is_ok_and(|l| l.contains("\"status\":\"fix\"")) =>
            {
                Some(format!("the control did not replay to a fix: {}", r.stderr))
            }
            None => None,
            Some((names, says)) if r.code == Some(0) || !(last.contains(names) && last.contains(says)) => Some(
                format!("expected an error naming `{names}` with `{says}`: {}", r.stderr),
            ),
            // Said once: an error whose text already holds its cause must not report it again.
            Some((_, says)) if last.matches(says).count() != 1 => Some(format!("`{says}` said more than once: {last}")),
            Some(_) => None,
        };
        if let Some(f) = failed {
            failures.push(format!("{input}: {f}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// `fishloc locate --previous-fix`: each malformed value is refused before any recording is
/// read, naming the option and the problem; the control locates. Printed as a table, as the
/// ones above.
#[test]
fn every_bad_previous_fix_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = simulate(tmp.path(), "clean.wav", None, &["--position", "0.77,-0.77,1.87"]);
    let rows: [(&str, Option<&str>); 6] = [
        ("0.77,-0.77,1.87,0.5", None),
        ("0.77,-0.77,1.87", Some("expected four finite numbers X,Y,Z,REACH_M")),
        (
            "0.77,-0.77,1.87,0.5,1",
            Some("expected four finite numbers X,Y,Z,REACH_M"),
        ),
        ("0.77,-0.77,1.87,-0.5", Some("the reach -0.5 m must not be negative")),
        ("0.77,NaN,1.87,0.5", Some("expected four finite numbers X,Y,Z,REACH_M")),
        ("0.77,-0.77,1.87,half", Some("`half`: invalid float literal")),
    ];
    let mut failures = Vec::new();
    println!("| --previous-fix | what the user sees |\n|---|---|");
    for (value, says) in rows {
        let r = run(&[
            "locate".as_ref(),
            "--previous-fix".as_ref(),
            value.as_ref(),
            clean.as_os_str(),
        ]);
        let shown = seen(&r);
        println!("| `{value}` | {} |", shown.replace('|', "\\|"));
        let failed = match says {
            _ if r.stderr.contains("panicked") || r.code.is_none() => Some(format!("crashed (exit {:?})", r.code)),
            None if !r.stdout.contains("\"status\":\"fix\"") => Some(format!("the control gave no fix: {shown}")),
            None => None,
            Some(_) if r.code != Some(2) || !r.stdout.is_empty() || !r.stderr.contains("--previous-fix") => {
                Some(format!("expected clap's refusal of --previous-fix: {shown}"))
            }
            Some(says) if !r.stderr.contains(says) => Some(format!("expected `{says}`: {}", r.stderr)),
            Some(_) => None,
        };
        if let Some(f) = failed {
            failures.push(format!("{value}: {f}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Whether this machine has a GPIO that `fins-off` would really drive.
#[cfg(feature = "gpio")]
fn has_gpio() -> bool {
    Path::new("/dev/gpiomem").exists() || Path::new("/dev/gpiochip0").exists()
}

/// `fishloc fins-off` reads only `[fins]`: an unusable `[fins]` (or none) is refused by name,
/// saying the pins were not driven off, and exits non-zero; the control row, with every other
/// section broken, gets past the config to the GPIO (which this machine lacks: the error is
/// the GPIO's, not the config's). Printed as a table, as the ones above.
#[cfg(feature = "gpio")]
#[test]
fn fins_off_refuses_only_an_unusable_fins_section() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let other_sections_broken = DEFAULT_TOML
        .replace("sound_speed_m_s = 1480.0", "sound_speed_m_s = nan")
        .replace("gdop_limit = 20.0", "gdop_limit = = 20");
    let rows: [(&str, PathBuf, &str, &str); 5] = [
        (
            "control: every other section broken (NaN, a TOML syntax error)",
            config_file(d, "others.toml", other_sections_broken),
            "fin pins were NOT driven off: cannot open GPIO",
            "",
        ),
        (
            "a fin pin off the header (`tail_pin = 40`)",
            config_file(d, "pin.toml", DEFAULT_TOML.replace("tail_pin = 17", "tail_pin = 40")),
            "pin.toml",
            "key `fins.tail_pin`: BCM pin 40 is not on the header",
        ),
        (
            "a [fins] key missing (`active_high`)",
            config_file(d, "missing.toml", DEFAULT_TOML.replace("active_high = true\n", "")),
            "missing.toml",
            "[fins]: missing field `active_high`",
        ),
        (
            "no [fins] table at all",
            write(d, "none.toml", b"sound_speed_m_s = 1480.0\n"),
            "none.toml",
            "no [fins] table",
        ),
        (
            "a config file that does not exist",
            d.join("absent.toml"),
            "absent.toml",
            "cannot read config",
        ),
    ];
    let mut failures = Vec::new();
    println!("| fins-off config | what the user sees |\n|---|---|");
    for (i, (input, config, names, says)) in rows.iter().enumerate() {
        if i == 0 && has_gpio() {
            println!("| {input} | SKIPPED: this machine has GPIO; fins-off would drive real pins |");
            continue;
        }
        let r = run(&["fins-off".as_ref(), "--config".as_ref(), config.as_os_str()]);
        let last = r.stderr.lines().last().unwrap_or("").to_string();
        println!(
            "| {input} | exit {}: `{}` |",
            r.code.unwrap_or(-1),
            last.replace(&format!("{}/", d.display()), "")
        );
        let refused_config = last.contains("NOT driven off: no usable [fins] section");
        let failed = if r.stderr.contains("panicked") || r.code != Some(1) {
            Some(format!("expected exit 1, got {:?}: {}", r.code, r.stderr))
        } else if !(last.contains(names) && last.contains(says)) {
            Some(format!(
                "expected `{names}` and `{says}` on the last line: {}",
                r.stderr
            ))
        } else if (i == 0) == refused_config {
            Some(format!("the config was judged wrongly: {}", r.stderr))
        } else {
            None
        };
        if let Some(f) = failed {
            failures.push(format!("{input}: {f}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The service manager's socket announcement (`LISTEN_PID`, `LISTEN_FDS`, `LISTEN_FDNAMES`, read
/// by `fishloc run` at start for `[nmea]`'s passed socket): a malformed one is refused by name, one
/// for another process (an activated parent's) is not this process's, and none is a run by hand.
#[test]
fn every_bad_socket_announcement_is_refused_by_name() {
    use fishloc::robot::activation::announced_descriptors;
    type Row<'a> = (&'a str, [Option<&'a str>; 3], Result<Option<usize>, &'a str>);
    let rows: [Row; 7] = [
        (
            "control: one named socket",
            [Some("77"), Some("1"), Some("nmea")],
            Ok(Some(1)),
        ),
        ("control: nothing passed (a run by hand)", [None, None, None], Ok(None)),
        ("for another process", [Some("78"), Some("1"), Some("nmea")], Ok(None)),
        (
            "a count that is not a number",
            [Some("77"), Some("one"), None],
            Err("LISTEN_FDS=\"one\""),
        ),
        (
            "a negative count",
            [Some("77"), Some("-1"), None],
            Err("LISTEN_FDS=\"-1\""),
        ),
        (
            "more than any socket unit passes",
            [Some("77"), Some("100000"), None],
            Err("LISTEN_FDS=\"100000\""),
        ),
        (
            "names that do not match the count",
            [Some("77"), Some("2"), Some("nmea")],
            Err("names 1 file descriptors, LISTEN_FDS=2"),
        ),
    ];
    let mut failures = Vec::new();
    for (input, [pid, count, names], expect) in rows {
        let got = announced_descriptors(pid, count, names, 77);
        let ok = match (&got, &expect) {
            (Ok(announced), Ok(n)) => announced.as_ref().map(Vec::len) == *n,
            (Err(e), Err(says)) => e.to_string().contains(says),
            _ => false,
        };
        if !ok {
            failures.push(format!("{input}: expected {expect:?}, got {got:?}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// What a broken results log is, its text made from a good one (three lines from `fishloc run
/// --sim`), and the error's (line, text), or `None` for the control.
type ResultsLogRow = (&'static str, String, Option<(&'static str, &'static str)>);

/// `fishloc smooth` (and `plot LOG`, which reads logs the same way) refuses a broken results log
/// with an error naming the line and the field; the control smooths. Printed as a table, as the
/// ones above.
#[test]
fn every_bad_results_log_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let good_log = tmp.path().join("good.jsonl");
    let out = common::fishloc()
        .args(["run", "--sim", "--cycles", "3", "--results"])
        .arg(&good_log)
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let good = std::fs::read_to_string(&good_log).unwrap();
    let lines: Vec<&str> = good.lines().collect();
    assert_eq!(lines.len(), 3);
    let first_replaced = |from: &str, to: &str| {
        assert!(lines[0].contains(from), "{from} not in {}", lines[0]);
        format!("{}\n{}\n{}\n", lines[0].replacen(from, to, 1), lines[1], lines[2])
    };
    let this_schema = format!("\"schema\":{}", fishloc::core::report::SCHEMA_VERSION);
    let rows: [ResultsLogRow; 9] = [
        ("control: three cycles from `fishloc run --sim`", good.clone(), None),
        (
            "a line cut short (not JSON)",
            format!("{}\n{}\n", lines[0], &lines[1][..40]),
            Some(("line 2", "not a JSON object")),
        ),
        (
            "a speaker's sigma that is negative",
            first_replaced("\"sigma_m\":0.03", "\"sigma_m\":-0.03"),
            Some((
                "line 1",
                "field `speakers[0].sigma_m` is -0.03: a sigma must be positive",
            )),
        ),
        (
            "a schema newer than this fishloc",
            first_replaced(&this_schema, "\"schema\":99"),
            Some(("line 1", "schema 99 is newer than this fishloc reads")),
        ),
        (
            "a schema older than 3 (no sigma_m)",
            first_replaced(&this_schema, "\"schema\":2"),
            Some(("line 1", "schema 2 is older than 3")),
        ),
        (
            "a speaker the config does not name (another config)",
            first_replaced("\"name\":\"S1\"", "\"name\":\"north\""),
            Some(("line 1", "speaker 0 is `north`, but the config's is `S1`")),
        ),
        (
            "a cycle without `clock.correction_s`",
            first_replaced("\"correction_s\":", "\"corrected\":"),
            Some(("line 1", "field `clock.correction_s` is missing")),
        ),
        (
            "lines out of time order",
            format!("{}\n{}\n", lines[1], lines[0]),
            Some(("line 2", "the cycle's time is")),
        ),
        ("an empty log", "\n".into(), Some(("", "holds no results line"))),
    ];
    let mut failures = Vec::new();
    println!("| results log | what the user sees |\n|---|---|");
    for (i, (input, text, expect)) in rows.iter().enumerate() {
        let log = tmp.path().join(format!("log{i}.jsonl"));
        std::fs::write(&log, text).unwrap();
        let r = run(&["smooth".as_ref(), log.as_os_str()]);
        let first = r.stderr.lines().next().unwrap_or("").to_string();
        println!(
            "| {input} | exit {}: `{}` |",
            r.code.unwrap_or(-1),
            first.replace(&format!("{}/", tmp.path().display()), "")
        );
        let failed = match expect {
            _ if r.stderr.contains("panicked") || r.code.is_none() => Some(format!("crashed (exit {:?})", r.code)),
            None if r.code != Some(0) || r.stdout.lines().count() != 3 => {
                Some(format!("the control did not smooth 3 cycles: {}{}", r.stdout, r.stderr))
            }
            None => None,
            Some((line, says)) if r.code == Some(0) || !first.contains(&format!("log{i}.jsonl")) => Some(format!(
                "expected an error naming the log, {line}, `{says}`: {}",
                r.stderr
            )),
            Some((line, says)) if !(first.contains(line) && first.contains(says)) => {
                Some(format!("expected an error naming {line} with `{says}`: {}", r.stderr))
            }
            Some(_) => None,
        };
        if let Some(f) = failed {
            failures.push(format!("{input}: {f}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// A schedule for the simulated tank: what it is, its text, the config (default: the template),
/// the flags besides it (`--sim` or none), and the error's text, or `None` for the control.
type SimScheduleRow<'a> = (&'a str, &'a str, Option<&'a Path>, &'a [&'a str], Option<&'a str>);

/// `fishloc run --sim --sim-schedule FILE` (the transmitter's schedule, played by the simulated
/// tank): a bad file is refused by name and line before any cycle; the control runs. Printed as
/// a table, as the ones above.
#[test]
fn every_bad_sim_schedule_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let chirps = config_file(
        dir.path(),
        "chirps.toml",
        DEFAULT_TOML.replace("scheme = \"both\"", "scheme = \"chirps\""),
    );
    let rows: [SimScheduleRow; 5] = [
        (
            "control: a burst for robot 3 and a chirp",
            "10 3 left 2\n11 forward\n",
            None,
            &["--sim"],
            None,
        ),
        (
            "a command that is none of them",
            "10 3 jump\n",
            None,
            &["--sim"],
            Some("line 1: `jump` is not"),
        ),
        (
            "a period listed twice",
            "10 left\n10 right\n",
            None,
            &["--sim"],
            Some("line 2: period 10 is already scheduled"),
        ),
        (
            "a burst line with commands.scheme = \"chirps\"",
            "10 3 left\n",
            Some(&chirps),
            &["--sim"],
            Some("line 1: `10 3 left` names a robot"),
        ),
        (
            "the schedule without the simulated tank",
            "10 left\n",
            None,
            &[],
            Some("--sim-schedule is what the simulated tank plays"),
        ),
    ];
    let mut failures = Vec::new();
    println!("| --sim-schedule | what the user sees |\n|---|---|");
    for (i, (input, text, config, sim, expect)) in rows.iter().enumerate() {
        let schedule = write(dir.path(), &format!("schedule{i}.txt"), text.as_bytes());
        let results = dir.path().join(format!("results{i}.jsonl"));
        let mut args: Vec<&std::ffi::OsStr> = vec!["run".as_ref(), "--cycles".as_ref(), "2".as_ref()];
        args.extend(sim.iter().map(std::ffi::OsStr::new));
        args.extend(["--sim-schedule".as_ref(), schedule.as_os_str()]);
        args.extend(["--results".as_ref(), results.as_os_str()]);
        if let Some(c) = config {
            args.extend(["--config".as_ref(), c.as_os_str()]);
        }
        let r = run(&args);
        let first = r.stderr.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
        println!(
            "| {input} | exit {}: `{}` |",
            r.code.unwrap_or(-1),
            first.replace(&format!("{}/", dir.path().display()), "")
        );
        let ok = match expect {
            None => r.code == Some(0),
            Some(says) => {
                r.code.is_some_and(|c| c != 0)
                    && !r.stderr.contains("panicked")
                    && (!says.starts_with("line") || first.contains(&format!("schedule{i}.txt")))
                    && r.stderr.contains(says)
            }
        };
        if !ok {
            failures.push(format!(
                "{input}: expected {expect:?}, got exit {:?}: {}",
                r.code, r.stderr
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// `fishloc simulate --command ORDER` (a schedule line without its time): a bad order is refused
/// by name before anything is written; the control's recording carries the burst `locate`
/// then reports.
#[test]
fn every_bad_simulated_command_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let chirps = config_file(
        dir.path(),
        "chirps.toml",
        DEFAULT_TOML.replace("scheme = \"both\"", "scheme = \"chirps\""),
    );
    let rows: [(&str, &str, Option<&Path>, Option<&str>); 5] = [
        ("control: a burst for robot 5", "5 right 3", None, None),
        (
            "a command that is none of them",
            "5 wiggle",
            None,
            Some("`wiggle` is not a command"),
        ),
        (
            "a parameter beyond 15 s",
            "all left 16",
            None,
            Some("`16` is not a parameter: whole seconds 0-15"),
        ),
        ("a robot id beyond 62", "64 left", None, Some("64")),
        (
            "a burst with commands.scheme = \"chirps\"",
            "3 left",
            Some(&chirps),
            Some("names a robot, but commands.scheme is \"chirps\""),
        ),
    ];
    let mut failures = Vec::new();
    println!("| simulate --command | what the user sees |\n|---|---|");
    for (i, (input, order, config, expect)) in rows.iter().enumerate() {
        let output = dir.path().join(format!("command{i}.wav"));
        let mut args: Vec<&std::ffi::OsStr> = vec!["simulate".as_ref(), "--position".as_ref(), "0.5,-0.3,1.2".as_ref()];
        args.extend(["--command".as_ref(), std::ffi::OsStr::new(order)]);
        args.extend(["--output".as_ref(), output.as_os_str()]);
        if let Some(c) = config {
            args.extend(["--config".as_ref(), c.as_os_str()]);
        }
        let r = run(&args);
        let first = r.stderr.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
        println!("| {input} | exit {}: `{first}` |", r.code.unwrap_or(-1));
        let ok = match expect {
            None => {
                let located = run(&["locate".as_ref(), output.as_os_str()]);
                let record: serde_json::Value = serde_json::from_str(located.stdout.trim()).unwrap_or_default();
                r.code == Some(0)
                    && record["burst"]["address"] == 5
                    && record["burst"]["crc_ok"] == true
                    && record["burst"]["command"] == "right"
                    && record["burst"]["parameter"] == 3
            }
            Some(says) => {
                r.code.is_some_and(|c| c != 0)
                    && !r.stderr.contains("panicked")
                    && r.stderr.contains(says)
                    && !output.exists()
            }
        };
        if !ok {
            failures.push(format!(
                "{input}: expected {expect:?}, got exit {:?}: {}",
                r.code, r.stderr
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// `fishloc eval --shadowed FACTOR` (a bench probe, docs/ACCURACY.md): a factor outside 0-1, or
/// one that is no number, or several rig cases, is refused by name before anything is rendered;
/// the control prints its table.
#[test]
fn every_bad_shadow_factor_is_refused_by_name() {
    let rows: [(&str, &[&str], &str); 4] = [
        (
            "control: the direct paths at half their amplitude",
            &["--shadowed", "0.5"],
            "each speaker's direct path in turn at 0.5 of its amplitude",
        ),
        ("a factor above 1", &["--shadowed", "1.5"], "1.5 is not within 0-1"),
        ("a factor that is no number", &["--shadowed", "half"], "not a number"),
        (
            "several rig cases",
            &["--shadowed", "0.1", "--effects", "each"],
            "--shadowed takes one --effects case",
        ),
    ];
    let mut failures = Vec::new();
    println!("| eval --shadowed | what the user sees |\n|---|---|");
    for (input, extra, says) in rows {
        let args: Vec<&std::ffi::OsStr> = ["eval", "--seeds", "1", "--snr-db", "20"]
            .iter()
            .chain(extra)
            .map(std::ffi::OsStr::new)
            .collect();
        let r = run(&args);
        let control = input.starts_with("control");
        let first = if control {
            r.stdout.lines().next().unwrap_or("")
        } else {
            r.stderr.lines().find(|l| !l.trim().is_empty()).unwrap_or("")
        };
        println!("| {input} | exit {}: `{first}` |", r.code.unwrap_or(-1));
        let ok = if control {
            r.code == Some(0) && r.stdout.contains(says)
        } else {
            r.code.is_some_and(|c| c != 0) && !r.stderr.contains("panicked") && r.stderr.contains(says)
        };
        if !ok {
            failures.push(format!(
                "{input}: expected {says:?}, got exit {:?}: {}",
                r.code, r.stderr
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// `fishloc calibrate` and a config's `chirp.calibration`: each bad positions file, calibration
/// file and set of recordings is refused with its reason, never a panic (docs/RELIABILITY.md).
#[test]
fn every_bad_pulse_calibration_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut positions = String::new();
    let mut recordings = Vec::new();
    for (i, p) in ["1.0,0.5,1.0", "-1.5,1.0,1.8", "0.3,-2.0,0.6", "2.0,1.5,2.0"]
        .iter()
        .enumerate()
    {
        let name = format!("cal{i}.wav");
        let extra = [
            "--position",
            p,
            "--effects",
            "speaker",
            "--rig-seed",
            "7",
            "--seed",
            &i.to_string(),
        ];
        recordings.push(simulate(dir, &name, None, &extra));
        positions += &format!("{name} {}\n", p.replace(',', " "));
    }
    let silent = simulate(
        dir,
        "silent.wav",
        None,
        &[
            "--position",
            "0.5,0.5,1.0",
            "--silent",
            "0",
            "--silent",
            "1",
            "--silent",
            "2",
            "--silent",
            "3",
        ],
    );
    let positions_file = write(dir, "positions.txt", positions.as_bytes());
    write(dir, "short.txt", b"cal0.wav 1.0 0.5\n");
    let good = dir.join("rig.toml");
    let calibrate = |positions: &Path, output: &Path, recordings: &[PathBuf]| -> Run {
        let mut args: Vec<std::ffi::OsString> = vec!["calibrate".into(), "--positions".into(), positions.into()];
        args.extend(["-o".into(), output.into()]);
        args.extend(recordings.iter().map(Into::into));
        run(&args.iter().map(|a| a.as_os_str()).collect::<Vec<_>>())
    };
    let r = calibrate(&positions_file, &good, &recordings);
    assert_eq!(r.code, Some(0), "control calibration: {}", r.stderr);
    let good_text = std::fs::read_to_string(&good).unwrap();
    // A config naming `file` (written beside it) with `text` as the calibration.
    let config_naming = |name: &str, text: Option<String>| -> PathBuf {
        if let Some(text) = text {
            std::fs::write(dir.join(name), text).unwrap();
        }
        let config = DEFAULT_TOML.replace("calibration = \"\"", &format!("calibration = \"{name}\""));
        config_file(dir, &format!("config-{name}"), config)
    };
    let locate = |config: &Path| -> Run {
        let args = [
            "locate".as_ref(),
            "--config".as_ref(),
            config.as_os_str(),
            recordings[0].as_os_str(),
        ];
        run(&args)
    };
    let first_pulse_value = good_text
        .split("pulse = [")
        .nth(1)
        .and_then(|t| t.split(',').next())
        .unwrap()
        .to_string();
    type CalibrationRow = (&'static str, Run, &'static str);
    let rows: Vec<CalibrationRow> = vec![
        (
            "control: a config naming the calibration",
            locate(&config_naming("rig.toml", None)),
            "\"calibration\":\"rig.toml#",
        ),
        (
            "a calibration file that does not exist",
            locate(&config_naming("missing.toml", None)),
            "key `chirp.calibration`",
        ),
        (
            "a calibration file that is not TOML",
            locate(&config_naming("prose.toml", Some("the pulses of our rig".into()))),
            "not a pulse calibration",
        ),
        (
            "a calibration of another format",
            locate(&config_naming(
                "format.toml",
                Some(good_text.replace("fishloc-pulse-calibration-1", "fishloc-pulse-calibration-9")),
            )),
            "format is \"fishloc-pulse-calibration-9\"",
        ),
        (
            "a calibration of another rig's speakers",
            locate(&config_naming(
                "names.toml",
                Some(good_text.replace("name = \"S2\"", "name = \"B2\"")),
            )),
            "speaker 1 is \"B2\", the configuration's is \"S2\"",
        ),
        (
            "a calibration at another sample rate",
            locate(&config_naming(
                "rate.toml",
                Some(good_text.replace("sample_rate_hz = 48000", "sample_rate_hz = 44100")),
            )),
            "made at 44100 Hz",
        ),
        (
            "a pulse holding nan",
            locate(&config_naming(
                "nan.toml",
                Some(good_text.replacen(&format!("pulse = [{first_pulse_value},"), "pulse = [nan,", 1)),
            )),
            "not finite, or only zeros",
        ),
        (
            "a lead as long as the pulses",
            locate(&config_naming(
                "lead.toml",
                Some(good_text.replace("lead_samples = 16", "lead_samples = 4000")),
            )),
            "lead_samples 4000 is not shorter",
        ),
        (
            "calibrate: a positions line without Z",
            calibrate(&dir.join("short.txt"), &dir.join("out.toml"), &recordings[..1]),
            "short.txt line 1: expected `FILE X Y Z`",
        ),
        (
            "calibrate: a recording the positions do not name",
            calibrate(&positions_file, &dir.join("out.toml"), std::slice::from_ref(&silent)),
            "silent.wav has no line in",
        ),
        (
            "calibrate: no positions file",
            calibrate(&dir.join("absent.txt"), &dir.join("out.toml"), &recordings[..1]),
            "cannot read",
        ),
    ];
    // Noise only, at a position: no chirp to learn from.
    std::fs::write(&positions_file, format!("{positions}silent.wav 0.5 0.5 1.0\n")).unwrap();
    let mut rows = rows;
    rows.push((
        "calibrate: recordings with no chirp",
        calibrate(&positions_file, &dir.join("out.toml"), &[silent]),
        "has no chirp usable for its pulse",
    ));
    let mut failures = Vec::new();
    println!("| pulse calibration | what the user sees |\n|---|---|");
    for (input, r, says) in rows {
        let control = input.starts_with("control");
        // The line that says it, the temporary directory left out.
        let said = if control {
            "a FIX record naming the calibration".to_string()
        } else {
            let line = r.stderr.lines().find(|l| l.contains(says)).unwrap_or("");
            line.replace(&format!("{}/", dir.display()), "")
        };
        println!("| {input} | exit {}: `{said}` |", r.code.unwrap_or(-1));
        let ok = if control {
            r.code == Some(0) && r.stdout.contains(says)
        } else {
            r.code.is_some_and(|c| c != 0) && !r.stderr.contains("panicked") && r.stderr.contains(says)
        };
        if !ok {
            failures.push(format!(
                "{input}: expected {says:?}, got exit {:?}: {} {}",
                r.code, r.stdout, r.stderr
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
