//! The numerical step of a job, behind one trait so the runner's queue, lease, progress and
//! cancellation mechanics do not depend on how the work is done.
use super::spec::JobSpec;
use crate::estimate::{Dataset, MomentField};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use thiserror::Error;
use uuid::Uuid;

/// Reports `(stage, whole-job fraction in [0, 1])`; cheap to call often (the runner throttles
/// what reaches the store).
pub type ProgressFn<'a> = &'a (dyn Fn(&str, f64) + Sync);

/// What a job's work produced.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkArtifact {
    /// A policy to publish under the spec's `publish_as`.
    Policy {
        /// `Policy::to_bytes()`.
        blob: Vec<u8>,
        /// The settings shown with the version.
        settings: serde_json::Value,
    },
    /// A moment field to store.
    MomentField {
        /// The query points, row-major `(s, c)`.
        points: Vec<f64>,
        /// The estimator settings used.
        settings: serde_json::Value,
        /// The field.
        field: MomentField,
    },
}

/// A job's result: a JSON summary for `GET /jobs/{id}` and the artifact to store with it.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkOutput {
    /// Summary shown to the user (iterations, termination, diagnostics counts, …).
    pub result: serde_json::Value,
    /// What to store in the same transaction that marks the job succeeded.
    pub artifact: WorkArtifact,
}

/// Why the work did not produce an output.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum WorkError {
    /// The cancel flag was seen; the runner decides whether that means cancelled or handed back.
    #[error("cancelled")]
    Cancelled,
    /// The settings are invalid for this dataset (a user error, shown as the job's error).
    #[error("invalid settings: {0}")]
    Settings(String),
    /// Estimation or planning failed.
    #[error("{0}")]
    Failed(String),
}

/// The job's numerical step. `run` is called on a blocking thread (`spawn_blocking`), must check
/// `cancel` regularly, and reports progress through `progress`.
pub trait JobWork: Send + Sync + 'static {
    /// Do the job's work on its dataset.
    fn run(
        &self,
        job: Uuid,
        spec: &JobSpec,
        data: Arc<Dataset>,
        progress: ProgressFn<'_>,
        cancel: &AtomicBool,
    ) -> Result<WorkOutput, WorkError>;
}
