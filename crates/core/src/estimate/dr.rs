//! The doubly robust (AIPW) estimator over a neighbourhood (docs/design.md §3.4).
use super::ipw::WeightStats;
use super::settings::Normalization;

/// DR estimate for action `a` (§3.4):
///
/// `mean_{i∈N} f̂_a(u_i) + Σ_i w_i (y_i − f̂_a(u_i)) / D`.
///
/// `y` holds the neighbours' outcomes and `fhat` the outcome model's predictions for action a
/// at each neighbour, `p` values each. Returns `false` and leaves `out` untouched when no
/// neighbour has action a (undefined, never 0).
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
    if stats.n_a == 0 {
        return false;
    }
    let n = actions.len();
    let d = stats.denominator(norm, n);
    out[..p].fill(0.0);
    let inv_n = 1.0 / n as f64;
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
