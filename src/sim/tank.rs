//! Tank simulator: one capture window as the receiver's microphone would record it.
//!
//! Input: a [`Config`] (tank, speakers, chirp, sequence timing, capture window), once, and per
//! window a [`Scenario`] (receiver position, SNR, clock offset and drift, multipath on/off, noise
//! seed, silenced speakers, extra emissions such as command chirps). Output: `window_samples()`
//! mono samples in [-0.5, 0.5] and the [`Truth`] (where the transmission and each direct arrival
//! sit in the recording). Pure: no files, no clock; the same scenario always gives the same
//! samples.
//!
//! # Timing model
//! The recording's first sample is at true time 0. The transmission starts at true time
//! `T_tx = capture.pre_roll_s + clock_offset_s` (a receiver clock that is ahead by T starts
//! recording T early, so the transmission appears T later). Speaker i (play order) emits its
//! chirp at `T_tx + sequence.first_chirp_s + i * sequence.stagger_s`; an extra [`Emission`]
//! plays at `T_tx + at_s`. Each propagation path has delay `L / sound_speed_m_s` and a gain.
//! The receiver's sample clock runs fast by `drift_ppm`: sample n is taken at true time
//! `t_n = n / (fs * (1 + drift_ppm * 1e-6))`, and holds
//! `sum over paths of gain * chirp(t_n - emit - L/c)` plus noise, where `chirp(t)` is
//! [`Chirp::value_at`], the band-limited waveform the speaker's DAC emits.
//!
//! # Paths
//! The image-source model of [`crate::core::propagation`] (direct, surface, floor, second-order,
//! wall and wall-surface paths with their nominal reflection coefficients).
//!
//! # Noise and level
//! White Gaussian noise from `ChaCha8Rng::seed_from_u64(seed)`. The SNR is defined as
//! `snr_db = 10 log10(mean over heard speakers of (1/R_i)^2 * mean square of the chirp
//! samples / noise variance)`: the direct path's received chirp power against the noise (when
//! every speaker is silent, the mean runs over all of them). `snr_db = +inf` renders without
//! noise. Finally the whole window is scaled so its largest |sample| is [`PEAK_LEVEL`] of full
//! scale, so writing it as s16 never clips; [`Truth::scale`] reports the factor.
//!
//! # Speed
//! Only samples within the chirp's support (plus the interpolation kernel's half-width) are
//! touched for each path. `Chirp::value_at` evaluates its Kaiser-sinc kernel afresh at every
//! tap; the simulator instead tabulates that same kernel once (as the response of a one-sample
//! chirp, so it is exactly the DAC model of [`crate::core::signal::chirp`]) at [`KERNEL_PHASES`]
//! fractional offsets and interpolates linearly between them (error below 1e-5 of the peak;
//! a test checks the rendering against `value_at` directly).

use std::sync::{Arc, OnceLock};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::core::geometry::{distance, Tank};
use crate::core::propagation::{self, Path, PathKind};
use crate::core::setup::Setup;
use crate::core::signal::chirp::Chirp;
use crate::sim::rig::{Echo, FilterChain, Reverb, RigEffects};

/// The largest |sample| of a rendered window, as a fraction of full scale.
pub const PEAK_LEVEL: f64 = 0.5;
/// Fractional-delay phases per sample in the tabulated interpolation kernel.
pub const KERNEL_PHASES: usize = 512;
/// A receiver closer than this (m) to a speaker is refused: the 1/R gain would blow up.
const MIN_RANGE_M: f64 = 0.01;
/// Largest receiver clock drift accepted (ppm); real crystals are within a few hundred.
const MAX_DRIFT_PPM: f64 = 10_000.0;
/// Farthest kernel offset (samples) probed when measuring the interpolation kernel's support.
const MAX_KERNEL_HALF_WIDTH: usize = 256;
/// Zeros appended to a chirp before it goes through a speaker's response, for its ringing.
const SPEAKER_RING_SAMPLES: usize = 1024;
/// A reverberation tail is drawn until its envelope is this far down (amplitude, 80 dB).
const TAIL_FLOOR: f64 = 1e-4;
/// Mixed into the scenario seed for the pink noise and the reverberation tails, so the white
/// noise stays what it was without them.
const PINK_STREAM: u64 = 0x5049_4E4B_0000_0001;
const TAIL_STREAM: u64 = 0x5441_494C_0000_0001;

/// One window's conditions.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub receiver_m: [f64; 3],
    /// Signal-to-noise ratio as defined in the module doc; `f64::INFINITY` for no noise.
    pub snr_db: f64,
    /// How far the receiver's clock is ahead of true time (s).
    pub clock_offset_s: f64,
    /// How fast the receiver's sample clock runs (parts per million).
    pub drift_ppm: f64,
    pub multipath: bool,
    pub seed: u64,
    /// Speakers (play-order indices) whose localization chirp is missing (their extra
    /// emissions still play).
    pub silent_speakers: Vec<usize>,
    /// Emissions after (or besides) the localization sequence, e.g. command chirps.
    pub extra: Vec<Emission>,
    /// Speakers (play order) whose direct path is shadowed, each with the factor (0-1) on its
    /// amplitude: the fish's own body or a fitting in the way. Their reflections, which come
    /// from elsewhere, and the noise (set by the unshadowed levels) stay as they were.
    pub shadowed: Vec<(usize, f64)>,
}

impl Scenario {
    /// A receiver at `receiver_m`: 40 dB SNR, no clock offset or drift, multipath on, seed 0,
    /// every speaker heard, no extra emissions.
    pub fn at(receiver_m: [f64; 3]) -> Self {
        Scenario {
            receiver_m,
            snr_db: 40.0,
            clock_offset_s: 0.0,
            drift_ppm: 0.0,
            multipath: true,
            seed: 0,
            silent_speakers: Vec::new(),
            extra: Vec::new(),
            shadowed: Vec::new(),
        }
    }
}

/// A chirp played by one speaker at `at_s` seconds after the transmission starts, scaled by
/// `amplitude` relative to the localization chirps.
#[derive(Debug, Clone)]
pub struct Emission {
    pub chirp: Arc<Chirp>,
    pub speaker: usize,
    pub at_s: f64,
    pub amplitude: f64,
}

/// Where things landed in a rendered window.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    /// The transmission's start in receiver samples divided by fs (includes the drift).
    pub transmission_start_s: f64,
    /// Per speaker (play order), the fractional sample index where its direct-path chirp
    /// starts; for a silenced speaker, where it would have started.
    pub direct_arrival_samples: Vec<f64>,
    /// Factor applied to the physical pressure (gain 1/m times chirp) to reach [`PEAK_LEVEL`].
    pub scale: f64,
    /// Standard deviation of the noise in the output samples.
    pub noise_rms: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("receiver at ({x:.3}, {y:.3}, {z:.3}) m is outside the tank", x = .0[0], y = .0[1], z = .0[2])]
    ReceiverOutsideTank([f64; 3]),
    #[error("receiver is {range_m:.4} m from speaker {speaker}: closer than {MIN_RANGE_M} m")]
    ReceiverAtSpeaker { speaker: usize, range_m: f64 },
    #[error("scenario `{field}` is {value}: must be finite")]
    NonFinite { field: String, value: f64 },
    #[error("scenario `shadowed`: speaker {speaker}'s factor {factor} is not within 0-1")]
    BadShadow { speaker: usize, factor: f64 },
    #[error("scenario `snr_db` is {0}: must be finite or +inf (no noise)")]
    BadSnr(f64),
    #[error("scenario `drift_ppm` is {0}: must be within ±{MAX_DRIFT_PPM} ppm")]
    DriftOutOfRange(f64),
    #[error("scenario `{field}` names speaker {index}, but only {count} are configured")]
    BadSpeaker { field: String, index: usize, count: usize },
}

/// The interpolation kernel of [`Chirp::value_at`], tabulated at `KERNEL_PHASES + 1`
/// fractional offsets: row p holds the weights of taps m = -(H-1)..=H for offset p/P.
#[derive(Debug, Clone)]
struct KernelTable {
    half_width: usize,
    weights: Vec<f64>,
}

impl KernelTable {
    fn new() -> Self {
        // The continuous response of a one-sample chirp is the interpolation kernel itself.
        let impulse = Chirp::from_samples(&[1.0], 1.0, 0.25, 0.5).expect("a unit impulse is not silent");
        let half_width = (1..MAX_KERNEL_HALF_WIDTH)
            .find(|&k| impulse.value_at(k as f64 + 0.5) == 0.0 && impulse.value_at(-(k as f64) - 0.5) == 0.0)
            .unwrap_or(MAX_KERNEL_HALF_WIDTH);
        let taps = 2 * half_width;
        let mut weights = Vec::with_capacity((KERNEL_PHASES + 1) * taps);
        for p in 0..=KERNEL_PHASES {
            let frac = p as f64 / KERNEL_PHASES as f64;
            for i in 0..taps {
                let m = i as f64 - (half_width as f64 - 1.0);
                weights.push(impulse.value_at(frac - m));
            }
        }
        KernelTable { half_width, weights }
    }

    /// The two tabulated rows bracketing fractional offset `frac` in [0, 1], and the linear
    /// interpolation weight between them.
    fn rows(&self, frac: f64) -> (&[f64], &[f64], f64) {
        let taps = 2 * self.half_width;
        let phase = frac * KERNEL_PHASES as f64;
        let p = (phase as usize).min(KERNEL_PHASES - 1);
        let below = &self.weights[p * taps..][..taps];
        let above = &self.weights[(p + 1) * taps..][..taps];
        (below, above, phase - p as f64)
    }

    /// Writes into `out` (one value per tap) the weights for fractional offset `frac`.
    fn blend(&self, frac: f64, out: &mut [f64]) {
        let (below, above, w) = self.rows(frac);
        let mut i = 0;
        while i < out.len() {
            out[i] = below[i] + w * (above[i] - below[i]);
            i += 1;
        }
    }

    /// The interpolated value from `samples`, whose first sample is tap `tap`, at fractional
    /// offset `frac`.
    fn interpolate(&self, samples: &[f32], tap: usize, frac: f64) -> f64 {
        let (below, above, w) = self.rows(frac);
        let (below, above) = (&below[tap..], &above[tap..]);
        let mut acc = 0.0;
        let mut i = 0;
        while i < samples.len() {
            acc += samples[i] as f64 * (below[i] + w * (above[i] - below[i]));
            i += 1;
        }
        acc
    }
}

/// The kernel table, built on first use: it depends only on [`Chirp::value_at`].
fn kernel_table() -> &'static KernelTable {
    static TABLE: OnceLock<KernelTable> = OnceLock::new();
    TABLE.get_or_init(KernelTable::new)
}

/// Adds `gain * chirp.value_at(n / rate - arrival_s)` to every sample n of `out` it reaches, through
/// the tabulated kernel (a recording at `rate` samples per second whose first sample is at time 0).
pub fn add_arrival(out: &mut [f32], chirp: &Chirp, arrival_s: f64, gain: f64, rate: f64) {
    let samples = chirp.samples();
    let len = samples.len() as i64;
    let kernel = kernel_table();
    let half = kernel.half_width as i64;
    // Position in chirp samples at receiver sample n: x = n * step - offset.
    let step = chirp.sample_rate() / rate;
    let offset = arrival_s * chirp.sample_rate();
    let first = ((offset - half as f64) / step).ceil().max(0.0);
    let last = ((offset + (len + half) as f64) / step)
        .floor()
        .min(out.len() as f64 - 1.0);
    if first > last {
        return;
    }
    let (first, last) = (first as usize, last as usize);
    let mut weights = [0.0; 2 * MAX_KERNEL_HALF_WIDTH];
    let weights = &mut weights[..2 * kernel.half_width];
    // Without drift every sample sits at the same fractional offset: blend its weights once.
    let constant_phase = step == 1.0;
    let x_first = first as f64 * step - offset;
    let base_first = x_first.floor();
    if constant_phase {
        kernel.blend(x_first - base_first, weights);
    }
    for (k, slot) in out[first..=last].iter_mut().enumerate() {
        let x = (first + k) as f64 * step - offset;
        let base = if constant_phase {
            base_first as i64 + k as i64
        } else {
            x.floor() as i64
        };
        let lo = (base - half + 1).max(0);
        let hi = (base + half).min(len - 1);
        if lo > hi {
            continue;
        }
        let tap = (lo - (base - half + 1)) as usize;
        let chirp_part = &samples[lo as usize..=hi as usize];
        let value = if constant_phase {
            dot(chirp_part, &weights[tap..])
        } else {
            kernel.interpolate(chirp_part, tap, x - base as f64)
        };
        *slot += (gain * value) as f32;
    }
}

/// Simulates recordings of one configured tank; built once, renders any number of windows.
#[derive(Debug, Clone)]
pub struct TankSimulator {
    chirp: Arc<Chirp>,
    speakers: Vec<[f64; 3]>,
    tank: Tank,
    sound_speed_m_s: f64,
    fs: f64,
    window_samples: usize,
    pre_roll_s: f64,
    first_chirp_s: f64,
    stagger_s: f64,
    rig: RigEffects,
    speaker_chains: Vec<Option<FilterChain>>,
    mic_chain: Option<FilterChain>,
    /// Per speaker: the localization chirp as its transducer emits it, and the factor that
    /// restores the level `Chirp::from_samples` normalised away.
    emitted: Vec<(Arc<Chirp>, f64)>,
    /// Per speaker: the received direct chirp's power after speaker and microphone, relative
    /// to the bare chirp's (exactly 1 without either).
    power_weights: Vec<f64>,
}

impl TankSimulator {
    /// The ideal rig: exactly the model the locator fits.
    pub fn new(setup: &Setup) -> Self {
        TankSimulator::with_rig(setup, RigEffects::default())
    }

    /// The configured tank as `rig` really is (see [`crate::sim::rig`]).
    pub fn with_rig(setup: &Setup, rig: RigEffects) -> Self {
        let fs = setup.fs();
        let chirp = Arc::new(Chirp::localization(setup));
        let speakers = setup.speaker_positions();
        let speaker_chains: Vec<Option<FilterChain>> = (0..speakers.len())
            .map(|i| rig.speaker(i).map(|r| r.chain(fs)))
            .collect();
        let mic_chain = rig.mic.map(|m| m.chain(fs));
        let bare_energy: f64 = chirp.samples().iter().map(|&v| f64::from(v).powi(2)).sum();
        let mut emitted = Vec::with_capacity(speakers.len());
        let mut power_weights = Vec::with_capacity(speakers.len());
        for chain in &speaker_chains {
            let (emission, gain) = match chain {
                Some(c) => through(c, &chirp),
                None => (Arc::clone(&chirp), 1.0),
            };
            let weight = if chain.is_none() && mic_chain.is_none() {
                1.0
            } else {
                let mut received: Vec<f64> = emission.samples().iter().map(|&v| f64::from(v) * gain).collect();
                if let Some(m) = &mic_chain {
                    received.resize(received.len() + SPEAKER_RING_SAMPLES, 0.0);
                    m.apply(&mut received);
                }
                received.iter().map(|v| v * v).sum::<f64>() / bare_energy
            };
            emitted.push((emission, gain));
            power_weights.push(weight);
        }
        TankSimulator {
            chirp,
            speakers,
            tank: rig.tank.apply(&setup.tank),
            sound_speed_m_s: setup.sound_speed_m_s,
            fs,
            window_samples: setup.window_samples(),
            pre_roll_s: setup.capture.pre_roll_s,
            first_chirp_s: setup.sequence.first_chirp_s,
            stagger_s: setup.sequence.stagger_s,
            rig,
            speaker_chains,
            mic_chain,
            emitted,
            power_weights,
        }
    }

    /// What this simulator's rig adds to the ideal tank.
    pub fn rig(&self) -> &RigEffects {
        &self.rig
    }

    /// The localization chirp every speaker plays.
    pub fn chirp(&self) -> &Arc<Chirp> {
        &self.chirp
    }

    /// Speaker positions in play order.
    pub fn speakers(&self) -> &[[f64; 3]] {
        &self.speakers
    }

    /// Samples in one rendered window.
    pub fn window_samples(&self) -> usize {
        self.window_samples
    }

    /// Every propagation path from `source_m` to `receiver_m` (just the direct one without
    /// multipath), direct first. Both points are taken to be inside the tank.
    pub fn paths(&self, source_m: [f64; 3], receiver_m: [f64; 3], multipath: bool) -> Vec<Path> {
        let mut out = Vec::new();
        propagation::paths(&self.tank, source_m, receiver_m, multipath, &mut out);
        out
    }

    /// Renders one window into `out` (cleared first, its capacity reused).
    pub fn render(&self, scenario: &Scenario, out: &mut Vec<f32>) -> Result<Truth, SimError> {
        self.validate(scenario)?;
        let rate = self.fs * (1.0 + (scenario.drift_ppm + self.rig.clock_ppm) * 1e-6);
        let transmission_s = self.pre_roll_s + scenario.clock_offset_s;
        let mut paths: Vec<Vec<Path>> = self
            .speakers
            .iter()
            .map(|&s| {
                let mut p = self.paths(s, scenario.receiver_m, scenario.multipath);
                self.add_echoes(s, scenario.receiver_m, &mut p);
                p
            })
            .collect();
        let noise_sigma = self.noise_sigma(scenario, &paths);
        for &(speaker, factor) in &scenario.shadowed {
            paths[speaker][0].gain *= factor;
        }

        out.clear();
        out.resize(self.window_samples, 0.0);
        let mut direct_arrival_samples = Vec::with_capacity(self.speakers.len());
        for (i, speaker_paths) in paths.iter().enumerate() {
            let emit_s = transmission_s + self.first_chirp_s + i as f64 * self.stagger_s;
            direct_arrival_samples.push((emit_s + speaker_paths[0].length_m / self.sound_speed_m_s) * rate);
            if !scenario.silent_speakers.contains(&i) {
                let (emission, gain) = &self.emitted[i];
                self.add_paths(out, emission, emit_s, *gain, speaker_paths, rate);
                self.add_tail(
                    out,
                    emission,
                    emit_s,
                    *gain,
                    &speaker_paths[0],
                    rate,
                    scenario.seed,
                    i as u64,
                );
            }
        }
        for (k, e) in scenario.extra.iter().enumerate() {
            let (emission, gain) = match &self.speaker_chains[e.speaker] {
                Some(chain) => through(chain, &e.chirp),
                None => (Arc::clone(&e.chirp), 1.0),
            };
            let emit_s = transmission_s + e.at_s;
            let amplitude = e.amplitude * gain;
            self.add_paths(out, &emission, emit_s, amplitude, &paths[e.speaker], rate);
            let stream = ((k as u64 + 1) << 32) | e.speaker as u64;
            self.add_tail(
                out,
                &emission,
                emit_s,
                amplitude,
                &paths[e.speaker][0],
                rate,
                scenario.seed,
                stream,
            );
        }
        if let Some(mic) = &self.mic_chain {
            let mut filtered: Vec<f64> = out.iter().map(|&v| f64::from(v)).collect();
            mic.apply(&mut filtered);
            for (o, v) in out.iter_mut().zip(filtered) {
                *o = v as f32;
            }
        }

        if noise_sigma > 0.0 {
            let pink = self.rig.pink_share;
            if pink > 0.0 {
                add_noise(out, noise_sigma * (1.0 - pink).sqrt(), scenario.seed);
                add_pink_noise(out, noise_sigma * pink.sqrt(), scenario.seed ^ PINK_STREAM);
            } else {
                add_noise(out, noise_sigma, scenario.seed);
            }
        }
        let scale = normalise(out);
        Ok(Truth {
            transmission_start_s: transmission_s * rate / self.fs,
            direct_arrival_samples,
            scale,
            noise_rms: noise_sigma * scale,
        })
    }

    /// Appends the rig's unmodelled echoes of a speaker to its paths (whatever `multipath`
    /// says: they are the rig's, not the image model's). Their kind is not read by the renderer.
    fn add_echoes(&self, source_m: [f64; 3], receiver_m: [f64; 3], paths: &mut Vec<Path>) {
        let direct = paths[0];
        for echo in &self.rig.echoes {
            let (length_m, gain) = match *echo {
                Echo::Point { position_m, level_db } => {
                    let length_m = distance(source_m, position_m) + distance(position_m, receiver_m);
                    (length_m, 10f64.powf(level_db / 20.0) / length_m)
                }
                Echo::Delayed { delay_s, level_db } => (
                    direct.length_m + delay_s * self.sound_speed_m_s,
                    direct.gain * 10f64.powf(level_db / 20.0),
                ),
            };
            paths.push(Path {
                length_m,
                gain,
                kind: PathKind::Wall,
            });
        }
    }

    /// Adds the reverberation tail (if the rig has one) of `emission` played at `emit_s` and
    /// heard by the direct path `direct`, its realisation drawn from `seed` and `stream`.
    #[allow(clippy::too_many_arguments)]
    fn add_tail(
        &self,
        out: &mut [f32],
        emission: &Chirp,
        emit_s: f64,
        amplitude: f64,
        direct: &Path,
        rate: f64,
        seed: u64,
        stream: u64,
    ) {
        let Some(reverb) = &self.rig.reverb else {
            return;
        };
        let response = tail_response(
            reverb,
            self.fs,
            seed ^ TAIL_STREAM ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let source = emission.samples();
        let mut tail = vec![0.0f64; source.len() + response.len() - 1];
        for (j, &x) in source.iter().enumerate() {
            let x = f64::from(x);
            for (t, &h) in tail[j..].iter_mut().zip(&response) {
                *t += x * h;
            }
        }
        let tail32: Vec<f32> = tail.iter().map(|&v| v as f32).collect();
        let peak = tail.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let (lo, hi) = emission.band_hz();
        if let Some(chirp) = Chirp::from_samples(&tail32, emission.sample_rate(), lo, hi) {
            let arrival_s = emit_s + direct.length_m / self.sound_speed_m_s + reverb.onset_s;
            add_arrival(out, &chirp, arrival_s, amplitude * direct.gain * peak, rate);
        }
    }

    fn validate(&self, scenario: &Scenario) -> Result<(), SimError> {
        let finite = |field: &str, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(SimError::NonFinite {
                    field: field.to_string(),
                    value,
                })
            }
        };
        for (axis, v) in ["receiver_m[0]", "receiver_m[1]", "receiver_m[2]"]
            .iter()
            .zip(scenario.receiver_m)
        {
            finite(axis, v)?;
        }
        if !self.tank.contains_with_margin(scenario.receiver_m, 0.0) {
            return Err(SimError::ReceiverOutsideTank(scenario.receiver_m));
        }
        for (speaker, &s) in self.speakers.iter().enumerate() {
            let range_m = distance(s, scenario.receiver_m);
            if range_m < MIN_RANGE_M {
                return Err(SimError::ReceiverAtSpeaker { speaker, range_m });
            }
        }
        if scenario.snr_db.is_nan() || scenario.snr_db == f64::NEG_INFINITY {
            return Err(SimError::BadSnr(scenario.snr_db));
        }
        finite("clock_offset_s", scenario.clock_offset_s)?;
        finite("drift_ppm", scenario.drift_ppm)?;
        if scenario.drift_ppm.abs() > MAX_DRIFT_PPM {
            return Err(SimError::DriftOutOfRange(scenario.drift_ppm));
        }
        let count = self.speakers.len();
        let speaker_ok = |field: String, index: usize| {
            if index < count {
                Ok(())
            } else {
                Err(SimError::BadSpeaker { field, index, count })
            }
        };
        for &(index, factor) in &scenario.shadowed {
            speaker_ok("shadowed".into(), index)?;
            if !(0.0..=1.0).contains(&factor) {
                return Err(SimError::BadShadow { speaker: index, factor });
            }
        }
        for &index in &scenario.silent_speakers {
            speaker_ok("silent_speakers".into(), index)?;
        }
        for (k, e) in scenario.extra.iter().enumerate() {
            speaker_ok(format!("extra[{k}].speaker"), e.speaker)?;
            finite(&format!("extra[{k}].at_s"), e.at_s)?;
            finite(&format!("extra[{k}].amplitude"), e.amplitude)?;
        }
        Ok(())
    }

    /// Noise standard deviation (physical units) that gives the scenario's SNR.
    fn noise_sigma(&self, scenario: &Scenario, paths: &[Vec<Path>]) -> f64 {
        if scenario.snr_db == f64::INFINITY {
            return 0.0;
        }
        let gain_sq = |(i, p): (usize, &Vec<Path>)| p[0].gain.powi(2) * self.power_weights[i];
        let heard: Vec<f64> = paths
            .iter()
            .enumerate()
            .filter(|(i, _)| !scenario.silent_speakers.contains(i))
            .map(gain_sq)
            .collect();
        let gains_sq = if heard.is_empty() {
            paths.iter().enumerate().map(gain_sq).collect()
        } else {
            heard
        };
        let mean_gain_sq = gains_sq.iter().sum::<f64>() / gains_sq.len() as f64;
        let samples = self.chirp.samples();
        let chirp_power = samples.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / samples.len() as f64;
        (mean_gain_sq * chirp_power / 10f64.powf(scenario.snr_db / 10.0)).sqrt()
    }

    fn add_paths(&self, out: &mut [f32], chirp: &Chirp, emit_s: f64, amplitude: f64, paths: &[Path], rate: f64) {
        for p in paths {
            let arrival_s = emit_s + p.length_m / self.sound_speed_m_s;
            add_arrival(out, chirp, arrival_s, amplitude * p.gain, rate);
        }
    }
}

// The per-sample loops below use plain indexing: tests run them unoptimised, where iterator
// adaptors cost several calls per element and would triple the rendering time.

/// Adds white Gaussian noise of standard deviation `sigma`, seeded by `seed`.
fn add_noise(out: &mut [f32], sigma: f64, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut i = 0;
    while i < out.len() {
        let n: f64 = rng.sample(StandardNormal);
        out[i] += (sigma * n) as f32;
        i += 1;
    }
}

/// Adds pink (1/f power) noise of standard deviation `sigma` over the window, seeded by
/// `seed`: white Gaussian noise through Paul Kellet's refined pinking filter (within 0.05 dB of
/// -3 dB/octave above 10 Hz), scaled to exactly `sigma` over the window.
fn add_pink_noise(out: &mut [f32], sigma: f64, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut b = [0.0f64; 7];
    let pink: Vec<f64> = (0..out.len())
        .map(|_| {
            let w: f64 = rng.sample(StandardNormal);
            b[0] = 0.99886 * b[0] + w * 0.0555179;
            b[1] = 0.99332 * b[1] + w * 0.0750759;
            b[2] = 0.96900 * b[2] + w * 0.1538520;
            b[3] = 0.86650 * b[3] + w * 0.3104856;
            b[4] = 0.55000 * b[4] + w * 0.5329522;
            b[5] = -0.7616 * b[5] - w * 0.0168980;
            let v = b.iter().sum::<f64>() + w * 0.5362;
            b[6] = w * 0.115926;
            v
        })
        .collect();
    let mean = pink.iter().sum::<f64>() / pink.len().max(1) as f64;
    let rms = (pink.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / pink.len().max(1) as f64).sqrt();
    if rms > 0.0 {
        for (o, v) in out.iter_mut().zip(&pink) {
            *o += (sigma * (v - mean) / rms) as f32;
        }
    }
}

/// `chirp` as a speaker with response `chain` emits it (its ringing included), normalised as
/// [`Chirp::from_samples`] does, and the factor that undoes that normalisation.
fn through(chain: &FilterChain, chirp: &Chirp) -> (Arc<Chirp>, f64) {
    let mut x: Vec<f64> = chirp.samples().iter().map(|&v| f64::from(v)).collect();
    x.resize(x.len() + SPEAKER_RING_SAMPLES, 0.0);
    chain.apply(&mut x);
    let peak = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let last = x.iter().rposition(|v| v.abs() > 1e-7 * peak).map_or(1, |i| i + 1);
    let samples: Vec<f32> = x[..last].iter().map(|&v| v as f32).collect();
    let (lo, hi) = chirp.band_hz();
    match Chirp::from_samples(&samples, chirp.sample_rate(), lo, hi) {
        Some(c) => (Arc::new(c), peak),
        // A response that silences the chirp altogether: emit nothing.
        None => (Arc::new(chirp.clone()), 0.0),
    }
}

/// One realisation of a diffuse tail's impulse response at `fs`: Gaussian noise under
/// `exp(-decay t)`, until the envelope is [`TAIL_FLOOR`] down, its energy `10^(level_db/10)`.
fn tail_response(reverb: &Reverb, fs: f64, seed: u64) -> Vec<f64> {
    let decay = reverb.decay_per_s() / fs;
    let len = (-(TAIL_FLOOR.ln()) / decay).ceil() as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut h: Vec<f64> = (0..len)
        .map(|k| rng.sample::<f64, _>(StandardNormal) * (-decay * k as f64).exp())
        .collect();
    let energy: f64 = h.iter().map(|v| v * v).sum();
    let scale = (10f64.powf(reverb.level_db / 10.0) / energy).sqrt();
    for v in &mut h {
        *v *= scale;
    }
    h
}

/// Scales `out` so its largest |sample| is [`PEAK_LEVEL`]; returns the factor (1 for silence).
fn normalise(out: &mut [f32]) -> f64 {
    let mut peak = 0.0f32;
    let mut i = 0;
    while i < out.len() {
        let v = out[i];
        if v > peak || -v > peak {
            peak = if v > 0.0 { v } else { -v };
        }
        i += 1;
    }
    if peak == 0.0 {
        return 1.0;
    }
    let scale = PEAK_LEVEL / peak as f64;
    let mut i = 0;
    while i < out.len() {
        out[i] = (out[i] as f64 * scale) as f32;
        i += 1;
    }
    scale
}

/// Sum of `samples[i] * weights[i]` over the samples.
fn dot(samples: &[f32], weights: &[f64]) -> f64 {
    let mut acc = 0.0;
    let mut i = 0;
    while i < samples.len() {
        acc += samples[i] as f64 * weights[i];
        i += 1;
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::core::propagation::{PathKind, SURFACE_REFLECTION, WALL_REFLECTION};

    const FS: f64 = 48000.0;
    const C: f64 = 1480.0;

    fn box_config(size: [f64; 3]) -> Config {
        let text = crate::config::DEFAULT_TOML.replace(
            "shape = \"cylinder\"\nradius_m = 3.65\ndepth_m = 2.7",
            &format!(
                "shape = \"box\"\nsize_m = [{:?}, {:?}, {:?}]",
                size[0], size[1], size[2]
            ),
        );
        Config::from_toml_str(&text, "box").unwrap()
    }

    /// Noise-free, direct path only.
    fn quiet(receiver_m: [f64; 3]) -> Scenario {
        Scenario {
            snr_db: f64::INFINITY,
            multipath: false,
            ..Scenario::at(receiver_m)
        }
    }

    fn render(sim: &TankSimulator, scenario: &Scenario) -> (Vec<f32>, Truth) {
        let mut out = Vec::new();
        let truth = sim.render(scenario, &mut out).unwrap();
        assert_eq!(out.len(), sim.window_samples());
        (out, truth)
    }

    /// Brute-force correlation of `y` with the chirp starting at fractional sample `tau`, as
    /// sampled by a receiver clock of `rate` samples per second.
    fn correlation(y: &[f32], chirp: &Chirp, rate: f64, tau: f64) -> f64 {
        let span = (chirp.len() as f64 * rate / chirp.sample_rate()) as usize + 60;
        let first = (tau as usize).saturating_sub(30);
        (first..(first + span).min(y.len()))
            .map(|n| f64::from(y[n]) * chirp.value_at((n as f64 - tau) / rate))
            .sum()
    }

    /// The fractional start of the chirp near `guess`: the peak of the brute-force correlation.
    fn locate(y: &[f32], chirp: &Chirp, rate: f64, guess: f64) -> f64 {
        let coarse = (-6..=6)
            .map(|k| guess.round() + f64::from(k))
            .max_by(|a, b| correlation(y, chirp, rate, *a).total_cmp(&correlation(y, chirp, rate, *b)))
            .unwrap();
        let (mut a, mut b) = (coarse - 1.0, coarse + 1.0);
        for _ in 0..40 {
            let m1 = a + (b - a) / 3.0;
            let m2 = b - (b - a) / 3.0;
            if correlation(y, chirp, rate, m1) > correlation(y, chirp, rate, m2) {
                b = m2;
            } else {
                a = m1;
            }
        }
        0.5 * (a + b)
    }

    fn power(y: &[f32]) -> f64 {
        y.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / y.len() as f64
    }

    fn emit_s(config: &Config, speaker: usize) -> f64 {
        config.capture.pre_roll_s + config.sequence.first_chirp_s + speaker as f64 * config.sequence.stagger_s
    }

    #[test]
    fn direct_arrival_matches_geometry() {
        let config = Config::default();
        let sim = TankSimulator::new(&config.setup());
        let receiver = [0.5, -1.0, 1.2];
        let (y, truth) = render(&sim, &quiet(receiver));
        for (i, s) in config.speaker_positions().iter().enumerate() {
            let expected = (emit_s(&config, i) + distance(*s, receiver) / C) * FS;
            assert!((truth.direct_arrival_samples[i] - expected).abs() < 1e-9);
            let found = locate(&y, sim.chirp(), FS, expected);
            assert!(
                (found - expected).abs() < 0.01,
                "speaker {i}: found {found}, expected {expected}"
            );
        }
        assert!((truth.transmission_start_s - 0.5).abs() < 1e-12);
    }

    #[test]
    fn rendering_matches_value_at_oracle() {
        let config = Config::default();
        let sim = TankSimulator::new(&config.setup());
        let command = Arc::new(Chirp::sweep(
            crate::core::signal::chirp::Sweep::Linear,
            10_000.0,
            12_000.0,
            0.02,
            FS,
        ));
        // Without drift every sample of a path shares one fractional delay (a separate fast path).
        for drift_ppm in [0.0, 37.0] {
            check_against_oracle(&config, &sim, &command, drift_ppm);
        }
    }

    fn check_against_oracle(config: &Config, sim: &TankSimulator, command: &Arc<Chirp>, drift_ppm: f64) {
        let scenario = Scenario {
            snr_db: f64::INFINITY,
            drift_ppm,
            clock_offset_s: 0.0033,
            extra: vec![Emission {
                chirp: command.clone(),
                speaker: 2,
                at_s: 1.0,
                amplitude: 0.7,
            }],
            ..Scenario::at([1.0, 0.7, 0.4])
        };
        let (y, truth) = render(sim, &scenario);
        let t_tx = 0.5 + 0.0033;
        let rate = FS * (1.0 + drift_ppm * 1e-6);
        let mut arrivals = Vec::new();
        for (i, s) in config.speaker_positions().iter().enumerate() {
            for p in sim.paths(*s, scenario.receiver_m, true) {
                arrivals.push((sim.chirp().clone(), emit_s(config, i) + 0.0033 + p.length_m / C, p.gain));
                if i == 2 {
                    arrivals.push((command.clone(), t_tx + 1.0 + p.length_m / C, 0.7 * p.gain));
                }
            }
        }
        let mut worst = 0.0f64;
        for (n, &v) in y.iter().enumerate() {
            let t = n as f64 / rate;
            let oracle: f64 = arrivals.iter().map(|(c, a, g)| g * c.value_at(t - a)).sum();
            worst = worst.max((f64::from(v) - oracle * truth.scale).abs());
        }
        assert!(
            worst < 2e-5,
            "drift {drift_ppm} ppm: largest deviation from value_at {worst}"
        );
        let peak = y.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!((f64::from(peak) - PEAK_LEVEL).abs() < 1e-6);
    }

    #[test]
    fn spreading_is_one_over_r() {
        let config = Config::default();
        let sim = TankSimulator::new(&config.setup());
        let len = sim.chirp().len();
        let mut amplitude_times_range = Vec::new();
        for receiver in [[0.0, 0.0, 1.0], [-2.0, -1.9, 2.0]] {
            let (y, truth) = render(&sim, &quiet(receiver));
            for (i, s) in config.speaker_positions().iter().enumerate() {
                let start = truth.direct_arrival_samples[i] as usize;
                let slot = &y[start - 30..start + len + 30];
                let energy: f64 = slot.iter().map(|&v| f64::from(v).powi(2)).sum();
                amplitude_times_range.push(energy.sqrt() / truth.scale * distance(*s, receiver));
            }
        }
        let reference = amplitude_times_range[0];
        for a in &amplitude_times_range {
            assert!((a / reference - 1.0).abs() < 0.002, "{amplitude_times_range:?}");
        }
    }

    #[test]
    fn surface_path_is_delayed_and_inverted() {
        let config = box_config([20.0, 20.0, 2.7]);
        let sim = TankSimulator::new(&config.setup());
        let speaker = config.speakers[0].position_m;
        let receiver = [-2.42, -1.42, 1.0];
        let paths = sim.paths(speaker, receiver, true);
        let surface = paths.iter().find(|p| p.kind == PathKind::Surface).unwrap();
        let image = [speaker[0], speaker[1], 2.0 * 2.7 - speaker[2]];
        assert!((surface.length_m - distance(image, receiver)).abs() < 1e-12);
        assert!((surface.gain - SURFACE_REFLECTION / surface.length_m).abs() < 1e-12);
        assert!(surface.gain < 0.0 && surface.length_m > paths[0].length_m);

        // In the rendering, the reflections (multipath minus direct) hold an inverted chirp at
        // the surface delay.
        let (with, t_with) = render(
            &sim,
            &Scenario {
                snr_db: f64::INFINITY,
                ..Scenario::at(receiver)
            },
        );
        let (without, t_without) = render(&sim, &quiet(receiver));
        let echoes: Vec<f32> = with
            .iter()
            .zip(&without)
            .map(|(a, b)| (f64::from(*a) / t_with.scale - f64::from(*b) / t_without.scale) as f32)
            .collect();
        let lag = (emit_s(&config, 0) + surface.length_m / C) * FS;
        let chirp_energy: f64 = sim.chirp().samples().iter().map(|&v| f64::from(v).powi(2)).sum();
        let ratio = correlation(&echoes, sim.chirp(), FS, lag) / (surface.gain * chirp_energy);
        assert!((ratio - 1.0).abs() < 0.1, "surface echo correlation ratio {ratio}");
        let inverted: Vec<f32> = echoes.iter().map(|v| -v).collect();
        let found = locate(&inverted, sim.chirp(), FS, lag);
        assert!((found - lag).abs() < 0.1, "surface echo at {found}, expected {lag}");
    }

    #[test]
    fn authors_tank_first_echoes_arrive_5_to_30_samples_late() {
        let config = Config::default();
        let sim = TankSimulator::new(&config.setup());
        let delay = |p: &Path, direct: &Path| (p.length_m - direct.length_m) / C * FS;
        for x in [-1.5, 0.0, 1.5] {
            for y in [-1.5, 0.0, 1.5] {
                for z in [1.0, 1.8] {
                    for (i, s) in config.speaker_positions().iter().enumerate() {
                        let paths = sim.paths(*s, [x, y, z], true);
                        let wall = paths
                            .iter()
                            .filter(|p| p.kind == PathKind::Wall)
                            .map(|p| delay(p, &paths[0]))
                            .fold(f64::INFINITY, f64::min);
                        assert!(
                            (5.0..=30.0).contains(&wall),
                            "speaker {i} at ({x}, {y}, {z}): wall {wall}"
                        );
                        // The two speakers hung near the surface also see it within that time,
                        // unless the receiver is almost below them.
                        if s[2] > 1.9 && (s[0] - x).hypot(s[1] - y) > 2.0 {
                            let surface = delay(paths.iter().find(|p| p.kind == PathKind::Surface).unwrap(), &paths[0]);
                            assert!((5.0..=30.0).contains(&surface), "speaker {i}: surface {surface}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn measured_snr_matches_the_request() {
        let config = Config::default();
        let sim = TankSimulator::new(&config.setup());
        let len = sim.chirp().len();
        for snr_db in [10.0, 30.0] {
            let scenario = Scenario {
                snr_db,
                multipath: false,
                seed: 7,
                ..Scenario::at([0.3, 0.8, 1.4])
            };
            let (y, truth) = render(&sim, &scenario);
            // Nothing arrives before the first chirp at 0.7 s.
            let noise = power(&y[..(0.45 * FS) as usize]);
            assert!((noise.sqrt() / truth.noise_rms - 1.0).abs() < 0.02);
            let signal: f64 = truth
                .direct_arrival_samples
                .iter()
                .map(|&a| power(&y[a.round() as usize..a.round() as usize + len]) - noise)
                .sum::<f64>()
                / truth.direct_arrival_samples.len() as f64;
            let measured = 10.0 * (signal / noise).log10();
            assert!(
                (measured - snr_db).abs() < 0.5,
                "requested {snr_db} dB, measured {measured:.2} dB"
            );
        }
    }

    #[test]
    fn drift_moves_the_last_arrival() {
        let config = Config::default();
        let sim = TankSimulator::new(&config.setup());
        let receiver = [-0.4, 1.1, 0.9];
        let last = config.speakers.len() - 1;
        let true_arrival_s = emit_s(&config, last) + distance(config.speakers[last].position_m, receiver) / C;
        let (y0, t0) = render(&sim, &quiet(receiver));
        let drift_ppm = 200.0;
        let (y1, t1) = render(
            &sim,
            &Scenario {
                drift_ppm,
                ..quiet(receiver)
            },
        );
        let rate = FS * (1.0 + drift_ppm * 1e-6);
        let expected_shift = true_arrival_s * FS * drift_ppm * 1e-6;
        assert!(expected_shift > 10.0);
        assert!((t1.direct_arrival_samples[last] - t0.direct_arrival_samples[last] - expected_shift).abs() < 1e-9);
        assert!((t1.transmission_start_s - 0.5 * (1.0 + drift_ppm * 1e-6)).abs() < 1e-12);
        let found0 = locate(&y0, sim.chirp(), FS, true_arrival_s * FS);
        let found1 = locate(&y1, sim.chirp(), rate, true_arrival_s * rate);
        let shift = found1 - found0;
        assert!(
            (shift - expected_shift).abs() < 0.01,
            "shift {shift}, expected {expected_shift}"
        );
    }

    #[test]
    fn a_shadow_scales_the_direct_path_alone() {
        let config = Config::default();
        let sim = TankSimulator::new(&config.setup());
        let at = [0.4, -1.1, 0.9];
        let echoes = Scenario {
            multipath: true,
            ..quiet(at)
        };
        let (whole, w) = render(&sim, &echoes);
        let (shadowed, s) = render(
            &sim,
            &Scenario {
                shadowed: vec![(1, 0.1)],
                ..echoes.clone()
            },
        );
        let (direct, d) = render(&sim, &quiet(at));
        // Unscaled, the shadow took away 0.9 of speaker 1's direct path and nothing else.
        let peak = direct.iter().fold(0.0f64, |m, &v| m.max(f64::from(v).abs())) / d.scale;
        let worst = (0..whole.len())
            .map(|n| {
                let removed = f64::from(whole[n]) / w.scale - f64::from(shadowed[n]) / s.scale;
                let slot_1 = (n as f64 - d.direct_arrival_samples[1]).abs() < 0.1 * FS;
                let expected = if slot_1 {
                    0.9 * f64::from(direct[n]) / d.scale
                } else {
                    0.0
                };
                (removed - expected).abs()
            })
            .fold(0.0f64, f64::max);
        assert!(worst < 1e-4 * peak, "{worst} against a peak of {peak}");
    }

    #[test]
    fn silenced_speaker_leaves_noise_only() {
        let config = Config::default();
        let sim = TankSimulator::new(&config.setup());
        let scenario = Scenario {
            snr_db: 30.0,
            silent_speakers: vec![1],
            ..Scenario::at([0.0, 0.5, 1.2])
        };
        let (y, truth) = render(&sim, &scenario);
        let len = sim.chirp().len();
        let noise = power(&y[..(0.45 * FS) as usize]).sqrt();
        let slot = |i: usize| {
            let a = truth.direct_arrival_samples[i] as usize;
            power(&y[a - 50..a + len + 400]).sqrt()
        };
        assert!(
            (slot(1) / noise - 1.0).abs() < 0.1,
            "silent slot rms {} vs noise {noise}",
            slot(1)
        );
        for heard in [0, 2, 3] {
            assert!(slot(heard) > 5.0 * noise, "speaker {heard}");
        }
    }

    #[test]
    fn seed_fixes_the_noise() {
        let sim = TankSimulator::new(&Config::default().setup());
        let scenario = Scenario {
            seed: 11,
            ..Scenario::at([1.0, -1.0, 1.0])
        };
        let (a, _) = render(&sim, &scenario);
        let (b, _) = render(&sim, &scenario);
        let (c, _) = render(
            &sim,
            &Scenario {
                seed: 12,
                ..scenario.clone()
            },
        );
        assert_eq!(a, b);
        let differing = a.iter().zip(&c).filter(|(x, y)| x != y).count();
        assert!(differing > a.len() / 2, "{differing} samples differ");
    }

    #[test]
    fn box_tank_has_four_plane_wall_images() {
        let config = box_config([8.0, 6.0, 3.0]);
        let sim = TankSimulator::new(&config.setup());
        let source = config.speakers[3].position_m;
        let receiver = [1.0, 0.5, 1.0];
        let paths = sim.paths(source, receiver, true);
        let [x, y, z] = source;
        let mut expected: Vec<f64> = [[8.0 - x, y, z], [-8.0 - x, y, z], [x, 6.0 - y, z], [x, -6.0 - y, z]]
            .iter()
            .map(|image| distance(*image, receiver))
            .collect();
        expected.sort_by(f64::total_cmp);
        let lengths = |kind| {
            let mut l: Vec<f64> = paths.iter().filter(|p| p.kind == kind).map(|p| p.length_m).collect();
            l.sort_by(f64::total_cmp);
            l
        };
        let walls = lengths(PathKind::Wall);
        assert_eq!(walls.len(), 4);
        for (found, want) in walls.iter().zip(&expected) {
            assert!((found - want).abs() < 1e-12, "{walls:?} vs {expected:?}");
        }
        // Their surface images mirror z as well; every wall path's gain is its coefficient over length.
        let surface_walls = lengths(PathKind::WallSurface);
        assert_eq!(surface_walls.len(), 4);
        let image = [8.0 - x, y, 6.0 - z];
        assert!(surface_walls
            .iter()
            .any(|l| (l - distance(image, receiver)).abs() < 1e-12));
        for p in &paths {
            let coefficient = match p.kind {
                PathKind::Wall => WALL_REFLECTION,
                PathKind::WallSurface => WALL_REFLECTION * SURFACE_REFLECTION,
                _ => continue,
            };
            assert!((p.gain * p.length_m - coefficient).abs() < 1e-12);
        }
        assert_eq!(paths.len(), 13);
        assert_eq!(sim.paths(source, receiver, false).len(), 1);
    }

    #[test]
    fn cylinder_wall_reflections_are_specular() {
        let config = Config::default();
        let sim = TankSimulator::new(&config.setup());
        let radius: f64 = 3.65;
        // On the line through the centre, the near and far wall reflections are known exactly.
        let source = config.speakers[3].position_m;
        let receiver = [0.0, 0.0, 1.0];
        let dz = source[2] - receiver[2];
        let walls: Vec<f64> = sim
            .paths(source, receiver, true)
            .iter()
            .filter(|p| p.kind == PathKind::Wall)
            .map(|p| p.length_m)
            .collect();
        assert_eq!(walls.len(), 2, "{walls:?}");
        for h in [radius - 3.42 + radius, 3.42 + 2.0 * radius] {
            let want = h.hypot(dz);
            assert!(walls.iter().any(|l| (l - want).abs() < 1e-9), "{walls:?} lacks {want}");
        }
        // Off that line, the shortest wall path is the brute-force minimum over the wall angle.
        let source = config.speakers[0].position_m;
        let receiver = [1.3, -0.6, 0.7];
        let brute = (0..200_000)
            .map(|i| {
                let t = i as f64 * std::f64::consts::TAU / 200_000.0;
                let w = [radius * t.cos(), radius * t.sin()];
                let h = (source[0] - w[0]).hypot(source[1] - w[1]) + (w[0] - receiver[0]).hypot(w[1] - receiver[1]);
                h.hypot(source[2] - receiver[2])
            })
            .fold(f64::INFINITY, f64::min);
        let shortest = sim
            .paths(source, receiver, true)
            .iter()
            .filter(|p| p.kind == PathKind::Wall)
            .map(|p| p.length_m)
            .fold(f64::INFINITY, f64::min);
        assert!(
            shortest <= brute + 1e-12 && brute - shortest < 1e-6,
            "{shortest} vs {brute}"
        );
    }

    #[test]
    fn bad_scenarios_are_refused_by_name() {
        let sim = TankSimulator::new(&Config::default().setup());
        let mut out = Vec::new();
        let mut refuse = |scenario: Scenario| sim.render(&scenario, &mut out).unwrap_err().to_string();
        let inside = [0.0, 0.0, 1.0];
        let e = refuse(Scenario::at([3.7, 0.0, 1.0]));
        assert!(e.contains("outside the tank") && e.contains("3.700"), "{e}");
        let e = refuse(Scenario::at([0.0, f64::NAN, 1.0]));
        assert!(e.contains("receiver_m[1]") && e.contains("NaN"), "{e}");
        let e = refuse(Scenario::at([3.42, 0.0, 1.5494]));
        assert!(e.contains("speaker 3"), "{e}");
        let e = refuse(Scenario {
            snr_db: f64::NAN,
            ..Scenario::at(inside)
        });
        assert!(e.contains("snr_db"), "{e}");
        let e = refuse(Scenario {
            drift_ppm: 1e5,
            ..Scenario::at(inside)
        });
        assert!(e.contains("drift_ppm"), "{e}");
        let e = refuse(Scenario {
            clock_offset_s: f64::INFINITY,
            ..Scenario::at(inside)
        });
        assert!(e.contains("clock_offset_s"), "{e}");
        let e = refuse(Scenario {
            silent_speakers: vec![4],
            ..Scenario::at(inside)
        });
        assert!(e.contains("silent_speakers") && e.contains("speaker 4"), "{e}");
        let e = refuse(Scenario {
            shadowed: vec![(4, 0.1)],
            ..Scenario::at(inside)
        });
        assert!(e.contains("shadowed") && e.contains("speaker 4"), "{e}");
        for factor in [-0.1, 1.5, f64::NAN] {
            let e = refuse(Scenario {
                shadowed: vec![(1, factor)],
                ..Scenario::at(inside)
            });
            assert!(e.contains("shadowed") && e.contains("not within 0-1"), "{e}");
        }
        let emission = Emission {
            chirp: sim.chirp().clone(),
            speaker: 9,
            at_s: 1.0,
            amplitude: 1.0,
        };
        let e = refuse(Scenario {
            extra: vec![emission.clone()],
            ..Scenario::at(inside)
        });
        assert!(e.contains("extra[0].speaker"), "{e}");
        let e = refuse(Scenario {
            extra: vec![Emission {
                speaker: 0,
                at_s: f64::NAN,
                ..emission
            }],
            ..Scenario::at(inside)
        });
        assert!(e.contains("extra[0].at_s"), "{e}");
    }
}
