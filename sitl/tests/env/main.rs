//! Environment behaviour: determinism, reward accounting and neighbours here; goals and
//! collisions (`flight`); resets and bad input (`input`).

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

mod flight;
mod input;
