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

impl Grid {
    /// Buckets `obstacles` into cells of `cell` metres covering `[0, size_x] x [0, size_y]`.
    /// Obstacles outside are clamped into the border cells, so no query misses them.
    pub fn build(obstacles: &[Obstacle], size_x: f32, size_y: f32, cell: f32) -> Self {
        let nx = ((size_x / cell).ceil() as usize).max(1);
        let ny = ((size_y / cell).ceil() as usize).max(1);
        let mut counts = vec![0u32; nx * ny + 1];
        let mut grid = Self {
            cell,
            nx,
            ny,
            starts: Vec::new(),
            items: Vec::new(),
        };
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
