//! `POST /v1/datasets/{id}/moments`: synchronous moment estimation for a bounded batch of points
//! (docs/design.md §5.1), with every §3.4 diagnostic per point and action.
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use axum::extract::{Path, State};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use uuid::Uuid;

use super::core::AppCore;
use super::error::ApiError;
use super::rest::ApiJson;
use causalnav_core::estimate::{
    Diagnostics, EstimateError, EstimatorSettings, MomentEstimator, SettingsError, ShiftFrame,
};

/// Body of the moments request.
#[derive(Debug, Deserialize, ToSchema)]
pub struct MomentsRequest {
    /// Estimator settings (docs/design.md §3); defaults apply to missing fields.
    #[serde(default)]
    #[schema(value_type = Object)]
    pub estimator: EstimatorSettings,
    /// Query points, each `(s, c)`: the state then the feature.
    pub points: Vec<Vec<f64>>,
}

/// μ, σ and diagnostics of one action at one point.
#[derive(Debug, Serialize, ToSchema)]
pub struct ActionMoments {
    /// The action's name.
    pub action: String,
    /// First moment of the shift (`null` entries where undefined).
    pub mu: Vec<f64>,
    /// Raw second moment `E[Δs Δsᵀ]`, row-major d×d.
    pub sigma: Vec<f64>,
    /// The §3.4 diagnostics.
    #[schema(value_type = Object)]
    pub diagnostics: Diagnostics,
}

/// The estimate at one point.
#[derive(Debug, Serialize, ToSchema)]
pub struct PointMoments {
    /// The query point.
    pub point: Vec<f64>,
    /// Per action, in action order.
    pub actions: Vec<ActionMoments>,
}

/// Reply of the moments request.
#[derive(Debug, Serialize, ToSchema)]
pub struct MomentsReply {
    /// The dataset.
    pub dataset: String,
    /// Transitions the estimate used.
    pub transitions: u64,
    /// The frame of μ and σ.
    #[schema(value_type = String)]
    pub frame: ShiftFrame,
    /// Per point.
    pub points: Vec<PointMoments>,
}

impl From<SettingsError> for ApiError {
    fn from(e: SettingsError) -> Self {
        ApiError::BadRequest {
            field: "estimator".into(),
            reason: e.to_string(),
        }
    }
}

impl From<EstimateError> for ApiError {
    fn from(e: EstimateError) -> Self {
        let reason = e.to_string();
        match e {
            EstimateError::PointsShape { .. } | EstimateError::NonFinitePoint { .. } => {
                ApiError::BadRequest {
                    field: "points".into(),
                    reason,
                }
            }
            EstimateError::SchemaMismatch { .. }
            | EstimateError::TooFewTransitions { .. }
            | EstimateError::NoLoggedPropensity
            | EstimateError::NoLoggedReward
            | EstimateError::NoStateMetricDims => ApiError::Estimation { reason },
            EstimateError::Index(_) => ApiError::Internal { reason },
            EstimateError::Cancelled => ApiError::Unavailable { reason },
        }
    }
}

/// Built estimators kept for repeated requests: building one (shifts, indices, propensities) costs
/// far more than answering a batch. Keyed by dataset, its row count (uploads change it) and the
/// settings.
#[derive(Default)]
pub struct EstimatorCache {
    entries: Mutex<VecDeque<(EstimatorKey, Arc<MomentEstimator>)>>,
}

/// Dataset id, its row count, and the estimator settings as JSON.
pub type EstimatorKey = (Uuid, u64, String);

/// Estimators kept at once; each holds a dataset in memory.
const CACHED_ESTIMATORS: usize = 4;

impl EstimatorCache {
    /// The cached estimator for `key`.
    pub fn get(&self, key: &EstimatorKey) -> Option<Arc<MomentEstimator>> {
        let entries = self.entries.lock().unwrap_or_else(|p| p.into_inner());
        entries
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, e)| e.clone())
    }

    /// Keep `est` under `key`, forgetting the oldest entry when full.
    pub fn put(&self, key: EstimatorKey, est: Arc<MomentEstimator>) {
        let mut entries = self.entries.lock().unwrap_or_else(|p| p.into_inner());
        entries.retain(|(k, _)| *k != key);
        if entries.len() >= CACHED_ESTIMATORS {
            entries.pop_front();
        }
        entries.push_back((key, est));
    }
}

/// Estimate μ, σ and the diagnostics now, for a bounded batch of points.
#[utoipa::path(post, path = "/v1/datasets/{id}/moments", tag = "datasets",
    params(("id" = String, Path, description = "dataset id")),
    request_body = MomentsRequest,
    responses((status = 200, body = MomentsReply), (status = 400, description = "invalid settings or points"),
              (status = 404, description = "no such dataset"),
              (status = 413, description = "more points than --max-moment-points"),
              (status = 422, description = "the dataset cannot support this estimate")),
    security(("bearer" = ["admin"])))]
pub async fn estimate_moments(
    State(core): State<AppCore>,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<MomentsRequest>,
) -> Result<Json<MomentsReply>, ApiError> {
    let id = AppCore::parse_id("id", &id)?;
    let limit = core.limits().max_moment_points;
    if req.points.len() > limit {
        return Err(ApiError::TooManyItems {
            field: "points",
            got: req.points.len(),
            limit,
        });
    }
    if req.points.is_empty() {
        return Err(ApiError::BadRequest {
            field: "points".into(),
            reason: "give at least one point".into(),
        });
    }
    let info = core.store().get_dataset(id).await?;
    let row = info.schema.state_dim() + info.schema.feature_dim();
    if let Some((i, p)) = req.points.iter().enumerate().find(|(_, p)| p.len() != row) {
        return Err(ApiError::BadRequest {
            field: format!("points[{i}]"),
            reason: format!(
                "{} values; each point is the state then the feature, {row} values",
                p.len()
            ),
        });
    }
    let valid = req.estimator.validate(&info.schema)?;
    let key = (
        id,
        info.rows,
        serde_json::to_string(&req.estimator).unwrap_or_default(),
    );
    let estimator = match core.estimators().get(&key) {
        Some(e) => e,
        None => {
            let data = Arc::new(core.store().load_dataset(id).await?);
            let e = tokio::task::spawn_blocking(move || MomentEstimator::new(data, valid))
                .await
                .map_err(|e| ApiError::Internal {
                    reason: format!("estimator worker: {e}"),
                })??;
            let e = Arc::new(e);
            core.estimators().put(key, e.clone());
            e
        }
    };
    let flat: Vec<f64> = req.points.iter().flatten().copied().collect();
    let est = estimator.clone();
    let field = tokio::task::spawn_blocking(move || est.field(&flat))
        .await
        .map_err(|e| ApiError::Internal {
            reason: format!("estimator worker: {e}"),
        })??;
    let points = req
        .points
        .into_iter()
        .enumerate()
        .map(|(p, point)| PointMoments {
            point,
            actions: info
                .schema
                .actions
                .iter()
                .enumerate()
                .map(|(a, spec)| ActionMoments {
                    action: spec.name.clone(),
                    mu: field.mu(p, a).to_vec(),
                    sigma: field.sigma(p, a).to_vec(),
                    diagnostics: *field.diagnostics(p, a),
                })
                .collect(),
        })
        .collect();
    Ok(Json(MomentsReply {
        dataset: id.to_string(),
        transitions: info.rows,
        frame: field.frame,
        points,
    }))
}
