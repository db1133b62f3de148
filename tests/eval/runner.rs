//! The runner: results set by the seed alone, models through tract, rows shared by episodes.

use super::*;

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
