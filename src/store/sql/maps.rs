//! Elevation map versions and their heights, stored in chunks (docs/design.md §5.1f).
use super::statements;
use super::{not_found, Column, Dialect, SqlStore};
use crate::store::backend::MapStore;
use crate::store::error::StoreError;
use crate::store::types::*;
use async_trait::async_trait;
use causalnav_core::terrain::{ElevationMap, MapGeometry};
use sqlx::{ColumnIndex, Encode, Executor, Row, Type};

/// Nodes per stored chunk: 4 MiB of heights, far below either engine's limit on one value, and
/// few enough rows that a 2²⁸-node map is 256 of them.
pub const MAP_CHUNK_NODES: usize = 1 << 20;

#[async_trait]
impl<DB> MapStore for SqlStore<DB>
where
    DB: Dialect,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    for<'a> &'a str: ColumnIndex<DB::Row> + Encode<'a, DB> + Type<DB>,
    String: Column<DB>,
    i64: Column<DB>,
    f64: Column<DB>,
    bool: Column<DB>,
    Vec<u8>: Column<DB>,
    Option<String>: Column<DB>,
    Option<f64>: Column<DB>,
    Option<Vec<u8>>: Column<DB>,
{
    async fn put_map(&self, new: NewMap<'_>) -> Result<MapInfo, StoreError> {
        let now = self.now();
        let g = new.map.geometry();
        let heights = new.map.heights();
        let (lo, hi) = heights
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &h| {
                (lo.min(h), hi.max(h))
            });
        let mut tx = self.begin_write().await?;
        sqlx::query(statements::ENSURE_MAP_NAME)
            .bind(new.name)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        let latest: i64 = sqlx::query(DB::LOCK_MAP_NAME)
            .bind(new.name)
            .fetch_one(&mut *tx)
            .await?
            .try_get("latest_version")?;
        let version = latest + 1;
        sqlx::query(statements::INSERT_MAP_VERSION)
            .bind(new.name)
            .bind(version)
            .bind(g.origin_x)
            .bind(g.origin_y)
            .bind(g.resolution)
            .bind(i64::from(g.cols))
            .bind(i64::from(g.rows))
            .bind(f64::from(lo))
            .bind(f64::from(hi))
            .bind(new.sha256)
            .bind(4 * heights.len() as i64)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        // One chunk's bytes at a time, so a write holds at most 4 MiB beside the map itself.
        for (seq, chunk) in heights.chunks(MAP_CHUNK_NODES).enumerate() {
            let bytes: Vec<u8> = chunk.iter().flat_map(|h| h.to_le_bytes()).collect();
            sqlx::query(statements::INSERT_MAP_CHUNK)
                .bind(new.name)
                .bind(version)
                .bind(seq as i64)
                .bind(bytes)
                .execute(&mut *tx)
                .await?;
        }
        sqlx::query(statements::MOVE_MAP_NAME)
            .bind(new.name)
            .bind(version)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        let row = sqlx::query(statements::GET_MAP_VERSION)
            .bind(new.name)
            .bind(version)
            .fetch_one(&mut *tx)
            .await?;
        let info = read_map::<DB>(&row)?;
        tx.commit().await?;
        Ok(info)
    }

    async fn list_maps(&self) -> Result<Vec<MapInfo>, StoreError> {
        let rows = sqlx::query(statements::LIST_LATEST_MAPS)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(read_map::<DB>).collect()
    }

    async fn get_map(&self, name: &str, version: Option<u32>) -> Result<MapInfo, StoreError> {
        let row = match version {
            None => {
                sqlx::query(statements::GET_LATEST_MAP)
                    .bind(name)
                    .fetch_optional(&self.pool)
                    .await?
            }
            Some(v) => {
                sqlx::query(statements::GET_MAP_VERSION)
                    .bind(name)
                    .bind(i64::from(v))
                    .fetch_optional(&self.pool)
                    .await?
            }
        };
        let row = row.ok_or_else(|| match version {
            None => not_found("map", name),
            Some(v) => not_found("map version", format!("{name}@{v}")),
        })?;
        read_map::<DB>(&row)
    }

    async fn list_map_versions(&self, name: &str) -> Result<Vec<MapInfo>, StoreError> {
        let rows = sqlx::query(statements::LIST_MAP_VERSIONS)
            .bind(name)
            .fetch_all(&self.pool)
            .await?;
        if rows.is_empty() {
            return Err(not_found("map", name));
        }
        rows.iter().map(read_map::<DB>).collect()
    }

    async fn load_map(&self, name: &str, version: u32) -> Result<ElevationMap, StoreError> {
        let info = self.get_map(name, Some(version)).await?;
        let nodes = info.geometry.nodes();
        let mut heights = Vec::with_capacity(nodes);
        let rows = sqlx::query(statements::LOAD_MAP_CHUNKS)
            .bind(name)
            .bind(i64::from(version))
            .fetch_all(&self.pool)
            .await?;
        for (k, row) in rows.iter().enumerate() {
            let seq: i64 = row.try_get("seq")?;
            let bytes: Vec<u8> = row.try_get("heights")?;
            if seq != k as i64 || !bytes.len().is_multiple_of(4) {
                return Err(StoreError::corrupt(
                    "map heights",
                    format!("chunk {seq} of {name}@{version} is out of order or not f32s"),
                ));
            }
            heights.extend(
                bytes
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            );
        }
        ElevationMap::new(info.geometry, heights)
            .map_err(|e| StoreError::corrupt("map heights", format!("{name}@{version}: {e}")))
    }
}

/// A `map_versions` row joined with its name's pointer.
fn read_map<DB>(r: &DB::Row) -> Result<MapInfo, StoreError>
where
    DB: Dialect,
    for<'a> &'a str: ColumnIndex<DB::Row>,
    String: Column<DB>,
    i64: Column<DB>,
    f64: Column<DB>,
    bool: Column<DB>,
{
    let int = |what: &'static str, v: i64| -> Result<u32, StoreError> {
        u32::try_from(v).map_err(|e| StoreError::corrupt(what, e))
    };
    let geometry = MapGeometry {
        origin_x: r.try_get("origin_x")?,
        origin_y: r.try_get("origin_y")?,
        resolution: r.try_get("resolution")?,
        cols: int("map cols", r.try_get("cols")?)?,
        rows: int("map rows", r.try_get("rows")?)?,
    };
    let size: i64 = r.try_get("size_bytes")?;
    Ok(MapInfo {
        name: r.try_get("name")?,
        version: int("map version", r.try_get("version")?)?,
        geometry,
        height_range: [r.try_get("height_min")?, r.try_get("height_max")?],
        sha256: r.try_get("sha256")?,
        size_bytes: u64::try_from(size).map_err(|e| StoreError::corrupt("map size", e))?,
        created_ms: r.try_get("created_ms")?,
        latest: r.try_get("is_latest")?,
    })
}
