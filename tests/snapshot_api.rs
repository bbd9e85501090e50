//! The engine's clone/restore API: a snapshot of a stepped simulation (between ticks, or
//! paused at a decision point) restored into a newly built one runs to the same end.

use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_engine::snapshot::Snapshot;
use movi_systems::{Pause, SimulationBuilder};
use std::path::Path;

fn config(policy: &str) -> SimConfig {
    let mut c = SimConfig::default();
    c.fleet.size = 50;
    c.synthetic.weekday_requests = 3000.0;
    c.sim.duration_min = 120;
    c.sim.warmup_min = 30;
    c.dispatch.policy = policy.into();
    // The shipped DQN's λ (a run adopts it; see `movi run --policy dqn`).
    c.dispatch.lambda = 10.0;
    c
}

fn end(mut sim: movi_systems::Simulation) -> (String, String) {
    sim.run(|_| {}).unwrap();
    let o = sim.finish().unwrap();
    (format!("{:?}", o.summary), format!("{:?}", o.vehicles))
}

#[test]
fn a_restored_snapshot_runs_to_the_originals_end() {
    for policy in ["none", "rhc", "dqn"] {
        let config = config(policy);
        let scenario = Scenario::for_run(&config, None).unwrap();
        let build = || SimulationBuilder::new(&config, &scenario);
        let mut sim = build().build().unwrap();
        for _ in 0..37 {
            sim.step().unwrap();
        }
        // Through bytes, as a file would carry it.
        let snap =
            Snapshot::from_bytes(&sim.snapshot().unwrap().to_bytes(), Path::new("m")).unwrap();
        assert_eq!(snap.header.tick, 37);
        let clone = build().restore(&snap, Path::new("m")).unwrap();
        assert_eq!(clone.clock().now, sim.clock().now);
        assert_eq!(end(clone), end(sim), "policy {policy}");
    }
}

#[test]
fn a_snapshot_at_a_decision_point_restores_the_paused_tick() {
    let config = config("rhc");
    let scenario = Scenario::for_run(&config, None).unwrap();
    let build = || SimulationBuilder::new(&config, &scenario);
    let mut sim = build().build().unwrap();
    for _ in 0..3 {
        assert_eq!(sim.run_to_decision().unwrap(), Pause::Decision);
    }
    let snap = sim.snapshot().unwrap();
    let mut clone = build().restore(&snap, Path::new("m")).unwrap();
    assert!(clone.paused());
    assert_eq!(
        clone.observe(|o| (o.now_s, o.idle_per_cell.to_vec())),
        sim.observe(|o| (o.now_s, o.idle_per_cell.to_vec()))
    );
    // Two rollouts from the same state agree with each other and with the original.
    let again = build().restore(&snap, Path::new("m")).unwrap();
    let (a, b) = (end(clone), end(again));
    assert_eq!(a, b);
    assert_eq!(a, end(sim));
}

#[test]
fn restoring_refuses_another_configuration() {
    let config = config("none");
    let scenario = Scenario::for_run(&config, None).unwrap();
    let mut sim = SimulationBuilder::new(&config, &scenario).build().unwrap();
    sim.step().unwrap();
    let snap = sim.snapshot().unwrap();
    let mut other = config.clone();
    other.seed = 99;
    let e = SimulationBuilder::new(&other, &scenario)
        .restore(&snap, Path::new("m"))
        .err()
        .expect("another seed is refused")
        .to_string();
    assert!(e.contains("seed is 1 in the snapshot, 99 here"), "{e}");
}
