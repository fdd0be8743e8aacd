//! The previous fix the daemon gives the locator ([`LocateHints::previous_fix`]): where the
//! tracking filter last stood on firm ground, and how far the fish can be from there now. With
//! four speakers the two exact roots of the pseudoranges can both lie in the water; the solver
//! takes the one alone within this reach, and refuses the fix as `ambiguous` otherwise.
//!
//! The anchor: the track's position and a sphere holding its 95 % ellipsoid (radius
//! sqrt(χ²₃(0.95) · tr P) ≥ the ellipsoid's longest semi-axis), taken after a cycle whose
//! observations passed the filter's gate (`updated`, `excluded`) or that started a fresh track
//! from a verified single fix (`initialised`: the filter's position then is that fix). The reach:
//! that radius plus the top speed (`tracking.initial_speed_sigma_m_s`, or the track's own speed
//! when faster) times the time since. A track that disagreed with its observations (`withheld`),
//! restarted over a disagreement (`reinitialised`), was lost (a search window) or refused a
//! cycle leaves no anchor until a cycle passes its gate again: a stale or diverged track never
//! decides. A cycle that observed nothing (`coasted`) keeps the anchor, its reach growing.
//!
//! [`LocateHints::previous_fix`]: crate::core::arrivals::LocateHints::previous_fix

use crate::core::solution::{chi_square_quantile_upper, PreviousFix};
use crate::core::tracking::{Estimate, Verdict};

/// Where the track last stood on firm ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub position_m: [f64; 3],
    /// A sphere's radius holding the position's 95 % ellipsoid (m).
    pub radius_95_m: f64,
    /// The fastest the fish can move from there (m/s).
    pub speed_m_s: f64,
    /// When (receiver clock, steps taken out; s).
    pub at_local_s: f64,
}

impl Anchor {
    /// The anchor of the track `estimate` at `at_local_s`, the fish at most `top_speed_m_s` fast
    /// (or as fast as the track says it is).
    pub fn of(estimate: &Estimate, at_local_s: f64, top_speed_m_s: f64) -> Anchor {
        let c = &estimate.position_covariance_m2;
        // Not clamped: a NaN or negative trace must leave the reach NaN, which settles nothing.
        let trace_m2 = c[0][0] + c[1][1] + c[2][2];
        let v = estimate.velocity_m_s;
        let speed_m_s = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        Anchor {
            position_m: estimate.position_m,
            radius_95_m: (chi_square_quantile_upper(0.05, 3) * trace_m2).sqrt(),
            // f64::max would drop a NaN speed, and with it the sign of a broken track.
            speed_m_s: if speed_m_s.is_nan() {
                f64::NAN
            } else {
                top_speed_m_s.max(speed_m_s)
            },
            at_local_s,
        }
    }

    /// The previous fix for a recording that starts at `at_local_s`; `None` when its reach is
    /// not a finite number (then it cannot settle anything).
    pub fn previous_fix(&self, at_local_s: f64) -> Option<PreviousFix> {
        let since_s = (at_local_s - self.at_local_s).max(0.0);
        let within_m = self.radius_95_m + self.speed_m_s * since_s;
        (within_m.is_finite() && self.position_m.iter().all(|v| v.is_finite())).then_some(PreviousFix {
            position_m: self.position_m,
            within_m,
        })
    }
}

/// The anchor after a cycle that ended in `verdict`; `current` is the track then (as an anchor).
pub fn after_cycle(previous: Option<Anchor>, verdict: Verdict, current: Option<Anchor>) -> Option<Anchor> {
    match verdict {
        Verdict::Initialised | Verdict::Updated | Verdict::Excluded => current,
        Verdict::Coasted => previous,
        Verdict::NoTrack | Verdict::Withheld | Verdict::Reinitialised => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::solution::ErrorEstimate;

    /// A track at (1, 2, 1.5) with sigma 2 cm on each axis, moving at `velocity`.
    fn estimate(velocity_m_s: [f64; 3]) -> Estimate {
        let s2 = 0.02f64.powi(2);
        Estimate {
            position_m: [1.0, 2.0, 1.5],
            velocity_m_s,
            clock_offset_m: 0.0,
            clock_offset_sigma_m: 0.01,
            drift_ppm: 0.0,
            drift_sigma_ppm: 1.0,
            position_covariance_m2: [[s2, 0.0, 0.0], [0.0, s2, 0.0], [0.0, 0.0, s2]],
            error: ErrorEstimate {
                sigma_m: [0.02; 3],
                horizontal_95_m: 0.049,
                vertical_95_m: 0.039,
            },
        }
    }

    #[test]
    fn the_reach_is_the_tracks_95_percent_sphere_grown_by_the_top_speed() {
        let anchor = Anchor::of(&estimate([0.0; 3]), 100.0, 0.3);
        // sqrt(7.815 * 3 * 0.02^2) = 0.0968 m.
        assert!((anchor.radius_95_m - 0.0968).abs() < 1e-4, "{anchor:?}");
        let now = anchor.previous_fix(100.0).unwrap();
        assert_eq!(now.position_m, [1.0, 2.0, 1.5]);
        assert!((now.within_m - anchor.radius_95_m).abs() < 1e-12);
        let later = anchor.previous_fix(110.0).unwrap();
        assert!((later.within_m - (anchor.radius_95_m + 3.0)).abs() < 1e-12, "{later:?}");
        // A clock read before the anchor's time does not shrink the reach below its error.
        assert_eq!(anchor.previous_fix(90.0), Some(now));
        // A track faster than the top speed grows the reach at its own speed.
        let fast = Anchor::of(&estimate([0.3, 0.4, 0.0]), 100.0, 0.3);
        let reach = fast.previous_fix(110.0).unwrap().within_m;
        assert!((reach - (fast.radius_95_m + 5.0)).abs() < 1e-12, "{reach}");
        // A covariance gone non-finite or negative settles nothing.
        for bad in [f64::NAN, -1.0] {
            let mut broken = estimate([0.0; 3]);
            broken.position_covariance_m2[0][0] = bad;
            assert_eq!(Anchor::of(&broken, 100.0, 0.3).previous_fix(100.0), None, "{bad}");
        }
        let lost = Anchor::of(&estimate([f64::NAN, 0.0, 0.0]), 100.0, 0.3);
        assert_eq!(lost.previous_fix(110.0), None);
    }

    #[test]
    fn only_a_track_that_passed_its_gate_or_started_fresh_anchors_the_next_fix() {
        let old = Anchor::of(&estimate([0.0; 3]), 100.0, 0.3);
        let new = Anchor {
            at_local_s: 110.0,
            ..old
        };
        for (verdict, expected) in [
            (Verdict::Initialised, Some(new)),
            (Verdict::Updated, Some(new)),
            (Verdict::Excluded, Some(new)),
            // Nothing observed: the old anchor, its reach growing with the time since.
            (Verdict::Coasted, Some(old)),
            // Disagreement, a restart over one, or no track: nothing decides.
            (Verdict::Withheld, None),
            (Verdict::Reinitialised, None),
            (Verdict::NoTrack, None),
        ] {
            assert_eq!(after_cycle(Some(old), verdict, Some(new)), expected, "{verdict:?}");
        }
        // After a withheld cycle, the next coasted one does not bring the old anchor back.
        let withheld = after_cycle(Some(old), Verdict::Withheld, Some(new));
        assert_eq!(after_cycle(withheld, Verdict::Coasted, Some(new)), None);
    }
}
