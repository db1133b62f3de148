"""Train DTPPO (or MAPPO, or an ablation) on the swarmpilot simulator.

    python -m tools.trainer.train --scenes forest urban --densities 25 50 --total-steps 2000000

Reads top to bottom like CleanRL's PPO: arguments, environment, network, rollout, GAE, PPO
epochs, logging, checkpoints. Two things differ from a plain PPO, both for speed on CPUs:

- Each step's spatial encoding is computed once per step. With `--temporal causal` (the
  default) the temporal transformer reads each agent's prefix + rollout as one sequence
  (banded to L per layer, episodes masked), and the rollout acts one step at a time from
  per-layer caches of keys and values. With `--temporal window` (the paper's reading) the
  codes are shared by the L = 20 windows that contain them: rollouts keep a ring of codes
  per agent, and PPO minibatches are sets of whole agent trajectories, encoded once per
  minibatch and cut into windows by indexing.
- Observation normalisation statistics are frozen within an iteration (updated after it),
  so the policy that acted and the policy being updated see the same inputs.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shlex
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch
from torch import nn

import swarmpilot_sitl as sim

from . import brake as braking
from .distributed import Ranks
from .networks import DTPPO, MAPPO, PRED_SLICE, gaussian_entropy, gaussian_logprob, temporal_kind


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
    proximity_penalty: float = 0.0
    """cost per step, rising linearly from 0 at --proximity-range to this at 0 m, of the
    nearest range-ray reading after the step: a dense warning before the contact it prices
    (trainer-side shaping like --contact-penalty; rays are horizontal, so it does not see
    the ceiling)"""
    proximity_range: float = 1.5
    """range-ray reading (m) below which --proximity-penalty starts to cost"""
    ttc_penalty: float = 0.0
    """cost per step, rising linearly from 0 at --ttc-horizon to this at 0 s, of the drone's
    shortest time to contact along its range rays (each ray's reading over the speed toward
    it): it prices flying fast at a surface the rays see, not passing one slowly or
    alongside (trainer-side shaping like --contact-penalty)"""
    ttc_horizon: float = 1.0
    """time to contact (s) below which --ttc-penalty starts to cost"""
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
        variant += f"-pp{self.proximity_penalty:g}" if self.proximity_penalty else ""
        variant += f"-ttc{self.ttc_penalty:g}" if self.ttc_penalty else ""
        variant += "-brake" if self.brake else ""
        variant += "-drones" if self.brake and self.brake_drones else ""
        scenes = "+".join([*self.scenes, *(Path(f).stem for f in self.scene_files)])
        dens = "+".join(f"{d:g}" for d in self.densities)
        return f"{variant}_{scenes}_{dens}_n{self.drones}_s{self.seed}"


def parse_args(argv=None, cls=None, description: str = ""):
    """Command line -> an `Args` (or another flag dataclass `cls`, e.g. offpolicy.Args):
    every field is a `--field-name` flag, bools are switches, lists take several values."""
    import argparse

    cls = cls or Args
    p = argparse.ArgumentParser(description=description or __doc__.split("\n")[0])
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if f.type in ("bool", bool):
            p.add_argument(flag, action="store_true", default=default)
        elif str(f.type).startswith("List"):
            inner = float if "float" in str(f.type) else str
            p.add_argument(flag, nargs="*", type=inner, default=default)
        else:
            p.add_argument(flag, type=type(default), default=default)
    return cls(**vars(p.parse_args(argv)))


def command_of(a: dict, script: str = "train") -> str:
    """The command line that reproduces a run's configuration (flags at their values; the
    output folder, the progress bar and where it resumed from are left out)."""
    out = []
    for k, v in a.items():
        if k in ("quiet", "resume", "run_dir") or v in ("", False, None) or (v == [] and k != "scenes"):
            continue
        flag = "--" + k.replace("_", "-")
        if v is True:
            out.append(flag)
        elif isinstance(v, list):
            out += [flag, *[f"{x:g}" if isinstance(x, float) else str(x) for x in v]]
        else:
            # Quoted for a shell: a --task override holds spaces and quotes.
            out += [flag, shlex.quote(str(v))]
    return f"python -m tools.trainer.{script} " + " ".join(out)


def stages_of(ck: dict) -> list:
    """The training stages that made a checkpoint, oldest first: each one's command and the
    agent-steps it ran from and to. A model fine-tuned with other flags than it started with
    has several. Checkpoints from before stages were recorded rebuild them by following
    their `--resume` chain while those files are still there."""
    if "stages" in ck:
        return ck["stages"]
    a = ck["args"]
    before = []
    if a.get("resume") and Path(a["resume"]).is_file():
        prev = torch.load(a["resume"], weights_only=False, map_location="cpu")
        # Only an earlier checkpoint is a stage before this one: a run resumed in place
        # names its own file, which by now holds this checkpoint.
        if prev["global_step"] < ck["global_step"]:
            before = stages_of(prev)
    script = "offpolicy" if a.get("algo") in ("maddpg", "mardpg") else "train"
    start = before[-1]["to"] if before else 0
    return [*before, {"command": command_of(a, script), "flags": stage_key(a), "from": start, "to": ck["global_step"],
                      "task_version": ck.get("task_version", 1)}]


def stage_version(stage: dict) -> int:
    """The task contract a stage trained on (stages recorded before v2 did not say: v1)."""
    return stage.get("task_version", 1)


def stage_key(a: dict) -> str:
    """What makes a stage: every flag but the total, which a resume may raise, and which
    checkpoints are kept."""
    return command_of({k: v for k, v in a.items() if k not in ("total_steps", "keep_every")})


def same_stage(stage: dict, key: str) -> bool:
    """Whether a recorded stage ran with the flags `key` (stage_key), on this contract.
    Older stages spell the window reading '--temporal transformer'."""
    flags = stage["flags"].replace("--temporal transformer", "--temporal window")
    return flags == key and stage_version(stage) == sim.TASK_VERSION


def windows(codes: torch.Tensor, length: int) -> torch.Tensor:
    """Padded-time codes [L-1+T, B, E] -> windows [T, B, L, E] (window t ends at step t)."""
    return codes.unfold(0, length, 1).permute(0, 1, 3, 2)


def step_masks(age: torch.Tensor, length: int) -> torch.Tensor:
    """Steps since episode start [T, B] -> window masks [T, B, L] (1 = step of this episode)."""
    back = torch.arange(length - 1, -1, -1, device=age.device)
    return (back.view(1, 1, -1) <= age.unsqueeze(-1)).float()


def episode_stats(records: list) -> tuple:
    """Drone-episode records (env.episodes()) -> (mean return, success rate, collision rate),
    nan while there are none."""
    if not records:
        return float("nan"), float("nan"), float("nan")
    ret = float(np.mean([e["episode_return"] for e in records]))
    succ = float(np.mean([e["outcome"] == "reached" for e in records]))
    coll = float(np.mean([(e["collisions_obstacle"] + e["collisions_drone"]) > 0 for e in records]))
    return ret, succ, coll


def main(argv=None) -> dict:
    args = parse_args(argv)
    try:
        args.temporal = temporal_kind(args.temporal)
    except ValueError as e:
        raise SystemExit(f"--{e}")
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    # Under torchrun every rank is one of `ranks.world` (distributed.py); alone, the only one.
    ranks = Ranks()
    torch.manual_seed(args.seed)
    np.random.seed(args.seed + 7919 * ranks.rank)
    run = Path(args.run_dir) / args.run_name()
    if ranks.main:
        run.mkdir(parents=True, exist_ok=True)
        config = {**dataclasses.asdict(args), "command": " ".join(sys.argv), "ranks": ranks.world}
        (run / "config.json").write_text(json.dumps(config, indent=2))

    # --- environment (each rank its own episodes) -----------------------------------------
    env = sim.VecEnv(args.scenes, args.densities, num_envs=args.num_envs, drones=args.drones,
                     seed=args.seed + 7919 * ranks.rank, task=args.task or None, arena=args.arena,
                     scene_files=args.scene_files)
    layout = env.layout()
    assert layout["task_version"] == sim.TASK_VERSION, "bindings and contract disagree"
    A, (TOK, D), L, T = env.num_agents, env.obs_shape, layout["history"], args.rollout
    # The environment flies the braked action; PPO's ratios are of the policy's own sample
    # (the layer is a fixed function of it and the observation, part of the environment as
    # far as the gradient is concerned).
    if args.brake_drones and not args.brake:
        raise SystemExit("--brake-drones: only with --brake")
    brake = braking.of_args(layout, dataclasses.asdict(args)) or braking.unbraked

    # --- network -----------------------------------------------------------------------
    if args.algo == "dtppo":
        net = DTPPO(D, TOK, L, args.width, args.heads, args.layers, spatial=not args.no_spatial,
                    temporal=args.temporal, residual=not args.no_residual, goal=args.goal_features)
    elif args.algo == "mappo":
        net = MAPPO(D, TOK, args.drones, goal=args.goal_features)
    else:
        raise SystemExit(f"--algo: unknown algorithm {args.algo!r} (dtppo or mappo)")
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, eps=1e-5)
    start_iter, global_step = 0, 0
    stages: list = []  # the stages before this run's (see stages_of)
    if args.resume:
        ck = torch.load(args.resume, weights_only=False)
        was = temporal_kind(ck["args"].get("temporal", "window"))
        if args.algo == "dtppo" and was != args.temporal:
            # The two transformers share no temporal weights (positions are absolute in one,
            # relative in the other): a resume would silently start the temporal half afresh.
            raise SystemExit(f"--resume {args.resume}: trained with --temporal {was}, not {args.temporal}; "
                             f"a {args.temporal} run cannot resume it (start afresh or pass --temporal {was})")
        # Checkpoints from before DTPPO normalised its values lack the return statistics;
        # they start at (0, 1), which is what that critic was trained against.
        if ck["args"].get("goal_features") and not args.goal_features:
            raise SystemExit(f"--resume {args.resume}: trained with --goal-features; pass it again")
        widen = args.goal_features and not ck["args"].get("goal_features")
        if widen and args.algo != "dtppo":
            raise SystemExit(f"--resume {args.resume}: only a DTPPO checkpoint can be widened for --goal-features")
        state = net.widen_for_goal(ck["net"]) if widen else ck["net"]
        missing = net.load_state_dict(state, strict=False).missing_keys
        assert set(missing) <= {"ret_mean", "ret_var"}, f"checkpoint lacks {missing}"
        # Adam's moments are per parameter shape: a widened network starts them afresh.
        if not widen:
            opt.load_state_dict(ck["opt"])
        # Adam's state carries the old run's learning rate; this run's --lr wins (a fine-tune
        # usually wants a smaller one than the stage it resumes).
        for group in opt.param_groups:
            group["lr"] = args.lr
        if args.reset_std:
            with torch.no_grad():
                net.log_std.fill_(math.log(args.reset_std))
        start_iter, global_step = ck["iteration"], ck["global_step"]
        stages = stages_of(ck)
    ranks.broadcast(net)
    command, key, first_step = command_of(dataclasses.asdict(args)), stage_key(dataclasses.asdict(args)), global_step

    # --- storage (a prefix of P steps carries the history across iterations) ------------
    # A window reads L-1 steps back. The causal model's K layers, each banded to L, read
    # K(L-1) back: with that prefix, training recomputes exactly what the rollout's cached
    # steps computed.
    causal = args.algo == "dtppo" and args.temporal == "causal"
    P = net.causal.reach() if causal else L - 1
    obs_buf = torch.zeros(P + T, A, TOK, D)
    age_buf = torch.zeros(P + T, A, dtype=torch.long)
    actions = torch.zeros(T, A, 3)
    logprobs, rewards, values = torch.zeros(T, A), torch.zeros(T, A), torch.zeros(T, A)
    ends, actives, truncs = torch.zeros(T, A), torch.zeros(T, A), torch.zeros(T, A)
    obs = torch.from_numpy(env.reset().copy())
    age = torch.zeros(A, dtype=torch.long)
    obs_buf[P - 1] = obs  # so the prefix is well defined
    age_buf[:P] = -L  # prefix steps belong to no episode
    code_ring: Optional[torch.Tensor] = None

    writer, log, csvw, ddp = None, None, None, None
    if ranks.main:
        try:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(run))
        except ImportError:
            pass
        log = open(run / "progress.csv", "a", newline="")
        csvw = csv.writer(log)
        if log.tell() == 0:
            csvw.writerow(["iteration", "global_step", "episodic_return", "success_rate", "collision_rate",
                           "policy_loss", "value_loss", "predictor_loss", "entropy", "approx_kl", "sps", "update_sps"])
        if ranks.world > 1:
            # How far apart the ranks' weights were after each update (0: identical).
            spread_log = open(run / "ranks.csv", "a", newline="", buffering=1)
            ddp = csv.writer(spread_log)
            if spread_log.tell() == 0:
                ddp.writerow(["iteration", "global_step", "ranks", "weight_spread"])
    # One iteration collects A * T agent-steps on every rank.
    iterations = max(1, args.total_steps // (A * T * ranks.world))
    bar = None
    if not args.quiet and ranks.main:
        try:
            from tqdm import tqdm

            bar = tqdm(total=iterations, initial=start_iter, desc=run.name, dynamic_ncols=True)
        except ImportError:
            pass
    recent: list = []
    stats = {}
    t_start = time.time()

    shaping = (args.contact_penalty, args.proximity_penalty, args.proximity_range, args.ttc_penalty, args.ttc_horizon)
    for it in range(start_iter, iterations):
        t_iter = time.time()
        # --- rollout -------------------------------------------------------------------
        obs_buf[:P] = obs_buf[T:].clone()
        age_buf[:P] = age_buf[T:].clone()
        with torch.no_grad():
            if causal:
                # Per-layer caches of the prefix's last L-1 steps, with this iteration's
                # weights and statistics; then one step per tick, as a runtime acts.
                codes = net.encode_step(obs_buf[:P].reshape(-1, TOK, D)).reshape(P, A, -1)
                cache = net.causal(codes.transpose(0, 1), age_buf[:P].T)[1]
                for t in range(T):
                    obs_buf[P + t], age_buf[P + t] = obs, age
                    h, cache = net.causal.step(net.encode_step(obs), cache, age)
                    mean, value, _ = net.readout(h, obs[:, 0])
                    value = value * net.ret_var.sqrt() + net.ret_mean
                    a = mean + torch.randn_like(mean) * net.log_std.exp()
                    actions[t], logprobs[t], values[t] = a, gaussian_logprob(mean, net.log_std, a), value
                    obs, age = env_step(env, brake(a, obs), t, rewards, ends, actives, truncs, age, *shaping)
            elif args.algo == "dtppo":
                if code_ring is None:
                    # Codes of the L-1 prefix steps, behind one slot that the first push drops.
                    prefix = torch.stack([net.encode_step(obs_buf[i]) for i in range(L - 1)], 1)
                    code_ring = torch.cat([torch.zeros_like(prefix[:, :1]), prefix], 1)
                for t in range(T):
                    obs_buf[P + t], age_buf[P + t] = obs, age
                    code_ring = torch.cat([code_ring[:, 1:], net.encode_step(obs).unsqueeze(1)], 1)
                    mask = step_masks(age.unsqueeze(0), L)[0]
                    mean, value, _ = net.heads(code_ring, mask, obs[:, 0])
                    value = value * net.ret_var.sqrt() + net.ret_mean
                    a = (mean + torch.randn_like(mean) * net.log_std.exp())
                    actions[t], logprobs[t], values[t] = a, gaussian_logprob(mean, net.log_std, a), value
                    obs, age = env_step(env, brake(a, obs), t, rewards, ends, actives, truncs, age, *shaping)
            else:
                for t in range(T):
                    obs_buf[P + t], age_buf[P + t] = obs, age
                    mean = net.act_mean(obs)
                    a = mean + torch.randn_like(mean) * net.log_std.exp()
                    v = net.value(obs) * net.ret_var.sqrt() + net.ret_mean
                    actions[t], logprobs[t], values[t] = a, gaussian_logprob(mean, net.log_std, a), v
                    obs, age = env_step(env, brake(a, obs), t, rewards, ends, actives, truncs, age, *shaping)
        env_sps = A * T / (time.time() - t_iter)
        global_step += A * T * ranks.world
        for e in env.episodes():
            recent.append(e)
        recent = recent[-400:]

        # --- GAE (truncated drones bootstrap from their own value: no final-step window) ----
        with torch.no_grad():
            if causal:
                h = net.causal.step(net.encode_step(obs), cache, age)[0]
                next_value = net.readout(h, obs[:, 0])[1] * net.ret_var.sqrt() + net.ret_mean
            elif args.algo == "dtppo":
                mask = step_masks(age.unsqueeze(0), L)[0]
                codes_next = torch.cat([code_ring[:, 1:], net.encode_step(obs).unsqueeze(1)], 1)
                next_value = net.heads(codes_next, mask, obs[:, 0])[1] * net.ret_var.sqrt() + net.ret_mean
            else:
                next_value = net.value(obs) * net.ret_var.sqrt() + net.ret_mean
            r = rewards + args.gamma * values * truncs
            adv = torch.zeros(T, A)
            last = torch.zeros(A)
            for t in reversed(range(T)):
                nv = next_value if t == T - 1 else values[t + 1]
                nonterminal = 1.0 - ends[t]
                delta = r[t] + args.gamma * nv * nonterminal - values[t]
                last = delta + args.gamma * args.gae_lambda * nonterminal * last
                adv[t] = last
            returns = adv + values
            act = actives > 0
            # The return statistics of every rank's flying drones (unbiased variance).
            n, s1, s2 = ranks.sum(torch.stack([act.sum().double(), returns[act].double().sum(),
                                               (returns[act].double() ** 2).sum()]))
            if n > 1:
                bm = s1 / n
                bv = (s2 - n * bm * bm) / (n - 1)
                net.ret_mean.mul_(0.99).add_(0.01 * bm.float())
                net.ret_var.mul_(0.99).add_(0.01 * bv.float())

        # --- PPO epochs over minibatches of agent trajectories ---------------------------
        t_upd = time.time()
        mb_agents = max(1, A // args.minibatches)
        for _ in range(args.epochs):
            perm = torch.randperm(A)
            for s in range(0, A, mb_agents):
                idx = perm[s: s + mb_agents]
                act = actives[:, idx]
                n_act = act.sum().clamp(min=1.0)
                if args.algo == "dtppo":
                    ob = obs_buf[:, idx]
                    codes = net.encode_step(ob.reshape(-1, TOK, D)).reshape(P + T, len(idx), -1)
                    if causal:
                        # Each agent's prefix + rollout is one sequence, episodes masked.
                        h = net.causal(codes.transpose(0, 1), age_buf[:, idx].T)[0][:, P:].transpose(0, 1)
                        mean, value, hidden = net.readout(h, ob[P:, :, 0])
                    else:
                        win = windows(codes, L).reshape(T * len(idx), L, -1)
                        mask = step_masks(age_buf[P:, idx], L).reshape(T * len(idx), L)
                        ego = ob[P:, :, 0].reshape(T * len(idx), D)
                        mean, value, hidden = net.heads(win, mask, ego)
                    mean, value = mean.reshape(T, len(idx), 3), value.reshape(T, len(idx))
                    # Dynamic predictor: next ego rel_pos/vel, within the same episode.
                    pred = net.predict_next(hidden.reshape(T * len(idx), -1), actions[:, idx].reshape(-1, 3))
                    pred = pred.view(T, len(idx), -1)
                    nxt = net.norm(torch.cat([ob[P + 1:, :, 0], obs.unsqueeze(0)[:, idx, 0]], 0))[..., PRED_SLICE]
                    same = act * (1.0 - ends[:, idx])
                    pred_loss = (((pred - nxt) ** 2).mean(-1) * same).sum() / same.sum().clamp(min=1.0)
                    v_loss_target = (returns[:, idx] - net.ret_mean) / net.ret_var.sqrt().clamp(min=1e-3)
                else:
                    ob = obs_buf[P:, idx]
                    mean = net.act_mean(ob.reshape(-1, TOK, D)).view(T, len(idx), 3)
                    # The centralised critic needs whole environments: evaluate all, pick ours.
                    value = net.value(obs_buf[P:].reshape(-1, TOK, D)).view(T, A)[:, idx]
                    v_loss_target = (returns[:, idx] - net.ret_mean) / net.ret_var.sqrt().clamp(min=1e-3)
                    pred_loss = torch.zeros(())
                newlogp = gaussian_logprob(mean, net.log_std, actions[:, idx])
                ratio = (newlogp - logprobs[:, idx]).exp()
                a_mb = adv[:, idx]
                a_mb = (a_mb - a_mb[act > 0].mean()) / (a_mb[act > 0].std() + 1e-8) if (act > 0).sum() > 1 else a_mb
                pg = torch.max(-a_mb * ratio, -a_mb * ratio.clamp(1 - args.clip, 1 + args.clip))
                pg_loss = (pg * act).sum() / n_act
                v_loss = (((value - v_loss_target) ** 2) * act).sum() / n_act * 0.5
                ent = gaussian_entropy(net.log_std)
                loss = args.actor_coef * pg_loss + args.critic_coef * v_loss + args.predictor_coef * pred_loss - args.entropy_coef * ent
                opt.zero_grad()
                loss.backward()
                ranks.average_gradients(net)
                nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
                opt.step()
                with torch.no_grad():
                    approx_kl = (((ratio - 1) - (newlogp - logprobs[:, idx])) * act).sum() / n_act
        update_sps = A * T * args.epochs / (time.time() - t_upd)
        # Normalisation statistics move only between iterations.
        valid = obs_buf[P:].reshape(-1, D)
        net.norm.update(valid[valid[:, 0] > 0.5], ranks.sum)
        code_ring = None  # re-encode the history with the new weights next iteration

        # --- logging (rank 0: its own drones' episodes) ------------------------------------
        spread = ranks.spread(net)
        if not ranks.main:
            continue
        if ddp:
            ddp.writerow([it + 1, global_step, ranks.world, spread])
        ret, succ, coll = episode_stats(recent)
        stats = {"charts/episodic_return": ret, "charts/success_rate": succ, "charts/collision_rate": coll,
                 "losses/policy_loss": pg_loss.item(), "losses/value_loss": v_loss.item(),
                 "losses/predictor_loss": float(pred_loss.detach()), "losses/entropy": ent.item(),
                 "losses/approx_kl": approx_kl.item(), "charts/SPS": env_sps, "charts/update_SPS": update_sps}
        if writer:
            for k, v in stats.items():
                writer.add_scalar(k, v, global_step)
        csvw.writerow([it + 1, global_step, ret, succ, coll, pg_loss.item(), v_loss.item(), float(pred_loss.detach()),
                       ent.item(), approx_kl.item(), env_sps, update_sps])
        log.flush()
        if bar:
            bar.set_postfix(sps=f"{A * T / (time.time() - t_iter):.0f}", ret=f"{ret:.1f}", succ=f"{succ:.2f}")
            bar.update(1)
        if (it + 1) % args.checkpoint_every == 0 or it + 1 == iterations:
            # Resuming with the same flags on the same task contract continues the last stage;
            # other flags, or a newer contract, start one.
            if stages and same_stage(stages[-1], key):
                done = [*stages[:-1], {**stages[-1], "command": command, "to": global_step}]
            else:
                done = [*stages, {"command": command, "flags": key, "from": first_step, "to": global_step,
                                  "task_version": sim.TASK_VERSION}]
            torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "iteration": it + 1,
                        "global_step": global_step, "args": dataclasses.asdict(args), "stages": done},
                       run / "checkpoint.pt")
            if args.keep_every and (it + 1) % (args.checkpoint_every * args.keep_every) == 0:
                shutil.copyfile(run / "checkpoint.pt", run / f"ck-{global_step}.pt")
    if bar:
        bar.close()
    if log:
        log.close()
    if writer:
        writer.close()
    ranks.close()
    stats["wall_s"] = time.time() - t_start
    stats["run_dir"] = str(run)
    return stats


_LAYOUT = sim.task_layout()
COLLISION_TERM = _LAYOUT["reward_terms"].index("collision")
_RANGES = next(f for f in _LAYOUT["fields"] if f["name"] == "ranges")
RANGES = slice(_RANGES["offset"], _RANGES["offset"] + _RANGES["len"])
_VEL = next(f for f in _LAYOUT["fields"] if f["name"] == "vel")["offset"]
# Ray k points k * 360 / K degrees clockwise from north: (north, east) components in NED.
_RAY_ANGLES = np.arange(_RANGES["len"]) * 2 * np.pi / _RANGES["len"]
_RAY_DIRS = np.stack([np.cos(_RAY_ANGLES), np.sin(_RAY_ANGLES)], 1)


def proximity(obs, reach):
    """Per agent, how far inside `reach` metres its nearest range ray reads, in [0, 1]:
    0 at `reach` or beyond, 1 at 0 m (the ego token's rays; obs is [agents, tokens, D])."""
    nearest = obs[:, 0, RANGES].min(axis=1)
    return np.clip((reach - nearest) / reach, 0.0, 1.0)


def time_to_contact(obs, horizon):
    """Per agent, how far inside `horizon` seconds its shortest time to contact along a range
    ray is, in [0, 1]: each ray's reading over the ego's horizontal speed toward it (rays
    it moves away from or alongside never come due)."""
    closing = obs[:, 0, _VEL:_VEL + 2] @ _RAY_DIRS.T  # [agents, rays], m/s toward each ray's end
    ttc = np.where(closing > 1e-6, obs[:, 0, RANGES] / np.maximum(closing, 1e-6), np.inf)
    return np.clip((horizon - ttc.min(axis=1)) / horizon, 0.0, 1.0)


def env_step(env, a, t, rewards, ends, actives, truncs, age, contact_penalty=0.0, proximity_penalty=0.0,
             proximity_range=1.5, ttc_penalty=0.0, ttc_horizon=1.0):
    """One environment step; fills the rollout rows for step `t`, returns (obs, age).

    `contact_penalty` adds that much cost per new contact to the reward PPO optimises. The
    contract's collision term is -1 per contact, a price a policy happily pays to save a
    detour (its drones brush obstacles in almost every episode); this raises the price
    without changing what the policy observes. `proximity_penalty` charges each flying drone
    for how close its nearest range ray reads after the step, so the warning comes while
    there is still room to turn, not only at the contact; `ttc_penalty` charges it for how
    soon, at its speed, it would reach a surface a ray sees."""
    obs, rew, terms, term, trunc, active, done = env.step(a.clamp(-1, 1).numpy().astype(np.float32))
    drones = env.drones
    env_end = np.repeat(done, drones)
    rew = rew + contact_penalty * terms[:, COLLISION_TERM] if contact_penalty else rew.copy()
    if proximity_penalty or ttc_penalty:
        # Where an episode ended, `obs` is already the next one's start: judge the last.
        after = np.where(env_end[:, None, None], env.final_obs, obs) if env_end.any() else obs
        if proximity_penalty:
            rew -= proximity_penalty * proximity(after, proximity_range) * active
        if ttc_penalty:
            rew -= ttc_penalty * time_to_contact(after, ttc_horizon) * active
    rewards[t] = torch.from_numpy(rew)
    actives[t] = torch.from_numpy(active.astype(np.float32))
    # The trajectory ends at a goal or crash, and wherever the environment reset.
    ends[t] = torch.from_numpy((term | env_end).astype(np.float32))
    truncs[t] = torch.from_numpy((trunc & ~term).astype(np.float32))
    new_age = torch.where(torch.from_numpy(env_end), torch.zeros_like(age), age + 1)
    return torch.from_numpy(obs.copy()), new_age


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
