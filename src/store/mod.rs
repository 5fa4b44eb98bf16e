//! Durable store (docs/design.md §5.4): one trait per aggregate (datasets, the job queue,
//! policies, moment fields) under the `Store` umbrella, with SQLite (WAL, the default) and
//! PostgreSQL implementations picked by the URL scheme in `connect`.
//!
//! Transitions are stored packed by column, one database row per chunk of up to `CHUNK_ROWS`
//! transitions (`chunk.rs`); jobs carry a lease for at-most-one live worker; policy versions are
//! immutable and a name's pointer moves to a new version in the publishing transaction.

mod backend;
mod chunk;
mod clock;
mod error;
mod postgres;
mod sql;
mod sqlite;
mod types;

pub use backend::{
    DatasetStore, JobQueue, MapStore, MomentFieldStore, PolicyStore, Store, StoreBackend,
    UploadBegin, UploadTx,
};
pub use chunk::{ChunkStats, TransitionChunk, CHUNK_ROWS};
pub use clock::{now_ms, Clock, ManualClock, SystemClock};
pub use error::StoreError;
pub use postgres::PostgresStore;
pub use sqlite::SqliteStore;
pub use types::*;

use std::sync::Arc;

/// Open the store a URL names: `sqlite:path` (created if missing) or `postgres://…` /
/// `postgresql://…`. Migrations run before it returns. The store reads the wall clock.
pub async fn connect(url: &str) -> Result<Arc<dyn Store>, StoreError> {
    connect_with_clock(url, Arc::new(SystemClock)).await
}

/// As `connect`, with the clock every timestamp and lease of the store is read from.
pub async fn connect_with_clock(
    url: &str,
    clock: Arc<dyn Clock>,
) -> Result<Arc<dyn Store>, StoreError> {
    if url.starts_with("sqlite:") {
        Ok(Arc::new(SqliteStore::connect_with_clock(url, clock).await?))
    } else if url.starts_with("postgres://") || url.starts_with("postgresql://") {
        Ok(Arc::new(
            PostgresStore::connect_with_clock(url, clock).await?,
        ))
    } else {
        Err(StoreError::UnsupportedUrl {
            url: redact_password(url),
        })
    }
}

/// The URL with any `user:password@` password replaced, for error messages and logs.
pub fn redact_password(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let Some((userinfo, host)) = rest.split_once('@') else {
        return url.to_string();
    };
    match userinfo.split_once(':') {
        Some((user, _)) => format!("{scheme}://{user}:***@{host}"),
        None => url.to_string(),
    }
}
