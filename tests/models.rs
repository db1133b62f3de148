//! Every model folder (shipped in `models/`, and the golden fixture in `tests/fixtures/`)
//! loads with tract, runs at a fixed batch, and reproduces PyTorch's recorded outputs.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use swarmpilot::policy::{Policy, PolicyError};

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

fn fixture(dir: &Path) -> Fixture {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("fixture.json")).unwrap()).unwrap();
    let floats = |k: &str| {
        v[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect::<Vec<_>>()
    };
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
        let p = Policy::load(&dir, f.batch).unwrap_or_else(|e| panic!("{e}"));
        let (action, value) = p.run(&f.obs, &f.mask).unwrap();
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

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

#[test]
fn a_card_for_another_contract_version_is_refused_clearly() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models/tiny-dtppo");
    let dir = std::env::temp_dir().join(format!("swarmpilot-model-{}", std::process::id()));
    copy_dir(&src, &dir);
    let card = std::fs::read_to_string(dir.join("model.toml")).unwrap();
    std::fs::write(
        dir.join("model.toml"),
        card.replace("task_version = 1", "task_version = 999"),
    )
    .unwrap();
    let e = Policy::load(&dir, 8).unwrap_err();
    assert!(
        matches!(
            e,
            PolicyError::Version {
                card: 999,
                code: 1,
                ..
            }
        ),
        "{e}"
    );
    assert!(
        e.to_string()
            .contains("trained on task contract v999, this build speaks v1"),
        "{e}"
    );
    std::fs::write(
        dir.join("model.toml"),
        card.replace("obs_shape = [-1, 20, 5, 31]", "obs_shape = [-1, 10, 5, 31]"),
    )
    .unwrap();
    let e = Policy::load(&dir, 8).unwrap_err();
    assert!(e.to_string().contains("io.obs_shape"), "{e}");
    std::fs::remove_file(dir.join("model.toml")).unwrap();
    assert!(
        Policy::load(&dir, 8)
            .unwrap_err()
            .to_string()
            .contains("cannot read")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
