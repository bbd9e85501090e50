//! The service grid and its dispatch regions.
//!
//! The paper discretises the city into 212 × 219 cells of "150 m" (the "locations" `l` of
//! its equations) and groups them into regions for RHC and DQN. [`ServiceGrid`] is that grid
//! in local metres; [`RegionGrid`] groups square blocks of `k × k` cells (the DQN's 43 × 44
//! regions of about 800 m are blocks of 5 cells). Cells are numbered row-major from the
//! south-west corner: `id = row * cols + col`.
//!
//! Cells are rectangles `cell_w × cell_h`. The synthetic city uses 150 m squares; prepared
//! New York scenarios use the authors' original grid, squares in *degrees* (0.3 / 218 ° a
//! side over lon −74.0407..−73.7501, lat 40.6003..40.9003), which the engine's
//! equirectangular projection maps to exact rectangles of about 116 m × 153 m
//! ([`ServiceGrid::degree_cells`]): that is where the paper's 212 × 219 comes from.

use glam::Vec2;
use serde::{Deserialize, Serialize};

/// Index of a service-grid cell.
pub type CellId = u32;
/// Index of a dispatch region.
pub type RegionId = u32;

/// A regular grid over the service area.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ServiceGrid {
    /// South-west corner, local metres.
    pub min: Vec2,
    /// Width of a cell (west–east), metres.
    pub cell_w: f32,
    /// Height of a cell (south–north), metres.
    pub cell_h: f32,
    /// Cells west–east.
    pub cols: u32,
    /// Cells south–north.
    pub rows: u32,
}

impl ServiceGrid {
    /// The smallest grid of `cell_m` cells that covers the rectangle `min..max`.
    pub fn covering(min: Vec2, max: Vec2, cell_m: f32) -> Self {
        assert!(
            cell_m > 0.0 && max.x > min.x && max.y > min.y,
            "bad grid extent {min}..{max}"
        );
        let cols = ((max.x - min.x) / cell_m).ceil().max(1.0) as u32;
        let rows = ((max.y - min.y) / cell_m).ceil().max(1.0) as u32;
        ServiceGrid {
            min,
            cell_w: cell_m,
            cell_h: cell_m,
            cols,
            rows,
        }
    }

    /// The authors' original grid: cells `deg` degrees a side from the south-west corner
    /// of a `lon_span × lat_span` degree box, as many as `floor(span / deg) + 1` (the
    /// original's count: 212 × 219 for its 0.2906° × 0.3° box at 0.3 / 218°). The
    /// projection must have its origin at that corner; its metres per degree give the
    /// cells' size.
    pub fn degree_cells(
        projection: &crate::geo::Projection,
        lon_span: f64,
        lat_span: f64,
        deg: f64,
    ) -> Self {
        // A span that is a whole number of cells up to rounding counts as that number.
        let count = |span: f64| ((span / deg + 1e-9).floor() as u32 + 1).max(1);
        let corner = projection.to_local(projection.lon0 + deg, projection.lat0 + deg);
        ServiceGrid {
            min: Vec2::ZERO,
            cell_w: corner.x,
            cell_h: corner.y,
            cols: count(lon_span),
            rows: count(lat_span),
        }
    }

    /// Cell size (width, height), metres.
    pub fn cell_size(&self) -> Vec2 {
        Vec2::new(self.cell_w, self.cell_h)
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        (self.cols * self.rows) as usize
    }

    /// Whether the grid has no cells (never, for a constructed grid).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// North-east corner.
    pub fn max(&self) -> Vec2 {
        self.min + Vec2::new(self.cols as f32, self.rows as f32) * self.cell_size()
    }

    /// Column and row of a point, if inside.
    pub fn col_row(&self, p: Vec2) -> Option<(u32, u32)> {
        let q = (p - self.min) / self.cell_size();
        if q.x < 0.0 || q.y < 0.0 || !q.x.is_finite() || !q.y.is_finite() {
            return None;
        }
        let (c, r) = (q.x as u32, q.y as u32);
        (c < self.cols && r < self.rows).then_some((c, r))
    }

    /// The cell containing a point, if inside.
    pub fn cell_of(&self, p: Vec2) -> Option<CellId> {
        self.col_row(p).map(|(c, r)| r * self.cols + c)
    }

    /// The cell containing a point, clamped to the grid's edge for points just outside.
    pub fn cell_of_clamped(&self, p: Vec2) -> CellId {
        // Truncation, not `floor` (a libm call on baseline x86-64): they differ only on
        // (-1, 0), which `max(0.0)` maps to 0 either way.
        let q = (p - self.min) / self.cell_size();
        let c = (q.x.max(0.0) as u32).min(self.cols - 1);
        let r = (q.y.max(0.0) as u32).min(self.rows - 1);
        r * self.cols + c
    }

    /// Centre of a cell.
    pub fn center(&self, cell: CellId) -> Vec2 {
        let (c, r) = (cell % self.cols, cell / self.cols);
        self.min + (Vec2::new(c as f32, r as f32) + 0.5) * self.cell_size()
    }
}

/// Square blocks of `k × k` service cells.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegionGrid {
    /// The underlying cells.
    pub cells: ServiceGrid,
    /// Cells per region side.
    pub k: u32,
    /// Regions west–east.
    pub cols: u32,
    /// Regions south–north.
    pub rows: u32,
}

impl RegionGrid {
    /// Blocks of `k × k` cells (the last row and column may be partial).
    pub fn new(cells: ServiceGrid, k: u32) -> Self {
        assert!(k > 0, "region side must be at least one cell");
        RegionGrid {
            cells,
            k,
            cols: cells.cols.div_ceil(k),
            rows: cells.rows.div_ceil(k),
        }
    }

    /// Number of regions.
    pub fn len(&self) -> usize {
        (self.cols * self.rows) as usize
    }

    /// Whether there are no regions (never, for a constructed grid).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The region of a cell.
    pub fn region_of_cell(&self, cell: CellId) -> RegionId {
        let (c, r) = (cell % self.cells.cols, cell / self.cells.cols);
        (r / self.k) * self.cols + c / self.k
    }

    /// The region of a point (clamped to the grid).
    pub fn region_of(&self, p: Vec2) -> RegionId {
        self.region_of_cell(self.cells.cell_of_clamped(p))
    }

    /// The cells of a region, row-major.
    pub fn cells_of(&self, region: RegionId) -> Vec<CellId> {
        let (rc, rr) = (region % self.cols, region / self.cols);
        let mut out = Vec::with_capacity((self.k * self.k) as usize);
        for r in rr * self.k..((rr + 1) * self.k).min(self.cells.rows) {
            for c in rc * self.k..((rc + 1) * self.k).min(self.cells.cols) {
                out.push(r * self.cells.cols + c);
            }
        }
        out
    }

    /// Centre of a region's bounding square (clipped to the grid).
    pub fn center(&self, region: RegionId) -> Vec2 {
        let cells = self.cells_of(region);
        let a = self.cells.center(cells[0]);
        let b = self
            .cells
            .center(*cells.last().expect("a region has at least one cell"));
        (a + b) * 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_and_regions_agree() {
        let g = ServiceGrid::covering(Vec2::ZERO, Vec2::new(1000.0, 700.0), 150.0);
        assert_eq!((g.cols, g.rows), (7, 5));
        assert_eq!(g.cell_of(Vec2::new(160.0, 10.0)), Some(1));
        assert_eq!(g.cell_of(Vec2::new(-1.0, 10.0)), None);
        assert_eq!(g.cell_of_clamped(Vec2::new(-1.0, 1e6)), 4 * 7);
        let r = RegionGrid::new(g, 3);
        assert_eq!((r.cols, r.rows), (3, 2));
        let total: usize = (0..r.len() as u32).map(|i| r.cells_of(i).len()).sum();
        assert_eq!(total, g.len());
        for cell in 0..g.len() as u32 {
            assert!(r.cells_of(r.region_of_cell(cell)).contains(&cell));
        }
    }

    #[test]
    fn the_original_degree_grid_is_the_papers_212_by_219() {
        let p = crate::geo::Projection::new(-74.0407, 40.6003);
        let g = ServiceGrid::degree_cells(&p, -73.7501 + 74.0407, 40.9003 - 40.6003, 0.3 / 218.0);
        assert_eq!((g.cols, g.rows), (212, 219));
        assert_eq!(
            (RegionGrid::new(g, 5).cols, RegionGrid::new(g, 5).rows),
            (43, 44)
        );
        // About 116 m west-east and 153 m south-north at 40.6° N.
        assert!(
            (g.cell_w - 116.1).abs() < 0.5 && (g.cell_h - 153.0).abs() < 0.5,
            "{g:?}"
        );
        // A point's cell is the degree cell it lies in.
        let (lon, lat) = (-73.9857, 40.7484);
        let c = g.cell_of(p.to_local(lon, lat)).unwrap();
        let col = ((lon + 74.0407) / (0.3 / 218.0)).floor() as u32;
        let row = ((lat - 40.6003) / (0.3 / 218.0)).floor() as u32;
        assert_eq!(c, row * 212 + col);
    }
}
