"""Export a trained checkpoint (DTPPO, an ablation, MAPPO, MADDPG or MARDPG) to a model
folder: ONNX, model card, golden fixture.

    python -m tools.trainer.export runs/<run>/checkpoint.pt models/dtppo [--batch 8]

Every algorithm exports to the same interface: a window of raw observations obs
[B, L, 1+n, D] and its step mask [B, L] in, the deterministic action [B, 3] in [-1, 1] and
a value [B] (for diagnostics) out; observation normalisation is part of the graph. The
value is the critic's where one drone's window suffices (DTPPO, MARDPG: Q of the action);
the centralised critics of MAPPO and MADDPG need the whole environment, so theirs is zeros.
The fixture holds recorded inputs from the simulator and PyTorch's outputs, which the Rust
tract test replays (tolerance 1e-4).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch import nn

import swarmpilot_sitl as sim

from . import brake as braking
from . import halves
from .brake import Brake, unbraked
from .halves import Encoder, Heads, Step, largest_score, step_terms
from .networks import DTPPO, MAPPO, temporal_kind
from .train import stage_version, stages_of, step_masks


class Deployed(nn.Module):
    """DTPPO: obs [B, L, 1+n, D] raw, step_mask [B, L] -> action [B, 3] in [-1, 1], value [B].
    A policy trained with `--brake` ends in its braking layer."""

    def __init__(self, net: DTPPO, brake: Optional[Brake] = None):
        super().__init__()
        self.net, self.brake = net, brake or unbraked

    def forward(self, obs: torch.Tensor, step_mask: torch.Tensor):
        b, l, t, d = obs.shape
        codes = self.net.encode_step(obs.reshape(b * l, t, d)).reshape(b, l, -1)
        mean, value, _ = self.net.heads(codes, step_mask, obs[:, -1, 0])
        return self.brake(mean, obs[:, -1]), value * self.net.ret_var.sqrt() + self.net.ret_mean


def export_split(model: Deployed, obs: np.ndarray, mask: np.ndarray, out: Path) -> None:
    """encoder.onnx + heads.onnx beside model.onnx (same weights; the heads' action is
    model.onnx's before the braking layer, where the policy has one)."""
    net = model.net
    b, l, t, d = obs.shape
    ob = torch.from_numpy(obs)
    with torch.no_grad():
        rows = Encoder(net)(ob.reshape(b * l, t, d)).reshape(b, l, -1)
    torch.onnx.export(Encoder(net).eval(), (ob[:, -1],), str(out / "encoder.onnx"), input_names=["step"],
                      output_names=["code"], opset_version=17,
                      dynamic_axes={"step": {0: "batch"}, "code": {0: "batch"}}, dynamo=False)
    torch.onnx.export(Heads(net).eval(), (rows, torch.from_numpy(mask)),
                      str(out / "heads.onnx"), input_names=["codes", "step_mask"],
                      output_names=["action", "value"], opset_version=17,
                      dynamic_axes={k: {0: "batch"} for k in ("codes", "step_mask", "action", "value")},
                      dynamo=False)


def record_trajectory(layout: dict, agents: int, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A simulator trajectory for the step graph's fixture: obs [B, S, 1+n, D] of `agents`
    drones flying a random walk for `steps` steps, with episodes cut at 24 steps so the
    trajectory crosses resets, and ages [B, S] (steps since each one's episode start)."""
    env = sim.VecEnv(["forest", "cluttered"], [25, 50], num_envs=2, drones=agents // 2, seed=seed,
                     task="max_steps = 24")
    rng = np.random.default_rng(seed)
    obs, age = [env.reset().copy()], [np.zeros(env.num_agents, np.int64)]
    for _ in range(steps - 1):
        o, *_, done = env.step(rng.uniform(-0.8, 0.8, (env.num_agents, 3)).astype(np.float32))
        obs.append(o.copy())
        age.append(np.where(np.repeat(done, env.drones), 0, age[-1] + 1))
    return np.stack(obs, 1).astype(np.float32), np.stack(age, 1)


def step_trajectory(net: DTPPO, layout: dict) -> dict:
    """A recorded trajectory with resets, PyTorch's full-sequence outputs on it (the action
    before any braking layer), and the checks the step graph must pass, as `export_step`
    takes them: the step module run over it as a runtime would, and the attention clamp."""
    obs, age = record_trajectory(layout, 4, 64, 13)
    b, s, t, d = obs.shape
    ob, ag = torch.from_numpy(obs), torch.from_numpy(age)
    with torch.no_grad():
        codes = net.encode_step(ob.reshape(b * s, t, d)).reshape(b, s, -1)
        mean, value, _ = net.readout(net.causal(codes, ag)[0], ob[:, :, 0])
        value = value * net.ret_var.sqrt() + net.ret_mean
    layers, e = len(net.causal.layers), codes.shape[-1]
    cache = torch.zeros(b, layers, 2, layout["history"] - 1, e)
    mask = torch.zeros(b, layout["history"] - 1)
    # The graph's module stepped over the trajectory as a runtime would (its own entries fed
    # back, the mask cleared at resets) must give the full-sequence outputs; the spatial
    # attention's clamp must keep its margin (halves.SCORE_BOUND).
    halves._seen = []
    try:
        worst, c, m = 0.0, cache.clone(), mask.clone()
        for i in range(s):
            m[ag[:, i] == 0] = 0.0
            with torch.no_grad():
                a_i, _, entries = Step(net)(ob[:, i], c, m)
            worst = max(worst, float((a_i - mean[:, i]).abs().max()))
            c = torch.cat([c[:, :, :, 1:], entries.unsqueeze(3)], 3)
            m = torch.cat([m[:, 1:], torch.ones(b, 1)], 1)
        score = max(halves._seen)
    finally:
        halves._seen = None
    if worst > 1e-4 or score > halves.SCORE_BOUND / 2:
        raise SystemExit(f"step graph: stepped actions differ from the full sequence by {worst:.2e} (limit 1e-4), "
                         f"largest spatial score {score:.1f} (limit {halves.SCORE_BOUND / 2:g}); nothing was written")
    facts = {"layers": layers, "slots": layout["history"] - 1, "width": e, "heads": net.causal.layers[0].heads,
             "largest_score": score, "stepped_error": worst}
    return {"obs": obs, "age": age, "mean": mean, "value": value, "cache": cache, "mask": mask, "facts": facts}


def export_step(net: DTPPO, traj: dict, out: Path) -> dict:
    """step.onnx and its fixture (step_fixture.json: the trajectory and PyTorch's outputs);
    returns the card's facts."""
    obs, age, mean, value = traj["obs"], traj["age"], traj["mean"], traj["value"]
    ob = torch.from_numpy(obs)
    torch.onnx.export(Step(net).eval(), (ob[:, 0], traj["cache"], traj["mask"]), str(out / "step.onnx"),
                      input_names=["step", "cache", "cache_mask"], output_names=["action", "value", "entries"],
                      opset_version=17, dynamic_axes={k: {0: "batch"} for k in
                                                      ("step", "cache", "cache_mask", "action", "value", "entries")},
                      dynamo=False)
    fixture = {"obs": _floats(obs), "obs_shape": list(obs.shape), "age": age.ravel().tolist(),
               "action": _floats(mean.numpy()), "action_shape": list(mean.shape), "value": _floats(value.numpy())}
    (out / "step_fixture.json").write_text(json.dumps(fixture))
    return traj["facts"]


def step_lines(facts: dict, brake: bool) -> list:
    """The card's [step] section: the causal model's step graph and its cache layout."""
    k, slots, e = facts["layers"], facts["slots"], facts["width"]
    return ["", "[step]", 'graph = "step.onnx"', 'fixture = "step_fixture.json"',
            'inputs = ["step", "cache", "cache_mask"]', f"cache_shape = [-1, {k}, 2, {slots}, {e}]",
            f"cache_mask_shape = [-1, {slots}]", 'outputs = ["action", "value", "entries"]',
            f"entries_shape = [-1, {k}, 2, {e}]",
            f"score_bound = {halves.SCORE_BOUND:g}",
            f"largest_score = {facts['largest_score']:.2f}",
            *(['brake = "runtime"'] if brake else []),
            'note = "the causal temporal transformer one step at a time: step is the new step\'s raw tokens '
            '[B, 1+n, D]; cache holds, per layer, the keys then the values of the episode\'s previous '
            f'{slots} steps (oldest first; each {e} wide, {facts["heads"]} heads of {e // facts["heads"]}, head-major); '
            'cache_mask is 1 where a slot holds a step of this episode (all 0 at an episode start: the reset). '
            'entries are the new step\'s keys and values per layer: append them and drop the oldest slot. '
            'The spatial attention clamps its scores to +-score_bound before exp, as the split graphs do; '
            'largest_score is the largest the export measured on a simulator trajectory. '
            'model.onnx reads a window as if the episode began at its first step, which equals the step graph '
            'run over that window from an empty cache, and equals a kept cache for episodes younger than L.'
            + (' The action is before the braking layer: the runtime applies [brake]."' if brake else '"')]


class DeployedMAPPO(nn.Module):
    """MAPPO: the actor's mean on the latest step; value zeros (the centralised critic needs
    every drone of the environment, which one drone's window does not hold)."""

    def __init__(self, net: MAPPO, brake: Optional[Brake] = None):
        super().__init__()
        self.net, self.brake = net, brake or unbraked

    def forward(self, obs: torch.Tensor, step_mask: torch.Tensor):
        return self.brake(self.net.act_mean(obs[:, -1]), obs[:, -1]), step_mask[:, -1] * 0.0


def deployed(checkpoint: str) -> tuple[nn.Module, dict]:
    """The export graph of any algorithm's checkpoint, in eval mode, and the checkpoint."""
    ck = torch.load(checkpoint, weights_only=False)
    a = ck["args"]
    if a["algo"] in ("maddpg", "mardpg"):
        from . import offpolicy

        net, ck = offpolicy.load_checkpoint(checkpoint)
        return offpolicy.deployed(net, brake_of(ck) or unbraked).eval(), ck
    if a["algo"] == "mappo":
        layout = sim.task_layout(a["task"] or None)
        net = MAPPO(layout["token_width"], layout["tokens"], a["drones"], goal=bool(a.get("goal_features")))
        net.load_state_dict(ck["net"])
        return DeployedMAPPO(net.eval(), brake_of(ck)).eval(), ck
    net, ck = load(checkpoint)
    return Deployed(net, brake_of(ck)).eval(), ck


def brake_of(ck: dict) -> Optional[Brake]:
    """The braking layer a checkpoint was trained with, or None."""
    a = ck["args"]
    return braking.of_args(sim.task_layout(a["task"] or None), a)


def load(checkpoint: str) -> tuple[DTPPO, dict]:
    """A DTPPO (or ablation) checkpoint's network, in eval mode, and the checkpoint."""
    ck = torch.load(checkpoint, weights_only=False)
    a = ck["args"]
    layout = sim.task_layout(a["task"] or None)
    net = DTPPO(layout["token_width"], layout["tokens"], layout["history"], a["width"], a["heads"], a["layers"],
                spatial=not a["no_spatial"], temporal=a["temporal"], residual=not a["no_residual"],
                goal=bool(a.get("goal_features")))
    # Older checkpoints predate value normalisation: their critic is raw, i.e. (0, 1).
    missing = net.load_state_dict(ck["net"], strict=False).missing_keys
    assert set(missing) <= {"ret_mean", "ret_var"}, f"{checkpoint} lacks {missing}"
    net.eval()
    return net, ck


def record_inputs(layout: dict, batch: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Real windows from the simulator: `batch` agents after a random walk, some windows
    still short of L steps (their masks exercise the padding). The walk is drawn toward
    each drone's nearest neighbour, so the windows end with drones close enough for a
    braking layer's separation rule to act."""
    env = sim.VecEnv(["forest", "cluttered"], [25, 50], num_envs=2, drones=batch // 2, seed=seed)
    rng = np.random.default_rng(seed)
    rel = braking.field(layout, "rel_pos")
    hist = [env.reset().copy()]
    for _ in range(layout["history"] + 5):
        toward = hist[-1][:, 1, rel]
        toward = toward / np.maximum(np.linalg.norm(toward, axis=1, keepdims=True), 1e-6)
        act = np.clip(0.6 * toward + rng.uniform(-0.6, 0.6, (env.num_agents, 3)), -1, 1)
        hist.append(env.step(act.astype(np.float32))[0].copy())
    L = layout["history"]
    obs = np.stack(hist[-L:], 1)  # [B, L, T, D]
    age = torch.tensor([L + 4] * (batch // 2) + [7] * (batch - batch // 2))
    mask = step_masks(age.unsqueeze(0), L)[0].numpy()
    obs[mask < 0.5] = 0.0
    return obs.astype(np.float32), mask.astype(np.float32)


def main(argv=None) -> None:
    import argparse

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("out")
    p.add_argument("--batch", type=int, default=8, help="recorded windows in the fixture (even, >= 2)")
    p.add_argument("--progress", default="", help="the run's progress.csv (default: beside the checkpoint)")
    p.add_argument("--eval", dest="eval_json", default="", help="JSON of an evaluation to put in the card, with the command that made it")
    a = p.parse_args(argv if argv is not None else sys.argv[1:])
    checkpoint, out = a.checkpoint, Path(a.out)
    model, ck = deployed(checkpoint)
    layout = sim.task_layout(ck["args"]["task"] or None)
    obs, mask = record_inputs(layout, a.batch, 11)
    with torch.no_grad():
        action, value = model(torch.from_numpy(obs), torch.from_numpy(mask))
    split = isinstance(model, Deployed) and model.net.temporal_kind != "causal"
    stepped = isinstance(model, Deployed) and model.net.temporal_kind == "causal"
    score = None
    if split:
        # The clamp in the split graphs is exact only while scores stay inside it: measure
        # on the fixture's windows and more of the simulator's, and keep a factor 2 margin.
        more, more_mask = record_inputs(layout, 64, 12)
        score = max(largest_score(model.net, obs, mask), largest_score(model.net, more, more_mask))
        if score > halves.SCORE_BOUND / 2:
            raise SystemExit(f"{checkpoint}: an attention score reached {score:.1f} on simulator windows, past half "
                             f"the split graphs' clamp (+-{halves.SCORE_BOUND:g}, tools/trainer/halves.py SCORE_BOUND); "
                             "they could differ from the network, so nothing was written. Raise the bound (exp "
                             "of it must stay finite in float32, below 88) and export again.")
    traj = step_trajectory(model.net, layout) if stepped else None
    out.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(model, (torch.from_numpy(obs), torch.from_numpy(mask)), str(out / "model.onnx"),
                      input_names=["obs", "step_mask"], output_names=["action", "value"], opset_version=17,
                      dynamic_axes={"obs": {0: "batch"}, "step_mask": {0: "batch"}, "action": {0: "batch"}, "value": {0: "batch"}},
                      dynamo=False)
    facts = export_step(model.net, traj, out) if stepped else None
    if split:
        export_split(model, obs, mask, out)
    else:
        for f in ("encoder.onnx", "heads.onnx"):
            (out / f).unlink(missing_ok=True)
    if not stepped:
        for f in ("step.onnx", "step_fixture.json"):
            (out / f).unlink(missing_ok=True)
    fixture = {"obs": _floats(obs), "obs_shape": list(obs.shape), "step_mask": _floats(mask),
               "step_mask_shape": list(mask.shape), "action": _floats(action.numpy()), "action_shape": list(action.shape),
               "value": _floats(value.numpy()), "value_shape": list(value.shape)}
    (out / "fixture.json").write_text(json.dumps(fixture))
    progress = Path(a.progress) if a.progress else Path(checkpoint).with_name("progress.csv")
    write_card(out, ck, layout, obs.shape, progress if progress.exists() else None,
               json.loads(Path(a.eval_json).read_text()) if a.eval_json else None,
               code_parts=step_terms(model.net) if split else None, largest_score=score, step=facts)
    print(f"exported {checkpoint} -> {out}")


def _floats(a: np.ndarray) -> list:
    """float32 values as the shortest decimals that read back as the same float32 (the JSON
    is a third of the size of full double digits)."""
    return [float(np.format_float_positional(v, unique=True)) for v in np.asarray(a, np.float32).ravel()]


def curve_summary(progress: Path) -> list:
    """The card's [curve] lines: where the training curve started, peaked and ended."""
    import csv

    import math

    rows = [r for r in csv.DictReader(progress.open()) if not math.isnan(float(r["success_rate"]))]
    if not rows:
        return []
    f = lambda r, k: float(r[k])
    best = max(rows, key=lambda r: f(r, "success_rate"))
    return [
        "",
        "[curve]",
        f'source = "{progress.name} (stochastic actions, training scenes)"',
        f"first = {{ agent_steps = {rows[0]['global_step']}, success_rate = {f(rows[0], 'success_rate'):.3f}, episodic_return = {f(rows[0], 'episodic_return'):.1f} }}",
        f"best = {{ agent_steps = {best['global_step']}, success_rate = {f(best, 'success_rate'):.3f}, episodic_return = {f(best, 'episodic_return'):.1f} }}",
        f"last = {{ agent_steps = {rows[-1]['global_step']}, success_rate = {f(rows[-1], 'success_rate'):.3f}, episodic_return = {f(rows[-1], 'episodic_return'):.1f} }}",
    ]


def card_evaluation(report: dict, model_dir: str | None = None) -> dict:
    """A `swarmpilot eval` report (its eval.json) as the card's evaluation: the command that
    reproduces it (for the model in `model_dir`, default the report's model) and one row of
    means per scene and density."""
    cells = report["cells"]
    kinds = list(dict.fromkeys(c["kind"] for c in cells))
    dens = list(dict.fromkeys(f"{c['density'] * 100:g}" for c in cells))
    command = (f"swarmpilot eval --model {model_dir or report['model']} --scenes {','.join(kinds)} --densities {','.join(dens)} "
               f"--episodes {report['episodes_per_cell']} --drones {report['drones']} --seed {report['seed']}"
               + (" --crash" if report["collision"] == "crash" else ""))
    mean = lambda c, k, nd: round(c["summary"][k]["mean"], nd) if c["summary"][k]["mean"] is not None else None
    rows = [{"scene": c["scene"], "density": c["density"], "episodes": c["episodes"],
             "success_rate": mean(c, "success_rate", 3),
             "obstacle_collision_rate": mean(c, "obstacle_collision_rate", 3),
             "drone_collision_rate": mean(c, "drone_collision_rate", 3),
             "transfer_reward": mean(c, "episode_return", 2), "collision_penalty": mean(c, "collision_penalty", 2),
             "free_space": mean(c, "free_space", 2)} for c in cells]
    return {"command": command, "task_version": report["task_version"],
            "rows": [{k: v for k, v in r.items() if v is not None} for r in rows]}


def evaluation_lines(ev: dict, model_dir: str | None = None) -> list:
    """The card's [evaluation] table from an evaluation JSON: `command` plus rows of metrics
    (a `swarmpilot eval` report is converted by card_evaluation)."""
    if "cells" in ev:
        ev = card_evaluation(ev, model_dir)
    lines = ["", "[evaluation]", f"command = {json.dumps(ev.get('command', ''))}"]
    if "task_version" in ev:
        # The contract it was evaluated on, which may be newer than the one it was trained on.
        lines.append(f"task_version = {ev['task_version']}")
    for row in ev.get("rows", []):
        lines.append("[[evaluation.rows]]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in row.items()]
    return lines


def write_card(out: Path, ck: dict, layout: dict, obs_shape, progress: Path | None = None, ev: dict | None = None,
               code_parts: list | None = None, largest_score: float | None = None, step: dict | None = None) -> None:
    a = ck["args"]
    stages = stages_of(ck)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    run_dir = Path(ck.get("run_dir", "")) if ck.get("run_dir") else None
    lines = [
        "# Model card: written by tools/trainer/export.py",
        f'name = "{out.name}"',
        f'algo = "{a["algo"]}"',
        # The contract it was last trained on (a v1 model runs on v2: src/policy RUNS_VERSIONS).
        f"task_version = {stage_version(stages[-1])}",
        f'commit = "{commit}"',
        f"trained_agent_steps = {ck['global_step']}",
        f"iterations = {ck['iteration']}",
        "",
        "[architecture]",
        *architecture(a, layout),
        f"brake = {str(bool(a.get('brake'))).lower()}",
        *brake_lines(a),
        "",
        "[io]",
        'inputs = ["obs", "step_mask"]',
        f"obs_shape = [-1, {obs_shape[1]}, {obs_shape[2]}, {obs_shape[3]}]",
        f"step_mask_shape = [-1, {obs_shape[1]}]",
        'outputs = ["action", "value"]',
        "action_shape = [-1, 3]",
        "value_shape = [-1]",
        'note = "obs is raw (unnormalised) tokens, oldest step first; step_mask is 1 for steps of the current episode; action is in [-1, 1] (the task contract maps it to m/s)"',
        *([f'value_note = "{VALUE_NOTES[a["algo"]]}"'] if a["algo"] in VALUE_NOTES else []),
        *(split_lines(code_parts, bool(a.get("brake")), largest_score) if code_parts else []),
        *(step_lines(step, bool(a.get("brake"))) if step else []),
        "",
        "[training]",
        f"scenes = {json.dumps(a['scenes'])}",
        f"densities = {json.dumps(a['densities'])}",
        f"drones = {a['drones']}",
        f"num_envs = {a['num_envs']}",
        f"command = {json.dumps(stages[-1]['command'])}",
        *(stage_lines(stages) if len(stages) > 1 else []),
        *(curve_summary(progress) if progress else []),
        *(evaluation_lines(ev, str(out)) if ev else []),
    ]
    (out / "model.toml").write_text("\n".join(lines) + "\n")


VALUE_NOTES = {
    "mappo": "value is zeros: the centralised critic needs every drone of the environment",
    "maddpg": "value is zeros: the centralised critic needs every drone of the environment and their actions",
    "mardpg": "value is the critic's Q(observation history, action) of the returned action",
}


def split_lines(parts: list, brake: bool, score: float) -> list:
    """The card's [split] section; `parts` are `step_terms`', `score` is `largest_score`'s."""
    width = sum(w for _, w in parts)
    layout = ", ".join(f"{name} {w}" for name, w in parts)
    return ["", "[split]", 'encoder = "encoder.onnx"', 'heads = "heads.onnx"', f"code_width = {width}",
            f"code_parts = {json.dumps([name for name, _ in parts])}",
            f"score_bound = {halves.SCORE_BOUND:g}",
            f"largest_score = {score:.2f}",
            'score_note = "the graphs clamp attention scores to +-score_bound before exp (exact inside it); '
            'largest_score is the largest the export measured on simulator windows, which must stay below half '
            'the bound"',
            *(['brake = "runtime"'] if brake else []),
            'note = "the same network as model.onnx in two halves: encoder maps one step [B, 1+n, D] to a row '
            f'[B, code_width] ({layout}: the spatial code, then terms of the heads that depend on one step only, '
            'computed once per step: tools/trainer/halves.py step_terms); heads maps the rows [B, L, code_width] '
            'and step_mask [B, L] to action and value. A runtime that keeps each step\'s row encodes one step per '
            'tick instead of L.'
            + (' The heads end before the braking layer: with brake = \\"runtime\\" the runtime applies [brake] to '
               'their action and the current step\'s tokens (src/policy/brake.rs; model.onnx holds the layer)."'
               if brake else '"')]


def architecture(a: dict, layout: dict) -> list:
    """The card's [architecture] lines for the checkpoint's algorithm."""
    goal = [f"goal_features = {str(bool(a.get('goal_features'))).lower()}"]
    if a["algo"] == "mappo":
        return ["width = 64", 'actor = "MLP over the latest step\'s tokens (shared by all drones)"',
                'critic = "centralised: every drone\'s ego token + drone id (not exported)"', *goal]
    if a["algo"] == "maddpg":
        return [f"width = {a['width']}", f"critic_width = {a['critic_width']}",
                'actor = "deterministic MLP over the latest step\'s tokens, parameters shared by all drones"',
                'critic = "centralised Q over the drone\'s tokens and action and the other drones\' ego tokens and actions (not exported)"',
                *goal]
    if a["algo"] == "mardpg":
        return [f"width = {a['width']}", f"critic_width = {a['critic_width']}",
                f"burn_in = {a['burn_in']}", f"seq_len = {a['seq_len']}",
                'actor = "per-step encoder + GRU over the window\'s real steps (from a zero state) + MLP head, shared by all drones"',
                'critic = "independent: per-step encoder + GRU over the own window + MLP on [state, action]"', *goal]
    return [
        f"width = {a['width']}",
        f"heads = {a['heads']}",
        f"layers = {a['layers']}",
        f"spatial_transformer = {str(not a['no_spatial']).lower()}",
        f'temporal = "{temporal_kind(a["temporal"])}"',
        f"residual = {str(not a['no_residual']).lower()}",
        *goal,
        f'embedding_note = "raw tokens are {layout["token_width"]} wide'
        + (" (+ 4 goal features: the unit direction and log length of rel_pos)" if a.get("goal_features") else "")
        + f' and are projected to width {a["width"]}, divisible by {a["heads"]} heads"',
    ]


def brake_lines(a: dict) -> list:
    """The card's [brake] table when the graph ends in the braking layer: its constants,
    which tests/models.rs checks against the daemon's braking rule."""
    if not a.get("brake"):
        return []
    layout = sim.task_layout(a["task"] or None)
    return ["", "[brake]", f"keep = {braking.KEEP}", f"accel = {braking.ACCEL}", f"reaction = {braking.REACTION}",
            f"response = {braking.RESPONSE}", f"horizon = {braking.HORIZON}", f"floor = {braking.FLOOR}",
            f"ceiling = {braking.CEILING}", f"max_speed_h = {float(layout['max_speed_h'])}",
            f"max_speed_v = {float(layout['max_speed_v'])}",
            *([f"separation = {braking.SEPARATION}", f"lead = {braking.LEAD}"] if a.get("brake_drones") else []),
            'note = "the action passes the braking layer (tools/trainer/brake.py; model.onnx holds it, a split model\'s runtime applies it after the heads): toward each range ray\'s echo, '
            'and the floor and ceiling of the altitude band, the approach speed is capped by the daemon\'s braking rule'
            + ('; toward each neighbour token, by its separation rule' if a.get("brake_drones") else '')
            + '; the policy was trained through it"']


def stage_lines(stages: list) -> list:
    """The card's [[training.stages]]: a model trained in several stages (a fine-tune with
    other flags) lists each stage's command and agent-step span; `command` is the last."""
    out = []
    for st in stages:
        out += ["[[training.stages]]", f"command = {json.dumps(st['command'])}",
                f"from_agent_steps = {st['from']}", f"to_agent_steps = {st['to']}",
                f"task_version = {stage_version(st)}"]
    return out


if __name__ == "__main__":
    main()
