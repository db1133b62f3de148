"""Train the paper's off-policy baselines, MADDPG and (Ind-)MARDPG, on the swarmpilot simulator.

    python -m tools.trainer.offpolicy --algo maddpg --scenes forest urban --densities 25 50 --total-steps 2000000
    python -m tools.trainer.offpolicy --algo mardpg ...

Reads top to bottom like CleanRL's ddpg_continuous_action.py: arguments, networks, replay
buffer, then the loop: act with Gaussian exploration noise, step, store, update the critic,
every `policy_frequency` critic updates the actor and the target networks (polyak), log,
checkpoint. What differs between the two algorithms is their losses and how replay is cut
for them (`Sampling`); both act as they are deployed, from a window of the last L steps. One iteration is `rollout` steps of all environments followed by
`update_ratio` x (agent-steps collected) / `batch_size` gradient updates.

- MADDPG (Lowe et al. 2017): a deterministic MLP actor whose parameters are shared by all
  drones, on the latest step's 1 + n tokens only (their last action and last reward are
  its only memory, as for the MAPPO actor); a centralised critic Q_i(o_i, a_i, o_-i, a_-i)
  that sees drone i's tokens and action and the ego tokens and actions of the other drones
  of the same environment (ordered from i on, so one critic serves every drone).
- MARDPG ("Ind-MARDPG", recurrent DPG after Heess et al. 2015): every drone runs the same
  recurrent (GRU) deterministic policy; independent learners: the critic Q(o_<=t, a_t)
  sees only the drone's own observation history and action. Sequence replay with burn-in
  (R2D2): windows of burn_in + seq_len (+ 1 for the target) steps start from a zero state
  and run through torch's fused GRU; the burn-in steps only warm the state up (no
  gradient); steps after an episode start inside a window, and the final observation row
  of an episode, are masked out of the losses, so no state trained on spans two episodes.
  The deployed policy runs the same GRU over the task contract's L = 20 step window
  (unrolled, skipping the steps before the episode); burn_in + seq_len = L (the default)
  keeps the states it learns from within the memory the window can rebuild.

The networks are in dpg.py. Observations are normalised inside them (networks.Normaliser,
statistics frozen within an iteration), so the exported graph takes raw tokens. Export with
`python -m tools.trainer.export runs/<run>/checkpoint.pt models/<name>`: the same ONNX
interface as DTPPO (obs [B, 20, 5, 31], step_mask [B, 20] -> action [B, 3], value [B]).
The replay buffer is not checkpointed (hundreds of MB): a resumed run refills it with the
resumed policy's actions, `learning_starts` agent-steps of them, before updating again.

Defaults are CleanRL's DDPG where the paper is silent, except tau = 0.01 (the MADDPG paper),
exploration noise 0.2 and update ratio 32. A check on an open 20 m arena (1 drone, 8
environments, success over the last 400 episodes): MADDPG 0.77 after 100k agent-steps (0.54
with tau 0.005 and noise 0.1; none by 40k with ratio 8), MARDPG 0.20 after 120k and rising.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, List

import numpy as np
import torch
from torch import nn

import swarmpilot_sitl as sim

from . import brake as braking
from .brake import unbraked
from .dpg import MADDPG, MARDPG, build
from .networks import step_masks
from .replay import Replay, sequences
from .runs import (AT_LEAST_1, NON_NEGATIVE, POSITIVE, SEED, UNIT, Progress, check_flags, diverged, episode_stats,
                   fresh_run, iterations_of, load_checkpoint, on_device, parse_args, priced, save_checkpoint, vec_env)

# What each numeric flag may be, besides finite (runs.check_flags).
RULES = {**{k: AT_LEAST_1 for k in ("drones", "num_envs", "total_steps", "rollout", "buffer_size", "batch_size",
                                    "policy_frequency", "width", "critic_width", "seq_len", "checkpoint_every")},
         **{k: POSITIVE for k in ("lr", "update_ratio", "max_grad_norm")},
         **{k: NON_NEGATIVE for k in ("learning_starts", "burn_in", "exploration_noise", "contact_penalty", "threads")},
         "gamma": UNIT, "tau": (lambda v: 0 < v <= 1, "in (0, 1]"), "seed": SEED}


@dataclass
class Args:
    """Training configuration; every field is a command-line flag (`--field-name`)."""

    algo: str = "maddpg"
    """maddpg or mardpg"""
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
    rollout: int = 16
    """policy steps per environment per iteration (between update phases)"""
    buffer_size: int = 500_000
    """agent-steps kept in replay (about 620 bytes each), split evenly over the environments"""
    learning_starts: int = 10_000
    """agent-steps of uniform random actions before the first update (a resumed run
    collects as many with its policy before updating again)"""
    batch_size: int = 1024
    """agent-steps per gradient update (MADDPG: batch_size / drones joint transitions;
    MARDPG: batch_size / seq_len sequences)"""
    update_ratio: float = 32.0
    """agent-steps sampled by updates per agent-step collected (PPO's epochs play this role);
    updates dominate the wall time, lower it for speed at the cost of sample efficiency"""
    lr: float = 3e-4
    """learning rate of actor and critic (CleanRL's DDPG)"""
    gamma: float = 0.99
    """discount"""
    tau: float = 0.01
    """target networks move this share of the way to the online ones per actor update (MADDPG paper)"""
    exploration_noise: float = 0.2
    """std of the Gaussian added to the action (actions are in [-1, 1])"""
    policy_frequency: int = 2
    """critic updates per actor (and target) update"""
    max_grad_norm: float = 10.0
    """gradient clipping"""
    width: int = 64
    """hidden width of the actor (MLP, or per-step encoder + GRU)"""
    critic_width: int = 128
    """hidden width of the critic"""
    seq_len: int = 10
    """MARDPG: trained steps per replayed sequence"""
    burn_in: int = 10
    """MARDPG: steps before them that only warm up the GRU state (no gradient)"""
    contact_penalty: float = 0.0
    """extra cost per new contact, on top of the contract's (as train.py's flag)"""
    brake: bool = False
    """fly every action through the braking layer, in training and in the exported graph
    (as train.py's flag)"""
    brake_drones: bool = False
    """with --brake: the layer also applies the separation rule (as train.py's flag)"""
    goal_features: bool = False
    """append the goal features to every token (as train.py's flag)"""
    seed: int = 1
    """seed of the environments and the networks"""
    threads: int = 0
    """torch threads (0: all cores)"""
    device: str = "cpu"
    """torch device of the networks, their updates and the replay: cpu, cuda or cuda:N; the
    simulator steps on CPU either way"""
    run_dir: str = "runs"
    """where run folders go"""
    resume: str = ""
    """checkpoint to resume from"""
    checkpoint_every: int = 20
    """iterations between checkpoints"""
    quiet: bool = False
    """no progress bar"""

    def __post_init__(self):
        check_flags(self, RULES)

    def run_name(self) -> str:
        scenes = "+".join([*self.scenes, *(Path(f).stem for f in self.scene_files)])
        dens = "+".join(f"{d:g}" for d in self.densities)
        variant = f"{self.algo}-w{self.width}c{self.critic_width}"
        if self.algo == "mardpg":
            variant += f"-b{self.burn_in}s{self.seq_len}"
        variant += "-goal" if self.goal_features else ""
        variant += f"-cp{self.contact_penalty:g}" if self.contact_penalty else ""
        variant += "-brake" if self.brake else ""
        variant += "-drones" if self.brake and self.brake_drones else ""
        return f"{variant}_{scenes}_{dens}_n{self.drones}_s{self.seed}"
# --- updates -------------------------------------------------------------------------------


def maddpg_losses(net: MADDPG, b: dict, gamma: float):
    """Critic TD loss and (a closure for) the actor loss on joint transitions b[..., 0:2]."""
    obs, nxt, act = b["obs"][:, 0], b["obs"][:, 1], b["action"][:, 0]
    valid = b["active"][:, 0] * (1.0 - b["final"][:, 0]).unsqueeze(-1)
    n_valid = valid.sum().clamp(min=1.0)
    with torch.no_grad():
        a_next = net.act(nxt, target=True)
        y = b["reward"][:, 0] + gamma * (1.0 - b["term"][:, 0]) * net.q(nxt, a_next, a_next, target=True)
    q = net.q(obs, act, act)
    critic_loss = (((q - y) ** 2) * valid).sum() / n_valid

    def actor_loss():
        # Drone i's action from the policy, the others' as they were taken (MADDPG).
        return -(net.q(obs, net.act(obs), act) * valid).sum() / n_valid

    return critic_loss, actor_loss, (q.detach() * valid).sum() / n_valid


def mardpg_losses(net: MARDPG, b: dict, gamma: float, burn_in: int):
    """Critic TD loss and (a closure for) the actor loss on per-drone sequences of
    burn_in + seq_len + 1 rows (sequences()); steps burn_in .. burn_in + seq_len - 1 are
    trained, the burn-in only warms the GRU states up (no gradient), the last row is the
    target's next observation."""
    x = net.features(b["obs"])
    s = x.shape[1] - 1 - burn_in
    tr = slice(burn_in, burn_in + s)
    valid = b["valid"][:, tr]
    n_valid = valid.sum().clamp(min=1.0)

    def warm(rec):  # the state after the burn-in, without gradient
        return rec.states(x[:, :burn_in])[:, -1] if burn_in else None

    with torch.no_grad():
        h_next = net.actor_target.states(x)[:, burn_in + 1:]
        hc_next = net.critic_target.states(x)[:, burn_in + 1:]
        q_next = net.value(net.critic_target, hc_next, net.policy(net.actor_target, h_next))
        y = b["reward"][:, tr] + gamma * (1.0 - b["term"][:, tr]) * q_next
        hc0 = warm(net.critic)
    hc = net.critic.states(x[:, tr], hc0)
    q = net.value(net.critic, hc, b["action"][:, tr])
    critic_loss = (((q - y) ** 2) * valid).sum() / n_valid

    def actor_loss():
        with torch.no_grad():
            h0 = warm(net.actor)
            hc_now = net.critic.states(x[:, : burn_in + s])[:, tr]  # the updated critic's
        h = net.actor.states(x[:, tr], h0)
        return -(net.value(net.critic, hc_now, net.policy(net.actor, h)) * valid).sum() / n_valid

    return critic_loss, actor_loss, (q.detach() * valid).sum() / n_valid


@torch.no_grad()
def soft_update(online: nn.Module, target: nn.Module, tau: float) -> None:
    """target <- target + tau (online - target), for every parameter."""
    torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)


@dataclass
class Sampling:
    """How an algorithm learns from replay: windows of `rows` consecutive rows, `per_update`
    of them per gradient update, each bringing `steps` trained agent-steps, and
    `losses(net, batch)` -> (critic loss, a closure for the actor loss, mean Q)."""

    rows: int
    per_update: int
    steps: int
    losses: Callable

    @classmethod
    def of(cls, args: Args, drones: int) -> "Sampling":
        if args.algo == "maddpg":
            # Joint transitions: a row of the environment's N drones and the next.
            return cls(2, max(1, args.batch_size // drones), drones, lambda net, b: maddpg_losses(net, b, args.gamma))
        # One sequence per drone: burn-in, the trained steps, the last one's next row.
        return cls(args.burn_in + args.seq_len + 1, max(1, args.batch_size // (args.seq_len * drones)),
                   drones * args.seq_len, lambda net, b: mardpg_losses(net, sequences(b), args.gamma, args.burn_in))


# --- training ------------------------------------------------------------------------------

COLUMNS = ["iteration", "global_step", "episodic_return", "success_rate", "collision_rate",
           "actor_loss", "critic_loss", "q_value", "sps", "update_sps"]


def main(argv=None) -> dict:
    args = parse_args(argv, Args, __doc__.split("\n")[0])
    if args.algo == "mardpg" and args.burn_in + args.seq_len > 20:
        print("note: burn_in + seq_len exceeds the deployed window (L = 20)", file=sys.stderr)
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    with on_device(args.device) as device:
        return train(args, device)


def train(args: Args, device: torch.device) -> dict:
    """The run `args` describes, its networks on `device` -> its last iteration's statistics."""
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    run = Path(args.run_dir) / args.run_name()
    fresh_run(run, args.resume)

    # --- environment -------------------------------------------------------------------
    env = vec_env(args.scenes, args.densities, num_envs=args.num_envs, drones=args.drones,
                  seed=args.seed, task=args.task or None, arena=args.arena,
                  scene_files=args.scene_files)
    layout = env.layout()
    assert layout["task_version"] == sim.TASK_VERSION, "bindings and contract disagree"
    M, N, A, (TOK, D), L = args.num_envs, args.drones, env.num_agents, env.obs_shape, layout["history"]
    if args.brake_drones and not args.brake:
        raise SystemExit("--brake-drones: only with --brake")
    # The environment flies the braked action; the replay stores the policy's own (the layer
    # is a fixed function of it and the observation, part of the environment to the critic).
    brake = braking.of_args(layout, dataclasses.asdict(args)) or unbraked

    # --- networks, optimisers ---------------------------------------------------------
    net = build(dataclasses.asdict(args), layout)
    actor_opt = torch.optim.Adam(net.actor.parameters(), lr=args.lr)
    critic_opt = torch.optim.Adam(net.critic.parameters(), lr=args.lr)
    start_iter, global_step, updates = resume(args, net, actor_opt, critic_opt) if args.resume else (0, 0, 0)
    iterations = iterations_of(args.total_steps, A * args.rollout, start_iter, global_step, args.resume)
    # Only a run that starts writes into its folder: a refused one leaves it as it was.
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(json.dumps({**dataclasses.asdict(args), "command": " ".join(sys.argv)}, indent=2))

    # --- replay, the policy's window, logs -----------------------------------------------
    rb = Replay(M, N, max(4 * (args.burn_in + args.seq_len + 2), args.buffer_size // A), TOK, D)
    sampling = Sampling.of(args, N)
    obs = torch.from_numpy(env.reset().copy()).to(device)
    rb.push(obs.view(M, N, TOK, D), torch.arange(M), torch.ones(M, dtype=torch.bool))
    age = torch.zeros(A, dtype=torch.long)  # steps since episode start
    hist = obs.unsqueeze(1).repeat(1, L, 1, 1)  # [A, L, 1+n, D], masked by step_masks(age)
    progress = Progress(run, COLUMNS, iterations, start_iter, args.quiet)
    recent: list = []
    stats = {}
    t_start = time.time()

    for it in range(start_iter, iterations):
        t_iter = time.time()
        with torch.no_grad():
            obs, hist, age, seen = collect(env, rb, net, obs, hist, age, brake, args, global_step)
        global_step += A * args.rollout
        env_sps = A * args.rollout / (time.time() - t_iter)
        recent = (recent + env.episodes())[-400:]

        t_upd = time.time()
        c_losses, a_losses, q_values, sampled = [], [], [], 0
        # A resumed run's replay starts empty: it refills with the resumed policy's actions
        # first, or the first updates would fit a few thousand samples many times over.
        if rb.agent_steps() >= max(args.learning_starts, args.batch_size):
            n_updates = round(args.update_ratio * A * args.rollout / (sampling.per_update * sampling.steps))
            c_losses, a_losses, q_values, updates = learn(net, rb, sampling, actor_opt, critic_opt, updates,
                                                          n_updates, args)
            sampled = len(c_losses) * sampling.per_update * sampling.steps
        update_sps = sampled / max(time.time() - t_upd, 1e-9)
        # Normalisation statistics move only between iterations.
        valid = torch.stack(seen).reshape(-1, D)
        net.norm.update(valid[valid[:, 0] > 0.5])
        # A NaN or an infinity never recovers and would be saved, exported and flown.
        ran = {"actor_loss": a_losses, "critic_loss": c_losses, "q_value": q_values}
        bad = diverged(net, {k: float(np.mean(v)) for k, v in ran.items() if v})
        if bad:
            raise SystemExit(f"iteration {it + 1} ({global_step} agent-steps): not finite: {bad}; stopped before "
                             f"checkpointing it (the folder's checkpoint.pt, if any, is from before)")

        # --- logging, checkpoint -------------------------------------------------------------
        ret, succ, coll = episode_stats(recent)
        mean = lambda v: float(np.mean(v)) if v else float("nan")  # noqa: E731
        a_loss, c_loss, q_mean = mean(a_losses), mean(c_losses), mean(q_values)
        stats = {"charts/episodic_return": ret, "charts/success_rate": succ, "charts/collision_rate": coll,
                 "losses/actor_loss": a_loss, "losses/critic_loss": c_loss, "losses/q_value": q_mean,
                 "charts/SPS": env_sps, "charts/update_SPS": update_sps}
        progress.write([it + 1, global_step, ret, succ, coll, a_loss, c_loss, q_mean, env_sps, update_sps], stats,
                       global_step, sps=f"{A * args.rollout / (time.time() - t_iter):.0f}", ret=f"{ret:.1f}",
                       succ=f"{succ:.2f}")
        if (it + 1) % args.checkpoint_every == 0 or it + 1 == iterations:
            save_checkpoint({"net": net.state_dict(), "actor_opt": actor_opt.state_dict(),
                             "critic_opt": critic_opt.state_dict(), "iteration": it + 1, "global_step": global_step,
                             "updates": updates, "args": dataclasses.asdict(args), "task_version": sim.TASK_VERSION},
                            run / "checkpoint.pt")
    progress.close()
    stats["wall_s"] = time.time() - t_start
    stats["run_dir"] = str(run)
    return stats


def resume(args: Args, net: nn.Module, actor_opt, critic_opt) -> tuple:
    """Loads --resume into the networks and optimisers -> (iterations, agent-steps and
    gradient updates done). The replay is not in it: the resumed policy refills it."""
    path = args.resume
    ck = load_checkpoint(path)
    if ck["args"]["algo"] != args.algo:
        raise SystemExit(f"--resume {path}: a {ck['args']['algo']} checkpoint, not {args.algo}; "
                         f"pass --algo {ck['args']['algo']}")
    try:
        net.load_state_dict(ck["net"])
    except RuntimeError as e:
        shaped = ("width", "critic_width", "drones", "goal_features", "task")
        was = ", ".join(f"--{k.replace('_', '-')} {ck['args'].get(k)!r}" for k in shaped)
        raise SystemExit(f"--resume {path}: its weights do not fit this network (it was trained with {was}): "
                         f"{str(e).splitlines()[-1].strip()}")
    actor_opt.load_state_dict(ck["actor_opt"])
    critic_opt.load_state_dict(ck["critic_opt"])
    return ck["iteration"], ck["global_step"], ck["updates"]


def collect(env, rb: Replay, net, obs, hist, age, brake, args: Args, global_step: int) -> tuple:
    """One rollout of every environment into replay, from `global_step` agent-steps: the
    policy's action on its window plus Gaussian noise (uniform random actions before
    learning starts, unless resumed), flown through `brake`. Returns the observation, window
    and ages after it, and the observations it saw, on the device of `obs`."""
    M, N, A = args.num_envs, args.drones, env.num_agents
    dev = obs.device

    def tensor(x):  # the simulator's array (a view it reuses) on the trainer's device
        return torch.from_numpy(x.copy()).to(dev)

    tokens, width, length = *env.obs_shape, hist.shape[1]
    seen = []
    for _ in range(args.rollout):
        if global_step < args.learning_starts and not args.resume:
            a = torch.rand(A, 3) * 2 - 1
        else:
            a = net.act_window(hist, step_masks(age.unsqueeze(0), length)[0])
            a = (a + torch.randn_like(a) * args.exploration_noise).clamp(-1, 1)
        o, rew, terms, term, _, active, done = env.step(brake(a, obs).clamp(-1, 1).cpu().numpy().astype(np.float32))
        rb.record(a.view(M, N, 3), tensor(priced(rew, terms, args.contact_penalty)).view(M, N),
                  tensor(term).view(M, N), tensor(active).view(M, N))
        done_t = tensor(done)
        if done_t.any():
            ended = done_t.nonzero().squeeze(1)
            final = tensor(env.final_obs).view(M, N, tokens, width)[ended]
            rb.push(final, ended, torch.zeros(len(ended), dtype=torch.bool), final=True)
        obs = tensor(o)
        rb.push(obs.view(M, N, tokens, width), torch.arange(M), done_t)
        age = torch.where(done_t.repeat_interleave(N), torch.zeros_like(age), age + 1)
        hist = torch.cat([hist[:, 1:], obs.unsqueeze(1)], 1)
        seen.append(obs)
        global_step += A
    return obs, hist, age, seen


def learn(net, rb: Replay, sampling: Sampling, actor_opt, critic_opt, updates: int, n: int, args: Args) -> tuple:
    """Up to `n` (at least one) gradient updates from replay: the critic's every one, the
    actor's and the target networks' every `policy_frequency`-th of all `updates` so far.
    Returns the critic losses, actor losses and mean Qs, and the updates done in all."""
    c_losses, a_losses, q_values = [], [], []
    for _ in range(max(1, n)):
        b = rb.sample(sampling.per_update, sampling.rows)
        if b is None:
            break
        critic_loss, actor_loss, q_val = sampling.losses(net, b)
        critic_opt.zero_grad()
        critic_loss.backward()
        nn.utils.clip_grad_norm_(net.critic.parameters(), args.max_grad_norm)
        critic_opt.step()
        c_losses.append(critic_loss.item())
        q_values.append(q_val.item())
        updates += 1
        if updates % args.policy_frequency == 0:
            loss = actor_loss()
            actor_opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(net.actor.parameters(), args.max_grad_norm)
            actor_opt.step()
            a_losses.append(loss.item())
            for online, target in net.pairs():
                soft_update(online, target, args.tau)
    return c_losses, a_losses, q_values, updates


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
