//! The demodulator: one recording and where the burst's direct path is due → the word, each
//! symbol's margin, and whether a burst was heard.
//!
//! Input: the mono recording, the time (s after its first sample, on its nominal time axis) at
//! which symbol 0's direct path arrives and the recording's sample-clock error; or a located
//! [`Outcome`] ([`BurstReceiver::hear`]: the fix's clock bias, its distance to the command
//! speaker and its sample-clock estimate give that time). Output: a [`Demodulated`] (every
//! symbol's candidate and margin, the word, the median margin as the burst's SNR), and from
//! `hear` a [`BurstHearing`]: heard when the median margin reaches
//! `commands.burst.threshold_db`, with the frame its word carries if the CRC holds.
//!
//! A word whose CRC fails, and whose symbols all stand at least `threshold_db` out except its
//! [`DOUBTED_SYMBOLS`] least certain ones (the lowest margins), is tried once more with each of
//! those given its runner-up candidate, one at a time (Chase decoding with one flip): a burst
//! heard clearly but for a faded symbol. CRC-16/CCITT's codewords differ in at least 4 of the
//! 16 symbols, so one flip never turns a burst with at most two wrong symbols into another
//! valid frame; for a window that passes the same test without a burst it multiplies the
//! false-accept bound by 1 + [`DOUBTED_SYMBOLS`] (docs/COMMANDS.md).
//!
//! Each candidate is scored by the largest power of its matched filter (at complex baseband)
//! from [`EARLY_S`] before to [`LATE_S`] after its direct path is due: reflections within that
//! count for it; those of earlier symbols lie in other sub-bands or, for the same group, 50 ms
//! back. A symbol's margin is its best candidate's score over the mean of the other three's.

use super::baseband::{complex_dot, Baseband};
use super::frame::{Address, Frame, FrameError};
use super::modulation::{baseband_template, sub_band, word};
use super::{BurstLayout, BURST_S, CANDIDATES, CHIRP_S, SLOT_S, SUB_BANDS, SYMBOLS};
use crate::core::geometry::distance;
use crate::core::pipeline::Outcome;
use crate::core::setup::Setup;
use crate::core::signal::matched_filter::tamed;

/// Lags scored before a symbol's direct path is due (s): the timing's error, with room.
pub const EARLY_S: f64 = 0.001;
/// ... and after it (s): the early reflections that count for the symbol.
pub const LATE_S: f64 = 0.005;
/// Lags are scored every this many baseband samples (0.5 ms: the filter's peak is ~2.3 ms wide).
const LAG_STEP: usize = 3;
/// How many of the least certain symbols a failed CRC may blame, one at a time.
pub const DOUBTED_SYMBOLS: usize = 3;
/// A margin with silent runners-up (dB).
const MAX_MARGIN_DB: f64 = 99.0;

/// What the demodulator made of one burst's place in a recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Demodulated {
    /// Each symbol's chosen candidate (0-3).
    pub candidates: [u8; SYMBOLS],
    /// Each symbol's second-best candidate.
    pub runners_up: [u8; SYMBOLS],
    /// Each symbol's margin (dB).
    pub margins_db: [f64; SYMBOLS],
    /// The word the candidates carry.
    pub word: u32,
    /// The median symbol margin (dB): the burst's SNR as heard.
    pub snr_db: f64,
}

impl Demodulated {
    /// The word, or when its CRC fails and every other symbol stands `threshold_db` out, the
    /// first of the [`DOUBTED_SYMBOLS`] least certain symbols whose runner-up makes a valid
    /// frame: that word and the symbol's index.
    pub fn corrected(&self, threshold_db: f64) -> (u32, Option<usize>) {
        let mut by_margin: [usize; SYMBOLS] = std::array::from_fn(|n| n);
        by_margin.sort_by(|&a, &b| self.margins_db[a].total_cmp(&self.margins_db[b]));
        let (doubted, clear) = by_margin.split_at(DOUBTED_SYMBOLS);
        if Frame::decode(self.word).is_ok() || self.margins_db[clear[0]] < threshold_db {
            return (self.word, None);
        }
        doubted
            .iter()
            .find_map(|&n| {
                let mut candidates = self.candidates;
                candidates[n] = self.runners_up[n];
                let flipped = word(&candidates);
                Frame::decode(flipped).is_ok().then_some((flipped, Some(n)))
            })
            .unwrap_or((self.word, None))
    }
}

/// A burst that stood out of the noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeardBurst {
    pub word: u32,
    /// Whom the word names (whether or not the CRC holds).
    pub address: Address,
    /// The frame, when the CRC holds and the command is defined.
    pub frame: Result<Frame, FrameError>,
    pub snr_db: f64,
    /// The symbol whose runner-up candidate made the CRC hold, when the word as demodulated
    /// failed it.
    pub corrected_symbol: Option<usize>,
}

impl HeardBurst {
    /// The frame this robot must obey: CRC good and addressed to it or every robot.
    pub fn for_robot(&self, robot_id: u8) -> Option<Frame> {
        self.frame.ok().filter(|f| f.address.includes(robot_id))
    }
}

/// What became of a recording's burst.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BurstHearing {
    /// Searched for from the fix: heard or not (`None`: no burst, or it lay outside the recording).
    Searched(Option<HeardBurst>),
    /// Not searched for: without a fix nothing says where the burst is due.
    NoFix,
}

impl BurstHearing {
    pub fn heard(&self) -> Option<HeardBurst> {
        match self {
            BurstHearing::Searched(heard) => *heard,
            BurstHearing::NoFix => None,
        }
    }
}

/// The burst demodulator; plan one and reuse it for every recording.
pub struct BurstReceiver {
    layout: BurstLayout,
    baseband: Baseband,
    /// Per sub-band: its chirp at baseband, conjugated (re, im).
    templates: Vec<(Vec<f32>, Vec<f32>)>,
    speaker_m: [f64; 3],
    threshold_db: f64,
    scaled: Vec<f32>,
}

impl BurstReceiver {
    pub fn new(setup: &Setup) -> BurstReceiver {
        let layout = BurstLayout::new(setup);
        let probe = Baseband::new(&layout, 0);
        let fs_baseband = layout.fs / probe.decimation() as f64;
        // Slack for the sample clock running fast and the lag window.
        let max_outputs = ((BURST_S + EARLY_S + LATE_S) * fs_baseband * 1.01).ceil() as usize + 4;
        let max_input = max_outputs * probe.decimation() + probe.taps();
        BurstReceiver {
            baseband: Baseband::new(&layout, max_outputs),
            templates: (0..SUB_BANDS)
                .map(|b| baseband_template(&layout, b, fs_baseband))
                .collect(),
            layout,
            speaker_m: setup
                .speakers
                .get(setup.commands.speaker)
                .map_or([0.0; 3], |s| s.position_m),
            threshold_db: setup.commands.burst.threshold_db,
            scaled: Vec::with_capacity(max_input),
        }
    }

    /// The burst of `samples`, located as `outcome`: searched for from its fix only.
    /// `sample_clock_ppm` stands in when the fix has no estimate of its own.
    pub fn hear(&mut self, samples: &[f32], outcome: &Outcome, sample_clock_ppm: f64) -> BurstHearing {
        let Some(fix) = outcome.verdict.fix() else {
            return BurstHearing::NoFix;
        };
        let ppm = fix.sample_clock.map_or(sample_clock_ppm, |c| c.ppm);
        // At the speed the fix was located at (the water's this cycle).
        let c = outcome.sound_speed.m_s;
        let flight_s = distance(fix.position_m, self.speaker_m) / c;
        let start_s = fix.clock_bias_m / c;
        BurstHearing::Searched(self.heard(samples, start_s, flight_s, ppm))
    }

    /// The burst of a recording whose transmission starts `transmission_start_s` after its
    /// first sample, `flight_s` from the command speaker: heard, or `None`.
    pub fn heard(
        &mut self,
        samples: &[f32],
        transmission_start_s: f64,
        flight_s: f64,
        sample_clock_ppm: f64,
    ) -> Option<HeardBurst> {
        let d = self.demodulate(samples, transmission_start_s, flight_s, sample_clock_ppm)?;
        (d.snr_db >= self.threshold_db).then(|| {
            let (word, corrected_symbol) = d.corrected(self.threshold_db);
            HeardBurst {
                word,
                address: Frame::address_of(word),
                frame: Frame::decode(word),
                snr_db: d.snr_db,
                corrected_symbol,
            }
        })
    }

    /// Scores every symbol; `None` when the burst's place lies outside the recording or the
    /// timing is not finite.
    pub fn demodulate(
        &mut self,
        samples: &[f32],
        transmission_start_s: f64,
        flight_s: f64,
        sample_clock_ppm: f64,
    ) -> Option<Demodulated> {
        let fs = self.layout.fs;
        let rate = fs * (1.0 + sample_clock_ppm * 1e-6);
        // Recording sample at which symbol n's direct path is due.
        let due = |n: usize| transmission_start_s * fs + (self.layout.at_s + flight_s + n as f64 * SLOT_S) * rate;
        let (decimation, taps) = (self.baseband.decimation() as f64, self.baseband.taps() as f64);
        let fs_baseband = fs / decimation;
        let first = (due(0) - EARLY_S * fs - taps).floor();
        let last = due(SYMBOLS - 1) + (CHIRP_S + LATE_S) * rate + taps;
        if !(first.is_finite() && last.is_finite() && first >= 0.0 && last <= samples.len() as f64) {
            return None;
        }
        let first = first as usize;
        let outputs = ((last - first as f64) / decimation).ceil() as usize;
        if outputs > self.baseband.re.capacity() {
            return None;
        }
        let segment = tamed(&samples[first..last.ceil() as usize], &mut self.scaled);
        self.baseband.convert(segment, 0, outputs);
        let (re, im) = (&self.baseband.re, &self.baseband.im);
        let (early, late) = (
            (EARLY_S * fs_baseband).ceil() as usize,
            (LATE_S * fs_baseband).ceil() as usize,
        );
        let mut candidates = [0u8; SYMBOLS];
        let mut runners_up = [0u8; SYMBOLS];
        let mut margins_db = [0.0f64; SYMBOLS];
        for n in 0..SYMBOLS {
            // Baseband index of the template's start when the direct path is due.
            let at = ((due(n) - first as f64 - (taps - 1.0) / 2.0) / decimation).round() as usize;
            let lags = (at.saturating_sub(early)..=at + late).step_by(LAG_STEP);
            let mut scores = [0.0f64; CANDIDATES];
            for (k, score) in scores.iter_mut().enumerate() {
                let (hr, hi) = &self.templates[sub_band(n, k)];
                for lag in lags.clone() {
                    let Some((xr, xi)) = re.get(lag..lag + hr.len()).zip(im.get(lag..lag + hr.len())) else {
                        break;
                    };
                    let (c_re, c_im) = complex_dot(xr, xi, hr, hi);
                    let power = f64::from(c_re).powi(2) + f64::from(c_im).powi(2);
                    if power.is_finite() && power > *score {
                        *score = power;
                    }
                }
            }
            let best = (0..CANDIDATES).fold(0, |b, k| if scores[k] > scores[b] { k } else { b });
            let second = (0..CANDIDATES)
                .filter(|&k| k != best)
                .fold(usize::from(best == 0), |b, k| if scores[k] > scores[b] { k } else { b });
            let others = (scores.iter().sum::<f64>() - scores[best]) / (CANDIDATES - 1) as f64;
            candidates[n] = best as u8;
            runners_up[n] = second as u8;
            margins_db[n] = if scores[best] <= 0.0 {
                0.0
            } else if others <= 0.0 {
                MAX_MARGIN_DB
            } else {
                (10.0 * (scores[best] / others).log10()).min(MAX_MARGIN_DB)
            };
        }
        let mut sorted = margins_db;
        sorted.sort_by(f64::total_cmp);
        Some(Demodulated {
            candidates,
            runners_up,
            margins_db,
            word: word(&candidates),
            snr_db: 0.5 * (sorted[SYMBOLS / 2 - 1] + sorted[SYMBOLS / 2]),
        })
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::core::burst::frame::BurstCommand;
    use crate::core::burst::modulation::{self, waveform};
    use crate::core::signal::chirp::Chirp;
    use crate::sim::tank::{Emission, Scenario, TankSimulator};

    const RECEIVERS: [[f64; 3]; 3] = [[0.77, -0.77, 1.87], [-1.5, 0.4, 0.6], [2.0, 1.5, 2.3]];

    fn frame(id: u8) -> Frame {
        Frame {
            address: Address::Robot(id),
            command: BurstCommand::Right,
            parameter: 4,
            period: 5,
        }
    }

    fn render(setup: &Setup, receiver: [f64; 3], seed: u64, snr_db: f64, word: Option<u32>) -> Vec<f32> {
        let layout = BurstLayout::new(setup);
        render_played(setup, receiver, seed, snr_db, word.map(|w| waveform(&layout, w)))
    }

    /// The tank's recording with `played` (a burst's samples) from the command speaker.
    fn render_played(setup: &Setup, receiver: [f64; 3], seed: u64, snr_db: f64, played: Option<Vec<f32>>) -> Vec<f32> {
        let layout = BurstLayout::new(setup);
        let extra = played.map(|samples| Emission {
            chirp: Arc::new(Chirp::from_samples(&samples, layout.fs, layout.start_hz, layout.end_hz).unwrap()),
            speaker: setup.commands.speaker,
            at_s: layout.at_s,
            amplitude: 1.0,
        });
        let scenario = Scenario {
            snr_db,
            seed,
            clock_offset_s: 0.013,
            drift_ppm: 50.0,
            extra: extra.into_iter().collect(),
            ..Scenario::at(receiver)
        };
        let mut out = Vec::new();
        TankSimulator::new(setup).render(&scenario, &mut out).unwrap();
        out
    }

    fn flight_s(setup: &Setup, receiver: [f64; 3]) -> f64 {
        distance(receiver, setup.speakers[setup.commands.speaker].position_m) / setup.sound_speed_m_s
    }

    #[test]
    fn bursts_are_decoded_with_multipath_at_3_db() {
        let setup = crate::config::Config::default().setup();
        let mut receiver = BurstReceiver::new(&setup);
        let start = setup.capture.pre_roll_s + 0.013;
        for (k, at) in RECEIVERS.iter().enumerate() {
            let sent = frame(k as u8 + 1);
            let samples = render(&setup, *at, 100 + k as u64, 3.0, Some(sent.encode()));
            let heard = receiver.heard(&samples, start, flight_s(&setup, *at), 50.0).unwrap();
            assert_eq!(heard.frame, Ok(sent), "{at:?}: {heard:?}");
            assert!(heard.snr_db > 15.0, "{heard:?}");
            assert_eq!(heard.for_robot(k as u8 + 1), Some(sent));
            assert_eq!(heard.for_robot(k as u8 + 2), None);
        }
    }

    #[test]
    fn one_doubtful_symbol_is_corrected_by_its_runner_up() {
        let setup = crate::config::Config::default().setup();
        let layout = BurstLayout::new(&setup);
        let mut receiver = BurstReceiver::new(&setup);
        let start = setup.capture.pre_roll_s + 0.013;
        let at = RECEIVERS[1];
        let sent = frame(7);
        let mut wrong = modulation::candidates(sent.encode());
        wrong[5] ^= 1;
        let wrong_word = word(&wrong);
        assert!(
            Frame::decode(wrong_word).is_err(),
            "one symbol never makes another frame"
        );
        // Symbol 5 plays the wrong candidate louder than the right one.
        let (mut played, blur) = (waveform(&layout, sent.encode()), waveform(&layout, wrong_word));
        let slot = (SLOT_S * layout.fs).round() as usize;
        for i in 5 * slot..6 * slot {
            played[i] = 0.3 * played[i] + blur[i];
        }
        let samples = render_played(&setup, at, 11, 20.0, Some(played));
        let d = receiver
            .demodulate(&samples, start, flight_s(&setup, at), 50.0)
            .unwrap();
        assert_eq!(
            (d.word, d.runners_up[5]),
            (wrong_word, sent_candidate(sent, 5)),
            "{d:?}"
        );
        assert_eq!(d.corrected(setup.commands.burst.threshold_db), (sent.encode(), Some(5)));
        // Not when another symbol is as doubtful: too little stands out to repair.
        let mut faded = d;
        faded.margins_db[(5 + 4) % SYMBOLS] = 1.0;
        faded.margins_db[(5 + 8) % SYMBOLS] = 1.0;
        faded.margins_db[(5 + 12) % SYMBOLS] = 1.0;
        assert_eq!(faded.corrected(setup.commands.burst.threshold_db), (wrong_word, None));
        let heard = receiver.heard(&samples, start, flight_s(&setup, at), 50.0).unwrap();
        assert_eq!((heard.frame, heard.corrected_symbol), (Ok(sent), Some(5)));
    }

    fn sent_candidate(sent: Frame, n: usize) -> u8 {
        modulation::candidates(sent.encode())[n]
    }

    #[test]
    fn a_correction_never_makes_another_frame_of_two_wrong_symbols() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20);
        let (mut corrected, mut trials) = (0, 0);
        while trials < 20_000 {
            let sent = Frame {
                address: Address::Robot(rng.gen_range(0..63)),
                command: BurstCommand::ALL[rng.gen_range(0..BurstCommand::ALL.len())],
                parameter: rng.gen_range(0..16),
                period: rng.gen_range(0..8),
            };
            let truth = modulation::candidates(sent.encode());
            let mut candidates = truth;
            let errors = rng.gen_range(1..=2);
            for _ in 0..errors {
                let n = rng.gen_range(0..SYMBOLS);
                candidates[n] = (candidates[n] + rng.gen_range(1..CANDIDATES as u8)) % CANDIDATES as u8;
            }
            let d = Demodulated {
                candidates,
                // The right candidate as runner-up wherever a symbol is wrong: the case a
                // flip can repair, and the one where a second error must stop it.
                runners_up: std::array::from_fn(|n| {
                    if candidates[n] == truth[n] {
                        rng.gen_range(0..CANDIDATES as u8)
                    } else {
                        truth[n]
                    }
                }),
                margins_db: std::array::from_fn(|_| rng.gen_range(0.0..30.0)),
                word: word(&candidates),
                snr_db: 20.0,
            };
            let (w, symbol) = d.corrected(0.0);
            if let Ok(f) = Frame::decode(w) {
                assert_eq!(f, sent, "{d:?}");
                corrected += usize::from(symbol.is_some());
            }
            trials += 1;
        }
        assert!(corrected > 1000, "{corrected} corrections");
    }

    #[test]
    fn no_burst_is_heard_in_noise_or_silence() {
        let setup = crate::config::Config::default().setup();
        let mut receiver = BurstReceiver::new(&setup);
        let start = setup.capture.pre_roll_s + 0.013;
        for (k, at) in RECEIVERS.iter().enumerate() {
            let samples = render(&setup, *at, 200 + k as u64, 3.0, None);
            let d = receiver
                .demodulate(&samples, start, flight_s(&setup, *at), 50.0)
                .unwrap();
            assert!(d.snr_db < setup.commands.burst.threshold_db, "{d:?}");
        }
        let silence = vec![0.0f32; setup.window_samples()];
        assert_eq!(receiver.heard(&silence, start, 0.001, 0.0), None);
        let d = receiver.demodulate(&silence, start, 0.001, 0.0).unwrap();
        assert_eq!(d.margins_db, [0.0; SYMBOLS]);
        for start in [10.0, -2.0, f64::NAN] {
            assert_eq!(receiver.demodulate(&silence, start, 0.001, 0.0), None, "{start}");
        }
    }

    #[test]
    fn a_loud_or_broken_segment_is_handled() {
        let setup = crate::config::Config::default().setup();
        let mut receiver = BurstReceiver::new(&setup);
        let start = setup.capture.pre_roll_s + 0.013;
        let at = RECEIVERS[0];
        let samples = render(&setup, at, 5, 20.0, Some(frame(9).encode()));
        let loud: Vec<f32> = samples.iter().map(|v| v * 1e30).collect();
        let heard = receiver.heard(&loud, start, flight_s(&setup, at), 50.0).unwrap();
        assert_eq!(heard.frame, Ok(frame(9)));
        let nan: Vec<f32> = samples.iter().map(|_| f32::NAN).collect();
        assert_eq!(receiver.heard(&nan, start, flight_s(&setup, at), 50.0), None);
    }
}
