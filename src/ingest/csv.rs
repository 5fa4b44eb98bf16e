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
}

/// The header's columns mapped to slots (any order; every required column present).
#[derive(Debug)]
pub(super) struct CsvLayout {
    names: Vec<String>,
    slots: Vec<CsvSlot>,
}

impl CsvLayout {
    pub(super) fn from_header(schema: &Schema, header: &[u8]) -> Result<Self, IngestError> {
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
    pub(super) fn decode(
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
