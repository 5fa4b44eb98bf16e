//! Standard errors against known truth (docs/design.md §3.5): on the confounded synthetic
//! generator, over 50 seeded replications, nominal 95% intervals `μ̂ ± 1.96·se` must cover the
//! subpopulation truth in 90–98% of the cells (point, action, dimension of μ) that have a
//! standard error, for IPW and DR. Regression's coverage is reported too.
//!
//! The normal interval under-covers where the effective sample size is small, because the
//! standard error is itself estimated from few effective rows: the z-statistic then has
//! Student-t tails. Intervals with the t quantile at ESS − 1 degrees of freedom (k_reg − 1 for
//! Regression) must cover 93–97% of the same cells: the standard errors are calibrated, and
//! the shortfall of the normal interval is that quantile, not a wrong variance.
//!
//! The subpopulation truth is the mean of the true E[Δs | u_i, a] over the rows the estimate
//! is about: N(u) for IPW and DR (their weights rebalance N(u)'s a-rows to the whole
//! neighbourhood), the k_reg nearest a-rows for Regression (it averages exactly those).
use causalnav_core::estimate::synthetic::{Logging, SyntheticSpec};
use causalnav_core::estimate::wrapped_dist2;
use causalnav_core::estimate::{
    EstimatorKind, EstimatorSettings, MomentEstimator, Overlap, PropensitySource,
};
use std::sync::Arc;

const REPLICATIONS: u64 = 50;
const POINTS: usize = 40;
const Z95: f64 = 1.959_963_984_540_054;

/// The Student-t quantile at `z`'s normal level with `nu` degrees of freedom (the
/// Cornish–Fisher expansion of Hill, 1970; within 1e-3 of the exact value for ν ≥ 4).
fn t_quantile(z: f64, nu: f64) -> f64 {
    let z3 = z.powi(3);
    let z5 = z.powi(5);
    let z7 = z.powi(7);
    let z9 = z.powi(9);
    let g1 = (z3 + z) / 4.0;
    let g2 = (5.0 * z5 + 16.0 * z3 + 3.0 * z) / 96.0;
    let g3 = (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / 384.0;
    let g4 = (79.0 * z9 + 776.0 * z7 + 1482.0 * z5 - 1920.0 * z3 - 945.0 * z) / 92160.0;
    z + g1 / nu + g2 / nu.powi(2) + g3 / nu.powi(3) + g4 / nu.powi(4)
}

/// Covered and total cells, split by the pair's overlap class (thin, present).
#[derive(Default, Clone, Copy)]
struct Coverage {
    covered: [usize; 2],
    /// Covered by the t interval.
    covered_t: usize,
    cells: [usize; 2],
    /// Defined pairs without a standard error (fewer than two a-rows).
    without_se: usize,
    /// By ESS bucket (< 5, 5–10, 10–20, ≥ 20) and dimension: normal-covered, cells, Σ z, Σ z².
    by_ess: [[(usize, usize, f64, f64); 3]; 4],
}

impl Coverage {
    fn share(&self) -> f64 {
        (self.covered[0] + self.covered[1]) as f64 / (self.cells[0] + self.cells[1]).max(1) as f64
    }

    fn class_share(&self, c: usize) -> f64 {
        self.covered[c] as f64 / self.cells[c].max(1) as f64
    }

    fn t_share(&self) -> f64 {
        self.covered_t as f64 / (self.cells[0] + self.cells[1]).max(1) as f64
    }
}

fn settings(estimator: EstimatorKind, propensity: PropensitySource) -> EstimatorSettings {
    EstimatorSettings {
        estimator,
        propensity,
        // Body-frame moments are heading-invariant here, so heading leaves the metric (§3.2).
        exclude: vec!["heading".into()],
        ..Default::default()
    }
}

/// One replication: fresh data and points from `seed`; adds each estimator's cells.
fn replicate(seed: u64, kinds: &[(EstimatorKind, PropensitySource)], out: &mut [Coverage]) {
    let synth = SyntheticSpec {
        transitions: 20_000,
        speeds: vec![0.5, 1.5, 2.5],
        turn_rates: vec![-1.0, 0.0, 1.0],
        logging: Logging::Confounded { strength: 6.0 },
        ..SyntheticSpec::reference(seed)
    }
    .generate()
    .unwrap();
    let model = synth.model.clone();
    let data = Arc::new(synth.dataset);
    let points = model.query_points(POINTS, 2.0, seed ^ 0x5eed);
    let truth_at = |row: usize, a: usize| model.mean_shift(data.feature_row(row)[0], a);
    for (&(kind, propensity), cov) in kinds.iter().zip(out.iter_mut()) {
        let s = settings(kind, propensity).validate(&data.schema).unwrap();
        let k_reg = s.settings().k_reg;
        let est = MomentEstimator::new(Arc::clone(&data), s).unwrap();
        let field = est.field(&points).unwrap();
        let hoods = est.neighbourhoods(&points).unwrap();
        let metric = est.metric();
        let q = metric.dims();
        let coords: Vec<f64> = (0..data.len)
            .flat_map(|i| {
                let mut o = vec![0.0; q];
                metric.project_parts(data.state_row(i), data.feature_row(i), &mut o);
                o
            })
            .collect();
        let mut qu = vec![0.0; q];
        for (u, point) in points.as_flat().chunks_exact(4).enumerate() {
            // Regression's rows: every row by distance, the first k_reg of each action.
            let mut by_distance: Vec<(f64, usize)> = Vec::new();
            if kind == EstimatorKind::Regression {
                metric.project(point, &mut qu);
                by_distance = (0..data.len)
                    .map(|i| {
                        let d = wrapped_dist2(&qu, &coords[i * q..(i + 1) * q], metric.periods());
                        (d, i)
                    })
                    .collect();
                by_distance.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
            }
            for a in 0..field.actions {
                let dg = field.diagnostics(u, a);
                if !dg.defined {
                    continue;
                }
                let se = field.mu_se(u, a);
                if se.iter().any(|x| !x.is_finite()) {
                    cov.without_se += 1;
                    continue;
                }
                let rows: Vec<usize> = match kind {
                    EstimatorKind::Regression => by_distance
                        .iter()
                        .filter(|&&(_, i)| data.action[i] as usize == a)
                        .take(k_reg)
                        .map(|&(_, i)| i)
                        .collect(),
                    _ => hoods[u].iter().map(|&(i, _)| i).collect(),
                };
                let class = usize::from(dg.overlap == Overlap::Present);
                let nu = match kind {
                    // Every action has thousands of rows here, so Regression averages k_reg.
                    EstimatorKind::Regression => (k_reg - 1) as f64,
                    _ => dg.ess - 1.0,
                };
                let t95 = t_quantile(Z95, nu);
                let bucket = [5.0, 10.0, 20.0].iter().filter(|&&b| dg.ess >= b).count();
                for (j, (&m, &s)) in field.mu(u, a).iter().zip(se).enumerate() {
                    let truth =
                        rows.iter().map(|&i| truth_at(i, a)[j]).sum::<f64>() / rows.len() as f64;
                    let ok = (m - truth).abs() <= Z95 * s;
                    cov.cells[class] += 1;
                    cov.covered[class] += usize::from(ok);
                    cov.covered_t += usize::from((m - truth).abs() <= t95 * s);
                    let z = (m - truth) / s;
                    let b = &mut cov.by_ess[bucket][j];
                    *b = (b.0 + usize::from(ok), b.1 + 1, b.2 + z, b.3 + z * z);
                }
            }
        }
    }
}

#[test]
fn nominal_95_percent_intervals_cover_the_subpopulation_truth() {
    let kinds = [
        (EstimatorKind::Ipw, PropensitySource::Estimated),
        (EstimatorKind::Dr, PropensitySource::Estimated),
        (EstimatorKind::Ipw, PropensitySource::Logged),
        (EstimatorKind::Dr, PropensitySource::Logged),
        (EstimatorKind::Regression, PropensitySource::Estimated),
    ];
    let mut cov = [Coverage::default(); 5];
    for r in 0..REPLICATIONS {
        replicate(1000 + r, &kinds, &mut cov);
    }
    for ((kind, propensity), c) in kinds.iter().zip(&cov) {
        println!(
            "{kind:?} ({propensity:?} propensity): coverage {:.4} (t interval {:.4}) over {} \
             cells (thin overlap {:.4} over {}, present {:.4} over {}); {} defined pairs \
             without SE",
            c.share(),
            c.t_share(),
            c.cells[0] + c.cells[1],
            c.class_share(0),
            c.cells[0],
            c.class_share(1),
            c.cells[1],
            c.without_se
        );
        for (bucket, dims) in ["< 5", "5-10", "10-20", ">= 20"].iter().zip(&c.by_ess) {
            if dims[0].1 == 0 {
                continue;
            }
            let cells: Vec<String> = dims
                .iter()
                .map(|&(k, n, z, z2)| {
                    let n = n.max(1) as f64;
                    format!("{:.3} (z̄ {:+.2}, z² {:.2})", k as f64 / n, z / n, z2 / n)
                })
                .collect();
            println!("    ESS {bucket}, per dimension: {}", cells.join(", "));
        }
    }
    for ((kind, propensity), c) in kinds.iter().zip(&cov).take(4) {
        assert!(
            c.cells[0] + c.cells[1] > 10_000,
            "{kind:?} ({propensity:?}): too few cells"
        );
        assert!(
            (0.90..=0.98).contains(&c.share()),
            "{kind:?} ({propensity:?} propensity): coverage {:.4}",
            c.share()
        );
        assert!(
            (0.93..=0.97).contains(&c.t_share()),
            "{kind:?} ({propensity:?} propensity): t-interval coverage {:.4}",
            c.t_share()
        );
    }
}
