//! Streaming transition uploads, free of any protocol (docs/design.md §5.1, wire formats §5.1a):
//! NDJSON, CSV with a header row and JSON arrays, parsed from a byte stream record by record into
//! `CHUNK_ROWS`-row chunks that stream into one store transaction. Memory is bounded by one chunk
//! plus one record, whatever the upload's size; any invalid row rolls the whole upload back.
//!
//! `framing` finds records in the byte stream, `json` and `csv` decode one record each, `mcap`
//! turns a ROS 2 bag into transitions (§5.1d) and `parquet` a Parquet file (§5.1e), `error` says
//! why an upload was refused; this file is the loop that ties them to the store.
mod csv;
mod error;
mod framing;
mod json;
mod mcap;
mod parquet;
pub mod ros2;

pub use error::{IngestError, RowError, RowReason};
pub use mcap::{McapImportReport, McapQuery};
pub use parquet::{ParquetImportReport, ParquetQuery};

use crate::store::{MapRef, Store, StoreError, TransitionChunk, UploadBegin, UploadTx};
use bytes::Bytes;
use causalnav_core::estimate::{validate_transition, Schema, Terminal, Transition};
use causalnav_core::terrain::{DerivedError, DerivedFeatures, ElevationMap};
use framing::RecordParser;
use futures::{Stream, StreamExt};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fmt;
use uuid::Uuid;

/// A single record longer than this is rejected: it bounds the carry buffer when a client sends
/// a body without record separators.
pub const MAX_RECORD_BYTES: usize = 1 << 20;

/// The three upload encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UploadFormat {
    /// One JSON object per line (`application/x-ndjson`).
    Ndjson,
    /// A header row then one row per transition (`text/csv`).
    Csv,
    /// One JSON array of objects (`application/json`).
    JsonArray,
}

impl UploadFormat {
    /// The format a `Content-Type` names; parameters such as `charset` are ignored.
    pub fn from_content_type(content_type: Option<&str>) -> Result<Self, IngestError> {
        let raw = content_type.unwrap_or("");
        let essence = raw
            .split(';')
            .next()
            .unwrap_or("")
            .trim()
            .to_ascii_lowercase();
        match essence.as_str() {
            "application/x-ndjson"
            | "application/ndjson"
            | "application/jsonl"
            | "application/x-jsonlines" => Ok(UploadFormat::Ndjson),
            "text/csv" | "application/csv" => Ok(UploadFormat::Csv),
            "application/json" => Ok(UploadFormat::JsonArray),
            _ => Err(IngestError::UnsupportedMediaType {
                content_type: raw.to_string(),
            }),
        }
    }
}

/// The content type of an MCAP body (`application/mcap` is read as the same).
pub const MCAP_CONTENT_TYPE: &str = "application/x-mcap";

/// The content type of a Parquet body (`application/x-parquet` is read as the same).
pub const PARQUET_CONTENT_TYPE: &str = "application/vnd.apache.parquet";

/// What an upload body is: one of the record formats, an MCAP container (§5.1d) or a Parquet
/// file (§5.1e).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BodyKind {
    Records(UploadFormat),
    Mcap,
    Parquet,
}

/// What a container import read and left out, in the upload's report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(tag = "format", rename_all = "snake_case")]
pub enum ImportReport {
    /// A ROS 2 bag (§5.1d).
    Mcap(McapImportReport),
    /// A Parquet file (§5.1e).
    Parquet(ParquetImportReport),
}

/// A content type's media type alone, lower-cased: `Text/CSV; charset=utf-8` is `text/csv`.
pub fn media_type(content_type: Option<&str>) -> String {
    content_type
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase()
}

impl BodyKind {
    fn from_content_type(content_type: Option<&str>) -> Result<Self, IngestError> {
        match media_type(content_type).as_str() {
            MCAP_CONTENT_TYPE | "application/mcap" => Ok(BodyKind::Mcap),
            PARQUET_CONTENT_TYPE | "application/x-parquet" => Ok(BodyKind::Parquet),
            _ => UploadFormat::from_content_type(content_type).map(BodyKind::Records),
        }
    }
}

/// A container format's mapping from the route's query; unknown keys are refused by name.
fn mapping_query<T: serde::de::DeserializeOwned>(query: &str) -> Result<T, IngestError> {
    serde_urlencoded::from_str(query).map_err(|e| IngestError::Mapping {
        field: "query".into(),
        reason: e.to_string(),
    })
}

/// The decoder of one upload body: records (NDJSON, CSV, JSON array), an MCAP container or a
/// Parquet file.
// One lives per request, on its task's stack frame: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
enum BodyDecoder<'s> {
    Records(RecordParser<'s>),
    Mcap(mcap::McapDecoder<'s>),
    Parquet(parquet::ParquetDecoder<'s>),
}

impl<'s> BodyDecoder<'s> {
    /// The decoder for `kind`; the query is read only by MCAP and Parquet, and refused for the
    /// record formats so a misplaced mapping is not ignored.
    fn new(
        kind: BodyKind,
        schema: &'s causalnav_core::estimate::Schema,
        query: Option<&str>,
    ) -> Result<Self, IngestError> {
        let query = query.unwrap_or("");
        match kind {
            BodyKind::Records(format) => {
                if !query.is_empty() {
                    return Err(IngestError::Mapping {
                        field: query.split(['=', '&']).next().unwrap_or("").to_owned(),
                        reason: "query parameters are read only for MCAP and Parquet uploads"
                            .into(),
                    });
                }
                Ok(BodyDecoder::Records(RecordParser::new(format, schema)))
            }
            BodyKind::Mcap => {
                let mapping = mcap::McapMapping::resolve(&mapping_query(query)?, schema)?;
                Ok(BodyDecoder::Mcap(mcap::McapDecoder::new(schema, mapping)))
            }
            BodyKind::Parquet => Ok(BodyDecoder::Parquet(parquet::ParquetDecoder::new(
                schema,
                mapping_query(query)?,
            )?)),
        }
    }

    fn feed(&mut self, bytes: &[u8]) {
        match self {
            BodyDecoder::Records(p) => p.feed(bytes),
            BodyDecoder::Mcap(m) => m.feed(bytes),
            BodyDecoder::Parquet(q) => q.feed(bytes),
        }
    }

    fn end(&mut self) {
        match self {
            BodyDecoder::Records(p) => p.end(),
            BodyDecoder::Mcap(m) => m.end(),
            BodyDecoder::Parquet(q) => q.end(),
        }
    }

    fn next_transition(&mut self) -> Result<Option<Transition>, IngestError> {
        match self {
            BodyDecoder::Records(p) => p.next_transition(),
            BodyDecoder::Mcap(m) => m.next_transition(),
            BodyDecoder::Parquet(q) => q.next_transition(),
        }
    }

    /// Rows decoded so far (1-based row of the last one).
    fn rows(&self) -> usize {
        match self {
            BodyDecoder::Records(p) => p.rows,
            BodyDecoder::Mcap(m) => m.rows,
            BodyDecoder::Parquet(q) => q.rows,
        }
    }

    /// Mixed into a keyed upload's digest: the same bytes read with another mapping are
    /// another upload.
    fn canonical_options(&self) -> Option<String> {
        match self {
            BodyDecoder::Records(_) => None,
            BodyDecoder::Mcap(m) => Some(m.mapping_line()),
            BodyDecoder::Parquet(q) => Some(q.mapping_line()),
        }
    }

    fn import_report(&self) -> Option<ImportReport> {
        match self {
            BodyDecoder::Records(_) => None,
            BodyDecoder::Mcap(m) => Some(ImportReport::Mcap(m.report())),
            BodyDecoder::Parquet(q) => Some(ImportReport::Parquet(q.report())),
        }
    }
}

/// The features a dataset's schema derives from its map, and the map (docs/design.md §2.2).
struct MapFill {
    derived: DerivedFeatures,
    map: ElevationMap,
}

impl MapFill {
    /// The fill of `schema`, loading its pinned map version; `None` when it derives nothing.
    async fn of(store: &dyn Store, schema: &Schema) -> Result<Option<Self>, IngestError> {
        let Some(derived) = DerivedFeatures::of(schema) else {
            return Ok(None);
        };
        let pinned = schema.map.as_deref().unwrap_or_default();
        let r = MapRef::parse(pinned).map_err(|reason| StoreError::Corrupt {
            what: "dataset schema map",
            reason,
        })?;
        let map = store.load_map_ref(&r).await?;
        Ok(Some(Self { derived, map }))
    }

    /// Fill or check the derived features of `tr` (row `row`). A state that is not valid is
    /// left for `validate_transition` to name, since its pose cannot be looked up.
    fn complete(&self, schema: &Schema, row: usize, tr: &mut Transition) -> Result<(), RowError> {
        if tr.state.len() != schema.state_dim() || !tr.state.iter().all(|v| v.is_finite()) {
            return Ok(());
        }
        let feature = self
            .derived
            .complete(&self.map, &tr.state, &tr.feature)
            .map_err(|e| {
                let column = match &e {
                    DerivedError::Disagrees { feature, .. } => feature.clone(),
                    DerivedError::OutOfMap(_) => "state".to_owned(),
                    DerivedError::Length { .. } => "feature".to_owned(),
                };
                RowError::new(row, column, RowReason::Derived(e))
            })?;
        tr.feature = feature;
        Ok(())
    }
}

/// A terminal as an upload gives it (`failure`, `goal`, docs/design.md §2); anything else is a
/// row error naming `column`.
pub(crate) fn parse_terminal(row: usize, column: &str, s: &str) -> Result<Terminal, RowError> {
    Terminal::parse(s).ok_or_else(|| {
        RowError::new(
            row,
            column,
            RowReason::UnknownTerminal {
                terminal: s.to_string(),
            },
        )
    })
}

/// Every decoded row, whatever its format: its map features filled or checked, then the rules
/// of docs/design.md §2.
fn complete_and_validate(
    schema: &Schema,
    fill: Option<&MapFill>,
    row: usize,
    tr: &mut Transition,
) -> Result<(), RowError> {
    if let Some(fill) = fill {
        fill.complete(schema, row, tr)?;
    }
    validate_transition(schema, row, tr).map_err(|e| RowError::from_data(e, row))
}

/// What is kept under an idempotency key: the reply, and the SHA-256 of the body that produced
/// it, so that the key reused with other bytes is a conflict rather than a silent replay.
/// Replies stored before the digest have none and are replayed as before.
#[derive(Debug, Serialize, Deserialize)]
struct StoredReply {
    #[serde(flatten)]
    report: IngestReport,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    body_sha256: Option<String>,
}

/// Counts the body's bytes against the size limit and hashes them for a keyed upload, for the
/// parsing loop and for a replay's read of the rest alike.
struct BodyMeter {
    received: u64,
    limit: u64,
    /// Only keyed uploads are hashed: the digest is what a replay is checked against.
    digest: Option<Sha256>,
}

impl BodyMeter {
    /// One item of the body stream: the bytes, counted and hashed, or `None` at its end.
    fn take<E: fmt::Display>(
        &mut self,
        item: Option<Result<Bytes, E>>,
    ) -> Result<Option<Bytes>, IngestError> {
        match item {
            Some(Ok(bytes)) => {
                self.received += bytes.len() as u64;
                if self.received > self.limit {
                    return Err(IngestError::TooLarge { limit: self.limit });
                }
                if let Some(h) = self.digest.as_mut() {
                    h.update(&bytes);
                }
                Ok(Some(bytes))
            }
            Some(Err(e)) => Err(IngestError::Body(e.to_string())),
            None => Ok(None),
        }
    }
}

/// Lower-case hex of a finished SHA-256.
pub(crate) fn hex_digest(h: Sha256) -> String {
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// What an accepted upload stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct IngestReport {
    /// The dataset.
    #[schema(value_type = String)]
    pub dataset: Uuid,
    /// Transitions stored by this request.
    pub inserted: u64,
    /// The dataset's transition count after it.
    pub total: u64,
    /// Transitions per action in this request.
    pub inserted_per_action: Vec<u64>,
    /// True when this reply is the stored reply of an earlier request with the same
    /// `Idempotency-Key` (nothing was stored this time).
    pub idempotent_replay: bool,
    /// For an MCAP or Parquet upload: what was read and what was left out, with the format
    /// (docs/design.md §5.1d, §5.1e).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub import: Option<ImportReport>,
}

/// Decode a whole body without a store, fed in the given pieces: the rows `ingest` would store,
/// or the error it would refuse the upload with (the framing, decoding and per-row checks of
/// docs/design.md §5.1a and the optional-column rule of §5.1, for a dataset with no rows yet).
/// For tools, property tests and the fuzz targets, which check that the pieces do not matter.
/// There is no map here, so a schema's map-derived features (§2.2) are not filled: rows must
/// carry every feature.
pub fn decode_body<'a>(
    format: UploadFormat,
    schema: &causalnav_core::estimate::Schema,
    pieces: impl IntoIterator<Item = &'a [u8]>,
) -> Result<Vec<Transition>, IngestError> {
    let mut parser = RecordParser::new(format, schema);
    let mut optional = OptionalColumns {
        propensity: None,
        reward: None,
    };
    let mut rows = Vec::new();
    let mut drain = |parser: &mut RecordParser, rows: &mut Vec<Transition>| {
        while let Some(mut tr) = parser.next_transition()? {
            complete_and_validate(schema, None, parser.rows, &mut tr)?;
            optional.check(parser.rows, &tr)?;
            rows.push(tr);
        }
        Ok::<(), IngestError>(())
    };
    for piece in pieces {
        parser.feed(piece);
        drain(&mut parser, &mut rows)?;
    }
    parser.end();
    drain(&mut parser, &mut rows)?;
    if rows.is_empty() {
        return Err(IngestError::Empty);
    }
    Ok(rows)
}

/// Whether the optional columns are present, fixed by the dataset's rows or else by the first
/// row of the upload: a dataset whose propensities cover only some rows could never be used with
/// logged propensities, so a mismatch is a row error (docs/design.md §5.1).
struct OptionalColumns {
    /// (present, where that was fixed) for propensity and reward; `None` until fixed.
    propensity: Option<(bool, &'static str)>,
    reward: Option<(bool, &'static str)>,
}

impl OptionalColumns {
    fn of_dataset(info: &crate::store::DatasetInfo) -> Self {
        let fixed = |with: u64| (info.rows > 0).then_some((with > 0, "the dataset's rows"));
        Self {
            propensity: fixed(info.propensity_rows),
            reward: fixed(info.reward_rows),
        }
    }

    fn check(&mut self, row: usize, tr: &Transition) -> Result<(), RowError> {
        for (column, slot, present) in [
            ("propensity", &mut self.propensity, tr.propensity.is_some()),
            ("reward", &mut self.reward, tr.reward.is_some()),
        ] {
            match *slot {
                None => *slot = Some((present, "row 1 of this upload")),
                Some((want, source)) if want != present => {
                    return Err(RowError::new(
                        row,
                        column,
                        RowReason::OptionalColumnMismatch {
                            present,
                            elsewhere: source.to_string(),
                        },
                    ))
                }
                Some(_) => {}
            }
        }
        Ok(())
    }
}

/// Stream an upload into the store atomically.
///
/// Rows are validated as they arrive; the first invalid row (or the size limit, counted in body
/// bytes) aborts and rolls back the whole request. With an `idempotency_key` that this dataset
/// has seen before, the stored report is returned with `idempotent_replay = true` and nothing is
/// written.
pub async fn ingest<S, E>(
    store: &dyn Store,
    dataset: Uuid,
    content_type: Option<&str>,
    body: S,
    idempotency_key: Option<&str>,
    limit: u64,
) -> Result<IngestReport, IngestError>
where
    S: Stream<Item = Result<Bytes, E>> + Send,
    E: fmt::Display,
{
    ingest_with_query(
        store,
        dataset,
        content_type,
        None,
        body,
        idempotency_key,
        limit,
    )
    .await
}

/// [`ingest`] with the upload route's query string, which MCAP and Parquet bodies read as their
/// mapping (docs/design.md §5.1d, §5.1e) and the record formats refuse.
pub async fn ingest_with_query<S, E>(
    store: &dyn Store,
    dataset: Uuid,
    content_type: Option<&str>,
    query: Option<&str>,
    body: S,
    idempotency_key: Option<&str>,
    limit: u64,
) -> Result<IngestReport, IngestError>
where
    S: Stream<Item = Result<Bytes, E>> + Send,
    E: fmt::Display,
{
    let kind = BodyKind::from_content_type(content_type)?;
    let info = store.get_dataset(dataset).await?;
    let mut optional = OptionalColumns::of_dataset(&info);
    let schema = info.schema;
    let fill = MapFill::of(store, &schema).await?;
    let mut body = std::pin::pin!(body);
    let mut parser = BodyDecoder::new(kind, &schema, query)?;
    let mut chunk = TransitionChunk::new(&schema);
    let mut meter = BodyMeter {
        received: 0,
        limit,
        digest: idempotency_key.map(|_| Sha256::new()),
    };
    if let (Some(h), Some(options)) = (meter.digest.as_mut(), parser.canonical_options()) {
        h.update(options.as_bytes());
        h.update([0u8]);
    }
    // The transaction opens only when the first chunk is full or the body ends, so small
    // uploads hold SQLite's write lock for milliseconds and a client that stalls early holds
    // nothing.
    let mut tx: Option<Box<dyn UploadTx>> = None;
    let mut ended = false;
    let mut finished = false;
    while !finished {
        while !chunk.is_full() {
            match parser.next_transition()? {
                Some(mut tr) => {
                    let row = parser.rows();
                    complete_and_validate(&schema, fill.as_ref(), row, &mut tr)?;
                    optional.check(row, &tr)?;
                    chunk.push(&tr);
                }
                None if ended => {
                    finished = true;
                    break;
                }
                None => match meter.take(body.next().await)? {
                    Some(bytes) => parser.feed(&bytes),
                    None => {
                        parser.end();
                        ended = true;
                    }
                },
            }
        }
        let t = match tx.as_mut() {
            Some(t) => t,
            None => match store.begin_upload(dataset, idempotency_key).await? {
                UploadBegin::Replay(stored) => {
                    let stored: StoredReply =
                        serde_json::from_str(&stored).map_err(|e| StoreError::Corrupt {
                            what: "idempotent response",
                            reason: e.to_string(),
                        })?;
                    // The rest of the body is read (not parsed) so that the whole of it is
                    // compared, within the same size limit.
                    while !ended {
                        ended = meter.take(body.next().await)?.is_none();
                    }
                    let ours = meter.digest.take().map(hex_digest);
                    if let (Some(theirs), Some(ours)) = (&stored.body_sha256, &ours) {
                        if theirs != ours {
                            return Err(IngestError::IdempotencyConflict {
                                key: idempotency_key.unwrap_or_default().to_string(),
                            });
                        }
                    }
                    let mut report = stored.report;
                    report.idempotent_replay = true;
                    return Ok(report);
                }
                UploadBegin::Started(t) => tx.insert(t),
            },
        };
        t.write_chunk(&chunk).await?;
        chunk.clear();
    }
    let Some(t) = tx else {
        return Err(IngestError::Empty);
    };
    let stats = t.stats();
    if stats.rows == 0 {
        return Err(IngestError::Empty);
    }
    let report = IngestReport {
        dataset,
        inserted: stats.rows,
        total: t.rows_before() + stats.rows,
        inserted_per_action: stats.action_counts.clone(),
        idempotent_replay: false,
        import: parser.import_report(),
    };
    let stored = StoredReply {
        report: report.clone(),
        body_sha256: meter.digest.map(hex_digest),
    };
    let stored = serde_json::to_string(&stored).map_err(|e| StoreError::Corrupt {
        what: "idempotent response",
        reason: e.to_string(),
    })?;
    t.commit(&stored).await?;
    Ok(report)
}

#[cfg(test)]
mod tests;
