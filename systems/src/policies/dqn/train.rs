//! `movi train dqn`: Double DQN on simulated days.
//!
//! The learning policy acts in ordinary simulations — one day per episode, each with its
//! own demand (synthetic days with seeds no evaluation uses, or the training days of a
//! prepared scenario) — and takes one gradient step per simulation step once the replay
//! memory holds `dqn.learn_start` transitions. ε decays linearly from `dqn.epsilon_start`
//! to `dqn.epsilon_end` over `dqn.epsilon_steps`; α, the share of deciding vehicles that
//! act, rises from `dqn.alpha_start` to 1 over `dqn.alpha_steps` (the paper: 0.3 → 1 over
//! 5000 steps). Everything random comes from the run seed: the same seed gives the same
//! weights.

use super::Dqn;
use crate::error::SystemsError;
use crate::sim::SimulationBuilder;
use movi_engine::clock::SimSeconds;
use movi_engine::config::{DqnConfig, SimConfig};
use movi_engine::scenario::{DemandPool, Scenario};
use movi_engine::trips;
use movi_models::dqn::{DqnLearner, ReplayBuffer};
use movi_models::qnet::{self, QModel};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, Mutex};

/// One simulation step of training.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepLog {
    /// 1-based step.
    pub step: u64,
    /// Huber loss of the step's batch (none before learning starts).
    pub loss: Option<f32>,
    /// Mean largest sensible Q-value of the batch's states.
    pub mean_max_q: Option<f32>,
    /// Exploration rate of the step.
    pub epsilon: f64,
    /// Share of deciding vehicles that acted.
    pub alpha: f64,
    /// Transitions in the replay memory.
    pub replay: usize,
}

/// The learner, its memory and its schedules, shared with the acting policy.
pub struct Trainer {
    /// Online and target networks.
    pub learner: DqnLearner,
    /// The replay memory.
    pub replay: ReplayBuffer,
    rng: ChaCha8Rng,
    step: u64,
    log: Vec<StepLog>,
    cfg: DqnConfig,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("step", &self.step)
            .field("replay", &self.replay.len())
            .finish_non_exhaustive()
    }
}

fn linear(start: f64, end: f64, steps: u32, at: u64) -> f64 {
    if steps == 0 {
        return end;
    }
    let f = (at as f64 / steps as f64).min(1.0);
    start + (end - start) * f
}

impl Trainer {
    /// A fresh learner for `cfg`, its network initialised from `seed`.
    pub fn new(cfg: &DqnConfig, net: &qnet::Config, seed: u64) -> Result<Self, SystemsError> {
        let online = QModel::new(net, seed, env!("CARGO_PKG_VERSION"))?;
        Ok(Trainer {
            learner: DqnLearner::new(online, cfg.learning_rate, cfg.target_sync_steps as u64)?,
            replay: ReplayBuffer::new(cfg.replay_capacity as usize),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xd9a_5eed),
            step: 0,
            log: Vec::new(),
            cfg: cfg.clone(),
        })
    }

    /// ε and α at the current step.
    pub fn schedules(&self) -> (f64, f64) {
        let c = &self.cfg;
        (
            linear(c.epsilon_start, c.epsilon_end, c.epsilon_steps, self.step),
            linear(c.alpha_start, 1.0, c.alpha_steps, self.step),
        )
    }

    /// Steps taken.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// Whether the configured number of steps is done.
    pub fn done(&self) -> bool {
        self.step >= self.cfg.train_steps as u64
    }

    /// Ends a simulation step: one gradient step when the memory is warm.
    pub fn end_of_step(&mut self) -> Result<(), movi_models::ModelError> {
        let (epsilon, alpha) = self.schedules();
        self.step += 1;
        let warm = self.replay.len() >= (self.cfg.learn_start.max(self.cfg.batch_size)) as usize;
        let stats = if warm {
            let batch = self
                .replay
                .sample(self.cfg.batch_size as usize, &mut self.rng);
            Some(self.learner.train_step(&batch)?)
        } else {
            None
        };
        self.log.push(StepLog {
            step: self.step,
            loss: stats.map(|s| s.loss),
            mean_max_q: stats.map(|s| s.mean_max_q),
            epsilon,
            alpha,
            replay: self.replay.len(),
        });
        Ok(())
    }
}

/// The scenario of training episode `day`: a synthetic day with its own seed, or one of a
/// prepared scenario's training days replayed as a day of requests.
pub fn episode(
    config: &SimConfig,
    base: &Scenario,
    seed: u64,
    day: u64,
) -> Result<(SimConfig, Scenario), SystemsError> {
    let mut c = config.clone();
    c.sim.duration_min = 1440;
    // Seeds of training days sit far from evaluation seeds (1, 2, ...).
    c.seed = 1_000_000 + seed * 10_000 + day;
    let start = config.start_time()?;
    if base.source_dir.is_none() && base.name == "synthetic" {
        let when = start + chrono::Duration::days(day as i64);
        c.sim.start = when.format("%Y-%m-%dT%H:%M:%S").to_string();
        let s = Scenario::synthetic(&c)?;
        return Ok((c, s));
    }
    let (from, to) = base.history_span;
    let days = ((to - from) / 86_400).max(0) as u64;
    if days == 0 {
        return Err(SystemsError::Scenario(format!(
            "scenario `{}` has no whole training day to learn from (history span {from}..{to} s)",
            base.name
        )));
    }
    let d0: SimSeconds = from + (day % days) as i64 * 86_400;
    let mut s = base.clone();
    s.trips = base
        .history
        .iter()
        .filter(|t| t.request_s >= d0 && t.request_s < d0 + 86_400)
        .map(|t| trips::Trip {
            request_s: t.request_s - d0,
            ..*t
        })
        .collect();
    trips::sort_for_replay(&mut s.trips);
    // Everything timed relative to the base's start moves to the episode's: the history
    // (the forecast's calendar) and the resampler's origin-destination pool.
    let shift = |t: &trips::Trip| trips::Trip {
        request_s: t.request_s - d0,
        ..*t
    };
    s.history = base.history.iter().map(shift).collect();
    s.history_span = (from - d0, to - d0);
    s.demand_pool = Some(DemandPool {
        trips: s.trips.clone(),
        from_s: 0,
        to_s: 86_400,
        od: base
            .demand_pool
            .as_ref()
            .map(|p| p.od.iter().map(shift).collect())
            .unwrap_or_default(),
    });
    let when = start + chrono::Duration::seconds(d0);
    c.sim.start = when.format("%Y-%m-%dT%H:%M:%S").to_string();
    if let Some(k) = c.demand.scale {
        s.history_weight = 1.0;
        s.apply_demand_scale(k, &c)?;
    }
    Ok((c, s))
}

/// What training produced.
#[derive(Debug)]
pub struct Trained {
    /// The online network.
    pub model: QModel,
    /// One row per step.
    pub log: Vec<StepLog>,
    /// Episodes (days) simulated.
    pub episodes: u64,
}

/// Trains a Q-network on `base` under `config` for `config.dqn.train_steps` steps.
pub fn train(
    config: &SimConfig,
    base: &Scenario,
    net: &qnet::Config,
    seed: u64,
    mut progress: impl FnMut(u64),
) -> Result<Trained, SystemsError> {
    let trainer = Arc::new(Mutex::new(Trainer::new(&config.dqn, net, seed)?));
    let mut day = 0;
    while !trainer.lock().expect("trainer lock poisoned").done() {
        let (c, s) = episode(config, base, seed, day)?;
        let policy = Dqn::learning(&c, &s, trainer.clone());
        let mut sim = SimulationBuilder::new(&c, &s)
            .policy(Box::new(policy))
            .build()?;
        while !sim.finished() {
            sim.step()?;
            let t = trainer.lock().expect("trainer lock poisoned");
            progress(t.step());
            if t.done() {
                break;
            }
        }
        day += 1;
    }
    let trainer = Arc::try_unwrap(trainer)
        .map_err(|_| SystemsError::Scenario("the training policy outlived its run".into()))?
        .into_inner()
        .expect("trainer lock poisoned");
    Ok(Trained {
        model: trainer.learner.online,
        log: trainer.log,
        episodes: day,
    })
}
