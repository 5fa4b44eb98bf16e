#![allow(clippy::needless_range_loop)]
//! Failures as a learned outcome (docs/design.md §3.6) and the chain's failure column (§4.8).
#[path = "plan_common.rs"]
mod common;

use causalnav_core::estimate::{
    ActionSpec, Dataset, DimKind, EstimateError, EstimatorKind, EstimatorSettings, MomentEstimator,
    Schema, StateDim, Terminal, Transition,
};
use causalnav_core::pipeline::{learn_and_plan, SupportFeature};
use causalnav_core::plan::{
    ChainSettings, Evaluation, GoalReward, PlanError, PlannerSettings, Policy, RewardSpec,
    SupportSpec, Termination,
};
use causalnav_core::{CancelFlag, QueryPoints};
use common::{drift_problem_1d, grid_1d, plan};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::sync::Arc;

/// Slow and fast along a corridor `x ∈ [0, 10]`.
const SPEEDS: [f64; 2] = [0.5, 1.0];
/// The fast action fails with this probability per step inside `HAZARD`.
const P_TIP: f64 = 0.25;
const HAZARD: (f64, f64) = (4.0, 6.0);

fn schema() -> Schema {
    Schema {
        state: vec![StateDim {
            name: "x".into(),
            kind: DimKind::Linear,
        }],
        features: vec![],
        action_params: vec!["v".into()],
        actions: ["slow", "fast"]
            .iter()
            .zip(SPEEDS)
            .map(|(n, v)| ActionSpec {
                name: n.to_string(),
                params: vec![v],
            })
            .collect(),
        pose: None,
        map: None,
    }
}

fn in_hazard(x: f64) -> bool {
    (HAZARD.0..=HAZARD.1).contains(&x)
}

/// A cautious operator's logs: fast half the time on open ground, one time in ten in the hazard.
/// A fast step in the hazard tips the robot over with probability `P_TIP` and ends the
/// episode where it stood.
fn operator_logs(n: usize, seed: u64) -> Vec<Transition> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.05).expect("valid normal");
    (0..n)
        .map(|i| {
            let x: f64 = rng.random_range(0.0..10.0);
            let p_fast = if in_hazard(x) { 0.1 } else { 0.5 };
            let a = usize::from(rng.random_bool(p_fast));
            let tipped = a == 1 && in_hazard(x) && rng.random_bool(P_TIP);
            let next = if tipped {
                x
            } else {
                x + SPEEDS[a] + noise.sample(&mut rng)
            };
            Transition {
                episode: format!("e{i}"),
                t: 0,
                state: vec![x],
                feature: vec![],
                action: a,
                next_state: vec![next],
                propensity: None,
                reward: None,
                terminal: tipped.then_some(Terminal::Failure),
            }
        })
        .collect()
}

fn corridor_plan(failure_value: Option<f64>) -> PlannerSettings {
    PlannerSettings {
        support: SupportSpec {
            n: 43,
            bounds: Some(vec![[0.0, 10.5]]),
            ..SupportSpec::default()
        },
        gamma: 0.95,
        reward: RewardSpec::Goal(GoalReward {
            dims: vec!["x".into()],
            center: vec![10.0],
            tolerance: vec![0.5],
            arrival: 0.0,
            step_cost: 1.0,
            shape: Default::default(),
            terms: vec![],
        }),
        chain: ChainSettings {
            failure_value,
            ..ChainSettings::default()
        },
        ..PlannerSettings::default()
    }
}

/// Neighbourhoods of 256 rows (±0.13 in x): about 25 fast rows in the hazard, so that a
/// neighbourhood without any of its tip-overs is rare (0.75²⁵ ≈ 0.1%).
fn corridor_estimator(kind: EstimatorKind) -> EstimatorSettings {
    EstimatorSettings {
        estimator: kind,
        k: 256,
        ..Default::default()
    }
}

fn learn(rows: &[Transition], kind: EstimatorKind, failure_value: Option<f64>) -> Policy {
    let data = Arc::new(Dataset::from_transitions(schema(), rows).expect("valid logs"));
    let est = corridor_estimator(kind);
    let outcome = learn_and_plan(
        data,
        &est,
        &corridor_plan(failure_value),
        &SupportFeature::Constant { value: vec![] },
        None,
        &|_, _| {},
        CancelFlag::never(),
    )
    .expect("plan");
    assert_eq!(outcome.termination, Termination::PolicyStable);
    outcome.policy
}

/// The planned action at every supporting state strictly inside the hazard.
fn hazard_actions(p: &Policy) -> Vec<usize> {
    p.support()
        .iter()
        .zip(p.actions_at_support())
        .filter(|(x, _)| **x > HAZARD.0 + 0.1 && **x < HAZARD.1 - 0.1)
        .map(|(_, &a)| a)
        .collect()
}

#[test]
fn a_learned_failure_turns_the_policy_slow_where_fast_driving_tipped_over() {
    let rows = operator_logs(5000, 7);
    let failures = rows.iter().filter(|r| r.terminal.is_some()).count();
    assert!((5..60).contains(&failures), "{failures} tip-overs");
    for kind in [
        EstimatorKind::Regression,
        EstimatorKind::Ipw,
        EstimatorKind::Dr,
    ] {
        let policy = learn(&rows, kind, Some(-50.0));
        assert_eq!(policy.failure_value(), Some(-50.0));
        let inside = hazard_actions(&policy);
        assert!(!inside.is_empty());
        assert!(
            inside.iter().all(|&a| a == 0),
            "{kind:?}: fast in the hazard: {inside:?}"
        );
        // On open ground before the hazard, fast is still the quicker way to the goal.
        let open: Vec<usize> = policy
            .support()
            .iter()
            .zip(policy.actions_at_support())
            .filter(|(x, _)| **x > 0.5 && **x < 2.5)
            .map(|(_, &a)| a)
            .collect();
        assert!(open.iter().all(|&a| a == 1), "{kind:?}: {open:?}");
        // The stored probabilities are the estimator's at the node, and the per-step risk of
        // the fast action in the hazard is P_TIP within four of its standard errors.
        let i = policy
            .support()
            .iter()
            .position(|&x| (x - 5.0).abs() < 1e-9)
            .expect("a node at 5");
        let data = Arc::new(Dataset::from_transitions(schema(), &rows).expect("valid logs"));
        let est = corridor_estimator(kind);
        let estimated = MomentEstimator::new(data, est.validate(&schema()).expect("settings"))
            .expect("built")
            .failure_field(&QueryPoints::from_rows(&[vec![5.0]], 1, 0).expect("point"))
            .expect("failures");
        let (p_fast, se) = (estimated.probability[1], estimated.se[1]);
        assert_eq!(policy.failure_probability(i, 1), Some(p_fast));
        assert!(se > 0.0 && se < 0.2, "{kind:?}: se = {se}");
        assert!(
            (p_fast - P_TIP).abs() < 4.0 * se,
            "{kind:?}: p = {p_fast} ± {se}"
        );
        assert_eq!(policy.failure_probability(i, 0), Some(0.0));
    }
    // The same logs without the terminal marks: nothing learns the risk, and the planner drives
    // straight through at full speed (the defect this issue reported).
    let unmarked: Vec<Transition> = rows
        .into_iter()
        .map(|r| Transition {
            terminal: None,
            ..r
        })
        .collect();
    let blind = learn(&unmarked, EstimatorKind::Dr, Some(-50.0));
    assert_eq!(blind.failure_value(), None);
    assert!(hazard_actions(&blind).iter().all(|&a| a == 1));
}

#[test]
fn the_failure_probability_is_the_estimator_applied_to_the_failure_indicator() {
    // Two datasets with the same states, actions and neighbourhoods: in one the failures are
    // marked, in the other the failure indicator is added to the shift of a second state
    // dimension that is otherwise constant. Every estimator must then give p = μ of that
    // dimension, with the same standard error.
    let rows = operator_logs(3000, 3);
    let mut two_d = schema();
    two_d.state.push(StateDim {
        name: "tipped".into(),
        kind: DimKind::Linear,
    });
    let marked: Vec<Transition> = rows
        .iter()
        .map(|r| Transition {
            state: vec![r.state[0], 0.0],
            next_state: vec![r.next_state[0], 0.0],
            ..r.clone()
        })
        .collect();
    let shifted: Vec<Transition> = rows
        .iter()
        .map(|r| Transition {
            state: vec![r.state[0], 0.0],
            next_state: vec![r.next_state[0], f64::from(u8::from(r.terminal.is_some()))],
            terminal: None,
            ..r.clone()
        })
        .collect();
    let points: Vec<Vec<f64>> = (0..21).map(|k| vec![k as f64 * 0.5, 0.0]).collect();
    let q = QueryPoints::from_rows(&points, 2, 0).expect("points");
    for kind in [
        EstimatorKind::Regression,
        EstimatorKind::Ipw,
        EstimatorKind::Dr,
    ] {
        // The constant dimension carries no distance, so both metrics are that of x alone.
        let est = EstimatorSettings {
            estimator: kind,
            exclude: vec!["tipped".into()],
            ..Default::default()
        };
        let build = |rows: &[Transition]| {
            let data = Arc::new(Dataset::from_transitions(two_d.clone(), rows).expect("valid"));
            MomentEstimator::new(data, est.validate(&two_d).expect("settings")).expect("built")
        };
        let failure = build(&marked).failure_field(&q).expect("failures");
        let field = build(&shifted).field(&q).expect("field");
        assert_eq!(
            failure.transitions,
            rows.iter().filter(|r| r.terminal.is_some()).count()
        );
        for p in 0..points.len() {
            for a in 0..2 {
                let i = p * 2 + a;
                let mu = field.mu(p, a)[1];
                let got = failure.probability[i];
                if mu.is_nan() {
                    assert!(got.is_nan(), "{kind:?} {p} {a}");
                    continue;
                }
                assert!(
                    (got - mu.clamp(0.0, 1.0)).abs() < 1e-12,
                    "{kind:?} point {p} action {a}: {got} vs {mu}"
                );
                let (se, want) = (failure.se[i], field.mu_se(p, a)[1]);
                assert!(
                    (se.is_nan() && want.is_nan()) || (se - want).abs() < 1e-12,
                    "{kind:?} point {p} action {a}: se {se} vs {want}"
                );
            }
        }
        // The slow action never failed, so its probability is exactly 0 wherever it is defined.
        assert!((0..points.len())
            .map(|p| failure.probability[p * 2])
            .all(|v| v.is_nan() || v == 0.0));
    }
    // A dataset without failures has nothing to learn from, and says so.
    let data = Arc::new(Dataset::from_transitions(two_d.clone(), &shifted).expect("valid"));
    let est = EstimatorSettings::default()
        .validate(&two_d)
        .expect("settings");
    let e = MomentEstimator::new(data, est).expect("built");
    assert_eq!(
        e.failure_field(&q).expect_err("no failures"),
        EstimateError::NoFailures
    );
}

#[test]
fn a_constant_failure_rate_gives_the_closed_form_value() {
    // One action, no drift, no noise, reward −1 per step, and failure with probability p per
    // step into a column worth V_f: V = −1 + γ (p V_f + (1 − p) V), so
    // V = (−1 + γ p V_f) / (1 − γ (1 − p)), whatever the hold.
    let (gamma, p, v_fail) = (0.9, 0.2, -30.0);
    let support = grid_1d(0.0, 1.0, 11);
    let n = support.len();
    let mut problem = drift_problem_1d(support, 0.0, 0.0);
    problem.failure = Some(vec![p; n]);
    let settings = PlannerSettings {
        evaluation: Evaluation::Chain,
        gamma,
        reward: RewardSpec::Expression { expr: "-1".into() },
        chain: ChainSettings {
            failure_value: Some(v_fail),
            ..ChainSettings::default()
        },
        ..PlannerSettings::default()
    };
    let outcome = plan(&problem, &settings).expect("plan");
    let want = (-1.0 + gamma * p * v_fail) / (1.0 - gamma * (1.0 - p));
    for v in outcome.policy.supporting_values() {
        assert!((v - want).abs() < 1e-9, "{v} vs {want}");
    }
    let chain = outcome.chain.expect("chain diagnostics");
    // Held 8 steps (no drift): 1 − 0.8⁸ of the mass fails per transition.
    assert!((chain.mean_failure_mass - (1.0 - (1.0 - p).powi(8))).abs() < 1e-12);
    assert_eq!(chain.failure_value, Some(v_fail));
    // Without failures the same problem is worth −1/(1 − γ) = −10.
    problem.failure = None;
    let plain = plan(&problem, &settings).expect("plan");
    for v in plain.policy.supporting_values() {
        assert!((v + 10.0).abs() < 1e-9, "{v}");
    }
    // The default failure value is the out value, the lowest attainable: −10 here.
    problem.failure = Some(vec![p; n]);
    let default = PlannerSettings {
        chain: ChainSettings::default(),
        ..settings.clone()
    };
    let d = plan(&problem, &default).expect("plan");
    assert_eq!(d.policy.failure_value(), d.policy.out_value());
    // A probability outside [0, 1] is the caller's bug, refused by index.
    problem.failure = Some(vec![1.5; n]);
    assert_eq!(
        plan(&problem, &settings).expect_err("refused"),
        PlanError::FailureProbability {
            index: 0,
            value: 1.5
        }
    );
    // Collocation has no absorbing column to send the failure mass to.
    problem.failure = Some(vec![p; n]);
    let colloc = PlannerSettings {
        evaluation: Evaluation::Collocation,
        lengthscales: Some(vec![0.25]),
        ..settings
    };
    assert_eq!(
        plan(&problem, &colloc).expect_err("refused"),
        PlanError::FailureNeedsChain
    );
}

#[test]
fn a_policy_with_failures_round_trips_and_older_formats_still_read() {
    let rows = operator_logs(3000, 5);
    let policy = learn(&rows, EstimatorKind::Dr, Some(-40.0));
    let bytes = policy.to_bytes();
    assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), 4);
    let back = Policy::from_bytes(&bytes).expect("decodes");
    assert_eq!(back.failure_value(), Some(-40.0));
    for i in 0..policy.len() {
        for a in 0..2 {
            assert_eq!(
                back.failure_probability(i, a).map(f64::to_bits),
                policy.failure_probability(i, a).map(f64::to_bits)
            );
        }
        // Queries read the stored probabilities: the planned action at every node.
        let x = policy.support()[i];
        assert_eq!(
            back.action(&[x], &[]).expect("answer").action,
            policy.action(&[x], &[]).expect("answer").action
        );
    }
    // A format-3 body is this format's without the trailing `None`.
    let plain = learn(
        &rows
            .iter()
            .map(|r| Transition {
                terminal: None,
                ..r.clone()
            })
            .collect::<Vec<_>>(),
        EstimatorKind::Dr,
        None,
    );
    let mut v3 = plain.to_bytes();
    assert_eq!(v3.pop(), Some(0), "the failure field is last, and None");
    v3[8..10].copy_from_slice(&3u16.to_le_bytes());
    let old = Policy::from_bytes(&v3).expect("format 3 reads");
    assert_eq!(old.failure_value(), None);
    assert_eq!(old.supporting_values(), plain.supporting_values());
}
