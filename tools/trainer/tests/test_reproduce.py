"""tools/reproduce: a partial refresh re-evaluates only the rows asked for and keeps the
others from docs/results/data, so the page can be refreshed without every row's run."""
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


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

    from tools.trainer import export

    binary = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release" / "swarmpilot"

    def card_of(args):
        subprocess.run([str(binary), *args, "--out", str(tmp_path / "ev")], cwd=ROOT, check=True, capture_output=True)
        lines = export.evaluation_lines(json.loads((tmp_path / "ev" / "eval.json").read_text()))
        return tomllib.loads("\n".join(lines))["evaluation"]

    first = card_of(["eval", "--model", "random", "--scenes", "forest", "--densities", "25", "--episodes", "2",
                     "--drones", "3", "--seed", "5"])
    assert [r["scene"] for r in first["rows"]] == ["forest 25%"]
    assert first["rows"][0]["episodes"] == 2
    again = card_of(shlex.split(first["command"])[1:])
    assert again == first
