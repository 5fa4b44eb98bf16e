//! The six model-based methods on the field test (docs/design.md §3, §4): moments learned from
//! the operator's logs with the map's slope as the feature, planned per leg with a goal reward
//! (§4.6) on supporting states whose features come from the map (`SupportFeature::Map`, §2.2),
//! optionally with MOReL pessimism (§4.5), evaluated by the chain (§4.8).
use causalnav_core::estimate::{Dataset, EstimatorKind, EstimatorSettings};
use causalnav_core::pipeline::{learn_and_plan, map_support, PipelineError, SupportFeature};
use causalnav_core::plan::{
    ChainSettings, Evaluation, GoalReward, GoalShape, PairStatus, Pessimism, PessimismKind,
    PlannerSettings, Policy, RewardSpec, SupportLayout, SupportSpec, Termination,
};
use causalnav_core::terrain::ElevationMap;
use causalnav_core::CancelFlag;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use thiserror::Error;

/// Planner settings shared by every method and leg (docs/design.md §4.9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OffroadPlanning {
    /// Lattice spacing in x and y, m.
    pub spacing_m: f64,
    /// How far the support reaches beyond the leg's two waypoints, m (room for detours).
    pub margin_m: f64,
    /// Supporting headings (evenly over the circle).
    pub headings: usize,
    /// Supporting speeds, m/s, evenly spaced. The lowest is rest (0): every trial starts
    /// there, so the lattice needs that row, and nothing below it, since failures are learned
    /// as a probability (docs/design.md §3.6) and no longer leave through a speed face. The
    /// highest lies one spacing above the fast command, so that fast driving's own noise stays
    /// inside; the speed faces reflect (`clamp`), as no speed is beyond either.
    pub speeds: Vec<f64>,
    /// Discount per control step.
    pub gamma: f64,
    /// Cost per control step outside the goal (time).
    pub step_cost: f64,
    /// Value of reaching the waypoint.
    pub arrival: f64,
    /// Radius of the goal ball in (x, y), m.
    pub goal_radius_m: f64,
    /// Value of a failure (a tip or stall): the chain's failure column (§4.8), the out column
    /// (leaving the leg's planning area) and MOReL's V_halt.
    pub failure_value: f64,
    /// Supporting states at a slope above this count as steep in the failure diagnostics
    /// (`plans.json`): the operator's steep threshold.
    pub steep_slope: f64,
    /// Supporting states at a slope below this count as flat in the failure diagnostics.
    pub flat_slope: f64,
    /// Extra reward terms (evalexpr over state, feature and action-parameter names, §4.6);
    /// empty by default, so that only learned dynamics tell the methods apart.
    pub terms: Vec<String>,
    /// Policy-iteration cap.
    pub max_iterations: usize,
    /// The planner's evaluation.
    pub evaluation: Evaluation,
    /// Estimator settings except the kind.
    pub estimator: EstimatorSettings,
    /// MOReL's unknown test (ε = one spacing by default, n_min).
    pub morel_n_min: usize,
}

impl Default for OffroadPlanning {
    fn default() -> Self {
        Self {
            spacing_m: 1.5,
            margin_m: 7.0,
            headings: 12,
            speeds: vec![0.0, 0.65, 1.3, 1.95, 2.6],
            gamma: 0.99,
            step_cost: 1.0,
            arrival: 100.0,
            goal_radius_m: 1.0,
            failure_value: -300.0,
            steep_slope: 0.2,
            flat_slope: 0.08,
            terms: Vec::new(),
            max_iterations: 30,
            evaluation: Evaluation::Chain,
            estimator: EstimatorSettings {
                // Body-frame shifts depend on speed and slope, not on where the robot is or
                // which way it faces (§3.1, §3.2): the metric is (v, slope).
                exclude: vec!["x".into(), "y".into(), "heading".into()],
                ..EstimatorSettings::default()
            },
            morel_n_min: 5,
        }
    }
}

/// A planner that could not be built or solved (docs/design.md §4).
#[derive(Debug, Error)]
pub enum PlanningError {
    /// Estimation or planning failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// The leg or settings are unusable.
    #[error("offroad planning: {0}")]
    Settings(String),
}

/// A solved leg (docs/design.md §4.10).
#[derive(Debug)]
pub struct PlannedLeg {
    /// The policy.
    pub policy: Policy,
    /// How policy iteration ended.
    pub termination: Termination,
    /// Iterations run.
    pub iterations: usize,
    /// Supporting states (none is terminal: the goal ball absorbs through the reward).
    pub support: usize,
    /// Non-terminal supporting states whose chosen action is unknown (MOReL's HALT rows).
    pub halted: usize,
    /// Mean transition mass that leaves the support under the policy (chain).
    pub mean_out_mass: f64,
    /// What the plan learned about failures.
    pub failure: FailureDiagnostics,
}

/// The learned failure probability (docs/design.md §3.6) of one plan, summarised where the
/// hazard is (steep supporting states) and where it is not (flat ones), for the fast and the
/// slow speed command, over the known pairs only (an unknown or unavailable pair carries no
/// probability, so MOReL's means are its base estimator's on the pairs it trusts); NaN where
/// the plan modelled no failure or no pair qualifies.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FailureDiagnostics {
    /// Mean per-step failure probability of the fast actions at steep supporting states.
    pub fast_steep: f64,
    /// Largest of those.
    pub fast_steep_max: f64,
    /// Mean per-step failure probability of the slow actions at steep supporting states.
    pub slow_steep: f64,
    /// Mean per-step failure probability of the fast actions at flat supporting states.
    pub fast_flat: f64,
    /// Steep supporting states.
    pub steep_states: usize,
    /// Known (steep state, fast action) pairs the fast-steep figures average over.
    pub fast_steep_pairs: usize,
    /// The chain's mean per-transition failure mass under the policy.
    pub mean_failure_mass: f64,
    /// The largest.
    pub max_failure_mass: f64,
    /// The failure column's value.
    pub failure_value: Option<f64>,
}

/// The failure diagnostics of `policy` (see [`FailureDiagnostics`]).
fn failure_diagnostics(
    policy: &Policy,
    chain: Option<&causalnav_core::plan::ChainDiagnostics>,
    s: &OffroadPlanning,
) -> FailureDiagnostics {
    let speed = |a: &causalnav_core::estimate::ActionSpec| a.params[0];
    let acts = policy.actions();
    let v_hi = acts.iter().map(speed).fold(f64::NEG_INFINITY, f64::max);
    let v_lo = acts.iter().map(speed).fold(f64::INFINITY, f64::min);
    let fast: Vec<usize> = (0..acts.len())
        .filter(|&a| speed(&acts[a]) == v_hi)
        .collect();
    let slow: Vec<usize> = (0..acts.len())
        .filter(|&a| speed(&acts[a]) == v_lo)
        .collect();
    let slope = policy.support_feature();
    let steep: Vec<usize> = (0..policy.len())
        .filter(|&i| slope[i] > s.steep_slope)
        .collect();
    let flat: Vec<usize> = (0..policy.len())
        .filter(|&i| slope[i] < s.flat_slope)
        .collect();
    let status = policy.pair_status();
    let known = |i: usize, a: usize| status.get(i * acts.len() + a) == Some(&PairStatus::Known);
    let ps = |states: &[usize], actions: &[usize]| -> Vec<f64> {
        states
            .iter()
            .flat_map(|&i| {
                actions
                    .iter()
                    .filter(move |&&a| known(i, a))
                    .filter_map(move |&a| policy.failure_probability(i, a))
            })
            .collect()
    };
    let mean = |v: Vec<f64>| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let fs = ps(&steep, &fast);
    FailureDiagnostics {
        fast_steep_pairs: fs.len(),
        fast_steep_max: fs.iter().copied().fold(f64::NAN, f64::max),
        fast_steep: mean(fs),
        slow_steep: mean(ps(&steep, &slow)),
        fast_flat: mean(ps(&flat, &fast)),
        steep_states: steep.len(),
        mean_failure_mass: chain.map_or(f64::NAN, |c| c.mean_failure_mass),
        max_failure_mass: chain.map_or(f64::NAN, |c| c.max_failure_mass),
        failure_value: policy.failure_value(),
    }
}

/// Bounds of one dimension as a lattice through `at` with spacing `h` covering [lo, hi]
/// (so the waypoint is a supporting state and the goal ball always holds one).
fn lattice_through(at: f64, lo: f64, hi: f64, h: f64) -> ([f64; 2], usize) {
    let below = ((at - lo) / h).ceil().max(0.0);
    let above = ((hi - at) / h).ceil().max(0.0);
    (
        [at - below * h, at + above * h],
        (below + above) as usize + 1,
    )
}

impl OffroadPlanning {
    /// The supporting grid of the leg `from → to` inside `map`: (bounds, shape).
    pub fn leg_grid(
        &self,
        from: [f64; 2],
        to: [f64; 2],
        map: &ElevationMap,
    ) -> (Vec<[f64; 2]>, Vec<usize>) {
        let [x0, x1, y0, y1] = map.geometry().extent();
        let inside = 0.6;
        let (bx, nx) = lattice_through(
            to[0],
            (from[0].min(to[0]) - self.margin_m).max(x0 + inside),
            (from[0].max(to[0]) + self.margin_m).min(x1 - inside),
            self.spacing_m,
        );
        let (by, ny) = lattice_through(
            to[1],
            (from[1].min(to[1]) - self.margin_m).max(y0 + inside),
            (from[1].max(to[1]) + self.margin_m).min(y1 - inside),
            self.spacing_m,
        );
        // Shrink by whole spacings so the lattice stays on the map.
        let shrink = |b: [f64; 2], n: usize, lo: f64, hi: f64| {
            let (mut b, mut n) = (b, n);
            while b[0] < lo && n > 2 {
                b[0] += self.spacing_m;
                n -= 1;
            }
            while b[1] > hi && n > 2 {
                b[1] -= self.spacing_m;
                n -= 1;
            }
            (b, n)
        };
        let (bx, nx) = shrink(bx, nx, x0, x1);
        let (by, ny) = shrink(by, ny, y0, y1);
        let lo_v = self.speeds.first().copied().unwrap_or(0.0);
        let hi_v = self.speeds.last().copied().unwrap_or(1.0);
        let pi = std::f64::consts::PI;
        (
            vec![bx, by, [-pi, pi], [lo_v, hi_v]],
            vec![nx, ny, self.headings.max(2), self.speeds.len().max(2)],
        )
    }
}

/// Plan the leg `from → to` on `map` from `data` with `kind`, with or without MOReL
/// (docs/design.md §3–§4, §4.5).
pub fn plan_leg(
    data: &Arc<Dataset>,
    map: &ElevationMap,
    kind: EstimatorKind,
    morel: bool,
    from: [f64; 2],
    to: [f64; 2],
    s: &OffroadPlanning,
) -> Result<PlannedLeg, PlanningError> {
    let (bounds, shape) = s.leg_grid(from, to, map);
    let n: usize = shape.iter().product();
    let est = EstimatorSettings {
        estimator: kind,
        ..s.estimator.clone()
    };
    let planner = PlannerSettings {
        evaluation: s.evaluation,
        chain: ChainSettings {
            // Leaving the leg's planning area is as bad as failing (the trial would be lost),
            // and a learned failure goes to its own column at the same value (§4.8). A failed
            // step is counted once: its row's next state is where the robot ended up, which
            // stays on the lattice, and only the terminal mark carries the failure.
            out_value: Some(s.failure_value),
            failure_value: Some(s.failure_value),
            // The x and y faces are the planning area's edge and absorb; the speed faces
            // reflect: rest is the lowest speed, and the top row lies above every command.
            clamp: vec![false, false, false, true],
            ..ChainSettings::default()
        },
        support: SupportSpec {
            layout: SupportLayout::Grid,
            n,
            shape: Some(shape),
            bounds: Some(bounds),
            margin: 0.0,
            ..SupportSpec::default()
        },
        gamma: s.gamma,
        max_iterations: s.max_iterations,
        reward: RewardSpec::Goal(GoalReward {
            dims: vec!["x".into(), "y".into()],
            center: to.to_vec(),
            tolerance: vec![s.goal_radius_m, s.goal_radius_m],
            arrival: s.arrival,
            step_cost: s.step_cost,
            shape: GoalShape::Ball,
            terms: s.terms.clone(),
        }),
        pessimism: morel.then(|| Pessimism {
            kind: PessimismKind::Morel,
            epsilon: None,
            n_min: s.morel_n_min,
            // V_halt = −κ/(1−γ) = the failure value: an unknown pair is as bad as a tip.
            kappa: -s.failure_value * (1.0 - s.gamma),
        }),
        ..PlannerSettings::default()
    };
    let (planner, feature) = map_support(
        data,
        &planner,
        &SupportFeature::Map { value: Vec::new() },
        Some(map),
    )?;
    let outcome = learn_and_plan(
        Arc::clone(data),
        &est,
        &planner,
        &feature,
        None,
        &|_, _| {},
        CancelFlag::never(),
    )?;
    let status = outcome.policy.pair_status();
    let pi = outcome.policy.actions_at_support();
    let a = outcome.policy.actions().len();
    let halted = (0..pi.len())
        .filter(|&i| status.get(i * a + pi[i]) == Some(&PairStatus::Unknown))
        .count();
    let live = pi.len();
    let failure = failure_diagnostics(&outcome.policy, outcome.chain.as_ref(), s);
    Ok(PlannedLeg {
        termination: outcome.termination,
        iterations: outcome.reports.len(),
        support: live,
        halted,
        mean_out_mass: outcome.chain.as_ref().map_or(f64::NAN, |c| c.mean_out_mass),
        failure,
        policy: outcome.policy,
    })
}
