//! The race-track experiment (paper §V "Proof-of-Concept"; docs/design.md §6): an elliptical track with
//! ice, pebble and concrete patches, a friction-limited vehicle, safety-biased logging, and the
//! comparison of Regression, IPW, DR and the randomised-data planner.

pub(crate) mod actions;
pub(crate) mod env;
pub mod experiment;
pub(crate) mod report;
pub(crate) mod safety;
pub(crate) mod terrain;
pub(crate) mod track;
pub(crate) mod vehicle;

pub use actions::{ActionGrid, Command};
pub use env::{
    collect, run_trial, CollectionPlan, Controller, Driver, EnvStep, EpsilonGreedy, Greedy,
    RaceEnv, StartSpread, TrialMetrics, UniformDriver,
};
pub use report::Method;
pub use safety::SafetyController;
pub use terrain::{Surface, Terrain, TerrainError, MU_CONCRETE, MU_ICE, MU_PEBBLES};
pub use track::{EllipseTrack, TrackError, TrackPoint};
pub use vehicle::{StepOutcome, VehicleParams};

use causalnav_core::estimate::{DataError, EstimateError, SettingsError};
use causalnav_core::plan::{PlanError, QueryError};
use std::path::{Path, PathBuf};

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
    /// The estimator settings do not fit the race schema.
    #[error("estimator settings: {0}")]
    Settings(#[from] SettingsError),
    /// Moment estimation failed.
    #[error("estimation: {0}")]
    Estimate(#[from] EstimateError),
    /// Planning failed.
    #[error("planning: {0}")]
    Plan(#[from] PlanError),
    /// A policy query failed during a trial or logging.
    #[error("policy query: {0}")]
    Query(#[from] QueryError),
    /// Writing an output file failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// `causalnav experiment race-track [--quick] [--seed S] [--out DIR] [--evaluation E]`: run,
/// print the table and the written files. `evaluation` picks the planner's evaluation and its
/// discount ([`experiment::RaceSettings::with_evaluation`]).
pub fn race_track_command(
    quick: bool,
    seed: u64,
    out: &Path,
    evaluation: causalnav_core::plan::Evaluation,
) -> Result<experiment::RaceOutcome, RaceError> {
    let settings = if quick {
        experiment::RaceSettings::quick(seed)
    } else {
        experiment::RaceSettings::full(seed)
    }
    .with_evaluation(evaluation);
    let outcome = experiment::run(&settings, out)?;
    println!("{}", outcome.table);
    for f in &outcome.files {
        println!("wrote {}", f.display());
    }
    Ok(outcome)
}
