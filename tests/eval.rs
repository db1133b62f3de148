//! `swarmpilot eval`: metrics on hand-built episodes, intervals over episodes, the classical
//! reference flown fairly, determinism across thread counts, and a real model end to end.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use indicatif::ProgressBar;
use swarmpilot::eval::{self, Cell, Controller, EvalReport, EvalSettings};
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::baseline::PotentialField;
use swarmpilot_sitl::dynamics::{ParamRanges, VehicleParams};
use swarmpilot_sitl::geometry::{Arena, Obstacle};
use swarmpilot_sitl::scene::{Scene, SceneKind};
use swarmpilot_sitl::task::{DroneEpisode, Estimate, Outcome, Summary, TaskConfig, t_975};

fn tiny_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models/tiny-dtppo")
}

fn settings(
    controller: Controller,
    cells: Vec<Cell>,
    episodes: usize,
    drones: usize,
) -> EvalSettings {
    EvalSettings {
        controller,
        cells,
        episodes,
        drones,
        seed: 7,
        threads: 2,
        batch_episodes: 1,
        task: TaskConfig::default(),
    }
}

fn run(s: &EvalSettings) -> EvalReport {
    eval::run(s, &ProgressBar::hidden()).unwrap_or_else(|e| panic!("{e}"))
}

/// Dynamics without gusts or latency, so a scripted geometry stays exact.
fn quiet_task() -> TaskConfig {
    TaskConfig {
        dynamics: ParamRanges::fixed(VehicleParams {
            noise_accel: 0.0,
            latency: 0.0,
            ..VehicleParams::default()
        }),
        ..TaskConfig::default()
    }
}

fn scene(obstacles: Vec<Obstacle>, starts: Vec<Vec3>, goals: Vec<Vec3>) -> Arc<Scene> {
    Arc::new(Scene {
        name: "hand-built".into(),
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

/// Four points 10 m apart on a line, 8 m up.
fn four_in_a_row() -> Vec<Vec3> {
    (0..4)
        .map(|i| Vec3::new(20.0 + 10.0 * i as f32, 50.0, -8.0))
        .collect()
}

fn episode(outcome: Outcome, ret: f32, obstacle: u32, drone: u32, steps: u32) -> DroneEpisode {
    DroneEpisode {
        env: 0,
        episode: 0,
        drone: 0,
        kind: None,
        density: None,
        scene_seed: None,
        outcome,
        steps,
        episode_return: ret,
        progress: ret,
        goal: 0.0,
        collision_penalty: (obstacle + drone) as f32,
        free_space: 0.01 * steps as f32,
        time: -0.05 * steps as f32,
        collisions_obstacle: obstacle,
        collisions_drone: drone,
        time_to_goal: (outcome == Outcome::Reached).then_some(steps as f32 * 0.1),
        path_length: 60.0,
        straight_line: 50.0,
        min_separation: 2.0 + steps as f32 / 100.0,
        repaired_actions: 0,
    }
}

#[test]
fn metrics_of_hand_built_episodes() {
    use Outcome::*;
    // Episode A: two drones arrive (one after touching a tree), one times out after
    // touching another drone twice. Episode B: one arrives cleanly, one touches both.
    let a = [
        episode(Reached, 200.0, 0, 0, 100),
        episode(Reached, 180.0, 1, 0, 200),
        episode(TimedOut, 20.0, 0, 2, 600),
    ];
    let b = [
        episode(Reached, 240.0, 0, 0, 300),
        episode(TimedOut, -10.0, 3, 1, 600),
    ];
    let s = Summary::of_episodes(&[&a, &b]);
    assert_eq!(s.drone_episodes, 5);
    // Average transfer reward: the mean return per drone.
    assert!((s.episode_return.mean - 630.0 / 5.0).abs() < 1e-9);
    // Collision penalty per drone: (0 + 1 + 2 + 0 + 4) / 5.
    assert!((s.collision_penalty.mean - 7.0 / 5.0).abs() < 1e-9);
    assert!((s.free_space.mean - 0.01 * 1800.0 / 5.0).abs() < 1e-6);
    // Success rate 3/5; obstacle and drone contacts counted separately, per drone.
    assert!((s.success_rate.mean - 0.6).abs() < 1e-12);
    assert!((s.obstacle_collision_rate.mean - 0.4).abs() < 1e-12);
    assert!((s.drone_collision_rate.mean - 0.4).abs() < 1e-12);
    // Time to goal and path ratio over the three that arrived only.
    assert_eq!(s.time_to_goal.n, 3);
    assert!((s.time_to_goal.mean - 20.0).abs() < 1e-5);
    assert_eq!(s.path_ratio.n, 3);
    assert!((s.path_ratio.mean - 1.2).abs() < 1e-6);
    assert!((s.min_separation.mean - (2.0 + 1800.0 / 500.0)).abs() < 1e-6);
    // The means are the pooled ones, whatever the grouping.
    let flat: Vec<DroneEpisode> = a.iter().chain(&b).copied().collect();
    let pooled = Summary::of(&flat);
    for (x, y) in s.estimates().iter().zip(pooled.estimates()) {
        assert!((x.mean - y.mean).abs() < 1e-9 && x.n == y.n);
    }
    // The success-rate interval is over the two episodes: sums 2 and 1 of counts 3 and 2
    // around 0.6 leave residuals 0.2 and -0.2; var = 2 * 0.08 / 25.
    let want = t_975(1) * (2.0f64 * 0.08 / 25.0).sqrt();
    assert!(
        (s.success_rate.ci95 - want).abs() < 1e-9,
        "{}",
        s.success_rate.ci95
    );
}

#[test]
fn intervals_shrink_with_episodes_and_hold_the_truth() {
    // Many copies of the same two episodes: the interval narrows like 1 / sqrt(episodes)
    // around the same mean.
    let good = [episode(Outcome::Reached, 250.0, 0, 0, 200); 4];
    let bad = [episode(Outcome::TimedOut, 50.0, 2, 0, 600); 4];
    let groups =
        |k: usize| -> Vec<&[DroneEpisode]> { (0..k).flat_map(|_| [&good[..], &bad[..]]).collect() };
    let (small, large) = (
        Summary::of_episodes(&groups(4)),
        Summary::of_episodes(&groups(64)),
    );
    assert!((small.episode_return.mean - 150.0).abs() < 1e-9);
    assert!((large.episode_return.mean - 150.0).abs() < 1e-9);
    // sd of the episode means is 100 * sqrt(k2 / (k2 - 1)); half-width t * sd / sqrt(k2).
    for (s, k2) in [(small, 8.0f64), (large, 128.0)] {
        let want = t_975(k2 as usize - 1) * 100.0 * (k2 / (k2 - 1.0)).sqrt() / k2.sqrt();
        assert!((s.episode_return.ci95 - want).abs() < 1e-6, "{k2}");
    }
    assert!(large.episode_return.ci95 < small.episode_return.ci95 / 3.0);
    let e = Estimate::clustered([vec![1.0; 3], vec![1.0; 3]]);
    assert_eq!((e.mean, e.ci95), (1.0, 0.0), "no spread, no width");
}

#[test]
fn potential_field_reaches_every_goal_in_an_obstacle_free_scene() {
    let cells = vec![Cell::generated(SceneKind::Empty, 0.0, Arena::default())];
    let pf = run(&settings(
        Controller::PotentialField(PotentialField::default()),
        cells.clone(),
        6,
        8,
    ));
    let s = &pf.cells[0].summary;
    assert_eq!(s.drone_episodes, 48);
    assert_eq!(s.success_rate.mean, 1.0, "{}", pf.markdown());
    assert_eq!(s.obstacle_collision_rate.mean, 0.0);
    assert!(s.path_ratio.mean < 1.15, "{}", s.path_ratio.mean);
    // 90-odd metres at up to 5 m/s.
    assert!(
        s.time_to_goal.mean > 15.0 && s.time_to_goal.mean < 35.0,
        "{}",
        s.time_to_goal.mean
    );
    assert!(
        s.episode_return.mean > 200.0,
        "a clean arrival returns a few hundred: {}",
        s.episode_return.mean
    );
    // The same episodes without a controller go nowhere: the metrics tell them apart.
    let zero = run(&settings(Controller::Zero, cells, 6, 8));
    let z = &zero.cells[0].summary;
    assert_eq!(z.success_rate.mean, 0.0);
    assert!(z.time_to_goal.mean.is_nan() && z.time_to_goal.n == 0);
    assert!(
        z.episode_return.mean < 0.0,
        "time cost only: {}",
        z.episode_return.mean
    );
}

#[test]
fn potential_field_flies_around_a_single_obstacle_without_touching_it() {
    let start = Vec3::new(10.0, 50.0, -8.0);
    let goal = Vec3::new(90.0, 50.0, -8.0);
    // A 2 m pillar squarely on the straight line, taller than the flight band.
    let pillar = Obstacle::Cylinder {
        x: 50.0,
        y: 50.0,
        radius: 2.0,
        height: 30.0,
    };
    let cell = Cell::fixed("pillar", scene(vec![pillar], vec![start], vec![goal]));
    let mut s = settings(
        Controller::PotentialField(PotentialField::default()),
        vec![cell],
        32,
        1,
    );
    let r = run(&s);
    let c = &r.cells[0];
    assert_eq!(c.summary.success_rate.mean, 1.0, "{}", r.markdown());
    assert_eq!(c.summary.obstacle_collision_rate.mean, 0.0);
    for e in &c.records {
        assert_eq!(e.collisions_obstacle, 0, "{e:?}");
        // It went around, not through: a detour, but a short one.
        assert!(
            e.path_ratio() > 1.0 && e.path_ratio() < 1.3,
            "{}",
            e.path_ratio()
        );
    }
    // Without the pillar, the same flights are straighter.
    let open = Cell::fixed("open", scene(vec![], vec![start], vec![goal]));
    s.cells = vec![open];
    let straight = run(&s);
    assert!(
        straight.cells[0].summary.path_ratio.mean < c.summary.path_ratio.mean,
        "{} vs {}",
        straight.cells[0].summary.path_ratio.mean,
        c.summary.path_ratio.mean
    );
}

#[test]
fn minimum_separation_is_the_closest_approach_of_hovering_drones() {
    // Three hovering drones 10 m and 7 m apart on a line: drone 0's nearest is 10 m away,
    // drones 1 and 2 are 7 m apart.
    let starts = vec![
        Vec3::new(50.0, 40.0, -8.0),
        Vec3::new(50.0, 50.0, -8.0),
        Vec3::new(50.0, 57.0, -8.0),
    ];
    let goals = vec![
        Vec3::new(10.0, 10.0, -8.0),
        Vec3::new(10.0, 50.0, -8.0),
        Vec3::new(10.0, 90.0, -8.0),
    ];
    let cell = Cell::fixed("hover", scene(vec![], starts, goals));
    let mut s = settings(Controller::Zero, vec![cell], 2, 3);
    s.task = TaskConfig {
        max_steps: 50,
        ..quiet_task()
    };
    let r = run(&s);
    let c = &r.cells[0];
    let seps: Vec<f32> = c.records[..3].iter().map(|e| e.min_separation).collect();
    for (got, want) in seps.iter().zip([10.0, 7.0, 7.0]) {
        assert!((got - want).abs() < 0.05, "{seps:?}");
    }
    assert!((c.closest_approach - 7.0).abs() < 0.05);
    assert!((c.summary.min_separation.mean - 8.0).abs() < 0.05);
}

fn fingerprint(r: &EvalReport) -> (String, String) {
    let cells: Vec<String> = r
        .cells
        .iter()
        .map(|c| serde_json::to_string(&c.summary).unwrap())
        .collect();
    (r.episodes_csv(), cells.join("\n"))
}

#[test]
fn results_depend_on_the_seed_not_the_thread_count_or_the_batch() {
    let cells = vec![
        Cell::generated(SceneKind::Forest, 0.25, Arena::default()),
        Cell::generated(SceneKind::Urban, 0.5, Arena::default()),
    ];
    for controller in [
        Controller::PotentialField(PotentialField::default()),
        Controller::Random,
    ] {
        let mut s = settings(controller, cells.clone(), 3, 4);
        s.threads = 1;
        let one = run(&s);
        s.threads = 2;
        let two = run(&s);
        assert_eq!(fingerprint(&one), fingerprint(&two));
        // Episodes of different lengths in lockstep: a slot refills while the other flies.
        s.batch_episodes = 2;
        let paired = run(&s);
        assert_eq!(fingerprint(&one), fingerprint(&paired));
        assert_eq!(paired.throughput.batch_episodes, 2);
        assert_eq!(one.cells[0].records.len(), 12);
        s.seed += 1;
        assert_ne!(
            fingerprint(&one),
            fingerprint(&run(&s)),
            "another seed, other episodes"
        );
    }
    // A cell flies the same episodes whichever cells run beside it.
    let alone = run(&settings(
        Controller::PotentialField(PotentialField::default()),
        cells[1..].to_vec(),
        3,
        4,
    ));
    let both = run(&settings(
        Controller::PotentialField(PotentialField::default()),
        cells,
        3,
        4,
    ));
    let csv = |r: &EvalReport, c: usize| {
        r.cells[c]
            .records
            .iter()
            .map(|e| (e.scene_seed, e.steps, e.episode_return.to_bits()))
            .collect::<Vec<_>>()
    };
    assert_eq!(csv(&alone, 0), csv(&both, 1));
}

#[test]
fn the_tiny_model_flies_end_to_end_through_tract_deterministically() {
    let cells = vec![Cell::generated(SceneKind::Forest, 0.25, Arena::default())];
    let mut s = settings(Controller::Model(tiny_model()), cells, 2, 4);
    s.task.max_steps = 40;
    s.threads = 1;
    let one = run(&s);
    s.threads = 2;
    let two = run(&s);
    assert_eq!(fingerprint(&one), fingerprint(&two));
    s.threads = 1;
    s.batch_episodes = 2;
    let paired = run(&s);
    assert_eq!(paired.throughput.batch_episodes, 2);
    assert_eq!(fingerprint(&one), fingerprint(&paired));
    assert_eq!(
        one.card.as_ref().map(|c| c.name.as_str()),
        Some("tiny-dtppo")
    );
    let c = &one.cells[0];
    assert_eq!(c.records.len(), 8);
    let m = &c.summary;
    for e in [
        m.episode_return,
        m.collision_penalty,
        m.free_space,
        m.min_separation,
    ] {
        assert!(e.mean.is_finite() && e.ci95.is_finite(), "{e:?}");
    }
    for rate in [
        m.success_rate,
        m.obstacle_collision_rate,
        m.drone_collision_rate,
    ] {
        assert!((0.0..=1.0).contains(&rate.mean), "{rate:?}");
    }
    assert!(m.time_to_goal.n == 0 || m.time_to_goal.mean.is_finite());
    // The policy's actions moved the drones (the zero policy's would not have).
    assert!(
        c.records.iter().all(|e| e.path_length > 0.5),
        "{:?}",
        c.records
    );
    assert!(c.records.iter().all(|e| e.repaired_actions == 0));
    assert!(c.agent_steps > 0 && one.throughput.agent_steps_per_s > 0.0);
}

#[test]
fn a_cached_step_model_flies_the_same_episodes_in_lockstep() {
    // Each drone's key/value cache is its own: an episode starting in one slot while the
    // other's flies on resets only that slot's drones. The first cell's drones start on
    // their goals, so its episodes end at once and the slots go out of step.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models/tiny-dtppo-causal");
    let at = four_in_a_row();
    let cells = vec![
        Cell::fixed("arrived", scene(vec![], at.clone(), at)),
        Cell::generated(SceneKind::Urban, 0.5, Arena::default()),
    ];
    let mut s = settings(Controller::Model(dir), cells, 3, 4);
    s.task.max_steps = 40;
    s.threads = 1;
    let alone = run(&s);
    let steps = |c: usize| {
        alone.cells[c]
            .records
            .iter()
            .map(|r| r.steps)
            .max()
            .unwrap()
    };
    assert!(steps(0) < 5 && steps(1) > 20, "{} {}", steps(0), steps(1));
    s.batch_episodes = 2;
    assert_eq!(fingerprint(&alone), fingerprint(&run(&s)));
}

#[test]
fn a_drone_that_stops_flying_gives_its_row_to_the_next_episode() {
    // Three of four drones start on their goals and arrive at once; the fourth hovers until
    // the step limit. Six episodes in a batch of four episodes' rows: the rows the arrivals
    // give back start the last two at once, so all six fly in one episode's time, where
    // slots held by whole episodes would need two.
    let at = four_in_a_row();
    let mut goals = at.clone();
    goals[3].y += 40.0;
    let cells = vec![Cell::fixed("stragglers", scene(vec![], at, goals))];
    let mut s = settings(Controller::Zero, cells, 6, 4);
    s.task.max_steps = 40;
    s.threads = 1;
    let alone = run(&s);
    s.batch_episodes = 4;
    let shared = run(&s);
    assert_eq!(fingerprint(&alone), fingerprint(&shared));
    let c = &shared.cells[0];
    assert_eq!(
        c.records
            .iter()
            .filter(|r| r.outcome == Outcome::TimedOut)
            .count(),
        6
    );
    let rows = shared.throughput.policy_rows;
    // 40 steps of the stragglers, the few the arrivals take, 16 rows each.
    assert!(rows <= 45 * 16, "{rows} rows computed");
    assert_eq!(alone.throughput.policy_rows, 6 * 40 * 4);
}

fn swarmpilot(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_swarmpilot"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn the_command_writes_json_csv_and_markdown_and_refuses_bad_models() {
    let dir = std::env::temp_dir().join(format!("swarmpilot-eval-{}", std::process::id()));
    let out = swarmpilot(&[
        "eval",
        "--model",
        "zero",
        "--scenes",
        "forest,urban",
        "--densities",
        "25",
        "--episodes",
        "2",
        "--drones",
        "2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("| Scene-I forest | 25% |"), "{stdout}");
    assert!(stdout.contains("| Scene-II urban | 25% |"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap();
    assert_eq!(json["cells"].as_array().unwrap().len(), 2);
    assert_eq!(json["cells"][0]["summary"]["success_rate"]["mean"], 0.0);
    let summary = std::fs::read_to_string(dir.join("summary.csv")).unwrap();
    assert_eq!(summary.lines().count(), 3);
    assert!(summary.starts_with("scene,kind,density,episodes,drone_episodes,episode_return_mean"));
    let episodes = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    assert_eq!(episodes.lines().count(), 1 + 2 * 2 * 2);
    assert_eq!(
        std::fs::read_to_string(dir.join("eval.md")).unwrap(),
        stdout
    );
    let _ = std::fs::remove_dir_all(&dir);

    // A folder without a model card (a training checkpoint), and the MAVLink path.
    let out = swarmpilot(&["eval", "--model", "/nonexistent/dtppo", "--episodes", "1"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("neither a model folder"), "{err}");
    let out = swarmpilot(&["eval", "--model", "zero", "--via-mavlink", "1"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("built-in controllers run on the core only")
    );
}

#[test]
fn via_mavlink_flies_the_same_episode_through_the_sitl_and_the_daemon() {
    // One episode of 2 drones in a small forest, on the core and end to end over loopback.
    let dir = std::env::temp_dir().join(format!("swarmpilot-eval-mav-{}", std::process::id()));
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo");
    let out = swarmpilot(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--scenes",
        "forest",
        "--densities",
        "25",
        "--arena",
        "40",
        "--drones",
        "2",
        "--episodes",
        "1",
        "--via-mavlink",
        "1",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = std::fs::read_to_string(dir.join("via-mavlink/comparison.md")).unwrap();
    assert!(
        table.contains("| core |") && table.contains("| MAVLink |"),
        "{table}"
    );
    let core: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap();
    let mav: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("via-mavlink/eval.json")).unwrap())
            .unwrap();
    assert_eq!(mav["episodes_per_cell"], 1);
    let cell = &mav["cells"][0];
    assert_eq!(cell["summary"]["drone_episodes"], 2);
    assert!(
        cell["agent_steps"].as_u64().unwrap() > 50,
        "the drones flew under the policy"
    );
    // Both backends fly this easy episode to the goals, and the daemon's reward bookkeeping
    // (the contract's terms, from telemetry) pays the goal bonus as the core does.
    for r in [&core, &mav] {
        let s = &r["cells"][0]["summary"];
        assert_eq!(s["success_rate"]["mean"], 1.0, "{s}");
        assert!(s["episode_return"]["mean"].as_f64().unwrap() > 100.0, "{s}");
    }
    let episodes = std::fs::read_to_string(dir.join("via-mavlink/episodes.csv")).unwrap();
    assert_eq!(episodes.lines().count(), 1 + 2);
    // Drone by drone, the daemon's bookkeeping (from telemetry) against the core's (from
    // the simulator's state) for the same episode: the same straight line and goal bonus,
    // a penalty only with a contact, and the progress term the same up to where within the goal
    // radius each stopped and where each took over from take-off (the daemon's flight
    // starts at take-off altitude above a ground start). A term read from the wrong field
    // or frame fails these.
    let rows = |path: &Path| -> Vec<std::collections::HashMap<String, String>> {
        let text = std::fs::read_to_string(path).unwrap();
        let mut lines = text.lines();
        let head: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
        lines
            .map(|l| {
                head.iter()
                    .cloned()
                    .zip(l.split(',').map(String::from))
                    .collect()
            })
            .collect()
    };
    let (core_rows, mav_rows) = (
        rows(&dir.join("episodes.csv")),
        rows(&dir.join("via-mavlink/episodes.csv")),
    );
    let f = |r: &std::collections::HashMap<String, String>, k: &str| -> f64 {
        r[k].parse().unwrap_or_else(|_| panic!("{k}: {}", r[k]))
    };
    for (c, m) in core_rows.iter().zip(&mav_rows) {
        assert_eq!(c["drone"], m["drone"]);
        assert_eq!(
            (c["outcome"].as_str(), m["outcome"].as_str()),
            ("reached", "reached")
        );
        assert_eq!(f(c, "goal"), f(m, "goal"), "goal bonus: {c:?} {m:?}");
        // Contacts differ (the shield flies the MAVLink drones), but each backend pays a
        // penalty exactly when it counts a contact (through MAVLink the SITL's physics
        // counts them, the daemon pays them from telemetry); the shielded flight touches
        // nothing.
        for r in [c, m] {
            let contacts = f(r, "collisions_obstacle") + f(r, "collisions_drone");
            assert_eq!(f(r, "collision_penalty") == 0.0, contacts == 0.0, "{r:?}");
        }
        assert_eq!(
            f(m, "collisions_obstacle") + f(m, "collisions_drone"),
            0.0,
            "{m:?}"
        );
        let line = f(c, "straight_line");
        assert!(
            (line - f(m, "straight_line")).abs() < 1.5,
            "straight line: {c:?} {m:?}"
        );
        // progress = w (d_start - d_end): w per metre from the core's own row.
        let w = f(c, "progress") / line;
        let gap = (f(c, "progress") - f(m, "progress")).abs() / w;
        assert!(
            gap < 1.5,
            "progress differs by {gap:.2} m of distance: {c:?} {m:?}"
        );
        let (tc, tm) = (f(c, "time") / f(c, "steps"), f(m, "time") / f(m, "steps"));
        assert!((tc - tm).abs() < 1e-4, "time term per step: {tc} vs {tm}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A 60 m map with a row of pillars across the middle, and `drones` start/goal pairs (none:
/// a map for `eval` to place drones on).
fn map_file(dir: &Path, name: &str, drones: &[([f32; 3], [f32; 3])]) -> PathBuf {
    let mut t = String::from(
        "format = 1\nname = \"site\"\n\n[arena]\nsize_x = 60.0\nsize_y = 60.0\nfloor = 2.0\nceiling = 20.0\n",
    );
    for e in [10.0, 25.0, 40.0] {
        t += &format!(
            "\n[[obstacles]]\nshape = \"cylinder\"\nx = 30.0\ny = {e}\nradius = 1.5\nheight = 25.0\n"
        );
    }
    for (s, g) in drones {
        t += &format!("\n[[drones]]\nstart = {s:?}\ngoal = {g:?}\n");
    }
    let path = dir.join(name);
    std::fs::write(&path, t).unwrap();
    path
}

fn cells(out: &Path) -> Vec<serde_json::Value> {
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    r["cells"].as_array().unwrap().clone()
}

/// Every row of OUT/episodes.csv with its value in column `name`.
fn episode_column(out: &Path, name: &str) -> Vec<(String, String)> {
    let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let at = head.iter().position(|h| *h == name).unwrap();
    csv.lines()
        .skip(1)
        .map(|l| (l.to_string(), l.split(',').nth(at).unwrap().to_string()))
        .collect()
}

#[test]
fn eval_flies_a_users_scene_files_with_their_drones_or_drones_it_places() {
    let dir = std::env::temp_dir().join(format!("swarmpilot-eval-files-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let own = map_file(
        &dir,
        "yard.toml",
        &[
            ([5.0, 20.0, 6.0], [55.0, 20.0, 6.0]),
            ([5.0, 35.0, 6.0], [55.0, 35.0, 6.0]),
        ],
    );
    let bare = map_file(&dir, "field.toml", &[]);
    let out = dir.join("own");
    let run = |args: &[&str]| {
        let o = swarmpilot(args);
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        (o.status.success(), text)
    };
    let own_s = own.to_str().unwrap();
    let (ok, text) = run(&[
        "eval",
        "--model",
        "potential-field",
        "--scene-file",
        own_s,
        "--episodes",
        "3",
        "--threads",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{text}");
    // The file's own two drones (no --drones needed), as the only row: no generated cells.
    let c = cells(&out);
    assert_eq!(c.len(), 1, "{c:?}");
    assert_eq!(c[0]["scene"], "yard");
    assert_eq!(c[0]["summary"]["drone_episodes"], 6);
    assert_eq!(c[0]["summary"]["success_rate"]["mean"], 1.0, "{text}");
    // The same starts every episode: every episode's straight line is the file's.
    for (l, d) in episode_column(&out, "straight_line") {
        let d: f32 = d.parse().unwrap();
        assert!(
            (d - 49.0).abs() < 0.01,
            "50 m less the 1 m goal radius: {l}"
        );
    }

    // A folder: the map without drones gets three placed per episode, different each
    // episode, beside the generated forest row asked for.
    let out = dir.join("folder");
    std::fs::remove_file(&own).unwrap();
    let (ok, text) = run(&[
        "eval",
        "--model",
        "potential-field",
        "--scene-file",
        dir.to_str().unwrap(),
        "--scenes",
        "forest",
        "--densities",
        "25",
        "--drones",
        "3",
        "--episodes",
        "3",
        "--threads",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{text}");
    let c = cells(&out);
    let labels: Vec<&str> = c.iter().map(|c| c["scene"].as_str().unwrap()).collect();
    assert_eq!(labels, ["forest 25%", "field"], "{c:?}");
    assert_eq!(c[1]["summary"]["drone_episodes"], 9);
    let lines: std::collections::HashSet<String> = episode_column(&out, "straight_line")
        .into_iter()
        .filter(|(l, _)| l.contains("field"))
        .map(|(_, d)| d)
        .collect();
    assert!(
        lines.len() > 3,
        "placed starts and goals differ between episodes: {lines:?}"
    );

    // Bad input: a drone count that disagrees, and a malformed file named with its line.
    let own = map_file(&dir, "yard.toml", &[([5.0, 20.0, 6.0], [55.0, 20.0, 6.0])]);
    let (ok, text) = run(&[
        "eval",
        "--model",
        "zero",
        "--scene-file",
        own.to_str().unwrap(),
        "--drones",
        "4",
    ]);
    assert!(
        !ok && text.contains("yard.toml: the scene places 1 drones, but --drones is 4"),
        "{text}"
    );
    std::fs::write(&bare, "format = 1\n[arena]\nsize_x = \"wide\"\n").unwrap();
    let (ok, text) = run(&[
        "eval",
        "--model",
        "zero",
        "--scene-file",
        bare.to_str().unwrap(),
    ]);
    assert!(
        !ok && text.contains("field.toml") && text.contains("size_x"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demo_flies_a_users_map_placing_drones_on_it() {
    let dir = std::env::temp_dir().join(format!("swarmpilot-demo-file-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let map = map_file(&dir, "site.toml", &[]);
    let out = dir.join("out");
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo");
    let o = swarmpilot(&[
        "demo",
        "--scene-file",
        map.to_str().unwrap(),
        "--drones",
        "2",
        "--model",
        model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "{text}");
    assert!(text.contains("2 of 2 drones reached their goal"), "{text}");
    // It flew the user's map: its pillars, with the two drones placed on it.
    let flown = swarmpilot_sitl::scene::file::load(&out.join("demo-scene.toml")).unwrap();
    assert_eq!(flown.obstacles.len(), 3);
    assert_eq!(flown.drones(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn via_mavlink_flies_a_scene_file_through_the_stack() {
    let dir = std::env::temp_dir().join(format!("swarmpilot-eval-file-mav-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let yard = map_file(
        &dir,
        "yard.toml",
        &[
            ([5.0, 18.0, 6.0], [55.0, 18.0, 6.0]),
            ([5.0, 33.0, 6.0], [55.0, 33.0, 6.0]),
        ],
    );
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo");
    let out = dir.join("out");
    let o = swarmpilot(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--scene-file",
        yard.to_str().unwrap(),
        "--episodes",
        "1",
        "--via-mavlink",
        "1",
        "--threads",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c = cells(&out.join("via-mavlink"));
    assert_eq!(c[0]["scene"], "yard");
    assert_eq!(c[0]["summary"]["drone_episodes"], 2);
    assert_eq!(c[0]["summary"]["success_rate"]["mean"], 1.0, "{c:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
