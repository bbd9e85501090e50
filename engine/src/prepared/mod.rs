//! Prepared real-data scenarios: `movi prepare` writes one, `movi run --scenario` reads it.
//!
//! [`prepare`] reads TLC trip files, optionally a road network (OSM PBF or CSV), and the
//! taxi-zone GeoJSON; cleans the trips (every drop counted by reason, see
//! [`crate::ingest::clean`]); builds the service grid over the service area (by default the
//! authors' original 0.3 / 218 ° cells: 212 × 219 on the original box), the dispatch
//! regions, the zone of every cell, zone adjacency, the largest strongly connected road
//! component, region-to-region and zone-to-zone travel-time tables, and an hour-of-day
//! pace calibrated on training trips (congestion over free-flow road time with a network;
//! detour and speed of the straight-line model without one); and writes them into a
//! directory. Without `--network` the scenario is a *straight* one: vehicles move on
//! straight lines (see [`crate::movement`]), as in the original simulator, and every trip
//! inside the service area is kept, in all boroughs.
//!
//! | file | content |
//! |---|---|
//! | `scenario.json` | format, name, service area, grid, windows, congestion, counts, checksums |
//! | `requests.parquet` | test-window trips: `trip_id, pickup_time, dropoff_time, pickup_lon/lat, dropoff_lon/lat, distance_m, duration_s` |
//! | `history.parquet` | training-window trips, same columns |
//! | `other_trips.parquet` | cleaned trips outside both windows: only the resampler's pool |
//! | `network_nodes.parquet`, `network_edges.parquet` | the kept road component (road scenarios) |
//! | `network_hierarchy.json` | its contraction hierarchy for routing (a cache, keyed by the network) |
//! | `cell_zones.parquet` | `cell, zone` (0 outside every zone) |
//! | `zones.json` | zones in the area, adjacency, relabelled features |
//! | `region_times.parquet`, `zone_times.parquet` | `from, to, seconds` free-flow tables |
//! | `prepare_report.json` | counts per cleaning rule and file, network and zone reports |
//!
//! The directory is built under a temporary name and renamed when complete: a failed
//! prepare leaves nothing that looks like a scenario.
//!
//! Days start at 4 a.m. (the paper's convention): `--from 2016-06-06 --to 2016-06-12`
//! covers Monday 4 a.m. to the next Monday 4 a.m. Without a training window, training
//! trips are those before the test window.

use crate::error::{EngineError, Result};
use crate::geo::{LonLatBox, Projection};
use crate::grid::{RegionGrid, ServiceGrid};
use crate::ingest::clean::{CleaningReport, CleaningRules, DropReason};
use crate::ingest::osm::{OsmReport, read_network};
use crate::ingest::tlc::{CleanTrip, TripFilter, read_trips};
use crate::ingest::zones::{Relabel, TaxiZones, ZoneGrid};
use crate::manifest::{InputChecksum, file_sha256};
use crate::movement::{MovementConfig, Router, StraightLine};
use crate::output::{read_batches, write_batch};
use crate::road::NetworkReport;
use crate::scenario::CELL_M;
use crate::tables::TravelTable;
use arrow_array::{
    ArrayRef, Float32Array, Float64Array, RecordBatch, TimestampMillisecondArray, UInt32Array,
    UInt64Array,
};
use chrono::NaiveDate;
use glam::Vec2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Format tag of `scenario.json`.
pub const FORMAT: &str = "movi-scenario/3";
/// Side of the authors' original grid cells, degrees.
pub const PAPER_CELL_DEG: f64 = 0.3 / 218.0;
/// Hour at which a day starts.
pub const DAY_START_HOUR: u32 = 4;

/// Inclusive dates, each day from 4 a.m. to 4 a.m.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct DateWindow {
    /// First day.
    pub from: NaiveDate,
    /// Last day (inclusive).
    pub to: NaiveDate,
}

impl DateWindow {
    /// `[from 04:00, to+1 04:00)` as naive local seconds.
    pub fn seconds(&self) -> (i64, i64) {
        let at4 = |d: NaiveDate| {
            d.and_hms_opt(DAY_START_HOUR, 0, 0)
                .expect("4 a.m. exists")
                .and_utc()
                .timestamp()
        };
        (at4(self.from), at4(self.to) + 86_400)
    }
}

/// What `movi prepare` is given.
#[derive(Debug, Clone)]
pub struct PrepareSpec {
    /// Scenario name.
    pub name: String,
    /// TLC trip files (CSV or Parquet).
    pub trips: Vec<PathBuf>,
    /// Road network (OSM PBF or `X.nodes.csv`); none for a straight-line scenario.
    pub network: Option<PathBuf>,
    /// The service grid's cells.
    pub cells: CellSpec,
    /// Taxi-zone GeoJSON.
    pub zones: PathBuf,
    /// Output directory.
    pub out: PathBuf,
    /// Test window; all trips when unset.
    pub test: Option<DateWindow>,
    /// Training window; trips before the test window when unset.
    pub train: Option<DateWindow>,
    /// Cleaning rules.
    pub rules: CleaningRules,
    /// Seed of in-zone point draws.
    pub seed: u64,
    /// Side of a dispatch region, cells.
    pub region_cells: u32,
    /// Directory of cached travel-time tables (keyed by checksums), if any.
    pub cache: Option<PathBuf>,
    /// Replace an earlier scenario in `out` even if the directory holds files movi did
    /// not write (they are kept; only movi's files are replaced).
    pub force: bool,
}

/// How `movi prepare` cuts the service area into cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CellSpec {
    /// Squares of this many degrees (the original's 0.3 / 218 °: [`PAPER_CELL_DEG`]).
    Degrees(f64),
    /// Squares of this many metres.
    Metres(f32),
}

/// The straight model's fitted pace per hour of day (pickup hour of the training trips).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StraightCalibration {
    /// Median recorded distance / straight-line distance.
    pub detour: [f32; 24],
    /// Median recorded distance / recorded duration, km/h.
    pub speed_kmh: [f32; 24],
    /// Trips the fit used.
    pub trips: usize,
}

/// Per-file cleaning counts.
#[derive(Debug, Clone, Serialize)]
pub struct FileReport {
    /// The file.
    pub file: String,
    /// SHA-256.
    pub sha256: String,
    /// Counts.
    pub cleaning: CleaningReport,
}

/// Travel-time table sizes and provenance.
#[derive(Debug, Clone, Serialize)]
pub struct TableReport {
    /// Places in the table.
    pub places: usize,
    /// Whether it came from the cache.
    pub cached: bool,
    /// Cache key.
    pub key: String,
}

/// `prepare_report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct PrepareReport {
    /// Scenario name.
    pub name: String,
    /// Per trip file.
    pub files: Vec<FileReport>,
    /// All files together.
    pub total: CleaningReport,
    /// Test trips written.
    pub requests: u64,
    /// Training trips written.
    pub history: u64,
    /// Cleaned trips kept only for the resampler's pool (outside both windows).
    pub pool_only: u64,
    /// The resampler's origin–destination pool: distinct trips per day type × half-hour.
    pub pool: crate::resample::PoolReport,
    /// `road` or `straight`.
    pub movement: String,
    /// OSM reading (road scenarios).
    pub osm: Option<OsmReport>,
    /// Network building (road scenarios).
    pub network: Option<NetworkReport>,
    /// Zones in the file (distinct ids).
    pub zones_in_file: usize,
    /// Zones with a cell in the service area.
    pub zones_in_area: usize,
    /// Relabelled zone features.
    pub zones_relabelled: Vec<Relabel>,
    /// Grid columns × rows.
    pub grid: (u32, u32),
    /// Region columns × rows.
    pub regions: (u32, u32),
    /// Region table.
    pub region_table: TableReport,
    /// Zone table.
    pub zone_table: TableReport,
    /// Hourly congestion factors calibrated on training trips (road scenarios; 1 else).
    pub congestion: [f32; 24],
    /// Trips routed for the calibration.
    pub congestion_sample: usize,
    /// The straight model's pace fitted on training trips.
    pub straight: StraightCalibration,
}

/// `scenario.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ScenarioMeta {
    /// [`FORMAT`].
    pub format: String,
    /// Name.
    pub name: String,
    /// Service area.
    pub service_area: LonLatBox,
    /// Projection.
    pub projection: Projection,
    /// Grid.
    pub grid: ServiceGrid,
    /// Region side, cells.
    pub region_cells: u32,
    /// Test window.
    pub test: Option<DateWindow>,
    /// Training window.
    pub train: Option<DateWindow>,
    /// Pickup span of `requests.parquet`, naive seconds `[from, to)`.
    pub requests_span: (i64, i64),
    /// Span of `history.parquet`, naive seconds `[from, to)`.
    pub history_span: (i64, i64),
    /// Hourly congestion factors.
    pub congestion: [f32; 24],
    /// The straight model's fitted pace.
    pub straight: StraightCalibration,
    /// Inputs and checksums.
    pub inputs: Vec<InputChecksum>,
    /// Trips dropped, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// Network report; `None` for a straight-line scenario.
    pub network: Option<NetworkReport>,
    /// movi's version.
    pub movi_version: String,
}

fn err(path: &Path, m: impl Into<String>) -> EngineError {
    EngineError::Input {
        path: path.to_path_buf(),
        message: m.into(),
    }
}

/// The grid and projection of a service area, in 150 m cells.
pub fn service_grid(area: &LonLatBox) -> (Projection, ServiceGrid) {
    grid_of(area, CellSpec::Metres(CELL_M))
}

/// The grid and projection of a service area for a cell spec.
pub fn grid_of(area: &LonLatBox, cells: CellSpec) -> (Projection, ServiceGrid) {
    let projection = Projection::new(area.lon_min, area.lat_min);
    let grid = match cells {
        CellSpec::Metres(m) => {
            let max = projection.to_local(area.lon_max, area.lat_max);
            ServiceGrid::covering(Vec2::ZERO, max, m)
        }
        CellSpec::Degrees(d) => ServiceGrid::degree_cells(
            &projection,
            area.lon_max - area.lon_min,
            area.lat_max - area.lat_min,
            d,
        ),
    };
    (projection, grid)
}

fn trips_batch(trips: &[CleanTrip]) -> RecordBatch {
    let col = |f: &dyn Fn(&CleanTrip) -> f64| {
        Arc::new(Float64Array::from_iter_values(trips.iter().map(f))) as ArrayRef
    };
    RecordBatch::try_from_iter(vec![
        (
            "trip_id",
            Arc::new(UInt64Array::from_iter_values(0..trips.len() as u64)) as ArrayRef,
        ),
        (
            "pickup_time",
            Arc::new(TimestampMillisecondArray::from_iter_values(
                trips.iter().map(|t| t.pickup_s * 1000),
            )),
        ),
        (
            "dropoff_time",
            Arc::new(TimestampMillisecondArray::from_iter_values(
                trips.iter().map(|t| t.dropoff_s * 1000),
            )),
        ),
        ("pickup_lon", col(&|t| t.o_lon)),
        ("pickup_lat", col(&|t| t.o_lat)),
        ("dropoff_lon", col(&|t| t.d_lon)),
        ("dropoff_lat", col(&|t| t.d_lat)),
        ("distance_m", col(&|t| t.distance_m)),
        ("duration_s", col(&|t| (t.dropoff_s - t.pickup_s) as f64)),
    ])
    .expect("trip columns have equal lengths")
}

fn table_batch(t: &TravelTable) -> RecordBatch {
    let n = t.len();
    let from = UInt32Array::from_iter_values((0..n * n).map(|k| t.ids[k / n]));
    let to = UInt32Array::from_iter_values((0..n * n).map(|k| t.ids[k % n]));
    RecordBatch::try_from_iter(vec![
        ("from", Arc::new(from) as ArrayRef),
        ("to", Arc::new(to) as ArrayRef),
        (
            "seconds",
            Arc::new(Float32Array::from(t.seconds.clone())) as ArrayRef,
        ),
    ])
    .expect("table columns have equal lengths")
}

fn cached_table(
    cache: Option<&Path>,
    key: &str,
    build: impl FnOnce() -> TravelTable,
    dest: &Path,
) -> Result<TableReport> {
    let places;
    let mut cached = false;
    if let Some(dir) = cache
        && dir.join(format!("{key}.parquet")).exists()
    {
        std::fs::copy(dir.join(format!("{key}.parquet")), dest).map_err(|e| EngineError::Io {
            path: dest.to_path_buf(),
            source: e,
        })?;
        let rows: usize = read_batches(dest)?.iter().map(|b| b.num_rows()).sum();
        places = (rows as f64).sqrt().round() as usize;
        cached = true;
    } else {
        let t = build();
        places = t.len();
        write_batch(dest, &table_batch(&t))?;
        if let Some(dir) = cache {
            std::fs::create_dir_all(dir).map_err(|e| EngineError::Io {
                path: dir.to_path_buf(),
                source: e,
            })?;
            std::fs::copy(dest, dir.join(format!("{key}.parquet"))).map_err(|e| {
                EngineError::Io {
                    path: dir.to_path_buf(),
                    source: e,
                }
            })?;
        }
    }
    Ok(TableReport {
        places,
        cached,
        key: key.to_string(),
    })
}

/// Runs `movi prepare`.
pub fn prepare(spec: &PrepareSpec) -> Result<PrepareReport> {
    if spec.train.is_some() && spec.test.is_none() {
        return Err(EngineError::ConfigValue {
            field: "--train-from/--train-to".into(),
            value: String::new(),
            expected: "a test window (--from/--to) too: without one every trip would be replayed"
                .into(),
        });
    }
    if spec.trips.is_empty() {
        return Err(EngineError::ConfigValue {
            field: "--trips".into(),
            value: String::new(),
            expected: "at least one trip file".into(),
        });
    }
    spec.rules.validate()?;
    let (cell_w, cell_h) = match spec.cells {
        CellSpec::Metres(m) => (m as f64, m as f64),
        CellSpec::Degrees(d) => {
            let k = crate::geo::EARTH_RADIUS_M * std::f64::consts::PI / 180.0 * d;
            let lat = spec.rules.service_area.lat_min.to_radians().cos();
            (k * lat, k)
        }
    };
    if !(cell_w.is_finite() && cell_w > 0.0 && cell_h.is_finite() && cell_h > 0.0) {
        return Err(EngineError::ConfigValue {
            field: "--cells".into(),
            value: format!("{:?}", spec.cells),
            expected: "a positive cell size".into(),
        });
    }
    crate::budget::check_grid(
        &spec.rules.service_area,
        cell_w,
        cell_h,
        "--cells / rules.service_area",
    )?;
    if !(1..=1000).contains(&spec.region_cells) {
        return Err(EngineError::ConfigValue {
            field: "--region-cells".into(),
            value: spec.region_cells.to_string(),
            expected: "1..=1000 cells".into(),
        });
    }
    // Directory handling (crate::outdir): never over a run, never deleting files movi
    // did not write, no partial directory left by this prepare or a killed earlier one.
    crate::outdir::guard_prepare_out(&spec.out)?;
    let (out, tmp) = crate::outdir::partial_dir(&spec.out)?;
    crate::outdir::sweep_stale_partials(&out)?;
    crate::outdir::check_scenario_out(&out, spec.force)?;
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| EngineError::Io {
        path: tmp.clone(),
        source: e,
    })?;
    match prepare_into(spec, &tmp) {
        Ok(report) => {
            crate::outdir::install_scenario(&tmp, &out, spec.force)?;
            Ok(report)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            Err(e)
        }
    }
}

fn prepare_into(spec: &PrepareSpec, dir: &Path) -> Result<PrepareReport> {
    let area = spec.rules.service_area;
    if !area.is_valid() {
        return Err(EngineError::ConfigValue {
            field: "service_area".into(),
            value: format!("{area:?}"),
            expected: "a lon/lat box with lon_min < lon_max, lat_min < lat_max, on Earth".into(),
        });
    }
    let (projection, grid) = grid_of(&area, spec.cells);
    let regions = RegionGrid::new(grid, spec.region_cells);
    let zones = TaxiZones::read(&spec.zones)?;
    let zone_grid = ZoneGrid::assign(&zones, &grid, &projection);
    // An error naming the likely cause (projected coordinates, swapped axes).
    zones.check_in_area(&spec.zones, &area, zone_grid.zones_in_area.len())?;
    let road = match &spec.network {
        Some(path) => {
            let source = read_network(path)?;
            let (network, report) = source.build(&projection)?;
            Some((source.osm.clone(), network, report))
        }
        None => None,
    };
    let max_snap = spec.rules.max_snap_m as f32;
    let on_network = |lon: f64, lat: f64| {
        let p = projection.to_local(lon, lat);
        road.as_ref().is_none_or(|(_, network, _)| {
            network.node_pos(network.nearest_node(p)).distance(p) <= max_snap
        })
    };
    let test = spec.test.map(|w| w.seconds());
    let train = spec.train.map(|w| w.seconds());
    // Every cleaned trip is read, whatever its date: those outside both windows still feed
    // the resampler's origin-destination pool.
    let filter = TripFilter {
        rules: &spec.rules,
        window: None,
        zones: Some(&zones),
        on_network: road
            .as_ref()
            .map(|_| &on_network as &(dyn Fn(f64, f64) -> bool + Sync)),
        seed: spec.seed,
    };
    let mut files = Vec::new();
    let mut total = CleaningReport::default();
    let mut all: Vec<CleanTrip> = Vec::new();
    let mut inputs = Vec::new();
    for (i, path) in spec.trips.iter().enumerate() {
        let mut rep = CleaningReport::default();
        let trips = read_trips(path, i as u64, &filter, &mut rep)?;
        all.extend(trips);
        let sha256 = file_sha256(path)?;
        inputs.push(InputChecksum {
            name: path.display().to_string(),
            sha256: sha256.clone(),
        });
        total.merge(rep.clone());
        files.push(FileReport {
            file: path.display().to_string(),
            sha256,
            cleaning: rep,
        });
    }
    let zone_files = crate::ingest::zones_shp::zone_files(&spec.zones);
    for p in spec.network.iter().chain(&zone_files) {
        inputs.push(InputChecksum {
            name: p.display().to_string(),
            sha256: file_sha256(p)?,
        });
    }
    all.par_sort_by(|a, b| {
        (a.pickup_s, a.dropoff_s)
            .cmp(&(b.pickup_s, b.dropoff_s))
            .then(a.o_lon.total_cmp(&b.o_lon))
            .then(a.o_lat.total_cmp(&b.o_lat))
    });
    let (mut requests, mut history, mut other) = (Vec::new(), Vec::new(), Vec::new());
    for t in all {
        let in_test = test.is_none_or(|(a, b)| t.pickup_s >= a && t.pickup_s < b);
        let in_train = match (train, test) {
            (Some((a, b)), _) => t.pickup_s >= a && t.pickup_s < b,
            (None, Some((a, _))) => t.pickup_s < a,
            (None, None) => false,
        };
        if in_test {
            requests.push(t);
        } else if in_train {
            history.push(t);
        } else {
            total.rows_kept -= 1;
            total.drop(DropReason::OutsideTimeWindow);
            other.push(t);
        }
    }
    if requests.is_empty() {
        return Err(EngineError::Input {
            path: spec.trips[0].clone(),
            message: format!(
                "no trips left in the test window after cleaning (dropped: {:?})",
                total.dropped
            ),
        });
    }
    // The training span: the window if given, else from the first training trip's day
    // start (4 a.m.) to the test window's start.
    let history_span = match (train, test) {
        (Some(w), _) => w,
        (None, Some((a, _))) => {
            let first = history.first().map_or(a, |t| t.pickup_s);
            let day = (first - DAY_START_HOUR as i64 * 3600).div_euclid(86_400) * 86_400
                + DAY_START_HOUR as i64 * 3600;
            (day, a)
        }
        (None, None) => (0, 0),
    };
    let requests_span = match test {
        Some(w) => w,
        None => (
            requests[0].pickup_s,
            requests.last().expect("non-empty").pickup_s + 1,
        ),
    };
    write_batch(&dir.join("requests.parquet"), &trips_batch(&requests))?;
    write_batch(&dir.join("history.parquet"), &trips_batch(&history))?;
    write_batch(&dir.join("other_trips.parquet"), &trips_batch(&other))?;
    let pool_report = {
        let origin = chrono::DateTime::from_timestamp(0, 0)
            .expect("the epoch")
            .naive_utc();
        let pool: Vec<crate::trips::Trip> = requests
            .iter()
            .chain(&history)
            .chain(&other)
            .map(|t| crate::trips::Trip {
                id: 0,
                request_s: t.pickup_s,
                origin: Vec2::ZERO,
                dest: Vec2::ZERO,
                duration_s: 0.0,
                distance_m: 0.0,
            })
            .collect();
        crate::resample::pool_bins(&pool, origin).1
    };
    let calibration_trips = if history.is_empty() {
        &requests
    } else {
        &history
    };
    let straight = calibrate_straight(calibration_trips, &projection);
    let (congestion, congestion_sample) = match &road {
        Some((_, network, _)) => calibrate_congestion(calibration_trips, network, &projection),
        None => ([1.0; 24], 0),
    };
    if let Some((_, network, _)) = &road {
        write_network(dir, network, &projection)?;
    }
    let cz = RecordBatch::try_from_iter(vec![
        (
            "cell",
            Arc::new(UInt32Array::from_iter_values(0..grid.len() as u32)) as ArrayRef,
        ),
        (
            "zone",
            Arc::new(UInt32Array::from(zone_grid.cell_zone.clone())) as ArrayRef,
        ),
    ])
    .expect("equal lengths");
    write_batch(&dir.join("cell_zones.parquet"), &cz)?;

    // Places vehicles can reach: with roads, cells holding a road node; without, land
    // (cells inside a taxi zone).
    let mut reachable_cell = vec![false; grid.len()];
    match &road {
        Some((_, network, _)) => {
            for n in network.graph().node_weights() {
                if let Some(c) = grid.cell_of(n.pos) {
                    reachable_cell[c as usize] = true;
                }
            }
        }
        None => {
            for (c, &z) in zone_grid.cell_zone.iter().enumerate() {
                reachable_cell[c] = z != 0;
            }
        }
    }
    let mut region_reachable = vec![false; regions.len()];
    let mut zone_cells: BTreeMap<u32, (Vec2, u32)> = BTreeMap::new();
    for (c, &z) in zone_grid.cell_zone.iter().enumerate() {
        if reachable_cell[c] {
            region_reachable[regions.region_of_cell(c as u32) as usize] = true;
            if z != 0 {
                let e = zone_cells.entry(z).or_insert((Vec2::ZERO, 0));
                e.0 += grid.center(c as u32);
                e.1 += 1;
            }
        }
    }
    if road.is_some() {
        // Regions with a node but no zone cell (piers, bridges) stay reachable by road.
        for (c, &r) in reachable_cell.iter().enumerate() {
            if r {
                region_reachable[regions.region_of_cell(c as u32) as usize] = true;
            }
        }
    }
    let region_places: Vec<(u32, Vec2)> = (0..regions.len() as u32)
        .filter(|r| region_reachable[*r as usize])
        .map(|r| (r, regions.center(r)))
        .collect();
    let zone_places: Vec<(u32, Vec2)> = zone_cells
        .iter()
        .map(|(z, (sum, n))| (*z, *sum / *n as f32))
        .collect();
    let router = match &road {
        Some((_, network, _)) => Router::Road(Arc::new(network.clone())),
        None => Router::Straight(StraightLine::of(&MovementConfig::default())),
    };
    let net_key = road
        .as_ref()
        .map_or_else(|| "straight-default".to_string(), |(_, n, _)| n.checksum());
    let key = |what: &str, places: &[(u32, Vec2)]| {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        h.update(what.as_bytes());
        h.update(net_key.as_bytes());
        for (id, c) in places {
            h.update(id.to_le_bytes());
            h.update(c.x.to_le_bytes());
            h.update(c.y.to_le_bytes());
        }
        format!("{what}-{:x}", h.finalize())
    };
    let region_table = cached_table(
        spec.cache.as_deref(),
        &key("regions", &region_places),
        || router.travel_table(&region_places),
        &dir.join("region_times.parquet"),
    )?;
    let zone_table = cached_table(
        spec.cache.as_deref(),
        &key("zones", &zone_places),
        || router.travel_table(&zone_places),
        &dir.join("zone_times.parquet"),
    )?;

    let zones_json = serde_json::json!({
        "zones_in_area": zone_grid.zones_in_area,
        "adjacency": zone_grid.adjacency,
        "relabelled": zones.relabelled,
        "names": zones.zones().iter().map(|z| (z.id.to_string(), serde_json::json!({"zone": z.name, "borough": z.borough}))).collect::<BTreeMap<_, _>>(),
    });
    write_json(&dir.join("zones.json"), &zones_json)?;
    let network_report = road.as_ref().map(|(_, _, r)| r.clone());
    let report = PrepareReport {
        name: spec.name.clone(),
        files,
        total: total.clone(),
        requests: requests.len() as u64,
        history: history.len() as u64,
        pool_only: other.len() as u64,
        pool: pool_report,
        movement: router.kind().as_str().into(),
        osm: road.as_ref().map(|(o, _, _)| o.clone()),
        network: network_report.clone(),
        zones_in_file: zones.ids().len(),
        zones_in_area: zone_grid.zones_in_area.len(),
        zones_relabelled: zones.relabelled.clone(),
        grid: (grid.cols, grid.rows),
        regions: (regions.cols, regions.rows),
        region_table,
        zone_table,
        congestion,
        congestion_sample,
        straight,
    };
    write_json(&dir.join("prepare_report.json"), &report)?;
    let meta = ScenarioMeta {
        format: FORMAT.into(),
        name: spec.name.clone(),
        service_area: area,
        projection,
        grid,
        region_cells: spec.region_cells,
        test: spec.test,
        train: spec.train,
        requests_span,
        history_span,
        congestion,
        straight,
        inputs,
        dropped: total.dropped.clone(),
        network: network_report,
        movi_version: env!("CARGO_PKG_VERSION").into(),
    };
    write_json(&dir.join("scenario.json"), &meta)?;
    Ok(report)
}

fn write_json(path: &Path, v: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(v).expect("reports serialise");
    std::fs::write(path, text).map_err(|e| EngineError::Io {
        path: path.to_path_buf(),
        source: e,
    })
}

mod calibrate;
mod load;
pub mod spec;
mod write;

use calibrate::{calibrate_congestion, calibrate_straight};
use write::write_network;

pub use load::{HIERARCHY_FILE, load, read_table};
