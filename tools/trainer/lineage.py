"""A checkpoint's lineage: the training stages that made it, each with the command that
reproduces it. A model fine-tuned with other flags than it started with has several; its
card lists them (export.py). Both trainers record commands; the PPO trainer records stages."""
from __future__ import annotations

import shlex
from pathlib import Path

import torch

import swarmpilot_sitl as sim

# What a recorded command leaves out: where the run folder goes, the progress bar, where
# it resumed from, and the device it ran on (a stage resumed on another device goes on as
# the same stage, and checkpoints from before --device still match their stage).
UNRECORDED = ("quiet", "resume", "run_dir", "device")
# Shaping the PPO trainer tried and did not ship (a proximity cost and a time-to-contact
# cost: models/dtppo-window/README.md), each penalty with the reach it was measured over.
# Checkpoints from before their removal still hold them; with the penalty at 0 they did nothing.
RETIRED = {"proximity_penalty": "proximity_range", "ttc_penalty": "ttc_horizon"}
# The flags only DTPPO reads (its network and its dynamic predictor): a MAPPO run's command
# and stage key leave them out, as its earlier records, which hold them, are read.
DTPPO_ONLY = ("width", "heads", "layers", "no_spatial", "temporal", "no_residual", "predictor_coef")


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def current(a: dict) -> dict:
    """A run's arguments without the retired shaping flags whose penalty was 0, and a MAPPO
    run's without DTPPO's."""
    off = {k for penalty, reach in RETIRED.items() if not a.get(penalty) for k in (penalty, reach)}
    if a.get("algo") == "mappo":
        off |= set(DTPPO_ONLY)
    return {k: v for k, v in a.items() if k not in off}


def dropped(words: list, name: str) -> list:
    """A command's words without flag `name` and its values."""
    if flag(name) not in words:
        return words
    at = words.index(flag(name))
    end = at + 1
    while end < len(words) and not words[end].startswith("--"):
        end += 1
    return words[:at] + words[end:]


def command_of(a: dict, script: str = "train") -> str:
    """The command line that reproduces a run's configuration: every flag at its value
    (zeros too), switches only when on, empty lists and strings left out, and nothing of
    UNRECORDED."""
    out = []
    for k, v in current(a).items():
        if k in UNRECORDED or v is None or v is False or v == "" or (v == [] and k != "scenes"):
            continue
        if v is True:
            out.append(flag(k))
        elif isinstance(v, list):
            out += [flag(k), *[f"{x:g}" if isinstance(x, float) else str(x) for x in v]]
        else:
            # Quoted for a shell: a --task override holds spaces and quotes.
            out += [flag(k), shlex.quote(str(v))]
    return f"python -m tools.trainer.{script} " + " ".join(out)


def stage_key(a: dict) -> str:
    """What makes a stage: every flag but the total, which a resume may raise, and which
    checkpoints are kept. Flags at 0 are left out, as in the keys checkpoints recorded
    before commands kept zeros, so that those keys still compare."""
    return command_of({k: v for k, v in a.items() if k not in ("total_steps", "keep_every") and v != 0})


def stage_version(stage: dict) -> int:
    """The task contract a stage trained on (stages recorded before v2 did not say: v1)."""
    return stage.get("task_version", 1)


def same_stage(stage: dict, key: str) -> bool:
    """Whether a recorded stage ran with the flags `key` (stage_key), on this contract.
    Older stages spell the window reading '--temporal transformer', name the retired
    reaches (`--proximity-range 1.5`) where their penalty was off, and a MAPPO stage DTPPO's
    flags."""
    words = stage["flags"].split(" ")
    for penalty, reach in RETIRED.items():
        if flag(penalty) not in words:
            words = dropped(words, reach)
    if " --algo mappo " in f" {' '.join(words)} ":
        for name in DTPPO_ONLY:
            words = dropped(words, name)
    flags = " ".join(words).replace("--temporal transformer", "--temporal window")
    return flags == key and stage_version(stage) == sim.TASK_VERSION


def extended(stages: list, key: str, command: str, first_step: int, global_step: int) -> list:
    """The stages of a checkpoint written now by a run with flags `key` that started at
    `first_step`: resuming with the same flags on the same task contract continues the last
    stage (its command becomes this run's); other flags, or a newer contract, start one."""
    if stages and same_stage(stages[-1], key):
        return [*stages[:-1], {**stages[-1], "command": command, "to": global_step}]
    return [*stages, {"command": command, "flags": key, "from": first_step, "to": global_step,
                      "task_version": sim.TASK_VERSION}]


def stages_of(ck: dict) -> list:
    """The training stages that made a checkpoint, oldest first: each one's command and the
    agent-steps it ran from and to. Checkpoints from before stages were recorded rebuild
    them by following their `--resume` chain while those files are still there."""
    if "stages" in ck:
        return ck["stages"]
    a = ck["args"]
    before = []
    if a.get("resume") and Path(a["resume"]).is_file():
        try:
            # Tensors and containers only: a file planted at the recorded path runs no code.
            prev = torch.load(a["resume"], weights_only=True, map_location="cpu")
        except Exception:  # noqa: BLE001 (no longer a checkpoint: its stages are gone with it)
            prev = {}
        # Only an earlier checkpoint is a stage before this one: a run resumed in place
        # names its own file, which by now holds this checkpoint.
        if isinstance(prev, dict) and "args" in prev and prev.get("global_step", 1 << 62) < ck["global_step"]:
            before = stages_of(prev)
    script = "offpolicy" if a.get("algo") in ("maddpg", "mardpg") else "train"
    start = before[-1]["to"] if before else 0
    return [*before, {"command": command_of(a, script), "flags": stage_key(a), "from": start, "to": ck["global_step"],
                      "task_version": ck.get("task_version", 1)}]
