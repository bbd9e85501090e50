//! Invariants of whole runs on the synthetic city: every request ends accepted or
//! rejected exactly once, no vehicle serves two passengers at once, time is conserved in
//! every vehicle's ledger, and the tables agree with each other.

mod common;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, UInt32Type, UInt64Type};
use arrow_array::{Array, RecordBatch};
use common::*;
use glam::Vec2;
use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_systems::SimulationBuilder;
use movi_systems::record::RecordOutcome;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Six busy hours (7 a.m. to 1 p.m.) of the default city.
fn busy_morning() -> SimConfig {
    let mut c = SimConfig::default();
    c.sim.start = "2016-06-07T07:00:00".into();
    c.sim.duration_min = 360;
    c.fleet.size = 500;
    c
}

fn f64_opt(b: &RecordBatch, name: &str, i: usize) -> Option<f64> {
    let a = b
        .column_by_name(name)
        .unwrap()
        .as_primitive::<Float64Type>();
    (!a.is_null(i)).then(|| a.value(i))
}

fn check_run(dir: &Path, scenario: &Scenario, config: &SimConfig, outcome: &RecordOutcome) {
    let end = config.sim.duration_min as f64 * 60.0;
    let expected: BTreeSet<u64> = scenario
        .trips
        .iter()
        .filter(|t| (t.request_s as f64) < end)
        .map(|t| t.id)
        .collect();
    let mut seen = BTreeSet::new();
    // vehicle -> (request time, drop-off or None)
    let mut jobs: BTreeMap<u32, Vec<(f64, f64, Option<f64>)>> = BTreeMap::new();
    let (mut accepted, mut rejected) = (0u64, 0u64);
    let mut wait_sum = 0.0;
    for b in read_parquet(&dir.join("requests.parquet")) {
        let ids = b
            .column_by_name("request_id")
            .unwrap()
            .as_primitive::<UInt64Type>()
            .clone();
        let status = b
            .column_by_name("status")
            .unwrap()
            .as_string::<i32>()
            .clone();
        let vehicle = b
            .column_by_name("vehicle_id")
            .unwrap()
            .as_primitive::<UInt32Type>()
            .clone();
        let reason = b
            .column_by_name("reject_reason")
            .unwrap()
            .as_string::<i32>()
            .clone();
        let in_window = b.column_by_name("in_window").unwrap().as_boolean().clone();
        let req = b
            .column_by_name("request_s")
            .unwrap()
            .as_primitive::<arrow_array::types::Int64Type>()
            .clone();
        for i in 0..b.num_rows() {
            let id = ids.value(i);
            assert!(seen.insert(id), "request {id} has two rows");
            let t = req.value(i) as f64;
            match status.value(i) {
                "accepted" => {
                    assert!(!vehicle.is_null(i) && reason.is_null(i), "request {id}");
                    let pickup = f64_opt(&b, "pickup_s", i).unwrap();
                    let wait = f64_opt(&b, "wait_s", i).unwrap();
                    assert!(
                        wait > 0.0 && (pickup - t - wait).abs() < 1e-6,
                        "request {id}: wait {wait}"
                    );
                    let dropoff = f64_opt(&b, "dropoff_s", i);
                    if let Some(d) = dropoff {
                        assert!(
                            d > pickup && d <= end,
                            "request {id}: drop-off {d} pickup {pickup}"
                        );
                    }
                    jobs.entry(vehicle.value(i))
                        .or_default()
                        .push((t, pickup, dropoff));
                    if in_window.value(i) {
                        accepted += 1;
                        wait_sum += wait;
                    }
                }
                "rejected" => {
                    assert!(vehicle.is_null(i) && !reason.is_null(i), "request {id}");
                    assert!(f64_opt(&b, "wait_s", i).is_none());
                    if in_window.value(i) {
                        rejected += 1;
                    }
                }
                other => panic!("request {id} has status {other}"),
            }
        }
    }
    assert_eq!(
        seen, expected,
        "every request of the run appears exactly once"
    );
    for (v, mut list) in jobs {
        list.sort_by(|a, b| a.0.total_cmp(&b.0));
        for w in list.windows(2) {
            let prev_end = w[0]
                .2
                .unwrap_or_else(|| panic!("vehicle {v} took a job before its previous ride ended"));
            assert!(
                w[1].0 >= prev_end,
                "vehicle {v} serves two at once: {:?} then {:?}",
                w[0],
                w[1]
            );
        }
    }
    let s = &outcome.summary;
    assert_eq!((s.accepted, s.rejected), (accepted, rejected));
    assert_eq!(s.requests, s.accepted + s.rejected);
    let mean_wait = wait_sum / accepted as f64;
    assert!(
        (s.mean_wait_s.unwrap() - mean_wait).abs() < 1e-6,
        "{} vs {mean_wait}",
        s.mean_wait_s.unwrap()
    );
    let util =
        outcome.vehicles.iter().map(|v| v.utilisation).sum::<f64>() / outcome.vehicles.len() as f64;
    assert!((s.utilisation_mean - util).abs() < 1e-12);
    let cruise: f64 = outcome.vehicles.iter().map(|v| v.idle_cruising_s).sum();
    assert!((s.idle_cruising_s_per_accepted.unwrap() - cruise / accepted as f64).abs() < 1e-6);
    let window = (config.sim.duration_min - config.sim.warmup_min) as f64 * 60.0;
    for v in &outcome.vehicles {
        let total = v.occupied_s + v.en_route_s + v.dispatched_s + v.idle_s;
        assert!(
            (total - window).abs() < 1e-3,
            "vehicle {} ledger sums to {total} s, window {window} s",
            v.vehicle_id
        );
        assert!((0.0..=1.0).contains(&v.utilisation));
    }
    let mut ts_requests = 0;
    for b in read_parquet(&dir.join("timeseries.parquet")) {
        let req = b
            .column_by_name("requests")
            .unwrap()
            .as_primitive::<UInt64Type>();
        ts_requests += req.iter().map(|x| x.unwrap()).sum::<u64>();
        for i in 0..b.num_rows() {
            let n: u32 = ["idle", "dispatched", "en_route", "occupied"]
                .iter()
                .map(|c| {
                    b.column_by_name(c)
                        .unwrap()
                        .as_primitive::<UInt32Type>()
                        .value(i)
                })
                .sum();
            assert_eq!(
                n, config.fleet.size,
                "every vehicle is in exactly one state"
            );
        }
    }
    assert_eq!(ts_requests, expected.len() as u64);
}

#[test]
fn no_dispatch_run_keeps_every_invariant() {
    let config = busy_morning();
    let scenario = Scenario::synthetic(&config).unwrap();
    let dir = temp_dir("invariants_none");
    let mut sim = SimulationBuilder::new(&config, &scenario)
        .output_dir(&dir)
        .build()
        .unwrap();
    sim.run(|_| {}).unwrap();
    let outcome = sim.finish().unwrap();
    assert!(
        outcome.summary.rejected > 0 && outcome.summary.accepted > 0,
        "{:?}",
        outcome.summary
    );
    check_run(&dir, &scenario, &config, &outcome);
}

#[test]
fn dispatching_run_keeps_every_invariant_and_counts_bad_commands() {
    let config = busy_morning();
    let scenario = Scenario::synthetic(&config).unwrap();
    let dir = temp_dir("invariants_dispatch");
    let bad = vec![
        movi_engine::policy::DispatchCommand {
            vehicle: 99_999,
            target: Vec2::ZERO,
        },
        movi_engine::policy::DispatchCommand {
            vehicle: 0,
            target: Vec2::new(f32::NAN, 0.0),
        },
    ];
    let policy = ScriptedPolicy {
        target: Vec2::new(1800.0, 6000.0),
        junk: bad,
        every_ticks: 15,
        decisions: 0,
    };
    let mut sim = SimulationBuilder::new(&config, &scenario)
        .policy(Box::new(policy))
        .output_dir(&dir)
        .build()
        .unwrap();
    sim.run(|_| {}).unwrap();
    let outcome = sim.finish().unwrap();
    let s = &outcome.summary;
    assert!(s.dispatches > 100, "{s:?}");
    // Two junk commands per decision after warm-up (vehicle 0 may also be commanded
    // validly first, which makes its NaN command a duplicate: still one drop).
    let decisions = (config.sim.duration_min - config.sim.warmup_min) / 15;
    assert_eq!(s.invalid_commands, 2 * decisions as u64, "{s:?}");
    assert!(outcome.vehicles.iter().any(|v| v.dispatched_s > 0.0));
    check_run(&dir, &scenario, &config, &outcome);
}

/// A policy that claims it may command busy vehicles: the environment still never re-routes
/// a vehicle with a passenger job (regression test).
struct Greedy;

impl movi_engine::policy::DispatchPolicy for Greedy {
    fn name(&self) -> &str {
        "greedy"
    }
    fn commandable(&self) -> &[movi_engine::config::VehicleStateKind] {
        use movi_engine::config::VehicleStateKind::*;
        &[Idle, Dispatched, EnRoute, Occupied]
    }
    fn decide(
        &mut self,
        obs: &movi_engine::policy::FleetObservation<'_>,
        _rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Vec<movi_engine::policy::DispatchCommand>, movi_engine::policy::PolicyError> {
        Ok(obs
            .vehicles
            .iter()
            .map(|v| movi_engine::policy::DispatchCommand {
                vehicle: v.id,
                target: glam::Vec2::new(1800.0, 10_000.0),
            })
            .collect())
    }
}

#[test]
fn busy_vehicles_are_never_rerouted_even_if_a_policy_asks() {
    let mut config = busy_morning();
    config.sim.duration_min = 120;
    let scenario = Scenario::synthetic(&config).unwrap();
    let dir = temp_dir("invariants_busy");
    let mut sim = SimulationBuilder::new(&config, &scenario)
        .policy(Box::new(Greedy))
        .output_dir(&dir)
        .build()
        .unwrap();
    sim.run(|_| {}).unwrap();
    let outcome = sim.finish().unwrap();
    assert!(
        outcome.summary.invalid_commands > 0,
        "{:?}",
        outcome.summary
    );
    check_run(&dir, &scenario, &config, &outcome);
}

#[test]
fn a_run_spawns_no_entity_per_request() {
    // Requests are not entities (their spawns, lookups and despawns were a sixth of New York
    // at ten times the paper's demand), and as entities they had also left a bevy removal
    // message each behind until the stepping loop cleared the world's trackers: the world
    // holds the fleet and the cells, and no more, through a busy run.
    let config = busy_morning();
    let scenario = Scenario::synthetic(&config).unwrap();
    let mut sim = SimulationBuilder::new(&config, &scenario).build().unwrap();
    let built = sim.world().entities().count_spawned();
    assert!(built > config.fleet.size, "the fleet and the cells");
    while !sim.finished() {
        sim.step().unwrap();
        assert_eq!(sim.world().entities().count_spawned(), built);
    }
    let outcome = sim.finish().unwrap();
    let finished = outcome.summary.accepted + outcome.summary.rejected;
    assert!(finished > 5_000, "{:?}", outcome.summary);
}
