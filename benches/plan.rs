//! Criterion benchmarks of the planner (docs/design.md §7): a whole chain plan and a whole
//! collocation plan of the benchmark problem at N = 1024, a plain faer LU beside them, and
//! `action()` of both at N = 4096 with 25 actions.
use causalnav_core::bench::plan::{bench_plan, benchmark_problem, plain_lu_seconds, query_states};
use causalnav_core::plan::{ChainSolver, Evaluation, PolicyIteration, SupportLayout};
use causalnav_core::CancelFlag;
use criterion::{criterion_group, criterion_main, Criterion};

fn planning(c: &mut Criterion) {
    let mut g = c.benchmark_group("plan");
    g.sample_size(10);
    for evaluation in [Evaluation::Chain, Evaluation::Collocation] {
        let (problem, settings) =
            benchmark_problem(1024, SupportLayout::Grid, evaluation, 0.9).expect("problem");
        let settings = settings.validate().expect("valid settings");
        g.bench_function(format!("{evaluation:?}_policy_iteration_n1024"), |b| {
            b.iter(|| {
                PolicyIteration::run(&problem, &settings, &mut |_| {}, CancelFlag::never())
                    .expect("plan")
            })
        });
    }
    g.bench_function("plain_faer_lu_n1024", |b| {
        b.iter(|| plain_lu_seconds(1024, 1))
    });
    g.finish();
}

fn queries(c: &mut Criterion) {
    let states = query_states(4096, 3);
    for evaluation in [Evaluation::Chain, Evaluation::Collocation] {
        let (_, policy) = bench_plan(
            4096,
            SupportLayout::Grid,
            evaluation,
            0.9,
            ChainSolver::default(),
        )
        .expect("plan at 4096");
        let mut k = 0;
        c.bench_function(&format!("{evaluation:?}_action_n4096_a25"), |b| {
            b.iter(|| {
                k = (k + 1) % 4096;
                policy
                    .action(&states[k * 3..k * 3 + 3], &[])
                    .expect("query")
            })
        });
        c.bench_function(
            &format!("{evaluation:?}_actions_batch_4096_n4096_a25"),
            |b| b.iter(|| policy.actions_batch(&states, &[])),
        );
    }
}

criterion_group!(benches, planning, queries);
criterion_main!(benches);
