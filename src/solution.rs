//! (in progress: the solver lands from its branch)
pub struct Measurement {
    pub speaker: usize,
    pub pseudorange_m: f64,
    pub sigma_m: f64,
}
