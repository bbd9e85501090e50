//! Memory estimates made before allocating, so absurd sizes are refused, not aborted on.
//!
//! A whole-world service area, `--demand-scale 1e9` or `synthetic.weekday_requests = 1e12`
//! would otherwise end in an allocation failure (exit 134) minutes into a run. Each check
//! here estimates, from sizes known before anything is built, the memory the structure
//! will take, and refuses with the estimate, the limit and the field to change when it
//! exceeds the limit: the machine's physical memory (`MemTotal` of `/proc/meminfo`, 16 GiB
//! where unknown), or `MOVI_MEMORY_LIMIT_MB` when set. The per-item sizes are deliberately
//! low (what the data itself takes), so a run that is refused could never have fitted.

use crate::config::SimConfig;
use crate::error::{EngineError, Result};
use crate::geo::{LonLatBox, Projection};

/// Bytes held per request over a run: the trip, its entity, its pending output row.
pub const BYTES_PER_REQUEST: u64 = 256;
/// Bytes per service-grid cell: zone id, demand and supply maps, forecast planes.
pub const BYTES_PER_CELL: u64 = 64;
/// Bytes per synthetic road node (node, edges, node-grid entry).
pub const BYTES_PER_NODE: u64 = 160;
/// Bytes per vehicle (entity, ledger, index entry, output row).
pub const BYTES_PER_VEHICLE: u64 = 1024;
/// Side of a service-grid cell, metres (as [`crate::scenario::CELL_M`]).
const CELL_M: f64 = 150.0;

/// The memory limit in bytes: `MOVI_MEMORY_LIMIT_MB` if set, else the machine's memory.
pub fn memory_limit() -> u64 {
    if let Some(mb) = std::env::var("MOVI_MEMORY_LIMIT_MB")
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
    {
        return mb.saturating_mul(1 << 20);
    }
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("MemTotal:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<u64>().ok())
        })
        .map_or(16 << 30, |kb| kb.saturating_mul(1024))
}

fn gib(b: f64) -> String {
    format!("{:.1} GiB", b / (1u64 << 30) as f64)
}

/// Refuses `estimate` bytes for `what` above [`memory_limit`]; `field` and `value` name the
/// input to change.
pub fn check(what: &str, estimate: f64, field: &str, value: impl ToString) -> Result<()> {
    let limit = memory_limit();
    if !estimate.is_finite() || estimate > limit as f64 {
        return Err(EngineError::ConfigValue {
            field: field.into(),
            value: value.to_string(),
            expected: format!(
                "a size that fits in memory: {what} would need about {} (estimate), more than \
                 the limit of {} (the machine's memory, or MOVI_MEMORY_LIMIT_MB)",
                gib(estimate),
                gib(limit as f64)
            ),
        });
    }
    Ok(())
}

/// Cells of a grid of `cell_w × cell_h` metre cells over a lon/lat box.
pub fn grid_cells(area: &LonLatBox, cell_w: f64, cell_h: f64) -> f64 {
    let p = Projection::new(area.lon_min, area.lat_min);
    let max = p.to_local(area.lon_max, area.lat_max);
    ((max.x as f64 / cell_w).ceil().max(1.0)) * ((max.y as f64 / cell_h).ceil().max(1.0))
}

/// Cells of the 150 m grid over a lon/lat box.
pub fn service_area_cells(area: &LonLatBox) -> f64 {
    grid_cells(area, CELL_M, CELL_M)
}

/// The service grid of a prepare, 150 m cells: it must fit in memory (and be countable
/// in u32).
pub fn check_service_area(area: &LonLatBox) -> Result<()> {
    check_grid(area, CELL_M, CELL_M, "rules.service_area")
}

/// A grid of `cell_w × cell_h` metre cells over `area`; `field` names what to change.
pub fn check_grid(area: &LonLatBox, cell_w: f64, cell_h: f64, field: &str) -> Result<()> {
    let cells = grid_cells(area, cell_w, cell_h);
    if cells.is_nan() || cells > u32::MAX as f64 {
        return Err(EngineError::ConfigValue {
            field: field.into(),
            value: format!("{area:?}, cells {cell_w:.1} x {cell_h:.1} m"),
            expected: format!(
                "a grid of at most {} cells (it would have {cells:.3e})",
                u32::MAX
            ),
        });
    }
    check(
        &format!("the service grid ({cells:.3e} cells)"),
        cells * BYTES_PER_CELL as f64,
        field,
        format!("{area:?}, cells {cell_w:.1} x {cell_h:.1} m"),
    )
}

/// The synthetic city of a run: its streets, its requests and history, and the fleet.
pub fn check_synthetic(config: &SimConfig) -> Result<()> {
    let y = &config.synthetic;
    let nodes = y.avenues as f64 * y.streets as f64;
    check(
        &format!("the synthetic street grid ({nodes:.3e} nodes)"),
        nodes * BYTES_PER_NODE as f64,
        "synthetic.streets",
        y.streets,
    )?;
    // Weekends and Friday nights run up to about a fifth above a weekday.
    let days = config.sim.duration_min as f64 / 1440.0 + config.demand.history_days as f64;
    let requests = y.weekday_requests as f64 * 1.2 * days;
    check(
        &format!("{requests:.3e} synthetic requests (run and history)"),
        requests * BYTES_PER_REQUEST as f64,
        "synthetic.weekday_requests",
        y.weekday_requests,
    )?;
    check_fleet(config)
}

/// The fleet.
pub fn check_fleet(config: &SimConfig) -> Result<()> {
    let v = config.fleet.size as f64;
    check(
        &format!("{v} vehicles"),
        v * BYTES_PER_VEHICLE as f64,
        "fleet.size",
        config.fleet.size,
    )
}

/// Resampling at `scale` times a pool of `pool_trips` requests spanning `pool_span_s`
/// seconds, for a run of `config`'s duration.
pub fn check_demand_scale(
    scale: f64,
    pool_trips: usize,
    pool_span_s: i64,
    config: &SimConfig,
) -> Result<()> {
    let run_s = config.sim.duration_min as f64 * 60.0;
    let rate = pool_trips as f64 / (pool_span_s.max(1) as f64);
    let requests = scale * rate * run_s;
    check(
        &format!("{requests:.3e} resampled requests"),
        requests * BYTES_PER_REQUEST as f64,
        "demand.scale",
        scale,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whole_world_is_refused_and_nyc_is_not() {
        assert!(check_service_area(&LonLatBox::NYC).is_ok());
        let world = LonLatBox {
            lon_min: -180.0,
            lon_max: 180.0,
            lat_min: -85.0,
            lat_max: 85.0,
        };
        let e = check_service_area(&world).unwrap_err().to_string();
        assert!(e.contains("rules.service_area"), "{e}");
    }

    #[test]
    fn absurd_synthetic_demand_is_refused_with_the_estimate() {
        let mut c = SimConfig::default();
        assert!(check_synthetic(&c).is_ok());
        c.synthetic.weekday_requests = 1e12;
        let e = check_synthetic(&c).unwrap_err().to_string();
        assert!(
            e.contains("synthetic.weekday_requests") && e.contains("GiB"),
            "{e}"
        );
    }
}
