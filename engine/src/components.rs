//! Components: the per-entity data of vehicles, requests and grid cells.
//!
//! Vehicles carry a [`Vehicle`] id, a [`Position`], a [`VehicleStatus`] (state machine and
//! current job) and a [`Motion`] holding the [`Trajectory`] of the leg being driven. Requests carry a [`Request`] and a
//! [`RequestState`]; they live from the tick they arrive until they are rejected or their
//! passenger is dropped off. Cells carry a [`Cell`]; their counts live in the demand maps
//! (`DemandMaps`), and [`CellCounts`] is how a snapshot records them.

use crate::clock::SimSeconds;
use crate::config::VehicleStateKind;
use crate::grid::CellId;
use crate::trips::Trip;
use bevy_ecs::prelude::*;
use glam::Vec2;

/// A vehicle's id: 0..fleet size, the tie-breaker wherever order matters.
pub type VehicleId = u32;
/// A request's id: its trip's id.
pub type RequestId = u64;

/// Marks a vehicle entity and names it.
#[derive(Component, Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Vehicle {
    /// The id.
    pub id: VehicleId,
}

/// Where an entity is now, local metres.
#[derive(Component, Debug, Clone, Copy, PartialEq)]
pub struct Position(pub Vec2);

/// The passenger job a vehicle has taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Job {
    /// The request entity.
    pub request: Entity,
    /// The trip.
    pub trip: Trip,
}

/// A vehicle's state machine.
#[derive(Component, Debug, Clone, Copy, PartialEq)]
pub struct VehicleStatus {
    /// Current state.
    pub state: VehicleStateKind,
    /// When the current state began, seconds since the run's start.
    pub since_s: f64,
    /// The job, while en route or occupied.
    pub job: Option<Job>,
    /// When the vehicle next becomes idle (now, if idle), seconds.
    pub free_at_s: f64,
    /// Where it will be then.
    pub free_at: Vec2,
    /// When it last received a dispatch order (negative infinity if never).
    pub last_dispatch_s: f64,
}

impl VehicleStatus {
    /// An idle vehicle at `pos` from time `t`.
    pub fn idle(pos: Vec2, t: f64) -> Self {
        VehicleStatus {
            state: VehicleStateKind::Idle,
            since_s: t,
            job: None,
            free_at_s: t,
            free_at: pos,
            last_dispatch_s: f64::NEG_INFINITY,
        }
    }
}

/// The leg a vehicle is driving, if any. Kept as an always-present component holding an
/// `Option`, so that starting and ending legs never moves entities between archetypes.
#[derive(Component, Debug, Clone, PartialEq, Default)]
pub struct Motion(pub Option<Trajectory>);

/// A leg being driven: points with absolute times.
///
/// The arrival time and end point are also kept inline: the Move stage asks every moving
/// vehicle each tick whether it arrives, and reading them through the two heap vectors was
/// a cache miss per vehicle per tick (5 % of a no-dispatch day, measured with `perf`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trajectory {
    /// Points, local metres (at least two).
    points: Vec<Vec2>,
    /// Time at each point, seconds since the run's start (non-decreasing).
    times: Vec<f64>,
    /// `times.last()`.
    arrive_s: f64,
    /// `points.last()`.
    end: Vec2,
    /// Index of the segment last used (positions are asked in increasing time).
    cursor: usize,
}

impl Trajectory {
    /// A trajectory over `points` that leaves at `depart_s` and arrives at
    /// `depart_s + duration_s`, spreading time along the points in proportion to
    /// `free_flow_times` (cumulative, from 0).
    pub fn stretched(
        points: Vec<Vec2>,
        free_flow_times: &[f32],
        depart_s: f64,
        duration_s: f64,
    ) -> Self {
        assert!(
            points.len() >= 2 && points.len() == free_flow_times.len(),
            "trajectory needs >= 2 points with one time each, got {} points, {} times",
            points.len(),
            free_flow_times.len()
        );
        let total = *free_flow_times.last().expect("non-empty") as f64;
        let n = points.len() as f64 - 1.0;
        let times = free_flow_times
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                // A zero-length route (start = end) spreads time evenly instead.
                let share = if total > 0.0 {
                    t as f64 / total
                } else {
                    i as f64 / n
                };
                depart_s + share * duration_s
            })
            .collect();
        Trajectory::from_parts(points, times)
    }

    fn from_parts(points: Vec<Vec2>, times: Vec<f64>) -> Self {
        Trajectory {
            arrive_s: *times.last().expect("non-empty"),
            end: *points.last().expect("non-empty"),
            points,
            times,
            cursor: 0,
        }
    }

    /// The points, local metres.
    pub fn points(&self) -> &[Vec2] {
        &self.points
    }

    /// Time at each point, seconds since the run's start.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Departure time.
    pub fn depart_s(&self) -> f64 {
        self.times[0]
    }

    /// Arrival time.
    pub fn arrive_s(&self) -> f64 {
        self.arrive_s
    }

    /// End point.
    pub fn end(&self) -> Vec2 {
        self.end
    }

    /// The same trajectory ending at time `t` where the vehicle is then (unchanged if it
    /// arrives by `t`): a dispatch move that may last at most so long.
    pub fn cut_at(mut self, t: f64) -> Self {
        if t >= self.arrive_s() || t <= self.depart_s() {
            return self;
        }
        let at = {
            self.cursor = 0;
            self.position_at(t)
        };
        let keep = self.times.iter().take_while(|&&x| x < t).count();
        self.points.truncate(keep);
        self.times.truncate(keep);
        self.points.push(at);
        self.times.push(t);
        Trajectory::from_parts(self.points, self.times)
    }

    /// Position at time `t` (clamped to the ends), interpolated along the segment.
    /// Calls must come with non-decreasing `t` for the cursor to stay valid.
    pub fn position_at(&mut self, t: f64) -> Vec2 {
        if t <= self.times[0] {
            return self.points[0];
        }
        if t >= self.arrive_s() {
            self.cursor = self.points.len() - 2;
            return self.end();
        }
        while self.cursor + 1 < self.times.len() - 1 && self.times[self.cursor + 1] <= t {
            self.cursor += 1;
        }
        let (t0, t1) = (self.times[self.cursor], self.times[self.cursor + 1]);
        let f = if t1 > t0 {
            ((t - t0) / (t1 - t0)) as f32
        } else {
            1.0
        };
        self.points[self.cursor].lerp(self.points[self.cursor + 1], f)
    }
}

/// A trip request entity.
#[derive(Component, Debug, Clone, Copy, PartialEq)]
pub struct Request {
    /// The trip it asks for.
    pub trip: Trip,
    /// Cell of the pickup point.
    pub origin_cell: CellId,
}

/// Where a request is in its life.
#[derive(Component, Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum RequestState {
    /// Arrived, not yet matched (only within the tick of arrival).
    Waiting,
    /// A vehicle is on its way.
    Assigned {
        /// The vehicle.
        vehicle: VehicleId,
        /// Planned pickup time, seconds.
        pickup_s: f64,
    },
    /// The passenger is aboard.
    Riding {
        /// The vehicle.
        vehicle: VehicleId,
    },
}

/// A service-grid cell entity.
#[derive(Component, Debug, Clone, Copy, PartialEq)]
pub struct Cell {
    /// The cell's id.
    pub id: CellId,
    /// Its centre, local metres.
    pub center: Vec2,
}

/// What the demand stage last observed and forecast in a cell, as a snapshot records it
/// (the live values are the demand maps').
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct CellCounts {
    /// Idle vehicles in the cell.
    pub idle: u32,
    /// Requests that arrived in the last forecast horizon.
    pub recent_requests: u32,
    /// Forecast requests in the next forecast horizon.
    pub forecast: f32,
}

/// Request time of a trip as f64 seconds (event times are fractional).
pub fn request_time(trip: &Trip) -> f64 {
    trip.request_s as f64
}

/// Whole seconds of a fractional event time, rounding down.
pub fn whole_seconds(t: f64) -> SimSeconds {
    t.floor() as SimSeconds
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cut_trajectory_ends_where_the_vehicle_is_at_the_cut() {
        let pts = vec![Vec2::ZERO, Vec2::new(100.0, 0.0), Vec2::new(100.0, 100.0)];
        let t = Trajectory::stretched(pts, &[0.0, 10.0, 20.0], 50.0, 200.0);
        let c = t.clone().cut_at(200.0);
        assert_eq!(c.arrive_s(), 200.0);
        assert!(
            (c.end() - Vec2::new(100.0, 50.0)).length() < 1e-3,
            "{}",
            c.end()
        );
        assert_eq!(c.points.len(), 3);
        assert_eq!(t.clone().cut_at(400.0), t);
        let early = t.cut_at(100.0);
        assert_eq!(early.points.len(), 2);
        assert!((early.end() - Vec2::new(50.0, 0.0)).length() < 1e-3);
    }

    #[test]
    fn trajectory_interpolates_in_stretched_time() {
        let pts = vec![Vec2::ZERO, Vec2::new(100.0, 0.0), Vec2::new(100.0, 100.0)];
        let mut t = Trajectory::stretched(pts, &[0.0, 10.0, 30.0], 60.0, 300.0);
        assert_eq!(t.arrive_s(), 360.0);
        assert_eq!(t.position_at(0.0), Vec2::ZERO);
        assert_eq!(t.position_at(110.0), Vec2::new(50.0, 0.0));
        assert_eq!(t.position_at(260.0), Vec2::new(100.0, 50.0));
        assert_eq!(t.position_at(1e9), Vec2::new(100.0, 100.0));
    }
}
