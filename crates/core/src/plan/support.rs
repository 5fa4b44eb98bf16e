//! Supporting states on a grid or Halton sequence (§4.1) and the default lengthscale rule.
use super::error::PlanError;
use super::settings::{PlannerSettingsError, SupportLayout, SupportSpec, MAX_SUPPORT};
use std::f64::consts::PI;

/// Default lengthscale in units of the mean support spacing: the ratio of docs/design.md §4.3's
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
                    Interval {
                        lo: -PI,
                        hi: PI,
                        periodic,
                    }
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
                    Interval {
                        lo: -PI,
                        hi: PI,
                        periodic,
                    }
                } else {
                    Interval {
                        lo: wlo,
                        hi: whi,
                        periodic,
                    }
                });
            }
        }
    }
    Ok(out)
}

/// The `[lo, hi]` per dimension that the supporting states of `spec` span (§4.1): the explicit
/// bounds, or the data's widened by the margin; a periodic angle is `[−π, π]`. Given back as
/// explicit `support.bounds`, they lay out the same states.
pub fn support_bounds(
    spec: &SupportSpec,
    data_bounds: &[[f64; 2]],
    angle: &[bool],
) -> Result<Vec<[f64; 2]>, PlanError> {
    Ok(resolve_bounds(spec, data_bounds, angle)?
        .iter()
        .map(|iv| [iv.lo, iv.hi])
        .collect())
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

/// The node coordinate `k` of an axis with `m` nodes on the interval (periodic: cell centres of
/// an even split of the circle, so no endpoint is duplicated).
fn axis_node(v: &Interval, k: usize, m: usize) -> f64 {
    if v.periodic {
        -PI + (k as f64 + 0.5) * 2.0 * PI / m as f64
    } else {
        v.lo + k as f64 * (v.hi - v.lo) / (m - 1) as f64
    }
}

/// Points per dimension of a grid: `spec.shape`, or ⌊n^{1/d}⌋ in every dimension.
fn grid_shape(spec: &SupportSpec, d: usize) -> Result<Vec<usize>, PlanError> {
    if let Some(shape) = &spec.shape {
        if shape.len() != d {
            return Err(PlanError::ShapeMismatch {
                field: "support.shape",
                expected: d,
                got: shape.len(),
            });
        }
        return Ok(shape.clone());
    }
    // The tiny epsilon keeps exact powers (e.g. 4096 = 16³) from rounding down.
    let m = ((spec.n as f64).powf(1.0 / d as f64) + 1e-9).floor() as usize;
    if m < 2 {
        return Err(PlannerSettingsError::GridTooSparse {
            n: spec.n,
            dims: d,
            min: 1usize << d.min(63),
        }
        .into());
    }
    Ok(vec![m; d])
}

/// Supporting states, row-major `n' × d` (§4.1). Bounds are `spec.bounds` if given, else
/// `data_bounds` widened by `spec.margin` of the range per side. An angle dimension whose range
/// reaches a full turn is sampled periodically over (−π, π] without a duplicated endpoint.
/// `Grid` gives `shape` (or ⌊n^{1/d}⌋ per dimension) points; `Halton` gives exactly `n` points.
/// `Data` needs the logged states: see [`data_supporting_states`].
pub fn supporting_states(
    spec: &SupportSpec,
    data_bounds: &[[f64; 2]],
    angle: &[bool],
) -> Result<Vec<f64>, PlanError> {
    let d = angle.len();
    if d == 0 {
        return Err(PlanError::UnsupportedDimension {
            max: super::kernel::MAX_DIM,
            got: 0,
        });
    }
    if spec.n == 0 {
        return Err(PlannerSettingsError::SupportCount {
            got: 0,
            max: MAX_SUPPORT,
        }
        .into());
    }
    let iv = resolve_bounds(spec, data_bounds, angle)?;
    match spec.layout {
        SupportLayout::Grid => {
            let shape = grid_shape(spec, d)?;
            let total: usize = shape.iter().product();
            let mut out = Vec::with_capacity(total * d);
            let mut idx = vec![0usize; d];
            for _ in 0..total {
                for (k, &i) in idx.iter().enumerate() {
                    out.push(axis_node(&iv[k], i, shape[k]));
                }
                // Odometer, last dimension fastest.
                for k in (0..d).rev() {
                    idx[k] += 1;
                    if idx[k] < shape[k] {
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
        SupportLayout::Data => Err(PlanError::NoDataForSupport),
    }
}

/// The lattice keys (last dimension fastest) of the nodes of a `shape` grid over `iv` nearest
/// to some row of `states`, dilated by `margin` nodes per side (wrapping on periodic axes).
fn occupied_nodes(states: &[f64], iv: &[Interval], shape: &[usize], margin: usize) -> Vec<u64> {
    let d = iv.len();
    let mut seen = std::collections::HashSet::new();
    for row in states.chunks_exact(d) {
        let mut cell = [0i64; super::kernel::MAX_DIM];
        for k in 0..d {
            let m = shape[k] as i64;
            let v = &iv[k];
            cell[k] = if v.periodic {
                let t = (super::kernel::wrap_angle(row[k]) + PI) / (2.0 * PI) * m as f64 - 0.5;
                (t.round() as i64).rem_euclid(m)
            } else {
                let t = (row[k] - v.lo) / (v.hi - v.lo) * (m - 1) as f64;
                (t.round() as i64).clamp(0, m - 1)
            };
        }
        seen.insert(cell);
    }
    let r = margin as i64;
    let span = (2 * r + 1) as usize;
    let offsets = span.pow(d as u32);
    let mut out = std::collections::HashSet::new();
    for cell in &seen {
        'offset: for o in 0..offsets {
            let mut rest = o;
            let mut key = 0u64;
            for k in 0..d {
                let m = shape[k] as i64;
                let step = (rest % span) as i64 - r;
                rest /= span;
                let mut c = cell[k] + step;
                if iv[k].periodic {
                    c = c.rem_euclid(m);
                } else if c < 0 || c >= m {
                    continue 'offset;
                }
                key = key * shape[k] as u64 + c as u64;
            }
            out.insert(key);
        }
    }
    let mut keys: Vec<u64> = out.into_iter().collect();
    keys.sort_unstable();
    keys
}

/// The `data` layout (§4.1): the nodes of a grid over the (widened) bounds that lie nearest to a
/// logged state, plus `data_margin` nodes around each, so that supporting states sit where the
/// robot drives. With `shape` the grid is fixed; otherwise the finest grid with the same number
/// of points per dimension whose occupied set holds at most `n` states is used.
pub fn data_supporting_states(
    spec: &SupportSpec,
    data_bounds: &[[f64; 2]],
    angle: &[bool],
    states: &[f64],
) -> Result<Vec<f64>, PlanError> {
    let d = angle.len();
    if d == 0 || d > super::kernel::MAX_DIM {
        return Err(PlanError::UnsupportedDimension {
            max: super::kernel::MAX_DIM,
            got: d,
        });
    }
    if states.len() < d {
        return Err(PlanError::NoDataForSupport);
    }
    let iv = resolve_bounds(spec, data_bounds, angle)?;
    let (shape, keys) = match &spec.shape {
        Some(_) => {
            let shape = grid_shape(spec, d)?;
            let keys = occupied_nodes(states, &iv, &shape, spec.data_margin);
            (shape, keys)
        }
        None => {
            // Occupied counts grow with the resolution; bisect for the finest that fits.
            let count = |m: usize| occupied_nodes(states, &iv, &vec![m; d], spec.data_margin);
            let (mut lo, mut hi) = (2usize, 2usize);
            let mut best = count(2);
            if best.len() > spec.n {
                return Err(PlannerSettingsError::SupportCount {
                    got: spec.n,
                    max: MAX_SUPPORT,
                }
                .into());
            }
            loop {
                let next = hi * 2;
                let keys = count(next);
                if keys.len() > spec.n || next > MAX_SUPPORT {
                    hi = next;
                    break;
                }
                lo = next;
                hi = next;
                best = keys;
            }
            while hi - lo > 1 {
                let mid = (lo + hi) / 2;
                let keys = count(mid);
                if keys.len() <= spec.n {
                    lo = mid;
                    best = keys;
                } else {
                    hi = mid;
                }
            }
            (vec![lo; d], best)
        }
    };
    let mut out = Vec::with_capacity(keys.len() * d);
    let mut coord = vec![0.0; d];
    for key in keys {
        let mut rest = key;
        for k in (0..d).rev() {
            let i = (rest % shape[k] as u64) as usize;
            rest /= shape[k] as u64;
            coord[k] = axis_node(&iv[k], i, shape[k]);
        }
        out.extend_from_slice(&coord);
    }
    Ok(out)
}

/// The default lengthscales: `LENGTHSCALE_PER_SPACING × range_d / (n^{1/d} − 1)`, with
/// `range_d` the extent of the supporting states in dimension d (a full turn for an angle
/// dimension whose points span more than half the circle).
pub fn derive_lengthscales(
    support: &[f64],
    dim: usize,
    angle: &[bool],
) -> Result<Vec<f64>, PlanError> {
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
