//! Signal processing: the chirp waveforms, the matched filter and its fine blocks.

pub mod chirp;
pub mod fine_block;
pub mod matched_filter;
