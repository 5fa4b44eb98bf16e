//! The regression outcome model: the mean outcome over the k_reg nearest transitions with the
//! action, in the whole dataset (docs/design.md §3.4, the paper's "RG").
use super::metric::wrapped_dist2;
use super::neighbours::{IndexError, Neighbour, QueryScratch, SpatialIndex};

/// Candidates fetched per group and action, as a multiple of k_reg. Larger groups or wider
/// spreads need more for the exactness test of [`RegressionModel::predict_group`] to pass;
/// the test decides, this only sets how often it falls back to a query of its own. Measured on
/// `bench estimate` (DR field, 25 actions, 2 threads, 2026-12-21): 2 → 7.5 s (2.5 M own
/// queries), 4 → 4.2 s (319 k), 8 → 6.3 s (4.4 k): the candidates' distances cost more than
/// the own queries they save.
const CANDIDATES_PER_K: usize = 4;

/// Relative slack of that exactness test, far above the rounding of a sum of squares and a
/// square root, so that a pass is a proof.
const EXACT_SLACK: f64 = 1e-9;

/// One spatial index per action over that action's transitions.
#[derive(Debug)]
pub struct RegressionModel {
    per_action: Vec<Option<ActionIndex>>,
    k_reg: usize,
}

#[derive(Debug)]
struct ActionIndex {
    index: SpatialIndex,
    rows: Vec<u32>,
}

impl RegressionModel {
    /// Build from every row's projected coordinates (`dims` each) and action; actions without
    /// data get no index, and their estimates are undefined.
    pub fn build(
        coords: &[f64],
        dims: usize,
        period: &[f64],
        actions: &[u32],
        action_count: usize,
        k_reg: usize,
    ) -> Result<Self, IndexError> {
        let mut rows: Vec<Vec<u32>> = vec![Vec::new(); action_count];
        for (i, &a) in actions.iter().enumerate() {
            rows[a as usize].push(i as u32);
        }
        let per_action = rows
            .into_iter()
            .map(|rows| {
                if rows.is_empty() {
                    return Ok(None);
                }
                let mut c = Vec::with_capacity(rows.len() * dims);
                for &r in &rows {
                    c.extend_from_slice(&coords[r as usize * dims..(r as usize + 1) * dims]);
                }
                let index = SpatialIndex::build(c, dims, period.to_vec())?;
                Ok(Some(ActionIndex { index, rows }))
            })
            .collect::<Result<Vec<_>, IndexError>>()?;
        Ok(Self { per_action, k_reg })
    }

    /// `f̂_a(q)`: the mean of `outcomes` (`p` per dataset row) over the `min(k_reg, n_a)`
    /// nearest rows with action `a` to the projected point `q`. Returns `false` when the
    /// action has no data.
    #[allow(clippy::too_many_arguments)]
    pub fn predict(
        &self,
        q: &[f64],
        a: usize,
        outcomes: &[f64],
        p: usize,
        scratch: &mut QueryScratch,
        nbrs: &mut Vec<Neighbour>,
        out: &mut [f64],
    ) -> bool {
        let Some(ai) = &self.per_action[a] else {
            return false;
        };
        ai.index.knn(q, self.k_reg, scratch, nbrs);
        out[..p].fill(0.0);
        for nb in nbrs.iter() {
            let r = ai.rows[nb.item as usize] as usize;
            for (o, &v) in out[..p].iter_mut().zip(&outcomes[r * p..(r + 1) * p]) {
                *o += v;
            }
        }
        let m = nbrs.len() as f64;
        out[..p].iter_mut().for_each(|o| *o /= m);
        true
    }
}

impl RegressionModel {
    /// The neighbourhood standard errors of the first `out.len()` components of `mean`, the
    /// [`Self::predict`] of action `a` whose neighbours `nbrs` still holds (§3.5):
    /// `sd / √m` over its `m` a-rows, `sd` with `m − 1`. NaN when `m < 2`.
    pub fn standard_error(
        &self,
        a: usize,
        nbrs: &[Neighbour],
        outcomes: &[f64],
        p: usize,
        mean: &[f64],
        out: &mut [f64],
    ) {
        let (Some(ai), m) = (&self.per_action[a], nbrs.len()) else {
            out.fill(f64::NAN);
            return;
        };
        if m < 2 {
            out.fill(f64::NAN);
            return;
        }
        out.fill(0.0);
        for nb in nbrs {
            let r = ai.rows[nb.item as usize] as usize;
            for ((o, &v), &mu) in out.iter_mut().zip(&outcomes[r * p..]).zip(mean) {
                *o += (v - mu) * (v - mu);
            }
        }
        let mf = m as f64;
        out.iter_mut()
            .for_each(|o| *o = (*o / ((mf - 1.0) * mf)).sqrt());
    }

    /// Whether at least `n` rows with action `a` lie within wrapped squared distance `r2` of the
    /// projected point `q`: the ε-ball test of §4.5, decided by the n-th nearest a-row alone,
    /// so a dense ball costs one small k-d tree query instead of a visit to each of its rows.
    ///
    /// `nbrs` may already hold the nearest a-rows of `q`, ascending (as [`Self::predict`] leaves
    /// them); when it holds at least `n`, no query runs. Clear it otherwise.
    #[allow(clippy::too_many_arguments)]
    pub fn has_within(
        &self,
        q: &[f64],
        a: usize,
        n: usize,
        r2: f64,
        scratch: &mut QueryScratch,
        nbrs: &mut Vec<Neighbour>,
    ) -> bool {
        if n == 0 {
            return true;
        }
        let Some(ai) = &self.per_action[a] else {
            return false;
        };
        if ai.rows.len() < n {
            return false;
        }
        if nbrs.len() < n {
            ai.index.knn(q, n, scratch, nbrs);
        }
        nbrs.get(n - 1)
            .is_some_and(|nb| wrapped_dist2(q, ai.index.point(nb.item), ai.index.periods()) <= r2)
    }
}

/// Per-thread buffers of [`RegressionModel::predict_group`], reused across calls.
#[derive(Debug, Default)]
pub struct GroupScratch {
    query: QueryScratch,
    candidates: Vec<Neighbour>,
    /// Candidate coordinates, coordinate-major (`dims × candidates`) for a vectorised scan.
    coords: Vec<f64>,
    dist2: Vec<f64>,
    /// The candidates' outcomes, `p` each, in the candidates' order.
    outcomes: Vec<f64>,
    best: Vec<(f64, u32)>,
    own: Vec<Neighbour>,
}

impl RegressionModel {
    /// `f̂_a` at each of `targets` (row-major projected points, `dims` each), exactly as
    /// [`Self::predict`] gives it, for a spatially tight group: one k-d tree query at `centre`
    /// fetches candidates shared by the whole group (§3.4's cache, built for many rows at once).
    ///
    /// Exactness: the candidates are the M nearest a-rows of the centre c, the M-th at D. Any
    /// other a-row z has d(c, z) ≥ D, so d(t, z) ≥ D − d(c, t) by the triangle inequality of
    /// the wrapped metric. When target t's k_reg-th nearest candidate lies at d_k with
    /// d_k + d(c, t) < D, no other a-row can displace a chosen one, and the candidates' top
    /// k_reg are t's true k_reg nearest. A target failing the test gets its own query.
    ///
    /// Writes target j's value at `out[j·stride ..][..p]` and returns the number of targets
    /// that needed their own query, or `None` when the action has no data (`out` untouched).
    #[allow(clippy::too_many_arguments)]
    pub fn predict_group(
        &self,
        a: usize,
        centre: &[f64],
        targets: &[f64],
        outcomes: &[f64],
        p: usize,
        scratch: &mut GroupScratch,
        out: &mut [f64],
        stride: usize,
    ) -> Option<usize> {
        let ai = self.per_action[a].as_ref()?;
        let dims = centre.len();
        let n_a = ai.rows.len();
        let kk = self.k_reg.min(n_a);
        let m = (CANDIDATES_PER_K * self.k_reg).min(n_a);
        let sc = scratch;
        ai.index.knn(centre, m, &mut sc.query, &mut sc.candidates);
        let mc = sc.candidates.len();
        // Every a-row is a candidate: the candidates' top k_reg is exact for any target.
        let reach = if mc >= n_a {
            f64::INFINITY
        } else {
            sc.candidates.last().map_or(0.0, |nb| nb.dist2.sqrt())
        };
        let period = ai.index.periods();
        sc.coords.clear();
        for dim in 0..dims {
            sc.coords
                .extend(sc.candidates.iter().map(|nb| ai.index.point(nb.item)[dim]));
        }
        // The candidates' outcomes, gathered once: each target then sums k_reg of them from a
        // buffer in cache instead of from k_reg scattered dataset rows (at the reference scale
        // 8× fewer scattered reads; docs/design.md §3.4 gives what it measured).
        sc.outcomes.clear();
        for nb in &sc.candidates {
            let r = ai.rows[nb.item as usize] as usize;
            sc.outcomes.extend_from_slice(&outcomes[r * p..(r + 1) * p]);
        }
        sc.dist2.clear();
        sc.dist2.resize(mc, 0.0);
        let mut fallbacks = 0;
        for (j, t) in targets.chunks_exact(dims).enumerate() {
            let o = &mut out[j * stride..j * stride + p];
            sc.dist2.fill(0.0);
            for (dim, &per) in period.iter().enumerate() {
                let x = t[dim];
                let col = &sc.coords[dim * mc..(dim + 1) * mc];
                // min(d, P − d) is `wrapped_dist2`'s fold, branch-free (P = ∞ leaves d).
                for (acc, &y) in sc.dist2.iter_mut().zip(col) {
                    let d = (x - y).abs();
                    let d = d.min(per - d);
                    *acc += d * d;
                }
            }
            sc.best.clear();
            sc.best
                .extend(sc.dist2.iter().enumerate().map(|(c, &d2)| (d2, c as u32)));
            // The row order breaks ties only, so it is looked up only on a tie.
            let by_distance = |x: &(f64, u32), y: &(f64, u32)| {
                x.0.total_cmp(&y.0).then_with(|| {
                    sc.candidates[x.1 as usize]
                        .item
                        .cmp(&sc.candidates[y.1 as usize].item)
                })
            };
            if kk < mc {
                sc.best.select_nth_unstable_by(kk - 1, by_distance);
                sc.best.truncate(kk);
            }
            sc.best.sort_unstable_by(by_distance);
            let d_k = sc.best.last().map_or(0.0, |b| b.0.sqrt());
            let d_centre = wrapped_dist2(centre, t, period).sqrt();
            if (d_k + d_centre) * (1.0 + EXACT_SLACK) < reach {
                o.fill(0.0);
                for &(_, c) in sc.best.iter() {
                    let c = c as usize;
                    for (oq, &v) in o.iter_mut().zip(&sc.outcomes[c * p..(c + 1) * p]) {
                        *oq += v;
                    }
                }
                let inv = sc.best.len() as f64;
                o.iter_mut().for_each(|x| *x /= inv);
            } else {
                fallbacks += 1;
                self.predict(t, a, outcomes, p, &mut sc.query, &mut sc.own, o);
            }
        }
        Some(fallbacks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// 3 coordinates, the last periodic with period 4, and 3 actions, one with fewer rows
    /// than k_reg so that the "every row is a candidate" path runs too.
    fn model(k_reg: usize) -> (Vec<f64>, Vec<f64>, Vec<u32>, Vec<f64>, RegressionModel) {
        let mut rng = StdRng::seed_from_u64(5);
        let n = 3000;
        let period = vec![f64::INFINITY, f64::INFINITY, 4.0];
        let mut coords = Vec::with_capacity(3 * n);
        let mut actions = Vec::with_capacity(n);
        for i in 0..n {
            coords.push(rng.random::<f64>() * 3.0);
            coords.push(rng.random::<f64>() * 3.0);
            coords.push(rng.random::<f64>() * 4.0 - 2.0);
            actions.push(if i < 5 { 2 } else { rng.random_range(0..2) });
        }
        let outcomes: Vec<f64> = (0..2 * n).map(|_| rng.random::<f64>()).collect();
        let m = RegressionModel::build(&coords, 3, &period, &actions, 4, k_reg).unwrap();
        (coords, period, actions, outcomes, m)
    }

    #[test]
    fn grouped_predictions_equal_single_queries_tight_wide_and_wrapped() {
        let (coords, _, _, outcomes, m) = model(8);
        let mut rng = StdRng::seed_from_u64(9);
        let (mut qs, mut nb, mut gs) =
            (QueryScratch::default(), Vec::new(), GroupScratch::default());
        let mut fallbacks = 0;
        let mut checked = 0;
        // Groups around random centres, from tight to wider than the candidates reach, some
        // across the wrap boundary of the third coordinate.
        for (g, spread) in [0.02, 0.1, 0.5, 1.5].iter().cycle().take(40).enumerate() {
            let centre = [
                rng.random::<f64>() * 3.0,
                rng.random::<f64>() * 3.0,
                if g % 3 == 0 {
                    1.95
                } else {
                    rng.random::<f64>() * 4.0 - 2.0
                },
            ];
            let mut targets = Vec::new();
            for _ in 0..12 {
                for (j, &c) in centre.iter().enumerate() {
                    let x = c + spread * (rng.random::<f64>() - 0.5);
                    targets.push(if j == 2 {
                        x - 4.0 * ((x + 2.0) / 4.0).floor()
                    } else {
                        x
                    });
                }
            }
            // Dataset rows as targets too (the DR cache's case: a target coinciding with data).
            targets.extend_from_slice(&coords[3 * g..3 * g + 3]);
            for a in 0..4 {
                let mut got = vec![f64::NAN; 13 * 2];
                let r = m.predict_group(a, &centre, &targets, &outcomes, 2, &mut gs, &mut got, 2);
                if a == 3 {
                    assert_eq!(r, None, "an action without data is undefined");
                    assert!(got.iter().all(|x| x.is_nan()));
                    continue;
                }
                fallbacks += r.unwrap();
                for (t, g) in targets.chunks_exact(3).zip(got.chunks_exact(2)) {
                    let mut want = [0.0; 2];
                    assert!(m.predict(t, a, &outcomes, 2, &mut qs, &mut nb, &mut want));
                    assert_eq!(g, want, "action {a} at {t:?}");
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 40 * 3 * 13);
        // The wide groups must have exercised the fallback, the tight ones the shared path.
        assert!(
            fallbacks > 0 && fallbacks < checked / 2,
            "{fallbacks} of {checked}"
        );
    }
}
