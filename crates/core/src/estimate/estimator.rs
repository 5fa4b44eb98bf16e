//! The batch moment estimator: a whole field of points × actions in parallel (docs/design.md §3).
use super::dataset::Dataset;
use super::dr::{dr_estimate, dr_standard_error};
use super::field::{Diagnostics, MomentField, Overlap, ShiftFrame};
use super::frames::dataset_shifts;
use super::ipw::{ipw_estimate, ipw_standard_error, WeightStats};
use super::metric::Metric;
use super::neighbours::{IndexError, Neighbour, QueryScratch, SpatialIndex};
use super::propensity::nadaraya_watson;
use super::psd::project_psd;
use super::regression::{GroupScratch, RegressionModel};
use super::settings::{EstimatorKind, PropensityOn, PropensitySource, ValidEstimatorSettings};
use crate::cancel::CancelFlag;
use crate::points::{PointError, QueryPoints};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Instant;
use thiserror::Error;

/// Points per parallel work item: large enough to amortise scheduling, small enough to
/// report progress and notice cancellation often.
const CHUNK: usize = 32;

/// Most distinct neighbours per group of the DR cache: small enough that a group is tight
/// next to the k_reg-neighbourhoods of its rows (so its shared candidates usually prove
/// exact), large enough to share one candidate query among many rows. Measured on
/// `bench estimate` (DR field, 2 threads): 16 → 3.64 s (1.3% of targets fall back to their own
/// query), 32 → ~3.1 s, 64 → 2.9 s (10% fall back), 128 → 3.4 s (26%).
const GROUP: usize = 64;

/// Estimation failed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EstimateError {
    /// The settings were validated against a schema with other dimensions.
    #[error("settings were validated for u-dimensions {expected:?}, the dataset has {got:?}")]
    SchemaMismatch {
        /// Dimension names the settings know.
        expected: Vec<String>,
        /// Dimension names of the dataset.
        got: Vec<String>,
    },
    /// `k` exceeds the number of transitions.
    #[error("`k` = {k} exceeds the dataset's {n} transitions")]
    TooFewTransitions {
        /// The requested neighbourhood size.
        k: usize,
        /// Transitions in the dataset.
        n: usize,
    },
    /// `propensity = logged` but the dataset has no propensity column.
    #[error("`propensity = logged` needs a propensity on every transition")]
    NoLoggedPropensity,
    /// A logged reward was asked for but the dataset has no reward column.
    #[error("the dataset has no logged reward on every transition")]
    NoLoggedReward,
    /// The failure probability was asked for but no transition is marked a failure.
    #[error("the dataset has no transition marked `terminal: \"failure\"`")]
    NoFailures,
    /// The points were checked for another shape than the dataset's (state, feature).
    #[error(
        "points have a state of {got_state} and a feature of {got_feature} values, the dataset \
         has {state} and {feature}"
    )]
    PointsShape {
        /// State values per point given.
        got_state: usize,
        /// Feature values per point given.
        got_feature: usize,
        /// The dataset's state dimension.
        state: usize,
        /// The dataset's feature dimension.
        feature: usize,
    },
    /// States given to [`MomentEstimator::mean_feature_near`] are not valid query values.
    #[error(transparent)]
    Points(#[from] PointError),
    /// Every state dimension is excluded from the metric, so states alone have no distance.
    #[error("every state dimension is excluded from the metric")]
    NoStateMetricDims,
    /// Building a spatial index failed.
    #[error(transparent)]
    Index(#[from] IndexError),
    /// The cancel flag was raised.
    #[error("estimation cancelled")]
    Cancelled,
}

/// Wall-clock seconds of the stages of [`MomentEstimator::new`], for benchmarks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct BuildTimings {
    /// Projecting every row into the metric's coordinates.
    pub coords: f64,
    /// The per-action k-d trees of the regression outcome model.
    pub regression_index: f64,
    /// The k-d tree over all rows.
    pub index: f64,
    /// Shifts and their outer products per row.
    pub moments: f64,
}

/// Where the time of one field went, for benchmarks. `*_seconds` are wall-clock; `*_cpu` are
/// summed over the worker threads (their sum over stages ≈ threads × the stage's wall time).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FieldTimings {
    /// Stage 1: N(u) of every point.
    pub neighbourhoods_seconds: f64,
    /// Stage 2 (DR): f̂_a at the neighbours, grouping included.
    pub outcome_cache_seconds: f64,
    /// Stage 2 (DR): spatial grouping of the distinct neighbours.
    pub outcome_grouping_seconds: f64,
    /// Stage 2 (DR): (row, action) pairs whose f̂_a was computed.
    pub outcome_pairs: usize,
    /// Stage 2 (DR): pairs that needed their own k-d tree query (the group's candidates did
    /// not provably hold their k_reg nearest).
    pub outcome_fallbacks: usize,
    /// Stage 3: propensities, ε-balls and the estimates of every (point, action).
    pub point_estimates_seconds: f64,
    /// Stage 3: the propensity ê within N(u).
    pub propensity_cpu: f64,
    /// Stage 3: the ε-ball tests per action (IPW, DR; Regression's ride on its own queries).
    pub epsilon_ball_cpu: f64,
    /// Stage 3: the per-action estimators (Regression: its k_reg queries).
    pub action_estimates_cpu: f64,
    /// μ, σ unpacking and the PSD projection.
    pub psd_seconds: f64,
}

/// Nanosecond accumulators behind the `*_cpu` fields of [`FieldTimings`].
#[derive(Default)]
struct CpuClock {
    propensity: AtomicU64,
    epsilon_ball: AtomicU64,
    action_estimates: AtomicU64,
}

impl CpuClock {
    fn add(slot: &AtomicU64, since: Instant) -> Instant {
        let now = Instant::now();
        slot.fetch_add((now - since).as_nanos() as u64, Ordering::Relaxed);
        now
    }

    fn seconds(slot: &AtomicU64) -> f64 {
        slot.load(Ordering::Relaxed) as f64 * 1e-9
    }
}

/// Moments of the state shift for many points × all actions, with diagnostics (docs/design.md §3).
pub struct MomentEstimator {
    data: Arc<Dataset>,
    settings: ValidEstimatorSettings,
    metric: Metric,
    index: SpatialIndex,
    regression: RegressionModel,
    /// Per row: Δs then the upper triangle of ΔsΔsᵀ, row by row.
    moments: Vec<f64>,
    covariates: Vec<f64>,
    cov_dims: usize,
    cov_period: Vec<f64>,
    state_index: OnceLock<Result<SpatialIndex, EstimateError>>,
    build_timings: BuildTimings,
}

impl std::fmt::Debug for MomentEstimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MomentEstimator")
            .field("transitions", &self.data.len)
            .field("settings", &self.settings)
            .field("metric", &self.metric)
            .finish()
    }
}

/// The estimated probability of a failure transition per (point, action) (docs/design.md §3.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailureField {
    /// `points × actions`, in [0, 1]; NaN where the estimate is undefined (as μ is there).
    pub probability: Vec<f64>,
    /// Standard errors of the unclipped estimates, `points × actions` (NaN where none, §3.5).
    pub se: Vec<f64>,
    /// Pairs whose estimate left [0, 1] and was clipped.
    pub clipped: usize,
    /// Failure transitions in the dataset.
    pub transitions: usize,
}

/// Per-point outcome estimates before they become a field: `points × actions × p`, and the
/// standard errors of their first `se_len` components, `points × actions × se_len`.
struct Estimates {
    values: Vec<f64>,
    se: Vec<f64>,
    diagnostics: Vec<Diagnostics>,
    timings: FieldTimings,
}

/// The DR outcome-model cache: `slot_of[row]` (u32::MAX = not a neighbour of any point) and
/// `values[(slot·A + a)·p ..]` = f̂_a at that row (NaN when a has no data).
#[derive(Default)]
struct OutcomeCache {
    slot_of: Vec<u32>,
    values: Vec<f64>,
}

/// Per-thread buffers of one group of the DR cache.
#[derive(Default)]
struct GroupBuffers {
    scratch: GroupScratch,
    centre: Vec<f64>,
    targets: Vec<f64>,
}

/// Reorder `rows` into spatially tight runs of at most `max` rows by median splits on the
/// widest coordinate (in the index's home coordinates), and return each run's end.
fn spatial_groups(index: &SpatialIndex, rows: &mut [u32], max: usize) -> Vec<usize> {
    let dims = index.point(0).len();
    let mut ends = Vec::with_capacity(2 * rows.len() / max.max(1) + 1);
    // Left halves are popped first, so the runs come out in order.
    let mut stack = vec![(0, rows.len())];
    while let Some((lo, hi)) = stack.pop() {
        if hi - lo <= max.max(1) {
            if hi > lo {
                ends.push(hi);
            }
            continue;
        }
        let run = &mut rows[lo..hi];
        let mut widest = (0, f64::NEG_INFINITY);
        for m in 0..dims {
            let (mn, mx) = run
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &r| {
                    let x = index.point(r)[m];
                    (a.min(x), b.max(x))
                });
            if mx - mn > widest.1 {
                widest = (m, mx - mn);
            }
        }
        let m = widest.0;
        let mid = run.len() / 2;
        run.select_nth_unstable_by(mid, |&a, &b| {
            index.point(a)[m].total_cmp(&index.point(b)[m])
        });
        stack.push((lo + mid, hi));
        stack.push((lo, lo + mid));
    }
    ends
}

/// Per-thread buffers for one point's work, sized once per thread.
struct Scratch {
    query: QueryScratch,
    reg_nbrs: Vec<Neighbour>,
    acts: Vec<u32>,
    e: Vec<f64>,
    clipped: Vec<bool>,
    numer: Vec<f64>,
    denom: Vec<f64>,
    z: Vec<f64>,
    y: Vec<f64>,
    fhat: Vec<f64>,
    /// Per action: at least n_min rows with it within ε (§4.5).
    known: Vec<bool>,
}

impl Scratch {
    fn new(k: usize, p: usize, cov_dims: usize, actions: usize) -> Self {
        Self {
            query: QueryScratch::default(),
            reg_nbrs: Vec::new(),
            acts: vec![0; k],
            e: vec![0.0; k],
            clipped: vec![false; k],
            numer: vec![0.0; k],
            denom: vec![0.0; k],
            z: vec![0.0; k * cov_dims],
            y: vec![0.0; k * p],
            fhat: vec![0.0; k * p],
            known: vec![false; actions],
        }
    }
}

/// Progress across the stages of one batch, reported as a fraction in [0, 1].
struct Progress<'a> {
    report: &'a (dyn Fn(f64) + Sync),
    done: AtomicUsize,
    total: usize,
}

impl Progress<'_> {
    fn add(&self, units: usize) {
        let done = self.done.fetch_add(units, Ordering::Relaxed) + units;
        (self.report)((done as f64 / self.total.max(1) as f64).min(1.0));
    }
}

fn packed_len(d: usize) -> usize {
    d + d * (d + 1) / 2
}

impl MomentEstimator {
    /// Compute the shifts, the metric and the spatial indices for `data`.
    pub fn new(
        data: Arc<Dataset>,
        settings: ValidEstimatorSettings,
    ) -> Result<Self, EstimateError> {
        let got: Vec<String> = data
            .schema
            .state
            .iter()
            .map(|d| d.name.clone())
            .chain(data.schema.features.iter().map(|f| f.name.clone()))
            .collect();
        if got != settings.u_names() {
            return Err(EstimateError::SchemaMismatch {
                expected: settings.u_names().to_vec(),
                got,
            });
        }
        let s = settings.settings();
        if s.k > data.len {
            return Err(EstimateError::TooFewTransitions {
                k: s.k,
                n: data.len,
            });
        }
        if s.propensity == PropensitySource::Logged && data.propensity.is_none() {
            return Err(EstimateError::NoLoggedPropensity);
        }
        let t_coords = Instant::now();
        let metric = Metric::new(&data, &settings);
        let q = metric.dims();
        let ds = data.state_dim();
        let mut coords = vec![0.0; data.len * q];
        coords
            .par_chunks_mut(q)
            .enumerate()
            .for_each(|(i, out)| metric.project_parts(data.state_row(i), data.feature_row(i), out));
        let t_reg = Instant::now();
        let regression = RegressionModel::build(
            &coords,
            q,
            metric.periods(),
            &data.action,
            data.schema.action_count(),
            s.k_reg,
        )?;
        let cov: Vec<usize> = (0..q)
            .filter(|&m| s.propensity_on == PropensityOn::StateFeature || !metric.is_state(m))
            .collect();
        let h = s.bandwidth;
        let mut covariates = Vec::with_capacity(data.len * cov.len());
        for row in coords.chunks_exact(q) {
            covariates.extend(cov.iter().map(|&m| row[m] / h));
        }
        let cov_period = cov.iter().map(|&m| metric.periods()[m] / h).collect();
        let t_index = Instant::now();
        let index = SpatialIndex::build(coords, q, metric.periods().to_vec())?;
        let t_moments = Instant::now();
        let shifts = dataset_shifts(&data, settings.frame());
        let p = packed_len(ds);
        let mut moments = vec![0.0; data.len * p];
        for (row, ds_i) in moments.chunks_exact_mut(p).zip(shifts.chunks_exact(ds)) {
            row[..ds].copy_from_slice(ds_i);
            let mut o = ds;
            for a in 0..ds {
                for b in a..ds {
                    row[o] = ds_i[a] * ds_i[b];
                    o += 1;
                }
            }
        }
        let build_timings = BuildTimings {
            coords: (t_reg - t_coords).as_secs_f64(),
            regression_index: (t_index - t_reg).as_secs_f64(),
            index: (t_moments - t_index).as_secs_f64(),
            moments: t_moments.elapsed().as_secs_f64(),
        };
        Ok(Self {
            data,
            settings,
            metric,
            index,
            regression,
            moments,
            cov_dims: cov.len(),
            covariates,
            cov_period,
            state_index: OnceLock::new(),
            build_timings,
        })
    }

    /// Where the time of [`Self::new`] went.
    pub fn build_timings(&self) -> BuildTimings {
        self.build_timings
    }

    /// The frame of the moments (§3.1).
    pub fn frame(&self) -> ShiftFrame {
        self.settings.frame()
    }

    /// The validated settings.
    pub fn settings(&self) -> &ValidEstimatorSettings {
        &self.settings
    }

    /// The scaled metric (§3.2).
    pub fn metric(&self) -> &Metric {
        &self.metric
    }

    /// The dataset.
    pub fn dataset(&self) -> &Arc<Dataset> {
        &self.data
    }

    /// N(u) of each point (s, c): the `k` nearest transitions as (row, scaled distance),
    /// nearest first (§3.2). The rows behind every estimate at that point.
    pub fn neighbourhoods(
        &self,
        points: &QueryPoints,
    ) -> Result<Vec<Vec<(usize, f64)>>, EstimateError> {
        let q = self.project_points(points)?;
        let mut scratch = QueryScratch::default();
        let mut nbrs = Vec::new();
        Ok(q.chunks_exact(self.metric.dims())
            .map(|u| {
                self.index
                    .knn(u, self.settings.settings().k, &mut scratch, &mut nbrs);
                nbrs.iter()
                    .map(|nb| (nb.item as usize, nb.dist2.sqrt()))
                    .collect()
            })
            .collect())
    }

    /// Check row-major points `(s, c)` against this estimator's dataset (docs/design.md §2).
    pub fn query_points(&self, values: &[f64]) -> Result<QueryPoints, PointError> {
        QueryPoints::from_flat(
            values.to_vec(),
            self.data.state_dim(),
            self.data.feature_dim(),
        )
    }

    /// The moment field at `points` (each (s, c)), in `self.frame()`.
    pub fn field(&self, points: &QueryPoints) -> Result<MomentField, EstimateError> {
        self.field_with(points, &|_| {}, CancelFlag::never())
    }

    /// [`Self::field`] with a progress callback (fraction done) and a cancel flag.
    pub fn field_with(
        &self,
        points: &QueryPoints,
        progress: &(dyn Fn(f64) + Sync),
        cancel: &CancelFlag,
    ) -> Result<MomentField, EstimateError> {
        Ok(self.field_timed(points, progress, cancel)?.0)
    }

    /// [`Self::field_with`], also reporting where the time went.
    pub fn field_timed(
        &self,
        points: &QueryPoints,
        progress: &(dyn Fn(f64) + Sync),
        cancel: &CancelFlag,
    ) -> Result<(MomentField, FieldTimings), EstimateError> {
        let d = self.data.state_dim();
        let p = packed_len(d);
        let est = self.estimate(points, &self.moments, p, d, progress, cancel)?;
        let a_count = self.data.schema.action_count();
        let n = est.diagnostics.len() / a_count.max(1);
        let t_psd = Instant::now();
        let mut field = MomentField::new(n, a_count, d, self.frame());
        field.diagnostics = est.diagnostics;
        field.mu_se = est.se;
        field
            .mu
            .par_chunks_mut(d)
            .zip(field.sigma.par_chunks_mut(d * d))
            .zip(field.diagnostics.par_iter_mut())
            .zip(est.values.par_chunks(p))
            .for_each_init(
                || vec![0.0; d * d],
                |chol, (((mu, sigma), diag), v)| {
                    if !diag.defined {
                        return;
                    }
                    mu.copy_from_slice(&v[..d]);
                    let mut o = d;
                    for a in 0..d {
                        for b in a..d {
                            sigma[a * d + b] = v[o];
                            sigma[b * d + a] = v[o];
                            o += 1;
                        }
                    }
                    diag.psd_projected = project_psd(sigma, d, chol);
                },
            );
        let timings = FieldTimings {
            psd_seconds: t_psd.elapsed().as_secs_f64(),
            ..est.timings
        };
        Ok((field, timings))
    }

    /// The logged reward estimated like μ (same estimator, weights and neighbourhoods):
    /// `points × actions`, NaN where undefined.
    pub fn reward_field(&self, points: &QueryPoints) -> Result<Vec<f64>, EstimateError> {
        let reward = self
            .data
            .reward
            .as_deref()
            .ok_or(EstimateError::NoLoggedReward)?;
        let est = self.estimate(points, reward, 1, 1, &|_| {}, CancelFlag::never())?;
        Ok(est.values)
    }

    /// The probability that a transition fails (docs/design.md §3.6): the failure indicator
    /// estimated like μ, with the same estimator, weights, neighbourhoods and standard errors,
    /// then clipped to [0, 1] (DR and Horvitz–Thompson can leave it).
    pub fn failure_field(&self, points: &QueryPoints) -> Result<FailureField, EstimateError> {
        let failed = self
            .data
            .failure_indicator()
            .ok_or(EstimateError::NoFailures)?;
        let est = self.estimate(points, &failed, 1, 1, &|_| {}, CancelFlag::never())?;
        let mut clipped = 0;
        let probability = est
            .values
            .into_iter()
            .map(|p| {
                if p.is_nan() {
                    return p;
                }
                let c = p.clamp(0.0, 1.0);
                clipped += usize::from(c != p);
                c
            })
            .collect();
        Ok(FailureField {
            probability,
            se: est.se,
            clipped,
            transitions: self.data.failure_count(),
        })
    }

    /// Kernel-weighted mean feature of the `k` data nearest to each state, by the state part of
    /// the metric (docs/design.md §4.1 `from_data`): `states.len()/state_dim × feature_dim`.
    ///
    /// Weights are `exp(−½ (d² − d²_min)/h²)`: the Gaussian kernel of bandwidth h, shifted by the
    /// nearest distance so that a state far from all data still gets its nearest data's feature
    /// instead of 0/0.
    pub fn mean_feature_near(&self, states: &[f64]) -> Result<Vec<f64>, EstimateError> {
        let ds = self.data.state_dim();
        let dc = self.data.feature_dim();
        // Whole states, each a valid query state: the same rule as a query point's state.
        let n = QueryPoints::from_parts(states, &[], ds, 0)?.len();
        if dc == 0 {
            return Ok(Vec::new());
        }
        let state_dims: Vec<usize> = (0..self.metric.dims())
            .filter(|&m| self.metric.is_state(m))
            .collect();
        let index = self
            .state_index
            .get_or_init(|| {
                if state_dims.is_empty() {
                    return Err(EstimateError::NoStateMetricDims);
                }
                let mut coords = Vec::with_capacity(self.data.len * state_dims.len());
                for i in 0..self.data.len {
                    let p = self.index.point(i as u32);
                    coords.extend(state_dims.iter().map(|&m| p[m]));
                }
                let period = state_dims
                    .iter()
                    .map(|&m| self.metric.periods()[m])
                    .collect();
                Ok(SpatialIndex::build(coords, state_dims.len(), period)?)
            })
            .as_ref()
            .map_err(Clone::clone)?;
        let k = self.settings.settings().k;
        let h2 = self.settings.settings().bandwidth.powi(2);
        let zero_c = vec![0.0; dc];
        let mut out = vec![0.0; n * dc];
        out.par_chunks_mut(dc)
            .zip(states.par_chunks(ds))
            .for_each_init(
                || {
                    (
                        QueryScratch::default(),
                        Vec::new(),
                        vec![0.0; self.metric.dims()],
                        Vec::new(),
                    )
                },
                |(qs, nbrs, full, q), (o, s)| {
                    self.metric.project_parts(s, &zero_c, full);
                    q.clear();
                    q.extend(state_dims.iter().map(|&m| full[m]));
                    index.knn(q, k, qs, nbrs);
                    let d2min = nbrs.first().map_or(0.0, |nb| nb.dist2);
                    let mut wsum = 0.0;
                    o.fill(0.0);
                    for nb in nbrs.iter() {
                        let w = (-0.5 * (nb.dist2 - d2min) / h2).exp();
                        wsum += w;
                        for (oj, &c) in o.iter_mut().zip(self.data.feature_row(nb.item as usize)) {
                            *oj += w * c;
                        }
                    }
                    o.iter_mut().for_each(|x| *x /= wsum);
                },
            );
        Ok(out)
    }

    /// Check the points' shape against the dataset and project them into the metric's
    /// coordinates; their values were checked when they were built.
    fn project_points(&self, points: &QueryPoints) -> Result<Vec<f64>, EstimateError> {
        let (state, feature) = (self.data.state_dim(), self.data.feature_dim());
        if (points.state_dim(), points.feature_dim()) != (state, feature) {
            return Err(EstimateError::PointsShape {
                got_state: points.state_dim(),
                got_feature: points.feature_dim(),
                state,
                feature,
            });
        }
        let q = self.metric.dims();
        let mut out = vec![0.0; points.len() * q];
        for (o, u) in out
            .chunks_exact_mut(q)
            .zip(points.as_flat().chunks_exact(points.row_len()))
        {
            self.metric.project(u, o);
        }
        Ok(out)
    }

    /// Estimate `outcomes` (`p` per dataset row) for every point × action with the configured
    /// estimator, and the standard errors of the first `se_len` ≥ 1 components: neighbourhoods,
    /// then (DR) the outcome-model cache, then the estimates.
    fn estimate(
        &self,
        points: &QueryPoints,
        outcomes: &[f64],
        p: usize,
        se_len: usize,
        report: &(dyn Fn(f64) + Sync),
        cancel: &CancelFlag,
    ) -> Result<Estimates, EstimateError> {
        let qpts = self.project_points(points)?;
        let q = self.metric.dims();
        let n_pts = qpts.len() / q;
        let s = self.settings.settings();
        let k = s.k;
        let a_count = self.data.schema.action_count();
        let mut timings = FieldTimings::default();

        // Stage 1: N(u) for every point; DR needs them all up front to find the distinct
        // neighbours whose f̂, ĝ it caches.
        let t_stage = Instant::now();
        let mut neigh = vec![0u32; n_pts * k];
        let mut radius = vec![0.0; n_pts];
        let is_dr = s.estimator == EstimatorKind::Dr;
        let progress = Progress {
            report,
            done: AtomicUsize::new(0),
            total: 3 * n_pts + if is_dr { n_pts * k / 4 } else { 0 },
        };
        neigh
            .par_chunks_mut(CHUNK * k)
            .zip(radius.par_chunks_mut(CHUNK))
            .enumerate()
            .try_for_each_init(
                || (QueryScratch::default(), Vec::with_capacity(2 * k)),
                |(qs, nbrs), (c, (nb_out, r_out))| {
                    if cancel.is_cancelled() {
                        return Err(EstimateError::Cancelled);
                    }
                    for (t, r) in r_out.iter_mut().enumerate() {
                        let u = c * CHUNK + t;
                        self.index.knn(&qpts[u * q..(u + 1) * q], k, qs, nbrs);
                        for (o, nb) in nb_out[t * k..(t + 1) * k].iter_mut().zip(nbrs.iter()) {
                            *o = nb.item;
                        }
                        *r = nbrs.last().map_or(0.0, |nb| nb.dist2.sqrt());
                    }
                    progress.add(r_out.len());
                    Ok(())
                },
            )?;
        timings.neighbourhoods_seconds = t_stage.elapsed().as_secs_f64();

        // Stage 2 (DR): f̂_a(u_i), ĝ_a(u_i) once per distinct neighbour i and action a.
        let t_stage = Instant::now();
        let cache = if is_dr {
            self.outcome_cache(&neigh, outcomes, p, &progress, cancel, &mut timings)?
        } else {
            OutcomeCache::default()
        };
        timings.outcome_cache_seconds = t_stage.elapsed().as_secs_f64();

        // Stage 3: propensities, ε-ball tests and the estimates, per point.
        let t_stage = Instant::now();
        let clock = CpuClock::default();
        let mut values = vec![f64::NAN; n_pts * a_count * p];
        let mut se = vec![f64::NAN; n_pts * a_count * se_len];
        let mut diagnostics = vec![Diagnostics::default(); n_pts * a_count];
        let eps2 = s.unknown_epsilon * s.unknown_epsilon;
        let logged = self.data.propensity.as_deref();
        values
            .par_chunks_mut(CHUNK * a_count * p)
            .zip(diagnostics.par_chunks_mut(CHUNK * a_count))
            .zip(se.par_chunks_mut(CHUNK * a_count * se_len))
            .enumerate()
            .try_for_each_init(
                || Scratch::new(k, p, self.cov_dims, a_count),
                |sc, (c, ((v_out, d_out), se_out))| {
                    if cancel.is_cancelled() {
                        return Err(EstimateError::Cancelled);
                    }
                    let pts_here = d_out.len() / a_count.max(1);
                    for t in 0..pts_here {
                        let u = c * CHUNK + t;
                        let rows = &neigh[u * k..(u + 1) * k];
                        let qu = &qpts[u * q..(u + 1) * q];
                        let se_here = &mut se_out[t * a_count * se_len..(t + 1) * a_count * se_len];
                        self.point_estimates(
                            qu,
                            rows,
                            radius[u],
                            outcomes,
                            (p, se_len),
                            (logged, eps2),
                            (&cache.slot_of, &cache.values),
                            sc,
                            &clock,
                            &mut v_out[t * a_count * p..(t + 1) * a_count * p],
                            se_here,
                            &mut d_out[t * a_count..(t + 1) * a_count],
                        );
                    }
                    progress.add(2 * pts_here);
                    Ok(())
                },
            )?;
        timings.point_estimates_seconds = t_stage.elapsed().as_secs_f64();
        timings.propensity_cpu = CpuClock::seconds(&clock.propensity);
        timings.epsilon_ball_cpu = CpuClock::seconds(&clock.epsilon_ball);
        timings.action_estimates_cpu = CpuClock::seconds(&clock.action_estimates);
        Ok(Estimates {
            values,
            se,
            diagnostics,
            timings,
        })
    }

    /// The DR outcome-model cache (§3.4): f̂_a at every (neighbour i, action a) with i in some
    /// N(u). Every action is needed at every neighbour: where a occurs in N(u) for the residual
    /// correction, where it does not for the fallback (the outcome-model term alone).
    ///
    /// The distinct neighbours are ordered into spatially tight groups, so that one k-d tree
    /// query per (group, action) supplies candidates for all of the group's rows
    /// ([`RegressionModel::predict_group`], exact). Groups own consecutive slots, which makes
    /// their cache rows disjoint slices to fill in parallel.
    fn outcome_cache(
        &self,
        neigh: &[u32],
        outcomes: &[f64],
        p: usize,
        progress: &Progress<'_>,
        cancel: &CancelFlag,
        timings: &mut FieldTimings,
    ) -> Result<OutcomeCache, EstimateError> {
        let t_group = Instant::now();
        let a_count = self.data.schema.action_count();
        let mut slot_of = vec![u32::MAX; self.data.len];
        let mut distinct: Vec<u32> = Vec::new();
        for &r in neigh {
            if slot_of[r as usize] == u32::MAX {
                slot_of[r as usize] = 0;
                distinct.push(r);
            }
        }
        let groups = spatial_groups(&self.index, &mut distinct, GROUP);
        for (slot, &r) in distinct.iter().enumerate() {
            slot_of[r as usize] = slot as u32;
        }
        timings.outcome_grouping_seconds = t_group.elapsed().as_secs_f64();

        let row_len = a_count * p;
        // Zeroed memory comes from the allocator untouched, so the groups' workers fault its
        // pages in, in parallel; a NaN fill here would write the whole cache (hundreds of MB
        // at the reference scale) on one thread first. Every entry is written below.
        let mut values = vec![0.0; distinct.len() * row_len];
        let mut chunks: Vec<(&[u32], &mut [f64])> = Vec::with_capacity(groups.len());
        let mut rest = values.as_mut_slice();
        let mut start = 0;
        for &end in &groups {
            let (head, tail) = rest.split_at_mut((end - start) * row_len);
            chunks.push((&distinct[start..end], head));
            rest = tail;
            start = end;
        }
        // Spread the cache stage's share of the progress over its groups.
        let per_row = (neigh.len() / 4) as f64 / distinct.len().max(1) as f64;
        let pairs = AtomicUsize::new(0);
        let fallbacks = AtomicUsize::new(0);
        let q = self.metric.dims();
        chunks.into_par_iter().try_for_each_init(
            GroupBuffers::default,
            |gb: &mut GroupBuffers, (rows, out)| {
                let GroupBuffers {
                    scratch: gs,
                    centre,
                    targets,
                } = gb;
                if cancel.is_cancelled() {
                    return Err(EstimateError::Cancelled);
                }
                centre.clear();
                centre.resize(q, 0.0);
                for &r in rows {
                    centre
                        .iter_mut()
                        .zip(self.index.point(r))
                        .for_each(|(c, &x)| *c += x);
                }
                let inv = 1.0 / rows.len() as f64;
                centre.iter_mut().for_each(|c| *c *= inv);
                targets.clear();
                for &r in rows {
                    targets.extend_from_slice(self.index.point(r));
                }
                let (mut n_pairs, mut n_fallbacks) = (0, 0);
                for a in 0..a_count {
                    // Every row needs every action: write in place, one cache row apart.
                    // An action without data is NaN.
                    if let Some(f) = self.regression.predict_group(
                        a,
                        centre,
                        targets,
                        outcomes,
                        p,
                        gs,
                        &mut out[a * p..],
                        row_len,
                    ) {
                        n_pairs += rows.len();
                        n_fallbacks += f;
                    } else {
                        for row in out.chunks_exact_mut(row_len) {
                            row[a * p..(a + 1) * p].fill(f64::NAN);
                        }
                    }
                }
                pairs.fetch_add(n_pairs, Ordering::Relaxed);
                fallbacks.fetch_add(n_fallbacks, Ordering::Relaxed);
                progress.add((rows.len() as f64 * per_row).round() as usize);
                Ok(())
            },
        )?;
        timings.outcome_pairs = pairs.into_inner();
        timings.outcome_fallbacks = fallbacks.into_inner();
        Ok(OutcomeCache { slot_of, values })
    }

    /// All actions' estimates, standard errors (§3.5) and diagnostics at one point with
    /// neighbourhood `rows`.
    #[allow(clippy::too_many_arguments)]
    fn point_estimates(
        &self,
        qu: &[f64],
        rows: &[u32],
        radius: f64,
        outcomes: &[f64],
        (p, se_len): (usize, usize),
        (logged, eps2): (Option<&[f64]>, f64),
        (slot_of, cache): (&[u32], &[f64]),
        sc: &mut Scratch,
        clock: &CpuClock,
        v_out: &mut [f64],
        se_out: &mut [f64],
        d_out: &mut [Diagnostics],
    ) {
        let t0 = Instant::now();
        let s = self.settings.settings();
        let k = rows.len();
        let a_count = d_out.len();
        for (j, &r) in rows.iter().enumerate() {
            let r = r as usize;
            sc.acts[j] = self.data.action[r];
            sc.y[j * p..(j + 1) * p].copy_from_slice(&outcomes[r * p..(r + 1) * p]);
        }
        match (s.propensity, logged) {
            (PropensitySource::Logged, Some(b)) => {
                // §3.3: the logged b_i is exact; it is already in (0, 1] and is not clipped.
                for (j, &r) in rows.iter().enumerate() {
                    sc.e[j] = b[r as usize];
                    sc.clipped[j] = false;
                }
            }
            _ => {
                let cd = self.cov_dims;
                for (j, &r) in rows.iter().enumerate() {
                    let r = r as usize;
                    sc.z[j * cd..(j + 1) * cd]
                        .copy_from_slice(&self.covariates[r * cd..(r + 1) * cd]);
                }
                nadaraya_watson(
                    &sc.z[..k * cd],
                    cd,
                    &self.cov_period,
                    &sc.acts[..k],
                    s.clip,
                    &mut sc.numer,
                    &mut sc.denom,
                    &mut sc.e,
                    &mut sc.clipped,
                );
            }
        }
        let t1 = CpuClock::add(&clock.propensity, t0);
        // Regression decides the ε-ball test from its own k_reg queries below.
        if s.estimator != EstimatorKind::Regression {
            for (a, known) in sc.known.iter_mut().enumerate() {
                sc.reg_nbrs.clear();
                *known = self.regression.has_within(
                    qu,
                    a,
                    s.unknown_n_min,
                    eps2,
                    &mut sc.query,
                    &mut sc.reg_nbrs,
                );
            }
        }
        let t2 = CpuClock::add(&clock.epsilon_ball, t1);
        for (a, dg) in d_out.iter_mut().enumerate() {
            let a32 = a as u32;
            let stats = WeightStats::new(&sc.acts[..k], &sc.e[..k], &sc.clipped[..k], a32);
            let out = &mut v_out[a * p..(a + 1) * p];
            let se = &mut se_out[a * se_len..(a + 1) * se_len];
            let defined = match s.estimator {
                EstimatorKind::Regression => {
                    let defined = self.regression.predict(
                        qu,
                        a,
                        outcomes,
                        p,
                        &mut sc.query,
                        &mut sc.reg_nbrs,
                        out,
                    );
                    if defined && s.standard_errors {
                        self.regression.standard_error(
                            a,
                            &sc.reg_nbrs,
                            outcomes,
                            p,
                            &out[..se_len],
                            se,
                        );
                    }
                    // The k_reg nearest a-rows just found decide the ε-ball test too
                    // whenever n_min ≤ k_reg.
                    sc.known[a] = defined
                        && self.regression.has_within(
                            qu,
                            a,
                            s.unknown_n_min,
                            eps2,
                            &mut sc.query,
                            &mut sc.reg_nbrs,
                        );
                    defined
                }
                EstimatorKind::Ipw => {
                    let (y, acts, e) = (&sc.y[..k * p], &sc.acts[..k], &sc.e[..k]);
                    let defined = ipw_estimate(y, p, acts, e, &stats, a32, s.normalization, out);
                    if defined && s.standard_errors {
                        let mu = &out[..se_len];
                        ipw_standard_error(y, p, acts, e, &stats, a32, s.normalization, mu, se);
                    }
                    defined
                }
                EstimatorKind::Dr => {
                    for (j, &r) in rows.iter().enumerate() {
                        let slot = slot_of[r as usize] as usize;
                        let src = &cache[(slot * a_count + a) * p..(slot * a_count + a + 1) * p];
                        sc.fhat[j * p..(j + 1) * p].copy_from_slice(src);
                    }
                    let (y, fhat) = (&sc.y[..k * p], &sc.fhat[..k * p]);
                    let (acts, e, norm) = (&sc.acts[..k], &sc.e[..k], s.normalization);
                    let defined = dr_estimate(y, fhat, p, acts, e, &stats, a32, norm, out);
                    if defined && s.standard_errors {
                        let mu = &out[..se_len];
                        dr_standard_error(y, fhat, p, acts, e, &stats, a32, norm, mu, se);
                    }
                    defined
                }
            };
            *dg = Diagnostics {
                n_a: stats.n_a,
                ess: stats.ess(),
                e_min: stats.e_min,
                e_max: stats.e_max,
                n_clipped: stats.n_clipped,
                weight_ratio: stats.sum_w / k as f64,
                radius,
                psd_projected: false,
                unknown: !sc.known[a],
                defined,
                overlap: Overlap::classify(stats.n_a, stats.ess()),
                fallback: defined && s.estimator == EstimatorKind::Dr && stats.n_a == 0,
            };
        }
        CpuClock::add(&clock.action_estimates, t2);
    }
}
