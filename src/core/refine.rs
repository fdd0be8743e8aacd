//! Refine: a first fix → each heard speaker's direct-path arrival re-fitted with the paths the
//! tank predicts.
//!
//! Input: the recording and its [`MatchedFilter`], one speaker's first-arrival estimate from
//! [`crate::core::arrivals`], and the delays (samples after the direct path, ascending, the first 0)
//! at which [`crate::core::propagation`] puts that speaker's reflections for the receiver at a first
//! fix. Output: [`Refined`]: the direct path's arrival to a fraction of a sample, or the
//! [`Refusal`] that says why the refit is not kept (the first estimate then stands).
//!
//! Why: within the chirp correlation's main lobe (about 24 samples) a tank packs 7–13 paths:
//! surface, floor and wall images 3–30 samples behind the direct path, often stronger. Peeling
//! them off one at a time ([`crate::core::arrivals`]) leaves the direct path 0.5–2.5 samples off.
//! Fitting every delay and complex amplitude jointly is accurate (a few hundredths of a sample
//! from the true delays) but only from a start near the truth, and the geometry gives one: the
//! reflections' delays relative to the direct path barely change with centimetres of
//! position error.
//!
//! The model is the recording itself: x(n) = Re Σ_j α_j·a(n − d_j) + white noise, a the
//! analytic chirp. Least squares in that model needs only inner products that are known in
//! closed form: ⟨a(· − d_p), a(· − d_q)⟩/2 is the path kernel K(d_p − d_q), its derivatives
//! come from the kernel's slope and curvature, and ⟨a(· − d), x⟩ is the fine correlation at
//! the fractional lag d ([`FineBlock`]). Both are weighted to the chirp's band
//! ([`MatchedFilter::band_kernel_at`]), which the fine block interpolates exactly enough. So a
//! trial of K paths costs O(K²) table look-ups, whatever the chirp's length:
//! 1. *Shift*: the predicted pattern slides over whole-sample shifts up to
//!    [`MAX_SHIFT_SAMPLES`] around the first estimate, then half a sample either side of the
//!    best. The Gram matrix depends only on the delays' differences, so it is factored once;
//!    each shift's amplitudes are linear least squares and the shift that explains the most
//!    energy wins.
//! 2. *Fit*: Levenberg–Marquardt (Gauss–Newton normal equations in every delay and complex
//!    amplitude, the amplitudes least squares at each trial). Each delay moves freely, so walls
//!    a little off their configured place, or a position a few centimetres off, still converge.
//!
//! 3. *Probation*: a refit is kept only when its direct path is still the earliest path (the
//!    residual correlation before it, the fitted paths and their side lobes taken out, holds
//!    nothing a direct path could be: [`Refusal::EarlierPath`]) and, where it moved the arrival
//!    by more than a sample, its first fit explains more of the chirp than the same pattern at
//!    the first estimate by a margin above what noise alone gains ([`Refusal::NotBetter`]). Without
//!    the first, a fit can slide the pattern onto a reflection and stay there: on the
//!    simulator's rig effects about one fix in 700 was a refit 11-22 samples late, presented as
//!    good. A kept refit reports the residual's peak before it when that stands above the
//!    noise ([`Refined::precursor_sample`]), and [`PathRefiner::pattern_energy`] prices any
//!    position's predicted pattern, so that the pipeline can weigh a shadowed direct path there.
//!
//! All buffers are sized in [`PathRefiner::new`]; refining allocates nothing.

use num_complex::{Complex32, Complex64};

use crate::core::signal::fine_block::FineBlock;
use crate::core::signal::matched_filter::MatchedFilter;

/// Paths this many samples or more after the direct path are left out: their chirps overlap
/// the direct one by less than the kernel's main lobe carries.
const HORIZON_SAMPLES: f64 = 260.0;
/// Paths fitted at most (the earliest ones).
pub const MAX_PATHS: usize = 16;
/// How far (samples) the predicted pattern is slid around the first estimate: the arrivals
/// stage may take a reflection 9 samples late for the direct path when the surface image
/// nearly cancels it; and every pass slides it as far, since a pass that took a wrong shift
/// can find the right one from the next pass's better-predicted pattern.
const MAX_SHIFT_SAMPLES: i64 = 10;
/// Whole shifts searched.
const SHIFTS: usize = 2 * MAX_SHIFT_SAMPLES as usize + 1;
/// How far (samples) beyond the slid pattern the fit may move a delay.
const FIT_MARGIN_SAMPLES: i64 = 8;
/// How far (samples) before the fitted direct path the residual is searched for an earlier
/// one: a refit that lands on a reflection does so 11-22 samples late (the simulator's rig
/// effects), and the chirp's reflections that a pattern can be mistaken for lie within this.
const PRECURSOR_SAMPLES: i64 = 26;
/// Lags next to the fitted direct path that the precursor search leaves out: within them the
/// residual is the direct path's own misfit (a pulse a little unlike the template), not
/// another path. A quarter of the correlation envelope's main lobe (about 24 samples).
const PRECURSOR_GUARD_SAMPLES: i64 = 6;
/// Correlation lags held for one chirp: the precursor search, every shift of every predicted
/// path, and the margin.
const BLOCK_LAGS: usize =
    (2 * (MAX_SHIFT_SAMPLES + FIT_MARGIN_SAMPLES) + PRECURSOR_SAMPLES) as usize + HORIZON_SAMPLES as usize + 1;
/// A refit that moves the arrival by more than this (samples) must earn it (see
/// [`NOT_BETTER_MARGIN`]); within it both estimates are inside each other's error.
const MOVE_TO_EARN_SAMPLES: f64 = 1.0;
/// The energy a refit that moved must explain beyond the same predicted pattern at the first
/// estimate, in units of what one complex path's least squares gain from noise alone (the noise
/// correlation's variance over the kernel's peak, so one real parameter gains half a unit): the
/// 95 % point of χ²(1), halved. A move that gains less is one the data cannot tell from the
/// first estimate. On the simulator's rig effects (`fishloc eval --effects all --list`, both
/// seed sets, 40-10 dB, some 31,000 refits) it refused none: there every move the shift search
/// makes is well supported. It guards a chirp barely above the threshold, which noise can pull
/// a few samples.
const NOT_BETTER_MARGIN: f64 = 1.92;
/// Predicted paths closer than this (samples) are fitted as one.
pub const MIN_SEPARATION_SAMPLES: f64 = 1.0;
/// Levenberg–Marquardt: iterations at most, the largest step per iteration (samples), and the
/// step (samples) below which the delays count as settled.
const MAX_ITERATIONS: usize = 30;
const MAX_STEP_SAMPLES: f64 = 1.0;
/// Damping: the first λ, and how many times one iteration may raise it before giving up.
const FIRST_LAMBDA: f64 = 1e-3;
const MAX_DAMPING_TRIES: usize = 8;
const SETTLED_SAMPLES: f64 = 1e-2;
/// Relative ridge on the Gram matrix: keeps two paths that drift together solvable.
const RIDGE: f64 = 1e-5;

/// Delays and amplitudes (real and imaginary parts) of the most paths.
const MAX_PARAMS: usize = 3 * MAX_PATHS;
const ZERO: Complex64 = Complex64::new(0.0, 0.0);

/// Why a refit is not kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The fit is ill-posed: no usable start, a singular Gram matrix, a delay out of the block,
    /// or a direct-path delay with no finite Cramér–Rao bound (a path the fit put within about
    /// a sample and a half of it can take up its timing through its free amplitude).
    IllPosed,
    /// The fitted direct path is weaker than `first_path_fraction` of the strongest path, or
    /// the fit wandered beyond the shifts searched.
    NoDirectPath,
    /// The residual holds a path before the fitted direct one, as strong as a direct path can
    /// be: the pattern sits on a reflection.
    EarlierPath,
    /// It moved the arrival by more than a sample but explains the chirp no better, by the
    /// margin, than the pattern at the first estimate.
    NotBetter,
}

impl Refusal {
    /// Every reason, in the order `fishloc eval` counts them.
    pub const ALL: [Refusal; 4] = [
        Refusal::EarlierPath,
        Refusal::NotBetter,
        Refusal::NoDirectPath,
        Refusal::IllPosed,
    ];

    /// The name records use.
    pub fn code(self) -> &'static str {
        match self {
            Refusal::IllPosed => "ill_posed",
            Refusal::NoDirectPath => "no_direct_path",
            Refusal::EarlierPath => "earlier_path",
            Refusal::NotBetter => "not_better",
        }
    }
}

/// How refits fared, counted over a [`crate::core::pipeline::Locator`]'s life: every refit
/// tried, and why those not kept were refused ([`Refusal::ALL`] order). A refit refused for an
/// earlier path is tried again from that path and counted again.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefitCounts {
    pub tried: u64,
    pub refused: [u64; 4],
    /// Refits from an earlier path that were kept.
    pub kept_from_earlier_path: u64,
    /// Fixes whose arrival was moved to a weak earlier path by the multipath it predicts
    /// ([`crate::core::pipeline`], a shadowed direct path).
    pub moved_to_earlier_path: u64,
    /// Fixes where such a move was weighed, and of them those whose best alternative explained
    /// more than each of [`ALTERNATIVE_RATIOS`] times the fix's multipath energy.
    pub weighed: u64,
    pub alternative_above: [u64; ALTERNATIVE_RATIOS.len()],
}

/// The ratios of an alternative fix's multipath energy to the fix's that [`RefitCounts`] counts
/// (the pipeline's margin is one of them).
pub const ALTERNATIVE_RATIOS: [f64; 4] = [1.02, 1.05, 1.1, 1.2];

impl RefitCounts {
    /// Counts one refit's result; `retry` when it started from an earlier path.
    pub fn count(&mut self, result: &Result<Refined, Refusal>, retry: bool) {
        self.tried += 1;
        match result {
            Ok(_) => self.kept_from_earlier_path += u64::from(retry),
            Err(why) => self.refused[Refusal::ALL.iter().position(|w| w == why).unwrap_or(0)] += 1,
        }
    }

    /// Adds `other`'s counts.
    pub fn add(&mut self, other: &RefitCounts) {
        self.tried += other.tried;
        self.refused.iter_mut().zip(other.refused).for_each(|(a, b)| *a += b);
        self.kept_from_earlier_path += other.kept_from_earlier_path;
        self.moved_to_earlier_path += other.moved_to_earlier_path;
        self.weighed += other.weighed;
        self.alternative_above
            .iter_mut()
            .zip(other.alternative_above)
            .for_each(|(a, b)| *a += b);
    }

    /// Counts one fix whose earlier paths were weighed, the best alternative's energy `ratio`
    /// times the fix's (0 when none was solved).
    pub fn count_weighed(&mut self, ratio: f64) {
        self.weighed += 1;
        for (count, above) in self.alternative_above.iter_mut().zip(ALTERNATIVE_RATIOS) {
            *count += u64::from(ratio > above);
        }
    }

    /// "N tried; refused earlier_path N, ...; kept from an earlier path N; earlier paths weighed
    /// in N fixes, ...; fixes moved to an earlier path N", as the evaluations print it.
    pub fn summary(&self) -> String {
        let refused: Vec<String> = Refusal::ALL
            .iter()
            .zip(&self.refused)
            .map(|(why, n)| format!("{} {n}", why.code()))
            .collect();
        let above: Vec<String> = ALTERNATIVE_RATIOS
            .iter()
            .zip(&self.alternative_above)
            .map(|(ratio, n)| format!("x{ratio} {n}"))
            .collect();
        format!(
            "{} tried; refused {}; kept from an earlier path {}; earlier paths weighed in {} fixes, the \
             best alternative's multipath energy above {}; fixes moved to an earlier path {}",
            self.tried,
            refused.join(", "),
            self.kept_from_earlier_path,
            self.weighed,
            above.join(", "),
            self.moved_to_earlier_path
        )
    }

    /// The counts since `before`.
    pub fn since(&self, before: &RefitCounts) -> RefitCounts {
        RefitCounts {
            tried: self.tried - before.tried,
            refused: std::array::from_fn(|i| self.refused[i] - before.refused[i]),
            kept_from_earlier_path: self.kept_from_earlier_path - before.kept_from_earlier_path,
            moved_to_earlier_path: self.moved_to_earlier_path - before.moved_to_earlier_path,
            weighed: self.weighed - before.weighed,
            alternative_above: std::array::from_fn(|i| self.alternative_above[i] - before.alternative_above[i]),
        }
    }
}

/// A refined direct-path arrival.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    /// Fractional recording sample where the direct-path chirp starts.
    pub sample: f64,
    /// Paths fitted.
    pub paths: usize,
    /// The Cramér–Rao bound of `sample` (samples, 1-sigma) in the fitted model, every path's
    /// amplitude estimated with it: a reflection overlapping the direct path widens it where a
    /// lone path's bound at the same SNR would not. The reflections' delays are taken as known
    /// (their predicted pattern), so it is a lower bound: in a dense six-path cluster 0.6 of
    /// the refits' spread (a unit test below). With every delay free it was 1.2 times the spread
    /// there, but on the ideal simulator it down-weighted arrivals that were right to the
    /// millimetre, and 20 dB fixes grew fourfold (`fishloc eval`: p95 4.6 -> 18 cm).
    pub sigma_samples: f64,
    /// Where the residual before the direct path peaks, when that peak stands above the noise
    /// (`path_threshold`) though below what a direct path beside the strongest may be: a weak
    /// path there may be the true direct one, shadowed, and this one a reflection
    /// ([`crate::core::pipeline`] weighs the two by the multipath each fix predicts).
    pub precursor_sample: Option<f64>,
}

/// What a fitted path must hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineSettings {
    /// The direct path's amplitude, at least, as a fraction of the strongest path's.
    pub first_path_fraction: f64,
    /// A reflection's correlation peak, at least (the fine correlation's units: the detection
    /// threshold above its noise rms); fainter ones are dropped from the model.
    pub path_threshold: f64,
    /// The fine correlation's noise rms (its units).
    pub noise_rms: f64,
}

/// Refits arrivals; owns every buffer it needs.
pub struct PathRefiner {
    /// Fine correlation around the chirp being refined.
    block: FineBlock,
    /// Path delays: fractional recording samples where each path's chirp starts.
    delays: Vec<f64>,
    trial: Vec<f64>,
    /// Each path's correlation at each whole shift (path-major), for the shift search.
    along: Vec<Option<Complex64>>,
    /// Fine correlation and its slope at each delay.
    projections: Vec<Complex64>,
    projection_slopes: Vec<Complex64>,
    /// The Gram matrix without its ridge (K×K, lower triangle) and its Cholesky factor.
    gram: Vec<Complex64>,
    factor: Vec<Complex64>,
    amplitudes: Vec<Complex64>,
    /// K_w′(d_p − d_q) (K×K).
    slopes: Vec<Complex64>,
    normal: Vec<f64>,
    /// The damped normal matrix and right-hand side being solved (n×n, packed).
    damped: Vec<f64>,
    rhs: Vec<f64>,
    gradient: Vec<f64>,
    step: Vec<f64>,
    /// Where [`PathRefiner::precursor_peak`] last found its peak.
    precursor_sample: f64,
}

impl PathRefiner {
    pub fn new(mf: &MatchedFilter) -> PathRefiner {
        PathRefiner {
            block: mf.fine_block(BLOCK_LAGS),
            delays: Vec::with_capacity(MAX_PATHS),
            trial: Vec::with_capacity(MAX_PATHS),
            along: vec![None; MAX_PATHS * SHIFTS],
            projections: vec![ZERO; MAX_PATHS],
            projection_slopes: vec![ZERO; MAX_PATHS],
            gram: vec![ZERO; MAX_PATHS * MAX_PATHS],
            factor: vec![ZERO; MAX_PATHS * MAX_PATHS],
            amplitudes: vec![ZERO; MAX_PATHS],
            slopes: vec![ZERO; MAX_PATHS * MAX_PATHS],
            normal: vec![0.0; MAX_PARAMS * MAX_PARAMS],
            damped: vec![0.0; MAX_PARAMS * MAX_PARAMS],
            rhs: vec![0.0; MAX_PARAMS],
            gradient: vec![0.0; MAX_PARAMS],
            step: vec![0.0; MAX_PATHS],
            precursor_sample: f64::NAN,
        }
    }

    /// Refits the chirp whose direct path was first estimated at `first` (fractional sample of
    /// `x`) with paths at `relative` samples after it (ascending, starting at 0; those beyond
    /// the horizon and all but the first [`MAX_PATHS`] are ignored), and puts the refit on
    /// probation (module doc, step 3).
    pub fn refine(
        &mut self,
        mf: &MatchedFilter,
        x: &[f32],
        first: f64,
        relative: &[f64],
        settings: &RefineSettings,
    ) -> Result<Refined, Refusal> {
        let RefineSettings {
            first_path_fraction,
            path_threshold,
            noise_rms,
        } = *settings;
        if !first.is_finite() || first.abs() > 1e12 || relative.first() != Some(&0.0) {
            return Err(Refusal::IllPosed);
        }
        self.block.compute(
            x,
            first.round() as i64 - MAX_SHIFT_SAMPLES - FIT_MARGIN_SAMPLES - PRECURSOR_SAMPLES,
        );
        let pattern = modelled(relative);

        // 1. Shift: one Gram matrix for every shift.
        self.delays.clear();
        self.delays.extend(pattern.iter().map(|r| first + r));
        if !self.factor_gram(mf) {
            return Err(Refusal::IllPosed);
        }
        // Whole samples first, then the half samples either side of the best (the cost varies
        // on the scale of the band's envelope, some five samples).
        let mut best = (f64::INFINITY, 0.0f64);
        let at_first = self.consider_whole_shifts(first, pattern, &mut best);
        let centre = best.1;
        self.consider_shifts(first, pattern, [centre - 0.5, centre + 0.5].into_iter(), &mut best);
        if best.0 == f64::INFINITY {
            return Err(Refusal::IllPosed);
        }
        self.delays.clear();
        self.delays.extend(pattern.iter().map(|r| first + best.1 + r));

        // 2. Fit, then again without the predicted paths that hold nothing above the noise
        // (a boundary that does not reflect, a tank model that predicts too much), and with
        // one of two paths the fit brought together: left in, they would trade energy with
        // the direct path. The earliest path kept is the direct one.
        let cost = self.fit(mf).ok_or(Refusal::IllPosed)?;
        // What the move gained: the full pattern fitted against the same pattern at `first`.
        let gained = at_first.map_or(f64::INFINITY, |c| c - cost);
        let least = path_threshold / f64::from(mf.kernel_peak());
        // Each round drops at least one path, so this ends.
        while self.prune(least) {
            if self.delays.is_empty() {
                return Err(Refusal::NoDirectPath);
            }
            self.fit(mf).ok_or(Refusal::IllPosed)?;
        }
        let k = self.delays.len();
        let strongest = self.amplitudes[..k].iter().fold(0.0f64, |m, a| m.max(a.norm()));
        if !(strongest > 0.0 && self.amplitudes[0].norm() >= first_path_fraction * strongest) {
            return Err(Refusal::NoDirectPath);
        }
        let sample = self.delays[0];
        if (sample - first).abs() > MAX_SHIFT_SAMPLES as f64 + 1.0 {
            return Err(Refusal::NoDirectPath);
        }

        // 3. Probation. An earlier path counts when it stands above the detection threshold and
        // is as strong as a direct path may be beside the strongest.
        let direct_could_be = path_threshold.max(first_path_fraction * strongest * f64::from(mf.kernel_peak()));
        let precursor = self.precursor_peak(mf, sample);
        if precursor >= direct_could_be {
            return Err(Refusal::EarlierPath);
        }
        let precursor_sample = (precursor >= path_threshold).then_some(self.precursor_sample);
        if (sample - first).abs() > MOVE_TO_EARN_SAMPLES {
            let noise_gain = noise_rms * noise_rms / f64::from(mf.band_kernel_at(0.0).re);
            if gained < NOT_BETTER_MARGIN * noise_gain {
                return Err(Refusal::NotBetter);
            }
        }
        let sigma_samples = self.direct_delay_sigma(mf, noise_rms).ok_or(Refusal::IllPosed)?;
        Ok(Refined {
            sample,
            paths: k,
            sigma_samples,
            precursor_sample,
        })
    }

    /// The energy of the chirp in `x` at `direct` that the pattern `relative` (delays after the
    /// direct path, as [`PathRefiner::refine`] takes them) explains with its delays as predicted
    /// and its amplitudes least squares: how well one position's predicted multipath accounts
    /// for the chirp. The same units for any `direct`, so two positions' patterns compare.
    /// `None` when the pattern is ill-posed.
    pub fn pattern_energy(&mut self, mf: &MatchedFilter, x: &[f32], direct: f64, relative: &[f64]) -> Option<f64> {
        if !direct.is_finite() || direct.abs() > 1e12 || relative.first() != Some(&0.0) {
            return None;
        }
        self.block.compute(
            x,
            direct.round() as i64 - MAX_SHIFT_SAMPLES - FIT_MARGIN_SAMPLES - PRECURSOR_SAMPLES,
        );
        let pattern = modelled(relative);
        self.delays.clear();
        self.delays.extend(pattern.iter().map(|r| direct + r));
        if !self.factor_gram(mf) {
            return None;
        }
        self.shift_cost().map(|cost| -cost)
    }

    /// The direct path's delay sigma (samples) from the fit's Fisher information at its optimum
    /// ([`Refined::sigma_samples`]): with white noise of variance s² per sample the parameters'
    /// covariance is s²·N⁻¹, N the Gauss–Newton normal matrix in the direct delay and every
    /// amplitude, s² = σ_F² / (2·K(0)) for the fine correlation's noise rms σ_F. `None` when N
    /// is singular.
    fn direct_delay_sigma(&mut self, mf: &MatchedFilter, noise_rms: f64) -> Option<f64> {
        self.normal_equations(mf);
        let k = self.delays.len();
        // The direct delay and every amplitude: rows 0 and k..3k of N.
        let row = |i: usize| if i == 0 { 0 } else { k - 1 + i };
        let n = 2 * k + 1;
        for i in 0..n {
            for j in 0..n {
                self.damped[i * n + j] = self.normal[row(i) * MAX_PARAMS + row(j)];
            }
            self.rhs[i] = 0.0;
        }
        self.rhs[0] = 1.0;
        if !real_cholesky_solve(&mut self.damped, &mut self.rhs, n) {
            return None;
        }
        let sample_variance = noise_rms * noise_rms / (2.0 * f64::from(mf.band_kernel_at(0.0).re));
        Some((sample_variance * self.rhs[0]).sqrt())
    }

    /// The largest residual correlation at the whole lags from [`PRECURSOR_SAMPLES`] to
    /// [`PRECURSOR_GUARD_SAMPLES`] before `direct`, the fitted paths (with their current
    /// amplitudes) taken out: r(d) = F(d) − Σ_q K(d − d_q)·α_q; its lag is kept in
    /// `precursor_sample`.
    fn precursor_peak(&mut self, mf: &MatchedFilter, direct: f64) -> f64 {
        let k = self.delays.len();
        let mut peak = 0.0f64;
        for before in PRECURSOR_GUARD_SAMPLES..=PRECURSOR_SAMPLES {
            let lag = direct - before as f64;
            let Some(value) = self.block.value_at(lag) else {
                continue;
            };
            let modelled: Complex64 = (0..k)
                .map(|q| widen(mf.band_kernel_at(lag - self.delays[q])) * self.amplitudes[q])
                .sum();
            let residual = (value - modelled).norm();
            if residual > peak {
                peak = residual;
                self.precursor_sample = lag;
            }
        }
        peak
    }

    /// The delays (fractional samples of the recording, the direct path first) of the paths the
    /// last kept refit fitted: what a pulse calibration learns the pulse under.
    pub fn fitted_delays(&self) -> &[f64] {
        &self.delays
    }

    /// Where the last [`Refusal::EarlierPath`] found the earlier path (a fractional sample of
    /// the recording): a start for a refit from it.
    pub fn earlier_path_sample(&self) -> f64 {
        self.precursor_sample
    }

    /// Drops the paths with amplitudes below `least`, and of paths closer than
    /// [`MIN_SEPARATION_SAMPLES`] all but the strongest; leaves the rest in order of delay.
    /// True when it dropped any.
    fn prune(&mut self, least: f64) -> bool {
        let k = self.delays.len();
        // Insertion sort by delay: a fit may have swapped two paths.
        for j in 1..k {
            let mut i = j;
            while i > 0 && self.delays[i - 1] > self.delays[i] {
                self.delays.swap(i - 1, i);
                self.amplitudes.swap(i - 1, i);
                i -= 1;
            }
        }
        let mut kept = 0;
        for j in 0..k {
            let (delay, amplitude) = (self.delays[j], self.amplitudes[j]);
            if amplitude.norm() < least {
                continue;
            }
            if kept > 0 && delay - self.delays[kept - 1] < MIN_SEPARATION_SAMPLES {
                if amplitude.norm() > self.amplitudes[kept - 1].norm() {
                    self.delays[kept - 1] = delay;
                    self.amplitudes[kept - 1] = amplitude;
                }
                continue;
            }
            self.delays[kept] = delay;
            self.amplitudes[kept] = amplitude;
            kept += 1;
        }
        self.delays.truncate(kept);
        kept < k
    }

    /// Levenberg–Marquardt from the current delays; leaves the amplitudes of the result and
    /// returns its cost (the energy it explains, negated). `None` when the Gram matrix turns
    /// singular or a delay leaves the block.
    fn fit(&mut self, mf: &MatchedFilter) -> Option<f64> {
        let mut cost = self.evaluate(mf)?;
        let mut lambda = FIRST_LAMBDA;
        // Whether the factor and amplitudes are the current delays' (a rejected trial leaves
        // its own).
        let mut evaluated = true;
        'iterations: for _ in 0..MAX_ITERATIONS {
            self.normal_equations(mf);
            let k = self.delays.len();
            let mut accepted = false;
            for attempt in 0..MAX_DAMPING_TRIES {
                if !self.damped_step(k, lambda) {
                    lambda *= 10.0;
                    continue;
                }
                let largest = self.step[..k].iter().fold(0.0f64, |m, s| m.max(s.abs()));
                // An undamped-enough step this small: settled, no need to try it.
                if attempt == 0 && largest < SETTLED_SAMPLES {
                    break 'iterations;
                }
                std::mem::swap(&mut self.delays, &mut self.trial);
                self.delays.clear();
                self.delays
                    .extend(self.trial.iter().zip(&self.step).map(|(d, s)| d + s));
                match self.evaluate(mf) {
                    Some(c) if c <= cost => {
                        cost = c;
                        evaluated = true;
                        lambda = (lambda / 3.0).max(1e-12);
                        accepted = largest >= SETTLED_SAMPLES;
                        break;
                    }
                    _ => {
                        std::mem::swap(&mut self.delays, &mut self.trial);
                        evaluated = false;
                        lambda *= 4.0;
                    }
                }
            }
            if !accepted {
                break;
            }
        }
        if evaluated {
            return Some(cost);
        }
        self.evaluate(mf)
    }

    /// Cholesky-factors the paths' Gram matrix G_pq = K(d_p − d_q) (with a small ridge) into
    /// `factor`; false when it is not positive definite.
    fn factor_gram(&mut self, mf: &MatchedFilter) -> bool {
        let k = self.delays.len();
        let ridge = RIDGE * f64::from(mf.band_kernel_at(0.0).re);
        for p in 0..k {
            for q in 0..=p {
                let g = widen(mf.band_kernel_at(self.delays[p] - self.delays[q]));
                self.gram[p * MAX_PATHS + q] = g;
                self.factor[p * MAX_PATHS + q] = if p == q { Complex64::new(g.re + ridge, 0.0) } else { g };
            }
        }
        cholesky(&mut self.factor, k)
    }

    /// With the Gram matrix factored: the correlation at each delay, the least-squares
    /// amplitudes, and the residual energy less the recording's (the energy it explains,
    /// negated); `None` when a delay is outside the block.
    fn project(&mut self) -> Option<f64> {
        let k = self.delays.len();
        for (j, &d) in self.delays.iter().enumerate() {
            let (value, slope) = self.block.at(d)?;
            self.projections[j] = value;
            self.projection_slopes[j] = slope;
        }
        self.amplitudes[..k].copy_from_slice(&self.projections[..k]);
        forward_substitute(&self.factor, &mut self.amplitudes, k);
        back_substitute(&self.factor, &mut self.amplitudes, k);
        let explained: f64 = (0..k)
            .map(|j| (self.projections[j].conj() * self.amplitudes[j]).re)
            .sum();
        Some(-explained)
    }

    /// Slides `pattern` (delays after the direct path) to `first` + each shift and keeps in
    /// `best` the (cost, shift) that explains the most energy; the Gram matrix is factored.
    fn consider_shifts(
        &mut self,
        first: f64,
        pattern: &[f64],
        shifts: impl Iterator<Item = f64>,
        best: &mut (f64, f64),
    ) {
        for shift in shifts {
            self.delays.clear();
            self.delays.extend(pattern.iter().map(|r| first + shift + r));
            if let Some(cost) = self.shift_cost() {
                if cost < best.0 {
                    *best = (cost, shift);
                }
            }
        }
    }

    /// [`PathRefiner::consider_shifts`] for every whole shift up to [`MAX_SHIFT_SAMPLES`]: each
    /// path's correlation along the shifts first (one set of interpolation weights per path).
    /// Returns the cost at shift 0 (the pattern at `first`), when it is inside the block.
    fn consider_whole_shifts(&mut self, first: f64, pattern: &[f64], best: &mut (f64, f64)) -> Option<f64> {
        let k = pattern.len();
        for (j, r) in pattern.iter().enumerate() {
            let along = &mut self.along[j * SHIFTS..][..SHIFTS];
            self.block.values_along(first - MAX_SHIFT_SAMPLES as f64 + r, along);
        }
        let mut at_first = None;
        'shifts: for s in 0..SHIFTS {
            for j in 0..k {
                let Some(value) = self.along[j * SHIFTS + s] else {
                    continue 'shifts;
                };
                self.amplitudes[j] = value;
            }
            forward_substitute(&self.factor, &mut self.amplitudes, k);
            let cost = -self.amplitudes[..k].iter().map(|a| a.norm_sqr()).sum::<f64>();
            if s == MAX_SHIFT_SAMPLES as usize {
                at_first = Some(cost);
            }
            if cost < best.0 {
                *best = (cost, s as f64 - MAX_SHIFT_SAMPLES as f64);
            }
        }
        at_first
    }

    /// [`PathRefiner::project`]'s cost alone, for the shift search: with G = L·Lᴴ the energy
    /// explained is pᴴ·G⁻¹·p = |L⁻¹·p|², one triangular solve (into `amplitudes`, as scratch).
    fn shift_cost(&mut self) -> Option<f64> {
        let k = self.delays.len();
        for (a, &d) in self.amplitudes.iter_mut().zip(&self.delays) {
            *a = self.block.value_at(d)?;
        }
        forward_substitute(&self.factor, &mut self.amplitudes, k);
        Some(-self.amplitudes[..k].iter().map(|a| a.norm_sqr()).sum::<f64>())
    }

    /// [`PathRefiner::factor_gram`] and [`PathRefiner::project`] for the current delays.
    fn evaluate(&mut self, mf: &MatchedFilter) -> Option<f64> {
        if !self.factor_gram(mf) {
            return None;
        }
        self.project()
    }

    /// Gauss–Newton normal equations N = JᵀJ, g = Jᵀr in every delay and amplitude (real and
    /// imaginary parts), at the amplitudes from `evaluate`. With D_p = ∂a(· − d_p)/∂d_p:
    /// ⟨a_p, a_q⟩/2 = K(d_p − d_q), ⟨D_p, a_q⟩/2 = K′(d_p − d_q), ⟨D_p, D_q⟩/2 = −K″(d_p − d_q),
    /// ⟨D_p, x⟩ = F′(d_p). The amplitudes are least squares already, so only the delays'
    /// gradient is non-zero, but their block of N carries how the amplitudes follow the delays.
    fn normal_equations(&mut self, mf: &MatchedFilter) {
        let k = self.delays.len();
        let n = 3 * k;
        let normal = &mut self.normal;
        let mut set = |p: usize, q: usize, v: f64| {
            normal[p * MAX_PARAMS + q] = v;
            normal[q * MAX_PARAMS + p] = v;
        };
        for p in 0..n {
            self.gradient[p] = 0.0;
        }
        // K_w(-δ) = conj K_w(δ), so K_w′(-δ) = -conj K_w′(δ): one look-up per pair.
        for p in 0..k {
            for q in 0..=p {
                let delta = self.delays[p] - self.delays[q];
                let slope = widen(mf.band_kernel_slope_at(delta));
                self.slopes[p * MAX_PATHS + q] = slope;
                self.slopes[q * MAX_PATHS + p] = -slope.conj();
            }
        }
        for p in 0..k {
            let ap = self.amplitudes[p];
            // ⟨D_p, r⟩ with r the residual of the real recording.
            let mut slope_residual = self.projection_slopes[p];
            for q in 0..k {
                let sc = self.slopes[p * MAX_PATHS + q];
                slope_residual -= self.amplitudes[q] * sc;
                if q <= p {
                    let ss = -widen(mf.band_kernel_curvature_at(self.delays[p] - self.delays[q]));
                    set(p, q, (ap.conj() * self.amplitudes[q] * ss).re);
                    let cc = self.gram[p * MAX_PATHS + q];
                    set(k + p, k + q, cc.re);
                    set(2 * k + p, 2 * k + q, cc.re);
                    set(k + p, 2 * k + q, -cc.im);
                    set(2 * k + p, k + q, cc.im);
                }
                let sc = ap.conj() * sc;
                set(p, k + q, sc.re);
                set(p, 2 * k + q, -sc.im);
            }
            self.gradient[p] = -(ap.conj() * slope_residual).re;
        }
    }

    /// Solves (N + λ·diag N) δ = -g for the delays' steps into `step`, each clamped; false
    /// when the damped system is not positive definite.
    fn damped_step(&mut self, k: usize, lambda: f64) -> bool {
        let n = 3 * k;
        for p in 0..n {
            self.damped[p * n..][..n].copy_from_slice(&self.normal[p * MAX_PARAMS..][..n]);
            self.damped[p * n + p] *= 1.0 + lambda;
            self.rhs[p] = -self.gradient[p];
        }
        if !real_cholesky_solve(&mut self.damped, &mut self.rhs, n) {
            return false;
        }
        for (s, d) in self.step[..k].iter_mut().zip(&self.rhs) {
            *s = d.clamp(-MAX_STEP_SAMPLES, MAX_STEP_SAMPLES);
        }
        self.step[..k].iter().all(|s| s.is_finite())
    }
}

/// The part of `relative` (delays after the direct path, ascending) that
/// [`PathRefiner::refine`] fits: the paths within the horizon, at most [`MAX_PATHS`].
pub fn modelled(relative: &[f64]) -> &[f64] {
    let within = relative
        .iter()
        .take_while(|r| **r < HORIZON_SAMPLES)
        .take(MAX_PATHS)
        .count();
    &relative[..within]
}

fn widen(v: Complex32) -> Complex64 {
    Complex64::new(f64::from(v.re), f64::from(v.im))
}

/// In-place Cholesky of the Hermitian matrix whose lower triangle is in `a` (stride
/// [`MAX_PATHS`]), `k`×`k`: a = L·Lᴴ, L in the lower triangle with 1/L_jj on the diagonal
/// (the substitutions multiply by it: divisions are slow).
fn cholesky(a: &mut [Complex64], k: usize) -> bool {
    for j in 0..k {
        let mut d = a[j * MAX_PATHS + j].re;
        for m in 0..j {
            d -= a[j * MAX_PATHS + m].norm_sqr();
        }
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let inverse = 1.0 / d.sqrt();
        a[j * MAX_PATHS + j] = Complex64::new(inverse, 0.0);
        for i in j + 1..k {
            let mut s = a[i * MAX_PATHS + j];
            for m in 0..j {
                s -= a[i * MAX_PATHS + m] * a[j * MAX_PATHS + m].conj();
            }
            a[i * MAX_PATHS + j] = s * inverse;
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
        b[i] = s * l[i * MAX_PATHS + i].re;
    }
}

/// b ← L⁻ᴴ b.
fn back_substitute(l: &[Complex64], b: &mut [Complex64], k: usize) {
    for i in (0..k).rev() {
        let mut s = b[i];
        for m in i + 1..k {
            s -= l[m * MAX_PATHS + i].conj() * b[m];
        }
        b[i] = s * l[i * MAX_PATHS + i].re;
    }
}

/// Solves the real symmetric positive definite `a`·x = `b` in place (x into `b`); `a` is
/// `k`×`k`, packed. Row slices and four partial sums keep the inner products free of bounds
/// checks and of one serial chain of additions.
fn real_cholesky_solve(a: &mut [f64], b: &mut [f64], k: usize) -> bool {
    for j in 0..k {
        let (head, below) = a[..k * k].split_at_mut((j + 1) * k);
        let row_j = &mut head[j * k..];
        let d = row_j[j] - dot(&row_j[..j], &row_j[..j]);
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = d.sqrt();
        // The diagonal holds 1/L_jj: the solves below multiply (a division costs some twenty
        // multiplications' time).
        let inverse = 1.0 / d;
        row_j[j] = inverse;
        let row_j = &row_j[..j];
        for row_i in below.chunks_exact_mut(k) {
            row_i[j] = (row_i[j] - dot(&row_i[..j], row_j)) * inverse;
        }
    }
    for i in 0..k {
        let row = &a[i * k..][..k];
        b[i] = (b[i] - dot(&row[..i], &b[..i])) * row[i];
    }
    // Lᵀ·x = y by rows of L: once x_i is known, take it out of every earlier equation.
    for i in (0..k).rev() {
        let row = &a[i * k..][..i + 1];
        let x = b[i] * row[i];
        b[i] = x;
        for (bm, l) in b[..i].iter_mut().zip(&row[..i]) {
            *bm -= l * x;
        }
    }
    true
}

/// Σ x·y with four partial sums.
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (xc, yc) = (x.chunks_exact(4), y.chunks_exact(4));
    let tail: f64 = xc.remainder().iter().zip(yc.remainder()).map(|(a, b)| a * b).sum();
    for (xs, ys) in xc.zip(yc) {
        for l in 0..4 {
            acc[l] += xs[l] * ys[l];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    const SETTINGS: RefineSettings = RefineSettings {
        first_path_fraction: 0.2,
        path_threshold: 0.0,
        noise_rms: 0.0,
    };
    use crate::core::signal::chirp::Chirp;
    use rand::{Rng, SeedableRng};

    /// The chirp at `start` and each (delay, gain) path after it, plus white noise of rms `noise`.
    fn recording(chirp: &Chirp, start: f64, paths: &[(f64, f64)], noise: f32) -> Vec<f32> {
        recording_seeded(chirp, start, paths, noise, 5)
    }

    /// [`recording`] with the noise drawn from `seed`.
    fn recording_seeded(chirp: &Chirp, start: f64, paths: &[(f64, f64)], noise: f32, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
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
        let chirp = Chirp::localization(&crate::config::Config::default().setup());
        let mf = MatchedFilter::new(&chirp, 4000);
        (chirp, mf)
    }

    #[test]
    fn finds_the_direct_path_under_a_stronger_image_from_a_start_samples_off() {
        let (chirp, mf) = setup();
        let start = 1500.37;
        let x = recording(&chirp, start, &CLUSTER, 0.003);
        let relative: Vec<f64> = CLUSTER.iter().map(|p| p.0).collect();
        let mut refiner = PathRefiner::new(&mf);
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
        let refined = PathRefiner::new(&mf)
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
        let mut r = PathRefiner::new(&mf);
        let refined = r.refine(&mf, &x, start + 1.5, &relative, &settings).unwrap();
        assert!((refined.sample - start).abs() < 0.05, "{refined:?}");
        assert_eq!(refined.paths, 2);
    }

    #[test]
    fn silence_and_a_pattern_without_its_direct_path_are_refused() {
        let (chirp, mf) = setup();
        let mut refiner = PathRefiner::new(&mf);
        let relative: Vec<f64> = CLUSTER.iter().map(|p| p.0).collect();
        assert!(refiner
            .refine(&mf, &vec![0.0; 4000], 1500.0, &relative, &SETTINGS)
            .is_err());
        let x = recording(&chirp, 1500.0, &CLUSTER, 0.003);
        assert!(refiner.refine(&mf, &x, 1500.0, &relative[1..], &SETTINGS).is_err());
        assert_eq!(
            refiner.refine(&mf, &x, f64::NAN, &relative, &SETTINGS),
            Err(Refusal::IllPosed)
        );
    }

    #[test]
    fn a_pattern_slid_onto_a_reflection_is_refused_and_refit_from_the_earlier_path() {
        let (chirp, mf) = setup();
        let start = 1700.4;
        // A weak direct path, a reflection three times stronger 20 samples behind it, and a
        // first estimate on the reflection: the one-path pattern fits there best.
        let x = recording(&chirp, start, &[(0.0, 0.3), (20.0, 0.9)], 0.003);
        let mut refiner = PathRefiner::new(&mf);
        let refit = refiner.refine(&mf, &x, start + 20.0, &[0.0], &SETTINGS);
        assert_eq!(refit, Err(Refusal::EarlierPath));
        let earlier = refiner.earlier_path_sample();
        assert!((earlier - start).abs() <= 1.0, "{earlier}");
        let refined = refiner.refine(&mf, &x, earlier, &[0.0, 20.0], &SETTINGS).unwrap();
        assert!((refined.sample - start).abs() < 0.1, "{refined:?}");
    }

    #[test]
    fn a_weak_path_before_a_kept_refit_is_reported_and_the_true_pattern_explains_more() {
        let (chirp, mf) = setup();
        let start = 1650.2;
        // A direct path shadowed to a tenth of its reflection 13 samples behind: too weak beside
        // the strongest to refuse the refit on the reflection, but well above the noise.
        let paths = [(0.0, 0.06), (13.0, 0.6), (29.0, -0.3)];
        let x = recording(&chirp, start, &paths, 0.003);
        let noise_rms = 0.003 * (2.0 * chirp.samples().iter().map(|v| v * v).sum::<f32>()).sqrt();
        let settings = RefineSettings {
            path_threshold: f64::from(noise_rms) * 5.0,
            noise_rms: f64::from(noise_rms),
            ..SETTINGS
        };
        let mut refiner = PathRefiner::new(&mf);
        // The pattern of a fix that took the reflection for the direct path.
        let wrong = [0.0, 16.0];
        let refined = refiner.refine(&mf, &x, start + 13.0, &wrong, &settings).unwrap();
        assert!((refined.sample - (start + 13.0)).abs() < 0.5, "{refined:?}");
        let earlier = refined.precursor_sample.expect("the shadowed direct path is reported");
        assert!((earlier - start).abs() <= 1.0, "{earlier}");
        // The true pattern at the true start explains more of the chirp than the wrong one at
        // the reflection, by about the weak path's share of the energy (0.06² of 0.06² + 0.6² +
        // 0.3², 0.8 %; in a fix it is the other chirps' patterns that tell the two apart), and
        // the wrong one slid early explains far less than either.
        let truth: Vec<f64> = paths.iter().map(|p| p.0).collect();
        let right = refiner.pattern_energy(&mf, &x, start, &truth).unwrap();
        let taken = refiner.pattern_energy(&mf, &x, start + 13.0, &wrong).unwrap();
        let slid = refiner.pattern_energy(&mf, &x, start, &wrong).unwrap();
        let gained = right / taken - 1.0;
        assert!((0.004..0.012).contains(&gained), "{right} {taken}");
        assert!(slid < 0.8 * taken, "{slid} {taken}");
        assert_eq!(refiner.pattern_energy(&mf, &x, f64::NAN, &truth), None);
        // Without a weak path before it, nothing is reported.
        let clean = recording(&chirp, start, &paths[1..], 0.003);
        let refined = refiner.refine(&mf, &clean, start + 13.0, &wrong, &settings).unwrap();
        assert_eq!(refined.precursor_sample, None, "{refined:?}");
    }

    #[test]
    fn the_counts_bin_each_weighed_fix_by_its_best_alternative_and_add_up() {
        let mut counts = RefitCounts::default();
        counts.count(&Err(Refusal::NoDirectPath), false);
        let before = counts;
        counts.count_weighed(1.07);
        counts.count_weighed(0.0);
        counts.moved_to_earlier_path += 1;
        let since = counts.since(&before);
        assert_eq!(
            (since.tried, since.weighed, since.alternative_above),
            (0, 2, [1, 1, 0, 0])
        );
        let mut total = before;
        total.add(&since);
        assert_eq!(total, counts);
        assert!(
            counts.summary().ends_with(
                "earlier paths weighed in 2 fixes, the best alternative's multipath energy above x1.02 1, \
                 x1.05 1, x1.1 0, x1.2 0; fixes moved to an earlier path 1"
            ),
            "{}",
            counts.summary()
        );
        assert!(counts.summary().contains("no_direct_path 1"), "{}", counts.summary());
    }

    #[test]
    fn a_move_the_chirp_does_not_support_is_refused() {
        let (chirp, mf) = setup();
        let noise = 0.003;
        let noise_rms = noise * (2.0 * chirp.samples().iter().map(|v| v * v).sum::<f32>()).sqrt();
        let settings = RefineSettings {
            noise_rms: f64::from(noise_rms),
            path_threshold: 3.0 * f64::from(noise_rms),
            ..SETTINGS
        };
        let start = 1600.2;
        let mut refiner = PathRefiner::new(&mf);
        // From starts 1.2-1.6 samples off: a chirp just above the threshold does not tell them
        // from the truth; a strong one does.
        let trials = |gain: f64, refiner: &mut PathRefiner| -> Vec<Result<Refined, Refusal>> {
            let x = recording(&chirp, start, &[(0.0, gain)], noise);
            [-1.6, -1.4, -1.2, 1.2, 1.4, 1.6]
                .iter()
                .map(|off| refiner.refine(&mf, &x, start + off, &[0.0], &settings))
                .collect()
        };
        let weak = trials(0.0009, &mut refiner);
        assert!(weak.contains(&Err(Refusal::NotBetter)), "{weak:?}");
        let strong = trials(0.3, &mut refiner);
        assert!(
            strong.iter().all(|r| r.is_ok_and(|r| (r.sample - start).abs() < 0.05)),
            "{strong:?}"
        );
    }

    #[test]
    fn the_reported_sigma_bounds_the_spread_of_refits_over_noise() {
        let (chirp, mf) = setup();
        let noise = 0.01;
        let noise_rms = noise * (2.0 * chirp.samples().iter().map(|v| v * v).sum::<f32>()).sqrt();
        let settings = RefineSettings {
            noise_rms: f64::from(noise_rms),
            path_threshold: 3.0 * f64::from(noise_rms),
            ..SETTINGS
        };
        let relative: Vec<f64> = CLUSTER.iter().map(|p| p.0).collect();
        let mut refiner = PathRefiner::new(&mf);
        let mut spread = |paths: &[(f64, f64)], relative: &[f64]| {
            let start = 1500.3;
            let (mut errors, mut sigmas) = (Vec::new(), Vec::new());
            for seed in 0..200 {
                let x = recording_seeded(&chirp, start, paths, noise, seed);
                if let Ok(r) = refiner.refine(&mf, &x, start + 0.5, relative, &settings) {
                    errors.push(r.sample - start);
                    sigmas.push(r.sigma_samples);
                }
            }
            assert!(errors.len() >= 190, "{} paths: {} refits", paths.len(), errors.len());
            let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
            (rms, sigmas.iter().sum::<f64>() / sigmas.len() as f64)
        };
        // A lone path: the bound is the spread (measured 0.0140 and 0.0140 samples).
        let (rms, sigma) = spread(&CLUSTER[..1], &relative[..1]);
        assert!(
            (rms / sigma - 1.0).abs() < 0.2,
            "one path: rms {rms:.4} vs sigma {sigma:.4}"
        );
        // Six overlapping paths: the amplitudes' coupling widens it sixfold, but the reflections'
        // delays are taken as known, so it stays below the spread (0.058 against 0.095).
        let (rms, cluster_sigma) = spread(&CLUSTER, &relative);
        assert!(
            cluster_sigma > 3.0 * sigma,
            "{cluster_sigma:.4} vs a lone path's {sigma:.4}"
        );
        assert!(
            cluster_sigma <= rms && cluster_sigma >= 0.5 * rms,
            "six paths: rms {rms:.4} vs sigma {cluster_sigma:.4}"
        );
    }
}
