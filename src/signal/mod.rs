//! Signal processing: the chirp waveforms and the matched filter.

pub mod chirp;
pub mod matched_filter;
