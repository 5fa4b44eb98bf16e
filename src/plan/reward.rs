//! Rewards of kind `goal`, `expression` and `logged` (§4.6).
use super::error::PlanError;
use super::kernel::wrap_angle;
use evalexpr::{
    build_operator_tree, Context, DefaultNumericTypes, EvalexprError, EvalexprResult, Node, Value,
};
use serde::{Deserialize, Serialize};

/// A goal: an axis-aligned box `|s_d − center_d| ≤ tolerance_d` in the named dimensions (angle
/// dimensions compare wrapped), `arrival` on reaching it (a Dirichlet row), `step_cost` elsewhere.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalReward {
    /// Names of the state dimensions the region is defined in.
    pub dims: Vec<String>,
    /// Centre of the region, one per `dims`.
    pub center: Vec<f64>,
    /// Half-widths of the region, one per `dims`.
    pub tolerance: Vec<f64>,
    /// Value of reaching the goal (the goal states' Dirichlet value).
    pub arrival: f64,
    /// Cost per step outside the goal; the reward there is `−step_cost`.
    pub step_cost: f64,
}

/// The reward a job states (§4.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RewardSpec {
    /// A target region; see [`GoalReward`].
    Goal(GoalReward),
    /// A formula over the state, feature and action-parameter names (evalexpr syntax).
    Expression {
        /// The formula, e.g. `-(x*x + y*y) - 0.1*v*v`.
        expr: String,
    },
    /// `PlanProblem::logged_reward`, estimated from the logged `r` like μ; NaN = undefined.
    #[default]
    Logged,
}

impl RewardSpec {
    /// Checks that need no problem: non-empty formula, consistent goal lengths.
    pub fn validate(&self) -> Result<(), PlanError> {
        match self {
            RewardSpec::Goal(g) => {
                if g.dims.is_empty() || g.center.len() != g.dims.len() || g.tolerance.len() != g.dims.len() {
                    return Err(PlanError::Reward(
                        "goal: `dims`, `center` and `tolerance` must be non-empty and of equal length".into(),
                    ));
                }
                if g.center.iter().chain(&g.tolerance).any(|v| !v.is_finite())
                    || g.tolerance.iter().any(|t| *t <= 0.0)
                {
                    return Err(PlanError::Reward(
                        "goal: `center` must be finite and `tolerance` finite and > 0".into(),
                    ));
                }
                if !(g.arrival.is_finite() && g.step_cost.is_finite()) {
                    return Err(PlanError::Reward("goal: `arrival` and `step_cost` must be finite".into()));
                }
                Ok(())
            }
            RewardSpec::Expression { expr } => {
                if expr.trim().is_empty() {
                    return Err(PlanError::Reward("expression: `expr` is empty".into()));
                }
                Ok(())
            }
            RewardSpec::Logged => Ok(()),
        }
    }
}

/// The variables an expression sees, in order: state names, feature names, action params.
/// Lookup is a scan of a handful of names, cheaper than hashing for evaluations N×|A| times.
struct Variables<'a> {
    names: &'a [String],
    values: Vec<Value<DefaultNumericTypes>>,
}

impl Context for Variables<'_> {
    type NumericTypes = DefaultNumericTypes;

    fn get_value(&self, identifier: &str) -> Option<&Value<DefaultNumericTypes>> {
        self.names.iter().position(|n| n == identifier).map(|i| &self.values[i])
    }

    fn call_function(
        &self,
        identifier: &str,
        _argument: &Value<DefaultNumericTypes>,
    ) -> EvalexprResult<Value<DefaultNumericTypes>, DefaultNumericTypes> {
        Err(EvalexprError::FunctionIdentifierNotFound(identifier.to_string()))
    }

    fn are_builtin_functions_disabled(&self) -> bool {
        false
    }

    fn set_builtin_functions_disabled(&mut self, disabled: bool) -> EvalexprResult<(), DefaultNumericTypes> {
        if disabled {
            Err(EvalexprError::BuiltinFunctionsCannotBeDisabled)
        } else {
            Ok(())
        }
    }
}

/// A reward ready to evaluate: the expression's operator tree is built once here.
#[derive(Debug, Clone)]
pub enum CompiledReward {
    /// Goal box, with the dimension names resolved to indices.
    Goal {
        /// (state index, centre, tolerance, is angle) per goal dimension.
        dims: Vec<(usize, f64, f64, bool)>,
        /// Dirichlet value on arrival.
        arrival: f64,
        /// Per-step cost outside.
        step_cost: f64,
    },
    /// The precompiled operator tree and the variable names it reads.
    Expression {
        /// The tree.
        tree: Node<DefaultNumericTypes>,
        /// State, then feature, then action-parameter names.
        names: Vec<String>,
    },
    /// Values come from the (interpolated) logged reward field.
    Logged,
}

impl CompiledReward {
    /// Resolve names and compile the expression; unknown or clashing names are errors.
    pub fn compile(
        spec: &RewardSpec,
        state_names: &[String],
        feature_names: &[String],
        action_params: &[String],
        angle: &[bool],
    ) -> Result<Self, PlanError> {
        spec.validate()?;
        match spec {
            RewardSpec::Goal(g) => {
                let mut dims = Vec::with_capacity(g.dims.len());
                for (k, name) in g.dims.iter().enumerate() {
                    let i = state_names.iter().position(|n| n == name).ok_or_else(|| {
                        PlanError::Reward(format!("goal: `{name}` is not a state dimension"))
                    })?;
                    dims.push((i, g.center[k], g.tolerance[k], angle[i]));
                }
                Ok(CompiledReward::Goal {
                    dims,
                    arrival: g.arrival,
                    step_cost: g.step_cost,
                })
            }
            RewardSpec::Expression { expr } => {
                let names: Vec<String> = state_names
                    .iter()
                    .chain(feature_names)
                    .chain(action_params)
                    .cloned()
                    .collect();
                for (i, n) in names.iter().enumerate() {
                    if names[..i].contains(n) {
                        return Err(PlanError::Reward(format!(
                            "expression: the name `{n}` is used by more than one state, feature or action parameter"
                        )));
                    }
                }
                let tree = build_operator_tree::<DefaultNumericTypes>(expr)
                    .map_err(|e| PlanError::Reward(format!("expression `{expr}`: {e}")))?;
                for id in tree.iter_variable_identifiers() {
                    if !names.iter().any(|n| n == id) {
                        return Err(PlanError::Reward(format!(
                            "expression: unknown variable `{id}` (known: {})",
                            names.join(", ")
                        )));
                    }
                }
                Ok(CompiledReward::Expression { tree, names })
            }
            RewardSpec::Logged => Ok(CompiledReward::Logged),
        }
    }

    /// Whether `state` lies inside the goal region (always false for other kinds).
    pub fn in_goal(&self, state: &[f64]) -> bool {
        match self {
            CompiledReward::Goal { dims, .. } => dims.iter().all(|&(i, c, tol, is_angle)| {
                let d = state[i] - c;
                let d = if is_angle { wrap_angle(d) } else { d };
                d.abs() <= tol
            }),
            _ => false,
        }
    }

    /// The goal's arrival value when `state` is inside the region.
    pub fn terminal_value(&self, state: &[f64]) -> Option<f64> {
        match self {
            CompiledReward::Goal { arrival, .. } if self.in_goal(state) => Some(*arrival),
            _ => None,
        }
    }

    /// `R(s, a)` for every action into `out`; `Logged` leaves `out` untouched (the caller fills it).
    pub fn evaluate(
        &self,
        state: &[f64],
        feature: &[f64],
        action_params: &[Vec<f64>],
        out: &mut [f64],
    ) -> Result<(), (usize, String)> {
        match self {
            CompiledReward::Goal { step_cost, .. } => {
                out.fill(-step_cost);
                Ok(())
            }
            CompiledReward::Expression { tree, names } => {
                let mut vars = Variables {
                    names,
                    values: state
                        .iter()
                        .chain(feature)
                        .map(|&v| Value::Float(v))
                        .chain(action_params.first().into_iter().flatten().map(|&v| Value::Float(v)))
                        .collect(),
                };
                let base = state.len() + feature.len();
                for (a, params) in action_params.iter().enumerate() {
                    for (k, &p) in params.iter().enumerate() {
                        vars.values[base + k] = Value::Float(p);
                    }
                    let v = tree
                        .eval_number_with_context(&vars)
                        .map_err(|e| (a, format!("expression: {e}")))?;
                    if !v.is_finite() {
                        return Err((a, format!("expression evaluated to {v}")));
                    }
                    out[a] = v;
                }
                Ok(())
            }
            CompiledReward::Logged => Ok(()),
        }
    }
}
