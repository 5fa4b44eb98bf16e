//! Streaming transition uploads (docs/design.md §5.1, wire formats §5.1a): NDJSON, CSV with a header row,
//! and JSON arrays, parsed from the body stream record by record into `CHUNK_ROWS`-row chunks that
//! stream into one store transaction. Memory is bounded by one chunk plus one record, whatever
//! the upload's size; any invalid row rolls the whole request back.
use crate::api::{ApiError, AppCore};
use crate::store::{Store, StoreError, TransitionChunk, UploadBegin, UploadTx};
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::Json;
use bytes::Bytes;
use causalnav_core::estimate::{validate_transition, DataError, Schema, Transition};
use futures::{Stream, StreamExt};
use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use sha2::{Digest, Sha256};
use std::cell::Cell;
use std::fmt;
use thiserror::Error;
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

/// Why one row was rejected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RowReason {
    /// A value that should be a number is not one.
    #[error("bad number: {detail}")]
    BadNumber {
        /// What was found.
        detail: String,
    },
    /// A number is NaN or infinite (docs/design.md §2: every value must be finite).
    #[error("value is not finite ({value})")]
    NonFinite {
        /// The value as given.
        value: String,
    },
    /// A vector has the wrong number of entries for the schema.
    #[error("expected {expected} values, got {got}")]
    WrongDimension {
        /// Required by the schema.
        expected: usize,
        /// Given.
        got: usize,
    },
    /// The action is neither an index nor a name of the action set.
    #[error("unknown action `{action}`")]
    UnknownAction {
        /// The action as given.
        action: String,
    },
    /// The logged propensity is outside (0, 1].
    #[error("propensity {value} is outside (0, 1]")]
    BadPropensity {
        /// The value given.
        value: f64,
    },
    /// The record ends before it is complete (a cut-off line, missing CSV fields, an unclosed
    /// array).
    #[error("truncated record: {detail}")]
    Truncated {
        /// What is missing.
        detail: String,
    },
    /// The record is not valid JSON / CSV.
    #[error("malformed record: {detail}")]
    Malformed {
        /// The parser's message.
        detail: String,
    },
    /// A required field is absent.
    #[error("missing required field")]
    Missing,
    /// An optional column (propensity, reward) is present in some rows and absent in others.
    #[error("{} here but {} in {elsewhere}", if *present { "present" } else { "absent" }, if *present { "absent" } else { "present" })]
    OptionalColumnMismatch {
        /// Whether this row has it.
        present: bool,
        /// Where the other rows are: `row 1 of this upload` or `the dataset's rows`.
        elsewhere: String,
    },
    /// A JSON transition has a field the wire format does not define (docs/design.md §5.1a).
    #[error("unknown field (a transition has episode, t, state, feature, action, next_state, propensity and reward)")]
    UnknownField,
    /// A CSV row has more fields than the header.
    #[error("row has {got} fields, the header has {expected}")]
    ExtraFields {
        /// Fields in the header.
        expected: usize,
        /// Fields in the row.
        got: usize,
    },
    /// The record exceeds `MAX_RECORD_BYTES`.
    #[error("record is longer than {limit} bytes")]
    RecordTooLong {
        /// The limit.
        limit: usize,
    },
}

/// A rejected row: 1-based data-row number, the column as named in the header or the field, and
/// the reason.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("row {row}, column `{column}`: {reason}")]
pub struct RowError {
    /// 1-based data row (the CSV header is not counted).
    pub row: usize,
    /// The column or field name (`state`, `next_x`, `action`, …).
    pub column: String,
    /// What is wrong.
    pub reason: RowReason,
}

impl RowError {
    fn new(row: usize, column: impl Into<String>, reason: RowReason) -> Self {
        Self {
            row,
            column: column.into(),
            reason,
        }
    }

    /// The row error for a `validate_transition` rejection.
    fn from_data(e: DataError, row: usize) -> Self {
        match e {
            DataError::NonFinite { row, field, value } => {
                RowError::new(row, field, RowReason::NonFinite { value })
            }
            DataError::WrongDimension {
                row,
                field,
                expected,
                got,
            } => RowError::new(row, field, RowReason::WrongDimension { expected, got }),
            DataError::UnknownAction { row, action } => {
                RowError::new(row, "action", RowReason::UnknownAction { action })
            }
            DataError::PropensityOutOfRange { row, value } => {
                RowError::new(row, "propensity", RowReason::BadPropensity { value })
            }
            DataError::InconsistentOptional { row, field } => RowError::new(
                row,
                field,
                RowReason::Malformed {
                    detail: "present in some rows but missing here".into(),
                },
            ),
            // Neither can come from validating one row against an already-valid schema.
            DataError::Schema(s) => RowError::new(
                row,
                "",
                RowReason::Malformed {
                    detail: s.to_string(),
                },
            ),
            DataError::Empty => RowError::new(
                row,
                "",
                RowReason::Malformed {
                    detail: "no transitions".into(),
                },
            ),
        }
    }
}

/// An upload that was not stored. Nothing of it is in the store.
#[derive(Debug, Error)]
pub enum IngestError {
    /// A row is invalid (400).
    #[error(transparent)]
    Row(#[from] RowError),
    /// The CSV header is missing, has an unknown or duplicate column, or lacks a required one (400).
    #[error("CSV header, column `{column}`: {reason}")]
    Header {
        /// The offending or missing column.
        column: String,
        /// What is wrong.
        reason: String,
    },
    /// The body has no transitions (400).
    #[error("the upload contains no transitions")]
    Empty,
    /// The body exceeds the configured limit (413).
    #[error("upload exceeds the limit of {limit} bytes")]
    TooLarge {
        /// The limit in bytes.
        limit: u64,
    },
    /// The content type is not one of the three formats (415).
    #[error("unsupported content type `{content_type}`")]
    UnsupportedMediaType {
        /// The content type given.
        content_type: String,
    },
    /// Reading the request body failed (the client went away) (400).
    #[error("reading the request body failed: {0}")]
    Body(String),
    /// The `Idempotency-Key` was used before for a body with other bytes (409).
    #[error("idempotency key `{key}` was already used for a different request")]
    IdempotencyConflict {
        /// The key given.
        key: String,
    },
    /// The store failed or the dataset does not exist.
    #[error(transparent)]
    Store(#[from] StoreError),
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
fn hex_digest(h: Sha256) -> String {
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
    let format = UploadFormat::from_content_type(content_type)?;
    let info = store.get_dataset(dataset).await?;
    let mut optional = OptionalColumns::of_dataset(&info);
    let schema = info.schema;
    let mut body = std::pin::pin!(body);
    let mut parser = RecordParser::new(format, &schema);
    let mut chunk = TransitionChunk::new(&schema);
    let mut meter = BodyMeter {
        received: 0,
        limit,
        digest: idempotency_key.map(|_| Sha256::new()),
    };
    // The transaction opens only when the first chunk is full or the body ends, so small
    // uploads hold SQLite's write lock for milliseconds and a client that stalls early holds
    // nothing.
    let mut tx: Option<Box<dyn UploadTx>> = None;
    let mut ended = false;
    let mut finished = false;
    while !finished {
        while !chunk.is_full() {
            match parser.next_transition()? {
                Some(tr) => {
                    optional.check(parser.rows, &tr)?;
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

/// The `POST /v1/datasets/{id}/transitions` handler: parse, call `ingest`, map the result.
#[utoipa::path(
    post,
    path = "/v1/datasets/{id}/transitions",
    tag = "datasets",
    params(
        ("id" = String, Path, description = "Dataset id"),
        ("Idempotency-Key" = Option<String>, Header, description = "Replays the stored reply of an earlier request with the same key"),
    ),
    request_body(content = String, description = "NDJSON (application/x-ndjson), CSV with a header row (text/csv) or a JSON array (application/json) of transitions (docs/design.md §5.1a)"),
    responses(
        (status = 201, description = "All rows stored", body = IngestReport),
        (status = 200, description = "Idempotent replay of an earlier request", body = IngestReport),
        (status = 400, description = "An invalid row (row, column, reason); nothing stored"),
        (status = 404, description = "No such dataset"),
        (status = 413, description = "Body over the upload limit; nothing stored"),
        (status = 415, description = "Unsupported content type"),
    ),
    security(("bearer" = ["admin"]))
)]
pub async fn upload_transitions(
    State(core): State<AppCore>,
    Path(id): Path<String>,
    headers: HeaderMap,
    body: axum::body::Body,
) -> Result<(StatusCode, Json<IngestReport>), ApiError> {
    let dataset = AppCore::parse_id("id", &id)?;
    let content_type = headers
        .get(axum::http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok());
    let key = match headers.get("idempotency-key") {
        None => None,
        Some(v) => Some(v.to_str().map_err(|_| ApiError::BadRequest {
            field: "Idempotency-Key".into(),
            reason: "not visible ASCII".into(),
        })?),
    };
    let report = ingest(
        core.store().as_ref(),
        dataset,
        content_type,
        body.into_data_stream(),
        key,
        core.limits().max_upload_bytes,
    )
    .await?;
    let status = if report.idempotent_replay {
        StatusCode::OK
    } else {
        StatusCode::CREATED
    };
    Ok((status, Json(report)))
}

impl From<IngestError> for ApiError {
    fn from(e: IngestError) -> Self {
        match e {
            IngestError::Row(r) => ApiError::InvalidRow {
                row: r.row,
                column: r.column,
                reason: r.reason.to_string(),
            },
            IngestError::Header { column, reason } => ApiError::BadRequest {
                field: format!("CSV header `{column}`"),
                reason,
            },
            IngestError::Empty => ApiError::BadRequest {
                field: "body".into(),
                reason: "the upload contains no transitions".into(),
            },
            IngestError::TooLarge { limit } => ApiError::PayloadTooLarge { limit_bytes: limit },
            IngestError::UnsupportedMediaType { content_type } => {
                ApiError::UnsupportedMediaType { content_type }
            }
            IngestError::Body(reason) => ApiError::BadRequest {
                field: "body".into(),
                reason,
            },
            IngestError::IdempotencyConflict { key } => ApiError::IdempotencyConflict { key },
            IngestError::Store(s) => ApiError::from(s),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Record splitting: find complete records in the carried bytes without rescanning.

/// Splits the byte stream into records and decodes each into a validated `Transition`.
struct RecordParser<'s> {
    format: UploadFormat,
    schema: &'s Schema,
    buf: Vec<u8>,
    /// Start of the unconsumed bytes in `buf`.
    start: usize,
    /// How far the separator scan has got (≥ `start`).
    scan: usize,
    /// CSV: inside a quoted field at `scan`. JSON array: inside a string.
    in_quotes: bool,
    /// JSON array: the previous byte was a backslash inside a string.
    escape: bool,
    /// JSON array: nesting depth inside the current element.
    depth: usize,
    array: ArrayState,
    ended: bool,
    /// Data rows decoded so far (the next row's number is `rows + 1`).
    rows: usize,
    csv: Option<CsvLayout>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ArrayState {
    /// Before the opening `[`.
    Open,
    /// After `[` or a `,`: the next element (or `]` right after `[`).
    Element,
    /// After an element: `,` or `]`.
    Separator,
    /// After the closing `]`.
    Closed,
}

impl<'s> RecordParser<'s> {
    fn new(format: UploadFormat, schema: &'s Schema) -> Self {
        Self {
            format,
            schema,
            buf: Vec::with_capacity(1 << 16),
            start: 0,
            scan: 0,
            in_quotes: false,
            escape: false,
            depth: 0,
            array: ArrayState::Open,
            ended: false,
            rows: 0,
            csv: None,
        }
    }

    fn feed(&mut self, bytes: &[u8]) {
        // Drop consumed bytes before growing, so the buffer stays about one record plus one frame.
        if self.start > 0 && (self.start == self.buf.len() || self.start > self.buf.len() / 2) {
            self.buf.drain(..self.start);
            self.scan -= self.start;
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    fn end(&mut self) {
        self.ended = true;
    }

    /// The next decoded transition, `None` when more bytes are needed (or the body is done).
    fn next_transition(&mut self) -> Result<Option<Transition>, IngestError> {
        loop {
            let Some((from, to)) = self.next_record()? else {
                return Ok(None);
            };
            let record = trim_ascii(&self.buf[from..to]);
            if record.is_empty() {
                continue;
            }
            let row = self.rows + 1;
            let tr = match self.format {
                UploadFormat::Ndjson | UploadFormat::JsonArray => {
                    decode_json(self.schema, row, record)?
                }
                UploadFormat::Csv => {
                    let Some(layout) = &self.csv else {
                        self.csv = Some(CsvLayout::from_header(self.schema, record)?);
                        continue;
                    };
                    layout.decode(self.schema, row, record, self.ended && to == self.buf.len())?
                }
            };
            validate_transition(self.schema, row, &tr).map_err(|e| RowError::from_data(e, row))?;
            self.rows = row;
            return Ok(Some(tr));
        }
    }

    /// The byte range of the next complete record, consuming it.
    fn next_record(&mut self) -> Result<Option<(usize, usize)>, IngestError> {
        match self.format {
            UploadFormat::Ndjson => self.next_line(false),
            UploadFormat::Csv => self.next_line(true),
            UploadFormat::JsonArray => self.next_element(),
        }
    }

    fn too_long(&self) -> IngestError {
        RowError::new(
            self.rows + 1,
            "",
            RowReason::RecordTooLong {
                limit: MAX_RECORD_BYTES,
            },
        )
        .into()
    }

    /// Lines end at `\n`; for CSV only outside double quotes (RFC 4180 quoted newlines).
    fn next_line(&mut self, quoted: bool) -> Result<Option<(usize, usize)>, IngestError> {
        while self.scan < self.buf.len() {
            let b = self.buf[self.scan];
            self.scan += 1;
            if quoted && b == b'"' {
                self.in_quotes = !self.in_quotes;
            } else if b == b'\n' && !self.in_quotes {
                let from = self.start;
                self.start = self.scan;
                return Ok(Some((from, self.scan - 1)));
            }
        }
        if self.scan - self.start > MAX_RECORD_BYTES {
            return Err(self.too_long());
        }
        if self.ended && self.start < self.buf.len() {
            // The last line without a trailing newline.
            let from = self.start;
            self.start = self.buf.len();
            if self.in_quotes {
                return Err(RowError::new(
                    self.rows + 1,
                    "",
                    RowReason::Truncated {
                        detail: "a quoted field is not closed".into(),
                    },
                )
                .into());
            }
            return Ok(Some((from, self.buf.len())));
        }
        Ok(None)
    }

    /// Elements of the top-level JSON array, found by tracking strings and nesting depth.
    fn next_element(&mut self) -> Result<Option<(usize, usize)>, IngestError> {
        let malformed = |row: usize, detail: &str| -> IngestError {
            RowError::new(
                row,
                "",
                RowReason::Malformed {
                    detail: detail.into(),
                },
            )
            .into()
        };
        while self.scan < self.buf.len() {
            let b = self.buf[self.scan];
            match self.array {
                ArrayState::Open | ArrayState::Separator | ArrayState::Closed
                    if b.is_ascii_whitespace() =>
                {
                    self.scan += 1;
                    self.start = self.scan;
                }
                ArrayState::Open => {
                    if b != b'[' {
                        return Err(malformed(
                            1,
                            "a JSON upload must be an array of transitions",
                        ));
                    }
                    self.scan += 1;
                    self.start = self.scan;
                    self.array = ArrayState::Element;
                }
                ArrayState::Separator => {
                    self.scan += 1;
                    self.start = self.scan;
                    match b {
                        b',' => self.array = ArrayState::Element,
                        b']' => self.array = ArrayState::Closed,
                        _ => {
                            return Err(malformed(
                                self.rows + 1,
                                "expected `,` or `]` after an element",
                            ))
                        }
                    }
                }
                ArrayState::Closed => {
                    return Err(malformed(self.rows + 1, "data after the closing `]`"));
                }
                ArrayState::Element => {
                    self.scan += 1;
                    if self.in_quotes {
                        if self.escape {
                            self.escape = false;
                        } else if b == b'\\' {
                            self.escape = true;
                        } else if b == b'"' {
                            self.in_quotes = false;
                        }
                        continue;
                    }
                    match b {
                        b'"' => self.in_quotes = true,
                        b'{' | b'[' => self.depth += 1,
                        b'}' | b']' if self.depth > 0 => self.depth -= 1,
                        b',' | b']' if self.depth == 0 => {
                            let (from, to) = (self.start, self.scan - 1);
                            self.start = self.scan;
                            if trim_ascii(&self.buf[from..to]).is_empty() {
                                if b == b']' && self.rows == 0 {
                                    self.array = ArrayState::Closed;
                                    continue;
                                }
                                return Err(malformed(self.rows + 1, "empty array element"));
                            }
                            self.array = if b == b']' {
                                ArrayState::Closed
                            } else {
                                ArrayState::Element
                            };
                            return Ok(Some((from, to)));
                        }
                        _ => {}
                    }
                    if self.depth == 0 && b == b'}' {
                        // An object element just closed; the separator follows.
                        let (from, to) = (self.start, self.scan);
                        self.start = self.scan;
                        self.array = ArrayState::Separator;
                        return Ok(Some((from, to)));
                    }
                }
            }
        }
        if self.scan - self.start > MAX_RECORD_BYTES {
            return Err(self.too_long());
        }
        if self.ended && self.array != ArrayState::Closed {
            let rest = trim_ascii(&self.buf[self.start..]);
            let row = self.rows + 1;
            if !rest.is_empty() {
                // Let the JSON decoder say where the cut-off element ends.
                let from = self.start;
                self.start = self.buf.len();
                self.array = ArrayState::Closed;
                decode_json(self.schema, row, &self.buf[from..])?;
            }
            return Err(RowError::new(
                row,
                "",
                RowReason::Truncated {
                    detail: "the JSON array is not closed with `]`".into(),
                },
            )
            .into());
        }
        Ok(None)
    }
}

fn trim_ascii(mut b: &[u8]) -> &[u8] {
    while let [first, rest @ ..] = b {
        if first.is_ascii_whitespace() {
            b = rest;
        } else {
            break;
        }
    }
    while let [rest @ .., last] = b {
        if last.is_ascii_whitespace() {
            b = rest;
        } else {
            break;
        }
    }
    b
}

// ---------------------------------------------------------------------------------------------
// JSON rows.

/// The JSON field being decoded, so a decoder error can name its column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum JsonField {
    Episode,
    T,
    State,
    Feature,
    Action,
    NextState,
    Propensity,
    Reward,
    Other,
}

impl JsonField {
    fn name(self) -> &'static str {
        match self {
            JsonField::Episode => "episode",
            JsonField::T => "t",
            JsonField::State => "state",
            JsonField::Feature => "feature",
            JsonField::Action => "action",
            JsonField::NextState => "next_state",
            JsonField::Propensity => "propensity",
            JsonField::Reward => "reward",
            JsonField::Other => "",
        }
    }

    fn is_numeric(self) -> bool {
        !matches!(
            self,
            JsonField::Episode | JsonField::Action | JsonField::Other
        )
    }
}

/// Decodes a field name; an unknown one is an error, and its name is left in `unknown` so that
/// the row error can name it (serde's own error would lose which column it was).
struct FieldSeed<'c> {
    unknown: &'c Cell<Option<String>>,
}

impl<'de> DeserializeSeed<'de> for FieldSeed<'_> {
    type Value = JsonField;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<JsonField, D::Error> {
        d.deserialize_identifier(self)
    }
}

impl Visitor<'_> for FieldSeed<'_> {
    type Value = JsonField;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a field name")
    }
    fn visit_str<E: de::Error>(self, s: &str) -> Result<JsonField, E> {
        Ok(match s {
            "episode" => JsonField::Episode,
            "t" => JsonField::T,
            "state" => JsonField::State,
            "feature" => JsonField::Feature,
            "action" => JsonField::Action,
            "next_state" => JsonField::NextState,
            "propensity" => JsonField::Propensity,
            "reward" => JsonField::Reward,
            _ => {
                self.unknown.set(Some(s.to_owned()));
                return Err(E::custom(format_args!("unknown field `{s}`")));
            }
        })
    }
}

/// An `f64` that also accepts the strings `"NaN"`, `"Infinity"`, `"-Infinity"`, so that they
/// reach validation and are rejected as non-finite rather than as a syntax error.
struct Num(f64);

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Num;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Num, E> {
                Ok(Num(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<Num, E> {
                non_finite_literal(s)
                    .map(Num)
                    .ok_or_else(|| E::custom(format!("expected a number, got the string {s:?}")))
            }
        }
        d.deserialize_any(V)
    }
}

fn non_finite_literal(s: &str) -> Option<f64> {
    match s.trim() {
        "NaN" | "nan" | "NAN" => Some(f64::NAN),
        "Infinity" | "+Infinity" | "inf" | "+inf" | "infinity" => Some(f64::INFINITY),
        "-Infinity" | "-inf" | "-infinity" => Some(f64::NEG_INFINITY),
        _ => None,
    }
}

/// A JSON array of `Num`.
struct NumVec(Vec<f64>);

impl<'de> Deserialize<'de> for NumVec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = NumVec;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an array of numbers")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<NumVec, A::Error> {
                let mut v = Vec::with_capacity(seq.size_hint().unwrap_or(4));
                while let Some(Num(x)) = seq.next_element()? {
                    v.push(x);
                }
                Ok(NumVec(v))
            }
        }
        d.deserialize_seq(V)
    }
}

/// An episode id: a string, or an integer taken as its decimal text.
struct EpisodeId(String);

impl<'de> Deserialize<'de> for EpisodeId {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = EpisodeId;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a string or an integer")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<EpisodeId, E> {
                Ok(EpisodeId(s.to_string()))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<EpisodeId, E> {
                Ok(EpisodeId(v.to_string()))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<EpisodeId, E> {
                Ok(EpisodeId(v.to_string()))
            }
        }
        d.deserialize_any(V)
    }
}

/// An action as given: an index or a name.
enum ActionRef {
    Index(u64),
    Negative(i64),
    Name(String),
}

impl<'de> Deserialize<'de> for ActionRef {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = ActionRef;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an action index or name")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<ActionRef, E> {
                Ok(ActionRef::Name(s.to_string()))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<ActionRef, E> {
                Ok(if v < 0 {
                    ActionRef::Negative(v)
                } else {
                    ActionRef::Index(v as u64)
                })
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<ActionRef, E> {
                Ok(ActionRef::Index(v))
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<ActionRef, E> {
                Ok(ActionRef::Name(v.to_string()))
            }
        }
        d.deserialize_any(V)
    }
}

/// A JSON row's fields as given, before the action is resolved and the row validated.
#[derive(Default)]
struct JsonRow {
    episode: Option<String>,
    t: Option<i64>,
    state: Option<Vec<f64>>,
    feature: Option<Vec<f64>>,
    action: Option<ActionRef>,
    next_state: Option<Vec<f64>>,
    propensity: Option<f64>,
    reward: Option<f64>,
}

/// Decodes one JSON object, recording in `current` which field it is inside.
struct JsonRowSeed<'c> {
    current: &'c Cell<JsonField>,
    unknown: &'c Cell<Option<String>>,
}

impl<'de> DeserializeSeed<'de> for JsonRowSeed<'_> {
    type Value = JsonRow;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<JsonRow, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for JsonRowSeed<'_> {
    type Value = JsonRow;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a transition object")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<JsonRow, A::Error> {
        let mut row = JsonRow::default();
        while let Some(field) = map.next_key_seed(FieldSeed {
            unknown: self.unknown,
        })? {
            self.current.set(field);
            match field {
                JsonField::Episode => row.episode = Some(map.next_value::<EpisodeId>()?.0),
                JsonField::T => row.t = Some(map.next_value()?),
                JsonField::State => row.state = Some(map.next_value::<NumVec>()?.0),
                JsonField::Feature => row.feature = Some(map.next_value::<NumVec>()?.0),
                JsonField::Action => row.action = Some(map.next_value()?),
                JsonField::NextState => row.next_state = Some(map.next_value::<NumVec>()?.0),
                JsonField::Propensity => {
                    row.propensity = map.next_value::<Option<Num>>()?.map(|n| n.0)
                }
                JsonField::Reward => row.reward = map.next_value::<Option<Num>>()?.map(|n| n.0),
                // Never produced by `FieldSeed`: an unknown name is an error there.
                JsonField::Other => {
                    map.next_value::<IgnoredAny>()?;
                }
            }
            self.current.set(JsonField::Other);
        }
        Ok(row)
    }
}

/// Decode one JSON transition object (an NDJSON line or an array element).
fn decode_json(schema: &Schema, row: usize, record: &[u8]) -> Result<Transition, RowError> {
    let current = Cell::new(JsonField::Other);
    let unknown = Cell::new(None);
    let mut de = serde_json::Deserializer::from_slice(record);
    let parsed = JsonRowSeed {
        current: &current,
        unknown: &unknown,
    }
    .deserialize(&mut de)
    .and_then(|r| de.end().map(|()| r));
    let r = match parsed {
        Ok(r) => r,
        Err(e) => {
            return Err(match unknown.take() {
                Some(name) => RowError::new(row, name, RowReason::UnknownField),
                None => json_error(row, record, current.get(), &e),
            })
        }
    };
    let missing = |f: JsonField| RowError::new(row, f.name(), RowReason::Missing);
    let action = match r.action.ok_or_else(|| missing(JsonField::Action))? {
        ActionRef::Index(i) => usize::try_from(i)
            .ok()
            .filter(|&i| i < schema.action_count())
            .ok_or_else(|| {
                RowError::new(
                    row,
                    "action",
                    RowReason::UnknownAction {
                        action: i.to_string(),
                    },
                )
            })?,
        ActionRef::Negative(i) => {
            return Err(RowError::new(
                row,
                "action",
                RowReason::UnknownAction {
                    action: i.to_string(),
                },
            ))
        }
        ActionRef::Name(n) => schema
            .action_index(&n)
            .ok_or_else(|| RowError::new(row, "action", RowReason::UnknownAction { action: n }))?,
    };
    Ok(Transition {
        episode: r.episode.ok_or_else(|| missing(JsonField::Episode))?,
        t: r.t.ok_or_else(|| missing(JsonField::T))?,
        state: r.state.ok_or_else(|| missing(JsonField::State))?,
        // A schema without features needs no `feature` field.
        feature: match r.feature {
            Some(f) => f,
            None if schema.feature_dim() == 0 => Vec::new(),
            None => return Err(missing(JsonField::Feature)),
        },
        action,
        next_state: r.next_state.ok_or_else(|| missing(JsonField::NextState))?,
        propensity: r.propensity,
        reward: r.reward,
    })
}

/// Turn a serde_json error into the row error a user can act on.
fn json_error(row: usize, record: &[u8], field: JsonField, e: &serde_json::Error) -> RowError {
    use serde_json::error::Category;
    let column = field.name();
    match e.classify() {
        Category::Eof => RowError::new(
            row,
            column,
            RowReason::Truncated {
                detail: "the JSON object ends early".into(),
            },
        ),
        Category::Syntax => {
            // Python's json module writes bare NaN / Infinity; name them for what they are.
            let at = e.column().saturating_sub(1).min(record.len());
            let tail = &record[at..];
            for lit in ["NaN", "Infinity", "-Infinity"] {
                if tail.starts_with(lit.as_bytes())
                    || (at > 0 && record[at - 1..].starts_with(lit.as_bytes()))
                {
                    return RowError::new(
                        row,
                        column,
                        RowReason::NonFinite {
                            value: lit.to_string(),
                        },
                    );
                }
            }
            if field.is_numeric() {
                RowError::new(
                    row,
                    column,
                    RowReason::BadNumber {
                        detail: e.to_string(),
                    },
                )
            } else {
                RowError::new(
                    row,
                    column,
                    RowReason::Malformed {
                        detail: e.to_string(),
                    },
                )
            }
        }
        Category::Data | Category::Io => {
            if field.is_numeric() {
                RowError::new(
                    row,
                    column,
                    RowReason::BadNumber {
                        detail: e.to_string(),
                    },
                )
            } else if field == JsonField::Action {
                RowError::new(
                    row,
                    column,
                    RowReason::UnknownAction {
                        action: e.to_string(),
                    },
                )
            } else {
                RowError::new(
                    row,
                    column,
                    RowReason::Malformed {
                        detail: e.to_string(),
                    },
                )
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// CSV rows.

/// Where a CSV column's value goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CsvSlot {
    Episode,
    T,
    State(usize),
    Feature(usize),
    Action,
    NextState(usize),
    Propensity,
    Reward,
}

/// The header's columns mapped to slots (any order; every required column present).
#[derive(Debug)]
struct CsvLayout {
    names: Vec<String>,
    slots: Vec<CsvSlot>,
}

impl CsvLayout {
    fn from_header(schema: &Schema, header: &[u8]) -> Result<Self, IngestError> {
        let names: Vec<String> = split_csv(header)
            .map_err(|reason| IngestError::Header {
                column: String::new(),
                reason,
            })?
            .into_iter()
            .map(|n| n.trim().to_string())
            .collect();
        let mut slots = Vec::with_capacity(names.len());
        for name in &names {
            let slot = match name.as_str() {
                "episode" => CsvSlot::Episode,
                "t" => CsvSlot::T,
                "action" => CsvSlot::Action,
                "propensity" => CsvSlot::Propensity,
                "reward" => CsvSlot::Reward,
                n => {
                    if let Some(i) = schema.state.iter().position(|d| d.name == n) {
                        CsvSlot::State(i)
                    } else if let Some(i) = schema.features.iter().position(|d| d.name == n) {
                        CsvSlot::Feature(i)
                    } else if let Some(i) = n
                        .strip_prefix("next_")
                        .and_then(|s| schema.state.iter().position(|d| d.name == s))
                    {
                        CsvSlot::NextState(i)
                    } else {
                        return Err(IngestError::Header {
                            column: n.to_string(),
                            reason: "not a column of this dataset's schema".into(),
                        });
                    }
                }
            };
            if slots.contains(&slot) {
                return Err(IngestError::Header {
                    column: name.clone(),
                    reason: "appears twice".into(),
                });
            }
            slots.push(slot);
        }
        let mut required = vec![
            ("episode".to_string(), CsvSlot::Episode),
            ("t".to_string(), CsvSlot::T),
            ("action".to_string(), CsvSlot::Action),
        ];
        for (i, d) in schema.state.iter().enumerate() {
            required.push((d.name.clone(), CsvSlot::State(i)));
            required.push((format!("next_{}", d.name), CsvSlot::NextState(i)));
        }
        for (i, d) in schema.features.iter().enumerate() {
            required.push((d.name.clone(), CsvSlot::Feature(i)));
        }
        for (name, slot) in required {
            if !slots.contains(&slot) {
                return Err(IngestError::Header {
                    column: name,
                    reason: "required column is missing (docs/design.md §5.1a)".into(),
                });
            }
        }
        Ok(Self { names, slots })
    }

    /// Decode one data row; `last` says it is the final, newline-less record of the body.
    fn decode(
        &self,
        schema: &Schema,
        row: usize,
        record: &[u8],
        last: bool,
    ) -> Result<Transition, RowError> {
        let fields = split_csv(record)
            .map_err(|detail| RowError::new(row, "", RowReason::Malformed { detail }))?;
        if fields.len() > self.slots.len() {
            return Err(RowError::new(
                row,
                "",
                RowReason::ExtraFields {
                    expected: self.slots.len(),
                    got: fields.len(),
                },
            ));
        }
        if fields.len() < self.slots.len() {
            let detail = if last {
                format!(
                    "the last line ends after {} of {} fields",
                    fields.len(),
                    self.slots.len()
                )
            } else {
                format!("{} of {} fields", fields.len(), self.slots.len())
            };
            return Err(RowError::new(
                row,
                self.names[fields.len()].clone(),
                RowReason::Truncated { detail },
            ));
        }
        let (ds, dc) = (schema.state_dim(), schema.feature_dim());
        let mut tr = Transition {
            episode: String::new(),
            t: 0,
            state: vec![0.0; ds],
            feature: vec![0.0; dc],
            action: 0,
            next_state: vec![0.0; ds],
            propensity: None,
            reward: None,
        };
        for ((field, slot), name) in fields.iter().zip(&self.slots).zip(&self.names) {
            let text = field.trim();
            let number = || -> Result<f64, RowError> {
                if text.is_empty() {
                    return Err(RowError::new(row, name.clone(), RowReason::Missing));
                }
                text.parse::<f64>().map_err(|_| {
                    RowError::new(
                        row,
                        name.clone(),
                        RowReason::BadNumber {
                            detail: format!("`{text}` is not a number"),
                        },
                    )
                })
            };
            match *slot {
                CsvSlot::Episode => tr.episode = text.to_string(),
                CsvSlot::T => {
                    tr.t = text.parse().map_err(|_| {
                        RowError::new(
                            row,
                            name.clone(),
                            RowReason::BadNumber {
                                detail: format!("`{text}` is not an integer"),
                            },
                        )
                    })?
                }
                CsvSlot::State(i) => tr.state[i] = number()?,
                CsvSlot::Feature(i) => tr.feature[i] = number()?,
                CsvSlot::NextState(i) => tr.next_state[i] = number()?,
                CsvSlot::Action => {
                    tr.action = schema
                        .action_index(text)
                        .or_else(|| {
                            text.parse::<usize>()
                                .ok()
                                .filter(|&i| i < schema.action_count())
                        })
                        .ok_or_else(|| {
                            RowError::new(
                                row,
                                "action",
                                RowReason::UnknownAction {
                                    action: text.to_string(),
                                },
                            )
                        })?
                }
                // An empty optional cell means "not logged for this row".
                CsvSlot::Propensity if text.is_empty() => {}
                CsvSlot::Reward if text.is_empty() => {}
                CsvSlot::Propensity => tr.propensity = Some(number()?),
                CsvSlot::Reward => tr.reward = Some(number()?),
            }
        }
        Ok(tr)
    }
}

/// Split one CSV record into fields (RFC 4180: `"` quotes, `""` escapes a quote).
fn split_csv(record: &[u8]) -> Result<Vec<String>, String> {
    let text = std::str::from_utf8(record).map_err(|_| "not valid UTF-8".to_string())?;
    let text = text.strip_suffix('\r').unwrap_or(text);
    let mut fields = Vec::with_capacity(16);
    let mut chars = text.chars().peekable();
    loop {
        let mut field = String::new();
        if chars.peek() == Some(&'"') {
            chars.next();
            loop {
                match chars.next() {
                    Some('"') if chars.peek() == Some(&'"') => {
                        chars.next();
                        field.push('"');
                    }
                    Some('"') => break,
                    Some(c) => field.push(c),
                    None => return Err("a quoted field is not closed".into()),
                }
            }
            match chars.next() {
                None => {
                    fields.push(field);
                    return Ok(fields);
                }
                Some(',') => fields.push(field),
                Some(c) => return Err(format!("unexpected `{c}` after a quoted field")),
            }
        } else {
            loop {
                match chars.next() {
                    None => {
                        fields.push(field);
                        return Ok(fields);
                    }
                    Some(',') => break,
                    Some(c) => field.push(c),
                }
            }
            fields.push(field);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use causalnav_core::estimate::{ActionSpec, DimKind, FeatureDim, StateDim};

    fn schema() -> Schema {
        Schema {
            state: vec![
                StateDim {
                    name: "x".into(),
                    kind: DimKind::Linear,
                },
                StateDim {
                    name: "h".into(),
                    kind: DimKind::Angle,
                },
            ],
            features: vec![FeatureDim {
                name: "friction".into(),
            }],
            action_params: vec!["v".into()],
            actions: vec![
                ActionSpec {
                    name: "slow".into(),
                    params: vec![1.0],
                },
                ActionSpec {
                    name: "fast".into(),
                    params: vec![5.0],
                },
            ],
            pose: None,
        }
    }

    /// Feed `body` in frames of `step` bytes and collect transitions or the first error.
    fn parse_all(
        format: UploadFormat,
        body: &str,
        step: usize,
    ) -> Result<Vec<Transition>, IngestError> {
        let s = schema();
        let mut p = RecordParser::new(format, &s);
        let mut out = Vec::new();
        for frame in body.as_bytes().chunks(step.max(1)) {
            p.feed(frame);
            while let Some(t) = p.next_transition()? {
                out.push(t);
            }
        }
        p.end();
        while let Some(t) = p.next_transition()? {
            out.push(t);
        }
        Ok(out)
    }

    fn row_err(r: Result<Vec<Transition>, IngestError>) -> RowError {
        match r {
            Err(IngestError::Row(e)) => e,
            other => panic!("expected a row error, got {other:?}"),
        }
    }

    const LINE1: &str = r#"{"episode":"e1","t":0,"state":[0.0,0.5],"feature":[0.9],"action":"fast","next_state":[1.0,0.6],"propensity":0.5}"#;
    const LINE2: &str = r#"{"episode":7,"t":1,"state":[1.0,0.6],"feature":[0.9],"action":0,"next_state":[1.5,0.7],"propensity":0.25}"#;

    #[test]
    fn ndjson_rows_parse_the_same_whatever_the_framing() {
        let body = format!("{LINE1}\n\n{LINE2}");
        for step in [1, 7, 64, 10_000] {
            let rows = parse_all(UploadFormat::Ndjson, &body, step).unwrap();
            assert_eq!(rows.len(), 2, "step {step}");
            assert_eq!(rows[0].action, 1);
            assert_eq!(rows[1].episode, "7");
            assert_eq!(rows[1].propensity, Some(0.25));
            assert_eq!(rows[1].next_state, vec![1.5, 0.7]);
        }
    }

    #[test]
    fn json_array_and_csv_give_the_same_transitions_as_ndjson() {
        let nd = parse_all(UploadFormat::Ndjson, &format!("{LINE1}\n{LINE2}\n"), 5).unwrap();
        let arr = parse_all(
            UploadFormat::JsonArray,
            &format!(" [ {LINE1} ,\n {LINE2} ] \n"),
            3,
        )
        .unwrap();
        let csv = "episode,t,x,h,friction,action,next_x,next_h,propensity\r\n\
                   e1,0,0.0,0.5,0.9,fast,1.0,0.6,0.5\r\n\
                   \"7\",1,1.0,0.6,0.9,0,1.5,0.7,0.25\r\n";
        let csv = parse_all(UploadFormat::Csv, csv, 4).unwrap();
        assert_eq!(nd, arr);
        assert_eq!(nd, csv);
    }

    #[test]
    fn an_empty_json_array_has_no_rows() {
        assert!(parse_all(UploadFormat::JsonArray, "[ ]", 1)
            .unwrap()
            .is_empty());
    }

    #[test]
    fn an_unknown_field_is_named_even_when_its_value_is_nested() {
        let extra = LINE2.replace('}', r#","extra":{"a":[1,2]}}"#);
        for step in [1, 5, 10_000] {
            let e = row_err(parse_all(
                UploadFormat::Ndjson,
                &format!("{LINE1}\n{extra}\n"),
                step,
            ));
            assert_eq!((e.row, e.column.as_str()), (2, "extra"), "step {step}");
            assert_eq!(e.reason, RowReason::UnknownField);
        }
    }

    #[test]
    fn bad_rows_name_row_column_and_reason() {
        let bad_number = LINE2.replace("[1.5,0.7]", "[1.5,\"abc\"]");
        let e = row_err(parse_all(
            UploadFormat::Ndjson,
            &format!("{LINE1}\n{bad_number}\n"),
            9,
        ));
        assert_eq!((e.row, e.column.as_str()), (2, "next_state"));
        assert!(matches!(e.reason, RowReason::BadNumber { .. }), "{e}");

        let bare_nan = LINE1.replace("[0.0,0.5]", "[NaN,0.5]");
        let e = row_err(parse_all(UploadFormat::Ndjson, &bare_nan, 100));
        assert_eq!((e.row, e.column.as_str()), (1, "state"));
        assert_eq!(
            e.reason,
            RowReason::NonFinite {
                value: "NaN".into()
            }
        );

        let string_nan = LINE1.replace("[0.9]", "[\"NaN\"]");
        let e = row_err(parse_all(UploadFormat::Ndjson, &string_nan, 100));
        assert_eq!((e.row, e.column.as_str()), (1, "friction"));
        assert!(matches!(e.reason, RowReason::NonFinite { .. }));

        let wrong_dim = LINE2.replace("[1.0,0.6]", "[1.0]");
        let e = row_err(parse_all(
            UploadFormat::Ndjson,
            &format!("{LINE1}\n{wrong_dim}"),
            100,
        ));
        assert_eq!((e.row, e.column.as_str()), (2, "state"));
        assert_eq!(
            e.reason,
            RowReason::WrongDimension {
                expected: 2,
                got: 1
            }
        );

        for action in ["\"turbo\"", "2", "-1"] {
            let unknown = LINE1.replace("\"fast\"", action);
            let e = row_err(parse_all(UploadFormat::Ndjson, &unknown, 100));
            assert_eq!((e.row, e.column.as_str()), (1, "action"));
            assert!(matches!(e.reason, RowReason::UnknownAction { .. }), "{e}");
        }

        let bad_prop = LINE1.replace("0.5}", "1.5}");
        let e = row_err(parse_all(UploadFormat::Ndjson, &bad_prop, 100));
        assert_eq!(e.column, "propensity");
        assert_eq!(e.reason, RowReason::BadPropensity { value: 1.5 });

        let truncated = &LINE2[..40];
        let e = row_err(parse_all(
            UploadFormat::Ndjson,
            &format!("{LINE1}\n{truncated}"),
            100,
        ));
        assert_eq!(e.row, 2);
        assert!(matches!(e.reason, RowReason::Truncated { .. }), "{e}");

        let missing = LINE1.replace("\"t\":0,", "");
        let e = row_err(parse_all(UploadFormat::Ndjson, &missing, 100));
        assert_eq!((e.column.as_str(), &e.reason), ("t", &RowReason::Missing));
    }

    #[test]
    fn csv_errors_name_header_columns() {
        let head = "episode,t,x,h,friction,action,next_x,next_h\n";
        let e = row_err(parse_all(
            UploadFormat::Csv,
            &format!("{head}e,0,1,2,0.5,slow,1,2\ne,1,1,oops,0.5,slow,1,2\n"),
            3,
        ));
        assert_eq!((e.row, e.column.as_str()), (2, "h"));
        assert!(matches!(e.reason, RowReason::BadNumber { .. }));

        let e = row_err(parse_all(
            UploadFormat::Csv,
            &format!("{head}e,0,1,2,nan,slow,1,2\n"),
            100,
        ));
        assert_eq!((e.row, e.column.as_str()), (1, "friction"));
        assert!(matches!(e.reason, RowReason::NonFinite { .. }));

        let e = row_err(parse_all(
            UploadFormat::Csv,
            &format!("{head}e,0,1,2,0.5,slow"),
            100,
        ));
        assert_eq!((e.row, e.column.as_str()), (1, "next_x"));
        assert!(matches!(e.reason, RowReason::Truncated { .. }));

        match parse_all(
            UploadFormat::Csv,
            "episode,t,x,h,action,next_x,next_h\n",
            100,
        ) {
            Err(IngestError::Header { column, .. }) => assert_eq!(column, "friction"),
            other => panic!("expected a header error, got {other:?}"),
        }
    }

    #[test]
    fn an_unclosed_json_array_is_truncated() {
        let e = row_err(parse_all(
            UploadFormat::JsonArray,
            &format!("[{LINE1},"),
            100,
        ));
        assert_eq!(e.row, 2);
        assert!(matches!(e.reason, RowReason::Truncated { .. }));
        let e = row_err(parse_all(
            UploadFormat::JsonArray,
            &format!("[{LINE1},{}", &LINE2[..30]),
            100,
        ));
        assert_eq!(e.row, 2);
        assert!(matches!(e.reason, RowReason::Truncated { .. }));
    }

    #[test]
    fn content_types_map_to_formats() {
        assert_eq!(
            UploadFormat::from_content_type(Some("application/x-ndjson; charset=utf-8")).unwrap(),
            UploadFormat::Ndjson
        );
        assert_eq!(
            UploadFormat::from_content_type(Some("text/csv")).unwrap(),
            UploadFormat::Csv
        );
        assert!(matches!(
            UploadFormat::from_content_type(Some("text/plain")),
            Err(IngestError::UnsupportedMediaType { .. })
        ));
    }
}
