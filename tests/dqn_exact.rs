//! The DQN's exact sequential update decides from bounds (see
//! `movi_systems::policies::dqn::exact`); its decisions must be the ones of a window pass
//! for every decision over the maps as they are then (the reference mode: one per region
//! before a tick's first move and after every move). Compared command by command on short
//! synthetic days, with the shipped network and with an untrained one that moves often.

use movi_engine::config::SimConfig;
use movi_engine::policy::{DispatchCommand, DispatchPolicy, FleetObservation, PolicyError};
use movi_engine::scenario::Scenario;
use movi_models::qnet::{Config, QModel};
use movi_systems::SimulationBuilder;
use movi_systems::policies::dqn::{self, DecisionCounts, Dqn};
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, Mutex};

type Log = Arc<Mutex<Vec<(i64, DispatchCommand)>>>;

/// Forwards to a policy and records its commands and its decision counts; says it reads
/// moving vehicles' positions (the default) unless `forwards` (then the DQN's own answer,
/// no).
struct Recorder(Dqn, Log, bool, Arc<Mutex<DecisionCounts>>);

impl DispatchPolicy for Recorder {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn reads_moving_positions(&self) -> bool {
        !self.2 || self.0.reads_moving_positions()
    }
    fn decide(
        &mut self,
        obs: &FleetObservation<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<DispatchCommand>, PolicyError> {
        let out = self.0.decide(obs, rng)?;
        *self.3.lock().unwrap() = self.0.counts();
        let mut log = self.1.lock().unwrap();
        log.extend(out.iter().map(|c| (obs.now_s, *c)));
        Ok(out)
    }
}

/// A run's commands, summary, dispatches and the policy's decision counts.
type Run = (Vec<(i64, DispatchCommand)>, String, u64, DecisionCounts);

fn run(c: &SimConfig, s: &Scenario, policy: Dqn) -> Run {
    run_forwarding(c, s, policy, false)
}

fn run_forwarding(c: &SimConfig, s: &Scenario, policy: Dqn, forwards: bool) -> Run {
    let log = Log::default();
    let counts = Arc::new(Mutex::new(DecisionCounts::default()));
    let mut sim = SimulationBuilder::new(c, s)
        .policy(Box::new(Recorder(
            policy,
            log.clone(),
            forwards,
            counts.clone(),
        )))
        .build()
        .unwrap();
    sim.run(|_| {}).unwrap();
    let out = sim.finish().unwrap();
    let commands = log.lock().unwrap().clone();
    (
        commands,
        format!("{:?}", out.summary),
        out.summary.dispatches,
        *counts.lock().unwrap(),
    )
}

/// A synthetic day of `minutes` from midnight with `fleet` vehicles, no requests table, at
/// `lambda` where given (the shipped network's λ), else the config's.
fn short_day(minutes: u32, fleet: u32, lambda: Option<f32>) -> SimConfig {
    let mut c = SimConfig::default();
    c.sim.duration_min = minutes;
    c.output.requests = false;
    c.fleet.size = fleet;
    if let Some(l) = lambda {
        c.dispatch.lambda = l;
    }
    c
}

fn compare(c: &SimConfig, model: impl Fn(&Scenario) -> QModel) {
    let s = Scenario::synthetic(c).unwrap();
    let (fast, fast_summary, moves, fast_counts) = run(c, &s, Dqn::new(c, &s, model(&s), false));
    let (slow, slow_summary, _, slow_counts) = run(
        c,
        &s,
        Dqn::new(c, &s, model(&s), false).with_reference_windows(),
    );
    assert!(moves > 50, "too few moves to compare: {moves}");
    // The reference runs window passes only (candle's whole-map pass sums in another
    // order); the bounds one whole-map pass of their own per tick at most.
    assert_eq!(slow_counts.map_passes, 0);
    assert!(slow_counts.window_passes > 0);
    let ticks = c.sim.duration_min as u64 * 60 / c.sim.step_s as u64;
    assert!(fast_counts.map_passes > 0 && fast_counts.map_passes <= ticks);
    assert_eq!(fast_counts.decisions, slow_counts.decisions);
    assert_eq!(fast.len(), slow.len());
    for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
        assert_eq!(a, b, "command {i} differs");
    }
    assert_eq!(fast_summary, slow_summary);
}

#[test]
fn bounds_decide_as_a_window_pass_per_decision_with_the_shipped_network() {
    let c = short_day(150, 300, Some(10.0));
    compare(&c, |s| dqn::load_model(&c, s).unwrap());
}

#[test]
fn bounds_decide_as_a_window_pass_per_decision_with_an_untrained_network() {
    let mut c = short_day(120, 300, None);
    // The mean scaling makes an untrained network move (see tests/dqn.rs).
    c.dqn.feature_scale = movi_engine::config::FeatureScale::Mean;
    compare(&c, |_| QModel::new(&Config::default(), 5, "test").unwrap());
}

/// The DQN reads only idle vehicles' positions, so Move skips interpolating the others on
/// its decision ticks (`reads_moving_positions`); it must decide the same as when every
/// position is brought up to date.
#[test]
fn dqn_decides_the_same_without_the_positions_of_moving_vehicles() {
    let c = short_day(180, 300, Some(10.0));
    let s = Scenario::synthetic(&c).unwrap();
    let model = || dqn::load_model(&c, &s).unwrap();
    assert!(!Dqn::new(&c, &s, model(), false).reads_moving_positions());
    let (skipped, skipped_summary, moves, _) =
        run_forwarding(&c, &s, Dqn::new(&c, &s, model(), false), true);
    let (all, all_summary, _, _) = run(&c, &s, Dqn::new(&c, &s, model(), false));
    assert!(moves > 50, "too few moves to compare: {moves}");
    assert_eq!(skipped, all);
    assert_eq!(skipped_summary, all_summary);
}

/// The sequential agents environment (`VehicleAgents::sequential`), driven by greedy picks
/// of the shipped network over the planes it shows each vehicle, orders what `dqn` orders:
/// it applies the same move update between a tick's vehicles.
#[test]
fn sequential_agents_env_with_greedy_picks_orders_what_dqn_orders() {
    use movi_models::qnet::{ACTIONS, WindowNet};
    use movi_systems::env::agents::VehicleAgents;
    // Four hours from midnight: the shipped network moves little at night.
    let mut c = short_day(240, 200, Some(10.0));
    let s = Scenario::synthetic(&c).unwrap();
    let model = dqn::load_model(&c, &s).unwrap();
    // The env runs the config's move limit; the policy the network's.
    c.dqn.max_move_min = Some(dqn::network::max_move_for(&model, &c));
    let policy = Dqn::new(&c, &s, dqn::load_model(&c, &s).unwrap(), false);
    let (expected, _, moves, _) = run(&c, &s, policy);
    assert!(moves > 20, "too few moves to compare: {moves}");

    let net = WindowNet::new(&model.net).unwrap();
    let aux_w = model.net.aux_weights().unwrap();
    let mut env = VehicleAgents::new(c.clone(), Some(s.clone()))
        .unwrap()
        .sequential(true);
    env.reset(None).unwrap();
    let mut got = Vec::new();
    let mut parallel_ticks = 0;
    while !env.terminated() {
        assert_eq!(env.agents().len(), 1, "one vehicle at a time");
        let (mut main, mut aux, mut mask) = (Vec::new(), Vec::new(), Vec::new());
        env.observe_all(&mut main, &mut aux, &mut mask);
        let q_main = net.main_q(&main);
        let q: Vec<f32> = (0..ACTIONS)
            .map(|a| q_main[a] + dqn::aux_q(&aux_w, &aux, a))
            .collect();
        let pick = (0..ACTIONS)
            .filter(|&a| mask[a] == 1)
            .max_by(|&a, &b| q[a].total_cmp(&q[b]).then(b.cmp(&a)))
            .unwrap();
        let step = env.step(&[Some(pick)]).unwrap();
        parallel_ticks += step.advanced as usize;
        got.extend(step.commands);
    }
    assert!(parallel_ticks > 0);
    let expected: Vec<DispatchCommand> = expected.into_iter().map(|(_, c)| c).collect();
    assert_eq!(got.len(), expected.len());
    for (i, (a, b)) in got.iter().zip(&expected).enumerate() {
        assert_eq!(a, b, "command {i} differs");
    }
}
