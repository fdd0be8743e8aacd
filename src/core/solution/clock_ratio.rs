//! The receiver's sample-clock ratio as a fifth unknown of the fit.
//!
//! Input: validated measurements, which are used, a start (x, y, z, b), and a
//! [`SampleClockModel`]: when each speaker emits (after the transmission start, as metres of
//! sound), the clock ratio the pseudoranges were computed at, and a prior 1-sigma around it.
//! Output: a [`LeastSquaresFix`] whose covariance over (x, y, z, b) is marginal over the ratio
//! (an unknown ratio widens it), with the ratio's estimate in `sample_clock`.
//!
//! Model: a receiver clock that runs `d` (ppm) faster than the pseudoranges assumed stretches the
//! recording's time axis by (1 + d·1e-6), so speaker i's pseudorange is
//! P_i = R_i·(1 + d·1e-6) + b + E_i·d·1e-6, E_i = c·(emission time of speaker i after the start),
//! b the clock bias on the recording's (assumed-rate) axis. The E_i term is the one that matters:
//! 100 ppm over the 0.6 s from the first to the fourth chirp is 9 cm. The prior is one more
//! observation, d = 0 with sigma `prior_sigma_ppm`, so four speakers stay solvable (the ratio then
//! rests on the prior alone and its sigma enters the covariance), and the residual test keeps its
//! degrees of freedom, used speakers − 4 (one more observation, one more unknown).

use nalgebra::{Matrix4, SMatrix, SVector, Vector3, Vector4};
use serde::Serialize;

use super::gauss_newton::converge;
use super::{DepthMeasurement, LeastSquaresFix, Measurement, Rejection, SolverSettings};

type Matrix5 = SMatrix<f64, 5, 5>;
type Vector5 = SVector<f64, 5>;

/// Metres per ppm per metre.
const PER_PPM: f64 = 1e-6;

/// What the solver knows of the receiver's sample clock.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleClockModel {
    /// Per speaker (as [`SolverSettings::speakers`]): sound speed × its emission time after the
    /// transmission start (m).
    pub emission_m: Vec<f64>,
    /// The sample-clock error the pseudoranges were computed with (ppm): the prior's centre.
    pub assumed_ppm: f64,
    /// Prior 1-sigma of the true error around `assumed_ppm` (ppm); zero takes `assumed_ppm` as
    /// exact (no fifth unknown).
    pub prior_sigma_ppm: f64,
}

/// The fitted sample-clock error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SampleClockEstimate {
    /// Receiver sample-clock error (ppm, positive: more samples per second than nominal).
    pub ppm: f64,
    /// Its 1-sigma (ppm), the prior included.
    pub sigma_ppm: f64,
    /// The prior's 1-sigma (ppm), so a reader can tell what the recording added.
    pub prior_sigma_ppm: f64,
}

impl SampleClockEstimate {
    /// What the recording alone says, the prior taken out (ppm and 1-sigma): the fit's
    /// information on the ratio is the prior's plus the measurements', so theirs is the
    /// difference. `None` when the measurements add less than 1 % to the prior's information
    /// (four speakers: they fit any ratio exactly).
    pub fn measured(&self, prior_ppm: f64) -> Option<(f64, f64)> {
        let prior_information = self.prior_sigma_ppm.powi(-2);
        let information = self.sigma_ppm.powi(-2);
        let measured_information = information - prior_information;
        (measured_information > 0.01 * prior_information && measured_information.is_finite()).then(|| {
            let ppm = (information * self.ppm - prior_information * prior_ppm) / measured_information;
            (ppm, measured_information.powi(-1).sqrt())
        })
    }
}

/// The model when it adds an unknown: a positive prior sigma.
pub(super) fn active(settings: &SolverSettings) -> Option<&SampleClockModel> {
    settings.sample_clock.as_ref().filter(|m| m.prior_sigma_ppm > 0.0)
}

/// A model with a value that is not finite (or a negative sigma) is `NonFinite`; one that has no
/// emission time for a measured speaker is `UnknownSpeaker`.
pub(super) fn validate(settings: &SolverSettings, measurements: &[Measurement]) -> Result<(), Rejection> {
    let Some(model) = &settings.sample_clock else {
        return Ok(());
    };
    let finite = model.assumed_ppm.is_finite()
        && model.prior_sigma_ppm.is_finite()
        && model.prior_sigma_ppm >= 0.0
        && model.emission_m.iter().all(|e| e.is_finite());
    if !finite {
        return Err(Rejection::NonFinite);
    }
    match measurements.iter().position(|m| m.speaker >= model.emission_m.len()) {
        Some(index) => Err(Rejection::UnknownSpeaker {
            index,
            speaker: measurements[index].speaker,
            speakers: model.emission_m.len(),
        }),
        None => Ok(()),
    }
}

/// The ratio's share of speaker `speaker`'s predicted pseudorange at `range_m`, for a fit's
/// estimate (m): zero without one.
pub(super) fn stretch_m(settings: &SolverSettings, fix: &LeastSquaresFix, speaker: usize, range_m: f64) -> f64 {
    match (fix.sample_clock, &settings.sample_clock) {
        (Some(estimate), Some(model)) => {
            let emission = model.emission_m.get(speaker).copied().unwrap_or(f64::NAN);
            (range_m + emission) * (estimate.ppm - model.assumed_ppm) * PER_PPM
        }
        _ => 0.0,
    }
}

/// Gauss-Newton over (x, y, z, b, d) from `start` (d = 0), as [`super::gauss_newton::iterate`].
pub(super) fn iterate(
    settings: &SolverSettings,
    model: &SampleClockModel,
    measurements: &[Measurement],
    used: &[bool],
    depth: Option<&DepthMeasurement>,
    start: Vector4<f64>,
) -> Result<LeastSquaresFix, Rejection> {
    // The largest emission offset turns a ratio step (ppm) into metres for the convergence test.
    let emission_span_m = model.emission_m.iter().fold(0.0f64, |m, e| m.max(e.abs())) * PER_PPM;
    let fit = converge(
        settings,
        start.push(0.0),
        |state| linearize(settings, model, measurements, used, depth, state),
        |step| step.fixed_rows::<4>(0).norm().max((step[4] * emission_span_m).abs()),
        |state| super::unsettled(settings, measurements, used, depth, [state[0], state[1], state[2]]),
    )?;
    let (state, inverse) = (fit.state, fit.inverse);
    // The (x, y, z, b) block of the inverse is their covariance with the ratio unknown.
    let covariance: Matrix4<f64> = inverse.fixed_view::<4, 4>(0, 0).into();
    Ok(LeastSquaresFix {
        state: [state[0], state[1], state[2], state[3]],
        covariance_m2: covariance.into(),
        chi_square: fit.chi_square,
        iterations: fit.iterations,
        sample_clock: Some(SampleClockEstimate {
            ppm: model.assumed_ppm + state[4],
            sigma_ppm: inverse[(4, 4)].max(0.0).sqrt(),
            prior_sigma_ppm: model.prior_sigma_ppm,
        }),
    })
}

/// Normal matrix, right-hand side and sum(w r^2) at `state` = (x, y, z, b, d), the prior
/// included; Jacobian rows are [(1 + d·1e-6)(X - S_i) / R_i, 1, (R_i + E_i)·1e-6], and
/// [0, 0, 1, 0, 0] for a depth.
fn linearize(
    settings: &SolverSettings,
    model: &SampleClockModel,
    measurements: &[Measurement],
    used: &[bool],
    depth: Option<&DepthMeasurement>,
    state: &Vector5,
) -> (Matrix5, Vector5, f64) {
    let prior_weight = model.prior_sigma_ppm.powi(-2);
    let mut normal = Matrix5::zeros();
    normal[(4, 4)] = prior_weight;
    let mut gradient = Vector5::zeros();
    gradient[4] = -prior_weight * state[4];
    let mut chi_square = prior_weight * state[4] * state[4];
    let stretch = 1.0 + state[4] * PER_PPM;
    for (m, _) in measurements.iter().zip(used).filter(|(_, &u)| u) {
        // Validated: every measured speaker has a position and an emission time.
        let (Some(&speaker), Some(&emission)) = (settings.speakers.get(m.speaker), model.emission_m.get(m.speaker))
        else {
            continue;
        };
        let d = state.xyz() - Vector3::from(speaker);
        let range = d.norm();
        let residual = m.pseudorange_m - (range * stretch + state[3] + emission * state[4] * PER_PPM);
        // At a speaker the direction is undefined; the other columns keep the step finite.
        let direction = if range > 0.0 {
            d * (stretch / range)
        } else {
            Vector3::zeros()
        };
        let jacobian = Vector5::new(
            direction[0],
            direction[1],
            direction[2],
            1.0,
            (range + emission) * PER_PPM,
        );
        let weight = m.sigma_m.powi(-2);
        normal += weight * jacobian * jacobian.transpose();
        gradient += weight * residual * jacobian;
        chi_square += weight * residual * residual;
    }
    if let Some(d) = depth {
        let (weight, residual) = (d.weight(), d.z_m - state[2]);
        normal[(2, 2)] += weight;
        gradient[2] += weight * residual;
        chi_square += weight * residual * residual;
    }
    (normal, gradient, chi_square)
}

#[cfg(test)]
mod tests {
    use super::super::{solve, ErrorEstimate, Solution};
    use super::*;
    use crate::core::geometry::distance;

    const SIGMA_M: f64 = 0.003;
    /// Six speakers on the authors' tank wall (eval-dev's geometry B), emitting 0.2 s apart.
    const SIX: [[f64; 3]; 6] = [
        [3.2841, 0.88, 0.35],
        [0.88, 3.2841, 2.3],
        [-2.4042, 2.4042, 1.1],
        [-3.2841, -0.88, 2.45],
        [-0.88, -3.2841, 0.6],
        [2.4042, -2.4042, 1.75],
    ];

    fn emission_m(speaker: usize) -> f64 {
        1480.0 * (0.5 + 0.2 * speaker as f64)
    }

    fn settings(speakers: usize, prior_sigma_ppm: f64) -> SolverSettings {
        let setup = crate::config::Config::default().setup();
        let mut settings = SolverSettings::new(&setup);
        settings.speakers = SIX[..speakers].to_vec();
        settings.sample_clock = Some(SampleClockModel {
            emission_m: (0..speakers).map(emission_m).collect(),
            assumed_ppm: 0.0,
            prior_sigma_ppm,
        });
        settings
    }

    /// Pseudoranges of a receiver at `truth` whose clock runs `ppm` fast, computed at 0 ppm, with
    /// `noise_m[i]` added.
    fn stretched(settings: &SolverSettings, truth: [f64; 3], ppm: f64, noise_m: &[f64]) -> Vec<Measurement> {
        let bias_m = 740.0;
        settings
            .speakers
            .iter()
            .enumerate()
            .map(|(speaker, &s)| Measurement {
                speaker,
                // c·(s_i / fs − e_i) with s_i = fs·(1 + ppm)·(T + e_i + R_i / c).
                pseudorange_m: (bias_m + emission_m(speaker) + distance(truth, s)) * (1.0 + ppm * 1e-6)
                    - emission_m(speaker)
                    + noise_m[speaker],
                sigma_m: SIGMA_M,
            })
            .collect()
    }

    const NOISE_M: [f64; 6] = [0.0021, -0.0034, 0.0008, 0.0042, -0.0017, -0.0025];
    const RECEIVERS: [[f64; 3]; 3] = [[0.77, -0.77, 1.87], [-1.5, 0.4, 0.6], [1.2, 1.9, 2.3]];

    fn error_m(fix: &Solution, truth: [f64; 3]) -> f64 {
        distance(fix.position_m, truth)
    }

    #[test]
    fn six_speakers_measure_the_ratio_exactly_without_noise() {
        let settings = settings(6, 200.0);
        for truth in RECEIVERS {
            for ppm in [-150.0, 0.0, 150.0] {
                let fix = solve(&settings, &stretched(&settings, truth, ppm, &[0.0; 6])).unwrap();
                let clock = fix.sample_clock.unwrap();
                // The recording says `ppm` exactly; the prior pulls the fit by (sigma / prior)^2.
                let (measured, _) = clock.measured(0.0).unwrap();
                assert!((measured - ppm).abs() < 1e-4, "{ppm}: {measured}");
                let pull = (clock.sigma_ppm / clock.prior_sigma_ppm).powi(2);
                assert!((clock.ppm - ppm * (1.0 - pull)).abs() < 1e-4, "{ppm}: {clock:?}");
                assert!(error_m(&fix, truth) < 1e-3, "{ppm}: {:?}", fix.position_m);
            }
        }
    }

    #[test]
    fn with_noise_the_ratio_is_within_its_sigma_and_the_fix_as_good_as_at_0_ppm() {
        let settings = settings(6, 200.0);
        let exact = SolverSettings {
            sample_clock: None,
            ..settings.clone()
        };
        for truth in RECEIVERS {
            // The same fit of a recording with an exact clock: the ratio is unknown there too.
            let at_zero = solve(&settings, &stretched(&settings, truth, 0.0, &NOISE_M)).unwrap();
            let ignored = solve(&exact, &stretched(&exact, truth, 150.0, &NOISE_M));
            let fix = solve(&settings, &stretched(&settings, truth, 150.0, &NOISE_M)).unwrap();
            let clock = fix.sample_clock.unwrap();
            assert!(clock.sigma_ppm < 10.0, "{clock:?}");
            assert!((clock.ppm - 150.0).abs() < 3.0 * clock.sigma_ppm, "{clock:?}");
            assert!(
                (error_m(&fix, truth) - error_m(&at_zero, truth)).abs() < 1e-3,
                "{truth:?}: {} against {} at 0 ppm",
                error_m(&fix, truth),
                error_m(&at_zero, truth)
            );
            // Ignoring the clock costs centimetres (or the residual test).
            if let Ok(ignored) = ignored {
                assert!(error_m(&ignored, truth) > 2.0 * error_m(&fix, truth), "{truth:?}");
            }
            // The fifth unknown's price is in the reported error, not hidden.
            let exact_fix = solve(&exact, &stretched(&exact, truth, 0.0, &NOISE_M)).unwrap();
            assert!(fix.error.horizontal_95_m > exact_fix.error.horizontal_95_m);
            assert_eq!(fix.residual_test.unwrap().dof, 2);
        }
    }

    #[test]
    fn four_speakers_rest_on_the_prior_and_report_a_wider_error() {
        let unknown = settings(4, 100.0);
        let hinted = settings(4, 2.0);
        let exact = SolverSettings {
            sample_clock: None,
            ..unknown.clone()
        };
        let radius = |e: ErrorEstimate| e.horizontal_95_m.hypot(e.vertical_95_m);
        for truth in RECEIVERS {
            let m = stretched(&unknown, truth, 0.0, &NOISE_M);
            let (u, h, x) = (
                solve(&unknown, &m).unwrap(),
                solve(&hinted, &m).unwrap(),
                solve(&exact, &m).unwrap(),
            );
            // Four speakers fit any ratio: the estimate is the prior's centre and sigma.
            let clock = u.sample_clock.unwrap();
            assert!(
                clock.ppm.abs() < 1e-6 && (clock.sigma_ppm - 100.0).abs() < 1e-6,
                "{clock:?}"
            );
            assert!(clock.measured(0.0).is_none());
            assert!(error_m(&u, x.position_m) < 1e-9);
            assert!(
                radius(u.error) > 1.5 * radius(x.error),
                "{:?} vs {:?}",
                u.error,
                x.error
            );
            assert!(
                radius(h.error) < 1.05 * radius(x.error),
                "{:?} vs {:?}",
                h.error,
                x.error
            );
            assert!(radius(u.error) > radius(h.error));
        }
    }

    #[test]
    fn the_recording_alone_is_recovered_from_the_fit() {
        let settings = settings(6, 50.0);
        let fix = solve(&settings, &stretched(&settings, RECEIVERS[0], 80.0, &[0.0; 6])).unwrap();
        let (ppm, sigma) = fix.sample_clock.unwrap().measured(0.0).unwrap();
        assert!((ppm - 80.0).abs() < 1e-3, "{ppm}");
        assert!(sigma > fix.sample_clock.unwrap().sigma_ppm, "{sigma}");
    }

    #[test]
    fn a_bad_model_is_refused() {
        let mut settings = settings(6, 100.0);
        let m = stretched(&settings, RECEIVERS[0], 0.0, &[0.0; 6]);
        settings.sample_clock.as_mut().unwrap().emission_m.pop();
        assert!(matches!(
            solve(&settings, &m).unwrap_err().reason,
            Rejection::UnknownSpeaker { index: 5, .. }
        ));
        settings.sample_clock.as_mut().unwrap().emission_m.push(f64::NAN);
        assert_eq!(solve(&settings, &m).unwrap_err().reason, Rejection::NonFinite);
        settings.sample_clock.as_mut().unwrap().emission_m[5] = 0.0;
        settings.sample_clock.as_mut().unwrap().prior_sigma_ppm = -1.0;
        assert_eq!(solve(&settings, &m).unwrap_err().reason, Rejection::NonFinite);
    }
}
