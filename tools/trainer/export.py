"""Export a trained DTPPO checkpoint to a model folder: ONNX, model card, golden fixture.

    python -m tools.trainer.export runs/<run>/checkpoint.pt models/dtppo

The graph takes a window of raw observations and its step mask and returns the
deterministic action (and the value, for diagnostics); observation normalisation is part of
the graph. The fixture holds recorded inputs from the simulator and PyTorch's outputs, which
the Rust tract test replays (tolerance 1e-4).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

import swarmpilot_sitl as sim

from .networks import DTPPO
from .train import step_masks


class Deployed(nn.Module):
    """obs [B, L, 1+n, D] raw, step_mask [B, L] -> action [B, 3] in [-1, 1], value [B]."""

    def __init__(self, net: DTPPO):
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor, step_mask: torch.Tensor):
        b, l, t, d = obs.shape
        codes = self.net.encode_step(obs.reshape(b * l, t, d)).reshape(b, l, -1)
        mean, value, _ = self.net.heads(codes, step_mask, obs[:, -1, 0])
        return mean, value


def load(checkpoint: str) -> tuple[DTPPO, dict]:
    ck = torch.load(checkpoint, weights_only=False)
    a = ck["args"]
    layout = sim.task_layout(a["task"] or None)
    net = DTPPO(layout["token_width"], layout["tokens"], layout["history"], a["width"], a["heads"], a["layers"],
                spatial=not a["no_spatial"], temporal=a["temporal"], residual=not a["no_residual"])
    net.load_state_dict(ck["net"])
    net.eval()
    return net, ck


def record_inputs(layout: dict, batch: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Real windows from the simulator: `batch` agents after a random walk, some windows
    still short of L steps (their masks exercise the padding)."""
    env = sim.VecEnv(["forest", "cluttered"], [25, 50], num_envs=2, drones=batch // 2, seed=seed)
    rng = np.random.default_rng(seed)
    hist = [env.reset().copy()]
    for _ in range(layout["history"] + 5):
        hist.append(env.step(rng.uniform(-1, 1, (env.num_agents, 3)).astype(np.float32))[0].copy())
    L = layout["history"]
    obs = np.stack(hist[-L:], 1)  # [B, L, T, D]
    age = torch.tensor([L + 4] * (batch // 2) + [7] * (batch - batch // 2))
    mask = step_masks(age.unsqueeze(0), L)[0].numpy()
    obs[mask < 0.5] = 0.0
    return obs.astype(np.float32), mask.astype(np.float32)


def main(argv=None) -> None:
    argv = argv if argv is not None else sys.argv[1:]
    checkpoint, out = argv[0], Path(argv[1])
    out.mkdir(parents=True, exist_ok=True)
    net, ck = load(checkpoint)
    layout = sim.task_layout(ck["args"]["task"] or None)
    model = Deployed(net).eval()
    obs, mask = record_inputs(layout, 8, 11)
    with torch.no_grad():
        action, value = model(torch.from_numpy(obs), torch.from_numpy(mask))
    torch.onnx.export(model, (torch.from_numpy(obs), torch.from_numpy(mask)), str(out / "model.onnx"),
                      input_names=["obs", "step_mask"], output_names=["action", "value"], opset_version=17,
                      dynamic_axes={"obs": {0: "batch"}, "step_mask": {0: "batch"}, "action": {0: "batch"}, "value": {0: "batch"}},
                      dynamo=False)
    fixture = {"obs": obs.ravel().tolist(), "obs_shape": list(obs.shape), "step_mask": mask.ravel().tolist(),
               "step_mask_shape": list(mask.shape), "action": action.numpy().ravel().tolist(), "action_shape": list(action.shape),
               "value": value.numpy().ravel().tolist(), "value_shape": list(value.shape)}
    (out / "fixture.json").write_text(json.dumps(fixture))
    write_card(out, ck, layout, obs.shape)
    print(f"exported {checkpoint} -> {out}")


def write_card(out: Path, ck: dict, layout: dict, obs_shape) -> None:
    a = ck["args"]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    run_dir = Path(ck.get("run_dir", "")) if ck.get("run_dir") else None
    lines = [
        "# Model card: written by tools/trainer/export.py",
        f'name = "{out.name}"',
        f'algo = "{a["algo"]}"',
        f"task_version = {layout['task_version']}",
        f'commit = "{commit}"',
        f"trained_agent_steps = {ck['global_step']}",
        f"iterations = {ck['iteration']}",
        "",
        "[architecture]",
        f"width = {a['width']}",
        f"heads = {a['heads']}",
        f"layers = {a['layers']}",
        f"spatial_transformer = {str(not a['no_spatial']).lower()}",
        f'temporal = "{a["temporal"]}"',
        f"residual = {str(not a['no_residual']).lower()}",
        f'embedding_note = "raw tokens are {layout["token_width"]} wide and are projected to width {a["width"]}, divisible by {a["heads"]} heads"',
        "",
        "[io]",
        'inputs = ["obs", "step_mask"]',
        f"obs_shape = [-1, {obs_shape[1]}, {obs_shape[2]}, {obs_shape[3]}]",
        f"step_mask_shape = [-1, {obs_shape[1]}]",
        'outputs = ["action", "value"]',
        "action_shape = [-1, 3]",
        "value_shape = [-1]",
        'note = "obs is raw (unnormalised) tokens, oldest step first; step_mask is 1 for steps of the current episode; action is in [-1, 1] (the task contract maps it to m/s)"',
        "",
        "[training]",
        f"scenes = {json.dumps(a['scenes'])}",
        f"densities = {json.dumps(a['densities'])}",
        f"drones = {a['drones']}",
        f"num_envs = {a['num_envs']}",
        f"command = {json.dumps('python -m tools.trainer.train ' + ' '.join(_flags(a)))}",
    ]
    (out / "model.toml").write_text("\n".join(lines) + "\n")


def _flags(a: dict) -> list:
    out = []
    for k, v in a.items():
        if k in ("quiet", "resume", "run_dir") or v in ("", False, None):
            continue
        flag = "--" + k.replace("_", "-")
        if v is True:
            out.append(flag)
        elif isinstance(v, list):
            out += [flag, *[f"{x:g}" if isinstance(x, float) else str(x) for x in v]]
        else:
            out += [flag, str(v)]
    return out


if __name__ == "__main__":
    main()
