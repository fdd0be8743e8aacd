//! The measurement update and its gate.
//!
//! Update: an iterated EKF (Gauss-Newton on the prior and the cycle's observations): each pass
//! linearises every observation at the last iterate and applies them as sequential scalar linear
//! updates from the prior, which is the joint linear update, with no matrix larger than 9x9 and no
//! inversion. Iterating matters here: a fish's predicted position is off by a metre or more after
//! 10 s, a large angle seen from a speaker 2-4 m away.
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

/// Gauss-Newton passes at most, and the step (m: position and clock offset) that ends them.
const MAX_PASSES: usize = 8;
const CONVERGED_M: f64 = 1e-7;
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
}

/// The iterated update of (`state`, `covariance`) by `observations`, skipping index `skip`.
pub fn iterated(state: &State, covariance: &Covariance, observations: &[Scalar], skip: Option<usize>) -> Posterior {
    let mut linearised_at = *state;
    let mut posterior = Posterior {
        state: *state,
        covariance: *covariance,
        nis: 0.0,
        finite: true,
    };
    for _ in 0..MAX_PASSES {
        posterior = pass(state, covariance, observations, skip, &linearised_at);
        let step = posterior.state - linearised_at;
        let moved = step.fixed_rows::<3>(POSITION).norm().max(step[OFFSET].abs());
        linearised_at = posterior.state;
        if !posterior.finite || moved < CONVERGED_M {
            break;
        }
    }
    posterior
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
    /// The cycle fails and no single observation explains it.
    Withheld,
}

/// Gates and applies `observations`; `thresholds[k]` is the chi-square gate for k degrees of
/// freedom (index 0 unused).
pub fn gate(state: &State, covariance: &Covariance, observations: &[Scalar], thresholds: &[f64]) -> Gated {
    let n = observations.len();
    let full = iterated(state, covariance, observations, None);
    if full.finite && full.nis <= thresholds[n] {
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
    match (best, last_late) {
        (Some((_, excluded)), _) if consistent == 1 => excluded,
        (Some((nis, excluded)), _) if second_nis - nis >= IDENTIFY_MARGIN => excluded,
        (_, Some(excluded)) if late == 1 => excluded,
        _ => Gated::Withheld,
    }
}
