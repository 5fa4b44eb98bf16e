//! Moment estimation (docs/design.md §2–§3): dataset, shifts, neighbourhoods, propensity, estimators.

pub(crate) mod dataset;
pub(crate) mod dr;
pub(crate) mod estimator;
pub(crate) mod field;
pub(crate) mod frames;
pub(crate) mod ipw;
pub(crate) mod legacy;
pub(crate) mod metric;
pub(crate) mod neighbours;
pub(crate) mod propensity;
pub(crate) mod psd;
pub(crate) mod regression;
pub(crate) mod schema;
pub(crate) mod settings;
pub mod synthetic;

pub use dataset::{validate_transition, DataError, Dataset, DatasetBuilder, Terminal, Transition};
pub use dr::{dr_estimate, dr_standard_error};
pub use estimator::{BuildTimings, EstimateError, FailureField, FieldTimings, MomentEstimator};
pub use field::{
    ActionOverlap, ActionPrecision, Diagnostics, MomentField, Overlap, ShiftFrame, LOW_ESS,
};
pub use frames::{
    dataset_shifts, rotate_mu_to_body, rotate_mu_to_world, rotate_sigma_to_body,
    rotate_sigma_to_world, wrap_angle,
};
pub use ipw::{ipw_estimate, ipw_standard_error, WeightStats};
pub use legacy::LegacyMomentField;
pub use metric::wrapped_dist2;
pub use neighbours::{QueryScratch, SpatialIndex};
pub use schema::{ActionSpec, DimKind, FeatureDim, Pose, PoseIndex, Schema, SchemaError, StateDim};
pub use settings::{
    EstimatorKind, EstimatorSettings, Normalization, PropensityOn, PropensitySource, SettingsError,
    ValidEstimatorSettings,
};
