//! The one error of the service's use-cases. Each variant keeps its typed cause; the front ends
//! map it to a wire error in one place (`api::error`, docs/design.md §5.1).
use thiserror::Error;

use crate::ingest::IngestError;
use crate::jobs::SpecError;
use crate::store::StoreError;
use causalnav_core::estimate::{EstimateError, SchemaError, SettingsError};
use causalnav_core::plan::QueryError;
use causalnav_core::PointError;

/// Everything a use-case of the service can fail with.
#[derive(Debug, Error)]
pub enum ServiceError {
    /// The store failed, or a named record does not exist.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A job spec is malformed or does not fit its dataset.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// An upload was refused; nothing of it is stored.
    #[error(transparent)]
    Ingest(#[from] IngestError),
    /// A policy query cannot be answered.
    #[error(transparent)]
    Query(#[from] QueryError),
    /// The estimator settings of a moments request are invalid.
    #[error(transparent)]
    EstimatorSettings(#[from] SettingsError),
    /// The estimator refused the request's data or points.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    /// A dataset schema breaks a rule of docs/design.md §2.
    #[error(transparent)]
    Schema(#[from] SchemaError),
    /// An uploaded elevation map breaks a rule of docs/design.md §2.1; nothing is stored.
    #[error(transparent)]
    Map(#[from] causalnav_core::terrain::MapError),
    /// A query's map-derived features cannot be looked up (off the map, or a feature vector
    /// of neither length).
    #[error(transparent)]
    Derived(causalnav_core::terrain::DerivedError),
    /// A streamed body is larger than the configured limit; nothing is stored.
    #[error("request body exceeds the limit of {limit_bytes} bytes")]
    PayloadTooLarge {
        /// The configured limit.
        limit_bytes: u64,
    },
    /// The body's content type is not one the route reads.
    #[error("unsupported content type `{content_type}`; use {expected}")]
    UnsupportedMediaType {
        /// The content type given.
        content_type: String,
        /// What the route reads, in words.
        expected: &'static str,
    },
    /// The points of a moments request are not valid query points (docs/design.md §2).
    #[error(transparent)]
    Points(PointError),
    /// A request field is malformed or out of range.
    #[error("invalid `{field}`: {reason}")]
    InvalidArgument {
        /// The field, as named in the request.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A batch is larger than the configured limit.
    #[error("`{field}` has {got} entries, the limit is {limit}")]
    TooManyItems {
        /// The field holding the batch.
        field: &'static str,
        /// Entries given.
        got: usize,
        /// The configured limit.
        limit: usize,
    },
    /// The request conflicts with the current state (e.g. cancelling a finished job).
    #[error("{reason}")]
    Conflict {
        /// Why the request cannot be applied now.
        reason: String,
    },
    /// The service is shutting down or a dependency is unreachable.
    #[error("service unavailable: {reason}")]
    Unavailable {
        /// What is unavailable.
        reason: String,
    },
    /// A fault inside the service (a worker task died, a stored policy is unreadable, ...).
    #[error("internal error: {reason}")]
    Internal {
        /// What failed.
        reason: String,
    },
}

impl ServiceError {
    /// A malformed request field.
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidArgument {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl From<crate::jobs::SubmitError> for ServiceError {
    fn from(e: crate::jobs::SubmitError) -> Self {
        match e {
            crate::jobs::SubmitError::Spec(s) => Self::Spec(s),
            crate::jobs::SubmitError::Store(s) => Self::Store(s),
        }
    }
}
