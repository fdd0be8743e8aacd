//! Position solver: pseudoranges to known speakers → receiver position, clock bias and integrity.
//!
//! Input: [`SolverSettings`] (speaker positions in metres, the tank, limits) and one [`Measurement`]
//! per heard speaker: the pseudorange P_i = |X - S_i| + b (metres, b = receiver clock bias expressed
//! in metres) and its 1-sigma error.
//! Output: a [`Solution`] (position, bias, weighted covariance, DOPs, 95 % error radii, residuals,
//! the chi-square residual test and which speaker it excluded) or a [`Rejected`] whose typed
//! [`Rejection`] says why no fix is given, with the best attempt attached for diagnostics.
//!
//! Method: Bancroft's weighted closed form gives up to two start points; Gauss-Newton (iterative
//! weighted least squares on fixed-size 4x4 normal equations, Cholesky) refines each, and the
//! candidate inside the tank with the smaller weighted residual wins. With five or more speakers a
//! chi-square test on the normalised residuals guards integrity; with six or more a failed test
//! tries excluding each speaker in turn (RAIM-style fault exclusion).

use serde::Serialize;

use crate::core::geometry::Tank;
use crate::core::setup::Setup;

/// Unknowns x, y, z and b: a fix needs at least this many pseudoranges.
const MIN_MEASUREMENTS: usize = 4;
/// Speakers closer than this (rms, m) to their best-fit plane leave the fix mirror-ambiguous;
/// the same bound `config` applies to the configured speakers.
const MIN_OUT_OF_PLANE_M: f64 = 0.05;
/// A Cholesky pivot below this fraction of its diagonal entry marks the normal matrix singular: the
/// column is then within ~1e-6 rad of the span of the others (GDOP of order 1e6).
const RELATIVE_PIVOT_FLOOR: f64 = 1e-12;
/// Quadrature points over a quarter turn for the horizontal 95 % radius (the integrand is smooth
/// and periodic, so the midpoint rule converges exponentially).
const RADIUS_QUADRATURE_POINTS: usize = 64;
/// Probability content of the reported error radii.
const ERROR_PROBABILITY: f64 = 0.95;
/// Two-sided 95 % point of the standard normal distribution.
const NORMAL_95: f64 = 1.959_963_984_540_054;

type Mat4 = [[f64; 4]; 4];

/// One heard speaker's pseudorange.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Measurement {
    /// Index into [`SolverSettings::speakers`].
    pub speaker: usize,
    /// |X - S| + b, metres.
    pub pseudorange_m: f64,
    /// 1-sigma pseudorange error, metres; weights the measurement by 1/sigma^2.
    pub sigma_m: f64,
}

#[derive(Debug, Clone)]
pub struct SolverSettings {
    /// Speaker positions (m), indexed by [`Measurement::speaker`].
    pub speakers: Vec<[f64; 3]>,
    pub tank: Tank,
    /// A fix with a larger GDOP is rejected.
    pub gdop_limit: f64,
    /// Gauss-Newton iterations at most.
    pub max_iterations: usize,
    /// Converged when a Gauss-Newton step (x, y, z, b) is shorter than this (m).
    pub convergence_m: f64,
    /// False-alarm probability of the chi-square residual test.
    pub false_alarm_probability: f64,
}

impl SolverSettings {
    pub fn new(c: &Setup) -> Self {
        SolverSettings {
            speakers: c.speaker_positions(),
            tank: c.tank.clone(),
            gdop_limit: c.solver.gdop_limit,
            max_iterations: c.solver.max_iterations,
            convergence_m: c.solver.convergence_m,
            false_alarm_probability: c.solver.false_alarm_probability,
        }
    }
}

/// Dilutions of precision from G = (A^T A)^-1 with unit weights; the bias column is 1, so TDOP is
/// metres of bias per metre of range error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Dop {
    pub gdop: f64,
    pub pdop: f64,
    pub hdop: f64,
    pub vdop: f64,
    pub tdop: f64,
}

/// Position error implied by the weighted covariance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorEstimate {
    /// 1-sigma per axis (m).
    pub sigma_m: [f64; 3],
    /// Radius of the circle holding 95 % of the horizontal (x, y) Gaussian (m).
    pub horizontal_95_m: f64,
    /// 1.96 sigma_z (m).
    pub vertical_95_m: f64,
}

/// Chi-square test of sum((r_i / sigma_i)^2) with dof = used measurements - 4.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ResidualTest {
    pub statistic: f64,
    pub threshold: f64,
    pub dof: usize,
    pub passed: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Solution {
    pub position_m: [f64; 3],
    pub clock_bias_m: f64,
    /// (A^T W A)^-1 over (x, y, z, b), W = diag(1/sigma^2), m^2.
    pub covariance_m2: Mat4,
    pub dop: Dop,
    pub error: ErrorEstimate,
    /// Per input measurement, in input order: measured - predicted (m), also for an excluded one.
    pub residuals_m: Vec<f64>,
    /// Per input measurement: whether it entered the solution.
    pub used: Vec<bool>,
    /// Input index of the measurement excluded by the residual test.
    pub excluded: Option<usize>,
    /// Present when five or more measurements were used.
    pub residual_test: Option<ResidualTest>,
    /// Gauss-Newton iterations of the returned fit.
    pub iterations: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("only {heard} speaker(s) heard: a 3D fix with clock bias needs at least {needed}")]
    TooFewSpeakers { heard: usize, needed: usize },
    #[error(
        "degenerate geometry: the speakers are coplanar, collinear or coincident (or the normal matrix is \
         singular at the fix), so the position is not determined"
    )]
    Degenerate,
    #[error("a speaker position, pseudorange, sigma or setting is NaN or infinite")]
    NonFinite,
    #[error("the least-squares iteration did not converge within {iterations} iteration(s)")]
    Diverged { iterations: usize },
    #[error("GDOP {gdop:.2} exceeds the limit {limit}")]
    GdopExceeded { gdop: f64, limit: f64 },
    #[error(
        "fix ({:.3}, {:.3}, {:.3}) m lies outside the tank",
        position_m[0],
        position_m[1],
        position_m[2]
    )]
    OutsideTank { position_m: [f64; 3] },
    #[error(
        "residual test failed: chi-square statistic {statistic:.2} exceeds the threshold {threshold:.2} \
         ({dof} degree(s) of freedom)"
    )]
    ResidualTestFailed { statistic: f64, threshold: f64, dof: usize },
    #[error("measurement {index} names speaker {speaker}, but only {speakers} speaker(s) are configured")]
    UnknownSpeaker {
        index: usize,
        speaker: usize,
        speakers: usize,
    },
    #[error("measurement {index} has sigma {sigma_m} m: it must be positive")]
    NonPositiveSigma { index: usize, sigma_m: f64 },
}

impl Rejection {
    /// Stable machine-readable name of the reason.
    pub fn code(&self) -> &'static str {
        match self {
            Rejection::TooFewSpeakers { .. } => "too_few_speakers",
            Rejection::Degenerate => "degenerate",
            Rejection::NonFinite => "non_finite",
            Rejection::Diverged { .. } => "diverged",
            Rejection::GdopExceeded { .. } => "gdop",
            Rejection::OutsideTank { .. } => "outside_tank",
            Rejection::ResidualTestFailed { .. } => "residual_test",
            Rejection::UnknownSpeaker { .. } => "unknown_speaker",
            Rejection::NonPositiveSigma { .. } => "non_positive_sigma",
        }
    }
}

/// A refused fix: why, and the best attempt when one got far enough to be worth showing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("fix rejected: {reason}")]
pub struct Rejected {
    pub reason: Rejection,
    pub attempt: Option<Solution>,
}

impl From<Rejection> for Rejected {
    fn from(reason: Rejection) -> Self {
        Rejected { reason, attempt: None }
    }
}

/// A converged Gauss-Newton fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeastSquaresFix {
    /// x, y, z, b (m).
    pub state: [f64; 4],
    /// (A^T W A)^-1 at `state` (m^2).
    pub covariance_m2: Mat4,
    /// sum((r_i / sigma_i)^2) over the used measurements at `state`.
    pub chi_square: f64,
    pub iterations: usize,
}

/// Solves for position and clock bias, then applies the integrity checks (residual test with fault
/// exclusion, GDOP limit, tank walls).
// The Err path carries the attempted Solution by value, as the pipeline reports it; a fix is made
// once per cycle, so the size of the Result does not matter.
#[allow(clippy::result_large_err)]
pub fn solve(settings: &SolverSettings, measurements: &[Measurement]) -> Result<Solution, Rejected> {
    validate(settings, measurements)?;
    let all = vec![true; measurements.len()];
    let full_fit = fit(settings, measurements, &all)?;
    let full = assemble(settings, measurements, all, None, &full_fit)?;

    let chosen = match full.residual_test {
        Some(test) if !test.passed => {
            let fallback = if measurements.len() > MIN_MEASUREMENTS + 1 {
                exclude_one(settings, measurements)
            } else {
                None
            };
            match fallback {
                Some(solution) => solution,
                None => {
                    return Err(Rejected {
                        reason: Rejection::ResidualTestFailed {
                            statistic: test.statistic,
                            threshold: test.threshold,
                            dof: test.dof,
                        },
                        attempt: Some(full),
                    })
                }
            }
        }
        _ => full,
    };

    if chosen.dop.gdop > settings.gdop_limit {
        return Err(Rejected {
            reason: Rejection::GdopExceeded {
                gdop: chosen.dop.gdop,
                limit: settings.gdop_limit,
            },
            attempt: Some(chosen),
        });
    }
    if !settings.tank.admits_fix(chosen.position_m) {
        return Err(Rejected {
            reason: Rejection::OutsideTank {
                position_m: chosen.position_m,
            },
            attempt: Some(chosen),
        });
    }
    Ok(chosen)
}

/// Bancroft's closed-form solution of P_i = |X - S_i| + b, weighted least squares when
/// over-determined. Returns the (x, y, z, b) candidates (0, 1 or 2); for exact data one of them is
/// the true fix. `speakers[i]` is the position of the speaker behind `pseudoranges[i]`; slices of
/// unequal length, non-finite values or a singular system give no candidates.
pub fn bancroft(speakers: &[[f64; 3]], pseudoranges: &[f64], weights: &[f64]) -> Vec<[f64; 4]> {
    if speakers.len() != pseudoranges.len() || speakers.len() != weights.len() {
        return Vec::new();
    }
    let rows: Vec<Row> = speakers
        .iter()
        .zip(pseudoranges)
        .zip(weights)
        .map(|((&position, &pseudorange), &weight)| Row {
            position,
            pseudorange,
            weight,
        })
        .collect();
    bancroft_rows(&rows).unwrap_or_default()
}

/// Gauss-Newton from `start` = (x, y, z, b) over all `measurements`, until a step is shorter than
/// `settings.convergence_m` or `settings.max_iterations` steps were taken.
pub fn gauss_newton(
    settings: &SolverSettings,
    measurements: &[Measurement],
    start: [f64; 4],
) -> Result<LeastSquaresFix, Rejection> {
    validate(settings, measurements)?;
    if !start.iter().all(|v| v.is_finite()) {
        return Err(Rejection::NonFinite);
    }
    iterate(settings, measurements, &vec![true; measurements.len()], start)
}

/// DOPs of the speakers seen from `position` (geometry only). `None` when the geometry is singular,
/// a speaker sits at `position`, or a value is not finite.
pub fn dop_at(speakers: &[[f64; 3]], position: [f64; 3]) -> Option<Dop> {
    let mut normal = [[0.0; 4]; 4];
    for s in speakers {
        let d = [position[0] - s[0], position[1] - s[1], position[2] - s[2]];
        let range = norm3(d);
        if !(range > 0.0 && range.is_finite()) {
            return None;
        }
        accumulate(&mut normal, [d[0] / range, d[1] / range, d[2] / range, 1.0], 1.0);
    }
    let g = Cholesky4::factor(&normal)?.inverse();
    Some(Dop {
        gdop: (g[0][0] + g[1][1] + g[2][2] + g[3][3]).sqrt(),
        pdop: (g[0][0] + g[1][1] + g[2][2]).sqrt(),
        hdop: (g[0][0] + g[1][1]).sqrt(),
        vdop: g[2][2].sqrt(),
        tdop: g[3][3].sqrt(),
    })
}

/// Radius (m) of the circle about the mean that holds `probability` of a zero-mean 2D Gaussian
/// with covariance [[xx, xy], [xy, yy]], computed exactly (angular quadrature, then Newton's
/// method kept inside a bisection bracket).
pub fn horizontal_radius_m(xx: f64, xy: f64, yy: f64, probability: f64) -> f64 {
    let mean = (xx + yy) / 2.0;
    let half_gap = ((xx - yy) / 2.0).hypot(xy);
    let major = mean + half_gap;
    let minor = (mean - half_gap).max(0.0);
    if !(major > 0.0 && major.is_finite() && probability > 0.0 && probability < 1.0) {
        return 0.0;
    }
    // In whitened polar coordinates (rho, phi) the point lies at distance rho * s(phi), with
    // s^2 = major cos^2 + minor sin^2 and rho Rayleigh-distributed: P(|X| <= r) is the angular mean
    // of 1 - exp(-r^2 / (2 s^2)). s^2 has period pi and is even, so a quarter turn suffices.
    let mut s2 = [0.0f64; RADIUS_QUADRATURE_POINTS];
    let step = std::f64::consts::FRAC_PI_2 / RADIUS_QUADRATURE_POINTS as f64;
    for (k, v) in s2.iter_mut().enumerate() {
        let phi = (k as f64 + 0.5) * step;
        *v = major * phi.cos().powi(2) + minor * phi.sin().powi(2);
    }
    // The content at r and its derivative.
    let content = |r: f64| {
        let (mut total, mut slope) = (0.0, 0.0);
        for &v in &s2 {
            let e = (-r * r / (2.0 * v)).exp();
            total += 1.0 - e;
            slope += r / v * e;
        }
        let n = RADIUS_QUADRATURE_POINTS as f64;
        (total / n, slope / n)
    };
    // The circular case needs sqrt(-2 ln(1 - p)) sqrt(major), the most any ellipse needs.
    let mut low = 0.0;
    let mut high = (-2.0 * (1.0 - probability).ln()).sqrt() * major.sqrt() * 1.01;
    let mut r = high / 1.01;
    for _ in 0..100 {
        let (c, slope) = content(r);
        if c < probability {
            low = r;
        } else {
            high = r;
        }
        let newton = r - (c - probability) / slope;
        let next = if newton > low && newton < high {
            newton
        } else {
            0.5 * (low + high)
        };
        let settled = (next - r).abs() <= 1e-12 * r || high - low <= 1e-12 * high;
        r = next;
        if settled {
            break;
        }
    }
    r
}

/// The chi-square value exceeded with probability `upper_tail` at `dof` degrees of freedom (the
/// 1 - upper_tail quantile). Infinite for `upper_tail <= 0`, zero for `upper_tail >= 1`.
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
    let survival = |x: f64| upper_regularized_gamma(a, x / 2.0);
    let mut low = 0.0;
    let mut high = dof as f64 + 10.0;
    while survival(high) > upper_tail {
        low = high;
        high *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (low + high);
        if survival(mid) > upper_tail {
            low = mid;
        } else {
            high = mid;
        }
        if high - low <= 1e-13 * high {
            break;
        }
    }
    0.5 * (low + high)
}

/// One used measurement with its speaker looked up.
#[derive(Debug, Clone, Copy)]
struct Row {
    position: [f64; 3],
    pseudorange: f64,
    weight: f64,
}

fn validate(settings: &SolverSettings, measurements: &[Measurement]) -> Result<(), Rejection> {
    if measurements.len() < MIN_MEASUREMENTS {
        return Err(Rejection::TooFewSpeakers {
            heard: measurements.len(),
            needed: MIN_MEASUREMENTS,
        });
    }
    // An infinite GDOP limit means no limit; NaN would silently disable it.
    if !(settings.convergence_m.is_finite() && settings.false_alarm_probability.is_finite())
        || settings.gdop_limit.is_nan()
    {
        return Err(Rejection::NonFinite);
    }
    for (index, m) in measurements.iter().enumerate() {
        let Some(speaker) = settings.speakers.get(m.speaker) else {
            return Err(Rejection::UnknownSpeaker {
                index,
                speaker: m.speaker,
                speakers: settings.speakers.len(),
            });
        };
        if !(speaker.iter().all(|v| v.is_finite()) && m.pseudorange_m.is_finite() && m.sigma_m.is_finite()) {
            return Err(Rejection::NonFinite);
        }
        if m.sigma_m <= 0.0 {
            return Err(Rejection::NonPositiveSigma {
                index,
                sigma_m: m.sigma_m,
            });
        }
    }
    Ok(())
}

/// Best converged fit over the `used` measurements: Gauss-Newton from each Bancroft candidate, the
/// one inside the tank preferred, then the smaller weighted residual.
fn fit(settings: &SolverSettings, measurements: &[Measurement], used: &[bool]) -> Result<LeastSquaresFix, Rejection> {
    let rows: Vec<Row> = used_rows(settings, measurements, used).collect();
    if rows.len() < MIN_MEASUREMENTS {
        return Err(Rejection::TooFewSpeakers {
            heard: rows.len(),
            needed: MIN_MEASUREMENTS,
        });
    }
    // NaN (an overflowing scatter) counts as degenerate too.
    let out_of_plane = crate::core::geometry::rms_distance_from_best_plane(rows.iter().map(|r| r.position));
    if out_of_plane.is_nan() || out_of_plane < MIN_OUT_OF_PLANE_M {
        return Err(Rejection::Degenerate);
    }
    let mut best: Option<(bool, LeastSquaresFix)> = None;
    let mut first_failure = None;
    for start in bancroft_rows(&rows)? {
        match iterate(settings, measurements, used, start) {
            Ok(fix) => {
                let inside = settings.tank.admits_fix([fix.state[0], fix.state[1], fix.state[2]]);
                let better = match &best {
                    None => true,
                    Some((best_inside, best_fix)) => {
                        (inside && !best_inside) || (inside == *best_inside && fix.chi_square < best_fix.chi_square)
                    }
                };
                if better {
                    best = Some((inside, fix));
                }
            }
            Err(e) => {
                first_failure.get_or_insert(e);
            }
        }
    }
    match (best, first_failure) {
        (Some((_, fix)), _) => Ok(fix),
        (None, Some(e)) => Err(e),
        (None, None) => Err(Rejection::Degenerate),
    }
}

fn used_rows<'a>(
    settings: &'a SolverSettings,
    measurements: &'a [Measurement],
    used: &'a [bool],
) -> impl Iterator<Item = Row> + 'a {
    measurements.iter().zip(used).filter(|(_, &u)| u).filter_map(|(m, _)| {
        settings.speakers.get(m.speaker).map(|&position| Row {
            position,
            pseudorange: m.pseudorange_m,
            weight: 1.0 / (m.sigma_m * m.sigma_m),
        })
    })
}

/// Bancroft with the speakers centred on their weighted centroid and the pseudoranges shifted so
/// their weighted mean equals the speakers' spread: both leave P_i - b and X - S_i unchanged and
/// keep B^T W B well conditioned (with the mean pseudorange at zero it would be singular for four
/// speakers).
fn bancroft_rows(rows: &[Row]) -> Result<Vec<[f64; 4]>, Rejection> {
    let total_weight: f64 = rows.iter().map(|r| r.weight).sum();
    let mut centroid = [0.0; 3];
    let mut mean_pseudorange = 0.0;
    for r in rows {
        for (c, p) in centroid.iter_mut().zip(r.position) {
            *c += r.weight * p / total_weight;
        }
        mean_pseudorange += r.weight * r.pseudorange / total_weight;
    }
    let spread = (rows
        .iter()
        .map(|r| r.weight * norm3(sub3(r.position, centroid)).powi(2))
        .sum::<f64>()
        / total_weight)
        .sqrt();
    let time_shift = spread - mean_pseudorange;

    // Rows a_i = (S_i, P_i) satisfy <a_i, y> = <a_i, a_i>/2 + <y, y>/2 for y = (X, b) under the
    // Lorentz product <u, v> = u0 v0 + u1 v1 + u2 v2 - u3 v3; so B M y = alpha + lambda e with
    // lambda = <y, y>/2, solved in the least-squares sense for M y = u + lambda v.
    let mut normal = [[0.0; 4]; 4];
    let mut b_alpha = [0.0; 4];
    let mut b_ones = [0.0; 4];
    for r in rows {
        let s = sub3(r.position, centroid);
        let a = [s[0], s[1], s[2], r.pseudorange + time_shift];
        let alpha = 0.5 * lorentz(a, a);
        accumulate(&mut normal, a, r.weight);
        for k in 0..4 {
            b_alpha[k] += r.weight * a[k] * alpha;
            b_ones[k] += r.weight * a[k];
        }
    }
    if !normal.iter().flatten().chain(&b_alpha).all(|v| v.is_finite()) {
        return Err(Rejection::NonFinite);
    }
    let cholesky = Cholesky4::factor(&normal).ok_or(Rejection::Degenerate)?;
    let u = cholesky.solve(b_alpha);
    let v = cholesky.solve(b_ones);

    // <y, y> = 2 lambda gives <v,v> lambda^2 + 2 (<u,v> - 1) lambda + <u,u> = 0.
    let qa = lorentz(v, v);
    let qb = 2.0 * (lorentz(u, v) - 1.0);
    let qc = lorentz(u, u);
    let lambdas: Vec<f64> = if qa.abs() <= 1e-12 * (qb.abs() + qc.abs()) {
        vec![-qc / qb]
    } else {
        // Noise can push the discriminant slightly negative; the vertex is then the best start.
        let root = (qb * qb - 4.0 * qa * qc).max(0.0).sqrt();
        if root == 0.0 {
            vec![-qb / (2.0 * qa)]
        } else {
            let q = -0.5 * (qb + qb.signum() * root);
            vec![q / qa, qc / q]
        }
    };
    Ok(lambdas
        .into_iter()
        .map(|lambda| {
            let my = [0, 1, 2, 3].map(|k| u[k] + lambda * v[k]);
            [
                my[0] + centroid[0],
                my[1] + centroid[1],
                my[2] + centroid[2],
                -my[3] - time_shift,
            ]
        })
        .filter(|c| c.iter().all(|x| x.is_finite()))
        .collect())
}

/// Gauss-Newton over the `used` measurements (assumed validated).
fn iterate(
    settings: &SolverSettings,
    measurements: &[Measurement],
    used: &[bool],
    start: [f64; 4],
) -> Result<LeastSquaresFix, Rejection> {
    let mut state = start;
    for iteration in 1..=settings.max_iterations {
        let (normal, gradient, _) = linearize(settings, measurements, used, state);
        let step = Cholesky4::factor(&normal).ok_or(Rejection::Degenerate)?.solve(gradient);
        for k in 0..4 {
            state[k] += step[k];
        }
        if !state.iter().all(|v| v.is_finite()) {
            return Err(Rejection::Diverged { iterations: iteration });
        }
        if norm4(step) < settings.convergence_m {
            let (normal, _, chi_square) = linearize(settings, measurements, used, state);
            let covariance_m2 = Cholesky4::factor(&normal).ok_or(Rejection::Degenerate)?.inverse();
            return Ok(LeastSquaresFix {
                state,
                covariance_m2,
                chi_square,
                iterations: iteration,
            });
        }
    }
    Err(Rejection::Diverged {
        iterations: settings.max_iterations,
    })
}

/// Normal matrix A^T W A, right-hand side A^T W r and sum(w r^2) at `state`; Jacobian rows are
/// [(X - S_i) / R_i, 1].
fn linearize(
    settings: &SolverSettings,
    measurements: &[Measurement],
    used: &[bool],
    state: [f64; 4],
) -> (Mat4, [f64; 4], f64) {
    let mut normal = [[0.0; 4]; 4];
    let mut gradient = [0.0; 4];
    let mut chi_square = 0.0;
    for row in used_rows(settings, measurements, used) {
        let d = sub3([state[0], state[1], state[2]], row.position);
        let range = norm3(d);
        let residual = row.pseudorange - (range + state[3]);
        // At a speaker the direction is undefined; the bias-only row keeps the step finite.
        let jacobian = if range > 0.0 {
            [d[0] / range, d[1] / range, d[2] / range, 1.0]
        } else {
            [0.0, 0.0, 0.0, 1.0]
        };
        accumulate(&mut normal, jacobian, row.weight);
        for k in 0..4 {
            gradient[k] += row.weight * jacobian[k] * residual;
        }
        chi_square += row.weight * residual * residual;
    }
    (normal, gradient, chi_square)
}

/// Turns a converged fit into a [`Solution`] with DOPs, error radii, residuals and the residual test.
fn assemble(
    settings: &SolverSettings,
    measurements: &[Measurement],
    used: Vec<bool>,
    excluded: Option<usize>,
    fix: &LeastSquaresFix,
) -> Result<Solution, Rejection> {
    let position_m = [fix.state[0], fix.state[1], fix.state[2]];
    let used_speakers: Vec<[f64; 3]> = used_rows(settings, measurements, &used).map(|r| r.position).collect();
    let dop = dop_at(&used_speakers, position_m).ok_or(Rejection::Degenerate)?;
    let c = &fix.covariance_m2;
    let sigma_m = [c[0][0].sqrt(), c[1][1].sqrt(), c[2][2].sqrt()];
    let error = ErrorEstimate {
        sigma_m,
        horizontal_95_m: horizontal_radius_m(c[0][0], c[0][1], c[1][1], ERROR_PROBABILITY),
        vertical_95_m: NORMAL_95 * sigma_m[2],
    };
    let residuals_m = measurements
        .iter()
        .map(|m| match settings.speakers.get(m.speaker) {
            Some(&s) => m.pseudorange_m - (norm3(sub3(position_m, s)) + fix.state[3]),
            None => f64::NAN,
        })
        .collect();
    let residual_test = (used_speakers.len() > MIN_MEASUREMENTS).then(|| {
        let dof = used_speakers.len() - MIN_MEASUREMENTS;
        let threshold = chi_square_quantile_upper(settings.false_alarm_probability, dof);
        ResidualTest {
            statistic: fix.chi_square,
            threshold,
            dof,
            passed: fix.chi_square <= threshold,
        }
    });
    Ok(Solution {
        position_m,
        clock_bias_m: fix.state[3],
        covariance_m2: fix.covariance_m2,
        dop,
        error,
        residuals_m,
        used,
        excluded,
        residual_test,
        iterations: fix.iterations,
    })
}

/// Refits without each measurement in turn; the subset with the smallest statistic wins if it
/// passes its own test.
fn exclude_one(settings: &SolverSettings, measurements: &[Measurement]) -> Option<Solution> {
    let mut best: Option<Solution> = None;
    for excluded in 0..measurements.len() {
        let mut used = vec![true; measurements.len()];
        used[excluded] = false;
        let Ok(fix) = fit(settings, measurements, &used) else {
            continue;
        };
        let Ok(candidate) = assemble(settings, measurements, used, Some(excluded), &fix) else {
            continue;
        };
        let statistic = |s: &Solution| s.residual_test.map_or(f64::INFINITY, |t| t.statistic);
        if best.as_ref().is_none_or(|b| statistic(&candidate) < statistic(b)) {
            best = Some(candidate);
        }
    }
    best.filter(|s| s.residual_test.is_some_and(|t| t.passed))
}

/// Cholesky factor L (lower) of a symmetric positive-definite 4x4 matrix.
struct Cholesky4 {
    l: Mat4,
}

impl Cholesky4 {
    /// `None` when the matrix is not finite, not positive definite, or a pivot falls below
    /// [`RELATIVE_PIVOT_FLOOR`] of its diagonal entry (ill-conditioned).
    fn factor(a: &Mat4) -> Option<Self> {
        let mut l = [[0.0; 4]; 4];
        for j in 0..4 {
            let pivot = a[j][j] - (0..j).map(|k| l[j][k] * l[j][k]).sum::<f64>();
            if !(pivot.is_finite() && a[j][j] > 0.0 && pivot > RELATIVE_PIVOT_FLOOR * a[j][j]) {
                return None;
            }
            l[j][j] = pivot.sqrt();
            for i in j + 1..4 {
                l[i][j] = (a[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>()) / l[j][j];
            }
        }
        Some(Cholesky4 { l })
    }

    fn solve(&self, b: [f64; 4]) -> [f64; 4] {
        let l = &self.l;
        let mut y = [0.0; 4];
        for i in 0..4 {
            y[i] = (b[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
        }
        let mut x = [0.0; 4];
        for i in (0..4).rev() {
            x[i] = (y[i] - (i + 1..4).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
        }
        x
    }

    fn inverse(&self) -> Mat4 {
        let columns = [0, 1, 2, 3].map(|c| {
            let mut unit = [0.0; 4];
            unit[c] = 1.0;
            self.solve(unit)
        });
        // Averaging with the transpose removes rounding asymmetry: the covariance is exactly symmetric.
        [0, 1, 2, 3].map(|r| [0, 1, 2, 3].map(|c| 0.5 * (columns[c][r] + columns[r][c])))
    }
}

/// normal += weight * a a^T
fn accumulate(normal: &mut Mat4, a: [f64; 4], weight: f64) {
    for r in 0..4 {
        for c in 0..4 {
            normal[r][c] += weight * a[r] * a[c];
        }
    }
}

fn lorentz(u: [f64; 4], v: [f64; 4]) -> f64 {
    u[0] * v[0] + u[1] * v[1] + u[2] * v[2] - u[3] * v[3]
}

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm3(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn norm4(a: [f64; 4]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3]).sqrt()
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    const SIGMA: f64 = 0.03;

    fn authors() -> SolverSettings {
        SolverSettings::new(&crate::config::Config::default().setup())
    }

    /// The authors' four speakers plus two more, out of their planes.
    fn six() -> SolverSettings {
        let mut s = authors();
        s.speakers.push([0.0, -3.3, 0.6]);
        s.speakers.push([-0.5, 0.4, 2.65]);
        s
    }

    fn exact(settings: &SolverSettings, truth: [f64; 3], bias: f64) -> Vec<Measurement> {
        settings
            .speakers
            .iter()
            .enumerate()
            .map(|(speaker, &s)| Measurement {
                speaker,
                pseudorange_m: norm3(sub3(truth, s)) + bias,
                sigma_m: SIGMA,
            })
            .collect()
    }

    fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
        norm3(sub3(a, b))
    }

    fn reason(r: Result<Solution, Rejected>) -> Rejection {
        r.expect_err("the fix should be rejected").reason
    }

    #[test]
    fn recovers_position_and_bias_in_the_authors_tank() {
        let settings = authors();
        let cases = [
            ([0.0, 0.0, 1.0], 0.0),
            ([1.5, -2.0, 0.3], 12.3),
            ([-2.0, 1.0, 2.4], -4.5),
            ([0.5, 0.5, 0.1], 150.0),
        ];
        for (truth, bias) in cases {
            let fix = solve(&settings, &exact(&settings, truth, bias)).unwrap();
            assert!(
                distance(fix.position_m, truth) < 1e-9,
                "{truth:?}: {:?}",
                fix.position_m
            );
            assert!((fix.clock_bias_m - bias).abs() < 1e-9, "{bias} vs {}", fix.clock_bias_m);
            assert_eq!(fix.used, vec![true; 4]);
            assert_eq!(fix.excluded, None);
            assert_eq!(fix.residual_test, None, "four speakers leave no redundancy to test");
            assert!(fix.residuals_m.iter().all(|r| r.abs() < 1e-9), "{:?}", fix.residuals_m);
            assert!(fix.iterations >= 1 && fix.iterations <= settings.max_iterations);
        }
    }

    #[test]
    fn recovers_position_and_bias_with_six_speakers() {
        let settings = six();
        let truth = [-1.2, 2.1, 1.7];
        let fix = solve(&settings, &exact(&settings, truth, -33.0)).unwrap();
        assert!(distance(fix.position_m, truth) < 1e-9, "{:?}", fix.position_m);
        assert!((fix.clock_bias_m + 33.0).abs() < 1e-9);
        let test = fix.residual_test.unwrap();
        assert_eq!(test.dof, 2);
        assert!(test.passed && test.statistic < 1e-12, "{test:?}");
        assert!((test.threshold - 13.816).abs() < 1e-3, "{test:?}");
    }

    #[test]
    fn bancroft_returns_the_true_state_among_its_candidates() {
        for settings in [authors(), six()] {
            let truth = [0.7, -1.1, 1.3];
            let measurements = exact(&settings, truth, 7.5);
            let positions: Vec<[f64; 3]> = settings.speakers.clone();
            let pseudoranges: Vec<f64> = measurements.iter().map(|m| m.pseudorange_m).collect();
            // Unequal weights must not move an exact solution.
            let weights: Vec<f64> = (0..positions.len()).map(|i| 1.0 + i as f64).collect();
            let candidates = bancroft(&positions, &pseudoranges, &weights);
            assert!(!candidates.is_empty() && candidates.len() <= 2);
            assert!(
                candidates
                    .iter()
                    .any(|c| distance([c[0], c[1], c[2]], truth) < 1e-9 && (c[3] - 7.5).abs() < 1e-9),
                "{candidates:?}"
            );
        }
        assert!(
            bancroft(&[[0.0; 3]; 4], &[1.0; 3], &[1.0; 4]).is_empty(),
            "length mismatch"
        );
    }

    /// Inverse by Gauss-Jordan elimination with partial pivoting: an oracle independent of Cholesky4.
    fn gauss_jordan_inverse(mut a: Mat4) -> Mat4 {
        let mut inv = [[0.0; 4]; 4];
        for (i, row) in inv.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        for col in 0..4 {
            let pivot = (col..4)
                .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
                .unwrap();
            a.swap(col, pivot);
            inv.swap(col, pivot);
            let p = a[col][col];
            for k in 0..4 {
                a[col][k] /= p;
                inv[col][k] /= p;
            }
            for row in 0..4 {
                if row != col {
                    let f = a[row][col];
                    for k in 0..4 {
                        a[row][k] -= f * a[col][k];
                        inv[row][k] -= f * inv[col][k];
                    }
                }
            }
        }
        inv
    }

    fn assert_dop(dop: Dop, expected: [f64; 5]) {
        let got = [dop.gdop, dop.pdop, dop.hdop, dop.vdop, dop.tdop];
        for (g, e) in got.iter().zip(expected) {
            assert!((g - e).abs() < 1e-12, "{got:?} vs {expected:?}");
        }
    }

    #[test]
    fn dop_matches_closed_forms_and_an_independent_inverse() {
        // Regular tetrahedron around the receiver: sum u = 0, sum u u^T = 4/3 I, so
        // G = diag(3/4, 3/4, 3/4, 1/4).
        let c = [0.3, -0.2, 1.1];
        let tetra: Vec<[f64; 3]> = [[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]
            .iter()
            .map(|v| [c[0] + 2.0 * v[0], c[1] + 2.0 * v[1], c[2] + 2.0 * v[2]])
            .collect();
        assert_dop(
            dop_at(&tetra, c).unwrap(),
            [2.5f64.sqrt(), 1.5, 1.5f64.sqrt(), 0.75f64.sqrt(), 0.5],
        );
        // Octahedron: sum u u^T = 2 I, so G = diag(1/2, 1/2, 1/2, 1/6).
        let octa: Vec<[f64; 3]> = (0..6)
            .map(|i| {
                let mut p = c;
                p[i / 2] += if i % 2 == 0 { 3.0 } else { -3.0 };
                p
            })
            .collect();
        assert_dop(
            dop_at(&octa, c).unwrap(),
            [
                (5.0f64 / 3.0).sqrt(),
                1.5f64.sqrt(),
                1.0,
                0.5f64.sqrt(),
                (1.0f64 / 6.0).sqrt(),
            ],
        );
        // The authors' geometry against Gauss-Jordan on A^T A built here.
        let speakers = authors().speakers;
        let x = [1.0, -0.5, 0.8];
        let mut ata = [[0.0; 4]; 4];
        for s in &speakers {
            let r = distance(x, *s);
            let row = [(x[0] - s[0]) / r, (x[1] - s[1]) / r, (x[2] - s[2]) / r, 1.0];
            for i in 0..4 {
                for j in 0..4 {
                    ata[i][j] += row[i] * row[j];
                }
            }
        }
        let g = gauss_jordan_inverse(ata);
        let expected = [
            (g[0][0] + g[1][1] + g[2][2] + g[3][3]).sqrt(),
            (g[0][0] + g[1][1] + g[2][2]).sqrt(),
            (g[0][0] + g[1][1]).sqrt(),
            g[2][2].sqrt(),
            g[3][3].sqrt(),
        ];
        let dop = dop_at(&speakers, x).unwrap();
        for (got, e) in [dop.gdop, dop.pdop, dop.hdop, dop.vdop, dop.tdop].iter().zip(expected) {
            assert!((got - e).abs() < 1e-9 * e, "{dop:?} vs {expected:?}");
        }
        assert_eq!(dop_at(&speakers, speakers[1]), None, "receiver at a speaker");
        assert_eq!(dop_at(&speakers[..3], x), None, "three speakers");
    }

    #[test]
    fn covariance_is_the_weighted_normal_inverse_and_feeds_the_error_estimate() {
        let settings = authors();
        let truth = [1.0, -0.5, 0.8];
        let fix = solve(&settings, &exact(&settings, truth, 2.0)).unwrap();
        let g = gauss_jordan_inverse({
            let mut ata = [[0.0; 4]; 4];
            for s in &settings.speakers {
                let r = distance(truth, *s);
                let row = [(truth[0] - s[0]) / r, (truth[1] - s[1]) / r, (truth[2] - s[2]) / r, 1.0];
                accumulate(&mut ata, row, 1.0 / (SIGMA * SIGMA));
            }
            ata
        });
        for (i, j) in (0..4).flat_map(|i| (0..4).map(move |j| (i, j))) {
            assert!(
                (fix.covariance_m2[i][j] - g[i][j]).abs() < 1e-9 * g[i][i].abs(),
                "({i},{j})"
            );
        }
        assert_eq!(fix.dop, dop_at(&settings.speakers, fix.position_m).unwrap());
        assert!((fix.error.sigma_m[2] - g[2][2].sqrt()).abs() < 1e-12);
        assert!((fix.error.vertical_95_m - 1.959_964 * g[2][2].sqrt()).abs() < 1e-6);
        let radius = horizontal_radius_m(g[0][0], g[0][1], g[1][1], 0.95);
        assert!((fix.error.horizontal_95_m - radius).abs() < 1e-9 * radius);
    }

    #[test]
    fn horizontal_radius_holds_95_percent_of_monte_carlo_samples() {
        let (xx, xy, yy) = (0.04, 0.018, 0.01);
        let radius = horizontal_radius_m(xx, xy, yy, 0.95);
        // Sample via the Cholesky factor of the covariance.
        let l00 = xx.sqrt();
        let l10 = xy / l00;
        let l11 = (yy - l10 * l10).sqrt();
        let mut rng = ChaCha8Rng::seed_from_u64(95);
        let samples = 400_000;
        let inside = (0..samples)
            .filter(|_| {
                let a: f64 = StandardNormal.sample(&mut rng);
                let b: f64 = StandardNormal.sample(&mut rng);
                (l00 * a).hypot(l10 * a + l11 * b) <= radius
            })
            .count();
        let fraction = inside as f64 / samples as f64;
        // Binomial sd is 3.4e-4; allow ~7 sd.
        assert!(
            (fraction - 0.95).abs() < 2.5e-3,
            "{fraction} of samples within {radius}"
        );
        let circular_approximation = (-2.0 * 0.05f64.ln()).sqrt() * ((xx + yy) / 2.0f64).sqrt();
        assert!(
            (radius / circular_approximation - 1.0).abs() > 0.05,
            "{radius} vs {circular_approximation}"
        );
    }

    #[test]
    fn horizontal_radius_limits_are_exact() {
        let circular = horizontal_radius_m(0.01, 0.0, 0.01, 0.95);
        assert!(
            (circular - (-2.0 * 0.05f64.ln()).sqrt() * 0.1).abs() < 1e-9,
            "{circular}"
        );
        let line = horizontal_radius_m(0.0, 0.0, 0.04, 0.95);
        assert!((line - 1.959_964 * 0.2).abs() < 1e-6, "{line}");
        assert_eq!(horizontal_radius_m(0.0, 0.0, 0.0, 0.95), 0.0);
    }

    #[test]
    fn chi_square_quantiles_match_tables() {
        for (p, dof, table) in [
            (0.001, 1, 10.828),
            (0.001, 2, 13.816),
            (0.001, 5, 20.515),
            (0.05, 4, 9.488),
            (0.01, 10, 23.209),
            (0.5, 1, 0.455),
        ] {
            let q = chi_square_quantile_upper(p, dof);
            assert!((q - table).abs() < 5e-4, "chi2 upper {p} dof {dof}: {q} vs {table}");
        }
        // dof 2 has the closed form -2 ln p.
        assert!((chi_square_quantile_upper(1e-6, 2) + 2.0 * 1e-6f64.ln()).abs() < 1e-9);
        assert_eq!(chi_square_quantile_upper(0.0, 3), f64::INFINITY);
    }

    #[test]
    fn a_faulty_speaker_is_excluded_and_named_with_six() {
        let settings = six();
        let truth = [0.4, 1.9, 1.2];
        let mut measurements = exact(&settings, truth, 3.0);
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for m in &mut measurements {
            let n: f64 = StandardNormal.sample(&mut rng);
            m.pseudorange_m += SIGMA * n;
        }
        measurements[2].pseudorange_m += 1.0;
        let fix = solve(&settings, &measurements).unwrap();
        assert_eq!(fix.excluded, Some(2));
        assert_eq!(fix.used, vec![true, true, false, true, true, true]);
        assert!(distance(fix.position_m, truth) < 0.2, "{:?}", fix.position_m);
        assert!(
            fix.residuals_m[2] > 0.7,
            "the excluded residual shows the fault: {:?}",
            fix.residuals_m
        );
        let test = fix.residual_test.unwrap();
        assert!(test.passed && test.dof == 1, "{test:?}");
    }

    #[test]
    fn a_faulty_speaker_with_five_is_rejected() {
        let mut settings = authors();
        settings.speakers.push([0.0, -3.3, 0.6]);
        let mut measurements = exact(&settings, [0.4, 1.9, 1.2], 3.0);
        measurements[4].pseudorange_m += 1.0;
        let rejected = solve(&settings, &measurements).unwrap_err();
        let Rejection::ResidualTestFailed {
            statistic,
            threshold,
            dof,
        } = rejected.reason
        else {
            panic!("{:?}", rejected.reason)
        };
        assert_eq!(dof, 1);
        assert!(statistic > threshold && (threshold - 10.828).abs() < 1e-3);
        assert_eq!(rejected.reason.code(), "residual_test");
        let message = rejected.reason.to_string();
        assert!(
            message.contains(&format!("{statistic:.2}")) && message.contains("10.83"),
            "{message}"
        );
        assert!(rejected
            .attempt
            .is_some_and(|a| a.residual_test.is_some_and(|t| !t.passed)));
    }

    #[test]
    fn degenerate_geometry_is_rejected_without_panicking() {
        let receiver = [0.3, 0.2, 1.4];
        let layouts: [&[[f64; 3]]; 5] = [
            &[[-2.0, -2.0, 0.5], [2.0, -2.0, 0.5], [2.0, 2.0, 0.5], [-2.0, 2.5, 0.5]],
            &[
                [-2.0, -2.0, 0.5],
                [2.0, -2.0, 0.5],
                [2.0, 2.0, 0.5],
                [-2.0, 2.5, 0.5],
                [0.0, 0.0, 0.5],
            ],
            &[[-2.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.5, 0.0, 1.0]],
            &[[-2.0, -2.0, 2.0], [-2.0, -2.0, 2.0], [2.0, 2.0, 0.2], [3.4, 0.0, 1.5]],
            &[[1.0, 1.0, 1.0]; 4],
        ];
        for layout in layouts {
            let mut settings = authors();
            settings.speakers = layout.to_vec();
            let measurements = exact(&settings, receiver, 1.0);
            let why = reason(solve(&settings, &measurements));
            assert_eq!(why, Rejection::Degenerate, "{layout:?}");
            assert_eq!(why.code(), "degenerate");
        }
    }

    #[test]
    fn invalid_input_is_named() {
        let settings = authors();
        let good = exact(&settings, [0.0, 0.0, 1.0], 0.0);
        let with = |edit: &dyn Fn(&mut Vec<Measurement>)| {
            let mut m = good.clone();
            edit(&mut m);
            reason(solve(&settings, &m))
        };
        assert_eq!(with(&|m| m[1].pseudorange_m = f64::NAN), Rejection::NonFinite);
        assert_eq!(with(&|m| m[3].sigma_m = f64::INFINITY), Rejection::NonFinite);
        assert_eq!(
            with(&|m| m[0].sigma_m = 0.0),
            Rejection::NonPositiveSigma { index: 0, sigma_m: 0.0 }
        );
        assert_eq!(
            with(&|m| m[2].speaker = 9),
            Rejection::UnknownSpeaker {
                index: 2,
                speaker: 9,
                speakers: 4
            }
        );
        let too_few = with(&|m| m.truncate(3));
        assert_eq!(too_few, Rejection::TooFewSpeakers { heard: 3, needed: 4 });
        assert_eq!(too_few.code(), "too_few_speakers");
        assert!(too_few.to_string().contains("only 3") && too_few.to_string().contains("at least 4"));

        let mut bad_speaker = authors();
        bad_speaker.speakers[1][2] = f64::NAN;
        assert_eq!(reason(solve(&bad_speaker, &good)), Rejection::NonFinite);
        assert_eq!(Rejection::NonFinite.code(), "non_finite");
    }

    #[test]
    fn a_large_gdop_is_rejected_with_the_attempt() {
        let mut settings = authors();
        settings.gdop_limit = 1.0;
        let truth = [0.2, 0.3, 1.0];
        let rejected = solve(&settings, &exact(&settings, truth, 0.0)).unwrap_err();
        let Rejection::GdopExceeded { gdop, limit } = rejected.reason else {
            panic!("{:?}", rejected.reason)
        };
        assert_eq!(limit, 1.0);
        let attempt = rejected.attempt.clone().unwrap();
        assert_eq!(attempt.dop.gdop, gdop);
        assert!(distance(attempt.position_m, truth) < 1e-9);
        assert_eq!(rejected.reason.code(), "gdop");
        assert!(rejected.reason.to_string().contains(&format!("{gdop:.2}")));
    }

    #[test]
    fn a_fix_outside_the_tank_is_rejected() {
        let settings = six();
        let truth = [3.9, 0.5, 1.0];
        let rejected = solve(&settings, &exact(&settings, truth, 0.0)).unwrap_err();
        let Rejection::OutsideTank { position_m } = rejected.reason else {
            panic!("{:?}", rejected.reason)
        };
        assert!(distance(position_m, truth) < 1e-9, "{position_m:?}");
        assert_eq!(rejected.reason.code(), "outside_tank");
        assert!(rejected.reason.to_string().contains("3.900"));
    }

    #[test]
    fn gauss_newton_converges_from_a_rough_start_and_reports_divergence_at_the_cap() {
        let mut settings = authors();
        let truth = [-0.8, 1.6, 2.2];
        let measurements = exact(&settings, truth, 4.0);
        let fix = gauss_newton(&settings, &measurements, [0.0, 0.0, 1.0, 0.0]).unwrap();
        assert!(distance([fix.state[0], fix.state[1], fix.state[2]], truth) < 1e-9);
        assert!((fix.state[3] - 4.0).abs() < 1e-9);
        assert!(
            fix.iterations > 2,
            "a rough start needs several steps: {}",
            fix.iterations
        );
        settings.max_iterations = 2;
        assert_eq!(
            gauss_newton(&settings, &measurements, [0.0, 0.0, 1.0, 0.0]),
            Err(Rejection::Diverged { iterations: 2 })
        );
        assert_eq!(Rejection::Diverged { iterations: 2 }.code(), "diverged");
        assert_eq!(
            gauss_newton(&settings, &measurements, [f64::NAN, 0.0, 1.0, 0.0]),
            Err(Rejection::NonFinite)
        );
    }
}
