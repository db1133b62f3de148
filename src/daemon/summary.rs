//! The run summary printed at exit: per drone, what it achieved and what the daemon did.

use serde::Serialize;
use swarmpilot_sitl::autopilot::wire::LinkStats;
use swarmpilot_sitl::task::RewardTerms;

use super::safety::Interventions;
use super::vehicle::command::CommandStats;

/// The share of a drone's policy setpoints the safety layer changed, in all and by rule
/// (a setpoint may be changed by several): where it is high, the shield did the flying.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct ShieldRates {
    /// Changed by any rule.
    pub changed: f32,
    /// Cut by a speed limit.
    pub speed_clamp: f32,
    /// Bent by the geofence or its altitude band.
    pub geofence: f32,
    /// Bent away from another drone.
    pub separation: f32,
    /// Bent away from an obstacle.
    pub obstacle: f32,
}

impl ShieldRates {
    /// Rates of `count` (the policy setpoints' interventions) and `changed` over `sent`.
    pub fn of(count: &Interventions, changed: u32, sent: u32) -> Self {
        let r = |n: u32| {
            if sent == 0 {
                0.0
            } else {
                n as f32 / sent as f32
            }
        };
        Self {
            changed: r(changed),
            speed_clamp: r(count.speed_clamp),
            geofence: r(count.geofence),
            separation: r(count.separation),
            obstacle: r(count.obstacle),
        }
    }
}

/// The altitudes (m above the shared frame's origin) a drone flew at under the policy.
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct AltitudeRange {
    /// Lowest.
    pub min: f32,
    /// Mean over the policy's ticks.
    pub mean: f32,
    /// Highest.
    pub max: f32,
}

/// One drone's run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DroneSummary {
    /// The vehicle's name (`[[vehicle]] name`, or `uav<sysid>`).
    pub name: String,
    /// System id.
    pub sysid: u8,
    /// Where its state machine ended.
    pub final_phase: String,
    /// Why, for quarantined and aborted vehicles.
    pub reason: Option<String>,
    /// It reached its goal.
    pub reached_goal: bool,
    /// From the start of policy flight to the goal (s).
    pub time_to_goal_s: Option<f32>,
    /// Distance flown under the policy (m).
    pub path_length_m: f32,
    /// Straight line from where the policy took over to the goal (m).
    pub straight_line_m: Option<f32>,
    /// The altitudes it flew at under the policy.
    pub policy_altitude_m: Option<AltitudeRange>,
    /// The altitude the policy could climb it to (`daemon.cruise_headroom`), where finite.
    pub cruise_ceiling_m: Option<f32>,
    /// Closest approach to another airborne drone, centre to centre (m).
    pub min_separation_m: Option<f32>,
    /// Closest approach to an obstacle surface (m).
    pub min_clearance_m: Option<f32>,
    /// Contacts with obstacles or drones (by the map and telemetry).
    pub contacts: u32,
    /// Of which with obstacles or the arena bounds.
    pub contacts_obstacle: u32,
    /// Of which with other drones.
    pub contacts_drone: u32,
    /// The task contract's reward terms summed over the policy flight, in buffer order
    /// (progress, goal, collision, free_space, time), as the simulator would have paid them.
    pub reward_terms: [f32; RewardTerms::COUNT],
    /// Their sum: the paper's episode return.
    pub episode_return: f32,
    /// Safety-layer interventions.
    pub interventions: Interventions,
    /// Velocity setpoints sent under the policy.
    pub policy_setpoints: u32,
    /// How often the safety layer changed them.
    pub shield: ShieldRates,
    /// Link recoveries.
    pub recoveries: u32,
    /// Commands sent, acknowledged, refused and unanswered.
    pub commands: CommandStats,
    /// The companion-loss failsafe parameters set on it and verified (`NAME = value`).
    pub failsafe: Vec<String>,
    /// The failsafe's timeouts read back (`NAME = value`, or `NAME: no answer`).
    pub failsafe_read: Vec<String>,
    /// After how long it acts when the daemon goes silent (s), as it said.
    pub failsafe_reaction_s: Option<f32>,
    /// The link's counters.
    pub link: LinkStats,
}

/// Latency percentiles (ms).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Latency {
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Maximum.
    pub max_ms: f64,
}

impl Latency {
    /// Percentiles of `samples` (seconds).
    pub fn of(samples: &[f64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        let mut s = samples.to_vec();
        s.sort_by(f64::total_cmp);
        // Nearest rank: the smallest sample with at least p of the samples at or below it.
        let q = |p: f64| s[((s.len() as f64 * p).ceil() as usize).clamp(1, s.len()) - 1] * 1e3;
        Self {
            p50_ms: q(0.5),
            p99_ms: q(0.99),
            max_ms: q(1.0),
        }
    }
}

/// The whole run.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    /// The model flown.
    pub model: String,
    /// Wall-clock duration (s).
    pub duration_s: f32,
    /// Control ticks.
    pub ticks: u64,
    /// Tick processing (telemetry snapshot to last setpoint out) without inference.
    pub tick_latency_excl_inference: Latency,
    /// The same including inference.
    pub tick_latency_incl_inference: Latency,
    /// Inference time per batch.
    pub inference: Latency,
    /// Peak resident memory of the process (MB; Linux VmHWM), if known.
    pub peak_rss_mb: Option<f64>,
    /// Per drone.
    pub drones: Vec<DroneSummary>,
}

/// The process's peak resident set (VmHWM) in MB, on Linux.
pub fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

impl RunSummary {
    /// Drones that reached their goal.
    pub fn reached(&self) -> usize {
        self.drones.iter().filter(|d| d.reached_goal).count()
    }

    /// A table for the terminal.
    pub fn render(&self) -> String {
        let mut s = format!(
            "run summary: model {}, {:.1} s, {} ticks; tick p99 {:.2} ms excl. inference, {:.2} ms incl.; inference p50 {:.2} ms\n",
            self.model,
            self.duration_s,
            self.ticks,
            self.tick_latency_excl_inference.p99_ms,
            self.tick_latency_incl_inference.p99_ms,
            self.inference.p50_ms
        );
        s += &format!(
            "{:<8} {:>5} {:<12} {:>5} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>6}\n",
            "drone",
            "sysid",
            "ended",
            "goal",
            "time s",
            "path m",
            "line m",
            "min sep",
            "min clr",
            "interv",
            "shield%",
            "bad rx"
        );
        let opt = |v: Option<f32>| v.map_or("-".to_string(), |x| format!("{x:.1}"));
        for d in &self.drones {
            let bad = d.link.bad_crc
                + d.link.truncated
                + d.link.undecodable
                + d.link.unknown_id
                + d.link.bad_flags;
            s += &format!(
                "{:<8} {:>5} {:<12} {:>5} {:>8} {:>8.1} {:>8} {:>8} {:>8} {:>8} {:>7.0} {:>6}\n",
                d.name,
                d.sysid,
                d.final_phase,
                if d.reached_goal { "yes" } else { "no" },
                opt(d.time_to_goal_s),
                d.path_length_m,
                opt(d.straight_line_m),
                opt(d.min_separation_m),
                opt(d.min_clearance_m),
                d.interventions.total(),
                d.shield.changed * 100.0,
                bad
            );
            if let Some(r) = &d.reason {
                s += &format!("         {}: {r}\n", d.name);
            }
        }
        let shielded: Vec<&str> = self
            .drones
            .iter()
            .filter(|d| d.shield.changed > 0.5)
            .map(|d| d.name.as_str())
            .collect();
        if !shielded.is_empty() {
            s += &format!(
                "the safety layer changed over half the policy's setpoints of {}: it, not the policy, did the flying\n",
                shielded.join(", ")
            );
        }
        s += &format!(
            "{} of {} drones reached their goal\n",
            self.reached(),
            self.drones.len()
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles() {
        let v: Vec<f64> = (1..=100).map(|i| f64::from(i) * 1e-3).collect();
        let l = Latency::of(&v);
        assert!(
            (l.p50_ms - 50.0).abs() <= 1.0 && (l.p99_ms - 99.0).abs() <= 1.0 && l.max_ms == 100.0
        );
        assert_eq!(Latency::of(&[]).p99_ms, 0.0);
    }

    #[test]
    fn shield_rates_are_shares_of_the_policy_setpoints() {
        let count = Interventions {
            speed_clamp: 30,
            geofence: 10,
            ..Interventions::default()
        };
        let r = ShieldRates::of(&count, 35, 40);
        assert_eq!((r.changed, r.speed_clamp, r.geofence), (0.875, 0.75, 0.25));
        assert_eq!(ShieldRates::of(&count, 0, 0).changed, 0.0, "nothing sent");
    }
}
