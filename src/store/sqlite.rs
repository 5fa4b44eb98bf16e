//! The SQLite store: one file in WAL mode, the default engine (docs/design.md §5).
use super::clock::{Clock, SystemClock};
use super::error::StoreError;
use super::sql::statements::{dataset_cols, job_cols};
use super::sql::{migrator, Dialect, SqlStore};
use super::types::Engine;
use sqlx::sqlite::{
    Sqlite, SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteQueryResult,
    SqliteSynchronous,
};
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

impl Dialect for Sqlite {
    const ENGINE: Engine = Engine::Sqlite;
    /// SQLite has one writer; taking the write lock up front means a transaction never fails
    /// half-way with `SQLITE_BUSY` when it first writes, and it makes claims single-writer.
    const BEGIN_WRITE: &'static str = "BEGIN IMMEDIATE";
    /// The `BEGIN IMMEDIATE` lock already excludes other writers.
    const LOCK_DATASET: &'static str =
        concat!("SELECT ", dataset_cols!(), " FROM datasets WHERE id = $1");
    const LOCK_NAME: &'static str = "SELECT current_version FROM policy_names WHERE name = $1";
    const MIGRATIONS: [&'static str; 3] = [
        include_str!("../../migrations/sqlite/0001_init.sql"),
        include_str!("../../migrations/sqlite/0002_maps.sql"),
        include_str!("../../migrations/sqlite/0003_terminal.sql"),
    ];
    const LOCK_MAP_NAME: &'static str = "SELECT latest_version FROM map_names WHERE name = $1";
    const CLAIM: &'static str = concat!(
        "UPDATE jobs SET status = 'running', stage = 'claimed', lease_owner = $1, ",
        "lease_expires_ms = $2, attempts = attempts + 1, started_ms = COALESCE(started_ms, $3), ",
        "updated_ms = $3 WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ",
        "OR (status = 'running' AND lease_expires_ms < $3) ORDER BY created_ms, id LIMIT 1) ",
        "RETURNING ",
        job_cols!()
    );

    fn rows_affected(result: &SqliteQueryResult) -> u64 {
        result.rows_affected()
    }
}

/// Waiting writers retry for this long before failing with "database is locked"; an upload holds
/// the write lock for its whole (streamed) duration.
const BUSY_TIMEOUT: Duration = Duration::from_secs(60);

/// The SQLite implementation of the store.
pub type SqliteStore = SqlStore<Sqlite>;

impl SqlStore<Sqlite> {
    /// Open (creating if missing) the database at a `sqlite:` URL and run the migrations. The
    /// store reads the wall clock.
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
        Self::connect_with_clock(url, Arc::new(SystemClock)).await
    }

    /// As `connect`, with the clock every timestamp and lease of the store is read from.
    pub async fn connect_with_clock(url: &str, clock: Arc<dyn Clock>) -> Result<Self, StoreError> {
        let memory = url.contains(":memory:") || url.contains("mode=memory");
        let options = SqliteConnectOptions::from_str(url)?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(BUSY_TIMEOUT)
            .foreign_keys(true);
        // An in-memory database exists per connection, so it must be a pool of one.
        let max = if memory { 1 } else { 8 };
        let pool = SqlitePoolOptions::new()
            .max_connections(max)
            .connect_with(options)
            .await?;
        migrator::<Sqlite>().run(&pool).await?;
        Ok(Self::from_pool(pool, clock))
    }
}
