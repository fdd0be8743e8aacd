//! Tracking evaluation: a fish swimming in the simulated tank, one recording every 10 s, its
//! receiver clock a drifting crystal, scored single fix against the tracking filter
//! ([`crate::core::tracking`]). Prints figures; asserts nothing (docs/TRACKING.md).
//!
//! Input: a config, a cycle count, a seed set, whether to render the recordings through the
//! simulator and run the real [`Locator`] (slow) or to draw the pseudoranges from the truth with
//! the configured sigmas (the measurement model: fast, for long runs), and the rig effects and SNR
//! of rendered runs. The fish: 0.1-0.3 m/s, turning at up to 10°/s, climbing at up to
//! ~0.05 m/s, slowed to 0.1 m/s and turned back 1.6 m inside the wall and 0.4 m from floor and surface. The clock: a
//! crystal 20-200 ppm off either way with the filter's own h0 and h-2 (the derivation's values),
//! the schedule moved by the filter's predicted offset as the daemon moves it. The sample-clock
//! hint is the filter's drift.
//! Output: first the derivation (the steady state over the paper's positions), then single-fix
//! and filtered 3D and vertical error medians, the position NEES (mean, share inside the
//! chi-square 95 % point), and on clones of the running filter: a reflection (+10-20 samples on
//! one random speaker) injected into every cycle, with and without a depth; one of four speakers
//! silent for 5 cycles with a depth; a ±1 s clock step.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::config::Config;
use crate::core::arrivals::LocateHints;
use crate::core::geometry::{distance, Tank};
use crate::core::pipeline::Locator;
use crate::core::solution::{
    chi_square_quantile_upper, solve_with_depth, DepthMeasurement, Measurement, Solution, SolverSettings,
};
use crate::core::tracking::{
    self, steady_state, CycleInput, Redundancy, Smoother, Source, Tracker, TrackingSettings, Verdict, Withheld,
    IDENTIFY_MARGIN,
};
use crate::sim::eval::{paper_positions, ErrorStats, RigCase, SeedSet};
use crate::sim::rig::Effect;
use crate::sim::tank::{Scenario, SimError, TankSimulator};

pub const INTERVAL_S: f64 = 10.0;
/// The fish model's integration step (s).
const STEP_S: f64 = 0.5;
const DEPTH_SIGMA_M: f64 = 0.02;
/// Clone episodes start every this many cycles.
const EPISODE_EVERY: usize = 10;
const SILENT_CYCLES: usize = 5;
const STEP_CYCLES: usize = 8;

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// The fish: position, heading, speed, turn rate, climb rate.
struct Fish {
    position: [f64; 3],
    heading: f64,
    speed: f64,
    turn: f64,
    climb: f64,
}

impl Fish {
    fn new(rng: &mut ChaCha8Rng) -> Fish {
        let (r, a) = (rng.gen_range(0.0..2.0), rng.gen_range(0.0..std::f64::consts::TAU));
        Fish {
            position: [r * a.cos(), r * a.sin(), rng.gen_range(0.6..2.1)],
            heading: rng.gen_range(0.0..std::f64::consts::TAU),
            speed: rng.gen_range(0.1..0.3),
            turn: 0.0,
            climb: 0.0,
        }
    }

    /// Swims `seconds`; `radius_m` and `depth_m` are the water's.
    fn swim(&mut self, seconds: f64, radius_m: f64, depth_m: f64, rng: &mut ChaCha8Rng) {
        let max_turn = 10f64.to_radians();
        for _ in 0..(seconds / STEP_S).round() as usize {
            let g = |rng: &mut ChaCha8Rng| -> f64 { StandardNormal.sample(rng) };
            // Ornstein-Uhlenbeck turn rate (time constant 20 s), speed and climb (30 s).
            self.turn += -self.turn * STEP_S / 20.0 + 0.6 * max_turn * (2.0 * STEP_S / 20.0).sqrt() * g(rng);
            self.speed += (0.2 - self.speed) * STEP_S / 30.0 + 0.06 * (2.0 * STEP_S / 30.0).sqrt() * g(rng);
            self.climb += -self.climb * STEP_S / 30.0 + 0.03 * (2.0 * STEP_S / 30.0).sqrt() * g(rng);
            let [x, y, z] = self.position;
            let r = x.hypot(y);
            if r > radius_m - 1.6 {
                // Slow down and turn towards the centre at the largest rate (a 0.57 m turning
                // radius at 0.1 m/s).
                self.speed = 0.1;
                let inward = (-y).atan2(-x);
                let off = (inward - self.heading + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                self.turn = max_turn * off.signum();
            }
            if z < 0.4 {
                self.climb = self.climb.abs();
            }
            if z > depth_m - 0.4 {
                self.climb = -self.climb.abs();
            }
            self.turn = self.turn.clamp(-max_turn, max_turn);
            self.speed = self.speed.clamp(0.1, 0.3);
            self.climb = self.climb.clamp(-0.05, 0.05);
            self.heading += self.turn * STEP_S;
            self.position[0] += self.speed * self.heading.cos() * STEP_S;
            self.position[1] += self.speed * self.heading.sin() * STEP_S;
            self.position[2] += self.climb * STEP_S;
        }
    }
}

/// The receiver-minus-transmitter clock: offset (s) and rate (fractional).
struct Crystal {
    offset_s: f64,
    rate: f64,
}

impl Crystal {
    fn new(rng: &mut ChaCha8Rng) -> Crystal {
        let sign = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
        Crystal {
            offset_s: rng.gen_range(-0.05..0.05),
            rate: sign * rng.gen_range(20e-6..200e-6),
        }
    }

    /// Runs `t` seconds with the two-state model's noise.
    fn run(&mut self, t: f64, s: &TrackingSettings, rng: &mut ChaCha8Rng) {
        let q1 = s.clock.white_frequency_h0 / 2.0;
        let q2 = 2.0 * std::f64::consts::PI.powi(2) * s.clock.random_walk_frequency_h_minus2;
        let (a, b): (f64, f64) = (StandardNormal.sample(rng), StandardNormal.sample(rng));
        // The exact discretisation of offset and rate over t (the rate's increment correlated).
        let rate_step = (q2 * t).sqrt() * a;
        let offset_noise = (q1 * t + q2 * t.powi(3) / 12.0).sqrt() * b + rate_step * t / 2.0;
        self.offset_s += self.rate * t + offset_noise;
        self.rate += rate_step;
    }
}

/// Errors and NEES collected over cycles.
#[derive(Default)]
struct Scores {
    single_3d: Vec<f64>,
    single_z: Vec<f64>,
    filtered_3d: Vec<f64>,
    filtered_z: Vec<f64>,
    smoothed_3d: Vec<f64>,
    smoothed_z: Vec<f64>,
    nees: Vec<f64>,
    cycles: usize,
    single_fixes: usize,
    verdicts: std::collections::BTreeMap<&'static str, usize>,
}

/// The injected-reflection test's counts.
#[derive(Default, Clone)]
struct Injected {
    cycles: usize,
    rejected: usize,
    withheld: usize,
    /// Of the withheld: as ambiguous (a mirrored second minimum).
    ambiguous: usize,
    wrong_speaker: usize,
    absorbed: usize,
    /// Cycles that presented a position (not withheld) more than [`PRESENTED_MOVE_M`] from the
    /// clean update's: the "no position moved by more than 5 cm by one".
    presented_moved: usize,
    largest_move_excluded_m: f64,
    largest_move_m: f64,
    /// The derivation's figures for each injected bias, from the clean cycle's redundancy
    /// (docs/TRACKING.md §7): the victim's minimal detectable bias at 99 % power (m), and
    /// counts of biases above it and of those separable at 99 % from every other late speaker.
    mdb_m: Vec<f64>,
    detectable: usize,
    separable: usize,
    identifiable: usize,
}

/// The bound on how far one reflection may move a presented position (m).
const PRESENTED_MOVE_M: f64 = 0.05;

/// Normal quantile of 99 % power.
const POWER_99: f64 = 2.326_347_874;

impl Injected {
    /// Counts what the redundancy `r` of the clean cycle allows for a bias `bias_m` on its
    /// observation `victim`, under a one-sided w-test at `alpha` over its pseudoranges.
    fn derive(&mut self, r: &Redundancy, victim: usize, bias_m: f64, alpha: f64) {
        let speakers = r.sources.iter().filter(|s| **s != Source::Depth).count();
        let z = chi_square_quantile_upper(2.0 * alpha / speakers as f64, 1).sqrt();
        let per_m = r.redundancy[victim].sqrt() / r.sigma_m[victim];
        self.mdb_m.push((z + POWER_99) / per_m);
        let delta = per_m * bias_m;
        let detectable = delta >= z + POWER_99;
        // Against a late competitor k (ρ > 0): w_j − w_k has mean δ(1 − ρ) and sigma √(2(1 − ρ));
        // w_j² − w_k² ≥ margin needs it above margin / (w_j + w_k) ≈ margin / (δ(1 + ρ)).
        let separable = (0..r.sources.len())
            .filter(|&k| k != victim && r.sources[k] != Source::Depth)
            .map(|k| r.correlation[victim][k])
            .filter(|rho| rho.is_finite() && *rho > 0.0)
            .all(|rho| {
                delta * (1.0 - rho) - POWER_99 * (2.0 * (1.0 - rho)).sqrt() >= IDENTIFY_MARGIN / (delta * (1.0 + rho))
            });
        self.detectable += usize::from(detectable);
        self.separable += usize::from(separable);
        self.identifiable += usize::from(detectable && separable);
    }
}

#[derive(Default)]
struct Episodes {
    silent_cycles: usize,
    silent_positions: usize,
    silent_single_fixes: usize,
    silent_errors: Vec<f64>,
    steps: usize,
    reinit_cycles: Vec<usize>,
    recover_cycles: Vec<usize>,
    not_recovered: usize,
}

enum Episode {
    Silent {
        tracker: Tracker,
        speaker: usize,
        left: usize,
    },
    Step {
        tracker: Tracker,
        step_m: f64,
        cycle: usize,
        reinit: Option<usize>,
    },
}

/// What a rendered run adds: the simulator, its rig and the locator.
struct Rendered {
    sim: TankSimulator,
    locator: Locator,
    samples: Vec<f32>,
}

/// One cycle's measurements and single fix.
struct Cycle {
    measurements: Vec<Measurement>,
    fix: Option<Solution>,
    scheduled_bias_m: f64,
}

pub struct TrackEval {
    pub cycles: usize,
    pub seed_set: SeedSet,
    /// Through the simulator and the locator, with these effects at this SNR.
    pub rendered: Option<(RigCase, f64)>,
}

/// What a run measured.
struct Measured {
    scores: Scores,
    injected: Injected,
    injected_depth: Injected,
    episodes: Episodes,
}

/// Runs the evaluation and returns its report.
pub fn evaluate(config: &Config, run: &TrackEval) -> Result<String, SimError> {
    let mut out = derivation(config, &TrackingSettings::new(&config.setup()));
    let Measured {
        mut scores,
        injected,
        injected_depth,
        mut episodes,
    } = simulate(config, run)?;
    let source = match &run.rendered {
        None => "the measurement model (pseudoranges drawn from the truth with the configured sigmas)".to_string(),
        Some((case, snr)) => format!(
            "rendered recordings through the locator, effects {} at {snr} dB",
            case.name()
        ),
    };
    out += &format!(
        "\n{} cycles of {INTERVAL_S} s from {source}, seed set {}\n",
        scores.cycles,
        run.seed_set.name()
    );
    out += &format_scores(&mut scores, chi_square_quantile_upper(0.05, 3));
    out += &format_injected("reflection injected, no depth", &injected);
    out += &format_injected("reflection injected, depth aided", &injected_depth);
    out += &format_episodes(&mut episodes);
    Ok(out)
}

/// The fish, its clock and the filter over `run.cycles` cycles; then the offline smoother over
/// the same cycles.
fn simulate(config: &Config, run: &TrackEval) -> Result<Measured, SimError> {
    let setup = config.setup();
    let settings = TrackingSettings::new(&setup);
    let c = setup.sound_speed_m_s;
    let solver = SolverSettings::new(&setup);
    let mut rendered = run.rendered.as_ref().map(|(case, _)| {
        // The crystal is the clock: the rig's own clock effect is left out.
        let case = match case {
            RigCase::Effects(e) => RigCase::Effects(e.iter().copied().filter(|&e| e != Effect::Clock).collect()),
            other => other.clone(),
        };
        Rendered {
            sim: TankSimulator::with_rig(&setup, case.rig(run.seed_set.rig_seed(0), config)),
            locator: Locator::new(&setup),
            samples: Vec::with_capacity(config.window_samples()),
        }
    });
    let mut rng = ChaCha8Rng::seed_from_u64(0x7EAC_0018 ^ run.seed_set.noise_base());
    let radius = match setup.tank {
        Tank::Cylinder { radius_m, .. } => radius_m,
        Tank::Box { size_m, .. } => size_m[0].min(size_m[1]) / 2.0,
    };
    let depth = setup.tank.depth_m();
    let mut fish = Fish::new(&mut rng);
    let mut crystal = Crystal::new(&mut rng);
    let mut smoother = Smoother::new(settings.clone()).expect("derived settings are valid");
    let mut truths = Vec::with_capacity(run.cycles);
    let (mut scores, mut injected, mut injected_depth, mut episodes) = (
        Scores::default(),
        Injected::default(),
        Injected::default(),
        Episodes::default(),
    );
    let mut active: Vec<Episode> = Vec::new();
    let m_per_sample = c / setup.fs();
    for k in 0..run.cycles {
        if k > 0 {
            fish.swim(INTERVAL_S, radius, depth, &mut rng);
            crystal.run(INTERVAL_S, &settings, &mut rng);
        }
        let truth = fish.position;
        let jitter_s = settings.clock.capture_jitter_s * gauss(&mut rng);
        let gauge = DepthMeasurement {
            z_m: truth[2] + DEPTH_SIGMA_M * gauss(&mut rng),
            sigma_m: DEPTH_SIGMA_M,
        };
        // The schedule follows the filter's predicted offset, as the daemon's does.
        let tracker = smoother.tracker();
        let correction_s = tracker.predicted_offset_m(INTERVAL_S).map_or(0.0, |m| m / c);
        // The sample-clock hint is the filter's drift, as in the daemon.
        let hint_ppm = tracker.estimate().map_or(0.0, |e| e.drift_ppm);
        let cycle = match &mut rendered {
            None => model_cycle(
                &solver,
                &settings,
                truth,
                (c * (crystal.offset_s + jitter_s), crystal.rate - hint_ppm * 1e-6),
                &mut rng,
            ),
            Some(r) => {
                let snr_db = run.rendered.as_ref().map_or(20.0, |(_, snr)| *snr);
                rendered_cycle(
                    r,
                    config,
                    truth,
                    snr_db,
                    (crystal.offset_s + jitter_s - correction_s, crystal.rate, hint_ppm),
                    run.seed_set.noise_base() + k as u64,
                )?
            }
        };
        let scheduled_bias_m = cycle.scheduled_bias_m - c * correction_s * f64::from(u8::from(rendered.is_some()));
        let input = CycleInput {
            elapsed_s: INTERVAL_S,
            scheduled_bias_m,
            sample_clock_ppm: hint_ppm,
            measurements: &cycle.measurements,
            depth: None,
        };
        // The injected reflection, on clones, with and without the depth.
        if !cycle.measurements.is_empty() && k > 3 {
            let mut clean = tracker.clone();
            let clean_report = clean.cycle(&input, cycle.fix.as_ref()).expect("valid input");
            let mut clean_depth = tracker.clone();
            let depth_input = CycleInput {
                depth: Some(gauge),
                ..input
            };
            let clean_depth_report = clean_depth
                .cycle(&depth_input, cycle.fix.as_ref())
                .expect("valid input");
            let victim = rng.gen_range(0..cycle.measurements.len());
            let mut wrong = cycle.measurements.clone();
            let bias_m = rng.gen_range(10.0..20.0) * m_per_sample;
            wrong[victim].pseudorange_m += bias_m;
            for (with_depth, counts, reference) in [
                (false, &mut injected, &clean_report),
                (true, &mut injected_depth, &clean_depth_report),
            ] {
                let wrong_input = CycleInput {
                    measurements: &wrong,
                    depth: with_depth.then_some(gauge),
                    ..input
                };
                let clean_input = CycleInput {
                    depth: with_depth.then_some(gauge),
                    ..input
                };
                if let Some(r) = tracker.clone().redundancy(&clean_input).expect("valid input") {
                    counts.derive(&r, victim, bias_m, 1.0 - settings.gate_probability);
                }
                let report = tracker
                    .clone()
                    .cycle(&wrong_input, cycle.fix.as_ref())
                    .expect("valid input");
                let moved = match (report.estimate, reference.estimate) {
                    (Some(a), Some(b)) => distance(a.position_m, b.position_m),
                    _ => 0.0,
                };
                counts.cycles += 1;
                counts.largest_move_m = counts.largest_move_m.max(moved);
                counts.presented_moved += usize::from(report.verdict != Verdict::Withheld && moved > PRESENTED_MOVE_M);
                match report.verdict {
                    Verdict::Excluded
                        if report.rejected.as_slice()[0].source == Source::Speaker(wrong[victim].speaker) =>
                    {
                        counts.rejected += 1;
                        counts.largest_move_excluded_m = counts.largest_move_excluded_m.max(moved);
                    }
                    Verdict::Excluded => counts.wrong_speaker += 1,
                    Verdict::Withheld => {
                        counts.withheld += 1;
                        counts.ambiguous += usize::from(report.withheld == Some(Withheld::Ambiguous));
                    }
                    _ => counts.absorbed += 1,
                }
            }
        }
        // Episodes on clones: start new ones, then step each with this cycle's data.
        if k > 3 && k % EPISODE_EVERY == 0 && tracker.estimate().is_some() {
            active.push(Episode::Silent {
                tracker: tracker.clone(),
                speaker: (k / EPISODE_EVERY) % setup.speakers.len(),
                left: SILENT_CYCLES,
            });
            let sign = if (k / EPISODE_EVERY) % 2 == 0 { 1.0 } else { -1.0 };
            active.push(Episode::Step {
                tracker: tracker.clone(),
                step_m: sign * c,
                cycle: 0,
                reinit: None,
            });
            episodes.steps += 1;
        }
        active.retain_mut(|e| step_episode(e, &cycle, &input, gauge, truth, &solver, &mut episodes));

        let report = smoother.cycle(&input, cycle.fix.as_ref()).expect("valid input");
        truths.push(truth);
        scores.cycles += 1;
        let name = match report.withheld {
            Some(Withheld::Unconverged) => "withheld (unconverged)",
            Some(Withheld::Ambiguous) => "withheld (ambiguous)",
            _ => verdict_name(report.verdict),
        };
        *scores.verdicts.entry(name).or_insert(0) += 1;
        if let Some(fix) = &cycle.fix {
            scores.single_fixes += 1;
            scores.single_3d.push(distance(fix.position_m, truth));
            scores.single_z.push((fix.position_m[2] - truth[2]).abs());
        }
        if let (Some(e), true) = (report.estimate, k >= 3) {
            scores.filtered_3d.push(distance(e.position_m, truth));
            scores.filtered_z.push((e.position_m[2] - truth[2]).abs());
            let d = nalgebra::Vector3::from_fn(|i, _| e.position_m[i] - truth[i]);
            let p = nalgebra::Matrix3::from_fn(|i, j| e.position_covariance_m2[i][j]);
            if let Some(inverse) = p.try_inverse() {
                scores.nees.push(d.dot(&(inverse * d)));
            }
        }
    }
    for (k, (cycle, truth)) in smoother.finish().iter().zip(truths).enumerate() {
        if let (Some(e), true) = (cycle.smoothed, k >= 3) {
            scores.smoothed_3d.push(distance(e.position_m, truth));
            scores.smoothed_z.push((e.position_m[2] - truth[2]).abs());
        }
    }
    Ok(Measured {
        scores,
        injected,
        injected_depth,
        episodes,
    })
}

fn verdict_name(v: Verdict) -> &'static str {
    match v {
        Verdict::NoTrack => "no_track",
        Verdict::Initialised => "initialised",
        Verdict::Reinitialised => "reinitialised",
        Verdict::Updated => "updated",
        Verdict::Excluded => "excluded",
        Verdict::Withheld => "withheld",
        Verdict::Coasted => "coasted",
    }
}

/// Steps one episode with this cycle's data; false when it is over.
fn step_episode(
    episode: &mut Episode,
    cycle: &Cycle,
    input: &CycleInput,
    gauge: DepthMeasurement,
    truth: [f64; 3],
    solver: &SolverSettings,
    scores: &mut Episodes,
) -> bool {
    match episode {
        Episode::Silent { tracker, speaker, left } => {
            let heard: Vec<Measurement> = cycle
                .measurements
                .iter()
                .copied()
                .filter(|m| m.speaker != *speaker)
                .collect();
            let fix = solve_with_depth(solver, &heard, Some(gauge)).ok();
            let report = tracker
                .cycle(
                    &CycleInput {
                        measurements: &heard,
                        depth: Some(gauge),
                        ..*input
                    },
                    fix.as_ref(),
                )
                .expect("valid input");
            scores.silent_cycles += 1;
            scores.silent_single_fixes += usize::from(fix.is_some());
            if let Some(e) = report.estimate {
                scores.silent_positions += 1;
                scores.silent_errors.push(distance(e.position_m, truth));
            }
            *left -= 1;
            *left > 0
        }
        Episode::Step {
            tracker,
            step_m,
            cycle: n,
            reinit,
        } => {
            *n += 1;
            let shifted: Vec<Measurement> = cycle
                .measurements
                .iter()
                .map(|m| Measurement {
                    pseudorange_m: m.pseudorange_m + *step_m,
                    ..*m
                })
                .collect();
            let fix = cycle.fix.clone().map(|f| Solution {
                clock_bias_m: f.clock_bias_m + *step_m,
                ..f
            });
            let report = tracker
                .cycle(
                    &CycleInput {
                        measurements: &shifted,
                        ..*input
                    },
                    fix.as_ref(),
                )
                .expect("valid input");
            if report.verdict == Verdict::Reinitialised && reinit.is_none() {
                *reinit = Some(*n);
                scores.reinit_cycles.push(*n);
            }
            let good = report.estimate.is_some_and(|e| distance(e.position_m, truth) < 0.1);
            let tracking = matches!(report.verdict, Verdict::Updated | Verdict::Excluded);
            if reinit.is_some() && good && tracking {
                scores.recover_cycles.push(*n);
                return false;
            }
            if *n >= STEP_CYCLES {
                scores.not_recovered += 1;
                return false;
            }
            true
        }
    }
}

/// Pseudoranges from the truth: range, clock `(c × offset (m), the sample clock's rate error
/// against the hint)`, configured sigma; the single fix of them.
fn model_cycle(
    solver: &SolverSettings,
    settings: &TrackingSettings,
    truth: [f64; 3],
    (clock_m, rate_error): (f64, f64),
    rng: &mut ChaCha8Rng,
) -> Cycle {
    let scheduled_bias_m = 740.0;
    let measurements: Vec<Measurement> = settings
        .speakers
        .iter()
        .enumerate()
        .map(|(speaker, &s)| {
            let sigma_m = 0.03;
            let exact_m = distance(truth, s) + clock_m + scheduled_bias_m;
            // Recorded at the true rate, computed at the hinted one.
            let recording_s = exact_m / settings.sound_speed_m_s + settings.emission_s[speaker];
            Measurement {
                speaker,
                pseudorange_m: exact_m + rate_error * settings.sound_speed_m_s * recording_s + sigma_m * gauss(rng),
                sigma_m,
            }
        })
        .collect();
    let fix = solve_with_depth(solver, &measurements, None).ok();
    Cycle {
        measurements,
        fix,
        scheduled_bias_m,
    }
}

/// A recording rendered at `truth` with the clock `(offset against the schedule, rate, hinted
/// ppm)`, located; its pseudoranges and fix.
fn rendered_cycle(
    r: &mut Rendered,
    config: &Config,
    truth: [f64; 3],
    snr_db: f64,
    (offset_s, rate, hint_ppm): (f64, f64, f64),
    seed: u64,
) -> Result<Cycle, SimError> {
    let setup = config.setup();
    let scenario = Scenario {
        snr_db,
        seed,
        clock_offset_s: offset_s,
        drift_ppm: rate * 1e6,
        ..Scenario::at(truth)
    };
    r.sim.render(&scenario, &mut r.samples)?;
    let hints = LocateHints {
        sample_clock_ppm: hint_ppm,
        ..LocateHints::from_setup(&setup)
    };
    let outcome = r.locator.locate(&r.samples, &hints);
    Ok(Cycle {
        measurements: tracking::measurements(&outcome).collect(),
        fix: outcome.verdict.fix().cloned(),
        scheduled_bias_m: setup.sound_speed_m_s * setup.capture.pre_roll_s,
    })
}

fn median(values: &mut [f64]) -> f64 {
    ErrorStats::of(values).map_or(f64::NAN, |s| s.median)
}

fn format_scores(s: &mut Scores, chi2_3: f64) -> String {
    let inside = s.nees.iter().filter(|&&v| v <= chi2_3).count();
    let nees_mean = s.nees.iter().sum::<f64>() / s.nees.len() as f64;
    let nees = ErrorStats::of(&mut s.nees.clone()).map_or([f64::NAN; 2], |e| [e.median, e.p95]);
    let verdicts: Vec<String> = s.verdicts.iter().map(|(k, v)| format!("{k} {v}")).collect();
    let (s3, sz, f3, fz) = (
        median(&mut s.single_3d),
        median(&mut s.single_z),
        median(&mut s.filtered_3d),
        median(&mut s.filtered_z),
    );
    let (m3, mz) = (median(&mut s.smoothed_3d), median(&mut s.smoothed_z));
    format!(
        "single fixes {}/{}: 3D median {:.4} m, vertical median {:.4} m\n\
         filtered ({} cycles): 3D median {:.4} m, vertical median {:.4} m (x{:.2} / x{:.2} the single fix's)\n\
         smoothed offline (RTS over the run, {} cycles): 3D median {:.4} m, vertical median {:.4} m (x{:.2} / x{:.2} \
         the filtered)\n\
         position NEES (3 dof): mean {:.2} (chi-square: 3), median {:.2} (2.37), p95 {:.2} ({chi2_3:.2}); inside \
         the chi-square 95 % point {:.1} % of {} cycles\n\
         filter verdicts: {}\n",
        s.single_fixes,
        s.cycles,
        s3,
        sz,
        s.filtered_3d.len(),
        f3,
        fz,
        f3 / s3,
        fz / sz,
        s.smoothed_3d.len(),
        m3,
        mz,
        m3 / f3,
        mz / fz,
        nees_mean,
        nees[0],
        nees[1],
        100.0 * inside as f64 / s.nees.len() as f64,
        s.nees.len(),
        verdicts.join(", ")
    )
}

fn format_injected(name: &str, i: &Injected) -> String {
    let pct = |n: usize| 100.0 * n as f64 / i.cycles.max(1) as f64;
    let mut mdb = i.mdb_m.clone();
    mdb.sort_by(f64::total_cmp);
    let quantile = |q: f64| {
        mdb.get(((mdb.len() as f64 * q) as usize).min(mdb.len().max(1) - 1))
            .copied()
    };
    let derived = format!(
        "  derived from each clean cycle's redundancy ({} cycles): MDB at 99 % power median {:.3} m, p90 {:.3} m; \
         bias above its MDB {:.1} %, separable at 99 % from every other late speaker {:.1} %, both {:.1} %\n",
        mdb.len(),
        quantile(0.5).unwrap_or(f64::NAN),
        quantile(0.9).unwrap_or(f64::NAN),
        pct(i.detectable),
        pct(i.separable),
        pct(i.identifiable),
    );
    format!(
        "{name}: {} cycles: rejected (the right speaker) {:.1} %, cycle withheld {:.1} % (ambiguous {:.1} %), a good \
         speaker excluded {:.1} %, absorbed {:.1} %; largest move by one {:.3} m when rejected, {:.3} m over all; \
         a position presented more than {:.0} cm from the clean update's {:.1} %\n",
        i.cycles,
        pct(i.rejected),
        pct(i.withheld),
        pct(i.ambiguous),
        pct(i.wrong_speaker),
        pct(i.absorbed),
        i.largest_move_excluded_m,
        i.largest_move_m,
        100.0 * PRESENTED_MOVE_M,
        pct(i.presented_moved),
    ) + &derived
}

fn format_episodes(e: &mut Episodes) -> String {
    let mean = |v: &[usize]| v.iter().sum::<usize>() as f64 / v.len().max(1) as f64;
    let max = |v: &[usize]| v.iter().copied().max().unwrap_or(0);
    let over = e.silent_errors.iter().filter(|&&x| x > 0.1).count();
    let silent = ErrorStats::of(&mut e.silent_errors).map_or([f64::NAN; 3], |s| [s.median, s.p95, s.max]);
    format!(
        "one of 4 silent for {SILENT_CYCLES} cycles, depth aided: {} cycles, a filtered position in {}, error \
         median/p95/max {:.3}/{:.3}/{:.3} m, over 10 cm in {} (single depth-aided fixes in {})\n\
         ±1 s clock step: {} steps: re-initialised after {:.1} cycles on average (at most {}), tracking within 10 cm \
         after {:.1} (at most {}), not recovered within {STEP_CYCLES}: {}\n",
        e.silent_cycles,
        e.silent_positions,
        silent[0],
        silent[1],
        silent[2],
        over,
        e.silent_single_fixes,
        e.steps,
        mean(&e.reinit_cycles),
        max(&e.reinit_cycles),
        mean(&e.recover_cycles),
        max(&e.recover_cycles),
        e.not_recovered
    )
}

/// The steady state over the paper's positions for the derived settings and their variants.
fn derivation(config: &Config, settings: &TrackingSettings) -> String {
    let setup = config.setup();
    let sigmas: Vec<f64> = setup.speakers.iter().map(|s| s.sigma_m).collect();
    let mut out = String::from(
        "derivation: steady state over the paper's 18 positions, every speaker heard at its configured sigma, one cycle \
         per 10 s (medians over the positions)\n\
         case                                 single z   known-clock z   filtered z (ratio)   filtered 3D (ratio)  \
         clock offset   drift\n",
    );
    let variants: [(&str, f64, f64, f64); 6] = [
        ("derived: h-2 4e-18, jitter 1/fs/sqrt12", 1.0, 1.0, 0.0),
        ("crystal 100x noisier (h-2 4e-16)", 100.0, 1.0, 0.0),
        ("crystal 100x steadier (h-2 4e-20)", 0.01, 1.0, 0.0),
        ("capture jitter 20 us", 1.0, 0.0, 20e-6),
        ("capture jitter 100 us", 1.0, 0.0, 100e-6),
        ("capture jitter 1 ms", 1.0, 0.0, 1e-3),
    ];
    for (name, h_scale, keep_jitter, jitter_s) in variants {
        let mut s = settings.clone();
        s.clock.random_walk_frequency_h_minus2 *= h_scale;
        s.clock.capture_jitter_s = s.clock.capture_jitter_s * keep_jitter + jitter_s;
        let (mut single, mut bound, mut filtered, mut single3, mut filtered3, mut offset, mut drift) =
            (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
        for p in paper_positions() {
            let st = steady_state(&s, p, &sigmas, None, INTERVAL_S);
            let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
            single.push(st.single_fix_sigma_m[2]);
            bound.push(st.clock_known_sigma_m[2]);
            filtered.push(st.filtered_sigma_m[2]);
            single3.push(norm(st.single_fix_sigma_m));
            filtered3.push(norm(st.filtered_sigma_m));
            offset.push(st.clock_offset_sigma_m);
            drift.push(st.drift_sigma_ppm);
        }
        let ratio_z: Vec<f64> = filtered.iter().zip(&single).map(|(f, s)| f / s).collect();
        let ratio_3: Vec<f64> = filtered3.iter().zip(&single3).map(|(f, s)| f / s).collect();
        out += &format!(
            "{name:<37}{:>7.4} m  {:>9.4} m     {:.4} m (x{:.2})     {:.4} m (x{:.2})     {:.4} m     {:.3} ppm\n",
            median(&mut single),
            median(&mut bound),
            median(&mut filtered),
            median(&mut ratio_z.clone()),
            median(&mut filtered3),
            median(&mut ratio_3.clone()),
            median(&mut offset),
            median(&mut drift),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothing_a_simulated_track_beats_filtering_it() {
        let run = TrackEval {
            cycles: 300,
            seed_set: SeedSet::Tuning,
            rendered: None,
        };
        let mut scores = simulate(&Config::default(), &run).unwrap().scores;
        assert_eq!(scores.smoothed_3d.len(), scores.filtered_3d.len());
        let (filtered, smoothed) = (median(&mut scores.filtered_3d), median(&mut scores.smoothed_3d));
        let (filtered_z, smoothed_z) = (median(&mut scores.filtered_z), median(&mut scores.smoothed_z));
        assert!(
            smoothed < filtered,
            "3D median smoothed {smoothed} m, filtered {filtered} m"
        );
        assert!(
            smoothed_z < filtered_z,
            "vertical median smoothed {smoothed_z} m, filtered {filtered_z} m"
        );
    }
}
