//! Simulator throughput: agent-steps per second with observations built.
//!
//! `cargo bench -p swarmpilot-sitl --bench step`; `tools/bench-report` turns the results
//! into docs/benchmarks.md. Groups:
//! - `per_core/drones/N`: one thread, Scene-II 50%, 16 rays, N drones per env;
//! - `per_core/rays/K`: one thread, 8 drones, K rays;
//! - `threads/all`: the same 8-drone, 16-ray batch on rayon's pool (all cores);
//! - `scan/*`: the range sensor alone, our closed form against parry3d's BVH ray casts on
//!   the same scene, points and rays (the in-run baseline).

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rand::Rng;
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::env::SceneSource;
use swarmpilot_sitl::geometry::RangeSensor;
use swarmpilot_sitl::rng;
use swarmpilot_sitl::scene::{SceneKind, SceneSpec, generate};
use swarmpilot_sitl::task::TaskConfig;
use swarmpilot_sitl::vec_env::VecEnv;

const ENVS: usize = 16;

fn batch(drones: usize, rays: usize, parallel: bool) -> (VecEnv, Vec<Vec<f32>>) {
    let task = TaskConfig {
        sensor: RangeSensor::new(rays, 10.0, true),
        ..TaskConfig::default()
    };
    let sources = vec![SceneSource::generated(SceneKind::Urban, 0.5); ENVS];
    let v = VecEnv::new(task, drones, sources, 1, parallel).expect("bench scenes generate");
    let mut r = rng::stream(7, 0);
    // A few action sets cycled, so the swarm wanders and episodes end and reset as in use.
    let actions = (0..16)
        .map(|_| {
            (0..ENVS * drones * 3)
                .map(|i| {
                    if i % 3 == 0 {
                        r.random_range(0.2..1.0)
                    } else {
                        r.random_range(-1.0..1.0)
                    }
                })
                .collect()
        })
        .collect();
    (v, actions)
}

fn run(
    c: &mut Criterion,
    group: &str,
    id: BenchmarkId,
    drones: usize,
    rays: usize,
    parallel: bool,
) {
    let (mut v, actions) = batch(drones, rays, parallel);
    let mut g = c.benchmark_group(group);
    g.throughput(Throughput::Elements((ENVS * drones) as u64));
    let mut k = 0;
    g.bench_function(id, |b| {
        b.iter(|| {
            k = (k + 1) % actions.len();
            v.step(&actions[k]).expect("step");
            black_box(&v.obs);
        })
    });
    g.finish();
}

fn sim(c: &mut Criterion) {
    for drones in [4, 8, 16, 64] {
        run(
            c,
            "per_core/drones",
            BenchmarkId::from_parameter(drones),
            drones,
            16,
            false,
        );
    }
    for rays in [8, 16, 32] {
        run(
            c,
            "per_core/rays",
            BenchmarkId::from_parameter(rays),
            8,
            rays,
            false,
        );
    }
    run(
        c,
        "threads",
        BenchmarkId::from_parameter("all"),
        8,
        16,
        true,
    );
}

fn scan(c: &mut Criterion) {
    let scene = generate(&SceneSpec::new(SceneKind::Urban, 0.5, 8, 1)).expect("scene");
    let world = scene.world();
    let sensor = RangeSensor::new(16, 10.0, false);
    let mut r = rng::stream(3, 0);
    let points: Vec<Vec3> = (0..256)
        .map(|_| {
            Vec3::new(
                r.random_range(5.0..95.0),
                r.random_range(5.0..95.0),
                -r.random_range(3.0..18.0),
            )
        })
        .filter(|p| !world.sphere_intersects(*p, 0.3))
        .collect();
    let mut g = c.benchmark_group("scan");
    g.throughput(Throughput::Elements(points.len() as u64));
    let mut out = vec![0.0f32; 16];
    g.bench_function("closed_form", |b| {
        b.iter(|| {
            for p in &points {
                world.scan(&sensor, *p, &mut out);
                black_box(&out);
            }
        })
    });
    g.bench_function("parry_bvh", |b| {
        b.iter(|| {
            for p in &points {
                for (k, o) in out.iter_mut().enumerate() {
                    let (dx, dy) = sensor.dir(k);
                    *o = world
                        .cast_ray(*p, Vec3::new(dx, dy, 0.0), 10.0)
                        .map_or(10.0, |h| h.1);
                }
                black_box(&out);
            }
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3)).sample_size(20);
    targets = sim, scan
}
criterion_main!(benches);
