//! A cell list over the scaled supporting states: points sorted by cell so that every query's
//! candidates within the truncation radius come as a few contiguous ranges (§4.7). Angle
//! dimensions wrap, so the candidate set is exact on the circle.

use super::kernel::MAX_DIM;

/// Grid of cells of side ≥ r in scaled space; `order[t]` is the original index of sorted slot t.
#[derive(Debug, Clone)]
pub struct SupportIndex {
    dims: usize,
    origin: Vec<f64>,
    side: Vec<f64>,
    cells: Vec<usize>,
    periodic: Vec<bool>,
    cell_start: Vec<usize>,
    /// Original index of each sorted slot.
    pub order: Vec<usize>,
}

impl SupportIndex {
    /// Build over `z` (structure-of-arrays `dims × n`, angles already wrapped and scaled);
    /// `period[k] > 0` marks a wrapped dimension of that scaled period.
    pub fn new(z: &[f64], n: usize, dims: usize, period: &[f64], radius: f64) -> Self {
        let mut origin = vec![0.0; dims];
        let mut side = vec![radius; dims];
        let mut cells = vec![1usize; dims];
        let mut extent = vec![0.0; dims];
        let periodic: Vec<bool> = period.iter().map(|p| *p > 0.0).collect();
        let cap = 4 * n.max(1);
        for k in 0..dims {
            let col = &z[k * n..(k + 1) * n];
            if periodic[k] {
                origin[k] = -0.5 * period[k];
                extent[k] = period[k];
            } else {
                let lo = col.iter().cloned().fold(f64::INFINITY, f64::min);
                let hi = col.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                origin[k] = lo;
                extent[k] = hi - lo;
            }
            // Capped before the cast: an infinite span (finite states whose difference
            // overflows) would cast to usize::MAX, and the product below would wrap.
            let per_radius = (extent[k] / radius).floor();
            cells[k] = if per_radius >= 1.0 {
                per_radius.min(cap as f64) as usize
            } else {
                1
            };
        }
        // Keep the cell table O(n): coarsen the finest dimension until it fits.
        while cells
            .iter()
            .try_fold(1usize, |p, &c| p.checked_mul(c))
            .is_none_or(|p| p > cap)
        {
            let k = (0..dims).max_by_key(|&k| cells[k]).unwrap_or(0);
            cells[k] = (cells[k] / 2).max(1);
        }
        for k in 0..dims {
            side[k] = if extent[k] > 0.0 {
                extent[k] / cells[k] as f64
            } else {
                radius
            };
            // Never below the radius, so a 3-cell window per dimension covers the ball.
            side[k] = side[k].max(radius);
        }
        let mut idx = Self {
            dims,
            origin,
            side,
            cells,
            periodic,
            cell_start: Vec::new(),
            order: Vec::new(),
        };
        let ids: Vec<usize> = (0..n)
            .map(|j| {
                let mut id = 0;
                for k in 0..dims {
                    id = id * idx.cells[k]
                        + idx
                            .cell_of(k, z[k * n + j])
                            .clamp(0, idx.cells[k] as i64 - 1) as usize;
                }
                id
            })
            .collect();
        let total: usize = idx.cells.iter().product();
        let mut count = vec![0usize; total + 1];
        for &id in &ids {
            count[id + 1] += 1;
        }
        for c in 1..=total {
            count[c] += count[c - 1];
        }
        let mut next = count.clone();
        let mut order = vec![0usize; n];
        for (j, &id) in ids.iter().enumerate() {
            order[next[id]] = j;
            next[id] += 1;
        }
        idx.cell_start = count;
        idx.order = order;
        idx
    }

    fn cell_of(&self, k: usize, z: f64) -> i64 {
        ((z - self.origin[k]) / self.side[k]).floor() as i64
    }

    /// Push the sorted-slot ranges `[start, end)` whose union contains every supporting state
    /// within `radius` of the scaled query `zq` (angles wrapped), onto `out`.
    pub fn candidate_ranges(&self, zq: &[f64], out: &mut Vec<(usize, usize)>) {
        out.clear();
        let d = self.dims;
        // Candidate cells per dimension (at most 3, or all when the circle has ≤ 3 cells).
        // Fixed-size (no allocation per query); `d ≤ MAX_DIM` is checked by every caller.
        let mut lists = [([0usize; 3], 0usize); MAX_DIM];
        for k in 0..d {
            let nc = self.cells[k] as i64;
            let c = self.cell_of(k, zq[k]);
            let mut l = ([0usize; 3], 0usize);
            if self.periodic[k] {
                if nc <= 3 {
                    for x in 0..nc {
                        l.0[l.1] = x as usize;
                        l.1 += 1;
                    }
                } else {
                    let c = c.clamp(0, nc - 1);
                    for x in [c - 1, c, c + 1] {
                        l.0[l.1] = x.rem_euclid(nc) as usize;
                        l.1 += 1;
                    }
                }
            } else {
                for x in (c - 1).max(0)..=(c + 1).min(nc - 1) {
                    l.0[l.1] = x as usize;
                    l.1 += 1;
                }
            }
            if l.1 == 0 {
                return;
            }
            // Sorted cells let the innermost dimension merge into contiguous ranges.
            l.0[..l.1].sort_unstable();
            lists[k] = l;
        }
        let mut pos = [0usize; MAX_DIM];
        let last = d - 1;
        loop {
            let mut base = 0;
            for k in 0..last {
                base = (base * self.cells[k]) + lists[k].0[pos[k]];
            }
            base *= self.cells[last];
            let (cl, len) = lists[last];
            let mut t = 0;
            while t < len {
                let start = cl[t];
                let mut end = start;
                while t + 1 < len && cl[t + 1] == end + 1 {
                    t += 1;
                    end += 1;
                }
                let (s, e) = (
                    self.cell_start[base + start],
                    self.cell_start[base + end + 1],
                );
                if e > s {
                    out.push((s, e));
                }
                t += 1;
            }
            // Odometer over the outer dimensions.
            let mut k = last;
            loop {
                if k == 0 {
                    return;
                }
                k -= 1;
                pos[k] += 1;
                if pos[k] < lists[k].1 {
                    break;
                }
                pos[k] = 0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Finite states whose span overflows f64, the way the `policy_decode` fuzz find reached an
    /// infinite extent: the grid is built without overflow, stays within 4n cells, and a query
    /// at a supporting state still has that state among its candidates.
    #[test]
    fn a_span_beyond_f64_gives_a_small_grid_that_still_finds_its_points() {
        let (n, d) = (3, 2);
        // Structure of arrays: x = (-1e308, 0, 1e308), y = (1e308, 0, -1e308).
        let z = [-1e308, 0.0, 1e308, 1e308, 0.0, -1e308];
        let idx = SupportIndex::new(&z, n, d, &[0.0, 0.0], 6.0);
        assert!(
            idx.cells.iter().product::<usize>() <= 4 * n,
            "{:?}",
            idx.cells
        );
        let mut ranges = Vec::new();
        for j in 0..n {
            idx.candidate_ranges(&[z[j], z[n + j]], &mut ranges);
            let t = idx.order.iter().position(|&o| o == j).unwrap();
            assert!(
                ranges.iter().any(|&(s, e)| s <= t && t < e),
                "point {j} is not its own candidate: {ranges:?}"
            );
        }
    }

    #[test]
    fn candidates_cover_the_ball_on_a_circle() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let (n, d) = (2000, 3);
        let period = [0.0, 0.0, 6.0];
        let mut z = vec![0.0; n * d];
        for j in 0..n {
            z[j] = rng.random_range(-5.0..5.0);
            z[n + j] = rng.random_range(0.0..3.0);
            z[2 * n + j] = rng.random_range(-3.0..3.0);
        }
        let r = 1.3;
        let idx = SupportIndex::new(&z, n, d, &period, r);
        let mut slot_of = vec![0; n];
        for (t, &j) in idx.order.iter().enumerate() {
            slot_of[j] = t;
        }
        let mut ranges = Vec::new();
        for _ in 0..300 {
            let q = [
                rng.random_range(-6.0..6.0),
                rng.random_range(-1.0..4.0),
                rng.random_range(-3.0..3.0),
            ];
            idx.candidate_ranges(&q, &mut ranges);
            for j in 0..n {
                let mut dist2 = 0.0;
                for k in 0..d {
                    let mut dl: f64 = q[k] - z[k * n + j];
                    if period[k] > 0.0 {
                        dl -= period[k] * (dl / period[k]).round();
                    }
                    dist2 += dl * dl;
                }
                if dist2 <= r * r {
                    let t = slot_of[j];
                    assert!(
                        ranges.iter().any(|&(s, e)| s <= t && t < e),
                        "missed point {j} at distance {}",
                        dist2.sqrt()
                    );
                }
            }
            // Ranges are disjoint.
            let total: usize = ranges.iter().map(|(s, e)| e - s).sum();
            let mut seen = vec![false; n];
            for &(s, e) in &ranges {
                for t in s..e {
                    assert!(!seen[t]);
                    seen[t] = true;
                }
            }
            assert!(total <= n);
        }
    }
}
