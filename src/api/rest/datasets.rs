//! `/v1/datasets`: create, list, show, upload transitions, and estimate moments now.
use std::collections::BTreeMap;

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, RawQuery, State};
use axum::http::HeaderMap;
use axum::http::StatusCode;
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::openapi::schema::{ObjectBuilder, Type};
use utoipa::openapi::RefOr;
use utoipa::{IntoParams, ToSchema};

use super::{parse_id, query_of, slice_request, ApiJson};
use crate::api::ApiError;
use crate::ingest::IngestReport;
use crate::service::{rfc3339, Service};
use crate::service::{Coverage, MomentsAnswer};
use crate::store::DatasetInfo;
use causalnav_core::estimate::{
    ActionOverlap, ActionPrecision, Diagnostics, EstimatorKind, EstimatorSettings, Schema,
    ShiftFrame,
};

/// Body of `POST /v1/datasets`: a name and the schema of docs/design.md §5.1a.
#[derive(Debug, Deserialize)]
#[serde(try_from = "serde_json::Map<String, serde_json::Value>")]
pub struct CreateDataset {
    /// A human name, e.g. `track-logs`.
    pub name: String,
    /// State dimensions, features, action parameters, actions and the optional pose.
    pub schema: Schema,
}

/// The body is the `Schema` object with a `name` beside its keys, so its document is `Schema`'s
/// own, derived from the type serde parses, with that one property added.
impl utoipa::PartialSchema for CreateDataset {
    fn schema() -> RefOr<utoipa::openapi::schema::Schema> {
        let mut body = <Schema as utoipa::PartialSchema>::schema();
        if let RefOr::T(utoipa::openapi::schema::Schema::Object(object)) = &mut body {
            object.properties.insert(
                "name".into(),
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .min_length(Some(1))
                    .pattern(Some(r"\S"))
                    .description(Some("A human name, e.g. `track-logs`; not blank."))
                    .into(),
            );
            object.required.insert(0, "name".into());
        }
        body
    }
}

impl ToSchema for CreateDataset {
    fn schemas(schemas: &mut Vec<(String, RefOr<utoipa::openapi::schema::Schema>)>) {
        <Schema as ToSchema>::schemas(schemas);
    }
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
    /// Rows marked `terminal: "failure"` (docs/design.md §2, §3.6).
    pub failure_rows: u64,
    /// Rows marked `terminal: "goal"`.
    pub goal_rows: u64,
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
            failure_rows: d.failure_rows,
            goal_rows: d.goal_rows,
            state_bounds,
            feature_bounds,
            size_bytes: d.size_bytes,
            schema: d.schema,
        }
    }
}

/// Body of the moments request.
#[derive(Debug, Deserialize, ToSchema)]
pub struct MomentsRequest {
    /// Estimator settings (docs/design.md §3); defaults apply to missing fields.
    #[serde(default)]
    pub estimator: EstimatorSettings,
    /// Query points, each `(s, c)`: the state then the feature.
    #[schema(min_items = 1)]
    pub points: Vec<Vec<f64>>,
}

/// μ, σ and diagnostics of one action at one point.
#[derive(Debug, Serialize, ToSchema)]
pub struct ActionMoments {
    /// The action's name.
    pub action: String,
    /// First moment of the shift (`null` entries where undefined: NaN is written as `null`).
    #[schema(value_type = Vec<Option<f64>>)]
    pub mu: Vec<f64>,
    /// Raw second moment `E[Δs Δsᵀ]`, row-major d×d (`null` entries where undefined).
    #[schema(value_type = Vec<Option<f64>>)]
    pub sigma: Vec<f64>,
    /// Standard error of each entry of `mu` (docs/design.md §3.5; `null` where there is none).
    #[schema(value_type = Vec<Option<f64>>)]
    pub mu_se: Vec<f64>,
    /// Probability that one step of the action fails here (docs/design.md §3.6), when the
    /// dataset marks failures; `null` where undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<f64>)]
    pub failure: Option<f64>,
    /// Standard error of `failure` (`null` where there is none).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<f64>)]
    pub failure_se: Option<f64>,
    /// The §3.4 diagnostics.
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
    pub frame: ShiftFrame,
    /// Per point.
    pub points: Vec<PointMoments>,
    /// Per action, the shares of the points without, or with thin, overlap
    /// (docs/design.md §3.4).
    pub overlap: Vec<ActionOverlap>,
    /// Per action, the median and 90th percentile of μ's standard errors (docs/design.md §3.5).
    pub precision: Vec<ActionPrecision>,
}

/// Create a dataset from a schema.
#[utoipa::path(post, path = "/v1/datasets", request_body = CreateDataset, tag = "datasets",
    responses((status = 201, body = DatasetView), (status = 400, description = "invalid schema")),
    security(("bearer" = ["admin"])))]
pub async fn create_dataset(
    State(service): State<Service>,
    ApiJson(body): ApiJson<CreateDataset>,
) -> Result<(StatusCode, Json<DatasetView>), ApiError> {
    let info = service.create_dataset(&body.name, &body.schema).await?;
    Ok((StatusCode::CREATED, Json(info.into())))
}

/// List datasets.
#[utoipa::path(get, path = "/v1/datasets", tag = "datasets",
    responses((status = 200, body = Vec<DatasetView>)), security(("bearer" = ["admin"])))]
pub async fn list_datasets(
    State(service): State<Service>,
) -> Result<Json<Vec<DatasetView>>, ApiError> {
    let list = service.list_datasets().await?;
    Ok(Json(list.into_iter().map(Into::into).collect()))
}

/// Show one dataset: counts per action, bounds and size.
#[utoipa::path(get, path = "/v1/datasets/{id}", tag = "datasets",
    params(("id" = uuid::Uuid, Path, description = "dataset id")),
    responses((status = 200, body = DatasetView), (status = 404, description = "no such dataset")),
    security(("bearer" = ["admin"])))]
pub async fn get_dataset(
    State(service): State<Service>,
    Path(id): Path<String>,
) -> Result<Json<DatasetView>, ApiError> {
    let id = parse_id("id", &id)?;
    Ok(Json(service.dataset(id).await?.into()))
}

/// The upload route's query, for the document: the union of `ingest::McapQuery` (§5.1d) and
/// `ingest::ParquetQuery` (§5.1e), which share `state`, `feature`, `episode` and `tolerance`.
/// Each format parses its own, refusing the other's keys.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[allow(dead_code)] // Read by utoipa only; the ingest parses the query itself.
pub struct UploadQuery {
    /// MCAP: the pose topic (default `/odom`).
    pose_topic: Option<String>,
    /// MCAP: the command topic (default `/cmd_vel`).
    command_topic: Option<String>,
    /// MCAP: the control period in seconds (default 0.1).
    period: Option<f64>,
    /// MCAP: a longer pose gap starts an episode; an older command is stale (default 5 periods).
    gap: Option<f64>,
    /// MCAP: how far out of log-time order messages may come, seconds (default 1).
    reorder: Option<f64>,
    /// MCAP: twist field per action parameter (`linear.x,angular.z`).
    command: Option<String>,
    /// Both: largest distance from a command or logged action parameters to the action
    /// (default 0.05).
    tolerance: Option<f64>,
    /// MCAP: pose field per state dimension (`x,y,yaw`); Parquet: state columns.
    state: Option<String>,
    /// MCAP: the feature values of every row; Parquet: feature columns.
    feature: Option<String>,
    /// MCAP: the episode name prefix; Parquet: the episode column.
    episode: Option<String>,
    /// Parquet: next-state columns (rows are transitions; otherwise frames).
    next_state: Option<String>,
    /// Parquet: the action column (an index or a name).
    action: Option<String>,
    /// Parquet: action-parameter columns, matched to the nearest action.
    action_params: Option<String>,
    /// Parquet: the step column.
    step: Option<String>,
    /// Parquet: the propensity column.
    propensity: Option<String>,
    /// Parquet: the reward column.
    reward: Option<String>,
    /// Parquet: the terminal column (`failure`, `goal` or null; default `terminal`).
    terminal: Option<String>,
    /// MCAP: the topic of episode ends, std_msgs/msg/String `failure` or `goal` (default none).
    terminal_topic: Option<String>,
}

/// Stream transitions into a dataset (NDJSON, CSV, a JSON array, a ROS 2 bag as MCAP, or a
/// Parquet file), all or nothing.
#[utoipa::path(
    post,
    path = "/v1/datasets/{id}/transitions",
    tag = "datasets",
    params(
        ("id" = uuid::Uuid, Path, description = "Dataset id"),
        ("Idempotency-Key" = Option<String>, Header, description = "Replays the stored reply of an earlier request with the same key"),
        UploadQuery,
    ),
    request_body(content(
            (String = "application/x-ndjson"),
            (String = "text/csv"),
            (Vec<Object> = "application/json"),
            (Vec<u8> = "application/x-mcap"),
            (Vec<u8> = "application/vnd.apache.parquet"),
        ), description = "NDJSON (application/x-ndjson), CSV with a header row (text/csv) or a JSON array (application/json) of transitions (docs/design.md §5.1a); an MCAP file of ROS 2 pose and command messages (application/x-mcap), resampled as the query parameters say (§5.1d); or a Parquet file of frames or transitions (application/vnd.apache.parquet) with a column mapping in the query (§5.1e). The query parameters are for MCAP and Parquet only"),
    responses(
        (status = 201, description = "All rows stored", body = IngestReport),
        (status = 200, description = "Idempotent replay of an earlier request", body = IngestReport),
        (status = 400, description = "An invalid row (row, column, reason); nothing stored"),
        (status = 404, description = "No such dataset"),
        (status = 413, description = "Body over the upload limit; nothing stored"),
        (status = 415, description = "Unsupported content type"),
    ),
    security(("bearer" = ["admin"]))
)]
pub async fn upload_transitions(
    State(service): State<Service>,
    Path(id): Path<String>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
    body: axum::body::Body,
) -> Result<(StatusCode, Json<IngestReport>), ApiError> {
    let dataset = parse_id("id", &id)?;
    let content_type = headers
        .get(axum::http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok());
    let key = match headers.get("idempotency-key") {
        None => None,
        Some(v) => Some(v.to_str().map_err(|_| ApiError::BadRequest {
            field: "Idempotency-Key".into(),
            reason: "not visible ASCII".into(),
        })?),
    };
    let report = service
        .upload(
            dataset,
            content_type,
            query.as_deref(),
            body.into_data_stream(),
            key,
        )
        .await?;
    let status = if report.idempotent_replay {
        StatusCode::OK
    } else {
        StatusCode::CREATED
    };
    Ok((status, Json(report)))
}

/// Estimate μ, σ and the diagnostics now, for a bounded batch of points.
#[utoipa::path(post, path = "/v1/datasets/{id}/moments", tag = "datasets",
    params(("id" = uuid::Uuid, Path, description = "dataset id")),
    request_body = MomentsRequest,
    responses((status = 200, body = MomentsReply), (status = 400, description = "invalid settings or points"),
              (status = 404, description = "no such dataset"),
              (status = 413, description = "more points than --max-moment-points"),
              (status = 422, description = "the dataset cannot support this estimate")),
    security(("bearer" = ["admin"])))]
pub async fn estimate_moments(
    State(service): State<Service>,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<MomentsRequest>,
) -> Result<Json<MomentsReply>, ApiError> {
    let id = parse_id("id", &id)?;
    let MomentsAnswer {
        dataset: info,
        field,
        failure,
    } = service
        .estimate_moments(id, &req.estimator, &req.points)
        .await?;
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
                    mu_se: field.mu_se(p, a).to_vec(),
                    failure: failure
                        .as_ref()
                        .map(|f| f.probability[p * field.actions + a]),
                    failure_se: failure.as_ref().map(|f| f.se[p * field.actions + a]),
                    diagnostics: *field.diagnostics(p, a),
                })
                .collect(),
        })
        .collect();
    Ok(Json(MomentsReply {
        dataset: id.to_string(),
        transitions: info.rows,
        frame: field.frame,
        overlap: field.overlap(),
        precision: field.precision(),
        points,
    }))
}

/// `GET /v1/datasets/{id}/coverage` query: the slice and how many logged states to sample.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct CoverageQuery {
    /// State dimension along x (default 0).
    pub x: Option<usize>,
    /// State dimension along y (default 1).
    pub y: Option<usize>,
    /// Cells per side, 2 to 64 (default 24).
    #[param(minimum = 2, maximum = 64)]
    pub grid: Option<usize>,
    /// A full `(s, c)` point, comma-separated, fixing the dimensions not shown (default: the
    /// midpoint of the dataset's bounds).
    #[param(pattern = r"^[^,]+(,[^,]+)*$")]
    pub at: Option<String>,
    /// Logged states to sample, at most 20000 (default 2000).
    #[param(maximum = 20000)]
    pub points: Option<usize>,
    /// The estimator whose `defined` flags the cells carry: `regression`, `ipw` (default) or `dr`.
    pub estimator: Option<EstimatorKind>,
}

/// Where the logs cover a 2-D slice of the state space: sampled logged states by action, and per
/// grid cell each action's effective sample size and whether its estimate is defined or
/// unknown (docs/design.md §5.5).
#[utoipa::path(get, path = "/v1/datasets/{id}/coverage", tag = "datasets",
    params(("id" = uuid::Uuid, Path, description = "dataset id"), CoverageQuery),
    responses((status = 200, body = Coverage), (status = 404, description = "no such dataset"),
              (status = 422, description = "the dataset cannot support this estimate")),
    security(("bearer" = ["admin"])))]
pub async fn dataset_coverage(
    State(service): State<Service>,
    Path(id): Path<String>,
    query: Result<Query<CoverageQuery>, QueryRejection>,
) -> Result<Json<Coverage>, ApiError> {
    let id = parse_id("id", &id)?;
    let q = query_of(query)?;
    let req = slice_request(q.x, q.y, q.grid, q.at.as_deref(), 24)?;
    let estimator = q.estimator.unwrap_or(EstimatorKind::Ipw);
    let points = q.points.unwrap_or(2000);
    Ok(Json(service.coverage(id, &req, estimator, points).await?))
}
