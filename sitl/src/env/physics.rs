//! The physics substeps of one policy step: vehicle dynamics, then contacts with
//! obstacles, the arena boundary and other drones.

use super::{Status, SwarmEnv};
use crate::Vec3;
use crate::geometry::Arena;

impl SwarmEnv {
    /// Integrates the substeps: vehicle dynamics, then contacts with obstacles, the arena
    /// boundary and other drones, resolved by pushing apart and removing approach speed.
    pub(super) fn physics(&mut self) {
        let dt = self.task.physics_dt();
        self.touched_obstacle.fill(false);
        self.touched_drone.fill(false);
        let max_move = self.max_move();
        self.find_pairs(2.0 * max_move);
        let arena = *self.world.arena();
        self.mark_free_balls(max_move);
        for _ in 0..self.task.substeps {
            self.move_and_touch(dt, &arena);
            self.separate_pairs();
        }
    }

    /// No drone moves farther than this in one policy step: its controller caps the
    /// speed, and 1.5x covers transients and gusts.
    fn max_move(&self) -> f32 {
        1.5 * self.task.policy_dt
            * self
                .drones
                .iter()
                .map(|d| {
                    d.vehicle
                        .params
                        .max_speed_h
                        .hypot(d.vehicle.params.max_speed_v)
                })
                .fold(self.task.max_speed_h.hypot(self.task.max_speed_v), f32::max)
    }

    /// Keeps the pairs that could touch within this policy step (closer than their contact
    /// distance plus `reach`; the rest cannot close the gap), noting every separation.
    fn find_pairs(&mut self, reach: f32) {
        let n = self.drones.len();
        self.pairs.clear();
        for i in 0..n {
            if self.drones[i].status == Status::Crashed {
                continue;
            }
            for j in i + 1..n {
                if self.drones[j].status == Status::Crashed {
                    continue;
                }
                let (a, b) = (&self.drones[i], &self.drones[j]);
                let dist = a.vehicle.pos.distance(b.vehicle.pos);
                let contact = a.vehicle.params.radius + b.vehicle.params.radius;
                self.drones[i].ledger.acc.min_separation =
                    self.drones[i].ledger.acc.min_separation.min(dist);
                self.drones[j].ledger.acc.min_separation =
                    self.drones[j].ledger.acc.min_separation.min(dist);
                if dist < contact + reach {
                    self.pairs.push((i as u32, j as u32));
                }
            }
        }
    }

    /// An obstacle-free ball around each drone lets substeps skip the contact test until
    /// the drone leaves it (so the skip is exact whatever `max_move` is; it only sizes
    /// the clearance query).
    fn mark_free_balls(&mut self, max_move: f32) {
        for (d, s) in self.drones.iter().zip(&mut self.step_start) {
            let p = d.vehicle.pos;
            *s = (
                p,
                self.world
                    .clearance_fast(p, d.vehicle.params.radius + max_move)
                    - d.vehicle.params.radius,
            );
        }
    }

    /// One substep of every drone still in the episode: dynamics, then pushed out of
    /// obstacles and back inside the arena.
    fn move_and_touch(&mut self, dt: f32, arena: &Arena) {
        for (i, d) in self.drones.iter_mut().enumerate() {
            if d.status == Status::Crashed {
                continue;
            }
            let before = d.vehicle.pos;
            d.vehicle.step(dt, &mut self.rng);
            let r = d.vehicle.params.radius;
            let (origin, free) = self.step_start[i];
            // A drone that started the step touching something (free <= 0) is always
            // tested.
            if free > 0.0 && d.vehicle.pos.distance_squared(origin) < free * free {
                // Still inside the obstacle-free ball: no contact possible.
            } else if let Some((_, prox)) = self.world.obstacle_contact(d.vehicle.pos, r) {
                d.vehicle.push_out(prox.normal, r - prox.distance);
                self.touched_obstacle[i] = true;
            }
            let (inside, normal) = arena.inner_distance(d.vehicle.pos);
            if inside < r {
                d.vehicle.push_out(normal, r - inside);
                self.touched_obstacle[i] = true;
            }
            if d.status == Status::Flying {
                d.ledger.acc.path_length += d.vehicle.pos.distance(before);
            }
        }
    }

    /// Pushes apart the kept pairs that touch, noting every separation.
    fn separate_pairs(&mut self) {
        for &(i, j) in &self.pairs {
            let (i, j) = (i as usize, j as usize);
            let (lo, hi) = self.drones.split_at_mut(j);
            let (a, b) = (&mut lo[i], &mut hi[0]);
            let delta = b.vehicle.pos - a.vehicle.pos;
            let dist = delta.length();
            a.ledger.acc.min_separation = a.ledger.acc.min_separation.min(dist);
            b.ledger.acc.min_separation = b.ledger.acc.min_separation.min(dist);
            let contact = a.vehicle.params.radius + b.vehicle.params.radius;
            if dist < contact {
                let normal = if dist > 1e-6 { delta / dist } else { Vec3::X };
                let depth = (contact - dist) / 2.0;
                a.vehicle.push_out(-normal, depth);
                b.vehicle.push_out(normal, depth);
                self.touched_drone[i] = true;
                self.touched_drone[j] = true;
            }
        }
    }
}
