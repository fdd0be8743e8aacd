//! The measurement update and its gate.
//!
//! Update: an iterated EKF (Gauss-Newton on the prior and the cycle's observations, with a line
//! search on the MAP cost): each pass linearises every observation at the last iterate and applies
//! them as sequential scalar linear updates from the prior, which is the joint linear update, with
//! no matrix larger than 9x9 and no inversion. Iterating matters here: a fish's predicted position
//! is off by a metre or more after 10 s, a large angle seen from a speaker 2-4 m away. An update
//! that does not converge is not used (the cycle is withheld, [`Withheld::Unconverged`]).
//!
//! Gate: the sum of the normalised innovations squared (NIS) is chi-square with one degree of
//! freedom per observation. A cycle that fails is tried once without each pseudorange in turn: when
//! exactly one exclusion leaves a cycle that passes, that pseudorange is rejected; the depth is never the one excluded (a pressure
//! gauge has no reflections to take, and a weakly determined z lets a depth absorb a range's error
//! as well as the faulty range's exclusion does). Where several exclusions leave a consistent
//! cycle, the best is taken when it explains the cycle 100 times as likely as any other; else
//! (the remaining redundancy cannot tell those speakers' errors apart: with four speakers and no
//! depth the clock adds one redundant equation, enough to see a fault, not to place it) the one
//! whose pseudorange comes out late against the others is taken when it is the only one: a reflection taken for the direct path is always late, and so are nearly all wrong
//! arrivals (src/core/pseudorange.rs: refit failures +0.45 m on average). An early wrong arrival
//! would then be kept and a good one excluded; the evaluation counts how often. Otherwise the
//! whole cycle is withheld and the filter keeps its prediction.

use super::model::{self, Covariance, Observation, State, DRIFT, OFFSET, POSITION};

/// Linearisations at most.
const MAX_PASSES: usize = 24;
/// A Gauss-Newton step (m: position and clock offset) below this ends the iteration.
const CONVERGED_M: f64 = 1e-7;
/// So does a Newton decrement squared (the MAP cost the Gauss-Newton step would still remove: the
/// step's squared Mahalanobis length under the posterior, the gradient's size in the posterior's
/// metric) below this: a millionth of a sigma, where a step in metres may still exceed
/// `CONVERGED_M` along a direction the cycle leaves metres uncertain.
const DECREMENT_CONVERGED: f64 = 1e-12;
/// An iteration out of passes is used when its remaining step is below a tenth of a sigma
/// (decrement squared 0.01); else it has not converged and the update is not used.
const DECREMENT_USABLE: f64 = 1e-2;
/// Below this decrement the full Gauss-Newton step is taken unsearched: J's rounding (its prior
/// term comes through a Cholesky factor of a covariance spanning m² to (µm/s)²) would hide the
/// decrease a line search looks for, and Gauss-Newton converges there.
const SEARCH_ABOVE: f64 = 1e-6;
/// The full Gauss-Newton step is taken when it removes at least this share of the cost it
/// predicts to remove (the cost is near its quadratic model along the step).
const FULL_STEP_RATIO: f64 = 0.75;
/// Armijo's sufficient decrease, as a share of the decrease the gradient predicts.
const ARMIJO: f64 = 1e-4;
/// Backtracking shrinks the step to between these shares of the last one tried.
const SHRINK: (f64, f64) = (0.1, 0.5);
/// Where several exclusions leave a consistent cycle, the best is taken when its NIS is lower
/// than every other's by this much: a likelihood ratio of 100 (2 ln 100).
const IDENTIFY_MARGIN: f64 = 9.21;

/// What an observation came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// A speaker's pseudorange (index into the settings' speakers).
    Speaker(usize),
    #[default]
    Depth,
}

/// One scalar observation with its value and 1-sigma.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scalar {
    pub observation: Observation,
    pub value: f64,
    pub sigma: f64,
    pub source: Source,
}

/// A state after an update, with its NIS over the observations it used.
#[derive(Debug, Clone, Copy)]
pub struct Posterior {
    pub state: State,
    pub covariance: Covariance,
    pub nis: f64,
    /// Whether every number came out finite.
    pub finite: bool,
    /// Whether the iteration reached the MAP cost's minimum (see [`iterated`]).
    pub converged: bool,
}

/// The iterated update of (`state`, `covariance`) by `observations`, skipping index `skip`.
///
/// Gauss-Newton on the MAP cost J (the prior's Mahalanobis distance plus the observations'
/// normalised residuals squared) with a line search along each Gauss-Newton step: the full step
/// when J falls by at least [`FULL_STEP_RATIO`] of what the step's quadratic model predicts (as on
/// a consistent cycle, where this is plain Gauss-Newton), else the minimum of the parabola through
/// J(0), its slope and J at the step tried, backtracked until Armijo's condition holds. Without
/// the line search a prediction 1.4 m off, three good speakers and the receiver nearly coplanar
/// swung between two points 20 m apart for every pass; with a speaker at the receiver's height
/// (its range blind to z to first order) z swung ±0.1 m pass after pass. The posterior is the
/// undamped pass linearised at the last iterate; the iteration ends on a negligible step
/// ([`CONVERGED_M`], or a Newton decrement of [`DECREMENT_CONVERGED`]: the stall test is the
/// gradient, never J's rounding), and `converged` is false when it ends otherwise (out of passes
/// with more than [`DECREMENT_USABLE`] left, or no step lowers J).
pub fn iterated(state: &State, covariance: &Covariance, observations: &[Scalar], skip: Option<usize>) -> Posterior {
    let Some(cost) = MapCost::new(state, covariance, observations, skip) else {
        return plain_gauss_newton(state, covariance, observations, skip);
    };
    let mut at = *state;
    let mut at_cost = cost.at(&at);
    let mut passes = 0;
    loop {
        passes += 1;
        let gauss_newton = pass(state, covariance, observations, skip, &at);
        // J's decrease along the step predicted by its quadratic model; J's slope there is −2×.
        let decrement = at_cost - gauss_newton.nis;
        let negligible = moved(&gauss_newton.state, &at) < CONVERGED_M || decrement < DECREMENT_CONVERGED;
        if !gauss_newton.finite || negligible || passes >= MAX_PASSES {
            return Posterior {
                converged: gauss_newton.finite && (negligible || decrement < DECREMENT_USABLE),
                ..gauss_newton
            };
        }
        let step = gauss_newton.state - at;
        let (mut t, mut trial_cost) = (1.0, cost.at(&gauss_newton.state));
        if decrement > SEARCH_ABOVE && at_cost - trial_cost < FULL_STEP_RATIO * decrement {
            loop {
                // J(t) ≈ J(0) − 2Δt + a t², fitted to the last J(t) tried; its minimum Δ / a.
                let a = (trial_cost - at_cost + 2.0 * decrement * t) / (t * t);
                let next = if a > 0.0 { decrement / a } else { SHRINK.1 * t };
                t = next.clamp(SHRINK.0 * t, if t < 1.0 { SHRINK.1 * t } else { 1.0 });
                trial_cost = cost.at(&(at + step * t));
                if trial_cost <= at_cost - 2.0 * ARMIJO * t * decrement {
                    break;
                }
                if t * moved(&gauss_newton.state, &at) < CONVERGED_M {
                    // No step lowers J although the gradient says one should: J is not smooth
                    // there, or its rounding hides the minimum; no point to settle on.
                    return Posterior {
                        converged: false,
                        ..gauss_newton
                    };
                }
            }
        }
        (at, at_cost) = (at + step * t, trial_cost);
    }
}

/// Plain Gauss-Newton, for a prior whose covariance has no Cholesky factor (no MAP cost to
/// guard the steps with): converged when a step falls below [`CONVERGED_M`].
fn plain_gauss_newton(
    state: &State,
    covariance: &Covariance,
    observations: &[Scalar],
    skip: Option<usize>,
) -> Posterior {
    let mut at = *state;
    for _ in 0..MAX_PASSES {
        let posterior = pass(state, covariance, observations, skip, &at);
        let converged = moved(&posterior.state, &at) < CONVERGED_M;
        if !posterior.finite || converged {
            return Posterior {
                converged: converged && posterior.finite,
                ..posterior
            };
        }
        at = posterior.state;
    }
    Posterior {
        converged: false,
        ..pass(state, covariance, observations, skip, &at)
    }
}

/// How far `to` is from `from`: the larger of the position's move and the clock offset's (m).
fn moved(to: &State, from: &State) -> f64 {
    let step = to - from;
    step.fixed_rows::<3>(POSITION).norm().max(step[OFFSET].abs())
}

/// The MAP cost of the update of a prior by its observations.
struct MapCost<'a> {
    prior: &'a State,
    /// The prior covariance's Cholesky factor, scaled to a unit diagonal by `scale` (its entries
    /// span m² to (µm/s)²); a state the prior fixes (zero variance) is given a unit row, as it
    /// never moves.
    factor: nalgebra::Cholesky<f64, nalgebra::Const<{ model::STATES }>>,
    scale: State,
    observations: &'a [Scalar],
    skip: Option<usize>,
}

impl<'a> MapCost<'a> {
    fn new(prior: &'a State, covariance: &Covariance, observations: &'a [Scalar], skip: Option<usize>) -> Option<Self> {
        let scale = State::from_fn(|i, _| match covariance[(i, i)] {
            v if v > 0.0 => v.sqrt(),
            _ => 1.0,
        });
        let correlation = Covariance::from_fn(|i, j| match (covariance[(i, i)] > 0.0, covariance[(j, j)] > 0.0) {
            (true, true) => covariance[(i, j)] / (scale[i] * scale[j]),
            _ => f64::from(u8::from(i == j)),
        });
        Some(MapCost {
            prior,
            factor: correlation.cholesky()?,
            scale,
            observations,
            skip,
        })
    }

    /// The cost at `x`; not finite where an observation cannot be predicted.
    fn at(&self, x: &State) -> f64 {
        let d = (x - self.prior).component_div(&self.scale);
        let residuals: f64 = self
            .observations
            .iter()
            .enumerate()
            .filter(|(i, _)| Some(*i) != self.skip)
            .map(|(_, o)| ((o.value - o.observation.predict(x).0) / o.sigma).powi(2))
            .sum();
        d.dot(&self.factor.solve(&d)) + residuals
    }
}

/// One linear update from the prior with every observation linearised at `at`.
fn pass(state: &State, covariance: &Covariance, observations: &[Scalar], skip: Option<usize>, at: &State) -> Posterior {
    let (mut x, mut p, mut nis) = (*state, *covariance, 0.0);
    for (_, o) in observations.iter().enumerate().filter(|(i, _)| Some(*i) != skip) {
        let (predicted, row) = o.observation.predict(at);
        let innovation = o.value - predicted - row.dot(&(x - at));
        let variance = row.dot(&(p * row)) + o.sigma * o.sigma;
        x += model::downdate(&mut p, &row, o.sigma) * innovation;
        nis += innovation * innovation / variance;
    }
    let finite = nis.is_finite() && x.iter().all(|v| v.is_finite()) && p[(DRIFT, DRIFT)].is_finite();
    Posterior {
        state: x,
        covariance: p,
        nis,
        finite,
        // One linear update has nothing to converge; `iterated` says whether the iteration did.
        converged: true,
    }
}

/// An observation's innovation against (`state`, `covariance`) and its predicted 1-sigma.
pub fn innovation(o: &Scalar, state: &State, covariance: &Covariance) -> (f64, f64) {
    let (predicted, row) = o.observation.predict(state);
    let variance = row.dot(&(covariance * row)) + o.sigma * o.sigma;
    (o.value - predicted, variance.max(0.0).sqrt())
}

/// What the gate decided.
#[derive(Debug, Clone, Copy)]
pub enum Gated {
    /// Every observation passed.
    Accepted(Posterior),
    /// One observation failed and was left out: its index, innovation (m) and predicted 1-sigma
    /// (m) against the others' estimate.
    Excluded {
        posterior: Posterior,
        index: usize,
        innovation_m: f64,
        sigma_m: f64,
    },
    /// The cycle fails and no single observation explains it: why.
    Withheld(Withheld),
}

/// Why a cycle was withheld.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Withheld {
    /// The update converged and failed the gate, and no single exclusion explains it.
    Inconsistent,
    /// The update with every observation did not converge (nor did an exclusion give a
    /// consistent cycle): its result would be a point the iteration happened to stop at.
    Unconverged,
}

/// Gates and applies `observations`; `thresholds[k]` is the chi-square gate for k degrees of
/// freedom (index 0 unused).
pub fn gate(state: &State, covariance: &Covariance, observations: &[Scalar], thresholds: &[f64]) -> Gated {
    let n = observations.len();
    let full = iterated(state, covariance, observations, None);
    if full.finite && full.converged && full.nis <= thresholds[n] {
        return Gated::Accepted(full);
    }
    // Exclusions that leave a consistent cycle: how many, the two best by NIS, and the late ones.
    let mut consistent = 0;
    let (mut best, mut second_nis) = (None::<(f64, Gated)>, f64::INFINITY);
    let (mut late, mut last_late) = (0, None);
    for index in (0..n).filter(|&i| observations[i].source != Source::Depth) {
        let others = iterated(state, covariance, observations, Some(index));
        if !others.finite || (n > 1 && others.nis > thresholds[n - 1]) {
            continue;
        }
        let (innovation_m, sigma_m) = innovation(&observations[index], &others.state, &others.covariance);
        let excluded = Gated::Excluded {
            posterior: others,
            index,
            innovation_m,
            sigma_m,
        };
        consistent += 1;
        match best {
            Some((nis, _)) if nis <= others.nis => second_nis = second_nis.min(others.nis),
            _ => {
                second_nis = best.map_or(f64::INFINITY, |(nis, _)| nis);
                best = Some((others.nis, excluded));
            }
        }
        if innovation_m > 0.0 {
            late += 1;
            last_late = Some(excluded);
        }
    }
    let chosen = match (best, last_late) {
        (Some((_, excluded)), _) if consistent == 1 => Some(excluded),
        (Some((nis, excluded)), _) if second_nis - nis >= IDENTIFY_MARGIN => Some(excluded),
        (_, Some(excluded)) if late == 1 => Some(excluded),
        _ => None,
    };
    // An exclusion whose update did not converge counts in the choice (its last pass's NIS says
    // whether it would pass) but is never the one used.
    match chosen {
        Some(Gated::Excluded { posterior, .. }) if !posterior.converged => Gated::Withheld(Withheld::Unconverged),
        Some(excluded) => excluded,
        None if full.converged => Gated::Withheld(Withheld::Inconsistent),
        None => Gated::Withheld(Withheld::Unconverged),
    }
}
