#![allow(clippy::needless_range_loop)]
//! The spatial index against brute force: kNN and ε-balls with periodic coordinates (§3.2).
use causalnav_core::estimate::wrapped_dist2;
use causalnav_core::estimate::{QueryScratch, SpatialIndex};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn brute_knn(coords: &[f64], dims: usize, period: &[f64], q: &[f64], k: usize) -> Vec<(f64, u32)> {
    let mut all: Vec<(f64, u32)> = coords
        .chunks_exact(dims)
        .enumerate()
        .map(|(i, p)| (wrapped_dist2(q, p, period), i as u32))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    all.truncate(k);
    all
}

/// Points uniform in a box; periodic coordinates in (−P/2, P/2].
fn cloud(n: usize, period: &[f64], rng: &mut StdRng) -> Vec<f64> {
    let mut c = Vec::with_capacity(n * period.len());
    for _ in 0..n {
        for &p in period {
            let half = if p.is_finite() { 0.5 * p } else { 2.0 };
            c.push(half * (2.0 * rng.random::<f64>() - 1.0));
        }
    }
    c
}

fn check_against_brute_force(period: Vec<f64>, n: usize, k: usize, seed: u64) {
    let dims = period.len();
    let mut rng = StdRng::seed_from_u64(seed);
    let coords = cloud(n, &period, &mut rng);
    let index = SpatialIndex::build(coords.clone(), dims, period.clone()).unwrap();
    let mut scratch = QueryScratch::default();
    let mut out = Vec::new();
    let mut wrapped_answers = 0;
    for _ in 0..300 {
        let q = cloud(1, &period, &mut rng);
        index.knn(&q, k, &mut scratch, &mut out);
        let brute = brute_knn(&coords, dims, &period, &q, k);
        assert_eq!(out.len(), brute.len());
        for (got, want) in out.iter().zip(&brute) {
            // Same distances in order; items equal unless two distances tie.
            assert!(
                (got.dist2 - want.0).abs() < 1e-12,
                "{} vs {}",
                got.dist2,
                want.0
            );
        }
        let mut got_items: Vec<u32> = out.iter().map(|n| n.item).collect();
        let mut want_items: Vec<u32> = brute.iter().map(|b| b.1).collect();
        got_items.sort_unstable();
        want_items.sort_unstable();
        assert_eq!(got_items, want_items);
        // Count answers that needed the wrap, so the test is known to exercise it.
        let plain = out.iter().any(|nb| {
            let p = index.point(nb.item);
            let e: f64 = q.iter().zip(p).map(|(a, b)| (a - b) * (a - b)).sum();
            e > nb.dist2 + 1e-12
        });
        wrapped_answers += usize::from(plain);

        // ε-ball with the k-th distance as radius: the same set.
        let r2 = brute.last().unwrap().0;
        let mut ball = Vec::new();
        index.within(&q, r2, &mut scratch, |i| ball.push(i));
        ball.sort_unstable();
        let want_ball: Vec<u32> = {
            let mut v: Vec<u32> = coords
                .chunks_exact(dims)
                .enumerate()
                .filter(|(_, p)| wrapped_dist2(&q, p, &period) <= r2)
                .map(|(i, _)| i as u32)
                .collect();
            v.sort_unstable();
            v
        };
        assert_eq!(ball, want_ball);
    }
    if period.iter().any(|p| p.is_finite()) {
        assert!(
            wrapped_answers > 10,
            "only {wrapped_answers} queries crossed a wrap"
        );
    }
}

#[test]
fn knn_matches_brute_force_in_plain_space() {
    check_against_brute_force(vec![f64::INFINITY; 3], 3000, 64, 1);
}

#[test]
fn knn_matches_brute_force_with_one_angle() {
    // Like (x, y, heading, friction) with heading scaled by its std (period ≈ 3.5 units).
    let p = 2.0 * std::f64::consts::PI / 1.8;
    check_against_brute_force(
        vec![f64::INFINITY, f64::INFINITY, p, f64::INFINITY],
        4000,
        64,
        2,
    );
}

#[test]
fn knn_matches_brute_force_with_two_angles_and_small_periods() {
    check_against_brute_force(vec![1.0, f64::INFINITY, 1.5], 2000, 40, 3);
}

#[test]
fn knn_with_k_at_least_n_returns_every_point_once() {
    let period = vec![2.0, f64::INFINITY];
    let mut rng = StdRng::seed_from_u64(4);
    let coords = cloud(50, &period, &mut rng);
    let index = SpatialIndex::build(coords.clone(), 2, period.clone()).unwrap();
    let mut out = Vec::new();
    index.knn(&[0.9, 0.0], 80, &mut QueryScratch::default(), &mut out);
    assert_eq!(out.len(), 50);
    let brute = brute_knn(&coords, 2, &period, &[0.9, 0.0], 80);
    for (g, w) in out.iter().zip(&brute) {
        assert!((g.dist2 - w.0).abs() < 1e-12);
    }
}

#[test]
fn all_eight_dimension_counts_build_and_query() {
    for dims in 1..=8 {
        check_against_brute_force(vec![f64::INFINITY; dims], 500, 10, 10 + dims as u64);
    }
    assert!(SpatialIndex::build(vec![0.0; 9], 9, vec![f64::INFINITY; 9]).is_err());
    assert!(SpatialIndex::build(Vec::new(), 2, vec![f64::INFINITY; 2]).is_err());
}
