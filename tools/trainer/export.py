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
import math
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch import nn

import swarmpilot_sitl as sim

from . import brake as braking
from .brake import Brake, unbraked
from .networks import DTPPO, FLAGS, MAPPO, goal_features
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


# Attention scores are clamped to this before exp (see `attend`): exact while every score lies
# within it, and exp of it stays far from float32's overflow. The export measures the largest
# score its graphs compute on recorded simulator windows (`largest_score`), writes it in the
# card and refuses past half the bound.
SCORE_BOUND = 60.0
# While `largest_score` measures: the largest |score| of each attention `attend` computed.
_seen: Optional[list] = None


def _bounded(scores: torch.Tensor) -> torch.Tensor:
    """`scores` clamped to +-SCORE_BOUND, noting their largest magnitude while measured."""
    if _seen is not None:
        _seen.append(float(scores.detach().abs().max()))
    return scores.clamp(-SCORE_BOUND, SCORE_BOUND)


def attend(mha: nn.MultiheadAttention, q: torch.Tensor, x: torch.Tensor, pad: torch.Tensor,
           qkv: Optional[tuple] = None) -> torch.Tensor:
    """`mha(q, x, x, key_padding_mask=pad)[0]` written for a runtime's per-node costs, with
    the same numbers. q [B, Sq, E], x [B, S, E], pad [B, S] (True = ignored, at least one key
    of each row kept) -> [B, Sq, E].

    - The sequence lengths are constants: PyTorch's own export computes every reshape from
      traced shapes, hundreds of small nodes a runtime pays for each tick.
    - No Softmax and no masked fill. Tract runs a softmax row by row (a few hundred ns per
      row of 5 or 20 keys, ~1000 rows a tick) and the fill as a broadcast select; here the
      weights are exp(score), a padded key's value row and its entry in an extra ones
      column are zeroed, and one matmul gives each head's weighted sum and its normaliser.
      Softmax is shift-invariant, so this is softmax as long as exp neither overflows nor
      underflows: scores are clamped to +-SCORE_BOUND, which changes nothing while they lie
      inside it (the export checks that they do: `largest_score`).
    - The 1/sqrt(head width) scale is folded into the query weights, and a self-attention
      (q is x) projects q, k and v with one matmul; `qkv`, where given, holds them ready
      (q [B, Sq, E] scaled, k and v [B, S, E]).
    The formulation was chosen by timing it in tract (docs/benchmarks.md, policy section)."""
    e, h = mha.embed_dim, mha.num_heads
    assert mha.batch_first and mha._qkv_same_embed_dim and mha.in_proj_bias is not None, "networks.encoder's attention"
    # Constants in the trace, on purpose: the lengths are the model's (1 + n tokens, L
    # steps, one query), so the tracer's warning about it says nothing here.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        hd, sq, s = e // h, int(q.shape[1]), int(x.shape[1])
    w, b = _in_proj_of(mha)
    if qkv is not None:
        qp, kp, vp = qkv
    elif q is x:
        qp, kp, vp = nn.functional.linear(x, w, b).split(e, -1)
    else:
        qp = nn.functional.linear(q, w[:e], b[:e])
        kp, vp = nn.functional.linear(x, w[e:], b[e:]).split(e, -1)
    keep = (~pad).to(x.dtype).unsqueeze(-1)  # [B, S, 1]
    # [E, H]: 1 where embedding dimension d belongs to head h (the few-query paths' head sums).
    heads = (torch.arange(e).unsqueeze(1) // hd == torch.arange(h).unsqueeze(0)).to(x.dtype)
    if sq == 1:
        # One query (the last layer's): products and matmuls with the head indicator beat
        # per-head matmuls of one row (a batched matmul costs a runtime per batch entry, and
        # here there are B * H of them). The broadcast as a copy (concatenation), sums over
        # keys as matmuls with ones: tract runs same-shape products and matmuls far faster
        # than broadcasts and reductions.
        ones = torch.ones(1, s)
        scores = (torch.cat([qp] * s, 1) * kp) @ heads  # [B, S, H]
        weights = torch.exp(_bounded(scores)) * keep
        out = (ones @ ((weights @ heads.T) * vp)) / ((ones @ weights) @ heads.T)
        return mha.out_proj(out)
    if sq * s <= 64:
        # Few queries and keys (the spatial layer's 5 x 5): every (query, key) pair's products
        # at once, replicated by concatenation (same-shape products, no broadcasts), the
        # heads' sums by the indicator matmul; cheaper than B * H matmuls of 5 x 8 x 5.
        pairs = torch.cat([qp.unsqueeze(2)] * s, 2) * torch.cat([kp.unsqueeze(1)] * sq, 1)  # [B, Sq, S, E]
        weights = torch.exp(_bounded(pairs @ heads)) * torch.cat([keep.unsqueeze(1)] * sq, 1)
        values = torch.cat([(vp * keep).unsqueeze(1)] * sq, 1)
        out = ((weights @ heads.T) * values).sum(2) / (weights.sum(2) @ heads.T)
        return mha.out_proj(out)
    qh = qp.reshape(-1, sq, h, hd).transpose(1, 2)
    kh = kp.reshape(-1, s, h, hd).permute(0, 2, 3, 1)
    # [B, H, S, hd + 1]: each head's kept value rows, then 1 for a kept key (0 for a padded).
    vk = torch.cat([(vp * keep).reshape(-1, s, h, hd), keep.unsqueeze(2).expand(-1, s, h, 1)], -1).transpose(1, 2)
    weighted = torch.exp(_bounded(qh @ kh)) @ vk
    out = weighted[..., :hd] / weighted[..., hd:]
    return mha.out_proj(out.transpose(1, 2).reshape(-1, sq, e))


def layer_norm(norm: nn.LayerNorm, x: torch.Tensor) -> torch.Tensor:
    """`norm(x)`, its scale and shift applied as a matmul with a diagonal (one node with its
    bias: tract runs the broadcast multiply and add of a LayerNorm's affine as two slow
    nodes). The same numbers."""
    y = nn.functional.layer_norm(x, norm.normalized_shape, eps=norm.eps)
    return nn.functional.linear(y, torch.eye(norm.weight.shape[0]) * norm.weight, norm.bias)


def encoder_layer(layer: nn.TransformerEncoderLayer, q: torch.Tensor, x: torch.Tensor, pad: torch.Tensor,
                  qkv: Optional[tuple] = None, affine: bool = True) -> torch.Tensor:
    """One post-norm encoder layer's output at the queries q, attending over x; `qkv`, where
    given, holds the self-attention's projections of q and x (see `attend`). Without
    `affine`, the output stops before the last LayerNorm's scale and shift."""
    h = layer_norm(layer.norm1, q + attend(layer.self_attn, q, x, pad, qkv))
    y = h + layer.linear2(layer.activation(layer.linear1(h)))
    if affine:
        return layer_norm(layer.norm2, y)
    return nn.functional.layer_norm(y, layer.norm2.normalized_shape, eps=layer.norm2.eps)


def last_query(enc: nn.TransformerEncoder, x: torch.Tensor, pad: torch.Tensor, at: int,
               first_qkv: Optional[torch.Tensor] = None) -> torch.Tensor:
    """`enc(x)[:, at]` without computing the other positions' outputs in the last layer:
    every layer but the last runs in full (later layers attend to all positions), the last
    only for the query at `at`. The same numbers as the full encoder, a fraction of its
    last layer's cost, and written with `attend` so the exported graph stays small.
    `first_qkv`, where given, is the first layer's q/k/v projection of x (the heads compute
    most of it per step: `step_terms`).

    The last full layer's final LayerNorm scale and shift are folded into the last layer's
    key and value projections (a linear map of a linear map), so they are applied to the
    one query row only, not to every position."""
    layers = list(enc.layers)
    assert all(not layer.norm_first for layer in layers) and enc.norm is None, "post-norm layers without a final norm"
    qkv = None
    if first_qkv is not None:
        q, k, v = first_qkv.split(layers[0].self_attn.embed_dim, -1)
        qkv = (q if len(layers) > 1 else q[:, at: at + 1], k, v)
    if len(layers) == 1:
        return encoder_layer(layers[0], x[:, at: at + 1], x, pad, qkv)[:, 0]
    for i, layer in enumerate(layers[:-1]):
        x, qkv = encoder_layer(layer, x, x, pad, qkv, affine=i < len(layers) - 2), None
    # x is the last full layer's output before its norm2's affine (g, c); the query row gets
    # the affine, the keys and values the folded projections W (g * x + c) + b.
    last, norm = layers[-1], layers[-2].norm2
    e = last.self_attn.embed_dim
    q = nn.functional.linear(x[:, at: at + 1], torch.eye(e) * norm.weight, norm.bias)
    w, b = _in_proj_of(last.self_attn)
    wkv = w[e:] * norm.weight
    kp, vp = nn.functional.linear(x, wkv, b[e:] + w[e:] @ norm.bias).split(e, -1)
    return encoder_layer(last, q, x, pad, (nn.functional.linear(q, w[:e], b[:e]), kp, vp))[:, 0]


def normalise(norm, x: torch.Tensor) -> torch.Tensor:
    """`norm(x)` (networks.Normaliser) as one matmul with a diagonal and a clamp: the shift
    and scale folded into the diagonal and bias, the flags given scale 1 and shift 0 (0 or 1,
    the clamp keeps them). Tract runs the original's broadcast subtract, divide and select
    as three slow nodes. The same numbers to float rounding."""
    inv = 1.0 / torch.sqrt(norm.var + 1e-6)
    scale, shift = inv.clone(), -norm.mean * inv
    scale[list(FLAGS)], shift[list(FLAGS)] = 1.0, 0.0
    return nn.functional.linear(x, torch.eye(scale.shape[0]) * scale, shift).clamp(-10.0, 10.0)


def features(net: DTPPO, x: torch.Tensor) -> torch.Tensor:
    """`net.features(x)` with `normalise`."""
    f = normalise(net.norm, x)
    return torch.cat([f, goal_features(x)], -1) if net.goal else f


def step_terms(net: DTPPO) -> list:
    """What the encoder adds to each step's code, in order, as (name, width): the temporal
    transformer's first-layer query/key/value projections of the code (q scaled; the
    positions' part and the bias are added by the heads), and the residual link's share of
    the actor's and critic's first layers (the ego token is the step's own). Each is a
    linear function of one step, so computing it once per step and keeping it with the
    code is exact; the heads would otherwise recompute it for all L steps every tick."""
    w = _code_width(net)
    terms = [("code", w)]
    if net.temporal_kind == "transformer":
        terms.append(("qkv", 3 * w))
    if net.residual:
        terms += [("actor", net.actor[0].out_features), ("critic", net.critic[0].out_features)]
    return terms


def _code_width(net: DTPPO) -> int:
    """The spatial code's width (the temporal half's too)."""
    return net.embed.out_features if net.spatial_kind else net.flat[-1].out_features


def _in_proj_of(mha: nn.MultiheadAttention) -> tuple[torch.Tensor, torch.Tensor]:
    """An attention's q/k/v in-projection (weight, bias) with the 1/sqrt(head width) scale
    folded into q."""
    e, w, b = mha.embed_dim, mha.in_proj_weight, mha.in_proj_bias
    scale = 1.0 / math.sqrt(e // mha.num_heads)
    return torch.cat([w[:e] * scale, w[e:]]), torch.cat([b[:e] * scale, b[e:]])


class Encoder(nn.Module):
    """DTPPO's per-step half: one step's raw tokens [B, 1+n, D] -> [B, code_width]: the
    spatial code, then the per-step terms of `step_terms`. A runtime that keeps each step's
    output needs this once per step, not L times."""

    def __init__(self, net: DTPPO):
        super().__init__()
        self.net = net

    def forward(self, step: torch.Tensor):
        net = self.net
        f = features(net, step)
        if net.spatial_kind:
            # As encode_step, reading only the ego slot's output.
            pad = torch.cat([torch.zeros_like(step[:, :1, 0], dtype=torch.bool), step[:, 1:, 0] < 0.5], 1)
            code = last_query(net.spatial, net.embed(f), pad, 0)
        else:
            code = net.flat(f.flatten(1))
        parts = [code]
        if net.temporal_kind == "transformer":
            parts.append(nn.functional.linear(code, _in_proj_of(net.temporal.layers[0].self_attn)[0]))
        if net.residual:
            w = code.shape[-1]
            parts += [nn.functional.linear(f[:, 0], net.actor[0].weight[:, w:]),
                      nn.functional.linear(f[:, 0], net.critic[0].weight[:, w:])]
        return torch.cat(parts, -1)


class Heads(nn.Module):
    """DTPPO's per-window half: the encoder's outputs [B, L, code_width] (oldest first) and
    step_mask [B, L] -> action [B, 3], value [B]. Masked steps' rows are ignored (any finite
    value gives the same output). A braked policy's heads end before its braking layer: the
    runtime applies it (the card's `[split] brake = "runtime"`, src/policy/brake.rs),
    because as graph nodes it costs a runtime more than the transformer does."""

    def __init__(self, net: DTPPO):
        super().__init__()
        self.net = net

    def forward(self, rows: torch.Tensor, step_mask: torch.Tensor):
        net = self.net
        at, part = 0, {}
        for name, width in step_terms(net):
            part[name], at = rows[..., at: at + width], at + width
        codes = part["code"]
        if net.temporal_kind == "transformer":
            # As net.heads, reading only the current step's output. The positions' share of
            # the first layer's projections is a constant; positions and it are added as
            # full-shape copies: a broadcast add costs tract several times more.
            w, b = _in_proj_of(net.temporal.layers[0].self_attn)
            x = codes + net.pos.expand_as(codes)
            qkv = part["qkv"] + nn.functional.linear(net.pos, w, b).expand_as(part["qkv"])
            h = last_query(net.temporal, x, step_mask < 0.5, codes.shape[1] - 1, first_qkv=qkv)
        else:
            _, h = net.gru(codes * step_mask.unsqueeze(-1))
            h = h[0]

        def mlp(m: nn.Sequential, res: str) -> torch.Tensor:
            if not net.residual:
                return m(h)
            first = nn.functional.linear(h, m[0].weight[:, : h.shape[-1]], m[0].bias) + part[res][:, -1]
            return m[1:](first)

        mean, value = torch.tanh(mlp(net.actor, "actor")), mlp(net.critic, "critic").squeeze(-1)
        return mean, value * net.ret_var.sqrt() + net.ret_mean


def largest_score(net: DTPPO, obs: np.ndarray, mask: np.ndarray) -> float:
    """The largest |attention score| the split graphs compute on windows obs [B, L, T, D]
    with their step mask (every attention of both transformers, padded keys included)."""
    global _seen
    _seen = []
    try:
        b, l, t, d = obs.shape
        with torch.no_grad():
            rows = Encoder(net)(torch.from_numpy(obs).reshape(b * l, t, d)).reshape(b, l, -1)
            Heads(net)(rows, torch.from_numpy(mask))
        return max(_seen)
    finally:
        _seen = None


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
        return offpolicy.deployed(net).eval(), ck
    if a["algo"] == "mappo":
        layout = sim.task_layout(a["task"] or None)
        net = MAPPO(layout["token_width"], layout["tokens"], a["drones"])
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
    split = isinstance(model, Deployed)
    score = None
    if split:
        # The clamp in the split graphs is exact only while scores stay inside it: measure
        # on the fixture's windows and more of the simulator's, and keep a factor 2 margin.
        more, more_mask = record_inputs(layout, 64, 12)
        score = max(largest_score(model.net, obs, mask), largest_score(model.net, more, more_mask))
        if score > SCORE_BOUND / 2:
            raise SystemExit(f"{checkpoint}: an attention score reached {score:.1f} on simulator windows, past half "
                             f"the split graphs' clamp (+-{SCORE_BOUND:g}, tools/trainer/export.py SCORE_BOUND); "
                             "they could differ from the network, so nothing was written. Raise the bound (exp "
                             "of it must stay finite in float32, below 88) and export again.")
    out.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(model, (torch.from_numpy(obs), torch.from_numpy(mask)), str(out / "model.onnx"),
                      input_names=["obs", "step_mask"], output_names=["action", "value"], opset_version=17,
                      dynamic_axes={"obs": {0: "batch"}, "step_mask": {0: "batch"}, "action": {0: "batch"}, "value": {0: "batch"}},
                      dynamo=False)
    if split:
        export_split(model, obs, mask, out)
    else:
        for f in ("encoder.onnx", "heads.onnx"):
            (out / f).unlink(missing_ok=True)
    fixture = {"obs": _floats(obs), "obs_shape": list(obs.shape), "step_mask": _floats(mask),
               "step_mask_shape": list(mask.shape), "action": _floats(action.numpy()), "action_shape": list(action.shape),
               "value": _floats(value.numpy()), "value_shape": list(value.shape)}
    (out / "fixture.json").write_text(json.dumps(fixture))
    progress = Path(a.progress) if a.progress else Path(checkpoint).with_name("progress.csv")
    write_card(out, ck, layout, obs.shape, progress if progress.exists() else None,
               json.loads(Path(a.eval_json).read_text()) if a.eval_json else None,
               code_parts=step_terms(model.net) if split else None, largest_score=score)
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
               code_parts: list | None = None, largest_score: float | None = None) -> None:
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
            f"score_bound = {SCORE_BOUND:g}",
            f"largest_score = {score:.2f}",
            'score_note = "the graphs clamp attention scores to +-score_bound before exp (exact inside it); '
            'largest_score is the largest the export measured on simulator windows, which must stay below half '
            'the bound"',
            *(['brake = "runtime"'] if brake else []),
            'note = "the same network as model.onnx in two halves: encoder maps one step [B, 1+n, D] to a row '
            f'[B, code_width] ({layout}: the spatial code, then terms of the heads that depend on one step only, '
            'computed once per step: tools/trainer/export.py step_terms); heads maps the rows [B, L, code_width] '
            'and step_mask [B, L] to action and value. A runtime that keeps each step\'s row encodes one step per '
            'tick instead of L.'
            + (' The heads end before the braking layer: with brake = \\"runtime\\" the runtime applies [brake] to '
               'their action and the current step\'s tokens (src/policy/brake.rs; model.onnx holds the layer)."'
               if brake else '"')]


def architecture(a: dict, layout: dict) -> list:
    """The card's [architecture] lines for the checkpoint's algorithm."""
    if a["algo"] == "mappo":
        return ["width = 64", 'actor = "MLP over the latest step\'s tokens (shared by all drones)"',
                'critic = "centralised: every drone\'s ego token + drone id (not exported)"']
    if a["algo"] == "maddpg":
        return [f"width = {a['width']}", f"critic_width = {a['critic_width']}",
                'actor = "deterministic MLP over the latest step\'s tokens, parameters shared by all drones"',
                'critic = "centralised Q over the drone\'s tokens and action and the other drones\' ego tokens and actions (not exported)"']
    if a["algo"] == "mardpg":
        return [f"width = {a['width']}", f"critic_width = {a['critic_width']}",
                f"burn_in = {a['burn_in']}", f"seq_len = {a['seq_len']}",
                'actor = "per-step encoder + GRU over the window\'s real steps (from a zero state) + MLP head, shared by all drones"',
                'critic = "independent: per-step encoder + GRU over the own window + MLP on [state, action]"']
    return [
        f"width = {a['width']}",
        f"heads = {a['heads']}",
        f"layers = {a['layers']}",
        f"spatial_transformer = {str(not a['no_spatial']).lower()}",
        f'temporal = "{a["temporal"]}"',
        f"residual = {str(not a['no_residual']).lower()}",
        f"goal_features = {str(bool(a.get('goal_features'))).lower()}",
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
