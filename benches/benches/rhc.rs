//! The RHC linear program at the paper's scale: 226 regions, 24 neighbours each, T = 1,
//! 2, 3 (plans over T + 1 slots), build + solve with microlp. Target: under 1.5 s at T = 3.

use criterion::{Criterion, criterion_group, criterion_main};
use movi_systems::policies::rhc::RhcInstance;
use std::hint::black_box;

/// A deterministic city of 226 regions on a jittered 15 × 15 (+1) lattice, 1.5 km apart;
/// travel at 20 km/h; busy-hour supply and demand; trips to the 10 nearest regions.
pub fn paper_instance(horizon: usize) -> RhcInstance {
    let m = 226;
    let mut x: u64 = 42;
    let mut rnd = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x % 10_000) as f64 / 10_000.0
    };
    let pos: Vec<(f64, f64)> = (0..m)
        .map(|i| {
            (
                (i % 15) as f64 * 1.5 + rnd() * 0.5,
                (i / 15) as f64 * 1.5 + rnd() * 0.5,
            )
        })
        .collect();
    let mut tau = vec![0.0; m * m];
    for i in 0..m {
        for j in 0..m {
            let d = ((pos[i].0 - pos[j].0).powi(2) + (pos[i].1 - pos[j].1).powi(2)).sqrt();
            tau[i * m + j] = d / 20.0 * 60.0;
        }
    }
    let nearest = |i: usize, k: usize| {
        let mut js: Vec<usize> = (0..m).filter(|&j| j != i).collect();
        js.sort_by(|&a, &b| tau[i * m + a].total_cmp(&tau[i * m + b]));
        js.truncate(k);
        js
    };
    let neighbours: Vec<Vec<usize>> = (0..m)
        .map(|i| {
            nearest(i, 24)
                .into_iter()
                .filter(|&j| tau[i * m + j] <= 15.0)
                .collect()
        })
        .collect();
    let slots = horizon + 1;
    let x0: Vec<f64> = (0..m).map(|_| (rnd() * 60.0).floor()).collect();
    let demand: Vec<Vec<f64>> = (0..slots)
        .map(|_| (0..m).map(|_| rnd() * 40.0).collect())
        .collect();
    let arrivals: Vec<Vec<f64>> = (0..slots)
        .map(|_| (0..m).map(|_| (rnd() * 20.0).floor()).collect())
        .collect();
    let shares: Vec<Vec<Vec<(usize, f64)>>> = (0..slots)
        .map(|_| {
            (0..m)
                .map(|j| nearest(j, 10).into_iter().map(|i| (i, 0.1)).collect())
                .collect()
        })
        .collect();
    RhcInstance {
        x0,
        arrivals,
        demand,
        tau_min: tau,
        neighbours,
        shares,
        slot_min: 15.0,
        lambda: 20.0,
        gamma: 0.9,
    }
}

fn lp(c: &mut Criterion) {
    let mut g = c.benchmark_group("rhc_lp");
    g.sample_size(10);
    for t in [1usize, 2, 3] {
        let inst = paper_instance(t);
        let size = inst.solve(None).expect("the bench instance solves").size;
        g.bench_function(
            format!("226_regions_T{t}/{}_vars_{}_cons", size.0, size.1),
            |b| b.iter(|| black_box(inst.solve(None).unwrap().objective)),
        );
    }
    g.finish();
}

criterion_group!(benches, lp);
criterion_main!(benches);
