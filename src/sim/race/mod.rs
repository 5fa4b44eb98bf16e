//! The race-track experiment (paper §V "Proof-of-Concept"; DESIGN §6): an elliptical track with
//! ice, pebble and concrete patches, a friction-limited vehicle, safety-biased logging, and the
//! comparison of Regression, IPW, DR and the randomised-data planner.

pub mod actions;
pub mod env;
pub mod safety;
pub mod terrain;
pub mod track;
pub mod vehicle;

pub use actions::{ActionGrid, Command};
pub use env::{
    collect, run_trial, CollectionPlan, Controller, Driver, EnvStep, EpsilonGreedy, Greedy,
    RaceEnv, StartSpread, TrialMetrics, UniformDriver,
};
pub use safety::SafetyController;
pub use terrain::{Surface, Terrain, TerrainError, MU_CONCRETE, MU_ICE, MU_PEBBLES};
pub use track::{EllipseTrack, TrackError, TrackPoint};
pub use vehicle::{StepOutcome, VehicleParams};

use crate::estimate::DataError;

/// Anything that can stop the race-track experiment.
#[derive(Debug, thiserror::Error)]
pub enum RaceError {
    /// The track geometry is invalid.
    #[error(transparent)]
    Track(#[from] TrackError),
    /// The terrain cannot be laid out.
    #[error(transparent)]
    Terrain(#[from] TerrainError),
    /// A logged transition broke the dataset contract (a simulator bug if it happens).
    #[error("logging: {0}")]
    Data(#[from] DataError),
}
