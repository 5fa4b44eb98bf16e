//! Records the store reads and writes: datasets, jobs, policy versions and moment fields.
use causalnav_core::estimate::{MomentField, Schema};
use serde::{Deserialize, Serialize};
use uuid::Uuid;

/// Which engine a store runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Engine {
    /// An embedded SQLite file in WAL mode.
    Sqlite,
    /// A PostgreSQL server (several replicas may share it).
    Postgres,
}

/// Per-dimension `[min, max]` of a dataset's states and features (empty before the first row).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Bounds {
    /// `[min, max]` per state dimension, over both `state` and `next_state`.
    pub state: Vec<[f64; 2]>,
    /// `[min, max]` per feature dimension.
    pub feature: Vec<[f64; 2]>,
}

/// A dataset as listed: schema, counts per action, bounds and stored size (docs/design.md §5.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// The dataset's id.
    pub id: Uuid,
    /// Its human name.
    pub name: String,
    /// Its validated schema.
    pub schema: Schema,
    /// Creation time, ms since the epoch.
    pub created_ms: i64,
    /// Number of transitions stored.
    pub rows: u64,
    /// Transitions per action, indexed like `schema.actions`.
    pub action_counts: Vec<u64>,
    /// Rows carrying a logged propensity.
    pub propensity_rows: u64,
    /// Rows carrying a logged reward.
    pub reward_rows: u64,
    /// Rows that ended their episode in a failure (docs/design.md §2).
    #[serde(default)]
    pub failure_rows: u64,
    /// Rows that ended their episode at the goal.
    #[serde(default)]
    pub goal_rows: u64,
    /// Bounds of the stored states and features.
    pub bounds: Bounds,
    /// Bytes of packed transition blobs.
    pub size_bytes: u64,
}

/// The state of a job (docs/design.md §5.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    /// Waiting for a worker.
    Queued,
    /// Claimed by a worker that holds its lease.
    Running,
    /// Finished with a result.
    Succeeded,
    /// Finished with an error.
    Failed,
    /// Cancelled by a user before it finished.
    Cancelled,
}

impl JobStatus {
    /// The text stored in the `status` column.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// Parse the stored text.
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "queued" => JobStatus::Queued,
            "running" => JobStatus::Running,
            "succeeded" => JobStatus::Succeeded,
            "failed" => JobStatus::Failed,
            "cancelled" => JobStatus::Cancelled,
            _ => return None,
        })
    }

    /// Succeeded, failed or cancelled: the job will not change again.
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled
        )
    }
}

/// What a job computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobKind {
    /// Estimate a moment field and store it.
    Estimate,
    /// Estimate, solve a policy and publish it under a name.
    Plan,
}

impl JobKind {
    /// The text stored in the `kind` column.
    pub fn as_str(self) -> &'static str {
        match self {
            JobKind::Estimate => "estimate",
            JobKind::Plan => "plan",
        }
    }

    /// Parse the stored text.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "estimate" => Some(JobKind::Estimate),
            "plan" => Some(JobKind::Plan),
            _ => None,
        }
    }
}

/// A job to enqueue; `spec` is the validated job spec as JSON (see `jobs::JobSpec`).
#[derive(Debug, Clone, PartialEq)]
pub struct NewJob {
    /// Estimate or plan.
    pub kind: JobKind,
    /// The dataset the job reads.
    pub dataset: Uuid,
    /// The full spec, stored verbatim.
    pub spec: serde_json::Value,
}

/// A policy version: 1, 2, … per name, immutable once published. The database holds it as a
/// BIGINT and the wire as a u64; those edges convert, everything between passes this type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct PolicyVersion(u32);

impl PolicyVersion {
    /// Version number `n`.
    pub const fn new(n: u32) -> Self {
        Self(n)
    }

    /// The version number.
    pub const fn get(self) -> u32 {
        self.0
    }
}

impl std::fmt::Display for PolicyVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl From<u32> for PolicyVersion {
    fn from(n: u32) -> Self {
        Self(n)
    }
}

impl From<PolicyVersion> for u32 {
    fn from(v: PolicyVersion) -> Self {
        v.0
    }
}

impl From<PolicyVersion> for u64 {
    fn from(v: PolicyVersion) -> Self {
        u64::from(v.0)
    }
}

impl From<PolicyVersion> for i64 {
    fn from(v: PolicyVersion) -> Self {
        i64::from(v.0)
    }
}

impl TryFrom<i64> for PolicyVersion {
    type Error = std::num::TryFromIntError;

    fn try_from(n: i64) -> Result<Self, Self::Error> {
        u32::try_from(n).map(Self)
    }
}

impl TryFrom<u64> for PolicyVersion {
    type Error = std::num::TryFromIntError;

    fn try_from(n: u64) -> Result<Self, Self::Error> {
        u32::try_from(n).map(Self)
    }
}

/// What a finished job produced and where it lives.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ArtifactRef {
    /// A published policy version.
    Policy {
        /// The policy name.
        name: String,
        /// The version the job published.
        version: PolicyVersion,
    },
    /// A stored moment field.
    MomentField {
        /// The moment field's id.
        id: Uuid,
    },
}

/// A job row (docs/design.md §5.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    /// The job's id.
    pub id: Uuid,
    /// Estimate or plan.
    pub kind: JobKind,
    /// The dataset it reads.
    pub dataset: Uuid,
    /// The spec as submitted.
    pub spec: serde_json::Value,
    /// Current status.
    pub status: JobStatus,
    /// Progress in [0, 1] of the whole job.
    pub progress: f64,
    /// The stage the job is in (e.g. `loading`, `estimating`, `planning`).
    pub stage: String,
    /// When it was enqueued, ms since the epoch.
    pub created_ms: i64,
    /// When a worker first claimed it.
    pub started_ms: Option<i64>,
    /// When it reached a terminal status.
    pub finished_ms: Option<i64>,
    /// Last write to the row.
    pub updated_ms: i64,
    /// The error of a failed job.
    pub error: Option<String>,
    /// The result summary of a succeeded job.
    pub result: Option<serde_json::Value>,
    /// The artifact a succeeded job stored.
    pub artifact: Option<ArtifactRef>,
    /// The worker holding the lease, while running.
    pub lease_owner: Option<String>,
    /// When the lease ends unless renewed, ms since the epoch.
    pub lease_expires_ms: Option<i64>,
    /// A user asked to cancel it.
    pub cancel_requested: bool,
    /// How many times a worker claimed it.
    pub attempts: u32,
}

/// Stage and fraction of a running job, written to its row by the heartbeat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// The stage name.
    pub stage: String,
    /// Whole-job progress in [0, 1].
    pub fraction: f64,
}

/// What a lease renewal learned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LeaseState {
    /// A user asked to cancel the job.
    pub cancel_requested: bool,
}

/// Queued and running job counts, for the `queue depth` metric.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct QueueDepth {
    /// Jobs waiting for a worker.
    pub queued: u64,
    /// Jobs claimed by a worker.
    pub running: u64,
}

/// A policy version to publish.
#[derive(Debug, Clone, PartialEq)]
pub struct NewPolicy {
    /// The name the version is published under (the job's `publish_as`).
    pub name: String,
    /// The encoded policy (`Policy::to_bytes`).
    pub blob: Vec<u8>,
    /// The settings it was planned with, shown by `GET /policies/{name}`.
    pub settings: serde_json::Value,
    /// The dataset it was learned from.
    pub dataset: Uuid,
    /// The job that produced it, if any.
    pub job: Option<Uuid>,
}

/// A stored, immutable policy version (without its blob).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyVersionInfo {
    /// The policy name.
    pub name: String,
    /// The version, 1, 2, … per name.
    pub version: PolicyVersion,
    /// The settings it was planned with.
    pub settings: serde_json::Value,
    /// The dataset it was learned from.
    pub dataset: Uuid,
    /// The job that produced it.
    pub job: Option<Uuid>,
    /// When it was published, ms since the epoch.
    pub created_ms: i64,
    /// Size of the encoded policy.
    pub size_bytes: u64,
    /// This is the version the name currently points at.
    pub current: bool,
}

/// A moment field to store.
#[derive(Debug, Clone, PartialEq)]
pub struct NewMomentField {
    /// The dataset it was estimated from.
    pub dataset: Uuid,
    /// The job that produced it, if any.
    pub job: Option<Uuid>,
    /// The query points, row-major `points × (state_dim + feature_dim)`.
    pub points: Vec<f64>,
    /// The estimator settings used, as JSON.
    pub settings: serde_json::Value,
    /// The field.
    pub field: MomentField,
}

/// A stored moment field with its query points.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredMomentField {
    /// Its id.
    pub id: Uuid,
    /// The dataset it was estimated from.
    pub dataset: Uuid,
    /// The job that produced it.
    pub job: Option<Uuid>,
    /// The query points, row-major.
    pub points: Vec<f64>,
    /// The estimator settings used.
    pub settings: serde_json::Value,
    /// The field.
    pub field: MomentField,
    /// When it was stored, ms since the epoch.
    pub created_ms: i64,
}

/// A job's artifact, written in the same transaction that marks the job succeeded.
#[derive(Debug, Clone, PartialEq)]
pub enum NewArtifact {
    /// Publish a policy version and move its name to it.
    Policy(NewPolicy),
    /// Store a moment field.
    MomentField(NewMomentField),
}

/// How a job ended.
#[derive(Debug, Clone, PartialEq)]
// The success variant is built once per job; boxing it would buy nothing.
#[allow(clippy::large_enum_variant)]
pub enum JobOutcome {
    /// Success with a result summary and optionally an artifact.
    Succeeded {
        /// The JSON summary shown by `GET /jobs/{id}`.
        result: serde_json::Value,
        /// What to store with it.
        artifact: Option<NewArtifact>,
    },
    /// Failure with a message for the user.
    Failed {
        /// What went wrong.
        error: String,
    },
    /// The user's cancellation took effect.
    Cancelled,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_policy_version_is_a_bare_number_in_json_and_text() {
        let v = PolicyVersion::new(7);
        assert_eq!(serde_json::to_string(&v).unwrap(), "7");
        assert_eq!(serde_json::from_str::<PolicyVersion>("7").unwrap(), v);
        assert_eq!(v.to_string(), "7");
        let artifact = ArtifactRef::Policy {
            name: "p".into(),
            version: v,
        };
        assert_eq!(
            serde_json::to_string(&artifact).unwrap(),
            r#"{"type":"policy","name":"p","version":7}"#
        );
    }

    #[test]
    fn only_numbers_that_fit_become_policy_versions() {
        assert_eq!(PolicyVersion::try_from(3i64), Ok(PolicyVersion::new(3)));
        assert!(PolicyVersion::try_from(-1i64).is_err());
        assert!(PolicyVersion::try_from(u64::from(u32::MAX) + 1).is_err());
        assert_eq!(i64::from(PolicyVersion::new(u32::MAX)), i64::from(u32::MAX));
    }
}

/// One stored version of an elevation map (docs/design.md §5.1f).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapInfo {
    /// The map's name.
    pub name: String,
    /// Its version under the name, 1 for the first upload.
    pub version: u32,
    /// Where its nodes lie.
    pub geometry: causalnav_core::terrain::MapGeometry,
    /// The lowest and highest height.
    pub height_range: [f64; 2],
    /// Hex SHA-256 of the uploaded body, so a client can tell which file a version holds.
    pub sha256: String,
    /// Bytes of stored heights (4 per node).
    pub size_bytes: u64,
    /// Upload time, ms since the epoch.
    pub created_ms: i64,
    /// This is the name's newest version, the one a bare name resolves to.
    pub latest: bool,
}

/// A map to store as the next version of `name`.
#[derive(Debug, Clone)]
pub struct NewMap<'a> {
    /// The name (the same rule as a policy name).
    pub name: &'a str,
    /// The validated map.
    pub map: &'a causalnav_core::terrain::ElevationMap,
    /// Hex SHA-256 of the uploaded body.
    pub sha256: &'a str,
}

/// Longest policy or map name, in bytes.
pub const MAX_NAME_BYTES: usize = 128;

/// The rule for every published name (policies, maps): 1–128 bytes of `[A-Za-z0-9._-]`, so a
/// name is a plain path segment and the `name` of `name@version`. The error says which part of
/// the rule is broken.
pub fn check_name(name: &str) -> Result<(), &'static str> {
    if name.is_empty() {
        return Err("must not be empty");
    }
    if name.len() > MAX_NAME_BYTES {
        return Err("longer than 128 bytes");
    }
    if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
    {
        return Err("may contain only A-Z, a-z, 0-9, `.`, `_` and `-`");
    }
    Ok(())
}

/// A map name with an optional pinned version: `name` or `name@version` (docs/design.md
/// §5.1f).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct MapRef {
    /// The map's name.
    pub name: String,
    /// The version; `None` = the newest.
    pub version: Option<u32>,
}

impl MapRef {
    /// Parse `name` or `name@version`; the error says what is wrong.
    pub fn parse(text: &str) -> Result<Self, String> {
        let (name, version) = match text.rsplit_once('@') {
            Some((n, v)) => {
                let v: u32 = v
                    .parse()
                    .map_err(|_| "the part after `@` must be a version number".to_owned())?;
                (n, Some(v))
            }
            None => (text, None),
        };
        check_name(name).map_err(|reason| format!("map name `{name}` {reason}"))?;
        Ok(Self {
            name: name.to_owned(),
            version,
        })
    }
}

impl std::fmt::Display for MapRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.version {
            Some(v) => write!(f, "{}@{v}", self.name),
            None => f.write_str(&self.name),
        }
    }
}
