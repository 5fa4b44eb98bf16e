//! The linear system `B α = r` of §4.3: parallel row assembly fused with the policy
//! improvement, one dense faer LU per evaluation, and the pivot and residual checks.
use super::error::PlanError;
use super::kernel::{
    accumulate, dispatch_dim, finish_derivatives, pair_terms, Geometry, ValueDerivatives,
};
use super::problem::PreparedProblem;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::lu::partial_pivoting::{factor, solve};
use faer::{Conj, MatMut, MatRef, Par};
use rayon::prelude::*;
use std::time::Instant;

/// What row i of B is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RowChoice {
    /// The generator row of §4.3 for this action, right-hand side `−R(s_i, a)`.
    Generator {
        /// The action π(s_i).
        action: usize,
    },
    /// A Dirichlet row (§4.4): row i of `λI + K`, right-hand side `value`.
    Dirichlet {
        /// The action the policy reports at s_i (not used in B).
        action: usize,
        /// The pinned value V_i.
        value: f64,
    },
}

impl RowChoice {
    /// The action reported at this state.
    pub fn action(&self) -> usize {
        match *self {
            RowChoice::Generator { action } | RowChoice::Dirichlet { action, .. } => action,
        }
    }
}

/// Wall-clock split of one evaluation, for progress and benchmarks.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct PhaseTimes {
    /// Row assembly fused with the improvement step, seconds.
    pub assembly_s: f64,
    /// LU factorisation, seconds.
    pub factor_s: f64,
    /// Triangular solves plus pivot and residual checks, seconds.
    pub solve_s: f64,
}

/// Workspaces sized once for N: `B` stored row-major (= `Bᵀ` column-major), its LU copy,
/// permutations, faer scratch, right-hand side and solution.
pub struct DenseSystem {
    n: usize,
    b: Vec<f64>,
    lu: Vec<f64>,
    perm: Vec<usize>,
    perm_inv: Vec<usize>,
    stack: MemBuffer,
    rhs: Vec<f64>,
    alpha: Vec<f64>,
    row_abs: Vec<f64>,
    choice: Vec<RowChoice>,
    par: Par,
}

/// Sum of |x|, in 8 lanes so the loop vectorises.
fn abs_sum(x: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        for l in 0..8 {
            acc[l] += c[l].abs();
        }
    }
    acc.iter().sum::<f64>() + chunks.remainder().iter().map(|v| v.abs()).sum::<f64>()
}

/// Dot product in 8 lanes.
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let (cx, cy) = (x.chunks_exact(8), y.chunks_exact(8));
    let tail: f64 = cx
        .remainder()
        .iter()
        .zip(cy.remainder())
        .map(|(a, b)| a * b)
        .sum();
    for (a, b) in cx.zip(cy) {
        for l in 0..8 {
            acc[l] += a[l] * b[l];
        }
    }
    acc.iter().sum::<f64>() + tail
}

struct RowScratch {
    q: Vec<f64>,
    k: Vec<f64>,
    u: Vec<f64>,
}

/// Fill row `i` of B (and return its choice and right-hand side); `alpha` = the last solution.
#[allow(clippy::too_many_arguments)]
fn assemble_row<const D: usize>(
    i: usize,
    prep: &PreparedProblem,
    geo: &Geometry<D>,
    alpha: Option<&[f64]>,
    choose: &(dyn Fn(usize, Option<&ValueDerivatives>) -> RowChoice + Sync),
    s: &mut RowScratch,
    row: &mut [f64],
) -> (RowChoice, f64) {
    let n = prep.n;
    let mut zi = [0.0; D];
    let mut cols: [&[f64]; D] = [&[]; D];
    for k in 0..D {
        zi[k] = prep.z[k * n + i];
        cols[k] = &prep.z[k * n..(k + 1) * n];
    }
    pair_terms::<D>(&zi, cols, geo, &mut s.q, &mut s.k, &mut s.u, n, 0);
    let choice = match alpha {
        Some(alpha) => {
            let mut acc = ValueDerivatives::ZERO;
            accumulate::<D>(alpha, &s.q, &s.k, &s.u, n, 0, prep.r2, &mut acc);
            finish_derivatives::<D>(&mut acc, prep.kernel.inv_l2());
            choose(i, Some(&acc))
        }
        None => choose(i, None),
    };
    let (g, lam) = (prep.gamma, prep.lambda);
    match choice {
        RowChoice::Dirichlet { value, .. } => {
            row.copy_from_slice(&s.k);
            row[i] += lam;
            (choice, value)
        }
        RowChoice::Generator { action } => {
            let p = i * prep.a + action;
            let mut mu = [0.0; D];
            let mut sg = [[0.0; D]; D];
            for r in 0..D {
                mu[r] = prep.mu_w[p * D + r];
                for c in 0..D {
                    // Off-diagonals doubled: uᵀσu = Σ σ_rr u_r² + 2 Σ_{r<c} σ_rc u_r u_c.
                    let f = if r == c { 1.0 } else { 2.0 };
                    sg[r][c] = f * prep.sigma_w[p * D * D + r * D + c];
                }
            }
            let half_tr = 0.5 * prep.trace_term[p];
            let one_minus_g = 1.0 - g;
            // M_ij − (1−γ)K_ij = k_ij [γ(−μᵀu + ½uᵀσu − ½Σσ_dd/l_d²) − (1−γ)]   (§4.3)
            for j in 0..n {
                let mut ut = [0.0; D];
                for r in 0..D {
                    ut[r] = s.u[r * n + j];
                }
                let mut lin = 0.0;
                let mut quad = 0.0;
                for r in 0..D {
                    lin += mu[r] * ut[r];
                    for c in r..D {
                        quad += sg[r][c] * ut[r] * ut[c];
                    }
                }
                row[j] = s.k[j] * (g * (0.5 * quad - lin - half_tr) - one_minus_g);
            }
            row[i] -= one_minus_g * lam;
            (choice, -prep.reward[p])
        }
    }
}

impl DenseSystem {
    /// Allocate every workspace for N supporting states (≈ 2·8·N² bytes).
    pub fn new(n: usize) -> Self {
        let par = Par::rayon(rayon::current_num_threads());
        let req = StackReq::any_of(&[
            factor::lu_in_place_scratch::<usize, f64>(n, n, par, Default::default()),
            solve::solve_transpose_in_place_scratch::<usize, f64>(n, 1, par),
        ]);
        Self {
            n,
            b: vec![0.0; n * n],
            lu: vec![0.0; n * n],
            perm: vec![0; n],
            perm_inv: vec![0; n],
            stack: MemBuffer::new(req),
            rhs: vec![0.0; n],
            alpha: vec![0.0; n],
            row_abs: vec![0.0; n],
            choice: vec![RowChoice::Generator { action: 0 }; n],
            par,
        }
    }

    /// The last solution α.
    pub fn alpha(&self) -> &[f64] {
        &self.alpha
    }

    /// The row choices of the last assembly.
    pub fn choices(&self) -> &[RowChoice] {
        &self.choice
    }

    /// Assemble every row in parallel. With `use_alpha`, each row first forms v, ∇v, ∇²v of the
    /// current α at s_i from the same kernel terms, and `choose` improves π there (§4.4).
    pub fn assemble(
        &mut self,
        prep: &PreparedProblem,
        use_alpha: bool,
        choose: &(dyn Fn(usize, Option<&ValueDerivatives>) -> RowChoice + Sync),
    ) {
        dispatch_dim!(prep.d, assemble_all(self, prep, use_alpha, choose))
    }

    /// Copy B, factor it (partial-pivot LU of Bᵀ), solve `B α = r`, check the pivots and the
    /// normwise backward error. Errors name the 1-based `iteration`.
    pub fn solve(
        &mut self,
        iteration: usize,
        tolerance: f64,
        times: &mut PhaseTimes,
    ) -> Result<f64, PlanError> {
        let n = self.n;
        let t0 = Instant::now();
        self.lu
            .par_chunks_mut(n)
            .zip(self.b.par_chunks(n))
            .for_each(|(d, s)| d.copy_from_slice(s));
        let mut stack = MemStack::new(&mut self.stack);
        let lu = MatMut::from_column_major_slice_mut(&mut self.lu, n, n);
        let (_, perm) = factor::lu_in_place(
            lu,
            &mut self.perm,
            &mut self.perm_inv,
            self.par,
            stack,
            Default::default(),
        );
        times.factor_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let lu = MatRef::from_column_major_slice(&self.lu, n, n);
        let mut umax: f64 = 0.0;
        for p in 0..n {
            let v = lu[(p, p)];
            if !v.is_finite() || v == 0.0 {
                return Err(PlanError::SingularSystem {
                    iteration,
                    pivot: p,
                    value: v,
                });
            }
            umax = umax.max(v.abs());
        }
        for p in 0..n {
            let v = lu[(p, p)];
            if v.abs() <= f64::EPSILON * umax {
                return Err(PlanError::SingularSystem {
                    iteration,
                    pivot: p,
                    value: v,
                });
            }
        }
        self.alpha.copy_from_slice(&self.rhs);
        stack = MemStack::new(&mut self.stack);
        // The stored matrix is A = Bᵀ (row i of B is column i), so B α = r is Aᵀ α = r.
        solve::solve_transpose_in_place_with_conj(
            lu,
            lu,
            perm,
            Conj::No,
            MatMut::from_column_major_slice_mut(&mut self.alpha, n, 1),
            self.par,
            stack,
        );
        let alpha = &self.alpha;
        let rhs = &self.rhs;
        let res = self
            .b
            .par_chunks(n)
            .zip(rhs.par_iter())
            .map(|(row, r)| (dot(row, alpha) - r).abs())
            .reduce(|| 0.0, f64::max);
        let bnorm = self.row_abs.iter().cloned().fold(0.0, f64::max);
        let anorm = alpha.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let rnorm = rhs.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let denom = bnorm * anorm + rnorm;
        let backward = if denom > 0.0 { res / denom } else { res };
        times.solve_s = t1.elapsed().as_secs_f64();
        if !(backward.is_finite() && alpha.iter().all(|v| v.is_finite())) || backward > tolerance {
            return Err(PlanError::InaccurateSolve {
                iteration,
                backward_error: if backward.is_finite() {
                    backward
                } else {
                    f64::NAN
                },
                tolerance,
            });
        }
        Ok(backward)
    }
}

fn assemble_all<const D: usize>(
    sys: &mut DenseSystem,
    prep: &PreparedProblem,
    use_alpha: bool,
    choose: &(dyn Fn(usize, Option<&ValueDerivatives>) -> RowChoice + Sync),
) {
    let n = sys.n;
    let geo = Geometry::<D>::new(&prep.period, prep.kernel.lengthscales());
    let alpha = if use_alpha {
        Some(&sys.alpha[..])
    } else {
        None
    };
    sys.b
        .par_chunks_mut(n)
        .zip(sys.rhs.par_iter_mut())
        .zip(sys.choice.par_iter_mut())
        .zip(sys.row_abs.par_iter_mut())
        .enumerate()
        .for_each_init(
            || RowScratch {
                q: vec![0.0; n],
                k: vec![0.0; n],
                u: vec![0.0; D * n],
            },
            |s, (i, (((row, rhs), choice), row_abs))| {
                let (c, r) = assemble_row::<D>(i, prep, &geo, alpha, choose, s, row);
                *rhs = r;
                *choice = c;
                *row_abs = abs_sum(row);
            },
        );
}
