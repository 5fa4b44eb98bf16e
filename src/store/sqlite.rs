//! The SQLite store: one file in WAL mode, the default engine (docs/design.md §5).
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use std::str::FromStr;

/// SQLite's statements that differ from PostgreSQL's.
mod sql {
    use crate::store::sql_impl::{dataset_cols, job_cols};

    /// SQLite has one writer; taking the write lock up front means a transaction never fails
    /// half-way with `SQLITE_BUSY` when it first writes, and it makes claims single-writer.
    pub const BEGIN_WRITE: &str = "BEGIN IMMEDIATE";
    /// The `BEGIN IMMEDIATE` lock already excludes other writers.
    pub const LOCK_DATASET: &str =
        concat!("SELECT ", dataset_cols!(), " FROM datasets WHERE id = $1");
    pub const LOCK_NAME: &str = "SELECT current_version FROM policy_names WHERE name = $1";
    pub const CLAIM: &str = concat!(
        "UPDATE jobs SET status = 'running', stage = 'claimed', lease_owner = $1, ",
        "lease_expires_ms = $2, attempts = attempts + 1, started_ms = COALESCE(started_ms, $3), ",
        "updated_ms = $3 WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ",
        "OR (status = 'running' AND lease_expires_ms < $3) ORDER BY created_ms, id LIMIT 1) ",
        "RETURNING ",
        job_cols!()
    );
}

/// Waiting writers retry for this long before failing with "database is locked"; an upload holds
/// the write lock for its whole (streamed) duration.
const BUSY_TIMEOUT: Duration = Duration::from_secs(60);

/// The SQLite implementation of `Store`.
#[derive(Debug, Clone)]
pub struct SqliteStore {
    pool: sqlx::SqlitePool,
}

impl SqliteStore {
    /// Open (creating if missing) the database at a `sqlite:` URL and run the migrations.
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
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
        sqlx::migrate!("migrations/sqlite").run(&pool).await?;
        Ok(Self { pool })
    }

    /// The underlying pool.
    pub fn pool(&self) -> &sqlx::SqlitePool {
        &self.pool
    }
}

crate::store::sql_impl::sql_store!(SqliteStore, SqliteUpload, sqlx::Sqlite, Engine::Sqlite, sql);
