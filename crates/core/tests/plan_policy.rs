#![allow(clippy::needless_range_loop)]
//! The 2-D stochastic system against fine-grid value iteration, pessimism, queries and storage.
use causalnav_core::estimate::{ActionSpec, MomentField, ShiftFrame};
use causalnav_core::plan::{
    ActionAnswer, Evaluation, PairStatus, Pessimism, PessimismKind, PlanProblem, PlannerSettings,
    Policy, PolicyDecodeError, PolicyIteration, QueryError, RewardSpec, SupportLayout, SupportSpec,
    Termination,
};
use causalnav_core::{CancelFlag, PointError, MAX_QUERY_MAGNITUDE};
use proptest::strategy::Strategy;
use proptest::{prop_assert, prop_assert_eq, prop_assume};

#[path = "plan_common.rs"]
mod common;
use common::{known, plan};

/// 2-D system: stay, ±x, ±y at speed C; raw σ = μμᵀ + NOISE·I (diagonal, so a central-difference
/// Markov chain is a consistent discretisation of the same diffusion).
const C: f64 = 0.2;
const NOISE_MOVE: f64 = 0.02;
const NOISE_STAY: f64 = 0.01;
const GAMMA: f64 = 0.9;
const REWARD: &str = "-(x*x + 1.7*y*y) - 0.05*cost";

fn moves() -> Vec<([f64; 2], f64, f64)> {
    // (drift, noise, effort cost)
    vec![
        ([0.0, 0.0], NOISE_STAY, 0.0),
        ([C, 0.0], NOISE_MOVE, 1.0),
        ([-C, 0.0], NOISE_MOVE, 1.0),
        ([0.0, C], NOISE_MOVE, 1.0),
        ([0.0, -C], NOISE_MOVE, 1.0),
    ]
}

fn reward(x: f64, y: f64, cost: f64) -> f64 {
    -(x * x + 1.7 * y * y) - 0.05 * cost
}

fn problem_2d(m_per_dim: usize, half: f64) -> PlanProblem {
    let mut support = Vec::new();
    for i in 0..m_per_dim {
        for j in 0..m_per_dim {
            let x = -half + 2.0 * half * i as f64 / (m_per_dim - 1) as f64;
            let y = -half + 2.0 * half * j as f64 / (m_per_dim - 1) as f64;
            support.extend([x, y]);
        }
    }
    let n = support.len() / 2;
    let acts = moves();
    let a = acts.len();
    let mut m = MomentField::new(n, a, 2, ShiftFrame::World);
    for p in 0..n {
        for (k, (mu, noise, _)) in acts.iter().enumerate() {
            let o = p * a + k;
            m.mu[o * 2..o * 2 + 2].copy_from_slice(mu);
            let s = &mut m.sigma[o * 4..o * 4 + 4];
            s[0] = mu[0] * mu[0] + noise;
            s[1] = mu[0] * mu[1];
            s[2] = mu[0] * mu[1];
            s[3] = mu[1] * mu[1] + noise;
            m.diagnostics[o] = known();
        }
    }
    PlanProblem {
        state_names: vec!["x".into(), "y".into()],
        angle: vec![false, false],
        pose: None,
        feature_names: vec![],
        actions: acts
            .iter()
            .enumerate()
            .map(|(k, (_, _, cost))| ActionSpec {
                name: format!("a{k}"),
                params: vec![*cost],
            })
            .collect(),
        action_params: vec!["cost".into()],
        support,
        support_feature: vec![],
        moments: m,
        logged_reward: None,
        terminal: vec![None; n],
        failure: None,
        initial_policy: None,
    }
}

/// Both evaluations, each test runs on both.
const EVALUATIONS: [Evaluation; 2] = [Evaluation::Chain, Evaluation::Collocation];

fn settings_2d(evaluation: Evaluation) -> PlannerSettings {
    PlannerSettings {
        evaluation,
        gamma: GAMMA,
        reward: RewardSpec::Expression {
            expr: REWARD.into(),
        },
        ..PlannerSettings::default()
    }
}

/// Value iteration on a central-difference Markov-chain discretisation (reflecting walls) of
/// `(1−γ)v = max_a R_a + γ(μ_aᵀ∇v + ½ tr(σ_a ∇²v))`; returns the greedy action per grid node.
fn value_iteration(h: f64, half: f64) -> (usize, Vec<usize>) {
    let m = (2.0 * half / h).round() as usize + 1;
    let acts = moves();
    let mut v = vec![0.0; m * m];
    let mut pol = vec![0usize; m * m];
    let coord = |i: usize| -half + h * i as f64;
    for _sweep in 0..20_000 {
        let mut delta: f64 = 0.0;
        for i in 0..m {
            for j in 0..m {
                let (x, y) = (coord(i), coord(j));
                let here = v[i * m + j];
                let nb = |di: i64, dj: i64| {
                    let (ii, jj) = (i as i64 + di, j as i64 + dj);
                    // Reflecting wall: a move out of the grid stays put.
                    if ii < 0 || jj < 0 || ii >= m as i64 || jj >= m as i64 {
                        here
                    } else {
                        v[ii as usize * m + jj as usize]
                    }
                };
                let mut best = (f64::NEG_INFINITY, 0);
                for (k, (mu, noise, cost)) in acts.iter().enumerate() {
                    let sx = mu[0] * mu[0] + noise;
                    let sy = mu[1] * mu[1] + noise;
                    let (qxp, qxm) = (
                        sx / (2.0 * h * h) + mu[0] / (2.0 * h),
                        sx / (2.0 * h * h) - mu[0] / (2.0 * h),
                    );
                    let (qyp, qym) = (
                        sy / (2.0 * h * h) + mu[1] / (2.0 * h),
                        sy / (2.0 * h * h) - mu[1] / (2.0 * h),
                    );
                    assert!(
                        qxm >= 0.0 && qym >= 0.0,
                        "grid too coarse for a positive scheme"
                    );
                    let total = qxp + qxm + qyp + qym;
                    let flow = qxp * nb(1, 0) + qxm * nb(-1, 0) + qyp * nb(0, 1) + qym * nb(0, -1);
                    let val = (reward(x, y, *cost) + GAMMA * flow) / (1.0 - GAMMA + GAMMA * total);
                    if val > best.0 {
                        best = (val, k);
                    }
                }
                delta = delta.max((best.0 - here).abs());
                v[i * m + j] = best.0;
                pol[i * m + j] = best.1;
            }
        }
        if delta < 1e-10 {
            break;
        }
    }
    (m, pol)
}

#[test]
fn policy_agrees_with_fine_grid_value_iteration() {
    let (half, m_sup) = (3.0, 21); // spacing 0.3
    let problem = problem_2d(m_sup, half);
    let h = 0.05;
    let (m, vi) = value_iteration(h, half);
    for evaluation in EVALUATIONS {
        let out = plan(&problem, &settings_2d(evaluation)).unwrap();
        assert_eq!(out.termination, Termination::PolicyStable);
        let (mut agree, mut total) = (0, 0);
        for (i, pt) in problem.support.chunks_exact(2).enumerate() {
            if pt[0].abs() > 1.5 + 1e-9 || pt[1].abs() > 1.5 + 1e-9 {
                continue;
            }
            let gi = ((pt[0] + half) / h).round() as usize;
            let gj = ((pt[1] + half) / h).round() as usize;
            total += 1;
            if out.policy.actions_at_support()[i] == vi[gi * m + gj] {
                agree += 1;
            }
        }
        let frac = agree as f64 / total as f64;
        assert!(total >= 100);
        assert!(
            frac >= 0.9,
            "{evaluation:?}: agreement {agree}/{total} = {frac}"
        );
        // The optimal policy is not trivial: several actions are used in the interior.
        let used: std::collections::HashSet<_> = out.policy.actions_at_support().iter().collect();
        assert!(used.len() >= 4);
    }
}

#[test]
fn action_at_a_supporting_state_is_its_planned_action() {
    let problem = problem_2d(15, 3.0);
    for evaluation in EVALUATIONS {
        let out = plan(&problem, &settings_2d(evaluation)).unwrap();
        for (i, pt) in problem.support.chunks_exact(2).enumerate() {
            let ans = out.policy.action(pt, &[]).unwrap();
            assert_eq!(
                ans.action,
                out.policy.actions_at_support()[i],
                "state {i} at {pt:?}"
            );
            assert!(!ans.out_of_support);
        }
        // Far away the query says so.
        assert!(out.policy.action(&[40.0, 0.0], &[]).unwrap().out_of_support);
    }
}

#[test]
fn observer_sees_every_iteration_and_cancel_stops() {
    let problem = problem_2d(11, 3.0);
    for evaluation in EVALUATIONS {
        let mut seen = Vec::new();
        let valid = settings_2d(evaluation).validate().unwrap();
        let out = PolicyIteration::run(
            &problem,
            &valid,
            &mut |r| seen.push((r.iteration, r.changed, r.residual)),
            CancelFlag::never(),
        )
        .unwrap();
        assert_eq!(seen.len(), out.reports.len());
        assert!(seen
            .iter()
            .enumerate()
            .all(|(k, r)| r.0 == k + 1 && r.2 < 1e-8));
        assert_eq!(seen.last().map(|r| r.1), Some(0));
        let raised = CancelFlag::new();
        raised.cancel();
        let cancelled = PolicyIteration::run(&problem, &valid, &mut |_| {}, &raised).unwrap();
        assert_eq!(cancelled.termination, Termination::Cancelled);
        assert!(cancelled.reports.is_empty());
        let mut capped = settings_2d(evaluation);
        capped.max_iterations = 1;
        let one = plan(&problem, &capped).unwrap();
        assert_eq!(one.reports.len(), 1);
        assert_eq!(
            one.termination,
            if one.reports[0].changed == 0 {
                Termination::PolicyStable
            } else {
                Termination::MaxIterations
            }
        );
    }
}

/// Mark the moves toward +x unknown on the right half of the plane.
fn pessimistic_problem(evaluation: Evaluation) -> (PlanProblem, PlannerSettings) {
    let mut problem = problem_2d(15, 3.0);
    let a = problem.actions.len();
    for (i, pt) in problem.support.chunks_exact(2).enumerate() {
        if pt[0] > 0.0 {
            problem.moments.diagnostics[i * a + 1].unknown = true;
            problem.moments.diagnostics[i * a + 4].unknown = pt[1] > 1.0;
        }
        // A corner with no data at all: every action unknown.
        if pt[0] > 2.5 && pt[1] > 2.5 {
            for k in 0..a {
                problem.moments.diagnostics[i * a + k].unknown = true;
            }
        }
    }
    // Moves toward −x undefined in one strip: unknown under pessimism (never silently used).
    for (i, pt) in problem.support.chunks_exact(2).enumerate() {
        if pt[1] < -2.0 {
            problem.moments.diagnostics[i * a + 2].defined = false;
            problem.moments.mu[(i * a + 2) * 2] = f64::NAN;
        }
    }
    let mut settings = settings_2d(evaluation);
    // κ well above the reward range (|R| <= 25), so HALT is worse than any reachable outcome even
    // at the support edge, where the kernel value is least accurate (MOReL's condition on κ).
    settings.pessimism = Some(Pessimism {
        kind: PessimismKind::Morel,
        epsilon: Some(0.5),
        n_min: 5,
        kappa: 100.0,
    });
    (problem, settings)
}

#[test]
fn pessimism_never_picks_an_unknown_action_when_a_known_one_exists() {
    for evaluation in EVALUATIONS {
        let (problem, settings) = pessimistic_problem(evaluation);
        let out = plan(&problem, &settings).unwrap();
        let a = problem.actions.len();
        let status = out.policy.pair_status();
        let v = out.policy.supporting_values();
        let v_halt = -100.0 / (1.0 - GAMMA);
        let mut all_unknown = 0;
        for (i, pt) in problem.support.chunks_exact(2).enumerate() {
            let chosen = out.policy.actions_at_support()[i];
            let any_known = (0..a).any(|k| status[i * a + k] == PairStatus::Known);
            if any_known {
                assert_eq!(
                    status[i * a + chosen],
                    PairStatus::Known,
                    "state {i} at {pt:?} chose unknown {chosen}"
                );
                let ans = out.policy.action(pt, &[]).unwrap();
                assert_eq!(status[i * a + ans.action], PairStatus::Known);
            } else {
                all_unknown += 1;
                // Collocation pins a HALT row at V_halt (§4.5); the chain's unknown pair moves to
                // HALT after one step, so its row is the best R + γ V_halt (§4.8).
                let want = match evaluation {
                    Evaluation::Collocation => v_halt,
                    Evaluation::Chain => (0..a)
                        .map(|k| {
                            reward(pt[0], pt[1], [0.0, 1.0, 1.0, 1.0, 1.0][k]) + GAMMA * v_halt
                        })
                        .fold(f64::NEG_INFINITY, f64::max),
                };
                assert!(
                    (v[i] - want).abs() <= 1e-8 * want.abs(),
                    "{evaluation:?}: HALT row {i}: V={} want {want}",
                    v[i]
                );
                assert!(out.policy.action(pt, &[]).unwrap().out_of_support);
            }
            if pt[1] < -2.0 {
                assert_eq!(status[i * a + 2], PairStatus::Unknown);
            }
        }
        assert!(all_unknown >= 1);
    }
}

#[test]
fn undefined_moments_without_pessimism_are_never_chosen() {
    let mut problem = problem_2d(11, 3.0);
    let a = problem.actions.len();
    for i in 0..problem.support.len() / 2 {
        problem.moments.diagnostics[i * a + 3].defined = false;
    }
    for evaluation in EVALUATIONS {
        let out = plan(&problem, &settings_2d(evaluation)).unwrap();
        assert!(out.policy.actions_at_support().iter().all(|&x| x != 3));
        let ans = out.policy.action(&[0.1, -2.0], &[]).unwrap();
        assert!(ans.q_values[3].is_nan());
        assert_ne!(ans.action, 3);
    }
}

fn same_answer(x: &ActionAnswer, y: &ActionAnswer) -> bool {
    x.action == y.action
        && x.value.to_bits() == y.value.to_bits()
        && x.out_of_support == y.out_of_support
        && x.q_values
            .iter()
            .zip(&y.q_values)
            .all(|(a, b)| a.to_bits() == b.to_bits())
}

#[test]
fn serialise_round_trip_gives_identical_answers() {
    for evaluation in EVALUATIONS {
        let (problem, settings) = pessimistic_problem(evaluation);
        let out = plan(&problem, &settings).unwrap();
        let bytes = out.policy.to_bytes();
        let back = Policy::from_bytes(&bytes).unwrap();
        assert_eq!(back.to_bytes(), bytes);
        for k in 0..200 {
            let s = [
                -3.5 + 7.0 * ((k * 37) % 200) as f64 / 200.0,
                -3.5 + 7.0 * ((k * 91) % 200) as f64 / 200.0,
            ];
            assert!(
                same_answer(
                    &out.policy.action(&s, &[]).unwrap(),
                    &back.action(&s, &[]).unwrap()
                ),
                "at {s:?}"
            );
        }
        assert_eq!(
            Policy::from_bytes(b"nonsense").unwrap_err(),
            PolicyDecodeError::BadMagic
        );
        let mut v2 = bytes.clone();
        v2[8] = 9;
        assert_eq!(
            Policy::from_bytes(&v2).unwrap_err(),
            PolicyDecodeError::UnsupportedVersion(9)
        );
        assert!(matches!(
            Policy::from_bytes(&bytes[..bytes.len() / 2]).unwrap_err(),
            PolicyDecodeError::Body(_)
        ));
        assert_eq!(
            back.action(&[0.0], &[]).unwrap_err(),
            QueryError::Point(PointError::Length {
                field: "state".into(),
                expected: 2,
                got: 1,
                layout: String::new()
            })
        );
        assert_eq!(
            back.action(&[0.0, f64::NAN], &[]).unwrap_err(),
            QueryError::Point(PointError::NotFinite {
                field: "state".into(),
                index: 1
            })
        );
        // Finite but beyond the documented magnitude: typed, naming the value; at the limit it
        // is a query like any other (outside the support).
        assert_eq!(
            back.action(&[1e155, 0.0], &[]).unwrap_err(),
            QueryError::Point(PointError::TooLarge {
                field: "state".into(),
                index: 0,
                value: 1e155
            })
        );
        assert!(back.action(&[0.0, -MAX_QUERY_MAGNITUDE], &[]).is_ok());
    }
}

/// A chain policy stored in format 2 (moment fields without overlap classes or standard errors),
/// written by the code of that time: it is still read, its pairs get the overlap class their
/// `n_a` and `ess` imply and no standard error, and re-encoded in format 4 it answers bit for
/// bit as it did when read.
#[test]
fn format_two_policies_are_read_with_overlap_classes_and_no_standard_errors() {
    use causalnav_core::estimate::Overlap;
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/policy-v2-chain.bin"
    ))
    .unwrap();
    assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), 2);
    let policy = Policy::from_bytes(&bytes).unwrap();
    assert_eq!(policy.evaluation(), Evaluation::Chain);
    let m = policy.moments();
    assert!(m.mu_se.iter().all(|x| x.is_nan()));
    assert!(m.diagnostics.iter().any(|d| d.overlap == Overlap::Present));
    for d in &m.diagnostics {
        assert_eq!(d.overlap, Overlap::classify(d.n_a, d.ess));
    }
    let again = Policy::from_bytes(&policy.to_bytes()).unwrap();
    assert_eq!(
        u16::from_le_bytes([policy.to_bytes()[8], policy.to_bytes()[9]]),
        4
    );
    assert_eq!(again.to_bytes(), policy.to_bytes());
    let (d, dc) = (m.dim, policy.support_feature().len() / m.points);
    for i in 0..m.points {
        let state = &policy.support()[i * d..(i + 1) * d];
        let feature = &policy.support_feature()[i * dc..(i + 1) * dc];
        assert!(same_answer(
            &again.action(state, feature).unwrap(),
            &policy.action(state, feature).unwrap()
        ));
    }
}

/// A policy stored in format 1 (before the chain) by the code of that time, with the answers it
/// gave then: it is still read, as a collocation policy, and answers the same. The same action and
/// support flag exactly; values and Q to 1e-12 relative, not bit for bit, because the kernel sum's
/// order follows the SIMD width chosen at run time (the fixture was written on an AVX-512 machine;
/// an AVX2 one differs in the last ~10 bits).
#[test]
fn format_one_policies_are_still_served_as_collocation() {
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/policy-v1.bin"
    ))
    .unwrap();
    assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), 1);
    let policy = Policy::from_bytes(&bytes).unwrap();
    assert_eq!(policy.evaluation(), Evaluation::Collocation);
    assert_eq!(policy.settings().evaluation, Evaluation::Collocation);
    let answers: Vec<serde_json::Value> = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/policy-v1-answers.json"
        ))
        .unwrap(),
    )
    .unwrap();
    assert_eq!(answers.len(), 5);
    for want in answers {
        let state: Vec<f64> = serde_json::from_value(want["state"].clone()).unwrap();
        let got = policy.action(&state, &[]).unwrap();
        assert_eq!(got.action as u64, want["action"].as_u64().unwrap());
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1.0);
        let value = want["value"].as_f64().unwrap();
        assert!(close(got.value, value), "{} against {value}", got.value);
        assert_eq!(
            got.out_of_support,
            want["out_of_support"].as_bool().unwrap()
        );
        let q: Vec<f64> = serde_json::from_value(want["q_values"].clone()).unwrap();
        assert_eq!(got.q_values.len(), q.len());
        assert!(got
            .q_values
            .iter()
            .zip(&q)
            .all(|(a, b)| close(*a, *b) || (a.is_nan() && b.is_nan())));
    }
    // Re-encoded, it is a policy of the current format (4) with the same answers.
    let again = Policy::from_bytes(&policy.to_bytes()).unwrap();
    assert_eq!(
        u16::from_le_bytes([again.to_bytes()[8], again.to_bytes()[9]]),
        4
    );
    assert!(same_answer(
        &again.action(&[0.4, -0.2], &[]).unwrap(),
        &policy.action(&[0.4, -0.2], &[]).unwrap()
    ));
}

#[test]
fn halton_support_and_derived_lengthscales_plan() {
    let support = causalnav_core::plan::supporting_states(
        &SupportSpec {
            layout: SupportLayout::Halton,
            n: 300,
            bounds: Some(vec![[-3.0, 3.0], [-3.0, 3.0]]),
            margin: 0.25,
            ..SupportSpec::default()
        },
        &[],
        &[false, false],
    )
    .unwrap();
    assert_eq!(support.len(), 600);
    let mut problem = problem_2d(2, 3.0);
    let template = problem.moments.clone();
    let n = 300;
    let a = problem.actions.len();
    let mut m = MomentField::new(n, a, 2, ShiftFrame::World);
    for i in 0..n {
        for k in 0..a {
            let o = i * a + k;
            m.mu[o * 2..o * 2 + 2].copy_from_slice(template.mu(0, k));
            m.sigma[o * 4..o * 4 + 4].copy_from_slice(template.sigma(0, k));
            m.diagnostics[o] = known();
        }
    }
    problem.support = support;
    problem.moments = m;
    problem.terminal = vec![None; n];
    for evaluation in EVALUATIONS {
        let out = plan(&problem, &settings_2d(evaluation)).unwrap();
        assert_eq!(out.policy.lengthscales().len(), 2);

        // Near the origin the optimal action is to stay; far right it is to move left (−x).
        assert_eq!(
            out.policy.action(&[0.0, 0.0], &[]).unwrap().action,
            0,
            "{evaluation:?}"
        );
        assert_eq!(
            out.policy.action(&[2.0, 0.1], &[]).unwrap().action,
            2,
            "{evaluation:?}"
        );
    }
}

/// A random 2-D problem: an m×m grid on [−half, half]², per-action drift and noise, and some
/// pairs without an estimate.
fn random_problem(
    m: usize,
    half: f64,
    moves: &[([f64; 2], f64)],
    undefined: &[bool],
) -> PlanProblem {
    let mut problem = problem_2d(m, half);
    let n = m * m;
    let a = problem.actions.len();
    for p in 0..n {
        for k in 0..a {
            let o = p * a + k;
            let (mu, noise) = moves[k];
            problem.moments.mu[o * 2..o * 2 + 2].copy_from_slice(&mu);
            let s = &mut problem.moments.sigma[o * 4..o * 4 + 4];
            s.copy_from_slice(&[
                mu[0] * mu[0] + noise,
                mu[0] * mu[1],
                mu[0] * mu[1],
                mu[1] * mu[1] + noise,
            ]);
            // Action 0 stays defined everywhere, so every state has a choice.
            if k > 0 && undefined[o % undefined.len()] {
                problem.moments.mu[o * 2..o * 2 + 2].fill(f64::NAN);
                problem.moments.sigma[o * 4..o * 4 + 4].fill(f64::NAN);
                problem.moments.diagnostics[o].defined = false;
            }
        }
    }
    problem
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]

    /// Any solved policy encodes to bytes that decode to a policy with the same encoding and
    /// bit-identical answers, inside and outside its support (docs/design.md §4.11).
    #[test]
    fn any_policy_survives_encode_then_decode(
        m in 3usize..7,
        half in 1.0f64..4.0,
        moves in proptest::collection::vec(
            ((-0.3f64..0.3, -0.3f64..0.3), 0.005f64..0.05).prop_map(|((x, y), v)| ([x, y], v)),
            5,
        ),
        undefined in proptest::collection::vec(proptest::bool::weighted(0.2), 1..16),
        chain in proptest::bool::ANY,
        queries in proptest::collection::vec((-6.0f64..6.0, -6.0f64..6.0), 20),
    ) {
        let problem = random_problem(m, half, &moves, &undefined);
        let evaluation = if chain { Evaluation::Chain } else { Evaluation::Collocation };
        let settings = PlannerSettings { max_iterations: 10, ..settings_2d(evaluation) };
        let out = plan(&problem, &settings);
        prop_assume!(out.is_ok(), "the random problem did not plan: {:?}", out.err());
        let policy = out.expect("checked above").policy;
        let bytes = policy.to_bytes();
        let back = Policy::from_bytes(&bytes).expect("a policy's own bytes decode");
        prop_assert_eq!(back.to_bytes(), bytes);
        for (x, y) in queries {
            match (policy.action(&[x, y], &[]), back.action(&[x, y], &[])) {
                (Ok(p), Ok(q)) => prop_assert!(same_answer(&p, &q), "at ({}, {})", x, y),
                (Err(p), Err(q)) => prop_assert_eq!(p, q),
                (p, q) => prop_assert!(false, "at ({}, {}): {:?} vs {:?}", x, y, p, q),
            }
        }
    }
}

/// A stored policy whose pose names a state dimension past the state (an input the
/// `policy_decode` fuzz target found): refused when decoded, where it used to decode and then
/// panic at its first body-frame query.
#[test]
fn a_pose_outside_the_state_is_refused_at_decode() {
    let reason = invalid_reason(&fixture("policy-pose-out-of-range.bin"));
    assert!(reason.starts_with("pose (x "), "{reason}");
}

/// The bytes of a file under `tests/fixtures/`.
fn fixture(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// Why decoding refuses `bytes` as an invalid policy; any other outcome fails the test.
fn invalid_reason(bytes: &[u8]) -> String {
    match Policy::from_bytes(bytes) {
        Err(PolicyDecodeError::Invalid(reason)) => reason,
        Err(other) => panic!("refused for another reason: {other}"),
        Ok(_) => panic!("the policy decoded"),
    }
}

/// A stored policy whose scattered supporting states spread over more cells than a u64 cell
/// key holds (an input the `policy_decode` fuzz target found): it decodes or fails with an
/// error, where building the simplex cache used to overflow (a panic with debug assertions, a
/// walk over ~10¹² cells without), and a decoded one answers at its first supporting state.
#[test]
fn a_scattered_support_too_wide_for_the_cell_grid_is_handled() {
    if let Ok(policy) = Policy::from_bytes(&fixture("policy-wide-scattered-support.bin")) {
        let d = policy.support().len() / policy.len();
        let first = &policy.support()[..d];
        let answered = (0..=4).any(|dc| policy.action(first, &vec![0.0; dc]).is_ok());
        assert!(answered, "no feature length answers at a supporting state");
    }
}

/// A stored collocation policy whose supporting coordinates (near −1e155 and 5e303) are
/// finite but overflow once divided by the lengthscales (an input the `policy_decode` fuzz
/// target found): the cell count along that span cast to `usize::MAX`, the product over
/// dimensions wrapped, and building the cell list panicked. It is refused at decode, naming
/// the state. (A finite span past f64 is built safely too: `plan::index`'s unit tests.)
#[test]
fn a_collocation_support_that_overflows_its_scaling_is_refused_at_decode() {
    assert_eq!(
        invalid_reason(&fixture("policy-collocation-span-overflow.bin")),
        "supporting state 0 overflows when divided by its lengthscales"
    );
}

/// Decoding refuses a supporting state that is not finite, naming it.
#[test]
fn a_supporting_state_that_is_not_finite_is_refused_at_decode() {
    let mut bytes = fixture("policy-collocation-span-overflow.bin");
    // The fixture's 5e303 (f64 bits 0x7F00…00, little-endian) becomes +∞ (0x7FF0…00).
    let at = bytes
        .windows(8)
        .position(|w| w == 0x7F00_0000_0000_0000u64.to_le_bytes())
        .expect("the fixture holds 5e303");
    bytes[at..at + 8].copy_from_slice(&f64::INFINITY.to_le_bytes());
    let reason = invalid_reason(&bytes);
    assert!(
        reason.starts_with("supporting state ") && reason.ends_with(" is not finite"),
        "{reason}"
    );
}
