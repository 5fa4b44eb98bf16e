//! `/ui`: the dashboard's page and its two assets, compiled into the binary (docs/design.md §5.5).
//! They hold no data: the page asks for an admin token and calls the `/v1` routes with it.
use axum::extract::Path;
use axum::http::header::{CACHE_CONTROL, CONTENT_SECURITY_POLICY, CONTENT_TYPE};
use axum::http::{HeaderName, HeaderValue};
use axum::response::{IntoResponse, Response};

use crate::api::ApiError;

/// The page, the script and the style sheet, with their content types.
const ASSETS: [(&str, &str, &str); 3] = [
    (
        "index.html",
        "text/html; charset=utf-8",
        include_str!("../ui/index.html"),
    ),
    (
        "app.js",
        "text/javascript; charset=utf-8",
        include_str!("../ui/app.js"),
    ),
    (
        "app.css",
        "text/css; charset=utf-8",
        include_str!("../ui/app.css"),
    ),
];

/// Scripts and styles only from this origin, no frames, no plugins: a page that shows
/// operators' tokens must not run anyone else's code.
const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; \
                   img-src 'self' data:; connect-src 'self'; object-src 'none'; \
                   frame-ancestors 'none'; base-uri 'none'; form-action 'self'";

fn reply(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (CONTENT_TYPE, HeaderValue::from_static(content_type)),
            // Revalidated on every load, so a new binary's page is never mixed with an old script.
            (CACHE_CONTROL, HeaderValue::from_static("no-cache")),
            (CONTENT_SECURITY_POLICY, HeaderValue::from_static(CSP)),
            (
                HeaderName::from_static("x-content-type-options"),
                HeaderValue::from_static("nosniff"),
            ),
        ],
        body,
    )
        .into_response()
}

/// The dashboard page.
#[utoipa::path(get, path = "/ui", tag = "dashboard",
    responses((status = 200, content_type = "text/html", body = String,
               description = "the dashboard page (it asks for an admin token and calls /v1)")))]
pub async fn ui_page() -> Response {
    let (_, ty, body) = ASSETS[0];
    reply(ty, body)
}

/// One of the dashboard's assets: `app.js` or `app.css`.
#[utoipa::path(get, path = "/ui/{asset}", tag = "dashboard",
    params(("asset" = String, Path, description = "`app.js` or `app.css`")),
    responses((status = 200, body = String, description = "the asset"),
              (status = 404, description = "no such asset")))]
pub async fn ui_asset(Path(asset): Path<String>) -> Result<Response, ApiError> {
    ASSETS
        .iter()
        .find(|(name, _, _)| *name == asset)
        .map(|(_, ty, body)| reply(ty, body))
        .ok_or(ApiError::NotFound {
            kind: "dashboard asset",
            id: asset,
        })
}
