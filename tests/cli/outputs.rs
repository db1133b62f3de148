//! What a command writes after its work is checked before it: a path in the way is refused
//! before anything flies, and the flags that would be silently ignored are refused.

use super::*;

/// A scratch folder of this test's own, emptied.
fn scratch(name: &str) -> PathBuf {
    let d = tmp(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn an_eval_output_file_in_the_way_is_refused_before_any_episode() {
    let out = scratch("eval-blocked");
    std::fs::create_dir_all(out.join("episodes.csv")).unwrap();
    let t0 = std::time::Instant::now();
    let o = swarmpilot(&[
        "eval",
        "--model",
        "zero",
        "--scenes",
        "forest",
        "--densities",
        "25",
        "--episodes",
        "200",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("episodes.csv: it is a folder"), "{err}");
    assert!(
        stdout.is_empty() && !out.join("eval.json").exists(),
        "nothing flew: {stdout}"
    );
    assert!(
        t0.elapsed().as_secs() < 20,
        "refused up front, not after 200 episodes"
    );
    // With --via-mavlink, its folder's files too.
    let out = scratch("eval-blocked-mav");
    std::fs::write(out.join("via-mavlink"), "a file").unwrap();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo");
    let o = swarmpilot(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--scenes",
        "forest",
        "--densities",
        "25",
        "--episodes",
        "1",
        "--via-mavlink",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).1.contains("via-mavlink"), "{}", text(&o).1);
    assert!(
        !out.join("eval.json").exists(),
        "refused before the core's episodes"
    );
}

#[test]
fn sim_and_demo_refuse_their_output_paths_before_flying() {
    let d = scratch("sim-json");
    let o = swarmpilot(&["sim", "--episodes", "2", "--json", d.to_str().unwrap()]);
    let (stdout, err) = text(&o);
    assert!(!o.status.success() && stdout.is_empty(), "{stdout}");
    assert!(err.contains("it is a folder"), "{err}");
    let out = scratch("demo-summary");
    std::fs::create_dir_all(out.join("demo-summary.json")).unwrap();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo");
    let o = swarmpilot(&[
        "demo",
        "--model",
        model.to_str().unwrap(),
        "--drones",
        "2",
        "--scene",
        "empty",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, err) = text(&o);
    assert!(!o.status.success(), "{stdout}");
    assert!(err.contains("demo-summary.json: it is a folder"), "{err}");
    assert!(
        !stdout.contains("swarmpilot demo:"),
        "refused before the flight: {stdout}"
    );
}

#[test]
fn a_demo_with_a_bad_model_is_refused_before_anything_is_written() {
    let d = scratch("demo-bad-model");
    let model = d.join("model");
    std::fs::create_dir_all(&model).unwrap();
    std::fs::write(model.join("model.toml"), "name = \"x\"\nio = 3\n").unwrap();
    let out = d.join("out");
    let o = swarmpilot(&[
        "demo",
        "--model",
        model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, err) = text(&o);
    assert!(!o.status.success(), "{stdout}");
    assert!(err.contains("model.toml"), "names the card: {err}");
    assert!(
        !stdout.contains("swarmpilot demo:"),
        "before the flight: {stdout}"
    );
    assert!(
        !out.exists(),
        "nothing written: {:?}",
        std::fs::read_dir(&out).ok()
    );
}

#[test]
fn demo_flags_that_would_be_ignored_are_refused() {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo");
    let m = model.to_str().unwrap();
    for mode in ["save", "off"] {
        let o = swarmpilot(&[
            "demo",
            "--model",
            m,
            "--rerun",
            mode,
            "--rerun-url",
            "rerun+http://127.0.0.1:1/proxy",
        ]);
        assert!(!o.status.success());
        assert!(
            text(&o).1.contains("--rerun connect"),
            "{mode}: {}",
            text(&o).1
        );
    }
    // A scene file with its own 2 drones, flown with --drones 3.
    let d = scratch("demo-file");
    let file = d.join("two.toml");
    let o = swarmpilot(&[
        "scene",
        "generate",
        "--scene",
        "empty",
        "--drones",
        "2",
        "-o",
        file.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let o = swarmpilot(&[
        "demo",
        "--model",
        m,
        "--scene-file",
        file.to_str().unwrap(),
        "--drones",
        "3",
        "--out",
        d.join("out").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o)
            .1
            .contains("the scene places 2 drones, but --drones is 3"),
        "{}",
        text(&o).1
    );
}

#[test]
fn bench_policy_counts_the_steps_its_timed_ticks_encode() {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models/tiny-dtppo");
    let o = swarmpilot(&[
        "bench-policy",
        "--model",
        model.to_str().unwrap(),
        "--ticks",
        "30",
        "--no-full",
    ]);
    let (stdout, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let line: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    // A split model encodes the new step of each of the 8 drones per tick.
    assert_eq!(line["encoded_steps_per_tick"], 8.0, "{line}");
}

#[test]
fn an_eval_that_fails_takes_back_the_folder_it_made() {
    let d = scratch("eval-fails");
    let model = d.join("broken");
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models/tiny-maddpg");
    std::fs::create_dir_all(&model).unwrap();
    for f in std::fs::read_dir(&fixture).unwrap().flatten() {
        std::fs::copy(f.path(), model.join(f.file_name())).unwrap();
    }
    std::fs::write(model.join("model.onnx"), b"not a graph").unwrap();
    let out = d.join("out/deep");
    let o = swarmpilot(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--scenes",
        "forest",
        "--densities",
        "25",
        "--episodes",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success(), "{}", text(&o).0);
    assert!(
        !d.join("out").exists(),
        "empty folders left behind: {}",
        text(&o).1
    );
}
