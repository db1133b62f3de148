"""What both trainers (train.py, offpolicy.py) share around their loops: flags from a
dataclass and their checks, the torch device, the environment, the run folder (refused for a
fresh run where one is already), checkpoints (written aside, read as plain tensors, checked
for NaNs), the contact price, episode statistics, and the run folder's progress log."""
from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import pickle
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from .lineage import RETIRED

import swarmpilot_sitl as sim

COLLISION_TERM = sim.task_layout()["reward_terms"].index("collision")

# What a numeric flag may be (check_flags): a test of its value and the words for it.
POSITIVE = (lambda v: v > 0, "above 0")
AT_LEAST_1 = (lambda v: v >= 1, "at least 1")
NON_NEGATIVE = (lambda v: v >= 0, "0 or more")
UNIT = (lambda v: 0 <= v <= 1, "in [0, 1]")
# numpy's seeds are 32-bit.
SEED = (lambda v: 0 <= v < 2 ** 32, "in 0..4294967295")


def parse_args(argv, cls, description: str):
    """Command line -> an instance of the flag dataclass `cls`: every field is a
    `--field-name` flag, bools are switches, lists take several values."""
    p = argparse.ArgumentParser(description=description)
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
    # Commands recorded before the shaping was retired name its reaches with the penalty
    # off (the model cards' stages): they still run, and the reach, as then, does nothing.
    for reach in RETIRED.values():
        p.add_argument("--" + reach.replace("_", "-"), type=float, help=argparse.SUPPRESS)
    given = vars(p.parse_args(argv))
    return cls(**{k: v for k, v in given.items() if k not in RETIRED.values()})


def device_of(name: str, local_rank: int = 0) -> torch.device:
    """`--device` -> the device the networks, their updates and the samples they train on
    live on, made torch's default so every tensor the trainer creates lands there; the
    simulator steps on CPU whatever it is, and the loops move its arrays across. Under
    torchrun a bare 'cuda' is the rank's own GPU (LOCAL_RANK). Refuses a device this
    torch cannot use, before any environment is built."""
    try:
        device = torch.device(name)
    except RuntimeError as e:
        raise SystemExit(f"--device {name}: {e}")
    if device.type == "cpu":
        # No default-device mode on CPU: it would wrap every torch call for nothing.
        return device
    if device.type != "cuda":
        raise SystemExit(f"--device {name}: the trainers run on cpu or cuda")
    if device.index is not None and int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise SystemExit(f"--device {name}: under torchrun give a bare 'cuda' (each rank takes "
                         "its LOCAL_RANK's GPU); one index for every rank puts them all on one GPU")
    if not torch.cuda.is_available():
        raise SystemExit(f"--device {name}: this torch sees no CUDA device "
                         f"(torch {torch.__version__}, built for CUDA {torch.version.cuda or 'none'})")
    if device.index is None:
        device = torch.device("cuda", local_rank)
    if device.index >= torch.cuda.device_count():
        raise SystemExit(f"--device {name}: cuda:{device.index} does not exist "
                         f"({torch.cuda.device_count()} CUDA devices)")
    torch.cuda.set_device(device)
    torch.set_default_device(device)
    return device


def check_flags(args, rules: dict) -> None:
    """Refuses a flag dataclass whose float flags are not all finite, or a flag outside its
    rule in `rules` (field -> (test, what it must be)): a NaN learning rate or discount
    trains a network of NaNs that saves and exports without a word."""
    for f in dataclasses.fields(args):
        value = getattr(args, f.name)
        for v in value if isinstance(value, list) else [value]:
            if isinstance(v, float) and not math.isfinite(v):
                raise SystemExit(f"--{f.name.replace('_', '-')} {v}: must be a finite number")
            if f.name in rules and not rules[f.name][0](v):
                raise SystemExit(f"--{f.name.replace('_', '-')} {v}: must be {rules[f.name][1]}")


def vec_env(scenes: list, densities: list, **kw):
    """sim.VecEnv, its refusal of a scene, density, arena, task or drone count as the message
    it gives rather than a traceback."""
    try:
        return sim.VecEnv(scenes, densities, **kw)
    except ValueError as e:
        raise SystemExit(f"the environment: {e}")


def fresh_run(run: Path, resume: str) -> None:
    """Refuses to start a run afresh in a folder that holds a run's checkpoint: it would be
    overwritten, and the folder's progress.csv continued by an unrelated run."""
    if not resume and (run / "checkpoint.pt").exists():
        raise SystemExit(f"{run} already holds a run (checkpoint.pt): pass --resume {run / 'checkpoint.pt'} to "
                         "continue it, or another --run-dir")


def load_checkpoint(path: str) -> dict:
    """A checkpoint the user named, on CPU, as plain tensors and containers (weights_only:
    a crafted file cannot run code); anything else is refused with one message naming it."""
    p = Path(path)
    # A FIFO would block torch.load for ever, a folder fail deep inside it.
    if not p.is_file():
        raise SystemExit(f"{path}: not a checkpoint file" + ("" if p.exists() else " (no such file)"))
    try:
        ck = torch.load(p, weights_only=True, map_location="cpu")
    except Exception as e:  # noqa: BLE001 (torch raises anything from EOFError to OSError)
        # A class or function to import and call (a GLOBAL), which weights_only refuses.
        if isinstance(e, pickle.UnpicklingError) and "GLOBAL" in str(e):
            raise SystemExit(f"{path}: holds objects besides tensors and plain containers; not loaded, since "
                             "unpickling them could run any code")
        # torch's first sentence, without its advice to unpickle with weights_only=False.
        said = "" if isinstance(e, pickle.UnpicklingError) else (str(e).strip().splitlines() or [""])[0]
        said = said.split(". ")[0][:200]
        why = f"{type(e).__name__}: {said}" if said else type(e).__name__
        raise SystemExit(f"{path}: not a readable checkpoint (empty, cut short, or not written by torch.save; {why})")
    if not (isinstance(ck, dict) and {"net", "args", "iteration", "global_step"} <= ck.keys()
            and isinstance(ck["args"], dict) and "algo" in ck["args"]):
        raise SystemExit(f"{path}: not a trainer checkpoint (no network, arguments and step count in it)")
    return ck


def non_finite(state: dict) -> list:
    """The names of a state dict's floating-point tensors that hold a NaN or an infinity
    (one device sync for all)."""
    names = [k for k, t in state.items() if torch.is_tensor(t) and t.is_floating_point()]
    if not names:
        return []
    ok = torch.stack([torch.isfinite(state[k]).all() for k in names]).cpu()
    return [k for k, good in zip(names, ok) if not good]


def diverged(net, losses: dict) -> str:
    """What an update left non-finite ("" if nothing): a loss, or the network's weights or
    statistics, which no checkpoint may hold."""
    bad = [k for k, v in losses.items() if not math.isfinite(v)]
    weights = non_finite(net.state_dict())
    return ", ".join([*(f"{k} {losses[k]}" for k in bad), *([f"weights {', '.join(weights[:4])}"] if weights else [])])


def iterations_of(total_steps: int, per_iteration: int, start_iter: int, global_step: int, resume: str) -> int:
    """The iteration a run ends at: as many more as fit in the agent-steps left. Refuses a
    --total-steps that leaves not one iteration to do (a resumed run that would exit having
    done nothing, or a total below one iteration's agent-steps)."""
    left = total_steps - global_step
    if left < per_iteration and resume:
        raise SystemExit(f"--total-steps {total_steps}: {resume} has trained {global_step} agent-steps already and an "
                         f"iteration is {per_iteration} more (environments x drones x rollout): pass at least "
                         f"{global_step + per_iteration}")
    if left < per_iteration:
        raise SystemExit(f"--total-steps {total_steps}: less than one iteration, {per_iteration} agent-steps "
                         "(environments x drones x rollout)")
    return start_iter + left // per_iteration


@contextmanager
def on_device(name: str, local_rank: int = 0):
    """device_of(name) as the default device of the torch calls inside the block, and not
    after it: an export or a CPU run later in the same process builds on CPU."""
    device = device_of(name, local_rank)
    try:
        yield device
    finally:
        torch.set_default_device(None)


def save_checkpoint(state: dict, path: Path) -> None:
    """torch.save to a temporary file, then renamed over `path`: a process killed while
    saving leaves the last checkpoint whole, so the run still resumes."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def priced(reward: np.ndarray, terms: np.ndarray, contact_penalty: float) -> np.ndarray:
    """The reward the trainers optimise: the contract's, plus `contact_penalty` times its
    collision term (-1 per new contact). The contract's price is one a policy happily pays
    to save a detour; this raises it without changing what the policy observes."""
    return reward + contact_penalty * terms[:, COLLISION_TERM] if contact_penalty else reward.copy()


def episode_stats(records: list) -> tuple:
    """Drone-episode records (env.episodes()) -> (mean return, success rate, collision rate),
    nan while there are none."""
    if not records:
        return float("nan"), float("nan"), float("nan")
    ret = float(np.mean([e["episode_return"] for e in records]))
    succ = float(np.mean([e["outcome"] == "reached" for e in records]))
    coll = float(np.mean([(e["collisions_obstacle"] + e["collisions_drone"]) > 0 for e in records]))
    return ret, succ, coll


def progress_rows(path: Path, upto: int | None = None) -> list:
    """A run's progress.csv rows, one per iteration, of the training behind its checkpoint at
    `upto` agent-steps (None: the last row's). A run stopped between checkpoints wrote rows
    that its resumed run trained again: a row whose iteration is not past the row before it
    starts a resumed run, whose rows replace every earlier one from that iteration on (its
    steps per iteration may differ). Rows past `upto` are training the checkpoint does not
    hold; a row cut short by a killed process is skipped."""
    kept: list = []
    with path.open() as f:
        for r in csv.DictReader(f):
            if None in r or None in r.values() or not (r["iteration"].isdigit() and r["global_step"].isdigit()):
                continue
            while kept and int(kept[-1]["iteration"]) >= int(r["iteration"]):
                kept.pop()
            kept.append(r)
    return [r for r in kept if upto is None or int(r["global_step"]) <= upto]


class Progress:
    """A run folder's log: progress.csv (appended to, so a resumed run continues it),
    TensorBoard events where it is installed, and a progress bar unless `quiet`."""

    def __init__(self, run: Path, columns: list, iterations: int, start: int, quiet: bool):
        self.writer = self.bar = None
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run))
        except ImportError:
            pass
        self.log = open(run / "progress.csv", "a", newline="")
        self.csv = csv.writer(self.log)
        if self.log.tell() == 0:
            self.csv.writerow(columns)
        if not quiet:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=iterations, initial=start, desc=run.name, dynamic_ncols=True)
            except ImportError:
                pass

    def write(self, row: list, stats: dict, step: int, **postfix) -> None:
        """One iteration: its progress.csv row, its `stats` as TensorBoard scalars at agent-step
        `step`, and the bar's `postfix`."""
        if self.writer:
            for k, v in stats.items():
                self.writer.add_scalar(k, v, step)
        self.csv.writerow(row)
        self.log.flush()
        if self.bar:
            self.bar.set_postfix(**postfix)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar:
            self.bar.close()
        self.log.close()
        if self.writer:
            self.writer.close()
