//! The addressed command burst (docs/COMMANDS.md): a 32-bit frame in 16 chirp-FSK symbols,
//! played by the command speaker after the localization sequence and heard from a fix.
//!
//! Stages, each its own module: [`frame`] (fields ↔ 32-bit word with its CRC) →
//! [`modulation`] (word ↔ one of four sub-band chirps per symbol; the waveform) → played, then
//! [`baseband`] (recording → the burst band at complex baseband, decimated) → [`demodulator`]
//! (baseband → each symbol's scores → word, margins, whether a burst was heard).
//!
//! [`BurstLayout`] is the geometry they share: the band, its sub-bands, the symbol timing.

pub mod baseband;
pub mod demodulator;
pub mod frame;
pub mod modulation;

use crate::core::setup::Setup;

/// Symbols in a burst (2 bits each: the 32-bit word).
pub const SYMBOLS: usize = 16;
/// Sub-bands the burst band is cut into.
pub const SUB_BANDS: usize = 8;
/// Sub-band groups: symbol n uses the sub-bands of parity n mod 2.
pub const GROUPS: usize = 2;
/// Candidates per symbol (the sub-bands of its group).
pub const CANDIDATES: usize = SUB_BANDS / GROUPS;
/// One symbol's chirp (s).
pub const CHIRP_S: f64 = 0.020;
/// One symbol's slot: its chirp and the guard after it (s).
pub const SLOT_S: f64 = 0.025;
/// The raised-cosine edges of each chirp (s): they keep its spectrum inside its sub-band.
pub const EDGE_S: f64 = 0.0005;
/// The burst from its first symbol's start to its last symbol's slot end (s).
pub const BURST_S: f64 = SYMBOLS as f64 * SLOT_S;

/// Where a burst's sub-bands lie and when its symbols start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BurstLayout {
    pub fs: f64,
    pub start_hz: f64,
    pub end_hz: f64,
    /// First symbol's start, s after the transmission's start.
    pub at_s: f64,
}

impl BurstLayout {
    pub fn new(setup: &Setup) -> BurstLayout {
        let burst = &setup.commands.burst;
        BurstLayout {
            fs: setup.fs(),
            start_hz: burst.start_hz,
            end_hz: burst.end_hz,
            at_s: burst.at_s,
        }
    }

    pub fn sub_band_width_hz(&self) -> f64 {
        (self.end_hz - self.start_hz) / SUB_BANDS as f64
    }

    /// Lower edge of sub-band `b` (Hz).
    pub fn sub_band_start_hz(&self, b: usize) -> f64 {
        self.start_hz + b as f64 * self.sub_band_width_hz()
    }

    pub fn centre_hz(&self) -> f64 {
        0.5 * (self.start_hz + self.end_hz)
    }

    /// Symbol `n`'s start, s after the burst's start.
    pub fn symbol_offset_s(n: usize) -> f64 {
        n as f64 * SLOT_S
    }
}
