//! Record framing: find complete records in the carried bytes without rescanning, and hand each
//! to its format's decoder.
use super::csv::CsvLayout;
use super::json::decode_json;
use super::{IngestError, RowError, RowReason, UploadFormat, MAX_RECORD_BYTES};
use causalnav_core::estimate::{Schema, Transition};

/// Splits the byte stream into records and decodes each into a `Transition`.
pub(super) struct RecordParser<'s> {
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
    pub(super) rows: usize,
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
    pub(super) fn new(format: UploadFormat, schema: &'s Schema) -> Self {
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

    pub(super) fn feed(&mut self, bytes: &[u8]) {
        // Drop consumed bytes before growing, so the buffer stays about one record plus one frame.
        if self.start > 0 && (self.start == self.buf.len() || self.start > self.buf.len() / 2) {
            self.buf.drain(..self.start);
            self.scan -= self.start;
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    pub(super) fn end(&mut self) {
        self.ended = true;
    }

    /// The next decoded transition, `None` when more bytes are needed (or the body is done).
    /// The ingest loop completes its map features and validates it (docs/design.md §2.2).
    pub(super) fn next_transition(&mut self) -> Result<Option<Transition>, IngestError> {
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
                    let Some(layout) = self.csv.as_mut() else {
                        self.csv = Some(CsvLayout::from_header(self.schema, record)?);
                        continue;
                    };
                    layout.decode(self.schema, row, record, self.ended && to == self.buf.len())?
                }
            };
            self.rows = row;
            return Ok(Some(tr));
        }
    }

    /// The byte range of the next complete record, consuming it. A record longer than
    /// `MAX_RECORD_BYTES` is refused however the body was split: here when it arrived whole
    /// in the buffer, and by the scanners while it is still arriving (which bounds memory).
    fn next_record(&mut self) -> Result<Option<(usize, usize)>, IngestError> {
        let record = match self.format {
            UploadFormat::Ndjson => self.next_line(false),
            UploadFormat::Csv => self.next_line(true),
            UploadFormat::JsonArray => self.next_element(),
        }?;
        match record {
            Some((from, to)) if to - from > MAX_RECORD_BYTES => Err(self.too_long()),
            other => Ok(other),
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
