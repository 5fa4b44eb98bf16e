#![allow(clippy::needless_range_loop)]
//! Shared builders for the planner's integration tests (included with `mod common`).
#![allow(dead_code)]
use causalnav_core::estimate::{ActionSpec, Diagnostics, MomentField, Overlap, ShiftFrame};
use causalnav_core::plan::{
    Evaluation, PlanError, PlanOutcome, PlanProblem, PlannerSettings, PolicyIteration, RewardSpec,
};
use causalnav_core::CancelFlag;

/// Validate `settings` and plan `problem` with them.
pub fn plan(problem: &PlanProblem, settings: &PlannerSettings) -> Result<PlanOutcome, PlanError> {
    let valid = settings.validate()?;
    PolicyIteration::run(problem, &valid, &mut |_| {}, CancelFlag::never())
}

/// Diagnostics of a well-supported, defined pair.
pub fn known() -> Diagnostics {
    Diagnostics {
        n_a: 64,
        ess: 64.0,
        e_min: 0.5,
        e_max: 0.5,
        n_clipped: 0,
        weight_ratio: 1.0,
        radius: 0.1,
        psd_projected: false,
        unknown: false,
        defined: true,
        overlap: Overlap::Present,
        fallback: false,
    }
}

/// A 1-D grid of `n` states on [lo, hi].
pub fn grid_1d(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| lo + (hi - lo) * k as f64 / (n - 1) as f64)
        .collect()
}

/// A 1-D, single-action problem with constant drift `c` and raw second moment `sigma`.
pub fn drift_problem_1d(support: Vec<f64>, c: f64, sigma: f64) -> PlanProblem {
    let n = support.len();
    let mut m = MomentField::new(n, 1, 1, ShiftFrame::World);
    for i in 0..n {
        m.mu[i] = c;
        m.sigma[i] = sigma;
        m.diagnostics[i] = known();
    }
    PlanProblem {
        state_names: vec!["s".into()],
        angle: vec![false],
        pose: None,
        feature_names: vec![],
        actions: vec![ActionSpec {
            name: "go".into(),
            params: vec![],
        }],
        action_params: vec![],
        support,
        support_feature: vec![],
        moments: m,
        logged_reward: None,
        terminal: vec![None; n],
        failure: None,
        initial_policy: None,
    }
}

/// The collocation reference settings of docs/design.md §4.3: l = 1, λ = 1e-6, γ = 0.9,
/// expression reward.
pub fn settings_1d(expr: &str) -> PlannerSettings {
    PlannerSettings {
        evaluation: Evaluation::Collocation,
        lengthscales: Some(vec![1.0]),
        lambda: 1e-6,
        gamma: 0.9,
        reward: RewardSpec::Expression { expr: expr.into() },
        ..PlannerSettings::default()
    }
}
