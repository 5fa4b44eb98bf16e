//! The batch estimator's optimised paths (the grouped DR outcome cache, the shared ε-ball
//! query) against a straightforward brute-force computation of docs/design.md §3.2–§3.5 on a small
//! confounded dataset with a periodic heading: moments, the DR fallback and standard errors.
use causalnav_core::estimate::dataset_shifts;
use causalnav_core::estimate::synthetic::SyntheticSpec;
use causalnav_core::estimate::wrapped_dist2;
use causalnav_core::estimate::{
    EstimatorKind, EstimatorSettings, MomentEstimator, MomentField, Overlap, PropensitySource,
};
use std::sync::Arc;

const K: usize = 32;
const K_REG: usize = 8;
const EPS: f64 = 0.3;
const N_MIN: usize = 3;

/// Per-row Δs then the 3×3 ΔsΔsᵀ, and every row's projected coordinates.
struct Reference {
    coords: Vec<f64>,
    period: Vec<f64>,
    actions: Vec<u32>,
    b: Vec<f64>,
    moments: Vec<[f64; 12]>,
    q: usize,
}

impl Reference {
    fn new(est: &MomentEstimator) -> Self {
        let data = est.dataset();
        let m = est.metric();
        let q = m.dims();
        let mut coords = vec![0.0; data.len * q];
        for (i, o) in coords.chunks_exact_mut(q).enumerate() {
            m.project_parts(data.state_row(i), data.feature_row(i), o);
        }
        let shifts = dataset_shifts(data, est.frame());
        let moments = shifts
            .chunks_exact(3)
            .map(|s| {
                let mut r = [0.0; 12];
                r[..3].copy_from_slice(s);
                for a in 0..3 {
                    for b in 0..3 {
                        r[3 + 3 * a + b] = s[a] * s[b];
                    }
                }
                r
            })
            .collect();
        Self {
            coords,
            period: m.periods().to_vec(),
            actions: data.action.clone(),
            b: data.propensity.clone().unwrap(),
            moments,
            q,
        }
    }

    fn point(&self, i: usize) -> &[f64] {
        &self.coords[i * self.q..(i + 1) * self.q]
    }

    /// The `k` rows nearest to `x` (optionally only those with action `a`), by a full sort.
    fn nearest(&self, x: &[f64], k: usize, a: Option<u32>) -> Vec<usize> {
        let mut d: Vec<(f64, usize)> = (0..self.actions.len())
            .filter(|&i| a.is_none_or(|a| self.actions[i] == a))
            .map(|i| (wrapped_dist2(x, self.point(i), &self.period), i))
            .collect();
        d.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        d.into_iter().take(k).map(|(_, i)| i).collect()
    }

    /// The standard error of f̂_a(x)'s μ (§3.5): sd / √m over its m ≥ 2 rows.
    fn fhat_se(&self, x: &[f64], a: u32) -> Option<[f64; 3]> {
        let rows = self.nearest(x, K_REG, Some(a));
        let (m, mean) = (rows.len() as f64, self.fhat(x, a)?);
        (rows.len() >= 2).then(|| {
            std::array::from_fn(|c| {
                let ss: f64 = rows
                    .iter()
                    .map(|&r| (self.moments[r][c] - mean[c]).powi(2))
                    .sum();
                (ss / (m - 1.0) / m).sqrt()
            })
        })
    }

    /// f̂_a(x): mean moments over the k_reg nearest rows with action a (§3.4).
    fn fhat(&self, x: &[f64], a: u32) -> Option<[f64; 12]> {
        let rows = self.nearest(x, K_REG, Some(a));
        if rows.is_empty() {
            return None;
        }
        let mut m = [0.0; 12];
        for &r in &rows {
            m.iter_mut()
                .zip(&self.moments[r])
                .for_each(|(o, v)| *o += v);
        }
        m.iter_mut().for_each(|o| *o /= rows.len() as f64);
        Some(m)
    }
}

fn assert_moments(field: &MomentField, u: usize, a: usize, want: &[f64; 12], what: &str) {
    let dg = field.diagnostics(u, a);
    assert!(dg.defined, "{what}: ({u}, {a}) undefined");
    for (g, w) in field.mu(u, a).iter().zip(&want[..3]) {
        assert!((g - w).abs() < 1e-10, "{what} μ at ({u}, {a}): {g} vs {w}");
    }
    if !dg.psd_projected {
        for (g, w) in field.sigma(u, a).iter().zip(&want[3..]) {
            assert!((g - w).abs() < 1e-10, "{what} σ at ({u}, {a}): {g} vs {w}");
        }
    }
}

fn assert_close(got: &[f64], want: &[f64; 3], what: &str) {
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g - w).abs() <= 1e-10 * w.abs().max(1e-3),
            "{what}: {g} vs {w}"
        );
    }
}

#[test]
fn dr_and_regression_fields_equal_a_brute_force_computation() {
    let synth = SyntheticSpec {
        transitions: 3000,
        ..SyntheticSpec::reference(3)
    }
    .generate()
    .unwrap();
    let points = synth.model.query_points(60, 0.0, 17);
    let data = Arc::new(synth.dataset);
    let a_count = data.schema.action_count();
    let build = |estimator| {
        let s = EstimatorSettings {
            estimator,
            k: K,
            k_reg: K_REG,
            propensity: PropensitySource::Logged,
            unknown_epsilon: EPS,
            unknown_n_min: N_MIN,
            ..EstimatorSettings::default()
        }
        .validate(&data.schema)
        .unwrap();
        MomentEstimator::new(Arc::clone(&data), s).unwrap()
    };
    let dr = build(EstimatorKind::Dr);
    let rg = build(EstimatorKind::Regression);
    let reference = Reference::new(&dr);
    let dr_field = dr.field(&points).unwrap();
    let rg_field = rg.field(&points).unwrap();
    let mut checked = (0, 0, 0);
    let mut qu = vec![0.0; reference.q];
    let hoods = dr.neighbourhoods(&points).unwrap();
    for (u, point) in points.as_flat().chunks_exact(4).enumerate() {
        dr.metric().project(point, &mut qu);
        let nbhd = reference.nearest(&qu, K, None);
        let mut got: Vec<usize> = hoods[u].iter().map(|n| n.0).collect();
        got.sort_unstable();
        let mut want = nbhd.clone();
        want.sort_unstable();
        assert_eq!(got, want, "N(u) at point {u}");
        for a in 0..a_count {
            let a32 = a as u32;
            // ε-ball count per action (§4.5).
            let in_ball = (0..reference.actions.len())
                .filter(|&i| {
                    reference.actions[i] == a32
                        && wrapped_dist2(&qu, reference.point(i), &reference.period) <= EPS * EPS
                })
                .count();
            assert_eq!(dr_field.diagnostics(u, a).unknown, in_ball < N_MIN);
            assert_eq!(rg_field.diagnostics(u, a).unknown, in_ball < N_MIN);
            // Regression at the point.
            if let Some(f) = reference.fhat(&qu, a32) {
                assert_moments(&rg_field, u, a, &f, "regression");
                if let Some(se) = reference.fhat_se(&qu, a32) {
                    assert_close(rg_field.mu_se(u, a), &se, "regression SE");
                }
                checked.0 += 1;
            }
            // DR, Hájek, logged propensities: mean f̂ + Σ w (y − f̂) / Σ w.
            let with_a: Vec<usize> = nbhd
                .iter()
                .copied()
                .filter(|&i| reference.actions[i] == a32)
                .collect();
            let fhats: Vec<[f64; 12]> = nbhd
                .iter()
                .map(|&i| reference.fhat(reference.point(i), a32).unwrap())
                .collect();
            let mut want = [0.0; 12];
            for f in &fhats {
                want.iter_mut().zip(f).for_each(|(o, v)| *o += v / K as f64);
            }
            if with_a.is_empty() {
                // The DR fallback (§3.4): the outcome-model term alone, flagged, no SE.
                let dg = dr_field.diagnostics(u, a);
                assert!(dg.overlap == Overlap::None && dg.fallback);
                assert!(dr_field.mu_se(u, a).iter().all(|x| x.is_nan()));
                assert_moments(&dr_field, u, a, &want, "dr fallback");
                checked.2 += 1;
                continue;
            }
            let sum_w: f64 = with_a.iter().map(|&i| 1.0 / reference.b[i]).sum();
            for (j, &i) in nbhd.iter().enumerate() {
                if reference.actions[i] != a32 {
                    continue;
                }
                let w = 1.0 / reference.b[i];
                for c in 0..12 {
                    want[c] += w * (reference.moments[i][c] - fhats[j][c]) / sum_w;
                }
            }
            assert_moments(&dr_field, u, a, &want, "dr");
            // Its Hájek influence-function SE (§3.5): φ_i = (f̂_i − f̄) + b K w_i (r_i − r̄_w) / Σw,
            // b² = c (K − 1)/K with the small-sample factor c; none below ESS 5.
            let s_k = |k: i32| with_a.iter().map(|&i| reference.b[i].powi(-k)).sum::<f64>();
            let (s1, s2, s3) = (s_k(1), s_k(2), s_k(3));
            let c = s2 / (s2 - 2.0 * s3 / s1 + s2 * s2 / (s1 * s1));
            let b = (c * (K - 1) as f64 / K as f64).sqrt();
            if s1 * s1 / s2 < 5.0 {
                assert!(dr_field.mu_se(u, a).iter().all(|x| x.is_nan()));
            } else {
                let se: [f64; 3] = std::array::from_fn(|c| {
                    let fbar = fhats.iter().map(|f| f[c]).sum::<f64>() / K as f64;
                    let r = |j: usize, i: usize| reference.moments[i][c] - fhats[j][c];
                    let rbar = nbhd
                        .iter()
                        .enumerate()
                        .filter(|&(_, &i)| reference.actions[i] == a32)
                        .map(|(j, &i)| r(j, i) / reference.b[i])
                        .sum::<f64>()
                        / sum_w;
                    let ss: f64 = nbhd
                        .iter()
                        .enumerate()
                        .map(|(j, &i)| {
                            let w = if reference.actions[i] == a32 {
                                1.0 / reference.b[i]
                            } else {
                                0.0
                            };
                            let phi =
                                fhats[j][c] - fbar + b * K as f64 * w * (r(j, i) - rbar) / sum_w;
                            phi * phi
                        })
                        .sum();
                    (ss / (K * (K - 1)) as f64).sqrt()
                });
                assert_close(dr_field.mu_se(u, a), &se, "DR SE");
            }
            checked.1 += 1;
        }
    }
    // Enough of each case for the comparison to mean something.
    assert!(checked.0 > 60 * a_count / 2, "{checked:?}");
    assert!(checked.1 > 200 && checked.2 > 50, "{checked:?}");
}
