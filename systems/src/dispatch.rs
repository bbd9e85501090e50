//! Stage Dispatch: ask the policy, carry out its orders.
//!
//! After the warm-up, whenever the policy says it is due, this stage builds the
//! [`FleetObservation`] at the end of the tick (vehicles sorted by id; supply, recent and
//! forecast demand per cell), calls [`DispatchPolicy::decide`] with the dispatch random
//! stream, and routes each valid order: the vehicle drives the route of the movement model
//! to its target in the travel-time provider's time (one batched call for all orders), as
//! `dispatched`, for at most `dispatch.max_move_min` (a longer move stops short).
//! Orders for unknown vehicles, for vehicles the policy may not command, duplicates and
//! non-finite targets are dropped and counted. The stage never looks at which policy runs.
//!
//! [`DispatchPolicy::decide`]: movi_engine::policy::DispatchPolicy::decide

use crate::resources::{Routing, RunFault, Settings, Space, VehicleEntities};
use bevy_ecs::prelude::*;
use movi_engine::EngineError;
use movi_engine::clock::SimClock;
use movi_engine::components::{Motion, Position, Trajectory, Vehicle, VehicleStatus};
use movi_engine::config::VehicleStateKind;
use movi_engine::demand::DemandMaps;
use movi_engine::events::{DispatchCommandsDropped, VehicleDispatched, VehicleStateChanged};
use movi_engine::grid::ServiceGrid;
use movi_engine::policy::{DispatchPolicy, FleetObservation, Policy, VehicleView};
use movi_engine::rng::DispatchRng;
use movi_engine::road::Route;
use movi_engine::travel_time::{LegQuery, TravelTimes};
use rayon::prelude::*;

/// A dispatch target closer than this to the vehicle is not worth a trip, metres.
const MIN_DISPATCH_M: f32 = 1.0;

/// Whether the Dispatch stage of the current tick asks `policy`: after the warm-up, before
/// the end, when the policy says it is due.
pub fn decision_due(clock: &SimClock, policy: &dyn DispatchPolicy) -> bool {
    let now = clock.tick_end();
    now >= clock.warmup_end && now < clock.end && policy.is_due(clock)
}

/// Every vehicle as a policy sees it, sorted by id.
pub fn vehicle_views<'a>(
    grid: &ServiceGrid,
    vehicles: impl Iterator<Item = (&'a Vehicle, &'a Position, &'a VehicleStatus)>,
) -> Vec<VehicleView> {
    let mut views: Vec<VehicleView> = vehicles
        .map(|(v, pos, s)| VehicleView {
            id: v.id,
            pos: pos.0,
            cell: grid.cell_of_clamped(pos.0),
            state: s.state,
            free_at_s: s.free_at_s,
            free_at: s.free_at,
            last_dispatch_s: s.last_dispatch_s,
        })
        .collect();
    views.sort_by_key(|v| v.id);
    views
}

/// The observation at the end of the current tick (the decision instant).
pub fn observation<'a>(
    clock: &'a SimClock,
    space: &'a Space,
    routing: &'a Routing,
    maps: &'a DemandMaps,
    views: &'a [VehicleView],
) -> FleetObservation<'a> {
    let now = clock.tick_end();
    FleetObservation {
        clock,
        now_s: now,
        calendar: clock.calendar(now),
        grid: &space.grid,
        regions: &space.regions,
        router: &routing.0,
        vehicles: views,
        idle_per_cell: &maps.idle,
        recent_requests_per_cell: &maps.recent,
        forecast_per_cell: &maps.forecast,
        forecast_horizon_s: maps.horizon_s,
        forecast_slots: &maps.slots,
        forecast_slot_s: maps.slot_s,
    }
}

/// Asks the policy and applies its orders.
#[allow(clippy::too_many_arguments)]
pub fn dispatch(
    clock: Res<SimClock>,
    space: Res<Space>,
    routing: Res<Routing>,
    settings: Res<Settings>,
    travel: Res<TravelTimes>,
    maps: Res<DemandMaps>,
    ids: Res<VehicleEntities>,
    mut policy: ResMut<Policy>,
    mut rng: ResMut<DispatchRng>,
    mut fault: ResMut<RunFault>,
    mut vehicles: Query<(&Vehicle, &Position, &mut VehicleStatus, &mut Motion)>,
    mut dispatched: MessageWriter<VehicleDispatched>,
    mut changed: MessageWriter<VehicleStateChanged>,
    mut dropped: MessageWriter<DispatchCommandsDropped>,
) {
    if !decision_due(&clock, policy.0.as_ref()) {
        return;
    }
    let now = clock.tick_end();
    let views = vehicle_views(
        &space.grid,
        vehicles.iter().map(|(v, pos, s, _)| (v, pos, s)),
    );
    let obs = observation(&clock, &space, &routing, &maps, &views);
    let orders = match policy.0.decide(&obs, &mut rng.0) {
        Ok(o) => o,
        Err(e) => {
            fault.raise(EngineError::Policy {
                policy: policy.0.name().to_string(),
                message: e.0,
            });
            return;
        }
    };
    if orders.is_empty() {
        return;
    }
    let commandable = policy.0.commandable().to_vec();
    let mut seen = vec![false; ids.0.len()];
    let mut invalid = 0u32;
    let mut legs = Vec::new();
    let mut plans = Vec::new();
    let (lo, hi) = (space.grid.min, space.grid.max());
    for order in orders {
        let id = order.vehicle as usize;
        let valid = id < ids.0.len()
            && !seen[id]
            && order.target.is_finite()
            && commandable.contains(&views[id].state)
            // A vehicle with a passenger job is never re-routed, whatever a policy claims.
            && matches!(views[id].state, VehicleStateKind::Idle | VehicleStateKind::Dispatched);
        if !valid {
            invalid += 1;
            continue;
        }
        seen[id] = true;
        let from = views[id].pos;
        let target = order.target.clamp(lo, hi);
        if from.distance(target) < MIN_DISPATCH_M {
            continue;
        }
        plans.push((order.vehicle, from, target));
    }
    if invalid > 0 {
        dropped.write(DispatchCommandsDropped {
            at_s: now as f64,
            count: invalid,
        });
    }
    let routes: Vec<Route> = plans
        .par_iter()
        .map(|&(_, from, to)| routing.0.route(from, to))
        .collect();
    for (&(_, from, to), route) in plans.iter().zip(&routes) {
        legs.push(LegQuery {
            from,
            to,
            when: obs.calendar,
            road_distance_m: route.distance_m,
            road_time_s: route.time_s(),
        });
    }
    let times = travel.0.leg_times(&legs);
    assert_eq!(
        times.len(),
        legs.len(),
        "travel-time provider answered the wrong number of legs"
    );
    let at = now as f64;
    let max_move_s = settings.config.dispatch.max_move_min as f64 * 60.0;
    for (((vehicle_id, _, _), route), secs) in plans.into_iter().zip(routes).zip(times) {
        assert!(
            secs.is_finite() && secs > 0.0,
            "travel-time provider gave {secs} s for a dispatch of vehicle {vehicle_id}"
        );
        let (_, _, mut status, mut motion) = vehicles
            .get_mut(ids.0[vehicle_id as usize])
            .expect("vehicle entities are never despawned");
        let from_state = status.state;
        let from = route.points[0];
        // A move lasts at most `dispatch.max_move_min`: a longer one ends where the
        // vehicle is when the time is up (the original simulator's 15-minute cap).
        let traj = Trajectory::stretched(route.points, &route.cum_time_s, at, secs as f64)
            .cut_at(at + max_move_s);
        let to = traj.end();
        let arrive = traj.arrive_s();
        motion.0 = Some(traj);
        *status = VehicleStatus {
            state: VehicleStateKind::Dispatched,
            since_s: at,
            job: None,
            free_at_s: arrive,
            free_at: to,
            last_dispatch_s: at,
        };
        dispatched.write(VehicleDispatched {
            vehicle: vehicle_id,
            at_s: at,
            from,
            to,
            arrive_s: arrive,
        });
        if from_state != VehicleStateKind::Dispatched {
            changed.write(VehicleStateChanged {
                vehicle: vehicle_id,
                at_s: at,
                from: from_state,
                to: VehicleStateKind::Dispatched,
            });
        }
    }
}
