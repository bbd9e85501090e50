//! Real-data benchmarks:
//! - `ingest`: TLC CSV rows per second through reading and cleaning, on a generated file
//!   (`MOVI_BENCH_ROWS`, default 1 000 000 rows; the target is ≥ 1 M rows/s);
//! - `manhattan`: routes on the Manhattan network by A* and by the contraction hierarchy
//!   (and the hierarchy's build), and the region travel-time table (needs
//!   `../shared/data/nyc` or `$MOVI_DATA`).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use movi_engine::geo::LonLatBox;
use movi_engine::grid::RegionGrid;
use movi_engine::ingest::clean::{CleaningReport, CleaningRules};
use movi_engine::ingest::osm::read_csv_network;
use movi_engine::ingest::tlc::{TripFilter, read_trips};
use movi_engine::prepared::service_grid;
use movi_engine::tables::TravelTable;
use std::hint::black_box;
use std::path::{Path, PathBuf};

fn ingest(c: &mut Criterion) {
    let rows: u64 = std::env::var("MOVI_BENCH_ROWS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("tlc_{rows}.csv"));
    if !path.exists() {
        movi_benches::tlc_gen::write_tlc_csv(&path, rows).unwrap();
    }
    let rules = CleaningRules::default();
    let mut g = c.benchmark_group("ingest");
    g.sample_size(10);
    g.throughput(Throughput::Elements(rows));
    g.bench_function(format!("tlc_csv_read_and_clean/{rows}_rows"), |b| {
        b.iter(|| {
            let filter = TripFilter::rules_only(&rules);
            let mut report = CleaningReport::default();
            black_box(read_trips(&path, 0, &filter, &mut report).unwrap().len())
        })
    });
    g.finish();
}

fn data() -> PathBuf {
    std::env::var_os("MOVI_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/nyc"))
}

fn manhattan(c: &mut Criterion) {
    let src = read_csv_network(&data().join("osm/manhattan.nodes.csv"))
        .expect("the shared Manhattan network");
    let (proj, grid) = service_grid(&LonLatBox::NYC);
    let (net, _) = src.build(&proj).unwrap();
    let p = |lon, lat| proj.to_local(lon, lat);
    let pairs = [
        (p(-74.0110, 40.7060), p(-73.9442, 40.8115)),
        (p(-73.9855, 40.7580), p(-73.9680, 40.7850)),
        (p(-73.9300, 40.8600), p(-74.0000, 40.7300)),
        (p(-73.9900, 40.7200), p(-73.9500, 40.7750)),
    ];
    let mut g = c.benchmark_group("manhattan");
    g.bench_function("astar_route_x4/6287_nodes", |b| {
        b.iter(|| {
            for (a, z) in &pairs {
                black_box(net.route_astar(*a, *z));
            }
        })
    });
    net.prepare_routing();
    g.bench_function("ch_route_x4/6287_nodes", |b| {
        b.iter(|| {
            for (a, z) in &pairs {
                black_box(net.route(*a, *z));
            }
        })
    });
    g.sample_size(10);
    g.bench_function("ch_build/6287_nodes", |b| {
        b.iter(|| black_box(src.build(&proj).unwrap().0.prepare_routing()))
    });
    let regions = RegionGrid::new(grid, 5);
    let mut has = vec![false; regions.len()];
    for n in net.graph().node_weights() {
        if let Some(c) = grid.cell_of(n.pos) {
            has[regions.region_of_cell(c) as usize] = true;
        }
    }
    let places: Vec<_> = (0..regions.len() as u32)
        .filter(|r| has[*r as usize])
        .map(|r| (r, regions.center(r)))
        .collect();
    g.bench_function(format!("region_table/{}_regions", places.len()), |b| {
        b.iter(|| black_box(TravelTable::build(&net, &places).seconds.len()))
    });
    g.finish();
}

criterion_group!(benches, ingest, manhattan);
criterion_main!(benches);
