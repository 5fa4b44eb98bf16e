#![allow(clippy::needless_range_loop)]
//! Criterion benchmarks of the planner (DESIGN §7): assembly + LU via a full policy iteration at
//! N = 1024, a plain faer LU beside it, and `action()` at N = 4096 with 25 actions.
use causalnav::bench::plan::{bench_size, plain_lu_seconds, query_states, synthetic_problem};
use causalnav::plan::PolicyIteration;
use criterion::{criterion_group, criterion_main, Criterion};
use std::sync::atomic::AtomicBool;

fn planning(c: &mut Criterion) {
    let mut g = c.benchmark_group("plan");
    g.sample_size(10);
    let (problem, settings) = synthetic_problem(1024).expect("synthetic problem");
    let settings = settings.validate().expect("valid settings");
    g.bench_function("policy_iteration_n1024", |b| {
        b.iter(|| {
            PolicyIteration::run(&problem, &settings, &mut |_| {}, &AtomicBool::new(false))
                .expect("plan")
        })
    });
    g.bench_function("plain_faer_lu_n1024", |b| {
        b.iter(|| plain_lu_seconds(1024, 1))
    });
    g.finish();
}

fn queries(c: &mut Criterion) {
    let (_, policy) = bench_size(4096).expect("plan at 4096");
    let states = query_states(4096, 3);
    let mut k = 0;
    c.bench_function("action_n4096_a25", |b| {
        b.iter(|| {
            k = (k + 1) % 4096;
            policy
                .action(&states[k * 3..k * 3 + 3], &[])
                .expect("query")
        })
    });
    c.bench_function("actions_batch_4096_n4096_a25", |b| {
        b.iter(|| policy.actions_batch(&states, &[]))
    });
}

criterion_group!(benches, planning, queries);
criterion_main!(benches);
