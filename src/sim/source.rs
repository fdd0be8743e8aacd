//! The simulated tank as an [`AudioSource`]: a robot moving on a circle, a transmitter on the
//! true clock and a receiver whose clock drifts, for `fishloc run --sim` and the daemon tests.
//!
//! Input: the [`Config`], an `Arc<SimClock>` shared with the daemon (true time is the
//! transmitter's clock, the clock's local reading the receiver's), and [`SimSettings`] (the
//! robot's path, SNR, multipath, noise seed, which periods carry which command chirp or burst).
//! Output: per [`AudioSource::capture`], the window whose first sample is taken when the
//! receiver clock reads `window.start_local_s`, rendered by [`TankSimulator`] with
//! `config.audio.channels` channels (the microphone in the slot `capture.channel` names, the
//! others silent, as the ICS43434 fills a stereo frame), after which the clock has advanced to
//! the window's end, as a live capture would. The [`CaptureTruth`] of every capture (true
//! position, command, burst, where the sequence landed) is kept in a shared [`TruthLog`].
//!
//! Timing: true time is the transmitter's clock until a leap second (see
//! [`SimSettings::leap_seconds_utc_s`]). The simulator puts the first sample at true time 0 and the transmission at
//! `pre_roll_s + clock_offset_s`. A window opening at true time `W` holds the transmission of
//! period `k` (true time `T_k = k * period + offset`), the one closest to `W + pre_roll`, so
//! `clock_offset_s = T_k - W - pre_roll`; the sample clock drifts with the receiver clock.
//!
//! A window longer than `capture.window_s` (the daemon's search window) holds every
//! transmission that reaches into it: the first one to start inside it, whose truth is
//! recorded, rendered with the noise, and the others (cut at the window's edges) added
//! without noise at the same level.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};

use crate::config::{ChannelChoice, Config, Setup};
use crate::core::burst::frame::Frame;
use crate::core::burst::BURST_S;
use crate::core::command::{command_chirps, COMMANDS};
use crate::core::protocol::FinCommand;
use crate::core::signal::chirp::Chirp;
use crate::robot::audio::{AudioError, AudioSource, CaptureReport, CaptureWindow};
use crate::robot::clock::{Clock, SimClock};
use crate::sim::burst_eval::burst_emission;
use crate::sim::depth::water_sound_speed_m_s;
use crate::sim::tank::{Emission, Scenario, TankSimulator, Truth};

/// The robot's path: a horizontal circle, one turn every `period_s` of true time (a radius of
/// 0 keeps it still).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotCircle {
    pub centre_m: [f64; 3],
    pub radius_m: f64,
    pub period_s: f64,
}

impl RobotCircle {
    /// Where the robot is at true time `true_s`.
    pub fn position_at(&self, true_s: f64) -> [f64; 3] {
        let angle = std::f64::consts::TAU * (true_s / self.period_s).rem_euclid(1.0);
        [
            self.centre_m[0] + self.radius_m * angle.cos(),
            self.centre_m[1] + self.radius_m * angle.sin(),
            self.centre_m[2],
        ]
    }
}

/// What the command speaker plays after one transmission's sequence.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PeriodCommands {
    /// A single command chirp at `commands.at_s`.
    pub chirp: Option<FinCommand>,
    /// An addressed burst at `commands.burst.at_s`.
    pub burst: Option<Frame>,
}

/// Which transmissions carry a command chirp or burst, by the transmitter's period index.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandPlan {
    Never,
    /// Every `k`-th period (index divisible by k), cycling forward, left, right.
    EveryKth {
        k: i64,
    },
    /// These periods, these command chirps.
    At(Vec<(i64, FinCommand)>),
    /// A transmitter's command schedule: these periods, these chirps and bursts (`fishloc run
    /// --sim --sim-schedule`, built by what reads the schedule file).
    Schedule(BTreeMap<i64, PeriodCommands>),
}

impl CommandPlan {
    /// The single command chirp of period `period_index`, if any.
    pub fn command_for(&self, period_index: i64) -> Option<FinCommand> {
        self.played(period_index).chirp
    }

    /// Everything the command speaker plays in period `period_index`.
    pub fn played(&self, period_index: i64) -> PeriodCommands {
        let chirp = |chirp| PeriodCommands { chirp, burst: None };
        match self {
            CommandPlan::Never => PeriodCommands::default(),
            CommandPlan::EveryKth { k } if *k > 0 && period_index.rem_euclid(*k) == 0 => {
                chirp(Some(COMMANDS[period_index.div_euclid(*k).rem_euclid(3) as usize]))
            }
            CommandPlan::EveryKth { .. } => PeriodCommands::default(),
            CommandPlan::At(list) => chirp(list.iter().find(|(p, _)| *p == period_index).map(|(_, c)| *c)),
            CommandPlan::Schedule(by_period) => by_period.get(&period_index).copied().unwrap_or_default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct SimSettings {
    pub path: RobotCircle,
    /// SNR of the direct paths (dB, as [`Scenario::snr_db`]).
    pub snr_db: f64,
    pub multipath: bool,
    /// Noise seed; each period mixes in its index.
    pub seed: u64,
    pub commands: CommandPlan,
    /// UTC readings (s since the epoch, ascending, a few) at which the transmitter's
    /// NTP-disciplined clock inserts a leap second: it repeats the second before, so every
    /// transmission due at or after one starts a second later in true time.
    pub leap_seconds_utc_s: Vec<f64>,
    /// Speakers (play order) that never play: a speaker out of the water, or shadowed.
    pub silent_speakers: Vec<usize>,
}

impl Default for SimSettings {
    /// A robot circling 0.8 m around (0.3, -0.3) at 1.8 m above the floor, where the speakers'
    /// geometry is good, once every 15 minutes (0.6 cm/s); 30 dB SNR with multipath, a command
    /// every third period.
    fn default() -> Self {
        SimSettings {
            path: RobotCircle {
                centre_m: [0.3, -0.3, 1.8],
                radius_m: 0.8,
                period_s: 900.0,
            },
            snr_db: 30.0,
            multipath: true,
            seed: 1,
            commands: CommandPlan::EveryKth { k: 3 },
            leap_seconds_utc_s: Vec::new(),
            silent_speakers: Vec::new(),
        }
    }
}

/// What the command speaker plays after the sequence: a single command chirp's waveform at
/// `commands.at_s` and the burst carrying `burst` at `commands.burst.at_s`.
pub fn command_emissions(setup: &Setup, chirp: Option<Arc<Chirp>>, burst: Option<&Frame>) -> Vec<Emission> {
    let chirp = chirp.map(|chirp| Emission {
        chirp,
        speaker: setup.commands.speaker,
        at_s: setup.commands.at_s,
        amplitude: 1.0,
    });
    chirp
        .into_iter()
        .chain(burst.map(|frame| burst_emission(setup, frame)))
        .collect()
}

/// What one simulated capture really held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureTruth {
    /// The transmitter's period index of the transmission nearest the window's expectation.
    pub period_index: i64,
    /// True time of the window's first sample.
    pub window_true_s: f64,
    /// True time the transmission started.
    pub transmission_true_s: f64,
    /// The robot's true position (at the middle of the sequence).
    pub position_m: [f64; 3],
    /// The command chirp played after the sequence, if any.
    pub command: Option<FinCommand>,
    /// The command burst played after the sequence, if any.
    pub burst: Option<Frame>,
    /// Receiver clock minus true time at the window's opening (s).
    pub clock_error_s: f64,
    /// Whether every speaker's direct-path chirp lies wholly inside the window.
    pub sequence_inside: bool,
}

/// The truths of the latest captures, shared between the source and whoever checks it.
#[derive(Debug, Clone, Default)]
pub struct TruthLog(Arc<Mutex<VecDeque<CaptureTruth>>>);

/// Captures whose truth is kept: a long simulated run must not grow without bound.
pub const TRUTH_LOG_CAPACITY: usize = 1024;

impl TruthLog {
    fn lock(&self) -> MutexGuard<'_, VecDeque<CaptureTruth>> {
        self.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// The latest [`TRUTH_LOG_CAPACITY`] truths, oldest first.
    pub fn all(&self) -> Vec<CaptureTruth> {
        self.lock().iter().copied().collect()
    }

    pub fn last(&self) -> Option<CaptureTruth> {
        self.lock().back().copied()
    }

    fn push(&self, truth: CaptureTruth) {
        let mut log = self.lock();
        if log.len() == TRUTH_LOG_CAPACITY {
            log.pop_front();
        }
        log.push_back(truth);
    }
}

pub struct SimSource {
    simulator: TankSimulator,
    setup: Setup,
    /// For windows longer than the configured one, planned at the first such window.
    long_simulator: Option<TankSimulator>,
    clock: Arc<SimClock>,
    settings: SimSettings,
    chirps: [Arc<Chirp>; 3],
    fs: f64,
    sample_rate: u32,
    pre_roll_s: f64,
    period_s: f64,
    offset_s: f64,
    command_at_s: f64,
    /// Time from the transmission's start to the middle of the sequence (s).
    sequence_middle_s: f64,
    chirp_len: f64,
    channels: usize,
    mic_channel: usize,
    mono: Vec<f32>,
    /// A long window's other transmissions, one at a time.
    other: Vec<f32>,
    truths: TruthLog,
}

impl SimSource {
    pub fn new(config: &Config, clock: Arc<SimClock>, settings: SimSettings) -> Result<SimSource, AudioError> {
        let channels = usize::from(config.audio.channels);
        let mic_channel = match config.capture.channel {
            ChannelChoice::Index(c) => c,
            ChannelChoice::Auto(_) => 0,
        };
        if mic_channel >= channels {
            return Err(AudioError::Capture(format!(
                "simulated microphone on channel {mic_channel}, but audio.channels = {channels}"
            )));
        }
        let speakers = config.speakers.len() as f64;
        // The tank's water, whatever the configuration assumes of it.
        let mut setup = config.setup();
        setup.sound_speed_m_s = water_sound_speed_m_s(config);
        Ok(SimSource {
            simulator: TankSimulator::new(&setup),
            setup,
            long_simulator: None,
            clock,
            settings,
            chirps: command_chirps(&config.setup()),
            fs: config.fs(),
            sample_rate: config.sample_rate_hz,
            pre_roll_s: config.capture.pre_roll_s,
            period_s: config.schedule.period_s,
            offset_s: config.schedule.offset_s,
            command_at_s: config.commands.at_s,
            sequence_middle_s: config.sequence.first_chirp_s + 0.5 * (speakers - 1.0) * config.sequence.stagger_s,
            chirp_len: config.chirp.duration_s * config.fs(),
            channels,
            mic_channel,
            mono: Vec::with_capacity(config.window_samples()),
            other: Vec::new(),
            truths: TruthLog::default(),
        })
    }

    /// A handle on the truths of the latest captures, in order.
    pub fn truths(&self) -> TruthLog {
        self.truths.clone()
    }

    /// True time at which the transmission of period `k` starts.
    fn transmission_true_s(&self, k: i64) -> f64 {
        let utc_s = k as f64 * self.period_s + self.offset_s;
        let leaps = self
            .settings
            .leap_seconds_utc_s
            .iter()
            .filter(|&&leap| leap <= utc_s)
            .count();
        utc_s + leaps as f64
    }

    fn chirp_of(&self, command: FinCommand) -> Arc<Chirp> {
        let index = COMMANDS.iter().position(|&c| c == command).unwrap_or(0);
        Arc::clone(&self.chirps[index])
    }

    /// The transmission of period `k` in a window opening at true time `window_true_s`.
    fn scenario(&self, k: i64, window_true_s: f64, drift_ppm: f64, snr_db: f64) -> Scenario {
        let transmission_true_s = self.transmission_true_s(k);
        let position_m = self
            .settings
            .path
            .position_at(transmission_true_s + self.sequence_middle_s);
        Scenario {
            receiver_m: position_m,
            snr_db,
            clock_offset_s: transmission_true_s - window_true_s - self.pre_roll_s,
            drift_ppm,
            multipath: self.settings.multipath,
            seed: self.settings.seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            silent_speakers: self.settings.silent_speakers.clone(),
            extra: self.command_emissions(k),
            shadowed: Vec::new(),
        }
    }

    /// The command chirp and burst of period `k`, as the command speaker plays them.
    fn command_emissions(&self, k: i64) -> Vec<Emission> {
        let played = self.settings.commands.played(k);
        command_emissions(
            &self.setup,
            played.chirp.map(|c| self.chirp_of(c)),
            played.burst.as_ref(),
        )
    }

    /// Renders a window of `frames` (more than the configured window) into `self.mono`:
    /// the first transmission starting inside it with the noise, every other one reaching into
    /// it at the same level without. Returns the first one's period and truth.
    fn render_long(&mut self, frames: usize, window_true_s: f64, drift_ppm: f64) -> Result<(i64, Truth), AudioError> {
        if self.long_simulator.as_ref().map(TankSimulator::window_samples) != Some(frames) {
            let mut setup = self.setup.clone();
            setup.capture.window_s = frames as f64 / self.fs;
            self.long_simulator = Some(TankSimulator::new(&setup));
        }
        let rate = 1.0 + drift_ppm * 1e-6;
        let window_end_true_s = window_true_s + frames as f64 / (self.fs * rate);
        let first = ((window_true_s - self.offset_s) / self.period_s).ceil() as i64;
        let first = (first - 1..=first + 1)
            .find(|&k| self.transmission_true_s(k) >= window_true_s)
            .unwrap_or(first);
        let scenario = self.scenario(first, window_true_s, drift_ppm, self.settings.snr_db);
        let simulator = self.long_simulator.as_ref().expect("planned above");
        let sim_error = |e| AudioError::Capture(format!("simulated tank: {e}"));
        let truth = simulator.render(&scenario, &mut self.mono).map_err(sim_error)?;
        // The transmission before can still be arriving (its command chirp and burst included).
        let reach_back_s = self.command_at_s.max(self.setup.commands.burst.at_s + BURST_S) + 1.0;
        let others = (first - 2..first + 3)
            .filter(|&k| k != first)
            .filter(|&k| {
                let t = self.transmission_true_s(k);
                t + reach_back_s > window_true_s && t < window_end_true_s
            })
            .collect::<Vec<_>>();
        for k in others {
            let quiet = self.scenario(k, window_true_s, drift_ppm, f64::INFINITY);
            let other = simulator.render(&quiet, &mut self.other).map_err(sim_error)?;
            let gain = (truth.scale / other.scale) as f32;
            for (m, &o) in self.mono.iter_mut().zip(&self.other) {
                *m += o * gain;
            }
        }
        Ok((first, truth))
    }
}

impl AudioSource for SimSource {
    fn capture(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError> {
        if window.sample_rate != self.sample_rate {
            return Err(AudioError::Capture(format!(
                "window at {} Hz, the simulated tank runs at {} Hz",
                window.sample_rate, self.sample_rate
            )));
        }
        self.clock.sleep_until_s(window.start_local_s);
        let drift_ppm = self.clock.drift_ppm();
        let rate = 1.0 + drift_ppm * 1e-6;
        let window_true_s = self.clock.true_s() - (self.clock.now_s() - window.start_local_s) / rate;

        let (period_index, truth) = if window.frames > self.simulator.window_samples() {
            self.render_long(window.frames, window_true_s, drift_ppm)?
        } else {
            let expected_true_s = window_true_s + self.pre_roll_s;
            let guess = ((expected_true_s - self.offset_s) / self.period_s).round() as i64;
            let period_index = (guess - 1..=guess + 1)
                .min_by(|&a, &b| {
                    let distance = |k| (self.transmission_true_s(k) - expected_true_s).abs();
                    distance(a).total_cmp(&distance(b))
                })
                .unwrap_or(guess);
            let scenario = self.scenario(period_index, window_true_s, drift_ppm, self.settings.snr_db);
            let truth = self
                .simulator
                .render(&scenario, &mut self.mono)
                .map_err(|e| AudioError::Capture(format!("simulated tank: {e}")))?;
            (period_index, truth)
        };
        let transmission_true_s = self.transmission_true_s(period_index);
        let position_m = self
            .settings
            .path
            .position_at(transmission_true_s + self.sequence_middle_s);
        let played = self.settings.commands.played(period_index);
        self.mono.resize(window.frames, 0.0);

        out.clear();
        out.resize(window.frames * self.channels, 0.0);
        for (frame, &v) in out.chunks_exact_mut(self.channels).zip(&self.mono) {
            frame[self.mic_channel] = v;
        }
        let last_start = window.frames as f64 - self.chirp_len;
        let sequence_inside = truth
            .direct_arrival_samples
            .iter()
            .all(|&s| (0.0..=last_start).contains(&s));
        self.truths.push(CaptureTruth {
            period_index,
            window_true_s,
            transmission_true_s,
            position_m,
            command: played.chirp,
            burst: played.burst,
            clock_error_s: window.start_local_s - window_true_s,
            sequence_inside,
        });
        self.clock
            .sleep_until_true_s(window_true_s + window.frames as f64 / (self.fs * rate));
        Ok(CaptureReport {
            channels: self.channels,
            frames: window.frames,
            overruns: 0,
            reopened: false,
        })
    }

    fn describe(&self) -> String {
        format!(
            "simulated tank (robot circling r = {} m, SNR {} dB)",
            self.settings.path.radius_m, self.settings.snr_db
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::arrivals::LocateHints;
    use crate::core::capture::to_mono;
    use crate::core::pipeline::{Locator, Verdict};

    const START: f64 = 1_797_000_000.0;

    #[test]
    fn the_window_holds_the_transmission_where_the_receiver_clock_puts_it() {
        let config = Config::default();
        for (offset_s, drift_ppm) in [(0.0, 0.0), (0.03, 50.0), (-0.02, -80.0)] {
            let clock = Arc::new(
                SimClock::new(START + 3.0, 0.0)
                    .unwrap()
                    .with_offset_s(offset_s)
                    .with_drift_ppm(drift_ppm),
            );
            let mut source = SimSource::new(&config, Arc::clone(&clock), SimSettings::default()).unwrap();
            // The receiver opens its window pre_roll before its own reading of the transmission.
            let window = CaptureWindow {
                start_local_s: START + 10.0 - config.capture.pre_roll_s,
                frames: config.window_samples(),
                sample_rate: config.sample_rate_hz,
            };
            let mut frames = Vec::new();
            let report = source.capture(&window, &mut frames).unwrap();
            assert_eq!(report.channels, 2);
            let truth = source.truths().last().unwrap();
            assert_eq!(truth.period_index, (START / 10.0) as i64 + 1);
            assert!(truth.sequence_inside);
            let expected_error = offset_s + (truth.window_true_s - (START + 3.0)) * drift_ppm * 1e-6;
            assert!((truth.clock_error_s - expected_error).abs() < 1e-6, "{truth:?}");
            // The clock has moved to the window's end.
            let end_local = window.start_local_s + config.capture.window_s;
            assert!(
                (clock.now_s() - end_local).abs() < 1e-6,
                "{}",
                clock.now_s() - end_local
            );

            let mut mono = Vec::new();
            to_mono(&frames, report.channels, config.capture.channel, &mut mono).unwrap();
            let hints = LocateHints {
                sample_clock_ppm: drift_ppm,
                ..LocateHints::from_setup(&config.setup())
            };
            let outcome = Locator::new(&config.setup()).locate(&mono, &hints);
            let Verdict::Fix(s) = &outcome.verdict else {
                panic!("{outcome:?}")
            };
            let error = crate::config::distance(s.position_m, truth.position_m);
            // Accuracy is the pipeline's business (see `fishloc eval`); this checks the robot is
            // where the truth says.
            assert!(error < 0.15, "error {error} m");
            // A receiver ahead by T sees the transmission T late in its window.
            let bias_s = s.clock_bias_m / config.sound_speed_m_s;
            let ahead_s = truth.clock_error_s;
            assert!(
                (bias_s - (config.capture.pre_roll_s + ahead_s)).abs() < 2e-5,
                "bias {bias_s}, clock ahead {ahead_s}"
            );
        }
    }

    #[test]
    fn a_search_window_holds_every_transmission_reaching_into_it() {
        let config = Config::default();
        let clock = Arc::new(SimClock::new(START + 3.0, 0.0).unwrap());
        let mut source = SimSource::new(&config, Arc::clone(&clock), SimSettings::default()).unwrap();
        // Opening 0.3 s before a transmission: the next one, 10.3 s in, is inside too.
        let window = CaptureWindow {
            start_local_s: START + 10.0 - 0.3,
            frames: config.search_window_samples(),
            sample_rate: config.sample_rate_hz,
        };
        let mut frames = Vec::new();
        source.capture(&window, &mut frames).unwrap();
        let truth = source.truths().last().unwrap();
        assert_eq!(truth.period_index, (START / 10.0) as i64 + 1);
        assert!(truth.sequence_inside);
        let mut mono = Vec::new();
        to_mono(&frames, 2, config.capture.channel, &mut mono).unwrap();
        assert_eq!(mono.len(), config.search_window_samples());
        let fs = config.fs();
        let rms = |from_s: f64, to_s: f64| {
            let part = &mono[(from_s * fs) as usize..(to_s * fs) as usize];
            (part.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>() / part.len() as f64).sqrt()
        };
        // Both sequences stand far above the quiet between them.
        let quiet = rms(4.0, 9.0);
        assert!(rms(0.3, 1.3) > 5.0 * quiet && rms(10.3, 11.3) > 5.0 * quiet, "{quiet}");
        let hints = LocateHints::from_setup(&config.setup());
        let outcome = Locator::new(&config.search_setup()).locate(&mono, &hints);
        let Verdict::Fix(s) = &outcome.verdict else {
            panic!("{outcome:?}")
        };
        assert!(crate::config::distance(s.position_m, truth.position_m) < 0.15);
        // The fix is one of the two transmissions, a whole period apart.
        let bias_s = s.clock_bias_m / config.sound_speed_m_s;
        assert!((bias_s - 0.3).abs() < 1e-3 || (bias_s - 10.3).abs() < 1e-3, "{bias_s}");
    }

    #[test]
    fn command_plans_pick_periods() {
        let every = CommandPlan::EveryKth { k: 3 };
        let picked: Vec<_> = (0..9).map(|p| every.command_for(p)).collect();
        assert_eq!(picked[0], Some(FinCommand::Forward));
        assert_eq!(picked[3], Some(FinCommand::Left));
        assert_eq!(picked[6], Some(FinCommand::Right));
        assert_eq!(picked.iter().flatten().count(), 3);
        let list = CommandPlan::At(vec![(5, FinCommand::Right)]);
        assert_eq!(list.command_for(5), Some(FinCommand::Right));
        assert_eq!(list.command_for(6), None);
        assert_eq!(CommandPlan::Never.command_for(0), None);
    }

    #[test]
    fn a_scheduled_burst_is_played_and_heard_from_the_fix() {
        use crate::core::burst::demodulator::BurstReceiver;
        use crate::core::burst::frame::{Address, BurstCommand};
        let config = Config::default();
        let period = (START / 10.0) as i64 + 1;
        let frame = Frame {
            address: Address::Robot(2),
            command: BurstCommand::Left,
            parameter: 3,
            period: 5,
        };
        let both = PeriodCommands {
            chirp: Some(FinCommand::Right),
            burst: Some(frame),
        };
        let plan = CommandPlan::Schedule(BTreeMap::from([(period, both)]));
        assert_eq!(plan.played(period), both);
        assert_eq!(plan.command_for(period), Some(FinCommand::Right));
        assert_eq!(plan.played(period + 1), PeriodCommands::default());

        let clock = Arc::new(SimClock::new(START + 3.0, 0.0).unwrap());
        let settings = SimSettings {
            commands: plan,
            ..SimSettings::default()
        };
        let mut source = SimSource::new(&config, clock, settings).unwrap();
        let window = CaptureWindow {
            start_local_s: START + 10.0 - config.capture.pre_roll_s,
            frames: config.window_samples(),
            sample_rate: config.sample_rate_hz,
        };
        let mut frames = Vec::new();
        source.capture(&window, &mut frames).unwrap();
        let truth = source.truths().last().unwrap();
        assert_eq!(
            (truth.period_index, truth.command, truth.burst),
            (period, Some(FinCommand::Right), Some(frame))
        );
        let mut mono = Vec::new();
        to_mono(&frames, 2, config.capture.channel, &mut mono).unwrap();
        let outcome = Locator::new(&config.setup()).locate(&mono, &LocateHints::from_setup(&config.setup()));
        let heard = BurstReceiver::new(&config.setup()).hear(&mono, &outcome, 0.0).heard();
        assert_eq!(heard.map(|h| h.frame), Some(Ok(frame)));
    }

    #[test]
    fn the_robot_circles() {
        let path = RobotCircle {
            centre_m: [0.0, 0.0, 1.2],
            radius_m: 1.5,
            period_s: 600.0,
        };
        let a = path.position_at(0.0);
        let b = path.position_at(150.0);
        assert!((a[0] - 1.5).abs() < 1e-9 && a[1].abs() < 1e-9);
        assert!(b[0].abs() < 1e-9 && (b[1] - 1.5).abs() < 1e-9);
        assert_eq!(path.position_at(600.0 * 1e6 + 150.0)[2], 1.2);
    }
}
