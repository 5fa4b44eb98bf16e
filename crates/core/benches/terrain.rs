//! Criterion benchmark of terrain feature lookups (docs/design.md §2.1, issue 16's target of
//! < 1 µs p50 for all declared features at one pose) on a 4096 × 4096 map, the size of the
//! upload target. `cargo bench -p causalnav-core --bench terrain`; the median is in
//! `target/criterion/terrain_4096/*/new/estimates.json`.
use causalnav_core::terrain::{ElevationMap, MapFeature, MapGeometry};
use criterion::{criterion_group, criterion_main, Criterion};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

fn lookups(c: &mut Criterion) {
    let n = 4096u32;
    let g = MapGeometry {
        origin_x: 0.0,
        origin_y: 0.0,
        resolution: 0.1,
        cols: n,
        rows: n,
    };
    // Hills and ridges: a few superposed waves, so every feature has something to measure.
    let mut heights = Vec::with_capacity(g.nodes());
    for j in 0..n {
        for i in 0..n {
            let (x, y) = (f64::from(i) * 0.1, f64::from(j) * 0.1);
            let h = 3.0 * (x / 37.0).sin() * (y / 23.0).cos()
                + 0.4 * ((x + y) / 5.0).sin()
                + 0.05 * (x * 1.7).sin() * (y * 2.3).sin();
            heights.push(h as f32);
        }
    }
    let map = ElevationMap::new(g, heights).expect("finite heights");
    // Roughness last, so that the first six are the features without it.
    let all = MapFeature::ALL;
    let [x0, x1, y0, y1] = g.extent();
    let mut rng = StdRng::seed_from_u64(4);
    let poses: Vec<[f64; 3]> = (0..4096)
        .map(|_| {
            [
                rng.random_range(x0..x1),
                rng.random_range(y0..y1),
                rng.random_range(-3.1..3.1),
            ]
        })
        .collect();
    let mut group = c.benchmark_group("terrain_4096");
    for (label, feats) in [
        ("all_seven", &all[..]),
        ("grades_only", &all[..6]),
        ("elevation", &all[..1]),
    ] {
        let mut k = 0;
        let mut out = [0.0; 7];
        group.bench_function(label, |b| {
            b.iter(|| {
                let p = poses[k % poses.len()];
                k += 1;
                map.features_at(black_box(feats), p[0], p[1], p[2], &mut out)
                    .expect("inside the map");
                black_box(out[0])
            })
        });
    }
    group.finish();
}

criterion_group!(benches, lookups);
criterion_main!(benches);
