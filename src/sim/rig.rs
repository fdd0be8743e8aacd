//! What a real rig adds to the tank the locator models: the receive chain and the room's
//! unknowns, each switchable on its own. [`RigEffects`] is a plain description (filters, echoes,
//! clock error, noise colour, tank mismatch) that [`crate::sim::tank::TankSimulator::with_rig`]
//! renders; [`RigEffects::draw`] makes one rig from a seed, [`Preset`] names the independent
//! review's cases. `RigEffects::default()` adds nothing: the simulator's output is then exactly
//! what it was without a rig.
//!
//! # Where each effect sits in the signal path
//! chirp → speaker response (per speaker, transmitter's 48 kHz) → paths (image model on the
//! *real* tank, plus [`Echo`]es the image model does not know, plus a diffuse reverberation tail
//! per speaker) → sampled by the receiver's clock, which runs `clock_ppm` fast (the band-limited
//! waveform is evaluated at the receiver's sample instants: a true resampling, not a shift) →
//! microphone response → white and pink noise → normalised to the peak.
//!
//! # Ranges drawn
//! - Speaker (a Lubell UW30-class piezo projector, specified 0.1–10 kHz): 2nd-order high-pass at
//!   0.3–3 kHz, a resonance of +3…+10 dB, Q 1.5–4 at 5–8 kHz, 2nd-order low-pass at 7.5–11 kHz
//!   (Q 0.6–1), so peak and upper roll-off both fall inside the 4.5–8.5 kHz chirp band. I found no
//!   published response curve to fit (the vendor gives only the 0.1–10 kHz range); the ranges are
//!   the brief's, and deliberately wide.
//! - Microphone (ICS-43434: flat 60 Hz–20 kHz bare; here in a sealed membrane housing): 2nd-order
//!   high-pass at 50–600 Hz (Q 0.5–1), a resonance of +2…+10 dB, Q 1–4 at 3–11 kHz, 1st-order
//!   low-pass at 8–20 kHz: wider on every side than eval-dev's generator (100–400 Hz, +3…8 dB at
//!   4–9 kHz, 10–16 kHz).
//! - Reverberation: T60 20–80 ms, tail energy −12…−3 dB relative to the direct path's, starting
//!   1–3 ms after the direct arrival.
//! - Scatterers: 2–5 points (pipes along the wall, fittings on the floor), reflection coefficient
//!   −14…−6 dB.
//! - Clock: 20–200 ppm either sign. Pink share of the noise power: 30–80 %. Tank: radius and depth
//!   each 2–6 cm off the configuration, either sign.
//!
//! Filters are RBJ-cookbook biquads designed at the nominal sample rate.

use std::f64::consts::{LN_10, PI, TAU};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::core::geometry::Tank;

/// One second-order section, `y = (b0 x + b1 x1 + b2 x2 - a1 y1 - a2 y2)`, a0 normalised to 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    pub b: [f64; 3],
    pub a: [f64; 2],
}

impl Biquad {
    fn normalised(b: [f64; 3], a: [f64; 3]) -> Biquad {
        Biquad {
            b: [b[0] / a[0], b[1] / a[0], b[2] / a[0]],
            a: [a[1] / a[0], a[2] / a[0]],
        }
    }

    fn omega(fs: f64, f0: f64, q: f64) -> (f64, f64) {
        let w0 = TAU * f0 / fs;
        (w0.cos(), w0.sin() / (2.0 * q))
    }

    /// RBJ high-pass.
    pub fn high_pass(fs: f64, f0: f64, q: f64) -> Biquad {
        let (cos, alpha) = Biquad::omega(fs, f0, q);
        let k = (1.0 + cos) / 2.0;
        Biquad::normalised([k, -2.0 * k, k], [1.0 + alpha, -2.0 * cos, 1.0 - alpha])
    }

    /// RBJ low-pass.
    pub fn low_pass(fs: f64, f0: f64, q: f64) -> Biquad {
        let (cos, alpha) = Biquad::omega(fs, f0, q);
        let k = (1.0 - cos) / 2.0;
        Biquad::normalised([k, 2.0 * k, k], [1.0 + alpha, -2.0 * cos, 1.0 - alpha])
    }

    /// RBJ band-pass with 0 dB at the centre: a pure resonator.
    pub fn resonator(fs: f64, f0: f64, q: f64) -> Biquad {
        let (cos, alpha) = Biquad::omega(fs, f0, q);
        Biquad::normalised([alpha, 0.0, -alpha], [1.0 + alpha, -2.0 * cos, 1.0 - alpha])
    }

    /// RBJ peaking equaliser: `gain_db` at `f0`, 0 dB far from it.
    pub fn peaking(fs: f64, f0: f64, q: f64, gain_db: f64) -> Biquad {
        let (cos, alpha) = Biquad::omega(fs, f0, q);
        let a = 10f64.powf(gain_db / 40.0);
        Biquad::normalised(
            [1.0 + alpha * a, -2.0 * cos, 1.0 - alpha * a],
            [1.0 + alpha / a, -2.0 * cos, 1.0 - alpha / a],
        )
    }

    /// First-order low-pass by the bilinear transform, pre-warped to -3 dB at `f0`.
    pub fn first_order_low_pass(fs: f64, f0: f64) -> Biquad {
        let k = (PI * f0 / fs).tan();
        Biquad::normalised([k, k, 0.0], [1.0 + k, k - 1.0, 0.0])
    }

    /// Magnitude response at `f` (Hz), in dB.
    pub fn response_db(&self, fs: f64, f: f64) -> f64 {
        let w = TAU * f / fs;
        let z1 = (w.cos(), -w.sin());
        let z2 = ((2.0 * w).cos(), -(2.0 * w).sin());
        let num = (
            self.b[0] + self.b[1] * z1.0 + self.b[2] * z2.0,
            self.b[1] * z1.1 + self.b[2] * z2.1,
        );
        let den = (
            1.0 + self.a[0] * z1.0 + self.a[1] * z2.0,
            self.a[0] * z1.1 + self.a[1] * z2.1,
        );
        10.0 * ((num.0 * num.0 + num.1 * num.1) / (den.0 * den.0 + den.1 * den.1)).log10()
    }
}

/// Biquads in series.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FilterChain(pub Vec<Biquad>);

impl FilterChain {
    pub fn response_db(&self, fs: f64, f: f64) -> f64 {
        self.0.iter().map(|b| b.response_db(fs, f)).sum()
    }

    /// Filters `x` in place (direct form I, state starting at rest).
    pub fn apply(&self, x: &mut [f64]) {
        for s in &self.0 {
            let (mut x1, mut x2, mut y1, mut y2) = (0.0, 0.0, 0.0, 0.0);
            for v in x.iter_mut() {
                let y = s.b[0] * *v + s.b[1] * x1 + s.b[2] * x2 - s.a[0] * y1 - s.a[1] * y2;
                x2 = x1;
                x1 = *v;
                y2 = y1;
                y1 = y;
                *v = y;
            }
        }
    }
}

/// A resonance: a peaking boost, or (`gain_db = None`) a pure resonator that passes only its
/// neighbourhood (the review's "6.5 kHz Q 2.5 resonance").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resonance {
    pub hz: f64,
    pub q: f64,
    pub gain_db: Option<f64>,
}

impl Resonance {
    fn biquad(&self, fs: f64) -> Biquad {
        match self.gain_db {
            Some(g) => Biquad::peaking(fs, self.hz, self.q, g),
            None => Biquad::resonator(fs, self.hz, self.q),
        }
    }
}

/// One speaker's transducer: optional 2nd-order high- and low-pass (Hz, Q) around a resonance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeakerResponse {
    pub high_pass: Option<(f64, f64)>,
    pub resonance: Resonance,
    pub low_pass: Option<(f64, f64)>,
}

impl SpeakerResponse {
    pub fn chain(&self, fs: f64) -> FilterChain {
        let mut c = Vec::new();
        if let Some((f, q)) = self.high_pass {
            c.push(Biquad::high_pass(fs, f, q));
        }
        c.push(self.resonance.biquad(fs));
        if let Some((f, q)) = self.low_pass {
            c.push(Biquad::low_pass(fs, f, q));
        }
        FilterChain(c)
    }
}

/// The microphone in its housing: 2nd-order high-pass (Hz, Q), a peaking resonance, 1st-order
/// low-pass (Hz).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MicResponse {
    pub high_pass: (f64, f64),
    pub resonance: Resonance,
    pub low_pass_hz: f64,
}

impl MicResponse {
    pub fn chain(&self, fs: f64) -> FilterChain {
        FilterChain(vec![
            Biquad::high_pass(fs, self.high_pass.0, self.high_pass.1),
            self.resonance.biquad(fs),
            Biquad::first_order_low_pass(fs, self.low_pass_hz),
        ])
    }
}

/// A diffuse tail behind every emission: Gaussian noise under an exponential envelope that
/// falls 60 dB in `t60_s`, starting `onset_s` after the direct arrival, its energy `level_db`
/// relative to the direct path's. A fresh realisation per speaker and scenario seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reverb {
    pub t60_s: f64,
    pub level_db: f64,
    pub onset_s: f64,
}

impl Reverb {
    /// Amplitude decay rate (1/s) of the envelope.
    pub fn decay_per_s(&self) -> f64 {
        3.0 * LN_10 / self.t60_s
    }
}

/// An echo the image model does not know.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Echo {
    /// A point scatterer (a pipe, a fitting): path speaker → point → receiver, gain
    /// `10^(level_db/20)` over that length, as an image path's coefficient over its length.
    Point { position_m: [f64; 3], level_db: f64 },
    /// A copy of the direct path `delay_s` later at `level_db` relative to it.
    Delayed { delay_s: f64, level_db: f64 },
}

/// How the real tank differs from the configured one (m): a misjudged geometry.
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

/// Everything the rig adds; the default adds nothing.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RigEffects {
    /// Per speaker (play order; cycled when shorter than the speaker list); empty = ideal.
    pub speakers: Vec<SpeakerResponse>,
    pub mic: Option<MicResponse>,
    pub reverb: Option<Reverb>,
    pub echoes: Vec<Echo>,
    /// Receiver sample clock minus transmitter's, ppm, on top of the scenario's `drift_ppm`
    /// (which the locator may be told; this it is not).
    pub clock_ppm: f64,
    /// Share of the noise power that is pink (the rest white); 0 = white only.
    pub pink_share: f64,
    pub tank: TankError,
}

/// One switchable effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    Speaker,
    Mic,
    Reverb,
    Scatter,
    Clock,
    Pink,
    Tank,
}

impl Effect {
    pub const ALL: [Effect; 7] = [
        Effect::Speaker,
        Effect::Mic,
        Effect::Reverb,
        Effect::Scatter,
        Effect::Clock,
        Effect::Pink,
        Effect::Tank,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Effect::Speaker => "speaker",
            Effect::Mic => "mic",
            Effect::Reverb => "reverb",
            Effect::Scatter => "scatter",
            Effect::Clock => "clock",
            Effect::Pink => "pink",
            Effect::Tank => "tank",
        }
    }

    pub fn parse(name: &str) -> Option<Effect> {
        Effect::ALL.into_iter().find(|e| e.name() == name)
    }
}

/// The independent review's cases.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// One 6.5 kHz, Q 2.5 resonator on every speaker.
    ReviewResonance,
    /// A different Q 2.5 resonator per speaker (5.5, 6.2, 7.0, 7.8 kHz, cycled).
    ReviewPerSpeaker,
    /// Receiver sample clock 100 ppm fast, the locator not told.
    ReviewClock,
    /// Four unmodelled copies of every direct path at -8 dB, 0.3–2.6 ms after it.
    ReviewEchoes,
}

impl Preset {
    pub const ALL: [Preset; 4] = [
        Preset::ReviewResonance,
        Preset::ReviewPerSpeaker,
        Preset::ReviewClock,
        Preset::ReviewEchoes,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Preset::ReviewResonance => "review-resonance",
            Preset::ReviewPerSpeaker => "review-per-speaker",
            Preset::ReviewClock => "review-clock",
            Preset::ReviewEchoes => "review-echoes",
        }
    }

    pub fn parse(name: &str) -> Option<Preset> {
        Preset::ALL.into_iter().find(|p| p.name() == name)
    }

    pub fn rig(self) -> RigEffects {
        let resonator = |hz| SpeakerResponse {
            high_pass: None,
            resonance: Resonance {
                hz,
                q: 2.5,
                gain_db: None,
            },
            low_pass: None,
        };
        match self {
            Preset::ReviewResonance => RigEffects {
                speakers: vec![resonator(6500.0)],
                ..RigEffects::default()
            },
            Preset::ReviewPerSpeaker => RigEffects {
                speakers: [5500.0, 6200.0, 7000.0, 7800.0].map(resonator).to_vec(),
                ..RigEffects::default()
            },
            Preset::ReviewClock => RigEffects {
                clock_ppm: 100.0,
                ..RigEffects::default()
            },
            Preset::ReviewEchoes => RigEffects {
                echoes: [0.3e-3, 0.9e-3, 1.6e-3, 2.6e-3]
                    .map(|delay_s| Echo::Delayed {
                        delay_s,
                        level_db: -8.0,
                    })
                    .to_vec(),
                ..RigEffects::default()
            },
        }
    }
}

impl RigEffects {
    /// A rig with `effects` drawn from `rig_seed` for `speakers` speakers in `tank` (the
    /// configured one). Each effect draws from its own stream, so a rig's microphone is the
    /// same whether drawn alone or with everything else.
    pub fn draw(effects: &[Effect], rig_seed: u64, speakers: usize, tank: &Tank) -> RigEffects {
        let mut rig = RigEffects::default();
        for &effect in effects {
            let mut rng = ChaCha8Rng::seed_from_u64(rig_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ effect as u64);
            let sign = |rng: &mut ChaCha8Rng| if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            match effect {
                Effect::Speaker => {
                    rig.speakers = (0..speakers)
                        .map(|_| SpeakerResponse {
                            high_pass: Some((rng.gen_range(300.0..3000.0), std::f64::consts::FRAC_1_SQRT_2)),
                            resonance: Resonance {
                                hz: rng.gen_range(5000.0..8000.0),
                                q: rng.gen_range(1.5..4.0),
                                gain_db: Some(rng.gen_range(3.0..10.0)),
                            },
                            low_pass: Some((rng.gen_range(7500.0..11_000.0), rng.gen_range(0.6..1.0))),
                        })
                        .collect();
                }
                Effect::Mic => {
                    rig.mic = Some(MicResponse {
                        high_pass: (rng.gen_range(50.0..600.0), rng.gen_range(0.5..1.0)),
                        resonance: Resonance {
                            hz: rng.gen_range(3000.0..11_000.0),
                            q: rng.gen_range(1.0..4.0),
                            gain_db: Some(rng.gen_range(2.0..10.0)),
                        },
                        low_pass_hz: rng.gen_range(8000.0..20_000.0),
                    });
                }
                Effect::Reverb => {
                    rig.reverb = Some(Reverb {
                        t60_s: rng.gen_range(0.020..0.080),
                        level_db: rng.gen_range(-12.0..-3.0),
                        onset_s: rng.gen_range(0.001..0.003),
                    });
                }
                Effect::Scatter => {
                    let (radius, depth) = match tank {
                        Tank::Cylinder { radius_m, depth_m, .. } => (*radius_m, *depth_m),
                        Tank::Box { size_m, .. } => (0.5 * size_m[0].min(size_m[1]), size_m[2]),
                    };
                    let count = rng.gen_range(2..=5);
                    rig.echoes = (0..count)
                        .map(|k| {
                            let angle = rng.gen_range(0.0..TAU);
                            // Even ones: a pipe along the wall; odd ones: a fitting on the floor.
                            let (r, z) = if k % 2 == 0 {
                                (radius - rng.gen_range(0.05..0.3), rng.gen_range(0.1..depth - 0.1))
                            } else {
                                (rng.gen_range(0.0..radius - 0.3), rng.gen_range(0.03..0.2))
                            };
                            Echo::Point {
                                position_m: [r * angle.cos(), r * angle.sin(), z],
                                level_db: rng.gen_range(-14.0..-6.0),
                            }
                        })
                        .collect();
                }
                Effect::Clock => rig.clock_ppm = sign(&mut rng) * rng.gen_range(20.0..200.0),
                Effect::Pink => rig.pink_share = rng.gen_range(0.3..0.8),
                Effect::Tank => {
                    rig.tank = TankError {
                        wider_m: sign(&mut rng) * rng.gen_range(0.02..0.06),
                        deeper_m: sign(&mut rng) * rng.gen_range(0.02..0.06),
                    }
                }
            }
        }
        rig
    }

    /// Speaker `i`'s response, if the rig models speakers.
    pub fn speaker(&self, i: usize) -> Option<&SpeakerResponse> {
        (!self.speakers.is_empty()).then(|| &self.speakers[i % self.speakers.len()])
    }

    /// One line describing what the rig holds (for printed evaluations).
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if !self.speakers.is_empty() {
            let f: Vec<String> = self.speakers.iter().map(|s| format!("{:.0}", s.resonance.hz)).collect();
            parts.push(format!("speaker resonances {} Hz", f.join("/")));
        }
        if let Some(m) = &self.mic {
            parts.push(format!(
                "mic HP {:.0} Hz, {:+.1} dB at {:.0} Hz Q {:.1}, LP {:.0} Hz",
                m.high_pass.0,
                m.resonance.gain_db.unwrap_or(0.0),
                m.resonance.hz,
                m.resonance.q,
                m.low_pass_hz
            ));
        }
        if let Some(r) = &self.reverb {
            parts.push(format!("T60 {:.0} ms at {:.1} dB", r.t60_s * 1e3, r.level_db));
        }
        if !self.echoes.is_empty() {
            parts.push(format!("{} echoes", self.echoes.len()));
        }
        if self.clock_ppm != 0.0 {
            parts.push(format!("clock {:+.0} ppm", self.clock_ppm));
        }
        if self.pink_share > 0.0 {
            parts.push(format!("pink {:.0} %", self.pink_share * 100.0));
        }
        if self.tank != TankError::default() {
            parts.push(format!(
                "tank {:+.1} cm wider, {:+.1} cm deeper",
                self.tank.wider_m * 100.0,
                self.tank.deeper_m * 100.0
            ));
        }
        if parts.is_empty() {
            "none".into()
        } else {
            parts.join("; ")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::core::geometry::distance;
    use crate::core::propagation::PathKind;
    use crate::core::signal::chirp::Chirp;
    use crate::sim::tank::{Scenario, TankSimulator, Truth};

    const FS: f64 = 48000.0;
    const C: f64 = 1480.0;

    /// Noise-free, direct path only, only `speaker` playing.
    fn alone(receiver_m: [f64; 3], speaker: usize) -> Scenario {
        Scenario {
            snr_db: f64::INFINITY,
            multipath: false,
            silent_speakers: (0..4).filter(|&i| i != speaker).collect(),
            ..Scenario::at(receiver_m)
        }
    }

    /// The rendering in physical units (the peak normalisation undone).
    fn render(sim: &TankSimulator, scenario: &Scenario) -> (Vec<f64>, Truth) {
        let mut out = Vec::new();
        let truth = sim.render(scenario, &mut out).unwrap();
        (out.iter().map(|&v| f64::from(v) / truth.scale).collect(), truth)
    }

    fn sim(rig: RigEffects) -> TankSimulator {
        TankSimulator::with_rig(&Config::default().setup(), rig)
    }

    /// Power of `x` at `f` Hz (Goertzel).
    fn goertzel(x: &[f64], f: f64) -> f64 {
        let k = 2.0 * (TAU * f / FS).cos();
        let (mut s1, mut s2) = (0.0, 0.0);
        for &v in x {
            let s = v + k * s1 - s2;
            s2 = s1;
            s1 = s;
        }
        s1 * s1 + s2 * s2 - k * s1 * s2
    }

    /// Level (dB) at `f` of the window around speaker `i`'s direct chirp, with the rig over
    /// without it.
    fn gain_db(with: &TankSimulator, speaker: usize, f: f64) -> f64 {
        let receiver = [0.4, -0.3, 1.5];
        let (y, truth) = render(with, &alone(receiver, speaker));
        let (y0, _) = render(&sim(RigEffects::default()), &alone(receiver, speaker));
        let start = truth.direct_arrival_samples[speaker] as usize - 100;
        let span = start..start + 480 + 1600;
        10.0 * (goertzel(&y[span.clone()], f) / goertzel(&y0[span], f)).log10()
    }

    /// The steady-state gain (dB) of `chain` on a sine at `f`, measured on the filtered signal.
    fn sine_gain_db(chain: &FilterChain, f: f64) -> f64 {
        let mut x: Vec<f64> = (0..48_000).map(|n| (TAU * f * n as f64 / FS).sin()).collect();
        chain.apply(&mut x);
        let tail = &x[24_000..];
        let rms = (tail.iter().map(|v| v * v).sum::<f64>() / tail.len() as f64).sqrt();
        20.0 * (rms * 2f64.sqrt()).log10()
    }

    #[test]
    fn biquads_meet_their_specifications_on_a_sine() {
        let q = std::f64::consts::FRAC_1_SQRT_2;
        let cases = [
            (Biquad::high_pass(FS, 200.0, q), 200.0, -3.01),
            (Biquad::high_pass(FS, 200.0, q), 50.0, -24.1),
            (Biquad::low_pass(FS, 9000.0, q), 9000.0, -3.01),
            (Biquad::first_order_low_pass(FS, 12_000.0), 12_000.0, -3.01),
            (Biquad::peaking(FS, 6500.0, 2.0, 6.0), 6500.0, 6.0),
            (Biquad::peaking(FS, 6500.0, 2.0, 6.0), 300.0, 0.0),
            (Biquad::resonator(FS, 6500.0, 2.5), 6500.0, 0.0),
        ];
        for (b, f, want) in cases {
            let chain = FilterChain(vec![b]);
            let measured = sine_gain_db(&chain, f);
            assert!(
                (measured - want).abs() < 0.1,
                "{b:?} at {f} Hz: {measured:.2} dB, want {want}"
            );
            assert!((chain.response_db(FS, f) - measured).abs() < 0.02);
        }
    }

    #[test]
    fn mic_resonance_raises_the_band_by_its_gain() {
        let mic = MicResponse {
            high_pass: (100.0, 0.7),
            resonance: Resonance {
                hz: 6500.0,
                q: 2.0,
                gain_db: Some(6.0),
            },
            low_pass_hz: 20_000.0,
        };
        let with = sim(RigEffects {
            mic: Some(mic),
            ..RigEffects::default()
        });
        let at_resonance = gain_db(&with, 0, 6500.0);
        let expected = mic.chain(FS).response_db(FS, 6500.0);
        // The high- and low-pass take under 0.1 dB at 6.5 kHz.
        assert!((expected - 6.0).abs() < 0.1, "{expected}");
        assert!(
            (at_resonance - expected).abs() < 0.3,
            "{at_resonance:.2} dB at resonance"
        );
        let off = gain_db(&with, 0, 4600.0);
        assert!(off < at_resonance - 2.5, "4.6 kHz {off:.2} dB");
    }

    #[test]
    fn speaker_resonances_differ_per_speaker_and_shape_the_band() {
        let with = sim(Preset::ReviewPerSpeaker.rig());
        for (i, f0) in [5500.0f64, 6200.0, 7000.0, 7800.0].into_iter().enumerate() {
            for f in [4800.0f64, 6500.0, 8200.0] {
                // The analog resonator's magnitude at the bilinear transform's warped
                // frequency, worked out apart from the biquad's coefficients.
                let warped = (PI * f / FS).tan() / (PI * f0 / FS).tan();
                let detune = warped - 1.0 / warped;
                let analog = -10.0 * (1.0 + (2.5 * detune).powi(2)).log10();
                let measured = gain_db(&with, i, f);
                assert!(
                    (measured - analog).abs() < 0.6,
                    "speaker {i} ({f0} Hz) at {f} Hz: {measured:.2} dB, analog {analog:.2}"
                );
            }
        }
    }

    /// Where the chirp starts near `guess` in `y` (receiver samples at `rate`): the peak of a
    /// brute-force correlation, refined by golden section.
    fn locate(y: &[f64], chirp: &Chirp, rate: f64, guess: f64) -> f64 {
        let corr = |tau: f64| -> f64 {
            let first = (tau as usize).saturating_sub(30);
            (first..first + 560)
                .map(|n| y[n] * chirp.value_at((n as f64 - tau) / rate))
                .sum()
        };
        let coarse = (-8..=8)
            .map(|k| guess.round() + f64::from(k))
            .max_by(|a, b| corr(*a).total_cmp(&corr(*b)))
            .unwrap();
        let (mut a, mut b) = (coarse - 1.0, coarse + 1.0);
        for _ in 0..40 {
            let (m1, m2) = (a + (b - a) / 3.0, b - (b - a) / 3.0);
            if corr(m1) > corr(m2) {
                b = m2;
            } else {
                a = m1;
            }
        }
        0.5 * (a + b)
    }

    #[test]
    fn clock_error_stretches_the_interval_between_chirps() {
        let ppm = 150.0;
        let with = sim(RigEffects {
            clock_ppm: ppm,
            ..RigEffects::default()
        });
        let ideal = sim(RigEffects::default());
        let quiet = Scenario {
            snr_db: f64::INFINITY,
            multipath: false,
            ..Scenario::at([-0.4, 1.1, 0.9])
        };
        let interval = |s: &TankSimulator, rate: f64| {
            let (y, truth) = render(s, &quiet);
            let a = &truth.direct_arrival_samples;
            locate(&y, s.chirp(), rate, a[3]) - locate(&y, s.chirp(), rate, a[0])
        };
        let stretched = interval(&with, FS * (1.0 + ppm * 1e-6));
        let nominal = interval(&ideal, FS);
        // Speakers 0 and 3 play 0.6 s apart; their ranges differ too.
        let config = Config::default();
        let ranges: Vec<f64> = [0, 3]
            .iter()
            .map(|&i| distance(config.speakers[i].position_m, quiet.receiver_m))
            .collect();
        let true_interval_s = 3.0 * config.sequence.stagger_s + (ranges[1] - ranges[0]) / C;
        assert!((nominal - true_interval_s * FS).abs() < 0.01, "{nominal}");
        let stretch = stretched - nominal;
        let want = true_interval_s * FS * ppm * 1e-6;
        assert!(want > 4.0);
        assert!((stretch - want).abs() < 0.02, "stretch {stretch}, expected {want}");
    }

    #[test]
    fn reverb_tail_decays_at_its_t60_and_level() {
        let reverb = Reverb {
            t60_s: 0.040,
            level_db: -4.0,
            onset_s: 0.002,
        };
        let with = sim(RigEffects {
            reverb: Some(reverb),
            ..RigEffects::default()
        });
        let scenario = Scenario {
            seed: 3,
            ..alone([0.2, 0.5, 1.2], 1)
        };
        let (y, truth) = render(&with, &scenario);
        let (y0, _) = render(&sim(RigEffects::default()), &scenario);
        let start = truth.direct_arrival_samples[1] as usize;
        // Energy in 2.5 ms blocks from just after the chirp to 40 ms later (the tail is drawn
        // to 80 dB down, 53 ms); least-squares slope.
        let block = 120;
        let points: Vec<(f64, f64)> = (0..16)
            .map(|k| {
                let from = start + 600 + k * block;
                let e: f64 = y[from..from + block].iter().map(|v| v * v).sum();
                (k as f64 * block as f64 / FS, 10.0 * e.log10())
            })
            .collect();
        let n = points.len() as f64;
        let (mt, me) = (
            points.iter().map(|p| p.0).sum::<f64>() / n,
            points.iter().map(|p| p.1).sum::<f64>() / n,
        );
        let slope = points.iter().map(|p| (p.0 - mt) * (p.1 - me)).sum::<f64>()
            / points.iter().map(|p| (p.0 - mt).powi(2)).sum::<f64>();
        let t60 = -60.0 / slope;
        assert!((t60 / reverb.t60_s - 1.0).abs() < 0.15, "T60 {t60}");
        let tail: f64 = y.iter().zip(&y0).map(|(a, b)| (a - b).powi(2)).sum();
        let direct: f64 = y0.iter().map(|v| v * v).sum();
        let level = 10.0 * (tail / direct).log10();
        assert!((level - reverb.level_db).abs() < 1.5, "tail at {level:.2} dB");
        // Nothing before the direct arrival plus the onset.
        let onset = start + (reverb.onset_s * FS) as usize - 30;
        let peak = y0.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let before = y[..onset]
            .iter()
            .zip(&y0)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(before < 1e-5 * peak, "{before} before the onset");
    }

    #[test]
    fn echoes_are_delayed_copies_at_their_level() {
        let with = sim(Preset::ReviewEchoes.rig());
        let receiver = [1.0, -0.5, 1.4];
        let (y, truth) = render(&with, &alone(receiver, 2));
        let (y0, _) = render(&sim(RigEffects::default()), &alone(receiver, 2));
        let echoes: Vec<f64> = y.iter().zip(&y0).map(|(a, b)| a - b).collect();
        let direct_at = truth.direct_arrival_samples[2];
        let chirp = with.chirp();
        let corr = |x: &[f64], tau: f64| -> f64 {
            let first = tau as usize - 30;
            (first..first + 560)
                .map(|n| x[n] * chirp.value_at((n as f64 - tau) / FS))
                .sum()
        };
        let direct = corr(&y0, direct_at);
        for delay_s in [0.3e-3, 0.9e-3, 1.6e-3, 2.6e-3] {
            let lag = direct_at + delay_s * FS;
            assert!((locate(&echoes, chirp, FS, lag) - lag).abs() < 0.3, "echo at {delay_s}");
            let level = 20.0 * (corr(&echoes, lag) / direct).log10();
            assert!((level + 8.0).abs() < 1.0, "echo at {delay_s} s: {level:.2} dB");
        }
    }

    #[test]
    fn a_point_scatterer_echoes_along_its_two_legs() {
        let point = [2.0, 2.0, 0.1];
        let with = sim(RigEffects {
            echoes: vec![Echo::Point {
                position_m: point,
                level_db: -6.0,
            }],
            ..RigEffects::default()
        });
        let config = Config::default();
        let receiver = [-1.0, 0.5, 1.0];
        let (y, truth) = render(&with, &alone(receiver, 0));
        let (y0, _) = render(&sim(RigEffects::default()), &alone(receiver, 0));
        let echoes: Vec<f64> = y.iter().zip(&y0).map(|(a, b)| a - b).collect();
        let speaker = config.speakers[0].position_m;
        let extra_m = distance(speaker, point) + distance(point, receiver) - distance(speaker, receiver);
        let lag = truth.direct_arrival_samples[0] + extra_m / C * FS;
        assert!((locate(&echoes, with.chirp(), FS, lag) - lag).abs() < 0.05);
    }

    #[test]
    fn pink_noise_has_equal_power_per_octave() {
        let silent = Scenario {
            snr_db: 10.0,
            seed: 5,
            silent_speakers: vec![0, 1, 2, 3],
            ..Scenario::at([0.0, 0.0, 1.0])
        };
        let octaves = |s: &TankSimulator| -> Vec<f64> {
            let (y, truth) = render(s, &silent);
            let rms = (y.iter().map(|v| v * v).sum::<f64>() / y.len() as f64).sqrt();
            assert!((rms * truth.scale / truth.noise_rms - 1.0).abs() < 0.02);
            let mut spectrum: Vec<rustfft::num_complex::Complex<f64>> =
                y.iter().map(|&v| rustfft::num_complex::Complex::new(v, 0.0)).collect();
            rustfft::FftPlanner::new()
                .plan_fft_forward(y.len())
                .process(&mut spectrum);
            let bin = FS / y.len() as f64;
            [250.0, 1000.0, 4000.0]
                .iter()
                .map(|&lo| {
                    let p: f64 = spectrum[(lo / bin) as usize..(2.0 * lo / bin) as usize]
                        .iter()
                        .map(|c| c.norm_sqr())
                        .sum();
                    10.0 * p.log10()
                })
                .collect()
        };
        let pink = octaves(&sim(RigEffects {
            pink_share: 1.0,
            ..RigEffects::default()
        }));
        assert!(
            (pink[1] - pink[0]).abs() < 1.0 && (pink[2] - pink[1]).abs() < 1.0,
            "{pink:?}"
        );
        let white = octaves(&sim(RigEffects::default()));
        assert!((white[2] - white[0] - 12.04).abs() < 1.0, "{white:?}");
    }

    #[test]
    fn a_misjudged_tank_moves_its_reflections() {
        let config = Config::default();
        let error = TankError {
            wider_m: 0.05,
            deeper_m: -0.04,
        };
        let with = sim(RigEffects {
            tank: error,
            ..RigEffects::default()
        });
        let speaker = config.speakers[0].position_m;
        let receiver = [0.5, 0.5, 1.0];
        let surface = |s: &TankSimulator| {
            s.paths(speaker, receiver, true)
                .iter()
                .find(|p| p.kind == PathKind::Surface)
                .unwrap()
                .length_m
        };
        let image = [speaker[0], speaker[1], 2.0 * (2.7 - 0.04) - speaker[2]];
        assert!((surface(&with) - distance(image, receiver)).abs() < 1e-9);
        assert!((surface(&sim(RigEffects::default())) - surface(&with)).abs() > 0.01);
    }

    #[test]
    fn rigs_are_drawn_from_their_seed_within_their_ranges() {
        let tank = Config::default().tank;
        let a = RigEffects::draw(&Effect::ALL, 7, 4, &tank);
        assert_eq!(a, RigEffects::draw(&Effect::ALL, 7, 4, &tank));
        let b = RigEffects::draw(&Effect::ALL, 8, 4, &tank);
        assert_ne!(a.speakers, b.speakers);
        assert_ne!(a.clock_ppm, b.clock_ppm);
        // Each effect draws from its own stream.
        assert_eq!(RigEffects::draw(&[Effect::Mic], 7, 4, &tank).mic, a.mic);
        assert_eq!(a.speakers.len(), 4);
        let resonances: Vec<f64> = a.speakers.iter().map(|s| s.resonance.hz).collect();
        assert!(resonances.windows(2).all(|w| w[0] != w[1]), "{resonances:?}");
        for s in &a.speakers {
            assert!((5000.0..8000.0).contains(&s.resonance.hz));
        }
        assert!((20.0..=200.0).contains(&a.clock_ppm.abs()));
        assert!(!a.echoes.is_empty() && a.reverb.is_some() && a.pink_share > 0.0);
        assert!((0.02..0.06).contains(&a.tank.wider_m.abs()));
        for e in &a.echoes {
            let Echo::Point { position_m, .. } = e else {
                panic!("{e:?}")
            };
            assert!(tank.contains_with_margin(*position_m, 0.0), "{position_m:?}");
        }
    }
}
