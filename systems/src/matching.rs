//! Stage Match: the paper's matching rule.
//!
//! In arrival order (request time, then id), each request goes to the closest matchable
//! vehicle by straight-line distance; if none lies within `matching.max_pickup_km`, the
//! request is rejected and disappears. The chosen vehicle drives its road route to the
//! pickup in the time the travel-time provider predicts (asked once per tick, for all the
//! tick's pickups together), leaving at the request time.
//!
//! With `matching.max_pickup_eta_min` set, a match whose ETA exceeds it is undone and the
//! request rejected (`pickup_eta_too_long`). Matching picks vehicles before ETAs are known,
//! so a vehicle freed by such a rejection is not offered to later requests of the same tick.
//!
//! Nearest-vehicle search uses a bucket index brought up to date each tick (no scan of the
//! fleet per request, nor per tick: only vehicles whose state changed, and matchable ones
//! that move, move in it); ties in
//! distance go to the smaller vehicle id. The routes of the rides the
//! matched vehicles will start are searched ahead on rayon's pool ([`RideRoutes`]).

use crate::resources::{MatchIndex, NewRequests, RideRoutes, Routing, Settings, VehicleEntities};
use bevy_ecs::prelude::*;
use glam::Vec2;
use movi_engine::clock::SimClock;
use movi_engine::components::{Job, Motion, Position, Trajectory, Vehicle, VehicleStatus};
use movi_engine::config::VehicleStateKind;
use movi_engine::events::{RejectReason, RequestAssigned, RequestRejected, VehicleStateChanged};
use movi_engine::road::Route;
use movi_engine::travel_time::{LegQuery, TravelTimes};
use movi_engine::trips::Trip;
use rayon::prelude::*;

struct Tentative {
    trip: Trip,
    vehicle_id: u32,
    distance_m: f32,
    from: Vec2,
}

/// Matches this tick's requests to vehicles.
#[allow(clippy::too_many_arguments)]
pub fn match_requests(
    clock: Res<SimClock>,
    settings: Res<Settings>,
    routing: Res<Routing>,
    travel: Res<TravelTimes>,
    ids: Res<VehicleEntities>,
    mut index: ResMut<MatchIndex>,
    mut new: ResMut<NewRequests>,
    mut ride_routes: ResMut<RideRoutes>,
    mut vehicles: Query<(&Vehicle, &Position, &mut VehicleStatus, &mut Motion)>,
    mut assigned: MessageWriter<RequestAssigned>,
    mut rejected: MessageWriter<RequestRejected>,
    // Read (the changes since the last Match) and written: one parameter, as a reader
    // and a writer of the same messages would conflict.
    mut changes: MessageMutator<VehicleStateChanged>,
) {
    let mut waiting: Vec<Trip> = std::mem::take(&mut new.0);
    // The index follows the vehicles' state changes since the last Match (each says where
    // the vehicle is), then the matchable vehicles that move (cruising to a dispatch
    // target) go where Move left them, which it listed as it moved them; a change Match
    // makes itself it applies to the index as it makes it. Reading the whole fleet every
    // tick (88 bytes of status a vehicle) was out of cache at ten times the paper's fleet,
    // and looking up only the vehicles that changed, or that move, was as slow (a cache
    // miss each). So this runs on a tick without requests too: the changes before it are
    // read only now.
    let put = |index: &mut MatchIndex, id, state: VehicleStateKind, at: Vec2| {
        index.set(id, settings.matchable.contains(&state).then_some(at));
    };
    if !index.synced() {
        changes.clear();
        for (v, pos, status, _) in vehicles.iter() {
            put(&mut index, v.id, status.state, pos.0);
        }
        index.mark_synced();
    } else {
        for e in changes.read() {
            put(&mut index, e.vehicle, e.to, e.position);
        }
        index.follow_moved();
    }
    #[cfg(debug_assertions)]
    for (v, pos, status, _) in vehicles.iter() {
        let matchable = settings.matchable.contains(&status.state).then_some(pos.0);
        assert_eq!(
            index.held(v.id),
            matchable,
            "vehicle {} changed unseen by the match index",
            v.id
        );
    }

    if waiting.is_empty() {
        return;
    }
    waiting.sort_by(|a, b| a.request_s.cmp(&b.request_s).then(a.id.cmp(&b.id)));

    let mut tentative = Vec::with_capacity(waiting.len());
    for trip in waiting {
        let reject = |rejected: &mut MessageWriter<RequestRejected>, reason| {
            rejected.write(RequestRejected {
                request: trip.id,
                at_s: trip.request_s as f64,
                reason,
            });
        };
        match index
            .index()
            .nearest_point_within(trip.origin, settings.max_pickup_m)
        {
            None => {
                reject(&mut rejected, RejectReason::NoVehicleInRange);
            }
            Some((vehicle_id, pos, distance_m)) => {
                // The index holds this tick's positions: no lookup in the world.
                index.set(vehicle_id, None);
                tentative.push(Tentative {
                    trip,
                    vehicle_id,
                    distance_m,
                    from: pos,
                });
            }
        }
    }

    // Routes are pure functions of their ends: computing them in parallel and collecting
    // in order gives the same result on any number of threads.
    let routes: Vec<Route> = tentative
        .par_iter()
        .map(|t| routing.0.route(t.from, t.trip.origin))
        .collect();
    let legs: Vec<LegQuery> = tentative
        .iter()
        .zip(&routes)
        .map(|(t, route)| LegQuery {
            from: t.from,
            to: t.trip.origin,
            when: clock.calendar(t.trip.request_s),
            road_distance_m: route.distance_m,
            road_time_s: route.time_s(),
        })
        .collect();
    let etas = travel.0.leg_times(&legs);
    assert_eq!(
        etas.len(),
        legs.len(),
        "travel-time provider answered the wrong number of legs"
    );

    // Each matched vehicle's entity and status lie at a random place among the fleet's:
    // read in a loop of their own, their cache misses overlap, where in the loop below
    // each waited for the one before (at ten times the paper's fleet the entity's lookup
    // and the status's read were 70 % of Match's own samples in New York).
    let found: Vec<(Entity, VehicleStateKind)> = tentative
        .iter()
        .map(|t| {
            let vehicle = ids.0[t.vehicle_id as usize];
            let (_, _, status, _) = vehicles
                .get(vehicle)
                .expect("vehicle entities are never despawned");
            (vehicle, status.state)
        })
        .collect();
    let mut rides = Vec::with_capacity(tentative.len());
    for (((t, route), eta), (vehicle, from)) in
        tentative.into_iter().zip(routes).zip(etas).zip(found)
    {
        assert!(
            eta.is_finite() && eta > 0.0,
            "travel-time provider gave ETA {eta} s for request {}",
            t.trip.id
        );
        let at = t.trip.request_s as f64;
        if settings
            .max_pickup_eta_s
            .is_some_and(|limit| eta as f64 > limit)
        {
            rejected.write(RequestRejected {
                request: t.trip.id,
                at_s: at,
                reason: RejectReason::PickupTooFar,
            });
            // Back in the index for the next tick: its status is unchanged, so the next
            // Match would not put it back.
            index.set(t.vehicle_id, Some(t.from));
            continue;
        }
        let pickup_s = at + eta as f64;
        let (_, _, mut status, mut motion) = vehicles
            .get_mut(vehicle)
            .expect("tentative vehicles are live");
        *status = VehicleStatus {
            state: VehicleStateKind::EnRoute,
            since_s: at,
            job: Some(Job { trip: t.trip }),
            free_at_s: pickup_s + t.trip.duration_s as f64,
            free_at: t.trip.dest,
            last_dispatch_s: status.last_dispatch_s,
        };
        motion.0 = Some(Trajectory::stretched(
            &route.points,
            &route.cum_time_s,
            at,
            eta as f64,
        ));
        changes.write(VehicleStateChanged {
            vehicle: t.vehicle_id,
            at_s: at,
            from,
            to: VehicleStateKind::EnRoute,
            position: t.from,
        });
        assigned.write(RequestAssigned {
            request: t.trip.id,
            vehicle: t.vehicle_id,
            at_s: at,
            pickup_s,
            pickup_distance_m: t.distance_m,
        });
        rides.push((t.vehicle_id, t.trip.origin, t.trip.dest));
    }
    // The rides these vehicles start at their pickups, searched on the pool meanwhile.
    ride_routes.start(&routing.0, &rides);
}
