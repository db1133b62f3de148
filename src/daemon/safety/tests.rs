//! Shield tests: lagged multirotors and the simulator's own airframes under adversarial
//! commands.
use super::*;
use swarmpilot_sitl::geometry::Obstacle;
use swarmpilot_sitl::scene::SceneKind;

fn shield() -> Shield {
    Shield::new(SafetyConfig::default(), &Arena::square(100.0))
}

fn empty() -> World {
    World::new(Arena::square(100.0), Vec::new())
}

/// A multirotor as the SITL flies one: the setpoint bites after one 0.1 s tick and
/// the velocity follows it with a 0.3 s time constant.
struct Lagged {
    p: Vec3,
    v: Vec3,
    pending: Vec3,
}

impl Lagged {
    fn new(p: Vec3) -> Self {
        Self {
            p,
            v: Vec3::ZERO,
            pending: Vec3::ZERO,
        }
    }

    fn step(&mut self, cmd: Vec3) {
        let target = std::mem::replace(&mut self.pending, cmd);
        for _ in 0..10 {
            self.v += (target - self.v) * (0.01 / 0.3);
            self.p += self.v * 0.01;
        }
    }
}

#[test]
fn clamps_speed_and_repairs_nan() {
    let s = shield();
    let mut c = Interventions::default();
    let p = Vec3::new(50.0, 50.0, -10.0);
    let v = s.filter(
        p,
        Vec3::ZERO,
        Vec3::new(30.0, 0.0, 9.0),
        &[],
        &empty(),
        &mut c,
    );
    assert!((v.x - 5.0).abs() < 1e-4 && (v.z - 2.0).abs() < 1e-4);
    let v = s.filter(
        p,
        Vec3::ZERO,
        Vec3::new(f32::NAN, 0.0, 0.0),
        &[],
        &empty(),
        &mut c,
    );
    assert_eq!(v, Vec3::ZERO);
    assert_eq!((c.speed_clamp, c.non_finite), (1, 1));
}

#[test]
fn two_drones_head_on_never_lose_separation() {
    let s = shield();
    let w = empty();
    let mut c = Interventions::default();
    let mut a = Lagged::new(Vec3::new(40.0, 50.0, -10.0));
    let mut b = Lagged::new(Vec3::new(60.0, 50.0, -10.0));
    let mut min = f32::MAX;
    for _ in 0..200 {
        let na = [Neighbour {
            pos: b.p,
            vel: b.v,
            keep_out: 1.5,
            cooperative: true,
        }];
        let nb = [Neighbour {
            pos: a.p,
            vel: a.v,
            keep_out: 1.5,
            cooperative: true,
        }];
        let va = s.filter(a.p, a.v, Vec3::new(5.0, 0.0, 0.0), &na, &w, &mut c);
        let vb = s.filter(b.p, b.v, Vec3::new(-5.0, 0.0, 0.0), &nb, &w, &mut c);
        a.step(va);
        b.step(vb);
        min = min.min(a.p.distance(b.p));
    }
    assert!(min >= 1.5 - 0.1, "separation fell to {min}");
    assert!(c.separation > 0);
}

#[test]
fn stops_short_of_obstacles_and_the_fence_despite_momentum() {
    let s = shield();
    let w = World::new(
        Arena::square(100.0),
        vec![
            Obstacle::Cylinder {
                x: 60.0,
                y: 50.0,
                radius: 2.0,
                height: 30.0,
            },
            Obstacle::Box {
                x: 50.0,
                y: 80.0,
                half_x: 10.0,
                half_y: 3.0,
                yaw: 0.4,
                height: 30.0,
            },
        ],
    );
    let mut c = Interventions::default();
    // At full speed straight at a cylinder, and diagonally at a rotated box.
    for (start, dir) in [
        (Vec3::new(40.0, 50.0, -10.0), Vec3::new(5.0, 0.0, 0.0)),
        (Vec3::new(35.0, 60.0, -10.0), Vec3::new(2.0, 4.5, 0.0)),
    ] {
        let mut d = Lagged::new(start);
        let mut min_clear = f32::MAX;
        for _ in 0..300 {
            let v = s.filter(d.p, d.v, dir, &[], &w, &mut c);
            d.step(v);
            min_clear = min_clear.min(w.clearance_fast(d.p, 50.0));
        }
        assert!(
            min_clear >= DRONE_RADIUS + 0.3,
            "came within {min_clear} m of a surface"
        );
    }
    assert!(c.obstacle > 0);
    let mut q = Lagged::new(Vec3::new(90.0, 50.0, -10.0));
    for _ in 0..300 {
        let v = s.filter(q.p, q.v, Vec3::new(5.0, 0.0, 2.0), &[], &w, &mut c);
        q.step(v);
    }
    assert!(
        q.p.x <= 100.0 - 0.9 && -q.p.z >= s.fence.alt_min + 0.9,
        "{}",
        q.p
    );
    assert!(s.fence.contains(q.p));
    assert!(c.geofence > 0);
}

/// The simulator's own airframes (every randomised parameter at its worst: slowest
/// response, longest latency, weakest brakes, strongest gusts), commanded at 10 Hz through
/// the shield from one-tick-old telemetry by a pilot that ignores obstacles.
fn fly_adversarially(kind: SceneKind, density: f32, seed: u64, pilot: Pilot) -> (u32, f32) {
    use rand::Rng;
    use swarmpilot_sitl::dynamics::{Command, Vehicle};
    use swarmpilot_sitl::rng::stream;
    use swarmpilot_sitl::scene::{SceneSpec, generate};

    let scene = generate(&SceneSpec::new(kind, density, 8, seed)).expect("scene");
    let world = scene.world();
    let s = Shield::new(SafetyConfig::default(), world.arena());
    let worst = super::swarm_tests::worst();
    let mut rng = stream(seed, 7);
    let mut count = Interventions::default();
    let (mut contacts, mut min_clear) = (0, f32::MAX);
    for (start, goal) in scene.starts.iter().zip(&scene.goals) {
        let mut d = Vehicle::new(worst, *start);
        let mut seen = (d.pos, d.vel);
        let mut wish = Vec3::ZERO;
        let mut touching = false;
        for tick in 0..600 {
            wish = match pilot {
                // Straight at the goal, full speed, through whatever is in the way.
                Pilot::Beeline => (*goal - seen.0).normalize_or_zero() * 6.0,
                // A new random velocity every second, fence and floor included.
                Pilot::Random if tick % 10 == 0 => Vec3::new(
                    rng.random_range(-6.0..6.0),
                    rng.random_range(-6.0..6.0),
                    rng.random_range(-3.0..3.0),
                ),
                Pilot::Random => wish,
            };
            let v = s.filter(seen.0, seen.1, wish, &[], &world, &mut count);
            assert!(v.is_finite());
            d.command(Command::Velocity(v)).unwrap();
            for sub in 0..5 {
                // The shield's view is one tick old: telemetry sampled mid-tick.
                if sub == 2 {
                    seen = (d.pos, d.vel);
                }
                d.step(0.02, &mut rng);
                let clear = world.clearance_fast(d.pos, 5.0);
                min_clear = min_clear.min(clear);
                let hit = clear < worst.radius || !world.in_bounds(d.pos, worst.radius);
                contacts += u32::from(hit && !touching);
                touching = hit;
            }
        }
    }
    assert!(count.obstacle > 0, "the shield never had to act");
    (contacts, min_clear)
}

#[derive(Clone, Copy, Debug)]
enum Pilot {
    Beeline,
    Random,
}

#[test]
fn adversarial_pilots_never_touch_an_obstacle_in_dense_scenes() {
    let mut failures = Vec::new();
    for kind in [SceneKind::Forest, SceneKind::Urban, SceneKind::Cluttered] {
        for pilot in [Pilot::Beeline, Pilot::Random] {
            for (density, seed) in [0.25, 0.5]
                .into_iter()
                .flat_map(|d| (1..=5).map(move |s| (d, s)))
            {
                let (contacts, min_clear) = fly_adversarially(kind, density, seed, pilot);
                if contacts > 0 {
                    failures.push(format!(
                        "{kind:?} {density} seed {seed} {pilot:?}: {contacts} contacts, clearance {min_clear} m"
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_stale_drone_is_given_its_inflated_berth() {
    // A drone beelines at a silent one (a static ball of the default 3 m stale radius).
    let s = shield();
    let w = empty();
    let mut c = Interventions::default();
    let stale = Neighbour {
        pos: Vec3::new(60.0, 50.0, -10.0),
        vel: Vec3::ZERO,
        keep_out: SafetyConfig::default().stale_radius,
        cooperative: false,
    };
    let mut d = Lagged::new(Vec3::new(40.0, 50.2, -10.0));
    let mut min = f32::MAX;
    for _ in 0..300 {
        let v = s.filter(d.p, d.v, Vec3::new(5.0, 0.0, 0.0), &[stale], &w, &mut c);
        d.step(v);
        min = min.min(d.p.distance(stale.pos));
    }
    assert!(min >= stale.keep_out - 0.2, "came within {min} m");
    assert!(c.separation > 0);
}

#[test]
fn with_the_shields_off_only_the_clamps_and_nan_repair_remain() {
    let cfg = SafetyConfig {
        shields: false,
        ..SafetyConfig::default()
    };
    let s = Shield::new(cfg, &Arena::square(100.0));
    let wall = World::new(
        Arena::square(100.0),
        vec![Obstacle::Cylinder {
            x: 51.0,
            y: 50.0,
            radius: 0.5,
            height: 30.0,
        }],
    );
    let mut c = Interventions::default();
    let p = Vec3::new(50.0, 50.0, -10.0);
    // Straight at a pillar 0.2 m away: passed through, only clamped to 5 m/s.
    let v = s.filter(p, Vec3::ZERO, Vec3::new(9.0, 0.0, 0.0), &[], &wall, &mut c);
    assert_eq!(v, Vec3::new(5.0, 0.0, 0.0));
    assert_eq!((c.obstacle, c.speed_clamp), (0, 1));
    let v = s.filter(
        p,
        Vec3::ZERO,
        Vec3::new(f32::NAN, 1.0, 0.0),
        &[],
        &wall,
        &mut c,
    );
    assert_eq!(v, Vec3::ZERO);
    assert_eq!(c.non_finite, 1);
}

/// The layer the shipped models were trained through, as their cards state it.
fn trained_layer() -> crate::policy::PolicyBrake {
    crate::policy::PolicyBrake::new(&crate::policy::trained_card(false), 16).unwrap()
}

#[test]
fn a_layer_holding_the_shields_band_leaves_the_fence_nothing_to_bend() {
    use swarmpilot_sitl::task::TokenLayout;
    let s = shield();
    let (lo, hi) = s.band();
    let mut held = trained_layer();
    held.hold_within(lo, hi);
    let brake = s.brake();
    let (mut bent_trained, mut bent_held) = (0, 0);
    // Drones still or moving vertically at every altitude near the band's edges, the
    // policy asking for a full climb or descent.
    for alt in (0..=40)
        .map(|i| 2.0 + i as f32 * 0.05)
        .chain((0..=40).map(|i| 18.0 + i as f32 * 0.05))
    {
        for vz in [-1.5, -0.5, 0.0, 0.5, 1.5] {
            for ask in [-1.0, 1.0] {
                let mut tok = vec![0.0; 31];
                tok[TokenLayout::ALTITUDE] = alt;
                tok[TokenLayout::VEL + 2] = vz;
                tok[TokenLayout::RANGES..TokenLayout::RANGES + 16].fill(30.0);
                let p = Vec3::new(50.0, 50.0, -alt);
                let v_now = Vec3::new(0.0, 0.0, vz);
                for (layer, bent) in [
                    (&trained_layer(), &mut bent_trained),
                    (&held, &mut bent_held),
                ] {
                    let a = layer.apply([0.0, 0.0, ask], &tok, 31);
                    let mut v = Vec3::new(0.0, 0.0, a[2] * 2.0);
                    let before = v;
                    s.fence.limit(p, v_now, &mut v, &brake);
                    *bent += usize::from((v - before).length() > 1e-4);
                }
            }
        }
    }
    // The band as trained (2.9-19.1 m) lets a drone ride 0.1 m past the shield's (3-19 m).
    assert!(bent_trained > 50, "{bent_trained}");
    assert_eq!(bent_held, 0);
    // A wider flight band leaves the trained one: the policy never flies where it never was.
    let mut wide = trained_layer();
    wide.hold_within(0.0, 60.0);
    let mut tok = vec![0.0; 31];
    tok[TokenLayout::ALTITUDE] = 19.5;
    tok[TokenLayout::RANGES..TokenLayout::RANGES + 16].fill(30.0);
    assert!(
        wide.apply([0.0, 0.0, -1.0], &tok, 31)[2] >= 0.0,
        "held under 19.1 m"
    );
}

/// A drone near the fence's east edge and the policy asking to fly on into it: the layer
/// reads its rays, `ranges`, and what the fence rule then still bends is counted.
fn bent_at_the_east_edge(s: &Shield, world: &World, with_fence: bool) -> usize {
    use swarmpilot_sitl::task::{TaskConfig, TokenLayout};
    let sensor = TaskConfig::default().sensor;
    let layer = trained_layer();
    let brake = s.brake();
    let mut bent = 0;
    for i in 0..=80 {
        let p = Vec3::new(50.0, 92.0 + i as f32 * 0.1, -10.0);
        for vy in [0.0, 1.0, 2.5, 4.0] {
            let mut tok = vec![0.0; 31];
            tok[TokenLayout::ALTITUDE] = 10.0;
            tok[TokenLayout::VEL + 1] = vy;
            let rays = &mut tok[TokenLayout::RANGES..TokenLayout::RANGES + 16];
            world.scan(&sensor, p, rays);
            if with_fence {
                s.scan_fence(&sensor, p, rays);
            }
            // East, and east-north-east: a ray's own direction and one between two rays.
            for ask in [[0.0, 1.0], [0.4, 1.0]] {
                let a = layer.apply([ask[0], ask[1], 0.0], &tok, 31);
                let mut v = Vec3::new(a[0] * 5.0, a[1] * 5.0, 0.0);
                let before = v;
                s.fence.limit(p, Vec3::new(0.0, vy, 0.0), &mut v, &brake);
                bent += usize::from((v - before).length() > 1e-4);
            }
        }
    }
    bent
}

#[test]
fn a_layer_reading_the_fence_as_walls_leaves_the_fence_nothing_to_bend() {
    let s = shield();
    // The arena's walls alone: the layer keeps 0.9 m from them, the fence's margin is 1 m.
    assert!(bent_at_the_east_edge(&s, &empty(), false) > 50);
    assert_eq!(bent_at_the_east_edge(&s, &empty(), true), 0);
    // A fence inside the arena, with no wall at all where it stands.
    let mut cfg = SafetyConfig::default();
    cfg.geofence.polygon = vec![[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]];
    let wide = World::new(Arena::square(200.0), Vec::new());
    let inner = Shield::new(cfg.clone(), &Arena::square(200.0));
    assert!(bent_at_the_east_edge(&inner, &wide, false) > 100);
    assert_eq!(bent_at_the_east_edge(&inner, &wide, true), 0);
    // With the shields off nothing stops a drone at the fence: no wall is read there.
    let off = SafetyConfig {
        shields: false,
        ..cfg
    };
    let sensor = swarmpilot_sitl::task::TaskConfig::default().sensor;
    let mut rays = vec![30.0; 16];
    let p = Vec3::new(50.0, 98.0, -10.0);
    inner.scan_fence(&sensor, p, &mut rays);
    assert!(rays[4] < 2.0, "east: {}", rays[4]);
    rays.fill(30.0);
    Shield::new(off, &Arena::square(200.0)).scan_fence(&sensor, p, &mut rays);
    assert_eq!(rays, vec![30.0; 16]);
}

#[test]
fn fence_rays_stop_at_the_first_edge_ahead() {
    let mut cfg = SafetyConfig::default();
    // A triangle: south edge along north = 0, west edge along east = 0, and a diagonal.
    cfg.geofence.polygon = vec![[0.0, 0.0], [40.0, 0.0], [0.0, 40.0]];
    let f = Shield::new(cfg, &Arena::square(100.0)).fence;
    let p = Vec3::new(10.0, 10.0, -5.0);
    let h = std::f32::consts::FRAC_1_SQRT_2;
    assert!((f.ray_distance(p, (-1.0, 0.0), 0.0) - 10.0).abs() < 1e-4);
    assert!((f.ray_distance(p, (0.0, -1.0), 1.0) - 9.0).abs() < 1e-4);
    // Along the diagonal's normal: (40 - 20) / sqrt 2 away.
    assert!((f.ray_distance(p, (h, h), 0.0) - 20.0 * h).abs() < 1e-3);
    // Along the diagonal itself, it leaves through the west edge, never the diagonal.
    assert!((f.ray_distance(p, (h, -h), 0.0) - 10.0 / h).abs() < 1e-3);
    // Past an edge (moved in 12 m): 0 toward it, and away from it the next edge ahead.
    assert_eq!(f.ray_distance(p, (-1.0, 0.0), 12.0), 0.0);
    assert!((f.ray_distance(p, (1.0, 0.0), 12.0) - (20.0 - 12.0 * 2f32.sqrt())).abs() < 1e-3);
}

#[test]
fn a_separation_correction_within_rounding_is_made_but_not_counted() {
    let s = shield();
    let p = Vec3::new(50.0, 50.0, -10.0);
    // A cooperative neighbour 4 m north, both still: each may close at (4 - 1.5) / 2.
    let o = [Neighbour {
        pos: p + Vec3::new(4.0, 0.0, 0.0),
        vel: Vec3::ZERO,
        keep_out: 1.5,
        cooperative: true,
    }];
    for (over, counted) in [(1e-5, 0), (0.01, 1)] {
        let mut c = Interventions::default();
        let v = s.filter(
            p,
            Vec3::ZERO,
            Vec3::new(1.25 + over, 0.0, 0.0),
            &o,
            &empty(),
            &mut c,
        );
        assert_eq!(c.separation, counted, "{over}");
        assert!(v.x <= 1.25 + 1e-6, "{over}: {v}");
    }
}
