"""The off-policy baselines' networks (offpolicy.py trains them): MADDPG's and Ind-MARDPG's
deterministic actors and critics with their target copies, and their export wrappers (the
interface every exported policy has: export.py). Observations are normalised inside the
networks (networks.Normaliser), so the exported graph takes raw tokens."""
from __future__ import annotations

import copy
from typing import Optional

import torch
from torch import nn


from .brake import unbraked
from .networks import GOAL_FEATURES, Normaliser, mlp, read_tokens


class Recurrent(nn.Module):
    """Per-step encoder (linear + tanh over the step's flattened tokens) -> GRU -> MLP head
    on [state, extra] (the critic's extra input is the action)."""

    def __init__(self, inputs: int, width: int, extra: int, out: int):
        super().__init__()
        self.encode = nn.Sequential(nn.Linear(inputs, width), nn.Tanh())
        self.gru = nn.GRU(width, width, batch_first=True)
        self.head = mlp(width + extra, width, out)

    def states(self, x: torch.Tensor, h: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Training: normalised flat steps x [B, T, I] -> GRU states [B, T, H] from `h`
        (zero if None), by torch's fused GRU."""
        if x.shape[1] == 0:
            return x.new_zeros(x.shape[0], 0, self.gru.hidden_size)
        return self.gru(self.encode(x), None if h is None else h.unsqueeze(0).contiguous())[0]

    def masked_state(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Deployment: the same GRU unrolled step by step over a window x [B, L, I] with a
        step mask [B, L] (0 = not a step of this episode: the state passes unchanged), so a
        window that begins before its episode starts from zero at the episode's first step.
        Returns the last state [B, H]; exports to plain MatMul/Sigmoid/Tanh, which tract runs."""
        g, H = self.gru, self.gru.hidden_size
        w, b = g.weight_hh_l0, g.bias_hh_l0  # torch's gate order: reset, update, new
        gx = nn.functional.linear(self.encode(x), g.weight_ih_l0, g.bias_ih_l0)
        # Whole-window terms and per-gate weights once, outside the loop, and steps split off
        # as [B, 1, ...] slices: the export folds the weights into constants and needs one
        # Split per sequence instead of slicing and squeezing every step.
        xr, xz = (gx[..., :H] + b[:H]).split(1, 1), (gx[..., H: 2 * H] + b[H: 2 * H]).split(1, 1)
        xn, bn = gx[..., 2 * H:].split(1, 1), b[2 * H:]
        wr, wz, wn = w[:H].t(), w[H: 2 * H].t(), w[2 * H:].t()
        steps = mask.unsqueeze(-1).split(1, 1)
        h = xr[0] * 0.0  # [B, 1, H]; a product, not zeros(): the batch stays symbolic in ONNX
        for t in range(len(steps)):
            r, z = torch.sigmoid(xr[t] + h @ wr), torch.sigmoid(xz[t] + h @ wz)
            n = torch.tanh(xn[t] + r * (h @ wn + bn))
            h = h + steps[t] * (n + z * (h - n) - h)  # GRU step where the mask is 1
        return h[:, 0]


class MADDPG(nn.Module):
    """MADDPG: a deterministic MLP actor with parameters shared across drones, on the latest
    step's 1 + n tokens; a centralised critic per drone i on [i's tokens, i's action, the
    other drones' ego tokens and actions (ordered i+1, i+2, ... mod N)] of the same
    environment; target copies of both. Normalisation statistics are shared by all four."""

    def __init__(self, token_width: int, tokens: int, drones: int, width: int = 64, critic_width: int = 128,
                 goal: bool = False):
        super().__init__()
        self.norm, self.goal = Normaliser(token_width), goal
        feat = token_width + (GOAL_FEATURES if goal else 0)
        self.actor = mlp(tokens * feat, width, 3)
        self.critic = mlp(tokens * feat + 3 + (drones - 1) * (feat + 3), critic_width, 1)
        self.actor_target, self.critic_target = copy.deepcopy(self.actor), copy.deepcopy(self.critic)
        others = (torch.arange(drones).unsqueeze(1) + torch.arange(1, drones).unsqueeze(0)) % drones
        self.register_buffer("others", others, persistent=False)

    def act(self, obs: torch.Tensor, target: bool = False) -> torch.Tensor:
        """Raw tokens of one step [..., 1+n, D] -> deterministic action [..., 3] in [-1, 1]."""
        return torch.tanh((self.actor_target if target else self.actor)(read_tokens(self.norm, obs, self.goal).flatten(-2)))

    def act_window(self, obs: torch.Tensor, step_mask: torch.Tensor) -> torch.Tensor:
        """The deployed policy: window [B, L, 1+n, D] raw + step mask [B, L] -> action [B, 3];
        it reads the latest step only."""
        return self.act(obs[:, -1])

    def q(self, obs: torch.Tensor, own: torch.Tensor, joint: torch.Tensor, target: bool = False) -> torch.Tensor:
        """obs [B, N, 1+n, D] raw (the N drones of one environment); own [B, N, 3]: the action
        each drone is valued at; joint [B, N, 3]: where the other drones' actions come from
        -> Q [B, N]."""
        x = read_tokens(self.norm, obs, self.goal)
        o = self.others
        z = torch.cat([x.flatten(2), own, x[:, :, 0][:, o].flatten(2), joint[:, o].flatten(2)], -1)
        return (self.critic_target if target else self.critic)(z).squeeze(-1)

    def pairs(self):
        """(online, target) module pairs that soft updates move."""
        return [(self.actor, self.actor_target), (self.critic, self.critic_target)]


class MARDPG(nn.Module):
    """Ind-MARDPG: one recurrent deterministic policy shared by every drone, and an
    independent recurrent critic Q(own observation history, own action); target copies of
    both. Normalisation statistics are shared by all four."""

    def __init__(self, token_width: int, tokens: int, width: int = 64, critic_width: int = 128, goal: bool = False):
        super().__init__()
        self.norm, self.goal = Normaliser(token_width), goal
        feat = token_width + (GOAL_FEATURES if goal else 0)
        self.actor = Recurrent(tokens * feat, width, 0, 3)
        self.critic = Recurrent(tokens * feat, critic_width, 3, 1)
        self.actor_target, self.critic_target = copy.deepcopy(self.actor), copy.deepcopy(self.critic)

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw steps [..., 1+n, D] -> normalised flat steps [..., (1+n) D'] (D' = D + the goal features)."""
        return read_tokens(self.norm, obs, self.goal).flatten(-2)

    @staticmethod
    def policy(actor: Recurrent, h: torch.Tensor) -> torch.Tensor:
        return torch.tanh(actor.head(h))

    @staticmethod
    def value(critic: Recurrent, h: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return critic.head(torch.cat([h, a], -1)).squeeze(-1)

    def act_window(self, obs: torch.Tensor, step_mask: torch.Tensor) -> torch.Tensor:
        """The deployed policy: window [B, L, 1+n, D] raw + step mask [B, L] -> action [B, 3]."""
        return self.policy(self.actor, self.actor.masked_state(self.features(obs), step_mask))

    def pairs(self):
        return [(self.actor, self.actor_target), (self.critic, self.critic_target)]


class DeployedMADDPG(nn.Module):
    """Export wrapper: obs [B, L, 1+n, D], step_mask [B, L] -> action [B, 3], value [B].
    The actor reads the latest step only. The value is zeros: the centralised critic needs
    every drone of the environment and their actions, which one drone's window lacks."""

    def __init__(self, net: MADDPG, brake=unbraked):
        super().__init__()
        self.net, self.brake = net, brake

    def forward(self, obs: torch.Tensor, step_mask: torch.Tensor):
        return self.brake(self.net.act(obs[:, -1]), obs[:, -1]), step_mask[:, -1] * 0.0


class DeployedMARDPG(nn.Module):
    """Export wrapper: obs [B, L, 1+n, D], step_mask [B, L] -> action [B, 3], value [B]:
    the GRU policy over the window's real steps, and the critic's Q of that action."""

    def __init__(self, net: MARDPG, brake=unbraked):
        super().__init__()
        self.net, self.brake = net, brake

    def forward(self, obs: torch.Tensor, step_mask: torch.Tensor):
        x = self.net.features(obs)
        a = self.net.policy(self.net.actor, self.net.actor.masked_state(x, step_mask))
        # The value is of the policy's own action, the one its critic learned to judge.
        value = self.net.value(self.net.critic, self.net.critic.masked_state(x, step_mask), a)
        return self.brake(a, obs[:, -1]), value


def build(args: dict, layout: dict):
    """The network of a run's arguments (a dict, as checkpoints store them)."""
    d, tok = layout["token_width"], layout["tokens"]
    if args["algo"] == "maddpg":
        return MADDPG(d, tok, args["drones"], args["width"], args["critic_width"], bool(args.get("goal_features")))
    if args["algo"] == "mardpg":
        return MARDPG(d, tok, args["width"], args["critic_width"], bool(args.get("goal_features")))
    raise SystemExit(f"--algo: unknown algorithm {args['algo']!r} (maddpg or mardpg)")


def deployed(net, brake=unbraked) -> nn.Module:
    """The export wrapper of `net`, ending in `brake` (the layer it was trained through)."""
    return DeployedMADDPG(net, brake) if isinstance(net, MADDPG) else DeployedMARDPG(net, brake)
