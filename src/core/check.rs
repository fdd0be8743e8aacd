//! What `fishloc check` reports of one recording: does the microphone hear the transmitter, and
//! is its level right?
//!
//! Input: the microphone channel from [`crate::core::capture::to_mono`] (mean removed) with its
//! [`CaptureInfo`], and the [`Outcome`] the locator gave for it. Output: a [`CheckReport`]: the
//! level (peak and RMS in dBFS, samples at full scale, DC offset), each speaker's chirp (arrival,
//! SNR, margin over the detector's threshold), the fix if there was one, and gain advice in plain
//! words ([`Advice`]), as one sentence per part ([`std::fmt::Display`]) or JSON.
//!
//! dBFS: 0 dB is a full-scale sine's peak. Samples are scaled to [-1, 1] from their container's
//! full scale, so the ICS43434's 24-bit samples, left-justified in S32 frames, read as they would
//! in 24 bits.

use std::fmt;

use serde::Serialize;

use crate::core::capture::{CaptureInfo, CLIP_LEVEL};
use crate::core::pipeline::{Outcome, SpeakerObservation};
use crate::core::report::FixRecord;
use crate::core::setup::Setup;

/// A channel whose every sample is within this of zero (here -120 dBFS, a 24-bit sample's
/// least bit is -138 dBFS) is taken as silent: a digital microphone sends exact zeros when its
/// slot or clock is wrong, never analogue quiet this low.
const SILENT_PEAK: f32 = 1e-6;
/// A chirp heard less than this far above the detector's threshold (dB) is too quiet to rely on:
/// its SNR moves from cycle to cycle with the fish's heading and the noise, and 6 dB (half the
/// amplitude) is the fade it then survives.
const MARGINAL_DB: f64 = 6.0;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Level {
    /// Largest magnitude, DC included (dBFS); none for a silent channel.
    pub peak_dbfs: Option<f64>,
    /// RMS without DC (dBFS); none for a silent channel.
    pub rms_dbfs: Option<f64>,
    /// Samples at full scale ([`CLIP_LEVEL`]).
    pub clipped_samples: usize,
    /// The channel's mean, in full-scale units.
    pub dc_offset: f64,
}

/// One speaker's chirp in the recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChirpHeard {
    pub speaker: String,
    pub heard: bool,
    /// The direct path's arrival, seconds after the recording's first sample.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arrival_s: Option<f64>,
    /// The chirp's SNR (dB) if heard, else the strongest peak in its slot; none without a slot.
    pub snr_db: Option<f64>,
    /// `snr_db` less the detector's threshold (dB): negative is too quiet to be heard.
    pub margin_db: Option<f64>,
}

/// What to do about the level, most urgent first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Digital silence: the microphone is not delivering (wiring, slot, clock).
    Silent,
    /// Samples at full scale: a chirp clipped lightly is used with a wider error, one clipped
    /// too hard to time is left out.
    Clipping,
    /// Some speaker's chirp is not heard, or heard with less than [`MARGINAL_DB`] to spare.
    TooQuiet,
    /// Every speaker heard with [`MARGINAL_DB`] to spare, nothing clipped.
    Fine,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Advice {
    pub verdict: Verdict,
    pub text: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    pub class: &'static str,
    /// What was checked: a file, or the device recorded from.
    pub source: String,
    pub seconds: f64,
    /// The channel taken as the microphone, of `channels`.
    pub channel: usize,
    pub channels: usize,
    pub level: Level,
    /// The detector's threshold (dB) the margins are measured from.
    pub threshold_db: f64,
    pub chirps: Vec<ChirpHeard>,
    /// The locator's record of the recording (status `fix` when a fix was possible).
    pub fix: FixRecord,
    pub advice: Advice,
}

fn dbfs(v: f64) -> f64 {
    20.0 * v.log10()
}

fn round(v: f64, decimals: i32) -> f64 {
    let scale = 10f64.powi(decimals);
    (v * scale).round() / scale
}

impl Level {
    /// The level of `mono` (mean removed; `info.dc_offset` is what was removed).
    pub fn of(mono: &[f32], info: &CaptureInfo) -> Level {
        let dc = info.dc_offset;
        let peak = mono.iter().fold(0.0f32, |m, &v| m.max((v + dc).abs()));
        let energy: f64 = mono.iter().map(|&v| f64::from(v) * f64::from(v)).sum();
        let rms = (energy / mono.len().max(1) as f64).sqrt();
        let silent = peak < SILENT_PEAK;
        Level {
            peak_dbfs: (!silent).then(|| round(dbfs(f64::from(peak)), 1)),
            rms_dbfs: (!silent && rms > 0.0).then(|| round(dbfs(rms), 1)),
            clipped_samples: info.clipped_samples,
            dc_offset: round(f64::from(dc), 6),
        }
    }
}

impl CheckReport {
    /// The report on `mono` and the `outcome` the locator gave for it; `source` names what was
    /// recorded.
    pub fn new(setup: &Setup, source: String, mono: &[f32], info: &CaptureInfo, outcome: &Outcome) -> CheckReport {
        let fs = setup.fs();
        let threshold_db = setup.detection.threshold_db;
        let level = Level::of(mono, info);
        let chirps: Vec<ChirpHeard> = outcome
            .speakers
            .iter()
            .map(|o| {
                let snr_db = o.snr_db.is_finite().then(|| round(o.snr_db, 1));
                ChirpHeard {
                    speaker: o.name.clone(),
                    heard: o.arrival_sample.is_some(),
                    arrival_s: o.arrival_sample.map(|a| round(a / fs, 5)),
                    snr_db,
                    margin_db: snr_db.map(|s| round(s - threshold_db, 1)),
                }
            })
            .collect();
        let advice = advise(&level, &chirps, &outcome.speakers, threshold_db);
        CheckReport {
            class: "CHECK",
            seconds: round(mono.len() as f64 / fs, 3),
            channel: info.channel,
            channels: info.channels,
            fix: FixRecord::new(outcome, Some(source.clone()), info.clipped_samples),
            source,
            level,
            threshold_db,
            chirps,
            advice,
        }
    }
}

fn advise(level: &Level, chirps: &[ChirpHeard], speakers: &[SpeakerObservation], threshold_db: f64) -> Advice {
    let unheard = chirps.iter().filter(|c| !c.heard);
    // Below the threshold, or above it but not placed in the sequence (the fix's reason says why:
    // usually a quieter speaker leaves the alignment ambiguous).
    let (below, unplaced): (Vec<&ChirpHeard>, Vec<&ChirpHeard>) =
        unheard.partition(|c| c.margin_db.is_none_or(|m| m < 0.0));
    let (verdict, text) = if level.peak_dbfs.is_none() {
        (
            Verdict::Silent,
            "silent: the microphone channel holds only zeros; check its wiring and clock, its L/R \
             slot against capture.channel, and the ALSA device"
                .to_string(),
        )
    } else if level.clipped_samples > 0 {
        (Verdict::Clipping, clipping_text(level.clipped_samples, speakers))
    } else if !below.is_empty() || !unplaced.is_empty() {
        let heard = chirps.len() - below.len() - unplaced.len();
        let mut text = format!("too quiet: {heard} of {} speakers heard", chirps.len());
        if !below.is_empty() {
            let names: Vec<String> = below
                .iter()
                .map(|c| match c.snr_db {
                    Some(snr) => format!("{} (peak {snr:.1} dB)", c.speaker),
                    None => c.speaker.clone(),
                })
                .collect();
            text.push_str(&format!(
                "; below the detector's {threshold_db} dB above the noise: {}",
                names.join(", ")
            ));
        }
        if !unplaced.is_empty() {
            let names: Vec<&str> = unplaced.iter().map(|c| c.speaker.as_str()).collect();
            text.push_str(&format!(
                "; above it but not placed in the sequence (see the fix's reason): {}",
                names.join(", ")
            ));
        }
        text.push_str("; check that the transmitter plays, raise its volume or the capture gain, or move closer");
        (Verdict::TooQuiet, text)
    } else {
        let weakest = chirps
            .iter()
            .filter_map(|c| c.margin_db.map(|m| (m, c.speaker.as_str())))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match weakest {
            Some((margin, name)) if margin < MARGINAL_DB => (
                Verdict::TooQuiet,
                format!(
                    "too quiet: every speaker heard, but {name} only {margin:.1} dB above the detector's \
                     {threshold_db} dB (less than {MARGINAL_DB} dB to spare); raise the transmitter's volume \
                     or the capture gain, or move closer"
                ),
            ),
            Some((margin, name)) => (
                Verdict::Fine,
                format!("fine: every speaker heard, nothing clipped; the weakest, {name}, {margin:.1} dB above the threshold"),
            ),
            None => (Verdict::Fine, "fine: every speaker heard, nothing clipped".to_string()),
        }
    };
    Advice { verdict, text }
}

/// What the locator did with the clipped chirps: it weighs every heard chirp (`sigma_m` set) but
/// one clipped too hard to time, which it leaves out.
fn clipping_text(clipped_samples: usize, speakers: &[SpeakerObservation]) -> String {
    let named = |weighed: bool| -> Vec<String> {
        speakers
            .iter()
            .filter(|o| o.clipped_samples > 0 && o.sigma_m.is_some() == weighed)
            .map(|o| format!("{} ({} samples)", o.name, o.clipped_samples))
            .collect()
    };
    let (light, hard) = (named(true), named(false));
    let mut text = format!("clipping: {clipped_samples} sample(s) at full scale (>= {CLIP_LEVEL})");
    if light.is_empty() && hard.is_empty() {
        text.push_str(", none around a heard chirp, so no timing is affected");
    }
    if !light.is_empty() {
        text.push_str(&format!(
            "; clipped lightly, used with a wider error: {}",
            light.join(", ")
        ));
    }
    if !hard.is_empty() {
        text.push_str(&format!("; clipped too hard to time, left out: {}", hard.join(", ")));
    }
    text + "; lower the transmitter's volume or the capture gain, or move the microphone away from the speakers"
}

fn or_silent(dbfs: Option<f64>) -> String {
    dbfs.map_or_else(|| "silent".into(), |v| format!("{v:.1} dBFS"))
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.level;
        writeln!(
            f,
            "{}: {:.2} s, channel {} of {}",
            self.source, self.seconds, self.channel, self.channels
        )?;
        writeln!(
            f,
            "level: peak {}, RMS {}, {} clipped sample(s), DC offset {:+.6}",
            or_silent(l.peak_dbfs),
            or_silent(l.rms_dbfs),
            l.clipped_samples,
            l.dc_offset
        )?;
        writeln!(f, "chirps (detector threshold {} dB):", self.threshold_db)?;
        for c in &self.chirps {
            let snr = c.snr_db.map_or_else(|| "-".into(), |v| format!("{v:.1} dB"));
            let margin = c.margin_db.map_or_else(|| "-".into(), |v| format!("{v:+.1} dB"));
            match c.arrival_s {
                Some(at) => writeln!(f, "  {:<8} heard at {at:.4} s  SNR {snr}  margin {margin}", c.speaker)?,
                None => writeln!(f, "  {:<8} not heard      peak SNR {snr}  margin {margin}", c.speaker)?,
            }
        }
        match (&self.fix.position_m, &self.fix.error_m) {
            (Some(p), Some(e)) => writeln!(
                f,
                "fix: ({:+.3}, {:+.3}, {:+.3}) m, 95 % within {:.1} cm horizontally, {:.1} cm vertically",
                p[0],
                p[1],
                p[2],
                e.horizontal_95 * 100.0,
                e.vertical_95 * 100.0
            )?,
            _ => writeln!(f, "no fix: {}", self.fix.reason.as_deref().unwrap_or("unknown"))?,
        }
        write!(f, "advice: {}", self.advice.text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::core::arrivals::LocateHints;
    use crate::core::capture::{to_mono, AutoKeyword, ChannelChoice};
    use crate::core::pipeline::Locator;
    use crate::sim::tank::{Scenario, TankSimulator};

    /// The report on the simulated tank's recording at `snr_db`, scaled by `gain`.
    fn report(snr_db: f64, gain: f32) -> CheckReport {
        let setup = Config::default().setup();
        let mut samples = Vec::new();
        TankSimulator::new(&setup)
            .render(
                &Scenario {
                    snr_db,
                    seed: 3,
                    ..Scenario::at([0.5, -0.5, 1.2])
                },
                &mut samples,
            )
            .unwrap();
        samples.iter_mut().for_each(|v| *v = (*v * gain).clamp(-1.0, 1.0));
        let mut mono = Vec::new();
        let info = to_mono(&samples, 1, ChannelChoice::Auto(AutoKeyword::Auto), &mut mono).unwrap();
        let outcome = Locator::new(&setup).locate_capture(&mono, &info, &LocateHints::from_setup(&setup));
        CheckReport::new(&setup, "sim".into(), &mono, &info, &outcome)
    }

    #[test]
    fn a_clean_recording_is_fine_with_every_margin_positive() {
        let r = report(30.0, 1.0);
        assert_eq!(r.advice.verdict, Verdict::Fine, "{r}");
        assert!(r.chirps.iter().all(|c| c.heard && c.margin_db.unwrap() > 0.0), "{r}");
        assert!(r.fix.position_m.is_some(), "{r}");
        let (peak, rms) = (r.level.peak_dbfs.unwrap(), r.level.rms_dbfs.unwrap());
        assert!(peak < 0.0 && rms < peak, "{r}");
        assert!(r.to_string().contains("advice: fine"), "{r}");
    }

    #[test]
    fn a_chirp_below_the_threshold_is_too_quiet_and_names_the_speakers() {
        let r = report(-10.0, 1.0);
        assert_eq!(r.advice.verdict, Verdict::TooQuiet, "{r}");
        let unheard: Vec<&ChirpHeard> = r.chirps.iter().filter(|c| !c.heard).collect();
        assert!(unheard.iter().any(|c| c.margin_db.is_none_or(|m| m < 0.0)), "{r}");
        for c in unheard {
            assert!(r.advice.text.contains(&c.speaker), "{r}");
        }
    }

    #[test]
    fn full_scale_samples_advise_lowering_the_level() {
        let r = report(30.0, 1e4);
        assert_eq!(r.advice.verdict, Verdict::Clipping, "{r}");
        assert!(r.level.clipped_samples > 0 && r.level.peak_dbfs.unwrap() > -0.01, "{r}");
        assert!(r.fix.position_m.is_none(), "chirps clipped too hard give no fix: {r}");
        // Each heard chirp is named as left out, none as used; the advice to lower the level stands.
        let text = &r.advice.text;
        let (_, left_out) = text.split_once("left out: ").expect(text);
        for c in r.chirps.iter().filter(|c| c.heard) {
            assert!(left_out.contains(&format!("{} (", c.speaker)), "{r}");
        }
        assert!(
            !text.contains("used with a wider error") && text.contains("lower the"),
            "{r}"
        );
    }

    #[test]
    fn zeros_are_silent_not_quiet() {
        let r = report(30.0, 0.0);
        assert_eq!(r.advice.verdict, Verdict::Silent, "{r}");
        assert_eq!((r.level.peak_dbfs, r.level.rms_dbfs), (None, None));
        assert!(r.to_string().contains("peak silent"), "{r}");
        let json = serde_json::to_value(&r).unwrap();
        assert!(json["level"]["peak_dbfs"].is_null() && json["advice"]["verdict"] == "silent");
    }
}
