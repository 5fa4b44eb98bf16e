//! Propensity ê within a neighbourhood: Nadaraya–Watson, or the logged b_i (docs/design.md §3.3).
use super::metric::wrapped_dist2;

/// Nadaraya–Watson propensity of each neighbour's own action within N(u) (§3.3):
///
/// `ê_{a_i}(u_i) = Σ_j 1[a_j=a_i] K_h(z_i − z_j) / Σ_j K_h(z_i − z_j)`, own point included,
/// Gaussian K. `z` holds the neighbours' covariates, `dims` per neighbour, already divided by
/// scale·h so that `K = exp(−½ |z_i − z_j|²)`; `period` is per covariate in the same units.
/// With no covariates every kernel weight is 1 and ê is the action's share of N(u).
///
/// Writes ê clipped to `[clip, 1]` into `e` and whether it was clipped into `clipped`;
/// `numer` and `denom` are scratch of the neighbourhood's length.
// The symmetric pair loop updates rows i and j together, so it indexes by position.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
pub fn nadaraya_watson(
    z: &[f64],
    dims: usize,
    period: &[f64],
    actions: &[u32],
    clip: f64,
    numer: &mut [f64],
    denom: &mut [f64],
    e: &mut [f64],
    clipped: &mut [bool],
) {
    let k = actions.len();
    numer[..k].fill(1.0);
    denom[..k].fill(1.0);
    for i in 0..k {
        let zi = &z[i * dims..(i + 1) * dims];
        for j in (i + 1)..k {
            let w = if dims == 0 {
                1.0
            } else {
                (-0.5 * wrapped_dist2(zi, &z[j * dims..(j + 1) * dims], period)).exp()
            };
            denom[i] += w;
            denom[j] += w;
            if actions[i] == actions[j] {
                numer[i] += w;
                numer[j] += w;
            }
        }
    }
    for (((ei, ci), &nu), &de) in e
        .iter_mut()
        .zip(clipped.iter_mut())
        .zip(&numer[..k])
        .zip(&denom[..k])
    {
        let raw = nu / de;
        *ci = raw < clip;
        *ei = raw.clamp(clip, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_hand_computed_kernel_ratio_and_clips() {
        // Three neighbours on a line at z = 0, 1, 3 with actions 0, 0, 1.
        let z = [0.0, 1.0, 3.0];
        let per = [f64::INFINITY];
        let acts = [0u32, 0, 1];
        let (mut nu, mut de, mut e, mut cl) = ([0.0; 3], [0.0; 3], [0.0; 3], [false; 3]);
        nadaraya_watson(&z, 1, &per, &acts, 0.02, &mut nu, &mut de, &mut e, &mut cl);
        let k = |d: f64| (-0.5 * d * d).exp();
        let e0 = (1.0 + k(1.0)) / (1.0 + k(1.0) + k(3.0));
        let e1 = (1.0 + k(1.0)) / (1.0 + k(1.0) + k(2.0));
        let e2 = 1.0 / (1.0 + k(3.0) + k(2.0));
        assert!((e[0] - e0).abs() < 1e-15);
        assert!((e[1] - e1).abs() < 1e-15);
        assert!((e[2] - e2).abs() < 1e-15);
        assert_eq!(cl, [false; 3]);
        // A clip above e2 raises it to the clip and counts it.
        nadaraya_watson(&z, 1, &per, &acts, 0.9, &mut nu, &mut de, &mut e, &mut cl);
        assert_eq!(cl, [false, false, true]);
        assert_eq!(e[2], 0.9);
    }

    #[test]
    fn no_covariates_gives_action_share() {
        let acts = [2u32, 2, 1, 2];
        let (mut nu, mut de, mut e, mut cl) = ([0.0; 4], [0.0; 4], [0.0; 4], [false; 4]);
        nadaraya_watson(&[], 0, &[], &acts, 0.02, &mut nu, &mut de, &mut e, &mut cl);
        assert_eq!(e, [0.75, 0.75, 0.25, 0.75]);
    }
}
