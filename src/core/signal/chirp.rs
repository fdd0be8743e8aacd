//! Chirp waveforms: the localization chirp and the command chirps.
//!
//! Input: a band, a duration and a [`Sweep`], or recorded template samples. The reference
//! `10ms_template.wav` is an *exponential* sweep built sample by sample (Audacity's
//! "logarithmic" chirp): sample n is sin(φ[n]) with φ[0] = 0 and φ[n+1] = φ[n] + 2π·f[n]/Fs,
//! f[n] = f0·(f1/f0)^(n/N), N samples in all — it matches that file to within its 9-LSB dither.
//! A linear sweep accumulates f[n] = f0 + (f1 − f0)·n/N the same way. Output: the sampled waveform, normalised to a peak of 1, and its
//! band-limited continuous-time value at any instant (what a speaker's DAC emits), which the
//! simulator uses for exact fractional delays.

use crate::core::setup::Setup;
use std::f64::consts::PI;

/// Half-width, in samples, of the windowed-sinc kernel used for band-limited interpolation.
const SINC_HALF_WIDTH: i64 = 24;
/// Kaiser window shape for the interpolation kernel (about -80 dB side lobes).
const KAISER_BETA: f64 = 8.0;

/// How the instantaneous frequency moves from the start to the end of the band.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sweep {
    /// Constant ratio per sample (the reference transmitter files).
    Exponential,
    /// Constant step per sample.
    Linear,
}

#[derive(Debug, Clone)]
pub struct Chirp {
    samples: Vec<f32>,
    fs: f64,
    start_hz: f64,
    end_hz: f64,
}

impl Chirp {
    /// A chirp from `start_hz` to `end_hz` lasting `duration_s`, sampled at `fs`, its phase
    /// accumulated sample by sample.
    pub fn sweep(sweep: Sweep, start_hz: f64, end_hz: f64, duration_s: f64, fs: f64) -> Chirp {
        let n = (duration_s * fs).round() as usize;
        let mut phase = 0.0f64;
        let samples = (0..n)
            .map(|i| {
                let progress = i as f64 / n as f64;
                let f = match sweep {
                    Sweep::Exponential => start_hz * (end_hz / start_hz).powf(progress),
                    Sweep::Linear => start_hz + (end_hz - start_hz) * progress,
                };
                let value = phase.sin() as f32;
                phase += 2.0 * PI * f / fs;
                value
            })
            .collect();
        Chirp {
            samples,
            fs,
            start_hz,
            end_hz,
        }
    }

    /// A recorded template occupying the band `start_hz..end_hz`, normalised to a peak of 1.
    /// Returns `None` for an all-zero template.
    pub fn from_samples(samples: &[f32], fs: f64, start_hz: f64, end_hz: f64) -> Option<Chirp> {
        let peak = samples.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        if !(peak > 0.0 && peak.is_finite()) {
            return None;
        }
        let samples = samples.iter().map(|v| v / peak).collect();
        Some(Chirp {
            samples,
            fs,
            start_hz,
            end_hz,
        })
    }

    /// A received pulse (a pulse calibration's) in the band `start_hz..end_hz`, its amplitude
    /// kept: it is scaled to the template's energy in the band, which the refinement's noise
    /// and thresholds are set in. `None` for an all-zero or non-finite pulse.
    pub fn received(samples: &[f32], fs: f64, start_hz: f64, end_hz: f64) -> Option<Chirp> {
        let usable = samples.iter().all(|v| v.is_finite()) && samples.iter().any(|&v| v != 0.0);
        usable.then(|| Chirp {
            samples: samples.to_vec(),
            fs,
            start_hz,
            end_hz,
        })
    }

    /// The localization chirp a configuration describes: its template when one is loaded,
    /// otherwise the synthetic linear chirp.
    pub fn localization(setup: &Setup) -> Chirp {
        let c = &setup.chirp;
        c.template
            .as_deref()
            .and_then(|t| Chirp::from_samples(t, setup.fs(), c.start_hz, c.end_hz))
            .unwrap_or_else(|| Chirp::sweep(c.sweep, c.start_hz, c.end_hz, c.duration_s, setup.fs()))
    }

    pub fn samples(&self) -> &[f32] {
        &self.samples
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    pub fn sample_rate(&self) -> f64 {
        self.fs
    }

    /// (start, end) of the band in Hz.
    pub fn band_hz(&self) -> (f64, f64) {
        (self.start_hz, self.end_hz)
    }

    pub fn centre_hz(&self) -> f64 {
        0.5 * (self.start_hz + self.end_hz)
    }

    pub fn duration_s(&self) -> f64 {
        self.samples.len() as f64 / self.fs
    }

    /// The band-limited waveform at time `t` seconds after its first sample: Kaiser-windowed
    /// sinc interpolation of the samples, as a DAC reconstructs them. Zero far outside.
    pub fn value_at(&self, t: f64) -> f64 {
        let x = t * self.fs;
        let centre = x.floor() as i64;
        let first = (centre - SINC_HALF_WIDTH + 1).max(0);
        let last = (centre + SINC_HALF_WIDTH).min(self.samples.len() as i64 - 1);
        // Every tap's sinc has the same sine up to sign: sin(pi (x - n)) = (-1)^(centre - n)
        // sin(pi frac). One sine and one I0(beta) per call, not one per tap: the simulator's
        // oracles and the tests that render through this run much faster, under qemu above all.
        let frac = x - centre as f64;
        let sin_frac = (PI * frac).sin();
        let window_norm = 1.0 / bessel_i0(KAISER_BETA);
        let mut acc = 0.0;
        for n in first..=last {
            let sin_pi_d = if (centre - n) % 2 == 0 { sin_frac } else { -sin_frac };
            acc += f64::from(self.samples[n as usize]) * interpolation_kernel(x - n as f64, sin_pi_d) * window_norm;
        }
        acc
    }
}

/// Kaiser-windowed sinc at `d` samples, given sin(pi d), without the window's 1 / I0(beta); zero
/// beyond `SINC_HALF_WIDTH` samples.
fn interpolation_kernel(d: f64, sin_pi_d: f64) -> f64 {
    let half = SINC_HALF_WIDTH as f64;
    if d.abs() >= half {
        return 0.0;
    }
    let sinc = if d.abs() < 1e-12 { 1.0 } else { sin_pi_d / (PI * d) };
    let r = d / half;
    sinc * bessel_i0(KAISER_BETA * (1.0 - r * r).sqrt())
}

/// Modified Bessel function of the first kind, order 0 (power series), for Kaiser windows.
pub(super) fn bessel_i0(x: f64) -> f64 {
    let mut sum = 1.0;
    let mut term = 1.0;
    let q = x * x / 4.0;
    for k in 1..60 {
        term *= q / (k * k) as f64;
        sum += term;
        if term < sum * 1e-16 {
            break;
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exponential_sweep_starts_like_the_reference_template() {
        let c = Chirp::sweep(Sweep::Exponential, 4500.0, 8500.0, 0.010, 48000.0);
        assert_eq!(c.len(), 480);
        assert_eq!(c.samples()[0], 0.0);
        // The reference template's first samples: 1, 18203, 30286, 32121 (of 32768).
        for (n, v) in [(1, 18203.0), (2, 30286.0), (3, 32121.0)] {
            assert!((c.samples()[n] - v / 32768.0).abs() < 1e-3, "{n}: {}", c.samples()[n]);
        }
    }

    #[test]
    fn sweeps_end_at_their_end_frequency() {
        // Zero crossings over the last 2 ms give the final frequency of each sweep.
        for sweep in [Sweep::Exponential, Sweep::Linear] {
            let c = Chirp::sweep(sweep, 4500.0, 8500.0, 0.010, 48000.0);
            let tail = &c.samples()[384..];
            let crossings = tail.windows(2).filter(|w| (w[0] < 0.0) != (w[1] < 0.0)).count();
            let f = crossings as f64 / 2.0 / (tail.len() as f64 / 48000.0);
            assert!((7900.0..8700.0).contains(&f), "{sweep:?}: {f}");
        }
    }

    #[test]
    fn value_at_reproduces_samples_and_interpolates() {
        let c = Chirp::sweep(Sweep::Linear, 4500.0, 8500.0, 0.010, 48000.0);
        for n in [40usize, 200, 300] {
            let t = n as f64 / 48000.0;
            assert!((c.value_at(t) - f64::from(c.samples()[n])).abs() < 1e-9);
        }
        // Half-way between samples it is the ideal band-limited value (a plain sinc sum over
        // every sample) to within the window's truncation.
        let x = 240.5;
        let ideal: f64 = c
            .samples()
            .iter()
            .enumerate()
            .map(|(n, &v)| f64::from(v) * (PI * (x - n as f64)).sin() / (PI * (x - n as f64)))
            .sum();
        assert!(
            (c.value_at(x / 48000.0) - ideal).abs() < 5e-3,
            "{} vs {ideal}",
            c.value_at(x / 48000.0)
        );
        assert_eq!(c.value_at(-1.0), 0.0);
        assert_eq!(c.value_at(1.0), 0.0);
    }

    #[test]
    fn from_samples_normalises_and_refuses_silence() {
        let c = Chirp::from_samples(&[0.0, 0.5, -0.25], 48000.0, 1.0, 2.0).unwrap();
        assert_eq!(c.samples(), &[0.0, 1.0, -0.5]);
        assert!(Chirp::from_samples(&[0.0; 8], 48000.0, 1.0, 2.0).is_none());
    }

    /// The kernel as first written, one sine and two Bessel series per tap: the oracle of the
    /// shared-sine `value_at`.
    fn naive_value_at(chirp: &Chirp, t: f64) -> f64 {
        let x = t * chirp.fs;
        let centre = x.floor() as i64;
        let half = SINC_HALF_WIDTH as f64;
        (centre - SINC_HALF_WIDTH + 1..=centre + SINC_HALF_WIDTH)
            .filter(|n| *n >= 0 && *n < chirp.samples.len() as i64)
            .map(|n| {
                let d = x - n as f64;
                let sinc = if d.abs() < 1e-12 {
                    1.0
                } else {
                    (PI * d).sin() / (PI * d)
                };
                let r = d / half;
                let kernel = sinc * bessel_i0(KAISER_BETA * (1.0 - r * r).sqrt()) / bessel_i0(KAISER_BETA);
                f64::from(chirp.samples[n as usize]) * if d.abs() >= half { 0.0 } else { kernel }
            })
            .sum()
    }

    #[test]
    fn value_at_matches_the_per_tap_kernel_on_seeded_random_times() {
        use rand::{Rng, SeedableRng};
        let chirp = Chirp::sweep(Sweep::Exponential, 4500.0, 8500.0, 0.010, 48000.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut times: Vec<f64> = (0..2000).map(|_| rng.gen_range(-0.002..0.012)).collect();
        // Whole samples (the sinc's 0/0 point) and the support's edges.
        times.extend([0.0, 1.0 / 48000.0, 240.0 / 48000.0, -24.0 / 48000.0, 503.0 / 48000.0]);
        for t in times {
            let (fast, naive) = (chirp.value_at(t), naive_value_at(&chirp, t));
            assert!((fast - naive).abs() < 1e-12, "t = {t}: {fast} against {naive}");
        }
    }
}
