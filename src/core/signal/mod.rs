//! Signal processing: the chirp waveforms, the matched filter, its decimator and its fine blocks.

pub mod chirp;
pub mod decimator;
pub mod fine_block;
pub mod matched_filter;
pub mod split;
