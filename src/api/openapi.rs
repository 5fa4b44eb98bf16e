//! The OpenAPI 3.1 document of the REST API, generated from the handlers' `#[utoipa::path]`
//! attributes (served at `/openapi.json`).
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{Modify, OpenApi};

use super::rest::{datasets, jobs, operations, policies};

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
        datasets::create_dataset, datasets::list_datasets, datasets::get_dataset,
        datasets::upload_transitions, datasets::estimate_moments,
        jobs::create_job, jobs::list_jobs, jobs::get_job, jobs::cancel_job,
        policies::list_policies, policies::get_policy, policies::policy_action,
        operations::healthz, operations::readyz, operations::metrics, operations::openapi,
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
