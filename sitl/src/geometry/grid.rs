//! A uniform 2-D grid over the arena listing the obstacles whose footprint's bounding box touches each cell.

use super::Obstacle;

/// Broad phase for the hot path: obstacles bucketed by the cells their axis-aligned bounding box
/// overlaps, stored flat (CSR) so a query touches a few contiguous slices.
#[derive(Clone, Debug)]
pub struct Grid {
    cell: f32,
    nx: usize,
    ny: usize,
    /// `starts[c]..starts[c + 1]` indexes `items` for cell `c = ix * ny + iy`.
    starts: Vec<u32>,
    items: Vec<u32>,
}

/// The most obstacle-cell entries a grid may hold (4 bytes each): far above any generated
/// scene's, low enough that a hostile scene file cannot make it allocate gigabytes (or
/// overflow its `u32` offsets).
pub const MAX_GRID_ENTRIES: usize = 1 << 24;

impl Grid {
    /// A grid of `cell` metres over `[0, size_x] x [0, size_y]` with nothing in it.
    fn empty(size_x: f32, size_y: f32, cell: f32) -> Self {
        Self {
            cell,
            nx: ((size_x / cell).ceil() as usize).max(1),
            ny: ((size_y / cell).ceil() as usize).max(1),
            starts: Vec::new(),
            items: Vec::new(),
        }
    }

    /// Buckets `obstacles` into cells of `cell` metres covering `[0, size_x] x [0, size_y]`.
    /// Obstacles outside are clamped into the border cells, so no query misses them. The
    /// entries must stay within [`MAX_GRID_ENTRIES`] (see [`Grid::first_past_bound`]).
    pub fn build(obstacles: &[Obstacle], size_x: f32, size_y: f32, cell: f32) -> Self {
        let mut grid = Self::empty(size_x, size_y, cell);
        let mut counts = vec![0u32; grid.nx * grid.ny + 1];
        for o in obstacles {
            grid.for_cells_of(o, |c| counts[c] += 1);
        }
        let mut starts = Vec::with_capacity(counts.len());
        let mut acc = 0u32;
        for c in &counts {
            starts.push(acc);
            acc += c;
        }
        let mut fill = starts.clone();
        let mut items = vec![0u32; acc as usize];
        for (i, o) in obstacles.iter().enumerate() {
            grid.for_cells_of(o, |c| {
                items[fill[c] as usize] = i as u32;
                fill[c] += 1;
            });
        }
        grid.starts = starts;
        grid.items = items;
        grid
    }

    /// The index of the first obstacle with which the grid's entries would pass
    /// [`MAX_GRID_ENTRIES`], and its own count of cells; `None` when they all fit.
    pub fn first_past_bound(
        obstacles: &[Obstacle],
        size_x: f32,
        size_y: f32,
        cell: f32,
    ) -> Option<(usize, usize)> {
        let grid = Self::empty(size_x, size_y, cell);
        let mut total = 0usize;
        for (i, o) in obstacles.iter().enumerate() {
            let cells = grid.cells_under(o);
            total += cells;
            if total > MAX_GRID_ENTRIES {
                return Some((i, cells));
            }
        }
        None
    }

    /// How many cells an obstacle's bounding box touches.
    fn cells_under(&self, o: &Obstacle) -> usize {
        let (x, y) = o.centre();
        let (hx, hy) = o.half_extents();
        let (ix0, iy0) = self.cell_of(x - hx, y - hy);
        let (ix1, iy1) = self.cell_of(x + hx, y + hy);
        (ix1 - ix0 + 1) * (iy1 - iy0 + 1)
    }

    fn for_cells_of(&self, o: &Obstacle, mut f: impl FnMut(usize)) {
        let (x, y) = o.centre();
        let (hx, hy) = o.half_extents();
        let (ix0, iy0) = self.cell_of(x - hx, y - hy);
        let (ix1, iy1) = self.cell_of(x + hx, y + hy);
        for ix in ix0..=ix1 {
            for iy in iy0..=iy1 {
                f(ix * self.ny + iy);
            }
        }
    }

    #[inline]
    fn cell_of(&self, x: f32, y: f32) -> (usize, usize) {
        // `as` saturates negatives (and NaN) to 0, which is the clamp we want, so no floor.
        let ix = ((x / self.cell) as usize).min(self.nx - 1);
        let iy = ((y / self.cell) as usize).min(self.ny - 1);
        (ix, iy)
    }

    /// Calls `f` with the index of every obstacle listed in a cell that overlaps the
    /// rectangle. An obstacle spanning several cells may be reported more than once.
    #[inline]
    pub fn for_each_near(&self, x0: f32, y0: f32, x1: f32, y1: f32, mut f: impl FnMut(usize)) {
        let (ix0, iy0) = self.cell_of(x0, y0);
        let (ix1, iy1) = self.cell_of(x1, y1);
        for ix in ix0..=ix1 {
            let row = ix * self.ny;
            let (a, b) = (
                self.starts[row + iy0] as usize,
                self.starts[row + iy1 + 1] as usize,
            );
            for &i in &self.items[a..b] {
                f(i as usize);
            }
        }
    }

    /// Cell size in metres.
    pub fn cell_size(&self) -> f32 {
        self.cell
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_obstacles_in_overlapping_cells_only() {
        let obs = [
            Obstacle::Cylinder {
                x: 2.0,
                y: 2.0,
                radius: 1.0,
                height: 5.0,
            },
            Obstacle::Cylinder {
                x: 52.0,
                y: 52.0,
                radius: 1.0,
                height: 5.0,
            },
            // A long wall spanning many cells.
            Obstacle::Box {
                x: 50.0,
                y: 20.0,
                half_x: 40.0,
                half_y: 0.2,
                yaw: 0.0,
                height: 5.0,
            },
        ];
        let g = Grid::build(&obs, 100.0, 100.0, 5.0);
        let mut seen = Vec::new();
        g.for_each_near(0.0, 0.0, 4.0, 4.0, |i| seen.push(i));
        assert_eq!(seen, vec![0]);
        seen.clear();
        g.for_each_near(50.0, 50.0, 54.0, 54.0, |i| seen.push(i));
        assert_eq!(seen, vec![1]);
        seen.clear();
        g.for_each_near(85.0, 15.0, 86.0, 16.0, |i| seen.push(i));
        assert!(seen.contains(&2), "the wall runs through this cell");
        seen.clear();
        g.for_each_near(85.0, 30.0, 86.0, 31.0, |i| seen.push(i));
        assert!(
            seen.is_empty(),
            "the thin wall is not bucketed far from its line"
        );
    }
}
