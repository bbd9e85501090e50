//! What the Python environments step: a centralised fleet agent that sends flows of idle
//! vehicles between dispatch regions ([`FleetEnv`]), and the paper's per-vehicle agents
//! ([`agents::VehicleAgents`]).
//!
//! Both drive a [`Simulation`] through [`crate::stepping`] with an
//! [`External`] policy: the agent's orders become ordinary [`DispatchCommand`]s that the
//! Dispatch stage validates, routes and counts as it does any policy's, so a stepped
//! episode is the run `movi run` would make with the same orders. The Python module only
//! converts arrays; every rule (who may move, where a move goes, what it earns) is here.
//!
//! ## The fleet environment
//! One step is one dispatch decision point (`dispatch.cycle_min` after the warm-up). The
//! observation is per region (`dispatch.region_cells` cells a side, row-major from the
//! south-west): idle vehicles, requests in the last forecast horizon, forecast requests,
//! vehicles available now / in 15 / in 30 minutes (where they will be free), and the
//! calendar. The action is a region × region matrix: entry (i, j) asks for that many idle
//! vehicles of region i (lowest ids first) to drive to region j, to the cell of region j
//! with the lowest η (the paper's mismatch placement, as DQN's moves). The diagonal means
//! "stay" and is ignored. What cannot be carried out — more vehicles than region i has
//! idle, a target region the roads do not reach, orders the Dispatch stage drops — is
//! counted in `invalid_commands`. The reward of a step is λ (`dispatch.lambda`) × requests
//! matched during the step − the planned minutes of the moves the step ordered (as RHC's
//! objective prices a dispatch).
//!
//! The observation also carries the vehicle table ([`VehicleTable`]: id, position, region,
//! state, when each vehicle is next free). Besides the flow matrix, [`FleetEnv::step_targets`]
//! takes one target region per vehicle (or none): a vehicle sent to another region goes to
//! its lowest-η cell; an order the Dispatch stage refuses (a vehicle carrying or fetching a
//! passenger) or an unreachable target region is counted in `invalid_commands`.

pub mod agents;

use crate::SimulationBuilder;
use crate::error::SystemsError;
use crate::placement::MismatchMap;
use crate::policies::dqn::features::{self, RegionLayout};
use crate::policies::{External, Mailbox};
use crate::record::Totals;
use crate::sim::Simulation;
use crate::stepping::Pause;
use movi_engine::config::{SimConfig, VehicleStateKind};
use movi_engine::policy::{DispatchCommand, FleetObservation};
use movi_engine::scenario::Scenario;

/// Why an environment call failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EnvError {
    /// The action has the wrong number of entries.
    #[error("action: expected {expected} entries ({what}), got {got}")]
    Shape {
        /// Entries expected.
        expected: usize,
        /// What they are.
        what: String,
        /// Entries given.
        got: usize,
    },
    /// An action entry is not a finite non-negative number (or not an action index).
    #[error("action: {0}")]
    Value(String),
    /// No episode is under way: call reset first (again after the end of a day).
    #[error("the episode has ended (or never started): call reset()")]
    ResetNeeded,
    /// Building or running the simulation failed.
    #[error(transparent)]
    Systems(#[from] SystemsError),
}

impl From<movi_engine::EngineError> for EnvError {
    fn from(e: movi_engine::EngineError) -> Self {
        EnvError::Systems(e.into())
    }
}

/// The simulation of an episode, rebuilt at every reset.
pub(crate) struct Episode {
    pub(crate) config: SimConfig,
    /// A prepared scenario, or None for the synthetic city of each episode's seed.
    fixed: Option<Scenario>,
    pub(crate) scenario: Option<Scenario>,
    pub(crate) sim: Option<Simulation>,
    pub(crate) mailbox: Mailbox,
    pub(crate) done: bool,
    /// The external policy's cycle of the current episode.
    cycle_s: Option<i64>,
}

impl Episode {
    fn new(config: SimConfig, scenario: Option<Scenario>) -> Result<Self, EnvError> {
        config.validate()?;
        Ok(Episode {
            config,
            fixed: scenario,
            scenario: None,
            sim: None,
            mailbox: Mailbox::default(),
            done: true,
            cycle_s: None,
        })
    }

    /// A new simulation with root seed `seed` (the config's if None), driven by an
    /// external policy due every `cycle_s`.
    fn reset(&mut self, seed: Option<u64>, cycle_s: Option<i64>) -> Result<(), EnvError> {
        if let Some(s) = seed {
            self.config.seed = s;
        }
        let scenario = match &self.fixed {
            Some(s) => s.clone(),
            None => Scenario::for_run(&self.config, None)?,
        };
        let (policy, mailbox) = External::new("external", cycle_s);
        let sim = SimulationBuilder::new(&self.config, &scenario)
            .policy(Box::new(policy))
            .build()?;
        self.scenario = Some(scenario);
        self.sim = Some(sim);
        self.mailbox = mailbox;
        self.done = false;
        self.cycle_s = cycle_s;
        Ok(())
    }

    /// The episode's simulation as snapshot bytes (see [`crate::snapshot`]).
    fn snapshot(&mut self) -> Result<Vec<u8>, EnvError> {
        Ok(self.sim()?.snapshot()?.to_bytes())
    }

    /// Replaces the episode's simulation by one restored from [`Episode::snapshot`]'s
    /// bytes (taken in this episode: another seed's or configuration's is refused).
    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let path = std::path::Path::new("<snapshot bytes>");
        let snap = movi_engine::snapshot::Snapshot::from_bytes(bytes, path)?;
        let scenario = self.scenario.as_ref().ok_or(EnvError::ResetNeeded)?;
        let (policy, mailbox) = External::new("external", self.cycle_s);
        let sim = SimulationBuilder::new(&self.config, scenario)
            .policy(Box::new(policy))
            .restore(&snap, path)?;
        self.done = sim.finished();
        self.sim = Some(sim);
        self.mailbox = mailbox;
        Ok(())
    }

    fn sim(&mut self) -> Result<&mut Simulation, EnvError> {
        match (&mut self.sim, self.done) {
            (Some(s), false) => Ok(s),
            _ => Err(EnvError::ResetNeeded),
        }
    }

    /// Runs to the next decision point; marks the episode done at the end.
    fn advance(&mut self) -> Result<Pause, EnvError> {
        let pause = self.sim()?.run_to_decision()?;
        self.done = pause == Pause::Finished;
        Ok(pause)
    }
}

/// What the fleet agent observes, per region (row-major, `rows × cols`).
#[derive(Debug, Clone, PartialEq)]
pub struct RegionObservation {
    /// Idle vehicles.
    pub idle: Vec<f32>,
    /// Requests in the last forecast horizon (`demand.horizon_min`).
    pub recent_demand: Vec<f32>,
    /// Forecast requests over the next forecast horizon.
    pub forecast_demand: Vec<f32>,
    /// Vehicles free now, by where they are free.
    pub available_now: Vec<f32>,
    /// Vehicles free within 15 minutes, by where they will be free.
    pub available_15: Vec<f32>,
    /// Vehicles free within 30 minutes.
    pub available_30: Vec<f32>,
    /// Hour of the day / 24, in [0, 1).
    pub time_of_day: f32,
    /// sin, cos of the weekday and of the hour (as the DQN's calendar planes).
    pub calendar: [f32; 4],
    /// The decision instant, simulated seconds.
    pub now_s: i64,
    /// Every vehicle, by id.
    pub vehicles: VehicleTable,
}

/// The fleet as columns, one entry per vehicle in id order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VehicleTable {
    /// Vehicle ids (`0..fleet`).
    pub id: Vec<u32>,
    /// Positions, local metres (x east, y north).
    pub position: Vec<[f32; 2]>,
    /// Dispatch regions of the positions (the observation maps' and actions' ids).
    pub region: Vec<u32>,
    /// States: 0 idle, 1 dispatched, 2 en route to a pickup, 3 occupied.
    pub state: Vec<u8>,
    /// When each is next free (now if idle), simulated seconds.
    pub available_at_s: Vec<f64>,
}

impl VehicleTable {
    /// The table of a policy observation.
    pub fn of(obs: &FleetObservation<'_>) -> Self {
        let vs = obs.vehicles;
        VehicleTable {
            id: vs.iter().map(|v| v.id).collect(),
            position: vs.iter().map(|v| [v.pos.x, v.pos.y]).collect(),
            region: vs.iter().map(|v| obs.regions.region_of(v.pos)).collect(),
            state: vs.iter().map(|v| v.state.index() as u8).collect(),
            available_at_s: vs.iter().map(|v| v.free_at_s).collect(),
        }
    }
}

impl RegionObservation {
    /// Builds it from a policy's observation (the same maps the DQN's features read).
    pub fn of(obs: &FleetObservation<'_>) -> Self {
        let [forecast, now, in15, in30, idle] = features::raw_maps(obs.regions, obs);
        let mut recent = vec![0f32; obs.regions.len()];
        for (cell, n) in obs.recent_requests_per_cell.iter().enumerate() {
            recent[obs.regions.region_of_cell(cell as u32) as usize] += *n as f32;
        }
        RegionObservation {
            idle,
            recent_demand: recent,
            forecast_demand: forecast,
            available_now: now,
            available_15: in15,
            available_30: in30,
            time_of_day: (obs.calendar.hour / 24.0).clamp(0.0, 1.0 - f32::EPSILON),
            calendar: obs.calendar.cyclic(),
            now_s: obs.now_s,
            vehicles: VehicleTable::of(obs),
        }
    }
}

/// The outcome of one fleet step.
#[derive(Debug, Clone)]
pub struct FleetStep {
    /// The next observation (at the end of the day: the state after the last tick).
    pub obs: RegionObservation,
    /// λ × matched − dispatch minutes over the step.
    pub reward: f64,
    /// Requests matched during the step.
    pub served: u64,
    /// Planned minutes of the moves this step ordered.
    pub dispatch_min: f64,
    /// Moves issued.
    pub moves: u64,
    /// Parts of the action that could not be carried out.
    pub invalid_commands: u64,
    /// The day is over.
    pub terminated: bool,
    /// Running metrics.
    pub totals: Totals,
}

/// The centralised fleet environment (see the module docs).
pub struct FleetEnv {
    episode: Episode,
    layout: Option<RegionLayout>,
    lambda: f64,
    cycle_s: i64,
}

impl FleetEnv {
    /// An environment for `config` on `scenario` (the synthetic city of each episode's
    /// seed if None). Call [`FleetEnv::reset`] before stepping.
    pub fn new(config: SimConfig, scenario: Option<Scenario>) -> Result<Self, EnvError> {
        let lambda = config.dispatch.lambda as f64;
        let cycle_s = config.dispatch.cycle_min.max(1) as i64 * 60;
        Ok(FleetEnv {
            episode: Episode::new(config, scenario)?,
            layout: None,
            lambda,
            cycle_s,
        })
    }

    /// The configuration episodes run with (its seed is the last reset's).
    pub fn config(&self) -> &SimConfig {
        &self.episode.config
    }

    /// Region rows and columns (the observation maps are `rows × cols`, the action
    /// `(rows·cols)²`).
    pub fn shape(&self) -> Result<(usize, usize), EnvError> {
        let regions = match &self.layout {
            Some(l) => l.regions,
            None => {
                let grid = match &self.episode.fixed {
                    Some(s) => s.grid,
                    // The grid only: the city's streets, no demand generated.
                    None => Scenario::synthetic_layout(&self.episode.config)?.3,
                };
                movi_engine::grid::RegionGrid::new(grid, self.episode.config.dispatch.region_cells)
            }
        };
        Ok((regions.rows as usize, regions.cols as usize))
    }

    /// Starts an episode (root seed `seed`, else the config's) and runs it to its first
    /// decision point.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<RegionObservation, EnvError> {
        self.episode.reset(seed, Some(self.cycle_s))?;
        let scenario = self.episode.scenario.as_ref().expect("just reset");
        self.layout = Some(crate::policies::dqn::layout(&self.episode.config, scenario));
        self.episode.advance()?;
        Ok(self.observe())
    }

    fn observe(&mut self) -> RegionObservation {
        let sim = self.episode.sim.as_mut().expect("an episode is under way");
        sim.observe(RegionObservation::of)
    }

    /// Carries out `flow` (row-major `regions × regions`, entries floored to whole
    /// vehicles) and runs to the next decision point.
    pub fn step(&mut self, flow: &[f64]) -> Result<FleetStep, EnvError> {
        let layout = self.layout.as_ref().ok_or(EnvError::ResetNeeded)?;
        let n = layout.regions.len();
        let sim = self.episode.sim()?;
        if flow.len() != n * n {
            return Err(EnvError::Shape {
                expected: n * n,
                what: format!("{n} × {n} regions"),
                got: flow.len(),
            });
        }
        if let Some((k, v)) = flow
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite() || **v < 0.0)
        {
            return Err(EnvError::Value(format!(
                "flow[{}, {}] = {v}: expected a finite number of vehicles ≥ 0",
                k / n,
                k % n
            )));
        }
        let (commands, invalid) = sim.observe(|obs| flow_commands(layout, obs, flow));
        self.carry_out(commands, invalid)
    }

    /// Carries out one order per vehicle (`targets[id]`: a region id, or `None` to leave
    /// it be; its own region: stay) and runs to the next decision point. A vehicle sent
    /// to another region goes to that region's lowest-η cell.
    pub fn step_targets(&mut self, targets: &[Option<usize>]) -> Result<FleetStep, EnvError> {
        let layout = self.layout.as_ref().ok_or(EnvError::ResetNeeded)?;
        let n = layout.regions.len();
        let sim = self.episode.sim()?;
        let fleet = sim.observe(|o| o.vehicles.len());
        if targets.len() != fleet {
            return Err(EnvError::Shape {
                expected: fleet,
                what: "one target per vehicle".into(),
                got: targets.len(),
            });
        }
        if let Some((v, t)) = targets
            .iter()
            .enumerate()
            .find_map(|(v, t)| t.filter(|&t| t >= n).map(|t| (v, t)))
        {
            return Err(EnvError::Value(format!(
                "target of vehicle {v} = {t}: expected a region id in 0..{n} (or none)"
            )));
        }
        let (commands, invalid) = sim.observe(|obs| target_commands(layout, obs, targets));
        self.carry_out(commands, invalid)
    }

    /// Posts `commands`, completes the decision tick, prices the moves it carried out and
    /// runs to the next decision point; `invalid` counts what the action asked for and
    /// could not be ordered.
    fn carry_out(
        &mut self,
        commands: Vec<DispatchCommand>,
        mut invalid: u64,
    ) -> Result<FleetStep, EnvError> {
        let sim = self.episode.sim()?;
        let now = sim.observe(|o| o.now_s) as f64;
        let moves = commands.len() as u64;
        self.episode.mailbox.post(commands);
        let sim = self.episode.sim()?;
        let before = sim.totals();
        // Complete the decision tick, then price the moves it carried out.
        sim.step()?;
        let dispatch_s: f64 = sim.observe(|obs| {
            obs.vehicles
                .iter()
                .filter(|v| v.last_dispatch_s == now && v.state == VehicleStateKind::Dispatched)
                .map(|v| (v.free_at_s - now).max(0.0))
                .sum()
        });
        self.episode.advance()?;
        let sim = self.episode.sim.as_mut().expect("an episode is under way");
        let totals = sim.totals();
        invalid += totals.invalid_commands - before.invalid_commands;
        let served = totals.accepted - before.accepted;
        let dispatch_min = dispatch_s / 60.0;
        Ok(FleetStep {
            obs: self.observe(),
            reward: self.lambda * served as f64 - dispatch_min,
            served,
            dispatch_min,
            moves,
            invalid_commands: invalid,
            terminated: self.episode.done,
            totals,
        })
    }

    /// Whether the episode has ended.
    pub fn terminated(&self) -> bool {
        self.episode.done
    }

    /// The current state (at a decision point) as bytes, for [`FleetEnv::restore`]:
    /// planning and rollouts from a state.
    pub fn snapshot(&mut self) -> Result<Vec<u8>, EnvError> {
        self.episode.snapshot()
    }

    /// Goes back to a state [`FleetEnv::snapshot`] returned in this episode.
    pub fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        self.episode.restore(bytes)
    }
}

/// The commands per-vehicle targets ask for, and how many cannot be ordered (a target
/// region the roads do not reach). Whether the vehicle may be dispatched is the Dispatch
/// stage's to decide (it counts what it drops).
fn target_commands(
    layout: &RegionLayout,
    obs: &FleetObservation<'_>,
    targets: &[Option<usize>],
) -> (Vec<DispatchCommand>, u64) {
    let mut mismatch = MismatchMap::new(obs.idle_per_cell, obs.forecast_per_cell);
    let mut commands = Vec::new();
    let mut invalid = 0u64;
    for (v, target) in obs.vehicles.iter().zip(targets) {
        let Some(j) = *target else { continue };
        if j == layout.regions.region_of(v.pos) as usize {
            continue;
        }
        if layout.table_index[j].is_none() {
            invalid += 1;
            continue;
        }
        let Some(dst) = mismatch.target_cell(&layout.regions.cells_of(j as u32)) else {
            invalid += 1;
            continue;
        };
        // η counts idle vehicles: only an idle vehicle's move changes the supply.
        if v.state == VehicleStateKind::Idle {
            mismatch.move_vehicle(v.cell, dst);
        }
        commands.push(DispatchCommand {
            vehicle: v.id,
            target: obs.grid.center(dst),
        });
    }
    (commands, invalid)
}

/// The commands a flow matrix asks for, and how many of its vehicles cannot be sent.
fn flow_commands(
    layout: &RegionLayout,
    obs: &FleetObservation<'_>,
    flow: &[f64],
) -> (Vec<DispatchCommand>, u64) {
    let n = layout.regions.len();
    let mut idle: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (k, v) in obs.vehicles.iter().enumerate() {
        if v.state == VehicleStateKind::Idle {
            idle[layout.regions.region_of(v.pos) as usize].push(k);
        }
    }
    let mut mismatch = MismatchMap::new(obs.idle_per_cell, obs.forecast_per_cell);
    let mut next = vec![0usize; n];
    let mut commands = Vec::new();
    let mut invalid = 0u64;
    for i in 0..n {
        for j in 0..n {
            let want = flow[i * n + j].floor() as u64;
            if i == j || want == 0 {
                continue;
            }
            if layout.table_index[j].is_none() {
                invalid += want;
                continue;
            }
            let cells = layout.regions.cells_of(j as u32);
            let go = want.min((idle[i].len() - next[i]) as u64);
            invalid += want - go;
            for _ in 0..go {
                let k = idle[i][next[i]];
                let Some(dst) = mismatch.target_cell(&cells) else {
                    invalid += 1;
                    continue;
                };
                next[i] += 1;
                let v = obs.vehicles[k];
                mismatch.move_vehicle(v.cell, dst);
                commands.push(DispatchCommand {
                    vehicle: v.id,
                    target: obs.grid.center(dst),
                });
            }
        }
    }
    (commands, invalid)
}
