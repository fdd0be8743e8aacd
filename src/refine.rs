//! Refine: a first fix → each heard speaker's direct-path arrival re-fitted with the paths the
//! tank predicts.
//!
//! Input: the recording and its [`MatchedFilter`], one speaker's first-arrival estimate from
//! [`crate::arrivals`], and the delays (samples after the direct path, ascending, the first 0)
//! at which [`crate::propagation`] puts that speaker's reflections for the receiver at a first
//! fix. Output: [`Refined`]: the direct path's arrival to a fraction of a sample, or `None`
//! when the fit is ill-posed (the first estimate then stands).
//!
//! Why: within the chirp correlation's main lobe (about 24 samples) a tank packs 7–13 paths:
//! surface, floor and wall images 3–30 samples behind the direct path, often stronger. Peeling
//! them off one at a time ([`crate::arrivals`]) leaves the direct path 0.5–2.5 samples off.
//! Fitting every delay and complex amplitude jointly is accurate (a few hundredths of a sample
//! from the true delays) but only from a start near the truth, and the geometry gives one: the
//! reflections' delays relative to the direct path barely change with centimetres of
//! position error. So:
//! 1. *Shift*: the predicted pattern slides over whole and half-sample shifts up to
//!    [`MAX_SHIFT_SAMPLES`] around the first estimate; each shift's complex amplitudes are
//!    linear least squares (the window slides with the pattern, so the Gram matrix depends only
//!    on the half-sample phase and is factored twice); the least residual energy wins.
//! 2. *Fit*: Levenberg–Marquardt over every path's delay with the amplitudes projected out
//!    (variable projection with Kaufman's Jacobian). Each delay moves freely, so walls a little
//!    off their configured place, or a position a few centimetres off, still converge.
//!
//! All buffers are sized in [`PathRefiner::new`]; refining allocates nothing.

use num_complex::{Complex32, Complex64};

use crate::signal::matched_filter::MatchedFilter;

/// Fine-correlation lags fitted before the direct path.
const BEFORE_SAMPLES: usize = 60;
/// Fine-correlation lags fitted after the direct path: paths later than this plus
/// [`GUARD_SAMPLES`] are left out (their main lobe does not reach into the window).
const HORIZON_SAMPLES: f64 = 200.0;
const GUARD_SAMPLES: f64 = 60.0;
/// Paths fitted at most (the earliest ones).
pub const MAX_PATHS: usize = 16;
/// How far (samples) the predicted pattern is slid around the first estimate.
const MAX_SHIFT_SAMPLES: i64 = 6;
/// Predicted paths closer than this (samples) are fitted as one.
pub const MIN_SEPARATION_SAMPLES: f64 = 1.0;
/// Levenberg–Marquardt: iterations at most, the largest step per iteration (samples), and the
/// step (samples) below which the delays count as settled.
const MAX_ITERATIONS: usize = 30;
const MAX_STEP_SAMPLES: f64 = 1.0;
/// Damping: the first λ, and how many times one iteration may raise it before giving up.
const FIRST_LAMBDA: f64 = 1e-3;
const MAX_DAMPING_TRIES: usize = 8;
const SETTLED_SAMPLES: f64 = 2e-3;
/// Relative ridge on the Gram matrix: keeps two paths that drift together solvable.
const RIDGE: f64 = 1e-9;

/// Delays and amplitudes (real and imaginary parts) of the most paths.
const MAX_PARAMS: usize = 3 * MAX_PATHS;
/// Lags between fitted correlation values: the correlation is analytic, its band 4 kHz wide
/// plus the skirts of an unwindowed chirp, so every second lag (24 kHz complex sampling) holds
/// it and halves the fit's cost (every fourth aliases the skirts: measurably worse fixes).
const LAG_STEP: usize = 2;
/// Fitted correlation values.
const WINDOW: usize = (BEFORE_SAMPLES + HORIZON_SAMPLES as usize + 2 * MAX_SHIFT_SAMPLES as usize) / LAG_STEP + 1;
const ZERO: Complex64 = Complex64::new(0.0, 0.0);

/// A refined direct-path arrival.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    /// Fractional recording sample where the direct-path chirp starts.
    pub sample: f64,
    /// Paths fitted.
    pub paths: usize,
}

/// What a fitted path must hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineSettings {
    /// The direct path's amplitude, at least, as a fraction of the strongest path's.
    pub first_path_fraction: f64,
    /// A reflection's correlation peak, at least (the fine correlation's units: the detection
    /// threshold above its noise rms); fainter ones are dropped from the model.
    pub path_threshold: f64,
}

/// Refits arrivals; owns every buffer it needs.
pub struct PathRefiner {
    /// Fine correlation over the fitted lags.
    window: Vec<Complex32>,
    /// Path delays, relative to the window's first lag.
    delays: Vec<f64>,
    trial: Vec<f64>,
    /// Column j (K×L, row-major by path): the kernel of path j over the window.
    columns: Vec<Complex64>,
    /// Its derivative by the path's delay.
    slopes: Vec<Complex64>,
    /// Cholesky factor of the Gram matrix (K×K, lower).
    factor: Vec<Complex64>,
    amplitudes: Vec<Complex64>,
    residual: Vec<Complex64>,
    normal: Vec<f64>,
    gradient: Vec<f64>,
    step: Vec<f64>,
}

impl Default for PathRefiner {
    fn default() -> Self {
        PathRefiner::new()
    }
}

impl PathRefiner {
    pub fn new() -> PathRefiner {
        PathRefiner {
            window: vec![Complex32::new(0.0, 0.0); WINDOW],
            delays: Vec::with_capacity(MAX_PATHS),
            trial: Vec::with_capacity(MAX_PATHS),
            columns: vec![ZERO; MAX_PATHS * WINDOW],
            slopes: vec![ZERO; MAX_PATHS * WINDOW],
            factor: vec![ZERO; MAX_PATHS * MAX_PATHS],
            amplitudes: vec![ZERO; MAX_PATHS],
            residual: vec![ZERO; WINDOW],
            normal: vec![0.0; MAX_PARAMS * MAX_PARAMS],
            gradient: vec![0.0; MAX_PARAMS],
            step: vec![0.0; MAX_PATHS],
        }
    }

    /// Refits the chirp whose direct path was first estimated at `first` (fractional sample of
    /// `x`) with paths at `relative` samples after it (ascending, starting at 0; those beyond
    /// the horizon and all but the first [`MAX_PATHS`] are ignored).
    pub fn refine(
        &mut self,
        mf: &MatchedFilter,
        x: &[f32],
        first: f64,
        relative: &[f64],
        settings: &RefineSettings,
    ) -> Option<Refined> {
        let RefineSettings {
            first_path_fraction,
            path_threshold,
        } = *settings;
        if !first.is_finite() || relative.first() != Some(&0.0) {
            return None;
        }
        let base = first.round();
        // The window's first lag: room for the earliest shift's direct path and its lead-in.
        let window_first = base as i64 - MAX_SHIFT_SAMPLES - BEFORE_SAMPLES as i64;
        mf.fine_strided(x, window_first, LAG_STEP, &mut self.window);
        let in_window = |r: &f64| *r < HORIZON_SAMPLES + GUARD_SAMPLES;
        let pattern = || relative.iter().take_while(|r| in_window(r)).take(MAX_PATHS);
        let direct_at = |shift: f64| first - window_first as f64 + shift;

        // 1. Shift.
        let mut best = (f64::INFINITY, 0.0f64);
        for step in 0..=4 * MAX_SHIFT_SAMPLES {
            let shift = 0.5 * step as f64 - MAX_SHIFT_SAMPLES as f64;
            self.delays.clear();
            self.delays.extend(pattern().map(|r| direct_at(shift) + r));
            if let Some(cost) = self.evaluate(mf) {
                if cost < best.0 {
                    best = (cost, shift);
                }
            }
        }
        if best.0 == f64::INFINITY {
            return None;
        }
        self.delays.clear();
        self.delays.extend(pattern().map(|r| direct_at(best.1) + r));

        // 2. Fit, then again without the predicted paths that hold nothing above the noise
        // (a boundary that does not reflect, a tank model that predicts too much): left in, they
        // would trade energy with the direct path. The earliest path kept is the direct one.
        self.fit(mf)?;
        let kernel_peak = f64::from(mf.kernel_peak());
        let faint = |a: &Complex64| a.norm() * kernel_peak < path_threshold;
        // Each round drops at least one path, so this ends.
        while self.amplitudes[..self.delays.len()].iter().any(faint) {
            let mut kept = 0;
            for j in 0..self.delays.len() {
                if !faint(&self.amplitudes[j]) {
                    self.delays[kept] = self.delays[j];
                    kept += 1;
                }
            }
            if kept == 0 {
                return None;
            }
            self.delays.truncate(kept);
            self.fit(mf)?;
        }
        let k = self.delays.len();
        let strongest = self.amplitudes[..k].iter().fold(0.0f64, |m, a| m.max(a.norm()));
        if !(strongest > 0.0 && self.amplitudes[0].norm() >= first_path_fraction * strongest) {
            return None;
        }
        let sample = self.delays[0] + window_first as f64;
        ((sample - first).abs() <= MAX_SHIFT_SAMPLES as f64 + 1.0).then_some(Refined { sample, paths: k })
    }

    /// Levenberg–Marquardt from the current delays; leaves the amplitudes and residual of the
    /// result. `None` when the Gram matrix turns singular.
    fn fit(&mut self, mf: &MatchedFilter) -> Option<()> {
        let mut cost = self.evaluate(mf)?;
        let mut lambda = FIRST_LAMBDA;
        for _ in 0..MAX_ITERATIONS {
            self.normal_equations(mf);
            let k = self.delays.len();
            let mut accepted = false;
            for _ in 0..MAX_DAMPING_TRIES {
                if !self.damped_step(k, lambda) {
                    lambda *= 10.0;
                    continue;
                }
                let largest = self.step[..k].iter().fold(0.0f64, |m, s| m.max(s.abs()));
                std::mem::swap(&mut self.delays, &mut self.trial);
                self.delays.clear();
                self.delays
                    .extend(self.trial.iter().zip(&self.step).map(|(d, s)| d + s));
                match self.evaluate(mf) {
                    Some(c) if c <= cost => {
                        cost = c;
                        lambda = (lambda / 3.0).max(1e-12);
                        accepted = largest >= SETTLED_SAMPLES;
                        break;
                    }
                    _ => {
                        std::mem::swap(&mut self.delays, &mut self.trial);
                        lambda *= 4.0;
                    }
                }
            }
            if !accepted {
                break;
            }
        }
        self.evaluate(mf).map(|_| ())
    }

    /// Kernel columns for the current delays.
    fn fill_columns(&mut self, mf: &MatchedFilter) {
        for (j, &d) in self.delays.iter().enumerate() {
            let column = &mut self.columns[j * WINDOW..][..WINDOW];
            for (m, c) in column.iter_mut().enumerate() {
                *c = widen(mf.kernel_at((m * LAG_STEP) as f64 - d));
            }
        }
    }

    /// Cholesky-factors the columns' Gram matrix (with a small ridge) into `factor`; false
    /// when it is not positive definite.
    fn factor_gram(&mut self) -> bool {
        let k = self.delays.len();
        let trace: f64 = (0..k).map(|j| norm_sqr(&self.columns[j * WINDOW..][..WINDOW])).sum();
        let ridge = RIDGE * trace / k as f64;
        for p in 0..k {
            for q in 0..=p {
                let mut g = dot_conj(
                    &self.columns[p * WINDOW..][..WINDOW],
                    &self.columns[q * WINDOW..][..WINDOW],
                );
                if p == q {
                    g += ridge;
                }
                self.factor[p * MAX_PATHS + q] = g;
            }
        }
        cholesky(&mut self.factor, k)
    }

    /// Least-squares amplitudes, residual and its energy for the current delays; `None` when
    /// the Gram matrix is singular.
    fn evaluate(&mut self, mf: &MatchedFilter) -> Option<f64> {
        let k = self.delays.len();
        self.fill_columns(mf);
        if !self.factor_gram() {
            return None;
        }
        let window = &self.window;
        for j in 0..k {
            let column = &self.columns[j * WINDOW..][..WINDOW];
            self.amplitudes[j] = column.iter().zip(window).map(|(c, w)| c.conj() * widen(*w)).sum();
        }
        forward_substitute(&self.factor, &mut self.amplitudes, k);
        back_substitute(&self.factor, &mut self.amplitudes, k);
        for (m, r) in self.residual.iter_mut().enumerate() {
            let model: Complex64 = (0..k).map(|j| self.amplitudes[j] * self.columns[j * WINDOW + m]).sum();
            *r = widen(window[m]) - model;
        }
        Some(norm_sqr(&self.residual))
    }

    /// Gauss–Newton normal equations N = Re(JᴴJ), g = Re(Jᴴr) in every delay and amplitude
    /// (real and imaginary parts), at the amplitudes and residual from `evaluate`:
    /// ∂r/∂d_j = -a_j·∂K_j/∂d_j, ∂r/∂Re a_j = -K_j, ∂r/∂Im a_j = -i·K_j. The amplitudes are
    /// least squares already, so only the delays' gradient is non-zero, but their block of
    /// N carries how the amplitudes follow the delays.
    fn normal_equations(&mut self, mf: &MatchedFilter) {
        let k = self.delays.len();
        for (j, &d) in self.delays.iter().enumerate() {
            // d/dd K(m - d) = -K'(m - d).
            let column = &mut self.slopes[j * WINDOW..][..WINDOW];
            for (m, c) in column.iter_mut().enumerate() {
                *c = -widen(mf.kernel_slope_at((m * LAG_STEP) as f64 - d));
            }
        }
        let n = 3 * k;
        let mut set = |p: usize, q: usize, v: f64| {
            self.normal[p * MAX_PARAMS + q] = v;
            self.normal[q * MAX_PARAMS + p] = v;
        };
        for p in 0..k {
            let sp = &self.slopes[p * WINDOW..][..WINDOW];
            let cp = &self.columns[p * WINDOW..][..WINDOW];
            let ap = self.amplitudes[p];
            for q in 0..k {
                let sq = &self.slopes[q * WINDOW..][..WINDOW];
                let cq = &self.columns[q * WINDOW..][..WINDOW];
                if q <= p {
                    set(p, q, (ap.conj() * self.amplitudes[q] * dot_conj(sp, sq)).re);
                    let cc = dot_conj(cp, cq);
                    set(k + p, k + q, cc.re);
                    set(2 * k + p, 2 * k + q, cc.re);
                    set(k + p, 2 * k + q, -cc.im);
                    set(2 * k + p, k + q, cc.im);
                }
                let sc = ap.conj() * dot_conj(sp, cq);
                set(p, k + q, sc.re);
                set(p, 2 * k + q, -sc.im);
            }
        }
        for p in 0..n {
            self.gradient[p] = 0.0;
        }
        for p in 0..k {
            let sp = &self.slopes[p * WINDOW..][..WINDOW];
            self.gradient[p] = -(self.amplitudes[p].conj() * dot_conj(sp, &self.residual)).re;
        }
    }

    /// Solves (N + λ·diag N) δ = -g for the delays' steps into `step`, each clamped; false
    /// when the damped system is not positive definite.
    fn damped_step(&mut self, k: usize, lambda: f64) -> bool {
        let n = 3 * k;
        let mut a = [0.0f64; MAX_PARAMS * MAX_PARAMS];
        let mut b = [0.0f64; MAX_PARAMS];
        for p in 0..n {
            a[p * MAX_PARAMS..][..n].copy_from_slice(&self.normal[p * MAX_PARAMS..][..n]);
            a[p * MAX_PARAMS + p] *= 1.0 + lambda;
            b[p] = -self.gradient[p];
        }
        if !real_cholesky_solve(&mut a, &mut b, n) {
            return false;
        }
        for (s, d) in self.step[..k].iter_mut().zip(&b) {
            *s = d.clamp(-MAX_STEP_SAMPLES, MAX_STEP_SAMPLES);
        }
        self.step[..k].iter().all(|s| s.is_finite())
    }
}

fn widen(v: Complex32) -> Complex64 {
    Complex64::new(f64::from(v.re), f64::from(v.im))
}

/// Σ conj(a)·b.
fn dot_conj(a: &[Complex64], b: &[Complex64]) -> Complex64 {
    a.iter().zip(b).map(|(a, b)| a.conj() * b).sum()
}

fn norm_sqr(a: &[Complex64]) -> f64 {
    a.iter().map(|v| v.norm_sqr()).sum()
}

/// In-place Cholesky of the Hermitian matrix whose lower triangle is in `a` (stride
/// [`MAX_PATHS`]), `k`×`k`: a = L·Lᴴ, L in the lower triangle.
fn cholesky(a: &mut [Complex64], k: usize) -> bool {
    for j in 0..k {
        let mut d = a[j * MAX_PATHS + j].re;
        for m in 0..j {
            d -= a[j * MAX_PATHS + m].norm_sqr();
        }
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = d.sqrt();
        a[j * MAX_PATHS + j] = Complex64::new(d, 0.0);
        for i in j + 1..k {
            let mut s = a[i * MAX_PATHS + j];
            for m in 0..j {
                s -= a[i * MAX_PATHS + m] * a[j * MAX_PATHS + m].conj();
            }
            a[i * MAX_PATHS + j] = s / d;
        }
    }
    true
}

/// b ← L⁻¹ b.
fn forward_substitute(l: &[Complex64], b: &mut [Complex64], k: usize) {
    for i in 0..k {
        let mut s = b[i];
        for m in 0..i {
            s -= l[i * MAX_PATHS + m] * b[m];
        }
        b[i] = s / l[i * MAX_PATHS + i].re;
    }
}

/// b ← L⁻ᴴ b.
fn back_substitute(l: &[Complex64], b: &mut [Complex64], k: usize) {
    for i in (0..k).rev() {
        let mut s = b[i];
        for m in i + 1..k {
            s -= l[m * MAX_PATHS + i].conj() * b[m];
        }
        b[i] = s / l[i * MAX_PATHS + i].re;
    }
}

/// Solves the real symmetric positive definite `a`·x = `b` in place (x into `b`).
fn real_cholesky_solve(a: &mut [f64], b: &mut [f64], k: usize) -> bool {
    for j in 0..k {
        let mut d = a[j * MAX_PARAMS + j];
        for m in 0..j {
            d -= a[j * MAX_PARAMS + m] * a[j * MAX_PARAMS + m];
        }
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = d.sqrt();
        a[j * MAX_PARAMS + j] = d;
        for i in j + 1..k {
            let mut s = a[i * MAX_PARAMS + j];
            for m in 0..j {
                s -= a[i * MAX_PARAMS + m] * a[j * MAX_PARAMS + m];
            }
            a[i * MAX_PARAMS + j] = s / d;
        }
    }
    for i in 0..k {
        let mut s = b[i];
        for m in 0..i {
            s -= a[i * MAX_PARAMS + m] * b[m];
        }
        b[i] = s / a[i * MAX_PARAMS + i];
    }
    for i in (0..k).rev() {
        let mut s = b[i];
        for m in i + 1..k {
            s -= a[m * MAX_PARAMS + i] * b[m];
        }
        b[i] = s / a[i * MAX_PARAMS + i];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    const SETTINGS: RefineSettings = RefineSettings {
        first_path_fraction: 0.2,
        path_threshold: 0.0,
    };
    use crate::signal::chirp::Chirp;
    use rand::{Rng, SeedableRng};

    /// The chirp at `start` and each (delay, gain) path after it, plus white noise of rms `noise`.
    fn recording(chirp: &Chirp, start: f64, paths: &[(f64, f64)], noise: f32) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let normal = rand_distr::Normal::new(0.0f32, noise).unwrap();
        let mut x: Vec<f32> = (0..4000).map(|_| rng.sample(normal)).collect();
        for &(delay, gain) in paths {
            let at = start + delay;
            for (n, v) in x.iter_mut().enumerate().skip(at as usize - 40).take(chirp.len() + 80) {
                *v += (gain * chirp.value_at((n as f64 - at) / 48000.0)) as f32;
            }
        }
        x
    }

    /// A dense tank-like cluster: inverted surface image 3.3 samples late, stronger than the
    /// direct path; floor, wall and second-order images behind it.
    const CLUSTER: [(f64, f64); 6] = [
        (0.0, 0.3),
        (3.3, -0.36),
        (7.9, 0.2),
        (12.6, 0.24),
        (19.4, -0.15),
        (47.0, 0.1),
    ];

    fn setup() -> (Chirp, MatchedFilter) {
        let chirp = Chirp::localization(&Config::default());
        let mf = MatchedFilter::new(&chirp, 4000);
        (chirp, mf)
    }

    #[test]
    fn finds_the_direct_path_under_a_stronger_image_from_a_start_samples_off() {
        let (chirp, mf) = setup();
        let start = 1500.37;
        let x = recording(&chirp, start, &CLUSTER, 0.003);
        let relative: Vec<f64> = CLUSTER.iter().map(|p| p.0).collect();
        let mut refiner = PathRefiner::new();
        for first_error in [-4.6, -1.2, 0.0, 2.3, 5.1] {
            let refined = refiner
                .refine(&mf, &x, start + first_error, &relative, &SETTINGS)
                .unwrap();
            // Six overlapping paths at this SNR: the bound is a few hundredths of a sample.
            assert!((refined.sample - start).abs() < 0.1, "from {first_error}: {refined:?}");
            assert_eq!(refined.paths, CLUSTER.len());
        }
    }

    #[test]
    fn predicted_delays_a_little_off_still_converge() {
        let (chirp, mf) = setup();
        let start = 2100.81;
        let x = recording(&chirp, start, &CLUSTER, 0.003);
        // The geometry from a fix a few centimetres off, or walls not quite where configured.
        let relative: Vec<f64> = CLUSTER
            .iter()
            .zip([0.0, 0.5, -0.6, 0.7, -0.8, 1.5])
            .map(|(p, error)| p.0 + error)
            .collect();
        let refined = PathRefiner::new()
            .refine(&mf, &x, start + 2.0, &relative, &SETTINGS)
            .unwrap();
        assert!((refined.sample - start).abs() < 0.1, "{refined:?}");
    }

    #[test]
    fn predicted_paths_that_are_not_there_are_dropped() {
        let (chirp, mf) = setup();
        let start = 1800.62;
        // Only the direct path and one image; the geometry predicts five more.
        let x = recording(&chirp, start, &[CLUSTER[0], CLUSTER[2]], 0.003);
        let relative: Vec<f64> = CLUSTER.iter().map(|p| p.0).collect();
        // White noise through the analytic template: rms σ·sqrt(Σ|a|²), |a|² about 2t².
        let noise_rms = 0.003 * (2.0 * chirp.samples().iter().map(|v| v * v).sum::<f32>()).sqrt();
        let settings = RefineSettings {
            path_threshold: f64::from(noise_rms) * 5.0,
            ..SETTINGS
        };
        let refined = PathRefiner::new()
            .refine(&mf, &x, start + 1.5, &relative, &settings)
            .unwrap();
        assert!((refined.sample - start).abs() < 0.05, "{refined:?}");
        assert_eq!(refined.paths, 2);
    }

    #[test]
    fn silence_and_a_pattern_without_its_direct_path_are_refused() {
        let (chirp, mf) = setup();
        let mut refiner = PathRefiner::new();
        let relative: Vec<f64> = CLUSTER.iter().map(|p| p.0).collect();
        assert_eq!(
            refiner.refine(&mf, &vec![0.0; 4000], 1500.0, &relative, &SETTINGS),
            None
        );
        let x = recording(&chirp, 1500.0, &CLUSTER, 0.003);
        assert_eq!(refiner.refine(&mf, &x, 1500.0, &relative[1..], &SETTINGS), None);
        assert_eq!(refiner.refine(&mf, &x, f64::NAN, &relative, &SETTINGS), None);
    }
}
