//! Command chirps: one recording → which of the three commands (forward, left, right) was
//! played after the localization sequence, if any, and how sure that is.
//!
//! Input: the mono recording (DC removed), where the transmission starts in it (s after the
//! first sample) and the receiver's sample-clock error. Output: a [`CommandDecision`]: every
//! command filter's post-correlation SNR and, when the best one stands `commands.threshold_db`
//! above its noise floor and `commands.margin_db` above the runner-up, the detected command with
//! its SNR and margin. A cycle without a command chirp yields no command.
//!
//! [`CommandBank::hear`] is what `locate` and the daemon trust: the search from a fix's
//! transmission start (its clock bias), and none without a fix ([`CommandHearing::NoFix`]).
//!
//! Each command chirp has its own [`CoarseFilter`], planned once for the search segment: from
//! [`SEARCH_BEFORE_S`] before the chirp is due to [`SEARCH_AFTER_S`] after it could end (the
//! largest flight time included). A filter's score is the largest envelope sample in that
//! segment over its noise floor, the Rayleigh rms estimated from the envelope's median as the
//! arrivals stage does.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::core::pipeline::Outcome;
use crate::core::protocol::FinCommand;
use crate::core::setup::{CommandChirpSpec, Setup};
use crate::core::signal::chirp::Chirp;
use crate::core::signal::matched_filter::{tamed, CoarseFilter};

/// Search starts this long before the chirp is due (s): the start estimate's error.
pub const SEARCH_BEFORE_S: f64 = 0.05;
/// ... and ends this long after the chirp could end (s): reverberation and start error.
pub const SEARCH_AFTER_S: f64 = 0.05;
/// Rayleigh noise: rms / median of the envelope.
const RAYLEIGH_RMS_PER_MEDIAN: f64 = 1.201_122_4;

/// The three commands in bank order.
pub const COMMANDS: [FinCommand; 3] = [FinCommand::Forward, FinCommand::Left, FinCommand::Right];

/// A detected command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DetectedCommand {
    #[serde(rename = "name")]
    pub command: FinCommand,
    /// Post-correlation SNR of the best filter's peak (dB).
    pub snr_db: f64,
    /// How far the best filter's SNR stands above the runner-up's (dB); a silent runner-up
    /// counts as the lowest SNR a filter that hears anything can have (-1.6 dB).
    pub margin_db: f64,
}

/// What the command filters saw in one recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandDecision {
    /// Per command in [`COMMANDS`] order: the peak's SNR in the search segment (dB);
    /// `-inf` when the segment lies outside the recording or is silent.
    pub snr_db: [f64; 3],
    /// The command, when it passed the threshold and the margin.
    pub detected: Option<DetectedCommand>,
}

/// What became of a recording's command chirp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CommandHearing {
    /// Searched for from the fix's transmission start.
    Searched(CommandDecision),
    /// Not searched for: only a fix says where the transmission started, and so where a command
    /// chirp is due; from a guessed start a reflection or another sound could pass for one.
    NoFix,
}

impl CommandHearing {
    /// Why no command chirp was searched for, in the `NoFix` case.
    pub const NO_FIX: &'static str = "no fix, and a command is only trusted from a fix's transmission start";

    /// The command to obey, if any.
    pub fn detected(&self) -> Option<DetectedCommand> {
        match self {
            CommandHearing::Searched(decision) => decision.detected,
            CommandHearing::NoFix => None,
        }
    }
}

/// The waveform of one command chirp.
pub fn command_chirp(setup: &Setup, command: FinCommand) -> Chirp {
    let c = chirp_config(setup, command);
    Chirp::sweep(c.sweep, c.start_hz, c.end_hz, c.duration_s, setup.fs())
}

/// The three command chirps, shared (the simulator plays them as extra emissions).
pub fn command_chirps(setup: &Setup) -> [Arc<Chirp>; 3] {
    COMMANDS.map(|command| Arc::new(command_chirp(setup, command)))
}

fn chirp_config(setup: &Setup, command: FinCommand) -> CommandChirpSpec {
    match command {
        FinCommand::Forward => setup.commands.forward,
        FinCommand::Left => setup.commands.left,
        FinCommand::Right => setup.commands.right,
    }
}

/// The bank of command filters; reuse one for every recording.
pub struct CommandBank {
    filters: [CoarseFilter; 3],
    at_s: f64,
    segment_s: f64,
    fs: f64,
    threshold_db: f64,
    margin_db: f64,
    sorted: Vec<f32>,
    /// A too loud segment, scaled down.
    scaled: Vec<f32>,
}

impl CommandBank {
    pub fn new(setup: &Setup) -> CommandBank {
        let longest_s = COMMANDS
            .iter()
            .map(|&c| chirp_config(setup, c).duration_s)
            .fold(0.0, f64::max);
        // At the configured speed; water 5 % slower (0 °C against 1480 m/s) moves the chirp
        // by 0.05 × max flight, within the segment's SEARCH_AFTER_S.
        let max_flight_s = setup.detection.max_range_m / setup.sound_speed_m_s;
        let segment_s = SEARCH_BEFORE_S + longest_s + max_flight_s + SEARCH_AFTER_S;
        // A little slack for the sample clock running fast.
        let max_samples = (segment_s * setup.fs() * 1.01).ceil() as usize + 1;
        let filters = COMMANDS.map(|command| CoarseFilter::new(&command_chirp(setup, command), max_samples));
        CommandBank {
            filters,
            at_s: setup.commands.at_s,
            segment_s,
            fs: setup.fs(),
            threshold_db: setup.commands.threshold_db,
            margin_db: setup.commands.margin_db,
            sorted: Vec::new(),
            scaled: Vec::new(),
        }
    }

    /// The command chirp of `samples`, located as `outcome`: searched for from its fix's
    /// transmission start (the clock bias), not at all without a fix.
    pub fn hear(&mut self, samples: &[f32], outcome: &Outcome, sample_clock_ppm: f64) -> CommandHearing {
        match self.transmission_start_s(outcome) {
            Some(start_s) => CommandHearing::Searched(self.classify(samples, start_s, sample_clock_ppm)),
            None => CommandHearing::NoFix,
        }
    }

    /// Where [`hear`](Self::hear) takes the transmission to start (s after the first sample):
    /// the fix's clock bias at the speed it was located at; `None` without a fix.
    pub fn transmission_start_s(&self, outcome: &Outcome) -> Option<f64> {
        outcome
            .verdict
            .fix()
            .map(|fix| fix.clock_bias_m / outcome.sound_speed.m_s)
    }

    /// Classifies the command chirp of a recording whose transmission starts
    /// `transmission_start_s` after its first sample.
    pub fn classify(&mut self, samples: &[f32], transmission_start_s: f64, sample_clock_ppm: f64) -> CommandDecision {
        let mut snr_db = [f64::NEG_INFINITY; 3];
        if let Some(range) = self.search_segment(samples.len(), transmission_start_s, sample_clock_ppm) {
            let segment = tamed(&samples[range], &mut self.scaled);
            for (filter, snr) in self.filters.iter_mut().zip(&mut snr_db) {
                *snr = peak_snr_db(filter, segment, &mut self.sorted);
            }
        }
        let mut order = [0, 1, 2];
        order.sort_by(|&a, &b| snr_db[b].total_cmp(&snr_db[a]));
        // A silent runner-up (-inf) counts as the lowest score a filter that hears anything can
        // have, so that the margin stays finite (subnormal input silences whole bands).
        let (best, runner_up) = (snr_db[order[0]], snr_db[order[1]].max(lowest_heard_snr_db()));
        let margin_db = best - runner_up;
        let detected = (best >= self.threshold_db && margin_db >= self.margin_db).then_some(DetectedCommand {
            command: COMMANDS[order[0]],
            snr_db: best,
            margin_db,
        });
        CommandDecision { snr_db, detected }
    }

    /// Every command filter's envelope over the search segment [`classify`](Self::classify) scores
    /// (for plots); `None` when that segment lies outside the recording.
    pub fn traces(
        &mut self,
        samples: &[f32],
        transmission_start_s: f64,
        sample_clock_ppm: f64,
    ) -> Option<[CommandTrace; 3]> {
        let range = self.search_segment(samples.len(), transmission_start_s, sample_clock_ppm)?;
        let first_sample = range.start;
        let segment = tamed(&samples[range], &mut self.scaled);
        let (filters, sorted) = (&mut self.filters, &mut self.sorted);
        Some(std::array::from_fn(|k| {
            let filter = &mut filters[k];
            filter.coarse(segment);
            let envelope = filter.envelope().to_vec();
            CommandTrace {
                command: COMMANDS[k],
                first_sample,
                step_samples: filter.decimation(),
                noise: noise_floor(&envelope, sorted),
                envelope,
            }
        }))
    }

    /// Sample range of the search segment, `None` when it lies (mostly) outside the recording.
    fn search_segment(
        &self,
        len: usize,
        transmission_start_s: f64,
        sample_clock_ppm: f64,
    ) -> Option<std::ops::Range<usize>> {
        let fs = self.fs * (1.0 + sample_clock_ppm * 1e-6);
        let first = ((transmission_start_s + self.at_s - SEARCH_BEFORE_S) * fs).floor();
        let last = first + (self.segment_s * fs).ceil();
        let (first, last) = (first.max(0.0), last.min(len as f64));
        (transmission_start_s.is_finite() && last - first >= 64.0).then_some(first as usize..last as usize)
    }
}

/// One command filter's envelope over the search segment.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandTrace {
    pub command: FinCommand,
    /// Recording sample of `envelope[0]`; each envelope step is `step_samples` recording samples.
    pub first_sample: usize,
    pub step_samples: usize,
    pub envelope: Vec<f32>,
    /// The envelope's noise floor (Rayleigh rms from its median) that [`CommandBank::classify`]
    /// scores against; `None` when the segment is silent.
    pub noise: Option<f64>,
}

/// The largest envelope sample of `segment` through `filter` over the envelope's noise floor (dB).
fn peak_snr_db(filter: &mut CoarseFilter, segment: &[f32], sorted: &mut Vec<f32>) -> f64 {
    filter.coarse(segment);
    let envelope = filter.envelope();
    let Some(noise) = noise_floor(envelope, sorted) else {
        return f64::NEG_INFINITY;
    };
    let peak = envelope.iter().copied().fold(0.0f32, f32::max);
    20.0 * (f64::from(peak) / noise).log10()
}

/// The lowest SNR of a filter with a noise floor: its peak is at least the envelope's median.
fn lowest_heard_snr_db() -> f64 {
    -20.0 * RAYLEIGH_RMS_PER_MEDIAN.log10()
}

/// An envelope's noise floor: the Rayleigh rms from its median; `None` when silent or empty.
fn noise_floor(envelope: &[f32], sorted: &mut Vec<f32>) -> Option<f64> {
    sorted.clear();
    sorted.extend_from_slice(envelope);
    let middle = sorted.len().checked_sub(1)? / 2;
    let median = *sorted.select_nth_unstable_by(middle, f32::total_cmp).1;
    let noise = f64::from(median) * RAYLEIGH_RMS_PER_MEDIAN;
    // NaN fails the comparison too.
    (noise > 0.0).then_some(noise)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::tank::{Emission, Scenario, TankSimulator};

    const RECEIVERS: [[f64; 3]; 3] = [[0.77, -0.77, 1.87], [-1.5, 0.4, 0.6], [2.0, 1.5, 2.3]];

    fn render(setup: &Setup, scenario: &Scenario) -> Vec<f32> {
        let mut out = Vec::new();
        TankSimulator::new(setup).render(scenario, &mut out).unwrap();
        out
    }

    fn with_command(setup: &Setup, receiver: [f64; 3], seed: u64, command: Option<FinCommand>) -> Scenario {
        let chirps = command_chirps(setup);
        Scenario {
            snr_db: 20.0,
            seed,
            clock_offset_s: 0.013,
            drift_ppm: 50.0,
            extra: command
                .map(|c| Emission {
                    chirp: Arc::clone(&chirps[COMMANDS.iter().position(|&k| k == c).unwrap()]),
                    speaker: setup.commands.speaker,
                    at_s: setup.commands.at_s,
                    amplitude: 1.0,
                })
                .into_iter()
                .collect(),
            ..Scenario::at(receiver)
        }
    }

    #[test]
    fn each_command_is_classified_at_20_db_with_multipath() {
        let setup = crate::config::Config::default().setup();
        let mut bank = CommandBank::new(&setup);
        let start = setup.capture.pre_roll_s + 0.013;
        for (k, receiver) in RECEIVERS.iter().enumerate() {
            for command in COMMANDS {
                let samples = render(&setup, &with_command(&setup, *receiver, k as u64, Some(command)));
                let decision = bank.classify(&samples, start, 50.0);
                let detected = decision
                    .detected
                    .unwrap_or_else(|| panic!("{command:?} at {receiver:?}: {decision:?}"));
                assert_eq!(detected.command, command, "{decision:?}");
                assert!(detected.snr_db > 30.0 && detected.margin_db > 20.0, "{decision:?}");
            }
        }
    }

    #[test]
    fn no_command_chirp_gives_no_command() {
        let setup = crate::config::Config::default().setup();
        let mut bank = CommandBank::new(&setup);
        for (k, receiver) in RECEIVERS.iter().enumerate() {
            let samples = render(&setup, &with_command(&setup, *receiver, 10 + k as u64, None));
            let decision = bank.classify(&samples, setup.capture.pre_roll_s + 0.013, 50.0);
            assert_eq!(decision.detected, None, "{decision:?}");
            assert!(
                decision.snr_db.iter().all(|&s| s < setup.commands.threshold_db),
                "{decision:?}"
            );
        }
    }

    #[test]
    fn noise_only_and_silence_give_no_command() {
        let setup = crate::config::Config::default().setup();
        let mut bank = CommandBank::new(&setup);
        let scenario = Scenario {
            silent_speakers: vec![0, 1, 2, 3],
            snr_db: 20.0,
            seed: 7,
            ..Scenario::at(RECEIVERS[0])
        };
        let noise = render(&setup, &scenario);
        assert!(noise.iter().any(|&v| v != 0.0));
        assert_eq!(bank.classify(&noise, setup.capture.pre_roll_s, 0.0).detected, None);
        let silence = vec![0.0f32; setup.window_samples()];
        let decision = bank.classify(&silence, setup.capture.pre_roll_s, 0.0);
        assert_eq!(decision.detected, None);
        assert_eq!(decision.snr_db, [f64::NEG_INFINITY; 3]);
    }

    #[test]
    fn traces_are_the_envelopes_classify_scores() {
        let setup = crate::config::Config::default().setup();
        let mut bank = CommandBank::new(&setup);
        let start = setup.capture.pre_roll_s + 0.013;
        let samples = render(&setup, &with_command(&setup, RECEIVERS[1], 5, Some(FinCommand::Right)));
        let decision = bank.classify(&samples, start, 50.0);
        let traces = bank.traces(&samples, start, 50.0).unwrap();
        for (trace, snr_db) in traces.iter().zip(decision.snr_db) {
            let peak = trace.envelope.iter().copied().fold(0.0f32, f32::max);
            let trace_snr_db = 20.0 * (f64::from(peak) / trace.noise.unwrap()).log10();
            assert!(
                (trace_snr_db - snr_db).abs() < 1e-9,
                "{:?}: {trace_snr_db} vs {snr_db}",
                trace.command
            );
        }
        let due = ((start + setup.commands.at_s - SEARCH_BEFORE_S) * setup.fs() * (1.0 + 50e-6)).floor();
        assert_eq!(traces[2].first_sample, due as usize);
        assert!(bank.traces(&samples, 10.0, 0.0).is_none());
    }

    #[test]
    fn a_segment_outside_the_recording_gives_no_command() {
        let setup = crate::config::Config::default().setup();
        let mut bank = CommandBank::new(&setup);
        let samples = render(&setup, &with_command(&setup, RECEIVERS[0], 3, Some(FinCommand::Left)));
        for start in [10.0, -5.0, f64::NAN] {
            assert_eq!(bank.classify(&samples, start, 0.0).detected, None, "{start}");
        }
    }
}
