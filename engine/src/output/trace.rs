//! The optional trace tables, for maps, animations and the viewer:
//! - `positions.parquet` ([`PositionRow`], `output.positions_every_s`): every (or each
//!   listed) vehicle's position and state at every N-th second of the run;
//! - `dispatches.parquet` ([`DispatchRow`], `output.dispatches`): one row per dispatch
//!   order carried out;
//! - `forecast.parquet` ([`ForecastRow`], `output.forecast`): at every demand-forecast
//!   update, each cell's forecast requests beside its recent requests and idle vehicles —
//!   the maps the policies plan with, so a map can set idle supply against the demand the
//!   policy expected rather than the demand that came.
//!
//! All three stream through [`super::TableWriter`] like the request log, so a paper-scale day
//! of positions (8000 vehicles × 1440 minutes = 11.5 M rows) never sits in memory.

use super::*;

/// One vehicle at one sampled instant (the end of a tick, after dispatch).
#[derive(Debug, Clone, PartialEq)]
pub struct PositionRow {
    /// Seconds since the run's start.
    pub time_s: i64,
    /// Local time, ms.
    pub time_ms: i64,
    /// Vehicle id.
    pub vehicle_id: u32,
    /// Longitude.
    pub lon: f64,
    /// Latitude.
    pub lat: f64,
    /// `idle`, `dispatched`, `en_route` or `occupied`.
    pub state: &'static str,
}

impl Table for PositionRow {
    const FILE: &'static str = "positions.parquet";

    fn schema() -> SchemaRef {
        use DataType::*;
        Arc::new(Schema::new(vec![
            field("time_s", Int64, false),
            field("time", ts(), false),
            field("vehicle_id", UInt32, false),
            field("lon", Float64, false),
            field("lat", Float64, false),
            field("state", Utf8, false),
        ]))
    }

    fn to_batch(rows: &[Self]) -> RecordBatch {
        batch(
            Self::schema(),
            vec![
                col!(Int64Builder, rows, |r| Some(r.time_s)),
                col!(TimestampMillisecondBuilder, rows, |r| Some(r.time_ms)),
                col!(UInt32Builder, rows, |r| Some(r.vehicle_id)),
                col!(Float64Builder, rows, |r| Some(r.lon)),
                col!(Float64Builder, rows, |r| Some(r.lat)),
                str_col!(rows, |r| Some(r.state)),
            ],
        )
    }
}

/// One dispatch order carried out (every one lies in the measured window: dispatch runs
/// only after the warm-up, so the row count equals the summary's `dispatches`).
#[derive(Debug, Clone, PartialEq)]
pub struct DispatchRow {
    /// When the order was given, seconds since the run's start.
    pub time_s: i64,
    /// Local time, ms.
    pub time_ms: i64,
    /// Vehicle id.
    pub vehicle_id: u32,
    /// Where the vehicle was.
    pub from_lon: f64,
    /// Where the vehicle was.
    pub from_lat: f64,
    /// Where the move ends (the target, or where `dispatch.max_move_min` cuts it).
    pub to_lon: f64,
    /// Where the move ends.
    pub to_lat: f64,
    /// Dispatch region of the start.
    pub from_region: u32,
    /// Dispatch region of the end.
    pub to_region: u32,
    /// Taxi zone of the start's cell (scenarios with zones; null elsewhere or off-zone).
    pub from_zone: Option<u32>,
    /// Taxi zone of the end's cell.
    pub to_zone: Option<u32>,
    /// Planned arrival, seconds since the run's start.
    pub arrive_s: f64,
    /// Policy name.
    pub policy: String,
}

impl Table for DispatchRow {
    const FILE: &'static str = "dispatches.parquet";

    fn schema() -> SchemaRef {
        use DataType::*;
        Arc::new(Schema::new(vec![
            field("time_s", Int64, false),
            field("time", ts(), false),
            field("vehicle_id", UInt32, false),
            field("from_lon", Float64, false),
            field("from_lat", Float64, false),
            field("to_lon", Float64, false),
            field("to_lat", Float64, false),
            field("from_region", UInt32, false),
            field("to_region", UInt32, false),
            field("from_zone", UInt32, true),
            field("to_zone", UInt32, true),
            field("arrive_s", Float64, false),
            field("policy", Utf8, false),
        ]))
    }

    fn to_batch(rows: &[Self]) -> RecordBatch {
        batch(
            Self::schema(),
            vec![
                col!(Int64Builder, rows, |r| Some(r.time_s)),
                col!(TimestampMillisecondBuilder, rows, |r| Some(r.time_ms)),
                col!(UInt32Builder, rows, |r| Some(r.vehicle_id)),
                col!(Float64Builder, rows, |r| Some(r.from_lon)),
                col!(Float64Builder, rows, |r| Some(r.from_lat)),
                col!(Float64Builder, rows, |r| Some(r.to_lon)),
                col!(Float64Builder, rows, |r| Some(r.to_lat)),
                col!(UInt32Builder, rows, |r| Some(r.from_region)),
                col!(UInt32Builder, rows, |r| Some(r.to_region)),
                col!(UInt32Builder, rows, |r| r.from_zone),
                col!(UInt32Builder, rows, |r| r.to_zone),
                col!(Float64Builder, rows, |r| Some(r.arrive_s)),
                str_col!(rows, |r| Some(r.policy.as_str())),
            ],
        )
    }
}

/// One cell of the demand maps at a forecast update (every `demand.update_min`, from the
/// first tick): written for every cell where the forecast, the recent requests or the idle
/// vehicles are not zero, in cell order.
#[derive(Debug, Clone, PartialEq)]
pub struct ForecastRow {
    /// The update's instant (the end of its tick), seconds since the run's start.
    pub time_s: i64,
    /// Local time, ms.
    pub time_ms: i64,
    /// Grid cell (row-major from the south-west corner).
    pub cell: u32,
    /// Longitude of the cell's centre.
    pub lon: f64,
    /// Latitude of the cell's centre.
    pub lat: f64,
    /// Dispatch region of the cell.
    pub region: u32,
    /// Taxi zone of the cell (scenarios with zones; null elsewhere or off-zone).
    pub zone: Option<u32>,
    /// Forecast requests in the cell over the next `horizon_s`.
    pub forecast: f64,
    /// The forecast's horizon, seconds (`demand.horizon_min`).
    pub horizon_s: i64,
    /// Requests made in the cell over the last `horizon_s`.
    pub recent: u32,
    /// Idle vehicles in the cell.
    pub idle: u32,
}

impl Table for ForecastRow {
    const FILE: &'static str = "forecast.parquet";

    fn schema() -> SchemaRef {
        use DataType::*;
        Arc::new(Schema::new(vec![
            field("time_s", Int64, false),
            field("time", ts(), false),
            field("cell", UInt32, false),
            field("lon", Float64, false),
            field("lat", Float64, false),
            field("region", UInt32, false),
            field("zone", UInt32, true),
            field("forecast", Float64, false),
            field("horizon_s", Int64, false),
            field("recent", UInt32, false),
            field("idle", UInt32, false),
        ]))
    }

    fn to_batch(rows: &[Self]) -> RecordBatch {
        batch(
            Self::schema(),
            vec![
                col!(Int64Builder, rows, |r| Some(r.time_s)),
                col!(TimestampMillisecondBuilder, rows, |r| Some(r.time_ms)),
                col!(UInt32Builder, rows, |r| Some(r.cell)),
                col!(Float64Builder, rows, |r| Some(r.lon)),
                col!(Float64Builder, rows, |r| Some(r.lat)),
                col!(UInt32Builder, rows, |r| Some(r.region)),
                col!(UInt32Builder, rows, |r| r.zone),
                col!(Float64Builder, rows, |r| Some(r.forecast)),
                col!(Int64Builder, rows, |r| Some(r.horizon_s)),
                col!(UInt32Builder, rows, |r| Some(r.recent)),
                col!(UInt32Builder, rows, |r| Some(r.idle)),
            ],
        )
    }
}
