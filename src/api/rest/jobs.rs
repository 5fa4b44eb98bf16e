//! `/v1/jobs`: submit an estimate or plan job, list, show and cancel.
use axum::extract::rejection::QueryRejection;
use axum::extract::Query;
use serde_json::Value;
use utoipa::IntoParams;

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::Json;
use futures::{Stream, StreamExt};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::{parse_id, query_of, ApiJson};
use crate::api::ApiError;
use crate::jobs::JobSpec;
use crate::service::{rfc3339, Service, ServiceError};
use crate::store::{JobRecord, JobStatus};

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
    #[schema(value_type = JobSpec)]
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
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct JobFilter {
    /// Only jobs in this status.
    pub status: Option<JobStatus>,
    /// At most this many: 1 to 1000, default 100.
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<u32>,
}

/// The filter's limit, refused outside 1..=1000 rather than clamped, so that a typo is seen.
fn limit_of(filter: &JobFilter) -> Result<u32, ApiError> {
    match filter.limit.unwrap_or(100) {
        n @ 1..=1000 => Ok(n),
        n => Err(ApiError::BadRequest {
            field: "limit".into(),
            reason: format!("{n} is outside 1..=1000"),
        }),
    }
}

/// Enqueue an `estimate` or `plan` job.
#[utoipa::path(post, path = "/v1/jobs", request_body = JobSpec, tag = "jobs",
    responses((status = 202, body = JobView), (status = 400, description = "invalid job"),
              (status = 404, description = "no such dataset")),
    security(("bearer" = ["admin"])))]
pub async fn create_job(
    State(service): State<Service>,
    ApiJson(body): ApiJson<Value>,
) -> Result<(StatusCode, Json<JobView>), ApiError> {
    let spec = JobSpec::from_json(&body).map_err(ServiceError::from)?;
    let job = service.submit_job(&spec).await?;
    Ok((StatusCode::ACCEPTED, Json(job.into())))
}

/// List jobs, newest first.
#[utoipa::path(get, path = "/v1/jobs", tag = "jobs", params(JobFilter),
    responses((status = 200, body = Vec<JobView>)), security(("bearer" = ["admin"])))]
pub async fn list_jobs(
    State(service): State<Service>,
    filter: Result<Query<JobFilter>, QueryRejection>,
) -> Result<Json<Vec<JobView>>, ApiError> {
    let Query(filter) = filter.map_err(|rej| ApiError::BadRequest {
        field: "query".into(),
        reason: rej.body_text(),
    })?;
    let jobs = service.list_jobs(filter.status, limit_of(&filter)?).await?;
    Ok(Json(jobs.into_iter().map(Into::into).collect()))
}

/// Show one job: status, progress, stage, timings, error and results.
#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = uuid::Uuid, Path, description = "job id")),
    responses((status = 200, body = JobView), (status = 404, description = "no such job")),
    security(("bearer" = ["admin"])))]
pub async fn get_job(
    State(service): State<Service>,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    let id = parse_id("id", &id)?;
    Ok(Json(service.job(id).await?.into()))
}

/// Cancel a job: a queued one at once, a running one at its next checkpoint.
#[utoipa::path(post, path = "/v1/jobs/{id}/cancel", tag = "jobs",
    params(("id" = uuid::Uuid, Path, description = "job id")),
    responses((status = 200, body = JobView), (status = 404, description = "no such job"),
              (status = 409, description = "the job already finished")),
    security(("bearer" = ["admin"])))]
pub async fn cancel_job(
    State(service): State<Service>,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    let id = parse_id("id", &id)?;
    Ok(Json(service.cancel_job(id).await?.into()))
}

/// `GET /v1/jobs/events` query.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct WatchFilter {
    /// Follow this job only; the stream then ends once it is terminal.
    pub job: Option<String>,
}

/// Live job updates as server-sent events: each `job` event carries a `JobView`, once for every
/// followed job at connect (the 100 newest, or the one named) and again whenever its status,
/// stage, progress or cancel flag changes. The store is read every 200 ms; a comment line keeps
/// the connection alive every 15 s. An `error` event carries a store failure, and ends the stream.
#[utoipa::path(get, path = "/v1/jobs/events", tag = "jobs", params(WatchFilter),
    responses((status = 200, content_type = "text/event-stream", body = JobView,
               description = "`event: job` lines, each `data:` a JobView"),
              (status = 404, description = "no such job")),
    security(("bearer" = ["admin"])))]
pub async fn job_events(
    State(service): State<Service>,
    filter: Result<Query<WatchFilter>, QueryRejection>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let filter = query_of(filter)?;
    let job = filter
        .job
        .as_deref()
        .map(|j| parse_id("job", j))
        .transpose()?;
    if let Some(id) = job {
        // A job that does not exist is a 404 now, not an event on a stream that looked fine.
        service.job(id).await?;
    }
    let events = service.watch_jobs(job).flat_map(|batch| {
        let events: Vec<Result<Event, Infallible>> = match batch {
            Ok(jobs) => jobs
                .into_iter()
                .map(|j| {
                    let view = JobView::from(j);
                    Ok(Event::default()
                        .event("job")
                        .json_data(&view)
                        .unwrap_or_else(|e| Event::default().event("error").data(e.to_string())))
                })
                .collect(),
            Err(e) => vec![Ok(Event::default().event("error").data(e.to_string()))],
        };
        futures::stream::iter(events)
    });
    Ok(Sse::new(events).keep_alive(
        KeepAlive::new()
            .interval(Duration::from_secs(15))
            .text("keep-alive"),
    ))
}
