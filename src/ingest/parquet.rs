//! Parquet datasets as transitions (docs/design.md §5.1e): either one row per frame, as the
//! LeRobot layout keeps them (`episode_index`, `frame_index`, `observation.state`, `action`),
//! paired with the next frame of the same episode, or one row per transition with next-state
//! columns. A Parquet file's index is at its end, so the body is spooled to a temporary file
//! (memory stays at one piece) and then read one record batch at a time.

use super::error::IngestError;
use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float32Type, Float64Type, Int16Type, Int32Type, Int64Type, Int8Type, UInt16Type, UInt32Type,
    UInt64Type, UInt8Type,
};
use arrow_array::{Array, RecordBatch};
use arrow_schema::{DataType, Schema as ArrowSchema};
use causalnav_core::estimate::{Schema, Terminal, Transition};
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::io::{Seek, Write};

/// Rows per record batch read from the file.
const BATCH_ROWS: usize = 8192;

/// The upload route's query for a Parquet body: which columns hold what. Column lists are
/// comma-separated; a list-typed column (fixed-size or not) contributes all its entries.
#[derive(Debug, Default, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ParquetQuery {
    /// State columns (default `observation.state` if the file has it, else the state names).
    pub state: Option<String>,
    /// Next-state columns: one row per transition. Without them rows are frames, each paired
    /// with the next frame of its episode.
    pub next_state: Option<String>,
    /// Feature columns (default the feature names).
    pub feature: Option<String>,
    /// Column of the action, as an index or a name (default `action` when it is an integer or
    /// text column).
    pub action: Option<String>,
    /// Action-parameter columns, matched to the nearest action within `tolerance` (default
    /// `action` when it is numeric or a list).
    pub action_params: Option<String>,
    /// Largest distance from logged action parameters to their action (default 0.05).
    pub tolerance: Option<f64>,
    /// Episode column, integer or text (default `episode_index`, else `episode`).
    pub episode: Option<String>,
    /// Step column, integer (default `frame_index`, else `t`).
    pub step: Option<String>,
    /// Propensity column (default `propensity` if present).
    pub propensity: Option<String>,
    /// Reward column (default `reward` if present).
    pub reward: Option<String>,
    /// Terminal column, text `failure` / `goal` or null (default `terminal` if present).
    pub terminal: Option<String>,
}

/// What a Parquet import read and what it left out (docs/design.md §5.1e).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ParquetImportReport {
    /// Rows in the file.
    pub rows: u64,
    /// `frames` (consecutive rows paired) or `transitions` (next-state columns).
    pub layout: String,
    /// Distinct episodes met (a change of the episode value starts one).
    pub episodes: u64,
    /// Frames whose successor in the episode is not the next step: no row.
    pub step_gaps: u64,
    /// Rows whose action parameters were farther than `tolerance` from every action: not
    /// stored.
    pub beyond_tolerance: u64,
    /// The largest distance from a stored row's action parameters to its action.
    pub max_action_distance: f64,
    /// Terminals on frames that no stored transition ends at (an episode's first frame, or after
    /// a step gap): not stored.
    #[serde(default)]
    pub unattached_terminals: u64,
}

fn mapping_error(field: &str, reason: impl Into<String>) -> IngestError {
    IngestError::Mapping {
        field: field.to_owned(),
        reason: reason.into(),
    }
}

fn invalid(detail: impl Into<String>) -> IngestError {
    IngestError::File {
        format: "Parquet",
        detail: detail.into(),
    }
}

fn columns(list: &str) -> Vec<String> {
    list.split(',').map(|c| c.trim().to_owned()).collect()
}

/// A mapped numeric source: its column index and how many numbers a row gives.
#[derive(Debug, Clone)]
struct Numbers {
    name: String,
    index: usize,
    width: usize,
}

#[derive(Debug, Clone)]
enum ActionSource {
    /// An integer index or a text name.
    Label(usize, String),
    /// Numbers matched to the nearest action's parameters.
    Params(Vec<Numbers>),
}

/// The mapping resolved against the schema and the file's columns.
#[derive(Debug, Clone)]
struct Columns {
    state: Vec<Numbers>,
    next_state: Option<Vec<Numbers>>,
    feature: Vec<Numbers>,
    action: ActionSource,
    episode: usize,
    step: usize,
    propensity: Option<usize>,
    reward: Option<usize>,
    terminal: Option<(usize, String)>,
}

fn is_number(t: &DataType) -> bool {
    matches!(
        t,
        DataType::Float32
            | DataType::Float64
            | DataType::Int8
            | DataType::Int16
            | DataType::Int32
            | DataType::Int64
            | DataType::UInt8
            | DataType::UInt16
            | DataType::UInt32
            | DataType::UInt64
    )
}

fn is_integer(t: &DataType) -> bool {
    is_number(t) && !matches!(t, DataType::Float32 | DataType::Float64)
}

fn find(file: &ArrowSchema, field: &str, name: &str) -> Result<usize, IngestError> {
    file.index_of(name).map_err(|_| {
        mapping_error(
            field,
            format!(
                "the file has no column `{name}`; its columns are {}",
                file.fields()
                    .iter()
                    .map(|f| format!("`{}` ({})", f.name(), f.data_type()))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )
    })
}

/// A numeric column, or a list of numbers: its width per row (None for a variable-size list,
/// whose width is checked row by row).
fn numeric_width(field: &str, name: &str, t: &DataType) -> Result<Option<usize>, IngestError> {
    let bad = || {
        mapping_error(
            field,
            format!("column `{name}` is {t}; it must hold numbers or lists of numbers"),
        )
    };
    match t {
        t if is_number(t) => Ok(Some(1)),
        DataType::FixedSizeList(item, n) if is_number(item.data_type()) => Ok(Some(*n as usize)),
        DataType::List(item) | DataType::LargeList(item) if is_number(item.data_type()) => Ok(None),
        _ => Err(bad()),
    }
}

/// Resolve numeric columns whose widths must add up to `dims`. A variable-size list stands
/// alone and is checked per row.
fn numbers(
    file: &ArrowSchema,
    field: &str,
    names: &[String],
    dims: usize,
) -> Result<Vec<Numbers>, IngestError> {
    let mut out = Vec::new();
    let mut total = 0usize;
    let mut variable = false;
    for name in names {
        let index = find(file, field, name)?;
        match numeric_width(field, name, file.field(index).data_type())? {
            Some(w) => {
                total += w;
                out.push(Numbers {
                    name: name.clone(),
                    index,
                    width: w,
                });
            }
            None => {
                variable = true;
                out.push(Numbers {
                    name: name.clone(),
                    index,
                    width: dims,
                });
            }
        }
    }
    if variable && names.len() != 1 {
        return Err(mapping_error(
            field,
            "a variable-length list column must be the only column of its kind",
        ));
    }
    if !variable && total != dims {
        return Err(mapping_error(
            field,
            format!(
                "columns {} give {total} numbers per row; the schema has {dims}",
                names.join(", ")
            ),
        ));
    }
    Ok(out)
}

impl Columns {
    fn resolve(q: &ParquetQuery, schema: &Schema, file: &ArrowSchema) -> Result<Self, IngestError> {
        let has = |c: &str| file.index_of(c).is_ok();
        let state_names = match &q.state {
            Some(list) => columns(list),
            None if has("observation.state") => vec!["observation.state".to_owned()],
            None => schema.state.iter().map(|d| d.name.clone()).collect(),
        };
        let state = numbers(file, "state", &state_names, schema.state.len())?;
        let next_state = match &q.next_state {
            Some(list) => Some(numbers(
                file,
                "next_state",
                &columns(list),
                schema.state.len(),
            )?),
            None => None,
        };
        let feature_names: Vec<String> = match &q.feature {
            Some(list) if !list.trim().is_empty() => columns(list),
            Some(_) => Vec::new(),
            // Every feature by name, except map-derived ones the file lacks: the map fills
            // those (docs/design.md §2.2).
            None => schema
                .features
                .iter()
                .filter(|f| f.map.is_none() || file.field_with_name(&f.name).is_ok())
                .map(|f| f.name.clone())
                .collect(),
        };
        let feature = if schema.logged_feature_dim() == 0 && feature_names.is_empty() {
            Vec::new()
        } else {
            // The columns give every feature, or the logged ones alone.
            numbers(file, "feature", &feature_names, schema.features.len()).or_else(|full| {
                if schema.logged_feature_dim() < schema.features.len() {
                    numbers(file, "feature", &feature_names, schema.logged_feature_dim())
                        .map_err(|_| full)
                } else {
                    Err(full)
                }
            })?
        };
        let action =
            match (&q.action, &q.action_params) {
                (Some(_), Some(_)) => return Err(mapping_error(
                    "action",
                    "give either `action` (an index or name column) or `action_params`, not both",
                )),
                (Some(name), None) => label(file, name)?,
                (None, Some(list)) => ActionSource::Params(numbers(
                    file,
                    "action_params",
                    &columns(list),
                    schema.action_params.len(),
                )?),
                (None, None) => {
                    let index = find(file, "action", "action")?;
                    let t = file.field(index).data_type();
                    if is_integer(t) || matches!(t, DataType::Utf8 | DataType::LargeUtf8) {
                        label(file, "action")?
                    } else {
                        ActionSource::Params(numbers(
                            file,
                            "action_params",
                            &["action".to_owned()],
                            schema.action_params.len(),
                        )?)
                    }
                }
            };
        if matches!(action, ActionSource::Params(_)) && schema.action_params.is_empty() {
            return Err(mapping_error(
                "action_params",
                "the schema's actions have no parameters to match",
            ));
        }
        let pick = |field: &str, given: &Option<String>, defaults: &[&str]| match given {
            Some(name) => find(file, field, name),
            None => defaults
                .iter()
                .find_map(|d| file.index_of(d).ok())
                .ok_or_else(|| {
                    mapping_error(
                        field,
                        format!(
                            "no column named {}; name the {field} column",
                            defaults.join(" or ")
                        ),
                    )
                }),
        };
        let episode = pick("episode", &q.episode, &["episode_index", "episode"])?;
        let t = file.field(episode).data_type();
        if !(is_integer(t) || matches!(t, DataType::Utf8 | DataType::LargeUtf8)) {
            return Err(mapping_error(
                "episode",
                format!(
                    "column `{}` is {t}; an episode is an integer or text",
                    file.field(episode).name()
                ),
            ));
        }
        let step = pick("step", &q.step, &["frame_index", "t"])?;
        let t = file.field(step).data_type();
        if !is_integer(t) {
            return Err(mapping_error(
                "step",
                format!(
                    "column `{}` is {t}; a step is an integer",
                    file.field(step).name()
                ),
            ));
        }
        let optional =
            |field: &str, given: &Option<String>| -> Result<Option<usize>, IngestError> {
                let index = match given {
                    Some(name) => Some(find(file, field, name)?),
                    None => file.index_of(field).ok(),
                };
                if let Some(i) = index {
                    let t = file.field(i).data_type();
                    if !is_number(t) {
                        return Err(mapping_error(
                            field,
                            format!(
                                "column `{}` is {t}; it must be numeric",
                                file.field(i).name()
                            ),
                        ));
                    }
                }
                Ok(index)
            };
        let terminal = match &q.terminal {
            Some(name) => Some(find(file, "terminal", name)?),
            None => file.index_of("terminal").ok(),
        };
        if let Some(i) = terminal {
            let t = file.field(i).data_type();
            if !matches!(t, DataType::Utf8 | DataType::LargeUtf8) {
                return Err(mapping_error(
                    "terminal",
                    format!(
                        "column `{}` is {t}; a terminal is text: `failure`, `goal` or null",
                        file.field(i).name()
                    ),
                ));
            }
        }
        Ok(Self {
            state,
            next_state,
            feature,
            action,
            episode,
            step,
            propensity: optional("propensity", &q.propensity)?,
            reward: optional("reward", &q.reward)?,
            terminal: terminal.map(|i| (i, file.field(i).name().clone())),
        })
    }
}

fn label(file: &ArrowSchema, name: &str) -> Result<ActionSource, IngestError> {
    let index = find(file, "action", name)?;
    let t = file.field(index).data_type();
    if is_integer(t) || matches!(t, DataType::Utf8 | DataType::LargeUtf8) {
        Ok(ActionSource::Label(index, name.to_owned()))
    } else {
        Err(mapping_error(
            "action",
            format!("column `{name}` is {t}; an action column holds an index or a name (numbers go in `action_params`)"),
        ))
    }
}

/// Element `i` of a numeric array as f64 (None for a null or a non-numeric array).
fn number_at(a: &dyn Array, i: usize) -> Option<f64> {
    if a.is_null(i) {
        return None;
    }
    Some(match a.data_type() {
        DataType::Float64 => a.as_primitive::<Float64Type>().value(i),
        DataType::Float32 => f64::from(a.as_primitive::<Float32Type>().value(i)),
        DataType::Int64 => a.as_primitive::<Int64Type>().value(i) as f64,
        DataType::Int32 => f64::from(a.as_primitive::<Int32Type>().value(i)),
        DataType::Int16 => f64::from(a.as_primitive::<Int16Type>().value(i)),
        DataType::Int8 => f64::from(a.as_primitive::<Int8Type>().value(i)),
        DataType::UInt64 => a.as_primitive::<UInt64Type>().value(i) as f64,
        DataType::UInt32 => f64::from(a.as_primitive::<UInt32Type>().value(i)),
        DataType::UInt16 => f64::from(a.as_primitive::<UInt16Type>().value(i)),
        DataType::UInt8 => f64::from(a.as_primitive::<UInt8Type>().value(i)),
        _ => return None,
    })
}

fn integer_at(a: &dyn Array, i: usize) -> Option<i64> {
    if a.is_null(i) {
        return None;
    }
    Some(match a.data_type() {
        DataType::Int64 => a.as_primitive::<Int64Type>().value(i),
        DataType::Int32 => i64::from(a.as_primitive::<Int32Type>().value(i)),
        DataType::Int16 => i64::from(a.as_primitive::<Int16Type>().value(i)),
        DataType::Int8 => i64::from(a.as_primitive::<Int8Type>().value(i)),
        DataType::UInt64 => i64::try_from(a.as_primitive::<UInt64Type>().value(i)).ok()?,
        DataType::UInt32 => i64::from(a.as_primitive::<UInt32Type>().value(i)),
        DataType::UInt16 => i64::from(a.as_primitive::<UInt16Type>().value(i)),
        DataType::UInt8 => i64::from(a.as_primitive::<UInt8Type>().value(i)),
        _ => return None,
    })
}

fn text_at(a: &dyn Array, i: usize) -> Option<String> {
    if a.is_null(i) {
        return None;
    }
    match a.data_type() {
        DataType::Utf8 => Some(a.as_string::<i32>().value(i).to_owned()),
        DataType::LargeUtf8 => Some(a.as_string::<i64>().value(i).to_owned()),
        _ => integer_at(a, i).map(|v| v.to_string()),
    }
}

/// Append row `i` of `col` (a number, or its list's numbers) to `out`.
fn push_numbers(
    batch: &RecordBatch,
    col: &Numbers,
    i: usize,
    row: u64,
    out: &mut Vec<f64>,
) -> Result<(), IngestError> {
    let a = batch.column(col.index).as_ref();
    let bad = |what: String| invalid(format!("row {row}, column `{}`: {what}", col.name));
    if a.is_null(i) {
        return Err(bad("null".into()));
    }
    let (values, range) = match a.data_type() {
        DataType::FixedSizeList(_, n) => {
            let n = *n as usize;
            (a.as_fixed_size_list().values().clone(), i * n..(i + 1) * n)
        }
        DataType::List(_) => {
            let l = a.as_list::<i32>();
            let o = l.value_offsets();
            (l.values().clone(), o[i] as usize..o[i + 1] as usize)
        }
        DataType::LargeList(_) => {
            let l = a.as_list::<i64>();
            let o = l.value_offsets();
            (l.values().clone(), o[i] as usize..o[i + 1] as usize)
        }
        _ => {
            let v = number_at(a, i).ok_or_else(|| bad("not a number".into()))?;
            out.push(v);
            return Ok(());
        }
    };
    if range.len() != col.width {
        return Err(bad(format!(
            "{} numbers, expected {}",
            range.len(),
            col.width
        )));
    }
    for j in range {
        out.push(number_at(values.as_ref(), j).ok_or_else(|| bad("a null entry".into()))?);
    }
    Ok(())
}

/// The previous frame of the frames layout.
struct Frame {
    episode: String,
    step: i64,
    state: Vec<f64>,
    feature: Vec<f64>,
    action: Option<usize>,
    propensity: Option<f64>,
    reward: Option<f64>,
}

/// Reads a spooled Parquet body and yields its transitions (docs/design.md §5.1e).
pub(super) struct ParquetDecoder<'s> {
    schema: &'s Schema,
    query: ParquetQuery,
    tolerance: f64,
    spool: Option<std::fs::File>,
    spool_error: Option<std::io::Error>,
    ended: bool,
    reader: Option<ParquetRecordBatchReader>,
    columns: Option<Columns>,
    batch: Option<(RecordBatch, usize)>,
    previous: Option<Frame>,
    out: VecDeque<Transition>,
    report: ParquetImportReport,
    /// Transitions handed out, for row numbers in the optional-column check.
    pub(super) rows: usize,
}

impl<'s> ParquetDecoder<'s> {
    /// Check what can be checked before the file is read: the tolerance.
    pub(super) fn new(schema: &'s Schema, query: ParquetQuery) -> Result<Self, IngestError> {
        let tolerance = query.tolerance.unwrap_or(0.05);
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return Err(mapping_error(
                "tolerance",
                format!("{tolerance} is not a finite distance ≥ 0"),
            ));
        }
        let spool =
            tempfile::tempfile().map_err(|e| invalid(format!("cannot spool the body: {e}")))?;
        Ok(Self {
            schema,
            query,
            tolerance,
            spool: Some(spool),
            spool_error: None,
            ended: false,
            reader: None,
            columns: None,
            batch: None,
            previous: None,
            out: VecDeque::new(),
            report: ParquetImportReport::default(),
            rows: 0,
        })
    }

    /// The query in one canonical line, hashed with the body for idempotent replays.
    pub(super) fn mapping_line(&self) -> String {
        format!("{:?}", self.query)
    }

    /// What was read and left out.
    pub(super) fn report(&self) -> ParquetImportReport {
        self.report.clone()
    }

    pub(super) fn feed(&mut self, bytes: &[u8]) {
        if let (Some(f), None) = (self.spool.as_mut(), &self.spool_error) {
            if let Err(e) = f.write_all(bytes) {
                self.spool_error = Some(e);
            }
        }
    }

    pub(super) fn end(&mut self) {
        self.ended = true;
    }

    fn open(&mut self) -> Result<(), IngestError> {
        if let Some(e) = self.spool_error.take() {
            return Err(invalid(format!("cannot spool the body: {e}")));
        }
        let Some(mut file) = self.spool.take() else {
            return Ok(());
        };
        file.rewind()
            .map_err(|e| invalid(format!("cannot read the spooled body: {e}")))?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(|e| invalid(format!("not a readable Parquet file: {e}")))?;
        let columns = Columns::resolve(&self.query, self.schema, builder.schema())?;
        self.report.layout = if columns.next_state.is_some() {
            "transitions"
        } else {
            "frames"
        }
        .to_owned();
        let reader = builder
            .with_batch_size(BATCH_ROWS)
            .build()
            .map_err(|e| invalid(e.to_string()))?;
        self.reader = Some(reader);
        self.columns = Some(columns);
        Ok(())
    }

    /// The next transition; `None` while the body is still arriving, and at the end.
    pub(super) fn next_transition(&mut self) -> Result<Option<Transition>, IngestError> {
        if !self.ended {
            return Ok(None);
        }
        if self.reader.is_none() {
            self.open()?;
        }
        loop {
            if let Some(t) = self.out.pop_front() {
                self.rows += 1;
                return Ok(Some(t));
            }
            let Some(reader) = self.reader.as_mut() else {
                return Ok(None);
            };
            let (batch, at) = match self.batch.take() {
                Some((b, at)) if at < b.num_rows() => (b, at),
                _ => match reader.next() {
                    None => return Ok(None),
                    Some(Err(e)) => return Err(invalid(e.to_string())),
                    Some(Ok(b)) => (b, 0),
                },
            };
            // Taken for the row and put back, so the row can update the report beside it.
            let Some(cols) = self.columns.take() else {
                return Ok(None);
            };
            self.row(&batch, at, &cols)?;
            self.columns = Some(cols);
            self.batch = Some((batch, at + 1));
        }
    }

    fn row(&mut self, batch: &RecordBatch, i: usize, cols: &Columns) -> Result<(), IngestError> {
        self.report.rows += 1;
        let row = self.report.rows;
        let missing =
            |name: &str| invalid(format!("row {row}, column `{name}`: null or out of range"));
        let episode_col = batch.column(cols.episode).as_ref();
        let episode = text_at(episode_col, i).ok_or_else(|| missing("episode"))?;
        let step =
            integer_at(batch.column(cols.step).as_ref(), i).ok_or_else(|| missing("step"))?;
        let mut state = Vec::with_capacity(self.schema.state.len());
        for c in &cols.state {
            push_numbers(batch, c, i, row, &mut state)?;
        }
        let mut feature = Vec::with_capacity(self.schema.features.len());
        for c in &cols.feature {
            push_numbers(batch, c, i, row, &mut feature)?;
        }
        let action = self.action(batch, &cols.action, i, row)?;
        let optional = |index: Option<usize>, name: &str| -> Result<Option<f64>, IngestError> {
            match index {
                None => Ok(None),
                Some(c) => number_at(batch.column(c).as_ref(), i)
                    .map(Some)
                    .ok_or_else(|| missing(name)),
            }
        };
        let propensity = optional(cols.propensity, "propensity")?;
        let reward = optional(cols.reward, "reward")?;
        let terminal = match &cols.terminal {
            None => None,
            Some((c, name)) => match text_at(batch.column(*c).as_ref(), i) {
                None => None,
                Some(t) => Some(Terminal::parse(&t).ok_or_else(|| {
                    invalid(format!(
                        "row {row}, column `{name}`: unknown terminal `{t}` (expected `failure` or `goal`)"
                    ))
                })?),
            },
        };
        let new_episode = self.previous.as_ref().is_none_or(|p| p.episode != episode);
        if new_episode {
            self.report.episodes += 1;
        }
        if let Some(next_cols) = &cols.next_state {
            let mut next_state = Vec::with_capacity(state.len());
            for c in next_cols {
                push_numbers(batch, c, i, row, &mut next_state)?;
            }
            if let Some(a) = action {
                self.out.push_back(Transition {
                    episode: episode.clone(),
                    t: step,
                    state: state.clone(),
                    feature: feature.clone(),
                    action: a,
                    next_state,
                    propensity,
                    reward,
                    terminal,
                });
            }
        } else if let Some(prev) = self.previous.take() {
            // In frames, a terminal marks the frame where the episode is seen to end, so it
            // belongs to the transition that arrives at it (docs/design.md §5.1e).
            let mut attached = false;
            if prev.episode == episode {
                if step == prev.step + 1 {
                    if let Some(a) = prev.action {
                        attached = true;
                        self.out.push_back(Transition {
                            episode: prev.episode,
                            t: prev.step,
                            state: prev.state,
                            feature: prev.feature,
                            action: a,
                            next_state: state.clone(),
                            propensity: prev.propensity,
                            reward: prev.reward,
                            terminal,
                        });
                    }
                } else {
                    self.report.step_gaps += 1;
                }
            }
            if terminal.is_some() && !attached {
                self.report.unattached_terminals += 1;
            }
        } else if terminal.is_some() {
            self.report.unattached_terminals += 1;
        }
        self.previous = Some(Frame {
            episode,
            step,
            state,
            feature,
            action,
            propensity,
            reward,
        });
        Ok(())
    }

    fn action(
        &mut self,
        batch: &RecordBatch,
        source: &ActionSource,
        i: usize,
        row: u64,
    ) -> Result<Option<usize>, IngestError> {
        match source {
            ActionSource::Label(c, name) => {
                let a = batch.column(*c).as_ref();
                let bad = |what: String| invalid(format!("row {row}, column `{name}`: {what}"));
                let index = match a.data_type() {
                    DataType::Utf8 | DataType::LargeUtf8 => {
                        let label = text_at(a, i).ok_or_else(|| bad("null".into()))?;
                        self.schema
                            .actions
                            .iter()
                            .position(|x| x.name == label)
                            .ok_or_else(|| bad(format!("unknown action `{label}`")))?
                    }
                    _ => {
                        let v = integer_at(a, i).ok_or_else(|| bad("null".into()))?;
                        usize::try_from(v)
                            .ok()
                            .filter(|&v| v < self.schema.actions.len())
                            .ok_or_else(|| {
                                bad(format!(
                                    "action {v} is not an index of the {} actions",
                                    self.schema.actions.len()
                                ))
                            })?
                    }
                };
                Ok(Some(index))
            }
            ActionSource::Params(cols) => {
                let mut p = Vec::with_capacity(self.schema.action_params.len());
                for c in cols {
                    push_numbers(batch, c, i, row, &mut p)?;
                }
                let mut best = (0, f64::INFINITY);
                for (k, a) in self.schema.actions.iter().enumerate() {
                    let d2: f64 = a.params.iter().zip(&p).map(|(x, y)| (x - y).powi(2)).sum();
                    if d2 < best.1 {
                        best = (k, d2);
                    }
                }
                let distance = best.1.sqrt();
                if distance > self.tolerance {
                    self.report.beyond_tolerance += 1;
                    return Ok(None);
                }
                self.report.max_action_distance = self.report.max_action_distance.max(distance);
                Ok(Some(best.0))
            }
        }
    }
}
