//! The `swarmpilot eval` command: its files, its refusals, and `--via-mavlink`.

use super::*;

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
    // Refused before the core's episodes fly (their table would come first on stdout).
    let out = swarmpilot(&["eval", "--model", "zero", "--via-mavlink", "1"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("zero runs on the core only"), "{err}");
    assert!(
        out.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    // More episodes again than a cell flies: it was cut to them without a word.
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo");
    let m = model.to_str().unwrap();
    let out = swarmpilot(&[
        "eval",
        "--model",
        m,
        "--episodes",
        "1",
        "--via-mavlink",
        "5",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("only --episodes 1"),
        "{err}"
    );
    let out = swarmpilot(&["eval", "--model", "zero", "--batch-episodes", "1000000"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("use 1 to 4096"),
        "{err}"
    );
}

#[test]
fn an_unwritable_out_is_refused_before_any_episode_flies() {
    let dir = std::env::temp_dir().join(format!("swarmpilot-eval-out-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A regular file where the folder should be: no folder can be made there.
    let file = dir.join("taken");
    std::fs::write(&file, "").unwrap();
    for out in [file.clone(), file.join("deeper")] {
        let o = swarmpilot(&[
            "eval",
            "--model",
            "zero",
            "--scenes",
            "forest",
            "--densities",
            "25",
            "--episodes",
            "1",
            "--drones",
            "1",
            "--out",
            out.to_str().unwrap(),
        ]);
        let (stdout, stderr) = (
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr),
        );
        assert!(!o.status.success(), "{stdout}");
        let says = format!(
            "--out {}: not a folder this run can write to",
            out.display()
        );
        assert!(stderr.contains(&says), "{stderr}");
        // Refused up front: no table, as no episode was flown.
        assert!(stdout.is_empty(), "{stdout}");
    }
    let _ = std::fs::remove_dir_all(&dir);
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
