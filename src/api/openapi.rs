//! The OpenAPI 3.1 document of the REST API, generated from the handlers' `#[utoipa::path]`
//! attributes (served at `/openapi.json`).
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{Modify, OpenApi};

use super::rest;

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

/// The API description: every REST route with its bodies, replies and scopes.
#[derive(OpenApi)]
#[openapi(
    info(title = "causalnav", description = "De-biased motion models and diffusion-MDP policies as a service (docs/design.md §5)."),
    paths(
        rest::create_dataset, rest::list_datasets, rest::get_dataset,
        crate::api::upload::upload_transitions,
        crate::api::moments::estimate_moments,
        rest::create_job, rest::list_jobs, rest::get_job, rest::cancel_job,
        rest::list_policies, rest::get_policy, rest::policy_action,
        rest::healthz, rest::readyz, rest::metrics, rest::openapi,
    ),
    modifiers(&BearerScheme),
    tags(
        (name = "datasets", description = "Datasets and transition uploads (admin scope)"),
        (name = "jobs", description = "Estimate and plan jobs (admin scope)"),
        (name = "policies", description = "Published policies and action queries"),
        (name = "operations", description = "Health, readiness, metrics, this document"),
    )
)]
pub struct ApiDoc;

/// The generated document.
pub fn document() -> utoipa::openapi::OpenApi {
    ApiDoc::openapi()
}
