//! Each `[[vehicle]]` placed in the shared frame: its endpoint and ids checked against the
//! ones before it, its goal resolved and kept inside the map and the fence.

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::{Arena, World};
use swarmpilot_sitl::rules::DRONE_RADIUS;
use swarmpilot_sitl::scene::Scene;

use super::checks::{self, Problems};
use super::{
    ControlMode, FailsafePlan, FileConfig, GoalSpec, SafetyConfig, VehicleConfig, VehicleSection,
};
use crate::daemon::endpoint::Endpoint;
use crate::daemon::frame::GeoFrame;
use crate::daemon::safety::Fence;

/// Where the vehicles are placed: the frame their goals resolve in and what bounds them.
pub(super) struct Placement<'a> {
    pub(super) corner: Vec3,
    pub(super) frame: &'a GeoFrame,
    pub(super) map: Option<&'a Scene>,
    /// The map's obstacles, built once for every goal's check.
    pub(super) world: Option<&'a World>,
    /// The fence's polygon is refused: goals are not checked against it, or each would
    /// be blamed for the fence's fault.
    pub(super) fence_refused: bool,
    pub(super) safety: &'a SafetyConfig,
    /// Drones land where they arrive (`daemon.on_arrival = "land"`), straight down.
    pub(super) lands_at_goal: bool,
    pub(super) arena: &'a Arena,
    pub(super) signing: Option<[u8; 32]>,
}

impl Placement<'_> {
    /// Refuses a take-off altitude at `key` that is not above 0.5 m, or is above the
    /// fence's ceiling less its margin: the climb is not shielded, so the fence's ceiling
    /// must bound it here.
    pub(super) fn takeoff(&self, key: &str, alt: f32, p: &mut Problems) {
        let fence = Fence::new(self.safety, self.arena);
        let top = fence.alt_max - fence.margin;
        if !(alt.is_finite() && alt > 0.5 && alt <= top) {
            p.push((
                key.into(),
                format!(
                    "{alt} m: must be above 0.5 m and at most {top} m (the fence's alt_max less its margin)"
                ),
            ));
        }
    }

    /// `[[vehicle]]` `i` of `file`, its goal resolved and checked; `None` when its endpoint
    /// does not parse (the problem is in `p`).
    pub(super) fn vehicle(
        &self,
        file: &FileConfig,
        i: usize,
        p: &mut Problems,
    ) -> Option<VehicleConfig> {
        let (v, d) = (&file.vehicles[i], &file.daemon);
        let key = |f: &str| format!("vehicle[{i}].{f}");
        let endpoint = Self::endpoint_and_ids(file, i, p);
        let goal = self.goal(v, i, p);
        let signing_key = match &v.signing {
            Some(sg) => checks::signing_key(sg, &key("signing"), p),
            None => self.signing,
        };
        let takeoff_alt = v.takeoff_alt.unwrap_or(d.takeoff_alt);
        // The daemon's own value is checked once, by `Placement::takeoff`.
        if let Some(alt) = v.takeoff_alt {
            self.takeoff(&key("takeoff_alt"), alt, p);
        }
        let commanded = match d.control {
            ControlMode::Centralised => true,
            ControlMode::Decentralised => d.own == Some(v.sysid),
        };
        endpoint.map(|endpoint| VehicleConfig {
            name: v.name.clone().unwrap_or_else(|| format!("uav{}", v.sysid)),
            endpoint,
            sysid: v.sysid,
            goal,
            commanded,
            takeoff_alt,
            // Homes on the shared frame's ground: take-off altitudes are altitudes there.
            cruise_ceiling: takeoff_alt.max(-goal.z) + d.cruise_headroom,
            signing_key,
            failsafe: Some(FailsafePlan {
                on_loss: file.failsafe.on_companion_loss,
                accept_unsafe: file.failsafe.accept_unsafe_failsafe,
                our_sysid: d.sysid,
                max_reaction_s: file.failsafe.max_reaction_s,
            }),
        })
    }

    /// Vehicle `i`'s endpoint (None when it does not parse) and its sysid and endpoint
    /// checked against the vehicles before it.
    fn endpoint_and_ids(file: &FileConfig, i: usize, p: &mut Problems) -> Option<Endpoint> {
        let v = &file.vehicles[i];
        let key = |f: &str| format!("vehicle[{i}].{f}");
        let endpoint = match v.endpoint.parse::<Endpoint>() {
            Ok(e) => Some(e),
            Err(e) => {
                p.push((key("endpoint"), e));
                None
            }
        };
        if v.sysid == 0 {
            p.push((key("sysid"), "0 is the broadcast id".into()));
        }
        if let Some(j) = file.vehicles[..i].iter().position(|o| o.sysid == v.sysid) {
            p.push((key("sysid"), format!("{} is also vehicle[{j}]'s", v.sysid)));
        }
        // Port 0 lets the OS choose, so two of them never clash.
        if !v.endpoint.ends_with(":0")
            && let Some(j) = file.vehicles[..i]
                .iter()
                .position(|o| o.endpoint == v.endpoint)
        {
            p.push((key("endpoint"), format!("also vehicle[{j}]'s endpoint")));
        }
        endpoint
    }

    /// Vehicle `v`'s (the `i`th) goal in the shared frame, checked: finite, near the
    /// origin, inside the map's arena and the fence, clear of the map's obstacles.
    fn goal(&self, v: &VehicleSection, i: usize, p: &mut Problems) -> Vec3 {
        let (corner, frame) = (self.corner, self.frame);
        let key = |f: &str| format!("vehicle[{i}].{f}");
        let goal = match v.goal {
            GoalSpec::Ned { ned } => Vec3::from_array(ned) - corner,
            GoalSpec::Geo { lat, lon, alt } => {
                if !(lat.abs() <= 90.0 && lon.abs() <= 180.0 && alt.is_finite()) {
                    p.push((
                        key("goal"),
                        format!("lat {lat}, lon {lon}, alt {alt}: lat must be -90 to 90 deg, lon -180 to 180 deg, alt finite"),
                    ));
                }
                frame.to_ned(lat, lon, alt)
            }
        };
        if !goal.is_finite() || goal.length() > 10_000.0 {
            p.push((
                key("goal"),
                "must be finite and within 10 km of the origin".into(),
            ));
        }
        if let Some(m) = self.map {
            let a = m.arena;
            let inside = goal.x >= 0.0
                && goal.y >= 0.0
                && goal.x <= a.size_x
                && goal.y <= a.size_y
                && -goal.z >= a.floor
                && -goal.z <= a.ceiling;
            if !inside {
                p.push((
                    key("goal"),
                    format!(
                        "({:.1}, {:.1}, {:.1}) lies outside the map's arena (0-{} m N, 0-{} m E, {}-{} m up)",
                        goal.x, goal.y, goal.z, a.size_x, a.size_y, a.floor, a.ceiling
                    ),
                ));
            }
        }
        if goal.is_finite()
            && !self.fence_refused
            && let Some(why) = checks::goal_in_fence(goal, self.safety, self.arena)
        {
            p.push((key("goal"), why));
        }
        if goal.is_finite()
            && let Some(why) = self
                .goal_in_obstacle(goal)
                .or_else(|| self.goal_over_obstacle(goal))
        {
            p.push((key("goal"), why));
        }
        goal
    }

    /// The shield's standoff: a drone's radius plus a positive `safety.obstacle_margin` (a
    /// margin that is no positive number is its own problem, reported elsewhere).
    fn standoff(&self) -> f32 {
        let m = self.safety.obstacle_margin;
        DRONE_RADIUS + if m.is_finite() && m > 0.0 { m } else { 0.0 }
    }

    /// Why a drone landing at `goal` would come down on an obstacle: it descends straight
    /// down, unshielded, and every obstacle stands on the ground, so the column below the
    /// goal keeps the standoff only if the ground below it does.
    fn goal_over_obstacle(&self, goal: Vec3) -> Option<String> {
        let world = self.world.filter(|_| self.lands_at_goal)?;
        let reach = self.standoff();
        let (o, _) = world.obstacle_contact(Vec3::new(goal.x, goal.y, 0.0), reach)?;
        Some(format!(
            "({:.1}, {:.1}, {:.1}) is over the map's obstacles[{o}] (within {reach:.2} m across \
             the ground): a drone lands straight down at its goal (daemon.on_arrival = \"land\"); \
             move the goal or set on_arrival = \"hold\"",
            goal.x, goal.y, goal.z
        ))
    }

    /// Why `goal` cannot be flown to among the map's obstacles: the obstacle shield holds
    /// a drone's centre its radius plus `safety.obstacle_margin` off every surface, so a
    /// goal nearer one than that (or inside it) is never reached.
    fn goal_in_obstacle(&self, goal: Vec3) -> Option<String> {
        let world = self.world?;
        let reach = self.standoff();
        let (o, prox) = world.obstacle_contact(goal, reach)?;
        let where_ = if prox.distance <= 0.0 {
            "lies inside".to_string()
        } else {
            format!("lies {:.2} m from", prox.distance)
        };
        Some(format!(
            "({:.1}, {:.1}, {:.1}) {where_} the map's obstacles[{o}]: the shield keeps a drone \
             {reach:.2} m (its radius and safety.obstacle_margin) off it",
            goal.x, goal.y, goal.z
        ))
    }
}
