"""The demo's Rerun recording, read back by Rerun's own CLI (rerun-sdk from PyPI): the file
is valid and holds every entity the daemon promises (obstacles, drones with trails, goals,
range rays, velocity setpoints, per-vehicle state, interventions, metrics)."""
import os
import re
import shutil
import subprocess
import sys

from conftest import BINARY, ROOT

RERUN = shutil.which("rerun", path=os.path.dirname(sys.executable))


def rerun_cli(args, home):
    # A private config directory with analytics off: nothing may leave this machine.
    env = {**os.environ, "HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"),
           "XDG_DATA_HOME": str(home / ".local")}
    subprocess.run([RERUN, "analytics", "disable"], env=env, check=True, capture_output=True)
    return subprocess.run([RERUN, *args], env=env, capture_output=True, text=True, timeout=120)


def test_demo_recording_is_valid_and_complete(tmp_path):
    assert RERUN, "rerun-sdk is not installed in this venv"
    out = tmp_path / "demo"
    demo = subprocess.run(
        [str(BINARY), "demo", "--drones", "2", "--scene", "forest", "--density", "25", "--arena", "40",
         "--model", str(ROOT / "models" / "mappo"), "--out", str(out)],
        capture_output=True, text=True, timeout=240)
    assert demo.returncode == 0, demo.stdout[-2000:] + demo.stderr[-2000:]
    rrd = out / "demo.rrd"
    assert rrd.stat().st_size > 10_000

    verify = rerun_cli(["rrd", "verify", str(rrd)], tmp_path)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert "verified without error" in verify.stdout + verify.stderr

    stats = rerun_cli(["rrd", "stats", str(rrd)], tmp_path)
    assert stats.returncode == 0, stats.stderr
    chunks = {m.group(1): int(m.group(2).replace(" ", ""))
              for m in re.finditer(r"^(/\S*): ([\d ]+)$", stats.stdout, re.M)}
    static = ["/world/arena", "/world/goals", "/world/obstacles/cylinders"]
    per_drone = ["/world/drones/{}", "/world/trails/{}", "/world/drones/{}/rays", "/world/drones/{}/setpoint",
                 "/state/{}", "/metrics/interventions/{}", "/metrics/goal_distance/{}", "/events/{}"]
    for path in static + [p.format(f"uav{i}") for p in per_drone for i in (1, 2)]:
        assert chunks.get(path, 0) > 0, f"{path} missing from the recording: {sorted(chunks)}"
    # Time series, not one frame: a drone's position was logged throughout the flight.
    assert chunks["/world/drones/uav1"] > 50
