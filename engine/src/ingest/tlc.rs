//! NYC TLC trip records: CSV and Parquet, every schema users meet.
//!
//! - 2009–2016 yellow and 2013–2016 green files carry coordinates
//!   (`pickup_longitude`/`pickup_latitude`/...; 2009 spells them `Start_Lon`/...), with
//!   `tpep_*` (yellow) or `lpep_*` (green) datetimes; 2016 renamed `RateCodeID` to
//!   `RatecodeID` (neither is needed here).
//! - Files from mid-2016 on carry only `PULocationID`/`DOLocationID`: each end is then
//!   placed at a point drawn inside its taxi-zone polygon, seeded per (file, row), so any
//!   month up to today can be simulated, reproducibly.
//!
//! Column names are matched case-insensitively after trimming. A file missing a required
//! column is an error naming it; a malformed row never aborts the load — it is counted
//! under `unparseable` and the first few are reported with file and line.
//!
//! CSV files may be compressed (gzip, zstd, bzip2; recognised by their first bytes).
//! CSV is read in blocks of a few MB cut at line ends and parsed in parallel (rayon), then
//! merged in file order: memory stays bounded by the output, and results do not depend on
//! the thread count. TLC files are unquoted; a line containing quotes is parsed by the
//! `csv` crate instead of the fast splitter.

use super::clean::{CleaningReport, CleaningRules, DropReason};
use super::zones::TaxiZones;
use crate::error::{EngineError, Result};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::{DataType, TimeUnit};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::io::Read;
use std::path::Path;

pub use super::tlc_time::{
    civil_to_seconds, parse_datetime, parse_datetime_zoned, utc_to_new_york,
};

/// Metres in a mile (TLC distances are miles).
pub const METRES_PER_MILE: f64 = 1609.344;

/// A cleaned trip, times as naive local seconds since 1970-01-01 00:00.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CleanTrip {
    /// Pickup time.
    pub pickup_s: i64,
    /// Drop-off time.
    pub dropoff_s: i64,
    /// Pickup longitude.
    pub o_lon: f64,
    /// Pickup latitude.
    pub o_lat: f64,
    /// Drop-off longitude.
    pub d_lon: f64,
    /// Drop-off latitude.
    pub d_lat: f64,
    /// Recorded distance, metres.
    pub distance_m: f64,
}

/// How trip ends are given in a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum EndColumns {
    Points {
        o_lon: usize,
        o_lat: usize,
        d_lon: usize,
        d_lat: usize,
    },
    Zones {
        pu: usize,
        du: usize,
    },
}

/// Where the needed columns are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Layout {
    pickup: usize,
    dropoff: usize,
    distance: usize,
    ends: EndColumns,
    width: usize,
}

const PICKUP: &[&str] = &[
    "tpep_pickup_datetime",
    "lpep_pickup_datetime",
    "pickup_datetime",
    "trip_pickup_datetime",
];
const DROPOFF: &[&str] = &[
    "tpep_dropoff_datetime",
    "lpep_dropoff_datetime",
    "dropoff_datetime",
    "trip_dropoff_datetime",
];
const DISTANCE: &[&str] = &["trip_distance"];
const O_LON: &[&str] = &["pickup_longitude", "start_lon"];
const O_LAT: &[&str] = &["pickup_latitude", "start_lat"];
const D_LON: &[&str] = &["dropoff_longitude", "end_lon"];
const D_LAT: &[&str] = &["dropoff_latitude", "end_lat"];
const PU: &[&str] = &["pulocationid"];
const DU: &[&str] = &["dolocationid"];

impl Layout {
    fn from_names(names: &[String], file: &str) -> Result<Self> {
        let norm: Vec<String> = names
            .iter()
            .map(|n| n.trim().trim_matches('"').to_ascii_lowercase())
            .collect();
        let find = |alts: &[&str]| norm.iter().position(|n| alts.contains(&n.as_str()));
        let need = |alts: &[&str]| {
            find(alts).ok_or_else(|| EngineError::Input {
                path: file.into(),
                message: format!("missing required column `{}`", alts.join("` or `")),
            })
        };
        let pickup = need(PICKUP)?;
        let dropoff = need(DROPOFF)?;
        let distance = need(DISTANCE)?;
        let ends = match (find(O_LON), find(O_LAT), find(D_LON), find(D_LAT)) {
            (Some(o_lon), Some(o_lat), Some(d_lon), Some(d_lat)) => EndColumns::Points {
                o_lon,
                o_lat,
                d_lon,
                d_lat,
            },
            _ => match (find(PU), find(DU)) {
                (Some(pu), Some(du)) => EndColumns::Zones { pu, du },
                _ => {
                    return Err(EngineError::Input {
                        path: file.into(),
                        message:
                            "missing required columns: either pickup_longitude, pickup_latitude, \
                                  dropoff_longitude, dropoff_latitude or PULocationID, DOLocationID"
                                .into(),
                    });
                }
            },
        };
        Ok(Layout {
            pickup,
            dropoff,
            distance,
            ends,
            width: norm.len(),
        })
    }
}

/// What a reader needs besides the file: rules, date window, zones, network test, seed.
pub struct TripFilter<'a> {
    /// Cleaning thresholds.
    pub rules: &'a CleaningRules,
    /// Keep pickups in `[from, to)` naive local seconds, if set.
    pub window: Option<(i64, i64)>,
    /// Taxi zones, for files that give ends as zone ids.
    pub zones: Option<&'a TaxiZones>,
    /// Whether a lon/lat point is close enough to the road network.
    pub on_network: Option<&'a (dyn Fn(f64, f64) -> bool + Sync)>,
    /// Seed of the in-zone point draws.
    pub seed: u64,
}

impl<'a> TripFilter<'a> {
    /// Cleaning rules only: no date window, no zones, no network test (files with
    /// coordinates; seed 1 for any zone draws).
    pub fn rules_only(rules: &'a CleaningRules) -> Self {
        TripFilter {
            rules,
            window: None,
            zones: None,
            on_network: None,
            seed: 1,
        }
    }
}

/// Raw fields of one row before cleaning.
struct RawRow {
    pickup: i64,
    dropoff: i64,
    distance_miles: f64,
    ends: RawEnds,
    /// A time carried a UTC offset (and was converted to New York local).
    zoned: bool,
}

enum RawEnds {
    Points(f64, f64, f64, f64),
    Zones(i64, i64),
}

impl TripFilter<'_> {
    /// Applies every rule to a parsed row; `key` seeds zone draws.
    fn keep(&self, row: RawRow, key: u64, report: &mut CleaningReport) -> Option<CleanTrip> {
        if let Some((from, to)) = self.window
            && (row.pickup < from || row.pickup >= to)
        {
            report.drop(DropReason::OutsideTimeWindow);
            return None;
        }
        let (o_lon, o_lat, d_lon, d_lat) = match row.ends {
            RawEnds::Points(a, b, c, d) => {
                if [a, b, c, d].iter().any(|v| !v.is_finite()) {
                    report.drop(DropReason::NonFiniteValue);
                    return None;
                }
                if [a, b, c, d].contains(&0.0) {
                    report.drop(DropReason::MissingCoordinates);
                    return None;
                }
                (a, b, c, d)
            }
            RawEnds::Zones(pu, du) => {
                let Some(zones) = self.zones else {
                    report.drop(DropReason::UnknownZone);
                    return None;
                };
                let mut rng = ChaCha8Rng::seed_from_u64(crate::rng::stream_seed(
                    self.seed,
                    &format!("zone-point/{key}"),
                ));
                match (
                    zones.sample_point(pu, &mut rng),
                    zones.sample_point(du, &mut rng),
                ) {
                    (Some((a, b)), Some((c, d))) => (a, b, c, d),
                    _ => {
                        report.drop(DropReason::UnknownZone);
                        return None;
                    }
                }
            }
        };
        let area = &self.rules.service_area;
        if !area.contains(o_lon, o_lat) || !area.contains(d_lon, d_lat) {
            report.drop(DropReason::OutsideServiceArea);
            return None;
        }
        let distance_m = row.distance_miles * METRES_PER_MILE;
        if let Some(reason) = self
            .rules
            .check_ride((row.dropoff - row.pickup) as f64, distance_m)
        {
            report.drop(reason);
            return None;
        }
        if let Some(f) = self.on_network
            && (!f(o_lon, o_lat) || !f(d_lon, d_lat))
        {
            report.drop(DropReason::OffNetwork);
            return None;
        }
        report.rows_kept += 1;
        Some(CleanTrip {
            pickup_s: row.pickup,
            dropoff_s: row.dropoff,
            o_lon,
            o_lat,
            d_lon,
            d_lat,
            distance_m,
        })
    }
}

fn parse_f64(b: &[u8]) -> Option<f64> {
    let s = std::str::from_utf8(b).ok()?.trim();
    if s.is_empty() { None } else { s.parse().ok() }
}

fn parse_i64(b: &[u8]) -> Option<i64> {
    let s = std::str::from_utf8(b).ok()?.trim();
    s.parse().ok().or_else(|| {
        s.parse::<f64>()
            .ok()
            .filter(|f| f.fract() == 0.0)
            .map(|f| f as i64)
    })
}

fn parse_fields(fields: &[&[u8]], l: &Layout) -> std::result::Result<RawRow, String> {
    if fields.len() < l.width {
        return Err(format!("{} fields, expected {}", fields.len(), l.width));
    }
    let dt = |i: usize, what: &str| {
        parse_datetime_zoned(fields[i].trim_ascii())
            .ok_or_else(|| format!("bad {what} `{}`", String::from_utf8_lossy(fields[i])))
    };
    let num = |i: usize, what: &str| {
        parse_f64(fields[i])
            .ok_or_else(|| format!("bad {what} `{}`", String::from_utf8_lossy(fields[i])))
    };
    let (pickup, zoned_pickup) = dt(l.pickup, "pickup time")?;
    let (dropoff, zoned_dropoff) = dt(l.dropoff, "drop-off time")?;
    let distance_miles = num(l.distance, "trip_distance")?;
    let ends = match l.ends {
        EndColumns::Points {
            o_lon,
            o_lat,
            d_lon,
            d_lat,
        } => {
            // Empty coordinates are missing data, not malformed rows.
            let c = |i: usize| {
                if fields[i].trim_ascii().is_empty() {
                    Ok(0.0)
                } else {
                    num(i, "coordinate")
                }
            };
            RawEnds::Points(c(o_lon)?, c(o_lat)?, c(d_lon)?, c(d_lat)?)
        }
        EndColumns::Zones { pu, du } => {
            let z = |i: usize| {
                parse_i64(fields[i]).ok_or_else(|| {
                    format!("bad location id `{}`", String::from_utf8_lossy(fields[i]))
                })
            };
            RawEnds::Zones(z(pu)?, z(du)?)
        }
    };
    Ok(RawRow {
        pickup,
        dropoff,
        distance_miles,
        ends,
        zoned: zoned_pickup || zoned_dropoff,
    })
}

/// Parses one block of CSV lines starting at 1-based `first_line`.
fn parse_block(
    block: &[u8],
    first_line: u64,
    layout: &Layout,
    file_id: u64,
    file: &str,
    filter: &TripFilter<'_>,
) -> (Vec<CleanTrip>, CleaningReport) {
    let mut out = Vec::with_capacity(block.len() / 150);
    let mut report = CleaningReport::default();
    let mut fields: Vec<&[u8]> = Vec::with_capacity(layout.width + 2);
    for (k, raw) in block.split(|&c| c == b'\n').enumerate() {
        let line = first_line + k as u64;
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        if raw.iter().all(|c| c.is_ascii_whitespace()) {
            continue;
        }
        report.rows_read += 1;
        let parsed = if raw.contains(&b'"') {
            let mut rdr = csv::ReaderBuilder::new()
                .has_headers(false)
                .from_reader(raw);
            match rdr.byte_records().next() {
                Some(Ok(rec)) => {
                    let owned: Vec<Vec<u8>> = rec.iter().map(|f| f.to_vec()).collect();
                    let refs: Vec<&[u8]> = owned.iter().map(|f| f.as_slice()).collect();
                    parse_fields(&refs, layout)
                }
                _ => Err("malformed quoted line".to_string()),
            }
        } else {
            fields.clear();
            fields.extend(raw.split(|&c| c == b','));
            parse_fields(&fields, layout)
        };
        match parsed {
            Ok(row) => {
                report.rows_with_offset += u64::from(row.zoned);
                if let Some(t) = filter.keep(row, (file_id << 40) ^ line, &mut report) {
                    out.push(t);
                }
            }
            Err(problem) => report.bad(file, line, problem),
        }
    }
    (out, report)
}

/// Opens a CSV file, decompressing `.gz`, `.zst` and `.bz2` transparently (recognised by
/// their magic bytes, so a misnamed file reads too): the TLC and its mirrors ship them.
pub fn open_maybe_compressed(path: &Path) -> Result<Box<dyn Read + Send>> {
    let io = |e: std::io::Error| EngineError::Io {
        path: path.to_path_buf(),
        source: e,
    };
    let mut magic = [0u8; 4];
    let n = {
        let mut f = std::fs::File::open(path).map_err(io)?;
        let mut n = 0;
        while n < magic.len() {
            match f.read(&mut magic[n..]).map_err(io)? {
                0 => break,
                k => n += k,
            }
        }
        n
    };
    let f = std::io::BufReader::new(std::fs::File::open(path).map_err(io)?);
    let m = &magic[..n];
    Ok(if m.starts_with(&[0x1f, 0x8b]) {
        Box::new(flate2::read::MultiGzDecoder::new(f))
    } else if m.starts_with(&[0x28, 0xb5, 0x2f, 0xfd]) {
        Box::new(zstd::stream::read::Decoder::with_buffer(f).map_err(io)?)
    } else if m.starts_with(b"BZh") {
        Box::new(bzip2::read::MultiBzDecoder::new(f))
    } else {
        Box::new(f)
    })
}

/// Block size for parallel CSV parsing.
const BLOCK: usize = 8 << 20;

/// Reads a TLC CSV file. `file_id` distinguishes files in the zone-point seeds.
pub fn read_csv(
    path: &Path,
    file_id: u64,
    filter: &TripFilter<'_>,
    report: &mut CleaningReport,
) -> Result<Vec<CleanTrip>> {
    let name = path.display().to_string();
    let io = |e: std::io::Error| EngineError::Io {
        path: path.to_path_buf(),
        source: e,
    };
    let mut f = open_maybe_compressed(path)?;
    let mut carry: Vec<u8> = Vec::new();
    let mut buf = vec![0u8; BLOCK];
    // Header: read until the first newline.
    let mut header: Option<Vec<u8>> = None;
    let mut layout: Option<Layout> = None;
    let mut next_line: u64 = 2;
    let mut out = Vec::new();
    let batch = rayon::current_num_threads().max(1) * 2;
    let mut pending: Vec<(Vec<u8>, u64)> = Vec::new();
    let mut eof = false;
    while !eof {
        let n = f.read(&mut buf).map_err(io)?;
        if n == 0 {
            eof = true;
        } else {
            carry.extend_from_slice(&buf[..n]);
        }
        if header.is_none() {
            match carry.iter().position(|&c| c == b'\n') {
                Some(i) => {
                    let h: Vec<u8> = carry.drain(..=i).collect();
                    let text = String::from_utf8_lossy(&h)
                        .trim_end()
                        .trim_start_matches('\u{feff}')
                        .to_string();
                    let names: Vec<String> = text.split(',').map(|s| s.to_string()).collect();
                    layout = Some(Layout::from_names(&names, &name)?);
                    header = Some(h);
                }
                None if eof => {
                    return Err(EngineError::Input {
                        path: path.to_path_buf(),
                        message: if carry.is_empty() {
                            "empty file".into()
                        } else {
                            "no line end after the header".into()
                        },
                    });
                }
                None => continue,
            }
        }
        let cut = if eof {
            Some(carry.len())
        } else {
            carry.iter().rposition(|&c| c == b'\n').map(|i| i + 1)
        };
        if let Some(cut) = cut
            && (carry.len() >= BLOCK || eof)
        {
            let block: Vec<u8> = carry.drain(..cut).collect();
            let lines = block.iter().filter(|&&c| c == b'\n').count() as u64;
            pending.push((block, next_line));
            next_line += lines;
        }
        if pending.len() >= batch || (eof && !pending.is_empty()) {
            let layout = layout.expect("header parsed before blocks");
            let results: Vec<(Vec<CleanTrip>, CleaningReport)> = pending
                .par_iter()
                .map(|(b, first)| parse_block(b, *first, &layout, file_id, &name, filter))
                .collect();
            for (trips, rep) in results {
                out.extend(trips);
                report.merge(rep);
            }
            pending.clear();
        }
    }
    Ok(out)
}

/// Naive New York seconds of a timestamp cell (any unit; a time zone makes the value a
/// UTC instant, converted) or a datetime string, and whether it was zoned.
fn seconds_at(col: &ArrayRef, i: usize) -> Option<(i64, bool)> {
    use arrow_array::cast::AsArray;
    if col.is_null(i) {
        return None;
    }
    match col.data_type() {
        DataType::Utf8 => parse_datetime_zoned(col.as_string::<i32>().value(i).as_bytes()),
        DataType::LargeUtf8 => parse_datetime_zoned(col.as_string::<i64>().value(i).as_bytes()),
        DataType::Timestamp(_, Some(_)) => {
            raw_seconds_at(col, i).map(|s| (utc_to_new_york(s), true))
        }
        _ => raw_seconds_at(col, i).map(|s| (s, false)),
    }
}

/// Seconds of a timestamp cell as stored.
fn raw_seconds_at(col: &ArrayRef, i: usize) -> Option<i64> {
    use arrow_array::cast::AsArray;
    use arrow_array::types::*;
    Some(match col.data_type() {
        DataType::Timestamp(TimeUnit::Second, _) => {
            col.as_primitive::<TimestampSecondType>().value(i)
        }
        DataType::Timestamp(TimeUnit::Millisecond, _) => col
            .as_primitive::<TimestampMillisecondType>()
            .value(i)
            .div_euclid(1000),
        DataType::Timestamp(TimeUnit::Microsecond, _) => col
            .as_primitive::<TimestampMicrosecondType>()
            .value(i)
            .div_euclid(1_000_000),
        DataType::Timestamp(TimeUnit::Nanosecond, _) => col
            .as_primitive::<TimestampNanosecondType>()
            .value(i)
            .div_euclid(1_000_000_000),
        _ => return None,
    })
}

/// A number cell of any numeric type.
fn number_at(col: &ArrayRef, i: usize) -> Option<f64> {
    use arrow_array::cast::AsArray;
    use arrow_array::types::*;
    if col.is_null(i) {
        return None;
    }
    Some(match col.data_type() {
        DataType::Float64 => col.as_primitive::<Float64Type>().value(i),
        DataType::Float32 => col.as_primitive::<Float32Type>().value(i) as f64,
        DataType::Int64 => col.as_primitive::<Int64Type>().value(i) as f64,
        DataType::Int32 => col.as_primitive::<Int32Type>().value(i) as f64,
        DataType::Int16 => col.as_primitive::<Int16Type>().value(i) as f64,
        DataType::UInt32 => col.as_primitive::<UInt32Type>().value(i) as f64,
        DataType::UInt64 => col.as_primitive::<UInt64Type>().value(i) as f64,
        DataType::Utf8 => return parse_f64(col.as_string::<i32>().value(i).as_bytes()),
        _ => return None,
    })
}

/// Reads a TLC Parquet file (the same columns as the CSV files; any timestamp unit).
pub fn read_parquet(
    path: &Path,
    file_id: u64,
    filter: &TripFilter<'_>,
    report: &mut CleaningReport,
) -> Result<Vec<CleanTrip>> {
    let err = |m: String| EngineError::Input {
        path: path.to_path_buf(),
        message: m,
    };
    let file = std::fs::File::open(path).map_err(|e| EngineError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| err(format!("not a readable Parquet file: {e}")))?;
    let names: Vec<String> = builder
        .schema()
        .fields()
        .iter()
        .map(|f| f.name().clone())
        .collect();
    let layout = Layout::from_names(&names, &path.display().to_string())?;
    let reader = builder
        .with_batch_size(65_536)
        .build()
        .map_err(|e| err(e.to_string()))?;
    let mut out = Vec::new();
    let mut row_no: u64 = 0;
    for batch in reader {
        let batch: RecordBatch = batch.map_err(|e| err(format!("reading a row group: {e}")))?;
        let c = |i: usize| batch.column(i).clone();
        let (pk, dr, ds) = (c(layout.pickup), c(layout.dropoff), c(layout.distance));
        for i in 0..batch.num_rows() {
            row_no += 1;
            report.rows_read += 1;
            let ends = match layout.ends {
                EndColumns::Points {
                    o_lon,
                    o_lat,
                    d_lon,
                    d_lat,
                } => {
                    let v = |k: usize| number_at(batch.column(k), i).unwrap_or(0.0);
                    Some(RawEnds::Points(v(o_lon), v(o_lat), v(d_lon), v(d_lat)))
                }
                EndColumns::Zones { pu, du } => {
                    match (
                        number_at(batch.column(pu), i),
                        number_at(batch.column(du), i),
                    ) {
                        (Some(a), Some(b)) => Some(RawEnds::Zones(a as i64, b as i64)),
                        _ => None,
                    }
                }
            };
            match (
                seconds_at(&pk, i),
                seconds_at(&dr, i),
                number_at(&ds, i),
                ends,
            ) {
                (Some((pickup, zp)), Some((dropoff, zd)), Some(distance_miles), Some(ends)) => {
                    let row = RawRow {
                        pickup,
                        dropoff,
                        distance_miles,
                        ends,
                        zoned: zp || zd,
                    };
                    report.rows_with_offset += u64::from(row.zoned);
                    if let Some(t) = filter.keep(row, (file_id << 40) ^ row_no, report) {
                        out.push(t);
                    }
                }
                _ => report.bad(
                    &path.display().to_string(),
                    row_no,
                    "a required value is null or of an unexpected type".into(),
                ),
            }
        }
    }
    Ok(out)
}

/// Reads a trip file by its extension (`.parquet`, otherwise CSV, plain or compressed:
/// `.csv.gz`, `.csv.zst`, `.csv.bz2`).
pub fn read_trips(
    path: &Path,
    file_id: u64,
    filter: &TripFilter<'_>,
    report: &mut CleaningReport,
) -> Result<Vec<CleanTrip>> {
    let is_parquet = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("parquet"));
    if is_parquet {
        read_parquet(path, file_id, filter, report)
    } else {
        read_csv(path, file_id, filter, report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datetimes_parse_to_naive_seconds() {
        assert_eq!(parse_datetime(b"1970-01-01 00:00:00"), Some(0));
        assert_eq!(parse_datetime(b"2016-06-06 04:00:00"), Some(1_465_185_600));
        assert_eq!(
            parse_datetime(b"2016-06-06T04:00:00.000"),
            Some(1_465_185_600)
        );
        assert_eq!(parse_datetime(b"2016-13-06 04:00:00"), None);
        assert_eq!(parse_datetime(b"06/06/2016 04:00"), None);
    }

    #[test]
    fn impossible_dates_and_trailing_junk_are_rejected() {
        assert_eq!(parse_datetime(b"2016-06-31 04:00:00"), None);
        assert_eq!(parse_datetime(b"2015-02-29 04:00:00"), None);
        assert!(parse_datetime(b"2016-02-29 04:00:00").is_some());
        assert_eq!(parse_datetime(b"2016-06-06 04:00:00 tomorrow"), None);
        assert_eq!(parse_datetime(b"2016-06-06 04:00:00+2:00"), None);
    }

    #[test]
    fn offsets_become_new_york_local_time() {
        let local = parse_datetime(b"2016-06-06 04:00:00").unwrap();
        // June: EDT, UTC-4.
        for s in [
            &b"2016-06-06T08:00:00Z"[..],
            b"2016-06-06 08:00:00 UTC",
            b"2016-06-06T10:00:00+02:00",
            b"2016-06-06T10:00:00.250+0200",
            b"2016-06-06 03:00:00-05",
        ] {
            assert_eq!(parse_datetime_zoned(s), Some((local, true)), "{s:?}");
        }
        // January: EST, UTC-5.
        assert_eq!(
            parse_datetime(b"2016-01-15T17:30:00Z"),
            parse_datetime(b"2016-01-15 12:30:00")
        );
        // The changes of 2016: 13 March 07:00 UTC, 6 November 06:00 UTC.
        let at = |s: &[u8]| parse_datetime(s).unwrap();
        assert_eq!(at(b"2016-03-13T06:59:59Z"), at(b"2016-03-13 01:59:59"));
        assert_eq!(at(b"2016-03-13T07:00:00Z"), at(b"2016-03-13 03:00:00"));
        assert_eq!(at(b"2016-11-06T05:59:59Z"), at(b"2016-11-06 01:59:59"));
        assert_eq!(at(b"2016-11-06T06:00:00Z"), at(b"2016-11-06 01:00:00"));
        // 2006 rules: first Sunday of April (2nd), last of October (29th).
        assert_eq!(at(b"2006-04-02T07:00:00Z"), at(b"2006-04-02 03:00:00"));
        assert_eq!(at(b"2006-10-29T06:00:00Z"), at(b"2006-10-29 01:00:00"));
    }

    mod fuzz {
        //! Property tests: no row, however malformed, makes the parser panic.
        use super::super::*;
        use proptest::prelude::*;

        const HEADER: &str = "VendorID,tpep_pickup_datetime,tpep_dropoff_datetime,passenger_count,\
            trip_distance,pickup_longitude,pickup_latitude,RatecodeID,store_and_fwd_flag,\
            dropoff_longitude,dropoff_latitude,payment_type,fare_amount,extra,mta_tax,\
            tip_amount,tolls_amount,improvement_surcharge,total_amount";

        /// A field: plausible values, edge cases and junk.
        fn field() -> impl Strategy<Value = String> {
            prop_oneof![
                Just("2016-06-09 21:06:36".to_string()),
                Just("2016-06-31 25:61:61".to_string()),
                Just("2016-06-09T21:06:36.5+02:00".to_string()),
                Just("2016-06-09 21:06:36Z".to_string()),
                Just("-73.99".to_string()),
                Just("40.75".to_string()),
                Just("NaN".to_string()),
                Just("-inf".to_string()),
                Just("1e308".to_string()),
                Just(String::new()),
                Just("\"".to_string()),
                any::<f64>().prop_map(|v| v.to_string()),
                any::<i64>().prop_map(|v| v.to_string()),
                "[ -~]{0,24}",
            ]
        }

        fn layout(header: &str) -> Layout {
            let names: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
            Layout::from_names(&names, "fuzz.csv").unwrap()
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(256))]

            #[test]
            fn rows_of_plausible_fields_never_panic(
                rows in proptest::collection::vec(proptest::collection::vec(field(), 0..22), 0..12)
            ) {
                let text: Vec<String> = rows.iter().map(|r| r.join(",")).collect();
                let block = text.join("\n");
                let rules = CleaningRules::default();
                let filter = TripFilter::rules_only(&rules);
                let (trips, report) =
                    parse_block(block.as_bytes(), 2, &layout(HEADER), 0, "fuzz.csv", &filter);
                prop_assert!(report.rows_kept as usize == trips.len());
                prop_assert!(trips.iter().all(|t| t.distance_m.is_finite() && t.dropoff_s > t.pickup_s));
            }

            #[test]
            fn arbitrary_bytes_never_panic(block in proptest::collection::vec(any::<u8>(), 0..600)) {
                let rules = CleaningRules::default();
                let filter = TripFilter::rules_only(&rules);
                let zones = "tpep_pickup_datetime,tpep_dropoff_datetime,trip_distance,PULocationID,DOLocationID";
                for h in [HEADER, zones] {
                    let _ = parse_block(&block, 2, &layout(h), 0, "fuzz.csv", &filter);
                }
            }

            #[test]
            fn datetimes_never_panic(b in proptest::collection::vec(any::<u8>(), 0..40)) {
                let _ = parse_datetime_zoned(&b);
            }
        }
    }

    #[test]
    fn layout_names_missing_columns() {
        let names: Vec<String> = ["VendorID", "tpep_pickup_datetime", "trip_distance"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let err = Layout::from_names(&names, "x.csv").unwrap_err().to_string();
        assert!(
            err.contains("x.csv") && err.contains("tpep_dropoff_datetime"),
            "{err}"
        );
    }
}
