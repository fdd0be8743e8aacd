//! Disturbances: what else a microphone in a tank picks up, added on top of a rendered (or
//! silent) window, and an evaluation of the locator against them.
//!
//! Input: a window of samples, the sample rate, and [`Disturbance`]s (or a seed that draws
//! them, [`draw`]). Output: the window with each disturbance added (clipped to full scale, as
//! an ADC would), and from [`evaluate`] the figures: fixes on windows that hold no
//! transmission (must be none) and the fix rate and errors of real transmissions under the
//! same disturbances beside clean ones. Pure: the same seed always gives the same samples.
//!
//! None of these has a chirp's shape, and the arrivals stage must not take any for one: a
//! click's correlation with the chirp spreads over the template's length where a chirp's
//! compresses into a main lobe (see `core::arrivals`).

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::config::Config;
use crate::core::arrivals::LocateHints;
use crate::core::pipeline::{Locator, Status};
use crate::sim::eval::{is_wrong_and_good, paper_positions, FixErrors};
use crate::sim::tank::{Scenario, SimError, TankSimulator};

/// Click-train rates (Hz) always among those drawn: the stagger's 5 Hz, half and double it.
pub const STAGGER_RATES_HZ: [f64; 3] = [2.5, 5.0, 10.0];

/// One disturbance; times are seconds from the window's first sample, amplitudes in full
/// scale.
#[derive(Debug, Clone, PartialEq)]
pub enum Disturbance {
    /// Clicks at `rate_hz` from `first_s` on: a one-sample impulse each, ringing for
    /// `ring_s` (0: a bare impulse) as a speaker cone or hydrophone mount would.
    ClickTrain {
        rate_hz: f64,
        first_s: f64,
        amplitude: f64,
        ring_s: f64,
    },
    /// Noise that starts abruptly at `at_s` and lasts `duration_s` (a transmitter file's
    /// dither, an amplifier switching on), white at `rms`.
    Onset {
        at_s: f64,
        duration_s: f64,
        rms: f64,
        seed: u64,
    },
    /// A step that decays back to zero (a DC jump through the input's coupling capacitor).
    Pop { at_s: f64, amplitude: f64, decay_s: f64 },
    /// A decaying low-frequency burst (something hitting the tank or the robot's hull).
    Knock {
        at_s: f64,
        amplitude: f64,
        frequency_hz: f64,
        decay_s: f64,
    },
    /// A steady tone with its harmonics at 1/k of its amplitude (mains hum, a pump).
    Hum {
        frequency_hz: f64,
        amplitude: f64,
        harmonics: usize,
    },
    /// Clicks at random times (Poisson at `rate_hz`), each of a random amplitude up to
    /// `amplitude` and random sign.
    Impulsive { rate_hz: f64, amplitude: f64, seed: u64 },
}

impl Disturbance {
    /// Adds the disturbance to `x` (sampled at `fs`), without clipping.
    pub fn add_to(&self, x: &mut [f32], fs: f64) {
        let at = |s: f64| (s * fs).round().max(0.0) as usize;
        match *self {
            Disturbance::ClickTrain {
                rate_hz,
                first_s,
                amplitude,
                ring_s,
            } => {
                let mut t = first_s;
                while at(t) < x.len() && rate_hz > 0.0 {
                    click(x, at(t), amplitude, ring_s * fs);
                    t += 1.0 / rate_hz;
                }
            }
            Disturbance::Onset {
                at_s,
                duration_s,
                rms,
                seed,
            } => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let end = at(at_s + duration_s).min(x.len());
                for v in x.iter_mut().take(end).skip(at(at_s)) {
                    *v += (rms * rng.sample::<f64, _>(StandardNormal)) as f32;
                }
            }
            Disturbance::Pop {
                at_s,
                amplitude,
                decay_s,
            } => {
                for (n, v) in x.iter_mut().skip(at(at_s)).enumerate() {
                    let g = (-(n as f64) / (decay_s * fs)).exp();
                    if g < 1e-4 {
                        break;
                    }
                    *v += (amplitude * g) as f32;
                }
            }
            Disturbance::Knock {
                at_s,
                amplitude,
                frequency_hz,
                decay_s,
            } => {
                for (n, v) in x.iter_mut().skip(at(at_s)).enumerate() {
                    let t = n as f64 / fs;
                    let g = (-t / decay_s).exp();
                    if g < 1e-4 {
                        break;
                    }
                    *v += (amplitude * g * (2.0 * PI * frequency_hz * t).sin()) as f32;
                }
            }
            Disturbance::Hum {
                frequency_hz,
                amplitude,
                harmonics,
            } => {
                for (n, v) in x.iter_mut().enumerate() {
                    let t = n as f64 / fs;
                    let tone: f64 = (1..=harmonics.max(1))
                        .map(|k| (2.0 * PI * frequency_hz * k as f64 * t).sin() / k as f64)
                        .sum();
                    *v += (amplitude * tone) as f32;
                }
            }
            Disturbance::Impulsive {
                rate_hz,
                amplitude,
                seed,
            } => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let mut t = 0.0;
                loop {
                    // Exponential gaps: a Poisson process.
                    t += -(1.0 - rng.gen::<f64>()).ln() / rate_hz.max(1e-9);
                    if at(t) >= x.len() {
                        break;
                    }
                    let sign = if rng.gen::<bool>() { 1.0 } else { -1.0 };
                    click(x, at(t), sign * amplitude * rng.gen::<f64>(), 0.0);
                }
            }
        }
    }
}

/// A one-sample impulse at `n`, ringing (a decaying 1-5 kHz-ish oscillation at a quarter of
/// the sample rate's tenth) over `ring_samples` when that is positive.
fn click(x: &mut [f32], n: usize, amplitude: f64, ring_samples: f64) {
    if let Some(v) = x.get_mut(n) {
        *v += amplitude as f32;
    }
    if ring_samples > 0.0 {
        for (k, v) in x.iter_mut().skip(n + 1).enumerate() {
            let g = (-(k as f64 + 1.0) / ring_samples).exp();
            if g < 1e-4 {
                break;
            }
            *v += (amplitude * g * (0.3 * (k as f64 + 1.0)).cos()) as f32;
        }
    }
}

/// Adds every disturbance to `x`, then clips to full scale as the ADC would.
pub fn apply(disturbances: &[Disturbance], x: &mut [f32], fs: f64) {
    for d in disturbances {
        d.add_to(x, fs);
    }
    x.iter_mut().for_each(|v| *v = v.clamp(-1.0, 1.0));
}

/// One to three disturbances drawn from `rng` for a window of `window_s` seconds whose noise
/// has rms `noise_rms` (each disturbance from about as loud as the noise, where the matched
/// filter just sees it, to 60 dB above; capped below full scale). Click trains take every
/// rate from 0.5 to 50 Hz, the stagger's rates ([`STAGGER_RATES_HZ`]) one time in three.
pub fn draw(rng: &mut ChaCha8Rng, window_s: f64, noise_rms: f64) -> Vec<Disturbance> {
    let count = rng.gen_range(1..=3);
    (0..count)
        .map(|_| {
            let level = |rng: &mut ChaCha8Rng, lo_db: f64, hi_db: f64| {
                (noise_rms * 10f64.powf(rng.gen_range(lo_db..hi_db) / 20.0)).min(0.9)
            };
            let at_s = rng.gen_range(0.0..window_s);
            match rng.gen_range(0..6) {
                0 => Disturbance::ClickTrain {
                    rate_hz: if rng.gen_bool(1.0 / 3.0) {
                        STAGGER_RATES_HZ[rng.gen_range(0..STAGGER_RATES_HZ.len())]
                    } else {
                        10f64.powf(rng.gen_range(0.5f64.log10()..50f64.log10()))
                    },
                    first_s: rng.gen_range(0.0..1.0),
                    amplitude: level(rng, 20.0, 70.0),
                    ring_s: if rng.gen_bool(0.5) {
                        0.0
                    } else {
                        rng.gen_range(1e-4..2e-3)
                    },
                },
                1 => Disturbance::Onset {
                    at_s,
                    duration_s: rng.gen_range(0.05..2.5),
                    rms: level(rng, 0.0, 30.0),
                    seed: rng.gen(),
                },
                2 => Disturbance::Pop {
                    at_s,
                    amplitude: level(rng, 20.0, 70.0),
                    decay_s: rng.gen_range(1e-4..0.05),
                },
                3 => Disturbance::Knock {
                    at_s,
                    amplitude: level(rng, 20.0, 70.0),
                    frequency_hz: rng.gen_range(30.0..1500.0),
                    decay_s: rng.gen_range(0.005..0.2),
                },
                4 => Disturbance::Hum {
                    frequency_hz: rng.gen_range(45.0..400.0),
                    amplitude: level(rng, 0.0, 50.0),
                    harmonics: rng.gen_range(1..=40),
                },
                _ => Disturbance::Impulsive {
                    rate_hz: rng.gen_range(0.5..100.0),
                    amplitude: level(rng, 20.0, 70.0),
                    seed: rng.gen(),
                },
            }
        })
        .collect()
}

/// What [`evaluate`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct DisturbanceResult {
    /// Windows without a transmission, with disturbances; and how many gave a fix, how many
    /// were rejected (heard but refused) rather than `no_signal`.
    pub negatives: usize,
    pub negative_fixes: usize,
    pub negative_rejected: usize,
    /// Transmissions (the paper's positions), clean and with disturbances: fixes and their
    /// median and 95th-percentile 3D errors (m).
    pub transmissions: usize,
    pub clean: (usize, f64, f64),
    pub disturbed: (usize, f64, f64),
    /// Of those fixes, the ones wrong and presented as good ([`is_wrong_and_good`]).
    pub clean_wrong_and_good: usize,
    pub disturbed_wrong_and_good: usize,
}

/// Runs `negatives` disturbed windows without a transmission (noise at a random level, 0 to
/// 40 dB under the chirp's), and every paper position `seeds` times at 20 dB SNR with a random
/// start anywhere a whole sequence fits, clean and with disturbances drawn alike.
pub fn evaluate(config: &Config, negatives: usize, seeds: u64) -> Result<DisturbanceResult, SimError> {
    let setup = config.setup();
    let sim = TankSimulator::new(&setup);
    let mut locator = Locator::new(&setup);
    let hints = LocateHints::from_setup(&setup);
    let fs = setup.fs();
    let window_s = setup.capture.window_s;
    let mut samples = Vec::with_capacity(setup.window_samples());
    let all: Vec<usize> = (0..setup.speakers.len()).collect();
    let mut result = DisturbanceResult {
        negatives,
        negative_fixes: 0,
        negative_rejected: 0,
        transmissions: 0,
        clean: (0, f64::NAN, f64::NAN),
        disturbed: (0, f64::NAN, f64::NAN),
        clean_wrong_and_good: 0,
        disturbed_wrong_and_good: 0,
    };
    // Seeds of their own, apart from the accuracy evaluation's.
    let mut rng = ChaCha8Rng::seed_from_u64(0x0d15_7a4b);
    for i in 0..negatives {
        let mut scenario = Scenario::at([0.0, 0.0, 1.0]);
        scenario.snr_db = rng.gen_range(0.0..40.0);
        scenario.seed = 7_000_000 + i as u64;
        scenario.silent_speakers.clone_from(&all);
        let truth = sim.render(&scenario, &mut samples)?;
        apply(&draw(&mut rng, window_s, truth.noise_rms), &mut samples, fs);
        match locator.locate(&samples, &hints).verdict.status() {
            Status::Fix => result.negative_fixes += 1,
            Status::Rejected => result.negative_rejected += 1,
            Status::NoSignal => {}
        }
    }
    let sequence_s = setup.sequence.first_chirp_s + setup.speakers.len() as f64 * setup.sequence.stagger_s;
    let (mut clean, mut disturbed) = (Vec::new(), Vec::new());
    for seed in 0..seeds {
        for (i, &p) in paper_positions().iter().enumerate() {
            let mut scenario = Scenario::at(p);
            scenario.snr_db = 20.0;
            scenario.seed = 8_000_000 + seed * 1000 + i as u64;
            let start = rng.gen_range(0.0..(window_s - sequence_s).max(0.0));
            scenario.clock_offset_s = start - setup.capture.pre_roll_s;
            let truth = sim.render(&scenario, &mut samples)?;
            result.transmissions += 1;
            // The fix's 3D error (m) and whether it is wrong and presented as good.
            let judge = |locator: &mut Locator, samples: &[f32]| {
                locator.locate(samples, &hints).verdict.fix().map(|s| {
                    let errors = FixErrors::between(s.position_m, p);
                    let wrong = is_wrong_and_good(&errors, s.error.horizontal_95_m, s.error.vertical_95_m);
                    (errors.error_3d, wrong)
                })
            };
            if let Some((error, wrong)) = judge(&mut locator, &samples) {
                clean.push(error);
                result.clean_wrong_and_good += usize::from(wrong);
            }
            apply(&draw(&mut rng, window_s, truth.noise_rms), &mut samples, fs);
            if let Some((error, wrong)) = judge(&mut locator, &samples) {
                disturbed.push(error);
                result.disturbed_wrong_and_good += usize::from(wrong);
            }
        }
    }
    let summary = |errors: &mut Vec<f64>| {
        errors.sort_by(f64::total_cmp);
        let pick = |q: f64| {
            errors
                .get(((errors.len().max(1) - 1) as f64 * q).round() as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        (errors.len(), pick(0.5), pick(0.95))
    };
    result.clean = summary(&mut clean);
    result.disturbed = summary(&mut disturbed);
    Ok(result)
}

/// The figures as text.
pub fn format_result(r: &DisturbanceResult) -> String {
    format!(
        "negatives (no transmission, disturbed): {} windows, {} fixes, {} rejected, {} no_signal\n\
         transmissions (20 dB, start anywhere): {}\n  \
         clean:     {} fixes, 3D median {:.4} m, p95 {:.4} m, {} wrong and presented as good\n  \
         disturbed: {} fixes, 3D median {:.4} m, p95 {:.4} m, {} wrong and presented as good\n",
        r.negatives,
        r.negative_fixes,
        r.negative_rejected,
        r.negatives - r.negative_fixes - r.negative_rejected,
        r.transmissions,
        r.clean.0,
        r.clean.1,
        r.clean.2,
        r.clean_wrong_and_good,
        r.disturbed.0,
        r.disturbed.1,
        r.disturbed.2,
        r.disturbed_wrong_and_good
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_click_train_clicks_at_its_rate() {
        let fs = 48000.0;
        let mut x = vec![0.0f32; 120_000];
        Disturbance::ClickTrain {
            rate_hz: 5.0,
            first_s: 0.1,
            amplitude: 0.5,
            ring_s: 0.0,
        }
        .add_to(&mut x, fs);
        let clicks: Vec<usize> = x
            .iter()
            .enumerate()
            .filter(|(_, &v)| v != 0.0)
            .map(|(i, _)| i)
            .collect();
        assert_eq!(
            clicks,
            vec![4800, 14400, 24000, 33600, 43200, 52800, 62400, 72000, 81600, 91200, 100800, 110400]
        );
    }

    #[test]
    fn an_onset_starts_abruptly_and_ends() {
        let mut x = vec![0.0f32; 48000];
        Disturbance::Onset {
            at_s: 0.25,
            duration_s: 0.5,
            rms: 0.01,
            seed: 3,
        }
        .add_to(&mut x, 48000.0);
        assert!(x[..12000].iter().all(|&v| v == 0.0));
        assert!(x[36000..].iter().all(|&v| v == 0.0));
        let rms = (x[12000..36000].iter().map(|v| v * v).sum::<f32>() / 24000.0).sqrt();
        assert!((rms / 0.01 - 1.0).abs() < 0.05, "{rms}");
    }

    #[test]
    fn draws_are_repeatable_and_clipped_to_full_scale() {
        let draw_once = || {
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            (0..50).map(|_| draw(&mut rng, 2.5, 0.001)).collect::<Vec<_>>()
        };
        assert_eq!(draw_once(), draw_once());
        let mut x = vec![0.0f32; 4800];
        apply(
            &[Disturbance::Pop {
                at_s: 0.01,
                amplitude: 3.0,
                decay_s: 0.01,
            }],
            &mut x,
            48000.0,
        );
        assert_eq!(x[480], 1.0);
        assert!(x.iter().all(|v| v.abs() <= 1.0));
    }
}
