//! Moment estimation (docs/design.md §2–§3): dataset, shifts, neighbourhoods, propensity, estimators.

pub mod dataset;
pub mod dr;
pub mod estimator;
pub mod field;
pub mod frames;
pub mod ipw;
pub mod metric;
pub mod neighbours;
pub mod propensity;
pub mod psd;
pub mod regression;
pub mod schema;
pub mod settings;
pub mod synthetic;

pub use dataset::{validate_transition, DataError, Dataset, DatasetBuilder, Transition};
pub use estimator::{BuildTimings, EstimateError, FieldTimings, MomentEstimator};
pub use field::{Diagnostics, MomentField, ShiftFrame};
pub use frames::{rotate_mu_to_world, rotate_sigma_to_world, wrap_angle};
pub use schema::{ActionSpec, DimKind, FeatureDim, Pose, PoseIndex, Schema, SchemaError, StateDim};
pub use settings::{
    EstimatorKind, EstimatorSettings, Normalization, PropensityOn, PropensitySource, SettingsError,
    ValidEstimatorSettings,
};
