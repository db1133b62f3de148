"""DTPPO's split halves as written for a runtime: the per-step encoder and the per-window
heads that `export` writes as encoder.onnx and heads.onnx. They compute the network's
numbers (tests check) in forms chosen for tract's per-node costs (docs/benchmarks.md,
policy section): attention without Softmax, LayerNorm's affine as a matmul, every term that
depends on one step alone computed once per step by the encoder (`step_terms`).
"""
from __future__ import annotations

import math
import warnings
from typing import Optional

import numpy as np
import torch
from torch import nn

from .networks import DTPPO, FLAGS, goal_features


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
    b = _without_key_bias(b, e)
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
        # Keys lead ([S, B, Sq, .]): tract sums over a leading axis fast, over a middle one
        # slowly and with strides that send the next product down its generic path.
        kt, vt, kept = kp.transpose(0, 1), (vp * keep).transpose(0, 1), keep.transpose(0, 1)  # [S, B, .]
        pairs = torch.cat([qp.unsqueeze(0)] * s, 0) * torch.cat([kt.unsqueeze(2)] * sq, 2)  # [S, B, Sq, E]
        weights = torch.exp(_bounded(pairs @ heads)) * torch.cat([kept.unsqueeze(2)] * sq, 2)
        values = torch.cat([vt.unsqueeze(2)] * sq, 2)
        out = ((weights @ heads.T) * values).sum(0) / (weights.sum(0) @ heads.T)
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
    if net.temporal_kind == "window":
        terms.append(("qkv", 3 * w))
    if net.residual:
        terms += [("actor", net.actor[0].out_features), ("critic", net.critic[0].out_features)]
    return terms


def _code_width(net: DTPPO) -> int:
    """The spatial code's width (the temporal half's too)."""
    return net.embed.out_features if net.spatial_kind else net.flat[-1].out_features


def _without_key_bias(b: torch.Tensor, e: int) -> torch.Tensor:
    """A q/k/v bias with its key part zeroed: q . b_k is the same for every key of a query,
    and softmax is shift-invariant, so it changes no output (tract runs the key bias as a
    broadcast add where the keys are replicated)."""
    return torch.cat([b[:e], torch.zeros_like(b[e:2 * e]), b[2 * e:]])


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
        if net.temporal_kind == "window":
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
        if net.temporal_kind == "window":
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
        return mean, net.unnormalised(value)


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
        return float(torch.tensor(_seen).max())  # not max(): a NaN must come out as one
    finally:
        _seen = None


def causal_step(layer, x: torch.Tensor, keys: torch.Tensor, values: torch.Tensor, keep: torch.Tensor) -> tuple:
    """`CausalLayer.step` written for tract, the same numbers: one new step [B, E] against
    the cached keys and values [L-1, B, E] (slot-major, head-major) and keep [L, B, 1] (1 =
    a slot of this episode, the new step last) -> (output [B, E], the new step's key and
    value [B, E]). As `attend`'s one-query path: the query replicated by concatenation, the
    heads' sums as matmuls with the head indicator, exp of the bounded scores (no per-head
    matmuls of one row, which cost a runtime per batch entry and head). Unlike it, the sums
    over the L slots are reductions over the leading axis (tract's fast one: over a middle
    axis it is slow and leaves strides that send the next product down its generic path)
    and the offsets' bias a full-shape copy: tract packs a ones-matmul's operand, and the
    broadcast add costs more than the copy."""
    e, h = layer.out.out_features, layer.heads
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        hd, slots = e // h, int(keys.shape[0])
    q, k, v = layer.qkv(x).split(e, -1)
    q = q / math.sqrt(hd)
    keys, values = torch.cat([keys, k.unsqueeze(0)], 0), torch.cat([values, v.unsqueeze(0)], 0)  # [L, B, E]
    heads = (torch.arange(e).unsqueeze(1) // hd == torch.arange(h).unsqueeze(0)).to(x.dtype)  # [E, H]
    # Slot j is offset L-1-j back from the new step: the layer's bias of that offset, [L, 1, H].
    bias = layer.rel_bias.flip(-1).transpose(0, 1).unsqueeze(1)
    scores = (torch.cat([q.unsqueeze(0)] * (slots + 1), 0) * keys) @ heads  # [L, B, H]
    weights = torch.exp(_bounded(scores + bias.expand_as(scores))) * keep
    att = ((weights @ heads.T) * values).sum(0) / (weights.sum(0) @ heads.T)  # [B, E]
    y = layer_norm(layer.norm1, x + layer.out(att))
    return layer_norm(layer.norm2, y + layer.ff2(torch.relu(layer.ff1(y)))), k, v


class Step(nn.Module):
    """A causal DTPPO's step graph (step.onnx): one new step's raw tokens [B, 1+n, D], each
    layer's cached keys and values of the L-1 steps before it, cache [K, 2, L-1, B, E]
    (layer, keys then values, slot oldest first, drone; E = heads x head width, head-major,
    as the layer's in-projection lays them out; slot-major because the sums over slots are
    then over a leading axis: `causal_step`), and cache_mask [L-1, B] (1 = a slot holding a
    step of this episode) -> action [B, 3] (before a braking layer, as the split heads),
    value [B] and the new step's entries [K, 2, B, E], which the runtime appends to its
    cache, dropping the oldest slot. At an episode start the drone's mask is all zeros: that
    is the reset."""

    def __init__(self, net: DTPPO):
        super().__init__()
        assert net.temporal_kind == "causal", "a step graph is the causal model's"
        self.net = net

    def forward(self, step: torch.Tensor, cache: torch.Tensor, cache_mask: torch.Tensor):
        net = self.net
        f = features(net, step)
        if net.spatial_kind:
            pad = torch.cat([torch.zeros_like(step[:, :1, 0], dtype=torch.bool), step[:, 1:, 0] < 0.5], 1)
            x = last_query(net.spatial, net.embed(f), pad, 0)
        else:
            x = net.flat(f.flatten(1))
        keep = torch.cat([cache_mask, torch.ones_like(cache_mask[:1])], 0).unsqueeze(-1)  # [L, B, 1]
        entries = []
        for i, layer in enumerate(net.causal.layers):
            x, k, v = causal_step(layer, x, cache[i, 0], cache[i, 1], keep)
            entries.append(torch.stack([k, v], 0))
        mean, value, _ = net.readout(x, step[:, 0])
        return mean, net.unnormalised(value), torch.stack(entries, 0)
