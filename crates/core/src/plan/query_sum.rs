//! The query's fused kernel sum (§4.7): the portable loop, and the dispatch to the AVX2 / AVX-512
//! versions in [`super::simd`]. Its own module so that `kernel` (the math both use) and `simd`
//! (the vector code) do not import each other.
use super::kernel::{exp_nonpositive, round_half_even, Geometry, ValueDerivatives};

/// Lanes of the query's kernel sum: independent partial sums that the compiler maps onto SIMD
/// registers (a single running sum is a serial dependency chain it must not reorder).
const LANES: usize = 4;

/// One-pass truncated kernel sum for a query (§4.7): for the `m` points `z_cols[k][t]` add
/// `α_t k_t [1, −u_t, u_t u_tᵀ]` over `q_t ≤ r2` into `acc` (upper Hessian triangle, finished by
/// [`finish_derivatives`]) and store each scaled squared distance in `q_out[t]`. No allocation;
/// on x86-64 with AVX2 and FMA the whole groups of four go through [`super::simd`].
#[inline(always)]
pub(crate) fn fused_query_sum<const D: usize>(
    zq: &[f64; D],
    z_cols: [&[f64]; D],
    alpha: &[f64],
    geo: &Geometry<D>,
    r2: f64,
    q_out: &mut [f64],
    acc: &mut ValueDerivatives,
) {
    fused_query_sum_with::<D>(zq, z_cols, alpha, geo, r2, q_out, acc, true)
}

/// [`fused_query_sum`] with the vectorised path allowed or not (tests compare the two).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn fused_query_sum_with<const D: usize>(
    zq: &[f64; D],
    z_cols: [&[f64]; D],
    alpha: &[f64],
    geo: &Geometry<D>,
    r2: f64,
    q_out: &mut [f64],
    acc: &mut ValueDerivatives,
    vectorised: bool,
) {
    let m = alpha.len();
    for c in &z_cols {
        assert_eq!(c.len(), m);
    }
    assert_eq!(q_out.len(), m);
    let mut v = [0.0; LANES];
    let mut g = [[0.0; LANES]; D];
    let mut h = [[[0.0; LANES]; D]; D];
    let full = m - m % LANES;
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn term<const D: usize>(
        t: usize,
        l: usize,
        zq: &[f64; D],
        z_cols: &[&[f64]; D],
        alpha: &[f64],
        geo: &Geometry<D>,
        r2: f64,
        q_out: &mut [f64],
        v: &mut [f64; LANES],
        g: &mut [[f64; LANES]; D],
        h: &mut [[[f64; LANES]; D]; D],
    ) {
        let mut qt = 0.0;
        let mut ut = [0.0; D];
        for dd in 0..D {
            let mut delta = zq[dd] - z_cols[dd][t];
            delta -= geo.period[dd] * round_half_even(delta * geo.inv_period[dd]);
            qt += delta * delta;
            ut[dd] = delta * geo.inv_l[dd];
        }
        q_out[t] = qt;
        let k = exp_nonpositive(-0.5 * qt);
        let w = if qt <= r2 { alpha[t] * k } else { 0.0 };
        v[l] += w;
        for a in 0..D {
            g[a][l] -= w * ut[a];
            let wa = w * ut[a];
            for b in a..D {
                h[a][b][l] += wa * ut[b];
            }
        }
    }
    // The vectorised path takes every whole group of four; the scalar lanes finish the rest.
    #[cfg(target_arch = "x86_64")]
    let mut t0 = {
        use super::simd::{avx2, avx512, query_isa, QueryIsa};
        // SAFETY: `query_isa` has detected the features each path is compiled for, and every
        // slice holds `m` values (asserted above).
        match query_isa() {
            // SAFETY: as above, AVX-512F was detected.
            QueryIsa::Avx512 if vectorised => unsafe {
                avx512::fused_query_sum::<D>(zq, &z_cols, alpha, geo, r2, q_out, m, acc)
            },
            // SAFETY: as above, AVX2 and FMA were detected.
            QueryIsa::Avx2Fma if vectorised => unsafe {
                avx2::fused_query_sum::<D>(zq, &z_cols, alpha, geo, r2, q_out, m, acc)
            },
            _ => 0,
        }
    };
    #[cfg(not(target_arch = "x86_64"))]
    let mut t0 = {
        let _ = vectorised;
        0
    };
    while t0 < full {
        for l in 0..LANES {
            term(
                t0 + l,
                l,
                zq,
                &z_cols,
                alpha,
                geo,
                r2,
                q_out,
                &mut v,
                &mut g,
                &mut h,
            );
        }
        t0 += LANES;
    }
    for t in full..m {
        term(
            t, 0, zq, &z_cols, alpha, geo, r2, q_out, &mut v, &mut g, &mut h,
        );
    }
    acc.v += v.iter().sum::<f64>();
    for a in 0..D {
        acc.grad[a] += g[a].iter().sum::<f64>();
        for b in a..D {
            acc.hess[a * D + b] += h[a][b].iter().sum::<f64>();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::kernel::{finish_derivatives, tail_radius, ArdRbf, KERNEL_TAIL};
    use std::f64::consts::PI;

    /// Untruncated `v, ∇v, ∇²v` at `x` by the reference kernel API.
    fn full_sum(kern: &ArdRbf, pts: &[[f64; 2]], alpha: &[f64], x: &[f64; 2]) -> ValueDerivatives {
        let mut out = ValueDerivatives::ZERO;
        let (mut g, mut h) = ([0.0; 2], [0.0; 4]);
        for (p, &a) in pts.iter().zip(alpha) {
            out.v += a * kern.hessian(x, p, &mut g, &mut h);
            for k in 0..2 {
                out.grad[k] += a * g[k];
            }
            for k in 0..4 {
                out.hess[k] += a * h[k];
            }
        }
        out
    }

    /// Fused sum over all points (one range), truncated at `r` lengthscales.
    fn fused(
        kern: &ArdRbf,
        pts: &[[f64; 2]],
        alpha: &[f64],
        x: &[f64; 2],
        r: f64,
    ) -> ValueDerivatives {
        fused_with(kern, pts, alpha, x, r, true).0
    }

    /// [`fused`] with the vectorised path allowed or not; also returns the squared distances.
    fn fused_with(
        kern: &ArdRbf,
        pts: &[[f64; 2]],
        alpha: &[f64],
        x: &[f64; 2],
        r: f64,
        vectorised: bool,
    ) -> (ValueDerivatives, Vec<f64>) {
        let l = kern.lengthscales();
        // Dimension 1 is an angle of period 2π, as in the planner's scaled geometry.
        let geo = Geometry::<2>::new(&[0.0, 2.0 * PI / l[1]], l);
        let cols: Vec<Vec<f64>> = (0..2)
            .map(|k| pts.iter().map(|p| p[k] / l[k]).collect())
            .collect();
        let zq = [x[0] / l[0], x[1] / l[1]];
        let mut q = vec![0.0; pts.len()];
        let mut acc = ValueDerivatives::ZERO;
        fused_query_sum_with::<2>(
            &zq,
            [&cols[0], &cols[1]],
            alpha,
            &geo,
            r * r,
            &mut q,
            &mut acc,
            vectorised,
        );
        finish_derivatives::<2>(&mut acc, kern.inv_l2());
        (acc, q)
    }

    #[test]
    fn vectorised_query_sum_matches_the_portable_loop() {
        use rand::{Rng, SeedableRng};
        if crate::plan::simd::query_isa() == crate::plan::simd::QueryIsa::Portable {
            eprintln!("vectorised_query_sum_matches_the_portable_loop: skipped, no AVX2 here");
            return;
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let l = [1.5, 0.4];
        let kern = ArdRbf::new(&l, &[false, true]).unwrap();
        // 1003 points: the last three go through the scalar remainder.
        let pts: Vec<[f64; 2]> = (0..1003)
            .map(|_| [rng.random_range(-10.0..10.0), rng.random_range(-PI..PI)])
            .collect();
        let alpha: Vec<f64> = pts.iter().map(|_| rng.random_range(-1.0..1.0)).collect();
        let abs_alpha: f64 = alpha.iter().map(|a| a.abs()).sum();
        let mut queries: Vec<[f64; 2]> = (0..30)
            .map(|_| [rng.random_range(-12.0..12.0), rng.random_range(-4.0..4.0)])
            .collect();
        // Far away every exp underflows (exponent below −708): the sums must be exactly zero.
        queries.push([2.0e3, 0.0]);
        for x in &queries {
            for r in [tail_radius(KERNEL_TAIL), 1e3] {
                let (a, qa) = fused_with(&kern, &pts, &alpha, x, r, true);
                let (b, qb) = fused_with(&kern, &pts, &alpha, x, r, false);
                for (s, t) in qa.iter().zip(&qb) {
                    assert!((s - t).abs() <= 1e-13 * t.abs().max(1.0), "q {s} vs {t}");
                }
                assert!(
                    (a.v - b.v).abs() <= 1e-13 * abs_alpha,
                    "v {} vs {}",
                    a.v,
                    b.v
                );
                for k in 0..2 {
                    assert!((a.grad[k] - b.grad[k]).abs() <= 1e-13 * abs_alpha / 0.4);
                }
                for k in 0..4 {
                    assert!((a.hess[k] - b.hess[k]).abs() <= 1e-13 * abs_alpha / 0.16);
                }
            }
        }
        let (far, _) = fused_with(&kern, &pts, &alpha, &[2.0e3, 0.0], 1e3, true);
        assert_eq!(far.v, 0.0);
        assert!(far.grad[..2]
            .iter()
            .chain(&far.hess[..4])
            .all(|&x| x == 0.0));
    }

    #[test]
    fn fused_query_sum_matches_the_kernel_and_the_tail_bound() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        // 2-D: a linear dimension and an angle; spacing 1 and π/16, lengthscale 2.5 spacings.
        let l = [2.5, 2.5 * PI / 16.0];
        let kern = ArdRbf::new(&l, &[false, true]).unwrap();
        let mut pts = Vec::new();
        for i in 0..61 {
            for j in 0..32 {
                pts.push([i as f64 - 30.0, -PI + PI / 16.0 * j as f64 + 1e-3]);
            }
        }
        pts.pop(); // 1951 points: not a multiple of the lane count, so the remainder loop runs.
        let alpha: Vec<f64> = pts.iter().map(|_| rng.random_range(-1.0..1.0)).collect();
        let abs_alpha: f64 = alpha.iter().map(|a| a.abs()).sum();
        let r = tail_radius(KERNEL_TAIL);
        let l_min = l[0].min(l[1]);
        let (mut worst_v, mut worst_g, mut worst_h) = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..40 {
            let x = [rng.random_range(-20.0..20.0), rng.random_range(-PI..PI)];
            let want = full_sum(&kern, &pts, &alpha, &x);
            // No truncation: the fused loop is the reference sum up to rounding.
            let all = fused(&kern, &pts, &alpha, &x, 1e3);
            assert!((all.v - want.v).abs() <= 1e-12 * abs_alpha);
            for k in 0..2 {
                assert!((all.grad[k] - want.grad[k]).abs() <= 1e-12 * abs_alpha / l_min);
            }
            for k in 0..4 {
                assert!((all.hess[k] - want.hess[k]).abs() <= 1e-12 * abs_alpha / (l_min * l_min));
            }
            // Truncated at the default radius: every dropped term is below the tail bound,
            // |k| ≤ τ, |∇k| ≤ (r/l)τ, |∇²k| ≤ ((r² + 1)/l²)τ, so the sums are within Σ|α|× that.
            let cut = fused(&kern, &pts, &alpha, &x, r);
            let ev = (cut.v - want.v).abs() / abs_alpha;
            let eg = (0..2)
                .map(|k| (cut.grad[k] - want.grad[k]).abs())
                .fold(0.0, f64::max)
                * l_min
                / abs_alpha;
            let eh = (0..4)
                .map(|k| (cut.hess[k] - want.hess[k]).abs())
                .fold(0.0, f64::max)
                * l_min
                * l_min
                / abs_alpha;
            worst_v = worst_v.max(ev);
            worst_g = worst_g.max(eg);
            worst_h = worst_h.max(eh);
        }
        eprintln!("truncation r={r:.3}: max |Δv|, l|Δ∇v|, l²|Δ∇²v| over Σ|α| = {worst_v:.2e}, {worst_g:.2e}, {worst_h:.2e}");
        assert!(worst_v <= KERNEL_TAIL);
        assert!(worst_g <= r * KERNEL_TAIL);
        assert!(worst_h <= (r * r + 1.0) * KERNEL_TAIL);
        // The truncation is not vacuous here: the ball leaves out most of the 60 × 2π grid.
        assert!(worst_v > 0.0);
    }
}
