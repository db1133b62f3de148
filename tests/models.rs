//! Every model folder (shipped in `models/`, and the golden fixture in `tests/fixtures/`)
//! loads with tract, runs at a fixed batch, and reproduces PyTorch's recorded outputs.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use swarmpilot::policy::{Policy, PolicyBrake, PolicyError};

fn model_dirs() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut dirs = Vec::new();
    for base in [root.join("models"), root.join("tests/fixtures/models")] {
        let Ok(entries) = std::fs::read_dir(&base) else {
            continue;
        };
        for e in entries.flatten() {
            if e.path().join("model.toml").exists() {
                dirs.push(e.path());
            }
        }
    }
    dirs.sort();
    dirs
}

struct Fixture {
    obs: Vec<f32>,
    mask: Vec<f32>,
    action: Vec<f32>,
    value: Vec<f32>,
    batch: usize,
}

/// A model folder's JSON fixture `name`, and a reader of its float arrays.
fn read_fixture(
    dir: &Path,
    name: &str,
) -> (
    serde_json::Value,
    impl Fn(&serde_json::Value, &str) -> Vec<f32>,
) {
    let v = serde_json::from_str(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap();
    let floats = |v: &serde_json::Value, k: &str| {
        v[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect::<Vec<_>>()
    };
    (v, floats)
}

fn fixture(dir: &Path) -> Fixture {
    let (v, f) = read_fixture(dir, "fixture.json");
    let floats = |k: &str| f(&v, k);
    Fixture {
        obs: floats("obs"),
        mask: floats("step_mask"),
        action: floats("action"),
        value: floats("value"),
        batch: v["obs_shape"][0].as_u64().unwrap() as usize,
    }
}

#[test]
fn every_model_reproduces_its_pytorch_fixture_with_tract() {
    let dirs = model_dirs();
    assert!(!dirs.is_empty(), "at least the golden fixture model exists");
    for dir in dirs {
        let f = fixture(&dir);
        let mut p = Policy::load_with_values(&dir, f.batch, true).unwrap_or_else(|e| panic!("{e}"));
        let (action, value) = p.run(&f.obs, &f.mask).unwrap();
        let value = value.expect("loaded with values");
        // As flight loads it: the same actions, no value head.
        let (flown, none) = Policy::load(&dir, f.batch)
            .unwrap()
            .run(&f.obs, &f.mask)
            .unwrap();
        let apart = flown
            .iter()
            .zip(&action)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(none.is_none() && apart < 1e-6, "{}: {apart}", dir.display());
        let worst = action
            .iter()
            .zip(&f.action)
            .chain(value.iter().zip(&f.value))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst < 1e-4,
            "{}: tract and PyTorch differ by {worst}",
            dir.display()
        );
        assert!(
            action.iter().all(|a| a.abs() <= 1.0),
            "actions are in [-1, 1]"
        );
    }
}

/// A scratch copy of the fixture model `name` (to edit its card) and the card's text.
fn scratch_fixture(name: &str) -> (PathBuf, String) {
    let from = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/models")
        .join(name);
    // Tests run in parallel threads: each copy gets a directory of its own.
    static COPIES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let copy = COPIES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let to = std::env::temp_dir().join(format!("swarmpilot-{name}-{}-{copy}", std::process::id()));
    std::fs::create_dir_all(&to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
    let card = std::fs::read_to_string(to.join("model.toml")).unwrap();
    (to, card)
}

#[test]
fn a_graph_with_misshapen_outputs_is_refused_at_load() {
    // Made by tests/fixtures/broken/make.py from the fixtures they replace.
    let broken = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/broken");
    let cases = [
        (
            "tiny-maddpg",
            "model.onnx",
            "action-2-wide.onnx",
            "`action`",
        ),
        (
            "tiny-dtppo-causal",
            "step.onnx",
            "entries-23-wide.onnx",
            "`entries`",
        ),
    ];
    for (fixture, graph, bad, output) in cases {
        let (dir, _) = scratch_fixture(fixture);
        std::fs::copy(broken.join(bad), dir.join(graph)).unwrap();
        let Err(err) = Policy::load(&dir, 8) else {
            panic!("{bad}: a misshapen graph loaded");
        };
        let msg = err.to_string();
        assert!(msg.contains(graph) && msg.contains(output), "{msg}");
    }
}

#[cfg(unix)]
#[test]
fn a_graph_that_is_a_fifo_or_a_folder_is_refused_not_waited_on() {
    for (fixture, graph) in [
        ("tiny-maddpg", "model.onnx"),
        ("tiny-dtppo-causal", "step.onnx"),
    ] {
        for kind in ["fifo", "folder"] {
            let (dir, _) = scratch_fixture(fixture);
            let path = dir.join(graph);
            std::fs::remove_file(&path).unwrap();
            if kind == "fifo" {
                let made = std::process::Command::new("mkfifo")
                    .arg(&path)
                    .status()
                    .unwrap();
                assert!(made.success());
            } else {
                std::fs::create_dir(&path).unwrap();
            }
            // On another thread: a load that blocks on the FIFO fails the test, not hangs it.
            let (tx, rx) = std::sync::mpsc::channel();
            let load = dir.clone();
            std::thread::spawn(move || tx.send(Policy::load(&load, 8).map(|_| ())));
            let got = rx.recv_timeout(std::time::Duration::from_secs(20));
            let Ok(Err(err)) = got else {
                panic!("{fixture} with {graph} a {kind}: {got:?}");
            };
            let msg = err.to_string();
            assert!(
                msg.contains(graph) && msg.contains("not a regular file"),
                "{kind}: {msg}"
            );
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }
}

/// The 1-based line of `text` that starts with `start`.
fn line_with(text: &str, start: &str) -> usize {
    1 + text
        .lines()
        .position(|l| l.starts_with(start))
        .unwrap_or_else(|| panic!("no line starts with {start:?}"))
}

#[test]
fn a_card_for_another_contract_version_is_refused_clearly() {
    let (dir, card) = scratch_fixture("tiny-dtppo");
    // The card's own contract version (its first `task_version` line) set to `v`.
    let with_version = |v: u32| -> String {
        let line = card
            .lines()
            .find(|l| l.starts_with("task_version = "))
            .expect("a card states its task_version");
        card.replacen(line, &format!("task_version = {v}"), 1)
    };
    std::fs::write(dir.join("model.toml"), with_version(999)).unwrap();
    let e = Policy::load(&dir, 8).unwrap_err();
    assert!(
        matches!(
            e,
            PolicyError::Version {
                card: 999,
                code: 2,
                ..
            }
        ),
        "{e}"
    );
    assert!(
        e.to_string()
            .contains("trained on task contract v999, this build speaks v2"),
        "{e}"
    );
    // v1 has v2's layout: its models run, v0 never existed.
    std::fs::write(dir.join("model.toml"), with_version(1)).unwrap();
    assert_eq!(Policy::load(&dir, 8).unwrap().card.task_version, 1);
    std::fs::write(dir.join("model.toml"), with_version(0)).unwrap();
    assert!(matches!(
        Policy::load(&dir, 8).unwrap_err(),
        PolicyError::Version { card: 0, .. }
    ));
    std::fs::write(
        dir.join("model.toml"),
        card.replace("obs_shape = [-1, 20, 5, 31]", "obs_shape = [-1, 10, 5, 31]"),
    )
    .unwrap();
    let e = Policy::load(&dir, 8).unwrap_err().to_string();
    let at = line_with(&card, "obs_shape = ");
    assert!(e.contains(&format!("line {at}, `io.obs_shape`")), "{e}");
    std::fs::remove_file(dir.join("model.toml")).unwrap();
    assert!(
        Policy::load(&dir, 8)
            .unwrap_err()
            .to_string()
            .contains("cannot read")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A step graph exported with the earlier drone-major cache (`[-1, K, 2, L - 1, E]`) is
/// refused by name, not fed a cache laid out the other way.
#[test]
fn a_step_card_with_the_drone_major_cache_is_refused_clearly() {
    let (dir, card) = scratch_fixture("tiny-dtppo-causal");
    assert!(Policy::load(&dir, 4).unwrap().is_stepped());
    let old = card.replace(
        "cache_shape = [2, 2, 19, -1, 24]",
        "cache_shape = [-1, 2, 2, 19, 24]",
    );
    assert_ne!(old, card, "the fixture's card states its cache_shape");
    std::fs::write(dir.join("model.toml"), old).unwrap();
    let e = Policy::load(&dir, 4).unwrap_err().to_string();
    let at = line_with(&card, "cache_shape = ");
    assert!(
        e.contains(&format!(
            "line {at}, `step.cache_shape`: [-1, 2, 2, 19, 24]"
        )) && e.contains("slot-major"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_split_card_that_leaves_the_brake_to_the_runtime_must_state_it() {
    let (dir, card) = scratch_fixture("tiny-dtppo-brake");
    assert!(
        card.contains("brake = \"runtime\""),
        "the fixture's heads end before the layer"
    );
    // Why the folder with this card text does not load.
    let refusal = |text: String| -> String {
        std::fs::write(dir.join("model.toml"), text).unwrap();
        Policy::load(&dir, 16).unwrap_err().to_string()
    };
    let start = card.find("\n[brake]").unwrap();
    let end = start + 1 + card[start + 1..].find("\n[").unwrap();
    let e = refusal(format!("{}{}", &card[..start], &card[end..]));
    assert!(e.contains("model.toml") && e.contains("no [brake]"), "{e}");
    let e = refusal(card.replace("max_speed_v = 2.0\n", ""));
    assert!(e.contains("`brake.max_speed_v`: missing"), "{e}");
    // Speed limits other than the ones the task maps actions to would brake another velocity
    // than the one flown (a card from `train --task "max_speed_h = 3.0"`).
    let e = refusal(card.replace("max_speed_h = 5.0\n", "max_speed_h = 0.5\n"));
    assert!(
        e.contains("`brake.max_speed_h`: 0.5, but the task maps actions to 5 m/s"),
        "{e}"
    );
    let e = refusal(card.replace("brake = \"runtime\"", "brake = \"graph\""));
    let at = line_with(&card, "brake = \"runtime\"");
    assert!(
        e.contains(&format!(
            "line {at}, `split.brake`: \"graph\": only \"runtime\" is known"
        )),
        "{e}"
    );
    // A value the rule cannot use (a NaN would reach the setpoints) names its line.
    let e = refusal(card.replace("accel = 3.0\n", "accel = nan\n"));
    let at = line_with(&card, "accel = 3.0");
    assert!(e.contains(&format!("line {at}, `brake.accel`: NaN")), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Slides every window by one step: the oldest drops out, `new[i]` (one step of raw tokens)
/// comes in as agent `i`'s current step.
fn slide(obs: &mut [f32], mask: &mut [f32], new: &[Vec<f32>], l: usize) {
    let step = new[0].len();
    for (i, s) in new.iter().enumerate() {
        let w = &mut obs[i * l * step..(i + 1) * l * step];
        w.copy_within(step.., 0);
        w[(l - 1) * step..].copy_from_slice(s);
        let m = &mut mask[i * l..(i + 1) * l];
        m.copy_within(1.., 0);
        m[l - 1] = 1.0;
    }
}

#[test]
fn split_models_reuse_step_codes_and_match_the_one_graph_model() {
    let mut checked = 0;
    for dir in model_dirs() {
        let f = fixture(&dir);
        let b = f.batch;
        let mut split = Policy::load_with_values(&dir, b, true).unwrap();
        if !split.is_split() {
            continue;
        }
        let mut full = Policy::load_with_values(&dir, b, false).unwrap();
        assert!(!full.is_split());
        let l = f.mask.len() / b;
        let step = f.obs.len() / (b * l);
        // New steps: the fixture's recorded current steps, rotated among the agents.
        let recorded: Vec<Vec<f32>> = (0..b)
            .map(|i| f.obs[((i * l) + l - 1) * step..(i * l + l) * step].to_vec())
            .collect();
        let (mut obs, mut mask) = (f.obs.clone(), f.mask.clone());
        for tick in 0..2 * l {
            let before = split.encoded_steps();
            let (a1, v1) = split.run(&obs, &mask).unwrap();
            let (a2, v2) = full.run(&obs, &mask).unwrap();
            let (v1, v2) = (v1.unwrap(), v2.unwrap());
            let worst = a1
                .iter()
                .zip(&a2)
                .chain(v1.iter().zip(&v2))
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst < 1e-4,
                "{} tick {tick}: split and one-graph differ by {worst}",
                dir.display()
            );
            let encoded = split.encoded_steps() - before;
            if tick == 0 {
                let real = mask.iter().filter(|&&m| m > 0.5).count() as u64;
                assert_eq!(encoded, real, "the first call encodes every real step");
            } else {
                assert_eq!(encoded, b as u64, "tick {tick}: one new step per agent");
            }
            let new: Vec<Vec<f32>> = (0..b)
                .map(|i| recorded[(i + tick + 1) % b].clone())
                .collect();
            slide(&mut obs, &mut mask, &new, l);
            if tick == l {
                // Agent 0 starts a new episode: only its current step is real.
                obs[..(l - 1) * step].fill(0.0);
                mask[..l - 1].fill(0.0);
            }
        }
        checked += 1;
    }
    assert!(
        checked >= 2,
        "the shipped DTPPO and the tiny fixture are split models"
    );
}

/// A model whose graph ends in the trainer's braking layer (tools/trainer/brake.py) states
/// the layer's constants in its card's `[brake]` table. The layer is the daemon's braking
/// rule along the range rays, so they must be the daemon's defaults, and its altitude band
/// the generated scenes'. Its separation rule toward neighbour tokens, where the card has
/// one, is the shield's for other drones. models/dtppo ships braked; the tiny-dtppo-brake
/// fixture keeps drones apart too, so the runtime's separation rule is replayed.
#[test]
fn a_braked_models_constants_are_the_daemons_braking_rule() {
    use swarmpilot::daemon::config::SafetyConfig;
    use swarmpilot::daemon::safety::LAG_S;
    use swarmpilot_sitl::geometry::Arena;
    use swarmpilot_sitl::rules::DRONE_RADIUS;

    let s = SafetyConfig::default();
    let arena = Arena::default();
    let (mut braked, mut apart) = (Vec::new(), Vec::new());
    for dir in model_dirs() {
        let card: toml::Value =
            toml::from_str(&std::fs::read_to_string(dir.join("model.toml")).unwrap()).unwrap();
        let Some(b) = card.get("brake") else {
            continue;
        };
        let get = |k: &str| {
            b.get(k)
                .and_then(toml::Value::as_float)
                .unwrap_or_else(|| panic!("{}: [brake] lacks {k}", dir.display()))
                as f32
        };
        let want = [
            ("keep", DRONE_RADIUS + s.obstacle_margin),
            ("accel", s.brake_accel),
            ("reaction", s.reaction_s),
            ("response", s.response_s),
            ("horizon", s.horizon_s),
            ("floor", arena.floor),
            ("ceiling", arena.ceiling),
        ];
        for (k, v) in want {
            assert!(
                (get(k) - v).abs() < 1e-6,
                "{}: [brake] {k} = {} but the daemon's is {v}",
                dir.display(),
                get(k)
            );
        }
        let name = dir.file_name().unwrap().to_string_lossy().into_owned();
        if b.get("separation").is_some() {
            for (k, v) in [("separation", s.min_separation), ("lead", LAG_S)] {
                assert!(
                    (get(k) - v).abs() < 1e-6,
                    "{}: [brake] {k} = {} but the shield's is {v}",
                    dir.display(),
                    get(k)
                );
            }
            apart.push(name.clone());
        }
        braked.push(name);
    }
    assert!(braked.contains(&"dtppo".to_string()), "braked: {braked:?}");
    assert!(
        apart.contains(&"tiny-dtppo-brake".to_string()),
        "with separation: {apart:?}"
    );
}

/// A causal model's recorded trajectory (step_fixture.json: 4 drones, 64 steps, episodes
/// of 24 steps, so past L = 20 the kept cache reaches behind the window) and PyTorch's
/// full-sequence outputs on it.
struct Trajectory {
    obs: Vec<f32>,
    age: Vec<usize>,
    action: Vec<f32>,
    value: Vec<f32>,
    agents: usize,
    steps: usize,
}

fn trajectory(dir: &Path) -> Trajectory {
    let (v, f) = read_fixture(dir, "step_fixture.json");
    let floats = |k: &str| f(&v, k);
    Trajectory {
        obs: floats("obs"),
        age: floats("age").iter().map(|&a| a as usize).collect(),
        action: floats("action"),
        value: floats("value"),
        agents: v["obs_shape"][0].as_u64().unwrap() as usize,
        steps: v["obs_shape"][1].as_u64().unwrap() as usize,
    }
}

impl Trajectory {
    /// Every drone's window `[B][L][step]` and mask ending at step `s`, as the task's
    /// history holds it: the episode's last L steps, zeros before its start.
    fn windows(&self, s: usize, l: usize) -> (Vec<f32>, Vec<f32>) {
        self.windows_at(&vec![s; self.agents], l)
    }

    /// As [`Self::windows`], drone `i`'s window ending at its own step `at[i]`.
    fn windows_at(&self, at: &[usize], l: usize) -> (Vec<f32>, Vec<f32>) {
        let step = self.obs.len() / (self.agents * self.steps);
        let (mut obs, mut mask) = (
            vec![0.0; self.agents * l * step],
            vec![0.0; self.agents * l],
        );
        for (i, &s) in at.iter().enumerate() {
            let age = self.age[i * self.steps + s];
            for j in 0..l.min(age + 1) {
                let (slot, from) = (i * l + l - 1 - j, i * self.steps + s - j);
                obs[slot * step..(slot + 1) * step]
                    .copy_from_slice(&self.obs[from * step..(from + 1) * step]);
                mask[slot] = 1.0;
            }
        }
        (obs, mask)
    }

    /// PyTorch's action for drone `i` at step `s` through the runtime's braking layer.
    fn braked(&self, brake: &PolicyBrake, i: usize, s: usize) -> [f32; 3] {
        let step = self.obs.len() / (self.agents * self.steps);
        let d = swarmpilot_sitl::task::TaskConfig::default()
            .layout()
            .width();
        let at = (i * self.steps + s) * step;
        let a = &self.action[(i * self.steps + s) * 3..][..3];
        brake.apply([a[0], a[1], a[2]], &self.obs[at..at + step], d)
    }
}

/// Drones out of step with each other (drone i runs 7i steps ahead, wrapping to the
/// trajectory's start): their caches start, reset and run past L at different calls, and
/// the first call feeds each a different number of steps, so every drone's slots of the
/// shared cache must move alone. Each drone whose cache has seen its episode from the
/// start gets PyTorch's action at its own step (one first met older than L reads its
/// window alone, as model.onnx does, until its next episode).
#[test]
fn drones_out_of_step_keep_their_own_caches() {
    use swarmpilot_sitl::task::TaskConfig;
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models/tiny-dtppo-causal");
    let f = trajectory(&dir);
    let (b, l) = (f.agents, TaskConfig::default().history);
    let mut stepped = Policy::load_with_values(&dir, b, true).unwrap();
    let card = stepped.card.brake.clone().expect("the fixture is braked");
    let brake = PolicyBrake::new(&card, TaskConfig::default().layout().rays()).unwrap();
    let (mut resets, mut beyond, mut checked) = (0, 0, 0);
    let mut whole = vec![false; b];
    for k in 0..2 * f.steps {
        let at: Vec<usize> = (0..b).map(|i| (k + 7 * i) % f.steps).collect();
        let ages: Vec<usize> = (0..b).map(|i| f.age[i * f.steps + at[i]]).collect();
        if k > 0 {
            // Some drones start an episode while others go on.
            resets += usize::from(ages.contains(&0) && ages.iter().any(|&a| a > 0));
        }
        for (w, &a) in whole.iter_mut().zip(&ages) {
            *w |= if k == 0 { a < l } else { a == 0 };
        }
        let (obs, mask) = f.windows_at(&at, l);
        let (action, _) = stepped.run(&obs, &mask).unwrap();
        for (i, &s) in at.iter().enumerate().filter(|&(i, _)| whole[i]) {
            checked += 1;
            beyond += usize::from(ages[i] >= l);
            let want = f.braked(&brake, i, s);
            let worst = (0..3)
                .map(|c| (action[i * 3 + c] - want[c]).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "call {k}, drone {i} at step {s}: {worst}");
        }
    }
    assert!(
        resets > 0 && beyond > 0 && checked > b * f.steps,
        "resets {resets}, past L {beyond}, checked {checked}"
    );
}

/// The causal fixture and any shipped causal model: the runtime's step engine (cache kept
/// per drone, calls skipped as a busy daemon skips ticks) reproduces PyTorch's full-sequence
/// forward, computing one step per drone per new step; a window it cannot continue (here
/// every window, drones shuffled each call) is replayed from an empty cache and equals the
/// one-graph model.onnx.
#[test]
fn causal_models_step_with_kept_caches_as_the_full_sequence_does() {
    use swarmpilot_sitl::task::TaskConfig;
    let mut checked = 0;
    for dir in model_dirs() {
        if !dir.join("step_fixture.json").exists() {
            continue;
        }
        let f = trajectory(&dir);
        let (b, l) = (f.agents, TaskConfig::default().history);
        let mut stepped = Policy::load_with_values(&dir, b, true).unwrap();
        assert!(
            stepped.is_stepped(),
            "{}: a [step] card runs stepped",
            dir.display()
        );
        let card = stepped.card.brake.clone().expect("the fixture is braked");
        let brake = PolicyBrake::new(&card, TaskConfig::default().layout().rays()).unwrap();
        let mut fed = 0;
        let (mut beyond, mut skipped) = (0, 0);
        for s in 0..f.steps {
            if s % 7 == 3 {
                skipped += 1;
                continue;
            }
            let (obs, mask) = f.windows(s, l);
            let before = stepped.encoded_steps();
            let (action, value) = stepped.run(&obs, &mask).unwrap();
            let value = value.unwrap();
            let mut worst = 0.0f32;
            for i in 0..b {
                let want = f.braked(&brake, i, s);
                for k in 0..3 {
                    worst = worst.max((action[i * 3 + k] - want[k]).abs());
                }
                worst = worst.max((value[i] - f.value[i * f.steps + s]).abs());
                beyond += usize::from(f.age[i * f.steps + s] >= l);
            }
            assert!(worst < 1e-4, "{} step {s}: {worst}", dir.display());
            // Each drone feeds the steps since the last call (two after a skip; its whole
            // episode so far on the first call).
            let new = (0..b)
                .map(|i| {
                    let age = f.age[i * f.steps + s];
                    let since = if fed == 0 {
                        usize::MAX
                    } else {
                        1 + usize::from(s % 7 == 4)
                    };
                    (age + 1).min(since).min(l) as u64
                })
                .sum::<u64>();
            assert_eq!(stepped.encoded_steps() - before, new, "step {s}");
            fed += 1;
        }
        assert!(beyond > 0 && skipped > 0, "the fixture reaches past L");

        let mut fresh = Policy::load_with_values(&dir, b, true).unwrap();
        let mut full = Policy::load_with_values(&dir, b, false).unwrap();
        assert_eq!(full.engine_name(), "full");
        for s in (0..f.steps).step_by(3) {
            let (mut obs, mut mask) = f.windows(s, l);
            // Rotate the drones so that no window continues its row's last one.
            let step = obs.len() / (b * l);
            obs.rotate_left((s % b) * l * step);
            mask.rotate_left((s % b) * l);
            let (a1, v1) = fresh.run(&obs, &mask).unwrap();
            let (a2, v2) = full.run(&obs, &mask).unwrap();
            let worst = a1
                .iter()
                .zip(&a2)
                .chain(v1.unwrap().iter().zip(&v2.unwrap()))
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "{} step {s}: replayed {worst}", dir.display());
        }
        checked += 1;
    }
    assert!(checked >= 1, "the tiny causal fixture has a step graph");
}
