//! The paper's New York, whole (needs `../shared/data/nyc` or `$MOVI_DATA`):
//! - `nyc/prepare_six_months_straight`: `movi prepare` of the six shared samples without a
//!   road network (target ≤ 5 s);
//! - `nyc/day_none` and `nyc/day_rhc`: a full-density Monday of the whole service area,
//!   8000 vehicles, demand resampled ×500 (about 337 000 requests), straight-line
//!   movement, no dispatch (target ≤ 5 s) and RHC λ = 20 on the taxi zones (≤ 30 s).
//!
//! `cargo bench -p movi-benches --bench nyc`; the README's Speed table quotes the medians.

use criterion::{Criterion, criterion_group, criterion_main};
use movi_engine::config::SimConfig;
use movi_engine::ingest::clean::CleaningRules;
use movi_engine::prepared::{self, CellSpec, DateWindow, PAPER_CELL_DEG, PrepareSpec};
use movi_systems::SimulationBuilder;
use std::hint::black_box;
use std::path::{Path, PathBuf};

fn data() -> PathBuf {
    std::env::var_os("MOVI_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/nyc"))
}

fn date(m: u32, d: u32) -> chrono::NaiveDate {
    chrono::NaiveDate::from_ymd_opt(2016, m, d).expect("a 2016 date")
}

fn spec(out: &Path) -> PrepareSpec {
    PrepareSpec {
        name: "nyc-bench".into(),
        trips: (1..=6)
            .map(|m| data().join(format!("trips/yellow_tripdata_2016-{m:02}.sample.csv")))
            .collect(),
        network: None,
        cells: CellSpec::Degrees(PAPER_CELL_DEG),
        zones: data().join("zones/taxi_zones.geojson"),
        out: out.to_path_buf(),
        test: Some(DateWindow {
            from: date(6, 6),
            to: date(6, 12),
        }),
        train: Some(DateWindow {
            from: date(5, 1),
            to: date(5, 31),
        }),
        rules: CleaningRules::default(),
        seed: 1,
        region_cells: 5,
        cache: None,
        force: false,
    }
}

fn nyc(c: &mut Criterion) {
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-nyc");
    let mut g = c.benchmark_group("nyc");
    g.sample_size(10);
    g.bench_function("prepare_six_months_straight", |b| {
        b.iter(|| black_box(prepared::prepare(&spec(&out)).unwrap().requests))
    });
    for policy in ["none", "rhc"] {
        let mut config = SimConfig::default();
        config.fleet.size = 8000;
        config.demand.scale = Some(500.0);
        config.output.requests = false;
        config.dispatch.policy = policy.into();
        let mut scenario = prepared::load(&out, &config).unwrap();
        scenario.apply_demand_scale(500.0, &config).unwrap();
        g.bench_function(format!("day_{policy}"), |b| {
            b.iter(|| {
                let mut sim = SimulationBuilder::new(&config, &scenario).build().unwrap();
                sim.run(|_| {}).unwrap();
                black_box(sim.finish().unwrap().summary)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, nyc);
criterion_main!(benches);
