#![allow(clippy::needless_range_loop)]
//! Supporting states, settings and problem validation, rewards and body-frame moments.
use causalnav_core::estimate::{ActionSpec, MomentField, PoseIndex, ShiftFrame};
use causalnav_core::plan::{
    body_to_world, supporting_states, ChainSettings, Evaluation, GoalReward, GoalShape, PlanError,
    PlannerSettings, PlannerSettingsError, RewardSpec, SupportLayout, SupportSpec,
};
use std::f64::consts::PI;

#[path = "plan_common.rs"]
mod common;
use common::*;

#[test]
fn grid_support_uses_data_bounds_plus_margin_and_wraps_angles() {
    let spec = SupportSpec {
        layout: SupportLayout::Grid,
        n: 125,
        bounds: None,
        margin: 0.25,
        ..SupportSpec::default()
    };
    let s = supporting_states(
        &spec,
        &[[0.0, 4.0], [-1.0, 1.0], [-0.5, 0.5]],
        &[false, false, true],
    )
    .unwrap();
    assert_eq!(s.len(), 125 * 3);
    let col = |d: usize| s.chunks_exact(3).map(move |r| r[d]);
    assert_eq!(col(0).fold(f64::INFINITY, f64::min), -1.0);
    assert_eq!(col(0).fold(f64::NEG_INFINITY, f64::max), 5.0);
    assert!((col(1).fold(f64::NEG_INFINITY, f64::max) - 1.5).abs() < 1e-12);
    // Heading [−0.5, 0.5] widened by 25% stays inside the circle: a plain interval.
    assert!((col(2).fold(f64::INFINITY, f64::min) + 0.75).abs() < 1e-12);
    // A heading range that spills over ±π becomes the whole circle, without a duplicate end.
    let s = supporting_states(
        &spec,
        &[[0.0, 4.0], [-1.0, 1.0], [-3.0, 3.0]],
        &[false, false, true],
    )
    .unwrap();
    let mut h: Vec<f64> = s.chunks_exact(3).map(|r| r[2]).collect();
    h.sort_by(f64::total_cmp);
    h.dedup();
    assert_eq!(h.len(), 5);
    assert!((h[0] + PI - PI / 5.0).abs() < 1e-12 && (h[4] - PI + PI / 5.0).abs() < 1e-12);
}

#[test]
fn degenerate_bounds_and_bad_settings_are_typed_errors() {
    let spec = SupportSpec::default();
    assert!(matches!(
        supporting_states(&spec, &[[1.0, 1.0]], &[false]),
        Err(PlanError::DegenerateBounds { dim: 0, .. })
    ));
    let explicit = SupportSpec {
        bounds: Some(vec![[0.0, 1.0]]),
        ..SupportSpec::default()
    };
    assert!(matches!(
        supporting_states(&explicit, &[], &[false, false]),
        Err(PlanError::ShapeMismatch {
            field: "support.bounds",
            ..
        })
    ));
    let mut s = settings_1d("s");
    s.gamma = 1.0;
    assert_eq!(s.validate(), Err(PlannerSettingsError::Gamma(1.0)));
    let mut s = settings_1d("s");
    s.lambda = -1.0;
    assert_eq!(s.validate(), Err(PlannerSettingsError::Lambda(-1.0)));
}

#[test]
fn problem_shape_and_reward_errors_name_the_field() {
    let problem = drift_problem_1d(grid_1d(-2.0, 2.0, 9), 0.1, 0.02);
    let run = |p: &causalnav_core::plan::PlanProblem, s: &PlannerSettings| plan(p, s).map(|_| ());
    let mut bad = problem.clone();
    bad.terminal.pop();
    assert_eq!(
        run(&bad, &settings_1d("s")),
        Err(PlanError::ShapeMismatch {
            field: "terminal",
            expected: 9,
            got: 8
        })
    );
    let mut body = problem.clone();
    body.moments.frame = ShiftFrame::Body;
    assert_eq!(
        run(&body, &settings_1d("s")),
        Err(PlanError::BodyFrameWithoutPose)
    );
    assert!(
        matches!(run(&problem, &settings_1d("s + speed")), Err(PlanError::Reward(m)) if m.contains("speed"))
    );
    assert!(matches!(
        run(&problem, &settings_1d("(s + 2")),
        Err(PlanError::Reward(_))
    ));
    let logged = PlannerSettings {
        reward: RewardSpec::Logged {},
        ..settings_1d("s")
    };
    assert!(matches!(run(&problem, &logged), Err(PlanError::Reward(_))));
    let mut undefined = problem.clone();
    undefined.moments.diagnostics[3].defined = false;
    assert_eq!(
        run(&undefined, &settings_1d("s")),
        Err(PlanError::NoAvailableAction { state: 3 })
    );
    assert!(matches!(
        run(&problem, &settings_1d("s / 0")),
        Err(PlanError::RewardValue {
            state: 0,
            action: 0,
            ..
        })
    ));
}

#[test]
fn logged_and_expression_rewards_agree() {
    let support = grid_1d(-30.0, 30.0, 151);
    let mut problem = drift_problem_1d(support.clone(), 0.3, 0.09);
    let expr = plan(&problem, &settings_1d("-(s*s)")).unwrap();
    problem.logged_reward = Some(support.iter().map(|s| -s * s).collect());
    let logged = PlannerSettings {
        reward: RewardSpec::Logged {},
        ..settings_1d("-(s*s)")
    };
    let lg = plan(&problem, &logged).unwrap();
    assert_eq!(
        expr.policy.supporting_values(),
        lg.policy.supporting_values()
    );
    // At a node the logged reward is reproduced exactly, between nodes it is interpolated.
    let node = support[76];
    let a = lg.policy.action(&[node], &[]).unwrap();
    let b = expr.policy.action(&[node], &[]).unwrap();
    assert_eq!(a.q_values[0].to_bits(), b.q_values[0].to_bits());
}

#[test]
fn goal_reward_pins_the_region_and_drives_toward_it() {
    let support = grid_1d(-5.0, 5.0, 41);
    let n = support.len();
    let mut m = MomentField::new(n, 2, 1, ShiftFrame::World);
    for i in 0..n {
        for (k, c) in [-0.2, 0.2].iter().enumerate() {
            m.mu[i * 2 + k] = *c;
            m.sigma[i * 2 + k] = c * c + 0.01;
            m.diagnostics[i * 2 + k] = known();
        }
    }
    let mut problem = drift_problem_1d(support.clone(), 0.0, 0.0);
    problem.actions = vec![
        ActionSpec {
            name: "left".into(),
            params: vec![],
        },
        ActionSpec {
            name: "right".into(),
            params: vec![],
        },
    ];
    problem.moments = m;
    let settings = PlannerSettings {
        reward: RewardSpec::Goal(GoalReward {
            dims: vec!["s".into()],
            center: vec![2.0],
            tolerance: vec![0.3],
            arrival: 10.0,
            step_cost: 1.0,
            shape: GoalShape::Box,
            terms: vec![],
        }),
        ..settings_1d("s")
    };
    let out = plan(&problem, &settings).unwrap();
    let v = out.policy.supporting_values();
    for (i, &s) in support.iter().enumerate() {
        if (s - 2.0).abs() <= 0.3 {
            assert!((v[i] - 10.0).abs() < 1e-9);
        } else if s < 1.0 {
            assert_eq!(
                out.policy.actions_at_support()[i],
                1,
                "s={s} should go right"
            );
        } else if s > 3.0 {
            assert_eq!(
                out.policy.actions_at_support()[i],
                0,
                "s={s} should go left"
            );
        }
    }
}

#[test]
fn body_frame_moments_plan_like_their_world_frame_rotation() {
    // 3-D (x, y, heading) with forward motion in body frame; the world-frame field is the same
    // field rotated by the heading at each supporting state (§3.1).
    let spec = SupportSpec {
        layout: SupportLayout::Grid,
        n: 216,
        bounds: Some(vec![[-2.0, 2.0], [-2.0, 2.0], [-PI, PI]]),
        margin: 0.0,
        ..SupportSpec::default()
    };
    let support = supporting_states(&spec, &[], &[false, false, true]).unwrap();
    let n = support.len() / 3;
    let pose = PoseIndex {
        x: 0,
        y: 1,
        heading: 2,
    };
    let body_moves = [[0.3, 0.0, 0.0], [0.2, 0.0, 0.4], [0.2, 0.0, -0.4]];
    let mut body = MomentField::new(n, 3, 3, ShiftFrame::Body);
    for i in 0..n {
        for (k, mu) in body_moves.iter().enumerate() {
            let o = i * 3 + k;
            body.mu[o * 3..o * 3 + 3].copy_from_slice(mu);
            for r in 0..3 {
                for c in 0..3 {
                    body.sigma[o * 9 + r * 3 + c] = mu[r] * mu[c] + if r == c { 0.02 } else { 0.0 };
                }
            }
            body.diagnostics[o] = known();
        }
    }
    let mut world = body.clone();
    world.frame = ShiftFrame::World;
    for i in 0..n {
        for k in 0..3 {
            let o = i * 3 + k;
            let (mu, sg) = (
                &mut world.mu[o * 3..o * 3 + 3],
                &mut world.sigma[o * 9..o * 9 + 9],
            );
            body_to_world(mu, sg, 3, pose, support[i * 3 + 2]);
        }
    }
    let mk = |m: MomentField| causalnav_core::plan::PlanProblem {
        state_names: vec!["x".into(), "y".into(), "h".into()],
        angle: vec![false, false, true],
        pose: Some(pose),
        feature_names: vec![],
        actions: (0..3)
            .map(|k| ActionSpec {
                name: format!("a{k}"),
                params: vec![],
            })
            .collect(),
        action_params: vec![],
        support: support.clone(),
        support_feature: vec![],
        moments: m,
        logged_reward: None,
        terminal: vec![None; n],
        failure: None,
        initial_policy: None,
    };
    // Collocation, and a one-step chain (a longer hold rotates the body moments along its
    // path, which a world-frame field cannot do, so those differ by design).
    let chain_one_step = PlannerSettings {
        chain: ChainSettings {
            max_hold: 1,
            ..ChainSettings::default()
        },
        ..PlannerSettings::default()
    };
    let collocation = PlannerSettings {
        evaluation: Evaluation::Collocation,
        ..PlannerSettings::default()
    };
    for base in [collocation, chain_one_step] {
        let settings = PlannerSettings {
            reward: RewardSpec::Expression {
                expr: "-(x-1)*(x-1) - y*y".into(),
            },
            ..base
        };
        let pb = plan(&mk(body.clone()), &settings).unwrap();
        let pw = plan(&mk(world.clone()), &settings).unwrap();
        assert_eq!(
            pb.policy.actions_at_support(),
            pw.policy.actions_at_support()
        );
        let (vb, vw) = (pb.policy.supporting_values(), pw.policy.supporting_values());
        for (a, b) in vb.iter().zip(&vw) {
            assert!((a - b).abs() <= 1e-9 * a.abs().max(1.0), "{a} vs {b}");
        }
        // Off the support, the body policy rotates the interpolated moments at the query
        // heading.
        for q in [[0.3, -0.4, 2.9], [-1.1, 0.7, -3.1], [0.0, 0.0, 0.2]] {
            let (x, y) = (
                pb.policy.action(&q, &[]).unwrap(),
                pw.policy.action(&q, &[]).unwrap(),
            );
            assert!((x.value - y.value).abs() <= 1e-8 * x.value.abs().max(1.0));
        }
    }
}
