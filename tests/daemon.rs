//! The daemon end to end against the built-in MAVLink SITL over real loopback sockets
//! (OS-chosen ports): flights with the shipped policy, link loss, a killed daemon, a hung
//! policy, a stop, a landing from a tight spot, and hostile input.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use mavlink::MavHeader;
use mavlink::dialects::common::*;
use swarmpilot::daemon::config::{RerunMode, RerunSection};
use swarmpilot::daemon::demo::{DemoSpec, Rig, rig, rig_for};
use swarmpilot::daemon::{Bound, Config, Control, FileConfig, RunSummary, run_blocking};
use swarmpilot_sitl::Vec3;
use swarmpilot_sitl::autopilot::wire;
use swarmpilot_sitl::autopilot::{AutopilotConfig, Flavour, SitlHandle};
use swarmpilot_sitl::geometry::{Arena, Obstacle};
use swarmpilot_sitl::scene::{GeoOrigin, Scene, SceneKind};

/// Logs to the test output when RUST_LOG is set (`RUST_LOG=info cargo test ...`).
fn logs() {
    if std::env::var_os("RUST_LOG").is_some() {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
            .with_test_writer()
            .try_init();
    }
}

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mappo")
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmpilot-test-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn spec(
    name: &str,
    flavour: Flavour,
    scene: SceneKind,
    density: f32,
    drones: usize,
    seed: u64,
) -> DemoSpec {
    // A 50 m arena keeps flights short.
    DemoSpec {
        arena: 50.0,
        scene,
        density,
        drones,
        seed,
        flavour,
        model: model(),
        out_dir: out_dir(name),
        rerun: Some(RerunSection {
            mode: RerunMode::Off,
            url: None,
            path: None,
        }),
    }
}

struct Flight {
    rig: Rig,
    control: Arc<Control>,
    bound: Arc<Bound>,
    daemon: std::thread::JoinHandle<anyhow::Result<RunSummary>>,
}

fn fly(s: &DemoSpec, autopilot: AutopilotConfig, tweak: impl FnOnce(&mut FileConfig)) -> Flight {
    fly_rig(rig(s, autopilot).unwrap(), tweak)
}

fn fly_rig(mut rig: Rig, tweak: impl FnOnce(&mut FileConfig)) -> Flight {
    logs();
    tweak(&mut rig.file);
    let cfg = Config::resolve(rig.file.clone(), Path::new("<test>")).unwrap();
    let control = Arc::new(Control::default());
    let bound = Arc::new(Bound::default());
    let (c, b) = (control.clone(), bound.clone());
    let daemon = std::thread::spawn(move || run_blocking(cfg, c, b));
    Flight {
        rig,
        control,
        bound,
        daemon,
    }
}

/// Polls `f` every 50 ms until it holds or `secs` pass.
fn wait_for(secs: f64, mut f: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + Duration::from_secs_f64(secs);
    while Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// Vehicle `i`'s state machine phase as the running daemon last reported it.
fn phase_of(bound: &Bound, i: usize) -> String {
    bound
        .phases
        .lock()
        .unwrap()
        .get(i)
        .cloned()
        .unwrap_or_default()
}

/// Starts `swarmpilot run` as a child process on the rig's configuration (no tlog).
fn spawn_daemon_process(s: &DemoSpec, rig: &Rig) -> std::process::Child {
    let mut file = rig.file.clone();
    file.daemon.tlog = None;
    let cfg_path = s.out_dir.join("swarm.toml");
    std::fs::write(&cfg_path, toml::to_string(&file).unwrap()).unwrap();
    std::process::Command::new(env!("CARGO_BIN_EXE_swarmpilot"))
        .args(["run", "--config"])
        .arg(&cfg_path)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

fn altitude(sitl: &SitlHandle, i: usize) -> f32 {
    -sitl.report()[i].position[2]
}

fn check_clean_flight(summary: &RunSummary, sitl: &SitlHandle) {
    print!("{}", summary.render());
    let report = sitl.report();
    for (d, r) in summary.drones.iter().zip(&report) {
        assert!(d.reached_goal, "{} did not reach its goal: {d:?}", d.name);
        assert_eq!(d.final_phase, "landed", "{}: {d:?}", d.name);
        assert_eq!(d.contacts, 0, "{} touched something", d.name);
        assert!(
            d.min_separation_m.unwrap() > 1.0,
            "{}: separation {:?}",
            d.name,
            d.min_separation_m
        );
        assert!(
            d.policy_setpoints > 20,
            "{} was hardly flown by the policy",
            d.name
        );
        assert!(!r.crashed && !r.armed, "SITL drone {}: {r:?}", r.sysid);
        assert_eq!(
            r.counters.obstacle_collisions + r.counters.drone_collisions,
            0,
            "SITL saw a collision: {r:?}"
        );
    }
}

#[test]
fn px4_swarm_takes_off_flies_to_its_goals_and_lands() {
    let s = spec("px4", Flavour::Px4, SceneKind::Forest, 0.1, 4, 4);
    let f = fly(&s, AutopilotConfig::default(), |_| {});
    let summary = f.daemon.join().unwrap().unwrap();
    check_clean_flight(&summary, &f.rig.sitl);
    // The tlog holds both directions: our setpoints and the autopilots' telemetry.
    let tlog = std::fs::read(s.out_dir.join("demo.tlog")).unwrap();
    assert!(tlog.len() > 10_000, "tlog of {} bytes", tlog.len());
}

#[test]
fn ardupilot_swarm_over_tcp_takes_off_flies_and_lands() {
    let s = spec(
        "ardupilot",
        Flavour::ArduPilot,
        SceneKind::Forest,
        0.1,
        4,
        4,
    );
    let f = fly(&s, AutopilotConfig::default(), |_| {});
    let summary = f.daemon.join().unwrap().unwrap();
    check_clean_flight(&summary, &f.rig.sitl);
}

#[test]
fn a_lost_link_is_not_commanded_its_failsafe_holds_and_it_is_recovered() {
    let s = spec("linkloss", Flavour::Px4, SceneKind::Empty, 0.0, 3, 5);
    let f = fly(&s, AutopilotConfig::default(), |_| {});
    let sitl = &f.rig.sitl;
    let phase = |i: usize| phase_of(&f.bound, i);
    assert!(
        wait_for(40.0, || phase(0) == "flying"),
        "drone 0 never flew under the policy"
    );
    std::thread::sleep(Duration::from_secs(1));
    sitl.silence(0, true);
    let cut = Instant::now();
    // The daemon stops commanding it within 1 s (telemetry older than 0.5 s)...
    let commanding = |i: usize| f.bound.commanding.lock().unwrap()[i];
    assert!(commanding(0), "it was not being commanded before the cut");
    assert!(
        wait_for(1.0, || !commanding(0)),
        "still commanded 1 s after the cut"
    );
    let stopped_after = cut.elapsed();
    // ...and calls the link lost a little later, while the others are still commanded.
    assert!(wait_for(1.0, || phase(0) == "link lost"), "{}", phase(0));
    assert!(commanding(1) || commanding(2));
    // ...and its offboard-loss failsafe (COM_OF_LOSS_T 1 s, hold) engages.
    assert!(
        wait_for(3.0, || sitl.report()[0].mode != "OFFBOARD"),
        "failsafe did not engage"
    );
    let failsafe_after = cut.elapsed();
    let mode = sitl.report()[0].mode.clone();
    assert!(mode.contains("LOITER"), "failsafe mode {mode}");
    let others_before: Vec<f32> = (1..3).map(|i| sitl.report()[i].position[0]).collect();
    std::thread::sleep(Duration::from_secs(2));
    // The others carry on meanwhile.
    let r = sitl.report();
    assert!(
        r[1].mode == "OFFBOARD" || r[1].mode.contains("LAND"),
        "{}",
        r[1].mode
    );
    let moved = (1..3).any(|i| (r[i].position[0] - others_before[i - 1]).abs() > 0.5);
    assert!(moved, "the other drones stopped too");
    sitl.silence(0, false);
    // Recovered: the daemon takes control again and the policy flies it on.
    assert!(
        wait_for(5.0, || phase(0) == "flying"),
        "not recovered: {}",
        phase(0)
    );
    assert!(
        wait_for(3.0, || sitl.report()[0].mode == "OFFBOARD"),
        "not back in offboard: {}",
        sitl.report()[0].mode
    );
    let summary = f.daemon.join().unwrap().unwrap();
    print!("{}", summary.render());
    println!(
        "commands stopped {stopped_after:?} and the failsafe engaged {failsafe_after:?} after the cut"
    );
    let d0 = &summary.drones[0];
    assert_eq!(d0.recoveries, 1, "{d0:?}");
    assert!(
        summary
            .drones
            .iter()
            .all(|d| d.contacts == 0 && d.final_phase == "landed"),
        "{}",
        summary.render()
    );
}

/// Both SITL drones reach OFFBOARD and climb above 3 m within 40 s.
fn assert_both_fly_offboard(sitl: &SitlHandle) {
    assert!(
        wait_for(40.0, || (0..2).all(
            |i| sitl.report()[i].mode == "OFFBOARD" && altitude(sitl, i) > 3.0
        )),
        "the drones never flew"
    );
}

#[test]
fn a_killed_daemon_leaves_the_drones_to_their_offboard_failsafe() {
    let s = spec("killed", Flavour::Px4, SceneKind::Empty, 0.0, 2, 6);
    let rig = rig(&s, AutopilotConfig::default()).unwrap();
    let mut child = spawn_daemon_process(&s, &rig);
    let sitl = &rig.sitl;
    assert_both_fly_offboard(sitl);
    std::thread::sleep(Duration::from_secs(1));
    child.kill().unwrap();
    let _ = child.wait();
    assert!(
        wait_for(3.0, || sitl
            .report()
            .iter()
            .all(|r| r.mode.contains("LOITER"))),
        "failsafe did not engage: {:?}",
        sitl.report()
            .iter()
            .map(|r| r.mode.clone())
            .collect::<Vec<_>>()
    );
    assert!(
        sitl.report()
            .iter()
            .all(|r| r.armed && !r.crashed && -r.position[2] > 2.0)
    );
}

#[test]
fn ctrl_c_and_sigterm_hold_then_land_and_exit() {
    for (k, signal) in ["-INT", "-TERM"].into_iter().enumerate() {
        let s = spec(
            &format!("signal{k}"),
            Flavour::Px4,
            SceneKind::Empty,
            0.0,
            2,
            10 + k as u64,
        );
        let rig = rig(&s, AutopilotConfig::default()).unwrap();
        let mut child = spawn_daemon_process(&s, &rig);
        let sitl = &rig.sitl;
        assert_both_fly_offboard(sitl);
        let t = Instant::now();
        let sent = std::process::Command::new("kill")
            .arg(signal)
            .arg(child.id().to_string())
            .status()
            .unwrap();
        assert!(sent.success());
        let status = child.wait().unwrap();
        assert!(status.success(), "{signal}: daemon exited with {status}");
        assert!(
            t.elapsed() < Duration::from_secs(8),
            "{signal}: took {:?} to stop",
            t.elapsed()
        );
        let mut out = String::new();
        std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut out).unwrap();
        assert!(
            out.contains("run summary"),
            "{signal}: no summary printed: {out}"
        );
        assert!(
            sitl.report().iter().all(|r| r.mode == "AUTO.LAND"),
            "{signal}: {:?}",
            sitl.report()
                .iter()
                .map(|r| r.mode.clone())
                .collect::<Vec<_>>()
        );
    }
}

#[test]
fn a_hung_policy_sends_nothing_stale() {
    let mut s = spec("hung", Flavour::Px4, SceneKind::Empty, 0.0, 2, 7);
    s.arena = 100.0; // long enough that nobody arrives before the stall
    let f = fly(&s, AutopilotConfig::default(), |_| {});
    let sitl = &f.rig.sitl;
    let phase = |i: usize| phase_of(&f.bound, i);
    assert!(
        wait_for(40.0, || phase(0) == "flying" && phase(1) == "flying"),
        "not flying under the policy"
    );
    std::thread::sleep(Duration::from_secs(1));
    let sp0 = sitl.report()[0].counters.setpoints;
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        sitl.report()[0].counters.setpoints > sp0 + 2,
        "setpoints were not flowing"
    );
    f.control.stall_policy_ms.store(2000, Ordering::Relaxed);
    // No fresh output, no setpoint: PX4's offboard-loss failsafe takes over.
    assert!(
        wait_for(4.0, || sitl
            .report()
            .iter()
            .all(|r| r.mode.contains("LOITER"))),
        "failsafe did not engage"
    );
    let sp_after = sitl.report()[0].counters.setpoints;
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        sitl.report()[0].counters.setpoints,
        sp_after,
        "setpoints kept flowing from a hung policy"
    );
    f.control.stall_policy_ms.store(0, Ordering::Relaxed);
    // The autopilots left OFFBOARD on their own: the daemon stands down and does not fight them.
    assert!(
        wait_for(3.0, || (0..2).all(|i| phase(i) == "aborted")),
        "{:?}",
        f.bound.phases.lock().unwrap()
    );
    f.control.stop.store(true, Ordering::Relaxed);
    let summary = f.daemon.join().unwrap().unwrap();
    print!("{}", summary.render());
    assert!(
        summary
            .drones
            .iter()
            .all(|d| d.interventions.policy_stale > 0)
    );
    assert!(
        sitl.report()
            .iter()
            .all(|r| r.armed && r.mode.contains("LOITER"))
    );
}

#[test]
fn a_stop_holds_then_lands_every_airborne_vehicle() {
    let mut s = spec("stop", Flavour::Px4, SceneKind::Empty, 0.0, 2, 8);
    s.arena = 100.0;
    let f = fly(&s, AutopilotConfig::default(), |_| {});
    let sitl = &f.rig.sitl;
    let phase = |i: usize| phase_of(&f.bound, i);
    assert!(
        wait_for(30.0, || phase(0) == "flying" && phase(1) == "flying"),
        "not flying under the policy"
    );
    let t = Instant::now();
    f.control.stop.store(true, Ordering::Relaxed);
    let summary = f.daemon.join().unwrap().unwrap();
    assert!(
        t.elapsed() < Duration::from_secs(6),
        "the daemon took {:?} to stop",
        t.elapsed()
    );
    assert!(
        summary.drones.iter().all(|d| d.final_phase == "landing"),
        "{}",
        summary.render()
    );
    assert!(
        sitl.report().iter().all(|r| r.mode == "AUTO.LAND"),
        "{:?}",
        sitl.report()
    );
    assert!(
        wait_for(30.0, || sitl.report().iter().all(|r| !r.armed)),
        "the drones did not land"
    );
    assert!(sitl.report().iter().all(|r| !r.crashed));
}

#[test]
fn a_drone_stopped_in_a_narrow_gap_clears_it_before_landing() {
    // Two tall buildings 1.6 m apart (north-south gap from north 20 to 30), the drone
    // taking off in the gap, 3 m from its south end; the mission ends 0.2 s after the
    // policy takes over, while it is still in there. It must not come down in the gap
    // (0.5 m each side) but fly out of the nearer (south) end and land with room.
    let wall = |y: f32| Obstacle::Box {
        x: 25.0,
        y,
        half_x: 5.0,
        half_y: 3.0,
        yaw: 0.0,
        height: 30.0,
    };
    let scene = Scene {
        name: "gap".into(),
        kind: None,
        density: None,
        seed: None,
        arena: Arena::square(50.0),
        origin: GeoOrigin::default(),
        obstacles: vec![wall(25.0 - 0.8 - 3.0), wall(25.0 + 0.8 + 3.0)],
        starts: vec![Vec3::new(23.0, 25.0, -6.0)],
        goals: vec![Vec3::new(23.0, 45.0, -6.0)],
    };
    let world = scene.world();
    let s = spec("gap", Flavour::Px4, SceneKind::Empty, 0.0, 1, 3);
    let f = fly_rig(
        rig_for(scene, &s, AutopilotConfig::default()).unwrap(),
        |c| {
            c.daemon.mission_timeout_s = 0.2;
        },
    );
    assert!(
        wait_for(60.0, || phase_of(&f.bound, 0) == "clearing"),
        "never cleared: {}",
        phase_of(&f.bound, 0)
    );
    let summary = f.daemon.join().unwrap().unwrap();
    print!("{}", summary.render());
    let r = &f.rig.sitl.report()[0];
    assert_eq!(summary.drones[0].final_phase, "landed", "{summary:?}");
    assert!(!r.crashed && !r.armed, "{r:?}");
    assert_eq!(r.counters.obstacle_collisions, 0, "{r:?}");
    let [x, y, _] = r.position;
    let room = world.clearance_fast(Vec3::new(x, y, -0.01), 5.0);
    assert!(
        x < 20.0 && room > 1.3,
        "came down at ({x}, {y}) with {room} m of room"
    );
}

#[test]
fn decentralised_one_process_per_drone_each_flies_its_own() {
    // ArduPilot-style TCP: every client is a link of its own, so two daemons can both hear
    // every vehicle (as onboard computers on a mesh would).
    let s = spec("decentral", Flavour::ArduPilot, SceneKind::Empty, 0.0, 2, 9);
    logs();
    let rig = rig(&s, AutopilotConfig::default()).unwrap();
    let daemons: Vec<_> = [1u8, 2]
        .into_iter()
        .map(|own| {
            let mut file = rig.file.clone();
            file.daemon.control = swarmpilot::daemon::config::ControlMode::Decentralised;
            file.daemon.own = Some(own);
            file.daemon.tlog = None;
            let cfg = Config::resolve(file, Path::new("<test>")).unwrap();
            std::thread::spawn(move || {
                run_blocking(
                    cfg,
                    Arc::new(Control::default()),
                    Arc::new(Bound::default()),
                )
            })
        })
        .collect();
    for (k, d) in daemons.into_iter().enumerate() {
        let summary = d.join().unwrap().unwrap();
        print!("{}", summary.render());
        let (mine, other) = (&summary.drones[k], &summary.drones[1 - k]);
        // What is checked here is who commands whom; flight quality is the policy's (the
        // two flights above check it).
        assert_eq!(mine.final_phase, "landed", "{mine:?}");
        assert!(mine.policy_setpoints > 20);
        assert_eq!(other.final_phase, "observed");
        assert_eq!(
            other.policy_setpoints, 0,
            "a decentralised daemon commanded another drone"
        );
        assert_eq!(other.commands.issued, 0);
        assert!(
            mine.min_separation_m.is_some(),
            "the other drone was not observed"
        );
    }
    assert!(rig.sitl.report().iter().all(|r| !r.armed && !r.crashed));
}

/// A scripted impostor: our own UDP socket speaking MAVLink as a PX4 autopilot.
struct FakeAutopilot {
    sock: UdpSocket,
    seq: u8,
    sysid: u8,
}

impl FakeAutopilot {
    fn new(sysid: u8) -> Self {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        Self {
            sock,
            seq: 0,
            sysid,
        }
    }

    fn send(&mut self, to: std::net::SocketAddr, msg: &MavMessage) {
        let mut buf = Vec::new();
        let h = MavHeader {
            system_id: self.sysid.into(),
            component_id: 1,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        wire::encode(&mut buf, h, msg, None);
        self.sock.send_to(&buf, to).unwrap();
    }

    fn heartbeat(&mut self, to: std::net::SocketAddr) {
        self.send(
            to,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                ..Default::default()
            }),
        );
    }
}

#[test]
fn hostile_input_is_counted_and_bad_vehicles_quarantined() {
    let dir = out_dir("hostile");
    let text = format!(
        r#"
        [daemon]
        policy = "{}"
        start_timeout_s = 6.0
        [[vehicle]]
        endpoint = "udpin:127.0.0.1:0"
        sysid = 1
        goal = {{ ned = [50.0, 50.0, -5.0] }}
        [[vehicle]]
        endpoint = "udpin:127.0.0.1:0"
        sysid = 2
        goal = {{ ned = [60.0, 50.0, -5.0] }}
        "#,
        model().display()
    );
    let cfg = Config::resolve(
        FileConfig::parse(&text, &dir.join("h.toml")).unwrap(),
        &dir.join("h.toml"),
    )
    .unwrap();
    let control = Arc::new(Control::default());
    let bound = Arc::new(Bound::default());
    let (c, b) = (control.clone(), bound.clone());
    let daemon = std::thread::spawn(move || run_blocking(cfg, c, b));
    assert!(wait_for(5.0, || bound
        .addrs
        .lock()
        .unwrap()
        .iter()
        .flatten()
        .count()
        == 2));
    let addrs: Vec<_> = bound
        .addrs
        .lock()
        .unwrap()
        .iter()
        .map(|a| a.unwrap())
        .collect();
    let frame = swarmpilot::daemon::frame::GeoFrame::new(GeoOrigin::default());
    // Vehicle 1: garbage, a corrupted frame, then NaN positions.
    let mut a = FakeAutopilot::new(1);
    a.sock
        .send_to(b"\x00\x01garbage that is not mavlink\xfe\xfe", addrs[0])
        .unwrap();
    let mut bad = Vec::new();
    wire::encode(
        &mut bad,
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        },
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        None,
    );
    let last = bad.len() - 1;
    bad[last] ^= 0xFF; // checksum broken
    a.sock.send_to(&bad, addrs[0]).unwrap();
    a.heartbeat(addrs[0]);
    let (lat, lon, alt) = frame.to_geodetic(swarmpilot_sitl::Vec3::new(10.0, 10.0, 0.0));
    a.send(
        addrs[0],
        &MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            lat: (lat * 1e7) as i32,
            lon: (lon * 1e7) as i32,
            alt: (alt * 1e3) as i32,
            ..Default::default()
        }),
    );
    a.send(
        addrs[0],
        &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x: f32::NAN,
            ..Default::default()
        }),
    );
    // Vehicle 2: two sources claim sysid 2.
    let mut b1 = FakeAutopilot::new(2);
    let mut b2 = FakeAutopilot::new(2);
    b1.heartbeat(addrs[1]);
    std::thread::sleep(Duration::from_millis(100));
    b2.heartbeat(addrs[1]);
    let summary = daemon.join().unwrap().unwrap();
    print!("{}", summary.render());
    let (d1, d2) = (&summary.drones[0], &summary.drones[1]);
    assert_eq!(d1.final_phase, "quarantined");
    assert!(
        d1.reason.as_deref().unwrap().contains("not finite"),
        "{d1:?}"
    );
    assert!(d1.link.garbage_bytes > 10, "{:?}", d1.link);
    assert_eq!(d1.link.bad_crc, 1, "{:?}", d1.link);
    assert_eq!(d2.final_phase, "quarantined");
    assert!(
        d2.reason.as_deref().unwrap().contains("two sources"),
        "{d2:?}"
    );
    // Nothing but heartbeats went to the quarantined impostors.
    let mut buf = [0u8; 512];
    a.sock
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut scanner = wire::Scanner::new(None);
    while let Ok((n, _)) = a.sock.recv_from(&mut buf) {
        scanner.push(&buf[..n]);
        while let Some(wire::Scanned::Frame(f)) = scanner.next_frame() {
            assert!(
                matches!(
                    f.message,
                    MavMessage::HEARTBEAT(_)
                        | MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                            ..
                        })
                ),
                "sent {:?} to a quarantined vehicle",
                f.message
            );
        }
        scanner.end_datagram();
    }
}
