//! TLC taxi zones: polygons from the official GeoJSON (or shapefile: [`super::zones_shp`]), point-in-polygon, cell → zone
//! assignment, zone adjacency, and uniform points inside a zone.
//!
//! The official file has 263 polygons but 260 distinct `LocationID`s: the polygon of zone
//! 57 is labelled 56, and those of 104 and 105 are labelled 103. Each such feature's
//! `OBJECTID` is its true id, so a feature whose `LocationID` repeats an earlier one and
//! whose `OBJECTID` is no feature's `LocationID` is relabelled to its `OBJECTID` (and the
//! relabelling is reported).

use crate::error::{EngineError, Result};
use crate::geo::Projection;
use crate::grid::ServiceGrid;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// One taxi zone.
#[derive(Debug, Clone, PartialEq)]
pub struct Zone {
    /// The LocationID (after relabelling).
    pub id: u32,
    /// Zone name.
    pub name: String,
    /// Borough.
    pub borough: String,
    /// Polygons, each a list of rings (the first the outer boundary), lon/lat.
    pub polygons: Vec<Vec<Vec<(f64, f64)>>>,
    /// Bounding box: lon_min, lat_min, lon_max, lat_max.
    pub bbox: [f64; 4],
}

/// A relabelled feature.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Relabel {
    /// The feature's OBJECTID (its true id).
    pub object_id: u32,
    /// The LocationID the file gave.
    pub labelled: u32,
}

/// One feature as a reader found it, before relabelling.
#[derive(Debug, Clone)]
pub(crate) struct RawZone {
    /// The `LocationID` the file gives.
    pub location_id: u32,
    /// The `OBJECTID`, when the file has one.
    pub object_id: Option<u32>,
    /// `zone`.
    pub name: String,
    /// `borough`.
    pub borough: String,
    /// Polygons, each a list of rings (the first the outer boundary), lon/lat.
    pub polygons: Vec<Vec<Vec<(f64, f64)>>>,
}

/// All zones of a file.
#[derive(Debug, Clone)]
pub struct TaxiZones {
    zones: Vec<Zone>,
    by_id: BTreeMap<u32, Vec<usize>>,
    /// Features relabelled on load.
    pub relabelled: Vec<Relabel>,
}

/// Whether (x, y) lies inside a closed ring (even-odd rule).
pub(crate) fn ring_contains(ring: &[(f64, f64)], x: f64, y: f64) -> bool {
    let mut inside = false;
    let n = ring.len();
    let mut j = n.wrapping_sub(1);
    for i in 0..n {
        let (xi, yi) = ring[i];
        let (xj, yj) = ring[j];
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

impl Zone {
    /// Whether a lon/lat point lies inside (holes excluded).
    pub fn contains(&self, lon: f64, lat: f64) -> bool {
        let b = self.bbox;
        if lon < b[0] || lat < b[1] || lon > b[2] || lat > b[3] {
            return false;
        }
        self.polygons.iter().any(|poly| {
            poly.first()
                .is_some_and(|outer| ring_contains(outer, lon, lat))
                && !poly[1..].iter().any(|hole| ring_contains(hole, lon, lat))
        })
    }
}

fn parse_ring(v: &Value) -> Option<Vec<(f64, f64)>> {
    v.as_array()?
        .iter()
        .map(|p| {
            let a = p.as_array()?;
            Some((a.first()?.as_f64()?, a.get(1)?.as_f64()?))
        })
        .collect()
}

fn parse_polygon(v: &Value) -> Option<Vec<Vec<(f64, f64)>>> {
    v.as_array()?.iter().map(parse_ring).collect()
}

impl TaxiZones {
    /// Reads a zones file, told apart by content: the TLC's shapefile (the `.shp`, its
    /// `.shx`, `.dbf` and `.prj` beside it; reprojected from NY State Plane feet), that
    /// shapefile's `.zip`, or GeoJSON in lon/lat.
    pub fn read(path: &Path) -> Result<Self> {
        use super::zones_shp::{ZoneFormat, format_of, read_shapefile, read_zip};
        match format_of(path)? {
            ZoneFormat::Shapefile => read_shapefile(path),
            ZoneFormat::Zip => read_zip(path),
            ZoneFormat::GeoJson => Self::from_geojson(path),
        }
    }

    /// Reads the TLC taxi-zone GeoJSON (WGS84 lon/lat).
    pub fn from_geojson(path: &Path) -> Result<Self> {
        let err = |m: String| EngineError::Input {
            path: path.to_path_buf(),
            message: m,
        };
        let text = std::fs::read_to_string(path).map_err(|e| EngineError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        let doc: Value =
            serde_json::from_str(&text).map_err(|e| err(format!("not valid JSON: {e}")))?;
        let features = doc["features"]
            .as_array()
            .ok_or_else(|| err("no `features` array: not a GeoJSON FeatureCollection".into()))?;
        let mut raw = Vec::new();
        for (i, f) in features.iter().enumerate() {
            let props = &f["properties"];
            let id = |k: &str| {
                props[k]
                    .as_u64()
                    .or_else(|| props[k].as_f64().map(|x| x as u64))
            };
            let loc = id("LocationID")
                .ok_or_else(|| err(format!("feature {i}: missing numeric `LocationID`")))?
                as u32;
            let obj = id("OBJECTID").map(|x| x as u32);
            let geom = &f["geometry"];
            let polygons = match geom["type"].as_str() {
                Some("Polygon") => parse_polygon(&geom["coordinates"]).map(|p| vec![p]),
                Some("MultiPolygon") => geom["coordinates"].as_array().and_then(|ps| ps.iter().map(parse_polygon).collect()),
                other => return Err(err(format!("feature {i} (zone {loc}): geometry type {other:?}, expected Polygon or MultiPolygon"))),
            }
            .ok_or_else(|| err(format!("feature {i} (zone {loc}): malformed coordinates")))?;
            let name = props["zone"].as_str().unwrap_or_default().to_string();
            let borough = props["borough"].as_str().unwrap_or_default().to_string();
            raw.push(RawZone {
                location_id: loc,
                object_id: obj,
                name,
                borough,
                polygons,
            });
        }
        Self::from_raw(path, raw)
    }

    /// The zones of a reader's features: relabels the mislabelled ones (module docs),
    /// sorts by id. `path` names the file in errors.
    pub(crate) fn from_raw(path: &Path, raw: Vec<RawZone>) -> Result<Self> {
        if raw.is_empty() {
            return Err(EngineError::Input {
                path: path.to_path_buf(),
                message: "no zones in the file".into(),
            });
        }
        let labels: BTreeSet<u32> = raw.iter().map(|r| r.location_id).collect();
        let mut seen = BTreeSet::new();
        let mut relabelled = Vec::new();
        let mut zones = Vec::new();
        for r in raw {
            let (loc, obj) = (r.location_id, r.object_id);
            let mut bbox = [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ];
            for &(x, y) in r.polygons.iter().flatten().flatten() {
                bbox = [
                    bbox[0].min(x),
                    bbox[1].min(y),
                    bbox[2].max(x),
                    bbox[3].max(y),
                ];
            }
            let mut z = Zone {
                id: loc,
                name: r.name,
                borough: r.borough,
                polygons: r.polygons,
                bbox,
            };
            if !seen.insert(loc)
                && let Some(obj) = obj
                && obj != loc
                && !labels.contains(&obj)
            {
                z.id = obj;
                relabelled.push(Relabel {
                    object_id: obj,
                    labelled: loc,
                });
            }
            zones.push(z);
        }
        zones.sort_by_key(|z| z.id);
        let mut by_id: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for (i, z) in zones.iter().enumerate() {
            by_id.entry(z.id).or_default().push(i);
        }
        Ok(TaxiZones {
            zones,
            by_id,
            relabelled,
        })
    }

    /// An error naming the likely cause when no zone lies in the service area: the
    /// file's coordinates are projected (feet or metres, such as the TLC's own NY State
    /// Plane, EPSG:2263), its axes are swapped (lat, lon), or it covers another place.
    /// `zones_in_area` is what [`ZoneGrid::assign`] found.
    pub fn check_in_area(
        &self,
        path: &Path,
        area: &crate::geo::LonLatBox,
        zones_in_area: usize,
    ) -> Result<()> {
        if zones_in_area > 0 {
            return Ok(());
        }
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for z in &self.zones {
            b = [
                b[0].min(z.bbox[0]),
                b[1].min(z.bbox[1]),
                b[2].max(z.bbox[2]),
                b[3].max(z.bbox[3]),
            ];
        }
        let overlaps = |x0: f64, y0: f64, x1: f64, y1: f64| {
            x0 <= area.lon_max && x1 >= area.lon_min && y0 <= area.lat_max && y1 >= area.lat_min
        };
        let cause =
            if b[0].abs() > 180.0 || b[2].abs() > 180.0 || b[1].abs() > 90.0 || b[3].abs() > 90.0 {
                "its coordinates are not degrees: the file looks projected (feet or metres, e.g. \
             the TLC's NY State Plane, EPSG:2263); convert it to WGS84 lon/lat (EPSG:4326), or \
             give the TLC's shapefile (.shp with its .prj, or the .zip), which movi reprojects"
                    .to_string()
            } else if overlaps(b[1], b[0], b[3], b[2]) {
                "its axes look swapped (lat, lon instead of GeoJSON's lon, lat)".to_string()
            } else {
                "it covers another place than the service area (check the file, or the rules' \
             service_area)"
                    .to_string()
            };
        Err(EngineError::Input {
            path: path.to_path_buf(),
            message: format!(
                "0 of {} zones lie in the service area (lon {}..{}, lat {}..{}; the file spans \
                 x {:.4}..{:.4}, y {:.4}..{:.4}): {cause}",
                self.ids().len(),
                area.lon_min,
                area.lon_max,
                area.lat_min,
                area.lat_max,
                b[0],
                b[2],
                b[1],
                b[3]
            ),
        })
    }

    /// The zones, sorted by id.
    pub fn zones(&self) -> &[Zone] {
        &self.zones
    }

    /// Distinct zone ids.
    pub fn ids(&self) -> Vec<u32> {
        self.by_id.keys().copied().collect()
    }

    /// The zone containing a point (the smallest id if polygons overlap).
    pub fn zone_at(&self, lon: f64, lat: f64) -> Option<u32> {
        self.zones
            .iter()
            .find(|z| z.contains(lon, lat))
            .map(|z| z.id)
    }

    /// A uniform point inside zone `id` (rejection sampling in its bounding box).
    pub fn sample_point(&self, id: i64, rng: &mut ChaCha8Rng) -> Option<(f64, f64)> {
        let parts = self.by_id.get(&u32::try_from(id).ok()?)?;
        // Weight multi-feature zones by bounding-box area; rejection keeps it uniform.
        let areas: Vec<f64> = parts
            .iter()
            .map(|&i| {
                let b = self.zones[i].bbox;
                (b[2] - b[0]) * (b[3] - b[1])
            })
            .collect();
        let total: f64 = areas.iter().sum();
        for _ in 0..10_000 {
            let mut pick = rng.random_range(0.0..total);
            let mut zi = parts[parts.len() - 1];
            for (k, a) in areas.iter().enumerate() {
                if pick < *a {
                    zi = parts[k];
                    break;
                }
                pick -= a;
            }
            let z = &self.zones[zi];
            let b = z.bbox;
            let (x, y) = (rng.random_range(b[0]..b[2]), rng.random_range(b[1]..b[3]));
            if z.contains(x, y) {
                return Some((x, y));
            }
        }
        None
    }
}

/// Zones on the service grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ZoneGrid {
    /// Zone of each cell's centre (0 where none).
    pub cell_zone: Vec<u32>,
    /// Zones with at least one cell centre in the grid, sorted.
    pub zones_in_area: Vec<u32>,
    /// Zones sharing a cell edge, per zone, sorted.
    pub adjacency: BTreeMap<u32, Vec<u32>>,
}

impl ZoneGrid {
    /// Assigns every cell of `grid` to the zone containing its centre.
    pub fn assign(zones: &TaxiZones, grid: &ServiceGrid, projection: &Projection) -> Self {
        let cell_zone: Vec<u32> = (0..grid.len() as u32)
            .into_par_iter()
            .map(|c| {
                let (lon, lat) = projection.to_lonlat(grid.center(c));
                zones.zone_at(lon, lat).unwrap_or(0)
            })
            .collect();
        let zones_in_area: Vec<u32> = cell_zone
            .iter()
            .copied()
            .filter(|&z| z != 0)
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let mut adj: BTreeMap<u32, BTreeSet<u32>> = BTreeMap::new();
        let (cols, rows) = (grid.cols as usize, grid.rows as usize);
        for r in 0..rows {
            for c in 0..cols {
                let a = cell_zone[r * cols + c];
                let mut link = |b: u32| {
                    if a != 0 && b != 0 && a != b {
                        adj.entry(a).or_default().insert(b);
                        adj.entry(b).or_default().insert(a);
                    }
                };
                if c + 1 < cols {
                    link(cell_zone[r * cols + c + 1]);
                }
                if r + 1 < rows {
                    link(cell_zone[(r + 1) * cols + c]);
                }
            }
        }
        ZoneGrid {
            cell_zone,
            zones_in_area,
            adjacency: adj
                .into_iter()
                .map(|(k, v)| (k, v.into_iter().collect()))
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn squares_with_holes() {
        let outer = vec![
            (0.0, 0.0),
            (10.0, 0.0),
            (10.0, 10.0),
            (0.0, 10.0),
            (0.0, 0.0),
        ];
        let hole = vec![(4.0, 4.0), (6.0, 4.0), (6.0, 6.0), (4.0, 6.0), (4.0, 4.0)];
        let z = Zone {
            id: 1,
            name: "x".into(),
            borough: "y".into(),
            polygons: vec![vec![outer, hole]],
            bbox: [0.0, 0.0, 10.0, 10.0],
        };
        assert!(z.contains(1.0, 1.0));
        assert!(!z.contains(5.0, 5.0));
        assert!(!z.contains(11.0, 5.0));
    }
}
