//! The wire error of both front ends, mapped once to HTTP and once to gRPC (docs/design.md §5.1),
//! and the one conversion from the service's typed error into it.
//!
//! Every mapping is a single exhaustive `match`, so a new variant is a compile error in each place
//! and nothing falls through as an anonymous 500.
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::{json, Map, Value};
use std::collections::HashMap;
use thiserror::Error;
use tonic_types::{ErrorDetails, StatusExt};

use crate::ingest::IngestError;
use crate::jobs::SpecError;
use crate::service::ServiceError;
use crate::store::StoreError;
use causalnav_core::estimate::{EstimateError, SchemaError};
use causalnav_core::plan::QueryError;
use causalnav_core::terrain::{DerivedError, MapError};

/// Everything a REST handler or an RPC can fail with.
#[derive(Debug, Error)]
pub enum ApiError {
    /// No bearer token, or one that matches no configured token (§5.3).
    #[error("missing or invalid bearer token")]
    Unauthenticated,
    /// A valid token whose scope does not cover the operation (§5.3).
    #[error("this operation needs the `{needed}` scope")]
    PermissionDenied {
        /// The scope the operation needs.
        needed: &'static str,
    },
    /// A named thing does not exist.
    #[error("{kind} `{id}` not found")]
    NotFound {
        /// What was looked up: dataset, job, policy, policy version.
        kind: &'static str,
        /// The identifier given.
        id: String,
    },
    /// The route exists but not for this HTTP method.
    #[error("method {method} is not allowed on this route")]
    MethodNotAllowed {
        /// The method used.
        method: String,
    },
    /// A request field is malformed or out of range.
    #[error("invalid `{field}`: {reason}")]
    BadRequest {
        /// The field, as named in the request.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The dataset schema breaks a rule of docs/design.md §2.
    #[error(transparent)]
    InvalidSchema(SchemaError),
    /// One uploaded row is invalid; the whole upload was rejected (§5.1).
    #[error("row {row}, column `{column}`: {reason}")]
    InvalidRow {
        /// 1-based data row.
        row: usize,
        /// The column, as named in the header or the field.
        column: String,
        /// What is wrong with the value.
        reason: String,
    },
    /// An uploaded elevation map is malformed (docs/design.md §2.1); nothing was stored.
    #[error("{reason}")]
    InvalidMap {
        /// What is wrong, naming the node or the header field.
        reason: String,
    },
    /// The request body is larger than the configured limit.
    #[error("request body exceeds the limit of {limit_bytes} bytes")]
    PayloadTooLarge {
        /// The configured limit.
        limit_bytes: u64,
    },
    /// The body's content type is not one the route reads (JSON bodies: `application/json`;
    /// uploads: NDJSON, CSV or a JSON array).
    #[error("unsupported content type `{content_type}`; use {expected}")]
    UnsupportedMediaType {
        /// The content type given.
        content_type: String,
        /// What the route reads, in words.
        expected: &'static str,
    },
    /// An `Idempotency-Key` was reused with a different request body.
    #[error("idempotency key `{key}` was already used for a different request")]
    IdempotencyConflict {
        /// The key.
        key: String,
    },
    /// The request conflicts with the current state (e.g. cancelling a finished job).
    #[error("{reason}")]
    Conflict {
        /// Why the request cannot be applied now.
        reason: String,
    },
    /// A batch is larger than the configured limit.
    #[error("`{field}` has {got} entries, the limit is {limit}")]
    TooManyItems {
        /// The field holding the batch.
        field: &'static str,
        /// Entries given.
        got: usize,
        /// The configured limit.
        limit: usize,
    },
    /// The query point cannot be answered by the policy (wrong dimension, non-finite value, ...).
    #[error("invalid query: {reason}")]
    InvalidQuery {
        /// What is wrong with the query.
        reason: String,
    },
    /// The policy has no finite answer at a well-formed query point (the reward or the value
    /// evaluates to NaN or ±∞ there): a property of the point, not a fault of the service.
    #[error("no answer at this state: {reason}")]
    Unanswerable {
        /// What could not be evaluated.
        reason: String,
    },
    /// The estimator rejected the request's settings or points.
    #[error("estimation failed: {reason}")]
    Estimation {
        /// The estimator's message.
        reason: String,
    },
    /// The service is shutting down or a dependency is unreachable.
    #[error("service unavailable: {reason}")]
    Unavailable {
        /// What is unavailable.
        reason: String,
    },
    /// A fault inside the service (store failure, corrupt stored policy, ...). The message is logged;
    /// the caller sees a generic text plus this reason.
    #[error("internal error: {reason}")]
    Internal {
        /// What failed.
        reason: String,
    },
}

impl ApiError {
    /// The stable machine-readable code of the `{"error": {"code": ...}}` body.
    pub fn code(&self) -> &'static str {
        match self {
            ApiError::Unauthenticated => "unauthenticated",
            ApiError::PermissionDenied { .. } => "permission_denied",
            ApiError::NotFound { .. } => "not_found",
            ApiError::MethodNotAllowed { .. } => "method_not_allowed",
            ApiError::BadRequest { .. } => "bad_request",
            ApiError::InvalidSchema(_) => "invalid_schema",
            ApiError::InvalidRow { .. } => "invalid_row",
            ApiError::InvalidMap { .. } => "invalid_map",
            ApiError::PayloadTooLarge { .. } => "payload_too_large",
            ApiError::UnsupportedMediaType { .. } => "unsupported_media_type",
            ApiError::IdempotencyConflict { .. } => "idempotency_conflict",
            ApiError::Conflict { .. } => "conflict",
            ApiError::TooManyItems { .. } => "too_many_items",
            ApiError::InvalidQuery { .. } => "invalid_query",
            ApiError::Unanswerable { .. } => "unanswerable",
            ApiError::Estimation { .. } => "estimation_failed",
            ApiError::Unavailable { .. } => "unavailable",
            ApiError::Internal { .. } => "internal",
        }
    }

    /// The HTTP status of this error (the one HTTP mapping).
    pub fn http_status(&self) -> StatusCode {
        match self {
            ApiError::Unauthenticated => StatusCode::UNAUTHORIZED,
            ApiError::PermissionDenied { .. } => StatusCode::FORBIDDEN,
            ApiError::NotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed { .. } => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::BadRequest { .. }
            | ApiError::InvalidSchema(_)
            | ApiError::InvalidRow { .. }
            | ApiError::InvalidMap { .. }
            | ApiError::InvalidQuery { .. } => StatusCode::BAD_REQUEST,
            ApiError::Estimation { .. } | ApiError::Unanswerable { .. } => {
                StatusCode::UNPROCESSABLE_ENTITY
            }
            ApiError::PayloadTooLarge { .. } | ApiError::TooManyItems { .. } => {
                StatusCode::PAYLOAD_TOO_LARGE
            }
            ApiError::UnsupportedMediaType { .. } => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::IdempotencyConflict { .. } | ApiError::Conflict { .. } => {
                StatusCode::CONFLICT
            }
            ApiError::Unavailable { .. } => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal { .. } => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The gRPC status code of this error (the one gRPC mapping).
    pub fn grpc_code(&self) -> tonic::Code {
        match self {
            ApiError::Unauthenticated => tonic::Code::Unauthenticated,
            ApiError::PermissionDenied { .. } => tonic::Code::PermissionDenied,
            ApiError::NotFound { .. } => tonic::Code::NotFound,
            ApiError::MethodNotAllowed { .. } => tonic::Code::Unimplemented,
            ApiError::BadRequest { .. }
            | ApiError::InvalidSchema(_)
            | ApiError::InvalidRow { .. }
            | ApiError::InvalidMap { .. }
            | ApiError::InvalidQuery { .. }
            | ApiError::UnsupportedMediaType { .. } => tonic::Code::InvalidArgument,
            ApiError::Estimation { .. } | ApiError::Unanswerable { .. } => {
                tonic::Code::FailedPrecondition
            }
            ApiError::PayloadTooLarge { .. } | ApiError::TooManyItems { .. } => {
                tonic::Code::ResourceExhausted
            }
            ApiError::IdempotencyConflict { .. } | ApiError::Conflict { .. } => {
                tonic::Code::AlreadyExists
            }
            ApiError::Unavailable { .. } => tonic::Code::Unavailable,
            ApiError::Internal { .. } => tonic::Code::Internal,
        }
    }

    /// Extra fields of the error body that a client can act on (row, column, limit, ...).
    fn details(&self) -> Map<String, Value> {
        let mut m = Map::new();
        match self {
            ApiError::PermissionDenied { needed } => {
                m.insert("needed_scope".into(), json!(needed));
            }
            ApiError::NotFound { kind, id } => {
                m.insert("kind".into(), json!(kind));
                m.insert("id".into(), json!(id));
            }
            ApiError::MethodNotAllowed { method } => {
                m.insert("method".into(), json!(method));
            }
            ApiError::BadRequest { field, reason } => {
                m.insert("field".into(), json!(field));
                m.insert("reason".into(), json!(reason));
            }
            ApiError::InvalidRow {
                row,
                column,
                reason,
            } => {
                m.insert("row".into(), json!(row));
                m.insert("column".into(), json!(column));
                m.insert("reason".into(), json!(reason));
            }
            ApiError::PayloadTooLarge { limit_bytes } => {
                m.insert("limit_bytes".into(), json!(limit_bytes));
            }
            ApiError::TooManyItems { field, got, limit } => {
                m.insert("field".into(), json!(field));
                m.insert("got".into(), json!(got));
                m.insert("limit".into(), json!(limit));
            }
            ApiError::UnsupportedMediaType { content_type, .. } => {
                m.insert("content_type".into(), json!(content_type));
            }
            ApiError::IdempotencyConflict { key } => {
                m.insert("idempotency_key".into(), json!(key));
            }
            ApiError::Unauthenticated
            | ApiError::InvalidSchema(_)
            | ApiError::InvalidMap { .. }
            | ApiError::Conflict { .. }
            | ApiError::InvalidQuery { .. }
            | ApiError::Unanswerable { .. }
            | ApiError::Estimation { .. }
            | ApiError::Unavailable { .. }
            | ApiError::Internal { .. } => {}
        }
        m
    }

    /// The `{"error": {"code", "message", ...details}}` body of docs/design.md §5.1.
    pub fn body(&self) -> Value {
        let mut inner = self.details();
        inner.insert("code".into(), json!(self.code()));
        inner.insert("message".into(), json!(self.public_message()));
        json!({ "error": inner })
    }

    /// Log a fault of the service itself; the client sees only [`Self::public_message`].
    pub fn log_if_internal(&self, what: &'static str) {
        if matches!(self.grpc_code(), tonic::Code::Internal) {
            tracing::error!(code = self.code(), error = %self, "{what}");
        }
    }

    /// The message a client sees. An internal error's cause (a driver's text, a path) stays in
    /// the server's log, where the front end writes it.
    pub fn public_message(&self) -> String {
        match self {
            ApiError::Internal { .. } => "internal error; the cause is in the server log".into(),
            other => other.to_string(),
        }
    }

    /// The google.rpc details of the gRPC status (docs/design.md §5.2): an `ErrorInfo` with
    /// the REST body's code as `reason` and its detail fields as metadata, and a `BadRequest`
    /// field violation when one field is to blame.
    fn grpc_details(&self) -> ErrorDetails {
        let fields = self.details();
        let metadata: HashMap<String, String> = fields
            .iter()
            .map(|(k, v)| {
                let text = v.as_str().map_or_else(|| v.to_string(), str::to_owned);
                (k.clone(), text)
            })
            .collect();
        let mut details = ErrorDetails::new();
        details.set_error_info(self.code(), GRPC_ERROR_DOMAIN, metadata);
        match self {
            ApiError::BadRequest { field, reason } => {
                details.add_bad_request_violation(field.clone(), reason.clone());
            }
            ApiError::TooManyItems { field, .. } => {
                details.add_bad_request_violation(*field, self.to_string());
            }
            ApiError::InvalidRow {
                row,
                column,
                reason,
            } => {
                details.add_bad_request_violation(column.clone(), format!("row {row}: {reason}"));
            }
            _ => {}
        }
        details
    }
}

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        match e {
            ServiceError::Store(s) => from_store(s),
            ServiceError::Spec(s) => from_spec(s),
            ServiceError::Ingest(i) => from_ingest(i),
            ServiceError::Query(q) => from_query(q),
            ServiceError::EstimatorSettings(s) => ApiError::BadRequest {
                field: "estimator".into(),
                reason: s.to_string(),
            },
            ServiceError::Estimate(e) => from_estimate(e),
            ServiceError::Points(p) => ApiError::BadRequest {
                field: "points".into(),
                reason: p.to_string(),
            },
            ServiceError::Schema(s) => ApiError::InvalidSchema(s),
            ServiceError::Map(m) => from_map(m),
            // Off the map the policy has no features to act on: no answer at this state.
            ServiceError::Derived(e @ DerivedError::OutOfMap(_)) => ApiError::Unanswerable {
                reason: e.to_string(),
            },
            ServiceError::Derived(e) => ApiError::InvalidQuery {
                reason: format!("feature {e}"),
            },
            ServiceError::PayloadTooLarge { limit_bytes } => {
                ApiError::PayloadTooLarge { limit_bytes }
            }
            ServiceError::UnsupportedMediaType {
                content_type,
                expected,
            } => ApiError::UnsupportedMediaType {
                content_type,
                expected,
            },
            ServiceError::InvalidArgument { field, reason } => {
                ApiError::BadRequest { field, reason }
            }
            ServiceError::TooManyItems { field, got, limit } => {
                ApiError::TooManyItems { field, got, limit }
            }
            ServiceError::Conflict { reason } => ApiError::Conflict { reason },
            ServiceError::Unavailable { reason } => ApiError::Unavailable { reason },
            ServiceError::Internal { reason } => ApiError::Internal { reason },
        }
    }
}

fn from_store(e: StoreError) -> ApiError {
    match e {
        StoreError::NotFound { what, id } => ApiError::NotFound { kind: what, id },
        StoreError::LeaseLost { .. }
        | StoreError::UnsupportedUrl { .. }
        | StoreError::Corrupt { .. }
        | StoreError::Migrate(_) => ApiError::Internal {
            reason: e.to_string(),
        },
        StoreError::Database(ref db) => match db {
            sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_) => {
                ApiError::Unavailable {
                    reason: e.to_string(),
                }
            }
            _ => ApiError::Internal {
                reason: e.to_string(),
            },
        },
    }
}

/// A refused map: too many nodes is a size limit (413), anything else an invalid map (400).
fn from_map(e: MapError) -> ApiError {
    match e {
        MapError::TooLarge { nodes, max } => ApiError::TooManyItems {
            field: "nodes",
            got: usize::try_from(nodes).unwrap_or(usize::MAX),
            limit: usize::try_from(max).unwrap_or(usize::MAX),
        },
        other => ApiError::InvalidMap {
            reason: other.to_string(),
        },
    }
}

fn from_spec(e: SpecError) -> ApiError {
    let field = match &e {
        SpecError::Shape(_) => "body",
        SpecError::PolicyName { .. } => "publish_as",
        SpecError::Points(_) => "points",
        SpecError::ConstantFeature(_) | SpecError::MapFeature(_) => "feature",
        SpecError::Estimator(_) => "estimator",
        SpecError::Planner(_) => "planner",
        SpecError::Reward(_) => "planner.reward",
    };
    ApiError::BadRequest {
        field: field.to_owned(),
        reason: e.to_string(),
    }
}

fn from_ingest(e: IngestError) -> ApiError {
    match e {
        IngestError::Row(r) => ApiError::InvalidRow {
            row: r.row,
            column: r.column,
            reason: r.reason.to_string(),
        },
        IngestError::Header { column, reason } => ApiError::BadRequest {
            field: format!("CSV header `{column}`"),
            reason,
        },
        IngestError::Empty => ApiError::BadRequest {
            field: "body".into(),
            reason: "the upload contains no transitions".into(),
        },
        IngestError::TooLarge { limit } => ApiError::PayloadTooLarge { limit_bytes: limit },
        IngestError::UnsupportedMediaType { content_type } => ApiError::UnsupportedMediaType {
            content_type,
            expected: "application/x-ndjson, text/csv, application/json, application/x-mcap or application/vnd.apache.parquet",
        },
        IngestError::Body(reason) => ApiError::BadRequest {
            field: "body".into(),
            reason,
        },
        IngestError::IdempotencyConflict { key } => ApiError::IdempotencyConflict { key },
        IngestError::Mapping { field, reason } => ApiError::BadRequest {
            field: format!("query `{field}`"),
            reason,
        },
        IngestError::File { format, detail } => ApiError::BadRequest {
            field: format!("body ({format})"),
            reason: detail,
        },
        IngestError::Store(s) => from_store(s),
    }
}

fn from_query(e: QueryError) -> ApiError {
    let reason = e.to_string();
    match e {
        QueryError::Point(_) => ApiError::InvalidQuery { reason },
        // The policy has no usable action at this point: a property of the query point.
        QueryError::NoAvailableAction => ApiError::InvalidQuery { reason },
        // A published policy's reward compiled and evaluated at every supporting state when it
        // was planned, so failing here is a property of this state (a root of a negative, an
        // overflow), and the evaluator's text names it: 422, not a 500.
        QueryError::Reward { .. } | QueryError::NonFiniteAnswer { .. } => {
            ApiError::Unanswerable { reason }
        }
    }
}

fn from_estimate(e: EstimateError) -> ApiError {
    let reason = e.to_string();
    match e {
        EstimateError::PointsShape { .. } | EstimateError::Points(_) => ApiError::BadRequest {
            field: "points".into(),
            reason,
        },
        EstimateError::SchemaMismatch { .. }
        | EstimateError::TooFewTransitions { .. }
        | EstimateError::NoLoggedPropensity
        | EstimateError::NoLoggedReward
        | EstimateError::NoFailures
        | EstimateError::NoStateMetricDims => ApiError::Estimation { reason },
        EstimateError::Index(_) => ApiError::Internal { reason },
        EstimateError::Cancelled => ApiError::Unavailable { reason },
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        // Only faults of the service are logged: a 503 is an answer (a readiness probe gets it
        // every few seconds while a replica starts), not an incident.
        self.log_if_internal("request failed");
        (self.http_status(), Json(self.body())).into_response()
    }
}

/// The `ErrorInfo.domain` of every gRPC error detail.
pub const GRPC_ERROR_DOMAIN: &str = "causalnav";

impl From<ApiError> for tonic::Status {
    fn from(e: ApiError) -> Self {
        e.log_if_internal("rpc failed");
        tonic::Status::with_error_details(e.grpc_code(), e.public_message(), e.grpc_details())
    }
}

impl From<ServiceError> for tonic::Status {
    fn from(e: ServiceError) -> Self {
        ApiError::from(e).into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_row_body_names_row_and_column() {
        let e = ApiError::from(ServiceError::Ingest(IngestError::Row(
            crate::ingest::RowError {
                row: 7,
                column: "action".into(),
                reason: crate::ingest::RowReason::UnknownAction {
                    action: "fly".into(),
                },
            },
        )));
        assert_eq!(e.http_status(), StatusCode::BAD_REQUEST);
        let b = e.body();
        assert_eq!(b["error"]["code"], "invalid_row");
        assert_eq!(b["error"]["row"], 7);
        assert_eq!(b["error"]["column"], "action");
        assert!(b["error"]["message"]
            .as_str()
            .is_some_and(|m| m.contains("fly")));
    }

    #[test]
    fn internal_causes_stay_in_the_log_and_details_name_the_field() {
        let e = ApiError::Internal {
            reason: "database disk image is malformed at /var/lib/x.db".into(),
        };
        let body = e.body();
        assert!(!body.to_string().contains("/var/lib"), "{body}");
        let status = tonic::Status::from(e);
        assert_eq!(status.code(), tonic::Code::Internal);
        assert!(
            !status.message().contains("/var/lib"),
            "{}",
            status.message()
        );
        assert_eq!(status.get_details_error_info().unwrap().reason, "internal");

        let status = tonic::Status::from(ApiError::BadRequest {
            field: "points".into(),
            reason: "`points` is empty".into(),
        });
        let info = status.get_details_error_info().unwrap();
        assert_eq!(info.metadata["field"], "points");
        let bad = status.get_details_bad_request().unwrap();
        assert_eq!(bad.field_violations[0].field, "points");
        assert_eq!(bad.field_violations[0].description, "`points` is empty");
    }

    #[test]
    fn auth_errors_map_to_401_403_and_grpc_codes() {
        assert_eq!(
            ApiError::Unauthenticated.http_status(),
            StatusCode::UNAUTHORIZED
        );
        let denied = ApiError::PermissionDenied { needed: "admin" };
        assert_eq!(denied.http_status(), StatusCode::FORBIDDEN);
        assert_eq!(denied.grpc_code(), tonic::Code::PermissionDenied);
        assert_eq!(
            tonic::Status::from(ApiError::Unauthenticated).code(),
            tonic::Code::Unauthenticated
        );
    }
}
