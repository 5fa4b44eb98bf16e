//! The OpenAPI 3.1 document of the REST API, generated from the handlers' `#[utoipa::path]`
//! attributes (served at `/openapi.json`).
use utoipa::openapi::content::Content;
use utoipa::openapi::path::{Operation, ParameterIn};
use utoipa::openapi::response::Response;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::openapi::{Ref, RefOr};
use utoipa::{Modify, OpenApi, ToSchema};

use super::rest::{dashboard, datasets, jobs, maps, operations, policies};

/// Adds the bearer-token security scheme the handlers refer to (docs/design.md §5.3).
struct BearerScheme;

impl Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
    }
}

/// The error body every failure carries (docs/design.md §5.1 "Errors"), as `api::error` writes it.
#[derive(ToSchema)]
#[expect(dead_code, reason = "describes the body `api::error` builds as JSON")]
struct ErrorBody {
    error: ErrorDetail,
}

/// The error: a stable code, a message, and details that name the field, row, limit or scope.
#[derive(ToSchema)]
#[expect(dead_code, reason = "describes the body `api::error` builds as JSON")]
struct ErrorDetail {
    /// `bad_request`, `not_found`, `unauthenticated`, ... (docs/design.md §5.1).
    code: String,
    /// What went wrong, in a sentence.
    message: String,
}

/// Adds the statuses every route of a kind can answer, each with the error body: 401 and 403
/// where a token is needed, 400 for a malformed path id, 404 where a path names a resource, 413
/// and 415 where a body is read, 400 where a query is read, and 500 and 503 everywhere. Also
/// gives every declared 4xx/5xx reply the error body, so that a new route cannot leave one
/// undescribed.
struct ErrorResponses;

impl ErrorResponses {
    fn add(op: &mut Operation, status: &str, description: &str) {
        op.responses
            .responses
            .entry(status.to_owned())
            .or_insert_with(|| RefOr::T(Response::new(description)));
    }

    fn reads(op: &Operation, place: ParameterIn) -> bool {
        op.parameters
            .iter()
            .flatten()
            .any(|p| p.parameter_in == place)
    }

    fn operation(op: &mut Operation) {
        if op.security.as_ref().is_some_and(|s| !s.is_empty()) {
            Self::add(op, "401", "missing or invalid bearer token");
            Self::add(op, "403", "the token lacks the route's scope");
        }
        if Self::reads(op, ParameterIn::Path) {
            Self::add(op, "400", "a malformed path parameter");
            Self::add(op, "404", "no such resource");
        }
        if Self::reads(op, ParameterIn::Query) {
            Self::add(op, "400", "a malformed or unknown query parameter");
        }
        if op.request_body.is_some() {
            Self::add(op, "400", "the body is malformed or breaks a rule");
            Self::add(op, "413", "the body exceeds its limit");
            Self::add(
                op,
                "415",
                "the body's content type is not one the route reads",
            );
        }
        Self::add(
            op,
            "500",
            "internal error (the cause is in the server's log)",
        );
        Self::add(
            op,
            "503",
            "the store is unreachable or the server is shutting down",
        );
        for (status, reply) in op.responses.responses.iter_mut() {
            let RefOr::T(reply) = reply else { continue };
            if (status.starts_with('4') || status.starts_with('5')) && reply.content.is_empty() {
                reply.content.insert(
                    "application/json".into(),
                    Content::new(Some(Ref::from_schema_name("ErrorBody"))),
                );
            }
        }
    }
}

impl Modify for ErrorResponses {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        for item in openapi.paths.paths.values_mut() {
            for op in [
                &mut item.get,
                &mut item.put,
                &mut item.post,
                &mut item.delete,
                &mut item.patch,
            ]
            .into_iter()
            .flatten()
            {
                Self::operation(op);
            }
        }
        let components = openapi.components.get_or_insert_with(Default::default);
        components.schemas.insert(
            "ErrorBody".into(),
            <ErrorBody as utoipa::PartialSchema>::schema(),
        );
        components.schemas.insert(
            "ErrorDetail".into(),
            <ErrorDetail as utoipa::PartialSchema>::schema(),
        );
    }
}

/// The API description: every REST route with its bodies, replies and scopes.
#[derive(OpenApi)]
#[openapi(
    info(title = "causalnav", description = "De-biased motion models and diffusion-MDP policies as a service (docs/design.md §5)."),
    paths(
        datasets::create_dataset, datasets::list_datasets, datasets::get_dataset,
        datasets::upload_transitions, datasets::estimate_moments, datasets::dataset_coverage,
        jobs::create_job, jobs::list_jobs, jobs::get_job, jobs::cancel_job, jobs::job_events,
        policies::list_policies, policies::get_policy, policies::policy_action,
        policies::policy_slice, maps::put_map, maps::list_maps, maps::get_map,
        operations::healthz, operations::readyz, operations::metrics, operations::openapi,
        dashboard::ui_page, dashboard::ui_asset,
    ),
    // Named only by `GET /v1/jobs`'s query, which utoipa does not collect from.
    components(schemas(crate::store::JobStatus)),
    modifiers(&BearerScheme, &ErrorResponses),
    tags(
        (name = "datasets", description = "Datasets and transition uploads (admin scope)"),
        (name = "jobs", description = "Estimate and plan jobs (admin scope)"),
        (name = "policies", description = "Published policies and action queries"),
        (name = "maps", description = "Elevation maps, versioned and immutable (admin scope)"),
        (name = "operations", description = "Health, readiness, metrics, this document"),
        (name = "dashboard", description = "The dashboard page at /ui and its assets (no data; the page calls /v1 with an admin token)"),
    )
)]
pub struct ApiDoc;

/// The generated document.
pub fn document() -> utoipa::openapi::OpenApi {
    ApiDoc::openapi()
}
