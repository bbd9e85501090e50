//! The DQN policy: masks never allow an illegal move, a saved and reloaded network acts
//! identically, training is deterministic under a seed, and the shipped weights lower the
//! reject rate against no dispatch on several seeds.

mod common;

use movi_engine::config::SimConfig;
use movi_engine::scenario::Scenario;
use movi_models::qnet::{ACTIONS, Config, QModel, STAY};
use movi_systems::SimulationBuilder;
use movi_systems::policies::dqn::{self, Dqn};

#[test]
fn sensible_moves_stay_on_the_map_reachable_and_within_the_time_limit() {
    let c = SimConfig::default();
    let s = Scenario::synthetic(&c).unwrap();
    let layout = dqn::layout(&c, &s);
    let limit_s = c.dqn.max_move_min * 60.0;
    let mut some_move = false;
    for region in 0..layout.regions.len() {
        for factor in [1.0f32, 2.5] {
            let mask = layout.sensible(region, factor, limit_s);
            assert!(mask[STAY], "staying must always be allowed");
            for a in (0..ACTIONS).filter(|&a| a != STAY && mask[a]) {
                some_move = true;
                let t = layout
                    .target(region, a)
                    .expect("a sensible move stays on the map");
                let (from, to) = (
                    layout.table_index[region].expect("a moving vehicle's region is reachable"),
                    layout.table_index[t].expect("targets are reachable"),
                );
                assert!(layout.table.get(from, to) * factor <= limit_s);
            }
        }
    }
    assert!(some_move, "no region has any sensible move");
}

fn short_day(minutes: u32) -> SimConfig {
    let mut c = SimConfig::default();
    c.sim.duration_min = minutes;
    c.output.requests = false;
    c
}

fn run_with(c: &SimConfig, s: &Scenario, model: QModel) -> (movi_engine::output::SummaryRow, u64) {
    let policy = Dqn::new(c, s, model, false);
    let mut sim = SimulationBuilder::new(c, s)
        .policy(Box::new(policy))
        .build()
        .unwrap();
    sim.run(|_| {}).unwrap();
    let out = sim.finish().unwrap();
    (out.summary.clone(), out.summary.dispatches)
}

#[test]
fn a_saved_and_reloaded_network_acts_identically() {
    let c = short_day(180);
    let s = Scenario::synthetic(&c).unwrap();
    let model = QModel::new(&Config::default(), 5, "test").unwrap();
    let dir = common::temp_dir("dqn-save");
    let path = dir.join("q.safetensors");
    model.save(&path).unwrap();
    let (a, dispatches) = run_with(&c, &s, model);
    let (b, _) = run_with(&c, &s, QModel::load(&path).unwrap());
    assert!(
        dispatches > 0,
        "an untrained network still moves some vehicles"
    );
    assert_eq!(a, b);
}

#[test]
fn training_is_deterministic_under_a_seed() {
    let mut c = short_day(1440);
    c.fleet.size = 120;
    c.synthetic.weekday_requests = 6000.0;
    c.dqn.train_steps = 60;
    c.dqn.learn_start = 20;
    c.dqn.batch_size = 4;
    c.dqn.replay_capacity = 500;
    let s = Scenario::synthetic(&c).unwrap();
    let train = || dqn::train::train(&c, &s, &Config::default(), 3, |_| {}).unwrap();
    let (x, y) = (train(), train());
    assert_eq!(x.log.len(), 60);
    assert!(
        x.log.iter().any(|l| l.loss.is_some()),
        "no gradient step was taken"
    );
    assert_eq!(x.log, y.log);
    let main = vec![0.5f32; movi_models::dqn::MAIN_LEN];
    let aux = vec![0.25f32; movi_models::dqn::AUX_LEN];
    assert_eq!(
        x.model.q_values(&main, &aux).unwrap(),
        y.model.q_values(&main, &aux).unwrap()
    );
}

#[test]
fn the_shipped_dqn_rejects_fewer_requests_than_no_dispatch() {
    let mut better = 0;
    let mut lines = Vec::new();
    for seed in 1..=3 {
        let mut c = short_day(720);
        c.seed = seed;
        c.dispatch.lambda = 10.0;
        let s = Scenario::synthetic(&c).unwrap();
        let none = {
            let mut sim = SimulationBuilder::new(&c, &s).build().unwrap();
            sim.run(|_| {}).unwrap();
            sim.finish().unwrap().summary
        };
        let model = dqn::load_model(&c).unwrap();
        let (d, _) = run_with(&c, &s, model);
        lines.push(format!(
            "seed {seed}: none {:?}, dqn {:?}",
            none.reject_rate, d.reject_rate
        ));
        if d.reject_rate.unwrap() < none.reject_rate.unwrap() {
            better += 1;
        }
    }
    assert_eq!(better, 3, "{lines:?}");
}
