//! `fishloc eval --shadowed`: what a shadowed direct path does to the locator (docs/ACCURACY.md,
//! "A shadowed direct path"). Prints figures; asserts nothing.
//!
//! Input: a config, seeds, a rig case and seed set as [`crate::sim::eval`] takes them, SNRs and
//! a factor. Each position of the seed set is rendered with each speaker's direct path in turn
//! scaled by the factor (the fish's own body or a fitting in the way: its reflections, arriving
//! from elsewhere, are not), at each SNR.
//! Output: per SNR, [`ShadowRow`]: the fixes, the coverage of their reported 95 % errors, the
//! fixes wrong and presented as good (a reflection taken for the direct path), their errors,
//! the refusals by reason, and the refit counts with the moves to an earlier path weighed and
//! made ([`format`]).

use crate::config::Config;
use crate::core::arrivals::LocateHints;
use crate::core::pipeline::Locator;
use crate::core::refine::RefitCounts;
use crate::sim::eval::{case_rigs, ErrorStats, FixTally, RigCase, SeedSet};
use crate::sim::tank::{Scenario, SimError, TankSimulator};

/// What one SNR of [`evaluate`] gave.
#[derive(Debug, Clone, PartialEq)]
pub struct ShadowRow {
    pub snr_db: f64,
    pub tally: FixTally,
    /// 3D errors of the fixes (m).
    pub errors_3d: Vec<f64>,
    /// The fixes wrong and presented as good.
    pub wrong: Vec<WrongFix>,
    /// How the refits fared, and the moves to an earlier path weighed (and made).
    pub refits: RefitCounts,
}

/// One fix of [`evaluate`] wrong and presented as good.
#[derive(Debug, Clone, PartialEq)]
pub struct WrongFix {
    pub seed: u64,
    /// The position's index in the seed set.
    pub position: usize,
    /// The speaker whose direct path was shadowed (play order).
    pub shadowed: usize,
    pub error_3d_m: f64,
    /// Whether the fix passed a residual test (`None`: too few speakers for one), and which
    /// speaker it excluded, if any.
    pub residual_test_passed: Option<bool>,
    pub excluded: Option<usize>,
}

/// The recording of [`evaluate`] at position `index` of `seed_set` for `seed`, with `speaker`'s
/// direct path at `factor`.
pub fn scenario(seed_set: SeedSet, seed: u64, index: usize, speaker: usize, snr_db: f64, factor: f64) -> Scenario {
    let mut scenario = Scenario::at(seed_set.positions(seed)[index]);
    scenario.snr_db = snr_db;
    scenario.seed = seed_set.noise_base() + seed * 1000 + (index * 16 + speaker) as u64;
    scenario.clock_offset_s = ((scenario.seed * 7919) % 101) as f64 / 1000.0 - 0.05;
    scenario.shadowed = vec![(speaker, factor)];
    scenario
}

/// Every position of `seed_set` for `seeds` rigs of `case`, with each speaker's direct path in
/// turn at `factor` of its amplitude, at each of `snr_db`.
pub fn evaluate(
    config: &Config,
    seeds: u64,
    case: &RigCase,
    seed_set: SeedSet,
    snr_db: &[f64],
    factor: f64,
) -> Result<Vec<ShadowRow>, SimError> {
    let setup = config.setup();
    let hints = LocateHints::from_setup(&setup);
    let mut locator = Locator::new(&setup);
    let mut rows: Vec<ShadowRow> = snr_db
        .iter()
        .map(|&snr_db| ShadowRow {
            snr_db,
            tally: FixTally::default(),
            errors_3d: Vec::new(),
            wrong: Vec::new(),
            refits: RefitCounts::default(),
        })
        .collect();
    let mut samples = Vec::new();
    for (seed, rig) in (0..seeds).zip(case_rigs(config, seeds, case, seed_set)) {
        let sim = TankSimulator::with_rig(&setup, rig);
        for (i, &p) in seed_set.positions(seed).iter().enumerate() {
            for speaker in 0..config.speakers.len() {
                for row in &mut rows {
                    sim.render(&scenario(seed_set, seed, i, speaker, row.snr_db, factor), &mut samples)?;
                    let before = *locator.refit_counts();
                    let out = locator.locate(&samples, &hints);
                    row.refits.add(&locator.refit_counts().since(&before));
                    let Some(fix) = row.tally.count(&out, p) else {
                        continue;
                    };
                    row.errors_3d.push(fix.errors.error_3d);
                    if fix.wrong_and_good {
                        row.wrong.push(WrongFix {
                            seed,
                            position: i,
                            shadowed: speaker,
                            error_3d_m: fix.errors.error_3d,
                            residual_test_passed: fix.solution.residual_test.as_ref().map(|t| t.passed),
                            excluded: fix.solution.excluded,
                        });
                    }
                }
            }
        }
    }
    Ok(rows)
}

/// A line naming the case, then one per SNR; with `list`, first one line per fix wrong and
/// presented as good.
pub fn format(case: &RigCase, seed_set: SeedSet, factor: f64, rows: &[ShadowRow], list: bool) -> String {
    let mut out = String::new();
    for r in rows.iter().filter(|_| list) {
        for w in &r.wrong {
            let test = match w.residual_test_passed {
                None => "none",
                Some(true) => "passed",
                Some(false) => "failed",
            };
            out += &format!(
                "WRONG snr={} seed={} i={} shadowed={} err={:.3} residual_test={test} excluded={}\n",
                r.snr_db,
                w.seed,
                w.position,
                w.shadowed,
                w.error_3d_m,
                w.excluded.map_or("-".to_string(), |e| e.to_string())
            );
        }
    }
    out += &format!(
        "effects: {}, seed set {}, each speaker's direct path in turn at {factor} of its amplitude\n\
         snr_db recordings fixes in_h95 in_v95 wrong_and_good 3D median/p95/max (m) refusals\n",
        case.name(),
        seed_set.name()
    );
    for r in rows {
        let stats = ErrorStats::of(&mut r.errors_3d.clone()).map_or("-".to_string(), |s| {
            format!("{:.4} / {:.4} / {:.4}", s.median, s.p95, s.max)
        });
        let t = &r.tally;
        let pct = |n: usize| 100.0 * n as f64 / t.fixes.max(1) as f64;
        out += &format!(
            "{} {} {} {:.1}% {:.1}% {} {} {:?}\n",
            r.snr_db,
            t.recordings,
            t.fixes,
            pct(t.inside_horizontal_95),
            pct(t.inside_vertical_95),
            t.wrong_and_good,
            stats,
            t.refusals
        );
    }
    for r in rows {
        out += &format!("refits at {} dB: {}\n", r.snr_db, r.refits.summary());
    }
    out
}
