//! Travel-time providers: how long an empty leg (to a pickup, to a dispatch target) takes.
//!
//! The paper predicts these with a learned ETA model. The engine only knows the trait:
//! the road network's free-flow time, scaled by an hour-of-day congestion profile, is the
//! built-in provider, and the models crate plugs in the learned one behind the same trait.
//! Providers are asked in batches — every leg of a tick in one call — so a neural model
//! runs one forward pass per tick, not one per vehicle.

use crate::clock::Calendar;
use bevy_ecs::prelude::*;
use glam::Vec2;

/// One leg whose duration is wanted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegQuery {
    /// Start, local metres.
    pub from: Vec2,
    /// End, local metres.
    pub to: Vec2,
    /// Departure's calendar features.
    pub when: Calendar,
    /// Length of the road route, metres.
    pub road_distance_m: f32,
    /// Free-flow time of the road route, seconds.
    pub road_time_s: f32,
}

/// Something that predicts leg durations in seconds.
pub trait TravelTimeProvider: Send + Sync {
    /// A short name for manifests and logs.
    fn name(&self) -> &str;
    /// Durations in seconds, one per leg, in order. Each must be finite and positive.
    fn leg_times(&self, legs: &[LegQuery]) -> Vec<f32>;
}

/// The provider a world uses, a resource.
#[derive(Resource)]
pub struct TravelTimes(pub Box<dyn TravelTimeProvider>);

/// Free-flow road time multiplied by an hour-of-day congestion factor.
#[derive(Debug, Clone, PartialEq)]
pub struct CongestedRoadTimes {
    /// Factor per hour of day (0..24), interpolated linearly between hour midpoints.
    pub hourly_factor: [f32; 24],
}

impl CongestedRoadTimes {
    /// No congestion: free-flow times.
    pub fn free_flow() -> Self {
        CongestedRoadTimes {
            hourly_factor: [1.0; 24],
        }
    }

    /// The factor at a fractional hour of day.
    pub fn factor(&self, hour: f32) -> f32 {
        interpolate_hourly(&self.hourly_factor, hour)
    }
}

/// Value of a 24-entry hourly profile at a fractional hour, linear between hour midpoints
/// and wrapping at midnight.
pub fn interpolate_hourly(profile: &[f32; 24], hour: f32) -> f32 {
    let h = (hour - 0.5).rem_euclid(24.0);
    let i = h.floor() as usize % 24;
    let f = h - h.floor();
    profile[i] * (1.0 - f) + profile[(i + 1) % 24] * f
}

impl TravelTimeProvider for CongestedRoadTimes {
    fn name(&self) -> &str {
        "congested_road_times"
    }

    fn leg_times(&self, legs: &[LegQuery]) -> Vec<f32> {
        legs.iter()
            .map(|l| (l.road_time_s * self.factor(l.when.hour)).max(1.0))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hourly_profile_interpolates_and_wraps() {
        let mut p = [1.0; 24];
        p[8] = 2.0;
        assert!((interpolate_hourly(&p, 8.5) - 2.0).abs() < 1e-6);
        assert!((interpolate_hourly(&p, 8.0) - 1.5).abs() < 1e-6);
        p[23] = 3.0;
        assert!((interpolate_hourly(&p, 0.0) - 2.0).abs() < 1e-6);
    }
}
