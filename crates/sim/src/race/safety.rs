//! The safety controller used while logging the observational data (paper §V; docs/design.md §6).
//!
//! On low friction (`μ < friction_threshold`, i.e. ice) it vetoes an aggressive command unless
//! the car has room for the worst case: a straight slide at the commanded speed for
//! `slide_horizon` seconds, which is what an aggressive turn on ice turns into, must stay on the
//! track. A vetoed command keeps its yaw rate and drops to the fastest non-aggressive speed. The
//! logged action is the executed one, so aggressive actions on ice appear in the log only where
//! they were safe — the selection bias the estimators must undo.
use super::actions::{ActionGrid, Command, AGGRESSIVE_MIN_SPEED};
use super::track::EllipseTrack;

/// The veto rule's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyController {
    /// Friction below which aggressive commands are checked (between ice 0.1 and pebbles 0.5).
    pub friction_threshold: f64,
    /// Length in seconds of the straight slide that must stay on the track.
    pub slide_horizon: f64,
    /// Spacing of the points checked along the slide, m.
    pub check_spacing: f64,
}

impl Default for SafetyController {
    fn default() -> Self {
        Self {
            friction_threshold: 0.3,
            slide_horizon: 1.0,
            check_spacing: 0.5,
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

    /// The action executed when the behaviour policy proposes `proposed`.
    pub fn executed(
        &self,
        grid: &ActionGrid,
        track: &EllipseTrack,
        pose: &[f64; 3],
        mu: f64,
        proposed: usize,
    ) -> usize {
        let cmd = grid.command(proposed);
        if !self.vetoes(track, pose, mu, cmd) {
            return proposed;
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
        .unwrap_or(proposed)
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
        for (a, &p) in proposed.iter().enumerate() {
            if p > 0.0 {
                out[self.executed(grid, track, pose, mu, a)] += p;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::race::terrain::{MU_CONCRETE, MU_ICE, MU_PEBBLES};
    use std::f64::consts::{FRAC_PI_2, PI};

    fn setup() -> (ActionGrid, EllipseTrack, SafetyController) {
        (
            ActionGrid::default(),
            EllipseTrack::new(30.0, 18.0, 4.0).unwrap(),
            SafetyController::default(),
        )
    }

    #[test]
    fn vetoes_aggressive_commands_on_ice_without_room() {
        let (grid, track, safety) = setup();
        // At the tight end of the ellipse, near the outer edge: a straight slide leaves at once.
        let pose = track.to_world(0.0, 3.0, 0.0);
        let fast_turn = grid
            .index_of(Command {
                v: 8.0,
                w: FRAC_PI_2,
            })
            .unwrap();
        let replaced = grid
            .index_of(Command {
                v: 4.0,
                w: FRAC_PI_2,
            })
            .unwrap();
        assert!(!safety.slide_stays_on_track(&track, &pose, grid.command(fast_turn)));
        assert_eq!(
            safety.executed(&grid, &track, &pose, MU_ICE, fast_turn),
            replaced
        );
        // Same place on pebbles or concrete: no veto.
        assert_eq!(
            safety.executed(&grid, &track, &pose, MU_PEBBLES, fast_turn),
            fast_turn
        );
        assert_eq!(
            safety.executed(&grid, &track, &pose, MU_CONCRETE, fast_turn),
            fast_turn
        );
        // Non-aggressive commands on ice pass, however unsafe.
        for c in [Command { v: 10.0, w: 0.0 }, Command { v: 4.0, w: PI }] {
            let a = grid.index_of(c).unwrap();
            assert_eq!(safety.executed(&grid, &track, &pose, MU_ICE, a), a);
        }
    }

    #[test]
    fn allows_aggressive_commands_on_ice_with_room() {
        let (grid, track, safety) = setup();
        // Middle of the long straight side (t = π/2, radius of curvature a²/b = 50 m), aligned:
        // a 6 m slide stays within the band.
        let pose = track.to_world(0.25 * track.lap_length(), 0.0, 0.0);
        let a = grid.index_of(Command { v: 6.0, w: -PI }).unwrap();
        assert!(safety.slide_stays_on_track(&track, &pose, grid.command(a)));
        assert_eq!(safety.executed(&grid, &track, &pose, MU_ICE, a), a);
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
}
