//! Policy iteration (§4.4): one driver loop with an observer, a cancel flag and one termination
//! enum; evaluation is the dense solve of §4.3, improvement is fused into the next assembly.
use super::error::PlanError;
use super::kernel::ValueDerivatives;
use super::pessimism::{unknown_score, PairStatus};
use super::policy::{generator_score, Policy};
use super::problem::{PlanProblem, PreparedProblem};
use super::settings::PlannerSettings;
use super::system::{DenseSystem, PhaseTimes, RowChoice};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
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
    /// (1 = a full policy-iteration step; halved after every rejected evaluation).
    pub step: f64,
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
    /// Even a step of [`MIN_STEP`] of the last accepted improvement evaluated outside the
    /// attainable value bounds; the policy is the last one that evaluated inside them.
    UnstableEvaluation,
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
    /// How far one step moves, in lengthscales, under the returned policy (see [`StepScale`]).
    pub step_scale: StepScale,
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
    fn of(prep: &PreparedProblem, pi: &[usize]) -> Self {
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
        let bounds = ValueBounds::of(&prep);
        let mut accepted: Option<Accepted> = None;
        let mut last_in_bounds = true;
        let mut step = 1.0;
        let mut last_take = usize::MAX;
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
            let alpha = sys.alpha().to_vec();
            let values: Vec<AtomicU64> = (0..prep.n).map(|_| AtomicU64::new(0)).collect();
            let gains: Vec<AtomicU64> = (0..prep.n).map(|_| AtomicU64::new(0)).collect();
            let current = (pi.as_slice(), settings.improvement_tolerance);
            sys.assemble(&prep, true, &|i, der| {
                let choice = choose(&prep, i, der, None, Some(current));
                if let Some(der) = der {
                    let v = der.v + prep.lambda * alpha[i];
                    values[i].store(v.to_bits(), Ordering::Relaxed);
                    let gain = improvement_gain(&prep, i, der, pi[i], choice.action());
                    gains[i].store(gain.to_bits(), Ordering::Relaxed);
                }
                choice
            });
            times.assembly_s = t.elapsed().as_secs_f64();
            let values = values.into_iter().map(|x| f64::from_bits(x.into_inner()));
            let value_range = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
            last_in_bounds = bounds.admits(value_range);
            let new_pi: Vec<usize> = sys.choices().iter().map(RowChoice::action).collect();
            let mut report = IterationReport {
                iteration,
                changed: 0,
                residual,
                halted: halted(&prep, sys.choices()),
                value_range,
                in_bounds: last_in_bounds,
                step,
                times,
            };
            // Until some evaluation has been within bounds there is nothing to fall back to,
            // and the step is a plain policy-iteration step.
            let fallback = if last_in_bounds {
                None
            } else {
                accepted.as_ref()
            };
            let Some(acc) = fallback else {
                let changed = pi.iter().zip(&new_pi).filter(|(x, y)| x != y).count();
                report.changed = changed;
                observer(&report);
                reports.push(report);
                if last_in_bounds {
                    accepted = Some(Accepted {
                        alpha,
                        from: pi.clone(),
                        proposed: new_pi.clone(),
                        gains: gains
                            .into_iter()
                            .map(|x| f64::from_bits(x.into_inner()))
                            .collect(),
                    });
                }
                step = 1.0;
                last_take = usize::MAX;
                pi = new_pi;
                if changed == 0 {
                    termination = Termination::PolicyStable;
                    break;
                }
                continue;
            };
            // The evaluation is unstable: go back to the last accepted policy and apply a
            // smaller share of its improvement, the largest gains first. Changing any subset of
            // states to greedy actions is still an improvement step (§4.4).
            step *= 0.5;
            let mut changes: Vec<usize> = (0..prep.n)
                .filter(|&i| acc.from[i] != acc.proposed[i])
                .collect();
            changes.sort_by(|&x, &y| acc.gains[y].total_cmp(&acc.gains[x]));
            let take = ((changes.len() as f64 * step).ceil() as usize).max(1);
            report.changed = take.min(changes.len());
            observer(&report);
            reports.push(report);
            if step < MIN_STEP || take >= last_take {
                termination = Termination::UnstableEvaluation;
                break;
            }
            last_take = take;
            let mut trial = acc.from.clone();
            for &i in changes.iter().take(take) {
                trial[i] = acc.proposed[i];
            }
            sys.assemble(&prep, false, &|i, _| {
                choose(&prep, i, None, Some(&trial), None)
            });
            pi = trial;
        }
        let policy = match (&accepted, last_in_bounds) {
            (Some(acc), false) => {
                Policy::from_plan(problem, settings, &prep, &acc.alpha, acc.proposed.clone())?
            }
            _ => Policy::from_plan(problem, settings, &prep, sys.alpha(), pi)?,
        };
        let step_scale = StepScale::of(&prep, policy.actions_at_support());
        Ok(PlanOutcome {
            policy,
            termination,
            reports,
            initial_assembly_s,
            step_scale,
        })
    }
}
