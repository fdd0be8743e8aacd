//! Symbol modulation: the word ↔ one candidate per symbol, and the waveforms.
//!
//! Input: a 32-bit word (from [`super::frame::Frame::encode`]) and the [`BurstLayout`]. Output:
//! the candidate (0-3) of each of the 16 symbols, two bits each, most significant first,
//! Gray-coded so that neighbouring sub-bands (the likeliest confusion) differ by one bit; the
//! sub-band each candidate plays in (symbol n uses the sub-bands of parity n mod 2); the
//! passband waveform the transmitter plays, and the complex-baseband templates the demodulator
//! correlates with.

use std::f64::consts::PI;

use super::{BurstLayout, CANDIDATES, CHIRP_S, EDGE_S, GROUPS, SLOT_S, SYMBOLS};

/// Each symbol's candidate for `word`.
pub fn candidates(word: u32) -> [u8; SYMBOLS] {
    std::array::from_fn(|n| {
        let value = ((word >> (30 - 2 * n)) & 0b11) as u8;
        value ^ (value >> 1)
    })
}

/// The word the symbols' candidates carry (the inverse of [`candidates`]).
pub fn word(candidates: &[u8; SYMBOLS]) -> u32 {
    candidates.iter().fold(0u32, |word, &k| {
        let value = k ^ (k >> 1);
        (word << 2) | u32::from(value & 0b11)
    })
}

/// The sub-band candidate `k` of symbol `n` plays in.
pub fn sub_band(n: usize, k: usize) -> usize {
    debug_assert!(k < CANDIDATES);
    GROUPS * k + n % GROUPS
}

/// The raised-cosine edge weight at `t` (s) into a chirp of [`CHIRP_S`].
fn edge_weight(t: f64) -> f64 {
    let from_edge = t.min(CHIRP_S - t);
    if from_edge >= EDGE_S {
        1.0
    } else {
        0.5 - 0.5 * (PI * from_edge.max(0.0) / EDGE_S).cos()
    }
}

/// Samples in one symbol's chirp.
pub fn chirp_samples(layout: &BurstLayout) -> usize {
    (CHIRP_S * layout.fs).round() as usize
}

/// The linear up-chirp across sub-band `b` (peak 1), sampled at the layout's rate.
pub fn symbol_chirp(layout: &BurstLayout, b: usize) -> Vec<f32> {
    let (f0, rate) = (layout.sub_band_start_hz(b), layout.sub_band_width_hz() / CHIRP_S);
    (0..chirp_samples(layout))
        .map(|i| {
            let t = i as f64 / layout.fs;
            (edge_weight(t) * (2.0 * PI * (f0 * t + 0.5 * rate * t * t)).sin()) as f32
        })
        .collect()
}

/// The whole burst for `word`: symbol n's chirp from n x [`SLOT_S`] on, silence in the guards.
pub fn waveform(layout: &BurstLayout, word: u32) -> Vec<f32> {
    let slot = (SLOT_S * layout.fs).round() as usize;
    let mut out = vec![0.0f32; slot * (SYMBOLS - 1) + chirp_samples(layout)];
    for (n, &k) in candidates(word).iter().enumerate() {
        let chirp = symbol_chirp(layout, sub_band(n, usize::from(k)));
        out[n * slot..n * slot + chirp.len()].copy_from_slice(&chirp);
    }
    out
}

/// Sub-band `b`'s chirp at complex baseband (mixed down by the band's centre), sampled at
/// `fs_baseband`: (real, imaginary) parts, conjugated for correlation.
pub fn baseband_template(layout: &BurstLayout, b: usize, fs_baseband: f64) -> (Vec<f32>, Vec<f32>) {
    let (offset, rate) = (
        layout.sub_band_start_hz(b) - layout.centre_hz(),
        layout.sub_band_width_hz() / CHIRP_S,
    );
    let n = (CHIRP_S * fs_baseband).round() as usize;
    (0..n)
        .map(|i| {
            let t = i as f64 / fs_baseband;
            let phase = 2.0 * PI * (offset * t + 0.5 * rate * t * t);
            let w = edge_weight(t);
            ((w * phase.cos()) as f32, (-w * phase.sin()) as f32)
        })
        .unzip()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_round_trip_and_are_gray_coded() {
        for w in [0u32, 1, 0xdead_beef, u32::MAX, 0x8000_0001] {
            assert_eq!(word(&candidates(w)), w);
        }
        // Values 0, 1, 3, 2 sit in neighbouring sub-bands 0, 1, 2, 3.
        assert_eq!(candidates(0x1e00_0000)[..4], [0, 1, 2, 3]);
        assert_eq!(candidates(0x4000_0000)[0], 1);
        assert_eq!(candidates(0xc000_0000)[0], 2);
    }

    #[test]
    fn consecutive_symbols_use_disjoint_sub_bands() {
        for n in 0..SYMBOLS - 1 {
            for a in 0..CANDIDATES {
                for b in 0..CANDIDATES {
                    assert_ne!(sub_band(n, a), sub_band(n + 1, b));
                }
            }
        }
    }

    #[test]
    fn waveform_places_each_symbol_in_its_slot() {
        let setup = crate::config::Config::default().setup();
        let layout = BurstLayout::new(&setup);
        let w = waveform(&layout, 0x1234_5678);
        let slot = (SLOT_S * layout.fs) as usize;
        assert_eq!(w.len(), slot * 15 + 960);
        for (n, &k) in candidates(0x1234_5678).iter().enumerate() {
            let chirp = symbol_chirp(&layout, sub_band(n, usize::from(k)));
            assert_eq!(&w[n * slot..n * slot + 960], &chirp[..]);
            assert!(w[n * slot + 960..((n + 1) * slot).min(w.len())]
                .iter()
                .all(|&v| v == 0.0));
        }
    }
}
