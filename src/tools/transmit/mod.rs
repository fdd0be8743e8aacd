//! The transmitter file and the transmitter's command schedule.
//!
//! Input: the configuration (localization chirp, `sequence.first_chirp_s`, `sequence.stagger_s`,
//! speakers in play order) and extra chirps (a command chirp, a command burst: waveform, speaker
//! channel, start time; [`extras_for`] makes them for a scheduled command).
//! Output: a [`TransmitFile`]: one channel per speaker, channel i holding the chirp at
//! `first_chirp_s + i * stagger_s`, silence elsewhere, ending [`TAIL_MARGIN_S`] after the last
//! chirp -- with the default configuration the layout of the authors' `10ms_chirp_seq.wav`
//! (4 channels, chirp i at (i + 1) * 9600 samples, 39840 frames). It is written as 16-bit PCM and
//! played by [`crate::tools::transmit::playback`] (feature `alsa`).
//!
//! Also here: the command schedule file `fishloc transmit --play --commands FILE` reads, which
//! says which command follows the sequence in which period, and for which robot (see
//! [`CommandSchedule::parse`]).

#[cfg(feature = "alsa")]
pub mod playback;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use chrono::DateTime;

use crate::config::Config;
use crate::core::burst::frame::{period_code, Address, BurstCommand, Frame, MAX_PARAMETER};
use crate::core::burst::{modulation, BurstLayout};
use crate::core::command;
use crate::core::protocol::FinCommand;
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

/// Builds the transmitter file for `config`, with `extras` (a command chirp, a burst).
pub fn build(config: &Config, extras: &[ExtraChirp]) -> Result<TransmitFile, TransmitError> {
    let channels = config.speakers.len();
    let fs = config.fs();
    let chirp = Chirp::localization(&config.setup());
    let mut placements: Vec<(usize, usize, &[f32])> = (0..channels)
        .map(|i| (i, chirp_start_sample(config, i), chirp.samples()))
        .collect();
    for extra in extras {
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

impl Command {
    pub fn fin_command(self) -> FinCommand {
        match self {
            Command::Forward => FinCommand::Forward,
            Command::Left => FinCommand::Left,
            Command::Right => FinCommand::Right,
        }
    }

    pub fn burst_command(self) -> BurstCommand {
        match self {
            Command::Forward => BurstCommand::Forward,
            Command::Left => BurstCommand::Left,
            Command::Right => BurstCommand::Right,
        }
    }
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

/// A burst's content as a schedule names it; the period index is the transmission's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BurstOrder {
    pub address: Address,
    pub command: BurstCommand,
    /// How long the command runs (s, 0-15; 0 for the robot's configured duration).
    pub parameter: u8,
}

impl BurstOrder {
    pub fn frame(&self, period_index: i64) -> Frame {
        Frame {
            address: self.address,
            command: self.command,
            parameter: self.parameter,
            period: period_code(period_index),
        }
    }
}

/// What a schedule line asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheduled {
    /// `<when> <command>`: the single chirp (with the bursts scheme, also a burst to all).
    Chirp(Command),
    /// `<when> <robot id | all> <command> [parameter]`: a burst.
    Burst(BurstOrder),
}

impl std::fmt::Display for Scheduled {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Scheduled::Chirp(c) => write!(f, "{c}"),
            Scheduled::Burst(b) => write!(f, "burst {} to {} ({} s)", b.command, b.address, b.parameter),
        }
    }
}

/// What the command speaker plays for `scheduled` in period `period_index`, as
/// `commands.scheme` says: a single chirp (schemes `chirps`, `both`), a burst (`bursts`, `both`;
/// a single-chirp line is then also a burst to every robot). A burst line under the `chirps`
/// scheme gives nothing (the schedule's loading refuses it).
pub fn played(config: &Config, scheduled: Scheduled, period_index: i64) -> (Option<Command>, Option<Frame>) {
    let scheme = config.commands.scheme;
    let (chirp, order) = match scheduled {
        Scheduled::Chirp(c) => (
            scheme.chirps().then_some(c),
            BurstOrder {
                address: Address::All,
                command: c.burst_command(),
                parameter: 0,
            },
        ),
        Scheduled::Burst(order) => (None, order),
    };
    (chirp, scheme.bursts().then(|| order.frame(period_index)))
}

/// The chirps that follow the sequence for `scheduled` in period `period_index`: those
/// [`played`] names.
pub fn extras_for(config: &Config, scheduled: Scheduled, period_index: i64) -> Vec<ExtraChirp> {
    let (chirp, frame) = played(config, scheduled, period_index);
    let chirp = chirp.map(|c| command_chirp(config, c));
    chirp.into_iter().chain(frame.map(|f| burst(config, &f))).collect()
}

/// The single command chirp for `command`: its `[commands]` waveform on `commands.speaker` at
/// `commands.at_s`.
pub fn command_chirp(config: &Config, command: Command) -> ExtraChirp {
    ExtraChirp {
        chirp: command::command_chirp(&config.setup(), command.fin_command()),
        channel: config.commands.speaker,
        at_s: config.commands.at_s,
    }
}

/// The burst carrying `frame`, on `commands.speaker` at `commands.burst.at_s`.
pub fn burst(config: &Config, frame: &Frame) -> ExtraChirp {
    let layout = BurstLayout::new(&config.setup());
    let samples = modulation::waveform(&layout, frame.encode());
    ExtraChirp {
        chirp: Chirp::from_samples(&samples, layout.fs, layout.start_hz, layout.end_hz)
            .expect("a burst's waveform has chirps in it"),
        channel: config.commands.speaker,
        at_s: layout.at_s,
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
/// # a burst: a robot id (0-62) or `all`, a command, and how long it runs (s, 0-15; 0 or
/// # absent: the robot's configured duration)
/// 179700003  3    left  4
/// 179700004  all  stop
/// ```
///
/// A single-chirp command is `forward`, `left`, `right` or `none`; a burst's also `stop`,
/// `dive`, `surface` or `hold`. A burst line needs `commands.scheme` `bursts` or `both`. A
/// period not listed carries no command; a period listed twice is an error.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CommandSchedule {
    by_period: BTreeMap<i64, Option<Scheduled>>,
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
            let fields: Vec<&str> = line.split_whitespace().collect();
            let (when, rest) = match fields.as_slice() {
                [when, rest @ ..] if (1..=3).contains(&rest.len()) => (*when, rest),
                _ => {
                    return Err(line_error(format!(
                        "expected `<period index or UTC time> <command>` or `<period index or UTC time> \
                         <robot id or all> <command> [parameter]`, got `{line}`"
                    )))
                }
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
            let command = match rest {
                [what] if what.eq_ignore_ascii_case("none") => None,
                [what] => Some(Scheduled::Chirp(what.parse::<Command>().map_err(line_error)?)),
                [whom, what, parameter @ ..] => {
                    if !config.commands.scheme.bursts() {
                        return Err(line_error(format!(
                            "`{line}` names a robot, but commands.scheme is \"chirps\": only bursts are addressed"
                        )));
                    }
                    let parameter = match parameter {
                        [] => 0,
                        [p] => p.parse::<u8>().ok().filter(|&p| p <= MAX_PARAMETER).ok_or_else(|| {
                            line_error(format!("`{p}` is not a parameter: whole seconds 0-{MAX_PARAMETER}"))
                        })?,
                        _ => unreachable!("at most three fields after the time"),
                    };
                    Some(Scheduled::Burst(BurstOrder {
                        address: whom.parse::<Address>().map_err(line_error)?,
                        command: what.parse::<BurstCommand>().map_err(line_error)?,
                        parameter,
                    }))
                }
                [] => unreachable!("at least one field after the time"),
            };
            if by_period.insert(period, command).is_some() {
                return Err(line_error(format!("period {period} is already scheduled")));
            }
        }
        Ok(CommandSchedule { by_period })
    }

    /// The command for period `index`, if any.
    pub fn command_for(&self, index: i64) -> Option<Scheduled> {
        self.by_period.get(&index).copied().flatten()
    }

    /// Every period that carries a command, ascending, with its command.
    pub fn commands(&self) -> impl Iterator<Item = (i64, Scheduled)> + '_ {
        self.by_period.iter().filter_map(|(&k, c)| c.map(|c| (k, c)))
    }

    pub fn len(&self) -> usize {
        self.by_period.len()
    }

    pub fn is_empty(&self) -> bool {
        self.by_period.is_empty()
    }
}

/// One order as a schedule line names it without its time (`transmit --command`, `simulate
/// --command`): `left`, or a burst `<robot id | all> <command> [parameter]`; `none` is none.
pub fn parse_order(text: &str, config: &Config) -> Result<Option<Scheduled>, TransmitError> {
    Ok(CommandSchedule::parse(&format!("0 {text}"), "--command", config)?.command_for(0))
}

/// Where the transmitter takes each period's command from.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandSource {
    /// The sequence alone, every period.
    Nothing,
    /// The same order every period (`--command`).
    Every(Scheduled),
    /// A command schedule file (`--commands`).
    Schedule(CommandSchedule),
}

impl CommandSource {
    pub fn command_for(&self, period_index: i64) -> Option<Scheduled> {
        match self {
            CommandSource::Nothing => None,
            CommandSource::Every(order) => Some(*order),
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
        let file = build(&config, &[]).unwrap();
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
        let file = build(&config, std::slice::from_ref(&extra)).unwrap();
        assert_eq!(file.frames(), 48000 + 960 + 960);
        assert_eq!(file.channel(3)[48000 + 5], command.samples()[5]);
        assert!(file.channel(2)[48000..].iter().all(|&v| v == 0.0));
        let bad_channel = ExtraChirp {
            channel: 4,
            ..extra.clone()
        };
        assert!(matches!(
            build(&config, &[bad_channel]),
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
            build(&config, &[bad_start]),
            Err(TransmitError::ExtraStart { .. })
        ));
    }

    #[test]
    fn schedule_file_parses_indices_and_utc_times() {
        let config = Config::default();
        let text = "# test\n179700000 forward\n2026-12-12T14:00:05Z Left # a comment\n\n179700002 none\n";
        let s = CommandSchedule::parse(text, "t", &config).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s.command_for(179_700_000), Some(Scheduled::Chirp(Command::Forward)));
        // 2026-12-12T14:00:05Z is Unix 1797084005: period 179708400 of 10 s.
        assert_eq!(s.command_for(179_708_400), Some(Scheduled::Chirp(Command::Left)));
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
        for (line, problem) in [
            ("1 63 left", "robot id"),
            ("1 3 backward", "backward"),
            ("1 3 left 16", "parameter"),
            ("1 3 left x", "parameter"),
            ("1 3 left 4 5", "expected"),
        ] {
            let e = CommandSchedule::parse(line, "c", &config).unwrap_err().to_string();
            assert!(e.contains(problem), "{line}: {e}");
        }
        let mut chirps_only = config.clone();
        chirps_only.commands.scheme = crate::config::CommandScheme::Chirps;
        let e = CommandSchedule::parse("1 3 left", "c", &chirps_only).unwrap_err();
        assert!(e.to_string().contains("chirps"), "{e}");
    }

    #[test]
    fn schedule_lines_may_name_a_robot() {
        let config = Config::default();
        let s = CommandSchedule::parse("10 3 left 4\n11 all stop\n13 none\n12 forward\n", "t", &config).unwrap();
        let order = |address, command, parameter| {
            Some(Scheduled::Burst(BurstOrder {
                address,
                command,
                parameter,
            }))
        };
        assert_eq!(s.command_for(10), order(Address::Robot(3), BurstCommand::Left, 4));
        assert_eq!(s.command_for(11), order(Address::All, BurstCommand::Stop, 0));
        assert_eq!(s.command_for(12), Some(Scheduled::Chirp(Command::Forward)));
        let listed: Vec<i64> = s.commands().map(|(k, _)| k).collect();
        assert_eq!(listed, [10, 11, 12], "ascending, `none` left out");
    }

    #[test]
    fn extras_follow_the_scheme() {
        let mut config = Config::default();
        let burst_to_3 = Scheduled::Burst(BurstOrder {
            address: Address::Robot(3),
            command: BurstCommand::Left,
            parameter: 2,
        });
        let old = Scheduled::Chirp(Command::Right);
        // Both: an old line gives its chirp and a burst to all; a burst line only the burst.
        let extras = extras_for(&config, old, 9);
        assert_eq!(extras.len(), 2);
        assert_eq!(extras[0].at_s, config.commands.at_s);
        assert_eq!(extras[1].at_s, config.commands.burst.at_s);
        let layout = BurstLayout::new(&config.setup());
        let to_all = Frame {
            address: Address::All,
            command: BurstCommand::Right,
            parameter: 0,
            period: 1,
        };
        assert_eq!(
            extras[1].chirp.samples(),
            &modulation::waveform(&layout, to_all.encode())[..]
        );
        assert_eq!(extras_for(&config, burst_to_3, 9).len(), 1);
        config.commands.scheme = crate::config::CommandScheme::Chirps;
        assert_eq!(extras_for(&config, old, 9).len(), 1);
        assert!(extras_for(&config, burst_to_3, 9).is_empty());
        config.commands.scheme = crate::config::CommandScheme::Bursts;
        let extras = extras_for(&config, old, 9);
        assert_eq!((extras.len(), extras[0].at_s), (1, config.commands.burst.at_s));
        // The file holds the burst after the single chirp.
        config.commands.scheme = crate::config::CommandScheme::Both;
        let file = build(&config, &extras_for(&config, old, 9)).unwrap();
        let burst_end = ((config.commands.burst.at_s + 0.395) * 48000.0).round() as usize;
        assert_eq!(file.frames(), burst_end + 960);
    }
}
