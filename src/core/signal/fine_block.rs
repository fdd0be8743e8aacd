//! Fine block: a recording → its full-rate analytic correlation with the chirp over a block of
//! consecutive lags, and that correlation's value and slope at any fractional lag in the block.
//!
//! Input: a mono recording and the block's first lag (the recording sample where the
//! template's first sample lands; samples outside the recording count as zero).
//! Output: at baseband, F̃(d) = e^{-iω_c·(d − first lag)}·F(d) and dF̃/dd at fractional lags d,
//! where F(d) = Σ_n x[n]·conj(b(n − d)), b is the template's exact analytic signal weighted to
//! a band ([`FineBlock::new`]; or a given complex template, [`FineBlock::with_template`]) and
//! ω_c the band's centre (see
//! [`super::matched_filter::MatchedFilter::band_kernel_at`], which is F̃ for one unit path, up
//! to that path's phase). The refinement works at baseband throughout: no carrier to evaluate.
//!
//! How: one FFT correlation for the whole block (plans, the template's spectrum and every
//! buffer are made when it is planned), then the block is shifted down by the chirp band's
//! centre. There it spans a few kHz of a 48 kHz grid — some tenfold oversampled — so a
//! polynomial through eight neighbouring lags interpolates it to better than 10⁻⁵ of its peak
//! (the refinement's least squares need that: an interpolation error biases their optimum); the
//! slope is the polynomial's.

use std::sync::Arc;

use num_complex::{Complex32, Complex64};
use rustfft::{Fft, FftPlanner};

pub struct FineBlock {
    forward: Arc<dyn Fft<f32>>,
    inverse: Arc<dyn Fft<f32>>,
    /// conj(FFT of b) (= 2·conj(T)·w for a real template's spectrum T and the weight w),
    /// scaled by 1/fft_len.
    template_spectrum: Vec<Complex32>,
    buffer: Vec<Complex32>,
    scratch: Vec<Complex32>,
    /// e^{-iωl} for each lag l of the block.
    demodulation: Vec<Complex64>,
    /// The block at baseband: F(first_lag + l)·e^{-iωl}.
    baseband: Vec<Complex64>,
    first_lag: i64,
}

impl FineBlock {
    /// Plans a block of `lags` lags for `template` (real), correlated as its exact analytic
    /// signal weighted by `band_weight` (of signed frequency, cycles per sample; 0 for
    /// negative ones), the band centred on `omega` radians per sample.
    pub fn new(template: &[f32], band_weight: &dyn Fn(f64) -> f32, omega: f64, lags: usize) -> FineBlock {
        let fft_len = (lags + template.len() + 2 * LEAD).next_power_of_two();
        let mut spectrum: Vec<Complex32> = template.iter().map(|&t| Complex32::new(t, 0.0)).collect();
        spectrum.resize(fft_len, Complex32::new(0.0, 0.0));
        FineBlock::with_spectrum(
            spectrum,
            |k, v| v * (2.0 * band_weight(signed_frequency(k, fft_len))),
            omega,
            lags,
        )
    }

    /// Plans a block of `lags` lags correlated with a given complex template (a truncated
    /// analytic signal: it does not ring beyond its ends).
    pub fn with_template(template: &[Complex32], omega: f64, lags: usize) -> FineBlock {
        let fft_len = (lags + template.len() + 2 * LEAD).next_power_of_two();
        let mut spectrum = template.to_vec();
        spectrum.resize(fft_len, Complex32::new(0.0, 0.0));
        FineBlock::with_spectrum(spectrum, |_, v| v, omega, lags)
    }

    /// The block for a template zero-padded to the FFT length, its spectrum shaped by
    /// `weight` (bin, value).
    fn with_spectrum(
        mut template_spectrum: Vec<Complex32>,
        weight: impl Fn(usize, Complex32) -> Complex32,
        omega: f64,
        lags: usize,
    ) -> FineBlock {
        let fft_len = template_spectrum.len();
        let mut planner = FftPlanner::<f32>::new();
        let forward = planner.plan_fft_forward(fft_len);
        let inverse = planner.plan_fft_inverse(fft_len);
        let scratch_len = forward.get_inplace_scratch_len().max(inverse.get_inplace_scratch_len());
        let mut scratch = vec![Complex32::new(0.0, 0.0); scratch_len];
        forward.process_with_scratch(&mut template_spectrum, &mut scratch);
        let scale = 1.0 / fft_len as f32;
        for (k, v) in template_spectrum.iter_mut().enumerate() {
            *v = weight(k, *v).conj() * scale;
        }
        FineBlock {
            forward,
            inverse,
            template_spectrum,
            buffer: vec![Complex32::new(0.0, 0.0); fft_len],
            scratch,
            demodulation: (0..lags)
                .map(|l| Complex64::from_polar(1.0, -omega * l as f64))
                .collect(),
            baseband: vec![Complex64::new(0.0, 0.0); lags],
            first_lag: 0,
        }
    }

    /// Correlates `x` at lags `first_lag .. first_lag + lags()`.
    pub fn compute(&mut self, x: &[f32], first_lag: i64) {
        self.first_lag = first_lag;
        // The weighted template rings a little before its start and after its end.
        let first_lag = first_lag - LEAD as i64;
        let zero = Complex32::new(0.0, 0.0);
        self.buffer.fill(zero);
        let lo = (-first_lag).max(0) as usize;
        let hi = (x.len() as i64 - first_lag).clamp(0, self.buffer.len() as i64) as usize;
        if lo < hi {
            let xs = &x[(first_lag + lo as i64) as usize..(first_lag + hi as i64) as usize];
            for (slot, v) in self.buffer[lo..hi].iter_mut().zip(xs) {
                *slot = Complex32::new(*v, 0.0);
            }
        }
        self.forward.process_with_scratch(&mut self.buffer, &mut self.scratch);
        for (b, t) in self.buffer.iter_mut().zip(&self.template_spectrum) {
            *b *= *t;
        }
        self.inverse.process_with_scratch(&mut self.buffer, &mut self.scratch);
        for ((g, b), e) in self
            .baseband
            .iter_mut()
            .zip(&self.buffer[LEAD..])
            .zip(&self.demodulation)
        {
            *g = Complex64::new(f64::from(b.re), f64::from(b.im)) * e;
        }
    }

    /// F̃ at the block's integer lags, from its first.
    pub fn values(&self) -> &[Complex64] {
        &self.baseband
    }

    /// F̃(`lag`) at a fractional lag: [`FineBlock::at`] without the slope, for half the work.
    pub fn value_at(&self, lag: f64) -> Option<Complex64> {
        let (i, u) = self.position(lag)?;
        Some(self.interpolate(i, &value_weights(u)))
    }

    /// F̃(`lag` + n) for n in `0..out.len()` (`None` outside the block): whole-sample steps keep
    /// the interpolation weights, so they are computed once.
    pub fn values_along(&self, lag: f64, out: &mut [Option<Complex64>]) {
        let t = lag - self.first_lag as f64;
        out.fill(None);
        if !(t.is_finite() && t.abs() < 1e12) {
            return;
        }
        let whole = t.floor();
        let weights = value_weights(t - whole);
        let last = (self.baseband.len() - (TAPS - BEFORE)) as i64;
        for (n, slot) in out.iter_mut().enumerate() {
            let i = whole as i64 + n as i64;
            if (BEFORE as i64..last).contains(&i) {
                *slot = Some(self.interpolate(i as usize, &weights));
            }
        }
    }

    /// Σ_k weights[k]·F̃(i − BEFORE + k).
    fn interpolate(&self, i: usize, weights: &[f64; TAPS]) -> Complex64 {
        let g = &self.baseband[i - BEFORE..i - BEFORE + TAPS];
        g.iter().zip(weights).map(|(v, w)| v * w).sum()
    }

    /// The whole lag before a fractional `lag` (from the block's first) and the fraction;
    /// `None` unless the interpolator's lags around it are inside the block.
    fn position(&self, lag: f64) -> Option<(usize, f64)> {
        let t = lag - self.first_lag as f64;
        let last = self.baseband.len() as f64 - (TAPS - BEFORE) as f64;
        if !(t >= BEFORE as f64 && t < last) {
            return None;
        }
        // t >= 0, so truncation is the floor.
        let i = t as usize;
        Some((i, t - i as f64))
    }

    /// F̃(`lag`) and dF̃/d`lag` at a fractional lag; `None` unless the interpolator's lags
    /// around it are inside the block.
    pub fn at(&self, lag: f64) -> Option<(Complex64, Complex64)> {
        let (i, u) = self.position(lag)?;
        // Lagrange weights through lags i - BEFORE ..= i + TAPS - 1 - BEFORE and their
        // derivatives, from prefix and suffix products of (u - node) and their derivatives.
        let node = |m: usize| m as f64 - BEFORE as f64;
        let mut prefix = [(1.0f64, 0.0f64); TAPS + 1];
        let mut suffix = [(1.0f64, 0.0f64); TAPS + 1];
        for m in 0..TAPS {
            let (p, dp) = prefix[m];
            let f = u - node(m);
            prefix[m + 1] = (p * f, dp * f + p);
            let back = TAPS - 1 - m;
            let (q, dq) = suffix[back + 1];
            let f = u - node(back);
            suffix[back] = (q * f, dq * f + q);
        }
        let g = &self.baseband[i - BEFORE..i - BEFORE + TAPS];
        let (mut value, mut slope) = (Complex64::new(0.0, 0.0), Complex64::new(0.0, 0.0));
        for (k, v) in g.iter().enumerate() {
            let (p, dp) = prefix[k];
            let (q, dq) = suffix[k + 1];
            value += v * (p * q * LAGRANGE_SCALE[k]);
            slope += v * ((dp * q + p * dq) * LAGRANGE_SCALE[k]);
        }
        Some((value, slope))
    }
}

/// Lagrange weights at fraction `u` through the nodes −BEFORE ..= TAPS − 1 − BEFORE, from
/// prefix and suffix products of (u − node).
fn value_weights(u: f64) -> [f64; TAPS] {
    let node = |m: usize| m as f64 - BEFORE as f64;
    let mut prefix = [1.0f64; TAPS + 1];
    let mut suffix = [1.0f64; TAPS + 1];
    for m in 0..TAPS {
        prefix[m + 1] = prefix[m] * (u - node(m));
        let back = TAPS - 1 - m;
        suffix[back] = suffix[back + 1] * (u - node(back));
    }
    std::array::from_fn(|k| prefix[k] * suffix[k + 1] * LAGRANGE_SCALE[k])
}

/// Bin `k` of an `n`-point FFT as a signed frequency (cycles per sample).
pub fn signed_frequency(k: usize, n: usize) -> f64 {
    let k = if k < n / 2 { k as f64 } else { k as f64 - n as f64 };
    k / n as f64
}

/// Samples correlated before the block's first lag and after its last one's template, where
/// the band-weighted template rings.
const LEAD: usize = 96;
/// Lags the interpolator reads, and how many of them precede the interpolated point.
const TAPS: usize = 8;
const BEFORE: usize = 3;
/// 1 / Π_{m≠k} (k − m): the Lagrange denominators for nodes 0..TAPS.
const LAGRANGE_SCALE: [f64; TAPS] = {
    let mut scale = [0.0; TAPS];
    let mut k = 0;
    while k < TAPS {
        let mut d = 1i64;
        let mut m = 0;
        while m < TAPS {
            if m != k {
                d *= k as i64 - m as i64;
            }
            m += 1;
        }
        scale[k] = 1.0 / d as f64;
        k += 1;
    }
    scale
};

#[cfg(test)]
mod tests {
    use super::FineBlock;
    use crate::core::signal::chirp::Chirp;
    use crate::core::signal::matched_filter::MatchedFilter;
    use num_complex::{Complex32, Complex64};
    use rand::{Rng, SeedableRng};
    use std::f64::consts::PI;

    /// Naive oracle: the band-weighted analytic template by direct DFTs on a long grid, and the
    /// correlation of `x` with it at `lag`, summed over the template and its ringing.
    fn naive_correlation(x: &[f32], b: &[(i64, Complex64)], lag: i64) -> Complex64 {
        b.iter()
            .filter_map(|&(n, v)| {
                usize::try_from(lag + n)
                    .ok()
                    .and_then(|i| x.get(i))
                    .map(|x| f64::from(*x) * v.conj())
            })
            .sum()
    }

    #[test]
    fn integer_lags_match_a_naive_correlation_on_seeded_random_input() {
        let chirp = Chirp::localization(&crate::config::Config::default().setup());
        let t = chirp.samples();
        let fs = 48000.0;
        // A raised-cosine band, as the refinement's.
        let weight = |cycles: f64| {
            let outside = (4000.0 - cycles * fs).max(cycles * fs - 9000.0);
            if cycles <= 0.0 || outside >= 2000.0 {
                0.0
            } else if outside <= 0.0 {
                1.0
            } else {
                (0.5 + 0.5 * (PI * outside / 2000.0).cos()) as f32
            }
        };
        let big = 4096usize;
        let spectrum: Vec<Complex64> = (0..big)
            .map(|k| {
                let signed = super::signed_frequency(k, big);
                let tk: Complex64 = t
                    .iter()
                    .enumerate()
                    .map(|(m, v)| Complex64::from_polar(f64::from(*v), -2.0 * PI * signed * m as f64))
                    .sum();
                tk * 2.0 * f64::from(weight(signed))
            })
            .collect();
        let b: Vec<(i64, Complex64)> = (-(super::LEAD as i64)..(t.len() + super::LEAD) as i64)
            .map(|n| {
                let v: Complex64 = spectrum
                    .iter()
                    .enumerate()
                    .map(|(k, s)| {
                        s * Complex64::from_polar(1.0 / big as f64, 2.0 * PI * k as f64 * n as f64 / big as f64)
                    })
                    .sum();
                (n, v)
            })
            .collect();
        let omega = 2.0 * PI * 6500.0 / fs;
        let mut block = FineBlock::new(t, &weight, omega, 300);
        for seed in 0..2u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let x: Vec<f32> = (0..3000).map(|_| rng.gen_range(-1.0..1.0)).collect();
            // One block inside the recording, one over each of its ends.
            for first_lag in [1200, -150, 2800] {
                block.compute(&x, first_lag);
                let lags: Vec<i64> = (first_lag + 3..first_lag + 295).step_by(7).collect();
                let naive: Vec<Complex64> = lags.iter().map(|&l| naive_correlation(&x, &b, l)).collect();
                let scale = naive.iter().fold(0.0f64, |m, v| m.max(v.norm()));
                for (lag, n) in lags.iter().zip(&naive) {
                    let (value, _) = block.at(*lag as f64).unwrap();
                    let value = value * Complex64::from_polar(1.0, omega * (lag - first_lag) as f64);
                    assert!(
                        (value - n).norm() < 1e-4 * scale,
                        "seed {seed} lag {lag}: {value} vs {n}"
                    );
                }
            }
        }
    }

    #[test]
    fn values_along_whole_steps_are_the_values_at_them() {
        let chirp = Chirp::localization(&crate::config::Config::default().setup());
        let mf = MatchedFilter::new(&chirp, 6000);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let x: Vec<f32> = (0..3000).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut block = mf.fine_block(100);
        block.compute(&x, 1000);
        let mut along = vec![None; 30];
        // From before the block's start to beyond its end: the ends must be None.
        for lag in [990.37, 1040.0, 1081.71] {
            block.values_along(lag, &mut along);
            for (n, v) in along.iter().enumerate() {
                // Equal but for the rounding of lag + n.
                match (*v, block.value_at(lag + n as f64)) {
                    (Some(a), Some(b)) => assert!((a - b).norm() <= 1e-9 * b.norm().max(1.0), "{lag} + {n}"),
                    (a, b) => assert_eq!(a, b, "{lag} + {n}"),
                }
            }
        }
        assert!(along.first().unwrap().is_some() && along.last().unwrap().is_none());
    }

    #[test]
    fn fractional_lags_follow_the_path_kernel() {
        let chirp = Chirp::localization(&crate::config::Config::default().setup());
        let mf = MatchedFilter::new(&chirp, 6000);
        let d = 1000.37;
        let x: Vec<f32> = (0..2000)
            .map(|n| chirp.value_at((n as f64 - d) / 48000.0) as f32)
            .collect();
        let mut block = mf.fine_block(300);
        block.compute(&x, 880);
        let peak = f64::from(mf.kernel_peak());
        let slope_scale = f64::from(
            mf.band_kernel_slope_at(0.0)
                .norm()
                .max(mf.band_kernel_slope_at(2.0).norm()),
        );
        // The unit path's phase at baseband, referred to the block's first lag.
        let omega = 2.0 * PI * chirp.centre_hz() / 48000.0;
        let phase = Complex64::from_polar(1.0, -omega * (d - 880.0));
        let (mut worst_value, mut worst_slope) = (0.0f64, 0.0f64);
        for step in 0..1900 {
            let lag = 905.0 + step as f64 * 0.137;
            let (value, slope) = block.at(lag).unwrap();
            let k = phase * widen(mf.band_kernel_at(lag - d));
            let ks = phase * widen(mf.band_kernel_slope_at(lag - d));
            worst_value = worst_value.max((value - k).norm() / peak);
            worst_slope = worst_slope.max((slope - ks).norm() / slope_scale);
        }
        assert!(worst_value < 1e-4, "value off by {worst_value} of the peak");
        assert!(worst_slope < 1e-4, "slope off by {worst_slope} of its peak");
        assert!(block.at(882.5).is_none() && block.at(1175.5).is_none() && block.at(f64::NAN).is_none());
    }

    fn widen(v: Complex32) -> Complex64 {
        Complex64::new(v.re.into(), v.im.into())
    }
}
