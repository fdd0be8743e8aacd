//! Receiver clock tracking: offset and drift rate from the clock bias of accepted fixes.
//!
//! Input: one [`ClockSample`] per accepted fix: the receiver's clock reading, the measured offset
//! of the receiver clock from the transmitter's at that reading (s), and its 1-sigma error.
//! Output: a [`DriftState`] (offset, drift rate in ppm, fixes used, why the latest sample was
//! rejected, if it was) and [`DriftTracker::predict_offset_s`], the correction that keeps the
//! next capture window on the transmission. The estimate is a weighted (1/sigma^2) linear fit over
//! a fixed-capacity ring of recent accepted samples. A sample far from the prediction is rejected
//! and reported, not learned; several consecutive rejected samples that agree with each other are
//! a real clock step, and the tracker re-initialises from them instead of rejecting forever.

use serde::Serialize;

use crate::config::DriftConfig;

/// One measurement of the receiver clock against the transmitter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockSample {
    /// The receiver's clock reading at the measurement (s since the epoch); the daemon takes
    /// the clock's steps out of it, so that a step is not fitted as drift.
    pub at_local_s: f64,
    /// Receiver clock minus transmitter clock (s).
    pub offset_s: f64,
    /// 1-sigma error of `offset_s` (s), weighting the fit.
    pub sigma_s: f64,
}

/// Why a sample was not learned.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, thiserror::Error)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum DriftRejection {
    #[error("the clock sample has a non-finite value or a sigma that is not positive")]
    InvalidSample,
    #[error("the offset is {residual_s:.6} s from the prediction, beyond {limit_s:.6} s")]
    Jump { residual_s: f64, limit_s: f64 },
    #[error("the sample implies a drift of {drift_ppm:.1} ppm, beyond {limit_ppm:.1} ppm")]
    DriftTooHigh { drift_ppm: f64, limit_ppm: f64 },
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriftError {
    #[error("drift.{key}: {problem}")]
    Config { key: &'static str, problem: String },
}

/// What the tracker knows after its latest update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DriftState {
    /// Receiver minus transmitter clock (s) at the latest sample's time, as fitted.
    pub offset_s: f64,
    /// Drift rate (ppm, positive = the receiver runs fast).
    pub drift_ppm: f64,
    /// Samples in the fit.
    pub fixes_used: usize,
    /// Why the latest sample was rejected; `None` when it was learned.
    pub last_update_rejected: Option<DriftRejection>,
    /// Whether the latest sample completed a clock step and re-initialised the tracker.
    pub reinitialized: bool,
}

/// A ring of at most `capacity` samples, allocated once.
#[derive(Debug, Clone)]
struct Ring {
    items: Vec<ClockSample>,
    capacity: usize,
    /// Where the next push goes once the ring is full (the oldest item).
    next: usize,
}

impl Ring {
    fn new(capacity: usize) -> Ring {
        Ring {
            items: Vec::with_capacity(capacity),
            capacity,
            next: 0,
        }
    }

    fn push(&mut self, sample: ClockSample) {
        if self.items.len() < self.capacity {
            self.items.push(sample);
        } else {
            self.items[self.next] = sample;
            self.next = (self.next + 1) % self.capacity;
        }
    }

    fn clear(&mut self) {
        self.items.clear();
        self.next = 0;
    }

    fn is_full(&self) -> bool {
        self.items.len() == self.capacity
    }

    /// The items that stay when one more is pushed.
    fn survivors_of_push(&self) -> impl Iterator<Item = &ClockSample> {
        let skip = if self.is_full() { Some(self.next) } else { None };
        self.items
            .iter()
            .enumerate()
            .filter(move |(i, _)| Some(*i) != skip)
            .map(|(_, s)| s)
    }
}

/// A straight line: offset = offset_at_ref_s + slope * (t - ref_s).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Line {
    ref_s: f64,
    offset_at_ref_s: f64,
    slope: f64,
}

impl Line {
    fn at(&self, t: f64) -> f64 {
        self.offset_at_ref_s + self.slope * (t - self.ref_s)
    }

    fn drift_ppm(&self) -> f64 {
        self.slope * 1e6
    }
}

/// Weighted least-squares line through `samples` (times taken relative to `ref_s` to keep the
/// epoch's 1e9 s out of the sums). One sample, or all at one time, gives a flat line.
fn fit<'a>(samples: impl Iterator<Item = &'a ClockSample>, ref_s: f64) -> Option<Line> {
    let (mut sw, mut st, mut so, mut stt, mut sto) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for s in samples {
        let w = 1.0 / (s.sigma_s * s.sigma_s);
        let t = s.at_local_s - ref_s;
        sw += w;
        st += w * t;
        so += w * s.offset_s;
        stt += w * t * t;
        sto += w * t * s.offset_s;
    }
    if sw <= 0.0 {
        return None;
    }
    let spread = stt * sw - st * st;
    // Spread relative to the time scale: below this the slope is numerically meaningless.
    let slope = if spread > 1e-12 * sw * sw {
        (sw * sto - st * so) / spread
    } else {
        0.0
    };
    Some(Line {
        ref_s,
        offset_at_ref_s: (so - slope * st) / sw,
        slope,
    })
}

#[derive(Debug, Clone)]
pub struct DriftTracker {
    max_jump_s: f64,
    max_drift_ppm: f64,
    accepted: Ring,
    /// The consecutive rejected jumps since the last accepted sample; its capacity is
    /// `reinit_after`.
    jumps: Ring,
    line: Option<Line>,
    state: DriftState,
}

impl DriftTracker {
    pub fn new(config: &DriftConfig) -> Result<DriftTracker, DriftError> {
        let bad = |key, problem: String| Err(DriftError::Config { key, problem });
        if config.window < 2 {
            return bad("window", format!("{} must be at least 2", config.window));
        }
        if !(2..=config.window).contains(&config.reinit_after) {
            return bad(
                "reinit_after",
                format!(
                    "{} must be between 2 and window ({})",
                    config.reinit_after, config.window
                ),
            );
        }
        if !(config.max_jump_s.is_finite() && config.max_jump_s > 0.0) {
            return bad("max_jump_s", format!("{} must be positive", config.max_jump_s));
        }
        if !(config.max_drift_ppm.is_finite() && config.max_drift_ppm > 0.0) {
            return bad("max_drift_ppm", format!("{} must be positive", config.max_drift_ppm));
        }
        Ok(DriftTracker {
            max_jump_s: config.max_jump_s,
            max_drift_ppm: config.max_drift_ppm,
            accepted: Ring::new(config.window),
            jumps: Ring::new(config.reinit_after),
            line: None,
            state: DriftState {
                offset_s: 0.0,
                drift_ppm: 0.0,
                fixes_used: 0,
                last_update_rejected: None,
                reinitialized: false,
            },
        })
    }

    pub fn state(&self) -> &DriftState {
        &self.state
    }

    /// The receiver's offset from the transmitter expected at `at_local_s` (s); 0 before any
    /// sample (the clock is taken as NTP-set).
    pub fn predict_offset_s(&self, at_local_s: f64) -> f64 {
        self.line.map_or(0.0, |line| line.at(at_local_s))
    }

    /// Learns `sample`, or rejects it and says why.
    pub fn update(&mut self, sample: ClockSample) -> &DriftState {
        let valid = sample.at_local_s.is_finite()
            && sample.offset_s.is_finite()
            && sample.sigma_s.is_finite()
            && sample.sigma_s > 0.0;
        let outcome = if valid {
            self.learn(sample)
        } else {
            Err(DriftRejection::InvalidSample)
        };
        self.state.reinitialized = false;
        match outcome {
            Ok(()) => {
                self.jumps.clear();
                self.state.last_update_rejected = None;
            }
            Err(rejection @ DriftRejection::Jump { .. }) => {
                self.jumps.push(sample);
                self.state.last_update_rejected = Some(rejection);
                if self.jumps.is_full() && self.reinitialize_from_jumps() {
                    self.state.reinitialized = true;
                    self.state.last_update_rejected = None;
                }
            }
            Err(rejection) => self.state.last_update_rejected = Some(rejection),
        }
        if let Some(line) = self.line {
            self.state.offset_s = line.at(sample.at_local_s);
            self.state.drift_ppm = line.drift_ppm();
        }
        self.state.fixes_used = self.accepted.items.len();
        &self.state
    }

    /// Learns `sample` wherever it lies, keeping the learned drift rate: a search found the
    /// transmission away from the prediction, so the clock was stepped (or never right), which
    /// moves the offset, not the crystal's rate. The fit so far moves by the step.
    pub fn step_to(&mut self, sample: ClockSample) -> &DriftState {
        if let (Some(line), true) = (self.line, sample.at_local_s.is_finite() && sample.offset_s.is_finite()) {
            let step_s = sample.offset_s - line.at(sample.at_local_s);
            self.accepted.items.iter_mut().for_each(|s| s.offset_s += step_s);
            self.line = Some(Line {
                offset_at_ref_s: line.offset_at_ref_s + step_s,
                ..line
            });
        }
        self.jumps.clear();
        self.update(sample)
    }

    /// Adds `sample` to the fit if it agrees with the prediction and keeps the drift plausible.
    fn learn(&mut self, sample: ClockSample) -> Result<(), DriftRejection> {
        if let Some(line) = self.line {
            let residual_s = sample.offset_s - line.at(sample.at_local_s);
            // With a single sample the drift is unknown: allow for the largest plausible one.
            let drift_allowance_s = if self.accepted.items.len() == 1 {
                self.max_drift_ppm * 1e-6 * (sample.at_local_s - line.ref_s).abs()
            } else {
                0.0
            };
            let limit_s = self.max_jump_s + drift_allowance_s;
            if residual_s.abs() > limit_s {
                return Err(DriftRejection::Jump { residual_s, limit_s });
            }
        }
        let candidate = fit(
            self.accepted.survivors_of_push().chain(std::iter::once(&sample)),
            sample.at_local_s,
        )
        .ok_or(DriftRejection::InvalidSample)?;
        self.check_drift(&candidate)?;
        self.accepted.push(sample);
        self.line = Some(candidate);
        Ok(())
    }

    fn check_drift(&self, line: &Line) -> Result<(), DriftRejection> {
        let drift_ppm = line.drift_ppm();
        if drift_ppm.abs() > self.max_drift_ppm {
            return Err(DriftRejection::DriftTooHigh {
                drift_ppm,
                limit_ppm: self.max_drift_ppm,
            });
        }
        Ok(())
    }

    /// Treats the full ring of consecutive jumps as a clock step if they agree with each other.
    /// A step moves the offset, not the crystal's rate: when the jumps fit the old drift plus a
    /// constant step, the old samples are shifted by the step and kept, so the drift estimate
    /// carries over; otherwise the fit restarts from the jumps alone. Returns whether it did either.
    fn reinitialize_from_jumps(&mut self) -> bool {
        let Some(latest) = self.jumps.items.iter().map(|s| s.at_local_s).reduce(f64::max) else {
            return false;
        };
        let consistent = |line: &Line| {
            self.jumps
                .items
                .iter()
                .all(|s| (s.offset_s - line.at(s.at_local_s)).abs() <= self.max_jump_s)
        };
        if let Some(old) = self.line {
            let weights: f64 = self.jumps.items.iter().map(|s| 1.0 / (s.sigma_s * s.sigma_s)).sum();
            let step_s = self
                .jumps
                .items
                .iter()
                .map(|s| (s.offset_s - old.at(s.at_local_s)) / (s.sigma_s * s.sigma_s))
                .sum::<f64>()
                / weights;
            let stepped = Line {
                offset_at_ref_s: old.offset_at_ref_s + step_s,
                ..old
            };
            if consistent(&stepped) {
                for s in self.accepted.items.iter_mut() {
                    s.offset_s += step_s;
                }
                for &s in &self.jumps.items {
                    self.accepted.push(s);
                }
                self.jumps.clear();
                self.line = fit(self.accepted.items.iter(), latest);
                return true;
            }
        }
        match fit(self.jumps.items.iter(), latest) {
            Some(line) if consistent(&line) && self.check_drift(&line).is_ok() => {
                self.accepted.clear();
                for &s in &self.jumps.items {
                    self.accepted.push(s);
                }
                self.jumps.clear();
                self.line = Some(line);
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const START: f64 = 1_797_000_000.0;
    const PERIOD: f64 = 10.0;
    /// The clock bias of a fix is good to ~20 us (3 cm of pseudorange).
    const SIGMA: f64 = 20e-6;

    fn config() -> DriftConfig {
        crate::config::Config::default().drift
    }

    fn tracker() -> DriftTracker {
        DriftTracker::new(&config()).unwrap()
    }

    /// A receiver with offset `offset0` at START drifting at `ppm`, measured with SIGMA noise.
    struct Receiver {
        offset0: f64,
        ppm: f64,
        noise: Normal<f64>,
        rng: ChaCha8Rng,
    }

    impl Receiver {
        fn new(offset0: f64, ppm: f64, seed: u64) -> Receiver {
            Receiver {
                offset0,
                ppm,
                noise: Normal::new(0.0, SIGMA).unwrap(),
                rng: ChaCha8Rng::seed_from_u64(seed),
            }
        }

        fn true_offset(&self, cycle: usize) -> f64 {
            self.offset0 + self.ppm * 1e-6 * cycle as f64 * PERIOD
        }

        fn sample(&mut self, cycle: usize) -> ClockSample {
            ClockSample {
                at_local_s: START + cycle as f64 * PERIOD,
                offset_s: self.true_offset(cycle) + self.noise.sample(&mut self.rng),
                sigma_s: SIGMA,
            }
        }
    }

    #[test]
    fn fifty_ppm_is_learned_within_half_a_ppm_after_twenty_fixes() {
        for seed in 0..20 {
            let mut rx = Receiver::new(0.0123, 50.0, seed);
            let mut t = tracker();
            for cycle in 0..20 {
                let state = t.update(rx.sample(cycle));
                assert_eq!(state.last_update_rejected, None, "seed {seed} cycle {cycle}");
            }
            let state = *t.state();
            assert!((state.drift_ppm - 50.0).abs() < 0.5, "seed {seed}: {state:?}");
            assert_eq!(state.fixes_used, 20);
            let predicted = t.predict_offset_s(START + 25.0 * PERIOD);
            assert!((predicted - rx.true_offset(25)).abs() < 50e-6, "seed {seed}");
        }
    }

    #[test]
    fn the_ring_never_grows_beyond_the_window() {
        let mut rx = Receiver::new(0.0, 50.0, 1);
        let mut t = tracker();
        let capacity = t.accepted.items.capacity();
        for cycle in 0..500 {
            t.update(rx.sample(cycle));
        }
        assert_eq!(t.state().fixes_used, config().window);
        assert_eq!(t.accepted.items.capacity(), capacity);
        assert!((t.state().drift_ppm - 50.0).abs() < 0.5);
    }

    #[test]
    fn a_single_five_ms_outlier_is_rejected_and_not_learned() {
        let mut rx = Receiver::new(0.0, 50.0, 2);
        let mut t = tracker();
        for cycle in 0..10 {
            t.update(rx.sample(cycle));
        }
        let before = *t.state();
        let mut outlier = rx.sample(10);
        outlier.offset_s += 0.005;
        let state = *t.update(outlier);
        assert!(
            matches!(state.last_update_rejected, Some(DriftRejection::Jump { residual_s, .. }) if (residual_s - 0.005).abs() < 1e-4),
            "{state:?}"
        );
        assert_eq!(state.fixes_used, before.fixes_used);
        assert_eq!(state.drift_ppm, before.drift_ppm);
        // The next good sample is learned and the jump count starts again.
        let state = *t.update(rx.sample(11));
        assert_eq!(state.last_update_rejected, None);
        assert!(t.jumps.items.is_empty());
    }

    #[test]
    fn a_hundred_second_step_reinitialises_without_touching_the_drift() {
        let n = config().reinit_after;
        let mut rx = Receiver::new(0.0, 50.0, 3);
        let mut t = tracker();
        for cycle in 0..20 {
            t.update(rx.sample(cycle));
        }
        let before = *t.state();
        rx.offset0 += 100.0;
        for cycle in 20..20 + n - 1 {
            let state = *t.update(rx.sample(cycle));
            assert!(matches!(state.last_update_rejected, Some(DriftRejection::Jump { .. })));
            assert!(!state.reinitialized);
            assert_eq!(
                state.drift_ppm, before.drift_ppm,
                "a rejected step must not move the drift"
            );
        }
        let state = *t.update(rx.sample(20 + n - 1));
        assert!(state.reinitialized, "{state:?}");
        assert_eq!(state.last_update_rejected, None);
        assert!((state.drift_ppm - 50.0).abs() < 0.5, "{state:?}");
        assert!((state.offset_s - rx.true_offset(20 + n - 1)).abs() < 50e-6, "{state:?}");
        for cycle in 20 + n..60 {
            let state = *t.update(rx.sample(cycle));
            assert_eq!(state.last_update_rejected, None, "cycle {cycle}");
            assert!((state.drift_ppm - 50.0).abs() < 0.5, "cycle {cycle}: {state:?}");
        }
    }

    #[test]
    fn a_step_with_a_new_drift_restarts_from_the_jumps_alone() {
        let n = config().reinit_after;
        let mut rx = Receiver::new(0.0, 50.0, 4);
        let mut t = tracker();
        for cycle in 0..20 {
            t.update(rx.sample(cycle));
        }
        // A different receiver clock, e.g. after a reboot: stepped, and drifting at -300 ppm.
        let mut other = Receiver::new(-40.0, -300.0, 5);
        for cycle in 20..20 + n {
            t.update(other.sample(cycle));
        }
        let state = *t.state();
        assert!(state.reinitialized, "{state:?}");
        assert_eq!(state.fixes_used, n);
        assert!((state.drift_ppm + 300.0).abs() < 5.0, "{state:?}");
        for cycle in 20 + n..50 {
            t.update(other.sample(cycle));
        }
        assert!((t.state().drift_ppm + 300.0).abs() < 0.5, "{:?}", t.state());
    }

    #[test]
    fn a_fast_500_ppm_drift_is_learned() {
        let mut rx = Receiver::new(0.0, 500.0, 6);
        let mut t = tracker();
        for cycle in 0..20 {
            let state = t.update(rx.sample(cycle));
            assert_eq!(state.last_update_rejected, None, "cycle {cycle}");
        }
        assert!((t.state().drift_ppm - 500.0).abs() < 0.5);
    }

    #[test]
    fn an_implausible_drift_is_rejected_and_never_reinitialises() {
        let mut rx = Receiver::new(0.0, 1100.0, 7);
        let mut t = tracker();
        t.update(rx.sample(0));
        let state = *t.update(rx.sample(1));
        assert!(
            matches!(state.last_update_rejected, Some(DriftRejection::DriftTooHigh { drift_ppm, .. }) if drift_ppm > 1000.0),
            "{state:?}"
        );
        for cycle in 2..30 {
            let state = *t.update(rx.sample(cycle));
            assert!(state.last_update_rejected.is_some(), "cycle {cycle}");
            assert!(!state.reinitialized);
            assert_eq!(state.drift_ppm, 0.0);
        }
    }

    #[test]
    fn random_outliers_do_not_bias_the_estimate() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut rx = Receiver::new(0.5, -80.0, 9);
        let mut t = tracker();
        let mut rejected = 0;
        for cycle in 0..300 {
            let mut s = rx.sample(cycle);
            if cycle > 5 && rng.gen_bool(0.1) {
                s.offset_s += rng.gen_range(0.003..0.05) * if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            }
            if t.update(s).last_update_rejected.is_some() {
                rejected += 1;
            }
        }
        assert!(rejected > 10);
        assert!((t.state().drift_ppm + 80.0).abs() < 0.5, "{:?}", t.state());
    }

    #[test]
    fn a_step_to_a_searched_offset_is_learned_at_once_and_keeps_the_drift() {
        let mut t = tracker();
        let mut rx = Receiver::new(0.0, 40.0, 7);
        for cycle in 0..20 {
            t.update(rx.sample(cycle));
        }
        let before = t.state().drift_ppm;
        let mut found = rx.sample(20);
        found.offset_s += 3.0;
        let state = *t.step_to(found);
        assert_eq!(state.last_update_rejected, None);
        assert!((state.offset_s - found.offset_s).abs() < 1e-5, "{state:?}");
        assert!((state.drift_ppm - before).abs() < 0.5, "{state:?} vs {before}");
        // The next normal sample, three seconds on, is no jump.
        let mut next = rx.sample(21);
        next.offset_s += 3.0;
        assert_eq!(t.update(next).last_update_rejected, None);
        // From nothing, a step starts the fit.
        let mut cold = tracker();
        assert!((cold.step_to(found).offset_s - found.offset_s).abs() < 1e-9);
    }

    #[test]
    fn invalid_samples_and_config_are_refused() {
        let mut t = tracker();
        let state = *t.update(ClockSample {
            at_local_s: START,
            offset_s: f64::NAN,
            sigma_s: SIGMA,
        });
        assert_eq!(state.last_update_rejected, Some(DriftRejection::InvalidSample));
        assert_eq!(state.fixes_used, 0);
        assert_eq!(t.predict_offset_s(START), 0.0);
        let mut c = config();
        c.reinit_after = 1;
        let e = DriftTracker::new(&c).unwrap_err().to_string();
        assert!(e.contains("drift.reinit_after"), "{e}");
    }
}
