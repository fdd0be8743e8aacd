//! Gauss-Newton: a start state → the weighted least-squares fix.
//!
//! Input: validated measurements, which of them are used, and a start (x, y, z, b) (m), e.g. a
//! Bancroft candidate.
//! Output: a [`LeastSquaresFix`]: the converged state, its covariance (A^T W A)^-1 and the weighted
//! residual sum of squares; or why not: no convergence (a singular normal matrix on the way is one),
//! or convergence where the normal matrix is singular (unbounded GDOP at the fix).

use nalgebra::{Matrix4, SMatrix, SVector, Vector4};

use super::{
    clock_ratio, normal_equations, used_rows, validate, DepthMeasurement, Measurement, Rejection, SampleClockEstimate,
    SolverSettings,
};

/// A converged Gauss-Newton fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeastSquaresFix {
    /// x, y, z, b (m).
    pub state: [f64; 4],
    /// (A^T W A)^-1 at `state` (m^2), exactly symmetric.
    pub covariance_m2: [[f64; 4]; 4],
    /// sum((r_i / sigma_i)^2) over the used measurements at `state`.
    pub chi_square: f64,
    pub iterations: usize,
    /// The fitted sample-clock error, when it was an unknown ([`SolverSettings::sample_clock`]).
    pub sample_clock: Option<SampleClockEstimate>,
}

/// Gauss-Newton from `start` = (x, y, z, b) over all `measurements`, until a step is shorter than
/// `settings.convergence_m` or `settings.max_iterations` steps were taken.
pub fn gauss_newton(
    settings: &SolverSettings,
    measurements: &[Measurement],
    start: [f64; 4],
) -> Result<LeastSquaresFix, Rejection> {
    validate(settings, measurements, None, None)?;
    if !start.iter().all(|v| v.is_finite()) {
        return Err(Rejection::NonFinite);
    }
    iterate(
        settings,
        measurements,
        &vec![true; measurements.len()],
        None,
        start.into(),
    )
}

/// Gauss-Newton over the `used` measurements and the depth (assumed validated).
pub(super) fn iterate(
    settings: &SolverSettings,
    measurements: &[Measurement],
    used: &[bool],
    depth: Option<&DepthMeasurement>,
    start: Vector4<f64>,
) -> Result<LeastSquaresFix, Rejection> {
    if let Some(model) = clock_ratio::active(settings) {
        return clock_ratio::iterate(settings, model, measurements, used, depth, start);
    }
    let fit = converge(
        settings,
        start,
        |state| linearize(settings, measurements, used, depth, state),
        |step| step.norm(),
        |state| super::unsettled(settings, measurements, used, depth, [state[0], state[1], state[2]]),
    )?;
    Ok(LeastSquaresFix {
        state: fit.state.into(),
        // Symmetric, so nalgebra's column-major arrays are also the rows.
        covariance_m2: fit.inverse.into(),
        chi_square: fit.chi_square,
        iterations: fit.iterations,
        sample_clock: None,
    })
}

/// What [`converge`] ends with, over `D` unknowns.
pub(super) struct Converged<const D: usize> {
    pub state: SVector<f64, D>,
    /// The normal matrix's inverse at `state`, exactly symmetric: the unknowns' covariance.
    pub inverse: SMatrix<f64, D, D>,
    pub chi_square: f64,
    pub iterations: usize,
}

/// The Gauss-Newton loop of both fits, over `D` unknowns: from `start`, steps solved from
/// `linearize` (normal matrix, right-hand side, weighted residual sum of squares at a state)
/// until one is shorter than `settings.convergence_m` by `step_m` (a step's length in metres), or
/// `settings.max_iterations` steps were taken: then `unsettled` says why, from the last state.
pub(super) fn converge<const D: usize>(
    settings: &SolverSettings,
    start: SVector<f64, D>,
    linearize: impl Fn(&SVector<f64, D>) -> (SMatrix<f64, D, D>, SVector<f64, D>, f64),
    step_m: impl Fn(&SVector<f64, D>) -> f64,
    unsettled: impl Fn(&SVector<f64, D>) -> Rejection,
) -> Result<Converged<D>, Rejection> {
    let mut state = start;
    for iteration in 1..=settings.max_iterations {
        let (normal, gradient, _) = linearize(&state);
        // The speakers were checked to span 3D: a singular matrix on the way is where the
        // iteration went (a fold of the equations, a speaker), not the geometry.
        let step = normal_equations::factor(&normal)
            .ok_or(Rejection::Diverged { iterations: iteration })?
            .solve(&gradient);
        state += step;
        if !state.iter().all(|v| v.is_finite()) {
            return Err(Rejection::Diverged { iterations: iteration });
        }
        if step_m(&step) < settings.convergence_m {
            let (normal, _, chi_square) = linearize(&state);
            // Converged where the normal matrix is singular: data no position fits exactly (four
            // speakers, beyond the fold where two solutions meet) end there, at unbounded GDOP.
            let cholesky = normal_equations::factor(&normal).ok_or(Rejection::GdopExceeded {
                gdop: f64::INFINITY,
                limit: settings.gdop_limit,
            })?;
            return Ok(Converged {
                state,
                inverse: normal_equations::symmetric_inverse(&cholesky),
                chi_square,
                iterations: iteration,
            });
        }
    }
    Err(unsettled(&state))
}

/// Normal matrix A^T W A, right-hand side A^T W r and sum(w r^2) at `state`; Jacobian rows are
/// [(X - S_i) / R_i, 1], and [0, 0, 1, 0] for a depth.
fn linearize(
    settings: &SolverSettings,
    measurements: &[Measurement],
    used: &[bool],
    depth: Option<&DepthMeasurement>,
    state: &Vector4<f64>,
) -> (Matrix4<f64>, Vector4<f64>, f64) {
    let mut normal = Matrix4::zeros();
    let mut gradient = Vector4::zeros();
    let mut chi_square = 0.0;
    for row in used_rows(settings, measurements, used) {
        let d = state.xyz() - row.position;
        let range = d.norm();
        let residual = row.pseudorange - (range + state.w);
        // At a speaker the direction is undefined; the bias-only row keeps the step finite.
        let jacobian = if range > 0.0 {
            (d / range).push(1.0)
        } else {
            Vector4::w()
        };
        normal += row.weight * jacobian * jacobian.transpose();
        gradient += row.weight * residual * jacobian;
        chi_square += row.weight * residual * residual;
    }
    if let Some(d) = depth {
        let (weight, residual) = (d.weight(), d.z_m - state.z);
        normal[(2, 2)] += weight;
        gradient[2] += weight * residual;
        chi_square += weight * residual * residual;
    }
    (normal, gradient, chi_square)
}
