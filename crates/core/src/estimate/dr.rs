//! The doubly robust (AIPW) estimator over a neighbourhood (docs/design.md §3.4), with its
//! influence-function standard error (§3.5).
use super::field::LOW_ESS;
use super::ipw::WeightStats;
use super::settings::Normalization;

/// DR estimate for action `a` (§3.4):
///
/// `mean_{i∈N} f̂_a(u_i) + Σ_i w_i (y_i − f̂_a(u_i)) / D`.
///
/// `y` holds the neighbours' outcomes and `fhat` the outcome model's predictions for action a
/// at each neighbour, `p` values each. Where no neighbour has action a the weighted term is
/// empty and the estimate is the outcome-model term alone (the DR fallback of §3.4). Returns
/// `false`, with `out` untouched, when that term is undefined (f̂_a is NaN: the action has no
/// data at all).
#[allow(clippy::too_many_arguments)]
pub fn dr_estimate(
    y: &[f64],
    fhat: &[f64],
    p: usize,
    actions: &[u32],
    e: &[f64],
    stats: &WeightStats,
    a: u32,
    norm: Normalization,
    out: &mut [f64],
) -> bool {
    let n = actions.len();
    if n == 0 || fhat[..n * p].iter().any(|f| f.is_nan()) {
        return false;
    }
    out[..p].fill(0.0);
    let inv_n = 1.0 / n as f64;
    // With n_a = 0, D = Σw = 0 under Hájek; the weighted term is empty and is skipped.
    let d = stats.denominator(norm, n);
    for (j, (&aj, &ej)) in actions.iter().zip(e).enumerate() {
        let f = &fhat[j * p..(j + 1) * p];
        if aj == a {
            let w = 1.0 / ej;
            let yj = &y[j * p..(j + 1) * p];
            for ((o, &fq), &yq) in out[..p].iter_mut().zip(f).zip(yj) {
                *o += fq * inv_n + w * (yq - fq) / d;
            }
        } else {
            for (o, &fq) in out[..p].iter_mut().zip(f) {
                *o += fq * inv_n;
            }
        }
    }
    true
}

/// Influence-function standard errors of the first `out.len()` components of a DR estimate
/// (§3.5): `sqrt(Σ φ_i² / (n(n−1)))` with
///
/// - Horvitz–Thompson: `φ_i = f̂_i + w_i (y_i − f̂_i) − μ̂`;
/// - Hájek: `φ_i = (f̂_i − f̄) + b · n w_i (r_i − r̄_w) / Σw`, `r = y − f̂`,
///   `r̄_w = Σ w r / Σ w`, the linearisation of the ratio; `b² = c (n−1)/n` with c the
///   [`WeightStats::small_sample_factor`], so that the residual part alone is IPW's Hájek
///   sandwich of the residuals.
///
/// NaN when the effective sample size is below [`LOW_ESS`] (as for IPW), and so always for
/// the fallback (n_a = 0): the outcome model alone, whose error away from its data no
/// variance captures.
#[allow(clippy::too_many_arguments)]
pub fn dr_standard_error(
    y: &[f64],
    fhat: &[f64],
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
    let nf = n as f64;
    for (q, o) in out.iter_mut().enumerate() {
        let f = |j: usize| fhat[j * p + q];
        let r = |j: usize| y[j * p + q] - f(j);
        let mut sum2 = 0.0;
        match norm {
            Normalization::HorvitzThompson => {
                for (j, (&aj, &ej)) in actions.iter().zip(e).enumerate() {
                    let w = if aj == a { 1.0 / ej } else { 0.0 };
                    let phi = f(j) + w * r(j) - mu[q];
                    sum2 += phi * phi;
                }
            }
            Normalization::Hajek => {
                let fbar = (0..n).map(f).sum::<f64>() / nf;
                let mut rw = 0.0;
                for (j, (&aj, &ej)) in actions.iter().zip(e).enumerate() {
                    if aj == a {
                        rw += r(j) / ej;
                    }
                }
                let rbar = rw / stats.sum_w;
                let b = (stats.small_sample_factor() * (nf - 1.0) / nf).sqrt();
                let scale = b * nf / stats.sum_w;
                for (j, (&aj, &ej)) in actions.iter().zip(e).enumerate() {
                    let w = if aj == a { 1.0 / ej } else { 0.0 };
                    let phi = (f(j) - fbar) + scale * w * (r(j) - rbar);
                    sum2 += phi * phi;
                }
            }
        }
        *o = (sum2 / (nf * (nf - 1.0))).sqrt();
    }
}
