//! Reading real data: TLC trip records, taxi zones, OpenStreetMap roads; cleaning rules
//! and their report. `movi prepare` ([`crate::prepared`]) ties them into a scenario.

pub mod clean;
pub mod crs;
pub mod osm;
pub mod tlc;
pub mod tlc_time;
pub mod zones;
pub mod zones_shp;
