//! Cards and graphs a model folder must not load with: misshapen outputs, FIFOs and
//! folders, another contract version, a cache layout or brake the card does not state.

use super::*;
use swarmpilot::policy::PolicyError;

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
