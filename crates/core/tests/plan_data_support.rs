#![allow(clippy::needless_range_loop)]
//! Supporting states where the robot drives (docs/design.md §4.1, `support.layout = "data"`):
//! a car with a 4-D state (x, y, heading, speed) on an elliptical track 1.6 m wide, about one
//! spacing of a box grid of the same size. Moments are learned from randomised logs of the true
//! dynamics; the chain plans on the data layout; the greedy policy, driven in closed loop on the
//! true dynamics, must keep the car on the track. The same plan on a box grid, where most
//! supporting states lie off the track, is the comparison.
use causalnav_core::estimate::{
    ActionSpec, Dataset, DimKind, EstimatorKind, EstimatorSettings, Pose, Schema, StateDim,
    Transition,
};
use causalnav_core::pipeline::{learn_and_plan, Stage, SupportFeature};
use causalnav_core::plan::{
    PlannerSettings, Policy, RewardSpec, SupportLayout, SupportSpec, Termination,
};
use causalnav_core::CancelFlag;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::f64::consts::PI;
use std::sync::Arc;

/// Semi-axes and half-width of the track, m.
const A: f64 = 12.0;
const B: f64 = 7.0;
const HALF_WIDTH: f64 = 0.8;
const DT: f64 = 0.1;
const MAX_SPEED: f64 = 6.0;
const ACCELS: [f64; 3] = [-1.5, 0.0, 1.5];
const CURVATURES: [f64; 5] = [-0.3, -0.15, 0.0, 0.15, 0.3];

fn actions() -> Vec<ActionSpec> {
    let mut out = Vec::new();
    for a in ACCELS {
        for k in CURVATURES {
            out.push(ActionSpec {
                name: format!("a{a}_k{k}"),
                params: vec![a, k],
            });
        }
    }
    out
}

fn schema() -> Schema {
    let dim = |name: &str, kind| StateDim {
        name: name.into(),
        kind,
    };
    Schema {
        state: vec![
            dim("x", DimKind::Linear),
            dim("y", DimKind::Linear),
            dim("heading", DimKind::Angle),
            dim("v", DimKind::Linear),
        ],
        features: vec![],
        action_params: vec!["accel".into(), "curvature".into()],
        actions: actions(),
        pose: Some(Pose {
            x: "x".into(),
            y: "y".into(),
            heading: "heading".into(),
        }),
        map: None,
    }
}

/// The point of the centreline nearest `(x, y)` (by the ellipse's parameter, refined by a few
/// Newton steps), its tangent angle (counter-clockwise) and the signed lateral offset (+ left).
fn track_frame(x: f64, y: f64) -> (f64, f64) {
    let mut t = (y * A).atan2(x * B);
    for _ in 0..6 {
        let (s, c) = t.sin_cos();
        let (px, py) = (A * c, B * s);
        let (dx, dy) = (-A * s, B * c);
        let (ddx, ddy) = (-A * c, -B * s);
        let f = (px - x) * dx + (py - y) * dy;
        let df = dx * dx + dy * dy + (px - x) * ddx + (py - y) * ddy;
        t -= f / df;
    }
    let (s, c) = t.sin_cos();
    let tangent = (B * c).atan2(-A * s);
    let (nx, ny) = (-tangent.sin(), tangent.cos());
    let lateral = (x - A * c) * nx + (y - B * s) * ny;
    (tangent, lateral)
}

fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

/// One step of the true dynamics with noise.
fn step(s: &[f64; 4], accel: f64, curvature: f64, rng: &mut impl Rng) -> [f64; 4] {
    let n = Normal::new(0.0, 1.0).unwrap();
    let v = s[3];
    let heading = s[2] + v * curvature * DT + 0.01 * n.sample(rng);
    let mid = s[2] + 0.5 * v * curvature * DT;
    [
        s[0] + v * DT * mid.cos() + 0.01 * n.sample(rng),
        s[1] + v * DT * mid.sin() + 0.01 * n.sample(rng),
        wrap(heading),
        (v + accel * DT + 0.05 * n.sample(rng)).clamp(0.0, MAX_SPEED),
    ]
}

/// A track follower that steers back to the centreline at a random target speed, taking a
/// uniformly random action 30% of the time; an episode ends when the car leaves the track.
fn logs(transitions: usize, seed: u64) -> Dataset {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut rows = Vec::with_capacity(transitions);
    let mut episode = 0;
    while rows.len() < transitions {
        let t0 = rng.random_range(-PI..PI);
        let (tangent, _) = track_frame(A * t0.cos(), B * t0.sin());
        let lateral = rng.random_range(-0.5..0.5) * HALF_WIDTH;
        let mut s = [
            A * t0.cos() - lateral * tangent.sin(),
            B * t0.sin() + lateral * tangent.cos(),
            wrap(tangent + rng.random_range(-0.2..0.2)),
            rng.random_range(0.5..4.0),
        ];
        let target = rng.random_range(1.0..MAX_SPEED);
        for t in 0..200 {
            // An episode ends where the car leaves the track: the logs hold on-track states.
            let (tangent, lateral) = track_frame(s[0], s[1]);
            if lateral.abs() > HALF_WIDTH {
                break;
            }
            let a = if rng.random_range(0.0..1.0) < 0.3 {
                rng.random_range(0..ACCELS.len() * CURVATURES.len())
            } else {
                let want_k = -0.8 * lateral - 1.5 * wrap(s[2] - tangent) + 1.0 / 6.0;
                let k = (0..CURVATURES.len())
                    .min_by(|&i, &j| {
                        (CURVATURES[i] - want_k)
                            .abs()
                            .total_cmp(&(CURVATURES[j] - want_k).abs())
                    })
                    .unwrap_or(2);
                let acc = if s[3] < target - 0.3 {
                    2
                } else if s[3] > target + 0.3 {
                    0
                } else {
                    1
                };
                acc * CURVATURES.len() + k
            };
            let p = &actions()[a].params;
            let next = step(&s, p[0], p[1], &mut rng);
            rows.push(Transition {
                episode: format!("e{episode}"),
                t,
                state: s.to_vec(),
                feature: vec![],
                action: a,
                next_state: next.to_vec(),
                propensity: None,
                reward: None,
                terminal: None,
            });
            s = next;
        }
        episode += 1;
    }
    Dataset::from_transitions(schema(), &rows).expect("valid logs")
}

/// Plan on `spec` with off-track supporting states pinned at a crash value (both layouts get
/// the same problem; only where the supporting states are differs).
fn plan_on(data: Arc<Dataset>, spec: SupportSpec) -> (Policy, Termination) {
    let estimator = EstimatorSettings {
        estimator: EstimatorKind::Regression,
        ..EstimatorSettings::default()
    };
    let planner = PlannerSettings {
        support: spec,
        // 0.97 per 0.1 s: a 3 s horizon.
        gamma: 0.97,
        reward: RewardSpec::Expression {
            expr: "v - 0.1*accel*accel".into(),
        },
        ..PlannerSettings::default()
    };
    let support = causalnav_core::pipeline::support_states(&data, &planner.support).unwrap();
    let terminal = support
        .chunks_exact(4)
        .map(|s| (track_frame(s[0], s[1]).1.abs() > HALF_WIDTH).then_some(-50.0))
        .collect();
    let out = learn_and_plan(
        data,
        &estimator,
        &planner,
        &SupportFeature::Constant { value: vec![] },
        Some(terminal),
        &|_: Stage, _| {},
        CancelFlag::never(),
    )
    .unwrap();
    (out.policy, out.termination)
}

/// Seconds the car stays on the track (|lateral| ≤ half-width), up to 20 s, from `start`.
fn time_on_track(policy: &Policy, start: [f64; 4], rng: &mut impl Rng) -> f64 {
    let mut s = start;
    for k in 0..200 {
        if track_frame(s[0], s[1]).1.abs() > HALF_WIDTH {
            return k as f64 * DT;
        }
        let ans = policy.action(&s, &[]).unwrap();
        let p = &policy.actions()[ans.action].params;
        s = step(&s, p[0], p[1], rng);
    }
    20.0
}

#[test]
fn a_data_layout_keeps_the_car_on_a_thin_track_where_a_box_grid_does_not() {
    let data = Arc::new(logs(40_000, 3));
    let data_layout = SupportSpec {
        layout: SupportLayout::Data,
        // Fine in position, coarse in heading and speed: the track is 1.6 m wide.
        shape: Some(vec![30, 18, 10, 3]),
        margin: 0.05,
        data_margin: 1,
        ..SupportSpec::default()
    };
    let box_grid = SupportSpec {
        layout: SupportLayout::Grid,
        n: 4096,
        margin: 0.05,
        ..SupportSpec::default()
    };
    let mut results = Vec::new();
    for spec in [data_layout, box_grid] {
        let (policy, termination) = plan_on(data.clone(), spec.clone());
        let n = policy.len();
        let laterals: Vec<f64> = policy
            .support()
            .chunks_exact(4)
            .map(|s| track_frame(s[0], s[1]).1.abs())
            .collect();
        let on_track = laterals.iter().filter(|&&l| l <= HALF_WIDTH).count();
        let farthest = laterals.iter().copied().fold(0.0, f64::max);
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let (mut kept, mut seconds) = (0, 0.0);
        for _ in 0..20 {
            let t0 = rng.random_range(-PI..PI);
            let (tangent, _) = track_frame(A * t0.cos(), B * t0.sin());
            let start = [
                A * t0.cos(),
                B * t0.sin(),
                wrap(tangent + rng.random_range(-0.1..0.1)),
                rng.random_range(1.0..3.0),
            ];
            let t = time_on_track(&policy, start, &mut rng);
            seconds += t;
            if t >= 20.0 {
                kept += 1;
            }
        }
        results.push((
            spec.layout,
            n,
            on_track,
            farthest,
            termination,
            kept,
            seconds / 20.0,
        ));
    }
    let summary = format!("{results:?}");
    eprintln!("{summary}");
    let (_, n_data, on_data, far_data, term_data, kept_data, _) = results[0];
    let (_, n_grid, on_grid, far_grid, _, kept_grid, _) = results[1];
    // With fewer states than the box grid, the data layout puts more of them on the track, and
    // none farther than about two cells from it (the grid's reach 10 m into the infield).
    assert!(n_data <= n_grid && on_data >= 2 * on_grid, "{summary}");
    assert!(far_data < 3.0 && far_grid > 5.0, "{summary}");
    assert_eq!(term_data, Termination::PolicyStable, "{summary}");
    assert!(kept_data >= 19, "{summary}");
    assert!(kept_grid < kept_data, "{summary}");
}
