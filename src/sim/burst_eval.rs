//! `fishloc eval --commands N`: the command burst measured on the simulated tank.
//!
//! Input: the configuration (its `[commands.burst]`), seeds, and N windows for the false-command
//! run. Output: [`PacketErrors`] per SNR: bursts of random frames to random robots, played after
//! the sequence in the tank with multipath and every rig effect of [`crate::sim::rig`] (drawn per
//! seed), located with the real [`Locator`] and demodulated from that fix as the daemon does;
//! and [`FalseCommands`] per kind of window without a burst for robot 0 (white noise, clicks,
//! periodic interference, bursts for other robots): how many the detector heard, how many passed
//! the CRC, how many robot 0 would have obeyed.
//!
//! SNR is eval-dev's: the farthest speaker's direct-path chirp power over the broadband noise,
//! before correlation (the simulator's own `snr_db` is the mean over the speakers, converted here).

use std::f64::consts::TAU;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::config::{Config, Setup};
use crate::core::arrivals::LocateHints;
use crate::core::burst::demodulator::{BurstReceiver, HeardBurst};
use crate::core::burst::frame::{Address, BurstCommand, Frame, MAX_ROBOT_ID};
use crate::core::burst::{modulation, BurstLayout, BURST_S};
use crate::core::geometry::distance;
use crate::core::pipeline::Locator;
use crate::core::signal::chirp::Chirp;
use crate::sim::eval::{paper_positions, SeedSet};
use crate::sim::rig::{Effect, RigEffects};
use crate::sim::tank::{Emission, Scenario, SimError, TankSimulator};

/// The SNRs of the packet-error table (dB, eval-dev's definition).
pub const SNRS_DB: [f64; 9] = [0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 10.0, 20.0, 30.0];
/// Where a seed set's rigs, frames and noise start (the unit tests use seeds below 1000). The
/// first measurement reported 50 000 on; its losses were then examined to design the symbol
/// correction, so those seeds became the tuning set and the report set moved to fresh ones.
pub fn seed_base(set: SeedSet) -> Result<u64, String> {
    match set {
        SeedSet::Tuning => Ok(50_000),
        SeedSet::Report => Ok(60_000),
        SeedSet::Paper => Err("eval --commands draws its own rigs and frames: --seed-set tuning or report".into()),
    }
}
/// The robot whose false commands are counted.
const LISTENER: u8 = 0;

/// One SNR's bursts.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PacketErrors {
    pub snr_db: f64,
    pub bursts: usize,
    /// Windows without a fix: no burst is searched for (not counted below).
    pub no_fix: usize,
    /// Decoded with the CRC good and the frame as sent.
    pub received: usize,
    /// ... of them, with one symbol corrected.
    pub corrected: usize,
    /// Not heard (median margin below the threshold).
    pub missed: usize,
    /// Heard, CRC bad.
    pub crc_bad: usize,
    /// Heard, CRC good, frame not as sent: a wrong command.
    pub wrong: usize,
}

impl PacketErrors {
    /// Packet error rate over the windows with a fix.
    pub fn error_rate(&self) -> f64 {
        let searched = self.bursts - self.no_fix;
        1.0 - self.received as f64 / searched.max(1) as f64
    }
}

/// One kind of window without a burst for [`LISTENER`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FalseCommands {
    pub kind: &'static str,
    pub windows: usize,
    /// The detector heard a burst.
    pub heard: usize,
    /// ... whose CRC held.
    pub crc_good: usize,
    /// ... addressed to the listener or all: a false command.
    pub acted: usize,
}

fn random_frame(rng: &mut ChaCha8Rng, address: Address) -> Frame {
    Frame {
        address,
        command: BurstCommand::ALL[rng.gen_range(0..BurstCommand::ALL.len())],
        parameter: rng.gen_range(0..16),
        period: rng.gen_range(0..8),
    }
}

/// The simulator's `snr_db` that puts the farthest speaker's direct path at `farthest_db`.
fn scenario_snr_db(config: &Config, receiver: [f64; 3], farthest_db: f64) -> f64 {
    let gains: Vec<f64> = config
        .speakers
        .iter()
        .map(|s| distance(receiver, s.position_m).powi(-2))
        .collect();
    let mean = gains.iter().sum::<f64>() / gains.len() as f64;
    let weakest = gains.iter().copied().fold(f64::INFINITY, f64::min);
    farthest_db - 10.0 * (weakest / mean).log10()
}

/// The burst carrying `frame`, played by `commands.speaker` at `commands.burst.at_s`.
pub fn burst_emission(setup: &Setup, frame: &Frame) -> Emission {
    let layout = BurstLayout::new(setup);
    let samples = modulation::waveform(&layout, frame.encode());
    Emission {
        chirp: Arc::new(
            Chirp::from_samples(&samples, layout.fs, layout.start_hz, layout.end_hz).expect("a burst is not silent"),
        ),
        speaker: setup.commands.speaker,
        at_s: layout.at_s,
        amplitude: 1.0,
    }
}

/// Bursts to random robots at each SNR: `seeds` per paper position, each seed (from `base`,
/// [`seed_base`]) its own rig.
pub fn packet_errors(config: &Config, snrs_db: &[f64], seeds: u64, base: u64) -> Result<Vec<PacketErrors>, SimError> {
    let setup = config.setup();
    let mut locator = Locator::new(&setup);
    let mut receiver = BurstReceiver::new(&setup);
    let hints = LocateHints::from_setup(&setup);
    let mut samples = Vec::new();
    let mut rows = Vec::new();
    for &snr_db in snrs_db {
        let mut row = PacketErrors {
            snr_db,
            ..PacketErrors::default()
        };
        for seed in base..base + seeds {
            let rig = RigEffects::draw(&Effect::ALL, seed, config.speakers.len(), &setup.tank);
            let simulator = TankSimulator::with_rig(&setup, rig);
            for (i, &at) in paper_positions().iter().enumerate() {
                let mut rng = ChaCha8Rng::seed_from_u64(seed * 100 + i as u64);
                let address = Address::Robot(rng.gen_range(0..=MAX_ROBOT_ID));
                let sent = random_frame(&mut rng, address);
                let scenario = Scenario {
                    snr_db: scenario_snr_db(config, at, snr_db),
                    seed: seed * 100 + i as u64,
                    clock_offset_s: rng.gen_range(-0.02..0.02),
                    extra: vec![burst_emission(&setup, &sent)],
                    ..Scenario::at(at)
                };
                simulator.render(&scenario, &mut samples)?;
                let outcome = locator.locate(&samples, &hints);
                row.bursts += 1;
                if outcome.verdict.fix().is_none() {
                    row.no_fix += 1;
                    continue;
                }
                match receiver.hear(&samples, &outcome, 0.0).heard() {
                    None => row.missed += 1,
                    Some(h) => match h.frame {
                        Ok(frame) if frame == sent => {
                            row.received += 1;
                            row.corrected += usize::from(h.corrected_symbol.is_some());
                        }
                        Ok(_) => row.wrong += 1,
                        Err(_) => row.crc_bad += 1,
                    },
                }
            }
        }
        rows.push(row);
    }
    Ok(rows)
}

/// `windows` windows of each synthetic kind (noise, clicks, periodic interference) and
/// `other_bursts` tank windows with bursts for robots other than [`LISTENER`], seeded from `base`.
pub fn false_commands(
    config: &Config,
    windows: usize,
    other_bursts: usize,
    base: u64,
) -> Result<Vec<FalseCommands>, SimError> {
    let setup = config.setup();
    let mut receiver = BurstReceiver::new(&setup);
    let fs = setup.fs();
    let start_s = setup.capture.pre_roll_s;
    let first = ((start_s + setup.commands.burst.at_s - 0.01) * fs) as usize;
    let last = (((start_s + setup.commands.burst.at_s + BURST_S + 0.03) * fs) as usize).min(setup.window_samples());
    let mut samples = vec![0.0f32; setup.window_samples()];
    let mut rows = Vec::new();
    let count = |kind: &'static str, heard: Option<HeardBurst>, row: &mut Option<FalseCommands>| {
        let r = row.get_or_insert(FalseCommands {
            kind,
            ..FalseCommands::default()
        });
        r.windows += 1;
        if let Some(h) = heard {
            r.heard += 1;
            r.crc_good += usize::from(h.frame.is_ok());
            r.acted += usize::from(h.for_robot(LISTENER).is_some());
        }
    };
    for kind in ["white noise", "clicks", "periodic interference"] {
        let mut row = None;
        let mut rng = ChaCha8Rng::seed_from_u64(base + rows.len() as u64);
        for _ in 0..windows {
            for v in &mut samples[first..last] {
                *v = StandardNormal.sample(&mut rng);
            }
            match kind {
                "clicks" => {
                    for _ in 0..rng.gen_range(1..40) {
                        let at = rng.gen_range(first..last - 200);
                        let (amplitude, decay) = (rng.gen_range(10.0..1000.0), rng.gen_range(0.5..0.99));
                        let mut a: f32 = amplitude;
                        for v in &mut samples[at..at + 200] {
                            *v += a;
                            a *= -decay;
                        }
                    }
                }
                "periodic interference" => {
                    let tones = rng.gen_range(1..4);
                    for _ in 0..tones {
                        let (hz, amplitude, phase) = (
                            rng.gen_range(setup.commands.burst.start_hz - 500.0..setup.commands.burst.end_hz + 500.0),
                            10f64.powf(rng.gen_range(-1.0..2.0)),
                            rng.gen_range(0.0..TAU),
                        );
                        // Pulsed at a random rate, as a pump or a sonar would be.
                        let (period, duty) = (rng.gen_range(200..20_000), rng.gen_range(0.1..1.0));
                        for (n, v) in samples[first..last].iter_mut().enumerate() {
                            if (n % period) as f64 <= duty * period as f64 {
                                *v += (amplitude * (TAU * hz * n as f64 / fs + phase).sin()) as f32;
                            }
                        }
                    }
                }
                _ => {}
            }
            let flight_s = rng.gen_range(0.0005..0.007);
            let heard = receiver.heard(&samples, start_s, flight_s, 0.0);
            count(kind, heard, &mut row);
        }
        rows.extend(row);
    }
    let mut locator = Locator::new(&setup);
    let hints = LocateHints::from_setup(&setup);
    let mut row = None;
    let mut rendered = Vec::new();
    let positions = paper_positions();
    for k in 0..other_bursts as u64 {
        let seed = base + 10_000 + k;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let rig = RigEffects::draw(&Effect::ALL, seed, config.speakers.len(), &setup.tank);
        let at = positions[k as usize % positions.len()];
        let address = Address::Robot(rng.gen_range(1..=MAX_ROBOT_ID));
        let sent = random_frame(&mut rng, address);
        let scenario = Scenario {
            snr_db: scenario_snr_db(config, at, rng.gen_range(0.0..30.0)),
            seed,
            extra: vec![burst_emission(&setup, &sent)],
            ..Scenario::at(at)
        };
        TankSimulator::with_rig(&setup, rig).render(&scenario, &mut rendered)?;
        let outcome = locator.locate(&rendered, &hints);
        count(
            "bursts for other robots",
            receiver.hear(&rendered, &outcome, 0.0).heard(),
            &mut row,
        );
    }
    rows.extend(row);
    Ok(rows)
}

/// The two tables as docs/COMMANDS.md records them.
pub fn format_tables(packets: &[PacketErrors], false_commands: &[FalseCommands]) -> String {
    let mut out = String::from(
        "| SNR (dB) | bursts | no fix | received | of them corrected | missed | CRC bad | wrong | packet error rate |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in packets {
        out += &format!(
            "| {:.0} | {} | {} | {} | {} | {} | {} | {} | {:.2} % |\n",
            r.snr_db,
            r.bursts,
            r.no_fix,
            r.received,
            r.corrected,
            r.missed,
            r.crc_bad,
            r.wrong,
            100.0 * r.error_rate()
        );
    }
    out += "\n| windows | count | burst heard | CRC good | obeyed by robot 0 |\n|---|---|---|---|---|\n";
    for r in false_commands {
        out += &format!(
            "| {} | {} | {} | {} | {} |\n",
            r.kind, r.windows, r.heard, r.crc_good, r.acted
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_run_receives_its_bursts_and_obeys_no_false_one() {
        let config = Config::default();
        let base = seed_base(SeedSet::Tuning).unwrap();
        let rows = packet_errors(&config, &[10.0], 1, base).unwrap();
        let r = rows[0];
        assert_eq!(r.bursts, paper_positions().len());
        assert_eq!(r.wrong, 0, "{r:?}");
        assert!(
            r.received >= r.bursts - r.no_fix - 1 && r.no_fix < r.bursts / 2,
            "{r:?}"
        );
        let false_rows = false_commands(&config, 20, 3, base).unwrap();
        assert_eq!(false_rows.len(), 4);
        assert!(false_rows.iter().all(|r| r.acted == 0), "{false_rows:?}");
        assert_eq!(false_rows[3].windows, 3);
        assert!(format_tables(&rows, &false_rows).contains(&format!("| 10 | {} |", r.bursts)));
    }
}
