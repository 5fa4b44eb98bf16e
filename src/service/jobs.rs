//! Job use-cases: submit (validated against the dataset before it is queued), list, show, cancel.
use uuid::Uuid;

use super::{Service, ServiceError};
use crate::jobs::{self, JobSpec};
use crate::store::{JobRecord, JobStatus};

impl Service {
    /// Validate a job spec against its dataset, enqueue it and wake a local worker.
    pub async fn submit_job(&self, spec: &JobSpec) -> Result<JobRecord, ServiceError> {
        let limit = self.inner.limits.max_support_states;
        if let Some(n) = spec.support_states().filter(|&n| n > limit) {
            return Err(ServiceError::invalid(
                "planner.support",
                format!(
                    "asks for {n} supporting states; this server plans at most {limit} \
                     (`--max-support-states`)"
                ),
            ));
        }
        Ok(jobs::submit(self.inner.store.as_ref(), spec, self.inner.waker.as_ref()).await?)
    }

    /// Jobs newest first, optionally only those in `status`, at most `limit`.
    pub async fn list_jobs(
        &self,
        status: Option<JobStatus>,
        limit: u32,
    ) -> Result<Vec<JobRecord>, ServiceError> {
        Ok(self.inner.store.list_jobs(status, limit).await?)
    }

    /// One job.
    pub async fn job(&self, id: Uuid) -> Result<JobRecord, ServiceError> {
        Ok(self.inner.store.get_job(id).await?)
    }

    /// Cancel a job: a queued one at once, a running one at its next checkpoint. A job that has
    /// already finished is a conflict (a cancelled one stays cancelled).
    pub async fn cancel_job(&self, id: Uuid) -> Result<JobRecord, ServiceError> {
        let job = self.inner.store.request_cancel(id).await?;
        if matches!(job.status, JobStatus::Succeeded | JobStatus::Failed) {
            return Err(ServiceError::Conflict {
                reason: format!("job {id} already {}", job.status.as_str()),
            });
        }
        Ok(job)
    }
}
