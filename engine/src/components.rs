//! Components: the per-entity data of vehicles and grid cells.
//!
//! Vehicles carry a [`Vehicle`] id, a [`Position`], a [`VehicleStatus`] (state machine and
//! current job) and a [`Motion`] holding the [`Trajectory`] of the leg being driven. Cells
//! carry a [`Cell`]; their counts live in the demand maps (`DemandMaps`), and
//! [`CellCounts`] is how a snapshot records them.
//!
//! Requests are not entities. A request waits only within the tick it arrives in (Match
//! takes or rejects it there), and from then on it is the [`Job`] of the vehicle serving
//! it; the record keeps each one's row until it ends. As entities they were spawned,
//! looked up twice (to mark them assigned, then riding) and despawned: a dozen random
//! memory accesses each (a sixth of New York at ten times the paper's demand), and nothing
//! read their state but snapshots, which the vehicles' jobs say as well.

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

/// The passenger job a vehicle has taken: the request it serves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Job {
    /// The request's trip.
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
/// The points and their times live in one heap slice of knots, and the arrival time and
/// end point are also kept inline, so that the component stays small (40 bytes, where two
/// vectors made it 72): the Move stage asks every moving vehicle each tick whether it
/// arrives, a stream through the whole fleet, and reading the arrival through the heap was
/// a cache miss per vehicle per tick (5 % of a no-dispatch day, measured with `perf`). A
/// snapshot stores it as before: points, times, arrival, end, cursor.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "TrajectoryRecord", try_from = "TrajectoryRecord")]
pub struct Trajectory {
    /// At least two, times non-decreasing.
    knots: Box<[Knot]>,
    /// The last knot's time.
    arrive_s: f64,
    /// The last knot's point.
    end: Vec2,
    /// Index of the segment last used (positions are asked in increasing time).
    cursor: u32,
}

/// A point of a trajectory, local metres, and when the vehicle is there, seconds since the
/// run's start.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Knot {
    at: Vec2,
    t: f64,
}

/// How a snapshot stores a [`Trajectory`] (its layout before the knots were one slice).
#[derive(serde::Serialize, serde::Deserialize)]
struct TrajectoryRecord {
    points: Vec<Vec2>,
    times: Vec<f64>,
    arrive_s: f64,
    end: Vec2,
    cursor: usize,
}

impl From<Trajectory> for TrajectoryRecord {
    fn from(t: Trajectory) -> Self {
        TrajectoryRecord {
            points: t.knots.iter().map(|k| k.at).collect(),
            times: t.knots.iter().map(|k| k.t).collect(),
            arrive_s: t.arrive_s,
            end: t.end,
            cursor: t.cursor as usize,
        }
    }
}

impl TryFrom<TrajectoryRecord> for Trajectory {
    type Error = String;

    fn try_from(r: TrajectoryRecord) -> Result<Self, String> {
        let n = r.points.len();
        if n < 2 || r.times.len() != n {
            return Err(format!(
                "a trajectory needs at least two points with one time each, got {n} points \
                 and {} times",
                r.times.len()
            ));
        }
        if !r.times.windows(2).all(|w| w[0] <= w[1]) {
            return Err("a trajectory's times must be non-decreasing".to_string());
        }
        let t = Trajectory::from_parts(r.points, r.times);
        if t.arrive_s != r.arrive_s || t.end != r.end || r.cursor + 1 >= n {
            return Err("a trajectory's arrival, end or cursor disagrees with its points".into());
        }
        Ok(Trajectory {
            cursor: r.cursor as u32,
            ..t
        })
    }
}

impl Trajectory {
    /// A trajectory over `points` that leaves at `depart_s` and arrives at
    /// `depart_s + duration_s`, spreading time along the points in proportion to
    /// `free_flow_times` (cumulative, from 0).
    pub fn stretched(
        points: &[Vec2],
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
        let knots = points
            .iter()
            .zip(free_flow_times)
            .enumerate()
            .map(|(i, (&at, &t))| {
                // A zero-length route (start = end) spreads time evenly instead.
                let share = if total > 0.0 {
                    t as f64 / total
                } else {
                    i as f64 / n
                };
                Knot {
                    at,
                    t: depart_s + share * duration_s,
                }
            })
            .collect();
        Trajectory::from_knots(knots)
    }

    fn from_parts(points: Vec<Vec2>, times: Vec<f64>) -> Self {
        Trajectory::from_knots(
            points
                .into_iter()
                .zip(times)
                .map(|(at, t)| Knot { at, t })
                .collect(),
        )
    }

    fn from_knots(knots: Box<[Knot]>) -> Self {
        assert!(
            knots.len() >= 2 && u32::try_from(knots.len()).is_ok(),
            "a trajectory needs at least two points, got {}",
            knots.len()
        );
        let last = knots[knots.len() - 1];
        Trajectory {
            arrive_s: last.t,
            end: last.at,
            knots,
            cursor: 0,
        }
    }

    /// The points, local metres.
    pub fn points(&self) -> impl ExactSizeIterator<Item = Vec2> + '_ {
        self.knots.iter().map(|k| k.at)
    }

    /// Time at each point, seconds since the run's start.
    pub fn times(&self) -> impl ExactSizeIterator<Item = f64> + '_ {
        self.knots.iter().map(|k| k.t)
    }

    /// Departure time.
    pub fn depart_s(&self) -> f64 {
        self.knots[0].t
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
        let mut knots = self.knots.into_vec();
        let keep = knots.iter().take_while(|k| k.t < t).count();
        knots.truncate(keep);
        knots.push(Knot { at, t });
        Trajectory::from_knots(knots.into_boxed_slice())
    }

    /// Position at time `t` (clamped to the ends), interpolated along the segment.
    /// Calls must come with non-decreasing `t` for the cursor to stay valid.
    pub fn position_at(&mut self, t: f64) -> Vec2 {
        let k = &self.knots;
        if t <= k[0].t {
            return k[0].at;
        }
        if t >= self.arrive_s {
            self.cursor = (k.len() - 2) as u32;
            return self.end;
        }
        let mut c = self.cursor as usize;
        while c + 1 < k.len() - 1 && k[c + 1].t <= t {
            c += 1;
        }
        self.cursor = c as u32;
        let (a, b) = (k[c], k[c + 1]);
        let f = if b.t > a.t {
            ((t - a.t) / (b.t - a.t)) as f32
        } else {
            1.0
        };
        a.at.lerp(b.at, f)
    }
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
        let t = Trajectory::stretched(&pts, &[0.0, 10.0, 20.0], 50.0, 200.0);
        let c = t.clone().cut_at(200.0);
        assert_eq!(c.arrive_s(), 200.0);
        assert!(
            (c.end() - Vec2::new(100.0, 50.0)).length() < 1e-3,
            "{}",
            c.end()
        );
        assert_eq!(c.points().len(), 3);
        assert_eq!(t.clone().cut_at(400.0), t);
        let early = t.cut_at(100.0);
        assert_eq!(early.points().len(), 2);
        assert!((early.end() - Vec2::new(50.0, 0.0)).length() < 1e-3);
    }

    #[test]
    fn a_trajectory_is_stored_as_points_times_arrival_end_and_cursor() {
        // The snapshot format (bincode, fields in order) predates the knots slice.
        let pts = vec![Vec2::ZERO, Vec2::new(100.0, 0.0), Vec2::new(100.0, 100.0)];
        let mut t = Trajectory::stretched(&pts, &[0.0, 10.0, 30.0], 60.0, 300.0);
        t.position_at(200.0);
        let json = serde_json::to_value(&t).unwrap();
        assert_eq!(
            json,
            serde_json::json!({
                "points": [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]],
                "times": [60.0, 160.0, 360.0],
                "arrive_s": 360.0,
                "end": [100.0, 100.0],
                "cursor": 1,
            })
        );
        let back: Trajectory = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(back, t);
        for (field, bad) in [
            ("times", serde_json::json!([60.0, 160.0])),
            ("times", serde_json::json!([60.0, 400.0, 360.0])),
            ("points", serde_json::json!([[0.0, 0.0]])),
            ("cursor", serde_json::json!(2)),
            ("arrive_s", serde_json::json!(300.0)),
        ] {
            let mut j = json.clone();
            j[field] = bad;
            let err = serde_json::from_value::<Trajectory>(j)
                .unwrap_err()
                .to_string();
            assert!(err.contains("trajectory"), "{field}: {err}");
        }
    }

    #[test]
    fn trajectory_interpolates_in_stretched_time() {
        let pts = vec![Vec2::ZERO, Vec2::new(100.0, 0.0), Vec2::new(100.0, 100.0)];
        let mut t = Trajectory::stretched(&pts, &[0.0, 10.0, 30.0], 60.0, 300.0);
        assert_eq!(t.arrive_s(), 360.0);
        assert_eq!(t.position_at(0.0), Vec2::ZERO);
        assert_eq!(t.position_at(110.0), Vec2::new(50.0, 0.0));
        assert_eq!(t.position_at(260.0), Vec2::new(100.0, 50.0));
        assert_eq!(t.position_at(1e9), Vec2::new(100.0, 100.0));
    }
}
