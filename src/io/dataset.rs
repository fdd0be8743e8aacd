//! A directory of recordings with their ground truth, for `fishloc eval --dataset`: `truth.jsonl`,
//! an optional `index.jsonl` and the geometry JSON files they name (docs/DATASETS.md).
//!
//! Input: a directory and a base configuration. Output: a [`Dataset`] (each recording's path, the
//! truth columns a scorer may read, and its configuration: the base with the geometry's speakers,
//! sequence timing, sample rate, sound speed, tank and window), or a [`DatasetError`] naming the
//! file and the line or key. Of a truth line only `file`, `config`, `pos`, `expected`, `kind`,
//! `snr_db`, `ppm`, `format` and `gdop` are read; whatever else a generator writes there (the
//! channel it drew) is skipped unparsed, and nothing of the truth reaches the locator.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::de::IgnoredAny;
use serde::Deserialize;

use crate::config::{Config, ConfigError, Speaker, Tank};
use crate::core::solution::dop_at;

/// The truth file every dataset has.
pub const TRUTH_FILE: &str = "truth.jsonl";
/// The receiver's side of the truth (`file` → `config`), optional.
pub const INDEX_FILE: &str = "index.jsonl";

/// Chirp offsets (samples) may differ this much from equal steps: fishloc's sequence has one
/// stagger, and a difference smaller than this moves no arrival measurably.
const OFFSET_TOLERANCE_SAMPLES: f64 = 0.01;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: {problem}")]
    Line { path: String, line: usize, problem: String },
    #[error("{path}: {message}")]
    GeometryParse { path: String, message: String },
    #[error("{path}: key `{key}`: {problem}")]
    Geometry { path: String, key: String, problem: String },
    #[error("{path}: the configuration it gives is refused: key `{key}`: {problem}")]
    GeometryConfig { path: String, key: String, problem: String },
}

/// What a recording should give.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Expected {
    Fix,
    NoFix,
    NoSignal,
}

/// The columns of one truth line a scorer reads.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Truth {
    pub file: String,
    pub config: String,
    /// The true position (m); required when `expected` is `fix`.
    #[serde(default)]
    pub pos: Option<[f64; 3]>,
    pub expected: Expected,
    #[serde(default)]
    pub kind: Option<String>,
    #[serde(default)]
    pub snr_db: Option<f64>,
    #[serde(default)]
    pub ppm: Option<f64>,
    #[serde(default)]
    pub format: Option<String>,
    /// GDOP at the true position from the speakers heard there. [`load`] fills it in from the
    /// configuration's speakers when the line has none.
    #[serde(default)]
    pub gdop: Option<f64>,
}

/// One `index.jsonl` line.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct IndexEntry {
    pub file: String,
    pub config: String,
}

/// One recording to locate and score.
#[derive(Debug, Clone)]
pub struct Recording {
    pub path: PathBuf,
    pub truth: Truth,
    /// Index into [`Dataset::configs`].
    pub config: usize,
}

#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    /// Each geometry file named, with the configuration built from it.
    pub configs: Vec<(String, Config)>,
    /// In `truth.jsonl`'s order.
    pub recordings: Vec<Recording>,
}

/// Reads the dataset in `dir`, each geometry applied on top of `base`.
pub fn load(dir: &Path, base: &Config) -> Result<Dataset, DatasetError> {
    let truth_path = dir.join(TRUTH_FILE);
    let truth_label = truth_path.display().to_string();
    let truths = parse_truth(&read(&truth_path)?, &truth_label)?;
    let index_path = dir.join(INDEX_FILE);
    if index_path.exists() {
        let index_label = index_path.display().to_string();
        check_index(&parse_index(&read(&index_path)?, &index_label)?, &truths, &index_label)?;
    }
    let mut configs: Vec<(String, Config)> = Vec::new();
    let mut recordings = Vec::with_capacity(truths.len());
    for (line, mut truth) in truths {
        let at = |problem: String| DatasetError::Line {
            path: truth_label.clone(),
            line,
            problem,
        };
        let path = dir.join(&truth.file);
        if !path.is_file() {
            return Err(at(format!(
                "recording `{}` does not exist in {}",
                truth.file,
                dir.display()
            )));
        }
        let config = match configs.iter().position(|(name, _)| *name == truth.config) {
            Some(i) => i,
            None => {
                let geometry_path = dir.join(&truth.config);
                let text = std::fs::read_to_string(&geometry_path).map_err(|e| {
                    at(format!(
                        "config `{}`: cannot read {}: {e}",
                        truth.config,
                        geometry_path.display()
                    ))
                })?;
                let config = geometry_config(&text, &geometry_path.display().to_string(), base)?;
                configs.push((truth.config.clone(), config));
                configs.len() - 1
            }
        };
        if truth.gdop.is_none() {
            let speakers = configs[config].1.speaker_positions();
            truth.gdop = truth.pos.and_then(|p| dop_at(&speakers, p)).map(|d| d.gdop);
        }
        recordings.push(Recording { path, truth, config });
    }
    Ok(Dataset {
        dir: dir.to_path_buf(),
        configs,
        recordings,
    })
}

fn read(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(|source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The non-blank lines of a JSON Lines text, parsed, with their 1-based line numbers.
fn json_lines<'a, T: Deserialize<'a>>(text: &'a str, label: &str) -> Result<Vec<(usize, T)>, DatasetError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map(|v| (i + 1, v)).map_err(|e| {
                // serde_json counts lines inside the one line it was given: keep the column only.
                let text = e.to_string();
                let message = text.rsplit_once(" at line ").map_or(text.as_str(), |(m, _)| m);
                DatasetError::Line {
                    path: label.to_string(),
                    line: i + 1,
                    problem: format!("{message} (column {})", e.column()),
                }
            })
        })
        .collect()
}

/// Parses `truth.jsonl` text; `label` names it in errors. Each recording once, and a position
/// wherever one is expected.
pub fn parse_truth(text: &str, label: &str) -> Result<Vec<(usize, Truth)>, DatasetError> {
    let truths: Vec<(usize, Truth)> = json_lines(text, label)?;
    let mut seen = HashMap::new();
    for (line, t) in &truths {
        let at = |problem: String| DatasetError::Line {
            path: label.to_string(),
            line: *line,
            problem,
        };
        if let Some(first) = seen.insert(t.file.as_str(), *line) {
            return Err(at(format!("recording `{}` is already listed on line {first}", t.file)));
        }
        match t.pos {
            None if t.expected == Expected::Fix => {
                return Err(at("`expected` is `fix` but `pos` is missing or null".into()));
            }
            Some(p) if !p.iter().all(|v| v.is_finite()) => {
                return Err(at("`pos` must be three finite numbers (m)".into()));
            }
            _ => {}
        }
        if t.gdop.is_some_and(|g| g.is_nan() || g < 0.0) {
            return Err(at("`gdop` must be a number >= 0".into()));
        }
    }
    Ok(truths)
}

/// Parses `index.jsonl` text; `label` names it in errors.
pub fn parse_index(text: &str, label: &str) -> Result<Vec<(usize, IndexEntry)>, DatasetError> {
    json_lines(text, label)
}

/// The index must list the truth's recordings, each with the truth's config.
fn check_index(index: &[(usize, IndexEntry)], truths: &[(usize, Truth)], label: &str) -> Result<(), DatasetError> {
    let truth_configs: HashMap<&str, &str> = truths
        .iter()
        .map(|(_, t)| (t.file.as_str(), t.config.as_str()))
        .collect();
    let mut listed = 0;
    for (line, entry) in index {
        let problem = match truth_configs.get(entry.file.as_str()) {
            None => format!("recording `{}` has no line in {TRUTH_FILE}", entry.file),
            Some(&config) if config != entry.config => {
                format!(
                    "`{}` has config `{}` here but `{config}` in {TRUTH_FILE}",
                    entry.file, entry.config
                )
            }
            Some(_) => {
                listed += 1;
                continue;
            }
        };
        return Err(DatasetError::Line {
            path: label.to_string(),
            line: *line,
            problem,
        });
    }
    if listed != truth_configs.len() {
        let missing = truths
            .iter()
            .find(|(_, t)| !index.iter().any(|(_, e)| e.file == t.file))
            .map_or(String::new(), |(_, t)| t.file.clone());
        return Err(DatasetError::Line {
            path: label.to_string(),
            line: index.last().map_or(0, |(l, _)| *l),
            problem: format!(
                "lists {listed} of the {} recordings in {TRUTH_FILE} (`{missing}` is missing)",
                truth_configs.len()
            ),
        });
    }
    Ok(())
}

/// A geometry file: what the transmitter and the tank are. Only `speakers` is required; a key
/// left out keeps the base configuration's value.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Geometry {
    /// Informational.
    #[serde(default, rename = "name")]
    _name: Option<IgnoredAny>,
    #[serde(default)]
    fs: Option<u32>,
    #[serde(default)]
    sound_speed: Option<f64>,
    /// The chirp the transmitter played, informational: fishloc makes its template from `chirp`
    /// and the base configuration's sweep (or the base's own `chirp.template_wav`).
    #[serde(default, rename = "template")]
    _template: Option<IgnoredAny>,
    #[serde(default)]
    chirp: Option<GeometryChirp>,
    /// When given, must equal the step between consecutive `chirp_offset_samples`.
    #[serde(default)]
    slot_spacing_samples: Option<f64>,
    #[serde(default)]
    recording_s: Option<f64>,
    #[serde(default)]
    tank: Option<GeometryTank>,
    speakers: Vec<GeometrySpeaker>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GeometryChirp {
    f0_hz: f64,
    f1_hz: f64,
    duration_s: f64,
    #[serde(default)]
    samples: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GeometryTank {
    radius: f64,
    depth: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GeometrySpeaker {
    /// Names the speaker `S<id>` (default: its place in the list, from 1).
    #[serde(default)]
    id: Option<u32>,
    pos: [f64; 3],
    /// Informational: `chirp_offset_samples` places the chirp.
    #[serde(default, rename = "slot")]
    _slot: Option<IgnoredAny>,
    chirp_offset_samples: f64,
}

/// `a` is within `tolerance` of `b` (false for NaN).
fn within(a: f64, b: f64, tolerance: f64) -> bool {
    (a - b).abs() <= tolerance
}

/// The configuration a geometry file's text gives on top of `base`; `label` names the file in
/// errors. Speakers are taken in the order listed, which must be their play order at equal
/// steps; each keeps the `sigma_m` of the base's speaker in its place (or of its last). The
/// command chirp moves later by as much as the sequence grew and the transmitter's channel map
/// gets one channel per speaker: neither takes part in locating, but the configuration must
/// stay valid.
pub fn geometry_config(text: &str, label: &str, base: &Config) -> Result<Config, DatasetError> {
    let geometry: Geometry = serde_json::from_str(text).map_err(|e| DatasetError::GeometryParse {
        path: label.to_string(),
        message: e.to_string(),
    })?;
    let refuse = |key: &str, problem: String| DatasetError::Geometry {
        path: label.to_string(),
        key: key.to_string(),
        problem,
    };
    let mut config = base.clone();
    if let Some(fs) = geometry.fs {
        if fs != base.sample_rate_hz && base.chirp.template.is_some() {
            return Err(refuse(
                "fs",
                format!(
                    "{fs} Hz differs from the base configuration's {} Hz, at which its chirp.template_wav was read",
                    base.sample_rate_hz
                ),
            ));
        }
        config.sample_rate_hz = fs;
    }
    if let Some(c) = geometry.sound_speed {
        config.sound_speed_m_s = c;
    }
    if let Some(chirp) = &geometry.chirp {
        if let Some(samples) = chirp.samples {
            let implied = chirp.duration_s * config.fs();
            if !within(samples, implied, 0.5) {
                return Err(refuse(
                    "chirp.samples",
                    format!(
                        "{samples} does not match duration_s {} at {} Hz",
                        chirp.duration_s,
                        config.fs()
                    ),
                ));
            }
        }
        config.chirp.start_hz = chirp.f0_hz;
        config.chirp.end_hz = chirp.f1_hz;
        config.chirp.duration_s = chirp.duration_s;
    }
    if let Some(window_s) = geometry.recording_s {
        config.capture.window_s = window_s;
    }
    if let Some(tank) = &geometry.tank {
        let margin_m = match base.tank {
            Tank::Cylinder { margin_m, .. } | Tank::Box { margin_m, .. } => margin_m,
        };
        config.tank = Tank::Cylinder {
            radius_m: tank.radius,
            depth_m: tank.depth,
            margin_m,
        };
    }
    config.speakers = geometry
        .speakers
        .iter()
        .enumerate()
        .map(|(i, s)| Speaker {
            name: format!("S{}", s.id.unwrap_or(i as u32 + 1)),
            position_m: s.pos,
            sigma_m: base
                .speakers
                .get(i)
                .or(base.speakers.last())
                .map_or(0.03, |b| b.sigma_m),
        })
        .collect();
    let offsets: Vec<f64> = geometry.speakers.iter().map(|s| s.chirp_offset_samples).collect();
    if let Some(first) = offsets.first() {
        if !(first.is_finite() && *first >= 0.0) {
            return Err(refuse(
                "speakers[0].chirp_offset_samples",
                format!("{first} must be a finite number >= 0"),
            ));
        }
        config.sequence.first_chirp_s = first / config.fs();
    }
    if offsets.len() >= 2 {
        let step = offsets[1] - offsets[0];
        for (i, &offset) in offsets.iter().enumerate() {
            let on_step = offsets[0] + i as f64 * step;
            if !(step > 0.0 && (offset - on_step).abs() <= OFFSET_TOLERANCE_SAMPLES) {
                return Err(refuse(
                    &format!("speakers[{i}].chirp_offset_samples"),
                    format!(
                        "{offset} is not {on_step}: fishloc plays the speakers in the order listed, at equal steps \
                         (sequence.stagger_s), here {step} samples"
                    ),
                ));
            }
        }
        if let Some(spacing) = geometry.slot_spacing_samples {
            if !within(spacing, step, OFFSET_TOLERANCE_SAMPLES) {
                return Err(refuse(
                    "slot_spacing_samples",
                    format!("{spacing} differs from the step between the speakers' chirp_offset_samples, {step}"),
                ));
            }
        }
        config.sequence.stagger_s = step / config.fs();
    }
    let sequence_s = |c: &Config| {
        c.sequence.first_chirp_s + (c.speakers.len().max(1) - 1) as f64 * c.sequence.stagger_s + c.chirp.duration_s
    };
    let grown_s = sequence_s(&config) - sequence_s(base);
    if grown_s > 0.0 {
        config.commands.at_s += grown_s;
        config.commands.burst.at_s += grown_s;
        // A dataset's recordings carry no bursts; one the window cannot hold is not listened for.
        if config.burst_end_s() > config.capture.window_s {
            config.commands.scheme = crate::config::CommandScheme::Chirps;
        }
    }
    if config.commands.speaker >= config.speakers.len() {
        config.commands.speaker = 0;
    }
    if config.transmit.channel_map.len() != config.speakers.len() {
        let n = config.speakers.len().min(usize::from(u16::MAX));
        config.transmit.channel_map = (0..n as u16).collect();
        config.transmit.channels = config.transmit.channels.max(n as u16);
    }
    config.validated(label).map_err(|e| match e {
        ConfigError::Invalid { key, problem, .. } => DatasetError::GeometryConfig {
            path: label.to_string(),
            key,
            problem,
        },
        other => DatasetError::GeometryParse {
            path: label.to_string(),
            message: other.to_string(),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Geometry B of ../shared/eval-dev, shortened to its keys.
    const SIX_SPEAKERS: &str = r#"{"name": "B", "fs": 48000, "sound_speed": 1480.0, "template": "t.wav",
        "chirp": {"f0_hz": 4500, "f1_hz": 8500, "duration_s": 0.01, "samples": 480},
        "slot_spacing_samples": 9600, "recording_s": 2.5, "tank": {"radius": 3.65, "depth": 2.7},
        "speakers": [
          {"id": 1, "pos": [3.2841, 0.88, 0.35], "slot": 0, "chirp_offset_samples": 9600},
          {"id": 2, "pos": [0.88, 3.2841, 2.3], "slot": 1, "chirp_offset_samples": 19200},
          {"id": 3, "pos": [-2.4042, 2.4042, 1.1], "slot": 2, "chirp_offset_samples": 28800},
          {"id": 4, "pos": [-3.2841, -0.88, 2.45], "slot": 3, "chirp_offset_samples": 38400},
          {"id": 5, "pos": [-0.88, -3.2841, 0.6], "slot": 4, "chirp_offset_samples": 48000},
          {"id": 6, "pos": [2.4042, -2.4042, 1.75], "slot": 5, "chirp_offset_samples": 57600}]}"#;

    fn geometry_error(text: &str) -> String {
        geometry_config(text, "g.json", &Config::default())
            .expect_err("the geometry should be refused")
            .to_string()
    }

    #[test]
    fn a_geometry_sets_speakers_sequence_and_keeps_the_rest() {
        let base = Config::default();
        let c = geometry_config(SIX_SPEAKERS, "g.json", &base).unwrap();
        assert_eq!(c.speakers.len(), 6);
        assert_eq!(c.speakers[4].name, "S5");
        assert_eq!(c.speakers[4].position_m, [-0.88, -3.2841, 0.6]);
        assert!((c.sequence.first_chirp_s - 0.2).abs() < 1e-12 && (c.sequence.stagger_s - 0.2).abs() < 1e-12);
        // The command chirp follows the longer sequence, as eval-dev's geometry_B.toml has it.
        assert!((c.commands.at_s - 1.6).abs() < 1e-9, "{}", c.commands.at_s);
        assert_eq!(c.transmit.channel_map, [0, 1, 2, 3, 4, 5]);
        assert_eq!(c.detection.threshold_db, base.detection.threshold_db);
        let moved = SIX_SPEAKERS
            .replace("\"sound_speed\": 1480.0", "\"sound_speed\": 1500.0")
            .replace("\"radius\": 3.65", "\"radius\": 3.0")
            .replace("\"recording_s\": 2.5", "\"recording_s\": 3.0");
        let c = geometry_config(&moved, "g.json", &base).unwrap();
        assert_eq!((c.sound_speed_m_s, c.capture.window_s), (1500.0, 3.0));
        assert!(matches!(c.tank, Tank::Cylinder { radius_m, .. } if radius_m == 3.0));
    }

    #[test]
    fn what_fishloc_cannot_represent_is_named() {
        let e = geometry_error(&SIX_SPEAKERS.replace("28800", "28900"));
        assert!(
            e.starts_with("g.json: key `speakers[2].chirp_offset_samples`") && e.contains("equal steps"),
            "{e}"
        );
        let e =
            geometry_error(&SIX_SPEAKERS.replace("\"slot_spacing_samples\": 9600", "\"slot_spacing_samples\": 4800"));
        assert!(e.contains("key `slot_spacing_samples`"), "{e}");
        let e = geometry_error(&SIX_SPEAKERS.replace("\"samples\": 480", "\"samples\": 960"));
        assert!(e.contains("key `chirp.samples`"), "{e}");
        let e = geometry_error(&SIX_SPEAKERS.replace("\"depth\": 2.7", "\"depth\": 2.7, \"shape\": \"box\""));
        assert!(e.starts_with("g.json: ") && e.contains("unknown field `shape`"), "{e}");
        let e = geometry_error(&SIX_SPEAKERS.replace("\"depth\": 2.7", "\"depth\": -2.7"));
        assert!(e.contains("refused: key `tank.depth_m`"), "{e}");
        let e = geometry_error("{\"fs\": 48000}");
        assert!(e.contains("missing field `speakers`"), "{e}");
    }

    #[test]
    fn bad_truth_lines_are_named_by_line() {
        let good = r#"{"file": "a.wav", "config": "g.json", "expected": "fix", "pos": [0, 0, 1], "mic": {"q": 2}}"#;
        let error = |text: String| parse_truth(&text, "truth.jsonl").unwrap_err().to_string();
        assert_eq!(parse_truth(good, "t").unwrap()[0].1.pos, Some([0.0, 0.0, 1.0]));
        let e = error(format!("{good}\n\nnot json"));
        assert_eq!(e, "truth.jsonl:3: expected ident (column 2)");
        let e = error(good.replace("\"expected\": \"fix\", ", ""));
        assert!(e.starts_with("truth.jsonl:1: missing field `expected`"), "{e}");
        let e = error(good.replace("\"pos\": [0, 0, 1]", "\"pos\": null"));
        assert!(e.contains("`pos` is missing or null"), "{e}");
        let e = error(good.replace("\"fix\"", "\"maybe\""));
        assert!(e.contains("unknown variant `maybe`"), "{e}");
        let e = error(format!("{good}\n{good}"));
        assert!(
            e.starts_with("truth.jsonl:2: recording `a.wav` is already listed on line 1"),
            "{e}"
        );
    }

    #[test]
    fn load_checks_files_configs_and_the_index() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("g.json"), SIX_SPEAKERS).unwrap();
        std::fs::write(d.join("a.wav"), b"").unwrap();
        let line = |file: &str, config: &str| {
            format!(r#"{{"file": "{file}", "config": "{config}", "expected": "fix", "pos": [0.5, 0, 1]}}"#)
        };
        let error = |truth: String, index: Option<&str>| {
            std::fs::write(d.join(TRUTH_FILE), truth).unwrap();
            match index {
                Some(text) => std::fs::write(d.join(INDEX_FILE), text).unwrap(),
                None => std::fs::remove_file(d.join(INDEX_FILE)).unwrap_or(()),
            }
            load(d, &Config::default()).map(|_| ()).map_err(|e| e.to_string())
        };
        error(line("a.wav", "g.json"), None).unwrap();
        let e = error(
            format!("{}\n{}", line("a.wav", "g.json"), line("b.wav", "g.json")),
            None,
        )
        .unwrap_err();
        assert!(e.contains("truth.jsonl:2: recording `b.wav` does not exist"), "{e}");
        let e = error(line("a.wav", "h.json"), None).unwrap_err();
        assert!(e.contains("truth.jsonl:1: config `h.json`: cannot read"), "{e}");
        let e = error(
            line("a.wav", "g.json"),
            Some(r#"{"file": "a.wav", "config": "h.json"}"#),
        )
        .unwrap_err();
        assert!(
            e.contains("index.jsonl:1: `a.wav` has config `h.json` here but `g.json`"),
            "{e}"
        );
        error(
            line("a.wav", "g.json"),
            Some(r#"{"file": "a.wav", "config": "g.json"}"#),
        )
        .unwrap();
        // The GDOP at the true position comes from the geometry when the line has none.
        let dataset = load(d, &Config::default()).unwrap();
        let speakers = dataset.configs[0].1.speaker_positions();
        let expected = dop_at(&speakers, [0.5, 0.0, 1.0]).unwrap().gdop;
        assert_eq!(dataset.recordings[0].truth.gdop, Some(expected));
    }
}
