//! What the commanded vehicles fly each tick: the policy batch under its deadline, and
//! each vehicle's setpoint for its intent, shielded when the policy flies it.

use swarmpilot_sitl::Vec3;
use tokio::time::{Duration, Instant};

use super::Swarm;
use crate::daemon::safety::Interventions;
use crate::daemon::vehicle::{Intent, Phase};
use crate::daemon::viz::Level;

impl Swarm {
    /// One policy batch for the commanded drones that fly under it, within the deadline:
    /// their actions (`[commanded][3]`) and the inference time, or none.
    pub(super) async fn infer(&mut self, intents: &[Intent]) -> (Option<Vec<f32>>, f64) {
        if !self.commanded.iter().any(|&i| intents[i] == Intent::Policy) {
            return (None, 0.0);
        }
        let (l, sl) = (self.task.history, self.task.step_obs_len());
        let (mut obs, mut mask) = self.tokens.bufs.take().unwrap_or_default();
        obs.resize(self.worker.batch * l * sl, 0.0);
        mask.resize(self.worker.batch * l, 0.0);
        for (r, &i) in self.commanded.iter().enumerate() {
            self.tokens.history.window(
                i,
                &mut obs[r * l * sl..(r + 1) * l * sl],
                &mut mask[r * l..(r + 1) * l],
            );
        }
        let deadline = Duration::from_secs_f32(self.cfg.safety.policy_timeout_s);
        let Some(rx) = self.worker.submit(obs, mask) else {
            tracing::warn!("policy still busy with an earlier batch: no setpoints this tick");
            return (None, 0.0);
        };
        match tokio::time::timeout(deadline, rx).await {
            Ok(Ok(reply)) => {
                let infer_s = reply.took.as_secs_f64();
                self.stats.infer.push(infer_s);
                self.tokens.bufs = Some((reply.obs, reply.mask));
                match reply.actions {
                    Ok(a) => (Some(a), infer_s),
                    Err(e) => {
                        tracing::error!("policy failed: {e}");
                        (None, infer_s)
                    }
                }
            }
            // Late: its answer is dropped when it comes; nothing stale is flown.
            _ => {
                tracing::warn!(
                    "policy missed its {:.0} ms deadline: no setpoints this tick",
                    deadline.as_secs_f32() * 1e3
                );
                (None, 0.0)
            }
        }
    }

    /// Each commanded vehicle's setpoint for its intent: the velocities sent and the
    /// policy's own before the shield, per vehicle.
    pub(super) fn command(
        &mut self,
        intents: &[Intent],
        actions: Option<&[f32]>,
        now: Instant,
    ) -> (Vec<Option<Vec3>>, Vec<Option<Vec3>>) {
        let n = self.members.len();
        let (mut sent, mut policy) = (vec![None; n], vec![None; n]);
        for m in &mut self.members {
            m.commanding = false;
        }
        for r in 0..self.commanded.len() {
            let i = self.commanded[r];
            match intents[i] {
                Intent::Policy => {
                    let a = actions.map(|a| [a[r * 3], a[r * 3 + 1], a[r * 3 + 2]]);
                    (policy[i], sent[i]) = self.fly_policy(i, a, now);
                }
                Intent::Goto(target) => {
                    if let Some(v) = self.clearing_velocity(i, target, now) {
                        self.members[i].commanding = self.send_setpoint(i, None, Some(v));
                        sent[i] = Some(v);
                    }
                }
                Intent::Hold(p) => {
                    let v = &self.members[i].vehicle;
                    if v.tel
                        .fresh(now, self.cfg.safety.telemetry_timeout_s)
                        .is_none()
                    {
                        self.members[i].track.interventions.telemetry_stale += 1;
                    } else if let Some(local) = v.to_local(p) {
                        self.members[i].commanding = self.send_setpoint(i, Some(local), None);
                    }
                }
                Intent::None => {
                    if self.members[i].vehicle.phase == Phase::Flying {
                        self.members[i].track.interventions.telemetry_stale += 1;
                    }
                }
            }
        }
        (sent, policy)
    }

    /// Vehicle `i` under the policy's `action`: mapped, shielded and sent. Returns the
    /// policy's velocity and the one sent.
    fn fly_policy(
        &mut self,
        i: usize,
        action: Option<[f32; 3]>,
        now: Instant,
    ) -> (Option<Vec3>, Option<Vec3>) {
        let Some(a) = action else {
            self.members[i].track.interventions.policy_stale += 1;
            return (None, None);
        };
        let san = self.task.action_map().map(a);
        let track = &mut self.members[i].track;
        if san.repaired {
            track.interventions.non_finite += 1;
        }
        track.ledger.last_action = san.action;
        let wanted = Some(san.velocity);
        let tmo = self.cfg.safety.telemetry_timeout_s;
        let Some(me) = self.members[i].vehicle.tel.fresh(now, tmo) else {
            self.members[i].track.interventions.telemetry_stale += 1;
            return (wanted, None);
        };
        let others = self.neighbours(i, now);
        let mut count = Interventions::default();
        let v = self.shield.filter(
            me.pos,
            me.vel,
            san.velocity,
            &others,
            &self.world,
            &mut count,
        );
        let track = &mut self.members[i].track;
        track.interventions.add(&count);
        track.policy_shield.add(&count);
        if count.total() > 0 {
            track.shielded += 1;
            let t = self.t();
            self.viz.event(
                t,
                &self.members[i].vehicle.cfg.name.clone(),
                Level::Debug,
                &format!("shield: {}", count.names()),
            );
        }
        if !self.send_setpoint(i, None, Some(v)) {
            return (wanted, None);
        }
        self.members[i].commanding = true;
        self.members[i].track.policy_setpoints += 1;
        (wanted, Some(v))
    }
}
