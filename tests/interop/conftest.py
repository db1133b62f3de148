"""Fixtures for the interoperability tests: a built-in SITL started on OS-chosen ports."""
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

# pymavlink speaks MAVLink 2 from the start (its default is to switch when it hears a
# MAVLink 2 frame, and the switch makes a new parser that drops a signing setup).
os.environ.setdefault("MAVLINK20", "1")

ROOT = Path(__file__).resolve().parents[2]
BINARY = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release" / "swarmpilot"


def free_udp_port():
    """A UDP port the OS picks (closed again, so the client can bind it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def sitl():
    """Starts `swarmpilot sitl` with the given drones and flavour; yields the first client
    port (PX4: UDP, one per drone; ArduPilot: TCP servers 10 apart); `scene_file` flies that
    scene (its drones' starts and goals) instead of an empty one. `sitl.stop()` stops
    the SITLs started so far as Ctrl-C does, flushing their tlogs, and waits for them."""
    procs = []

    def stop():
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            p.wait(timeout=30)

    def start(drones=2, speed=1.0, extra=(), flavour="px4", scene_file=None):
        # PX4: UDP client ports base, base+1, ...; ArduPilot: TCP servers on base, base+10,
        # ... (as ArduPilot's SITL instances space theirs). Take a free port and check the
        # others are free too.
        kind, step = (socket.SOCK_STREAM, 10) if flavour == "ardupilot" else (socket.SOCK_DGRAM, 1)
        for _ in range(50):
            base = free_udp_port()
            try:
                socks = [socket.socket(socket.AF_INET, kind) for _ in range(drones)]
                for i, s in enumerate(socks):
                    s.bind(("127.0.0.1", base + step * i))
                for s in socks:
                    s.close()
                break
            except OSError:
                for s in socks:
                    s.close()
        scene = ["--scene-file", str(scene_file)] if scene_file else ["--scene", "empty"]
        args = [str(BINARY), "sitl", *scene, "--drones", str(drones), "--seed", "2",
                "--speed", str(speed), "--base-port", str(base), "--listen-port", "0", "--flavour", flavour, *extra]
        p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(p)
        # The table of endpoints says it is up.
        deadline = time.time() + 10
        lines = []
        while time.time() < deadline:
            line = p.stdout.readline()
            lines.append(line)
            if line.strip().startswith(str(drones - 1)) and ("udp" in line or "tcp" in line):
                return base
            if p.poll() is not None:
                break
        raise RuntimeError("sitl did not start:\n" + "".join(lines))

    start.stop = stop
    yield start
    for p in procs:
        p.terminate()
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
