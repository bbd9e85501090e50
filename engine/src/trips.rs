//! Trip records: the requests a run replays.
//!
//! A [`Trip`] is one passenger journey as recorded (or generated): when it was requested,
//! where from and to, and how long the ride took. Times are whole seconds relative to the
//! run's start, so a trip table can be shifted between calendars without loss.

use crate::clock::SimSeconds;
use glam::Vec2;
use sha2::{Digest, Sha256};

/// One trip request.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trip {
    /// Unique id within the scenario (stable across runs: the output key).
    pub id: u64,
    /// Request (= recorded pickup) time, seconds since the run's start.
    pub request_s: SimSeconds,
    /// Pickup point, local metres.
    pub origin: Vec2,
    /// Drop-off point, local metres.
    pub dest: Vec2,
    /// Recorded ride duration, seconds.
    pub duration_s: f32,
    /// Recorded ride distance, metres.
    pub distance_m: f32,
}

/// Sorts trips into replay order: by request time, then id.
pub fn sort_for_replay(trips: &mut [Trip]) {
    trips.sort_by(|a, b| a.request_s.cmp(&b.request_s).then(a.id.cmp(&b.id)));
}

/// SHA-256 over every field of every trip, in order: the checksum a manifest records for
/// generated or prepared requests.
pub fn checksum(trips: &[Trip]) -> String {
    let mut h = Sha256::new();
    for t in trips {
        h.update(t.id.to_le_bytes());
        h.update(t.request_s.to_le_bytes());
        for v in [
            t.origin.x,
            t.origin.y,
            t.dest.x,
            t.dest.y,
            t.duration_s,
            t.distance_m,
        ] {
            h.update(v.to_le_bytes());
        }
    }
    format!("{:x}", h.finalize())
}
