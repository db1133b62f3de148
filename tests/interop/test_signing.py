"""The daemon and the SITL against pymavlink (PyPI), an independent implementation: a
signed pymavlink client flies the signed SITL while unsigned, wrong-key and replayed frames
are refused; pymavlink verifies what the daemon signs; pymavlink reads the daemon's tlog."""
import hashlib
import subprocess
import time

from pymavlink import mavutil

from conftest import BINARY, ROOT, free_udp_port
from test_pymavlink import command, wait

PASSPHRASE = "swarm-signing-test"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # MAVProxy's `signing setup`


def client(port, key=None):
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    if key is not None:
        c.setup_signing(key, sign_outgoing=True)
    return c


def acked(c, cmd, *params, timeout=2.0):
    """Sends a command; its COMMAND_ACK result, or None when none comes."""
    p = list(params) + [0] * (7 - len(params))
    c.mav.command_long_send(1, 1, cmd, 0, *p)
    end = time.time() + timeout
    while time.time() < end:
        m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if m is not None and m.command == cmd:
            return m.result
    return None


def acks_up_to(c, cmd, *params, timeout=10.0):
    """Sends `cmd` and reads COMMAND_ACKs up to its own: the commands of those read on the
    way. The SITL reads one socket's frames in order, so whatever `c` sent before has been
    handled (and answered, if it was going to be) by then."""
    p = list(params) + [0] * (7 - len(params))
    c.mav.command_long_send(1, 1, cmd, 0, *p)
    seen = []
    end = time.time() + timeout
    while time.time() < end:
        m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if m is not None:
            if m.command == cmd:
                return seen
            seen.append(m.command)
    raise AssertionError(f"no COMMAND_ACK for {cmd} within {timeout}s")


def armed(c):
    hb = wait(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1, fresh=True)
    return bool(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def test_signed_client_flies_and_forged_and_replayed_frames_are_refused(sitl):
    base = sitl(drones=1, extra=["--signing-passphrase", PASSPHRASE])
    c = client(base, KEY)
    hb = c.wait_heartbeat(timeout=10)
    assert hb is not None and hb.get_signed(), "the SITL's heartbeats verify under pymavlink"
    assert command(c, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavutil.mavlink.MAV_RESULT_ACCEPTED
    assert armed(c)
    disarm = mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    # From other sockets: unsigned, then signed with another key. Neither is answered, and
    # neither disarms the drone.
    host, port = next(iter(c.clients))  # the drone's own socket
    for key in (None, hashlib.sha256(b"not the key").digest()):
        o = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=255, source_component=190)
        if key is not None:
            o.setup_signing(key, sign_outgoing=True)
        assert acked(o, disarm, 0) is None
        o.close()
    assert armed(c)
    # A correctly signed disarm, captured and sent again after re-arming: a replay.
    frame = c.mav.command_long_encode(1, 1, disarm, 0, 0, 0, 0, 0, 0, 0, 0).pack(c.mav)
    c.write(frame)
    assert wait(c, "COMMAND_ACK", lambda m: m.command == disarm).result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    assert not armed(c)
    assert command(c, 1, disarm, 1) == mavutil.mavlink.MAV_RESULT_ACCEPTED
    c.write(frame)
    # A fresh command behind it: once that is answered, the replay has been read.
    request = mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE
    assert disarm not in acks_up_to(c, request, mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), "the replay was answered"
    assert armed(c), "the replayed disarm was refused"


def daemon_config(tmp_path, port, extra):
    """A daemon configuration for one vehicle at udpout PORT, with `extra` lines after
    [daemon]'s."""
    cfg = tmp_path / "swarm.toml"
    cfg.write_text(f"""
[daemon]
policy = "{ROOT / 'models' / 'dtppo'}"
start_timeout_s = 4.0
summary = "{tmp_path / 'summary.json'}"
{extra}
[[vehicle]]
endpoint = "udpout:127.0.0.1:{port}"
sysid = 1
goal = {{ ned = [10.0, 10.0, -5.0] }}
""")
    return cfg


def daemon_frames(tmp_path, autopilot_signs, enough, timeout=60.0):
    """Runs `swarmpilot run` with `[signing]` against a pymavlink 'autopilot' (sysid 1) whose
    heartbeats are signed with the key or, when not `autopilot_signs`, unsigned; returns the
    daemon's messages as pymavlink read them, once `enough(messages)` holds (or the daemon
    exits, or `timeout` passes). pymavlink verifies every frame it reads with the key and
    drops the ones that fail."""
    port = free_udp_port()
    ap = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
    ap.setup_signing(KEY, sign_outgoing=autopilot_signs)
    cfg = daemon_config(tmp_path, port, f'[signing]\npassphrase = "{PASSPHRASE}"')
    # Its output to a file: a pipe nobody reads could fill and stall it.
    out = open(tmp_path / "daemon.log", "w")
    p = subprocess.Popen([str(BINARY), "run", "--config", str(cfg)], cwd=ROOT,
                         stdout=out, stderr=subprocess.STDOUT, text=True)
    got = []
    try:
        end = time.time() + timeout
        while time.time() < end and not enough(got) and p.poll() is None:
            # Replies go to where the daemon's frames came from, once one has arrived.
            ap.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3)
            m = ap.recv_match(blocking=True, timeout=0.2)
            while m is not None:
                if m.get_srcSystem() == 245:
                    got.append(m)
                m = ap.recv_match(blocking=False)
    finally:
        p.terminate()
        p.wait(timeout=60)
        out.close()
        ap.close()
    return got


def configures_streams(m):
    return m.get_type() == "COMMAND_LONG" and m.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL


def heartbeats(frames):
    return sum(m.get_type() == "HEARTBEAT" for m in frames)


def test_pymavlink_verifies_what_the_daemon_signs(tmp_path):
    frames = daemon_frames(tmp_path, autopilot_signs=True,
                           enough=lambda got: heartbeats(got) >= 1 and any(map(configures_streams, got)))
    beats = [m for m in frames if m.get_type() == "HEARTBEAT"]
    assert beats and all(m.get_signed() for m in frames), [m.get_type() for m in frames]
    assert beats[0].get_srcComponent() == 191
    # It took the signed autopilot for a vehicle: it configures its streams.
    assert any(map(configures_streams, frames)), [m.get_type() for m in frames]


def test_the_daemon_ignores_an_unsigned_autopilot(tmp_path):
    # Three of the daemon's 1 Hz heartbeats: it has been hearing ours for 2 s or more, where
    # a verified one has its streams configured at once.
    frames = daemon_frames(tmp_path, autopilot_signs=False, enough=lambda got: heartbeats(got) >= 3)
    assert heartbeats(frames) >= 1, "the daemon never spoke: nothing was tested"
    assert not any(m.get_type() == "COMMAND_LONG" for m in frames), "commanded an unverified vehicle"


def test_the_daemons_tlog_reads_back_in_pymavlink(tmp_path):
    """docs/daemon.md says the daemon's tlog is the standard format: pymavlink reads it,
    what the daemon sent and what it received."""
    tlog = tmp_path / "daemon.tlog"
    port = free_udp_port()
    ap = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
    cfg = daemon_config(tmp_path, port, f'tlog = "{tlog}"')
    # Its output to a file: a pipe nobody reads could fill and stall it.
    out = open(tmp_path / "daemon.log", "w")
    p = subprocess.Popen([str(BINARY), "run", "--config", str(cfg)], cwd=ROOT,
                         stdout=out, stderr=subprocess.STDOUT, text=True)
    # Until the daemon has sent 2 heartbeats and a command, and has been sent 8 of ours
    # (ours go out only once its first frame has come: they are sent back to where it came
    # from), not for a fixed time.
    sent, heard = 0, {}
    try:
        end = time.time() + 60.0
        while time.time() < end and p.poll() is None and not (
                sent >= 8 and heard.get("HEARTBEAT", 0) >= 2 and heard.get("COMMAND_LONG", 0) >= 1):
            ap.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3)
            sent += bool(heard)
            m = ap.recv_match(blocking=True, timeout=0.2)
            while m is not None:
                if m.get_srcSystem() == 245:
                    heard[m.get_type()] = heard.get(m.get_type(), 0) + 1
                m = ap.recv_match(blocking=False)
    finally:
        # SIGTERM: the daemon holds, lands and exits, flushing its tlog.
        p.terminate()
        p.wait(timeout=60)
        out.close()
        ap.close()
    log = mavutil.mavlink_connection(str(tlog))
    seen = {}
    while (m := log.recv_match()) is not None:
        key = (m.get_srcSystem(), m.get_type())
        seen[key] = seen.get(key, 0) + 1
    assert seen.get((245, "HEARTBEAT"), 0) >= 2, seen
    assert seen.get((245, "COMMAND_LONG"), 0) >= 1, seen
    assert seen.get((1, "HEARTBEAT"), 0) >= 5, seen
