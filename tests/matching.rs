//! The matching rule on tiny hand-built worlds: closest vehicle, ties by id, the 5 km
//! radius, the optional ETA limit, and the exact pickup and drop-off times.

mod common;

use common::*;
use glam::Vec2;
use movi_systems::SimulationBuilder;
use std::path::Path;

#[derive(Debug, Clone, PartialEq)]
struct Row {
    id: u64,
    status: String,
    reason: Option<String>,
    vehicle: Option<u32>,
    wait: Option<f64>,
    pickup: Option<f64>,
    dropoff: Option<f64>,
}

fn rows(dir: &Path) -> Vec<Row> {
    use arrow_array::Array;
    use arrow_array::cast::AsArray;
    use arrow_array::types::{Float64Type, UInt32Type, UInt64Type};
    let mut out = Vec::new();
    for b in read_parquet(&dir.join("requests.parquet")) {
        let col = |n: &str| b.column_by_name(n).unwrap().clone();
        let id = col("request_id");
        let status = col("status");
        let reason = col("reject_reason");
        let vehicle = col("vehicle_id");
        let wait = col("wait_s");
        let pickup = col("pickup_s");
        let dropoff = col("dropoff_s");
        let f = |a: &arrow_array::ArrayRef, i| {
            let a = a.as_primitive::<Float64Type>();
            (!a.is_null(i)).then(|| a.value(i))
        };
        for i in 0..b.num_rows() {
            let v = vehicle.as_primitive::<UInt32Type>();
            let r = reason.as_string::<i32>();
            out.push(Row {
                id: id.as_primitive::<UInt64Type>().value(i),
                status: status.as_string::<i32>().value(i).to_string(),
                reason: (!r.is_null(i)).then(|| r.value(i).to_string()),
                vehicle: (!v.is_null(i)).then(|| v.value(i)),
                wait: f(&wait, i),
                pickup: f(&pickup, i),
                dropoff: f(&dropoff, i),
            });
        }
    }
    out.sort_by_key(|r| r.id);
    out
}

fn run(
    name: &str,
    config: movi_engine::config::SimConfig,
    trips: Vec<movi_engine::trips::Trip>,
    place: &[(f32, f32)],
) -> Vec<Row> {
    let scenario = tiny_scenario(trips);
    let dir = temp_dir(name);
    let mut sim = SimulationBuilder::new(&config, &scenario)
        .output_dir(&dir)
        .build()
        .unwrap();
    for (i, p) in place.iter().enumerate() {
        assert!(sim.place_vehicle(i as u32, Vec2::new(p.0, p.1)));
    }
    sim.run(|_| {}).unwrap();
    sim.finish().unwrap();
    rows(&dir)
}

#[test]
fn each_request_takes_the_closest_free_vehicle_in_arrival_order() {
    let trips = vec![
        trip(1, 10, (400.0, 0.0), (400.0, 1000.0), 600.0),
        trip(2, 20, (250.0, 0.0), (0.0, 1000.0), 600.0),
        trip(3, 30, (700.0, 0.0), (700.0, 1000.0), 600.0),
        trip(4, 40, (100.0, 0.0), (100.0, 1000.0), 600.0),
    ];
    let rows = run(
        "closest",
        tiny_config(3, 5),
        trips,
        &[(0.0, 0.0), (500.0, 0.0), (1000.0, 0.0)],
    );
    let v: Vec<_> = rows
        .iter()
        .map(|r| (r.id, r.vehicle, r.reason.clone()))
        .collect();
    assert_eq!(
        v,
        vec![
            (1, Some(1), None),
            (2, Some(0), None),
            (3, Some(2), None),
            (4, None, Some("no_vehicle_in_range".into())),
        ]
    );
}

#[test]
fn equidistant_vehicles_tie_break_on_the_smaller_id() {
    let trips = vec![trip(1, 5, (100.0, 0.0), (100.0, 800.0), 300.0)];
    let rows = run("tie", tiny_config(2, 3), trips, &[(200.0, 0.0), (0.0, 0.0)]);
    assert_eq!(rows[0].vehicle, Some(0));
}

#[test]
fn requests_beyond_the_pickup_radius_are_rejected() {
    let mut c = tiny_config(1, 3);
    c.matching.max_pickup_km = 0.3;
    let trips = vec![
        trip(1, 5, (900.0, 900.0), (0.0, 900.0), 300.0),
        trip(2, 6, (200.0, 0.0), (0.0, 900.0), 300.0),
    ];
    let rows = run("radius", c, trips, &[(0.0, 0.0)]);
    assert_eq!(rows[0].status, "rejected");
    assert_eq!(rows[0].reason.as_deref(), Some("no_vehicle_in_range"));
    assert_eq!(rows[1].vehicle, Some(0));
}

#[test]
fn pickup_follows_the_road_time_and_the_ride_its_recorded_duration() {
    // 300 m along a 10 m/s street: 30 s to the pickup; the ride lasts its recorded 120 s.
    let trips = vec![trip(7, 100, (300.0, 0.0), (300.0, 500.0), 120.0)];
    let rows = run("timing", tiny_config(1, 10), trips, &[(0.0, 0.0)]);
    let r = &rows[0];
    assert_eq!(r.status, "accepted");
    assert!((r.wait.unwrap() - 30.0).abs() < 1e-3, "{r:?}");
    assert!((r.pickup.unwrap() - 130.0).abs() < 1e-3, "{r:?}");
    assert!((r.dropoff.unwrap() - 250.0).abs() < 1e-3, "{r:?}");
}

#[test]
fn an_eta_limit_rejects_far_pickups_and_frees_the_vehicle() {
    let mut c = tiny_config(1, 10);
    c.matching.max_pickup_eta_min = Some(0.25); // 15 s
    let trips = vec![
        trip(1, 10, (300.0, 0.0), (300.0, 500.0), 120.0),
        trip(2, 200, (100.0, 0.0), (300.0, 500.0), 120.0),
    ];
    let rows = run("eta_limit", c, trips, &[(0.0, 0.0)]);
    assert_eq!(rows[0].reason.as_deref(), Some("pickup_eta_too_long"));
    assert_eq!(
        rows[1].vehicle,
        Some(0),
        "the vehicle stays free after the rejection"
    );
}

#[test]
fn a_busy_vehicle_is_not_matched_until_it_drops_off() {
    // Vehicle 0 takes request 1 (ride until ~t=160); request 2 at t=60 nearby must go to
    // the farther vehicle 1; request 3 after the drop-off gets vehicle 0 again.
    let trips = vec![
        trip(1, 0, (0.0, 0.0), (0.0, 100.0), 150.0),
        trip(2, 60, (0.0, 100.0), (1000.0, 1000.0), 100.0),
        trip(3, 400, (0.0, 100.0), (500.0, 500.0), 100.0),
    ];
    let rows = run(
        "busy",
        tiny_config(2, 10),
        trips,
        &[(0.0, 0.0), (1000.0, 0.0)],
    );
    let v: Vec<_> = rows.iter().map(|r| r.vehicle).collect();
    assert_eq!(v, vec![Some(0), Some(1), Some(0)]);
}

/// Regression: a vehicle placed by hand after the run has started is matched where it now
/// is. The match index and the idle map follow the vehicles' state changes, and a
/// placement wrote none, so the index kept the old place (a debug build panics at the next
/// Match; a release build matched the vehicle from where it had been).
#[test]
fn a_vehicle_placed_mid_run_is_matched_where_it_was_put() {
    // At t = 200 one request at (2000, 0): vehicle 0 starts next to it, vehicle 1 far
    // away; after the first tick vehicle 0 is moved far off and vehicle 1 next to it.
    let trips = vec![trip(1, 200, (2000.0, 0.0), (2000.0, 500.0), 120.0)];
    let scenario = tiny_scenario(trips);
    let dir = temp_dir("placed_mid_run");
    let mut sim = SimulationBuilder::new(&tiny_config(2, 10), &scenario)
        .output_dir(&dir)
        .build()
        .unwrap();
    assert!(sim.place_vehicle(0, Vec2::new(2000.0, 10.0)));
    assert!(sim.place_vehicle(1, Vec2::new(0.0, 4000.0)));
    sim.step().unwrap();
    assert!(sim.place_vehicle(0, Vec2::new(0.0, 4000.0)));
    assert!(sim.place_vehicle(1, Vec2::new(2000.0, 10.0)));
    sim.run(|_| {}).unwrap();
    sim.finish().unwrap();
    let rows = rows(&dir);
    assert_eq!(rows[0].vehicle, Some(1), "{rows:?}");
    let wait = rows[0].wait.unwrap();
    assert!(
        wait < 60.0,
        "picked up from 10 m away, not from 4.5 km: {wait} s"
    );
}
