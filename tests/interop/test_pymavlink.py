"""pymavlink (PyPI) as an independent client of the built-in SITL."""
import contextlib
import threading
import time

from pymavlink import mavutil


def drain(conn):
    """Drops what queued up in the socket, so the next read is fresh."""
    while conn.recv_match(blocking=False) is not None:
        pass


def wait(conn, kind, cond=lambda m: True, timeout=10.0, fresh=False):
    if fresh:
        drain(conn)
    end = time.time() + timeout
    while time.time() < end:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.5)
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {kind} within {timeout}s")


def command(conn, sysid, cmd, *params):
    drain(conn)
    p = list(params) + [0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    ack = wait(conn, "COMMAND_ACK", lambda m: m.command == cmd, 5)
    return ack.result


def command_when_ready(conn, sysid, cmd, *params, timeout=10.0):
    """`command`, asked again while the autopilot answers TEMPORARILY_REJECTED (PX4 refuses
    OFFBOARD until a setpoint has come in the last 0.5 s) until `timeout` passes."""
    end = time.time() + timeout
    while True:
        result = command(conn, sysid, cmd, *params)
        if result != mavutil.mavlink.MAV_RESULT_TEMPORARILY_REJECTED or time.time() >= end:
            return result
        time.sleep(0.05)  # a poll: the stream's first setpoints are on their way


@contextlib.contextmanager
def streaming_east(conn, speed):
    """Velocity setpoints east at `speed` m/s to drone 1, at 20 Hz, while the block runs."""
    on = threading.Event()
    on.set()

    def stream():
        while on.is_set():
            conn.mav.set_position_target_local_ned_send(0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, 0, speed, 0, 0, 0, 0, 0, 0)
            time.sleep(0.05)  # paces the sender (20 Hz); nothing is read here

    streamer = threading.Thread(target=stream)
    streamer.start()
    try:
        yield
    finally:
        on.clear()
        streamer.join()


def test_two_drones_arm_mode_takeoff_and_velocity(sitl):
    base = sitl(drones=2, speed=2.0)
    conns = []
    for i in range(2):
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + i}", source_system=255, source_component=190)
        hb = c.wait_heartbeat(timeout=10)
        assert hb is not None, f"drone {i} sends heartbeats to its client port"
        assert c.target_system == i + 1
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        conns.append(c)
    c = conns[0]
    # pymavlink's own PX4 mode table names the mode it decodes.
    hb = wait(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    assert mavutil.mode_string_v10(hb) == "POSCTL"
    assert command(c, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavutil.mavlink.MAV_RESULT_ACCEPTED
    c.motors_armed_wait()
    home = wait(c, "GLOBAL_POSITION_INT", fresh=True)
    takeoff_amsl = home.alt / 1000.0 + 4.0
    assert command(c, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), takeoff_amsl) == 0
    up = wait(c, "GLOBAL_POSITION_INT", lambda m: m.relative_alt > 3800, 15)
    assert abs(up.relative_alt / 1000.0 - 4.0) < 0.4
    # Velocity setpoints east at 1.5 m/s, streamed, then OFFBOARD.
    start = wait(c, "LOCAL_POSITION_NED", fresh=True)
    with streaming_east(c, 1.5):
        assert command_when_ready(c, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavutil.mavlink.MAV_RESULT_ACCEPTED
        # 5 s of the autopilot's clock (time_boot_ms), however long the wall clock takes.
        switched = wait(c, "LOCAL_POSITION_NED", fresh=True).time_boot_ms
        now = wait(c, "LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= switched + 5000, 60)
        hb = wait(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        assert mavutil.mode_string_v10(hb) == "OFFBOARD"
    moved_east = now.y - start.y
    # 5 s of flight at up to 1.5 m/s.
    assert 4.0 < moved_east < 8.5, moved_east
    assert abs(now.x - start.x) < 1.0
    assert abs(now.vy - 1.5) < 0.3
    # The other drone is untouched.
    other = wait(conns[1], "GLOBAL_POSITION_INT", fresh=True)
    assert abs(other.relative_alt) < 100


def test_tlog_is_readable_by_pymavlink(sitl, tmp_path):
    tlog = tmp_path / "run.tlog"
    base = sitl(drones=1, extra=["--tlog", str(tlog)])
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base}", source_system=255)
    c.wait_heartbeat(timeout=10)
    assert command(c, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    # The SITL writes each frame to the tlog before it sends it: once the client has heard
    # 60 ATTITUDEs, so has the tlog.
    for _ in range(60):
        wait(c, "ATTITUDE")
    # Its tlog is buffered until it stops (as Ctrl-C stops it); read before, it may be cut.
    sitl.stop()
    log = mavutil.mavlink_connection(str(tlog))
    kinds = {}
    while True:
        m = log.recv_match()
        if m is None:
            break
        kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
    assert kinds.get("HEARTBEAT", 0) >= 1
    assert kinds.get("ATTITUDE", 0) > 50
    assert kinds.get("COMMAND_LONG", 0) == 1, "the client's command is recorded too"
    assert kinds.get("COMMAND_ACK", 0) == 1


def test_an_ardupilot_drone_guided_arm_takeoff_velocity_and_land(sitl):
    base = sitl(drones=2, speed=2.0, flavour="ardupilot")
    c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=255, source_component=190)
    hb = c.wait_heartbeat(timeout=10)
    assert hb is not None and c.target_system == 1
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    # pymavlink's own ArduCopter mode table names the modes it decodes.
    hb = wait(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    assert mavutil.mode_string_v10(hb) == "STABILIZE"
    guided = c.mode_mapping()["GUIDED"]
    assert command(c, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, guided) == mavutil.mavlink.MAV_RESULT_ACCEPTED
    wait(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and mavutil.mode_string_v10(m) == "GUIDED")
    assert command(c, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavutil.mavlink.MAV_RESULT_ACCEPTED
    c.motors_armed_wait()
    # ArduPilot reads NAV_TAKEOFF's altitude as metres above home.
    assert command(c, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0) == 0
    up = wait(c, "GLOBAL_POSITION_INT", lambda m: m.relative_alt > 3800, 15)
    assert abs(up.relative_alt / 1000.0 - 4.0) < 0.4
    # GUIDED follows velocity targets without a mode change; they expire after GUID_TIMEOUT.
    start = wait(c, "LOCAL_POSITION_NED", fresh=True)
    with streaming_east(c, 1.5):
        # 5 s of the autopilot's clock (time_boot_ms), however long the wall clock takes.
        now = wait(c, "LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= start.time_boot_ms + 5000, 60)
    moved_east = now.y - start.y
    assert 3.0 < moved_east < 8.5, moved_east
    assert abs(now.vy - 1.5) < 0.3
    assert command(c, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, c.mode_mapping()["LAND"]) == mavutil.mavlink.MAV_RESULT_ACCEPTED
    wait(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and not m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 30)
    down = wait(c, "GLOBAL_POSITION_INT", fresh=True)
    assert abs(down.relative_alt) < 300
