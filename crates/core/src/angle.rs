//! Angles: the one wrapper into (−π, π] that the estimators, the planner and the simulators share
//! (docs/design.md §2: angle dimensions are compared and differenced modulo 2π).
use std::f64::consts::{PI, TAU};

/// Below this many turns `round` of `x / 2π` is exact enough and branch-light; above it the
/// exact `fmod` takes over.
const FAST_TURNS: f64 = (1u64 << 50) as f64;

/// 1.5 · 2^52: `(t + M) − M` rounds |t| < 2^51 to an integer, ties to even, in two additions.
/// `f64::round_ties_even` would be one instruction with SSE4.1, but the baseline x86-64 target
/// calls libm's `rint` for it, on the chain planner's and the estimator's inner loops.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

/// Wrap an angle (or an angle difference) into (−π, π].
///
/// The planner's query loop calls this per candidate, so the usual case is a multiply, a round
/// and a subtraction; an angle of more than 2^50 turns goes through the exact remainder.
#[inline]
pub fn wrap_angle(x: f64) -> f64 {
    let turns = x / TAU;
    let y = if turns.abs() < FAST_TURNS {
        x - TAU * ((turns + ROUND_MAGIC) - ROUND_MAGIC)
    } else {
        x % TAU
    };
    if y <= -PI {
        y + TAU
    } else if y > PI {
        y - TAU
    } else {
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_into_the_half_open_interval() {
        for &(x, want) in &[
            (PI, PI),
            (-PI, PI),
            (3.0 * PI, PI),
            (1.5 * PI, -0.5 * PI),
            (-7.0, -7.0 + TAU),
            (0.3, 0.3),
            (0.0, 0.0),
        ] {
            let w = wrap_angle(x);
            assert!((w - want).abs() < 1e-12, "{x} -> {w}, want {want}");
            assert!(w > -PI && w <= PI, "{x} -> {w}");
        }
    }

    #[test]
    fn huge_angles_stay_in_range_and_congruent() {
        for x in [1e17, -3.3e20, 7.0e300, f64::MAX] {
            let w = wrap_angle(x);
            assert!(w > -PI && w <= PI, "{x} -> {w}");
            assert!(((x % TAU) - w).abs() % TAU < 1e-9 || ((x % TAU) - w).abs() > TAU - 1e-9);
        }
    }

    #[test]
    fn small_angles_are_returned_unchanged() {
        for x in [1e-300, -1e-12, 0.5, -3.0, 3.1] {
            assert_eq!(wrap_angle(x), x);
        }
    }
}
