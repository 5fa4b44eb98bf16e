//! Planner settings with the defaults of docs/design.md §4, validated linfa-style:
//! `PlannerSettings::validate` turns the unchecked, deserialisable form into
//! [`ValidPlannerSettings`], the only form the planner accepts. One error variant per rule.
use super::kernel::{tail_radius, KERNEL_TAIL};
use super::reward::RewardSpec;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// How supporting states are laid out (§4.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum SupportLayout {
    /// A tensor grid inside the bounds: `shape` points per dimension, or ⌊n^{1/d}⌋ each.
    #[default]
    Grid,
    /// The first `n` points of the Halton sequence (bases 2, 3, 5, …).
    Halton,
    /// The cells of a grid that hold logged states, dilated by `data_margin` cells: supporting
    /// states where the robot drives (§4.1), at most `n` of them.
    Data,
}

/// Where and how many supporting states (§4.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct SupportSpec {
    /// Grid, Halton or data.
    pub layout: SupportLayout,
    /// Target number of supporting states (reference scale: 4096).
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub n: usize,
    /// Grid and data layouts: points per dimension of the grid (overrides `n`).
    #[serde(default, deserialize_with = "crate::json_int::option_vec_usize")]
    pub shape: Option<Vec<usize>>,
    /// Explicit bounds per state dimension; `None` = data bounds widened by `margin`.
    #[cfg_attr(feature = "openapi", schema(schema_with = bounds_schema))]
    pub bounds: Option<Vec<[f64; 2]>>,
    /// Fraction of the data range added on each side (default 0.25, §4.1).
    pub margin: f64,
    /// Data layout only: cells added around every occupied cell, per side (default 2).
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub data_margin: usize,
}

/// `[[lo, hi], ...]` or null: the pairs are arrays of exactly two numbers.
#[cfg(feature = "openapi")]
fn bounds_schema() -> utoipa::openapi::schema::Array {
    use utoipa::openapi::schema::SchemaType;
    use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, Type};
    let pair = ArrayBuilder::new()
        .items(ObjectBuilder::new().schema_type(Type::Number))
        .min_items(Some(2))
        .max_items(Some(2));
    ArrayBuilder::new()
        .schema_type(SchemaType::from_iter([Type::Array, Type::Null]))
        .items(pair)
        .build()
}

impl Default for SupportSpec {
    fn default() -> Self {
        Self {
            layout: SupportLayout::Grid,
            n: 4096,
            shape: None,
            bounds: None,
            margin: 0.25,
            data_margin: 2,
        }
    }
}

impl SupportSpec {
    /// How many supporting states these settings ask for: the product of `shape` when a grid
    /// or data layout gives one, else `n`. The data layout keeps only the occupied part of its
    /// grid, so this bounds what a plan builds.
    pub fn requested_states(&self) -> usize {
        match (&self.shape, self.layout) {
            (Some(shape), SupportLayout::Grid | SupportLayout::Data) => {
                shape.iter().fold(1usize, |p, &m| p.saturating_mul(m))
            }
            _ => self.n,
        }
    }
}

/// The kind of pessimism; only the paper's MOReL variant exists (§4.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PessimismKind {
    /// MOReL-style HALT: unknown pairs lead to an absorbing state of value `−κ/(1−γ)`.
    #[default]
    Morel,
}

/// MOReL-style pessimism (§4.5). `epsilon` and `n_min` define `unknown` and are applied by the
/// estimator (its `unknown_epsilon`/`unknown_n_min`); the planner reads the resulting
/// `Diagnostics::unknown` flags and uses `kappa`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Pessimism {
    /// Always `morel`.
    #[serde(default)]
    pub kind: PessimismKind,
    /// Radius of the ε-ball in scaled u-space; `None` = one support spacing in those units,
    /// the diagonal `‖h_k / scale_k‖` over the state dimensions of the metric (§4.5).
    #[serde(default)]
    pub epsilon: Option<f64>,
    /// Minimum count of transitions with action a inside the ball.
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub n_min: usize,
    /// HALT penalty per step; `V_halt = −κ/(1−γ)`.
    pub kappa: f64,
}

impl Pessimism {
    /// `V_halt = −κ/(1−γ)` (§4.5).
    pub fn v_halt(&self, gamma: f64) -> f64 {
        -self.kappa / (1.0 - gamma)
    }
}

/// How the planner treats a DR fallback pair: no neighbour in N(u) took the action, so μ and
/// σ are the outcome-model term alone (`fallback` in the diagnostics; docs/design.md §3.4, §4.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum NoOverlap {
    /// Planned with like any defined pair.
    Defined,
    /// Flagged unknown: under pessimism it takes the HALT score; without pessimism there is no
    /// HALT to send it to, and it is excluded.
    #[default]
    Unknown,
    /// Never chosen, with or without pessimism.
    Excluded,
}

/// How a policy is evaluated (§4.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Evaluation {
    /// The monotone moment-matched semi-Lagrangian Markov chain (§4.8): every evaluation lies
    /// within the attainable values and policy iteration terminates.
    #[default]
    Chain,
    /// The paper's kernel collocation (§4.3): accurate for smooth fixed policies, no maximum
    /// principle.
    Collocation,
}

/// The sparse solver of the chain's `(I − γ^k P_π) V = b` (§4.8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ChainSolver {
    /// BiCGSTAB preconditioned with ILU(0), warm-started from the last evaluation.
    #[default]
    Bicgstab,
    /// Gauss–Seidel sweeps, warm-started.
    GaussSeidel,
    /// faer's sparse LU (exact up to rounding; refactored every evaluation).
    SparseLu,
}

/// Settings of the chain evaluation (§4.8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct ChainSettings {
    /// Largest number of control steps an action is held for in one transition (k_max).
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub max_hold: usize,
    /// Value of the absorbing "out" column a transition leaving the support goes to;
    /// `None` = the lowest attainable value, so that leaving is never a free exit.
    pub out_value: Option<f64>,
    /// Value of the absorbing "failure" column that a transition's failure probability goes to
    /// when the dataset marks failures (docs/design.md §3.6, §4.8); `None` = the out value.
    pub failure_value: Option<f64>,
    /// Support spacing per state dimension (the unit of the hold rule and of scattered
    /// interpolation); `None` = the lattice spacing, or the box rule for scattered states.
    pub spacing: Option<Vec<f64>>,
    /// Per state dimension: whether a point beyond the support's bounding box on that
    /// dimension is projected back onto the box (a reflecting face, docs/design.md §4.8) instead
    /// of leaving to the out column. For faces the system cannot cross, such as a speed at
    /// rest; empty = every face absorbs.
    pub clamp: Vec<bool>,
    /// The sparse solver.
    pub solver: ChainSolver,
    /// Relative residual at which the iterative solvers stop.
    pub solver_tolerance: f64,
    /// Iteration cap of the iterative solvers.
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub solver_max_iterations: usize,
}

impl Default for ChainSettings {
    fn default() -> Self {
        Self {
            max_hold: 8,
            out_value: None,
            failure_value: None,
            spacing: None,
            clamp: Vec::new(),
            solver: ChainSolver::default(),
            solver_tolerance: 1e-12,
            solver_max_iterations: 2000,
        }
    }
}

/// Everything the planner needs besides the problem itself (§4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct PlannerSettings {
    /// Chain (default) or collocation (§4.3, §4.8).
    pub evaluation: Evaluation,
    /// Settings of the chain evaluation.
    pub chain: ChainSettings,
    /// Supporting-state layout (§4.1).
    pub support: SupportSpec,
    /// Collocation: ARD lengthscales per state dimension; `None` = `LENGTHSCALE_PER_SPACING` ×
    /// the mean spacing of the supporting states per dimension (see `support::derive_lengthscales`).
    pub lengthscales: Option<Vec<f64>>,
    /// Collocation: ridge λ of `λI + K` (§4.3). Default 1e-3: at the default lengthscale (2.5
    /// spacings) the Gram matrix is so ill-conditioned in 2-D and 3-D that λ = 1e-6 lets policy
    /// iteration oscillate on estimated moments; 1e-3 keeps it stable.
    pub lambda: f64,
    /// Discount γ in (0, 1), per control step.
    pub gamma: f64,
    /// Policy-iteration cap (default 50, §4.4).
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub max_iterations: usize,
    /// Relative improvement tolerance of policy iteration (§4.4): a state keeps its current
    /// action unless another one raises Q by more than this fraction of |Q|. Guards against
    /// cycling between actions tied up to rounding; 0 = switch on any strict gain.
    pub improvement_tolerance: f64,
    /// The reward (§4.6).
    pub reward: RewardSpec,
    /// Optional MOReL pessimism (§4.5).
    pub pessimism: Option<Pessimism>,
    /// DR fallback pairs: defined, unknown (default) or excluded (§4.5).
    pub no_overlap: NoOverlap,
    /// Collocation: kernel sums for ∇v, ∇²v are truncated at this many lengthscales (§4.7).
    /// Default `tail_radius(KERNEL_TAIL)` ≈ 6.07: the dropped terms are below 1e-8 of the peak.
    pub truncation: f64,
    /// Number of nearest supporting states a query interpolates moments from (§4.7).
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub interpolation_neighbours: usize,
    /// Collocation: a query farther than this many lengthscales from every supporting state is
    /// out of support.
    pub out_of_support_radius: f64,
    /// Feature scales for the u-space distance of the interpolation; `None` = the standard
    /// deviation of the supporting states' features (1 where constant).
    pub feature_scales: Option<Vec<f64>>,
    /// Largest accepted normwise backward error of each solve.
    pub residual_tolerance: f64,
    /// Threads of the planner's compute pool; 0 = one per core.
    #[serde(deserialize_with = "crate::json_int::usize")]
    pub threads: usize,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        Self {
            evaluation: Evaluation::default(),
            chain: ChainSettings::default(),
            support: SupportSpec::default(),
            lengthscales: None,
            lambda: 1e-3,
            gamma: 0.9,
            max_iterations: 50,
            improvement_tolerance: 1e-12,
            reward: RewardSpec::Logged {},
            pessimism: None,
            no_overlap: NoOverlap::default(),
            truncation: tail_radius(KERNEL_TAIL),
            interpolation_neighbours: 8,
            out_of_support_radius: 3.0,
            feature_scales: None,
            residual_tolerance: 1e-8,
            threads: 0,
        }
    }
}

/// Largest accepted `support.n` (and product of `support.shape`).
pub const MAX_SUPPORT: usize = 1 << 20;

/// Largest accepted `chain.max_hold`.
pub const MAX_HOLD: usize = 256;

/// Largest accepted `threads`: a pool is spawned per plan, so an unbounded count is a way to
/// exhaust the server's threads from a job spec.
pub const MAX_THREADS: usize = 256;

/// A planner setting that breaks a rule; one variant per rule.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlannerSettingsError {
    /// `support.n` must lie in 1..=MAX_SUPPORT.
    #[error("planner settings: `support.n` must lie in 1..={max}, got {got}")]
    SupportCount {
        /// The value given.
        got: usize,
        /// The cap.
        max: usize,
    },
    /// A grid of `support.n` states has fewer than 2 per dimension (⌊n^{1/d}⌋ < 2).
    #[error(
        "planner settings: a grid of `support.n` = {n} states has fewer than 2 per dimension in \
         {dims} dimensions; give n ≥ {min} or `support.shape`"
    )]
    GridTooSparse {
        /// The count given.
        n: usize,
        /// State dimensions.
        dims: usize,
        /// The smallest n that gives 2 per dimension (2^d).
        min: usize,
    },
    /// `support.shape` entries must be at least 2 and their product at most MAX_SUPPORT.
    #[error("planner settings: `support.shape` needs every entry >= 2 and a product <= {max}, got {got:?}")]
    SupportShape {
        /// The shape given.
        got: Vec<usize>,
        /// The cap on the product.
        max: usize,
    },
    /// `support.shape` is for the grid and data layouts only.
    #[error("planner settings: `support.shape` applies to `layout: grid` or `data` only")]
    ShapeWithHalton,
    /// `support.margin` must be finite and ≥ 0.
    #[error("planner settings: `support.margin` must be finite and >= 0, got {0}")]
    SupportMargin(f64),
    /// `support.data_margin` must be at most 16 cells.
    #[error("planner settings: `support.data_margin` must be at most 16 cells, got {0}")]
    DataMargin(usize),
    /// A lengthscale is not finite and > 0.
    #[error("planner settings: `lengthscales[{index}]` must be finite and > 0, got {value}")]
    Lengthscale {
        /// Position in the list.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// `lambda` must be finite and ≥ 0.
    #[error("planner settings: `lambda` must be finite and >= 0, got {0}")]
    Lambda(f64),
    /// `gamma` must lie in (0, 1).
    #[error("planner settings: `gamma` must lie in (0, 1), got {0}")]
    Gamma(f64),
    /// `improvement_tolerance` must be finite and ≥ 0.
    #[error("planner settings: `improvement_tolerance` must be finite and >= 0, got {0}")]
    ImprovementTolerance(f64),
    /// `max_iterations` must be at least 1.
    #[error("planner settings: `max_iterations` must be at least 1")]
    MaxIterationsZero,
    /// `truncation` must be finite and > 0.
    #[error("planner settings: `truncation` must be finite and > 0, got {0}")]
    Truncation(f64),
    /// `interpolation_neighbours` must be at least 1.
    #[error("planner settings: `interpolation_neighbours` must be at least 1")]
    InterpolationNeighboursZero,
    /// `out_of_support_radius` must be finite and > 0.
    #[error("planner settings: `out_of_support_radius` must be finite and > 0, got {0}")]
    OutOfSupportRadius(f64),
    /// A feature scale is not finite and > 0.
    #[error("planner settings: `feature_scales[{index}]` must be finite and > 0, got {value}")]
    FeatureScale {
        /// Position in the list.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// `residual_tolerance` must be finite and > 0.
    #[error("planner settings: `residual_tolerance` must be finite and > 0, got {0}")]
    ResidualTolerance(f64),
    /// `pessimism.epsilon` must be finite and > 0.
    #[error("planner settings: `pessimism.epsilon` must be finite and > 0, got {0}")]
    PessimismEpsilon(f64),
    /// `pessimism.n_min` must be at least 1.
    #[error("planner settings: `pessimism.n_min` must be at least 1")]
    PessimismCountZero,
    /// `pessimism.kappa` must be finite.
    #[error("planner settings: `pessimism.kappa` must be finite, got {0}")]
    PessimismKappa(f64),
    /// `threads` must be at most [`MAX_THREADS`].
    #[error("planner settings: `threads` must be at most {max} (0 = one per core), got {got}")]
    Threads {
        /// The count given.
        got: usize,
        /// The cap.
        max: usize,
    },
    /// `chain.max_hold` must lie in 1..=MAX_HOLD.
    #[error("planner settings: `chain.max_hold` must lie in 1..={max}, got {got}")]
    MaxHold {
        /// The value given.
        got: usize,
        /// The cap.
        max: usize,
    },
    /// `chain.out_value` must be finite.
    #[error("planner settings: `chain.out_value` must be finite, got {0}")]
    OutValue(f64),
    /// `chain.failure_value` must be finite.
    #[error("planner settings: `chain.failure_value` must be finite, got {0}")]
    FailureValue(f64),
    /// A chain spacing is not finite and > 0.
    #[error("planner settings: `chain.spacing[{index}]` must be finite and > 0, got {value}")]
    Spacing {
        /// Position in the list.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// `chain.solver_tolerance` must lie in (0, 1).
    #[error("planner settings: `chain.solver_tolerance` must lie in (0, 1), got {0}")]
    SolverTolerance(f64),
    /// `chain.solver_max_iterations` must be at least 1.
    #[error("planner settings: `chain.solver_max_iterations` must be at least 1")]
    SolverIterationsZero,
    /// The reward spec is invalid on its own.
    #[error("planner settings: reward: {0}")]
    Reward(String),
}

/// Settings that passed every rule; the only form [`super::PolicyIteration`] accepts.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidPlannerSettings {
    raw: PlannerSettings,
}

impl std::ops::Deref for ValidPlannerSettings {
    type Target = PlannerSettings;
    fn deref(&self) -> &PlannerSettings {
        &self.raw
    }
}

impl ValidPlannerSettings {
    /// The settings as given.
    pub fn settings(&self) -> &PlannerSettings {
        &self.raw
    }
}

fn positive_list(
    list: &Option<Vec<f64>>,
    err: impl Fn(usize, f64) -> PlannerSettingsError,
) -> Result<(), PlannerSettingsError> {
    for (index, &value) in list.iter().flatten().enumerate() {
        if !(value.is_finite() && value > 0.0) {
            return Err(err(index, value));
        }
    }
    Ok(())
}

impl PlannerSettings {
    /// Check every rule a setting alone can break; shapes against a problem are checked there.
    pub fn validate(&self) -> Result<ValidPlannerSettings, PlannerSettingsError> {
        use PlannerSettingsError as E;
        let s = &self.support;
        if s.n == 0 || s.n > MAX_SUPPORT {
            return Err(E::SupportCount {
                got: s.n,
                max: MAX_SUPPORT,
            });
        }
        if let Some(shape) = &s.shape {
            if s.layout == SupportLayout::Halton {
                return Err(E::ShapeWithHalton);
            }
            let product = shape
                .iter()
                .try_fold(1usize, |p, &m| p.checked_mul(m))
                .unwrap_or(usize::MAX);
            if shape.is_empty() || shape.iter().any(|&m| m < 2) || product > MAX_SUPPORT {
                return Err(E::SupportShape {
                    got: shape.clone(),
                    max: MAX_SUPPORT,
                });
            }
        }
        if !(s.margin.is_finite() && s.margin >= 0.0) {
            return Err(E::SupportMargin(s.margin));
        }
        if s.data_margin > 16 {
            return Err(E::DataMargin(s.data_margin));
        }
        positive_list(&self.lengthscales, |index, value| E::Lengthscale {
            index,
            value,
        })?;
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return Err(E::Lambda(self.lambda));
        }
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return Err(E::Gamma(self.gamma));
        }
        if !(self.improvement_tolerance.is_finite() && self.improvement_tolerance >= 0.0) {
            return Err(E::ImprovementTolerance(self.improvement_tolerance));
        }
        if self.max_iterations == 0 {
            return Err(E::MaxIterationsZero);
        }
        if !(self.truncation.is_finite() && self.truncation > 0.0) {
            return Err(E::Truncation(self.truncation));
        }
        if self.interpolation_neighbours == 0 {
            return Err(E::InterpolationNeighboursZero);
        }
        if !(self.out_of_support_radius.is_finite() && self.out_of_support_radius > 0.0) {
            return Err(E::OutOfSupportRadius(self.out_of_support_radius));
        }
        positive_list(&self.feature_scales, |index, value| E::FeatureScale {
            index,
            value,
        })?;
        if !(self.residual_tolerance.is_finite() && self.residual_tolerance > 0.0) {
            return Err(E::ResidualTolerance(self.residual_tolerance));
        }
        if let Some(p) = &self.pessimism {
            if let Some(eps) = p.epsilon.filter(|e| !(e.is_finite() && *e > 0.0)) {
                return Err(E::PessimismEpsilon(eps));
            }
            if p.n_min == 0 {
                return Err(E::PessimismCountZero);
            }
            if !p.kappa.is_finite() {
                return Err(E::PessimismKappa(p.kappa));
            }
        }
        let c = &self.chain;
        if self.threads > MAX_THREADS {
            return Err(E::Threads {
                got: self.threads,
                max: MAX_THREADS,
            });
        }
        if c.max_hold == 0 || c.max_hold > MAX_HOLD {
            return Err(E::MaxHold {
                got: c.max_hold,
                max: MAX_HOLD,
            });
        }
        if let Some(v) = c.out_value {
            if !v.is_finite() {
                return Err(E::OutValue(v));
            }
        }
        if let Some(v) = c.failure_value {
            if !v.is_finite() {
                return Err(E::FailureValue(v));
            }
        }
        positive_list(&c.spacing, |index, value| E::Spacing { index, value })?;
        if !(c.solver_tolerance > 0.0 && c.solver_tolerance < 1.0) {
            return Err(E::SolverTolerance(c.solver_tolerance));
        }
        if c.solver_max_iterations == 0 {
            return Err(E::SolverIterationsZero);
        }
        self.reward.validate().map_err(|e| match e {
            super::error::PlanError::Reward(reason) => E::Reward(reason),
            other => E::Reward(other.to_string()),
        })?;
        Ok(ValidPlannerSettings { raw: self.clone() })
    }
}
