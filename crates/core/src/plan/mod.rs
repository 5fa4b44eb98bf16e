//! Planner (docs/design.md §4): supporting states, the chain and collocation evaluations, policy
//! iteration, pessimism, rewards, queries.

pub(crate) mod chain;
pub(crate) mod error;
pub(crate) mod frames;
pub(crate) mod index;
pub(crate) mod kernel;
pub(crate) mod locate;
pub(crate) mod pessimism;
pub(crate) mod policy;
pub(crate) mod policy_iteration;
pub(crate) mod problem;
pub(crate) mod query_sum;
pub(crate) mod reward;
pub(crate) mod settings;
pub(crate) mod simd;
pub(crate) mod sparse;
pub(crate) mod support;
pub(crate) mod system;
pub(crate) mod transition;

pub use chain::ChainDiagnostics;
pub use error::{PlanError, PolicyDecodeError, QueryError};
pub use frames::body_to_world;
pub use kernel::{wrap_angle, ArdRbf, ValueDerivatives};
pub use locate::support_spacing;
pub use pessimism::PairStatus;
pub use policy::{ActionAnswer, Policy};
pub use policy_iteration::{
    IterationReport, PlanOutcome, PolicyIteration, StepScale, Termination, ValueBounds,
    BOUND_SLACK, MIN_STEP,
};
pub use problem::PlanProblem;
pub use reward::{CompiledReward, GoalReward, GoalShape, RewardSpec};
pub use settings::{
    ChainSettings, ChainSolver, Evaluation, NoOverlap, Pessimism, PessimismKind, PlannerSettings,
    PlannerSettingsError, SupportLayout, SupportSpec, ValidPlannerSettings, MAX_SUPPORT,
};
pub use support::{data_supporting_states, derive_lengthscales, support_bounds, supporting_states};
