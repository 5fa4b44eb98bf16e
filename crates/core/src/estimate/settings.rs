//! Estimator settings (docs/design.md §3), validated linfa-style: `EstimatorSettings::validate` turns the
//! unchecked, deserialisable form into `ValidEstimatorSettings`, the only form an estimator accepts.
use super::field::ShiftFrame;
use super::schema::Schema;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Which moment estimator to run (docs/design.md §3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum EstimatorKind {
    /// k_reg-nearest-neighbour regression per action (the paper's "RG").
    Regression,
    /// Inverse propensity weighting over N(u).
    Ipw,
    /// Doubly robust (AIPW): regression plus a weighted residual correction.
    #[default]
    Dr,
}

/// How IPW and DR normalise their weighted sums (docs/design.md §3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Normalization {
    /// Divide by `Σ w` (self-normalised).
    #[default]
    Hajek,
    /// Divide by `|N(u)|` (the paper's printed form).
    HorvitzThompson,
}

/// Where the propensity ê comes from (docs/design.md §3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PropensitySource {
    /// Nadaraya–Watson within N(u).
    #[default]
    Estimated,
    /// The logged behaviour propensity `b_i`, used exactly.
    Logged,
}

/// The propensity covariates z (docs/design.md §3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PropensityOn {
    /// z = c, the features (the paper's choice).
    #[default]
    Feature,
    /// z = (s, c).
    StateFeature,
}

/// Unchecked estimator settings as a job states them; defaults per docs/design.md §3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorSettings {
    /// The estimator.
    pub estimator: EstimatorKind,
    /// IPW/DR normalisation.
    pub normalization: Normalization,
    /// Neighbourhood size |N(u)| (§3.2).
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub k: usize,
    /// Neighbours per action for the regression f̂_a, ĝ_a (§3.4).
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub k_reg: usize,
    /// Estimated or logged propensity (§3.3).
    pub propensity: PropensitySource,
    /// Propensity covariates (§3.3).
    pub propensity_on: PropensityOn,
    /// Gaussian kernel bandwidth h, in scaled units (§3.3).
    pub bandwidth: f64,
    /// Lower clip of ê (§3.3).
    pub clip: f64,
    /// Shift frame; `None` = body if the schema has a pose, else world (§3.1).
    pub frame: Option<ShiftFrame>,
    /// Per-u-dimension scale override, state dims then feature dims (§3.2).
    pub scale: Option<Vec<f64>>,
    /// u-dimensions (by name) left out of the metric, i.e. scale = ∞ (§3.2).
    pub exclude: Vec<String>,
    /// Radius ε of the §4.5 ball, in scaled units (default 0.5, our choice; docs/design.md §4.5).
    pub unknown_epsilon: f64,
    /// `unknown` when fewer than this many transitions of the action lie in the ε-ball (§4.5).
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub unknown_n_min: usize,
    /// Compute μ's standard errors (§3.5); `false` leaves them NaN and saves their pass.
    pub standard_errors: bool,
}

impl Default for EstimatorSettings {
    fn default() -> Self {
        Self {
            estimator: EstimatorKind::default(),
            normalization: Normalization::default(),
            k: 64,
            k_reg: 16,
            propensity: PropensitySource::default(),
            propensity_on: PropensityOn::default(),
            bandwidth: 0.5,
            clip: 0.02,
            frame: None,
            scale: None,
            exclude: Vec::new(),
            unknown_epsilon: 0.5,
            unknown_n_min: 5,
            standard_errors: true,
        }
    }
}

/// The largest number of metric dimensions the spatial index is compiled for.
pub const MAX_METRIC_DIMS: usize = 8;

/// A setting that breaks a rule; one variant per rule.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SettingsError {
    /// `k` must be at least 1.
    #[error("settings: `k` must be at least 1")]
    KZero,
    /// `k_reg` must be at least 1.
    #[error("settings: `k_reg` must be at least 1")]
    KRegZero,
    /// `bandwidth` must be finite and > 0.
    #[error("settings: `bandwidth` must be finite and > 0, got {0}")]
    Bandwidth(f64),
    /// `clip` must lie in (0, 1].
    #[error("settings: `clip` must lie in (0, 1], got {0}")]
    Clip(f64),
    /// `frame = body` needs a pose in the schema.
    #[error("settings: `frame = body` needs a `pose` in the schema")]
    BodyFrameWithoutPose,
    /// `scale` must have one entry per state and feature dimension.
    #[error("settings: `scale` has {got} entries, the schema has {expected} u-dimensions")]
    ScaleLength {
        /// state_dim + feature_dim.
        expected: usize,
        /// Entries given.
        got: usize,
    },
    /// A scale entry is not finite and > 0.
    #[error("settings: `scale` of `{dim}` must be finite and > 0, got {value}")]
    Scale {
        /// The dimension's name.
        dim: String,
        /// The value given.
        value: f64,
    },
    /// `exclude` names a dimension the schema does not have.
    #[error("settings: `exclude` names `{0}`, which is not a state or feature dimension")]
    UnknownExcludedDim(String),
    /// `exclude` names a dimension twice.
    #[error("settings: `exclude` names `{0}` twice")]
    DuplicateExcludedDim(String),
    /// Every dimension is excluded, so there is no metric.
    #[error("settings: `exclude` leaves no dimension in the metric")]
    AllDimsExcluded,
    /// The metric has more dimensions than the index supports.
    #[error("settings: the metric has {got} dimensions, at most {max} are supported")]
    TooManyMetricDims {
        /// Metric dimensions after exclusion.
        got: usize,
        /// The supported maximum.
        max: usize,
    },
    /// `unknown_epsilon` must be finite and > 0.
    #[error("settings: `unknown_epsilon` must be finite and > 0, got {0}")]
    UnknownEpsilon(f64),
}

/// Settings checked against a schema; the only form `MomentEstimator::new` accepts.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidEstimatorSettings {
    raw: EstimatorSettings,
    frame: ShiftFrame,
    excluded: Vec<bool>,
    u_names: Vec<String>,
}

impl EstimatorSettings {
    /// Check every rule against `schema` and resolve the frame and the excluded dimensions.
    pub fn validate(&self, schema: &Schema) -> Result<ValidEstimatorSettings, SettingsError> {
        if self.k == 0 {
            return Err(SettingsError::KZero);
        }
        if self.k_reg == 0 {
            return Err(SettingsError::KRegZero);
        }
        if !(self.bandwidth.is_finite() && self.bandwidth > 0.0) {
            return Err(SettingsError::Bandwidth(self.bandwidth));
        }
        if !(self.clip > 0.0 && self.clip <= 1.0) {
            return Err(SettingsError::Clip(self.clip));
        }
        let frame = match self.frame {
            Some(ShiftFrame::Body) if schema.pose.is_none() => {
                return Err(SettingsError::BodyFrameWithoutPose)
            }
            Some(f) => f,
            None if schema.pose.is_some() => ShiftFrame::Body,
            None => ShiftFrame::World,
        };
        let u_names: Vec<String> = schema
            .state
            .iter()
            .map(|d| d.name.clone())
            .chain(schema.features.iter().map(|f| f.name.clone()))
            .collect();
        if let Some(scale) = &self.scale {
            if scale.len() != u_names.len() {
                return Err(SettingsError::ScaleLength {
                    expected: u_names.len(),
                    got: scale.len(),
                });
            }
            for (name, &v) in u_names.iter().zip(scale) {
                if !(v.is_finite() && v > 0.0) {
                    return Err(SettingsError::Scale {
                        dim: name.clone(),
                        value: v,
                    });
                }
            }
        }
        let mut excluded = vec![false; u_names.len()];
        for name in &self.exclude {
            let j = u_names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| SettingsError::UnknownExcludedDim(name.clone()))?;
            if excluded[j] {
                return Err(SettingsError::DuplicateExcludedDim(name.clone()));
            }
            excluded[j] = true;
        }
        let metric_dims = excluded.iter().filter(|&&e| !e).count();
        if metric_dims == 0 {
            return Err(SettingsError::AllDimsExcluded);
        }
        if metric_dims > MAX_METRIC_DIMS {
            return Err(SettingsError::TooManyMetricDims {
                got: metric_dims,
                max: MAX_METRIC_DIMS,
            });
        }
        if !(self.unknown_epsilon.is_finite() && self.unknown_epsilon > 0.0) {
            return Err(SettingsError::UnknownEpsilon(self.unknown_epsilon));
        }
        Ok(ValidEstimatorSettings {
            raw: self.clone(),
            frame,
            excluded,
            u_names,
        })
    }
}

impl ValidEstimatorSettings {
    /// The settings as given.
    pub fn settings(&self) -> &EstimatorSettings {
        &self.raw
    }

    /// The resolved shift frame (§3.1).
    pub fn frame(&self) -> ShiftFrame {
        self.frame
    }

    /// Per u-dimension (state then feature): left out of the metric?
    pub fn excluded(&self) -> &[bool] {
        &self.excluded
    }

    /// u-dimension names, state then feature, as in the schema validated against.
    pub fn u_names(&self) -> &[String] {
        &self.u_names
    }
}
