//! The measurement update and its gate.
//!
//! Update: an iterated EKF (Gauss-Newton on the prior and the cycle's observations, with a line
//! search on the MAP cost): each pass linearises every observation at the last iterate and applies
//! them as sequential scalar linear updates from the prior, which is the joint linear update, with
//! no matrix larger than 9x9 and no inversion. Iterating matters here: a fish's predicted position
//! is off by a metre or more after 10 s, a large angle seen from a speaker 2-4 m away. An update
//! that does not converge is not used (the cycle is withheld, [`Withheld::Unconverged`]).
//!
//! Gate (docs/TRACKING.md §7 derives it): a cycle is suspect when the sum of its normalised
//! innovations squared (NIS, chi-square with one degree of freedom per observation) fails its
//! bound, or when one pseudorange's w-statistic (its residual over its own 1-sigma: Baarda's test,
//! one degree of freedom where the NIS spreads a bias over all of them) exceeds the one-sided bound
//! at α over the pseudoranges ([`Thresholds`]). A suspect cycle is tried once without each
//! pseudorange in turn: when exactly one exclusion leaves a consistent cycle, or exactly one of the
//! consistent ones leaves its pseudorange late (a reflection taken for the direct path is always
//! late, and so are nearly all wrong arrivals: src/core/pseudorange.rs, refit failures +0.45 m on
//! average), or one late exclusion explains the cycle 100 times as likely as every other late one,
//! that pseudorange is rejected; the depth is never the one excluded (a pressure gauge has no
//! reflections to take, and a weakly determined z lets a depth absorb a range's error as well as
//! the faulty range's exclusion does). Otherwise the cycle is withheld and the filter keeps its
//! prediction: with four speakers and no depth the clock adds one redundant equation, enough to see
//! a fault, not to place it, unless its sign does. An update that passes is then probed for a
//! second minimum (the position mirrored through three speakers' plane, which keeps their ranges):
//! one within the identification margin withholds the cycle as [`Withheld::Ambiguous`].

use super::model::{self, Covariance, Observation, State, DRIFT, OFFSET, POSITION};
use super::MAX_OBSERVATIONS;
use crate::core::solution::chi_square_quantile_upper;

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
pub const IDENTIFY_MARGIN: f64 = 9.21;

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
    iterated_from(&cost, state, covariance, observations, skip, state)
}

/// [`iterated`] with its first linearisation at `start` rather than at the prior.
fn iterated_from(
    cost: &MapCost,
    state: &State,
    covariance: &Covariance,
    observations: &[Scalar],
    skip: Option<usize>,
    start: &State,
) -> Posterior {
    let mut at = *start;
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
    /// The update passed, but the MAP cost has a second minimum (the position mirrored through
    /// three speakers' plane) within the identification margin of the first: the cycle cannot
    /// say which is the receiver.
    Ambiguous,
}

/// The gate's bounds, per count of observations (index 0 unused).
#[derive(Debug, Clone, Copy)]
pub struct Thresholds {
    /// The chi-square bound on the NIS of k observations.
    pub nis: [f64; MAX_OBSERVATIONS + 1],
    /// The bound on one pseudorange's w-statistic when k pseudoranges are tested, one-sided (a
    /// reflection is late): the normal quantile at α / k, so that k tests of a consistent cycle
    /// raise a false alarm with probability α at most.
    pub late: [f64; MAX_OBSERVATIONS + 1],
}

impl Thresholds {
    /// Bounds for a consistent cycle to pass with probability `pass_probability` (1 − α).
    pub fn new(pass_probability: f64) -> Thresholds {
        let alpha = 1.0 - pass_probability;
        let (mut nis, mut late) = ([f64::NAN; MAX_OBSERVATIONS + 1], [f64::NAN; MAX_OBSERVATIONS + 1]);
        for k in 1..=MAX_OBSERVATIONS {
            nis[k] = chi_square_quantile_upper(alpha, k);
            // One-sided at α / k is the two-sided quantile at 2α / k.
            late[k] = chi_square_quantile_upper(2.0 * alpha / k as f64, 1).sqrt();
        }
        Thresholds { nis, late }
    }
}

/// Baarda's w-statistic of each pseudorange at the converged `posterior` (depth entries NaN):
/// the residual over its own 1-sigma, ê / √(σ² − h P hᵀ), which is also the normalised
/// innovation of that pseudorange against the others' estimate. A bias Δ on pseudorange j moves
/// w_j by √r_j Δ / σ_j (r_j = 1 − h P hᵀ / σ², its redundancy number) and every other w_i by
/// ρ_ij as much; it is the most powerful test of a bias on one observation. A pseudorange with no
/// redundancy (r below 1e-9) cannot be tested: NaN.
pub fn w_statistics(posterior: &Posterior, observations: &[Scalar]) -> [f64; MAX_OBSERVATIONS] {
    let mut w = [f64::NAN; MAX_OBSERVATIONS];
    for (w, o) in w.iter_mut().zip(observations) {
        if o.source == Source::Depth {
            continue;
        }
        let (predicted, row) = o.observation.predict(&posterior.state);
        let variance = o.sigma * o.sigma - row.dot(&(posterior.covariance * row));
        if variance > 1e-9 * o.sigma * o.sigma {
            *w = (o.value - predicted) / variance.sqrt();
        }
    }
    w
}

/// Pseudoranges used at most for the mirror probe (its triples grow as n³).
const MIRROR_PROBE_SPEAKERS: usize = 5;

/// What the mirror probe found beside a converged update.
#[allow(clippy::large_enum_variant)] // returned once per gate call, never stored: a box would allocate each cycle
enum Mirror {
    /// No other minimum within the margin.
    Unique,
    /// A minimum within [`IDENTIFY_MARGIN`] of the update's: the cycle cannot tell them apart.
    Ambiguous,
    /// A minimum lower by more than the margin: the update had stopped in the wrong one.
    Better(Posterior),
}

/// The second-minimum probe: where three speakers fix the range to the receiver (the others
/// down-weighted, excluded or nearly in their plane), the point mirrored through their plane
/// has the same three ranges and fits as well but for the other observations and the prior.
/// Each triple's mirror of `posterior` is priced by the MAP cost (no pass); one within
/// 4 × [`IDENTIFY_MARGIN`] of the update's is refined by an iterated update started there, and
/// compared; of the minima lower than the update's by the margin the lowest is kept, unless
/// another is within the margin of it. Minima within 3 sigma of each other (along the
/// posterior) are the same.
fn mirror(
    state: &State,
    covariance: &Covariance,
    observations: &[Scalar],
    skip: Option<usize>,
    posterior: &Posterior,
) -> Mirror {
    let mut speakers = [[0.0; 3]; MIRROR_PROBE_SPEAKERS];
    let mut n = 0;
    for (i, o) in observations.iter().enumerate() {
        if let (Observation::Pseudorange { speaker_m, .. }, false) = (o.observation, Some(i) == skip) {
            if n == MIRROR_PROBE_SPEAKERS {
                return Mirror::Unique;
            }
            speakers[n] = speaker_m;
            n += 1;
        }
    }
    let Some(cost) = MapCost::new(state, covariance, observations, skip) else {
        return Mirror::Unique;
    };
    let here = cost.at(&posterior.state);
    let position = posterior.covariance.fixed_view::<3, 3>(POSITION, POSITION).into_owned();
    let Some(information) = position.try_inverse() else {
        return Mirror::Unique;
    };
    let at = posterior.state.fixed_rows::<3>(POSITION).into_owned();
    let mut lower = LowestMinimum::new();
    for a in 0..n {
        for b in a + 1..n {
            for c in b + 1..n {
                let [p, q, r] = [speakers[a], speakers[b], speakers[c]].map(nalgebra::Vector3::from);
                let normal = (q - p).cross(&(r - p));
                if normal.norm() == 0.0 {
                    continue;
                }
                let normal = normal.normalize();
                let shift = normal * (-2.0 * (at - p).dot(&normal));
                if shift.dot(&(information * shift)) < 9.0 {
                    continue;
                }
                let mut start = posterior.state;
                for axis in 0..3 {
                    start[POSITION + axis] += shift[axis];
                }
                if cost.at(&start) - here >= 4.0 * IDENTIFY_MARGIN {
                    continue;
                }
                let other = iterated_from(&cost, state, covariance, observations, skip, &start);
                let moved = other.state.fixed_rows::<3>(POSITION) - at;
                if !(other.finite && other.converged) || moved.dot(&(information * moved)) < 9.0 {
                    continue;
                }
                let there = cost.at(&other.state);
                if there <= here - IDENTIFY_MARGIN {
                    let best_at = |kept: &Posterior| kept.state.fixed_rows::<3>(POSITION).into_owned();
                    let here_at = other.state.fixed_rows::<3>(POSITION).into_owned();
                    lower.offer(there, other, |kept| {
                        let apart = here_at - best_at(kept);
                        apart.dot(&(information * apart)) < 9.0
                    });
                } else if there < here + IDENTIFY_MARGIN {
                    return Mirror::Ambiguous;
                }
            }
        }
    }
    match lower.chosen() {
        None => Mirror::Unique,
        Some(Some(other)) => Mirror::Better(other),
        Some(None) => Mirror::Ambiguous,
    }
}

/// The lowest of the minima the mirror probe found below the update's: another triple's mirror
/// may land in a lower one still, or in one as low (then nothing tells them apart).
struct LowestMinimum<T> {
    best: Option<(f64, T)>,
    /// A different minimum within [`IDENTIFY_MARGIN`] of the best.
    tied: bool,
}

impl<T> LowestMinimum<T> {
    fn new() -> LowestMinimum<T> {
        LowestMinimum {
            best: None,
            tied: false,
        }
    }

    /// Offers a minimum of cost `cost`; `same_as_best` says whether it is the kept one (mirrors
    /// through two planes can reach the same minimum).
    fn offer(&mut self, cost: f64, candidate: T, same_as_best: impl FnOnce(&T) -> bool) {
        match &self.best {
            None => self.best = Some((cost, candidate)),
            Some((best, kept)) => {
                let best = *best;
                if same_as_best(kept) {
                    if cost < best {
                        self.best = Some((cost, candidate));
                    }
                } else if cost <= best - IDENTIFY_MARGIN {
                    self.best = Some((cost, candidate));
                    self.tied = false;
                } else if cost < best + IDENTIFY_MARGIN {
                    self.tied = true;
                }
            }
        }
    }

    /// `None` when nothing was offered; `Some(None)` when the lowest is tied with another.
    fn chosen(self) -> Option<Option<T>> {
        let (_, best) = self.best?;
        Some((!self.tied).then_some(best))
    }
}

/// Gates and applies `observations`.
///
/// Detection: the cycle is suspect when its NIS fails the chi-square bound or when one
/// pseudorange's w-statistic exceeds [`Thresholds::late`] (one degree of freedom where the NIS
/// spreads the bias over all of them: with four speakers and no depth, three of the NIS's four
/// degrees of freedom are the position prior's, metres wide, which no bias of decimetres moves).
/// Identification, on a suspect cycle: an exclusion leaving a consistent cycle is taken when it
/// is the only one, or, among the late ones (a reflection is late), when it is the only one or
/// its NIS is lower than every other's by [`IDENTIFY_MARGIN`] (2 ln of the likelihood ratio of
/// the two single-bias hypotheses). Otherwise the cycle is withheld.
pub fn gate(state: &State, covariance: &Covariance, observations: &[Scalar], thresholds: &Thresholds) -> Gated {
    let n = observations.len();
    let full = iterated(state, covariance, observations, None);
    if full.finite && full.converged && full.nis <= thresholds.nis[n] {
        let speakers = observations.iter().filter(|o| o.source != Source::Depth).count();
        let w = w_statistics(&full, observations);
        if !w[..n].iter().any(|&w| w > thresholds.late[speakers.max(1)]) {
            return match mirror(state, covariance, observations, None, &full) {
                Mirror::Unique => Gated::Accepted(full),
                Mirror::Better(other) => Gated::Accepted(other),
                Mirror::Ambiguous => Gated::Withheld(Withheld::Ambiguous),
            };
        }
    }
    // Exclusions that leave a consistent cycle: how many, the late ones' two best by NIS.
    let mut consistent = 0;
    let mut only = None;
    let (mut best, mut second_nis) = (None::<(f64, Gated)>, f64::INFINITY);
    let mut late = 0;
    for index in (0..n).filter(|&i| observations[i].source != Source::Depth) {
        let others = iterated(state, covariance, observations, Some(index));
        if !others.finite || (n > 1 && others.nis > thresholds.nis[n - 1]) {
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
        only = Some(excluded);
        if innovation_m <= 0.0 {
            continue;
        }
        late += 1;
        match best {
            Some((nis, _)) if nis <= others.nis => second_nis = second_nis.min(others.nis),
            _ => {
                second_nis = best.map_or(f64::INFINITY, |(nis, _)| nis);
                best = Some((others.nis, excluded));
            }
        }
    }
    let chosen = match (only, best) {
        (Some(excluded), _) if consistent == 1 => Some(excluded),
        (_, Some((_, excluded))) if late == 1 => Some(excluded),
        (_, Some((nis, excluded))) if second_nis - nis >= IDENTIFY_MARGIN => Some(excluded),
        _ => None,
    };
    // An exclusion whose update did not converge counts in the choice (its last pass's NIS says
    // whether it would pass) but is never the one used.
    match chosen {
        Some(Gated::Excluded { posterior, .. }) if !posterior.converged => Gated::Withheld(Withheld::Unconverged),
        Some(Gated::Excluded {
            posterior,
            index,
            innovation_m,
            sigma_m,
        }) => match mirror(state, covariance, observations, Some(index), &posterior) {
            Mirror::Unique => Gated::Excluded {
                posterior,
                index,
                innovation_m,
                sigma_m,
            },
            Mirror::Better(other) => {
                let (innovation_m, sigma_m) = innovation(&observations[index], &other.state, &other.covariance);
                Gated::Excluded {
                    posterior: other,
                    index,
                    innovation_m,
                    sigma_m,
                }
            }
            Mirror::Ambiguous => Gated::Withheld(Withheld::Ambiguous),
        },
        Some(accepted) => accepted,
        None if full.converged => Gated::Withheld(Withheld::Inconsistent),
        None => Gated::Withheld(Withheld::Unconverged),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Offers (cost, name, the name of the kept one it is the same minimum as).
    fn lowest(offers: &[(f64, &'static str, Option<&'static str>)]) -> Option<Option<&'static str>> {
        let mut lower = LowestMinimum::new();
        for &(cost, name, same) in offers {
            lower.offer(cost, name, |kept| same == Some(*kept));
        }
        lower.chosen()
    }

    #[test]
    fn the_mirror_probe_keeps_the_lowest_minimum_not_the_last() {
        assert_eq!(lowest(&[]), None);
        assert_eq!(lowest(&[(-30.0, "b", None), (-12.0, "a", None)]), Some(Some("b")));
        assert_eq!(lowest(&[(-12.0, "a", None), (-30.0, "b", None)]), Some(Some("b")));
        // The same minimum reached through two planes is one, the lower of the two kept.
        assert_eq!(
            lowest(&[(-30.0, "b", None), (-31.0, "b2", Some("b"))]),
            Some(Some("b2"))
        );
        // Two minima within the margin of each other: nothing tells them apart...
        assert_eq!(lowest(&[(-30.0, "b", None), (-27.0, "c", None)]), Some(None));
        // ...unless a third lies lower than both by the margin.
        assert_eq!(
            lowest(&[(-30.0, "b", None), (-27.0, "c", None), (-45.0, "d", None)]),
            Some(Some("d"))
        );
    }
}
