//! Position solver: pseudoranges to known speakers → receiver position, clock bias and integrity.
//!
//! Input: [`SolverSettings`] (speaker positions in metres, the tank, limits) and one [`Measurement`]
//! per heard speaker: the pseudorange P_i = |X - S_i| + b (metres, b = receiver clock bias expressed
//! in metres) and its 1-sigma error.
//! Optionally a [`DepthMeasurement`] (the receiver's z and its 1-sigma): one more weighted row of
//! the fit, so three speakers give a fix ([`Mode::DepthAided`]) and four or more a tighter z.
//! Output: a [`Solution`] (position, bias, weighted covariance, DOPs, 95 % error radii, residuals,
//! the chi-square residual test and which speaker it excluded) or a [`Rejected`] whose typed
//! [`Rejection`] says why no fix is given, with the best attempt attached for diagnostics.
//!
//! Method: Bancroft's weighted closed form gives up to two start points; Gauss-Newton (iterative
//! weighted least squares on 4x4 normal equations, Cholesky, all on the stack) refines each, and the
//! candidate inside the tank wins (the tank settles the ambiguity of two exact roots). With a depth
//! the start points come from the closed form with z known (`depth.rs`). Two distinct candidates
//! that both lie inside the tank and both fit (four speakers fit either root exactly) are settled by
//! a [`PreviousFix`] when the caller gives one and exactly one of them lies within its reach;
//! otherwise the fix is refused as ambiguous. With five or more observations
//! (pseudoranges, and the depth when given) a chi-square test on the normalised residuals guards
//! integrity; with six or more speakers and no depth a failed test tries excluding each speaker
//! in turn (RAIM-style fault exclusion), and with five or more a measurement the caller names as
//! suspect (a clipped chirp) first.
//!
//! This file holds the public types and the solve-and-reject flow; each stage has its own file:
//! `bancroft.rs` (start points), `depth.rs` (the depth row and its start points), `gauss_newton.rs` (the fit and its covariance),
//! `normal_equations.rs` (the Cholesky factor all of them share and when it counts as singular),
//! `dop.rs` (DOPs and error radii), `integrity.rs` (residual test, fault exclusion).

mod bancroft;
mod clock_ratio;
mod depth;
mod dop;
mod gauss_newton;
mod integrity;
mod normal_equations;
#[cfg(test)]
mod tests;

use nalgebra::Vector3;
use serde::Serialize;

use crate::core::geometry::{self, Tank};
use crate::core::setup::Setup;

pub use bancroft::bancroft;
pub use clock_ratio::{SampleClockEstimate, SampleClockModel};
pub use depth::{DepthMeasurement, Mode};
pub use dop::{dop_at, horizontal_radius_m, Dop, ErrorEstimate};
pub use gauss_newton::{gauss_newton, LeastSquaresFix};
pub use integrity::{chi_square_quantile_upper, ResidualTest};

/// Unknowns x, y, z and b: a fix needs at least this many observations (pseudoranges, and a
/// depth when given).
const MIN_MEASUREMENTS: usize = 4;
/// Speakers closer than this (rms, m) to their best-fit plane leave the fix mirror-ambiguous;
/// the same bound `config` applies to the configured speakers.
const MIN_OUT_OF_PLANE_M: f64 = 0.05;

/// Where the receiver was last known to be, when the caller knows (the previous fix): it settles
/// which of two candidates that both fit is the fix, never moves one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PreviousFix {
    pub position_m: [f64; 3],
    /// How far from `position_m` the receiver can be now (m): the previous fix's error and the
    /// distance it can have moved since.
    pub within_m: f64,
}

impl PreviousFix {
    fn reaches(&self, p: [f64; 3]) -> bool {
        geometry::distance(self.position_m, p) <= self.within_m
    }
}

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
    /// A fix with a larger GDOP at the fix is rejected.
    pub gdop_limit: f64,
    /// Gauss-Newton iterations at most.
    pub max_iterations: usize,
    /// Converged when a Gauss-Newton step (x, y, z, b) is shorter than this (m).
    pub convergence_m: f64,
    /// False-alarm probability of the chi-square residual test.
    pub false_alarm_probability: f64,
    /// With a positive prior sigma, the sample-clock ratio is a fifth unknown (`clock_ratio.rs`).
    pub sample_clock: Option<SampleClockModel>,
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
            sample_clock: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Solution {
    pub position_m: [f64; 3],
    pub clock_bias_m: f64,
    /// (A^T W A)^-1 over (x, y, z, b), W = diag(1/sigma^2), m^2; exactly symmetric.
    pub covariance_m2: [[f64; 4]; 4],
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
    /// The fitted sample-clock error, when it was an unknown.
    pub sample_clock: Option<SampleClockEstimate>,
    /// Whether a depth took part.
    pub mode: Mode,
}

impl Solution {
    /// Whether something in the recording checked the fix: its residual test ran and passed and,
    /// for a depth-aided fix, the pseudoranges alone over-determine the position, so a wrong depth
    /// cannot simply be absorbed. With four speakers and a depth the one spare equation checks the
    /// depth poorly: a depth 0.5 m off gave 141 wrong fixes of 148 that passed the test
    /// (docs/ACCURACY.md, `eval --depth-aided 0.02 --depth-bias-m 0.5`), as the fitted sample-clock
    /// ratio and the second Bancroft root take the error up.
    pub fn verified(&self) -> bool {
        let passed = self.residual_test.as_ref().is_some_and(|t| t.passed);
        let unknowns = 4 + usize::from(self.sample_clock.is_some());
        let ranges = self.used.iter().filter(|&&u| u).count();
        passed && (self.mode == Mode::Pseudorange || ranges > unknowns)
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("only {heard} speaker(s) heard: a 3D fix with clock bias needs at least {needed}")]
    TooFewSpeakers { heard: usize, needed: usize },
    #[error(
        "degenerate geometry: the speakers are coplanar, collinear or coincident, so the position is not determined"
    )]
    Degenerate,
    #[error("a speaker position, pseudorange, sigma or setting is NaN or infinite")]
    NonFinite,
    #[error("the least-squares iteration did not converge within {iterations} iteration(s)")]
    Diverged { iterations: usize },
    #[error("GDOP {gdop:.2} at the fix exceeds the limit {limit}")]
    GdopExceeded { gdop: f64, limit: f64 },
    #[error(
        "the least-squares iteration did not settle within {iterations} iteration(s), and the GDOP where \
         it ended, {gdop:.2}, exceeds the limit {limit}: no position fits the pseudoranges closely there"
    )]
    UnsettledGdop { gdop: f64, limit: f64, iterations: usize },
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
    #[error("the depth measurement has sigma {sigma_m} m: it must be positive")]
    NonPositiveDepthSigma { sigma_m: f64 },
    #[error(
        "ambiguous fix: two solutions, ({:.3}, {:.3}, {:.3}) and ({:.3}, {:.3}, {:.3}) m, {separation_m:.3} m \
         apart, both lie inside the tank and both fit, and no previous fix tells which is true",
        roots_m[0][0], roots_m[0][1], roots_m[0][2], roots_m[1][0], roots_m[1][1], roots_m[1][2]
    )]
    Ambiguous { separation_m: f64, roots_m: [[f64; 3]; 2] },
}

impl Rejection {
    /// Stable machine-readable name of the reason.
    pub fn code(&self) -> &'static str {
        match self {
            Rejection::TooFewSpeakers { .. } => "too_few_speakers",
            Rejection::Degenerate => "degenerate",
            Rejection::NonFinite => "non_finite",
            Rejection::Diverged { .. } => "diverged",
            Rejection::GdopExceeded { .. } | Rejection::UnsettledGdop { .. } => "gdop",
            Rejection::OutsideTank { .. } => "outside_tank",
            Rejection::ResidualTestFailed { .. } => "residual_test",
            Rejection::UnknownSpeaker { .. } => "unknown_speaker",
            Rejection::NonPositiveSigma { .. } => "non_positive_sigma",
            Rejection::NonPositiveDepthSigma { .. } => "non_positive_depth_sigma",
            Rejection::Ambiguous { .. } => "ambiguous",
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

/// Solves for position and clock bias from pseudoranges alone: [`solve_with_depth`] without one.
// The Err path carries the attempted Solution by value, as the pipeline reports it; a fix is made
// once per cycle, so the size of the Result does not matter.
#[allow(clippy::result_large_err)]
pub fn solve(settings: &SolverSettings, measurements: &[Measurement]) -> Result<Solution, Rejected> {
    solve_with_depth(settings, measurements, None)
}

/// Solves for position and clock bias from the pseudoranges and, when given, a measured depth,
/// then applies the integrity checks (residual test with fault exclusion, GDOP limit, tank walls).
/// The depth is an argument beside the pseudoranges, not a setting: like them it is this cycle's
/// measurement.
#[allow(clippy::result_large_err)] // as `solve`
pub fn solve_with_depth(
    settings: &SolverSettings,
    measurements: &[Measurement],
    depth: Option<DepthMeasurement>,
) -> Result<Solution, Rejected> {
    solve_with_hints(settings, measurements, depth, None)
}

/// [`solve_with_depth`], with the previous fix (when there is one) to settle two candidates that
/// both fit.
#[allow(clippy::result_large_err)] // as `solve`
pub fn solve_with_hints(
    settings: &SolverSettings,
    measurements: &[Measurement],
    depth: Option<DepthMeasurement>,
    previous: Option<PreviousFix>,
) -> Result<Solution, Rejected> {
    solve_with_suspects(settings, measurements, depth, previous, &[])
}

/// [`solve_with_hints`], where `suspects[k]` marks a measurement known beforehand to be weak (a
/// clipped chirp): when the full fit fails its residual test, the fit without one suspect is
/// tried first, also with five measurements, where excluding it leaves four (an unverified fix:
/// the suspect was named before the test, not found by searching subsets, so no subset test is
/// needed to say which one to drop). Two suspects that each leave four cannot be told apart.
#[allow(clippy::result_large_err)] // as `solve`
pub fn solve_with_suspects(
    settings: &SolverSettings,
    measurements: &[Measurement],
    depth: Option<DepthMeasurement>,
    previous: Option<PreviousFix>,
    suspects: &[bool],
) -> Result<Solution, Rejected> {
    let depth = depth.as_ref();
    let previous = previous.as_ref();
    validate(settings, measurements, depth, previous)?;
    let all = vec![true; measurements.len()];
    let full_fit = fit(settings, measurements, &all, depth, previous)?;
    let full = assemble(settings, measurements, all, None, depth, &full_fit)?;

    let chosen = match full.residual_test {
        Some(test) if !test.passed => {
            // No exclusion with a depth: a wrong depth hides in a subset whose z is weakly
            // determined (five speakers and a depth 0.5 m off: without one speaker the fit passed,
            // 0.5 m off in z with a 95 % bound of 4 cm), so a failed test rejects the fix.
            let suspect = if depth.is_none() && measurements.len() > MIN_MEASUREMENTS {
                integrity::exclude_suspect(settings, measurements, previous, suspects)
            } else {
                None
            };
            let fallback = if suspect.is_none() && depth.is_none() && measurements.len() > MIN_MEASUREMENTS + 1 {
                integrity::exclude_one(settings, measurements, previous)
            } else {
                suspect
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

/// One used measurement with its speaker looked up.
#[derive(Debug, Clone, Copy)]
struct Row {
    position: Vector3<f64>,
    pseudorange: f64,
    weight: f64,
}

/// Observations of a fit over `pseudoranges` speakers: the depth is one more.
fn observations(pseudoranges: usize, depth: Option<&DepthMeasurement>) -> usize {
    pseudoranges + usize::from(depth.is_some())
}

/// Speakers a fix needs: four, or three with a depth.
fn speakers_needed(depth: Option<&DepthMeasurement>) -> usize {
    MIN_MEASUREMENTS - usize::from(depth.is_some())
}

fn validate(
    settings: &SolverSettings,
    measurements: &[Measurement],
    depth: Option<&DepthMeasurement>,
    previous: Option<&PreviousFix>,
) -> Result<(), Rejection> {
    if measurements.len() < speakers_needed(depth) {
        return Err(Rejection::TooFewSpeakers {
            heard: measurements.len(),
            needed: speakers_needed(depth),
        });
    }
    if let Some(d) = depth {
        if !(d.z_m.is_finite() && d.sigma_m.is_finite()) {
            return Err(Rejection::NonFinite);
        }
        if d.sigma_m <= 0.0 {
            return Err(Rejection::NonPositiveDepthSigma { sigma_m: d.sigma_m });
        }
    }
    // A reach of zero or less settles nothing; NaN would.
    if previous.is_some_and(|p| !(p.position_m.iter().all(|v| v.is_finite()) && p.within_m.is_finite())) {
        return Err(Rejection::NonFinite);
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
    clock_ratio::validate(settings, measurements)
}

/// Best converged fit over the `used` measurements (and the depth): Gauss-Newton from each start
/// point (Bancroft's, or with a depth the closed form at that z), the one inside the tank
/// preferred, then the smaller weighted residual. Another candidate inside the tank that also fits
/// and lies apart from the chosen one is settled by `previous` ([`settle`]), or makes the fix
/// [`Rejection::Ambiguous`].
fn fit(
    settings: &SolverSettings,
    measurements: &[Measurement],
    used: &[bool],
    depth: Option<&DepthMeasurement>,
    previous: Option<&PreviousFix>,
) -> Result<LeastSquaresFix, Rejection> {
    let rows: Vec<Row> = used_rows(settings, measurements, used).collect();
    if rows.len() < speakers_needed(depth) {
        return Err(Rejection::TooFewSpeakers {
            heard: rows.len(),
            needed: speakers_needed(depth),
        });
    }
    let starts = match depth {
        // A measured z tells a mirror image about a tilted speaker plane apart; about a vertical
        // one both images fit, and the ambiguity check below refuses them.
        Some(d) => depth::candidates(&rows, d)?,
        None => {
            // NaN (an overflowing scatter) counts as degenerate too.
            let out_of_plane = geometry::rms_distance_from_best_plane(rows.iter().map(|r| r.position.into()));
            if out_of_plane.is_nan() || out_of_plane < MIN_OUT_OF_PLANE_M {
                return Err(Rejection::Degenerate);
            }
            bancroft::candidates(&rows)?
        }
    };
    let mut best: Option<(bool, LeastSquaresFix)> = None;
    // At most two start points: the converged candidate that lost, if any.
    let mut runner_up: Option<(bool, LeastSquaresFix)> = None;
    let mut first_failure = None;
    for start in starts {
        match gauss_newton::iterate(settings, measurements, used, depth, start) {
            Ok(fix) => {
                let inside = settings.tank.admits_fix([fix.state[0], fix.state[1], fix.state[2]]);
                let better = match &best {
                    None => true,
                    Some((best_inside, best_fix)) => {
                        (inside && !best_inside) || (inside == *best_inside && fix.chi_square < best_fix.chi_square)
                    }
                };
                if better {
                    runner_up = best.replace((inside, fix));
                } else {
                    runner_up = Some((inside, fix));
                }
            }
            Err(e) => {
                first_failure.get_or_insert(e);
            }
        }
    }
    match (best, first_failure) {
        (Some((true, fix)), _) => match runner_up {
            Some((true, other)) => settle(settings, rows.len(), depth, previous, fix, other),
            _ => Ok(fix),
        },
        (Some((false, fix)), _) => Ok(fix),
        (None, Some(e)) => Err(e),
        (None, None) => Err(Rejection::Degenerate),
    }
}

/// `fix` and `other`, both inside the tank. When `other` does not pass its residual test (with no
/// redundancy any converged candidate fits exactly), `fix` it is. When it does and lies within
/// the 95 % radii of the more precise one, that one is the fix: its error covers both (by residual
/// alone the choice between two exact roots is a coin toss, and near the fold where they meet
/// their GDOPs differ most). Otherwise the one alone within the previous fix's
/// reach is the fix; with no previous fix, both or neither within it, [`Rejection::Ambiguous`].
fn settle(
    settings: &SolverSettings,
    speakers: usize,
    depth: Option<&DepthMeasurement>,
    previous: Option<&PreviousFix>,
    fix: LeastSquaresFix,
    other: LeastSquaresFix,
) -> Result<LeastSquaresFix, Rejection> {
    let other_fits = integrity::residual_test(
        other.chi_square,
        observations(speakers, depth),
        settings.false_alarm_probability,
    )
    .is_none_or(|t| t.passed);
    if !other_fits {
        return Ok(fix);
    }
    let position = |f: &LeastSquaresFix| [f.state[0], f.state[1], f.state[2]];
    let spread = |f: &LeastSquaresFix| {
        let c = &f.covariance_m2;
        c[0][0] + c[1][1] + c[2][2]
    };
    let separation_m = geometry::distance(position(&fix), position(&other));
    let (precise, wide) = if spread(&other) < spread(&fix) {
        (&other, &fix)
    } else {
        (&fix, &other)
    };
    let error = ErrorEstimate::from_covariance(&precise.covariance_m2);
    let [dx, dy, dz] = [0, 1, 2].map(|k| position(wide)[k] - position(precise)[k]);
    if dx.hypot(dy) <= error.horizontal_95_m && dz.abs() <= error.vertical_95_m {
        return Ok(*precise);
    }
    match previous.map(|p| (p.reaches(position(&fix)), p.reaches(position(&other)))) {
        Some((true, false)) => Ok(fix),
        Some((false, true)) => Ok(other),
        _ => Err(Rejection::Ambiguous {
            separation_m,
            roots_m: [position(&fix), position(&other)],
        }),
    }
}

fn used_rows<'a>(
    settings: &'a SolverSettings,
    measurements: &'a [Measurement],
    used: &'a [bool],
) -> impl Iterator<Item = Row> + 'a {
    measurements.iter().zip(used).filter(|(_, &u)| u).filter_map(|(m, _)| {
        settings.speakers.get(m.speaker).map(|&position| Row {
            position: Vector3::from(position),
            pseudorange: m.pseudorange_m,
            weight: 1.0 / (m.sigma_m * m.sigma_m),
        })
    })
}

/// The DOPs at `position_m` of the `used` measurements' speakers, and of the depth when there is
/// one.
fn dops_of_used(
    settings: &SolverSettings,
    measurements: &[Measurement],
    used: &[bool],
    depth: Option<&DepthMeasurement>,
    position_m: [f64; 3],
) -> Option<Dop> {
    let speakers: Vec<[f64; 3]> = used_rows(settings, measurements, used)
        .map(|r| r.position.into())
        .collect();
    match depth {
        None => dop_at(&speakers, position_m),
        Some(d) => dop::dop_with_depth(
            &speakers,
            position_m,
            depth::dop_weight(used_rows(settings, measurements, used), d),
        ),
    }
}

/// Why an iteration that did not settle within `settings.max_iterations` is rejected, from
/// where it ended: `gdop` when the GDOP there exceeds the limit (or is unbounded), for
/// pseudoranges beyond the fold where no position fits them exactly have their least-squares
/// minimum where the normal matrix is singular, and the iteration swings about it; `diverged`
/// otherwise.
pub(super) fn unsettled(
    settings: &SolverSettings,
    measurements: &[Measurement],
    used: &[bool],
    depth: Option<&DepthMeasurement>,
    position_m: [f64; 3],
) -> Rejection {
    let diverged = Rejection::Diverged {
        iterations: settings.max_iterations,
    };
    if !position_m.iter().all(|v| v.is_finite()) {
        return diverged;
    }
    match dops_of_used(settings, measurements, used, depth, position_m).map_or(f64::INFINITY, |d| d.gdop) {
        gdop if gdop > settings.gdop_limit => Rejection::UnsettledGdop {
            gdop,
            limit: settings.gdop_limit,
            iterations: settings.max_iterations,
        },
        _ => diverged,
    }
}

/// Turns a converged fit into a [`Solution`] with DOPs, error radii, residuals and the residual test.
fn assemble(
    settings: &SolverSettings,
    measurements: &[Measurement],
    used: Vec<bool>,
    excluded: Option<usize>,
    depth: Option<&DepthMeasurement>,
    fix: &LeastSquaresFix,
) -> Result<Solution, Rejection> {
    let position_m = [fix.state[0], fix.state[1], fix.state[2]];
    let dop = dops_of_used(settings, measurements, &used, depth, position_m)
        // The speakers span 3D (checked before the fit): no DOPs at the fix means it sits on a speaker
        // or where the directions to the speakers are dependent, at unbounded GDOP.
        .ok_or(Rejection::GdopExceeded {
            gdop: f64::INFINITY,
            limit: settings.gdop_limit,
        })?;
    let residuals_m = measurements
        .iter()
        .map(|m| match settings.speakers.get(m.speaker) {
            Some(&s) => {
                let range = geometry::distance(position_m, s);
                m.pseudorange_m - (range + fix.state[3] + clock_ratio::stretch_m(settings, fix, m.speaker, range))
            }
            None => f64::NAN,
        })
        .collect();
    let residual_test = integrity::residual_test(
        fix.chi_square,
        observations(used_rows(settings, measurements, &used).count(), depth),
        settings.false_alarm_probability,
    );
    Ok(Solution {
        position_m,
        clock_bias_m: fix.state[3],
        covariance_m2: fix.covariance_m2,
        dop,
        error: ErrorEstimate::from_covariance(&fix.covariance_m2),
        residuals_m,
        used,
        excluded,
        residual_test,
        iterations: fix.iterations,
        sample_clock: fix.sample_clock,
        mode: Mode::of(depth),
    })
}
