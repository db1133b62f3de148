"""Compare a run's kept checkpoints on held-out episodes, to pick the one to ship.

    python -m tools.trainer.select runs/<run>/ [more.pt ...] --baseline models/dtppo --seed 2000

Each checkpoint (every `ck-*.pt` of a run folder given, or a `.pt` given by name) is
exported to OUT/<name>/ and flown by `swarmpilot eval` (tract, as the daemon flies it),
on the same seeded episodes for all, and so is every `--baseline` model folder. The
table (printed, and written to OUT/select.md and OUT/select.csv) gives per checkpoint the
mean over the cells of success, obstacle and drone collision rates and the clean success
rate: drone-episodes that reached the goal without touching anything, the number the
issue's bar is about. Rows are ranked by clean success.

Use a seed the shipped numbers are not measured on (the bench uses seed 1): a checkpoint
picked on the bench's own episodes has optimistic bench numbers.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

from . import export

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release" / "swarmpilot"


def checkpoints(paths: list) -> list[Path]:
    """Run folders expand to their kept checkpoints, oldest first (by agent-steps)."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            kept = [c for c in p.glob("ck-*.pt") if re.fullmatch(r"ck-\d+\.pt", c.name)]
            if not kept:
                raise SystemExit(f"select: {p}: a folder without kept checkpoints (ck-<agent-steps>.pt, which "
                                 "a run trained with --keep-every N keeps); name its checkpoint.pt instead")
            out += sorted(kept, key=lambda c: int(c.stem[3:]))
        elif p.is_file():
            out.append(p)
        else:
            raise SystemExit(f"select: {p}: neither a run folder nor a checkpoint")
    return out


def evaluate(model, out: Path, a) -> None:
    """`swarmpilot eval` of one model (a folder or a built-in: zero, random, potential-field)
    into `out`."""
    cmd = [str(BIN), "eval", "--model", str(model), "--scenes", a.scenes, "--densities", a.densities,
           "--episodes", str(a.episodes), "--drones", str(a.drones), "--seed", str(a.seed), "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"select: {' '.join(cmd)} failed:\n{done.stderr}")


def row(name: str, steps, ev_dir: Path) -> dict:
    """Means over the cells; clean success from the per-drone-episode records."""
    cells = json.loads((ev_dir / "eval.json").read_text())["cells"]
    mean = lambda key: sum(c["summary"][key]["mean"] for c in cells) / len(cells)  # noqa: E731
    with open(ev_dir / "episodes.csv", newline="") as f:
        per_cell: dict = {}
        for r in csv.DictReader(f):
            clean = r["outcome"] == "reached" and r["collisions_obstacle"] == "0" and r["collisions_drone"] == "0"
            per_cell.setdefault(r["scene"], []).append(clean)
    clean = sum(sum(v) / len(v) for v in per_cell.values()) / len(per_cell)
    return {"model": name, "agent_steps": steps, "success": mean("success_rate"),
            "obstacle_collision": mean("obstacle_collision_rate"), "drone_collision": mean("drone_collision_rate"),
            "clean_success": clean}


def trained_steps(model: Path) -> int:
    """The agent-steps a model folder's card says it was trained for."""
    return int(re.search(r"^trained_agent_steps = (\d+)", (model / "model.toml").read_text(), re.M).group(1))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("paths", nargs="+", help="run folders (their ck-*.pt) or checkpoint files")
    p.add_argument("--baseline", action="append", default=[],
                   help="a model folder or built-in policy flown beside them (repeatable)")
    p.add_argument("--scenes", default="forest,urban")
    p.add_argument("--densities", default="25,50")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--drones", type=int, default=8)
    p.add_argument("--seed", type=int, default=2000, help="held-out episodes (not the bench's seed 1)")
    p.add_argument("--out", default="runs/select")
    a = p.parse_args(argv if argv is not None else sys.argv[1:])
    # Before any work: a path that names nothing to compare fails now, not after the baselines.
    kept = checkpoints(a.paths)
    if not BIN.is_file():
        raise SystemExit(f"select: {BIN} not built (cargo build --release --bin swarmpilot)")
    out = Path(a.out)
    rows = []
    for base in a.baseline:
        folder = Path(base)
        evaluate(base, out / "eval" / folder.name, a)
        steps = trained_steps(folder) if folder.is_dir() else None
        rows.append(row(base, steps, out / "eval" / folder.name))
    for ck in kept:
        name = f"{ck.parent.name}-{ck.stem}" if ck.stem == "checkpoint" else ck.stem
        model = out / "models" / name
        export.main([str(ck), str(model), "--batch", "2"])
        evaluate(model, out / "eval" / name, a)
        rows.append(row(name, trained_steps(model), out / "eval" / name))
        print(f"{name}: clean success {rows[-1]['clean_success']:.3f}", flush=True)
    rows.sort(key=lambda r: -r["clean_success"])
    head = ["model", "agent-steps", "clean success", "success", "obstacle collision", "drone collision"]
    lines = [f"Held-out: {a.scenes} at {a.densities}%, {a.episodes} episodes per cell, {a.drones} drones, "
             f"seed {a.seed}; means over the cells, best first.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append(f"| {r['model']} | {r['agent_steps'] or '-'} | {r['clean_success']:.1%} | {r['success']:.1%} | "
                     f"{r['obstacle_collision']:.1%} | {r['drone_collision']:.1%} |")
    out.mkdir(parents=True, exist_ok=True)
    (out / "select.md").write_text("\n".join(lines) + "\n")
    with open(out / "select.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["model", "agent_steps", "clean_success", "success", "obstacle_collision", "drone_collision"])
        for r in rows:
            w.writerow([r["model"], r["agent_steps"], r["clean_success"], r["success"], r["obstacle_collision"],
                        r["drone_collision"]])
    print("\n".join(lines))


if __name__ == "__main__":
    main()
