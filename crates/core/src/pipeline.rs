//! The glue from a dataset to a policy (docs/design.md §3–§4): supporting states → their features →
//! the moment field at `(s_i, c_i)` → policy iteration. Jobs, the REST moments endpoint and the
//! experiments all call this, so that every path plans the same way.
use crate::cancel::CancelFlag;
use crate::estimate::metric::Metric;
use crate::estimate::{
    Dataset, EstimateError, EstimatorSettings, FailureField, MomentEstimator, MomentField,
    SettingsError,
};
use crate::plan::{
    data_supporting_states, support_bounds, support_spacing, supporting_states, IterationReport,
    PlanError, PlanOutcome, PlanProblem, PlannerSettings, PolicyIteration, RewardSpec,
    SupportLayout, SupportSpec,
};
use crate::points::{check_vector, PointError, QueryPoints};
use crate::terrain::{DerivedFeatures, ElevationMap};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use thiserror::Error;

/// Where the feature at each supporting state comes from (docs/design.md §4.1).
/// `from_data` has braces so that unknown fields beside its tag are refused (see
/// [`RewardSpec`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SupportFeature {
    /// One context vector for every supporting state (e.g. mass = 20).
    Constant {
        /// The feature vector, one value per feature dimension.
        value: Vec<f64>,
    },
    /// The kernel-weighted mean feature of the nearest data.
    FromData {},
    /// The map-derived features from the dataset's map at each supporting state's pose, and
    /// one constant `value` for each logged feature (docs/design.md §2.2, §4.1).
    Map {
        /// One value per logged (not map-derived) feature, in order; empty when every
        /// feature comes from the map.
        #[serde(default)]
        value: Vec<f64>,
    },
    /// Given by the caller per supporting state, row-major N × dc (library use: terrain maps).
    #[serde(skip)]
    Given(Vec<f64>),
}

impl Default for SupportFeature {
    fn default() -> Self {
        Self::FromData {}
    }
}

/// The stage a pipeline run is in, for job progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Building indices and estimating the moment field.
    Estimating,
    /// Policy iteration.
    Planning,
}

impl Stage {
    /// The name stored in a job row.
    pub fn as_str(self) -> &'static str {
        match self {
            Stage::Estimating => "estimating",
            Stage::Planning => "planning",
        }
    }
}

/// A pipeline run failed.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// The estimator settings break a rule.
    #[error("estimator settings: {0}")]
    Settings(#[from] SettingsError),
    /// Estimation failed.
    #[error("estimation: {0}")]
    Estimate(#[from] EstimateError),
    /// Planning failed.
    #[error("planning: {0}")]
    Plan(#[from] PlanError),
    /// The given feature, or a supporting state with it, is not a valid query point.
    #[error("support: {0}")]
    Points(#[from] PointError),
    /// `feature: {kind: "map"}` without the map, or on a schema that derives nothing from one.
    #[error("feature: {0}")]
    MapFeature(String),
    /// The default pessimism ε (one support spacing in the estimator's units) is degenerate.
    #[error(
        "pessimism: the default `epsilon`, one support spacing {spacing:?} in the estimator's \
         scaled units, is {value}; give `pessimism.epsilon`"
    )]
    DefaultEpsilon {
        /// The support spacing per state dimension.
        spacing: Vec<f64>,
        /// The ε it gives.
        value: f64,
    },
}

/// The supporting states and the moment field estimated at them.
#[derive(Debug, Clone)]
pub struct SupportField {
    /// Supporting states, row-major N × ds.
    pub support: Vec<f64>,
    /// Feature per supporting state, row-major N × dc.
    pub support_feature: Vec<f64>,
    /// The moment field at `(s_i, c_i)`.
    pub moments: MomentField,
    /// Logged reward N × A when the planner's reward is `logged`.
    pub logged_reward: Option<Vec<f64>>,
    /// The failure probability at the supporting states, when the data marks failures (§3.6).
    pub failure: Option<FailureField>,
}

/// Per state dimension `[min, max]` over the dataset's states (docs/design.md §4.1 data bounds).
pub fn data_bounds(data: &Dataset) -> Vec<[f64; 2]> {
    let d = data.state_dim();
    let mut b = vec![[f64::INFINITY, f64::NEG_INFINITY]; d];
    for row in data.state.chunks_exact(d) {
        for (bj, &x) in b.iter_mut().zip(row) {
            bj[0] = bj[0].min(x);
            bj[1] = bj[1].max(x);
        }
    }
    b
}

/// The supporting states of `spec` for `data` (docs/design.md §4.1): a grid or Halton set over
/// the data bounds, or the `data` layout over the logged states.
pub fn support_states(data: &Dataset, spec: &SupportSpec) -> Result<Vec<f64>, PlanError> {
    let bounds = data_bounds(data);
    let angle = data.schema.angle_mask();
    match spec.layout {
        SupportLayout::Data => data_supporting_states(spec, &bounds, &angle, &data.state),
        _ => supporting_states(spec, &bounds, &angle),
    }
}

/// Estimator settings with the pessimism rule's ε (when it gives one) and n_min copied in, so
/// the `unknown` flags the planner reads are the ones its pessimism names (§4.5). A rule that
/// leaves ε to its default is resolved against the supporting states by [`plan_estimator`].
pub fn effective_estimator(est: &EstimatorSettings, plan: &PlannerSettings) -> EstimatorSettings {
    let mut e = est.clone();
    if let Some(p) = &plan.pessimism {
        if let Some(eps) = p.epsilon {
            e.unknown_epsilon = eps;
        }
        e.unknown_n_min = p.n_min;
    }
    e
}

/// [`effective_estimator`] with a default ε resolved: one support spacing of the plan's
/// supporting states (`support`, or laid out here when `None`) in the estimator's scaled
/// u-space, `‖h_k / scale_k‖` over the state dimensions of the metric (docs/design.md §4.5).
pub fn plan_estimator(
    data: &Dataset,
    est: &EstimatorSettings,
    plan: &PlannerSettings,
    support: Option<&[f64]>,
) -> Result<EstimatorSettings, PipelineError> {
    let mut e = effective_estimator(est, plan);
    if plan.pessimism.as_ref().is_some_and(|p| p.epsilon.is_none()) {
        let metric = Metric::new(data, &e.validate(&data.schema)?);
        let d = data.state_dim();
        let laid_out;
        let support = match support {
            Some(s) => s,
            None => {
                laid_out = support_states(data, &plan.support)?;
                &laid_out
            }
        };
        let angle = data.schema.angle_mask();
        let h = support_spacing(support, d, &angle, plan.chain.spacing.as_deref());
        let eps = metric
            .included()
            .iter()
            .filter(|&&j| j < d)
            .map(|&j| (h[j] / metric.scales()[j]).powi(2))
            .sum::<f64>()
            .sqrt();
        if !(eps.is_finite() && eps > 0.0) {
            return Err(PipelineError::DefaultEpsilon {
                spacing: h,
                value: eps,
            });
        }
        e.unknown_epsilon = eps;
    }
    Ok(e)
}

/// Supporting states, their features and the moment field there.
pub fn support_field(
    data: Arc<Dataset>,
    est: &EstimatorSettings,
    plan: &PlannerSettings,
    feature: &SupportFeature,
    progress: &(dyn Fn(Stage, f64) + Sync),
    cancel: &CancelFlag,
) -> Result<SupportField, PipelineError> {
    plan.validate().map_err(PlanError::from)?;
    let schema = data.schema.clone();
    let support = support_states(&data, &plan.support)?;
    let valid = plan_estimator(&data, est, plan, Some(&support))?.validate(&schema)?;
    let estimator = MomentEstimator::new(data.clone(), valid)?;
    let ds = schema.state_dim();
    let dc = schema.feature_dim();
    let n = support.len() / ds;
    let support_feature = match feature {
        SupportFeature::Constant { value } => {
            check_vector("feature.value", value, dc)?;
            value.iter().copied().cycle().take(n * dc).collect()
        }
        SupportFeature::FromData {} => estimator.mean_feature_near(&support)?,
        SupportFeature::Given(v) => v.clone(),
        SupportFeature::Map { .. } => {
            return Err(PipelineError::MapFeature(
                "`map` features need the map: resolve them with `map_support` first".into(),
            ))
        }
    };
    let points = QueryPoints::from_parts(&support, &support_feature, ds, dc)?;
    let report = |f: f64| progress(Stage::Estimating, f);
    let moments = estimator.field_with(&points, &report, cancel)?;
    let logged_reward = match plan.reward {
        RewardSpec::Logged {} => Some(estimator.reward_field(&points)?),
        _ => None,
    };
    let failure = if data.failure_count() > 0 {
        Some(estimator.failure_field(&points)?)
    } else {
        None
    };
    Ok(SupportField {
        support,
        support_feature,
        moments,
        logged_reward,
        failure,
    })
}

/// `feature: {kind: "map", value}` made concrete (docs/design.md §2.2, §4.1): the planner
/// settings with the support kept on the map, and the features at each of its supporting
/// states, the derived ones from `map` at the state's pose and the logged ones from `value`.
/// Without explicit `support.bounds`, the default bounds (the data's, widened by the margin)
/// are cut to the map's extent in x and y, since no feature exists beyond it; explicit bounds
/// are kept, and a supporting state they put off the map is an error that names it. Any other
/// feature source is returned unchanged with the settings as given.
pub fn map_support(
    data: &Dataset,
    plan: &PlannerSettings,
    feature: &SupportFeature,
    map: Option<&ElevationMap>,
) -> Result<(PlannerSettings, SupportFeature), PipelineError> {
    let SupportFeature::Map { value } = feature else {
        return Ok((plan.clone(), feature.clone()));
    };
    let schema = &data.schema;
    let derived = DerivedFeatures::of(schema).ok_or_else(|| {
        PipelineError::MapFeature(
            "`kind: map` needs a dataset whose schema derives features from a map".into(),
        )
    })?;
    let map = map.ok_or_else(|| PipelineError::MapFeature("the map was not loaded".into()))?;
    check_vector("feature.value", value, derived.logged_dim())?;
    plan.validate().map_err(PlanError::from)?;
    let mut plan = plan.clone();
    if plan.support.bounds.is_none() {
        let mut bounds = support_bounds(&plan.support, &data_bounds(data), &schema.angle_mask())?;
        let [x_min, x_max, y_min, y_max] = map.geometry().extent();
        if let Some(p) = schema.pose_index() {
            bounds[p.x] = [bounds[p.x][0].max(x_min), bounds[p.x][1].min(x_max)];
            bounds[p.y] = [bounds[p.y][0].max(y_min), bounds[p.y][1].min(y_max)];
        }
        plan.support.bounds = Some(bounds);
    }
    let support = support_states(data, &plan.support)?;
    let ds = schema.state_dim();
    let mut out = Vec::with_capacity(support.len() / ds.max(1) * derived.full_dim());
    for (i, s) in support.chunks_exact(ds).enumerate() {
        let row = derived.complete(map, s, value).map_err(|e| {
            PipelineError::MapFeature(format!(
                "supporting state {i} {s:?}: {e}; keep `support.bounds` inside the map"
            ))
        })?;
        out.extend_from_slice(&row);
    }
    Ok((plan, SupportFeature::Given(out)))
}

/// The planning problem for a dataset's schema and an estimated support field.
pub fn problem_for(
    data: &Dataset,
    field: SupportField,
    terminal: Option<Vec<Option<f64>>>,
) -> PlanProblem {
    let schema = &data.schema;
    let n = field.support.len() / schema.state_dim().max(1);
    PlanProblem {
        state_names: schema.state.iter().map(|d| d.name.clone()).collect(),
        angle: schema.angle_mask(),
        pose: schema.pose_index(),
        feature_names: schema.features.iter().map(|f| f.name.clone()).collect(),
        actions: schema.actions.clone(),
        action_params: schema.action_params.clone(),
        support: field.support,
        support_feature: field.support_feature,
        moments: field.moments,
        logged_reward: field.logged_reward,
        failure: field.failure.map(|f| f.probability),
        terminal: terminal.unwrap_or_else(|| vec![None; n]),
        initial_policy: None,
    }
}

/// Learn the moment field from `data` and plan a policy on it (docs/design.md §3–§4).
pub fn learn_and_plan(
    data: Arc<Dataset>,
    est: &EstimatorSettings,
    plan: &PlannerSettings,
    feature: &SupportFeature,
    terminal: Option<Vec<Option<f64>>>,
    progress: &(dyn Fn(Stage, f64) + Sync),
    cancel: &CancelFlag,
) -> Result<PlanOutcome, PipelineError> {
    let valid = plan.validate().map_err(PlanError::from)?;
    let field = support_field(data.clone(), est, plan, feature, progress, cancel)?;
    let problem = problem_for(&data, field, terminal);
    let max = plan.max_iterations.max(1) as f64;
    let mut observer = |r: &IterationReport| {
        progress(Stage::Planning, ((r.iteration as f64) / max).min(1.0));
    };
    Ok(PolicyIteration::run(
        &problem,
        &valid,
        &mut observer,
        cancel,
    )?)
}
