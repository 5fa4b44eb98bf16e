//! `/v1/policies`: list, show, and the REST form of `GetAction`.
use serde_json::Value;

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::{query_of, slice_request, ApiJson};
use crate::api::ApiError;
use crate::service::{rfc3339, Service};
use crate::service::{ActionOutcome, PolicyRef, PolicySlice};
use crate::store::{PolicyVersion, PolicyVersionInfo};

/// A policy version as listed.
#[derive(Debug, Serialize, ToSchema)]
pub struct PolicyVersionView {
    /// The name.
    pub name: String,
    /// The version.
    #[schema(value_type = u32)]
    pub version: PolicyVersion,
    /// The dataset it was learned from.
    pub dataset: String,
    /// The job that produced it.
    pub job: Option<String>,
    /// Publication time, RFC 3339.
    pub created_at: String,
    /// Bytes of the encoded policy.
    pub size_bytes: u64,
    /// The name currently points at this version.
    pub current: bool,
    /// Estimator and planner settings.
    #[schema(value_type = Object)]
    pub settings: Value,
}

impl From<PolicyVersionInfo> for PolicyVersionView {
    fn from(p: PolicyVersionInfo) -> Self {
        Self {
            name: p.name,
            version: p.version,
            dataset: p.dataset.to_string(),
            job: p.job.map(|j| j.to_string()),
            created_at: rfc3339(p.created_ms),
            size_bytes: p.size_bytes,
            current: p.current,
            settings: p.settings,
        }
    }
}

/// `GET /v1/policies/{name}`: the current version, its settings, and the version history.
#[derive(Debug, Serialize, ToSchema)]
pub struct PolicyView {
    /// The current version.
    pub current: PolicyVersionView,
    /// Every version, oldest first.
    pub versions: Vec<PolicyVersionView>,
}

/// Body of `POST /v1/policies/{name}/action`, the REST form of `GetAction`.
#[derive(Debug, Deserialize, ToSchema)]
pub struct ActionQuery {
    /// The state.
    pub state: Vec<f64>,
    /// The feature (empty when the schema has none).
    #[serde(default)]
    pub feature: Vec<f64>,
    /// Pin a version instead of the current one.
    #[serde(default)]
    pub version: Option<u64>,
}

/// List policies (each name's current version).
#[utoipa::path(get, path = "/v1/policies", tag = "policies",
    responses((status = 200, body = Vec<PolicyVersionView>)), security(("bearer" = ["admin"])))]
pub async fn list_policies(
    State(service): State<Service>,
) -> Result<Json<Vec<PolicyVersionView>>, ApiError> {
    let list = service.list_policies().await?;
    Ok(Json(list.into_iter().map(Into::into).collect()))
}

/// Show a policy's current version, its settings and its versions.
#[utoipa::path(get, path = "/v1/policies/{name}", tag = "policies",
    params(("name" = String, Path, description = "policy name")),
    responses((status = 200, body = PolicyView), (status = 404, description = "no such policy")),
    security(("bearer" = ["admin"])))]
pub async fn get_policy(
    State(service): State<Service>,
    Path(name): Path<String>,
) -> Result<Json<PolicyView>, ApiError> {
    let (current, versions) = service.policy_versions(&name).await?;
    Ok(Json(PolicyView {
        current: current.into(),
        versions: versions.into_iter().map(Into::into).collect(),
    }))
}

/// The REST form of `GetAction`: the policy's action at one state.
#[utoipa::path(post, path = "/v1/policies/{name}/action", tag = "policies",
    params(("name" = String, Path, description = "policy name, or name@version")),
    request_body = ActionQuery,
    responses((status = 200, body = ActionOutcome),
              (status = 400, description = "invalid query: wrong dimension, non-finite or beyond ±1e12"),
              (status = 404, description = "no such policy"),
              (status = 422, description = "no finite answer at this state")),
    security(("bearer" = ["robot"])))]
pub async fn policy_action(
    State(service): State<Service>,
    Path(name): Path<String>,
    ApiJson(q): ApiJson<ActionQuery>,
) -> Result<Json<ActionOutcome>, ApiError> {
    let mut r = PolicyRef::parse(&name, "name")?;
    if q.version.is_some() {
        r.version = q.version;
    }
    let out = service.answer(&r, &q.state, &q.feature).await?;
    service
        .metrics()
        .actions_answered
        .with_label_values(&["rest"])
        .inc();
    Ok(Json(out))
}

/// `GET /v1/policies/{name}/slice` query.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct SliceQuery {
    /// Slice this version instead of the current one.
    pub version: Option<u64>,
    /// State dimension along x (default 0).
    pub x: Option<usize>,
    /// State dimension along y (default 1).
    pub y: Option<usize>,
    /// Cells per side, 2 to 64 (default 64).
    #[param(minimum = 2, maximum = 64)]
    pub grid: Option<usize>,
    /// A full `(s, c)` point, comma-separated, fixing the dimensions not shown (default: the
    /// midpoint of the support, and its mean feature).
    #[param(pattern = r"^[^,]+(,[^,]+)*$")]
    pub at: Option<String>,
}

/// The policy's value and chosen action on a grid over two state dimensions of its support, with
/// the cells outside the support or without a finite answer marked (docs/design.md §5.5).
#[utoipa::path(get, path = "/v1/policies/{name}/slice", tag = "policies",
    params(("name" = String, Path, description = "policy name, or name@version"), SliceQuery),
    responses((status = 200, body = PolicySlice), (status = 404, description = "no such policy")),
    security(("bearer" = ["admin"])))]
pub async fn policy_slice(
    State(service): State<Service>,
    Path(name): Path<String>,
    query: Result<Query<SliceQuery>, QueryRejection>,
) -> Result<Json<PolicySlice>, ApiError> {
    let q = query_of(query)?;
    let mut r = PolicyRef::parse(&name, "name")?;
    if q.version.is_some() {
        r.version = q.version;
    }
    let req = slice_request(q.x, q.y, q.grid, q.at.as_deref(), 64)?;
    Ok(Json(service.policy_slice(&r, &req).await?))
}
