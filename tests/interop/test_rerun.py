"""The demo's Rerun recording, read back by Rerun's own tools (rerun-sdk from PyPI): the CLI
verifies the file, and the SDK's RRD reader checks what a viewer opens: the layout sent with
it, one colour per drone on all of its entities and series, the shield's interventions by
kind, events with levels and phase changes only, no ray left after a drone stops flying, and
a configured geofence drawn where it stands around the drones."""
import os
import shutil
import subprocess
import sys

import pytest

from conftest import BINARY, ROOT

RERUN = shutil.which("rerun", path=os.path.dirname(sys.executable))
DRONES = ("uav1", "uav2")
KINDS = ("separation", "obstacle", "geofence", "speed_clamp", "non_finite", "policy_stale", "telemetry_stale")


def rerun_cli(args, home):
    # A private config directory with analytics off: nothing may leave this machine.
    env = {**os.environ, "HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"),
           "XDG_DATA_HOME": str(home / ".local")}
    subprocess.run([RERUN, "analytics", "disable"], env=env, check=True, capture_output=True)
    return subprocess.run([RERUN, *args], env=env, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    assert RERUN, "rerun-sdk is not installed in this venv"
    out = tmp_path_factory.mktemp("demo")
    demo = subprocess.run(
        [str(BINARY), "demo", "--drones", "2", "--scene", "forest", "--density", "25", "--arena", "40",
         "--model", str(ROOT / "models" / "mappo"), "--out", str(out)],
        capture_output=True, text=True, timeout=240)
    assert demo.returncode == 0, demo.stdout[-2000:] + demo.stderr[-2000:]
    return out / "demo.rrd"


def entities(rrd, blueprint=False):
    """{entity path: [(static, record batch), ...]} of the recording (or its blueprint)."""
    import rerun.experimental as rx

    reader = rx.RrdReader(str(rrd))
    store = reader.blueprints()[0] if blueprint else reader.recordings()[0]
    out = {}
    for c in reader.stream(store=store).to_chunks():
        out.setdefault(c.entity_path, []).append((c.is_static, c.to_record_batch()))
    return out


def column(batches, name, static=None):
    """Every row of component column `name` over `batches` (a one-instance batch as its
    instance), with its time (ns; None if static)."""
    rows = []
    for is_static, b in batches:
        if name not in b.schema.names or (static is not None and is_static != static):
            continue
        times = b.column("time").cast("int64").to_pylist() if "time" in b.schema.names else [None] * b.num_rows
        rows += [(t, v[0] if isinstance(v, list) and len(v) == 1 else v)
                 for t, v in zip(times, b.column(name).to_pylist()) if v is not None]
    return rows


def test_the_file_verifies(recording, tmp_path):
    verify = rerun_cli(["rrd", "verify", str(recording)], tmp_path)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert "verified without error" in verify.stdout + verify.stderr


def test_a_layout_is_sent_with_the_recording(recording):
    names = [v for batches in entities(recording, blueprint=True).values()
             for _, v in column(batches, "ViewBlueprint:display_name")]
    assert "swarm" in names and "events" in names, names
    for plot in ("distance to goal (m)", "speed (m/s)", "altitude (m)", "nearest drone (m)",
                 "nearest obstacle (m)", "shield interventions, by kind"):
        assert plot in names, (plot, names)
    # A saved file plays (Rerun's PlayState 2, not following: 3) through all of it in a loop
    # (LoopMode 3): the viewer starts it from its first moment, not at the end with all landed.
    panel = entities(recording, blueprint=True)["/time_panel"]
    assert [v for _, v in column(panel, "TimePanelBlueprint:play_state")] == [2]
    assert [v for _, v in column(panel, "TimePanelBlueprint:loop_mode")] == [3]
    assert [v for _, v in column(panel, "TimePanelBlueprint:timeline")] == ["time"]


def test_each_drone_has_one_colour_on_everything(recording):
    e = entities(recording)
    colours = {}
    for d in DRONES:
        point = column(e[f"/world/drones/{d}"], "Points3D:colors", static=True)
        goal = column(e[f"/world/goals/{d}"], "Points3D:colors")
        trail = column(e[f"/world/trails/{d}/0"], "LineStrips3D:colors")
        arrow = column(e[f"/world/drones/{d}/setpoint"], "Arrows3D:colors", static=True)
        seen = {v for _, v in point + goal + trail + arrow}
        for plot in ("goal_distance", "speed", "altitude"):
            seen |= {v for _, v in column(e[f"/plots/{plot}/{d}"], "SeriesLines:colors")}
        assert len(seen) == 1, f"{d}: {seen}"
        colours[d] = seen.pop()
    assert colours["uav1"] != colours["uav2"]


def test_the_shield_is_plotted_by_kind_and_its_events_have_levels(recording):
    e = entities(recording)
    for kind in KINDS:
        values = [v for _, v in column(e[f"/plots/interventions/{kind}"], "Scalars:scalars")]
        assert values and values == sorted(values), f"{kind}: a cumulative count per tick"
    assert not any(p.startswith("/state/") for p in e), "the phase is not logged every tick"
    for d in DRONES:
        levels = {v for _, v in column(e[f"/events/{d}"], "TextLog:level")}
        texts = [v for _, v in column(e[f"/events/{d}"], "TextLog:text")]
        assert "INFO" in levels, levels
        assert any("flying -> arrived" in t for t in texts), texts
        assert not any("Interventions {" in t for t in texts), "no Rust debug strings"
        # Phase changes only: a handful of lines, not one per tick.
        assert len([t for t in texts if "->" in t]) < 20, texts


def test_no_ray_or_arrow_is_left_after_a_drone_stops_flying(recording):
    e = entities(recording)
    for d in DRONES:
        arrived = min(t for t, v in column(e[f"/events/{d}"], "TextLog:text") if "flying -> arrived" in v)
        for part in ("rays", "setpoint", "policy"):
            batches = e[f"/world/drones/{d}/{part}"]
            drawn = [t for t, _ in column(batches, "LineStrips3D:strips" if part == "rays" else "Arrows3D:vectors",
                                          static=False)]
            cleared = [t for t, _ in column(batches, "Clear:is_recursive")]
            assert drawn, f"{d} {part} never drawn"
            assert max(drawn) <= arrived, f"{d} {part} drawn after it arrived"
            assert cleared and min(c for c in cleared if c >= max(drawn)) <= arrived + 200_000_000, \
                f"{d} {part} not cleared when it stopped flying: {cleared}"


# A five-sided fence (north, east metres from the origin) around a drone that starts at HOME.
FENCE = [[10.0, 12.0], [55.0, 12.0], [55.0, 48.0], [32.0, 58.0], [10.0, 48.0]]
HOME, BAND = (30.0, 30.0), (2.0, 15.0)


def test_the_geofence_is_drawn_where_the_config_puts_it(sitl, tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(f"""format = 1
name = "fence"
obstacles = []
[arena]
size_x = 60.0
size_y = 60.0
floor = 2.0
ceiling = 20.0
[[drones]]
start = [{HOME[0]}, {HOME[1]}, 5.0]
goal = [42.0, {HOME[1]}, 5.0]
""")
    base = sitl(drones=1, scene_file=scene)
    rrd = tmp_path / "run.rrd"
    config = tmp_path / "run.toml"
    config.write_text(f"""[daemon]
policy = "{ROOT / 'models' / 'mappo'}"
takeoff_alt = 5.0
[safety.geofence]
polygon = {FENCE}
alt_min = {BAND[0]}
alt_max = {BAND[1]}
[rerun]
mode = "save"
path = "{rrd}"
[[vehicle]]
endpoint = "udpin:127.0.0.1:{base}"
sysid = 1
goal = {{ ned = [42.0, {HOME[1]}, -5.0] }}
""")
    run = subprocess.run([str(BINARY), "run", "--config", str(config)], capture_output=True, text=True,
                         timeout=240)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    e = entities(rrd)
    [strips] = [v for _, v in column(e["/world/geofence"], "LineStrips3D:strips", static=True)]
    # The daemon's frame has its own origin: compare the fence with where the drone was first seen.
    _, start = min(column(e["/world/drones/uav1"], "Points3D:positions", static=False))
    floor, ceiling, *edges = strips
    for ring, z in ((floor, BAND[0]), (ceiling, BAND[1])):
        assert len(ring) == len(FENCE) + 1 and ring[0] == ring[-1], ring
        for (x, y, h), (n, east) in zip(ring, FENCE):
            assert abs(x - start[0] - (east - HOME[1])) < 0.5 and abs(y - start[1] - (n - HOME[0])) < 0.5, \
                (ring, start)
            assert h == pytest.approx(z)
    assert len(edges) == len(FENCE) and all(a[:2] == b[:2] for a, b in edges), edges
