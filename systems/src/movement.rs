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
use crate::resources::{RideRoutes, RouteSlot, Routing, Settings, VehicleEntities};
use bevy_ecs::prelude::*;
use glam::Vec2;
use movi_engine::clock::SimClock;
use movi_engine::components::{Motion, Position, RequestState, Trajectory, Vehicle, VehicleStatus};
use movi_engine::config::VehicleStateKind;
use movi_engine::events::{PassengerDroppedOff, PassengerPickedUp, VehicleStateChanged};
use movi_engine::policy::Policy;
use movi_engine::road::Route;
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet};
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

/// Up to how many ride routes not computed ahead Move computes on its own thread.
const INLINE_RIDES: usize = 16;

/// What lets Move visit only the vehicles something happens to, not the whole fleet
/// every tick: the tick each trajectory arrives in, and the vehicles whose position is
/// read every tick (a matchable state with a trajectory: dispatched ones). Move learns
/// of trajectories and states that other stages (or a caller through the world) set from
/// bevy's change ticks, and of its own as it sets them. Iterating the fleet every tick
/// to ask each vehicle whether it arrives had grown faster than the fleet (a cache miss
/// per vehicle per tick: 13 % of the paper's New York at one times its fleet, 20 % at
/// ten times, and 20 × from 1× to 10×). Not stored in a snapshot: a restored run's
/// first Move sees every vehicle as changed.
#[derive(Resource, Debug, Default)]
pub struct MoveQueue {
    /// Vehicle ids by [`arrival_key`] of their trajectory's arrival. An entry whose
    /// vehicle's trajectory has since been replaced is dropped when its key comes (the new
    /// trajectory has its own entry); a vehicle may have several.
    due: BTreeMap<i64, Vec<u32>>,
    /// Vehicles in a matchable state with a trajectory.
    moving_matchable: BTreeSet<u32>,
}

/// The tick key of an arrival at `t`: the Move whose tick ends at `t_end` handles every
/// arrival with a key up to `arrival_key(t_end)` (ceil is monotone, so `t <= t_end`
/// implies it; a later arrival under the same key, by the division's rounding, waits for
/// the next key).
fn arrival_key(t: f64, dt: f64) -> i64 {
    (t / dt).ceil() as i64
}

impl MoveQueue {
    fn expect(&mut self, id: u32, arrive_s: f64, dt: f64) {
        self.due
            .entry(arrival_key(arrive_s, dt))
            .or_default()
            .push(id);
    }

    /// Keeps vehicle `id`'s entries true to its state and trajectory.
    fn note(&mut self, id: u32, matchable: bool, motion: &Motion) {
        if matchable && motion.0.is_some() {
            self.moving_matchable.insert(id);
        } else {
            self.moving_matchable.remove(&id);
        }
    }

    /// Every vehicle id whose entry's key is due by `key`, sorted, once each.
    fn take_due(&mut self, key: i64) -> Vec<u32> {
        let mut out = Vec::new();
        while let Some(entry) = self.due.first_entry() {
            if *entry.key() > key {
                break;
            }
            out.extend(entry.remove());
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}

/// The vehicle query Move writes through, and the one that finds what changed since.
type Fleet<'w, 's> = Query<
    'w,
    's,
    (
        &'static Vehicle,
        &'static mut Position,
        &'static mut VehicleStatus,
        &'static mut Motion,
    ),
>;
type FleetChanged<'w, 's> = Query<
    'w,
    's,
    (&'static Vehicle, &'static VehicleStatus, &'static Motion),
    Or<(Changed<VehicleStatus>, Changed<Motion>)>,
>;

/// Moves every vehicle to the end of the tick.
#[allow(clippy::too_many_arguments)]
pub fn move_vehicles(
    clock: Res<SimClock>,
    routing: Res<Routing>,
    settings: Res<Settings>,
    policy: Res<Policy>,
    ids: Res<VehicleEntities>,
    mut readers: ResMut<PositionReaders>,
    mut ride_routes: ResMut<RideRoutes>,
    mut queue: ResMut<MoveQueue>,
    mut fleet: ParamSet<(Fleet, FleetChanged)>,
    mut requests: Query<&mut RequestState>,
    mut commands: Commands,
    mut picked_up: MessageWriter<PassengerPickedUp>,
    mut dropped_off: MessageWriter<PassengerDroppedOff>,
    mut changed: MessageWriter<VehicleStateChanged>,
) {
    let t_end = clock.tick_end() as f64;
    let dt = clock.dt as f64;
    let matchable = |s: VehicleStateKind| settings.matchable.contains(&s);
    // Record's positions instant is the tick's end clamped to the run's end.
    let all_read = readers.all_read(&clock, &policy, clock.tick_end().min(clock.end));
    if !all_read {
        readers.stale = true;
    }
    for (v, status, motion) in fleet.p1().iter() {
        if let Some(traj) = &motion.0 {
            queue.expect(v.id, traj.arrive_s(), dt);
        }
        queue.note(v.id, matchable(status.state), motion);
    }
    // This tick's arrivals, by vehicle id (the fleet query's order: vehicles are spawned
    // by id and never change archetype).
    let end_key = arrival_key(t_end, dt);
    let mut arriving = Vec::new();
    {
        let fleet = fleet.p0();
        for id in queue.take_due(end_key) {
            let (_, _, _, motion) = fleet
                .get(ids.0[id as usize])
                .expect("vehicle entities are never despawned");
            let Some(traj) = &motion.0 else { continue };
            if traj.arrive_s() <= t_end {
                arriving.push(id);
            } else if arrival_key(traj.arrive_s(), dt) <= end_key {
                queue.expect(id, t_end + dt, dt);
            }
            // Otherwise a replaced trajectory's entry: the current one has its own.
        }
        debug_assert_eq!(
            arriving,
            fleet
                .iter()
                .filter(|(_, _, _, m)| m.0.as_ref().is_some_and(|t| t.arrive_s() <= t_end))
                .map(|(v, ..)| v.id)
                .collect::<Vec<_>>(),
            "the queue lost an arrival"
        );
    }
    // Rides that start this tick: a vehicle reaches at most one pickup per tick (after a
    // drop-off it is idle until the next Match). Match started their searches on the pool
    // ([`RideRoutes`]); those not done yet are computed here in parallel (pure functions of
    // their ends, collected in a fixed order), then applied.
    let boarding: Vec<(u32, Vec2, Vec2)> = {
        let fleet = fleet.p0();
        arriving
            .iter()
            .filter_map(|&id| {
                let (v, _, s, m) = fleet.get(ids.0[id as usize]).expect("live vehicle");
                (s.state == VehicleStateKind::EnRoute).then(|| {
                    let job = s
                        .job
                        .unwrap_or_else(|| panic!("vehicle {} en route without a job", v.id));
                    let pickup = m.0.as_ref().expect("arriving: a trajectory").end();
                    (v.id, pickup, job.trip.dest)
                })
            })
            .collect()
    };
    // Most were started ticks ago and are done. From outside the pool (the Python module,
    // the tests) a call into it here would queue behind the searches Match has just
    // started, this tick's, and wait for them; so the few not done are computed on this
    // thread, unless there are many (a run restored from a snapshot starts with none).
    let started: Vec<Option<RouteSlot>> = boarding
        .iter()
        .map(|&(v, from, to)| ride_routes.take(v, from, to))
        .collect();
    let ride = |(&(v, from, to), slot): (&(u32, Vec2, Vec2), Option<RouteSlot>)| {
        let Some(slot) = slot else {
            return (v, Some(routing.0.route(from, to)));
        };
        slot.get_or_init(|| routing.0.route(from, to));
        let route = match Arc::try_unwrap(slot) {
            Ok(cell) => cell.into_inner().expect("initialised above"),
            // The pool's job may hold it for a moment (while it searches).
            Err(shared) => shared.get().expect("initialised above").clone(),
        };
        (v, Some(route))
    };
    let missing = started
        .iter()
        .filter(|s| s.as_ref().is_none_or(|s| s.get().is_none()))
        .count();
    // By vehicle id, as `boarding` is sorted: a binary search per boarding vehicle (a
    // BTreeMap's removals were 4 % of a paper-scale day's main thread).
    let mut rides: Vec<(u32, Option<Route>)> = if missing > INLINE_RIDES {
        boarding.par_iter().zip(started).map(ride).collect()
    } else {
        boarding.iter().zip(started).map(ride).collect()
    };
    let mut step = Step {
        t_end,
        all_read,
        rides: &mut rides,
        requests: &mut requests,
        commands: &mut commands,
        picked_up: &mut picked_up,
        dropped_off: &mut dropped_off,
        changed: &mut changed,
    };
    // Unless every position is read: only arrivals and matchable moving vehicles (the
    // next Match reads their positions), in id order as the fleet query would visit them.
    let visit = (!all_read).then(|| {
        let mut visit = arriving;
        visit.extend(queue.moving_matchable.iter().copied());
        visit.sort_unstable();
        visit.dedup();
        visit
    });
    let mut fleet = fleet.p0();
    let mut advance = |vehicle: &Vehicle,
                       mut pos: Mut<Position>,
                       mut status: Mut<VehicleStatus>,
                       mut motion: Mut<Motion>| {
        if step.advance(vehicle, &mut pos, &mut status, &mut motion, &matchable) {
            if let Some(traj) = &motion.0 {
                queue.expect(vehicle.id, traj.arrive_s(), dt);
            }
            queue.note(vehicle.id, matchable(status.state), &motion);
        }
    };
    match visit {
        None => {
            for (vehicle, pos, status, motion) in fleet.iter_mut() {
                advance(vehicle, pos, status, motion);
            }
        }
        Some(visit) => {
            for id in visit {
                let (vehicle, pos, status, motion) = fleet
                    .get_mut(ids.0[id as usize])
                    .expect("vehicle entities are never despawned");
                advance(vehicle, pos, status, motion);
            }
        }
    }
}

/// One Move stage's writers: what [`Step::advance`] needs besides the vehicle.
struct Step<'a, 'q, 'qs, 'r, 'c, 'cs, 'p, 'd, 'v> {
    t_end: f64,
    all_read: bool,
    /// This tick's ride routes by vehicle id (taken as vehicles board).
    rides: &'a mut Vec<(u32, Option<Route>)>,
    requests: &'a mut Query<'q, 'qs, &'r mut RequestState>,
    commands: &'a mut Commands<'c, 'cs>,
    picked_up: &'a mut MessageWriter<'p, PassengerPickedUp>,
    dropped_off: &'a mut MessageWriter<'d, PassengerDroppedOff>,
    changed: &'a mut MessageWriter<'v, VehicleStateChanged>,
}

impl Step<'_, '_, '_, '_, '_, '_, '_, '_, '_> {
    /// Takes one vehicle to the end of the tick: every leg that ends by then changes its
    /// state at the leg's arrival; its position is interpolated if someone reads it.
    /// Returns whether a leg ended (its state and trajectory changed).
    fn advance(
        &mut self,
        vehicle: &Vehicle,
        pos: &mut Mut<Position>,
        status: &mut Mut<VehicleStatus>,
        motion: &mut Mut<Motion>,
        matchable: &impl Fn(VehicleStateKind) -> bool,
    ) -> bool {
        let t_end = self.t_end;
        let mut ended = false;
        while let Some(traj) = motion.0.as_mut() {
            if traj.arrive_s() > t_end {
                if self.all_read || matchable(status.state) {
                    pos.0 = traj.position_at(t_end);
                }
                break;
            }
            ended = true;
            let at = traj.arrive_s();
            let here = traj.end();
            pos.0 = here;
            let from = status.state;
            match from {
                VehicleStateKind::EnRoute => {
                    let job = status
                        .job
                        .unwrap_or_else(|| panic!("vehicle {} en route without a job", vehicle.id));
                    let route = self
                        .rides
                        .binary_search_by_key(&vehicle.id, |r| r.0)
                        .ok()
                        .and_then(|i| self.rides[i].1.take())
                        .unwrap_or_else(|| {
                            panic!(
                                "vehicle {} reached a pickup without a ride route",
                                vehicle.id
                            )
                        });
                    motion.0 = Some(Trajectory::stretched(
                        route.points,
                        &route.cum_time_s,
                        at,
                        job.trip.duration_s as f64,
                    ));
                    status.state = VehicleStateKind::Occupied;
                    status.since_s = at;
                    if let Ok(mut state) = self.requests.get_mut(job.request) {
                        *state = RequestState::Riding {
                            vehicle: vehicle.id,
                        };
                    }
                    self.picked_up.write(PassengerPickedUp {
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
                    self.commands.entity(job.request).despawn();
                    self.dropped_off.write(PassengerDroppedOff {
                        request: job.trip.id,
                        vehicle: vehicle.id,
                        at_s: at,
                    });
                    motion.0 = None;
                    **status = VehicleStatus {
                        last_dispatch_s: status.last_dispatch_s,
                        ..VehicleStatus::idle(here, at)
                    };
                }
                VehicleStateKind::Dispatched => {
                    motion.0 = None;
                    **status = VehicleStatus {
                        last_dispatch_s: status.last_dispatch_s,
                        ..VehicleStatus::idle(here, at)
                    };
                }
                VehicleStateKind::Idle => {
                    panic!("vehicle {} is idle but has a trajectory", vehicle.id)
                }
            }
            self.changed.write(VehicleStateChanged {
                vehicle: vehicle.id,
                at_s: at,
                from,
                to: status.state,
            });
        }
        ended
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
        // Only the trajectory's cursor moves (a cache of where it was last asked), not
        // the trajectory: Move's queue must not take it for a new one.
        if let Some(traj) = motion.bypass_change_detection().0.as_mut()
            && traj.arrive_s() > t
        {
            pos.0 = traj.position_at(t);
        }
    }
}
