//! The real NYC data in `../shared/data/nyc` (or `$MOVI_DATA`): TLC samples, taxi zones,
//! OpenStreetMap roads. These tests fail — they do not skip — when the data is missing,
//! so a CI without it cannot pass silently.

mod common;

use common::{data, temp_dir};
use glam::Vec2;
use movi_engine::config::SimConfig;
use movi_engine::geo::{LonLatBox, Projection};
use movi_engine::ingest::clean::{CleaningReport, CleaningRules};
use movi_engine::ingest::osm::{read_csv_network, read_network, read_pbf};
use movi_engine::ingest::tlc::{TripFilter, read_trips};
use movi_engine::ingest::zones::TaxiZones;
use movi_engine::prepared::{self, DateWindow, PrepareSpec};
use movi_systems::SimulationBuilder;
use std::path::{Path, PathBuf};

fn sample(month: u32) -> PathBuf {
    data().join(format!("trips/yellow_tripdata_2016-{month:02}.sample.csv"))
}

fn clean(path: &Path, rules: &CleaningRules) -> CleaningReport {
    let filter = TripFilter::rules_only(rules);
    let mut report = CleaningReport::default();
    let trips = read_trips(path, 0, &filter, &mut report).unwrap();
    assert_eq!(trips.len() as u64, report.rows_kept);
    report
}

#[test]
fn samples_read_every_row_and_count_drops_by_reason() {
    let rules = CleaningRules::default();
    let rows = [21_799u64, 22_747, 24_399, 23_849, 23_655, 22_250];
    for (m, want) in (1..=6).zip(rows) {
        let r = clean(&sample(m), &rules);
        assert_eq!(r.rows_read, want, "month {m}");
        assert_eq!(
            r.rows_kept + r.dropped_total(),
            r.rows_read,
            "month {m}: {r:?}"
        );
        let missing = r.dropped["missing_coordinates"] as f64 / r.rows_read as f64;
        assert!(
            (0.005..0.03).contains(&missing),
            "month {m}: {missing} with 0,0 coordinates"
        );
        assert!(
            r.dropped["duration_too_short"] > 0 && r.dropped["distance_too_short"] > 0,
            "{r:?}"
        );
        let kept = r.rows_kept as f64 / r.rows_read as f64;
        assert!((0.9..0.99).contains(&kept), "month {m}: kept {kept}");
        assert!(r.bad_rows.is_empty(), "{:?}", r.bad_rows);
    }
}

#[test]
fn malformed_rows_are_counted_with_file_and_line_and_never_abort() {
    let dir = temp_dir("tlc_malformed");
    let text = std::fs::read_to_string(sample(6)).unwrap();
    let mut lines: Vec<String> = text.lines().take(200).map(|s| s.to_string()).collect();
    lines[5] = "2,not-a-date,2016-06-26 09:42:34,2,2.34,-73.98,40.77,1,N,-73.99,40.74,1,10,0,0.5,1,0,0.3,11.8".into();
    lines[9] = "garbage".into();
    let path = dir.join("dirty.csv");
    std::fs::write(&path, lines.join("\n")).unwrap();
    let r = clean(&path, &CleaningRules::default());
    assert_eq!(r.rows_read, 199);
    assert_eq!(r.dropped["unparseable"], 2);
    assert_eq!(r.bad_rows[0].line, 6);
    assert!(
        r.bad_rows[0].problem.contains("not-a-date"),
        "{:?}",
        r.bad_rows
    );
    assert_eq!(r.bad_rows[1].line, 10);
    assert!(r.bad_rows[0].file.ends_with("dirty.csv"));
}

#[test]
fn missing_columns_and_empty_files_are_errors_naming_them() {
    let dir = temp_dir("tlc_bad_files");
    let rules = CleaningRules::default();
    let filter = TripFilter::rules_only(&rules);
    let empty = dir.join("empty.csv");
    std::fs::write(&empty, "").unwrap();
    let e = read_trips(&empty, 0, &filter, &mut CleaningReport::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("empty.csv") && e.contains("empty"), "{e}");
    let nocol = dir.join("nocol.csv");
    std::fs::write(
        &nocol,
        "VendorID,tpep_pickup_datetime,trip_distance\n1,2016-01-01 00:00:00,1.0\n",
    )
    .unwrap();
    let e = read_trips(&nocol, 0, &filter, &mut CleaningReport::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("nocol.csv") && e.contains("tpep_dropoff_datetime"),
        "{e}"
    );
}

#[test]
fn parquet_and_csv_give_the_same_trips() {
    use arrow_array::{
        ArrayRef, Float64Array, RecordBatch, StringArray, TimestampMicrosecondArray,
    };
    use std::sync::Arc;
    let text = std::fs::read_to_string(sample(3)).unwrap();
    let mut rdr = csv_rows(&text);
    let header = rdr.remove(0);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let ts = |s: &str| {
        let d = chrono::NaiveDateTime::parse_from_str(s, "%Y-%m-%d %H:%M:%S").unwrap();
        d.and_utc().timestamp_micros()
    };
    let rows: Vec<&Vec<String>> = rdr.iter().take(3000).collect();
    let f = |name: &str| {
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r[col(name)].parse::<f64>().unwrap()),
        )) as ArrayRef
    };
    let batch = RecordBatch::try_from_iter(vec![
        (
            "VendorID",
            Arc::new(StringArray::from_iter_values(
                rows.iter().map(|r| r[0].clone()),
            )) as ArrayRef,
        ),
        (
            "tpep_pickup_datetime",
            Arc::new(TimestampMicrosecondArray::from_iter_values(
                rows.iter().map(|r| ts(&r[1])),
            )) as ArrayRef,
        ),
        (
            "tpep_dropoff_datetime",
            Arc::new(TimestampMicrosecondArray::from_iter_values(
                rows.iter().map(|r| ts(&r[2])),
            )) as ArrayRef,
        ),
        ("trip_distance", f("trip_distance")),
        ("pickup_longitude", f("pickup_longitude")),
        ("pickup_latitude", f("pickup_latitude")),
        ("dropoff_longitude", f("dropoff_longitude")),
        ("dropoff_latitude", f("dropoff_latitude")),
    ])
    .unwrap();
    let dir = temp_dir("tlc_parquet");
    let pq = dir.join("march.parquet");
    movi_engine::output::write_batch(&pq, &batch).unwrap();
    let csv = dir.join("march.csv");
    std::fs::write(&csv, text.lines().take(3001).collect::<Vec<_>>().join("\n")).unwrap();
    let rules = CleaningRules::default();
    let filter = TripFilter::rules_only(&rules);
    let a = read_trips(&pq, 0, &filter, &mut CleaningReport::default()).unwrap();
    let b = read_trips(&csv, 0, &filter, &mut CleaningReport::default()).unwrap();
    assert_eq!(a.len(), b.len());
    assert_eq!(a, b);
}

fn csv_rows(text: &str) -> Vec<Vec<String>> {
    text.lines()
        .map(|l| l.split(',').map(|s| s.to_string()).collect())
        .collect()
}

#[test]
fn zone_only_records_get_seeded_points_inside_their_zones() {
    let zones = TaxiZones::from_geojson(&data().join("zones/taxi_zones.geojson")).unwrap();
    let dir = temp_dir("tlc_zones");
    let path = dir.join("2019.csv");
    std::fs::write(
        &path,
        "VendorID,tpep_pickup_datetime,tpep_dropoff_datetime,passenger_count,trip_distance,RatecodeID,store_and_fwd_flag,PULocationID,DOLocationID\n\
         1,2019-06-03 08:00:00,2019-06-03 08:14:00,1,2.1,1,N,230,161\n\
         1,2019-06-03 08:01:00,2019-06-03 08:20:00,1,3.0,1,N,264,161\n\
         1,2019-06-03 08:02:00,2019-06-03 08:30:00,1,4.0,1,N,57,7\n",
    )
    .unwrap();
    let rules = CleaningRules::default();
    let filter = TripFilter {
        rules: &rules,
        window: None,
        zones: Some(&zones),
        on_network: None,
        seed: 9,
    };
    let mut rep = CleaningReport::default();
    let trips = read_trips(&path, 0, &filter, &mut rep).unwrap();
    assert_eq!(trips.len(), 2, "{rep:?}");
    assert_eq!(
        rep.dropped["unknown_zone"], 1,
        "zone 264 (Unknown) has no polygon"
    );
    assert_eq!(zones.zone_at(trips[0].o_lon, trips[0].o_lat), Some(230));
    assert_eq!(zones.zone_at(trips[0].d_lon, trips[0].d_lat), Some(161));
    assert_eq!(
        zones.zone_at(trips[1].o_lon, trips[1].o_lat),
        Some(57),
        "the relabelled polygon serves zone 57"
    );
    let again = read_trips(&path, 0, &filter, &mut CleaningReport::default()).unwrap();
    assert_eq!(trips, again, "seeded draws");
}

#[test]
fn zones_know_times_square_and_fix_the_mislabelled_polygons() {
    let zones = TaxiZones::from_geojson(&data().join("zones/taxi_zones.geojson")).unwrap();
    assert_eq!(zones.zone_at(-73.9855, 40.7580), Some(230), "Times Square");
    assert_eq!(zones.zone_at(-73.9654, 40.7829), Some(43), "Central Park");
    assert_eq!(zones.zone_at(-73.7781, 40.6413), Some(132), "JFK Airport");
    assert_eq!(zones.ids().len(), 263);
    let relabelled: Vec<(u32, u32)> = zones
        .relabelled
        .iter()
        .map(|r| (r.labelled, r.object_id))
        .collect();
    assert_eq!(relabelled, vec![(56, 57), (103, 104), (103, 105)]);
}

#[test]
fn csv_and_pbf_networks_load_and_route_plausibly() {
    let proj = Projection::new(LonLatBox::NYC.lon_min, LonLatBox::NYC.lat_min);
    let csv = read_csv_network(&data().join("osm/manhattan.nodes.csv")).unwrap();
    assert_eq!(csv.nodes.len(), 6287);
    let (net, rep) = csv.build(&proj).unwrap();
    assert_eq!(
        rep.nodes_kept, 6287,
        "the CSV network is strongly connected: {rep:?}"
    );
    assert!((950.0..1100.0).contains(&rep.length_km), "{rep:?}");
    let pts: Vec<Vec2> = [
        (-73.9855, 40.7580),
        (-74.0110, 40.7060),
        (-73.9442, 40.8115),
        (-73.9680, 40.7850),
    ]
    .iter()
    .map(|&(lon, lat)| proj.to_local(lon, lat))
    .collect();
    for a in &pts {
        for b in &pts {
            if a == b {
                continue;
            }
            let r = net.route(*a, *b);
            let straight = a.distance(*b);
            assert!(
                r.distance_m >= straight * 0.999,
                "route {} m shorter than straight line {straight} m",
                r.distance_m
            );
            assert!(
                r.distance_m < straight * 2.0,
                "route {} m for {straight} m straight",
                r.distance_m
            );
            let kmh = r.distance_m / r.time_s() * 3.6;
            assert!(
                (15.0..90.0).contains(&kmh),
                "free-flow route speed {kmh} km/h"
            );
        }
    }
    let pbf = read_pbf(&data().join("osm/manhattan-midtown.osm.pbf")).unwrap();
    assert!(
        pbf.osm.ways_used > 1000 && pbf.osm.ways_read > 20_000,
        "{:?}",
        pbf.osm
    );
    let (pnet, prep) = pbf.build(&proj).unwrap();
    assert!(prep.nodes_kept > 2000 && prep.components >= 1, "{prep:?}");
    let r = pnet.route(
        proj.to_local(-73.9855, 40.7580),
        proj.to_local(-73.9772, 40.7527),
    );
    assert!(
        r.distance_m > 700.0 && r.distance_m < 2500.0,
        "Times Square to Grand Central: {} m",
        r.distance_m
    );
}

#[test]
fn bad_networks_are_clear_errors() {
    let dir = temp_dir("bad_networks");
    let bytes = std::fs::read(data().join("osm/manhattan-midtown.osm.pbf")).unwrap();
    let truncated = dir.join("cut.osm.pbf");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    let e = read_network(&truncated).unwrap_err().to_string();
    assert!(e.contains("cut.osm.pbf"), "{e}");
    let nodes = dir.join("x.nodes.csv");
    std::fs::write(
        &nodes,
        "osm_node_id,lon,lat\n1,-73.98,40.75\n2,-73.97,40.75\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("x.edges.csv"),
        "link_id,osm_way_id,from_node,to_node,length_m,freespeed_mps\n",
    )
    .unwrap();
    let e = read_network(&nodes).unwrap_err().to_string();
    assert!(
        e.contains("x.edges.csv") && e.contains("no usable edges"),
        "{e}"
    );
    let e = read_network(&dir.join("roads.shp"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown network format"), "{e}");
}

fn spec(out: &Path, trips: Vec<PathBuf>, test: DateWindow) -> PrepareSpec {
    PrepareSpec {
        name: "test".into(),
        trips,
        network: Some(data().join("osm/manhattan.nodes.csv")),
        cells: prepared::CellSpec::Degrees(prepared::PAPER_CELL_DEG),
        zones: data().join("zones/taxi_zones.geojson"),
        out: out.to_path_buf(),
        test: Some(test),
        train: None,
        rules: CleaningRules::default(),
        seed: 1,
        region_cells: 5,
        cache: None,
        force: false,
    }
}

fn day(s: &str) -> chrono::NaiveDate {
    chrono::NaiveDate::parse_from_str(s, "%Y-%m-%d").unwrap()
}

#[test]
fn the_dense_slice_replays_tick_by_tick() {
    let dir = temp_dir("dense_slice");
    let out = dir.join("scenario");
    let w = DateWindow {
        from: day("2016-06-09"),
        to: day("2016-06-09"),
    };
    let report = prepared::prepare(&spec(
        &out,
        vec![data().join("trips/yellow_tripdata_2016-06.head998.csv")],
        w,
    ))
    .unwrap();
    assert_eq!(report.total.rows_read, 998);
    assert!(report.requests > 700, "{report:?}");
    assert_eq!(report.zones_in_area, 232);
    let mut c = SimConfig::default();
    c.sim.start = "2016-06-09T21:05:00".into();
    c.sim.duration_min = 10;
    c.sim.warmup_min = 1;
    c.fleet.size = 300;
    let scenario = prepared::load(&out, &c).unwrap();
    // Requests per minute of the scenario, as the records say.
    let mut per_minute = [0u64; 10];
    for t in &scenario.trips {
        per_minute[(t.request_s / 60) as usize] += 1;
    }
    assert!(
        per_minute.iter().sum::<u64>() > 700,
        "a dense slice: {per_minute:?}"
    );
    let run = temp_dir("dense_slice_run");
    let mut sim = SimulationBuilder::new(&c, &scenario)
        .output_dir(&run)
        .build()
        .unwrap();
    let mut last = 0;
    while !sim.finished() {
        sim.step().unwrap();
        last += 1;
    }
    assert_eq!(last, 10);
    let outcome = sim.finish().unwrap();
    let ts = common::read_parquet(&run.join("timeseries.parquet"));
    use arrow_array::cast::AsArray;
    let got: Vec<u64> = ts
        .iter()
        .flat_map(|b| {
            b.column_by_name("requests")
                .unwrap()
                .as_primitive::<arrow_array::types::UInt64Type>()
                .values()
                .to_vec()
        })
        .collect();
    assert_eq!(
        got,
        per_minute.to_vec(),
        "each tick loads exactly its minute's requests"
    );
    assert!(outcome.summary.accepted > 0);
}

#[test]
fn prepare_failures_leave_no_scenario_behind() {
    let dir = temp_dir("prepare_fail");
    let out = dir.join("scenario");
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "a,b,c\n1,2,3\n").unwrap();
    let w = DateWindow {
        from: day("2016-06-06"),
        to: day("2016-06-06"),
    };
    let e = prepared::prepare(&spec(&out, vec![bad], w))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bad.csv") && e.contains("missing required column"),
        "{e}"
    );
    assert!(!out.exists());
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(leftovers.len(), 1, "only bad.csv remains: {leftovers:?}");
    let mut s = spec(&out, vec![sample(6)], w);
    s.network = Some(dir.join("missing.nodes.csv"));
    assert!(prepared::prepare(&s).is_err());
    assert!(!out.exists());
    // A training window without a test window would replay the training trips.
    let mut s = spec(&out, vec![sample(6)], w);
    s.test = None;
    s.train = Some(w);
    let e = prepared::prepare(&s).unwrap_err().to_string();
    assert!(e.contains("--train-from"), "{e}");
    assert!(!out.exists());
}

#[test]
fn a_week_scenario_runs_at_full_density_and_loads_only_inside_its_window() {
    let dir = temp_dir("week");
    let out = dir.join("june");
    let mut s = spec(
        &out,
        vec![sample(5), sample(6)],
        DateWindow {
            from: day("2016-06-06"),
            to: day("2016-06-12"),
        },
    );
    s.cache = Some(dir.join("cache"));
    let report = prepared::prepare(&s).unwrap();
    assert!(
        report.history > 20_000 && report.requests > 4_000,
        "{} / {}",
        report.history,
        report.requests
    );
    assert!(!report.region_table.cached);
    // Preparing again hits the table cache.
    let again = prepared::prepare(&s).unwrap();
    assert!(again.region_table.cached && again.zone_table.cached);
    let mut c = SimConfig::default();
    c.sim.start = "2016-06-08T07:00:00".into();
    c.sim.duration_min = 120;
    c.fleet.size = 1000;
    let mut scenario = prepared::load(&out, &c).unwrap();
    let sampled = scenario.trips.len() as f64;
    scenario.apply_demand_scale(500.0, &c).unwrap();
    let scaled = scenario.trips.len() as f64;
    // The resampled volume tracks 500 × the week's mean rate for those hours (the day's
    // own sample count is noisy: tens of trips).
    assert!(
        scaled > 100.0 * sampled.max(1.0) && scaled < 5_000.0 * sampled.max(1.0),
        "{sampled} -> {scaled}"
    );
    let mut sim = SimulationBuilder::new(&c, &scenario).build().unwrap();
    sim.run(|_| {}).unwrap();
    let s = sim.finish().unwrap().summary;
    assert!(
        s.requests as f64 > 0.9 * scaled * (90.0 / 120.0) && s.accepted > 0,
        "{s:?}"
    );
    let mut late = c.clone();
    late.sim.start = "2016-06-13T03:00:00".into();
    let e = prepared::load(&out, &late).unwrap_err().to_string();
    assert!(e.contains("sim.start"), "{e}");
}

#[test]
fn a_damaged_scenario_file_is_an_error_naming_file_and_column() {
    use arrow_array::{ArrayRef, RecordBatch, StringArray, UInt32Array};
    use std::sync::Arc;
    let dir = temp_dir("damaged_scenario");
    let out = dir.join("scenario");
    let w = DateWindow {
        from: day("2016-06-09"),
        to: day("2016-06-09"),
    };
    prepared::prepare(&spec(
        &out,
        vec![data().join("trips/yellow_tripdata_2016-06.head998.csv")],
        w,
    ))
    .unwrap();
    let bad = RecordBatch::try_from_iter(vec![
        (
            "cell",
            Arc::new(UInt32Array::from(vec![0u32, 1])) as ArrayRef,
        ),
        (
            "zone",
            Arc::new(StringArray::from(vec!["a", "b"])) as ArrayRef,
        ),
    ])
    .unwrap();
    movi_engine::output::write_batch(&out.join("cell_zones.parquet"), &bad).unwrap();
    let mut c = SimConfig::default();
    c.sim.start = "2016-06-09T21:05:00".into();
    c.sim.duration_min = 10;
    c.sim.warmup_min = 1;
    let e = prepared::load(&out, &c).unwrap_err().to_string();
    assert!(
        e.contains("cell_zones.parquet") && e.contains("`zone`") && e.contains("Utf8"),
        "{e}"
    );
}
