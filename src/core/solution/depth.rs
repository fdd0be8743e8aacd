//! A measured depth: the receiver's z as one more observation of the fit.
//!
//! Input: a [`DepthMeasurement`] (z above the tank floor and its 1-sigma, m) beside the
//! pseudoranges, and the used pseudorange rows.
//! Output: the fit's extra row [0, 0, 1, 0] (its residual and weight), start points with z known
//! (so three speakers suffice), and the depth's weight in the unit-weight DOPs.
//!
//! Start points: with z fixed, (x - Sx)^2 + (y - Sy)^2 - (P - b)^2 = -(z - Sz)^2 is Bancroft's
//! problem one dimension down, over (x, y, b) under the Lorentz product
//! <u, v> = u0 v0 + u1 v1 - u2 v2, with the known -(z - Sz)^2 moved to the right-hand side: a
//! linear system in (x, y, b) and <y, y>/2, then a quadratic in the latter, so up to two
//! candidates. Three speakers give four equations for four unknowns: both candidates fit exactly,
//! and only the tank (or the fit with a fourth speaker) tells them apart; `super::fit` rejects the
//! fix as ambiguous when it cannot.

use nalgebra::{Vector3, Vector4};
use serde::Serialize;

use super::{normal_equations, Rejection, Row};

/// A measurement of the receiver's height z (m above the tank floor; a depth gauge's depth below
/// the surface turned into z) and its 1-sigma (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DepthMeasurement {
    pub z_m: f64,
    pub sigma_m: f64,
}

impl DepthMeasurement {
    pub(super) fn weight(&self) -> f64 {
        1.0 / (self.sigma_m * self.sigma_m)
    }
}

/// What a fix rests on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Pseudoranges alone (four or more speakers).
    Pseudorange,
    /// Pseudoranges and a measured depth (three or more speakers).
    DepthAided,
}

impl Mode {
    pub(super) fn of(depth: Option<&DepthMeasurement>) -> Mode {
        match depth {
            Some(_) => Mode::DepthAided,
            None => Mode::Pseudorange,
        }
    }

    /// The name records use.
    pub fn code(self) -> &'static str {
        match self {
            Mode::Pseudorange => "pseudorange",
            Mode::DepthAided => "depth_aided",
        }
    }
}

/// The depth's weight in the unit-weight DOPs: the pseudoranges count 1 each there, so the depth
/// counts as the used pseudoranges' mean variance over its own (a depth as good as a typical
/// pseudorange counts as one more of them).
pub(super) fn dop_weight(rows: impl Iterator<Item = Row>, depth: &DepthMeasurement) -> f64 {
    let (count, variance) = rows.fold((0usize, 0.0), |(n, sum), r| (n + 1, sum + 1.0 / r.weight));
    variance / count as f64 * depth.weight()
}

/// Start points (x, y, z, b) at z = `depth.z_m` (see the module doc), with the speakers centred
/// on their weighted horizontal centroid and the pseudoranges shifted as `bancroft::candidates`
/// does, for conditioning.
pub(super) fn candidates(rows: &[Row], depth: &DepthMeasurement) -> Result<Vec<Vector4<f64>>, Rejection> {
    let z = depth.z_m;
    let total_weight: f64 = rows.iter().map(|r| r.weight).sum();
    let horizontal = |r: &Row| Vector3::new(r.position.x, r.position.y, 0.0);
    let centroid = rows
        .iter()
        .fold(Vector3::zeros(), |sum, r| sum + horizontal(r) * r.weight / total_weight);
    let mean_pseudorange: f64 = rows.iter().map(|r| r.weight * r.pseudorange / total_weight).sum();
    let spread = (rows
        .iter()
        .map(|r| r.weight * (horizontal(r) - centroid).norm_squared())
        .sum::<f64>()
        / total_weight)
        .sqrt();
    let time_shift = spread - mean_pseudorange;

    let mut normal = nalgebra::Matrix3::zeros();
    let mut b_alpha = Vector3::zeros();
    let mut b_ones = Vector3::zeros();
    for r in rows {
        let centred = horizontal(r) - centroid;
        let a = Vector3::new(centred.x, centred.y, r.pseudorange + time_shift);
        let height = z - r.position.z;
        let alpha = 0.5 * (lorentz(&a, &a) + height * height);
        normal += r.weight * a * a.transpose();
        b_alpha += r.weight * alpha * a;
        b_ones += r.weight * a;
    }
    if !(z.is_finite() && normal.iter().chain(b_alpha.iter()).all(|v| v.is_finite())) {
        return Err(Rejection::NonFinite);
    }
    let cholesky = normal_equations::factor(&normal).ok_or(Rejection::Degenerate)?;
    let u = cholesky.solve(&b_alpha);
    let v = cholesky.solve(&b_ones);
    let lambdas = super::bancroft::lambda_roots(lorentz(&v, &v), lorentz(&u, &v), lorentz(&u, &u));
    Ok(lambdas
        .into_iter()
        .map(|lambda| {
            let my = u + lambda * v;
            Vector4::new(my.x + centroid.x, my.y + centroid.y, z, -my.z - time_shift)
        })
        .filter(|c| c.iter().all(|x| x.is_finite()))
        .collect())
}

/// The Lorentz product in (x, y, b): <u, v> = u0 v0 + u1 v1 - u2 v2.
fn lorentz(u: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
    u.x * v.x + u.y * v.y - u.z * v.z
}

#[cfg(test)]
mod tests {
    use super::super::{solve, solve_with_depth, Measurement, Rejection, Solution, SolverSettings};
    use super::*;
    use crate::core::geometry::distance;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    const SIGMA_M: f64 = 0.03;
    const DEPTH_SIGMA_M: f64 = 0.02;

    fn authors() -> SolverSettings {
        SolverSettings::new(&crate::config::Config::default().setup())
    }

    /// Exact pseudoranges at `truth` (bias 3 m) from `speakers`, plus `noise_m[k]`.
    fn measured(settings: &SolverSettings, speakers: &[usize], truth: [f64; 3], noise_m: &[f64]) -> Vec<Measurement> {
        speakers
            .iter()
            .zip(noise_m.iter().chain(std::iter::repeat(&0.0)))
            .map(|(&speaker, noise)| Measurement {
                speaker,
                pseudorange_m: distance(truth, settings.speakers[speaker]) + 3.0 + noise,
                sigma_m: SIGMA_M,
            })
            .collect()
    }

    fn depth(z_m: f64) -> Option<DepthMeasurement> {
        Some(DepthMeasurement {
            z_m,
            sigma_m: DEPTH_SIGMA_M,
        })
    }

    /// A normal draw of 1-sigma `sigma_m`.
    fn gaussian(rng: &mut ChaCha8Rng, sigma_m: f64) -> f64 {
        let unit: f64 = StandardNormal.sample(rng);
        sigma_m * unit
    }

    const RECEIVERS: [[f64; 3]; 4] = [[0.77, -0.77, 1.87], [-1.5, 0.4, 0.6], [1.2, 1.9, 2.3], [0.0, 0.0, 1.2]];

    #[test]
    fn three_speakers_and_a_depth_give_the_exact_fix_which_nothing_verifies() {
        let plain = authors();
        let mut clocked = authors();
        clocked.sample_clock = Some(super::super::SampleClockModel {
            emission_m: (0..4).map(|i| 1480.0 * (0.2 + 0.2 * i as f64)).collect(),
            assumed_ppm: 0.0,
            prior_sigma_ppm: 100.0,
        });
        for settings in [plain, clocked] {
            for dropped in 0..4 {
                let speakers: Vec<usize> = (0..4).filter(|&s| s != dropped).collect();
                for truth in RECEIVERS {
                    let m = measured(&settings, &speakers, truth, &[]);
                    let rejected = solve(&settings, &m).unwrap_err();
                    assert_eq!(rejected.reason, Rejection::TooFewSpeakers { heard: 3, needed: 4 });
                    let fix = solve_with_depth(&settings, &m, depth(truth[2])).unwrap();
                    assert!(
                        distance(fix.position_m, truth) < 1e-6,
                        "{truth:?}: {:?}",
                        fix.position_m
                    );
                    assert!((fix.clock_bias_m - 3.0).abs() < 1e-6);
                    assert_eq!(fix.mode, Mode::DepthAided);
                    assert_eq!(fix.residual_test, None, "four observations leave nothing to test");
                    // The depth bounds z; the horizontal error comes from the three ranges.
                    assert!(fix.error.sigma_m[2] <= DEPTH_SIGMA_M * (1.0 + 1e-9), "{:?}", fix.error);
                    assert!(fix.dop.gdop.is_finite() && fix.error.horizontal_95_m > 0.0);
                }
            }
        }
    }

    #[test]
    fn the_95_percent_radii_cover_the_truth_with_three_speakers_and_a_depth() {
        let settings = authors();
        let speakers = [0, 1, 3];
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut trials, mut inside_h, mut inside_v) = (0, 0, 0);
        for truth in RECEIVERS {
            for _ in 0..250 {
                let noise: Vec<f64> = (0..3).map(|_| gaussian(&mut rng, SIGMA_M)).collect();
                let m = measured(&settings, &speakers, truth, &noise);
                let z = truth[2] + gaussian(&mut rng, DEPTH_SIGMA_M);
                let fix: Solution = solve_with_depth(&settings, &m, depth(z)).unwrap();
                let d = [0, 1, 2].map(|k| fix.position_m[k] - truth[k]);
                trials += 1;
                inside_h += usize::from(d[0].hypot(d[1]) <= fix.error.horizontal_95_m);
                inside_v += usize::from(d[2].abs() <= fix.error.vertical_95_m);
            }
        }
        let (h, v) = (inside_h as f64 / trials as f64, inside_v as f64 / trials as f64);
        assert!((0.92..0.98).contains(&h), "horizontal coverage {h}");
        assert!((0.92..0.98).contains(&v), "vertical coverage {v}");
    }

    #[test]
    fn a_depth_tightens_z_with_four_speakers_and_is_tested() {
        let settings = authors();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for truth in RECEIVERS {
            let noise: Vec<f64> = (0..4).map(|_| gaussian(&mut rng, SIGMA_M)).collect();
            let m = measured(&settings, &[0, 1, 2, 3], truth, &noise);
            let without = solve(&settings, &m).unwrap();
            let with = solve_with_depth(&settings, &m, depth(truth[2])).unwrap();
            assert_eq!((without.mode, with.mode), (Mode::Pseudorange, Mode::DepthAided));
            assert!(with.error.sigma_m[2] < 0.8 * without.error.sigma_m[2], "{truth:?}");
            assert!(with.dop.vdop < without.dop.vdop, "{truth:?}");
            assert!((with.position_m[2] - truth[2]).abs() < (without.position_m[2] - truth[2]).abs() + 0.01);
            let test = with.residual_test.as_ref().unwrap();
            assert_eq!(test.dof, 1);
            assert!(test.passed, "{test:?}");
            // One spare equation cannot tell a wrong depth from a right one (docs/ACCURACY.md).
            assert!(!with.verified(), "{truth:?}: four ranges and a depth are not verified");
        }
    }

    /// Verified takes ranges that over-determine the fix alone: five for (x, y, z, b), six once
    /// the sample-clock ratio is fitted too.
    #[test]
    fn a_depth_aided_fix_is_verified_only_when_the_ranges_alone_are_redundant() {
        let mut six = authors();
        six.speakers.push([0.0, -3.3, 0.6]);
        six.speakers.push([-0.5, 0.4, 2.65]);
        let mut clocked = six.clone();
        clocked.sample_clock = Some(super::super::SampleClockModel {
            emission_m: (0..6).map(|i| 1480.0 * (0.2 + 0.2 * i as f64)).collect(),
            assumed_ppm: 0.0,
            prior_sigma_ppm: 100.0,
        });
        for truth in RECEIVERS {
            for (settings, speakers, verified) in [
                (&six, vec![0, 1, 2, 3, 4], true),
                (&clocked, vec![0, 1, 2, 3, 4], false),
                (&clocked, vec![0, 1, 2, 3, 4, 5], true),
            ] {
                let m = measured(settings, &speakers, truth, &[]);
                let fix = solve_with_depth(settings, &m, depth(truth[2])).unwrap();
                assert!(fix.residual_test.as_ref().is_some_and(|t| t.passed), "{truth:?}");
                assert_eq!(
                    fix.verified(),
                    verified,
                    "{truth:?} {speakers:?} {:?}",
                    fix.sample_clock
                );
            }
        }
    }

    #[test]
    fn a_depth_half_a_metre_off_fails_the_residual_test() {
        let mut six = authors();
        six.speakers.push([0.0, -3.3, 0.6]);
        six.speakers.push([-0.5, 0.4, 2.65]);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (speakers, dof) in [
            (vec![0, 1, 2, 3], 1),
            (vec![0, 1, 2, 3, 4], 2),
            (vec![0, 1, 2, 3, 4, 5], 3),
        ] {
            for truth in RECEIVERS {
                let noise: Vec<f64> = speakers.iter().map(|_| gaussian(&mut rng, SIGMA_M / 3.0)).collect();
                let m = measured(&six, &speakers, truth, &noise);
                assert!(solve_with_depth(&six, &m, depth(truth[2])).is_ok(), "{truth:?}");
                for wrong_by in [-0.5, 0.5] {
                    let rejected = solve_with_depth(&six, &m, depth(truth[2] + wrong_by)).unwrap_err();
                    // No speaker is excluded to make room for a wrong depth (see `solve_with_depth`).
                    assert!(
                        matches!(rejected.reason, Rejection::ResidualTestFailed { dof: d, .. } if d == dof),
                        "{speakers:?} {truth:?} {wrong_by}: {:?}",
                        rejected.reason
                    );
                }
            }
        }
    }

    /// Three speakers close together in mid-water: from behind them, the two closed-form
    /// solutions at the measured z both lie in the tank and both fit exactly.
    #[test]
    fn two_fitting_solutions_inside_the_tank_are_refused() {
        let mut settings = authors();
        settings.speakers = vec![[0.0, 0.0, 1.0], [0.6, 0.0, 1.3], [0.0, 0.6, 0.7]];
        for truth in [[-2.25, 0.0, 0.5], [-0.9, -2.7, 1.5], [2.7, -0.9, 1.5]] {
            let m = measured(&settings, &[0, 1, 2], truth, &[]);
            let d = depth(truth[2]).unwrap();
            let rejected = solve_with_depth(&settings, &m, Some(d)).unwrap_err();
            assert!(matches!(rejected.reason, Rejection::Ambiguous { .. }), "{rejected:?}");
            // Both candidates are genuine: each reproduces the pseudoranges.
            let rows: Vec<Row> = super::super::used_rows(&settings, &m, &[true; 3]).collect();
            let starts = candidates(&rows, &d).unwrap();
            assert_eq!(starts.len(), 2);
            for c in &starts {
                let p = [c.x, c.y, c.z];
                assert!(settings.tank.admits_fix(p), "{p:?}");
                for r in &rows {
                    let predicted = distance(p, r.position.into()) + c.w;
                    assert!((predicted - r.pseudorange).abs() < 1e-6, "{c:?}");
                }
            }
            assert!(starts.iter().any(|c| distance([c.x, c.y, c.z], truth) < 1e-6));
        }
    }

    #[test]
    fn a_bad_depth_is_named() {
        let settings = authors();
        let m = measured(&settings, &[0, 1, 2], RECEIVERS[0], &[]);
        let reason = |d: DepthMeasurement| solve_with_depth(&settings, &m, Some(d)).unwrap_err().reason;
        assert_eq!(
            reason(DepthMeasurement {
                z_m: f64::NAN,
                sigma_m: 0.02
            }),
            Rejection::NonFinite
        );
        assert_eq!(
            reason(DepthMeasurement { z_m: 1.0, sigma_m: 0.0 }),
            Rejection::NonPositiveDepthSigma { sigma_m: 0.0 }
        );
        let two = &m[..2];
        assert_eq!(
            solve_with_depth(&settings, two, depth(1.0)).unwrap_err().reason,
            Rejection::TooFewSpeakers { heard: 2, needed: 3 }
        );
    }
}
