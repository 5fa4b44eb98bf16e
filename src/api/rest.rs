//! The REST front end, JSON under `/v1` (docs/design.md §5.1): thin axum handlers over [`AppCore`].
use std::collections::BTreeMap;

use axum::extract::rejection::{JsonRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, FromRequest, Path, Query, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::{IntoParams, ToSchema};

use super::auth::{require_scope, RouteAuth, Scope, TokenSet};
use super::core::{rfc3339, AppCore};
use super::error::ApiError;
use super::metrics::track_http;
use super::moments::estimate_moments;
use super::policy::{ActionOutcome, PolicyRef};
use super::upload::upload_transitions;
use crate::jobs::JobSpec;
use crate::store::{DatasetInfo, JobRecord, JobStatus, PolicyVersion, PolicyVersionInfo};
use causalnav_core::estimate::Schema;

/// Body of `POST /v1/datasets`: a name and the schema of docs/design.md §5.1a.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(try_from = "serde_json::Map<String, serde_json::Value>")]
pub struct CreateDataset {
    /// A human name, e.g. `track-logs`.
    pub name: String,
    /// State dimensions, features, action parameters, actions and the optional pose.
    #[schema(value_type = Object)]
    pub schema: Schema,
}

/// The name is taken out and the rest read as a `Schema`, whose unknown fields are errors
/// (`#[serde(flatten)]` would accept any, so a misspelt `feature` made a feature-less dataset).
impl TryFrom<serde_json::Map<String, serde_json::Value>> for CreateDataset {
    type Error = String;
    fn try_from(mut body: serde_json::Map<String, serde_json::Value>) -> Result<Self, String> {
        let name = match body.remove("name") {
            Some(serde_json::Value::String(n)) => n,
            Some(_) => return Err("`name` must be a string".into()),
            None => return Err("missing field `name`".into()),
        };
        let schema =
            serde_json::from_value(serde_json::Value::Object(body)).map_err(|e| e.to_string())?;
        Ok(Self { name, schema })
    }
}

/// One action's transition count.
#[derive(Debug, Serialize, ToSchema)]
pub struct ActionCount {
    /// The action's name.
    pub action: String,
    /// Transitions with that action.
    pub count: u64,
}

/// A dataset as `GET /v1/datasets/{id}` shows it.
#[derive(Debug, Serialize, ToSchema)]
pub struct DatasetView {
    /// The dataset id.
    pub id: String,
    /// Its name.
    pub name: String,
    /// Its schema.
    #[schema(value_type = Object)]
    pub schema: Schema,
    /// Creation time, RFC 3339.
    pub created_at: String,
    /// Transitions stored.
    pub count: u64,
    /// Transitions per action.
    pub counts_per_action: Vec<ActionCount>,
    /// Rows with a logged propensity.
    pub propensity_rows: u64,
    /// Rows with a logged reward.
    pub reward_rows: u64,
    /// `[min, max]` per state dimension, by name.
    pub state_bounds: BTreeMap<String, [f64; 2]>,
    /// `[min, max]` per feature dimension, by name.
    pub feature_bounds: BTreeMap<String, [f64; 2]>,
    /// Bytes of stored transitions.
    pub size_bytes: u64,
}

impl From<DatasetInfo> for DatasetView {
    fn from(d: DatasetInfo) -> Self {
        let counts_per_action = d
            .schema
            .actions
            .iter()
            .zip(d.action_counts.iter().copied().chain(std::iter::repeat(0)))
            .map(|(a, count)| ActionCount {
                action: a.name.clone(),
                count,
            })
            .collect();
        let state_bounds = d
            .schema
            .state
            .iter()
            .zip(&d.bounds.state)
            .map(|(s, b)| (s.name.clone(), *b))
            .collect();
        let feature_bounds = d
            .schema
            .features
            .iter()
            .zip(&d.bounds.feature)
            .map(|(f, b)| (f.name.clone(), *b))
            .collect();
        Self {
            id: d.id.to_string(),
            name: d.name,
            created_at: rfc3339(d.created_ms),
            count: d.rows,
            counts_per_action,
            propensity_rows: d.propensity_rows,
            reward_rows: d.reward_rows,
            state_bounds,
            feature_bounds,
            size_bytes: d.size_bytes,
            schema: d.schema,
        }
    }
}

/// Body of `POST /v1/jobs` (docs/design.md §5.1), for the OpenAPI document; the handler parses it as
/// `jobs::JobSpec`, which rejects unknown fields.
#[derive(Debug, Deserialize, ToSchema)]
pub struct CreateJob {
    /// `estimate` or `plan`.
    #[schema(example = "plan")]
    pub kind: String,
    /// The dataset id.
    pub dataset: String,
    /// Estimator settings (docs/design.md §3); defaults apply to missing fields.
    #[schema(value_type = Object)]
    pub estimator: Option<Value>,
    /// Planner settings (docs/design.md §4); defaults apply to missing fields.
    #[schema(value_type = Object)]
    pub planner: Option<Value>,
    /// The policy name a plan job publishes under (`[A-Za-z0-9._-]`, at most 128 bytes).
    pub publish_as: Option<String>,
    /// The feature at the supporting states: `"from_data"` (default) or `{"constant": [..]}`.
    #[schema(value_type = Object)]
    pub feature: Option<Value>,
    /// Estimate jobs only: the query points, each `(s, c)`.
    pub points: Option<Vec<Vec<f64>>>,
}

/// A job as `GET /v1/jobs/{id}` shows it.
#[derive(Debug, Serialize, ToSchema)]
pub struct JobView {
    /// The job id.
    pub id: String,
    /// `estimate` or `plan`.
    pub kind: String,
    /// The dataset it reads.
    pub dataset: String,
    /// `queued`, `running`, `succeeded`, `failed` or `cancelled`.
    pub status: String,
    /// Progress in [0, 1].
    pub progress: f64,
    /// The current stage.
    pub stage: String,
    /// Enqueue time, RFC 3339.
    pub created_at: String,
    /// First claim time.
    pub started_at: Option<String>,
    /// Time it reached a terminal status.
    pub finished_at: Option<String>,
    /// Run time in seconds so far (or in total, once finished).
    pub elapsed_seconds: Option<f64>,
    /// The error of a failed job.
    pub error: Option<String>,
    /// For a finished plan job, whether policy iteration converged, in a sentence (e.g. "policy
    /// iteration did not converge: stopped at max_iterations (20); …").
    pub detail: Option<String>,
    /// The result summary of a succeeded job.
    #[schema(value_type = Option<Object>)]
    pub result: Option<Value>,
    /// What the job stored (policy name and version, or moment field id).
    #[schema(value_type = Option<Object>)]
    pub artifact: Option<Value>,
    /// A cancel was requested.
    pub cancel_requested: bool,
    /// How many times a worker claimed it.
    pub attempts: u32,
    /// The spec as submitted.
    #[schema(value_type = Object)]
    pub spec: Value,
}

impl From<JobRecord> for JobView {
    fn from(j: JobRecord) -> Self {
        let end = j.finished_ms.unwrap_or_else(crate::store::now_ms);
        let elapsed_seconds = j.started_ms.map(|s| (end - s).max(0) as f64 / 1000.0);
        Self {
            id: j.id.to_string(),
            kind: j.kind.as_str().to_owned(),
            dataset: j.dataset.to_string(),
            status: j.status.as_str().to_owned(),
            progress: j.progress,
            stage: j.stage,
            created_at: rfc3339(j.created_ms),
            started_at: j.started_ms.map(rfc3339),
            finished_at: j.finished_ms.map(rfc3339),
            elapsed_seconds,
            error: j.error,
            detail: j
                .result
                .as_ref()
                .and_then(|r| r.get("detail"))
                .and_then(|d| d.as_str())
                .map(str::to_owned),
            result: j.result,
            artifact: j.artifact.and_then(|a| serde_json::to_value(a).ok()),
            cancel_requested: j.cancel_requested,
            attempts: j.attempts,
            spec: j.spec,
        }
    }
}

/// `GET /v1/jobs` filters.
#[derive(Debug, Deserialize, IntoParams)]
pub struct JobFilter {
    /// Only jobs in this status.
    pub status: Option<String>,
    /// At most this many (default 100, max 1000).
    pub limit: Option<u32>,
}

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

/// `GET /healthz` and `GET /readyz` replies.
#[derive(Debug, Serialize, ToSchema)]
pub struct HealthView {
    /// `ok` or `ready`.
    pub status: &'static str,
}

/// A JSON body extractor whose rejections (bad syntax, wrong types, missing content type) are
/// `ApiError`s, so they too get the §5.1 error body.
pub struct ApiJson<T>(pub T);

impl<S, T> FromRequest<S> for ApiJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        match Json::<T>::from_request(req, state).await {
            Ok(Json(v)) => Ok(ApiJson(v)),
            Err(JsonRejection::MissingJsonContentType(_)) => Err(ApiError::UnsupportedMediaType {
                content_type: "none or not application/json".into(),
            }),
            Err(rej) if rej.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                Err(ApiError::PayloadTooLarge {
                    limit_bytes: JSON_BODY_LIMIT as u64,
                })
            }
            Err(rej) => Err(ApiError::BadRequest {
                field: "body".into(),
                reason: rej.body_text(),
            }),
        }
    }
}

/// The largest JSON body (dataset schemas, job specs, queries); uploads have their own limit.
pub const JSON_BODY_LIMIT: usize = 16 << 20;

fn limit_of(filter: &JobFilter) -> u32 {
    filter.limit.unwrap_or(100).clamp(1, 1000)
}

/// Create a dataset from a schema.
#[utoipa::path(post, path = "/v1/datasets", request_body = CreateDataset, tag = "datasets",
    responses((status = 201, body = DatasetView), (status = 400, description = "invalid schema")),
    security(("bearer" = ["admin"])))]
pub async fn create_dataset(
    State(core): State<AppCore>,
    ApiJson(body): ApiJson<CreateDataset>,
) -> Result<(StatusCode, Json<DatasetView>), ApiError> {
    if body.name.trim().is_empty() {
        return Err(ApiError::BadRequest {
            field: "name".into(),
            reason: "must not be empty".into(),
        });
    }
    body.schema.validate()?;
    let info = core
        .store()
        .create_dataset(&body.name, &body.schema)
        .await?;
    Ok((StatusCode::CREATED, Json(info.into())))
}

/// List datasets.
#[utoipa::path(get, path = "/v1/datasets", tag = "datasets",
    responses((status = 200, body = Vec<DatasetView>)), security(("bearer" = ["admin"])))]
pub async fn list_datasets(
    State(core): State<AppCore>,
) -> Result<Json<Vec<DatasetView>>, ApiError> {
    let list = core.store().list_datasets().await?;
    Ok(Json(list.into_iter().map(Into::into).collect()))
}

/// Show one dataset: counts per action, bounds and size.
#[utoipa::path(get, path = "/v1/datasets/{id}", tag = "datasets",
    params(("id" = String, Path, description = "dataset id")),
    responses((status = 200, body = DatasetView), (status = 404, description = "no such dataset")),
    security(("bearer" = ["admin"])))]
pub async fn get_dataset(
    State(core): State<AppCore>,
    Path(id): Path<String>,
) -> Result<Json<DatasetView>, ApiError> {
    let id = AppCore::parse_id("id", &id)?;
    Ok(Json(core.store().get_dataset(id).await?.into()))
}

/// Enqueue an `estimate` or `plan` job.
#[utoipa::path(post, path = "/v1/jobs", request_body = CreateJob, tag = "jobs",
    responses((status = 202, body = JobView), (status = 400, description = "invalid job"),
              (status = 404, description = "no such dataset")),
    security(("bearer" = ["admin"])))]
pub async fn create_job(
    State(core): State<AppCore>,
    ApiJson(body): ApiJson<Value>,
) -> Result<(StatusCode, Json<JobView>), ApiError> {
    let spec = JobSpec::from_json(&body)?;
    let job = core.submit_job(&spec).await?;
    Ok((StatusCode::ACCEPTED, Json(job.into())))
}

/// List jobs, newest first.
#[utoipa::path(get, path = "/v1/jobs", tag = "jobs", params(JobFilter),
    responses((status = 200, body = Vec<JobView>)), security(("bearer" = ["admin"])))]
pub async fn list_jobs(
    State(core): State<AppCore>,
    filter: Result<Query<JobFilter>, QueryRejection>,
) -> Result<Json<Vec<JobView>>, ApiError> {
    let Query(filter) = filter.map_err(|rej| ApiError::BadRequest {
        field: "query".into(),
        reason: rej.body_text(),
    })?;
    let status = match &filter.status {
        Some(s) => Some(JobStatus::parse(s).ok_or_else(|| ApiError::BadRequest {
            field: "status".into(),
            reason: format!("`{s}` is not one of queued, running, succeeded, failed, cancelled"),
        })?),
        None => None,
    };
    let jobs = core.store().list_jobs(status, limit_of(&filter)).await?;
    Ok(Json(jobs.into_iter().map(Into::into).collect()))
}

/// Show one job: status, progress, stage, timings, error and results.
#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "job id")),
    responses((status = 200, body = JobView), (status = 404, description = "no such job")),
    security(("bearer" = ["admin"])))]
pub async fn get_job(
    State(core): State<AppCore>,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    let id = AppCore::parse_id("id", &id)?;
    Ok(Json(core.store().get_job(id).await?.into()))
}

/// Cancel a job: a queued one at once, a running one at its next checkpoint.
#[utoipa::path(post, path = "/v1/jobs/{id}/cancel", tag = "jobs",
    params(("id" = String, Path, description = "job id")),
    responses((status = 200, body = JobView), (status = 404, description = "no such job"),
              (status = 409, description = "the job already finished")),
    security(("bearer" = ["admin"])))]
pub async fn cancel_job(
    State(core): State<AppCore>,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    let id = AppCore::parse_id("id", &id)?;
    let job = core.store().request_cancel(id).await?;
    if matches!(job.status, JobStatus::Succeeded | JobStatus::Failed) {
        return Err(ApiError::Conflict {
            reason: format!("job {id} already {}", job.status.as_str()),
        });
    }
    Ok(Json(job.into()))
}

/// List policies (each name's current version).
#[utoipa::path(get, path = "/v1/policies", tag = "policies",
    responses((status = 200, body = Vec<PolicyVersionView>)), security(("bearer" = ["admin"])))]
pub async fn list_policies(
    State(core): State<AppCore>,
) -> Result<Json<Vec<PolicyVersionView>>, ApiError> {
    let list = core.store().list_policies().await?;
    Ok(Json(list.into_iter().map(Into::into).collect()))
}

/// Show a policy's current version, its settings and its versions.
#[utoipa::path(get, path = "/v1/policies/{name}", tag = "policies",
    params(("name" = String, Path, description = "policy name")),
    responses((status = 200, body = PolicyView), (status = 404, description = "no such policy")),
    security(("bearer" = ["admin"])))]
pub async fn get_policy(
    State(core): State<AppCore>,
    Path(name): Path<String>,
) -> Result<Json<PolicyView>, ApiError> {
    let current = core.store().get_policy(&name, None).await?;
    let versions = core.store().list_policy_versions(&name).await?;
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
    State(core): State<AppCore>,
    Path(name): Path<String>,
    ApiJson(q): ApiJson<ActionQuery>,
) -> Result<Json<ActionOutcome>, ApiError> {
    let mut r = PolicyRef::parse(&name, "name")?;
    if q.version.is_some() {
        r.version = q.version;
    }
    let policy = core.resolve(&r).await?;
    let out = policy.answer(&q.state, &q.feature)?;
    core.metrics()
        .actions_answered
        .with_label_values(&["rest"])
        .inc();
    Ok(Json(out))
}

/// Liveness: the process is up and serving HTTP.
#[utoipa::path(get, path = "/healthz", tag = "operations",
    responses((status = 200, body = HealthView)))]
pub async fn healthz() -> Json<HealthView> {
    Json(HealthView { status: "ok" })
}

/// Readiness: the store answers and every `--require-policy` is loaded.
#[utoipa::path(get, path = "/readyz", tag = "operations",
    responses((status = 200, body = HealthView), (status = 503, description = "not ready")))]
pub async fn readyz(State(core): State<AppCore>) -> Result<Json<HealthView>, ApiError> {
    core.ready().await?;
    Ok(Json(HealthView { status: "ready" }))
}

/// Prometheus metrics in the text exposition format.
#[utoipa::path(get, path = "/metrics", tag = "operations",
    responses((status = 200, content_type = "text/plain", body = String)))]
pub async fn metrics(State(core): State<AppCore>) -> Result<Response, ApiError> {
    let text = core.metrics().render().map_err(|e| ApiError::Internal {
        reason: e.to_string(),
    })?;
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text).into_response())
}

/// The OpenAPI document of this API, generated from the handlers.
#[utoipa::path(get, path = "/openapi.json", tag = "operations",
    responses((status = 200, content_type = "application/json", body = Object)))]
pub async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(super::openapi::document())
}

/// Any path no route matches, answered with the §5.1 error body rather than an empty 404.
async fn wrong_method(method: axum::http::Method) -> ApiError {
    ApiError::MethodNotAllowed {
        method: method.to_string(),
    }
}

async fn unknown_route() -> ApiError {
    ApiError::NotFound {
        kind: "route",
        id: "the requested path".into(),
    }
}

/// The whole REST router: admin routes, robot routes and open operational routes, with the auth
/// and metrics layers.
pub fn router(core: AppCore, tokens: TokenSet) -> Router {
    let admin = Router::new()
        .route("/v1/datasets", post(create_dataset).get(list_datasets))
        .route("/v1/datasets/{id}", get(get_dataset))
        // Uploads stream and enforce `--max-upload-bytes` themselves (413), so the JSON body
        // limit must not apply to them.
        .route(
            "/v1/datasets/{id}/transitions",
            post(upload_transitions).layer(DefaultBodyLimit::disable()),
        )
        .route("/v1/datasets/{id}/moments", post(estimate_moments))
        .route("/v1/jobs", post(create_job).get(list_jobs))
        .route("/v1/jobs/{id}", get(get_job))
        .route("/v1/jobs/{id}/cancel", post(cancel_job))
        .route("/v1/policies", get(list_policies))
        .route("/v1/policies/{name}", get(get_policy))
        .route_layer(middleware::from_fn_with_state(
            RouteAuth {
                tokens: tokens.clone(),
                needed: Scope::Admin,
            },
            require_scope,
        ));
    let robot = Router::new()
        .route("/v1/policies/{name}/action", post(policy_action))
        .route_layer(middleware::from_fn_with_state(
            RouteAuth {
                tokens,
                needed: Scope::Robot,
            },
            require_scope,
        ));
    let open = Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/openapi.json", get(openapi));
    Router::new()
        .merge(admin)
        .merge(robot)
        .merge(open)
        .fallback(unknown_route)
        .method_not_allowed_fallback(wrong_method)
        .layer(DefaultBodyLimit::max(JSON_BODY_LIMIT))
        .route_layer(middleware::from_fn_with_state(
            core.metrics().clone(),
            track_http,
        ))
        .with_state(core)
}
