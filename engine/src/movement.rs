//! Movement models: the path and free-flow time of every leg a vehicle drives.
//!
//! movi has two, chosen per run by `movement.model`:
//!
//! - **`road`**: legs follow fastest paths on the scenario's road network (A* between the
//!   nearest nodes), the paper's description of its simulator (Section V, "Road Network
//!   Graph"). Durations come from the travel-time provider (free-flow time × the hour's
//!   congestion, or the learned ETA).
//! - **`straight`**: no road network. A leg is the straight segment between its ends; its
//!   length is the straight-line distance × a detour factor and its free-flow time that
//!   length at a speed. With the defaults (√2 and 15 km/h) this is the authors' original
//!   simulator, which produced the paper's numbers: pickup time = great-circle distance ×
//!   √2 / 15 km/h, a Manhattan-distance proxy (see `shared/reference/NOTES.md`). With
//!   `movement.pace = "calibrated"` the factor of each hour of day is fitted on the
//!   scenario's training trips by `movi prepare` (recorded distance against straight-line
//!   distance for the detour, recorded distance against duration for the speed).
//!
//! Either way rides take the trip's recorded duration and end at its recorded drop-off
//! point; only the path drawn between (and the pickup and dispatch times) differ. Distances
//! are Euclidean in the engine's local equirectangular metres, which over a city agree with
//! great-circle distances to well under 0.1 %.
//!
//! A [`Router`] is what the stages hold: it answers [`Router::route`] for either model, and
//! builds the region-to-region tables that policies plan with ([`Router::travel_table`]), so
//! RHC's τ and the DQN's reachability come from the same model the vehicles move by.

use crate::road::{RoadNetwork, Route};
use crate::tables::TravelTable;
use glam::Vec2;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Which movement model a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MovementModel {
    /// `road` when the scenario has a road network, otherwise `straight`.
    Auto,
    /// Fastest paths on the road network.
    Road,
    /// Straight segments at a detour factor and speed (the authors' original simulator).
    Straight,
}

impl MovementModel {
    /// The snake_case name.
    pub fn as_str(self) -> &'static str {
        match self {
            MovementModel::Auto => "auto",
            MovementModel::Road => "road",
            MovementModel::Straight => "straight",
        }
    }
}

/// How the straight model's pace varies through the day.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StraightPace {
    /// `movement.detour` and `movement.speed_kmh` at every hour (the original's).
    Fixed,
    /// Detour and speed per hour of day as `movi prepare` fitted them on training trips.
    Calibrated,
}

/// `[movement]`: how vehicles move between points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MovementConfig {
    /// `auto` (road on scenarios with a road network, straight otherwise), `road` or
    /// `straight` (default `auto`).
    pub model: MovementModel,
    /// Straight model: driven distance per straight-line metre (default 1.41421356, √2: the
    /// original simulator's Manhattan-distance proxy).
    pub detour: f32,
    /// Straight model: speed of empty legs, km/h (default 15, the original simulator's).
    pub speed_kmh: f32,
    /// Straight model: `fixed` (detour and speed above at every hour) or `calibrated`
    /// (per hour of day, fitted by `movi prepare` on the training trips; falls back to
    /// `fixed` on scenarios without a calibration) (default `fixed`).
    pub pace: StraightPace,
}

impl Default for MovementConfig {
    fn default() -> Self {
        MovementConfig {
            model: MovementModel::Auto,
            detour: std::f32::consts::SQRT_2,
            speed_kmh: 15.0,
            pace: StraightPace::Fixed,
        }
    }
}

impl MovementConfig {
    /// Checks the values (called by [`crate::config::SimConfig::validate`]).
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |field: &str, value: f32, expected: &str| {
            Err(crate::EngineError::ConfigValue {
                field: field.into(),
                value: value.to_string(),
                expected: expected.into(),
            })
        };
        if !(self.detour.is_finite() && self.detour >= 1.0) {
            return bad(
                "movement.detour",
                self.detour,
                "a factor of at least 1 (a route is never shorter than the straight line)",
            );
        }
        if !(self.speed_kmh.is_finite() && self.speed_kmh > 0.0 && self.speed_kmh <= 200.0) {
            return bad(
                "movement.speed_kmh",
                self.speed_kmh,
                "a speed in (0, 200] km/h",
            );
        }
        Ok(())
    }
}

/// The straight-line model's geometry: detour factor and base speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StraightLine {
    /// Driven metres per straight-line metre.
    pub detour: f32,
    /// Speed, m/s.
    pub speed_mps: f32,
}

impl StraightLine {
    /// The model of a configuration.
    pub fn of(config: &MovementConfig) -> Self {
        StraightLine {
            detour: config.detour,
            speed_mps: config.speed_kmh / 3.6,
        }
    }

    /// Free-flow seconds from `a` to `b`.
    pub fn time_s(&self, a: Vec2, b: Vec2) -> f32 {
        a.distance(b) * self.detour / self.speed_mps
    }

    /// The straight route from `a` to `b`.
    pub fn route(&self, a: Vec2, b: Vec2) -> Route {
        let d = a.distance(b) * self.detour;
        Route {
            points: smallvec::smallvec![a, b],
            cum_time_s: smallvec::smallvec![0.0, d / self.speed_mps],
            distance_m: d,
        }
    }
}

/// What the stages route with: the road network or the straight-line model.
#[derive(Debug, Clone)]
pub enum Router {
    /// Fastest paths on a road network.
    Road(Arc<RoadNetwork>),
    /// Straight segments.
    Straight(StraightLine),
}

impl Router {
    /// `road` or `straight`, for manifests.
    pub fn kind(&self) -> MovementModel {
        match self {
            Router::Road(_) => MovementModel::Road,
            Router::Straight(_) => MovementModel::Straight,
        }
    }

    /// The road network, if legs follow one.
    pub fn network(&self) -> Option<&RoadNetwork> {
        match self {
            Router::Road(n) => Some(n),
            Router::Straight(_) => None,
        }
    }

    /// The route of a leg from `from` to `to`, with free-flow times.
    pub fn route(&self, from: Vec2, to: Vec2) -> Route {
        match self {
            Router::Road(n) => n.route(from, to),
            Router::Straight(s) => s.route(from, to),
        }
    }

    /// Free-flow seconds between every pair of places (`(id, centre)`).
    pub fn travel_table(&self, places: &[(u32, Vec2)]) -> TravelTable {
        match self {
            Router::Road(n) => TravelTable::build(n, places),
            Router::Straight(s) => {
                let n = places.len();
                let mut seconds = Vec::with_capacity(n * n);
                for a in places {
                    for b in places {
                        seconds.push(s.time_s(a.1, b.1));
                    }
                }
                TravelTable {
                    ids: places.iter().map(|p| p.0).collect(),
                    nodes: vec![u32::MAX; n],
                    seconds,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_legs_take_the_originals_time() {
        let s = StraightLine::of(&MovementConfig::default());
        // 1 km straight: √2 km driven at 15 km/h = 339.4 s.
        let r = s.route(Vec2::ZERO, Vec2::new(600.0, 800.0));
        assert_eq!(r.points.len(), 2);
        assert!((r.distance_m - 1414.2).abs() < 0.1, "{}", r.distance_m);
        assert!((r.time_s() - 339.41).abs() < 0.05, "{}", r.time_s());
        let t = Router::Straight(s).travel_table(&[(3, Vec2::ZERO), (7, Vec2::new(0.0, 1000.0))]);
        assert_eq!(t.ids, vec![3, 7]);
        assert_eq!(t.get(0, 0), 0.0);
        assert!((t.get(0, 1) - 339.41).abs() < 0.05);
    }

    #[test]
    fn unknown_models_are_errors_listing_the_known_ones() {
        let e = toml::from_str::<MovementConfig>("model = \"teleport\"").unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains("auto") && m.contains("road") && m.contains("straight"),
            "{m}"
        );
    }
}
