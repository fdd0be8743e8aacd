//! Regression suite: every recorded capture in `tests/golden/` must still give its expected
//! FIX record (`<name>.json` beside `<name>.wav`). Numbers may move by rounding-level amounts
//! (another CPU, another libm); anything else is a change of output: rebuild the expectations
//! with `tests/golden/update.sh` and say why in the commit.
//!
//! Every capture also has its provenance, `<name>.wav.provenance` (TOML): the `fishloc` command
//! line that made it, its settings restated (seed, position, SNR, clock offset, drift, multipath,
//! silent speakers, format), the commit that added it, and whether today's code still reproduces
//! it. The suite re-runs each command and requires the file back byte for byte, so a provenance
//! cannot drift from its recording. A recording that can no longer be reproduced says so
//! (`reproduces = "header"` and `why`, e.g. "rendered before commit X changed the simulator's
//! noise"); its command must then still give the same WAV header and length, and must differ.

mod common;

use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_json::Value;

use fishloc::io::wav;

/// Allowed difference for a number at `key`: 0.01-sample arrivals, and the positions and
/// clock bias those allow. The refinement's optimum is flat along a shift of a whole cluster of
/// paths, so rounding-level differences (x86_64 against the ARM1176's FFT and libm) move an
/// arrival by a few thousandths of a sample, a range by a tenth of a millimetre, and a position
/// (VDOP about 4) by up to a millimetre.
fn tolerance(key: &str) -> f64 {
    match key {
        "arrival_sample" => 0.01,
        "snr_db" => 0.05,
        "clock_bias_s" => 1e-6,
        "position_m" => 2e-3,
        "statistic" | "threshold" | "gdop" | "pdop" | "hdop" | "vdop" => 2e-3,
        _ => 5e-4,
    }
}

fn compare(path: &str, key: &str, got: &Value, want: &Value, problems: &mut Vec<String>) {
    match (got, want) {
        (Value::Number(g), Value::Number(w)) => {
            let (g, w) = (g.as_f64().unwrap(), w.as_f64().unwrap());
            if (g - w).abs() > tolerance(key) {
                problems.push(format!("{path}: {g} (expected {w})"));
            }
        }
        (Value::Object(g), Value::Object(w)) => {
            for k in g.keys().chain(w.keys()) {
                match (g.get(k), w.get(k)) {
                    (Some(a), Some(b)) => compare(&format!("{path}.{k}"), k, a, b, problems),
                    (a, b) => problems.push(format!("{path}.{k}: {a:?} (expected {b:?})")),
                }
            }
        }
        (Value::Array(g), Value::Array(w)) if g.len() == w.len() => {
            for (i, (a, b)) in g.iter().zip(w).enumerate() {
                compare(&format!("{path}[{i}]"), key, a, b, problems);
            }
        }
        _ if got == want => {}
        _ => problems.push(format!("{path}: {got} (expected {want})")),
    }
}

#[test]
fn recorded_captures_give_their_expected_records() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut wavs: Vec<_> = std::fs::read_dir(dir.join("tests/golden"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "wav"))
        .collect();
    wavs.sort();
    assert!(wavs.len() >= 4, "golden captures missing: {wavs:?}");
    let mut problems = Vec::new();
    for wav in &wavs {
        let relative = wav.strip_prefix(dir).unwrap();
        let out = common::fishloc()
            .current_dir(dir)
            .arg("locate")
            .arg(relative)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}: {}",
            relative.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let got: Value = serde_json::from_slice(&out.stdout).unwrap();
        let expected_path = wav.with_extension("json");
        let want: Value = serde_json::from_str(&std::fs::read_to_string(&expected_path).unwrap()).unwrap();
        compare(&relative.display().to_string(), "", &got, &want, &mut problems);
    }
    assert!(
        problems.is_empty(),
        "outputs changed (rebuild with tests/golden/update.sh if intended):\n{}",
        problems.join("\n")
    );
}

/// What a recording's `.provenance` file says (every key required; unknown keys refused).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Provenance {
    /// The exact command line, run from the repository root: `fishloc simulate ...` with every
    /// setting explicit (no reliance on today's defaults) and `-o` naming the recording itself.
    command: String,
    seed: u64,
    position_m: [f64; 3],
    snr_db: f64,
    clock_offset_s: f64,
    drift_ppm: f64,
    multipath: bool,
    silent: Vec<usize>,
    format: String,
    /// The commit that added the recording (40 hex digits).
    commit: String,
    reproduces: Reproduces,
    /// Why the command no longer gives the file exactly (required with `reproduces = "header"`).
    why: Option<String>,
    #[allow(dead_code)]
    note: Option<String>,
}

#[derive(Debug, Deserialize, PartialEq)]
#[serde(rename_all = "lowercase")]
enum Reproduces {
    /// The command writes the recording byte for byte.
    Exactly,
    /// Only the WAV header and length still agree.
    Header,
}

/// The golden recordings, sorted.
fn golden_wavs() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let mut wavs: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "wav"))
        .collect();
    wavs.sort();
    wavs
}

fn provenance_path(wav: &Path) -> PathBuf {
    let mut name = wav.file_name().unwrap().to_os_string();
    name.push(".provenance");
    wav.with_file_name(name)
}

/// The recording's provenance, read and checked against its own command line: the command is
/// `fishloc simulate`, states every setting once, writes (`-o`) to the recording's own path, and
/// its settings are the ones restated. Returns it with the command's arguments after `fishloc`.
fn provenance(wav: &Path) -> Result<(Provenance, Vec<String>), String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let path = provenance_path(wav);
    let path = path.strip_prefix(root).unwrap_or(&path);
    let text = std::fs::read_to_string(root.join(path)).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => format!(
            "{}: missing: every golden recording needs its provenance (how it was made)",
            path.display()
        ),
        _ => format!("{}: {e}", path.display()),
    })?;
    let p: Provenance = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let fail = |problem: String| Err(format!("{}: {problem}", path.display()));
    if p.commit.len() != 40 || !p.commit.chars().all(|c| c.is_ascii_hexdigit()) {
        return fail(format!("commit `{}` is not a 40-digit commit hash", p.commit));
    }
    match (&p.reproduces, &p.why) {
        (Reproduces::Header, None) => return fail("reproduces = \"header\" needs a `why`".into()),
        (Reproduces::Exactly, Some(_)) => return fail("a `why` with reproduces = \"exactly\"".into()),
        _ => {}
    }
    if p.command.contains(['"', '\'', '\\']) {
        return fail("the command is split on whitespace: no quotes".into());
    }
    let words: Vec<&str> = p.command.split_whitespace().collect();
    if words.len() < 2 || words[0] != "fishloc" || words[1] != "simulate" {
        return fail(format!("command `{}` is not `fishloc simulate ...`", p.command));
    }
    // Options as (name, value), from `--name value` and `--name=value`.
    let mut options: Vec<(&str, &str)> = Vec::new();
    let mut rest = words[2..].iter();
    while let Some(word) = rest.next() {
        let (name, value) = match word.split_once('=') {
            Some((name, value)) => (name, value),
            None => match rest.next() {
                Some(value) => (*word, *value),
                None => return fail(format!("`{word}` has no value")),
            },
        };
        options.push((name, value));
    }
    let values = |name: &str| {
        options
            .iter()
            .filter(|(n, _)| *n == name)
            .map(|(_, v)| *v)
            .collect::<Vec<_>>()
    };
    for (name, _) in &options {
        let known = [
            "--position",
            "--snr-db",
            "--clock-offset-s",
            "--drift-ppm",
            "--multipath",
            "--seed",
            "--silent",
            "--format",
            "-o",
        ];
        if !known.contains(name) {
            return fail(format!("option `{name}` is not one the provenance restates"));
        }
    }
    let one = |name: &str| -> Result<&str, String> {
        match values(name).as_slice() {
            [v] => Ok(*v),
            _ => Err(format!(
                "{}: the command must give `{name}` exactly once",
                path.display()
            )),
        }
    };
    let number = |name: &str| -> Result<f64, String> {
        one(name)?
            .parse::<f64>()
            .map_err(|e| format!("{}: `{name}`: {e}", path.display()))
    };
    let position: Vec<f64> = one("--position")?
        .split(',')
        .map(|v| {
            v.parse::<f64>()
                .map_err(|e| format!("{}: `--position`: {e}", path.display()))
        })
        .collect::<Result<_, _>>()?;
    let silent: Vec<usize> = values("--silent")
        .iter()
        .map(|v| {
            v.parse::<usize>()
                .map_err(|e| format!("{}: `--silent`: {e}", path.display()))
        })
        .collect::<Result<_, _>>()?;
    let seed = one("--seed")?
        .parse::<u64>()
        .map_err(|e| format!("{}: `--seed`: {e}", path.display()))?;
    let multipath = match one("--multipath")? {
        "on" => true,
        "off" => false,
        other => return fail(format!("`--multipath {other}`: on or off")),
    };
    let mismatches: Vec<String> = [
        ("seed", seed == p.seed),
        ("position_m", position.as_slice() == p.position_m.as_slice()),
        ("snr_db", number("--snr-db")? == p.snr_db),
        ("clock_offset_s", number("--clock-offset-s")? == p.clock_offset_s),
        ("drift_ppm", number("--drift-ppm")? == p.drift_ppm),
        ("multipath", multipath == p.multipath),
        ("silent", silent == p.silent),
        ("format", one("--format")? == p.format),
    ]
    .iter()
    .filter(|(_, agree)| !agree)
    .map(|(key, _)| key.to_string())
    .collect();
    if !mismatches.is_empty() {
        return fail(format!("{} disagree(s) with the command", mismatches.join(", ")));
    }
    let relative = wav.strip_prefix(root).unwrap();
    if Path::new(one("-o")?) != relative {
        return fail(format!(
            "the command writes to `{}`, not `{}`",
            one("-o")?,
            relative.display()
        ));
    }
    let args = words[1..].iter().map(|w| w.to_string()).collect();
    Ok((p, args))
}

/// The WAV layout each `--format` writes: channels, bits, float or integer.
fn layout(format: &str) -> Option<(u16, u16, hound::SampleFormat)> {
    match format {
        "s16" => Some((1, 16, hound::SampleFormat::Int)),
        "f32" => Some((1, 32, hound::SampleFormat::Float)),
        "s32-stereo" => Some((2, 32, hound::SampleFormat::Int)),
        _ => None,
    }
}

/// A WAV file's header: its spec and its length in frames.
fn header(path: &Path) -> (hound::WavSpec, u32) {
    let reader = hound::WavReader::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    (reader.spec(), reader.duration())
}

#[test]
fn every_golden_recording_has_a_provenance_that_agrees_with_its_command() {
    let wavs = golden_wavs();
    assert!(wavs.len() >= 4, "golden captures missing: {wavs:?}");
    let mut problems = Vec::new();
    for wav in &wavs {
        match provenance(wav) {
            Ok((p, _)) => {
                let (spec, _) = header(wav);
                match layout(&p.format) {
                    Some(want) if want == (spec.channels, spec.bits_per_sample, spec.sample_format) => {}
                    _ => problems.push(format!(
                        "{}: format `{}` but the file is {spec:?}",
                        wav.display(),
                        p.format
                    )),
                }
            }
            Err(e) => problems.push(e),
        }
    }
    // No provenance without its recording either.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "provenance") && !path.with_extension("").is_file() {
            problems.push(format!("{}: no recording beside it", path.display()));
        }
    }
    assert!(problems.is_empty(), "golden provenance:\n{}", problems.join("\n"));
}

/// The recordings were made on x86_64. Another platform's libm (musl's under qemu-arm in CI) may
/// round a sine's last bit the other way, which moves a sample by at most one 16-bit step; there,
/// and only there, that much is accepted.
fn within_a_step_elsewhere(made: &Path, stored: &Path, same_header: bool) -> bool {
    if cfg!(target_arch = "x86_64") || !same_header {
        return false;
    }
    let (made, stored) = (wav::read(made).unwrap(), wav::read(stored).unwrap());
    made.interleaved.len() == stored.interleaved.len()
        && made
            .interleaved
            .iter()
            .zip(&stored.interleaved)
            .all(|(a, b)| (a - b).abs() <= 1.0 / 32768.0)
}

#[test]
fn provenance_commands_reproduce_the_recordings() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out_dir = tempfile::tempdir().unwrap();
    let mut problems = Vec::new();
    for wav in golden_wavs() {
        let (p, mut args) = match provenance(&wav) {
            Ok(found) => found,
            Err(e) => {
                problems.push(e);
                continue;
            }
        };
        let name = wav.file_name().unwrap();
        let output = out_dir.path().join(name);
        let o = args.iter().position(|a| a == "-o").expect("checked by provenance()");
        args[o + 1] = output.display().to_string();
        let run = common::fishloc().current_dir(dir).args(&args).output().unwrap();
        if !run.status.success() {
            problems.push(format!(
                "{}: `{}` failed: {}",
                name.display(),
                p.command,
                String::from_utf8_lossy(&run.stderr).trim()
            ));
            continue;
        }
        let (got, want) = (std::fs::read(&output).unwrap(), std::fs::read(&wav).unwrap());
        let same_header = header(&output) == header(&wav);
        match p.reproduces {
            Reproduces::Exactly if got != want && !within_a_step_elsewhere(&output, &wav, same_header) => {
                let differing = got.iter().zip(&want).filter(|(a, b)| a != b).count();
                let first = got
                    .iter()
                    .zip(&want)
                    .position(|(a, b)| a != b)
                    .unwrap_or(got.len().min(want.len()));
                problems.push(format!(
                    "{}: `{}` no longer writes it: {} vs {} bytes, {differing} differ, the first at byte {first}{}; \
                     if a change meant to alter the simulator's output, say so in the provenance \
                     (reproduces = \"header\", why = ...)",
                    name.display(),
                    p.command,
                    got.len(),
                    want.len(),
                    if same_header { "" } else { " (header differs too)" },
                ));
            }
            Reproduces::Header if got == want => problems.push(format!(
                "{}: `{}` writes it exactly again: set reproduces = \"exactly\" and drop the `why`",
                name.display(),
                p.command
            )),
            Reproduces::Header if !same_header => problems.push(format!(
                "{}: `{}` no longer gives even its header: {:?} vs {:?}",
                name.display(),
                p.command,
                header(&output),
                header(&wav)
            )),
            _ => {}
        }
    }
    assert!(problems.is_empty(), "golden provenance:\n{}", problems.join("\n"));
}
