//! `movi train dqn`: Double DQN on simulated days.
//!
//! The learning policy acts in ordinary simulations — one day per episode, each with its
//! own demand (synthetic days with seeds no evaluation uses, or the training days of a
//! prepared scenario) — and takes one gradient step per simulation step once the replay
//! memory holds `dqn.learn_start` transitions. ε decays linearly from `dqn.epsilon_start`
//! to `dqn.epsilon_end` over `dqn.epsilon_steps`; α, the probability that a due vehicle
//! acts (one that does not stays for its action cycle), rises from `dqn.alpha_start` to 1
//! over `dqn.alpha_steps` (the paper: 0.3 → 1 over 5000 steps). Everything random comes
//! from the run seed — replay sampling and the acting draws from the trainer's own
//! streams — so the same seed gives the same weights, and a training resumed from a
//! checkpoint ([`super::resume`]) the same weights as one never interrupted.

use super::Dqn;
use super::resume::{EpisodeOrders, PolicySnapshot, TrainingState, differing_fields};
use crate::error::SystemsError;
use crate::sim::SimulationBuilder;
use movi_engine::clock::SimSeconds;
use movi_engine::config::{DqnConfig, SimConfig};
use movi_engine::policy::DispatchCommand;
use movi_engine::scenario::{DemandPool, Scenario};
use movi_engine::trips;
use movi_models::dqn::{DqnLearner, ReplayBuffer};
use movi_models::qnet::{self, QModel};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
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
    /// The probability that a due vehicle acts.
    pub alpha: f64,
    /// Transitions in the replay memory.
    pub replay: usize,
    /// Vehicles that acted this step.
    pub decisions: u64,
    /// Vehicles due this step that sat their action cycle out (α).
    pub sat_out: u64,
}

/// The learner, its memory and its schedules, shared with the acting policy.
pub struct Trainer {
    /// Online and target networks.
    pub learner: DqnLearner,
    /// The replay memory.
    pub replay: ReplayBuffer,
    rng: ChaCha8Rng,
    /// The acting policy's α and ε draws (its own stream, so a resumed episode replaying
    /// recorded orders leaves it where it was).
    pub(crate) act_rng: ChaCha8Rng,
    step: u64,
    log: Vec<StepLog>,
    cfg: DqnConfig,
    /// Write a resumable state every this many steps (0: never).
    pub(crate) checkpoint_every: u64,
    /// The acting policy's state at the step just taken, when a checkpoint is due.
    pub(crate) snapshot: Option<PolicySnapshot>,
    /// The episode's dispatch orders so far.
    pub(crate) episode_commands: Vec<(i64, DispatchCommand)>,
    /// Acted and sat-out vehicles of the step under way.
    pub(crate) tick_counts: (u64, u64),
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
            act_rng: ChaCha8Rng::seed_from_u64(seed ^ 0xac7_5eed),
            step: 0,
            log: Vec::new(),
            cfg: cfg.clone(),
            checkpoint_every: 0,
            snapshot: None,
            episode_commands: Vec::new(),
            tick_counts: (0, 0),
        })
    }

    /// Whether the step just taken should be saved.
    pub(crate) fn wants_snapshot(&self) -> bool {
        self.checkpoint_every > 0
            && (self.step.is_multiple_of(self.checkpoint_every) || self.done())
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
            decisions: self.tick_counts.0,
            sat_out: self.tick_counts.1,
        });
        self.tick_counts = (0, 0);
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

/// Checkpointing of a training.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Checkpointing {
    /// Write the resumable state every this many steps and at the end (0: never).
    pub every: u64,
    /// Where (`FILE.state`, see [`super::resume::state_path`]).
    pub path: Option<PathBuf>,
    /// Continue from the state at `path` instead of starting afresh.
    pub resume: bool,
}

/// Trains a Q-network on `base` under `config` for `config.dqn.train_steps` steps.
pub fn train(
    config: &SimConfig,
    base: &Scenario,
    net: &qnet::Config,
    seed: u64,
    progress: impl FnMut(u64),
) -> Result<Trained, SystemsError> {
    train_with(config, base, net, seed, &Checkpointing::default(), progress)
}

fn restore(
    config: &SimConfig,
    net: &qnet::Config,
    seed: u64,
    state: TrainingState,
) -> Result<(Trainer, u64, PolicySnapshot, EpisodeOrders), SystemsError> {
    let mut differ = differing_fields(&state.config_toml, &config.to_toml_string());
    if state.seed != seed {
        differ.push(format!("seed (state: {}, now: {seed})", state.seed));
    }
    let net_now = serde_json::to_value(net).expect("the network config serialises");
    if state.net != net_now {
        differ.push(format!("network (state: {}, now: {net_now})", state.net));
    }
    if !differ.is_empty() {
        return Err(SystemsError::Scenario(format!(
            "--resume: the training state was made with another configuration; differing: {}",
            differ.join(", ")
        )));
    }
    let mut t = Trainer::new(&config.dqn, net, seed)?;
    t.learner.import(&state.learner)?;
    t.replay = ReplayBuffer::from_bytes(&state.replay)?;
    t.rng = state.rng;
    t.act_rng = state.act_rng;
    t.step = state.step;
    t.log = state.log;
    Ok((t, state.day, state.policy, state.commands))
}

fn save(
    path: &std::path::Path,
    config: &SimConfig,
    net: &qnet::Config,
    seed: u64,
    day: u64,
    t: &Trainer,
    policy: PolicySnapshot,
) -> Result<(), SystemsError> {
    TrainingState {
        config_toml: config.to_toml_string(),
        seed,
        net: serde_json::to_value(net).expect("the network config serialises"),
        step: t.step,
        day,
        rng: t.rng.clone(),
        act_rng: t.act_rng.clone(),
        learner: t.learner.export()?,
        replay: t.replay.to_bytes(),
        log: t.log.clone(),
        policy,
        commands: t.episode_commands.clone(),
    }
    .write(path)
}

/// [`train`], writing a resumable state as `checkpoints` says, or resuming from one.
pub fn train_with(
    config: &SimConfig,
    base: &Scenario,
    net: &qnet::Config,
    seed: u64,
    checkpoints: &Checkpointing,
    mut progress: impl FnMut(u64),
) -> Result<Trained, SystemsError> {
    let no_path = || SystemsError::Scenario("checkpointing needs a state path".into());
    let (mut trainer, mut day, mut resuming) = if checkpoints.resume {
        let path = checkpoints.path.as_ref().ok_or_else(no_path)?;
        let (t, day, snap, commands) = restore(config, net, seed, TrainingState::read(path)?)?;
        (t, day, Some((snap, commands)))
    } else {
        (Trainer::new(&config.dqn, net, seed)?, 0, None)
    };
    trainer.checkpoint_every = checkpoints.every;
    if trainer.checkpoint_every > 0 && checkpoints.path.is_none() {
        return Err(no_path());
    }
    let trainer = Arc::new(Mutex::new(trainer));
    while !trainer.lock().expect("trainer lock poisoned").done() {
        let (c, s) = episode(config, base, seed, day)?;
        trainer
            .lock()
            .expect("trainer lock poisoned")
            .episode_commands
            .clear();
        let policy = match resuming.take() {
            Some((snap, commands)) => Dqn::resuming(&c, &s, trainer.clone(), snap, commands),
            None => Dqn::learning(&c, &s, trainer.clone()),
        };
        let mut sim = SimulationBuilder::new(&c, &s)
            .policy(Box::new(policy))
            .build()?;
        while !sim.finished() {
            sim.step()?;
            let mut t = trainer.lock().expect("trainer lock poisoned");
            progress(t.step());
            if let Some(snap) = t.snapshot.take() {
                let path = checkpoints.path.as_ref().ok_or_else(no_path)?;
                save(path, config, net, seed, day, &t, snap)?;
            }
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
