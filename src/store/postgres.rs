//! The PostgreSQL store: several `serve` replicas may share one database (docs/design.md §5).
use sqlx::postgres::{PgConnectOptions, PgPoolOptions};
use std::str::FromStr;

/// PostgreSQL's statements that differ from SQLite's.
mod sql {
    use crate::store::sql_impl::{dataset_cols, job_cols};

    /// Read committed; row locks below do the excluding.
    pub const BEGIN_WRITE: &str = "BEGIN";
    /// Serialises uploads to one dataset, so row numbering, statistics and idempotency keys
    /// stay consistent across replicas.
    pub const LOCK_DATASET: &str = concat!(
        "SELECT ",
        dataset_cols!(),
        " FROM datasets WHERE id = $1 FOR UPDATE"
    );
    /// Serialises publishers of one name, so versions are dense and the pointer moves in order.
    pub const LOCK_NAME: &str =
        "SELECT current_version FROM policy_names WHERE name = $1 FOR UPDATE";
    /// `SKIP LOCKED`: concurrent claimers on other replicas pass over a row being claimed, and
    /// the re-check under the row lock excludes a job another claimer just took.
    pub const CLAIM: &str = concat!(
        "UPDATE jobs SET status = 'running', stage = 'claimed', lease_owner = $1, ",
        "lease_expires_ms = $2, attempts = attempts + 1, started_ms = COALESCE(started_ms, $3), ",
        "updated_ms = $3 WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ",
        "OR (status = 'running' AND lease_expires_ms < $3) ORDER BY created_ms, id LIMIT 1 ",
        "FOR UPDATE SKIP LOCKED) RETURNING ",
        job_cols!()
    );
}

/// The PostgreSQL implementation of `Store`.
#[derive(Debug, Clone)]
pub struct PostgresStore {
    pool: sqlx::PgPool,
}

impl PostgresStore {
    /// Connect to a `postgres://` URL (a schema may be chosen with
    /// `?options[search_path]=name`) and run the migrations.
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
        Self::connect_with(PgConnectOptions::from_str(url)?).await
    }

    /// Connect with explicit options and run the migrations.
    pub async fn connect_with(options: PgConnectOptions) -> Result<Self, StoreError> {
        let pool = PgPoolOptions::new()
            .max_connections(8)
            .connect_with(options)
            .await?;
        sqlx::migrate!("migrations/postgres").run(&pool).await?;
        Ok(Self { pool })
    }

    /// The underlying pool.
    pub fn pool(&self) -> &sqlx::PgPool {
        &self.pool
    }
}

crate::store::sql_impl::sql_store!(
    PostgresStore,
    PostgresUpload,
    sqlx::Postgres,
    Engine::Postgres,
    sql
);
