//! The result files: their schemas, defined once, and a streaming Parquet writer.
//!
//! Every run writes into its output directory:
//! - `summary.parquet`: one row per run ([`SummaryRow`]);
//! - `timeseries.parquet`: one row per time bin ([`TimeseriesRow`]);
//! - `requests.parquet`: one row per request ([`RequestRow`]);
//! - `vehicles.parquet`: one row per vehicle ([`VehicleRow`]);
//! - optionally `positions.parquet`, `dispatches.parquet` and `forecast.parquet` (see
//!   [`trace`]);
//! - `manifest.json` (see [`crate::manifest`]).
//!
//! Units are in the column names (`_s` seconds, `_m` metres); times of day are local
//! `timestamp[ms]` without zone (TLC records are local New York time). Nullable columns
//! are null where a value does not exist (the wait of a rejected request), never a
//! sentinel. Files are zstd-compressed and written in row groups as rows arrive, so a run's
//! memory does not grow with its request log. Only the Record stage writes them.

use crate::error::{EngineError, Result};
use arrow_array::builder::{
    BooleanBuilder, Float64Builder, Int64Builder, StringBuilder, TimestampMillisecondBuilder,
    UInt32Builder, UInt64Builder,
};
use arrow_array::{ArrayRef, RecordBatch};
use arrow_schema::{DataType, Field, Schema, SchemaRef, TimeUnit};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A row type with a fixed Arrow schema.
pub trait Table: Sized {
    /// File name in the output directory.
    const FILE: &'static str;
    /// The schema.
    fn schema() -> SchemaRef;
    /// Rows to a record batch in `schema()`.
    fn to_batch(rows: &[Self]) -> RecordBatch;
}

fn field(name: &str, dt: DataType, nullable: bool) -> Field {
    Field::new(name, dt, nullable)
}

fn ts() -> DataType {
    DataType::Timestamp(TimeUnit::Millisecond, None)
}

fn batch(schema: SchemaRef, cols: Vec<ArrayRef>) -> RecordBatch {
    RecordBatch::try_new(schema, cols).expect("columns are built to match the table's schema")
}

macro_rules! col {
    ($builder:ty, $rows:expr, |$r:ident| $value:expr) => {{
        let mut b = <$builder>::with_capacity($rows.len());
        for $r in $rows {
            b.append_option($value);
        }
        Arc::new(b.finish()) as ArrayRef
    }};
}

macro_rules! str_col {
    ($rows:expr, |$r:ident| $value:expr) => {{
        let mut b = StringBuilder::new();
        for $r in $rows {
            b.append_option($value);
        }
        Arc::new(b.finish()) as ArrayRef
    }};
}

/// One run's headline metrics (the paper's definitions; see the README).
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    /// Scenario name (`synthetic`, or the prepared scenario's).
    pub scenario: String,
    /// Policy name.
    pub policy: String,
    /// Root seed.
    pub seed: u64,
    /// Vehicles.
    pub fleet_size: u32,
    /// Reject penalty λ, for policies that use it.
    pub lambda: Option<f64>,
    /// Horizon T, for policies that use it.
    pub horizon: Option<u32>,
    /// Local start of the run, ms since the epoch (naive).
    pub start_ms: i64,
    /// Simulated minutes.
    pub duration_min: u32,
    /// Warm-up minutes (excluded).
    pub warmup_min: u32,
    /// Requests in the measured window.
    pub requests: u64,
    /// Of which matched.
    pub accepted: u64,
    /// Of which rejected.
    pub rejected: u64,
    /// Rejected for want of a vehicle in range.
    pub rejected_no_vehicle: u64,
    /// Rejected for a too-long pickup ETA.
    pub rejected_pickup_eta: u64,
    /// rejected / requests.
    pub reject_rate: Option<f64>,
    /// Mean request-to-pickup time over accepted requests, s.
    pub mean_wait_s: Option<f64>,
    /// Empty driving time (to pickups and dispatch targets) / accepted requests, s.
    pub idle_cruising_s_per_accepted: Option<f64>,
    /// Mean over vehicles of occupied time / window length.
    pub utilisation_mean: f64,
    /// Least utilised vehicle's share.
    pub utilisation_min: f64,
    /// Dispatch orders carried out in the window.
    pub dispatches: u64,
    /// Policy commands dropped as invalid.
    pub invalid_commands: u64,
}

impl Table for SummaryRow {
    const FILE: &'static str = "summary.parquet";

    fn schema() -> SchemaRef {
        use DataType::*;
        Arc::new(Schema::new(vec![
            field("scenario", Utf8, false),
            field("policy", Utf8, false),
            field("seed", UInt64, false),
            field("fleet_size", UInt32, false),
            field("lambda", Float64, true),
            field("horizon", UInt32, true),
            field("start", ts(), false),
            field("duration_min", UInt32, false),
            field("warmup_min", UInt32, false),
            field("requests", UInt64, false),
            field("accepted", UInt64, false),
            field("rejected", UInt64, false),
            field("rejected_no_vehicle", UInt64, false),
            field("rejected_pickup_eta", UInt64, false),
            field("reject_rate", Float64, true),
            field("mean_wait_s", Float64, true),
            field("idle_cruising_s_per_accepted", Float64, true),
            field("utilisation_mean", Float64, false),
            field("utilisation_min", Float64, false),
            field("dispatches", UInt64, false),
            field("invalid_commands", UInt64, false),
        ]))
    }

    fn to_batch(rows: &[Self]) -> RecordBatch {
        batch(
            Self::schema(),
            vec![
                str_col!(rows, |r| Some(&r.scenario)),
                str_col!(rows, |r| Some(&r.policy)),
                col!(UInt64Builder, rows, |r| Some(r.seed)),
                col!(UInt32Builder, rows, |r| Some(r.fleet_size)),
                col!(Float64Builder, rows, |r| r.lambda),
                col!(UInt32Builder, rows, |r| r.horizon),
                col!(TimestampMillisecondBuilder, rows, |r| Some(r.start_ms)),
                col!(UInt32Builder, rows, |r| Some(r.duration_min)),
                col!(UInt32Builder, rows, |r| Some(r.warmup_min)),
                col!(UInt64Builder, rows, |r| Some(r.requests)),
                col!(UInt64Builder, rows, |r| Some(r.accepted)),
                col!(UInt64Builder, rows, |r| Some(r.rejected)),
                col!(UInt64Builder, rows, |r| Some(r.rejected_no_vehicle)),
                col!(UInt64Builder, rows, |r| Some(r.rejected_pickup_eta)),
                col!(Float64Builder, rows, |r| r.reject_rate),
                col!(Float64Builder, rows, |r| r.mean_wait_s),
                col!(Float64Builder, rows, |r| r.idle_cruising_s_per_accepted),
                col!(Float64Builder, rows, |r| Some(r.utilisation_mean)),
                col!(Float64Builder, rows, |r| Some(r.utilisation_min)),
                col!(UInt64Builder, rows, |r| Some(r.dispatches)),
                col!(UInt64Builder, rows, |r| Some(r.invalid_commands)),
            ],
        )
    }
}

/// One time bin.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeseriesRow {
    /// Bin start, seconds since the run's start.
    pub bin_start_s: i64,
    /// Bin start, local time, ms.
    pub time_ms: i64,
    /// Whether the bin lies in the measured window (after warm-up).
    pub in_window: bool,
    /// Requests that arrived in the bin.
    pub requests: u64,
    /// Of which matched.
    pub accepted: u64,
    /// Of which rejected.
    pub rejected: u64,
    /// Mean wait of the bin's accepted requests, s.
    pub mean_wait_s: Option<f64>,
    /// Empty driving seconds spent in the bin (en route + dispatched).
    pub idle_cruising_s: f64,
    /// Dispatch orders given in the bin.
    pub dispatches: u64,
    /// Vehicles idle at the bin's end.
    pub idle: u32,
    /// Vehicles driving to a dispatch target at the bin's end.
    pub dispatched: u32,
    /// Vehicles driving to a pickup at the bin's end.
    pub en_route: u32,
    /// Vehicles carrying a passenger at the bin's end.
    pub occupied: u32,
}

impl Table for TimeseriesRow {
    const FILE: &'static str = "timeseries.parquet";

    fn schema() -> SchemaRef {
        use DataType::*;
        Arc::new(Schema::new(vec![
            field("bin_start_s", Int64, false),
            field("time", ts(), false),
            field("in_window", Boolean, false),
            field("requests", UInt64, false),
            field("accepted", UInt64, false),
            field("rejected", UInt64, false),
            field("mean_wait_s", Float64, true),
            field("idle_cruising_s", Float64, false),
            field("dispatches", UInt64, false),
            field("idle", UInt32, false),
            field("dispatched", UInt32, false),
            field("en_route", UInt32, false),
            field("occupied", UInt32, false),
        ]))
    }

    fn to_batch(rows: &[Self]) -> RecordBatch {
        batch(
            Self::schema(),
            vec![
                col!(Int64Builder, rows, |r| Some(r.bin_start_s)),
                col!(TimestampMillisecondBuilder, rows, |r| Some(r.time_ms)),
                col!(BooleanBuilder, rows, |r| Some(r.in_window)),
                col!(UInt64Builder, rows, |r| Some(r.requests)),
                col!(UInt64Builder, rows, |r| Some(r.accepted)),
                col!(UInt64Builder, rows, |r| Some(r.rejected)),
                col!(Float64Builder, rows, |r| r.mean_wait_s),
                col!(Float64Builder, rows, |r| Some(r.idle_cruising_s)),
                col!(UInt64Builder, rows, |r| Some(r.dispatches)),
                col!(UInt32Builder, rows, |r| Some(r.idle)),
                col!(UInt32Builder, rows, |r| Some(r.dispatched)),
                col!(UInt32Builder, rows, |r| Some(r.en_route)),
                col!(UInt32Builder, rows, |r| Some(r.occupied)),
            ],
        )
    }
}

/// One request, written once its fate is sealed (rejected, dropped off, or the run ended).
#[derive(Debug, Clone, PartialEq)]
pub struct RequestRow {
    /// Request id (the trip's id).
    pub request_id: u64,
    /// Request time, seconds since the run's start.
    pub request_s: i64,
    /// Request time, local, ms.
    pub request_time_ms: i64,
    /// Whether it counts in the metrics (requested after warm-up).
    pub in_window: bool,
    /// Pickup longitude.
    pub origin_lon: f64,
    /// Pickup latitude.
    pub origin_lat: f64,
    /// Drop-off longitude.
    pub dest_lon: f64,
    /// Drop-off latitude.
    pub dest_lat: f64,
    /// Pickup cell.
    pub origin_cell: u32,
    /// Drop-off cell.
    pub dest_cell: u32,
    /// Recorded ride duration, s.
    pub ride_duration_s: f64,
    /// Recorded ride distance, m.
    pub ride_distance_m: f64,
    /// `accepted` or `rejected`.
    pub status: &'static str,
    /// Why it was rejected.
    pub reject_reason: Option<&'static str>,
    /// The vehicle that took it.
    pub vehicle_id: Option<u32>,
    /// Straight-line vehicle-to-pickup distance at assignment, m.
    pub pickup_distance_m: Option<f64>,
    /// Wait from request to pickup, s.
    pub wait_s: Option<f64>,
    /// Pickup, seconds since the run's start.
    pub pickup_s: Option<f64>,
    /// Drop-off, seconds since the run's start (null if after the run's end).
    pub dropoff_s: Option<f64>,
}

impl Table for RequestRow {
    const FILE: &'static str = "requests.parquet";

    fn schema() -> SchemaRef {
        use DataType::*;
        Arc::new(Schema::new(vec![
            field("request_id", UInt64, false),
            field("request_s", Int64, false),
            field("request_time", ts(), false),
            field("in_window", Boolean, false),
            field("origin_lon", Float64, false),
            field("origin_lat", Float64, false),
            field("dest_lon", Float64, false),
            field("dest_lat", Float64, false),
            field("origin_cell", UInt32, false),
            field("dest_cell", UInt32, false),
            field("ride_duration_s", Float64, false),
            field("ride_distance_m", Float64, false),
            field("status", Utf8, false),
            field("reject_reason", Utf8, true),
            field("vehicle_id", UInt32, true),
            field("pickup_distance_m", Float64, true),
            field("wait_s", Float64, true),
            field("pickup_s", Float64, true),
            field("dropoff_s", Float64, true),
        ]))
    }

    fn to_batch(rows: &[Self]) -> RecordBatch {
        batch(
            Self::schema(),
            vec![
                col!(UInt64Builder, rows, |r| Some(r.request_id)),
                col!(Int64Builder, rows, |r| Some(r.request_s)),
                col!(TimestampMillisecondBuilder, rows, |r| Some(
                    r.request_time_ms
                )),
                col!(BooleanBuilder, rows, |r| Some(r.in_window)),
                col!(Float64Builder, rows, |r| Some(r.origin_lon)),
                col!(Float64Builder, rows, |r| Some(r.origin_lat)),
                col!(Float64Builder, rows, |r| Some(r.dest_lon)),
                col!(Float64Builder, rows, |r| Some(r.dest_lat)),
                col!(UInt32Builder, rows, |r| Some(r.origin_cell)),
                col!(UInt32Builder, rows, |r| Some(r.dest_cell)),
                col!(Float64Builder, rows, |r| Some(r.ride_duration_s)),
                col!(Float64Builder, rows, |r| Some(r.ride_distance_m)),
                str_col!(rows, |r| Some(r.status)),
                str_col!(rows, |r| r.reject_reason),
                col!(UInt32Builder, rows, |r| r.vehicle_id),
                col!(Float64Builder, rows, |r| r.pickup_distance_m),
                col!(Float64Builder, rows, |r| r.wait_s),
                col!(Float64Builder, rows, |r| r.pickup_s),
                col!(Float64Builder, rows, |r| r.dropoff_s),
            ],
        )
    }
}

/// One vehicle's day, over the measured window.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleRow {
    /// Vehicle id.
    pub vehicle_id: u32,
    /// Seconds carrying passengers.
    pub occupied_s: f64,
    /// Seconds driving empty to pickups.
    pub en_route_s: f64,
    /// Seconds driving empty to dispatch targets.
    pub dispatched_s: f64,
    /// Seconds parked idle.
    pub idle_s: f64,
    /// `en_route_s + dispatched_s`.
    pub idle_cruising_s: f64,
    /// Passengers picked up.
    pub trips: u64,
    /// Dispatch orders received.
    pub dispatches: u64,
    /// `occupied_s` / window length.
    pub utilisation: f64,
}

impl Table for VehicleRow {
    const FILE: &'static str = "vehicles.parquet";

    fn schema() -> SchemaRef {
        use DataType::*;
        Arc::new(Schema::new(vec![
            field("vehicle_id", UInt32, false),
            field("occupied_s", Float64, false),
            field("en_route_s", Float64, false),
            field("dispatched_s", Float64, false),
            field("idle_s", Float64, false),
            field("idle_cruising_s", Float64, false),
            field("trips", UInt64, false),
            field("dispatches", UInt64, false),
            field("utilisation", Float64, false),
        ]))
    }

    fn to_batch(rows: &[Self]) -> RecordBatch {
        batch(
            Self::schema(),
            vec![
                col!(UInt32Builder, rows, |r| Some(r.vehicle_id)),
                col!(Float64Builder, rows, |r| Some(r.occupied_s)),
                col!(Float64Builder, rows, |r| Some(r.en_route_s)),
                col!(Float64Builder, rows, |r| Some(r.dispatched_s)),
                col!(Float64Builder, rows, |r| Some(r.idle_s)),
                col!(Float64Builder, rows, |r| Some(r.idle_cruising_s)),
                col!(UInt64Builder, rows, |r| Some(r.trips)),
                col!(UInt64Builder, rows, |r| Some(r.dispatches)),
                col!(Float64Builder, rows, |r| Some(r.utilisation)),
            ],
        )
    }
}

/// zstd-compressed Parquet, as every movi table is written.
fn writer_properties() -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(
            ZstdLevel::try_new(3).expect("zstd level 3 is valid"),
        ))
        .build()
}

/// Rows buffered before a row group is written.
const ROW_GROUP: usize = 65_536;

/// Where a [`TableWriter`]'s row groups go.
enum Sink {
    /// Straight into the Parquet file (`FILE.tmp`).
    Parquet(ArrowWriter<File>),
    /// Into IPC segments a snapshot can resume (see [`spool`]), Parquet at the end.
    Spool(spool::Spool),
}

/// Streams rows of one table into a Parquet file. Rows go to `FILE.tmp`, renamed to
/// `FILE` only when [`TableWriter::finish`] succeeds, so a crashed run leaves no file that
/// looks complete (and any stale `FILE` from an earlier run is removed up front). A
/// spooled writer ([`TableWriter::create_spooled`]) streams into a [`spool`] instead and
/// writes the same Parquet bytes at the end.
pub struct TableWriter<R: Table> {
    path: PathBuf,
    tmp: PathBuf,
    sink: Option<Sink>,
    buffer: Vec<R>,
    rows: u64,
}

/// The spool directory of `dir/FILE`.
fn spool_dir(dir: &Path, file: &str) -> PathBuf {
    dir.join(crate::snapshot::SNAPSHOT_DIR)
        .join("spool")
        .join(file)
}

impl<R: Table> TableWriter<R> {
    fn open(dir: &Path, sink: impl FnOnce(&Path) -> Result<Sink>) -> Result<Self> {
        let path = dir.join(R::FILE);
        let tmp = dir.join(format!("{}.tmp", R::FILE));
        if path.exists() {
            std::fs::remove_file(&path).map_err(|e| EngineError::Output {
                path: path.clone(),
                message: format!("removing the old file: {e}"),
            })?;
        }
        let sink = sink(&tmp)?;
        Ok(TableWriter {
            path,
            tmp,
            sink: Some(sink),
            buffer: Vec::with_capacity(1024),
            rows: 0,
        })
    }

    /// Creates `dir/R::FILE`.
    pub fn create(dir: &Path) -> Result<Self> {
        let path = dir.join(R::FILE);
        TableWriter::open(dir, |tmp| {
            let err = |m: String| EngineError::Output {
                path: path.clone(),
                message: m,
            };
            let file = File::create(tmp).map_err(|e| err(e.to_string()))?;
            let writer = ArrowWriter::try_new(file, R::schema(), Some(writer_properties()))
                .map_err(|e| err(e.to_string()))?;
            Ok(Sink::Parquet(writer))
        })
    }

    /// Creates `dir/R::FILE`, spooling rows until [`TableWriter::finish`] so that
    /// [`TableWriter::checkpoint`] can mark a point to resume from.
    pub fn create_spooled(dir: &Path) -> Result<Self> {
        let sdir = spool_dir(dir, R::FILE);
        TableWriter::open(dir, |_| {
            Ok(Sink::Spool(spool::Spool::create(&sdir, R::schema())?))
        })
    }

    /// Reopens the spool of `dir/R::FILE` as it was at `mark`.
    pub fn resume_spooled(dir: &Path, mark: SpoolMark) -> Result<Self> {
        let sdir = spool_dir(dir, R::FILE);
        let mut w = TableWriter::open(dir, |_| {
            Ok(Sink::Spool(spool::Spool::resume(&sdir, R::schema(), mark)?))
        })?;
        w.rows = mark.rows;
        Ok(w)
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rows written or buffered so far.
    pub fn rows(&self) -> u64 {
        self.rows + self.buffer.len() as u64
    }

    /// Adds a row (flushing a row group when the buffer is full).
    pub fn push(&mut self, row: R) -> Result<()> {
        self.buffer.push(row);
        if self.buffer.len() >= ROW_GROUP {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let batch = R::to_batch(&self.buffer);
        match self.sink.as_mut().expect("the sink is open until finish") {
            Sink::Parquet(writer) => writer.write(&batch).map_err(|e| EngineError::Output {
                path: self.path.clone(),
                message: e.to_string(),
            })?,
            Sink::Spool(spool) => spool.write(&batch)?,
        }
        self.rows += self.buffer.len() as u64;
        self.buffer.clear();
        Ok(())
    }

    /// Makes every row so far durable in the spool and returns the mark a snapshot
    /// records. A writer that is not spooled cannot be resumed: an error.
    pub fn checkpoint(&mut self) -> Result<SpoolMark> {
        if !matches!(self.sink, Some(Sink::Spool(_))) {
            return Err(EngineError::Output {
                path: self.path.clone(),
                message: "written directly to Parquet, so it cannot be snapshotted (build the \
                          run with snapshots enabled)"
                    .into(),
            });
        }
        self.flush()?;
        let Some(Sink::Spool(spool)) = self.sink.as_mut() else {
            unreachable!("checked above");
        };
        let segments = spool.close_segment()?;
        Ok(SpoolMark {
            segments,
            rows: self.rows,
        })
    }

    /// Writes what is buffered and closes the file; returns the row count.
    pub fn finish(mut self) -> Result<u64> {
        self.flush()?;
        let sink = self.sink.take().expect("finish is called once");
        let err = |m: String| EngineError::Output {
            path: self.path.clone(),
            message: m,
        };
        let writer = match sink {
            Sink::Parquet(w) => Ok(w),
            Sink::Spool(spool) => File::create(&self.tmp)
                .map_err(|e| err(e.to_string()))
                .and_then(|file| {
                    let mut w = ArrowWriter::try_new(file, R::schema(), Some(writer_properties()))
                        .map_err(|e| err(e.to_string()))?;
                    spool.drain_into(&mut w, ROW_GROUP, &self.path)?;
                    Ok(w)
                }),
        };
        let done = writer
            .and_then(|w| w.close().map_err(|e| err(e.to_string())))
            .and_then(|_| {
                std::fs::rename(&self.tmp, &self.path)
                    .map_err(|e| err(format!("renaming {} into place: {e}", self.tmp.display())))
            });
        if done.is_err() {
            let _ = std::fs::remove_file(&self.tmp);
        }
        done.map(|()| self.rows)
    }
}

impl<R: Table> Drop for TableWriter<R> {
    /// A writer dropped before [`TableWriter::finish`] (a failed or aborted run) removes
    /// its temporary file: a `.tmp` left behind would only keep a full disk full. A spool
    /// stays: it is what a snapshot resumes.
    fn drop(&mut self) {
        if let Some(Sink::Parquet(_)) = self.sink.take() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Writes a whole table at once.
pub fn write_table<R: Table>(dir: &Path, rows: Vec<R>) -> Result<u64> {
    let mut w = TableWriter::<R>::create(dir)?;
    for r in rows {
        w.push(r)?;
    }
    w.finish()
}

/// Writes one record batch to `path` (zstd), through a temporary file and a rename.
pub fn write_batch(path: &Path, batch: &RecordBatch) -> Result<()> {
    let err = |m: String| EngineError::Output {
        path: path.to_path_buf(),
        message: m,
    };
    let tmp = path.with_extension("parquet.tmp");
    let file = File::create(&tmp).map_err(|e| err(e.to_string()))?;
    let written = (|| {
        let mut w = ArrowWriter::try_new(file, batch.schema(), Some(writer_properties()))
            .map_err(|e| err(e.to_string()))?;
        w.write(batch).map_err(|e| err(e.to_string()))?;
        w.close().map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(format!("renaming into place: {e}")))
    })();
    if written.is_err() {
        // Never leave a `.parquet.tmp` behind (a full disk would stay full).
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Reads every batch of a Parquet file.
pub fn read_batches(path: &Path) -> Result<Vec<RecordBatch>> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let err = |m: String| EngineError::Input {
        path: path.to_path_buf(),
        message: m,
    };
    let file = File::open(path).map_err(|e| EngineError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| err(format!("not a readable Parquet file: {e}")))?
        .build()
        .map_err(|e| err(e.to_string()))?;
    reader.map(|b| b.map_err(|e| err(e.to_string()))).collect()
}

/// The non-null column `name` of a batch read from `path`, as primitive type `T`; a
/// missing column, another type or a null is an error naming the file and the column.
pub fn column<T: arrow_array::ArrowPrimitiveType>(
    batch: &RecordBatch,
    name: &str,
    path: &Path,
) -> Result<arrow_array::PrimitiveArray<T>> {
    use arrow_array::Array;
    use arrow_array::cast::AsArray;
    let err = |m: String| EngineError::Input {
        path: path.to_path_buf(),
        message: format!("column `{name}`: {m}"),
    };
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| err("missing".into()))?;
    let typed = col.as_primitive_opt::<T>().ok_or_else(|| {
        err(format!(
            "type {}, expected {}",
            col.data_type(),
            T::DATA_TYPE
        ))
    })?;
    if typed.null_count() > 0 {
        return Err(err(format!("{} nulls, expected none", typed.null_count())));
    }
    Ok(typed.clone())
}

pub mod spool;
pub mod trace;
pub use spool::SpoolMark;
pub use trace::{DispatchRow, ForecastRow, PositionRow};
