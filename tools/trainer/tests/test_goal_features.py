"""Goal features: what they compute, a widened checkpoint's unchanged outputs, and their export."""
import json

import numpy as np
import pytest
import torch

import swarmpilot_sitl as sim
from tools.trainer import networks
from tools.trainer.networks import DTPPO

LAYOUT = sim.task_layout()
D, T, L = LAYOUT["token_width"], LAYOUT["tokens"], LAYOUT["history"]


def test_they_read_the_contracts_rel_pos_and_dist():
    f = {x["name"]: x for x in LAYOUT["fields"]}
    assert (f["rel_pos"]["offset"], f["rel_pos"]["len"]) == (networks.REL_POS.start, 3)
    assert f["dist"]["offset"] == networks.DIST


def test_they_are_the_unit_direction_shrinking_inside_a_metre_and_the_log_distance():
    x = torch.zeros(2, D)
    x[0, networks.REL_POS], x[0, networks.DIST] = torch.tensor([3.0, 4.0, 0.0]), 5.0
    x[1, networks.REL_POS], x[1, networks.DIST] = torch.tensor([0.0, 0.0, 0.5]), 0.5
    g = networks.goal_features(x)
    assert g[0, :3].tolist() == pytest.approx([0.6, 0.8, 0.0])
    assert g[1, :3].tolist() == pytest.approx([0.0, 0.0, 0.5])
    assert g[0, 3].item() == pytest.approx((np.log1p(5.0) - 2.5) / 1.5)


@pytest.mark.parametrize("kw", [{}, {"temporal": "gru"}, {"spatial": False}])
def test_a_widened_checkpoint_computes_what_it_did(kw):
    torch.manual_seed(0)
    old = DTPPO(D, T, L, 24, 2, 1, **kw)
    old.norm.mean.uniform_(-1, 1)
    new = DTPPO(D, T, L, 24, 2, 1, goal=True, **kw)
    new.load_state_dict(new.widen_for_goal(old.state_dict()))
    obs = torch.randn(6, L, T, D) * 5
    obs[..., 0] = 1.0
    obs[..., networks.DIST] = obs[..., networks.REL_POS].norm(dim=-1)
    mask = torch.ones(6, L)
    with torch.no_grad():
        outs = []
        for net in (old, new.eval(), old.eval()):
            codes = net.encode_step(obs.reshape(-1, T, D)).reshape(6, L, -1)
            outs.append(net.heads(codes, mask, obs[:, -1, 0])[:2])
    for a, b in zip(outs[0], outs[1]):
        assert torch.allclose(a, b, atol=1e-6)
    # And the new weights are there to learn: the goal features reach the output once they move.
    with torch.no_grad():
        new.actor[0].weight[:, -1] = 1.0
        codes = new.encode_step(obs.reshape(-1, T, D)).reshape(6, L, -1)
        assert not torch.allclose(new.heads(codes, mask, obs[:, -1, 0])[0], outs[0][0], atol=1e-4)


def test_a_run_resumed_with_goal_features_trains_and_exports_them(tmp_path):
    import onnxruntime as ort
    import tomllib
    from tools.trainer import export, train

    tiny = ["--scenes", "empty", "--densities", "0", "--drones", "2", "--num-envs", "2", "--rollout", "16",
            "--width", "24", "--heads", "2", "--layers", "1", "--temporal", "window", "--quiet", "--run-dir", str(tmp_path)]
    first = train.main([*tiny, "--total-steps", "64"])
    second = train.main([*tiny, "--total-steps", "128", "--goal-features", "--resume", f"{first['run_dir']}/checkpoint.pt"])
    assert "dtppo-goal-" in second["run_dir"] and np.isfinite(second["losses/policy_loss"]), second
    with pytest.raises(SystemExit, match="pass it again"):
        train.main([*tiny, "--total-steps", "192", "--resume", f"{second['run_dir']}/checkpoint.pt"])
    out = tmp_path / "model"
    export.main([f"{second['run_dir']}/checkpoint.pt", str(out)])
    f = json.loads((out / "fixture.json").read_text())
    obs = np.array(f["obs"], np.float32).reshape(f["obs_shape"])
    mask = np.array(f["step_mask"], np.float32).reshape(f["step_mask_shape"])
    got, _ = ort.InferenceSession(str(out / "model.onnx")).run(None, {"obs": obs, "step_mask": mask})
    assert np.abs(got - np.array(f["action"], np.float32).reshape(got.shape)).max() < 1e-4
    enc, heads = (ort.InferenceSession(str(out / n)) for n in ("encoder.onnx", "heads.onnx"))
    b, l, t, d = obs.shape
    codes = enc.run(None, {"step": obs.reshape(b * l, t, d)})[0].reshape(b, l, -1)
    split, _ = heads.run(None, {"codes": codes, "step_mask": mask})
    assert np.abs(split - got).max() < 1e-5, "the split halves read the goal features too"
    card = tomllib.loads((out / "model.toml").read_text())
    assert card["architecture"]["goal_features"] is True
    assert len(card["training"]["stages"]) == 2, "the run without goal features is a stage of its own"
