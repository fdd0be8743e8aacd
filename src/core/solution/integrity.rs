//! Integrity: the chi-square residual test and fault exclusion.
//!
//! Input: a fit's weighted residual sum of squares, how many observations it used and the
//! false-alarm probability; for exclusion, measurements whose full fit failed the test (and which
//! of them the caller suspects).
//! Output: a [`ResidualTest`] (statistic, threshold, degrees of freedom, verdict); the best fit
//! without one measurement (or one suspect), when that fit passes its own test.

use serde::Serialize;

use super::{assemble, fit, Measurement, PreviousFix, Solution, SolverSettings, MIN_MEASUREMENTS};

/// Chi-square test of sum((r_i / sigma_i)^2) (the depth's included) with dof = observations - 4.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ResidualTest {
    pub statistic: f64,
    pub threshold: f64,
    pub dof: usize,
    pub passed: bool,
}

/// The test of a fit with weighted residual sum of squares `chi_square` over `observations`
/// (used pseudoranges, plus one for a depth); `None` when four (or fewer) leave no redundancy to
/// test.
pub(super) fn residual_test(
    chi_square: f64,
    observations: usize,
    false_alarm_probability: f64,
) -> Option<ResidualTest> {
    (observations > MIN_MEASUREMENTS).then(|| {
        let dof = observations - MIN_MEASUREMENTS;
        let threshold = chi_square_quantile_upper(false_alarm_probability, dof);
        ResidualTest {
            statistic: chi_square,
            threshold,
            dof,
            passed: chi_square <= threshold,
        }
    })
}

/// The fit of every measurement but `excluded`, assembled with its residual test.
fn without(
    settings: &SolverSettings,
    measurements: &[Measurement],
    previous: Option<&PreviousFix>,
    excluded: usize,
) -> Option<Solution> {
    let mut used = vec![true; measurements.len()];
    used[excluded] = false;
    let fix = fit(settings, measurements, &used, None, previous).ok()?;
    assemble(settings, measurements, used, Some(excluded), None, &fix).ok()
}

/// Refits without each measurement in turn; the subset with the smallest statistic wins if it
/// passes its own test. Pseudoranges alone: see `super::solve_with_depth` for why not with a
/// depth.
pub(super) fn exclude_one(
    settings: &SolverSettings,
    measurements: &[Measurement],
    previous: Option<&PreviousFix>,
) -> Option<Solution> {
    let mut best: Option<Solution> = None;
    for excluded in 0..measurements.len() {
        let Some(candidate) = without(settings, measurements, previous, excluded) else {
            continue;
        };
        let statistic = |s: &Solution| s.residual_test.map_or(f64::INFINITY, |t| t.statistic);
        if best.as_ref().is_none_or(|b| statistic(&candidate) < statistic(b)) {
            best = Some(candidate);
        }
    }
    best.filter(|s| s.residual_test.is_some_and(|t| t.passed))
}

/// The fit without one of the `suspects` (input indices marked true) whose own residual test
/// passes, the smallest statistic winning; with five measurements a subset of four has no test,
/// so it stands only when exactly one measurement is suspect.
pub(super) fn exclude_suspect(
    settings: &SolverSettings,
    measurements: &[Measurement],
    previous: Option<&PreviousFix>,
    suspects: &[bool],
) -> Option<Solution> {
    let named: Vec<usize> = (0..measurements.len())
        .filter(|&k| suspects.get(k).copied().unwrap_or(false))
        .collect();
    let untestable = measurements.len() == MIN_MEASUREMENTS + 1;
    if named.is_empty() || (untestable && named.len() > 1) {
        return None;
    }
    let mut best: Option<Solution> = None;
    for &excluded in &named {
        let Some(candidate) = without(settings, measurements, previous, excluded) else {
            continue;
        };
        if candidate.residual_test.is_some_and(|t| !t.passed) {
            continue;
        }
        let statistic = |s: &Solution| s.residual_test.map_or(0.0, |t| t.statistic);
        if best.as_ref().is_none_or(|b| statistic(&candidate) < statistic(b)) {
            best = Some(candidate);
        }
    }
    best
}

/// The chi-square value exceeded with probability `upper_tail` at `dof` degrees of freedom (the
/// 1 - upper_tail quantile). Infinite for `upper_tail <= 0`, zero for `upper_tail >= 1`.
// Not statrs' `ChiSquared::inverse_cdf`: it inverts the CDF at 1 - upper_tail, which drops the
// tail's digits (relative error 1e-9 at a tail of 1e-9, 1.5 % at 1e-16, infinite below 1.1e-16,
// all valid false-alarm probabilities), and statrs 0.19 needs Rust 1.89, this crate 1.85. Newton
// on the survival function stays within 1e-13 and is about as fast (4 us here, statrs 3-6 us);
// either adds a few KB to the binary. The measurements: docs/PERFORMANCE.md (2026-12-17).
pub fn chi_square_quantile_upper(upper_tail: f64, dof: usize) -> f64 {
    if upper_tail.is_nan() || dof == 0 {
        return f64::NAN;
    }
    if upper_tail <= 0.0 {
        return f64::INFINITY;
    }
    if upper_tail >= 1.0 {
        return 0.0;
    }
    let a = dof as f64 / 2.0;
    let ln_gamma_a = ln_gamma(a);
    let survival = |x: f64| upper_regularized_gamma(a, x / 2.0);
    // The chi-square density, minus the survival function's slope.
    let density = |x: f64| ((a - 1.0) * (x / 2.0).ln() - x / 2.0 - ln_gamma_a).exp() / 2.0;
    let mut low = 0.0;
    let mut high = dof as f64 + 10.0;
    while survival(high) > upper_tail {
        low = high;
        high *= 2.0;
    }
    // Newton's method, kept inside the bisection bracket [low, high].
    let mut x = 0.5 * (low + high);
    for _ in 0..200 {
        let s = survival(x);
        if s > upper_tail {
            low = x;
        } else {
            high = x;
        }
        let newton = x + (s - upper_tail) / density(x);
        let next = if newton > low && newton < high {
            newton
        } else {
            0.5 * (low + high)
        };
        let settled = (next - x).abs() <= 1e-13 * next || high - low <= 1e-13 * high;
        x = next;
        if settled {
            break;
        }
    }
    x
}

/// Regularized upper incomplete gamma Q(a, x) = Gamma(a, x) / Gamma(a), for a >= 0.5.
fn upper_regularized_gamma(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let prefactor = (a * x.ln() - x - ln_gamma(a)).exp();
    if x < a + 1.0 {
        // Series for P(a, x): sum x^n / (a (a+1) ... (a+n)).
        let mut term = 1.0 / a;
        let mut sum = term;
        let mut denominator = a;
        for _ in 0..10_000 {
            denominator += 1.0;
            term *= x / denominator;
            sum += term;
            if term.abs() <= sum.abs() * 1e-17 {
                break;
            }
        }
        1.0 - prefactor * sum
    } else {
        // Continued fraction for Q(a, x), modified Lentz.
        const TINY: f64 = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let i = i as f64;
            let an = -i * (i - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() <= 1e-16 {
                break;
            }
        }
        prefactor * h
    }
}

/// ln Gamma(x) for x >= 0.5 (Lanczos, g = 7, 9 terms; relative error ~1e-15).
fn ln_gamma(x: f64) -> f64 {
    const COEFFICIENTS: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    let x = x - 1.0;
    let t = x + 7.5;
    let series = COEFFICIENTS[0] + (1..9).map(|i| COEFFICIENTS[i] / (x + i as f64)).sum::<f64>();
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + series.ln()
}
