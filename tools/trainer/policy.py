"""DTPPO's inference loop, codes -> temporal reading -> heads, written once for the three
ways it runs:

- acting, one step per tick from each agent's `Memory` (training's rollout, evaluate.py);
- training, a whole rollout of each agent at once (`read_rollout`), which computes the
  numbers the rollout acted with (tests/test_causal.py checks it);
- a single window, as model.onnx reads one (`read_window`, export.Deployed).

The braking layer, where a policy has one, comes after the heads; the callers apply it.
"""
from __future__ import annotations

import torch

from .networks import DTPPO, step_masks


class Memory:
    """Per agent, what a step's output depends on besides the step itself: the causal
    reading's per-layer caches of the last L-1 keys and values, or the other readings' ring
    of the last L codes (the current step's last)."""

    def __init__(self, net: DTPPO, state):
        self.net, self.state = net, state

    @classmethod
    def empty(cls, net: DTPPO, agents: int) -> "Memory":
        """Before any step (zeros, which the step masks hide until real steps replace them)."""
        if net.temporal_kind == "causal":
            return cls(net, net.causal.empty_cache(agents))
        return cls(net, torch.zeros(agents, net.history, net.width))

    @classmethod
    def after(cls, net: DTPPO, obs: torch.Tensor, age: torch.Tensor) -> "Memory":
        """After the steps obs [P, A, 1+n, D] at ages [P, A] (steps since episode start,
        negative for none), with the network's current weights: a causal reading's caches
        need P = K(L-1) steps, the others' ring P = L-1."""
        if net.temporal_kind == "causal":
            p, agents = age.shape
            codes = net.encode_step(obs.reshape(p * agents, *obs.shape[2:])).reshape(p, agents, -1)
            return cls(net, net.causal(codes.transpose(0, 1), age.T)[1])
        # Step by step, behind one slot that the first step drops.
        prefix = torch.stack([net.encode_step(o) for o in obs], 1)
        return cls(net, torch.cat([torch.zeros_like(prefix[:, :1]), prefix], 1))

    def read(self, obs: torch.Tensor, age: torch.Tensor) -> tuple:
        """One step's raw tokens obs [A, 1+n, D] at ages [A] -> (mean action [A, 3], value [A]
        in return units, the memory after the step); this memory is left as it was."""
        net = self.net
        code = net.encode_step(obs)
        if net.temporal_kind == "causal":
            h, state = net.causal.step(code, self.state, age)
            mean, value, _ = net.readout(h, obs[:, 0])
        else:
            state = torch.cat([self.state[:, 1:], code.unsqueeze(1)], 1)
            mean, value, _ = net.heads(state, step_masks(age.unsqueeze(0), net.history)[0], obs[:, 0])
        return mean, net.unnormalised(value), Memory(net, state)

    def step(self, obs: torch.Tensor, age: torch.Tensor) -> tuple:
        """`read`, keeping the memory after the step: (mean action, value)."""
        mean, value, after = self.read(obs, age)
        self.state = after.state
        return mean, value


def windows(codes: torch.Tensor, length: int) -> torch.Tensor:
    """Padded-time codes [L-1+T, B, E] -> windows [T, B, L, E] (window t ends at step t)."""
    return codes.unfold(0, length, 1).permute(0, 1, 3, 2)


def read_rollout(net: DTPPO, obs: torch.Tensor, age: torch.Tensor, prefix: int, detach_prefix: bool = False) -> tuple:
    """Agents' steps obs [P + T, B, 1+n, D] at ages [P + T, B], the first P a prefix that
    `Memory.after` would take -> (mean actions [T, B, 3], normalised values [T, B], hidden
    [T B, width]) at the last T steps, each step encoded once: a causal reading takes each
    agent's steps as one sequence (banded, episodes masked; `causal_rollout`), the others
    cut windows from the codes by indexing."""
    s, b = age.shape
    t = s - prefix
    if net.temporal_kind == "causal":
        mean, value, hidden = net.readout(causal_rollout(net, obs, age, prefix, detach_prefix), obs[prefix:, :, 0])
    else:
        codes = net.encode_step(obs.reshape(s * b, *obs.shape[2:])).reshape(s, b, -1)
        length = net.history
        win = windows(codes, length).reshape(t * b, length, -1)
        mask = step_masks(age[prefix:], length).reshape(t * b, length)
        mean, value, hidden = net.heads(win, mask, obs[prefix:, :, 0].reshape(t * b, -1))
    return mean.reshape(t, b, 3), value.reshape(t, b), hidden.reshape(t * b, -1)


def causal_rollout(net: DTPPO, obs: torch.Tensor, age: torch.Tensor, prefix: int, detach_prefix: bool) -> torch.Tensor:
    """`read_rollout`'s causal temporal outputs [T, B, width] at the last T steps. With
    `detach_prefix` the prefix is read as the rollout's `Memory.after` read it, without
    gradient, and only the T steps against its caches: the same numbers, the gradient
    stopped at the prefix (Transformer-XL's stop-gradient on its memory), in about two
    thirds of the time forward and backward."""
    s, b = age.shape
    if detach_prefix:
        with torch.no_grad():
            cache = Memory.after(net, obs[:prefix], age[:prefix]).state
        t = s - prefix
        codes = net.encode_step(obs[prefix:].reshape(t * b, *obs.shape[2:])).reshape(t, b, -1)
        return net.causal.segment(codes.transpose(0, 1), cache, age[prefix - net.history + 1:].T).transpose(0, 1)
    codes = net.encode_step(obs.reshape(s * b, *obs.shape[2:])).reshape(s, b, -1)
    return net.causal.tail(codes.transpose(0, 1), age.T, prefix).transpose(0, 1)


def read_window(net: DTPPO, obs: torch.Tensor, step_mask: torch.Tensor) -> tuple:
    """A window of raw steps obs [B, L, 1+n, D] (oldest first) with its step mask [B, L] ->
    (mean action [B, 3], normalised value [B]), as if the episode began at the window's
    first real step: what model.onnx computes before its braking layer."""
    b, length, t, d = obs.shape
    codes = net.encode_step(obs.reshape(b * length, t, d)).reshape(b, length, -1)
    mean, value, _ = net.heads(codes, step_mask, obs[:, -1, 0])
    return mean, value
