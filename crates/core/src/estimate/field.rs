//! The estimated moment field: μ, σ and diagnostics for many points × all actions (docs/design.md §3.4).
use serde::{Deserialize, Serialize};

/// The frame a shift is expressed in (docs/design.md §3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ShiftFrame {
    /// World-frame shifts `s_next − s` (angles wrapped).
    #[default]
    World,
    /// (x, y) shifts rotated into the robot's body frame at `s`: forward, lateral, Δheading.
    Body,
}

/// Per-(point, action) diagnostics of docs/design.md §3.4 and the `unknown` flag of §4.5.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Diagnostics {
    /// Count of action a in N(u).
    pub n_a: u32,
    /// Effective sample size `(Σw)²/Σw²` of the IPW weights (0 when n_a = 0).
    pub ess: f64,
    /// Minimum ê over the neighbours with action a (NaN when n_a = 0).
    pub e_min: f64,
    /// Maximum ê over the neighbours with action a (NaN when n_a = 0).
    pub e_max: f64,
    /// Number of neighbours with action a whose ê was clipped.
    pub n_clipped: u32,
    /// `Σw/|N|`, ≈ 1 when the propensities are right.
    pub weight_ratio: f64,
    /// Distance (scaled units) to the farthest neighbour in N(u).
    pub radius: f64,
    /// σ was not PSD and was projected by eigenvalue clipping.
    pub psd_projected: bool,
    /// Fewer than `n_min` transitions with action a within ε of u (§4.5).
    pub unknown: bool,
    /// The estimate exists (false when no neighbour has action a under IPW/DR).
    pub defined: bool,
}

/// μ, σ and diagnostics for `points × actions`, laid out point-major then action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MomentField {
    /// Number of query points.
    pub points: usize,
    /// Number of actions.
    pub actions: usize,
    /// State dimension d.
    pub dim: usize,
    /// Frame of `mu` and `sigma`.
    pub frame: ShiftFrame,
    /// First moments, `points × actions × d`. NaN where undefined.
    pub mu: Vec<f64>,
    /// Raw second moments `E[Δs Δsᵀ]`, `points × actions × d × d`. NaN where undefined.
    pub sigma: Vec<f64>,
    /// Diagnostics, `points × actions`.
    pub diagnostics: Vec<Diagnostics>,
}

impl MomentField {
    /// An all-undefined field of the given shape.
    pub fn new(points: usize, actions: usize, dim: usize, frame: ShiftFrame) -> Self {
        Self {
            points,
            actions,
            dim,
            frame,
            mu: vec![f64::NAN; points * actions * dim],
            sigma: vec![f64::NAN; points * actions * dim * dim],
            diagnostics: vec![Diagnostics::default(); points * actions],
        }
    }

    /// μ of (point, action).
    pub fn mu(&self, point: usize, action: usize) -> &[f64] {
        let o = (point * self.actions + action) * self.dim;
        &self.mu[o..o + self.dim]
    }

    /// σ of (point, action), row-major d×d.
    pub fn sigma(&self, point: usize, action: usize) -> &[f64] {
        let dd = self.dim * self.dim;
        let o = (point * self.actions + action) * dd;
        &self.sigma[o..o + dd]
    }

    /// Diagnostics of (point, action).
    pub fn diagnostics(&self, point: usize, action: usize) -> &Diagnostics {
        &self.diagnostics[point * self.actions + action]
    }
}
