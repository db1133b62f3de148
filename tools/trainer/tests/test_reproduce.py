"""tools/reproduce: the paper's column order with the right cell in each column, a partial
refresh that keeps the other rows, budgets never mixed, and the paper's claims judged from
the data."""
import importlib.machinery
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def script():
    """tools/reproduce as a module (it has no .py suffix)."""
    loader = importlib.machinery.SourceFileLoader("reproduce", str(ROOT / "tools" / "reproduce"))
    spec = importlib.util.spec_from_loader("reproduce", loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce"] = module  # its dataclasses look their module up
    loader.exec_module(module)
    return module


def reproduce(tmp_path, *args):
    env = {**os.environ, "REPRODUCE_OUT": str(tmp_path / "out"), "REPRODUCE_DOCS": str(tmp_path / "docs")}
    return subprocess.run([sys.executable, str(ROOT / "tools" / "reproduce"), "--skip-training", "--episodes", "1",
                           *args], cwd=ROOT, env=env, check=True, capture_output=True, text=True)


def test_partial_refresh_keeps_the_other_rows(tmp_path):
    reproduce(tmp_path, "--only", "zero", "random")
    data = tmp_path / "docs" / "results" / "data"
    zero = json.loads((data / "zero.json").read_text())
    assert zero["agent_steps"] is None and zero["curve"] == []
    assert len(zero["report"]["cells"]) == 6
    assert all("records" not in c for c in zero["report"]["cells"]), "records are not kept"
    page = (tmp_path / "docs" / "results.md").read_text()
    assert "| zero action |" in page and "| random action |" in page
    assert zero["report"]["collision"] == "crash", "tables are evaluated in crash mode"

    # The runs are gone (a new checkout): only `random` is evaluated again, `zero` is kept.
    import shutil

    shutil.rmtree(tmp_path / "out")
    out = reproduce(tmp_path, "--only", "random").stdout
    assert "zero: kept from" in out
    assert "eval --model zero" not in out and "eval --model random" in out
    page = (tmp_path / "docs" / "results.md").read_text()
    assert "| zero action |" in page and "| random action |" in page


def test_a_cards_evaluation_command_reproduces_its_numbers(tmp_path):
    """export --eval takes a `swarmpilot eval` report; the card's command, run again, gives
    the same rows (the evaluation is seeded)."""
    import shlex
    import tomllib

    from tools.trainer import card

    binary = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release" / "swarmpilot"

    def card_of(args):
        subprocess.run([str(binary), *args, "--out", str(tmp_path / "ev")], cwd=ROOT, check=True, capture_output=True)
        lines = card.evaluation_lines(json.loads((tmp_path / "ev" / "eval.json").read_text()))
        return tomllib.loads("\n".join(lines))["evaluation"]

    first = card_of(["eval", "--model", "random", "--scenes", "forest", "--densities", "25", "--episodes", "2",
                     "--drones", "3", "--seed", "5"])
    assert [r["scene"] for r in first["rows"]] == ["forest 25%"]
    assert first["rows"][0]["episodes"] == 2
    again = card_of(shlex.split(first["command"])[1:])
    assert again == first


def table_rows(page: str, title: str) -> dict:
    """The rows of the first table after the heading `title`: {label: [cells]}, and its header."""
    lines = page[page.index(f"### {title}"):].splitlines()[2:]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    out = {}
    for line in lines[2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        out[cells[0]] = cells[1:]
    return {"header": head[1:], **out}


def test_columns_are_the_papers_order_and_each_holds_its_own_cell(tmp_path):
    """design.md section 6: Scene-I 25%, Scene-I 50%, Scene-II 25%, Scene-II 50%,
    Scene-III 25%, Scene-III 50%; the value under each heading is that cell's."""
    reproduce(tmp_path, "--only", "potential-field")
    page = (tmp_path / "docs" / "results.md").read_text()
    paper = ["Scene-I 25%", "Scene-I 50%", "Scene-II 25%", "Scene-II 50%", "Scene-III 25%", "Scene-III 50%"]
    got = table_rows(page, "success rate %")
    assert got["header"] == paper
    report = json.loads((tmp_path / "docs" / "results" / "data" / "potential-field.json").read_text())["report"]
    by_cell = {f"{c['paper_label']} {c['density'] * 100:.0f}%": c["summary"]["success_rate"] for c in report["cells"]}
    assert len(set(by_cell[h]["mean"] for h in paper)) > 1, "the columns differ, so a swap would show"
    want = [script().fmt(by_cell[h], 100.0, 0) for h in paper]
    assert got["potential field (reference)"] == want
    # The paper's own rows follow the same order: MADDPG's collision penalties alternate.
    maddpg = [5.22, 24.68, 8.27, 24.27, 13.66, 33.25]
    assert all(lo < hi for lo, hi in zip(maddpg[::2], maddpg[1::2]))
    assert script().PAPER_TRANSFER["episode_return"]["DTPPO"][:2] == [256.19, 243.53]


def test_a_model_at_another_budget_stays_out_of_every_table(tmp_path):
    reproduce(tmp_path, "--only", "zero")
    data = tmp_path / "docs" / "results" / "data"
    zero = json.loads((data / "zero.json").read_text())
    (data / "dtppo-s1.json").write_text(json.dumps({**zero, "agent_steps": 499_712, "seed": 1}))
    out = reproduce(tmp_path, "--only", "zero").stdout
    assert "skip dtppo-s1: trained for 499,712 agent-steps" in out
    page = (tmp_path / "docs" / "results.md").read_text()
    assert "| DTPPO | `train`" in page and "not yet (s1 at 499,712)" in page
    assert "| DTPPO |" not in page.split("## Transfer table")[1]


def fake(mean_by_column: list, ci: float, seed=None) -> dict:
    """A model's data whose transfer reward is `mean_by_column` (in the page's order)."""
    r = script()
    cells = [{"paper_label": s, "density": d,
              "summary": {"episode_return": {"mean": m, "ci95": ci, "n": 64}}}
             for (s, d), m in zip(r.COLUMNS, mean_by_column)]
    return {"report": {"cells": cells}, "seed": seed}


def test_the_papers_claims_are_judged_from_the_data():
    r = script()
    labels = {row.name: row.label for row in r.rows()}
    data = {
        "dtppo": [fake([300] * 6, 5.0, 1), fake([310] * 6, 5.0, 2), fake([290] * 6, 5.0, 3)],
        "mappo": [fake([200] * 6, 5.0, s) for s in (1, 2, 3)],
        "mardpg": [fake([195, 195, 100, 100, 100, 100], 10.0)],
        "maddpg": [fake([250] * 6, 10.0)],
        "dtppo-gru": [fake([290, 310, 290, 290, 290, 290], 1.0)],
        "dtppo-all": [fake([300, 300, 300, 300, 340, 340], 1.0)],
    }
    lines = "\n".join(r.claims(data, labels))
    row = lambda start: next(x for x in lines.splitlines() if x.startswith(f"| {start}"))  # noqa: E731
    # Three seeds with means 290/300/310: 300 +- 4.303 * 10 / sqrt(3) = +- 24.8, above MAPPO's 200.
    assert row("DTPPO > MAPPO").endswith("| **reproduced** |")
    assert row("MAPPO > MARDPG").split(" | ")[1:3] == ["mean only", "mean only"]
    assert "not reproduced" in row("MARDPG (Ind-) > MADDPG")
    assert row("DTPPO > DTPPO, GRU").split(" | ")[2] == "no"
    drop = row("DTPPO (all scenes) > DTPPO on")
    assert drop.split(" | ")[1:5] == ["", "", "", ""] and "**reproduced**" in drop
    assert "ours 1.50, 1.50" in lines and "the paper's 1.52" in lines
    assert "Transfer drop of DTPPO on Scene-III 25% / 50%" in lines and "+11.8% / +11.8%" in lines


def test_an_unfinished_row_carries_on_from_its_parked_checkpoint_on_a_new_machine(tmp_path):
    env = {**os.environ, "REPRODUCE_OUT": str(tmp_path / "out"), "REPRODUCE_DOCS": str(tmp_path / "docs")}

    def run(*args):
        return subprocess.run([sys.executable, str(ROOT / "tools" / "reproduce"), "--only", "maddpg", *args],
                              cwd=ROOT, env=env, check=True, capture_output=True, text=True).stdout

    iteration = 16 * 8 * 16  # the off-policy trainer's environments x drones x rollout
    run("--train-only", "--budget", str(iteration))
    parked = tmp_path / "docs" / "results" / "resume" / "maddpg-s1.pt"
    run("--park", "--budget", str(2 * iteration))
    assert parked.exists(), "a run short of the budget is parked"
    import shutil
    import torch

    assert torch.load(parked, weights_only=False)["global_step"] == iteration
    shutil.rmtree(tmp_path / "out")  # a new machine: nothing of runs/ survives
    out = run("--train-only", "--budget", str(2 * iteration))
    ck = next((tmp_path / "out" / "train" / "maddpg-s1").glob("*/checkpoint.pt"))
    assert torch.load(ck, weights_only=False)["global_step"] == 2 * iteration
    progress = next((tmp_path / "out" / "train" / "maddpg-s1").glob("*/progress.csv")).read_text().splitlines()
    assert [ln.split(",")[0] for ln in progress[1:]] == ["2"], "it carried on from iteration 1"
    assert not parked.exists() and "removed" in out
    kept = tmp_path / "docs" / "results" / "models" / "maddpg-s1"
    assert {f.name for f in kept.iterdir()} == {"model.toml", "model.onnx"}, "a finished row's card and ONNX are kept"
    assert "parked" not in run("--park", "--budget", str(2 * iteration)), "a finished row is not parked"
    # A machine that kept an older run than the one parked since carries on from the parked.
    older = ck.read_bytes()
    run("--train-only", "--budget", str(3 * iteration))
    run("--park", "--budget", str(4 * iteration))
    ck.write_bytes(older)
    assert f"--resume {parked}" in run("--train-only", "--budget", str(4 * iteration))
    # A new machine without the runs evaluates the finished row from its kept card and ONNX.
    shutil.rmtree(tmp_path / "out")
    out = run("--skip-training", "--episodes", "1", "--budget", str(4 * iteration))
    assert f"eval --model {kept}" in out
    data = json.loads((tmp_path / "docs" / "results" / "data" / "maddpg-s1.json").read_text())
    assert data["agent_steps"] == 4 * iteration and len(data["report"]["cells"]) == 6


def test_a_run_within_one_iteration_of_its_budget_is_done(tmp_path):
    # The trainer stops at the last whole iteration and refuses a resume for less than one:
    # a budget that is no multiple of an iteration must not send it back to train.
    import torch
    r = script()
    ck = tmp_path / "checkpoint.pt"
    args = {"algo": "mappo", "num_envs": 16, "drones": 8, "rollout": 64}
    torch.save({"net": {}, "iteration": 3, "global_step": 8192 * 3, "args": args}, ck)
    assert r.reached(ck, 8192 * 3 + 8000)
    assert not r.reached(ck, 8192 * 4)
    assert r.checkpoint_steps(ck) == 8192 * 3
