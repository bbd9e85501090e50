//! The full-density resampler against the one real dense slice in the shared data.
//!
//! `yellow_tripdata_2016-06.head998.csv` holds 998 real trips of Thursday June 9, 2016,
//! 21:05–21:13: not all of that time's trips, but where they start and end is the real city
//! at that hour. The requests `--demand-scale 500` makes for those minutes (pooled over
//! seeds) should look like it: pickup and drop-off shares per taxi zone (total-variation
//! distance, Spearman rank correlation) and the straight-line trip-length distribution
//! (Kolmogorov–Smirnov distance), measured against the slice's own noise floor (one half
//! of it against the other). This test asserts that the `pooled` resampler is closer than
//! the earlier `hour_of_week` one, and prints the table the README quotes
//! (`cargo test --release --test resample -- --nocapture`).

mod common;

use common::{data, temp_dir};
use glam::Vec2;
use movi_engine::config::{Resampler, SimConfig};
use movi_engine::ingest::clean::{CleaningReport, CleaningRules};
use movi_engine::ingest::tlc::{TripFilter, read_trips};
use movi_engine::prepared::{self, CellSpec, DateWindow, PAPER_CELL_DEG, PrepareSpec};
use movi_engine::scenario::Scenario;
use std::collections::BTreeMap;
use std::path::PathBuf;

fn sample(month: u32) -> PathBuf {
    data().join(format!("trips/yellow_tripdata_2016-{month:02}.sample.csv"))
}

fn day(s: &str) -> chrono::NaiveDate {
    chrono::NaiveDate::parse_from_str(s, "%Y-%m-%d").unwrap()
}

/// One trip's ends as zones, and its straight-line length.
struct End {
    pickup: u32,
    dropoff: u32,
    length_m: f32,
}

fn zone_of(s: &Scenario, p: Vec2) -> u32 {
    let zones = s.zones.as_ref().expect("prepared scenarios have zones");
    s.grid.cell_of(p).map_or(0, |c| zones.cell_zone[c as usize])
}

fn shares(ends: &[End], pick: impl Fn(&End) -> u32) -> BTreeMap<u32, f64> {
    let mut m = BTreeMap::new();
    for e in ends {
        *m.entry(pick(e)).or_insert(0.0) += 1.0 / ends.len() as f64;
    }
    m
}

fn tvd(a: &BTreeMap<u32, f64>, b: &BTreeMap<u32, f64>) -> f64 {
    let keys: std::collections::BTreeSet<u32> = a.keys().chain(b.keys()).copied().collect();
    0.5 * keys
        .iter()
        .map(|k| (a.get(k).unwrap_or(&0.0) - b.get(k).unwrap_or(&0.0)).abs())
        .sum::<f64>()
}

fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        for &k in &idx[i..=j] {
            r[k] = (i + j) as f64 / 2.0;
        }
        i = j + 1;
    }
    r
}

/// Spearman correlation of the shares over the zones either side has.
fn spearman(a: &BTreeMap<u32, f64>, b: &BTreeMap<u32, f64>) -> f64 {
    let keys: Vec<u32> = a
        .keys()
        .chain(b.keys())
        .copied()
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let x = ranks(
        &keys
            .iter()
            .map(|k| *a.get(k).unwrap_or(&0.0))
            .collect::<Vec<_>>(),
    );
    let y = ranks(
        &keys
            .iter()
            .map(|k| *b.get(k).unwrap_or(&0.0))
            .collect::<Vec<_>>(),
    );
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let cov: f64 = x.iter().zip(&y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f64 = y.iter().map(|b| (b - my).powi(2)).sum();
    cov / (vx * vy).sqrt()
}

/// Kolmogorov–Smirnov distance of two samples.
fn ks(a: &[f32], b: &[f32]) -> f64 {
    let (mut a, mut b) = (a.to_vec(), b.to_vec());
    a.sort_by(f32::total_cmp);
    b.sort_by(f32::total_cmp);
    let (mut i, mut j, mut d) = (0, 0, 0.0f64);
    while i < a.len() && j < b.len() {
        if a[i] <= b[j] {
            i += 1;
        } else {
            j += 1;
        }
        d = d.max((i as f64 / a.len() as f64 - j as f64 / b.len() as f64).abs());
    }
    d
}

#[derive(Debug)]
struct Closeness {
    pickup_tvd: f64,
    dropoff_tvd: f64,
    pickup_rho: f64,
    dropoff_rho: f64,
    length_ks: f64,
    trips: usize,
}

fn compare(real: &[End], model: &[End]) -> Closeness {
    let (rp, rd) = (shares(real, |e| e.pickup), shares(real, |e| e.dropoff));
    let (mp, md) = (shares(model, |e| e.pickup), shares(model, |e| e.dropoff));
    let lengths = |v: &[End]| v.iter().map(|e| e.length_m).collect::<Vec<_>>();
    Closeness {
        pickup_tvd: tvd(&rp, &mp),
        dropoff_tvd: tvd(&rd, &md),
        pickup_rho: spearman(&rp, &mp),
        dropoff_rho: spearman(&rd, &md),
        length_ks: ks(&lengths(real), &lengths(model)),
        trips: model.len(),
    }
}

#[test]
fn the_pooled_resampler_is_closer_to_the_real_dense_slice_than_the_hour_of_week_one() {
    let dir = temp_dir("resample_vs_dense_slice");
    let out = dir.join("nyc");
    prepared::prepare(&PrepareSpec {
        name: "nyc".into(),
        trips: (1..=6).map(sample).collect(),
        network: None,
        cells: CellSpec::Degrees(PAPER_CELL_DEG),
        zones: data().join("zones/taxi_zones.geojson"),
        out: out.clone(),
        test: Some(DateWindow {
            from: day("2016-06-06"),
            to: day("2016-06-12"),
        }),
        train: Some(DateWindow {
            from: day("2016-05-01"),
            to: day("2016-05-31"),
        }),
        rules: CleaningRules::default(),
        seed: 1,
        region_cells: 5,
        cache: None,
        force: false,
    })
    .unwrap();

    // The real slice, cleaned by the same rules.
    let rules = CleaningRules::default();
    let mut rep = CleaningReport::default();
    let slice = read_trips(
        &data().join("trips/yellow_tripdata_2016-06.head998.csv"),
        0,
        &TripFilter::rules_only(&rules),
        &mut rep,
    )
    .unwrap();
    let mut c = SimConfig::default();
    c.sim.start = "2016-06-09T21:00:00".into();
    c.sim.duration_min = 15;
    let base = prepared::load(&out, &c).unwrap();
    let proj = base.projection;
    let real: Vec<End> = slice
        .iter()
        .map(|t| {
            let (o, d) = (
                proj.to_local(t.o_lon, t.o_lat),
                proj.to_local(t.d_lon, t.d_lat),
            );
            End {
                pickup: zone_of(&base, o),
                dropoff: zone_of(&base, d),
                length_m: o.distance(d),
            }
        })
        .collect();
    assert!(real.len() > 900, "{} clean rows", real.len());
    // The slice's own noise: alternate rows against each other.
    let (even, odd): (Vec<_>, Vec<_>) = real.iter().enumerate().partition(|(i, _)| i % 2 == 0);
    let half = |v: Vec<(usize, &End)>| {
        v.into_iter()
            .map(|(_, e)| End {
                pickup: e.pickup,
                dropoff: e.dropoff,
                length_m: e.length_m,
            })
            .collect::<Vec<_>>()
    };
    let floor = compare(&half(even), &half(odd));

    // Resampled requests of the slice's minutes (21:05-21:14), pooled over seeds.
    let resampled = |resampler: Resampler, kernel_m: f32| -> Vec<End> {
        let mut ends = Vec::new();
        for seed in 1..=12 {
            let mut c = c.clone();
            c.seed = seed;
            c.demand.resampler = resampler;
            c.demand.kernel_m = kernel_m;
            let mut s = base.clone();
            s.apply_demand_scale(500.0, &c).unwrap();
            for t in s.trips.iter().filter(|t| (300..840).contains(&t.request_s)) {
                ends.push(End {
                    pickup: zone_of(&s, t.origin),
                    dropoff: zone_of(&s, t.dest),
                    length_m: t.origin.distance(t.dest),
                });
            }
        }
        ends
    };
    let old = compare(&real, &resampled(Resampler::HourOfWeek, 0.0));
    let mut rows = vec![(
        "real, one half vs the other (noise floor)".to_string(),
        floor,
    )];
    rows.push(("hour_of_week (earlier resampler)".into(), old));
    for sigma in [0.0f32, 150.0, 300.0, 600.0] {
        rows.push((
            format!("pooled, kernel {sigma} m"),
            compare(&real, &resampled(Resampler::Pooled, sigma)),
        ));
    }
    println!(
        "| resampler | pickup-zone TVD | drop-off-zone TVD | pickup rank corr. | drop-off rank corr. | trip-length KS | trips |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, r) in &rows {
        println!(
            "| {name} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} |",
            r.pickup_tvd, r.dropoff_tvd, r.pickup_rho, r.dropoff_rho, r.length_ks, r.trips
        );
    }
    let old = &rows[1].1;
    let new = &rows
        .iter()
        .find(|r| r.0 == "pooled, kernel 150 m")
        .expect("the default kernel was measured")
        .1;
    assert!(
        new.pickup_tvd < old.pickup_tvd && new.dropoff_tvd < old.dropoff_tvd,
        "pooled {new:?} vs hour_of_week {old:?}"
    );
    assert!(
        new.pickup_rho > old.pickup_rho && new.dropoff_rho > old.dropoff_rho,
        "pooled {new:?} vs hour_of_week {old:?}"
    );
}
