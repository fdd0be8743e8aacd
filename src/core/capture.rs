//! Capture stage: interleaved frames → one mono channel without DC.
//!
//! Input: interleaved samples scaled to [-1, 1] (any channel count), and the configured
//! [`ChannelChoice`]. The ICS43434 delivers stereo I2S frames with the microphone in one slot
//! and the other slot silent, so `auto` picks the channel with the most energy.
//! Output: the chosen channel with its mean removed, written into a caller-owned buffer, and
//! how many samples sat at full scale (a clipped recording is flagged, not silently used).

use serde::{Deserialize, Serialize};

/// Which channel of a multi-channel recording holds the microphone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ChannelChoice {
    /// `"auto"`: the channel with the most energy.
    Auto(AutoKeyword),
    /// A 0-based channel index.
    Index(usize),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AutoKeyword {
    Auto,
}

/// A sample at or beyond this magnitude counts as clipped.
pub const CLIP_LEVEL: f32 = 0.999;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CaptureError {
    #[error("no audio frames")]
    Empty,
    #[error("channel {wanted} requested but the recording has {channels} channel(s)")]
    NoSuchChannel { wanted: usize, channels: usize },
    #[error("the recording has zero channels")]
    NoChannels,
    #[error("sample {index} is not a finite number")]
    NonFinite { index: usize },
}

/// What [`to_mono`] found besides the samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureInfo {
    pub channel: usize,
    pub channels: usize,
    pub clipped_samples: usize,
    /// Removed mean, in full-scale units.
    pub dc_offset: f32,
}

/// Picks the microphone channel, copies it into `out` (cleared first; its capacity is reused)
/// and removes its mean.
pub fn to_mono(
    interleaved: &[f32],
    channels: usize,
    choice: ChannelChoice,
    out: &mut Vec<f32>,
) -> Result<CaptureInfo, CaptureError> {
    if channels == 0 {
        return Err(CaptureError::NoChannels);
    }
    if interleaved.len() < channels {
        return Err(CaptureError::Empty);
    }
    if !all_finite(interleaved) {
        let index = interleaved.iter().position(|v| !v.is_finite()).unwrap_or_default();
        return Err(CaptureError::NonFinite { index });
    }
    let channel = match choice {
        ChannelChoice::Index(c) if c >= channels => return Err(CaptureError::NoSuchChannel { wanted: c, channels }),
        ChannelChoice::Index(c) => c,
        ChannelChoice::Auto(_) if channels == 1 => 0,
        ChannelChoice::Auto(_) => loudest_channel(interleaved, channels),
    };
    out.clear();
    out.extend(interleaved.chunks_exact(channels).map(|frame| frame[channel]));
    let clipped_samples = out.iter().filter(|v| v.abs() >= CLIP_LEVEL).count();
    let (sum, _) = strided_sums(out, 1, 0);
    let mean = (sum / out.len() as f64) as f32;
    out.iter_mut().for_each(|v| *v -= mean);
    Ok(CaptureInfo {
        channel,
        channels,
        clipped_samples,
        dc_offset: mean,
    })
}

/// Whether every sample is finite, in blocks the compiler vectorises (no early exit per sample).
fn all_finite(samples: &[f32]) -> bool {
    samples
        .chunks(256)
        .all(|block| block.iter().fold(true, |ok, v| ok & v.is_finite()))
}

/// Independent partial sums: a running f64 sum per lane keeps the additions from waiting on each
/// other (a single chain of dependent f64 additions was most of this stage's time).
const SUM_LANES: usize = 4;

/// The sum and the sum of squares, in f64, of every `stride`-th sample from `offset` on
/// (`offset < stride`).
fn strided_sums(samples: &[f32], stride: usize, offset: usize) -> (f64, f64) {
    let (mut sum, mut sum_sq) = ([0.0f64; SUM_LANES], [0.0f64; SUM_LANES]);
    let mut blocks = samples.chunks_exact(stride * SUM_LANES);
    for block in &mut blocks {
        for lane in 0..SUM_LANES {
            let v = f64::from(block[lane * stride + offset]);
            sum[lane] += v;
            sum_sq[lane] += v * v;
        }
    }
    for frame in blocks.remainder().chunks_exact(stride) {
        let v = f64::from(frame[offset]);
        sum[0] += v;
        sum_sq[0] += v * v;
    }
    (sum.iter().sum(), sum_sq.iter().sum())
}

/// The channel with the largest variance (DC does not count as signal).
fn loudest_channel(interleaved: &[f32], channels: usize) -> usize {
    let frames = (interleaved.len() / channels) as f64;
    (0..channels)
        .map(|c| {
            let (sum, sum_sq) = strided_sums(interleaved, channels, c);
            (c, sum_sq / frames - (sum / frames).powi(2))
        })
        .fold((0, f64::MIN), |best, cur| if cur.1 > best.1 { cur } else { best })
        .0
}

#[cfg(test)]
mod tests {
    use super::*;

    const AUTO: ChannelChoice = ChannelChoice::Auto(AutoKeyword::Auto);

    #[test]
    fn auto_picks_the_live_slot_and_removes_dc() {
        // Right slot carries a signal on a DC offset, left slot is a constant.
        let frames: Vec<f32> = (0..100)
            .flat_map(|i| [0.5, 0.1 + if i % 2 == 0 { 0.2 } else { -0.2 }])
            .collect();
        let mut out = Vec::new();
        let info = to_mono(&frames, 2, AUTO, &mut out).unwrap();
        assert_eq!(info.channel, 1);
        assert!((info.dc_offset - 0.1).abs() < 1e-6);
        assert!((out[0] - 0.2).abs() < 1e-6 && (out[1] + 0.2).abs() < 1e-6);
    }

    #[test]
    fn explicit_channel_and_errors() {
        let frames = [0.0f32, 1.0, 0.0, -1.0];
        let mut out = Vec::new();
        let info = to_mono(&frames, 2, ChannelChoice::Index(1), &mut out).unwrap();
        assert_eq!(info.clipped_samples, 2);
        assert_eq!(
            to_mono(&frames, 2, ChannelChoice::Index(2), &mut out),
            Err(CaptureError::NoSuchChannel { wanted: 2, channels: 2 })
        );
        assert_eq!(to_mono(&[], 2, AUTO, &mut out), Err(CaptureError::Empty));
        assert_eq!(
            to_mono(&[f32::NAN, 0.0], 1, AUTO, &mut out),
            Err(CaptureError::NonFinite { index: 0 })
        );
    }
}
