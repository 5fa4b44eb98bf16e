//! Elevation maps as a resource (docs/design.md §5.1f): upload a raster as the next immutable
//! version of a name, list and describe versions, and load a version for planning and queries.
use std::sync::{Arc, Mutex};

use bytes::Bytes;
use futures::{Stream, StreamExt};
use serde::Deserialize;
use sha2::{Digest, Sha256};

use super::{Service, ServiceError};
use crate::store::{MapInfo, MapRef, NewMap};
use causalnav_core::terrain::{ElevationMap, RasterDecoder, RasterFormat, MAX_MAP_NODES};

/// Content type of causalnav's raw raster layout (docs/design.md §2.1).
pub const RAW_MAP_CONTENT_TYPE: &str = "application/x-causalnav-elevation";
/// Content type of a GeoTIFF raster.
pub const GEOTIFF_CONTENT_TYPE: &str = "image/tiff";

/// Content type of a NumPy `.npy` raster.
pub const NPY_CONTENT_TYPE: &str = "application/x-npy";

/// Maps kept decoded in memory, newest use last; each is at most 1 GiB, typically a few MiB.
const MAP_CACHE_ENTRIES: usize = 4;

/// The georeference of a `.npy` upload, from the query (`.npy` carries none).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct NpyQuery {
    origin_x: f64,
    origin_y: f64,
    resolution: f64,
}

/// One decoded map version in the cache.
struct CachedMap {
    name: String,
    version: u32,
    map: Arc<ElevationMap>,
}

/// Decoded maps by `(name, version)`, so that queries and jobs do not reassemble a map per use;
/// the least recently used is dropped first.
#[derive(Default)]
pub struct MapCache {
    entries: Mutex<Vec<CachedMap>>,
}

impl std::fmt::Debug for MapCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.entries.lock().map_or(0, |e| e.len());
        f.debug_struct("MapCache").field("entries", &n).finish()
    }
}

impl MapCache {
    fn get(&self, name: &str, version: u32) -> Option<Arc<ElevationMap>> {
        let mut entries = self.entries.lock().ok()?;
        let k = entries
            .iter()
            .position(|e| e.name == name && e.version == version)?;
        let hit = entries.remove(k);
        let map = hit.map.clone();
        entries.push(hit);
        Some(map)
    }

    fn put(&self, name: &str, version: u32, map: Arc<ElevationMap>) {
        if let Ok(mut entries) = self.entries.lock() {
            entries.retain(|e| !(e.name == name && e.version == version));
            if entries.len() >= MAP_CACHE_ENTRIES {
                entries.remove(0);
            }
            entries.push(CachedMap {
                name: name.to_owned(),
                version,
                map,
            });
        }
    }
}

/// How a map body is laid out, from its content type and query.
fn raster_format(
    content_type: Option<&str>,
    query: Option<&str>,
) -> Result<RasterFormat, ServiceError> {
    let query = query.unwrap_or("");
    // A self-georeferenced body takes no query parameters.
    let without_query = |layout: &str, format: RasterFormat| {
        if query.is_empty() {
            Ok(format)
        } else {
            Err(ServiceError::invalid(
                "query",
                format!(
                    "{layout} carries its own georeference; query parameters are for .npy only"
                ),
            ))
        }
    };
    match crate::ingest::media_type(content_type).as_str() {
        RAW_MAP_CONTENT_TYPE | "application/octet-stream" => {
            without_query("the raw layout", RasterFormat::Raw)
        }
        GEOTIFF_CONTENT_TYPE | "image/geotiff" => {
            without_query("a GeoTIFF", RasterFormat::GeoTiff)
        }
        NPY_CONTENT_TYPE | "application/npy" => {
            let q: NpyQuery = serde_urlencoded::from_str(query).map_err(|e| {
                ServiceError::invalid(
                    "query",
                    format!("a .npy map needs origin_x, origin_y and resolution: {e}"),
                )
            })?;
            Ok(RasterFormat::Npy {
                origin_x: q.origin_x,
                origin_y: q.origin_y,
                resolution: q.resolution,
            })
        }
        _ => Err(ServiceError::UnsupportedMediaType {
            content_type: content_type.unwrap_or("none").to_owned(),
            expected: "application/x-causalnav-elevation (or application/octet-stream), application/x-npy or image/tiff (GeoTIFF)",
        }),
    }
}

impl Service {
    /// Decode, check and store a raster body as the next version of `name` (docs/design.md
    /// §5.1f). Nothing is stored unless the whole body is a valid map.
    pub async fn put_map<S, E>(
        &self,
        name: &str,
        content_type: Option<&str>,
        query: Option<&str>,
        body: S,
    ) -> Result<MapInfo, ServiceError>
    where
        S: Stream<Item = Result<Bytes, E>> + Send,
        E: std::fmt::Display,
    {
        crate::store::check_name(name).map_err(|reason| {
            ServiceError::invalid("name", format!("map name `{name}` {reason}"))
        })?;
        let format = raster_format(content_type, query)?;
        let limit = self.inner.limits.max_upload_bytes;
        // A map's heights are 4 bytes each; its header is never above the body limit either.
        let max_nodes = MAX_MAP_NODES.min(limit / 4);
        let mut decoder = RasterDecoder::new(format, max_nodes);
        let mut hasher = Sha256::new();
        let mut received = 0u64;
        let mut body = std::pin::pin!(body);
        while let Some(piece) = body.next().await {
            let piece = piece.map_err(|e| ServiceError::invalid("body", e.to_string()))?;
            received += piece.len() as u64;
            if received > limit {
                return Err(ServiceError::PayloadTooLarge { limit_bytes: limit });
            }
            hasher.update(&piece);
            decoder.push(&piece)?;
        }
        let map = decoder.finish()?;
        let sha256 = crate::ingest::hex_digest(hasher);
        let info = self
            .inner
            .store
            .put_map(NewMap {
                name,
                map: &map,
                sha256: &sha256,
            })
            .await?;
        self.inner.maps.put(&info.name, info.version, Arc::new(map));
        Ok(info)
    }

    /// The newest version of every map.
    pub async fn list_maps(&self) -> Result<Vec<MapInfo>, ServiceError> {
        Ok(self.inner.store.list_maps().await?)
    }

    /// One map's newest version and every version, oldest first.
    pub async fn map_versions(&self, name: &str) -> Result<(MapInfo, Vec<MapInfo>), ServiceError> {
        // A reference that cannot name a map names none: not found, as a missing name is.
        let r = MapRef::parse(name).map_err(|_| crate::store::StoreError::NotFound {
            what: "map",
            id: name.to_owned(),
        })?;
        let versions = self.inner.store.list_map_versions(&r.name).await?;
        let shown = match r.version {
            None => versions.iter().find(|v| v.latest),
            Some(v) => versions.iter().find(|m| m.version == v),
        }
        .cloned()
        .ok_or_else(|| crate::store::StoreError::NotFound {
            what: "map version",
            id: r.to_string(),
        })?;
        Ok((shown, versions))
    }

    /// A map version, decoded: from the cache, or reassembled from the store once.
    pub async fn load_map(&self, r: &MapRef) -> Result<(MapInfo, Arc<ElevationMap>), ServiceError> {
        let info = self.inner.store.get_map(&r.name, r.version).await?;
        if let Some(map) = self.inner.maps.get(&info.name, info.version) {
            return Ok((info, map));
        }
        let map = Arc::new(self.inner.store.load_map(&info.name, info.version).await?);
        self.inner.maps.put(&info.name, info.version, map.clone());
        Ok((info, map))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_refs_parse_and_refuse_bad_names() {
        let r = MapRef::parse("hills@3").unwrap();
        assert_eq!((r.name.as_str(), r.version), ("hills", Some(3)));
        assert_eq!(r.to_string(), "hills@3");
        assert_eq!(MapRef::parse("hills").unwrap().version, None);
        for (bad, says) in [
            ("", "must not be empty"),
            ("a/b", "may contain only"),
            ("h@x", "version number"),
            ("@2", "must not be empty"),
        ] {
            let e = MapRef::parse(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn formats_follow_the_content_type() {
        assert_eq!(
            raster_format(Some(RAW_MAP_CONTENT_TYPE), None).unwrap(),
            RasterFormat::Raw
        );
        assert_eq!(
            raster_format(
                Some("application/x-npy"),
                Some("origin_x=1&origin_y=-2&resolution=0.5")
            )
            .unwrap(),
            RasterFormat::Npy {
                origin_x: 1.0,
                origin_y: -2.0,
                resolution: 0.5
            }
        );
        assert!(matches!(
            raster_format(Some("application/x-npy"), Some("origin_x=1&origin_y=2")),
            Err(ServiceError::InvalidArgument { .. })
        ));
        assert!(matches!(
            raster_format(
                Some("application/x-npy"),
                Some("origin_x=1&origin_y=2&resolution=1&crs=x")
            ),
            Err(ServiceError::InvalidArgument { .. })
        ));
        assert!(matches!(
            raster_format(Some(RAW_MAP_CONTENT_TYPE), Some("origin_x=1")),
            Err(ServiceError::InvalidArgument { .. })
        ));
        assert_eq!(
            raster_format(Some("image/tiff"), None).ok(),
            Some(RasterFormat::GeoTiff)
        );
        assert!(matches!(
            raster_format(Some("image/tiff"), Some("resolution=1")),
            Err(ServiceError::InvalidArgument { .. })
        ));
        assert!(matches!(
            raster_format(Some("image/png"), None),
            Err(ServiceError::UnsupportedMediaType { .. })
        ));
    }
}
