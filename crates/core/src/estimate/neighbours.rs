//! The spatial index for neighbourhoods in scaled u-space (docs/design.md §3.2).
//!
//! A kiddo k-d tree per dimension count (1..=8, dispatched by an enum). Angle coordinates are
//! periodic: a query whose k-th distance reaches past a wrap boundary is repeated at the shifted
//! images across that boundary and the results merged by true wrapped distance, which is exact
//! (see `knn`). A query never scans the points linearly.
use super::metric::wrapped_dist2;
use super::settings::MAX_METRIC_DIMS;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZeroUsize;
use thiserror::Error;

/// One neighbour: the item (index into the points the index was built from) and its squared
/// wrapped distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    /// Index of the point in the build order.
    pub item: u32,
    /// Squared wrapped distance in scaled units.
    pub dist2: f64,
}

/// Building an index failed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum IndexError {
    /// The dimension count is outside 1..=MAX_METRIC_DIMS.
    #[error("spatial index: {0} dimensions, supported are 1..={MAX_METRIC_DIMS}")]
    Dimensions(usize),
    /// No points were given.
    #[error("spatial index: no points")]
    Empty,
    /// More points than the u32 item type holds.
    #[error("spatial index: {0} points exceed the u32 item range")]
    TooManyPoints(usize),
    /// kiddo refused the points.
    #[error("spatial index: construction failed: {0}")]
    Construction(String),
}

enum Tree {
    D1(ImmutableKdTree<f64, 1>),
    D2(ImmutableKdTree<f64, 2>),
    D3(ImmutableKdTree<f64, 3>),
    D4(ImmutableKdTree<f64, 4>),
    D5(ImmutableKdTree<f64, 5>),
    D6(ImmutableKdTree<f64, 6>),
    D7(ImmutableKdTree<f64, 7>),
    D8(ImmutableKdTree<f64, 8>),
}

/// Run `$body` with `$t` bound to the tree and `$k` to its const dimension count.
macro_rules! dispatch {
    ($tree:expr, $t:ident, $k:ident, $body:block) => {
        match $tree {
            Tree::D1($t) => {
                const $k: usize = 1;
                $body
            }
            Tree::D2($t) => {
                const $k: usize = 2;
                $body
            }
            Tree::D3($t) => {
                const $k: usize = 3;
                $body
            }
            Tree::D4($t) => {
                const $k: usize = 4;
                $body
            }
            Tree::D5($t) => {
                const $k: usize = 5;
                $body
            }
            Tree::D6($t) => {
                const $k: usize = 6;
                $body
            }
            Tree::D7($t) => {
                const $k: usize = 7;
                $body
            }
            Tree::D8($t) => {
                const $k: usize = 8;
                $body
            }
        }
    };
}

fn build_tree<const K: usize>(coords: &[f64]) -> Result<ImmutableKdTree<f64, K>, IndexError> {
    let pts: Vec<[f64; K]> = coords
        .chunks_exact(K)
        .map(|c| std::array::from_fn(|j| c[j]))
        .collect();
    ImmutableKdTree::new_from_slice(&pts).map_err(|e| IndexError::Construction(format!("{e:?}")))
}

/// An immutable k-d tree over projected points with periodic (angle) coordinates.
pub struct SpatialIndex {
    tree: Tree,
    coords: Vec<f64>,
    dims: usize,
    period: Vec<f64>,
    periodic: Vec<usize>,
}

impl std::fmt::Debug for SpatialIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SpatialIndex")
            .field("len", &self.len())
            .field("dims", &self.dims)
            .field("period", &self.period)
            .finish()
    }
}

/// Per-thread buffers of the index's queries, reused across calls.
#[derive(Debug, Default)]
pub struct QueryScratch {
    candidates: Vec<Neighbour>,
    image: Vec<f64>,
    items: Vec<u32>,
}

impl SpatialIndex {
    /// Build over `coords` (row-major, `dims` per point, each already projected so that a
    /// periodic coordinate lies in (−P/2, P/2]); `period[m]` is `∞` for linear coordinates.
    pub fn build(coords: Vec<f64>, dims: usize, period: Vec<f64>) -> Result<Self, IndexError> {
        if dims == 0 || dims > MAX_METRIC_DIMS {
            return Err(IndexError::Dimensions(dims));
        }
        let n = coords.len() / dims;
        if n == 0 {
            return Err(IndexError::Empty);
        }
        if n > u32::MAX as usize {
            return Err(IndexError::TooManyPoints(n));
        }
        let tree = match dims {
            1 => Tree::D1(build_tree::<1>(&coords)?),
            2 => Tree::D2(build_tree::<2>(&coords)?),
            3 => Tree::D3(build_tree::<3>(&coords)?),
            4 => Tree::D4(build_tree::<4>(&coords)?),
            5 => Tree::D5(build_tree::<5>(&coords)?),
            6 => Tree::D6(build_tree::<6>(&coords)?),
            7 => Tree::D7(build_tree::<7>(&coords)?),
            _ => Tree::D8(build_tree::<8>(&coords)?),
        };
        let periodic = (0..dims).filter(|&m| period[m].is_finite()).collect();
        Ok(Self {
            tree,
            coords,
            dims,
            period,
            periodic,
        })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.coords.len() / self.dims
    }

    /// Whether the index holds no points (never true for a built index).
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Period of each coordinate (`∞` for linear ones).
    pub fn periods(&self) -> &[f64] {
        &self.period
    }

    /// The projected coordinates of point `item`.
    pub fn point(&self, item: u32) -> &[f64] {
        let o = item as usize * self.dims;
        &self.coords[o..o + self.dims]
    }

    /// Append the plain (non-periodic) k nearest of `q` to `out`.
    fn raw_knn(&self, q: &[f64], k: NonZeroUsize, out: &mut Vec<Neighbour>) {
        dispatch!(&self.tree, t, K, {
            let qa: [f64; K] = std::array::from_fn(|j| q[j]);
            let res = t.query(&qa).nearest_n::<SquaredEuclidean<f64>>(k).execute();
            out.extend(res.into_iter().map(|r| Neighbour {
                item: r.item,
                dist2: r.distance,
            }));
        })
    }

    /// Append the items within plain (non-periodic) squared distance `r2` of `q` to `out`.
    fn raw_within(&self, q: &[f64], r2: f64, out: &mut Vec<u32>) {
        dispatch!(&self.tree, t, K, {
            let qa: [f64; K] = std::array::from_fn(|j| q[j]);
            let res = t
                .query(&qa)
                .within::<SquaredEuclidean<f64>>(r2)
                .unsorted()
                .execute();
            out.extend(res.into_iter().map(|r| r.item));
        })
    }

    /// The `k` nearest points to the projected query `q` by wrapped distance, ascending, into
    /// `out` (cleared first). Fewer than `k` only when the index holds fewer points.
    ///
    /// Exactness: home distances bound the wrapped ones from above, so the true k-th distance is
    /// at most the home k-th distance r. A point whose shortest path crosses the wrap boundary of
    /// coordinate m is at least b_m (the query's distance to that boundary) away, so only
    /// coordinates with b_m ≤ r need an image, and each point is among the k nearest of its own
    /// minimising image. The union over those images, ranked by true distance, is the answer.
    pub fn knn(&self, q: &[f64], k: usize, scratch: &mut QueryScratch, out: &mut Vec<Neighbour>) {
        out.clear();
        let Some(kk) = NonZeroUsize::new(k) else {
            return;
        };
        self.raw_knn(q, kk, out);
        if self.periodic.is_empty() {
            return;
        }
        let r2 = if out.len() < k {
            f64::INFINITY
        } else {
            out.last().map_or(f64::INFINITY, |n| n.dist2)
        };
        let near = self.near_boundaries(q, r2);
        if near == 0 && out.len() == k {
            return;
        }
        let cand = &mut scratch.candidates;
        cand.clear();
        cand.append(out);
        let (dims_buf, n_near) = self.near_dims(near);
        let near_dims = &dims_buf[..n_near];
        for subset in 1u32..(1u32 << near_dims.len()) {
            self.image_of(q, near_dims, subset, &mut scratch.image);
            self.raw_knn(&scratch.image, kk, cand);
        }
        for c in cand.iter_mut() {
            c.dist2 = wrapped_dist2(q, self.point(c.item), &self.period);
        }
        cand.sort_unstable_by(|a, b| a.dist2.total_cmp(&b.dist2).then(a.item.cmp(&b.item)));
        cand.dedup_by_key(|c| c.item);
        out.extend(cand.iter().take(k).copied());
    }

    /// Call `visit` once for every point within wrapped squared distance `r2` of `q`.
    pub fn within(
        &self,
        q: &[f64],
        r2: f64,
        scratch: &mut QueryScratch,
        mut visit: impl FnMut(u32),
    ) {
        let items = &mut scratch.items;
        items.clear();
        // The tree and `wrapped_dist2` round differently (an image's coordinate difference is
        // q − P − p, the wrapped one P − |q − p|), so the tree is asked for a hair more and
        // the answer is decided by the wrapped distance alone.
        let r2_tree = r2 * (1.0 + 1e-9) + f64::MIN_POSITIVE;
        self.raw_within(q, r2_tree, items);
        let near = if self.periodic.is_empty() {
            0
        } else {
            self.near_boundaries(q, r2_tree)
        };
        if near != 0 {
            let (dims_buf, n_near) = self.near_dims(near);
            let near_dims = &dims_buf[..n_near];
            for subset in 1u32..(1u32 << near_dims.len()) {
                self.image_of(q, near_dims, subset, &mut scratch.image);
                self.raw_within(&scratch.image, r2_tree, items);
            }
            items.sort_unstable();
            items.dedup();
        }
        for &i in items.iter() {
            if wrapped_dist2(q, self.point(i), &self.period) <= r2 {
                visit(i);
            }
        }
    }

    /// Bit m set when the wrap boundary of periodic coordinate `periodic[m]` is within √r2.
    fn near_boundaries(&self, q: &[f64], r2: f64) -> u32 {
        let mut mask = 0u32;
        for (bit, &m) in self.periodic.iter().enumerate() {
            let b = 0.5 * self.period[m] - q[m].abs();
            if b * b <= r2 || b <= 0.0 {
                mask |= 1 << bit;
            }
        }
        mask
    }

    /// The periodic coordinates selected by `mask`, in a fixed buffer (no allocation per query).
    fn near_dims(&self, mask: u32) -> ([usize; MAX_METRIC_DIMS], usize) {
        let mut out = [0; MAX_METRIC_DIMS];
        let mut n = 0;
        for (bit, &m) in self.periodic.iter().enumerate() {
            if mask & (1 << bit) != 0 {
                out[n] = m;
                n += 1;
            }
        }
        (out, n)
    }

    /// The query shifted by one period, towards its nearer wrap boundary, in each coordinate of
    /// `near_dims` selected by `subset`.
    fn image_of(&self, q: &[f64], near_dims: &[usize], subset: u32, image: &mut Vec<f64>) {
        image.clear();
        image.extend_from_slice(q);
        for (bit, &m) in near_dims.iter().enumerate() {
            if subset & (1 << bit) != 0 {
                let p = self.period[m];
                image[m] = if q[m] >= 0.0 { q[m] - p } else { q[m] + p };
            }
        }
    }
}
