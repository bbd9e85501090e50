//! Stage Move: vehicles advance along their trajectories to the end of the tick.
//!
//! A leg that ends within the tick changes the vehicle's state at the leg's exact arrival
//! time: reaching a pickup boards the passenger and starts the ride (routed on the road
//! network, lasting the trip's recorded duration); reaching a drop-off or a dispatch
//! target leaves the vehicle idle there. Several legs can end in one tick (a short pickup
//! followed by a short ride); they are processed in order.
//!
//! A moving vehicle's [`Position`] is interpolated only when something reads it (see
//! [`PositionReaders`]): a vehicle in a matchable state every tick (the next Match searches
//! from it), every vehicle on a decision tick of a policy that looks at moving vehicles
//! (the DQN looks only at idle ones) and at a `positions.parquet` instant. Between those,
//! an occupied or en-route vehicle keeps the position it last had (its trajectory, not the
//! position, is the state: a later interpolation gives the same point whatever was
//! skipped). Interpolating every moving vehicle every tick was 7 % of a paper-scale day
//! without dispatch and 14 % of New York at ten times the paper's fleet, and 6 % of the
//! exact DQN's main thread on its decision ticks (perf samples).
//! [`crate::Simulation::observe`] brings every position up to date before it shows the
//! fleet.

use crate::dispatch::decision_due;
use crate::resources::{MatchIndex, RideRoutes, Routing, Settings};
use bevy_ecs::prelude::*;
use glam::Vec2;
use movi_engine::clock::SimClock;
use movi_engine::components::{Motion, Position, Trajectory, Vehicle, VehicleStatus};
use movi_engine::config::VehicleStateKind;
use movi_engine::events::{PassengerDroppedOff, PassengerPickedUp, VehicleStateChanged};
use movi_engine::policy::Policy;
use movi_engine::road::Route;
use std::sync::Arc;

/// Who reads the position of a vehicle that is neither matchable nor idle.
#[derive(Resource, Debug, Clone, Copy)]
pub struct PositionReaders {
    /// `output.positions_every_s` (0: no positions output).
    pub positions_every_s: i64,
    /// Whether some moving vehicle's position may be behind its trajectory: set when Move
    /// skips interpolations, cleared by [`refresh_positions`] (true when built, as a
    /// restored snapshot may hold such positions).
    pub stale: bool,
}

impl PositionReaders {
    /// Whether every vehicle's position is read after Move at `t_end`: a positions
    /// output instant, or a tick whose Dispatch stage asks a policy that reads moving
    /// vehicles' positions ([`movi_engine::policy::DispatchPolicy::reads_moving_positions`])
    /// or may re-route one (a dispatched vehicle's move starts where it is).
    fn all_read(&self, clock: &SimClock, policy: &Policy, t_end: i64) -> bool {
        let p = policy.0.as_ref();
        let reads_moving =
            p.reads_moving_positions() || p.commandable().contains(&VehicleStateKind::Dispatched);
        (self.positions_every_s > 0 && t_end > 0 && t_end % self.positions_every_s == 0)
            || (reads_moving && decision_due(clock, p))
    }
}

/// The ride route of `vehicle` from its pickup `from` to `to`: the one Match started on
/// the pool for these ends (waited for if its job is running, computed here if it has not
/// run), or computed here if none was started — on a pool of one thread, for straight
/// lines, and for the vehicles of a restored snapshot, whose rides start after it.
fn ride_route(
    rides: &mut RideRoutes,
    routing: &Routing,
    vehicle: u32,
    from: Vec2,
    to: Vec2,
) -> Route {
    let Some(slot) = rides.take(vehicle, from, to) else {
        return routing.0.route(from, to);
    };
    slot.get_or_init(|| routing.0.route(from, to));
    match Arc::try_unwrap(slot) {
        Ok(cell) => cell.into_inner().expect("initialised above"),
        // The pool's job may hold it for a moment (while it searches).
        Err(shared) => shared.get().expect("initialised above").clone(),
    }
}

/// Moves every vehicle to the end of the tick.
#[allow(clippy::too_many_arguments)]
pub fn move_vehicles(
    clock: Res<SimClock>,
    routing: Res<Routing>,
    settings: Res<Settings>,
    policy: Res<Policy>,
    mut readers: ResMut<PositionReaders>,
    mut ride_routes: ResMut<RideRoutes>,
    mut index: ResMut<MatchIndex>,
    mut vehicles: Query<(&Vehicle, &mut Position, &mut VehicleStatus, &mut Motion)>,
    mut picked_up: MessageWriter<PassengerPickedUp>,
    mut dropped_off: MessageWriter<PassengerDroppedOff>,
    mut changed: MessageWriter<VehicleStateChanged>,
) {
    let t_end = clock.tick_end() as f64;
    // Record's positions instant is the tick's end clamped to the run's end.
    let all_read = readers.all_read(&clock, &policy, clock.tick_end().min(clock.end));
    if !all_read {
        readers.stale = true;
    }
    for (vehicle, mut pos, mut status, mut motion) in vehicles.iter_mut() {
        // Looked at before taken mutably: that marks the component changed, a write per
        // vehicle per tick, and most vehicles neither arrive nor are read.
        while let Some((at, here)) = motion.0.as_ref().map(|t| (t.arrive_s(), t.end())) {
            if at > t_end {
                if all_read || settings.matchable.contains(&status.state) {
                    let traj = motion.0.as_mut().expect("a trajectory");
                    pos.0 = traj.position_at(t_end);
                    // Match puts the matchable ones there in its index (listed in this
                    // loop's order, the fleet's: reading them from the world there was a
                    // miss each). When every position is read the others are listed too,
                    // unread state and all: the index holds none of them, and skips them.
                    index.moved_to(vehicle.id, pos.0);
                }
                break;
            }
            pos.0 = here;
            let from = status.state;
            match from {
                VehicleStateKind::EnRoute => {
                    let job = status
                        .job
                        .unwrap_or_else(|| panic!("vehicle {} en route without a job", vehicle.id));
                    // Boarding here, rather than from a list gathered before the loop,
                    // saves a pass over the fleet (5 % of New York at ten times the
                    // paper's fleet); a restored run's first rides are not searched in
                    // parallel, but there are few of them a tick.
                    let route =
                        ride_route(&mut ride_routes, &routing, vehicle.id, here, job.trip.dest);
                    motion.0 = Some(Trajectory::stretched(
                        &route.points,
                        &route.cum_time_s,
                        at,
                        job.trip.duration_s as f64,
                    ));
                    status.state = VehicleStateKind::Occupied;
                    status.since_s = at;
                    picked_up.write(PassengerPickedUp {
                        request: job.trip.id,
                        vehicle: vehicle.id,
                        at_s: at,
                    });
                }
                VehicleStateKind::Occupied => {
                    let job = status
                        .job
                        .take()
                        .unwrap_or_else(|| panic!("vehicle {} occupied without a job", vehicle.id));
                    dropped_off.write(PassengerDroppedOff {
                        request: job.trip.id,
                        vehicle: vehicle.id,
                        at_s: at,
                    });
                    motion.0 = None;
                    *status = VehicleStatus {
                        last_dispatch_s: status.last_dispatch_s,
                        ..VehicleStatus::idle(here, at)
                    };
                }
                VehicleStateKind::Dispatched => {
                    motion.0 = None;
                    *status = VehicleStatus {
                        last_dispatch_s: status.last_dispatch_s,
                        ..VehicleStatus::idle(here, at)
                    };
                }
                VehicleStateKind::Idle => {
                    panic!("vehicle {} is idle but has a trajectory", vehicle.id)
                }
            }
            changed.write(VehicleStateChanged {
                vehicle: vehicle.id,
                at_s: at,
                from,
                to: status.state,
                position: here,
            });
        }
    }
}

/// Interpolates every moving vehicle to `t`, the instant Move last moved the fleet to:
/// what [`move_vehicles`] would have written had every position been read. Does nothing
/// when no interpolation was skipped since the last refresh (a decision point of a policy
/// that reads moving vehicles: Move read them all), so an observer stepping such a policy
/// decision by decision pays nothing for it; under the DQN it interpolates the moving ones.
pub fn refresh_positions(world: &mut World, t: f64) {
    let mut readers = world.resource_mut::<PositionReaders>();
    if !std::mem::replace(&mut readers.stale, false) {
        return;
    }
    let mut q = world.query::<(&mut Position, &mut Motion)>();
    for (mut pos, mut motion) in q.iter_mut(world) {
        if let Some(traj) = motion.0.as_mut()
            && traj.arrive_s() > t
        {
            pos.0 = traj.position_at(t);
        }
    }
}
