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
//!
//! A DR fallback pair (no neighbour in N(u) took the action, so μ and σ are the outcome-model
//! term alone) follows `no_overlap`: `defined` keeps the rules above, `unknown` flags it
//! unknown (so without pessimism it is `Unavailable`), `excluded` makes it `Unavailable` even
//! under pessimism.
use super::settings::NoOverlap;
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
    no_overlap: NoOverlap,
) -> PairStatus {
    let diag = moments.diagnostics(point, action);
    let defined = diag.defined
        && reward.is_finite()
        && moments.mu(point, action).iter().all(|v| v.is_finite())
        && moments.sigma(point, action).iter().all(|v| v.is_finite());
    // Without pessimism the ε-ball flag has no HALT to act on; an overlap flag still excludes.
    let mut flagged = pessimistic && diag.unknown;
    if defined && diag.fallback {
        match no_overlap {
            NoOverlap::Defined => {}
            NoOverlap::Unknown => flagged = true,
            NoOverlap::Excluded => return PairStatus::Unavailable,
        }
    }
    match (pessimistic, defined && !flagged) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::{Diagnostics, Overlap, ShiftFrame};

    /// One defined pair with the given overlap class and ε-ball flag; a pair without overlap
    /// is a DR fallback.
    fn pair(overlap: Overlap, unknown: bool) -> MomentField {
        let mut m = MomentField::new(1, 1, 1, ShiftFrame::World);
        m.mu[0] = 0.1;
        m.sigma[0] = 0.2;
        m.diagnostics[0] = Diagnostics {
            defined: true,
            overlap,
            fallback: overlap == Overlap::None,
            unknown,
            ..Diagnostics::default()
        };
        m
    }

    #[test]
    fn no_overlap_decides_dr_fallbacks_and_only_those() {
        use NoOverlap as R;
        use PairStatus as S;
        let none = pair(Overlap::None, false);
        let present = pair(Overlap::Present, false);
        let flagged = pair(Overlap::Present, true);
        // Regression without overlap: not a fallback, so the rule leaves it alone.
        let mut regression = pair(Overlap::None, false);
        regression.diagnostics[0].fallback = false;
        // (field, pessimism, rule) → status
        let cases = [
            (&none, false, R::Defined, S::Known),
            (&none, true, R::Defined, S::Known),
            (&none, false, R::Unknown, S::Unavailable),
            (&none, true, R::Unknown, S::Unknown),
            (&none, false, R::Excluded, S::Unavailable),
            (&none, true, R::Excluded, S::Unavailable),
            (&present, false, R::Excluded, S::Known),
            (&present, true, R::Unknown, S::Known),
            // The ε-ball flag acts only under pessimism, whatever the overlap rule.
            (&flagged, false, R::Unknown, S::Known),
            (&flagged, true, R::Defined, S::Unknown),
            (&regression, false, R::Excluded, S::Known),
            (&regression, true, R::Unknown, S::Known),
        ];
        for (m, pessimistic, rule, want) in cases {
            assert_eq!(
                classify(m, 0, 0, 1.0, pessimistic, rule),
                want,
                "{:?} pessimism {pessimistic} rule {rule:?}",
                m.diagnostics[0].overlap
            );
        }
        // An undefined reward is never known, whatever the rule.
        assert_eq!(
            classify(&none, 0, 0, f64::NAN, false, R::Defined),
            S::Unavailable
        );
    }
}
