//! The six model-based methods on the field test (docs/design.md §3, §4): moments learned from
//! the operator's logs with the map's slope as the feature, planned per leg with a goal reward
//! (§4.6) on supporting states whose features come from the map (`SupportFeature::Map`, §2.2),
//! optionally with MOReL pessimism (§4.5), evaluated by the chain (§4.8).
use causalnav_core::estimate::{Dataset, EstimatorKind, EstimatorSettings};
use causalnav_core::pipeline::{
    learn_and_plan, map_support, support_states, PipelineError, SupportFeature,
};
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
    /// Supporting speeds, m/s: the lowest lies below rest and above the logged failure speed,
    /// so that a failure leaves through that face (docs/experiments/offroad.md); its supporting
    /// states (sliding backwards) are terminal at the failure value.
    pub speeds: Vec<f64>,
    /// Discount per control step.
    pub gamma: f64,
    /// Cost per control step outside the goal (time).
    pub step_cost: f64,
    /// Value of reaching the waypoint.
    pub arrival: f64,
    /// Radius of the goal ball in (x, y), m.
    pub goal_radius_m: f64,
    /// Value of a failure: the chain's out column (tips leave through the speed face, §4.8)
    /// and MOReL's V_halt.
    pub failure_value: f64,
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
            speeds: vec![-0.5, 0.12, 0.74, 1.36, 1.98, 2.6],
            gamma: 0.99,
            step_cost: 1.0,
            arrival: 100.0,
            goal_radius_m: 1.0,
            failure_value: -300.0,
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
    /// Supporting states that are not terminal.
    pub support: usize,
    /// Non-terminal supporting states whose chosen action is unknown (MOReL's HALT rows).
    pub halted: usize,
    /// Mean transition mass that leaves the support under the policy (chain).
    pub mean_out_mass: f64,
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
            out_value: Some(s.failure_value),
            // Every face absorbs: x and y faces are the planning area's edge, the low speed
            // face is where a logged failure goes, the high one lies beyond every speed.
            clamp: vec![false, false, false, false],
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
    // The lowest speed row is the failed state (the vehicle slides back): terminal, so that
    // no estimator is asked for moments where no robot drives and MOReL does not call it
    // unknown.
    let support = support_states(data, &planner.support).map_err(PipelineError::from)?;
    let v_fail = s.speeds.first().copied().unwrap_or(f64::NEG_INFINITY);
    let terminal: Vec<Option<f64>> = support
        .chunks_exact(4)
        .map(|st| (st[3] <= v_fail + 1e-9).then_some(s.failure_value))
        .collect();
    let outcome = learn_and_plan(
        Arc::clone(data),
        &est,
        &planner,
        &feature,
        Some(terminal.clone()),
        &|_, _| {},
        CancelFlag::never(),
    )?;
    let status = outcome.policy.pair_status();
    let pi = outcome.policy.actions_at_support();
    let a = outcome.policy.actions().len();
    let halted = (0..pi.len())
        .filter(|&i| terminal[i].is_none())
        .filter(|&i| status.get(i * a + pi[i]) == Some(&PairStatus::Unknown))
        .count();
    let live = terminal.iter().filter(|t| t.is_none()).count();
    Ok(PlannedLeg {
        termination: outcome.termination,
        iterations: outcome.reports.len(),
        support: live,
        halted,
        mean_out_mass: outcome.chain.as_ref().map_or(f64::NAN, |c| c.mean_out_mass),
        policy: outcome.policy,
    })
}
