//! Resets and bad input: NaN actions repaired, auto-reset's final observations, absurd
//! sizes and unflyable dynamics refused.

use super::*;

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
