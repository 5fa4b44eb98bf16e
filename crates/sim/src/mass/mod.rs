//! The physics-engine experiment (the paper's Table I): a rapier3d car whose chassis mass is the
//! feature, biased operator logs, eight offline methods and the normalised score (docs/design.md §6).

pub(crate) mod baselines;
pub(crate) mod behaviour;
pub(crate) mod course;
pub mod experiment;
pub(crate) mod planning;
pub(crate) mod report;
pub(crate) mod vehicle;

pub use baselines::{BaselineError, BehaviourCloning, CloningSettings, FittedQ, FittedQSettings};
pub use behaviour::{
    log_operator, log_randomised, stream_rng, BehaviourPolicy, LogError, OperatorSettings, World,
};
pub use course::{ActionGrid, RingCourse, RingEnv, StepOutcome, TrackState};
pub use report::{mean_ci95, Method, ScoreTable, TrialRecord, PAPER_TABLE};
pub use vehicle::{ActionNoise, Command, PlanarState, Vehicle, VehicleError, VehicleParams};
