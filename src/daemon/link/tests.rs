//! Links over real loopback sockets: the peer a udpin link learns, signing, a port in
//! use, the heartbeat tied to the loop's health and to commanding the vehicle, nothing sent
//! late after a reconnection.

use super::*;
use mavlink::dialects::common::{HEARTBEAT_DATA, MavAutopilot, MavType};
use swarmpilot_sitl::autopilot::wire::{self, Scanned};

/// Heartbeats (type 18, compid 191) counted on a real UDP socket for `dur`, while the
/// control loop's health stamp is refreshed every 100 ms or not at all.
async fn heartbeats(
    sock: &UdpSocket,
    health: &watch::Sender<Instant>,
    ticking: bool,
    dur: Duration,
) -> usize {
    let mut scanner = Scanner::new(None);
    let mut buf = vec![0u8; 2048];
    let (mut n, end) = (0, Instant::now() + dur);
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    loop {
        tokio::select! {
            _ = tokio::time::sleep_until(end) => return n,
            _ = tick.tick() => if ticking {
                health.send_replace(Instant::now());
            },
            r = sock.recv_from(&mut buf) => {
                let (len, _) = r.unwrap();
                scanner.push(&buf[..len]);
                while let Some(s) = scanner.next_frame() {
                    if let Scanned::Frame(f) = s
                        && let MavMessage::HEARTBEAT(h) = &f.message
                    {
                        assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
                        assert_eq!((f.header.system_id, f.header.component_id), (245, COMPID));
                        n += 1;
                    }
                }
                scanner.end_datagram();
            }
        }
    }
}

/// A control loop that stopped ticking a minute ago: the link sends no heartbeats of
/// its own, so a socket receives only what a test sends.
fn stale_health() -> (watch::Sender<Instant>, watch::Receiver<Instant>) {
    let now = Instant::now();
    watch::channel(now.checked_sub(Duration::from_secs(60)).unwrap_or(now))
}

fn spec(endpoint: Endpoint) -> LinkSpec {
    LinkSpec {
        endpoint,
        vehicle_sysid: 1,
        sysid: 245,
        key: None,
    }
}

/// Frames of `sysid` (compid 1) from `sock` to `to`, signed with `key` when given.
fn frame(sysid: u8, key: Option<[u8; 32]>, msg: &MavMessage) -> Vec<u8> {
    let signing = key
        .map(|k| mavlink::SigningData::from_config(mavlink::SigningConfig::new(k, 0, true, false)));
    let mut buf = Vec::new();
    let h = MavHeader {
        system_id: sysid.into(),
        component_id: 1,
        sequence: 0,
    };
    wire::encode(&mut buf, h, msg, signing.as_ref());
    buf
}

fn autopilot_beat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        ..Default::default()
    })
}

/// Sends `msg` through the link and returns who received it within 300 ms.
async fn who_receives(link: &LinkHandle, socks: &[&UdpSocket]) -> Vec<bool> {
    link.tx
        .send(MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()))
        .await
        .unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 512];
    for s in socks {
        let r = tokio::time::timeout(Duration::from_millis(300), s.recv_from(&mut buf)).await;
        got.push(r.is_ok());
    }
    got
}

#[tokio::test]
async fn a_udpin_peer_is_learned_from_the_vehicles_first_frame_and_kept() {
    let (in_tx, mut in_rx) = mpsc::channel(64);
    let (_health, health_rx) = stale_health();
    let link = spawn(
        0,
        spec(Endpoint::UdpIn("127.0.0.1:0".parse().unwrap())),
        in_tx,
        health_rx,
        None,
    )
    .await
    .unwrap();
    let addr = link.local.borrow().unwrap();
    let vehicle = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let stray = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    vehicle
        .send_to(&frame(1, None, &autopilot_beat()), addr)
        .await
        .unwrap();
    assert!(in_rx.recv().await.is_some());
    // A stray byte, a GCS's heartbeat and another vehicle's sysid from a second socket.
    stray.send_to(b"\x00", addr).await.unwrap();
    stray
        .send_to(&frame(255, None, &autopilot_beat()), addr)
        .await
        .unwrap();
    stray
        .send_to(&frame(2, None, &autopilot_beat()), addr)
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        who_receives(&link, &[&vehicle, &stray]).await,
        [true, false]
    );
    assert!(
        in_rx.try_recv().is_err(),
        "other systems' frames are not passed on"
    );
    let st = *link.stats.lock().unwrap();
    assert_eq!((st.foreign, st.garbage_bytes), (2, 1), "{st:?}");
    // The vehicle's sysid from a second address is passed on (the swarm quarantines the
    // vehicle for it) but never answered: replies stay with the first source.
    let second = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    second
        .send_to(&frame(1, None, &autopilot_beat()), addr)
        .await
        .unwrap();
    assert!(in_rx.recv().await.is_some());
    assert_eq!(
        who_receives(&link, &[&vehicle, &second]).await,
        [true, false]
    );
}

#[tokio::test]
async fn with_a_key_only_signed_frames_count_and_everything_sent_is_signed() {
    let key = [7u8; 32];
    let (in_tx, mut in_rx) = mpsc::channel(64);
    let (_health, health_rx) = stale_health();
    let spec = LinkSpec {
        key: Some(key),
        ..spec(Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()))
    };
    let link = spawn(0, spec, in_tx, health_rx, None).await.unwrap();
    let addr = link.local.borrow().unwrap();
    let forger = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    forger
        .send_to(&frame(1, None, &autopilot_beat()), addr)
        .await
        .unwrap();
    forger
        .send_to(&frame(1, Some([8u8; 32]), &autopilot_beat()), addr)
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(in_rx.try_recv().is_err());
    assert_eq!(
        who_receives(&link, &[&forger]).await,
        [false],
        "no peer from forgeries"
    );
    let vehicle = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    vehicle
        .send_to(&frame(1, Some(key), &autopilot_beat()), addr)
        .await
        .unwrap();
    assert!(in_rx.recv().await.is_some());
    link.tx.send(autopilot_beat()).await.unwrap();
    let mut buf = [0u8; 512];
    let (n, _) = vehicle.recv_from(&mut buf).await.unwrap();
    let mut check = Scanner::new(Some(key));
    check.push(&buf[..n]);
    assert!(
        matches!(check.next_frame(), Some(Scanned::Frame(_))),
        "signed with the key"
    );
    let st = *link.stats.lock().unwrap();
    assert_eq!((st.unsigned_rejected, st.bad_signature), (1, 1), "{st:?}");
}

#[tokio::test]
async fn a_port_in_use_fails_the_open_naming_the_endpoint() {
    let taken = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let ep = Endpoint::UdpIn(taken.local_addr().unwrap());
    let (in_tx, _in_rx) = mpsc::channel(1);
    let (_health, health_rx) = stale_health();
    let e = spawn(0, spec(ep.clone()), in_tx, health_rx, None)
        .await
        .unwrap_err();
    assert!(e.to_string().starts_with(&ep.to_string()), "{e}");
    let missing = Endpoint::Serial {
        path: "/dev/swarmpilot-no-such-device".into(),
        baud: 57600,
    };
    let (in_tx, _in_rx) = mpsc::channel(1);
    let (_health, health_rx) = stale_health();
    let e = spawn(0, spec(missing), in_tx, health_rx, None)
        .await
        .unwrap_err();
    assert!(e.to_string().contains("no-such-device"), "{e}");
}

/// A `udpout` link to a vehicle socket of our own, its loop ticking now: the socket, the
/// health stamp, the link and what it passes on.
async fn udpout_link() -> (
    UdpSocket,
    watch::Sender<Instant>,
    LinkHandle,
    mpsc::Receiver<Inbound>,
) {
    let sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let (in_tx, in_rx) = mpsc::channel(16);
    let (health, health_rx) = watch::channel(Instant::now());
    let link = spawn(
        0,
        spec(Endpoint::UdpOut(sock.local_addr().unwrap())),
        in_tx,
        health_rx,
        None,
    )
    .await
    .unwrap();
    (sock, health, link, in_rx)
}

#[tokio::test]
async fn heartbeat_stops_while_the_loop_hangs_and_resumes_after() {
    let (sock, health, link, _in_rx) = udpout_link().await;
    let s = Duration::from_secs;
    let alive = heartbeats(&sock, &health, true, s(3)).await;
    assert!(
        (2..=4).contains(&alive),
        "{alive} heartbeats in 3 s of ticking"
    );
    // The loop hangs: the beats already due inside HEALTH_TIMEOUT (on a loaded machine
    // one more, received late or fired late by the 1 s interval), then silence.
    let hung = heartbeats(&sock, &health, false, s(3)).await;
    assert!(hung <= 2, "{hung} heartbeats while the loop hung");
    let silent = heartbeats(&sock, &health, false, s(2)).await;
    assert_eq!(silent, 0, "heartbeats while the loop stayed hung");
    let back = heartbeats(&sock, &health, true, s(3)).await;
    assert!(back >= 2, "{back} heartbeats after the loop came back");
    link.task.abort();
}

#[tokio::test]
async fn heartbeat_stops_for_a_vehicle_the_daemon_no_longer_commands() {
    let (sock, health, link, mut in_rx) = udpout_link().await;
    let s = Duration::from_secs;
    link.set_in_charge(false);
    // Unheard, the vehicle still gets them: they open the path for its telemetry.
    let unheard = heartbeats(&sock, &health, true, s(3)).await;
    assert!(
        unheard >= 2,
        "{unheard} heartbeats before the vehicle spoke"
    );
    let port = link.local.borrow().unwrap().port();
    sock.send_to(&frame(1, None, &autopilot_beat()), ("127.0.0.1", port))
        .await
        .unwrap();
    assert!(in_rx.recv().await.is_some());
    // At most the beat already on its way, then silence while nobody commands it.
    let heard = heartbeats(&sock, &health, true, s(3)).await;
    assert!(
        heard <= 1,
        "{heard} heartbeats to a vehicle not in our charge"
    );
    let silent = heartbeats(&sock, &health, true, s(2)).await;
    assert_eq!(silent, 0, "heartbeats to a vehicle not in our charge");
    link.set_in_charge(true);
    let back = heartbeats(&sock, &health, true, s(3)).await;
    assert!(back >= 2, "{back} heartbeats once in charge again");
}

/// A COMMAND_LONG whose `param1` tells it apart.
fn numbered(i: u16) -> MavMessage {
    MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
        param1: f32::from(i),
        ..Default::default()
    })
}

#[tokio::test]
async fn what_queued_while_no_client_was_connected_is_dropped_not_sent_late() {
    let (in_tx, _in_rx) = mpsc::channel(16);
    let (_health, health_rx) = stale_health();
    let ep = Endpoint::TcpIn("127.0.0.1:0".parse().unwrap());
    let link = spawn(0, spec(ep), in_tx, health_rx, None).await.unwrap();
    let addr = link.local.borrow().expect("bound");
    // The swarm's setpoints while the vehicle's connection is down.
    for i in 0..20 {
        link.tx.try_send(numbered(i)).unwrap();
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut client = tokio::net::TcpStream::connect(addr).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    link.tx.send(numbered(1000)).await.unwrap();
    // Everything the client reads up to the fresh one.
    let (mut scanner, mut buf, mut got) = (Scanner::new(None), [0u8; 4096], Vec::new());
    let fresh = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            let n = tokio::io::AsyncReadExt::read(&mut client, &mut buf)
                .await
                .unwrap();
            assert!(n > 0, "closed after {got:?}");
            scanner.push(&buf[..n]);
            while let Some(s) = scanner.next_frame() {
                if let Scanned::Frame(f) = s
                    && let MavMessage::COMMAND_LONG(c) = &f.message
                {
                    got.push(c.param1);
                    if c.param1 == 1000.0 {
                        return;
                    }
                }
            }
        }
    })
    .await;
    assert!(fresh.is_ok(), "the fresh message never came: {got:?}");
    assert_eq!(got, [1000.0], "sent before it");
    assert!(link.stats.lock().unwrap().send_failed >= 20);
}

#[tokio::test]
async fn a_serial_device_that_drops_out_is_reopened_when_it_comes_back() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio_serial::SerialPort;
    // A pseudo-terminal behind a symlink stands for a USB adapter under /dev/serial/by-id:
    // unplugged, the device goes; plugged back, a new one appears under the same name.
    let dir = std::env::temp_dir().join(format!("swarmpilot-serial-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let tty = dir.join("ttyACM");
    let plug = |name: &str| {
        let _ = std::fs::remove_file(&tty);
        std::os::unix::fs::symlink(name, &tty).unwrap();
    };
    let (mut master, slave) = tokio_serial::SerialStream::pair().unwrap();
    plug(&slave.name().unwrap());
    let (in_tx, mut in_rx) = mpsc::channel(16);
    let (_health, health_rx) = stale_health();
    let endpoint = Endpoint::Serial {
        path: tty.clone(),
        baud: 57_600,
    };
    let link = spawn(0, spec(endpoint), in_tx, health_rx, None)
        .await
        .unwrap();
    drop(slave);
    AsyncWriteExt::write_all(&mut master, &frame(1, None, &autopilot_beat()))
        .await
        .unwrap();
    assert!(
        tokio::time::timeout(Duration::from_secs(5), in_rx.recv())
            .await
            .unwrap()
            .is_some(),
        "heard before the drop-out"
    );
    drop(master);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (mut master, slave) = tokio_serial::SerialStream::pair().unwrap();
    plug(&slave.name().unwrap());
    // It hears the vehicle again, and reaches it.
    let mut heard = false;
    for _ in 0..10 {
        AsyncWriteExt::write_all(&mut master, &frame(1, None, &autopilot_beat()))
            .await
            .unwrap();
        if tokio::time::timeout(Duration::from_secs(1), in_rx.recv())
            .await
            .is_ok_and(|m| m.is_some())
        {
            heard = true;
            break;
        }
    }
    assert!(heard, "the link did not reopen the device");
    link.tx.send(numbered(7)).await.unwrap();
    let mut scanner = Scanner::new(None);
    let mut buf = [0u8; 512];
    let got = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            let n = master.read(&mut buf).await.unwrap();
            scanner.push(&buf[..n]);
            if let Some(Scanned::Frame(f)) = scanner.next_frame() {
                return f.message;
            }
        }
    })
    .await
    .unwrap();
    assert_eq!(got, numbered(7));
    drop(slave);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn a_silent_tcpin_client_gives_way_to_the_vehicle() {
    let (in_tx, mut in_rx) = mpsc::channel(16);
    let (_health, health_rx) = stale_health();
    let ep = Endpoint::TcpIn("127.0.0.1:0".parse().unwrap());
    let link = spawn(0, spec(ep), in_tx, health_rx, None).await.unwrap();
    let addr = link.local.borrow().expect("bound");
    // Connected first and never a word: served, while the vehicle waits in the backlog.
    let _silent = tokio::net::TcpStream::connect(addr).await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    let mut vehicle = tokio::net::TcpStream::connect(addr).await.unwrap();
    tokio::io::AsyncWriteExt::write_all(&mut vehicle, &frame(1, None, &autopilot_beat()))
        .await
        .unwrap();
    let got = tokio::time::timeout(
        transport::TCPIN_SILENCE + Duration::from_secs(3),
        in_rx.recv(),
    )
    .await;
    assert!(
        got.is_ok_and(|m| m.is_some()),
        "the vehicle's frame never came"
    );
    assert_eq!(link.stats.lock().unwrap().refused_clients, 1);
}
