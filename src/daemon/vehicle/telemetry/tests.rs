//! Telemetry's checks: NaN and absurd values, the speed window, backlogs, obstacle readings.

use super::*;
use mavlink::dialects::common::{GLOBAL_POSITION_INT_DATA, LOCAL_POSITION_NED_DATA};
use swarmpilot_sitl::scene::GeoOrigin;

#[tokio::test(start_paused = true)]
async fn nan_and_jumps_are_refused_and_not_kept() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let mut t = Telemetry::default();
    let nan = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        x: f32::NAN,
        ..Default::default()
    });
    assert!(t.update(&nan, Instant::now(), &frame).is_err());
    assert!(t.local.is_none());
    let o = GeoOrigin::default();
    let gpi = |dlat: f64| {
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            lat: ((o.lat + dlat) * 1e7) as i32,
            lon: (o.lon * 1e7) as i32,
            alt: (o.alt * 1e3) as i32,
            ..Default::default()
        })
    };
    t.update(&gpi(0.0), Instant::now(), &frame).unwrap();
    tokio::time::advance(std::time::Duration::from_millis(100)).await;
    let err = t.update(&gpi(0.01), Instant::now(), &frame).unwrap_err();
    assert!(err.0.contains("moved"), "{err}");
    assert!(
        t.global.unwrap().pos.length() < 0.05,
        "the jump was not kept"
    );
    t.update(&gpi(1e-5), Instant::now(), &frame).unwrap();
    assert!((t.global.unwrap().pos.x - 1.11).abs() < 0.02);
}

#[tokio::test(start_paused = true)]
async fn a_position_beyond_10_km_or_a_velocity_over_60_m_s_is_refused() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let o = GeoOrigin::default();
    let gpi = |dlat: f64, vx_cm_s: i16| {
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            lat: ((o.lat + dlat) * 1e7) as i32,
            lon: (o.lon * 1e7) as i32,
            alt: (o.alt * 1e3) as i32,
            vx: vx_cm_s,
            ..Default::default()
        })
    };
    let mut t = Telemetry::default();
    // 0.1 degree of latitude: 11 km north of the origin, as a first fix.
    let far = t.update(&gpi(0.1, 0), Instant::now(), &frame).unwrap_err();
    assert!(
        far.0.contains("position") && far.0.contains("exceeds"),
        "{far}"
    );
    assert!(t.global.is_none(), "not kept");
    let fast = t
        .update(&gpi(0.0, 6_100), Instant::now(), &frame)
        .unwrap_err();
    assert!(
        fast.0.contains("velocity") && fast.0.contains("exceeds"),
        "{fast}"
    );
    assert!(t.global.is_none(), "not kept");
    t.update(&gpi(0.05, 5_900), Instant::now(), &frame).unwrap();
    assert!(
        (t.global.unwrap().pos.x - 5_559.0).abs() < 10.0,
        "5.6 km, 59 m/s: kept"
    );
}

#[tokio::test(start_paused = true)]
async fn a_position_of_0_0_before_a_fix_is_no_position_not_an_absurd_one() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let mut t = Telemetry::default();
    let unfixed = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA::default());
    t.update(&unfixed, Instant::now(), &frame).unwrap();
    assert!(t.global.is_none());
    let o = GeoOrigin::default();
    let fixed = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        lat: (o.lat * 1e7) as i32,
        lon: (o.lon * 1e7) as i32,
        alt: (o.alt * 1e3) as i32,
        ..Default::default()
    });
    t.update(&fixed, Instant::now(), &frame).unwrap();
    assert!(t.global.unwrap().pos.length() < 0.05);
    // Once fixed, a report of no fix keeps the last real sample rather than replacing it.
    tokio::time::advance(std::time::Duration::from_millis(100)).await;
    t.update(&unfixed, Instant::now(), &frame).unwrap();
    assert!(t.global.unwrap().pos.length() < 0.05);
}

#[tokio::test(start_paused = true)]
async fn a_long_status_text_arrives_whole_from_its_chunks() {
    use swarmpilot_sitl::autopilot::drone::statustexts;
    let frame = GeoFrame::new(GeoOrigin::default());
    let sev = mavlink::dialects::common::MavSeverity::MAV_SEVERITY_CRITICAL;
    let mut t = Telemetry::default();
    for text in [
        "Crash detected: collided with an obstacle, motors off",
        &"x".repeat(100),
        "short",
        "é".repeat(40).as_str(),
    ] {
        let msgs = statustexts(sev, text, 7);
        for m in &msgs {
            t.update(m, Instant::now(), &frame).unwrap();
        }
        assert_eq!(t.last_text.as_deref(), Some(text), "{} chunks", msgs.len());
    }
    // A chunk lost in between: the text is not made up from the rest.
    t.last_text = None;
    let msgs = statustexts(sev, &"y".repeat(120), 8);
    for m in [&msgs[0], &msgs[2]] {
        t.update(m, Instant::now(), &frame).unwrap();
    }
    assert_eq!(t.last_text, None);
}

/// GLOBAL_POSITION_INT `north` metres north of the default origin.
fn north_of_origin(north: f64) -> MavMessage {
    let o = GeoOrigin::default();
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        lat: ((o.lat + north / 111_195.0) * 1e7) as i32,
        lon: (o.lon * 1e7) as i32,
        alt: (o.alt * 1e3) as i32,
        ..Default::default()
    })
}

/// How many 50 ms samples moving `step` metres each are taken before one is refused.
async fn samples_until_refused(step: f64) -> Option<usize> {
    let frame = GeoFrame::new(GeoOrigin::default());
    let mut t = Telemetry::default();
    for k in 0..40 {
        if t.update(&north_of_origin(step * k as f64), Instant::now(), &frame)
            .is_err()
        {
            return Some(k);
        }
        tokio::time::advance(std::time::Duration::from_millis(50)).await;
    }
    None
}

/// GLOBAL_POSITION_INT `north` m north of the origin, measured at `boot_ms`.
fn north_at(north: f64, boot_ms: u32) -> MavMessage {
    let MavMessage::GLOBAL_POSITION_INT(mut g) = north_of_origin(north) else {
        unreachable!()
    };
    g.time_boot_ms = boot_ms;
    MavMessage::GLOBAL_POSITION_INT(g)
}

#[tokio::test(start_paused = true)]
async fn a_backlog_after_a_link_stall_is_judged_by_when_it_was_measured() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let mut t = Telemetry::default();
    // 10 m/s north at 50 Hz, 1 s as it comes, then a 2 s stall whose 100 samples
    // arrive in one read: 20 m apart at one arrival instant.
    let (mut north, mut boot) = (0.0, 10_000);
    for _ in 0..50 {
        t.update(&north_at(north, boot), Instant::now(), &frame)
            .unwrap();
        tokio::time::advance(Duration::from_millis(20)).await;
        (north, boot) = (north + 0.2, boot + 20);
    }
    tokio::time::advance(Duration::from_secs(2)).await;
    for k in 0..100 {
        t.update(&north_at(north, boot), Instant::now(), &frame)
            .unwrap_or_else(|e| panic!("backlog sample {k}: {e}"));
        (north, boot) = (north + 0.2, boot + 20);
    }
    // A jump within the backlog is still one: 100 m in its 20 ms.
    let e = t.update(&north_at(north + 100.0, boot), Instant::now(), &frame);
    assert!(e.is_err(), "{e:?}");
    // A clock that stands still is no clock: the same backlog is judged by arrival.
    let mut t = Telemetry::default();
    t.update(&north_at(0.0, 5), Instant::now(), &frame).unwrap();
    tokio::time::advance(Duration::from_secs(2)).await;
    let refused = (1..100).find(|&k| {
        t.update(&north_at(0.2 * f64::from(k), 5), Instant::now(), &frame)
            .is_err()
    });
    assert!(refused.is_some_and(|k| k > 25), "{refused:?}");
}

#[tokio::test(start_paused = true)]
async fn a_clock_that_crawls_then_leaps_cannot_empty_the_speed_window() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let mut t = Telemetry::default();
    // Samples 50 ms apart whose time_boot_ms creeps 1 ms each: their stamps bunch up at
    // the first arrival, a second and more behind the present.
    for k in 0..30 {
        t.update(&north_at(0.0, 10_000 + k), Instant::now(), &frame)
            .unwrap();
        tokio::time::advance(Duration::from_millis(50)).await;
    }
    // Then the true clock and a kilometre away: judged against where it last was.
    let e = t.update(&north_at(1_000.0, 11_500), Instant::now(), &frame);
    assert!(e.is_err(), "{e:?}");
    // A vehicle heard again after a long silence may have moved far: as far as it could fly.
    tokio::time::advance(Duration::from_secs(30)).await;
    t.update(&north_at(900.0, 41_500), Instant::now(), &frame)
        .unwrap();
}

#[tokio::test(start_paused = true)]
async fn a_heartbeat_of_no_autopilot_is_not_the_vehicles() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let mut t = Telemetry::default();
    let beat = |autopilot, custom_mode, base_mode| {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            autopilot,
            custom_mode,
            base_mode,
            ..Default::default()
        })
    };
    let armed = MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    t.update(
        &beat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, 4, armed),
        Instant::now(),
        &frame,
    )
    .unwrap();
    t.update(
        &beat(MavAutopilot::MAV_AUTOPILOT_INVALID, 0, MavModeFlag::empty()),
        Instant::now(),
        &frame,
    )
    .unwrap();
    assert_eq!(
        (t.armed, t.custom_mode, t.flavour),
        (true, 4, Some(Flavour::ArduPilot))
    );
}

#[tokio::test(start_paused = true)]
async fn a_flood_of_positions_keeps_the_speed_window_bounded() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let mut t = Telemetry::default();
    // 20,000 at one instant (a stalled clock), then 1 s of them 1 ms apart.
    for _ in 0..20_000 {
        t.update(&north_at(0.0, 7), Instant::now(), &frame).unwrap();
    }
    assert_eq!(t.recent.len(), 1);
    for _ in 0..1000 {
        tokio::time::advance(Duration::from_millis(1)).await;
        t.update(&north_at(0.0, 7), Instant::now(), &frame).unwrap();
    }
    assert!(t.recent.len() <= 251, "{}", t.recent.len());
    // Still judged against where it was: a jump is refused.
    let e = t.update(&north_at(100.0, 7), Instant::now(), &frame);
    assert!(e.is_err(), "{e:?}");
}

#[tokio::test(start_paused = true)]
async fn a_fast_drift_is_refused_however_finely_it_is_sampled() {
    // 120 m/s in 6 m steps: each step alone is within MAX_SPEED * dt + the noise allowance.
    assert!(matches!(samples_until_refused(6.0).await, Some(k) if k <= 3));
    // 70 m/s: caught once the window holds more than the noise allowance.
    assert!(matches!(samples_until_refused(3.5).await, Some(k) if k <= 20));
    // 50 m/s, fast but possible, for 2 s.
    assert_eq!(samples_until_refused(2.5).await, None);
}

fn obstacle_distance(frame: MavFrame, bins: &[(usize, u16)]) -> MavMessage {
    use mavlink::dialects::common::OBSTACLE_DISTANCE_DATA;
    // 72 bins of 5 deg from bin 0 at 0 deg; 1001 (max + 1) = nothing within range.
    let mut distances = [1001u16; 72];
    for &(i, cm) in bins {
        distances[i] = cm;
    }
    distances[71] = u16::MAX; // no reading there
    MavMessage::OBSTACLE_DISTANCE(OBSTACLE_DISTANCE_DATA {
        distances,
        min_distance: 10,
        max_distance: 1000,
        increment: 5,
        increment_f: 5.0,
        frame,
        ..Default::default()
    })
}

#[tokio::test(start_paused = true)]
async fn obstacle_distance_shortens_the_rays_it_covers() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let mut t = Telemetry::default();
    // An obstacle 3 m away at 90 deg (bin 18), one 0.05 m away (below min_distance:
    // not a reading) at 180 deg, in a north-aligned frame.
    let m = obstacle_distance(MavFrame::MAV_FRAME_LOCAL_NED, &[(18, 300), (36, 5)]);
    t.update(&m, Instant::now(), &frame).unwrap();
    let o = t.obstacles.clone().unwrap();
    assert!(!o.body);
    // 16 rays (22.5 deg): ray 4 points east, ray 8 south, ray 12 west.
    let mut r = [10.0f32; 16];
    r[12] = 4.0; // the map sees something west
    o.fuse(Instant::now(), None, &mut r, 10.0);
    assert_eq!(r[4], 3.0, "east ray takes the sensor's 3 m");
    assert_eq!(r[8], 10.0, "a reading below min_distance is no reading");
    assert_eq!(r[12], 4.0, "the map's nearer obstacle stays");
    assert!(
        r.iter()
            .enumerate()
            .all(|(i, &d)| [4, 12].contains(&i) || d == 10.0)
    );

    // Stale readings are ignored.
    tokio::time::advance(std::time::Duration::from_millis(600)).await;
    let mut r = [10.0f32; 16];
    o.fuse(Instant::now(), None, &mut r, 10.0);
    assert!(r.iter().all(|&d| d == 10.0));
}

#[tokio::test(start_paused = true)]
async fn body_frame_obstacle_distance_turns_with_the_heading() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let mut t = Telemetry::default();
    // 2 m dead ahead of the nose (bin 0), in the body frame.
    let m = obstacle_distance(MavFrame::MAV_FRAME_BODY_FRD, &[(0, 200)]);
    t.update(&m, Instant::now(), &frame).unwrap();
    let o = t.obstacles.clone().unwrap();
    assert!(o.body);
    let mut r = [10.0f32; 16];
    o.fuse(Instant::now(), None, &mut r, 10.0);
    assert!(r.iter().all(|&d| d == 10.0), "no heading: no fusion");
    // The nose points east (hdg 9000 cdeg, from GLOBAL_POSITION_INT).
    let o0 = GeoOrigin::default();
    let gpi = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        lat: (o0.lat * 1e7) as i32,
        lon: (o0.lon * 1e7) as i32,
        alt: (o0.alt * 1e3) as i32,
        hdg: 9000,
        ..Default::default()
    });
    t.update(&gpi, Instant::now(), &frame).unwrap();
    assert_eq!(t.heading_deg, Some(90.0));
    o.fuse(Instant::now(), t.heading_deg, &mut r, 10.0);
    assert_eq!(r[4], 2.0, "ahead of an east-facing nose is east");
    assert_eq!(r[0], 10.0, "north stays clear");
}
