//! The open request rows, by request id: a small map from id to a slot, and the rows in
//! slots that finished requests free for the next.
//!
//! A row is some 200 bytes; held in the hash map itself, a lookup at each of a request's
//! events (assigned, picked up, dropped off) read the map's control bytes and then the
//! row's own lines at a random place among the open requests' (~10 MB at ten times the
//! paper's New York). The id-to-slot map is a twentieth of that size.

use movi_engine::components::RequestId;
use movi_engine::output::RequestRow;
use rustc_hash::FxHashMap;

/// The open rows.
#[derive(Debug, Default)]
pub(super) struct PendingRows {
    slot: FxHashMap<RequestId, u32>,
    rows: Vec<Option<RequestRow>>,
    free: Vec<u32>,
}

impl PendingRows {
    /// Opens `row` for request `id`, replacing an open one of the same id.
    pub(super) fn insert(&mut self, id: RequestId, row: RequestRow) {
        if let Some(&s) = self.slot.get(&id) {
            self.rows[s as usize] = Some(row);
            return;
        }
        let s = match self.free.pop() {
            Some(s) => {
                self.rows[s as usize] = Some(row);
                s
            }
            None => {
                self.rows.push(Some(row));
                u32::try_from(self.rows.len() - 1).expect("fewer than 4 G open requests")
            }
        };
        self.slot.insert(id, s);
    }

    /// The open row of request `id`.
    pub(super) fn get_mut(&mut self, id: RequestId) -> Option<&mut RequestRow> {
        let s = *self.slot.get(&id)?;
        self.rows[s as usize].as_mut()
    }

    /// Closes the row of request `id`, returning it.
    pub(super) fn remove(&mut self, id: RequestId) -> Option<RequestRow> {
        let s = self.slot.remove(&id)?;
        self.free.push(s);
        self.rows[s as usize].take()
    }

    /// The open rows, in no particular order.
    pub(super) fn values(&self) -> impl Iterator<Item = &RequestRow> {
        self.rows.iter().flatten()
    }

    /// The open rows, taken, in no particular order.
    pub(super) fn into_values(self) -> impl Iterator<Item = RequestRow> {
        self.rows.into_iter().flatten()
    }
}

impl FromIterator<(RequestId, RequestRow)> for PendingRows {
    fn from_iter<I: IntoIterator<Item = (RequestId, RequestRow)>>(rows: I) -> Self {
        let mut pending = PendingRows::default();
        for (id, row) in rows {
            pending.insert(id, row);
        }
        pending
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use std::collections::BTreeMap;

    fn row(id: u64, mark: f64) -> RequestRow {
        RequestRow {
            request_id: id,
            request_s: 0,
            request_time_ms: 0,
            in_window: true,
            origin_lon: 0.0,
            origin_lat: 0.0,
            dest_lon: 0.0,
            dest_lat: 0.0,
            origin_cell: 0,
            dest_cell: 0,
            ride_duration_s: mark,
            ride_distance_m: 0.0,
            status: "accepted",
            reject_reason: None,
            vehicle_id: None,
            pickup_distance_m: None,
            wait_s: None,
            pickup_s: None,
            dropoff_s: None,
        }
    }

    /// Random opens, updates, replacements and closes, against an ordered map: the same
    /// rows by id throughout, slots reused (the slab never holds more than the most open).
    #[test]
    fn open_rows_behave_as_a_map() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut pending, mut want) = (PendingRows::default(), BTreeMap::new());
        let mut most = 0;
        for step in 0..20_000 {
            let id = rng.random_range(0..300u64);
            match rng.random_range(0..4) {
                0 | 1 => {
                    pending.insert(id, row(id, step as f64));
                    want.insert(id, row(id, step as f64));
                }
                2 => assert_eq!(pending.remove(id), want.remove(&id)),
                _ => {
                    if let Some(r) = pending.get_mut(id) {
                        r.wait_s = Some(step as f64);
                    }
                    if let Some(r) = want.get_mut(&id) {
                        r.wait_s = Some(step as f64);
                    }
                }
            }
            most = most.max(want.len());
            assert!(pending.rows.len() <= most);
        }
        let mut got: Vec<RequestRow> = pending.values().cloned().collect();
        got.sort_by_key(|r| r.request_id);
        assert_eq!(got, want.values().cloned().collect::<Vec<_>>());
        let rebuilt: PendingRows = want.iter().map(|(&id, r)| (id, r.clone())).collect();
        let mut taken: Vec<RequestRow> = rebuilt.into_values().collect();
        taken.sort_by_key(|r| r.request_id);
        assert_eq!(taken, got);
    }
}
