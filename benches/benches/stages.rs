//! Criterion benchmarks, one group per concern:
//! - `spatial`: nearest-vehicle queries of the matching index at 1k and 10k vehicles;
//! - `road`: routes across the synthetic city by A* and by the contraction hierarchy;
//! - `tick`: one whole tick of a warmed world at the default scale and at paper scale
//!   (8000 vehicles, 400 000 requests a day);
//! - `day`: a whole default day, no dispatch (the README's main command, minus I/O).

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use glam::Vec2;
use movi_benches::{scaled_config, warmed};
use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_engine::spatial::BucketIndex;
use movi_engine::synthetic::SyntheticCity;
use movi_systems::SimulationBuilder;
use std::hint::black_box;

/// A deterministic scatter of points over the synthetic city's extent.
fn scatter(n: usize, w: f32, h: f32, salt: f32) -> Vec<Vec2> {
    (0..n)
        .map(|i| {
            let i = i as f32 + salt;
            Vec2::new((i * 0.618_034).fract() * w, (i * 0.754_877_7).fract() * h)
        })
        .collect()
}

fn spatial(c: &mut Criterion) {
    let (w, h) = (3640.0, 21_560.0);
    let mut g = c.benchmark_group("spatial");
    for n in [1_000usize, 10_000] {
        let mut idx = BucketIndex::new(Vec2::ZERO, Vec2::new(w, h), 500.0);
        for (i, p) in scatter(n, w, h, 0.5).into_iter().enumerate() {
            idx.insert(i as u32, p);
        }
        let queries = scatter(1_000, w, h, 0.25);
        g.bench_function(format!("nearest_within_5km_x1000/{n}_vehicles"), |b| {
            b.iter(|| {
                for q in &queries {
                    black_box(idx.nearest_within(*q, 5_000.0));
                }
            })
        });
    }
    g.finish();
}

fn road(c: &mut Criterion) {
    let city = SyntheticCity::new(&SimConfig::default().synthetic);
    let (net, _) = city.road_network().unwrap();
    let pairs: Vec<(Vec2, Vec2)> = scatter(200, city.width_m, city.height_m, 0.1)
        .into_iter()
        .zip(scatter(200, city.width_m, city.height_m, 0.7))
        .collect();
    let mut g = c.benchmark_group("road");
    g.bench_function("astar_route_x200/synthetic_2170_nodes", |b| {
        b.iter(|| {
            for (a, z) in &pairs {
                black_box(net.route_astar(*a, *z));
            }
        })
    });
    net.prepare_routing();
    g.bench_function("ch_route_x200/synthetic_2170_nodes", |b| {
        b.iter(|| {
            for (a, z) in &pairs {
                black_box(net.route(*a, *z));
            }
        })
    });
    g.finish();
}

fn tick(c: &mut Criterion) {
    let mut g = c.benchmark_group("tick");
    g.sample_size(20);
    for (name, fleet, requests) in [
        ("default_800", 800, 40_000.0),
        ("paper_8000", 8_000, 400_000.0),
    ] {
        let config = scaled_config(fleet, requests, 240);
        let scenario = Scenario::synthetic(&config).unwrap();
        g.bench_function(name, |b| {
            b.iter_batched(
                || warmed(&config, &scenario, 60),
                |mut sim| {
                    for _ in 0..10 {
                        sim.step().unwrap();
                    }
                    sim
                },
                BatchSize::LargeInput,
            )
        });
    }
    g.finish();
}

fn day(c: &mut Criterion) {
    let config = SimConfig::default();
    let scenario = Scenario::synthetic(&config).unwrap();
    let mut g = c.benchmark_group("day");
    g.sample_size(10);
    g.bench_function("default_no_dispatch", |b| {
        b.iter(|| {
            let mut sim = SimulationBuilder::new(&config, &scenario).build().unwrap();
            sim.run(|_| {}).unwrap();
            black_box(sim.finish().unwrap().summary)
        })
    });
    g.bench_function("synthetic_scenario_build", |b| {
        b.iter(|| black_box(Scenario::synthetic(&config).unwrap().trips.len()))
    });
    g.finish();
}

criterion_group!(benches, spatial, road, tick, day);
criterion_main!(benches);
