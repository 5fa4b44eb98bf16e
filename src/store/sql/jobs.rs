//! The job queue: job rows, leases, and a job's end with its artifact.
use super::rows::{lease_ms, to_json};
use super::statements;
use super::{not_found, Column, Dialect, SqlStore};
use crate::store::backend::JobQueue;
use crate::store::error::StoreError;
use crate::store::types::*;
use async_trait::async_trait;
use sqlx::{ColumnIndex, Encode, Executor, Row, Type};
use std::time::Duration;
use uuid::Uuid;

#[async_trait]
impl<DB> JobQueue for SqlStore<DB>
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
    async fn enqueue_job(&self, job: NewJob) -> Result<JobRecord, StoreError> {
        let row = sqlx::query(statements::INSERT_JOB)
            .bind(Uuid::new_v4().to_string())
            .bind(job.kind.as_str())
            .bind(job.dataset.to_string())
            .bind(to_json("job spec", &job.spec)?)
            .bind(self.now())
            .fetch_one(&self.pool)
            .await?;
        Self::read_job(&row)
    }

    async fn get_job(&self, id: Uuid) -> Result<JobRecord, StoreError> {
        let row = sqlx::query(statements::GET_JOB)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found("job", id))?;
        Self::read_job(&row)
    }

    async fn list_jobs(
        &self,
        status: Option<JobStatus>,
        limit: u32,
    ) -> Result<Vec<JobRecord>, StoreError> {
        let rows = match status {
            Some(s) => {
                sqlx::query(statements::LIST_JOBS_BY_STATUS)
                    .bind(s.as_str())
                    .bind(i64::from(limit))
                    .fetch_all(&self.pool)
                    .await?
            }
            None => {
                sqlx::query(statements::LIST_JOBS)
                    .bind(i64::from(limit))
                    .fetch_all(&self.pool)
                    .await?
            }
        };
        rows.iter().map(Self::read_job).collect()
    }

    async fn request_cancel(&self, id: Uuid) -> Result<JobRecord, StoreError> {
        let mut tx = self.begin_write().await?;
        let now = self.now();
        for stmt in [statements::CANCEL_QUEUED, statements::CANCEL_RUNNING] {
            if let Some(row) = sqlx::query(stmt)
                .bind(id.to_string())
                .bind(now)
                .fetch_optional(&mut *tx)
                .await?
            {
                let job = Self::read_job(&row)?;
                tx.commit().await?;
                return Ok(job);
            }
        }
        let row = sqlx::query(statements::GET_JOB)
            .bind(id.to_string())
            .fetch_optional(&mut *tx)
            .await?
            .ok_or_else(|| not_found("job", id))?;
        Self::read_job(&row)
    }

    async fn claim_job(
        &self,
        owner: &str,
        lease: Duration,
        max_attempts: u32,
    ) -> Result<Option<JobRecord>, StoreError> {
        let mut tx = self.begin_write().await?;
        let now = self.now();
        sqlx::query(statements::FAIL_EXHAUSTED)
            .bind(now)
            .bind(i64::from(max_attempts))
            .execute(&mut *tx)
            .await?;
        let row = sqlx::query(DB::CLAIM)
            .bind(owner)
            .bind(now.saturating_add(lease_ms(lease)))
            .bind(now)
            .fetch_optional(&mut *tx)
            .await?;
        let job = row.as_ref().map(Self::read_job).transpose()?;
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
        let now = self.now();
        let expires = now.saturating_add(lease_ms(lease));
        let row = match progress {
            Some(p) => {
                sqlx::query(statements::RENEW_WITH_PROGRESS)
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
                sqlx::query(statements::RENEW)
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
        let done = sqlx::query(statements::HAND_BACK)
            .bind(id.to_string())
            .bind(owner)
            .bind(self.now())
            .execute(&self.pool)
            .await?;
        if DB::rows_affected(&done) == 0 {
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
        let mut tx = self.begin_write().await?;
        let now = self.now();
        let (status, error, result, progress, artifact) = match outcome {
            JobOutcome::Succeeded { result, artifact } => (
                JobStatus::Succeeded,
                None,
                Some(to_json("job result", &result)?),
                Some(1.0),
                artifact,
            ),
            JobOutcome::Failed { error } => (JobStatus::Failed, Some(error), None, None, None),
            JobOutcome::Cancelled => (JobStatus::Cancelled, None, None, None, None),
        };
        let row = sqlx::query(statements::FINISH)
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
            let job = Self::read_job(&row)?;
            tx.commit().await?;
            return Ok(job);
        };
        let reference = match &artifact {
            NewArtifact::Policy(p) => {
                let v = Self::publish_in(&mut tx, p, now).await?;
                ArtifactRef::Policy {
                    name: v.name,
                    version: v.version,
                }
            }
            NewArtifact::MomentField(f) => ArtifactRef::MomentField {
                id: Self::insert_field_in(&mut tx, f, now).await?,
            },
        };
        let row = sqlx::query(statements::SET_ARTIFACT)
            .bind(id.to_string())
            .bind(to_json("job artifact", &reference)?)
            .fetch_one(&mut *tx)
            .await?;
        let job = Self::read_job(&row)?;
        tx.commit().await?;
        Ok(job)
    }

    async fn queue_depth(&self) -> Result<QueueDepth, StoreError> {
        let rows = sqlx::query(statements::QUEUE_DEPTH)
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
