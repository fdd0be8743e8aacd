//! `fishloc eval --calibrate N`: what a pulse calibration buys (docs/ACCURACY.md, "Learning
//! each speaker's pulse"). Prints figures; asserts nothing.
//!
//! Input: a config, seeds, a rig case and seed set as [`crate::sim::eval`] takes them, SNRs and
//! N. For each seed's rig, N calibration recordings at random positions in the tank (their own
//! noise seeds, 20 dB) are calibrated twice ([`crate::core::calibrate`]): with their positions
//! known, and from their own fixes. Every position of the seed set is then located, at each SNR,
//! with the template, with each calibration, and with the rig's true pulses (each speaker's
//! template through its transducer and the microphone as the simulator renders them: what a
//! perfect calibration would give, the rig's clock error left out).
//! Output: per SNR and locator, [`CalibrationRow`]: the fixes, the coverage of their reported
//! 95 % errors, the fixes wrong and presented as good, and their 3D, horizontal and vertical
//! errors ([`format`]).

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::Config;
use crate::core::arrivals::LocateHints;
use crate::core::calibrate::{calibrate, CalibrationRecording};
use crate::core::geometry::Tank;
use crate::core::pipeline::Locator;
use crate::core::pulse_calibration::{
    PositionSource, PulseCalibration, SpeakerPulse, FORMAT, PULSE_LEAD, PULSE_SAMPLES,
};
use crate::core::setup::Setup;
use crate::core::signal::chirp::Chirp;
use crate::sim::eval::{case_rigs, ErrorStats, FixErrors, FixTally, RigCase, SeedSet};
use crate::sim::rig::RigEffects;
use crate::sim::tank::{Scenario, SimError, TankSimulator};

/// The locators compared, in [`CalibrationRow::locator`]'s order.
pub const LOCATORS: [&str; 4] = [
    "template",
    "calibrated, known positions",
    "calibrated, own fixes",
    "true pulses",
];
/// The calibration recordings' SNR (dB) and first noise seed.
const CALIBRATION_SNR_DB: f64 = 20.0;
const CALIBRATION_NOISE_BASE: u64 = 3_000_000;
/// Calibration positions keep this far (m) from the wall, the floor and the surface.
const CALIBRATION_MARGIN_M: f64 = 0.4;

/// What one SNR and locator of [`evaluate`] gave.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationRow {
    pub snr_db: f64,
    /// Index into [`LOCATORS`].
    pub locator: usize,
    pub tally: FixTally,
    /// Errors of the fixes (m).
    pub errors: Vec<FixErrors>,
}

/// Why a calibration could not be made in [`evaluate`].
#[derive(Debug, thiserror::Error)]
pub enum CalibrationEvalError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("rig {rig_seed}, {source}")]
    Calibrate {
        rig_seed: u64,
        source: crate::core::calibrate::CalibrateError,
    },
}

/// Every position of `seed_set` for `seeds` rigs of `case`, at each of `snr_db`, located with
/// the template and with each rig's calibrations from `recordings` recordings (module doc).
pub fn evaluate(
    config: &Config,
    seeds: u64,
    case: &RigCase,
    seed_set: SeedSet,
    snr_db: &[f64],
    recordings: usize,
) -> Result<Vec<CalibrationRow>, CalibrationEvalError> {
    let setup = config.setup();
    let hints = LocateHints::from_setup(&setup);
    let mut rows: Vec<CalibrationRow> = snr_db
        .iter()
        .flat_map(|&snr_db| {
            (0..LOCATORS.len()).map(move |locator| CalibrationRow {
                snr_db,
                locator,
                tally: FixTally::default(),
                errors: Vec::new(),
            })
        })
        .collect();
    let mut samples = Vec::new();
    let mut template = Locator::new(&setup);
    for (seed, rig) in (0..seeds).zip(case_rigs(config, seeds, case, seed_set)) {
        let rig_seed = seed_set.rig_seed(seed);
        let truth = true_pulses(&setup, &rig);
        let sim = TankSimulator::with_rig(&setup, rig);
        let mut rng = ChaCha8Rng::seed_from_u64(rig_seed ^ 0xca1b);
        let mut rendered = Vec::with_capacity(recordings);
        let mut positions = Vec::with_capacity(recordings);
        for r in 0..recordings {
            let position = random_position(&config.tank, &mut rng);
            let mut scenario = Scenario::at(position);
            scenario.snr_db = CALIBRATION_SNR_DB;
            scenario.seed = CALIBRATION_NOISE_BASE + rig_seed * 1000 + r as u64;
            scenario.clock_offset_s = ((scenario.seed * 7919) % 101) as f64 / 1000.0 - 0.05;
            sim.render(&scenario, &mut samples)?;
            rendered.push(samples.clone());
            positions.push(position);
        }
        let mut calibrated = Vec::with_capacity(3);
        for known in [true, false] {
            let inputs: Vec<CalibrationRecording> = rendered
                .iter()
                .zip(&positions)
                .map(|(s, &p)| CalibrationRecording {
                    samples: s,
                    known_position_m: known.then_some(p),
                    capture: None,
                })
                .collect();
            let (calibration, _) = calibrate(&setup, &inputs, &hints)
                .map_err(|(source, _)| CalibrationEvalError::Calibrate { rig_seed, source })?;
            let mut with = setup.clone();
            with.chirp.calibration = format!("rig{rig_seed}-{}.toml", if known { "known" } else { "fixes" });
            with.chirp.pulses = Some(Arc::new(calibration));
            calibrated.push(Locator::new(&with));
        }
        let mut with = setup.clone();
        with.chirp.calibration = format!("rig{rig_seed}-true.toml");
        with.chirp.pulses = Some(Arc::new(truth));
        calibrated.push(Locator::new(&with));
        for (i, &p) in seed_set.positions(seed).iter().enumerate() {
            for (s, &snr) in snr_db.iter().enumerate() {
                let tag = seed_set.noise_base() + seed * 1000 + i as u64;
                let mut scenario = Scenario::at(p);
                scenario.snr_db = snr;
                scenario.seed = tag;
                scenario.clock_offset_s = ((tag * 7919) % 101) as f64 / 1000.0 - 0.05;
                sim.render(&scenario, &mut samples)?;
                let locators = std::iter::once(&mut template).chain(calibrated.iter_mut());
                for (l, locator) in locators.enumerate() {
                    let row = &mut rows[s * LOCATORS.len() + l];
                    let out = locator.locate(&samples, &hints);
                    if let Some(fix) = row.tally.count(&out, p) {
                        row.errors.push(fix.errors);
                    }
                }
            }
        }
    }
    Ok(rows)
}

/// What a perfect calibration of `rig` would hold: each speaker's template through its
/// transducer and the microphone, as the simulator renders it (the rig's clock error and its
/// room are not in it), scaled to the template's energy.
fn true_pulses(setup: &Setup, rig: &RigEffects) -> PulseCalibration {
    let template = Chirp::localization(setup);
    let energy = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>();
    let template_energy = energy(&template.samples().iter().map(|&v| f64::from(v)).collect::<Vec<_>>());
    let speaker = setup
        .speakers
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let mut x: Vec<f64> = template.samples().iter().map(|&v| f64::from(v)).collect();
            x.resize(PULSE_SAMPLES - PULSE_LEAD, 0.0);
            if let Some(response) = rig.speaker(k) {
                response.chain(setup.fs()).apply(&mut x);
            }
            if let Some(mic) = &rig.mic {
                mic.chain(setup.fs()).apply(&mut x);
            }
            let scale = (template_energy / energy(&x)).sqrt();
            let mut pulse = vec![0.0f32; PULSE_LEAD];
            pulse.extend(x.iter().map(|v| (v * scale) as f32));
            SpeakerPulse {
                name: s.name.clone(),
                chirps: 0,
                pulse,
            }
        })
        .collect();
    PulseCalibration {
        format: FORMAT.into(),
        sample_rate_hz: setup.sample_rate_hz,
        positions: PositionSource::Known,
        recordings: 0,
        lead_samples: PULSE_LEAD,
        speaker,
    }
}

/// A position drawn uniformly inside `tank`, [`CALIBRATION_MARGIN_M`] from its boundaries.
fn random_position(tank: &Tank, rng: &mut ChaCha8Rng) -> [f64; 3] {
    let (half_x, half_y) = match tank {
        Tank::Cylinder { radius_m, .. } => (*radius_m, *radius_m),
        Tank::Box { size_m, .. } => (size_m[0] / 2.0, size_m[1] / 2.0),
    };
    // A tank too small for the margin has only its centre.
    for _ in 0..10_000 {
        let p = [
            rng.gen_range(-half_x..half_x),
            rng.gen_range(-half_y..half_y),
            rng.gen_range(0.0..tank.depth_m()),
        ];
        if tank.contains_with_margin(p, -CALIBRATION_MARGIN_M) {
            return p;
        }
    }
    [0.0, 0.0, tank.depth_m() / 2.0]
}

/// A line naming the case, then one per SNR and locator.
pub fn format(case: &RigCase, seed_set: SeedSet, recordings: usize, rows: &[CalibrationRow]) -> String {
    let mut out = format!(
        "effects: {}, seed set {}, each rig calibrated from {recordings} recordings at random positions ({CALIBRATION_SNR_DB} dB)\n\
         snr_db locator: recordings fixes in_h95 in_v95 wrong_and_good 3D median/p95/max (m) XY median Z median\n",
        case.name(),
        seed_set.name()
    );
    for r in rows {
        let stat = |pick: fn(&FixErrors) -> f64| ErrorStats::of(&mut r.errors.iter().map(pick).collect::<Vec<_>>());
        let three = stat(|e| e.error_3d).map_or("-".to_string(), |s| {
            format!("{:.4} / {:.4} / {:.4}", s.median, s.p95, s.max)
        });
        let median = |s: Option<ErrorStats>| s.map_or("-".to_string(), |s| format!("{:.4}", s.median));
        let t = &r.tally;
        let pct = |n: usize| 100.0 * n as f64 / t.fixes.max(1) as f64;
        out += &format!(
            "{} {}: {} {} {:.1}% {:.1}% {} {} {} {}\n",
            r.snr_db,
            LOCATORS[r.locator],
            t.recordings,
            t.fixes,
            pct(t.inside_horizontal_95),
            pct(t.inside_vertical_95),
            t.wrong_and_good,
            three,
            median(stat(|e| e.horizontal)),
            median(stat(|e| e.vertical)),
        );
    }
    out
}
