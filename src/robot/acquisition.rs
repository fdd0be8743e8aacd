//! Acquisition: whether the daemon knows where the transmission falls (tracking, normal
//! windows) or must look for it (searching, a window of a whole period and more), as a GPS
//! receiver cold-starts.
//!
//! Input: after each cycle, what its window gave ([`WindowOutcome`]). Output: the state the next
//! window is captured in, and whether the clock offset is known only modulo the period.
//!
//! The rule: a normal window confirms the tracking when it gives an accepted fix. Unconfirmed
//! tracking (at start, and right after a search found the transmission) searches at its first
//! window without a fix; confirmed tracking after `lost_after_cycles` consecutive windows
//! without one. So a clock that is right (NTP-set) costs nothing: its first window fixes and
//! the run is the one it was without acquisition; a wrong clock costs one period before the
//! search. Only an accepted fix counts as hearing the sequence: a window at the edge of the
//! transmission holds part of it, and its "only 2 speakers heard" says nothing about where the
//! rest is. A search window without a fix searches again. A capture that failed is no window
//! at all (a device away, an overrun): it says nothing about where the transmission is and
//! changes nothing.
//!
//! Period ambiguity: a periodic transmission gives the clock offset modulo the period, so a
//! search takes the value nearest the offset the daemon expected ([`offset_nearest`]: the
//! tracker's prediction plus the clock steps measured since it last learned an offset; 0 before
//! any). That expectation is anchored only when the clock was known right at start (NTP had set
//! it, [`Acquisition::with_clock_right_at_start`]): every change since is then a measured step or
//! the tracked drift, so the period is known. Otherwise the offset stays `period_ambiguous` from
//! the search on: nothing in the tank tells which period the transmitter was in. (Normal windows
//! make the schedule's standing assumption, a clock within the capture window's slack of right,
//! and are not flagged.)

use serde::Serialize;

use crate::config::AcquisitionConfig;

/// What kind of window the daemon captures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum AcquisitionState {
    /// Normal windows around the expected transmission; commands act on their fixes.
    Tracking,
    /// Search windows covering a whole period; their fixes only set the clock.
    Searching,
}

impl AcquisitionState {
    pub fn name(self) -> &'static str {
        match self {
            AcquisitionState::Tracking => "tracking",
            AcquisitionState::Searching => "searching",
        }
    }
}

/// What a window gave, for [`Acquisition::after_window`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowOutcome {
    /// An accepted fix.
    Fix,
    /// A recording without an accepted fix.
    NoFix,
    /// The capture failed: there was no recording.
    NotCaptured,
}

#[derive(Debug, Clone)]
pub struct Acquisition {
    lost_after_cycles: u32,
    state: AcquisitionState,
    /// Whether a normal window has fixed since the start or the latest search.
    confirmed: bool,
    /// Consecutive normal windows without an accepted fix.
    misses: u32,
    clock_right_at_start: bool,
    period_ambiguous: bool,
}

impl Acquisition {
    /// Starts tracking, unconfirmed: the first normal window decides.
    pub fn new(config: &AcquisitionConfig) -> Acquisition {
        Acquisition {
            lost_after_cycles: config.lost_after_cycles.max(1),
            state: AcquisitionState::Tracking,
            confirmed: false,
            misses: 0,
            clock_right_at_start: false,
            period_ambiguous: false,
        }
    }

    /// The clock was known right at start (NTP had set it): a search's offset, taken nearest
    /// the expected one, is then not ambiguous.
    pub fn with_clock_right_at_start(mut self) -> Acquisition {
        self.clock_right_at_start = true;
        self
    }

    /// The state the next window is captured in.
    pub fn state(&self) -> AcquisitionState {
        self.state
    }

    /// Whether the clock offset came from a search, so whole periods of it are unknown.
    pub fn period_ambiguous(&self) -> bool {
        self.period_ambiguous
    }

    /// Takes the outcome of the window just captured in [`Acquisition::state`]; returns the
    /// state of the next one.
    pub fn after_window(&mut self, outcome: WindowOutcome) -> AcquisitionState {
        match (self.state, outcome) {
            (_, WindowOutcome::NotCaptured) => {}
            (AcquisitionState::Searching, WindowOutcome::Fix) => {
                self.state = AcquisitionState::Tracking;
                self.confirmed = false;
                self.misses = 0;
                self.period_ambiguous = !self.clock_right_at_start;
            }
            (AcquisitionState::Searching, WindowOutcome::NoFix) => {}
            (AcquisitionState::Tracking, WindowOutcome::Fix) => {
                self.confirmed = true;
                self.misses = 0;
            }
            (AcquisitionState::Tracking, WindowOutcome::NoFix) => {
                self.misses += 1;
                if !self.confirmed || self.misses >= self.lost_after_cycles {
                    self.state = AcquisitionState::Searching;
                }
            }
        }
        self.state
    }
}

/// `offset_s` less the whole periods that bring it nearest `expected_s`: within half a period
/// of it.
pub fn offset_nearest(offset_s: f64, expected_s: f64, period_s: f64) -> f64 {
    let from_expected_s = offset_s - expected_s;
    expected_s + from_expected_s - period_s * (from_expected_s / period_s).round()
}

#[cfg(test)]
mod tests {
    use super::AcquisitionState::{Searching, Tracking};
    use super::*;

    fn acquisition(lost_after_cycles: u32) -> Acquisition {
        Acquisition::new(&AcquisitionConfig { lost_after_cycles })
    }

    /// The states after each window's outcome: true for a fix.
    fn states(a: &mut Acquisition, fixes: &[bool]) -> Vec<AcquisitionState> {
        fixes
            .iter()
            .map(|&f| a.after_window(if f { WindowOutcome::Fix } else { WindowOutcome::NoFix }))
            .collect()
    }

    #[test]
    fn a_right_clock_tracks_from_the_first_window() {
        let mut a = acquisition(3);
        assert_eq!(a.state(), Tracking);
        assert_eq!(states(&mut a, &[true, true, false, false, true]), [Tracking; 5]);
        assert!(!a.period_ambiguous());
    }

    #[test]
    fn a_first_window_without_a_fix_searches_until_a_fix() {
        let mut a = acquisition(3);
        assert_eq!(
            states(&mut a, &[false, false, false, true, true]),
            [Searching, Searching, Searching, Tracking, Tracking]
        );
        assert!(a.period_ambiguous());
    }

    #[test]
    fn confirmed_tracking_is_lost_after_the_configured_misses_in_a_row() {
        let mut a = acquisition(3);
        assert_eq!(
            states(&mut a, &[true, false, false, true, false, false, false]),
            [Tracking, Tracking, Tracking, Tracking, Tracking, Tracking, Searching]
        );
        let mut once = acquisition(1);
        assert_eq!(states(&mut once, &[true, false]), [Tracking, Searching]);
    }

    #[test]
    fn the_first_normal_window_after_a_search_must_fix() {
        let mut a = acquisition(3);
        // Lost, found, and the found transmission's first normal window gives nothing.
        assert_eq!(
            states(&mut a, &[true, false, false, false, true, false]),
            [Tracking, Tracking, Tracking, Searching, Tracking, Searching]
        );
        // Confirmed after a search: three misses again.
        assert_eq!(
            states(&mut a, &[true, true, false, false, false]),
            [Tracking, Tracking, Tracking, Tracking, Searching]
        );
    }

    #[test]
    fn a_failed_capture_changes_nothing() {
        let mut a = acquisition(2);
        assert_eq!(a.after_window(WindowOutcome::NotCaptured), Tracking);
        assert_eq!(states(&mut a, &[true, false]), [Tracking, Tracking]);
        for _ in 0..5 {
            assert_eq!(a.after_window(WindowOutcome::NotCaptured), Tracking);
        }
        assert_eq!(states(&mut a, &[false]), [Searching]);
        assert_eq!(a.after_window(WindowOutcome::NotCaptured), Searching);
        assert!(!a.period_ambiguous());
    }

    #[test]
    fn the_offset_is_taken_nearest_the_expected_one_modulo_the_period() {
        for (offset, expected, got_expected) in [
            (1.5, 0.0, 1.5),
            (-1.5, 0.0, -1.5),
            (4.0, 0.0, 4.0),
            (123.0, 0.0, 3.0),
            (8.0, 0.0, -2.0),
            // A step of -7 s measured: the search's +3 s is -7 s.
            (3.0, -7.0, -7.0),
            (13.002, -6.999, -6.998),
        ] {
            let got = offset_nearest(offset, expected, 10.0);
            assert!((got - got_expected).abs() < 1e-9, "{offset} near {expected}: {got}");
        }
    }

    #[test]
    fn a_clock_right_at_start_leaves_no_period_ambiguity() {
        let mut a = acquisition(3).with_clock_right_at_start();
        assert_eq!(states(&mut a, &[false, true]), [Searching, Tracking]);
        assert!(!a.period_ambiguous());
    }
}
