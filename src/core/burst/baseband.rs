//! The burst band at complex baseband: mixed down by the band's centre, low-pass filtered and
//! decimated in one pass.
//!
//! Input: recording samples and the first sample of the stretch wanted. Output: `re`/`im`, the
//! decimated complex baseband; output `m` is the filter over samples `first + m D ..` (`D` the
//! decimation, `taps` long), so it stands for the instant `first + m D + (taps - 1) / 2`.
//!
//! The mixer is folded into the filter: output `m` is `e^{-jω(first + mD)} Σ_k g[k] x[first +
//! mD + k]` with `g[k] = h[k] e^{-jωk}` planned once, so only the outputs kept are computed and
//! the rotation `e^{-jωD}` steps from one to the next; the test checks it against mixing every
//! sample and filtering every sample.

use std::f64::consts::{PI, TAU};

use super::BurstLayout;

/// The decimated rate must exceed the band's width by this factor (room for the transition).
const RATE_OVER_BAND: f64 = 1.7;
/// Hamming-windowed sinc: taps = this x fs / transition width, for ~53 dB of stop band.
const TAPS_PER_TRANSITION: f64 = 3.3;

pub struct Baseband {
    decimation: usize,
    taps_re: Vec<f32>,
    taps_im: Vec<f32>,
    omega: f64,
    pub re: Vec<f32>,
    pub im: Vec<f32>,
}

impl Baseband {
    /// Planned for at most `max_outputs` outputs per [`convert`](Self::convert).
    pub fn new(layout: &BurstLayout, max_outputs: usize) -> Baseband {
        let width = layout.end_hz - layout.start_hz;
        let decimation = ((layout.fs / (RATE_OVER_BAND * width)).floor() as usize).max(1);
        let fs_baseband = layout.fs / decimation as f64;
        // Pass |f| <= width / 2; what lies beyond fs_baseband - width / 2 would alias into it.
        let transition = (fs_baseband - width).max(1.0);
        let taps = ((TAPS_PER_TRANSITION * layout.fs / transition).ceil() as usize).div_ceil(8) * 8;
        let cutoff = 0.5 * fs_baseband / layout.fs;
        let middle = (taps - 1) as f64 / 2.0;
        let prototype: Vec<f64> = (0..taps)
            .map(|k| {
                let x = k as f64 - middle;
                let sinc = if x == 0.0 {
                    2.0 * cutoff
                } else {
                    (TAU * cutoff * x).sin() / (PI * x)
                };
                sinc * (0.54 - 0.46 * (TAU * k as f64 / (taps - 1) as f64).cos())
            })
            .collect();
        let gain: f64 = prototype.iter().sum();
        let omega = TAU * layout.centre_hz() / layout.fs;
        let (taps_re, taps_im) = prototype
            .iter()
            .enumerate()
            .map(|(k, h)| {
                let (s, c) = (omega * k as f64).sin_cos();
                ((h / gain * c) as f32, (-h / gain * s) as f32)
            })
            .unzip();
        Baseband {
            decimation,
            taps_re,
            taps_im,
            omega,
            re: Vec::with_capacity(max_outputs),
            im: Vec::with_capacity(max_outputs),
        }
    }

    pub fn decimation(&self) -> usize {
        self.decimation
    }

    pub fn taps(&self) -> usize {
        self.taps_re.len()
    }

    /// Converts `outputs` outputs from `samples[first..]` (fewer when the samples end first).
    pub fn convert(&mut self, samples: &[f32], first: usize, outputs: usize) {
        self.re.clear();
        self.im.clear();
        let available = samples.len().saturating_sub(first + self.taps()) / self.decimation;
        let outputs = outputs.min(available + usize::from(samples.len() >= first + self.taps()));
        let (mut rot_im, mut rot_re) = (-(self.omega * first as f64 % TAU)).sin_cos();
        let (step_im, step_re) = (-(self.omega * self.decimation as f64 % TAU)).sin_cos();
        for m in 0..outputs {
            let start = first + m * self.decimation;
            let x = &samples[start..start + self.taps()];
            let (a, b) = dot2(x, &self.taps_re, &self.taps_im);
            let (a, b) = (f64::from(a), f64::from(b));
            self.re.push((a * rot_re - b * rot_im) as f32);
            self.im.push((a * rot_im + b * rot_re) as f32);
            (rot_re, rot_im) = (rot_re * step_re - rot_im * step_im, rot_re * step_im + rot_im * step_re);
        }
    }
}

/// `(Σ x[i] a[i], Σ x[i] b[i])` in eight independent lanes each (so that the compiler can
/// vectorise it); the slices are as long as `x` or longer.
pub fn dot2(x: &[f32], a: &[f32], b: &[f32]) -> (f32, f32) {
    let (mut sa, mut sb) = ([0.0f32; 8], [0.0f32; 8]);
    let (xc, ac, bc) = (x.chunks_exact(8), a.chunks_exact(8), b.chunks_exact(8));
    let mut tail = (0.0f32, 0.0f32);
    for ((x, a), b) in xc.remainder().iter().zip(ac.remainder()).zip(bc.remainder()) {
        tail = (tail.0 + x * a, tail.1 + x * b);
    }
    for ((x, a), b) in xc.zip(ac).zip(bc) {
        for i in 0..8 {
            sa[i] += x[i] * a[i];
            sb[i] += x[i] * b[i];
        }
    }
    (sa.iter().sum::<f32>() + tail.0, sb.iter().sum::<f32>() + tail.1)
}

/// `Σ (xr + j xi)[i] (hr + j hi)[i]` as (real, imaginary), in eight lanes each.
pub fn complex_dot(xr: &[f32], xi: &[f32], hr: &[f32], hi: &[f32]) -> (f32, f32) {
    let (rr, ri) = dot2(xr, hr, hi);
    let (ir, ii) = dot2(xi, hr, hi);
    (rr - ii, ri + ir)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Mix every sample, filter every sample, keep every D-th: the definition.
    fn naive(bb: &Baseband, samples: &[f32], first: usize, outputs: usize) -> Vec<(f64, f64)> {
        let mixed: Vec<(f64, f64)> = samples
            .iter()
            .enumerate()
            .map(|(n, &x)| {
                let (s, c) = (bb.omega * n as f64).sin_cos();
                (f64::from(x) * c, -f64::from(x) * s)
            })
            .collect();
        let gain_re: Vec<f64> = (0..bb.taps())
            .map(|k| {
                let (s, c) = (bb.omega * k as f64).sin_cos();
                // Undo the folded mixer: h[k] = g[k] e^{+jωk}.
                f64::from(bb.taps_re[k]) * c - f64::from(bb.taps_im[k]) * s
            })
            .collect();
        (0..outputs)
            .map(|m| {
                let start = first + m * bb.decimation;
                (0..bb.taps()).fold((0.0, 0.0), |(re, im), k| {
                    let (mr, mi) = mixed[start + k];
                    (re + gain_re[k] * mr, im + gain_re[k] * mi)
                })
            })
            .collect()
    }

    #[test]
    fn fast_path_matches_mixing_and_filtering_every_sample() {
        let setup = crate::config::Config::default().setup();
        let layout = BurstLayout::new(&setup);
        let mut bb = Baseband::new(&layout, 400);
        // 3 kHz band: 48 kHz / 9 = 5.33 kHz out, 3.3 x 48 kHz / 2.33 kHz = 68 taps, padded to 72.
        assert_eq!((bb.decimation(), bb.taps()), (9, 72));
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let samples: Vec<f32> = (0..4000).map(|_| rng.gen_range(-1.0..1.0)).collect();
        for first in [0, 1, 777] {
            bb.convert(&samples, first, 300);
            let want = naive(&bb, &samples, first, 300);
            assert_eq!(bb.re.len(), 300);
            for (m, (re, im)) in want.iter().enumerate() {
                let (got_re, got_im) = (f64::from(bb.re[m]), f64::from(bb.im[m]));
                assert!((got_re - re).abs() < 1e-5 && (got_im - im).abs() < 1e-5, "{first} {m}");
            }
        }
        // Outputs stop where the samples do.
        bb.convert(&samples, 3900, 300);
        assert_eq!(bb.re.len(), (4000 - 3900 - bb.taps()) / bb.decimation() + 1);
        bb.convert(&samples, 3990, 300);
        assert!(bb.re.is_empty());
    }

    #[test]
    fn the_band_passes_and_its_alias_is_rejected() {
        let setup = crate::config::Config::default().setup();
        let layout = BurstLayout::new(&setup);
        let mut bb = Baseband::new(&layout, 1000);
        let level = |bb: &mut Baseband, hz: f64| {
            let tone: Vec<f32> = (0..9000)
                .map(|n| (TAU * hz * n as f64 / 48000.0).cos() as f32)
                .collect();
            bb.convert(&tone, 0, 1000);
            let power: f64 = bb.re.iter().zip(&bb.im).map(|(r, i)| f64::from(r * r + i * i)).sum();
            10.0 * (power / bb.re.len() as f64 / 0.25).log10()
        };
        for hz in [8700.0, 10200.0, 11700.0] {
            assert!(level(&mut bb, hz).abs() < 0.5, "{hz}: {}", level(&mut bb, hz));
        }
        // The decimated rate (48 kHz / 9) off the centre lands on the centre; 5 kHz on the band.
        for hz in [10200.0 - 48000.0 / 9.0, 10200.0 + 48000.0 / 9.0, 5000.0] {
            assert!(level(&mut bb, hz) < -45.0, "{hz}: {}", level(&mut bb, hz));
        }
    }
}
