//! `fishloc eval --clipping`: what clipping does to the locator (docs/ACCURACY.md, "Clipped
//! chirps used"). Prints figures; asserts nothing.
//!
//! Input: a config, seeds, a rig case and seed set as [`crate::sim::eval`] takes them. Each
//! position of the seed set (or, for [`Placement::Washout`], a position next to each speaker)
//! is rendered at [`SNR_DB`], scaled by a row of gains and clamped at full scale, as a
//! microphone driven too hard records it.
//! Output: [`timing`]: for every chirp with samples at full scale in the window the locator
//! checks, how far its arrival moved from the same recording unscaled, binned by that count,
//! and the share of those shifts a sigma growing with the count would hold ([`format_timing`]).
//! [`fixes`]: per gain, what [`Locator::locate_capture`] makes of the clipped recordings: the
//! fixes, how many rest on a clipped chirp, the coverage of their reported 95 % errors, the
//! fixes wrong and presented as good, and the refusals by reason ([`format_fixes`]).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, UnitSphere};

use crate::config::Config;
use crate::core::arrivals::LocateHints;
use crate::core::capture::{self, CaptureError, ChannelChoice, CLIP_LEVEL};
use crate::core::pipeline::{Locator, CLIP_GUARD_SAMPLES, MAX_TIMED_CLIPPED_SAMPLES};
use crate::core::signal::chirp::Chirp;
use crate::sim::eval::{case_rigs, FixErrors, FixTally, RigCase, SeedSet};
use crate::sim::tank::{Scenario, SimError, TankSimulator};

/// Every recording's SNR (dB): loud enough that clipping, not noise, moves the arrivals.
pub const SNR_DB: f64 = 30.0;
/// The gains of [`timing`], relative to the simulator's peak of half full scale: 2.2 clips only
/// the loudest chirp's peak, 1000 every chirp hundreds of samples.
pub const TIMING_GAINS: [f32; 10] = [2.2, 2.6, 3.0, 4.0, 6.0, 10.0, 20.0, 40.0, 100.0, 1000.0];
/// The gains of [`fixes`]: unclipped (1, 1.5) first, for comparison.
pub const FIXES_GAINS: [f32; 10] = [1.0, 1.5, 2.2, 3.0, 4.0, 6.0, 10.0, 20.0, 40.0, 1000.0];
/// The clipped-count bins of [`format_timing`] (inclusive).
const TIMING_BINS: [(usize, usize); 9] = [
    (1, 10),
    (11, 25),
    (26, 50),
    (51, 75),
    (76, 100),
    (101, 150),
    (151, 250),
    (251, 400),
    (401, usize::MAX),
];
/// Candidate growths of a clipped chirp's sigma (samples per clipped sample) whose coverage
/// [`format_timing`] prints, over a floor of [`SIGMA_FLOOR_SAMPLES`].
const SIGMA_SLOPES: [f64; 3] = [0.03, 0.05, 0.08];
const SIGMA_FLOOR_SAMPLES: f64 = 0.5;
/// Where the fifth speaker of [`with_fifth_speaker`] stands (m): opposite S4, mid-depth.
const FIFTH_SPEAKER_M: [f64; 3] = [-3.0, 1.5, 0.6];
/// When the commands follow a five-speaker sequence (s), so that they start after its last chirp.
const FIVE_SPEAKER_COMMANDS_AT_S: f64 = 1.4;

#[derive(Debug, thiserror::Error)]
pub enum ClipEvalError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("a scaled recording: {0}")]
    Capture(#[from] CaptureError),
    #[error("a fifth speaker is added to four; the configuration has {0}")]
    NotFourSpeakers(usize),
}

/// One clipped chirp of [`timing`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClippedShift {
    /// Samples at full scale in its window ([`CLIP_GUARD_SAMPLES`] each side of the chirp).
    pub clipped_samples: usize,
    /// Its arrival minus the same chirp's arrival unscaled (samples).
    pub shift_samples: f64,
}

/// `config` (four speakers) with a fifth, S5 (S4's transducer at [`FIFTH_SPEAKER_M`]), and the
/// commands moved after its chirp: what a rig with redundancy makes of clipping.
pub fn with_fifth_speaker(config: &Config) -> Result<Config, ClipEvalError> {
    let [_, _, _, fourth] = config.speakers.as_slice() else {
        return Err(ClipEvalError::NotFourSpeakers(config.speakers.len()));
    };
    let mut fifth = fourth.clone();
    fifth.name = "S5".into();
    fifth.position_m = FIFTH_SPEAKER_M;
    let mut config = config.clone();
    config.speakers.push(fifth);
    config.commands.at_s = FIVE_SPEAKER_COMMANDS_AT_S;
    Ok(config)
}

/// The scenario of position `index` of seed `seed`, with `eval`'s noise seed and clock offset.
fn scenario(seed_set: SeedSet, seed: u64, index: usize, position: [f64; 3]) -> Scenario {
    let mut scenario = Scenario::at(position);
    scenario.snr_db = SNR_DB;
    scenario.seed = seed_set.noise_base() + seed * 1000 + index as u64;
    scenario.clock_offset_s = ((scenario.seed * 7919) % 101) as f64 / 1000.0 - 0.05;
    scenario
}

/// `samples` times `gain`, clamped at full scale.
fn clamped(samples: &[f32], gain: f32) -> Vec<f32> {
    samples.iter().map(|v| (v * gain).clamp(-1.0, 1.0)).collect()
}

/// Where [`timing`] puts the receiver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Placement {
    /// The seed set's positions: clipping comes from the gain alone, every chirp alike.
    SeedSet,
    /// [`WASHOUT_RANGE_M`] from each speaker in turn, in a direction drawn per seed and speaker
    /// (inside the tank): the one chirp that clips is the near speaker's, whose direct path
    /// outweighs its reflections by the ratio of their ranges.
    Washout,
}

/// How far from a speaker [`Placement::Washout`] puts the receiver (m): eval-dev's washout.
pub const WASHOUT_RANGE_M: f64 = 0.3;

/// The receiver positions of `placement` for `seed`, each with the speaker it is next to, if any.
fn placements(config: &Config, placement: Placement, seed_set: SeedSet, seed: u64) -> Vec<([f64; 3], Option<usize>)> {
    if placement == Placement::SeedSet {
        return seed_set.positions(seed).into_iter().map(|p| (p, None)).collect();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0xC11F ^ (seed_set.noise_base() + seed));
    // Clear of the walls by a margin, as a fish that swam there is.
    let inside_by = -0.05;
    config
        .speakers
        .iter()
        .enumerate()
        .filter_map(|(k, s)| {
            (0..1000).find_map(|_| {
                let d: [f64; 3] = UnitSphere.sample(&mut rng);
                let p = [0, 1, 2].map(|a| s.position_m[a] + WASHOUT_RANGE_M * d[a]);
                config.tank.contains_with_margin(p, inside_by).then_some((p, Some(k)))
            })
        })
        .collect()
}

/// Each recording located unscaled and at each of [`TIMING_GAINS`] (by [`Locator::locate`],
/// which weighs every chirp alike): the shift of every chirp heard in both that has samples at
/// full scale in its window; with [`Placement::Washout`], of the near speaker's chirp only.
pub fn timing(
    config: &Config,
    seeds: u64,
    case: &RigCase,
    seed_set: SeedSet,
    placement: Placement,
) -> Result<Vec<ClippedShift>, SimError> {
    let setup = config.setup();
    let hints = LocateHints::from_setup(&setup);
    let mut locator = Locator::new(&setup);
    let chirp_len = Chirp::localization(&setup).len();
    let mut shifts = Vec::new();
    let mut clean = Vec::new();
    for (seed, rig) in (0..seeds).zip(case_rigs(config, seeds, case, seed_set)) {
        let sim = TankSimulator::with_rig(&setup, rig);
        for (i, &(p, near)) in placements(config, placement, seed_set, seed).iter().enumerate() {
            let truth = sim.render(&scenario(seed_set, seed, i, p), &mut clean)?;
            let unscaled = locator.locate(&clean, &hints);
            for &gain in &TIMING_GAINS {
                let mut x = clamped(&clean, gain);
                let mean = (x.iter().map(|&v| f64::from(v)).sum::<f64>() / x.len() as f64) as f32;
                x.iter_mut().for_each(|v| *v -= mean);
                let scaled = locator.locate(&x, &hints);
                for (k, (o, u)) in scaled.speakers.iter().zip(&unscaled.speakers).enumerate() {
                    let (Some(a), Some(b)) = (o.arrival_sample, u.arrival_sample) else {
                        continue;
                    };
                    if near.is_some_and(|n| n != k) {
                        continue;
                    }
                    // Around the true onset, so that the count does not move with the shift.
                    let start =
                        (truth.direct_arrival_samples[k].floor().max(0.0) as usize).saturating_sub(CLIP_GUARD_SAMPLES);
                    let end = (start + chirp_len + 2 * CLIP_GUARD_SAMPLES).min(x.len());
                    let clipped = x[start.min(end)..end]
                        .iter()
                        .filter(|v| (*v + mean).abs() >= CLIP_LEVEL)
                        .count();
                    if clipped > 0 {
                        shifts.push(ClippedShift {
                            clipped_samples: clipped,
                            shift_samples: a - b,
                        });
                    }
                }
            }
        }
    }
    Ok(shifts)
}

/// The shifts binned by clipped count (rms, 95th and 99th percentile of |shift|, share beyond 3
/// samples), then for each of [`SIGMA_SLOPES`] the share within 1.96 sigma up to
/// [`MAX_TIMED_CLIPPED_SAMPLES`] clipped samples.
pub fn format_timing(case: &RigCase, seed_set: SeedSet, shifts: &[ClippedShift]) -> String {
    let mut out = format!(
        "{}, seed set {}: {} clipped chirps\nclipped    chirps  rms    p95    p99    >3 samples\n",
        case.name(),
        seed_set.name(),
        shifts.len()
    );
    for (lo, hi) in TIMING_BINS {
        let mut abs: Vec<f64> = shifts
            .iter()
            .filter(|s| (lo..=hi).contains(&s.clipped_samples))
            .map(|s| s.shift_samples.abs())
            .collect();
        if abs.is_empty() {
            continue;
        }
        abs.sort_by(f64::total_cmp);
        // The rank above q n (not `ErrorStats`'s nearest to q (n - 1)): the rule the figures
        // in pipeline.rs's clipping constants and docs/ACCURACY.md were measured with.
        let at = |q: f64| abs[(q * abs.len() as f64) as usize];
        let rms = (abs.iter().map(|s| s * s).sum::<f64>() / abs.len() as f64).sqrt();
        let beyond = abs.iter().filter(|&&s| s > 3.0).count() as f64 / abs.len() as f64;
        let hi = if hi == usize::MAX {
            String::new()
        } else {
            hi.to_string()
        };
        out += &format!(
            "{lo:>4}-{hi:<5} {:6} {rms:6.2} {:6.2} {:6.2} {:6.1} %\n",
            abs.len(),
            at(0.95),
            at(0.99),
            100.0 * beyond
        );
    }
    for slope in SIGMA_SLOPES {
        let timed: Vec<&ClippedShift> = shifts
            .iter()
            .filter(|s| s.clipped_samples <= MAX_TIMED_CLIPPED_SAMPLES)
            .collect();
        let within = timed
            .iter()
            .filter(|s| s.shift_samples.abs() <= 1.96 * SIGMA_FLOOR_SAMPLES.hypot(slope * s.clipped_samples as f64))
            .count();
        out += &format!(
            "K = {slope}: {:.1} % of {} shifts within 1.96 sigma\n",
            100.0 * within as f64 / timed.len() as f64,
            timed.len()
        );
    }
    out
}

/// What one gain of [`fixes`] gave.
#[derive(Debug, Clone, PartialEq)]
pub struct GainRow {
    pub gain: f32,
    pub tally: FixTally,
    /// Fixes with at least one clipped chirp.
    pub with_clipped: usize,
}

/// A fix of [`fixes`] worth a look: wrong and presented as good, or standing on fewer speakers
/// than were heard because the residual test excluded one.
#[derive(Debug, Clone, PartialEq)]
pub struct ListedFix {
    pub gain: f32,
    pub seed: u64,
    /// The position's index in the seed set.
    pub position: usize,
    pub errors: FixErrors,
    pub horizontal_95_m: f64,
    pub vertical_95_m: f64,
    pub wrong_and_good: bool,
    pub excluded: bool,
    /// Per speaker, samples at full scale around its chirp.
    pub clipped_samples: Vec<usize>,
}

/// [`fixes`]'s table and the fixes it lists.
#[derive(Debug, Clone, PartialEq)]
pub struct FixesResult {
    pub speakers: usize,
    pub rows: Vec<GainRow>,
    pub listed: Vec<ListedFix>,
}

/// Each recording at each of [`FIXES_GAINS`], through [`capture::to_mono`] and
/// [`Locator::locate_capture`] as the daemon takes a capture.
pub fn fixes(config: &Config, seeds: u64, case: &RigCase, seed_set: SeedSet) -> Result<FixesResult, ClipEvalError> {
    let setup = config.setup();
    let hints = LocateHints::from_setup(&setup);
    let mut locator = Locator::new(&setup);
    let mut rows: Vec<GainRow> = FIXES_GAINS
        .iter()
        .map(|&gain| GainRow {
            gain,
            tally: FixTally::default(),
            with_clipped: 0,
        })
        .collect();
    let mut listed = Vec::new();
    let mut clean = Vec::new();
    let mut mono = Vec::new();
    for (seed, rig) in (0..seeds).zip(case_rigs(config, seeds, case, seed_set)) {
        let sim = TankSimulator::with_rig(&setup, rig);
        for (i, &p) in seed_set.positions(seed).iter().enumerate() {
            sim.render(&scenario(seed_set, seed, i, p), &mut clean)?;
            for row in &mut rows {
                let x = clamped(&clean, row.gain);
                let info = capture::to_mono(&x, 1, ChannelChoice::Index(0), &mut mono)?;
                let out = locator.locate_capture(&mono, &info, &hints);
                let Some(fix) = row.tally.count(&out, p) else {
                    continue;
                };
                row.with_clipped += usize::from(out.speakers.iter().any(|o| o.clipped_samples > 0));
                let s = fix.solution;
                if fix.wrong_and_good || s.excluded.is_some() {
                    listed.push(ListedFix {
                        gain: row.gain,
                        seed,
                        position: i,
                        errors: fix.errors,
                        horizontal_95_m: s.error.horizontal_95_m,
                        vertical_95_m: s.error.vertical_95_m,
                        wrong_and_good: fix.wrong_and_good,
                        excluded: s.excluded.is_some(),
                        clipped_samples: out.speakers.iter().map(|o| o.clipped_samples).collect(),
                    });
                }
            }
        }
    }
    Ok(FixesResult {
        speakers: config.speakers.len(),
        rows,
        listed,
    })
}

/// One line per gain under a line naming the case, seed set and speakers; with `list`, first
/// one line per fix wrong and presented as good (`WRONG`) and per fix with a speaker excluded
/// (`EXCLUDED`).
pub fn format_fixes(case: &RigCase, seed_set: SeedSet, result: &FixesResult, list: bool) -> String {
    let mut out = String::new();
    for f in result.listed.iter().filter(|_| list) {
        let at = format!(
            "g={} seed={} i={} err={:.3} h95={:.3} v95={:.3}",
            f.gain, f.seed, f.position, f.errors.error_3d, f.horizontal_95_m, f.vertical_95_m
        );
        if f.wrong_and_good {
            out += &format!("WRONG {at} clip={:?}\n", f.clipped_samples);
        }
        if f.excluded {
            out += &format!("EXCLUDED {at} wrong_good={}\n", f.wrong_and_good);
        }
    }
    out += &format!(
        "effects: {}, seed set {}, {} speakers, {SNR_DB} dB\n\
         gain recordings fixes fixes_with_clipped_chirp inside_h95 inside_v95 wrong_and_good refusals\n",
        case.name(),
        seed_set.name(),
        result.speakers
    );
    for r in &result.rows {
        out += &format!(
            "x{} {} {} {} {} {} {} {:?}\n",
            r.gain,
            r.tally.recordings,
            r.tally.fixes,
            r.with_clipped,
            r.tally.inside_horizontal_95,
            r.tally.inside_vertical_95,
            r.tally.wrong_and_good,
            r.tally.refusals
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timing_table_bins_by_clipped_count_and_counts_coverage_up_to_the_limit() {
        let shift = |clipped_samples, shift_samples| ClippedShift {
            clipped_samples,
            shift_samples,
        };
        // 1.96 sigma at 5 clipped samples and K = 0.05: 1.96 * hypot(0.5, 0.25) = 1.10 samples.
        let shifts = [shift(5, 0.1), shift(5, -2.0), shift(300, 10.0)];
        let table = format_timing(&RigCase::Ideal, SeedSet::Tuning, &shifts);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines[0], "none, seed set tuning: 3 clipped chirps", "{table}");
        let row = |prefix: &str| lines.iter().find(|l| l.trim_start().starts_with(prefix)).copied();
        assert!(
            row("1-10").is_some_and(|l| l.split_whitespace().nth(1) == Some("2")),
            "{table}"
        );
        assert!(row("251-400").is_some_and(|l| l.ends_with("100.0 %")), "{table}");
        assert!(row("11-25").is_none(), "empty bins are left out: {table}");
        // The 300-sample chirp is beyond the limit and not counted.
        assert!(table.contains("K = 0.05: 50.0 % of 2 shifts"), "{table}");
    }

    #[test]
    fn washout_puts_the_receiver_inside_the_tank_next_to_each_speaker_in_turn() {
        let config = Config::default();
        let near = placements(&config, Placement::Washout, SeedSet::Tuning, 3);
        assert_eq!(near.len(), config.speakers.len());
        for (k, (p, speaker)) in near.iter().enumerate() {
            assert_eq!(*speaker, Some(k));
            let range = crate::core::geometry::distance(*p, config.speakers[k].position_m);
            assert!((range - WASHOUT_RANGE_M).abs() < 1e-9, "{range}");
            assert!(config.tank.contains_with_margin(*p, -0.05), "{p:?}");
        }
        assert_ne!(near, placements(&config, Placement::Washout, SeedSet::Tuning, 4));
        let spread = placements(&config, Placement::SeedSet, SeedSet::Tuning, 3);
        assert!(spread.iter().all(|(_, s)| s.is_none()));
    }

    #[test]
    fn a_fifth_speaker_joins_four_only() {
        let five = with_fifth_speaker(&Config::default()).unwrap();
        assert_eq!(five.speakers.len(), 5);
        assert_eq!(
            (five.speakers[4].name.as_str(), five.speakers[4].position_m),
            ("S5", FIFTH_SPEAKER_M)
        );
        assert!(matches!(
            with_fifth_speaker(&five),
            Err(ClipEvalError::NotFourSpeakers(5))
        ));
    }
}
