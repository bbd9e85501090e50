//! The recorder's part of a snapshot: its ledgers, the rows still open, and where each
//! output table had got to (see [`movi_engine::output::spool`]).

use super::{Bin, Books, Ledger, Totals};
use movi_engine::config::VehicleStateKind;
use movi_engine::output::{RequestRow, SpoolMark, Table, TableWriter};
use movi_engine::{EngineError, Result};
use std::path::Path;

/// How a run opens its output tables.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum OutputMode {
    /// Straight into Parquet: the fastest, but such a run cannot be snapshotted.
    #[default]
    Direct,
    /// Spooled from the start, so that snapshots can mark where each table is.
    Spooled,
    /// Spooled, continuing from a snapshot's marks.
    Resumed(WritersMark),
}

impl OutputMode {
    /// Opens `dir/R::FILE` if `wanted` (`mark` picks the table's mark out of a
    /// snapshot's). A resumed table the snapshot has no mark for is an error.
    pub(crate) fn open<R: Table>(
        &self,
        dir: &Path,
        wanted: bool,
        mark: impl FnOnce(&WritersMark) -> Option<SpoolMark>,
    ) -> Result<Option<TableWriter<R>>> {
        if !wanted {
            return Ok(None);
        }
        Ok(Some(match self {
            OutputMode::Direct => TableWriter::create(dir)?,
            OutputMode::Spooled => TableWriter::create_spooled(dir)?,
            OutputMode::Resumed(marks) => match mark(marks) {
                Some(m) => TableWriter::resume_spooled(dir, m)?,
                None => {
                    return Err(EngineError::Output {
                        path: dir.join(R::FILE),
                        message: "the snapshot did not write this table".into(),
                    });
                }
            },
        }))
    }

    /// Whether tables are spooled (and so a snapshot can be taken).
    pub fn spooled(&self) -> bool {
        !matches!(self, OutputMode::Direct)
    }
}

/// Where each output table was at a snapshot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct WritersMark {
    /// `timeseries.parquet`.
    pub timeseries: SpoolMark,
    /// `requests.parquet`, if written.
    pub requests: Option<SpoolMark>,
    /// `positions.parquet`, if written.
    pub positions: Option<SpoolMark>,
    /// `dispatches.parquet`, if written.
    pub dispatches: Option<SpoolMark>,
    /// `forecast.parquet`, if written (absent from snapshots older than the table).
    #[serde(default)]
    pub forecast: Option<SpoolMark>,
}

/// A request row still open (its passenger not yet dropped off), with its labels as
/// strings (the row keeps `&'static str`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct OpenRow {
    request_id: u64,
    request_s: i64,
    request_time_ms: i64,
    in_window: bool,
    lonlat: [f64; 4],
    cells: [u32; 2],
    ride: [f64; 2],
    status: String,
    reject_reason: Option<String>,
    vehicle_id: Option<u32>,
    pickup_distance_m: Option<f64>,
    wait_s: Option<f64>,
    pickup_s: Option<f64>,
    dropoff_s: Option<f64>,
}

/// The statuses a request row may carry, for turning saved strings back into statics.
const LABELS: &[&str] = &["accepted", "rejected"];

fn label(s: &str) -> Result<&'static str> {
    use movi_engine::events::RejectReason;
    [
        RejectReason::NoVehicleInRange.as_str(),
        RejectReason::PickupTooFar.as_str(),
    ]
    .into_iter()
    .chain(LABELS.iter().copied())
    .find(|l| *l == s)
    .ok_or_else(|| EngineError::Output {
        path: "requests.parquet".into(),
        message: format!("a snapshot's open request row has the unknown label `{s}`"),
    })
}

impl OpenRow {
    fn of(r: &RequestRow) -> Self {
        OpenRow {
            request_id: r.request_id,
            request_s: r.request_s,
            request_time_ms: r.request_time_ms,
            in_window: r.in_window,
            lonlat: [r.origin_lon, r.origin_lat, r.dest_lon, r.dest_lat],
            cells: [r.origin_cell, r.dest_cell],
            ride: [r.ride_duration_s, r.ride_distance_m],
            status: r.status.to_string(),
            reject_reason: r.reject_reason.map(str::to_string),
            vehicle_id: r.vehicle_id,
            pickup_distance_m: r.pickup_distance_m,
            wait_s: r.wait_s,
            pickup_s: r.pickup_s,
            dropoff_s: r.dropoff_s,
        }
    }

    fn row(self) -> Result<RequestRow> {
        Ok(RequestRow {
            request_id: self.request_id,
            request_s: self.request_s,
            request_time_ms: self.request_time_ms,
            in_window: self.in_window,
            origin_lon: self.lonlat[0],
            origin_lat: self.lonlat[1],
            dest_lon: self.lonlat[2],
            dest_lat: self.lonlat[3],
            origin_cell: self.cells[0],
            dest_cell: self.cells[1],
            ride_duration_s: self.ride[0],
            ride_distance_m: self.ride[1],
            status: label(&self.status)?,
            reject_reason: self.reject_reason.as_deref().map(label).transpose()?,
            vehicle_id: self.vehicle_id,
            pickup_distance_m: self.pickup_distance_m,
            wait_s: self.wait_s,
            pickup_s: self.pickup_s,
            dropoff_s: self.dropoff_s,
        })
    }
}

/// The recorder's state at a tick boundary.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RecorderState {
    state: Vec<VehicleStateKind>,
    since: Vec<f64>,
    time_in: Vec<[f64; 4]>,
    recorded_s: f64,
    trips: Vec<u64>,
    dispatches: Vec<u64>,
    pending: Vec<OpenRow>,
    totals: Totals,
    bin: Bin,
    requests_written: u64,
    timeseries_written: u64,
    /// Where the tables were (none without an output directory).
    pub writers: Option<WritersMark>,
}

impl Books {
    /// The state a snapshot keeps; spooled tables are checkpointed first (every row so
    /// far made durable), and tables written straight to Parquet are an error. `trace`:
    /// the trace tables' marks (positions, dispatches, forecast), taken where they are
    /// written, if the run writes files.
    pub(super) fn save_state(
        &mut self,
        trace: Option<[Option<SpoolMark>; 3]>,
    ) -> Result<RecorderState> {
        let writers = match (self.tables.as_mut(), trace) {
            (Some(t), Some([positions, dispatches, forecast])) => Some(WritersMark {
                timeseries: t.timeseries.checkpoint()?,
                requests: t.requests.as_mut().map(|w| w.checkpoint()).transpose()?,
                positions,
                dispatches,
                forecast,
            }),
            _ => None,
        };
        Ok(RecorderState {
            state: self.state.clone(),
            since: self.ledger.iter().map(|l| l.since).collect(),
            time_in: self.ledger.iter().map(|l| l.time_in).collect(),
            recorded_s: self.recorded_s,
            trips: self.ledger.iter().map(|l| l.trips).collect(),
            dispatches: self.ledger.iter().map(|l| l.dispatches).collect(),
            pending: {
                let mut rows: Vec<OpenRow> = self.pending.values().map(OpenRow::of).collect();
                rows.sort_by_key(|r| r.request_id);
                rows
            },
            totals: self.totals.clone(),
            bin: self.bin.clone(),
            requests_written: self.requests_written,
            timeseries_written: self.timeseries_written,
            writers,
        })
    }

    /// Takes back a saved state (the writers were reopened at their marks when the
    /// simulation was built from the snapshot).
    pub(super) fn restore_state(&mut self, s: RecorderState) -> Result<()> {
        let n = self.state.len();
        let lens = [
            s.state.len(),
            s.since.len(),
            s.time_in.len(),
            s.trips.len(),
            s.dispatches.len(),
        ];
        if lens.iter().any(|&l| l != n) {
            return Err(EngineError::Output {
                path: "snapshot".into(),
                message: format!(
                    "the snapshot's recorder has {lens:?} vehicles (states, ledger's starts, \
                     times, trips, dispatches), this run {n}"
                ),
            });
        }
        self.state = s.state;
        self.ledger = (0..n)
            .map(|v| Ledger {
                since: s.since[v],
                time_in: s.time_in[v],
                trips: s.trips[v],
                dispatches: s.dispatches[v],
            })
            .collect();
        self.recorded_s = s.recorded_s;
        self.pending = s
            .pending
            .into_iter()
            .map(|r| Ok((r.request_id, r.row()?)))
            .collect::<Result<_>>()?;
        self.totals = s.totals;
        self.bin = s.bin;
        self.requests_written = s.requests_written;
        self.timeseries_written = s.timeseries_written;
        Ok(())
    }
}
