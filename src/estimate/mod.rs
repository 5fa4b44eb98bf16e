//! Moment estimation (DESIGN §2–§3): dataset, shifts, neighbourhoods, propensity, estimators.

pub mod dataset;
pub mod schema;

pub use dataset::{validate_transition, DataError, Dataset, DatasetBuilder, Transition};
pub use schema::{ActionSpec, DimKind, FeatureDim, Pose, PoseIndex, Schema, SchemaError, StateDim};
pub mod field;
pub use field::{Diagnostics, MomentField, ShiftFrame};
