//! The wire: signing and replays, malformed and hostile input, the tlog, and port errors.

use super::*;

#[test]
fn signing_accepts_signed_and_rejects_unsigned_and_foreign_keys() {
    let key = [42u8; 32];
    let s = sitl(Flavour::Px4, 1, 1.0, Some(key), |_| {});
    let signed = Gcs::connect(&s.endpoints()[0], Some(key));
    assert_eq!(signed.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(signed.arm(1, false), Some(MavResult::MAV_RESULT_ACCEPTED));
    let unsigned = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(unsigned.arm(1, true), None, "unsigned commands are ignored");
    let wrong = Gcs::connect(&s.endpoints()[0], Some([1u8; 32]));
    assert_eq!(
        wrong.arm(1, true),
        None,
        "commands signed with another key are ignored"
    );
    let r = report_when(&s, 10.0, |r| {
        r[0].link.unsigned_rejected >= 2 && r[0].link.bad_signature >= 2
    });
    assert!(
        r[0].link.unsigned_rejected >= 2 && r[0].link.bad_signature >= 2,
        "{:?}",
        r[0].link
    );
    assert!(!r[0].armed);
}

#[test]
fn malformed_and_absurd_input_is_counted_and_survived() {
    let s = sitl(Flavour::Px4, 1, 1.0, None, |_| {});
    let Endpoint::Udp { bind, .. } = s.endpoints()[0] else {
        unreachable!()
    };
    // The client first: PX4 takes its first sender as partner for good, and the garbage
    // below then comes from another socket, as an attacker's would.
    let g = Gcs::connect(&s.endpoints()[0], None);
    let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut good = Vec::new();
    let hdr = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    mavlink::write_v2_msg(&mut good, hdr, &cmd).unwrap();
    let mut bad_crc = good.clone();
    let last = bad_crc.len() - 1;
    bad_crc[last] ^= 0x55;
    let mut unknown = good.clone();
    unknown[7] = 0x77;
    unknown[8] = 0x77;
    for d in [
        vec![0u8; 300],
        b"garbage \xfd\xfd\xfe!".to_vec(),
        good[..good.len() - 4].to_vec(),
        bad_crc,
        unknown,
    ] {
        raw.send_to(&d, bind).unwrap();
    }
    // NaN, huge, and unsupported setpoints over a proper client.
    g.send(&velocity_setpoint(1, [f32::NAN, 0.0, 0.0]));
    g.send(&velocity_setpoint(1, [900.0, 0.0, 0.0]));
    let mut absurd_yaw = velocity_setpoint(1, [1.0, 0.0, 0.0]);
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut absurd_yaw {
        d.type_mask = PositionTargetTypemask::from_bits_truncate(2503);
        d.yaw = 1e30;
    }
    g.send(&absurd_yaw);
    // An acceleration that is a force (bit 10): PX4 logs "force not supported".
    let mut force = velocity_setpoint(1, [0.0; 3]);
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut force {
        d.type_mask = PositionTargetTypemask::from_bits_truncate(0b110_0011_1111 | 1 << 9);
    }
    g.send(&force);
    let mut bad_frame = velocity_setpoint(1, [1.0, 0.0, 0.0]);
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut bad_frame {
        d.coordinate_frame = MavFrame::MAV_FRAME_GLOBAL;
    }
    g.send(&bad_frame);
    // Until all five setpoints and the raw datagrams are accounted for, one way or another.
    report_when(&s, 10.0, |r| {
        let (c, l) = (&r[0].counters, &r[0].link);
        c.absurd_setpoints + c.unsupported_setpoints + c.setpoints >= 5
            && l.bad_crc >= 1
            && l.truncated >= 1
            && l.unknown_id >= 1
            && l.garbage_bytes >= 300
    });
    // Still alive and answering.
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    let r = &s.report()[0];
    assert!(r.link.bad_crc >= 1, "{:?}", r.link);
    assert!(r.link.truncated >= 1, "{:?}", r.link);
    assert!(r.link.unknown_id >= 1, "{:?}", r.link);
    assert!(r.link.garbage_bytes >= 300, "{:?}", r.link);
    assert_eq!(r.counters.absurd_setpoints, 3, "{:?}", r.counters);
    assert_eq!(r.counters.unsupported_setpoints, 2, "{:?}", r.counters);
    assert_eq!(r.counters.setpoints, 0, "nothing bad became a setpoint");
    let p = r.position;
    assert!(p.iter().all(|x| x.is_finite()));
}

#[test]
fn tlog_records_traffic_in_both_directions() {
    let path = std::env::temp_dir().join(format!("sitl-{}.tlog", std::process::id()));
    let p2 = path.clone();
    let s = sitl(Flavour::Px4, 1, 1.0, None, move |c| c.tlog = Some(p2));
    let g = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    // Some telemetry: every frame the client gets was written to the tlog before it went.
    let mut heard = 0;
    g.wait(10.0, |_, _| {
        heard += 1;
        (heard > 20).then_some(())
    });
    // Dropping the handle joins the SITL's thread, which flushes the tlog.
    drop(s);
    let bytes = std::fs::read(&path).unwrap();
    // tlog: [u64 big-endian microseconds][one MAVLink frame], repeated.
    let mut at = 0;
    let (mut frames, mut from_gcs) = (0, 0);
    let mut last_ts = 0u64;
    while at + 8 < bytes.len() {
        let ts = u64::from_be_bytes(bytes[at..at + 8].try_into().unwrap());
        assert!(
            ts >= last_ts && ts > 1_600_000_000_000_000,
            "timestamps are unix microseconds, in order"
        );
        last_ts = ts;
        at += 8;
        assert_eq!(bytes[at], 0xFD);
        let len = 12 + usize::from(bytes[at + 1]);
        if bytes[at + 5] == 255 {
            from_gcs += 1;
        }
        at += len;
        frames += 1;
    }
    assert_eq!(at, bytes.len());
    assert!(
        frames > 20 && from_gcs >= 2,
        "{frames} frames, {from_gcs} from the GCS"
    );
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn clients_past_the_limit_are_closed_and_the_others_served() {
    use std::io::Read;
    use swarmpilot_sitl::autopilot::server::MAX_CLIENTS;
    let s = sitl(Flavour::ArduPilot, 1, 1.0, None, |_| {});
    let Endpoint::TcpServer { bind } = s.endpoints()[0] else {
        panic!("ArduPilot serves TCP")
    };
    let clients: Vec<std::net::TcpStream> = (0..=MAX_CLIENTS)
        .map(|_| {
            let c = std::net::TcpStream::connect(bind).unwrap();
            c.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            c
        })
        .collect();
    // Each of the first MAX_CLIENTS hears the drone; the one past them reads end of stream.
    let mut buf = [0u8; 512];
    for (k, mut c) in clients.iter().enumerate() {
        let n = c.read(&mut buf).unwrap();
        assert_eq!(n == 0, k == MAX_CLIENTS, "client {k} read {n} bytes");
    }
    assert_eq!(s.stop()[0].link.refused_clients, 1);
}

#[test]
fn a_port_in_use_is_a_clear_error_naming_drone_and_port() {
    let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap();
    let scene = generate(&SceneSpec::new(SceneKind::Empty, 0.0, 2, 3)).unwrap();
    let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let cfg = SitlConfig {
        flavour: Flavour::Px4,
        scene,
        endpoints: vec![
            Endpoint::Udp {
                bind: lo,
                remote: lo,
            },
            Endpoint::Udp {
                bind: port,
                remote: lo,
            },
        ],
        speed: 1.0,
        sysid_base: 1,
        signing_key: None,
        tlog: None,
        autopilot: AutopilotConfig::default(),
        dynamics: ParamRanges::default(),
        seed: 1,
    };
    let e = Sitl::bind(cfg)
        .err()
        .expect("binding a taken port fails")
        .to_string();
    assert!(
        e.contains("drone 1") && e.contains("sysid 2") && e.contains(&port.to_string()),
        "{e}"
    );
}

#[test]
fn replayed_signed_frames_are_rejected() {
    let key = [9u8; 32];
    let s = sitl(Flavour::Px4, 1, 1.0, Some(key), |_| {});
    let Endpoint::Udp { bind, .. } = s.endpoints()[0] else {
        unreachable!()
    };
    let signer =
        mavlink::SigningData::from_config(mavlink::SigningConfig::new(key, 0, true, false));
    let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    let mut frame = Vec::new();
    mavlink::write_v2_msg_signed(
        &mut frame,
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 1,
        },
        &arm,
        Some(&signer),
    )
    .unwrap();
    let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
    raw.send_to(&frame, bind).unwrap();
    let r = report_when(&s, 10.0, |r| r[0].armed);
    assert!(r[0].armed, "the first copy armed");
    raw.send_to(&frame, bind).unwrap();
    let r = &report_when(&s, 10.0, |r| r[0].link.replayed >= 1)[0];
    assert!(r.armed, "the replay changed nothing");
    assert_eq!(r.link.replayed, 1, "{:?}", r.link);
}

#[test]
fn a_signed_frame_replayed_on_a_new_connection_is_still_a_replay() {
    use std::io::Write;
    let key = [5u8; 32];
    let s = sitl(Flavour::ArduPilot, 1, 1.0, Some(key), |_| {});
    let Endpoint::TcpServer { bind } = s.endpoints()[0] else {
        unreachable!()
    };
    let signer =
        mavlink::SigningData::from_config(mavlink::SigningConfig::new(key, 0, true, false));
    let mode = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        param1: 1.0,
        param2: 4.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    let mut frame = Vec::new();
    mavlink::write_v2_msg_signed(
        &mut frame,
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 1,
        },
        &mode,
        Some(&signer),
    )
    .unwrap();
    let mut first = std::net::TcpStream::connect(bind).unwrap();
    first.write_all(&frame).unwrap();
    let r = report_when(&s, 10.0, |r| r[0].mode == "GUIDED");
    assert_eq!(r[0].mode, "GUIDED", "the first copy was accepted");
    let mut second = std::net::TcpStream::connect(bind).unwrap();
    second.write_all(&frame).unwrap();
    let r = &report_when(&s, 10.0, |r| r[0].link.replayed >= 1)[0];
    assert_eq!(r.link.replayed, 1, "{:?}", r.link);
}

#[test]
fn garbage_from_a_stranger_does_not_steal_telemetry() {
    let s = sitl(Flavour::Px4, 1, 1.0, None, |_| {});
    let g = Gcs::connect(&s.endpoints()[0], None);
    g.heartbeat_of(1);
    let Endpoint::Udp { bind, .. } = s.endpoints()[0] else {
        unreachable!()
    };
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    for _ in 0..5 {
        stranger
            .send_to(
                b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00 not mavlink",
                bind,
            )
            .unwrap();
    }
    // Once the SITL has read all five (a bad checksum each), telemetry still comes here.
    let r = report_when(&s, 10.0, |r| r[0].link.bad_crc >= 5);
    assert!(r[0].link.bad_crc >= 5, "{:?}", r[0].link);
    g.heartbeat_of(1);
    assert!(
        g.wait(5.0, |_, m| matches!(m, MavMessage::ATTITUDE(_))
            .then_some(()))
            .is_some(),
        "telemetry still comes to the client"
    );
}

#[test]
fn px4_keeps_its_first_udp_sender_as_partner() {
    let s = sitl(Flavour::Px4, 1, 1.0, None, |_| {});
    let first = Gcs::connect(&s.endpoints()[0], None);
    first.heartbeat_of(1);
    // A second client is heard (PX4 reads every datagram) but never answered.
    let second = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(
        second.arm(1, true),
        None,
        "the ack goes to the first client"
    );
    assert!(first.armed(1), "the second client's arm was executed");
    second.drain();
    assert!(
        second
            .wait(2.0, |_, m| matches!(m, MavMessage::HEARTBEAT(_))
                .then_some(()))
            .is_none(),
        "no telemetry to the second client"
    );
    assert_eq!(first.arm(1, false), Some(MavResult::MAV_RESULT_ACCEPTED));
}

#[test]
fn ardupilot_over_udp_talks_to_its_udpclient_address_alone() {
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    let remote = gcs.local_addr().unwrap();
    let s = sitl(Flavour::ArduPilot, 1, 1.0, None, |c| {
        c.endpoints = vec![Endpoint::Udp {
            bind: "127.0.0.1:0".parse().unwrap(),
            remote,
        }]
    });
    let Endpoint::Udp { bind, .. } = s.endpoints()[0] else {
        unreachable!()
    };
    gcs.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut buf = [0u8; 512];
    let (_, from) = gcs
        .recv_from(&mut buf)
        .expect("telemetry before anyone speaks");
    assert_eq!(from, bind);
    let guided = |mode: f32| {
        let mut frame = Vec::new();
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            param1: 1.0,
            param2: mode,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        let header = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 1,
        };
        mavlink::write_v2_msg(&mut frame, header, &msg).unwrap();
        frame
    };
    // A stranger's valid command, then the client's: read in order, the stranger's dropped.
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    stranger.send_to(&guided(4.0), bind).unwrap();
    gcs.send_to(&guided(5.0), bind).unwrap();
    let r = &report_when(&s, 10.0, |r| r[0].link.frames >= 1)[0];
    assert_eq!(
        (r.link.frames, r.mode.as_str()),
        (1, "LOITER"),
        "{:?}",
        r.link
    );
    stranger
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    assert!(
        stranger.recv_from(&mut buf).is_err(),
        "nothing to the stranger"
    );
    let (_, from) = gcs
        .recv_from(&mut buf)
        .expect("telemetry still to the client");
    assert_eq!(from, bind);
}
