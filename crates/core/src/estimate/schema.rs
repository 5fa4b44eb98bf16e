//! Dataset schema: state and feature dimensions, the action set and the optional pose (docs/design.md §2).
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Whether a state dimension is a plain real line or an angle wrapped to (-π, π].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum DimKind {
    /// An ordinary real-valued coordinate.
    Linear,
    /// An angle in radians, wrapped to (-π, π].
    Angle,
}

/// One state dimension.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct StateDim {
    /// The dimension's name, used in CSV headers and expressions.
    #[cfg_attr(feature = "openapi", schema(min_length = 1))]
    pub name: String,
    /// Linear or angle.
    pub kind: DimKind,
}

/// One feature (context) dimension such as friction or mass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct FeatureDim {
    /// The feature's name.
    #[cfg_attr(feature = "openapi", schema(min_length = 1))]
    pub name: String,
    /// Derived from the schema's elevation map at the row's pose instead of logged
    /// (docs/design.md §2.2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(value_type = Option<crate::terrain::MapFeatureJson>))]
    pub map: Option<crate::terrain::MapFeature>,
}

impl FeatureDim {
    /// A logged feature called `name`.
    pub fn logged(name: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            map: None,
        }
    }
}

/// One discrete action with its numeric parameters, e.g. `(v, ω)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ActionSpec {
    /// The action's name.
    #[cfg_attr(feature = "openapi", schema(min_length = 1))]
    pub name: String,
    /// Its parameters, one per `Schema::action_params` entry.
    pub params: Vec<f64>,
}

/// Which state dimensions are the planar pose (x, y, heading), by name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Name of the x dimension.
    pub x: String,
    /// Name of the y dimension.
    pub y: String,
    /// Name of the heading dimension (must be an angle).
    pub heading: String,
}

/// A dataset's schema (docs/design.md §2, wire form in §5.1a).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Schema {
    /// State dimensions in order.
    #[cfg_attr(feature = "openapi", schema(min_items = 1))]
    pub state: Vec<StateDim>,
    /// Feature dimensions in order (may be empty).
    #[serde(default)]
    pub features: Vec<FeatureDim>,
    /// Names of the action parameters.
    #[serde(default)]
    pub action_params: Vec<String>,
    /// The finite action set.
    #[cfg_attr(feature = "openapi", schema(min_items = 1))]
    pub actions: Vec<ActionSpec>,
    /// Optional pose declaration; with it the default shift frame is the body frame (§3.1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Pose>,
    /// The elevation map that derived features come from: `name` or `name@version`. The
    /// service pins the version when the dataset is created (docs/design.md §2.2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<String>,
}

/// Pose dimensions resolved to state indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PoseIndex {
    /// Index of x in the state vector.
    pub x: usize,
    /// Index of y in the state vector.
    pub y: usize,
    /// Index of the heading in the state vector.
    pub heading: usize,
}

/// A schema that breaks a rule of docs/design.md §2.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SchemaError {
    /// No state dimensions were given.
    #[error("schema: `state` must list at least one dimension")]
    NoStateDims,
    /// No actions were given.
    #[error("schema: `actions` must list at least one action")]
    NoActions,
    /// Two dimensions, features or actions share a name.
    #[error("schema: duplicate name `{name}` in `{field}`")]
    DuplicateName {
        /// The field holding the duplicate.
        field: &'static str,
        /// The duplicated name.
        name: String,
    },
    /// A name is empty.
    #[error("schema: empty name in `{field}`")]
    EmptyName {
        /// The field holding the empty name.
        field: &'static str,
    },
    /// An action has the wrong number of parameters.
    #[error("schema: action `{action}` has {got} params, `action_params` names {expected}")]
    ActionParamCount {
        /// The action's name.
        action: String,
        /// The number of `action_params`.
        expected: usize,
        /// The number given.
        got: usize,
    },
    /// An action parameter is NaN or infinite.
    #[error("schema: action `{action}` has a non-finite parameter")]
    NonFiniteActionParam {
        /// The action's name.
        action: String,
    },
    /// The pose names a state dimension that does not exist.
    #[error("schema: pose.{role} names `{name}`, which is not a state dimension")]
    PoseUnknownDim {
        /// x, y or heading.
        role: &'static str,
        /// The name given.
        name: String,
    },
    /// A feature derived from a map is unusable: no `map`, no `pose`, or a bad parameter; or
    /// `map` is set and no feature uses it.
    #[error("schema: {reason}")]
    MapFeature {
        /// What is wrong, naming the feature.
        reason: String,
    },
    /// The pose's heading is not an angle, or x/y are angles, or two roles share a dimension.
    #[error("schema: invalid pose: {reason}")]
    PoseInvalid {
        /// What is wrong.
        reason: String,
    },
}

impl Schema {
    /// Number of state dimensions.
    pub fn state_dim(&self) -> usize {
        self.state.len()
    }

    /// Number of feature dimensions.
    pub fn feature_dim(&self) -> usize {
        self.features.len()
    }

    /// Number of actions.
    pub fn action_count(&self) -> usize {
        self.actions.len()
    }

    /// Index of the action with this name.
    pub fn action_index(&self, name: &str) -> Option<usize> {
        self.actions.iter().position(|a| a.name == name)
    }

    /// Per state dimension: is it an angle?
    pub fn angle_mask(&self) -> Vec<bool> {
        self.state
            .iter()
            .map(|d| d.kind == DimKind::Angle)
            .collect()
    }

    /// The pose resolved to indices, if declared (call after `validate`).
    pub fn pose_index(&self) -> Option<PoseIndex> {
        let pose = self.pose.as_ref()?;
        let find = |n: &str| self.state.iter().position(|d| d.name == n);
        Some(PoseIndex {
            x: find(&pose.x)?,
            y: find(&pose.y)?,
            heading: find(&pose.heading)?,
        })
    }

    /// Check every rule of docs/design.md §2 that a schema alone can break.
    pub fn validate(&self) -> Result<(), SchemaError> {
        if self.state.is_empty() {
            return Err(SchemaError::NoStateDims);
        }
        if self.actions.is_empty() {
            return Err(SchemaError::NoActions);
        }
        check_names("state", self.state.iter().map(|d| d.name.as_str()))?;
        check_names("features", self.features.iter().map(|d| d.name.as_str()))?;
        check_names(
            "action_params",
            self.action_params.iter().map(|s| s.as_str()),
        )?;
        check_names("actions", self.actions.iter().map(|a| a.name.as_str()))?;
        for a in &self.actions {
            if a.params.len() != self.action_params.len() {
                return Err(SchemaError::ActionParamCount {
                    action: a.name.clone(),
                    expected: self.action_params.len(),
                    got: a.params.len(),
                });
            }
            if a.params.iter().any(|p| !p.is_finite()) {
                return Err(SchemaError::NonFiniteActionParam {
                    action: a.name.clone(),
                });
            }
        }
        self.validate_map_features()?;
        if let Some(pose) = &self.pose {
            let find = |role: &'static str, n: &str| {
                self.state.iter().position(|d| d.name == n).ok_or_else(|| {
                    SchemaError::PoseUnknownDim {
                        role,
                        name: n.to_string(),
                    }
                })
            };
            let (x, y, h) = (
                find("x", &pose.x)?,
                find("y", &pose.y)?,
                find("heading", &pose.heading)?,
            );
            if x == y || x == h || y == h {
                return Err(SchemaError::PoseInvalid {
                    reason: "x, y and heading must be three different dimensions".into(),
                });
            }
            if self.state[h].kind != DimKind::Angle {
                return Err(SchemaError::PoseInvalid {
                    reason: format!("heading `{}` must have kind `angle`", pose.heading),
                });
            }
            if self.state[x].kind == DimKind::Angle || self.state[y].kind == DimKind::Angle {
                return Err(SchemaError::PoseInvalid {
                    reason: "x and y must have kind `linear`".into(),
                });
            }
        }
        Ok(())
    }
}

impl Schema {
    /// Indices of the features derived from the map, with what each derives.
    pub fn map_features(&self) -> impl Iterator<Item = (usize, crate::terrain::MapFeature)> + '_ {
        self.features
            .iter()
            .enumerate()
            .filter_map(|(k, f)| f.map.map(|m| (k, m)))
    }

    /// Number of features a row logs itself (the others come from the map).
    pub fn logged_feature_dim(&self) -> usize {
        self.features.iter().filter(|f| f.map.is_none()).count()
    }

    fn validate_map_features(&self) -> Result<(), SchemaError> {
        let bad = |reason: String| Err(SchemaError::MapFeature { reason });
        let mut derived = false;
        for f in &self.features {
            let Some(m) = f.map else { continue };
            derived = true;
            if let Err(e) = m.validate() {
                return bad(format!("feature `{}`: {e}", f.name));
            }
            if self.map.is_none() {
                return bad(format!(
                    "feature `{}` is derived from a map, so the schema needs `map` (a map name)",
                    f.name
                ));
            }
            if self.pose.is_none() {
                return bad(format!(
                    "feature `{}` is derived from a map at the robot's pose, so the schema needs `pose`",
                    f.name
                ));
            }
        }
        if self.map.is_some() && !derived {
            return bad(
                "`map` is set but no feature is derived from it (`features[i].map`)".into(),
            );
        }
        Ok(())
    }
}

fn check_names<'a>(
    field: &'static str,
    names: impl Iterator<Item = &'a str>,
) -> Result<(), SchemaError> {
    let mut seen = std::collections::HashSet::new();
    for n in names {
        if n.is_empty() {
            return Err(SchemaError::EmptyName { field });
        }
        if !seen.insert(n) {
            return Err(SchemaError::DuplicateName {
                field,
                name: n.to_string(),
            });
        }
    }
    Ok(())
}
