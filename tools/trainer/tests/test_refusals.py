"""Bad input is refused with one message naming it, before anything is written: flags out of
range or not finite, environments the simulator refuses, checkpoints that are not ones (or
are another network's), a resume with nothing left to do, a run folder that holds a run;
and a run that diverges stops before checkpointing NaNs, which export refuses too."""
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tools.trainer import evaluate, export, offpolicy, runs, train

ROOT = Path(__file__).resolve().parents[3]
TINY = ["--scenes", "empty", "--densities", "0", "--num-envs", "2", "--drones", "2", "--rollout", "16",
        "--width", "24", "--heads", "2", "--layers", "1", "--threads", "1", "--quiet", "--checkpoint-every", "1"]
OFF = ["--scenes", "empty", "--densities", "0", "--drones", "3", "--num-envs", "2", "--rollout", "16",
       "--learning-starts", "96", "--batch-size", "48", "--width", "16", "--critic-width", "16", "--threads", "1",
       "--quiet", "--checkpoint-every", "1"]


def nothing_in(folder: Path) -> bool:
    return not folder.exists() or not any(folder.iterdir())


@pytest.mark.parametrize("flags, says", [
    (["--gamma", "nan"], "--gamma nan: must be a finite number"),
    (["--entropy-coef", "nan"], "--entropy-coef nan"),
    (["--max-grad-norm", "nan"], "--max-grad-norm nan"),
    (["--contact-penalty", "nan"], "--contact-penalty nan"),
    (["--contact-penalty", "inf"], "--contact-penalty inf"),
    (["--resume", "x.pt", "--reset-std", "nan"], "--reset-std nan"),
    (["--gamma", "2"], "--gamma 2.0: must be in \\[0, 1\\]"),
    (["--gae-lambda", "-0.1"], "--gae-lambda -0.1"),
    (["--clip", "nan"], "--clip nan"),
    (["--lr", "nan"], "--lr nan"),
    (["--lr", "0"], "--lr 0.0: must be above 0"),
    (["--entropy-coef", "-1"], "--entropy-coef -1.0: must be 0 or more"),
    (["--densities", "nan"], "--densities nan"),
    (["--arena", "nan"], "--arena nan"),
    (["--rollout", "0"], "--rollout 0: must be at least 1"),
    (["--minibatches", "0"], "--minibatches 0"),
    (["--checkpoint-every", "0"], "--checkpoint-every 0"),
    (["--keep-every", "-1"], "--keep-every -1"),
    (["--epochs", "0"], "--epochs 0"),
    (["--layers", "0"], "--layers 0"),
    (["--width", "25", "--heads", "6"], "--width 25: must be divisible by --heads 6"),
    (["--threads", "-1"], "--threads -1"),
    (["--seed", "-1"], "--seed -1"),
    (["--seed", str(2 ** 32)], "--seed 4294967296"),
    (["--reset-std", "-1"], "--reset-std -1.0"),
    (["--resume", "x.pt", "--reset-std", "5"], "--reset-std 5.0: must be in \\[0, 1\\]"),
    (["--reset-std", "0.3"], "--reset-std: only with --resume"),
    (["--total-steps", "0"], "--total-steps 0"),
    (["--total-steps", "-64"], "--total-steps -64"),
    (["--total-steps", "63"], "--total-steps 63: less than one iteration, 64 agent-steps"),
    (["--minibatches", "5"], "--minibatches 5: more than the 4 agents"),
    (["--num-envs", "0"], "--num-envs 0"),
    (["--drones", "0"], "--drones 0"),
    (["--scenes", "moon"], "the environment: unknown scene `moon`"),
    (["--task", "max_stepz=3"], "(?s)the environment: task: .*unknown field `max_stepz`"),
])
def test_a_bad_flag_is_refused_before_the_run_folder_is_written(tmp_path, flags, says):
    with pytest.raises(SystemExit, match=says):
        train.main([*TINY, "--total-steps", "128", "--run-dir", str(tmp_path / "runs"), *flags])
    assert nothing_in(tmp_path / "runs")


@pytest.mark.parametrize("flags, says", [
    (["--gamma", "nan"], "--gamma nan"), (["--tau", "0"], "--tau 0.0: must be in \\(0, 1\\]"),
    (["--batch-size", "0"], "--batch-size 0"), (["--seed", "-1"], "--seed -1"),
    (["--update-ratio", "inf"], "--update-ratio inf"), (["--scenes", "moon"], "unknown scene `moon`"),
    (["--total-steps", "95"], "less than one iteration, 96 agent-steps"),
])
def test_a_bad_offpolicy_flag_is_refused_before_the_run_folder_is_written(tmp_path, flags, says):
    with pytest.raises(SystemExit, match=says):
        offpolicy.main([*OFF, "--total-steps", "192", "--run-dir", str(tmp_path / "runs"), *flags])
    assert nothing_in(tmp_path / "runs")


def test_a_resume_that_cannot_go_on_is_refused_and_leaves_the_run_as_it_was(tmp_path):
    runs_dir = ["--run-dir", str(tmp_path)]
    first = Path(train.main([*TINY, *runs_dir, "--total-steps", "128"])["run_dir"])
    ck = str(first / "checkpoint.pt")
    before = {f: (first / f).read_bytes() for f in ("checkpoint.pt", "config.json", "progress.csv")}
    refused = [
        (["--total-steps", "128", "--resume", ck], "has trained 128 agent-steps already.*pass at least 192"),
        (["--total-steps", "150", "--resume", ck], "has trained 128 agent-steps already"),
        (["--total-steps", "256", "--resume", ck, "--width", "48"], "trained with --width 24; pass the same"),
        (["--total-steps", "256", "--resume", ck, "--algo", "mappo"], "a dtppo checkpoint, not mappo"),
        (["--total-steps", "256", "--resume", ck, "--task", "history = 3"], "its weights do not fit this network"),
        # Started afresh over the run: it would overwrite its checkpoint and continue its log.
        (["--total-steps", "256"], f"already holds a run .*pass --resume {ck}"),
    ]
    for flags, says in refused:
        with pytest.raises(SystemExit, match=says):
            train.main([*TINY, *runs_dir, *flags])
    assert {f: (first / f).read_bytes() for f in before} == before
    # A resume with another rollout (steps per iteration) trains the agent-steps left.
    train.main([*TINY, *runs_dir, "--total-steps", "256", "--rollout", "32", "--resume", ck])
    assert torch.load(ck, weights_only=True)["global_step"] == 256


def _bad_files(tmp_path: Path, good: Path) -> dict:
    """Files that are not checkpoints, by kind; 'code' would create tmp_path/ran if unpickled."""
    bad = {"empty": tmp_path / "empty.pt", "cut": tmp_path / "cut.pt", "tensor": tmp_path / "tensor.pt",
           "dict": tmp_path / "dict.pt", "code": tmp_path / "code.pt", "folder": tmp_path / "folder.pt"}
    bad["empty"].write_bytes(b"")
    bad["cut"].write_bytes(good.read_bytes()[:5000])
    torch.save(torch.ones(3), bad["tensor"])
    torch.save({"net": {}, "global_step": 3}, bad["dict"])
    torch.save({"net": _Runs(str(tmp_path / "ran")), "args": {"algo": "dtppo"}, "iteration": 1, "global_step": 1},
               bad["code"])
    bad["folder"].mkdir()
    return bad


class _Runs:
    """Unpickled, it creates a file: what a crafted checkpoint could do instead."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_file_that_is_not_a_checkpoint_is_refused_by_name_everywhere(tmp_path):
    good = Path(train.main([*TINY, "--run-dir", str(tmp_path / "r"), "--total-steps", "64"])["run_dir"])
    says = {"empty": "not a readable checkpoint", "cut": "not a readable checkpoint",
            "tensor": "not a trainer checkpoint", "dict": "not a trainer checkpoint",
            "code": "holds objects besides tensors", "folder": "not a checkpoint file"}
    for kind, path in _bad_files(tmp_path, good / "checkpoint.pt").items():
        for use in (lambda: train.main([*TINY, "--run-dir", str(tmp_path / "r2"), "--total-steps", "128",
                                        "--resume", str(path)]),
                    lambda: export.main([str(path), str(tmp_path / "out")]),
                    lambda: evaluate.main([str(path), "--episodes", "1"])):
            with pytest.raises(SystemExit, match=f"{re.escape(str(path))}: {says[kind]}"):
                use()
    assert not (tmp_path / "ran").exists(), "a crafted checkpoint ran code"
    assert nothing_in(tmp_path / "out") and nothing_in(tmp_path / "r2")


@pytest.mark.parametrize("cli", [["tools.trainer.train", *TINY, "--total-steps", "128", "--resume"],
                                 ["tools.trainer.export"]])
def test_a_fifo_named_as_a_checkpoint_is_refused_not_waited_on(tmp_path, cli):
    fifo = tmp_path / "f.pt"
    os.mkfifo(fifo)
    extra = [str(tmp_path / "out")] if cli[0].endswith("export") else ["--run-dir", str(tmp_path / "runs")]
    done = subprocess.run([sys.executable, "-m", *cli, str(fifo), *extra], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode != 0 and f"{fifo}: not a checkpoint file" in done.stderr, done.stderr[-2000:]
    assert "Traceback" not in done.stderr


def test_the_projects_checkpoints_load_as_plain_tensors():
    """weights_only loading (no code runs) reads every committed checkpoint, and export
    builds each one's network from it."""
    found = sorted(ROOT.glob("models/*/checkpoint.pt"))
    if not found:
        pytest.skip("no committed checkpoints")
    for path in found:
        net, ck = export.load(str(path))
        assert ck["global_step"] > 0 and not runs.non_finite(net.state_dict()), path


def _poisoned(monkeypatch, module, name, calls_before: int):
    """`module.name` returning NaNs from its call number `calls_before` + 1 on."""
    real, calls = getattr(module, name), []

    def poisoned(*a, **kw):
        out = real(*a, **kw)
        calls.append(1)
        if len(calls) <= calls_before:
            return out
        return tuple(o * math.nan for o in out) if isinstance(out, tuple) else out * math.nan

    monkeypatch.setattr(module, name, poisoned)


def test_a_run_that_diverges_stops_before_checkpointing_nans(tmp_path, monkeypatch):
    # Iteration 1 is checkpointed; iteration 2's advantages (and so its losses) are NaN.
    _poisoned(monkeypatch, train, "advantages", 1)
    with pytest.raises(SystemExit, match="iteration 2 \\(128 agent-steps\\): not finite: policy_loss nan"):
        train.main([*TINY, "--run-dir", str(tmp_path), "--total-steps", "256"])
    (ck,) = tmp_path.glob("*/checkpoint.pt")
    saved = torch.load(ck, weights_only=True)
    assert saved["global_step"] == 64 and not runs.non_finite(saved["net"])


def test_an_offpolicy_run_that_diverges_stops_before_checkpointing_nans(tmp_path, monkeypatch):
    # Learning starts in iteration 2 (96 agent-steps each), on NaN rewards.
    _poisoned(monkeypatch, offpolicy, "priced", 0)
    with pytest.raises(SystemExit, match="iteration 2 \\(192 agent-steps\\): not finite: .*critic_loss nan"):
        offpolicy.main(["--algo", "maddpg", *OFF, "--learning-starts", "192", "--run-dir", str(tmp_path),
                        "--total-steps", "384"])
    (ck,) = tmp_path.glob("*/checkpoint.pt")
    saved = torch.load(ck, weights_only=True)
    assert saved["global_step"] == 96 and not runs.non_finite(saved["net"])


def test_minibatches_are_as_many_as_the_flag_says(tmp_path, monkeypatch):
    """6 agents in 4 minibatches are 4 minibatches (of 2, 2, 1, 1), not 6 of one."""
    from tools.trainer import ppo

    seen = []
    real = ppo.DTPPOAgent.evaluate
    monkeypatch.setattr(ppo.DTPPOAgent, "evaluate", lambda self, ro, idx: seen.append(len(idx)) or real(self, ro, idx))
    train.main([*TINY, "--drones", "3", "--minibatches", "4", "--epochs", "1", "--total-steps", "96",
                "--run-dir", str(tmp_path)])
    assert sorted(seen) == [1, 1, 2, 2]


def test_export_checks_every_input_before_writing_anything(tmp_path):
    run = Path(train.main([*TINY, "--run-dir", str(tmp_path / "r"), "--total-steps", "64"])["run_dir"])
    ck = run / "checkpoint.pt"
    out = tmp_path / "out"
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    state = torch.load(ck, weights_only=True)
    nan = {**state, "net": {**state["net"], "log_std": torch.full((3,), math.nan)}}
    torch.save(nan, tmp_path / "nan.pt")
    torch.save({**state, "args": {**state["args"], "algo": "sac"}}, tmp_path / "sac.pt")
    refused = [
        ([str(ck), str(out), "--eval", str(bad_json)], f"--eval {bad_json}: not an evaluation JSON"),
        ([str(ck), str(out), "--eval", str(listed)], "a JSON list, not an object"),
        ([str(ck), str(out), "--eval", str(tmp_path / "none.json")], "none.json: not a file"),
        ([str(ck), str(out), "--progress", str(tmp_path / "none.csv")], "none.csv: not a file"),
        *[([str(ck), str(out), "--batch", b], f"--batch {b}: must be even and at least 2") for b in ("3", "0", "1", "-2")],
        ([str(tmp_path / "nan.pt"), str(out)], "nan.pt: its weights hold NaN or infinite values \\(log_std\\)"),
        ([str(tmp_path / "sac.pt"), str(out)], "sac.pt: trained by an unknown algorithm 'sac'"),
    ]
    for argv, says in refused:
        with pytest.raises(SystemExit, match=says):
            export.main(argv)
        assert not out.exists(), argv
    with pytest.raises(SystemExit, match="its weights hold NaN"):
        evaluate.main([str(tmp_path / "nan.pt"), "--episodes", "1"])


def test_the_step_graph_check_fails_on_nan():
    """max(0.0, nan) is 0.0: a NaN difference between the stepped and the full-sequence
    actions must fail the check, not pass it as zero."""
    import swarmpilot_sitl as sim

    from tools.trainer.networks import DTPPO

    layout = sim.task_layout()
    torch.manual_seed(0)
    net = DTPPO(layout["token_width"], layout["tokens"], layout["history"], 24, 2, 1, temporal="causal").eval()
    with torch.no_grad():
        net.actor[-1].bias.fill_(math.nan)
    with pytest.raises(SystemExit, match="step graph: stepped actions differ from the full sequence by nan"):
        export.step_trajectory(net, layout)


def test_evaluate_flies_the_checkpoint_on_its_own_task_and_flies_mappo(tmp_path, capsys):
    # Two neighbour tokens, not four: MAPPO's actor reads a step of 3 tokens only.
    run = train.main([*TINY, "--algo", "mappo", "--task", "neighbours = 2", "--arena", "40", "--run-dir",
                      str(tmp_path), "--total-steps", "64"])["run_dir"]
    evaluate.main([f"{run}/checkpoint.pt", "--scenes", "empty", "--densities", "0", "--episodes", "1",
                   "--drones", "2"])
    report = json.loads(capsys.readouterr().out)
    assert report["drone_episodes"] == 2 and 0.0 <= report["success_rate"] <= 1.0
    assert report["arena"] == 40.0, "flown in the arena it was trained in"
    for flag in ("--episodes", "--drones"):
        for n in ("0", "-3"):
            with pytest.raises(SystemExit, match=f"{flag} {n}: must be at least 1"):
                evaluate.main([f"{run}/checkpoint.pt", flag, n])
    off = ROOT / "models" / "maddpg" / "checkpoint.pt"
    if off.exists():
        with pytest.raises(SystemExit, match="evaluate flies DTPPO and MAPPO checkpoints"):
            evaluate.main([str(off), "--episodes", "1"])


def test_the_split_graphs_largest_score_is_nan_where_a_score_is():
    """The clamp check of the split graphs reads the largest score: a NaN among finite ones
    must come out as NaN (max() keeps the first finite one), so the check refuses it."""
    import swarmpilot_sitl as sim

    from tools.trainer import halves
    from tools.trainer.networks import DTPPO

    layout = sim.task_layout()
    torch.manual_seed(0)
    net = DTPPO(layout["token_width"], layout["tokens"], layout["history"], 24, 2, 1, temporal="window").eval()
    obs, mask = export.record_inputs(layout, 2, 11)
    assert math.isfinite(halves.largest_score(net, obs, mask))
    with torch.no_grad():  # the temporal attention's scores, read after the spatial ones
        net.temporal.layers[0].self_attn.in_proj_weight.fill_(math.nan)
    assert math.isnan(halves.largest_score(net, obs, mask))


def test_a_lineage_reads_an_earlier_checkpoint_as_plain_tensors(tmp_path):
    """A checkpoint from before stages rebuilds them from the file its --resume names: a
    file planted there is not unpickled (it would run code), and ends the chain."""
    from tools.trainer import lineage

    planted = tmp_path / "earlier.pt"
    torch.save({"net": _Runs(str(tmp_path / "ran")), "args": {"algo": "dtppo"}, "global_step": 1}, planted)
    ck = {"args": {"algo": "dtppo", "resume": str(planted), "total_steps": 10}, "global_step": 100}
    assert [(s["from"], s["to"]) for s in lineage.stages_of(ck)] == [(0, 100)]
    assert not (tmp_path / "ran").exists()
