//! Explicitly vectorised query kernel sum (§4.7) for x86-64, AVX-512 or AVX2 + FMA, chosen at
//! run time. The portable loop in [`super::kernel::fused_query_sum`] compiles to scalar code (the
//! bit-level 2^k step of the exponential defeats the auto-vectoriser), and a query's cost is
//! this sum over every supporting state inside the truncation ball.

use super::kernel::{Geometry, ValueDerivatives, EXP_TAYLOR, LN2_HI, LN2_LO, ROUND_MAGIC};

use std::sync::atomic::{AtomicBool, Ordering};

/// The instruction set a query's kernel sum runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QueryIsa {
    /// 8 lanes of f64 (x86-64 AVX-512F).
    Avx512,
    /// 4 lanes of f64 with fused multiply-add (x86-64 AVX2 + FMA).
    Avx2Fma,
    /// The portable loop.
    Portable,
}

static PORTABLE_ONLY: AtomicBool = AtomicBool::new(false);

/// Force the portable loop (`true`) or allow the vectorised paths again (`false`), process-wide;
/// for benchmarks that measure the vectorised query against the portable one in the same run.
pub fn force_portable_query(portable: bool) {
    PORTABLE_ONLY.store(portable, Ordering::Relaxed);
}

/// The instruction set queries use on this CPU now (std caches the feature detection).
#[inline]
pub fn query_isa() -> QueryIsa {
    if PORTABLE_ONLY.load(Ordering::Relaxed) {
        return QueryIsa::Portable;
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return QueryIsa::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return QueryIsa::Avx2Fma;
        }
    }
    QueryIsa::Portable
}

/// The query sum over whole groups of `LANES` terms, written once over each ISA's lane ops
/// (`splat`, `load`, …); the `m mod LANES` remainder is left to the caller, and the number of
/// terms done is returned. Expanded inside each ISA module, under its `#[target_feature]`.
#[cfg(target_arch = "x86_64")]
macro_rules! lane_query_sum {
    ($features:literal) => {
        /// `kernel::fused_query_sum` `LANES` supporting states at a time.
        ///
        /// # Safety
        /// The CPU must have the features named in `target_feature`; every column, `alpha`
        /// and `q_out` must hold at least `m` values.
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        pub(crate) unsafe fn fused_query_sum<const D: usize>(
            zq: &[f64; D],
            z_cols: &[&[f64]; D],
            alpha: &[f64],
            geo: &Geometry<D>,
            r2: f64,
            q_out: &mut [f64],
            m: usize,
            acc: &mut ValueDerivatives,
        ) -> usize {
            let zero = splat(0.0);
            let zqv: [V; D] = std::array::from_fn(|k| splat(zq[k]));
            let period: [V; D] = std::array::from_fn(|k| splat(geo.period[k]));
            let inv_period: [V; D] = std::array::from_fn(|k| splat(geo.inv_period[k]));
            let inv_l: [V; D] = std::array::from_fn(|k| splat(geo.inv_l[k]));
            let r2v = splat(r2);
            let minus_half = splat(-0.5);
            let mut v = zero;
            let mut g = [zero; D];
            let mut h = [[zero; D]; D];
            let full = m - m % LANES;
            let mut t = 0;
            while t < full {
                let mut qt = zero;
                let mut ut = [zero; D];
                for dd in 0..D {
                    let mut delta = sub(zqv[dd], load(z_cols[dd].as_ptr().add(t)));
                    // The periodic image nearest 0, as `round_half_even` picks it.
                    delta = fnmadd(period[dd], round_even(mul(delta, inv_period[dd])), delta);
                    qt = fmadd(delta, delta, qt);
                    ut[dd] = mul(delta, inv_l[dd]);
                }
                store(q_out.as_mut_ptr().add(t), qt);
                let k = exp_nonpositive(mul(minus_half, qt));
                let w = keep_le(mul(load(alpha.as_ptr().add(t)), k), qt, r2v);
                v = add(v, w);
                for a in 0..D {
                    g[a] = fnmadd(w, ut[a], g[a]);
                    let wa = mul(w, ut[a]);
                    for b in a..D {
                        h[a][b] = fmadd(wa, ut[b], h[a][b]);
                    }
                }
                t += LANES;
            }
            acc.v += lane_sum(v);
            for a in 0..D {
                acc.grad[a] += lane_sum(g[a]);
                for b in a..D {
                    acc.hess[a * D + b] += lane_sum(h[a][b]);
                }
            }
            full
        }

        /// `exp(x)` for `x ≤ 0` per lane, the algorithm of `kernel::exp_nonpositive` with fused
        /// multiply-adds: Cody–Waite reduction by ln 2, Taylor series to r¹², 2^k from the bits;
        /// 0 below −708.
        #[inline(always)]
        unsafe fn exp_nonpositive(x: V) -> V {
            let floor = splat(-708.0);
            let xc = max(x, floor);
            let magic = splat(ROUND_MAGIC);
            let shifted = fmadd(xc, splat(std::f64::consts::LOG2_E), magic);
            let kf = sub(shifted, magic);
            let r = fnmadd(kf, splat(LN2_HI), xc);
            let r = fnmadd(kf, splat(LN2_LO), r);
            let mut p = splat(EXP_TAYLOR[0]);
            for &c in &EXP_TAYLOR[1..] {
                p = fmadd(p, r, splat(c));
            }
            keep_le(mul(p, pow2_from_shifted(shifted, magic)), floor, x)
        }
    };
}

/// AVX2 + FMA: four lanes.
#[cfg(target_arch = "x86_64")]
// Each wrapper below is one intrinsic whose only precondition is the CPU feature that the
// caller checked (`query_isa`) before entering `fused_query_sum`; a block per wrapper says nothing more.
#[allow(unsafe_op_in_unsafe_fn)]
pub(crate) mod avx2 {
    use super::{Geometry, ValueDerivatives, EXP_TAYLOR, LN2_HI, LN2_LO, ROUND_MAGIC};
    use std::arch::x86_64::*;

    type V = __m256d;
    const LANES: usize = 4;

    #[inline(always)]
    unsafe fn splat(x: f64) -> V {
        _mm256_set1_pd(x)
    }
    #[inline(always)]
    unsafe fn load(p: *const f64) -> V {
        _mm256_loadu_pd(p)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f64, x: V) {
        _mm256_storeu_pd(p, x)
    }
    #[inline(always)]
    unsafe fn add(a: V, b: V) -> V {
        _mm256_add_pd(a, b)
    }
    #[inline(always)]
    unsafe fn sub(a: V, b: V) -> V {
        _mm256_sub_pd(a, b)
    }
    #[inline(always)]
    unsafe fn mul(a: V, b: V) -> V {
        _mm256_mul_pd(a, b)
    }
    #[inline(always)]
    unsafe fn max(a: V, b: V) -> V {
        _mm256_max_pd(a, b)
    }
    /// a·b + c, one rounding.
    #[inline(always)]
    unsafe fn fmadd(a: V, b: V, c: V) -> V {
        _mm256_fmadd_pd(a, b, c)
    }
    /// c − a·b, one rounding.
    #[inline(always)]
    unsafe fn fnmadd(a: V, b: V, c: V) -> V {
        _mm256_fnmadd_pd(a, b, c)
    }
    #[inline(always)]
    unsafe fn round_even(x: V) -> V {
        _mm256_round_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(x)
    }
    /// `x` where `a ≤ b`, else 0.
    #[inline(always)]
    unsafe fn keep_le(x: V, a: V, b: V) -> V {
        _mm256_and_pd(x, _mm256_cmp_pd::<_CMP_LE_OQ>(a, b))
    }
    /// 2^k for the k held in the low mantissa bits of `shifted = x + magic`.
    #[inline(always)]
    unsafe fn pow2_from_shifted(shifted: V, magic: V) -> V {
        let k = _mm256_sub_epi64(_mm256_castpd_si256(shifted), _mm256_castpd_si256(magic));
        _mm256_castsi256_pd(_mm256_slli_epi64::<52>(_mm256_add_epi64(
            k,
            _mm256_set1_epi64x(1023),
        )))
    }
    #[inline(always)]
    unsafe fn lane_sum(x: V) -> f64 {
        let mut l = [0.0; LANES];
        _mm256_storeu_pd(l.as_mut_ptr(), x);
        l.iter().sum()
    }

    lane_query_sum!("avx2,fma");
}

/// AVX-512F: eight lanes.
#[cfg(target_arch = "x86_64")]
// Each wrapper below is one intrinsic whose only precondition is the CPU feature that the
// caller checked (`query_isa`) before entering `fused_query_sum`; a block per wrapper says nothing more.
#[allow(unsafe_op_in_unsafe_fn)]
pub(crate) mod avx512 {
    use super::{Geometry, ValueDerivatives, EXP_TAYLOR, LN2_HI, LN2_LO, ROUND_MAGIC};
    use std::arch::x86_64::*;

    type V = __m512d;
    const LANES: usize = 8;

    #[inline(always)]
    unsafe fn splat(x: f64) -> V {
        _mm512_set1_pd(x)
    }
    #[inline(always)]
    unsafe fn load(p: *const f64) -> V {
        _mm512_loadu_pd(p)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f64, x: V) {
        _mm512_storeu_pd(p, x)
    }
    #[inline(always)]
    unsafe fn add(a: V, b: V) -> V {
        _mm512_add_pd(a, b)
    }
    #[inline(always)]
    unsafe fn sub(a: V, b: V) -> V {
        _mm512_sub_pd(a, b)
    }
    #[inline(always)]
    unsafe fn mul(a: V, b: V) -> V {
        _mm512_mul_pd(a, b)
    }
    #[inline(always)]
    unsafe fn max(a: V, b: V) -> V {
        _mm512_max_pd(a, b)
    }
    /// a·b + c, one rounding.
    #[inline(always)]
    unsafe fn fmadd(a: V, b: V, c: V) -> V {
        _mm512_fmadd_pd(a, b, c)
    }
    /// c − a·b, one rounding.
    #[inline(always)]
    unsafe fn fnmadd(a: V, b: V, c: V) -> V {
        _mm512_fnmadd_pd(a, b, c)
    }
    #[inline(always)]
    unsafe fn round_even(x: V) -> V {
        _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(x)
    }
    /// `x` where `a ≤ b`, else 0.
    #[inline(always)]
    unsafe fn keep_le(x: V, a: V, b: V) -> V {
        _mm512_maskz_mov_pd(_mm512_cmp_pd_mask::<_CMP_LE_OQ>(a, b), x)
    }
    /// 2^k for the k held in the low mantissa bits of `shifted = x + magic`.
    #[inline(always)]
    unsafe fn pow2_from_shifted(shifted: V, magic: V) -> V {
        let k = _mm512_sub_epi64(_mm512_castpd_si512(shifted), _mm512_castpd_si512(magic));
        _mm512_castsi512_pd(_mm512_slli_epi64::<52>(_mm512_add_epi64(
            k,
            _mm512_set1_epi64(1023),
        )))
    }
    #[inline(always)]
    unsafe fn lane_sum(x: V) -> f64 {
        let mut l = [0.0; LANES];
        _mm512_storeu_pd(l.as_mut_ptr(), x);
        l.iter().sum()
    }

    lane_query_sum!("avx512f");
}
