//! The policy's braking layer (tools/trainer/brake.py), applied by the runtime after a split
//! model's heads.
//!
//! The layer is a fixed function of the action and the current step's tokens, so the
//! exported heads may end before it and leave it to the runtime: as graph nodes it is ~300
//! of them, run one after another (16 rays, then each neighbour, each correction seeing the
//! last), and a graph runtime pays for each node; here it is a few hundred flops.
//! `model.onnx` keeps the layer inside (it stays self-contained), and the golden fixture's
//! actions are PyTorch's through brake.py, so the parity test checks this file against it.
//! The rules are the core crate's ([`Brake`], [`Separation`]), as in brake.py.

use swarmpilot_sitl::rules::{Brake, Separation};
use swarmpilot_sitl::task::TokenLayout;

use super::CardBrake;

/// The braking layer of a card's `[brake]` table, for a contract with `rays` range rays.
#[derive(Clone, Debug)]
pub struct PolicyBrake {
    rule: Brake,
    keep: f32,
    floor: f32,
    ceiling: f32,
    /// Drone keep-out (centre to centre, m) and the lead it is judged from (s), when the
    /// layer keeps drones apart.
    apart: Option<(f32, f32)>,
    vmax_h: f32,
    vmax_v: f32,
    /// Ray k's horizontal unit vector (ray k points k * 360 / K degrees from north).
    dirs: Vec<[f32; 2]>,
}

impl PolicyBrake {
    /// The layer `b` states; an error is the refused key (`brake.accel`) and why.
    pub fn new(b: &CardBrake, rays: usize) -> Result<Self, (String, String)> {
        check(b)?;
        let need = |v: Option<f32>, k: &str| {
            v.ok_or_else(|| (format!("brake.{k}"), "missing from [brake]".to_string()))
        };
        let apart = match (b.separation, b.lead) {
            (Some(s), Some(l)) => Some((s, l)),
            (None, None) => None,
            (s, _) => {
                let (has, lacks) = if s.is_some() {
                    ("separation", "lead")
                } else {
                    ("lead", "separation")
                };
                return Err((
                    format!("brake.{has}"),
                    format!("given without brake.{lacks}: the layer needs both or neither"),
                ));
            }
        };
        // As brake.py: the angles in f64, the unit vectors rounded to f32.
        let dirs = (0..rays)
            .map(|k| {
                let a = k as f64 * 2.0 * std::f64::consts::PI / rays as f64;
                [a.cos() as f32, a.sin() as f32]
            })
            .collect();
        Ok(Self {
            rule: Brake {
                accel: b.accel,
                reaction: b.reaction,
                response: b.response,
                horizon: b.horizon,
            },
            keep: b.keep,
            floor: b.floor,
            ceiling: b.ceiling,
            apart,
            vmax_h: need(b.max_speed_h, "max_speed_h")?,
            vmax_v: need(b.max_speed_v, "max_speed_v")?,
            dirs,
        })
    }

    /// Holds the drone within altitudes `[lo, hi]` as well as within the band it was
    /// trained in: the layer stops where the flight's shield would (so the shield is left
    /// with nothing to bend at the band's edges), never outside what training saw.
    pub fn hold_within(&mut self, lo: f32, hi: f32) {
        self.floor = self.floor.max(lo - self.keep);
        self.ceiling = self.ceiling.min(hi + self.keep);
    }

    /// brake.py's `Brake.forward` for one drone: `action` (any range) and the step's raw
    /// tokens (`[1 + n][d]`, ego first) -> the braked action in [-1, 1].
    pub fn apply(&self, action: [f32; 3], step: &[f32], d: usize) -> [f32; 3] {
        self.apply_under(action, step, d, f32::INFINITY)
    }

    /// As [`PolicyBrake::apply`], the drone also stopped at altitude `top` (its cruise
    /// ceiling) as at the band's.
    pub fn apply_under(&self, action: [f32; 3], step: &[f32], d: usize, top: f32) -> [f32; 3] {
        // A NaN anywhere is a broken output: all of it is the action map's to repair (a
        // hover) and count. Through clamp and max a NaN would come out a braked-looking
        // number (max(NaN, -up) is -up, the fastest climb), and its finite axes unbraked.
        if action.iter().any(|x| x.is_nan()) {
            return [f32::NAN; 3];
        }
        let a = action.map(|x| x.clamp(-1.0, 1.0));
        let ego = &step[..d];
        // Cap first, so what is braked is what would be flown.
        let mut v = self.cap([a[0] * self.vmax_h, a[1] * self.vmax_h]);
        let mut vz = a[2] * self.vmax_v;
        if let Some((separation, lead)) = self.apart {
            let v3 = self.keep_apart([v[0], v[1], vz], &step[d..], d, separation, lead);
            v = self.cap([v3[0], v3[1]]);
            vz = v3[2].clamp(-self.vmax_v, self.vmax_v);
        }
        let vel = &ego[TokenLayout::VEL..TokenLayout::VEL + 3];
        let ranges = &ego[TokenLayout::RANGES..TokenLayout::RANGES + self.dirs.len()];
        let alt = ego[TokenLayout::ALTITUDE];
        // One ray after another, like the shield's surfaces: each removes only the approach
        // toward its own echo that exceeds what it allows.
        for (dir, &range) in self.dirs.iter().zip(ranges) {
            let closing = vel[0] * dir[0] + vel[1] * dir[1];
            let allowed = self.rule.allowed(range - self.keep, closing);
            let excess = (v[0] * dir[0] + v[1] * dir[1] - allowed).max(0.0);
            v = [v[0] - excess * dir[0], v[1] - excess * dir[1]];
        }
        // NED: z is down. Toward the ceiling is -z, toward the floor +z.
        let up = self.rule.allowed(self.ceiling - alt - self.keep, -vel[2]);
        let down = self.rule.allowed(alt - self.floor - self.keep, vel[2]);
        vz = vz.max(-up).min(down);
        if top + self.keep < self.ceiling {
            let cruise = vz.max(-self.rule.allowed(top - alt, -vel[2]));
            // The cruise ceiling is where to fly, not a limit of safety: what it changes
            // must still keep the neighbours apart. A drone above it with another below,
            // pushed down regardless, was pushed back up by the shield on most ticks.
            match self.apart {
                Some((separation, lead)) if cruise != vz => {
                    let v3 = self.keep_apart([v[0], v[1], cruise], &step[d..], d, separation, lead);
                    v = self.cap([v3[0], v3[1]]);
                    vz = v3[2].clamp(-self.vmax_v, self.vmax_v).max(-up).min(down);
                }
                _ => vz = cruise.min(down),
            }
        }
        [
            (v[0] / self.vmax_h).clamp(-1.0, 1.0),
            (v[1] / self.vmax_h).clamp(-1.0, 1.0),
            (vz / self.vmax_v).clamp(-1.0, 1.0),
        ]
    }

    /// The environment caps the horizontal norm (diagonals no faster than straight moves).
    fn cap(&self, v: [f32; 2]) -> [f32; 2] {
        let norm = (v[0] * v[0] + v[1] * v[1]).sqrt();
        if norm > self.vmax_h {
            let s = self.vmax_h / norm.max(1e-6);
            [v[0] * s, v[1] * s]
        } else {
            v
        }
    }

    /// brake.py's `apart`: the shield's cooperative separation rule on the setpoint `v`
    /// toward each neighbour token of `neighbours` (`[n][d]`), one after another.
    fn keep_apart(
        &self,
        mut v: [f32; 3],
        neighbours: &[f32],
        d: usize,
        sep: f32,
        lead: f32,
    ) -> [f32; 3] {
        let rule = Separation {
            keep_out: sep,
            horizon: self.rule.horizon,
        };
        for tok in neighbours.chunks_exact(d) {
            let p = &tok[TokenLayout::REL_POS..TokenLayout::REL_POS + 3];
            let u = &tok[TokenLayout::VEL..TokenLayout::VEL + 3];
            let rel = [p[0] + u[0] * lead, p[1] + u[1] * lead, p[2] + u[2] * lead];
            let dist = (rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2]).sqrt();
            let valid = tok[TokenLayout::VALID] > 0.5;
            if !(valid && rule.applies(dist, self.vmax_h)) {
                continue;
            }
            let n = rel.map(|x| x / dist.max(1e-3));
            // Every drone runs the layer: each takes half.
            let allowed = rule.allowed(dist, 0.5);
            let excess = (v[0] * n[0] + v[1] * n[1] + v[2] * n[2] - allowed).max(0.0);
            v = [
                v[0] - excess * n[0],
                v[1] - excess * n[1],
                v[2] - excess * n[2],
            ];
        }
        v
    }
}

/// Refuses a `[brake]` whose values the rule cannot use: each within what an airframe and a
/// shield can be, the band a band (a NaN would reach the setpoints; a zero accel or a
/// horizon of 1e-40, a division that overflows).
fn check(b: &CardBrake) -> Result<(), (String, String)> {
    // (key, value, least, most): least excluded for the rates and limits, a time or
    // distance may be 0.
    let positive = [
        ("accel", Some(b.accel), 100.0),
        ("horizon", Some(b.horizon), 60.0),
        ("separation", b.separation, 100.0),
        ("max_speed_h", b.max_speed_h, 100.0),
        ("max_speed_v", b.max_speed_v, 100.0),
    ];
    let non_negative = [
        ("keep", Some(b.keep), 100.0),
        ("reaction", Some(b.reaction), 10.0),
        ("response", Some(b.response), 10.0),
        ("lead", b.lead, 10.0),
    ];
    let bad =
        |k: &str, v: f32, want: &str| Err((format!("brake.{k}"), format!("{v} must be {want}")));
    for (k, v, most) in positive
        .into_iter()
        .filter_map(|(k, v, m)| Some((k, v?, m)))
    {
        // Rates below a thousandth of the trained ones are no rate but a division's overflow.
        if !(v.is_finite() && v >= 1e-3 && v <= most) {
            return bad(k, v, &format!("within 0.001-{most}"));
        }
    }
    for (k, v, most) in non_negative
        .into_iter()
        .filter_map(|(k, v, m)| Some((k, v?, m)))
    {
        if !(v.is_finite() && v >= 0.0 && v <= most) {
            return bad(k, v, &format!("within 0-{most}"));
        }
    }
    if !b.floor.is_finite() {
        return bad("floor", b.floor, "finite");
    }
    if !(b.ceiling.is_finite() && b.ceiling > b.floor) {
        return bad(
            "ceiling",
            b.ceiling,
            &format!("finite and above floor = {}", b.floor),
        );
    }
    Ok(())
}

/// The `[brake]` table the shipped models were trained with (`apart`: with `--brake-drones`).
#[cfg(test)]
pub(crate) fn trained_card(apart: bool) -> CardBrake {
    CardBrake {
        keep: 0.9,
        accel: 3.0,
        reaction: 0.4,
        response: 0.45,
        horizon: 1.0,
        floor: 2.0,
        ceiling: 20.0,
        separation: apart.then_some(1.5),
        lead: apart.then_some(0.5),
        max_speed_h: Some(5.0),
        max_speed_v: Some(2.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: usize = 31;
    const RAYS: usize = 16;

    /// An ego token at `alt` m, still, every ray clear but ray 0 (north) reading `north`.
    fn ego(alt: f32, north: f32) -> Vec<f32> {
        let mut t = vec![0.0; D];
        t[TokenLayout::VALID] = 1.0;
        t[TokenLayout::IS_EGO] = 1.0;
        t[TokenLayout::ALTITUDE] = alt;
        t[TokenLayout::RANGES..TokenLayout::RANGES + RAYS].fill(30.0);
        t[TokenLayout::RANGES] = north;
        t
    }

    /// `step` with a still neighbour token at `rel` (NED, m) appended.
    fn with_neighbour(mut step: Vec<f32>, rel: [f32; 3]) -> Vec<f32> {
        let mut other = vec![0.0; D];
        other[TokenLayout::VALID] = 1.0;
        other[TokenLayout::REL_POS..TokenLayout::REL_POS + 3].copy_from_slice(&rel);
        step.extend_from_slice(&other);
        step
    }

    #[test]
    fn a_nan_action_is_left_for_the_action_map_to_repair_and_count() {
        let b = PolicyBrake::new(&trained_card(false), RAYS).unwrap();
        // Full speed at a wall 2 m ahead, its climb NaN: none of it flies.
        let out = b.apply([1.0, 0.0, f32::NAN], &ego(10.0, 2.0), D);
        assert!(out.iter().all(|x| x.is_nan()), "{out:?}");
        let m = swarmpilot_sitl::task::TaskConfig::default()
            .action_map()
            .map(out);
        assert!(
            m.repaired && m.velocity == swarmpilot_sitl::Vec3::ZERO,
            "{m:?}"
        );
    }

    #[test]
    fn an_echo_ahead_slows_the_approach_and_nothing_else_changes() {
        let b = PolicyBrake::new(&trained_card(false), RAYS).unwrap();
        let free = b.apply([0.3, -0.4, 0.1], &ego(10.0, 30.0), D);
        assert!(
            (free[0] - 0.3).abs() < 1e-6
                && (free[1] + 0.4).abs() < 1e-6
                && (free[2] - 0.1).abs() < 1e-6
        );
        // Full speed north with a wall 2 m ahead: at most what the rule allows 1.1 m beyond the keep-out.
        let near = b.apply([1.0, 0.0, 0.0], &ego(10.0, 2.0), D);
        let allowed = b.rule.allowed(2.0 - 0.9, 0.0) / 5.0;
        assert!(
            (near[0] - allowed).abs() < 1e-6 && allowed < 0.5,
            "{near:?} vs {allowed}"
        );
        // Inside the keep-out it backs out; flying away from the wall is left alone.
        assert!(b.apply([0.0, 0.0, 0.0], &ego(10.0, 0.5), D)[0] < 0.0);
        assert!((b.apply([-1.0, 0.0, 0.0], &ego(10.0, 2.0), D)[0] + 1.0).abs() < 1e-6);
    }

    #[test]
    fn the_ceiling_and_floor_of_the_band_hold_the_vertical_speed() {
        let b = PolicyBrake::new(&trained_card(false), RAYS).unwrap();
        // NED: -z climbs. Just under the ceiling a full climb is cut, a descent is not.
        assert!(b.apply([0.0, 0.0, -1.0], &ego(19.0, 30.0), D)[2] > -0.5);
        assert!((b.apply([0.0, 0.0, 1.0], &ego(19.0, 30.0), D)[2] - 1.0).abs() < 1e-6);
        assert!(b.apply([0.0, 0.0, 1.0], &ego(3.0, 30.0), D)[2] < 0.5);
    }

    #[test]
    fn a_cruise_ceiling_stops_the_climb_there_and_brings_a_drone_above_it_down() {
        let b = PolicyBrake::new(&trained_card(false), RAYS).unwrap();
        let climb =
            |alt: f32, top: f32| b.apply_under([0.0, 0.0, -1.0], &ego(alt, 30.0), D, top)[2];
        // Far below its ceiling the climb is the band's business alone.
        assert!((climb(3.0, 6.0) + 1.0).abs() < 1e-6);
        // At the ceiling, as at the band's: no climb; above it, a descent.
        assert!(climb(6.0, 6.0).abs() < 1e-6, "{}", climb(6.0, 6.0));
        assert!(climb(7.0, 6.0) > 0.0);
        // Without a ceiling the same drone climbs on toward the band's top.
        assert!((climb(7.0, f32::INFINITY) + 1.0).abs() < 1e-6);
        // A ceiling above the band's changes nothing.
        assert_eq!(
            climb(19.0, 40.0),
            b.apply([0.0, 0.0, -1.0], &ego(19.0, 30.0), D)[2]
        );
    }

    #[test]
    fn a_cruise_ceiling_brings_a_drone_down_no_faster_than_a_drone_below_allows() {
        let b = PolicyBrake::new(&trained_card(true), RAYS).unwrap();
        // 0.7 m above its ceiling, climbing ahead at full speed, another drone 3.4 m
        // below and 2.5 m ahead, keeping pace (as the demo's followers fly).
        let step = with_neighbour(ego(13.4, 30.0), [2.5, 0.0, 3.4]);
        let a = b.apply_under([0.7, 0.0, -1.0], &step, D, 12.7);
        let v = [a[0] * 5.0, a[1] * 5.0, a[2] * 2.0];
        let (p, n) = ([2.5f32, 0.0, 3.4], 4.22f32);
        let approach = (v[0] * p[0] + v[1] * p[1] + v[2] * p[2]) / n;
        let rule = Separation {
            keep_out: 1.5,
            horizon: 1.0,
        };
        // What the shield allows (each takes half), to rounding; pushing it down to the
        // ceiling closed at 2.6 m/s.
        assert!(approach <= rule.allowed(n, 0.5) + 1e-3, "{a:?}: {approach}");
        // Alone, it comes down to its ceiling as before.
        let alone = b.apply_under([0.7, 0.0, -1.0], &ego(13.4, 30.0), D, 12.7);
        assert!(alone[2] > 0.0, "{alone:?}");
        assert!(a[2] < alone[2]);
    }

    #[test]
    fn a_near_neighbour_ahead_is_kept_apart_and_an_invalid_token_is_not_one() {
        let b = PolicyBrake::new(&trained_card(true), RAYS).unwrap();
        let mut step = with_neighbour(ego(10.0, 30.0), [2.0, 0.0, 0.0]); // 2 m north
        let cut = b.apply([1.0, 0.0, 0.0], &step, D);
        // Half the gap beyond 1.5 m per horizon: 0.25 m/s of the 5 m/s limit.
        assert!((cut[0] - 0.25 / 5.0).abs() < 1e-6, "{cut:?}");
        step[D + TokenLayout::VALID] = 0.0;
        assert!((b.apply([1.0, 0.0, 0.0], &step, D)[0] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn a_card_without_the_speed_limits_is_refused_by_name() {
        let mut c = trained_card(false);
        c.max_speed_v = None;
        assert_eq!(
            PolicyBrake::new(&c, RAYS).unwrap_err().0,
            "brake.max_speed_v"
        );
        c = trained_card(true);
        c.lead = None;
        let (key, why) = PolicyBrake::new(&c, RAYS).unwrap_err();
        assert_eq!(key, "brake.separation");
        assert!(why.contains("brake.lead"), "{why}");
    }

    #[test]
    fn a_card_with_values_the_rule_cannot_use_is_refused_by_name() {
        let refused = |edit: fn(&mut CardBrake)| {
            let mut c = trained_card(true);
            edit(&mut c);
            PolicyBrake::new(&c, RAYS).unwrap_err().0
        };
        assert_eq!(refused(|c| c.accel = 0.0), "brake.accel");
        assert_eq!(refused(|c| c.horizon = f32::NAN), "brake.horizon");
        assert_eq!(refused(|c| c.keep = -0.1), "brake.keep");
        assert_eq!(refused(|c| c.lead = Some(f32::INFINITY)), "brake.lead");
        assert_eq!(refused(|c| c.ceiling = c.floor), "brake.ceiling");
        assert_eq!(refused(|c| c.max_speed_h = Some(-5.0)), "brake.max_speed_h");
        // Positive and finite, yet an overflow: these made NaN actions.
        assert_eq!(refused(|c| c.horizon = 1e-40), "brake.horizon");
        assert_eq!(refused(|c| c.response = 1e38), "brake.response");
        assert!(PolicyBrake::new(&trained_card(true), RAYS).is_ok());
    }
}
