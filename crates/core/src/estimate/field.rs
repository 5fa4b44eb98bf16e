//! The estimated moment field: μ, σ and diagnostics for many points × all actions (docs/design.md §3.4).
use serde::{Deserialize, Serialize};

/// The frame a shift is expressed in (docs/design.md §3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Diagnostics {
    /// Count of action a in N(u).
    pub n_a: u32,
    /// Effective sample size `(Σw)²/Σw²` of the IPW weights (0 when n_a = 0).
    pub ess: f64,
    /// Minimum ê over the neighbours with action a (NaN when n_a = 0).
    // NaN is written as JSON `null`, so the document says the value may be null.
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub e_min: f64,
    /// Maximum ê over the neighbours with action a (NaN when n_a = 0).
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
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

/// Below this effective sample size an estimate rests on too few weighted neighbours to trust
/// (docs/design.md §3.4, overlap summary).
pub const LOW_ESS: f64 = 5.0;

/// How well the data overlaps one action across a moment field (docs/design.md §3.4): the
/// shares of its (point, action) pairs where overlap is missing or thin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ActionOverlap {
    /// Index of the action.
    pub action: usize,
    /// Pairs (one per point) the shares are of.
    pub pairs: usize,
    /// Share with no neighbour that took the action (`n_a = 0`).
    pub no_neighbours: f64,
    /// Share with neighbours but an effective sample size below [`LOW_ESS`].
    pub low_ess: f64,
    /// Share where at least one neighbour's propensity was clipped.
    pub clipped: f64,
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
    /// Per action, the shares of pairs without overlap, with thin overlap and with clipped
    /// propensities.
    pub fn overlap(&self) -> Vec<ActionOverlap> {
        let n = self.points;
        let share = |count: usize| if n == 0 { 0.0 } else { count as f64 / n as f64 };
        (0..self.actions)
            .map(|a| {
                let pairs = || (0..n).map(|p| self.diagnostics(p, a));
                ActionOverlap {
                    action: a,
                    pairs: n,
                    no_neighbours: share(pairs().filter(|d| d.n_a == 0).count()),
                    low_ess: share(pairs().filter(|d| d.n_a > 0 && d.ess < LOW_ESS).count()),
                    clipped: share(pairs().filter(|d| d.n_clipped > 0).count()),
                }
            })
            .collect()
    }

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlap_counts_missing_thin_and_clipped_pairs_per_action() {
        let mut f = MomentField::new(4, 2, 1, ShiftFrame::World);
        let set = |f: &mut MomentField, p: usize, a: usize, n_a: u32, ess: f64, n_clipped: u32| {
            f.diagnostics[p * 2 + a] = Diagnostics {
                n_a,
                ess,
                n_clipped,
                ..Diagnostics::default()
            };
        };
        // Action 0: one point without neighbours, one thin (ESS 2 < 5), two healthy of which
        // one had a clipped propensity. Action 1: healthy everywhere.
        set(&mut f, 0, 0, 0, 0.0, 0);
        set(&mut f, 1, 0, 3, 2.0, 0);
        set(&mut f, 2, 0, 20, 15.0, 1);
        set(&mut f, 3, 0, 20, LOW_ESS, 0);
        for p in 0..4 {
            set(&mut f, p, 1, 30, 25.0, 0);
        }
        let o = f.overlap();
        assert_eq!(
            o[0],
            ActionOverlap {
                action: 0,
                pairs: 4,
                no_neighbours: 0.25,
                low_ess: 0.25,
                clipped: 0.25
            }
        );
        assert_eq!(
            (o[1].no_neighbours, o[1].low_ess, o[1].clipped),
            (0.0, 0.0, 0.0)
        );
    }
}
