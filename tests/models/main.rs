//! Every model folder (shipped in `models/`, and the golden fixture in `tests/fixtures/`)
//! loads with tract, runs at a fixed batch, and reproduces PyTorch's recorded outputs; the
//! cards' and graphs' refusals (`cards`), split models against the one graph (`split`), and
//! causal models' step graph against the full sequence (`causal`).

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use swarmpilot::policy::Policy;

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
mod cards;
mod causal;
mod split;
