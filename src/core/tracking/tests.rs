use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::model::{self, Covariance, Observation, State, DRIFT, JITTER, OFFSET, POSITION, STATES, VELOCITY};
use super::update::{self, Scalar};
use super::*;
use crate::core::geometry::distance;
use crate::core::solution::{solve, SolverSettings};

const SIGMA_M: f64 = 0.03;
const SCHEDULED_M: f64 = 740.0;
const INTERVAL_S: f64 = 10.0;
/// A reflection taken for the direct path: 15 samples at 48 kHz late.
const REFLECTION_M: f64 = 15.0 * 1480.0 / 48000.0;

fn setup() -> Setup {
    crate::config::Config::default().setup()
}

fn settings() -> TrackingSettings {
    TrackingSettings::new(&setup())
}

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// Pseudoranges of a receiver in `truth` (state order) from every speaker but `silent`, with
/// noise of SIGMA_M.
fn pseudoranges(s: &TrackingSettings, truth: &State, rng: &mut ChaCha8Rng, silent: &[usize]) -> Vec<Measurement> {
    s.speakers
        .iter()
        .enumerate()
        .filter(|(i, _)| !silent.contains(i))
        .map(|(speaker, &at)| {
            let exact_m = distance([truth[0], truth[1], truth[2]], at) + truth[OFFSET] + truth[JITTER] + SCHEDULED_M;
            // Recorded at the drift's rate, computed with a hint of 0 ppm.
            let recording_s = exact_m / s.sound_speed_m_s + s.emission_s[speaker];
            Measurement {
                speaker,
                pseudorange_m: exact_m + truth[DRIFT] * recording_s + SIGMA_M * gaussian(rng),
                sigma_m: SIGMA_M,
            }
        })
        .collect()
}

/// The single fix of `measurements`, the tank's walls not checked (a test's truth may wander).
fn single_fix(measurements: &[Measurement]) -> Solution {
    let mut settings = SolverSettings::new(&setup());
    if let crate::core::geometry::Tank::Cylinder { margin_m, .. } = &mut settings.tank {
        *margin_m = 1.0;
    }
    solve(&settings, measurements).unwrap()
}

fn input(measurements: &[Measurement], depth: Option<DepthMeasurement>) -> CycleInput<'_> {
    CycleInput {
        elapsed_s: INTERVAL_S,
        scheduled_bias_m: SCHEDULED_M,
        sample_clock_ppm: 0.0,
        measurements,
        depth,
    }
}

/// The truth one model step on, drawn from the filter's own process noise.
fn step_truth(s: &TrackingSettings, truth: &mut State, rng: &mut ChaCha8Rng) {
    let mut unused = Covariance::zeros();
    model::predict(s, INTERVAL_S, truth, &mut unused);
    let q = model::process_noise(s, INTERVAL_S);
    // Q is block-diagonal over (position, velocity) per axis, the clock pair and the jitter.
    let l = q.cholesky().map(|c| c.l()).unwrap_or_else(|| {
        let mut l = Covariance::zeros();
        for i in 0..STATES {
            l[(i, i)] = q[(i, i)].max(0.0).sqrt();
        }
        l
    });
    *truth += l * State::from_fn(|_, _| gaussian(rng));
}

/// A tracker that has followed a still receiver at `at` for `cycles` cycles, and the truth.
fn converged(s: &TrackingSettings, at: [f64; 3], cycles: usize, rng: &mut ChaCha8Rng) -> (Tracker, State) {
    let mut tracker = Tracker::new(s.clone()).unwrap();
    let mut truth = State::zeros();
    truth.fixed_rows_mut::<3>(POSITION).copy_from_slice(&at);
    truth[OFFSET] = 3.0;
    truth[DRIFT] = 1480.0 * 80e-6;
    for _ in 0..cycles {
        let m = pseudoranges(s, &truth, rng, &[]);
        let fix = single_fix(&m);
        tracker.cycle(&input(&m, None), Some(&fix)).unwrap();
        truth[OFFSET] += truth[DRIFT] * INTERVAL_S;
    }
    (tracker, truth)
}

/// A random symmetric positive definite prior around a plausible state.
fn random_prior(rng: &mut ChaCha8Rng) -> (State, Covariance) {
    let scales = [0.5, 0.5, 0.3, 0.2, 0.2, 0.05, 0.5, 0.05, 0.01];
    let mut l = Covariance::zeros();
    for i in 0..STATES {
        for j in 0..=i {
            l[(i, j)] = scales[i] * if i == j { 1.0 } else { 0.3 * gaussian(rng) };
        }
    }
    let state = State::from_fn(|i, _| match i {
        0 | 1 => rng.gen_range(-2.0..2.0),
        2 => rng.gen_range(0.4..2.3),
        _ => scales[i] * gaussian(rng),
    });
    (state, l * l.transpose())
}

#[test]
fn the_iterated_update_is_the_batch_least_squares_optimum() {
    let s = settings();
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    for trial in 0..20 {
        let (prior, p) = random_prior(&mut rng);
        let mut truth = prior;
        for i in 0..3 {
            truth[i] += 0.4 * gaussian(&mut rng);
        }
        let mut observations: Vec<Scalar> = s
            .speakers
            .iter()
            .enumerate()
            .map(|(i, &speaker_m)| {
                let observation = Observation::Pseudorange {
                    speaker_m,
                    scheduled_bias_m: SCHEDULED_M,
                    recording_s: SCHEDULED_M / 1480.0 + s.emission_s[i],
                    hinted_drift_m_s: 0.0,
                };
                Scalar {
                    observation,
                    value: observation.predict(&truth).0 + SIGMA_M * gaussian(&mut rng),
                    sigma: SIGMA_M,
                    source: Source::Speaker(i),
                }
            })
            .collect();
        observations.push(Scalar {
            observation: Observation::Depth,
            value: truth[2] + 0.02 * gaussian(&mut rng),
            sigma: 0.02,
            source: Source::Depth,
        });
        let posterior = update::iterated(&prior, &p, &observations, None);

        // Oracle: Gauss-Newton on the information form of the MAP cost, dynamic matrices, one
        // inversion per step.
        let n = STATES;
        let prior_information = DMatrix::from_fn(n, n, |i, j| p[(i, j)]).try_inverse().unwrap();
        let x0 = DVector::from_fn(n, |i, _| prior[i]);
        let mut x = x0.clone();
        let mut information = prior_information.clone();
        let mut cost = 0.0;
        for _ in 0..50 {
            let state = State::from_fn(|i, _| x[i]);
            let mut normal = prior_information.clone();
            let mut gradient = &prior_information * (&x0 - &x);
            cost = (&x - &x0).dot(&(&prior_information * (&x - &x0)));
            for o in &observations {
                let (h, row) = o.observation.predict(&state);
                let row = DVector::from_fn(n, |i, _| row[i]);
                let w = 1.0 / (o.sigma * o.sigma);
                normal += &row * row.transpose() * w;
                gradient += &row * ((o.value - h) * w);
                cost += (o.value - h).powi(2) * w;
            }
            x += normal.clone().try_inverse().unwrap() * gradient;
            information = normal;
        }
        let covariance = information.try_inverse().unwrap();
        for i in 0..n {
            assert!((posterior.state[i] - x[i]).abs() < 1e-7, "trial {trial} state {i}");
            for j in 0..n {
                let scale = (covariance[(i, i)] * covariance[(j, j)]).sqrt();
                assert!(
                    (posterior.covariance[(i, j)] - covariance[(i, j)]).abs() < 1e-6 * scale,
                    "trial {trial} covariance ({i}, {j}): {} vs {}",
                    posterior.covariance[(i, j)],
                    covariance[(i, j)]
                );
            }
        }
        assert!(
            (posterior.nis - cost).abs() < 1e-6 * cost.max(1.0),
            "trial {trial}: {} vs {cost}",
            posterior.nis
        );
    }
}

/// Fed its own model, the filter's errors match its covariance: the normalised estimation error
/// squared over position and clock offset (4 degrees of freedom) averages 4 and lies inside
/// the chi-square 95 % point 95 % of the time.
#[test]
fn a_filter_fed_its_own_model_is_consistent() {
    let mut s = settings();
    // A still-ish receiver, so that the truth stays near the speakers.
    s.motion.horizontal_acceleration_psd = 1e-9;
    s.motion.vertical_acceleration_psd = 1e-9;
    s.initial_speed_sigma_m_s = 0.001;
    s.clock.capture_jitter_s = 20e-6;
    let mut rng = ChaCha8Rng::seed_from_u64(1018);
    let chi2_95 = chi_square_quantile_upper(0.05, 4);
    let (mut sum, mut inside, mut count, mut nis_sum, mut nis_dof) = (0.0, 0, 0, 0.0, 0);
    for _run in 0..40 {
        let mut tracker = Tracker::new(s.clone()).unwrap();
        let mut truth = State::zeros();
        for i in 0..2 {
            truth[i] = rng.gen_range(-1.5..1.5);
        }
        truth[2] = rng.gen_range(0.6..2.1);
        for i in 0..3 {
            truth[VELOCITY + i] = s.initial_speed_sigma_m_s * gaussian(&mut rng);
        }
        truth[OFFSET] = rng.gen_range(-10.0..10.0);
        truth[DRIFT] = 1480.0 * 200e-6 * gaussian(&mut rng);
        truth[JITTER] = 1480.0 * s.clock.capture_jitter_s * gaussian(&mut rng);
        for cycle in 0..50 {
            if cycle > 0 {
                step_truth(&s, &mut truth, &mut rng);
            }
            let m = pseudoranges(&s, &truth, &mut rng, &[]);
            let fix = single_fix(&m);
            let report = tracker.cycle(&input(&m, None), Some(&fix)).unwrap();
            if let Some(nis) = report.nis {
                nis_sum += nis;
                nis_dof += report.used;
            }
            // The first cycles rest on the single fix, whose clock bias holds the jitter.
            if cycle < 3 {
                continue;
            }
            let t = tracker.track.unwrap();
            let idx = [POSITION, POSITION + 1, POSITION + 2, OFFSET];
            let e = nalgebra::Vector4::from_fn(|i, _| t.state[idx[i]] - truth[idx[i]]);
            let p = nalgebra::Matrix4::from_fn(|i, j| t.covariance[(idx[i], idx[j])]);
            let nees = e.dot(&(p.try_inverse().unwrap() * e));
            sum += nees;
            inside += usize::from(nees <= chi2_95);
            count += 1;
        }
    }
    let mean = sum / count as f64;
    let fraction = inside as f64 / count as f64;
    assert!((3.5..4.5).contains(&mean), "mean NEES {mean} over {count}");
    assert!((0.92..0.98).contains(&fraction), "inside 95 %: {fraction}");
    let nis_mean = nis_sum / nis_dof as f64;
    assert!((0.9..1.1).contains(&nis_mean), "NIS per observation {nis_mean}");
}

#[test]
fn a_reflection_is_excluded_when_the_rest_identify_it() {
    let s = settings();
    let mut rng = ChaCha8Rng::seed_from_u64(2018);
    let at = [0.77, -0.77, 1.87];
    let (tracker, truth) = converged(&s, at, 10, &mut rng);
    let clean = pseudoranges(&s, &truth, &mut rng, &[]);
    let depth = Some(DepthMeasurement {
        z_m: at[2] + 0.003,
        sigma_m: 0.01,
    });
    let mut reference = tracker.clone();
    let expected = reference.cycle(&input(&clean, depth), None).unwrap();
    assert_eq!(expected.verdict, Verdict::Updated);
    for k in 0..s.speakers.len() {
        let mut wrong = clean.clone();
        wrong[k].pseudorange_m += REFLECTION_M;
        let report = tracker.clone().cycle(&input(&wrong, depth), None).unwrap();
        assert_eq!(report.verdict, Verdict::Excluded, "speaker {k}: {report:?}");
        let rejected = report.rejected.as_slice();
        assert_eq!(rejected.len(), 1);
        assert_eq!(rejected[0].source, Source::Speaker(k));
        assert!(rejected[0].normalised > 3.3, "{rejected:?}");
        assert!((rejected[0].innovation_m - REFLECTION_M).abs() < 0.15, "{rejected:?}");
        let moved = distance(
            report.estimate.unwrap().position_m,
            expected.estimate.unwrap().position_m,
        );
        assert!(moved < 0.05, "speaker {k}: {moved} m");
    }
}

/// Four speakers and no depth: the clock's one redundant equation sees a reflection but mostly
/// cannot place it; the filter then withholds the cycle (the prediction stands), and it never
/// blames a good speaker.
#[test]
fn four_speakers_without_depth_withhold_or_blame_the_right_speaker() {
    let s = settings();
    let mut rng = ChaCha8Rng::seed_from_u64(3018);
    let (tracker, truth) = converged(&s, [-1.1, -2.05, 1.87], 10, &mut rng);
    let prediction = tracker.clone().cycle(&input(&[], None), None).unwrap();
    assert_eq!(prediction.verdict, Verdict::Coasted);
    let clean = pseudoranges(&s, &truth, &mut rng, &[]);
    let mut withheld = 0;
    for k in 0..4 {
        let mut wrong = clean.clone();
        wrong[k].pseudorange_m += REFLECTION_M;
        let report = tracker.clone().cycle(&input(&wrong, None), None).unwrap();
        match report.verdict {
            Verdict::Withheld => {
                withheld += 1;
                assert_eq!(report.rejected.as_slice().len(), 4);
                assert_eq!(report.estimate, prediction.estimate);
            }
            Verdict::Excluded => assert_eq!(report.rejected.as_slice()[0].source, Source::Speaker(k)),
            other => panic!("speaker {k}: {other:?}"),
        }
    }
    assert!(withheld > 0);
}

#[test]
fn a_clock_step_restarts_the_track_and_keeps_the_drift() {
    let s = settings();
    let mut rng = ChaCha8Rng::seed_from_u64(4018);
    let (mut tracker, mut truth) = converged(&s, [0.0, 1.45, 1.23], 12, &mut rng);
    let drift = tracker.estimate().unwrap().drift_ppm;
    truth[OFFSET] += 1480.0;
    let mut verdicts = Vec::new();
    for _ in 0..3 {
        let m = pseudoranges(&s, &truth, &mut rng, &[]);
        let fix = single_fix(&m);
        verdicts.push(tracker.cycle(&input(&m, None), Some(&fix)).unwrap().verdict);
        truth[OFFSET] += truth[DRIFT] * INTERVAL_S;
    }
    assert_eq!(verdicts, [Verdict::Withheld, Verdict::Reinitialised, Verdict::Updated]);
    let e = tracker.estimate().unwrap();
    assert!(
        (e.drift_ppm - drift).abs() < 3.0 * e.drift_sigma_ppm,
        "{drift} -> {e:?}"
    );
    assert!((e.clock_offset_m - (truth[OFFSET] - truth[DRIFT] * INTERVAL_S)).abs() < 0.1);
}

#[test]
fn two_speakers_still_inform_the_track() {
    let s = settings();
    let mut rng = ChaCha8Rng::seed_from_u64(5018);
    let (tracker, truth) = converged(&s, [1.05, 1.05, 1.87], 10, &mut rng);
    let trace = |e: Estimate| (0..3).map(|i| e.position_covariance_m2[i][i]).sum::<f64>();
    let coasted = tracker.clone().cycle(&input(&[], None), None).unwrap();
    let m = pseudoranges(&s, &truth, &mut rng, &[1, 3]);
    let report = tracker.clone().cycle(&input(&m, None), None).unwrap();
    assert_eq!(report.verdict, Verdict::Updated);
    assert_eq!(report.used, 2);
    assert!(trace(report.estimate.unwrap()) < 0.8 * trace(coasted.estimate.unwrap()));
}

#[test]
fn a_new_sound_speed_keeps_the_clock_in_seconds_and_the_track() {
    let s = settings();
    let mut rng = ChaCha8Rng::seed_from_u64(6018);
    let (mut tracker, mut truth) = converged(&s, [-0.8, 0.6, 1.4], 12, &mut rng);
    let before = tracker.estimate().unwrap();
    // The water warms by 3.3 °C: 1480 -> 1490 m/s.
    let k = 1490.0 / s.sound_speed_m_s;
    tracker.set_sound_speed_m_s(1490.0).unwrap();
    let after = tracker.estimate().unwrap();
    let seconds = |m: f64, c: f64| m / c;
    assert!((seconds(after.clock_offset_m, 1490.0) - seconds(before.clock_offset_m, 1480.0)).abs() < 1e-15);
    assert!((after.clock_offset_sigma_m / before.clock_offset_sigma_m - k).abs() < 1e-12);
    assert!(
        (after.drift_ppm - before.drift_ppm).abs() < 1e-9,
        "{before:?} -> {after:?}"
    );
    assert!((after.drift_sigma_ppm - before.drift_sigma_ppm).abs() < 1e-9);
    assert_eq!(after.position_m, before.position_m);
    assert_eq!(after.position_covariance_m2, before.position_covariance_m2);
    // The next cycles' pseudoranges at 1490 m/s (the truth's clock in metres of the new speed)
    // update the track as before.
    let s1490 = tracker.settings().clone();
    truth[OFFSET] *= k;
    truth[DRIFT] *= k;
    for _ in 0..3 {
        let m = pseudoranges(&s1490, &truth, &mut rng, &[]);
        let report = tracker.cycle(&input(&m, None), Some(&single_fix(&m))).unwrap();
        assert_eq!(report.verdict, Verdict::Updated);
        truth[OFFSET] += truth[DRIFT] * INTERVAL_S;
    }
    let e = tracker.estimate().unwrap();
    let offset_m = truth[OFFSET] - truth[DRIFT] * INTERVAL_S;
    assert!(
        (e.clock_offset_m - offset_m).abs() < 3.0 * e.clock_offset_sigma_m,
        "{e:?} vs {offset_m}"
    );
    assert!(tracker.set_sound_speed_m_s(f64::NAN).is_err());
    assert!(tracker.set_sound_speed_m_s(0.0).is_err());
}

#[test]
fn bad_input_is_a_typed_error() {
    let s = settings();
    let mut rng = ChaCha8Rng::seed_from_u64(6018);
    let (tracker, truth) = converged(&s, [0.0, 0.0, 1.87], 2, &mut rng);
    let good = pseudoranges(&s, &truth, &mut rng, &[]);
    let run = |measurements: &[Measurement], depth, elapsed_s: f64| {
        let input = CycleInput {
            elapsed_s,
            ..input(measurements, depth)
        };
        tracker.clone().cycle(&input, None).unwrap_err()
    };
    assert_eq!(run(&good, None, -1.0), TrackingError::Elapsed(-1.0));
    assert!(matches!(run(&good, None, f64::NAN), TrackingError::Elapsed(_)));
    let mut bad = good.clone();
    bad[1].sigma_m = 0.0;
    assert!(matches!(
        run(&bad, None, 10.0),
        TrackingError::BadMeasurement { index: 1, .. }
    ));
    bad[1].sigma_m = 0.03;
    bad[1].pseudorange_m = f64::INFINITY;
    assert!(matches!(
        run(&bad, None, 10.0),
        TrackingError::BadMeasurement { index: 1, .. }
    ));
    bad[1] = good[0];
    assert_eq!(
        run(&bad, None, 10.0),
        TrackingError::DuplicateSpeaker { index: 1, speaker: 0 }
    );
    bad[1].speaker = 9;
    assert!(matches!(
        run(&bad, None, 10.0),
        TrackingError::UnknownSpeaker { speaker: 9, .. }
    ));
    let depth = Some(DepthMeasurement {
        z_m: 1.0,
        sigma_m: -0.1,
    });
    assert!(matches!(run(&good, depth, 10.0), TrackingError::BadDepth { .. }));

    let mut wrong = settings();
    wrong.gate_probability = 1.0;
    assert!(matches!(
        Tracker::new(wrong).unwrap_err(),
        TrackingError::Setting {
            name: "gate_probability",
            ..
        }
    ));
    let mut wrong = settings();
    wrong.clock.white_frequency_h0 = -1e-19;
    assert!(matches!(
        Tracker::new(wrong).unwrap_err(),
        TrackingError::Setting { .. }
    ));
    let mut wrong = settings();
    wrong.speakers = vec![[0.0; 3]; MAX_SPEAKERS + 1];
    assert!(matches!(
        Tracker::new(wrong).unwrap_err(),
        TrackingError::SpeakerCount { .. }
    ));
}

/// The derivation's claim: a steady crystal and a capture start known to a sample take the clock
/// bias out of the vertical, so the filter's z comes close to the known-clock bound; a capture
/// start known to a millisecond leaves the single fix's z.
#[test]
fn the_clock_narrows_the_vertical_only_when_the_capture_start_is_known() {
    let s = settings();
    let sigmas = [SIGMA_M; 4];
    for at in [[0.77, -0.77, 1.87], [-1.9, 0.0, 1.23], [0.0, 1.45, 2.36]] {
        let steady = steady_state(&s, at, &sigmas, None, INTERVAL_S);
        assert!(steady.cycles < MAX_CYCLES_USED, "{steady:?}");
        let (single, filtered, bound) = (
            steady.single_fix_sigma_m[2],
            steady.filtered_sigma_m[2],
            steady.clock_known_sigma_m[2],
        );
        assert!(bound < single, "{steady:?}");
        // More than half of what a known clock would give, and not beyond it (the motion model
        // adds next to nothing in z).
        assert!(filtered < single - 0.5 * (single - bound), "{steady:?}");
        assert!(filtered > 0.97 * bound, "{steady:?}");
        let mut jittery = s.clone();
        jittery.clock.capture_jitter_s = 1e-3;
        let loose = steady_state(&jittery, at, &sigmas, None, INTERVAL_S);
        assert!(loose.filtered_sigma_m[2] > 0.95 * single, "{loose:?}");
        assert!(loose.filtered_sigma_m[2] <= single * 1.0001, "{loose:?}");
    }
}

const MAX_CYCLES_USED: usize = 10_000;

#[test]
fn measurements_are_read_from_an_outcome() {
    let setup = setup();
    let mut outcome = Outcome::no_signal(&setup, crate::core::pipeline::NoSignalReason::Capture("test".into()));
    outcome.speakers[2].pseudorange_m = Some(741.0);
    outcome.speakers[2].sigma_m = Some(0.04);
    outcome.speakers[3].pseudorange_m = Some(742.0);
    let m: Vec<Measurement> = measurements(&outcome).collect();
    assert_eq!(
        m,
        [Measurement {
            speaker: 2,
            pseudorange_m: 741.0,
            sigma_m: 0.04
        }]
    );
}
