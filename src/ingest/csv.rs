//! CSV rows: a header row maps columns to the schema's slots; each record is split into fields
//! and decoded into a validated `Transition`.
use super::{IngestError, RowError, RowReason};
use causalnav_core::estimate::{Schema, Transition};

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
    Terminal,
}

/// The header's columns mapped to slots (any order; every required column present).
#[derive(Debug)]
pub(super) struct CsvLayout {
    names: Vec<String>,
    slots: Vec<CsvSlot>,
    fields: CsvFields,
    /// The header omits the features the map derives (docs/design.md §2.2): rows carry only
    /// the logged ones, and the map fills the rest.
    derived_omitted: bool,
}

impl CsvLayout {
    pub(super) fn from_header(schema: &Schema, header: &[u8]) -> Result<Self, IngestError> {
        let mut fields = CsvFields::new();
        fields.split(header).map_err(|reason| IngestError::Header {
            column: String::new(),
            reason,
        })?;
        let names: Vec<String> = fields.iter().map(|n| n.trim().to_string()).collect();
        let mut slots = Vec::with_capacity(names.len());
        for name in &names {
            let slot = match name.as_str() {
                "episode" => CsvSlot::Episode,
                "t" => CsvSlot::T,
                "action" => CsvSlot::Action,
                "propensity" => CsvSlot::Propensity,
                "reward" => CsvSlot::Reward,
                "terminal" => CsvSlot::Terminal,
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
        // Derived features are all there (checked against the map) or all left to the map.
        let derived: Vec<(usize, &str)> = schema
            .features
            .iter()
            .enumerate()
            .filter(|(_, d)| d.map.is_some())
            .map(|(i, d)| (i, d.name.as_str()))
            .collect();
        let present = derived
            .iter()
            .filter(|(i, _)| slots.contains(&CsvSlot::Feature(*i)))
            .count();
        let derived_omitted = !derived.is_empty() && present == 0;
        if present != 0 && present != derived.len() {
            let (_, missing) = derived
                .iter()
                .find(|(i, _)| !slots.contains(&CsvSlot::Feature(*i)))
                .copied()
                .unwrap_or_default();
            return Err(IngestError::Header {
                column: missing.to_string(),
                reason: "the map-derived feature columns must be all present (checked \
                         against the map) or all absent (filled from it)"
                    .into(),
            });
        }
        for (i, d) in schema.features.iter().enumerate() {
            if d.map.is_none() || !derived_omitted {
                required.push((d.name.clone(), CsvSlot::Feature(i)));
            }
        }
        for (name, slot) in required {
            if !slots.contains(&slot) {
                return Err(IngestError::Header {
                    column: name,
                    reason: "required column is missing (docs/design.md §5.1a)".into(),
                });
            }
        }
        Ok(Self {
            names,
            slots,
            fields,
            derived_omitted,
        })
    }

    /// Decode one data row; `last` says it is the final, newline-less record of the body.
    pub(super) fn decode(
        &mut self,
        schema: &Schema,
        row: usize,
        record: &[u8],
        last: bool,
    ) -> Result<Transition, RowError> {
        self.fields
            .split(record)
            .map_err(|detail| RowError::new(row, "", RowReason::Malformed { detail }))?;
        let fields = &self.fields;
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
            terminal: None,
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
                // Verbatim, as NDJSON keeps a JSON string: spaces inside a quoted field are data.
                CsvSlot::Episode => tr.episode = field.to_string(),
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
                CsvSlot::Terminal if text.is_empty() => {}
                CsvSlot::Terminal => tr.terminal = Some(super::parse_terminal(row, name, text)?),
                CsvSlot::Propensity => tr.propensity = Some(number()?),
                CsvSlot::Reward => tr.reward = Some(number()?),
            }
        }
        if self.derived_omitted {
            let mut k = 0;
            tr.feature.retain(|_| {
                k += 1;
                schema.features[k - 1].map.is_none()
            });
        }
        Ok(tr)
    }
}

/// The fields of one CSV record, split by csv-core's RFC 4180 reader (`"` quotes, `""` escapes a
/// quote) into one buffer that is reused from record to record, so a row allocates nothing.
#[derive(Debug)]
pub(super) struct CsvFields {
    reader: csv_core::Reader,
    /// The decoded bytes of every field, back to back.
    out: Vec<u8>,
    /// End offset of each field in `out`.
    ends: Vec<usize>,
}

impl CsvFields {
    fn new() -> Self {
        Self {
            reader: csv_core::Reader::new(),
            out: Vec::with_capacity(256),
            ends: Vec::with_capacity(16),
        }
    }

    /// Split `record` (one record as the framing found it, without its line break).
    fn split(&mut self, record: &[u8]) -> Result<(), String> {
        let record = record.strip_suffix(b"\r").unwrap_or(record);
        std::str::from_utf8(record).map_err(|_| "not valid UTF-8".to_string())?;
        self.reader.reset();
        self.ends.clear();
        // Unquoting only removes bytes, so the record's length bounds the output.
        self.out.clear();
        self.out.resize(record.len(), 0);
        let (mut input, mut written) = (record, 0);
        loop {
            let (result, read, wrote) = self.reader.read_field(input, &mut self.out[written..]);
            input = &input[read..];
            written += wrote;
            match result {
                // The whole record was in `input`, now consumed: calling again with the empty
                // slice tells the reader that the record ends here.
                csv_core::ReadFieldResult::InputEmpty => {}
                csv_core::ReadFieldResult::OutputFull => {
                    return Err("a field decodes longer than its record".into())
                }
                csv_core::ReadFieldResult::Field { record_end } => {
                    self.ends.push(written);
                    if record_end {
                        if !input.is_empty() {
                            return Err("a line break outside quotes inside a record".into());
                        }
                        return Ok(());
                    }
                }
                csv_core::ReadFieldResult::End => {
                    // An empty record is one empty field, as a header or row with no commas.
                    if self.ends.is_empty() {
                        self.ends.push(0);
                    }
                    return Ok(());
                }
            }
        }
    }

    fn len(&self) -> usize {
        self.ends.len()
    }

    /// Field `i`; UTF-8 because the record was, and csv-core splits only at ASCII bytes.
    fn get(&self, i: usize) -> &str {
        let start = if i == 0 { 0 } else { self.ends[i - 1] };
        std::str::from_utf8(&self.out[start..self.ends[i]]).unwrap_or_default()
    }

    fn iter(&self) -> impl Iterator<Item = &str> {
        (0..self.len()).map(|i| self.get(i))
    }
}
