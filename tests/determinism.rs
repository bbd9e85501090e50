//! Reproducibility: the same configuration and seed give byte-identical result files;
//! another seed gives other requests (common random numbers: the policy never changes
//! the requests a seed produces).

mod common;

use common::*;
use movi_engine::config::SimConfig;
use movi_engine::manifest::file_sha256;
use movi_engine::scenario::Scenario;
use movi_systems::{BuildInfo, run_to_dir};

const TABLES: [&str; 4] = [
    "summary.parquet",
    "timeseries.parquet",
    "requests.parquet",
    "vehicles.parquet",
];

fn config(seed: u64) -> SimConfig {
    let mut c = SimConfig {
        seed,
        ..Default::default()
    };
    c.sim.duration_min = 240;
    c.sim.start = "2016-06-08T16:00:00".into();
    c
}

fn hashes(name: &str, c: &SimConfig) -> Vec<String> {
    let dir = temp_dir(name);
    let scenario = Scenario::synthetic(c).unwrap();
    run_to_dir(c, &scenario, &dir, &BuildInfo::default(), |_| {}).unwrap();
    TABLES
        .iter()
        .map(|t| file_sha256(&dir.join(t)).unwrap())
        .collect()
}

#[test]
fn same_seed_same_bytes() {
    let a = hashes("det_a", &config(11));
    let b = hashes("det_b", &config(11));
    assert_eq!(a, b);
}

#[test]
fn one_two_and_three_threads_give_the_same_bytes() {
    let c = config(13);
    let pool = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    };
    let one = pool(1).install(|| hashes("det_t1", &c));
    let two = pool(2).install(|| hashes("det_t2", &c));
    assert_eq!(one, two);
    // Three: ride routes are searched ahead on the pool (not on one thread) and some may
    // still be running when their vehicle boards.
    let three = pool(3).install(|| hashes("det_t3", &c));
    assert_eq!(one, three);
}

/// A policy that reads the forecast of the demand CNN (whose matrix products, and the ETA
/// model's, gemm splits across the pool's threads): the same tables, the forecast's too.
#[test]
fn rhc_with_the_demand_cnn_gives_the_same_bytes_on_one_and_two_threads() {
    let mut c = config(17);
    c.sim.duration_min = 150;
    c.dispatch.policy = "rhc".into();
    c.output.forecast = true;
    let scenario = Scenario::synthetic(&c).unwrap();
    let sim = movi_systems::SimulationBuilder::new(&c, &scenario)
        .build()
        .unwrap();
    assert!(
        sim.demand_model_name().starts_with("demand_cnn:"),
        "{}",
        sim.demand_model_name()
    );
    let run = |name: &str, n| {
        let dir = temp_dir(name);
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
            .install(|| run_to_dir(&c, &scenario, &dir, &BuildInfo::default(), |_| {}))
            .unwrap();
        TABLES
            .iter()
            .chain(&["forecast.parquet"])
            .map(|t| file_sha256(&dir.join(t)).unwrap())
            .collect::<Vec<_>>()
    };
    assert_eq!(run("det_rhc_t1", 1), run("det_rhc_t2", 2));
}

#[test]
fn another_seed_other_requests_same_city() {
    let a = Scenario::synthetic(&config(1)).unwrap();
    let b = Scenario::synthetic(&config(2)).unwrap();
    assert_ne!(a.inputs[0].sha256, b.inputs[0].sha256);
    assert_eq!(a.network_report, b.network_report);
}

#[test]
fn the_policy_does_not_change_the_requests_of_a_seed() {
    let mut c = config(3);
    let a = Scenario::synthetic(&c).unwrap();
    c.dispatch.policy = "something-else".into();
    c.dispatch.lambda = 5.0;
    let b = Scenario::synthetic(&c).unwrap();
    assert_eq!(a.inputs, b.inputs);
}
