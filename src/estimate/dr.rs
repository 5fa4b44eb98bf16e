//! The doubly robust (AIPW) estimator over a neighbourhood (DESIGN §3.4).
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
    for j in 0..n {
        let f = &fhat[j * p..(j + 1) * p];
        if actions[j] == a {
            let w = 1.0 / e[j];
            let yj = &y[j * p..(j + 1) * p];
            for q in 0..p {
                out[q] += f[q] / n as f64 + w * (yj[q] - f[q]) / d;
            }
        } else {
            for q in 0..p {
                out[q] += f[q] / n as f64;
            }
        }
    }
    true
}
