//! The greedy placement by supply–demand mismatch η (the inner loop of the paper's
//! Algorithm 1, shared by RHC and DQN).
//!
//! A policy decides how many vehicles go from region i to region j; placement decides
//! which vehicles and to which point. With x(l) idle vehicles and w(l) forecast requests
//! at location (cell) l,
//!
//! η(l) = x(l) / Σ x − w(l) / Σ w,
//!
//! and each move takes a vehicle from the cell of region i with the highest η among those
//! holding a vehicle (the most over-supplied) to the cell of region j with the lowest η
//! (the most under-supplied). After each move the counts are updated (x falls at the source
//! and rises at the target), so a burst of moves into one region spreads over its neediest
//! cells instead of piling onto one. Ties go to the smaller cell id, and within a cell to
//! the smaller vehicle id.

use movi_engine::components::VehicleId;
use movi_engine::grid::{CellId, RegionGrid, RegionId, ServiceGrid};
use movi_engine::policy::DispatchCommand;
use std::collections::BTreeMap;

/// Supply and demand per cell, with the η of the paper.
#[derive(Debug, Clone)]
pub struct MismatchMap {
    supply: Vec<f32>,
    demand: Vec<f32>,
    supply_total: f32,
    demand_total: f32,
}

impl MismatchMap {
    /// From idle vehicles and forecast requests per cell.
    pub fn new(supply: &[u32], demand: &[f32]) -> Self {
        assert_eq!(
            supply.len(),
            demand.len(),
            "supply and demand maps differ in size"
        );
        let supply: Vec<f32> = supply.iter().map(|&x| x as f32).collect();
        let supply_total = supply.iter().sum();
        let demand_total = demand.iter().sum();
        MismatchMap {
            supply,
            demand: demand.to_vec(),
            supply_total,
            demand_total,
        }
    }

    /// η at a cell (a zero total contributes zero share).
    pub fn eta(&self, cell: CellId) -> f32 {
        let i = cell as usize;
        let x = if self.supply_total > 0.0 {
            self.supply[i] / self.supply_total
        } else {
            0.0
        };
        let w = if self.demand_total > 0.0 {
            self.demand[i] / self.demand_total
        } else {
            0.0
        };
        x - w
    }

    /// Idle vehicles counted at a cell.
    pub fn supply(&self, cell: CellId) -> f32 {
        self.supply[cell as usize]
    }

    /// The cell among `cells` with the highest η that holds a vehicle.
    pub fn source_cell(&self, cells: &[CellId]) -> Option<CellId> {
        self.best(
            cells.iter().copied().filter(|&c| self.supply(c) >= 1.0),
            |a, b| a > b,
        )
    }

    /// The cell among `cells` with the lowest η.
    pub fn target_cell(&self, cells: &[CellId]) -> Option<CellId> {
        self.best(cells.iter().copied(), |a, b| a < b)
    }

    fn best(
        &self,
        cells: impl Iterator<Item = CellId>,
        better: impl Fn(f32, f32) -> bool,
    ) -> Option<CellId> {
        let mut best: Option<(CellId, f32)> = None;
        for c in cells {
            let e = self.eta(c);
            match best {
                Some((bc, be)) if !(better(e, be) || (e == be && c < bc)) => {}
                _ => best = Some((c, e)),
            }
        }
        best.map(|(c, _)| c)
    }

    /// Records that a vehicle moved from one cell to another.
    pub fn move_vehicle(&mut self, from: CellId, to: CellId) {
        self.supply[from as usize] -= 1.0;
        self.supply[to as usize] += 1.0;
    }
}

/// Idle vehicles per cell, each list sorted by id.
pub type IdleByCell = BTreeMap<CellId, Vec<VehicleId>>;

/// The cells of every region of a [`RegionGrid`], by region id.
pub fn grid_region_cells(regions: &RegionGrid) -> Vec<Vec<CellId>> {
    (0..regions.len() as RegionId)
        .map(|r| regions.cells_of(r))
        .collect()
}

/// Turns region-to-region move counts into vehicle orders by the η rule. `moves` are
/// `(from_region, to_region, count)` with regions as indices into `region_cells`; moves
/// that find no vehicle left in their source region are skipped. Orders target the centre
/// of the chosen cell.
pub fn place_moves(
    map: &mut MismatchMap,
    grid: &ServiceGrid,
    region_cells: &[Vec<CellId>],
    idle: &mut IdleByCell,
    moves: &[(RegionId, RegionId, u32)],
) -> Vec<DispatchCommand> {
    let mut out = Vec::new();
    for &(from, to, count) in moves {
        if from == to {
            continue;
        }
        let src_cells = &region_cells[from as usize];
        let dst_cells = &region_cells[to as usize];
        for _ in 0..count {
            // Only cells that still hold an unassigned vehicle can be a source.
            let candidates: Vec<CellId> = src_cells
                .iter()
                .copied()
                .filter(|c| idle.get(c).is_some_and(|v| !v.is_empty()))
                .collect();
            let (Some(src), Some(dst)) = (map.source_cell(&candidates), map.target_cell(dst_cells))
            else {
                break;
            };
            let list = idle.get_mut(&src).expect("candidate cells hold vehicles");
            let vehicle = list.remove(0);
            map.move_vehicle(src, dst);
            out.push(DispatchCommand {
                vehicle,
                target: grid.center(dst),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec2;

    #[test]
    fn eta_is_the_papers_share_difference() {
        let m = MismatchMap::new(&[3, 1, 0, 0], &[0.0, 1.0, 2.0, 1.0]);
        assert!((m.eta(0) - 0.75).abs() < 1e-6);
        assert!((m.eta(1) - 0.0).abs() < 1e-6);
        assert!((m.eta(2) + 0.5).abs() < 1e-6);
        assert_eq!(m.source_cell(&[0, 1, 2, 3]), Some(0));
        assert_eq!(m.target_cell(&[0, 1, 2, 3]), Some(2));
        // Only cells holding a vehicle can be sources.
        assert_eq!(m.source_cell(&[2, 3]), None);
    }

    #[test]
    fn moves_take_surplus_vehicles_to_the_neediest_cells_and_spread() {
        // 4 x 2 cells, regions of 2 x 2: region 0 = cells {0,1,4,5}, region 1 = {2,3,6,7}.
        let grid = ServiceGrid::covering(Vec2::ZERO, Vec2::new(400.0, 200.0), 100.0);
        let regions = RegionGrid::new(grid, 2);
        let supply = [2, 1, 0, 0, 0, 0, 0, 0];
        let demand = [0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 2.0];
        let mut map = MismatchMap::new(&supply, &demand);
        let mut idle = IdleByCell::new();
        idle.insert(0, vec![4, 9]);
        idle.insert(1, vec![2]);
        let cells = grid_region_cells(&regions);
        let orders = place_moves(&mut map, &grid, &cells, &mut idle, &[(0, 1, 2), (0, 1, 5)]);
        // Cell 0 has the larger surplus: its smaller id goes first, to cell 2 (ties: lower
        // id); then η(2) has risen, so the next goes to cell 7. The second move runs out
        // of vehicles after one.
        let got: Vec<(u32, Vec2)> = orders.iter().map(|o| (o.vehicle, o.target)).collect();
        assert_eq!(
            got,
            vec![
                (4, grid.center(2)),
                (9, grid.center(7)),
                (2, grid.center(2)),
            ]
        );
    }
}
