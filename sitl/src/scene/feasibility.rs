//! Free-space raster of a world and its connected components: the feasibility check.

use crate::geometry::World;

/// A 2-D raster of the arena where a cell is free when a drone at its centre clears every
/// obstacle by `inflate` metres, treating obstacles as infinitely tall (conservative: a path
/// here is a path at any altitude), with free cells labelled by 4-connected component.
#[derive(Clone, Debug)]
pub struct FreeSpace {
    res: f32,
    nx: usize,
    ny: usize,
    /// 0 = blocked, otherwise the component id.
    labels: Vec<u32>,
}

/// Raster resolution of the feasibility check (m).
pub const RASTER: f32 = 0.5;

impl FreeSpace {
    /// The feasibility raster for drones of `drone_radius`: obstacles inflated by the radius,
    /// half a cell diagonal (so straight moves between free centres clear them) and 5 cm.
    pub fn for_drone(world: &World, drone_radius: f32) -> Self {
        Self::build(
            world,
            drone_radius + RASTER * std::f32::consts::FRAC_1_SQRT_2 + 0.05,
            RASTER,
        )
    }

    /// Rasterises `world` at `res` metres per cell. Use `inflate` = drone radius + half a
    /// cell diagonal + margin so that straight moves between free centres are collision-free.
    pub fn build(world: &World, inflate: f32, res: f32) -> Self {
        let a = world.arena();
        let nx = (a.size_x / res).floor() as usize;
        let ny = (a.size_y / res).floor() as usize;
        let mut free = vec![true; nx * ny];
        let centre = |i: usize| (i as f32 + 0.5) * res;
        for ix in 0..nx {
            for iy in 0..ny {
                let (x, y) = (centre(ix), centre(iy));
                if x < inflate || y < inflate || a.size_x - x < inflate || a.size_y - y < inflate {
                    free[ix * ny + iy] = false;
                }
            }
        }
        for o in world.obstacles() {
            let (cx, cy) = o.centre();
            let (hx, hy) = o.half_extents();
            // One sin/cos per obstacle, not per raster cell.
            let (sn, cs) = match *o {
                crate::geometry::Obstacle::Box { yaw, .. } => yaw.sin_cos(),
                crate::geometry::Obstacle::Cylinder { .. } => (0.0, 1.0),
            };
            let lo = |c: f32, h: f32| (((c - h - inflate) / res - 0.5).floor().max(0.0)) as usize;
            let hi = |c: f32, h: f32, n: usize| {
                ((((c + h + inflate) / res - 0.5).ceil().max(0.0)) as usize).min(n - 1)
            };
            if cx + hx + inflate < 0.0 || cy + hy + inflate < 0.0 {
                continue;
            }
            for ix in lo(cx, hx)..=hi(cx, hx, nx) {
                for iy in lo(cy, hy)..=hi(cy, hy, ny) {
                    if o.footprint_distance_cs(centre(ix), centre(iy), cs, sn).0 < inflate {
                        free[ix * ny + iy] = false;
                    }
                }
            }
        }
        let mut labels = vec![0u32; nx * ny];
        let mut next = 0u32;
        let mut stack = Vec::new();
        for seed in 0..nx * ny {
            if !free[seed] || labels[seed] != 0 {
                continue;
            }
            next += 1;
            labels[seed] = next;
            stack.push(seed);
            while let Some(c) = stack.pop() {
                let (ix, iy) = (c / ny, c % ny);
                let mut visit = |n: usize| {
                    if free[n] && labels[n] == 0 {
                        labels[n] = next;
                        stack.push(n);
                    }
                };
                if ix > 0 {
                    visit(c - ny);
                }
                if ix + 1 < nx {
                    visit(c + ny);
                }
                if iy > 0 {
                    visit(c - 1);
                }
                if iy + 1 < ny {
                    visit(c + 1);
                }
            }
        }
        Self {
            res,
            nx,
            ny,
            labels,
        }
    }

    /// The component holding the cell of `(x, y)`, or `None` if that cell is blocked.
    pub fn component(&self, x: f32, y: f32) -> Option<u32> {
        if x < 0.0 || y < 0.0 {
            return None;
        }
        let (ix, iy) = ((x / self.res) as usize, (y / self.res) as usize);
        if ix >= self.nx || iy >= self.ny {
            return None;
        }
        Some(self.labels[ix * self.ny + iy]).filter(|&l| l != 0)
    }

    /// Whether a collision-free path joins `(ax, ay)` and `(bx, by)`.
    pub fn connected(&self, a: (f32, f32), b: (f32, f32)) -> bool {
        match (self.component(a.0, a.1), self.component(b.0, b.1)) {
            (Some(x), Some(y)) => x == y,
            _ => false,
        }
    }

    /// A shortest 4-connected path of free cell centres from `a` to `b`, if one exists
    /// (breadth-first search; for tests, baselines and path-length references).
    pub fn path(&self, a: (f32, f32), b: (f32, f32)) -> Option<Vec<(f32, f32)>> {
        if !self.connected(a, b) {
            return None;
        }
        let cell = |p: (f32, f32)| (p.0 / self.res) as usize * self.ny + (p.1 / self.res) as usize;
        let (start, goal) = (cell(a), cell(b));
        let mut prev = vec![u32::MAX; self.labels.len()];
        let mut queue = std::collections::VecDeque::from([start]);
        prev[start] = start as u32;
        while let Some(c) = queue.pop_front() {
            if c == goal {
                break;
            }
            let (ix, iy) = (c / self.ny, c % self.ny);
            let mut nbrs = [usize::MAX; 4];
            if ix > 0 {
                nbrs[0] = c - self.ny;
            }
            if ix + 1 < self.nx {
                nbrs[1] = c + self.ny;
            }
            if iy > 0 {
                nbrs[2] = c - 1;
            }
            if iy + 1 < self.ny {
                nbrs[3] = c + 1;
            }
            for n in nbrs {
                if n != usize::MAX && self.labels[n] != 0 && prev[n] == u32::MAX {
                    prev[n] = c as u32;
                    queue.push_back(n);
                }
            }
        }
        let mut out = Vec::new();
        let mut c = goal;
        loop {
            out.push((
                (c / self.ny) as f32 * self.res + self.res / 2.0,
                (c % self.ny) as f32 * self.res + self.res / 2.0,
            ));
            if c == start {
                break;
            }
            c = prev[c] as usize;
        }
        out.reverse();
        Some(out)
    }

    /// Raster resolution (m).
    pub fn resolution(&self) -> f32 {
        self.res
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Vec3;
    use crate::geometry::{Arena, Obstacle};

    #[test]
    fn a_full_wall_disconnects_and_a_gap_reconnects() {
        let arena = Arena::square(40.0);
        let wall = |half_y: f32, y: f32| Obstacle::Box {
            x: 20.0,
            y,
            half_x: 0.2,
            half_y,
            yaw: 0.0,
            height: 30.0,
        };
        let blocked = World::new(arena, vec![wall(20.0, 20.0)]);
        let fs = FreeSpace::build(&blocked, 0.6, 0.5);
        assert!(!fs.connected((5.0, 20.0), (35.0, 20.0)));
        assert!(fs.connected((5.0, 5.0), (5.0, 35.0)));
        // Two wall pieces leaving a 3 m gap around y = 20.
        let gapped = World::new(arena, vec![wall(9.25, 9.25), wall(9.25, 30.75)]);
        let fs = FreeSpace::build(&gapped, 0.6, 0.5);
        assert!(fs.connected((5.0, 20.0), (35.0, 20.0)));
        let path = fs.path((5.0, 20.0), (35.0, 20.0)).unwrap();
        // Every step of the path clears the walls by the drone radius.
        for w in path.windows(2) {
            for s in 0..=10 {
                let t = s as f32 / 10.0;
                let p = Vec3::new(
                    w[0].0 + (w[1].0 - w[0].0) * t,
                    w[0].1 + (w[1].1 - w[0].1) * t,
                    -10.0,
                );
                assert!(!gapped.sphere_intersects(p, 0.3), "{p:?}");
            }
        }
        // A 1 m gap is too narrow for a 0.3 m drone with margins.
        let narrow = World::new(arena, vec![wall(9.75, 9.75), wall(9.75, 30.25)]);
        assert!(!FreeSpace::build(&narrow, 0.6, 0.5).connected((5.0, 20.0), (35.0, 20.0)));
    }
}
