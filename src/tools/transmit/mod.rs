//! The transmitter file and the transmitter's command schedule.
//!
//! Input: the configuration (localization chirp, `sequence.first_chirp_s`, `sequence.stagger_s`,
//! speakers in play order) and optionally one extra chirp (a command chirp: waveform, speaker
//! channel, start time).
//! Output: a [`TransmitFile`]: one channel per speaker, channel i holding the chirp at
//! `first_chirp_s + i * stagger_s`, silence elsewhere, ending [`TAIL_MARGIN_S`] after the last
//! chirp -- with the default configuration the layout of the authors' `10ms_chirp_seq.wav`
//! (4 channels, chirp i at (i + 1) * 9600 samples, 39840 frames). It is written as 16-bit PCM and
//! played by [`crate::tools::transmit::playback`] (feature `alsa`).
//!
//! Also here: the command schedule file `fishloc transmit --play --commands FILE` reads, which
//! says which command follows the sequence in which period (see [`CommandSchedule::parse`]).

#[cfg(feature = "alsa")]
pub mod playback;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use chrono::DateTime;

use crate::config::Config;
use crate::core::signal::chirp::Chirp;

/// Silence after the last chirp: the reference files end 20 ms (960 samples) after it.
pub const TAIL_MARGIN_S: f64 = 0.020;

#[derive(Debug, thiserror::Error)]
pub enum TransmitError {
    #[error("extra chirp on channel {channel}, but the transmitter has only {channels} channel(s)")]
    ExtraChannel { channel: usize, channels: usize },
    #[error("extra chirp start {at_s} s must be a finite time >= 0 after the transmission start")]
    ExtraStart { at_s: f64 },
    #[error("extra chirp at {rate} Hz, but the transmitter runs at {expected} Hz")]
    ExtraRate { rate: f64, expected: f64 },
    #[error("{path}: cannot write the transmitter file: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("command schedule {path}: cannot read: {cause}")]
    ScheduleIo { path: PathBuf, cause: std::io::Error },
    #[error("command schedule {path}, line {line}: {problem}")]
    ScheduleLine { path: String, line: usize, problem: String },
}

/// A chirp appended to the localization sequence (a command chirp).
#[derive(Debug, Clone)]
pub struct ExtraChirp {
    pub chirp: Chirp,
    /// Transmitter channel (speaker index in play order) that plays it.
    pub channel: usize,
    /// Start, seconds after the start of the transmission.
    pub at_s: f64,
}

/// A multi-channel transmitter file, samples in [-1, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct TransmitFile {
    pub channels: usize,
    pub sample_rate: u32,
    /// Interleaved frames: `channels` samples per frame.
    pub interleaved: Vec<f32>,
}

impl TransmitFile {
    pub fn frames(&self) -> usize {
        self.interleaved.len() / self.channels.max(1)
    }

    /// One channel's samples.
    pub fn channel(&self, channel: usize) -> Vec<f32> {
        self.interleaved
            .iter()
            .skip(channel)
            .step_by(self.channels)
            .copied()
            .collect()
    }

    /// Writes 16-bit PCM (values clamped to [-1, 1]).
    pub fn write_wav(&self, path: &Path) -> Result<(), TransmitError> {
        let write_err = |e: hound::Error| TransmitError::Write {
            path: path.into(),
            reason: e.to_string(),
        };
        let channels = u16::try_from(self.channels).map_err(|_| TransmitError::Write {
            path: path.into(),
            reason: format!("{} channels do not fit a WAV header", self.channels),
        })?;
        let spec = hound::WavSpec {
            channels,
            sample_rate: self.sample_rate,
            bits_per_sample: 16,
            sample_format: hound::SampleFormat::Int,
        };
        let mut writer = hound::WavWriter::create(path, spec).map_err(write_err)?;
        for &v in &self.interleaved {
            writer.write_sample(to_i16(v)).map_err(write_err)?;
        }
        writer.finalize().map_err(write_err)
    }
}

/// A sample in [-1, 1] as 16-bit PCM, full scale 32767.
pub fn to_i16(v: f32) -> i16 {
    (v.clamp(-1.0, 1.0) * 32767.0).round() as i16
}

/// Sample at which speaker `index`'s chirp starts in the transmitter file.
pub fn chirp_start_sample(config: &Config, index: usize) -> usize {
    ((config.sequence.first_chirp_s + index as f64 * config.sequence.stagger_s) * config.fs()).round() as usize
}

/// Builds the transmitter file for `config`, with `extra` (a command chirp) if given.
pub fn build(config: &Config, extra: Option<&ExtraChirp>) -> Result<TransmitFile, TransmitError> {
    let channels = config.speakers.len();
    let fs = config.fs();
    let chirp = Chirp::localization(&config.setup());
    let mut placements: Vec<(usize, usize, &[f32])> = (0..channels)
        .map(|i| (i, chirp_start_sample(config, i), chirp.samples()))
        .collect();
    if let Some(extra) = extra {
        if extra.channel >= channels {
            return Err(TransmitError::ExtraChannel {
                channel: extra.channel,
                channels,
            });
        }
        if !(extra.at_s.is_finite() && extra.at_s >= 0.0) {
            return Err(TransmitError::ExtraStart { at_s: extra.at_s });
        }
        if (extra.chirp.sample_rate() - fs).abs() > 1e-9 {
            return Err(TransmitError::ExtraRate {
                rate: extra.chirp.sample_rate(),
                expected: fs,
            });
        }
        placements.push((extra.channel, (extra.at_s * fs).round() as usize, extra.chirp.samples()));
    }
    let last_end = placements
        .iter()
        .map(|(_, start, s)| start + s.len())
        .max()
        .unwrap_or(0);
    let frames = last_end + (TAIL_MARGIN_S * fs).round() as usize;
    let mut interleaved = vec![0.0f32; frames * channels];
    for (channel, start, samples) in placements {
        for (k, &v) in samples.iter().enumerate() {
            interleaved[(start + k) * channels + channel] += v;
        }
    }
    Ok(TransmitFile {
        channels,
        sample_rate: config.sample_rate_hz,
        interleaved,
    })
}

/// The commands a transmission can carry after its sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Command {
    Forward,
    Left,
    Right,
}

impl std::str::FromStr for Command {
    type Err = String;
    fn from_str(s: &str) -> Result<Command, String> {
        match s.to_ascii_lowercase().as_str() {
            "forward" => Ok(Command::Forward),
            "left" => Ok(Command::Left),
            "right" => Ok(Command::Right),
            _ => Err(format!("`{s}` is not a command (forward, left, right or none)")),
        }
    }
}

impl std::fmt::Display for Command {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Command::Forward => "forward",
            Command::Left => "left",
            Command::Right => "right",
        })
    }
}

/// Which command follows the sequence in which period.
///
/// File format (UTF-8 text, one entry per line; `#` starts a comment; blank lines are ignored):
///
/// ```text
/// # period index (floor((t - offset_s) / period_s) of the transmission time t, Unix seconds)
/// 179700000  forward
/// # or the UTC time of any instant inside the period (RFC 3339)
/// 2026-12-12T14:00:05Z  left
/// 179700002  none
/// ```
///
/// A command is `forward`, `left`, `right` or `none`. A period not listed carries no command;
/// a period listed twice is an error.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CommandSchedule {
    by_period: BTreeMap<i64, Option<Command>>,
}

impl CommandSchedule {
    /// Reads a schedule file for the periods of `config.schedule`.
    pub fn load(path: &Path, config: &Config) -> Result<CommandSchedule, TransmitError> {
        let text = std::fs::read_to_string(path).map_err(|source| TransmitError::ScheduleIo {
            path: path.into(),
            cause: source,
        })?;
        CommandSchedule::parse(&text, &path.display().to_string(), config)
    }

    /// Parses schedule text; `label` names it in errors.
    pub fn parse(text: &str, label: &str, config: &Config) -> Result<CommandSchedule, TransmitError> {
        let (period_s, offset_s) = (config.schedule.period_s, config.schedule.offset_s);
        let mut by_period = BTreeMap::new();
        for (n, raw) in text.lines().enumerate() {
            let line_error = |problem: String| TransmitError::ScheduleLine {
                path: label.to_string(),
                line: n + 1,
                problem,
            };
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let mut fields = line.split_whitespace();
            let (Some(when), Some(what), None) = (fields.next(), fields.next(), fields.next()) else {
                return Err(line_error(format!(
                    "expected `<period index or UTC time> <command>`, got `{line}`"
                )));
            };
            let period = match when.parse::<i64>() {
                Ok(index) => index,
                Err(_) => {
                    let t = DateTime::parse_from_rfc3339(when).map_err(|e| {
                        line_error(format!(
                            "`{when}` is neither a period index nor an RFC 3339 UTC time: {e}"
                        ))
                    })?;
                    let unix_s = t.timestamp() as f64 + f64::from(t.timestamp_subsec_nanos()) * 1e-9;
                    ((unix_s - offset_s) / period_s).floor() as i64
                }
            };
            let command = if what.eq_ignore_ascii_case("none") {
                None
            } else {
                Some(what.parse::<Command>().map_err(line_error)?)
            };
            if by_period.insert(period, command).is_some() {
                return Err(line_error(format!("period {period} is already scheduled")));
            }
        }
        Ok(CommandSchedule { by_period })
    }

    /// The command for period `index`, if any.
    pub fn command_for(&self, index: i64) -> Option<Command> {
        self.by_period.get(&index).copied().flatten()
    }

    pub fn len(&self) -> usize {
        self.by_period.len()
    }

    pub fn is_empty(&self) -> bool {
        self.by_period.is_empty()
    }
}

/// Where the transmitter takes each period's command from.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandSource {
    /// The sequence alone, every period.
    Nothing,
    /// The same command every period (`--command`).
    Every(Command),
    /// A command schedule file (`--commands`).
    Schedule(CommandSchedule),
}

impl CommandSource {
    pub fn command_for(&self, period_index: i64) -> Option<Command> {
        match self {
            CommandSource::Nothing => None,
            CommandSource::Every(c) => Some(*c),
            CommandSource::Schedule(s) => s.command_for(period_index),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_layout_is_the_reference_layout() {
        let config = Config::default();
        let file = build(&config, None).unwrap();
        assert_eq!((file.channels, file.sample_rate, file.frames()), (4, 48000, 39840));
        for ch in 0..4 {
            let samples = file.channel(ch);
            let nonzero: Vec<usize> = (0..samples.len()).filter(|&n| samples[n] != 0.0).collect();
            // Sample 0 of the chirp is sin(0) = 0; the first non-zero one follows it.
            assert_eq!(nonzero.first(), Some(&((ch + 1) * 9600 + 1)), "channel {ch}");
            assert_eq!(nonzero.last(), Some(&((ch + 1) * 9600 + 479)), "channel {ch}");
        }
    }

    #[test]
    fn extra_chirp_extends_the_file_and_is_checked() {
        let config = Config::default();
        let command = Chirp::sweep(
            crate::core::signal::chirp::Sweep::Linear,
            10_000.0,
            12_000.0,
            0.02,
            48000.0,
        );
        let extra = ExtraChirp {
            chirp: command.clone(),
            channel: 3,
            at_s: 1.0,
        };
        let file = build(&config, Some(&extra)).unwrap();
        assert_eq!(file.frames(), 48000 + 960 + 960);
        assert_eq!(file.channel(3)[48000 + 5], command.samples()[5]);
        assert!(file.channel(2)[48000..].iter().all(|&v| v == 0.0));
        let bad_channel = ExtraChirp {
            channel: 4,
            ..extra.clone()
        };
        assert!(matches!(
            build(&config, Some(&bad_channel)),
            Err(TransmitError::ExtraChannel {
                channel: 4,
                channels: 4
            })
        ));
        let bad_start = ExtraChirp {
            at_s: f64::NAN,
            ..extra.clone()
        };
        assert!(matches!(
            build(&config, Some(&bad_start)),
            Err(TransmitError::ExtraStart { .. })
        ));
    }

    #[test]
    fn schedule_file_parses_indices_and_utc_times() {
        let config = Config::default();
        let text = "# test\n179700000 forward\n2026-12-12T14:00:05Z Left # a comment\n\n179700002 none\n";
        let s = CommandSchedule::parse(text, "t", &config).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s.command_for(179_700_000), Some(Command::Forward));
        // 2026-12-12T14:00:05Z is Unix 1797084005: period 179708400 of 10 s.
        assert_eq!(s.command_for(179_708_400), Some(Command::Left));
        assert_eq!(s.command_for(179_700_002), None);
        assert_eq!(s.command_for(5), None);
    }

    #[test]
    fn schedule_errors_name_the_line() {
        let config = Config::default();
        let e = CommandSchedule::parse("1 forward\n2 backward\n", "cmds.txt", &config).unwrap_err();
        assert!(
            e.to_string().contains("cmds.txt, line 2") && e.to_string().contains("backward"),
            "{e}"
        );
        let e = CommandSchedule::parse("1 forward\n1 left\n", "c", &config).unwrap_err();
        assert!(
            e.to_string().contains("line 2") && e.to_string().contains("already"),
            "{e}"
        );
        let e = CommandSchedule::parse("yesterday left\n", "c", &config).unwrap_err();
        assert!(e.to_string().contains("RFC 3339"), "{e}");
        let e = CommandSchedule::parse("1\n", "c", &config).unwrap_err();
        assert!(e.to_string().contains("expected"), "{e}");
    }
}
