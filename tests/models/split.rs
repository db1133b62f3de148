//! Split models (encoder per step, heads per window) against the one graph, and a braked
//! model's constants against the daemon's braking rule.

use super::*;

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
