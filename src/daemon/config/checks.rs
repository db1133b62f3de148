//! The checks of values that are each well formed but not usable together or in flight:
//! durations, the geofence, goals inside it, ids, and the signing key.

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::geometry::Arena;

use super::file::{DaemonSection, FailsafeSection, SafetyConfig, SigningSection};
use crate::daemon::safety::Fence;

/// `(key, problem)` pairs, in file order.
pub type Problems = Vec<(String, String)>;

/// Every duration: finite, positive (a hold may be 0) and at most what makes sense, so
/// nothing downstream turns an absurd one into a panic or a failsafe that never fires.
pub fn durations(d: &DaemonSection, s: &SafetyConfig, f: &FailsafeSection, p: &mut Problems) {
    for (key, v, min_inclusive, max) in [
        ("failsafe.max_reaction_s", f.max_reaction_s, false, 120.0),
        ("daemon.arrival_hold_s", d.arrival_hold_s, true, 3600.0),
        ("daemon.start_timeout_s", d.start_timeout_s, false, 3600.0),
        (
            "daemon.mission_timeout_s",
            d.mission_timeout_s,
            false,
            86_400.0,
        ),
        ("safety.horizon_s", s.horizon_s, false, 10.0),
        ("safety.reaction_s", s.reaction_s, false, 5.0),
        ("safety.response_s", s.response_s, false, 5.0),
        (
            "safety.telemetry_timeout_s",
            s.telemetry_timeout_s,
            false,
            10.0,
        ),
        ("safety.link_timeout_s", s.link_timeout_s, false, 60.0),
        ("safety.policy_timeout_s", s.policy_timeout_s, false, 10.0),
    ] {
        let low_ok = if min_inclusive { v >= 0.0 } else { v > 0.0 };
        if !(low_ok && v <= max) {
            let low = if min_inclusive { "0" } else { "more than 0" };
            p.push((
                key.into(),
                format!("{v} s: must be {low} and at most {max} s"),
            ));
        }
    }
}

/// The rest of `[safety]`: positive lengths, speeds and rates.
pub fn safety(s: &SafetyConfig, p: &mut Problems) {
    for (key, v) in [
        ("safety.max_speed_h", s.max_speed_h),
        ("safety.max_speed_v", s.max_speed_v),
        ("safety.min_separation", s.min_separation),
        ("safety.obstacle_margin", s.obstacle_margin),
        ("safety.brake_accel", s.brake_accel),
        ("safety.stale_radius", s.stale_radius),
        ("safety.landing_clearance", s.landing_clearance),
        ("safety.landing_search", s.landing_search),
        ("safety.clearing_speed", s.clearing_speed),
    ] {
        if !(v.is_finite() && v > 0.0) {
            p.push((key.into(), format!("must be a positive number, got {v}")));
        }
    }
    let g = &s.geofence;
    if !(g.margin.is_finite() && (0.0..=50.0).contains(&g.margin)) {
        p.push((
            "safety.geofence.margin".into(),
            format!("{} m: must be 0-50 m", g.margin),
        ));
    }
    for (key, v) in [
        ("safety.geofence.alt_min", g.alt_min),
        ("safety.geofence.alt_max", g.alt_max),
    ] {
        if let Some(v) = v
            && !(v.is_finite() && (0.0..=10_000.0).contains(&v))
        {
            p.push((key.into(), format!("{v} m: must be 0-10000 m")));
        }
    }
    if !s.shields && !s.i_know_this_is_unsafe {
        p.push((
            "safety.shields".into(),
            "false turns off the separation, obstacle and fence shields, which is for measuring a policy in simulation; set safety.i_know_this_is_unsafe = true to fly so".into(),
        ));
    }
}

/// Our sysid: a real id that no vehicle has.
pub fn ids(d: &DaemonSection, vehicle_sysids: &[u8], p: &mut Problems) {
    if d.sysid == 0 {
        p.push(("daemon.sysid".into(), "0 is the broadcast id".into()));
    }
    for (i, &v) in vehicle_sysids.iter().enumerate() {
        if v == d.sysid {
            p.push((
                format!("vehicle[{i}].sysid"),
                format!("{v} is the daemon's own sysid (daemon.sysid)"),
            ));
        }
    }
}

/// Why `goal` cannot be flown to inside the fence: the fence shield keeps a drone
/// `margin` inside every edge, the floor and the ceiling, so a goal on the boundary, or
/// nearer it than that, is never reached.
pub fn goal_in_fence(goal: Vec3, s: &SafetyConfig, arena: &Arena) -> Option<String> {
    let f = Fence::new(s, arena);
    let (alt, m) = (-goal.z, f.margin);
    if f.inset(goal) <= m {
        let fence = if s.geofence.polygon.is_empty() {
            format!("the arena (0-{} m N, 0-{} m E)", arena.size_x, arena.size_y)
        } else {
            "safety.geofence.polygon".into()
        };
        return Some(format!(
            "({:.1}, {:.1}) is not more than the fence margin ({m} m) inside {fence}",
            goal.x, goal.y
        ));
    }
    if alt < f.alt_min + m || alt > f.alt_max - m {
        return Some(format!(
            "altitude {alt:.1} m is outside {:.1}-{:.1} m (the fence's alt_min and alt_max, less its {m} m margin)",
            f.alt_min, f.alt_max
        ));
    }
    None
}

/// The signing key a section gives: exactly one of `key`, `passphrase` and `key_file`.
pub fn signing_key(s: &SigningSection, key: &str, p: &mut Problems) -> Option<[u8; 32]> {
    let r = match (&s.key, &s.passphrase, &s.key_file) {
        (Some(k), None, None) => crate::signing::parse_key_hex(k).map_err(|e| ("key", e)),
        (None, Some(pp), None) if pp.is_empty() => Err(("passphrase", "is empty".into())),
        (None, Some(pp), None) => Ok(crate::signing::passphrase_key(pp)),
        (None, None, Some(f)) => crate::signing::read_key_file(f).map_err(|e| ("key_file", e)),
        _ => Err((
            "",
            "give exactly one of key, passphrase and key_file".into(),
        )),
    };
    match r {
        Ok(k) => Some(k),
        Err((field, e)) => {
            let k = if field.is_empty() {
                key.to_string()
            } else {
                format!("{key}.{field}")
            };
            p.push((k, e));
            None
        }
    }
}
