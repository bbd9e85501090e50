//! The learned models' inference costs: the ETA perceptron per leg at a batch of 1000, the
//! demand CNN over a whole city grid (Manhattan's 169 × 223 and the paper's 212 × 219),
//! and the Q-network — one pass over a whole padded region map (the paper's 43 × 44) and
//! one 23 × 23 window (a decision after a move), through candle and through `WindowNet`,
//! and the exact DQN's patches of the whole-map output.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use movi_models::demand_cnn::{DemandSeries, DemandTraining};
use movi_models::eta::{EtaSample, EtaTraining};
use movi_models::qnet::{Config, QModel};
use std::hint::black_box;

fn eta(c: &mut Criterion) {
    let samples: Vec<EtaSample> = (0..2000)
        .map(|i| {
            let km = 0.5 + (i % 97) as f32 / 10.0;
            EtaSample {
                features: [0.0, 1.0, 0.5, 0.8, 40.75, -73.98, 40.76, -73.97, km],
                minutes: 2.0 + 3.0 * km,
            }
        })
        .collect();
    let mut t = EtaTraining::default();
    t.fit.epochs = 1;
    let (model, _) = movi_models::eta::train(&samples, &t, "bench", &mut |_| {}).unwrap();
    let rows: Vec<[f32; 9]> = samples[..1000].iter().map(|s| s.features).collect();
    let mut g = c.benchmark_group("eta");
    g.throughput(Throughput::Elements(1000));
    g.bench_function("predict_batch_1000_legs", |b| {
        b.iter(|| model.predict_minutes(black_box(&rows)).unwrap())
    });
    g.finish();
}

fn demand(c: &mut Criterion) {
    let mut g = c.benchmark_group("demand_cnn");
    g.sample_size(10);
    for (rows, cols) in [(169usize, 223usize), (212, 219)] {
        let cells = rows * cols;
        let maps: Vec<Vec<f32>> = (0..10)
            .map(|k| (0..cells).map(|i| ((i * 7 + k) % 5) as f32 * 0.2).collect())
            .collect();
        let series = DemandSeries {
            rows,
            cols,
            maps: maps.clone(),
            calendar: vec![[0.0, 1.0, 0.0, 1.0]; 10],
            slot_of_week: (0..10).collect(),
        };
        let mut t = DemandTraining::default();
        t.fit.epochs = 1;
        let (model, _) = movi_models::demand_cnn::train(&series, &t, "bench", &mut |_| {}).unwrap();
        g.bench_with_input(
            BenchmarkId::new("forward_full_grid", format!("{rows}x{cols}")),
            &(),
            |b, _| {
                b.iter(|| {
                    model
                        .predict(&maps[1], &maps[0], [0.0, 1.0, 0.0, 1.0])
                        .unwrap()
                })
            },
        );
    }
    g.finish();
}

fn qnet(c: &mut Criterion) {
    let model = QModel::new(&Config::default(), 1, "bench").unwrap();
    let mut g = c.benchmark_group("q_network");
    // The paper's 43 × 44 regions, padded by 11 each side.
    let (h, w) = (43 + 22, 44 + 22);
    let canvas: Vec<f32> = (0..15 * h * w).map(|i| (i % 13) as f32 * 0.1).collect();
    g.bench_function("whole_map_43x44", |b| {
        b.iter(|| model.main_map(black_box(&canvas), h, w).unwrap())
    });
    let main = vec![0.3f32; movi_models::dqn::MAIN_LEN];
    let aux = vec![0.1f32; movi_models::dqn::AUX_LEN];
    g.bench_function("one_window", |b| {
        b.iter(|| model.q_values(black_box(&main), black_box(&aux)).unwrap())
    });
    let window = movi_models::qnet::WindowNet::new(&model.net).unwrap();
    g.bench_function("one_window_plain_loops", |b| {
        b.iter(|| window.main_q(black_box(&main)))
    });
    // The exact DQN's passes after a move (`systems::policies::dqn::exact`) on the
    // synthetic city's 29 × 6 regions: every target region at once, and the 15 × 6 a
    // decision reads, through the blocked loops; the first, with error bounds, once a tick.
    let (sh, sw) = (29 + 22, 6 + 22);
    let small: Vec<f32> = (0..15 * sh * sw).map(|i| (i % 13) as f32 * 0.1).collect();
    g.bench_function("patch_29x6_targets", |b| {
        b.iter(|| window.patch(black_box(&small), (sh, sw), (7, 36), (7, 13)))
    });
    g.bench_function("patch_15x6_targets", |b| {
        b.iter(|| window.patch(black_box(&small), (sh, sw), (14, 29), (7, 13)))
    });
    let mut buffers = movi_models::qwindow::PassBuffers::default();
    // Narrow passes, the most common: a decision's few contenders.
    for (rows, cols) in [(2usize, 2usize), (5, 3), (8, 6)] {
        g.bench_function(format!("patch_{rows}x{cols}_targets_reused_buffers"), |b| {
            b.iter(|| {
                window
                    .patch_with(
                        black_box(&small),
                        (sh, sw),
                        (14, 14 + rows),
                        (7, 7 + cols),
                        &mut buffers,
                    )
                    .len()
            })
        });
    }
    g.bench_function("patch_15x6_targets_reused_buffers", |b| {
        b.iter(|| {
            window
                .patch_with(black_box(&small), (sh, sw), (14, 29), (7, 13), &mut buffers)
                .len()
        })
    });
    g.bench_function("patch_29x6_targets_bounded", |b| {
        b.iter(|| window.patch_bounded(black_box(&small), (sh, sw), (7, 36), (7, 13)))
    });
    g.finish();
}

criterion_group!(benches, eta, demand, qnet);
criterion_main!(benches);
