//! Cleaning rules for trip records, and the report of what they dropped.
//!
//! Real TLC data is dirty: zero coordinates, zero-length and zero-duration trips, trips
//! that end before they start, trips in the Atlantic. Every rule here is a configurable
//! threshold (defaults from the MOVI authors' later code, see the field docs), every
//! dropped row is counted under its reason, and the first few malformed rows are kept with
//! their file and line so a user can look at them.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::geo::LonLatBox;

/// Thresholds for keeping a trip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CleaningRules {
    /// Service area: both trip ends must lie inside (default the authors' original box,
    /// lon −74.0407..−73.7501, lat 40.6003..40.9003, whose 0.3 / 218 ° grid is the paper's
    /// 212 × 219; the later code's −74.05..−73.75 × 40.60..40.90 differs by under 1 km).
    pub service_area: LonLatBox,
    /// Shortest ride kept, seconds (exclusive; default 60).
    pub min_duration_s: f64,
    /// Longest ride kept, seconds (exclusive; default 7200).
    pub max_duration_s: f64,
    /// Shortest recorded distance kept, metres (default 100).
    pub min_distance_m: f64,
    /// Longest recorded distance kept, metres (default 100 000).
    pub max_distance_m: f64,
    /// Slowest mean speed kept, km/h (default 2).
    pub min_speed_kmh: f64,
    /// Fastest mean speed kept, km/h (default 80).
    pub max_speed_kmh: f64,
    /// Both ends must lie within this distance of a road node, metres (default 500): a
    /// trip off the simulated network cannot be driven. Unused without a road network.
    pub max_snap_m: f64,
}

impl Default for CleaningRules {
    fn default() -> Self {
        CleaningRules {
            service_area: LonLatBox::PAPER,
            min_duration_s: 60.0,
            max_duration_s: 7200.0,
            min_distance_m: 100.0,
            max_distance_m: 100_000.0,
            min_speed_kmh: 2.0,
            max_speed_kmh: 80.0,
            max_snap_m: 500.0,
        }
    }
}

/// Why a row was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// A field could not be parsed (bad number, bad date, wrong column count).
    Unparseable,
    /// A coordinate was missing or zero.
    MissingCoordinates,
    /// An end lies outside the service area.
    OutsideServiceArea,
    /// A zone id is unknown or has no polygon.
    UnknownZone,
    /// Drop-off before pickup.
    DropoffBeforePickup,
    /// Ride too short in time.
    DurationTooShort,
    /// Ride too long in time.
    DurationTooLong,
    /// Recorded distance too short.
    DistanceTooShort,
    /// Recorded distance too long.
    DistanceTooLong,
    /// Mean speed outside the allowed range.
    SpeedOutOfRange,
    /// An end lies too far from the road network.
    OffNetwork,
    /// Outside the requested dates.
    OutsideTimeWindow,
    /// A number was NaN or infinite.
    NonFiniteValue,
}

impl DropReason {
    /// The snake_case name used in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            DropReason::Unparseable => "unparseable",
            DropReason::MissingCoordinates => "missing_coordinates",
            DropReason::OutsideServiceArea => "outside_service_area",
            DropReason::UnknownZone => "unknown_zone",
            DropReason::DropoffBeforePickup => "dropoff_before_pickup",
            DropReason::DurationTooShort => "duration_too_short",
            DropReason::DurationTooLong => "duration_too_long",
            DropReason::DistanceTooShort => "distance_too_short",
            DropReason::DistanceTooLong => "distance_too_long",
            DropReason::SpeedOutOfRange => "speed_out_of_range",
            DropReason::OffNetwork => "off_network",
            DropReason::OutsideTimeWindow => "outside_time_window",
            DropReason::NonFiniteValue => "non_finite_value",
        }
    }
}

/// A malformed row, kept for the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BadRow {
    /// The file.
    pub file: String,
    /// 1-based line number (the header is line 1).
    pub line: u64,
    /// What was wrong.
    pub problem: String,
}

/// How many malformed rows are kept as examples.
pub const BAD_ROW_EXAMPLES: usize = 10;

/// Counts of rows read, kept and dropped by reason.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CleaningReport {
    /// Data rows read (header excluded).
    pub rows_read: u64,
    /// Rows kept.
    pub rows_kept: u64,
    /// Rows dropped, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// Rows whose times carried a UTC offset or a time zone (converted to New York
    /// local time; the TLC's own files have none).
    pub rows_with_offset: u64,
    /// The first malformed rows, with file and line.
    pub bad_rows: Vec<BadRow>,
}

impl CleaningReport {
    /// Counts a drop.
    pub fn drop(&mut self, reason: DropReason) {
        *self.dropped.entry(reason.as_str().to_string()).or_default() += 1;
    }

    /// Counts an unparseable row and keeps it as an example if there is room.
    pub fn bad(&mut self, file: &str, line: u64, problem: String) {
        self.drop(DropReason::Unparseable);
        if self.bad_rows.len() < BAD_ROW_EXAMPLES {
            self.bad_rows.push(BadRow {
                file: file.to_string(),
                line,
                problem,
            });
        }
    }

    /// Adds another report's counts (examples up to the limit, in order).
    pub fn merge(&mut self, other: CleaningReport) {
        self.rows_read += other.rows_read;
        self.rows_kept += other.rows_kept;
        self.rows_with_offset += other.rows_with_offset;
        for (k, v) in other.dropped {
            *self.dropped.entry(k).or_default() += v;
        }
        for b in other.bad_rows {
            if self.bad_rows.len() < BAD_ROW_EXAMPLES {
                self.bad_rows.push(b);
            }
        }
    }

    /// Total rows dropped.
    pub fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }
}

/// Straight-line distance between two lon/lat points, metres (haversine).
pub fn haversine_m(lon1: f64, lat1: f64, lon2: f64, lat2: f64) -> f64 {
    let (p1, p2) = (lat1.to_radians(), lat2.to_radians());
    let dp = p2 - p1;
    let dl = (lon2 - lon1).to_radians();
    let a = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
    2.0 * crate::geo::EARTH_RADIUS_M * a.sqrt().asin()
}

impl CleaningRules {
    /// Checks every threshold before any file is read: finite, in range, `min <= max`, and
    /// a service area that is a real lon/lat box (west < east, south < north) small enough
    /// for its 150 m grid to fit in memory. Errors name the field as the rules file spells it.
    pub fn validate(&self) -> crate::error::Result<()> {
        let bad = |field: &str, value: f64, expected: &str| {
            Err(crate::error::EngineError::ConfigValue {
                field: format!("rules.{field}"),
                value: value.to_string(),
                expected: expected.to_string(),
            })
        };
        let a = &self.service_area;
        for (f, v, lim) in [
            ("service_area.lon_min", a.lon_min, 180.0),
            ("service_area.lon_max", a.lon_max, 180.0),
            ("service_area.lat_min", a.lat_min, 90.0),
            ("service_area.lat_max", a.lat_max, 90.0),
        ] {
            if !v.is_finite() || v.abs() > lim {
                return bad(f, v, &format!("a finite degree in -{lim}..={lim}"));
            }
        }
        if a.lon_min >= a.lon_max {
            return bad(
                "service_area.lon_max",
                a.lon_max,
                &format!("more than lon_min = {} (west < east)", a.lon_min),
            );
        }
        if a.lat_min >= a.lat_max {
            return bad(
                "service_area.lat_max",
                a.lat_max,
                &format!("more than lat_min = {} (south < north)", a.lat_min),
            );
        }
        for (f, v) in [
            ("min_duration_s", self.min_duration_s),
            ("max_duration_s", self.max_duration_s),
            ("min_distance_m", self.min_distance_m),
            ("max_distance_m", self.max_distance_m),
            ("min_speed_kmh", self.min_speed_kmh),
            ("max_speed_kmh", self.max_speed_kmh),
            ("max_snap_m", self.max_snap_m),
        ] {
            if !v.is_finite() || v < 0.0 {
                return bad(f, v, "a finite number >= 0");
            }
        }
        for (lo, hi, f, v) in [
            (
                self.min_duration_s,
                self.max_duration_s,
                "max_duration_s",
                self.max_duration_s,
            ),
            (
                self.min_distance_m,
                self.max_distance_m,
                "max_distance_m",
                self.max_distance_m,
            ),
            (
                self.min_speed_kmh,
                self.max_speed_kmh,
                "max_speed_kmh",
                self.max_speed_kmh,
            ),
        ] {
            if hi < lo {
                return bad(f, v, &format!("at least its minimum {lo}"));
            }
        }
        crate::budget::check_service_area(a)
    }

    /// The first rule a trip breaks, if any (the coordinates and service area are
    /// checked by the caller, which knows whether ends came as points or zones).
    pub fn check_ride(&self, duration_s: f64, distance_m: f64) -> Option<DropReason> {
        // NaN and infinities compare false with every threshold: catch them first.
        if !distance_m.is_finite() {
            return Some(DropReason::NonFiniteValue);
        }
        if duration_s < 0.0 {
            return Some(DropReason::DropoffBeforePickup);
        }
        if duration_s <= self.min_duration_s {
            return Some(DropReason::DurationTooShort);
        }
        if duration_s >= self.max_duration_s {
            return Some(DropReason::DurationTooLong);
        }
        if distance_m < self.min_distance_m {
            return Some(DropReason::DistanceTooShort);
        }
        if distance_m > self.max_distance_m {
            return Some(DropReason::DistanceTooLong);
        }
        let kmh = distance_m / duration_s * 3.6;
        if kmh < self.min_speed_kmh || kmh > self.max_speed_kmh {
            return Some(DropReason::SpeedOutOfRange);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ride_rules_in_order() {
        let r = CleaningRules::default();
        assert_eq!(
            r.check_ride(-5.0, 1000.0),
            Some(DropReason::DropoffBeforePickup)
        );
        assert_eq!(
            r.check_ride(60.0, 1000.0),
            Some(DropReason::DurationTooShort)
        );
        assert_eq!(
            r.check_ride(7200.0, 1000.0),
            Some(DropReason::DurationTooLong)
        );
        assert_eq!(
            r.check_ride(600.0, 50.0),
            Some(DropReason::DistanceTooShort)
        );
        assert_eq!(
            r.check_ride(3000.0, 150_000.0),
            Some(DropReason::DistanceTooLong)
        );
        // 100 km in 61 s: far too fast.
        assert_eq!(
            r.check_ride(3600.0, 90_000.0),
            Some(DropReason::SpeedOutOfRange)
        );
        assert_eq!(r.check_ride(600.0, 3000.0), None);
    }

    #[test]
    fn haversine_of_a_known_distance() {
        // Times Square to the Empire State Building: about 1.05 km.
        let d = haversine_m(-73.9855, 40.7580, -73.9857, 40.7484);
        assert!((d - 1067.0).abs() < 15.0, "{d}");
    }
}
