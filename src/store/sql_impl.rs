//! One body of SQL-store code, instantiated for SQLite and PostgreSQL. The engines differ only in
//! the statements that lock (`FOR UPDATE [SKIP LOCKED]` on PostgreSQL, `BEGIN IMMEDIATE` on
//! SQLite), which each engine's `sql` module supplies; everything else is shared text.
use super::chunk::{unpack_bounds, unpack_f64, unpack_u64};
use super::error::StoreError;
use super::types::*;
use causalnav_core::estimate::{MomentField, Schema};
use uuid::Uuid;

/// Columns of a `jobs` row, in the order `job_from_parts` reads them.
macro_rules! job_cols {
    () => {
        "id, kind, dataset_id, spec, status, progress, stage, created_ms, started_ms, \
         finished_ms, updated_ms, error, result, artifact, lease_owner, lease_expires_ms, \
         cancel_requested, attempts"
    };
}
pub(crate) use job_cols;

/// Columns of a `datasets` row.
macro_rules! dataset_cols {
    () => {
        "id, name, schema, created_ms, row_count, action_counts, propensity_rows, reward_rows, \
         bounds, size_bytes"
    };
}
pub(crate) use dataset_cols;

/// Columns of a policy version joined with its name's pointer.
macro_rules! version_select {
    () => {
        "SELECT v.name, v.version, v.settings, v.dataset_id, v.job_id, v.created_ms, \
         CAST(LENGTH(v.blob) AS BIGINT) AS size_bytes, \
         (n.current_version = v.version) AS is_current \
         FROM policy_versions v JOIN policy_names n ON n.name = v.name "
    };
}

/// Statements identical on both engines.
pub(crate) mod shared {
    pub const INSERT_DATASET: &str = concat!(
        "INSERT INTO datasets (id, name, schema, created_ms, row_count, action_counts, ",
        "propensity_rows, reward_rows, bounds, size_bytes) VALUES ($1, $2, $3, $4, 0, $5, 0, 0, $6, 0) ",
        "RETURNING ",
        dataset_cols!()
    );
    pub const LIST_DATASETS: &str = concat!(
        "SELECT ",
        dataset_cols!(),
        " FROM datasets ORDER BY created_ms, id"
    );
    pub const GET_DATASET: &str =
        concat!("SELECT ", dataset_cols!(), " FROM datasets WHERE id = $1");
    pub const GET_IDEMPOTENT: &str =
        "SELECT response FROM idempotency_keys WHERE dataset_id = $1 AND key = $2";
    pub const INSERT_IDEMPOTENT: &str =
        "INSERT INTO idempotency_keys (dataset_id, key, response, created_ms) VALUES ($1, $2, $3, $4)";
    pub const INSERT_CHUNK: &str = "INSERT INTO transition_chunks (dataset_id, first_row, n_rows, \
         episodes, episode_idx, t, state, feature, action, next_state, propensity, reward) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12)";
    pub const UPDATE_DATASET_STATS: &str =
        "UPDATE datasets SET row_count = $2, action_counts = $3, \
         propensity_rows = $4, reward_rows = $5, bounds = $6, size_bytes = $7 WHERE id = $1";
    pub const SELECT_CHUNKS: &str = "SELECT n_rows, episodes, episode_idx, t, state, feature, \
         action, next_state, propensity, reward FROM transition_chunks WHERE dataset_id = $1 \
         ORDER BY first_row";

    pub const INSERT_JOB: &str = concat!(
        "INSERT INTO jobs (id, kind, dataset_id, spec, status, progress, stage, created_ms, ",
        "updated_ms, cancel_requested, attempts) ",
        "VALUES ($1, $2, $3, $4, 'queued', 0, 'queued', $5, $5, FALSE, 0) RETURNING ",
        job_cols!()
    );
    pub const GET_JOB: &str = concat!("SELECT ", job_cols!(), " FROM jobs WHERE id = $1");
    pub const LIST_JOBS: &str = concat!(
        "SELECT ",
        job_cols!(),
        " FROM jobs ORDER BY created_ms DESC, id DESC LIMIT $1"
    );
    pub const LIST_JOBS_BY_STATUS: &str = concat!(
        "SELECT ",
        job_cols!(),
        " FROM jobs WHERE status = $1 ORDER BY created_ms DESC, id DESC LIMIT $2"
    );
    pub const CANCEL_QUEUED: &str = concat!(
        "UPDATE jobs SET status = 'cancelled', stage = 'cancelled', cancel_requested = TRUE, ",
        "finished_ms = $2, updated_ms = $2 WHERE id = $1 AND status = 'queued' RETURNING ",
        job_cols!()
    );
    pub const CANCEL_RUNNING: &str = concat!(
        "UPDATE jobs SET cancel_requested = TRUE, updated_ms = $2 ",
        "WHERE id = $1 AND status = 'running' RETURNING ",
        job_cols!()
    );
    /// Fails jobs whose workers died `max_attempts` times, so a job that kills its worker cannot
    /// take the fleet down one restart at a time.
    pub const FAIL_EXHAUSTED: &str = "UPDATE jobs SET status = 'failed', stage = 'failed', \
         error = 'the job''s lease expired ' || attempts || ' times (its worker died each time)', \
         finished_ms = $1, updated_ms = $1, lease_owner = NULL, lease_expires_ms = NULL \
         WHERE status = 'running' AND lease_expires_ms < $1 AND attempts >= $2";
    pub const RENEW: &str = "UPDATE jobs SET lease_expires_ms = $3, updated_ms = $4 \
         WHERE id = $1 AND lease_owner = $2 AND status = 'running' RETURNING cancel_requested";
    pub const RENEW_WITH_PROGRESS: &str =
        "UPDATE jobs SET lease_expires_ms = $3, updated_ms = $4, \
         stage = $5, progress = $6 \
         WHERE id = $1 AND lease_owner = $2 AND status = 'running' RETURNING cancel_requested";
    pub const HAND_BACK: &str = "UPDATE jobs SET status = 'queued', stage = 'queued', \
         lease_owner = NULL, lease_expires_ms = NULL, \
         attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, updated_ms = $3 \
         WHERE id = $1 AND lease_owner = $2 AND status = 'running'";
    pub const FINISH: &str = concat!(
        "UPDATE jobs SET status = $3, stage = $3, error = $4, result = $5, ",
        "progress = COALESCE($6, progress), finished_ms = $7, updated_ms = $7, ",
        "lease_owner = NULL, lease_expires_ms = NULL ",
        "WHERE id = $1 AND lease_owner = $2 AND status = 'running' RETURNING ",
        job_cols!()
    );
    pub const SET_ARTIFACT: &str = concat!(
        "UPDATE jobs SET artifact = $2 WHERE id = $1 RETURNING ",
        job_cols!()
    );
    pub const QUEUE_DEPTH: &str = "SELECT status, COUNT(*) AS n FROM jobs \
         WHERE status IN ('queued', 'running') GROUP BY status";

    pub const ENSURE_NAME: &str = "INSERT INTO policy_names (name, current_version, updated_ms) \
         VALUES ($1, 0, $2) ON CONFLICT (name) DO NOTHING";
    pub const MAX_VERSION: &str =
        "SELECT COALESCE(MAX(version), 0) AS v FROM policy_versions WHERE name = $1";
    pub const INSERT_VERSION: &str = "INSERT INTO policy_versions (name, version, blob, settings, \
         dataset_id, job_id, created_ms) VALUES ($1, $2, $3, $4, $5, $6, $7)";
    pub const MOVE_NAME: &str =
        "UPDATE policy_names SET current_version = $2, updated_ms = $3 WHERE name = $1";
    pub const LIST_CURRENT: &str = concat!(
        version_select!(),
        "WHERE v.version = n.current_version ORDER BY v.name"
    );
    pub const GET_CURRENT: &str = concat!(
        version_select!(),
        "WHERE n.name = $1 AND v.version = n.current_version"
    );
    pub const GET_VERSION: &str =
        concat!(version_select!(), "WHERE v.name = $1 AND v.version = $2");
    pub const LIST_VERSIONS: &str =
        concat!(version_select!(), "WHERE v.name = $1 ORDER BY v.version");
    pub const LOAD_BLOB: &str = "SELECT blob FROM policy_versions WHERE name = $1 AND version = $2";
    pub const CURRENT_VERSIONS: &str =
        "SELECT name, current_version FROM policy_names WHERE current_version > 0 ORDER BY name";

    pub const INSERT_FIELD: &str = "INSERT INTO moment_fields (id, dataset_id, job_id, points, \
         settings, field, created_ms) VALUES ($1, $2, $3, $4, $5, $6, $7)";
    pub const GET_FIELD: &str =
        "SELECT id, dataset_id, job_id, points, settings, field, created_ms \
         FROM moment_fields WHERE id = $1";
}

/// Parse a stored UUID.
pub(crate) fn parse_uuid(what: &'static str, s: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(s).map_err(|e| StoreError::corrupt(what, e))
}

/// Parse stored JSON.
pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(
    what: &'static str,
    s: &str,
) -> Result<T, StoreError> {
    serde_json::from_str(s).map_err(|e| StoreError::corrupt(what, e))
}

/// Encode a value the store itself produced as JSON text.
pub(crate) fn to_json<T: serde::Serialize>(
    what: &'static str,
    v: &T,
) -> Result<String, StoreError> {
    // Serialising our own plain structs cannot fail; the error path keeps this total anyway.
    serde_json::to_string(v).map_err(|e| StoreError::corrupt(what, e))
}

/// The columns of a `datasets` row, engine-independent.
pub(crate) struct DatasetParts {
    pub id: String,
    pub name: String,
    pub schema: String,
    pub created_ms: i64,
    pub row_count: i64,
    pub action_counts: Vec<u8>,
    pub propensity_rows: i64,
    pub reward_rows: i64,
    pub bounds: Vec<u8>,
    pub size_bytes: i64,
}

impl DatasetParts {
    /// Decode into a `DatasetInfo`.
    pub fn decode(self) -> Result<DatasetInfo, StoreError> {
        let schema: Schema = parse_json("dataset schema", &self.schema)?;
        let action_counts = unpack_u64(
            "dataset action counts",
            &self.action_counts,
            schema.action_count(),
        )?;
        let bounds = unpack_bounds(&self.bounds, schema.state_dim(), schema.feature_dim())?;
        Ok(DatasetInfo {
            id: parse_uuid("dataset id", &self.id)?,
            name: self.name,
            schema,
            created_ms: self.created_ms,
            rows: self.row_count.max(0) as u64,
            action_counts,
            propensity_rows: self.propensity_rows.max(0) as u64,
            reward_rows: self.reward_rows.max(0) as u64,
            bounds,
            size_bytes: self.size_bytes.max(0) as u64,
        })
    }
}

/// The columns of a `jobs` row, engine-independent.
pub(crate) struct JobParts {
    pub id: String,
    pub kind: String,
    pub dataset_id: String,
    pub spec: String,
    pub status: String,
    pub progress: f64,
    pub stage: String,
    pub created_ms: i64,
    pub started_ms: Option<i64>,
    pub finished_ms: Option<i64>,
    pub updated_ms: i64,
    pub error: Option<String>,
    pub result: Option<String>,
    pub artifact: Option<String>,
    pub lease_owner: Option<String>,
    pub lease_expires_ms: Option<i64>,
    pub cancel_requested: bool,
    pub attempts: i64,
}

impl JobParts {
    /// Decode into a `JobRecord`.
    pub fn decode(self) -> Result<JobRecord, StoreError> {
        Ok(JobRecord {
            id: parse_uuid("job id", &self.id)?,
            kind: JobKind::parse(&self.kind)
                .ok_or_else(|| StoreError::corrupt("job kind", &self.kind))?,
            dataset: parse_uuid("job dataset", &self.dataset_id)?,
            spec: parse_json("job spec", &self.spec)?,
            status: JobStatus::parse(&self.status)
                .ok_or_else(|| StoreError::corrupt("job status", &self.status))?,
            progress: self.progress,
            stage: self.stage,
            created_ms: self.created_ms,
            started_ms: self.started_ms,
            finished_ms: self.finished_ms,
            updated_ms: self.updated_ms,
            error: self.error,
            result: self
                .result
                .as_deref()
                .map(|r| parse_json("job result", r))
                .transpose()?,
            artifact: self
                .artifact
                .as_deref()
                .map(|a| parse_json("job artifact", a))
                .transpose()?,
            lease_owner: self.lease_owner,
            lease_expires_ms: self.lease_expires_ms,
            cancel_requested: self.cancel_requested,
            attempts: self.attempts.max(0) as u32,
        })
    }
}

/// The columns of a policy version row, engine-independent.
pub(crate) struct VersionParts {
    pub name: String,
    pub version: i64,
    pub settings: String,
    pub dataset_id: String,
    pub job_id: Option<String>,
    pub created_ms: i64,
    pub size_bytes: i64,
    pub is_current: bool,
}

impl VersionParts {
    /// Decode into a `PolicyVersionInfo`.
    pub fn decode(self) -> Result<PolicyVersionInfo, StoreError> {
        Ok(PolicyVersionInfo {
            name: self.name,
            version: u32::try_from(self.version)
                .map_err(|e| StoreError::corrupt("policy version", e))?,
            settings: parse_json("policy settings", &self.settings)?,
            dataset: parse_uuid("policy dataset", &self.dataset_id)?,
            job: self
                .job_id
                .as_deref()
                .map(|j| parse_uuid("policy job", j))
                .transpose()?,
            created_ms: self.created_ms,
            size_bytes: self.size_bytes.max(0) as u64,
            current: self.is_current,
        })
    }
}

/// The columns of a moment field row, engine-independent.
pub(crate) struct FieldParts {
    pub id: String,
    pub dataset_id: String,
    pub job_id: Option<String>,
    pub points: Vec<u8>,
    pub settings: String,
    pub field: Vec<u8>,
    pub created_ms: i64,
}

impl FieldParts {
    /// Decode into a `StoredMomentField`.
    pub fn decode(self) -> Result<StoredMomentField, StoreError> {
        let field: MomentField = postcard::from_bytes(&self.field)
            .map_err(|e| StoreError::corrupt("moment field", e))?;
        let points = unpack_f64("moment field points", &self.points, self.points.len() / 8)?;
        Ok(StoredMomentField {
            id: parse_uuid("moment field id", &self.id)?,
            dataset: parse_uuid("moment field dataset", &self.dataset_id)?,
            job: self
                .job_id
                .as_deref()
                .map(|j| parse_uuid("moment field job", j))
                .transpose()?,
            points,
            settings: parse_json("moment field settings", &self.settings)?,
            field,
            created_ms: self.created_ms,
        })
    }
}

/// Encode a moment field for its blob column.
pub(crate) fn encode_field(f: &MomentField) -> Result<Vec<u8>, StoreError> {
    postcard::to_allocvec(f).map_err(|e| StoreError::corrupt("moment field", e))
}

/// Milliseconds in a lease duration, saturating.
pub(crate) fn lease_ms(lease: std::time::Duration) -> i64 {
    i64::try_from(lease.as_millis()).unwrap_or(i64::MAX / 2)
}

/// Generates `impl Store` and its `UploadTx` for one engine from the shared statements plus the
/// engine's `sql` module (`BEGIN_WRITE`, `LOCK_DATASET`, `CLAIM`, `LOCK_NAME`).
macro_rules! sql_store {
    ($store:ident, $upload:ident, $db:ty, $engine:expr, $sql:ident) => {
        use ::causalnav_core::estimate::{Dataset, Schema};
        use futures::TryStreamExt;
        use sqlx::Row;
        use std::time::Duration;
        use uuid::Uuid;
        use $crate::store::backend::{
            DatasetStore, JobQueue, MomentFieldStore, PolicyStore, StoreBackend, UploadBegin,
            UploadTx,
        };
        use $crate::store::chunk::{
            pack_bounds, pack_f64, pack_u64, ChunkBlobs, ChunkStats, DatasetAssembler,
            TransitionChunk,
        };
        use $crate::store::error::StoreError;
        use $crate::store::sql_impl::{
            encode_field, lease_ms, shared, to_json, DatasetParts, FieldParts, JobParts,
            VersionParts,
        };
        use $crate::store::types::*;

        type DbRow = <$db as sqlx::Database>::Row;
        type DbTx = sqlx::Transaction<'static, $db>;

        fn dataset_parts(r: &DbRow) -> Result<DatasetParts, StoreError> {
            Ok(DatasetParts {
                id: r.try_get("id")?,
                name: r.try_get("name")?,
                schema: r.try_get("schema")?,
                created_ms: r.try_get("created_ms")?,
                row_count: r.try_get("row_count")?,
                action_counts: r.try_get("action_counts")?,
                propensity_rows: r.try_get("propensity_rows")?,
                reward_rows: r.try_get("reward_rows")?,
                bounds: r.try_get("bounds")?,
                size_bytes: r.try_get("size_bytes")?,
            })
        }

        fn job_from_row(r: &DbRow) -> Result<JobRecord, StoreError> {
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

        fn version_from_row(r: &DbRow) -> Result<PolicyVersionInfo, StoreError> {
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

        fn not_found(what: &'static str, id: impl ToString) -> StoreError {
            StoreError::NotFound {
                what,
                id: id.to_string(),
            }
        }

        async fn begin_write(pool: &sqlx::Pool<$db>) -> Result<DbTx, StoreError> {
            Ok(pool.begin_with($sql::BEGIN_WRITE).await?)
        }

        /// Publish inside an open transaction: lock the name, take the next version, insert it
        /// and move the name, so readers see either the old or the new version, never neither.
        async fn publish_in(
            tx: &mut DbTx,
            p: &NewPolicy,
            now: i64,
        ) -> Result<PolicyVersionInfo, StoreError> {
            sqlx::query(shared::ENSURE_NAME)
                .bind(&p.name)
                .bind(now)
                .execute(&mut **tx)
                .await?;
            sqlx::query($sql::LOCK_NAME)
                .bind(&p.name)
                .fetch_one(&mut **tx)
                .await?;
            let max: i64 = sqlx::query(shared::MAX_VERSION)
                .bind(&p.name)
                .fetch_one(&mut **tx)
                .await?
                .try_get("v")?;
            let version = max + 1;
            sqlx::query(shared::INSERT_VERSION)
                .bind(&p.name)
                .bind(version)
                .bind(&p.blob)
                .bind(to_json("policy settings", &p.settings)?)
                .bind(p.dataset.to_string())
                .bind(p.job.map(|j| j.to_string()))
                .bind(now)
                .execute(&mut **tx)
                .await?;
            sqlx::query(shared::MOVE_NAME)
                .bind(&p.name)
                .bind(version)
                .bind(now)
                .execute(&mut **tx)
                .await?;
            let row = sqlx::query(shared::GET_VERSION)
                .bind(&p.name)
                .bind(version)
                .fetch_one(&mut **tx)
                .await?;
            version_from_row(&row)
        }

        async fn insert_field_in(
            tx: &mut DbTx,
            f: &NewMomentField,
            now: i64,
        ) -> Result<Uuid, StoreError> {
            let id = Uuid::new_v4();
            sqlx::query(shared::INSERT_FIELD)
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

        /// An upload's open transaction on this engine.
        pub struct $upload {
            tx: DbTx,
            dataset: Uuid,
            schema: Schema,
            before: ChunkStats,
            size_before: i64,
            added: ChunkStats,
            added_bytes: i64,
            key: Option<String>,
        }

        #[async_trait::async_trait]
        impl UploadTx for $upload {
            fn schema(&self) -> &Schema {
                &self.schema
            }

            fn rows_before(&self) -> u64 {
                self.before.rows
            }

            fn stats(&self) -> &ChunkStats {
                &self.added
            }

            async fn write_chunk(&mut self, chunk: &TransitionChunk) -> Result<(), StoreError> {
                if chunk.is_empty() {
                    return Ok(());
                }
                let b: ChunkBlobs = chunk.to_blobs();
                let first_row = (self.before.rows + self.added.rows) as i64;
                self.added_bytes += b.byte_len() as i64;
                sqlx::query(shared::INSERT_CHUNK)
                    .bind(self.dataset.to_string())
                    .bind(first_row)
                    .bind(b.rows)
                    .bind(b.episodes)
                    .bind(b.episode_idx)
                    .bind(b.t)
                    .bind(b.state)
                    .bind(b.feature)
                    .bind(b.action)
                    .bind(b.next_state)
                    .bind(b.propensity)
                    .bind(b.reward)
                    .execute(&mut *self.tx)
                    .await?;
                chunk.accumulate(&mut self.added);
                Ok(())
            }

            async fn commit(self: Box<Self>, response: &str) -> Result<(), StoreError> {
                let mut this = *self;
                let mut total = this.before.clone();
                total.merge(&this.added);
                sqlx::query(shared::UPDATE_DATASET_STATS)
                    .bind(this.dataset.to_string())
                    .bind(total.rows as i64)
                    .bind(pack_u64(&total.action_counts))
                    .bind(total.propensity_rows as i64)
                    .bind(total.reward_rows as i64)
                    .bind(pack_bounds(&total.bounds))
                    .bind(this.size_before + this.added_bytes)
                    .execute(&mut *this.tx)
                    .await?;
                if let Some(key) = &this.key {
                    sqlx::query(shared::INSERT_IDEMPOTENT)
                        .bind(this.dataset.to_string())
                        .bind(key)
                        .bind(response)
                        .bind(now_ms())
                        .execute(&mut *this.tx)
                        .await?;
                }
                this.tx.commit().await?;
                Ok(())
            }
        }

        #[async_trait::async_trait]
        impl StoreBackend for $store {
            fn engine(&self) -> Engine {
                $engine
            }

            async fn ping(&self) -> Result<(), StoreError> {
                sqlx::query("SELECT 1").execute(&self.pool).await?;
                Ok(())
            }
        }

        #[async_trait::async_trait]
        impl DatasetStore for $store {
            async fn create_dataset(
                &self,
                name: &str,
                schema: &Schema,
            ) -> Result<DatasetInfo, StoreError> {
                let id = Uuid::new_v4();
                let counts = vec![0u64; schema.action_count()];
                let row = sqlx::query(shared::INSERT_DATASET)
                    .bind(id.to_string())
                    .bind(name)
                    .bind(to_json("dataset schema", schema)?)
                    .bind(now_ms())
                    .bind(pack_u64(&counts))
                    .bind(Vec::<u8>::new())
                    .fetch_one(&self.pool)
                    .await?;
                dataset_parts(&row)?.decode()
            }

            async fn list_datasets(&self) -> Result<Vec<DatasetInfo>, StoreError> {
                let rows = sqlx::query(shared::LIST_DATASETS)
                    .fetch_all(&self.pool)
                    .await?;
                rows.iter().map(|r| dataset_parts(r)?.decode()).collect()
            }

            async fn get_dataset(&self, id: Uuid) -> Result<DatasetInfo, StoreError> {
                let row = sqlx::query(shared::GET_DATASET)
                    .bind(id.to_string())
                    .fetch_optional(&self.pool)
                    .await?
                    .ok_or_else(|| not_found("dataset", id))?;
                dataset_parts(&row)?.decode()
            }

            async fn begin_upload(
                &self,
                dataset: Uuid,
                idempotency_key: Option<&str>,
            ) -> Result<UploadBegin, StoreError> {
                let mut tx = begin_write(&self.pool).await?;
                let row = sqlx::query($sql::LOCK_DATASET)
                    .bind(dataset.to_string())
                    .fetch_optional(&mut *tx)
                    .await?
                    .ok_or_else(|| not_found("dataset", dataset))?;
                let info = dataset_parts(&row)?.decode()?;
                if let Some(key) = idempotency_key {
                    let stored = sqlx::query(shared::GET_IDEMPOTENT)
                        .bind(dataset.to_string())
                        .bind(key)
                        .fetch_optional(&mut *tx)
                        .await?;
                    if let Some(r) = stored {
                        return Ok(UploadBegin::Replay(r.try_get("response")?));
                    }
                }
                let before = ChunkStats {
                    rows: info.rows,
                    action_counts: info.action_counts,
                    propensity_rows: info.propensity_rows,
                    reward_rows: info.reward_rows,
                    bounds: info.bounds,
                };
                let actions = info.schema.action_count();
                Ok(UploadBegin::Started(Box::new($upload {
                    tx,
                    dataset,
                    schema: info.schema,
                    before,
                    size_before: info.size_bytes as i64,
                    added: ChunkStats::empty(actions),
                    added_bytes: 0,
                    key: idempotency_key.map(str::to_string),
                })))
            }

            async fn load_dataset(&self, id: Uuid) -> Result<Dataset, StoreError> {
                let info = self.get_dataset(id).await?;
                let mut asm = DatasetAssembler::new(info.schema, info.rows as usize);
                let mut rows = sqlx::query(shared::SELECT_CHUNKS)
                    .bind(id.to_string())
                    .fetch(&self.pool);
                while let Some(r) = rows.try_next().await? {
                    let blobs = ChunkBlobs {
                        rows: r.try_get("n_rows")?,
                        episodes: r.try_get("episodes")?,
                        episode_idx: r.try_get("episode_idx")?,
                        t: r.try_get("t")?,
                        state: r.try_get("state")?,
                        feature: r.try_get("feature")?,
                        action: r.try_get("action")?,
                        next_state: r.try_get("next_state")?,
                        propensity: r.try_get("propensity")?,
                        reward: r.try_get("reward")?,
                    };
                    asm.push(&blobs)?;
                }
                Ok(asm.finish())
            }
        }

        #[async_trait::async_trait]
        impl JobQueue for $store {
            async fn enqueue_job(&self, job: NewJob) -> Result<JobRecord, StoreError> {
                let row = sqlx::query(shared::INSERT_JOB)
                    .bind(Uuid::new_v4().to_string())
                    .bind(job.kind.as_str())
                    .bind(job.dataset.to_string())
                    .bind(to_json("job spec", &job.spec)?)
                    .bind(now_ms())
                    .fetch_one(&self.pool)
                    .await?;
                job_from_row(&row)
            }

            async fn get_job(&self, id: Uuid) -> Result<JobRecord, StoreError> {
                let row = sqlx::query(shared::GET_JOB)
                    .bind(id.to_string())
                    .fetch_optional(&self.pool)
                    .await?
                    .ok_or_else(|| not_found("job", id))?;
                job_from_row(&row)
            }

            async fn list_jobs(
                &self,
                status: Option<JobStatus>,
                limit: u32,
            ) -> Result<Vec<JobRecord>, StoreError> {
                let rows = match status {
                    Some(s) => {
                        sqlx::query(shared::LIST_JOBS_BY_STATUS)
                            .bind(s.as_str())
                            .bind(i64::from(limit))
                            .fetch_all(&self.pool)
                            .await?
                    }
                    None => {
                        sqlx::query(shared::LIST_JOBS)
                            .bind(i64::from(limit))
                            .fetch_all(&self.pool)
                            .await?
                    }
                };
                rows.iter().map(job_from_row).collect()
            }

            async fn request_cancel(&self, id: Uuid) -> Result<JobRecord, StoreError> {
                let mut tx = begin_write(&self.pool).await?;
                let now = now_ms();
                for stmt in [shared::CANCEL_QUEUED, shared::CANCEL_RUNNING] {
                    if let Some(row) = sqlx::query(stmt)
                        .bind(id.to_string())
                        .bind(now)
                        .fetch_optional(&mut *tx)
                        .await?
                    {
                        let job = job_from_row(&row)?;
                        tx.commit().await?;
                        return Ok(job);
                    }
                }
                let row = sqlx::query(shared::GET_JOB)
                    .bind(id.to_string())
                    .fetch_optional(&mut *tx)
                    .await?
                    .ok_or_else(|| not_found("job", id))?;
                job_from_row(&row)
            }

            async fn claim_job(
                &self,
                owner: &str,
                lease: Duration,
                max_attempts: u32,
            ) -> Result<Option<JobRecord>, StoreError> {
                let mut tx = begin_write(&self.pool).await?;
                let now = now_ms();
                sqlx::query(shared::FAIL_EXHAUSTED)
                    .bind(now)
                    .bind(i64::from(max_attempts))
                    .execute(&mut *tx)
                    .await?;
                let row = sqlx::query($sql::CLAIM)
                    .bind(owner)
                    .bind(now.saturating_add(lease_ms(lease)))
                    .bind(now)
                    .fetch_optional(&mut *tx)
                    .await?;
                let job = row.as_ref().map(job_from_row).transpose()?;
                tx.commit().await?;
                Ok(job)
            }

            async fn renew_lease(
                &self,
                id: Uuid,
                owner: &str,
                lease: Duration,
                progress: Option<&Progress>,
            ) -> Result<LeaseState, StoreError> {
                let now = now_ms();
                let expires = now.saturating_add(lease_ms(lease));
                let row = match progress {
                    Some(p) => {
                        sqlx::query(shared::RENEW_WITH_PROGRESS)
                            .bind(id.to_string())
                            .bind(owner)
                            .bind(expires)
                            .bind(now)
                            .bind(&p.stage)
                            .bind(p.fraction.clamp(0.0, 1.0))
                            .fetch_optional(&self.pool)
                            .await?
                    }
                    None => {
                        sqlx::query(shared::RENEW)
                            .bind(id.to_string())
                            .bind(owner)
                            .bind(expires)
                            .bind(now)
                            .fetch_optional(&self.pool)
                            .await?
                    }
                };
                let row = row.ok_or_else(|| StoreError::LeaseLost {
                    job: id,
                    owner: owner.to_string(),
                })?;
                Ok(LeaseState {
                    cancel_requested: row.try_get("cancel_requested")?,
                })
            }

            async fn hand_back(&self, id: Uuid, owner: &str) -> Result<(), StoreError> {
                let done = sqlx::query(shared::HAND_BACK)
                    .bind(id.to_string())
                    .bind(owner)
                    .bind(now_ms())
                    .execute(&self.pool)
                    .await?;
                if done.rows_affected() == 0 {
                    return Err(StoreError::LeaseLost {
                        job: id,
                        owner: owner.to_string(),
                    });
                }
                Ok(())
            }

            async fn finish_job(
                &self,
                id: Uuid,
                owner: &str,
                outcome: JobOutcome,
            ) -> Result<JobRecord, StoreError> {
                let mut tx = begin_write(&self.pool).await?;
                let now = now_ms();
                let (status, error, result, progress, artifact) = match outcome {
                    JobOutcome::Succeeded { result, artifact } => (
                        JobStatus::Succeeded,
                        None,
                        Some(to_json("job result", &result)?),
                        Some(1.0),
                        artifact,
                    ),
                    JobOutcome::Failed { error } => {
                        (JobStatus::Failed, Some(error), None, None, None)
                    }
                    JobOutcome::Cancelled => (JobStatus::Cancelled, None, None, None, None),
                };
                let row = sqlx::query(shared::FINISH)
                    .bind(id.to_string())
                    .bind(owner)
                    .bind(status.as_str())
                    .bind(error)
                    .bind(result)
                    .bind(progress)
                    .bind(now)
                    .fetch_optional(&mut *tx)
                    .await?
                    .ok_or_else(|| StoreError::LeaseLost {
                        job: id,
                        owner: owner.to_string(),
                    })?;
                let Some(artifact) = artifact else {
                    let job = job_from_row(&row)?;
                    tx.commit().await?;
                    return Ok(job);
                };
                let reference = match &artifact {
                    NewArtifact::Policy(p) => {
                        let v = publish_in(&mut tx, p, now).await?;
                        ArtifactRef::Policy {
                            name: v.name,
                            version: v.version,
                        }
                    }
                    NewArtifact::MomentField(f) => ArtifactRef::MomentField {
                        id: insert_field_in(&mut tx, f, now).await?,
                    },
                };
                let row = sqlx::query(shared::SET_ARTIFACT)
                    .bind(id.to_string())
                    .bind(to_json("job artifact", &reference)?)
                    .fetch_one(&mut *tx)
                    .await?;
                let job = job_from_row(&row)?;
                tx.commit().await?;
                Ok(job)
            }

            async fn queue_depth(&self) -> Result<QueueDepth, StoreError> {
                let rows = sqlx::query(shared::QUEUE_DEPTH)
                    .fetch_all(&self.pool)
                    .await?;
                let mut depth = QueueDepth::default();
                for r in rows {
                    let status: String = r.try_get("status")?;
                    let n: i64 = r.try_get("n")?;
                    match status.as_str() {
                        "queued" => depth.queued = n.max(0) as u64,
                        "running" => depth.running = n.max(0) as u64,
                        _ => {}
                    }
                }
                Ok(depth)
            }
        }

        #[async_trait::async_trait]
        impl PolicyStore for $store {
            async fn publish_policy(
                &self,
                policy: NewPolicy,
            ) -> Result<PolicyVersionInfo, StoreError> {
                let mut tx = begin_write(&self.pool).await?;
                let v = publish_in(&mut tx, &policy, now_ms()).await?;
                tx.commit().await?;
                Ok(v)
            }

            async fn list_policies(&self) -> Result<Vec<PolicyVersionInfo>, StoreError> {
                let rows = sqlx::query(shared::LIST_CURRENT)
                    .fetch_all(&self.pool)
                    .await?;
                rows.iter().map(version_from_row).collect()
            }

            async fn get_policy(
                &self,
                name: &str,
                version: Option<u32>,
            ) -> Result<PolicyVersionInfo, StoreError> {
                let row = match version {
                    None => {
                        sqlx::query(shared::GET_CURRENT)
                            .bind(name)
                            .fetch_optional(&self.pool)
                            .await?
                    }
                    Some(v) => {
                        sqlx::query(shared::GET_VERSION)
                            .bind(name)
                            .bind(i64::from(v))
                            .fetch_optional(&self.pool)
                            .await?
                    }
                };
                let row = row.ok_or_else(|| match version {
                    None => not_found("policy", name),
                    Some(v) => not_found("policy version", format!("{name}@{v}")),
                })?;
                version_from_row(&row)
            }

            async fn list_policy_versions(
                &self,
                name: &str,
            ) -> Result<Vec<PolicyVersionInfo>, StoreError> {
                let rows = sqlx::query(shared::LIST_VERSIONS)
                    .bind(name)
                    .fetch_all(&self.pool)
                    .await?;
                if rows.is_empty() {
                    return Err(not_found("policy", name));
                }
                rows.iter().map(version_from_row).collect()
            }

            async fn load_policy_blob(
                &self,
                name: &str,
                version: u32,
            ) -> Result<Vec<u8>, StoreError> {
                let row = sqlx::query(shared::LOAD_BLOB)
                    .bind(name)
                    .bind(i64::from(version))
                    .fetch_optional(&self.pool)
                    .await?
                    .ok_or_else(|| not_found("policy version", format!("{name}@{version}")))?;
                Ok(row.try_get("blob")?)
            }

            async fn current_versions(&self) -> Result<Vec<(String, u32)>, StoreError> {
                let rows = sqlx::query(shared::CURRENT_VERSIONS)
                    .fetch_all(&self.pool)
                    .await?;
                rows.iter()
                    .map(|r| {
                        let v: i64 = r.try_get("current_version")?;
                        let v = u32::try_from(v)
                            .map_err(|e| StoreError::corrupt("policy version", e))?;
                        Ok((r.try_get("name")?, v))
                    })
                    .collect()
            }
        }

        #[async_trait::async_trait]
        impl MomentFieldStore for $store {
            async fn put_moment_field(&self, field: NewMomentField) -> Result<Uuid, StoreError> {
                let mut tx = begin_write(&self.pool).await?;
                let id = insert_field_in(&mut tx, &field, now_ms()).await?;
                tx.commit().await?;
                Ok(id)
            }

            async fn get_moment_field(&self, id: Uuid) -> Result<StoredMomentField, StoreError> {
                let r = sqlx::query(shared::GET_FIELD)
                    .bind(id.to_string())
                    .fetch_optional(&self.pool)
                    .await?
                    .ok_or_else(|| not_found("moment field", id))?;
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
        }
    };
}
pub(crate) use sql_store;
