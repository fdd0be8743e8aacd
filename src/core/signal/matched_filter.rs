//! Matched filter: recording → correlation with the chirp, as an envelope.
//!
//! Input: a mono recording (f32, DC removed) at the chirp's sample rate.
//! Output, in two resolutions, both on the *analytic* signal so a peak is an envelope peak and
//! cannot jump between carrier fringes:
//! - [`MatchedFilter::coarse`]: the envelope of the correlation over the whole recording at a
//!   decimated rate. The recording is shifted to complex baseband around the chirp's centre,
//!   low-pass filtered and decimated (4.5–8.5 kHz at 48 kHz → 6 kHz complex), then correlated with
//!   the template treated alike, by FFT. Index m is the lag at full-rate sample m·D.
//! - The complex full-rate correlation with the analytic template over a block of a few hundred
//!   lags ([`FineBlock`], at baseband): [`MatchedFilter::arrival_block`] (the template's analytic
//!   signal cut to its length), where the arrivals stage resolves paths, and
//!   [`MatchedFilter::fine_block`] (weighted to the chirp's band), where the refinement fits
//!   them. [`MatchedFilter::kernel_row`] and [`MatchedFilter::band_kernel_at`] are what one path
//!   at a fractional delay contributes to each.
//!
//! FFT plans, the template spectrum and every buffer are made once in [`MatchedFilter::new`]
//! for a maximum recording length; processing a recording allocates nothing.

use std::f64::consts::PI;
use std::sync::Arc;

use num_complex::{Complex32, Complex64};
use rustfft::{Fft, FftPlanner};

use super::chirp::{bessel_i0, Chirp};
use super::decimator::Decimator;
use super::fine_block::{signed_frequency, FineBlock};
use super::split::SplitComplex;

/// Fine-grid oversampling of the path kernel (steps of 1/16 sample).
const KERNEL_OVERSAMPLING: usize = 16;
/// Stop-band attenuation of the decimation filter (dB).
const DECIMATION_STOPBAND_DB: f64 = 35.0;
/// The refinement's band weight: flat this far beyond the chirp's band, then rolling off over
/// the next `BAND_ROLL_OFF_HZ` (see `band_weight`).
const BAND_FLAT_MARGIN_HZ: f64 = 2500.0;
const BAND_ROLL_OFF_HZ: f64 = 3000.0;

/// The coarse stage alone: the decimated correlation envelope of a chirp, planned once. What
/// the command bank needs; [`MatchedFilter`] adds the fine kernels the arrivals and the
/// refinement read (costly to plan: most of a command bank's start-up went to them unused).
pub struct CoarseFilter {
    decimation: usize,
    max_samples: usize,
    /// The complex band-pass (baseband low-pass shifted to the chirp's centre) at every D-th sample.
    decimator: Decimator,
    forward: Arc<dyn Fft<f32>>,
    inverse: Arc<dyn Fft<f32>>,
    /// conj(FFT of the decimated template), scaled by 1/fft_len.
    template_spectrum: Vec<Complex32>,
    spectrum: Vec<Complex32>,
    scratch: Vec<Complex32>,
    envelope: Vec<f32>,
    /// The envelope's noise rms per unit white-noise rms at the input.
    noise_gain: f32,
}

impl CoarseFilter {
    /// Plans the coarse stage for recordings of up to `max_samples` samples.
    pub fn new(chirp: &Chirp, max_samples: usize) -> CoarseFilter {
        let fs = chirp.sample_rate();
        let (start, end) = chirp.band_hz();
        let bandwidth = end - start;
        let decimation = ((fs / (1.5 * bandwidth)).floor() as usize).clamp(1, 64);
        let (taps_re, taps_im) = decimation_taps(fs, chirp.centre_hz(), bandwidth, decimation);

        let template = chirp.samples();
        let template_offset = taps_re.len().div_ceil(decimation);
        let decimated_template = decimate_template(&taps_re, &taps_im, decimation, template, template_offset);
        let decimated_len = max_samples.div_ceil(decimation);
        let fft_len = (decimated_len + decimated_template.len() + 1).next_power_of_two();

        let mut planner = FftPlanner::<f32>::new();
        let forward = planner.plan_fft_forward(fft_len);
        let inverse = planner.plan_fft_inverse(fft_len);
        let mut template_spectrum = vec![Complex32::new(0.0, 0.0); fft_len];
        for (j, v) in decimated_template.iter().enumerate() {
            // Element j sits at decimated lag j - template_offset; negative lags wrap.
            let index = (j as i64 - template_offset as i64).rem_euclid(fft_len as i64) as usize;
            template_spectrum[index] = *v;
        }
        let scratch_len = forward.get_inplace_scratch_len().max(inverse.get_inplace_scratch_len());
        let mut scratch = vec![Complex32::new(0.0, 0.0); scratch_len];
        forward.process_with_scratch(&mut template_spectrum, &mut scratch);
        let scale = 1.0 / fft_len as f32;
        template_spectrum.iter_mut().for_each(|v| *v = v.conj() * scale);
        CoarseFilter {
            decimation,
            max_samples,
            decimator: Decimator::new(&taps_re, &taps_im, decimation),
            forward,
            inverse,
            template_spectrum,
            spectrum: vec![Complex32::new(0.0, 0.0); fft_len],
            scratch,
            envelope: Vec::with_capacity(decimated_len),
            noise_gain: coarse_noise_rms(&taps_re, &taps_im, decimation, &decimated_template),
        }
    }

    /// Full-rate samples per coarse envelope sample.
    pub fn decimation(&self) -> usize {
        self.decimation
    }

    pub fn max_samples(&self) -> usize {
        self.max_samples
    }

    /// Computes the coarse correlation envelope of `x` (at most `max_samples` long), then
    /// available from [`CoarseFilter::envelope`].
    pub fn coarse(&mut self, x: &[f32]) {
        let x = &x[..x.len().min(self.max_samples)];
        let n = x.len().div_ceil(self.decimation);
        self.decimator.run(x, &mut self.spectrum[..n]);
        self.spectrum[n..].fill(Complex32::new(0.0, 0.0));
        self.forward.process_with_scratch(&mut self.spectrum, &mut self.scratch);
        for (s, t) in self.spectrum.iter_mut().zip(&self.template_spectrum) {
            *s *= *t;
        }
        self.inverse.process_with_scratch(&mut self.spectrum, &mut self.scratch);
        self.envelope.clear();
        // |v| without libm's slow hypot, squared in f64, where no f32 overflows or underflows.
        self.envelope.extend(self.spectrum[..n].iter().map(|v| {
            let (re, im) = (f64::from(v.re), f64::from(v.im));
            (re * re + im * im).sqrt() as f32
        }));
    }

    /// The last coarse envelope: element m is the envelope at full-rate lag m·D.
    pub fn envelope(&self) -> &[f32] {
        &self.envelope
    }
}

pub struct MatchedFilter {
    coarse: CoarseFilter,
    /// The full-rate template, and its analytic signal cut to its length.
    template: Vec<f32>,
    analytic: Vec<Complex32>,
    /// The plain analytic kernel at baseband (the arrivals stage's) by phase: element j of
    /// phase q is at delay j + q/KERNEL_OVERSAMPLING − `kernel_reach`, so a row of whole-sample
    /// steps reads two contiguous runs (phase KERNEL_OVERSAMPLING is phase 0 a sample later).
    plain_kernel: Vec<SplitComplex>,
    /// The band-weighted kernel at baseband with its first two derivatives (per sample; the
    /// refinement's), on a 1/KERNEL_OVERSAMPLING grid, index 0 at delay `-kernel_reach`.
    band_kernel: [Vec<Complex32>; 3],
    kernel_reach: usize,
    /// Noise rms of the fine correlation per unit noise rms of the coarse envelope (white noise).
    fine_per_coarse_noise: f32,
    fs: f64,
    band_hz: (f64, f64),
    /// The chirp band's centre (radians per sample).
    centre_per_sample: f64,
}

impl MatchedFilter {
    /// Plans the filter for recordings of up to `max_samples` samples.
    pub fn new(chirp: &Chirp, max_samples: usize) -> MatchedFilter {
        let fs = chirp.sample_rate();
        let coarse = CoarseFilter::new(chirp, max_samples);
        let template = chirp.samples();
        let weight = band_weight(fs, chirp.band_hz());
        let centre = 2.0 * PI * chirp.centre_hz() / fs;
        // The arrivals stage correlates with the template's analytic signal cut to the template:
        // its paths resolve best so (`fishloc eval` with `refine_passes = 0`).
        let analytic = analytic_signal(template);
        let plain_kernel = plain_kernel(template, &analytic, centre);
        let fine_noise = analytic.iter().map(|v| v.norm_sqr()).sum::<f32>().sqrt();
        let WeightedKernel {
            tables: band_kernel,
            reach: kernel_reach,
        } = weighted_kernel(template, &weight, centre);
        MatchedFilter {
            fine_per_coarse_noise: fine_noise / coarse.noise_gain,
            coarse,
            template: template.to_vec(),
            analytic,
            plain_kernel,
            band_kernel,
            kernel_reach,
            fs,
            band_hz: chirp.band_hz(),
            centre_per_sample: 2.0 * PI * chirp.centre_hz() / fs,
        }
    }

    /// Full-rate samples per coarse envelope sample.
    pub fn decimation(&self) -> usize {
        self.coarse.decimation()
    }

    pub fn max_samples(&self) -> usize {
        self.coarse.max_samples()
    }

    /// Template length in samples.
    pub fn template_len(&self) -> usize {
        self.template.len()
    }

    /// Fine-correlation noise rms that corresponds to a coarse-envelope noise rms.
    pub fn fine_noise_from_coarse(&self, coarse_rms: f32) -> f32 {
        coarse_rms * self.fine_per_coarse_noise
    }

    /// Computes the coarse correlation envelope of `x` (at most `max_samples` long), then
    /// available from [`MatchedFilter::envelope`].
    pub fn coarse(&mut self, x: &[f32]) {
        self.coarse.coarse(x);
    }

    /// The last coarse envelope: element m is the envelope at full-rate lag m·D.
    pub fn envelope(&self) -> &[f32] {
        self.coarse.envelope()
    }

    /// The plain analytic kernel at baseband, K̃(δ) = e^{-iω_c·δ}·K(δ), at `first_delta` + i for
    /// i in `0..out.len()`: what a unit-amplitude path at δ samples contributes to an
    /// [`MatchedFilter::arrival_block`], interpolated linearly (to about 10⁻³ of the peak:
    /// enough for the arrivals stage). Whole-sample steps keep the interpolation weight, so it
    /// is computed once.
    #[inline(always)]
    pub fn kernel_row(&self, first_delta: f64, out: &mut SplitComplex) {
        let pos = (first_delta + self.kernel_reach as f64) * KERNEL_OVERSAMPLING as f64;
        if !pos.is_finite() || pos.abs() > 1e12 {
            out.fill_zero();
            return;
        }
        let base = pos.floor();
        let u = (pos - base) as f32;
        let base = base as i64;
        // Table entry base + i·OVERSAMPLING is lag base/OVERSAMPLING + i of one phase.
        let (phase, lag) = (
            base.rem_euclid(KERNEL_OVERSAMPLING as i64) as usize,
            base.div_euclid(KERNEL_OVERSAMPLING as i64),
        );
        let (below, above) = (&self.plain_kernel[phase], &self.plain_kernel[phase + 1]);
        let lags = below.len() as i64;
        let first = (-lag).clamp(0, out.len() as i64) as usize;
        let last = (lags - lag).clamp(first as i64, out.len() as i64) as usize;
        let from = (lag + first as i64) as usize;
        let lerp = |slots: &mut [f32], below: &[f32], above: &[f32]| {
            for ((slot, b), a) in slots.iter_mut().zip(&below[from..]).zip(&above[from..]) {
                *slot = b * (1.0 - u) + a * u;
            }
        };
        lerp(&mut out.re[first..last], &below.re, &above.re);
        lerp(&mut out.im[first..last], &below.im, &above.im);
        // Beyond the kernel's reach (seldom: the reach is the template's length).
        for part in [&mut out.re, &mut out.im] {
            part[..first].fill(0.0);
            part[last..].fill(0.0);
        }
    }

    /// The band-weighted kernel at baseband, K̃(δ) = e^{-iω_c·δ}·K_w(δ) for the band's centre
    /// ω_c: what a unit-amplitude path at δ samples contributes to a [`FineBlock`]'s baseband
    /// correlation (and ⟨a(· − δ), a⟩/2 in the band's weighted inner product, each path's phase
    /// referred to its own delay). At baseband it varies slowly, so it interpolates well.
    pub fn band_kernel_at(&self, delta: f64) -> Complex32 {
        self.interpolate(&self.band_kernel[0], Some(&self.band_kernel[1]), delta)
    }

    /// dK̃/dδ (per sample).
    pub fn band_kernel_slope_at(&self, delta: f64) -> Complex32 {
        self.interpolate(&self.band_kernel[1], Some(&self.band_kernel[2]), delta)
    }

    /// d²K̃/dδ² (per sample²).
    pub fn band_kernel_curvature_at(&self, delta: f64) -> Complex32 {
        self.interpolate(&self.band_kernel[2], None, delta)
    }

    /// A band-weighted [`FineBlock`] (the refinement's) for `lags` consecutive lags.
    pub fn fine_block(&self, lags: usize) -> FineBlock {
        let weight = band_weight(self.fs, self.band_hz);
        FineBlock::new(&self.template, &weight, self.centre_per_sample, lags)
    }

    /// A [`FineBlock`] with the analytic template cut to its length (the arrivals stage's, see
    /// [`MatchedFilter::kernel_row`]) for `lags` consecutive lags. Only its integer lags are
    /// meant to be read: its far skirts are beyond the fractional interpolator's reach.
    pub fn arrival_block(&self, lags: usize) -> FineBlock {
        FineBlock::with_template(&self.analytic, self.centre_per_sample, lags)
    }

    /// Interpolation in a table on the kernel's grid, zero outside it: cubic (Hermite) where
    /// the table's derivative is given, linear otherwise. Cubic is accurate to about 10⁻⁷ of
    /// the peak, linear to 10⁻³: the refinement's least squares need the first (a table error
    /// biases its optimum), its Gauss–Newton steps only the second.
    fn interpolate(&self, table: &[Complex32], derivative: Option<&[Complex32]>, delta: f64) -> Complex32 {
        let pos = (delta + self.kernel_reach as f64) * KERNEL_OVERSAMPLING as f64;
        if pos.is_nan() || pos < 0.0 {
            return Complex32::new(0.0, 0.0);
        }
        // pos >= 0, so truncation is the floor (and needs no libm call on ARMv6).
        let i = pos as usize;
        if i + 1 >= table.len() {
            return Complex32::new(0.0, 0.0);
        }
        let u = (pos - i as f64) as f32;
        let Some(derivative) = derivative else {
            return table[i] * (1.0 - u) + table[i + 1] * u;
        };
        let step = 1.0 / KERNEL_OVERSAMPLING as f32;
        let (u2, u3) = (u * u, u * u * u);
        table[i] * (2.0 * u3 - 3.0 * u2 + 1.0)
            + table[i + 1] * (3.0 * u2 - 2.0 * u3)
            + derivative[i] * ((u3 - 2.0 * u2 + u) * step)
            + derivative[i + 1] * ((u3 - u2) * step)
    }

    /// |K(0)|: the arrival block's correlation peak of a unit-amplitude template.
    pub fn kernel_peak(&self) -> f32 {
        self.plain_kernel[0].at(self.kernel_reach).norm()
    }
}

/// Kaiser-windowed low-pass (cut-off between the half band and the first alias), shifted to
/// `centre_hz`: a complex band-pass that keeps only the positive-frequency chirp band.
fn decimation_taps(fs: f64, centre_hz: f64, bandwidth: f64, decimation: usize) -> (Vec<f32>, Vec<f32>) {
    let pass = bandwidth / 2.0;
    let stop = (fs / decimation as f64 - pass).max(pass * 1.1);
    let cutoff = (pass + stop) / 2.0 / fs;
    let transition = 2.0 * PI * (stop - pass) / fs;
    let len = (((DECIMATION_STOPBAND_DB - 8.0) / (2.285 * transition)).ceil() as usize) | 1;
    let beta = 0.5842 * (DECIMATION_STOPBAND_DB - 21.0).powf(0.4) + 0.07886 * (DECIMATION_STOPBAND_DB - 21.0);
    let mid = (len / 2) as f64;
    let i0_beta = bessel_i0(beta);
    let (mut re, mut im) = (Vec::with_capacity(len), Vec::with_capacity(len));
    for k in 0..len {
        let d = k as f64 - mid;
        let sinc = if d == 0.0 {
            2.0 * cutoff
        } else {
            (2.0 * PI * cutoff * d).sin() / (PI * d)
        };
        let r = d / mid;
        let w = bessel_i0(beta * (1.0 - r * r).max(0.0).sqrt()) / i0_beta;
        // Correlation form: y[m] = sum_k g[k] x[mD - h + k]; shifting to baseband multiplies by
        // e^{-j w_c (k - h)}, so the band-pass picks +centre_hz.
        let phase = -2.0 * PI * centre_hz / fs * d;
        re.push((sinc * w * phase.cos()) as f32);
        im.push((sinc * w * phase.sin()) as f32);
    }
    (re, im)
}

/// One decimated output: sum_k g[k] x[start + k] with x zero outside its bounds.
fn decimated_sample(re: &[f32], im: &[f32], x: &[f32], start: i64) -> Complex32 {
    let lo = (-start).max(0) as usize;
    let hi = (x.len() as i64 - start).clamp(0, re.len() as i64) as usize;
    if lo >= hi {
        return Complex32::new(0.0, 0.0);
    }
    let xs = &x[(start + lo as i64) as usize..(start + hi as i64) as usize];
    let (sr, si) = dot_complex(xs, &re[lo..hi], &im[lo..hi]);
    Complex32::new(sr, si)
}

/// (Σ x·re, Σ x·im) with eight independent partial sums, so the compiler can vectorise the
/// loop (a single running sum is a serial dependency it must keep in order).
fn dot_complex(x: &[f32], re: &[f32], im: &[f32]) -> (f32, f32) {
    const LANES: usize = 8;
    let n = x.len().min(re.len()).min(im.len());
    let (mut acc_re, mut acc_im) = ([0.0f32; LANES], [0.0f32; LANES]);
    let (xc, rc, ic) = (
        x[..n].chunks_exact(LANES),
        re[..n].chunks_exact(LANES),
        im[..n].chunks_exact(LANES),
    );
    let (xr, rr, ir) = (xc.remainder(), rc.remainder(), ic.remainder());
    for ((xs, rs), is) in xc.zip(rc).zip(ic) {
        for l in 0..LANES {
            acc_re[l] += xs[l] * rs[l];
            acc_im[l] += xs[l] * is[l];
        }
    }
    let (mut sr, mut si) = (acc_re.iter().sum::<f32>(), acc_im.iter().sum::<f32>());
    for ((xv, r), i) in xr.iter().zip(rr).zip(ir) {
        sr += xv * r;
        si += xv * i;
    }
    (sr, si)
}

/// Decimated baseband of the template, element i holding decimated lag i - `offset`, over every
/// lag whose filter span touches the template.
fn decimate_template(re: &[f32], im: &[f32], decimation: usize, template: &[f32], offset: usize) -> Vec<Complex32> {
    let h = re.len() / 2;
    let count = (template.len() + h) / decimation + offset + 1;
    (0..count as i64)
        .map(|i| decimated_sample(re, im, template, (i - offset as i64) * decimation as i64 - h as i64))
        .collect()
}

/// Analytic signal of `x` (x + j·Hilbert(x)) by FFT, zero-padded against wrap-around, cut to
/// the length of `x`.
fn analytic_signal(x: &[f32]) -> Vec<Complex32> {
    let n = (4 * x.len()).next_power_of_two();
    let mut planner = FftPlanner::<f32>::new();
    let mut buf: Vec<Complex32> = x.iter().map(|&v| Complex32::new(v, 0.0)).collect();
    buf.resize(n, Complex32::new(0.0, 0.0));
    planner.plan_fft_forward(n).process(&mut buf);
    for (k, v) in buf.iter_mut().enumerate() {
        *v *= match k {
            0 => 1.0,
            k if k == n / 2 => 1.0,
            k if k < n / 2 => 2.0,
            _ => 0.0,
        } / n as f32;
    }
    planner.plan_fft_inverse(n).process(&mut buf);
    buf.truncate(x.len());
    buf
}

/// K̃(δ) = e^{-iω_c·δ}·Σ_n t(n + δ)·conj(a[n]) for the analytic template `a` on the fine grid
/// over δ ∈ [-L, L], zero beyond, by band-limited interpolation of its integer-lag values; by
/// phase (see `MatchedFilter::plain_kernel`).
fn plain_kernel(template: &[f32], analytic: &[Complex32], centre_per_sample: f64) -> Vec<SplitComplex> {
    let len = template.len();
    let n = (4 * len).next_power_of_two();
    let mut spectrum = vec![Complex32::new(0.0, 0.0); n];
    for delta in -(len as i64 - 1)..len as i64 {
        let mut acc = Complex32::new(0.0, 0.0);
        for (i, a) in analytic.iter().enumerate() {
            let j = i as i64 + delta;
            if (0..len as i64).contains(&j) {
                acc += a.conj() * template[j as usize];
            }
        }
        spectrum[delta.rem_euclid(n as i64) as usize] = acc;
    }
    FftPlanner::<f32>::new().plan_fft_forward(n).process(&mut spectrum);
    let grid = on_fine_grid(&spectrum, &|_| Complex32::new(1.0, 0.0), len);
    let at = |s: usize| {
        grid.get(s).map_or(Complex32::new(0.0, 0.0), |&k| {
            let v = baseband_carrier(s, len, centre_per_sample) * widen(k);
            Complex32::new(v.re as f32, v.im as f32)
        })
    };
    (0..=KERNEL_OVERSAMPLING)
        .map(|q| (0..=2 * len).map(|j| at(j * KERNEL_OVERSAMPLING + q)).collect())
        .collect()
}

/// Band-limited (FFT zero-padding) interpolation of the kernel whose n-point spectrum is
/// `spectrum`, each bin k (signed, k / n cycles per sample) times `weight(k)`, onto the grid of
/// 1/KERNEL_OVERSAMPLING samples over δ ∈ [-`reach`, `reach`], index 0 at -`reach`.
fn on_fine_grid(spectrum: &[Complex32], weight: &dyn Fn(i64) -> Complex32, reach: usize) -> Vec<Complex32> {
    let n = spectrum.len();
    let (up, half) = (n * KERNEL_OVERSAMPLING, n / 2);
    let mut wide = vec![Complex32::new(0.0, 0.0); up];
    for k in 0..half {
        wide[k] = spectrum[k] * weight(k as i64);
        wide[up - half + k] = spectrum[half + k] * weight(k as i64 - half as i64);
    }
    FftPlanner::<f32>::new().plan_fft_inverse(up).process(&mut wide);
    let scale = 1.0 / n as f32;
    (0..2 * reach * KERNEL_OVERSAMPLING + 1)
        .map(|s| {
            let fine_index = s as i64 - (reach * KERNEL_OVERSAMPLING) as i64;
            wide[fine_index.rem_euclid(up as i64) as usize] * scale
        })
        .collect()
}

/// e^{-iω_c·δ} at grid index `s` (δ = s / KERNEL_OVERSAMPLING − `reach`): what shifts a kernel
/// down to baseband.
fn baseband_carrier(s: usize, reach: usize, centre_per_sample: f64) -> Complex64 {
    let delta = s as f64 / KERNEL_OVERSAMPLING as f64 - reach as f64;
    Complex64::from_polar(1.0, -centre_per_sample * delta)
}

/// A weighted kernel's tables on the fine grid, index 0 at δ = -`reach`.
struct WeightedKernel {
    /// K̃ and its first two derivatives.
    tables: [Vec<Complex32>; 3],
    reach: usize,
}

/// The weighted kernel K_w(δ) = Σ_n t(n + δ)·conj(b[n]), b the template's exact analytic
/// signal weighted by `band_weight` (of signed frequency, cycles per sample; the template of a
/// [`FineBlock`]), on the fine grid over δ ∈ [-L, L] ([`on_fine_grid`]), and its derivatives (the spectrum times i·ω and (i·ω)²),
/// shifted down to baseband by the band's centre.
fn weighted_kernel(template: &[f32], band_weight: &dyn Fn(f64) -> f32, centre_per_sample: f64) -> WeightedKernel {
    let len = template.len();
    let reach = len;
    let n = (4 * len).next_power_of_two();
    let forward = FftPlanner::<f32>::new().plan_fft_forward(n);
    // The band kernel's spectrum, 2·|T|²·w: real, so the kernel is exactly Hermitian
    // (K_w(-δ) = conj K_w(δ)), as a Gram matrix built from it must be.
    let mut band: Vec<Complex32> = template.iter().map(|&v| Complex32::new(v, 0.0)).collect();
    band.resize(n, Complex32::new(0.0, 0.0));
    forward.process(&mut band);
    for (k, v) in band.iter_mut().enumerate() {
        *v = Complex32::new(2.0 * v.norm_sqr() * band_weight(signed_frequency(k, n)), 0.0);
    }
    let omega = 2.0 * std::f32::consts::PI / n as f32;
    let passband = [
        on_fine_grid(&band, &|_| Complex32::new(1.0, 0.0), reach),
        on_fine_grid(&band, &|k| Complex32::new(0.0, omega * k as f32), reach),
        on_fine_grid(&band, &|k| Complex32::new(-(omega * k as f32).powi(2), 0.0), reach),
    ];
    WeightedKernel {
        tables: to_baseband(&passband, reach, centre_per_sample),
        reach,
    }
}

/// K̃(δ) = e^{-iω_c·δ}·K(δ) and its first two derivatives from K, K′ and K″ on the fine grid
/// (index 0 at δ = -`reach`), for the band centre ω_c (radians per sample).
fn to_baseband(kernel: &[Vec<Complex32>; 3], reach: usize, centre_per_sample: f64) -> [Vec<Complex32>; 3] {
    let wc = Complex64::new(0.0, centre_per_sample);
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    for (s, ((k, k1), k2)) in kernel[0].iter().zip(&kernel[1]).zip(&kernel[2]).enumerate() {
        let (k, k1, k2) = (widen(*k), widen(*k1), widen(*k2));
        let carrier = baseband_carrier(s, reach, centre_per_sample);
        let values = [k, k1 - wc * k, k2 - 2.0 * wc * k1 + wc * wc * k];
        for (table, v) in out.iter_mut().zip(values) {
            let v = carrier * v;
            table.push(Complex32::new(v.re as f32, v.im as f32));
        }
    }
    out
}

fn widen(v: Complex32) -> Complex64 {
    Complex64::new(f64::from(v.re), f64::from(v.im))
}

/// The refinement's spectral weight (of signed frequency, cycles per sample): 1 over the
/// chirp's band widened by `BAND_FLAT_MARGIN_HZ` on each side, falling as a raised cosine
/// over `BAND_ROLL_OFF_HZ` more, 0 at and below 0 Hz. It cuts the far skirts that an
/// unwindowed chirp's abrupt ends spread up to the Nyquist frequency, which the fine block's
/// interpolation could not follow; the near skirts it keeps carry timing (the wider the
/// weight, the better the fixes in `fishloc eval`, up to about this one).
fn band_weight(fs: f64, (start_hz, end_hz): (f64, f64)) -> impl Fn(f64) -> f32 {
    move |cycles_per_sample: f64| {
        let f = cycles_per_sample * fs;
        let outside = (start_hz - BAND_FLAT_MARGIN_HZ - f).max(f - end_hz - BAND_FLAT_MARGIN_HZ);
        if f <= 0.0 || outside >= BAND_ROLL_OFF_HZ {
            0.0
        } else if outside <= 0.0 {
            1.0
        } else {
            (0.5 + 0.5 * (PI * outside / BAND_ROLL_OFF_HZ).cos()) as f32
        }
    }
}

/// Rms of the coarse correlation for unit-variance white input noise, from the filter's
/// autocorrelation at multiples of the decimation and the decimated template.
fn coarse_noise_rms(re: &[f32], im: &[f32], decimation: usize, decimated_template: &[Complex32]) -> f32 {
    let g: Vec<Complex32> = re.iter().zip(im).map(|(&r, &i)| Complex32::new(r, i)).collect();
    // E[y[m] conj(y[m - j])] = Σ_k g[k] conj(g[k + jD]) for white unit noise.
    let lag_autocorr = |j: i64| -> Complex32 {
        let shift = j * decimation as i64;
        g.iter()
            .enumerate()
            .filter_map(|(k, gk)| {
                let other = k as i64 + shift;
                (0..g.len() as i64)
                    .contains(&other)
                    .then(|| gk * g[other as usize].conj())
            })
            .sum()
    };
    let max_j = g.len() / decimation + 1;
    let autocorr: Vec<Complex32> = (0..=max_j as i64).map(lag_autocorr).collect();
    let mut variance = 0.0f32;
    for (m, tm) in decimated_template.iter().enumerate() {
        for (mp, tmp) in decimated_template.iter().enumerate() {
            let j = m as i64 - mp as i64;
            if j.unsigned_abs() as usize > max_j {
                continue;
            }
            let r = if j >= 0 {
                autocorr[j as usize]
            } else {
                autocorr[(-j) as usize].conj()
            };
            variance += (tm.conj() * tmp * r).re;
        }
    }
    variance.max(f32::MIN_POSITIVE).sqrt()
}

/// A segment louder than this (2^64) is scaled down before filtering, so that a filter's f32
/// sums (gain at most FFT size squared times template length, far below 3.4e38 / 2^64 = 1.8e19)
/// cannot overflow to infinity.
pub const MAX_SEGMENT_PEAK: f32 = 18_446_744_073_709_551_616.0;

/// `segment`, or when it is louder than [`MAX_SEGMENT_PEAK`] (but finite) a copy scaled by a
/// power of two into `scaled` (planned by the caller to hold its longest segment): exact, so
/// SNRs and margins do not depend on the scale.
pub fn tamed<'a>(segment: &'a [f32], scaled: &'a mut Vec<f32>) -> &'a [f32] {
    let peak = segment.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    if !(peak > MAX_SEGMENT_PEAK && peak.is_finite()) {
        return segment;
    }
    let scale = 0.5f64.powi(f64::from(peak).log2().ceil() as i32);
    scaled.clear();
    scaled.extend(segment.iter().map(|&v| (f64::from(v) * scale) as f32));
    scaled
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn chirp() -> Chirp {
        Chirp::sweep(super::super::chirp::Sweep::Exponential, 4500.0, 8500.0, 0.010, 48000.0)
    }

    /// Naive oracle for the coarse stage: decimate directly, correlate directly.
    fn naive_coarse(mf: &MatchedFilter, chirp: &Chirp, x: &[f32]) -> Vec<f32> {
        let d = mf.decimation();
        let (start, end) = chirp.band_hz();
        let (taps_re, taps_im) = decimation_taps(chirp.sample_rate(), chirp.centre_hz(), end - start, d);
        let h = taps_re.len() as i64 / 2;
        let base = |signal: &[f32], m: i64| decimated_sample(&taps_re, &taps_im, signal, m * d as i64 - h);
        let n = x.len().div_ceil(d);
        let reach = (chirp.len() + taps_re.len()) / d + 2;
        let y: Vec<Complex32> = (0..n as i64).map(|m| base(x, m)).collect();
        let t: Vec<(i64, Complex32)> = (-(reach as i64)..reach as i64)
            .map(|j| (j, base(chirp.samples(), j)))
            .collect();
        (0..n as i64)
            .map(|l| {
                t.iter()
                    .filter(|(j, _)| (0..n as i64).contains(&(l + j)))
                    .map(|(j, tv)| y[(l + j) as usize] * tv.conj())
                    .sum::<Complex32>()
                    .norm()
            })
            .collect()
    }

    #[test]
    fn kernel_row_is_what_one_path_gives_the_arrival_block() {
        let chirp = Chirp::localization(&crate::config::Config::default().setup());
        let mf = MatchedFilter::new(&chirp, 6000);
        let peak = mf.kernel_peak();
        let mut block = mf.arrival_block(121);
        let mut row = SplitComplex::zeros(121);
        for d in [1000.0, 1003.37, 1017.81] {
            let x: Vec<f32> = (0..3000)
                .map(|n| chirp.value_at((n as f64 - d) / 48000.0) as f32)
                .collect();
            let first_lag = 950;
            block.compute(&x, first_lag);
            mf.kernel_row(first_lag as f64 - d, &mut row);
            // The block refers its phase to its first lag, the kernel to the path's delay.
            let omega = 2.0 * PI * chirp.centre_hz() / 48000.0;
            let phase = Complex64::from_polar(1.0, -omega * (d - first_lag as f64));
            for (i, v) in block.values().iter().enumerate() {
                let k = row.at(i);
                let k = phase * Complex64::new(k.re.into(), k.im.into());
                assert!((k - v).norm() <= 3e-3 * f64::from(peak), "{d}, lag {i}: {k} vs {v}");
            }
        }
    }

    #[test]
    fn band_kernel_derivatives_are_its_derivatives() {
        let chirp = Chirp::localization(&crate::config::Config::default().setup());
        let mf = MatchedFilter::new(&chirp, 4800);
        let h = 1e-3;
        let slope_scale = mf
            .band_kernel_slope_at(0.0)
            .norm()
            .max(mf.band_kernel_slope_at(2.0).norm());
        let curvature_scale = mf.band_kernel_curvature_at(0.0).norm();
        for delta in [-30.3, -7.0, -1.26, 0.0, 0.4, 3.77, 19.5, 120.1] {
            let at = |f: &dyn Fn(f64) -> Complex32| (f(delta + h) - f(delta - h)) / (2.0 * h as f32);
            let numeric = at(&|d| mf.band_kernel_at(d));
            let slope = mf.band_kernel_slope_at(delta);
            assert!(
                (slope - numeric).norm() < 1e-3 * slope_scale,
                "{delta}: {slope} vs {numeric}"
            );
            let numeric = at(&|d| mf.band_kernel_slope_at(d));
            let curvature = mf.band_kernel_curvature_at(delta);
            assert!(
                (curvature - numeric).norm() < 2e-2 * curvature_scale,
                "{delta}: {curvature} vs {numeric}"
            );
        }
        // The weight keeps almost all of the chirp: the peak is its energy (an unweighted
        // analytic template's).
        let energy: f32 = chirp.samples().iter().map(|v| v * v).sum();
        assert!((mf.band_kernel_at(0.0).norm() / energy - 1.0).abs() < 0.02);
        assert!(slope_scale > 0.0 && curvature_scale > 0.0);
    }

    #[test]
    fn coarse_matches_naive_oracle_on_seeded_random_input() {
        let c = chirp();
        for seed in 0..3u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let x: Vec<f32> = (0..4000).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut mf = MatchedFilter::new(&c, 4000);
            mf.coarse(&x);
            let fast = mf.envelope().to_vec();
            let slow = naive_coarse(&mf, &c, &x);
            assert_eq!(fast.len(), slow.len());
            let scale = slow.iter().fold(0.0f32, |m, v| m.max(*v));
            for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
                assert!((a - b).abs() <= 1e-4 * scale, "seed {seed} lag {i}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn coarse_envelope_peaks_at_the_chirp_and_noise_calibration_holds() {
        let c = chirp();
        let n = 48000;
        let mut mf = MatchedFilter::new(&c, n);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let normal = rand_distr::Normal::new(0.0f32, 1.0).unwrap();
        let mut x: Vec<f32> = (0..n).map(|_| rng.sample(normal)).collect();
        let coarse_rms = {
            mf.coarse(&x);
            let env = mf.envelope();
            (env.iter().map(|v| v * v).sum::<f32>() / env.len() as f32).sqrt()
        };
        let mut block = mf.arrival_block(2000);
        block.compute(&x, 10000);
        let fine = block.values();
        let fine_rms = (fine.iter().map(|v| v.norm_sqr()).sum::<f64>() / fine.len() as f64).sqrt() as f32;
        let predicted = mf.fine_noise_from_coarse(coarse_rms);
        assert!(
            (predicted / fine_rms - 1.0).abs() < 0.1,
            "predicted {predicted} measured {fine_rms}"
        );

        let at = 24000;
        for (i, v) in c.samples().iter().enumerate() {
            x[at + i] += 40.0 * v;
        }
        mf.coarse(&x);
        let env = mf.envelope();
        let best = env
            .iter()
            .enumerate()
            .fold((0, 0.0f32), |b, (i, &v)| if v > b.1 { (i, v) } else { b })
            .0;
        assert_eq!(best * mf.decimation(), at);
    }
}
