//! What the fin modules' tests share: the default timing, fins on the real clock, and when the
//! fins went safe.
//!
//! Input: the default config. Output: fin configs, [`SimFins`] with their [`SharedFins`], and
//! the time of the last pin change.

use std::sync::Arc;

use crate::config::{Config, FinsConfig};
use crate::robot::clock::SystemClock;

use super::{SharedFins, SimFins};

/// A wall-clock reading for tests on a simulated clock.
pub const START: f64 = 1_797_000_000.0;

pub fn config() -> FinsConfig {
    Config::default().fins
}

/// Fins that stay on while commanded (duty 1), so the moment they go safe is a transition.
pub fn steady_config() -> FinsConfig {
    let mut c = config();
    for pattern in [&mut c.tail, &mut c.left, &mut c.right] {
        pattern.duty = 1.0;
    }
    c
}

/// Simulated fins timed by the system clock, for tests of threads, panics and signals.
pub fn real() -> (SimFins, Arc<SharedFins>) {
    let pins = SimFins::new(Arc::new(SystemClock));
    let shared = SharedFins::new(pins.clone());
    (pins, shared)
}

/// The time since which every fin has been off (its last transition), asserting they are.
pub fn safe_since(pins: &SimFins) -> f64 {
    assert!(!pins.levels().any(), "fins still on: {:?}", pins.levels());
    pins.transitions().last().expect("the fins were never on").time_s
}
