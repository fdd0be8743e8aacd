//! Depth-aided fixes with one speaker silent: what a depth measurement buys when a fix would
//! otherwise need the missing speaker. Prints figures; asserts nothing (docs/ACCURACY.md).
//!
//! Input: a config, SNRs, seeds, a rig case and seed set as [`crate::sim::eval`] takes them, and
//! the depth gauge's 1-sigma and bias. Each position of the seed set is rendered with every
//! speaker heard, then once per speaker with that speaker silent, and located twice: without a
//! depth (with one silent there must be no fix) and with the true z plus the bias plus Gaussian
//! noise of that sigma.
//! Output: per SNR and case (all heard, one silent), the fixes without and with the depth, why
//! the rest were rejected, the 3D error median/p95/max of the depth-aided fixes, how often their
//! 95 % radii held the truth, and the fixes wrong and presented as good.

use std::collections::BTreeMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::config::Config;
use crate::core::arrivals::LocateHints;
use crate::core::pipeline::Locator;
use crate::core::solution::{DepthMeasurement, Mode};
use crate::sim::eval::{case_rigs, is_wrong_and_good, ErrorStats, FixErrors, RigCase, SeedSet};
use crate::sim::tank::{Scenario, SimError, TankSimulator};

/// Added to a recording's noise seed to draw its depth reading's noise.
const DEPTH_NOISE_SEED: u64 = 0xDE9_7A1D;

#[derive(Debug, Clone, PartialEq)]
pub struct DepthAidedResult {
    pub snr_db: f64,
    /// Each speaker silent in turn; else every speaker heard.
    pub one_silent: bool,
    pub recordings: usize,
    /// Fixes without the depth (one speaker silent: there should be none).
    pub fixes_without_depth: usize,
    /// Depth-aided fixes.
    pub fixes: usize,
    /// Why the others were refused, by reason code.
    pub rejections: BTreeMap<String, usize>,
    pub error_3d: Option<ErrorStats>,
    pub inside_horizontal_95: usize,
    pub inside_vertical_95: usize,
    pub wrong_and_good: usize,
}

/// Runs the evaluation (see the module doc), with a random clock offset of up to ±50 ms per
/// recording as [`crate::sim::eval::evaluate_case`] draws it.
pub fn evaluate(
    config: &Config,
    snrs_db: &[f64],
    seeds: u64,
    case: &RigCase,
    seed_set: SeedSet,
    depth_sigma_m: f64,
    depth_bias_m: f64,
) -> Result<Vec<DepthAidedResult>, SimError> {
    let sims: Vec<TankSimulator> = case_rigs(config, seeds, case, seed_set)
        .into_iter()
        .map(|rig| TankSimulator::with_rig(&config.setup(), rig))
        .collect();
    let mut locator = Locator::new(&config.setup());
    let plain = LocateHints::from_setup(&config.setup());
    let mut samples = Vec::with_capacity(config.window_samples());
    let mut results = Vec::new();
    let silences: Vec<Option<usize>> = std::iter::once(None)
        .chain((0..config.speakers.len()).map(Some))
        .collect();
    for (&snr_db, one_silent) in snrs_db.iter().flat_map(|s| [(s, false), (s, true)]) {
        let mut r = DepthAidedResult {
            snr_db,
            one_silent,
            recordings: 0,
            fixes_without_depth: 0,
            fixes: 0,
            rejections: BTreeMap::new(),
            error_3d: None,
            inside_horizontal_95: 0,
            inside_vertical_95: 0,
            wrong_and_good: 0,
        };
        let mut errors = Vec::new();
        for (seed, sim) in (0..seeds).zip(&sims) {
            for (i, &p) in seed_set.positions(seed).iter().enumerate() {
                for &silent in silences.iter().filter(|s| s.is_some() == one_silent) {
                    let tag = seed_set.noise_base() + seed * 1000 + i as u64;
                    let scenario = Scenario {
                        snr_db,
                        seed: tag * 16 + silent.map_or(15, |k| k as u64),
                        clock_offset_s: ((tag * 7919) % 101) as f64 / 1000.0 - 0.05,
                        silent_speakers: silent.into_iter().collect(),
                        ..Scenario::at(p)
                    };
                    sim.render(&scenario, &mut samples)?;
                    r.recordings += 1;
                    r.fixes_without_depth += usize::from(locator.locate(&samples, &plain).verdict.fix().is_some());
                    let mut rng = ChaCha8Rng::seed_from_u64(DEPTH_NOISE_SEED ^ scenario.seed);
                    let noise: f64 = StandardNormal.sample(&mut rng);
                    let hints = LocateHints {
                        depth: Some(DepthMeasurement {
                            z_m: p[2] + depth_bias_m + depth_sigma_m * noise,
                            sigma_m: depth_sigma_m,
                        }),
                        ..plain
                    };
                    let outcome = locator.locate(&samples, &hints);
                    let Some(s) = outcome.verdict.fix() else {
                        let code = outcome.verdict.reason_code().unwrap_or("none");
                        *r.rejections.entry(code.to_string()).or_insert(0) += 1;
                        continue;
                    };
                    debug_assert_eq!(s.mode, Mode::DepthAided);
                    r.fixes += 1;
                    let e = FixErrors::between(s.position_m, p);
                    let (h95, v95) = (s.error.horizontal_95_m, s.error.vertical_95_m);
                    r.inside_horizontal_95 += usize::from(e.horizontal <= h95);
                    r.inside_vertical_95 += usize::from(e.vertical <= v95);
                    r.wrong_and_good += usize::from(is_wrong_and_good(&e, h95, v95));
                    errors.push(e.error_3d);
                }
            }
        }
        r.error_3d = ErrorStats::of(&mut errors);
        results.push(r);
    }
    Ok(results)
}

/// The evaluation as a text table under a line naming the case, seed set and depth error.
pub fn format_results(
    case: &RigCase,
    seed_set: SeedSet,
    depth_sigma_m: f64,
    depth_bias_m: f64,
    results: &[DepthAidedResult],
) -> String {
    let mut out = format!(
        "depth sigma {depth_sigma_m} m, bias {depth_bias_m} m; effects: {}, seed set {}\n\
         snr_db  speakers    fixes w/o depth  depth-aided fixes  3D median/p95/max (m)    inside 95 % XY / Z  \
         wrong+good  refused (reason: count)\n",
        case.name(),
        seed_set.name()
    );
    for r in results {
        let e = r.error_3d.clone().unwrap_or(ErrorStats {
            mean: f64::NAN,
            median: f64::NAN,
            p95: f64::NAN,
            max: f64::NAN,
        });
        let percent = |n: usize| 100.0 * n as f64 / r.fixes as f64;
        let refused: Vec<String> = r.rejections.iter().map(|(code, n)| format!("{code}: {n}")).collect();
        out += &format!(
            "{:>6.1}  {:<10}  {:>6}/{:<6}    {:>6}/{:<6}      {:.4} / {:.4} / {:.4}   {:>5.1} / {:>5.1} %    {:>5}       \
             {}\n",
            r.snr_db,
            if r.one_silent { "one silent" } else { "all heard" },
            r.fixes_without_depth,
            r.recordings,
            r.fixes,
            r.recordings,
            e.median,
            e.p95,
            e.max,
            percent(r.inside_horizontal_95),
            percent(r.inside_vertical_95),
            r.wrong_and_good,
            refused.join(", ")
        );
    }
    out
}
