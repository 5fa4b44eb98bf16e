//! Supporting states on a grid or Halton sequence (§4.1) and the default lengthscale rule.
use super::error::PlanError;
use super::settings::{SupportLayout, SupportSpec};
use std::f64::consts::PI;

/// Default lengthscale in units of the mean support spacing: the ratio of DESIGN §4.3's
/// reference 1-D setting (l = 1 at spacing 60/150 = 0.4).
pub const LENGTHSCALE_PER_SPACING: f64 = 2.5;

/// One dimension's sampling interval; `periodic` covers the whole circle.
#[derive(Debug, Clone, Copy)]
struct Interval {
    lo: f64,
    hi: f64,
    periodic: bool,
}

fn resolve_bounds(
    spec: &SupportSpec,
    data_bounds: &[[f64; 2]],
    angle: &[bool],
) -> Result<Vec<Interval>, PlanError> {
    let d = angle.len();
    let mut out = Vec::with_capacity(d);
    match &spec.bounds {
        Some(b) => {
            if b.len() != d {
                return Err(PlanError::ShapeMismatch {
                    field: "support.bounds",
                    expected: d,
                    got: b.len(),
                });
            }
            for (dim, (&[lo, hi], &is_angle)) in b.iter().zip(angle).enumerate() {
                if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                    return Err(PlanError::DegenerateBounds { dim, lo, hi });
                }
                // An explicit angle range of a full turn (or more) is the whole circle.
                let periodic = is_angle && hi - lo >= 2.0 * PI - 1e-12;
                out.push(if periodic {
                    Interval { lo: -PI, hi: PI, periodic }
                } else {
                    Interval { lo, hi, periodic }
                });
            }
        }
        None => {
            if data_bounds.len() != d {
                return Err(PlanError::ShapeMismatch {
                    field: "data_bounds",
                    expected: d,
                    got: data_bounds.len(),
                });
            }
            for (dim, (&[lo, hi], &is_angle)) in data_bounds.iter().zip(angle).enumerate() {
                if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                    return Err(PlanError::DegenerateBounds { dim, lo, hi });
                }
                let m = spec.margin * (hi - lo);
                let (wlo, whi) = (lo - m, hi + m);
                // A widened angle range that leaves (−π, π] wraps onto itself: use the circle.
                let periodic = is_angle && (wlo < -PI || whi > PI);
                out.push(if periodic {
                    Interval { lo: -PI, hi: PI, periodic }
                } else {
                    Interval { lo: wlo, hi: whi, periodic }
                });
            }
        }
    }
    Ok(out)
}

fn radical_inverse(mut i: usize, base: usize) -> f64 {
    let inv = 1.0 / base as f64;
    let (mut f, mut r) = (inv, 0.0);
    while i > 0 {
        r += f * (i % base) as f64;
        i /= base;
        f *= inv;
    }
    r
}

fn first_primes(count: usize) -> Vec<usize> {
    let mut p = Vec::with_capacity(count);
    let mut c = 2;
    while p.len() < count {
        if p.iter().all(|q| c % q != 0) {
            p.push(c);
        }
        c += 1;
    }
    p
}

/// Supporting states, row-major `n' × d` (§4.1). Bounds are `spec.bounds` if given, else
/// `data_bounds` widened by `spec.margin` of the range per side. An angle dimension whose range
/// reaches a full turn is sampled periodically over (−π, π] without a duplicated endpoint.
/// `Grid` gives ⌊n^{1/d}⌋ points per dimension; `Halton` gives exactly `n` points.
pub fn supporting_states(
    spec: &SupportSpec,
    data_bounds: &[[f64; 2]],
    angle: &[bool],
) -> Result<Vec<f64>, PlanError> {
    let d = angle.len();
    if d == 0 {
        return Err(PlanError::UnsupportedDimension { max: super::kernel::MAX_DIM, got: 0 });
    }
    if spec.n == 0 {
        return Err(PlanError::InvalidSetting {
            field: "support.n",
            reason: "must be at least 1".into(),
        });
    }
    let iv = resolve_bounds(spec, data_bounds, angle)?;
    match spec.layout {
        SupportLayout::Grid => {
            // The tiny epsilon keeps exact powers (e.g. 4096 = 16³) from rounding down.
            let m = ((spec.n as f64).powf(1.0 / d as f64) + 1e-9).floor() as usize;
            if m < 2 {
                return Err(PlanError::InvalidSetting {
                    field: "support.n",
                    reason: format!("a grid needs at least 2^{d} points in {d} dimensions"),
                });
            }
            let axes: Vec<Vec<f64>> = iv
                .iter()
                .map(|v| {
                    (0..m)
                        .map(|k| {
                            if v.periodic {
                                -PI + (k as f64 + 0.5) * 2.0 * PI / m as f64
                            } else {
                                v.lo + k as f64 * (v.hi - v.lo) / (m - 1) as f64
                            }
                        })
                        .collect()
                })
                .collect();
            let total = m.pow(d as u32);
            let mut out = Vec::with_capacity(total * d);
            let mut idx = vec![0usize; d];
            for _ in 0..total {
                for (k, &i) in idx.iter().enumerate() {
                    out.push(axes[k][i]);
                }
                // Odometer, last dimension fastest.
                for k in (0..d).rev() {
                    idx[k] += 1;
                    if idx[k] < m {
                        break;
                    }
                    idx[k] = 0;
                }
            }
            Ok(out)
        }
        SupportLayout::Halton => {
            let primes = first_primes(d);
            let mut out = Vec::with_capacity(spec.n * d);
            for i in 1..=spec.n {
                for (k, v) in iv.iter().enumerate() {
                    let h = radical_inverse(i, primes[k]);
                    out.push(if v.periodic {
                        -PI + h * 2.0 * PI
                    } else {
                        v.lo + h * (v.hi - v.lo)
                    });
                }
            }
            Ok(out)
        }
    }
}

/// The default lengthscales: `LENGTHSCALE_PER_SPACING × range_d / (n^{1/d} − 1)`, with
/// `range_d` the extent of the supporting states in dimension d (a full turn for an angle
/// dimension whose points span more than half the circle).
pub fn derive_lengthscales(support: &[f64], dim: usize, angle: &[bool]) -> Result<Vec<f64>, PlanError> {
    let n = support.len() / dim.max(1);
    let per_dim = (n as f64).powf(1.0 / dim as f64);
    let mut out = Vec::with_capacity(dim);
    for d in 0..dim {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for row in support.chunks_exact(dim) {
            lo = lo.min(row[d]);
            hi = hi.max(row[d]);
        }
        let spacing = if angle[d] && hi - lo > PI {
            2.0 * PI / per_dim
        } else {
            (hi - lo) / (per_dim - 1.0).max(1.0)
        };
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(PlanError::DegenerateBounds { dim: d, lo, hi });
        }
        out.push(LENGTHSCALE_PER_SPACING * spacing);
    }
    Ok(out)
}
