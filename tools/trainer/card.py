"""A model folder's card, model.toml: what the policy is, what it reads and returns, how it
was trained (each stage's command) and evaluated. The daemon reads it (src/policy), and
tests/models/ checks it against the Rust side (the braking constants, the split graphs'
layout). export.py writes it beside the graphs."""
from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import swarmpilot_sitl as sim

from . import brake as braking
from . import halves
from .lineage import stage_version, stages_of
from .networks import temporal_kind
from .runs import progress_rows


def write_card(out: Path, ck: dict, layout: dict, obs_shape, progress: Path | None = None, ev: dict | None = None,
               code_parts: list | None = None, largest_score: float | None = None, step: dict | None = None) -> None:
    """`out`/model.toml for checkpoint `ck` exported with windows of `obs_shape`; `progress`
    (its progress.csv) gives the [curve], `ev` the [evaluation], `code_parts` and
    `largest_score` the [split] section, `step` (export_step's facts) the [step] one."""
    a = ck["args"]
    stages = stages_of(ck)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    lines = [
        "# Model card: written by tools/trainer/export.py",
        f'name = "{out.name}"',
        f'algo = "{a["algo"]}"',
        # The contract it was last trained on (a v1 model runs on v2: src/policy RUNS_VERSIONS).
        f"task_version = {stage_version(stages[-1])}",
        f'commit = "{commit}"',
        f"trained_agent_steps = {ck['global_step']}",
        f"iterations = {ck['iteration']}",
        "",
        "[architecture]",
        *architecture(a, layout),
        f"brake = {str(bool(a.get('brake'))).lower()}",
        *brake_lines(a),
        "",
        "[io]",
        'inputs = ["obs", "step_mask"]',
        f"obs_shape = [-1, {obs_shape[1]}, {obs_shape[2]}, {obs_shape[3]}]",
        f"step_mask_shape = [-1, {obs_shape[1]}]",
        'outputs = ["action", "value"]',
        "action_shape = [-1, 3]",
        "value_shape = [-1]",
        'note = "obs is raw (unnormalised) tokens, oldest step first; step_mask is 1 for steps of the current episode; action is in [-1, 1] (the task contract maps it to m/s)"',
        *([f'value_note = "{VALUE_NOTES[a["algo"]]}"'] if a["algo"] in VALUE_NOTES else []),
        *(split_lines(code_parts, bool(a.get("brake")), largest_score) if code_parts else []),
        *(step_lines(step, bool(a.get("brake"))) if step else []),
        "",
        "[training]",
        f"scenes = {json.dumps(a['scenes'])}",
        f"densities = {json.dumps(a['densities'])}",
        f"drones = {a['drones']}",
        f"num_envs = {a['num_envs']}",
        f"command = {json.dumps(stages[-1]['command'])}",
        *(stage_lines(stages) if len(stages) > 1 else []),
        *(curve_summary(progress, ck["global_step"]) if progress else []),
        *(evaluation_lines(ev, str(out)) if ev else []),
    ]
    (out / "model.toml").write_text("\n".join(lines) + "\n")


def architecture(a: dict, layout: dict) -> list:
    """The card's [architecture] lines for the checkpoint's algorithm."""
    goal = [f"goal_features = {str(bool(a.get('goal_features'))).lower()}"]
    if a["algo"] == "mappo":
        return ["width = 64", 'actor = "MLP over the latest step\'s tokens (shared by all drones)"',
                'critic = "centralised: every drone\'s ego token + drone id (not exported)"', *goal]
    if a["algo"] == "maddpg":
        return [f"width = {a['width']}", f"critic_width = {a['critic_width']}",
                'actor = "deterministic MLP over the latest step\'s tokens, parameters shared by all drones"',
                'critic = "centralised Q over the drone\'s tokens and action and the other drones\' ego tokens and actions (not exported)"',
                *goal]
    if a["algo"] == "mardpg":
        return [f"width = {a['width']}", f"critic_width = {a['critic_width']}",
                f"burn_in = {a['burn_in']}", f"seq_len = {a['seq_len']}",
                'actor = "per-step encoder + GRU over the window\'s real steps (from a zero state) + MLP head, shared by all drones"',
                'critic = "independent: per-step encoder + GRU over the own window + MLP on [state, action]"', *goal]
    return [
        f"width = {a['width']}",
        f"heads = {a['heads']}",
        f"layers = {a['layers']}",
        f"spatial_transformer = {str(not a['no_spatial']).lower()}",
        f'temporal = "{temporal_kind(a["temporal"])}"',
        f"residual = {str(not a['no_residual']).lower()}",
        *goal,
        f'embedding_note = "raw tokens are {layout["token_width"]} wide'
        + (" (+ 4 goal features: the unit direction and log length of rel_pos)" if a.get("goal_features") else "")
        + f' and are projected to width {a["width"]}, divisible by {a["heads"]} heads"',
    ]


def brake_lines(a: dict) -> list:
    """The card's [brake] table when the graph ends in the braking layer: its constants,
    which tests/models/ checks against the daemon's braking rule."""
    if not a.get("brake"):
        return []
    layout = sim.task_layout(a["task"] or None)
    return ["", "[brake]", f"keep = {braking.KEEP}", f"accel = {braking.ACCEL}", f"reaction = {braking.REACTION}",
            f"response = {braking.RESPONSE}", f"horizon = {braking.HORIZON}", f"floor = {braking.FLOOR}",
            f"ceiling = {braking.CEILING}", f"max_speed_h = {float(layout['max_speed_h'])}",
            f"max_speed_v = {float(layout['max_speed_v'])}",
            *([f"separation = {braking.SEPARATION}", f"lead = {braking.LEAD}"] if a.get("brake_drones") else []),
            'note = "the action passes the braking layer (tools/trainer/brake.py; model.onnx holds it, a split model\'s runtime applies it after the heads): toward each range ray\'s echo, '
            'and the floor and ceiling of the altitude band, the approach speed is capped by the daemon\'s braking rule'
            + ('; toward each neighbour token, by its separation rule' if a.get("brake_drones") else '')
            + '; the policy was trained through it"']


VALUE_NOTES = {
    "mappo": "value is zeros: the centralised critic needs every drone of the environment",
    "maddpg": "value is zeros: the centralised critic needs every drone of the environment and their actions",
    "mardpg": "value is the critic's Q(observation history, action) of the returned action",
}


def split_lines(parts: list, brake: bool, score: float) -> list:
    """The card's [split] section; `parts` are `step_terms`', `score` is `largest_score`'s."""
    width = sum(w for _, w in parts)
    layout = ", ".join(f"{name} {w}" for name, w in parts)
    return ["", "[split]", 'encoder = "encoder.onnx"', 'heads = "heads.onnx"', f"code_width = {width}",
            f"code_parts = {json.dumps([name for name, _ in parts])}",
            f"score_bound = {halves.SCORE_BOUND:g}",
            f"largest_score = {score:.2f}",
            'score_note = "the graphs clamp attention scores to +-score_bound before exp (exact inside it); '
            'largest_score is the largest the export measured on simulator windows, which must stay below half '
            'the bound"',
            *(['brake = "runtime"'] if brake else []),
            'note = "the same network as model.onnx in two halves: encoder maps one step [B, 1+n, D] to a row '
            f'[B, code_width] ({layout}: the spatial code, then terms of the heads that depend on one step only, '
            'computed once per step: tools/trainer/halves.py step_terms); heads maps the rows [B, L, code_width] '
            'and step_mask [B, L] to action and value. A runtime that keeps each step\'s row encodes one step per '
            'tick instead of L.'
            + (' The heads end before the braking layer: with brake = \\"runtime\\" the runtime applies [brake] to '
               'their action and the current step\'s tokens (src/policy/brake.rs; model.onnx holds the layer)."'
               if brake else '"')]


def step_lines(facts: dict, brake: bool) -> list:
    """The card's [step] section: the causal model's step graph and its cache layout."""
    k, slots, e = facts["layers"], facts["slots"], facts["width"]
    return ["", "[step]", 'graph = "step.onnx"', 'fixture = "step_fixture.json"',
            'inputs = ["step", "cache", "cache_mask"]', f"cache_shape = [{k}, 2, {slots}, -1, {e}]",
            f"cache_mask_shape = [{slots}, -1]", 'outputs = ["action", "value", "entries"]',
            f"entries_shape = [{k}, 2, -1, {e}]",
            f"score_bound = {halves.SCORE_BOUND:g}",
            f"largest_score = {facts['largest_score']:.2f}",
            *(['brake = "runtime"'] if brake else []),
            'note = "the causal temporal transformer one step at a time: step is the new step\'s raw tokens '
            '[B, 1+n, D]; cache holds, per layer, the keys then the values of the episode\'s previous '
            f'{slots} steps, slot-major (slot oldest first, then drone; each {e} wide, {facts["heads"]} heads of '
            f'{e // facts["heads"]}, head-major); cache_mask [slot, drone] is 1 where a slot holds a step of the '
            'drone\'s episode (all 0 at an episode start: the reset). entries are the new step\'s keys and values '
            'per layer [layer, 2, drone, E]: append them as each drone\'s newest slot and drop its oldest. '
            'The spatial attention clamps its scores to +-score_bound before exp, as the split graphs do; '
            'largest_score is the largest the export measured on a simulator trajectory. '
            'model.onnx reads a window as if the episode began at its first step, which equals the step graph '
            'run over that window from an empty cache, and equals a kept cache for episodes younger than L.'
            + (' The action is before the braking layer: the runtime applies [brake]."' if brake else '"')]


def stage_lines(stages: list) -> list:
    """The card's [[training.stages]]: a model trained in several stages (a fine-tune with
    other flags) lists each stage's command and agent-step span; `command` is the last."""
    out = []
    for st in stages:
        out += ["[[training.stages]]", f"command = {json.dumps(st['command'])}",
                f"from_agent_steps = {st['from']}", f"to_agent_steps = {st['to']}",
                f"task_version = {stage_version(st)}"]
    return out


def curve_summary(progress: Path, upto: int) -> list:
    """The card's [curve] lines: where the training curve of a checkpoint at `upto`
    agent-steps started, peaked and ended."""
    rows = [r for r in progress_rows(progress, upto) if not math.isnan(float(r["success_rate"]))]
    if not rows:
        return []
    f = lambda r, k: float(r[k])
    best = max(rows, key=lambda r: f(r, "success_rate"))
    return [
        "",
        "[curve]",
        f'source = "{progress.name} (stochastic actions, training scenes)"',
        f"first = {{ agent_steps = {rows[0]['global_step']}, success_rate = {f(rows[0], 'success_rate'):.3f}, episodic_return = {f(rows[0], 'episodic_return'):.1f} }}",
        f"best = {{ agent_steps = {best['global_step']}, success_rate = {f(best, 'success_rate'):.3f}, episodic_return = {f(best, 'episodic_return'):.1f} }}",
        f"last = {{ agent_steps = {rows[-1]['global_step']}, success_rate = {f(rows[-1], 'success_rate'):.3f}, episodic_return = {f(rows[-1], 'episodic_return'):.1f} }}",
    ]


def card_evaluation(report: dict, model_dir: str | None = None) -> dict:
    """A `swarmpilot eval` report (its eval.json) as the card's evaluation: the command that
    reproduces it (for the model in `model_dir`, default the report's model) and one row of
    means per scene and density."""
    cells = report["cells"]
    kinds = list(dict.fromkeys(c["kind"] for c in cells))
    dens = list(dict.fromkeys(f"{c['density'] * 100:g}" for c in cells))
    command = (f"swarmpilot eval --model {model_dir or report['model']} --scenes {','.join(kinds)} --densities {','.join(dens)} "
               f"--episodes {report['episodes_per_cell']} --drones {report['drones']} --seed {report['seed']}"
               + (" --crash" if report["collision"] == "crash" else ""))
    mean = lambda c, k, nd: round(c["summary"][k]["mean"], nd) if c["summary"][k]["mean"] is not None else None
    rows = [{"scene": c["scene"], "density": c["density"], "episodes": c["episodes"],
             "success_rate": mean(c, "success_rate", 3),
             "obstacle_collision_rate": mean(c, "obstacle_collision_rate", 3),
             "drone_collision_rate": mean(c, "drone_collision_rate", 3),
             "transfer_reward": mean(c, "episode_return", 2), "collision_penalty": mean(c, "collision_penalty", 2),
             "free_space": mean(c, "free_space", 2)} for c in cells]
    return {"command": command, "task_version": report["task_version"],
            "rows": [{k: v for k, v in r.items() if v is not None} for r in rows]}


def evaluation_lines(ev: dict, model_dir: str | None = None) -> list:
    """The card's [evaluation] table from an evaluation JSON: `command` plus rows of metrics
    (a `swarmpilot eval` report is converted by card_evaluation)."""
    if "cells" in ev:
        ev = card_evaluation(ev, model_dir)
    lines = ["", "[evaluation]", f"command = {json.dumps(ev.get('command', ''))}"]
    if "task_version" in ev:
        # The contract it was evaluated on, which may be newer than the one it was trained on.
        lines.append(f"task_version = {ev['task_version']}")
    for row in ev.get("rows", []):
        lines.append("[[evaluation.rows]]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in row.items()]
    return lines
