//! Why an upload was refused: the row-level reason, the row error and the upload error.
use crate::store::StoreError;
use causalnav_core::estimate::DataError;
use thiserror::Error;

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
    /// A terminal is neither `failure` nor `goal` (docs/design.md §2).
    #[error("unknown terminal `{terminal}` (expected `failure` or `goal`)")]
    UnknownTerminal {
        /// The value as given.
        terminal: String,
    },
    /// A JSON transition has a field the wire format does not define (docs/design.md §5.1a).
    #[error("unknown field (a transition has episode, t, state, feature, action, next_state, propensity, reward and terminal)")]
    UnknownField,
    /// A CSV row has more fields than the header.
    #[error("row has {got} fields, the header has {expected}")]
    ExtraFields {
        /// Fields in the header.
        expected: usize,
        /// Fields in the row.
        got: usize,
    },
    /// A map-derived feature cannot be filled or disagrees with the map (docs/design.md §2.2).
    #[error("{0}")]
    Derived(causalnav_core::terrain::DerivedError),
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
    pub(super) fn new(row: usize, column: impl Into<String>, reason: RowReason) -> Self {
        Self {
            row,
            column: column.into(),
            reason,
        }
    }

    /// The row error for a `validate_transition` rejection.
    pub(super) fn from_data(e: DataError, row: usize) -> Self {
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
    /// The upload's mapping (the MCAP query) is invalid or does not fit the file (400).
    #[error("mapping `{field}`: {reason}")]
    Mapping {
        /// The query parameter at fault.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A container file (MCAP) is corrupt or holds messages that cannot be read (400).
    #[error("{format} file: {detail}")]
    File {
        /// The container format.
        format: &'static str,
        /// What is wrong, naming the message and topic where there is one.
        detail: String,
    },
    /// The store failed or the dataset does not exist.
    #[error(transparent)]
    Store(#[from] StoreError),
}
