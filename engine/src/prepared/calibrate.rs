//! Calibration of travel pace on training trips: the road network's hourly congestion
//! factor, and the straight-line model's hourly detour and speed.

use super::StraightCalibration;
use crate::geo::Projection;
use crate::ingest::tlc::CleanTrip;
use crate::road::RoadNetwork;
use rayon::prelude::*;

/// Median of `ratios`, or `None` if empty.
pub(super) fn median(mut v: Vec<f32>) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f32::total_cmp);
    Some(v[v.len() / 2])
}

/// Hourly factor = median(recorded duration / free-flow route time) over up to 200
/// evenly spaced trips per hour of day; hours without trips take the overall median.
pub(super) fn calibrate_congestion(
    trips: &[CleanTrip],
    net: &RoadNetwork,
    proj: &Projection,
) -> ([f32; 24], usize) {
    let mut by_hour: Vec<Vec<&CleanTrip>> = vec![Vec::new(); 24];
    for t in trips {
        by_hour[(t.pickup_s.rem_euclid(86_400) / 3600) as usize].push(t);
    }
    let sample: Vec<(usize, &CleanTrip)> = by_hour
        .iter()
        .enumerate()
        .flat_map(|(h, v)| {
            let step = (v.len() / 200).max(1);
            v.iter().step_by(step).take(200).map(move |t| (h, *t))
        })
        .collect();
    let ratios: Vec<(usize, f32)> = sample
        .par_iter()
        .map(|(h, t)| {
            let r = net.route(
                proj.to_local(t.o_lon, t.o_lat),
                proj.to_local(t.d_lon, t.d_lat),
            );
            (*h, (t.dropoff_s - t.pickup_s) as f32 / r.time_s().max(1.0))
        })
        .collect();
    let overall = median(ratios.iter().map(|r| r.1).collect())
        .unwrap_or(1.0)
        .clamp(0.5, 5.0);
    let mut out = [overall; 24];
    for (h, slot) in out.iter_mut().enumerate() {
        if let Some(m) = median(ratios.iter().filter(|r| r.0 == h).map(|r| r.1).collect()) {
            *slot = m.clamp(0.5, 5.0);
        }
    }
    (out, sample.len())
}

/// The straight model's pace per hour of day: median detour (recorded / straight-line
/// distance) and median speed (recorded distance / duration) of the trips picked up in
/// that hour; hours without trips take the overall medians.
pub(super) fn calibrate_straight(trips: &[CleanTrip], proj: &Projection) -> StraightCalibration {
    let mut detour: Vec<Vec<f32>> = vec![Vec::new(); 24];
    let mut speed: Vec<Vec<f32>> = vec![Vec::new(); 24];
    for t in trips {
        let straight = proj
            .to_local(t.o_lon, t.o_lat)
            .distance(proj.to_local(t.d_lon, t.d_lat));
        let dur = (t.dropoff_s - t.pickup_s) as f32;
        // Trips shorter than 200 m straight have meaningless detours (GPS noise).
        if straight < 200.0 || dur <= 0.0 || !t.distance_m.is_finite() {
            continue;
        }
        let h = (t.pickup_s.rem_euclid(86_400) / 3600) as usize;
        detour[h].push((t.distance_m as f32 / straight).clamp(1.0, 3.0));
        speed[h].push(t.distance_m as f32 / dur * 3.6);
    }
    let used = detour.iter().map(Vec::len).sum();
    let fit = |v: Vec<Vec<f32>>, fallback: f32| {
        let overall = median(v.iter().flatten().copied().collect()).unwrap_or(fallback);
        let mut out = [overall; 24];
        for (h, slot) in out.iter_mut().enumerate() {
            if let Some(m) = median(v[h].clone()) {
                *slot = m;
            }
        }
        out
    };
    StraightCalibration {
        detour: fit(detour, std::f32::consts::SQRT_2),
        speed_kmh: fit(speed, 15.0),
        trips: used,
    }
}
