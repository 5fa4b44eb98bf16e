#![allow(clippy::needless_range_loop)]
//! Double robustness of DR (§3.4): a correct outcome model with a wrong propensity stays
//! unbiased, and so does a correct propensity with a wrong outcome model.
use causalnav_core::estimate::dr_estimate;
use causalnav_core::estimate::Normalization;
use causalnav_core::estimate::{ipw_estimate, WeightStats};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

/// One neighbourhood: u ~ U(0,1), action 1 with true propensity π(u) = 0.2 + 0.6u, outcome
/// y = f(u) + N(0, 0.1²) with f(u) = 1 + 2u². The target is the subpopulation truth mean f(u_j).
struct Hood {
    u: Vec<f64>,
    acts: Vec<u32>,
    y: Vec<f64>,
    truth: f64,
}

fn f(u: f64) -> f64 {
    1.0 + 2.0 * u * u
}

fn pi(u: f64) -> f64 {
    0.2 + 0.6 * u
}

fn hood(n: usize, rng: &mut StdRng) -> Hood {
    let u: Vec<f64> = (0..n).map(|_| rng.random::<f64>()).collect();
    let acts = u
        .iter()
        .map(|&x| u32::from(rng.random::<f64>() < pi(x)))
        .collect();
    let y = u
        .iter()
        .map(|&x| f(x) + 0.1 * rng.sample::<f64, _>(StandardNormal))
        .collect();
    let truth = u.iter().map(|&x| f(x)).sum::<f64>() / n as f64;
    Hood { u, acts, y, truth }
}

/// Mean error over replicates and its standard error.
fn bias(errors: &[f64]) -> (f64, f64) {
    let m = errors.iter().sum::<f64>() / errors.len() as f64;
    let v = errors.iter().map(|e| (e - m).powi(2)).sum::<f64>() / (errors.len() - 1) as f64;
    (m, (v / errors.len() as f64).sqrt())
}

fn run(
    reps: usize,
    n: usize,
    e_of: impl Fn(f64) -> f64,
    fhat_of: impl Fn(f64) -> f64,
    norm: Normalization,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut rng = StdRng::seed_from_u64(42);
    let (mut dr, mut ipw, mut reg) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..reps {
        let h = hood(n, &mut rng);
        let e: Vec<f64> = h.u.iter().map(|&x| e_of(x)).collect();
        let fhat: Vec<f64> = h.u.iter().map(|&x| fhat_of(x)).collect();
        let stats = WeightStats::new(&h.acts, &e, &vec![false; n], 1);
        let mut out = [0.0];
        assert!(dr_estimate(
            &h.y, &fhat, 1, &h.acts, &e, &stats, 1, norm, &mut out
        ));
        dr.push(out[0] - h.truth);
        assert!(ipw_estimate(
            &h.y, 1, &h.acts, &e, &stats, 1, norm, &mut out
        ));
        ipw.push(out[0] - h.truth);
        reg.push(fhat.iter().sum::<f64>() / n as f64 - h.truth);
    }
    (dr, ipw, reg)
}

#[test]
fn correct_outcome_model_with_wrong_propensity_is_unbiased() {
    for norm in [Normalization::Hajek, Normalization::HorvitzThompson] {
        // ê = 0.5 everywhere, ignoring that π rises with u; f̂ = f.
        let (dr, ipw, _) = run(2000, 100, |_| 0.5, f, norm);
        let (b_dr, se_dr) = bias(&dr);
        let (b_ipw, se_ipw) = bias(&ipw);
        println!("{norm:?}: DR bias {b_dr:.5} ± {se_dr:.5}, IPW bias {b_ipw:.5} ± {se_ipw:.5}");
        assert!(b_dr.abs() < 4.0 * se_dr, "DR bias {b_dr} ± {se_dr}");
        // The same wrong propensity visibly biases IPW, so the test can tell.
        assert!(b_ipw.abs() > 10.0 * se_ipw, "IPW bias {b_ipw} ± {se_ipw}");
    }
}

#[test]
fn correct_propensity_with_wrong_outcome_model_is_unbiased() {
    // f̂ = 1 + u: linear where f is quadratic. ê = π, the truth.
    let (dr, _, reg) = run(2000, 100, pi, |u| 1.0 + u, Normalization::HorvitzThompson);
    let (b_dr, se_dr) = bias(&dr);
    let (b_reg, se_reg) = bias(&reg);
    println!("HT: DR bias {b_dr:.5} ± {se_dr:.5}, outcome model alone {b_reg:.5} ± {se_reg:.5}");
    assert!(b_dr.abs() < 4.0 * se_dr, "DR bias {b_dr} ± {se_dr}");
    assert!(b_reg.abs() > 10.0 * se_reg.max(1e-6));
    // Hájek is a ratio estimator, unbiased only up to O(1/n): with n = 1000 it must remove at
    // least 95% of the outcome model's bias.
    let (dr, _, reg) = run(500, 1000, pi, |u| 1.0 + u, Normalization::Hajek);
    let (b_dr, se_dr) = bias(&dr);
    let (b_reg, _) = bias(&reg);
    println!("Hajek: DR bias {b_dr:.5} ± {se_dr:.5}, outcome model alone {b_reg:.5}");
    assert!(b_dr.abs() < 0.05 * b_reg.abs(), "DR bias {b_dr} vs {b_reg}");
}
