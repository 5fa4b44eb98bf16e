#![allow(clippy::needless_range_loop)]
//! Closed forms: k = n with logged propensities (IPW to 1e-12), a hand-computed DR with PSD
//! projection, and the frames of the shifts (§3.1, §3.4).
use causalnav_core::estimate::{rotate_mu_to_body, rotate_sigma_to_body};
use causalnav_core::estimate::{
    rotate_mu_to_world, rotate_sigma_to_world, wrap_angle, ActionSpec, Dataset, DimKind,
    EstimatorKind, EstimatorSettings, MomentEstimator, MomentField, Normalization, Overlap,
    PoseIndex, PropensitySource, Schema, ShiftFrame, StateDim, Transition,
};
use causalnav_core::QueryPoints;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::sync::Arc;

/// One query point (x, y, heading, friction) of `pose_schema`.
fn pose_point(u: &[f64; 4]) -> QueryPoints {
    QueryPoints::from_flat(u.to_vec(), 3, 1).unwrap()
}

fn pose_schema(actions: usize) -> Schema {
    let mut s = causalnav_core::estimate::synthetic::SyntheticSpec::reference(0)
        .model()
        .schema();
    s.actions = (0..actions)
        .map(|a| ActionSpec {
            name: format!("a{a}"),
            params: vec![a as f64, 0.0],
        })
        .collect();
    s
}

fn random_rows(n: usize, actions: usize, seed: u64) -> Vec<Transition> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let s = vec![
                rng.random::<f64>() * 5.0,
                rng.random::<f64>() * 5.0,
                3.0 * rng.random::<f64>() - 1.5,
            ];
            let next = vec![
                s[0] + rng.random::<f64>() - 0.5,
                s[1] + rng.random::<f64>() - 0.5,
                wrap_angle(s[2] + 4.0 * rng.random::<f64>() - 2.0),
            ];
            Transition {
                episode: "e".into(),
                t: i as i64,
                state: s,
                feature: vec![rng.random::<f64>()],
                action: rng.random_range(0..actions),
                next_state: next,
                propensity: Some(0.05 + 0.95 * rng.random::<f64>()),
                reward: Some(rng.random::<f64>()),
                terminal: None,
            }
        })
        .collect()
}

#[test]
fn ipw_with_k_equal_n_and_logged_propensities_is_the_weighted_mean() {
    let n = 40;
    let rows = random_rows(n, 3, 11);
    let data = Arc::new(Dataset::from_transitions(pose_schema(3), &rows).unwrap());
    let u = [2.0, 2.5, 0.3, 0.4];
    for norm in [Normalization::Hajek, Normalization::HorvitzThompson] {
        let settings = EstimatorSettings {
            estimator: EstimatorKind::Ipw,
            normalization: norm,
            k: n,
            propensity: PropensitySource::Logged,
            frame: Some(ShiftFrame::World),
            ..Default::default()
        }
        .validate(&data.schema)
        .unwrap();
        let est = MomentEstimator::new(Arc::clone(&data), settings).unwrap();
        let field = est.field(&est.query_points(&u).unwrap()).unwrap();
        for a in 0..3 {
            let mut sw = 0.0;
            let mut sw2 = 0.0;
            let mut mu = [0.0; 3];
            let mut sigma = [0.0; 9];
            let mut bmin = f64::INFINITY;
            for r in rows.iter().filter(|r| r.action == a) {
                let b = r.propensity.unwrap();
                let ds = [
                    r.next_state[0] - r.state[0],
                    r.next_state[1] - r.state[1],
                    wrap_angle(r.next_state[2] - r.state[2]),
                ];
                sw += 1.0 / b;
                sw2 += 1.0 / (b * b);
                bmin = bmin.min(b);
                for i in 0..3 {
                    mu[i] += ds[i] / b;
                    for j in 0..3 {
                        sigma[i * 3 + j] += ds[i] * ds[j] / b;
                    }
                }
            }
            let den = match norm {
                Normalization::Hajek => sw,
                Normalization::HorvitzThompson => n as f64,
            };
            for i in 0..3 {
                assert!((field.mu(0, a)[i] - mu[i] / den).abs() < 1e-12);
            }
            for ij in 0..9 {
                assert!((field.sigma(0, a)[ij] - sigma[ij] / den).abs() < 1e-12);
            }
            let dg = field.diagnostics(0, a);
            assert!(dg.defined && !dg.psd_projected);
            assert_eq!(
                dg.n_a as usize,
                rows.iter().filter(|r| r.action == a).count()
            );
            assert!((dg.ess - sw * sw / sw2).abs() < 1e-9);
            assert!((dg.weight_ratio - sw / n as f64).abs() < 1e-12);
            assert_eq!(dg.e_min, bmin);
            assert_eq!(dg.n_clipped, 0);
        }
    }
}

/// A 1-D dataset small enough to do DR by hand (§3.4, HT, k = n = 3, k_reg = 2):
/// A: x=0, a=0, Δ=0, b=0.1;  B: x=0.1, a=0, Δ=10, b=1;  C: x=5, a=1, Δ=1, b=1.
/// f̂_0 = (0+10)/2 = 5 and ĝ_0 = (0+100)/2 = 50 at every row (both action-0 rows are the
/// 2 nearest of action 0 to any point). Weights w_A = 10, w_B = 1.
/// μ = 5 + (10(0−5) + 1(10−5))/3 = −10,  σ = 50 + (10(0−50) + 1(100−50))/3 = −100 < 0.
#[test]
fn dr_by_hand_and_negative_second_moment_is_projected_and_flagged() {
    let rows = [
        line_row(0.0, 0, 0.0, 0.1),
        line_row(0.1, 0, 10.0, 1.0),
        line_row(5.0, 1, 1.0, 1.0),
    ];
    let data = Arc::new(Dataset::from_transitions(line_schema(), &rows).unwrap());
    let settings = EstimatorSettings {
        estimator: EstimatorKind::Dr,
        normalization: Normalization::HorvitzThompson,
        k: 3,
        k_reg: 2,
        propensity: PropensitySource::Logged,
        ..Default::default()
    }
    .validate(&data.schema)
    .unwrap();
    let est = MomentEstimator::new(Arc::clone(&data), settings).unwrap();
    let one = est.query_points(&[1.0]).unwrap();
    let field = est.field(&one).unwrap();
    assert!((field.mu(0, 0)[0] + 10.0).abs() < 1e-12);
    let dg = field.diagnostics(0, 0);
    assert!(dg.defined && dg.psd_projected);
    assert_eq!(field.sigma(0, 0)[0], 0.0);
    // The reward uses the same estimator: r = Δ here, so it equals μ.
    let r = est.reward_field(&one).unwrap();
    assert!((r[0] + 10.0).abs() < 1e-12);
    // Action 1: f̂_1 = 1 everywhere, one row with w = 1: μ = 1 + (1−1)/3 = 1, σ = 1, PSD.
    assert!((field.mu(0, 1)[0] - 1.0).abs() < 1e-12);
    assert!(!field.diagnostics(0, 1).psd_projected);
}

/// One linear state x and two actions, a0 and a1.
fn line_schema() -> Schema {
    Schema {
        state: vec![StateDim {
            name: "x".into(),
            kind: DimKind::Linear,
        }],
        features: vec![],
        action_params: vec![],
        actions: vec![
            ActionSpec {
                name: "a0".into(),
                params: vec![],
            },
            ActionSpec {
                name: "a1".into(),
                params: vec![],
            },
        ],
        pose: None,
        map: None,
    }
}

/// A `line_schema` row at x with action a, shift (and reward) d and logged propensity b.
fn line_row(x: f64, a: usize, d: f64, b: f64) -> Transition {
    Transition {
        episode: "e".into(),
        t: 0,
        state: vec![x],
        feature: vec![],
        action: a,
        next_state: vec![x + d],
        propensity: Some(b),
        reward: Some(d),
        terminal: None,
    }
}

/// Logged propensities and raw units (scale 1) on the line.
fn line_settings() -> EstimatorSettings {
    EstimatorSettings {
        propensity: PropensitySource::Logged,
        scale: Some(vec![1.0]),
        ..Default::default()
    }
}

/// The moment field of `data` under `settings` at the single point x.
fn line_field(data: &Arc<Dataset>, settings: EstimatorSettings, x: f64) -> MomentField {
    let valid = settings.validate(&data.schema).unwrap();
    let est = MomentEstimator::new(Arc::clone(data), valid).unwrap();
    est.field(&est.query_points(&[x]).unwrap()).unwrap()
}

/// A 1-D dataset of two actions: a0 at x = 0 and 0.1 (Δ = 0, 10), a1 at x = −1 and 1.1
/// (Δ = 2, 4), logged propensities.
fn two_action_line(b: [f64; 4]) -> Arc<Dataset> {
    let rows = [
        line_row(0.0, 0, 0.0, b[0]),
        line_row(0.1, 0, 10.0, b[1]),
        line_row(-1.0, 1, 2.0, b[2]),
        line_row(1.1, 1, 4.0, b[3]),
    ];
    Arc::new(Dataset::from_transitions(line_schema(), &rows).unwrap())
}

/// Where no neighbour took the action, DR is the mean of f̂_a over N(u), flagged `overlap:
/// none` and without a standard error; IPW stays undefined (§3.4, §3.5).
#[test]
fn dr_falls_back_to_its_outcome_model_where_no_neighbour_took_the_action() {
    let data = two_action_line([0.5; 4]);
    let run = |estimator| {
        let s = EstimatorSettings {
            estimator,
            k: 2,
            k_reg: 1,
            ..line_settings()
        };
        line_field(&data, s, 0.05)
    };
    // N(0.05) = the two a0 rows. f̂_1(0) = Δ of the a1 row at −1 (nearer than 1.1) = 2;
    // f̂_1(0.1) = Δ of the a1 row at 1.1 = 4. So μ = 3, σ = (4 + 16)/2 = 10.
    let dr = run(EstimatorKind::Dr);
    let dg = dr.diagnostics(0, 1);
    assert!(dg.defined && dg.n_a == 0 && dg.overlap == Overlap::None && dg.fallback);
    assert!((dr.mu(0, 1)[0] - 3.0).abs() < 1e-12);
    assert!((dr.sigma(0, 1)[0] - 10.0).abs() < 1e-12);
    assert!(dr.mu_se(0, 1)[0].is_nan());
    // a0 has both neighbours (ESS 2 < 5: thin); μ = mean f̂_0 + Hájek residual mean = 5.
    assert_eq!(dr.diagnostics(0, 0).overlap, Overlap::Thin);
    assert!((dr.mu(0, 0)[0] - 5.0).abs() < 1e-12);
    let ipw = run(EstimatorKind::Ipw);
    let dg = ipw.diagnostics(0, 1);
    assert!(!dg.defined && dg.overlap == Overlap::None && !dg.fallback);
    assert!(ipw.mu(0, 1)[0].is_nan() && ipw.mu_se(0, 1)[0].is_nan());
}

/// With equal weights the Hájek IPW standard error is the plain standard error of a mean,
/// sd/√n with sd over n − 1 (§3.5): six a-rows with Δ = 0..5 give μ = 2.5 and
/// se = √(3.5/6). Horvitz–Thompson with b = 0.5 is the mean of ψ = wΔ = 2Δ over N(u), so its SE
/// is twice that. With four such rows (ESS 4 < 5) there is no standard error.
#[test]
fn ipw_standard_errors_reduce_to_the_standard_error_of_a_mean() {
    let rows: Vec<Transition> = (0..6)
        .map(|i| line_row(0.01 * i as f64, 0, i as f64, 0.5))
        .collect();
    let data = Arc::new(Dataset::from_transitions(line_schema(), &rows).unwrap());
    let run = |normalization, k| {
        let s = EstimatorSettings {
            estimator: EstimatorKind::Ipw,
            normalization,
            k,
            ..line_settings()
        };
        line_field(&data, s, 0.025)
    };
    let se = (3.5f64 / 6.0).sqrt();
    let hajek = run(Normalization::Hajek, 6);
    assert!((hajek.mu(0, 0)[0] - 2.5).abs() < 1e-12);
    assert!((hajek.mu_se(0, 0)[0] - se).abs() < 1e-12);
    // HT: μ = Σ 2Δ / 6 = 5, and ψ = 2Δ has twice Δ's standard deviation.
    let ht = run(Normalization::HorvitzThompson, 6);
    assert!((ht.mu(0, 0)[0] - 5.0).abs() < 1e-12);
    assert!((ht.mu_se(0, 0)[0] - 2.0 * se).abs() < 1e-12);
    let thin = run(Normalization::Hajek, 4);
    assert!(thin.diagnostics(0, 0).defined && thin.diagnostics(0, 0).overlap == Overlap::Thin);
    assert!(thin.mu_se(0, 0)[0].is_nan());
}

#[test]
fn undefined_when_no_neighbour_has_the_action_and_never_zero() {
    let rows = random_rows(60, 2, 5);
    let mut schema = pose_schema(3);
    schema.actions[2].name = "never".into();
    let data = Arc::new(Dataset::from_transitions(schema, &rows).unwrap());
    for kind in [
        EstimatorKind::Regression,
        EstimatorKind::Ipw,
        EstimatorKind::Dr,
    ] {
        let s = EstimatorSettings {
            estimator: kind,
            k: 8,
            ..Default::default()
        }
        .validate(&data.schema)
        .unwrap();
        let f = MomentEstimator::new(Arc::clone(&data), s)
            .unwrap()
            .field(&pose_point(&[2.0, 2.0, 0.0, 0.5]))
            .unwrap();
        let dg = f.diagnostics(0, 2);
        assert!(!dg.defined && dg.n_a == 0 && dg.ess == 0.0 && dg.e_min.is_nan());
        assert!(f.mu(0, 2).iter().all(|x| x.is_nan()));
        assert!(f.sigma(0, 2).iter().all(|x| x.is_nan()));
        assert!(f.diagnostics(0, 0).defined || kind != EstimatorKind::Regression);
    }
}

#[test]
fn heading_shift_wraps_at_pi() {
    // Every transition turns from 3.1 to −3.1: a +0.083 turn, not −6.2.
    let rows: Vec<Transition> = (0..10)
        .map(|i| Transition {
            episode: "e".into(),
            t: i,
            state: vec![i as f64, 0.0, 3.1],
            feature: vec![0.5],
            action: 0,
            next_state: vec![i as f64 + 1.0, 0.0, -3.1],
            propensity: Some(1.0),
            reward: None,
            terminal: None,
        })
        .collect();
    let data = Arc::new(Dataset::from_transitions(pose_schema(1), &rows).unwrap());
    for frame in [ShiftFrame::World, ShiftFrame::Body] {
        let s = EstimatorSettings {
            estimator: EstimatorKind::Ipw,
            k: 10,
            frame: Some(frame),
            ..Default::default()
        }
        .validate(&data.schema)
        .unwrap();
        let f = MomentEstimator::new(Arc::clone(&data), s)
            .unwrap()
            .field(&pose_point(&[3.0, 0.0, 3.1, 0.5]))
            .unwrap();
        let want = 2.0 * std::f64::consts::PI - 6.2;
        assert!(
            (f.mu(0, 0)[2] - want).abs() < 1e-12,
            "{frame:?}: {}",
            f.mu(0, 0)[2]
        );
        // In body frame the world +x move at heading 3.1 is backwards: forward = cos(3.1).
        if frame == ShiftFrame::Body {
            assert!((f.mu(0, 0)[0] - 3.1f64.cos()).abs() < 1e-12);
            assert!((f.mu(0, 0)[1] + 3.1f64.sin()).abs() < 1e-12);
        }
    }
}

#[test]
fn neighbourhoods_wrap_across_pi() {
    // Rows at headings near +π and near −π are neighbours of a query at π − 0.01.
    let rows: Vec<Transition> = [3.13, -3.13, 0.0, 1.5, -1.5]
        .iter()
        .enumerate()
        .map(|(i, &h)| Transition {
            episode: "e".into(),
            t: i as i64,
            state: vec![0.0, 0.0, h],
            feature: vec![0.5],
            action: 0,
            next_state: vec![0.0, 0.0, h],
            propensity: None,
            reward: None,
            terminal: None,
        })
        .collect();
    let data = Arc::new(Dataset::from_transitions(pose_schema(1), &rows).unwrap());
    let s = EstimatorSettings {
        k: 2,
        scale: Some(vec![1.0; 4]),
        ..Default::default()
    }
    .validate(&data.schema)
    .unwrap();
    let est = MomentEstimator::new(data, s).unwrap();
    let nb = est
        .neighbourhoods(&pose_point(&[0.0, 0.0, std::f64::consts::PI - 0.01, 0.5]))
        .unwrap();
    let rows: Vec<usize> = nb[0].iter().map(|x| x.0).collect();
    assert_eq!(rows, vec![0, 1]);
    let gap = 2.0 * std::f64::consts::PI - 3.13 - (std::f64::consts::PI - 0.01);
    assert!((nb[0][1].1 - gap).abs() < 1e-12);
}

#[test]
fn world_body_world_round_trip_and_explicit_rotation() {
    // Pose at non-leading indices: state (speed, heading, x, y).
    let pose = PoseIndex {
        x: 2,
        y: 3,
        heading: 1,
    };
    let mut rng = StdRng::seed_from_u64(3);
    for _ in 0..50 {
        let h = 6.0 * rng.random::<f64>() - 3.0;
        let mu0: Vec<f64> = (0..4).map(|_| rng.random::<f64>() - 0.5).collect();
        let l: Vec<f64> = (0..16).map(|_| rng.random::<f64>() - 0.5).collect();
        // σ = L Lᵀ, symmetric PSD.
        let s0: Vec<f64> = (0..16)
            .map(|ij| {
                (0..4)
                    .map(|k| l[(ij / 4) * 4 + k] * l[(ij % 4) * 4 + k])
                    .sum()
            })
            .collect();
        let mut mu = mu0.clone();
        let mut s = s0.clone();
        rotate_mu_to_world(&mut mu, pose, h);
        rotate_sigma_to_world(&mut s, 4, pose, h);
        // Against R μ and R σ Rᵀ with R the identity except the (x, y) block.
        let mut r = nalgebra::DMatrix::<f64>::identity(4, 4);
        r[(2, 2)] = h.cos();
        r[(2, 3)] = -h.sin();
        r[(3, 2)] = h.sin();
        r[(3, 3)] = h.cos();
        let want_mu = &r * nalgebra::DVector::from_vec(mu0.clone());
        let want_s = &r * nalgebra::DMatrix::from_row_slice(4, 4, &s0) * r.transpose();
        for i in 0..4 {
            assert!((mu[i] - want_mu[i]).abs() < 1e-12);
            for j in 0..4 {
                assert!((s[i * 4 + j] - want_s[(i, j)]).abs() < 1e-12);
            }
        }
        rotate_mu_to_body(&mut mu, pose, h);
        rotate_sigma_to_body(&mut s, 4, pose, h);
        for i in 0..4 {
            assert!((mu[i] - mu0[i]).abs() < 1e-12);
        }
        for ij in 0..16 {
            assert!((s[ij] - s0[ij]).abs() < 1e-12);
        }
    }
}

#[test]
fn body_frame_moments_rotate_to_the_world_frame_moments() {
    // All rows share one heading, so rotating the body-frame IPW moments gives the world ones.
    let mut rows = random_rows(30, 1, 9);
    for r in rows.iter_mut() {
        r.state[2] = 2.2;
        r.next_state[2] = wrap_angle(2.2 + 0.3 * (r.next_state[0] - r.state[0]));
    }
    let data = Arc::new(Dataset::from_transitions(pose_schema(1), &rows).unwrap());
    let field = |frame| {
        let s = EstimatorSettings {
            estimator: EstimatorKind::Ipw,
            k: 30,
            frame: Some(frame),
            ..Default::default()
        }
        .validate(&data.schema)
        .unwrap();
        MomentEstimator::new(Arc::clone(&data), s)
            .unwrap()
            .field(&pose_point(&[2.0, 2.0, 2.2, 0.5]))
            .unwrap()
    };
    let (w, b) = (field(ShiftFrame::World), field(ShiftFrame::Body));
    let pose = data.schema.pose_index().unwrap();
    let mut mu = b.mu(0, 0).to_vec();
    let mut s = b.sigma(0, 0).to_vec();
    rotate_mu_to_world(&mut mu, pose, 2.2);
    rotate_sigma_to_world(&mut s, 3, pose, 2.2);
    for i in 0..3 {
        assert!((mu[i] - w.mu(0, 0)[i]).abs() < 1e-12);
    }
    for ij in 0..9 {
        assert!((s[ij] - w.sigma(0, 0)[ij]).abs() < 1e-12);
    }
}
