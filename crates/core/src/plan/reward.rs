//! Rewards of kind `goal`, `expression` and `logged` (§4.6).
use super::error::PlanError;
use super::kernel::wrap_angle;
use evalexpr::{
    build_operator_tree, Context, DefaultNumericTypes, EvalexprError, EvalexprResult, Node,
    Operator, Value,
};
use serde::{Deserialize, Serialize};

/// The shape of a goal region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum GoalShape {
    /// `|s_d − center_d| ≤ tolerance_d` in every named dimension.
    #[default]
    Box,
    /// `Σ_d ((s_d − center_d)/tolerance_d)² ≤ 1`: a disc or ellipsoid.
    Ball,
}

/// A goal: a box or ball around `center` in the named dimensions (angle dimensions compare
/// wrapped), `arrival` on reaching it (a Dirichlet row), `step_cost` elsewhere.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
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
    /// Box (default) or ball.
    #[serde(default)]
    pub shape: GoalShape,
    /// Expression terms added to the reward outside the goal, over the state, feature and
    /// action-parameter names, e.g. `-2 * math::abs(pitch) * v` to avoid steep climbs at speed
    /// (docs/design.md §4.6).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub terms: Vec<String>,
}

/// The reward a job states (§4.6).
///
/// Every variant has braces, `logged` too: serde's internally tagged enums refuse unknown fields
/// only in struct variants, and a unit variant would accept `{"kind": "logged", "scale": 2}`
/// without a word.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RewardSpec {
    /// A target region; see [`GoalReward`].
    Goal(GoalReward),
    /// A formula over the state, feature and action-parameter names (evalexpr syntax).
    Expression {
        /// The formula, e.g. `-(x*x + y*y) - 0.1*v*v`.
        expr: String,
    },
    /// `PlanProblem::logged_reward`, estimated from the logged `r` like μ; NaN = undefined.
    Logged {},
}

impl Default for RewardSpec {
    fn default() -> Self {
        Self::Logged {}
    }
}

/// `goal` wraps a struct that denies unknown fields, so the tag is merged into its object
/// (`crate::openapi::tagged`).
#[cfg(feature = "openapi")]
impl utoipa::PartialSchema for RewardSpec {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use crate::openapi::{one_of, tag_only, tagged};
        use utoipa::openapi::schema::{ObjectBuilder, Type};
        let expression = ObjectBuilder::new()
            .schema_type(Type::Object)
            .property(
                "expr",
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .description(Some("The formula, e.g. `-(x*x + y*y) - 0.1*v*v`.")),
            )
            .required("expr")
            .into();
        one_of(
            "The reward a job states (docs/design.md §4.6).",
            [
                tagged(
                    "kind",
                    "goal",
                    "A target region.",
                    <GoalReward as utoipa::PartialSchema>::schema(),
                ),
                tagged(
                    "kind",
                    "expression",
                    "A formula over the state, feature and action-parameter names (evalexpr syntax).",
                    expression,
                ),
                tag_only(
                    "kind",
                    "logged",
                    "The logged reward `r`, estimated like μ.",
                ),
            ],
        )
    }
}

#[cfg(feature = "openapi")]
impl utoipa::ToSchema for RewardSpec {
    fn schemas(
        schemas: &mut Vec<(
            String,
            utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>,
        )>,
    ) {
        <GoalReward as utoipa::ToSchema>::schemas(schemas);
    }
}

impl RewardSpec {
    /// Checks that need no problem: non-empty formula, consistent goal lengths.
    pub fn validate(&self) -> Result<(), PlanError> {
        match self {
            RewardSpec::Goal(g) => {
                if g.dims.is_empty()
                    || g.center.len() != g.dims.len()
                    || g.tolerance.len() != g.dims.len()
                {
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
                    return Err(PlanError::Reward(
                        "goal: `arrival` and `step_cost` must be finite".into(),
                    ));
                }
                if let Some(k) = g.terms.iter().position(|t| t.trim().is_empty()) {
                    return Err(PlanError::Reward(format!("goal: `terms[{k}]` is empty")));
                }
                Ok(())
            }
            RewardSpec::Expression { expr } => {
                if expr.trim().is_empty() {
                    return Err(PlanError::Reward("expression: `expr` is empty".into()));
                }
                Ok(())
            }
            RewardSpec::Logged {} => Ok(()),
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
        self.names
            .iter()
            .position(|n| n == identifier)
            .map(|i| &self.values[i])
    }

    fn call_function(
        &self,
        identifier: &str,
        _argument: &Value<DefaultNumericTypes>,
    ) -> EvalexprResult<Value<DefaultNumericTypes>, DefaultNumericTypes> {
        Err(EvalexprError::FunctionIdentifierNotFound(
            identifier.to_string(),
        ))
    }

    fn are_builtin_functions_disabled(&self) -> bool {
        false
    }

    fn set_builtin_functions_disabled(
        &mut self,
        disabled: bool,
    ) -> EvalexprResult<(), DefaultNumericTypes> {
        if disabled {
            Err(EvalexprError::BuiltinFunctionsCannotBeDisabled)
        } else {
            Ok(())
        }
    }
}

/// A binary arithmetic operator.
#[derive(Debug, Clone, Copy, PartialEq)]
enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Rem,
    Pow,
}

impl BinOp {
    #[inline(always)]
    fn apply(self, x: f64, y: f64) -> f64 {
        match self {
            BinOp::Add => x + y,
            BinOp::Sub => x - y,
            BinOp::Mul => x * y,
            BinOp::Div => x / y,
            BinOp::Rem => x % y,
            BinOp::Pow => x.powf(y),
        }
    }
}

/// One instruction of an [`ArithmeticProgram`] (postfix, on a value stack). A binary operator
/// whose right operand is a constant or a variable takes it as an immediate, which halves the
/// stack traffic of the usual `a*x + b*y` rewards.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Instruction {
    Const(f64),
    Var(usize),
    Neg,
    Bin(BinOp),
    BinConst(BinOp, f64),
    BinVar(BinOp, usize),
}

/// Deepest value stack an [`ArithmeticProgram`] may use; deeper trees keep evalexpr's evaluator.
/// A power of two, so that `top & (PROGRAM_STACK - 1)` indexes without a bounds check.
const PROGRAM_STACK: usize = 32;

/// The arithmetic subset of an evalexpr tree (`+ − × / % ^`, negation, variables, constants)
/// lowered once to postfix so that a query evaluates it without evalexpr's per-node
/// allocations (§4.6, §4.7). Variable-free subtrees are folded by evalexpr itself, so integer
/// arithmetic between constants keeps evalexpr's semantics; every remaining operator has a
/// variable (a float) below it, where evalexpr computes in f64 exactly as this does.
#[derive(Debug, Clone, PartialEq)]
pub struct ArithmeticProgram {
    code: Vec<Instruction>,
}

impl ArithmeticProgram {
    /// Lower `tree`; `None` when it uses anything beyond the arithmetic subset.
    fn lower(tree: &Node<DefaultNumericTypes>, names: &[String]) -> Option<Self> {
        let mut code = Vec::new();
        Self::emit(tree, names, &mut code)?;
        let (mut depth, mut deepest) = (0usize, 0usize);
        for ins in &code {
            match ins {
                Instruction::Const(_) | Instruction::Var(_) => depth += 1,
                Instruction::Neg | Instruction::BinConst(..) | Instruction::BinVar(..) => {}
                Instruction::Bin(_) => depth = depth.checked_sub(1)?,
            }
            deepest = deepest.max(depth);
        }
        (depth == 1 && deepest <= PROGRAM_STACK).then_some(Self { code })
    }

    fn emit(
        node: &Node<DefaultNumericTypes>,
        names: &[String],
        code: &mut Vec<Instruction>,
    ) -> Option<()> {
        // `iter_variable_identifiers` walks the descendants only, so test the node itself too.
        let reads_variable = matches!(node.operator(), Operator::VariableIdentifierRead { .. })
            || node.iter_variable_identifiers().next().is_some();
        if !reads_variable {
            let value = match node.eval().ok()? {
                Value::Float(f) => f,
                Value::Int(i) => i as f64,
                _ => return None,
            };
            code.push(Instruction::Const(value));
            return Some(());
        }
        let ch = node.children();
        let binary = |op: BinOp, code: &mut Vec<Instruction>| -> Option<()> {
            if ch.len() != 2 {
                return None;
            }
            Self::emit(&ch[0], names, code)?;
            let before = code.len();
            Self::emit(&ch[1], names, code)?;
            // A right operand that is a single constant or variable becomes an immediate.
            let fused = match code[before..] {
                [Instruction::Const(c)] => Some(Instruction::BinConst(op, c)),
                [Instruction::Var(i)] => Some(Instruction::BinVar(op, i)),
                _ => None,
            };
            match fused {
                Some(f) => {
                    code.truncate(before);
                    code.push(f);
                }
                None => code.push(Instruction::Bin(op)),
            }
            Some(())
        };
        match node.operator() {
            Operator::RootNode if ch.len() == 1 => Self::emit(&ch[0], names, code),
            Operator::VariableIdentifierRead { identifier } => {
                let i = names.iter().position(|n| n == identifier)?;
                code.push(Instruction::Var(i));
                Some(())
            }
            Operator::Neg if ch.len() == 1 => {
                Self::emit(&ch[0], names, code)?;
                code.push(Instruction::Neg);
                Some(())
            }
            Operator::Add => binary(BinOp::Add, code),
            Operator::Sub => binary(BinOp::Sub, code),
            Operator::Mul => binary(BinOp::Mul, code),
            Operator::Div => binary(BinOp::Div, code),
            Operator::Mod => binary(BinOp::Rem, code),
            Operator::Exp => binary(BinOp::Pow, code),
            _ => None,
        }
    }

    /// Evaluate with `vars[i]` the value of the i-th name.
    fn eval(&self, vars: &[f64]) -> f64 {
        const MASK: usize = PROGRAM_STACK - 1;
        let mut stack = [0.0; PROGRAM_STACK];
        // `top` indexes the top value; `lower` proved the depth stays in 1..=PROGRAM_STACK.
        let mut top = MASK;
        for ins in &self.code {
            match *ins {
                Instruction::Const(c) => {
                    top = (top + 1) & MASK;
                    stack[top] = c;
                }
                Instruction::Var(i) => {
                    top = (top + 1) & MASK;
                    stack[top] = vars[i];
                }
                Instruction::Neg => stack[top] = -stack[top],
                Instruction::BinConst(op, c) => stack[top] = op.apply(stack[top], c),
                Instruction::BinVar(op, i) => stack[top] = op.apply(stack[top], vars[i]),
                Instruction::Bin(op) => {
                    let y = stack[top];
                    top = top.wrapping_sub(1) & MASK;
                    stack[top] = op.apply(stack[top], y);
                }
            }
        }
        stack[0]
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
        /// Box or ball.
        shape: GoalShape,
        /// The goal's expression terms, summed and compiled as one expression.
        terms: Option<Box<CompiledReward>>,
    },
    /// The precompiled operator tree and the variable names it reads.
    Expression {
        /// The tree.
        tree: Node<DefaultNumericTypes>,
        /// State, then feature, then action-parameter names.
        names: Vec<String>,
        /// The same formula lowered to postfix when it is pure arithmetic (the common case).
        program: Option<ArithmeticProgram>,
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
                let mut sum = Vec::with_capacity(g.terms.len());
                for (k, t) in g.terms.iter().enumerate() {
                    // Each term on its own first, so an error names the term it is in.
                    Self::compile(
                        &RewardSpec::Expression { expr: t.clone() },
                        state_names,
                        feature_names,
                        action_params,
                        angle,
                    )
                    .map_err(|e| PlanError::Reward(format!("goal `terms[{k}]`: {e}")))?;
                    sum.push(format!("({t})"));
                }
                let terms = if sum.is_empty() {
                    None
                } else {
                    Some(Box::new(Self::compile(
                        &RewardSpec::Expression {
                            expr: sum.join(" + "),
                        },
                        state_names,
                        feature_names,
                        action_params,
                        angle,
                    )?))
                };
                Ok(CompiledReward::Goal {
                    dims,
                    arrival: g.arrival,
                    step_cost: g.step_cost,
                    shape: g.shape,
                    terms,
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
                let program = ArithmeticProgram::lower(&tree, &names);
                Ok(CompiledReward::Expression {
                    tree,
                    names,
                    program,
                })
            }
            RewardSpec::Logged {} => Ok(CompiledReward::Logged),
        }
    }

    /// Whether `state` lies inside the goal region (always false for other kinds).
    pub fn in_goal(&self, state: &[f64]) -> bool {
        match self {
            CompiledReward::Goal { dims, shape, .. } => {
                let offset = |&(i, c, tol, is_angle): &(usize, f64, f64, bool)| {
                    let d = state[i] - c;
                    (if is_angle { wrap_angle(d) } else { d }) / tol
                };
                match shape {
                    GoalShape::Box => dims.iter().all(|g| offset(g).abs() <= 1.0),
                    GoalShape::Ball => dims.iter().map(|g| offset(g).powi(2)).sum::<f64>() <= 1.0,
                }
            }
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

    /// The arrival value of a goal reward.
    pub fn goal_value(&self) -> Option<f64> {
        match self {
            CompiledReward::Goal { arrival, .. } => Some(*arrival),
            _ => None,
        }
    }

    /// `R(s, a)` for one action with parameters `params`; `None` for `Logged` (the caller
    /// interpolates the logged field).
    pub fn evaluate_one(
        &self,
        state: &[f64],
        feature: &[f64],
        params: &[f64],
    ) -> Result<Option<f64>, String> {
        let v = match self {
            CompiledReward::Logged => return Ok(None),
            CompiledReward::Goal {
                step_cost, terms, ..
            } => {
                let extra = match terms {
                    Some(t) => t.evaluate_one(state, feature, params)?.unwrap_or(0.0),
                    None => 0.0,
                };
                let v = extra - step_cost;
                return if v.is_finite() {
                    Ok(Some(v))
                } else {
                    Err(format!("goal terms evaluated to {v}"))
                };
            }
            CompiledReward::Expression {
                program: Some(program),
                names,
                ..
            } if names.len() <= PROGRAM_STACK => {
                let mut vars = [0.0; PROGRAM_STACK];
                let base = state.len() + feature.len();
                vars[..state.len()].copy_from_slice(state);
                vars[state.len()..base].copy_from_slice(feature);
                vars[base..base + params.len()].copy_from_slice(params);
                program.eval(&vars[..names.len()])
            }
            CompiledReward::Expression { tree, names, .. } => {
                let vars = Variables {
                    names,
                    values: state
                        .iter()
                        .chain(feature)
                        .chain(params)
                        .map(|&v| Value::Float(v))
                        .collect(),
                };
                tree.eval_number_with_context(&vars)
                    .map_err(|e| format!("expression: {e}"))?
            }
        };
        if !v.is_finite() {
            return Err(format!("expression evaluated to {v}"));
        }
        Ok(Some(v))
    }

    /// `R(s, a)` for every action into `out`; `Logged` leaves `out` untouched (the caller fills it).
    pub fn evaluate(
        &self,
        state: &[f64],
        feature: &[f64],
        action_params: &[Vec<f64>],
        out: &mut [f64],
    ) -> Result<(), (usize, String)> {
        for (a, params) in action_params.iter().enumerate() {
            match self.evaluate_one(state, feature, params) {
                Ok(Some(v)) => out[a] = v,
                Ok(None) => return Ok(()),
                Err(reason) => return Err((a, reason)),
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn compiled(expr: &str) -> CompiledReward {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        CompiledReward::compile(
            &RewardSpec::Expression { expr: expr.into() },
            &names(&["x", "y"]),
            &names(&["c"]),
            &names(&["v", "w"]),
            &[false, false],
        )
        .unwrap()
    }

    #[test]
    fn arithmetic_program_agrees_with_evalexpr() {
        let params = vec![vec![0.0, -1.0], vec![2.0, 0.5], vec![4.0, 1.0]];
        for expr in [
            "-(x*x + y*y)/100 - 0.01*v*v - 0.01*w*w",
            "x*(1/2) + c", // integer division between constants is 0 in evalexpr
            "x^2 - y % 3 + -w",
            "(x - 1.5) * (y + 2) / (v + 1)",
        ] {
            let fast = compiled(expr);
            let CompiledReward::Expression {
                tree,
                names,
                program,
            } = &fast
            else {
                panic!("expression expected");
            };
            assert!(program.is_some(), "`{expr}` should lower");
            let slow = CompiledReward::Expression {
                tree: tree.clone(),
                names: names.clone(),
                program: None,
            };
            for (x, y, c) in [(0.3, -1.7, 2.0), (-4.0, 2.5, 0.0), (10.0, 0.1, -3.0)] {
                let (mut a, mut b) = (vec![0.0; 3], vec![0.0; 3]);
                fast.evaluate(&[x, y], &[c], &params, &mut a).unwrap();
                slow.evaluate(&[x, y], &[c], &params, &mut b).unwrap();
                assert_eq!(a, b, "`{expr}` at ({x}, {y}, {c})");
            }
        }
    }

    fn goal_with(terms: &[&str]) -> Result<CompiledReward, PlanError> {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        CompiledReward::compile(
            &RewardSpec::Goal(GoalReward {
                dims: names(&["x"]),
                center: vec![5.0],
                tolerance: vec![1.0],
                arrival: 10.0,
                step_cost: 0.5,
                shape: GoalShape::Box,
                terms: names(terms),
            }),
            &names(&["x", "y"]),
            &names(&["pitch"]),
            &names(&["v", "w"]),
            &[false, false],
        )
    }

    #[test]
    fn goal_terms_add_to_the_step_reward_and_name_their_errors() {
        let plain = goal_with(&[]).unwrap();
        let composed = goal_with(&["-2 * math::abs(pitch) * v", "-0.1 * w * w"]).unwrap();
        let (state, pitch, params) = ([0.0, 1.0], [-0.3], [1.5, 2.0]);
        let base = plain
            .evaluate_one(&state, &pitch, &params)
            .unwrap()
            .unwrap();
        assert_eq!(base, -0.5);
        let r = composed
            .evaluate_one(&state, &pitch, &params)
            .unwrap()
            .unwrap();
        let want = -0.5 - 2.0 * 0.3 * 1.5 - 0.1 * 4.0;
        assert!((r - want).abs() < 1e-12, "{r} vs {want}");
        // The goal itself is unchanged: terminal with its arrival value.
        assert_eq!(composed.terminal_value(&[5.5, 0.0]), Some(10.0));
        let err = goal_with(&["-v", "-slope * v"]).unwrap_err().to_string();
        assert!(err.contains("terms[1]") && err.contains("slope"), "{err}");
        let err = goal_with(&[" "]).unwrap_err().to_string();
        assert!(err.contains("terms[0]") && err.contains("empty"), "{err}");
    }

    #[test]
    fn non_arithmetic_expressions_keep_evalexpr() {
        let CompiledReward::Expression { program, .. } = compiled("min(x, y) + v") else {
            panic!("expression expected");
        };
        assert!(program.is_none());
    }
}
