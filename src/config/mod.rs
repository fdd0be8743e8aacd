//! Configuration: `config/fishloc.toml` parsed with serde + toml and then validated.
//!
//! Input: TOML text (reading a file and its chirp template is [`crate::io::config_file`]'s).
//! Output: a [`Config`] whose every value has been checked, or a [`ConfigError`] that names the
//! offending key and the problem. Every section and key is required and unknown keys are refused,
//! so a typo never silently falls back to a default. [`Config::setup`] hands the core the part it
//! needs; the core's types are this schema's sections, and the core never imports this module.
//!
//! May import: [`crate::core`]. Never: files, devices, threads, clocks (this is a schema).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use crate::core::capture::{AutoKeyword, ChannelChoice};
use crate::core::geometry::rms_distance_from_best_plane;
pub use crate::core::geometry::{distance, Tank};
pub use crate::core::setup::{
    CaptureSettings, ChirpSpec, CommandChirpSpec, CommandSettings, DetectionSettings, SequenceTiming, Setup,
    SolverLimits, Speaker,
};

/// The default configuration shipped in `config/fishloc.toml`: the authors' tank.
pub const DEFAULT_TOML: &str = include_str!("../../config/fishloc.toml");

/// Smallest distance (m) two speakers may be apart before they count as coincident.
const MIN_SPEAKER_SEPARATION_M: f64 = 0.05;
/// Smallest rms distance (m) of the speakers from their best-fit plane.
const MIN_OUT_OF_PLANE_M: f64 = 0.05;
/// Largest speaker coordinate (m): far beyond any tank, and small enough that the geometry
/// checks' sums of squares cannot overflow to NaN.
const MAX_COORDINATE_M: f64 = 1.0e4;
/// Most samples one capture window may hold (87 s at 48 kHz): the matched filter's buffers are
/// sized by it once, and the Pi Zero has 512 MB.
pub const MAX_WINDOW_SAMPLES: usize = 1 << 22;
/// Most Gauss-Newton iterations per fit: a non-converging fit costs at most this many steps.
pub const MAX_SOLVER_ITERATIONS: usize = 1000;
/// Most refinement passes (`detection.refine_passes`): each one costs a fit per chirp.
pub const MAX_REFINE_PASSES: usize = 5;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: String, message: String },
    #[error("config {path}: key `{key}`: {problem}")]
    Invalid { path: String, key: String, problem: String },
    #[error("config {path}: key `chirp.template_wav`: {message}")]
    Template { path: String, message: String },
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub sound_speed_m_s: f64,
    pub sample_rate_hz: u32,
    pub chirp: ChirpSpec,
    pub sequence: SequenceTiming,
    pub speakers: Vec<Speaker>,
    pub tank: Tank,
    pub capture: CaptureSettings,
    pub detection: DetectionSettings,
    pub solver: SolverLimits,
    pub audio: AudioConfig,
    pub schedule: ScheduleConfig,
    pub drift: DriftConfig,
    pub fins: FinsConfig,
    pub commands: CommandSettings,
    pub output: OutputConfig,
    pub transmit: TransmitConfig,
}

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

/// When the transmitter plays: every `period_s`, `offset_s` into each period, periods aligned
/// to the Unix epoch (NTP wall clock, UTC).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleConfig {
    pub period_s: f64,
    pub offset_s: f64,
}

/// Tracking of the receiver clock's offset and drift from accepted fixes.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriftConfig {
    /// Accepted fixes in the fit.
    pub window: usize,
    pub max_jump_s: f64,
    pub max_drift_ppm: f64,
    /// Consecutive mutually consistent jumps that count as a real clock step.
    pub reinit_after: usize,
}

/// Fin actuation: BCM pins, timing and fail-safe limits.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FinsConfig {
    pub tail_pin: u8,
    pub left_pin: u8,
    pub right_pin: u8,
    /// Whether a fin is on when its pin is high.
    pub active_high: bool,
    pub command_duration_s: f64,
    pub timeout_s: f64,
    pub watchdog_s: f64,
    pub tail: FinPatternConfig,
    pub left: FinPatternConfig,
    pub right: FinPatternConfig,
}

/// One fin's oscillation while it is active: on for `duty` of each `1 / frequency_hz` period.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FinPatternConfig {
    pub frequency_hz: f64,
    pub duty: f64,
}

/// Where the daemon's per-cycle records go.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// The results log: one JSON line appended per cycle.
    pub results_log: String,
}

/// The transmitter's output device (`fishloc transmit --play` on the Pi 4).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransmitConfig {
    /// cpal output device name ("default" or a card name as cpal lists it).
    pub device: String,
    /// Channels the device is opened with (at least the highest mapped channel + 1).
    pub channels: u16,
    /// Device channel (0-based) of each speaker, in play order.
    pub channel_map: Vec<u16>,
}

/// Highest BCM GPIO number on the Raspberry Pi header.
const MAX_BCM_PIN: u8 = 27;
/// Highest fin oscillation frequency: the pattern is produced by software ticks.
const MAX_FIN_FREQUENCY_HZ: f64 = 50.0;
/// Largest drift-fit window, so the ring stays small on the Pi Zero.
const MAX_DRIFT_WINDOW: usize = 10_000;

impl Default for Config {
    fn default() -> Self {
        Config::from_toml_str(DEFAULT_TOML, "<built-in default>").expect("the built-in default configuration is valid")
    }
}

impl Config {
    /// Parses and validates TOML text; `label` names the source in errors. A `template_wav`
    /// is not loaded here (see [`crate::io::config_file::load`]).
    pub fn from_toml_str(text: &str, label: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: label.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config.validate().map_err(|(key, problem)| ConfigError::Invalid {
            path: label.to_string(),
            key,
            problem,
        })?;
        Ok(config)
    }

    /// The part of the configuration the core takes.
    pub fn setup(&self) -> Setup {
        Setup {
            sound_speed_m_s: self.sound_speed_m_s,
            sample_rate_hz: self.sample_rate_hz,
            chirp: self.chirp.clone(),
            sequence: self.sequence.clone(),
            speakers: self.speakers.clone(),
            tank: self.tank.clone(),
            capture: self.capture.clone(),
            detection: self.detection.clone(),
            solver: self.solver.clone(),
            commands: self.commands.clone(),
        }
    }

    /// Speaker positions in play order.
    pub fn speaker_positions(&self) -> Vec<[f64; 3]> {
        self.speakers.iter().map(|s| s.position_m).collect()
    }

    /// Samples per second as a float.
    pub fn fs(&self) -> f64 {
        f64::from(self.sample_rate_hz)
    }

    /// Samples in one capture window.
    pub fn window_samples(&self) -> usize {
        (self.capture.window_s * self.fs()).round() as usize
    }

    fn validate(&self) -> Result<(), (String, String)> {
        let bad = |key: &str, problem: String| Err((key.to_string(), problem));
        positive("sound_speed_m_s", self.sound_speed_m_s)?;
        if self.sample_rate_hz == 0 {
            return bad("sample_rate_hz", "must be positive".into());
        }
        let nyquist = self.fs() / 2.0;

        positive("chirp.start_hz", self.chirp.start_hz)?;
        positive("chirp.end_hz", self.chirp.end_hz)?;
        positive("chirp.duration_s", self.chirp.duration_s)?;
        if self.chirp.end_hz <= self.chirp.start_hz {
            return bad(
                "chirp.end_hz",
                format!(
                    "{} must be above chirp.start_hz {}",
                    self.chirp.end_hz, self.chirp.start_hz
                ),
            );
        }
        if self.chirp.end_hz >= nyquist {
            return bad(
                "chirp.end_hz",
                format!(
                    "{} Hz is not below the Nyquist frequency {nyquist} Hz",
                    self.chirp.end_hz
                ),
            );
        }
        if self.chirp.duration_s * self.fs() < 16.0 {
            return bad("chirp.duration_s", "is shorter than 16 samples".into());
        }

        non_negative("sequence.first_chirp_s", self.sequence.first_chirp_s)?;
        positive("sequence.stagger_s", self.sequence.stagger_s)?;

        if self.speakers.len() < 4 {
            return bad(
                "speakers",
                format!(
                    "{} speaker(s) configured; a 3D fix with clock bias needs at least 4",
                    self.speakers.len()
                ),
            );
        }
        for (i, s) in self.speakers.iter().enumerate() {
            if s.name.trim().is_empty() {
                return bad(&format!("speakers[{i}].name"), "is empty".into());
            }
            if self.speakers[..i].iter().any(|o| o.name == s.name) {
                return bad(
                    &format!("speakers[{i}].name"),
                    format!("`{}` is used by another speaker", s.name),
                );
            }
            if !s
                .position_m
                .iter()
                .all(|v| v.is_finite() && v.abs() <= MAX_COORDINATE_M)
            {
                return bad(
                    &format!("speakers[{i}].position_m"),
                    format!("must be three finite numbers within {MAX_COORDINATE_M} m of the origin"),
                );
            }
            positive(&format!("speakers[{i}].sigma_m"), s.sigma_m)?;
            for (j, o) in self.speakers[..i].iter().enumerate() {
                let d = distance(s.position_m, o.position_m);
                if d < MIN_SPEAKER_SEPARATION_M {
                    return bad(
                        &format!("speakers[{i}].position_m"),
                        format!("coincides with speakers[{j}] ({d:.3} m apart): speakers must be distinct"),
                    );
                }
            }
        }
        let out_of_plane = rms_distance_from_best_plane(self.speakers.iter().map(|s| s.position_m));
        // Written so that NaN (coordinates so large the scatter overflows) is refused too.
        if out_of_plane.is_nan() || out_of_plane < MIN_OUT_OF_PLANE_M {
            return bad(
                "speakers",
                format!(
                    "the speakers are coplanar or collinear (rms {out_of_plane:.3} m from their best-fit plane): \
                     the position is ambiguous; move at least one speaker out of the plane of the others"
                ),
            );
        }

        match &self.tank {
            Tank::Cylinder {
                radius_m,
                depth_m,
                margin_m,
            } => {
                positive("tank.radius_m", *radius_m)?;
                positive("tank.depth_m", *depth_m)?;
                non_negative("tank.margin_m", *margin_m)?;
            }
            Tank::Box { size_m, margin_m } => {
                for (axis, v) in ["x", "y", "z"].iter().zip(size_m) {
                    positive(&format!("tank.size_m ({axis})"), *v)?;
                }
                non_negative("tank.margin_m", *margin_m)?;
            }
        }

        positive("capture.window_s", self.capture.window_s)?;
        if self.capture.window_s * self.fs() > MAX_WINDOW_SAMPLES as f64 {
            return bad(
                "capture.window_s",
                format!(
                    "{} s at {} Hz is more than {MAX_WINDOW_SAMPLES} samples",
                    self.capture.window_s, self.sample_rate_hz
                ),
            );
        }
        non_negative("capture.pre_roll_s", self.capture.pre_roll_s)?;
        let sequence_end = self.capture.pre_roll_s
            + self.sequence.first_chirp_s
            + (self.speakers.len() - 1) as f64 * self.sequence.stagger_s
            + self.chirp.duration_s;
        if sequence_end > self.capture.window_s {
            return bad(
                "capture.window_s",
                format!(
                    "{} s cannot hold pre-roll plus the whole sequence ({sequence_end:.3} s)",
                    self.capture.window_s
                ),
            );
        }

        if !self.detection.threshold_db.is_finite() || self.detection.threshold_db < 3.0 {
            return bad(
                "detection.threshold_db",
                format!("{} must be at least 3 dB", self.detection.threshold_db),
            );
        }
        let f = self.detection.first_path_fraction;
        if !(f > 0.0 && f <= 1.0) {
            return bad("detection.first_path_fraction", format!("{f} must be in (0, 1]"));
        }
        if self.detection.refine_passes > MAX_REFINE_PASSES {
            return bad(
                "detection.refine_passes",
                format!(
                    "{} must be between 0 and {MAX_REFINE_PASSES}",
                    self.detection.refine_passes
                ),
            );
        }
        if !(1..=16).contains(&self.detection.max_paths) {
            return bad(
                "detection.max_paths",
                format!("{} must be between 1 and 16", self.detection.max_paths),
            );
        }
        positive("detection.max_range_m", self.detection.max_range_m)?;
        let max_flight_s = self.detection.max_range_m / self.sound_speed_m_s;
        if 2.0 * max_flight_s + self.chirp.duration_s >= self.sequence.stagger_s {
            return bad(
                "detection.max_range_m",
                format!(
                    "{} m of flight time lets one speaker's chirp reach into the next one's slot; \
                     lower it or raise sequence.stagger_s",
                    self.detection.max_range_m
                ),
            );
        }

        positive("solver.gdop_limit", self.solver.gdop_limit)?;
        if !(1..=MAX_SOLVER_ITERATIONS).contains(&self.solver.max_iterations) {
            return bad(
                "solver.max_iterations",
                format!(
                    "{} must be between 1 and {MAX_SOLVER_ITERATIONS}",
                    self.solver.max_iterations
                ),
            );
        }
        positive("solver.convergence_m", self.solver.convergence_m)?;
        let p = self.solver.false_alarm_probability;
        if !(p > 0.0 && p < 1.0) {
            return bad("solver.false_alarm_probability", format!("{p} must be in (0, 1)"));
        }

        let audio = &self.audio;
        if audio.backend == AudioBackend::Alsa && audio.device.trim().is_empty() {
            return bad(
                "audio.device",
                "is empty; name an ALSA device such as \"default\"".into(),
            );
        }
        if !(1..=32).contains(&audio.channels) {
            return bad("audio.channels", format!("{} must be between 1 and 32", audio.channels));
        }
        if let (AudioBackend::Alsa, ChannelChoice::Index(c)) = (audio.backend, self.capture.channel) {
            if c >= usize::from(audio.channels) {
                return bad(
                    "capture.channel",
                    format!("channel {c} does not exist with audio.channels = {}", audio.channels),
                );
            }
        }
        if audio.buffer_frames != 0 && audio.buffer_frames < 64 {
            return bad(
                "audio.buffer_frames",
                format!("{} must be 0 (device default) or at least 64", audio.buffer_frames),
            );
        }
        if audio.backend == AudioBackend::Wav && audio.replay.is_empty() {
            return bad(
                "audio.replay",
                "is empty but audio.backend = \"wav\" needs recordings to replay".into(),
            );
        }
        if let Some(i) = audio.replay.iter().position(|p| p.trim().is_empty()) {
            return bad(&format!("audio.replay[{i}]"), "is an empty path".into());
        }
        positive("audio.reopen_backoff_max_s", audio.reopen_backoff_max_s)?;
        self.validate_daemon()?;
        self.validate_transmit()
    }

    fn validate_transmit(&self) -> Result<(), (String, String)> {
        let bad = |key: &str, problem: String| Err((key.to_string(), problem));
        let t = &self.transmit;
        if t.device.trim().is_empty() {
            return bad(
                "transmit.device",
                "is empty; name an output device such as \"default\"".into(),
            );
        }
        if !(1..=32).contains(&t.channels) {
            return bad("transmit.channels", format!("{} must be between 1 and 32", t.channels));
        }
        if t.channel_map.len() != self.speakers.len() {
            return bad(
                "transmit.channel_map",
                format!(
                    "has {} entries but {} speakers are configured: give one device channel per speaker",
                    t.channel_map.len(),
                    self.speakers.len()
                ),
            );
        }
        for (i, &c) in t.channel_map.iter().enumerate() {
            if c >= t.channels {
                return bad(
                    &format!("transmit.channel_map[{i}]"),
                    format!("channel {c} does not exist with transmit.channels = {}", t.channels),
                );
            }
            if t.channel_map[..i].contains(&c) {
                return bad(
                    &format!("transmit.channel_map[{i}]"),
                    format!("channel {c} is already used by another speaker"),
                );
            }
        }
        Ok(())
    }

    fn validate_daemon(&self) -> Result<(), (String, String)> {
        let bad = |key: &str, problem: String| Err((key.to_string(), problem));
        positive("schedule.period_s", self.schedule.period_s)?;
        non_negative("schedule.offset_s", self.schedule.offset_s)?;
        if self.schedule.offset_s >= self.schedule.period_s {
            return bad(
                "schedule.offset_s",
                format!(
                    "{} must be below schedule.period_s {}",
                    self.schedule.offset_s, self.schedule.period_s
                ),
            );
        }
        if self.capture.window_s >= self.schedule.period_s {
            return bad(
                "schedule.period_s",
                format!(
                    "{} s leaves no time between capture windows of capture.window_s {} s",
                    self.schedule.period_s, self.capture.window_s
                ),
            );
        }

        let d = &self.drift;
        if !(2..=MAX_DRIFT_WINDOW).contains(&d.window) {
            return bad(
                "drift.window",
                format!("{} must be between 2 and {MAX_DRIFT_WINDOW} fixes", d.window),
            );
        }
        positive("drift.max_jump_s", d.max_jump_s)?;
        positive("drift.max_drift_ppm", d.max_drift_ppm)?;
        if !(2..=d.window).contains(&d.reinit_after) {
            return bad(
                "drift.reinit_after",
                format!("{} must be between 2 and drift.window ({})", d.reinit_after, d.window),
            );
        }

        let f = &self.fins;
        for (key, pin) in [
            ("fins.tail_pin", f.tail_pin),
            ("fins.left_pin", f.left_pin),
            ("fins.right_pin", f.right_pin),
        ] {
            if pin > MAX_BCM_PIN {
                return bad(key, format!("BCM pin {pin} is not on the header (0..={MAX_BCM_PIN})"));
            }
        }
        if f.left_pin == f.tail_pin {
            return bad("fins.left_pin", format!("{} is also fins.tail_pin", f.left_pin));
        }
        if f.right_pin == f.tail_pin || f.right_pin == f.left_pin {
            return bad("fins.right_pin", format!("{} is also used by another fin", f.right_pin));
        }
        positive("fins.command_duration_s", f.command_duration_s)?;
        positive("fins.timeout_s", f.timeout_s)?;
        positive("fins.watchdog_s", f.watchdog_s)?;
        if f.watchdog_s <= self.schedule.period_s {
            return bad(
                "fins.watchdog_s",
                format!(
                    "{} s must exceed schedule.period_s {} s: the daemon feeds the watchdog once per cycle",
                    f.watchdog_s, self.schedule.period_s
                ),
            );
        }
        for (name, pattern) in [("tail", f.tail), ("left", f.left), ("right", f.right)] {
            let hz = pattern.frequency_hz;
            if !(hz.is_finite() && hz > 0.0 && hz <= MAX_FIN_FREQUENCY_HZ) {
                return bad(
                    &format!("fins.{name}.frequency_hz"),
                    format!("{hz} must be in (0, {MAX_FIN_FREQUENCY_HZ}]"),
                );
            }
            let duty = pattern.duty;
            if !(duty > 0.0 && duty <= 1.0) {
                return bad(&format!("fins.{name}.duty"), format!("{duty} must be in (0, 1]"));
            }
        }
        self.validate_commands()?;
        if self.output.results_log.trim().is_empty() {
            return bad("output.results_log", "is an empty path".into());
        }
        Ok(())
    }

    fn validate_commands(&self) -> Result<(), (String, String)> {
        let bad = |key: &str, problem: String| Err((key.to_string(), problem));
        let c = &self.commands;
        non_negative("commands.at_s", c.at_s)?;
        if c.speaker >= self.speakers.len() {
            return bad(
                "commands.speaker",
                format!(
                    "speaker {} does not exist: {} are configured",
                    c.speaker,
                    self.speakers.len()
                ),
            );
        }
        if !c.threshold_db.is_finite() || c.threshold_db < 3.0 {
            return bad(
                "commands.threshold_db",
                format!("{} must be at least 3 dB", c.threshold_db),
            );
        }
        non_negative("commands.margin_db", c.margin_db)?;
        let sequence_end = self.sequence.first_chirp_s
            + (self.speakers.len() - 1) as f64 * self.sequence.stagger_s
            + self.chirp.duration_s;
        if c.at_s < sequence_end {
            return bad(
                "commands.at_s",
                format!(
                    "{} s falls inside the localization sequence, which ends {sequence_end:.3} s after the start",
                    c.at_s
                ),
            );
        }
        let nyquist = self.fs() / 2.0;
        let bands = [("forward", c.forward), ("left", c.left), ("right", c.right)];
        let max_flight_s = self.detection.max_range_m / self.sound_speed_m_s;
        for (i, (name, chirp)) in bands.iter().enumerate() {
            let key = |k: &str| format!("commands.{name}.{k}");
            positive(&key("start_hz"), chirp.start_hz)?;
            positive(&key("duration_s"), chirp.duration_s)?;
            if !(chirp.end_hz > chirp.start_hz && chirp.end_hz < nyquist) {
                return bad(
                    &key("end_hz"),
                    format!(
                        "{} must be above commands.{name}.start_hz {} and below the Nyquist frequency {nyquist} Hz",
                        chirp.end_hz, chirp.start_hz
                    ),
                );
            }
            if chirp.duration_s * self.fs() < 16.0 {
                return bad(&key("duration_s"), "is shorter than 16 samples".into());
            }
            let overlaps = |lo: f64, hi: f64| chirp.start_hz < hi && lo < chirp.end_hz;
            if overlaps(self.chirp.start_hz, self.chirp.end_hz) {
                return bad(
                    &key("start_hz"),
                    format!(
                        "the band {}-{} Hz overlaps the localization chirp's {}-{} Hz",
                        chirp.start_hz, chirp.end_hz, self.chirp.start_hz, self.chirp.end_hz
                    ),
                );
            }
            if let Some((other, _)) = bands[..i].iter().find(|(_, o)| overlaps(o.start_hz, o.end_hz)) {
                return bad(&key("start_hz"), format!("the band overlaps commands.{other}'s band"));
            }
            let command_end = self.capture.pre_roll_s + c.at_s + chirp.duration_s + max_flight_s;
            if command_end > self.capture.window_s {
                return bad(
                    "commands.at_s",
                    format!(
                        "the {name} chirp ends {command_end:.3} s into the window (with the largest flight time), \
                         beyond capture.window_s {} s",
                        self.capture.window_s
                    ),
                );
            }
        }
        Ok(())
    }
}

fn positive(key: &str, v: f64) -> Result<(), (String, String)> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err((key.to_string(), format!("{v} must be a positive finite number")))
    }
}

fn non_negative(key: &str, v: f64) -> Result<(), (String, String)> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err((key.to_string(), format!("{v} must be a finite number >= 0")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(edit: impl Fn(&str) -> String) -> Result<Config, ConfigError> {
        Config::from_toml_str(&edit(DEFAULT_TOML), "test.toml")
    }

    fn err_text(r: Result<Config, ConfigError>) -> String {
        r.expect_err("config should be refused").to_string()
    }

    #[test]
    fn default_is_the_authors_tank() {
        let c = Config::default();
        assert_eq!(c.speakers.len(), 4);
        assert_eq!(c.speakers[2].position_m, [2.42, 2.42, 0.20144]);
        assert_eq!(c.sample_rate_hz, 48000);
        assert_eq!(c.solver.gdop_limit, 20.0);
        assert_eq!(c.capture.channel, ChannelChoice::Auto(AutoKeyword::Auto));
        assert!(matches!(c.tank, Tank::Cylinder { radius_m, .. } if radius_m == 3.65));
    }

    #[test]
    fn unknown_key_is_named() {
        let e = err_text(with(|t| {
            t.replace("stagger_s = 0.2", "stagger_s = 0.2\nstager_s = 0.2")
        }));
        assert!(e.contains("stager_s"), "{e}");
    }

    #[test]
    fn missing_key_is_named() {
        let e = err_text(with(|t| t.replace("gdop_limit = 20.0", "")));
        assert!(e.contains("gdop_limit"), "{e}");
    }

    #[test]
    fn non_positive_rate_is_refused() {
        let e = err_text(with(|t| t.replace("sample_rate_hz = 48000", "sample_rate_hz = 0")));
        assert!(e.contains("sample_rate_hz"), "{e}");
        let e = err_text(with(|t| {
            t.replace("sound_speed_m_s = 1480.0", "sound_speed_m_s = -1480.0")
        }));
        assert!(e.contains("sound_speed_m_s"), "{e}");
    }

    #[test]
    fn nan_is_refused() {
        let e = err_text(with(|t| t.replace("sound_speed_m_s = 1480.0", "sound_speed_m_s = nan")));
        assert!(e.contains("sound_speed_m_s") && e.contains("NaN"), "{e}");
    }

    #[test]
    fn too_few_speakers_is_refused() {
        let cut = DEFAULT_TOML.rfind("[[speakers]]").unwrap();
        let tail = &DEFAULT_TOML[cut..];
        let tank = tail.find("[tank]").unwrap();
        let text = format!("{}{}", &DEFAULT_TOML[..cut], &tail[tank..]);
        let e = err_text(Config::from_toml_str(&text, "t"));
        assert!(e.contains("`speakers`") && e.contains("at least 4"), "{e}");
    }

    #[test]
    fn coincident_speakers_are_refused() {
        let e = err_text(with(|t| t.replace("[3.42, 0.0, 1.5494]", "[-2.42, 2.42, 2.0]")));
        assert!(e.contains("speakers[3].position_m") && e.contains("coincides"), "{e}");
    }

    #[test]
    fn coplanar_speakers_are_refused() {
        let e = err_text(with(|t| {
            t.replace("2.1376]", "1.0]")
                .replace("2.0]", "1.0]")
                .replace("0.20144]", "1.0]")
                .replace("1.5494]", "1.0]")
        }));
        assert!(e.contains("coplanar"), "{e}");
    }

    #[test]
    fn box_tank_parses_and_contains() {
        let c = with(|t| {
            t.replace(
                "shape = \"cylinder\"\nradius_m = 3.65\ndepth_m = 2.7",
                "shape = \"box\"\nsize_m = [8.0, 8.0, 3.0]",
            )
        })
        .unwrap();
        assert!(c.tank.contains_with_margin([3.9, -3.9, 2.9], 0.0));
        assert!(!c.tank.contains_with_margin([4.1, 0.0, 1.0], 0.0));
    }

    #[test]
    fn channel_index_parses() {
        let c = with(|t| t.replace("channel = \"auto\"", "channel = 1")).unwrap();
        assert_eq!(c.capture.channel, ChannelChoice::Index(1));
        let e = err_text(with(|t| t.replace("channel = \"auto\"", "channel = \"left\"")));
        assert!(e.contains("channel"), "{e}");
    }

    #[test]
    fn audio_section_parses_and_is_validated() {
        let c = Config::default();
        assert_eq!(c.audio.channels, 2);
        assert_eq!(c.audio.sample_format, SampleFormatChoice::S32);
        assert!(c.audio.replay.is_empty());

        let wav = with(|t| {
            t.replace("backend = \"alsa\"", "backend = \"wav\"")
                .replace("replay = []", "replay = [\"recordings\"]")
        })
        .unwrap();
        assert_eq!(wav.audio.backend, AudioBackend::Wav);
        assert_eq!(wav.audio.replay, ["recordings"]);

        let e = err_text(with(|t| t.replace("backend = \"alsa\"", "backend = \"wav\"")));
        assert!(e.contains("audio.replay"), "{e}");
        let e = err_text(with(|t| t.replace("backend = \"alsa\"", "backend = \"pulse\"")));
        assert!(e.contains("pulse"), "{e}");
        let e = err_text(with(|t| t.replace("channels = 2", "channels = 0")));
        assert!(e.contains("audio.channels"), "{e}");
        let e = err_text(with(|t| t.replace("channel = \"auto\"", "channel = 2")));
        assert!(e.contains("capture.channel"), "{e}");
        let e = err_text(with(|t| {
            t.replace("sample_format = \"s32\"", "sample_format = \"s24\"")
        }));
        assert!(e.contains("s24"), "{e}");
        let e = err_text(with(|t| {
            t.replace("reopen_backoff_max_s = 30.0", "reopen_backoff_max_s = 0.0")
        }));
        assert!(e.contains("audio.reopen_backoff_max_s"), "{e}");
        let e = err_text(with(|t| t.replace("buffer_frames = 9600", "buffer_frames = 10")));
        assert!(e.contains("audio.buffer_frames"), "{e}");
        let e = err_text(with(|t| t.replace("device = \"default\"", "")));
        assert!(e.contains("device"), "{e}");
    }

    #[test]
    fn daemon_sections_parse() {
        let c = Config::default();
        assert_eq!(c.schedule.period_s, 10.0);
        assert_eq!(c.drift.max_drift_ppm, 1000.0);
        assert_eq!([c.fins.tail_pin, c.fins.left_pin, c.fins.right_pin], [17, 27, 22]);
        assert_eq!(c.fins.tail.frequency_hz, 2.0);
    }

    #[test]
    fn daemon_keys_are_validated_by_name() {
        let e = err_text(with(|t| t.replace("offset_s = 0.0", "offset_s = 10.0")));
        assert!(e.contains("schedule.offset_s"), "{e}");
        let e = err_text(with(|t| t.replace("right_pin = 22", "right_pin = 17")));
        assert!(e.contains("fins.right_pin"), "{e}");
        let e = err_text(with(|t| t.replace("tail_pin = 17", "tail_pin = 40")));
        assert!(e.contains("fins.tail_pin"), "{e}");
        let e = err_text(with(|t| t.replace("watchdog_s = 30.0", "watchdog_s = 5.0")));
        assert!(e.contains("fins.watchdog_s"), "{e}");
        let e = err_text(with(|t| t.replace("reinit_after = 3", "reinit_after = 1")));
        assert!(e.contains("drift.reinit_after"), "{e}");
        let e = err_text(with(|t| t.replacen("duty = 0.5", "duty = 1.5", 1)));
        assert!(e.contains("fins.tail.duty"), "{e}");
        let e = err_text(with(|t| t.replace("[fins.left]", "[fins.lefft]")));
        assert!(e.contains("lefft"), "{e}");
        let e = err_text(with(|t| t.replace("refine_passes = 2", "refine_passes = 9")));
        assert!(e.contains("detection.refine_passes"), "{e}");
    }

    #[test]
    fn command_and_output_sections_parse_and_are_validated() {
        let c = Config::default();
        assert_eq!(c.commands.at_s, 1.2);
        assert_eq!(c.commands.forward.start_hz, 1500.0);
        assert_eq!(c.output.results_log, "/var/lib/fishloc/results.jsonl");
        let e = err_text(with(|t| t.replace("start_hz = 9500.0", "start_hz = 8000.0")));
        assert!(
            e.contains("commands.left.start_hz") && e.contains("localization"),
            "{e}"
        );
        let e = err_text(with(|t| t.replace("start_hz = 11500.0", "start_hz = 10500.0")));
        assert!(e.contains("commands.right.start_hz") && e.contains("left"), "{e}");
        let e = err_text(with(|t| t.replace("at_s = 1.2", "at_s = 0.5")));
        assert!(e.contains("commands.at_s") && e.contains("inside"), "{e}");
        let e = err_text(with(|t| t.replace("at_s = 1.2", "at_s = 1.99")));
        assert!(e.contains("commands.at_s") && e.contains("capture.window_s"), "{e}");
        let e = err_text(with(|t| t.replace("speaker = 0", "speaker = 4")));
        assert!(e.contains("commands.speaker"), "{e}");
        let e = err_text(with(|t| t.replace("end_hz = 13000.0", "end_hz = 25000.0")));
        assert!(e.contains("commands.right.end_hz"), "{e}");
        let e = err_text(with(|t| t.replace("margin_db = 6.0", "margin_db = -1.0")));
        assert!(e.contains("commands.margin_db"), "{e}");
        let e = err_text(with(|t| {
            t.replace("results_log = \"/var/lib/fishloc/results.jsonl\"", "results_log = \"\"")
        }));
        assert!(e.contains("output.results_log"), "{e}");
    }

    #[test]
    fn transmit_section_is_validated() {
        let c = Config::default();
        assert_eq!(c.transmit.channel_map, [0, 1, 2, 3]);
        let e = err_text(with(|t| {
            t.replace("channel_map = [0, 1, 2, 3]", "channel_map = [0, 1, 2]")
        }));
        assert!(e.contains("transmit.channel_map") && e.contains("4 speakers"), "{e}");
        let e = err_text(with(|t| {
            t.replace("channel_map = [0, 1, 2, 3]", "channel_map = [0, 1, 2, 4]")
        }));
        assert!(e.contains("transmit.channel_map[3]"), "{e}");
        let e = err_text(with(|t| {
            t.replace("channel_map = [0, 1, 2, 3]", "channel_map = [0, 1, 1, 3]")
        }));
        assert!(e.contains("transmit.channel_map[2]") && e.contains("already"), "{e}");
    }

    #[test]
    fn cylinder_contains() {
        let t = Config::default().tank;
        assert!(t.admits_fix([0.0, 0.0, 1.0]));
        assert!(!t.admits_fix([3.8, 0.0, 1.0]));
        assert!(!t.admits_fix([0.0, 0.0, 3.0]));
        assert!(!t.admits_fix([f64::NAN, 0.0, 1.0]));
    }
}
