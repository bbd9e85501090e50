//! The trace tables: `positions.parquet` (`output.positions_every_s`, optionally only
//! `output.positions_vehicles`), `dispatches.parquet` (`output.dispatches`) and
//! `forecast.parquet` (`output.forecast`): row counts, valid states and coordinates, agreement with the summary, the manifest listing
//! them (so stale-output checks cover them), byte-identical reruns, and bad settings.

mod common;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, Int64Type, UInt32Type};
use common::*;
use movi_engine::config::SimConfig;
use movi_engine::config::VehicleStateKind;
use movi_engine::manifest::file_sha256;
use movi_engine::scenario::Scenario;
use movi_systems::{BuildInfo, RunReport, SimulationBuilder, run_to_dir};
use std::collections::BTreeMap;
use std::collections::BTreeSet;
use std::path::Path;

/// A two-hour morning of the synthetic city (07:00-09:00, 30 min warm-up).
fn morning(policy: &str) -> SimConfig {
    let mut c = SimConfig::default();
    c.sim.start = "2016-06-07T07:00:00".into();
    c.sim.duration_min = 120;
    c.dispatch.policy = policy.into();
    c
}

fn run(name: &str, c: &SimConfig) -> (std::path::PathBuf, RunReport) {
    let dir = temp_dir(name);
    let scenario = Scenario::synthetic(c).unwrap();
    let report = run_to_dir(c, &scenario, &dir, &BuildInfo::default(), |_| {}).unwrap();
    (dir, report)
}

fn rows(path: &Path) -> usize {
    read_parquet(path).iter().map(|b| b.num_rows()).sum()
}

fn listed(report: &RunReport, file: &str) -> Option<u64> {
    report
        .manifest
        .outputs
        .iter()
        .find(|o| o.file == file)
        .map(|o| o.rows)
}

#[test]
fn positions_every_n_seconds_for_every_vehicle_and_listed_in_the_manifest() {
    let mut c = morning("none");
    c.output.positions_every_s = 300;
    let (dir, report) = run("trace_positions", &c);
    let path = dir.join("positions.parquet");
    let fleet = c.fleet.size as usize;
    let expected = fleet * (120 * 60 / 300);
    assert_eq!(rows(&path), expected, "vehicles × ticks / N");
    assert_eq!(listed(&report, "positions.parquet"), Some(expected as u64));
    assert!(
        listed(&report, "dispatches.parquet").is_none(),
        "off by default"
    );
    let states: BTreeSet<&str> = ["idle", "dispatched", "en_route", "occupied"].into();
    let mut times = BTreeSet::new();
    let mut occupied = 0;
    for b in read_parquet(&path) {
        let t = b
            .column_by_name("time_s")
            .unwrap()
            .as_primitive::<Int64Type>();
        let v = b
            .column_by_name("vehicle_id")
            .unwrap()
            .as_primitive::<UInt32Type>();
        let lon = b
            .column_by_name("lon")
            .unwrap()
            .as_primitive::<Float64Type>();
        let lat = b
            .column_by_name("lat")
            .unwrap()
            .as_primitive::<Float64Type>();
        let s = b.column_by_name("state").unwrap().as_string::<i32>();
        for i in 0..b.num_rows() {
            assert_eq!(t.value(i) % 300, 0);
            assert!((v.value(i) as usize) < fleet);
            assert!(states.contains(s.value(i)), "state {}", s.value(i));
            occupied += (s.value(i) == "occupied") as usize;
            // The synthetic city lies north-east of its corner at (-74.02, 40.70).
            assert!((-74.03..-73.9).contains(&lon.value(i)), "{}", lon.value(i));
            assert!((40.69..40.95).contains(&lat.value(i)), "{}", lat.value(i));
            times.insert(t.value(i));
        }
    }
    assert_eq!(times.len(), 24);
    assert_eq!(*times.iter().next().unwrap(), 300);
    assert_eq!(*times.iter().last().unwrap(), 7200);
    assert!(occupied > 0, "a morning keeps some vehicles busy");
}

#[test]
fn positions_of_listed_vehicles_only() {
    let mut c = morning("none");
    c.sim.duration_min = 60;
    c.output.positions_every_s = 60;
    c.output.positions_vehicles = vec![7, 3];
    let (dir, _) = run("trace_positions_some", &c);
    let batches = read_parquet(&dir.join("positions.parquet"));
    let ids: Vec<u32> = batches
        .iter()
        .flat_map(|b| {
            let v = b
                .column_by_name("vehicle_id")
                .unwrap()
                .as_primitive::<UInt32Type>();
            v.values().to_vec()
        })
        .collect();
    assert_eq!(ids.len(), 2 * 60);
    assert_eq!(
        &ids[..4],
        &[3, 7, 3, 7],
        "vehicles in id order at each sample"
    );
}

#[test]
fn dispatch_rows_match_the_summary_and_reruns_are_byte_identical() {
    let mut c = morning("rhc");
    c.output.dispatches = true;
    c.output.positions_every_s = 600;
    let (dir, report) = run("trace_dispatch_a", &c);
    let path = dir.join("dispatches.parquet");
    let summary = &report.outcome.summary;
    assert!(summary.dispatches > 0, "RHC dispatches on a morning");
    assert_eq!(rows(&path) as u64, summary.dispatches);
    assert_eq!(
        listed(&report, "dispatches.parquet"),
        Some(summary.dispatches)
    );
    let mut per_vehicle = vec![0u64; c.fleet.size as usize];
    for b in read_parquet(&path) {
        let t = b
            .column_by_name("time_s")
            .unwrap()
            .as_primitive::<Int64Type>();
        let v = b
            .column_by_name("vehicle_id")
            .unwrap()
            .as_primitive::<UInt32Type>();
        let p = b.column_by_name("policy").unwrap().as_string::<i32>();
        for i in 0..b.num_rows() {
            assert!(t.value(i) >= 30 * 60, "no dispatch in the warm-up");
            assert_eq!(p.value(i), "rhc");
            per_vehicle[v.value(i) as usize] += 1;
        }
        assert_eq!(
            b.column_by_name("from_zone").unwrap().null_count(),
            b.num_rows()
        );
    }
    let from_vehicles: Vec<u64> = report
        .outcome
        .vehicles
        .iter()
        .map(|v| v.dispatches)
        .collect();
    assert_eq!(
        per_vehicle, from_vehicles,
        "vehicles.parquet's dispatches per vehicle"
    );
    let (dir_b, _) = run("trace_dispatch_b", &c);
    for f in ["dispatches.parquet", "positions.parquet"] {
        assert_eq!(
            file_sha256(&dir.join(f)).unwrap(),
            file_sha256(&dir_b.join(f)).unwrap(),
            "{f} differs between two runs of one seed"
        );
    }
}

#[test]
fn forecast_rows_at_every_update_agree_with_the_requests_and_the_fleet() {
    check_forecast_rows("rhc");
}

/// The no-dispatch policy reads no forecast, so the demand model is asked only for the
/// output: the rows are the same checks as under a planning policy.
#[test]
fn the_forecast_output_forecasts_under_no_dispatch_too() {
    check_forecast_rows("none");
}

/// Without the output, no-dispatch never asks the demand model (the forecast was an eighth
/// of the paper-scale day's main thread): the maps' forecast stays zero and unset, and
/// the run's other outputs are those of a run that forecast.
#[test]
fn no_dispatch_without_the_forecast_output_never_forecasts() {
    use movi_engine::demand::DemandMaps;
    let c = morning("none");
    let scenario = Scenario::synthetic(&c).unwrap();
    let mut sim = SimulationBuilder::new(&c, &scenario).build().unwrap();
    for _ in 0..40 {
        sim.step().unwrap();
    }
    let maps = sim.world().resource::<DemandMaps>();
    assert!(maps.forecast_at_s < 0, "forecast at {}", maps.forecast_at_s);
    assert!(maps.forecast.iter().all(|&f| f == 0.0));
    let mut with = c.clone();
    with.output.forecast = true;
    let (a, _) = run("trace_no_forecast", &c);
    let (b, _) = run("trace_with_forecast", &with);
    for f in [
        "summary.parquet",
        "timeseries.parquet",
        "vehicles.parquet",
        "requests.parquet",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
}

fn check_forecast_rows(policy: &str) {
    let mut c = morning(policy);
    c.output.forecast = true;
    let (dir, report) = run(&format!("trace_forecast_{policy}"), &c);
    let path = dir.join("forecast.parquet");
    assert_eq!(
        listed(&report, "forecast.parquet"),
        Some(rows(&path) as u64)
    );
    // Per update instant: Σ forecast, Σ recent, Σ idle.
    let mut at: BTreeMap<i64, (f64, u64, u64)> = BTreeMap::new();
    for b in read_parquet(&path) {
        let col = |n: &str| b.column_by_name(n).unwrap().clone();
        let t = col("time_s");
        let t = t.as_primitive::<Int64Type>();
        let f = col("forecast");
        let f = f.as_primitive::<Float64Type>();
        let h = col("horizon_s");
        let h = h.as_primitive::<Int64Type>();
        let recent = col("recent");
        let recent = recent.as_primitive::<UInt32Type>();
        let idle = col("idle");
        let idle = idle.as_primitive::<UInt32Type>();
        let lon = col("lon");
        let lon = lon.as_primitive::<Float64Type>();
        for i in 0..b.num_rows() {
            assert_eq!(h.value(i), 30 * 60, "demand.horizon_min");
            assert!(f.value(i).is_finite() && f.value(i) >= 0.0);
            assert!(f.value(i) > 0.0 || recent.value(i) > 0 || idle.value(i) > 0);
            assert!((-74.03..-73.9).contains(&lon.value(i)), "{}", lon.value(i));
            let e = at.entry(t.value(i)).or_default();
            e.0 += f.value(i);
            e.1 += recent.value(i) as u64;
            e.2 += idle.value(i) as u64;
        }
        assert_eq!(b.column_by_name("zone").unwrap().null_count(), b.num_rows());
    }
    // The first tick, then every demand.update_min (15) to the end.
    let times: Vec<i64> = at.keys().copied().collect();
    let expected: Vec<i64> = std::iter::once(60)
        .chain((1..=8).map(|k| k * 900))
        .collect();
    assert_eq!(times, expected);
    // `recent` is the requests made in the last 30 minutes: [t − 1800, t).
    let mut made = Vec::new();
    for b in read_parquet(&dir.join("requests.parquet")) {
        let r = b.column_by_name("request_s").unwrap().clone();
        made.extend(r.as_primitive::<Int64Type>().values().iter().copied());
    }
    for (&t, &(forecast, recent, idle)) in &at {
        let expected = made.iter().filter(|&&s| s >= t - 1800 && s < t).count() as u64;
        assert_eq!(recent, expected, "recent requests at {t}");
        assert!(forecast > 0.0, "a morning forecasts demand at {t}");
        assert!(idle <= c.fleet.size as u64, "idle at {t}");
    }
    assert!(at[&60].2 > 0, "the fleet starts idle");
}

#[test]
fn positions_move_skips_are_exact_wherever_they_are_read() {
    // Move interpolates occupied and en-route vehicles only on ticks that read every
    // position. A simulation that reads them every tick (positions every 60 s) and one
    // that reads them never must show the same fleet to an observer at any tick.
    let mut lazy = morning("none");
    lazy.sim.duration_min = 60;
    let mut eager = lazy.clone();
    eager.output.positions_every_s = 60;
    let scenario = Scenario::synthetic(&lazy).unwrap();
    let mut a = SimulationBuilder::new(&lazy, &scenario).build().unwrap();
    let mut b = SimulationBuilder::new(&eager, &scenario).build().unwrap();
    let mut moving = 0;
    for tick in 1..=60 {
        a.step().unwrap();
        b.step().unwrap();
        if tick % 7 != 0 {
            continue;
        }
        let (va, states) = a.observe(|o| {
            let states: Vec<VehicleStateKind> = o.vehicles.iter().map(|v| v.state).collect();
            (format!("{:?}", o.vehicles), states)
        });
        let vb = b.observe(|o| format!("{:?}", o.vehicles));
        assert_eq!(va, vb, "the fleet observed after tick {tick}");
        moving += states
            .iter()
            .filter(|s| matches!(s, VehicleStateKind::Occupied | VehicleStateKind::EnRoute))
            .count();
    }
    assert!(moving > 100, "only {moving} moving vehicles observed");
}

#[test]
fn a_rerun_without_positions_removes_the_old_file() {
    let mut c = morning("none");
    c.sim.duration_min = 40;
    c.output.positions_every_s = 600;
    let dir = temp_dir("trace_stale");
    let scenario = Scenario::synthetic(&c).unwrap();
    run_to_dir(&c, &scenario, &dir, &BuildInfo::default(), |_| {}).unwrap();
    assert!(dir.join("positions.parquet").is_file());
    c.output.positions_every_s = 0;
    run_to_dir(&c, &scenario, &dir, &BuildInfo::default(), |_| {}).unwrap();
    assert!(
        !dir.join("positions.parquet").exists(),
        "a stale positions.parquet would pass for this run's"
    );
}

#[test]
fn bad_trace_settings_are_config_errors() {
    let mut c = SimConfig::default();
    c.output.positions_every_s = 90;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("output.positions_every_s"), "{e}");
    let mut c = SimConfig::default();
    c.output.positions_every_s = 60;
    c.output.positions_vehicles = vec![c.fleet.size];
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("output.positions_vehicles"), "{e}");
    c.output.positions_vehicles = vec![1, 1];
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("once"), "{e}");
}
