//! The safety controller used while logging the observational data (paper §V; docs/design.md §6).
//!
//! On low friction (`μ < friction_threshold`, i.e. ice) it vetoes an aggressive command unless
//! the car has room for the worst case: a straight slide at the commanded speed for
//! `slide_horizon` seconds, which is what an aggressive turn on ice turns into, must stay on the
//! track. A vetoed command keeps its yaw rate and drops to the fastest non-aggressive speed. The
//! logged action is the executed one, so aggressive actions on ice appear in the log only where
//! they were safe — the selection bias the estimators must undo.
//!
//! The veto may be *soft*: it fires with probability `p_veto` (1 is the deterministic
//! controller). Below 1, an aggressive command on ice without room still runs with probability
//! `1 − p_veto`, so its logging propensity there is bounded below by
//! `(1 − p_veto) · P(proposed)` instead of being zero: overlap is thin but present.
use super::actions::{ActionGrid, Command, AGGRESSIVE_MIN_SPEED};
use super::track::EllipseTrack;
use rand::Rng;

/// The veto rule's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyController {
    /// Friction below which aggressive commands are checked (between ice 0.1 and pebbles 0.5).
    pub friction_threshold: f64,
    /// Length in seconds of the straight slide that must stay on the track.
    pub slide_horizon: f64,
    /// Spacing of the points checked along the slide, m.
    pub check_spacing: f64,
    /// Probability that a veto the rule calls for fires (1: always, the paper's controller).
    pub p_veto: f64,
}

impl Default for SafetyController {
    fn default() -> Self {
        Self {
            friction_threshold: 0.3,
            slide_horizon: 1.0,
            check_spacing: 0.5,
            p_veto: 1.0,
        }
    }
}

impl SafetyController {
    /// Whether the straight slide of `cmd` from `pose` stays on the track.
    pub fn slide_stays_on_track(
        &self,
        track: &EllipseTrack,
        pose: &[f64; 3],
        cmd: Command,
    ) -> bool {
        let length = cmd.v * self.slide_horizon;
        let n = (length / self.check_spacing).ceil().max(1.0) as usize;
        let (s, c) = pose[2].sin_cos();
        (1..=n).all(|k| {
            let r = length * k as f64 / n as f64;
            track.on_track(&track.project(pose[0] + r * c, pose[1] + r * s))
        })
    }

    /// Whether the controller vetoes `cmd` at `pose` on friction `mu`.
    pub fn vetoes(&self, track: &EllipseTrack, pose: &[f64; 3], mu: f64, cmd: Command) -> bool {
        cmd.is_aggressive()
            && mu < self.friction_threshold
            && !self.slide_stays_on_track(track, pose, cmd)
    }

    /// The action a veto of `proposed` at `pose` would substitute, or `None` where the rule
    /// lets it run.
    pub fn replacement(
        &self,
        grid: &ActionGrid,
        track: &EllipseTrack,
        pose: &[f64; 3],
        mu: f64,
        proposed: usize,
    ) -> Option<usize> {
        let cmd = grid.command(proposed);
        if !self.vetoes(track, pose, mu, cmd) {
            return None;
        }
        // The fastest grid speed below the aggressive threshold, same yaw rate.
        let safe_v = grid
            .commands()
            .iter()
            .map(|c| c.v)
            .filter(|&v| v < AGGRESSIVE_MIN_SPEED)
            .fold(f64::NEG_INFINITY, f64::max);
        grid.index_of(Command {
            v: safe_v,
            w: cmd.w,
        })
        .filter(|&safe| safe != proposed)
    }

    /// The action executed when the behaviour policy proposes `proposed`. A veto the rule calls
    /// for fires with probability `p_veto`; the draw is taken only then and only when
    /// `p_veto < 1`, so the deterministic controller consumes no randomness.
    pub fn executed(
        &self,
        grid: &ActionGrid,
        track: &EllipseTrack,
        pose: &[f64; 3],
        mu: f64,
        proposed: usize,
        rng: &mut impl Rng,
    ) -> usize {
        match self.replacement(grid, track, pose, mu, proposed) {
            Some(safe) if self.p_veto >= 1.0 || rng.random::<f64>() < self.p_veto => safe,
            _ => proposed,
        }
    }

    /// Push a behaviour distribution through the veto: `out[a]` = P(executed = a).
    pub fn executed_distribution(
        &self,
        grid: &ActionGrid,
        track: &EllipseTrack,
        pose: &[f64; 3],
        mu: f64,
        proposed: &[f64],
        out: &mut [f64],
    ) {
        out.iter_mut().for_each(|p| *p = 0.0);
        let fires = self.p_veto.clamp(0.0, 1.0);
        for (a, &p) in proposed.iter().enumerate() {
            if p > 0.0 {
                match self.replacement(grid, track, pose, mu, a) {
                    Some(safe) => {
                        out[safe] += p * fires;
                        out[a] += p * (1.0 - fires);
                    }
                    None => out[a] += p,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::race::terrain::{MU_CONCRETE, MU_ICE, MU_PEBBLES};
    use rand::rngs::StdRng;
    use rand::SeedableRng;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn setup() -> (ActionGrid, EllipseTrack, SafetyController) {
        (
            ActionGrid::default(),
            EllipseTrack::new(30.0, 18.0, 4.0).unwrap(),
            SafetyController::default(),
        )
    }

    /// A fast turn (8 m/s, π/2) and what a veto replaces it with (4 m/s, π/2).
    fn fast_turn_and_replacement(grid: &ActionGrid) -> (usize, usize) {
        let at = |v: f64| grid.index_of(Command { v, w: FRAC_PI_2 }).unwrap();
        (at(8.0), at(4.0))
    }

    #[test]
    fn vetoes_aggressive_commands_on_ice_without_room() {
        let (grid, track, safety) = setup();
        let mut rng = StdRng::seed_from_u64(1);
        // At the tight end of the ellipse, near the outer edge: a straight slide leaves at once.
        let pose = track.to_world(0.0, 3.0, 0.0);
        let (fast_turn, replaced) = fast_turn_and_replacement(&grid);
        assert!(!safety.slide_stays_on_track(&track, &pose, grid.command(fast_turn)));
        assert_eq!(
            safety.executed(&grid, &track, &pose, MU_ICE, fast_turn, &mut rng),
            replaced
        );
        // Same place on pebbles or concrete: no veto.
        assert_eq!(
            safety.executed(&grid, &track, &pose, MU_PEBBLES, fast_turn, &mut rng),
            fast_turn
        );
        assert_eq!(
            safety.executed(&grid, &track, &pose, MU_CONCRETE, fast_turn, &mut rng),
            fast_turn
        );
        // Non-aggressive commands on ice pass, however unsafe.
        for c in [Command { v: 10.0, w: 0.0 }, Command { v: 4.0, w: PI }] {
            let a = grid.index_of(c).unwrap();
            assert_eq!(
                safety.executed(&grid, &track, &pose, MU_ICE, a, &mut rng),
                a
            );
        }
    }

    #[test]
    fn allows_aggressive_commands_on_ice_with_room() {
        let (grid, track, safety) = setup();
        let mut rng = StdRng::seed_from_u64(2);
        // Middle of the long straight side (t = π/2, radius of curvature a²/b = 50 m), aligned:
        // a 6 m slide stays within the band.
        let pose = track.to_world(0.25 * track.lap_length(), 0.0, 0.0);
        let a = grid.index_of(Command { v: 6.0, w: -PI }).unwrap();
        assert!(safety.slide_stays_on_track(&track, &pose, grid.command(a)));
        assert_eq!(
            safety.executed(&grid, &track, &pose, MU_ICE, a, &mut rng),
            a
        );
    }

    #[test]
    fn executed_distribution_moves_vetoed_mass() {
        let (grid, track, safety) = setup();
        let pose = track.to_world(0.0, 3.0, 0.0);
        let uniform = vec![1.0 / grid.len() as f64; grid.len()];
        let mut out = vec![0.0; grid.len()];
        safety.executed_distribution(&grid, &track, &pose, MU_ICE, &uniform, &mut out);
        assert!((out.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        for a in 0..grid.len() {
            let c = grid.command(a);
            if c.is_aggressive() {
                assert_eq!(out[a], 0.0);
            } else if c.v == 4.0 && c.w != 0.0 {
                // Its own 1/25 plus the vetoed (6, 8, 10) × same ω.
                assert!((out[a] - 4.0 / 25.0).abs() < 1e-12);
            } else {
                assert!((out[a] - 1.0 / 25.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_soft_veto_leaves_the_aggressive_command_its_share_and_logs_it_exactly() {
        let (grid, track, hard) = setup();
        let pose = track.to_world(0.0, 3.0, 0.0);
        let (fast_turn, replaced) = fast_turn_and_replacement(&grid);
        let soft = SafetyController {
            p_veto: 0.7,
            ..hard
        };
        let uniform = vec![1.0 / grid.len() as f64; grid.len()];
        let mut out = vec![0.0; grid.len()];
        soft.executed_distribution(&grid, &track, &pose, MU_ICE, &uniform, &mut out);
        assert!((out.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // Every aggressive command keeps 30% of its 1/25; the v = 4 command gets its own 1/25
        // plus 70% of the three vetoed speeds' mass.
        assert!((out[fast_turn] - 0.3 / 25.0).abs() < 1e-12);
        assert!((out[replaced] - (1.0 + 3.0 * 0.7) / 25.0).abs() < 1e-12);
        // The sampled veto follows the same law.
        let mut rng = StdRng::seed_from_u64(3);
        let n = 20_000;
        let kept = (0..n)
            .filter(|_| {
                soft.executed(&grid, &track, &pose, MU_ICE, fast_turn, &mut rng) == fast_turn
            })
            .count() as f64
            / n as f64;
        let sd = (0.3 * 0.7 / n as f64).sqrt();
        assert!((kept - 0.3).abs() < 4.0 * sd, "kept {kept}");
        // Where the rule does not call for a veto, a soft controller draws nothing: the same
        // stream gives the same next number as an untouched one.
        let roomy = track.to_world(0.25 * track.lap_length(), 0.0, 0.0);
        let mut a = StdRng::seed_from_u64(4);
        let mut b = StdRng::seed_from_u64(4);
        let _ = soft.executed(&grid, &track, &roomy, MU_ICE, fast_turn, &mut a);
        assert_eq!(a.random::<u64>(), b.random::<u64>());
        // The deterministic controller never draws either.
        let _ = hard.executed(&grid, &track, &pose, MU_ICE, fast_turn, &mut a);
        assert_eq!(a.random::<u64>(), b.random::<u64>());
    }
}
