//! Building a world from a scenario and running it: the headless driver.
//!
//! [`SimulationBuilder`] spawns the vehicles and grid cells, inserts the resources, and
//! builds the [`Tick`] schedule: the [`Stage`] sets chained once, every system in its set,
//! ambiguity detection at error level (so a missing ordering constraint fails the build
//! instead of surfacing as a rare nondeterminism). [`Simulation::run`] is the plain loop
//! of the bevy_ecs examples: run the schedule, advance the clock, repeat. The tick is two
//! schedules back to back (mechanics, then Dispatch and Record), so a caller outside the
//! loop can stop at the decision point in between ([`crate::stepping`]).

use crate::dispatch::dispatch;
use crate::error::SystemsError;
use crate::infer_demand::{ForecastCadence, infer_demand};
use crate::load_requests::load_requests;
use crate::matching::match_requests;
use crate::movement::{PositionReaders, move_vehicles};
use crate::record::{OutputMode, RecordOutcome, Recorder, RunLabels, Writers, record};
use crate::resources::{
    MatchIndex, NewRequests, RideRoutes, Routing, RunFault, Settings, Space, TripFeed,
    VehicleEntities,
};
use bevy_ecs::message::{MessageRegistry, message_update_system};
use bevy_ecs::prelude::*;
use bevy_ecs::schedule::{LogLevel, ScheduleBuildSettings};
use glam::Vec2;
use movi_engine::clock::SimClock;
use movi_engine::components::{Cell, Motion, Position, Vehicle, VehicleStatus};
use movi_engine::config::{InitialPlacement, SimConfig};
use movi_engine::demand::{Demand, DemandMaps, DemandModel};
use movi_engine::events::*;
use movi_engine::grid::RegionGrid;
use movi_engine::movement::{MovementModel, Router};
use movi_engine::policy::{DispatchPolicy, Policy};
use movi_engine::rng::{DispatchRng, SimRng};
use movi_engine::scenario::Scenario;
use movi_engine::spatial::BucketIndex;
use movi_engine::stage::{Stage, Tick};
use movi_engine::travel_time::{TravelTimeProvider, TravelTimes};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Largest side of a matching-index bucket, metres.
const MATCH_BUCKET_M: f32 = 500.0;

/// Smallest side of a matching-index bucket, metres.
const MATCH_BUCKET_MIN_M: f32 = 150.0;

/// Side of the matching index's buckets for `fleet` vehicles over `area_m2`: about one
/// vehicle per bucket (three times the mean spacing), between 150 and 500 m. A fixed 500 m
/// made each nearest-vehicle search scan k times more vehicles at k times the density
/// (matching grew 18–21× from 1× to 10× the paper's city, `benches/scaling.sh`). The answer
/// does not depend on the size: the search is exact and ties go to the smaller id.
fn match_bucket_m(fleet: usize, area_m2: f32) -> f32 {
    let spacing = (area_m2 / fleet.max(1) as f32).sqrt();
    (3.0 * spacing).clamp(MATCH_BUCKET_MIN_M, MATCH_BUCKET_M)
}

/// `n` positions of uniformly drawn road nodes, or without a road network of uniformly
/// drawn land cells' centres.
fn random_positions(
    router: &Router,
    scenario: &Scenario,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec2> {
    let places: Vec<Vec2> = match router.network() {
        Some(net) => net.graph().node_weights().map(|n| n.pos).collect(),
        None => {
            let land = scenario.land_cells();
            (0..scenario.grid.len() as u32)
                .filter(|&c| land[c as usize])
                .map(|c| scenario.grid.center(c))
                .collect()
        }
    };
    if places.is_empty() {
        return vec![scenario.grid.center(0); n];
    }
    (0..n)
        .map(|_| places[rng.random_range(0..places.len())])
        .collect()
}

/// An empty tick schedule with ambiguity detection at error level.
fn tick_schedule() -> Schedule {
    let mut schedule = Schedule::new(Tick);
    schedule.set_build_settings(ScheduleBuildSettings {
        ambiguity_detection: LogLevel::Error,
        ..Default::default()
    });
    schedule
}

/// Assembles a [`Simulation`].
pub struct SimulationBuilder<'a> {
    config: &'a SimConfig,
    scenario: &'a Scenario,
    policy: Option<Box<dyn DispatchPolicy>>,
    demand: Option<Box<dyn DemandModel>>,
    travel: Option<Box<dyn TravelTimeProvider>>,
    out_dir: Option<PathBuf>,
    output_mode: OutputMode,
}

impl<'a> SimulationBuilder<'a> {
    /// A builder for `scenario` under `config` (the policy defaults to `config.dispatch.policy`).
    pub fn new(config: &'a SimConfig, scenario: &'a Scenario) -> Self {
        SimulationBuilder {
            config,
            scenario,
            policy: None,
            demand: None,
            travel: None,
            out_dir: None,
            output_mode: OutputMode::Direct,
        }
    }

    /// How the output tables are opened (default: straight to Parquet; spooled tables
    /// let [`Simulation::snapshot`] mark where they are).
    pub fn output_mode(mut self, mode: OutputMode) -> Self {
        self.output_mode = mode;
        self
    }

    /// The snapshot header of the simulation this builder makes (tick and body aside).
    pub(crate) fn identity(&self) -> movi_engine::snapshot::SnapshotHeader {
        let policy = match &self.policy {
            Some(p) => p.name(),
            None => self.config.dispatch.policy.as_str(),
        };
        crate::snapshot::identity(self.config, self.scenario, policy)
    }

    /// Uses this policy instead of building `config.dispatch.policy` by name.
    pub fn policy(mut self, policy: Box<dyn DispatchPolicy>) -> Self {
        self.policy = Some(policy);
        self
    }

    /// Uses this demand model instead of the historical average of the scenario's history.
    pub fn demand_model(mut self, model: Box<dyn DemandModel>) -> Self {
        self.demand = Some(model);
        self
    }

    /// Uses this travel-time provider instead of the scenario's congested road times.
    pub fn travel_times(mut self, provider: Box<dyn TravelTimeProvider>) -> Self {
        self.travel = Some(provider);
        self
    }

    /// Streams result tables into `dir` (which must exist).
    pub fn output_dir(mut self, dir: &Path) -> Self {
        self.out_dir = Some(dir.to_path_buf());
        self
    }

    /// Builds the world and the schedule.
    pub fn build(self) -> Result<Simulation, SystemsError> {
        let config = self.config;
        config.validate()?;
        let scenario = self.scenario;
        let start = config.start_time()?;
        let dt = config.sim.step_s as i64;
        let end = config.sim.duration_min as i64 * 60;
        let clock = SimClock::new(start, dt, end, config.sim.warmup_min as i64 * 60);
        // The movement model first: a road model on a scenario without roads is an error
        // before any policy builds its tables.
        let router = scenario.router(config)?;
        let policy = match self.policy {
            Some(p) => p,
            None => crate::policies::build(&config.dispatch.policy, config, scenario)?,
        };
        let grid = scenario.grid;
        let regions = RegionGrid::new(grid, config.dispatch.region_cells);
        // Counted first, so that the copy is one allocation: collected from the filter, the
        // vector grew by doubling, and at ten times the paper's city (4 M trips, 160 MB)
        // its reallocations and their page faults were 87 samples of 3 800 (2 of 335 at 1×).
        let in_run = |t: &&movi_engine::trips::Trip| t.request_s >= 0 && t.request_s < end;
        let mut trips = Vec::with_capacity(scenario.trips.iter().filter(in_run).count());
        trips.extend(scenario.trips.iter().filter(in_run).copied());
        if let Some(w) = trips
            .windows(2)
            .find(|w| (w[0].request_s, w[0].id) > (w[1].request_s, w[1].id))
        {
            return Err(SystemsError::Scenario(format!(
                "trips are not in replay order: {} at {} s precedes {} at {} s",
                w[0].id, w[0].request_s, w[1].id, w[1].request_s
            )));
        }

        let mut world = World::new();
        let root = SimRng::new(config.seed);
        let fleet = config.fleet.size as usize;
        let positions: Vec<Vec2> = match config.fleet.initial {
            InitialPlacement::FirstRequests => {
                let mut p: Vec<Vec2> = trips.iter().take(fleet).map(|t| t.origin).collect();
                // Fewer requests than vehicles: the rest start on random road nodes.
                let missing = fleet - p.len();
                p.extend(random_positions(
                    &router,
                    scenario,
                    missing,
                    &mut root.stream("fleet.initial"),
                ));
                p
            }
            InitialPlacement::UniformNodes => {
                random_positions(&router, scenario, fleet, &mut root.stream("fleet.initial"))
            }
        };
        let ids: Vec<Entity> = positions
            .iter()
            .enumerate()
            .map(|(i, &p)| {
                world
                    .spawn((
                        Vehicle { id: i as u32 },
                        Position(p),
                        VehicleStatus::idle(p, 0.0),
                        Motion(None),
                    ))
                    .id()
            })
            .collect();
        for id in 0..grid.len() as u32 {
            world.spawn((Cell {
                id,
                center: grid.center(id),
            },));
        }

        let writers = match &self.out_dir {
            Some(dir) => Some(Writers::create(
                dir,
                &config.output,
                scenario.zones.as_ref().map(|z| z.cell_zone.clone()),
                policy.name(),
                &self.output_mode,
            )?),
            None => None,
        };
        // Unless the caller plugged models in, `models.demand` / `models.eta` choose them.
        let demand = match self.demand {
            Some(d) => d,
            None => crate::learned::demand_model(config, scenario)?,
        };
        let travel = match self.travel {
            Some(t) => t,
            None => crate::learned::travel_times(config, scenario)?,
        };
        let labels = RunLabels {
            scenario: scenario.name.clone(),
            policy: policy.name().to_string(),
            seed: config.seed,
            parameters: policy.parameters(),
            duration_min: config.sim.duration_min,
            warmup_min: config.sim.warmup_min,
        };
        let identity = crate::snapshot::identity(config, scenario, policy.name());
        let demand_name = demand.name().to_string();
        let travel_name = travel.name().to_string();

        world.insert_resource(Recorder::new(
            &clock,
            fleet,
            config.output.timeseries_bin_min as i64 * 60,
            writers,
        ));
        world.insert_resource(DemandMaps::new(
            grid.len(),
            config.demand.horizon_min as i64 * 60,
            config.dispatch.cycle_min as i64 * 60,
            config.dispatch.horizon as usize + 1,
        ));
        world.insert_resource(ForecastCadence {
            update_s: config.demand.update_min as i64 * 60,
            read: policy.reads_forecast() || config.output.forecast,
        });
        world.insert_resource(PositionReaders {
            positions_every_s: config.output.positions_every_s as i64,
            stale: true,
        });
        world.insert_resource(clock);
        world.insert_resource(root);
        world.insert_resource(DispatchRng(root.stream("dispatch")));
        world.insert_resource(Settings::new(config));
        let movement = router.kind();
        world.insert_resource(Routing(Arc::new(router)));
        world.insert_resource(Space {
            grid,
            regions,
            projection: scenario.projection,
        });
        world.insert_resource(VehicleEntities(ids));
        world.insert_resource(TripFeed { trips, cursor: 0 });
        let extent = grid.max() - grid.min;
        world.insert_resource(MatchIndex::new(
            BucketIndex::new(
                grid.min,
                grid.max(),
                match_bucket_m(fleet, extent.x * extent.y),
            ),
            fleet,
        ));
        world.insert_resource(RunFault::default());
        world.insert_resource(RideRoutes::default());
        world.insert_resource(NewRequests::default());
        world.insert_resource(Demand(demand));
        world.insert_resource(TravelTimes(travel));
        world.insert_resource(Policy(policy));
        MessageRegistry::register_message::<RequestArrived>(&mut world);
        MessageRegistry::register_message::<RequestAssigned>(&mut world);
        MessageRegistry::register_message::<RequestRejected>(&mut world);
        MessageRegistry::register_message::<PassengerPickedUp>(&mut world);
        MessageRegistry::register_message::<PassengerDroppedOff>(&mut world);
        MessageRegistry::register_message::<VehicleDispatched>(&mut world);
        MessageRegistry::register_message::<VehicleStateChanged>(&mut world);
        MessageRegistry::register_message::<DispatchCommandsDropped>(&mut world);

        // Two schedules, run back to back every tick: the mechanics up to the demand maps,
        // then Dispatch and Record. The seam between them is the decision point where a
        // stepped simulation pauses ([`crate::stepping`]); the order of the stages is the
        // same whether or not it pauses.
        let mut pre = tick_schedule();
        pre.configure_sets(
            (
                Stage::LoadRequests,
                Stage::Match,
                Stage::Move,
                Stage::InferDemand,
            )
                .chain(),
        );
        pre.add_systems((
            (message_update_system, load_requests)
                .chain()
                .in_set(Stage::LoadRequests),
            match_requests.in_set(Stage::Match),
            move_vehicles.in_set(Stage::Move),
            infer_demand.in_set(Stage::InferDemand),
        ));
        let mut post = tick_schedule();
        post.configure_sets((Stage::Dispatch, Stage::Record).chain());
        post.add_systems((
            dispatch.in_set(Stage::Dispatch),
            record.in_set(Stage::Record),
        ));
        for schedule in [&mut pre, &mut post] {
            schedule
                .initialize(&mut world)
                .map_err(|e| SystemsError::Schedule(e.to_string(schedule.graph(), &world)))?;
        }

        Ok(Simulation {
            world,
            pre,
            post,
            paused: false,
            labels,
            out_dir: self.out_dir,
            write_vehicles: config.output.vehicles,
            demand_name,
            travel_name,
            movement,
            identity,
        })
    }
}

/// A world and its schedule, ready to run.
pub struct Simulation {
    pub(crate) world: World,
    /// LoadRequests → InferDemand.
    pub(crate) pre: Schedule,
    /// Dispatch → Record.
    pub(crate) post: Schedule,
    /// The current tick has run `pre` and waits at its decision point.
    pub(crate) paused: bool,
    labels: RunLabels,
    out_dir: Option<PathBuf>,
    write_vehicles: bool,
    demand_name: String,
    travel_name: String,
    movement: MovementModel,
    /// What this simulation's snapshots say they belong to.
    pub(crate) identity: movi_engine::snapshot::SnapshotHeader,
}

impl Simulation {
    /// The world (for inspection in tests and tools).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The world, mutably (for tests that set up situations by hand).
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Moves an idle vehicle to `pos` (for hand-built test situations and tools that
    /// place a fleet themselves), at any point of a run: the move is reported as a state
    /// change from idle to idle at the new place, which the match index and the idle map
    /// follow. Returns false if the id is unknown or the vehicle busy.
    pub fn place_vehicle(&mut self, id: u32, pos: Vec2) -> bool {
        let Some(&entity) = self.world.resource::<VehicleEntities>().0.get(id as usize) else {
            return false;
        };
        let now = self.clock().now as f64;
        let mut e = self.world.entity_mut(entity);
        let status = *e.get::<VehicleStatus>().expect("vehicles have a status");
        if status.job.is_some() || status.state != movi_engine::config::VehicleStateKind::Idle {
            return false;
        }
        e.insert((
            Position(pos),
            VehicleStatus {
                since_s: status.since_s,
                ..VehicleStatus::idle(pos, now)
            },
        ));
        let idle = movi_engine::config::VehicleStateKind::Idle;
        self.world.write_message(VehicleStateChanged {
            vehicle: id,
            at_s: now,
            from: idle,
            to: idle,
            position: pos,
        });
        true
    }

    /// The clock.
    pub fn clock(&self) -> &SimClock {
        self.world.resource::<SimClock>()
    }

    /// Name of the demand model in use.
    pub fn demand_model_name(&self) -> &str {
        &self.demand_name
    }

    /// Name of the travel-time provider in use.
    pub fn travel_times_name(&self) -> &str {
        &self.travel_name
    }

    /// The movement model the run uses (`road` or `straight`).
    pub fn movement(&self) -> MovementModel {
        self.movement
    }

    /// The run's labels.
    pub fn labels(&self) -> &RunLabels {
        &self.labels
    }

    /// Whether every tick has run.
    pub fn finished(&self) -> bool {
        self.clock().finished()
    }

    /// Runs one tick (or the rest of a tick paused at its decision point) and advances
    /// the clock.
    pub fn step(&mut self) -> Result<(), SystemsError> {
        if !self.paused {
            self.pre.run(&mut self.world);
        }
        self.paused = false;
        self.post.run(&mut self.world);
        // bevy_ecs keeps a message per despawned entity's component (its
        // `RemovedComponents`) until the world's trackers are cleared — once a frame in an
        // app, never in a plain loop unless asked. Nothing here reads them; uncleared they
        // held two for every request of the day while requests were entities (6.7 million
        // at ten times the paper's New York: most of the day's system time). No stage
        // despawns now, but an observer with the world may.
        self.world.clear_trackers();
        self.take_fault()?;
        self.world.resource_mut::<SimClock>().advance();
        Ok(())
    }

    /// The fault a system raised during the last schedule run, if any.
    pub(crate) fn take_fault(&mut self) -> Result<(), SystemsError> {
        match self.world.resource_mut::<RunFault>().0.take() {
            Some(e) => Err(e.into()),
            None => Ok(()),
        }
    }

    /// Runs to the end, calling `on_tick` after every tick.
    pub fn run(&mut self, mut on_tick: impl FnMut(&SimClock)) -> Result<(), SystemsError> {
        while !self.finished() {
            self.step()?;
            on_tick(self.clock());
        }
        Ok(())
    }

    /// Closes the books: writes the remaining rows and tables, returns the summary. A tick
    /// paused at its decision point is completed first.
    pub fn finish(mut self) -> Result<RecordOutcome, SystemsError> {
        if self.paused {
            self.step()?;
        }
        let recorder = self
            .world
            .remove_resource::<Recorder>()
            .expect("the recorder lives until finish");
        let mut policy = self
            .world
            .remove_resource::<Policy>()
            .expect("the policy lives until finish");
        let extra = policy.0.tables();
        let mut outcome =
            recorder.finish(&self.labels, self.out_dir.as_deref(), self.write_vehicles)?;
        if let Some(dir) = &self.out_dir {
            for (name, batch) in extra {
                movi_engine::output::write_batch(&dir.join(name), &batch)?;
                outcome.tables.push((name, batch.num_rows() as u64));
            }
        }
        Ok(outcome)
    }
}

#[cfg(test)]
mod tests {
    use super::match_bucket_m;

    #[test]
    fn match_buckets_shrink_with_density_within_their_bounds() {
        // The synthetic city's 100 km²: 500 m at the paper's 8000 vehicles' density is not
        // reached (3 × 112 m), 150 m at ten times it.
        let area = 1e8;
        assert_eq!(match_bucket_m(800, area), 500.0);
        assert!((match_bucket_m(8000, area) - 335.4).abs() < 0.1);
        assert_eq!(match_bucket_m(80_000, area), 150.0);
        assert_eq!(match_bucket_m(0, area), 500.0);
        assert_eq!(match_bucket_m(10, 0.0), 150.0);
    }
}
