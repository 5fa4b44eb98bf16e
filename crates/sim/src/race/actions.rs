//! The (v, ω) command grid and the paper's "aggressive action" predicate.
use causalnav_core::estimate::ActionSpec;
use std::f64::consts::{FRAC_PI_2, PI};

/// Speeds of the grid, m/s.
pub const SPEEDS: [f64; 5] = [2.0, 4.0, 6.0, 8.0, 10.0];
/// Yaw-rate commands of the grid, rad/s.
pub const YAW_RATES: [f64; 5] = [-PI, -FRAC_PI_2, 0.0, FRAC_PI_2, PI];
/// The paper's aggressive set is `v ≥ 6 ∧ |ω| ≥ π/2` (Fig. 3a).
pub const AGGRESSIVE_MIN_SPEED: f64 = 6.0;
/// Yaw-rate magnitude from which a command is aggressive (with `AGGRESSIVE_MIN_SPEED`).
pub const AGGRESSIVE_MIN_YAW_RATE: f64 = FRAC_PI_2;

/// One (v, ω) command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Commanded forward speed, m/s.
    pub v: f64,
    /// Commanded yaw rate, rad/s (positive = left).
    pub w: f64,
}

impl Command {
    /// `v ≥ 6 ∧ |ω| ≥ π/2`, with a tolerance so that grid values compare exactly.
    pub fn is_aggressive(&self) -> bool {
        const TOL: f64 = 1e-9;
        self.v >= AGGRESSIVE_MIN_SPEED - TOL && self.w.abs() >= AGGRESSIVE_MIN_YAW_RATE - TOL
    }
}

/// The 25-action grid, speed-major: index = 5·(speed index) + (yaw-rate index).
#[derive(Debug, Clone)]
pub struct ActionGrid {
    commands: Vec<Command>,
}

impl Default for ActionGrid {
    fn default() -> Self {
        let commands = SPEEDS
            .iter()
            .flat_map(|&v| YAW_RATES.iter().map(move |&w| Command { v, w }))
            .collect();
        Self { commands }
    }
}

impl ActionGrid {
    /// Number of actions.
    pub fn len(&self) -> usize {
        self.commands.len()
    }

    /// Whether the grid is empty (never, for the default grid).
    pub fn is_empty(&self) -> bool {
        self.commands.is_empty()
    }

    /// The command of action `a`.
    pub fn command(&self, a: usize) -> Command {
        self.commands[a]
    }

    /// All commands in index order.
    pub fn commands(&self) -> &[Command] {
        &self.commands
    }

    /// Index of the grid command equal to `c`, if any.
    pub fn index_of(&self, c: Command) -> Option<usize> {
        self.commands
            .iter()
            .position(|k| (k.v - c.v).abs() < 1e-9 && (k.w - c.w).abs() < 1e-9)
    }

    /// The actions as schema entries, named like `v6_w+90` (speed in m/s, yaw rate in °/s).
    pub fn specs(&self) -> Vec<ActionSpec> {
        self.commands
            .iter()
            .map(|c| ActionSpec {
                name: format!("v{}_w{:+}", c.v, c.w.to_degrees().round()),
                params: vec![c.v, c.w],
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aggressive_set_is_the_papers() {
        let g = ActionGrid::default();
        let aggressive: Vec<_> = (0..g.len())
            .filter(|&a| g.command(a).is_aggressive())
            .collect();
        // v ∈ {6, 8, 10} × ω ∈ {±π/2, ±π}.
        assert_eq!(aggressive.len(), 12);
        for a in aggressive {
            let c = g.command(a);
            assert!(c.v >= 6.0 && c.w.abs() >= FRAC_PI_2 - 1e-12);
        }
        assert!(!Command { v: 4.0, w: PI }.is_aggressive());
        assert!(!Command { v: 10.0, w: 0.0 }.is_aggressive());
        let names: Vec<_> = g.specs().into_iter().map(|s| s.name).collect();
        assert_eq!(names[0], "v2_w-180");
        assert_eq!(names[24], "v10_w+180");
    }
}
