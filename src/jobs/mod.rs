//! Background jobs (docs/design.md §5.4): specs, submission, the leased runner and the work it calls.
//!
//! `submit` validates a spec against its dataset and enqueues it; `Runner::start` claims jobs
//! with a renewable lease, runs their `JobWork` off the async runtime and writes progress,
//! cancellation and results (a plan job's policy version is published in the same transaction
//! that marks it succeeded).

mod runner;
mod spec;
mod work;

pub use runner::{JobEvent, JobWaker, Runner, RunnerConfig, RunnerHandle};
pub use spec::{validate_policy_name, EstimateJob, JobSpec, PlanJob, SpecError};
pub use work::{JobWork, PipelineWork, ProgressFn, WorkArtifact, WorkError, WorkOutput};

use crate::store::{JobRecord, NewJob, Store, StoreError};
use thiserror::Error;

/// A job that was not enqueued.
#[derive(Debug, Error)]
pub enum SubmitError {
    /// The spec is malformed or does not fit its dataset (400).
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// The dataset does not exist (404) or the store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// Validate `spec` against its dataset's schema, enqueue it, and wake a local worker.
pub async fn submit(
    store: &dyn Store,
    spec: &JobSpec,
    waker: Option<&JobWaker>,
) -> Result<JobRecord, SubmitError> {
    let info = store.get_dataset(spec.dataset()).await?;
    spec.validate(&info.schema)?;
    let job = store
        .enqueue_job(NewJob {
            kind: spec.kind(),
            dataset: spec.dataset(),
            spec: spec.to_json(),
        })
        .await?;
    if let Some(w) = waker {
        w.wake();
    }
    Ok(job)
}
