//! Stage LoadRequests: requests whose time falls in the tick are handed to Match
//! ([`NewRequests`]).
//!
//! Each arrival is also reported (a [`RequestArrived`] message, for the record) and
//! counted in its pickup cell's arrivals (for demand inference).

use crate::resources::{NewRequests, Space, TripFeed};
use bevy_ecs::prelude::*;
use movi_engine::clock::SimClock;
use movi_engine::demand::DemandMaps;
use movi_engine::events::RequestArrived;

/// Loads this tick's requests.
pub fn load_requests(
    clock: Res<SimClock>,
    space: Res<Space>,
    mut feed: ResMut<TripFeed>,
    mut maps: ResMut<DemandMaps>,
    mut new: ResMut<NewRequests>,
    mut arrived: MessageWriter<RequestArrived>,
) {
    let end = clock.tick_end().min(clock.end);
    let feed = &mut *feed;
    while let Some(trip) = feed.trips.get(feed.cursor) {
        if trip.request_s >= end {
            break;
        }
        feed.cursor += 1;
        if trip.request_s < clock.now {
            // Only possible for trips before the run's start; scenarios never contain them.
            continue;
        }
        let origin_cell = space.grid.cell_of_clamped(trip.origin);
        let dest_cell = space.grid.cell_of_clamped(trip.dest);
        maps.arrivals.push(origin_cell);
        new.0.push(*trip);
        arrived.write(RequestArrived {
            trip: *trip,
            origin_cell,
            dest_cell,
        });
    }
}
