//! Hostile input: a scripted impostor autopilot, malformed frames and NaN telemetry.

use super::*;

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

/// Starts the daemon on `cfg` (two `udpin` vehicles) under `control`; returns it, what it
/// shows, and the addresses its links listen on.
fn listening_daemon(
    cfg: Config,
    control: Arc<Control>,
) -> (
    std::thread::JoinHandle<anyhow::Result<RunSummary>>,
    Arc<Bound>,
    Vec<std::net::SocketAddr>,
) {
    let bound = Arc::new(Bound::default());
    let b = bound.clone();
    let daemon = std::thread::spawn(move || run_blocking(cfg, control, b));
    let listening = || bound.addrs.lock().unwrap().iter().flatten().count() == 2;
    assert!(wait_for(10.0, listening), "the links did not bind");
    let addrs = bound
        .addrs
        .lock()
        .unwrap()
        .iter()
        .flatten()
        .copied()
        .collect();
    (daemon, bound, addrs)
}

/// Two `udpin` vehicles (sysids 1 and 2) flying models/mappo, resolved from a file in `dir`.
fn two_listening_vehicles(dir: &Path) -> Config {
    let text = format!(
        r#"
        [daemon]
        policy = "{}"
        start_timeout_s = 60.0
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
    let path = dir.join("h.toml");
    Config::resolve(FileConfig::parse(&text, &path).unwrap(), &path).unwrap()
}

#[test]
fn hostile_input_is_counted_and_bad_vehicles_quarantined() {
    let cfg = two_listening_vehicles(&out_dir("hostile"));
    let (daemon, bound, addrs) = listening_daemon(cfg, Arc::new(Control::default()));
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
    // From the moment vehicle 1 is quarantined, it is sent nothing, heartbeats included (they
    // would hold off an ArduPilot's GCS failsafe): what the link had queued before may still
    // be on its way for a moment, then silence for 3 s (three heartbeat periods). Vehicle 2
    // keeps the daemon running meanwhile.
    assert!(wait_for(20.0, || phase_of(&bound, 0) == "quarantined"));
    std::thread::sleep(Duration::from_millis(300));
    let mut buf = [0u8; 512];
    a.sock.set_nonblocking(true).unwrap();
    while a.sock.recv_from(&mut buf).is_ok() {}
    a.sock.set_nonblocking(false).unwrap();
    a.sock
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    let mut scanner = wire::Scanner::new(None);
    let end = Instant::now() + Duration::from_secs(3);
    while Instant::now() < end {
        let Ok((n, _)) = a.sock.recv_from(&mut buf) else {
            continue;
        };
        scanner.push(&buf[..n]);
        if let Some(wire::Scanned::Frame(f)) = scanner.next_frame() {
            panic!("sent {:?} to a quarantined vehicle", f.message);
        }
        scanner.end_datagram();
    }
    // Vehicle 2: two sources claim sysid 2, the second once the daemon has taken the first.
    let mut b1 = FakeAutopilot::new(2);
    let mut b2 = FakeAutopilot::new(2);
    b1.heartbeat(addrs[1]);
    assert!(
        wait_for(20.0, || !matches!(
            phase_of(&bound, 1).as_str(),
            "" | "connecting"
        )),
        "the daemon did not take the first source: {}",
        phase_of(&bound, 1)
    );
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
}

/// A frame of `sysid` (compid 1) carrying `msg`.
fn frame_of(sysid: u8, msg: &MavMessage) -> Vec<u8> {
    frame_from(sysid, 1, msg)
}

/// A frame of `sysid` and `compid` carrying `msg`.
fn frame_from(sysid: u8, compid: u8, msg: &MavMessage) -> Vec<u8> {
    let mut buf = Vec::new();
    let h = MavHeader {
        system_id: sysid.into(),
        component_id: compid,
        sequence: 0,
    };
    wire::encode(&mut buf, h, msg, None);
    buf
}

#[test]
fn a_vehicles_sysid_from_a_second_address_is_never_answered_and_quarantines_it() {
    let control = Arc::new(Control::default());
    let (daemon, bound, addrs) = listening_daemon(
        two_listening_vehicles(&out_dir("impostor")),
        control.clone(),
    );
    let (mut a, mut b) = (FakeAutopilot::new(1), FakeAutopilot::new(2));
    a.heartbeat(addrs[0]);
    b.heartbeat(addrs[1]);
    let taken = |i| !matches!(phase_of(&bound, i).as_str(), "" | "connecting");
    assert!(
        wait_for(20.0, || taken(0) && taken(1)),
        "the first sources were not taken"
    );
    // Vehicle 1: its autopilot's telemetry (no heartbeat) from a second address. Vehicle 2:
    // another component of its system (a camera, say) at a second address.
    let mut impostor = FakeAutopilot::new(1);
    let camera = UdpSocket::bind("127.0.0.1:0").unwrap();
    let attitude = MavMessage::ATTITUDE(ATTITUDE_DATA::default());
    // Long enough for the links' 1 Hz heartbeat to go out twice to whoever they answer.
    for _ in 0..50 {
        impostor.send(addrs[0], &attitude);
        camera
            .send_to(&frame_from(2, 42, &attitude), addrs[1])
            .unwrap();
        a.heartbeat(addrs[0]);
        b.heartbeat(addrs[1]);
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(wait_for(20.0, || phase_of(&bound, 0) == "quarantined"));
    assert_ne!(phase_of(&bound, 1), "quarantined");
    control.stop.store(true, Ordering::Relaxed);
    let summary = daemon.join().unwrap().unwrap();
    print!("{}", summary.render());
    let reason = summary.drones[0].reason.as_deref().unwrap_or_default();
    assert!(reason.contains("two sources"), "{:?}", summary.drones[0]);
    assert_ne!(summary.drones[1].final_phase, "quarantined");
    let received = |sock: &UdpSocket| {
        sock.set_nonblocking(true).unwrap();
        sock.recv_from(&mut [0u8; 512]).is_ok()
    };
    assert!(!received(&impostor.sock), "the impostor was answered");
    assert!(
        !received(&camera),
        "the second component's address was answered"
    );
    // Vehicle 1, quarantined, is sent nothing from then on (not even heartbeats: see
    // hostile_input_is_counted_and_bad_vehicles_quarantined); vehicle 2's first source is
    // still the one answered.
    assert!(received(&b.sock), "the first source went unanswered");
}

#[test]
fn stray_datagrams_and_borrowed_sysids_steer_no_setpoints_on_udpin_links() {
    use swarmpilot_sitl::autopilot::Endpoint as SitlEndpoint;
    // The scene and the daemon's file from a rig; the daemon then listens (udpin), as for
    // PX4, and a second SITL of the same scene sends to it.
    let s = spec("udpin", Flavour::Px4, SceneKind::Forest, 0.1, 2, 6);
    let rig = rig(&s, AutopilotConfig::default()).unwrap();
    drop(rig.sitl.stop());
    let mut file = rig.file.clone();
    for v in &mut file.vehicles {
        v.endpoint = "udpin:127.0.0.1:0".into();
    }
    let cfg = Config::resolve(file, Path::new("<test>")).unwrap();
    let (daemon, bound, addrs) = listening_daemon(cfg, Arc::new(Control::default()));
    let endpoints = addrs
        .iter()
        .map(|&remote| SitlEndpoint::Udp {
            bind: "127.0.0.1:0".parse().unwrap(),
            remote,
        })
        .collect();
    let sitl =
        swarmpilot::daemon::demo::bind_sitl(&rig.scene, &s, AutopilotConfig::default(), endpoints)
            .unwrap()
            .spawn();
    // Once both fly under the policy: a stray byte at 200 Hz and a GCS heartbeat at 20 Hz
    // into vehicle 1's port, and an impostor claiming sysid 1 on vehicle 2's.
    assert!(wait_for(60.0, || (0..2).all(|i| phase_of(&bound, i) == "flying")));
    let stray = UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs = frame_of(255, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    let mut impostor = FakeAutopilot::new(1);
    // A count, not a time: 800 stray bytes and 80 of each heartbeat, however slowly.
    for k in 0..800 {
        stray.send_to(b"\x00", addrs[0]).unwrap();
        if k % 10 == 0 {
            stray.send_to(&gcs, addrs[0]).unwrap();
            impostor.heartbeat(addrs[1]);
        }
        // Paces the sender (200 Hz); nothing is read here.
        std::thread::sleep(Duration::from_millis(5));
    }
    let summary = daemon.join().unwrap().unwrap();
    check_clean_flight(&summary, &sitl);
    for d in &summary.drones {
        assert!(d.reason.is_none(), "{}: {:?}", d.name, d.reason);
    }
    assert!(
        summary.drones[0].link.foreign >= 10,
        "{:?}",
        summary.drones[0].link
    );
    assert!(
        summary.drones[0].link.garbage_bytes >= 100,
        "{:?}",
        summary.drones[0].link
    );
    assert!(
        summary.drones[1].link.foreign >= 10,
        "{:?}",
        summary.drones[1].link
    );
    // Nothing the daemon sent went to the stray socket or the impostor.
    for sock in [&stray, &impostor.sock] {
        sock.set_nonblocking(true).unwrap();
        let mut buf = [0u8; 512];
        assert!(
            sock.recv_from(&mut buf).is_err(),
            "a frame reached a stranger"
        );
    }
}

/// A `tcpin` client connected from `ip` (any port).
fn tcp_client_from(ip: &str, to: std::net::SocketAddr) -> std::net::TcpStream {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let s = rt.block_on(async {
        let s = tokio::net::TcpSocket::new_v4().unwrap();
        s.bind(format!("{ip}:0").parse().unwrap()).unwrap();
        s.connect(to).await.unwrap().into_std().unwrap()
    });
    s.set_nonblocking(false).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    s
}

#[test]
fn a_tcpin_client_from_another_host_never_takes_over_the_vehicles_link() {
    use std::io::{Read, Write};
    let text = format!(
        "[daemon]\npolicy = \"{}\"\nstart_timeout_s = 60.0\n\
         [[vehicle]]\nendpoint = \"tcpin:127.0.0.1:0\"\nsysid = 1\ngoal = {{ ned = [50.0, 50.0, -5.0] }}\n",
        model().display()
    );
    let path = out_dir("tcpin-host").join("t.toml");
    let cfg = Config::resolve(FileConfig::parse(&text, &path).unwrap(), &path).unwrap();
    let control = Arc::new(Control::default());
    let bound = Arc::new(Bound::default());
    let (c, b) = (control.clone(), bound.clone());
    let daemon = std::thread::spawn(move || run_blocking(cfg, c, b));
    assert!(wait_for(10.0, || bound
        .addrs
        .lock()
        .unwrap()
        .iter()
        .flatten()
        .count()
        == 1));
    let addr = bound.addrs.lock().unwrap()[0].unwrap();
    let beat = frame_of(
        1,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            ..Default::default()
        }),
    );
    // The vehicle connects from 127.0.0.1 and is heard, then its connection drops.
    let mut vehicle = tcp_client_from("127.0.0.1", addr);
    vehicle.write_all(&beat).unwrap();
    assert!(wait_for(10.0, || phase_of(&bound, 0) != "connecting"));
    drop(vehicle);
    // A stranger on 127.0.0.2 is closed unheard: it reads end of stream, no heartbeat.
    let mut stranger = tcp_client_from("127.0.0.2", addr);
    stranger.write_all(&beat).unwrap_or_default();
    let mut buf = [0u8; 512];
    assert_eq!(
        stranger.read(&mut buf).unwrap_or(0),
        0,
        "the stranger was answered"
    );
    // The vehicle, back from a new port of its host, is served again.
    let mut back = tcp_client_from("127.0.0.1", addr);
    back.write_all(&beat).unwrap();
    assert!(
        back.read(&mut buf).unwrap() > 0,
        "the vehicle was not answered"
    );
    control.stop.store(true, Ordering::Relaxed);
    let summary = daemon.join().unwrap().unwrap();
    assert_eq!(
        summary.drones[0].link.refused_clients, 1,
        "{:?}",
        summary.drones[0].link
    );
    assert_ne!(summary.drones[0].final_phase, "quarantined");
}
