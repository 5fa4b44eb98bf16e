#![allow(clippy::needless_range_loop)]
//! Closed-form identities of docs/design.md §4.3 and the Dirichlet rows of §4.4.
use causalnav_core::plan::{PlanError, Termination};

#[path = "plan_common.rs"]
mod common;
use common::*;

fn solve(
    problem: &causalnav_core::plan::PlanProblem,
    settings: &causalnav_core::plan::PlannerSettings,
) -> causalnav_core::plan::PlanOutcome {
    plan(problem, settings).unwrap()
}

#[test]
fn zero_moments_give_reward_over_one_minus_gamma() {
    let support = grid_1d(-30.0, 30.0, 151);
    let problem = drift_problem_1d(support.clone(), 0.0, 0.0);
    let settings = settings_1d("-(s*s)");
    let out = solve(&problem, &settings);
    assert_eq!(out.termination, Termination::PolicyStable);
    let v = out.policy.supporting_values();
    let scale = support.iter().map(|s| s * s / 0.1).fold(0.0, f64::max);
    for (i, s) in support.iter().enumerate() {
        let want = -s * s / (1.0 - 0.9);
        assert!(
            (v[i] - want).abs() <= 1e-9 * scale,
            "s={s}: V={} want {want}",
            v[i]
        );
    }
}

#[test]
fn constant_drift_quadratic_reward_matches_closed_form() {
    // docs/design.md §4.3: support [−30, 30], l = 1, λ = 1e-6, N = 151, γ = 0.9, c = 0.3, σ = c² raw.
    let (g, c) = (0.9_f64, 0.3_f64);
    let support = grid_1d(-30.0, 30.0, 151);
    let problem = drift_problem_1d(support.clone(), c, c * c);
    let out = solve(&problem, &settings_1d("-(s*s)"));
    let exact = |s: f64| {
        -(s * s / (1.0 - g)
            + 2.0 * g * c * s / (1.0 - g).powi(2)
            + g * (1.0 + g) * c * c / (1.0 - g).powi(3))
    };
    let v = out.policy.supporting_values();
    let mut checked = 0;
    for (i, &s) in support.iter().enumerate() {
        if s.abs() <= 2.0 + 1e-12 {
            let rel = ((v[i] - exact(s)) / exact(s)).abs();
            assert!(rel < 0.01, "s={s}: V={} exact {} rel {rel}", v[i], exact(s));
            checked += 1;
        }
    }
    assert_eq!(checked, 11);
    // Off the support, through the query path (truncated kernel sums).
    for s in [-1.9, -0.73, 0.0, 0.41, 1.55] {
        let a = out.policy.action(&[s], &[]).unwrap();
        let rel = ((a.value - exact(s)) / exact(s)).abs();
        assert!(
            rel < 0.01,
            "query s={s}: v={} exact {} rel {rel}",
            a.value,
            exact(s)
        );
    }
}

#[test]
fn constant_drift_linear_reward_matches_closed_form() {
    // v = s/(1−γ) + γc/(1−γ)² (docs/design.md §4.3 / issue 3).
    let (g, c) = (0.9_f64, 0.3_f64);
    let support = grid_1d(-30.0, 30.0, 151);
    let problem = drift_problem_1d(support.clone(), c, c * c);
    let out = solve(&problem, &settings_1d("s"));
    let exact = |s: f64| s / (1.0 - g) + g * c / (1.0 - g).powi(2);
    let v = out.policy.supporting_values();
    for (i, &s) in support.iter().enumerate() {
        if s.abs() <= 2.0 + 1e-12 {
            let rel = ((v[i] - exact(s)) / exact(s)).abs();
            assert!(rel < 0.01, "s={s}: V={} exact {} rel {rel}", v[i], exact(s));
        }
    }
}

#[test]
fn dirichlet_rows_take_exactly_their_value() {
    let support = grid_1d(-10.0, 10.0, 81);
    let mut problem = drift_problem_1d(support.clone(), 0.2, 0.1);
    let pinned = [(0usize, -50.0), (40, 12.5), (80, 3.0)];
    for &(i, v) in &pinned {
        problem.terminal[i] = Some(v);
    }
    let out = solve(&problem, &settings_1d("-(s*s)"));
    let v = out.policy.supporting_values();
    for &(i, want) in &pinned {
        assert!(
            (v[i] - want).abs() <= 1e-9 * want.abs(),
            "state {i}: V={} want {want}",
            v[i]
        );
    }
}

#[test]
fn duplicated_states_without_ridge_are_reported_singular_at_iteration_one() {
    let mut support = grid_1d(-3.0, 3.0, 13);
    support.push(support[4]);
    let problem = drift_problem_1d(support, 0.0, 0.0);
    let mut settings = settings_1d("-(s*s)");
    settings.lambda = 0.0;
    let err = plan(&problem, &settings).unwrap_err();
    assert!(
        matches!(err, PlanError::SingularSystem { iteration: 1, .. }),
        "got {err:?}"
    );
}

#[test]
fn improvement_keeps_the_current_action_on_a_tie() {
    // Two actions with identical moments and reward tie exactly at every state; the §4.4
    // improvement tolerance keeps the initial policy (action 1) instead of flipping every state
    // to the first-listed action, so the very first improvement changes nothing.
    let support = grid_1d(-10.0, 10.0, 41);
    let n = support.len();
    let mut problem = drift_problem_1d(support, 0.3, 0.09);
    let mut m = causalnav_core::estimate::MomentField::new(
        n,
        2,
        1,
        causalnav_core::estimate::ShiftFrame::World,
    );
    for i in 0..n {
        for a in 0..2 {
            m.mu[i * 2 + a] = 0.3;
            m.sigma[i * 2 + a] = 0.09;
            m.diagnostics[i * 2 + a] = known();
        }
    }
    problem.moments = m;
    problem.actions.push(causalnav_core::estimate::ActionSpec {
        name: "same".into(),
        params: vec![],
    });
    problem.initial_policy = Some(vec![1; n]);
    let out = solve(&problem, &settings_1d("-(s*s)"));
    assert_eq!(out.termination, Termination::PolicyStable);
    assert_eq!(out.reports.len(), 1);
    assert_eq!(out.reports[0].changed, 0);
    assert!(out.policy.actions_at_support().iter().all(|&a| a == 1));
}
