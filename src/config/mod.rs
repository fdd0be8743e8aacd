//! Configuration: `config/fishloc.toml` parsed with serde + toml and then validated.
//!
//! Input: TOML text (reading a file and its chirp template is [`crate::io::config_file`]'s).
//! Output: a [`Config`] whose every value has been checked, or a [`ConfigError`] that names the
//! offending key and the problem. Every section and key is required (but for the optional
//! `[depth]` section, absent on a robot without the sensor, the optional `[nmea]`, and its few keys that say "absent:
//! ...") and unknown keys are refused, so a typo never silently falls back to a default. [`Config::setup`] hands the core the part it
//! needs; the core's types are this schema's sections, and the core never imports this module.
//!
//! One file per section, or per few small sections that belong together: `signal` (sound speed,
//! sample rate, chirp, sequence), `speakers`, `tank`, `processing` (capture, detection, solver),
//! `audio`, `timing` (schedule, acquisition), `tracking`, `fins`, `commands`, `depth`, `output`, `nmea`,
//! `transmit` and `chrony`. Each holds its section's checks as free functions (`validate*`) taking the
//! section: the robot's sections and the core's are checked alike, and a core type keeps its one
//! definition, in the core, with no impl or trait added to it from here. A check that reads more than one section is one of
//! [`Config`]'s `check_*` methods below, and `Config::validate` lists every step in order.
//!
//! May import: [`crate::core`]. Never: files, devices, threads, clocks (this is a schema).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

mod audio;
mod check;
mod chrony;
mod commands;
mod depth;
mod fins;
mod nmea;
mod output;
mod processing;
mod signal;
mod speakers;
mod tank;
#[cfg(test)]
mod testing;
mod timing;
mod tracking;
mod transmit;

pub use audio::{AudioBackend, AudioConfig, SampleFormatChoice};
use check::Invalid;
pub use chrony::ChronyConfig;
pub use depth::{
    DepthBackend, DepthConfig, SimDepthConfig, Water, CONFIGURED_SURFACE_SIGMA_PA, FRESH_WATER_KG_M3,
    MAX_AIR_PRESSURE_PA, SEA_WATER_KG_M3,
};
pub use fins::{FinOutputKind, FinPatternConfig, FinsConfig};
pub use nmea::NmeaConfig;
pub use output::OutputConfig;
pub use processing::{MAX_REFINE_PASSES, MAX_SOLVER_ITERATIONS};
pub use timing::{AcquisitionConfig, ScheduleConfig};
pub use tracking::TrackingConfig;
pub use transmit::TransmitConfig;

pub use crate::core::capture::{AutoKeyword, ChannelChoice};
pub use crate::core::geometry::{distance, Tank};
pub use crate::core::setup::{
    BurstSettings, CaptureSettings, ChirpSpec, CommandChirpSpec, CommandScheme, CommandSettings, DetectionSettings,
    SequenceTiming, Setup, SolverLimits, Speaker,
};

use crate::core::burst::BURST_S;

/// The capture window must hold this much after the burst's latest end (s): the
/// demodulator's late lags and its filter.
const BURST_END_MARGIN_S: f64 = 0.05;

/// The default configuration shipped in `config/fishloc.toml`: the authors' tank.
pub const DEFAULT_TOML: &str = include_str!("../../config/fishloc.toml");

/// Most samples one capture window may hold (87 s at 48 kHz): the matched filter's buffers are
/// sized by it once, and the Pi Zero has 512 MB.
pub const MAX_WINDOW_SAMPLES: usize = 1 << 22;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {cause}")]
    Io { path: PathBuf, cause: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: String, message: String },
    #[error("config {path}: key `{key}`: {problem}")]
    Invalid { path: String, key: String, problem: String },
    #[error("config {path}: key `chirp.template_wav`: {message}")]
    Template { path: String, message: String },
    #[error("config {path}: key `chirp.calibration`: {message}")]
    Calibration { path: String, message: String },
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
    /// The tracking filter's predecessor's section, refused when present.
    #[serde(default, skip_serializing, rename = "drift")]
    retired_drift: Option<toml::Value>,
    /// Absent (a config written before the tracking filter): the shipped defaults.
    #[serde(default = "shipped_tracking")]
    pub tracking: TrackingConfig,
    /// Absent (a config written before the search window): the shipped defaults.
    #[serde(default = "shipped_acquisition")]
    pub acquisition: AcquisitionConfig,
    pub fins: FinsConfig,
    pub commands: CommandSettings,
    /// The depth sensor; absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<DepthConfig>,
    pub output: OutputConfig,
    /// NMEA 0183 for gpsd and chart plotters; absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nmea: Option<NmeaConfig>,
    pub transmit: TransmitConfig,
    /// The acoustic clock as a reference clock for chrony; absent: nothing sent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chrony: Option<ChronyConfig>,
}

/// The `[tracking]` of config/fishloc.toml.
fn shipped_tracking() -> TrackingConfig {
    Config::default().tracking
}

/// The `[acquisition]` of config/fishloc.toml.
fn shipped_acquisition() -> AcquisitionConfig {
    Config::default().acquisition
}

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
        config.validated(label)
    }

    /// Runs every check on a configuration built or edited in code (say from a dataset's geometry
    /// file); `label` names its source in errors.
    pub fn validated(self, label: &str) -> Result<Config, ConfigError> {
        self.validate()
            .map_err(|Invalid { key, problem }| ConfigError::Invalid {
                path: label.to_string(),
                key,
                problem,
            })?;
        Ok(self)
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

    /// Seconds in a search window: a period plus a normal window, so that wherever the
    /// transmission falls, one normal window's worth around it lies inside.
    pub fn search_window_s(&self) -> f64 {
        self.schedule.period_s + self.capture.window_s
    }

    /// Samples in one search window.
    pub fn search_window_samples(&self) -> usize {
        (self.search_window_s() * self.fs()).round() as usize
    }

    /// What the core is told for a search window: the setup with the capture window a search
    /// window long.
    pub fn search_setup(&self) -> Setup {
        let mut setup = self.setup();
        setup.capture.window_s = self.search_window_s();
        setup
    }

    /// Every check, in file order. A check across sections comes right after the own checks of
    /// the last section it reads, so it only sees values that passed those, and a value that
    /// breaks several rules is always reported under the same one. The channel map's length is
    /// checked before its entries: an entry's index means nothing in a map of the wrong size.
    fn validate(&self) -> Result<(), Invalid> {
        signal::validate_medium(self.sound_speed_m_s, self.sample_rate_hz)?;
        signal::validate_chirp(&self.chirp)?;
        self.check_chirp_against_sample_rate()?;
        signal::validate_sequence(&self.sequence)?;
        speakers::validate(&self.speakers)?;
        tank::validate(&self.tank)?;
        processing::validate_capture(&self.capture)?;
        self.check_window()?;
        processing::validate_detection(&self.detection)?;
        self.check_range_against_stagger()?;
        processing::validate_solver(&self.solver)?;
        audio::validate(&self.audio)?;
        self.check_capture_channel()?;
        timing::validate_schedule(&self.schedule)?;
        self.check_period_against_window()?;
        timing::refuse_drift(self.retired_drift.as_ref())?;
        tracking::validate(&self.tracking)?;
        timing::validate_acquisition(&self.acquisition)?;
        self.check_search_window()?;
        fins::validate(&self.fins)?;
        self.check_watchdog_against_period()?;
        commands::validate(&self.commands)?;
        self.check_commands()?;
        if let Some(depth) = &self.depth {
            depth::validate(depth)?;
        }
        output::validate(&self.output)?;
        if let Some(nmea) = &self.nmea {
            nmea::validate(nmea)?;
        }
        self.check_channel_map_length()?;
        transmit::validate(&self.transmit)?;
        if let Some(section) = &self.chrony {
            chrony::validate(section)?;
        }
        Ok(())
    }

    /// When the last speaker's chirp ends, `start_s` plus the sequence's length.
    fn sequence_end_s(&self, start_s: f64) -> f64 {
        start_s
            + self.sequence.first_chirp_s
            + (self.speakers.len() - 1) as f64 * self.sequence.stagger_s
            + self.chirp.duration_s
    }

    fn check_chirp_against_sample_rate(&self) -> Result<(), Invalid> {
        let nyquist = self.fs() / 2.0;
        if self.chirp.end_hz >= nyquist {
            return Err(Invalid::new(
                "chirp.end_hz",
                format!(
                    "{} Hz is not below the Nyquist frequency {nyquist} Hz",
                    self.chirp.end_hz
                ),
            ));
        }
        if self.chirp.duration_s * self.fs() < 16.0 {
            return Err(Invalid::new("chirp.duration_s", "is shorter than 16 samples"));
        }
        Ok(())
    }

    /// The window against the sample rate (buffer size) and the sequence it must hold.
    fn check_window(&self) -> Result<(), Invalid> {
        if self.capture.window_s * self.fs() > MAX_WINDOW_SAMPLES as f64 {
            return Err(Invalid::new(
                "capture.window_s",
                format!(
                    "{} s at {} Hz is more than {MAX_WINDOW_SAMPLES} samples",
                    self.capture.window_s, self.sample_rate_hz
                ),
            ));
        }
        let sequence_end = self.sequence_end_s(self.capture.pre_roll_s);
        if sequence_end > self.capture.window_s {
            return Err(Invalid::new(
                "capture.window_s",
                format!(
                    "{} s cannot hold pre-roll plus the whole sequence ({sequence_end:.3} s)",
                    self.capture.window_s
                ),
            ));
        }
        Ok(())
    }

    fn check_range_against_stagger(&self) -> Result<(), Invalid> {
        let max_flight_s = self.detection.max_range_m / self.sound_speed_m_s;
        if 2.0 * max_flight_s + self.chirp.duration_s >= self.sequence.stagger_s {
            return Err(Invalid::new(
                "detection.max_range_m",
                format!(
                    "{} m of flight time lets one speaker's chirp reach into the next one's slot; \
                     lower it or raise sequence.stagger_s",
                    self.detection.max_range_m
                ),
            ));
        }
        Ok(())
    }

    /// Only the live device's channel count is known; the other backends pick the channel from
    /// what they deliver.
    fn check_capture_channel(&self) -> Result<(), Invalid> {
        if let (AudioBackend::Alsa, ChannelChoice::Index(c)) = (self.audio.backend, self.capture.channel) {
            if c >= usize::from(self.audio.channels) {
                return Err(Invalid::new(
                    "capture.channel",
                    format!(
                        "channel {c} does not exist with audio.channels = {}",
                        self.audio.channels
                    ),
                ));
            }
        }
        Ok(())
    }

    fn check_period_against_window(&self) -> Result<(), Invalid> {
        if self.capture.window_s >= self.schedule.period_s {
            return Err(Invalid::new(
                "schedule.period_s",
                format!(
                    "{} s leaves no time between capture windows of capture.window_s {} s",
                    self.schedule.period_s, self.capture.window_s
                ),
            ));
        }
        Ok(())
    }

    fn check_search_window(&self) -> Result<(), Invalid> {
        if self.search_window_samples() > MAX_WINDOW_SAMPLES {
            return Err(Invalid::new(
                "schedule.period_s",
                format!(
                    "{} s makes a search window (period + capture.window_s) of more than {MAX_WINDOW_SAMPLES} samples",
                    self.schedule.period_s
                ),
            ));
        }
        Ok(())
    }

    /// The daemon feeds the watchdog once per cycle, and its longest cycle waits up to a period
    /// for a search window's opening and then records the search window.
    fn check_watchdog_against_period(&self) -> Result<(), Invalid> {
        let longest_cycle_s = self.schedule.period_s + self.search_window_s();
        if self.fins.watchdog_s <= longest_cycle_s {
            return Err(Invalid::new(
                "fins.watchdog_s",
                format!(
                    "{} s must exceed the longest cycle, {longest_cycle_s} s (schedule.period_s {} s of waiting, then a \
                     search window of schedule.period_s + capture.window_s): the daemon feeds the watchdog once per cycle",
                    self.fins.watchdog_s, self.schedule.period_s
                ),
            ));
        }
        Ok(())
    }

    /// The command chirps against the speakers, the sequence they follow, the sample rate, the
    /// spectrum they share with the localization chirp (and each other) and the window that
    /// must hold them.
    fn check_commands(&self) -> Result<(), Invalid> {
        let c = &self.commands;
        if c.speaker >= self.speakers.len() {
            return Err(Invalid::new(
                "commands.speaker",
                format!(
                    "speaker {} does not exist: {} are configured",
                    c.speaker,
                    self.speakers.len()
                ),
            ));
        }
        let sequence_end = self.sequence_end_s(0.0);
        if c.at_s < sequence_end {
            return Err(Invalid::new(
                "commands.at_s",
                format!(
                    "{} s falls inside the localization sequence, which ends {sequence_end:.3} s after the start",
                    c.at_s
                ),
            ));
        }
        let nyquist = self.fs() / 2.0;
        let bands = commands::bands(c);
        let max_flight_s = self.detection.max_range_m / self.sound_speed_m_s;
        for (i, (name, chirp)) in bands.iter().enumerate() {
            let key = |k: &str| format!("commands.{name}.{k}");
            if !(chirp.end_hz > chirp.start_hz && chirp.end_hz < nyquist) {
                return Err(Invalid::new(
                    key("end_hz"),
                    format!(
                        "{} must be above commands.{name}.start_hz {} and below the Nyquist frequency {nyquist} Hz",
                        chirp.end_hz, chirp.start_hz
                    ),
                ));
            }
            if chirp.duration_s * self.fs() < 16.0 {
                return Err(Invalid::new(key("duration_s"), "is shorter than 16 samples"));
            }
            let overlaps = |lo: f64, hi: f64| chirp.start_hz < hi && lo < chirp.end_hz;
            if overlaps(self.chirp.start_hz, self.chirp.end_hz) {
                return Err(Invalid::new(
                    key("start_hz"),
                    format!(
                        "the band {}-{} Hz overlaps the localization chirp's {}-{} Hz",
                        chirp.start_hz, chirp.end_hz, self.chirp.start_hz, self.chirp.end_hz
                    ),
                ));
            }
            if let Some((other, _)) = bands[..i].iter().find(|(_, o)| overlaps(o.start_hz, o.end_hz)) {
                return Err(Invalid::new(
                    key("start_hz"),
                    format!("the band overlaps commands.{other}'s band"),
                ));
            }
            let command_end = self.capture.pre_roll_s + c.at_s + chirp.duration_s + max_flight_s;
            if command_end > self.capture.window_s {
                return Err(Invalid::new(
                    "commands.at_s",
                    format!(
                        "the {name} chirp ends {command_end:.3} s into the window (with the largest flight time), \
                         beyond capture.window_s {} s",
                        self.capture.window_s
                    ),
                ));
            }
        }
        if c.scheme.bursts() {
            self.check_burst()?;
        }
        Ok(())
    }

    /// How far into the capture window the burst can end (s): with the largest flight time and
    /// [`BURST_END_MARGIN_S`].
    pub fn burst_end_s(&self) -> f64 {
        let max_flight_s = self.detection.max_range_m / self.sound_speed_m_s;
        self.capture.pre_roll_s + self.commands.burst.at_s + BURST_S + max_flight_s + BURST_END_MARGIN_S
    }

    /// The burst against the sequence, the single chirps, the band and the capture window.
    fn check_burst(&self) -> Result<(), Invalid> {
        let (c, b) = (&self.commands, &self.commands.burst);
        let sequence_end = self.sequence_end_s(0.0);
        if b.at_s < sequence_end {
            return Err(Invalid::new(
                "commands.burst.at_s",
                format!(
                    "{} s falls inside the localization sequence, which ends {sequence_end:.3} s after the start",
                    b.at_s
                ),
            ));
        }
        let chirps_end = c.at_s
            + commands::bands(c)
                .iter()
                .map(|(_, chirp)| chirp.duration_s)
                .fold(0.0, f64::max);
        if c.scheme == CommandScheme::Both && b.at_s < chirps_end {
            return Err(Invalid::new(
                "commands.burst.at_s",
                format!(
                    "{} s falls before the single command chirp ends ({chirps_end:.3} s): with scheme \"both\" the burst follows it",
                    b.at_s
                ),
            ));
        }
        let nyquist = self.fs() / 2.0;
        if b.end_hz >= nyquist {
            return Err(Invalid::new(
                "commands.burst.end_hz",
                format!("{} must lie below the Nyquist frequency {nyquist} Hz", b.end_hz),
            ));
        }
        if b.start_hz < self.chirp.end_hz && self.chirp.start_hz < b.end_hz {
            return Err(Invalid::new(
                "commands.burst.start_hz",
                format!(
                    "the band {}-{} Hz overlaps the localization chirp's {}-{} Hz",
                    b.start_hz, b.end_hz, self.chirp.start_hz, self.chirp.end_hz
                ),
            ));
        }
        let burst_end = self.burst_end_s();
        if burst_end > self.capture.window_s {
            return Err(Invalid::new(
                "commands.burst.at_s",
                format!(
                    "the burst ends {burst_end:.3} s into the window (with the largest flight time and a \
                     {BURST_END_MARGIN_S} s margin), beyond capture.window_s {} s",
                    self.capture.window_s
                ),
            ));
        }
        Ok(())
    }

    fn check_channel_map_length(&self) -> Result<(), Invalid> {
        let map = &self.transmit.channel_map;
        if map.len() != self.speakers.len() {
            return Err(Invalid::new(
                "transmit.channel_map",
                format!(
                    "has {} entries but {} speakers are configured: give one device channel per speaker",
                    map.len(),
                    self.speakers.len()
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{edited, refused};
    use super::*;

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
        let e = refused(edited(|t| {
            t.replace("stagger_s = 0.2", "stagger_s = 0.2\nstager_s = 0.2")
        }));
        assert!(e.contains("stager_s"), "{e}");
    }

    #[test]
    fn missing_key_is_named() {
        let e = refused(edited(|t| t.replace("gdop_limit = 20.0", "")));
        assert!(e.contains("gdop_limit"), "{e}");
    }

    #[test]
    fn a_value_checked_against_another_section_is_named() {
        let e = refused(edited(|t| t.replace("channel = \"auto\"", "channel = 2")));
        assert!(e.contains("capture.channel"), "{e}");
        let e = refused(edited(|t| t.replace("watchdog_s = 30.0", "watchdog_s = 5.0")));
        assert!(e.contains("fins.watchdog_s"), "{e}");
        let e = refused(edited(|t| {
            t.replace("channel_map = [0, 1, 2, 3]", "channel_map = [0, 1, 2]")
        }));
        assert!(e.contains("transmit.channel_map") && e.contains("4 speakers"), "{e}");
    }

    #[test]
    fn command_chirps_are_checked_against_the_other_sections() {
        let e = refused(edited(|t| t.replace("start_hz = 9500.0", "start_hz = 8000.0")));
        assert!(
            e.contains("commands.left.start_hz") && e.contains("localization"),
            "{e}"
        );
        let e = refused(edited(|t| t.replace("start_hz = 11500.0", "start_hz = 10500.0")));
        assert!(e.contains("commands.right.start_hz") && e.contains("left"), "{e}");
        let e = refused(edited(|t| t.replace("at_s = 1.2", "at_s = 0.5")));
        assert!(e.contains("commands.at_s") && e.contains("inside"), "{e}");
        let e = refused(edited(|t| t.replace("at_s = 1.2", "at_s = 1.99")));
        assert!(e.contains("commands.at_s") && e.contains("capture.window_s"), "{e}");
        let e = refused(edited(|t| t.replace("speaker = 0", "speaker = 4")));
        assert!(e.contains("commands.speaker"), "{e}");
        let e = refused(edited(|t| t.replace("end_hz = 13000.0", "end_hz = 25000.0")));
        assert!(e.contains("commands.right.end_hz"), "{e}");
        for (at_s, problem) in [
            ("0.5", "sequence"),
            ("1.21", "single command chirp"),
            ("1.6", "capture.window_s"),
        ] {
            let e = refused(edited(|t| t.replace("at_s = 1.3", &format!("at_s = {at_s}"))));
            assert!(e.contains("commands.burst.at_s") && e.contains(problem), "{e}");
        }
        // Without the single chirps the burst may follow the sequence at once.
        edited(|t| {
            t.replace("at_s = 1.3", "at_s = 1.0")
                .replace("scheme = \"both\"", "scheme = \"bursts\"")
        })
        .unwrap();
        let burst_band = |band: &'static str| move |t: &str| t.replace("start_hz = 8700.0\nend_hz = 11700.0", band);
        let e = refused(edited(burst_band("start_hz = 3000.0\nend_hz = 5000.0")));
        assert!(
            e.contains("commands.burst.start_hz") && e.contains("localization"),
            "{e}"
        );
        let e = refused(edited(burst_band("start_hz = 20000.0\nend_hz = 24000.0")));
        assert!(e.contains("commands.burst.end_hz") && e.contains("Nyquist"), "{e}");
    }
}
