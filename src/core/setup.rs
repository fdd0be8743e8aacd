//! What the pure core is told about a deployment: the rig (water, speakers, tank), the protocol
//! (chirp, sequence, command chirps) and the receiver's processing settings (capture window,
//! detection, solver limits).
//!
//! Input: none; [`crate::config`] builds a [`Setup`] from a validated configuration file (its
//! sections are these types). Output: the values every core constructor takes, so the core never
//! sees the file's schema, its other sections or where it came from.

use serde::{Deserialize, Serialize};

use crate::core::capture::ChannelChoice;
use crate::core::geometry::Tank;
use crate::core::signal::chirp::Sweep;

/// Everything the core needs of a configuration. Field names match the configuration file's.
#[derive(Debug, Clone)]
pub struct Setup {
    pub sound_speed_m_s: f64,
    pub sample_rate_hz: u32,
    pub chirp: ChirpSpec,
    pub sequence: SequenceTiming,
    pub speakers: Vec<Speaker>,
    pub tank: Tank,
    pub capture: CaptureSettings,
    pub detection: DetectionSettings,
    pub solver: SolverLimits,
    pub commands: CommandSettings,
}

impl Setup {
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
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChirpSpec {
    pub sweep: Sweep,
    pub start_hz: f64,
    pub end_hz: f64,
    pub duration_s: f64,
    /// Path of a recorded template; empty for the synthetic chirp.
    pub template_wav: String,
    /// The template's samples, loaded with the config file when `template_wav` is set.
    #[serde(skip)]
    pub template: Option<Vec<f32>>,
    /// Path of a pulse calibration (`fishloc calibrate`); empty for none: the refinement then
    /// fits the template to every speaker's chirps.
    #[serde(default)]
    pub calibration: String,
    /// The calibration, loaded and checked against the speakers with the config file.
    #[serde(skip)]
    pub pulses: Option<std::sync::Arc<crate::core::pulse_calibration::PulseCalibration>>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceTiming {
    pub first_chirp_s: f64,
    pub stagger_s: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Speaker {
    pub name: String,
    pub position_m: [f64; 3],
    pub sigma_m: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureSettings {
    pub window_s: f64,
    pub pre_roll_s: f64,
    pub channel: ChannelChoice,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectionSettings {
    pub threshold_db: f64,
    pub first_path_fraction: f64,
    pub max_paths: usize,
    pub max_range_m: f64,
    pub refine_passes: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolverLimits {
    pub gdop_limit: f64,
    pub max_iterations: usize,
    pub convergence_m: f64,
    pub false_alarm_probability: f64,
    /// Prior 1-sigma of the receiver's sample-clock error (ppm) when nothing better is known;
    /// absent from older configurations, which get [`DEFAULT_SAMPLE_CLOCK_SIGMA_PPM`].
    #[serde(default = "default_sample_clock_sigma_ppm")]
    pub sample_clock_sigma_ppm: f64,
}

/// Two crystals of +-100 ppm tolerance each (transmitter DAC, ICS43434 clock), independent and
/// taken as uniform: sqrt(2) * 100 / sqrt(3) = 82 ppm, rounded up for ageing and temperature.
pub const DEFAULT_SAMPLE_CLOCK_SIGMA_PPM: f64 = 100.0;

fn default_sample_clock_sigma_ppm() -> f64 {
    DEFAULT_SAMPLE_CLOCK_SIGMA_PPM
}

/// The command chirps played after the localization sequence, and how they are detected.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandSettings {
    /// When a command chirp starts, seconds after the start of the transmission.
    pub at_s: f64,
    /// The speaker (play-order index) that plays it.
    pub speaker: usize,
    /// The best command filter must stand this far above its noise floor (dB).
    pub threshold_db: f64,
    /// ... and this far above the runner-up (dB).
    pub margin_db: f64,
    pub forward: CommandChirpSpec,
    pub left: CommandChirpSpec,
    pub right: CommandChirpSpec,
    /// Which commands are sent and heard; absent from older configurations: the single chirps
    /// alone, as before bursts.
    #[serde(default)]
    pub scheme: CommandScheme,
    /// The addressed command burst; absent from older configurations: [`BurstSettings::default`].
    #[serde(default)]
    pub burst: BurstSettings,
}

/// Which command scheme a transmitter sends and a robot obeys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CommandScheme {
    /// The three unaddressed single chirps only.
    #[default]
    Chirps,
    /// The addressed bursts only.
    Bursts,
    /// Both, side by side: a single chirp after the sequence, then the burst.
    Both,
}

impl CommandScheme {
    pub fn chirps(self) -> bool {
        self != CommandScheme::Bursts
    }

    pub fn bursts(self) -> bool {
        self != CommandScheme::Chirps
    }
}

/// The addressed command burst (docs/COMMANDS.md): where it sits, its band, who this robot is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BurstSettings {
    /// This robot's address, 0-62 (63 addresses every robot).
    pub robot_id: u8,
    /// When the burst's first symbol starts, seconds after the start of the transmission.
    pub at_s: f64,
    /// The band its eight sub-bands share (Hz).
    pub start_hz: f64,
    pub end_hz: f64,
    /// A burst is heard when the median of its symbols' margins (the chosen sub-band's peak
    /// power over the mean of the other candidates') reaches this (dB).
    pub threshold_db: f64,
}

impl Default for BurstSettings {
    fn default() -> BurstSettings {
        BurstSettings {
            robot_id: 0,
            at_s: 1.3,
            start_hz: 9500.0,
            end_hz: 13000.0,
            threshold_db: 8.0,
        }
    }
}

/// One command chirp's waveform.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandChirpSpec {
    pub sweep: Sweep,
    pub start_hz: f64,
    pub end_hz: f64,
    pub duration_s: f64,
}
