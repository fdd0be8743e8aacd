//! The offline smoother: a Rauch–Tung–Striebel backward pass over the filter's forward pass, for
//! analysis after a dive (every cycle's estimate then uses the cycles after it too).
//!
//! Input: the cycles, one at a time ([`Smoother::cycle`], as [`Tracker::cycle`] takes them), and
//! [`Smoother::reset`] where the track is known lost. Output ([`Smoother::finish`]): per cycle the
//! forward pass's [`CycleReport`] and the smoothed [`Estimate`] (none where the filter had no
//! track). The forward pass keeps, per cycle, the prediction from the previous cycle and the
//! transition that made it, and the filtered track; where the track started or restarted there is
//! no prediction and the backward pass starts afresh (the segments are smoothed apart). The
//! dynamics are linear (the filter's only nonlinearity is in its observations), so the backward
//! pass is exact for the filter's model: docs/TRACKING.md has its short derivation.

use super::model::{self, Covariance, State, DRIFT, JITTER, OFFSET};
use super::{estimate, CycleInput, CycleReport, Estimate, Track, Tracker, TrackingError, TrackingSettings, Verdict};
use crate::core::solution::Solution;

/// One cycle of the forward pass, as the backward pass needs it.
#[derive(Debug, Clone, Copy)]
struct Step {
    /// The prediction from the previous cycle's track and the transition that made it; `None`
    /// where the track started or restarted at this cycle.
    predicted: Option<(Track, Covariance)>,
    filtered: Track,
}

/// One cycle after the backward pass.
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothedCycle {
    /// What the forward pass (the filter) did and estimated.
    pub report: CycleReport,
    /// The estimate given every cycle of the segment; `None` where the filter had no track.
    pub smoothed: Option<Estimate>,
}

/// The forward pass, recorded for the backward one.
#[derive(Debug, Clone)]
pub struct Smoother {
    tracker: Tracker,
    steps: Vec<Option<Step>>,
    reports: Vec<CycleReport>,
    /// Per cycle, the speed of sound its clock states are reckoned at (m/s).
    speeds: Vec<f64>,
    /// new / old speed since the last cycle: the clock states' rescaling, part of the next
    /// prediction's transition.
    rescaled: f64,
}

impl Smoother {
    pub fn new(settings: TrackingSettings) -> Result<Smoother, TrackingError> {
        Ok(Smoother {
            tracker: Tracker::new(settings)?,
            steps: Vec::new(),
            reports: Vec::new(),
            speeds: Vec::new(),
            rescaled: 1.0,
        })
    }

    /// Takes the next cycles' pseudoranges at `sound_speed_m_s` ([`Tracker::set_sound_speed_m_s`]);
    /// the rescaling of the clock states is a linear map, so the backward pass takes it as part of
    /// the next cycle's transition and stays exact.
    pub fn set_sound_speed_m_s(&mut self, sound_speed_m_s: f64) -> Result<(), TrackingError> {
        let old = self.tracker.settings.sound_speed_m_s;
        self.tracker.set_sound_speed_m_s(sound_speed_m_s)?;
        self.rescaled *= sound_speed_m_s / old;
        Ok(())
    }

    /// The forward pass's filter as it stands.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// One cycle of the forward pass: [`Tracker::cycle`], its prediction and result kept.
    pub fn cycle(&mut self, input: &CycleInput, fix: Option<&Solution>) -> Result<&CycleReport, TrackingError> {
        let prediction = self.tracker.track.map(|track| {
            let Track {
                mut state,
                mut covariance,
            } = track;
            model::predict(&self.tracker.settings, input.elapsed_s, &mut state, &mut covariance);
            let mut rescale = Covariance::identity();
            for clock in [OFFSET, DRIFT, JITTER] {
                rescale[(clock, clock)] = self.rescaled;
            }
            (
                Track { state, covariance },
                model::transition(input.elapsed_s) * rescale,
            )
        });
        self.rescaled = 1.0;
        let report = self.tracker.cycle(input, fix)?;
        let restarted = matches!(report.verdict, Verdict::Initialised | Verdict::Reinitialised);
        self.steps.push(self.tracker.track.map(|filtered| Step {
            predicted: prediction.filter(|_| !restarted),
            filtered,
        }));
        self.reports.push(report);
        self.speeds.push(self.tracker.settings.sound_speed_m_s);
        Ok(self.reports.last().expect("just pushed"))
    }

    /// The track is lost (as [`Tracker::reset`]): the cycles before and after are smoothed apart.
    pub fn reset(&mut self) {
        self.tracker.reset();
    }

    /// The backward pass: every cycle's report with its smoothed estimate.
    pub fn finish(self) -> Vec<SmoothedCycle> {
        backward(&self.steps)
            .into_iter()
            .zip(self.reports)
            .zip(self.speeds)
            .map(|((track, report), c)| SmoothedCycle {
                report,
                smoothed: track.map(|t| estimate(&t.state, &t.covariance, c)),
            })
            .collect()
    }
}

/// The RTS recursion from the last cycle back: a cycle's smoothed track from its filtered one and
/// the next cycle's smoothed track, where the next cycle was predicted from it.
fn backward(steps: &[Option<Step>]) -> Vec<Option<Track>> {
    let mut smoothed = vec![None; steps.len()];
    let mut later: Option<(Track, Option<(Track, Covariance)>)> = None;
    for (k, step) in steps.iter().enumerate().rev() {
        let Some(step) = step else {
            later = None;
            continue;
        };
        let track = match later {
            Some((next, Some((predicted, f)))) => rts_step(&step.filtered, &predicted, &f, &next),
            _ => None,
        }
        .unwrap_or(step.filtered);
        smoothed[k] = Some(track);
        later = Some((track, step.predicted));
    }
    smoothed
}

/// x_s = x_f + G (x_s' − x_p'), P_s = P_f + G (P_s' − P_p') Gᵀ with the gain G = P_f Fᵀ P_p'⁻¹;
/// `None` when the prediction's covariance is not positive definite. The gain is solved through
/// the Cholesky factor of P_p' scaled to a unit diagonal: its entries span metres squared to
/// (mm/s)², which unscaled would cost digits.
fn rts_step(filtered: &Track, predicted: &Track, f: &Covariance, next: &Track) -> Option<Track> {
    let p = &predicted.covariance;
    let scale = State::from_fn(|i, _| 1.0 / p[(i, i)].sqrt());
    if !scale.iter().all(|s| s.is_finite() && *s > 0.0) {
        return None;
    }
    let d = Covariance::from_diagonal(&scale);
    let cholesky = (d * p * d).cholesky()?;
    let gain_t = d * cholesky.solve(&(d * f * filtered.covariance));
    let gain = gain_t.transpose();
    let state = filtered.state + gain * (next.state - predicted.state);
    let covariance = filtered.covariance + gain * (next.covariance - p) * gain_t;
    let covariance = (covariance + covariance.transpose()) * 0.5;
    let finite = state.iter().chain(covariance.iter()).all(|v| v.is_finite());
    finite.then_some(Track { state, covariance })
}

#[cfg(test)]
mod tests {
    use nalgebra::{DMatrix, DVector};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    use super::super::model::{Observation, DRIFT, OFFSET, POSITION, STATES};
    use super::*;
    use crate::core::solution::{solve, DepthMeasurement, Measurement, SolverSettings};

    const INTERVAL_S: f64 = 10.0;

    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        StandardNormal.sample(rng)
    }

    /// The derived settings with a noisier clock and capture start, so that the batch solution's
    /// information matrix (Q⁻¹ holds the clock's) is well enough conditioned to agree to 1e-9.
    fn settings() -> TrackingSettings {
        let mut s = TrackingSettings::new(&crate::config::Config::default().setup());
        s.clock.random_walk_frequency_h_minus2 = 4e-14;
        s.clock.white_frequency_h0 = 4e-13;
        s.clock.capture_jitter_s = 50e-6;
        s
    }

    /// A linear observation: row, value, sigma.
    type Row = (State, f64, f64);

    /// The batch least-squares (information-form) solution over one segment: the prior on the
    /// first state, every transition weighted by Q⁻¹, every observation by 1/σ²; the means and the
    /// diagonal blocks of the inverse information.
    fn batch(s: &TrackingSettings, prior: &Track, transitions: &[f64], rows: &[Vec<Row>]) -> Vec<(State, Covariance)> {
        let n = rows.len();
        let mut info = DMatrix::<f64>::zeros(STATES * n, STATES * n);
        let mut vector = DVector::<f64>::zeros(STATES * n);
        let add = |info: &mut DMatrix<f64>, i: usize, j: usize, m: &Covariance| {
            let mut view = info.view_mut((STATES * i, STATES * j), (STATES, STATES));
            view += m;
        };
        let p0 = prior.covariance.try_inverse().expect("prior invertible");
        add(&mut info, 0, 0, &p0);
        let mut head = vector.rows_mut(0, STATES);
        head += p0 * prior.state;
        for (k, &t) in transitions.iter().enumerate() {
            let f = model::transition(t);
            let w = model::process_noise(s, t).try_inverse().expect("Q invertible");
            add(&mut info, k, k, &(f.transpose() * w * f));
            add(&mut info, k, k + 1, &(-(f.transpose() * w)));
            add(&mut info, k + 1, k, &(-(w * f)));
            add(&mut info, k + 1, k + 1, &w);
        }
        for (k, cycle) in rows.iter().enumerate() {
            for (h, y, sigma) in cycle {
                add(&mut info, k, k, &(h * h.transpose() / (sigma * sigma)));
                let mut block = vector.rows_mut(STATES * k, STATES);
                block += h * (y / (sigma * sigma));
            }
        }
        let inverse = info
            .clone()
            .cholesky()
            .expect("information positive definite")
            .inverse();
        let x = &inverse * &vector;
        (0..n)
            .map(|k| {
                (
                    State::from_fn(|i, _| x[STATES * k + i]),
                    Covariance::from_fn(|i, j| inverse[(STATES * k + i, STATES * k + j)]),
                )
            })
            .collect()
    }

    /// Asserts `got` matches `want` to `tolerance` relative to each state's smoothed sigma and
    /// each covariance entry's sigmas.
    fn assert_close(got: &Track, want: &(State, Covariance), tolerance: f64, k: usize) {
        let (x, p) = want;
        for i in 0..STATES {
            let sigma_i = p[(i, i)].sqrt();
            let dx = (got.state[i] - x[i]).abs();
            assert!(
                dx <= tolerance * sigma_i,
                "cycle {k} state {i}: {} vs {} (sigma {sigma_i})",
                got.state[i],
                x[i]
            );
            for j in 0..STATES {
                let dp = (got.covariance[(i, j)] - p[(i, j)]).abs();
                let scale = sigma_i * p[(j, j)].sqrt();
                assert!(
                    dp <= tolerance * scale,
                    "cycle {k} P[{i},{j}]: {} vs {}",
                    got.covariance[(i, j)],
                    p[(i, j)]
                );
            }
        }
    }

    /// The truth one step on, drawn from the model's process noise.
    fn step_truth(s: &TrackingSettings, truth: &State, rng: &mut ChaCha8Rng) -> State {
        let l = model::process_noise(s, INTERVAL_S)
            .cholesky()
            .expect("Q positive definite")
            .l();
        model::transition(INTERVAL_S) * truth + l * State::from_fn(|_, _| gaussian(rng))
    }

    #[test]
    fn rts_equals_the_batch_solution_on_a_linear_gaussian_sequence() {
        let s = settings();
        let mut rng = ChaCha8Rng::seed_from_u64(0x5300_0018);
        // A full-rank prior, correlated.
        let mut l = Covariance::zeros();
        let scales = [0.5, 0.5, 0.3, 0.2, 0.2, 0.05, 0.5, 0.05, 0.01];
        for i in 0..STATES {
            for j in 0..=i {
                l[(i, j)] = scales[i] * if i == j { 1.0 } else { 0.3 * gaussian(&mut rng) };
            }
        }
        let prior = Track {
            state: State::from_fn(|i, _| [0.5, -1.0, 1.2, 0.1, 0.0, 0.0, 3.0, 0.1, 0.0][i]),
            covariance: l * l.transpose(),
        };
        let mut truth = prior.state + l * State::from_fn(|_, _| gaussian(&mut rng));
        // Pseudorange rows linearised at fixed points (so the model is linear), depth rows, and a
        // cycle with nothing observed.
        let cycles = 14;
        let mut rows: Vec<Vec<Row>> = Vec::new();
        let mut steps: Vec<Option<Step>> = Vec::new();
        let mut track = prior;
        for k in 0..cycles {
            if k > 0 {
                truth = step_truth(&s, &truth, &mut rng);
                model::predict(&s, INTERVAL_S, &mut track.state, &mut track.covariance);
            }
            let predicted = track;
            let mut cycle = Vec::new();
            if k != 5 {
                let at = State::from_fn(|i, _| if i < 3 { [0.3, 0.2, 1.4][i] } else { 0.0 });
                for (i, &speaker_m) in s.speakers.iter().enumerate().filter(|(i, _)| k % 4 != *i) {
                    let (_, h) = Observation::Pseudorange {
                        speaker_m,
                        scheduled_bias_m: 0.0,
                        recording_s: 0.5 + 0.2 * i as f64,
                        hinted_drift_m_s: 0.0,
                    }
                    .predict(&at);
                    let sigma = 0.03 * (1.0 + i as f64 * 0.2);
                    cycle.push((h, h.dot(&truth) + sigma * gaussian(&mut rng), sigma));
                }
                if k % 3 == 0 {
                    let (_, h) = Observation::Depth.predict(&at);
                    cycle.push((h, truth[2] + 0.02 * gaussian(&mut rng), 0.02));
                }
            }
            for (h, y, sigma) in &cycle {
                let innovation = y - h.dot(&track.state);
                track.state += model::downdate(&mut track.covariance, h, *sigma) * innovation;
            }
            steps.push(Some(Step {
                predicted: (k > 0).then_some((predicted, model::transition(INTERVAL_S))),
                filtered: track,
            }));
            rows.push(cycle);
        }
        let smoothed = backward(&steps);
        let want = batch(&s, &prior, &vec![INTERVAL_S; cycles - 1], &rows);
        for (k, (got, want)) in smoothed.iter().zip(&want).enumerate() {
            assert_close(got.as_ref().unwrap(), want, 1e-9, k);
        }
        // The last cycle's smoothed track is its filtered one; the earlier ones are narrower.
        assert_eq!(
            smoothed[cycles - 1].unwrap().state,
            steps[cycles - 1].unwrap().filtered.state
        );
        let first = (smoothed[0].unwrap().covariance, steps[0].unwrap().filtered.covariance);
        assert!(first.0[(POSITION, POSITION)] < first.1[(POSITION, POSITION)]);
    }

    #[test]
    fn the_smoother_records_the_trackers_forward_pass() {
        // A track started from a single fix, then depth alone (a linear observation) and a
        // coasted cycle: the smoother's result is the batch solution from the start's track.
        let s = settings();
        let mut rng = ChaCha8Rng::seed_from_u64(0x5300_0019);
        let mut truth = State::zeros();
        truth.fixed_rows_mut::<3>(POSITION).copy_from_slice(&[0.4, -0.8, 1.3]);
        truth[OFFSET] = 2.0;
        truth[DRIFT] = 1480.0 * 60e-6;
        let measurements: Vec<Measurement> = s
            .speakers
            .iter()
            .enumerate()
            .map(|(speaker, &at)| Measurement {
                speaker,
                pseudorange_m: crate::core::geometry::distance([truth[0], truth[1], truth[2]], at)
                    + truth[OFFSET]
                    + 0.03 * gaussian(&mut rng),
                sigma_m: 0.03,
            })
            .collect();
        let solver = SolverSettings::new(&crate::config::Config::default().setup());
        let fix = solve(&solver, &measurements).unwrap();
        let mut smoother = Smoother::new(s.clone()).unwrap();
        let start = CycleInput {
            elapsed_s: 0.0,
            scheduled_bias_m: 0.0,
            sample_clock_ppm: 0.0,
            measurements: &measurements,
            depth: None,
        };
        assert_eq!(
            smoother.cycle(&start, Some(&fix)).unwrap().verdict,
            Verdict::Initialised
        );
        let mut rows: Vec<Vec<Row>> = vec![vec![]];
        let cycles = 10;
        for k in 1..cycles {
            truth = step_truth(&s, &truth, &mut rng);
            let depth = (k != 4).then(|| DepthMeasurement {
                z_m: truth[2] + 0.02 * gaussian(&mut rng),
                sigma_m: 0.02,
            });
            let input = CycleInput {
                elapsed_s: INTERVAL_S,
                measurements: &[],
                depth,
                ..start
            };
            let verdict = smoother.cycle(&input, None).unwrap().verdict;
            assert_eq!(
                verdict,
                if depth.is_some() {
                    Verdict::Updated
                } else {
                    Verdict::Coasted
                }
            );
            rows.push(depth.map_or(vec![], |d| {
                vec![(Observation::Depth.predict(&truth).1, d.z_m, d.sigma_m)]
            }));
        }
        // The first cycle's filtered track (started from the fix and updated by its own
        // pseudoranges, so every state has a variance) is the batch solution's prior.
        let prior = smoother.steps[0].unwrap().filtered;
        let want = batch(&s, &prior, &vec![INTERVAL_S; cycles - 1], &rows);
        // Looser than the linear case's 1e-9: the Tracker starts from a vague velocity, and the
        // batch's information matrix, so conditioned, agrees to ~1e-7 of a sigma (measured).
        const TOLERANCE: f64 = 1e-6;
        let result = smoother.finish();
        assert_eq!(result.len(), cycles);
        for (k, (cycle, want)) in result.iter().zip(&want).enumerate() {
            let e = cycle.smoothed.unwrap();
            for i in 0..3 {
                let sigma = want.1[(i, i)].sqrt();
                assert!(
                    (e.position_m[i] - want.0[i]).abs() <= TOLERANCE * sigma,
                    "cycle {k} axis {i}: {} against {} (sigma {sigma})",
                    e.position_m[i],
                    want.0[i]
                );
                assert!((e.position_covariance_m2[i][i] - want.1[(i, i)]).abs() <= TOLERANCE * want.1[(i, i)]);
            }
            assert!((e.clock_offset_m - want.0[OFFSET]).abs() <= TOLERANCE * want.1[(OFFSET, OFFSET)].sqrt());
        }
    }

    #[test]
    fn a_restart_or_a_reset_separates_the_segments() {
        let filtered = |x: f64| Track {
            state: State::from_element(x),
            covariance: Covariance::identity(),
        };
        let predicted = Some((filtered(0.0), model::transition(INTERVAL_S)));
        let steps = [
            Some(Step {
                predicted: None,
                filtered: filtered(1.0),
            }),
            Some(Step {
                predicted: None,
                filtered: filtered(2.0),
            }),
            None,
            Some(Step {
                predicted: None,
                filtered: filtered(3.0),
            }),
            Some(Step {
                predicted,
                filtered: filtered(4.0),
            }),
        ];
        let smoothed = backward(&steps);
        // Cycles 0, 1 end their segments (the next one restarted or had no track): unchanged.
        assert_eq!(smoothed[0].unwrap().state, filtered(1.0).state);
        assert_eq!(smoothed[1].unwrap().state, filtered(2.0).state);
        assert!(smoothed[2].is_none());
        // Cycle 3 is smoothed by cycle 4, which it predicted.
        assert_ne!(smoothed[3].unwrap().state, filtered(3.0).state);
        assert_eq!(smoothed[4].unwrap().state, filtered(4.0).state);
    }
}
