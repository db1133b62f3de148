//! What is shown and summarised: state transitions and drones to Rerun, the caller's
//! requests and view of the run, the stop rule, and the run summary.

use std::sync::atomic::Ordering;

use swarmpilot_sitl::Vec3;
use tokio::time::{Duration, Instant};

use super::member::Member;
use super::{Bound, Control, Swarm};
use crate::daemon::config::OnArrival;
use crate::daemon::summary::{DroneSummary, Latency, RunSummary, ShieldRates};
use crate::daemon::vehicle::{CLEARING_TIMEOUT, Phase};
use crate::daemon::viz::{Level, VizDrone};

/// How long a stop waits for acknowledgements before exiting anyway.
const STOP_GRACE: Duration = Duration::from_secs(5);
/// How long a finished mission waits for vehicles to land.
const LAND_GRACE: Duration = Duration::from_secs(60);

impl Swarm {
    /// What the caller asked before this tick (a stop, a policy stall), the links' local
    /// addresses told back.
    pub(super) fn heed(&mut self, control: &Control, bound: &Bound) {
        if let Ok(mut a) = bound.addrs.lock() {
            *a = self
                .members
                .iter()
                .map(|m| *m.link.local.borrow())
                .collect();
        }
        if control.stop.load(Ordering::Relaxed) {
            self.begin_stop("stop requested");
        }
        self.worker
            .set_stall_ms(control.stall_policy_ms.load(Ordering::Relaxed));
    }

    /// Each vehicle's phase and whether it was commanded this tick, for the caller.
    pub(super) fn publish(&self, bound: &Bound) {
        if let Ok(mut p) = bound.phases.lock() {
            *p = self
                .vehicles()
                .map(|v| v.phase.name().to_string())
                .collect();
        }
        if let Ok(mut c) = bound.commanding.lock() {
            *c = self.members.iter().map(|m| m.commanding).collect();
        }
    }

    pub(super) fn report_transitions(&mut self) {
        let t = self.t();
        for v in self.members.iter_mut().map(|m| &mut m.vehicle) {
            for tr in v.transitions.drain(..) {
                let level = match tr.to {
                    "quarantined" | "aborted" => Level::Error,
                    "link lost" => Level::Warn,
                    _ => Level::Info,
                };
                self.viz.event(
                    t,
                    &v.cfg.name,
                    level,
                    &format!("{} -> {}: {}", tr.from, tr.to, tr.why),
                );
            }
        }
    }

    /// Draws this tick: `sent` the setpoints that went out, `policy` the policy's own
    /// velocities before the shield.
    pub(super) fn draw(&mut self, sent: &[Option<Vec3>], policy: &[Option<Vec3>]) {
        let k = self.task.sensor.rays();
        let t = self.t();
        let drones: Vec<VizDrone<'_>> = self
            .members
            .iter()
            .enumerate()
            .map(
                |(
                    i,
                    Member {
                        vehicle: v, track, ..
                    },
                )| VizDrone {
                    name: &v.cfg.name,
                    pos: v.tel.global.map(|s| s.pos),
                    vel: v.tel.global.map(|s| s.vel),
                    setpoint: sent[i],
                    action: policy[i],
                    phase: v.phase.name(),
                    flying: v.phase == Phase::Flying,
                    ranges: &self.tokens.ranges[i * k..(i + 1) * k],
                    interventions: track.interventions,
                    goal_distance: v.goal_distance(),
                    separation: track.separation_now,
                    clearance: track.clearance_now,
                },
            )
            .collect();
        self.viz.tick(t, &drones, &self.task.sensor);
        if self.stats.ticks.is_multiple_of(5) {
            let flying = self.vehicles().filter(|v| v.phase == Phase::Flying).count();
            self.viz.metric(t, "flying", flying as f64);
            let arrived = self.vehicles().filter(|v| v.arrived_at.is_some()).count();
            self.viz.metric(t, "arrived", arrived as f64);
        }
    }

    pub(super) fn done(&self) -> bool {
        let now = Instant::now();
        let mine = || self.commanded.iter().map(|&i| &self.members[i].vehicle);
        if let Some(at) = self.stage.stop_at {
            // Stop: exit once every hold/land request is answered (or the grace is over).
            let settled = mine().all(|v| {
                !v.cmd.busy()
                    && matches!(
                        v.phase,
                        Phase::Landing
                            | Phase::Landed
                            | Phase::Quarantined(_)
                            | Phase::Aborted(_)
                            | Phase::LinkLost
                            | Phase::Connecting
                    )
            });
            // A drone clearing to a landing spot is given its time, and the grace for its
            // hold and land requests starts when it is clear: cut off earlier, it would come
            // down on the autopilot's own failsafe where it is too tight, or hover.
            let since = self.stage.last_clearing.map_or(at, |c| c.max(at));
            return settled
                || now.saturating_duration_since(since) > STOP_GRACE
                || now.saturating_duration_since(at) > STOP_GRACE * 2 + CLEARING_TIMEOUT;
        }
        if let Some(at) = self.stage.mission_end
            && now.saturating_duration_since(at) > LAND_GRACE
        {
            return true;
        }
        if self.cfg.daemon.on_arrival == OnArrival::Hold {
            return false;
        }
        !self.commanded.is_empty() && mine().all(|v| v.phase.is_final())
    }

    pub(super) fn summary(&self) -> RunSummary {
        let drones = self
            .members
            .iter()
            .map(
                |Member {
                     vehicle: v,
                     track: t,
                     link: l,
                     ..
                 }| DroneSummary {
                    name: v.cfg.name.clone(),
                    sysid: v.cfg.sysid,
                    final_phase: v.phase.name().into(),
                    reason: match &v.phase {
                        Phase::Quarantined(r) | Phase::Aborted(r) => Some(r.clone()),
                        _ => None,
                    },
                    reached_goal: v.arrived_at.is_some(),
                    time_to_goal_s: v
                        .arrived_at
                        .zip(v.flight_start)
                        .map(|(a, s)| a.saturating_duration_since(s).as_secs_f32()),
                    path_length_m: t.path,
                    straight_line_m: t.start.map(|s| s.distance(v.cfg.goal)),
                    policy_altitude_m: t.altitudes(),
                    cruise_ceiling_m: Some(v.cfg.cruise_ceiling).filter(|c| c.is_finite()),
                    min_separation_m: t.min_sep,
                    min_clearance_m: t.min_clear,
                    contacts: t.ledger.acc.collisions_obstacle + t.ledger.acc.collisions_drone,
                    contacts_obstacle: t.ledger.acc.collisions_obstacle,
                    contacts_drone: t.ledger.acc.collisions_drone,
                    reward_terms: t.ledger.acc.terms.to_array(),
                    episode_return: t.ledger.acc.terms.to_array().iter().sum(),
                    interventions: t.interventions,
                    policy_setpoints: t.policy_setpoints,
                    shield: ShieldRates::of(&t.policy_shield, t.shielded, t.policy_setpoints),
                    recoveries: v.recoveries,
                    commands: v.cmd.stats,
                    failsafe: v
                        .failsafe
                        .as_ref()
                        .map_or_else(Vec::new, |f| f.verified.clone()),
                    failsafe_read: v
                        .failsafe
                        .as_ref()
                        .map_or_else(Vec::new, |f| f.read.clone()),
                    failsafe_reaction_s: v.failsafe.as_ref().and_then(|f| f.reaction_s),
                    link: l.stats.lock().map(|s| *s).unwrap_or_default(),
                },
            )
            .collect();
        RunSummary {
            model: self.worker.model.clone(),
            duration_s: self.t0.elapsed().as_secs_f32(),
            ticks: self.stats.ticks,
            tick_latency_excl_inference: Latency::of(&self.stats.lat_excl),
            tick_latency_incl_inference: Latency::of(&self.stats.lat_incl),
            inference: Latency::of(&self.stats.infer),
            peak_rss_mb: crate::daemon::summary::peak_rss_mb(),
            drones,
        }
    }
}
