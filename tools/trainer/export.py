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
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch import nn

import swarmpilot_sitl as sim

from . import brake as braking
from . import dpg, halves
from .brake import Brake, unbraked
from .card import curve_summary, evaluation_lines, write_card
from .halves import Encoder, Heads, Step, largest_score, step_terms
from .networks import DTPPO, MAPPO, step_masks
from .policy import read_window
from .runs import load_checkpoint, non_finite

ALGOS = ("dtppo", "mappo", "maddpg", "mardpg")


class Deployed(nn.Module):
    """DTPPO: obs [B, L, 1+n, D] raw, step_mask [B, L] -> action [B, 3] in [-1, 1], value [B].
    A policy trained with `--brake` ends in its braking layer."""

    def __init__(self, net: DTPPO, brake: Optional[Brake] = None):
        super().__init__()
        self.net, self.brake = net, brake or unbraked

    def forward(self, obs: torch.Tensor, step_mask: torch.Tensor):
        mean, value = read_window(self.net, obs, step_mask)
        return self.brake(mean, obs[:, -1]), self.net.unnormalised(value)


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
        value = net.unnormalised(value)
    layers, e = len(net.causal.layers), codes.shape[-1]
    cache = torch.zeros(layers, 2, layout["history"] - 1, b, e)
    mask = torch.zeros(layout["history"] - 1, b)
    # The graph's module stepped over the trajectory as a runtime would (its own entries fed
    # back, the mask cleared at resets) must give the full-sequence outputs; the spatial
    # attention's clamp must keep its margin (halves.SCORE_BOUND).
    halves._seen = []
    try:
        # torch.maximum, not max(): max(0.0, nan) is 0.0, and a NaN must fail the check.
        worst, c, m = torch.zeros(()), cache.clone(), mask.clone()
        for i in range(s):
            m[:, ag[:, i] == 0] = 0.0
            with torch.no_grad():
                a_i, _, entries = Step(net)(ob[:, i], c, m)
            worst = torch.maximum(worst, (a_i - mean[:, i]).abs().max())
            c = torch.cat([c[:, :, 1:], entries.unsqueeze(2)], 2)
            m = torch.cat([m[1:], torch.ones(1, b)], 0)
        score = float(torch.tensor(halves._seen).max())
    finally:
        halves._seen = None
    worst = float(worst)
    if not (worst <= 1e-4 and score <= halves.SCORE_BOUND / 2):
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
                      opset_version=17, dynamic_axes={"step": {0: "batch"}, "cache": {3: "batch"},
                                                      "cache_mask": {1: "batch"}, "action": {0: "batch"},
                                                      "value": {0: "batch"}, "entries": {2: "batch"}},
                      dynamo=False)
    fixture = {"obs": _floats(obs), "obs_shape": list(obs.shape), "age": age.ravel().tolist(),
               "action": _floats(mean.numpy()), "action_shape": list(mean.shape), "value": _floats(value.numpy())}
    (out / "step_fixture.json").write_text(json.dumps(fixture))
    return traj["facts"]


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
    ck = load_checkpoint(checkpoint)
    net, algo = network(ck, checkpoint), ck["args"]["algo"]
    if algo in ("maddpg", "mardpg"):
        return dpg.deployed(net, brake_of(ck) or unbraked).eval(), ck
    wrapper = DeployedMAPPO if algo == "mappo" else Deployed
    return wrapper(net, brake_of(ck)).eval(), ck


def network(ck: dict, path: str) -> nn.Module:
    """The network a checkpoint (read from `path`) holds, whichever algorithm trained it,
    with its weights, in eval mode. Refuses an algorithm it does not know and weights that
    are not all finite (a diverged run's)."""
    a = ck["args"]
    if a["algo"] not in ALGOS:
        raise SystemExit(f"{path}: trained by an unknown algorithm {a['algo']!r} (known: {', '.join(ALGOS)})")
    bad = non_finite(ck["net"])
    if bad:
        raise SystemExit(f"{path}: its weights hold NaN or infinite values ({', '.join(bad[:4])}); "
                         "a diverged run's checkpoint cannot be exported or flown")
    try:
        layout = sim.task_layout(a.get("task") or None)
    except ValueError as e:
        raise SystemExit(f"{path}: its --task does not parse: {e}")
    if a["algo"] in ("maddpg", "mardpg"):
        net = dpg.build(a, layout)
    elif a["algo"] == "mappo":
        net = MAPPO(layout["token_width"], layout["tokens"], a["drones"], goal=bool(a.get("goal_features")))
    else:
        net = DTPPO(layout["token_width"], layout["tokens"], layout["history"], a["width"], a["heads"], a["layers"],
                    spatial=not a["no_spatial"], temporal=a["temporal"], residual=not a["no_residual"],
                    goal=bool(a.get("goal_features")))
    # Older DTPPO checkpoints predate value normalisation: their critic is raw, i.e. (0, 1).
    try:
        got = net.load_state_dict(ck["net"], strict=False)
    except RuntimeError as e:
        raise SystemExit(f"{path}: its weights do not fit the network its arguments describe: "
                         f"{str(e).splitlines()[-1].strip()}")
    if not set(got.missing_keys) <= {"ret_mean", "ret_var"} or got.unexpected_keys:
        raise SystemExit(f"{path}: its weights do not fit the network its arguments describe (lacks "
                         f"{got.missing_keys[:4]}, holds {got.unexpected_keys[:4]} it has no place for)")
    return net.eval()


def brake_of(ck: dict) -> Optional[Brake]:
    """The braking layer a checkpoint was trained with, or None."""
    a = ck["args"]
    return braking.of_args(sim.task_layout(a["task"] or None), a)


def load(checkpoint: str) -> tuple[nn.Module, dict]:
    """A checkpoint's network, in eval mode, and the checkpoint (on CPU, wherever it was
    trained)."""
    ck = load_checkpoint(checkpoint)
    return network(ck, checkpoint), ck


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
    # Every input is read and checked before anything is written: a refused export leaves
    # no folder of some files and not others.
    if a.batch < 2 or a.batch % 2:
        raise SystemExit(f"--batch {a.batch}: must be even and at least 2 (two environments of batch / 2 drones)")
    if out.exists() and not out.is_dir():
        raise SystemExit(f"{out}: exists and is not a folder")
    model, ck = deployed(checkpoint)
    progress = inputs_progress(a.progress, checkpoint, ck)
    ev = inputs_eval(a.eval_json, out)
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
        scores = [largest_score(model.net, obs, mask), largest_score(model.net, more, more_mask)]
        score = float(torch.tensor(scores).max())  # not max(): a NaN must come out as one
        if not score <= halves.SCORE_BOUND / 2:  # a NaN score fails too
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
    write_card(out, ck, layout, obs.shape, progress, ev, code_parts=step_terms(model.net) if split else None, largest_score=score, step=facts)
    print(f"exported {checkpoint} -> {out}")


def inputs_progress(given: str, checkpoint: str, ck: dict) -> Optional[Path]:
    """The progress.csv the card's [curve] reads (--progress, else the run's beside the
    checkpoint where there is one), checked to give a curve."""
    progress = Path(given) if given else Path(checkpoint).with_name("progress.csv")
    if not given and not progress.exists():
        return None
    if not progress.is_file():
        raise SystemExit(f"--progress {progress}: not a file")
    try:
        curve_summary(progress, ck["global_step"])
    except (OSError, UnicodeDecodeError, KeyError, ValueError, TypeError) as e:
        raise SystemExit(f"--progress {progress}: not a run's progress.csv ({type(e).__name__}: {e})")
    return progress


def inputs_eval(given: str, out: Path) -> Optional[dict]:
    """The evaluation JSON (--eval) the card's [evaluation] holds, checked to give one."""
    if not given:
        return None
    path = Path(given)
    if not path.is_file():
        raise SystemExit(f"--eval {given}: not a file")
    try:
        ev = json.loads(path.read_text())
        if not isinstance(ev, dict):
            raise TypeError(f"a JSON {type(ev).__name__}, not an object")
        evaluation_lines(ev, str(out))
    except (OSError, UnicodeDecodeError, KeyError, ValueError, TypeError, AttributeError) as e:
        raise SystemExit(f"--eval {given}: not an evaluation JSON ({type(e).__name__}: {e})")
    return ev


def _floats(a: np.ndarray) -> list:
    """float32 values as the shortest decimals that read back as the same float32 (the JSON
    is a third of the size of full double digits)."""
    return [float(np.format_float_positional(v, unique=True)) for v in np.asarray(a, np.float32).ravel()]


if __name__ == "__main__":
    main()
