//! The solver's unit tests: exact recovery, covariance and DOPs against independent oracles, the
//! error radii, chi-square quantiles, fault exclusion and every rejection.

use super::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const SIGMA: f64 = 0.03;

/// Row-major 4x4, as [`Solution::covariance_m2`]: the oracles below work on plain arrays, apart
/// from the solver's nalgebra.
type Mat4 = [[f64; 4]; 4];

/// normal += weight * a a^T
fn accumulate(normal: &mut Mat4, a: [f64; 4], weight: f64) {
    for r in 0..4 {
        for c in 0..4 {
            normal[r][c] += weight * a[r] * a[c];
        }
    }
}

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm3(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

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

/// Inverse by Gauss-Jordan elimination with partial pivoting: an oracle independent of Cholesky.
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
fn chi_square_quantiles_keep_their_digits_far_into_the_tail() {
    // dof 2 is exact in closed form at any tail; the others against 40-digit references (mpmath).
    for p in [1e-3, 1e-9, 1e-15, 1e-17] {
        let q = chi_square_quantile_upper(p, 2);
        assert!((q / (-2.0 * p.ln()) - 1.0).abs() < 1e-12, "tail {p}: {q}");
    }
    for (p, dof, reference) in [
        (1e-9, 1, 37.324_893_051_362_33),
        (1e-9, 5, 50.692_193_701_543_03),
        (1e-16, 3, 77.608_102_050_373_71),
    ] {
        let q = chi_square_quantile_upper(p, dof);
        assert!((q / reference - 1.0).abs() < 1e-12, "tail {p} dof {dof}: {q}");
    }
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

/// Five speakers, the fourth's pseudorange 1 m off: named as suspect (a clipped chirp) it is
/// excluded and the other four give the true position, unverified (four leave no test); named
/// with another suspect, which of the two to drop cannot be told, so the fix is refused.
#[test]
fn a_suspect_that_disagrees_is_excluded_with_five() {
    let mut settings = authors();
    settings.speakers.push([0.0, -3.3, 0.6]);
    let truth = [0.4, 1.9, 1.2];
    let mut measurements = exact(&settings, truth, 3.0);
    measurements[3].pseudorange_m += 1.0;
    let suspects = [false, false, false, true, false];
    let fix = solve_with_suspects(&settings, &measurements, None, None, &suspects).unwrap();
    assert_eq!(fix.excluded, Some(3));
    assert_eq!(fix.used, vec![true, true, true, false, true]);
    assert!(distance(fix.position_m, truth) < 1e-6, "{:?}", fix.position_m);
    assert!(fix.residual_test.is_none() && !fix.verified());
    assert!(fix.residuals_m[3] > 0.7, "{:?}", fix.residuals_m);

    let two = [false, true, false, true, false];
    let rejected = solve_with_suspects(&settings, &measurements, None, None, &two).unwrap_err();
    assert_eq!(rejected.reason.code(), "residual_test");
}

/// A suspect that agrees with the others is kept: the test passes, nothing is excluded.
#[test]
fn a_suspect_that_agrees_is_kept() {
    let mut settings = authors();
    settings.speakers.push([0.0, -3.3, 0.6]);
    let measurements = exact(&settings, [0.4, 1.9, 1.2], 3.0);
    let fix = solve_with_suspects(
        &settings,
        &measurements,
        None,
        None,
        &[true, false, false, false, false],
    )
    .unwrap();
    assert_eq!(fix.excluded, None);
    assert!(fix.used.iter().all(|&u| u) && fix.verified());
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

/// In the authors' tank, by the wall beside S4: the pseudoranges of `TWIN_ROOTS_TRUTH` have a
/// second exact solution about 0.6 m away, just inside the walls less their margin.
const TWIN_ROOTS_TRUTH: [f64; 3] = [3.3, -0.3, 1.65];

/// The other root of `TWIN_ROOTS_TRUTH`'s pseudoranges, from the ambiguous rejection.
fn twin_of_truth(settings: &SolverSettings) -> [f64; 3] {
    let rejected = solve(settings, &exact(settings, TWIN_ROOTS_TRUTH, 2.0)).unwrap_err();
    let Rejection::Ambiguous { roots_m, .. } = rejected.reason else {
        panic!("{:?}", rejected.reason)
    };
    let near_truth = |p: [f64; 3]| distance(p, TWIN_ROOTS_TRUTH) < 1e-6;
    assert!(roots_m.iter().filter(|&&p| near_truth(p)).count() == 1, "{roots_m:?}");
    *roots_m.iter().find(|&&p| !near_truth(p)).unwrap()
}

#[test]
fn two_roots_inside_the_tank_are_ambiguous_and_both_named() {
    let settings = authors();
    let measurements = exact(&settings, TWIN_ROOTS_TRUTH, 2.0);
    let rejected = solve(&settings, &measurements).unwrap_err();
    assert_eq!(rejected.reason.code(), "ambiguous");
    let twin = twin_of_truth(&settings);
    let Rejection::Ambiguous { separation_m, .. } = rejected.reason else {
        unreachable!()
    };
    assert!((separation_m - distance(twin, TWIN_ROOTS_TRUTH)).abs() < 1e-9);
    assert!(separation_m > 0.3, "{separation_m}");
    assert!(settings.tank.admits_fix(twin), "{twin:?}");
    // The twin is a genuine solution: its ranges differ from the truth's by one common bias.
    let offsets: Vec<f64> = settings
        .speakers
        .iter()
        .zip(&measurements)
        .map(|(&s, m)| m.pseudorange_m - distance(twin, s))
        .collect();
    assert!(offsets.iter().all(|o| (o - offsets[0]).abs() < 1e-6), "{offsets:?}");
    let text = rejected.reason.to_string();
    assert!(text.contains("(3.300, -0.300, 1.650)"), "{text}");
    assert!(
        text.contains(&format!("({:.3}, {:.3}, {:.3})", twin[0], twin[1], twin[2])),
        "{text}"
    );
}

#[test]
fn the_tank_settles_two_roots_when_one_lies_outside() {
    let mut settings = authors();
    let twin = twin_of_truth(&settings);
    // Without the walls' margin of slack the twin lies outside the water; the truth stays inside.
    settings.tank = match settings.tank {
        Tank::Cylinder { radius_m, depth_m, .. } => Tank::Cylinder {
            radius_m,
            depth_m,
            margin_m: 0.0,
        },
        Tank::Box { .. } => unreachable!("the authors' tank is a cylinder"),
    };
    assert!(!settings.tank.admits_fix(twin) && settings.tank.admits_fix(TWIN_ROOTS_TRUTH));
    let fix = solve(&settings, &exact(&settings, TWIN_ROOTS_TRUTH, 2.0)).unwrap();
    assert!(
        distance(fix.position_m, TWIN_ROOTS_TRUTH) < 1e-6,
        "{:?}",
        fix.position_m
    );
}

#[test]
fn the_previous_fix_settles_two_roots_when_it_reaches_one() {
    let settings = authors();
    let twin = twin_of_truth(&settings);
    let measurements = exact(&settings, TWIN_ROOTS_TRUTH, 2.0);
    let half = distance(twin, TWIN_ROOTS_TRUTH) / 2.0;
    // The fix's position, or why not.
    let with = |position_m: [f64; 3], within_m: f64| {
        let previous = Some(PreviousFix { position_m, within_m });
        solve_with_hints(&settings, &measurements, None, previous)
            .map(|fix| fix.position_m)
            .map_err(|rejected| rejected.reason)
    };
    let near_truth = [3.25, -0.25, 1.6];
    let fix = with(near_truth, half).unwrap();
    assert!(distance(fix, TWIN_ROOTS_TRUTH) < 1e-6, "{fix:?}");
    // The hint only chooses: near the twin, the twin is the fix.
    let fix = with(twin, half).unwrap();
    assert!(distance(fix, twin) < 1e-6, "{fix:?}");
    // Reaching both, or neither, settles nothing.
    let midpoint = [0, 1, 2].map(|k| (twin[k] + TWIN_ROOTS_TRUTH[k]) / 2.0);
    assert_eq!(with(midpoint, 2.0 * half).unwrap_err().code(), "ambiguous");
    assert_eq!(with([-2.0, 0.0, 1.0], 1.0).unwrap_err().code(), "ambiguous");
    assert_eq!(with(near_truth, -1.0).unwrap_err().code(), "ambiguous");
    assert_eq!(with([f64::NAN, 0.0, 1.0], 1.0).unwrap_err(), Rejection::NonFinite);
}

#[test]
fn of_two_roots_within_each_others_error_the_more_precise_is_the_fix() {
    // Beside S2 at GDOP 17: the other root, 0.5 m away at GDOP 27, lies within 3 sigma of it.
    let settings = authors();
    let truth = [-2.1, 2.4, 2.25];
    let fix = solve(&settings, &exact(&settings, truth, 2.0)).unwrap();
    assert!(distance(fix.position_m, truth) < 1e-6, "{:?}", fix.position_m);
    assert!((fix.dop.gdop - 16.98).abs() < 0.01, "{}", fix.dop.gdop);
}

#[test]
fn pseudoranges_no_position_fits_are_refused_for_their_gdop_not_as_degenerate() {
    // Simulated (`fishloc demo --position 3.2,0.3,2.0 --seed 3`, true GDOP 16.3): every arrival
    // within a sample, yet no position fits these four pseudoranges exactly; the best fit lies on
    // the fold where the two roots meet. And eval-dev's rec_091 (its geometry C, the receiver
    // 1.3 m from S4 by the wall, true GDOP 24.5): the least-squares minimum sits where the normal
    // matrix is singular, and Gauss-Newton swings about it without settling; that is `gdop` too,
    // not `diverged`.
    let geometry_c = vec![
        [3.195, 1.1629, 1.05],
        [-1.1629, 3.195, 1.65],
        [-3.195, -1.1629, 1.3],
        [1.1629, -3.195, 1.85],
    ];
    let cases = [
        (authors().speakers, [764.467, 764.1949, 761.1033, 758.7886]),
        (geometry_c, [1062.9066, 1063.8598, 1061.2429, 1058.5354]),
    ];
    for (speakers, pseudoranges) in cases {
        let settings = SolverSettings { speakers, ..authors() };
        let measurements: Vec<Measurement> = pseudoranges
            .iter()
            .enumerate()
            .map(|(speaker, &pseudorange_m)| Measurement {
                speaker,
                pseudorange_m,
                sigma_m: SIGMA,
            })
            .collect();
        let why = reason(solve(&settings, &measurements));
        assert_eq!(why.code(), "gdop", "{why:?}");
        if let Rejection::UnsettledGdop {
            gdop,
            limit,
            iterations,
        } = why
        {
            assert!(gdop > limit && iterations == settings.max_iterations, "{why:?}");
            assert!(why.to_string().contains("did not settle"), "{why}");
        }
    }
}
