//! JSON rows: one transition object decoded straight into a validated `Transition`, naming the
//! field of any error.
use super::{RowError, RowReason};
use causalnav_core::estimate::{Schema, Transition};
use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer};
use std::cell::Cell;
use std::fmt;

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
    Terminal,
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
            JsonField::Terminal => "terminal",
            JsonField::Other => "",
        }
    }

    fn is_numeric(self) -> bool {
        !matches!(
            self,
            JsonField::Episode | JsonField::Action | JsonField::Terminal | JsonField::Other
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
            "terminal" => JsonField::Terminal,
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
    /// As given: checked against `failure` and `goal` once the row is parsed.
    terminal: Option<String>,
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
                JsonField::Terminal => row.terminal = map.next_value::<Option<String>>()?,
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
pub(super) fn decode_json(
    schema: &Schema,
    row: usize,
    record: &[u8],
) -> Result<Transition, RowError> {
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
    let terminal = r
        .terminal
        .map(|t| super::parse_terminal(row, "terminal", &t))
        .transpose()?;
    Ok(Transition {
        episode: r.episode.ok_or_else(|| missing(JsonField::Episode))?,
        t: r.t.ok_or_else(|| missing(JsonField::T))?,
        state: r.state.ok_or_else(|| missing(JsonField::State))?,
        // A schema without logged features needs no `feature` field (the map fills the
        // derived ones, docs/design.md §2.2).
        feature: match r.feature {
            Some(f) => f,
            None if schema.logged_feature_dim() == 0 => Vec::new(),
            None => return Err(missing(JsonField::Feature)),
        },
        action,
        next_state: r.next_state.ok_or_else(|| missing(JsonField::NextState))?,
        propensity: r.propensity,
        reward: r.reward,
        terminal,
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
