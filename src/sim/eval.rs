//! Accuracy evaluation: simulate the paper's ground-truth positions in the authors' tank and
//! measure what the pipeline makes of them. Prints figures; asserts nothing (see docs/ACCURACY.md).
//!
//! Input: a config, SNRs, seeds. Output: per SNR, the fix rate and mean/median/p95 of the 3D,
//! horizontal and vertical errors, and the false fixes on recordings that must not give one
//! (noise only; one speaker silent when only four are configured).

use crate::config::{Config, Tank};
use crate::core::arrivals::LocateHints;
use crate::core::pipeline::Locator;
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
    fn of(values: &mut [f64]) -> Option<ErrorStats> {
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

#[derive(Debug, Clone, PartialEq)]
pub struct SnrResult {
    pub snr_db: f64,
    pub recordings: usize,
    pub fixes: usize,
    pub error_3d: Option<ErrorStats>,
    pub error_xy: Option<ErrorStats>,
    pub error_z: Option<ErrorStats>,
    pub noise_only: usize,
    pub noise_only_fixes: usize,
    pub one_missing: usize,
    pub one_missing_fixes: usize,
}

/// How the simulated tank differs from the configured one (m): a misjudged geometry.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TankError {
    /// Added to a cylinder's radius, or to each half-width of a box.
    pub wider_m: f64,
    /// Added to the water depth.
    pub deeper_m: f64,
}

impl TankError {
    /// `tank` as it really is when the configuration misjudges it by this much.
    pub fn apply(&self, tank: &Tank) -> Tank {
        let mut real = tank.clone();
        match &mut real {
            Tank::Cylinder { radius_m, depth_m, .. } => {
                *radius_m += self.wider_m;
                *depth_m += self.deeper_m;
            }
            Tank::Box { size_m, .. } => {
                size_m[0] += 2.0 * self.wider_m;
                size_m[1] += 2.0 * self.wider_m;
                size_m[2] += self.deeper_m;
            }
        }
        real
    }
}

/// Runs the evaluation at each SNR over `seeds` seeds, multipath on, with a random clock
/// offset of up to ±50 ms per recording and a receiver sample clock `sample_clock_ppm` fast
/// (not hinted: the locator assumes the configured prior), in a simulated tank that differs
/// from the configured one by `tank_error`.
pub fn evaluate(
    config: &Config,
    snrs_db: &[f64],
    seeds: u64,
    tank_error: TankError,
    sample_clock_ppm: f64,
) -> Result<Vec<SnrResult>, crate::sim::tank::SimError> {
    let mut real = config.clone();
    real.tank = tank_error.apply(&config.tank);
    let sim = TankSimulator::new(&real.setup());
    let mut locator = Locator::new(&config.setup());
    let hints = LocateHints::from_setup(&config.setup());
    let mut samples = Vec::with_capacity(config.window_samples());
    let positions = paper_positions();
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
            noise_only: 0,
            noise_only_fixes: 0,
            one_missing: 0,
            one_missing_fixes: 0,
        };
        for seed in 0..seeds {
            for (i, &p) in positions.iter().enumerate() {
                let tag = seed * 1000 + i as u64;
                let mut scenario = Scenario::at(p);
                scenario.snr_db = snr_db;
                scenario.seed = tag;
                scenario.clock_offset_s = ((tag * 7919) % 101) as f64 / 1000.0 - 0.05;
                scenario.drift_ppm = sample_clock_ppm;
                sim.render(&scenario, &mut samples)?;
                r.recordings += 1;
                let out = locator.locate(&samples, &hints);
                if let Some(s) = out.verdict.fix() {
                    r.fixes += 1;
                    let d = [s.position_m[0] - p[0], s.position_m[1] - p[1], s.position_m[2] - p[2]];
                    e3.push((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
                    exy.push(d[0].hypot(d[1]));
                    ez.push(d[2].abs());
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

/// The evaluation as a text table.
pub fn format_results(results: &[SnrResult]) -> String {
    let mut out = String::from(
        "snr_db  fixes        3D mean/median/p95/max (m)         XY median/p95 (m)  Z median/p95 (m)  noise-only fixes  one-missing fixes\n",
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
        out += &format!(
            "{:>6.1}  {:>4}/{:<4}  {:.4} / {:.4} / {:.4} / {:.4}   {:.4} / {:.4}    {:.4} / {:.4}   {:>4}/{:<4}        {:>4}/{:<4}\n",
            r.snr_db, r.fixes, r.recordings, a.mean, a.median, a.p95, a.max, b.median, b.p95, c.median, c.p95,
            r.noise_only_fixes, r.noise_only, r.one_missing_fixes, r.one_missing
        );
    }
    out
}
