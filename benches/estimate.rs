#![allow(clippy::needless_range_loop)]
//! Criterion benchmark of full moment fields per estimator (issue 2). A quarter of the
//! reference scale so that `cargo bench` stays minutes long; `causalnav bench estimate` runs
//! the full 200k × 4096 × 25 scale once and prints JSON.
use causalnav_core::estimate::synthetic::SyntheticSpec;
use causalnav_core::estimate::{EstimatorKind, EstimatorSettings, MomentEstimator};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use std::sync::Arc;

fn fields(c: &mut Criterion) {
    let spec = SyntheticSpec {
        transitions: 50_000,
        ..SyntheticSpec::reference(7)
    };
    let synth = spec
        .generate()
        .expect("synthetic data is valid by construction");
    let points = synth.model.query_points(1024, 1.0, 11);
    let data = Arc::new(synth.dataset);
    let mut group = c.benchmark_group("estimate_field_50k_1024x25");
    group.sample_size(10);
    group.throughput(Throughput::Elements(1024 * 25));
    for kind in [
        EstimatorKind::Regression,
        EstimatorKind::Ipw,
        EstimatorKind::Dr,
    ] {
        let settings = EstimatorSettings {
            estimator: kind,
            ..EstimatorSettings::default()
        }
        .validate(&data.schema)
        .expect("default settings fit the synthetic schema");
        let est = MomentEstimator::new(Arc::clone(&data), settings).expect("estimator builds");
        group.bench_function(format!("{kind:?}"), |b| {
            b.iter(|| black_box(est.field(black_box(&points)).expect("field")))
        });
    }
    group.finish();
    c.bench_function("estimator_build_50k", |b| {
        b.iter(|| {
            let s = EstimatorSettings::default()
                .validate(&data.schema)
                .expect("valid");
            black_box(MomentEstimator::new(Arc::clone(&data), s).expect("builds"))
        })
    });
}

criterion_group!(benches, fields);
criterion_main!(benches);
