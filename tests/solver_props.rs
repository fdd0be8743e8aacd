//! Properties of the position solver over random geometry: exact recovery from noiseless
//! pseudoranges, typed rejection of degenerate speaker layouts, and no panic on garbage.

use fishloc::config::Tank;
use fishloc::core::solution::{solve, Measurement, Rejection, SolverSettings};
use proptest::prelude::*;

/// The speakers and receiver live in this box (x, y centred on 0, floor at z = 0).
const BOX_M: [f64; 3] = [9.0, 9.0, 3.5];

fn settings(speakers: Vec<[f64; 3]>) -> SolverSettings {
    SolverSettings {
        speakers,
        tank: Tank::Box {
            size_m: BOX_M,
            margin_m: 0.1,
        },
        // The recovery property is about the numerics; the geometry below is well spread.
        gdop_limit: 1e4,
        max_iterations: 20,
        convergence_m: 1e-6,
        false_alarm_probability: 1e-3,
        sample_clock: None,
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn point_in_box() -> impl Strategy<Value = [f64; 3]> {
    (
        -BOX_M[0] / 2.0..BOX_M[0] / 2.0,
        -BOX_M[1] / 2.0..BOX_M[1] / 2.0,
        0.0..BOX_M[2],
    )
        .prop_map(|(x, y, z)| [x, y, z])
}

/// Four speakers near alternate corners of the box (a tetrahedron, never flat), then 0..=4 more
/// anywhere in it, and a receiver inside the tetrahedron (a convex combination of its corners with
/// every weight well above zero, so it keeps clear of the speakers and faces).
fn spread_geometry() -> impl Strategy<Value = (Vec<[f64; 3]>, [f64; 3])> {
    let corners = [[-3.5, -3.5, 0.3], [3.5, -3.5, 3.2], [3.5, 3.5, 0.3], [-3.5, 3.5, 3.2]];
    let jitter = prop::array::uniform4(prop::array::uniform3(-0.3f64..0.3));
    let extra = prop::collection::vec(point_in_box(), 0..=4);
    let weights = prop::array::uniform4(0.15f64..1.0);
    (jitter, extra, weights).prop_map(move |(jitter, extra, weights)| {
        let mut speakers: Vec<[f64; 3]> = corners
            .iter()
            .zip(jitter)
            .map(|(c, j)| [c[0] + j[0], c[1] + j[1], c[2] + j[2]])
            .collect();
        let total: f64 = weights.iter().sum();
        let mut receiver = [0.0; 3];
        for (s, w) in speakers.iter().zip(weights) {
            for k in 0..3 {
                receiver[k] += w / total * s[k];
            }
        }
        speakers.extend(extra);
        (speakers, receiver)
    })
}

fn noiseless(speakers: &[[f64; 3]], receiver: [f64; 3], bias: f64, sigmas: &[f64]) -> Vec<Measurement> {
    speakers
        .iter()
        .zip(sigmas.iter().cycle())
        .enumerate()
        .map(|(speaker, (&s, &sigma_m))| Measurement {
            speaker,
            pseudorange_m: distance(receiver, s) + bias,
            sigma_m,
        })
        .collect()
}

/// `count` points on a random plane (`line` = false) or line through the box.
fn flat_layout(count: usize, line: bool) -> impl Strategy<Value = Vec<[f64; 3]>> {
    let direction = prop::array::uniform3(-1.0f64..1.0)
        .prop_filter("a usable direction", |d| d.iter().map(|v| v * v).sum::<f64>() > 0.05);
    (
        point_in_box(),
        direction.clone(),
        direction,
        prop::collection::vec((-3.0f64..3.0, -3.0f64..3.0), count),
    )
        .prop_filter_map("independent plane directions", move |(origin, u, v, coefficients)| {
            let cross = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            if !line && cross.iter().map(|c| c * c).sum::<f64>() < 0.05 {
                return None;
            }
            Some(
                coefficients
                    .iter()
                    .map(|&(a, b)| {
                        let b = if line { 0.0 } else { b };
                        [0, 1, 2].map(|k| origin[k] + a * u[k] + b * v[k])
                    })
                    .collect(),
            )
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn noiseless_pseudoranges_give_back_position_and_bias(
        (speakers, receiver) in spread_geometry(),
        bias in -100.0f64..100.0,
        sigmas in prop::collection::vec(0.01f64..0.1, 8),
    ) {
        let measurements = noiseless(&speakers, receiver, bias, &sigmas);
        let fix = solve(&settings(speakers.clone()), &measurements)
            .map_err(|r| TestCaseError::fail(format!("{} for {speakers:?} / {receiver:?}", r.reason)))?;
        prop_assert!(distance(fix.position_m, receiver) < 1e-6, "{:?} vs {receiver:?}", fix.position_m);
        prop_assert!((fix.clock_bias_m - bias).abs() < 1e-6, "{} vs {bias}", fix.clock_bias_m);
        prop_assert_eq!(fix.excluded, None);
        prop_assert_eq!(fix.residual_test.is_some(), speakers.len() >= 5);
    }

    #[test]
    fn flat_speaker_layouts_are_rejected_with_a_typed_reason(
        speakers in (4usize..=8, any::<bool>()).prop_flat_map(|(count, line)| flat_layout(count, line)),
        receiver in point_in_box(),
        bias in -100.0f64..100.0,
    ) {
        let measurements = noiseless(&speakers, receiver, bias, &[0.03]);
        let reason = solve(&settings(speakers), &measurements).map(|_| ()).map_err(|r| r.reason);
        prop_assert!(
            matches!(reason, Err(Rejection::Degenerate) | Err(Rejection::GdopExceeded { .. })),
            "{reason:?}"
        );
    }

    #[test]
    fn garbage_pseudoranges_never_panic_and_an_accepted_fix_is_sane(
        speakers in prop::collection::vec(point_in_box(), 4..=8),
        pseudoranges in prop::collection::vec(
            prop_oneof![-50.0f64..50.0, prop::num::f64::NORMAL | prop::num::f64::ZERO | prop::num::f64::SUBNORMAL],
            4..=8,
        ),
        sigmas in prop::collection::vec(prop_oneof![0.001f64..10.0, prop::num::f64::NORMAL], 8),
        speaker_offset in 0usize..3,
    ) {
        let n = speakers.len();
        let measurements: Vec<Measurement> = pseudoranges
            .iter()
            .zip(&sigmas)
            .enumerate()
            .map(|(i, (&pseudorange_m, &sigma_m))| Measurement {
                // Now and then an index past the configured speakers.
                speaker: (i + speaker_offset) % (n + 1),
                pseudorange_m,
                sigma_m,
            })
            .collect();
        let settings = settings(speakers);
        match solve(&settings, &measurements) {
            Ok(fix) => {
                prop_assert!(fix.position_m.iter().all(|v| v.is_finite()) && fix.clock_bias_m.is_finite());
                prop_assert!(settings.tank.admits_fix(fix.position_m));
                prop_assert!(fix.dop.gdop <= settings.gdop_limit);
                prop_assert!(fix.residual_test.is_none_or(|t| t.passed));
                prop_assert_eq!(fix.residuals_m.len(), measurements.len());
            }
            Err(rejected) => prop_assert!(!rejected.reason.to_string().is_empty()),
        }
    }
}
