//! A generator of TLC-format CSV files of any size, for ingest benchmarks: the 2016
//! yellow schema, pickups spread over June 2016 in Manhattan, a few percent of the dirt
//! real files carry (0,0 coordinates, zero durations).

use std::io::{BufWriter, Write};
use std::path::Path;

/// Writes `rows` data rows (plus the header) to `path`, deterministically.
pub fn write_tlc_csv(path: &Path, rows: u64) -> std::io::Result<()> {
    let mut w = BufWriter::with_capacity(1 << 20, std::fs::File::create(path)?);
    writeln!(
        w,
        "VendorID,tpep_pickup_datetime,tpep_dropoff_datetime,passenger_count,trip_distance,pickup_longitude,pickup_latitude,RatecodeID,store_and_fwd_flag,dropoff_longitude,dropoff_latitude,payment_type,fare_amount,extra,mta_tax,tip_amount,tolls_amount,improvement_surcharge,total_amount"
    )?;
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let month_s = 30 * 86_400u64;
    for i in 0..rows {
        let t = (i * month_s) / rows.max(1);
        let dur = 120 + next() % 1800;
        let (d0, h0, m0, s0) = (1 + t / 86_400, (t / 3600) % 24, (t / 60) % 60, t % 60);
        let e = t + dur;
        let (d1, h1, m1, s1) = (1 + e / 86_400, (e / 3600) % 24, (e / 60) % 60, e % 60);
        let r = next();
        let (olon, olat, dlon, dlat) = if r % 67 == 0 {
            (0.0, 0.0, 0.0, 0.0)
        } else {
            let f = |v: u64| (v % 10_000) as f64 / 10_000.0;
            (
                -74.01 + 0.06 * f(r),
                40.70 + 0.10 * f(r >> 16),
                -74.01 + 0.06 * f(r >> 32),
                40.70 + 0.10 * f(r >> 48),
            )
        };
        let miles = 0.3 + (next() % 800) as f64 / 100.0;
        writeln!(
            w,
            "{},2016-06-{d0:02} {h0:02}:{m0:02}:{s0:02},2016-{:02}-{:02} {h1:02}:{m1:02}:{s1:02},1,{miles:.2},{olon:.15},{olat:.15},1,N,{dlon:.15},{dlat:.15},1,12.5,0.5,0.5,2,0,0.3,15.8",
            1 + i % 2,
            if d1 > 30 { 7 } else { 6 },
            if d1 > 30 { d1 - 30 } else { d1 },
        )?;
    }
    w.flush()
}
