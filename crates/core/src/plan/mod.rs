//! Planner (docs/design.md §4): supporting states, the chain and collocation evaluations, policy
//! iteration, pessimism, rewards, queries.

mod chain;
pub mod error;
pub mod frames;
pub mod index;
pub mod kernel;
pub mod locate;
pub mod pessimism;
pub mod policy;
pub mod policy_iteration;
pub mod problem;
pub mod reward;
pub mod settings;
pub mod simd;
pub mod sparse;
pub mod support;
pub mod system;
mod transition;

pub use chain::ChainDiagnostics;
pub use error::{PlanError, PolicyDecodeError, QueryError, MAX_QUERY_MAGNITUDE};
pub use frames::body_to_world;
pub use kernel::{ArdRbf, ValueDerivatives};
pub use pessimism::PairStatus;
pub use policy::{ActionAnswer, Policy};
pub use policy_iteration::{
    IterationReport, PlanOutcome, PolicyIteration, StepScale, Termination, ValueBounds,
    BOUND_SLACK, MIN_STEP,
};
pub use problem::PlanProblem;
pub use reward::{GoalReward, GoalShape, RewardSpec};
pub use settings::{
    ChainSettings, ChainSolver, Evaluation, Pessimism, PessimismKind, PlannerSettings,
    PlannerSettingsError, SupportLayout, SupportSpec, ValidPlannerSettings,
};
pub use support::{data_supporting_states, derive_lengthscales, supporting_states};
