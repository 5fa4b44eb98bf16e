//! Collocated policy evaluation (docs/design.md §4.3) of a 3-D unicycle against the exact discounted sum: the
//! benchmark problem's body-frame moments, the fixed policy "drive straight at 2 m/s", supporting
//! states on the default grid. Driving straight is deterministic up to small noise, so
//! V(x, y, θ) = Σ_t γ^t R(x + t v dt cos θ, y + t v dt sin θ), whose second-order (noise) part is
//! far below the tolerance.
use causalnav_core::bench::plan::synthetic_problem;
use causalnav_core::estimate::{rotate_mu_to_world, rotate_sigma_to_world, ShiftFrame};
use causalnav_core::plan::{
    supporting_states, Evaluation, PlanProblem, PlannerSettings, SupportLayout, Termination,
};

#[path = "plan_common.rs"]
mod common;
use common::plan;

const DT: f64 = 0.2;
/// The action "v = 2, w = 0" of `unicycle_actions` (5 speeds × 5 turn rates).
const STRAIGHT: usize = 12;

fn exact(x: f64, y: f64, th: f64, v: f64, gamma: f64) -> f64 {
    let (mut px, mut py, mut g, mut sum) = (x, y, 1.0, 0.0);
    while g > 1e-15 {
        sum += g * (-(px * px + py * py) / 100.0 - 0.01 * v * v);
        px += v * DT * th.cos();
        py += v * DT * th.sin();
        g *= gamma;
    }
    sum
}

fn grid_problem(n: usize) -> (PlanProblem, PlannerSettings) {
    let (mut problem, mut settings) = synthetic_problem(n).unwrap();
    settings.evaluation = Evaluation::Collocation;
    settings.support.layout = SupportLayout::Grid;
    problem.support = supporting_states(&settings.support, &[], &problem.angle).unwrap();
    problem.initial_policy = Some(vec![STRAIGHT; n]);
    settings.max_iterations = 1;
    (problem, settings)
}

/// The values of the initial (fixed) policy at the supporting states.
fn evaluate(problem: &PlanProblem, settings: &PlannerSettings) -> Vec<f64> {
    plan(problem, settings).unwrap().policy.supporting_values()
}

/// `(|V − exact|, exact)` of straight driving at 2 m/s, at the supporting states away from the
/// arena's edge (±20 m), where the kernel expansion has no support beyond.
fn interior_straight_driving_errors(lambda: f64) -> Vec<(f64, f64)> {
    let (problem, mut settings) = grid_problem(512);
    assert_eq!(problem.actions[STRAIGHT].params, vec![2.0, 0.0]);
    settings.lambda = lambda;
    let values = evaluate(&problem, &settings);
    problem
        .support
        .chunks_exact(3)
        .zip(&values)
        .filter(|(s, _)| s[0].abs().max(s[1].abs()) <= 12.0)
        .map(|(s, v)| {
            let want = exact(s[0], s[1], s[2], 2.0, settings.gamma);
            ((v - want).abs(), want)
        })
        .collect()
}

#[test]
fn straight_driving_matches_the_exact_discounted_sum_in_the_interior() {
    let errors = interior_straight_driving_errors(PlannerSettings::default().lambda);
    let count = errors.len();
    let sum: f64 = errors.iter().map(|e| e.0).sum();
    let worst = errors.iter().map(|e| e.0).fold(0.0f64, f64::max);
    let range = errors.iter().map(|e| e.1.abs()).fold(0.0f64, f64::max);
    assert!(count >= 100, "{count} interior states");
    // Measured: mean 0.09, worst 0.29, on values reaching 80.
    assert!(
        sum / (count as f64) < 0.2,
        "mean error {}",
        sum / count as f64
    );
    assert!(worst < 0.5, "worst error {worst} (values up to {range})");
}

#[test]
fn body_and_world_frame_moments_give_the_same_values() {
    let (body, settings) = grid_problem(216);
    let mut world = body.clone();
    world.moments.frame = ShiftFrame::World;
    let a = world.actions.len();
    let pose = world.pose.expect("the bench problem has a pose");
    for i in 0..world.support.len() / 3 {
        let heading = world.support[i * 3 + 2];
        for k in 0..a {
            let o = i * a + k;
            rotate_mu_to_world(&mut world.moments.mu[o * 3..o * 3 + 3], pose, heading);
            rotate_sigma_to_world(&mut world.moments.sigma[o * 9..o * 9 + 9], 3, pose, heading);
        }
    }
    let vb = evaluate(&body, &settings);
    let vw = evaluate(&world, &settings);
    let scale = vb.iter().map(|v| v.abs()).fold(1.0, f64::max);
    for (i, (x, y)) in vb.iter().zip(&vw).enumerate() {
        assert!(
            (x - y).abs() <= 1e-9 * scale,
            "state {i}: body {x}, world {y}"
        );
    }
}

/// Policy iteration on the benchmark problem, whose collocated evaluations are known to leave
/// the attainable range for policies whose speed jumps between neighbouring states: every such
/// evaluation must be rejected, and the returned policy's values must be attainable (§4.4).
#[test]
fn unstable_evaluations_are_rejected_and_the_result_is_attainable() {
    let (mut problem, mut settings) = grid_problem(512);
    problem.initial_policy = None;
    settings.max_iterations = 10;
    let out = plan(&problem, &settings).unwrap();
    // Attainable values, independently of the planner: R ∈ [R_min, R_max] over the supporting
    // states and actions (v ∈ [0, 4], w ∈ [−1, 1]), so V ∈ [R_min, R_max]/(1−γ).
    let r_max = 0.0;
    let r_min = problem
        .support
        .chunks_exact(3)
        .map(|s| -(s[0] * s[0] + s[1] * s[1]) / 100.0 - 0.01 * 16.0 - 0.01)
        .fold(f64::INFINITY, f64::min);
    let (lo, hi) = (
        r_min / (1.0 - settings.gamma),
        r_max / (1.0 - settings.gamma),
    );
    let slack = causalnav_core::plan::BOUND_SLACK * (hi - lo);
    let rejected = out.reports.iter().filter(|r| !r.in_bounds).count();
    assert!(
        rejected > 0,
        "this problem is known to produce unstable evaluations"
    );
    for r in &out.reports {
        let (a, b) = r.value_range;
        assert_eq!(r.in_bounds, a >= lo - slack && b <= hi + slack, "{r:?}");
        assert!(r.step > 0.0 && r.step <= 1.0);
    }
    // The first policy (stand still) evaluates within bounds, so every later rejected
    // evaluation is followed by a smaller step from the last accepted policy.
    assert!(out.reports[0].in_bounds, "{:?}", out.reports[0]);
    for w in out.reports.windows(2) {
        if !w[0].in_bounds {
            assert_eq!(w[1].step, 0.5 * w[0].step, "{:?}", w[1]);
        }
    }
    let values = out.policy.supporting_values();
    let (vmin, vmax) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    assert!(
        vmin >= lo - slack && vmax <= hi + slack,
        "returned policy's values [{vmin}, {vmax}] outside [{lo}, {hi}] ± {slack}"
    );
}

/// The same problem with a large ridge λ (README, "Known limitations"): λ penalises α in
/// `V = (λI + K) α`, which damps the modes a switching drift excites, so policy iteration settles
/// with every evaluation accepted; the price is accuracy, measured here on straight driving.
#[test]
fn a_large_ridge_settles_the_benchmark_problem_at_a_price_in_accuracy() {
    let (mut problem, mut settings) = grid_problem(512);
    problem.initial_policy = None;
    settings.lambda = 10.0;
    settings.max_iterations = 50;
    let out = plan(&problem, &settings).unwrap();
    assert_eq!(
        out.termination,
        Termination::PolicyStable,
        "{:?}",
        out.reports
    );
    assert!(out.reports.iter().all(|r| r.in_bounds), "{:?}", out.reports);
    // Straight driving, evaluated as in the first test: mean error 0.09 at λ = 1e-3, 1.7 here.
    let errors = interior_straight_driving_errors(10.0);
    let mean = errors.iter().map(|e| e.0).sum::<f64>() / errors.len() as f64;
    assert!(mean > 0.5 && mean < 3.0, "mean error {mean}");
}
