//! Inverse propensity weighting over a neighbourhood (docs/design.md §3.4), with its
//! influence-function standard error (§3.5).
use super::field::LOW_ESS;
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
    /// `Σ w³` (the small-sample factor of §3.5).
    pub sum_w3: f64,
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
            sum_w3: 0.0,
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
            s.sum_w3 += w * w * w;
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

    /// The factor that makes the Hájek sandwich `Σ w_i² (y_i − μ̂)² / (Σw)²` unbiased for
    /// `Var μ̂` when the y_i are independent with one variance (§3.5):
    /// `S₂ / (S₂ − 2 S₃/S₁ + S₂²/S₁²)`, `S_k = Σ w^k`; n_a/(n_a − 1) for equal weights.
    /// NaN when n_a < 2.
    pub fn small_sample_factor(&self) -> f64 {
        if self.n_a < 2 {
            return f64::NAN;
        }
        let (s1, s2, s3) = (self.sum_w, self.sum_w2, self.sum_w3);
        s2 / (s2 - 2.0 * s3 / s1 + s2 * s2 / (s1 * s1))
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

/// Influence-function standard errors of the first `out.len()` components of an IPW estimate
/// `mu` (§3.5):
///
/// - Hájek: `sqrt(c · Σ w_i² (y_i − μ̂)² / (Σw)²)`, the linearised ratio with the
///   [`WeightStats::small_sample_factor`] c (the plain standard error of a mean when the
///   weights are equal);
/// - Horvitz–Thompson: `sqrt(Σ (w_i y_i − μ̂)² / (n(n−1)))` over all of N(u), w_i = 0 off a.
///
/// NaN when the effective sample size is below [`LOW_ESS`]: a variance estimated from fewer
/// effective rows is itself too noisy for an interval to hold its level.
#[allow(clippy::too_many_arguments)]
pub fn ipw_standard_error(
    y: &[f64],
    p: usize,
    actions: &[u32],
    e: &[f64],
    stats: &WeightStats,
    a: u32,
    norm: Normalization,
    mu: &[f64],
    out: &mut [f64],
) {
    let n = actions.len();
    if stats.ess() < LOW_ESS || n < 2 {
        out.fill(f64::NAN);
        return;
    }
    for (q, o) in out.iter_mut().enumerate() {
        let mut sum2 = 0.0;
        for (j, (&aj, &ej)) in actions.iter().zip(e).enumerate() {
            let w = if aj == a { 1.0 / ej } else { 0.0 };
            let dev = match norm {
                Normalization::Hajek => w * (y[j * p + q] - mu[q]),
                Normalization::HorvitzThompson => w * y[j * p + q] - mu[q],
            };
            sum2 += dev * dev;
        }
        let var = match norm {
            Normalization::Hajek => {
                stats.small_sample_factor() * sum2 / (stats.sum_w * stats.sum_w)
            }
            Normalization::HorvitzThompson => {
                let nf = n as f64;
                sum2 / (nf * (nf - 1.0))
            }
        };
        *o = var.sqrt();
    }
}
