"""The off-policy trainers' replay: whole environments in rings of rows, sampled as
transitions (MADDPG) or as per-drone sequences with burn-in (MARDPG)."""
from __future__ import annotations

from typing import Optional

import torch


class Replay:
    """Replay of whole environments: a ring of rows per environment, [M, C, N, ...]. A row is
    one step of the environment's N drones: their observation, then (once stepped) their
    actions, rewards, terminations and activity. `start` marks an episode's first row;
    `final` marks a row holding the last observation of an episode (env.final_obs, written
    when the environment resets), which takes no action. So row t + 1 is always the next
    observation of row t, and one ring serves transitions (MADDPG) and sequences (MARDPG)."""

    def __init__(self, envs: int, drones: int, rows: int, tokens: int, width: int):
        self.envs, self.drones, self.capacity = envs, drones, rows
        self.obs = torch.zeros(envs, rows, drones, tokens, width)
        self.action = torch.zeros(envs, rows, drones, 3)
        self.reward = torch.zeros(envs, rows, drones)
        self.term = torch.zeros(envs, rows, drones)
        self.active = torch.zeros(envs, rows, drones)
        self.start = torch.zeros(envs, rows)
        self.final = torch.zeros(envs, rows)
        self.written = torch.zeros(envs, dtype=torch.long)

    def push(self, obs: torch.Tensor, envs: torch.Tensor, start: torch.Tensor, final: bool = False) -> None:
        """New rows for `envs` (indices [k]): observations [k, N, 1+n, D], start flags [k]."""
        pos = self.written[envs] % self.capacity
        self.obs[envs, pos] = obs
        for buf in (self.action, self.reward, self.term, self.active):
            buf[envs, pos] = 0.0
        self.start[envs, pos] = start.float()
        self.final[envs, pos] = float(final)
        self.written[envs] += 1

    def record(self, action: torch.Tensor, reward: torch.Tensor, term: torch.Tensor, active: torch.Tensor) -> None:
        """What happened at every environment's newest row: [M, N, 3] actions, [M, N] rest."""
        envs = torch.arange(self.envs)
        pos = (self.written - 1) % self.capacity
        self.action[envs, pos], self.reward[envs, pos] = action, reward
        self.term[envs, pos], self.active[envs, pos] = term.float(), active.float()

    def agent_steps(self) -> int:
        """Agent-steps held (rows that have been stepped, times drones)."""
        return int(((self.written.clamp(max=self.capacity) - 1).clamp(min=0)).sum()) * self.drones

    def sample(self, n: int, length: int) -> Optional[dict]:
        """`n` windows of `length` consecutive rows, uniform over the windows that fit in the
        environments' rings (never across a ring's write position; the newest row, not yet
        stepped, can only end a window as someone's next observation). Returns tensors
        [n, length, N, ...] (`start`, `final`: [n, length]) or None if no window fits yet."""
        count = self.written.clamp(max=self.capacity)
        fits = (count - length + 1).clamp(min=0)
        if int(fits.sum()) == 0:
            return None
        env = torch.multinomial(fits.float(), n, replacement=True)
        first = self.written[env] - count[env] + (torch.rand(n) * fits[env]).long()
        rows = (first.unsqueeze(1) + torch.arange(length)) % self.capacity
        e = env.unsqueeze(1)
        return {"obs": self.obs[e, rows], "action": self.action[e, rows], "reward": self.reward[e, rows],
                "term": self.term[e, rows], "active": self.active[e, rows],
                "start": self.start[e, rows], "final": self.final[e, rows]}


def sequences(batch: dict) -> dict:
    """Env windows [n, K, N, ...] -> one sequence per drone [n N, K, ...] (MARDPG), with
    `valid` [n N, K]: 1 where the drone acted (active, not a final row) in the episode the
    window began in. The GRU runs through a window without resets, so the steps after an
    episode start inside the window are masked out, never trained on a mixed state."""
    n, k, drones = batch["reward"].shape
    out = {key: v.transpose(1, 2).reshape(n * drones, k, *v.shape[3:])
           for key, v in batch.items() if key not in ("start", "final")}
    for key in ("start", "final"):
        out[key] = batch[key].repeat_interleave(drones, 0)
    first_episode = torch.cumprod(torch.cat([torch.ones_like(out["start"][:, :1]), 1.0 - out["start"][:, 1:]], 1), 1)
    out["valid"] = out["active"] * (1.0 - out["final"]) * first_episode
    return out
