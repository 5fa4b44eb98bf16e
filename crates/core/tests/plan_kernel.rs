#![allow(clippy::needless_range_loop)]
//! The ARD-RBF kernel's gradient and Hessian against central finite differences (§4.2).
use causalnav_core::plan::ArdRbf;
use rand::{Rng, SeedableRng};

fn rel_err(a: f64, b: f64, scale: f64) -> f64 {
    (a - b).abs() / scale
}

#[test]
fn gradient_and_hessian_match_central_differences() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(42);
    let kern = ArdRbf::new(&[0.7, 1.3, 0.9], &[false, false, true]).unwrap();
    let h = 1e-5;
    for _ in 0..200 {
        let x: Vec<f64> = vec![
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
            rng.random_range(-3.0..3.0),
        ];
        let mut y: Vec<f64> = vec![
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
            rng.random_range(-3.0..3.0),
        ];
        // Stay away from the wrap's kink at |Δθ| = π, where k is not differentiable.
        let dth = causalnav_core::plan::wrap_angle(x[2] - y[2]);
        if dth.abs() > 2.8 {
            y[2] = x[2] - 0.5 * dth;
        }
        let mut g = vec![0.0; 3];
        let mut hess = vec![0.0; 9];
        let k = kern.hessian(&x, &y, &mut g, &mut hess);
        assert!((k - kern.value(&x, &y)).abs() < 1e-15);
        let mut g2 = vec![0.0; 3];
        assert!((kern.gradient(&x, &y, &mut g2) - k).abs() < 1e-15);
        let gscale = g.iter().fold(k, |m, v| m.max(v.abs()));
        let hscale = hess.iter().fold(k, |m, v| m.max(v.abs()));
        for d in 0..3 {
            assert!((g[d] - g2[d]).abs() < 1e-15);
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[d] += h;
            xm[d] -= h;
            let fd = (kern.value(&xp, &y) - kern.value(&xm, &y)) / (2.0 * h);
            assert!(
                rel_err(g[d], fd, gscale) < 1e-6,
                "grad[{d}] {} vs fd {fd}",
                g[d]
            );
            let (mut gp, mut gm) = (vec![0.0; 3], vec![0.0; 3]);
            kern.gradient(&xp, &y, &mut gp);
            kern.gradient(&xm, &y, &mut gm);
            for e in 0..3 {
                let fd2 = (gp[e] - gm[e]) / (2.0 * h);
                assert!(
                    rel_err(hess[e * 3 + d], fd2, hscale) < 1e-6,
                    "hess[{e},{d}] {} vs fd {fd2}",
                    hess[e * 3 + d]
                );
            }
        }
    }
}

#[test]
fn angle_dimension_is_periodic() {
    let kern = ArdRbf::new(&[1.0, 0.8], &[false, true]).unwrap();
    let a = kern.value(&[0.3, 3.0], &[0.1, -3.0]);
    let b = kern.value(&[0.3, 3.0 - 2.0 * std::f64::consts::PI], &[0.1, -3.0]);
    assert!((a - b).abs() < 1e-15);
    // The wrapped difference is 6 − 2π ≈ −0.283, not 6.
    let want = (-0.5 * (0.04 + (6.0 - 2.0 * std::f64::consts::PI).powi(2) / 0.64)).exp();
    assert!((a - want).abs() < 1e-14);
}

#[test]
fn invalid_lengthscales_are_rejected() {
    assert!(ArdRbf::new(&[1.0, 0.0], &[false, false]).is_err());
    assert!(ArdRbf::new(&[1.0], &[false, false]).is_err());
}
