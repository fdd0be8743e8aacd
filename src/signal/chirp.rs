//! Chirp waveforms: the localization chirp and the command chirps.
//!
//! Input: a band and a duration (a linear up-chirp, as the reference `10ms_template.wav`:
//! `sin(2π(f0·t + ½·k·t²))`, k = (f1 − f0)/T, sampled at t = n/Fs from n = 0), or recorded
//! template samples. Output: the sampled waveform, normalised to a peak of 1, and its
//! band-limited continuous-time value at any instant (what a speaker's DAC emits), which the
//! simulator uses for exact fractional delays.

use std::f64::consts::PI;

/// Half-width, in samples, of the windowed-sinc kernel used for band-limited interpolation.
const SINC_HALF_WIDTH: i64 = 24;
/// Kaiser window shape for the interpolation kernel (about -80 dB side lobes).
const KAISER_BETA: f64 = 8.0;

#[derive(Debug, Clone)]
pub struct Chirp {
    samples: Vec<f32>,
    fs: f64,
    start_hz: f64,
    end_hz: f64,
}

impl Chirp {
    /// A linear up-chirp from `start_hz` to `end_hz` lasting `duration_s`, sampled at `fs`.
    pub fn linear(start_hz: f64, end_hz: f64, duration_s: f64, fs: f64) -> Chirp {
        let n = (duration_s * fs).round() as usize;
        let k = (end_hz - start_hz) / duration_s;
        let samples = (0..n)
            .map(|i| {
                let t = i as f64 / fs;
                (2.0 * PI * (start_hz * t + 0.5 * k * t * t)).sin() as f32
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

    /// The localization chirp a configuration describes: its template when one is loaded,
    /// otherwise the synthetic linear chirp.
    pub fn localization(config: &crate::config::Config) -> Chirp {
        let c = &config.chirp;
        c.template
            .as_deref()
            .and_then(|t| Chirp::from_samples(t, config.fs(), c.start_hz, c.end_hz))
            .unwrap_or_else(|| Chirp::linear(c.start_hz, c.end_hz, c.duration_s, config.fs()))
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
        let mut acc = 0.0;
        for n in first..=last {
            acc += f64::from(self.samples[n as usize]) * interpolation_kernel(x - n as f64);
        }
        acc
    }
}

/// Kaiser-windowed sinc, zero beyond `SINC_HALF_WIDTH` samples.
fn interpolation_kernel(d: f64) -> f64 {
    let half = SINC_HALF_WIDTH as f64;
    if d.abs() >= half {
        return 0.0;
    }
    let sinc = if d.abs() < 1e-12 {
        1.0
    } else {
        (PI * d).sin() / (PI * d)
    };
    let r = d / half;
    sinc * bessel_i0(KAISER_BETA * (1.0 - r * r).sqrt()) / bessel_i0(KAISER_BETA)
}

/// Modified Bessel function of the first kind, order 0 (power series).
fn bessel_i0(x: f64) -> f64 {
    let mut sum = 1.0;
    let mut term = 1.0;
    let q = x * x / 4.0;
    for k in 1..40 {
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
    fn linear_chirp_matches_the_reference_formula() {
        let c = Chirp::linear(4500.0, 8500.0, 0.010, 48000.0);
        assert_eq!(c.len(), 480);
        assert_eq!(c.samples()[0], 0.0);
        // Sample 1 of the reference template is 18203/32767.
        assert!((c.samples()[1] - 18203.0 / 32767.0).abs() < 1e-3, "{}", c.samples()[1]);
    }

    #[test]
    fn value_at_reproduces_samples_and_interpolates() {
        let c = Chirp::linear(4500.0, 8500.0, 0.010, 48000.0);
        for n in [40usize, 200, 300] {
            let t = n as f64 / 48000.0;
            assert!((c.value_at(t) - f64::from(c.samples()[n])).abs() < 1e-9);
        }
        // Half-way between samples, the band-limited value is close to the analytic chirp
        // (which is itself band-limited to 8.5 kHz away from the ends).
        let t = 240.5 / 48000.0;
        let k = 4000.0 / 0.010;
        let exact = (2.0 * PI * (4500.0 * t + 0.5 * k * t * t)).sin();
        assert!((c.value_at(t) - exact).abs() < 2e-3, "{} vs {exact}", c.value_at(t));
        assert_eq!(c.value_at(-1.0), 0.0);
        assert_eq!(c.value_at(1.0), 0.0);
    }

    #[test]
    fn from_samples_normalises_and_refuses_silence() {
        let c = Chirp::from_samples(&[0.0, 0.5, -0.25], 48000.0, 1.0, 2.0).unwrap();
        assert_eq!(c.samples(), &[0.0, 1.0, -0.5]);
        assert!(Chirp::from_samples(&[0.0; 8], 48000.0, 1.0, 2.0).is_none());
    }
}
