//! What the service keeps durably (docs/design.md §5.4), one trait per aggregate and the `Store`
//! umbrella over them all.
use super::chunk::{ChunkStats, TransitionChunk};
use super::error::StoreError;
use super::types::*;
use async_trait::async_trait;
use causalnav_core::estimate::{Dataset, Schema};
use std::time::Duration;
use uuid::Uuid;

/// The outcome of starting an upload.
pub enum UploadBegin {
    /// The idempotency key was used before: the stored response JSON of that request.
    Replay(String),
    /// A fresh upload transaction; drop it to roll back.
    Started(Box<dyn UploadTx>),
}

/// One upload's database transaction. It holds the dataset's write lock until it is committed
/// or dropped (dropping rolls everything back, so a failed upload leaves no rows).
#[async_trait]
pub trait UploadTx: Send {
    /// The dataset's schema, read under the lock.
    fn schema(&self) -> &Schema;
    /// Rows the dataset held when the upload began.
    fn rows_before(&self) -> u64;
    /// Write one chunk of validated transitions.
    async fn write_chunk(&mut self, chunk: &TransitionChunk) -> Result<(), StoreError>;
    /// The upload's statistics so far (rows, counts per action, bounds).
    fn stats(&self) -> &ChunkStats;
    /// Fold the statistics into the dataset, store `response` under the idempotency key given to
    /// `begin_upload` (if any), and commit.
    async fn commit(self: Box<Self>, response: &str) -> Result<(), StoreError>;
}

/// What the engine is and whether it answers; the part of `Store` that is about the database
/// itself rather than one aggregate.
#[async_trait]
pub trait StoreBackend: Send + Sync {
    /// The engine behind this store.
    fn engine(&self) -> Engine;

    /// A cheap round trip, for `/readyz`.
    async fn ping(&self) -> Result<(), StoreError>;
}

/// Datasets and their transitions.
#[async_trait]
pub trait DatasetStore: Send + Sync {
    /// Create an empty dataset. The caller validates the schema first.
    async fn create_dataset(&self, name: &str, schema: &Schema) -> Result<DatasetInfo, StoreError>;

    /// All datasets, oldest first.
    async fn list_datasets(&self) -> Result<Vec<DatasetInfo>, StoreError>;

    /// One dataset with its counts and bounds.
    async fn get_dataset(&self, id: Uuid) -> Result<DatasetInfo, StoreError>;

    /// Start an upload: lock the dataset, and either replay the response stored under
    /// `idempotency_key` or open a transaction that chunks stream into.
    async fn begin_upload(
        &self,
        dataset: Uuid,
        idempotency_key: Option<&str>,
    ) -> Result<UploadBegin, StoreError>;

    /// Every stored transition of a dataset, in upload order, as an `estimate::Dataset`.
    async fn load_dataset(&self, id: Uuid) -> Result<Dataset, StoreError>;
}

/// The job queue: rows, leases and how jobs end.
#[async_trait]
pub trait JobQueue: Send + Sync {
    /// Enqueue a job (status `queued`).
    async fn enqueue_job(&self, job: NewJob) -> Result<JobRecord, StoreError>;

    /// One job.
    async fn get_job(&self, id: Uuid) -> Result<JobRecord, StoreError>;

    /// Jobs, newest first, optionally of one status, at most `limit`.
    async fn list_jobs(
        &self,
        status: Option<JobStatus>,
        limit: u32,
    ) -> Result<Vec<JobRecord>, StoreError>;

    /// Ask to cancel: a queued job becomes `cancelled` at once, a running one gets
    /// `cancel_requested` (its worker stops it), a finished one is returned unchanged.
    async fn request_cancel(&self, id: Uuid) -> Result<JobRecord, StoreError>;

    /// Claim the oldest claimable job for `owner`: a queued one, or a running one whose lease
    /// expired (its worker died). Running jobs with an expired lease that were already claimed
    /// `max_attempts` times are failed instead. Safe under concurrent claimers on one database:
    /// a job is held by at most one live lease.
    async fn claim_job(
        &self,
        owner: &str,
        lease: Duration,
        max_attempts: u32,
    ) -> Result<Option<JobRecord>, StoreError>;

    /// Extend `owner`'s lease by `lease` from now and write the progress, if given.
    /// `LeaseLost` when `owner` no longer holds it.
    async fn renew_lease(
        &self,
        id: Uuid,
        owner: &str,
        lease: Duration,
        progress: Option<&Progress>,
    ) -> Result<LeaseState, StoreError>;

    /// Give a running job back to the queue (graceful shutdown): status `queued`, lease cleared,
    /// and the claim not counted as an attempt.
    async fn hand_back(&self, id: Uuid, owner: &str) -> Result<(), StoreError>;

    /// Finish a job `owner` holds. A success's artifact (policy version with the name moved to
    /// it, or moment field) is written in the same transaction as the status, so a job whose
    /// lease was lost publishes nothing (`LeaseLost`).
    async fn finish_job(
        &self,
        id: Uuid,
        owner: &str,
        outcome: JobOutcome,
    ) -> Result<JobRecord, StoreError>;

    /// Queued and running job counts.
    async fn queue_depth(&self) -> Result<QueueDepth, StoreError>;
}

/// Published policies: immutable versions and the name pointing at the current one.
#[async_trait]
pub trait PolicyStore: Send + Sync {
    /// Publish a new immutable version under `policy.name` and move the name to it, atomically.
    async fn publish_policy(&self, policy: NewPolicy) -> Result<PolicyVersionInfo, StoreError>;

    /// The current version of every policy name.
    async fn list_policies(&self) -> Result<Vec<PolicyVersionInfo>, StoreError>;

    /// A policy version; `None` = the name's current version.
    async fn get_policy(
        &self,
        name: &str,
        version: Option<PolicyVersion>,
    ) -> Result<PolicyVersionInfo, StoreError>;

    /// Every version of a name, oldest first.
    async fn list_policy_versions(&self, name: &str) -> Result<Vec<PolicyVersionInfo>, StoreError>;

    /// The encoded policy of one version.
    async fn load_policy_blob(
        &self,
        name: &str,
        version: PolicyVersion,
    ) -> Result<Vec<u8>, StoreError>;

    /// `(name, current version)` of every policy: what a cache polls to follow other replicas.
    async fn current_versions(&self) -> Result<Vec<(String, PolicyVersion)>, StoreError>;
}

/// Elevation maps: immutable versions under a name (docs/design.md §5.1f).
#[async_trait]
pub trait MapStore: Send + Sync {
    /// Store `map` as the next version of its name, atomically.
    async fn put_map(&self, map: NewMap<'_>) -> Result<MapInfo, StoreError>;

    /// The newest version of every map name.
    async fn list_maps(&self) -> Result<Vec<MapInfo>, StoreError>;

    /// A map version; `None` = the name's newest.
    async fn get_map(&self, name: &str, version: Option<u32>) -> Result<MapInfo, StoreError>;

    /// Every version of a name, oldest first.
    async fn list_map_versions(&self, name: &str) -> Result<Vec<MapInfo>, StoreError>;

    /// The heights of one version, reassembled into the map.
    async fn load_map(
        &self,
        name: &str,
        version: u32,
    ) -> Result<causalnav_core::terrain::ElevationMap, StoreError>;

    /// The map a reference names (`name@version`, or `name` for the newest), reassembled.
    async fn load_map_ref(
        &self,
        r: &MapRef,
    ) -> Result<causalnav_core::terrain::ElevationMap, StoreError> {
        let version = match r.version {
            Some(v) => v,
            None => self.get_map(&r.name, None).await?.version,
        };
        self.load_map(&r.name, version).await
    }
}

/// Estimated moment fields.
#[async_trait]
pub trait MomentFieldStore: Send + Sync {
    /// Store a moment field outside a job (e.g. from a test or a tool).
    async fn put_moment_field(&self, field: NewMomentField) -> Result<Uuid, StoreError>;

    /// A stored moment field.
    async fn get_moment_field(&self, id: Uuid) -> Result<StoredMomentField, StoreError>;
}

/// The durable store, every aggregate on one database. `connect(url)` picks the engine from the
/// URL scheme. Code that needs one aggregate can take just that trait; a `dyn Store` calls every
/// aggregate's methods without importing them.
pub trait Store:
    StoreBackend + DatasetStore + JobQueue + PolicyStore + MomentFieldStore + MapStore + 'static
{
}

// Any type with every part is a store, so `Arc<dyn Store>` needs no impl of its own per engine.
impl<T> Store for T where
    T: StoreBackend + DatasetStore + JobQueue + PolicyStore + MomentFieldStore + MapStore + 'static
{
}
