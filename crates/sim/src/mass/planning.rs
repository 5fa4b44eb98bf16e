//! The six model-based methods and the ground-truth-model planner: moments from a dataset
//! (docs/design.md §3), diffusion-MDP policy iteration (§4), optionally with MOReL pessimism (§4.5).
//!
//! All planners of one experiment share the supporting states (a grid over explicit bounds, so
//! that they do not depend on which dataset is used) and the evaluation: the chain (default,
//! docs/design.md §4.8) on the grid's own lattice spacing, or the collocation kernel (explicit
//! lengthscales, ridge λ). Supporting states off the road are terminal rows at the crash penalty,
//! as in the simulator.
use super::course::RingCourse;
use causalnav_core::estimate::{Dataset, EstimatorKind, EstimatorSettings, MomentEstimator};
use causalnav_core::pipeline::{learn_and_plan, plan_estimator, PipelineError, SupportFeature};
use causalnav_core::plan::{
    PairStatus, Pessimism, PessimismKind, PlannerSettings, Policy, RewardSpec, SupportLayout,
    SupportSpec, Termination,
};
use causalnav_core::{CancelFlag, QueryPoints};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use thiserror::Error;

/// Planner and estimator settings shared by every model-based method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanningSettings {
    /// Grid points of the supporting set (⌊n^{1/3}⌋ per dimension, unless `support_shape`).
    pub support_n: usize,
    /// Grid points per dimension (d, ψ, v); `None` = ⌊n^{1/3}⌋ each.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support_shape: Option<Vec<usize>>,
    /// Bounds of (d, psi, v); d reaches past the road edge so that crashes are represented.
    pub bounds: Vec<[f64; 2]>,
    /// Kernel lengthscale per grid spacing (the same rule for every planner; collocation only,
    /// but also the unit of the `step_over_lengthscale` diagnostic).
    pub lengthscale_per_spacing: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Ridge λ (collocation only; the chain has none).
    pub lambda: f64,
    /// Policy-iteration cap.
    pub max_iterations: usize,
    /// The planner's evaluation (docs/design.md §4.3, §4.8).
    pub evaluation: causalnav_core::plan::Evaluation,
    /// The chain evaluation's settings (defaults: the grid's own lattice spacing, out column at
    /// the lowest attainable value, which is the crash penalty here).
    #[serde(default)]
    pub chain: causalnav_core::plan::ChainSettings,
    /// Estimator settings except the estimator kind (docs/design.md §3 defaults).
    pub estimator: EstimatorSettings,
    /// The MOReL variant (§4.5); its ε and n_min go to the estimator's unknown test.
    pub pessimism: Pessimism,
    /// The estimator behind R* (on randomised data every estimator is unbiased).
    pub ground_truth_estimator: EstimatorKind,
}

impl PlanningSettings {
    /// Defaults for the ring course (documented in docs/experiments/mass.md).
    pub fn standard(
        course: &RingCourse,
        support_n: usize,
        evaluation: causalnav_core::plan::Evaluation,
    ) -> Self {
        // 0.975 per 0.1 s control step: a 4 s horizon.
        let gamma = 0.975;
        Self {
            support_n,
            support_shape: None,
            bounds: vec![
                [-(course.half_width + 0.5), course.half_width + 0.5],
                [-1.0, 1.0],
                [0.0, 12.0],
            ],
            lengthscale_per_spacing: 1.5,
            gamma,
            lambda: 3.0,
            max_iterations: 50,
            evaluation,
            // ψ and v faces are not exits: v ≥ 0 is physical, and a heading error past ±1 rad
            // is modelled as that bound; only the d faces (past the road edge) are crashes.
            chain: causalnav_core::plan::ChainSettings {
                clamp: vec![false, true, true],
                ..causalnav_core::plan::ChainSettings::default()
            },
            estimator: EstimatorSettings::default(),
            pessimism: Pessimism {
                kind: PessimismKind::Morel,
                // One support spacing in the estimator's units (the default, §4.5).
                epsilon: None,
                n_min: 5,
                // V_halt = −κ/(1−γ) equals the crash penalty: an unknown pair is as bad as a crash.
                kappa: -course.crash_penalty * (1.0 - gamma),
            },
            ground_truth_estimator: EstimatorKind::Regression,
        }
    }

    /// Set γ, keeping V_halt = −κ/(1−γ) at the crash penalty.
    pub fn set_gamma(&mut self, gamma: f64) {
        let v_halt = -self.pessimism.kappa / (1.0 - self.gamma);
        self.gamma = gamma;
        self.pessimism.kappa = -v_halt * (1.0 - gamma);
    }

    /// The shared grid of supporting states, row-major N × 3.
    pub fn support(&self) -> Result<Vec<f64>, PlanningError> {
        Ok(causalnav_core::plan::supporting_states(
            &self.support_spec(),
            &self.bounds,
            &[false, true, false],
        )?)
    }

    fn support_spec(&self) -> SupportSpec {
        SupportSpec {
            layout: SupportLayout::Grid,
            n: self.support_n,
            shape: self.support_shape.clone(),
            bounds: Some(self.bounds.clone()),
            margin: 0.0,
            ..SupportSpec::default()
        }
    }

    /// Lengthscales: `lengthscale_per_spacing` × the grid spacing per dimension.
    pub fn lengthscales(&self) -> Vec<f64> {
        let m = ((self.support_n as f64).powf(1.0 / 3.0) + 1e-9)
            .floor()
            .max(2.0);
        self.bounds
            .iter()
            .enumerate()
            .map(|(k, b)| {
                let points = self
                    .support_shape
                    .as_ref()
                    .and_then(|s| s.get(k))
                    .map_or(m, |&p| p as f64);
                self.lengthscale_per_spacing * (b[1] - b[0]) / (points - 1.0)
            })
            .collect()
    }
}

/// A planner that could not be built or solved.
#[derive(Debug, Error)]
pub enum PlanningError {
    /// Laying out the supporting states failed.
    #[error(transparent)]
    Plan(#[from] causalnav_core::plan::PlanError),
    /// Estimation or planning failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
}

/// A solved planner and how policy iteration ended.
#[derive(Debug)]
pub struct Planned {
    /// The policy.
    pub policy: Policy,
    /// How policy iteration stopped.
    pub termination: Termination,
    /// Policy-iteration steps run.
    pub iterations: usize,
    /// One step's displacement against the lengthscales under the policy.
    pub step_scale: causalnav_core::plan::StepScale,
    /// On-road supporting states where the policy's action is unknown under pessimism, so that
    /// the state is a HALT row (§4.5); 0 without pessimism.
    pub halted: usize,
    /// On-road supporting states.
    pub on_road: usize,
    /// On-road supporting states where the logs are thin: fewer than n_min logged transitions,
    /// of any action, within the known test's ε (§4.5); 0 without pessimism.
    pub thin: usize,
    /// Halted states among the thin ones.
    pub halted_thin: usize,
    /// The chain's diagnostics under the policy (chain evaluation only).
    pub chain: Option<causalnav_core::plan::ChainDiagnostics>,
}

/// Per on-road supporting state, whether the logs are thin there: its n_min-th nearest logged
/// transition, of any action, lies beyond the known test's ε in the estimator's metric (§4.5).
/// Without pessimism, no state is called thin.
fn thin_states(
    data: &Arc<Dataset>,
    est: &EstimatorSettings,
    planner: &PlannerSettings,
    support: &[f64],
    on_road: &[usize],
    mass: f64,
) -> Result<Vec<bool>, PlanningError> {
    let Some(rule) = &planner.pessimism else {
        return Ok(vec![false; on_road.len()]);
    };
    let valid = plan_estimator(data, est, planner, Some(support))?
        .validate(&data.schema)
        .map_err(PipelineError::from)?;
    let eps = valid.settings().unknown_epsilon;
    let estimator = MomentEstimator::new(Arc::clone(data), valid).map_err(PipelineError::from)?;
    let states: Vec<f64> = on_road
        .iter()
        .flat_map(|&i| support[i * 3..(i + 1) * 3].iter().copied())
        .collect();
    let points = QueryPoints::from_parts(&states, &vec![mass; on_road.len()], 3, 1)
        .map_err(PipelineError::from)?;
    let hoods = estimator
        .neighbourhoods(&points)
        .map_err(PipelineError::from)?;
    Ok(hoods
        .iter()
        .map(|h| h.get(rule.n_min - 1).is_none_or(|&(_, d)| d > eps))
        .collect())
}

/// Plan for one `mass` from `data` with estimator `kind`, with or without MOReL pessimism,
/// through `pipeline::learn_and_plan`.
pub fn plan_for_mass(
    data: Arc<Dataset>,
    kind: EstimatorKind,
    morel: bool,
    mass: f64,
    settings: &PlanningSettings,
    course: &RingCourse,
    control_period: f64,
) -> Result<Planned, PlanningError> {
    let est = EstimatorSettings {
        estimator: kind,
        ..settings.estimator.clone()
    };
    let planner = PlannerSettings {
        evaluation: settings.evaluation,
        chain: settings.chain.clone(),
        support: settings.support_spec(),
        lengthscales: Some(settings.lengthscales()),
        lambda: settings.lambda,
        gamma: settings.gamma,
        max_iterations: settings.max_iterations,
        reward: RewardSpec::Expression {
            expr: course.reward_expression(control_period),
        },
        pessimism: morel.then(|| settings.pessimism.clone()),
        ..PlannerSettings::default()
    };
    // The pipeline lays out the same grid from the same explicit bounds; mark its crash rows.
    let support = settings.support()?;
    let terminal: Vec<Option<f64>> = support
        .chunks(3)
        .map(|s| course.is_crash_state(s).then_some(course.crash_penalty))
        .collect();
    let on_road: Vec<usize> = (0..terminal.len())
        .filter(|&i| terminal[i].is_none())
        .collect();
    let outcome = learn_and_plan(
        Arc::clone(&data),
        &est,
        &planner,
        &SupportFeature::Constant { value: vec![mass] },
        Some(terminal),
        &|_, _| {},
        CancelFlag::never(),
    )?;
    let (status, pi, a) = (
        outcome.policy.pair_status(),
        outcome.policy.actions_at_support(),
        outcome.policy.actions().len(),
    );
    let is_halted = |i: usize| status.get(i * a + pi[i]) == Some(&PairStatus::Unknown);
    let halted = on_road.iter().filter(|&&i| is_halted(i)).count();
    let thin = thin_states(&data, &est, &planner, &support, &on_road, mass)?;
    let halted_thin = on_road
        .iter()
        .zip(&thin)
        .filter(|&(&i, &t)| t && is_halted(i))
        .count();
    Ok(Planned {
        halted,
        on_road: on_road.len(),
        thin: thin.iter().filter(|&&t| t).count(),
        halted_thin,
        iterations: outcome.reports.len(),
        termination: outcome.termination,
        step_scale: outcome.step_scale,
        chain: outcome.chain,
        policy: outcome.policy,
    })
}
