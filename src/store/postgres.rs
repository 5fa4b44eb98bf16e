//! The PostgreSQL store: several `serve` replicas may share one database (docs/design.md §5).
use super::clock::{Clock, SystemClock};
use super::error::StoreError;
use super::sql::statements::{dataset_cols, job_cols};
use super::sql::{migrator, Dialect, SqlStore};
use super::types::Engine;
use sqlx::postgres::{PgConnectOptions, PgPoolOptions, PgQueryResult, Postgres};
use std::str::FromStr;
use std::sync::Arc;

impl Dialect for Postgres {
    const ENGINE: Engine = Engine::Postgres;
    /// Read committed; row locks below do the excluding.
    const BEGIN_WRITE: &'static str = "BEGIN";
    /// Serialises uploads to one dataset, so row numbering, statistics and idempotency keys
    /// stay consistent across replicas.
    const LOCK_DATASET: &'static str = concat!(
        "SELECT ",
        dataset_cols!(),
        " FROM datasets WHERE id = $1 FOR UPDATE"
    );
    /// Serialises publishers of one name, so versions are dense and the pointer moves in order.
    const LOCK_NAME: &'static str =
        "SELECT current_version FROM policy_names WHERE name = $1 FOR UPDATE";
    /// Serialises uploaders of one map name, as `LOCK_NAME` does for policies.
    const LOCK_MAP_NAME: &'static str =
        "SELECT latest_version FROM map_names WHERE name = $1 FOR UPDATE";
    const MIGRATIONS: [&'static str; 3] = [
        include_str!("../../migrations/postgres/0001_init.sql"),
        include_str!("../../migrations/postgres/0002_maps.sql"),
        include_str!("../../migrations/postgres/0003_terminal.sql"),
    ];
    /// `SKIP LOCKED`: concurrent claimers on other replicas pass over a row being claimed, and
    /// the re-check under the row lock excludes a job another claimer just took.
    const CLAIM: &'static str = concat!(
        "UPDATE jobs SET status = 'running', stage = 'claimed', lease_owner = $1, ",
        "lease_expires_ms = $2, attempts = attempts + 1, started_ms = COALESCE(started_ms, $3), ",
        "updated_ms = $3 WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ",
        "OR (status = 'running' AND lease_expires_ms < $3) ORDER BY created_ms, id LIMIT 1 ",
        "FOR UPDATE SKIP LOCKED) RETURNING ",
        job_cols!()
    );

    fn rows_affected(result: &PgQueryResult) -> u64 {
        result.rows_affected()
    }
}

/// The PostgreSQL implementation of the store.
pub type PostgresStore = SqlStore<Postgres>;

impl SqlStore<Postgres> {
    /// Connect to a `postgres://` URL (a schema may be chosen with
    /// `?options[search_path]=name`) and run the migrations. The store reads the wall clock.
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
        Self::connect_with(PgConnectOptions::from_str(url)?).await
    }

    /// As `connect`, with the clock every timestamp and lease of the store is read from.
    pub async fn connect_with_clock(url: &str, clock: Arc<dyn Clock>) -> Result<Self, StoreError> {
        Self::connect_with_options(PgConnectOptions::from_str(url)?, clock).await
    }

    /// Connect with explicit options and run the migrations. The store reads the wall clock.
    pub async fn connect_with(options: PgConnectOptions) -> Result<Self, StoreError> {
        Self::connect_with_options(options, Arc::new(SystemClock)).await
    }

    /// As `connect_with`, with the clock every timestamp and lease of the store is read from.
    pub async fn connect_with_options(
        options: PgConnectOptions,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, StoreError> {
        let pool = PgPoolOptions::new()
            .max_connections(8)
            .connect_with(options)
            .await?;
        migrator::<Postgres>().run(&pool).await?;
        Ok(Self::from_pool(pool, clock))
    }
}
