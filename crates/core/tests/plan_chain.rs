#![allow(clippy::needless_range_loop)]
//! The chain evaluation (docs/design.md §4.8) against closed forms and in closed loop: the 1-D
//! constant drift, a 3-D unicycle that must reach a disc on a grid and on a Halton set at two
//! horizons, a goal task where leaving the support must not be a free exit, and the benchmark
//! problem settling.
use causalnav_core::estimate::{ActionSpec, MomentField, PoseIndex, ShiftFrame};
use causalnav_core::plan::{
    supporting_states, ChainSettings, GoalReward, GoalShape, PlanProblem, PlannerSettings, Policy,
    RewardSpec, SupportLayout, SupportSpec, Termination,
};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::f64::consts::PI;

#[path = "plan_common.rs"]
mod common;
use common::*;

#[test]
fn chain_matches_the_one_dimensional_closed_form_with_k_step_holding() {
    // docs/design.md §4.3's reference problem: support [−30, 30] (N = 151, spacing 0.4), drift
    // c = 0.3 per step with no noise (raw σ = c²), R = −s², γ = 0.9. One step moves 0.75 of a
    // spacing, so the chain holds the action for k = 2 steps per transition.
    let (g, c) = (0.9_f64, 0.3_f64);
    let support = grid_1d(-30.0, 30.0, 151);
    let problem = drift_problem_1d(support.clone(), c, c * c);
    let settings = PlannerSettings {
        gamma: g,
        reward: RewardSpec::Expression {
            expr: "-(s*s)".into(),
        },
        ..PlannerSettings::default()
    };
    let out = plan(&problem, &settings).unwrap();
    assert_eq!(out.termination, Termination::PolicyStable);
    let diag = out.chain.as_ref().expect("chain diagnostics");
    assert!((diag.mean_hold - 2.0).abs() < 0.05, "{diag:?}");
    let exact = |s: f64| {
        -(s * s / (1.0 - g)
            + 2.0 * g * c * s / (1.0 - g).powi(2)
            + g * (1.0 + g) * c * c / (1.0 - g).powi(3))
    };
    let v = out.policy.supporting_values();
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    for (i, &s) in support.iter().enumerate() {
        if s.abs() <= 2.0 + 1e-12 {
            worst = worst.max(((v[i] - exact(s)) / exact(s)).abs());
            checked += 1;
        }
    }
    assert_eq!(checked, 11);
    assert!(worst < 0.03, "worst relative error {worst}");
    // Between the nodes, through the query: the value is the monotone interpolant of V.
    for s in [-1.9, -0.73, 0.0, 0.41, 1.55] {
        let a = out.policy.action(&[s], &[]).unwrap();
        let rel = ((a.value - exact(s)) / exact(s)).abs();
        assert!(
            rel < 0.03,
            "query s={s}: v={} exact {} rel {rel}",
            a.value,
            exact(s)
        );
        assert!(!a.out_of_support);
    }
}

/// The relative error over |s| ≤ 2 of the chain's V for drift `c` with `max_hold`.
fn drift_error(c: f64, max_hold: usize) -> f64 {
    let g = 0.9;
    let support = grid_1d(-30.0, 30.0, 151);
    let problem = drift_problem_1d(support.clone(), c, c * c);
    let settings = PlannerSettings {
        gamma: g,
        chain: ChainSettings {
            max_hold,
            ..ChainSettings::default()
        },
        reward: RewardSpec::Expression {
            expr: "-(s*s)".into(),
        },
        ..PlannerSettings::default()
    };
    let v = plan(&problem, &settings)
        .unwrap()
        .policy
        .supporting_values();
    let exact = |s: f64| {
        -(s * s / (1.0 - g)
            + 2.0 * g * c * s / (1.0 - g).powi(2)
            + g * (1.0 + g) * c * c / (1.0 - g).powi(3))
    };
    support
        .iter()
        .enumerate()
        .filter(|(_, s)| s.abs() <= 2.0 + 1e-12)
        .map(|(i, &s)| ((v[i] - exact(s)) / exact(s)).abs())
        .fold(0.0, f64::max)
}

#[test]
fn holding_keeps_small_steps_from_diffusing() {
    // A drift of an eighth of a spacing: one-step transitions split each step's mass between
    // two nodes, a numerical diffusion of h·c per step that the value sees as noise. Holding
    // the action for 8 steps moves one spacing per transition and removes it.
    let held = drift_error(0.05, 8);
    let one_step = drift_error(0.05, 1);
    assert!(held < 0.03, "held: {held}");
    assert!(
        one_step > 5.0 * held && one_step > 0.2,
        "one step: {one_step}, held {held}"
    );
}

#[test]
fn a_clamped_face_keeps_its_mass_and_an_absorbing_face_loses_it() {
    // Drift −0.5 per step toward the face at s = 0 with noise sd 0.2, reward 1 per step,
    // out column at 0. A clamped face (a speed at rest) keeps every sigma point on the support,
    // so V = 1/(1−γ) = 10 at every node exactly; an absorbing face loses mass near s = 0.
    let (g, c, sd) = (0.9_f64, -0.5_f64, 0.2_f64);
    let support = grid_1d(0.0, 10.0, 51);
    let problem = drift_problem_1d(support.clone(), c, c * c + sd * sd);
    let run = |clamp: Vec<bool>| {
        let settings = PlannerSettings {
            gamma: g,
            chain: ChainSettings {
                clamp,
                out_value: Some(0.0),
                ..ChainSettings::default()
            },
            reward: RewardSpec::Expression { expr: "1".into() },
            ..PlannerSettings::default()
        };
        plan(&problem, &settings).unwrap()
    };
    let clamped = run(vec![true]);
    let v = clamped.policy.supporting_values();
    let worst = v.iter().map(|x| (x - 10.0).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-9, "clamped: worst |V − 10| = {worst}");
    assert_eq!(clamped.chain.as_ref().unwrap().mean_out_mass, 0.0);
    let absorbed = run(vec![]);
    let diag = absorbed.chain.as_ref().unwrap();
    assert!(diag.mean_out_mass > 0.0, "{diag:?}");
    let v0 = absorbed.policy.supporting_values()[0];
    assert!(v0 < 9.0, "absorbing face: V(0) = {v0}");
    // The wrong length names the field.
    let settings = PlannerSettings {
        chain: ChainSettings {
            clamp: vec![true, false],
            ..ChainSettings::default()
        },
        reward: RewardSpec::Expression { expr: "1".into() },
        ..PlannerSettings::default()
    };
    let err = plan(&problem, &settings).unwrap_err().to_string();
    assert!(err.contains("chain.clamp"), "{err}");
}

/// 5 speeds × 5 turn rates.
fn unicycle_actions() -> Vec<ActionSpec> {
    let mut out = Vec::new();
    for v in [0.0, 0.5, 1.0, 1.5, 2.0] {
        for w in [-1.0, -0.5, 0.0, 0.5, 1.0] {
            out.push(ActionSpec {
                name: format!("v{v}_w{w}"),
                params: vec![v, w],
            });
        }
    }
    out
}

const DT: f64 = 0.5;

/// Body-frame mean shift (midpoint heading) and noise standard deviations of one step.
fn unicycle_step(v: f64, w: f64) -> ([f64; 3], [f64; 3]) {
    let mu = [
        v * DT * (0.5 * w * DT).cos(),
        v * DT * (0.5 * w * DT).sin(),
        w * DT,
    ];
    let sd = [
        0.03 + 0.05 * v * DT,
        0.03 + 0.03 * v * DT,
        0.02 + 0.05 * w.abs() * DT,
    ];
    (mu, sd)
}

const POSE: PoseIndex = PoseIndex {
    x: 0,
    y: 1,
    heading: 2,
};

/// The unicycle goal task: reach the disc of radius 1.5 m around the origin, −1 per step, in
/// the arena [−10, 10]², with the exact body-frame moments of the true dynamics.
fn unicycle_goal_problem(spec: &SupportSpec, gamma: f64) -> (PlanProblem, PlannerSettings) {
    let angle = [false, false, true];
    let support = supporting_states(spec, &[], &angle).unwrap();
    let n = support.len() / 3;
    let actions = unicycle_actions();
    let a = actions.len();
    let mut m = MomentField::new(n, a, 3, ShiftFrame::Body);
    for i in 0..n {
        for (k, act) in actions.iter().enumerate() {
            let (mu, sd) = unicycle_step(act.params[0], act.params[1]);
            let o = i * a + k;
            m.mu[o * 3..o * 3 + 3].copy_from_slice(&mu);
            for r in 0..3 {
                for c in 0..3 {
                    m.sigma[o * 9 + r * 3 + c] =
                        mu[r] * mu[c] + if r == c { sd[r] * sd[r] } else { 0.0 };
                }
            }
            m.diagnostics[o] = known();
        }
    }
    let problem = PlanProblem {
        state_names: vec!["x".into(), "y".into(), "heading".into()],
        angle: angle.to_vec(),
        pose: Some(POSE),
        feature_names: vec![],
        actions,
        action_params: vec!["v".into(), "w".into()],
        support,
        support_feature: vec![],
        moments: m,
        logged_reward: None,
        terminal: vec![None; n],
        failure: None,
        initial_policy: None,
    };
    let settings = PlannerSettings {
        support: spec.clone(),
        gamma,
        max_iterations: 100,
        reward: RewardSpec::Goal(GoalReward {
            dims: vec!["x".into(), "y".into()],
            center: vec![0.0, 0.0],
            tolerance: vec![1.5, 1.5],
            arrival: 0.0,
            step_cost: 1.0,
            shape: GoalShape::Ball,
            terms: vec![],
        }),
        ..PlannerSettings::default()
    };
    (problem, settings)
}

/// Drive the policy on the true dynamics from `start`; `Some(steps)` on reaching the disc.
fn drive_to_goal(policy: &Policy, start: [f64; 3], rng: &mut impl Rng) -> Option<usize> {
    let mut s = start;
    let unit = Normal::new(0.0, 1.0).unwrap();
    for step in 0..300 {
        if s[0].hypot(s[1]) <= 1.5 {
            return Some(step);
        }
        if s[0].abs() > 10.0 || s[1].abs() > 10.0 {
            return None;
        }
        let ans = policy.action(&s, &[]).unwrap();
        let p = &policy.actions()[ans.action].params;
        let (mu, sd) = unicycle_step(p[0], p[1]);
        let f = mu[0] + sd[0] * unit.sample(rng);
        let l = mu[1] + sd[1] * unit.sample(rng);
        let (sin, cos) = s[2].sin_cos();
        s[0] += cos * f - sin * l;
        s[1] += sin * f + cos * l;
        s[2] += mu[2] + sd[2] * unit.sample(rng);
        s[2] = (s[2] + PI).rem_euclid(2.0 * PI) - PI;
    }
    None
}

#[test]
fn unicycle_reaches_the_goal_from_random_starts_on_grid_and_halton_supports() {
    let bounds = Some(vec![[-10.0, 10.0], [-10.0, 10.0], [-PI, PI]]);
    let grid = SupportSpec {
        layout: SupportLayout::Grid,
        shape: Some(vec![16, 16, 8]),
        bounds: bounds.clone(),
        margin: 0.0,
        ..SupportSpec::default()
    };
    let halton = SupportSpec {
        layout: SupportLayout::Halton,
        n: 2048,
        bounds,
        margin: 0.0,
        ..SupportSpec::default()
    };
    for spec in [grid, halton] {
        for gamma in [0.95, 0.99] {
            let (problem, settings) = unicycle_goal_problem(&spec, gamma);
            assert_eq!(problem.support.len() / 3, 2048);
            let out = plan(&problem, &settings).unwrap();
            let label = format!("{:?} γ={gamma}", spec.layout);
            assert_eq!(
                out.termination,
                Termination::PolicyStable,
                "{label}: {:?}",
                out.reports.iter().map(|r| r.changed).collect::<Vec<_>>()
            );
            let mut rng = rand::rngs::StdRng::seed_from_u64(2026);
            let mut reached = 0;
            for _ in 0..20 {
                let start = loop {
                    let (x, y) = (rng.random_range(-8.0..8.0), rng.random_range(-8.0..8.0));
                    if f64::hypot(x, y) > 4.0 {
                        break [x, y, rng.random_range(-PI..PI)];
                    }
                };
                if drive_to_goal(&out.policy, start, &mut rng).is_some() {
                    reached += 1;
                }
            }
            assert!(
                reached >= 19,
                "{label}: reached the goal from {reached} of 20 starts"
            );
        }
    }
}

/// A point robot in [−5, 5]² with eight moves of 0.4 m and "stay": reach the disc around
/// (4, 0), −1 per step. From (−4, 0) the goal is 8 m away but the support's edge only 1 m: if
/// leaving were free (value 0 outside, as a kernel value far from every supporting state is), the
/// best plan would be to drive off the map.
fn far_goal_problem() -> (PlanProblem, PlannerSettings) {
    let spec = SupportSpec {
        layout: SupportLayout::Grid,
        shape: Some(vec![21, 21]),
        bounds: Some(vec![[-5.0, 5.0], [-5.0, 5.0]]),
        margin: 0.0,
        ..SupportSpec::default()
    };
    let support = supporting_states(&spec, &[], &[false, false]).unwrap();
    let n = support.len() / 2;
    let mut moves = vec![[0.0, 0.0]];
    for k in 0..8 {
        let t = k as f64 * PI / 4.0;
        moves.push([0.4 * t.cos(), 0.4 * t.sin()]);
    }
    let a = moves.len();
    let mut m = MomentField::new(n, a, 2, ShiftFrame::World);
    for i in 0..n {
        for (k, mu) in moves.iter().enumerate() {
            let o = i * a + k;
            m.mu[o * 2..o * 2 + 2].copy_from_slice(mu);
            m.sigma[o * 4..o * 4 + 4].copy_from_slice(&[
                mu[0] * mu[0] + 0.0025,
                mu[0] * mu[1],
                mu[0] * mu[1],
                mu[1] * mu[1] + 0.0025,
            ]);
            m.diagnostics[o] = known();
        }
    }
    let problem = PlanProblem {
        state_names: vec!["x".into(), "y".into()],
        angle: vec![false, false],
        pose: None,
        feature_names: vec![],
        actions: (0..a)
            .map(|k| ActionSpec {
                name: format!("m{k}"),
                params: vec![],
            })
            .collect(),
        action_params: vec![],
        support,
        support_feature: vec![],
        moments: m,
        logged_reward: None,
        terminal: vec![None; n],
        failure: None,
        initial_policy: None,
    };
    let settings = PlannerSettings {
        support: spec,
        gamma: 0.95,
        reward: RewardSpec::Goal(GoalReward {
            dims: vec!["x".into(), "y".into()],
            center: vec![4.0, 0.0],
            tolerance: vec![0.6, 0.6],
            arrival: 0.0,
            step_cost: 1.0,
            shape: GoalShape::Ball,
            terms: vec![],
        }),
        ..PlannerSettings::default()
    };
    (problem, settings)
}

/// Drive the point robot deterministically; where it ends: `Ok(steps)` at the goal, `Err(state)`
/// when it left the support or ran out of time.
fn drive_point(policy: &Policy, start: [f64; 2]) -> Result<usize, [f64; 2]> {
    let mut s = start;
    for step in 0..200 {
        if (s[0] - 4.0).hypot(s[1]) <= 0.6 {
            return Ok(step);
        }
        if s[0].abs() > 5.0 || s[1].abs() > 5.0 {
            return Err(s);
        }
        let a = policy.action(&s, &[]).unwrap().action;
        if a > 0 {
            let t = (a - 1) as f64 * PI / 4.0;
            s[0] += 0.4 * t.cos();
            s[1] += 0.4 * t.sin();
        }
    }
    Err(s)
}

#[test]
fn leaving_the_support_is_never_a_free_exit() {
    let (problem, settings) = far_goal_problem();
    let out = plan(&problem, &settings).unwrap();
    assert_eq!(out.termination, Termination::PolicyStable);
    let out_value = out.policy.out_value().unwrap();
    assert!(
        out_value <= -1.0 / (1.0 - 0.95) + 1e-9,
        "out value {out_value}"
    );
    for start in [[-4.0, 0.0], [-4.6, 3.9], [-3.3, -4.4], [0.0, 4.7]] {
        assert!(
            drive_point(&out.policy, start).is_ok(),
            "from {start:?} the robot did not reach the goal"
        );
    }
    // Outside the support a query says so and reads the out column.
    let far = out.policy.action(&[-6.0, 0.0], &[]).unwrap();
    assert!(far.out_of_support);
    assert_eq!(far.value, out_value);
    // The same task with a free exit (out value 0): the robot drives off the map from (−4, 0).
    let free = PlannerSettings {
        chain: ChainSettings {
            out_value: Some(0.0),
            ..ChainSettings::default()
        },
        ..settings
    };
    let out = plan(&problem, &free).unwrap();
    let end = drive_point(&out.policy, [-4.0, 0.0]);
    assert!(
        matches!(end, Err(s) if s[0] < -5.0),
        "with a free exit the robot should leave on the left, ended {end:?}"
    );
}

#[test]
fn the_benchmark_problem_settles_within_ten_iterations() {
    use causalnav_core::bench::plan::benchmark_problem;
    use causalnav_core::plan::Evaluation;
    for gamma in [0.9, 0.99] {
        let (problem, settings) =
            benchmark_problem(4096, SupportLayout::Grid, Evaluation::Chain, gamma).unwrap();
        assert_eq!(problem.support.len() / 3, 4096);
        let out = plan(&problem, &settings).unwrap();
        let changed: Vec<usize> = out.reports.iter().map(|r| r.changed).collect();
        assert_eq!(
            out.termination,
            Termination::PolicyStable,
            "γ={gamma}: {changed:?}"
        );
        assert!(out.reports.len() <= 10, "γ={gamma}: {changed:?}");
        assert!(out.reports.iter().all(|r| r.in_bounds));
    }
}
