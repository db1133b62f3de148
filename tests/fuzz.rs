//! Bounded fuzzing of what the daemon reads off a link, run with the suite: half a million
//! random and damaged frames through the frame scanner, and every frame it accepts through
//! the telemetry checks. Nothing may panic, and nothing NaN or absurd may be kept.

#![allow(clippy::unwrap_used)]

use mavlink::dialects::common::*;
use mavlink::{MavHeader, Message};
use rand::Rng;
use swarmpilot::daemon::frame::GeoFrame;
use swarmpilot::daemon::vehicle::telemetry::{MAX_RANGE_M, MAX_SPEED, Telemetry};
use swarmpilot_sitl::autopilot::wire::{self, Scanned, Scanner};
use swarmpilot_sitl::rng::{SimRng, stream};
use swarmpilot_sitl::scene::GeoOrigin;
use tokio::time::{Duration, Instant};

/// The messages a vehicle's telemetry is built from (and a few it ignores).
const IDS: [u32; 10] = [0, 1, 30, 32, 33, 77, 242, 245, 253, 330];

/// A valid MAVLink 2 frame of message `id` whose payload bytes are random, with the
/// checksum made to match: a well-formed frame carrying any values at all (NaN and
/// infinite floats, enum values outside the dialect, strings without a NUL).
fn random_frame(rng: &mut SimRng, id: u32) -> Vec<u8> {
    let msg = MavMessage::default_message_from_id(id).unwrap();
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: rng.random(),
    };
    let mut buf = Vec::new();
    wire::encode(&mut buf, header, &msg, None);
    // The payload (at 10 .. 10 + len) replaced by random bytes of a random length: the
    // scanner and the dialect see short, full and oversized payloads alike.
    let full: u8 = rng.random();
    buf.truncate(10);
    buf[1] = full;
    for _ in 0..full {
        buf.push(rng.random());
    }
    let crc = mavlink::calculate_crc(&buf[1..], MavMessage::extra_crc(id));
    buf.extend_from_slice(&crc.to_le_bytes());
    buf
}

/// A stream of frames, each sometimes damaged: a bit flipped, cut short, or with junk
/// before it.
fn random_stream(rng: &mut SimRng, frames: usize) -> Vec<u8> {
    let mut out = Vec::new();
    for _ in 0..frames {
        let id = IDS[rng.random_range(0..IDS.len())];
        let mut f = random_frame(rng, id);
        match rng.random_range(0..10) {
            0 => {
                let i = rng.random_range(0..f.len());
                f[i] ^= 1 << rng.random_range(0..8);
            }
            1 => f.truncate(rng.random_range(0..f.len())),
            2 => {
                for _ in 0..rng.random_range(1..40) {
                    out.push(if rng.random_bool(0.2) {
                        0xFD
                    } else {
                        rng.random()
                    });
                }
            }
            _ => {}
        }
        out.extend_from_slice(&f);
    }
    out
}

/// What a telemetry update kept is finite and within the daemon's limits.
fn check_kept(t: &Telemetry) {
    for s in [t.global, t.local].into_iter().flatten() {
        assert!(s.pos.is_finite() && s.pos.length() <= MAX_RANGE_M, "{s:?}");
        assert!(s.vel.is_finite() && s.vel.length() <= MAX_SPEED, "{s:?}");
    }
    if let Some(o) = &t.obstacles {
        assert!(o.increment_deg.is_finite() && o.increment_deg > 0.0 && o.offset_deg.is_finite());
        assert!(o.bins.iter().flatten().all(|d| !d.is_nan() && *d >= 0.0));
    }
    if let Some(h) = t.heading_deg {
        assert!(h.is_finite());
    }
}

#[tokio::test(start_paused = true)]
async fn random_and_damaged_frames_never_panic_and_nothing_absurd_is_kept() {
    let frame = GeoFrame::new(GeoOrigin::default());
    let (mut decoded, mut refused) = (0u64, 0u64);
    for seed in 0..1000 {
        let mut rng = stream(seed, 0xF022);
        let bytes = random_stream(&mut rng, 500);
        let mut scanner = Scanner::new(None);
        let mut t = Telemetry::default();
        // Delivered in random pieces, as datagrams (leftovers dropped) or as a byte stream.
        let datagrams = seed % 2 == 0;
        let mut at = 0;
        while at < bytes.len() {
            let n = rng.random_range(1..600).min(bytes.len() - at);
            scanner.push(&bytes[at..at + n]);
            at += n;
            while let Some(s) = scanner.next_frame() {
                if let Scanned::Frame(f) = s {
                    decoded += 1;
                    refused += u64::from(t.update(&f.message, Instant::now(), &frame).is_err());
                    check_kept(&t);
                }
            }
            if datagrams {
                scanner.end_datagram();
            }
            tokio::time::advance(Duration::from_millis(rng.random_range(0..50))).await;
        }
        let st = scanner.stats;
        assert!(st.frames <= 500 && st.frames > 100, "seed {seed}: {st:?}");
    }
    // The mix exercised both sides: frames kept, and frames refused as absurd.
    assert!(
        decoded > 100_000 && refused > 1000,
        "{decoded} decoded, {refused} refused"
    );
}
