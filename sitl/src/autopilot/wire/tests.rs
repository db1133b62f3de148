//! The scanner and encoder: garbage, split reads, bad checksums, unknown ids, signing.

use super::*;
use mavlink::dialects::common::{HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType};

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 7,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn header() -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 9,
    }
}

#[test]
fn frames_survive_garbage_split_reads_and_bad_crcs() {
    let mut good = Vec::new();
    encode(&mut good, header(), &heartbeat(), None);
    let mut corrupt = good.clone();
    corrupt[12] ^= 0xff;
    let mut stream = vec![1u8, 2, 3, 0xFD];
    stream.extend_from_slice(&corrupt);
    stream.extend_from_slice(&good);
    stream.extend_from_slice(&[0xAA; 5]);
    stream.extend_from_slice(&good);
    let mut s = Scanner::new(None);
    let mut frames = 0;
    // Feed one byte at a time, as a TCP stream may deliver it.
    for b in &stream {
        s.push(std::slice::from_ref(b));
        while let Some(f) = s.next_frame() {
            assert!(
                matches!(f, Scanned::Frame(ref f) if f.message == heartbeat() && f.header.sequence == 9)
            );
            frames += 1;
        }
    }
    assert_eq!(frames, 2);
    assert!(s.stats.bad_crc >= 1, "{:?}", s.stats);
    assert!(s.stats.garbage_bytes >= 8, "{:?}", s.stats);
}

#[test]
fn a_datagram_of_false_starts_is_counted_byte_by_byte_and_the_next_frame_kept() {
    // The largest UDP datagram, every byte a MAVLink 2 start with impossible flags.
    let junk = vec![STX_V2; 65_507];
    let mut good = Vec::new();
    encode(&mut good, header(), &heartbeat(), None);
    let mut s = Scanner::new(None);
    s.push_datagram(&junk);
    assert!(s.next_frame().is_none());
    s.end_datagram();
    // Each start but the last two (too short to read flags from) is one false start.
    assert_eq!(s.stats.bad_flags, junk.len() as u64 - 2, "{:?}", s.stats);
    assert_eq!(s.stats.truncated, 1, "{:?}", s.stats);
    // As a stream: junk straight before a frame hides nothing.
    s.push(&junk[..1000]);
    s.push(&good);
    assert!(matches!(s.next_frame(), Some(Scanned::Frame(f)) if f.message == heartbeat()));
    assert_eq!(s.stats.frames, 1);
}

#[test]
fn a_false_start_in_an_unknown_message_hides_no_frame_after_it_in_the_datagram() {
    let mut good = Vec::new();
    encode(&mut good, header(), &heartbeat(), None);
    // A well-formed frame of an id our dialect lacks (ArduPilot's own messages): read byte
    // by byte, its payload holds a MAVLink 1 start claiming 200 bytes the datagram lacks.
    let mut unknown = good.clone();
    unknown[7] = 0x99;
    unknown[8] = 0x99;
    unknown[10] = STX_V1;
    unknown[11] = 200;
    let mut datagram = unknown.clone();
    datagram.extend_from_slice(&good);
    datagram.extend_from_slice(&good[..good.len() - 3]);
    let mut s = Scanner::new(None);
    s.push_datagram(&datagram);
    assert!(matches!(s.next_frame(), Some(Scanned::Frame(f)) if f.message == heartbeat()));
    assert!(s.next_frame().is_none());
    s.end_datagram();
    assert_eq!((s.stats.frames, s.stats.truncated), (1, 1), "{:?}", s.stats);
    // The same bytes as a stream: the start waits for the 200 bytes it claims.
    let mut t = Scanner::new(None);
    t.push(&datagram);
    assert!(t.next_frame().is_none());
}

#[test]
fn truncated_datagrams_and_unknown_ids_are_counted() {
    let mut good = Vec::new();
    encode(&mut good, header(), &heartbeat(), None);
    let mut s = Scanner::new(None);
    s.push_datagram(&good[..good.len() - 3]);
    assert!(s.next_frame().is_none());
    s.end_datagram();
    assert_eq!(s.stats.truncated, 1);
    let mut unknown = good.clone();
    unknown[7] = 0x99;
    unknown[8] = 0x99;
    s.push(&unknown);
    assert!(s.next_frame().is_none());
    assert_eq!(s.stats.unknown_id, 1);
}

#[test]
fn signing_accepts_signed_and_rejects_unsigned_wrong_and_replayed() {
    let key = [7u8; 32];
    let signer = SigningData::from_config(mavlink::SigningConfig::new(key, 0, true, false));
    let other = SigningData::from_config(mavlink::SigningConfig::new([8u8; 32], 0, true, false));
    let mut s = Scanner::new(Some(key));
    let mut f = Vec::new();
    encode(&mut f, header(), &heartbeat(), Some(&signer));
    s.push(&f);
    assert!(matches!(s.next_frame(), Some(Scanned::Frame(_))));
    s.push(&f);
    assert!(s.next_frame().is_none(), "the same frame again is a replay");
    assert_eq!(s.stats.replayed, 1);
    encode(&mut f, header(), &heartbeat(), None);
    s.push(&f);
    assert!(s.next_frame().is_none());
    assert_eq!(s.stats.unsigned_rejected, 1);
    encode(&mut f, header(), &heartbeat(), Some(&other));
    s.push(&f);
    assert!(s.next_frame().is_none());
    assert_eq!(s.stats.bad_signature, 1);
}

#[test]
fn unknown_commands_are_recovered_and_answered() {
    use mavlink::dialects::common::{COMMAND_LONG_DATA, MavCmd};
    let mut raw_msg = Vec::new();
    let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 3,
        target_component: 1,
        ..Default::default()
    });
    encode(&mut raw_msg, header(), &cmd, None);
    // Rewrite the command id to 65000 and fix the checksum.
    let plen = usize::from(raw_msg[1]);
    let mut p = raw_msg[10..10 + plen].to_vec();
    p.resize(33, 0);
    p[28..30].copy_from_slice(&65000u16.to_le_bytes());
    let mut frame = raw_msg[..10].to_vec();
    frame[1] = 33;
    frame.extend_from_slice(&p);
    let crc = mavlink::calculate_crc(&frame[1..], MavMessage::extra_crc(76));
    frame.extend_from_slice(&crc.to_le_bytes());
    let mut s = Scanner::new(None);
    s.push(&frame);
    let Some(Scanned::UnknownCommand(u)) = s.next_frame() else {
        panic!("{:?}", s.stats)
    };
    assert_eq!((u.command, u.target_system), (65000, 3));
    let mut ack = Vec::new();
    encode_unknown_ack(
        &mut ack,
        MavHeader {
            system_id: 3,
            component_id: 1,
            sequence: 0,
        },
        &u,
        None,
    );
    // The dialect cannot hold command 65000, so check the raw frame: valid checksum,
    // patched command, UNSUPPORTED result.
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.as_mut_slice()[..ack.len()].copy_from_slice(&ack);
    assert_eq!(raw.message_id(), 77);
    assert!(raw.has_valid_crc::<MavMessage>());
    assert_eq!(&raw.payload()[..3], &[0xE8, 0xFD, 3]);
}
