//! `causalnav bench estimate`: wall time and peak memory of full moment fields per estimator
//! on synthetic confounded logs at the reference scale (docs/design.md §7, issue 2).
use crate::bench::{peak_rss_mib, reset_peak_rss};
use crate::estimate::synthetic::SyntheticSpec;
use crate::estimate::{
    BuildTimings, DataError, EstimateError, EstimatorKind, EstimatorSettings, FieldTimings,
    MomentEstimator, SettingsError,
};
use crate::CancelFlag;
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;
use thiserror::Error;

/// What to benchmark.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateBenchOptions {
    /// Transitions in the synthetic dataset.
    pub transitions: usize,
    /// Query points of the field.
    pub points: usize,
    /// Actions, laid out as a speeds × turn-rates grid.
    pub actions: usize,
    /// Neighbourhood size.
    pub k: usize,
    /// Regression neighbours per action.
    pub k_reg: usize,
    /// Estimators to time, in order.
    pub estimators: Vec<EstimatorKind>,
    /// u-dimensions excluded from the metric.
    pub exclude: Vec<String>,
    /// Seed of the data and the query points.
    pub seed: u64,
}

impl Default for EstimateBenchOptions {
    fn default() -> Self {
        Self {
            transitions: 200_000,
            points: 4096,
            actions: 25,
            k: 64,
            k_reg: 16,
            estimators: vec![
                EstimatorKind::Regression,
                EstimatorKind::Ipw,
                EstimatorKind::Dr,
            ],
            exclude: Vec::new(),
            seed: 7,
        }
    }
}

/// One estimator's figures.
#[derive(Debug, Clone, Serialize)]
pub struct EstimatorTiming {
    /// The estimator.
    pub estimator: EstimatorKind,
    /// `MomentEstimator::new`: shifts, metric, indices.
    pub build_seconds: f64,
    /// Where the build time went.
    pub build_stages: BuildTimings,
    /// One full field: μ, σ, μ's standard errors and diagnostics for every point × action.
    pub field_seconds: f64,
    /// The same field with `standard_errors: false`, timed in the same run (§3.5).
    pub field_seconds_without_se: f64,
    /// points × actions / field_seconds.
    pub point_actions_per_second: f64,
    /// Where the field time went.
    pub field_stages: FieldTimings,
    /// Peak RSS (MiB) during build + field, after a reset of the high-water mark when
    /// `peak_rss_reset` is true (otherwise the process peak so far).
    pub peak_rss_mib: Option<f64>,
    /// Whether the high-water mark could be reset before this estimator.
    pub peak_rss_reset: bool,
    /// Defined (point, action) pairs in the field.
    pub defined: usize,
}

/// The benchmark's JSON output.
#[derive(Debug, Clone, Serialize)]
pub struct EstimateBenchReport {
    /// Transitions.
    pub transitions: usize,
    /// Query points.
    pub points: usize,
    /// Actions.
    pub actions: usize,
    /// Neighbourhood size.
    pub k: usize,
    /// Regression neighbours per action.
    pub k_reg: usize,
    /// Excluded metric dimensions.
    pub exclude: Vec<String>,
    /// Rayon worker threads.
    pub threads: usize,
    /// Time to generate the synthetic dataset.
    pub generate_seconds: f64,
    /// Peak RSS (MiB) after generating the data.
    pub data_rss_mib: Option<f64>,
    /// Per estimator.
    pub results: Vec<EstimatorTiming>,
}

/// The benchmark could not run.
#[derive(Debug, Error)]
pub enum EstimateBenchError {
    /// `actions` must be at least 1.
    #[error("bench: `actions` must be at least 1")]
    NoActions,
    /// Generating the data failed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The settings were rejected.
    #[error(transparent)]
    Settings(#[from] SettingsError),
    /// Estimation failed.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
}

/// Split `a` actions into a speeds × turn-rates grid with as square a shape as divides `a`.
fn action_grid(a: usize) -> (Vec<f64>, Vec<f64>) {
    let mut nw = (a as f64).sqrt().floor() as usize;
    while nw > 1 && !a.is_multiple_of(nw) {
        nw -= 1;
    }
    let nw = nw.max(1);
    let ns = a / nw;
    let lin = |n: usize, lo: f64, hi: f64| -> Vec<f64> {
        if n == 1 {
            vec![0.5 * (lo + hi)]
        } else {
            (0..n)
                .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
                .collect()
        }
    };
    (lin(ns, 0.5, 2.5), lin(nw, -1.0, 1.0))
}

/// Run the benchmark.
pub fn run(opts: &EstimateBenchOptions) -> Result<EstimateBenchReport, EstimateBenchError> {
    if opts.actions == 0 {
        return Err(EstimateBenchError::NoActions);
    }
    let (speeds, turn_rates) = action_grid(opts.actions);
    let spec = SyntheticSpec {
        transitions: opts.transitions,
        speeds,
        turn_rates,
        ..SyntheticSpec::reference(opts.seed)
    };
    let t0 = Instant::now();
    let synth = spec.generate()?;
    let generate_seconds = t0.elapsed().as_secs_f64();
    let model = synth.model.clone();
    let data = Arc::new(synth.dataset);
    let points = model.query_points(opts.points, 1.0, opts.seed ^ 0x9e37);
    let data_rss_mib = peak_rss_mib();
    let mut results = Vec::new();
    for &kind in &opts.estimators {
        let settings = EstimatorSettings {
            estimator: kind,
            k: opts.k,
            k_reg: opts.k_reg,
            exclude: opts.exclude.clone(),
            ..EstimatorSettings::default()
        }
        .validate(&data.schema)?;
        let peak_rss_reset = reset_peak_rss();
        let t = Instant::now();
        let est = MomentEstimator::new(Arc::clone(&data), settings)?;
        let build_seconds = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (field, field_stages) = est.field_timed(&points, &|_| {}, CancelFlag::never())?;
        let field_seconds = t.elapsed().as_secs_f64();
        let without_se = EstimatorSettings {
            standard_errors: false,
            ..est.settings().settings().clone()
        }
        .validate(&data.schema)?;
        let est_no_se = MomentEstimator::new(Arc::clone(&data), without_se)?;
        let t = Instant::now();
        est_no_se.field(&points)?;
        let field_seconds_without_se = t.elapsed().as_secs_f64();
        let pairs = (field.points * field.actions) as f64;
        results.push(EstimatorTiming {
            estimator: kind,
            build_seconds,
            build_stages: est.build_timings(),
            field_seconds,
            field_seconds_without_se,
            point_actions_per_second: pairs / field_seconds,
            field_stages,
            peak_rss_mib: peak_rss_mib(),
            peak_rss_reset,
            defined: field.diagnostics.iter().filter(|d| d.defined).count(),
        });
    }
    Ok(EstimateBenchReport {
        transitions: opts.transitions,
        points: opts.points,
        actions: opts.actions,
        k: opts.k,
        k_reg: opts.k_reg,
        exclude: opts.exclude.clone(),
        threads: rayon::current_num_threads(),
        generate_seconds,
        data_rss_mib,
        results,
    })
}
