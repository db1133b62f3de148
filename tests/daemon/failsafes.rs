//! When things go wrong or stop: a lost link, a killed daemon, Ctrl-C and SIGTERM, a hung
//! policy, and a stop.

use super::*;

#[test]
fn a_lost_link_is_not_commanded_its_failsafe_holds_and_it_is_recovered() {
    let s = spec("linkloss", Flavour::Px4, SceneKind::Empty, 0.0, 3, 5);
    // Hold on companion loss, so that there is a vehicle in the air to recover.
    let f = fly(&s, AutopilotConfig::default(), |f| {
        f.failsafe.on_companion_loss = CompanionLoss::Hold
    });
    let sitl = &f.rig.sitl;
    let phase = |i: usize| phase_of(&f.bound, i);
    let commanding = |i: usize| f.bound.commanding.lock().unwrap()[i];
    assert!(
        wait_for(40.0, || phase(0) == "flying" && commanding(0)),
        "drone 0 never flew under the policy"
    );
    sitl.silence(0, true);
    let cut = Instant::now();
    // The daemon stops commanding it (telemetry older than 0.5 s: the paused-clock test in
    // src/daemon/vehicle/tests.rs holds it to 600 ms; here, on a shared machine, only that
    // it does, and how long it took is printed)...
    assert!(
        wait_for(20.0, || !commanding(0)),
        "still commanded 20 s after the cut"
    );
    let stopped_after = cut.elapsed();
    // ...and calls the link lost a little later, while the others are still commanded.
    assert!(wait_for(20.0, || phase(0) == "link lost"), "{}", phase(0));
    assert!(
        wait_for(20.0, || phase(0) == "link lost"
            && (commanding(1) || commanding(2))),
        "the others were not commanded while drone 0's link was lost"
    );
    // ...and its offboard-loss failsafe (COM_OF_LOSS_T 1 s, hold) engages.
    assert!(
        wait_for(20.0, || sitl.report()[0].mode != "OFFBOARD"),
        "failsafe did not engage"
    );
    let failsafe_after = cut.elapsed();
    let mode = sitl.report()[0].mode.clone();
    assert!(mode.contains("LOITER"), "failsafe mode {mode}");
    // The others carry on meanwhile.
    let others_before: Vec<f32> = (1..3).map(|i| sitl.report()[i].position[0]).collect();
    let moved = |r: &[swarmpilot_sitl::autopilot::server::DroneReport]| {
        (1..3).any(|i| (r[i].position[0] - others_before[i - 1]).abs() > 0.5)
    };
    assert!(
        wait_for(20.0, || moved(&sitl.report())),
        "the other drones stopped too"
    );
    let r = sitl.report();
    assert!(
        r[1].mode == "OFFBOARD" || r[1].mode.contains("LAND"),
        "{}",
        r[1].mode
    );
    assert!(
        r[0].mode.contains("LOITER"),
        "drone 0 left its failsafe hold while cut off: {}",
        r[0].mode
    );
    sitl.silence(0, false);
    // Recovered: the daemon takes control again and the policy flies it on.
    assert!(
        wait_for(30.0, || phase(0) == "flying"),
        "not recovered: {}",
        phase(0)
    );
    assert!(
        wait_for(20.0, || sitl.report()[0].mode == "OFFBOARD"),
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

/// Both SITL drones reach OFFBOARD and climb above 3 m within 60 s.
fn assert_both_fly_offboard(sitl: &SitlHandle) {
    assert!(
        wait_for(60.0, || (0..2).all(
            |i| sitl.report()[i].mode == "OFFBOARD" && altitude(sitl, i) > 3.0
        )),
        "the drones never flew"
    );
}

/// Kills the daemon flying `flavour` drones (with `[failsafe]` as `tweak` leaves it) once
/// they fly, and returns the SITL: the drones are left to the failsafe the daemon set.
fn kill_daemon_in_flight(name: &str, flavour: Flavour, tweak: impl FnOnce(&mut FileConfig)) -> Rig {
    let s = spec(name, flavour, SceneKind::Empty, 0.0, 2, 6);
    let mut rig = rig(&s, AutopilotConfig::default()).unwrap();
    tweak(&mut rig.file);
    let mut child = spawn_daemon_process(&s, &rig);
    let external = match flavour {
        Flavour::Px4 => "OFFBOARD",
        Flavour::ArduPilot => "GUIDED",
    };
    assert!(
        wait_for(60.0, || (0..2).all(|i| rig.sitl.report()[i].mode
            == external
            && altitude(&rig.sitl, i) > 3.0)),
        "the drones never flew"
    );
    // Killed while it streams setpoints to both.
    let setpoints = |i: usize| rig.sitl.report()[i].counters.setpoints;
    let before: Vec<u64> = (0..2).map(setpoints).collect();
    assert!(
        wait_for(20.0, || (0..2).all(|i| setpoints(i) >= before[i] + 5)),
        "the daemon was not streaming setpoints"
    );
    child.kill().unwrap();
    let _ = child.wait();
    rig
}

/// Waits until every SITL drone is in `mode` (generously: which failsafe acts is the
/// point, not how fast), then until every one is down and disarmed.
fn assert_all_end_in(sitl: &SitlHandle, mode: &str, secs: f64) {
    assert!(
        wait_for(secs, || sitl.report().iter().all(|r| r.mode == mode)),
        "not all in {mode}: {:?}",
        sitl.report()
            .iter()
            .map(|r| r.mode.clone())
            .collect::<Vec<_>>()
    );
    assert!(
        wait_for(30.0, || sitl
            .report()
            .iter()
            .all(|r| !r.armed && !r.crashed() && -r.position[2] < 0.2)),
        "not all landed: {:?}",
        sitl.report()
    );
}

#[test]
fn a_killed_daemon_leaves_px4_drones_to_land_as_it_set_them() {
    // COM_OBL_RC_ACT = 4, set by the daemon: without it, the SITL's PX4 default (0) would
    // degrade to a drifting descent, as real PX4 without RC does.
    let rig = kill_daemon_in_flight("killed-px4", Flavour::Px4, |_| {});
    assert_all_end_in(&rig.sitl, "AUTO.LAND", 20.0);
}

#[test]
fn a_killed_daemon_leaves_ardupilot_drones_to_their_gcs_failsafe() {
    // FS_GCS_ENABLE = 5 and SYSID_MYGCS = 245, set by the daemon: ArduPilot's default (0)
    // would hover in GUIDED for ever. FS_GCS_TIMEOUT is 5 s.
    let rig = kill_daemon_in_flight("killed-ap", Flavour::ArduPilot, |_| {});
    assert_all_end_in(&rig.sitl, "LAND", 30.0);
}

#[test]
fn a_killed_daemon_leaves_px4_drones_to_hold_when_asked() {
    let rig = kill_daemon_in_flight("killed-hold", Flavour::Px4, |f| {
        f.failsafe.on_companion_loss = CompanionLoss::Hold
    });
    assert!(
        wait_for(20.0, || rig
            .sitl
            .report()
            .iter()
            .all(|r| r.mode == "AUTO.LOITER")),
        "{:?}",
        rig.sitl.report()
    );
    // The point: 2 s later nothing has changed, still holding in the air.
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        rig.sitl
            .report()
            .iter()
            .all(|r| r.mode == "AUTO.LOITER" && r.armed && -r.position[2] > 2.0),
        "{:?}",
        rig.sitl.report()
    );
}

#[test]
fn an_ardupilot_vehicle_asked_to_hold_on_companion_loss_is_refused() {
    let s = spec("ap-hold", Flavour::ArduPilot, SceneKind::Empty, 0.0, 1, 7);
    let f = fly(&s, AutopilotConfig::default(), |f| {
        f.failsafe.on_companion_loss = CompanionLoss::Hold;
        f.daemon.start_timeout_s = 10.0;
    });
    let summary = f.daemon.join().unwrap().unwrap();
    let d = &summary.drones[0];
    assert_eq!(d.final_phase, "aborted", "{d:?}");
    assert!(
        d.reason.as_deref().unwrap_or("").contains("FS_GCS_ENABLE"),
        "{d:?}"
    );
    assert!(!f.rig.sitl.report()[0].armed);
}

#[test]
fn a_vehicle_that_would_wait_too_long_after_companion_loss_is_refused() {
    let s = spec("slow-loss", Flavour::Px4, SceneKind::Empty, 0.0, 1, 8);
    let ap = AutopilotConfig {
        offboard_loss_timeout: 30.0,
        ..AutopilotConfig::default()
    };
    let f = fly(&s, ap, |f| f.daemon.start_timeout_s = 10.0);
    let summary = f.daemon.join().unwrap().unwrap();
    let d = &summary.drones[0];
    assert_eq!(d.final_phase, "aborted", "{d:?}");
    let why = d.reason.as_deref().unwrap_or("");
    assert!(
        why.contains("COM_OF_LOSS_T = 30") && why.contains("max_reaction_s = 10"),
        "{d:?}"
    );
    assert!(!f.rig.sitl.report()[0].armed);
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
        // It exits (a hang fails here, not by hanging the test); how fast is printed.
        let mut status = None;
        let exited = wait_for(60.0, || {
            status = child.try_wait().unwrap();
            status.is_some()
        });
        if !exited {
            let _ = child.kill();
        }
        assert!(exited, "{signal}: still running {:?} after it", t.elapsed());
        let status = status.unwrap();
        println!("{signal}: stopped in {:?}", t.elapsed());
        assert!(status.success(), "{signal}: daemon exited with {status}");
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
    // Its answers come after the deadline and are dropped.
    hung_policy("hung", None, 2000, |d| d.interventions.policy_stale > 0);
}

#[test]
fn a_slow_answer_in_time_is_not_flown_on_telemetry_it_outlived() {
    // Its answers come within a long deadline, but no frame is read while the policy runs:
    // the telemetry they would be flown on is older than safety.telemetry_timeout_s.
    hung_policy("slow", Some(5.0), 1000, |d| {
        d.interventions.telemetry_stale > 0
    });
}

#[test]
fn a_hold_is_not_sent_on_telemetry_a_slow_policy_outlived() {
    // Vehicle 1's goal is where its take-off ends: it arrives at once and holds there while
    // vehicle 0 flies on. Then each answer takes 1 s of a 5 s deadline and no frame is read
    // meanwhile, so vehicle 1's telemetry is 1 s old when its hold would go out. Its
    // autopilot waits 5 s for setpoints, so holds sent each second would keep it in OFFBOARD.
    let mut s = spec("slow-hold", Flavour::Px4, SceneKind::Empty, 0.0, 2, 7);
    s.arena = 100.0;
    let ap = AutopilotConfig {
        offboard_loss_timeout: 5.0,
        ..AutopilotConfig::default()
    };
    let rig = rig(&s, ap).unwrap();
    let start = rig.scene.starts[1];
    let f = fly_rig(rig, |f| {
        f.failsafe.on_companion_loss = CompanionLoss::Hold;
        f.safety.policy_timeout_s = 5.0;
        f.daemon.on_arrival = OnArrival::Hold;
        f.vehicles[1].goal = GoalSpec::Ned {
            ned: start.to_array(),
        };
    });
    let sitl = &f.rig.sitl;
    let phase = |i: usize| phase_of(&f.bound, i);
    assert!(
        wait_for(40.0, || phase(0) == "flying" && phase(1) == "arrived"),
        "{:?}",
        f.bound.phases.lock().unwrap()
    );
    let held = sitl.report()[1].counters.setpoints;
    assert!(
        wait_for(20.0, || sitl.report()[1].counters.setpoints > held + 2),
        "holds were not flowing"
    );
    f.control.stall_policy_ms.store(1000, Ordering::Relaxed);
    // The tick already past its inference may still send one.
    std::thread::sleep(Duration::from_millis(200));
    let before = sitl.report()[1].counters.setpoints;
    std::thread::sleep(Duration::from_secs(3));
    let during = sitl.report()[1].counters.setpoints - before;
    assert!(during <= 1, "{during} holds sent on telemetry a second old");
    f.control.stall_policy_ms.store(0, Ordering::Relaxed);
    f.control.stop.store(true, Ordering::Relaxed);
    let summary = f.daemon.join().unwrap().unwrap();
    print!("{}", summary.render());
    assert!(summary.drones[1].interventions.telemetry_stale > 0);
}

/// Two drones fly under the policy until it takes `stall_ms` per batch (the deadline
/// `policy_timeout_s`, or the default): not one setpoint more goes out, the autopilots'
/// offboard-loss failsafe takes over, and every drone's summary shows `why`.
fn hung_policy(
    name: &str,
    policy_timeout_s: Option<f32>,
    stall_ms: u64,
    why: impl Fn(&swarmpilot::daemon::summary::DroneSummary) -> bool,
) {
    let mut s = spec(name, Flavour::Px4, SceneKind::Empty, 0.0, 2, 7);
    s.arena = 100.0; // long enough that nobody arrives before the stall
    let f = fly(&s, AutopilotConfig::default(), |f| {
        f.failsafe.on_companion_loss = CompanionLoss::Hold;
        if let Some(t) = policy_timeout_s {
            f.safety.policy_timeout_s = t;
        }
    });
    let sitl = &f.rig.sitl;
    let phase = |i: usize| phase_of(&f.bound, i);
    assert!(
        wait_for(40.0, || phase(0) == "flying" && phase(1) == "flying"),
        "not flying under the policy"
    );
    let sp0 = sitl.report()[0].counters.setpoints;
    assert!(
        wait_for(20.0, || sitl.report()[0].counters.setpoints > sp0 + 2),
        "setpoints were not flowing"
    );
    f.control.stall_policy_ms.store(stall_ms, Ordering::Relaxed);
    // No fresh output, no setpoint: PX4's offboard-loss failsafe takes over.
    assert!(
        wait_for(20.0, || sitl
            .report()
            .iter()
            .all(|r| r.mode.contains("LOITER"))),
        "failsafe did not engage"
    );
    let sp_after = sitl.report()[0].counters.setpoints;
    // The point: while the policy is still hung, not one setpoint more.
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        sitl.report()[0].counters.setpoints,
        sp_after,
        "setpoints kept flowing from a hung policy"
    );
    f.control.stall_policy_ms.store(0, Ordering::Relaxed);
    // The autopilots left OFFBOARD on their own: the daemon stands down and does not fight them.
    assert!(
        wait_for(20.0, || (0..2).all(|i| phase(i) == "aborted")),
        "{:?}",
        f.bound.phases.lock().unwrap()
    );
    f.control.stop.store(true, Ordering::Relaxed);
    let summary = f.daemon.join().unwrap().unwrap();
    print!("{}", summary.render());
    assert!(summary.drones.iter().all(why), "{:?}", summary.drones);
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
    // It stops (a hang fails here, not by hanging the test); how fast is printed.
    assert!(
        wait_for(60.0, || f.daemon.is_finished()),
        "the daemon was still running {:?} after the stop",
        t.elapsed()
    );
    println!("stopped in {:?}", t.elapsed());
    let summary = f.daemon.join().unwrap().unwrap();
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
    assert!(sitl.report().iter().all(|r| !r.crashed()));
}
