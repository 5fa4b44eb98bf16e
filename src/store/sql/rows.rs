//! A row's columns as plain Rust values, and their decoding into the store's records. Nothing
//! here knows the engine: `SqlStore` reads the columns (`read_*` in mod.rs), these decode them.
use crate::store::chunk::{unpack_bounds, unpack_f64, unpack_u64};
use crate::store::error::StoreError;
use crate::store::types::*;
use causalnav_core::estimate::{LegacyMomentField, MomentField, Schema};
use uuid::Uuid;

/// Parse a stored UUID.
pub(crate) fn parse_uuid(what: &'static str, s: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(s).map_err(|e| StoreError::corrupt(what, e))
}

/// Parse stored JSON.
pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(
    what: &'static str,
    s: &str,
) -> Result<T, StoreError> {
    serde_json::from_str(s).map_err(|e| StoreError::corrupt(what, e))
}

/// Encode a value the store itself produced as JSON text.
pub(crate) fn to_json<T: serde::Serialize>(
    what: &'static str,
    v: &T,
) -> Result<String, StoreError> {
    // Serialising our own plain structs cannot fail; the error path keeps this total anyway.
    serde_json::to_string(v).map_err(|e| StoreError::corrupt(what, e))
}

/// The columns of a `datasets` row, engine-independent.
pub(crate) struct DatasetParts {
    pub id: String,
    pub name: String,
    pub schema: String,
    pub created_ms: i64,
    pub row_count: i64,
    pub action_counts: Vec<u8>,
    pub propensity_rows: i64,
    pub reward_rows: i64,
    pub failure_rows: i64,
    pub goal_rows: i64,
    pub bounds: Vec<u8>,
    pub size_bytes: i64,
}

impl DatasetParts {
    /// Decode into a `DatasetInfo`.
    pub fn decode(self) -> Result<DatasetInfo, StoreError> {
        let schema: Schema = parse_json("dataset schema", &self.schema)?;
        let action_counts = unpack_u64(
            "dataset action counts",
            &self.action_counts,
            schema.action_count(),
        )?;
        let bounds = unpack_bounds(&self.bounds, schema.state_dim(), schema.feature_dim())?;
        Ok(DatasetInfo {
            id: parse_uuid("dataset id", &self.id)?,
            name: self.name,
            schema,
            created_ms: self.created_ms,
            rows: self.row_count.max(0) as u64,
            action_counts,
            propensity_rows: self.propensity_rows.max(0) as u64,
            reward_rows: self.reward_rows.max(0) as u64,
            failure_rows: self.failure_rows.max(0) as u64,
            goal_rows: self.goal_rows.max(0) as u64,
            bounds,
            size_bytes: self.size_bytes.max(0) as u64,
        })
    }
}

/// The columns of a `jobs` row, engine-independent.
pub(crate) struct JobParts {
    pub id: String,
    pub kind: String,
    pub dataset_id: String,
    pub spec: String,
    pub status: String,
    pub progress: f64,
    pub stage: String,
    pub created_ms: i64,
    pub started_ms: Option<i64>,
    pub finished_ms: Option<i64>,
    pub updated_ms: i64,
    pub error: Option<String>,
    pub result: Option<String>,
    pub artifact: Option<String>,
    pub lease_owner: Option<String>,
    pub lease_expires_ms: Option<i64>,
    pub cancel_requested: bool,
    pub attempts: i64,
}

impl JobParts {
    /// Decode into a `JobRecord`.
    pub fn decode(self) -> Result<JobRecord, StoreError> {
        Ok(JobRecord {
            id: parse_uuid("job id", &self.id)?,
            kind: JobKind::parse(&self.kind)
                .ok_or_else(|| StoreError::corrupt("job kind", &self.kind))?,
            dataset: parse_uuid("job dataset", &self.dataset_id)?,
            spec: parse_json("job spec", &self.spec)?,
            status: JobStatus::parse(&self.status)
                .ok_or_else(|| StoreError::corrupt("job status", &self.status))?,
            progress: self.progress,
            stage: self.stage,
            created_ms: self.created_ms,
            started_ms: self.started_ms,
            finished_ms: self.finished_ms,
            updated_ms: self.updated_ms,
            error: self.error,
            result: self
                .result
                .as_deref()
                .map(|r| parse_json("job result", r))
                .transpose()?,
            artifact: self
                .artifact
                .as_deref()
                .map(|a| parse_json("job artifact", a))
                .transpose()?,
            lease_owner: self.lease_owner,
            lease_expires_ms: self.lease_expires_ms,
            cancel_requested: self.cancel_requested,
            attempts: self.attempts.max(0) as u32,
        })
    }
}

/// The columns of a policy version row, engine-independent.
pub(crate) struct VersionParts {
    pub name: String,
    pub version: i64,
    pub settings: String,
    pub dataset_id: String,
    pub job_id: Option<String>,
    pub created_ms: i64,
    pub size_bytes: i64,
    pub is_current: bool,
}

impl VersionParts {
    /// Decode into a `PolicyVersionInfo`.
    pub fn decode(self) -> Result<PolicyVersionInfo, StoreError> {
        Ok(PolicyVersionInfo {
            name: self.name,
            version: PolicyVersion::try_from(self.version)
                .map_err(|e| StoreError::corrupt("policy version", e))?,
            settings: parse_json("policy settings", &self.settings)?,
            dataset: parse_uuid("policy dataset", &self.dataset_id)?,
            job: self
                .job_id
                .as_deref()
                .map(|j| parse_uuid("policy job", j))
                .transpose()?,
            created_ms: self.created_ms,
            size_bytes: self.size_bytes.max(0) as u64,
            current: self.is_current,
        })
    }
}

/// The columns of a moment field row, engine-independent.
pub(crate) struct FieldParts {
    pub id: String,
    pub dataset_id: String,
    pub job_id: Option<String>,
    pub points: Vec<u8>,
    pub settings: String,
    pub field: Vec<u8>,
    pub created_ms: i64,
}

impl FieldParts {
    /// Decode into a `StoredMomentField`.
    pub fn decode(self) -> Result<StoredMomentField, StoreError> {
        let field = decode_field(&self.field)?;
        let points = unpack_f64("moment field points", &self.points, self.points.len() / 8)?;
        Ok(StoredMomentField {
            id: parse_uuid("moment field id", &self.id)?,
            dataset: parse_uuid("moment field dataset", &self.dataset_id)?,
            job: self
                .job_id
                .as_deref()
                .map(|j| parse_uuid("moment field job", j))
                .transpose()?,
            points,
            settings: parse_json("moment field settings", &self.settings)?,
            field,
            created_ms: self.created_ms,
        })
    }
}

/// The header of a moment-field blob with overlap classes and standard errors
/// (docs/design.md §3.5). Blobs written before it have no header; they cannot start with these
/// bytes, because their fourth byte is the frame's variant index (0 or 1).
const FIELD_HEADER: &[u8; 8] = b"CNFIELD\x02";

/// Encode a moment field for its blob column: the header, then the postcard body.
pub(crate) fn encode_field(f: &MomentField) -> Result<Vec<u8>, StoreError> {
    let mut out = FIELD_HEADER.to_vec();
    let body = postcard::to_allocvec(f).map_err(|e| StoreError::corrupt("moment field", e))?;
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decode a moment-field blob, with its header or as stored before it.
pub(crate) fn decode_field(blob: &[u8]) -> Result<MomentField, StoreError> {
    let corrupt = |e: postcard::Error| StoreError::corrupt("moment field", e);
    match blob.strip_prefix(FIELD_HEADER.as_slice()) {
        Some(body) => postcard::from_bytes(body).map_err(corrupt),
        None => postcard::from_bytes::<LegacyMomentField>(blob)
            .map(MomentField::from)
            .map_err(corrupt),
    }
}

/// Milliseconds in a lease duration, saturating.
pub(crate) fn lease_ms(lease: std::time::Duration) -> i64 {
    i64::try_from(lease.as_millis()).unwrap_or(i64::MAX / 2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use causalnav_core::estimate::{Diagnostics, Overlap, ShiftFrame};

    fn field() -> MomentField {
        let mut f = MomentField::new(2, 2, 1, ShiftFrame::World);
        f.mu = vec![0.5, -1.0, 2.0, 3.0];
        f.sigma = vec![1.0, 2.0, 5.0, 10.0];
        f.mu_se = vec![0.1, f64::NAN, 0.2, 0.3];
        f.diagnostics[0] = Diagnostics {
            n_a: 9,
            ess: 8.0,
            defined: true,
            overlap: Overlap::Present,
            ..Diagnostics::default()
        };
        f.diagnostics[3] = Diagnostics {
            n_a: 2,
            ess: 1.5,
            defined: true,
            overlap: Overlap::Thin,
            ..Diagnostics::default()
        };
        f
    }

    fn same(a: &MomentField, b: &MomentField) -> bool {
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        bits(&a.mu) == bits(&b.mu)
            && bits(&a.sigma) == bits(&b.sigma)
            && bits(&a.mu_se) == bits(&b.mu_se)
            && a.diagnostics == b.diagnostics
    }

    #[test]
    fn a_field_survives_its_blob_bit_for_bit() {
        let f = field();
        let blob = encode_field(&f).unwrap();
        assert!(blob.starts_with(FIELD_HEADER));
        assert!(same(&decode_field(&blob).unwrap(), &f));
    }

    #[test]
    fn a_blob_stored_before_the_header_is_read_with_overlap_classes_and_no_standard_errors() {
        let f = field();
        let old = postcard::to_allocvec(&LegacyMomentField::from(&f)).unwrap();
        let read = decode_field(&old).unwrap();
        assert_eq!((read.mu, read.sigma), (f.mu, f.sigma));
        assert!(read.mu_se.iter().all(|x| x.is_nan()));
        let classes: Vec<_> = read.diagnostics.iter().map(|d| d.overlap).collect();
        assert_eq!(
            classes,
            [
                Overlap::Present,
                Overlap::None,
                Overlap::None,
                Overlap::Thin
            ]
        );
    }

    #[test]
    fn a_truncated_blob_is_a_corrupt_moment_field() {
        let blob = encode_field(&field()).unwrap();
        let err = decode_field(&blob[..blob.len() - 3]).unwrap_err();
        assert!(err.to_string().contains("moment field"), "{err}");
    }
}
