//! The obstacle layouts on the arena's 5 m cells: forest (trees), urban (buildings on a
//! street grid) and cluttered (walls with gaps, then trees and yawed boxes).

use rand::Rng;
use rand::seq::SliceRandom;

use super::{CELL, Travel};
use crate::geometry::Obstacle;
use crate::rng::SimRng;

/// The arena's 5 m cells, `nx` by `ny`.
pub(super) struct Layout {
    pub(super) nx: usize,
    pub(super) ny: usize,
}

impl Layout {
    fn centre(&self, ix: usize, iy: usize) -> (f32, f32) {
        ((ix as f32 + 0.5) * CELL, (iy as f32 + 0.5) * CELL)
    }

    pub(super) fn is_spawn_row(&self, travel: Travel, ix: usize, iy: usize) -> bool {
        let (i, n) = if travel.axis == 0 {
            (ix, self.nx)
        } else {
            (iy, self.ny)
        };
        i == 0 || i + 1 == n
    }

    pub(super) fn is_street(&self, ix: usize, iy: usize) -> bool {
        let street = |i: usize, n: usize| i.is_multiple_of(5) || i + 1 == n;
        street(ix, self.nx) || street(iy, self.ny)
    }
}

fn pick(r: &mut SimRng, mut cells: Vec<(usize, usize)>, n: usize) -> Vec<(usize, usize)> {
    cells.shuffle(r);
    cells.truncate(n);
    // Emit in cell order so the obstacle list reads like a map, whatever the draw order.
    cells.sort_unstable();
    cells
}

fn cylinder_in(r: &mut SimRng, (cx, cy): (f32, f32)) -> Obstacle {
    let radius = r.random_range(0.4..1.4);
    let slack = CELL / 2.0 - radius - 0.25;
    Obstacle::Cylinder {
        x: cx + r.random_range(-slack..=slack),
        y: cy + r.random_range(-slack..=slack),
        radius,
        height: r.random_range(10.0..30.0),
    }
}

/// Scene-I: one tree per chosen cell, jittered inside it.
pub(super) fn forest(
    r: &mut SimRng,
    l: &Layout,
    available: Vec<(usize, usize)>,
    n: usize,
) -> Vec<Obstacle> {
    pick(r, available, n)
        .into_iter()
        .map(|(ix, iy)| cylinder_in(r, l.centre(ix, iy)))
        .collect()
}

/// Scene-II: a building per chosen block cell; every fifth row and column is a street.
/// Heights vary widely, so some buildings can be overflown within the flight band.
pub(super) fn urban(
    r: &mut SimRng,
    l: &Layout,
    available: Vec<(usize, usize)>,
    n: usize,
) -> Vec<Obstacle> {
    pick(r, available, n)
        .into_iter()
        .map(|(ix, iy)| {
            let (cx, cy) = l.centre(ix, iy);
            let (hx, hy) = (r.random_range(1.6..2.4), r.random_range(1.6..2.4));
            let (jx, jy) = (CELL / 2.0 - hx - 0.05, CELL / 2.0 - hy - 0.05);
            Obstacle::Box {
                x: cx + r.random_range(-jx..=jx),
                y: cy + r.random_range(-jy..=jy),
                half_x: hx,
                half_y: hy,
                yaw: 0.0,
                height: r.random_range(6.0..45.0),
            }
        })
        .collect()
}

/// Scene-III: walls across the direction of travel, each with one narrow gap, built of
/// one segment per cell; then a mix of trees and yawed boxes in other cells.
pub(super) fn cluttered(
    r: &mut SimRng,
    l: &Layout,
    travel: Travel,
    available: Vec<(usize, usize)>,
    n: usize,
) -> Vec<Obstacle> {
    let mut free: std::collections::BTreeSet<(usize, usize)> = available.into_iter().collect();
    let mut out = Vec::with_capacity(n);
    walls(r, l, travel, &mut free, n, &mut out);
    let used_cells = out
        .iter()
        .map(|o| {
            let (x, y) = o.centre();
            ((x / CELL) as usize, (y / CELL) as usize)
        })
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    let rest = pick(r, free.into_iter().collect(), n.saturating_sub(used_cells));
    for (ix, iy) in rest {
        out.push(clutter_in(r, l.centre(ix, iy)));
    }
    out
}

/// The cluttered scene's walls, about a third of its `n` obstacle cells, taken from
/// `free`: rows across the travel, each a box per cell and one cell split by the gap.
fn walls(
    r: &mut SimRng,
    l: &Layout,
    travel: Travel,
    free: &mut std::collections::BTreeSet<(usize, usize)>,
    n: usize,
    out: &mut Vec<Obstacle>,
) {
    // Walls take about a third of the obstacle cells.
    let mut wall_budget = n / 3;
    let (n_along, n_across) = if travel.axis == 0 {
        (l.nx, l.ny)
    } else {
        (l.ny, l.nx)
    };
    let mut tries = 0;
    while wall_budget >= 3 && tries < 32 {
        tries += 1;
        let row = r.random_range(1..n_along - 1);
        let len = r.random_range(3..=10usize.min(n_across)).min(wall_budget);
        let start = r.random_range(0..=n_across - len);
        let cells: Vec<(usize, usize)> = (start..start + len)
            .map(|j| if travel.axis == 0 { (row, j) } else { (j, row) })
            .collect();
        if !cells.iter().all(|c| free.contains(c)) {
            continue;
        }
        // The gap lies inside one interior segment (or the only one).
        let gap_cell = if len > 2 {
            r.random_range(1..len - 1)
        } else {
            0
        };
        let gap_width = r.random_range(2.2..3.0);
        let gap_centre = r.random_range(gap_width / 2.0..CELL - gap_width / 2.0);
        let height = r.random_range(20.0..30.0);
        for (k, &(ix, iy)) in cells.iter().enumerate() {
            free.remove(&(ix, iy));
            let (cx, cy) = l.centre(ix, iy);
            // Segment extent along the wall, in cell-local coordinates [0, CELL].
            let pieces: Vec<(f32, f32)> = if k == gap_cell {
                vec![
                    (0.0, gap_centre - gap_width / 2.0),
                    (gap_centre + gap_width / 2.0, CELL),
                ]
            } else {
                vec![(0.0, CELL)]
            };
            for (a, b) in pieces {
                if b - a < 0.1 {
                    continue;
                }
                let mid = a + (b - a) / 2.0 - CELL / 2.0;
                let (x, y, half_x, half_y) = if travel.axis == 0 {
                    (cx, cy + mid, 0.2, (b - a) / 2.0)
                } else {
                    (cx + mid, cy, (b - a) / 2.0, 0.2)
                };
                out.push(Obstacle::Box {
                    x,
                    y,
                    half_x,
                    half_y,
                    yaw: 0.0,
                    height,
                });
            }
        }
        wall_budget -= len;
    }
}

/// A tree or a yawed box in the cell centred at `c`, with room to spare inside it.
fn clutter_in(r: &mut SimRng, c: (f32, f32)) -> Obstacle {
    if r.random_bool(0.5) {
        cylinder_in(r, c)
    } else {
        let (hx, hy): (f32, f32) = (r.random_range(0.8..2.0), r.random_range(0.4..1.2));
        let slack = CELL / 2.0 - (hx * hx + hy * hy).sqrt() - 0.1;
        let slack = slack.max(0.0);
        Obstacle::Box {
            x: c.0 + r.random_range(-slack..=slack),
            y: c.1 + r.random_range(-slack..=slack),
            half_x: hx,
            half_y: hy,
            yaw: r.random_range(-std::f32::consts::PI..std::f32::consts::PI),
            height: r.random_range(6.0..40.0),
        }
    }
}
