#![allow(clippy::needless_range_loop)]
//! Estimators against known truth on synthetic logs (docs/design.md §3.4, issue 2): randomised logging
//! (all agree with the truth within the noise) and confounded logging (IPW and DR less biased
//! than Regression against the subpopulation truth).
use causalnav_core::estimate::synthetic::{Logging, SyntheticModel, SyntheticSpec};
use causalnav_core::estimate::{
    Dataset, EstimatorKind, EstimatorSettings, MomentEstimator, MomentField, PropensitySource,
};
use causalnav_core::QueryPoints;
use std::sync::Arc;

fn spec(transitions: usize, logging: Logging, seed: u64) -> SyntheticSpec {
    SyntheticSpec {
        transitions,
        speeds: vec![0.5, 1.5, 2.5],
        turn_rates: vec![-1.0, 0.0, 1.0],
        logging,
        ..SyntheticSpec::reference(seed)
    }
}

/// Body-frame moments are heading-invariant here, so heading leaves the metric (§3.2).
fn settings(kind: EstimatorKind) -> EstimatorSettings {
    EstimatorSettings {
        estimator: kind,
        exclude: vec!["heading".into()],
        ..Default::default()
    }
}

fn field(
    data: &Arc<Dataset>,
    s: EstimatorSettings,
    points: &QueryPoints,
) -> (MomentEstimator, MomentField) {
    let est = MomentEstimator::new(Arc::clone(data), s.validate(&data.schema).unwrap()).unwrap();
    let f = est.field(points).unwrap();
    (est, f)
}

/// Randomised logging. Under the noise alone each estimate is unbiased for the truth with
/// variance s²/n_eff per component: n_eff = k_reg for Regression (a mean of k_reg independent
/// shifts) and the effective sample size (Σw)²/Σw² for IPW and DR (a weighted mean). For μ,
/// s² is the model's noise variance; for the diagonal of σ, Var(Δ²) = 2s⁴ + 4m²s² (Gaussian).
/// So z = error/√(var/n_eff) has mean z² ≈ 1, whose sampling spread over the ~5000 z's here is
/// ≈ 0.02. We allow mean z² < 1.5 for the smoothing bias of the neighbourhoods and the
/// variation of s within them; an estimator biased by one standard error would give ≈ 2.
#[test]
fn randomised_logging_all_estimators_agree_with_truth_within_noise() {
    let synth = spec(40_000, Logging::Randomised, 21).generate().unwrap();
    let model = synth.model.clone();
    let data = Arc::new(synth.dataset);
    let points = model.query_points(200, 2.0, 5);
    for kind in [
        EstimatorKind::Regression,
        EstimatorKind::Ipw,
        EstimatorKind::Dr,
    ] {
        let (_, f) = field(&data, settings(kind), &points);
        let (mut z2_mu, mut z2_sigma, mut z_mu, mut n) = (0.0, 0.0, 0.0, 0usize);
        for t in 0..f.points {
            let c = points.row(t)[3];
            for a in 0..f.actions {
                let dg = f.diagnostics(t, a);
                if !dg.defined {
                    continue;
                }
                let n_eff = match kind {
                    EstimatorKind::Regression => 16.0,
                    _ => dg.ess,
                };
                let m = model.mean_shift(c, a);
                let s = model.noise_std(c, a);
                let sm = model.second_moment(c, a);
                for j in 0..3 {
                    let z = (f.mu(t, a)[j] - m[j]) / (s[j] / n_eff.sqrt());
                    z2_mu += z * z;
                    z_mu += z;
                    let var2 = 2.0 * s[j].powi(4) + 4.0 * m[j] * m[j] * s[j] * s[j];
                    let z = (f.sigma(t, a)[j * 3 + j] - sm[j * 3 + j]) / (var2 / n_eff).sqrt();
                    z2_sigma += z * z;
                }
                n += 3;
            }
        }
        let (z2_mu, z2_sigma, z_mu) = (z2_mu / n as f64, z2_sigma / n as f64, z_mu / n as f64);
        println!("{kind:?}: mean z² μ {z2_mu:.3}, σ {z2_sigma:.3}, mean z μ {z_mu:.3} over {n}");
        assert!(n > 3000, "too few defined estimates: {n}");
        assert!(
            z2_mu < 1.5 && z2_sigma < 1.5,
            "{kind:?}: {z2_mu} {z2_sigma}"
        );
        // No systematic offset: the mean z of an unbiased estimator is 0 ± 1/√n ≈ 0.015.
        assert!(z_mu.abs() < 0.15, "{kind:?}: mean z {z_mu}");
    }
}

/// Per action: mean (over query points where it occurs in N(u)) of estimate − subpopulation
/// truth, for the forward component; returns the RMS over actions of those biases, the RMSE
/// over all (point, action) pairs and the number of pairs.
fn bias_and_rmse(
    est: &MomentEstimator,
    f: &MomentField,
    model: &SyntheticModel,
    points: &QueryPoints,
) -> (f64, f64, usize) {
    let data = est.dataset();
    let mut sum = vec![0.0; f.actions];
    let mut cnt = vec![0usize; f.actions];
    let mut sq = 0.0;
    let hoods = est.neighbourhoods(points).unwrap();
    for (t, hood) in hoods.iter().enumerate().take(f.points) {
        for a in 0..f.actions {
            if f.diagnostics(t, a).n_a == 0 {
                continue;
            }
            let truth = hood
                .iter()
                .map(|&(i, _)| model.mean_shift(data.feature_row(i)[0], a)[0])
                .sum::<f64>()
                / hood.len() as f64;
            let e = f.mu(t, a)[0] - truth;
            sum[a] += e;
            cnt[a] += 1;
            sq += e * e;
        }
    }
    let n: usize = cnt.iter().sum();
    let per_action: Vec<f64> = sum
        .iter()
        .zip(&cnt)
        .map(|(s, &c)| s / c.max(1) as f64)
        .collect();
    let rms_bias = (per_action.iter().map(|b| b * b).sum::<f64>() / f.actions as f64).sqrt();
    println!("  per-action forward bias: {per_action:.4?}");
    (rms_bias, (sq / n as f64).sqrt(), n)
}

/// Confounded logging: aggressive actions mostly on high friction (log-odds slope 12), queried
/// on low friction (c < 0.3), where fast actions are rare. Regression's k_reg nearest
/// transitions of a rare action reach towards where it is common, higher friction, so it is
/// optimistic about fast actions on ice; IPW and DR use only N(u)'s own transitions, reweighted,
/// and must show less than half of Regression's bias against the subpopulation truth.
///
/// The shift noise is 0.005 here so that the systematic part is measured, not the noise of
/// the few fast transitions on ice (with the reference noise 0.05 the per-action means would
/// carry a standard error of ~0.01, as large as the bias). A second run at the reference noise
/// reports RMSE, where the estimators trade bias for variance.
#[test]
fn confounded_logging_ipw_and_dr_less_biased_than_regression() {
    let run = |noise: f64| {
        let synth = SyntheticSpec {
            noise,
            ..spec(20_000, Logging::Confounded { strength: 12.0 }, 33)
        }
        .generate()
        .unwrap();
        let model = synth.model.clone();
        let data = Arc::new(synth.dataset);
        let low_friction: Vec<f64> = model
            .query_points(6000, 2.0, 9)
            .as_flat()
            .chunks_exact(4)
            .filter(|p| p[3] < 0.3)
            .take(600)
            .flatten()
            .copied()
            .collect();
        let points = QueryPoints::from_flat(low_friction, 3, 1).unwrap();
        assert_eq!(points.len(), 600);
        let mut res = Vec::new();
        for kind in [
            EstimatorKind::Regression,
            EstimatorKind::Ipw,
            EstimatorKind::Dr,
        ] {
            let (est, f) = field(&data, settings(kind), &points);
            println!("noise {noise}, {kind:?}:");
            let (b, rmse, n) = bias_and_rmse(&est, &f, &model, &points);
            println!("  bias (RMS over actions) {b:.4}, RMSE {rmse:.4} over {n} pairs");
            res.push((b, rmse));
        }
        res
    };
    let res = run(0.005);
    let (reg, ipw, dr) = (res[0], res[1], res[2]);
    assert!(
        reg.0 > 0.01,
        "the confounding should bias Regression: {}",
        reg.0
    );
    assert!(
        ipw.0 < 0.5 * reg.0,
        "IPW bias {} vs Regression {}",
        ipw.0,
        reg.0
    );
    assert!(
        dr.0 < 0.5 * reg.0,
        "DR bias {} vs Regression {}",
        dr.0,
        reg.0
    );
    // At the reference noise the weighted estimators pay in variance: printed for the report,
    // and DR must not do worse than IPW (its outcome model only removes variance).
    let res = run(0.05);
    assert!(
        res[2].1 <= res[1].1 * 1.05,
        "DR RMSE {} vs IPW {}",
        res[2].1,
        res[1].1
    );
}

/// Double robustness at the estimator level: with the true logged propensities and a
/// deliberately wrong outcome model (k_reg = all transitions of the action: one global mean,
/// blind to friction), DR stays close to the subpopulation truth; Regression with the same
/// outcome model does not.
#[test]
fn dr_with_true_propensity_survives_a_wrong_outcome_model() {
    let synth = spec(10_000, Logging::Confounded { strength: 6.0 }, 44)
        .generate()
        .unwrap();
    let model = synth.model.clone();
    let data = Arc::new(synth.dataset);
    let points = model.query_points(150, 2.0, 3);
    let wrong = |kind| EstimatorSettings {
        k_reg: 10_000,
        propensity: PropensitySource::Logged,
        ..settings(kind)
    };
    let (est, f) = field(&data, wrong(EstimatorKind::Regression), &points);
    let (b_reg, _, _) = bias_and_rmse(&est, &f, &model, &points);
    let (est, f) = field(&data, wrong(EstimatorKind::Dr), &points);
    let (b_dr, _, _) = bias_and_rmse(&est, &f, &model, &points);
    println!("global-mean outcome model: Regression bias {b_reg:.4}, DR bias {b_dr:.4}");
    assert!(
        b_reg > 0.03,
        "the wrong outcome model should be biased: {b_reg}"
    );
    assert!(b_dr < 0.2 * b_reg, "DR {b_dr} vs Regression {b_reg}");
}
