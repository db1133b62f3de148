"""The two policies PPO trains (train.py), behind one interface, and the rollout they learn
from. All that differs between DTPPO and MAPPO is here:

    agent.prefix                 steps of history the rollout keeps before its own
    agent.start(obs, age)        before each rollout, from that prefix
    agent.act(obs, age)          a rollout step: mean action and value (return units)
    agent.value(obs, age)        the value after the last step (GAE's bootstrap)
    agent.evaluate(ro, idx)      a minibatch of agents' trajectories: mean actions, normalised
                                 values and the auxiliary loss (DTPPO's dynamic predictor)
    agent.check_resume(...)      refuses a checkpoint it cannot continue
    agent.widened(state, path)   a checkpoint's state with zero weights for goal features
"""
from __future__ import annotations

import torch

from .networks import DTPPO, MAPPO, PRED_SLICE, temporal_kind
from .policy import Memory, read_rollout


class Rollout:
    """One iteration's samples [T, A] (one row per step, one column per agent), and the
    observations and ages [P + T, A, ...] behind them: the first P rows are the steps before
    the rollout, which carry each agent's history across iterations. `last` is the
    observation after the last step."""

    def __init__(self, prefix: int, steps: int, first: torch.Tensor, history: int):
        agents, tokens, width = first.shape
        self.prefix, self.steps = prefix, steps
        self.obs = torch.zeros(prefix + steps, agents, tokens, width)
        self.age = torch.zeros(prefix + steps, agents, dtype=torch.long)
        # Before the first rollout the prefix holds steps of no episode, ending in the first
        # observation.
        self.age[:prefix] = -history
        if prefix:
            self.obs[prefix - 1] = first
        self.actions = torch.zeros(steps, agents, 3)
        self.logprobs, self.rewards, self.values = torch.zeros(steps, agents), torch.zeros(steps, agents), torch.zeros(steps, agents)
        self.ends, self.actives, self.truncs = torch.zeros(steps, agents), torch.zeros(steps, agents), torch.zeros(steps, agents)
        self.last = None

    def carry(self) -> None:
        """The last P steps become the next rollout's prefix."""
        p, t = self.prefix, self.steps
        self.obs[:p] = self.obs[t:].clone()
        self.age[:p] = self.age[t:].clone()


class DTPPOAgent:
    """DTPPO: acts one step at a time from each agent's memory; trains on whole trajectories,
    each step encoded once."""

    def __init__(self, net: DTPPO, detach_prefix: bool = False):
        self.net, self.memory, self.detach_prefix = net, None, detach_prefix
        # A window reads L-1 steps back. The causal reading's K layers, each banded to L,
        # read K(L-1) back: with that prefix, training recomputes exactly what the rollout's
        # cached steps computed.
        self.prefix = net.causal.reach() if net.temporal_kind == "causal" else net.history - 1

    def check_resume(self, path: str, ck_args: dict, temporal: str) -> None:
        """Refuses a checkpoint of the other temporal reading: the two share no temporal
        weights (positions are absolute in one, relative in the other), so a resume would
        silently start the temporal half afresh."""
        was = temporal_kind(ck_args.get("temporal", "window"))
        if was != temporal:
            raise SystemExit(f"--resume {path}: trained with --temporal {was}, not {temporal}; "
                             f"a {temporal} run cannot resume it (start afresh or pass --temporal {was})")

    def widened(self, state: dict, path: str) -> dict:
        return self.net.widen_for_goal(state)

    def start(self, obs: torch.Tensor, age: torch.Tensor) -> None:
        # With this iteration's weights and statistics.
        self.memory = Memory.after(self.net, obs, age)

    def act(self, obs: torch.Tensor, age: torch.Tensor) -> tuple:
        return self.memory.step(obs, age)

    def value(self, obs: torch.Tensor, age: torch.Tensor) -> torch.Tensor:
        return self.memory.read(obs, age)[1]

    def evaluate(self, ro: Rollout, idx: torch.Tensor) -> tuple:
        net, t, n = self.net, ro.steps, len(idx)
        ob = ro.obs[:, idx]
        mean, value, hidden = read_rollout(net, ob, ro.age[:, idx], ro.prefix, self.detach_prefix)
        # Dynamic predictor: next ego rel_pos/vel, within the same episode.
        pred = net.predict_next(hidden, ro.actions[:, idx].reshape(-1, 3)).view(t, n, -1)
        nxt = net.norm(torch.cat([ob[ro.prefix + 1:, :, 0], ro.last.unsqueeze(0)[:, idx, 0]], 0))[..., PRED_SLICE]
        same = ro.actives[:, idx] * (1.0 - ro.ends[:, idx])
        pred_loss = (((pred - nxt) ** 2).mean(-1) * same).sum() / same.sum().clamp(min=1.0)
        return mean, value, pred_loss


class MAPPOAgent:
    """MAPPO: the actor reads the current step, the centralised critic every drone's of the
    environment; no memory, no auxiliary loss."""

    def __init__(self, net: MAPPO):
        self.net, self.prefix = net, 0

    def check_resume(self, path: str, ck_args: dict, temporal: str) -> None:
        pass

    def widened(self, state: dict, path: str) -> dict:
        raise SystemExit(f"--resume {path}: only a DTPPO checkpoint can be widened for --goal-features")

    def start(self, obs: torch.Tensor, age: torch.Tensor) -> None:
        pass

    def act(self, obs: torch.Tensor, age: torch.Tensor) -> tuple:
        return self.net.act_mean(obs), self.value(obs, age)

    def value(self, obs: torch.Tensor, age: torch.Tensor) -> torch.Tensor:
        return self.net.unnormalised(self.net.value(obs))

    def evaluate(self, ro: Rollout, idx: torch.Tensor) -> tuple:
        p, t = ro.prefix, ro.steps
        tokens, width = ro.obs.shape[2:]
        mean = self.net.act_mean(ro.obs[p:, idx].reshape(-1, tokens, width)).view(t, len(idx), 3)
        # The centralised critic needs whole environments: evaluate all, pick ours.
        value = self.net.value(ro.obs[p:].reshape(-1, tokens, width)).view(t, -1)[:, idx]
        return mean, value, torch.zeros(())
