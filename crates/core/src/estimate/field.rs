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

/// How well N(u) covers one action (docs/design.md §3.4, overlap classes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Overlap {
    /// No neighbour in N(u) took the action (`n_a = 0`): IPW is undefined, DR is its outcome
    /// model alone, Regression rests on rows outside N(u).
    #[default]
    None,
    /// Some neighbours took it, but the effective sample size is below [`LOW_ESS`].
    Thin,
    /// At least [`LOW_ESS`] effective neighbours took it.
    Present,
}

impl Overlap {
    /// The class of a pair with `n_a` neighbours of the action and effective sample size `ess`.
    pub fn classify(n_a: u32, ess: f64) -> Self {
        if n_a == 0 {
            Overlap::None
        } else if ess < LOW_ESS {
            Overlap::Thin
        } else {
            Overlap::Present
        }
    }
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
    /// The estimate exists (false under IPW when no neighbour has action a, and wherever the
    /// action has no data at all).
    pub defined: bool,
    /// How well N(u) covers the action (§3.4).
    #[serde(default)]
    pub overlap: Overlap,
    /// μ and σ are DR's outcome-model term alone: no neighbour in N(u) took the action
    /// (§3.4, DR fallback). Never set for IPW or Regression.
    #[serde(default)]
    pub fallback: bool,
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

/// How precise one action's μ is across a moment field (docs/design.md §3.5): per state
/// dimension, the median and the 90th percentile of the standard errors that exist.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ActionPrecision {
    /// Index of the action.
    pub action: usize,
    /// Pairs (one per point) that have a standard error.
    pub with_se: usize,
    /// Per dimension of μ, the median standard error (null when no pair has one).
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Option<f64>>))]
    pub median: Vec<f64>,
    /// Per dimension of μ, the 90th percentile of the standard errors (null when none).
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Option<f64>>))]
    pub p90: Vec<f64>,
}

/// The `q`-quantile (nearest rank) of `v`, sorted in place; NaN when `v` is empty.
fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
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
    /// Standard errors of `mu` (§3.5), `points × actions × d`. NaN where μ is undefined or has
    /// no standard error (a DR fallback, a single regression neighbour).
    pub mu_se: Vec<f64>,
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
                    no_neighbours: share(pairs().filter(|d| d.overlap == Overlap::None).count()),
                    low_ess: share(pairs().filter(|d| d.overlap == Overlap::Thin).count()),
                    clipped: share(pairs().filter(|d| d.n_clipped > 0).count()),
                }
            })
            .collect()
    }

    /// Per action, the median and 90th percentile of μ's standard errors per dimension, over
    /// the pairs that have them.
    pub fn precision(&self) -> Vec<ActionPrecision> {
        let d = self.dim;
        let mut column = Vec::with_capacity(self.points);
        (0..self.actions)
            .map(|a| {
                let has = |p: &usize| self.mu_se(*p, a).iter().all(|x| x.is_finite());
                let with_se = (0..self.points).filter(has).count();
                let (mut median, mut p90) = (vec![f64::NAN; d], vec![f64::NAN; d]);
                for j in 0..d {
                    column.clear();
                    column.extend((0..self.points).filter(has).map(|p| self.mu_se(p, a)[j]));
                    median[j] = quantile(&mut column, 0.5);
                    p90[j] = quantile(&mut column, 0.9);
                }
                ActionPrecision {
                    action: a,
                    with_se,
                    median,
                    p90,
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
            mu_se: vec![f64::NAN; points * actions * dim],
            diagnostics: vec![Diagnostics::default(); points * actions],
        }
    }

    /// μ of (point, action).
    pub fn mu(&self, point: usize, action: usize) -> &[f64] {
        let o = (point * self.actions + action) * self.dim;
        &self.mu[o..o + self.dim]
    }

    /// Standard errors of μ of (point, action) (§3.5).
    pub fn mu_se(&self, point: usize, action: usize) -> &[f64] {
        let o = (point * self.actions + action) * self.dim;
        &self.mu_se[o..o + self.dim]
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
                overlap: Overlap::classify(n_a, ess),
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

    #[test]
    fn precision_takes_nearest_rank_quantiles_over_pairs_with_a_standard_error() {
        let mut f = MomentField::new(10, 2, 2, ShiftFrame::World);
        // Action 0: SEs 1..=9 on dimension 0 and 10× that on dimension 1; point 9 has none.
        for p in 0..9 {
            f.mu_se[p * 4] = (p + 1) as f64;
            f.mu_se[p * 4 + 1] = 10.0 * (p + 1) as f64;
        }
        let pr = f.precision();
        assert_eq!(pr[0].with_se, 9);
        assert_eq!(pr[0].median, vec![5.0, 50.0]);
        // ⌈0.9·9⌉ = 9th smallest.
        assert_eq!(pr[0].p90, vec![9.0, 90.0]);
        assert_eq!(pr[1].with_se, 0);
        assert!(pr[1].median.iter().chain(&pr[1].p90).all(|x| x.is_nan()));
    }
}
