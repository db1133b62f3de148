"""Train DTPPO (or MAPPO, or an ablation) on the swarmpilot simulator.

    python -m tools.trainer.train --scenes forest urban --densities 25 50 --total-steps 2000000

Reads top to bottom like CleanRL's PPO: arguments, environment, agent, then per iteration
rollout, GAE, PPO epochs, logging, checkpoint. What differs between DTPPO and MAPPO sits
behind the agent (ppo.py); the loop names neither. Two things differ from a plain PPO, both
for speed on CPUs:

- Each step's spatial encoding is computed once per step. With `--temporal causal` (the
  default) the temporal transformer reads each agent's prefix + rollout as one sequence
  (banded to L per layer, episodes masked; with `--detach-prefix` the prefix without
  gradient), and the rollout acts one step at a time from per-layer caches of keys and
  values. With `--temporal window` (the paper's reading) the codes are shared by the L = 20
  windows that contain them: rollouts keep a ring of codes per agent, and PPO minibatches
  are sets of whole agent trajectories, encoded once per minibatch and cut into windows by
  indexing (policy.py).
- Observation normalisation statistics are frozen within an iteration (updated after it),
  so the policy that acted and the policy being updated see the same inputs.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import List

import numpy as np
import torch
from torch import nn

import swarmpilot_sitl as sim

from . import brake as braking
from .distributed import Ranks, exit_rank
from .lineage import command_of, extended, flag, stage_key, stages_of
from .networks import DTPPO, MAPPO, gaussian_entropy, gaussian_logprob, temporal_kind
from .ppo import DTPPOAgent, MAPPOAgent, Rollout
from .runs import (AT_LEAST_1, NON_NEGATIVE, POSITIVE, SEED, UNIT, Progress, check_flags, diverged, episode_stats,
                   fresh_run, iterations_of, load_checkpoint, on_device, parse_args, priced, save_checkpoint, vec_env)

# What each numeric flag may be, besides finite (runs.check_flags). A coefficient below 0
# would train against its own term; --reset-std 0 means "keep the checkpoint's", and past 1
# its noise would be wider than the action range [-1, 1] itself.
RULES = {**{k: AT_LEAST_1 for k in ("drones", "num_envs", "total_steps", "rollout", "epochs", "minibatches",
                                    "width", "heads", "layers", "checkpoint_every")},
         **{k: POSITIVE for k in ("lr", "clip", "max_grad_norm")},
         **{k: UNIT for k in ("gamma", "gae_lambda", "reset_std")},
         **{k: NON_NEGATIVE for k in ("actor_coef", "critic_coef", "predictor_coef", "entropy_coef",
                                      "contact_penalty", "threads", "keep_every")},
         "seed": SEED}


@dataclass
class Args:
    """Training configuration; every field is a command-line flag (`--field-name`)."""

    algo: str = "dtppo"
    """dtppo or mappo"""
    scenes: List[str] = field(default_factory=lambda: ["forest", "urban"])
    """scene families co-trained in every batch"""
    scene_files: List[str] = field(default_factory=list)
    """scene files (the `sitl` format) co-trained beside them: a file's own drones (as many
    as --drones), or drones placed on a map without them every episode"""
    densities: List[float] = field(default_factory=lambda: [25.0, 50.0])
    """obstacle densities (percent) co-trained in every batch"""
    drones: int = 8
    """drones per environment"""
    num_envs: int = 16
    """parallel environments (M)"""
    arena: float = 100.0
    """arena side (m)"""
    task: str = ""
    """TOML overrides of the task contract (e.g. 'max_steps = 300')"""
    total_steps: int = 2_000_000
    """agent-steps to train for"""
    rollout: int = 64
    """policy steps per environment per iteration"""
    lr: float = 5e-4
    """learning rate (paper)"""
    gamma: float = 0.99
    """discount (paper)"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip: float = 0.2
    """PPO clip (paper)"""
    epochs: int = 4
    """PPO epochs per iteration"""
    minibatches: int = 4
    """minibatches per epoch (split by agent trajectories)"""
    actor_coef: float = 1.0
    """actor loss coefficient (paper)"""
    critic_coef: float = 1.0
    """critic loss coefficient (paper)"""
    predictor_coef: float = 1e-2
    """dynamic predictor loss coefficient (paper)"""
    entropy_coef: float = 1e-2
    """entropy coefficient (paper)"""
    max_grad_norm: float = 0.5
    """gradient clipping"""
    contact_penalty: float = 0.0
    """extra cost per unit of the contract's collision term (per new contact at its default
    weight), on top of it: trainer-side shaping; the environment, its reward tables and the
    observation's last_reward stay the contract's"""
    brake: bool = False
    """fly every action through the braking layer (tools/trainer/brake.py: the daemon's
    braking rule along the range rays), in training and in the exported graph, so the policy
    learns to steer with the brake it is deployed with"""
    brake_drones: bool = False
    """with --brake: the layer also applies the daemon's separation rule toward the
    neighbour tokens (each drone takes half the allowance), which the rays do not see"""
    width: int = 150
    """embedding width (divisible by heads; the paper's 149 rounded up to 150)"""
    heads: int = 6
    """attention heads in each transformer (paper)"""
    layers: int = 3
    """layers in each transformer (paper)"""
    no_spatial: bool = False
    """ablation: an MLP over the step's tokens instead of the spatial transformer"""
    temporal: str = "causal"
    """how DTPPO reads the last L steps: 'causal' (each step attends to the L steps up to it
    in every layer, so a trajectory is one pass and acting is one step per layer from cached
    keys and values; the default since it beat the window reading on held-out episodes:
    models/dtppo/select.md), 'window' (the paper's: the temporal transformer re-reads the
    whole window at every step; 'transformer' in older runs), or 'gru' (ablation)"""
    detach_prefix: bool = False
    """causal only: PPO's updates read each agent's prefix (the steps before the rollout) as
    the rollout did, without gradient, and only the rollout's steps against its cached keys
    and values: the same numbers, the gradient stopped at the prefix (Transformer-XL's
    stop-gradient on its memory), faster updates. Off by default until runs show it learns
    as the full gradient does (docs/data/detach-prefix/)"""
    no_residual: bool = False
    """ablation: no residual link of the raw ego token into the heads"""
    goal_features: bool = False
    """append to each normalised token the direction and log-length of its rel_pos
    (networks.goal_features), so the last metres to the goal stay legible; resuming a DTPPO
    checkpoint without them widens it with zero weights (same outputs at the start)"""
    seed: int = 1
    """seed of the environments and the networks"""
    threads: int = 0
    """torch threads (0: all cores)"""
    device: str = "cpu"
    """torch device of the networks and their updates: cpu, cuda or cuda:N (under torchrun
    a bare cuda is each rank's own GPU); the simulator steps on CPU either way"""
    run_dir: str = "runs"
    """where run folders go"""
    resume: str = ""
    """checkpoint to resume from"""
    reset_std: float = 0.0
    """on resume, set the Gaussian policy's std (action units, per axis) to this: a fine-tune's
    exploration noise, when the paper's entropy bonus has grown it far past what a policy
    that is already flying needs (0: keep the checkpoint's)"""
    checkpoint_every: int = 20
    """iterations between checkpoints"""
    keep_every: int = 0
    """also keep every Nth checkpoint as ck-<agent-steps>.pt beside checkpoint.pt (0: none),
    so checkpoints can be compared on held-out episodes after the run"""
    quiet: bool = False
    """no progress bar"""

    def __post_init__(self):
        try:
            self.temporal = temporal_kind(self.temporal)
        except ValueError as e:
            raise SystemExit(f"--{e}")
        check_flags(self, RULES)
        if self.algo == "dtppo" and self.width % self.heads:
            raise SystemExit(f"--width {self.width}: must be divisible by --heads {self.heads}")

    def run_name(self) -> str:
        variant = self.algo
        if self.algo == "dtppo":
            variant += "" if not self.no_spatial else "-nospatial"
            variant += "" if temporal_kind(self.temporal) == "window" else f"-{temporal_kind(self.temporal)}"
            variant += "" if not self.no_residual else "-noresidual"
        variant += "-goal" if self.goal_features else ""
        if self.algo == "dtppo":
            variant += f"-w{self.width}l{self.layers}"
        variant += f"-cp{self.contact_penalty:g}" if self.contact_penalty else ""
        variant += "-brake" if self.brake else ""
        variant += "-drones" if self.brake and self.brake_drones else ""
        scenes = "+".join([*self.scenes, *(Path(f).stem for f in self.scene_files)])
        dens = "+".join(f"{d:g}" for d in self.densities)
        return f"{variant}_{scenes}_{dens}_n{self.drones}_s{self.seed}"


COLUMNS = ["iteration", "global_step", "episodic_return", "success_rate", "collision_rate",
           "policy_loss", "value_loss", "predictor_loss", "entropy", "approx_kl", "sps", "update_sps"]


def main(argv=None) -> dict:
    args = parse_args(argv, Args, __doc__.split("\n")[0])
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    with on_device(args.device, int(os.environ.get("LOCAL_RANK", "0"))) as device:
        return train(args, device)


def train(args: Args, device: torch.device) -> dict:
    """The run `args` describes, its networks on `device` -> its last iteration's statistics."""
    # Under torchrun every rank is one of `ranks.world` (distributed.py); alone, the only one.
    ranks = Ranks(device)
    torch.manual_seed(args.seed)
    np.random.seed((args.seed + 7919 * ranks.rank) % 2 ** 32)
    run = Path(args.run_dir) / args.run_name()
    fresh_run(run, args.resume)
    if args.reset_std and not args.resume:
        raise SystemExit("--reset-std: only with --resume (it sets a resumed policy's std)")

    # --- environment (each rank its own episodes) -----------------------------------------
    env = vec_env(args.scenes, args.densities, num_envs=args.num_envs, drones=args.drones,
                  seed=args.seed + 7919 * ranks.rank, task=args.task or None, arena=args.arena,
                  scene_files=args.scene_files)
    layout = env.layout()
    assert layout["task_version"] == sim.TASK_VERSION, "bindings and contract disagree"
    A, D, L, T = env.num_agents, env.obs_shape[1], layout["history"], args.rollout
    if args.minibatches > A:
        raise SystemExit(f"--minibatches {args.minibatches}: more than the {A} agents (--num-envs x --drones) "
                         "the minibatches are cut from")
    # The environment flies the braked action; PPO's ratios are of the policy's own sample
    # (the layer is a fixed function of it and the observation, part of the environment as
    # far as the gradient is concerned).
    if args.brake_drones and not args.brake:
        raise SystemExit("--brake-drones: only with --brake")
    brake = braking.of_args(layout, dataclasses.asdict(args)) or braking.unbraked

    # --- agent: the network, and how PPO acts with it and trains it (ppo.py) ------------
    agent = agent_of(args, layout)
    net = agent.net
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, eps=1e-5)
    # `stages`: the stages before this run's (lineage.py).
    start_iter, global_step, stages = resume(args, agent, opt) if args.resume else (0, 0, [])
    # One iteration collects A * T agent-steps on every rank.
    iterations = iterations_of(args.total_steps, A * T * ranks.world, start_iter, global_step, args.resume)
    # Only a run that starts writes into its folder: a refused one leaves it as it was.
    if ranks.main:
        run.mkdir(parents=True, exist_ok=True)
        config = {**dataclasses.asdict(args), "command": " ".join(sys.argv), "ranks": ranks.world}
        (run / "config.json").write_text(json.dumps(config, indent=2))
    ranks.broadcast(net)
    command, key, first_step = command_of(dataclasses.asdict(args)), stage_key(dataclasses.asdict(args)), global_step

    # --- storage, logs ------------------------------------------------------------------
    obs = torch.from_numpy(env.reset().copy()).to(device)
    age = torch.zeros(A, dtype=torch.long)
    ro = Rollout(agent.prefix, T, obs, L)
    progress = Progress(run, COLUMNS, iterations, start_iter, args.quiet) if ranks.main else None
    spreads = spread_log(run, ranks) if ranks.main else None
    recent: list = []
    stats = {}
    t_start = time.time()

    for it in range(start_iter, iterations):
        t_iter = time.time()
        ro.carry()
        with torch.no_grad():
            obs, age = rollout(agent, env, ro, obs, age, brake, args.contact_penalty)
        env_sps = A * T / (time.time() - t_iter)
        global_step += A * T * ranks.world
        recent = (recent + env.episodes())[-400:]
        with torch.no_grad():
            adv, returns = advantages(ro, agent.value(obs, age), args.gamma, args.gae_lambda)
            track_returns(net, returns, ro.actives, ranks)
        t_upd = time.time()
        losses = update(agent, opt, ro, adv, returns, args, ranks)
        update_sps = A * T * args.epochs / (time.time() - t_upd)
        # Normalisation statistics move only between iterations.
        valid = ro.obs[ro.prefix:].reshape(-1, D)
        net.norm.update(valid[valid[:, 0] > 0.5], ranks.sum)
        # A NaN or an infinity never recovers and would be saved, exported and flown.
        bad = diverged(net, losses)
        if bad:
            raise SystemExit(f"iteration {it + 1} ({global_step} agent-steps): not finite: {bad}; stopped before "
                             f"checkpointing it (the folder's checkpoint.pt, if any, is from before)")

        # --- logging, checkpoint (rank 0: its own drones' episodes) -------------------------
        spread = ranks.spread(net)
        if not ranks.main:
            continue
        if spreads:
            spreads.writerow([it + 1, global_step, ranks.world, spread])
        ret, succ, coll = episode_stats(recent)
        stats = {"charts/episodic_return": ret, "charts/success_rate": succ, "charts/collision_rate": coll,
                 **{f"losses/{k}": v for k, v in losses.items()}, "charts/SPS": env_sps, "charts/update_SPS": update_sps}
        progress.write([it + 1, global_step, ret, succ, coll, *losses.values(), env_sps, update_sps], stats, global_step,
                       sps=f"{A * T / (time.time() - t_iter):.0f}", ret=f"{ret:.1f}", succ=f"{succ:.2f}")
        if (it + 1) % args.checkpoint_every == 0 or it + 1 == iterations:
            save(run, net, opt, it + 1, global_step, args, extended(stages, key, command, first_step, global_step))
    if progress:
        progress.close()
    ranks.close()
    stats["wall_s"] = time.time() - t_start
    stats["run_dir"] = str(run)
    return stats


def agent_of(args: Args, layout: dict):
    """The agent `--algo` names, its network built for the task contract's `layout`."""
    d, tokens, history = layout["token_width"], layout["tokens"], layout["history"]
    if args.algo == "dtppo":
        if args.detach_prefix and args.temporal != "causal":
            raise SystemExit("--detach-prefix: only with --temporal causal")
        return DTPPOAgent(DTPPO(d, tokens, history, args.width, args.heads, args.layers, spatial=not args.no_spatial,
                                temporal=args.temporal, residual=not args.no_residual, goal=args.goal_features),
                          args.detach_prefix)
    if args.algo == "mappo":
        return MAPPOAgent(MAPPO(d, tokens, args.drones, goal=args.goal_features))
    raise SystemExit(f"--algo: unknown algorithm {args.algo!r} (dtppo or mappo)")


def spread_log(run: Path, ranks: Ranks):
    """Under torchrun, ranks.csv's writer: how far apart the ranks' weights were after each
    update (0: identical); None for a single process."""
    if ranks.world == 1:
        return None
    log = open(run / "ranks.csv", "a", newline="", buffering=1)
    rows = csv.writer(log)
    if log.tell() == 0:
        rows.writerow(["iteration", "global_step", "ranks", "weight_spread"])
    return rows


def save(run: Path, net: nn.Module, opt, iteration: int, global_step: int, args: Args, stages: list) -> None:
    """checkpoint.pt, and every `keep_every`-th checkpoint also as ck-<agent-steps>.pt."""
    save_checkpoint({"net": net.state_dict(), "opt": opt.state_dict(), "iteration": iteration,
                     "global_step": global_step, "args": dataclasses.asdict(args), "stages": stages},
                    run / "checkpoint.pt")
    if args.keep_every and iteration % (args.checkpoint_every * args.keep_every) == 0:
        shutil.copyfile(run / "checkpoint.pt", run / f"ck-{global_step}.pt")


# The flags that shape each algorithm's network: a checkpoint resumes only into the same.
SHAPED_BY = {"dtppo": ("width", "heads", "layers", "no_spatial", "no_residual"), "mappo": ("drones",)}


def resume(args: Args, agent, opt) -> tuple:
    """Loads --resume into the agent's network and the optimiser -> (iterations done,
    agent-steps done, the checkpoint's stages)."""
    ck = load_checkpoint(args.resume)
    was = ck["args"]
    if was["algo"] != args.algo:
        raise SystemExit(f"--resume {args.resume}: a {was['algo']} checkpoint, not {args.algo}; pass --algo {was['algo']}")
    differ = [k for k in SHAPED_BY.get(args.algo, ()) if k in was and was[k] != getattr(args, k)]
    if differ:
        raise SystemExit(f"--resume {args.resume}: its network was trained with "
                         f"{', '.join(f'{flag(k)} {was[k]}' for k in differ)}; "
                         "pass the same (this run's differ)")
    agent.check_resume(args.resume, was, args.temporal)
    if was.get("goal_features") and not args.goal_features:
        raise SystemExit(f"--resume {args.resume}: trained with --goal-features; pass it again")
    widen = args.goal_features and not was.get("goal_features")
    state = agent.widened(ck["net"], args.resume) if widen else ck["net"]
    # Checkpoints from before DTPPO normalised its values lack the return statistics;
    # they start at (0, 1), which is what that critic was trained against.
    try:
        got = agent.net.load_state_dict(state, strict=False)
    except RuntimeError as e:
        # What is left to differ is the task contract's shapes (its neighbours, its history).
        raise SystemExit(f"--resume {args.resume}: its weights do not fit this network (trained with --task "
                         f"{was.get('task', '')!r}, this run's is {args.task!r}): "
                         f"{str(e).splitlines()[1].strip() if len(str(e).splitlines()) > 1 else e}")
    if not set(got.missing_keys) <= {"ret_mean", "ret_var"} or got.unexpected_keys:
        raise SystemExit(f"--resume {args.resume}: not this network's weights (it lacks "
                         f"{got.missing_keys[:4]}, holds {got.unexpected_keys[:4]} it has no place for)")
    # Adam's moments are per parameter shape: a widened network starts them afresh.
    if not widen:
        opt.load_state_dict(ck["opt"])
    # Adam's state carries the old run's learning rate; this run's --lr wins (a fine-tune
    # usually wants a smaller one than the stage it resumes).
    for group in opt.param_groups:
        group["lr"] = args.lr
    if args.reset_std:
        with torch.no_grad():
            agent.net.log_std.fill_(math.log(args.reset_std))
    return ck["iteration"], ck["global_step"], stages_of(ck)


def rollout(agent, env, ro: Rollout, obs: torch.Tensor, age: torch.Tensor, brake, contact_penalty: float) -> tuple:
    """The rollout's T steps from (obs, age), actions sampled around the policy's mean, into
    `ro`; returns the observation and ages after the last step."""
    net, p = agent.net, ro.prefix
    agent.start(ro.obs[:p], ro.age[:p])
    for t in range(ro.steps):
        ro.obs[p + t], ro.age[p + t] = obs, age
        mean, value = agent.act(obs, age)
        a = mean + torch.randn_like(mean) * net.log_std.exp()
        ro.actions[t], ro.logprobs[t], ro.values[t] = a, gaussian_logprob(mean, net.log_std, a), value
        obs, age = env_step(env, brake(a, obs), t, ro.rewards, ro.ends, ro.actives, ro.truncs, age, contact_penalty)
    ro.last = obs
    return obs, age


def advantages(ro: Rollout, next_value: torch.Tensor, gamma: float, lam: float) -> tuple:
    """GAE over the rollout -> (advantages, returns) [T, A]. A truncated drone bootstraps
    from its own value at the step it was cut (no final-step window is kept)."""
    steps, agents = ro.rewards.shape
    r = ro.rewards + gamma * ro.values * ro.truncs
    adv = torch.zeros(steps, agents)
    last = torch.zeros(agents)
    for t in reversed(range(steps)):
        nv = next_value if t == steps - 1 else ro.values[t + 1]
        nonterminal = 1.0 - ro.ends[t]
        delta = r[t] + gamma * nv * nonterminal - ro.values[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    return adv, adv + ro.values


def track_returns(net: nn.Module, returns: torch.Tensor, actives: torch.Tensor, ranks: Ranks) -> None:
    """Moves the critic's return statistics 1% toward those of every rank's flying drones
    (unbiased variance)."""
    act = actives > 0
    n, s1, s2 = ranks.sum(torch.stack([act.sum().double(), returns[act].double().sum(),
                                       (returns[act].double() ** 2).sum()]))
    if n > 1:
        bm = s1 / n
        bv = (s2 - n * bm * bm) / (n - 1)
        net.ret_mean.mul_(0.99).add_(0.01 * bm.float())
        net.ret_var.mul_(0.99).add_(0.01 * bv.float())


def update(agent, opt, ro: Rollout, adv: torch.Tensor, returns: torch.Tensor, args: Args, ranks: Ranks) -> dict:
    """PPO epochs over minibatches of whole agent trajectories -> the last minibatch's losses."""
    net, agents = agent.net, ro.actions.shape[1]
    for _ in range(args.epochs):
        # Exactly --minibatches of them, as even as the agent count allows.
        for idx in torch.tensor_split(torch.randperm(agents), args.minibatches):
            act = ro.actives[:, idx]
            n_act = act.sum().clamp(min=1.0)
            mean, value, aux_loss = agent.evaluate(ro, idx)
            v_target = (returns[:, idx] - net.ret_mean) / net.ret_var.sqrt().clamp(min=1e-3)
            newlogp = gaussian_logprob(mean, net.log_std, ro.actions[:, idx])
            ratio = (newlogp - ro.logprobs[:, idx]).exp()
            a_mb = adv[:, idx]
            a_mb = (a_mb - a_mb[act > 0].mean()) / (a_mb[act > 0].std() + 1e-8) if (act > 0).sum() > 1 else a_mb
            pg = torch.max(-a_mb * ratio, -a_mb * ratio.clamp(1 - args.clip, 1 + args.clip))
            pg_loss = (pg * act).sum() / n_act
            v_loss = (((value - v_target) ** 2) * act).sum() / n_act * 0.5
            ent = gaussian_entropy(net.log_std)
            loss = (args.actor_coef * pg_loss + args.critic_coef * v_loss + args.predictor_coef * aux_loss
                    - args.entropy_coef * ent)
            opt.zero_grad()
            loss.backward()
            ranks.average_gradients(net)
            nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
            opt.step()
            with torch.no_grad():
                approx_kl = (((ratio - 1) - (newlogp - ro.logprobs[:, idx])) * act).sum() / n_act
    return {"policy_loss": pg_loss.item(), "value_loss": v_loss.item(), "predictor_loss": float(aux_loss.detach()),
            "entropy": ent.item(), "approx_kl": approx_kl.item()}


def env_step(env, a, t, rewards, ends, actives, truncs, age, contact_penalty=0.0):
    """One environment step of the action (clamped to [-1, 1]); fills the rollout rows for
    step `t` (the reward priced by `contact_penalty`: runs.priced), returns (obs, age) on
    the device of `age`."""
    obs, rew, terms, term, trunc, active, done = env.step(a.clamp(-1, 1).cpu().numpy().astype(np.float32))
    env_end = np.repeat(done, env.drones)
    rewards[t] = torch.from_numpy(priced(rew, terms, contact_penalty))
    actives[t] = torch.from_numpy(active.astype(np.float32))
    # The trajectory ends at a goal or crash, and wherever the environment reset.
    ends[t] = torch.from_numpy((term | env_end).astype(np.float32))
    truncs[t] = torch.from_numpy((trunc & ~term).astype(np.float32))
    new_age = torch.where(torch.from_numpy(env_end).to(age.device), torch.zeros_like(age), age + 1)
    return torch.from_numpy(obs.copy()).to(age.device), new_age


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
    exit_rank()
