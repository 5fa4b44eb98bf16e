//! Policy iteration (§4.4): one driver loop with an observer, a cancel flag and one termination
//! enum, over a step per evaluation: the chain of §4.8 (`chain.rs`) or the collocation of §4.3
//! (here: the dense solve, with the improvement fused into the next assembly).
use super::chain::{ChainDiagnostics, ChainStep};
use super::error::PlanError;
use super::kernel::ValueDerivatives;
use super::pessimism::{unknown_score, PairStatus};
use super::policy::{generator_score, Policy};
use super::problem::{PlanProblem, PreparedProblem};
use super::settings::{Evaluation, ValidPlannerSettings};
use super::system::{DenseSystem, PhaseTimes, RowChoice};
use crate::cancel::CancelFlag;
use crate::estimate::{ActionOverlap, ActionPrecision};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Progress of one policy-iteration step (job progress, §4.4).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IterationReport {
    /// 1-based iteration number.
    pub iteration: usize,
    /// Supporting states whose action changed in this iteration's improvement.
    pub changed: usize,
    /// Normwise backward error of this iteration's solve.
    pub residual: f64,
    /// Rows pinned at V_halt because π(s_i) is unknown (§4.5), after the improvement.
    pub halted: usize,
    /// Smallest and largest value of the evaluated policy at the supporting states.
    pub value_range: (f64, f64),
    /// Whether those values lie within the attainable bounds (see [`ValueBounds`]); when not,
    /// the evaluation is unstable and this iteration's policy is rejected.
    pub in_bounds: bool,
    /// Fraction of the last accepted improvement's changes that the evaluated policy applied
    /// (1 = a full policy-iteration step; halved after every rejected collocation evaluation).
    pub step: f64,
    /// Iterations of the chain's sparse solver (0 for the LUs).
    pub solver_iterations: usize,
    /// Stored entries per row of the evaluated system (N for the dense collocation).
    pub nonzeros_per_row: f64,
    /// Wall-clock split: `assembly_s` is the improvement (fused with the next assembly).
    pub times: PhaseTimes,
}

/// How policy iteration ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// The improvement changed no action, and that policy's evaluation was accepted.
    PolicyStable,
    /// `max_iterations` evaluations were done.
    MaxIterations,
    /// The cancel flag was set; the policy is the last evaluated one (v = 0 if none).
    Cancelled,
    /// An evaluation left the attainable value bounds and could not be mended (collocation:
    /// even a step of [`MIN_STEP`] of the last accepted improvement did, or the policy settled
    /// on values outside them); the policy is the last one that evaluated inside them, if any.
    UnstableEvaluation,
}

impl Termination {
    /// Whether policy iteration converged with accepted evaluations.
    pub fn converged(self) -> bool {
        self == Termination::PolicyStable
    }

    /// A sentence for a job's status detail.
    pub fn detail(self, iterations: usize) -> String {
        match self {
            Termination::PolicyStable => {
                format!("policy iteration converged in {iterations} iterations")
            }
            Termination::MaxIterations => format!(
                "policy iteration did not converge: stopped at max_iterations ({iterations}); the policy is the greedy one under the last evaluation"
            ),
            Termination::Cancelled => "policy iteration was cancelled".into(),
            Termination::UnstableEvaluation => format!(
                "policy iteration did not converge: after {iterations} iterations the evaluation left the attainable values; the policy is the last one evaluated within them"
            ),
        }
    }
}

/// Values a policy can attain, from the rewards and the Dirichlet values (§4.4): every return
/// is a convex combination of `R/(1−γ)` and pinned values, so
/// `min(R_min/(1−γ), T_min) ≤ V ≤ max(R_max/(1−γ), T_max)`. An evaluation outside these bounds
/// by more than [`BOUND_SLACK`] of their width is the collocation of §4.3 failing (it does for
/// drift fields that jump between neighbouring supporting states), not a property of the policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValueBounds {
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
}

/// Allowed overshoot of [`ValueBounds`], as a fraction of `hi − lo`: the kernel expansion's own
/// approximation error near the edge of the support overshoots a little.
pub const BOUND_SLACK: f64 = 0.25;

/// The smallest fraction of an improvement's changes tried after rejected evaluations.
pub const MIN_STEP: f64 = 1.0 / 64.0;

impl ValueBounds {
    /// From the finite rewards of available pairs and the Dirichlet values.
    pub(crate) fn of(prep: &PreparedProblem) -> Self {
        let (mut r_lo, mut r_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (r, st) in prep.reward.iter().zip(&prep.status) {
            if *st != PairStatus::Unavailable && r.is_finite() {
                r_lo = r_lo.min(*r);
                r_hi = r_hi.max(*r);
            }
        }
        let scale = 1.0 / (1.0 - prep.gamma);
        let (mut lo, mut hi) = (r_lo * scale, r_hi * scale);
        let pinned = prep
            .terminal
            .iter()
            .flatten()
            .copied()
            .chain(prep.halt.map(|(_, v)| v));
        for v in pinned {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        Self { lo, hi }
    }

    /// Whether `range` lies within the bounds widened by [`BOUND_SLACK`].
    pub fn admits(&self, range: (f64, f64)) -> bool {
        if !(self.lo.is_finite() && self.hi.is_finite()) {
            return true;
        }
        let slack = BOUND_SLACK * (self.hi - self.lo).max(f64::MIN_POSITIVE);
        range.0 >= self.lo - slack && range.1 <= self.hi + slack
    }
}

/// The result of [`PolicyIteration::run`].
#[derive(Debug)]
pub struct PlanOutcome {
    /// The policy: last α and the greedy actions under it.
    pub policy: Policy,
    /// Why the loop stopped.
    pub termination: Termination,
    /// One report per completed iteration.
    pub reports: Vec<IterationReport>,
    /// Seconds spent assembling the first B (before any solve).
    pub initial_assembly_s: f64,
    /// How far one step moves, in lengthscales, under the returned policy (see [`StepScale`]).
    pub step_scale: StepScale,
    /// The chain's diagnostics under the returned policy (chain evaluation only).
    pub chain: Option<ChainDiagnostics>,
    /// How well the data overlaps each action at the supporting states (docs/design.md §3.4).
    pub overlap: Vec<ActionOverlap>,
    /// How precise each action's μ is at the supporting states (docs/design.md §3.5).
    pub precision: Vec<ActionPrecision>,
}

/// One step's displacement against the kernel's lengthscale, per state dimension, under a policy:
/// `√σ_kk / l_k` at each generator row (σ the raw second moment, so the drift is included).
/// The second-order expansion of §4.3 replaces `E v(s + Δ)` by its Taylor polynomial, which is
/// only accurate while a step stays well inside one lengthscale; a ratio near or above 1 means the
/// evaluation's premise fails on this problem, whatever the estimator.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StepScale {
    /// Root mean square over the generator rows, per dimension.
    pub rms: Vec<f64>,
    /// Largest over the generator rows, per dimension.
    pub max: Vec<f64>,
}

impl StepScale {
    /// Over the rows that are generator rows for the actions `pi`.
    pub(crate) fn of(prep: &PreparedProblem, pi: &[usize]) -> Self {
        let (d, a) = (prep.d, prep.a);
        let l = prep.kernel.lengthscales();
        let (mut sum, mut max, mut rows) = (vec![0.0; d], vec![0.0f64; d], 0usize);
        for (i, &act) in pi.iter().enumerate() {
            let p = i * a + act;
            if prep.terminal[i].is_some() || prep.status[p] != PairStatus::Known {
                continue;
            }
            rows += 1;
            for k in 0..d {
                let r2 = prep.sigma_w[p * d * d + k * d + k].max(0.0) / (l[k] * l[k]);
                sum[k] += r2;
                max[k] = max[k].max(r2.sqrt());
            }
        }
        let rms = sum
            .iter()
            .map(|s| (s / rows.max(1) as f64).sqrt())
            .collect();
        Self { rms, max }
    }
}

/// The kernel diffusion-MDP policy-iteration solver (§4.3–§4.5).
pub struct PolicyIteration;

/// The improvement score of action `act` at state i (§4.4, §4.5); None when unavailable.
fn score(prep: &PreparedProblem, i: usize, act: usize, der: &ValueDerivatives) -> Option<f64> {
    let (a, d) = (prep.a, prep.d);
    let p = i * a + act;
    match prep.status[p] {
        PairStatus::Unavailable => None,
        PairStatus::Unknown => {
            let (kappa, v_halt) = prep.halt.unwrap_or((0.0, 0.0));
            Some(unknown_score(
                prep.reward[p],
                kappa,
                prep.gamma,
                v_halt,
                der.v,
            ))
        }
        PairStatus::Known => Some(generator_score(
            prep.reward[p],
            &prep.mu_w[p * d..(p + 1) * d],
            &prep.sigma_w[p * d * d..(p + 1) * d * d],
            der,
            d,
            prep.gamma,
        )),
    }
}

/// The best action at state i under `der` (None = v ≡ 0) and the Dirichlet decision (§4.4, §4.5).
///
/// `current` is the policy being improved: its action at i is kept unless another action of the
/// same class (known/unknown) beats it by more than `tolerance · max(|Q_best|, |Q_current|)`
/// (Q = score + γv). This is the standard policy-iteration safeguard against cycling between
/// near-tied actions whose scores differ only by the solve's rounding and the kernel
/// approximation's noise; with `tolerance = 0` a strictly better action always wins.
fn choose(
    prep: &PreparedProblem,
    i: usize,
    der: Option<&ValueDerivatives>,
    initial: Option<&[usize]>,
    current: Option<(&[usize], f64)>,
) -> RowChoice {
    let a = prep.a;
    let zero = ValueDerivatives::ZERO;
    let der = der.unwrap_or(&zero);
    // Known actions dominate unknown ones (see `pessimism` module docs); `best[0]` is the best
    // known action, `best[1]` the best unknown one.
    let mut best: [Option<(usize, f64)>; 2] = [None, None];
    let mut current_score: Option<(usize, usize, f64)> = None;
    for act in 0..a {
        let p = i * a + act;
        let slot = usize::from(prep.status[p] == PairStatus::Unknown);
        let Some(score) = score(prep, i, act, der) else {
            continue;
        };
        if current.is_some_and(|(pi, _)| pi[i] == act) {
            current_score = Some((act, slot, score));
        }
        if best[slot].is_none_or(|(_, b)| score > b) {
            best[slot] = Some((act, score));
        }
    }
    let winner = best[0].map(|b| (b, 0)).or(best[1].map(|b| (b, 1)));
    let mut action = winner.map_or(0, |((x, _), _)| x);
    if let (Some(((_, best_score), best_slot)), Some((cur, cur_slot, cur_score)), Some((_, tol))) =
        (winner, current_score, current)
    {
        let scale = (best_score + prep.gamma * der.v)
            .abs()
            .max((cur_score + prep.gamma * der.v).abs());
        if best_slot == cur_slot && best_score - cur_score <= tol * scale {
            action = cur;
        }
    }
    if let Some(init) = initial {
        if init[i] < a && prep.status[i * a + init[i]] != PairStatus::Unavailable {
            action = init[i];
        }
    }
    if let Some(value) = prep.terminal[i] {
        return RowChoice::Dirichlet { action, value };
    }
    match (prep.status[i * a + action], prep.halt) {
        (PairStatus::Unknown, Some((_, v_halt))) => RowChoice::Dirichlet {
            action,
            value: v_halt,
        },
        _ => RowChoice::Generator { action },
    }
}

fn halted(prep: &PreparedProblem, choices: &[RowChoice]) -> usize {
    choices
        .iter()
        .enumerate()
        .filter(|(i, c)| prep.terminal[*i].is_none() && matches!(c, RowChoice::Dirichlet { .. }))
        .count()
}

/// The last policy whose evaluation stayed within [`ValueBounds`], and its improvement.
struct Accepted {
    /// α of its evaluation.
    alpha: Vec<f64>,
    /// The policy.
    from: Vec<usize>,
    /// The greedy policy under its value.
    proposed: Vec<usize>,
    /// Score gain of `proposed` over `from` at each state (∞ when the class changes).
    gains: Vec<f64>,
}

/// How much the improvement's choice `to` beats `from` at state i; ∞ when one of them is
/// unavailable or their known/unknown classes differ (known actions dominate, §4.5).
fn improvement_gain(
    prep: &PreparedProblem,
    i: usize,
    der: &ValueDerivatives,
    from: usize,
    to: usize,
) -> f64 {
    if from == to {
        return 0.0;
    }
    let class = |act: usize| prep.status[i * prep.a + act];
    match (score(prep, i, to, der), score(prep, i, from, der)) {
        (Some(new), Some(old)) if class(to) == class(from) => new - old,
        _ => f64::INFINITY,
    }
}

/// What one step concluded about the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Verdict {
    /// The policy changed; iterate again.
    Improved,
    /// The policy did not change and its evaluation was accepted.
    Stable,
    /// The evaluation left the attainable values and cannot be mended.
    Unstable,
}

/// One evaluation-and-improvement step's report and verdict.
pub(crate) struct StepReport {
    pub report: IterationReport,
    pub verdict: Verdict,
}

/// One policy-iteration step (evaluate the current policy, improve it); the driver loop owns
/// cancellation, progress and termination.
pub(crate) trait Step {
    /// Evaluate and improve; `iteration` is 1-based.
    fn step(&mut self, iteration: usize) -> Result<StepReport, PlanError>;
    /// The policy to return after the loop ended with `termination`.
    fn finish(self, termination: Termination) -> Result<PlanOutcome, PlanError>;
}

/// The driver loop: step until stable, unstable, `max_iterations` or `cancel`.
fn drive<S: Step>(
    mut step: S,
    max_iterations: usize,
    observer: &mut dyn FnMut(&IterationReport),
    cancel: &CancelFlag,
) -> Result<PlanOutcome, PlanError> {
    let mut reports = Vec::new();
    let mut termination = Termination::MaxIterations;
    for iteration in 1..=max_iterations {
        if cancel.is_cancelled() {
            termination = Termination::Cancelled;
            break;
        }
        let StepReport { report, verdict } = step.step(iteration)?;
        observer(&report);
        reports.push(report);
        match verdict {
            Verdict::Improved => {}
            Verdict::Stable => {
                termination = Termination::PolicyStable;
                break;
            }
            Verdict::Unstable => {
                termination = Termination::UnstableEvaluation;
                break;
            }
        }
    }
    let mut outcome = step.finish(termination)?;
    outcome.reports = reports;
    Ok(outcome)
}

/// A rayon pool of `threads` workers (0 = one per core) for the planner's compute.
fn compute_pool(threads: usize) -> Result<rayon::ThreadPool, PlanError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("causalnav-plan-{i}"))
        .build()
        .map_err(|e| PlanError::PolicyBuild(format!("compute pool: {e}")))
}

impl PolicyIteration {
    /// Plan: evaluate, improve, repeat until stable, `max_iterations`, or `cancel` (§4.4), in a
    /// compute pool of `settings.threads` workers. `observer` sees every iteration's report as it
    /// completes.
    pub fn run(
        problem: &PlanProblem,
        settings: &ValidPlannerSettings,
        observer: &mut (dyn FnMut(&IterationReport) + Send),
        cancel: &CancelFlag,
    ) -> Result<PlanOutcome, PlanError> {
        let pool = compute_pool(settings.threads)?;
        pool.install(|| {
            let prep = PreparedProblem::new(problem, settings)?;
            for i in 0..prep.n {
                let usable =
                    (0..prep.a).any(|x| prep.status[i * prep.a + x] != PairStatus::Unavailable);
                if !usable && prep.terminal[i].is_none() {
                    return Err(PlanError::NoAvailableAction { state: i });
                }
            }
            match settings.evaluation {
                Evaluation::Chain => drive(
                    ChainStep::new(problem, settings, prep)?,
                    settings.max_iterations,
                    observer,
                    cancel,
                ),
                Evaluation::Collocation if prep.failure.is_some() => {
                    Err(PlanError::FailureNeedsChain)
                }
                Evaluation::Collocation => drive(
                    CollocationStep::new(problem, settings, prep),
                    settings.max_iterations,
                    observer,
                    cancel,
                ),
            }
        })
    }
}

/// The collocation step (§4.3): the dense solve, the improvement fused into the next assembly,
/// and the bounded-evaluation back-off of §4.4.
struct CollocationStep<'p> {
    problem: &'p PlanProblem,
    settings: &'p ValidPlannerSettings,
    prep: PreparedProblem,
    sys: DenseSystem,
    pi: Vec<usize>,
    bounds: ValueBounds,
    accepted: Option<Accepted>,
    last_in_bounds: bool,
    step: f64,
    last_take: usize,
    initial_assembly_s: f64,
}

impl<'p> CollocationStep<'p> {
    fn new(
        problem: &'p PlanProblem,
        settings: &'p ValidPlannerSettings,
        prep: PreparedProblem,
    ) -> Self {
        let mut sys = DenseSystem::new(prep.n);
        let t0 = Instant::now();
        let initial = problem.initial_policy.as_deref();
        sys.assemble(&prep, false, &|i, _| choose(&prep, i, None, initial, None));
        let initial_assembly_s = t0.elapsed().as_secs_f64();
        let pi: Vec<usize> = sys.choices().iter().map(RowChoice::action).collect();
        let bounds = ValueBounds::of(&prep);
        Self {
            problem,
            settings,
            prep,
            sys,
            pi,
            bounds,
            accepted: None,
            last_in_bounds: true,
            step: 1.0,
            last_take: usize::MAX,
            initial_assembly_s,
        }
    }
}

impl Step for CollocationStep<'_> {
    fn step(&mut self, iteration: usize) -> Result<StepReport, PlanError> {
        let prep = &self.prep;
        let mut times = PhaseTimes::default();
        let residual = self
            .sys
            .solve(iteration, self.settings.residual_tolerance, &mut times)?;
        let t = Instant::now();
        let alpha = self.sys.alpha().to_vec();
        let values: Vec<AtomicU64> = (0..prep.n).map(|_| AtomicU64::new(0)).collect();
        let gains: Vec<AtomicU64> = (0..prep.n).map(|_| AtomicU64::new(0)).collect();
        let pi = &self.pi;
        let current = (pi.as_slice(), self.settings.improvement_tolerance);
        self.sys.assemble(prep, true, &|i, der| {
            let choice = choose(prep, i, der, None, Some(current));
            if let Some(der) = der {
                let v = der.v + prep.lambda * alpha[i];
                values[i].store(v.to_bits(), Ordering::Relaxed);
                let gain = improvement_gain(prep, i, der, pi[i], choice.action());
                gains[i].store(gain.to_bits(), Ordering::Relaxed);
            }
            choice
        });
        times.assembly_s = t.elapsed().as_secs_f64();
        let values = values.into_iter().map(|x| f64::from_bits(x.into_inner()));
        let value_range = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
        self.last_in_bounds = self.bounds.admits(value_range);
        let new_pi: Vec<usize> = self.sys.choices().iter().map(RowChoice::action).collect();
        let mut report = IterationReport {
            iteration,
            changed: 0,
            residual,
            halted: halted(prep, self.sys.choices()),
            value_range,
            in_bounds: self.last_in_bounds,
            step: self.step,
            solver_iterations: 0,
            nonzeros_per_row: prep.n as f64,
            times,
        };
        // Until some evaluation has been within bounds there is nothing to fall back to,
        // and the step is a plain policy-iteration step.
        let fallback = if self.last_in_bounds {
            None
        } else {
            self.accepted.as_ref()
        };
        let Some(acc) = fallback else {
            let changed = self.pi.iter().zip(&new_pi).filter(|(x, y)| x != y).count();
            report.changed = changed;
            if self.last_in_bounds {
                self.accepted = Some(Accepted {
                    alpha,
                    from: self.pi.clone(),
                    proposed: new_pi.clone(),
                    gains: gains
                        .into_iter()
                        .map(|x| f64::from_bits(x.into_inner()))
                        .collect(),
                });
            }
            self.step = 1.0;
            self.last_take = usize::MAX;
            self.pi = new_pi;
            // A policy that settles on values outside the attainable bounds has not converged.
            let verdict = match (changed, self.last_in_bounds) {
                (0, true) => Verdict::Stable,
                (0, false) => Verdict::Unstable,
                _ => Verdict::Improved,
            };
            return Ok(StepReport { report, verdict });
        };
        // The evaluation is unstable: go back to the last accepted policy and apply a
        // smaller share of its improvement, the largest gains first. Changing any subset of
        // states to greedy actions is still an improvement step (§4.4).
        self.step *= 0.5;
        let mut changes: Vec<usize> = (0..prep.n)
            .filter(|&i| acc.from[i] != acc.proposed[i])
            .collect();
        changes.sort_by(|&x, &y| acc.gains[y].total_cmp(&acc.gains[x]));
        let take = ((changes.len() as f64 * self.step).ceil() as usize).max(1);
        report.changed = take.min(changes.len());
        if self.step < MIN_STEP || take >= self.last_take {
            return Ok(StepReport {
                report,
                verdict: Verdict::Unstable,
            });
        }
        self.last_take = take;
        let mut trial = acc.from.clone();
        for &i in changes.iter().take(take) {
            trial[i] = acc.proposed[i];
        }
        self.sys.assemble(prep, false, &|i, _| {
            choose(prep, i, None, Some(&trial), None)
        });
        self.pi = trial;
        Ok(StepReport {
            report,
            verdict: Verdict::Improved,
        })
    }

    fn finish(self, termination: Termination) -> Result<PlanOutcome, PlanError> {
        let (problem, settings, prep) = (self.problem, self.settings, &self.prep);
        let policy = match (&self.accepted, self.last_in_bounds) {
            (Some(acc), false) => {
                Policy::from_collocation(problem, settings, prep, &acc.alpha, acc.proposed.clone())?
            }
            _ => Policy::from_collocation(problem, settings, prep, self.sys.alpha(), self.pi)?,
        };
        let step_scale = StepScale::of(prep, policy.actions_at_support());
        Ok(PlanOutcome {
            policy,
            termination,
            reports: Vec::new(),
            initial_assembly_s: self.initial_assembly_s,
            step_scale,
            chain: None,
            overlap: self.problem.moments.overlap(),
            precision: self.problem.moments.precision(),
        })
    }
}
