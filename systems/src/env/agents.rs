//! The paper's per-vehicle agents: at every tick after the warm-up, the idle vehicles that
//! have not decided for `dqn.action_cycle_min` minutes are due; each observes the DQN's
//! feature planes around its region and picks one of the 15 × 15 moves.
//!
//! Everything a Python agent sees is built by the code the `dqn` policy uses
//! ([`crate::policies::dqn::features`]): the five region maps ([`features::raw_maps`],
//! scaled by `dqn.feature_scale`), the padded canvas of 15 main planes and its 23 × 23
//! crops, the 11 auxiliary planes and the sensible-move mask (the action mask). A move goes
//! to the cell of the target region with the lowest η, as DQN's. A masked move counts as
//! an invalid command and the vehicle stays. Rewards are training's ([`reward::Ledger`]):
//! λ per pickup − dispatch minutes between a vehicle's decisions, given when the vehicle
//! next decides (or at the end of the day).
//!
//! By default all due vehicles observe the maps as they were at the start of the tick (the
//! parallel view) and act together. With `sequential` (the `dqn` policy's way, Algorithm 2
//! of the paper) the due vehicles of a tick decide one after another in id order: each
//! [`VehicleAgents::step`] takes one vehicle's action, applies its move to the supply and
//! idle maps ([`features::apply_move`], the `dqn` policy's exact update) and shows the next
//! vehicle the updated planes; the simulation advances once the tick's last vehicle has
//! decided. Greedy picks over these planes are the `dqn` exact mode's decisions.

use super::{EnvError, Episode};
use crate::placement::MismatchMap;
use crate::policies::dqn::features::{
    self, Canvas, RegionLayout, RegionMaps, Scaling, write_aux_planes,
};
use crate::policies::dqn::{network, reward};
use crate::stepping::Pause;
use movi_engine::components::VehicleId;
use movi_engine::config::{SimConfig, VehicleStateKind};
use movi_engine::policy::DispatchCommand;
use movi_engine::scenario::Scenario;
use movi_engine::travel_time::CongestedRoadTimes;
use movi_models::qnet::{ACTIONS, AUX_PLANES, MAIN_PLANES, MAIN_SIDE, STAY};

/// Floats of a vehicle's main planes (15 × 23 × 23).
pub const MAIN_LEN: usize = MAIN_PLANES.len() * MAIN_SIDE * MAIN_SIDE;
/// Floats of a vehicle's auxiliary planes (11 × 15 × 15).
pub const AUX_LEN: usize = AUX_PLANES.len() * ACTIONS;

/// A vehicle due to decide.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agent {
    /// The vehicle.
    pub vehicle: VehicleId,
    /// Its region.
    pub region: usize,
    /// Its cell.
    pub cell: u32,
    /// Its reward since its previous decision (0 at its first).
    pub reward: f32,
}

/// The state of a decision point: the due vehicles and the features they read.
struct Decision {
    now_s: f64,
    agents: Vec<Agent>,
    /// The first agent still to decide (sequential mode; 0 in the parallel one).
    next: usize,
    /// The maps the canvas shows (updated by each move in sequential mode).
    maps: RegionMaps,
    factor: f32,
    /// The tick's orders so far, and what could not be carried out.
    commands: Vec<DispatchCommand>,
    invalid: u64,
    canvas: Canvas,
    calendar: [f32; 4],
    mismatch: MismatchMap,
    /// The sensible moves of each region holding a due vehicle.
    sensible: Vec<Option<[bool; ACTIONS]>>,
}

/// The outcome of one agents step.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentsStep {
    /// Moves issued (in sequential mode: by this step's vehicle).
    pub moves: u64,
    /// Masked moves (the vehicle stays) and orders the Dispatch stage dropped.
    pub invalid_commands: u64,
    /// Whether the simulation advanced (always in parallel mode; in sequential mode after
    /// the tick's last vehicle).
    pub advanced: bool,
    /// The tick's orders, as the Dispatch stage received them (when it advanced).
    pub commands: Vec<DispatchCommand>,
    /// The day is over; `final_rewards` holds what the last deciders earned since.
    pub terminated: bool,
    /// At the end of the day: (vehicle, reward since its last decision) of the vehicles
    /// that decided at the last decision point.
    pub final_rewards: Vec<(VehicleId, f32)>,
}

/// The per-vehicle environment (see the module docs).
pub struct VehicleAgents {
    episode: Episode,
    layout: Option<RegionLayout>,
    reachable: Vec<bool>,
    scaling: Scaling,
    congestion: Option<CongestedRoadTimes>,
    lambda: f32,
    action_cycle_s: f64,
    max_move_s: f32,
    last_decision: Vec<f64>,
    ledger: reward::Ledger<()>,
    decision: Option<Decision>,
    last_deciders: Vec<VehicleId>,
    sequential: bool,
}

impl VehicleAgents {
    /// Agents for `config` on `scenario` (the synthetic city of each episode's seed if
    /// None), acting together at each tick (see [`VehicleAgents::sequential`]). Call
    /// [`VehicleAgents::reset`] first.
    pub fn new(config: SimConfig, scenario: Option<Scenario>) -> Result<Self, EnvError> {
        let scaling = Scaling::of(config.dqn.feature_scale, config.dqn.feature_constant);
        Ok(VehicleAgents {
            lambda: config.dispatch.lambda,
            action_cycle_s: config.dqn.action_cycle_min as f64 * 60.0,
            max_move_s: network::max_move_min(&config) * 60.0,
            episode: Episode::new(config, scenario)?,
            layout: None,
            reachable: Vec::new(),
            scaling,
            congestion: None,
            last_decision: Vec::new(),
            ledger: reward::Ledger::default(),
            decision: None,
            last_deciders: Vec::new(),
            sequential: false,
        })
    }

    /// The same agents deciding one after another within a tick, each seeing the maps
    /// updated by the moves before it (the module docs).
    pub fn sequential(mut self, on: bool) -> Self {
        self.sequential = on;
        self
    }

    /// The fleet size (agents are vehicles `0..fleet`).
    pub fn fleet(&self) -> usize {
        self.episode.config.fleet.size as usize
    }

    /// Starts an episode and runs it to the first tick with a vehicle due.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<(), EnvError> {
        self.episode.reset(seed, None)?;
        let config = &self.episode.config;
        let scenario = self.episode.scenario.as_ref().expect("just reset");
        let layout = crate::policies::dqn::layout(config, scenario);
        self.reachable = layout.table_index.iter().map(|i| i.is_some()).collect();
        self.layout = Some(layout);
        self.congestion = Some(match scenario.router(config) {
            Ok(router) => scenario.leg_profile(&router, config),
            Err(_) => scenario.travel_times.clone(),
        });
        self.last_decision = vec![f64::NEG_INFINITY; self.fleet()];
        self.ledger = reward::Ledger::default();
        self.decision = None;
        self.last_deciders.clear();
        self.advance()
    }

    /// Runs to the next tick at which a vehicle is due (every tick after the warm-up is a
    /// decision point for the ledger), or to the end.
    fn advance(&mut self) -> Result<(), EnvError> {
        self.decision = None;
        loop {
            if self.episode.advance()? == Pause::Finished {
                return Ok(());
            }
            let layout = self.layout.as_ref().expect("reset builds the layout");
            let congestion = self.congestion.as_ref().expect("reset builds it");
            let (reachable, scaling) = (&self.reachable, self.scaling);
            let (ledger, last) = (&mut self.ledger, &self.last_decision);
            let (lambda, cycle, max_move_s) = (self.lambda, self.action_cycle_s, self.max_move_s);
            let sim = self.episode.sim.as_mut().expect("an episode is under way");
            let decision = sim.observe(|obs| {
                let now = obs.now_s as f64;
                ledger.observe(now, obs.vehicles);
                let agents: Vec<Agent> = obs
                    .vehicles
                    .iter()
                    .filter(|v| {
                        v.state == VehicleStateKind::Idle
                            && now
                                - last
                                    .get(v.id as usize)
                                    .copied()
                                    .unwrap_or(f64::NEG_INFINITY)
                                >= cycle
                    })
                    .map(|v| Agent {
                        vehicle: v.id,
                        region: layout.regions.region_of(v.pos) as usize,
                        cell: v.cell,
                        reward: open_reward(ledger, v.id as usize, lambda),
                    })
                    .collect();
                if agents.is_empty() {
                    return None;
                }
                let maps =
                    RegionMaps::new(features::raw_maps(&layout.regions, obs), reachable, scaling);
                let factor = congestion.factor(obs.calendar.hour);
                // Vehicles of a region share its moves: one sensibility pass per region.
                let mut sensible = vec![None; layout.regions.len()];
                for a in &agents {
                    sensible[a.region]
                        .get_or_insert_with(|| layout.sensible(a.region, factor, max_move_s));
                }
                Some(Decision {
                    now_s: now,
                    agents,
                    next: 0,
                    canvas: Canvas::build(&maps, layout.rows, layout.cols),
                    maps,
                    factor,
                    commands: Vec::new(),
                    invalid: 0,
                    calendar: obs.calendar.cyclic(),
                    mismatch: MismatchMap::new(obs.idle_per_cell, obs.forecast_per_cell),
                    sensible,
                })
            });
            if decision.is_some() {
                self.decision = decision;
                return Ok(());
            }
        }
    }

    /// The vehicles to decide now, in id order (in sequential mode the one whose turn it
    /// is; empty once the day is over).
    pub fn agents(&self) -> &[Agent] {
        self.decision.as_ref().map_or(&[], |d| {
            if self.sequential {
                &d.agents[d.next..d.next + 1]
            } else {
                &d.agents
            }
        })
    }

    /// Whether the episode has ended.
    pub fn terminated(&self) -> bool {
        self.episode.done
    }

    /// Appends the observation of every due vehicle, in agent order: its main planes
    /// (`MAIN_LEN` floats, plane-major 15 × 23 × 23) to `main`, auxiliary planes
    /// (`AUX_LEN`, 11 × 15 × 15) to `aux`, and its sensible moves (225, 1 = sensible) to
    /// `mask`. Nothing is appended after the end of the day.
    pub fn observe_all(&self, main: &mut Vec<f32>, aux: &mut Vec<f32>, mask: &mut Vec<i8>) {
        let (Some(d), Some(layout)) = (self.decision.as_ref(), self.layout.as_ref()) else {
            return;
        };
        let agents = self.agents();
        let n = agents.len();
        main.reserve(n * MAIN_LEN);
        aux.reserve(n * AUX_LEN);
        mask.reserve(n * ACTIONS);
        for a in agents {
            let (row, col) = layout.row_col(a.region);
            d.canvas.append_crop(row, col, main);
            let sensible = d.sensible[a.region]
                .as_ref()
                .expect("filled for every agent");
            let start = aux.len();
            aux.resize(start + AUX_LEN, 0.0);
            write_aux_planes(layout, a.region, d.calendar, sensible, &mut aux[start..]);
            mask.extend(sensible.iter().map(|&s| s as i8));
        }
    }

    /// Carries out one action per vehicle of [`VehicleAgents::agents`] (`actions[k]` for
    /// the `k`-th; `None`: it stays) and runs to the next tick with a vehicle due (in
    /// sequential mode: shows the tick's next vehicle the updated maps, or runs on after
    /// the last).
    pub fn step(&mut self, actions: &[Option<usize>]) -> Result<AgentsStep, EnvError> {
        let expected = self.agents().len();
        let mut d = self.decision.take().ok_or(EnvError::ResetNeeded)?;
        if actions.len() != expected {
            self.decision = Some(d);
            return Err(EnvError::Shape {
                expected,
                what: "one per agent due".into(),
                got: actions.len(),
            });
        }
        if let Some(a) = actions.iter().flatten().find(|a| **a >= ACTIONS) {
            self.decision = Some(d);
            return Err(EnvError::Value(format!(
                "move {a}: expected an index in 0..{ACTIONS}"
            )));
        }
        let (before_moves, before_invalid) = (d.commands.len(), d.invalid);
        for (k, action) in actions.iter().enumerate() {
            let agent = d.agents[d.next + k];
            self.decide(&mut d, agent, action.unwrap_or(STAY));
        }
        d.next += actions.len();
        let moves = (d.commands.len() - before_moves) as u64;
        let mut invalid = d.invalid - before_invalid;
        if d.next < d.agents.len() {
            self.decision = Some(d);
            return Ok(AgentsStep {
                moves,
                invalid_commands: invalid,
                advanced: false,
                commands: Vec::new(),
                terminated: false,
                final_rewards: Vec::new(),
            });
        }
        let commands = std::mem::take(&mut d.commands);
        self.episode.mailbox.post(commands.clone());
        let before = self.episode.sim()?.totals().invalid_commands;
        self.last_deciders = d.agents.iter().map(|a| a.vehicle).collect();
        self.advance()?;
        let sim = self.episode.sim.as_ref().expect("an episode is under way");
        invalid += sim.totals().invalid_commands - before;
        let terminated = self.episode.done;
        let final_rewards = if terminated {
            self.last_deciders
                .iter()
                .map(|&v| (v, open_reward(&self.ledger, v as usize, self.lambda)))
                .collect()
        } else {
            Vec::new()
        };
        Ok(AgentsStep {
            moves,
            invalid_commands: invalid,
            advanced: true,
            commands,
            terminated,
            final_rewards,
        })
    }

    /// One vehicle's decision: a masked move is invalid (it stays); a move goes to the
    /// target region's lowest-η cell and, in sequential mode, updates the maps the next
    /// vehicle reads.
    fn decide(&mut self, d: &mut Decision, agent: Agent, action: usize) {
        let layout = self.layout.as_ref().expect("reset builds the layout");
        let vid = agent.vehicle as usize;
        self.last_decision[vid] = d.now_s;
        let sensible = d.sensible[agent.region].expect("filled for every agent");
        let action = if sensible[action] {
            action
        } else {
            d.invalid += 1;
            STAY
        };
        self.ledger.decide(vid, d.now_s, (), action);
        if action == STAY {
            return;
        }
        let target = layout
            .target(agent.region, action)
            .expect("sensible moves stay on the map");
        let Some(dst) = d
            .mismatch
            .target_cell(&layout.regions.cells_of(target as u32))
        else {
            return;
        };
        d.mismatch.move_vehicle(agent.cell, dst);
        d.commands.push(DispatchCommand {
            vehicle: agent.vehicle,
            target: self
                .episode
                .scenario
                .as_ref()
                .expect("an episode is under way")
                .grid
                .center(dst),
        });
        self.ledger.dispatched(vid, d.now_s);
        if self.sequential {
            features::apply_move(
                &mut d.maps,
                layout,
                agent.region,
                target,
                d.factor,
                |_, _, _| {},
            );
            let moved = &features::MOVED_FEATURES;
            d.canvas.refill(&d.maps, layout.rows, layout.cols, moved);
        }
    }
}

/// What `vehicle` has earned since its open decision (0 without one): training's reward.
fn open_reward(ledger: &reward::Ledger<()>, vehicle: usize, lambda: f32) -> f32 {
    ledger
        .open
        .get(vehicle)
        .and_then(|o| o.as_ref())
        .map_or(0.0, |o| {
            reward::Closed {
                state: (),
                action: o.action,
                pickups: o.pickups,
                dispatch_s: o.dispatch_s,
                minutes: 0.0,
            }
            .reward(lambda)
        })
}
