//! Model-free offline baselines that learn from a static `Dataset` only (the paper's Q-learning
//! and imitation learning columns). Neither can reach a simulator: their training functions take
//! the dataset and settings, nothing else.
//!
//! - **Fitted Q iteration** (Ernst et al. 2005) with a k-nearest-neighbour *averager* as the
//!   function class: `Q_a(u)` is the mean target of the k logged transitions with action a nearest
//!   to `u = (s, c)` in scaled space (each dimension divided by its standard deviation, as §3.2).
//!   Averagers are non-expansions, so the iteration is a γ-contraction and converges (Gordon 1995);
//!   actions with no data near u cannot be chosen (there is nothing to average).
//! - **Behaviour cloning**: a k-nearest-neighbour majority vote of the logged action given (s, c).
use causalnav_core::estimate::Dataset;
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::BinaryHeap;
use thiserror::Error;

/// A baseline that cannot be trained or queried.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BaselineError {
    /// `k` is zero.
    #[error("baseline setting `k` must be at least 1")]
    ZeroK,
    /// γ is outside [0, 1).
    #[error("baseline setting `gamma` must be in [0, 1), got {0}")]
    Gamma(f64),
    /// The dataset has no logged rewards (fitted Q iteration needs them).
    #[error("fitted Q iteration needs a logged reward on every transition")]
    NoRewards,
    /// A query point has the wrong length.
    #[error("query has {got} values, the dataset's (state, feature) has {expected}")]
    QueryDimension {
        /// state_dim + feature_dim.
        expected: usize,
        /// The length given.
        got: usize,
    },
}

/// A k-d tree over points in a scaled space (exact k-nearest-neighbour queries).
#[derive(Debug, Clone)]
struct KnnIndex {
    dim: usize,
    points: Vec<f64>,
    /// Permutation of point ids; each node covers a contiguous range of it.
    order: Vec<usize>,
    nodes: Vec<KdNode>,
}

#[derive(Debug, Clone, Copy)]
struct KdNode {
    start: usize,
    end: usize,
    /// Split dimension and value, with the children's node indices; `None` for a leaf.
    split: Option<(usize, f64, usize, usize)>,
}

const LEAF: usize = 16;

#[derive(PartialEq)]
struct Candidate(f64, usize);
impl Eq for Candidate {}
impl PartialOrd for Candidate {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Candidate {
    fn cmp(&self, o: &Self) -> Ordering {
        self.0.total_cmp(&o.0).then(self.1.cmp(&o.1))
    }
}

impl KnnIndex {
    fn new(dim: usize, points: Vec<f64>) -> Self {
        let n = points.len().checked_div(dim).unwrap_or(0);
        let mut idx = Self {
            dim,
            points,
            order: (0..n).collect(),
            nodes: Vec::new(),
        };
        if n > 0 {
            idx.build(0, n);
        }
        idx
    }

    fn len(&self) -> usize {
        self.order.len()
    }

    fn coord(&self, p: usize, d: usize) -> f64 {
        self.points[p * self.dim + d]
    }

    fn build(&mut self, start: usize, end: usize) -> usize {
        let id = self.nodes.len();
        self.nodes.push(KdNode {
            start,
            end,
            split: None,
        });
        if end - start <= LEAF {
            return id;
        }
        // Split the widest dimension at its median.
        let mut best = (0, -1.0);
        for d in 0..self.dim {
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for &p in &self.order[start..end] {
                let x = self.coord(p, d);
                lo = lo.min(x);
                hi = hi.max(x);
            }
            if hi - lo > best.1 {
                best = (d, hi - lo);
            }
        }
        let d = best.0;
        let mid = start + (end - start) / 2;
        let (dim, pts) = (self.dim, &self.points);
        self.order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
            pts[a * dim + d].total_cmp(&pts[b * dim + d])
        });
        let value = self.coord(self.order[mid], d);
        let left = self.build(start, mid);
        let right = self.build(mid, end);
        self.nodes[id].split = Some((d, value, left, right));
        id
    }

    /// The k nearest points to `q` (ids, nearest first).
    fn nearest(&self, q: &[f64], k: usize) -> Vec<usize> {
        let mut heap = BinaryHeap::with_capacity(k + 1);
        if !self.nodes.is_empty() && k > 0 {
            self.search(0, q, k, &mut heap);
        }
        let mut v = heap.into_sorted_vec();
        v.truncate(k);
        v.into_iter().map(|c| c.1).collect()
    }

    fn search(&self, node: usize, q: &[f64], k: usize, heap: &mut BinaryHeap<Candidate>) {
        let n = self.nodes[node];
        match n.split {
            None => {
                for &p in &self.order[n.start..n.end] {
                    let mut d2 = 0.0;
                    for (d, qd) in q.iter().enumerate() {
                        let e = qd - self.coord(p, d);
                        d2 += e * e;
                    }
                    if heap.len() < k {
                        heap.push(Candidate(d2, p));
                    } else if heap.peek().is_some_and(|w| d2 < w.0) {
                        heap.pop();
                        heap.push(Candidate(d2, p));
                    }
                }
            }
            Some((d, value, left, right)) => {
                let diff = q[d] - value;
                let (near, far) = if diff < 0.0 {
                    (left, right)
                } else {
                    (right, left)
                };
                self.search(near, q, k, heap);
                if heap.len() < k || heap.peek().is_some_and(|w| diff * diff < w.0) {
                    self.search(far, q, k, heap);
                }
            }
        }
    }
}

/// Per-dimension scale of the (state, feature) space: the dataset's standard deviation (§3.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Scale {
    inv: Vec<f64>,
}

impl Scale {
    fn of(data: &Dataset) -> Self {
        let (ds, dc) = (data.state_dim(), data.feature_dim());
        let n = data.len.max(1) as f64;
        let mut inv = Vec::with_capacity(ds + dc);
        for d in 0..ds + dc {
            let col = |i: usize| {
                if d < ds {
                    data.state[i * ds + d]
                } else {
                    data.feature[i * dc + d - ds]
                }
            };
            let mean = (0..data.len).map(col).sum::<f64>() / n;
            let var = (0..data.len).map(|i| (col(i) - mean).powi(2)).sum::<f64>() / n;
            let sd = var.sqrt();
            inv.push(if sd > 1e-12 { 1.0 / sd } else { 1.0 });
        }
        Self { inv }
    }

    fn apply(&self, state: &[f64], feature: &[f64], out: &mut Vec<f64>) {
        out.clear();
        out.extend(
            state
                .iter()
                .chain(feature)
                .zip(&self.inv)
                .map(|(x, s)| x * s),
        );
    }
}

/// Settings of fitted Q iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FittedQSettings {
    /// Neighbours averaged per action.
    pub k: usize,
    /// Discount factor (use the planner's).
    pub gamma: f64,
    /// Maximum number of Bellman backups.
    pub max_iterations: usize,
    /// Stop when no target moves by more than this.
    pub tolerance: f64,
}

impl Default for FittedQSettings {
    fn default() -> Self {
        Self {
            k: 10,
            gamma: 0.95,
            max_iterations: 300,
            tolerance: 1e-4,
        }
    }
}

/// Offline fitted Q iteration with a k-NN averager (see the module docs).
#[derive(Debug, Clone)]
pub struct FittedQ {
    scale: Scale,
    k: usize,
    actions: usize,
    /// Per action: index over that action's transitions, and their ids in the dataset.
    per_action: Vec<(KnnIndex, Vec<usize>)>,
    /// Bellman targets y_i per dataset row, after the last backup.
    targets: Vec<f64>,
    /// Number of backups run.
    pub iterations: usize,
}

impl FittedQ {
    /// Fit from the static dataset alone. `terminal(s_next)` says which next states end an episode
    /// (crashes), after which nothing is bootstrapped.
    pub fn fit(
        data: &Dataset,
        settings: &FittedQSettings,
        terminal: &dyn Fn(&[f64]) -> bool,
    ) -> Result<Self, BaselineError> {
        if settings.k == 0 {
            return Err(BaselineError::ZeroK);
        }
        if !(0.0..1.0).contains(&settings.gamma) {
            return Err(BaselineError::Gamma(settings.gamma));
        }
        let rewards = data.reward.as_ref().ok_or(BaselineError::NoRewards)?;
        let scale = Scale::of(data);
        let actions = data.schema.action_count();
        let per_action = per_action_indices(data, &scale);
        // Neighbour lists of every next state under every action, fixed across backups.
        let mut u = Vec::new();
        let mut next_nbrs: Vec<Vec<Vec<usize>>> = Vec::with_capacity(data.len);
        let mut is_terminal = Vec::with_capacity(data.len);
        for i in 0..data.len {
            let next = data.next_state_row(i);
            is_terminal.push(terminal(next));
            scale.apply(next, data.feature_row(i), &mut u);
            next_nbrs.push(
                per_action
                    .iter()
                    .map(|(idx, ids)| {
                        idx.nearest(&u, settings.k)
                            .into_iter()
                            .map(|j| ids[j])
                            .collect()
                    })
                    .collect(),
            );
        }
        let mut targets = rewards.clone();
        let mut iterations = 0;
        for _ in 0..settings.max_iterations {
            iterations += 1;
            let mut change: f64 = 0.0;
            let new: Vec<f64> = (0..data.len)
                .map(|i| {
                    if is_terminal[i] {
                        return rewards[i];
                    }
                    let best = next_nbrs[i]
                        .iter()
                        .filter(|n| !n.is_empty())
                        .map(|n| n.iter().map(|&j| targets[j]).sum::<f64>() / n.len() as f64)
                        .fold(f64::NEG_INFINITY, f64::max);
                    rewards[i]
                        + if best.is_finite() {
                            settings.gamma * best
                        } else {
                            0.0
                        }
                })
                .collect();
            for (a, b) in new.iter().zip(&targets) {
                change = change.max((a - b).abs());
            }
            targets = new;
            if change < settings.tolerance {
                break;
            }
        }
        Ok(Self {
            scale,
            k: settings.k,
            actions,
            per_action,
            targets,
            iterations,
        })
    }

    /// Q(s, c, a) for every action; NaN for an action with no data.
    pub fn q_values(&self, state: &[f64], feature: &[f64]) -> Result<Vec<f64>, BaselineError> {
        let expected = self.scale.inv.len();
        if state.len() + feature.len() != expected {
            return Err(BaselineError::QueryDimension {
                expected,
                got: state.len() + feature.len(),
            });
        }
        let mut u = Vec::new();
        self.scale.apply(state, feature, &mut u);
        Ok((0..self.actions)
            .map(|a| {
                let (idx, ids) = &self.per_action[a];
                let n = idx.nearest(&u, self.k);
                if n.is_empty() {
                    f64::NAN
                } else {
                    n.iter().map(|&j| self.targets[ids[j]]).sum::<f64>() / n.len() as f64
                }
            })
            .collect())
    }

    /// The greedy action argmax_a Q(s, c, a) over the actions with data.
    pub fn action(&self, state: &[f64], feature: &[f64]) -> Result<usize, BaselineError> {
        let q = self.q_values(state, feature)?;
        Ok(argmax_defined(&q))
    }
}

fn argmax_defined(q: &[f64]) -> usize {
    let mut best = (f64::NEG_INFINITY, 0);
    for (a, &v) in q.iter().enumerate() {
        if v.is_finite() && v > best.0 {
            best = (v, a);
        }
    }
    best.1
}

fn per_action_indices(data: &Dataset, scale: &Scale) -> Vec<(KnnIndex, Vec<usize>)> {
    let actions = data.schema.action_count();
    let dim = scale.inv.len();
    let mut u = Vec::new();
    (0..actions)
        .map(|a| {
            let ids: Vec<usize> = (0..data.len)
                .filter(|&i| data.action[i] as usize == a)
                .collect();
            let mut pts = Vec::with_capacity(ids.len() * dim);
            for &i in &ids {
                scale.apply(data.state_row(i), data.feature_row(i), &mut u);
                pts.extend_from_slice(&u);
            }
            (KnnIndex::new(dim, pts), ids)
        })
        .collect()
}

/// Settings of behaviour cloning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CloningSettings {
    /// Neighbours that vote.
    pub k: usize,
}

impl Default for CloningSettings {
    fn default() -> Self {
        Self { k: 15 }
    }
}

/// Behaviour cloning: the majority logged action among the k nearest (s, c) (ties go to the
/// tied action seen nearest).
#[derive(Debug, Clone)]
pub struct BehaviourCloning {
    scale: Scale,
    k: usize,
    actions: usize,
    index: KnnIndex,
    labels: Vec<u32>,
}

impl BehaviourCloning {
    /// Fit from the static dataset alone.
    pub fn fit(data: &Dataset, settings: &CloningSettings) -> Result<Self, BaselineError> {
        if settings.k == 0 {
            return Err(BaselineError::ZeroK);
        }
        let scale = Scale::of(data);
        let dim = scale.inv.len();
        let mut pts = Vec::with_capacity(data.len * dim);
        let mut u = Vec::new();
        for i in 0..data.len {
            scale.apply(data.state_row(i), data.feature_row(i), &mut u);
            pts.extend_from_slice(&u);
        }
        Ok(Self {
            scale,
            k: settings.k,
            actions: data.schema.action_count(),
            index: KnnIndex::new(dim, pts),
            labels: data.action.clone(),
        })
    }

    /// The cloned action at (s, c).
    pub fn action(&self, state: &[f64], feature: &[f64]) -> Result<usize, BaselineError> {
        let expected = self.scale.inv.len();
        if state.len() + feature.len() != expected {
            return Err(BaselineError::QueryDimension {
                expected,
                got: state.len() + feature.len(),
            });
        }
        let mut u = Vec::new();
        self.scale.apply(state, feature, &mut u);
        let nbrs = self.index.nearest(&u, self.k);
        let mut votes = vec![0usize; self.actions];
        for &j in &nbrs {
            votes[self.labels[j] as usize] += 1;
        }
        let top = votes.iter().copied().max().unwrap_or(0);
        // Neighbours come nearest first, so the first one with a top-count action breaks ties.
        Ok(nbrs
            .iter()
            .map(|&j| self.labels[j] as usize)
            .find(|&a| votes[a] == top)
            .unwrap_or(0))
    }

    /// Number of points the classifier holds.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// Does it hold no points?
    pub fn is_empty(&self) -> bool {
        self.index.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kd_tree_matches_brute_force() {
        let mut pts = Vec::new();
        let mut x: u64 = 12345;
        for _ in 0..500 * 3 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            pts.push((x >> 11) as f64 / (1u64 << 53) as f64);
        }
        let idx = KnnIndex::new(3, pts.clone());
        for q in [[0.1, 0.5, 0.9], [0.5, 0.5, 0.5], [1.2, -0.3, 0.0]] {
            let got = idx.nearest(&q, 7);
            let mut all: Vec<(f64, usize)> = (0..500)
                .map(|p| {
                    let d2: f64 = (0..3).map(|d| (q[d] - pts[p * 3 + d]).powi(2)).sum();
                    (d2, p)
                })
                .collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0));
            let want: Vec<usize> = all[..7].iter().map(|x| x.1).collect();
            assert_eq!(got, want);
        }
    }
}
