//! Shared test helpers: where the authors' reference files and the eval-dev recordings are.
#![allow(dead_code)]

use std::path::PathBuf;

/// The reference transmitter files: `$FISHLOC_REFERENCE_DIR`, else `../shared/reference` beside
/// the checkout. Absent: `None` with a note (the caller skips), except under CI, where their
/// absence fails the test.
pub fn reference_dir() -> Option<PathBuf> {
    shared_dir(
        "FISHLOC_REFERENCE_DIR",
        "reference",
        "10ms_chirp_seq.wav",
        "reference files",
    )
}

/// The eval-dev recordings with their truth: `$FISHLOC_EVAL_DEV_DIR`, else `../shared/eval-dev`;
/// absent, as [`reference_dir`].
pub fn eval_dev_dir() -> Option<PathBuf> {
    shared_dir("FISHLOC_EVAL_DEV_DIR", "eval-dev", "truth.jsonl", "eval-dev recordings")
}

/// `$var`, else `../shared/<folder>`, when it holds `probe`.
fn shared_dir(var: &str, folder: &str, probe: &str, what: &str) -> Option<PathBuf> {
    let dir = std::env::var_os(var)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared").join(folder));
    if dir.join(probe).is_file() {
        return Some(dir);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{what} not found in {} (set {var}); required under CI", dir.display());
    }
    eprintln!("SKIPPED: {what} not found in {} (set {var})", dir.display());
    None
}

/// The `fishloc` binary under test. A cross-compiled run (cross/build-arm.sh) sets
/// `FISHLOC_TEST_RUNNER` (e.g. `qemu-arm -cpu arm1176`) to run it through the same emulator.
pub fn fishloc() -> std::process::Command {
    let binary = env!("CARGO_BIN_EXE_fishloc");
    let runner = std::env::var("FISHLOC_TEST_RUNNER").unwrap_or_default();
    let mut parts = runner.split_whitespace();
    match parts.next() {
        Some(emulator) => {
            let mut command = std::process::Command::new(emulator);
            command.args(parts).arg(binary);
            command
        }
        None => std::process::Command::new(binary),
    }
}

/// Width and height of a PNG file, from its signature and IHDR chunk (panics if it is not one).
pub fn png_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.len() > 33, "{}: too short for a PNG", path.display());
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}: PNG signature", path.display());
    assert_eq!(&bytes[12..16], b"IHDR", "{}: first chunk", path.display());
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    assert_eq!(
        &bytes[bytes.len() - 8..bytes.len() - 4],
        b"IEND",
        "{}: PNG end",
        path.display()
    );
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

/// What a microphone at `receiver` records of a multi-channel transmitter file started `start_s`
/// into the window: channel i delayed by speaker i's exact flight time (band-limited fractional
/// delay, as the speaker's DAC plays it), spread as 1/range, plus a little seeded noise.
pub fn hear_transmission(
    config: &fishloc::config::Config,
    tx: &fishloc::io::wav::WavAudio,
    receiver: [f64; 3],
    start_s: f64,
    seed: u64,
) -> Vec<f32> {
    use fishloc::config::distance;
    use fishloc::core::signal::chirp::Chirp;
    let fs = config.fs();
    let mut out = vec![0.0f32; config.window_samples()];
    for (ch, speaker) in config.speakers.iter().enumerate() {
        let channel: Vec<f32> = tx.interleaved.iter().skip(ch).step_by(tx.channels).copied().collect();
        // Only the span where the channel plays, rendered through the simulator's tabulated kernel:
        // evaluating `Chirp::value_at` over a whole channel is what made these tests slow under qemu.
        let Some(first) = channel.iter().position(|v| *v != 0.0) else {
            continue;
        };
        let last = channel.iter().rposition(|v| *v != 0.0).unwrap_or(first);
        let played = Chirp::from_samples(&channel[first..=last], fs, 4500.0, 8500.0).unwrap();
        let range = distance(speaker.position_m, receiver);
        let arrival_s = start_s + range / config.sound_speed_m_s + first as f64 / fs;
        fishloc::sim::tank::add_arrival(&mut out, &played, arrival_s, 0.2 / range, fs);
    }
    let mut state = seed;
    for v in out.iter_mut() {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *v += ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 1e-3;
    }
    out
}

/// Six speakers on the authors' tank wall (eval-dev's geometry B), each weighed with `sigma_m`,
/// the command chirp after their sequence.
pub fn six_speaker_config(sigma_m: f64) -> fishloc::config::Config {
    let mut config = fishloc::config::Config::default();
    let positions = [
        [3.2841, 0.88, 0.35],
        [0.88, 3.2841, 2.3],
        [-2.4042, 2.4042, 1.1],
        [-3.2841, -0.88, 2.45],
        [-0.88, -3.2841, 0.6],
        [2.4042, -2.4042, 1.75],
    ];
    config.speakers = positions
        .iter()
        .enumerate()
        .map(|(i, &position_m)| fishloc::config::Speaker {
            name: format!("S{}", i + 1),
            position_m,
            sigma_m,
        })
        .collect();
    config.commands.at_s = 1.6;
    config
}
