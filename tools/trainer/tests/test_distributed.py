"""Data-parallel training under torchrun (gloo on CPU): two ranks keep identical weights
after every update, collect twice the samples per iteration of one, and resume."""
import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
TINY = ["--scenes", "forest", "--densities", "25", "--drones", "2", "--num-envs", "2", "--rollout", "16",
        "--width", "24", "--heads", "2", "--layers", "1", "--threads", "1", "--quiet", "--checkpoint-every", "1"]


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def launch(ranks, run_dir, *flags, timeout=600):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(ranks),
           "-m", "tools.trainer.train", *TINY, "--run-dir", str(run_dir), *flags]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MASTER_ADDR": "127.0.0.1"}
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def torchrun(ranks, run_dir, *flags):
    done = launch(ranks, run_dir, *flags)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    (run,) = [p for p in Path(run_dir).iterdir() if p.is_dir()]
    return run


@pytest.mark.parametrize("algo", ["dtppo", "mappo"])
def test_two_ranks_hold_one_set_of_weights_and_twice_the_samples(tmp_path, algo):
    one = torchrun(1, tmp_path / "one", "--algo", algo, "--total-steps", "128")
    two = torchrun(2, tmp_path / "two", "--algo", algo, "--total-steps", "256")
    steps = lambda run: [int(r["global_step"]) for r in rows(run / "progress.csv")]  # noqa: E731
    assert steps(one) == [64, 128]
    assert steps(two) == [128, 256], "each rank collects its own 64 agent-steps per iteration"
    spread = rows(two / "ranks.csv")
    assert [int(r["iteration"]) for r in spread] == [1, 2] and {r["ranks"] for r in spread} == {"2"}
    assert all(float(r["weight_spread"]) == 0.0 for r in spread), spread
    assert not (one / "ranks.csv").exists()

    # Resumed by two ranks, the run goes on from its checkpoint, still in step.
    torchrun(2, tmp_path / "two", "--algo", algo, "--total-steps", "512", "--resume", str(two / "checkpoint.pt"))
    assert steps(two)[-2:] == [384, 512]
    assert all(float(r["weight_spread"]) == 0.0 for r in rows(two / "ranks.csv"))


@pytest.mark.parametrize("flags, says", [
    (["--lr", "nan"], "--lr nan: must be a finite number"),
    (["--resume", "nowhere.pt"], "nowhere.pt: not a checkpoint file (no such file)"),
])
def test_a_refused_run_under_torchrun_ends_every_rank_with_its_message(tmp_path, flags, says):
    # A rank left waiting on one that refused would hang until gloo's 30-minute timeout.
    done = launch(2, tmp_path / "runs", "--total-steps", "128", *flags, timeout=120)
    assert done.returncode != 0
    assert says in done.stderr, done.stderr[-3000:]
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
