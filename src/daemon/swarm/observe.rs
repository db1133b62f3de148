//! Telemetry to observations: each drone's view, range scan, contacts and reward terms,
//! pushed into the policy's history; and the per-flight tracks the summary reports.

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::rules::{DRONE_RADIUS, nearest_share};
use swarmpilot_sitl::task::DroneView;
use tokio::time::Instant;

use super::Swarm;
use crate::daemon::vehicle::Phase;

impl Swarm {
    /// Telemetry to observations: views, ranges, rewards, the history push.
    pub(super) fn observe(&mut self, now: Instant) {
        let mut views = self.views(now);
        self.scan(now, &views);
        self.pay(&mut views);
        self.tokens
            .encoder
            .encode_all(&views, &self.tokens.ranges, &mut self.tokens.obs);
        self.tokens.history.push(&self.tokens.obs);
        self.update_tracks(&views);
    }

    /// Every vehicle as the encoder reads it (a default view without a position fix).
    fn views(&self, now: Instant) -> Vec<DroneView> {
        let tmo = self.cfg.safety.telemetry_timeout_s;
        let m = self.task.action_map();
        let mut views = vec![DroneView::default(); self.members.len()];
        for (view, member) in views.iter_mut().zip(&self.members) {
            let v = &member.vehicle;
            let Some(s) = v.tel.global else { continue };
            let ledger = &member.track.ledger;
            let last_action = if v.cfg.commanded {
                ledger.last_action
            } else {
                // Observed drones: their action, estimated from their velocity.
                [
                    (s.vel.x / m.max_speed_h).clamp(-1.0, 1.0),
                    (s.vel.y / m.max_speed_h).clamp(-1.0, 1.0),
                    (s.vel.z / m.max_speed_v).clamp(-1.0, 1.0),
                ]
            };
            *view = DroneView {
                pos: s.pos,
                vel: if v.tel.fresh(now, tmo).is_some() {
                    s.vel
                } else {
                    Vec3::ZERO
                },
                goal: v.cfg.goal,
                last_action,
                last_reward: ledger.last_reward,
                arrived: v.arrived_at.is_some(),
                visible: v.tel.airborne(),
            };
        }
        views
    }

    /// Each drone's range rays on the map and the geofence, fused with its own sensor where
    /// it has one.
    fn scan(&mut self, now: Instant, views: &[DroneView]) {
        let k = self.task.sensor.rays();
        for (i, m) in self.members.iter().enumerate() {
            let r = &mut self.tokens.ranges[i * k..(i + 1) * k];
            self.world.scan(&self.task.sensor, views[i].pos, r);
            self.shield.scan_fence(&self.task.sensor, views[i].pos, r);
            if let Some(o) = &m.vehicle.tel.obstacles {
                o.fuse(
                    now,
                    m.vehicle.tel.heading_deg,
                    r,
                    self.task.sensor.max_range(),
                );
            }
        }
    }

    /// Rewards of the step that just ended, for the drones the policy flies, into their
    /// ledgers and into `views` (what their neighbours read).
    fn pay(&mut self, views: &mut [DroneView]) {
        let k = self.task.sensor.rays();
        let w = self.task.reward;
        let max_range = self.task.sensor.max_range();
        for i in 0..self.members.len() {
            let m = &mut self.members[i];
            let flying = m.vehicle.phase == Phase::Flying;
            if flying && !m.was_flying {
                // A new flight is a new episode for the policy.
                self.tokens.history.reset_agent(i);
                m.track.ledger.restart();
                views[i].last_action = [0.0; 3];
                views[i].last_reward = 0.0;
                m.track.start = Some(views[i].pos);
            }
            // The step that reached the goal ends the flight; it is still paid (the bonus).
            let just_arrived = m.was_flying && !flying && m.vehicle.arrived_at.is_some();
            m.was_flying = flying;
            let ledger = &mut m.track.ledger;
            if !flying && !just_arrived {
                // As in training: a drone done flying earns nothing and acts no more, and
                // its neighbours read that (its arrival step's reward was shown once); an
                // observed drone's action stays its velocity.
                if m.vehicle.cfg.commanded {
                    ledger.idle();
                    views[i].last_action = [0.0; 3];
                }
                ledger.last_reward = 0.0;
                views[i].last_reward = 0.0;
                continue;
            }
            let p = views[i].pos;
            let dist = p.distance(views[i].goal);
            let obstacle = self.world.obstacle_contact(p, DRONE_RADIUS).is_some()
                || !self.world.in_bounds(p, DRONE_RADIUS);
            let drone = views
                .iter()
                .enumerate()
                .any(|(j, o)| j != i && o.visible && o.pos.distance(p) < 2.0 * DRONE_RADIUS);
            let new = ledger.touch(obstacle, drone);
            let free = nearest_share(&self.tokens.ranges[i * k..(i + 1) * k], max_range);
            ledger.pay(&w, dist, dist < self.task.goal_radius, new, free);
            views[i].last_reward = ledger.last_reward;
        }
    }

    /// Tracks: path, separation, clearance.
    fn update_tracks(&mut self, views: &[DroneView]) {
        for (i, m) in self.members.iter_mut().enumerate() {
            let (v, t) = (&m.vehicle, &mut m.track);
            (t.separation_now, t.clearance_now) = (None, None);
            if !v.tel.airborne() {
                continue;
            }
            let Some(s) = v.tel.global else { continue };
            if v.phase == Phase::Flying
                && let Some(last) = t.last
            {
                t.path += last.distance(s.pos);
            }
            if v.phase == Phase::Flying {
                t.fly_at(-s.pos.z);
            }
            t.last = Some(s.pos);
            // Clearances beyond 10 m are not interesting, and the search grows with the radius.
            let clear = self.world.clearance_fast(s.pos, 10.0);
            t.min_clear = Some(t.min_clear.map_or(clear, |m| m.min(clear)));
            t.clearance_now = Some(clear);
            // A vehicle without a fix has the default view, not visible.
            for (j, o) in views.iter().enumerate() {
                if j != i && o.visible {
                    let d = o.pos.distance(s.pos);
                    t.min_sep = Some(t.min_sep.map_or(d, |m| m.min(d)));
                    t.separation_now = Some(t.separation_now.map_or(d, |m| m.min(d)));
                }
            }
        }
    }
}
