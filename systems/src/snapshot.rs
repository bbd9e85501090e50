//! Snapshots of a whole simulation, and restoring one into a new simulation.
//!
//! [`Simulation::snapshot`] captures, between ticks or at a decision point
//! ([`crate::stepping`]), everything that evolves: the clock, the dispatch stream's
//! ChaCha8 state, the trip feed's cursor, every vehicle's components in id order (a job is
//! its request's trip: requests are not entities), the requests loaded but not yet matched
//! (none between ticks or at a decision point, as Match takes them all; kept so that a
//! snapshot says everything), the cells' counts, the demand maps,
//! the recorder (ledgers, open rows, and where each spooled table is), the policy's
//! state ([`DispatchPolicy::save_state`](movi_engine::policy::DispatchPolicy::save_state))
//! and, at a decision point, the tick's messages not yet recorded. What is built from the
//! configuration and the scenario (road network, grids, policy tables, the matching
//! index) is not stored: [`SimulationBuilder::restore`] builds the simulation as usual
//! and then overwrites its state, so the restored run takes exactly the steps the
//! original would have. The demand model and the travel-time provider must be pure
//! between ticks (the CNN's cache is keyed by the tick), which the built-in ones are.
//!
//! A snapshot is only restored into the run it was taken from: the header (see
//! [`movi_engine::snapshot`]) carries movi's version and the SHA-256 of the resolved
//! configuration and of the scenario's inputs, and a mismatch is refused naming it.

use crate::error::SystemsError;
use crate::record::{OutputMode, Recorder, RecorderState};
use crate::resources::{NewRequests, TripFeed, VehicleEntities};
use crate::sim::{Simulation, SimulationBuilder};
use bevy_ecs::message::{Message, Messages};
use bevy_ecs::prelude::*;
use glam::Vec2;
use movi_engine::EngineError;
use movi_engine::clock::SimClock;
use movi_engine::components::{Cell, CellCounts, Job, Motion, Position, Trajectory, VehicleStatus};
use movi_engine::config::{SimConfig, VehicleStateKind};
use movi_engine::demand::DemandMaps;
use movi_engine::events::*;
use movi_engine::policy::Policy;
use movi_engine::rng::DispatchRng;
use movi_engine::scenario::Scenario;
use movi_engine::snapshot::{Snapshot, SnapshotHeader, sha256_hex};
use movi_engine::trips::Trip;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// What a snapshot's header says about the run it belongs to (the tick and body fields
/// are filled in when one is taken).
pub fn identity(config: &SimConfig, scenario: &Scenario, policy: &str) -> SnapshotHeader {
    let config_toml = config.to_toml_string();
    let mut scen = format!("{}\n", scenario.name);
    for i in &scenario.inputs {
        scen += &format!("{} {}\n", i.name, i.sha256);
    }
    SnapshotHeader {
        movi_version: env!("CARGO_PKG_VERSION").to_string(),
        config_sha256: sha256_hex(config_toml.as_bytes()),
        config_toml,
        scenario: scenario.name.clone(),
        scenario_sha256: sha256_hex(scen.as_bytes()),
        policy: policy.to_string(),
        tick: 0,
        now_s: 0,
        body_bytes: 0,
        body_sha256: String::new(),
    }
}

/// One vehicle's components.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct SavedVehicle {
    pos: Vec2,
    state: VehicleStateKind,
    since_s: f64,
    /// The trip of the request it serves.
    job: Option<Trip>,
    free_at_s: f64,
    free_at: Vec2,
    last_dispatch_s: f64,
    motion: Option<Trajectory>,
}

/// The messages of a tick paused at its decision point that Record has not read yet.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct PendingMessages {
    arrived: Vec<RequestArrived>,
    assigned: Vec<RequestAssigned>,
    rejected: Vec<RequestRejected>,
    picked_up: Vec<PassengerPickedUp>,
    dropped_off: Vec<PassengerDroppedOff>,
    dispatched: Vec<VehicleDispatched>,
    changed: Vec<VehicleStateChanged>,
    dropped: Vec<DispatchCommandsDropped>,
}

fn current<M: Message + Clone>(world: &World) -> Vec<M> {
    world
        .resource::<Messages<M>>()
        .iter_current_update_messages()
        .cloned()
        .collect()
}

fn put<M: Message>(world: &mut World, messages: Vec<M>) {
    for m in messages {
        world.write_message(m);
    }
}

impl PendingMessages {
    fn take(world: &World) -> Self {
        PendingMessages {
            arrived: current(world),
            assigned: current(world),
            rejected: current(world),
            picked_up: current(world),
            dropped_off: current(world),
            dispatched: current(world),
            changed: current(world),
            dropped: current(world),
        }
    }

    fn put(self, world: &mut World) {
        put(world, self.arrived);
        put(world, self.assigned);
        put(world, self.rejected);
        put(world, self.picked_up);
        put(world, self.dropped_off);
        put(world, self.dispatched);
        put(world, self.changed);
        put(world, self.dropped);
    }
}

/// The body of a snapshot.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Body {
    now_s: i64,
    tick: u64,
    /// The dispatch stream: seed, stream, word position.
    rng: ([u8; 32], u64, u128),
    feed_cursor: u64,
    vehicles: Vec<SavedVehicle>,
    /// [`NewRequests`]: loaded, not yet matched.
    waiting: Vec<Trip>,
    /// Cells' counts in id order (the demand maps' idle, recent and forecast per cell: a
    /// copy kept so the format reads the same; restoring takes them from `maps`).
    cells: Vec<CellCounts>,
    maps: DemandMaps,
    recorder: RecorderState,
    policy: Vec<u8>,
    /// Present when taken at a decision point.
    paused: Option<PendingMessages>,
}

fn corrupt(what: &str, e: impl std::fmt::Display) -> SystemsError {
    SystemsError::Engine(EngineError::Snapshot {
        path: "snapshot".into(),
        message: format!("{what}: {e}"),
    })
}

impl Simulation {
    /// Captures the simulation's whole state (see the module docs). Spooled output tables
    /// are checkpointed on the way, so this needs `&mut`; a simulation whose tables are
    /// written straight to Parquet, or whose policy cannot save its state, is an error.
    pub fn snapshot(&mut self) -> Result<Snapshot, SystemsError> {
        let policy = self
            .world
            .resource::<Policy>()
            .0
            .save_state()
            .map_err(|e| corrupt("saving the policy's state", e))?;
        let recorder = self
            .world
            .get_resource_mut::<Recorder>()
            .ok_or_else(|| corrupt("the simulation", "has finished"))?
            .save_state()?;
        let world = &mut self.world;
        let clock = world.resource::<SimClock>().clone();
        let rng = &world.resource::<DispatchRng>().0;
        let rng = (rng.get_seed(), rng.get_stream(), rng.get_word_pos());
        let feed_cursor = world.resource::<TripFeed>().cursor as u64;
        let waiting = world.resource::<NewRequests>().0.clone();
        let ids = world.resource::<VehicleEntities>().0.clone();
        let mut vehicles = Vec::with_capacity(ids.len());
        for e in ids {
            let v = world.entity(e);
            let (Some(pos), Some(st), Some(m)) = (
                v.get::<Position>(),
                v.get::<VehicleStatus>(),
                v.get::<Motion>(),
            ) else {
                return Err(corrupt("a vehicle", "lacks its components"));
            };
            vehicles.push(SavedVehicle {
                pos: pos.0,
                state: st.state,
                since_s: st.since_s,
                job: st.job.map(|j| j.trip),
                free_at_s: st.free_at_s,
                free_at: st.free_at,
                last_dispatch_s: st.last_dispatch_s,
                motion: m.0.clone(),
            });
        }
        // The cells' counts are the demand maps' (InferDemand is their only writer), in
        // cell id order.
        let maps = world.resource::<DemandMaps>();
        let cells: Vec<CellCounts> = (0..maps.idle.len())
            .map(|i| CellCounts {
                idle: maps.idle[i],
                recent_requests: maps.recent[i],
                forecast: maps.forecast[i],
            })
            .collect();
        let body = Body {
            now_s: clock.now,
            tick: clock.tick,
            rng,
            feed_cursor,
            vehicles,
            waiting,
            cells,
            maps: world.resource::<DemandMaps>().clone(),
            recorder,
            policy,
            paused: self.paused.then(|| PendingMessages::take(world)),
        };
        let bytes = bincode::serialize(&body).map_err(|e| corrupt("encoding", e))?;
        let mut header = self.identity.clone();
        header.tick = clock.tick;
        header.now_s = clock.now;
        Ok(Snapshot::new(header, bytes))
    }

    /// Writes a snapshot into the run directory's `.movi-snapshot/` (atomically; the
    /// previous one is replaced) and returns its path.
    pub fn snapshot_to(&mut self, run_dir: &Path) -> Result<std::path::PathBuf, SystemsError> {
        let snap = self.snapshot()?;
        let dir = run_dir.join(movi_engine::snapshot::SNAPSHOT_DIR);
        std::fs::create_dir_all(&dir).map_err(|source| EngineError::Io {
            path: dir.clone(),
            source,
        })?;
        let path = dir.join(movi_engine::snapshot::SNAPSHOT_FILE);
        snap.write(&path)?;
        Ok(path)
    }

    /// The header a snapshot of this simulation would carry (tick and body aside).
    pub fn snapshot_identity(&self) -> &SnapshotHeader {
        &self.identity
    }

    fn apply(&mut self, body: Body) -> Result<(), SystemsError> {
        let world = &mut self.world;
        {
            let clock = world.resource::<SimClock>();
            let fresh = clock.tick == 0 && !self.paused;
            if !fresh || !world.resource::<NewRequests>().0.is_empty() {
                return Err(corrupt("restoring", "only into a freshly built simulation"));
            }
        }
        if body.cells.len() != world.query::<&Cell>().iter(world).count()
            || body.vehicles.len() != world.resource::<VehicleEntities>().0.len()
        {
            return Err(corrupt("restoring", "the fleet or the grid differs"));
        }
        {
            let mut clock = world.resource_mut::<SimClock>();
            clock.now = body.now_s;
            clock.tick = body.tick;
        }
        let (seed, stream, word) = body.rng;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(stream);
        rng.set_word_pos(word);
        world.resource_mut::<DispatchRng>().0 = rng;
        world.resource_mut::<TripFeed>().cursor = body.feed_cursor as usize;
        world.resource_mut::<NewRequests>().0 = body.waiting;
        let ids = world.resource::<VehicleEntities>().0.clone();
        for (e, v) in ids.into_iter().zip(body.vehicles) {
            world.entity_mut(e).insert((
                Position(v.pos),
                VehicleStatus {
                    state: v.state,
                    since_s: v.since_s,
                    job: v.job.map(|trip| Job { trip }),
                    free_at_s: v.free_at_s,
                    free_at: v.free_at,
                    last_dispatch_s: v.last_dispatch_s,
                },
                Motion(v.motion),
            ));
        }
        *world.resource_mut::<DemandMaps>() = body.maps;
        world
            .resource_mut::<Recorder>()
            .restore_state(body.recorder)?;
        world
            .resource_mut::<Policy>()
            .0
            .restore_state(&body.policy)
            .map_err(|e| corrupt("restoring the policy's state", e))?;
        if let Some(m) = body.paused {
            m.put(world);
            self.paused = true;
        }
        Ok(())
    }
}

impl SimulationBuilder<'_> {
    /// Builds the simulation and restores `snap` into it: the run continues where the
    /// snapshot was taken. With an output directory, its spooled tables continue from the
    /// snapshot's marks. A snapshot of another version, configuration, scenario or policy
    /// is refused (`path` names the file in the message).
    pub fn restore(self, snap: &Snapshot, path: &Path) -> Result<Simulation, SystemsError> {
        self.restore_timed(snap, path).map(|(sim, _)| sim)
    }

    /// [`SimulationBuilder::restore`], also returning the seconds the build took (the
    /// rest is the snapshot's own cost).
    pub fn restore_timed(
        self,
        snap: &Snapshot,
        path: &Path,
    ) -> Result<(Simulation, f64), SystemsError> {
        let body: Body = bincode::deserialize(&snap.body).map_err(|e| {
            SystemsError::Engine(EngineError::Snapshot {
                path: path.to_path_buf(),
                message: format!("unreadable body: {e}"),
            })
        })?;
        // Checked before the build: a resumed build trims the run directory's spools.
        snap.header.check_matches(&self.identity(), path)?;
        let mode = match body.recorder.writers {
            Some(m) => OutputMode::Resumed(m),
            None => OutputMode::Direct,
        };
        let t = std::time::Instant::now();
        let mut sim = self.output_mode(mode).build()?;
        let build_s = t.elapsed().as_secs_f64();
        snap.header.check_matches(sim.snapshot_identity(), path)?;
        sim.apply(body)?;
        Ok((sim, build_s))
    }
}
