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
    let mut h = Checksum::default();
    h.update(trips);
    h.finish()
}

/// [`checksum`] of trips handed over in pieces: the same digest as of them all at once.
#[derive(Default)]
pub struct Checksum {
    hasher: Sha256,
    block: Vec<u8>,
}

impl Checksum {
    /// Adds `trips` (after those added before).
    pub fn update(&mut self, trips: &[Trip]) {
        // The same bytes as hashing field by field, handed over a block at a time: eight
        // small updates per trip made hashing a synthetic history cost as much as drawing it.
        const TRIP_BYTES: usize = 8 + 8 + 6 * 4;
        let block = &mut self.block;
        for chunk in trips.chunks(1024) {
            block.clear();
            block.reserve(TRIP_BYTES * chunk.len());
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
            self.hasher.update(&*block);
        }
    }

    /// The digest, hex.
    pub fn finish(self) -> String {
        format!("{:x}", self.hasher.finalize())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Trips hashed in pieces, at any cuts (inside and across the hasher's blocks of 1 024),
    /// give the digest of them hashed at once.
    #[test]
    fn a_checksum_in_pieces_is_the_checksum_at_once() {
        let trips: Vec<Trip> = (0..2_500u64)
            .map(|i| Trip {
                id: i,
                request_s: i as i64 * 7,
                origin: Vec2::new(i as f32, 1.0),
                dest: Vec2::new(2.0, i as f32 * 0.5),
                duration_s: 300.0 + i as f32,
                distance_m: 1_000.0,
            })
            .collect();
        let whole = checksum(&trips);
        for cuts in [
            vec![0, 2_500],
            vec![1, 1_024, 1_025, 2_048],
            vec![700, 1_900],
        ] {
            let mut h = Checksum::default();
            let mut at = 0;
            for &cut in &cuts {
                h.update(&trips[at..cut]);
                at = cut;
            }
            h.update(&trips[at..]);
            assert_eq!(h.finish(), whole, "cuts {cuts:?}");
        }
        assert_ne!(checksum(&trips[..2_499]), whole);
    }
}
