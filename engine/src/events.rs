//! Messages: what happened, as the mechanics report it.
//!
//! The stages that move the world (loading, matching, movement, dispatch) write these; the
//! Record stage reads them to compute every metric and output row. This is A/B Street's
//! split between mechanics and analytics: a metric can change without touching the
//! simulation, and the simulation cannot depend on how it is measured. (Match and
//! InferDemand also follow [`VehicleStateChanged`], to keep the nearest-vehicle index and
//! the idle map current without a pass over the fleet: mechanics, not measurement.)

use crate::components::{RequestId, VehicleId};
use crate::config::VehicleStateKind;
use crate::grid::CellId;
use crate::trips::Trip;
use bevy_ecs::prelude::*;
use glam::Vec2;

/// Why a request was rejected.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub enum RejectReason {
    /// No matchable vehicle within `matching.max_pickup_km`.
    NoVehicleInRange,
    /// The closest vehicle's pickup ETA exceeds `matching.max_pickup_eta_min`.
    PickupTooFar,
}

impl RejectReason {
    /// The snake_case name used in outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            RejectReason::NoVehicleInRange => "no_vehicle_in_range",
            RejectReason::PickupTooFar => "pickup_eta_too_long",
        }
    }
}

/// A request entered the world.
#[derive(Message, Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RequestArrived {
    /// The trip.
    pub trip: Trip,
    /// Cell of its pickup.
    pub origin_cell: CellId,
    /// Cell of its drop-off.
    pub dest_cell: CellId,
}

/// A request was matched to a vehicle.
#[derive(Message, Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RequestAssigned {
    /// The request.
    pub request: RequestId,
    /// The vehicle.
    pub vehicle: VehicleId,
    /// Request time, seconds.
    pub at_s: f64,
    /// Planned pickup time, seconds.
    pub pickup_s: f64,
    /// Straight-line distance from vehicle to pickup, metres.
    pub pickup_distance_m: f32,
}

/// A request was rejected and left the world.
#[derive(Message, Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RequestRejected {
    /// The request.
    pub request: RequestId,
    /// Request time, seconds.
    pub at_s: f64,
    /// Why.
    pub reason: RejectReason,
}

/// A passenger boarded.
#[derive(Message, Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PassengerPickedUp {
    /// The request.
    pub request: RequestId,
    /// The vehicle.
    pub vehicle: VehicleId,
    /// When, seconds.
    pub at_s: f64,
}

/// A passenger alighted: the request's life is over.
#[derive(Message, Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PassengerDroppedOff {
    /// The request.
    pub request: RequestId,
    /// The vehicle.
    pub vehicle: VehicleId,
    /// When, seconds.
    pub at_s: f64,
}

/// A vehicle was sent to a dispatch target.
#[derive(Message, Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VehicleDispatched {
    /// The vehicle.
    pub vehicle: VehicleId,
    /// When the order was given, seconds.
    pub at_s: f64,
    /// Where it was.
    pub from: Vec2,
    /// Where it goes.
    pub to: Vec2,
    /// Planned arrival, seconds.
    pub arrive_s: f64,
}

/// A vehicle changed state (every change, at its exact time).
#[derive(Message, Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VehicleStateChanged {
    /// The vehicle.
    pub vehicle: VehicleId,
    /// When, seconds.
    pub at_s: f64,
    /// Previous state.
    pub from: VehicleStateKind,
    /// New state.
    pub to: VehicleStateKind,
    /// Where the vehicle is then, local metres (what the idle map and the match index,
    /// which follow the changes, need without looking the vehicle up).
    pub position: Vec2,
}

/// Commands a policy gave that the environment could not carry out (unknown vehicle, a
/// state the policy may not command, a vehicle commanded twice, a non-finite target).
#[derive(Message, Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DispatchCommandsDropped {
    /// When, seconds.
    pub at_s: f64,
    /// How many.
    pub count: u32,
}
