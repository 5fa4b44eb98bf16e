#![allow(clippy::needless_range_loop)]
//! End to end through the glue: randomised logs of a 2-D point robot → DR moments → policy.
use causalnav_core::estimate::{
    ActionSpec, Dataset, DimKind, EstimatorKind, EstimatorSettings, FeatureDim, Schema, StateDim,
    Transition,
};
use causalnav_core::pipeline::{learn_and_plan, Stage, SupportFeature};
use causalnav_core::plan::{PlannerSettings, RewardSpec, SupportSpec, Termination};
use causalnav_core::CancelFlag;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::sync::{Arc, Mutex};

const STEP: f64 = 0.5;
const MOVES: [(f64, f64); 5] = [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)];

fn schema() -> Schema {
    Schema {
        state: vec![
            StateDim {
                name: "x".into(),
                kind: DimKind::Linear,
            },
            StateDim {
                name: "y".into(),
                kind: DimKind::Linear,
            },
        ],
        features: vec![FeatureDim::logged("c")],
        action_params: vec!["dx".into(), "dy".into()],
        actions: ["stay", "east", "west", "north", "south"]
            .iter()
            .zip(MOVES)
            .map(|(n, (dx, dy))| ActionSpec {
                name: n.to_string(),
                params: vec![dx, dy],
            })
            .collect(),
        pose: None,
        map: None,
    }
}

/// Uniformly random actions from uniformly random states: the truth is `Δs = STEP·move + noise`.
fn randomised_logs(n: usize, seed: u64) -> Dataset {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.05).expect("valid normal");
    let rows: Vec<Transition> = (0..n)
        .map(|i| {
            let s = [rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0)];
            let a = rng.random_range(0..MOVES.len());
            let (dx, dy) = MOVES[a];
            Transition {
                episode: format!("e{}", i / 50),
                t: (i % 50) as i64,
                state: s.to_vec(),
                feature: vec![rng.random_range(0.0..1.0)],
                action: a,
                next_state: vec![
                    s[0] + STEP * dx + noise.sample(&mut rng),
                    s[1] + STEP * dy + noise.sample(&mut rng),
                ],
                propensity: Some(1.0 / MOVES.len() as f64),
                reward: None,
                terminal: None,
            }
        })
        .collect();
    Dataset::from_transitions(schema(), &rows).expect("valid logs")
}

#[test]
fn learned_policy_heads_for_the_reward_peak() {
    let data = Arc::new(randomised_logs(20_000, 11));
    let est = EstimatorSettings {
        estimator: EstimatorKind::Dr,
        ..Default::default()
    };
    let plan = PlannerSettings {
        support: SupportSpec {
            n: 400,
            margin: 0.1,
            ..Default::default()
        },
        reward: RewardSpec::Expression {
            expr: "-(x*x + y*y)".into(),
        },
        ..Default::default()
    };
    let stages = Mutex::new(Vec::new());
    let progress = |stage: Stage, f: f64| {
        assert!((0.0..=1.0).contains(&f), "progress {f} outside [0, 1]");
        if let Ok(mut s) = stages.lock() {
            s.push(stage);
        }
    };
    let outcome = learn_and_plan(
        data,
        &est,
        &plan,
        &SupportFeature::Constant { value: vec![0.5] },
        None,
        &progress,
        CancelFlag::never(),
    )
    .expect("plans");
    for r in &outcome.reports {
        eprintln!(
            "iter {} changed {} residual {:e}",
            r.iteration, r.changed, r.residual
        );
    }
    assert_eq!(outcome.termination, Termination::PolicyStable);
    let seen = stages.into_inner().expect("not poisoned");
    assert!(seen.contains(&Stage::Estimating) && seen.contains(&Stage::Planning));

    // Where one coordinate clearly dominates, the best move reduces that coordinate's magnitude.
    let (mut agree, mut total) = (0, 0);
    for gx in -6..=6 {
        for gy in -6..=6 {
            let (x, y) = (gx as f64 * 0.5, gy as f64 * 0.5);
            if (x.abs() - y.abs()).abs() < 0.75 {
                continue;
            }
            let expected = if x.abs() > y.abs() {
                if x > 0.0 {
                    2
                } else {
                    1
                }
            } else if y > 0.0 {
                4
            } else {
                3
            };
            let answer = outcome.policy.action(&[x, y], &[0.5]).expect("in support");
            assert!(!answer.out_of_support, "({x}, {y}) is inside the data");
            total += 1;
            agree += usize::from(answer.action == expected);
        }
    }
    assert!(total > 50);
    assert!(
        agree * 10 >= total * 9,
        "only {agree}/{total} states head for the peak"
    );
}

/// A pessimism rule without ε gets one support spacing in the estimator's scaled units
/// (docs/design.md §4.5): on an 11 × 21 grid over [−5, 5] × [−4, 4] the spacing is (1, 0.4),
/// so ε = ‖(1/sd_x, 0.4/sd_y)‖ with the metric's scales; the feature does not enter. A given
/// ε is kept, and a metric without state dimensions has no default to give.
#[test]
fn default_pessimism_epsilon_is_one_support_spacing_in_scaled_units() {
    use causalnav_core::estimate::MomentEstimator;
    use causalnav_core::pipeline::{plan_estimator, PipelineError};
    use causalnav_core::plan::{Pessimism, PessimismKind};
    let data = Arc::new(randomised_logs(2000, 3));
    let rule = |epsilon| Pessimism {
        kind: PessimismKind::Morel,
        epsilon,
        n_min: 3,
        kappa: 1.0,
    };
    let plan = PlannerSettings {
        support: SupportSpec {
            shape: Some(vec![11, 21]),
            bounds: Some(vec![[-5.0, 5.0], [-4.0, 4.0]]),
            ..Default::default()
        },
        pessimism: Some(rule(None)),
        ..Default::default()
    };
    let est = EstimatorSettings::default();
    let resolved = plan_estimator(&data, &est, &plan, None).unwrap();
    let built = MomentEstimator::new(Arc::clone(&data), est.validate(&data.schema).unwrap());
    let scales = built.unwrap().metric().scales().to_vec();
    let want = ((1.0 / scales[0]).powi(2) + (0.4 / scales[1]).powi(2)).sqrt();
    assert!((resolved.unknown_epsilon - want).abs() < 1e-12 * want);
    assert_eq!(resolved.unknown_n_min, 3);
    let given = PlannerSettings {
        pessimism: Some(rule(Some(0.7))),
        ..plan.clone()
    };
    let kept = plan_estimator(&data, &est, &given, None).unwrap();
    assert_eq!(kept.unknown_epsilon, 0.7);
    let states_excluded = EstimatorSettings {
        exclude: vec!["x".into(), "y".into()],
        ..Default::default()
    };
    assert!(matches!(
        plan_estimator(&data, &states_excluded, &plan, None),
        Err(PipelineError::DefaultEpsilon { value, .. }) if value == 0.0
    ));
}
