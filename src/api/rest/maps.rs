//! `/v1/maps`: upload an elevation raster as a new immutable version, list and describe maps
//! (docs/design.md §5.1f).
use axum::extract::{Path, RawQuery, State};
use axum::http::{HeaderMap, StatusCode};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use crate::api::ApiError;
use crate::service::{rfc3339, Service};
use crate::store::MapInfo;

/// A map version as listed.
#[derive(Debug, Serialize, ToSchema)]
pub struct MapVersionView {
    /// The name.
    pub name: String,
    /// The version under the name (1, 2, ...).
    pub version: u32,
    /// x of node (0, 0).
    pub origin_x: f64,
    /// y of node (0, 0).
    pub origin_y: f64,
    /// Node spacing, in the state's units.
    pub resolution: f64,
    /// Nodes along x.
    pub cols: u32,
    /// Nodes along y.
    pub rows: u32,
    /// `[x_min, x_max, y_min, y_max]`: outside it the map has no features.
    pub extent: [f64; 4],
    /// `[lowest, highest]` height.
    pub height_range: [f64; 2],
    /// Hex SHA-256 of the uploaded body.
    pub sha256: String,
    /// Bytes of stored heights.
    pub size_bytes: u64,
    /// Upload time, RFC 3339.
    pub created_at: String,
    /// The newest version of the name, the one a bare name resolves to.
    pub latest: bool,
}

impl From<MapInfo> for MapVersionView {
    fn from(m: MapInfo) -> Self {
        let g = m.geometry;
        Self {
            name: m.name,
            version: m.version,
            origin_x: g.origin_x,
            origin_y: g.origin_y,
            resolution: g.resolution,
            cols: g.cols,
            rows: g.rows,
            extent: g.extent(),
            height_range: m.height_range,
            sha256: m.sha256,
            size_bytes: m.size_bytes,
            created_at: rfc3339(m.created_ms),
            latest: m.latest,
        }
    }
}

/// `GET /v1/maps/{name}`: the version asked for (the newest unless `name@version`) and every
/// version of the name.
#[derive(Debug, Serialize, ToSchema)]
pub struct MapView {
    /// The version asked for.
    pub map: MapVersionView,
    /// Every version, oldest first.
    pub versions: Vec<MapVersionView>,
}

/// Upload an elevation raster as the next version of `name`, all or nothing.
#[utoipa::path(
    put,
    path = "/v1/maps/{name}",
    tag = "maps",
    params(
        ("name" = String, Path, description = "map name: 1–128 bytes of [A-Za-z0-9._-]"),
        ("origin_x" = Option<f64>, Query, description = ".npy only: x of element [0, 0]"),
        ("origin_y" = Option<f64>, Query, description = ".npy only: y of element [0, 0]"),
        ("resolution" = Option<f64>, Query, description = ".npy only: node spacing"),
    ),
    request_body(content(
            (Vec<u8> = "application/x-causalnav-elevation"),
            (Vec<u8> = "application/octet-stream"),
            (Vec<u8> = "application/x-npy"),
            (Vec<u8> = "image/tiff"),
        ), description = "causalnav's raw layout (`CNELEV01`, u32 cols and rows, f64 origin_x, origin_y and resolution, then cols·rows little-endian f32 heights row by row; as application/x-causalnav-elevation or application/octet-stream), a NumPy .npy of a C-order 2-D <f4 or <f8 array of shape (rows, cols) with the georeference in the query, or a single-band north-up GeoTIFF (image/tiff) georeferenced by its ModelPixelScale and ModelTiepoint tags (docs/design.md §2.1, §5.1f)"),
    responses(
        (status = 201, description = "Stored as the next version", body = MapVersionView),
        (status = 400, description = "An invalid map (the node or header field named); nothing stored"),
        (status = 413, description = "Body over the upload limit, or more nodes than allowed; nothing stored"),
        (status = 415, description = "Unsupported content type"),
    ),
    security(("bearer" = ["admin"]))
)]
pub async fn put_map(
    State(service): State<Service>,
    Path(name): Path<String>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
    body: axum::body::Body,
) -> Result<(StatusCode, Json<MapVersionView>), ApiError> {
    let content_type = headers
        .get(axum::http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok());
    let info = service
        .put_map(
            &name,
            content_type,
            query.as_deref(),
            body.into_data_stream(),
        )
        .await?;
    Ok((StatusCode::CREATED, Json(info.into())))
}

/// List maps (each name's newest version).
#[utoipa::path(get, path = "/v1/maps", tag = "maps",
    responses((status = 200, body = Vec<MapVersionView>)), security(("bearer" = ["admin"])))]
pub async fn list_maps(
    State(service): State<Service>,
) -> Result<Json<Vec<MapVersionView>>, ApiError> {
    let list = service.list_maps().await?;
    Ok(Json(list.into_iter().map(Into::into).collect()))
}

/// Describe a map version (the newest, or `name@version`) and list the name's versions.
#[utoipa::path(get, path = "/v1/maps/{name}", tag = "maps",
    params(("name" = String, Path, description = "map name, or name@version")),
    responses((status = 200, body = MapView), (status = 404, description = "no such map or version")),
    security(("bearer" = ["admin"])))]
pub async fn get_map(
    State(service): State<Service>,
    Path(name): Path<String>,
) -> Result<Json<MapView>, ApiError> {
    let (shown, versions) = service.map_versions(&name).await?;
    Ok(Json(MapView {
        map: shown.into(),
        versions: versions.into_iter().map(Into::into).collect(),
    }))
}
