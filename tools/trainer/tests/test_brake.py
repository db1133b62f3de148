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
    e = torch.zeros(1, D)
    e[0, RANGES] = 10.0 if ranges is None else torch.tensor(ranges, dtype=torch.float32)
    e[0, VEL] = torch.tensor(vel + (0.0,) * (3 - len(vel)))
    e[0, brake_mod.field(LAYOUT, "altitude")] = alt
    return e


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
    clear = b(a, ego().expand(64, D))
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


def new_contacts(env, pilot, braked: bool, steps: int) -> int:
    """New contacts (the contract's collision term) of `env`'s drones flown by `pilot`
    (obs -> actions), through the brake or not."""
    from tools.trainer.train import COLLISION_TERM

    b = Brake(env.layout())
    obs, touched = env.reset().copy(), 0
    for _ in range(steps):
        a = pilot(obs)
        if braked:
            a = b(torch.from_numpy(a), torch.from_numpy(obs[:, 0])).numpy()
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


def test_a_braked_policy_exports_its_brake_and_the_fixture_exercises_it(tmp_path):
    import json

    import onnxruntime as ort
    from tools.trainer import export, train

    stats = train.main(["--scenes", "forest", "--densities", "50", "--drones", "2", "--num-envs", "2",
                        "--rollout", "16", "--total-steps", "64", "--run-dir", str(tmp_path), "--brake",
                        "--width", "24", "--heads", "2", "--layers", "1", "--quiet"])
    assert stats["run_dir"].endswith("_s1") and "-brake_" in stats["run_dir"]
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
    # The split halves end in the same layer.
    enc, heads = (ort.InferenceSession(str(out / n)) for n in ("encoder.onnx", "heads.onnx"))
    b, l, t, d = obs.shape
    codes = enc.run(None, {"step": obs.reshape(b * l, t, d)})[0].reshape(b, l, -1)
    a2, _ = heads.run(None, {"codes": codes, "step_mask": mask, "ego": obs[:, -1, 0]})
    assert np.abs(a2 - action).max() < 1e-5
    import tomllib

    card = tomllib.loads((out / "model.toml").read_text())
    assert card["architecture"]["brake"] is True
    assert (card["brake"]["keep"], card["brake"]["ceiling"]) == (brake_mod.KEEP, brake_mod.CEILING)
