//! Causal models: the step graph run with caches kept per drone, as the full sequence.

use super::*;
use swarmpilot::policy::PolicyBrake;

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
