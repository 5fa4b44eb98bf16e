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

    #[test]
    fn default_truncation_drops_terms_below_the_tail() {
        let r = tail_radius(KERNEL_TAIL);
        assert!(((-0.5 * r * r).exp() - KERNEL_TAIL).abs() < 1e-18);
        assert!((r - 6.0697).abs() < 1e-3);
    }
}
