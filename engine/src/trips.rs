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
    // The same bytes as hashing field by field, handed over a block at a time: eight
    // small updates per trip made hashing a synthetic history cost as much as drawing it.
    const TRIP_BYTES: usize = 8 + 8 + 6 * 4;
    let mut h = Sha256::new();
    let mut block = Vec::with_capacity(TRIP_BYTES * 1024);
    for chunk in trips.chunks(1024) {
        block.clear();
        for t in chunk {
            block.extend_from_slice(&t.id.to_le_bytes());
            block.extend_from_slice(&t.request_s.to_le_bytes());
            for v in [
                t.origin.x,
                t.origin.y,
                t.dest.x,
                t.dest.y,
                t.duration_s,
                t.distance_m,
            ] {
                block.extend_from_slice(&v.to_le_bytes());
            }
        }
        h.update(&block);
    }
    format!("{:x}", h.finalize())
}
