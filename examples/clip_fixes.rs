//! What clipped recordings give through `Locator::locate_capture` (docs/ACCURACY.md, "Clipped
//! chirps used"): each simulated recording (30 dB, `SEEDS` seeds of seed set `SET`'s positions,
//! rig case `CASE`) scaled by gains 1-1000 and clamped at full scale; per gain the fixes, how many
//! of them rest on a clipped chirp, the coverage of the reported 95 % errors, the fixes wrong and
//! presented as good (`eval`'s judge) and the refusals by reason. `FIVE=1` adds a fifth speaker;
//! a fourth argument lists each wrong-and-good fix and each fix with a speaker excluded.
//!
//! `cargo run --release --example clip_fixes -- SEEDS CASE SET [list]`
use fishloc::config::Config;
use fishloc::core::arrivals::LocateHints;
use fishloc::core::capture::{self, ChannelChoice};
use fishloc::core::pipeline::Locator;
use fishloc::sim::eval::{is_wrong_and_good, FixErrors, RigCase, SeedSet};
use fishloc::sim::tank::{Scenario, TankSimulator};
use std::collections::BTreeMap;

/// One gain's counts.
#[derive(Default)]
struct Row {
    recordings: usize,
    fixes: usize,
    inside_h95: usize,
    inside_v95: usize,
    wrong_and_good: usize,
    refusals: BTreeMap<String, usize>,
    with_clipped: usize,
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: clip_fixes SEEDS CASE SET [list]";
    let seeds: u64 = args.get(1).and_then(|s| s.parse().ok()).expect(usage);
    let case = RigCase::parse_list(args.get(2).expect(usage)).expect(usage).remove(0);
    let set = SeedSet::parse(args.get(3).expect(usage)).expect(usage);
    let mut config = Config::default();
    if std::env::var("FIVE").is_ok() {
        let mut fifth = config.speakers[3].clone();
        fifth.name = "S5".into();
        fifth.position_m = [-3.0, 1.5, 0.6];
        config.speakers.push(fifth);
        config.commands.at_s = 1.4;
    }
    let setup = config.setup();
    let hints = LocateHints::from_setup(&setup);
    let mut locator = Locator::new(&setup);
    let gains = [1.0f32, 1.5, 2.2, 3.0, 4.0, 6.0, 10.0, 20.0, 40.0, 1000.0];
    let mut clean = Vec::new();
    let mut mono = Vec::new();
    let mut table: BTreeMap<u32, Row> = BTreeMap::new();
    for seed in 0..seeds {
        let rig = case.rig(set.rig_seed(seed), &config);
        let sim = TankSimulator::with_rig(&setup, rig);
        for (i, &p) in set.positions(seed).iter().enumerate() {
            let mut sc = Scenario::at(p);
            sc.snr_db = 30.0;
            sc.seed = set.noise_base() + seed * 1000 + i as u64;
            sc.clock_offset_s = ((sc.seed * 7919) % 101) as f64 / 1000.0 - 0.05;
            sim.render(&sc, &mut clean).unwrap();
            for &g in &gains {
                let x: Vec<f32> = clean.iter().map(|v| (v * g).clamp(-1.0, 1.0)).collect();
                let info = capture::to_mono(&x, 1, ChannelChoice::Index(0), &mut mono).unwrap();
                let out = locator.locate_capture(&mono, &info, &hints);
                let e = table.entry((g * 10.0) as u32).or_default();
                e.recordings += 1;
                let nclip = out.speakers.iter().filter(|o| o.clipped_samples > 0).count();
                if let Some(s) = out.verdict.fix() {
                    e.fixes += 1;
                    let fe = FixErrors::between(s.position_m, p);
                    e.inside_h95 += usize::from(fe.horizontal <= s.error.horizontal_95_m);
                    e.inside_v95 += usize::from(fe.vertical <= s.error.vertical_95_m);
                    if is_wrong_and_good(&fe, s.error.horizontal_95_m, s.error.vertical_95_m) {
                        e.wrong_and_good += 1;
                        if args.len() > 4 {
                            println!(
                                "WRONG g={g} seed={seed} i={i} err={:.3} h95={:.3} v95={:.3} clip={:?}",
                                fe.error_3d,
                                s.error.horizontal_95_m,
                                s.error.vertical_95_m,
                                out.speakers.iter().map(|o| o.clipped_samples).collect::<Vec<_>>()
                            );
                        }
                    }
                    if nclip > 0 {
                        e.with_clipped += 1;
                    }
                    if s.excluded.is_some() && args.len() > 4 {
                        println!(
                            "EXCLUDED g={g} seed={seed} i={i} err={:.3} h95={:.3} v95={:.3} wrong_good={}",
                            fe.error_3d,
                            s.error.horizontal_95_m,
                            s.error.vertical_95_m,
                            is_wrong_and_good(&fe, s.error.horizontal_95_m, s.error.vertical_95_m)
                        );
                    }
                } else {
                    *e.refusals
                        .entry(out.verdict.reason_code().unwrap_or("?").to_string())
                        .or_default() += 1;
                }
            }
        }
    }
    println!("gain recordings fixes fixes_with_clipped_chirp inside_h95 inside_v95 wrong_and_good refusals");
    for (g, e) in &table {
        println!(
            "x{} {} {} {} {} {} {} {:?}",
            *g as f32 / 10.0,
            e.recordings,
            e.fixes,
            e.with_clipped,
            e.inside_h95,
            e.inside_v95,
            e.wrong_and_good,
            e.refusals
        );
    }
}
