//! Datasets and the upload transaction that streams chunks into one.
use super::rows::to_json;
use super::statements;
use super::{not_found, Column, Dialect, SqlStore, Tx};
use crate::store::backend::{DatasetStore, UploadBegin, UploadTx};
use crate::store::chunk::{
    pack_bounds, pack_u64, ChunkBlobs, ChunkStats, DatasetAssembler, TransitionChunk,
};
use crate::store::clock::Clock;
use crate::store::error::StoreError;
use crate::store::types::*;
use async_trait::async_trait;
use causalnav_core::estimate::{Dataset, Schema};
use futures::TryStreamExt;
use sqlx::{ColumnIndex, Encode, Executor, Row, Type};
use std::sync::Arc;
use uuid::Uuid;

#[async_trait]
impl<DB> DatasetStore for SqlStore<DB>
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
    async fn create_dataset(&self, name: &str, schema: &Schema) -> Result<DatasetInfo, StoreError> {
        let id = Uuid::new_v4();
        let counts = vec![0u64; schema.action_count()];
        let row = sqlx::query(statements::INSERT_DATASET)
            .bind(id.to_string())
            .bind(name)
            .bind(to_json("dataset schema", schema)?)
            .bind(self.now())
            .bind(pack_u64(&counts))
            .bind(Vec::<u8>::new())
            .fetch_one(&self.pool)
            .await?;
        Self::read_dataset(&row)
    }

    async fn list_datasets(&self) -> Result<Vec<DatasetInfo>, StoreError> {
        let rows = sqlx::query(statements::LIST_DATASETS)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(Self::read_dataset).collect()
    }

    async fn get_dataset(&self, id: Uuid) -> Result<DatasetInfo, StoreError> {
        let row = sqlx::query(statements::GET_DATASET)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found("dataset", id))?;
        Self::read_dataset(&row)
    }

    async fn begin_upload(
        &self,
        dataset: Uuid,
        idempotency_key: Option<&str>,
    ) -> Result<UploadBegin, StoreError> {
        let mut tx = self.begin_write().await?;
        let row = sqlx::query(DB::LOCK_DATASET)
            .bind(dataset.to_string())
            .fetch_optional(&mut *tx)
            .await?
            .ok_or_else(|| not_found("dataset", dataset))?;
        let info = Self::read_dataset(&row)?;
        if let Some(key) = idempotency_key {
            let stored = sqlx::query(statements::GET_IDEMPOTENT)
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
            failure_rows: info.failure_rows,
            goal_rows: info.goal_rows,
            bounds: info.bounds,
        };
        let actions = info.schema.action_count();
        Ok(UploadBegin::Started(Box::new(SqlUpload {
            tx,
            dataset,
            schema: info.schema,
            before,
            size_before: info.size_bytes as i64,
            added: ChunkStats::empty(actions),
            added_bytes: 0,
            key: idempotency_key.map(str::to_string),
            clock: self.clock.clone(),
        })))
    }

    async fn load_dataset(&self, id: Uuid) -> Result<Dataset, StoreError> {
        let info = self.get_dataset(id).await?;
        let mut asm = DatasetAssembler::new(info.schema, info.rows as usize);
        let mut rows = sqlx::query(statements::SELECT_CHUNKS)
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
                terminal: r.try_get("terminal")?,
            };
            asm.push(&blobs)?;
        }
        Ok(asm.finish())
    }
}

/// An upload's open transaction on engine `DB`.
pub struct SqlUpload<DB: sqlx::Database> {
    tx: Tx<DB>,
    dataset: Uuid,
    schema: Schema,
    before: ChunkStats,
    size_before: i64,
    added: ChunkStats,
    added_bytes: i64,
    key: Option<String>,
    clock: Arc<dyn Clock>,
}

#[async_trait]
impl<DB> UploadTx for SqlUpload<DB>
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
        sqlx::query(statements::INSERT_CHUNK)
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
            .bind(b.terminal)
            .execute(&mut *self.tx)
            .await?;
        chunk.accumulate(&mut self.added);
        Ok(())
    }

    async fn commit(self: Box<Self>, response: &str) -> Result<(), StoreError> {
        let mut this = *self;
        let mut total = this.before.clone();
        total.merge(&this.added);
        sqlx::query(statements::UPDATE_DATASET_STATS)
            .bind(this.dataset.to_string())
            .bind(total.rows as i64)
            .bind(pack_u64(&total.action_counts))
            .bind(total.propensity_rows as i64)
            .bind(total.reward_rows as i64)
            .bind(pack_bounds(&total.bounds))
            .bind(this.size_before + this.added_bytes)
            .bind(total.failure_rows as i64)
            .bind(total.goal_rows as i64)
            .execute(&mut *this.tx)
            .await?;
        if let Some(key) = &this.key {
            sqlx::query(statements::INSERT_IDEMPOTENT)
                .bind(this.dataset.to_string())
                .bind(key)
                .bind(response)
                .bind(this.clock.now_ms())
                .execute(&mut *this.tx)
                .await?;
        }
        this.tx.commit().await?;
        Ok(())
    }
}
