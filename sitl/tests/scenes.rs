//! Scene feasibility over many seeds: every generated episode is flyable.

use std::time::Instant;

use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::scene::{FreeSpace, SceneKind, SceneSpec, generate};

const SEEDS: u64 = 1000;

fn check(kind: SceneKind, density: f32) {
    let t0 = Instant::now();
    let mut paths_checked = 0;
    for seed in 0..SEEDS {
        let spec = SceneSpec::new(kind, density, 8, seed);
        let scene = generate(&spec).unwrap_or_else(|e| panic!("{kind} {density} seed {seed}: {e}"));
        let world = scene.world();
        assert_eq!(scene.starts.len(), 8);
        assert_eq!(scene.goals.len(), 8);
        for group in [&scene.starts, &scene.goals] {
            for (i, p) in group.iter().enumerate() {
                assert!(
                    world.in_bounds(*p, spec.drone_radius),
                    "seed {seed}: {p:?} out of bounds"
                );
                assert!(
                    !world.sphere_intersects(*p, spec.drone_radius),
                    "seed {seed}: {p:?} inside an obstacle (parry)"
                );
                for q in &group[i + 1..] {
                    assert!(
                        p.truncate().distance(q.truncate()) >= spec.min_separation,
                        "seed {seed}: {p:?} and {q:?} too close horizontally"
                    );
                }
            }
        }
        // Every pair is connected on the raster; one pair per scene (rotating) is also
        // flown along its raster path and checked against parry3d's exact geometry.
        let free = FreeSpace::for_drone(&world, spec.drone_radius);
        for (i, (s, g)) in scene.starts.iter().zip(&scene.goals).enumerate() {
            assert!(
                free.connected((s.x, s.y), (g.x, g.y)),
                "seed {seed} drone {i}"
            );
        }
        let i = (seed % 8) as usize;
        let (s, g) = (scene.starts[i], scene.goals[i]);
        let path = free
            .path((s.x, s.y), (g.x, g.y))
            .expect("connected pairs have a path");
        let mut points = vec![(s.x, s.y)];
        points.extend(path);
        points.push((g.x, g.y));
        for w in points.windows(2) {
            let steps = ((w[1].0 - w[0].0).hypot(w[1].1 - w[0].1) / 0.25)
                .ceil()
                .max(1.0) as usize;
            for k in 0..=steps {
                let t = k as f32 / steps as f32;
                let p = Vec3::new(
                    w[0].0 + (w[1].0 - w[0].0) * t,
                    w[0].1 + (w[1].1 - w[0].1) * t,
                    s.z,
                );
                assert!(
                    !world.sphere_intersects(p, spec.drone_radius),
                    "{kind} {density} seed {seed} drone {i}: path point {p:?} collides"
                );
                paths_checked += 1;
            }
        }
    }
    eprintln!(
        "{kind} {density}: {SEEDS} scenes feasible, {paths_checked} path points checked, {:.2} ms per scene incl. checks",
        t0.elapsed().as_secs_f64() * 1e3 / SEEDS as f64
    );
}

#[test]
fn forest_25() {
    check(SceneKind::Forest, 0.25);
}

#[test]
fn forest_50() {
    check(SceneKind::Forest, 0.5);
}

#[test]
fn urban_25() {
    check(SceneKind::Urban, 0.25);
}

#[test]
fn urban_50() {
    check(SceneKind::Urban, 0.5);
}

#[test]
fn cluttered_25() {
    check(SceneKind::Cluttered, 0.25);
}

#[test]
fn cluttered_50() {
    check(SceneKind::Cluttered, 0.5);
}

#[test]
fn arena_size_is_configurable() {
    // A small arena cannot hold the urban street grid at 50%: that is refused, not faked.
    for (size, density) in [(40.0f32, 0.25f32), (150.0, 0.5)] {
        for kind in SceneKind::PAPER {
            let mut spec = SceneSpec::new(kind, density, 4, 3);
            spec.arena = swarmpilot_sitl::geometry::Arena::square(size);
            let s = generate(&spec).unwrap_or_else(|e| panic!("{kind} {size}: {e}"));
            let cells = ((size / 5.0) as usize).pow(2);
            let occupied: std::collections::BTreeSet<(i32, i32)> = s
                .obstacles
                .iter()
                .map(|o| ((o.centre().0 / 5.0) as i32, (o.centre().1 / 5.0) as i32))
                .collect();
            assert!(
                (occupied.len() as f32 / cells as f32 - density).abs() < 0.02,
                "{kind} {size}"
            );
            assert!(
                s.starts
                    .iter()
                    .chain(&s.goals)
                    .all(|p| p.x < size && p.y < size)
            );
        }
    }
}
