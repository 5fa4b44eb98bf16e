//! Policy iteration on the moment-matched Markov chain (docs/design.md §4.8): evaluation solves
//! `(I − γ^k P_π) V = R_π + γ^k f_π` with the sparse rows of the current policy only; the
//! improvement recomputes every action's transition from each supporting state, picks the best
//! and keeps its row for the next evaluation.
use super::error::PlanError;
use super::pessimism::PairStatus;
use super::policy::Policy;
use super::policy_iteration::{
    IterationReport, PlanOutcome, Step, StepReport, Termination, Verdict,
};
use super::problem::{PlanProblem, PreparedProblem};
use super::settings::ValidPlannerSettings;
use super::sparse::{solve, Csr, SolverWorkspace};
use super::system::PhaseTimes;
use super::transition::{Chain, Moments, Nodes, Start, Summary, TransitionScratch};
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// Nodes per parallel block of the improvement pass.
const BLOCK: usize = 64;

/// Diagnostics of the chain under the returned policy.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChainDiagnostics {
    /// Mean control steps held per transition (non-terminal, known rows).
    pub mean_hold: f64,
    /// Largest hold.
    pub max_hold: u32,
    /// Mean transition mass that leaves the support (to the out column).
    pub mean_out_mass: f64,
    /// Mean probability that a transition fails (to the failure column, docs/design.md §4.8),
    /// and the largest; both 0 when the data marks no failure.
    pub mean_failure_mass: f64,
    /// The largest failure probability of a transition under the policy.
    pub max_failure_mass: f64,
    /// The failure column's value, when failures are modelled.
    pub failure_value: Option<f64>,
    /// Stored entries per row of `I − γ^k P_π` (diagonal included).
    pub nonzeros_per_row: f64,
    /// The out column's value.
    pub out_value: f64,
    /// The attainable value bounds every evaluation must lie in (maximum principle).
    pub value_bounds: (f64, f64),
    /// Bytes held by the current policy's rows and the solver's matrix.
    pub matrix_bytes: usize,
}

/// The current policy's rows: node entries and the scalar parts.
#[derive(Debug, Default)]
struct PolicyRows {
    start: Vec<usize>,
    entries: Vec<(u32, f64)>,
    summary: Vec<Summary>,
}

/// One improvement pass's result.
struct Improvement {
    actions: Vec<usize>,
    rows: PolicyRows,
    halted: usize,
    reward_range: (f64, f64),
}

/// The policy-iteration step on the chain.
pub(crate) struct ChainStep<'p> {
    problem: &'p PlanProblem,
    settings: &'p ValidPlannerSettings,
    prep: PreparedProblem,
    chain: Chain,
    pi: Vec<usize>,
    rows: PolicyRows,
    halted: usize,
    values: Vec<f64>,
    evaluated: bool,
    ws: SolverWorkspace,
    bounds: (f64, f64),
    initial_assembly_s: f64,
    matrix_bytes: usize,
}

/// The (reward, fixed) extremes attainable in the chain: every value is a convex combination of
/// `R/(1−γ)` over the per-step rewards used and of the absorbing and pinned values.
fn attainable(prep: &PreparedProblem, chain: &Chain, reward_range: (f64, f64)) -> (f64, f64) {
    let scale = 1.0 / (1.0 - prep.gamma);
    let (mut lo, mut hi) = (reward_range.0 * scale, reward_range.1 * scale);
    let fixed = prep
        .terminal
        .iter()
        .flatten()
        .copied()
        .chain(prep.halt.map(|(_, v)| v))
        .chain(std::iter::once(chain.out_value))
        .chain(prep.failure.as_ref().map(|_| chain.failure_value))
        .chain(chain.reward.goal_value());
    for v in fixed {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo, hi)
}

impl<'p> ChainStep<'p> {
    /// Prepare the chain and the initial policy (greedy under V = 0 on the supporting states,
    /// or the problem's initial policy where usable).
    pub fn new(
        problem: &'p PlanProblem,
        settings: &'p ValidPlannerSettings,
        prep: PreparedProblem,
    ) -> Result<Self, PlanError> {
        let t0 = Instant::now();
        let chain = Chain::for_problem(problem, settings, &prep)?;
        let mut step = Self {
            problem,
            settings,
            pi: vec![0; prep.n],
            values: vec![0.0; prep.n],
            prep,
            chain,
            rows: PolicyRows::default(),
            halted: 0,
            evaluated: false,
            ws: SolverWorkspace::default(),
            bounds: (f64::NEG_INFINITY, f64::INFINITY),
            initial_assembly_s: 0.0,
            matrix_bytes: 0,
        };
        let imp = step.improve(None, problem.initial_policy.as_deref())?;
        step.bounds = attainable(&step.prep, &step.chain, imp.reward_range);
        step.accept(imp);
        step.initial_assembly_s = t0.elapsed().as_secs_f64();
        Ok(step)
    }

    fn nodes(&self) -> Nodes<'_> {
        Nodes {
            support: &self.problem.support,
            feature: &self.problem.support_feature,
            moments: &self.problem.moments,
            status: &self.prep.status,
            reward: &self.prep.reward,
            terminal: &self.prep.terminal,
            failure: self.prep.failure.as_deref(),
        }
    }

    fn accept(&mut self, imp: Improvement) {
        self.pi = imp.actions;
        self.rows = imp.rows;
        self.halted = imp.halted;
    }

    /// The row of action `act` at supporting state `i` (entries into `scratch.entries`, merged
    /// when `merge`); `None` when the pair is unavailable.
    fn row(
        &self,
        nodes: &Nodes<'_>,
        i: usize,
        act: usize,
        merge: bool,
        scratch: &mut TransitionScratch,
    ) -> Result<Option<Summary>, PlanError> {
        let (d, a) = (self.prep.d, self.prep.a);
        let p = i * a + act;
        scratch.entries.clear();
        let fixed_row = |reward: f64, discount: f64, fixed: f64| Summary {
            reward,
            discount,
            fixed,
            out_mass: 0.0,
            failure_mass: 0.0,
            hold: 0,
            reward_range: (f64::INFINITY, f64::NEG_INFINITY),
        };
        if nodes.status[p] == PairStatus::Unavailable {
            return Ok(None);
        }
        if let Some(v) = nodes.terminal[i] {
            return Ok(Some(fixed_row(v, 0.0, 0.0)));
        }
        if nodes.status[p] == PairStatus::Unknown {
            let (kappa, v_halt) = self.prep.halt.unwrap_or((0.0, 0.0));
            let r = nodes.reward[p];
            let r = if r.is_finite() { r } else { -kappa };
            let mut row = fixed_row(r, self.prep.gamma, v_halt);
            row.reward_range = (r, r);
            return Ok(Some(row));
        }
        let state = &nodes.support[i * d..(i + 1) * d];
        let mut mix = Moments::default();
        if !self
            .chain
            .mixture(nodes, std::iter::once((i, 1.0)), act, state, &mut mix)
        {
            return Ok(None);
        }
        let start = Start {
            state,
            mu: &mix.mu[..d],
            sigma: &mix.sigma[..d * d],
            reward: nodes.reward[p],
            failure: mix.failure,
        };
        self.chain
            .transition(nodes, &start, act, merge, scratch)
            .map(Some)
            .map_err(|reason| PlanError::RewardValue {
                state: i,
                action: act,
                reason,
            })
    }

    /// The greedy policy under `values` (`None` = V ≡ 0 on the supporting states), keeping the
    /// current action on near-ties, and the rows of the chosen actions.
    fn improve(
        &self,
        values: Option<&[f64]>,
        initial: Option<&[usize]>,
    ) -> Result<Improvement, PlanError> {
        let (n, a) = (self.prep.n, self.prep.a);
        let nodes = self.nodes();
        let zero = vec![0.0; if values.is_none() { n } else { 0 }];
        let v = values.unwrap_or(&zero);
        let current = values.map(|_| self.pi.as_slice());
        let tol = self.settings.improvement_tolerance;
        let status = &self.prep.status;
        struct Block {
            actions: Vec<usize>,
            start: Vec<usize>,
            entries: Vec<(u32, f64)>,
            summary: Vec<Summary>,
            halted: usize,
            reward_range: (f64, f64),
        }
        let blocks: Result<Vec<Block>, PlanError> = (0..n.div_ceil(BLOCK))
            .into_par_iter()
            .map_init(TransitionScratch::default, |scratch, b| {
                let range = b * BLOCK..((b + 1) * BLOCK).min(n);
                let mut out = Block {
                    actions: Vec::with_capacity(range.len()),
                    start: Vec::with_capacity(range.len()),
                    entries: Vec::new(),
                    summary: Vec::with_capacity(range.len()),
                    halted: 0,
                    reward_range: (f64::INFINITY, f64::NEG_INFINITY),
                };
                for i in range {
                    // Known actions dominate unknown ones (§4.5): best[0] known, best[1] unknown.
                    let mut best: [Option<(usize, f64)>; 2] = [None, None];
                    let mut cur: Option<(usize, f64)> = None;
                    for act in 0..a {
                        let Some(sum) = self.row(&nodes, i, act, false, scratch)? else {
                            continue;
                        };
                        out.reward_range.0 = out.reward_range.0.min(sum.reward_range.0);
                        out.reward_range.1 = out.reward_range.1.max(sum.reward_range.1);
                        let q = sum.q(&scratch.entries, v);
                        let slot = usize::from(status[i * a + act] == PairStatus::Unknown);
                        if best[slot].is_none_or(|(_, bq)| q > bq) {
                            best[slot] = Some((act, q));
                        }
                        if current.is_some_and(|pi| pi[i] == act) {
                            cur = Some((act, q));
                        }
                    }
                    let (winner, slot) = match (best[0], best[1]) {
                        (Some(w), _) => (w, 0),
                        (None, Some(w)) => (w, 1),
                        (None, None) => {
                            return Err(PlanError::NoAvailableAction { state: i });
                        }
                    };
                    let mut action = winner.0;
                    if let Some((c, cq)) = cur {
                        let same_class =
                            usize::from(status[i * a + c] == PairStatus::Unknown) == slot;
                        let scale = winner.1.abs().max(cq.abs());
                        if same_class && winner.1 - cq <= tol * scale {
                            action = c;
                        }
                    }
                    if let Some(init) = initial {
                        if init[i] < a && status[i * a + init[i]] != PairStatus::Unavailable {
                            action = init[i];
                        }
                    }
                    let sum = self
                        .row(&nodes, i, action, true, scratch)?
                        .ok_or(PlanError::NoAvailableAction { state: i })?;
                    if self.prep.terminal[i].is_none()
                        && status[i * a + action] == PairStatus::Unknown
                    {
                        out.halted += 1;
                    }
                    out.actions.push(action);
                    out.start.push(out.entries.len());
                    out.entries.extend_from_slice(&scratch.entries);
                    out.summary.push(sum);
                }
                Ok(out)
            })
            .collect();
        let blocks = blocks?;
        let total: usize = blocks.iter().map(|b| b.entries.len()).sum();
        let mut rows = PolicyRows {
            start: Vec::with_capacity(n + 1),
            entries: Vec::with_capacity(total),
            summary: Vec::with_capacity(n),
        };
        let mut actions = Vec::with_capacity(n);
        let (mut halted, mut reward_range) = (0, (f64::INFINITY, f64::NEG_INFINITY));
        for b in blocks {
            let base = rows.entries.len();
            rows.start.extend(b.start.iter().map(|s| s + base));
            rows.entries.extend(b.entries);
            rows.summary.extend(b.summary);
            actions.extend(b.actions);
            halted += b.halted;
            reward_range.0 = reward_range.0.min(b.reward_range.0);
            reward_range.1 = reward_range.1.max(b.reward_range.1);
        }
        rows.start.push(rows.entries.len());
        Ok(Improvement {
            actions,
            rows,
            halted,
            reward_range,
        })
    }

    /// The matrix `I − γ^k P_π` and right-hand side `R + γ^k f` of the current policy.
    fn system(&self) -> (Csr, Vec<f64>) {
        let r = &self.rows;
        let a = Csr::from_rows(
            self.prep.n,
            &r.start,
            &r.entries,
            |_| 1.0,
            |i, w| -r.summary[i].discount * w,
        );
        let b = r
            .summary
            .iter()
            .map(|s| s.reward + s.discount * s.fixed)
            .collect();
        (a, b)
    }

    fn diagnostics(&self) -> ChainDiagnostics {
        let (mut holds, mut rows, mut max_hold, mut out) = (0.0, 0usize, 0u32, 0.0);
        let (mut failed, mut max_failed) = (0.0, 0.0f64);
        for s in &self.rows.summary {
            if s.hold > 0 {
                holds += s.hold as f64;
                rows += 1;
                max_hold = max_hold.max(s.hold);
                out += s.out_mass;
                failed += s.failure_mass;
                max_failed = max_failed.max(s.failure_mass);
            }
        }
        let n = self.prep.n.max(1) as f64;
        ChainDiagnostics {
            mean_hold: holds / rows.max(1) as f64,
            max_hold,
            mean_out_mass: out / rows.max(1) as f64,
            mean_failure_mass: failed / rows.max(1) as f64,
            max_failure_mass: max_failed,
            failure_value: self.prep.failure.as_ref().map(|_| self.chain.failure_value),
            nonzeros_per_row: (self.rows.entries.len() as f64 + n) / n,
            out_value: self.chain.out_value,
            value_bounds: self.bounds,
            matrix_bytes: self.matrix_bytes,
        }
    }
}

impl Step for ChainStep<'_> {
    fn step(&mut self, iteration: usize) -> Result<StepReport, PlanError> {
        let mut times = PhaseTimes::default();
        let t0 = Instant::now();
        let (a, b) = self.system();
        self.matrix_bytes = a.nnz() * 12
            + self.rows.entries.len() * std::mem::size_of::<(u32, f64)>()
            + self.rows.summary.len() * std::mem::size_of::<Summary>();
        let c = &self.settings.chain;
        let rep = solve(
            &a,
            &b,
            &mut self.values,
            c.solver,
            c.solver_tolerance,
            c.solver_max_iterations,
            &mut self.ws,
        );
        times.factor_s = rep.factor_s;
        times.solve_s = t0.elapsed().as_secs_f64() - rep.factor_s;
        let tolerance = self.settings.residual_tolerance;
        if !(rep.backward_error.is_finite() && rep.backward_error <= tolerance)
            || self.values.iter().any(|v| !v.is_finite())
        {
            return Err(PlanError::InaccurateSolve {
                iteration,
                backward_error: if rep.backward_error.is_finite() {
                    rep.backward_error
                } else {
                    f64::NAN
                },
                tolerance,
            });
        }
        self.evaluated = true;
        let value_range = self
            .values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        // The maximum principle, up to the solve's own error.
        let slack = 1e-9 * (self.bounds.1 - self.bounds.0).abs().max(1.0);
        let in_bounds =
            value_range.0 >= self.bounds.0 - slack && value_range.1 <= self.bounds.1 + slack;
        let nonzeros_per_row = a.nnz() as f64 / a.n().max(1) as f64;
        let t1 = Instant::now();
        let values = std::mem::take(&mut self.values);
        let imp = self.improve(Some(&values), None);
        self.values = values;
        let imp = imp?;
        times.assembly_s = t1.elapsed().as_secs_f64();
        self.bounds = {
            let b = attainable(&self.prep, &self.chain, imp.reward_range);
            (b.0.min(self.bounds.0), b.1.max(self.bounds.1))
        };
        let changed = self
            .pi
            .iter()
            .zip(&imp.actions)
            .filter(|(x, y)| x != y)
            .count();
        let halted = imp.halted;
        self.accept(imp);
        let verdict = if !in_bounds {
            Verdict::Unstable
        } else if changed == 0 {
            Verdict::Stable
        } else {
            Verdict::Improved
        };
        Ok(StepReport {
            report: IterationReport {
                iteration,
                changed,
                residual: rep.backward_error,
                halted,
                value_range,
                in_bounds,
                step: 1.0,
                solver_iterations: rep.iterations,
                nonzeros_per_row,
                times,
            },
            verdict,
        })
    }

    fn finish(self, termination: Termination) -> Result<PlanOutcome, PlanError> {
        let diagnostics = self.diagnostics();
        let step_scale = super::policy_iteration::StepScale::of(&self.prep, &self.pi);
        let policy = Policy::from_chain(
            self.problem,
            self.settings,
            &self.prep,
            &self.chain,
            self.values,
            self.pi,
        )?;
        Ok(PlanOutcome {
            policy,
            termination,
            reports: Vec::new(),
            initial_assembly_s: self.initial_assembly_s,
            step_scale,
            chain: Some(diagnostics),
            overlap: self.problem.moments.overlap(),
            precision: self.problem.moments.precision(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::{ActionSpec, Diagnostics, MomentField, ShiftFrame};
    use crate::plan::settings::{Pessimism, PessimismKind, PlannerSettings, SupportLayout};
    use crate::plan::{supporting_states, RewardSpec, SupportSpec};
    use rand::{Rng, SeedableRng};

    /// A random 2-D problem: support on a grid or a Halton set, a random moment field (drift
    /// up to a spacing, raw σ = μμᵀ + a random PSD matrix), random logged rewards, a few
    /// terminal states and, with pessimism, random unknown pairs.
    fn random_problem(
        seed: u64,
        layout: SupportLayout,
        pessimistic: bool,
    ) -> (PlanProblem, PlannerSettings) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let spec = SupportSpec {
            layout,
            n: 400,
            bounds: Some(vec![[-2.0, 2.0], [-2.0, 2.0]]),
            ..SupportSpec::default()
        };
        let support = supporting_states(&spec, &[], &[false, false]).unwrap();
        let n = support.len() / 2;
        let a = 4;
        let mut m = MomentField::new(n, a, 2, ShiftFrame::World);
        let mut reward = vec![0.0; n * a];
        for i in 0..n {
            for k in 0..a {
                let o = i * a + k;
                let mu = [rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3)];
                let (p, q, r): (f64, f64, f64) = (
                    rng.random_range(0.0..0.03),
                    rng.random_range(0.0..0.03),
                    rng.random_range(-0.01..0.01),
                );
                m.mu[o * 2..o * 2 + 2].copy_from_slice(&mu);
                m.sigma[o * 4..o * 4 + 4].copy_from_slice(&[
                    mu[0] * mu[0] + p + r.abs(),
                    mu[0] * mu[1] + r,
                    mu[0] * mu[1] + r,
                    mu[1] * mu[1] + q + r.abs(),
                ]);
                m.diagnostics[o] = Diagnostics {
                    n_a: 64,
                    ess: 64.0,
                    defined: true,
                    weight_ratio: 1.0,
                    unknown: pessimistic && rng.random_range(0.0..1.0) < 0.2,
                    ..Diagnostics::default()
                };
                reward[o] = rng.random_range(-3.0..1.0);
            }
        }
        let terminal = (0..n)
            .map(|_| (rng.random_range(0.0..1.0) < 0.03).then(|| rng.random_range(-20.0..5.0)))
            .collect();
        let problem = PlanProblem {
            state_names: vec!["x".into(), "y".into()],
            angle: vec![false, false],
            pose: None,
            feature_names: vec![],
            actions: (0..a)
                .map(|k| ActionSpec {
                    name: format!("a{k}"),
                    params: vec![],
                })
                .collect(),
            action_params: vec![],
            support,
            support_feature: vec![],
            moments: m,
            logged_reward: Some(reward),
            terminal,
            failure: None,
            initial_policy: None,
        };
        let settings = PlannerSettings {
            gamma: 0.95,
            max_iterations: 200,
            reward: RewardSpec::Logged {},
            pessimism: pessimistic.then_some(Pessimism {
                kind: PessimismKind::Morel,
                epsilon: Some(0.5),
                n_min: 5,
                kappa: 4.0,
            }),
            ..PlannerSettings::default()
        };
        (problem, settings)
    }

    /// The guarantees of §4.8 on random problems: every evaluated system is a nonsingular
    /// M-matrix (positive diagonal, non-positive off-diagonals, strict row dominance of at least
    /// 1 − γ^k), every evaluation lies within the attainable values, successive evaluations
    /// never decrease, and policy iteration stops with a stable policy.
    #[test]
    fn chain_systems_are_m_matrices_with_a_maximum_principle_and_monotone_iterates() {
        let mut cases = 0;
        for seed in 0..6 {
            for layout in [SupportLayout::Grid, SupportLayout::Halton] {
                let (problem, settings) = random_problem(seed, layout, seed % 2 == 1);
                let valid = settings.validate().unwrap();
                let prep = PreparedProblem::new(&problem, &valid).unwrap();
                // Independent bounds: node rewards (paths mix them), pinned values, V_halt
                // and the out column at its default (the lowest of those).
                let rewards = problem.logged_reward.as_ref().unwrap();
                let (r_lo, r_hi) = rewards
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &r| {
                        (a.min(r), b.max(r))
                    });
                let mut lo = (r_lo / (1.0 - 0.95)).min(-4.0 / 0.05 * f64::from(seed % 2 == 1));
                let mut hi = r_hi / (1.0 - 0.95);
                for v in problem.terminal.iter().flatten() {
                    lo = lo.min(*v);
                    hi = hi.max(*v);
                }
                let mut step = ChainStep::new(&problem, &valid, prep).unwrap();
                let mut previous: Option<Vec<f64>> = None;
                let mut stable = false;
                for iteration in 1..=200 {
                    let (a, _) = step.system();
                    for i in 0..a.n() {
                        let (mut diag, mut off) = (0.0, 0.0);
                        for (j, v) in a.row(i) {
                            if j == i {
                                diag = v;
                            } else {
                                assert!(v <= 0.0, "off-diagonal ({i}, {j}) = {v}");
                                off += v.abs();
                            }
                        }
                        assert!(diag > 0.0);
                        let margin = diag - off;
                        assert!(
                            margin >= (1.0 - 0.95) - 1e-12,
                            "row {i}: dominance {margin}"
                        );
                    }
                    let rep = step.step(iteration).unwrap();
                    let v = &step.values;
                    let scale = hi.abs().max(lo.abs());
                    for &x in v.iter() {
                        assert!(x >= lo - 1e-9 * scale && x <= hi + 1e-9 * scale, "{x}");
                    }
                    assert!(rep.report.in_bounds);
                    if let Some(prev) = &previous {
                        for (i, (x, y)) in v.iter().zip(prev).enumerate() {
                            assert!(*x >= y - 1e-9 * scale, "state {i}: {y} → {x}");
                        }
                    }
                    previous = Some(v.clone());
                    if rep.verdict == Verdict::Stable {
                        stable = true;
                        break;
                    }
                }
                assert!(stable, "seed {seed} {layout:?} did not settle");
                cases += 1;
            }
        }
        assert_eq!(cases, 12);
    }
}
