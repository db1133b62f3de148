"""Train the paper's off-policy baselines, MADDPG and (Ind-)MARDPG, on the swarmpilot simulator.

    python -m tools.trainer.offpolicy --algo maddpg --scenes forest urban --densities 25 50 --total-steps 2000000
    python -m tools.trainer.offpolicy --algo mardpg ...

Reads top to bottom like CleanRL's ddpg_continuous_action.py: arguments, networks, replay
buffer, then the loop: act with Gaussian exploration noise, step, store, update the critic,
every `policy_frequency` critic updates the actor and the target networks (polyak), log,
checkpoint. One iteration is `rollout` steps of all environments followed by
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

Observations are normalised inside the networks (networks.Normaliser, statistics frozen
within an iteration), so the exported graph takes raw tokens. Export with
`python -m tools.trainer.export runs/<run>/checkpoint.pt models/<name>`: the same ONNX
interface as DTPPO (obs [B, 20, 5, 31], step_mask [B, 20] -> action [B, 3], value [B]).
The replay buffer is not checkpointed (hundreds of MB): a resumed run refills it with the
resumed policy's actions before updating again.

Defaults are CleanRL's DDPG where the paper is silent, except tau = 0.01 (the MADDPG paper),
exploration noise 0.2 and update ratio 32. A check on an open 20 m arena (1 drone, 8
environments, success over the last 400 episodes): MADDPG 0.77 after 100k agent-steps (0.54
with tau 0.005 and noise 0.1; none by 40k with ratio 8), MARDPG 0.20 after 120k and rising.
"""
from __future__ import annotations

import copy
import csv
import dataclasses
import json
import os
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
from .brake import unbraked
from .networks import GOAL_FEATURES, Normaliser, mlp, read_tokens
from .replay import Replay, sequences
from .train import COLLISION_TERM, episode_stats, parse_args, step_masks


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
    """agent-steps of uniform random actions before the first update"""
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
    run_dir: str = "runs"
    """where run folders go"""
    resume: str = ""
    """checkpoint to resume from"""
    checkpoint_every: int = 20
    """iterations between checkpoints"""
    quiet: bool = False
    """no progress bar"""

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


# --- networks ------------------------------------------------------------------------------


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


@torch.no_grad()
def soft_update(online: nn.Module, target: nn.Module, tau: float) -> None:
    """target <- target + tau (online - target), for every parameter."""
    torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)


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


def load_checkpoint(path: str):
    """(network, checkpoint dict) of a saved run, in eval mode."""
    ck = torch.load(path, weights_only=False)
    net = build(ck["args"], sim.task_layout(ck["args"]["task"] or None))
    net.load_state_dict(ck["net"])
    return net.eval(), ck


# --- training ------------------------------------------------------------------------------


def main(argv=None) -> dict:
    args = parse_args(argv, Args, __doc__.split("\n")[0])
    if args.algo == "mardpg" and args.burn_in + args.seq_len > 20:
        print("note: burn_in + seq_len exceeds the deployed window (L = 20)", file=sys.stderr)
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    run = Path(args.run_dir) / args.run_name()
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(json.dumps({**dataclasses.asdict(args), "command": " ".join(sys.argv)}, indent=2))

    # --- environment -------------------------------------------------------------------
    env = sim.VecEnv(args.scenes, args.densities, num_envs=args.num_envs, drones=args.drones,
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
    start_iter, global_step, updates = 0, 0, 0
    if args.resume:
        ck = torch.load(args.resume, weights_only=False)
        net.load_state_dict(ck["net"])
        actor_opt.load_state_dict(ck["actor_opt"])
        critic_opt.load_state_dict(ck["critic_opt"])
        start_iter, global_step, updates = ck["iteration"], ck["global_step"], ck["updates"]

    # --- replay ------------------------------------------------------------------------
    rb = Replay(M, N, max(4 * (args.burn_in + args.seq_len + 2), args.buffer_size // A), TOK, D)
    window = 2 if args.algo == "maddpg" else args.burn_in + args.seq_len + 1
    per_update = max(1, args.batch_size // (N if args.algo == "maddpg" else args.seq_len * N))
    all_envs = torch.arange(M)
    obs = torch.from_numpy(env.reset().copy())
    rb.push(obs.view(M, N, TOK, D), all_envs, torch.ones(M, dtype=torch.bool))
    age = torch.zeros(A, dtype=torch.long)  # steps since episode start (MARDPG's window)
    hist = obs.unsqueeze(1).repeat(1, L, 1, 1)  # [A, L, 1+n, D], masked by step_masks(age)

    # --- logging -----------------------------------------------------------------------
    writer = None
    try:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run))
    except ImportError:
        pass
    log = open(run / "progress.csv", "a", newline="")
    csvw = csv.writer(log)
    if log.tell() == 0:
        csvw.writerow(["iteration", "global_step", "episodic_return", "success_rate", "collision_rate",
                       "actor_loss", "critic_loss", "q_value", "sps", "update_sps"])
    iterations = max(1, args.total_steps // (A * args.rollout))
    bar = None
    if not args.quiet:
        try:
            from tqdm import tqdm

            bar = tqdm(total=iterations, initial=start_iter, desc=run.name, dynamic_ncols=True)
        except ImportError:
            pass
    recent: list = []
    stats = {}
    t_start = time.time()

    for it in range(start_iter, iterations):
        # --- rollout: act (random before learning_starts), step, store -----------------
        t_iter = time.time()
        seen = []
        with torch.no_grad():
            for _ in range(args.rollout):
                if global_step < args.learning_starts and not args.resume:
                    a = torch.rand(A, 3) * 2 - 1
                else:
                    if args.algo == "maddpg":
                        a = net.act(obs)
                    else:
                        a = net.act_window(hist, step_masks(age.unsqueeze(0), L)[0])
                    a = (a + torch.randn_like(a) * args.exploration_noise).clamp(-1, 1)
                o, rew, terms, term, _, active, done = env.step(brake(a, obs).clamp(-1, 1).numpy().astype(np.float32))
                if args.contact_penalty:
                    rew = rew + args.contact_penalty * terms[:, COLLISION_TERM]
                rb.record(a.view(M, N, 3), torch.from_numpy(rew.copy()).view(M, N),
                          torch.from_numpy(term.copy()).view(M, N), torch.from_numpy(active.copy()).view(M, N))
                done_t = torch.from_numpy(done.copy())
                if done_t.any():
                    ended = done_t.nonzero().squeeze(1)
                    final = torch.from_numpy(env.final_obs.copy()).view(M, N, TOK, D)[ended]
                    rb.push(final, ended, torch.zeros(len(ended), dtype=torch.bool), final=True)
                obs = torch.from_numpy(o.copy())
                rb.push(obs.view(M, N, TOK, D), all_envs, done_t)
                reset = done_t.repeat_interleave(N)
                age = torch.where(reset, torch.zeros_like(age), age + 1)
                if args.algo == "mardpg":
                    hist = torch.cat([hist[:, 1:], obs.unsqueeze(1)], 1)
                seen.append(obs)
                global_step += A
        env_sps = A * args.rollout / (time.time() - t_iter)
        recent = (recent + env.episodes())[-400:]

        # --- updates: critic every step, actor and targets every policy_frequency -----
        t_upd = time.time()
        n_updates = round(args.update_ratio * A * args.rollout / (per_update * window_steps(args, N)))
        c_losses, a_losses, q_values, sampled = [], [], [], 0
        if rb.agent_steps() >= max(args.learning_starts if not args.resume else 0, args.batch_size):
            for _ in range(max(1, n_updates)):
                b = rb.sample(per_update, window)
                if b is None:
                    break
                if args.algo == "maddpg":
                    critic_loss, actor_loss, q_val = maddpg_losses(net, b, args.gamma)
                else:
                    critic_loss, actor_loss, q_val = mardpg_losses(net, sequences(b), args.gamma, args.burn_in)
                critic_opt.zero_grad()
                critic_loss.backward()
                nn.utils.clip_grad_norm_(net.critic.parameters(), args.max_grad_norm)
                critic_opt.step()
                c_losses.append(critic_loss.item())
                q_values.append(q_val.item())
                updates += 1
                sampled += per_update * window_steps(args, N)
                if updates % args.policy_frequency == 0:
                    loss = actor_loss()
                    actor_opt.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(net.actor.parameters(), args.max_grad_norm)
                    actor_opt.step()
                    a_losses.append(loss.item())
                    for online, target in net.pairs():
                        soft_update(online, target, args.tau)
        update_sps = sampled / max(time.time() - t_upd, 1e-9)
        # Normalisation statistics move only between iterations.
        valid = torch.stack(seen).reshape(-1, D)
        net.norm.update(valid[valid[:, 0] > 0.5])

        # --- logging ---------------------------------------------------------------------
        ret, succ, coll = episode_stats(recent)
        mean = lambda v: float(np.mean(v)) if v else float("nan")  # noqa: E731
        a_loss, c_loss, q_mean = mean(a_losses), mean(c_losses), mean(q_values)
        stats = {"charts/episodic_return": ret, "charts/success_rate": succ, "charts/collision_rate": coll,
                 "losses/actor_loss": a_loss, "losses/critic_loss": c_loss, "losses/q_value": q_mean,
                 "charts/SPS": env_sps, "charts/update_SPS": update_sps}
        if writer:
            for k, v in stats.items():
                writer.add_scalar(k, v, global_step)
        csvw.writerow([it + 1, global_step, ret, succ, coll, a_loss, c_loss, q_mean, env_sps, update_sps])
        log.flush()
        if bar:
            bar.set_postfix(sps=f"{A * args.rollout / (time.time() - t_iter):.0f}", ret=f"{ret:.1f}", succ=f"{succ:.2f}")
            bar.update(1)
        if (it + 1) % args.checkpoint_every == 0 or it + 1 == iterations:
            torch.save({"net": net.state_dict(), "actor_opt": actor_opt.state_dict(), "critic_opt": critic_opt.state_dict(),
                        "iteration": it + 1, "global_step": global_step, "updates": updates,
                        "args": dataclasses.asdict(args), "task_version": sim.TASK_VERSION}, run / "checkpoint.pt")
    if bar:
        bar.close()
    log.close()
    if writer:
        writer.close()
    stats["wall_s"] = time.time() - t_start
    stats["run_dir"] = str(run)
    return stats


def window_steps(args: Args, drones: int) -> int:
    """Trained agent-steps per sampled window: a joint transition brings N drones' steps,
    a MARDPG window N sequences of seq_len trained steps."""
    return drones if args.algo == "maddpg" else drones * args.seq_len


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
