//! Projection of a symmetric matrix onto the PSD cone by eigenvalue clipping (docs/design.md §3.4).
use nalgebra::{DMatrix, SymmetricEigen};

/// Relative eigenvalue tolerance: a matrix whose smallest eigenvalue is above `−TOL·trace` is
/// PSD up to rounding and is left alone (a mean of outer products can round to −1e-17).
const TOL: f64 = 1e-12;

/// Project the row-major symmetric `d×d` matrix `m` onto the PSD cone in place, by clipping
/// negative eigenvalues at 0. Returns whether it projected. `chol` is d×d scratch.
///
/// The common, PSD case costs one Cholesky of `m + δI` (δ = TOL·trace) and allocates nothing;
/// only a matrix that fails it gets an eigendecomposition.
pub fn project_psd(m: &mut [f64], d: usize, chol: &mut [f64]) -> bool {
    let trace: f64 = (0..d).map(|i| m[i * d + i].abs()).sum();
    let delta = TOL * trace.max(f64::MIN_POSITIVE);
    if cholesky_succeeds(m, d, delta, chol) {
        return false;
    }
    let mat = DMatrix::from_row_slice(d, d, m);
    let eig = SymmetricEigen::new(mat);
    let mut clipped = eig.eigenvalues.clone();
    clipped.iter_mut().for_each(|l| *l = l.max(0.0));
    let v = &eig.eigenvectors;
    for i in 0..d {
        for j in 0..d {
            let mut s = 0.0;
            for (l, &lam) in clipped.iter().enumerate() {
                s += v[(i, l)] * lam * v[(j, l)];
            }
            m[i * d + j] = s;
        }
    }
    true
}

fn cholesky_succeeds(m: &[f64], d: usize, delta: f64, l: &mut [f64]) -> bool {
    l[..d * d].fill(0.0);
    for j in 0..d {
        let mut diag = m[j * d + j] + delta;
        for k in 0..j {
            diag -= l[j * d + k] * l[j * d + k];
        }
        if !(diag > 0.0) {
            return false;
        }
        let ljj = diag.sqrt();
        l[j * d + j] = ljj;
        for i in (j + 1)..d {
            let mut s = m[i * d + j];
            for k in 0..j {
                s -= l[i * d + k] * l[j * d + k];
            }
            l[i * d + j] = s / ljj;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indefinite_matrix_is_clipped_to_its_positive_part() {
        // [[1,2],[2,1]] has eigenvalues 3 (v = (1,1)/√2) and −1 (v = (1,−1)/√2).
        let mut m = [1.0, 2.0, 2.0, 1.0];
        let mut s = [0.0; 4];
        assert!(project_psd(&mut m, 2, &mut s));
        for x in m {
            assert!((x - 1.5).abs() < 1e-12);
        }
    }

    #[test]
    fn psd_and_singular_psd_matrices_are_untouched() {
        let mut s = [0.0; 9];
        let mut m = [2.0, 0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0];
        let before = m;
        assert!(!project_psd(&mut m, 3, &mut s));
        assert_eq!(m, before);
        let mut z = [0.0; 4];
        assert!(!project_psd(&mut z, 2, &mut s));
    }
}
