//! Job use-cases: submit (validated against the dataset before it is queued), list, show, cancel,
//! and watch for changes (the dashboard's live view, docs/design.md §5.5).
use std::collections::HashMap;
use std::time::Duration;

use futures::Stream;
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

    /// The jobs a watch follows (the one named, or the [`WATCHED_JOBS`] newest) as they are now,
    /// then each job again whenever its status, stage, progress or cancel flag changes. The
    /// store is read every [`JOB_WATCH_PERIOD`], so a change reaches the watcher within that
    /// period plus one store read. The stream ends at shutdown, after a store error (which it
    /// yields), and, when it follows one job, once that job is terminal.
    pub fn watch_jobs(
        &self,
        job: Option<Uuid>,
    ) -> impl Stream<Item = Result<Vec<JobRecord>, ServiceError>> + Send + 'static {
        let mut tick = tokio::time::interval(JOB_WATCH_PERIOD);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let watch = JobWatch {
            service: self.clone(),
            job,
            seen: HashMap::new(),
            tick,
            first: true,
            done: false,
        };
        futures::stream::unfold(watch, |mut w| async move {
            loop {
                if w.done {
                    return None;
                }
                tokio::select! {
                    _ = w.service.shutdown_token().cancelled() => return None,
                    _ = w.tick.tick() => {}
                }
                let rows = match w.job {
                    Some(id) => w.service.job(id).await.map(|j| vec![j]),
                    None => w.service.list_jobs(None, WATCHED_JOBS).await,
                };
                let rows = match rows {
                    Ok(rows) => rows,
                    Err(e) => {
                        w.done = true;
                        return Some((Err(e), w));
                    }
                };
                if w.job.is_some() && rows.iter().all(|j| j.status.is_terminal()) {
                    w.done = true;
                }
                // Only the rows of this read are remembered, so a watch open for weeks holds
                // at most WATCHED_JOBS marks.
                let mut seen = HashMap::with_capacity(rows.len());
                let changed: Vec<JobRecord> = rows
                    .into_iter()
                    .filter(|j| {
                        let mark = JobMark::of(j);
                        let new = w.seen.get(&j.id) != Some(&mark);
                        seen.insert(j.id, mark);
                        new
                    })
                    .collect();
                w.seen = seen;
                if !changed.is_empty() || std::mem::take(&mut w.first) {
                    return Some((Ok(changed), w));
                }
            }
        })
    }
}

/// How often a job watch reads the store: the dashboard's live-progress latency is at most
/// this plus one read.
pub const JOB_WATCH_PERIOD: Duration = Duration::from_millis(200);

/// How many of the newest jobs a watch without a job id follows.
pub const WATCHED_JOBS: u32 = 100;

/// The part of a job row whose change a watcher is told of.
#[derive(Debug, Clone, PartialEq)]
struct JobMark {
    status: JobStatus,
    stage: String,
    progress: f64,
    cancel_requested: bool,
    attempts: u32,
}

impl JobMark {
    fn of(j: &JobRecord) -> Self {
        Self {
            status: j.status,
            stage: j.stage.clone(),
            progress: j.progress,
            cancel_requested: j.cancel_requested,
            attempts: j.attempts,
        }
    }
}

/// The state of one watch between store reads.
struct JobWatch {
    service: Service,
    job: Option<Uuid>,
    seen: HashMap<Uuid, JobMark>,
    tick: tokio::time::Interval,
    first: bool,
    done: bool,
}
