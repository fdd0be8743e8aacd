//! Pulse calibration: recordings of one rig → each speaker's received pulse.
//!
//! Input: per speaker, chirps from recordings of one rig, each with the delays (fractional
//! recording samples) of the paths the refinement fitted to it, the direct path first, referred
//! to the position the recording was made at (known, or its own fix). Output: a
//! [`PulseCalibration`]: for each speaker the pulse that arrives (the transmitted template through
//! that speaker, the water, the housing and the microphone), which the refinement then fits in
//! place of the template ([`crate::core::pipeline::Locator`]).
//!
//! Why: a transducer's resonance and roll-offs reshape the chirp. Fitted with the transmitted
//! template, a chirp's paths trade energy to mimic the reshaped pulse, and the direct path moves
//! by a fraction of a sample that depends on the multipath, so on the position (the simulator's
//! speaker and microphone responses cost 5–9 cm of median error each, docs/ACCURACY.md). A pulse
//! learnt over many positions of one rig sees that rig's response coherently and each position's
//! reverberation and unmodelled echoes as noise.
//!
//! # The estimate
//! Each chirp c is a segment of [`SEGMENT_SAMPLES`] from [`SEGMENT_LEAD`] before its direct path.
//! For positive frequencies the model is X_c(f) = P(f)·Σ_j α_cj·e^{−iωτ_cj} (the refinement's
//! model with the pulse P in place of the template's spectrum T): τ the paths' delays as given
//! (the caller's: [`crate::core::calibrate`] puts them where a position predicts), α free complex
//! amplitudes. Alternating least squares: the amplitudes of every chirp given P (a K×K solve per
//! chirp), then P bin by bin over the chirps given the amplitudes, with a ridge towards T;
//! [`ROUNDS`] rounds from a starting pulse (T, or a previous estimate). Each P is scaled to T's
//! energy in the band and its mean phase against T taken out (both trade with the amplitudes),
//! then cut in time to [`PULSE_SAMPLES`] from [`PULSE_LEAD`] before its origin, a lead common to
//! every speaker, so that a speaker heard a little earlier than the others keeps its onset (the
//! locator adds the lead back to every arrival).
//!
//! The rounds learn the shape well (a normalised correlation of 0.99 with the simulator's true
//! pulse) but hardly move a pulse's delay from where they start: where a reflection lies within
//! a few samples of the direct path, the two complex amplitudes together mimic a pulse a sample
//! early or late, so the least squares are nearly flat along the delay. Starting from the
//! template, the simulator's pulses came out 1-2 samples early, differently per speaker.
//! [`crate::core::calibrate`] therefore settles each pulse's delay apart, from known positions.
//!
//! Nothing here is on the per-cycle path: a calibration is made offline by `fishloc calibrate`.

use std::f64::consts::TAU;

use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;
use rustfft::{Fft, FftPlanner};

/// The calibration file's format name, its first key.
pub const FORMAT: &str = "fishloc-pulse-calibration-1";
/// Samples of one chirp's segment: the template (480), the reflections the refinement fits
/// (up to 260 samples after the direct path), a transducer's ringing, and the lead.
pub const SEGMENT_SAMPLES: usize = 1024;
/// Samples of each segment before its direct path: room for a speaker heard early.
pub const SEGMENT_LEAD: usize = 48;
/// Samples of a learnt pulse: the template and some 3 ms of ringing.
pub const PULSE_SAMPLES: usize = 640;
/// Longest pulse a calibration file may hold, and shortest.
pub const MAX_PULSE_SAMPLES: usize = 4096;
pub const MIN_PULSE_SAMPLES: usize = 32;
/// Alternating rounds (amplitudes, then the pulse): from the template the pulses' delays had
/// settled by 40 (a 200-round run moved them by under 0.05 samples).
const ROUNDS: usize = 40;
/// Ridge towards the template, relative to the mean weight a bin gets from the chirps: keeps
/// a bin few chirps inform near the template.
const RIDGE: f64 = 0.05;
/// Bins where the template's power is at least this share of its peak (-25 dB) are estimated;
/// outside them the pulse is the template times the response at the nearest estimated bin. The
/// refinement weighs 2-11 kHz flat, so the pulse's skirts matter: on the tuning set
/// (`fishloc eval --calibrate 12 --effects speaker --seeds 4 --seed-set tuning`) 5 % (-13 dB)
/// gave 40 dB medians of 2.7 cm, 0.3-0.1 % 2.0-2.1 cm, 0.03 % 2.5 cm.
const SUPPORT_SHARE: f64 = 0.003;
/// Samples each pulse keeps before its origin: a speaker heard up to this much earlier than
/// the rig's mean (a third of a metre) keeps its onset.
pub const PULSE_LEAD: usize = 16;
/// Samples tapered at the end of a pulse (raised cosine).
const TAIL_TAPER: usize = 32;

/// Where the positions a calibration was learnt at came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PositionSource {
    /// Measured positions: each speaker's own delay is learnt with its pulse.
    Known,
    /// Each recording's own fix: only the pulses' shapes are learnt.
    Fixes,
}

/// One speaker's learnt pulse.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeakerPulse {
    /// The configured speaker's name.
    pub name: String,
    /// Chirps it was learnt from.
    pub chirps: usize,
    /// The pulse at the configured sample rate, its origin [`PulseCalibration::lead_samples`]
    /// in, scaled to the template's energy in the band.
    pub pulse: Vec<f32>,
}

/// Every speaker's received pulse for one rig, as `fishloc calibrate` writes it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PulseCalibration {
    /// [`FORMAT`].
    pub format: String,
    pub sample_rate_hz: u32,
    pub positions: PositionSource,
    /// Recordings it was learnt from.
    pub recordings: usize,
    /// Samples each pulse holds before the arrival it times.
    pub lead_samples: usize,
    /// In the configuration's play order.
    pub speaker: Vec<SpeakerPulse>,
}

/// Why a calibration does not fit a configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("format is {found:?}, expected {FORMAT:?}")]
    Format { found: String },
    #[error("made at {found} Hz, the configuration samples at {expected} Hz")]
    SampleRate { found: u32, expected: u32 },
    #[error("holds {found} speakers, the configuration has {expected}")]
    SpeakerCount { found: usize, expected: usize },
    #[error("speaker {index} is {found:?}, the configuration's is {expected:?}: a calibration belongs to one rig's speakers in their play order")]
    SpeakerName {
        index: usize,
        found: String,
        expected: String,
    },
    #[error("speaker {name:?}: its pulse has {samples} samples, not {MIN_PULSE_SAMPLES}..={MAX_PULSE_SAMPLES}")]
    PulseLength { name: String, samples: usize },
    #[error("speaker {name:?}: its pulse holds a value that is not finite, or only zeros")]
    PulseValues { name: String },
    #[error("lead_samples {lead} is not shorter than the shortest pulse ({shortest} samples)")]
    Lead { lead: usize, shortest: usize },
}

impl PulseCalibration {
    /// Checks that the calibration belongs to speakers named `names` (play order) at `fs_hz`.
    pub fn check(&self, fs_hz: u32, names: &[&str]) -> Result<(), CalibrationError> {
        if self.format != FORMAT {
            return Err(CalibrationError::Format {
                found: self.format.clone(),
            });
        }
        if self.sample_rate_hz != fs_hz {
            return Err(CalibrationError::SampleRate {
                found: self.sample_rate_hz,
                expected: fs_hz,
            });
        }
        if self.speaker.len() != names.len() {
            return Err(CalibrationError::SpeakerCount {
                found: self.speaker.len(),
                expected: names.len(),
            });
        }
        for (index, (s, &expected)) in self.speaker.iter().zip(names).enumerate() {
            if s.name != expected {
                return Err(CalibrationError::SpeakerName {
                    index,
                    found: s.name.clone(),
                    expected: expected.to_string(),
                });
            }
            if !(MIN_PULSE_SAMPLES..=MAX_PULSE_SAMPLES).contains(&s.pulse.len()) {
                return Err(CalibrationError::PulseLength {
                    name: s.name.clone(),
                    samples: s.pulse.len(),
                });
            }
            if s.pulse.iter().any(|v| !v.is_finite()) || s.pulse.iter().all(|&v| v == 0.0) {
                return Err(CalibrationError::PulseValues { name: s.name.clone() });
            }
        }
        let shortest = self.speaker.iter().map(|s| s.pulse.len()).min().unwrap_or(0);
        if self.lead_samples >= shortest {
            return Err(CalibrationError::Lead {
                lead: self.lead_samples,
                shortest,
            });
        }
        Ok(())
    }

    /// A short checksum of the pulses and lead (FNV-1a, 64 bits, hex): what a record names, so
    /// that two files of the same name tell apart.
    pub fn checksum(&self) -> String {
        let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for &b in bytes {
                hash ^= u64::from(b);
                hash = hash.wrapping_mul(0x0100_0000_01b3);
            }
        };
        eat(&(self.lead_samples as u64).to_le_bytes());
        for s in &self.speaker {
            eat(s.name.as_bytes());
            for v in &s.pulse {
                eat(&v.to_le_bytes());
            }
        }
        format!("{hash:016x}")
    }
}

/// `pulse` delayed by `samples` (fractional, band-limited: a linear phase on its spectrum),
/// its length kept.
pub fn delayed(pulse: &[f32], samples: f64) -> Vec<f32> {
    let n = (2 * pulse.len()).next_power_of_two();
    let mut planner = FftPlanner::<f64>::new();
    let mut buf: Vec<Complex64> = pulse.iter().map(|&v| Complex64::new(f64::from(v), 0.0)).collect();
    buf.resize(n, Complex64::new(0.0, 0.0));
    planner.plan_fft_forward(n).process(&mut buf);
    for (k, v) in buf.iter_mut().enumerate() {
        let f = if k <= n / 2 { k as f64 } else { k as f64 - n as f64 };
        *v *= Complex64::from_polar(1.0 / n as f64, -TAU * f * samples / n as f64);
    }
    planner.plan_fft_inverse(n).process(&mut buf);
    buf.iter().take(pulse.len()).map(|v| v.re as f32).collect()
}

/// One chirp kept for the estimate.
struct Observation {
    /// The segment's spectrum at the support bins.
    spectrum: Vec<Complex64>,
    /// Path delays after the segment's first sample.
    delays: Vec<f64>,
}

/// Collects chirps of one rig and estimates each speaker's pulse (module doc).
pub struct PulseEstimator {
    /// The template's spectrum at every bin of a segment.
    template: Vec<Complex64>,
    /// Bins estimated (positive frequencies where the template has power).
    support: Vec<usize>,
    forward: std::sync::Arc<dyn Fft<f64>>,
    inverse: std::sync::Arc<dyn Fft<f64>>,
    speakers: Vec<Vec<Observation>>,
    buffer: Vec<Complex64>,
}

impl PulseEstimator {
    /// For `speakers` speakers whose transmitted chirp is `template`.
    pub fn new(template: &[f32], speakers: usize) -> PulseEstimator {
        let n = SEGMENT_SAMPLES;
        let mut planner = FftPlanner::<f64>::new();
        let forward = planner.plan_fft_forward(n);
        let inverse = planner.plan_fft_inverse(n);
        let mut spectrum: Vec<Complex64> = template
            .iter()
            .take(n)
            .map(|&v| Complex64::new(f64::from(v), 0.0))
            .collect();
        spectrum.resize(n, Complex64::new(0.0, 0.0));
        forward.process(&mut spectrum);
        let peak = spectrum[1..n / 2].iter().fold(0.0f64, |m, v| m.max(v.norm_sqr()));
        let support = (1..n / 2)
            .filter(|&k| spectrum[k].norm_sqr() >= SUPPORT_SHARE * peak)
            .collect();
        PulseEstimator {
            template: spectrum,
            support,
            forward,
            inverse,
            speakers: (0..speakers).map(|_| Vec::new()).collect(),
            buffer: vec![Complex64::new(0.0, 0.0); n],
        }
    }

    /// Adds speaker `speaker`'s chirp in `x` with its paths at `delays` (fractional samples of
    /// `x`, the direct path first). Returns false, keeping nothing, when the segment does not
    /// lie inside `x`, the delays are not finite, or the speaker is not one of this estimator's.
    pub fn add(&mut self, speaker: usize, x: &[f32], delays: &[f64]) -> bool {
        let Some(&direct) = delays.first() else {
            return false;
        };
        if speaker >= self.speakers.len() || delays.iter().any(|d| !d.is_finite()) || !direct.is_finite() {
            return false;
        }
        let start = direct.floor() - SEGMENT_LEAD as f64;
        if start < 0.0 || start + SEGMENT_SAMPLES as f64 > x.len() as f64 {
            return false;
        }
        let start_index = start as usize;
        for (slot, &v) in self
            .buffer
            .iter_mut()
            .zip(&x[start_index..start_index + SEGMENT_SAMPLES])
        {
            *slot = Complex64::new(f64::from(v), 0.0);
        }
        self.forward.process(&mut self.buffer);
        let spectrum = self.support.iter().map(|&k| self.buffer[k]).collect();
        self.speakers[speaker].push(Observation {
            spectrum,
            delays: delays.iter().map(|d| d - start).collect(),
        });
        true
    }

    /// Chirps added for each speaker.
    pub fn chirps(&self) -> Vec<usize> {
        self.speakers.iter().map(Vec::len).collect()
    }

    /// Each speaker's pulse, [`PULSE_LEAD`] samples before its origin, or `None` when a speaker
    /// has no chirp.
    /// `start`, when given, holds each speaker's pulse to start the rounds from (a previous
    /// calibration's, [`PULSE_LEAD`] before its origin); otherwise they start from the template.
    pub fn estimate(&mut self, start: Option<&[Vec<f32>]>) -> Option<Vec<Vec<f32>>> {
        if self.speakers.iter().any(Vec::is_empty) {
            return None;
        }
        let spectra: Vec<Vec<Complex64>> = (0..self.speakers.len())
            .map(|s| {
                let first = match start.and_then(|p| p.get(s)) {
                    Some(pulse) => self.spectrum_of(pulse),
                    None => self.support.iter().map(|&k| self.template[k]).collect(),
                };
                self.speaker_spectrum(s, first)
            })
            .collect();
        let responses: Vec<Vec<f64>> = spectra.iter().map(|p| self.impulse_response(p)).collect();
        let lead = PULSE_LEAD;
        let pulses = responses
            .iter()
            .map(|r| {
                let mut pulse: Vec<f32> = (0..PULSE_SAMPLES)
                    .map(|i| r[(i + SEGMENT_SAMPLES - lead) % SEGMENT_SAMPLES] as f32)
                    .collect();
                for (i, v) in pulse.iter_mut().rev().take(TAIL_TAPER).enumerate() {
                    *v *= (0.5 - 0.5 * (std::f64::consts::PI * i as f64 / TAIL_TAPER as f64).cos()) as f32;
                }
                pulse
            })
            .collect();
        Some(pulses)
    }

    /// Speaker `s`'s pulse spectrum at every bin of a segment (positive frequencies).
    /// The support bins of `pulse` (its origin [`PULSE_LEAD`] in) referred to its origin.
    fn spectrum_of(&mut self, pulse: &[f32]) -> Vec<Complex64> {
        let n = SEGMENT_SAMPLES;
        self.buffer.fill(Complex64::new(0.0, 0.0));
        for (i, &v) in pulse.iter().enumerate().take(n) {
            self.buffer[(i + n - PULSE_LEAD) % n] = Complex64::new(f64::from(v), 0.0);
        }
        self.forward.process(&mut self.buffer);
        self.support.iter().map(|&k| self.buffer[k]).collect()
    }

    fn speaker_spectrum(&self, s: usize, first: Vec<Complex64>) -> Vec<Complex64> {
        let observations = &self.speakers[s];
        let bins = self.support.len();
        let template: Vec<Complex64> = self.support.iter().map(|&k| self.template[k]).collect();
        let mut pulse = first;
        let omega: Vec<f64> = self
            .support
            .iter()
            .map(|&k| TAU * k as f64 / SEGMENT_SAMPLES as f64)
            .collect();
        for _ in 0..ROUNDS {
            let mut numerator = vec![Complex64::new(0.0, 0.0); bins];
            let mut weight = vec![0.0f64; bins];
            for o in observations {
                let Some(paths) = path_spectrum(o, &pulse, &omega) else {
                    continue;
                };
                for b in 0..bins {
                    numerator[b] += paths[b].conj() * o.spectrum[b];
                    weight[b] += paths[b].norm_sqr();
                }
            }
            let mean_weight = weight.iter().sum::<f64>() / bins as f64;
            if !(mean_weight > 0.0 && mean_weight.is_finite()) {
                break;
            }
            let ridge = RIDGE * mean_weight;
            for b in 0..bins {
                pulse[b] = (numerator[b] + template[b] * ridge) / (weight[b] + ridge);
            }
            normalise_to(&mut pulse, &template);
        }
        // Outside the support: the template times the response at the nearest estimated bin.
        let mut full = vec![Complex64::new(0.0, 0.0); SEGMENT_SAMPLES];
        for (k, slot) in full.iter_mut().enumerate().take(SEGMENT_SAMPLES / 2).skip(1) {
            let above = self.support.partition_point(|&s| s < k);
            if self.support.get(above) == Some(&k) {
                *slot = pulse[above];
                continue;
            }
            let nearest = match (above.checked_sub(1), self.support.get(above)) {
                (Some(below), Some(&next)) if next - k < k - self.support[below] => above,
                (Some(below), _) => below,
                (None, _) => above,
            };
            *slot = self.template[k] * (pulse[nearest] / template[nearest]);
        }
        full
    }

    /// The real pulse (one segment, circular: index n ≥ 0 at lag n, negative lags at the end)
    /// of a positive-frequency spectrum.
    fn impulse_response(&mut self, spectrum: &[Complex64]) -> Vec<f64> {
        let n = SEGMENT_SAMPLES;
        for k in 0..n {
            self.buffer[k] = match k {
                0 => Complex64::new(0.0, 0.0),
                k if k < n / 2 => spectrum[k],
                k if k > n / 2 => spectrum[n - k].conj(),
                _ => Complex64::new(0.0, 0.0),
            };
        }
        self.inverse.process(&mut self.buffer);
        self.buffer.iter().map(|v| v.re / n as f64).collect()
    }
}

/// Σ_j α_j·e^{−iωτ_j} at each support bin, the amplitudes least squares given `pulse`; `None`
/// when they cannot be solved.
fn path_spectrum(o: &Observation, pulse: &[Complex64], omega: &[f64]) -> Option<Vec<Complex64>> {
    let bins = omega.len();
    let paths = o.delays.len();
    let phasors = DMatrix::from_fn(bins, paths, |b, j| Complex64::from_polar(1.0, -omega[b] * o.delays[j]));
    let design = DMatrix::from_fn(bins, paths, |b, j| pulse[b] * phasors[(b, j)]);
    let mut normal = design.adjoint() * &design;
    let scale = (0..paths).map(|j| normal[(j, j)].re).fold(0.0f64, f64::max);
    for j in 0..paths {
        normal[(j, j)] += Complex64::new(1e-9 * scale, 0.0);
    }
    let rhs = design.adjoint() * DVector::from_column_slice(&o.spectrum);
    let amplitudes = normal.cholesky()?.solve(&rhs);
    let sum = phasors * amplitudes;
    sum.iter().all(|v| v.is_finite()).then(|| sum.iter().copied().collect())
}

/// Scales `pulse` to `template`'s energy and takes out its mean phase against it.
fn normalise_to(pulse: &mut [Complex64], template: &[Complex64]) {
    let energy = |v: &[Complex64]| v.iter().map(|c| c.norm_sqr()).sum::<f64>();
    let (e_pulse, e_template) = (energy(pulse), energy(template));
    let cross: Complex64 = pulse.iter().zip(template).map(|(p, t)| t.conj() * p).sum();
    if !(e_pulse > 0.0 && cross.norm() > 0.0) {
        return;
    }
    let factor = (e_template / e_pulse).sqrt() * cross.conj() / cross.norm();
    for p in pulse.iter_mut() {
        *p *= factor;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use crate::core::signal::chirp::{Chirp, Sweep};

    /// `pulse` at fractional `delay` (band-limited: [`delayed`]), times `amplitude`, added to `out`.
    fn place(pulse: &[f32], delay: f64, amplitude: f64, out: &mut [f32]) {
        let mut padded = pulse.to_vec();
        padded.resize(out.len(), 0.0);
        for (o, v) in out.iter_mut().zip(delayed(&padded, delay)) {
            *o += amplitude as f32 * v;
        }
    }

    /// A two-pole resonance (6.5 kHz, r 0.97) applied to `x`, causal.
    fn resonate(x: &[f32]) -> Vec<f32> {
        let (w, r) = (TAU * 6500.0 / 48_000.0, 0.97f64);
        let (a1, a2) = (-2.0 * r * w.cos(), r * r);
        let mut y = vec![0.0f32; x.len() + 200];
        let (mut y1, mut y2) = (0.0f64, 0.0f64);
        for (i, slot) in y.iter_mut().enumerate() {
            let v = f64::from(x.get(i).copied().unwrap_or(0.0)) * (1.0 - r) - a1 * y1 - a2 * y2;
            *slot = v as f32;
            (y2, y1) = (y1, v);
        }
        y
    }

    /// Chirps through a resonance, each with its own reflections and noise: the pulse learnt
    /// from their true delays correlates with the true pulse far better than the template does,
    /// and a speaker heard 3 samples early keeps that lead in its pulse.
    #[test]
    fn learns_a_resonant_pulse_and_a_speakers_delay() {
        let template = Chirp::sweep(Sweep::Exponential, 4500.0, 8500.0, 0.01, 48_000.0);
        let truth = resonate(template.samples());
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut estimator = PulseEstimator::new(template.samples(), 2);
        for c in 0..24 {
            for speaker in 0..2 {
                let mut x = vec![0.0f32; 4096];
                let direct = 1000.0 + rng.gen_range(0.0..1.0) + c as f64;
                let early = if speaker == 1 { 3.0 } else { 0.0 };
                let delays = [
                    direct,
                    direct + rng.gen_range(4.0..20.0),
                    direct + rng.gen_range(30.0..200.0),
                ];
                for (j, d) in delays.iter().enumerate() {
                    let amplitude = [1.0, -0.9, 0.5][j];
                    place(&truth, d - early, amplitude, &mut x);
                }
                for v in x.iter_mut() {
                    *v += rng.gen_range(-0.01..0.01);
                }
                assert!(estimator.add(speaker, &x, &delays));
            }
        }
        let pulses = estimator.estimate(None).unwrap();
        let lead = PULSE_LEAD;
        // How alike two pulses are, `a` from `lag`, a constant phase between them forgiven (the
        // fitted amplitudes are complex, so it does not move an arrival): |⟨A, B⟩|/(|A||B|) over
        // positive frequencies.
        let correlation = |a: &[f32], b: &[f32], lag: usize| {
            let spectrum = |v: &[f32]| {
                let mut buf: Vec<Complex64> = v.iter().map(|&x| Complex64::new(f64::from(x), 0.0)).collect();
                buf.resize(2048, Complex64::new(0.0, 0.0));
                FftPlanner::<f64>::new().plan_fft_forward(2048).process(&mut buf);
                buf.truncate(1024);
                buf
            };
            let (a, b) = (spectrum(&a[lag..]), spectrum(b));
            let dot: Complex64 = a.iter().zip(&b).map(|(x, y)| x.conj() * y).sum();
            let energy = |v: &[Complex64]| v.iter().map(|x| x.norm_sqr()).sum::<f64>().sqrt();
            dot.norm() / (energy(&a) * energy(&b))
        };
        let template_fit = correlation(&pulses[0], template.samples(), lead);
        let truth_fit = correlation(&pulses[0], &truth, lead);
        assert!(
            truth_fit > 0.97 && truth_fit > template_fit + 0.05,
            "{truth_fit} {template_fit}"
        );
        let early_fit = correlation(&pulses[1], &truth, lead - 3);
        assert!(early_fit > 0.97, "{early_fit}");
    }

    #[test]
    fn a_chirp_outside_its_recording_is_refused() {
        let template = Chirp::sweep(Sweep::Exponential, 4500.0, 8500.0, 0.01, 48_000.0);
        let mut estimator = PulseEstimator::new(template.samples(), 1);
        let x = vec![0.0f32; 2000];
        assert!(!estimator.add(0, &x, &[10.0]));
        assert!(!estimator.add(0, &x, &[1500.0]));
        assert!(!estimator.add(0, &x, &[f64::NAN]));
        assert!(!estimator.add(1, &x, &[500.0]));
        assert!(estimator.add(0, &x, &[500.0]));
        assert_eq!(estimator.chirps(), vec![1]);
    }
}
