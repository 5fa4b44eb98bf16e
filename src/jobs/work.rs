//! The numerical step of a job, behind one trait so the runner's queue, lease, progress and
//! cancellation mechanics do not depend on how the work is done.
use super::spec::{EstimateJob, JobSpec, PlanJob};
use causalnav_core::estimate::{Dataset, EstimateError, MomentEstimator, MomentField};
use causalnav_core::pipeline::{
    learn_and_plan, map_support, plan_estimator, support_field, PipelineError, Stage,
};
use causalnav_core::plan::{Policy, Termination};
use causalnav_core::terrain::ElevationMap;
use causalnav_core::{CancelFlag, QueryPoints};
use std::sync::Arc;
use thiserror::Error;
use uuid::Uuid;

/// Reports `(stage, whole-job fraction in [0, 1])`; cheap to call often (the runner throttles
/// what reaches the store).
pub type ProgressFn<'a> = &'a (dyn Fn(&str, f64) + Sync);

/// What a job's work produced.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkArtifact {
    /// A policy to publish under the spec's `publish_as`.
    Policy {
        /// `Policy::to_bytes()`.
        blob: Vec<u8>,
        /// The settings shown with the version.
        settings: serde_json::Value,
    },
    /// A moment field to store.
    MomentField {
        /// The query points, row-major `(s, c)`.
        points: Vec<f64>,
        /// The estimator settings used.
        settings: serde_json::Value,
        /// The field (boxed: it is large next to the other variant).
        field: Box<MomentField>,
    },
}

/// A job's result: a JSON summary for `GET /jobs/{id}` and the artifact to store with it.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkOutput {
    /// Summary shown to the user (iterations, termination, diagnostics counts, …).
    pub result: serde_json::Value,
    /// What to store in the same transaction that marks the job succeeded.
    pub artifact: WorkArtifact,
}

/// Why the work did not produce an output.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum WorkError {
    /// The cancel flag was seen; the runner decides whether that means cancelled or handed back.
    #[error("cancelled")]
    Cancelled,
    /// The settings are invalid for this dataset (a user error, shown as the job's error).
    #[error("invalid settings: {0}")]
    Settings(String),
    /// Estimation or planning failed.
    #[error("{0}")]
    Failed(String),
}

/// The job's numerical step. `run` is called on a blocking thread (`spawn_blocking`), must check
/// `cancel` regularly, and reports progress through `progress`.
pub trait JobWork: Send + Sync + 'static {
    /// Do the job's work on its dataset; `map` is the dataset's pinned elevation map when its
    /// schema derives features from one (docs/design.md §2.2).
    fn run(
        &self,
        job: Uuid,
        spec: &JobSpec,
        data: Arc<Dataset>,
        map: Option<Arc<ElevationMap>>,
        progress: ProgressFn<'_>,
        cancel: &CancelFlag,
    ) -> Result<WorkOutput, WorkError>;
}

/// What a plan learned about failures (docs/design.md §3.6): the failure transitions in the
/// data, the failure column's value, and per action the largest per-step failure probability
/// over the supporting states; `null` when the data marks none.
fn failure_summary(data: &Dataset, policy: &Policy) -> serde_json::Value {
    let transitions = data.failure_count();
    if transitions == 0 {
        return serde_json::Value::Null;
    }
    let max_per_action: Vec<f64> = (0..policy.actions().len())
        .map(|a| {
            (0..policy.len())
                .filter_map(|i| policy.failure_probability(i, a))
                .fold(0.0, f64::max)
        })
        .collect();
    serde_json::json!({
        "transitions": transitions,
        "value": policy.failure_value(),
        "max_probability_per_action": max_per_action,
    })
}

/// Share of a plan job's progress given to estimation; planning takes the rest. Estimation
/// at N supporting states and the N×N solves take comparable time at the reference scale (§7).
const ESTIMATION_SHARE: f64 = 0.5;

/// The production work: estimation and planning through `pipeline` (docs/design.md §3–§4), the same
/// path the REST moments endpoint and the experiments use.
#[derive(Debug, Clone, Copy, Default)]
pub struct PipelineWork;

impl PipelineWork {
    /// The production work as the runner takes it.
    pub fn shared() -> Arc<dyn JobWork> {
        Arc::new(PipelineWork)
    }

    fn plan(
        &self,
        job: &PlanJob,
        data: Arc<Dataset>,
        map: Option<&ElevationMap>,
        progress: ProgressFn<'_>,
        cancel: &CancelFlag,
    ) -> Result<WorkOutput, WorkError> {
        let report = |stage: Stage, f: f64| {
            let whole = match stage {
                Stage::Estimating => ESTIMATION_SHARE * f,
                Stage::Planning => ESTIMATION_SHARE + (1.0 - ESTIMATION_SHARE) * f,
            };
            progress(stage.as_str(), whole);
        };
        let (planner, feature) =
            map_support(&data, &job.planner, &job.feature, map).map_err(pipeline_error)?;
        let outcome = learn_and_plan(
            data.clone(),
            &job.estimator,
            &planner,
            &feature,
            None,
            &report,
            cancel,
        )
        .map_err(pipeline_error)?;
        if outcome.termination == Termination::Cancelled {
            return Err(WorkError::Cancelled);
        }
        let changed: Vec<usize> = outcome.reports.iter().map(|r| r.changed).collect();
        let residual = outcome.reports.last().map(|r| r.residual);
        let iterations = outcome.reports.len();
        let result = serde_json::json!({
            "evaluation": outcome.policy.evaluation(),
            "termination": outcome.termination,
            // Converged with accepted evaluations (docs/design.md §4.10); a plan that did not
            // still publishes its policy, and says so here and in `detail`.
            "converged": outcome.termination.converged(),
            "detail": outcome.termination.detail(iterations),
            "iterations": iterations,
            "changed_per_iteration": changed,
            // Every iteration's report (changes, residual, value range, step, solver work and
            // times), which the dashboard plots (docs/design.md §5.5).
            "history": outcome.reports,
            // Evaluations outside the attainable value bounds, rejected by the planner (§4.4).
            "rejected_evaluations": outcome.reports.iter().filter(|r| !r.in_bounds).count(),
            // One step's displacement in lengthscales: the §4.3 expansion's premise (≪ 1).
            "step_over_lengthscale": outcome.step_scale,
            "value_range_per_iteration": outcome
                .reports
                .iter()
                .map(|r| [r.value_range.0, r.value_range.1])
                .collect::<Vec<_>>(),
            "final_residual": residual,
            "halted_states": outcome.reports.last().map(|r| r.halted),
            // The share of supporting states the policy sends to HALT (§4.5).
            "halted_share": outcome
                .reports
                .last()
                .map(|r| r.halted as f64 / outcome.policy.len().max(1) as f64),
            "solver_iterations_per_evaluation": outcome
                .reports
                .iter()
                .map(|r| r.solver_iterations)
                .collect::<Vec<_>>(),
            // The chain's hold, out-of-support mass, sparsity and value bounds (§4.8).
            "chain": outcome.chain,
            // Per action, how much of the support the data covers (docs/design.md §3.4).
            "overlap": outcome.overlap,
            "precision": outcome.precision,
            "transitions": data.len,
            // The learned failure probability the chain sent to its failure column (§3.6, §4.8).
            "failure": failure_summary(&data, &outcome.policy),
        });
        // The map version the features came from, pinned by the dataset (§2.2, §5.1f), and
        // the support bounds the map cut them to.
        let settings = serde_json::json!({
            "estimator": job.estimator,
            "planner": job.planner,
            "feature": job.feature,
            "map": data.schema.map,
            "support_bounds": planner.support.bounds,
        });
        Ok(WorkOutput {
            result,
            artifact: WorkArtifact::Policy {
                blob: outcome.policy.to_bytes(),
                settings,
            },
        })
    }

    fn estimate(
        &self,
        job: &EstimateJob,
        data: Arc<Dataset>,
        map: Option<&ElevationMap>,
        progress: ProgressFn<'_>,
        cancel: &CancelFlag,
    ) -> Result<WorkOutput, WorkError> {
        let report = |f: f64| progress(Stage::Estimating.as_str(), f);
        let (points, field) = match &job.points {
            Some(rows) => {
                // The planner's supporting states fix a default pessimism ε (§4.5).
                let valid = plan_estimator(&data, &job.estimator, &job.planner, None)
                    .map_err(pipeline_error)?
                    .validate(&data.schema)
                    .map_err(|e| WorkError::Settings(e.to_string()))?;
                let estimator =
                    MomentEstimator::new(data.clone(), valid).map_err(estimate_error)?;
                let points = QueryPoints::from_rows(rows, data.state_dim(), data.feature_dim())
                    .map_err(|e| WorkError::Settings(e.to_string()))?;
                let field = estimator
                    .field_with(&points, &report, cancel)
                    .map_err(estimate_error)?;
                (points.into_flat(), field)
            }
            None => {
                let staged = |_: Stage, f: f64| report(f);
                let (planner, feature) =
                    map_support(&data, &job.planner, &job.feature, map).map_err(pipeline_error)?;
                let sf = support_field(
                    data.clone(),
                    &job.estimator,
                    &planner,
                    &feature,
                    &staged,
                    cancel,
                )
                .map_err(pipeline_error)?;
                // The supporting states and their features, as the estimator saw them.
                let points = QueryPoints::from_parts(
                    &sf.support,
                    &sf.support_feature,
                    data.state_dim(),
                    data.feature_dim(),
                )
                .map_err(|e| WorkError::Failed(e.to_string()))?;
                (points.into_flat(), sf.moments)
            }
        };
        let count = |f: fn(&causalnav_core::estimate::Diagnostics) -> bool| {
            field.diagnostics.iter().filter(|d| f(d)).count()
        };
        let result = serde_json::json!({
            "points": field.points,
            "actions": field.actions,
            "frame": field.frame,
            "undefined": count(|d| !d.defined),
            "unknown": count(|d| d.unknown),
            "psd_projected": count(|d| d.psd_projected),
            "overlap": field.overlap(),
            "precision": field.precision(),
            "transitions": data.len,
        });
        let settings = serde_json::json!({
            "estimator": job.estimator,
            "planner": job.planner,
            "feature": job.feature,
        });
        Ok(WorkOutput {
            result,
            artifact: WorkArtifact::MomentField {
                points,
                settings,
                field: Box::new(field),
            },
        })
    }
}

impl JobWork for PipelineWork {
    fn run(
        &self,
        _job: Uuid,
        spec: &JobSpec,
        data: Arc<Dataset>,
        map: Option<Arc<ElevationMap>>,
        progress: ProgressFn<'_>,
        cancel: &CancelFlag,
    ) -> Result<WorkOutput, WorkError> {
        let map = map.as_deref();
        match spec {
            JobSpec::Plan(p) => self.plan(p, data, map, progress, cancel),
            JobSpec::Estimate(e) => self.estimate(e, data, map, progress, cancel),
        }
    }
}

fn estimate_error(e: EstimateError) -> WorkError {
    match e {
        EstimateError::Cancelled => WorkError::Cancelled,
        other => WorkError::Failed(format!("estimation: {other}")),
    }
}

fn pipeline_error(e: PipelineError) -> WorkError {
    match e {
        PipelineError::Estimate(EstimateError::Cancelled) => WorkError::Cancelled,
        PipelineError::Settings(s) => WorkError::Settings(s.to_string()),
        // The user's settings leave ε to a default this problem cannot give.
        e @ (PipelineError::DefaultEpsilon { .. } | PipelineError::MapFeature(_)) => {
            WorkError::Settings(e.to_string())
        }
        other => WorkError::Failed(other.to_string()),
    }
}
