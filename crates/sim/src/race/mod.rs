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
pub use report::{Comparison, Method, PropensityModel, Verdict};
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
    /// A command-line option is out of range.
    #[error("option {option}: {reason}")]
    Option {
        /// The option.
        option: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// Writing an output file failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Which preset `causalnav experiment race-track` starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RacePreset {
    /// The paper's run: one terrain per ice level, 50 trials × 20000 steps.
    Full,
    /// Its CI-sized version.
    Quick,
    /// The overlap study: p_veto × propensity models × five terrains per ice level.
    Study,
    /// Its CI-sized version.
    StudyQuick,
}

/// The options of `causalnav experiment race-track` beyond the preset.
#[derive(Debug, Clone, PartialEq)]
pub struct RaceOptions {
    /// Master seed.
    pub seed: u64,
    /// The planner's evaluation and its discount ([`experiment::RaceSettings::with_evaluation`]).
    pub evaluation: causalnav_core::plan::Evaluation,
    /// Veto probabilities, each in [0, 1] (default: the preset's).
    pub p_veto: Option<Vec<f64>>,
    /// Propensity models for IPW and DR (default: the preset's).
    pub propensity: Option<Vec<PropensityModel>>,
    /// Terrain layouts per ice level, at least 1 (default: the preset's).
    pub terrains: Option<usize>,
}

/// The settings a preset and options describe, checked.
pub fn race_settings(
    preset: RacePreset,
    options: &RaceOptions,
) -> Result<experiment::RaceSettings, RaceError> {
    use experiment::RaceSettings;
    let seed = options.seed;
    let mut s = match preset {
        RacePreset::Full => RaceSettings::full(seed),
        RacePreset::Quick => RaceSettings::quick(seed),
        RacePreset::Study => RaceSettings::study(seed),
        RacePreset::StudyQuick => RaceSettings::study_quick(seed),
    }
    .with_evaluation(options.evaluation);
    if let Some(p) = &options.p_veto {
        if p.is_empty() || p.iter().any(|v| !(0.0..=1.0).contains(v)) {
            return Err(RaceError::Option {
                option: "--p-veto",
                reason: format!("each value must lie in [0, 1], got {p:?}"),
            });
        }
        s.p_veto = p.clone();
    }
    if let Some(m) = &options.propensity {
        if m.is_empty() {
            return Err(RaceError::Option {
                option: "--propensity",
                reason: "name at least one model".into(),
            });
        }
        s.propensity_models = m.clone();
    }
    if let Some(t) = options.terrains {
        if t == 0 {
            return Err(RaceError::Option {
                option: "--terrains",
                reason: "at least one terrain per ice level".into(),
            });
        }
        s.replicates = t;
    }
    Ok(s)
}

/// `causalnav experiment race-track [--quick | --study [--quick]] [--seed S] [--out DIR]
/// [--evaluation E] [--p-veto …] [--propensity …] [--terrains N]`: run, print the table and
/// the written files.
pub fn race_track_command(
    preset: RacePreset,
    options: &RaceOptions,
    out: &Path,
) -> Result<experiment::RaceOutcome, RaceError> {
    let settings = race_settings(preset, options)?;
    let started = std::time::Instant::now();
    let outcome = experiment::run(&settings, out)?;
    println!("{}", outcome.table);
    for f in &outcome.files {
        println!("wrote {}", f.display());
    }
    println!("wall time {:.1} s", started.elapsed().as_secs_f64());
    Ok(outcome)
}
