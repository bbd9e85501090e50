//! Resources the stages share: run settings, lookup tables, the request feed, and the
//! fault slot through which a stage stops the run with an error.

use bevy_ecs::prelude::*;
use movi_engine::EngineError;
use movi_engine::config::{SimConfig, VehicleStateKind};
use movi_engine::geo::Projection;
use movi_engine::grid::{RegionGrid, ServiceGrid};
use movi_engine::movement::Router;
use movi_engine::spatial::BucketIndex;
use movi_engine::trips::Trip;
use std::sync::Arc;

/// The run's configuration and the values derived from it once.
#[derive(Resource, Debug, Clone)]
pub struct Settings {
    /// The resolved configuration.
    pub config: SimConfig,
    /// Largest vehicle-to-pickup distance, metres.
    pub max_pickup_m: f32,
    /// Longest pickup ETA, seconds, if limited.
    pub max_pickup_eta_s: Option<f64>,
    /// Vehicle states that may be matched.
    pub matchable: Vec<VehicleStateKind>,
}

impl Settings {
    /// Derives settings from a validated configuration.
    pub fn new(config: &SimConfig) -> Self {
        Settings {
            config: config.clone(),
            max_pickup_m: config.matching.max_pickup_km * 1000.0,
            max_pickup_eta_s: config.matching.max_pickup_eta_min.map(|m| m as f64 * 60.0),
            matchable: config.matching.matchable.clone(),
        }
    }
}

/// How legs are routed: the road network or straight lines (`movement.model`).
#[derive(Resource, Debug, Clone)]
pub struct Routing(pub Arc<Router>);

/// The service grid, its regions and the projection.
#[derive(Resource, Debug, Clone, Copy)]
pub struct Space {
    /// The 150 m grid.
    pub grid: ServiceGrid,
    /// Dispatch regions.
    pub regions: RegionGrid,
    /// Local projection (for lon/lat outputs).
    pub projection: Projection,
}

/// Vehicle entities by id (index = id).
#[derive(Resource, Debug, Clone, Default)]
pub struct VehicleEntities(pub Vec<Entity>);

/// The requests still to be loaded, in replay order.
#[derive(Resource, Debug, Clone, Default)]
pub struct TripFeed {
    /// All trips of the run.
    pub trips: Vec<Trip>,
    /// Index of the next trip to load.
    pub cursor: usize,
}

/// The matching stage's nearest-vehicle index, kept between ticks for its allocation.
#[derive(Resource, Debug, Clone)]
pub struct MatchIndex(pub BucketIndex);

/// An error raised inside a stage; the runner stops at the end of the tick and returns it.
#[derive(Resource, Debug, Default)]
pub struct RunFault(pub Option<EngineError>);

impl RunFault {
    /// Records the first error (later ones are usually consequences of it).
    pub fn raise(&mut self, e: EngineError) {
        if self.0.is_none() {
            self.0 = Some(e);
        }
    }
}
