//! Inverse propensity weighting over a neighbourhood (docs/design.md §3.4).
use super::settings::Normalization;

/// The IPW weights `w_i = 1[a_i=a]/ê_i` of one (point, action), summarised for the estimators
/// and the diagnostics of §3.4.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightStats {
    /// Count of action a in N(u).
    pub n_a: u32,
    /// `Σ w`.
    pub sum_w: f64,
    /// `Σ w²`.
    pub sum_w2: f64,
    /// Smallest ê among the neighbours with action a (NaN when n_a = 0).
    pub e_min: f64,
    /// Largest ê among the neighbours with action a (NaN when n_a = 0).
    pub e_max: f64,
    /// Neighbours with action a whose ê was clipped.
    pub n_clipped: u32,
}

impl WeightStats {
    /// Summarise the weights for action `a` from the neighbours' actions, propensities
    /// (already clipped) and clip flags.
    pub fn new(actions: &[u32], e: &[f64], clipped: &[bool], a: u32) -> Self {
        let mut s = Self {
            n_a: 0,
            sum_w: 0.0,
            sum_w2: 0.0,
            e_min: f64::NAN,
            e_max: f64::NAN,
            n_clipped: 0,
        };
        for ((&aj, &ej), &cj) in actions.iter().zip(e).zip(clipped) {
            if aj != a {
                continue;
            }
            let w = 1.0 / ej;
            s.n_a += 1;
            s.sum_w += w;
            s.sum_w2 += w * w;
            s.e_min = if s.n_a == 1 { ej } else { s.e_min.min(ej) };
            s.e_max = if s.n_a == 1 { ej } else { s.e_max.max(ej) };
            s.n_clipped += u32::from(cj);
        }
        s
    }

    /// Effective sample size `(Σw)²/Σw²`, 0 when no neighbour has the action.
    pub fn ess(&self) -> f64 {
        if self.n_a == 0 {
            0.0
        } else {
            self.sum_w * self.sum_w / self.sum_w2
        }
    }

    /// The denominator D: `Σw` (Hájek) or `|N|` (Horvitz–Thompson).
    pub fn denominator(&self, norm: Normalization, n: usize) -> f64 {
        match norm {
            Normalization::Hajek => self.sum_w,
            Normalization::HorvitzThompson => n as f64,
        }
    }
}

/// IPW estimate of the outcome mean for action `a` (§3.4): `Σ w_i y_i / D`.
///
/// `y` holds the neighbours' outcomes, `p` per neighbour. Returns `false` and leaves `out`
/// untouched when no neighbour has action a: the estimate is then undefined, never 0.
#[allow(clippy::too_many_arguments)]
pub fn ipw_estimate(
    y: &[f64],
    p: usize,
    actions: &[u32],
    e: &[f64],
    stats: &WeightStats,
    a: u32,
    norm: Normalization,
    out: &mut [f64],
) -> bool {
    if stats.n_a == 0 {
        return false;
    }
    out[..p].fill(0.0);
    for (j, (&aj, &ej)) in actions.iter().zip(e).enumerate() {
        if aj != a {
            continue;
        }
        let w = 1.0 / ej;
        for (o, &v) in out[..p].iter_mut().zip(&y[j * p..(j + 1) * p]) {
            *o += w * v;
        }
    }
    let d = stats.denominator(norm, actions.len());
    out[..p].iter_mut().for_each(|o| *o /= d);
    true
}
