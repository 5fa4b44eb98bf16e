//! Policy iteration (§4.4): one driver loop with an observer, a cancel flag and one termination
//! enum; evaluation is the dense solve of §4.3, improvement is fused into the next assembly.
use super::error::PlanError;
use super::kernel::ValueDerivatives;
use super::pessimism::{unknown_score, PairStatus};
use super::policy::{generator_score, Policy};
use super::problem::{PlanProblem, PreparedProblem};
use super::settings::PlannerSettings;
use super::system::{DenseSystem, PhaseTimes, RowChoice};
use std::sync::atomic::{AtomicBool, Ordering};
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
    /// Wall-clock split: `assembly_s` is the improvement fused with the next B's assembly.
    pub times: PhaseTimes,
}

/// How policy iteration ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// The improvement changed no action.
    PolicyStable,
    /// `max_iterations` evaluations were done.
    MaxIterations,
    /// The cancel flag was set; the policy is the last evaluated one (v = 0 if none).
    Cancelled,
}

/// The result of [`PolicyIteration::run`].
#[derive(Debug, Clone)]
pub struct PlanOutcome {
    /// The policy: last α and the greedy actions under it.
    pub policy: Policy,
    /// Why the loop stopped.
    pub termination: Termination,
    /// One report per completed iteration.
    pub reports: Vec<IterationReport>,
    /// Seconds spent assembling the first B (before any solve).
    pub initial_assembly_s: f64,
}

/// The kernel diffusion-MDP policy-iteration solver (§4.3–§4.5).
pub struct PolicyIteration;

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
    let (a, d) = (prep.a, prep.d);
    let zero = ValueDerivatives::ZERO;
    let der = der.unwrap_or(&zero);
    // Known actions dominate unknown ones (see `pessimism` module docs); `best[0]` is the best
    // known action, `best[1]` the best unknown one.
    let mut best: [Option<(usize, f64)>; 2] = [None, None];
    let mut current_score: Option<(usize, usize, f64)> = None;
    for act in 0..a {
        let p = i * a + act;
        let slot = usize::from(prep.status[p] == PairStatus::Unknown);
        let score = match prep.status[p] {
            PairStatus::Unavailable => continue,
            PairStatus::Unknown => {
                let (kappa, v_halt) = prep.halt.unwrap_or((0.0, 0.0));
                unknown_score(prep.reward[p], kappa, prep.gamma, v_halt, der.v)
            }
            PairStatus::Known => generator_score(
                prep.reward[p],
                &prep.mu_w[p * d..(p + 1) * d],
                &prep.sigma_w[p * d * d..(p + 1) * d * d],
                der,
                d,
                prep.gamma,
            ),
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

impl PolicyIteration {
    /// Plan: evaluate, improve, repeat until stable, `max_iterations`, or `cancel` (§4.4).
    /// `observer` sees every iteration's report as it completes.
    pub fn run(
        problem: &PlanProblem,
        settings: &PlannerSettings,
        observer: &mut dyn FnMut(&IterationReport),
        cancel: &AtomicBool,
    ) -> Result<PlanOutcome, PlanError> {
        let prep = PreparedProblem::new(problem, settings)?;
        for i in 0..prep.n {
            let usable =
                (0..prep.a).any(|x| prep.status[i * prep.a + x] != PairStatus::Unavailable);
            if !usable && prep.terminal[i].is_none() {
                return Err(PlanError::NoAvailableAction { state: i });
            }
        }
        let mut sys = DenseSystem::new(prep.n);
        let t0 = Instant::now();
        let initial = problem.initial_policy.as_deref();
        sys.assemble(&prep, false, &|i, _| choose(&prep, i, None, initial, None));
        let initial_assembly_s = t0.elapsed().as_secs_f64();
        let mut pi: Vec<usize> = sys.choices().iter().map(RowChoice::action).collect();
        let mut reports = Vec::new();
        let mut termination = Termination::MaxIterations;
        for iteration in 1..=settings.max_iterations {
            if cancel.load(Ordering::Relaxed) {
                termination = Termination::Cancelled;
                break;
            }
            let mut times = PhaseTimes::default();
            let residual = sys.solve(iteration, settings.residual_tolerance, &mut times)?;
            let t = Instant::now();
            let current = (pi.as_slice(), settings.improvement_tolerance);
            sys.assemble(&prep, true, &|i, der| {
                choose(&prep, i, der, None, Some(current))
            });
            times.assembly_s = t.elapsed().as_secs_f64();
            let new_pi: Vec<usize> = sys.choices().iter().map(RowChoice::action).collect();
            let changed = pi.iter().zip(&new_pi).filter(|(x, y)| x != y).count();
            let report = IterationReport {
                iteration,
                changed,
                residual,
                halted: halted(&prep, sys.choices()),
                times,
            };
            observer(&report);
            reports.push(report);
            pi = new_pi;
            if changed == 0 {
                termination = Termination::PolicyStable;
                break;
            }
        }
        let policy = Policy::from_plan(problem, settings, &prep, sys.alpha(), pi)?;
        Ok(PlanOutcome {
            policy,
            termination,
            reports,
            initial_assembly_s,
        })
    }
}
