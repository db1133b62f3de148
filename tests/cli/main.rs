//! The `swarmpilot` binary end to end: sim, scene files, task layout, and its error messages.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn swarmpilot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_swarmpilot"))
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap()
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("swarmpilot-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn sim_reports_metrics_and_json_and_is_deterministic() {
    let json = tmp("sim.json");
    let args = [
        "sim",
        "--scene",
        "forest",
        "--density",
        "25",
        "--drones",
        "4",
        "--episodes",
        "2",
        "--seed",
        "3",
    ];
    let a = swarmpilot(&[&args[..], &["--json", json.to_str().unwrap()]].concat());
    let (out, err) = text(&a);
    assert!(a.status.success(), "{err}");
    assert!(
        out.contains("average transfer reward") && out.contains("success rate"),
        "{out}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(
        report["episodes"].as_array().unwrap().len(),
        8,
        "2 episodes x 4 drones"
    );
    assert_eq!(report["task_version"], 2);
    let success = report["summary"]["success_rate"]["mean"].as_f64().unwrap();
    assert!(
        success > 0.5,
        "the potential field crosses a sparse forest: {success}"
    );
    // Same flags, same numbers (wall-clock lines aside).
    let b = swarmpilot(&args);
    let strip = |s: &str| {
        s.lines()
            .filter(|l| !l.contains("agent-steps/s"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(strip(&out), strip(&text(&b).0));
}

#[test]
fn scene_generate_check_and_fly_from_a_file() {
    let path = tmp("urban.toml");
    let o = swarmpilot(&[
        "scene",
        "generate",
        "--scene",
        "scene-ii",
        "--density",
        "50%",
        "--drones",
        "3",
        "--seed",
        "9",
        "-o",
        path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let o = swarmpilot(&["scene", "check", path.to_str().unwrap()]);
    let (out, _) = text(&o);
    assert!(
        o.status.success() && out.contains("every drone has a collision-free path"),
        "{out}"
    );
    let o = swarmpilot(&[
        "sim",
        "--scene-file",
        path.to_str().unwrap(),
        "--episodes",
        "1",
        "--policy",
        "zero",
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("3 drones"), "{out}");
    // A --drones the file's own drones contradict is refused, not silently ignored.
    for cmd in ["sim", "sitl"] {
        refused(
            &[cmd, "--scene-file", path.to_str().unwrap(), "--drones", "5"],
            "the scene places 3 drones, but --drones is 5",
        );
    }
    // A map without drones: `--drones` placed on it, by `sim` and `sitl` alike (one drone
    // for the SITL: it sends to the port after `--base-port` for each more).
    let map = tmp("field.toml");
    std::fs::write(&map, "format = 1\nname = \"field\"\n[arena]\nsize_x = 60.0\nsize_y = 60.0\nfloor = 2.0\nceiling = 20.0\n[[obstacles]]\nshape = \"cylinder\"\nx = 30.0\ny = 30.0\nradius = 2.0\nheight = 25.0\n").unwrap();
    let map = map.to_str().unwrap();
    let o = swarmpilot(&[
        "sim",
        "--scene-file",
        map,
        "--drones",
        "3",
        "--episodes",
        "1",
        "--policy",
        "zero",
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    assert!(text(&o).0.contains("1800 agent-steps"), "{}", text(&o).0);
    // Nobody arrives: no time to goal or path ratio to print, and none printed as NaN.
    assert!(!text(&o).0.contains("NaN"), "{}", text(&o).0);
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = gcs.local_addr().unwrap().port().to_string();
    let o = swarmpilot(&[
        "sitl",
        "--scene-file",
        map,
        "--drones",
        "1",
        "--listen-port",
        "0",
        "--base-port",
        &port,
        "--duration",
        "0.3",
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    assert!(text(&o).0.contains("sysid   1"), "{}", text(&o).0);
}

#[test]
fn bad_inputs_fail_with_a_clear_message() {
    let path = tmp("bad.toml");
    std::fs::write(&path, "format = 1\nname = \"x\"\n[arena]\nsize_x = 50.0\nsize_y = 50.0\nfloor = 2.0\nceiling = 20.0\n[[obstacles]]\nshape = \"cylinder\"\nx = 1.0\ny = 1.0\nheight = 5.0\nradius = -2.0\n").unwrap();
    let o = swarmpilot(&["scene", "check", path.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("bad.toml:13:")
            && err.contains("obstacles[0].radius")
            && err.contains("must be > 0"),
        "{err}"
    );
    // The daemon's file: a refused value names its line, unless a flag set it.
    let swarm = tmp("bad-swarm.toml");
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo");
    std::fs::write(&swarm, format!("[daemon]\npolicy = {:?}\ntakeoff_alt = 5.0\n[safety]\npolicy_timeout_s = 99.0\n[[vehicle]]\nendpoint = \"udpin:127.0.0.1:0\"\nsysid = 1\ngoal = {{ ned = [50.0, 50.0, -5.0] }}\n", model.display())).unwrap();
    let cfg = swarm.to_str().unwrap();
    let o = swarmpilot(&["run", "--config", cfg, "--takeoff-alt", "nan"]);
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("line 5, `safety.policy_timeout_s`"), "{err}");
    assert!(err.contains("\n  `daemon.takeoff_alt`"), "{err}");
    let o = swarmpilot(&["sim", "--density", "70"]);
    assert!(!o.status.success());
    assert!(text(&o).1.contains("holds at most"), "{}", text(&o).1);
    for ticks in ["0", "18446744073709551615"] {
        let o = swarmpilot(&["bench-policy", "--model", "models/mappo", "--ticks", ticks]);
        assert!(!o.status.success());
        assert!(
            text(&o).1.contains("ticks: use 1 to 1000000"),
            "{}",
            text(&o).1
        );
    }
    let o = swarmpilot(&["sim", "--scene", "moon"]);
    assert!(!o.status.success());
    assert!(text(&o).1.contains("unknown scene `moon`"));
}

#[test]
fn a_goal_above_the_models_band_is_refused_before_anything_flies() {
    // The fence allows 40 m; models/dtppo's braking layer holds drones below 19.1 m.
    let cfg = tmp("high-goal.toml");
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/dtppo");
    std::fs::write(&cfg, format!("[daemon]\npolicy = {:?}\n[safety.geofence]\nalt_max = 40.0\n[[vehicle]]\nendpoint = \"udpin:127.0.0.1:0\"\nsysid = 1\ngoal = {{ ned = [50.0, 50.0, -30.0] }}\n", model.display())).unwrap();
    let o = swarmpilot(&["run", "--config", cfg.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("uav1: goal at 30.0 m is more than the goal radius"),
        "{err}"
    );
    assert!(err.contains("outside 2.9-19.1 m"), "{err}");
}

#[test]
fn task_prints_the_contract() {
    let o = swarmpilot(&["task", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["task_version"], 2);
    assert_eq!(v["token_width"], 31);
    assert_eq!(v["tokens"], 5);
    assert_eq!(v["history"], 20);
    assert_eq!(
        v["fields"].as_array().unwrap().last().unwrap()["name"],
        "ranges"
    );
}

/// Runs `swarmpilot` and asserts it fails cleanly (an error message, no panic) saying `says`.
fn refused(args: &[&str], says: &str) {
    let o = swarmpilot(args);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    assert!(err.contains(says), "{args:?}: {err}");
}

#[test]
fn absurd_flags_and_huge_arenas_are_refused_naming_the_flag_or_field() {
    let key = format!("aé{}", "0".repeat(61));
    for (args, says) in [
        (vec!["sitl", "--duration=-1"], "--duration"),
        (vec!["sitl", "--duration", "nan"], "--duration"),
        (vec!["sitl", "--duration", "1e300"], "--duration"),
        (
            vec!["sitl", "--speed", "1e-300", "--duration", "1"],
            "--speed",
        ),
        (vec!["sitl", "--signing-key", key.as_str()], "--signing-key"),
        (
            vec!["sitl", "--offboard-loss-timeout", "nan"],
            "--offboard-loss-timeout",
        ),
        (
            vec!["sitl", "--offboard-loss-timeout=-1"],
            "--offboard-loss-timeout",
        ),
        (
            vec!["sitl", "--listen-port", "65535", "--drones", "2"],
            "--listen-port 65535",
        ),
        (
            vec!["sitl", "--base-port", "65535", "--drones", "2"],
            "--base-port 65535",
        ),
        (
            vec![
                "sitl",
                "--flavour",
                "ardupilot",
                "--base-port",
                "65530",
                "--drones",
                "2",
            ],
            "--base-port 65530",
        ),
        (
            vec!["sitl", "--offboard-loss-timeout", "0"],
            "must be above 0",
        ),
        (
            vec![
                "scene",
                "generate",
                "--scene-file",
                "a.toml",
                "-o",
                "/dev/null",
            ],
            "`scene check` reads a file",
        ),
        (vec!["sitl", "--arena", "1e9"], "size_x"),
        (
            vec!["scene", "generate", "--arena", "1e9", "-o", "/dev/null"],
            "size_x",
        ),
    ] {
        refused(&args, says);
    }
    // A swarm size is refused by the flag's parser (clap's usage error), before a buffer
    // sized by it is allocated: 4e9 drones used to abort on a 48 GB allocation.
    for cmd in ["sim", "demo", "eval", "sitl", "bench-policy"] {
        for n in ["0", "4097", "4000000000"] {
            let o = swarmpilot(&[cmd, "--drones", n]);
            let (_, err) = text(&o);
            assert_eq!(o.status.code(), Some(2), "{cmd} --drones {n}: {err}");
            assert!(err.contains("drones: use 1 to 4096"), "{cmd}: {err}");
        }
    }
    for (args, says) in [
        (
            ["eval", "--episodes", "10000000000"],
            "episodes: use 1 to 1000000",
        ),
        (["eval", "--threads", "100000"], "threads: use 1 to 256"),
        (
            ["sim", "--episodes", "2305843009213693952"],
            "episodes: use 1 to",
        ),
    ] {
        let o = swarmpilot(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o).1);
        assert!(text(&o).1.contains(says), "{args:?}: {}", text(&o).1);
    }
    // 1000 environments of 4096 drones: past a batch's agents, refused before it is built.
    refused(
        &[
            "sim",
            "--episodes",
            "1000",
            "--envs",
            "1000",
            "--drones",
            "4096",
        ],
        "a batch holds at most 65536 agents",
    );
    for size in ["3e38", "1e5"] {
        let path = tmp(&format!("huge-{size}.toml"));
        std::fs::write(&path, format!("format = 1\nname = \"x\"\n[arena]\nsize_x = {size}\nsize_y = 50.0\nfloor = 2.0\nceiling = 20.0\n")).unwrap();
        refused(&["scene", "check", path.to_str().unwrap()], "arena.size_x");
    }
}

/// SIGTERM (what `kill`, systemd and test fixtures send) stops the SITL as Ctrl-C does, so
/// its tlog is written out: before the fix it died with the tlog's buffer unwritten.
#[cfg(unix)]
#[test]
fn sigterm_stops_the_sitl_and_its_tlog_is_written() {
    use std::time::{Duration, Instant};
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let port = gcs.local_addr().unwrap().port().to_string();
    let tlog = tmp("sigterm.tlog");
    let mut child = Command::new(env!("CARGO_BIN_EXE_swarmpilot"))
        .args([
            "sitl",
            "--drones",
            "1",
            "--listen-port",
            "0",
            "--base-port",
            &port,
        ])
        .arg("--tlog")
        .arg(&tlog)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Its telemetry reaching us means it runs and has written frames to the tlog.
    let mut buf = [0u8; 512];
    assert!(gcs.recv(&mut buf).is_ok(), "no telemetry from the SITL");
    let sent = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(30) {
            child.kill().unwrap();
            panic!("the SITL did not stop within 30 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status:?}");
    let written = std::fs::metadata(&tlog).map_or(0, |m| m.len());
    // A tlog entry is an 8-byte timestamp and a frame of at least 12 bytes.
    assert!(written >= 20, "tlog holds {written} bytes");
}

#[test]
fn a_summary_path_is_made_or_refused_before_the_mission_not_lost_after_it() {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models/tiny-dtppo");
    // No vehicle answers: the run ends after its 1 s start timeout, with a summary.
    let swarm = |name: &str, summary: &Path| {
        let path = tmp(name);
        std::fs::write(&path, format!("[daemon]\npolicy = {:?}\nstart_timeout_s = 1.0\nsummary = {:?}\n[[vehicle]]\nendpoint = \"udpin:127.0.0.1:0\"\nsysid = 1\ngoal = {{ ned = [20.0, 20.0, -6.0] }}\n", model.display(), summary.display())).unwrap();
        path
    };
    let summary = tmp("made/for/it/summary.json");
    let _ = std::fs::remove_dir_all(tmp("made"));
    let cfg = swarm("summary-made.toml", &summary);
    let o = swarmpilot(&["run", "--config", cfg.to_str().unwrap()]);
    let written = std::fs::read_to_string(&summary).unwrap_or_else(|e| {
        panic!("{}: {e}; {}", summary.display(), text(&o).1);
    });
    let json: serde_json::Value = serde_json::from_str(&written).unwrap();
    assert_eq!(json["drones"].as_array().map(Vec::len), Some(1), "{json}");
    // Under a regular file no folder can be made: refused before anything connects.
    let blocker = tmp("summary-blocker");
    std::fs::write(&blocker, "").unwrap();
    let cfg = swarm("summary-refused.toml", &blocker.join("summary.json"));
    let o = swarmpilot(&["run", "--config", cfg.to_str().unwrap()]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("line 4, `daemon.summary`: cannot make its folder") && out.is_empty(),
        "{out}{err}"
    );
}

mod outputs;
