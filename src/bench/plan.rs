//! `causalnav bench plan`: assembly, LU, policy iteration and query figures at the DESIGN §7
//! reference scale (3-D pose state, 25 actions, N up to 4096), as JSON.
use crate::estimate::{ActionSpec, Diagnostics, MomentField, PoseIndex, ShiftFrame};
use crate::plan::{
    supporting_states, PlanError, PlanProblem, PlannerSettings, Policy, PolicyIteration,
    RewardSpec, SupportLayout, SupportSpec, Termination,
};
use faer::Mat;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::f64::consts::PI;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// Control period of the synthetic unicycle, seconds.
const DT: f64 = 0.2;
/// Half-width of the synthetic arena, metres.
const ARENA: f64 = 20.0;
/// Policy-iteration cap of the bench problem.
const BENCH_MAX_ITERATIONS: usize = 12;

/// Figures at one support size.
#[derive(Debug, Clone, Serialize)]
pub struct SizeFigures {
    /// Supporting states.
    pub n: usize,
    /// Actions.
    pub actions: usize,
    /// First B assembly (no improvement), seconds.
    pub initial_assembly_s: f64,
    /// Median over iterations of the improvement fused with the next B's assembly, seconds.
    pub assembly_plus_improvement_s: f64,
    /// Median LU factorisation time, seconds.
    pub lu_s: f64,
    /// Median triangular solve + pivot and residual checks, seconds.
    pub solve_check_s: f64,
    /// Whole policy iteration (prepare, assemble, all iterations, policy build), seconds.
    pub policy_iteration_s: f64,
    /// Iterations run.
    pub iterations: usize,
    /// Actions changed by each iteration's improvement (a settling policy decreases to 0).
    pub changed_per_iteration: Vec<usize>,
    /// (min, max) of the evaluated values at the supporting states, per iteration.
    pub value_range_per_iteration: Vec<(f64, f64)>,
    /// Share of the last accepted improvement each evaluated policy applied (1 = full step;
    /// smaller after evaluations rejected as outside the attainable bounds).
    pub step_per_iteration: Vec<f64>,
    /// How it ended.
    pub termination: Termination,
    /// One step's displacement over the lengthscale, per dimension, under the final policy.
    pub step_over_lengthscale: crate::plan::StepScale,
    /// Largest backward error of any solve.
    pub max_backward_error: f64,
    /// `(2/3 N³) / lu_s / 1e9`.
    pub lu_gflops: f64,
    /// Plain `faer::Mat::partial_piv_lu` of a random N×N matrix, median seconds, same run.
    pub plain_lu_s: f64,
    /// Its GFLOP/s.
    pub plain_lu_gflops: f64,
    /// `lu_gflops / plain_lu_gflops`.
    pub lu_efficiency: f64,
    /// `assembly_plus_improvement_s / lu_s`.
    pub assembly_over_lu: f64,
}

/// Query figures at the largest size.
#[derive(Debug, Clone, Serialize)]
pub struct QueryFigures {
    /// Supporting states of the queried policy.
    pub n: usize,
    /// Single-thread `action()` latency percentiles, microseconds.
    pub p50_us: f64,
    /// 99th percentile, microseconds.
    pub p99_us: f64,
    /// Mean supporting states within the truncation radius per query.
    pub mean_candidates: f64,
    /// Batch throughput over all rayon threads, queries per second.
    pub batch_qps: f64,
    /// The same batch answered on one thread, queries per second.
    pub one_thread_qps: f64,
    /// Instruction set of the query's kernel sum (`plan::simd::query_isa`).
    pub isa: String,
    /// p50 of the same single queries with the portable (scalar) kernel sum, microseconds.
    pub portable_p50_us: f64,
    /// `portable_p50_us / p50_us`: the vectorised sum's speed-up, measured in the same run.
    pub vectorised_speedup: f64,
    /// Threads in the rayon pool.
    pub threads: usize,
    /// Queries timed.
    pub queries: usize,
}

/// The whole `bench plan` report.
#[derive(Debug, Clone, Serialize)]
pub struct PlanBenchReport {
    /// Per support size.
    pub sizes: Vec<SizeFigures>,
    /// Query latency and throughput.
    pub query: Option<QueryFigures>,
    /// Lengthscales used at the largest size (derived by the default rule).
    pub lengthscales: Vec<f64>,
    /// Kernel truncation radius in lengthscales.
    pub truncation: f64,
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

/// A synthetic 3-D (x, y, heading) problem with body-frame unicycle moments and `n` Halton
/// supporting states; the reward keeps the robot near the origin at moderate speed.
pub fn synthetic_problem(n: usize) -> Result<(PlanProblem, PlannerSettings), PlanError> {
    let spec = SupportSpec {
        layout: SupportLayout::Halton,
        n,
        bounds: Some(vec![[-ARENA, ARENA], [-ARENA, ARENA], [-PI, PI]]),
        margin: 0.0,
        ..SupportSpec::default()
    };
    let angle = [false, false, true];
    let support = supporting_states(&spec, &[], &angle)?;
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
        initial_policy: None,
    };
    let settings = PlannerSettings {
        support: spec,
        // The bench reports per-iteration medians; this problem does not settle (see
        // `changed_per_iteration`), so a lower cap than the default 50 keeps N = 4096 in minutes.
        max_iterations: BENCH_MAX_ITERATIONS,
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

/// Plan the synthetic problem at `n` and measure each phase.
pub fn bench_size(n: usize) -> Result<(SizeFigures, Policy), PlanError> {
    let (problem, settings) = synthetic_problem(n)?;
    let t = Instant::now();
    let valid = settings.validate()?;
    let out = PolicyIteration::run(&problem, &valid, &mut |_| {}, &AtomicBool::new(false))?;
    let total = t.elapsed().as_secs_f64();
    let lu_s = median(out.reports.iter().map(|r| r.times.factor_s).collect());
    let asm = median(out.reports.iter().map(|r| r.times.assembly_s).collect());
    let plain = plain_lu_seconds(n, 3);
    let flops = 2.0 / 3.0 * (n as f64).powi(3);
    let (g, pg) = (flops / lu_s / 1e9, flops / plain / 1e9);
    let fig = SizeFigures {
        n,
        actions: problem.actions.len(),
        initial_assembly_s: out.initial_assembly_s,
        assembly_plus_improvement_s: asm,
        lu_s,
        solve_check_s: median(out.reports.iter().map(|r| r.times.solve_s).collect()),
        policy_iteration_s: total,
        iterations: out.reports.len(),
        changed_per_iteration: out.reports.iter().map(|r| r.changed).collect(),
        value_range_per_iteration: out.reports.iter().map(|r| r.value_range).collect(),
        step_per_iteration: out.reports.iter().map(|r| r.step).collect(),
        step_over_lengthscale: out.step_scale.clone(),
        termination: out.termination,
        max_backward_error: out.reports.iter().map(|r| r.residual).fold(0.0, f64::max),
        lu_gflops: g,
        plain_lu_s: plain,
        plain_lu_gflops: pg,
        lu_efficiency: g / pg,
        assembly_over_lu: asm / lu_s,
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
    let r2 = policy.settings().truncation.powi(2);
    let mut candidates = 0usize;
    for s in states.chunks_exact(3).take(200) {
        let l = policy.lengthscales();
        candidates += policy
            .support()
            .chunks_exact(3)
            .filter(|p| {
                let dh = crate::plan::kernel::wrap_angle(s[2] - p[2]);
                ((s[0] - p[0]) / l[0]).powi(2)
                    + ((s[1] - p[1]) / l[1]).powi(2)
                    + (dh / l[2]).powi(2)
                    <= r2
            })
            .count();
    }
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
    let isa = crate::plan::simd::query_isa();
    let hist = latency(&states);
    crate::plan::simd::force_portable_query(true);
    let portable = latency(&states[..3 * (queries / 4).max(1)]);
    crate::plan::simd::force_portable_query(false);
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
    let p50_us = hist.value_at_quantile(0.5) as f64 / 1e3;
    let portable_p50_us = portable.value_at_quantile(0.5) as f64 / 1e3;
    QueryFigures {
        n: policy.len(),
        p50_us,
        p99_us: hist.value_at_quantile(0.99) as f64 / 1e3,
        mean_candidates: candidates as f64 / 200.0,
        batch_qps: answers.len() as f64 / dt,
        one_thread_qps: answers.len() as f64 / dt_one,
        isa: format!("{isa:?}"),
        portable_p50_us,
        vectorised_speedup: portable_p50_us / p50_us,
        threads: rayon::current_num_threads(),
        queries,
    }
}

/// Run the whole benchmark; queries are measured on the largest size.
pub fn run(sizes: &[usize], queries: usize) -> Result<PlanBenchReport, PlanError> {
    let mut figs = Vec::new();
    let mut last: Option<Policy> = None;
    for &n in sizes {
        let (f, p) = bench_size(n)?;
        figs.push(f);
        last = Some(p);
    }
    let query = last.as_ref().map(|p| bench_queries(p, queries));
    Ok(PlanBenchReport {
        sizes: figs,
        query,
        lengthscales: last
            .as_ref()
            .map(|p| p.lengthscales().to_vec())
            .unwrap_or_default(),
        truncation: last.as_ref().map_or(0.0, |p| p.settings().truncation),
    })
}
