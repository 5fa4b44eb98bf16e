//! Sparse solves of the chain's `(I − γ^k P_π) V = b` (docs/design.md §4.8).
//!
//! The matrix is a strictly row-diagonally-dominant M-matrix (diagonal `1 − γ^k w_ii > 0`,
//! off-diagonals `−γ^k w_ij ≤ 0`, row sums ≥ 1 − γ), so ILU(0) exists and is stable, Gauss–Seidel
//! converges at rate ≤ γ per sweep, and `cond∞ ≤ (1 + γ)/(1 − γ)` whatever N. Three solvers:
//! BiCGSTAB with ILU(0) (the default, chosen by `bench plan`), Gauss–Seidel, and faer's sparse
//! LU. Every solve is checked by its normwise backward error.
use super::settings::ChainSolver;
use faer::linalg::solvers::Solve;
use faer::sparse::{SparseRowMat, Triplet};
use faer::Mat;
use rayon::prelude::*;

/// A square CSR matrix with sorted columns and the diagonal present in every row.
#[derive(Debug, Clone, Default)]
pub struct Csr {
    n: usize,
    start: Vec<usize>,
    col: Vec<u32>,
    val: Vec<f64>,
    diag: Vec<usize>,
}

impl Csr {
    /// Build from rows given as sorted, merged `(column, value)` lists without the diagonal
    /// entry `diag_value[i]`, which is inserted in order.
    pub fn from_rows(
        n: usize,
        row_start: &[usize],
        entries: &[(u32, f64)],
        diag_value: impl Fn(usize) -> f64,
        off_value: impl Fn(usize, f64) -> f64,
    ) -> Self {
        let mut m = Csr {
            n,
            start: Vec::with_capacity(n + 1),
            col: Vec::with_capacity(entries.len() + n),
            val: Vec::with_capacity(entries.len() + n),
            diag: Vec::with_capacity(n),
        };
        m.start.push(0);
        for i in 0..n {
            let mut placed = false;
            for &(j, w) in &entries[row_start[i]..row_start[i + 1]] {
                if !placed && j as usize > i {
                    m.diag.push(m.col.len());
                    m.col.push(i as u32);
                    m.val.push(diag_value(i));
                    placed = true;
                }
                if j as usize == i {
                    m.diag.push(m.col.len());
                    m.col.push(j);
                    m.val.push(diag_value(i) + off_value(i, w));
                    placed = true;
                } else {
                    m.col.push(j);
                    m.val.push(off_value(i, w));
                }
            }
            if !placed {
                m.diag.push(m.col.len());
                m.col.push(i as u32);
                m.val.push(diag_value(i));
            }
            m.start.push(m.col.len());
        }
        m
    }

    /// Dimension.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Stored entries.
    pub fn nnz(&self) -> usize {
        self.val.len()
    }

    /// Row i as `(column, value)`.
    pub fn row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        (self.start[i]..self.start[i + 1]).map(move |t| (self.col[t] as usize, self.val[t]))
    }

    /// `y = A x`, rows in parallel.
    pub fn matvec(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut().enumerate().for_each(|(i, yi)| {
            let mut s = 0.0;
            for t in self.start[i]..self.start[i + 1] {
                s += self.val[t] * x[self.col[t] as usize];
            }
            *yi = s;
        });
    }

    /// `max_i Σ_j |a_ij|`.
    pub fn norm_inf(&self) -> f64 {
        (0..self.n)
            .into_par_iter()
            .map(|i| self.row(i).map(|(_, v)| v.abs()).sum::<f64>())
            .reduce(|| 0.0, f64::max)
    }

    /// The normwise backward error `‖Ax − b‖∞ / (‖A‖∞‖x‖∞ + ‖b‖∞)`.
    pub fn backward_error(&self, x: &[f64], b: &[f64], norm: f64, scratch: &mut Vec<f64>) -> f64 {
        scratch.resize(self.n, 0.0);
        self.matvec(x, scratch);
        let res = scratch
            .par_iter()
            .zip(b)
            .map(|(ax, bi)| (ax - bi).abs())
            .reduce(|| 0.0, f64::max);
        let denom = norm * inf_norm(x) + inf_norm(b);
        if denom > 0.0 {
            res / denom
        } else {
            res
        }
    }
}

fn inf_norm(x: &[f64]) -> f64 {
    x.iter().fold(0.0, |m, v| m.max(v.abs()))
}

/// Elements per block of [`dot`].
const DOT_BLOCK: usize = 4096;

/// `xᵀy`, summed in fixed blocks whose partial sums are added in order, so the result is the
/// same bits whatever the thread count or the scheduling (rayon's own `sum` splits adaptively,
/// and a plan then differed in its last bits from one run to the next).
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let partial: Vec<f64> = x
        .par_chunks(DOT_BLOCK)
        .zip(y.par_chunks(DOT_BLOCK))
        .map(|(a, b)| a.iter().zip(b).map(|(p, q)| p * q).sum::<f64>())
        .collect();
    partial.iter().sum()
}

/// The incomplete LU factorisation with the sparsity of A (ILU(0)).
#[derive(Debug, Default)]
struct Ilu0 {
    lu: Vec<f64>,
}

impl Ilu0 {
    fn factor(&mut self, a: &Csr) {
        self.lu.clear();
        self.lu.extend_from_slice(&a.val);
        for i in 0..a.n {
            for kk in a.start[i]..a.diag[i] {
                let k = a.col[kk] as usize;
                let f = self.lu[kk] / self.lu[a.diag[k]];
                self.lu[kk] = f;
                // Row i −= f · (row k beyond its diagonal), on row i's pattern only.
                let (mut p, end_i) = (kk + 1, a.start[i + 1]);
                for q in a.diag[k] + 1..a.start[k + 1] {
                    let c = a.col[q];
                    while p < end_i && a.col[p] < c {
                        p += 1;
                    }
                    if p == end_i {
                        break;
                    }
                    if a.col[p] == c {
                        self.lu[p] -= f * self.lu[q];
                    }
                }
            }
        }
    }

    /// `z = (LU)⁻¹ r`.
    fn apply(&self, a: &Csr, r: &[f64], z: &mut [f64]) {
        for i in 0..a.n {
            let mut s = r[i];
            for t in a.start[i]..a.diag[i] {
                s -= self.lu[t] * z[a.col[t] as usize];
            }
            z[i] = s;
        }
        for i in (0..a.n).rev() {
            let mut s = z[i];
            for t in a.diag[i] + 1..a.start[i + 1] {
                s -= self.lu[t] * z[a.col[t] as usize];
            }
            z[i] = s / self.lu[a.diag[i]];
        }
    }
}

/// Buffers of the iterative solvers, reused across evaluations.
#[derive(Debug, Default)]
pub struct SolverWorkspace {
    ilu: Ilu0,
    r: Vec<f64>,
    r0: Vec<f64>,
    p: Vec<f64>,
    v: Vec<f64>,
    s: Vec<f64>,
    t: Vec<f64>,
    ph: Vec<f64>,
    sh: Vec<f64>,
    check: Vec<f64>,
}

impl SolverWorkspace {
    /// Restart BiCGSTAB from the residual in `r`: shadow residual r₀ = r, p = v = 0, and the
    /// scalars (ρ, α, ω) = 1.
    fn restart_bicgstab(&mut self) -> (f64, f64, f64) {
        self.r0.copy_from_slice(&self.r);
        self.p.fill(0.0);
        self.v.fill(0.0);
        (1.0, 1.0, 1.0)
    }
}

/// How a solve went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    /// Iterations (sweeps for Gauss–Seidel, 0 for the LU).
    pub iterations: usize,
    /// Normwise backward error of the returned solution.
    pub backward_error: f64,
    /// Seconds spent in the factorisation (ILU(0) or LU); the rest of the solve is iterations.
    pub factor_s: f64,
}

/// Solve `A x = b`, warm-started from `x`. Stops at backward error ≤ `tol` or `max_iterations`;
/// the caller checks the returned backward error against its own tolerance.
pub fn solve(
    a: &Csr,
    b: &[f64],
    x: &mut [f64],
    solver: ChainSolver,
    tol: f64,
    max_iterations: usize,
    ws: &mut SolverWorkspace,
) -> SolveReport {
    let norm = a.norm_inf();
    match solver {
        ChainSolver::Bicgstab => bicgstab(a, b, x, tol, max_iterations, norm, ws),
        ChainSolver::GaussSeidel => gauss_seidel(a, b, x, tol, max_iterations, norm, ws),
        ChainSolver::SparseLu => sparse_lu(a, b, x, norm, ws),
    }
}

fn bicgstab(
    a: &Csr,
    b: &[f64],
    x: &mut [f64],
    tol: f64,
    max_iterations: usize,
    norm: f64,
    ws: &mut SolverWorkspace,
) -> SolveReport {
    let n = a.n;
    let t0 = std::time::Instant::now();
    ws.ilu.factor(a);
    let factor_s = t0.elapsed().as_secs_f64();
    for buf in [
        &mut ws.r, &mut ws.r0, &mut ws.p, &mut ws.v, &mut ws.s, &mut ws.t, &mut ws.ph, &mut ws.sh,
    ] {
        buf.clear();
        buf.resize(n, 0.0);
    }
    let bnorm = inf_norm(b);
    let stop = |x: &[f64], r: &[f64]| inf_norm(r) <= tol * (norm * inf_norm(x) + bnorm);
    a.matvec(x, &mut ws.r);
    for i in 0..n {
        ws.r[i] = b[i] - ws.r[i];
    }
    ws.r0.copy_from_slice(&ws.r);
    let (mut rho, mut alpha, mut omega) = (1.0, 1.0, 1.0);
    let mut iterations = 0;
    while iterations < max_iterations && !stop(x, &ws.r) {
        iterations += 1;
        let rho_new = dot(&ws.r0, &ws.r);
        if rho_new == 0.0 || !rho_new.is_finite() {
            // Breakdown: restart from the current residual.
            (rho, alpha, omega) = ws.restart_bicgstab();
            continue;
        }
        let beta = (rho_new / rho) * (alpha / omega);
        rho = rho_new;
        for i in 0..n {
            ws.p[i] = ws.r[i] + beta * (ws.p[i] - omega * ws.v[i]);
        }
        ws.ilu.apply(a, &ws.p, &mut ws.ph);
        a.matvec(&ws.ph, &mut ws.v);
        let r0v = dot(&ws.r0, &ws.v);
        if r0v == 0.0 || !r0v.is_finite() {
            (rho, alpha, omega) = ws.restart_bicgstab();
            continue;
        }
        alpha = rho / r0v;
        for i in 0..n {
            ws.s[i] = ws.r[i] - alpha * ws.v[i];
        }
        if stop(x, &ws.s) {
            for i in 0..n {
                x[i] += alpha * ws.ph[i];
            }
            ws.r.copy_from_slice(&ws.s);
            break;
        }
        ws.ilu.apply(a, &ws.s, &mut ws.sh);
        a.matvec(&ws.sh, &mut ws.t);
        let tt = dot(&ws.t, &ws.t);
        omega = if tt > 0.0 {
            dot(&ws.t, &ws.s) / tt
        } else {
            0.0
        };
        for i in 0..n {
            x[i] += alpha * ws.ph[i] + omega * ws.sh[i];
            ws.r[i] = ws.s[i] - omega * ws.t[i];
        }
        if omega == 0.0 {
            // Stagnation: restart with the true residual.
            a.matvec(x, &mut ws.r);
            for i in 0..n {
                ws.r[i] = b[i] - ws.r[i];
            }
            (rho, alpha, omega) = ws.restart_bicgstab();
        }
    }
    SolveReport {
        iterations,
        backward_error: a.backward_error(x, b, norm, &mut ws.check),
        factor_s,
    }
}

fn gauss_seidel(
    a: &Csr,
    b: &[f64],
    x: &mut [f64],
    tol: f64,
    max_iterations: usize,
    norm: f64,
    ws: &mut SolverWorkspace,
) -> SolveReport {
    let mut sweeps = 0;
    let mut backward = a.backward_error(x, b, norm, &mut ws.check);
    while sweeps < max_iterations && backward > tol {
        for _ in 0..8 {
            for i in 0..a.n {
                let mut s = b[i];
                for t in a.start[i]..a.start[i + 1] {
                    if t != a.diag[i] {
                        s -= a.val[t] * x[a.col[t] as usize];
                    }
                }
                x[i] = s / a.val[a.diag[i]];
            }
            sweeps += 1;
        }
        backward = a.backward_error(x, b, norm, &mut ws.check);
    }
    SolveReport {
        iterations: sweeps,
        backward_error: backward,
        factor_s: 0.0,
    }
}

fn sparse_lu(
    a: &Csr,
    b: &[f64],
    x: &mut [f64],
    norm: f64,
    ws: &mut SolverWorkspace,
) -> SolveReport {
    let t0 = std::time::Instant::now();
    let triplets: Vec<Triplet<usize, usize, f64>> = (0..a.n)
        .flat_map(|i| a.row(i).map(move |(j, v)| Triplet::new(i, j, v)))
        .collect();
    let factored = SparseRowMat::<usize, f64>::try_new_from_triplets(a.n, a.n, &triplets)
        .ok()
        .and_then(|m| m.sp_lu().ok());
    let factor_s = t0.elapsed().as_secs_f64();
    let Some(lu) = factored else {
        return SolveReport {
            iterations: 0,
            backward_error: f64::NAN,
            factor_s,
        };
    };
    let mut rhs = Mat::<f64>::from_fn(a.n, 1, |i, _| b[i]);
    lu.solve_in_place(rhs.as_mut());
    for i in 0..a.n {
        x[i] = rhs[(i, 0)];
    }
    SolveReport {
        iterations: 0,
        backward_error: a.backward_error(x, b, norm, &mut ws.check),
        factor_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dot_is_the_same_bits_on_any_pool() {
        let n = 3 * DOT_BLOCK + 17;
        let x: Vec<f64> = (0..n)
            .map(|i| ((i * 7919) % 1000) as f64 / 997.0 - 0.4)
            .collect();
        let y: Vec<f64> = (0..n)
            .map(|i| ((i * 104_729) % 1013) as f64 / 1009.0 - 0.6)
            .collect();
        // The contract: block sums in order, each block summed left to right.
        let want: f64 = x
            .chunks(DOT_BLOCK)
            .zip(y.chunks(DOT_BLOCK))
            .map(|(a, b)| a.iter().zip(b).map(|(p, q)| p * q).sum::<f64>())
            .sum();
        for threads in [1, 2, 3, 8] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            for _ in 0..20 {
                assert_eq!(pool.install(|| dot(&x, &y)).to_bits(), want.to_bits());
            }
        }
    }
    use rand::{Rng, SeedableRng};

    /// A random sub-stochastic chain matrix `I − γ P` with self-loops.
    fn random_chain(n: usize, gamma: f64, seed: u64) -> (Csr, Vec<f64>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut start = vec![0];
        let mut entries = Vec::new();
        for i in 0..n {
            let mut row: Vec<(u32, f64)> = (0..6)
                .map(|_| {
                    let j = (i as i64 + rng.random_range(-20i64..20)).rem_euclid(n as i64);
                    (j as u32, rng.random_range(0.0..1.0))
                })
                .collect();
            let total: f64 = row.iter().map(|e| e.1).sum::<f64>() / rng.random_range(0.8..1.0);
            for e in &mut row {
                e.1 /= total;
            }
            row.sort_by_key(|e| e.0);
            row.dedup_by(|a, b| {
                if a.0 == b.0 {
                    b.1 += a.1;
                    true
                } else {
                    false
                }
            });
            entries.extend(row);
            start.push(entries.len());
        }
        let a = Csr::from_rows(n, &start, &entries, |_| 1.0, |_, w| -gamma * w);
        let b = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        (a, b)
    }

    #[test]
    fn every_solver_meets_the_tolerance_on_an_m_matrix() {
        for gamma in [0.9, 0.99] {
            let (a, b) = random_chain(3000, gamma, 5);
            for i in 0..a.n {
                let off: f64 = a
                    .row(i)
                    .filter(|&(j, _)| j != i)
                    .map(|(_, v)| v.abs())
                    .sum();
                let diag = a.val[a.diag[i]];
                assert!(diag > off, "row {i} is not strictly diagonally dominant");
            }
            let mut reference = vec![0.0; a.n];
            let lu = solve(
                &a,
                &b,
                &mut reference,
                ChainSolver::SparseLu,
                1e-13,
                1,
                &mut SolverWorkspace::default(),
            );
            assert!(lu.backward_error < 1e-14, "{lu:?}");
            for solver in [ChainSolver::Bicgstab, ChainSolver::GaussSeidel] {
                let mut x = vec![0.0; a.n];
                let rep = solve(
                    &a,
                    &b,
                    &mut x,
                    solver,
                    1e-13,
                    100_000,
                    &mut Default::default(),
                );
                assert!(rep.backward_error <= 1e-13, "{solver:?} γ={gamma}: {rep:?}");
                let err = x
                    .iter()
                    .zip(&reference)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0, f64::max);
                // cond∞ ≤ (1 + γ)/(1 − γ) bounds the forward error.
                assert!(err < 1e-13 * (1.0 + gamma) / (1.0 - gamma) * 10.0 * inf_norm(&reference));
            }
        }
    }
}
