//! Shared setup for movi's criterion benchmarks: seeded, warmed worlds.
//!
//! Speed targets live here and in the README, never in tests. Run with
//! `cargo bench -p movi-benches`; criterion reports medians.

pub mod tlc_gen;

use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_systems::{Simulation, SimulationBuilder};

/// The default synthetic city scaled to `fleet` vehicles and `weekday_requests` requests a
/// weekday, starting at 7 a.m. on a Tuesday.
pub fn scaled_config(fleet: u32, weekday_requests: f32, minutes: u32) -> SimConfig {
    let mut c = SimConfig::default();
    c.fleet.size = fleet;
    c.synthetic.weekday_requests = weekday_requests;
    c.sim.start = "2016-06-07T07:00:00".into();
    c.sim.duration_min = minutes;
    c.sim.warmup_min = 0;
    c.output.requests = false;
    c
}

/// A simulation of `config` already run for `warm_ticks` ticks (so vehicles are spread
/// over the city and busy as in a real morning).
pub fn warmed(config: &SimConfig, scenario: &Scenario, warm_ticks: u64) -> Simulation {
    let mut sim = SimulationBuilder::new(config, scenario)
        .build()
        .expect("bench configs are valid");
    for _ in 0..warm_ticks {
        sim.step().expect("bench runs do not fail");
    }
    sim
}
