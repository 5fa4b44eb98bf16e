//! Planner (DESIGN §4): kernel, linear system, policy iteration, pessimism, rewards, queries.

pub mod error;
pub mod frames;
pub mod index;
pub mod kernel;
pub mod pessimism;
pub mod policy;
pub mod policy_iteration;
pub mod problem;
pub mod reward;
pub mod settings;
pub mod simd;
pub mod support;
pub mod system;

pub use error::{PlanError, PolicyDecodeError, QueryError};
pub use frames::body_to_world;
pub use kernel::{ArdRbf, ValueDerivatives};
pub use pessimism::PairStatus;
pub use policy::{ActionAnswer, Policy};
pub use policy_iteration::{
    IterationReport, PlanOutcome, PolicyIteration, StepScale, Termination, ValueBounds,
    BOUND_SLACK, MIN_STEP,
};
pub use problem::PlanProblem;
pub use reward::{GoalReward, RewardSpec};
pub use settings::{Pessimism, PessimismKind, PlannerSettings, SupportLayout, SupportSpec};
pub use support::{derive_lengthscales, supporting_states};
