//! What goes out: setpoints in each vehicle's local frame (never a non-finite one), the
//! outboxes to the links, and the neighbours the shield keeps clear of.

use mavlink::dialects::common::{
    MavFrame, MavMessage, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::autopilot::protocol::mask;
use swarmpilot_sitl::rules::DRONE_RADIUS;
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::Swarm;
use super::member::Member;
use crate::daemon::safety::landing::{self, Landing, LandingRule};
use crate::daemon::safety::{Interventions, Neighbour};
use crate::daemon::vehicle::Phase;

impl Swarm {
    /// Everyone else as the shield sees them (`Vehicle::as_neighbour`).
    pub(super) fn neighbours(&self, i: usize, now: Instant) -> Vec<Neighbour> {
        self.vehicles()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .filter_map(|(_, o)| o.as_neighbour(now, &self.cfg.safety))
            .collect()
    }

    /// On the way out, plans where each drone still flying under the policy lands: where
    /// it is, or after a shielded flight to the nearest column with room
    /// (`safety::landing`), never where another drone comes down. Once per vehicle, from
    /// its fresh position, one after another. Drones already clearing pass a waypoint as
    /// soon as the one after it is in plain sight.
    pub(super) fn guide_landings(&mut self, now: Instant) {
        let s = &self.cfg.safety;
        let rule = LandingRule {
            clearance: s.landing_clearance,
            search: s.landing_search,
            standoff: DRONE_RADIUS + s.obstacle_margin,
        };
        // Where everyone comes down: only needed while someone still wants a plan.
        let mut spots: Vec<Option<Vec3>> = if self.vehicles().any(|v| v.wants_landing_plan()) {
            self.vehicles().map(|v| v.landing_spot()).collect()
        } else {
            Vec::new()
        };
        for i in 0..self.members.len() {
            let v = &self.members[i].vehicle;
            let Some(me) = v.tel.fresh(now, s.telemetry_timeout_s) else {
                continue;
            };
            if v.phase == Phase::Clearing {
                if let [_, after, ..] = v.landing_route()
                    && landing::in_sight(&self.world, &self.shield.fence, me.pos, *after)
                {
                    self.members[i].vehicle.skip_waypoint();
                }
                continue;
            }
            if !(v.cfg.commanded && v.wants_landing_plan()) {
                continue;
            }
            let taken: Vec<Vec3> = spots
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .filter_map(|(_, p)| *p)
                .collect();
            let route = match landing::plan(&self.world, &self.shield.fence, me.pos, &rule, &taken)
            {
                Landing::Here => Vec::new(),
                Landing::Route(r) => r,
                Landing::Nowhere => {
                    tracing::warn!(
                        vehicle = %v.cfg.name,
                        "no column with {} m of room within {} m: it lands where it is",
                        rule.clearance,
                        rule.search
                    );
                    Vec::new()
                }
            };
            tracing::debug!(
                vehicle = %v.cfg.name,
                "landing plan from ({:.1}, {:.1}, alt {:.1}): {}",
                me.pos.x,
                me.pos.y,
                -me.pos.z,
                match route.last() {
                    None => "land where it is".to_string(),
                    Some(p) => format!("clear to ({:.1}, {:.1}) first", p.x, p.y),
                }
            );
            spots[i] = Some(route.last().copied().unwrap_or(me.pos));
            self.members[i].vehicle.set_landing_route(route);
        }
    }

    /// The shielded velocity that takes vehicle `i` toward `target` at the clearing speed,
    /// slowing to a stop at it (speed at most its distance per second); None with stale
    /// telemetry.
    pub(super) fn clearing_velocity(
        &mut self,
        i: usize,
        target: Vec3,
        now: Instant,
    ) -> Option<Vec3> {
        let me = self.members[i]
            .vehicle
            .tel
            .fresh(now, self.cfg.safety.telemetry_timeout_s)?;
        let to = target - me.pos;
        let want = to.normalize_or_zero() * self.cfg.safety.clearing_speed.min(to.length());
        let others = self.neighbours(i, now);
        let mut count = Interventions::default();
        let v = self
            .shield
            .filter(me.pos, me.vel, want, &others, &self.world, &mut count);
        self.members[i].track.interventions.add(&count);
        Some(v)
    }

    /// Queues a setpoint to vehicle `i` in its local frame. Never sends a non-finite value.
    pub(super) fn send_setpoint(&mut self, i: usize, pos: Option<Vec3>, vel: Option<Vec3>) -> bool {
        let (p, v) = (pos.unwrap_or(Vec3::ZERO), vel.unwrap_or(Vec3::ZERO));
        if !(p.is_finite() && v.is_finite()) {
            self.members[i].track.interventions.non_finite += 1;
            return false;
        }
        let bits = if pos.is_some() {
            mask::POSITION_ONLY
        } else {
            mask::VELOCITY_ONLY
        };
        let msg = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: self.t0.elapsed().as_millis() as u32,
            x: p.x,
            y: p.y,
            z: p.z,
            vx: v.x,
            vy: v.y,
            vz: v.z,
            type_mask: PositionTargetTypemask::from_bits_truncate(bits),
            target_system: self.members[i].vehicle.cfg.sysid,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        });
        self.members[i].vehicle.outbox.push(msg);
        true
    }

    /// Hands each vehicle's messages to its link, and tells the link whether the daemon is
    /// in charge of the vehicle (its heartbeat follows).
    pub(super) fn flush_outboxes(&mut self) {
        for Member {
            vehicle: v,
            link: l,
            ..
        } in &mut self.members
        {
            for m in v.outbox.drain(..) {
                match l.tx.try_send(m) {
                    Ok(()) => {}
                    Err(mpsc::error::TrySendError::Full(_)) => {
                        tracing::warn!(vehicle = %v.cfg.name, "link queue full: message dropped");
                    }
                    Err(mpsc::error::TrySendError::Closed(_)) => {
                        tracing::warn!(vehicle = %v.cfg.name, "link ended: message dropped");
                    }
                }
            }
            l.set_in_charge(v.in_charge());
        }
    }
}
