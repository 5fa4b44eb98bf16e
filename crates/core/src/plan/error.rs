//! Typed failures of the planner: building a plan, querying a policy, decoding a stored policy.
use crate::points::PointError;
use thiserror::Error;

/// A plan that could not be built or solved (docs/design.md §4).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlanError {
    /// A setting breaks a rule (one variant per rule).
    #[error(transparent)]
    Settings(#[from] super::settings::PlannerSettingsError),
    /// The problem's arrays disagree in shape; `field` names the array.
    #[error("plan problem: `{field}` has length {got}, expected {expected}")]
    ShapeMismatch {
        /// The offending array.
        field: &'static str,
        /// The length required by the other inputs.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A value that must be finite is not.
    #[error("plan problem: `{field}` has a non-finite value at index {index}")]
    NonFinite {
        /// The offending array.
        field: &'static str,
        /// Flat index of the value.
        index: usize,
    },
    /// A bound has `lo >= hi` (explicit) or zero width (from data) in dimension `dim`.
    #[error("support bounds: dimension {dim} is degenerate ([{lo}, {hi}])")]
    DegenerateBounds {
        /// State dimension index.
        dim: usize,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// The state dimension is outside what the planner's kernels are compiled for.
    #[error("planner supports 1..={max} state dimensions, got {got}")]
    UnsupportedDimension {
        /// The largest supported dimension.
        max: usize,
        /// The dimension given.
        got: usize,
    },
    /// The schema declares body-frame moments but no pose to rotate them with (§3.1).
    #[error("moments are in body frame but the problem declares no pose")]
    BodyFrameWithoutPose,
    /// No action at this supporting state has defined moments and reward, and pessimism is off.
    #[error("supporting state {state}: no action has defined moments and reward (enable pessimism to HALT there)")]
    NoAvailableAction {
        /// Supporting-state index.
        state: usize,
    },
    /// The reward expression or spec is invalid.
    #[error("reward: {0}")]
    Reward(String),
    /// The reward evaluated to a non-finite or non-numeric value.
    #[error("reward at supporting state {state}, action {action}: {reason}")]
    RewardValue {
        /// Supporting-state index.
        state: usize,
        /// Action index.
        action: usize,
        /// What went wrong.
        reason: String,
    },
    /// A pivot of the LU is zero, non-finite or negligible: B is numerically singular.
    #[error("iteration {iteration}: B is singular (pivot {pivot} = {value:e})")]
    SingularSystem {
        /// 1-based policy-iteration number.
        iteration: usize,
        /// Index of the offending pivot.
        pivot: usize,
        /// Its value.
        value: f64,
    },
    /// The supporting states cannot carry the chain's interpolation (e.g. a degenerate spacing).
    #[error("supporting states: {0}")]
    Support(String),
    /// The data layout needs logged states and got none.
    #[error("support layout `data` needs the logged states, and none were given")]
    NoDataForSupport,
    /// A known pair's failure probability is not in [0, 1] (docs/design.md §3.6).
    #[error("plan problem: `failure[{index}]` = {value} is not a probability in [0, 1]")]
    FailureProbability {
        /// Flat index N × A of the pair.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// Failure probabilities need the chain evaluation (docs/design.md §4.8).
    #[error(
        "evaluation `collocation` does not model failure transitions, and the data marks \
         some; plan with `evaluation: \"chain\"`"
    )]
    FailureNeedsChain,
    /// A planned policy could not be assembled into its stored form.
    #[error("policy: {0}")]
    PolicyBuild(String),
    /// The solve's normwise backward error `‖Bα − r‖∞ / (‖B‖∞‖α‖∞ + ‖r‖∞)` exceeds the tolerance.
    #[error("iteration {iteration}: solve inaccurate, backward error {backward_error:e} > {tolerance:e}")]
    InaccurateSolve {
        /// 1-based policy-iteration number.
        iteration: usize,
        /// The measured backward error (NaN when α is not finite).
        backward_error: f64,
        /// The tolerance from the settings.
        tolerance: f64,
    },
}

/// A query `Policy::action(state, feature)` that cannot be answered (§4.7).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum QueryError {
    /// The state or the feature is not a valid query point (docs/design.md §2): a wrong length,
    /// a non-finite value, or one beyond [`MAX_QUERY_MAGNITUDE`](crate::MAX_QUERY_MAGNITUDE).
    #[error(transparent)]
    Point(#[from] PointError),
    /// No action is available at this state (no defined moments nearby, pessimism off).
    #[error("no action has defined moments near this state")]
    NoAvailableAction,
    /// The answer at this state came out NaN or infinite (docs/design.md §4.7).
    #[error("the {what} at this state is not finite")]
    NonFiniteAnswer {
        /// `value` or `q_value`.
        what: &'static str,
    },
    /// The reward expression failed at this state.
    #[error("reward for action {action}: {reason}")]
    Reward {
        /// Action index.
        action: usize,
        /// What went wrong.
        reason: String,
    },
}

/// Stored policy bytes that cannot be decoded.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PolicyDecodeError {
    /// The bytes do not start with the policy magic.
    #[error("not a causalnav policy (bad magic)")]
    BadMagic,
    /// The format version is not one this build reads.
    #[error("policy format version {0} is not supported")]
    UnsupportedVersion(u16),
    /// postcard rejected the body.
    #[error("policy body: {0}")]
    Body(String),
    /// The body decoded but is inconsistent.
    #[error("policy is inconsistent: {0}")]
    Invalid(String),
}
