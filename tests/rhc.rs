//! The RHC policy: a hand-solved LP, rounding, the logged solves, failure handling, and
//! the headline claim — it rejects fewer requests than no dispatch on the synthetic city.

mod common;

use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_systems::policies::rhc::{RhcInstance, round_dispatches};
use movi_systems::{BuildInfo, SimulationBuilder, run_to_dir};

/// Four regions A, B, C, D (0..3); 15-minute slots; plan over two slots.
/// A holds 3 idle vehicles. Next slot, B expects 2 requests, C 5, D 1. A→B takes 5 min,
/// A→D 10 min, A→C 20 min (beyond one slot: not allowed). Trips stay in their region.
fn four_regions(lambda: f64) -> RhcInstance {
    let big = 60.0;
    let mut tau = vec![big; 16];
    for i in 0..4 {
        tau[i * 4 + i] = 0.0;
    }
    let mut set = |a: usize, b: usize, v: f64| {
        tau[a * 4 + b] = v;
        tau[b * 4 + a] = v;
    };
    set(0, 1, 5.0);
    set(0, 3, 10.0);
    set(0, 2, 20.0);
    let neighbours = (0..4)
        .map(|i| {
            (0..4)
                .filter(|&j| j != i && tau[i * 4 + j] <= 15.0)
                .collect()
        })
        .collect();
    let stay: Vec<Vec<(usize, f64)>> = (0..4).map(|j| vec![(j, 1.0)]).collect();
    RhcInstance {
        x0: vec![3.0, 0.0, 0.0, 0.0],
        arrivals: vec![vec![0.0; 4]; 2],
        demand: vec![vec![0.0; 4], vec![0.0, 2.0, 5.0, 1.0]],
        tau_min: tau,
        neighbours,
        shares: vec![stay.clone(), stay],
        slot_min: 15.0,
        lambda,
        gamma: 0.9,
    }
}

#[test]
fn the_hand_solved_instance_sends_two_to_b_and_one_to_d() {
    let sol = four_regions(20.0).solve(None).unwrap();
    let mut u: Vec<(usize, usize, u32)> = round_dispatches(&sol.u0, &[3.0, 0.0, 0.0, 0.0]);
    u.sort();
    assert_eq!(u, vec![(0, 1, 2), (0, 3, 1)], "{:?}", sol.u0);
    // Served next slot: 3 requests worth 0.9 × 20 each, minus 2 × 5 + 1 × 10 minutes.
    assert!(
        (sol.objective - (0.9 * 20.0 * 3.0 - 20.0)).abs() < 1e-6,
        "{}",
        sol.objective
    );
}

#[test]
fn a_low_penalty_makes_dispatch_not_worth_its_cruising() {
    // Serving is worth 0.9 × 5 = 4.5 minutes, less than the 5- and 10-minute trips.
    let sol = four_regions(5.0).solve(None).unwrap();
    assert!(
        round_dispatches(&sol.u0, &[3.0, 0.0, 0.0, 0.0]).is_empty(),
        "{:?}",
        sol.u0
    );
    assert!(sol.objective.abs() < 1e-6);
}

#[test]
fn vehicles_freed_by_drop_offs_count_as_future_supply() {
    // A busy vehicle will be idle in B from the next slot: one fewer needs to move.
    let mut inst = four_regions(20.0);
    inst.arrivals[1][1] = 1.0;
    let sol = inst.solve(None).unwrap();
    let mut u = round_dispatches(&sol.u0, &[3.0, 0.0, 0.0, 0.0]);
    u.sort();
    assert_eq!(u, vec![(0, 1, 1), (0, 3, 1)], "{:?}", sol.u0);
}

fn morning(seed: u64, policy: &str) -> movi_engine::output::SummaryRow {
    let mut c = SimConfig {
        seed,
        ..Default::default()
    };
    c.sim.start = "2016-06-07T06:00:00".into();
    c.sim.duration_min = 360;
    c.dispatch.policy = policy.into();
    let scenario = Scenario::synthetic(&c).unwrap();
    let mut sim = SimulationBuilder::new(&c, &scenario).build().unwrap();
    sim.run(|_| {}).unwrap();
    sim.finish().unwrap().summary
}

#[test]
fn rhc_rejects_fewer_requests_than_no_dispatch_over_several_seeds() {
    let mut none_total = 0.0;
    let mut rhc_total = 0.0;
    for seed in [1, 2, 3] {
        let none = morning(seed, "none");
        let rhc = morning(seed, "rhc");
        assert_eq!(none.requests, rhc.requests, "common random numbers");
        assert!(rhc.dispatches > 0);
        let (a, b) = (none.reject_rate.unwrap(), rhc.reject_rate.unwrap());
        assert!(b < a, "seed {seed}: rhc {b} vs none {a}");
        none_total += a;
        rhc_total += b;
    }
    assert!(
        rhc_total < 0.9 * none_total,
        "rhc {rhc_total} vs none {none_total}"
    );
}

#[test]
fn solves_are_logged_and_a_failed_solve_only_skips_its_cycle() {
    let mut c = SimConfig::default();
    c.sim.start = "2016-06-07T07:00:00".into();
    c.sim.duration_min = 120;
    c.dispatch.policy = "rhc".into();
    let scenario = Scenario::synthetic(&c).unwrap();
    let dir = common::temp_dir("rhc_log");
    let report = run_to_dir(&c, &scenario, &dir, &BuildInfo::default(), |_| {}).unwrap();
    let log = common::read_parquet(&dir.join("rhc_solves.parquet"));
    let rows: usize = log.iter().map(|b| b.num_rows()).sum();
    assert_eq!(
        rows,
        (120 - 30) / 15,
        "one solve per cycle after warm-up, 07:30 .. 08:45"
    );
    assert!(
        report
            .manifest
            .outputs
            .iter()
            .any(|o| o.file == "rhc_solves.parquet")
    );
    for col in [
        "at_s",
        "variables",
        "constraints",
        "objective",
        "solve_seconds",
        "vehicles_dispatched",
        "status",
    ] {
        assert!(log[0].column_by_name(col).is_some(), "{col}");
    }
    assert_eq!(report.outcome.summary.lambda, Some(20.0));
    assert_eq!(report.outcome.summary.horizon, Some(3));

    // A time limit no solve can meet: every cycle fails, nothing is dispatched, the run
    // completes.
    c.rhc.time_limit_s = Some(1e-9);
    let dir = common::temp_dir("rhc_timeout");
    let report = run_to_dir(&c, &scenario, &dir, &BuildInfo::default(), |_| {}).unwrap();
    assert_eq!(report.outcome.summary.dispatches, 0);
    use arrow_array::cast::AsArray;
    let log = common::read_parquet(&dir.join("rhc_solves.parquet"));
    let status = log[0].column_by_name("status").unwrap().as_string::<i32>();
    assert!(status.iter().all(|s| s == Some("time_limit")), "{status:?}");
}
