//! The SQL store, one body of code for SQLite and PostgreSQL: `SqlStore<DB>` is generic over the
//! sqlx database, and `Dialect` is what differs between the engines (the statements that lock,
//! the engine's name, and how a statement reports the rows it changed). The statements both
//! engines share are in `statements`.
//!
//! Every generic impl repeats the same `where` clause: Rust does not carry bounds like
//! `String: Column<DB>` from one item to another, so each impl states the sqlx capabilities it
//! uses, and both engines meet them.
mod datasets;
mod fields;
mod jobs;
mod maps;
mod policies;
mod rows;
pub(crate) mod statements;

use crate::store::backend::StoreBackend;
use crate::store::chunk::pack_f64;
use crate::store::clock::Clock;
use crate::store::error::StoreError;
use crate::store::types::*;
use async_trait::async_trait;
use rows::{encode_field, to_json, DatasetParts, FieldParts, JobParts, VersionParts};
use sqlx::{ColumnIndex, Database, Decode, Encode, Executor, IntoArguments, Pool, Row, Type};
use std::sync::Arc;
use uuid::Uuid;

/// What differs between the engines, implemented by `sqlx::Sqlite` (sqlite.rs) and
/// `sqlx::Postgres` (postgres.rs).
pub trait Dialect: Database<Arguments: IntoArguments<Self>> {
    /// The engine `StoreBackend::engine` reports.
    const ENGINE: Engine;
    /// Opens every transaction that writes.
    const BEGIN_WRITE: &'static str;
    /// `SELECT` a dataset row by id (`$1`) and hold it against other uploads until the
    /// transaction ends.
    const LOCK_DATASET: &'static str;
    /// Lock a policy name's pointer row (`$1`) against other publishers of the name.
    const LOCK_NAME: &'static str;
    /// Claim the oldest queued or lease-expired running job for owner `$1` with lease expiry
    /// `$2` at time `$3`, `RETURNING` the job's columns.
    const CLAIM: &'static str;

    /// The engine's migrations (`migrations/<engine>/000N_<name>.sql`, in the order of
    /// [`MIGRATION_NAMES`]), compiled into the binary.
    const MIGRATIONS: [&'static str; MIGRATION_NAMES.len()];
    /// Lock a map name's row (`$1`) against other uploaders of the name.
    const LOCK_MAP_NAME: &'static str;

    /// How many rows a statement changed; sqlx has no engine-independent accessor.
    fn rows_affected(result: &Self::QueryResult) -> u64;
}

/// The migrations' descriptions, version 1 first: file `000N_<name>.sql` is version N.
pub const MIGRATION_NAMES: [&str; 3] = ["init", "maps", "terminal"];

/// The engine's migrations, built at run time from the SQL compiled into the binary rather
/// than by `sqlx::migrate!`: that macro would make every build compile both SQL drivers (and
/// SQLite's C source) a second time, for the host. The versions, the descriptions and the
/// checksums (SHA-384 of the SQL) are the ones the macro records for the files, so stores
/// created by earlier builds open unchanged and take the later migrations.
pub fn migrator<DB: Dialect>() -> sqlx::migrate::Migrator {
    use sqlx::migrate::{Migration, MigrationType, Migrator};
    use sqlx::SqlSafeStr;
    Migrator::with_migrations(
        MIGRATION_NAMES
            .iter()
            .zip(DB::MIGRATIONS)
            .zip(1..)
            .map(|((name, sql), version)| {
                Migration::new(
                    version,
                    (*name).into(),
                    MigrationType::Simple,
                    sql.into_sql_str(),
                    false,
                )
            })
            .collect(),
    )
}

/// A Rust type the store binds as a parameter and reads back from a column on engine `DB`.
pub trait Column<DB: Database>: for<'q> Encode<'q, DB> + for<'r> Decode<'r, DB> + Type<DB> {}

impl<DB: Database, T> Column<DB> for T where
    T: for<'q> Encode<'q, DB> + for<'r> Decode<'r, DB> + Type<DB>
{
}

/// The store on one SQL engine: `SqliteStore` or `PostgresStore`.
pub struct SqlStore<DB: Database> {
    pool: Pool<DB>,
    clock: Arc<dyn Clock>,
}

impl<DB: Database> Clone for SqlStore<DB> {
    fn clone(&self) -> Self {
        Self {
            pool: self.pool.clone(),
            clock: self.clock.clone(),
        }
    }
}

impl<DB: Database> std::fmt::Debug for SqlStore<DB> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SqlStore")
            .field("pool", &self.pool)
            .field("clock", &self.clock)
            .finish()
    }
}

impl<DB: Database> SqlStore<DB> {
    /// A store on a pool whose migrations have run, reading the time from `clock`.
    pub(crate) fn from_pool(pool: Pool<DB>, clock: Arc<dyn Clock>) -> Self {
        Self { pool, clock }
    }

    /// The time now by the store's clock.
    fn now(&self) -> i64 {
        self.clock.now_ms()
    }

    /// The underlying pool.
    pub fn pool(&self) -> &Pool<DB> {
        &self.pool
    }
}

/// An open write transaction on `DB`.
type Tx<DB> = sqlx::Transaction<'static, DB>;

/// A missing dataset, job, policy or moment field.
fn not_found(what: &'static str, id: impl ToString) -> StoreError {
    StoreError::NotFound {
        what,
        id: id.to_string(),
    }
}

#[async_trait]
impl<DB> StoreBackend for SqlStore<DB>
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
    fn engine(&self) -> Engine {
        DB::ENGINE
    }

    async fn ping(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }
}

/// Building blocks the aggregates share: the write transaction, reading rows into records, and
/// the two artifact writes that both a job's finish and a direct call make.
impl<DB> SqlStore<DB>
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
    async fn begin_write(&self) -> Result<Tx<DB>, StoreError> {
        Ok(self.pool.begin_with(DB::BEGIN_WRITE).await?)
    }

    fn read_dataset(r: &DB::Row) -> Result<DatasetInfo, StoreError> {
        DatasetParts {
            id: r.try_get("id")?,
            name: r.try_get("name")?,
            schema: r.try_get("schema")?,
            created_ms: r.try_get("created_ms")?,
            row_count: r.try_get("row_count")?,
            action_counts: r.try_get("action_counts")?,
            propensity_rows: r.try_get("propensity_rows")?,
            reward_rows: r.try_get("reward_rows")?,
            failure_rows: r.try_get("failure_rows")?,
            goal_rows: r.try_get("goal_rows")?,
            bounds: r.try_get("bounds")?,
            size_bytes: r.try_get("size_bytes")?,
        }
        .decode()
    }

    fn read_job(r: &DB::Row) -> Result<JobRecord, StoreError> {
        JobParts {
            id: r.try_get("id")?,
            kind: r.try_get("kind")?,
            dataset_id: r.try_get("dataset_id")?,
            spec: r.try_get("spec")?,
            status: r.try_get("status")?,
            progress: r.try_get("progress")?,
            stage: r.try_get("stage")?,
            created_ms: r.try_get("created_ms")?,
            started_ms: r.try_get("started_ms")?,
            finished_ms: r.try_get("finished_ms")?,
            updated_ms: r.try_get("updated_ms")?,
            error: r.try_get("error")?,
            result: r.try_get("result")?,
            artifact: r.try_get("artifact")?,
            lease_owner: r.try_get("lease_owner")?,
            lease_expires_ms: r.try_get("lease_expires_ms")?,
            cancel_requested: r.try_get("cancel_requested")?,
            attempts: r.try_get("attempts")?,
        }
        .decode()
    }

    fn read_version(r: &DB::Row) -> Result<PolicyVersionInfo, StoreError> {
        VersionParts {
            name: r.try_get("name")?,
            version: r.try_get("version")?,
            settings: r.try_get("settings")?,
            dataset_id: r.try_get("dataset_id")?,
            job_id: r.try_get("job_id")?,
            created_ms: r.try_get("created_ms")?,
            size_bytes: r.try_get("size_bytes")?,
            is_current: r.try_get("is_current")?,
        }
        .decode()
    }

    fn read_field(r: &DB::Row) -> Result<StoredMomentField, StoreError> {
        FieldParts {
            id: r.try_get("id")?,
            dataset_id: r.try_get("dataset_id")?,
            job_id: r.try_get("job_id")?,
            points: r.try_get("points")?,
            settings: r.try_get("settings")?,
            field: r.try_get("field")?,
            created_ms: r.try_get("created_ms")?,
        }
        .decode()
    }

    /// Publish inside an open transaction: lock the name, take the next version, insert it and
    /// move the name, so readers see either the old or the new version, never neither.
    async fn publish_in(
        tx: &mut Tx<DB>,
        p: &NewPolicy,
        now: i64,
    ) -> Result<PolicyVersionInfo, StoreError> {
        sqlx::query(statements::ENSURE_NAME)
            .bind(&p.name)
            .bind(now)
            .execute(&mut **tx)
            .await?;
        sqlx::query(DB::LOCK_NAME)
            .bind(&p.name)
            .fetch_one(&mut **tx)
            .await?;
        let max: i64 = sqlx::query(statements::MAX_VERSION)
            .bind(&p.name)
            .fetch_one(&mut **tx)
            .await?
            .try_get("v")?;
        let version = max + 1;
        sqlx::query(statements::INSERT_VERSION)
            .bind(&p.name)
            .bind(version)
            .bind(&p.blob)
            .bind(to_json("policy settings", &p.settings)?)
            .bind(p.dataset.to_string())
            .bind(p.job.map(|j| j.to_string()))
            .bind(now)
            .execute(&mut **tx)
            .await?;
        sqlx::query(statements::MOVE_NAME)
            .bind(&p.name)
            .bind(version)
            .bind(now)
            .execute(&mut **tx)
            .await?;
        let row = sqlx::query(statements::GET_VERSION)
            .bind(&p.name)
            .bind(version)
            .fetch_one(&mut **tx)
            .await?;
        Self::read_version(&row)
    }

    /// Store a moment field inside an open transaction.
    async fn insert_field_in(
        tx: &mut Tx<DB>,
        f: &NewMomentField,
        now: i64,
    ) -> Result<Uuid, StoreError> {
        let id = Uuid::new_v4();
        sqlx::query(statements::INSERT_FIELD)
            .bind(id.to_string())
            .bind(f.dataset.to_string())
            .bind(f.job.map(|j| j.to_string()))
            .bind(pack_f64(&f.points))
            .bind(to_json("moment field settings", &f.settings)?)
            .bind(encode_field(&f.field)?)
            .bind(now)
            .execute(&mut **tx)
            .await?;
        Ok(id)
    }
}

#[cfg(test)]
mod tests {
    use super::migrator;
    use sqlx::migrate::Migrator;
    use std::path::Path;

    /// The compiled-in migrations are exactly what sqlx resolves from `migrations/<engine>`
    /// (version, description, checksum): a store an earlier build created opens unchanged.
    async fn matches_directory<DB: super::Dialect>(dir: &str) {
        let from_dir = Migrator::new(Path::new(env!("CARGO_MANIFEST_DIR")).join(dir))
            .await
            .unwrap();
        let built = migrator::<DB>();
        let key = |m: &Migrator| -> Vec<_> {
            m.iter()
                .map(|x| {
                    (
                        x.version,
                        x.description.to_string(),
                        x.checksum.to_vec(),
                        x.no_tx,
                    )
                })
                .collect()
        };
        assert_eq!(key(&built), key(&from_dir));
        assert!(!key(&built).is_empty());
    }

    #[tokio::test]
    async fn compiled_in_migrations_match_the_migration_directories() {
        matches_directory::<sqlx::Sqlite>("migrations/sqlite").await;
        matches_directory::<sqlx::Postgres>("migrations/postgres").await;
    }
}
