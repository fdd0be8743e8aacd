//! How far clipping moves a chirp's arrival (docs/ACCURACY.md, "Clipped chirps used"): each
//! simulated recording (30 dB, `SEEDS` seeds of the tuning set's positions, rig case `CASE` as
//! `eval --effects` names it) is scaled by gains 1-1000 and clamped at full scale. For every
//! chirp with samples at full scale in the window the locator checks, the shift of its arrival
//! from the same recording unscaled, binned by that count (rms, 95th and 99th percentile of
//! |shift|, share beyond 3 samples), then the share of shifts within 1.96 sigma for a sigma of
//! K samples per clipped sample (with a 0.5-sample floor), up to 200 clipped samples.
//!
//! `cargo run --release --example clip_timing -- SEEDS CASE`

use fishloc::config::Config;
use fishloc::core::arrivals::LocateHints;
use fishloc::core::capture::CLIP_LEVEL;
use fishloc::core::pipeline::Locator;
use fishloc::core::signal::chirp::Chirp;
use fishloc::sim::eval::{RigCase, SeedSet};
use fishloc::sim::tank::{Scenario, TankSimulator};

/// The locator's guard each side of a chirp (pipeline.rs `CLIP_GUARD_SAMPLES`).
const GUARD: usize = 64;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: clip_timing SEEDS CASE";
    let seeds: u64 = args.get(1).and_then(|s| s.parse().ok()).expect(usage);
    let case = RigCase::parse_list(args.get(2).expect(usage)).expect(usage).remove(0);
    let config = Config::default();
    let setup = config.setup();
    let hints = LocateHints::from_setup(&setup);
    let mut locator = Locator::new(&setup);
    let chirp_len = Chirp::localization(&setup).len();
    let gains = [2.2f32, 2.6, 3.0, 4.0, 6.0, 10.0, 20.0, 40.0, 100.0, 1000.0];
    // (clipped samples, shift in samples) per clipped chirp.
    let mut shifts: Vec<(usize, f64)> = Vec::new();
    let mut clean = Vec::new();
    for seed in 0..seeds {
        let sim = TankSimulator::with_rig(&setup, case.rig(SeedSet::Tuning.rig_seed(seed), &config));
        for (i, &p) in SeedSet::Tuning.positions(seed).iter().enumerate() {
            let mut scenario = Scenario::at(p);
            scenario.snr_db = 30.0;
            scenario.seed = SeedSet::Tuning.noise_base() + seed * 1000 + i as u64;
            scenario.clock_offset_s = ((scenario.seed * 7919) % 101) as f64 / 1000.0 - 0.05;
            let truth = sim.render(&scenario, &mut clean).expect("a position inside the tank");
            let unscaled = locator.locate(&clean, &hints);
            for &gain in &gains {
                let mut x: Vec<f32> = clean.iter().map(|v| (v * gain).clamp(-1.0, 1.0)).collect();
                let mean = (x.iter().map(|&v| f64::from(v)).sum::<f64>() / x.len() as f64) as f32;
                x.iter_mut().for_each(|v| *v -= mean);
                let scaled = locator.locate(&x, &hints);
                for (k, (o, u)) in scaled.speakers.iter().zip(&unscaled.speakers).enumerate() {
                    let (Some(a), Some(b)) = (o.arrival_sample, u.arrival_sample) else {
                        continue;
                    };
                    let start = (truth.direct_arrival_samples[k].floor().max(0.0) as usize).saturating_sub(GUARD);
                    let end = (start + chirp_len + 2 * GUARD).min(x.len());
                    let clipped = x[start..end].iter().filter(|v| (*v + mean).abs() >= CLIP_LEVEL).count();
                    if clipped > 0 {
                        shifts.push((clipped, a - b));
                    }
                }
            }
        }
    }
    println!("{}: {} clipped chirps", case.name(), shifts.len());
    println!("clipped    chirps  rms    p95    p99    >3 samples");
    let bins = [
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
    for (lo, hi) in bins {
        let mut abs: Vec<f64> = shifts
            .iter()
            .filter(|(c, _)| (lo..=hi).contains(c))
            .map(|(_, s)| s.abs())
            .collect();
        if abs.is_empty() {
            continue;
        }
        abs.sort_by(f64::total_cmp);
        let rms = (abs.iter().map(|s| s * s).sum::<f64>() / abs.len() as f64).sqrt();
        let at = |q: f64| abs[(q * abs.len() as f64) as usize];
        let beyond = abs.iter().filter(|&&s| s > 3.0).count() as f64 / abs.len() as f64;
        let hi = if hi == usize::MAX {
            "".to_string()
        } else {
            hi.to_string()
        };
        println!(
            "{lo:>4}-{hi:<5} {:6} {rms:6.2} {:6.2} {:6.2} {:6.1} %",
            abs.len(),
            at(0.95),
            at(0.99),
            100.0 * beyond
        );
    }
    for k in [0.03, 0.05, 0.08] {
        let within: Vec<bool> = shifts
            .iter()
            .filter(|(c, _)| *c <= 200)
            .map(|&(c, s)| s.abs() <= 1.96 * 0.5f64.hypot(k * c as f64))
            .collect();
        let share = within.iter().filter(|&&w| w).count() as f64 / within.len() as f64;
        println!(
            "K = {k}: {:.1} % of {} shifts within 1.96 sigma",
            100.0 * share,
            within.len()
        );
    }
}
