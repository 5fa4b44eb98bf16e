//! Which (state, action) pairs the planner may use, and the MOReL-style score of §4.5.
//!
//! The rule for undefined estimates: a pair whose moments are undefined (`defined == false`, or any
//! μ/σ entry NaN) or whose reward is undefined (NaN logged reward) is never scored as if it were
//! known. Without pessimism it is `Unavailable` and excluded from the argmax; with pessimism it is
//! `Unknown` (like a pair flagged `unknown` by the estimator) and takes the HALT score
//! `R + γ(V_halt − v(s))`, where an undefined R counts as the HALT penalty `−κ`.
//!
//! Known actions dominate: an unknown action is chosen only where no known action exists. With κ
//! chosen as MOReL prescribes, V_halt lies below every reachable value, so the §4.5 score of an
//! unknown pair is the lower one anyway; enforcing it keeps kernel-approximation errors next to
//! HALT rows (which can pull v(s) below `R + γV_halt` and then cascade from row to row) from
//! flipping that order. The score still ranks the unknown actions among themselves and is their
//! reported Q value.
use crate::estimate::MomentField;
use serde::{Deserialize, Serialize};

/// The planner's view of one (state, action) pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PairStatus {
    /// Defined moments and reward, and known (or pessimism off).
    Known,
    /// Unknown under pessimism (§4.5): scored with `V_halt`.
    Unknown,
    /// Undefined and pessimism off: never chosen.
    Unavailable,
}

/// Classify the pair (point, action) of `moments` with reward `reward` (§4.5 and module rule).
pub fn classify(
    moments: &MomentField,
    point: usize,
    action: usize,
    reward: f64,
    pessimistic: bool,
) -> PairStatus {
    let diag = moments.diagnostics(point, action);
    let defined = diag.defined
        && reward.is_finite()
        && moments.mu(point, action).iter().all(|v| v.is_finite())
        && moments.sigma(point, action).iter().all(|v| v.is_finite());
    match (pessimistic, defined && !(pessimistic && diag.unknown)) {
        (_, true) => PairStatus::Known,
        (true, false) => PairStatus::Unknown,
        (false, false) => PairStatus::Unavailable,
    }
}

/// The improvement score of an unknown pair, `R + γ(V_halt − v(s))` (§4.5); an undefined
/// reward counts as the HALT penalty `−κ`.
#[inline]
pub fn unknown_score(reward: f64, kappa: f64, gamma: f64, v_halt: f64, v: f64) -> f64 {
    let r = if reward.is_finite() { reward } else { -kappa };
    r + gamma * (v_halt - v)
}
