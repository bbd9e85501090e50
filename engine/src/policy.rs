//! The dispatch-policy interface: the one seam between the environment and a policy.
//!
//! Each tick the Dispatch stage asks the configured policy whether it is due; if so, it
//! builds a [`FleetObservation`] — the clock, every vehicle's state and where it will next
//! be free, idle supply and forecast demand per service cell — and calls
//! [`DispatchPolicy::decide`]. The policy answers with [`DispatchCommand`]s (vehicle →
//! target point); the stage validates them, routes the vehicles and reports what it did.
//! The environment never asks which policy it runs: no-dispatch, RHC and DQN are all
//! plug-ins behind this trait, built by name in the systems crate.

use crate::clock::{Calendar, SimClock, SimSeconds};
use crate::components::VehicleId;
use crate::config::VehicleStateKind;
use crate::grid::{CellId, RegionGrid, ServiceGrid};
use crate::movement::Router;
use bevy_ecs::prelude::*;
use glam::Vec2;
use rand_chacha::ChaCha8Rng;

/// One vehicle as a policy sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleView {
    /// Its id.
    pub id: VehicleId,
    /// Where it is now.
    pub pos: Vec2,
    /// Its current cell (clamped to the grid).
    pub cell: CellId,
    /// Its state.
    pub state: VehicleStateKind,
    /// When it next becomes idle (now if idle), seconds.
    pub free_at_s: f64,
    /// Where it will be then.
    pub free_at: Vec2,
    /// When it last received a dispatch order (negative infinity if never).
    pub last_dispatch_s: f64,
}

/// Everything a policy may look at when it decides.
#[derive(Debug)]
pub struct FleetObservation<'a> {
    /// The clock.
    pub clock: &'a SimClock,
    /// The decision instant, seconds (the end of the current tick: vehicles have moved).
    pub now_s: SimSeconds,
    /// Calendar features of now.
    pub calendar: Calendar,
    /// The service grid.
    pub grid: &'a ServiceGrid,
    /// The dispatch regions (`dispatch.region_cells` cells a side).
    pub regions: &'a RegionGrid,
    /// How legs are routed (road network or straight lines), for policies that route.
    pub router: &'a Router,
    /// Every vehicle, sorted by id.
    pub vehicles: &'a [VehicleView],
    /// Idle vehicles per cell.
    pub idle_per_cell: &'a [u32],
    /// Requests that arrived per cell during the last forecast horizon.
    pub recent_requests_per_cell: &'a [u32],
    /// Forecast requests per cell over the next forecast horizon.
    pub forecast_per_cell: &'a [f32],
    /// Length of the forecast horizon, seconds.
    pub forecast_horizon_s: SimSeconds,
    /// Forecast requests per cell for consecutive planning slots from now.
    pub forecast_slots: &'a [Vec<f32>],
    /// Length of a planning slot, seconds.
    pub forecast_slot_s: SimSeconds,
    /// Where the moves it announces while deciding are routed ahead
    /// ([`FleetObservation::route_ahead`]; `None` where nothing routes them, as an
    /// observation shown between steps).
    pub routes_ahead: Option<&'a dyn RoutesAhead>,
}

impl FleetObservation<'_> {
    /// Says, before `decide` returns, that it will order `vehicle` to `target`: the
    /// environment may then search the route on another thread while the policy goes on
    /// deciding (a policy that decides vehicle by vehicle, as the DQN, overlaps its moves'
    /// routes with its own work). Only a cache: an order never announced, or announced with
    /// another target, is routed when it is applied, and an announcement without an order
    /// costs only its search.
    pub fn route_ahead(&self, vehicle: VehicleId, target: Vec2) {
        if let Some(ahead) = self.routes_ahead {
            ahead.start(vehicle, target);
        }
    }
}

/// What routes the moves a policy announces ahead ([`FleetObservation::route_ahead`]).
pub trait RoutesAhead: Sync + std::fmt::Debug {
    /// Starts the search of `vehicle`'s route to `target` (as the order would be routed).
    fn start(&self, vehicle: VehicleId, target: Vec2);
}

/// Send a vehicle to a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DispatchCommand {
    /// The vehicle (must be idle, or dispatched when re-dispatch is allowed).
    pub vehicle: VehicleId,
    /// Target, local metres (snapped to the road network).
    pub target: Vec2,
}

/// A policy failure that must stop the run (a solver that merely failed one cycle is not
/// this: the policy logs it and dispatches nothing that cycle).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct PolicyError(pub String);

/// A dispatch policy.
pub trait DispatchPolicy: Send + Sync {
    /// Its name, as in `--policy` and the outputs.
    fn name(&self) -> &str;

    /// Whether it wants to decide at this tick (default: every tick). Returning false
    /// spares the environment building an observation.
    fn is_due(&self, clock: &SimClock) -> bool {
        let _ = clock;
        true
    }

    /// Whether it reads the demand forecast (`forecast_per_cell`, `forecast_slots`;
    /// default: yes). A policy that does not spares the environment the demand model's
    /// forecasts, unless an output records them; it then sees zeros there.
    fn reads_forecast(&self) -> bool {
        true
    }

    /// Whether it reads where vehicles that are not idle are now (their `pos` and `cell`;
    /// default: yes). A policy that does not spares Move interpolating every moving
    /// vehicle on each of its decision ticks (those in a matchable state still are, for
    /// Match, and all are when it may command dispatched vehicles, whose moves start where
    /// they are); it then sees such a vehicle where something last read it, which it does
    /// not look at. `free_at` and `free_at_s` are always current.
    fn reads_moving_positions(&self) -> bool {
        true
    }

    /// Which vehicle states it may command (default: idle only).
    fn commandable(&self) -> &[VehicleStateKind] {
        &[VehicleStateKind::Idle]
    }

    /// The parameters it runs with, by name (`lambda`, `horizon`, ...), for the summary.
    fn parameters(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }

    /// Tables the policy logged during the run (file name, rows), written into the
    /// output directory at the end (RHC's `rhc_solves.parquet`). Default: none.
    fn tables(&mut self) -> Vec<(&'static str, arrow_array::RecordBatch)> {
        Vec::new()
    }

    /// The policy's internal state between ticks, encoded as it likes, for a snapshot
    /// ([`crate::snapshot`]): whatever [`DispatchPolicy::restore_state`] needs, on a
    /// policy freshly built from the same configuration and scenario, to decide from here
    /// on exactly as this one will. Default: the policy cannot be snapshotted (an error,
    /// so a run with snapshots refuses it up front instead of failing later).
    fn save_state(&self) -> Result<Vec<u8>, PolicyError> {
        Err(PolicyError(format!(
            "policy `{}` cannot be snapshotted (it does not save its state)",
            self.name()
        )))
    }

    /// Takes back the state [`DispatchPolicy::save_state`] returned.
    fn restore_state(&mut self, state: &[u8]) -> Result<(), PolicyError> {
        let _ = state;
        Err(PolicyError(format!(
            "policy `{}` cannot be restored from a snapshot",
            self.name()
        )))
    }

    /// Decides. Commands for vehicles not in a commandable state are dropped and counted.
    fn decide(
        &mut self,
        obs: &FleetObservation<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<DispatchCommand>, PolicyError>;
}

/// The policy a world runs, a resource.
#[derive(Resource)]
pub struct Policy(pub Box<dyn DispatchPolicy>);
