//! Body-frame → world-frame rotation of moments (§3.1): `μ_w = R μ_b`, `σ_w = R σ Rᵀ`, with R
//! the rotation by the heading in the (x, y) plane and the identity on every other dimension.
use crate::estimate::PoseIndex;

/// Rotate one (μ, σ) pair from body to world frame at `heading`, in place.
/// `mu` has d entries, `sigma` is row-major d×d. Body (x, y) = (forward, lateral).
pub fn body_to_world(mu: &mut [f64], sigma: &mut [f64], d: usize, pose: PoseIndex, heading: f64) {
    body_to_world_sin_cos(mu, sigma, d, pose, heading.sin_cos());
}

/// [`body_to_world`] with the heading's `(sin, cos)` already computed (one per query).
pub fn body_to_world_sin_cos(
    mu: &mut [f64],
    sigma: &mut [f64],
    d: usize,
    pose: PoseIndex,
    (s, c): (f64, f64),
) {
    let (ix, iy) = (pose.x, pose.y);
    let (f, l) = (mu[ix], mu[iy]);
    mu[ix] = c * f - s * l;
    mu[iy] = s * f + c * l;
    // σ ← R σ: rows x and y mix.
    for k in 0..d {
        let (a, b) = (sigma[ix * d + k], sigma[iy * d + k]);
        sigma[ix * d + k] = c * a - s * b;
        sigma[iy * d + k] = s * a + c * b;
    }
    // σ ← σ Rᵀ: columns x and y mix.
    for k in 0..d {
        let (a, b) = (sigma[k * d + ix], sigma[k * d + iy]);
        sigma[k * d + ix] = c * a - s * b;
        sigma[k * d + iy] = s * a + c * b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_explicit_r_sigma_rt() {
        let pose = PoseIndex {
            x: 0,
            y: 1,
            heading: 2,
        };
        let d = 4;
        let h = 0.7_f64;
        let mu0 = [1.0, -0.5, 0.2, 3.0];
        let mut sig0 = [0.0; 16];
        for i in 0..4 {
            for j in 0..4 {
                sig0[i * 4 + j] = mu0[i] * mu0[j] + if i == j { 0.1 * (i + 1) as f64 } else { 0.0 };
            }
        }
        let mut r = [0.0; 16];
        for i in 0..4 {
            r[i * 4 + i] = 1.0;
        }
        r[0] = h.cos();
        r[1] = -h.sin();
        r[4] = h.sin();
        r[5] = h.cos();
        let (mut mu, mut sig) = (mu0, sig0);
        body_to_world(&mut mu, &mut sig, d, pose, h);
        for i in 0..4 {
            let want: f64 = (0..4).map(|k| r[i * 4 + k] * mu0[k]).sum();
            assert!((mu[i] - want).abs() < 1e-14);
            for j in 0..4 {
                let want: f64 = (0..4)
                    .flat_map(|a| (0..4).map(move |b| (a, b)))
                    .map(|(a, b)| r[i * 4 + a] * sig0[a * 4 + b] * r[j * 4 + b])
                    .sum();
                assert!((sig[i * 4 + j] - want).abs() < 1e-14);
            }
        }
        // The rotated raw moment stays consistent with the rotated mean's outer product part.
        assert!((sig[2 * 4 + 2] - sig0[2 * 4 + 2]).abs() < 1e-15);
    }
}
