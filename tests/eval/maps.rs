//! A user's scene files: flown by eval (their drones or drones it places), the demo, the stack.

use super::*;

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
fn a_map_with_no_room_for_the_drones_is_refused_naming_it_before_anything_flies() {
    let dir = std::env::temp_dir().join(format!("swarmpilot-eval-full-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // One box over the whole 60 m arena: nowhere to start or land.
    let full = dir.join("full.toml");
    std::fs::write(
        &full,
        "format = 1\nname = \"full\"\n[arena]\nsize_x = 60.0\nsize_y = 60.0\nfloor = 2.0\n\
         ceiling = 20.0\n[[obstacles]]\nshape = \"box\"\nx = 30.0\ny = 30.0\nhalf_x = 35.0\n\
         half_y = 35.0\nheight = 25.0\n",
    )
    .unwrap();
    let o = swarmpilot(&[
        "eval",
        "--model",
        "zero",
        "--scenes",
        "forest",
        "--densities",
        "25",
        "--scene-file",
        full.to_str().unwrap(),
        "--drones",
        "2",
        "--episodes",
        "1",
        "--out",
        dir.join("out").to_str().unwrap(),
    ]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(!o.status.success(), "{stdout}");
    let says = format!("{}: no placement of 2 drones", full.display());
    assert!(stderr.contains(&says), "{stderr}");
    // Nothing flew: not even the forest row before it.
    assert!(stdout.is_empty() && !dir.join("out").exists(), "{stdout}");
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

#[test]
fn a_generated_scene_file_is_its_own_row_once_and_generator_flags_need_scenes() {
    let dir = std::env::temp_dir().join(format!("swarmpilot-eval-rows-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("maps")).unwrap();
    let file = dir.join("maps/plot.toml");
    let o = swarmpilot(&[
        "scene",
        "generate",
        "--scene",
        "forest",
        "--density",
        "25",
        "--drones",
        "2",
        "-o",
        file.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = dir.join("out");
    // The file by name and in its folder: one row, named after the file, beside the
    // generated forest 25% row it was made like.
    let o = swarmpilot(&[
        "eval",
        "--model",
        "zero",
        "--scenes",
        "forest",
        "--densities",
        "25",
        "--drones",
        "2",
        "--episodes",
        "1",
        "--scene-file",
        file.to_str().unwrap(),
        "--scene-file",
        dir.join("maps").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c = cells(&out);
    let names: Vec<&str> = c.iter().map(|c| c["scene"].as_str().unwrap()).collect();
    assert_eq!(names, ["forest 25%", "plot"]);
    let md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    assert!(
        md.contains("| Scene-I forest | 25% |") && md.contains("| plot | 25% |"),
        "{md}"
    );
    // --densities and --arena shape generated scenes: with files alone they would do nothing.
    for flag in [["--densities", "50"], ["--arena", "60"]] {
        let o = swarmpilot(&[
            "eval",
            "--model",
            "zero",
            "--episodes",
            "1",
            "--scene-file",
            file.to_str().unwrap(),
            flag[0],
            flag[1],
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains("give --scenes too"),
            "{flag:?}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn empty_at_several_densities_is_one_row() {
    let out = std::env::temp_dir().join(format!("swarmpilot-eval-empty-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let o = swarmpilot(&[
        "eval",
        "--model",
        "zero",
        "--scenes",
        "empty,forest",
        "--densities",
        "25,50",
        "--drones",
        "2",
        "--episodes",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c = cells(&out);
    let names: Vec<&str> = c.iter().map(|c| c["scene"].as_str().unwrap()).collect();
    assert_eq!(names, ["empty 0%", "forest 25%", "forest 50%"]);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn via_mavlink_refuses_a_goal_the_models_band_cannot_reach_before_any_episode() {
    let dir = std::env::temp_dir().join(format!("swarmpilot-eval-high-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // A 40 m band, a goal at 30 m: models/dtppo's braking layer holds drones under 19.1 m.
    let file = map_file(
        &dir,
        "high.toml",
        &[([10.0, 30.0, 5.0], [50.0, 30.0, 30.0])],
    );
    let text = std::fs::read_to_string(&file).unwrap();
    std::fs::write(&file, text.replace("ceiling = 20.0", "ceiling = 40.0")).unwrap();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/dtppo");
    let out = dir.join("out");
    let o = swarmpilot(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--scene-file",
        file.to_str().unwrap(),
        "--episodes",
        "1",
        "--via-mavlink",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("--via-mavlink, high episode 0: uav1: goal at 30.0 m"),
        "{err}"
    );
    assert!(
        !out.join("eval.json").exists(),
        "refused before the core's episodes"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
