//! The store's one error type.
use thiserror::Error;
use uuid::Uuid;

/// Anything a `Store` call can fail with.
#[derive(Debug, Error)]
pub enum StoreError {
    /// The dataset, job, policy or moment field does not exist.
    #[error("{what} `{id}` not found")]
    NotFound {
        /// `dataset`, `job`, `policy`, `policy version` or `moment field`.
        what: &'static str,
        /// The identifier asked for.
        id: String,
    },
    /// The caller no longer holds the job's lease (it expired and another worker took it, or the
    /// job was finished or handed back).
    #[error("job `{job}`: lease is no longer held by `{owner}`")]
    LeaseLost {
        /// The job.
        job: Uuid,
        /// The worker that thought it held the lease.
        owner: String,
    },
    /// The database URL's scheme is neither `sqlite:` nor `postgres:`/`postgresql:`.
    #[error("unsupported database URL scheme in `{url}` (use sqlite: or postgres:)")]
    UnsupportedUrl {
        /// The URL with any password removed.
        url: String,
    },
    /// A stored value could not be decoded (a blob of the wrong length, bad JSON, bad enum text).
    #[error("corrupt {what} in the store: {reason}")]
    Corrupt {
        /// What was being decoded.
        what: &'static str,
        /// Why it failed.
        reason: String,
    },
    /// The database driver failed.
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    /// Running the migrations failed.
    #[error("migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
}

impl StoreError {
    /// A `Corrupt` error for `what`.
    pub(crate) fn corrupt(what: &'static str, reason: impl std::fmt::Display) -> Self {
        StoreError::Corrupt {
            what,
            reason: reason.to_string(),
        }
    }
}
