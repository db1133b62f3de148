"""The braking layer: the daemon's rule along the rays, by hand and in flight, and its export."""
import math

import numpy as np
import pytest
import torch

import swarmpilot_sitl as sim
from tools.trainer import brake as brake_mod
from tools.trainer.brake import Brake

LAYOUT = sim.task_layout()
RANGES, VEL = brake_mod.field(LAYOUT, "ranges"), brake_mod.field(LAYOUT, "vel")
K, D, VMAX = LAYOUT["rays"], LAYOUT["token_width"], LAYOUT["max_speed_h"]


def ego(ranges=None, vel=(0.0, 0.0, 0.0), alt=10.0):
    """A step of one drone alone: tokens [1, 1, D]."""
    e = torch.zeros(1, D)
    e[0, RANGES] = 10.0 if ranges is None else torch.tensor(ranges, dtype=torch.float32)
    e[0, VEL] = torch.tensor(vel + (0.0,) * (3 - len(vel)))
    e[0, brake_mod.field(LAYOUT, "altitude")] = alt
    return e.unsqueeze(1)


def daemon_allowed(gap, closing, accel=3.0, reaction=0.4, response=0.45, horizon=1.0):
    """src/daemon/safety/mod.rs, Brake::allowed, written out again."""
    if gap <= 0:
        return gap / horizon
    at = accel * reaction
    safe = -at + math.sqrt(at * at + 2 * accel * gap)
    return safe - response * accel / (safe + at) * max(closing, 0.0)


def test_full_speed_at_a_near_echo_is_cut_to_the_daemon_rule():
    ranges = [10.0] * K
    ranges[0] = 4.0  # ray 0 points north
    out = Brake(LAYOUT)(torch.tensor([[1.0, 0.0, 0.3]]), ego(ranges, vel=(4.0, 0.0)))
    assert out[0, 0].item() * VMAX == pytest.approx(daemon_allowed(4.0 - 0.9, 4.0), abs=1e-4)
    assert out[0, 1].item() == pytest.approx(0.0, abs=1e-6)
    assert out[0, 2].item() == pytest.approx(0.3), "the vertical action is the policy's"


def test_inside_the_keep_out_it_backs_away():
    ranges = [10.0] * K
    ranges[K // 4] = 0.5  # ray K/4 points east
    out = Brake(LAYOUT)(torch.tensor([[0.0, 0.0, 0.0]]), ego(ranges))
    assert out[0, 1].item() * VMAX == pytest.approx((0.5 - 0.9) / 1.0, abs=1e-4)


def test_it_changes_nothing_away_from_or_beyond_braking_range_of_every_echo():
    b = Brake(LAYOUT)
    rng = np.random.default_rng(3)
    a = torch.from_numpy(rng.uniform(-0.7, 0.7, (64, 3)).astype(np.float32))
    clear = b(a, ego().expand(64, 1, D))
    assert torch.allclose(clear, a, atol=1e-6), "nothing within range: the action passes"
    # An echo right behind a drone flying north does not slow it.
    ranges = [10.0] * K
    ranges[K // 2] = 1.2
    out = b(torch.tensor([[0.8, 0.0, 0.0]]), ego(ranges, vel=(4.0, 0.0)))
    assert out[0, 0].item() == pytest.approx(0.8, abs=1e-6)


def test_near_the_ceiling_the_climb_is_cut_and_near_the_floor_the_descent():
    b = Brake(LAYOUT)
    # NED: -z is up. 2 m under the ceiling, climbing at 1.5 m/s, full climb commanded.
    up = b(torch.tensor([[0.0, 0.0, -1.0]]), ego(vel=(0.0, 0.0, -1.5), alt=18.0))
    assert -up[0, 2].item() * 2.0 == pytest.approx(daemon_allowed(20.0 - 18.0 - 0.9, 1.5), abs=1e-4)
    down = b(torch.tensor([[0.0, 0.0, 1.0]]), ego(vel=(0.0, 0.0, 1.0), alt=3.5))
    assert down[0, 2].item() * 2.0 == pytest.approx(daemon_allowed(3.5 - 2.0 - 0.9, 1.0), abs=1e-4)
    mid = b(torch.tensor([[0.0, 0.0, -1.0]]), ego(vel=(0.0, 0.0, -2.0), alt=10.0))
    assert mid[0, 2].item() == pytest.approx(-1.0), "mid-band, climbing is free"


def with_neighbour(step, rel_pos, rel_vel=(0.0, 0.0, 0.0), valid=1.0):
    """`step` [1, 1, D] with one neighbour token appended."""
    n = torch.zeros(1, 1, D)
    n[0, 0, brake_mod.field(LAYOUT, "valid")] = valid
    n[0, 0, brake_mod.field(LAYOUT, "rel_pos")] = torch.tensor(rel_pos)
    n[0, 0, VEL] = torch.tensor(rel_vel)
    return torch.cat([step, n], 1)


def test_toward_a_neighbour_it_takes_half_the_daemons_separation_allowance():
    b = Brake(LAYOUT, separation=brake_mod.SEPARATION)
    # A drone 3 m north, both hovering: the shield allows half of (3 - 1.5) / 1 s.
    out = b(torch.tensor([[1.0, 0.0, 0.0]]), with_neighbour(ego(), (3.0, 0.0, 0.0)))
    assert out[0, 0].item() * VMAX == pytest.approx(0.5 * (3.0 - 1.5), abs=1e-5)
    # Judged from one lag ahead: the neighbour closing at 2 m/s is 1 m nearer by then.
    out = b(torch.tensor([[1.0, 0.0, 0.0]]), with_neighbour(ego(), (3.0, 0.0, 0.0), (-2.0, 0.0, 0.0)))
    assert out[0, 0].item() * VMAX == pytest.approx(0.5 * (3.0 - 2.0 * 0.5 - 1.5), abs=1e-5)
    # Too close: it backs away; sideways motion is left alone.
    out = b(torch.tensor([[0.0, 0.5, 0.0]]), with_neighbour(ego(), (1.0, 0.0, 0.0)))
    assert out[0, 0].item() * VMAX == pytest.approx(0.5 * (1.0 - 1.5), abs=1e-5)
    assert out[0, 1].item() == pytest.approx(0.5, abs=1e-6)
    # Padding tokens, neighbours behind or far away, and the layer without separation: no change.
    a = torch.tensor([[1.0, 0.0, 0.0]])
    for step in (with_neighbour(ego(), (3.0, 0.0, 0.0), valid=0.0), with_neighbour(ego(), (-1.6, 0.0, 0.0)),
                 with_neighbour(ego(), (20.0, 0.0, 0.0))):
        assert torch.allclose(b(a, step), a)
    assert torch.allclose(Brake(LAYOUT)(a, with_neighbour(ego(), (3.0, 0.0, 0.0))), a)


def new_contacts(env, pilot, braked: bool, steps: int, separation=None) -> int:
    """New contacts (the contract's collision term) of `env`'s drones flown by `pilot`
    (obs -> actions), through the brake or not."""
    from tools.trainer.runs import COLLISION_TERM

    b = Brake(env.layout(), separation=separation)
    obs, touched = env.reset().copy(), 0
    for _ in range(steps):
        a = pilot(obs)
        if braked:
            a = b(torch.from_numpy(a), torch.from_numpy(obs)).numpy()
        out = env.step(a)
        obs = out[0].copy()
        touched += int((out[2][:, COLLISION_TERM] < 0).sum())
    return touched


def climb_contacts(braked: bool) -> int:
    """Drones climbing at full speed in an open arena: the ceiling's contacts."""
    env = sim.VecEnv(["empty"], [0], num_envs=2, drones=4, seed=2, arena=30)
    climb = lambda obs: np.tile(np.array([[0.0, 0.0, -1.0]], np.float32), (len(obs), 1))
    return new_contacts(env, climb, braked, 150)


def test_full_climb_meets_the_ceiling_only_without_the_brake():
    assert climb_contacts(False) >= 8 and climb_contacts(True) == 0


def chase(obs):
    """Full speed at the nearest neighbour."""
    rel = obs[:, 1, brake_mod.field(LAYOUT, "rel_pos")]
    return (rel / np.maximum(np.linalg.norm(rel, axis=1, keepdims=True), 1e-6)).astype(np.float32)


def test_drones_chasing_each_other_touch_only_without_the_separation_rule():
    def touches(separation):
        env = sim.VecEnv(["empty"], [0], num_envs=2, drones=8, seed=3, arena=30)
        return new_contacts(env, chase, True, 150, separation=separation)

    raw = touches(None)
    assert raw >= 16, f"the rays do not see drones: the chase touches ({raw})"
    assert touches(brake_mod.SEPARATION) == 0


def beeline(obs):
    """Full speed straight at the goal, through whatever is in the way."""
    rel = obs[:, 0, brake_mod.field(LAYOUT, "rel_pos")][:, :2]
    return np.concatenate([rel / np.maximum(np.linalg.norm(rel, axis=1, keepdims=True), 1e-6),
                           np.zeros((len(obs), 1))], 1).astype(np.float32)


def contacts(braked: bool) -> int:
    """Drones beelining through dense forest."""
    env = sim.VecEnv(["forest"], [50], num_envs=2, drones=8, seed=5)
    return new_contacts(env, beeline, braked, 200)


def test_a_beeline_through_dense_forest_touches_far_less_through_the_brake():
    raw, braked = contacts(False), contacts(True)
    assert raw >= 8, f"the unbraked beeline hits things ({raw})"
    assert braked <= raw // 10, (raw, braked)


@pytest.mark.parametrize("drones", [False, True])
def test_a_braked_policy_exports_its_brake_and_the_fixture_exercises_it(tmp_path, drones):
    import json

    import onnxruntime as ort
    from tools.trainer import export, train

    stats = train.main(["--scenes", "forest", "--densities", "50", "--drones", "4", "--num-envs", "2",
                        "--rollout", "16", "--total-steps", "128", "--run-dir", str(tmp_path), "--brake",
                        *(["--brake-drones"] if drones else []),
                        "--width", "24", "--heads", "2", "--layers", "1", "--temporal", "window", "--quiet"])
    assert stats["run_dir"].endswith("_s1") and ("-brake-drones_" if drones else "-brake_") in stats["run_dir"]
    out = tmp_path / "model"
    export.main([f"{stats['run_dir']}/checkpoint.pt", str(out), "--batch", "16"])
    f = json.loads((out / "fixture.json").read_text())
    obs = np.array(f["obs"], np.float32).reshape(f["obs_shape"])
    mask = np.array(f["step_mask"], np.float32).reshape(f["step_mask_shape"])
    action = np.array(f["action"], np.float32).reshape(f["action_shape"])
    got, _ = ort.InferenceSession(str(out / "model.onnx")).run(None, {"obs": obs, "step_mask": mask})
    assert np.abs(got - action).max() < 1e-4
    net, _ = export.load(f"{stats['run_dir']}/checkpoint.pt")
    with torch.no_grad():
        raw, _ = export.Deployed(net)(torch.from_numpy(obs), torch.from_numpy(mask))
    assert np.abs(raw.numpy() - action).max() > 1e-3, "the fixture's windows meet the brake"
    if drones:
        with torch.no_grad():
            rays, _ = export.Deployed(net, Brake(LAYOUT))(torch.from_numpy(obs), torch.from_numpy(mask))
        assert np.abs(rays.numpy() - action).max() > 1e-3, "the fixture's windows meet the separation rule"
    # The split heads end before the layer, which the runtime applies (src/policy/brake.rs;
    # tests/models/ replays tiny-dtppo-brake through it): brake.py on their action and
    # the current step gives the fixture's.
    enc, heads = (ort.InferenceSession(str(out / n)) for n in ("encoder.onnx", "heads.onnx"))
    b, l, t, d = obs.shape
    codes = enc.run(None, {"step": obs.reshape(b * l, t, d)})[0].reshape(b, l, -1)
    assert [i.name for i in heads.get_inputs()] == ["codes", "step_mask"]
    a2, _ = heads.run(None, {"codes": codes, "step_mask": mask})
    assert np.abs(a2 - raw.numpy()).max() < 1e-5
    layer = Brake(LAYOUT, separation=brake_mod.SEPARATION if drones else None)
    with torch.no_grad():
        assert np.abs(layer(torch.from_numpy(a2), torch.from_numpy(obs[:, -1])).numpy() - action).max() < 1e-5
    import tomllib

    card = tomllib.loads((out / "model.toml").read_text())
    assert card["architecture"]["brake"] is True
    assert (card["brake"]["keep"], card["brake"]["ceiling"]) == (brake_mod.KEEP, brake_mod.CEILING)
    assert card["brake"].get("separation") == (brake_mod.SEPARATION if drones else None)
    assert (card["brake"]["max_speed_h"], card["brake"]["max_speed_v"]) == (LAYOUT["max_speed_h"], LAYOUT["max_speed_v"])
    assert card["split"]["brake"] == "runtime"
