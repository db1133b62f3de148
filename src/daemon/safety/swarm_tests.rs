//! Shield tests of whole swarms on the simulator's worst-case airframe: many drones
//! converging through one point, and a custom fence flown, not just validated.

use swarmpilot_sitl::dynamics::{Command, ParamRanges, Vehicle, VehicleParams};
use swarmpilot_sitl::rng::stream;

use super::*;
use crate::daemon::safety::Geofence;

/// Every randomised parameter at its worst: slowest response, longest latency, weakest
/// brakes, fastest, strongest gusts.
pub(super) fn worst() -> VehicleParams {
    let r = ParamRanges::default();
    VehicleParams {
        tau: r.tau.1,
        latency: r.latency.1,
        max_accel_h: r.max_accel_h.0,
        max_speed_h: r.max_speed_h.1,
        noise_accel: r.noise_accel.1,
        ..r.base
    }
}

/// Flies `starts` toward `goals` for `ticks` ticks at 10 Hz, each drone's wish straight at
/// its goal at `speed` (or from `wish`), every command through the shield from one-tick-old
/// telemetry with every other drone as a cooperative neighbour. Returns the closest
/// centre-to-centre approach, and each drone's track sampled every 20 ms.
fn fly_swarm(
    shield: &Shield,
    world: &World,
    starts: &[Vec3],
    mut wish: impl FnMut(usize, Vec3, u32) -> Vec3,
    ticks: u32,
    seed: u64,
) -> (f32, Vec<Vec<Vec3>>, Interventions) {
    let p = worst();
    let mut rng = stream(seed, 11);
    let mut drones: Vec<Vehicle> = starts.iter().map(|&s| Vehicle::new(p, s)).collect();
    let mut seen: Vec<(Vec3, Vec3)> = drones.iter().map(|d| (d.pos, d.vel)).collect();
    let mut tracks = vec![Vec::new(); drones.len()];
    let mut count = Interventions::default();
    let mut min_sep = f32::MAX;
    for tick in 0..ticks {
        let cmds: Vec<Vec3> = (0..drones.len())
            .map(|i| {
                let others: Vec<Neighbour> = (0..drones.len())
                    .filter(|&j| j != i)
                    .map(|j| Neighbour {
                        pos: seen[j].0,
                        vel: seen[j].1,
                        keep_out: shield.cfg.min_separation,
                        cooperative: true,
                    })
                    .collect();
                let (pos, vel) = seen[i];
                shield.filter(pos, vel, wish(i, pos, tick), &others, world, &mut count)
            })
            .collect();
        for (d, v) in drones.iter_mut().zip(&cmds) {
            assert!(v.is_finite());
            d.command(Command::Velocity(*v)).unwrap();
        }
        for sub in 0..5 {
            for (i, d) in drones.iter_mut().enumerate() {
                // The shield's view is one tick old: telemetry sampled mid-tick.
                if sub == 2 {
                    seen[i] = (d.pos, d.vel);
                }
                d.step(0.02, &mut rng);
                tracks[i].push(d.pos);
            }
            for i in 0..drones.len() {
                for j in i + 1..drones.len() {
                    min_sep = min_sep.min((drones[i].pos - drones[j].pos).length());
                }
            }
        }
    }
    (min_sep, tracks, count)
}

#[test]
fn many_drones_converging_on_one_point_keep_the_configured_separation() {
    let shield = Shield::new(SafetyConfig::default(), &Arena::square(100.0));
    let world = World::new(Arena::square(100.0), Vec::new());
    let centre = Vec3::new(50.0, 50.0, -10.0);
    for (n, seed) in [8, 12, 16]
        .into_iter()
        .flat_map(|n| (1..=4).map(move |s| (n, s)))
    {
        // On a circle of 20 m, each aiming through the centre at the opposite point.
        let starts: Vec<Vec3> = (0..n)
            .map(|i| {
                let a = i as f32 * std::f32::consts::TAU / n as f32;
                centre + Vec3::new(a.cos(), a.sin(), 0.0) * 20.0
            })
            .collect();
        let goals: Vec<Vec3> = starts.iter().map(|s| centre * 2.0 - *s).collect();
        let (min_sep, _, count) = fly_swarm(
            &shield,
            &world,
            &starts,
            |i, pos, _| (goals[i] - pos).normalize_or_zero() * 6.0,
            300,
            seed,
        );
        assert!(count.separation > 0, "{n} drones: the shield never acted");
        assert!(
            min_sep >= shield.cfg.min_separation,
            "{n} drones came within {min_sep:.2} m of each other (configured {} m)",
            shield.cfg.min_separation
        );
    }
}

#[test]
fn a_clockwise_fence_and_an_altitude_band_are_kept_in_flight() {
    // A clockwise pentagon (north, east) and a 4-12 m band, well inside the arena.
    let polygon = vec![
        [20.0, 20.0],
        [20.0, 70.0],
        [60.0, 80.0],
        [85.0, 45.0],
        [55.0, 15.0],
    ];
    let cfg = SafetyConfig {
        geofence: Geofence {
            polygon: polygon.clone(),
            alt_min: Some(4.0),
            alt_max: Some(12.0),
            margin: 1.0,
        },
        ..SafetyConfig::default()
    };
    let shield = Shield::new(cfg, &Arena::square(100.0));
    let world = World::new(Arena::square(100.0), Vec::new());
    let starts: Vec<Vec3> = (0..8)
        .map(|i| {
            Vec3::new(
                40.0 + 3.0 * (i % 4) as f32,
                40.0 + 3.0 * (i / 4) as f32,
                -8.0,
            )
        })
        .collect();
    // A new random wish every second, up, down and out of the fence alike.
    let mut rng = stream(5, 3);
    let mut wishes = vec![Vec3::ZERO; starts.len()];
    let (_, tracks, count) = fly_swarm(
        &shield,
        &world,
        &starts,
        |i, _, tick| {
            use rand::Rng;
            if tick % 10 == 0 {
                wishes[i] = Vec3::new(
                    rng.random_range(-6.0..6.0),
                    rng.random_range(-6.0..6.0),
                    rng.random_range(-3.0..3.0),
                );
            }
            wishes[i]
        },
        600,
        7,
    );
    assert!(count.geofence > 0, "the fence never had to act");
    let fence = Fence::new(&shield.cfg, &Arena::square(100.0));
    for (i, t) in tracks.iter().enumerate() {
        for p in t {
            assert!(fence.contains(*p), "drone {i} left the fence at {p}");
        }
    }
}
