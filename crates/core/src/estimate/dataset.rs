//! The in-memory, columnar, validated dataset of transitions (docs/design.md §2).
use super::schema::{Schema, SchemaError};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// How a transition ended its episode, when it did (docs/design.md §2): a failure (a tip-over,
/// a stall) or the goal. A failure is the outcome whose probability the estimators learn (§3.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Terminal {
    /// The episode ended in a failure: the transition's action, taken at its state, failed.
    Failure,
    /// The episode ended at its goal.
    Goal,
}

impl Terminal {
    /// The name used on the wire and in errors.
    pub fn as_str(self) -> &'static str {
        match self {
            Terminal::Failure => "failure",
            Terminal::Goal => "goal",
        }
    }

    /// The terminal a wire name gives: `failure` or `goal`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "failure" => Some(Terminal::Failure),
            "goal" => Some(Terminal::Goal),
            _ => None,
        }
    }

    /// The stored one-byte code: 0 none, 1 failure, 2 goal.
    pub fn code(t: Option<Terminal>) -> u8 {
        match t {
            None => 0,
            Some(Terminal::Failure) => 1,
            Some(Terminal::Goal) => 2,
        }
    }

    /// The terminal of a stored code; `Err` for a code no version wrote.
    pub fn from_code(c: u8) -> Result<Option<Terminal>, u8> {
        match c {
            0 => Ok(None),
            1 => Ok(Some(Terminal::Failure)),
            2 => Ok(Some(Terminal::Goal)),
            other => Err(other),
        }
    }
}

/// One logged transition `(episode, t, s, c, a, s_next)` with optional `b`, `r` and terminal
/// (docs/design.md §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Episode identifier.
    pub episode: String,
    /// Time step within the episode.
    pub t: i64,
    /// State `s`.
    pub state: Vec<f64>,
    /// Feature `c`.
    pub feature: Vec<f64>,
    /// Index of the action `a` in the schema's action set.
    pub action: usize,
    /// Next state `s_next`.
    pub next_state: Vec<f64>,
    /// Logged behaviour propensity `b` in (0, 1], if known.
    pub propensity: Option<f64>,
    /// Logged reward `r`, if known.
    pub reward: Option<f64>,
    /// Whether this transition ended its episode, and how.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub terminal: Option<Terminal>,
}

/// A transition that breaks a rule of docs/design.md §2. Rows are 1-based data rows.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DataError {
    /// The schema itself is invalid.
    #[error(transparent)]
    Schema(#[from] SchemaError),
    /// A value is NaN or infinite.
    #[error("row {row}, column `{field}`: value is not finite ({value})")]
    NonFinite {
        /// 1-based data row.
        row: usize,
        /// Column name (e.g. `state`, `next_x`, `feature[0]`).
        field: String,
        /// The offending value, printed.
        value: String,
    },
    /// A vector has the wrong length.
    #[error("row {row}, column `{field}`: expected {expected} values, got {got}")]
    WrongDimension {
        /// 1-based data row.
        row: usize,
        /// Column name.
        field: String,
        /// Length required by the schema.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// The action is not in the action set.
    #[error("row {row}, column `action`: unknown action `{action}`")]
    UnknownAction {
        /// 1-based data row.
        row: usize,
        /// The action as given (index or name).
        action: String,
    },
    /// The logged propensity is outside (0, 1].
    #[error("row {row}, column `propensity`: {value} is outside (0, 1]")]
    PropensityOutOfRange {
        /// 1-based data row.
        row: usize,
        /// The value given.
        value: f64,
    },
    /// Some rows carry a propensity or reward and others do not.
    #[error("row {row}, column `{field}`: present in some rows but missing here")]
    InconsistentOptional {
        /// 1-based data row.
        row: usize,
        /// `propensity` or `reward`.
        field: &'static str,
    },
    /// The dataset has no transitions.
    #[error("dataset has no transitions")]
    Empty,
}

/// Check one transition against the schema; `row` is its 1-based data-row number.
pub fn validate_transition(schema: &Schema, row: usize, tr: &Transition) -> Result<(), DataError> {
    let ds = schema.state_dim();
    let dc = schema.feature_dim();
    check_vec(row, "state", &tr.state, ds, schema, false)?;
    check_vec(row, "feature", &tr.feature, dc, schema, true)?;
    check_vec(row, "next_state", &tr.next_state, ds, schema, false)?;
    if tr.action >= schema.action_count() {
        return Err(DataError::UnknownAction {
            row,
            action: tr.action.to_string(),
        });
    }
    if let Some(b) = tr.propensity {
        if !b.is_finite() {
            return Err(DataError::NonFinite {
                row,
                field: "propensity".into(),
                value: b.to_string(),
            });
        }
        if !(b > 0.0 && b <= 1.0) {
            return Err(DataError::PropensityOutOfRange { row, value: b });
        }
    }
    if let Some(r) = tr.reward {
        if !r.is_finite() {
            return Err(DataError::NonFinite {
                row,
                field: "reward".into(),
                value: r.to_string(),
            });
        }
    }
    Ok(())
}

fn check_vec(
    row: usize,
    field: &str,
    v: &[f64],
    expected: usize,
    schema: &Schema,
    is_feature: bool,
) -> Result<(), DataError> {
    if v.len() != expected {
        return Err(DataError::WrongDimension {
            row,
            field: field.to_string(),
            expected,
            got: v.len(),
        });
    }
    for (j, x) in v.iter().enumerate() {
        if !x.is_finite() {
            let name = if is_feature {
                schema.features[j].name.clone()
            } else if field == "next_state" {
                format!("next_{}", schema.state[j].name)
            } else {
                schema.state[j].name.clone()
            };
            return Err(DataError::NonFinite {
                row,
                field: name,
                value: x.to_string(),
            });
        }
    }
    Ok(())
}

/// Columnar, validated transitions. Row-major blocks: `state[i*ds..(i+1)*ds]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// The schema every row satisfies.
    pub schema: Schema,
    /// Number of transitions.
    pub len: usize,
    /// Episode id per row.
    pub episode: Vec<String>,
    /// Time step per row.
    pub t: Vec<i64>,
    /// States, `len × state_dim`.
    pub state: Vec<f64>,
    /// Features, `len × feature_dim`.
    pub feature: Vec<f64>,
    /// Action index per row.
    pub action: Vec<u32>,
    /// Next states, `len × state_dim`.
    pub next_state: Vec<f64>,
    /// Logged propensities, when every row has one.
    pub propensity: Option<Vec<f64>>,
    /// Logged rewards, when every row has one.
    pub reward: Option<Vec<f64>>,
    /// Terminal per row, when any row ended its episode; `None` when none did.
    #[serde(default)]
    pub terminal: Option<Vec<Option<Terminal>>>,
}

impl Dataset {
    /// Validate the schema and every transition, then store them by column.
    pub fn from_transitions(schema: Schema, rows: &[Transition]) -> Result<Self, DataError> {
        schema.validate()?;
        let mut b = DatasetBuilder::new(schema)?;
        for tr in rows {
            b.push(tr)?;
        }
        b.finish()
    }

    /// Number of state dimensions.
    pub fn state_dim(&self) -> usize {
        self.schema.state_dim()
    }

    /// Number of feature dimensions.
    pub fn feature_dim(&self) -> usize {
        self.schema.feature_dim()
    }

    /// State of row i.
    pub fn state_row(&self, i: usize) -> &[f64] {
        let d = self.state_dim();
        &self.state[i * d..(i + 1) * d]
    }

    /// Next state of row i.
    pub fn next_state_row(&self, i: usize) -> &[f64] {
        let d = self.state_dim();
        &self.next_state[i * d..(i + 1) * d]
    }

    /// Feature of row i.
    pub fn feature_row(&self, i: usize) -> &[f64] {
        let d = self.feature_dim();
        &self.feature[i * d..(i + 1) * d]
    }

    /// Row `i` as a [`Transition`] again (the inverse of [`Dataset::from_transitions`]).
    pub fn transition(&self, i: usize) -> Transition {
        Transition {
            episode: self.episode[i].clone(),
            t: self.t[i],
            state: self.state_row(i).to_vec(),
            feature: self.feature_row(i).to_vec(),
            action: self.action[i] as usize,
            next_state: self.next_state_row(i).to_vec(),
            propensity: self.propensity.as_ref().map(|b| b[i]),
            reward: self.reward.as_ref().map(|r| r[i]),
            terminal: self.terminal.as_ref().and_then(|t| t[i]),
        }
    }

    /// Rows that ended their episode in a failure.
    pub fn failure_count(&self) -> usize {
        self.terminal.as_ref().map_or(0, |t| {
            t.iter().filter(|&&x| x == Some(Terminal::Failure)).count()
        })
    }

    /// The failure indicator per row, 1 for a failure transition and 0 otherwise (the outcome
    /// of docs/design.md §3.6); `None` when no row is a failure.
    pub fn failure_indicator(&self) -> Option<Vec<f64>> {
        let t = self.terminal.as_ref()?;
        if !t.contains(&Some(Terminal::Failure)) {
            return None;
        }
        Some(
            t.iter()
                .map(|&x| f64::from(u8::from(x == Some(Terminal::Failure))))
                .collect(),
        )
    }

    /// Count of transitions per action.
    pub fn action_counts(&self) -> Vec<usize> {
        let mut c = vec![0; self.schema.action_count()];
        for &a in &self.action {
            c[a as usize] += 1;
        }
        c
    }
}

/// Builds a `Dataset` row by row, validating as it goes (used by uploads and stores).
#[derive(Debug)]
pub struct DatasetBuilder {
    ds: Dataset,
    prop_rows: usize,
    reward_rows: usize,
    terminal_rows: usize,
}

impl DatasetBuilder {
    /// Start an empty dataset for a validated schema.
    pub fn new(schema: Schema) -> Result<Self, DataError> {
        schema.validate()?;
        Ok(Self {
            ds: Dataset {
                schema,
                len: 0,
                episode: Vec::new(),
                t: Vec::new(),
                state: Vec::new(),
                feature: Vec::new(),
                action: Vec::new(),
                next_state: Vec::new(),
                propensity: Some(Vec::new()),
                reward: Some(Vec::new()),
                terminal: Some(Vec::new()),
            },
            prop_rows: 0,
            reward_rows: 0,
            terminal_rows: 0,
        })
    }

    /// Validate and append one transition.
    pub fn push(&mut self, tr: &Transition) -> Result<(), DataError> {
        let row = self.ds.len + 1;
        validate_transition(&self.ds.schema, row, tr)?;
        let d = &mut self.ds;
        d.episode.push(tr.episode.clone());
        d.t.push(tr.t);
        d.state.extend_from_slice(&tr.state);
        d.feature.extend_from_slice(&tr.feature);
        d.action.push(tr.action as u32);
        d.next_state.extend_from_slice(&tr.next_state);
        if let Some(b) = tr.propensity {
            self.prop_rows += 1;
            if let Some(v) = d.propensity.as_mut() {
                v.push(b);
            }
        }
        if let Some(r) = tr.reward {
            self.reward_rows += 1;
            if let Some(v) = d.reward.as_mut() {
                v.push(r);
            }
        }
        if let Some(t) = d.terminal.as_mut() {
            t.push(tr.terminal);
        }
        self.terminal_rows += usize::from(tr.terminal.is_some());
        d.len += 1;
        Ok(())
    }

    /// Finish: optional columns are kept only when every row has them.
    pub fn finish(mut self) -> Result<Dataset, DataError> {
        if self.ds.len == 0 {
            return Err(DataError::Empty);
        }
        if self.prop_rows != self.ds.len {
            self.ds.propensity = None;
        }
        if self.reward_rows != self.ds.len {
            self.ds.reward = None;
        }
        if self.terminal_rows == 0 {
            self.ds.terminal = None;
        }
        Ok(self.ds)
    }
}
