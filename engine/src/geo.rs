//! Geometry: a local metric projection and bounding boxes.
//!
//! Positions inside the engine are `glam::Vec2` in metres east (`x`) and north (`y`) of a
//! reference point, by an equirectangular projection. Over a city (tens of km) its distance
//! error is well under 0.1 %, and `f32` keeps millimetre resolution at 30 km from the
//! reference. Longitude and latitude appear only at the edges: input files and outputs.

use glam::Vec2;
use serde::{Deserialize, Serialize};

/// Mean Earth radius used by the projection, metres.
pub const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// Equirectangular projection around a reference point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Projection {
    /// Reference latitude, degrees.
    pub lat0: f64,
    /// Reference longitude, degrees.
    pub lon0: f64,
}

impl Projection {
    /// A projection with its origin at (`lon0`, `lat0`).
    pub fn new(lon0: f64, lat0: f64) -> Self {
        Projection { lat0, lon0 }
    }

    fn metres_per_degree(&self) -> (f64, f64) {
        let k = EARTH_RADIUS_M * std::f64::consts::PI / 180.0;
        (k * self.lat0.to_radians().cos(), k)
    }

    /// Local metres of a lon/lat point.
    pub fn to_local(&self, lon: f64, lat: f64) -> Vec2 {
        let (kx, ky) = self.metres_per_degree();
        Vec2::new(
            ((lon - self.lon0) * kx) as f32,
            ((lat - self.lat0) * ky) as f32,
        )
    }

    /// Lon/lat of a local point.
    pub fn to_lonlat(&self, p: Vec2) -> (f64, f64) {
        let (kx, ky) = self.metres_per_degree();
        (self.lon0 + p.x as f64 / kx, self.lat0 + p.y as f64 / ky)
    }
}

/// A lon/lat bounding box.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LonLatBox {
    /// Western edge.
    pub lon_min: f64,
    /// Eastern edge.
    pub lon_max: f64,
    /// Southern edge.
    pub lat_min: f64,
    /// Northern edge.
    pub lat_max: f64,
}

impl LonLatBox {
    /// The authors' later code's New York box (lon −74.05..−73.75, lat 40.60..40.90).
    pub const NYC: LonLatBox = LonLatBox {
        lon_min: -74.05,
        lon_max: -73.75,
        lat_min: 40.60,
        lat_max: 40.90,
    };

    /// The service area of the authors' original simulator, the one behind the paper's
    /// numbers: lon −74.0407..−73.7501, lat 40.6003..40.9003 (its 212 × 219 grid of
    /// 0.3 / 218 ° cells; `shared/reference/NOTES.md`). The default of `movi prepare`.
    pub const PAPER: LonLatBox = LonLatBox {
        lon_min: -74.0407,
        lon_max: -73.7501,
        lat_min: 40.6003,
        lat_max: 40.9003,
    };

    /// Whether the box is a real one: finite, west below east, south below north, on Earth.
    pub fn is_valid(&self) -> bool {
        let finite = [self.lon_min, self.lon_max, self.lat_min, self.lat_max]
            .iter()
            .all(|v| v.is_finite());
        finite
            && self.lon_min < self.lon_max
            && self.lat_min < self.lat_max
            && (-180.0..=180.0).contains(&self.lon_min)
            && (-180.0..=180.0).contains(&self.lon_max)
            && (-85.0..=85.0).contains(&self.lat_min)
            && (-85.0..=85.0).contains(&self.lat_max)
    }

    /// Whether a point lies inside (edges included).
    pub fn contains(&self, lon: f64, lat: f64) -> bool {
        (self.lon_min..=self.lon_max).contains(&lon) && (self.lat_min..=self.lat_max).contains(&lat)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_round_trips_and_measures_metres() {
        let p = Projection::new(-74.0, 40.7);
        let q = p.to_local(-73.99, 40.71);
        // 0.01° of latitude is about 1112 m; of longitude at 40.7° about 843 m.
        assert!((q.y - 1111.9).abs() < 1.0, "{q}");
        assert!((q.x - 843.1).abs() < 1.0, "{q}");
        let (lon, lat) = p.to_lonlat(q);
        assert!((lon + 73.99).abs() < 1e-6 && (lat - 40.71).abs() < 1e-6);
    }
}
