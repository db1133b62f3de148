//! Environment behaviour: determinism, reward accounting, neighbours, goals, collisions, resets.

#![allow(clippy::unwrap_used)]

use std::sync::Arc;

use rand::Rng;
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::baseline::PotentialField;
use swarmpilot_sitl::dynamics::{ParamRanges, VehicleParams};
use swarmpilot_sitl::env::{SceneSource, Status, StepOut, SwarmEnv};
use swarmpilot_sitl::geometry::{Arena, Obstacle};
use swarmpilot_sitl::rng;
use swarmpilot_sitl::scene::{Scene, SceneKind};
use swarmpilot_sitl::task::{
    CollisionMode, DroneEpisode, Outcome, RewardTerms, TaskConfig, TokenLayout,
};
use swarmpilot_sitl::vec_env::VecEnv;

fn fixed_scene(obstacles: Vec<Obstacle>, starts: Vec<Vec3>, goals: Vec<Vec3>) -> Arc<Scene> {
    Arc::new(Scene {
        name: "test".into(),
        kind: None,
        density: None,
        seed: None,
        arena: Arena::default(),
        origin: Default::default(),
        obstacles,
        starts,
        goals,
    })
}

fn quiet_task() -> TaskConfig {
    let p = VehicleParams {
        noise_accel: 0.0,
        latency: 0.0,
        ..VehicleParams::default()
    };
    TaskConfig {
        dynamics: ParamRanges::fixed(p),
        ..TaskConfig::default()
    }
}

struct Buffers {
    obs: Vec<f32>,
    reward: Vec<f32>,
    terms: Vec<f32>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    active: Vec<u8>,
    final_obs: Vec<f32>,
}

impl Buffers {
    fn new(task: &TaskConfig, n: usize) -> Self {
        let s = task.step_obs_len();
        Self {
            obs: vec![0.0; n * s],
            reward: vec![0.0; n],
            terms: vec![0.0; n * 5],
            terminated: vec![0; n],
            truncated: vec![0; n],
            active: vec![0; n],
            final_obs: vec![0.0; n * s],
        }
    }

    fn out(&mut self) -> StepOut<'_> {
        StepOut {
            obs: &mut self.obs,
            reward: &mut self.reward,
            terms: &mut self.terms,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            active: &mut self.active,
            final_obs: &mut self.final_obs,
        }
    }
}

fn mixed_sources(m: usize) -> Vec<SceneSource> {
    let combos: Vec<SceneSource> = SceneKind::PAPER
        .iter()
        .flat_map(|&k| [0.25f32, 0.5].map(|d| SceneSource::generated(k, d)))
        .collect();
    (0..m).map(|i| combos[i % combos.len()].clone()).collect()
}

fn trajectory_hash(parallel: bool, seed: u64) -> u64 {
    let mut v = VecEnv::new(TaskConfig::default(), 6, mixed_sources(6), seed, parallel).unwrap();
    let mut r = rng::stream(99, 0);
    let mut actions = vec![0.0f32; 6 * 6 * 3];
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u32| {
        h ^= u64::from(x);
        h = h.wrapping_mul(0x0100_0000_01b3);
    };
    for _ in 0..400 {
        actions
            .iter_mut()
            .for_each(|a| *a = r.random_range(-1.0..1.0));
        v.step(&actions).unwrap();
        v.obs.iter().chain(&v.reward).for_each(|x| eat(x.to_bits()));
        v.env_done.iter().for_each(|&x| eat(u32::from(x)));
    }
    h
}

#[test]
fn same_seed_same_trajectory_any_thread_count() {
    let a = trajectory_hash(true, 5);
    assert_eq!(a, trajectory_hash(true, 5));
    assert_eq!(
        a,
        trajectory_hash(false, 5),
        "parallel and sequential stepping agree bit for bit"
    );
    assert_ne!(a, trajectory_hash(true, 6));
}

#[test]
fn reward_terms_sum_and_episode_records_add_up() {
    let task = TaskConfig {
        max_steps: 120,
        ..TaskConfig::default()
    };
    let mut v = VecEnv::new(task, 4, mixed_sources(6), 1, true).unwrap();
    let agents = 6 * 4;
    let mut returns = vec![0.0f64; agents];
    let mut penalty = vec![0.0f64; agents];
    let mut records: Vec<DroneEpisode> = Vec::new();
    let mut expected: Vec<(usize, f64, f64)> = Vec::new();
    let mut r = rng::stream(3, 0);
    let mut actions = vec![0.0f32; agents * 3];
    for _ in 0..300 {
        actions
            .iter_mut()
            .for_each(|a| *a = r.random_range(-1.0..1.0));
        v.step(&actions).unwrap();
        for a in 0..agents {
            let terms = &v.terms[a * 5..(a + 1) * 5];
            let sum: f32 = terms.iter().sum();
            assert!((sum - v.reward[a]).abs() < 1e-4, "terms sum to the total");
            assert!(terms[2] <= 0.0 && terms[4] <= 0.0 && terms[3] >= 0.0);
            if v.active[a] == 0 {
                assert_eq!(v.reward[a], 0.0, "inactive drones earn nothing");
            }
            returns[a] += f64::from(v.reward[a]);
            penalty[a] -= f64::from(terms[2]);
        }
        for e in 0..6 {
            if v.env_done[e] == 1 {
                for d in 0..4 {
                    let a = e * 4 + d;
                    expected.push((a, returns[a], penalty[a]));
                    returns[a] = 0.0;
                    penalty[a] = 0.0;
                }
            }
        }
        v.drain_episodes(&mut records);
    }
    assert!(
        records.len() >= 6 * 4 * 2,
        "every env finished at least two episodes"
    );
    // Records arrive per env in order; match them to our own sums.
    for (a, ret, pen) in expected {
        let (e, d) = (a / 4, a % 4);
        let rec = records.iter().find(|x| {
            x.env as usize == e
                && x.drone as usize == d
                && (f64::from(x.episode_return) - ret).abs() < 1e-2
        });
        let rec =
            rec.unwrap_or_else(|| panic!("no record for env {e} drone {d} with return {ret}"));
        assert!((f64::from(rec.collision_penalty) - pen).abs() < 1e-3);
        let parts = rec.progress + rec.goal - rec.collision_penalty + rec.free_space + rec.time;
        assert!((parts - rec.episode_return).abs() < 1e-2);
        assert!(rec.kind.is_some() && rec.density.is_some());
    }
}

#[test]
fn neighbours_are_nearest_first_padded_and_radius_limited() {
    let task = TaskConfig {
        neighbour_radius: 20.0,
        ..quiet_task()
    };
    let starts = vec![
        Vec3::new(50.0, 50.0, -10.0),
        Vec3::new(50.0, 60.0, -10.0), // 10 m
        Vec3::new(50.0, 47.0, -10.0), // 3 m
        Vec3::new(56.0, 50.0, -10.0), // 6 m
        Vec3::new(50.0, 80.0, -10.0), // 30 m: beyond the radius
    ];
    let goals = starts
        .iter()
        .map(|s| *s + Vec3::new(1.0, 0.0, 0.0) * 30.0)
        .collect();
    let scene = fixed_scene(vec![], starts.clone(), goals);
    let mut env =
        SwarmEnv::new(Arc::new(task.clone()), 5, SceneSource::Fixed(scene), 0, 0).unwrap();
    let d = task.layout().width();
    let mut obs = vec![0.0; 5 * task.step_obs_len()];
    env.write_obs(&mut obs);
    let ego0 = &obs[..task.step_obs_len()];
    assert_eq!(ego0[TokenLayout::IS_EGO], 1.0);
    let dists: Vec<f32> = (1..5).map(|s| ego0[s * d + TokenLayout::DIST]).collect();
    assert_eq!(&dists[..3], &[3.0, 6.0, 10.0]);
    // Slot 4 is padding: all zeros, valid = 0.
    assert!(ego0[4 * d..5 * d].iter().all(|&x| x == 0.0));
    // Relative position points from the ego to the neighbour.
    assert_eq!(
        &ego0[d + TokenLayout::REL_POS..d + TokenLayout::REL_POS + 3],
        &[0.0, -3.0, 0.0]
    );
    assert_eq!(ego0[d + TokenLayout::IS_EGO], 0.0);
    assert!(
        ego0[d + TokenLayout::RANGES..2 * d]
            .iter()
            .all(|&x| x == 0.0),
        "no ranges for neighbours"
    );
    // The far drone sees nobody within 20 m but drone 1 (20 m away exactly is in range).
    let ego4 = &obs[4 * task.step_obs_len()..];
    assert_eq!(ego4[d + TokenLayout::VALID], 1.0);
    assert_eq!(ego4[2 * d + TokenLayout::VALID], 0.0);
}

fn run_policy(env: &mut SwarmEnv, steps: usize) -> Vec<DroneEpisode> {
    let task = env.task().clone();
    let pf = PotentialField::default();
    let n = env.drones();
    let mut b = Buffers::new(&task, n);
    env.write_obs(&mut b.obs);
    let mut actions = vec![0.0; n * 3];
    let mut out = Vec::new();
    for _ in 0..steps {
        for (i, a) in actions.chunks_exact_mut(3).enumerate() {
            a.copy_from_slice(&pf.act(
                &task,
                &task.sensor,
                &b.obs[i * task.step_obs_len()..(i + 1) * task.step_obs_len()],
            ));
        }
        if env.step(&actions, b.out()).unwrap() {
            break;
        }
    }
    env.drain_episodes(&mut out);
    out
}

#[test]
fn potential_field_reaches_goals_in_open_space_and_around_an_obstacle() {
    let task = quiet_task();
    let starts = vec![Vec3::new(10.0, 30.0, -8.0), Vec3::new(10.0, 70.0, -8.0)];
    let goals = vec![Vec3::new(80.0, 30.0, -8.0), Vec3::new(80.0, 70.0, -12.0)];
    // One pillar squarely on drone 0's straight line.
    let pillar = Obstacle::Cylinder {
        x: 45.0,
        y: 30.0,
        radius: 2.0,
        height: 30.0,
    };
    let scene = fixed_scene(vec![pillar], starts, goals);
    let mut env = SwarmEnv::new(Arc::new(task), 2, SceneSource::Fixed(scene), 1, 0).unwrap();
    let recs = run_policy(&mut env, 600);
    assert_eq!(recs.len(), 2);
    for r in &recs {
        assert_eq!(r.outcome, Outcome::Reached, "{r:?}");
        assert_eq!(r.collisions_obstacle, 0, "{r:?}");
        let t = r.time_to_goal.unwrap();
        // 70 m at 5 m/s is 14 s; allow for acceleration and the detour.
        assert!(t > 13.0 && t < 25.0, "{t}");
        assert!(
            r.path_ratio() >= 1.0 && r.path_ratio() < 1.3,
            "{}",
            r.path_ratio()
        );
        assert!(r.goal == 100.0);
        assert!(
            r.episode_return > 200.0 && r.episode_return < 300.0,
            "{}",
            r.episode_return
        );
    }
}

#[test]
fn collisions_are_counted_once_per_contact_and_crash_mode_ends_the_drone() {
    let wall = Obstacle::Box {
        x: 30.0,
        y: 50.0,
        half_x: 0.5,
        half_y: 20.0,
        yaw: 0.0,
        height: 30.0,
    };
    let scene = fixed_scene(
        vec![wall],
        vec![Vec3::new(20.0, 50.0, -10.0)],
        vec![Vec3::new(40.0, 50.0, -10.0)],
    );
    for mode in [CollisionMode::Bounce, CollisionMode::Crash] {
        let task = TaskConfig {
            collision: mode,
            max_steps: 60,
            ..quiet_task()
        };
        let mut env = SwarmEnv::new(
            Arc::new(task.clone()),
            1,
            SceneSource::Fixed(scene.clone()),
            0,
            0,
        )
        .unwrap();
        let mut b = Buffers::new(&task, 1);
        let mut penalties = 0.0;
        let mut terminated = false;
        for _ in 0..60 {
            // Full speed north into the wall, then keep pushing.
            let ended = env.step(&[1.0, 0.0, 0.0], b.out()).unwrap();
            penalties -= b.terms[2];
            terminated |= b.terminated[0] == 1;
            let p = env.position(0);
            assert!(p.x <= 29.5 - 0.3 + 1e-3, "never inside the wall: {p:?}");
            if ended {
                break;
            }
        }
        let mut recs = Vec::new();
        env.drain_episodes(&mut recs);
        let r = recs[0];
        assert_eq!(
            r.collisions_obstacle, 1,
            "{mode:?}: one contact, however long it lasts"
        );
        assert!((penalties - 1.0).abs() < 1e-6);
        assert_eq!(r.collision_penalty, 1.0);
        match mode {
            CollisionMode::Bounce => assert_eq!(r.outcome, Outcome::TimedOut),
            CollisionMode::Crash => {
                assert!(terminated);
                assert_eq!(r.outcome, Outcome::Crashed);
                assert!(r.steps < 60);
            }
        }
    }
}

#[test]
fn drones_flying_head_on_collide_and_are_separated() {
    let task = TaskConfig {
        max_steps: 80,
        ..quiet_task()
    };
    let scene = fixed_scene(
        vec![],
        vec![Vec3::new(40.0, 50.0, -10.0), Vec3::new(60.0, 50.0, -10.0)],
        vec![Vec3::new(60.0, 50.0, -10.0), Vec3::new(40.0, 50.0, -10.0)],
    );
    let mut env =
        SwarmEnv::new(Arc::new(task.clone()), 2, SceneSource::Fixed(scene), 0, 0).unwrap();
    let mut b = Buffers::new(&task, 2);
    for _ in 0..40 {
        env.step(&[1.0, 0.0, 0.0, -1.0, 0.0, 0.0], b.out()).unwrap();
        let gap = env.position(0).distance(env.position(1));
        assert!(
            gap >= 0.6 - 1e-3,
            "spheres never overlap after a step: {gap}"
        );
    }
    env.step(&[0.0; 6], b.out()).unwrap();
    let mut env2 = env;
    let mut recs = Vec::new();
    while recs.is_empty() {
        env2.step(&[0.0; 6], b.out()).unwrap();
        env2.drain_episodes(&mut recs);
    }
    for r in &recs {
        assert_eq!(r.collisions_drone, 1, "{r:?}");
        assert!(
            r.min_separation < 0.61 && r.min_separation > 0.3,
            "{}",
            r.min_separation
        );
    }
}

#[test]
fn nan_actions_are_repaired_counted_and_never_reach_the_state() {
    let task = TaskConfig {
        max_steps: 30,
        ..TaskConfig::default()
    };
    let mut v = VecEnv::new(task, 3, mixed_sources(2), 4, false).unwrap();
    let mut actions = vec![f32::NAN; 2 * 3 * 3];
    actions[0] = f32::INFINITY;
    let mut recs = Vec::new();
    for _ in 0..30 {
        v.step(&actions).unwrap();
        assert!(v.obs.iter().all(|x| x.is_finite()));
        assert!(v.reward.iter().all(|x| x.is_finite()));
    }
    v.drain_episodes(&mut recs);
    assert_eq!(recs.len(), 6);
    assert!(recs.iter().all(|r| r.repaired_actions == 30));
}

#[test]
fn auto_reset_writes_final_obs_and_starts_a_new_episode() {
    let task = TaskConfig {
        max_steps: 10,
        ..TaskConfig::default()
    };
    let mut v = VecEnv::new(task, 2, mixed_sources(3), 8, true).unwrap();
    let first_scene = v.envs()[0].scene().clone();
    for step in 1..=10 {
        v.step(&[0.3; 3 * 2 * 3]).unwrap();
        if step < 10 {
            assert!(v.env_done.iter().all(|&d| d == 0));
        }
    }
    assert!(v.env_done.iter().all(|&d| d == 1));
    assert!(v.truncated.iter().all(|&t| t == 1));
    assert!(
        v.envs()
            .iter()
            .all(|e| e.step_in_episode() == 0 && e.episode() == 1)
    );
    assert_ne!(
        v.envs()[0].scene(),
        &first_scene,
        "a new scene for the new episode"
    );
    assert_ne!(v.final_obs, v.obs);
    // The new episode's first observation carries no previous action or reward.
    let s = v.step_obs_len();
    for a in 0..6 {
        let ego = &v.obs[a * s..];
        assert_eq!(
            &ego[TokenLayout::LAST_ACTION..TokenLayout::LAST_REWARD + 1],
            &[0.0; 4]
        );
        let fin = &v.final_obs[a * s..];
        assert!((fin[TokenLayout::LAST_ACTION] - 0.3).abs() < 1e-6);
    }
    assert!(
        v.envs()
            .iter()
            .all(|e| (0..2).all(|i| e.status(i) == Status::Flying))
    );
    let mut recs = Vec::new();
    v.drain_episodes(&mut recs);
    assert_eq!(recs.len(), 6);
    assert!(
        recs.iter()
            .all(|r| r.outcome == Outcome::TimedOut && r.steps == 10)
    );
    let _ = RewardTerms::NAMES;
}

#[test]
fn absurd_sizes_are_refused_before_anything_is_sized_by_them() {
    // A task file's sizes, each far past any trained task: the field is named.
    for (text, field) in [
        ("neighbours = 18446744073709551615", "neighbours"),
        ("neighbours = 4096", "neighbours"),
        ("history = 1000000", "history"),
        ("substeps = 1000000000000", "substeps"),
        // 4096 tokens of 1,000-odd floats each: a gigabyte a batch and more per rollout.
        (
            "neighbours = 4095\n[sensor]\nrays = 1024\nmax_range = 20.0\nwalls = false",
            "neighbours",
        ),
    ] {
        let task: TaskConfig = toml::from_str(text).unwrap();
        assert_eq!(task.validate().unwrap_err().0, field, "{text}");
    }
    // The sensor refuses its ray count as it is read (its rays are laid out then).
    let rays = "[sensor]\nrays = 1099511627776\nmax_range = 20.0\nwalls = false";
    let e = toml::from_str::<TaskConfig>(rays).unwrap_err();
    assert!(e.to_string().contains("rays: must be 1 to 1024"), "{e}");
    // A batch of environments: refused by its size, before a source is built for each.
    let e = swarmpilot_sitl::vec_env::check_size(1 << 40, 8).unwrap_err();
    assert!(e.to_string().contains("at most 65536 agents"), "{e}");
    let e = VecEnv::new(quiet_task(), 8, mixed_sources(8193), 0, false)
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("8193 environments x 8 drones"),
        "{e}"
    );
}

#[test]
fn dynamics_and_rewards_no_drone_could_fly_are_refused_naming_the_field() {
    let refused = |f: &dyn Fn(&mut TaskConfig), field: &str| {
        let mut t = TaskConfig::default();
        f(&mut t);
        assert_eq!(t.validate().map_err(|e| e.0), Err(field));
    };
    // An infinite bound panicked the draw; a NaN or a gust of 1e30 reached every
    // observation and reward, and a trainer on them finished with NaN losses.
    refused(&|t| t.dynamics.tau = (0.1, f32::INFINITY), "dynamics.tau");
    refused(&|t| t.dynamics.tau = (0.0, 0.0), "dynamics.tau");
    refused(&|t| t.dynamics.tau = (0.5, 0.1), "dynamics.tau");
    refused(
        &|t| t.dynamics.latency = (f32::NAN, f32::NAN),
        "dynamics.latency",
    );
    refused(
        &|t| t.dynamics.noise_accel = (1e30, 1e30),
        "dynamics.noise_accel",
    );
    refused(&|t| t.dynamics.base.drag = f32::NAN, "dynamics.base.drag");
    refused(
        &|t| t.dynamics.base.pos_gain = f32::INFINITY,
        "dynamics.base.pos_gain",
    );
    refused(&|t| t.reward.progress = f32::NAN, "reward.progress");
    refused(&|t| t.reward.goal = f32::INFINITY, "reward.goal");
    // What the contract flies is within all of it.
    assert!(TaskConfig::default().validate().is_ok());
    assert!(quiet_task().validate().is_ok());
}
