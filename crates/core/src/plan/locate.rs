//! Monotone interpolation onto the supporting states (docs/design.md §4.8): every point inside
//! the support gets weights on a few supporting states that are ≥ 0, sum to 1 and reproduce
//! affine functions, so interpolating V can never leave the range of the values it reads (the
//! chain's maximum principle rests on this). A point outside the support gets no weights; the
//! chain sends it to the absorbing "out" column.
//!
//! Two locators, chosen by the shape of the support:
//! - a **lattice** (a box grid, or a grid restricted to occupied cells): Kuhn–Freudenthal simplex
//!   interpolation, d + 1 weights found by arithmetic and one sort of the fractional parts;
//! - **scattered** states (Halton sets, track-aligned grids, subsamples): the Delaunay
//!   barycentric coordinates, found as the small linear programme
//!   `min Σ w_j ‖x_j − x‖²  s.t.  w ≥ 0, Σ w_j = 1, Σ w_j x_j = x` over the nearest states (in
//!   spacing units). Its optimum is the simplex containing x of the Delaunay triangulation of
//!   those states (Rajan 1994: the lower hull of the points lifted onto the paraboloid). It is
//!   the global Delaunay simplex unless a farther state lies in its circumsphere; either way
//!   the weights are monotone and reproduce affine functions, which is what the chain needs.
use super::kernel::{dispatch_dim, wrap_angle, MAX_DIM};
use crate::estimate::neighbours::{Neighbour, QueryScratch as IndexScratch, SpatialIndex};
use std::collections::HashMap;
use std::f64::consts::PI;

/// At most d + 1 supporting states and their weights (≥ 0, summing to 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Foot {
    len: usize,
    node: [u32; MAX_DIM + 1],
    weight: [f64; MAX_DIM + 1],
}

impl Foot {
    /// No weights yet.
    pub fn empty() -> Self {
        Self {
            len: 0,
            node: [0; MAX_DIM + 1],
            weight: [0.0; MAX_DIM + 1],
        }
    }

    /// All weight on one supporting state.
    pub fn single(node: u32) -> Self {
        let mut f = Self::empty();
        f.push(node, 1.0);
        f
    }

    fn push(&mut self, node: u32, w: f64) {
        self.node[self.len] = node;
        self.weight[self.len] = w;
        self.len += 1;
    }

    /// `(supporting state, weight)` pairs.
    pub fn iter(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        (0..self.len).map(|t| (self.node[t] as usize, self.weight[t]))
    }

    /// The supporting state with the largest weight.
    pub fn dominant(&self) -> usize {
        let mut best = 0;
        for t in 1..self.len {
            if self.weight[t] > self.weight[best] {
                best = t;
            }
        }
        self.node[best] as usize
    }

    /// Σ w_j v_j.
    pub fn apply(&self, v: &[f64]) -> f64 {
        self.iter().map(|(j, w)| w * v[j]).sum()
    }
}

/// One axis of a lattice: nodes at `origin + k·spacing`, k < count (periodic: mod count).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    origin: f64,
    spacing: f64,
    inv_spacing: f64,
    count: usize,
    periodic: bool,
}

/// Lattice index → supporting state.
#[derive(Debug, Clone)]
enum NodeMap {
    Dense(Vec<u32>),
    Sparse(HashMap<u64, u32>),
}

const ABSENT: u32 = u32::MAX;

/// Largest lattice stored as a dense table (4 bytes per lattice point).
const DENSE_LATTICE: usize = 1 << 26;

/// One axis as the hot loop reads it (precomputed, in a fixed array).
#[derive(Debug, Clone, Copy, Default)]
struct FastAxis {
    origin: f64,
    inv_spacing: f64,
    count: f64,
    /// The largest base index a cell can have (count − 1 periodic, count − 2 otherwise).
    last_base: usize,
    stride: u64,
    /// Key change of a step past the last node of a periodic axis: back to node 0.
    wrap_back: u64,
    periodic: bool,
    angle: bool,
}

/// A box grid or a subset of one (§4.8): Kuhn simplex interpolation.
#[derive(Debug, Clone)]
pub struct Lattice {
    axes: Vec<Axis>,
    stride: Vec<u64>,
    fast: [FastAxis; MAX_DIM],
    nodes: NodeMap,
}

/// Sorted distinct values of a column, merging values closer than `tol`.
fn distinct(mut v: Vec<f64>, tol: f64) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    let mut out: Vec<f64> = Vec::new();
    for x in v {
        if out.last().is_none_or(|&l| x - l > tol) {
            out.push(x);
        }
    }
    out
}

impl Lattice {
    /// Recognise `support` (row-major N × d) as a subset of a regular lattice: per dimension the
    /// distinct values are evenly spaced (an angle dimension whose nodes close the circle is
    /// periodic), every state sits on a lattice point and no point is taken twice.
    pub fn detect(support: &[f64], d: usize, angle: &[bool]) -> Option<Self> {
        let n = support.len() / d;
        if n < 2 {
            return None;
        }
        let mut axes = Vec::with_capacity(d);
        for k in 0..d {
            let col: Vec<f64> = support
                .chunks_exact(d)
                .map(|r| if angle[k] { wrap_angle(r[k]) } else { r[k] })
                .collect();
            let (lo, hi) = col
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                });
            let tol = 1e-9 * (hi - lo).abs().max(1.0);
            let vals = distinct(col, tol);
            if vals.len() < 2 {
                return None;
            }
            // The smallest gap is the spacing; a subset of a lattice may miss whole layers.
            let spacing = vals
                .windows(2)
                .map(|w| w[1] - w[0])
                .fold(f64::INFINITY, f64::min);
            let steps = ((hi - lo) / spacing).round();
            if !(spacing > 0.0) || steps > 1e7 {
                return None;
            }
            let count = steps as usize + 1;
            for &x in &vals {
                let t = (x - lo) / spacing;
                if (t - t.round()).abs() > 1e-6 {
                    return None;
                }
            }
            let periodic =
                angle[k] && ((count as f64) * spacing - 2.0 * PI).abs() <= 1e-6 * 2.0 * PI;
            axes.push(Axis {
                origin: lo,
                spacing,
                inv_spacing: 1.0 / spacing,
                count,
                periodic,
            });
        }
        let mut stride = vec![1u64; d];
        for k in (0..d.saturating_sub(1)).rev() {
            stride[k] = stride[k + 1].checked_mul(axes[k + 1].count as u64)?;
        }
        let total = stride[0].checked_mul(axes[0].count as u64)?;
        let mut nodes = if (total as usize) <= DENSE_LATTICE.max(4 * n) && total < u64::MAX / 2 {
            NodeMap::Dense(vec![ABSENT; total as usize])
        } else {
            NodeMap::Sparse(HashMap::with_capacity(n))
        };
        for (j, row) in support.chunks_exact(d).enumerate() {
            let mut key = 0u64;
            for k in 0..d {
                let x = if angle[k] { wrap_angle(row[k]) } else { row[k] };
                let t = ((x - axes[k].origin) / axes[k].spacing).round() as u64;
                key += t * stride[k];
            }
            let slot = match &mut nodes {
                NodeMap::Dense(v) => &mut v[key as usize],
                NodeMap::Sparse(h) => h.entry(key).or_insert(ABSENT),
            };
            if *slot != ABSENT {
                return None;
            }
            *slot = j as u32;
        }
        let mut fast = [FastAxis::default(); MAX_DIM];
        for k in 0..d {
            let ax = &axes[k];
            fast[k] = FastAxis {
                origin: ax.origin,
                inv_spacing: ax.inv_spacing,
                count: ax.count as f64,
                last_base: if ax.periodic {
                    ax.count - 1
                } else {
                    ax.count - 2
                },
                stride: stride[k],
                wrap_back: (ax.count as u64 - 1) * stride[k],
                periodic: ax.periodic,
                angle: angle[k],
            };
        }
        let lattice = Self {
            axes,
            stride,
            fast,
            nodes,
        };
        // Points that merely share a fine rational lattice (a Halton set's coordinates are
        // multiples of 1/b^m) are not a grid: require that in every dimension most states have
        // a lattice neighbour, as any grid or dilated subset of one does.
        for k in 0..d {
            let with_neighbour = support
                .chunks_exact(d)
                .filter(|row| lattice.has_neighbour(row, angle, k))
                .count();
            if 2 * with_neighbour < n {
                return None;
            }
        }
        Some(lattice)
    }

    /// Whether the lattice point next to `row` along dimension `k` (either side) is a node.
    fn has_neighbour(&self, row: &[f64], angle: &[bool], k: usize) -> bool {
        let d = self.axes.len();
        let mut key = 0u64;
        let mut idx = [0i64; MAX_DIM];
        for m in 0..d {
            let x = if angle[m] { wrap_angle(row[m]) } else { row[m] };
            idx[m] = ((x - self.axes[m].origin) / self.axes[m].spacing).round() as i64;
            key += idx[m] as u64 * self.stride[m];
        }
        let ax = &self.axes[k];
        [-1i64, 1].iter().any(|&step| {
            let mut t = idx[k] + step;
            if ax.periodic {
                t = t.rem_euclid(ax.count as i64);
            } else if t < 0 || t >= ax.count as i64 {
                return false;
            }
            let other = key - idx[k] as u64 * self.stride[k] + t as u64 * self.stride[k];
            self.node(other) != ABSENT
        })
    }

    /// Node spacing per dimension.
    pub fn spacing(&self) -> Vec<f64> {
        self.axes.iter().map(|a| a.spacing).collect()
    }

    fn node(&self, key: u64) -> u32 {
        match &self.nodes {
            NodeMap::Dense(v) => v[key as usize],
            NodeMap::Sparse(h) => h.get(&key).copied().unwrap_or(ABSENT),
        }
    }

    /// Kuhn–Freudenthal weights of `x` (angles in radians, any branch); `None` outside.
    pub fn locate(&self, x: &[f64], _angle: &[bool]) -> Option<Foot> {
        let mut foot = Foot::empty();
        dispatch_dim!(self.axes.len(), locate_lattice(self, x, &mut foot)).then_some(foot)
    }
}

/// [`Lattice::locate`] for `D` dimensions (fixed, so the small loops unroll), into `foot`;
/// false outside.
fn locate_lattice<const D: usize>(l: &Lattice, x: &[f64], foot: &mut Foot) -> bool {
    let x: [f64; D] = std::array::from_fn(|k| x[k]);
    let mut base = [0usize; D];
    let mut frac = [0.0f64; D];
    let mut key = 0u64;
    for k in 0..D {
        let ax = &l.fast[k];
        // Path and sigma points leave (−π, π] by less than a turn: one step back usually does.
        let xk = match x[k] {
            v if !ax.angle || (v > -PI && v <= PI) => v,
            v if v > PI && v <= 3.0 * PI => v - 2.0 * PI,
            v if v <= -PI && v > -3.0 * PI => v + 2.0 * PI,
            v => wrap_angle(v),
        };
        let mut t = (xk - ax.origin) * ax.inv_spacing;
        // t ≥ 0 below, so truncation is the floor (and needs no libm call).
        if ax.periodic {
            // A wrapped angle is within one period of the origin: no fmod needed.
            if t < 0.0 {
                t += ax.count;
            } else if t >= ax.count {
                t -= ax.count;
            }
            let b = (t as usize).min(ax.last_base);
            base[k] = b;
            frac[k] = (t - b as f64).clamp(0.0, 1.0);
        } else {
            const EDGE: f64 = 1e-9;
            if !(t >= -EDGE && t <= ax.count - 1.0 + EDGE) {
                return false;
            }
            let t = t.clamp(0.0, ax.count - 1.0);
            let b = (t as usize).min(ax.last_base);
            base[k] = b;
            frac[k] = t - b as f64;
        }
        key += base[k] as u64 * ax.stride;
    }
    // Dimensions by decreasing fractional part (ties by index, so the result is determined):
    // an insertion sort, for at most MAX_DIM entries.
    let mut order = [0usize; D];
    for k in 0..D {
        let mut at = k;
        while at > 0 && frac[order[at - 1]] < frac[k] {
            order[at] = order[at - 1];
            at -= 1;
        }
        order[at] = k;
    }
    foot.len = 0;
    let mut prev = 1.0;
    for r in 0..=D {
        let next = if r < D { frac[order[r]] } else { 0.0 };
        let w = prev - next;
        if w > 0.0 {
            let node = l.node(key);
            if node == ABSENT {
                return false;
            }
            foot.push(node, w);
        }
        if r < D {
            // The next vertex: one step along the dimension with the next largest fraction.
            let ax = &l.fast[order[r]];
            if ax.periodic && base[order[r]] == ax.last_base {
                key -= ax.wrap_back;
            } else {
                key += ax.stride;
            }
        }
        prev = next;
    }
    true
}

/// Scattered supporting states (§4.8): Delaunay barycentric weights by a small LP, with the
/// simplices the LP finds cached on an auxiliary grid so that most points are located by a
/// few barycentric tests instead of a neighbour search and an LP.
#[derive(Debug)]
pub struct Scattered {
    d: usize,
    inv_h: Vec<f64>,
    period: Vec<f64>,
    index: SpatialIndex,
    cache: SimplexCache,
}

/// Neighbours the LP first looks among, per state dimension plus one (Delaunay vertex degrees
/// in 2-4 dimensions are ~6-25, so the containing simplex's vertices are almost always among
/// them); a failure is retried once with twice as many.
const LP_NEIGHBOURS_PER_DIM: usize = 4;

/// Per-thread buffers of [`Scattered::locate`].
#[derive(Debug, Default)]
pub struct LocateScratch {
    index: IndexScratch,
    neighbours: Vec<Neighbour>,
    q: Vec<f64>,
    lp: Simplex,
}

/// Side of an auxiliary cell, in support spacings.
const CELL: f64 = 0.5;
/// A point farther than this many cells (per dimension) from every supporting state is
/// outside the support without an LP: 3 cells = 1.5 spacings.
const REACH: i64 = 3;

/// One cached simplex: vertices, the first vertex in scaled coordinates, and the inverse of
/// `[v_1 − v_0, …, v_d − v_0]` (row-major), so barycentric coordinates are one mat-vec.
#[derive(Debug, Clone)]
struct CachedSimplex {
    vertices: [u32; MAX_DIM + 1],
    origin: [f64; MAX_DIM],
    inverse: [f64; MAX_DIM * MAX_DIM],
}

/// The auxiliary grid: per occupied cell, the cached simplices overlapping it.
#[derive(Debug, Default)]
struct SimplexCache {
    origin: [f64; MAX_DIM],
    /// Cell side per dimension (CELL, or the period over a whole number of cells).
    size: [f64; MAX_DIM],
    count: [i64; MAX_DIM],
    periodic: [bool; MAX_DIM],
    /// Occupied cell key → range of `candidates` (`(0, 0)` for an unoccupied cell).
    cells: CellTable,
    candidates: Vec<u32>,
    simplices: Vec<CachedSimplex>,
    /// Cells some of whose samples lie outside the support: there a point no cached simplex
    /// contains is outside, without an LP.
    boundary: std::collections::HashSet<u64>,
}

/// Cell key → candidate range: a dense table for grids of up to `DENSE_CELLS` cells.
#[derive(Debug)]
enum CellTable {
    Dense(Vec<(u32, u32)>),
    Sparse(HashMap<u64, (u32, u32)>),
}

impl Default for CellTable {
    fn default() -> Self {
        CellTable::Sparse(HashMap::new())
    }
}

const DENSE_CELLS: u64 = 1 << 23;

impl CellTable {
    fn get(&self, key: u64) -> Option<(u32, u32)> {
        match self {
            CellTable::Dense(v) => v.get(key as usize).copied().filter(|r| r.1 > r.0),
            CellTable::Sparse(h) => h.get(&key).copied(),
        }
    }
}

impl SimplexCache {
    fn cell_coord(&self, k: usize, q: f64) -> i64 {
        let c = ((q - self.origin[k]) / self.size[k]).floor() as i64;
        if self.periodic[k] {
            c.rem_euclid(self.count[k])
        } else {
            c
        }
    }

    /// The key of a cell given per-dimension coordinates (wrapped or in range), if in the grid.
    fn key(&self, cell: &[i64]) -> Option<u64> {
        let mut key = 0u64;
        for (k, &c) in cell.iter().enumerate() {
            let c = if self.periodic[k] {
                c.rem_euclid(self.count[k])
            } else if c < 0 || c >= self.count[k] {
                return None;
            } else {
                c
            };
            key = key * self.count[k] as u64 + c as u64;
        }
        Some(key)
    }
}

impl Scattered {
    /// Index `support` scaled by `spacing` (angles wrapped and periodic), and cache the simplices
    /// the LP finds around the supporting states.
    pub fn new(support: &[f64], d: usize, angle: &[bool], spacing: &[f64]) -> Result<Self, String> {
        let inv_h: Vec<f64> = spacing.iter().map(|h| 1.0 / h).collect();
        let period: Vec<f64> = (0..d)
            .map(|k| {
                if angle[k] {
                    2.0 * PI * inv_h[k]
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        let mut coords = Vec::with_capacity(support.len());
        for row in support.chunks_exact(d) {
            for k in 0..d {
                coords.push(if angle[k] {
                    wrap_angle(row[k]) * inv_h[k]
                } else {
                    row[k] * inv_h[k]
                });
            }
        }
        let index = SpatialIndex::build(coords, d, period.clone()).map_err(|e| e.to_string())?;
        let mut located = Self {
            d,
            inv_h,
            period,
            index,
            cache: SimplexCache::default(),
        };
        located.cache = located.build_cache(angle);
        Ok(located)
    }

    /// Sample the LP at the centre and corners of every cell near a supporting state, keep the
    /// full simplices it returns, and list each in the cells its bounding box overlaps.
    fn build_cache(&self, angle: &[bool]) -> SimplexCache {
        use rayon::prelude::*;
        let d = self.d;
        let n = self.index.len();
        let mut cache = SimplexCache::default();
        for k in 0..d {
            if self.period[k].is_finite() {
                // Cells tile the circle exactly.
                let count = (self.period[k] / CELL).round().max(1.0) as i64;
                cache.periodic[k] = true;
                cache.count[k] = count;
                cache.origin[k] = -0.5 * self.period[k];
            } else {
                let (lo, hi) = (0..n)
                    .map(|j| self.index.point(j as u32)[k])
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                        (a.min(x), b.max(x))
                    });
                let margin = (REACH + 1) as f64 * CELL;
                cache.origin[k] = lo - margin;
                cache.count[k] =
                    (((hi - lo + 2.0 * margin) / CELL).ceil() as i64).saturating_add(1);
            }
        }
        // A spread of supporting states too wide for one u64 cell key (only a damaged stored
        // policy gets here; the fuzzer made one) leaves the cache empty: every query then takes
        // the LP path, which is exact, only slower.
        if cache.count[..d]
            .iter()
            .try_fold(1u64, |p, &c| p.checked_mul(c as u64))
            .is_none()
        {
            return SimplexCache::default();
        }
        // The same cell size in every dimension is assumed below; periodic axes round it.
        let cell_size: Vec<f64> = (0..d)
            .map(|k| {
                if cache.periodic[k] {
                    self.period[k] / cache.count[k] as f64
                } else {
                    CELL
                }
            })
            .collect();
        cache.size[..d].copy_from_slice(&cell_size);
        let cell_of = |k: usize, q: f64| cache.cell_coord(k, q);
        // Occupied cells: within REACH cells of some supporting state.
        let span = (2 * REACH + 1) as usize;
        let mut occupied = std::collections::HashSet::new();
        for j in 0..n {
            let p = self.index.point(j as u32);
            let home: Vec<i64> = (0..d).map(|k| cell_of(k, p[k])).collect();
            for o in 0..span.pow(d as u32) {
                let mut rest = o;
                let mut cell = [0i64; MAX_DIM];
                for k in 0..d {
                    cell[k] = home[k] + (rest % span) as i64 - REACH;
                    rest /= span;
                }
                if let Some(key) = cache.key(&cell[..d]) {
                    occupied.insert(key);
                }
            }
        }
        let decode = |key: u64| -> [i64; MAX_DIM] {
            let mut cell = [0i64; MAX_DIM];
            let mut rest = key;
            for k in (0..d).rev() {
                cell[k] = (rest % cache.count[k] as u64) as i64;
                rest /= cache.count[k] as u64;
            }
            cell
        };
        // Samples: each occupied cell's centre and its lowest corner (the corners of a cell are
        // its neighbours' lowest corners).
        let mut samples: Vec<[f64; MAX_DIM]> = Vec::with_capacity(2 * occupied.len());
        let mut keys: Vec<u64> = occupied.iter().copied().collect();
        keys.sort_unstable();
        for &key in &keys {
            let cell = decode(key);
            // The centre, the lowest corner, and the midpoints of the d edges from that corner.
            for which in 0..d + 2 {
                let mut q = [0.0; MAX_DIM];
                for k in 0..d {
                    let offset = match which {
                        0 => 0.5,
                        1 => 0.0,
                        e => {
                            if k == e - 2 {
                                0.5
                            } else {
                                0.0
                            }
                        }
                    };
                    q[k] = cache.origin[k] + (cell[k] as f64 + offset) * cell_size[k];
                }
                samples.push(q);
            }
        }
        let found: Vec<Option<Foot>> = samples
            .par_iter()
            .map_init(LocateScratch::default, |scratch, q| {
                let x: Vec<f64> = (0..d).map(|k| q[k] / self.inv_h[k]).collect();
                self.locate_lp(&x, angle, scratch)
            })
            .collect();
        // A cell none of whose samples lies inside the support is outside as a whole (the
        // boundary of the support is resolved to a cell there, and located without an LP).
        let per_cell = d + 2;
        let inside = |c: usize| {
            found[c * per_cell..(c + 1) * per_cell]
                .iter()
                .filter(|f| f.is_some())
                .count()
        };
        let mut boundary = std::collections::HashSet::new();
        let keys: Vec<u64> = keys
            .into_iter()
            .enumerate()
            .filter(|&(c, key)| {
                let count = inside(c);
                if count < per_cell {
                    boundary.insert(key);
                }
                count > 0
            })
            .map(|(_, key)| key)
            .collect();
        let occupied: std::collections::HashSet<u64> = keys.iter().copied().collect();
        let mut seen = HashMap::new();
        for foot in found.into_iter().flatten().filter(|f| f.len == d + 1) {
            let mut v: Vec<u32> = foot.iter().map(|(j, _)| j as u32).collect();
            v.sort_unstable();
            if seen.contains_key(&v) {
                continue;
            }
            if let Some(simplex) = self.cached_simplex(&v) {
                seen.insert(v, cache.simplices.len());
                cache.simplices.push(simplex);
            } else {
                seen.insert(v, usize::MAX);
            }
        }
        // List every simplex in the occupied cells its bounding box overlaps.
        let mut lists: HashMap<u64, Vec<u32>> = HashMap::new();
        for (sid, simplex) in cache.simplices.iter().enumerate() {
            let (mut lo, mut hi) = ([f64::INFINITY; MAX_DIM], [f64::NEG_INFINITY; MAX_DIM]);
            for &v in &simplex.vertices[..=d] {
                let p = self.index.point(v);
                for k in 0..d {
                    let mut dl = p[k] - simplex.origin[k];
                    if self.period[k].is_finite() {
                        dl -= self.period[k] * (dl / self.period[k]).round();
                    }
                    lo[k] = lo[k].min(simplex.origin[k] + dl);
                    hi[k] = hi[k].max(simplex.origin[k] + dl);
                }
            }
            let first: Vec<i64> = (0..d)
                .map(|k| ((lo[k] - cache.origin[k]) / cell_size[k]).floor() as i64)
                .collect();
            let last: Vec<i64> = (0..d)
                .map(|k| ((hi[k] - cache.origin[k]) / cell_size[k]).floor() as i64)
                .collect();
            // A box wider than the occupied cells are many is matched against those cells
            // instead of walked: the same cells either way, but a simplex spanning far-apart
            // states (a damaged policy, found by the fuzzer) no longer walks ~10¹² empty cells.
            let box_cells = (0..d).fold(0f64, |p, k| {
                p.max(1.0) * (last[k] - first[k] + 1).max(0) as f64
            });
            if box_cells > occupied.len() as f64 {
                let mut inside: Vec<u64> = occupied
                    .iter()
                    .copied()
                    .filter(|&key| {
                        let cell = decode(key);
                        (0..d).all(|k| {
                            if cache.periodic[k] {
                                last[k] - first[k] + 1 >= cache.count[k]
                                    || (cell[k] - first[k]).rem_euclid(cache.count[k])
                                        <= last[k] - first[k]
                            } else {
                                first[k] <= cell[k] && cell[k] <= last[k]
                            }
                        })
                    })
                    .collect();
                inside.sort_unstable();
                for key in inside {
                    lists.entry(key).or_default().push(sid as u32);
                }
                continue;
            }
            let mut cell = first.clone();
            'cells: loop {
                if let Some(key) = cache.key(&cell) {
                    if occupied.contains(&key) {
                        lists.entry(key).or_default().push(sid as u32);
                    }
                }
                for k in (0..d).rev() {
                    cell[k] += 1;
                    if cell[k] <= last[k] {
                        continue 'cells;
                    }
                    cell[k] = first[k];
                }
                break;
            }
        }
        let total: u64 = cache.count[..d].iter().map(|&c| c as u64).product();
        let mut table = if total <= DENSE_CELLS {
            CellTable::Dense(vec![(0, 0); total as usize])
        } else {
            CellTable::Sparse(HashMap::with_capacity(keys.len()))
        };
        for key in keys {
            let mut list = lists.remove(&key).unwrap_or_default();
            // Simplices whose centroid is nearest the cell's centre are tried first.
            let cell = decode(key);
            let distance = |sid: u32| -> f64 {
                let simplex = &cache.simplices[sid as usize];
                let mut dist = 0.0;
                for k in 0..d {
                    let centre = cache.origin[k] + (cell[k] as f64 + 0.5) * cell_size[k];
                    let mut mean = 0.0;
                    for &v in &simplex.vertices[..=d] {
                        let mut dl = self.index.point(v)[k] - centre;
                        if self.period[k].is_finite() {
                            dl -= self.period[k] * (dl / self.period[k]).round();
                        }
                        mean += dl;
                    }
                    dist += (mean / (d + 1) as f64).powi(2);
                }
                dist
            };
            list.sort_by(|&x, &y| distance(x).total_cmp(&distance(y)).then(x.cmp(&y)));
            let start = cache.candidates.len() as u32;
            cache.candidates.extend(list);
            let range = (start, cache.candidates.len() as u32);
            if boundary.contains(&key) {
                cache.boundary.insert(key);
            }
            match &mut table {
                CellTable::Dense(v) => v[key as usize] = range,
                CellTable::Sparse(h) => {
                    h.insert(key, range);
                }
            }
        }
        cache.cells = table;
        cache
    }

    /// The cached form of the simplex with these vertices; `None` when it is degenerate.
    fn cached_simplex(&self, vertices: &[u32]) -> Option<CachedSimplex> {
        let d = self.d;
        let origin_p = self.index.point(vertices[0]);
        let mut t = nalgebra::DMatrix::<f64>::zeros(d, d);
        for (c, &v) in vertices[1..].iter().enumerate() {
            let p = self.index.point(v);
            for k in 0..d {
                let mut dl = p[k] - origin_p[k];
                if self.period[k].is_finite() {
                    dl -= self.period[k] * (dl / self.period[k]).round();
                }
                t[(k, c)] = dl;
            }
        }
        if t.determinant().abs() < 1e-9 {
            return None;
        }
        let inv = t.try_inverse()?;
        let mut out = CachedSimplex {
            vertices: [0; MAX_DIM + 1],
            origin: [0.0; MAX_DIM],
            inverse: [0.0; MAX_DIM * MAX_DIM],
        };
        out.vertices[..=d].copy_from_slice(vertices);
        out.origin[..d].copy_from_slice(origin_p);
        for r in 0..d {
            for c in 0..d {
                out.inverse[r * d + c] = inv[(r, c)];
            }
        }
        Some(out)
    }

    /// Weights of the scaled, wrapped point `q` from a cached simplex containing it:
    /// `Some(None)` when the cell is outside, `None` when no cached simplex decides.
    fn locate_cached<const D: usize>(&self, q: &[f64]) -> Option<Option<Foot>> {
        let c = &self.cache;
        let q: [f64; D] = std::array::from_fn(|k| q[k]);
        let mut cell = [0i64; D];
        for k in 0..D {
            cell[k] = c.cell_coord(k, q[k]);
        }
        let Some(key) = c.key(&cell) else {
            return Some(None);
        };
        let Some((start, end)) = c.cells.get(key) else {
            return Some(None);
        };
        let half: [f64; D] = std::array::from_fn(|k| 0.5 * self.period[k]);
        for &sid in &c.candidates[start as usize..end as usize] {
            let s = &c.simplices[sid as usize];
            // Both q and the origin lie in one period: a conditional shift wraps the difference.
            let dx: [f64; D] = std::array::from_fn(|k| {
                let dl = q[k] - s.origin[k];
                if dl > half[k] {
                    dl - self.period[k]
                } else if dl < -half[k] {
                    dl + self.period[k]
                } else {
                    dl
                }
            });
            let mut lambda = [0.0; MAX_DIM + 1];
            let mut rest = 1.0;
            let mut inside = true;
            for r in 0..D {
                let mut l = 0.0;
                for k in 0..D {
                    l += s.inverse[r * D + k] * dx[k];
                }
                inside &= l >= -1e-12;
                lambda[r + 1] = l.max(0.0);
                rest -= lambda[r + 1];
            }
            if !inside || rest < -1e-12 {
                continue;
            }
            lambda[0] = rest.max(0.0);
            let total: f64 = lambda[..=D].iter().sum();
            let mut foot = Foot::empty();
            for (t, &v) in s.vertices[..=D].iter().enumerate() {
                if lambda[t] > 0.0 {
                    foot.push(v, lambda[t] / total);
                }
            }
            return Some(Some(foot));
        }
        if c.boundary.contains(&key) {
            return Some(None);
        }
        None
    }

    /// Delaunay weights of `x`; `None` when x lies outside the support: farther than
    /// `REACH · CELL` spacings (per dimension) from every supporting state, in a boundary cell
    /// (one whose samples are not all inside) but in none of its cached simplices, or outside
    /// the hull of its nearest states.
    pub fn locate(&self, x: &[f64], angle: &[bool], s: &mut LocateScratch) -> Option<Foot> {
        self.scale_into(x, angle, &mut s.q);
        if let Some(found) = dispatch_dim!(self.d, locate_cached_of(self, &s.q)) {
            return found;
        }
        self.lp_at_scaled(s)
    }

    /// `x` in spacing units, angles wrapped first, into `q`.
    fn scale_into(&self, x: &[f64], angle: &[bool], q: &mut Vec<f64>) {
        q.clear();
        q.extend((0..self.d).map(|k| {
            if angle[k] {
                wrap_angle(x[k]) * self.inv_h[k]
            } else {
                x[k] * self.inv_h[k]
            }
        }));
    }

    /// The LP path of [`Scattered::locate`] (no cache).
    fn locate_lp(&self, x: &[f64], angle: &[bool], s: &mut LocateScratch) -> Option<Foot> {
        self.scale_into(x, angle, &mut s.q);
        self.lp_at_scaled(s)
    }

    /// The LP at the scaled point already in `s.q`.
    fn lp_at_scaled(&self, s: &mut LocateScratch) -> Option<Foot> {
        let d = self.d;
        let mut k = LP_NEIGHBOURS_PER_DIM * (d + 1);
        for _ in 0..2 {
            self.index.knn(&s.q, k, &mut s.index, &mut s.neighbours);
            let first = s.neighbours.first()?;
            if first.dist2 < 1e-24 {
                return Some(Foot::single(first.item));
            }
            // Local coordinates of the neighbours around x, wrapped on periodic dimensions.
            s.lp.reset(d, s.neighbours.len());
            for (c, nb) in s.neighbours.iter().enumerate() {
                let p = self.index.point(nb.item);
                let mut cost = 0.0;
                for m in 0..d {
                    let mut dl = p[m] - s.q[m];
                    if self.period[m].is_finite() {
                        dl -= self.period[m] * (dl / self.period[m]).round();
                    }
                    s.lp.set(m + 1, c, dl);
                    cost += dl * dl;
                }
                s.lp.set(0, c, 1.0);
                s.lp.cost[c] = cost;
            }
            if let Some(()) = s.lp.solve() {
                let mut foot = Foot::empty();
                let mut total = 0.0;
                for (c, w) in s.lp.solution() {
                    total += w;
                    foot.push(s.neighbours[c].item, w);
                }
                for t in 0..foot.len {
                    foot.weight[t] /= total;
                }
                return Some(foot);
            }
            if s.neighbours.len() < k || k >= self.index.len() {
                return None;
            }
            k *= 2;
        }
        None
    }
}

fn locate_cached_of<const D: usize>(s: &Scattered, q: &[f64]) -> Option<Option<Foot>> {
    s.locate_cached::<D>(q)
}

/// A dense two-phase simplex for `min cᵀw, A w = b, w ≥ 0` with b = e₀ and at most
/// `MAX_DIM + 1` rows, Bland's rule against cycling (the problem is degenerate by design: all
/// but one right-hand side are 0).
#[derive(Debug, Default)]
struct Simplex {
    rows: usize,
    cols: usize,
    /// Row-major `rows × (cols + rows)` tableau (structural columns, then artificials).
    t: Vec<f64>,
    rhs: Vec<f64>,
    basis: Vec<usize>,
    cost: Vec<f64>,
}

const LP_EPS: f64 = 1e-11;

impl Simplex {
    fn width(&self) -> usize {
        self.cols + self.rows
    }

    fn reset(&mut self, d: usize, cols: usize) {
        self.rows = d + 1;
        self.cols = cols;
        let w = self.width();
        self.t.clear();
        self.t.resize(self.rows * w, 0.0);
        self.rhs.clear();
        self.rhs.resize(self.rows, 0.0);
        self.rhs[0] = 1.0;
        self.basis.clear();
        self.basis.extend(cols..cols + self.rows);
        for r in 0..self.rows {
            self.t[r * w + cols + r] = 1.0;
        }
        self.cost.clear();
        self.cost.resize(cols, 0.0);
    }

    fn set(&mut self, r: usize, c: usize, v: f64) {
        let w = self.width();
        self.t[r * w + c] = v;
    }

    fn pivot(&mut self, pr: usize, pc: usize) {
        let w = self.width();
        let p = self.t[pr * w + pc];
        for c in 0..w {
            self.t[pr * w + c] /= p;
        }
        self.rhs[pr] /= p;
        for r in 0..self.rows {
            if r == pr {
                continue;
            }
            let f = self.t[r * w + pc];
            if f == 0.0 {
                continue;
            }
            for c in 0..w {
                self.t[r * w + c] -= f * self.t[pr * w + c];
            }
            self.rhs[r] -= f * self.rhs[pr];
        }
        self.basis[pr] = pc;
    }

    /// Iterate with the objective `obj` (per column; artificial columns may enter only when
    /// `allow_artificial`) until optimal. Returns false if unbounded (cannot happen here: the
    /// feasible set is inside the simplex Σw = 1, w ≥ 0).
    fn optimise(&mut self, obj: &dyn Fn(usize) -> f64, allow_artificial: bool) -> bool {
        let w = self.width();
        let limit = if allow_artificial { w } else { self.cols };
        for _ in 0..64 * w {
            // Reduced costs r_c = c_c − Σ_r c_{B(r)} T[r][c].
            let mut enter = None;
            for c in 0..limit {
                if self.basis.contains(&c) {
                    continue;
                }
                let mut rc = obj(c);
                for r in 0..self.rows {
                    rc -= obj(self.basis[r]) * self.t[r * w + c];
                }
                if rc < -LP_EPS {
                    enter = Some(c);
                    break;
                }
            }
            let Some(pc) = enter else {
                return true;
            };
            let mut leave: Option<(usize, f64)> = None;
            for r in 0..self.rows {
                let a = self.t[r * w + pc];
                if a > LP_EPS {
                    let ratio = self.rhs[r] / a;
                    let better = match leave {
                        None => true,
                        Some((lr, lv)) => {
                            ratio < lv - LP_EPS
                                || (ratio <= lv + LP_EPS && self.basis[r] < self.basis[lr])
                        }
                    };
                    if better {
                        leave = Some((r, ratio));
                    }
                }
            }
            let Some((pr, _)) = leave else {
                return false;
            };
            self.pivot(pr, pc);
        }
        false
    }

    /// Solve; `None` when infeasible (x outside the neighbours' hull).
    fn solve(&mut self) -> Option<()> {
        let cols = self.cols;
        // Phase 1: minimise the sum of the artificials.
        if !self.optimise(&|c| if c >= cols { 1.0 } else { 0.0 }, true) {
            return None;
        }
        let infeasibility: f64 = (0..self.rows)
            .filter(|&r| self.basis[r] >= cols)
            .map(|r| self.rhs[r])
            .sum();
        if infeasibility > 1e-9 {
            return None;
        }
        // Drive artificials left at zero out of the basis where a structural column can take
        // their place; a row where none can is redundant and keeps its artificial at 0.
        let w = self.width();
        for r in 0..self.rows {
            if self.basis[r] >= cols {
                if let Some(c) =
                    (0..cols).find(|&c| !self.basis.contains(&c) && self.t[r * w + c].abs() > 1e-9)
                {
                    self.pivot(r, c);
                }
            }
        }
        // Phase 2: the lifted cost; artificials stay out.
        let cost = std::mem::take(&mut self.cost);
        let big = |c: usize| if c < cols { cost[c] } else { 0.0 };
        let ok = self.optimise(&big, false);
        self.cost = cost;
        ok.then_some(())
    }

    /// `(column, weight)` of the basic structural columns with positive weight.
    fn solution(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        (0..self.rows)
            .filter(move |&r| self.basis[r] < self.cols && self.rhs[r] > 0.0)
            .map(move |r| (self.basis[r], self.rhs[r]))
    }
}

/// The supporting states' interpolation rule (§4.8).
#[derive(Debug)]
pub enum SupportLocator {
    /// A lattice (or a subset of one).
    Lattice(Lattice),
    /// Anything else.
    Scattered(Scattered),
}

impl SupportLocator {
    /// A lattice locator when the support is one, else a scattered one scaled by `spacing`
    /// (`None` = the lattice's own spacing, or the box rule for scattered states).
    pub fn new(
        support: &[f64],
        d: usize,
        angle: &[bool],
        spacing: Option<&[f64]>,
    ) -> Result<(Self, Vec<f64>), String> {
        if let Some(l) = Lattice::detect(support, d, angle) {
            let h = spacing.map_or_else(|| l.spacing(), <[f64]>::to_vec);
            return Ok((SupportLocator::Lattice(l), h));
        }
        let h = match spacing {
            Some(h) => h.to_vec(),
            None => box_spacing(support, d, angle),
        };
        if h.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("support spacing {h:?} is degenerate"));
        }
        Ok((
            SupportLocator::Scattered(Scattered::new(support, d, angle, &h)?),
            h,
        ))
    }

    /// Weights of `x`, `None` outside the support.
    pub fn locate(&self, x: &[f64], angle: &[bool], scratch: &mut LocateScratch) -> Option<Foot> {
        match self {
            SupportLocator::Lattice(l) => l.locate(x, angle),
            SupportLocator::Scattered(s) => s.locate(x, angle, scratch),
        }
    }

    /// [`SupportLocator::locate`] with the dimension known at compile time, into `foot`;
    /// false outside.
    pub(crate) fn locate_d<const D: usize>(
        &self,
        x: &[f64],
        angle: &[bool],
        scratch: &mut LocateScratch,
        foot: &mut Foot,
    ) -> bool {
        match self {
            SupportLocator::Lattice(l) => locate_lattice::<D>(l, x, foot),
            SupportLocator::Scattered(s) => match s.locate(x, angle, scratch) {
                Some(f) => {
                    *foot = f;
                    true
                }
                None => false,
            },
        }
    }
}

/// The support spacing per dimension the chain works with (§4.8): `given`, else the lattice's
/// own spacing when the states are (a subset of) a lattice, else [`box_spacing`].
pub fn support_spacing(
    support: &[f64],
    d: usize,
    angle: &[bool],
    given: Option<&[f64]>,
) -> Vec<f64> {
    match given {
        Some(h) => h.to_vec(),
        None => Lattice::detect(support, d, angle)
            .map_or_else(|| box_spacing(support, d, angle), |l| l.spacing()),
    }
}

/// The mean spacing of N states spread over their bounding box: `range_d / (N^{1/d} − 1)` (a full
/// turn over `N^{1/d}` on an angle dimension spanning more than half the circle).
pub fn box_spacing(support: &[f64], d: usize, angle: &[bool]) -> Vec<f64> {
    let n = support.len() / d.max(1);
    let per_dim = (n as f64).powf(1.0 / d as f64);
    (0..d)
        .map(|k| {
            let (lo, hi) = support
                .chunks_exact(d)
                .map(|r| r[k])
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                    (a.min(x), b.max(x))
                });
            if angle[k] && hi - lo > PI {
                2.0 * PI / per_dim
            } else {
                (hi - lo) / (per_dim - 1.0).max(1.0)
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn check_affine(foot: &Foot, support: &[f64], d: usize, x: &[f64], angle: &[bool]) {
        let total: f64 = foot.iter().map(|(_, w)| w).sum();
        assert!((total - 1.0).abs() < 1e-12, "weights sum to {total}");
        for k in 0..d {
            let mut m = 0.0;
            for (j, w) in foot.iter() {
                assert!(w >= 0.0);
                let mut dl = support[j * d + k] - x[k];
                if angle[k] {
                    dl = wrap_angle(dl);
                }
                m += w * dl;
            }
            assert!(m.abs() < 1e-9, "dimension {k}: Σ w (x_j − x) = {m}");
        }
    }

    fn grid(m: &[usize], lo: &[f64], hi: &[f64]) -> Vec<f64> {
        let d = m.len();
        let total: usize = m.iter().product();
        let mut out = Vec::new();
        for t in 0..total {
            let mut r = t;
            let mut row = vec![0.0; d];
            for k in (0..d).rev() {
                let i = r % m[k];
                r /= m[k];
                row[k] = lo[k] + (hi[k] - lo[k]) * i as f64 / (m[k] - 1) as f64;
            }
            out.extend(row);
        }
        out
    }

    #[test]
    fn lattice_weights_are_monotone_and_reproduce_affine_functions() {
        let support = grid(&[5, 4, 3], &[0.0, -1.0, 2.0], &[4.0, 2.0, 3.0]);
        let angle = [false; 3];
        let lat = Lattice::detect(&support, 3, &angle).expect("a grid is a lattice");
        assert_eq!(lat.spacing(), vec![1.0, 1.0, 0.5]);
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        for _ in 0..500 {
            let x = [
                rng.random_range(0.0..4.0),
                rng.random_range(-1.0..2.0),
                rng.random_range(2.0..3.0),
            ];
            let foot = lat.locate(&x, &angle).expect("inside");
            assert!(foot.len <= 4);
            check_affine(&foot, &support, 3, &x, &angle);
        }
        assert!(lat.locate(&[4.1, 0.0, 2.5], &angle).is_none());
        assert!(lat.locate(&[1.0, -1.01, 2.5], &angle).is_none());
        // A node is its own interpolant.
        let f = lat.locate(&support[9..12], &angle).unwrap();
        assert_eq!(f.iter().collect::<Vec<_>>(), vec![(3, 1.0)]);
    }

    #[test]
    fn periodic_lattice_axis_wraps_and_missing_nodes_are_outside() {
        let m = 8;
        let mut support = Vec::new();
        for i in 0..4 {
            for k in 0..m {
                support.extend([i as f64, -PI + (k as f64 + 0.5) * 2.0 * PI / m as f64]);
            }
        }
        let angle = [false, true];
        let lat = Lattice::detect(&support, 2, &angle).unwrap();
        // Between the last and the first heading node, across ±π.
        let x = [1.5, PI - 0.01];
        let foot = lat.locate(&x, &angle).unwrap();
        check_affine(&foot, &support, 2, &x, &angle);
        let x = [1.5, -PI + 0.05 + 4.0 * PI];
        check_affine(&lat.locate(&x, &angle).unwrap(), &support, 2, &x, &angle);
        // Remove one node: points whose simplex uses it are outside.
        let gone = 2 * m + 3;
        let mut sub = support.clone();
        sub.drain(gone * 2..gone * 2 + 2);
        let lat = Lattice::detect(&sub, 2, &angle).unwrap();
        let node = [support[gone * 2], support[gone * 2 + 1]];
        assert!(lat.locate(&node, &angle).is_none());
        assert!(lat.locate(&[0.5, support[1]], &angle).is_some());
    }

    #[test]
    fn a_halton_set_is_not_a_lattice() {
        // Its coordinates are multiples of 1/2^m and 1/3^m: a fine rational lattice, sparsely
        // occupied, which must not be mistaken for a grid.
        let spec = crate::plan::SupportSpec {
            layout: crate::plan::SupportLayout::Halton,
            n: 300,
            bounds: Some(vec![[-3.0, 3.0], [-3.0, 3.0]]),
            ..Default::default()
        };
        let support = crate::plan::supporting_states(&spec, &[], &[false, false]).unwrap();
        assert!(Lattice::detect(&support, 2, &[false, false]).is_none());
        let (loc, _) = SupportLocator::new(&support, 2, &[false, false], None).unwrap();
        assert!(!matches!(loc, SupportLocator::Lattice(_)));
        let mut s = LocateScratch::default();
        assert!(loc.locate(&[0.3, -0.2], &[false, false], &mut s).is_some());
    }

    #[test]
    fn scattered_weights_are_delaunay_barycentric() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let d = 3;
        let n = 3000;
        let angle = [false, false, true];
        let support: Vec<f64> = (0..n)
            .flat_map(|_| {
                [
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-PI..PI),
                ]
            })
            .collect();
        let spacing = [0.7, 0.7, 0.45];
        let loc = Scattered::new(&support, d, &angle, &spacing).unwrap();
        let mut s = LocateScratch::default();
        for _ in 0..300 {
            let x = [
                rng.random_range(-4.0..4.0),
                rng.random_range(-4.0..4.0),
                rng.random_range(-4.0..4.0),
            ];
            // The cached path and the LP path: both monotone and affine.
            let cached = loc.locate(&x, &angle, &mut s).expect("interior point");
            check_affine(&cached, &support, d, &x, &angle);
            let foot = loc.locate_lp(&x, &angle, &mut s).expect("interior point");
            assert!(foot.len <= d + 1);
            check_affine(&foot, &support, d, &x, &angle);
            // Delaunay among the neighbours the LP saw: none of them lies strictly inside the
            // circumsphere (in spacing units) of the simplex the weights sit on. (A state
            // farther out may: the triangulation is local, which keeps the weights monotone
            // and affine but not globally Delaunay.)
            if foot.len == d + 1 {
                let local = |j: usize| -> [f64; 3] {
                    std::array::from_fn(|k| {
                        let mut dl = support[j * d + k] - x[k];
                        if angle[k] {
                            dl = wrap_angle(dl);
                        }
                        dl / spacing[k]
                    })
                };
                let v: Vec<[f64; 3]> = foot.iter().map(|(j, _)| local(j)).collect();
                let a = nalgebra::Matrix3::from_fn(|r, c| 2.0 * (v[r + 1][c] - v[0][c]));
                let norm2 = |p: &[f64; 3]| p.iter().map(|c| c * c).sum::<f64>();
                let b = nalgebra::Vector3::from_fn(|r, _| norm2(&v[r + 1]) - norm2(&v[0]));
                let centre = a.lu().solve(&b).expect("a full simplex");
                let r2: f64 = (0..3).map(|k| (v[0][k] - centre[k]).powi(2)).sum();
                let q: Vec<f64> = (0..d)
                    .map(|k| {
                        let xk = if angle[k] { wrap_angle(x[k]) } else { x[k] };
                        xk / spacing[k]
                    })
                    .collect();
                let mut neighbours = Vec::new();
                loc.index.knn(
                    &q,
                    LP_NEIGHBOURS_PER_DIM * (d + 1),
                    &mut IndexScratch::default(),
                    &mut neighbours,
                );
                for nb in neighbours {
                    let p = local(nb.item as usize);
                    let q2: f64 = (0..3).map(|k| (p[k] - centre[k]).powi(2)).sum();
                    assert!(
                        q2 >= r2 * (1.0 - 1e-9),
                        "state {} inside the circumsphere",
                        nb.item
                    );
                }
            }
        }
        assert!(loc.locate(&[9.0, 0.0, 0.0], &angle, &mut s).is_none());
    }
}
