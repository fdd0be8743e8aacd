use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::model::{self, Covariance, Observation, State, DRIFT, JITTER, OFFSET, POSITION, STATES, VELOCITY};
use super::update::{self, Scalar};
use super::*;
use crate::core::geometry::distance;
use crate::core::solution::{chi_square_quantile_upper, solve, SolverSettings};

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

/// Plain Gauss-Newton on the information form of the MAP cost, dynamic matrices, one inversion
/// per pass, `passes` passes from the prior: the state, the information at the last
/// linearisation and the cost there. With 8 passes it is the update before the line search.
fn gauss_newton_oracle(
    prior: &State,
    p: &Covariance,
    observations: &[Scalar],
    passes: usize,
) -> (DVector<f64>, DMatrix<f64>, f64) {
    let n = STATES;
    let prior_information = DMatrix::from_fn(n, n, |i, j| p[(i, j)]).try_inverse().unwrap();
    let x0 = DVector::from_fn(n, |i, _| prior[i]);
    let mut x = x0.clone();
    let mut information = prior_information.clone();
    let mut cost = 0.0;
    for _ in 0..passes {
        let state = State::from_fn(|i, _| x[i]);
        let mut normal = prior_information.clone();
        let mut gradient = &prior_information * (&x0 - &x);
        cost = (&x - &x0).dot(&(&prior_information * (&x - &x0)));
        for o in observations {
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
    (x, information, cost)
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

        let (x, information, cost) = gauss_newton_oracle(&prior, &p, &observations, 50);
        let n = STATES;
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

/// A bias of 4.5 sigma of its pseudorange's w-statistic (the redundancy's figure) passes the NIS's
/// chi-square gate in about 40 % of cycles; the one-sided w-test still sees most of those, and
/// a consistent cycle fails it no more often than the gate's α says.
#[test]
fn the_w_test_catches_biases_the_nis_lets_through_and_rarely_a_consistent_cycle() {
    let s = settings();
    let mut rng = ChaCha8Rng::seed_from_u64(6018);
    let (tracker, truth) = converged(&s, [0.8, -1.2, 1.1], 10, &mut rng);
    let (mut alarms, mut hidden, mut caught, mut blamed) = (0, 0, 0, 0);
    for trial in 0..600 {
        let clean = pseudoranges(&s, &truth, &mut rng, &[]);
        let depth = Some(DepthMeasurement {
            z_m: truth[2] + 0.02 * gaussian(&mut rng),
            sigma_m: 0.02,
        });
        let report = tracker.clone().cycle(&input(&clean, depth), None).unwrap();
        alarms += usize::from(report.verdict != Verdict::Updated);
        let victim = trial % clean.len();
        let r = tracker.clone().redundancy(&input(&clean, depth)).unwrap().unwrap();
        let mut wrong = clean.clone();
        wrong[victim].pseudorange_m += 4.5 * SIGMA_M / r.redundancy[victim].sqrt();
        let mut biased = tracker.clone();
        let n = biased.load(&input(&wrong, depth)).unwrap();
        let Track {
            mut state,
            mut covariance,
        } = biased.track.unwrap();
        model::predict(&s, INTERVAL_S, &mut state, &mut covariance);
        let full = update::iterated(&state, &covariance, &biased.observations[..n], None);
        if full.nis > biased.thresholds.nis[n] {
            continue;
        }
        hidden += 1;
        let report = biased.cycle(&input(&wrong, depth), None).unwrap();
        caught += usize::from(report.verdict != Verdict::Updated);
        blamed += usize::from(
            report.verdict == Verdict::Excluded
                && report.rejected.as_slice()[0].source != Source::Speaker(wrong[victim].speaker),
        );
    }
    // α = 0.001 per cycle: 0.6 false alarms expected in 600.
    assert!(alarms <= 4, "{alarms} of 600 consistent cycles failed the gate");
    assert!(hidden >= 60, "{hidden}");
    // The NIS alone saw none of them (178 of 254 seen when written).
    assert!(caught * 2 >= hidden, "{caught} of {hidden} seen");
    assert!(blamed * 50 <= hidden, "{blamed} of {hidden} blamed a good speaker");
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

/// The prediction (`state`, `covariance`) of `tracker` one interval on and the observations it
/// loads from `measurements`.
fn prediction_and_observations(
    tracker: &Tracker,
    measurements: &[Measurement],
    depth: Option<DepthMeasurement>,
) -> (State, Covariance, Vec<Scalar>) {
    let track = tracker.track.unwrap();
    let (mut state, mut covariance) = (track.state, track.covariance);
    model::predict(tracker.settings(), INTERVAL_S, &mut state, &mut covariance);
    let mut probe = tracker.clone();
    let n = probe.load(&input(measurements, depth)).unwrap();
    (state, covariance, probe.observations[..n].to_vec())
}

/// docs/TRACKING.md §5's rendered cycle 84 (`fishloc eval --track 300 --effects
/// speaker,mic,reverb,scatter,pink,tank --snr-db 20`, report seeds), its prediction and
/// observations as the filter had them: the prediction 1.8 m off (cycle 83's update had moved the
/// track and its velocity), speaker 1 late by ~0.7 m with the 0.5 m sigma the locator gave it, so
/// that three good speakers and the clock place the receiver: two points do, mirrored through
/// the plane of those speakers, the truth's 0.10 m off (MAP cost 2.77) and its mirror's 0.59 m
/// off at z 1.46 (cost 3.38). Plain Gauss-Newton from the prediction swings between points 20 m
/// apart and, stopped after its 8 passes, lands 5 m from the truth, above the water, with a NIS
/// inside the gate (it was accepted as `updated`). The line-searched update converges, to the
/// mirror (the nearer basin from the prediction): within a metre, but not the right point; the
/// gate's mirror probe finds the other minimum and withholds the cycle (docs/TRACKING.md §7).
#[test]
fn a_prediction_far_off_with_a_late_speaker_no_longer_swings() {
    let truth = [2.657454321865433, 0.49864211600812636, 0.9266940510199122];
    let prior = State::from_column_slice(&[
        3.4795738378787133,
        -0.6235760176610382,
        1.9413127088201039,
        0.13757129800985282,
        -0.05310534471511521,
        0.06295742811538303,
        -216.63588341636964,
        -0.2696265854150189,
        0.0,
    ]);
    let p = Covariance::from_column_slice(&[
        6.237061244055363,
        -0.03776710136388807,
        -0.06850134005640134,
        0.789700221644128,
        -0.002046973726695375,
        -0.0035862893772497947,
        -0.0006888143639221397,
        -5.232953660587208e-06,
        0.0,
        -0.03776710136388349,
        6.334094533043343,
        0.2088436664108462,
        -0.0021577845553354008,
        0.79503341970582,
        0.011376545455675843,
        0.0017891910528731172,
        1.3912598724088442e-05,
        0.0,
        -0.06850134005639041,
        0.20884366641084223,
        1.0368745601796887,
        -0.0038568018640002862,
        0.01156539261480643,
        0.10185865876870348,
        0.003136353628093458,
        2.4533743617386435e-05,
        0.0,
        0.7897002216441282,
        -0.0021577845553359034,
        -0.003856801864001378,
        0.12893160208606214,
        -0.00011645287728370895,
        -0.00019819969292126082,
        -4.166902917090838e-05,
        -3.142969697519141e-07,
        0.0,
        -0.002046973726695136,
        0.7950334197058201,
        0.011565392614806812,
        -0.00011645287728368065,
        0.12922868200657328,
        0.0006388074458616838,
        9.071024988974741e-05,
        7.125514187312573e-07,
        0.0,
        -0.0035862893772491957,
        0.01137654545567561,
        0.10185865876870348,
        -0.00019819969292120092,
        0.0006388074458616616,
        0.014194115330144242,
        0.00014817283187693763,
        1.1809275915186324e-06,
        0.0,
        -0.0006888143639221397,
        0.001789191052873169,
        0.003136353628093467,
        -4.166902917090842e-05,
        9.071024988975268e-05,
        0.00014817283187693874,
        0.00014471496666682961,
        1.217226273910919e-06,
        0.0,
        -5.232953660587225e-06,
        1.3912598724088808e-05,
        2.453374361738649e-05,
        -3.1429696975191593e-07,
        7.125514187312946e-07,
        1.1809275915186394e-06,
        1.2172262739109194e-06,
        2.0981070374160784e-08,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        7.922453703703705e-05,
    ]);
    let speakers = settings().speakers;
    let recorded = [
        (745.9870338523465, 0.030310837444379318, 0.7040452931434773),
        (746.1419185484834, 0.5008994289985621, 0.9041499449651915),
        (742.091724907978, 0.030024397094703677, 1.1014133276405258),
        (741.1159084630851, 0.030013750729738158, 1.3007539922047873),
    ];
    let observations: Vec<Scalar> = recorded
        .iter()
        .enumerate()
        .map(|(i, &(value, sigma, recording_s))| Scalar {
            observation: Observation::Pseudorange {
                speaker_m: speakers[i],
                scheduled_bias_m: 956.6358834163697,
                recording_s,
                hinted_drift_m_s: -0.2696265854150189,
            },
            value,
            sigma,
            source: Source::Speaker(i),
        })
        .collect();
    let position = |x: &State| [x[0], x[1], x[2]];

    let (plain, _, _) = gauss_newton_oracle(&prior, &p, &observations, 8);
    let plain_error = distance([plain[0], plain[1], plain[2]], truth);
    assert!(plain_error > 3.0, "plain Gauss-Newton landed {plain_error} m off");

    let posterior = update::iterated(&prior, &p, &observations, None);
    assert!(posterior.converged, "{posterior:?}");
    let error = distance(position(&posterior.state), truth);
    assert!(error < 1.0, "{error} m off");
    // A minimum of the MAP cost: a hundredth of a prior sigma either way along any state raises it.
    let at = posterior.state;
    let information = p.try_inverse().unwrap();
    let cost_there = |x: &State| {
        let d = x - prior;
        d.dot(&(information * d))
            + observations
                .iter()
                .map(|o| ((o.value - o.observation.predict(x).0) / o.sigma).powi(2))
                .sum::<f64>()
    };
    let here = cost_there(&at);
    for state in 0..STATES {
        for sign in [-1.0, 1.0] {
            let mut nudged = at;
            nudged[state] += sign * 0.01 * p[(state, state)].sqrt();
            assert!(cost_there(&nudged) > here, "state {state}");
        }
    }
    assert!(
        (posterior.nis - here).abs() < 1e-6 * here.max(1.0),
        "{} vs {here}",
        posterior.nis
    );
    // The gate's mirror probe finds the other minimum within its margin: the cycle is withheld
    // as ambiguous rather than presented with a 0.12 m sigma half a metre off.
    match update::gate(&prior, &p, &observations, &update::Thresholds::new(0.999)) {
        update::Gated::Withheld(why) => assert_eq!(why, Withheld::Ambiguous),
        other => panic!("{other:?}"),
    }
    // As the results line writes it (`track.withheld`, docs/RECORDS.md).
    assert_eq!(serde_json::to_value(Withheld::Ambiguous).unwrap(), "ambiguous");
}

/// On consistent cycles the line search changes nothing: from predictions up to ~2 m off, with
/// and without a depth, the update is plain Gauss-Newton's minimum to within a millimetre wherever
/// plain Gauss-Newton converges (50 passes, the last step below a micrometre), and elsewhere (z
/// swinging where a speaker is at the receiver's height) it converges to a cost no higher.
#[test]
fn on_consistent_cycles_the_update_is_plain_gauss_newtons_minimum() {
    let s = settings();
    let mut rng = ChaCha8Rng::seed_from_u64(8018);
    let (mut compared, trials) = (0, 60);
    for trial in 0..trials {
        let at = [
            rng.gen_range(-2.0..2.0),
            rng.gen_range(-2.0..2.0),
            rng.gen_range(0.5..2.3),
        ];
        let (mut tracker, truth) = converged(&s, at, 3, &mut rng);
        if let Some(t) = &mut tracker.track {
            for axis in 0..3 {
                t.state[VELOCITY + axis] += 0.07 * gaussian(&mut rng);
            }
        }
        let m = pseudoranges(&s, &truth, &mut rng, &[]);
        let depth = (trial % 2 == 0).then_some(DepthMeasurement {
            z_m: at[2] + 0.02 * gaussian(&mut rng),
            sigma_m: 0.02,
        });
        let (prior, p, observations) = prediction_and_observations(&tracker, &m, depth);
        let posterior = update::iterated(&prior, &p, &observations, None);
        assert!(posterior.converged, "trial {trial}: {posterior:?}");
        let (x, _, cost) = gauss_newton_oracle(&prior, &p, &observations, 50);
        let (last, _, _) = gauss_newton_oracle(&prior, &p, &observations, 49);
        if (&x - &last).norm() < 1e-6 {
            compared += 1;
            let apart = distance(
                [posterior.state[0], posterior.state[1], posterior.state[2]],
                [x[0], x[1], x[2]],
            );
            assert!(apart < 1e-3, "trial {trial}: {apart} m from plain Gauss-Newton");
            assert!((posterior.state[OFFSET] - x[OFFSET]).abs() < 1e-3, "trial {trial}");
        } else {
            assert!(
                posterior.nis <= cost + 1e-6,
                "trial {trial}: {} vs {cost}",
                posterior.nis
            );
        }
    }
    assert!(
        compared >= trials * 3 / 4,
        "plain Gauss-Newton converged in {compared} of {trials}"
    );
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
