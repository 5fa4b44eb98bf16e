//! `causalnav bench plan`: both evaluations side by side on the benchmark problem at the
//! docs/design.md §7 reference scale (3-D pose state, 25 actions): iterations to settle,
//! termination, time per iteration and in total, nonzeros per row, peak memory, the chain's
//! solvers compared, and query latency and throughput; as JSON.
use crate::estimate::{ActionSpec, Diagnostics, MomentField, PoseIndex, ShiftFrame};
use crate::plan::{
    supporting_states, ChainSolver, Evaluation, PlanError, PlanProblem, PlannerSettings, Policy,
    PolicyIteration, RewardSpec, SupportLayout, SupportSpec, Termination,
};
use crate::CancelFlag;
use faer::Mat;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::f64::consts::PI;
use std::time::Instant;

/// Control period of the synthetic unicycle, seconds.
const DT: f64 = 0.2;
/// Half-width of the synthetic arena, metres.
const ARENA: f64 = 20.0;
/// Policy-iteration cap of the bench problem.
const BENCH_MAX_ITERATIONS: usize = 12;

/// Collocation-only figures of one size: the dense LU against plain faer in the same run.
#[derive(Debug, Clone, Serialize)]
pub struct DenseFigures {
    /// Median LU factorisation time, seconds.
    pub lu_s: f64,
    /// `(2/3 N³) / lu_s / 1e9`.
    pub lu_gflops: f64,
    /// Plain `faer::Mat::partial_piv_lu` of a random N×N matrix, median seconds, same run.
    pub plain_lu_s: f64,
    /// Its GFLOP/s.
    pub plain_lu_gflops: f64,
    /// `lu_gflops / plain_lu_gflops`.
    pub lu_efficiency: f64,
    /// Median improvement-plus-assembly time over the LU time.
    pub assembly_over_lu: f64,
    /// One step's displacement over the lengthscale, per dimension, under the final policy.
    pub step_over_lengthscale: crate::plan::StepScale,
}

/// Figures of one plan of the benchmark problem.
#[derive(Debug, Clone, Serialize)]
pub struct SizeFigures {
    /// Chain or collocation.
    pub evaluation: Evaluation,
    /// The chain's sparse solver (chain only).
    pub solver: Option<ChainSolver>,
    /// Grid or Halton.
    pub layout: SupportLayout,
    /// Discount per control step.
    pub gamma: f64,
    /// Supporting states.
    pub n: usize,
    /// Actions.
    pub actions: usize,
    /// How policy iteration ended.
    pub termination: Termination,
    /// Iterations run (a settled plan's last one changes no action).
    pub iterations: usize,
    /// Actions changed by each iteration's improvement.
    pub changed_per_iteration: Vec<usize>,
    /// (min, max) of the evaluated values at the supporting states, per iteration.
    pub value_range_per_iteration: Vec<(f64, f64)>,
    /// Evaluations outside the attainable values (collocation rejects them; the chain has none).
    pub rejected_evaluations: usize,
    /// The first assembly (collocation) or the first improvement pass (chain), seconds.
    pub initial_assembly_s: f64,
    /// Mean seconds per iteration (evaluation plus improvement).
    pub per_iteration_s: f64,
    /// Median evaluation (factorisation and solve) seconds.
    pub evaluation_s: f64,
    /// Median improvement seconds (fused with the next assembly).
    pub improvement_s: f64,
    /// The whole plan: preparation, every iteration and the policy build, seconds.
    pub total_s: f64,
    /// Stored entries per row of the evaluated system.
    pub nonzeros_per_row: f64,
    /// Iterations of the sparse solver per evaluation (chain; 0 for the LUs).
    pub solver_iterations: Vec<usize>,
    /// Largest backward error of any solve.
    pub max_backward_error: f64,
    /// Peak resident set of the process during this plan (problem included), MiB.
    pub peak_rss_mib: Option<f64>,
    /// The chain's diagnostics under the final policy.
    pub chain: Option<crate::plan::ChainDiagnostics>,
    /// The dense figures (collocation).
    pub dense: Option<DenseFigures>,
}

/// Query figures of one policy.
#[derive(Debug, Clone, Serialize)]
pub struct QueryFigures {
    /// The policy's evaluation.
    pub evaluation: Evaluation,
    /// Supporting states of the queried policy.
    pub n: usize,
    /// Single-thread `action()` latency percentiles, microseconds.
    pub p50_us: f64,
    /// 99th percentile, microseconds.
    pub p99_us: f64,
    /// Batch throughput over all rayon threads, queries per second.
    pub batch_qps: f64,
    /// The same batch answered on one thread, queries per second.
    pub one_thread_qps: f64,
    /// Collocation: instruction set of the query's kernel sum (`plan::simd::query_isa`).
    pub isa: Option<String>,
    /// Collocation: p50 with the portable (scalar) kernel sum, microseconds.
    pub portable_p50_us: Option<f64>,
    /// Collocation: `portable_p50_us / p50_us`, measured in the same run.
    pub vectorised_speedup: Option<f64>,
    /// Threads in the rayon pool.
    pub threads: usize,
    /// Queries timed.
    pub queries: usize,
}

/// The whole `bench plan` report.
#[derive(Debug, Clone, Serialize)]
pub struct PlanBenchReport {
    /// Every plan, both evaluations side by side.
    pub plans: Vec<SizeFigures>,
    /// The chain's solvers on one problem, in the same run (the default was chosen by this).
    pub solvers: Vec<SizeFigures>,
    /// Query latency and throughput per evaluation, at its largest size.
    pub queries: Vec<QueryFigures>,
}

/// What `bench plan` runs.
#[derive(Debug, Clone)]
pub struct PlanBenchOptions {
    /// Collocation sizes (the dense LU; at most a few thousand).
    pub collocation_sizes: Vec<usize>,
    /// Chain sizes.
    pub chain_sizes: Vec<usize>,
    /// Discounts per control step; every size runs at each.
    pub gammas: Vec<f64>,
    /// Supporting-state layout of the benchmark problem.
    pub layout: SupportLayout,
    /// Size at which the chain's solvers are compared (0 = skip).
    pub solver_comparison_n: usize,
    /// Single queries timed per policy (the batch uses 5× as many).
    pub queries: usize,
}

impl Default for PlanBenchOptions {
    fn default() -> Self {
        Self {
            collocation_sizes: vec![1024, 2048, 4096],
            chain_sizes: vec![1024, 4096, 16384, 65536],
            gammas: vec![0.9, 0.99],
            layout: SupportLayout::Grid,
            solver_comparison_n: 16384,
            queries: 20_000,
        }
    }
}

/// The 5 × 5 unicycle action set `(v, ω)`.
pub fn unicycle_actions() -> Vec<ActionSpec> {
    let mut out = Vec::new();
    for v in [0.0, 1.0, 2.0, 3.0, 4.0] {
        for w in [-1.0, -0.5, 0.0, 0.5, 1.0] {
            out.push(ActionSpec {
                name: format!("v{v}_w{w}"),
                params: vec![v, w],
            });
        }
    }
    out
}

/// The grid shape of the benchmark problem at `n` states: 16 headings and a square (x, y)
/// grid when n/16 is a square (4096 = 16·16·16, 65536 = 64·64·16), else ⌊n^{1/3}⌋ per dimension.
pub fn grid_shape(n: usize) -> Vec<usize> {
    let xy = ((n / 16) as f64).sqrt().round() as usize;
    if xy >= 2 && xy * xy * 16 == n {
        vec![xy, xy, 16]
    } else {
        let m = ((n as f64).powf(1.0 / 3.0) + 1e-9).floor() as usize;
        vec![m.max(2); 3]
    }
}

/// A synthetic 3-D (x, y, heading) problem with body-frame unicycle moments and `n` Halton
/// supporting states; the reward keeps the robot near the origin at moderate speed.
pub fn synthetic_problem(n: usize) -> Result<(PlanProblem, PlannerSettings), PlanError> {
    benchmark_problem(n, SupportLayout::Halton, Evaluation::Collocation, 0.9)
}

/// The benchmark problem (docs/design.md §7 scale: 3-D pose state, 25 actions): body-frame
/// unicycle moments at `n` supporting states laid out by `layout` over the ±20 m arena, the
/// reward `−(x² + y²)/100 − 0.01v² − 0.01w²`, discount `gamma` per 0.2 s step.
pub fn benchmark_problem(
    n: usize,
    layout: SupportLayout,
    evaluation: Evaluation,
    gamma: f64,
) -> Result<(PlanProblem, PlannerSettings), PlanError> {
    let spec = SupportSpec {
        layout,
        n,
        shape: (layout == SupportLayout::Grid).then(|| grid_shape(n)),
        bounds: Some(vec![[-ARENA, ARENA], [-ARENA, ARENA], [-PI, PI]]),
        margin: 0.0,
        ..SupportSpec::default()
    };
    let angle = [false, false, true];
    let support = supporting_states(&spec, &[], &angle)?;
    let n = support.len() / 3;
    let actions = unicycle_actions();
    let a = actions.len();
    let mut m = MomentField::new(n, a, 3, ShiftFrame::Body);
    for i in 0..n {
        for (k, act) in actions.iter().enumerate() {
            let (v, w) = (act.params[0], act.params[1]);
            let mu = [v * DT, 0.5 * v * w * DT * DT, w * DT];
            let noise = [
                0.02 + 0.03 * v * DT,
                0.02 + 0.02 * v * DT,
                0.01 + 0.05 * w.abs() * DT,
            ];
            let o = i * a + k;
            m.mu[o * 3..o * 3 + 3].copy_from_slice(&mu);
            for r in 0..3 {
                for c in 0..3 {
                    m.sigma[o * 9 + r * 3 + c] =
                        mu[r] * mu[c] + if r == c { noise[r] * noise[r] } else { 0.0 };
                }
            }
            m.diagnostics[o] = Diagnostics {
                n_a: 64,
                ess: 64.0,
                defined: true,
                weight_ratio: 1.0,
                ..Diagnostics::default()
            };
        }
    }
    let problem = PlanProblem {
        state_names: vec!["x".into(), "y".into(), "heading".into()],
        angle: angle.to_vec(),
        pose: Some(PoseIndex {
            x: 0,
            y: 1,
            heading: 2,
        }),
        feature_names: vec![],
        actions,
        action_params: vec!["v".into(), "w".into()],
        support,
        support_feature: vec![],
        moments: m,
        logged_reward: None,
        terminal: vec![None; n],
        failure: None,
        initial_policy: None,
    };
    let settings = PlannerSettings {
        evaluation,
        support: spec,
        gamma,
        // Collocation does not settle on this problem (see `changed_per_iteration`), so its cap
        // is lower than the default 50 to keep N = 4096 in minutes.
        max_iterations: match evaluation {
            Evaluation::Chain => 50,
            Evaluation::Collocation => BENCH_MAX_ITERATIONS,
        },
        reward: RewardSpec::Expression {
            expr: "-(x*x + y*y)/100 - 0.01*v*v - 0.01*w*w".into(),
        },
        ..PlannerSettings::default()
    };
    Ok((problem, settings))
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median wall time of `reps` plain faer LUs of a seeded random N×N matrix.
pub fn plain_lu_seconds(n: usize, reps: usize) -> f64 {
    let mut rng = rand::rngs::StdRng::seed_from_u64(n as u64);
    let a = Mat::<f64>::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
    let times = (0..reps)
        .map(|_| {
            let t = Instant::now();
            let lu = a.partial_piv_lu();
            let dt = t.elapsed().as_secs_f64();
            std::hint::black_box(&lu);
            dt
        })
        .collect();
    median(times)
}

/// Plan the benchmark problem once and measure each phase.
pub fn bench_plan(
    n: usize,
    layout: SupportLayout,
    evaluation: Evaluation,
    gamma: f64,
    solver: ChainSolver,
) -> Result<(SizeFigures, Policy), PlanError> {
    super::reset_peak_rss();
    let (problem, mut settings) = benchmark_problem(n, layout, evaluation, gamma)?;
    settings.chain.solver = solver;
    let valid = settings.validate()?;
    let t = Instant::now();
    let out = PolicyIteration::run(&problem, &valid, &mut |_| {}, CancelFlag::never())?;
    let total_s = t.elapsed().as_secs_f64();
    let peak_rss_mib = super::peak_rss_mib();
    let n = problem.support.len() / 3;
    let reports = &out.reports;
    let per = |f: fn(&crate::plan::IterationReport) -> f64| median(reports.iter().map(f).collect());
    let iteration_s: f64 = reports
        .iter()
        .map(|r| r.times.assembly_s + r.times.factor_s + r.times.solve_s)
        .sum();
    let dense = (evaluation == Evaluation::Collocation).then(|| {
        let lu_s = per(|r| r.times.factor_s);
        let plain = plain_lu_seconds(n, 3);
        let flops = 2.0 / 3.0 * (n as f64).powi(3);
        let (g, pg) = (flops / lu_s / 1e9, flops / plain / 1e9);
        DenseFigures {
            lu_s,
            lu_gflops: g,
            plain_lu_s: plain,
            plain_lu_gflops: pg,
            lu_efficiency: g / pg,
            assembly_over_lu: per(|r| r.times.assembly_s) / lu_s,
            step_over_lengthscale: out.step_scale.clone(),
        }
    });
    let fig = SizeFigures {
        evaluation,
        solver: (evaluation == Evaluation::Chain).then_some(solver),
        layout,
        gamma,
        n,
        actions: problem.actions.len(),
        termination: out.termination,
        iterations: reports.len(),
        changed_per_iteration: reports.iter().map(|r| r.changed).collect(),
        value_range_per_iteration: reports.iter().map(|r| r.value_range).collect(),
        rejected_evaluations: reports.iter().filter(|r| !r.in_bounds).count(),
        initial_assembly_s: out.initial_assembly_s,
        per_iteration_s: iteration_s / reports.len().max(1) as f64,
        evaluation_s: per(|r| r.times.factor_s + r.times.solve_s),
        improvement_s: per(|r| r.times.assembly_s),
        total_s,
        nonzeros_per_row: reports.last().map_or(0.0, |r| r.nonzeros_per_row),
        solver_iterations: reports.iter().map(|r| r.solver_iterations).collect(),
        max_backward_error: reports.iter().map(|r| r.residual).fold(0.0, f64::max),
        peak_rss_mib,
        chain: out.chain.clone(),
        dense,
    };
    Ok((fig, out.policy))
}

/// Random query states inside the arena, row-major.
pub fn query_states(count: usize, seed: u64) -> Vec<f64> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..count)
        .flat_map(|_| {
            [
                rng.random_range(-ARENA..ARENA),
                rng.random_range(-ARENA..ARENA),
                rng.random_range(-PI..PI),
            ]
        })
        .collect::<Vec<f64>>()
}

/// Latency percentiles (one thread) and batch throughput (all threads) of `action()`.
pub fn bench_queries(policy: &Policy, queries: usize) -> QueryFigures {
    let states = query_states(queries, 99);
    let latency = |states: &[f64]| {
        // Infallible: 3 significant figures is within hdrhistogram's valid range (0..=5).
        let mut hist = hdrhistogram::Histogram::<u64>::new(3).expect("sigfig 3 is valid");
        for s in states.chunks_exact(3) {
            let t = Instant::now();
            let ans = policy.action(s, &[]);
            let ns = t.elapsed().as_nanos() as u64;
            std::hint::black_box(&ans);
            let _ = hist.record(ns.max(1));
        }
        hist
    };
    let evaluation = policy.evaluation();
    let hist = latency(&states);
    let p50_us = hist.value_at_quantile(0.5) as f64 / 1e3;
    let (isa, portable_p50_us) = if evaluation == Evaluation::Collocation {
        let isa = crate::plan::simd::query_isa();
        crate::plan::simd::force_portable_query(true);
        let portable = latency(&states[..3 * (queries / 4).max(1)]);
        crate::plan::simd::force_portable_query(false);
        (
            Some(format!("{isa:?}")),
            Some(portable.value_at_quantile(0.5) as f64 / 1e3),
        )
    } else {
        (None, None)
    };
    let batch = query_states(queries * 5, 7);
    let t = Instant::now();
    let answers = policy.actions_batch(&batch, &[]);
    let dt = t.elapsed().as_secs_f64();
    std::hint::black_box(&answers);
    let t = Instant::now();
    for s in batch.chunks_exact(3) {
        std::hint::black_box(&policy.action(s, &[]));
    }
    let dt_one = t.elapsed().as_secs_f64();
    QueryFigures {
        evaluation,
        n: policy.len(),
        p50_us,
        p99_us: hist.value_at_quantile(0.99) as f64 / 1e3,
        batch_qps: answers.len() as f64 / dt,
        one_thread_qps: answers.len() as f64 / dt_one,
        isa,
        portable_p50_us,
        vectorised_speedup: portable_p50_us.map(|p| p / p50_us),
        threads: rayon::current_num_threads(),
        queries,
    }
}

/// Run the whole benchmark: both evaluations at their sizes and discounts, the chain's solvers
/// compared on one size, and queries of each evaluation's largest policy.
pub fn run(opts: &PlanBenchOptions) -> Result<PlanBenchReport, PlanError> {
    let mut plans = Vec::new();
    let mut queries = Vec::new();
    let runs = [
        (Evaluation::Collocation, &opts.collocation_sizes),
        (Evaluation::Chain, &opts.chain_sizes),
    ];
    for (evaluation, sizes) in runs {
        let mut largest: Option<Policy> = None;
        for &n in sizes.iter() {
            for &gamma in &opts.gammas {
                let (fig, policy) =
                    bench_plan(n, opts.layout, evaluation, gamma, ChainSolver::default())?;
                eprintln!(
                    "bench plan: {evaluation:?} n={} γ={gamma}: {:?} after {} iterations, {:.2} s",
                    fig.n, fig.termination, fig.iterations, fig.total_s
                );
                plans.push(fig);
                if largest.as_ref().is_none_or(|p| p.len() <= policy.len()) {
                    largest = Some(policy);
                }
            }
        }
        if let Some(p) = largest {
            queries.push(bench_queries(&p, opts.queries));
        }
    }
    let mut solvers = Vec::new();
    if opts.solver_comparison_n > 0 {
        let gamma = opts.gammas.iter().copied().fold(0.0, f64::max);
        for solver in [
            ChainSolver::Bicgstab,
            ChainSolver::GaussSeidel,
            ChainSolver::SparseLu,
        ] {
            let (fig, _) = bench_plan(
                opts.solver_comparison_n,
                opts.layout,
                Evaluation::Chain,
                gamma,
                solver,
            )?;
            solvers.push(fig);
        }
    }
    Ok(PlanBenchReport {
        plans,
        solvers,
        queries,
    })
}
