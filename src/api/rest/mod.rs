//! The REST front end, JSON under `/v1` (docs/design.md §5.1): one file of thin axum handlers per
//! resource over [`Service`]. A handler parses, calls one use-case and maps the result.
use axum::extract::rejection::JsonRejection;
use axum::extract::{DefaultBodyLimit, FromRequest, Request};
use axum::http::StatusCode;
use axum::middleware;
use axum::routing::{get, post, put};
use axum::{Json, Router};
use serde::de::DeserializeOwned;
use tower_http::compression::CompressionLayer;
use uuid::Uuid;

use super::auth::{require_scope, RouteAuth, Scope, TokenSet};
use super::error::ApiError;
use super::metrics::track_http;
use crate::service::Service;

pub mod dashboard;
pub mod datasets;
pub mod jobs;
pub mod maps;
pub mod operations;
pub mod policies;

use dashboard::{ui_asset, ui_page};
use datasets::{
    create_dataset, dataset_coverage, estimate_moments, get_dataset, list_datasets,
    upload_transitions,
};
use jobs::{cancel_job, create_job, get_job, job_events, list_jobs};
use maps::{get_map, list_maps, put_map};
use operations::{healthz, metrics, openapi, readyz};
use policies::{get_policy, list_policies, policy_action, policy_slice};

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
                expected: "application/json",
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

/// Parse a path or body id as a UUID, naming the field on failure.
pub fn parse_id(field: &str, text: &str) -> Result<Uuid, ApiError> {
    Uuid::parse_str(text).map_err(|_| ApiError::BadRequest {
        field: field.to_owned(),
        reason: format!("`{text}` is not a UUID"),
    })
}

/// Parse a comma-separated list of numbers from a query parameter, naming it on failure.
pub fn parse_numbers(field: &str, text: &str) -> Result<Vec<f64>, ApiError> {
    text.split(',')
        .enumerate()
        .map(|(k, v)| {
            v.trim().parse::<f64>().map_err(|_| ApiError::BadRequest {
                field: field.to_owned(),
                reason: format!("value {k} (`{v}`) is not a number"),
            })
        })
        .collect()
}

/// A slice request from its query parameters (docs/design.md §5.5): dimensions 0 and 1 unless
/// chosen, `default_grid` cells per side, and `at` parsed from its comma-separated form.
pub fn slice_request(
    x: Option<usize>,
    y: Option<usize>,
    grid: Option<usize>,
    at: Option<&str>,
    default_grid: usize,
) -> Result<crate::service::SliceRequest, ApiError> {
    Ok(crate::service::SliceRequest {
        x: x.unwrap_or(0),
        y: y.unwrap_or(1),
        grid: grid.unwrap_or(default_grid),
        at: at.map(|t| parse_numbers("at", t)).transpose()?,
    })
}

/// Unwrap a query extraction, making its rejection a 400 that names the query.
pub fn query_of<T>(
    q: Result<axum::extract::Query<T>, axum::extract::rejection::QueryRejection>,
) -> Result<T, ApiError> {
    q.map(|axum::extract::Query(v)| v)
        .map_err(|rej| ApiError::BadRequest {
            field: "query".into(),
            reason: rej.body_text(),
        })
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
pub fn router(service: Service, tokens: TokenSet) -> Router {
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
        .route("/v1/datasets/{id}/coverage", get(dataset_coverage))
        .route("/v1/jobs", post(create_job).get(list_jobs))
        .route("/v1/jobs/events", get(job_events))
        .route("/v1/jobs/{id}", get(get_job))
        .route("/v1/jobs/{id}/cancel", post(cancel_job))
        // Map uploads stream and enforce `--max-upload-bytes` themselves, as transition uploads do.
        .route("/v1/maps", get(list_maps))
        .route(
            "/v1/maps/{name}",
            get(get_map).merge(put(put_map).layer(DefaultBodyLimit::disable())),
        )
        .route("/v1/policies", get(list_policies))
        .route("/v1/policies/{name}", get(get_policy))
        .route("/v1/policies/{name}/slice", get(policy_slice))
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
        .route("/openapi.json", get(openapi))
        // The dashboard's page and assets hold no data; every call they make carries a token.
        .route("/ui", get(ui_page))
        .route("/ui/", get(ui_page))
        .route("/ui/{asset}", get(ui_asset));
    Router::new()
        .merge(admin)
        .merge(robot)
        .merge(open)
        .fallback(unknown_route)
        .method_not_allowed_fallback(wrong_method)
        .layer(DefaultBodyLimit::max(JSON_BODY_LIMIT))
        // gzip for clients that ask (a browser always does): a 64 × 64 policy slice shrinks
        // several-fold. tower-http's default predicate leaves event streams and small bodies alone.
        .layer(CompressionLayer::new())
        .route_layer(middleware::from_fn_with_state(
            service.metrics().clone(),
            track_http,
        ))
        .with_state(service)
}
