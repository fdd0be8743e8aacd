//! Accuracy evaluation: simulate the paper's ground-truth positions in the authors' tank and
//! measure what the pipeline makes of them. Prints figures; asserts nothing (see docs/ACCURACY.md).
//!
//! Input: a config, SNRs, seeds. Output: per SNR, the fix rate and mean/median/p95 of the 3D,
//! horizontal and vertical errors, and the false fixes on recordings that must not give one
//! (noise only; one speaker silent when only four are configured).
//!
//! With a [`RigCase`] the simulated rig adds what hardware adds ([`crate::sim::rig`]); each
//! seed then draws its own rig. A [`SeedSet`] keeps what constants are tuned on apart from what
//! is reported: `Paper` is the paper's positions exactly with noise seeds 0.. (the figures in
//! docs/ACCURACY.md's first tables), `Tuning` and `Report` jitter every position (±15 cm on each
//! axis) and use disjoint noise seeds, rig seeds and jitters.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::Config;
use crate::core::arrivals::{LocateHints, Timing};
use crate::core::pipeline::{Locator, Outcome};
use crate::core::refine::{RefitCounts, Refusal};
use crate::core::solution::Solution;
use crate::sim::rig::{Effect, Preset, RigEffects};
use crate::sim::tank::{Scenario, TankSimulator};

/// The paper's ground-truth positions (Hinduja et al., Table I), then the depth variants at
/// z = 1.23 and 2.36 of positions 1, 2, 7 and 10.
pub fn paper_positions() -> Vec<[f64; 3]> {
    let base: [[f64; 2]; 10] = [
        [-1.90, 0.0],
        [-1.20, 0.0],
        [0.0, 0.0],
        [1.80, 0.0],
        [-1.10, -2.05],
        [-0.30, -1.58],
        [0.77, -0.77],
        [2.45, 0.42],
        [1.05, 1.05],
        [0.0, 1.45],
    ];
    let mut positions: Vec<[f64; 3]> = base.iter().map(|p| [p[0], p[1], 1.87]).collect();
    for z in [1.23, 2.36] {
        for i in [0usize, 1, 6, 9] {
            positions.push([base[i][0], base[i][1], z]);
        }
    }
    positions
}

#[derive(Debug, Clone, PartialEq)]
pub struct ErrorStats {
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

impl ErrorStats {
    /// Sorts `values`; `None` when there are none.
    pub fn of(values: &mut [f64]) -> Option<ErrorStats> {
        if values.is_empty() {
            return None;
        }
        values.sort_by(f64::total_cmp);
        let pick = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
        Some(ErrorStats {
            mean: values.iter().sum::<f64>() / values.len() as f64,
            median: pick(0.5),
            p95: pick(0.95),
            max: values[values.len() - 1],
        })
    }
}

/// How the recordings of one row of a probe (`eval --clipping fixes`, `eval --shadowed`) ended:
/// the fixes, the coverage of their reported 95 % errors, those wrong and presented as good, and
/// the refusals by reason code.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FixTally {
    pub recordings: usize,
    pub fixes: usize,
    pub inside_horizontal_95: usize,
    pub inside_vertical_95: usize,
    pub wrong_and_good: usize,
    pub refusals: std::collections::BTreeMap<String, usize>,
}

/// One fix [`FixTally::count`] scored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredFix<'a> {
    pub solution: &'a Solution,
    pub errors: FixErrors,
    pub wrong_and_good: bool,
}

impl FixTally {
    /// Counts `outcome` of a recording made at `truth`; the fix, scored, if it is one.
    pub fn count<'a>(&mut self, outcome: &'a Outcome, truth: [f64; 3]) -> Option<ScoredFix<'a>> {
        self.recordings += 1;
        let Some(solution) = outcome.verdict.fix() else {
            let code = outcome.verdict.reason_code().unwrap_or("none");
            *self.refusals.entry(code.to_string()).or_default() += 1;
            return None;
        };
        self.fixes += 1;
        let errors = FixErrors::between(solution.position_m, truth);
        let (h95, v95) = (solution.error.horizontal_95_m, solution.error.vertical_95_m);
        self.inside_horizontal_95 += usize::from(errors.horizontal <= h95);
        self.inside_vertical_95 += usize::from(errors.vertical <= v95);
        let wrong_and_good = is_wrong_and_good(&errors, h95, v95);
        self.wrong_and_good += usize::from(wrong_and_good);
        Some(ScoredFix {
            solution,
            errors,
            wrong_and_good,
        })
    }
}

/// A fix is wrong and presented as good when its 3D error exceeds this (m) ...
pub const WRONG_ERROR_M: f64 = 0.10;
/// ... and this many times its reported 95 % error, `hypot(horizontal_95, vertical_95)`.
pub const WRONG_ERROR_RATIO: f64 = 3.0;

/// True errors of one fix (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixErrors {
    pub error_3d: f64,
    pub horizontal: f64,
    pub vertical: f64,
}

impl FixErrors {
    pub fn between(fix: [f64; 3], truth: [f64; 3]) -> FixErrors {
        let d = [fix[0] - truth[0], fix[1] - truth[1], fix[2] - truth[2]];
        let horizontal = d[0].hypot(d[1]);
        FixErrors {
            error_3d: horizontal.hypot(d[2]),
            horizontal,
            vertical: d[2].abs(),
        }
    }
}

/// The fix is more than [`WRONG_ERROR_M`] off and beyond [`WRONG_ERROR_RATIO`] times its
/// reported 95 % error (horizontal radius, vertical half-height).
pub fn is_wrong_and_good(errors: &FixErrors, horizontal_95_m: f64, vertical_95_m: f64) -> bool {
    errors.error_3d > WRONG_ERROR_M && errors.error_3d > WRONG_ERROR_RATIO * horizontal_95_m.hypot(vertical_95_m)
}

/// A simulated fix wrong and presented as good, with what it takes to simulate it again.
#[derive(Debug, Clone, PartialEq)]
pub struct WrongFix {
    pub truth_m: [f64; 3],
    pub fix_m: [f64; 3],
    pub errors: FixErrors,
    pub horizontal_95_m: f64,
    pub vertical_95_m: f64,
    /// The recording's noise seed and its seed's rig seed (`simulate --seed --rig-seed`).
    pub noise_seed: u64,
    pub rig_seed: u64,
    pub clock_offset_s: f64,
}

/// Arrival errors (samples, measured minus true direct-path onset) of one kind of timing.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ArrivalErrors {
    pub count: usize,
    pub sum: f64,
    pub sum_of_squares: f64,
}

impl ArrivalErrors {
    fn add(&mut self, error: f64) {
        self.count += 1;
        self.sum += error;
        self.sum_of_squares += error * error;
    }

    pub fn mean(&self) -> f64 {
        self.sum / self.count as f64
    }

    pub fn rms(&self) -> f64 {
        (self.sum_of_squares / self.count as f64).sqrt()
    }
}

/// The kinds of timing [`SnrResult::arrival_errors`] is indexed by, in order.
pub const TIMINGS: [Timing; 3] = [Timing::FirstEstimate, Timing::Refined, Timing::RefitFailed];

#[derive(Debug, Clone, PartialEq)]
pub struct SnrResult {
    pub snr_db: f64,
    pub recordings: usize,
    pub fixes: usize,
    pub error_3d: Option<ErrorStats>,
    pub error_xy: Option<ErrorStats>,
    pub error_z: Option<ErrorStats>,
    /// Fixes whose true horizontal (vertical) error lies inside their reported 95 % radius
    /// (half-height).
    pub inside_horizontal_95: usize,
    pub inside_vertical_95: usize,
    /// Fixes wrong and presented as good ([`is_wrong_and_good`]).
    pub wrong_and_good: Vec<WrongFix>,
    /// Every heard arrival's error, by how it was timed ([`TIMINGS`] order), fix or not: where
    /// `pseudorange::REFIT_FAILED_SIGMA_M` comes from.
    pub arrival_errors: [ArrivalErrors; 3],
    /// Heard arrivals whose last refit was refused, by reason ([`Refusal::ALL`] order), with
    /// their errors.
    pub refit_refusals: [ArrivalErrors; 4],
    /// Every refit of the transmissions' recordings, and how it fared.
    pub refits: RefitCounts,
    pub noise_only: usize,
    pub noise_only_fixes: usize,
    pub one_missing: usize,
    pub one_missing_fixes: usize,
}

pub use crate::sim::rig::TankError;

/// Which seeds and positions an evaluation draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeedSet {
    /// The paper's positions, noise seeds from 0, rig seeds from 0.
    Paper,
    /// Jittered positions, noise seeds from 1 000 000, rig seeds from 1000: tune on these.
    Tuning,
    /// Jittered positions, noise seeds from 2 000 000, rig seeds from 2000: report these.
    Report,
}

/// Largest jitter (m, each axis) of a position in the tuning and report sets.
const POSITION_JITTER_M: f64 = 0.15;

impl SeedSet {
    pub fn parse(name: &str) -> Option<SeedSet> {
        match name {
            "paper" => Some(SeedSet::Paper),
            "tuning" => Some(SeedSet::Tuning),
            "report" => Some(SeedSet::Report),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            SeedSet::Paper => "paper",
            SeedSet::Tuning => "tuning",
            SeedSet::Report => "report",
        }
    }

    fn index(self) -> u64 {
        match self {
            SeedSet::Paper => 0,
            SeedSet::Tuning => 1,
            SeedSet::Report => 2,
        }
    }

    /// Added to `seed * 1000 + position` to make a recording's noise seed.
    pub fn noise_base(self) -> u64 {
        self.index() * 1_000_000
    }

    /// The rig of seed `seed` is drawn from this.
    pub fn rig_seed(self, seed: u64) -> u64 {
        self.index() * 1000 + seed
    }

    /// The positions evaluated with seed `seed`.
    pub fn positions(self, seed: u64) -> Vec<[f64; 3]> {
        let base = paper_positions();
        if self == SeedSet::Paper {
            return base;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0x4A17_7E55 ^ (self.noise_base() + seed));
        base.iter()
            .map(|p| p.map(|c| c + rng.gen_range(-POSITION_JITTER_M..POSITION_JITTER_M)))
            .collect()
    }
}

/// What the simulated rig adds in one evaluated case.
#[derive(Debug, Clone, PartialEq)]
pub enum RigCase {
    /// Nothing: the model the locator fits.
    Ideal,
    /// These effects together, drawn afresh for every seed.
    Effects(Vec<Effect>),
    Preset(Preset),
}

impl RigCase {
    /// Cases from a comma-separated list: effect names combine into one case (`mic,clock`);
    /// `all` is every effect together; `each` is every effect alone, then `all`; `review` is
    /// the review's four presets; preset names stand alone; `none` is the ideal rig.
    pub fn parse_list(list: &str) -> Result<Vec<RigCase>, String> {
        let mut cases = Vec::new();
        let mut combined = Vec::new();
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            match name {
                "none" => cases.push(RigCase::Ideal),
                "all" => cases.push(RigCase::Effects(Effect::ALL.to_vec())),
                "each" => {
                    cases.extend(Effect::ALL.iter().map(|&e| RigCase::Effects(vec![e])));
                    cases.push(RigCase::Effects(Effect::ALL.to_vec()));
                }
                "review" => cases.extend(Preset::ALL.map(RigCase::Preset)),
                _ => {
                    if let Some(e) = Effect::parse(name) {
                        if !combined.contains(&e) {
                            combined.push(e);
                        }
                    } else if let Some(p) = Preset::parse(name) {
                        cases.push(RigCase::Preset(p));
                    } else {
                        let effects: Vec<&str> = Effect::ALL.iter().map(|e| e.name()).collect();
                        let presets: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
                        return Err(format!(
                            "unknown effect `{name}`: expected none, all, each, review, {}, or {}",
                            effects.join(", "),
                            presets.join(", ")
                        ));
                    }
                }
            }
        }
        if !combined.is_empty() {
            cases.push(RigCase::Effects(combined));
        }
        if cases.is_empty() {
            return Err("no effect named".into());
        }
        Ok(cases)
    }

    pub fn name(&self) -> String {
        match self {
            RigCase::Ideal => "none".into(),
            RigCase::Effects(e) if e.len() == Effect::ALL.len() => "all".into(),
            RigCase::Effects(e) => e.iter().map(|e| e.name()).collect::<Vec<_>>().join(","),
            RigCase::Preset(p) => p.name().into(),
        }
    }

    /// The rig of seed `rig_seed` for `config`.
    pub fn rig(&self, rig_seed: u64, config: &Config) -> RigEffects {
        match self {
            RigCase::Ideal => RigEffects::default(),
            RigCase::Effects(e) => RigEffects::draw(e, rig_seed, config.speakers.len(), &config.tank),
            RigCase::Preset(p) => p.rig(),
        }
    }
}

/// Runs the evaluation at each SNR over `seeds` seeds, multipath on, with a random clock
/// offset of up to ±50 ms per recording and a receiver sample clock `sample_clock_ppm` fast
/// (not hinted: the locator assumes the configured prior), in a simulated tank that differs
/// from the configured one by `tank_error`: the ideal rig on the paper's positions.
pub fn evaluate(
    config: &Config,
    snrs_db: &[f64],
    seeds: u64,
    tank_error: TankError,
    sample_clock_ppm: f64,
) -> Result<Vec<SnrResult>, crate::sim::tank::SimError> {
    evaluate_case(
        config,
        snrs_db,
        seeds,
        tank_error,
        sample_clock_ppm,
        &RigCase::Ideal,
        SeedSet::Paper,
    )
}

/// The rigs [`evaluate_case`] simulates, one per seed.
pub fn case_rigs(config: &Config, seeds: u64, case: &RigCase, seed_set: SeedSet) -> Vec<RigEffects> {
    (0..seeds).map(|s| case.rig(seed_set.rig_seed(s), config)).collect()
}

/// As [`evaluate`], with seed `s` on `seed_set`'s positions and noise seeds, in the rig `case`
/// draws for it. The locator is told nothing of the rig.
pub fn evaluate_case(
    config: &Config,
    snrs_db: &[f64],
    seeds: u64,
    tank_error: TankError,
    sample_clock_ppm: f64,
    case: &RigCase,
    seed_set: SeedSet,
) -> Result<Vec<SnrResult>, crate::sim::tank::SimError> {
    let mut real = config.clone();
    real.tank = tank_error.apply(&config.tank);
    let sims: Vec<TankSimulator> = case_rigs(config, seeds, case, seed_set)
        .into_iter()
        .map(|rig| TankSimulator::with_rig(&real.setup(), rig))
        .collect();
    let mut locator = Locator::new(&config.setup());
    let hints = LocateHints::from_setup(&config.setup());
    let mut samples = Vec::with_capacity(config.window_samples());
    let n_speakers = config.speakers.len();
    let mut results = Vec::new();
    for &snr_db in snrs_db {
        let (mut e3, mut exy, mut ez) = (Vec::new(), Vec::new(), Vec::new());
        let mut r = SnrResult {
            snr_db,
            recordings: 0,
            fixes: 0,
            error_3d: None,
            error_xy: None,
            error_z: None,
            inside_horizontal_95: 0,
            inside_vertical_95: 0,
            wrong_and_good: Vec::new(),
            arrival_errors: [ArrivalErrors::default(); 3],
            refit_refusals: [ArrivalErrors::default(); 4],
            refits: RefitCounts::default(),
            noise_only: 0,
            noise_only_fixes: 0,
            one_missing: 0,
            one_missing_fixes: 0,
        };
        for (seed, sim) in (0..seeds).zip(&sims) {
            for (i, &p) in seed_set.positions(seed).iter().enumerate() {
                let tag = seed_set.noise_base() + seed * 1000 + i as u64;
                let mut scenario = Scenario::at(p);
                scenario.snr_db = snr_db;
                scenario.seed = tag;
                scenario.clock_offset_s = ((tag * 7919) % 101) as f64 / 1000.0 - 0.05;
                scenario.drift_ppm = sample_clock_ppm;
                let truth = sim.render(&scenario, &mut samples)?;
                r.recordings += 1;
                let before = *locator.refit_counts();
                let out = locator.locate(&samples, &hints);
                let refits = locator.refit_counts().since(&before);
                r.refits.add(&refits);
                for (speaker, true_sample) in out.speakers.iter().zip(&truth.direct_arrival_samples) {
                    if let (Some(sample), Some(timing)) = (speaker.arrival_sample, speaker.timing) {
                        let kind = TIMINGS.iter().position(|&t| t == timing).unwrap_or(0);
                        r.arrival_errors[kind].add(sample - true_sample);
                        if let Some(why) = speaker.refit_refusal {
                            let kind = Refusal::ALL.iter().position(|&w| w == why).unwrap_or(0);
                            r.refit_refusals[kind].add(sample - true_sample);
                        }
                    }
                }
                if let Some(s) = out.verdict.fix() {
                    r.fixes += 1;
                    let e = FixErrors::between(s.position_m, p);
                    let (h95, v95) = (s.error.horizontal_95_m, s.error.vertical_95_m);
                    r.inside_horizontal_95 += usize::from(e.horizontal <= h95);
                    r.inside_vertical_95 += usize::from(e.vertical <= v95);
                    if is_wrong_and_good(&e, h95, v95) {
                        r.wrong_and_good.push(WrongFix {
                            truth_m: p,
                            fix_m: s.position_m,
                            errors: e,
                            horizontal_95_m: h95,
                            vertical_95_m: v95,
                            noise_seed: tag,
                            rig_seed: seed_set.rig_seed(seed),
                            clock_offset_s: scenario.clock_offset_s,
                        });
                    }
                    e3.push(e.error_3d);
                    exy.push(e.horizontal);
                    ez.push(e.vertical);
                }
                if i % 3 == 0 {
                    let mut silent = scenario.clone();
                    silent.silent_speakers = (0..n_speakers).collect();
                    sim.render(&silent, &mut samples)?;
                    r.noise_only += 1;
                    r.noise_only_fixes += usize::from(locator.locate(&samples, &hints).verdict.fix().is_some());
                }
                if n_speakers == 4 {
                    let mut missing = scenario.clone();
                    missing.silent_speakers = vec![i % n_speakers];
                    sim.render(&missing, &mut samples)?;
                    r.one_missing += 1;
                    r.one_missing_fixes += usize::from(locator.locate(&samples, &hints).verdict.fix().is_some());
                }
            }
        }
        r.error_3d = ErrorStats::of(&mut e3);
        r.error_xy = ErrorStats::of(&mut exy);
        r.error_z = ErrorStats::of(&mut ez);
        results.push(r);
    }
    Ok(results)
}

/// One line per SNR with the arrival errors by how they were timed (m: samples at the
/// configured sample rate and sound speed), then one line per fix wrong and presented as good,
/// with the `simulate` arguments that make its recording again.
pub fn format_wrong_fixes(config: &Config, results: &[SnrResult], case: &RigCase, sample_clock_ppm: f64) -> String {
    let m_per_sample = config.sound_speed_m_s / config.fs();
    let mut out = String::new();
    for r in results {
        let kinds: Vec<String> = TIMINGS
            .iter()
            .zip(&r.arrival_errors)
            .filter(|(_, e)| e.count > 0)
            .map(|(t, e)| {
                format!(
                    "{} {} rms {:.3} m mean {:+.3} m",
                    t.code(),
                    e.count,
                    e.rms() * m_per_sample,
                    e.mean() * m_per_sample
                )
            })
            .collect();
        out += &format!("arrival errors at {:.1} dB: {}\n", r.snr_db, kinds.join("; "));
        let refusals: Vec<String> = Refusal::ALL
            .iter()
            .zip(&r.refit_refusals)
            .map(|(why, e)| match e.count {
                0 => format!("{} 0", why.code()),
                n => format!("{} {n} rms {:.3} m", why.code(), e.rms() * m_per_sample),
            })
            .collect();
        out += &format!("refit refusals at {:.1} dB: {}\n", r.snr_db, refusals.join("; "));
        out += &format!("refits at {:.1} dB: {}\n", r.snr_db, r.refits.summary());
    }
    for r in results {
        for w in &r.wrong_and_good {
            let [x, y, z] = w.truth_m;
            let [fx, fy, fz] = w.fix_m;
            out += &format!(
                "wrong+good at {:.1} dB: true ({x:.3}, {y:.3}, {z:.3}) fix ({fx:.3}, {fy:.3}, {fz:.3}): {:.3} m off, \
                 95 % {:.3} / {:.3} m; simulate --position={x},{y},{z} --snr-db {} --seed {} \
                 --clock-offset-s {} --drift-ppm {sample_clock_ppm} --effects {} --rig-seed {}\n",
                r.snr_db,
                w.errors.error_3d,
                w.horizontal_95_m,
                w.vertical_95_m,
                r.snr_db,
                w.noise_seed,
                w.clock_offset_s,
                case.name(),
                w.rig_seed
            );
        }
    }
    out
}

/// The evaluation as a text table.
pub fn format_results(results: &[SnrResult]) -> String {
    let mut out = String::from(
        "snr_db  fixes        3D mean/median/p95/max (m)         XY median/p95 (m)  Z median/p95 (m)  \
         inside 95 % XY / Z  wrong+good  noise-only fixes  one-missing fixes\n",
    );
    for r in results {
        let s = |e: &Option<ErrorStats>| {
            e.clone().unwrap_or(ErrorStats {
                mean: f64::NAN,
                median: f64::NAN,
                p95: f64::NAN,
                max: f64::NAN,
            })
        };
        let (a, b, c) = (s(&r.error_3d), s(&r.error_xy), s(&r.error_z));
        let percent = |n: usize| 100.0 * n as f64 / r.fixes as f64;
        out += &format!(
            "{:>6.1}  {:>4}/{:<4}  {:.4} / {:.4} / {:.4} / {:.4}   {:.4} / {:.4}    {:.4} / {:.4}    \
             {:>5.1} / {:>5.1} %    {:>5}      {:>4}/{:<4}        {:>4}/{:<4}\n",
            r.snr_db,
            r.fixes,
            r.recordings,
            a.mean,
            a.median,
            a.p95,
            a.max,
            b.median,
            b.p95,
            c.median,
            c.p95,
            percent(r.inside_horizontal_95),
            percent(r.inside_vertical_95),
            r.wrong_and_good.len(),
            r.noise_only_fixes,
            r.noise_only,
            r.one_missing_fixes,
            r.one_missing
        );
    }
    out
}

/// One case's table under a heading naming the case, the seed set and each seed's rig.
pub fn format_case(config: &Config, seeds: u64, case: &RigCase, seed_set: SeedSet, results: &[SnrResult]) -> String {
    let mut out = format!(
        "effects: {} (seed set {}: noise seeds {}+, rig seeds {}..{})\n",
        case.name(),
        seed_set.name(),
        seed_set.noise_base(),
        seed_set.rig_seed(0),
        seed_set.rig_seed(seeds.max(1) - 1)
    );
    for (s, rig) in case_rigs(config, seeds, case, seed_set).iter().enumerate() {
        out += &format!("  rig {}: {}\n", seed_set.rig_seed(s as u64), rig.describe());
    }
    out + &format_results(results) + "\n"
}
