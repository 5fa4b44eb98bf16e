//! The ARD-RBF kernel with wrapped angle dimensions, its exact gradient and Hessian (§4.2), and
//! a branch-free `exp` that the compiler can vectorise in the O(N²) loops.
use super::error::PlanError;

/// Largest state dimension the planner's fixed-size kernels are instantiated for.
pub const MAX_DIM: usize = 6;

pub use crate::angle::wrap_angle;

/// 1.5 · 2^52: `(x + M) − M` rounds x to an integer (ties to even) for |x| < 2^51, and the low
/// mantissa bits of `x + M` then hold that integer in two's complement.
pub(crate) const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;
/// ln 2 split for Cody–Waite reduction: `LN2_HI` has trailing zero bits, so `k·LN2_HI` is exact.
pub(crate) const LN2_HI: f64 = 6.931_471_803_691_238_2e-1;
/// The rest of ln 2.
pub(crate) const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// Taylor coefficients of e^r from 1/12! down to 1, in Horner order: for |r| ≤ ln2/2 the
/// remainder is below 2e-16 relative. Shared by the scalar and the vectorised exponential.
pub(crate) const EXP_TAYLOR: [f64; 13] = [
    1.0 / 479_001_600.0,
    1.0 / 39_916_800.0,
    1.0 / 3_628_800.0,
    1.0 / 362_880.0,
    1.0 / 40_320.0,
    1.0 / 5_040.0,
    1.0 / 720.0,
    1.0 / 120.0,
    1.0 / 24.0,
    1.0 / 6.0,
    0.5,
    1.0,
    1.0,
];

/// Round to nearest (ties to even) for |x| < 2^51 without a libm call, so loops vectorise.
#[inline(always)]
pub fn round_half_even(x: f64) -> f64 {
    (x + ROUND_MAGIC) - ROUND_MAGIC
}

/// `exp(x)` for x ≤ 0 to about 2 ulp, branch-free; returns 0 below −708 (§4.2 kernel values).
#[inline(always)]
pub fn exp_nonpositive(x: f64) -> f64 {
    let xc = x.max(-708.0);
    let shifted = xc * std::f64::consts::LOG2_E + ROUND_MAGIC;
    let kf = shifted - ROUND_MAGIC;
    let r = (xc - kf * LN2_HI) - kf * LN2_LO;
    let mut p = EXP_TAYLOR[0];
    for &c in &EXP_TAYLOR[1..] {
        p = p * r + c;
    }
    // The low mantissa bits of `shifted` hold k in two's complement; build 2^k directly.
    let k = shifted.to_bits().wrapping_sub(ROUND_MAGIC.to_bits());
    let scale = f64::from_bits(k.wrapping_add(1023) << 52);
    let y = p * scale;
    if x < -708.0 {
        0.0
    } else {
        y
    }
}

/// Default relative kernel tail dropped by the truncated sums (§4.7): terms with
/// `k < KERNEL_TAIL · k(0)` are left out. 1e-6 (r = 5.26) was tried and flips the goal test's
/// decisions 7 lengthscales from the goal (tests/plan_problem.rs), where the gradient is tiny.
pub const KERNEL_TAIL: f64 = 1e-8;

/// The truncation radius in lengthscales at which the RBF falls to `tail` of its peak,
/// `r = √(−2 ln tail)` (6.07 for 1e-8, 5.26 for 1e-6).
pub fn tail_radius(tail: f64) -> f64 {
    (-2.0 * tail.ln()).sqrt()
}

/// ARD-RBF kernel `k(x,y) = exp(−½ Σ_d (d_d/l_d)²)`, `d = x − y` wrapped on angle dims (§4.2).
#[derive(Debug, Clone, PartialEq)]
pub struct ArdRbf {
    lengthscales: Vec<f64>,
    inv_l2: Vec<f64>,
    angle: Vec<bool>,
}

impl ArdRbf {
    /// A kernel with these lengthscales; `angle[d]` marks wrapped dimensions.
    pub fn new(lengthscales: &[f64], angle: &[bool]) -> Result<Self, PlanError> {
        if lengthscales.len() != angle.len() {
            return Err(PlanError::ShapeMismatch {
                field: "lengthscales",
                expected: angle.len(),
                got: lengthscales.len(),
            });
        }
        if let Some(index) = lengthscales
            .iter()
            .position(|l| !(l.is_finite() && *l > 0.0))
        {
            return Err(super::settings::PlannerSettingsError::Lengthscale {
                index,
                value: lengthscales[index],
            }
            .into());
        }
        Ok(Self {
            lengthscales: lengthscales.to_vec(),
            inv_l2: lengthscales.iter().map(|l| 1.0 / (l * l)).collect(),
            angle: angle.to_vec(),
        })
    }

    /// The lengthscales l_d.
    pub fn lengthscales(&self) -> &[f64] {
        &self.lengthscales
    }

    /// `Λ⁻¹` diagonal, `1/l_d²`.
    pub fn inv_l2(&self) -> &[f64] {
        &self.inv_l2
    }

    /// The angle mask.
    pub fn angle(&self) -> &[bool] {
        &self.angle
    }

    /// State dimension.
    pub fn dim(&self) -> usize {
        self.lengthscales.len()
    }

    /// `d = x − y`, wrapped to (−π, π] on angle dimensions.
    pub fn difference(&self, x: &[f64], y: &[f64], out: &mut [f64]) {
        for d in 0..self.dim() {
            let v = x[d] - y[d];
            out[d] = if self.angle[d] { wrap_angle(v) } else { v };
        }
    }

    /// `k(x, y)`.
    pub fn value(&self, x: &[f64], y: &[f64]) -> f64 {
        let mut q = 0.0;
        for d in 0..self.dim() {
            let v = x[d] - y[d];
            let v = if self.angle[d] { wrap_angle(v) } else { v };
            q += v * v * self.inv_l2[d];
        }
        (-0.5 * q).exp()
    }

    /// `∇_x k = −u k` with `u = Λ⁻¹ d` (§4.2); writes `grad` and returns k.
    pub fn gradient(&self, x: &[f64], y: &[f64], grad: &mut [f64]) -> f64 {
        self.difference(x, y, grad);
        let mut q = 0.0;
        for d in 0..self.dim() {
            q += grad[d] * grad[d] * self.inv_l2[d];
        }
        let k = (-0.5 * q).exp();
        for d in 0..self.dim() {
            grad[d] *= -self.inv_l2[d] * k;
        }
        k
    }

    /// `∇²_x k = (u uᵀ − Λ⁻¹) k` (§4.2); writes row-major `hess` (d×d), `grad`, returns k.
    pub fn hessian(&self, x: &[f64], y: &[f64], grad: &mut [f64], hess: &mut [f64]) -> f64 {
        let n = self.dim();
        let mut u = vec![0.0; n];
        self.difference(x, y, &mut u);
        let mut q = 0.0;
        for d in 0..n {
            q += u[d] * u[d] * self.inv_l2[d];
            u[d] *= self.inv_l2[d];
        }
        let k = (-0.5 * q).exp();
        for a in 0..n {
            grad[a] = -u[a] * k;
            for b in 0..n {
                let diag = if a == b { self.inv_l2[a] } else { 0.0 };
                hess[a * n + b] = (u[a] * u[b] - diag) * k;
            }
        }
        k
    }
}

/// `v`, `∇v` and `∇²v` of `v = Σ_j α_j k(s, s_j)` at one point (§4.3), Hessian row-major.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValueDerivatives {
    /// v(s).
    pub v: f64,
    /// ∇v(s), first `d` entries used.
    pub grad: [f64; MAX_DIM],
    /// ∇²v(s), row-major `d × d` in the first `d²` entries.
    pub hess: [f64; MAX_DIM * MAX_DIM],
}

impl ValueDerivatives {
    /// All zeros (v = 0).
    pub const ZERO: Self = Self {
        v: 0.0,
        grad: [0.0; MAX_DIM],
        hess: [0.0; MAX_DIM * MAX_DIM],
    };
}

/// Per-dimension constants of the scaled geometry: `z = s/l`, so `u = Λ⁻¹ d = δ_z / l`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Geometry<const D: usize> {
    /// `2π/l` on angle dims, 0 on linear dims (makes the wrap branch-free).
    pub period: [f64; D],
    /// `1/period`, 0 on linear dims.
    pub inv_period: [f64; D],
    /// `1/l`.
    pub inv_l: [f64; D],
}

impl<const D: usize> Geometry<D> {
    /// From the per-dimension periods and lengthscales.
    pub fn new(period: &[f64], lengthscales: &[f64]) -> Self {
        let mut g = Self {
            period: [0.0; D],
            inv_period: [0.0; D],
            inv_l: [0.0; D],
        };
        for k in 0..D {
            g.period[k] = period[k];
            g.inv_period[k] = if period[k] > 0.0 {
                1.0 / period[k]
            } else {
                0.0
            };
            g.inv_l[k] = 1.0 / lengthscales[k];
        }
        g
    }
}

/// Pass A of every kernel sum: for the `m` points `z_cols[k][t]` (t < m) compute the scaled
/// squared distance `q_t`, `k_t = exp(−q_t/2)` and `u_t = Λ⁻¹ d_t` (written at
/// `u[k·stride + off + t]`). Branch-free so that it vectorises.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn pair_terms<const D: usize>(
    zi: &[f64; D],
    z_cols: [&[f64]; D],
    geo: &Geometry<D>,
    q: &mut [f64],
    k: &mut [f64],
    u: &mut [f64],
    stride: usize,
    off: usize,
) {
    let m = q.len();
    for c in &z_cols {
        assert_eq!(c.len(), m);
    }
    assert_eq!(k.len(), m);
    let mut rows = u.chunks_mut(stride);
    // Exact-length slices per dimension let the compiler drop the bounds checks and vectorise.
    let us: [&mut [f64]; D] =
        std::array::from_fn(|_| rows.next().map_or(&mut [][..], |r| &mut r[off..off + m]));
    for row in &us {
        assert_eq!(row.len(), m);
    }
    for t in 0..m {
        let mut qt = 0.0;
        for dd in 0..D {
            let mut delta = zi[dd] - z_cols[dd][t];
            delta -= geo.period[dd] * round_half_even(delta * geo.inv_period[dd]);
            qt += delta * delta;
            us[dd][t] = delta * geo.inv_l[dd];
        }
        q[t] = qt;
        k[t] = exp_nonpositive(-0.5 * qt);
    }
}

/// Pass B: add `Σ_t α_t k_t [1, −u_t, u_t u_tᵀ]` over the terms with `q_t ≤ r2` into `acc`
/// (the `−Λ⁻¹ v` part of the Hessian is added by [`finish_derivatives`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn accumulate<const D: usize>(
    alpha: &[f64],
    q: &[f64],
    k: &[f64],
    u: &[f64],
    stride: usize,
    off: usize,
    r2: f64,
    acc: &mut ValueDerivatives,
) {
    let m = alpha.len();
    assert!(q.len() == m && k.len() == m && u.len() >= (D - 1) * stride + off + m);
    let mut v = 0.0;
    let mut g = [0.0; D];
    let mut h = [[0.0; D]; D];
    for t in 0..m {
        let w = if q[t] <= r2 { alpha[t] * k[t] } else { 0.0 };
        v += w;
        let mut ut = [0.0; D];
        for dd in 0..D {
            ut[dd] = u[dd * stride + off + t];
            g[dd] -= w * ut[dd];
        }
        for a in 0..D {
            let wa = w * ut[a];
            for b in a..D {
                h[a][b] += wa * ut[b];
            }
        }
    }
    acc.v += v;
    for a in 0..D {
        acc.grad[a] += g[a];
        for b in a..D {
            acc.hess[a * D + b] += h[a][b];
        }
    }
}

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

/// Symmetrise the upper-triangle accumulation and subtract `Λ⁻¹ v` (§4.2 Hessian).
pub(crate) fn finish_derivatives<const D: usize>(acc: &mut ValueDerivatives, inv_l2: &[f64]) {
    for a in 0..D {
        acc.hess[a * D + a] -= acc.v * inv_l2[a];
        for b in a + 1..D {
            acc.hess[b * D + a] = acc.hess[a * D + b];
        }
    }
}

/// Call `$f::<D>($args)` for the runtime dimension `$d` (1..=MAX_DIM).
macro_rules! dispatch_dim {
    ($d:expr, $f:ident ( $($args:expr),* )) => {
        match $d {
            1 => $f::<1>($($args),*),
            2 => $f::<2>($($args),*),
            3 => $f::<3>($($args),*),
            4 => $f::<4>($($args),*),
            5 => $f::<5>($($args),*),
            _ => $f::<6>($($args),*),
        }
    };
}
pub(crate) use dispatch_dim;

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn fast_exp_matches_libm() {
        let mut worst: f64 = 0.0;
        for i in 0..200_000 {
            let x = -(i as f64) * 700.0 / 200_000.0 - 1e-3 * (i % 7) as f64;
            let a = exp_nonpositive(x);
            let b = x.exp();
            worst = worst.max(((a - b) / b).abs());
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
        assert_eq!(exp_nonpositive(-800.0), 0.0);
        assert_eq!(exp_nonpositive(0.0), 1.0);
    }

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

    #[test]
    fn default_truncation_drops_terms_below_the_tail() {
        let r = tail_radius(KERNEL_TAIL);
        assert!(((-0.5 * r * r).exp() - KERNEL_TAIL).abs() < 1e-18);
        assert!((r - 6.0697).abs() < 1e-3);
    }
}
