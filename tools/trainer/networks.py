"""Policies: DTPPO (spatial + temporal transformers, residual link, dynamic predictor), its
ablations, and the MAPPO baseline. Observation normalisation lives inside the modules so it
is exported with them."""
from __future__ import annotations

import math

import torch
from torch import nn

# Fields of the ego token the dynamic predictor forecasts: rel_pos (2..5) and vel (5..8).
PRED_SLICE = slice(2, 8)
# rel_pos and dist of a token (the task contract's layout, checked by test_goal_features).
REL_POS, DIST = slice(2, 5), 8
# Token features that are flags (valid, is_ego, arrived): the normaliser passes them unscaled.
FLAGS = (0, 1, 13)
# Features a network with goal features appends to each normalised token.
GOAL_FEATURES = 4


def goal_features(x: torch.Tensor) -> torch.Tensor:
    """Raw tokens [..., D] -> [..., 4]: the direction of rel_pos (its unit vector, shrinking
    inside 1 m) and the log of its length. Normalised by statistics over the whole arena
    (std ~21 m), a goal 2 m away is ~0.05 from one 1 m away; these keep the last metres as
    legible as the first (docs/task.md, "Arriving")."""
    rel, dist = x[..., REL_POS], x[..., DIST: DIST + 1]
    return torch.cat([rel / dist.clamp(min=1.0), (torch.log1p(dist.clamp(min=0.0)) - 2.5) / 1.5], -1)


class Normaliser(nn.Module):
    """Running mean/variance of token features, updated from valid tokens only."""

    def __init__(self, width: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(width))
        self.register_buffer("var", torch.ones(width))
        self.register_buffer("count", torch.tensor(1e-4))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """`x`: [..., width] rows to include."""
        x = x.reshape(-1, x.shape[-1])
        if x.shape[0] == 0:
            return
        m, v, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta, tot = m - self.mean, self.count + n
        self.mean += delta * n / tot
        self.var = (self.var * self.count + v * n + delta**2 * self.count * n / tot) / tot
        self.count = tot

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Flags (valid, is_ego, arrived) pass through unscaled: their statistics are degenerate.
        y = ((x - self.mean) / torch.sqrt(self.var + 1e-6)).clamp(-10.0, 10.0)
        keep = torch.zeros_like(self.mean, dtype=torch.bool)
        keep[list(FLAGS)] = True
        return torch.where(keep, x, y)


def mlp(i: int, h: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, h), nn.Tanh(), nn.Linear(h, h), nn.Tanh(), nn.Linear(h, o))


def encoder(width: int, heads: int, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(width, heads, dim_feedforward=2 * width, dropout=0.0, batch_first=True)
    # No nested tensors: they do not export to ONNX and gain nothing at these sizes.
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


class DTPPO(nn.Module):
    """Spatial transformer over the 1 + n tokens of a step, temporal transformer over the
    last L spatial encodings, residual link of the raw ego token into the heads.

    The raw token is D = 31 wide; it is projected to `width` (divisible by `heads`), which
    is how the paper's 149-wide embedding meets 6 heads here: we project to 150 at full
    width."""

    def __init__(self, token_width: int, tokens: int, history: int, width: int = 150, heads: int = 6,
                 layers: int = 3, spatial: bool = True, temporal: str = "transformer", residual: bool = True,
                 goal: bool = False):
        super().__init__()
        self.history, self.residual, self.temporal_kind, self.spatial_kind = history, residual, temporal, spatial
        self.goal = goal
        self.norm = Normaliser(token_width)
        feat = token_width + (GOAL_FEATURES if goal else 0)
        if spatial:
            self.embed = nn.Linear(feat, width)
            self.spatial = encoder(width, heads, layers)
        else:
            self.flat = mlp(tokens * feat, width, width)
        if temporal == "transformer":
            self.pos = nn.Parameter(torch.randn(history, width) * 0.02)
            self.temporal = encoder(width, heads, layers)
        else:
            self.gru = nn.GRU(width, width, batch_first=True)
        head_in = width + (feat if residual else 0)
        self.actor = mlp(head_in, width, 3)
        self.log_std = nn.Parameter(torch.full((3,), -0.5))
        self.critic = mlp(head_in, width, 1)
        self.predictor = mlp(width + 3, width, PRED_SLICE.stop - PRED_SLICE.start)
        # The critic predicts normalised returns (running statistics, as MAPPO does): raw
        # returns run to hundreds, and their loss would swamp the policy gradient in the
        # shared encoders.
        self.register_buffer("ret_mean", torch.zeros(()))
        self.register_buffer("ret_var", torch.ones(()))

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Raw tokens [..., D] -> what the network reads of each: normalised, and with goal
        features appended where it has them."""
        return torch.cat([self.norm(x), goal_features(x)], -1) if self.goal else self.norm(x)

    def encode_step(self, obs: torch.Tensor) -> torch.Tensor:
        """One step's tokens [B, T, D] (raw) -> spatial code [B, width]."""
        x = self.features(obs)
        if self.spatial_kind:
            # The ego slot is never masked: a padding step (all zeros) must still give a
            # finite code, or the softmax over no keys is NaN and poisons the window.
            pad = torch.cat([torch.zeros_like(obs[:, :1, 0], dtype=torch.bool), obs[:, 1:, 0] < 0.5], 1)
            return self.spatial(self.embed(x), src_key_padding_mask=pad)[:, 0]
        return self.flat(x.flatten(1))

    def heads(self, codes: torch.Tensor, step_mask: torch.Tensor, ego: torch.Tensor):
        """Window of codes [B, L, width] (oldest first, current last), step mask [B, L]
        (1 = real step), current raw ego token [B, D] -> (mean action, normalised value,
        hidden)."""
        if self.temporal_kind == "transformer":
            h = self.temporal(codes + self.pos, src_key_padding_mask=step_mask < 0.5)[:, -1]
        else:
            _, h = self.gru(codes * step_mask.unsqueeze(-1))
            h = h[0]
        z = torch.cat([h, self.features(ego)], -1) if self.residual else h
        return torch.tanh(self.actor(z)), self.critic(z).squeeze(-1), h

    @torch.no_grad()
    def widen_for_goal(self, state: dict) -> dict:
        """A state dict of this network without goal features, with zero weights for them
        appended: the widened network computes exactly what the old one did, and learns to
        read the new inputs from there (a fine-tune that adds them)."""
        state = dict(state)
        firsts = ["embed.weight" if self.spatial_kind else "flat.0.weight"]
        firsts += ["actor.0.weight", "critic.0.weight"] if self.residual else []
        mine = self.state_dict()
        for k in firsts:
            w, want = state[k], mine[k]
            if k == "flat.0.weight":
                # Flattened tokens: each token's block of columns gains its own.
                t = want.shape[1] // (self.norm.mean.shape[0] + GOAL_FEATURES)
                w3 = w.reshape(w.shape[0], t, -1)
                state[k] = torch.cat([w3, torch.zeros(w.shape[0], t, GOAL_FEATURES)], 2).reshape(want.shape)
            else:
                # The goal features come last: after the normalised token, and after the
                # hidden state and the ego's features in the heads.
                state[k] = torch.cat([w, torch.zeros(w.shape[0], want.shape[1] - w.shape[1])], 1)
        return state

    def predict_next(self, hidden: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Forecast of the next normalised ego rel_pos and velocity."""
        return self.predictor(torch.cat([hidden, action], -1))


class MAPPO(nn.Module):
    """MAPPO baseline: shared MLP actor on the current step's tokens, centralised critic on
    every drone's ego token in the environment (plus which drone is asking), value
    normalisation by running return statistics (as in the MAPPO paper)."""

    def __init__(self, token_width: int, tokens: int, drones: int, width: int = 64):
        super().__init__()
        self.drones = drones
        self.norm = Normaliser(token_width)
        self.actor = mlp(tokens * token_width, width, 3)
        self.log_std = nn.Parameter(torch.full((3,), -0.5))
        self.critic = mlp(drones * token_width + drones, width, 1)
        self.register_buffer("ret_mean", torch.zeros(()))
        self.register_buffer("ret_var", torch.ones(()))

    def act_mean(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.actor(self.norm(obs).flatten(1)))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """`obs` [E * N, T, D] ordered env-major -> normalised values [E * N]."""
        ego = self.norm(obs[:, 0]).reshape(-1, self.drones * obs.shape[-1])
        ego = ego.repeat_interleave(self.drones, 0)
        ids = torch.eye(self.drones, device=obs.device).repeat(obs.shape[0] // self.drones, 1)
        return self.critic(torch.cat([ego, ids], -1)).squeeze(-1)


def gaussian_logprob(mean: torch.Tensor, log_std: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    return (-((a - mean) ** 2) / (2 * torch.exp(2 * log_std)) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    return (0.5 + 0.5 * math.log(2 * math.pi) + log_std).sum()
